//! The seed's controller: parallel position/force control in operational space with a
//! sliding-mode motion law around the nominal dynamic model (rigid body, hydrodynamics,
//! friction, moving base) and a sensorless contact-force estimate.
//!
//! # Structure
//!
//! - **Task.** The tool point's pose: 6-D (position, and orientation as a rotation vector,
//!   [`rotation_error`](crate::control::rotation_error)) when the setpoint has a rotation and the
//!   arm has six joints or more;
//!   the 3-D position otherwise. The joints' remaining freedom follows `setpoint.q` through a
//!   joint-space posture term projected into the task's null space.
//! - **Force loop (parallel structure).** With a [`ForceSetpoint`](super::ForceSetpoint)
//!   (direction d into the surface), the push `f = −F̂·d` (F̂ the environment's force on the
//!   tool) is driven to F_d by a PI on `e_F = F_d − f` whose output moves the position
//!   reference along d only: `x_c = x_d + x_F d`, `x_F = k_P e_F + ∫ k_I e_F`. There is no
//!   selection matrix: along d the integral of the force error dominates, across d the
//!   position loop holds x_d. The integral is clamped; out of contact it only creeps (at the
//!   search speed at most, so it has not run the reference far past the surface by the touch);
//!   without a force target it bleeds away. Contact is decided on the push through a short
//!   low-pass, so that a sensorless estimate's free-motion noise does not run the integral at
//!   its contact gain. While a sensorless estimate cannot see the force (every joint that
//!   carries it held by its friction), the integral runs at `force_blind_rate` of its rate,
//!   in proportion to what the estimate sees
//!   ([`ForceEstimator::visibility`](crate::control::ForceEstimator::visibility)).
//! - **Contact spring.** What stuck joints hide is not all lost: the tool still moves against
//!   the surface, and through the contact's stiffness that motion is a force. In contact a
//!   sensorless push is carried on by it, `ṗ = k_c d·v` (v the tool's velocity relative to
//!   the surface), and pulled toward the estimate at the rate the estimate sees
//!   ([`ContactSpring`](crate::control::observer::ContactSpring)); only where the setpoint
//!   says what the surface is fixed to ([`SurfaceFrame`](super::SurfaceFrame)), since a tool
//!   following a world target through the waves moves without pushing.
//! - **Force gains.** Each metre of x_F is k_c newtons through a contact of stiffness k_c, so
//!   the gains are held to `k_I k_c T ≤ 0.25`, `k_P k_c T ≤ 0.0125` for the period T and a
//!   design stiffness (5 kN/m; a stiffer surface still converges, slower and with more
//!   overshoot). The estimated normal force, up to F_d, is also compensated in the equivalent
//!   control, so the motion loop does not fight the contact it is asked to make. Without a
//!   force target the estimate's offset is tared (tracked slowly); it is frozen when one
//!   arrives or while the setpoint says a contact is expected.
//! - **Sliding surface.** With `e = x_c − x`, `ė = ẋ_d − ẋ` (task rows), `s = ė + Λ e`.
//! - **Motion law.** The task acceleration demand `a = Λ ė + K_s sat(s/Φ) + d̂` (plus the
//!   reference's own acceleration, zero here), `q̈* = J#(a − J̇q̇) + (I − J#J) q̈_posture`,
//!   `τ = M̂ q̈* + ĥ(q, q̇, base) + f̂(q̇_r) − Jᵀ F̂_n`: the equivalent control from the nominal
//!   model (M̂ with added mass; ĥ the Coriolis, drag, gravity minus buoyancy and the base's
//!   motion through [`BaseMotion`](crate::model::BaseMotion); f̂ the joint friction, taken at
//!   the reference velocity `q̇_r = J# ẋ_r + (I − J#J) q̇_p`, `ẋ_r = ẋ_d + Λ e`, so that
//!   `J q̇_r − ẋ = s`) plus the robust term inside a
//!   boundary layer Φ, and an integral-type adaptive term `d̂̇ = Γ Φ sat(s/Φ)` (Γ s inside the
//!   layer, rate-capped outside it, clamped) that learns a
//!   slowly varying model error. Since `M̂ J#` maps a task acceleration to torque, the law is
//!   `τ = Jᵀ F_c + null-space term` with `F_c = M̂_x (a − J̇q̇) + …` in operational-space form.
//! - **Singularities.** `J# = Jᵀ(JJᵀ + μ²I)⁻¹` with μ the larger of `μ_max (1 − w/w₀)` below
//!   the manipulability threshold w₀ (w = det(W J Jᵀ W)^(1/2m), the geometric mean of the
//!   singular values of the Jacobian with its linear rows divided by a characteristic length)
//!   and `μ_max (1 − (c_d/c)²)^½` above the damping condition c_d (20 by default; c =
//!   σ_max/σ_min of W J): a single vanishing singular value, as at the Bravo's wrist near C = π,
//!   barely moves the geometric mean, so the condition number damps it. In the damped direction
//!   J#J < I and the posture's null-space share takes over. If the condition number exceeds its
//!   limit (500 by default), task-space motion stops: the joints follow the joint-space
//!   reference (or hold where they were without one), and [`SmcStatus::singular`] says so; it
//!   resumes below 90% of the limit.
//!
//! # Lyapunov argument
//!
//! Write the plant as `M q̈ + h = τ + Jᵀ F_env` and the law as above. Where J has full row rank
//! and μ = 0, `J J# = I` and the closed loop in task coordinates is
//!
//! ```text
//! ẍ = J q̈ + J̇ q̇ = a + δ,    δ = J M⁻¹ [ (M̂ − M) q̈* + (ĥ − h) + Jᵀ (F_env − F̂_n) ]
//! ```
//!
//! δ is the model error seen as a task acceleration (mass, buoyancy, drag, friction and
//! contact-estimate errors). Its friction part is `J M⁻¹ (f̂(q̇_r) − f(q̇))` =
//! `J M⁻¹ [B s_q + (B̂ − B) q̇_r + Coulomb terms]` with `s_q = q̇_r − q̇` (`J s_q = s`): the
//! plant's own viscous friction B acts on s as a damping (`s_qᵀ B s_q ≥ 0` in the joint inertia's
//! metric, where `V_q = ½ s_qᵀ M s_q`), and only the error B̂ − B times the *reference*
//! velocity is left as a bounded disturbance. Compensated at the measured q̇ instead, the
//! error would be `(B̂ − B) q̇`, a negative damping whenever the model overestimates B; on an
//! arm whose viscous friction dwarfs its inertia (the Bravo 7: 11-34 N·m·s/rad against
//! 0.15-0.5 kg·m², ±20 %) that is larger than all the law's damping outside the layer, and
//! the arm runs away. With `ṡ = ẍ_d + Λ ė − ẍ`:
//!
//! ```text
//! ṡ = −K_s sat(s/Φ) − (d̂ + δ)
//! V = ½ sᵀ Λ s,   V̇ = sᵀ Λ ṡ = −Σ λ_i s_i (k_i sat(s_i/Φ_i) + d̂_i + δ_i)
//! ```
//!
//! Outside the boundary layer (|s_i| ≥ Φ_i, sat = sign) each term is
//! `≤ −λ_i |s_i| (k_i − |d̂_i + δ_i|)`, so if `k_i ≥ |δ_i + d̂_i| + η_i` (the robust gain
//! exceeds the bound on the uncompensated model error by a margin η_i > 0),
//! `V̇ ≤ −Σ λ_i η_i |s_i| < 0`: s reaches the layer in finite time (at most |s_i(0)|/η_i)
//! and never leaves it. Inside the layer, `ė_i = −λ_i e_i + s_i` with |s_i| ≤ Φ_i, so
//! `|e_i(t)| ≤ Φ_i/λ_i + |e_i(t₀)| e^{−λ_i (t − t₀)}`: the error settles within Φ_i/λ_i. With
//! a constant δ the adaptive term makes the bound tighter still: inside the layer
//! `V_a = ½ sᵀ Λ K Φ⁻¹ s + ½ Σ λ_i (d̂_i + δ_i)²/Γ_i` has `V̇_a = −Σ λ_i (k_i/Φ_i)² s_i²/…≤ 0`,
//! so s → 0 and e → 0 (LaSalle). The gains below satisfy the sampled-loop conditions
//! `(k_i/Φ_i) T ≤ 0.3` and `λ_i T ≤ 0.15` for the loop period T. On a friction-dominated arm
//! the position loop is, through the friction taken at q̇_r, nearly `ė = −(B̂/B) λ e` (the
//! joints settle on a velocity within a few ms): sampled with one period of delay its poles are
//! the roots of `z² − z + λT`, real up to λT = 0.25 (0.2 with B̂ 25 % above B); the cap is
//! 0.15 because a stiffer loop pushes harder on joints that stiction holds in contact, which
//! the sensorless estimate cannot tell from a contact torque (docs/control-law.md).
//!
//! # Velocity-resolved actuation
//!
//! With [`Actuation::Velocity`] the law commands joint velocities, for arms or rates where a
//! torque loop through the host does not work (heavy gearing whose friction is most of the
//! torque, a slow serial bus) and the devices' own velocity loops do. The structure is the
//! same: the force PI moves the reference, `x_c = x_d + x_F d`; the task error e (the same
//! rows, orientation error and task dimension: 6-D on a six-joint arm with a rotation, 3-D and
//! the posture otherwise) gives the task velocity `v = ẋ_d + Λ e`, and
//!
//! ```text
//! q̇_cmd = J# v + (I − J#J) q̇_p,    q̇_p = q̇_d + √K_p (q_d − q)
//! ```
//!
//! with the same damped least squares J# and singularity handling (above the condition limit
//! the joints follow `q̇_d + λ (q_d − q)` in joint space). This is the torque form's reference
//! velocity q̇_r, so the two share the code. It is a kinematic loop: if the device velocity
//! loops track (q̇ = q̇_cmd) and J has full row rank with μ = 0, `ẋ = J q̇ = ẋ_d + Λ e`, so
//! `ė = −Λ e` and e converges at rate Λ (`V = ½ eᵀ e`, `V̇ = −eᵀ Λ e`). A velocity tracking
//! error of the devices, `q̇ = q̇_cmd + ε`, leaves `ė = −Λ e − J ε`: e settles within
//! `|J ε|/λ`, and to zero where the device loops have an integral (ε → 0 at rest). The
//! sampled loop with one period of delay is `z² − z + λT`, real poles up to λT = 0.25 (the
//! period cap λT ≤ 0.15 holds). In contact the devices' integrals make the position loop
//! stiff, so the force is set by x_c through the contact's stiffness, which is what the force
//! PI's gains are sized for. The robust term, the adaptive term, the model's dynamics and the
//! contact compensation are not used (d̂ stays 0); the model serves the kinematics and the
//! force estimate, which takes the measured joint torque (from the motor currents) as in the
//! torque form.
//!
//! Which actuation suits an arm is measured, not assumed (`mavarm-sitl demo --actuation
//! torque|velocity`; the figures are in docs/control-law.md): the velocity form stands or
//! falls with the devices' own velocity loops, which the simulator does not know.
//!
//! # Super-twisting
//!
//! With [`RobustLaw::SuperTwisting`] the robust term and its integral are Levant's
//! super-twisting algorithm, `u = −k₁ |s|^½ sign s + v`, `v̇ = −k₂ sign s`, which for a
//! disturbance of bounded rate `|δ̇| ≤ L` and `k₁ ≥ 1.5 √L`, `k₂ ≥ 1.1 L` takes s and ṡ to
//! zero in finite time (the strict Lyapunov function of Moreno and Osorio,
//! `V = ζᵀ P ζ`, `ζ = (|s|^½ sign s, v + δ)`, decreases as `−V^½`), with a continuous
//! control: no boundary layer is needed to avoid chattering in continuous time. Here
//! `k₁ = K_s √(1+ε)/√Φ` (so the term equals the boundary layer's `K_s` at `|s| = Φ`) and
//! `k₂ = Γ Φ`, and both signs are smoothed ([`robust_term`]): with σ = s/Φ the term is
//! `K_s √(1+ε) σ/√(|σ|+ε)` and the integral's sign `σ/(|σ|+ε)`, ε = one layer width. A
//! loop sampled at 200 Hz cannot carry the
//! infinite slope of `|s|^½` at zero, and the smoothing caps it at `√((1+ε)/ε) K_s/Φ`, which
//! the period cap holds to `0.3/T` like the boundary layer's. The result is a continuous law
//! that is proportional near s = 0 and grows as √|s| beyond the layer (harder reaching),
//! whose sampled convergence ends in a band of the same order as the boundary layer's. Which
//! of the two does better on a given arm is measured (`mavarm-sitl demo --robust`), not
//! assumed.
//!
//! # Code
//!
//! [`Smc::update`](Controller::update) runs the stages of `stages.rs` over a workspace
//! preallocated with the law: model terms, force estimate, reference, force loop, errors and
//! the singular hold, sliding surface, robust term and demand, resolution through J#, and the
//! output (torques or velocities); `gains.rs` holds the settings and the status.

