//! Shared helpers for the model tests: a deterministic generator of random arms and states.
#![allow(dead_code)]

use mavarm::model::*;
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// SplitMix64: small, deterministic, good enough for test data.
pub struct Rng(pub u64);

impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [a, b).
    pub fn uniform(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * ((self.next_u64() >> 11) as f64 / (1u64 << 53) as f64)
    }
    pub fn vec3(&mut self, s: f64) -> Vector3<f64> {
        Vector3::new(
            self.uniform(-s, s),
            self.uniform(-s, s),
            self.uniform(-s, s),
        )
    }
    pub fn unit(&mut self) -> Vector3<f64> {
        loop {
            let v = self.vec3(1.0);
            let n = v.norm();
            if n > 0.1 && n <= 1.0 {
                return v / n;
            }
        }
    }
    pub fn rotation(&mut self) -> UnitQuaternion<f64> {
        let axis = nalgebra::Unit::new_normalize(self.unit());
        UnitQuaternion::from_axis_angle(&axis, self.uniform(-3.1, 3.1))
    }
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }
    pub fn joint_vec(&mut self, n: usize, s: f64) -> Vec<f64> {
        (0..n).map(|_| self.uniform(-s, s)).collect()
    }
}

pub fn random_body(rng: &mut Rng) -> BodySpec {
    let mass = rng.uniform(0.1, 2.0);
    let a = rng.uniform(0.001, 0.01);
    let b = rng.uniform(0.001, 0.01);
    let c = rng.uniform((a - b).abs() + 1e-4, a + b);
    let r: Rotation3<f64> = rng.rotation().to_rotation_matrix();
    let inertia = r * Matrix3::from_diagonal(&Vector3::new(a, b, c)) * r.transpose();
    let com = rng.vec3(0.15);
    let cylinder = Some(Cylinder {
        radius_m: rng.uniform(0.01, 0.05),
        length_m: rng.uniform(0.05, 0.3),
        axis: rng.unit(),
        center_m: rng.vec3(0.15),
    });
    BodySpec {
        mass_kg: mass,
        com_m: com,
        inertia_com_kg_m2: inertia,
        volume_m3: mass / 1000.0 * rng.uniform(0.3, 1.2),
        cob_m: com + rng.vec3(0.02),
        cylinder,
    }
}

/// A random tree (mostly serial) of 1..=max_n joints, some prismatic, random geometry, inertials,
/// cylinders, friction and armature.
pub fn random_arm(seed: u64, max_n: usize) -> ModelParams {
    let mut rng = Rng(seed);
    let n = 1 + rng.below(max_n);
    let mut joints = Vec::new();
    for i in 0..n {
        let parent = if i == 0 {
            None
        } else if rng.uniform(0.0, 1.0) < 0.7 {
            Some(i - 1)
        } else if rng.uniform(0.0, 1.0) < 0.2 {
            None
        } else {
            Some(rng.below(i))
        };
        let kind = if rng.uniform(0.0, 1.0) < 0.2 {
            JointKind::Prismatic
        } else {
            JointKind::Revolute
        };
        let nb = 1 + rng.below(2);
        joints.push(JointSpec {
            name: format!("r{i}"),
            kind,
            parent,
            origin: Isometry3::from_parts(Translation3::from(rng.vec3(0.2)), rng.rotation()),
            bodies: (0..nb).map(|_| random_body(&mut rng)).collect(),
            friction_viscous: rng.uniform(0.0, 0.5),
            friction_coulomb: rng.uniform(0.0, 0.3),
            friction_smoothing_velocity: rng.uniform(0.01, 0.1),
            armature_kg_m2: rng.uniform(0.0, 0.01),
        });
    }
    let mut water = WaterParams::fresh();
    water.linear_drag_n_s_per_m2 = rng.uniform(0.0, 2.0);
    ModelParams {
        joints,
        tool_parent: rng.below(n),
        tool_offset: Isometry3::from_parts(Translation3::from(rng.vec3(0.1)), rng.rotation()),
        water,
        gravity_base_default: Vector3::new(0.0, 0.0, 9.81),
    }
}

pub fn random_base(rng: &mut Rng) -> BaseMotion {
    BaseMotion {
        omega: rng.vec3(1.0),
        domega: rng.vec3(2.0),
        linear_velocity: rng.vec3(0.5),
        linear_acceleration: rng.vec3(3.0),
        gravity: rng.unit() * 9.81,
        water_velocity: rng.vec3(0.5),
    }
}

/// Potential energy of gravity (+ buoyancy) in the base frame: U = -Σ (m c - ρ V b)·g.
pub fn potential(
    model: &Model,
    q: &[f64],
    g: &Vector3<f64>,
    buoyancy: bool,
    ws: &mut Workspace,
) -> f64 {
    model.forward_kinematics(q, ws).unwrap();
    let rho = model.params().water.density_kg_m3;
    let mut u = 0.0;
    for (i, j) in model.params().joints.iter().enumerate() {
        let pose = ws.body_pose(i);
        for b in &j.bodies {
            u -= b.mass_kg * g.dot(&pose.transform_point(&b.com_m));
            if buoyancy {
                u += rho * b.volume_m3 * g.dot(&pose.transform_point(&b.cob_m));
            }
        }
    }
    u
}

pub fn mat_max_abs(m: &JointMatrix, n: usize) -> f64 {
    let mut s: f64 = 0.0;
    for i in 0..n {
        for j in 0..n {
            s = s.max(m[(i, j)].abs());
        }
    }
    s
}
