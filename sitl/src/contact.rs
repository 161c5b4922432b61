//! The environment the tool can touch: planes (half-spaces) and boxes, with penalty contact on
//! the tool point.
//!
//! Each obstacle is fixed either in the WORLD frame (NED, a structure the vehicle works on: the
//! seed experiment's vertical wall) or in the arm's BASE frame (moves with the vehicle: a tool
//! rack, a sample basket). Contact is evaluated in the obstacle's own frame, with the tool point's
//! position and velocity relative to that frame:
//!
//! - penetration `δ ≥ 0` along the obstacle's outward normal `n`, penetration rate `δ̇ = −v·n`;
//! - normal force on the tool `f_n = max(0, k δ + c δ̇)` along `+n` (never pulls);
//! - Coulomb friction with a regularised stick: `f_t = −μ f_n v_t / sqrt(|v_t|² + v_s²)`, which is
//!   `μ f_n` opposing the slip for `|v_t| ≫ v_s` and a stiff viscous stick for `|v_t| ≪ v_s`.
//!
//! The wrench the tool EXERTS on the environment (what `Model::forward_dynamics` takes) is the
//! negative of the force on the tool, applied at the tool point, with no moment.

use nalgebra::{Isometry3, Matrix3, Rotation3, Vector3};
use serde::Deserialize;

/// Which frame an obstacle is fixed in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ContactFrame {
    /// The earth (NED world frame of the vehicle motion).
    #[default]
    World,
    /// The arm's base frame (moves with the vehicle).
    Base,
}

/// Penalty and friction parameters of one surface.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SurfaceParams {
    pub stiffness_n_per_m: f64,
    pub damping_n_s_per_m: f64,
    pub friction_coefficient: f64,
    /// Regularisation velocity of the Coulomb friction (stick below it), m/s.
    pub stick_velocity_m_s: f64,
}

impl Default for SurfaceParams {
    fn default() -> Self {
        Self {
            stiffness_n_per_m: 5000.0,
            damping_n_s_per_m: 50.0,
            friction_coefficient: 0.3,
            stick_velocity_m_s: 0.005,
        }
    }
}

/// Geometry of an obstacle, in its frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// The half-space `(p − point)·normal ≤ 0` is solid; `normal` (unit) points into free space.
    Plane {
        point: Vector3<f64>,
        normal: Vector3<f64>,
    },
    /// A solid box: centre, orientation (box axes in the frame), half extents.
    Box {
        center: Vector3<f64>,
        rotation: Matrix3<f64>,
        half_extents: Vector3<f64>,
    },
}

/// One obstacle.
#[derive(Debug, Clone, PartialEq)]
pub struct Obstacle {
    pub name: String,
    pub frame: ContactFrame,
    pub shape: Shape,
    pub surface: SurfaceParams,
}

/// Penetration `δ > 0` and outward unit normal of a point inside `shape`, or `None` if outside.
pub fn penetration(shape: &Shape, p: &Vector3<f64>) -> Option<(f64, Vector3<f64>)> {
    match shape {
        Shape::Plane { point, normal } => {
            let d = -(p - point).dot(normal);
            (d > 0.0).then_some((d, *normal))
        }
        Shape::Box {
            center,
            rotation,
            half_extents,
        } => {
            let local = rotation.tr_mul(&(p - center));
            let mut best: Option<(f64, Vector3<f64>)> = None;
            for k in 0..3 {
                let depth = half_extents[k] - local[k].abs();
                if depth <= 0.0 {
                    return None;
                }
                if best.is_none_or(|(b, _)| depth < b) {
                    let s = if local[k] >= 0.0 { 1.0 } else { -1.0 };
                    best = Some((depth, rotation.column(k) * s));
                }
            }
            best
        }
    }
}

/// The contact at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ContactState {
    /// Any obstacle touched.
    pub active: bool,
    /// Force the environment exerts on the tool, world frame, N.
    pub force_on_tool_world: Vector3<f64>,
    /// Force the tool exerts on the environment, base frame, N (the `F` of the dynamics).
    pub force_on_env_base: Vector3<f64>,
    /// Sum of the normal-force magnitudes, N (what a force set-point is compared with).
    pub normal_force_n: f64,
    /// Largest penetration, m.
    pub penetration_m: f64,
}

/// The obstacles around the arm.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Environment {
    pub obstacles: Vec<Obstacle>,
}

impl Environment {
    pub fn new(obstacles: Vec<Obstacle>) -> Self {
        Self { obstacles }
    }