// Joint and task loops index several parallel fixed-size arrays at once.
#![allow(clippy::needless_range_loop)]

mod gains;
mod stages;
#[cfg(test)]
mod tests;

pub use gains::{
    robust_term, Actuation, PeriodCaps, RobustLaw, SmcGains, SmcStatus, FRICTION_CAPS,
    INERTIAL_CAPS, INERTIAL_PERIODS,
};

use crate::joints::JointVec;
use crate::model::{Jacobian, Model, ModelParams, Workspace, MAX_DOF};

use super::common::{check_dims, cycle_dt, input_finite};
use super::observer::{ForceConfig, ForceEstimator};
use super::{ControlError, ControlInput, ControlOutput, Controller};
use stages::{Measured, SmcData, SmcState};

/// The seed's parallel position/force sliding-mode law (see the module doc).
#[derive(Debug, Clone)]
pub struct Smc {
    model: Model,
    ws: Workspace,
    n: usize,
    gains: SmcGains,
    estimator: ForceEstimator,
    /// Each joint's breakaway torque above its Coulomb level, N·m (0 where none is known).
    breakaway_excess_nm: [f64; MAX_DOF],
    state: SmcState,
    /// The cycle's intermediate values (kept here so nothing lives on a deep stack twice).
    data: SmcData,
    started: bool,
    status: SmcStatus,
}

