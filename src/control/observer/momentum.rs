//! The generalised-momentum observer.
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
//! Inside the laws (through [`ForceEstimator`](super::ForceEstimator)) `(C + Cᵀ) q̇ = Ṁ q̇` is
//! taken from the change
//! of M over the step, `(M_k − M_{k−1}) q̇_k / T`, which the law computes anyway: the same
//! momentum balance at a fraction of the cost of the Coriolis matrix (the error is second
//! order in T). [`MomentumObserver::update`] forms C itself.
//!
//! The tool force follows from `r ≈ Jᵀ F` by a damped pseudo-inverse of `Jᵀ` over the
//! linear rows (a point contact, no moment): `F̂ = (J_v J_vᵀ + μ² I)⁻¹ J_v r`.
//!

// Joint loops index several parallel fixed-size arrays at once.
#![allow(clippy::needless_range_loop)]

use crate::model::{BaseMotion, JointMatrix, Model, ModelError, Terms, Workspace, MAX_DOF};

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
    pub(super) n: usize,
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
    /// stiction rule uses when a stuck joint starts to slip (see
    /// [`ForceEstimator`](super::ForceEstimator)).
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
        base: &BaseMotion,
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
