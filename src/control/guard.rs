//! The force guard: the contact force that the safety limits act on, the same whatever the law,
//! with the uncertainty it is known to.
//!
//! A law's own estimate serves its force loop, and its zero is tracked while the tool moves
//! freely (the model's error changes with the pose): a limit on it is blind to a push that
//! builds during a move or a stream, which the tracked zero takes in. The guard keeps an
//! estimate that nothing tares away:
//! - with the wrist sensor, its reading at the tool point as the cycle has it (tared at its
//!   first reading, or on an explicit tare), stated to 1 N + 3 %;
//! - without it, the momentum observer through the stiction rule on the nominal model, never
//!   tared, stated to what the model's errors can make of it at this pose: per joint, a share
//!   of the gravity and buoyancy torque (the links' weights), of the measured torque (the
//!   torque constants), of the friction of a moving joint, and the whole breakaway band of a
//!   stuck one, carried to the tool point by the same pseudo-inverse as the force
//!   (`Σ_k |A e_k| u_k`, `A = (J_v J_vᵀ + μ² I)⁻¹ J_v`). A calibrated arm knows its weights and
//!   torque constants better and states less.
//!
//! Sensorless, the guard also says when it is blind ([`GuardReading::blind`]): every joint a
//! tool force would load stuck with its torque inside its breakaway band. Gearing that does not
//! backdrive (the Alpha 5's 1754:1) is blind so whenever it holds still; only a wrist sensor
//! sees a force then.
//!
//! [`GuardReading::surely_above`] is what trips the limit: the sensor's reading above it, or
//! the sensorless force less its uncertainty above it. An uncalibrated arm thus widens its
//! uncertainty instead of faulting on its model's error in free water; the price is that its
//! force may go that much past the limit before the guard is sure.

// Joint loops index several parallel fixed-size arrays at once.
#![allow(clippy::needless_range_loop)]

use nalgebra::{Matrix3, Vector3};

use super::common::LawTerms;
use super::observer::{ForceConfig, ForceEstimator};
use super::{ControlError, ForceSource, ToolWrench};
use crate::model::{BaseMotion, Model, Terms, Workspace, MAX_DOF};

/// The shares of the model's terms the guard states as its uncertainty (dimensionless).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GuardMargins {
    /// Of each joint's gravity and buoyancy torque: the links' weights in water.
    pub weight: f64,
    /// Of each joint's measured torque: the torque constants.
    pub torque: f64,
    /// Of a moving joint's model friction.
    pub friction: f64,
    /// Of a stuck joint's breakaway band (1: anywhere in it).
    pub stuck: f64,
    /// Added to every joint, N·m (the inertia the quasi-static balance leaves out, noise).
    pub floor_nm: f64,
}

impl GuardMargins {
    /// An arm described by its arm file alone: weights to ±15 %, torque constants to ±10 %
    /// (the priors the calibration starts from), friction to ±25 %.
    pub const UNCALIBRATED: Self = Self {
        weight: 0.15,
        torque: 0.10,
        friction: 0.25,
        stuck: 1.0,
        floor_nm: 0.5,
    };
    /// After `mavarm calibrate`: what its fits left (4-8 % on the ratios, measured).
    pub const CALIBRATED: Self = Self {
        weight: 0.06,
        torque: 0.06,
        friction: 0.15,
        stuck: 1.0,
        floor_nm: 0.5,
    };
}

/// A joint whose Jacobian column is at least this share of the largest carries a tool force
/// (the Alpha 5's wrist roll, on the tool's axis, does not).
pub const LOADED_SHARE: f64 = 0.05;

/// The wrist sensor's stated accuracy: this much, N, plus [`SENSOR_SHARE`] of the reading.
pub const SENSOR_FLOOR_N: f64 = 1.0;
pub const SENSOR_SHARE: f64 = 0.03;

/// One cycle's guarded force.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GuardReading {
    /// The environment's force on the tool, base frame, N.
    pub force_n: Vector3<f64>,
    /// How far from the true force it may be (a bound on the norm of the error), N.
    pub uncertainty_n: f64,
    pub source: ForceSource,
    /// Sensorless and blind: every joint that a force on the tool would load is at rest
    /// against its stiction with its torque (less gravity and buoyancy) inside its breakaway
    /// band, so a push on the tool up to that band moves nothing and changes no current (a
    /// wall pushed onto a non-backdrivable arm by the waves). The force is then not observed;
    /// the uncertainty only bounds it.
    pub blind: bool,
}

impl GuardReading {
    /// The smallest force magnitude consistent with the reading, N.
    pub fn lower_bound_n(&self) -> f64 {
        (self.force_n.norm() - self.uncertainty_n).max(0.0)
    }

    /// The force is above `limit_n` for sure: the sensor's reading above it, or the
    /// sensorless force less its uncertainty.
    pub fn surely_above(&self, limit_n: f64) -> bool {
        match self.source {
            ForceSource::Sensor => self.force_n.norm() > limit_n,
            _ => self.lower_bound_n() > limit_n,
        }
    }

    /// The force as the limiter should act on it: the reading, or sensorless its lower bound
    /// along its direction.
    pub fn limiting_force_n(&self) -> Vector3<f64> {
        let f = self.force_n.norm();
        match self.source {
            ForceSource::Sensor => self.force_n,
            _ if f > 0.0 => self.force_n * (self.lower_bound_n() / f),
            _ => Vector3::zeros(),
        }
    }
}

