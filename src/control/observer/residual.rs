//! The torque residual.
//!
//! What public Bravo controllers do: the measured torque against the model's torque,
//! `τ_ext ≈ (M q̈ + h_without_friction + f_f) − τ_measured` (signed as the environment's torque
//! on the joints, like the observer's r), with q̈ a filtered derivative of q̇. Near zero speed the
//! friction is unknown inside
//! `±f_c` (stiction), so a joint slower than `stiction_velocity` has its residual passed
//! through a dead band of its Coulomb level instead of a friction model subtracted. The result
//! is low-passed at the configured bandwidth.

// Joint loops index several parallel fixed-size arrays at once.
#![allow(clippy::needless_range_loop)]

use crate::model::{JointMatrix, Model, MAX_DOF};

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
