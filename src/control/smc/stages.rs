//! The stages of one update, in the order [`Smc`](super::Smc) runs them: each reads what the
//! earlier ones left in [`SmcData`] (and the law's [`SmcState`]) and writes its own part.
//!
//! 1. [`model_terms`]: Jacobian, mass matrix, bias, `J̇q̇` and the tool's twist at (q, q̇).
//! 2. [`force_estimate`]: the contact force, tared, carried on by the contact spring.
//! 3. [`reference`]: the tool target.
//! 4. [`force_loop`]: the force PI's offset of the reference along the force direction, and
//!    [`blind_bound`]: its bound while the sensorless estimate is blind.
//! 5. [`errors`]: the task error e and its rate ė; [`singularity`]: the DLS factor and the
//!    singular hold.
//! 6. [`sliding_surface`]: s and V; [`robust_demand`]: the robust and adaptive terms and the
//!    task acceleration demand; [`resolve`] (or [`follow_joints`] while singular): the joint
//!    acceleration and reference velocity through J# and the null space.
//! 7. [`equivalent_control`] (torques) or [`velocity_command`] (joint velocities).

// Joint and task loops index several parallel fixed-size arrays at once.
#![allow(clippy::needless_range_loop)]

use nalgebra::{Cholesky, Const, Vector3, Vector6};

use crate::joints::JointVec;
use crate::model::{BaseMotion, Model, Pose, Twist, Workspace, MAX_DOF};

use super::super::common::{LawTerms, ToolTarget};
use super::super::dls::{dls_factor, Dls};
use super::super::observer::{
    ContactSpring, ForceEstimator, ForceTare, SpringParams, BLIND_VISIBILITY,
};
use super::super::{
    rotation_error, ControlError, ForceSetpoint, ForceSource, Setpoint, SurfaceFrame, ToolWrench,
};
use super::gains::{robust_term, Actuation, SmcGains};

/// What the law carries from one cycle to the next.
#[derive(Debug, Clone)]
pub(super) struct SmcState {
    /// The force PI's integral, m along the force direction.
    pub force_integral_m: f64,
    /// The last force direction (the offset bleeds away along it without a target).
    pub force_dir: Vector3<f64>,
    /// The push through the contact filter ([`SmcGains::contact_filter_s`]), N.
    pub push_filtered: f64,
    pub spring: ContactSpring,
    pub tare: ForceTare,
    /// The DLS's warm start for the extreme eigenvectors.
    pub eig_warm: [Vector6<f64>; 2],
    /// The model-error estimate d̂.
    pub adaptive: [f64; 6],
    pub singular: bool,
    /// Where the joints were when the singular region was entered.
    pub hold_q: [f64; MAX_DOF],
    /// The joints given their breakaway excess in the last cycle.
    pub breakaway_given: [bool; MAX_DOF],
    /// What the current blind spell keeps ([`blind_bound`]); none while the estimate sees.
    pub blind: Option<BlindHold>,
    /// How long the estimate has seen again since it was blind, s.
    pub seen_again_s: f64,
}

impl Default for SmcState {
    fn default() -> Self {
        Self {
            force_integral_m: 0.0,
            force_dir: Vector3::zeros(),
            push_filtered: 0.0,
            spring: ContactSpring::default(),
            tare: ForceTare::default(),
            eig_warm: [Vector6::zeros(); 2],
            adaptive: [0.0; 6],
            singular: false,
            hold_q: [0.0; MAX_DOF],
            breakaway_given: [false; MAX_DOF],
            blind: None,
            seen_again_s: 0.0,
        }
    }
}