    /// Contact on the tool point, given its position and velocity in the base frame
    /// (`p_base`, `v_base`: velocity relative to the base) and the base's pose and motion in the
    /// world (`t_world_base`; `v_base_origin_world`, `omega_base_world`: the base's linear and
    /// angular velocity, world frame).
    pub fn evaluate(
        &self,
        p_base: &Vector3<f64>,
        v_base: &Vector3<f64>,
        t_world_base: &Isometry3<f64>,
        v_base_origin_world: &Vector3<f64>,
        omega_base_world: &Vector3<f64>,
    ) -> ContactState {
        let r = t_world_base.rotation.to_rotation_matrix();
        let p_world = t_world_base * nalgebra::Point3::from(*p_base);
        let r_p = r * p_base;
        let v_world = v_base_origin_world + omega_base_world.cross(&r_p) + r * v_base;
        let mut out = ContactState::default();
        let mut f_world = Vector3::zeros();
        for ob in &self.obstacles {
            let (p, v) = match ob.frame {
                ContactFrame::World => (p_world.coords, v_world),
                ContactFrame::Base => (*p_base, *v_base),
            };
            let Some((depth, n)) = penetration(&ob.shape, &p) else {
                continue;
            };
            let s = &ob.surface;
            let rate = -v.dot(&n);
            let fn_mag = (s.stiffness_n_per_m * depth + s.damping_n_s_per_m * rate).max(0.0);
            let vt = v - n * v.dot(&n);
            let vs = s.stick_velocity_m_s.max(1e-9);
            let ft = vt * (-s.friction_coefficient * fn_mag / (vt.norm_squared() + vs * vs).sqrt());
            let f = n * fn_mag + ft;
            let f_w = match ob.frame {
                ContactFrame::World => f,
                ContactFrame::Base => r * f,
            };
            f_world += f_w;
            out.active = true;
            out.normal_force_n += fn_mag;
            out.penetration_m = out.penetration_m.max(depth);
        }
        out.force_on_tool_world = f_world;
        out.force_on_env_base = -(r.transpose() * f_world);
        out
    }
}

/// Rotation from roll, pitch, yaw (Z-Y-X), the convention of the scenario files.
pub fn rpy(r: [f64; 3]) -> Matrix3<f64> {
    Rotation3::from_euler_angles(r[0], r[1], r[2]).into_inner()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wall() -> Environment {
        Environment::new(vec![Obstacle {
            name: "wall".into(),
            frame: ContactFrame::World,
            shape: Shape::Plane {
                point: Vector3::new(1.0, 0.0, 0.0),
                normal: Vector3::new(-1.0, 0.0, 0.0),
            },
            surface: SurfaceParams {
                stiffness_n_per_m: 1000.0,
                damping_n_s_per_m: 10.0,
                ..Default::default()
            },
        }])
    }

    #[test]
    fn static_penetration_gives_k_delta() {
        let e = wall();
        let c = e.evaluate(
            &Vector3::new(1.004, 0.0, 0.0),
            &Vector3::zeros(),
            &Isometry3::identity(),
            &Vector3::zeros(),
            &Vector3::zeros(),
        );
        assert!(c.active);
        assert!((c.normal_force_n - 4.0).abs() < 1e-9);
        assert!((c.force_on_env_base.x - 4.0).abs() < 1e-9);
        let free = e.evaluate(
            &Vector3::new(0.99, 0.0, 0.0),
            &Vector3::zeros(),
            &Isometry3::identity(),
            &Vector3::zeros(),
            &Vector3::zeros(),
        );
        assert!(!free.active && free.normal_force_n == 0.0);
    }

    #[test]
    fn leaving_fast_never_pulls_and_friction_opposes_slip() {
        let e = wall();
        let c = e.evaluate(
            &Vector3::new(1.001, 0.0, 0.0),
            &Vector3::new(-1.0, 0.0, 0.0),
            &Isometry3::identity(),
            &Vector3::zeros(),
            &Vector3::zeros(),
        );
        assert_eq!(c.normal_force_n, 0.0);
        let s = e.evaluate(
            &Vector3::new(1.01, 0.0, 0.0),
            &Vector3::new(0.0, 1.0, 0.0),
            &Isometry3::identity(),
            &Vector3::zeros(),
            &Vector3::zeros(),
        );
        assert!((s.normal_force_n - 10.0).abs() < 1e-9);
        assert!(s.force_on_tool_world.y < -2.99 && s.force_on_tool_world.y > -3.0);
    }

    #[test]
    fn box_depth_is_nearest_face() {
        let shape = Shape::Box {
            center: Vector3::zeros(),
            rotation: Matrix3::identity(),
            half_extents: Vector3::new(0.1, 0.2, 0.3),
        };
        let (d, n) = penetration(&shape, &Vector3::new(0.09, 0.0, 0.0)).unwrap();
        assert!((d - 0.01).abs() < 1e-12 && n == Vector3::x());
        assert!(penetration(&shape, &Vector3::new(0.11, 0.0, 0.0)).is_none());
    }
}
