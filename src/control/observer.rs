//! Sensorless contact-force estimates: the generalised-momentum observer and the torque residual.
//!
//! # Generalised-momentum observer
//!
//! With `p = M(q) q̇` and `Ṁ = C + Cᵀ` (the model's C makes `Ṁ − 2C` skew), the equation of
//! motion `M q̈ + h(q, q̇) = τ + τ_ext` (h: Coriolis, drag, gravity minus buoyancy, friction and
//! the moving-base terms; `τ_ext = Jᵀ F_env` the environment's wrench on the tool) gives
//!
//! ```text
//! ṗ = τ + τ_ext + (C + Cᵀ) q̇ − h        (= τ + Cᵀq̇ − D q̇ − g − f_f + τ_ext on a fixed base)
//! ```
//!
//! The observer integrates the known part and closes a first-order loop on the momentum:
//! `r = K_O (p − p(0) − ∫(u + r) dt)`, `u = τ + (C + Cᵀ) q̇ − h`, so that `ṙ = K_O (τ_ext − r)`:
//! each joint's residual follows the external torque through a first-order lag of bandwidth
//! `K_O,i` (rad/s), without ever differentiating q̇.
//!
//! Discretisation: the integral is advanced by backward Euler, with THIS step's r inside it,
//! solved in closed form per joint:
//!
//! ```text
//! r_k = K/(1 + K T) · (p_k − p_0 − I_{k−1} − T u_k),    I_k = I_{k−1} + T (u_k + r_k)
//! ```
//!
//! so no step uses a residual one sample old, and the update is stable for any `K T`.
//!
//! Inside the laws (through [`ForceEstimator`]) `(C + Cᵀ) q̇ = Ṁ q̇` is taken from the change
//! of M over the step, `(M_k − M_{k−1}) q̇_k / T`, which the law computes anyway: the same
//! momentum balance at a fraction of the cost of the Coriolis matrix (the error is second
//! order in T). [`MomentumObserver::update`] forms C itself.
//!
//! The tool force follows from `r ≈ Jᵀ F` by a damped pseudo-inverse of `Jᵀ` over the
//! linear rows (a point contact, no moment): `F̂ = (J_v J_vᵀ + μ² I)⁻¹ J_v r`.
//!
//! # The stiction rule
//!
//! A joint at rest holds any torque up to its breakaway level `f_s` by friction, so its
//! residual (the applied torque the model cannot explain) is the external torque plus an
//! unknown friction in `[−f_s, f_s]`. Taken as it is, it turns every torque a stuck joint
//! holds into a force: on a Bravo 7 (f_s ≈ 10 N·m) that was 15-60 N of force in free motion,
//! and in calm water an arm held short of the wall by its friction read the 10 N it was
//! asked for. The rule ([`ForceConfig::stiction_hold`]) treats each joint slower than
//! `stiction_velocity_rad_s` as stuck and keeps its last external torque `τ̂_i` for as long as
//! that stays consistent with what the joint shows, `|r_i − τ̂_i| ≤ f_s,i`: a play operator of
//! width f_s, `τ̂_i ← clamp(τ̂_i, r_i − f_s,i, r_i + f_s,i)`. A moving joint's friction is the
//! model's, and there `τ̂_i = r_i`. When a stuck joint slips again its observer state is moved
//! to `τ̂_i` ([`MomentumObserver::set_residual`]): left alone, the residual would carry the
//! friction it had taken for a force while stuck into the slip and decay from it at `K_O`
//! (the 16-36 N spikes at each breakaway). What a stuck joint cannot tell is then not
//! guessed: the force estimate moves only when the joints give evidence, by slipping or by a
//! torque beyond the friction they can hold. In contact, the tool's motion against the surface
//! is evidence too: [`ContactSpring`] carries the push on through it while the joints are
//! stuck ([`ForceEstimator::visibility`] says how much they show). The rule needs the breakaway torque identified
//! (the arm file's `friction_static_nm`); a joint without it is left as the observer has it.
//!
//! # Lining the torque up with the momentum
//!
//! The momentum balance holds between a joint's torque and its momentum at the same instant,
//! but the readings do not give them so. The velocity a joint reports comes through its
//! firmware's filter, which delays p; and over BPL/UDP a reading is taken after the command
//! sent with the request has reached the joint (the arm's reply turnaround, about 2.5 ms), so
//! its current is the torque of the coming interval, not of the one its momentum shows. Both
//! make the observer take the change of a torque for an external torque, for as long as its
//! bandwidth: in the contact scenario's free approach, read live over UDP, the estimate read
//! 3.4 N RMS where the offline runner, whose readings have no turnaround, read 1.0.
//! [`ForceConfig::torque_delay_s`] uses the measured torque that much later (linearly
//! interpolated over the last two cycles, up to two cycles), the same in the observer and the
//! residual. [`default_torque_delay_s`] is what the runtime uses unless told otherwise.
//!
//! # Torque residual
//!
//! What public Bravo controllers do: the measured torque against the model's torque,
//! `τ_ext ≈ (M q̈ + h_without_friction + f_f) − τ_measured` (signed as the environment's torque
//! on the joints, like the observer's r), with q̈ a filtered derivative of q̇. Near zero speed the friction is unknown inside
//! `±f_c` (stiction), so a joint slower than `stiction_velocity` has its residual passed
//! through a dead band of its Coulomb level instead of a friction model subtracted. The result
//! is low-passed at the configured bandwidth.

// Joint loops index several parallel fixed-size arrays at once.
#![allow(clippy::needless_range_loop, clippy::too_many_arguments)]

use nalgebra::{Matrix3, Vector3};

use crate::model::{Jacobian, JointMatrix, Model, ModelError, Terms, Workspace, MAX_DOF};

use super::{ForceSource, ToolWrench};

/// The momentum observer's per-joint bandwidths, rad/s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObserverGains {
    pub bandwidth_rad_s: [f64; MAX_DOF],
}

impl Default for ObserverGains {
    /// 25 rad/s (4 Hz) on every joint: fast enough for a force loop at a few rad/s, slow enough
    /// to keep the velocity noise of a 200 Hz loop out.
    fn default() -> Self {
        Self {
            bandwidth_rad_s: [25.0; MAX_DOF],
        }
    }
}

/// The generalised-momentum observer (see the module doc). Allocation-free.
#[derive(Debug, Clone)]
pub struct MomentumObserver {
    n: usize,
    gains: ObserverGains,
    p0: [f64; MAX_DOF],
    integral: [f64; MAX_DOF],
    r: [f64; MAX_DOF],
    started: bool,
}

impl MomentumObserver {
    pub fn new(n: usize, gains: ObserverGains) -> Self {
        Self {
            n: n.min(MAX_DOF),
            gains,
            p0: [0.0; MAX_DOF],
            integral: [0.0; MAX_DOF],
            r: [0.0; MAX_DOF],
            started: false,
        }
    }

    pub fn reset(&mut self) {
        self.p0 = [0.0; MAX_DOF];
        self.integral = [0.0; MAX_DOF];
        self.r = [0.0; MAX_DOF];
        self.started = false;
    }

    /// The residual r ≈ τ_ext, N·m (first `n` entries).
    pub fn residual(&self) -> &[f64] {
        &self.r[..self.n]
    }

