//! Hand-built example arms for tests, benches and examples. They use the Reach Alpha 5 / Bravo 7
//! standard-DH geometry but simplified inertials (a uniform cylinder per link): they are NOT the
//! configured arms (those come from `config/arms/*.toml`).

use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};

use super::types::*;

/// One standard-DH row `Rz(θ) Tz(d) Tx(a) Rx(α)` with `θ = q + theta_offset`.
#[derive(Debug, Clone, Copy)]
pub struct Dh {
    pub d: f64,
    pub theta_offset: f64,
    pub a: f64,
    pub alpha: f64,
}

fn rz(t: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), t),
    )
}

fn after_rz(row: &Dh) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.0, 0.0, row.d),
        UnitQuaternion::identity(),
    ) * Isometry3::from_parts(
        Translation3::new(row.a, 0.0, 0.0),
        UnitQuaternion::identity(),
    ) * Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), row.alpha),
    )
}

/// A uniform solid cylinder from `p0` to `p1` (body frame), radius `r`, density `rho_body`.
pub fn cylinder_body(
    p0: Vector3<f64>,
    p1: Vector3<f64>,
    r: f64,
    mass: f64,
    volume_scale: f64,
) -> BodySpec {
    let d = p1 - p0;
    let len = d.norm();
    let (axis, len) = if len < 1e-9 {
        (Vector3::z(), 0.04)
    } else {
        (d / len, len)
    };
    let center = (p0 + p1) * 0.5;
    let i_ax = 0.5 * mass * r * r;
    let i_tr = mass * (3.0 * r * r + len * len) / 12.0;
    let aat = axis * axis.transpose();
    let inertia = aat * i_ax + (Matrix3::identity() - aat) * i_tr;
    BodySpec {
        mass_kg: mass,
        com_m: center,
        inertia_com_kg_m2: inertia,
        volume_m3: std::f64::consts::PI * r * r * len * volume_scale,
        cob_m: center + Vector3::new(0.0, 0.0, 0.002),
        cylinder: Some(Cylinder {
            radius_m: r,
            length_m: len,
            axis,
            center_m: center,
        }),
    }
}

/// Serial chain from DH rows: `rows[0..n]` are joints, `pre` the fixed rows before the first
/// joint, `post` the fixed rows after the last joint (the tool).
pub fn serial_from_dh(
    pre: &[Dh],
    rows: &[Dh],
    post: &[Dh],
    masses: &[f64],
    radius: f64,
) -> ModelParams {
    let mut base = Isometry3::identity();
    for p in pre {
        base = base * rz(p.theta_offset) * after_rz(p);
    }
    let mut joints = Vec::new();
    for (i, row) in rows.iter().enumerate() {
        let origin = if i == 0 {
            base * rz(row.theta_offset)
        } else {
            after_rz(&rows[i - 1]) * rz(row.theta_offset)
        };
        let next = after_rz(row).translation.vector;
        let m = masses.get(i).copied().unwrap_or(0.2);
        joints.push(JointSpec {
            name: format!("j{i}"),
            kind: JointKind::Revolute,
            parent: if i == 0 { None } else { Some(i - 1) },
            origin,
            bodies: vec![cylinder_body(Vector3::zeros(), next, radius, m, 0.6)],
            friction_viscous: 0.05,
            friction_coulomb: 0.02,
            friction_smoothing_velocity: 0.01,
            armature_kg_m2: 0.001,
        });
    }
    let mut tool = after_rz(&rows[rows.len() - 1]);
    for p in post {
        tool = tool * rz(p.theta_offset) * after_rz(p);
    }
    ModelParams {
        joints,
        tool_parent: rows.len() - 1,
        tool_offset: tool,
        water: WaterParams::fresh(),
        gravity_base_default: Vector3::new(0.0, 0.0, -9.81),
    }
}

const PI: f64 = std::f64::consts::PI;
const FRAC_PI_2: f64 = std::f64::consts::FRAC_PI_2;