/// One cycle's intermediate values, preallocated with the law (no stage allocates).
#[derive(Debug, Clone)]
pub(super) struct SmcData {
    pub terms: LawTerms,
    pub pose: Pose,
    pub jdqd: Twist,
    /// The tool's twist `J q̇`.
    pub twist: Vector6<f64>,
    /// The contact force (the environment's on the tool), N, and where it came from.
    pub f_env: Vector3<f64>,
    pub source: ForceSource,
    /// How much of a force along the target's direction the estimate can see (1 without one).
    pub seen: f64,
    /// How far the contact spring moved the push, N.
    pub spring_n: f64,
    /// How fast the base carries the surface into the tool along the force direction, m/s
    /// (for a surface fixed to the earth with the base's velocity known; else 0).
    pub surface_rate_m_s: f64,
    pub target: ToolTarget,
    /// The task's dimension, 3 or 6.
    pub m: usize,
    /// The estimated push along the force direction, N.
    pub push: f64,
    /// The contact force fed forward in the equivalent control, N.
    pub comp: Vector3<f64>,
    pub in_contact: bool,
    /// The force loop's offset along the direction, m, and the reference it gives.
    pub x_f: f64,
    pub x_c: Vector3<f64>,
    /// The task error e, its rate ė, the sliding variable s and V = ½ sᵀ Λ s.
    pub e: [f64; 6],
    pub ed: [f64; 6],
    pub s: [f64; 6],
    pub v_lyap: f64,
    /// The task acceleration demand, less `J̇q̇`.
    pub demand: Vector6<f64>,
    /// The joint reference's velocity (zeros where the setpoint has none).
    pub qd_d: [f64; MAX_DOF],
    /// The joint acceleration q̈* and reference velocity q̇_r.
    pub qdd: [f64; MAX_DOF],
    pub qd_r: [f64; MAX_DOF],
}

impl SmcData {
    pub fn new(n: usize) -> Self {
        Self {
            terms: LawTerms::new(n),
            pose: Pose {
                rotation: nalgebra::Matrix3::identity(),
                translation: Vector3::zeros(),
            },
            jdqd: Twist::zeros(),
            twist: Vector6::zeros(),
            f_env: Vector3::zeros(),
            source: ForceSource::Observer,
            seen: 1.0,
            spring_n: 0.0,
            surface_rate_m_s: 0.0,
            target: ToolTarget {
                position_m: Vector3::zeros(),
                rotation: None,
                velocity_m_s: Vector3::zeros(),
                angular_velocity_rad_s: Vector3::zeros(),
            },
            m: 3,
            push: 0.0,
            comp: Vector3::zeros(),
            in_contact: false,
            x_f: 0.0,
            x_c: Vector3::zeros(),
            e: [0.0; 6],
            ed: [0.0; 6],
            s: [0.0; 6],
            v_lyap: 0.0,
            demand: Vector6::zeros(),
            qd_d: [0.0; MAX_DOF],
            qdd: [0.0; MAX_DOF],
            qd_r: [0.0; MAX_DOF],
        }
    }
}

/// Stage 1: the model's terms at (q, q̇), `J̇q̇` and the tool's twist.
pub(super) fn model_terms(
    model: &Model,
    ws: &mut Workspace,
    q: &[f64],
    qd: &[f64],
    base: &BaseMotion,
    d: &mut SmcData,
) -> Result<(), ControlError> {
    d.pose = d.terms.evaluate(model, ws, q, qd, base)?;
    d.jdqd = model.tool_jdot_qdot(q, qd, ws)?;
    d.twist = d.terms.twist(qd);
    Ok(())
}

/// A force target's direction, when it has one.
fn force_direction(sp: &Setpoint) -> Option<(Vector3<f64>, ForceSetpoint)> {
    match sp.force {
        Some(fs) if fs.direction.norm() > 1e-9 => Some((fs.direction.normalize(), fs)),
        _ => None,
    }
}

/// The measurements the force estimate takes, beside the model's terms.
pub(super) struct Measured<'a> {
    pub qd: &'a [f64],
    pub tau: &'a [f64],
    pub sensor: Option<&'a ToolWrench>,
    pub base: &'a BaseMotion,
}

