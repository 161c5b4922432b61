//! The built-in joint-space controller of the sim-only demo, and a damped-least-squares IK.
//!
//! [`HoldController`]: `τ = Kp (q* − q) − Kd q̇ + Ki ∫(q* − q) + ĝ(q)`, with `ĝ` the gravity and
//! buoyancy torques of the CONTROLLER's (nominal) model for the gravity the vehicle attitude gives,
//! converted to motor currents with the nominal torque constants and clamped. It runs at the
//! controller's rate on measured (quantised, delayed) states and commands currents, so it works
//! through `JointCommand::Current` on the real driver.

// Joint loops index several parallel fixed-size arrays at once.
#![allow(clippy::needless_range_loop)]

use nalgebra::{Matrix3, Matrix6, SMatrix, Vector3, Vector6};
use serde::Deserialize;

use mavarm::model::{
    Jacobian, JointMatrix, Model, ModelError, ModelParams, Terms, Workspace, MAX_DOF,
};

use crate::plant::ActuatorSpec;

/// Per-joint gains, N·m/rad, N·m·s/rad, N·m/(rad·s), and the integral's torque limit, N·m.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HoldGains {
    pub kp: [f64; MAX_DOF],
    pub kd: [f64; MAX_DOF],
    pub ki: [f64; MAX_DOF],
    pub integral_limit_nm: [f64; MAX_DOF],
}

/// Joint PD + integral + model gravity/buoyancy compensation, outputting motor currents.
#[derive(Debug, Clone)]
pub struct HoldController {
    model: Model,
    ws: Workspace,
    n: usize,
    torque_per_amp: [f64; MAX_DOF],
    current_max: [f64; MAX_DOF],
    effort_max: [f64; MAX_DOF],
    gains: HoldGains,
    integral: [f64; MAX_DOF],
    last_t: Option<f64>,
    gravity_base: Vector3<f64>,
    terms: Terms,
}

impl HoldController {
    /// From the controller's nominal model and actuator constants, with gains from
    /// [`HoldController::auto_gains`] at `q_ref` unless given.
    pub fn new(
        nominal: &ModelParams,
        actuators: &[ActuatorSpec],
        q_ref: &[f64],
        gains: Option<HoldGains>,
    ) -> Result<Self, ModelError> {
        let model = Model::new(nominal)?;
        let n = model.dof();
        if actuators.len() != n || q_ref.len() != n {
            return Err(ModelError::Dimension {
                what: "actuators / q_ref",
                expected: n,
                got: actuators.len().min(q_ref.len()),
            });
        }
        let mut ws = model.workspace();
        let gains = match gains {
            Some(g) => g,
            None => Self::auto_gains(&model, &mut ws, q_ref, actuators)?,
        };
        let mut tpa = [1.0; MAX_DOF];
        let mut imax = [0.0; MAX_DOF];
        let mut emax = [0.0; MAX_DOF];
        for (k, a) in actuators.iter().enumerate() {
            tpa[k] = if a.torque_per_amp_nm_per_a > 0.0 {
                a.torque_per_amp_nm_per_a
            } else {
                1.0
            };
            imax[k] = a.current_max_a;
            emax[k] = a.effort_max_nm;
        }
        Ok(Self {
            gravity_base: nominal.gravity_base_default,
            model,
            ws,
            n,
            torque_per_amp: tpa,
            current_max: imax,
            effort_max: emax,
            gains,
            integral: [0.0; MAX_DOF],
            last_t: None,
            terms: Terms {
                gravity: true,
                buoyancy: true,
                ..Terms::none()
            },
        })
    }

    /// Gains placing each joint near 4 Hz with ζ ≈ 0.8 on the nominal M's diagonal (with added
    /// mass), with a stiffness floor of 40 N·m/rad (light wrist joints are friction-dominated),
    /// `Ki = Kp · 1 /s` and an integral limit of half the joint's effort.
    pub fn auto_gains(
        model: &Model,
        ws: &mut Workspace,
        q_ref: &[f64],
        actuators: &[ActuatorSpec],
    ) -> Result<HoldGains, ModelError> {
        let mut m = JointMatrix::zeros();
        model.mass_matrix(q_ref, Terms::all(), ws, &mut m)?;
        let w = std::f64::consts::TAU * 4.0;
        let mut g = HoldGains {
            kp: [0.0; MAX_DOF],
            kd: [0.0; MAX_DOF],
            ki: [0.0; MAX_DOF],
            integral_limit_nm: [0.0; MAX_DOF],
        };
        for k in 0..model.dof() {
            let mk = m[(k, k)].max(1e-4);
            let kp = (mk * w * w).max(40.0);
            g.kp[k] = kp;
            g.kd[k] = 2.0 * 0.8 * (kp * mk).sqrt();
            g.ki[k] = kp;
            g.integral_limit_nm[k] = 0.5 * actuators.get(k).map_or(10.0, |a| a.effort_max_nm);
        }
        Ok(g)
    }