/// 4R arm with the Reach Alpha 5 DH geometry (rows 0-3; row 4 fixed to the tool).
pub fn alpha_like() -> ModelParams {
    let rows = [
        Dh {
            d: 0.0462,
            theta_offset: PI,
            a: 0.02,
            alpha: FRAC_PI_2,
        },
        Dh {
            d: 0.0,
            theta_offset: -1.3021582029078473,
            a: 0.1507053084665567,
            alpha: PI,
        },
        Dh {
            d: 0.0,
            theta_offset: -1.3021582029078473,
            a: 0.02,
            alpha: -FRAC_PI_2,
        },
        Dh {
            d: -0.18,
            theta_offset: FRAC_PI_2,
            a: 0.0,
            alpha: FRAC_PI_2,
        },
    ];
    let post = [Dh {
        d: 0.0,
        theta_offset: -FRAC_PI_2,
        a: 0.0,
        alpha: 0.0,
    }];
    serial_from_dh(&[], &rows, &post, &[0.161, 0.38, 0.142, 0.355], 0.02)
}

/// 6R arm with the Reach Bravo 7 DH geometry (row 0 fixed in the base, rows 1-6 joints, row 7 tool).
pub fn bravo_like() -> ModelParams {
    let pre = [Dh {
        d: 0.04145,
        theta_offset: 0.0,
        a: 0.0675,
        alpha: PI,
    }];
    let rows = [
        Dh {
            d: -0.11748,
            theta_offset: PI,
            a: 0.046,
            alpha: -FRAC_PI_2,
        },
        Dh {
            d: 0.0,
            theta_offset: -1.5529146823704638,
            a: 0.290816493514381,
            alpha: 0.0,
        },
        Dh {
            d: 0.0,
            theta_offset: -1.5886779712193293,
            a: 0.0408,
            alpha: -FRAC_PI_2,
        },
        Dh {
            d: -0.16026,
            theta_offset: PI,
            a: 0.0408,
            alpha: -FRAC_PI_2,
        },
        Dh {
            d: 0.0,
            theta_offset: 0.0,
            a: 0.0408,
            alpha: -FRAC_PI_2,
        },
        Dh {
            d: -0.22416,
            theta_offset: 0.0,
            a: 0.0,
            alpha: FRAC_PI_2,
        },
    ];
    let post = [Dh {
        d: 0.0,
        theta_offset: -FRAC_PI_2,
        a: 0.12,
        alpha: 0.0,
    }];
    serial_from_dh(
        &pre,
        &rows,
        &post,
        &[1.55, 1.98, 1.33, 1.33, 0.97, 1.73],
        0.045,
    )
}

/// Planar arm in the base x-y plane: revolute joints about z, link lengths `l`, a point-like mass
/// `m[i]` at the end of each link (tiny inertia), no hydrodynamic shape, no friction, no armature.
pub fn planar(l: &[f64], m: &[f64]) -> ModelParams {
    let mut joints = Vec::new();
    for i in 0..l.len() {
        let origin = if i == 0 {
            Isometry3::identity()
        } else {
            Isometry3::translation(l[i - 1], 0.0, 0.0)
        };
        joints.push(JointSpec {
            name: format!("p{i}"),
            kind: JointKind::Revolute,
            parent: if i == 0 { None } else { Some(i - 1) },
            origin,
            bodies: vec![BodySpec {
                mass_kg: m[i],
                com_m: Vector3::new(l[i], 0.0, 0.0),
                inertia_com_kg_m2: Matrix3::zeros(),
                volume_m3: 0.0,
                cob_m: Vector3::new(l[i], 0.0, 0.0),
                cylinder: None,
            }],
            friction_viscous: 0.0,
            friction_coulomb: 0.0,
            friction_smoothing_velocity: 0.0,
            armature_kg_m2: 0.0,
        });
    }
    let n = l.len();
    ModelParams {
        joints,
        tool_parent: n - 1,
        tool_offset: Isometry3::translation(l[n - 1], 0.0, 0.0),
        water: WaterParams::fresh(),
        gravity_base_default: Vector3::new(0.0, -9.81, 0.0),
    }
}
