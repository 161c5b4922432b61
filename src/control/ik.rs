//! Inverse kinematics: damped least squares on the model's FK and Jacobian, the two-level
//! position-first variant for arms with fewer than six joints, and a rotation error that is
//! robust at the identity and at a half turn.

// Joint loops index several parallel fixed-size arrays at once.
#![allow(clippy::needless_range_loop)]

use nalgebra::{Matrix3, Matrix6, SMatrix, Vector3, Vector6};

use crate::joints::JointLimits;
use crate::model::{Jacobian, JointMatrix, Model, ModelError, Workspace, MAX_DOF};

/// How a tool target's orientation (`tool_rpy_rad`) is treated by the IK.
///
/// - `full`: position and orientation together, one 6-D least-squares task (the orientation
///   error weighted by [`IkOptions::orientation_weight_m_per_rad`]). Needs 6 joints: an arm with
///   fewer cannot reach an arbitrary 6-D pose and the least-squares compromise would move the
///   tool point off its target.
/// - `position_first`: the position is the primary task; the orientation is a secondary task
///   solved only in the null space of the position Jacobian, so it never costs position accuracy.
///   On the 4-joint Alpha 5 that leaves the wrist roll (B) free to match the target's roll as
///   well as it can; the approach direction follows from where the tool point is.
/// - `free`: the orientation is ignored (position-only IK).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OrientationMode {
    Full,
    PositionFirst,
    Free,
}

impl OrientationMode {
    pub fn as_str(&self) -> &'static str {
        match self {
            OrientationMode::Full => "full",
            OrientationMode::PositionFirst => "position_first",
            OrientationMode::Free => "free",
        }
    }
}

/// Options of the damped-least-squares IK.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkOptions {
    pub max_iterations: usize,
    /// Damping λ, m (rad).
    pub damping: f64,
    /// Largest joint step per iteration, rad.
    pub max_step_rad: f64,
    pub position_tolerance_m: f64,
    pub orientation_tolerance_rad: f64,
    /// Weight of the orientation error against the position error, m/rad (`full` only).
    pub orientation_weight_m_per_rad: f64,
    /// How a target rotation is treated (see [`OrientationMode`]); `Free` ignores it.
    pub orientation: OrientationMode,
}

impl Default for IkOptions {
    fn default() -> Self {
        Self {
            max_iterations: 200,
            damping: 0.02,
            max_step_rad: 0.2,
            position_tolerance_m: 1e-4,
            orientation_tolerance_rad: 1e-3,
            orientation_weight_m_per_rad: 0.2,
            orientation: OrientationMode::Full,
        }
    }
}

/// Result of an IK solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkSolution {
    pub q: [f64; MAX_DOF],
    pub position_error_m: f64,
    pub orientation_error_rad: f64,
    pub iterations: usize,
    pub converged: bool,
}