    /// Moves joint `i`'s residual to `value` (N·m) from this step on, as if the observer had
    /// reached it: its integral is set so that `r = K_O (p − p(0) − ∫)` holds with it. What the
    /// stiction rule uses when a stuck joint starts to slip (see [`ForceEstimator`]).
    pub fn set_residual(&mut self, i: usize, value: f64) {
        if i >= self.n || !value.is_finite() || !self.started {
            return;
        }
        let k = self.gains.bandwidth_rad_s[i];
        if k > 0.0 && k.is_finite() {
            self.integral[i] += (self.r[i] - value) / k;
            self.r[i] = value;
        }
    }

    /// One step from terms the caller has already computed at (q, q̇): the mass matrix `m`,
    /// `mdot_qd` = Ṁ q̇ = (C + Cᵀ) q̇, the full bias `h`, the applied torque `tau` and the step
    /// `dt_s`. The first call after a reset only latches p(0).
    pub fn update_with_terms(
        &mut self,
        m: &JointMatrix,
        mdot_qd: &[f64],
        h: &[f64],
        qd: &[f64],
        tau: &[f64],
        dt_s: f64,
    ) {
        let n = self
            .n
            .min(h.len())
            .min(qd.len())
            .min(tau.len())
            .min(mdot_qd.len());
        let mut p = [0.0; MAX_DOF];
        for i in 0..n {
            p[i] = (0..n).map(|k| m[(i, k)] * qd[k]).sum();
        }
        if !self.started || !p[..n].iter().all(|x| x.is_finite()) {
            self.p0 = if p[..n].iter().all(|x| x.is_finite()) {
                p
            } else {
                [0.0; MAX_DOF]
            };
            self.integral = [0.0; MAX_DOF];
            self.r = [0.0; MAX_DOF];
            self.started = true;
            return;
        }
        let dt = if dt_s.is_finite() {
            dt_s.clamp(0.0, 0.1)
        } else {
            0.0
        };
        for i in 0..n {
            let u = tau[i] + mdot_qd[i] - h[i];
            let k = self.gains.bandwidth_rad_s[i].max(0.0);
            let r = k / (1.0 + k * dt) * (p[i] - self.p0[i] - self.integral[i] - dt * u);
            if r.is_finite() && u.is_finite() {
                self.r[i] = r;
                self.integral[i] += dt * (u + r);
            } else {
                // a bad sample: restart from here rather than carry a NaN
                self.p0[i] = p[i];
                self.integral[i] = 0.0;
                self.r[i] = 0.0;
            }
        }
    }

    /// One step computing the terms itself (M, C, h with every term and the base's motion).
    #[allow(clippy::too_many_arguments)]
    pub fn update(
        &mut self,
        model: &Model,
        ws: &mut Workspace,
        q: &[f64],
        qd: &[f64],
        tau: &[f64],
        base: &crate::model::BaseMotion,
        dt_s: f64,
    ) -> Result<(), ModelError> {
        let n = model.dof();
        let mut m = JointMatrix::zeros();
        let mut c = JointMatrix::zeros();
        let mut h = [0.0; MAX_DOF];
        model.mass_matrix(q, Terms::all(), ws, &mut m)?;
        model.coriolis_matrix(q, qd, Terms::all(), ws, &mut c)?;
        model.bias(q, qd, base, Terms::all(), ws, &mut h[..n])?;
        let mut ccq = [0.0; MAX_DOF];
        for i in 0..n {
            ccq[i] = (0..n).map(|k| (c[(i, k)] + c[(k, i)]) * qd[k]).sum();
        }
        self.update_with_terms(&m, &ccq[..n], &h[..n], qd, &tau[..n.min(tau.len())], dt_s);
        Ok(())
    }
}

/// The torque-residual estimate's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ResidualConfig {
    /// Low-pass bandwidth of the residual and of the q̈ estimate, rad/s.
    pub bandwidth_rad_s: f64,
    /// Below this joint speed the friction is treated as stiction (dead band), rad/s.
    pub stiction_velocity_rad_s: f64,
    /// The dead band's width as a multiple of the model's Coulomb friction.
    pub stiction_factor: f64,
}

impl Default for ResidualConfig {
    fn default() -> Self {
        Self {
            bandwidth_rad_s: 25.0,
            stiction_velocity_rad_s: 0.01,
            stiction_factor: 1.0,
        }
    }
}

/// The torque-residual estimate (see the module doc). Allocation-free.
#[derive(Debug, Clone)]
pub struct TorqueResidual {
    n: usize,
    cfg: ResidualConfig,
    fv: [f64; MAX_DOF],
    fc: [f64; MAX_DOF],
    vs: [f64; MAX_DOF],
    qd_prev: [f64; MAX_DOF],
    qdd: [f64; MAX_DOF],
    r: [f64; MAX_DOF],
    started: bool,
}

impl TorqueResidual {
    /// Friction figures from the (nominal) model's parameters.
    pub fn new(model: &Model, cfg: ResidualConfig) -> Self {
        let mut s = Self {
            n: model.dof(),
            cfg,
            fv: [0.0; MAX_DOF],
            fc: [0.0; MAX_DOF],
            vs: [1.0; MAX_DOF],
            qd_prev: [0.0; MAX_DOF],
            qdd: [0.0; MAX_DOF],
            r: [0.0; MAX_DOF],
            started: false,
        };
        for (i, j) in model.params().joints.iter().enumerate().take(MAX_DOF) {
            s.fv[i] = j.friction_viscous;
            s.fc[i] = j.friction_coulomb;
            s.vs[i] = j.friction_smoothing_velocity.max(1e-6);
        }
        s
    }

    pub fn reset(&mut self) {
        self.qd_prev = [0.0; MAX_DOF];
        self.qdd = [0.0; MAX_DOF];
        self.r = [0.0; MAX_DOF];
        self.started = false;
    }

    pub fn residual(&self) -> &[f64] {
        &self.r[..self.n]
    }

    /// The filtered q̈ estimate, rad/s².
    pub fn qdd_estimate(&self) -> &[f64] {
        &self.qdd[..self.n]
    }

    /// One step: `m` the mass matrix, `h_no_friction` the bias without the friction term,
    /// `tau_measured` the joint torques from the motor currents.
    pub fn update_with_terms(
        &mut self,
        m: &JointMatrix,
        h_no_friction: &[f64],
        qd: &[f64],
        tau_measured: &[f64],
        dt_s: f64,
    ) {
        let n = self
            .n
            .min(h_no_friction.len())
            .min(qd.len())
            .min(tau_measured.len());
        let dt = if dt_s.is_finite() {
            dt_s.clamp(0.0, 0.1)
        } else {
            0.0
        };
        let a = {
            let wt = self.cfg.bandwidth_rad_s.max(0.0) * dt;
            wt / (1.0 + wt)
        };
        if !self.started {
            self.qd_prev[..n].copy_from_slice(&qd[..n]);
            self.started = true;
        } else if dt > 0.0 {
            for i in 0..n {
                let raw = (qd[i] - self.qd_prev[i]) / dt;
                let v = self.qdd[i] + a * (raw - self.qdd[i]);
                self.qdd[i] = if v.is_finite() { v } else { 0.0 };
                self.qd_prev[i] = if qd[i].is_finite() { qd[i] } else { 0.0 };
            }
        }
        for i in 0..n {
            let inertial: f64 = (0..n).map(|k| m[(i, k)] * self.qdd[k]).sum();
            // τ_ext = M q̈ + h − τ: what the model needs minus what the motors gave
            let raw = inertial + h_no_friction[i] - tau_measured[i];
            let ext = if qd[i].abs() < self.cfg.stiction_velocity_rad_s {
                let band = self.cfg.stiction_factor * self.fc[i];
                dead_band(raw, band)
            } else {
                raw + self.fv[i] * qd[i] + self.fc[i] * (qd[i] / self.vs[i]).tanh()
            };
            let v = self.r[i] + a * (ext - self.r[i]);
            self.r[i] = if v.is_finite() { v } else { 0.0 };
        }
    }
}