    pub fn gains(&self) -> &HoldGains {
        &self.gains
    }
    /// Gravity in the base frame (from the vehicle attitude), m/s².
    pub fn set_gravity_base(&mut self, g: Vector3<f64>) {
        self.gravity_base = g;
    }
    /// Forget the integral and the time base.
    pub fn reset(&mut self) {
        self.integral = [0.0; MAX_DOF];
        self.last_t = None;
    }

    /// Joint torques, N·m (the first n entries).
    pub fn torques(
        &mut self,
        t_s: f64,
        q_meas: &[f64],
        qd_meas: &[f64],
        target: &[f64],
    ) -> [f64; MAX_DOF] {
        let n = self.n;
        let mut out = [0.0; MAX_DOF];
        if q_meas.len() < n || qd_meas.len() < n || target.len() < n {
            return out;
        }
        let dt = self.last_t.map_or(0.0, |l| (t_s - l).clamp(0.0, 0.1));
        self.last_t = Some(t_s);
        let mut g = [0.0; MAX_DOF];
        if self
            .model
            .gravity_torques(
                &q_meas[..n],
                &self.gravity_base,
                self.terms,
                &mut self.ws,
                &mut g[..n],
            )
            .is_err()
        {
            g = [0.0; MAX_DOF];
        }
        for k in 0..n {
            let e = target[k] - q_meas[k];
            let lim = self.gains.integral_limit_nm[k];
            self.integral[k] = (self.integral[k] + self.gains.ki[k] * e * dt).clamp(-lim, lim);
            let tau =
                self.gains.kp[k] * e - self.gains.kd[k] * qd_meas[k] + self.integral[k] + g[k];
            out[k] = if tau.is_finite() {
                tau.clamp(-self.effort_max[k], self.effort_max[k])
            } else {
                0.0
            };
        }
        out
    }

    /// Motor currents, A (the first n entries), for `JointCommand::Current`.
    pub fn currents(
        &mut self,
        t_s: f64,
        q_meas: &[f64],
        qd_meas: &[f64],
        target: &[f64],
    ) -> [f64; MAX_DOF] {
        let tau = self.torques(t_s, q_meas, qd_meas, target);
        let mut i = [0.0; MAX_DOF];
        for k in 0..self.n {
            i[k] =
                (tau[k] / self.torque_per_amp[k]).clamp(-self.current_max[k], self.current_max[k]);
        }
        i
    }
}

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
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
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
    /// With a target rotation: `true` solves it as a secondary task in the position's null space
    /// ([`OrientationMode::PositionFirst`]), `false` as one weighted 6-D task
    /// ([`OrientationMode::Full`]).
    pub position_first: bool,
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
            position_first: false,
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
/// position only when `target_rotation` is `None`; joints are clamped to `limits` (None = free).
///
/// With `opt.position_first` and a target rotation, each step is the two-level task-priority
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
    limits: &[Option<(f64, f64)>],
    opt: &IkOptions,
) -> Result<IkSolution, ModelError> {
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
        if opt.position_first && target_rotation.is_some() {
            let dq = priority_step(&jac, n, &ep, &eo, opt.damping);
            let big = (0..n).map(|k| dq[k].abs()).fold(0.0, f64::max);
            let s = if big > opt.max_step_rad {
                opt.max_step_rad / big
            } else {
                1.0
            };
            for k in 0..n {
                q[k] += dq[k] * s;
                if let Some(Some((lo, hi))) = limits.get(k) {
                    q[k] = q[k].clamp(*lo, *hi);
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
            if let Some(Some((lo, hi))) = limits.get(k) {
                q[k] = q[k].clamp(*lo, *hi);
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
