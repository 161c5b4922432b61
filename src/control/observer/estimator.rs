//! The estimator that chooses: the sensor, the momentum observer or the torque residual as
//! [`ForceConfig`] says, the observer through the stiction rule, the measured torque lined up
//! with the momentum, and the tool force from the joints' external torques.
//!
//! # The stiction rule
//!
//! A joint at rest holds any torque up to its breakaway level `f_s` by friction, so its
//! residual (the applied torque the model cannot explain) is the external torque plus an
//! unknown friction in `[−f_s, f_s]`. Taken as it is, it turns every torque a stuck joint
//! holds into a force, in free motion and against a wall the arm never reached
//! (docs/force-estimation.md). The rule ([`ForceConfig::stiction_hold`]) treats each joint slower
//! than
//! `stiction_velocity_rad_s` as stuck and keeps its last external torque `τ̂_i` for as long as
//! that stays consistent with what the joint shows, `|r_i − τ̂_i| ≤ f_s,i`: a play operator of
//! width f_s, `τ̂_i ← clamp(τ̂_i, r_i − f_s,i, r_i + f_s,i)`. A moving joint's friction is the
//! model's, and there `τ̂_i = r_i`. When a stuck joint slips again its observer state is moved
//! to `τ̂_i` ([`MomentumObserver::set_residual`]): left alone, the residual would carry the
//! friction it had taken for a force while stuck into the slip and decay from it at `K_O`
//! (a spike at each breakaway). What a stuck joint cannot tell is then not
//! guessed: the force estimate moves only when the joints give evidence, by slipping or by a
//! torque beyond the friction they can hold. In contact, the tool's motion against the surface
//! is evidence too: [`ContactSpring`](super::ContactSpring) carries the push on through it while
//! the joints are
//! stuck ([`ForceEstimator::visibility`] says how much they show). The rule needs the breakaway
//! torque identified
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
//! bandwidth (docs/force-estimation.md has the figures). [`ForceConfig::torque_delay_s`] uses the
//! measured torque that much later (linearly
//! interpolated over the last two cycles, up to two cycles), the same in the observer and the
//! residual. [`default_torque_delay_s`] is what the runtime uses unless told otherwise.
//!

// Joint loops index several parallel fixed-size arrays at once.
#![allow(clippy::needless_range_loop, clippy::too_many_arguments)]

use nalgebra::{Matrix3, Vector3};

use crate::model::{Jacobian, JointMatrix, Model, MAX_DOF};

use super::super::{ForceSource, ToolWrench};
use super::{MomentumObserver, ObserverGains, ResidualConfig, TorqueResidual};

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
    /// misplaces the friction of the joints that do move.
    pub friction_velocity_rad_s: f64,
    /// The observer's stiction rule (see the module doc): a joint slower than
    /// `residual.stiction_velocity_rad_s` keeps its last external torque for as long as the
    /// residual stays within its breakaway torque of it, since a stuck joint's friction can be
    /// anything in that band. Only joints with an identified breakaway torque
    /// (`static_friction_nm`). Off: the observer's residual as it is.
    pub stiction_hold: bool,
    /// Each joint's identified breakaway (static friction) torque, N·m, model order: the band
    /// of the observer's stiction rule. 0 where it was not identified: the rule leaves that
    /// joint alone (a guessed band hides more contact torque than it removes friction).
    pub static_friction_nm: [f64; MAX_DOF],
    /// How much later than it was read the measured torque enters the estimate, s (see the
    /// module doc): 0 takes it as read. At most two cycles count.
    pub torque_delay_s: f64,
}

/// The velocity filter's share of [`ForceConfig::torque_delay_s`]: how far a joint's reported
/// velocity lags its true one, s: the delay that read the simulated Bravo 7's free approach
/// best (docs/force-estimation.md). A real arm's filter is its firmware's: an installation
/// that knows it sets `runtime.torque_delay_s`.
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
    pub(super) cfg: ForceConfig,
    observer: MomentumObserver,
    residual: TorqueResidual,
    mass_prev: JointMatrix,
    have_prev: bool,
    /// The model's viscous and Coulomb friction, and the observer's smoothing width per joint.
    fv: [f64; MAX_DOF],
    fc: [f64; MAX_DOF],
    vs: [f64; MAX_DOF],
    /// The observer's external torques through the stiction rule, N·m.
    pub(super) held: [f64; MAX_DOF],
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
    pub(super) fn delayed_torque(&mut self, tau: &[f64], dt_s: f64) -> [f64; MAX_DOF] {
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