fn dead_band(x: f64, band: f64) -> f64 {
    if x > band {
        x - band
    } else if x < -band {
        x + band
    } else {
        0.0
    }
}

/// The tool force F (environment on the tool, base frame) that best explains the joint torques
/// `r ≈ J_vᵀ F` in the damped least-squares sense: `(J_v J_vᵀ + μ² I)⁻¹ J_v r`.
pub fn tool_force_from_residual(jac: &Jacobian, n: usize, r: &[f64], damping: f64) -> Vector3<f64> {
    let n = n.min(r.len()).min(MAX_DOF);
    let mut a = Matrix3::zeros();
    let mut b = Vector3::zeros();
    for k in 0..n {
        let col = Vector3::new(jac[(0, k)], jac[(1, k)], jac[(2, k)]);
        a += col * col.transpose();
        b += col * r[k];
    }
    let mu2 = damping * damping;
    for i in 0..3 {
        a[(i, i)] += mu2;
    }
    match a.cholesky() {
        Some(ch) => {
            let f = ch.solve(&b);
            if f.iter().all(|x| x.is_finite()) {
                f
            } else {
                Vector3::zeros()
            }
        }
        None => Vector3::zeros(),
    }
}

/// How a law gets its contact force: `source` when it can, `fallback` when `source` is
/// [`ForceSource::Sensor`] and this cycle has no sensor reading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForceConfig {
    pub source: ForceSource,
    /// Used when the sensor is configured but absent or stale (Observer or Residual).
    pub fallback: ForceSource,
    pub observer: ObserverGains,
    pub residual: ResidualConfig,
    /// μ of the damped pseudo-inverse of Jᵀ, N·m/N (m).
    pub pinv_damping: f64,
    /// Width of the smooth sign through which the observer takes the model's Coulomb friction,
    /// rad/s (never below the model's own smoothing velocity). The stiction rule takes care of
    /// the joints at rest, whose measured velocity is mostly encoder noise; a wider sign only
    /// misplaces the friction of the joints that do move (with the rule, 0.05 rad/s, the width
    /// before it, read 3.6 N of force in the free approach of the contact scenario; 0.01: 1.8).
    pub friction_velocity_rad_s: f64,
    /// The observer's stiction rule (see the module doc): a joint slower than
    /// `residual.stiction_velocity_rad_s` keeps its last external torque for as long as the
    /// residual stays within its breakaway torque of it, since a stuck joint's friction can be
    /// anything in that band. Only joints with an identified breakaway torque
    /// (`static_friction_nm`). Off: the observer's residual as it is.
    pub stiction_hold: bool,
    /// Each joint's identified breakaway (static friction) torque, N·m, model order: the band
    /// of the observer's stiction rule. 0 where it was not identified: the rule leaves that
    /// joint alone (a guessed band hides more contact torque than it removes friction: on the
    /// Alpha 5, whose arm file gives none, 1.3 × its Coulomb level made the contact worse).
    pub static_friction_nm: [f64; MAX_DOF],
    /// How much later than it was read the measured torque enters the estimate, s (see the
    /// module doc): 0 takes it as read. At most two cycles count.
    pub torque_delay_s: f64,
}

/// The velocity filter's share of [`ForceConfig::torque_delay_s`]: how far a joint's reported
/// velocity lags its true one, s. Measured on the simulated Bravo 7 (a 40 Hz first-order
/// filter on the encoder's difference velocity, 4 ms of lag at low frequency), seeds 1-6 of
/// the contact scenario offline, a delay of 0, 2.5, 3.75 and 5 ms: 2.5 ms read the free
/// approach best (0.90 N RMS, from 1.05 N as read). A real arm's filter is its firmware's: an
/// installation that knows it sets `runtime.torque_delay_s`.
pub const VELOCITY_LAG_S: f64 = 0.0025;

/// The share of the BPL/UDP reply turnaround: a reading over UDP is taken this long after the
/// command that came with its request reached the joints (Reach arms answer a datagram in about
/// 2.5 ms, which caps a lock-step host at about 400 cycles/s).
pub const UDP_SAMPLE_AFTER_COMMAND_S: f64 = 0.0025;

/// The torque delay for readings taken `sample_after_command_s` after the last command reached
/// the joints (0 when the joints are read before the cycle writes, as over a serial bus):
/// the velocity filter's lag plus that.
pub fn default_torque_delay_s(sample_after_command_s: f64) -> f64 {
    VELOCITY_LAG_S + sample_after_command_s.max(0.0)
}

impl Default for ForceConfig {
    /// Sensorless, by the momentum observer (the seed's point).
    fn default() -> Self {
        Self::sensorless(ForceSource::Observer)
    }
}

impl ForceConfig {
    /// `source` (observer, residual or sensor); with the sensor, the observer is the fallback.
    pub fn sensorless(source: ForceSource) -> Self {
        Self {
            source,
            fallback: ForceSource::Observer,
            observer: ObserverGains::default(),
            residual: ResidualConfig::default(),
            pinv_damping: 0.01,
            friction_velocity_rad_s: 0.01,
            stiction_hold: true,
            static_friction_nm: [0.0; MAX_DOF],
            torque_delay_s: 0.0,
        }
    }
    /// The same as [`ForceConfig::sensorless`]: `source` first, the observer if a sensor is
    /// missing. Reads better at a call site that passes `ForceSource::Sensor`.
    pub fn with_source(source: ForceSource) -> Self {
        Self::sensorless(source)
    }
    fn uses(&self, s: ForceSource) -> bool {
        self.source == s || (self.source == ForceSource::Sensor && self.fallback == s)
    }
}

/// The estimate's offset in free motion (the model's error at this pose, a sensor's bias),
/// tracked through a first-order low-pass and subtracted; kept where it is while the law has a
/// force target or a contact is expected ([`Setpoint::tracks_tare`](super::Setpoint)), so a
/// contact force is not tared away. Both laws that report an estimate use it, so their
/// estimates compare.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ForceTare {
    offset: Vector3<f64>,
}

impl ForceTare {
    /// The default time constant, s.
    pub const TIME_S: f64 = 0.2;

    /// `f` less the offset, the offset first tracked toward `f` over `dt_s` with time
    /// constant `time_s` when `track` (no tracking with a zero or negative time constant).
    pub fn apply(&mut self, f: Vector3<f64>, track: bool, time_s: f64, dt_s: f64) -> Vector3<f64> {
        if track && dt_s > 0.0 && time_s > 0.0 && f.iter().all(|x| x.is_finite()) {
            let a = dt_s / (time_s + dt_s);
            self.offset += (f - self.offset) * a;
        }
        f - self.offset
    }
    pub fn reset(&mut self) {
        self.offset = Vector3::zeros();
    }
}