impl Smc {
    /// From the controller's nominal model, the gains and the force source.
    pub fn new(
        nominal: &ModelParams,
        gains: SmcGains,
        force: ForceConfig,
    ) -> Result<Self, ControlError> {
        let model = Model::new(nominal)?;
        let ws = model.workspace();
        let mut breakaway_excess_nm = [0.0; MAX_DOF];
        for (i, j) in model.params().joints.iter().enumerate() {
            let fs = force.static_friction_nm[i];
            if fs.is_finite() && fs > j.friction_coulomb {
                breakaway_excess_nm[i] = fs - j.friction_coulomb.max(0.0);
            }
        }
        let estimator = ForceEstimator::new(&model, force);
        let n = model.dof();
        Ok(Self {
            breakaway_excess_nm,
            n,
            model,
            ws,
            gains,
            estimator,
            state: SmcState::default(),
            data: SmcData::new(n),
            started: false,
            status: SmcStatus::default(),
        })
    }

    /// [`SmcGains::for_model`] for this period, and the force source.
    pub fn for_period(
        nominal: &ModelParams,
        period_s: f64,
        force: ForceConfig,
    ) -> Result<Self, ControlError> {
        let model = Model::new(nominal)?;
        let g = SmcGains::for_model(&model, period_s);
        Self::new(nominal, g, force)
    }