/// Stage 2: the contact force. The estimator's torque is the measured one (the motor
/// currents through the transmissions) in both actuations: in velocity actuation there is no
/// commanded torque, and the device's velocity loop's current is what the joint applied,
/// which is what the momentum observer and the residual need. The tare tracks the offset in
/// free motion and keeps it with a force target or a contact expected; in contact, without
/// the sensor, the contact spring carries the push on through the tool's motion against the
/// surface while stuck joints hide it.
pub(super) fn force_estimate(
    estimator: &mut ForceEstimator,
    g: &SmcGains,
    st: &mut SmcState,
    d: &mut SmcData,
    sp: &Setpoint,
    meas: &Measured<'_>,
    dt: f64,
) {
    let (f_env, source) = estimator.update(
        &d.terms.estimator_terms(),
        meas.qd,
        meas.tau,
        meas.sensor,
        dt,
    );
    let mut f_env = st.tare.apply(f_env, sp.tracks_tare(), g.tare_time_s, dt);
    let target = force_direction(sp);
    d.seen = match target {
        Some((dir, _)) => estimator.visibility(&d.terms.jac, &dir),
        None => 1.0,
    };
    d.spring_n = 0.0;
    d.surface_rate_m_s = match target {
        Some((dir, fs)) if fs.surface == SurfaceFrame::Earth => {
            dir.dot(&(meas.base.linear_velocity + meas.base.omega.cross(&d.pose.translation)))
        }
        _ => 0.0,
    };
    match target {
        Some((dir, fs))
            if g.contact_spring_time_s > 0.0
                && source != ForceSource::Sensor
                && fs.surface != SurfaceFrame::Unknown
                && st.push_filtered > g.contact_threshold_n.min(0.5 * fs.force_n) =>
        {
            let push = -f_env.dot(&dir);
            // the tool's velocity relative to the surface, base frame: its own, plus the
            // base's for a surface fixed to the earth
            let mut v = d.twist.fixed_rows::<3>(0).into_owned();
            if fs.surface == SurfaceFrame::Earth {
                v += meas.base.linear_velocity + meas.base.omega.cross(&d.pose.translation);
            }
            let params = SpringParams {
                stiffness_n_per_m: g.contact_stiffness_n_per_m,
                time_s: g.contact_spring_time_s,
                max_offset_n: g.contact_spring_max_n,
            };
            let p = st.spring.update(push, dir.dot(&v), d.seen, &params, dt);
            f_env -= dir * (p - push);
            d.spring_n = p - push;
        }
        _ => st.spring.reset(),
    }
    d.f_env = f_env;
    d.source = source;
}

/// Stage 3: the tool target (the setpoint's joints through the forward kinematics when it
/// has no tool target), the task's dimension and the joint reference's velocity.
pub(super) fn reference(
    model: &Model,
    ws: &mut Workspace,
    sp: &Setpoint,
    d: &mut SmcData,
) -> Result<(), ControlError> {
    d.target = ToolTarget::from_setpoint(model, ws, sp)?;
    d.m = d.target.task_dim();
    d.qd_d = [0.0; MAX_DOF];
    for (k, v) in sp.qd.iter().take(model.dof()).enumerate() {
        d.qd_d[k] = *v;
    }
    Ok(())
}