/// The push along a contact normal carried on through the tool's motion while the joints
/// cannot show it: a complementary filter of a sensorless estimate and a spring model of the
/// contact.
///
/// A joint held by its friction hides any change of its share of the contact's torque (the
/// stiction rule keeps what it last showed, [`ForceEstimator::visibility`]), but the tool still
/// moves against the surface while joints are stuck: the free joints slip, and the vehicle
/// carries the base. Through a contact of stiffness k that motion is a force, `ṗ = k d·v`
/// (v the tool's velocity relative to the surface, d the normal into it). The filter carries
/// the push on with it and pulls it toward the estimate at the rate the estimate can see:
///
/// ```text
/// p_k = p_{k−1} + k d·v T,    p_k ← p_k + (T/τ) s (p̂ − p_k)
/// ```
///
/// with s the visibility (0..1), p̂ the estimate's push and τ the time constant. Seen (s = 1),
/// p follows p̂ within τ and takes only its high frequencies from the motion (a 50 ms τ is a
/// few observer time constants); blind (s = 0), it is the spring model alone, started from the
/// last push the joints showed. A wrong k is only wrong while blind, and only by the share of
/// the motion it mis-scales. The spring stays within `max_offset_n` of the estimate: what
/// stuck joints hide is a few newtons (at most 3.7 N on the contact scenario's seeds), and a
/// bias of the vehicle's velocity (5 mm/s is 25 N/s into a 5 kN/m wall) must not run it
/// away. Never below zero: a surface does not pull.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ContactSpring {
    push: Option<f64>,
}

/// The contact spring's figures.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpringParams {
    /// The contact's stiffness, N/m.
    pub stiffness_n_per_m: f64,
    /// The time constant of the pull toward the estimate, s (0: off, the estimate as it is).
    pub time_s: f64,
    /// The most the spring may differ from the estimate, N (0: no bound).
    pub max_offset_n: f64,
}

impl ContactSpring {
    /// The push this step, N, given the estimate's push `estimate_n`, the tool's velocity into
    /// the surface `rate_m_s` (relative to the surface, along its normal) and the estimate's
    /// visibility. The first step after a reset returns the estimate.
    pub fn update(
        &mut self,
        estimate_n: f64,
        rate_m_s: f64,
        visibility: f64,
        params: &SpringParams,
        dt_s: f64,
    ) -> f64 {
        let SpringParams {
            stiffness_n_per_m,
            time_s,
            max_offset_n,
        } = *params;
        let inputs = [
            estimate_n,
            rate_m_s,
            visibility,
            stiffness_n_per_m,
            time_s,
            max_offset_n,
            dt_s,
        ];
        if inputs.iter().any(|x| !x.is_finite()) || time_s <= 0.0 {
            self.push = None;
            return estimate_n;
        }
        let carried = match self.push {
            Some(p) => p + stiffness_n_per_m.max(0.0) * rate_m_s * dt_s.max(0.0),
            None => estimate_n,
        };
        let a = (dt_s.max(0.0) / time_s).min(1.0) * visibility.clamp(0.0, 1.0);
        let mut p = carried + a * (estimate_n - carried);
        if max_offset_n > 0.0 {
            p = p.clamp(estimate_n - max_offset_n, estimate_n + max_offset_n);
        }
        let p = p.max(0.0);
        self.push = Some(p);
        p
    }
    /// Out of contact: the next step starts from the estimate again.
    pub fn reset(&mut self) {
        self.push = None;
    }
}

/// The model terms an estimate needs, computed once by the law at (q, q̇).
#[derive(Debug, Clone, Copy)]
pub struct EstimatorTerms<'a> {
    pub mass: &'a JointMatrix,
    /// The full bias h (friction included).
    pub bias: &'a [f64],
    /// The bias without friction.
    pub bias_no_friction: &'a [f64],
    pub jacobian: &'a Jacobian,
}

/// The observer, the residual and the sensor behind one call (see [`ForceConfig`]).
#[derive(Debug, Clone)]
pub struct ForceEstimator {
    n: usize,
    cfg: ForceConfig,
    observer: MomentumObserver,
    residual: TorqueResidual,
    mass_prev: JointMatrix,
    have_prev: bool,
    /// The model's viscous and Coulomb friction, and the observer's smoothing width per joint.
    fv: [f64; MAX_DOF],
    fc: [f64; MAX_DOF],
    vs: [f64; MAX_DOF],
    /// The observer's external torques through the stiction rule, N·m.
    held: [f64; MAX_DOF],
    /// Which joints the stiction rule saw stuck last step.
    stuck: [bool; MAX_DOF],
    /// The stiction band per joint, N·m.
    band: [f64; MAX_DOF],
    /// Where the last estimate came from.
    last_source: ForceSource,
    /// The last two measured torques, newest first, and how many of them there are.
    tau_hist: [[f64; MAX_DOF]; 2],
    tau_seen: usize,
    /// The cycle's mean period, s (0 before the first step with one).
    period_s: f64,
}

impl ForceEstimator {
    pub fn new(model: &Model, cfg: ForceConfig) -> Self {
        let mut fv = [0.0; MAX_DOF];
        let mut fc = [0.0; MAX_DOF];
        let mut vs = [1.0; MAX_DOF];
        let mut band = [0.0; MAX_DOF];
        let wide = if cfg.friction_velocity_rad_s.is_finite() {
            cfg.friction_velocity_rad_s
        } else {
            0.0
        };
        for (i, j) in model.params().joints.iter().enumerate().take(MAX_DOF) {
            fv[i] = j.friction_viscous;
            fc[i] = j.friction_coulomb;
            vs[i] = j.friction_smoothing_velocity.max(wide).max(1e-6);
            let fs = cfg.static_friction_nm[i];
            band[i] = if fs.is_finite() && fs > 0.0 {
                fs.max(j.friction_coulomb)
            } else {
                0.0
            };
        }
        Self {
            n: model.dof(),
            cfg,
            observer: MomentumObserver::new(model.dof(), cfg.observer),
            residual: TorqueResidual::new(model, cfg.residual),
            mass_prev: JointMatrix::zeros(),
            have_prev: false,
            fv,
            fc,
            vs,
            held: [0.0; MAX_DOF],
            stuck: [false; MAX_DOF],
            band,
            last_source: cfg.source,
            tau_hist: [[0.0; MAX_DOF]; 2],
            tau_seen: 0,
            period_s: 0.0,
        }
    }
    pub fn config(&self) -> &ForceConfig {
        &self.cfg
    }
    pub fn reset(&mut self) {
        self.have_prev = false;
        self.observer.reset();
        self.residual.reset();
        self.held = [0.0; MAX_DOF];
        self.stuck = [false; MAX_DOF];
        self.tau_seen = 0;
    }
    pub fn observer(&self) -> &MomentumObserver {
        &self.observer
    }
    /// The observer's external torque per joint through the stiction rule (what its force
    /// estimate is made from), N·m.
    pub fn external_torques(&self) -> &[f64] {
        &self.held[..self.n]
    }
    pub fn residual(&self) -> &TorqueResidual {
        &self.residual
    }