    pub fn gains(&self) -> &SmcGains {
        &self.gains
    }
    pub fn model(&self) -> &Model {
        &self.model
    }
    /// The last update's status (singularity flag, s, V, force loop).
    pub fn status(&self) -> &SmcStatus {
        &self.status
    }
    /// The force estimator (its observer and residual states).
    pub fn estimator(&self) -> &ForceEstimator {
        &self.estimator
    }
    /// The last tool Jacobian (base frame), for a limiter that runs after the law.
    pub fn jacobian(&self) -> &Jacobian {
        &self.data.terms.jac
    }

    /// Zero torques; in velocity actuation zero velocities (the devices hold where they are).
    fn fail_safe(&mut self, out: &mut ControlOutput) {
        out.torque_nm = JointVec::zeros(self.n);
        out.velocity_rad_s = match self.gains.actuation {
            Actuation::Torque => None,
            Actuation::Velocity => Some(JointVec::zeros(self.n)),
        };
        out.force_estimate_n = None;
        out.force_source = None;
        self.status.invalid_input = true;
        self.started = false;
    }
}

impl Controller for Smc {
    fn name(&self) -> &'static str {
        "smc"
    }

    fn reset(&mut self) {
        self.estimator.reset();
        self.state = SmcState::default();
        self.started = false;
        self.status = SmcStatus::default();
    }

    fn update(
        &mut self,
        input: &ControlInput<'_>,
        out: &mut ControlOutput,
    ) -> Result<(), ControlError> {
        let n = self.n;
        out.torque_nm = JointVec::zeros(n);
        out.velocity_rad_s = None;
        check_dims(n, input)?;
        self.status.invalid_input = false;
        if !input_finite(input) || !input.dt_s.is_finite() {
            self.fail_safe(out);
            return Ok(());
        }
        let dt = cycle_dt(self.started, input.dt_s);
        // the sampled-loop conditions against the period measured now, not only the design one
        let g = if dt > 0.0 {
            self.gains.capped_for_period(dt)
        } else {
            self.gains
        };
        let q = &input.q[..n];
        let qd = &input.qd[..n];
        let sp = input.setpoint;
        let (model, st, d) = (&self.model, &mut self.state, &mut self.data);

        stages::model_terms(model, &mut self.ws, q, qd, input.base, d)?;
        let meas = Measured {
            qd,
            tau: &input.tau_measured[..n],
            sensor: input.sensor_wrench,
            base: input.base,
        };
        stages::force_estimate(&mut self.estimator, &g, st, d, sp, &meas, dt);
        out.force_estimate_n = Some(d.f_env);
        out.force_source = Some(d.source);
        stages::reference(model, &mut self.ws, sp, d)?;
        stages::force_loop(&g, st, d, sp, dt);
        stages::errors(d);
        let dls = stages::singularity(&g, st, d, n, q);
        match (&dls.chol, st.singular) {
            (Some(chol), false) => {
                stages::sliding_surface(&g, d);
                stages::robust_demand(&g, st, d, dt);
                stages::resolve(&g, d, chol, sp, n, q, qd);
            }
            _ => stages::follow_joints(&g, st, d, sp, n, q, qd),
        }
        let finite = match g.actuation {
            Actuation::Torque => stages::equivalent_control(
                model,
                &g,
                st,
                d,
                &self.breakaway_excess_nm,
                qd,
                &mut out.torque_nm,
            ),
            Actuation::Velocity => {
                let (v, ok) = stages::velocity_command(d, n);
                out.velocity_rad_s = Some(v);
                ok
            }
        };
        self.started = true;
        if !finite {
            self.fail_safe(out);
            return Ok(());
        }
        self.status = SmcStatus {
            task_dim: d.m,
            singular: st.singular,
            condition_number: dls.condition,
            manipulability: dls.manipulability,
            damping: dls.damping,
            s: d.s,
            lyapunov: d.v_lyap,
            error: d.e,
            adaptive: st.adaptive,
            push_force_n: d.push,
            force_offset_m: d.x_f,
            in_contact: d.in_contact,
            estimate_visibility: d.seen,
            spring_n: d.spring_n,
            invalid_input: false,
        };
        Ok(())
    }
}