/// Stage 4: the force loop, a PI on the push along the direction d whose output moves the
/// reference along d: `x_c = x_d + x_F d`. Contact is decided on the filtered push; out of
/// contact the integral only creeps (at the search speed at most), blind in contact it runs
/// at `force_blind_rate` of its rate, and without a target it bleeds away.
pub(super) fn force_loop(g: &SmcGains, st: &mut SmcState, d: &mut SmcData, sp: &Setpoint, dt: f64) {
    let bleed = if g.force_bleed_s > 0.0 {
        (-dt / g.force_bleed_s).exp()
    } else {
        0.0
    };
    let lim = g.force_offset_limit_m.abs();
    d.push = 0.0;
    d.comp = Vector3::zeros();
    d.in_contact = false;
    d.x_f = match force_direction(sp) {
        Some((dir, fs)) => {
            st.force_dir = dir;
            let push = -d.f_env.dot(&dir);
            d.push = push;
            let a = if g.contact_filter_s > 0.0 {
                1.0 - (-dt / g.contact_filter_s).exp()
            } else {
                1.0
            };
            st.push_filtered += a * (push - st.push_filtered);
            // above the sensorless estimates' noise (a few newtons in free motion), and below
            // half of a small target
            d.in_contact = st.push_filtered > g.contact_threshold_n.min(0.5 * fs.force_n);
            let e_f = fs.force_n - push;
            // in contact the integral acts at its gain (less while the estimate is blind);
            // out of it it only creeps, at the search speed at most, and only once the target
            // has stopped moving into the surface (a target on its way there is the approach)
            let rate = g.force_ki_m_per_ns * e_f;
            let v = g.force_search_speed_m_s.abs();
            let rate = if d.in_contact {
                let blind = g.force_blind_rate.clamp(0.0, 1.0);
                rate * (blind + (1.0 - blind) * d.seen)
            } else if d.target.velocity_m_s.dot(&dir) < v {
                rate.clamp(-v, v)
            } else {
                0.0
            };
            st.force_integral_m = (st.force_integral_m + rate * dt).clamp(-lim, lim);
            let blind = d.in_contact && d.seen < BLIND_VISIBILITY;
            blind_bound(g, st, d, &dir, e_f, blind, dt);
            // the proportional part grows in with the push (none before the touch, all of it
            // from half the target on): ahead of the contact it would only move the reference
            // k_P F_d past the target, and the tool would touch that much sooner and faster
            let share = if fs.force_n > 0.0 {
                (push / (0.5 * fs.force_n)).clamp(0.0, 1.0)
            } else {
                1.0
            };
            // the estimated push, up to the target, fed forward (it cancels that much of the
            // contact; capped so the feedback can never push harder than asked)
            d.comp = dir
                * (g.contact_compensation.clamp(0.0, 1.0) * push.clamp(0.0, fs.force_n.max(0.0)));
            (share * g.force_kp_m_per_n * e_f + st.force_integral_m).clamp(-lim, lim)
        }
        None => {
            st.push_filtered = 0.0;
            st.blind = None;
            st.force_integral_m *= bleed;
            st.force_integral_m
        }
    };
    d.x_c = d.target.position_m + st.force_dir * d.x_f;
    let dir = st.force_dir;
    cap_reference(st, d, &dir);
}

/// How long the estimate must see again before a blind spell's bound is let go, s: a joint
/// that slips for a cycle or two and sticks again does not start a fresh allowance.
pub(super) const SEEN_AGAIN_S: f64 = 0.2;

/// How much deeper than the push the estimate last asked for the reference may press while
/// the estimate is blind, N (through the design stiffness).
pub(super) const BLIND_MARGIN_N: f64 = 0.5;

/// What a blind spell keeps from the moment it began ([`blind_bound`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct BlindHold {
    /// The force integral then, m.
    pub integral_m: f64,
    /// The deepest the reference may go along the force direction, m (base frame): the
    /// least, over the spell, of the tool's depth plus what the estimate's error asked for
    /// (moved with a surface the base moves against).
    pub cap_m: f64,
}