    /// The measured torque [`ForceConfig::torque_delay_s`] late: interpolated between this
    /// cycle's and the last two (the oldest one known while there are fewer), the delay in
    /// cycles of the mean period; this cycle's kept for the next.
    fn delayed_torque(&mut self, tau: &[f64], dt_s: f64) -> [f64; MAX_DOF] {
        let n = self.n.min(tau.len());
        let mut now = [0.0; MAX_DOF];
        now[..n].copy_from_slice(&tau[..n]);
        // in cycles of the mean period: a cycle that woke late or early does not move the
        // samples it interpolates between
        if dt_s > 0.0 && dt_s.is_finite() {
            self.period_s = if self.period_s > 0.0 {
                self.period_s + 0.05 * (dt_s - self.period_s)
            } else {
                dt_s
            };
        }
        let d = self.cfg.torque_delay_s;
        let cycles = if d > 0.0 && d.is_finite() && self.period_s > 0.0 {
            (d / self.period_s).min(self.tau_seen as f64).min(2.0)
        } else {
            0.0
        };
        let mut out = now;
        if cycles > 0.0 {
            // newer and older of the two samples around the delay, and the weight of the older
            let (newer, older, w) = if cycles <= 1.0 {
                (&now, &self.tau_hist[0], cycles)
            } else {
                (&self.tau_hist[0], &self.tau_hist[1], cycles - 1.0)
            };
            for i in 0..n {
                out[i] = (1.0 - w) * newer[i] + w * older[i];
            }
        }
        self.tau_hist[1] = self.tau_hist[0];
        self.tau_hist[0] = now;
        self.tau_seen = (self.tau_seen + 1).min(2);
        out
    }

    /// How much of a force along `direction` (base frame) the last estimate could see, 0..1:
    /// the share of the torque such a force puts on the joints (`J_vᵀ d`, squared and summed)
    /// that falls on joints the stiction rule did not hold. A joint held by its friction hides
    /// any change of its share of the contact's torque (see the module doc), so with every
    /// joint that carries the force stuck, 0: the estimate is the last one the joints showed,
    /// not the force now. 1 for the sensor, the residual, and without the rule.
    pub fn visibility(&self, jacobian: &Jacobian, direction: &Vector3<f64>) -> f64 {
        if self.last_source != ForceSource::Observer || !self.cfg.stiction_hold {
            return 1.0;
        }
        let (mut seen, mut all) = (0.0, 0.0);
        for k in 0..self.n {
            let t = jacobian[(0, k)] * direction.x
                + jacobian[(1, k)] * direction.y
                + jacobian[(2, k)] * direction.z;
            all += t * t;
            if !self.stuck[k] {
                seen += t * t;
            }
        }
        if all > 0.0 && all.is_finite() {
            (seen / all).clamp(0.0, 1.0)
        } else {
            1.0
        }
    }