/// Damped least squares on the model's FK/Jacobian (base frame): `Δq = Jᵀ (J Jᵀ + λ² I)⁻¹ e`,
/// position only when `target_rotation` is `None` or `opt.orientation` is
/// [`OrientationMode::Free`]; joints are clamped to their position limits (`limits[k]` for joint
/// `k`; a joint past the slice's end is free).
///
/// With [`OrientationMode::PositionFirst`] and a target rotation, each step is the two-level task-priority
/// update `Δq = J_p# e_p + N (J_o N)# (e_o − J_o J_p# e_p)`, `N = I − J_p# J_p`, with `#` the
/// damped pseudo-inverse `Jᵀ (J Jᵀ + λ² I)⁻¹`: the orientation only uses the motion that leaves the
/// tool point where it is. It then converges when the position does and the orientation stops
/// improving (its residual is what the arm cannot do).
pub fn ik_dls(
    model: &Model,
    ws: &mut Workspace,
    q_init: &[f64],
    target_position: &Vector3<f64>,
    target_rotation: Option<&Matrix3<f64>>,
    limits: &[JointLimits],
    opt: &IkOptions,
) -> Result<IkSolution, ModelError> {
    let target_rotation = match opt.orientation {
        OrientationMode::Free => None,
        _ => target_rotation,
    };
    let n = model.dof();
    let mut q = [0.0; MAX_DOF];
    q[..n].copy_from_slice(&q_init[..n.min(q_init.len())]);
    let mut jac = Jacobian::zeros();
    let mut sol = IkSolution {
        q,
        position_error_m: f64::INFINITY,
        orientation_error_rad: 0.0,
        iterations: 0,
        converged: false,
    };
    let wo = opt.orientation_weight_m_per_rad;
    for it in 0..=opt.max_iterations {
        let pose = model.tool_jacobian(&q[..n], ws, &mut jac)?;
        let ep = target_position - pose.translation;
        let eo = match target_rotation {
            Some(rt) => rotation_error(&(rt * pose.rotation.transpose())),
            None => Vector3::zeros(),
        };
        sol = IkSolution {
            q,
            position_error_m: ep.norm(),
            orientation_error_rad: eo.norm(),
            iterations: it,
            converged: false,
        };
        if ep.norm() < opt.position_tolerance_m && eo.norm() < opt.orientation_tolerance_rad {
            sol.converged = true;
            return Ok(sol);
        }
        if it == opt.max_iterations {
            break;
        }
        if opt.orientation == OrientationMode::PositionFirst && target_rotation.is_some() {
            let dq = priority_step(&jac, n, &ep, &eo, opt.damping);
            let big = (0..n).map(|k| dq[k].abs()).fold(0.0, f64::max);
            let s = if big > opt.max_step_rad {
                opt.max_step_rad / big
            } else {
                1.0
            };
            for k in 0..n {
                q[k] += dq[k] * s;
                if let Some(l) = limits.get(k) {
                    q[k] = l.clamp_position(q[k]);
                }
            }
            if ep.norm() < opt.position_tolerance_m && big * s < 1e-7 {
                // the orientation has settled on what the null space allows
                let pose = model.forward_kinematics(&q[..n], ws)?;
                let eo = target_rotation.map_or(Vector3::zeros(), |rt| {
                    rotation_error(&(rt * pose.rotation.transpose()))
                });
                sol = IkSolution {
                    q,
                    position_error_m: (target_position - pose.translation).norm(),
                    orientation_error_rad: eo.norm(),
                    iterations: it + 1,
                    converged: true,
                };
                return Ok(sol);
            }
            continue;
        }
        let e = Vector6::new(ep.x, ep.y, ep.z, eo.x * wo, eo.y * wo, eo.z * wo);
        let mut jw = jac;
        for c in 0..n {
            for r in 3..6 {
                jw[(r, c)] *= if target_rotation.is_some() { wo } else { 0.0 };
            }
        }
        let mut a: Matrix6<f64> = jw * jw.transpose();
        let lam2 = opt.damping * opt.damping;
        for r in 0..6 {
            a[(r, r)] += lam2;
        }
        let Some(y) = a.cholesky().map(|c| c.solve(&e)) else {
            break;
        };
        let dq = jw.transpose() * y;
        let big = (0..n).map(|k| dq[k].abs()).fold(0.0, f64::max);
        let s = if big > opt.max_step_rad {
            opt.max_step_rad / big
        } else {
            1.0
        };
        for k in 0..n {
            q[k] += dq[k] * s;
            if let Some(l) = limits.get(k) {
                q[k] = l.clamp_position(q[k]);
            }
        }
    }
    Ok(sol)
}

/// One task-priority step (see [`ik_dls`]): position primary, orientation in its null space.
fn priority_step(
    jac: &Jacobian,
    n: usize,
    ep: &Vector3<f64>,
    eo: &Vector3<f64>,
    damping: f64,
) -> [f64; MAX_DOF] {
    type J3 = SMatrix<f64, 3, MAX_DOF>;
    let lam2 = damping * damping;
    let jp: J3 = jac.fixed_rows::<3>(0).into_owned();
    let jo: J3 = jac.fixed_rows::<3>(3).into_owned();
    // damped pseudo-inverse of a 3 x n task; None when the damped Gram matrix is not SPD
    let pinv = |j: &J3| -> Option<SMatrix<f64, MAX_DOF, 3>> {
        let mut a: Matrix3<f64> = j * j.transpose();
        for r in 0..3 {
            a[(r, r)] += lam2;
        }
        a.cholesky().map(|c| j.transpose() * c.inverse())
    };
    let mut out = [0.0; MAX_DOF];
    let Some(jp_pinv) = pinv(&jp) else {
        return out;
    };
    let dq1 = jp_pinv * ep;
    // the EXACT null space of the position task (from its SVD): the damped inverse's own
    // projector would leak the secondary task into the position
    let mut null = JointMatrix::identity();
    let svd = jp.svd(false, true);
    if let Some(vt) = svd.v_t {
        let smax = svd.singular_values.max();
        for (i, sv) in svd.singular_values.iter().enumerate() {
            if *sv > 1e-9 * smax.max(1e-12) {
                let v = vt.row(i).transpose();
                null -= v * v.transpose();
            }
        }
    }
    // joints past n do not exist
    for r in n..MAX_DOF {
        for c in 0..MAX_DOF {
            null[(r, c)] = 0.0;
            null[(c, r)] = 0.0;
        }
    }
    let jo_n: J3 = jo * null;
    let dq = match pinv(&jo_n) {
        Some(p) => dq1 + null * (p * (eo - jo * dq1)),
        None => dq1,
    };
    for k in 0..n {
        out[k] = if dq[k].is_finite() { dq[k] } else { 0.0 };
    }
    out
}