/// Stage 4b, the force loop's bound while the estimate is blind (in contact, the joints that
/// carry the force held by their friction): what the estimate cannot see, the loop must not
/// turn into a growing push. For as long as a blind spell lasts the reference goes no deeper
/// along the force direction than the shallowest the tool has been in it plus the push the
/// estimate still asks for (`F_d − f`, if short) and [`BLIND_MARGIN_N`], through the design
/// stiffness; the integral moves at most
/// `contact_spring_max_n / contact_stiffness` from where it was (the push stuck joints can
/// hide), so that a stale or carried estimate does not wind it either way. Without the bound
/// the reference stays where the loop last put it while the estimate, stale at the target,
/// cannot say the arm is creeping toward it through stick-slip (the true force rose 0.2-0.8
/// N/s over a 6 s hold on the simulated Bravo 7, 1-1.7 N/s on an independent plant). The
/// bound is let go once the estimate has seen for [`SEEN_AGAIN_S`].
pub(super) fn blind_bound(
    g: &SmcGains,
    st: &mut SmcState,
    d: &SmcData,
    dir: &Vector3<f64>,
    shortfall_n: f64,
    blind: bool,
    dt: f64,
) {
    let k = g.contact_stiffness_n_per_m.max(1.0);
    if !blind {
        if st.blind.is_some() {
            st.seen_again_s += dt.max(0.0);
            if st.seen_again_s >= SEEN_AGAIN_S {
                st.blind = None;
            }
        }
        return;
    }
    st.seen_again_s = 0.0;
    // the cap only tightens: a tool that the surface pushed back (an overshoot settling)
    // or an estimate that rose takes it in, a tool that crept deeper does not move it on;
    // on a surface the base moves against, it moves with the surface
    let cap = d.pose.translation.dot(dir) + (shortfall_n.max(0.0) + BLIND_MARGIN_N) / k;
    let hold = st.blind.get_or_insert(BlindHold {
        integral_m: st.force_integral_m,
        cap_m: cap,
    });
    let shift = d.surface_rate_m_s * dt.max(0.0);
    if shift.is_finite() {
        hold.cap_m -= shift;
    }
    if cap.is_finite() {
        hold.cap_m = hold.cap_m.min(cap);
    }
    let hold = *hold;
    let room = g.contact_spring_max_n.max(0.0) / k;
    if room.is_finite() && hold.integral_m.is_finite() {
        st.force_integral_m = st
            .force_integral_m
            .clamp(hold.integral_m - room, hold.integral_m + room);
    }
}

/// The reference held within a blind spell's cap along `dir` (see [`blind_bound`]), and the
/// force loop's offset with it.
fn cap_reference(st: &SmcState, d: &mut SmcData, dir: &Vector3<f64>) {
    if let Some(hold) = st.blind {
        let over = d.x_c.dot(dir) - hold.cap_m;
        if over > 0.0 && over.is_finite() {
            d.x_c -= dir * over;
            d.x_f -= over;
        }
    }
}

#[cfg(test)]
#[path = "blind_tests.rs"]
mod blind_tests;

/// Stage 5: the task error `e = x_c − x` (and the rotation vector to the orientation target)
/// and its rate `ė = ẋ_d − ẋ`, task rows; rows past the task's dimension zero.
pub(super) fn errors(d: &mut SmcData) {
    d.e = [0.0; 6];
    d.ed = [0.0; 6];
    let ep = d.x_c - d.pose.translation;
    let v_d = d.target.velocity_m_s;
    for i in 0..3 {
        d.e[i] = ep[i];
        d.ed[i] = v_d[i] - d.twist[i];
    }
    if let Some(rd) = d.target.rotation {
        let eo = rotation_error(&(rd * d.pose.rotation.transpose()));
        let w_d = d.target.angular_velocity_rad_s;
        for i in 0..3 {
            d.e[3 + i] = eo[i];
            d.ed[3 + i] = w_d[i] - d.twist[3 + i];
        }
    }
}

/// The DLS factor of the task rows, and the singular hold: task motion stops above the
/// condition limit and resumes below 90% of it; the joints' position on entry is kept.
pub(super) fn singularity(
    g: &SmcGains,
    st: &mut SmcState,
    d: &SmcData,
    n: usize,
    q: &[f64],
) -> Dls {
    let dls = dls_factor(
        &d.terms.jac,
        n,
        d.m,
        g.dls_damping_max,
        g.manipulability_threshold,
        g.damping_condition,
        g.jacobian_length_m,
        Some(&mut st.eig_warm),
    );
    let was = st.singular;
    st.singular = match dls.chol {
        None => true,
        Some(_) if was => dls.condition > 0.9 * g.condition_limit,
        Some(_) => dls.condition > g.condition_limit,
    };
    if st.singular && !was {
        st.hold_q[..n].copy_from_slice(q);
    }
    dls
}

/// Stage 6a: the sliding variable `s = ė + Λ e` and `V = ½ sᵀ Λ s` on the task rows.
pub(super) fn sliding_surface(g: &SmcGains, d: &mut SmcData) {
    d.s = [0.0; 6];
    d.v_lyap = 0.0;
    for i in 0..d.m {
        d.s[i] = d.ed[i] + g.lambda[i] * d.e[i];
        d.v_lyap += 0.5 * g.lambda[i] * d.s[i] * d.s[i];
    }
}