    /// One step: the estimated force of the environment ON the tool (base frame) and where it
    /// came from. Both sensorless estimators that the configuration may need keep running, so
    /// a sensor dropping out switches to a warm estimate.
    pub fn update(
        &mut self,
        t: &EstimatorTerms<'_>,
        qd: &[f64],
        tau_measured: &[f64],
        sensor: Option<&ToolWrench>,
        dt_s: f64,
    ) -> (Vector3<f64>, ForceSource) {
        let tau = self.delayed_torque(tau_measured, dt_s);
        let tau_measured = &tau[..self.n.min(tau_measured.len())];
        if self.cfg.uses(ForceSource::Observer) {
            // Ṁ q̇ = (C + Cᵀ) q̇ from the change of M over the step: (M_k − M_{k−1}) q̇_k / T,
            // the same momentum balance without forming the Coriolis matrix (its error is
            // second order in the step)
            let n = self.n.min(qd.len());
            let mut mdq = [0.0; MAX_DOF];
            if self.have_prev && dt_s > 0.0 && dt_s.is_finite() {
                for i in 0..n {
                    mdq[i] = (0..n)
                        .map(|k| (t.mass[(i, k)] - self.mass_prev[(i, k)]) * qd[k])
                        .sum::<f64>()
                        / dt_s;
                }
            } else {
                // no previous M: restart the observer's time base at this sample
                self.observer.reset();
            }
            self.mass_prev = *t.mass;
            self.have_prev = true;
            // the bias with the friction through the observer's wider smooth sign
            let mut h = [0.0; MAX_DOF];
            let n = n.min(t.bias_no_friction.len());
            for i in 0..n {
                h[i] = t.bias_no_friction[i]
                    + self.fv[i] * qd[i]
                    + self.fc[i] * (qd[i] / self.vs[i]).tanh();
            }
            self.observer
                .update_with_terms(t.mass, &mdq[..n], &h[..n], qd, tau_measured, dt_s);
            // the stiction rule: a stuck joint's friction is anywhere in ±band, so its
            // external torque is only known to that band (the last value is kept while the
            // residual stays within it); when it slips again the observer restarts from the
            // kept value, not from the friction it took for a force while stuck
            let n = n.min(self.observer.n);
            for i in 0..n {
                let stuck = self.cfg.stiction_hold
                    && self.band[i] > 0.0
                    && qd[i].abs() < self.cfg.residual.stiction_velocity_rad_s;
                let r = self.observer.residual()[i];
                if stuck {
                    let band = self.band[i];
                    self.held[i] = self.held[i].clamp(r - band, r + band);
                } else {
                    if self.stuck[i] {
                        self.observer.set_residual(i, self.held[i]);
                    }
                    self.held[i] = self.observer.residual()[i];
                }
                self.stuck[i] = stuck;
            }
        }
        if self.cfg.uses(ForceSource::Residual) {
            self.residual
                .update_with_terms(t.mass, t.bias_no_friction, qd, tau_measured, dt_s);
        }
        let sensor = sensor.filter(|w| w.force_n.iter().all(|x| x.is_finite()));
        let src = match (self.cfg.source, sensor) {
            (ForceSource::Sensor, Some(w)) => {
                self.last_source = ForceSource::Sensor;
                return (w.force_n, ForceSource::Sensor);
            }
            (ForceSource::Sensor, None) => self.cfg.fallback,
            (s, _) => s,
        };
        let r = match src {
            ForceSource::Residual => self.residual.residual(),
            _ => &self.held[..self.n],
        };
        let f = tool_force_from_residual(t.jacobian, self.n, r, self.cfg.pinv_damping);
        let src = if src == ForceSource::Sensor {
            ForceSource::Observer
        } else {
            src
        };
        self.last_source = src;
        (f, src)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::sample::bravo_like;
    use crate::model::{BaseMotion, Wrench};

    /// A constant force on the tool of a moving, gravity-loaded arm (the plant is the model
    /// itself, torque from a joint PD): the observer's force converges to it within 5%.
    #[test]
    fn momentum_observer_finds_a_constant_tool_force() {
        let p = bravo_like();
        let model = Model::new(&p).unwrap();
        let mut ws = model.workspace();
        let n = model.dof();
        let base = BaseMotion::fixed(Vector3::new(0.0, 0.0, -9.80665));
        let f_env = Vector3::new(4.0, -3.0, 8.0);
        // forward_dynamics takes the wrench the tool exerts: minus the environment's
        let w = Wrench::new(-f_env.x, -f_env.y, -f_env.z, 0.0, 0.0, 0.0);
        let mut obs = MomentumObserver::new(n, ObserverGains::default());
        let q0 = [0.1, 0.6, 1.2, 0.2, 0.5, 0.1];
        let mut q = q0;
        let mut qd = [0.0; 6];
        let dt = 1e-3;
        let mut jac = Jacobian::zeros();
        let mut g = [0.0; 6];
        let mut est = Vector3::zeros();
        let mut m = JointMatrix::zeros();
        model
            .mass_matrix(&q0, Terms::all(), &mut ws, &mut m)
            .unwrap();
        for k in 0..3000 {
            let t = k as f64 * dt;
            model
                .gravity_torques(&q, &base.gravity, Terms::all(), &mut ws, &mut g)
                .unwrap();
            let mut tau = [0.0; 6];
            for i in 0..n {
                let target = q0[i] + 0.2 * (1.5 * t + i as f64).sin();
                // a 5 rad/s PD on each joint's own inertia (the plant steps at 1 ms)
                tau[i] = g[i] + m[(i, i)] * (25.0 * (target - q[i]) - 10.0 * qd[i]);
            }
            obs.update(&model, &mut ws, &q, &qd, &tau, &base, dt)
                .unwrap();
            model.tool_jacobian(&q, &mut ws, &mut jac).unwrap();
            est = tool_force_from_residual(&jac, n, obs.residual(), 1e-3);
            let mut qdd = [0.0; 6];
            model
                .forward_dynamics(
                    &q,
                    &qd,
                    &tau,
                    Some(&w),
                    &base,
                    Terms::all(),
                    &mut ws,
                    &mut qdd,
                )
                .unwrap();
            for i in 0..n {
                qd[i] += dt * qdd[i];
                q[i] += dt * qd[i];
            }
        }
        let err = (est - f_env).norm() / f_env.norm();
        assert!(
            err < 0.05,
            "estimate {est:?} vs {f_env:?}: {:.1}%",
            err * 100.0
        );
    }

    /// The torque is taken `torque_delay_s` late, interpolated between the cycles: with a
    /// ramp of one N·m per cycle, 1.5 cycles late reads 1.5 N·m less; never more than the
    /// samples seen since a reset, nor more than two cycles.
    #[test]
    fn the_torque_is_taken_late_by_the_configured_delay() {
        let model = Model::new(&bravo_like()).unwrap();
        let mut est = ForceEstimator::new(
            &model,
            ForceConfig {
                torque_delay_s: 0.0075,
                ..ForceConfig::default()
            },
        );
        let got: Vec<f64> = (0..5)
            .map(|k| est.delayed_torque(&[k as f64; 6], 0.005)[0])
            .collect();
        assert_eq!(got, vec![0.0, 0.0, 0.5, 1.5, 2.5]);
        est.reset();
        assert_eq!(est.delayed_torque(&[7.0; 6], 0.005)[3], 7.0, "reset");
        // ten cycles asked for: two at most
        est.cfg.torque_delay_s = 0.05;
        for k in 0..4 {
            est.delayed_torque(&[k as f64; 6], 0.005);
        }
        assert_eq!(est.delayed_torque(&[4.0; 6], 0.005)[0], 2.0);
        // none: as read
        est.cfg.torque_delay_s = 0.0;
        assert_eq!(est.delayed_torque(&[9.0; 6], 0.005)[0], 9.0);
    }

    /// An arm in free motion whose reported velocity comes through a 40 Hz first-order filter
    /// (as the simulated joints' does), under a torque that changes from cycle to cycle (a
    /// robust term's chatter): the momentum lags the torque, and the observer reads the
    /// changes of the torque as a force. Taken [`VELOCITY_LAG_S`] late, the torque lines up
    /// with the momentum and the phantom force shrinks (here 0.46 N RMS as read; 0.31, 0.21,
    /// 0.22, 0.35 and 0.51 N at 1, 2, 3, 4 and 5 ms: the interpolation between cycles smooths
    /// as well as delays, so less than the filter's 4 ms is best).
    #[test]
    fn a_torque_delayed_like_the_velocity_reads_less_force_in_free_motion() {
        let model = Model::new(&bravo_like()).unwrap();
        let n = model.dof();
        let base = BaseMotion::fixed(Vector3::new(0.0, 0.0, -9.80665));
        let phantom = |delay_s: f64| {
            let mut ws = model.workspace();
            let mut est = ForceEstimator::new(
                &model,
                ForceConfig {
                    torque_delay_s: delay_s,
                    ..ForceConfig::default()
                },
            );
            let q0 = [0.1, 0.6, 1.2, 0.2, 0.5, 0.1];
            let (mut q, mut qd, mut qd_read) = (q0, [0.0; 6], [0.0; 6]);
            let (plant_dt, every) = (1e-3, 5);
            let alpha = 1.0 - (-std::f64::consts::TAU * 40.0 * plant_dt).exp();
            let (mut m, mut jac, mut g) = (JointMatrix::zeros(), Jacobian::zeros(), [0.0; 6]);
            let (mut sum, mut count) = (0.0, 0);
            let mut tau = [0.0; 6];
            let mut lcg: u64 = 7;
            for k in 0..4000 {
                let t = k as f64 * plant_dt;
                if k % every == 0 {
                    // the cycle: read (the filtered velocity), estimate, command
                    model
                        .mass_matrix(&q, Terms::all(), &mut ws, &mut m)
                        .unwrap();
                    model.tool_jacobian(&q, &mut ws, &mut jac).unwrap();
                    let (h, h_nf, _) = bias_at(&model, &mut ws, &q, &qd_read, &base);
                    let terms = EstimatorTerms {
                        mass: &m,
                        bias: &h,
                        bias_no_friction: &h_nf,
                        jacobian: &jac,
                    };
                    let (f, _) = est.update(&terms, &qd_read, &tau, None, plant_dt * every as f64);
                    if t > 1.0 {
                        sum += f.norm_squared();
                        count += 1;
                    }
                    model
                        .gravity_torques(&q, &base.gravity, Terms::all(), &mut ws, &mut g)
                        .unwrap();
                    for i in 0..n {
                        let target = q0[i] + 0.3 * (3.0 * t + i as f64).sin();
                        // and a robust term's chatter: ±2 N·m, changing from cycle to cycle
                        lcg = lcg
                            .wrapping_mul(6364136223846793005)
                            .wrapping_add(1442695040888963407);
                        let chatter = 2.0 * (((lcg >> 33) as f64 / (1u64 << 31) as f64) - 0.5);
                        tau[i] = g[i]
                            + m[(i, i)] * (100.0 * (target - q[i]) - 20.0 * qd[i])
                            + 2.0 * chatter;
                    }
                }
                let mut qdd = [0.0; 6];
                model
                    .forward_dynamics(&q, &qd, &tau, None, &base, Terms::all(), &mut ws, &mut qdd)
                    .unwrap();
                for i in 0..n {
                    qd[i] += plant_dt * qdd[i];
                    q[i] += plant_dt * qd[i];
                    qd_read[i] += alpha * (qd[i] - qd_read[i]);
                }
            }
            (sum / count as f64).sqrt()
        };
        let (as_read, lined_up) = (phantom(0.0), phantom(VELOCITY_LAG_S));
        assert!(
            as_read > 0.3,
            "the filter's lag reads as a force: {as_read:.3} N ({lined_up:.3} N delayed)"
        );
        assert!(
            lined_up < 0.6 * as_read,
            "delayed {lined_up:.3} N, as read {as_read:.3} N"
        );
    }

    #[test]
    fn residual_dead_band_at_rest_and_friction_removed_in_motion() {
        let mut p = bravo_like();
        for j in &mut p.joints {
            j.friction_coulomb = 5.0;
            j.friction_viscous = 10.0;
            j.friction_smoothing_velocity = 0.01;
        }
        let model = Model::new(&p).unwrap();
        let mut res = TorqueResidual::new(&model, ResidualConfig::default());
        let m = JointMatrix::zeros();
        let h = [0.0; 6];
        // at rest: 3 N·m of unexplained torque is inside the stiction band
        for _ in 0..200 {
            res.update_with_terms(&m, &h, &[0.0; 6], &[3.0; 6], 0.005);
        }
        assert!(res.residual().iter().all(|r| r.abs() < 1e-9));
        // moving at 0.5 rad/s with 2 N·m more than the friction: an external −2 N·m remains
        let mut res = TorqueResidual::new(&model, ResidualConfig::default());
        let tau = [5.0 * (50.0f64).tanh() + 10.0 * 0.5 + 2.0; 6];
        for _ in 0..400 {
            res.update_with_terms(&m, &h, &[0.5; 6], &tau, 0.005);
        }
        assert!(res.residual().iter().all(|r| (r + 2.0).abs() < 1e-3));
    }

    /// A Bravo-like arm with a Bravo's friction (Coulomb 6.5 N·m, viscous 20 N·m·s/rad) at
    /// rest in a fixed pose: the model, the pose, M and the tool Jacobian there, the base.
    fn arm_at_rest() -> (Model, [f64; 6], JointMatrix, Jacobian, BaseMotion) {
        let mut p = bravo_like();
        for j in &mut p.joints {
            j.friction_coulomb = 6.5;
            j.friction_viscous = 20.0;
            j.friction_smoothing_velocity = 0.01;
        }
        let model = Model::new(&p).unwrap();
        let mut ws = model.workspace();
        let q = [0.1, 0.6, 1.2, 0.2, 0.5, 0.1];
        let mut m = JointMatrix::zeros();
        let mut jac = Jacobian::zeros();
        model
            .mass_matrix(&q, Terms::all(), &mut ws, &mut m)
            .unwrap();
        model.tool_jacobian(&q, &mut ws, &mut jac).unwrap();
        let base = BaseMotion::fixed(Vector3::new(0.0, 0.0, -9.80665));
        (model, q, m, jac, base)
    }

    type Torques = [f64; 6];

    /// The bias with and without friction, and the restoring torques, at (q, q̇).
    fn bias_at(
        model: &Model,
        ws: &mut Workspace,
        q: &[f64],
        qd: &[f64],
        base: &BaseMotion,
    ) -> (Torques, Torques, Torques) {
        let no_friction = Terms {
            friction: false,
            ..Terms::all()
        };
        let (mut h, mut h_nf, mut g) = ([0.0; 6], [0.0; 6], [0.0; 6]);
        model.bias(q, qd, base, Terms::all(), ws, &mut h).unwrap();
        model.bias(q, qd, base, no_friction, ws, &mut h_nf).unwrap();
        model
            .gravity_torques(q, &base.gravity, Terms::all(), ws, &mut g)
            .unwrap();
        (h, h_nf, g)
    }

    /// An arm at rest whose measured velocity is a few mrad/s of noise (encoder quantisation):
    /// through the model's narrow smooth sign the Coulomb term flips with the noise, and the
    /// observer without the stiction rule reads a contact that is not there; with the rule
    /// (the default) it does not.
    #[test]
    fn velocity_noise_at_rest_does_not_read_as_a_contact() {
        let (model, q, m, jac, base) = arm_at_rest();
        let n = model.dof();
        let worst = |cfg: ForceConfig| {
            let mut est = ForceEstimator::new(&model, cfg);
            let mut ws = model.workspace();
            let mut worst: f64 = 0.0;
            for k in 0..2000 {
                // the joints stand still; the motors hold gravity exactly; the velocity reads
                // ±4 mrad/s of slow noise (a quantised position through a velocity filter
                // wanders at a few hertz: here 2 Hz, a phase per joint)
                let t = k as f64 * 0.005;
                let qd: Vec<f64> = (0..n)
                    .map(|i| 0.004 * (std::f64::consts::TAU * 2.0 * t + i as f64).sin())
                    .collect();
                let (h, h_nf, g) = bias_at(&model, &mut ws, &q, &qd, &base);
                let terms = EstimatorTerms {
                    mass: &m,
                    bias: &h,
                    bias_no_friction: &h_nf,
                    jacobian: &jac,
                };
                let (f, _) = est.update(&terms, &qd, &g, None, 0.005);
                if k > 200 {
                    worst = worst.max(f.norm());
                }
            }
            worst
        };
        // the rule needs the breakaway torque (a Bravo's: about 10 N·m)
        let with_breakaway = ForceConfig {
            static_friction_nm: [10.0; MAX_DOF],
            ..ForceConfig::default()
        };
        let without = worst(ForceConfig {
            stiction_hold: false,
            ..with_breakaway
        });
        let with = worst(with_breakaway);
        // and without one the rule leaves the joints alone
        let unknown = worst(ForceConfig::default());
        assert!((unknown - without).abs() < 1e-9, "{unknown} N, {without} N");
        assert!(
            without > 5.0,
            "without the rule the noise reads {without} N"
        );
        assert!(
            with < 0.5,
            "with the rule {with} N (without it {without} N)"
        );
    }

    /// The stiction rule on one stuck joint of a Bravo-like arm (breakaway 10 N·m, Coulomb
    /// 6.5): a torque the joint's friction can hold leaves the estimate where it was; beyond
    /// the band the estimate follows the excess; and when the joint slips again the observer
    /// goes on from the kept value instead of the friction it saw while stuck.
    #[test]
    fn the_stiction_rule_keeps_what_a_stuck_joint_cannot_tell() {
        let (model, q, m, jac, base) = arm_at_rest();
        let mut ws = model.workspace();
        let cfg = ForceConfig {
            static_friction_nm: [10.0; MAX_DOF],
            ..ForceConfig::default()
        };
        let mut est = ForceEstimator::new(&model, cfg);
        // joint 1 holds `extra` N·m above gravity at speed `v` for `steps` cycles; the external
        // torque it reports through the rule
        let mut run = |est: &mut ForceEstimator, extra: f64, v: f64, steps: usize| {
            let mut qd = [0.0; 6];
            qd[1] = v;
            let (h, h_nf, g) = bias_at(&model, &mut ws, &q, &qd, &base);
            let mut tau = g;
            tau[1] += extra;
            let terms = EstimatorTerms {
                mass: &m,
                bias: &h,
                bias_no_friction: &h_nf,
                jacobian: &jac,
            };
            let mut peak: f64 = 0.0;
            for _ in 0..steps {
                let (f, _) = est.update(&terms, &qd, &tau, None, 0.005);
                peak = peak.max(f.norm());
            }
            (est.held[1], peak)
        };
        run(&mut est, 0.0, 0.0, 50);
        // 8 N·m held by a stuck joint: within its 10 N·m, the estimate stays at zero
        let (held, peak) = run(&mut est, 8.0, 0.0, 400);
        assert!(held.abs() < 1e-9 && peak < 1e-6, "{held} N·m, {peak} N");
        // the observer without the rule takes all 8 N·m for an external torque
        assert!((est.observer().residual()[1] + 8.0).abs() < 0.05);
        // 14 N·m: the 4 N·m beyond the band is an external torque (against the push)
        let (held, _) = run(&mut est, 14.0, 0.0, 400);
        assert!((held + 4.0).abs() < 0.05, "{held} N·m");
        // back to 8 N·m (the contact may still be there): nothing tells, the 4 N·m stays
        let (held, _) = run(&mut est, 8.0, 0.0, 400);
        assert!((held + 4.0).abs() < 0.05, "{held} N·m");
        // the joint slips at 0.2 rad/s with exactly the model's friction applied: no external
        // torque; the estimate goes from the kept −4 N·m towards 0 without passing through the
        // −8 N·m the observer held while stuck
        let fric = 20.0 * 0.2 + 6.5 * (0.2f64 / 0.01).tanh();
        let (first, _) = run(&mut est, fric, 0.2, 1);
        assert!((first + 4.0).abs() < 0.05, "{first} N·m at breakaway");
        let (held, _) = run(&mut est, fric, 0.2, 400);
        assert!(held.abs() < 0.05, "{held} N·m after slipping");
    }

    /// The estimate's visibility of a force: 0 with every joint that carries it stuck, the
    /// moving joints' share of its torque otherwise, 1 for the sensor and without the rule.
    #[test]
    fn a_force_carried_only_by_stuck_joints_is_not_seen() {
        let (model, q, m, jac, base) = arm_at_rest();
        let n = model.dof();
        let cfg = ForceConfig {
            static_friction_nm: [10.0; MAX_DOF],
            ..ForceConfig::default()
        };
        let d = Vector3::new(1.0, 0.0, 0.0);
        let carried: Vec<f64> = (0..n)
            .map(|k| (jac[(0, k)] * d.x + jac[(1, k)] * d.y + jac[(2, k)] * d.z).powi(2))
            .collect();
        let total: f64 = carried.iter().sum();
        let mover = (0..n)
            .max_by(|&a, &b| carried[a].total_cmp(&carried[b]))
            .unwrap();
        assert!(carried[mover] > 0.1 * total && carried[mover] < 0.99 * total);
        let step = |est: &mut ForceEstimator, qd: &[f64; 6], sensor: Option<&ToolWrench>| {
            let mut ws = model.workspace();
            let (h, h_nf, g) = bias_at(&model, &mut ws, &q, qd, &base);
            let terms = EstimatorTerms {
                mass: &m,
                bias: &h,
                bias_no_friction: &h_nf,
                jacobian: &jac,
            };
            est.update(&terms, qd, &g, sensor, 0.005);
        };
        let mut est = ForceEstimator::new(&model, cfg);
        step(&mut est, &[0.0; 6], None);
        assert_eq!(est.visibility(&jac, &d), 0.0, "every joint stuck");
        let mut qd = [0.0; 6];
        qd[mover] = 0.2;
        step(&mut est, &qd, None);
        let seen = est.visibility(&jac, &d);
        assert!((seen - carried[mover] / total).abs() < 1e-9, "{seen}");
        // the same arm all stuck, but read by the sensor, or by the observer without the rule
        let mut with_sensor =
            ForceEstimator::new(&model, ForceConfig::with_source(ForceSource::Sensor));
        let w = ToolWrench {
            force_n: Vector3::new(0.0, 0.0, 5.0),
            moment_nm: Vector3::zeros(),
        };
        step(&mut with_sensor, &[0.0; 6], Some(&w));
        assert_eq!(with_sensor.visibility(&jac, &d), 1.0);
        let mut no_rule = ForceEstimator::new(
            &model,
            ForceConfig {
                stiction_hold: false,
                ..cfg
            },
        );
        step(&mut no_rule, &[0.0; 6], None);
        assert_eq!(no_rule.visibility(&jac, &d), 1.0);
    }

    /// The contact spring: seen, it follows the estimate within its time constant; blind, it
    /// carries the push on through the motion alone (k d·v per second) and ignores the
    /// estimate; in between, in proportion; never below zero; a bad input resets it.
    #[test]
    fn the_contact_spring_follows_the_estimate_it_sees_and_the_motion_it_does_not() {
        let dt = 0.005;
        let (k, tau) = (5000.0, 0.05);
        let free = SpringParams {
            stiffness_n_per_m: k,
            time_s: tau,
            max_offset_n: 0.0,
        };
        let mut s = ContactSpring::default();
        // the first step is the estimate
        assert_eq!(s.update(10.0, 0.0, 1.0, &free, dt), 10.0);
        // seen, still: a step of the estimate to 12 N is followed as a first-order lag of tau
        let mut p = 0.0;
        for _ in 0..10 {
            p = s.update(12.0, 0.0, 1.0, &free, dt);
        }
        let expect = 12.0 - 2.0 * (1.0 - dt / tau).powi(10);
        assert!((p - expect).abs() < 1e-9, "{p} against {expect}");
        // blind: the estimate (stuck at 12, now reading 3) is ignored, and 1 mm/s into the
        // surface for 0.2 s adds 1 N
        let start = p;
        for _ in 0..40 {
            p = s.update(3.0, 0.001, 0.0, &free, dt);
        }
        assert!((p - (start + 1.0)).abs() < 1e-9, "{p}");
        // half seen: pulled toward the estimate at half the rate
        let before = p;
        let half = s.update(3.0, 0.0, 0.5, &free, dt);
        assert!((half - (before + 0.5 * dt / tau * (3.0 - before))).abs() < 1e-9);
        // moving off the surface while blind: down to zero, not below
        for _ in 0..400 {
            p = s.update(3.0, -0.01, 0.0, &free, dt);
        }
        assert_eq!(p, 0.0);
        // a bad input returns the estimate and starts afresh from it
        assert_eq!(s.update(7.0, f64::NAN, 1.0, &free, dt), 7.0);
        assert_eq!(s.update(8.0, 0.002, 0.0, &free, dt), 8.0);
        // bounded: 10 mm/s for 1 s while blind (a velocity bias) would be 50 N; it stays within
        // 6 N of the estimate
        let capped = SpringParams {
            max_offset_n: 6.0,
            ..free
        };
        let mut s = ContactSpring::default();
        for _ in 0..200 {
            p = s.update(10.0, 0.01, 0.0, &capped, dt);
        }
        assert_eq!(p, 16.0);
        // off (no time constant): the estimate as it is
        let off = SpringParams {
            time_s: 0.0,
            ..free
        };
        assert_eq!(s.update(4.0, 0.002, 0.0, &off, dt), 4.0);
    }
}