/// The rotation vector (axis × angle, rad) of a rotation matrix `r`, robust near the identity,
/// where `acos` of a trace rounded past 3 would give NaN: the angle is
/// `atan2(|v|, (tr r − 1) / 2)` with `v` the axial vector of `(r − rᵀ) / 2` (`sin θ` × axis).
pub fn rotation_error(r: &Matrix3<f64>) -> Vector3<f64> {
    let v = 0.5
        * Vector3::new(
            r[(2, 1)] - r[(1, 2)],
            r[(0, 2)] - r[(2, 0)],
            r[(1, 0)] - r[(0, 1)],
        );
    let c = (0.5 * (r.trace() - 1.0)).clamp(-1.0, 1.0);
    let s = v.norm();
    let theta = s.atan2(c);
    if s > 1e-6 {
        v * (theta / s)
    } else if c > 0.0 {
        // θ ≈ sin θ
        v
    } else {
        // near a half turn: the axis from the symmetric part, r ≈ 2 a aᵀ − I
        let d = Vector3::new(r[(0, 0)], r[(1, 1)], r[(2, 2)]);
        let k = d.imax();
        let mut a = Vector3::zeros();
        a[k] = (0.5 * (d[k] + 1.0)).max(0.0).sqrt();
        if a[k] < 1e-12 {
            return Vector3::zeros();
        }
        for i in 0..3 {
            if i != k {
                a[i] = 0.25 * (r[(i, k)] + r[(k, i)]) / a[k];
            }
        }
        a.normalize() * theta
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::sample::bravo_like;
    use nalgebra::Rotation3;

    #[test]
    fn rotation_error_is_the_rotation_vector_everywhere() {
        for angle in [0.0, 1e-9, 1e-4, 0.7, 2.0, std::f64::consts::PI - 1e-7] {
            let axis = Vector3::new(0.3, -0.5, 0.8).normalize();
            let r = Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), angle);
            let e = rotation_error(r.matrix());
            assert!(e.iter().all(|x| x.is_finite()));
            assert!((e.norm() - angle).abs() < 1e-6, "{angle}: {}", e.norm());
            if angle > 1e-6 {
                assert!((e.normalize() - axis).norm() < 1e-5, "{angle}: {e}");
            }
        }
    }

    #[test]
    fn ik_reaches_a_pose_the_arm_can_take_and_respects_limits() {
        let model = Model::new(&bravo_like()).unwrap();
        let mut ws = model.workspace();
        let q_goal = [0.3, 0.9, 1.2, -0.4, 0.6, 0.2];
        let goal = model.forward_kinematics(&q_goal, &mut ws).unwrap();
        let q0 = [0.1, 1.0, 1.0, 0.0, 0.3, 0.0];
        let opt = IkOptions::default();
        let sol = ik_dls(
            &model,
            &mut ws,
            &q0,
            &goal.translation,
            Some(&goal.rotation),
            &[],
            &opt,
        )
        .unwrap();
        assert!(sol.converged, "{sol:?}");
        assert!(sol.position_error_m < 1e-4 && sol.orientation_error_rad < 1e-3);
        // position only, with joint 0 pinned by its limits: the limit holds
        let lim = [JointLimits::default().with_position(0.1, 0.1)];
        let free = IkOptions {
            orientation: OrientationMode::Free,
            ..opt
        };
        let sol = ik_dls(
            &model,
            &mut ws,
            &q0,
            &goal.translation,
            Some(&goal.rotation),
            &lim,
            &free,
        )
        .unwrap();
        assert_eq!(sol.q[0], 0.1);
        assert_eq!(sol.orientation_error_rad, 0.0, "free ignores the rotation");
    }
}