/// Stage 6b: the robust term and the adaptive d̂ (`d̂̇ = Γ Φ sat(s/Φ)`: Γ s inside the layer,
/// rate-capped outside it, so no wind-up while reaching; super-twisting's integral of its
/// smoothed sign), and the task acceleration demand `Λ ė + K_s sat(s/Φ) + d̂ − J̇q̇`. Velocity
/// actuation has no acceleration demand to correct: d̂ stays 0.
pub(super) fn robust_demand(g: &SmcGains, st: &mut SmcState, d: &mut SmcData, dt: f64) {
    d.demand = Vector6::zeros();
    for i in 0..d.m {
        let phi = g.phi[i].max(1e-9);
        let (robust, sign) = robust_term(g.robust, d.s[i] / phi);
        if g.actuation == Actuation::Torque {
            st.adaptive[i] = (st.adaptive[i] + g.adapt_rate[i] * phi * sign * dt)
                .clamp(-g.adapt_limit[i], g.adapt_limit[i]);
        }
        d.demand[i] = g.lambda[i] * d.ed[i] + g.k_s[i] * robust + st.adaptive[i] - d.jdqd[i];
    }
}

/// Stage 6c: the joint acceleration `q̈* = J# a + (I − J#J) q̈_p` and the reference velocity
/// `q̇_r = J# ẋ_r + (I − J#J) q̇_p` (`ẋ_r = ẋ_d + Λ e`, so that `J q̇_r − ẋ = s`), the
/// posture's acceleration and velocity projected into the task's null space.
pub(super) fn resolve(
    g: &SmcGains,
    d: &mut SmcData,
    chol: &Cholesky<f64, Const<6>>,
    sp: &Setpoint,
    n: usize,
    q: &[f64],
    qd: &[f64],
) {
    let m = d.m;
    let jac = &d.terms.jac;
    let w_p = g.posture_kp.max(0.0).sqrt();
    let y = chol.solve(&d.demand);
    // posture acceleration and velocity, projected into the null space:
    // q̈_p − J#(J q̈_p), q̇_p − J#(J q̇_p)
    let mut qp = [0.0; MAX_DOF];
    let mut vp = [0.0; MAX_DOF];
    for k in 0..n {
        qp[k] = g.posture_kp * (sp.q[k] - q[k]) - g.posture_kd * qd[k];
        vp[k] = d.qd_d[k] + w_p * (sp.q[k] - q[k]);
    }
    let mut jqp = Vector6::zeros();
    let mut xr = Vector6::zeros();
    for i in 0..m {
        jqp[i] = (0..n).map(|k| jac[(i, k)] * qp[k]).sum();
        // ẋ_r − J q̇_p: s = ẋ_r − ẋ
        xr[i] = d.s[i] + d.twist[i] - (0..n).map(|k| jac[(i, k)] * vp[k]).sum::<f64>();
    }
    let yp = chol.solve(&jqp);
    let yr = chol.solve(&xr);
    for k in 0..n {
        let mut v = qp[k];
        let mut w = vp[k];
        for i in 0..m {
            v += jac[(i, k)] * (y[i] - yp[i]);
            w += jac[(i, k)] * yr[i];
        }
        d.qdd[k] = v;
        d.qd_r[k] = w;
    }
}

/// Stage 6c while singular: no task-space motion. The joints follow the joint-space
/// reference (the posture, or the IK's solution of the task), which leads out of the
/// singular region; without one, they hold where they were when it was entered. There is no
/// sliding variable: s and V are zero.
pub(super) fn follow_joints(
    g: &SmcGains,
    st: &SmcState,
    d: &mut SmcData,
    sp: &Setpoint,
    n: usize,
    q: &[f64],
    qd: &[f64],
) {
    d.s = [0.0; 6];
    d.v_lyap = 0.0;
    let follow = sp.q.len() == n && sp.q.is_finite();
    for k in 0..n {
        let (r, v) = if follow {
            (sp.q[k], d.qd_d[k])
        } else {
            (st.hold_q[k], 0.0)
        };
        d.qdd[k] = g.posture_kp * (r - q[k]) - g.posture_kd * qd[k];
        d.qd_r[k] = v + g.lambda[0] * (r - q[k]);
    }
}