/// The guard's own model, workspace and estimator (see the module doc).
#[derive(Debug, Clone)]
pub struct ForceGuard {
    model: Model,
    ws: Workspace,
    terms: LawTerms,
    estimator: ForceEstimator,
    margins: GuardMargins,
    /// Each joint's breakaway band, N·m (0: not identified, the joint's Coulomb level used).
    band: [f64; MAX_DOF],
    stiction_velocity: f64,
}

impl ForceGuard {
    /// A guard on `model` (the controller's nominal one) with the observer's settings of
    /// `force` (its breakaway torques and torque delay; the source is the observer, or the
    /// sensor when one is fitted).
    pub fn new(model: Model, force: ForceConfig, margins: GuardMargins) -> Self {
        let mut band = [0.0; MAX_DOF];
        for (i, j) in model.params().joints.iter().enumerate().take(MAX_DOF) {
            let fs = force.static_friction_nm[i];
            band[i] = if fs.is_finite() && fs > 0.0 {
                fs.max(j.friction_coulomb)
            } else {
                j.friction_coulomb
            };
        }
        Self {
            ws: model.workspace(),
            terms: LawTerms::new(model.dof()),
            estimator: ForceEstimator::new(&model, force),
            stiction_velocity: force.residual.stiction_velocity_rad_s,
            model,
            margins,
            band,
        }
    }

    pub fn margins(&self) -> &GuardMargins {
        &self.margins
    }

    /// Start again (after a gap in the readings).
    pub fn reset(&mut self) {
        self.estimator.reset();
    }

    /// One cycle at the measured state; `sensor` is the wrist sensor's wrench at the tool
    /// point, if one is fitted and read this cycle.
    pub fn update(
        &mut self,
        q: &[f64],
        qd: &[f64],
        tau_measured: &[f64],
        base: &BaseMotion,
        sensor: Option<&ToolWrench>,
        dt_s: f64,
    ) -> Result<GuardReading, ControlError> {
        let n = self.model.dof();
        if q.len() < n || qd.len() < n || tau_measured.len() < n {
            return Err(ControlError::Dimension {
                what: "q, qd and the measured torque",
                expected: n,
                got: q.len().min(qd.len()).min(tau_measured.len()),
            });
        }
        let (q, qd, tau) = (&q[..n], &qd[..n], &tau_measured[..n]);
        self.terms
            .evaluate(&self.model, &mut self.ws, q, qd, base)?;
        let (force_n, source) =
            self.estimator
                .update(&self.terms.estimator_terms(), qd, tau, sensor, dt_s);
        let (uncertainty_n, blind) = match source {
            ForceSource::Sensor => (SENSOR_FLOOR_N + SENSOR_SHARE * force_n.norm(), false),
            _ => {
                let mut g = [0.0; MAX_DOF];
                self.model.gravity_torques(
                    q,
                    &base.gravity,
                    Terms::all(),
                    &mut self.ws,
                    &mut g[..n],
                )?;
                (
                    self.sensorless_uncertainty(&g[..n], qd, tau),
                    self.blind(&g[..n], qd, tau),
                )
            }
        };
        let uncertainty_n = if uncertainty_n.is_finite() {
            uncertainty_n
        } else {
            f64::INFINITY
        };
        Ok(GuardReading {
            force_n,
            uncertainty_n,
            source,
            blind,
        })
    }

    /// Whether every joint that a tool force loads (its Jacobian column at least
    /// [`LOADED_SHARE`] of the largest) is stuck with its torque less `g` inside its band.
    fn blind(&self, g: &[f64], qd: &[f64], tau: &[f64]) -> bool {
        let n = g.len();
        let widest = (0..n).map(|k| self.column(k).norm()).fold(0.0, f64::max);
        if !(widest.is_finite() && widest > 0.0) {
            return false;
        }
        (0..n)
            .filter(|&k| self.column(k).norm() >= LOADED_SHARE * widest)
            .all(|k| qd[k].abs() < self.stiction_velocity && (tau[k] - g[k]).abs() < self.band[k])
    }

    /// `Σ_k |A e_k| u_k` at the Jacobian of the last update (see the module doc).
    fn sensorless_uncertainty(&self, g: &[f64], qd: &[f64], tau: &[f64]) -> f64 {
        let n = g.len();
        let m = &self.margins;
        let mut a = Matrix3::zeros();
        for k in 0..n {
            let col = self.column(k);
            a += col * col.transpose();
        }
        let mu = self.estimator.config().pinv_damping;
        for i in 0..3 {
            a[(i, i)] += mu * mu;
        }
        let Some(ch) = a.cholesky() else {
            return f64::INFINITY;
        };
        let joints = &self.model.params().joints;
        let mut total = 0.0;
        for k in 0..n {
            let j = &joints[k];
            let friction = if qd[k].abs() < self.stiction_velocity {
                m.stuck * self.band[k]
            } else {
                m.friction * (j.friction_coulomb + j.friction_viscous * qd[k].abs())
            };
            let u = m.weight * g[k].abs() + m.torque * tau[k].abs() + friction + m.floor_nm;
            total += ch.solve(&self.column(k)).norm() * u;
        }
        total
    }

    /// Column k of the tool's linear Jacobian.
    fn column(&self, k: usize) -> Vector3<f64> {
        let j = &self.terms.jac;
        Vector3::new(j[(0, k)], j[(1, k)], j[(2, k)])
    }
}

#[cfg(test)]
mod tests;