/// The model's friction torques at the reference velocity `qd_r`, the Coulomb level behind a
/// smooth sign of width `smoothing` (or the model's own, if wider).
pub(super) fn friction_at_reference(model: &Model, qd_r: &[f64], smoothing: f64, out: &mut [f64]) {
    for (i, j) in model.params().joints.iter().enumerate().take(out.len()) {
        let mut t = j.friction_viscous * qd_r[i];
        let w = smoothing.max(j.friction_smoothing_velocity);
        if j.friction_coulomb > 0.0 && w > 0.0 && w.is_finite() {
            t += j.friction_coulomb * (qd_r[i] / w).tanh();
        }
        out[i] = t;
    }
}

/// A stuck joint (slower than the breakaway velocity) that the reference moves gets its
/// breakaway torque above the Coulomb level, in the reference's direction (every other cycle
/// when pulsed).
pub(super) fn breakaway(
    model: &Model,
    g: &SmcGains,
    st: &mut SmcState,
    excess_nm: &[f64; MAX_DOF],
    qd: &[f64],
    qd_r: &[f64],
    fr: &mut [f64],
) {
    if g.breakaway_velocity_rad_s <= 0.0 {
        return;
    }
    for k in 0..fr.len() {
        let w = g
            .friction_smoothing_rad_s
            .max(model.params().joints[k].friction_smoothing_velocity);
        let stuck = qd[k].abs() < g.breakaway_velocity_rad_s && w > 0.0;
        let give = stuck && !(g.breakaway_pulsed && st.breakaway_given[k]);
        if give {
            fr[k] += excess_nm[k] * (qd_r[k] / w).tanh();
        }
        st.breakaway_given[k] = give;
    }
}

/// Stage 7 (torque actuation): `τ = M̂ q̈* + ĥ_nf + f̂(q̇_r) + J_vᵀ f̂_n`. The friction at q̇_r,
/// not at the measured q̇: the compensation then leaves the plant's own (large) viscous
/// friction acting on `s_q = q̇_r − q̇` as damping instead of cancelling it against a measured
/// velocity. Returns whether the torques are finite.
pub(super) fn equivalent_control(
    model: &Model,
    g: &SmcGains,
    st: &mut SmcState,
    d: &SmcData,
    excess_nm: &[f64; MAX_DOF],
    qd: &[f64],
    torque: &mut JointVec,
) -> bool {
    let n = qd.len();
    let mut fr = [0.0; MAX_DOF];
    friction_at_reference(
        model,
        &d.qd_r[..n],
        g.friction_smoothing_rad_s,
        &mut fr[..n],
    );
    breakaway(model, g, st, excess_nm, qd, &d.qd_r[..n], &mut fr[..n]);
    let (jac, mass) = (&d.terms.jac, &d.terms.mass);
    for k in 0..n {
        let mut t = d.terms.h_nf[k] + fr[k];
        for j in 0..n {
            t += mass[(k, j)] * d.qdd[j];
        }
        // cancel the estimated normal contact force (up to F_d): τ += J_vᵀ f̂ d
        t += (0..3).map(|r| jac[(r, k)] * d.comp[r]).sum::<f64>();
        torque[k] = t;
    }
    torque.is_finite()
}

/// Stage 7 (velocity actuation): the reference velocity itself is the command (the task's
/// `ẋ_d + Λ e` through the same DLS J#, the posture's in its null space, or the joint-space
/// follow while singular), and whether it is finite.
pub(super) fn velocity_command(d: &SmcData, n: usize) -> (JointVec, bool) {
    let mut v = JointVec::zeros(n);
    for k in 0..n {
        v[k] = d.qd_r[k];
    }
    let ok = v.is_finite();
    (v, ok)
}
