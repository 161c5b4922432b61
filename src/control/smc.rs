//! The seed's controller: parallel position/force control in operational space with a
//! sliding-mode motion law around the nominal dynamic model (rigid body, hydrodynamics,
//! friction, moving base) and a sensorless contact-force estimate.
//!
//! # Structure
//!
//! - **Task.** The tool point's pose: 6-D (position, and orientation as a rotation vector,
//!   [`rotation_error`]) when the setpoint has a rotation and the arm has six joints or more;
//!   the 3-D position otherwise. The joints' remaining freedom follows `setpoint.q` through a
//!   joint-space posture term projected into the task's null space.
//! - **Force loop (parallel structure).** With a [`ForceSetpoint`](super::ForceSetpoint)
//!   (direction d into the surface), the push `f = −F̂·d` (F̂ the environment's force on the
//!   tool) is driven to F_d by a PI on `e_F = F_d − f` whose output moves the position
//!   reference along d only: `x_c = x_d + x_F d`, `x_F = k_P e_F + ∫ k_I e_F`. There is no
//!   selection matrix: along d the integral of the force error dominates (it keeps moving x_c
//!   until the force is right), across d the position loop holds x_d. Anti-windup: the integral
//!   is clamped; out of contact it only creeps (at the search speed at most, so that it has not
//!   run the reference far past the surface by the time the tool touches it), and without a
//!   force target it bleds away with a time constant. Contact is decided on the push through a
//!   short low-pass (50 ms), so that a sensorless estimate's free-motion noise, which flicks
//!   past the threshold for a cycle at a time, does not run the integral at its contact gain
//!   (on the simulated Alpha 5 those flicks had run the reference 16-19 mm ahead of its target
//!   by the touch). In contact, while a sensorless estimate cannot see the force (every joint
//!   that carries it held by its friction: the estimate is the last force the joints showed),
//!   the integral runs at `force_blind_rate` of its rate, in proportion to what it sees in
//!   between ([`ForceEstimator::visibility`]). What the joints hide is not all lost: the tool
//!   still moves against the surface (the free joints slip, the vehicle carries the base), and
//!   through the contact's stiffness that motion is a force. In contact a sensorless push is
//!   carried on by it, `ṗ = k_c d·v` with v the tool's velocity relative to the earth (the
//!   joints' `J_v q̇` plus the base's `v_b + ω × x`), and pulled toward the estimate at the
//!   rate the estimate sees ([`ContactSpring`]). Only where the setpoint says what the surface
//!   is fixed to ([`ForceSetpoint::surface`](super::ForceSetpoint)): the earth (with the
//!   vehicle's velocity known), or the base (the joints' motion alone); told nothing, the
//!   spring would take the motion with which the tool follows a world target through the waves
//!   for a push (9.6 / 13.1 N steady errors offline). Each metre of x_F is k_c newtons through
//!   a contact of stiffness k_c, so the gains are held to `k_I k_c T ≤ 0.25`,
//!   `k_P k_c T ≤ 0.0125` for the period T and a design stiffness (5 kN/m: the seed's wall; a
//!   stiffer surface still converges, slower and with more overshoot).
//!   The estimated normal force, up to F_d, is also compensated in the equivalent control, so
//!   the motion loop does not fight the contact it is asked to make. While there is no force
//!   target the estimate's offset is tared (tracked slowly), and frozen when one arrives or
//!   while the setpoint says a contact is expected (a contact task's approach: a force that
//!   builds slower than the tare's time constant would otherwise be tared away).
//! - **Sliding surface.** With `e = x_c − x`, `ė = ẋ_d − ẋ` (task rows), `s = ė + Λ e`.
//! - **Motion law.** The task acceleration demand `a = Λ ė + K_s sat(s/Φ) + d̂` (plus the
//!   reference's own acceleration, zero here), `q̈* = J#(a − J̇q̇) + (I − J#J) q̈_posture`,
//!   `τ = M̂ q̈* + ĥ(q, q̇, base) + f̂(q̇_r) − Jᵀ F̂_n`: the equivalent control from the nominal
//!   model (M̂ with added mass; ĥ the Coriolis, drag, gravity minus buoyancy and the base's
//!   motion through [`BaseMotion`]; f̂ the joint friction, taken at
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
//! the roots of `z² − z + λT`, real up to λT = 0.25 (0.2 with B̂ 25 % above B). λT = 0.3 halves
//! the approach error at the serial bus's 33 Hz, but the stiffer loop pushes harder on joints
//! that stiction holds in contact, and the sensorless force estimate (which cannot tell that
//! push from a contact torque) and so the force get worse by about a third.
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
//! Which actuation suits an arm is measured (`mavarm-sitl demo --actuation torque|velocity`,
//! the contact scenario). On the Alpha 5 (1754:1, about 45 Hz on its serial bus in the
//! simulator, sensorless) the velocity form tracks better (slide 0.9 mm against 1.7 mm,
//! retract 2.0 mm against 4.1 mm RMS) with the same contact force (steady errors of 1.8-2.2 N
//! against 1.2-2.4 N, the run-to-run spread as large). On the Bravo 7 it is much worse (15-30
//! mm against 1-3 mm, the contact lost while sliding, a joint over its 0.5 rad/s limit in most
//! cycles). Not stick/slip alone: with the model's friction (`--friction-as-model`, no
//! stiction) it is still 10-25 mm. The simulated devices' velocity PI (10 N·m·s/rad,
//! 100 N·m/rad) is soft against the Bravo's viscous friction (34 N·m·s/rad): its fast response
//! carries a quarter of the command, the rest comes through its integral, slower than Λ; the
//! torque form compensates that friction at q̇_r itself. With that loop ten times stiffer
//! (100 N·m·s/rad, 1000 N·m/rad; tried in the simulator, not kept) the velocity form matches
//! the torque form on the Bravo (0.8-2.2 mm RMS, steady force errors 0.8-1.0 N against
//! 0.7-0.8 N). So on the Bravo it stands or falls with the device's own velocity loop, which
//! the simulator does not know: keep torques there.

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

// Joint and task loops index several parallel fixed-size arrays at once.
#![allow(clippy::needless_range_loop)]

use nalgebra::{Matrix6, Vector3, Vector6};

use crate::joints::JointVec;
use crate::model::{
    BaseMotion, Jacobian, JointMatrix, Model, ModelParams, Terms, Workspace, MAX_DOF,
};

use super::observer::{
    ContactSpring, EstimatorTerms, ForceConfig, ForceEstimator, ForceTare, SpringParams,
};
use super::{
    rotation_error, ControlError, ControlInput, ControlOutput, Controller, ForceSource,
    SurfaceFrame,
};

/// The robust term of the motion law.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum RobustLaw {
    /// `K_s sat(s/Φ)`, with the integral `d̂̇ = Γ Φ sat(s/Φ)` (the default).
    #[default]
    BoundaryLayer,
    /// Super-twisting: `K_s √(1+ε) σ/√(|σ|+ε)` with `σ = s/Φ` (a √|s| law, continuous
    /// through zero, equal to the boundary layer's `K_s` at `|s| = Φ` and growing as √|s|
    /// beyond), with the integral `d̂̇ = Γ Φ σ/(|σ|+ε)`: both of the algorithm's signs
    /// smoothed over ε = 1 layer width, which a 200 Hz sampled loop needs (see the module doc).
    SuperTwisting,
}

impl RobustLaw {
    pub fn as_str(&self) -> &'static str {
        match self {
            RobustLaw::BoundaryLayer => "boundary layer",
            RobustLaw::SuperTwisting => "super-twisting",
        }
    }
}

/// What the law commands the joints with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Actuation {
    /// Joint torques (the motion law above; the runtime turns them into motor currents where
    /// the arm takes current). The default.
    #[default]
    Torque,
    /// Joint velocities, velocity-resolved (see the module doc): the same force loop and task
    /// error, `q̇_cmd = J# (ẋ_d + Λ e) + (I − J#J) q̇_posture`, for the device's own velocity
    /// loops to track.
    Velocity,
}

impl Actuation {
    pub fn as_str(&self) -> &'static str {
        match self {
            Actuation::Torque => "torque",
            Actuation::Velocity => "velocity-resolved",
        }
    }
}

/// The smoothing ε of the super-twisting signs, in layer widths.
const ST_EPS: f64 = 1.0;

/// The sliding-mode law's gains. Task rows are x, y, z (m) then the rotation vector (rad).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SmcGains {
    /// Torques (the default) or velocity-resolved joint velocities.
    pub actuation: Actuation,
    /// The robust term: boundary layer or super-twisting.
    pub robust: RobustLaw,
    /// Surface slope Λ, 1/s.
    pub lambda: [f64; 6],
    /// Robust gain K_s, m/s² (rad/s²).
    pub k_s: [f64; 6],
    /// Boundary-layer width Φ, m/s (rad/s).
    pub phi: [f64; 6],
    /// Adaptation rate Γ of the model-error term d̂, 1/s² (0: off).
    pub adapt_rate: [f64; 6],
    /// |d̂| limit, m/s² (rad/s²).
    pub adapt_limit: [f64; 6],
    /// Posture (null-space) and singular-hold stiffness, 1/s², and damping, 1/s.
    pub posture_kp: f64,
    pub posture_kd: f64,
    /// Force PI: proportional m/N, integral m/(N·s), and the offset's limit, m.
    pub force_kp_m_per_n: f64,
    pub force_ki_m_per_ns: f64,
    pub force_offset_limit_m: f64,
    /// Time constant of the integral's bleed without a force target, s.
    pub force_bleed_s: f64,
    /// The share of the force integral's rate left in contact while the estimate cannot see
    /// the force (every joint that carries it held by its friction:
    /// [`ForceEstimator::visibility`]), 0..1; in between, in proportion. The estimate is then
    /// the last one the joints showed, and an integral that ran on it moved the reference
    /// millimetres into (or out of) the surface while the arm crept along the joints that
    /// still moved: on the contact scenario's seed 4, the true force swung to 5 and to 17 N
    /// while the estimate held 10. Not 0: with the arm wholly stuck (calm water, no waves to
    /// break it loose) a frozen integral would never press it through its friction. 1: off.
    pub force_blind_rate: f64,
    /// Out of contact with a force target the integral moves the reference at most this
    /// fast, m/s (the speed at which the tool looks for the surface past its target).
    pub force_search_speed_m_s: f64,
    /// The contact stiffness the force loop is designed for, N/m: its gains are kept to
    /// `k_i k_c T ≤ 0.25` and `k_p k_c T ≤ 0.0125` for the loop period T; also the spring
    /// the sensorless estimate is carried on with while stuck joints hide the force
    /// ([`ContactSpring`]).
    pub contact_stiffness_n_per_m: f64,
    /// Time constant of [`ContactSpring`], s: in contact a sensorless estimate's push is
    /// carried on through the tool's motion against the surface (at `contact_stiffness_n_per_m`)
    /// and pulled toward the estimate within this time, at the rate the estimate can see the
    /// force. 0: off (the estimate as the joints show it).
    pub contact_spring_time_s: f64,
    /// The most the contact spring may move the push from the estimate, N (0: no bound).
    pub contact_spring_max_n: f64,
    /// A push above this (or above half the force target, if less) is contact, N.
    pub contact_threshold_n: f64,
    /// Time constant of the low-pass on the push that decides contact (and how much of the
    /// proportional action is in), s: a sensorless estimate's free-motion noise flicks above
    /// the threshold for a cycle or two, and each such cycle ran the integral at its contact
    /// gain (0: the raw push).
    pub contact_filter_s: f64,
    /// Share of the estimated normal contact force cancelled in the equivalent control, 0..1.
    pub contact_compensation: f64,
    /// Largest DLS damping μ_max, and the manipulability threshold w₀ below which it acts
    /// (geometric mean of the singular values of W J, dimensionless).
    pub dls_damping_max: f64,
    pub manipulability_threshold: f64,
    /// Characteristic length L of the weighting W = diag(1/L·I₃, I₃) under which the condition
    /// number and the manipulability are taken, m.
    pub jacobian_length_m: f64,
    /// Time constant of the force tare, s: while there is no force target and no contact
    /// expected, the estimate's offset (model error, sensor bias) is tracked and then
    /// subtracted.
    pub tare_time_s: f64,
    /// Condition number (of W J) above which the DLS damping grows, from 0 here to μ_max
    /// where the condition is infinite: `μ² = μ_max² (1 − (c_d/c)²)`.
    pub damping_condition: f64,
    /// Condition number above which task-space motion stops.
    pub condition_limit: f64,
    /// Width of the smooth sign of the Coulomb friction compensated at the reference velocity,
    /// rad/s (at least the model's own smoothing velocity).
    pub friction_smoothing_rad_s: f64,
    /// A joint slower than this, rad/s, is taken as stuck, and the friction compensated at
    /// the reference velocity rises from its Coulomb level to its breakaway torque (where
    /// the force configuration gives one), so a stuck joint that the reference moves breaks
    /// away at once instead of waiting for the error to build the difference (0: off).
    pub breakaway_velocity_rad_s: f64,
    /// A stuck joint given its breakaway torque in one cycle gets the Coulomb level alone in
    /// the next: the reading that tells whether it broke away comes a cycle late (over the
    /// Bravo's UDP port each cycle reads the replies to the previous cycle's datagram), and
    /// given twice in a row the excess lands on a joint already slipping, a jolt in the force
    /// at every slip (measured: a 20-24 Hz ripple in the contact force). The breakaway is
    /// then given every other cycle while the joint stays stuck. Off by default (fresh
    /// readings); `mavarm run` sets it over UDP (`SMC_BREAKAWAY` 1).
    pub breakaway_pulsed: bool,
}

impl Default for SmcGains {
    /// For a Bravo 7 class arm at 200 Hz: Φ/λ = 5 mm and 20 mrad, K_s/Φ = 50 /s; the adaptive
    /// term takes the steady error well inside that.
    fn default() -> Self {
        Self {
            actuation: Actuation::Torque,
            robust: RobustLaw::BoundaryLayer,
            lambda: [10.0; 6],
            k_s: [2.5, 2.5, 2.5, 10.0, 10.0, 10.0],
            phi: [0.05, 0.05, 0.05, 0.2, 0.2, 0.2],
            adapt_rate: [200.0; 6],
            adapt_limit: [5.0, 5.0, 5.0, 20.0, 20.0, 20.0],
            posture_kp: 25.0,
            posture_kd: 10.0,
            force_kp_m_per_n: 5e-4,
            force_ki_m_per_ns: 1e-2,
            force_offset_limit_m: 0.05,
            force_bleed_s: 0.5,
            force_blind_rate: 0.2,
            force_search_speed_m_s: 0.01,
            contact_stiffness_n_per_m: 5000.0,
            contact_spring_time_s: 0.05,
            contact_spring_max_n: 6.0,
            contact_threshold_n: 3.0,
            contact_filter_s: 0.05,
            contact_compensation: 1.0,
            dls_damping_max: 0.05,
            manipulability_threshold: 0.1,
            jacobian_length_m: 0.3,
            tare_time_s: ForceTare::TIME_S,
            damping_condition: 20.0,
            condition_limit: 500.0,
            friction_smoothing_rad_s: 0.02,
            breakaway_velocity_rad_s: 0.005,
            breakaway_pulsed: false,
        }
    }
}

impl SmcGains {
    /// The defaults kept inside what a sampled loop of period `period_s` carries:
    /// `(K_s/Φ) T ≤ 0.3`, `λ T ≤ 0.15`, `Γ ≤ (K_s/Φ)²/4` (the adaptive loop critically damped
    /// at most), the posture loop's `ω T ≤ 0.1`, and the force loop's `k_i k_c T ≤ 0.25`,
    /// `k_p k_c T ≤ 0.0125` (k_c the design contact stiffness). The model sets the Jacobian's characteristic
    /// length to half the arm's reach (its summed link offsets).
    pub fn for_model(model: &Model, period_s: f64) -> Self {
        let t = if period_s.is_finite() && period_s > 0.0 {
            period_s
        } else {
            0.005
        };
        let mut g = Self::default().capped_for_period(t);
        let reach: f64 = model
            .params()
            .joints
            .iter()
            .map(|j| j.origin.translation.vector.norm())
            .sum::<f64>()
            + model.params().tool_offset.translation.vector.norm();
        if reach.is_finite() && reach > 0.0 {
            g.jacobian_length_m = (0.5 * reach).clamp(0.05, 2.0);
        }
        g
    }
    /// These gains lowered where a loop of period `t` (s, > 0) cannot carry them (the
    /// conditions of [`SmcGains::for_model`]); unchanged where it can. The law applies it
    /// every update with the measured period, so that late cycles (a loaded bus or machine)
    /// do not take the sampled loop past its margins.
    pub fn capped_for_period(mut self, t: f64) -> Self {
        if !(t.is_finite() && t > 0.0) {
            return self;
        }
        // the robust term's steepest slope is K_s/Φ in the boundary layer, √((1+ε)/ε) K_s/Φ
        // (at s = 0) for super-twisting: both held to 0.3/T
        let steep = match self.robust {
            RobustLaw::BoundaryLayer => 1.0,
            RobustLaw::SuperTwisting => ((1.0 + ST_EPS) / ST_EPS).sqrt(),
        };
        for i in 0..6 {
            let kphi_max = 0.3 / (t * steep);
            if self.phi[i] > 0.0 && self.k_s[i] / self.phi[i] > kphi_max {
                self.k_s[i] = kphi_max * self.phi[i];
            }
            self.lambda[i] = self.lambda[i].min(0.15 / t);
            if self.phi[i] > 0.0 {
                let kphi = self.k_s[i] / self.phi[i];
                self.adapt_rate[i] = self.adapt_rate[i].min(0.25 * kphi * kphi);
            }
        }
        // the force loop closes through the contact: each metre of reference offset is k_c
        // newtons, so its gains scale down with the period (a 44 Hz serial bus takes about a
        // fifth of the 200 Hz gains)
        let kc = if self.contact_stiffness_n_per_m.is_finite() {
            self.contact_stiffness_n_per_m.max(1.0)
        } else {
            5000.0
        };
        self.force_ki_m_per_ns = self.force_ki_m_per_ns.min(0.25 / (kc * t));
        self.force_kp_m_per_n = self.force_kp_m_per_n.min(0.0125 / (kc * t));
        let w_max = 0.1 / t;
        if self.posture_kp > w_max * w_max {
            self.posture_kp = w_max * w_max;
            self.posture_kd = self.posture_kd.min(2.0 * w_max);
        }
        self
    }
}

/// What the law reports about its last update.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SmcStatus {
    /// 6 (pose) or 3 (position); 0 before the first update.
    pub task_dim: usize,
    /// The condition number exceeded its limit: task-space motion stopped, posture held.
    pub singular: bool,
    pub condition_number: f64,
    /// det(JJᵀ)^(1/2m).
    pub manipulability: f64,
    /// The DLS damping μ used.
    pub damping: f64,
    /// The sliding variable s (task rows; rows past `task_dim` zero).
    pub s: [f64; 6],
    /// V = ½ sᵀ Λ s.
    pub lyapunov: f64,
    /// The task error e = x_c − x (m, rad).
    pub error: [f64; 6],
    /// The model-error estimate d̂.
    pub adaptive: [f64; 6],
    /// The estimated push along the force direction, N (0 without a force target).
    pub push_force_n: f64,
    /// The force loop's reference offset x_F along the direction, m.
    pub force_offset_m: f64,
    pub in_contact: bool,
    /// How much of the force along the direction the estimate could see, 0..1
    /// ([`ForceEstimator::visibility`]; 1 without a force target).
    pub estimate_visibility: f64,
    /// How far the contact spring moved the push from what the joints showed, N (0 while it
    /// is off: out of contact, with the sensor, the surface unknown).
    pub spring_n: f64,
    /// The input was not finite: zero torques were output.
    pub invalid_input: bool,
}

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
    /// The joints given their breakaway excess in the last cycle.
    breakaway_given: [bool; MAX_DOF],
    // scratch for the model terms (kept here so nothing lives on a deep stack twice)
    jac: Jacobian,
    mass: JointMatrix,
    // state
    force_integral_m: f64,
    force_dir: Vector3<f64>,
    /// The push through the contact filter ([`SmcGains::contact_filter_s`]), N.
    push_filtered: f64,
    spring: ContactSpring,
    tare: ForceTare,
    eig_warm: [Vector6<f64>; 2],
    adaptive: [f64; 6],
    singular: bool,
    hold_q: [f64; MAX_DOF],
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
        Ok(Self {
            breakaway_excess_nm,
            breakaway_given: [false; MAX_DOF],
            n: model.dof(),
            model,
            ws,
            gains,
            estimator,
            jac: Jacobian::zeros(),
            mass: JointMatrix::zeros(),
            force_integral_m: 0.0,
            force_dir: Vector3::zeros(),
            push_filtered: 0.0,
            spring: ContactSpring::default(),
            tare: ForceTare::default(),
            eig_warm: [Vector6::zeros(); 2],
            adaptive: [0.0; 6],
            singular: false,
            hold_q: [0.0; MAX_DOF],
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
        &self.jac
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

/// Checks the lengths a law needs; shared by the operational-space laws.
pub(crate) fn check_dims(n: usize, input: &ControlInput<'_>) -> Result<(), ControlError> {
    for (what, len) in [
        ("q", input.q.len()),
        ("qd", input.qd.len()),
        ("tau_measured", input.tau_measured.len()),
        ("setpoint.q", input.setpoint.q.len()),
    ] {
        if len != n {
            return Err(ControlError::Dimension {
                what,
                expected: n,
                got: len,
            });
        }
    }
    Ok(())
}

/// True when every number the laws read is finite.
pub(crate) fn input_finite(input: &ControlInput<'_>) -> bool {
    let b = input.base;
    let v3 = |v: &Vector3<f64>| v.iter().all(|x| x.is_finite());
    input.q.is_finite()
        && input.qd.is_finite()
        && input.tau_measured.is_finite()
        && input.setpoint.q.is_finite()
        && input.setpoint.qd.is_finite()
        && v3(&b.omega)
        && v3(&b.domega)
        && v3(&b.linear_velocity)
        && v3(&b.linear_acceleration)
        && v3(&b.gravity)
        && v3(&b.water_velocity)
        && input.setpoint.tool.is_none_or(|t| {
            v3(&t.position_m)
                && v3(&t.velocity_m_s)
                && v3(&t.angular_velocity_rad_s)
                && t.rotation
                    .is_none_or(|r| r.coords.iter().all(|x| x.is_finite()))
        })
        && input
            .setpoint
            .force
            .is_none_or(|f| f.force_n.is_finite() && v3(&f.direction))
}

/// The friction torques of the model's parameters at q̇ (the same law as the RNEA's).
pub(crate) fn friction_torques(model: &Model, qd: &[f64], out: &mut [f64]) {
    for (i, j) in model.params().joints.iter().enumerate().take(out.len()) {
        let mut t = j.friction_viscous * qd[i];
        if j.friction_coulomb > 0.0 && j.friction_smoothing_velocity > 0.0 {
            t += j.friction_coulomb * (qd[i] / j.friction_smoothing_velocity).tanh();
        }
        out[i] = t;
    }
}

/// The bias ĥ(q, q̇, base) into `h`, and the same without friction into `h_nf`: the RNEA
/// without friction, the friction added once (its smooth sign is an update's costliest
/// scalar work).
pub(crate) fn bias_split(
    model: &Model,
    ws: &mut Workspace,
    q: &[f64],
    qd: &[f64],
    base: &BaseMotion,
    h: &mut [f64],
    h_nf: &mut [f64],
) -> Result<(), ControlError> {
    let no_friction = Terms {
        friction: false,
        ..Terms::all()
    };
    model.bias(q, qd, base, no_friction, ws, h_nf)?;
    friction_torques(model, qd, h);
    for (h, nf) in h.iter_mut().zip(h_nf.iter()) {
        *h += nf;
    }
    Ok(())
}

/// The model's friction torques at the reference velocity `qd_r`, the Coulomb level behind a
/// smooth sign of width `smoothing` (or the model's own, if wider).
fn friction_at_reference(model: &Model, qd_r: &[f64], smoothing: f64, out: &mut [f64]) {
    for (i, j) in model.params().joints.iter().enumerate().take(out.len()) {
        let mut t = j.friction_viscous * qd_r[i];
        let w = smoothing.max(j.friction_smoothing_velocity);
        if j.friction_coulomb > 0.0 && w > 0.0 && w.is_finite() {
            t += j.friction_coulomb * (qd_r[i] / w).tanh();
        }
        out[i] = t;
    }
}

/// Damped least squares on the active task rows: solves `(J Jᵀ + μ² I) y = b` and reports
/// the condition number and the manipulability of J. `m` is 3 or 6.
pub(crate) struct Dls {
    pub chol: Option<nalgebra::Cholesky<f64, nalgebra::Const<6>>>,
    pub condition: f64,
    pub manipulability: f64,
    pub damping: f64,
}

/// `warm`: the previous call's extreme eigenvectors (updated here), so that a few iterations
/// suffice while J changes little from one cycle to the next; `None` skips the condition
/// number and the manipulability (reported as 0) and damps with `mu_max`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn dls_factor(
    jac: &Jacobian,
    n: usize,
    m: usize,
    mu_max: f64,
    w0: f64,
    cond_damp: f64,
    length_m: f64,
    warm: Option<&mut [Vector6<f64>; 2]>,
) -> Dls {
    let mut a = Matrix6::<f64>::identity();
    for r in 0..m {
        for c in 0..m {
            a[(r, c)] = (0..n).map(|k| jac[(r, k)] * jac[(c, k)]).sum();
        }
    }
    // the condition and the manipulability on W J, W = diag(1/L, 1/L, 1/L, 1, 1, 1): linear
    // rows per characteristic length, so m and rad weigh alike
    let l = if length_m.is_finite() && length_m > 0.0 {
        length_m
    } else {
        1.0
    };
    let mut aw = a;
    for r in 0..m {
        for c in 0..m {
            let wr = if r < 3 { 1.0 / l } else { 1.0 };
            let wc = if c < 3 { 1.0 / l } else { 1.0 };
            aw[(r, c)] *= wr * wc;
        }
    }
    let Some(warm) = warm else {
        for r in 0..m {
            a[(r, r)] += mu_max * mu_max;
        }
        return Dls {
            chol: a.cholesky(),
            condition: 0.0,
            manipulability: 0.0,
            damping: mu_max,
        };
    };
    let (lo, hi, det) = extreme_eigenvalues(&aw, m, warm);
    let lo = lo.max(0.0);
    let condition = if lo > 0.0 {
        (hi / lo).sqrt()
    } else {
        f64::INFINITY
    };
    let manipulability = det.max(0.0).powf(0.5 / m as f64);
    let mu_w = if manipulability < w0 && w0 > 0.0 {
        mu_max * (1.0 - manipulability / w0)
    } else {
        0.0
    };
    // the condition's share: a single small singular value barely moves the manipulability
    // (a geometric mean), but it is the direction J# blows up in
    let mu_c = if condition > cond_damp && cond_damp > 0.0 {
        let r = cond_damp / condition;
        mu_max * (1.0 - r * r).max(0.0).sqrt()
    } else {
        0.0
    };
    let mu = mu_w.max(mu_c);
    for r in 0..m {
        a[(r, r)] += mu * mu;
    }
    Dls {
        chol: a.cholesky(),
        condition: if condition.is_finite() {
            condition
        } else {
            f64::MAX
        },
        manipulability: if manipulability.is_finite() {
            manipulability
        } else {
            0.0
        },
        damping: mu,
    }
}

/// The smallest and largest eigenvalues and the determinant of the symmetric positive
/// semi-definite top-left m x m block of `a`, cheaply: the determinant from a Cholesky factor,
/// the largest eigenvalue by power iteration and the smallest by inverse iteration on that
/// factor (both with Rayleigh quotients, which converge fast for a symmetric matrix; 16
/// iterations, within a few per cent when the two top or bottom eigenvalues are close). A block
/// that is not positive definite reports a zero smallest eigenvalue.
fn extreme_eigenvalues(
    a: &Matrix6<f64>,
    m: usize,
    warm: &mut [Vector6<f64>; 2],
) -> (f64, f64, f64) {
    let mut b = Matrix6::<f64>::identity();
    for r in 0..m {
        for c in 0..m {
            b[(r, c)] = a[(r, c)];
        }
    }
    let mut start: Vector6<f64> = Vector6::new(1.0, 0.83, 0.71, 0.62, 0.55, 0.49);
    for i in m..6 {
        start[i] = 0.0;
    }
    start /= start.norm();
    // a warm start needs few iterations; a cold one more
    let prepare = |w: &Vector6<f64>| -> (Vector6<f64>, usize) {
        let mut x = *w;
        for i in m..6 {
            x[i] = 0.0;
        }
        let nx = x.norm();
        if nx > 1e-6 && nx.is_finite() {
            (x / nx, 4)
        } else {
            (start, 16)
        }
    };
    let (mut x, iters) = prepare(&warm[0]);
    let mut hi: f64 = 0.0;
    for _ in 0..iters {
        let y: Vector6<f64> = b * x;
        let ny = y.norm();
        if !(ny > 0.0 && ny.is_finite()) {
            break;
        }
        hi = x.dot(&y);
        x = y / ny;
    }
    warm[0] = x;
    let Some(ch) = b.cholesky() else {
        warm[1] = Vector6::zeros();
        return (0.0, hi.max(0.0), 0.0);
    };
    let l = ch.l_dirty();
    let mut det = 1.0;
    for i in 0..m {
        det *= l[(i, i)] * l[(i, i)];
    }
    let (mut x, iters) = prepare(&warm[1]);
    let mut lo: f64 = f64::INFINITY;
    for _ in 0..iters {
        let mut y = ch.solve(&x);
        for i in m..6 {
            y[i] = 0.0;
        }
        let ny = y.norm();
        if !(ny > 0.0 && ny.is_finite()) {
            break;
        }
        // Rayleigh quotient of b at y: xᵀ y / yᵀ y, since b y = x
        lo = x.dot(&y) / (ny * ny);
        x = y / ny;
    }
    warm[1] = x;
    (lo.max(0.0), hi.max(0.0), det)
}

impl Controller for Smc {
    fn name(&self) -> &'static str {
        "smc"
    }

    fn reset(&mut self) {
        self.estimator.reset();
        self.force_integral_m = 0.0;
        self.force_dir = Vector3::zeros();
        self.push_filtered = 0.0;
        self.spring.reset();
        self.tare.reset();
        self.eig_warm = [Vector6::zeros(); 2];
        self.adaptive = [0.0; 6];
        self.singular = false;
        self.hold_q = [0.0; MAX_DOF];
        self.breakaway_given = [false; MAX_DOF];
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
        let dt = if self.started {
            input.dt_s.clamp(0.0, 0.1)
        } else {
            0.0
        };
        // the sampled-loop conditions against the period measured now, not only the design one
        let g = if dt > 0.0 {
            self.gains.capped_for_period(dt)
        } else {
            self.gains
        };
        let q = &input.q[..n];
        let qd = &input.qd[..n];
        let sp = input.setpoint;
        let base = input.base;

        // --- model terms at (q, q̇)
        let pose = self.model.tool_jacobian(q, &mut self.ws, &mut self.jac)?;
        self.model
            .mass_matrix(q, Terms::all(), &mut self.ws, &mut self.mass)?;
        let (mut h, mut h_nf) = ([0.0; MAX_DOF], [0.0; MAX_DOF]);
        bias_split(
            &self.model,
            &mut self.ws,
            q,
            qd,
            base,
            &mut h[..n],
            &mut h_nf[..n],
        )?;
        let jdqd = self.model.tool_jdot_qdot(q, qd, &mut self.ws)?;

        // --- the contact force. The estimator's torque is the measured one (the motor
        // currents through the transmissions) in both actuations: in velocity actuation there
        // is no commanded torque, and the device's velocity loop's current is what the joint
        // applied, which is what the momentum observer and the residual need.
        let terms = EstimatorTerms {
            mass: &self.mass,
            bias: &h[..n],
            bias_no_friction: &h_nf[..n],
            jacobian: &self.jac,
        };
        let (f_env, source) = self.estimator.update(
            &terms,
            qd,
            &input.tau_measured[..n],
            input.sensor_wrench,
            dt,
        );
        // tare: in free motion the offset is tracked; with a force target, or a contact
        // expected, it is kept
        let mut f_env = self.tare.apply(f_env, sp.tracks_tare(), g.tare_time_s, dt);
        // the tool's twist J q̇, and how much of a force along the target's direction the
        // estimate can see (1 without one): the spring and the force loop take both
        let twist = {
            let mut t = Vector6::zeros();
            for k in 0..n {
                t += self.jac.column(k) * qd[k];
            }
            t
        };
        let seen = match sp.force {
            Some(fs) if fs.direction.norm() > 1e-9 => self
                .estimator
                .visibility(&self.jac, &fs.direction.normalize()),
            _ => 1.0,
        };
        let mut spring = 0.0;
        // in contact, without the sensor: the push along the normal carried on through the
        // tool's motion against the surface while stuck joints hide it ([`ContactSpring`])
        match sp.force {
            Some(fs)
                if g.contact_spring_time_s > 0.0
                    && source != ForceSource::Sensor
                    && fs.surface != SurfaceFrame::Unknown
                    && fs.direction.norm() > 1e-9
                    && self.push_filtered > g.contact_threshold_n.min(0.5 * fs.force_n) =>
            {
                let d = fs.direction.normalize();
                let push = -f_env.dot(&d);
                // the tool's velocity relative to the surface, base frame: its own, plus the
                // base's for a surface fixed to the earth
                let mut v = twist.fixed_rows::<3>(0).into_owned();
                if fs.surface == SurfaceFrame::Earth {
                    v += base.linear_velocity + base.omega.cross(&pose.translation);
                }
                let params = SpringParams {
                    stiffness_n_per_m: g.contact_stiffness_n_per_m,
                    time_s: g.contact_spring_time_s,
                    max_offset_n: g.contact_spring_max_n,
                };
                let p = self.spring.update(push, d.dot(&v), seen, &params, dt);
                f_env -= d * (p - push);
                spring = p - push;
            }
            _ => self.spring.reset(),
        }
        out.force_estimate_n = Some(f_env);
        out.force_source = Some(source);

        // --- the target (the setpoint's joints through FK when there is no tool target)
        let six = n >= 6;
        let (x_d, r_d, v_d, w_d) = match sp.tool {
            Some(t) => (
                t.position_m,
                t.rotation.map(|r| r.to_rotation_matrix().into_inner()),
                t.velocity_m_s,
                t.angular_velocity_rad_s,
            ),
            None => {
                let p = self.model.forward_kinematics(&sp.q, &mut self.ws)?;
                (
                    p.translation,
                    Some(p.rotation),
                    Vector3::zeros(),
                    Vector3::zeros(),
                )
            }
        };
        let r_d = if six { r_d } else { None };
        let m = if r_d.is_some() { 6 } else { 3 };

        // --- force loop: PI on the push along d, moving the reference along d
        let bleed = if g.force_bleed_s > 0.0 {
            (-dt / g.force_bleed_s).exp()
        } else {
            0.0
        };
        let lim = g.force_offset_limit_m.abs();
        let mut push = 0.0;
        let mut comp = Vector3::zeros();
        let mut in_contact = false;
        let x_f = match sp.force {
            Some(fs) if fs.direction.norm() > 1e-9 => {
                let d = fs.direction.normalize();
                self.force_dir = d;
                push = -f_env.dot(&d);
                let a = if g.contact_filter_s > 0.0 {
                    1.0 - (-dt / g.contact_filter_s).exp()
                } else {
                    1.0
                };
                self.push_filtered += a * (push - self.push_filtered);
                let felt = self.push_filtered;
                // above the sensorless estimates' noise (a few newtons in free motion), and
                // below half of a small target
                in_contact = felt > g.contact_threshold_n.min(0.5 * fs.force_n);
                let e_f = fs.force_n - push;
                // in contact the integral acts at its gain; out of it (still looking for the
                // surface, or contact lost) it only creeps, at the search speed at most: an
                // integral that ran at its contact gain through the approach would have driven
                // the reference far past the surface by the time the tool touched it
                // the integral creeps only once the target has stopped moving into the surface
                // (a target still on its way there is the approach, not yet the search)
                let rate = g.force_ki_m_per_ns * e_f;
                let v = g.force_search_speed_m_s.abs();
                let rate = if in_contact {
                    let blind = g.force_blind_rate.clamp(0.0, 1.0);
                    rate * (blind + (1.0 - blind) * seen)
                } else if v_d.dot(&d) < v {
                    rate.clamp(-v, v)
                } else {
                    0.0
                };
                self.force_integral_m = (self.force_integral_m + rate * dt).clamp(-lim, lim);
                // the proportional part grows in with the push (none before the touch, all of
                // it from half the target on): ahead of the contact it would only have moved
                // the reference k_P F_d past the target, and the tool would touch that much
                // sooner and faster
                let share = if fs.force_n > 0.0 {
                    (push / (0.5 * fs.force_n)).clamp(0.0, 1.0)
                } else {
                    1.0
                };
                // the estimated push, up to the target, fed forward (it cancels that much of
                // the contact; capped so the feedback can never push harder than asked)
                comp = d
                    * (g.contact_compensation.clamp(0.0, 1.0)
                        * push.clamp(0.0, fs.force_n.max(0.0)));
                (share * g.force_kp_m_per_n * e_f + self.force_integral_m).clamp(-lim, lim)
            }
            _ => {
                self.push_filtered = 0.0;
                self.force_integral_m *= bleed;
                self.force_integral_m
            }
        };
        let x_c = x_d + self.force_dir * x_f;

        // --- task error, surface, demand
        let mut e = [0.0; 6];
        let mut ed = [0.0; 6];
        let ep = x_c - pose.translation;
        for i in 0..3 {
            e[i] = ep[i];
            ed[i] = v_d[i] - twist[i];
        }
        if let Some(rd) = r_d {
            let eo = rotation_error(&(rd * pose.rotation.transpose()));
            for i in 0..3 {
                e[3 + i] = eo[i];
                ed[3 + i] = w_d[i] - twist[3 + i];
            }
        }
        let dls = dls_factor(
            &self.jac,
            n,
            m,
            g.dls_damping_max,
            g.manipulability_threshold,
            g.damping_condition,
            g.jacobian_length_m,
            Some(&mut self.eig_warm),
        );
        // singular: stop task motion above the limit, resume below 90% of it
        let was = self.singular;
        self.singular = match dls.chol {
            None => true,
            Some(_) if was => dls.condition > 0.9 * g.condition_limit,
            Some(_) => dls.condition > g.condition_limit,
        };
        if self.singular && !was {
            self.hold_q[..n].copy_from_slice(q);
        }
        let mut s = [0.0; 6];
        let mut v_lyap = 0.0;
        let mut qdd = [0.0; MAX_DOF];
        // the joints' reference velocity q̇_r (the task's ẋ_r = ẋ_d + Λ e through J#, the
        // posture's in the null space), at which the friction is compensated
        let mut qd_r = [0.0; MAX_DOF];
        let w_p = g.posture_kp.max(0.0).sqrt();
        // the joint reference's velocity (zeros where the setpoint has none)
        let mut qd_d = [0.0; MAX_DOF];
        for (k, v) in sp.qd.iter().take(n).enumerate() {
            qd_d[k] = *v;
        }
        match (&dls.chol, self.singular) {
            (Some(chol), false) => {
                let mut b = Vector6::zeros();
                for i in 0..m {
                    s[i] = ed[i] + g.lambda[i] * e[i];
                    v_lyap += 0.5 * g.lambda[i] * s[i] * s[i];
                    let phi = g.phi[i].max(1e-9);
                    let (robust, sign) = robust_term(g.robust, s[i] / phi);
                    // d̂̇ = Γ Φ sat(s/Φ): Γ s inside the layer, rate-capped outside it (no
                    // wind-up while reaching); super-twisting's integral of its smoothed sign.
                    // Velocity actuation has no acceleration demand to correct: d̂ stays 0.
                    if g.actuation == Actuation::Torque {
                        self.adaptive[i] = (self.adaptive[i] + g.adapt_rate[i] * phi * sign * dt)
                            .clamp(-g.adapt_limit[i], g.adapt_limit[i]);
                    }
                    b[i] = g.lambda[i] * ed[i] + g.k_s[i] * robust + self.adaptive[i] - jdqd[i];
                }
                let y = chol.solve(&b);
                // posture acceleration and velocity, projected into the null space:
                // q̈_p − J#(J q̈_p), q̇_p − J#(J q̇_p)
                let mut qp = [0.0; MAX_DOF];
                let mut vp = [0.0; MAX_DOF];
                for k in 0..n {
                    qp[k] = g.posture_kp * (sp.q[k] - q[k]) - g.posture_kd * qd[k];
                    vp[k] = qd_d[k] + w_p * (sp.q[k] - q[k]);
                }
                let mut jqp = Vector6::zeros();
                let mut xr = Vector6::zeros();
                for i in 0..m {
                    jqp[i] = (0..n).map(|k| self.jac[(i, k)] * qp[k]).sum();
                    // ẋ_r − J q̇_p: s = ẋ_r − ẋ
                    xr[i] = s[i] + twist[i] - (0..n).map(|k| self.jac[(i, k)] * vp[k]).sum::<f64>();
                }
                let yp = chol.solve(&jqp);
                let yr = chol.solve(&xr);
                for k in 0..n {
                    let mut v = qp[k];
                    let mut w = vp[k];
                    for i in 0..m {
                        v += self.jac[(i, k)] * (y[i] - yp[i]);
                        w += self.jac[(i, k)] * yr[i];
                    }
                    qdd[k] = v;
                    qd_r[k] = w;
                }
            }
            _ => {
                // no task-space motion: the joints follow the joint-space reference (the
                // posture, or the IK's solution of the task), which leads out of the singular
                // region; without one, they hold where they were when it was entered
                let follow = sp.q.len() == n && sp.q.is_finite();
                for k in 0..n {
                    let (r, v) = if follow {
                        (sp.q[k], qd_d[k])
                    } else {
                        (self.hold_q[k], 0.0)
                    };
                    qdd[k] = g.posture_kp * (r - q[k]) - g.posture_kd * qd[k];
                    qd_r[k] = v + g.lambda[0] * (r - q[k]);
                }
            }
        }
        let finite = match g.actuation {
            Actuation::Torque => {
                // the friction at q̇_r, not at the measured q̇: the compensation then leaves the
                // plant's own (large) viscous friction acting on s_q = q̇_r − q̇ as damping,
                // instead of cancelling it against a measured velocity
                let mut fr = [0.0; MAX_DOF];
                friction_at_reference(
                    &self.model,
                    &qd_r[..n],
                    g.friction_smoothing_rad_s,
                    &mut fr[..n],
                );
                if g.breakaway_velocity_rad_s > 0.0 {
                    for k in 0..n {
                        let w = g
                            .friction_smoothing_rad_s
                            .max(self.model.params().joints[k].friction_smoothing_velocity);
                        let stuck = qd[k].abs() < g.breakaway_velocity_rad_s && w > 0.0;
                        let give = stuck && !(g.breakaway_pulsed && self.breakaway_given[k]);
                        if give {
                            fr[k] += self.breakaway_excess_nm[k] * (qd_r[k] / w).tanh();
                        }
                        self.breakaway_given[k] = give;
                    }
                }
                for k in 0..n {
                    let mut t = h_nf[k] + fr[k];
                    for j in 0..n {
                        t += self.mass[(k, j)] * qdd[j];
                    }
                    // cancel the estimated normal contact force (up to F_d): τ += J_vᵀ f̂ d
                    t += (0..3).map(|r| self.jac[(r, k)] * comp[r]).sum::<f64>();
                    out.torque_nm[k] = t;
                }
                out.torque_nm.is_finite()
            }
            Actuation::Velocity => {
                // velocity-resolved: the reference velocity itself is the command (the
                // task's ẋ_d + Λ e through the same DLS J#, the posture's in its null space,
                // or the joint-space follow while singular)
                let mut v = JointVec::zeros(n);
                for k in 0..n {
                    v[k] = qd_r[k];
                }
                let ok = v.is_finite();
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
            task_dim: m,
            singular: self.singular,
            condition_number: dls.condition,
            manipulability: dls.manipulability,
            damping: dls.damping,
            s,
            lyapunov: v_lyap,
            error: e,
            adaptive: self.adaptive,
            push_force_n: push,
            force_offset_m: x_f,
            in_contact,
            estimate_visibility: seen,
            spring_n: spring,
            invalid_input: false,
        };
        Ok(())
    }
}

/// The robust term's shape at `σ = s/Φ`, and the sign its integral takes (both in units of
/// K_s and of Γ Φ): `(sat σ, sat σ)` for the boundary layer, `(√(1+ε) σ/√(|σ|+ε), σ/(|σ|+ε))`
/// for super-twisting. A non-finite σ gives zeros.
pub fn robust_term(law: RobustLaw, sigma: f64) -> (f64, f64) {
    if !sigma.is_finite() {
        return (0.0, 0.0);
    }
    match law {
        RobustLaw::BoundaryLayer => {
            let sat = sigma.clamp(-1.0, 1.0);
            (sat, sat)
        }
        RobustLaw::SuperTwisting => {
            let a = sigma.abs();
            (
                (1.0 + ST_EPS).sqrt() * sigma / (a + ST_EPS).sqrt(),
                sigma / (a + ST_EPS),
            )
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::testplant::{perturbed, Plant, Sample, Wall};
    use crate::control::{ForceSetpoint, ForceSource, Setpoint, ToolSetpoint};
    use crate::model::sample::{alpha_like, bravo_like};
    use nalgebra::UnitQuaternion;

    // a well-conditioned Bravo pose (weighted condition number about 11)
    const Q0: [f64; 6] = [0.1, 0.6, 2.0, 1.0, 1.3, 0.1];
    const DT: f64 = 0.005;

    fn target(p: &ModelParams, q: &[f64]) -> (JointVec, ToolSetpoint) {
        let m = Model::new(p).unwrap();
        let mut ws = m.workspace();
        let pose = m.forward_kinematics(q, &mut ws).unwrap();
        let r = UnitQuaternion::from_matrix(&pose.rotation);
        (
            JointVec::from_slice(q).unwrap(),
            ToolSetpoint::at(pose.translation, Some(r)),
        )
    }

    /// The update takes the RNEA's bias without friction and adds [`friction_torques`]: the
    /// two must be the RNEA's own friction, or the law's equivalent control would be off.
    #[test]
    fn the_friction_torques_are_the_rneas_friction() {
        let m = Model::new(&bravo_like()).unwrap();
        let mut ws = m.workspace();
        let base = crate::model::BaseMotion::fixed(Vector3::new(0.0, 0.0, 9.81));
        let no_friction = Terms {
            friction: false,
            ..Terms::all()
        };
        for (k, v) in [0.0, 1e-4, -0.003, 0.02, -0.4, 1.5].into_iter().enumerate() {
            let qd: Vec<f64> = (0..6).map(|i| v * (1.0 + 0.3 * i as f64)).collect();
            let q: Vec<f64> = Q0.iter().map(|x| x + 0.1 * k as f64).collect();
            let (mut all, mut nf, mut ff) = ([0.0; 6], [0.0; 6], [0.0; 6]);
            m.bias(&q, &qd, &base, Terms::all(), &mut ws, &mut all)
                .unwrap();
            m.bias(&q, &qd, &base, no_friction, &mut ws, &mut nf)
                .unwrap();
            friction_torques(&m, &qd, &mut ff);
            assert!(ff.iter().any(|f| f.abs() > 0.0) || v == 0.0);
            for i in 0..6 {
                assert!(
                    (all[i] - nf[i] - ff[i]).abs() < 1e-9,
                    "joint {i} at q̇ {}: {} against {}",
                    qd[i],
                    all[i] - nf[i],
                    ff[i]
                );
            }
        }
    }

    #[test]
    fn the_cheap_extreme_eigenvalues_match_a_full_decomposition() {
        let m = Model::new(&bravo_like()).unwrap();
        let mut ws = m.workspace();
        let mut j = Jacobian::zeros();
        for q in [
            Q0,
            [0.3, -0.2, 1.1, 0.4, 0.9, -1.0],
            [0.0, 0.5, 1.6, 1.0, 0.5, 0.0],
        ] {
            m.tool_jacobian(&q, &mut ws, &mut j).unwrap();
            let j6 = j.fixed_view::<6, 6>(0, 0).into_owned();
            for dim in [3usize, 6] {
                let a6 = j6 * j6.transpose();
                // cold, then warm from the cold result on a slightly different matrix
                let mut warm = [Vector6::zeros(); 2];
                let (lo, hi, det) = extreme_eigenvalues(&a6, dim, &mut warm);
                let _ = extreme_eigenvalues(&(a6 * 1.01), dim, &mut warm);
                let (lo2, hi2, _) = extreme_eigenvalues(&a6, dim, &mut warm);
                assert!((hi2 - hi).abs() <= 2e-2 * hi && (lo2 - lo).abs() <= 2e-2 * lo + 1e-9);
                let (elo, ehi, edet) = if dim == 6 {
                    let e = nalgebra::SymmetricEigen::new(a6).eigenvalues;
                    (e.min(), e.max(), e.product())
                } else {
                    let b = a6.fixed_view::<3, 3>(0, 0).into_owned();
                    let e = nalgebra::SymmetricEigen::new(b).eigenvalues;
                    (e.min(), e.max(), e.product())
                };
                // an estimate for a threshold: within 2%
                assert!((hi - ehi).abs() <= 2e-2 * ehi, "{dim}: hi {hi} vs {ehi}");
                assert!(
                    (lo - elo).abs() <= 1e-6 * ehi + 2e-2 * elo,
                    "{dim}: lo {lo} vs {elo}"
                );
                assert!(
                    (det - edet).abs() <= 1e-9 + 1e-9 * edet.abs(),
                    "{dim}: det {det} vs {edet}"
                );
            }
        }
    }

    fn smc(p: &ModelParams, force: ForceConfig) -> Smc {
        Smc::for_period(p, DT, force).unwrap()
    }

    /// ±25-30% mass, buoyancy and drag error: the 6-D task converges below 2 mm, V falls
    /// while reaching, and once on the layer the error stays inside Φ/λ.
    #[test]
    fn smc_converges_in_free_space_with_model_error() {
        converges_in_free_space_with_model_error(RobustLaw::BoundaryLayer);
    }

    /// The same with the super-twisting term: the same bounds hold.
    #[test]
    fn smc_super_twisting_converges_in_free_space_with_model_error() {
        converges_in_free_space_with_model_error(RobustLaw::SuperTwisting);
    }

    #[test]
    fn the_super_twisting_term_meets_the_boundary_layer_at_its_edge_and_grows_as_a_root() {
        use RobustLaw::*;
        for x in [-1.0, 1.0] {
            let (a, b) = (robust_term(BoundaryLayer, x), robust_term(SuperTwisting, x));
            assert!((a.0 - b.0).abs() < 1e-12, "{a:?} {b:?}");
        }
        let mut steepest: f64 = 0.0;
        let h = 1e-5;
        for k in -4000..=4000 {
            let x = k as f64 * 1e-3;
            let (u, v) = robust_term(SuperTwisting, x);
            let (um, _) = robust_term(SuperTwisting, -x);
            assert!((u + um).abs() < 1e-12, "odd at {x}");
            assert!(v.abs() < 1.0, "the integral's sign is below 1");
            steepest = steepest.max(
                (robust_term(SuperTwisting, x + h).0 - robust_term(SuperTwisting, x - h).0)
                    / (2.0 * h),
            );
        }
        // the period cap's assumption: the steepest slope is √((1+ε)/ε) (at 0)
        let cap = ((1.0 + ST_EPS) / ST_EPS).sqrt();
        assert!(
            steepest <= cap + 1e-6 && steepest > cap - 1e-3,
            "{steepest}"
        );
        // beyond the layer it keeps growing (√|σ|), the boundary layer does not
        let far = robust_term(SuperTwisting, 9.0).0;
        assert!(
            (far - 2f64.sqrt() * 9.0 / 10f64.sqrt()).abs() < 1e-12,
            "{far}"
        );
        assert_eq!(robust_term(BoundaryLayer, 9.0).0, 1.0);
        assert_eq!(robust_term(SuperTwisting, f64::NAN), (0.0, 0.0));
        // and the cap lowers K_s/Φ by that slope
        let bl = SmcGains::default().capped_for_period(0.005);
        let st = SmcGains {
            robust: SuperTwisting,
            ..SmcGains::default()
        }
        .capped_for_period(0.005);
        assert!((st.k_s[0] / st.phi[0]) * 0.005 * cap <= 0.3 + 1e-9);
        assert!(bl.k_s[0] / bl.phi[0] * 0.005 <= 0.3 + 1e-9);
    }

    fn converges_in_free_space_with_model_error(robust: RobustLaw) {
        let nominal = bravo_like();
        let truth = perturbed(&nominal, 1.3, 0.7, 1.3);
        let mut q1 = Q0;
        for (i, x) in q1.iter_mut().enumerate() {
            *x += if i % 2 == 0 { 0.06 } else { -0.06 };
        }
        let (qt, tool) = target(&nominal, &q1);
        let gains = SmcGains {
            robust,
            ..*smc(&nominal, ForceConfig::default()).gains()
        };
        let mut c = Smc::new(&nominal, gains, ForceConfig::default()).unwrap();
        let g = *c.gains();
        let mut plant = Plant::new(&truth, &Q0);
        let mut samples: Vec<(Sample, SmcStatus)> = Vec::new();
        let sp = Setpoint {
            tool: Some(tool),
            ..Setpoint::hold(qt)
        };
        for k in 0..800 {
            let s = plant.step(&mut c, DT, 10, k as f64 * DT, &sp, k == 0);
            samples.push((s, *c.status()));
        }
        let st0 = samples[0].1;
        assert_eq!(st0.task_dim, 6);
        assert!(!st0.singular, "cond {}", st0.condition_number);
        let err = |s: &Sample| (s.tool - tool.position_m).norm();
        let tail = &samples[samples.len() - 200..];
        let worst = tail.iter().map(|(s, _)| err(s)).fold(0.0, f64::max);
        assert!(worst < 2e-3, "final position error {worst} m");
        let worst_rot = tail
            .iter()
            .map(|(_, st)| Vector3::new(st.error[3], st.error[4], st.error[5]).norm())
            .fold(0.0, f64::max);
        assert!(worst_rot < 0.01, "final orientation error {worst_rot} rad");
        println!(
            "free space: worst error over the last second {:.2e} m, orientation {:.2e} rad",
            worst, worst_rot
        );

        let in_layer = |st: &SmcStatus| (0..6).all(|i| st.s[i].abs() <= g.phi[i]);
        let first = samples
            .iter()
            .position(|(_, st)| in_layer(st))
            .expect("reaches the boundary layer");
        assert!(
            first > 2,
            "it starts outside the layer (first in at {first})"
        );
        // reaching phase: V decreases step after step
        for w in samples[1..=first].windows(2) {
            assert!(
                w[1].1.lyapunov < w[0].1.lyapunov,
                "V rose while reaching at t = {}: {} -> {}",
                w[1].0.t,
                w[0].1.lyapunov,
                w[1].1.lyapunov
            );
        }
        println!(
            "reaching phase: {first} steps, V {:.3e} -> {:.3e}",
            samples[1].1.lyapunov, samples[first].1.lyapunov
        );
        // on the layer: it stays there, and after 3/λ the error is inside Φ/λ
        let settle = first + (3.0 / g.lambda[0] / DT) as usize;
        for (s, st) in &samples[first..] {
            assert!(in_layer(st), "left the layer at t = {}", s.t);
        }
        for (s, st) in &samples[settle..] {
            for i in 0..6 {
                let bound = g.phi[i] / g.lambda[i];
                assert!(
                    st.error[i].abs() <= bound,
                    "|e_{i}| = {} > Φ/λ = {bound} at t = {}",
                    st.error[i],
                    s.t
                );
            }
        }
    }

    /// The nominal parameters with a real arm's joint friction: `viscous` N·m·s/rad and
    /// `coulomb` N·m on every joint (smoothed over 0.05 rad/s), a geared motor's armature.
    fn with_joint_friction(p: &ModelParams, viscous: f64, coulomb: f64) -> ModelParams {
        let mut p = p.clone();
        for j in &mut p.joints {
            j.friction_viscous = viscous;
            j.friction_coulomb = coulomb;
            j.friction_smoothing_velocity = 0.05;
            j.armature_kg_m2 = 0.15;
        }
        p
    }

    /// Viscous friction far above the inertia (the Bravo 7's: 11-34 N·m·s/rad against about
    /// 0.15-0.5 kg·m²) that the nominal model overestimates by 25 %, at 200 Hz and at the
    /// serial bus's 33 Hz. Compensated at the measured velocity, the excess is a negative
    /// damping larger than all the law's own outside the boundary layer, and the arm ran away
    /// (hundreds of mm); compensated at the reference velocity, the plant's friction damps s.
    #[test]
    fn smc_converges_when_the_model_overestimates_a_large_joint_friction() {
        // (the period the gains are sized for, the period the loop runs at, plant sub-steps)
        for (design, dt, sub) in [(DT, DT, 10), (0.03, 0.03, 60), (0.03, 0.05, 100)] {
            let nominal = with_joint_friction(&bravo_like(), 25.0, 6.0);
            let truth = with_joint_friction(&perturbed(&nominal, 1.2, 0.8, 1.2), 20.0, 4.8);
            let mut q1 = Q0;
            for (i, x) in q1.iter_mut().enumerate() {
                *x += if i % 2 == 0 { 0.06 } else { -0.06 };
            }
            let (qt, tool) = target(&nominal, &q1);
            let mut c = Smc::for_period(&nominal, design, ForceConfig::default()).unwrap();
            let mut plant = Plant::new(&truth, &Q0);
            let sp = Setpoint {
                tool: Some(tool),
                ..Setpoint::hold(qt)
            };
            let start = (plant.tool() - tool.position_m).norm();
            let mut errors = Vec::new();
            plant.run(&mut c, dt, sub, 5.0, &mut |_| sp, &mut |s| {
                errors.push((s.tool - tool.position_m).norm())
            });
            let worst = errors.iter().copied().fold(0.0, f64::max);
            let tail = &errors[errors.len() - (1.0 / dt) as usize..];
            let last = tail.iter().copied().fold(0.0, f64::max);
            println!(
                "period {dt} s: start {start:.4} m, worst {worst:.4} m, last second {last:.2e} m"
            );
            assert!(worst < 1.2 * start, "period {dt}: it ran away to {worst} m");
            assert!(last < 3e-3, "period {dt}: final error {last} m");
        }
    }

    /// A 5 kN/m wall 10 mm beyond the tool point at Q0 (normal -z), the free-space setpoint
    /// there, and the 10 N press against it.
    fn wall_task(nominal: &ModelParams) -> (Wall, Setpoint, Setpoint) {
        let (qt, mut tool) = target(nominal, &Q0);
        let d = Vector3::new(0.0, 0.0, -1.0);
        let wall = Wall {
            point: tool.position_m + d * 0.01,
            normal: d,
            stiffness: 5000.0,
        };
        tool.position_m = wall.point;
        let free = Setpoint {
            tool: Some(target(nominal, &Q0).1),
            ..Setpoint::hold(qt)
        };
        let press = Setpoint {
            tool: Some(tool),
            force: Some(ForceSetpoint {
                force_n: 10.0,
                direction: d,
                surface: SurfaceFrame::Base,
            }),
            ..Setpoint::hold(qt)
        };
        (wall, free, press)
    }

    fn contact_run(source: ForceSource, sensor: bool) -> (f64, f64, f64) {
        let nominal = bravo_like();
        let truth = perturbed(&nominal, 1.2, 0.8, 1.2);
        let (wall, free, press) = wall_task(&nominal);
        let d = wall.normal;
        let mut c = smc(&nominal, ForceConfig::with_source(source));
        let mut plant = Plant::new(&truth, &Q0);
        plant.wall = Some(wall);
        plant.sensor = sensor;
        let mut f = Vec::new();
        let mut est = Vec::new();
        // 1.5 s of hold in free space (the tare), then the press
        let sp = |t: f64| if t < 1.5 { free } else { press };
        plant.run(&mut c, DT, 10, 7.0, &mut |t| sp(t), &mut |s| {
            f.push(-s.f_env.dot(&d));
            est.push(-s.out.force_estimate_n.unwrap().dot(&d));

            assert_eq!(s.out.force_source, Some(source));
        });
        let tail = &f[f.len() - 200..];
        let mean = tail.iter().sum::<f64>() / tail.len() as f64;
        let worst = tail.iter().map(|x| (x - 10.0).abs()).fold(0.0, f64::max);
        let etail = &est[est.len() - 200..];
        let est_err = etail
            .iter()
            .zip(tail)
            .map(|(e, x)| (e - x).abs())
            .fold(0.0, f64::max);
        println!(
            "{source:?}: steady force {mean:.3} N, worst steady error {worst:.3} N, estimate error {est_err:.3} N"
        );
        (mean, worst, est_err)
    }

    #[test]
    fn smc_presses_10_n_on_a_5_kn_per_m_wall_with_the_sensor() {
        let (mean, worst, _) = contact_run(ForceSource::Sensor, true);
        assert!(worst < 0.5, "steady force {mean} N, worst error {worst} N");
    }

    /// Joints held by their friction hide a change of the contact force from the sensorless
    /// estimate (the stiction rule keeps what they last showed); the contact spring carries it
    /// on through the tool's motion against the surface. Here the joints read a steady 10 N
    /// push while moving, then stop (stuck), and the vehicle moves into the surface at 2 mm/s
    /// for 0.5 s: 5 N more on a 5 kN/m surface, that the stuck joints' torques do not show.
    /// With the spring the estimate rises by those 5 N through the base's velocity; without it,
    /// or with the sensor, it stays.
    #[test]
    fn a_force_that_stuck_joints_hide_is_carried_on_by_the_contact_spring() {
        let nominal = bravo_like();
        let model = Model::new(&nominal).unwrap();
        // the 10 N target into the surface (its setpoint's target is not what is tested)
        let (wall, _, mut press) = wall_task(&nominal);
        let d = wall.normal;
        let mut run = |source: ForceSource, spring: bool, surface: SurfaceFrame| {
            if let Some(f) = press.force.as_mut() {
                f.surface = surface;
            }
            let force = ForceConfig {
                static_friction_nm: [2.0; MAX_DOF],
                ..ForceConfig::with_source(source)
            };
            let mut g = *smc(&nominal, force).gains();
            if !spring {
                g.contact_spring_time_s = 0.0;
            }
            let mut c = Smc::new(&nominal, g, force).unwrap();
            let mut ws = model.workspace();
            let mut out = ControlOutput::zeros(6);
            let mut q = JointVec::from_slice(&Q0).unwrap();
            let mut jac = Jacobian::zeros();
            let mut push = Vec::new();
            for k in 0..300 {
                let t = k as f64 * DT;
                // 0.5 s moving (every joint at 0.02 rad/s or more, which the estimate sees, the
                // tool along the surface), 0.5 s stuck, the vehicle moving into the surface
                // from 1.0 s on
                model.tool_jacobian(&q, &mut ws, &mut jac).unwrap();
                let w: Vec<f64> = (0..6)
                    .map(|i| (0..3).map(|r| jac[(r, i)] * d[r]).sum::<f64>())
                    .collect();
                let mut qd = JointVec::zeros(6);
                if t < 0.5 {
                    let c = [0.05, 0.05, -0.05, 0.05, 0.05, 0.05];
                    let a = (0..6).map(|i| c[i] * w[i]).sum::<f64>()
                        / w.iter().map(|x| x * x).sum::<f64>();
                    for i in 0..6 {
                        qd[i] = c[i] - a * w[i];
                        assert!(qd[i].abs() > 0.02, "joint {i} at {} rad/s", qd[i]);
                    }
                }
                let mut base = BaseMotion::fixed(Vector3::new(0.0, 0.0, -9.81));
                let v = if t >= 1.0 { 0.002 } else { 0.0 };
                base.linear_velocity = d * v;
                // the torque that holds a 10 N push (τ = h − Jᵀ F_env, F_env = −10 d) at rest:
                // the joints' friction takes whatever the surface adds while they are stuck
                let mut tau = JointVec::zeros(6);
                model
                    .bias(&q, &qd, &base, Terms::all(), &mut ws, &mut tau[..])
                    .unwrap();
                for i in 0..6 {
                    tau[i] += 10.0 * w[i];
                }
                let wrench = crate::control::ToolWrench {
                    force_n: -d * (10.0 + 5000.0 * v * (t - 1.0).max(0.0)),
                    moment_nm: Vector3::zeros(),
                };
                let input = ControlInput {
                    dt_s: if k == 0 { 0.0 } else { DT },
                    q: &q,
                    qd: &qd,
                    tau_measured: &tau,
                    base: &base,
                    setpoint: &press,
                    sensor_wrench: (source == ForceSource::Sensor).then_some(&wrench),
                };
                c.update(&input, &mut out).unwrap();
                push.push(-out.force_estimate_n.unwrap().dot(&d));
                // a constant joint velocity: q̈ = 0, and the torque above holds the push
                for i in 0..6 {
                    q[i] += qd[i] * DT;
                }
            }
            // the push at 1.0 s (stuck, before the vehicle moves) and at 1.5 s
            (push[199], push[299])
        };
        let (before, after) = run(ForceSource::Observer, true, SurfaceFrame::Earth);
        assert!((before - 10.0).abs() < 0.3, "stuck at {before} N");
        assert!(
            (after - 15.0).abs() < 0.3,
            "the spring carried it to {after} N"
        );
        // without it, or with a surface the runtime does not know to be fixed to the earth
        // (a vehicle-frame target, the vehicle's velocity unknown), or one fixed to the base,
        // which the vehicle's motion does not move against the tool: it stays
        for (spring, surface) in [
            (false, SurfaceFrame::Earth),
            (true, SurfaceFrame::Unknown),
            (true, SurfaceFrame::Base),
        ] {
            let (before, after) = run(ForceSource::Observer, spring, surface);
            assert!(
                (before - 10.0).abs() < 0.3 && (after - before).abs() < 0.05,
                "{spring} {surface:?}: {before} -> {after}"
            );
        }
        // the sensor reads the force itself: no spring on it
        let (before, after) = run(ForceSource::Sensor, true, SurfaceFrame::Earth);
        assert!(
            (before - 10.0).abs() < 0.3 && (after - 15.0).abs() < 0.3,
            "{before} -> {after}"
        );
    }

    /// The target at `Q0`, a 10 N force target straight down (its direction), smc on the wrist
    /// sensor.
    fn pressing_down(
        nominal: &ModelParams,
    ) -> (
        JointVec,
        ToolSetpoint,
        Vector3<f64>,
        Option<ForceSetpoint>,
        Smc,
    ) {
        let (qt, tool) = target(nominal, &Q0);
        let d = Vector3::new(0.0, 0.0, -1.0);
        let force = Some(ForceSetpoint {
            force_n: 10.0,
            direction: d,
            surface: SurfaceFrame::Base,
        });
        let c = smc(nominal, ForceConfig::with_source(ForceSource::Sensor));
        (qt, tool, d, force, c)
    }

    /// The force loop's anti-windup: with a force target and nothing to push on, the reference
    /// offset creeps at the search speed at most (none of the proportional part, none at all
    /// while the target itself still moves into the surface); a wall 6 mm past the target is
    /// then found and pressed with 10 N, without the offset having run ahead of it.
    #[test]
    fn the_force_loop_searches_slowly_out_of_contact_and_then_presses() {
        let nominal = bravo_like();
        let (qt, tool, d, force, mut c) = pressing_down(&nominal);
        let v = c.gains().force_search_speed_m_s;
        assert!(v > 0.0);
        // a target moving into the surface faster than the search speed: no creep
        let mut moving = tool;
        moving.velocity_m_s = d * (2.0 * v);
        let sp_moving = Setpoint {
            tool: Some(moving),
            force,
            ..Setpoint::hold(qt)
        };
        let mut plant = Plant::new(&nominal, &Q0);
        plant.sensor = true;
        plant.run(&mut c, DT, 10, 0.5, &mut |_| sp_moving, &mut |_| {});
        assert_eq!(c.status().force_offset_m, 0.0, "{:?}", c.status());
        // the target at rest, no surface within reach: the offset grows, at most v per second
        let still = Setpoint {
            tool: Some(tool),
            force,
            ..Setpoint::hold(qt)
        };
        plant.run(&mut c, DT, 10, 0.4, &mut |_| still, &mut |s| {
            // nothing touched: the sensor reads no force
            assert!(s.out.force_estimate_n.unwrap().norm() < 1e-9);
        });
        let x_f = c.status().force_offset_m;
        assert!(
            x_f > 0.0 && x_f <= v * 0.4 + 1e-9,
            "offset {x_f} m after 0.4 s"
        );
        // a wall 6 mm past the target: found at the search speed, then pressed with 10 N
        let mut c = smc(&nominal, ForceConfig::with_source(ForceSource::Sensor));
        let mut plant = Plant::new(&nominal, &Q0);
        plant.sensor = true;
        plant.wall = Some(Wall {
            point: tool.position_m + d * 0.006,
            normal: d,
            stiffness: 5000.0,
        });
        let mut f = Vec::new();
        plant.run(&mut c, DT, 10, 3.0, &mut |_| still, &mut |s| {
            f.push(-s.f_env.dot(&d))
        });
        let peak = f.iter().copied().fold(0.0, f64::max);
        let tail = &f[f.len() - 100..];
        let mean = tail.iter().sum::<f64>() / tail.len() as f64;
        assert!((mean - 10.0).abs() < 0.5, "pressing {mean} N");
        assert!(peak < 13.0, "the touch peaked at {peak} N");
    }

    /// A force reading that flicks above the contact threshold for single cycles (a sensorless
    /// estimate's free-motion noise) is not contact: the offset still only creeps, at the
    /// search speed at most. Taken as contact, each flick would run the integral at its
    /// contact gain (here, 0.4 s of it: about 9 mm against the 4 mm of the creep).
    #[test]
    fn a_force_reading_flicking_above_the_threshold_is_not_contact() {
        let nominal = bravo_like();
        let (qt, tool, d, force, mut c) = pressing_down(&nominal);
        let v = c.gains().force_search_speed_m_s;
        let threshold = c.gains().contact_threshold_n;
        let mut plant = Plant::new(&nominal, &Q0);
        plant.sensor = true;
        // a push of 4 N one cycle in four, else a pull of 1 N (the environment's force on the
        // tool is −push·d)
        plant.sensor_error = Some(|t| {
            let k = (t / DT).round() as i64;
            let push = if k % 4 == 1 { 4.0 } else { -1.0 };
            Vector3::new(0.0, 0.0, -1.0) * -push
        });
        let still = Setpoint {
            tool: Some(tool),
            force,
            ..Setpoint::hold(qt)
        };
        let mut flicks = 0;
        plant.run(&mut c, DT, 10, 0.4, &mut |_| still, &mut |s| {
            let push = -s.out.force_estimate_n.unwrap().dot(&d);
            if push > threshold {
                flicks += 1;
            }
        });
        assert!(
            flicks >= 15,
            "the reading flicked {flicks} times above {threshold} N"
        );
        let st = c.status();
        assert!(!st.in_contact, "{st:?}");
        let x_f = st.force_offset_m;
        assert!(
            x_f > 0.0 && x_f <= v * 0.4 + 1e-9,
            "offset {x_f} m after 0.4 s (the creep allows {} m)",
            v * 0.4
        );
    }

    /// In free motion the tare tracks the estimate's offset, which also hides a force that
    /// builds slower than its time constant; with a contact expected (a contact task's
    /// approach) the tare stays where it was and the same force shows in full. The impedance
    /// law's estimate is tared the same way.
    #[test]
    fn a_contact_expected_keeps_the_tare_so_a_slowly_building_force_shows() {
        for law in ["smc", "impedance"] {
            a_contact_expected_keeps_the_tare_for(law);
        }
    }

    fn a_contact_expected_keeps_the_tare_for(law: &str) {
        use crate::control::impedance::{Impedance, ImpedanceGains};
        let nominal = bravo_like();
        let (qt, tool, _, _, _) = pressing_down(&nominal);
        let tau = SmcGains::default().tare_time_s;
        assert_eq!(tau, ImpedanceGains::default().tare_time_s);
        let mut seen = [0.0; 2];
        for (k, expected) in [false, true].into_iter().enumerate() {
            let cfg = ForceConfig::with_source(ForceSource::Sensor);
            let mut c: Box<dyn Controller> = if law == "smc" {
                Box::new(smc(&nominal, cfg))
            } else {
                Box::new(Impedance::new(&nominal, ImpedanceGains::default(), cfg).unwrap())
            };
            let mut plant = Plant::new(&nominal, &Q0);
            plant.sensor = true;
            // the reading builds at 5 N/s (nothing moves the arm: only the reading changes)
            plant.sensor_error = Some(|t| Vector3::new(0.0, 0.0, 5.0 * t));
            let sp = Setpoint {
                tool: Some(tool),
                contact_expected: expected,
                ..Setpoint::hold(qt)
            };
            let mut last = 0.0;
            plant.run(c.as_mut(), DT, 10, 1.0, &mut |_| sp, &mut |s| {
                last = s.out.force_estimate_n.unwrap().z
            });
            seen[k] = last;
        }
        // tracked: about the rate times the tare's time constant
        assert!(
            (seen[0] - 5.0 * tau).abs() < 0.3,
            "{law}, free motion: {} N (the tare's lag {} N)",
            seen[0],
            5.0 * tau
        );
        assert!(
            (seen[1] - 5.0).abs() < 0.2,
            "{law}, contact expected: {} N",
            seen[1]
        );
    }

    #[test]
    fn smc_presses_10_n_sensorless_with_the_observer() {
        let (mean, worst, est_err) = contact_run(ForceSource::Observer, false);
        assert!(
            worst < 0.5,
            "steady force {mean} N, worst error {worst} N (estimate off by {est_err} N)"
        );
    }

    #[test]
    fn smc_presses_10_n_sensorless_with_the_torque_residual() {
        let (mean, worst, est_err) = contact_run(ForceSource::Residual, false);
        assert!(
            worst < 0.5,
            "steady force {mean} N, worst error {worst} N (estimate off by {est_err} N)"
        );
    }

    /// A stuck joint that the reference moves gets its breakaway torque's excess over the
    /// Coulomb level on top of the compensation at q̇_r (the same smooth sign); a moving joint,
    /// or a joint whose breakaway is not known, gets the Coulomb level alone.
    #[test]
    fn a_stuck_joint_gets_its_breakaway_torque_and_a_moving_one_its_coulomb_level() {
        let nominal = with_joint_friction(&bravo_like(), 20.0, 6.0);
        let mut q1 = Q0;
        for (i, x) in q1.iter_mut().enumerate() {
            *x += if i % 2 == 0 { 0.02 } else { -0.02 };
        }
        let (_, tool) = target(&nominal, &q1);
        let q = JointVec::from_slice(&Q0).unwrap();
        // joints 0, 2, 4 at rest (stuck), 1, 3, 5 moving
        let qd = JointVec::from_slice(&[0.0, 0.05, 0.001, -0.04, 0.0, 0.03]).unwrap();
        let tau = JointVec::zeros(6);
        let base = crate::model::BaseMotion::fixed(Vector3::new(0.0, 0.0, -9.81));
        let sp = Setpoint {
            tool: Some(tool),
            ..Setpoint::hold(JointVec::from_slice(&q1).unwrap())
        };
        let input = ControlInput {
            dt_s: 0.0,
            q: &q,
            qd: &qd,
            tau_measured: &tau,
            base: &base,
            setpoint: &sp,
            sensor_wrench: None,
        };
        let run = |static_nm: f64, on: bool| {
            let force = ForceConfig {
                static_friction_nm: [static_nm; MAX_DOF],
                ..ForceConfig::default()
            };
            let mut g = *smc(&nominal, force).gains();
            if !on {
                g.breakaway_velocity_rad_s = 0.0;
            }
            let mut c = Smc::new(&nominal, g, force).unwrap();
            let mut out = ControlOutput::zeros(6);
            c.update(&input, &mut out).unwrap();
            out.torque_nm
        };
        let (with, without) = (run(10.0, true), run(10.0, false));
        for k in 0..6 {
            let d = with[k] - without[k];
            if qd[k].abs() < 0.005 {
                // 4 N·m of excess behind the smooth sign of q̇_r
                assert!(d.abs() > 0.05 && d.abs() < 4.0, "joint {k}: {d}");
            } else {
                assert_eq!(d, 0.0, "joint {k} moves: its Coulomb level alone");
            }
        }
        // unknown breakaway (0): nothing added
        assert_eq!(run(0.0, true), run(0.0, false));
        // over consecutive cycles a joint that stays stuck gets it every other cycle (pulsed,
        // the default), or in every cycle; a reset starts the pulse again
        let cycles = |pulsed: bool| {
            let force = ForceConfig {
                static_friction_nm: [10.0; MAX_DOF],
                ..ForceConfig::default()
            };
            let g = SmcGains {
                breakaway_pulsed: pulsed,
                ..*smc(&nominal, force).gains()
            };
            let mut c = Smc::new(&nominal, g, force).unwrap();
            let mut out = ControlOutput::zeros(6);
            let mut given = Vec::new();
            for i in 0..5 {
                if i == 3 {
                    c.reset();
                }
                c.update(&input, &mut out).unwrap();
                given.push((out.torque_nm[0] - without[0]).abs() > 0.05);
            }
            given
        };
        assert_eq!(cycles(true), [true, false, true, true, false]);
        assert_eq!(cycles(false), [true; 5]);
    }

    fn velocity_smc(p: &ModelParams, force: ForceConfig) -> Smc {
        let g = SmcGains {
            actuation: Actuation::Velocity,
            ..*smc(p, force).gains()
        };
        Smc::new(p, g, force).unwrap()
    }

    /// The velocity form: finite joint velocities and no torques; at a well-conditioned pose
    /// (no DLS damping) they realise the task velocity exactly, `J q̇_cmd = ẋ_d + Λ e` (the
    /// posture only in the null space); a non-finite input holds (zero velocities); the torque
    /// form gives no velocities.
    #[test]
    fn the_velocity_form_commands_the_task_velocity_through_the_dls_inverse() {
        let nominal = bravo_like();
        let mut q1 = Q0;
        for (i, x) in q1.iter_mut().enumerate() {
            *x += if i % 2 == 0 { 0.03 } else { -0.03 };
        }
        let (qt, mut tool) = target(&nominal, &q1);
        tool.velocity_m_s = Vector3::new(0.01, -0.02, 0.005);
        tool.angular_velocity_rad_s = Vector3::new(0.0, 0.02, -0.01);
        let mut c = velocity_smc(&nominal, ForceConfig::default());
        let g = *c.gains();
        let q = JointVec::from_slice(&Q0).unwrap();
        let qd = JointVec::from_slice(&[0.05, -0.02, 0.01, 0.0, 0.03, -0.04]).unwrap();
        let tau = JointVec::zeros(6);
        let base = crate::model::BaseMotion::fixed(Vector3::new(0.0, 0.0, -9.81));
        // the joint reference away from q: the posture acts, but only in the null space
        let mut qp = qt;
        qp[0] += 0.2;
        let sp = Setpoint {
            tool: Some(tool),
            ..Setpoint::hold(qp)
        };
        let input = ControlInput {
            dt_s: 0.0,
            q: &q,
            qd: &qd,
            tau_measured: &tau,
            base: &base,
            setpoint: &sp,
            sensor_wrench: None,
        };
        let mut out = ControlOutput::zeros(6);
        c.update(&input, &mut out).unwrap();
        let v = out.velocity_rad_s.expect("velocity commands");
        assert!(v.is_finite(), "{v:?}");
        assert!(
            out.torque_nm.iter().all(|t| *t == 0.0),
            "{:?}",
            out.torque_nm
        );
        assert!(
            out.force_estimate_n.is_some(),
            "the force estimate keeps working"
        );
        let st = *c.status();
        assert_eq!(st.task_dim, 6);
        assert_eq!(st.damping, 0.0, "cond {}", st.condition_number);
        let jac = c.jacobian();
        let vd = [
            tool.velocity_m_s.x,
            tool.velocity_m_s.y,
            tool.velocity_m_s.z,
            tool.angular_velocity_rad_s.x,
            tool.angular_velocity_rad_s.y,
            tool.angular_velocity_rad_s.z,
        ];
        for i in 0..6 {
            let jv: f64 = (0..6).map(|k| jac[(i, k)] * v[k]).sum();
            let want = vd[i] + g.lambda[i] * st.error[i];
            assert!(
                (jv - want).abs() < 1e-9 + 1e-6 * want.abs(),
                "row {i}: J q̇ = {jv}, ẋ_d + Λ e = {want}"
            );
        }
        assert!(st.error.iter().any(|e| e.abs() > 1e-3), "{:?}", st.error);
        // no acceleration-level terms in velocity actuation
        assert_eq!(st.adaptive, [0.0; 6]);
        // a non-finite input: hold (zero velocities), not limp
        let bad = JointVec::from_slice(&[f64::NAN; 6]).unwrap();
        let input_bad = ControlInput { q: &bad, ..input };
        c.update(&input_bad, &mut out).unwrap();
        assert_eq!(out.velocity_rad_s, Some(JointVec::zeros(6)));
        assert!(c.status().invalid_input);
        // the torque form: no velocities
        let mut t = smc(&nominal, ForceConfig::default());
        t.update(&input, &mut out).unwrap();
        assert!(out.velocity_rad_s.is_none());
        assert!(out.torque_nm.iter().any(|x| *x != 0.0));
    }

    /// The velocity form on joints with a velocity PI (the simulator's devices' gains) and
    /// ±30 % model error: the Bravo's 6-D task and the Alpha's 3-D task with its posture
    /// converge within 1 mm (1 mrad), the error never growing past its start.
    #[test]
    fn the_velocity_form_converges_in_free_space_on_velocity_controlled_joints() {
        // the Alpha with a geared motor's armature and friction (its light links alone would
        // make the devices' loop gains stiff beyond the plant's Euler sub-steps)
        let cases: [(ModelParams, Vec<f64>, f64); 2] = [
            (bravo_like(), Q0.to_vec(), 0.06),
            (
                with_joint_friction(&alpha_like(), 2.0, 1.0),
                vec![0.3, 1.2, 1.4, 0.2],
                0.05,
            ),
        ];
        for (nominal, q0, step) in cases {
            let n = q0.len();
            let truth = perturbed(&nominal, 1.3, 0.7, 1.3);
            let q1: Vec<f64> = q0
                .iter()
                .enumerate()
                .map(|(i, x)| x + if i % 2 == 0 { step } else { -step })
                .collect();
            let (qt, mut tool) = target(&nominal, &q1);
            if n < 6 {
                tool.rotation = None;
            }
            let mut c = velocity_smc(&nominal, ForceConfig::default());
            let mut plant = Plant::new(&truth, &q0);
            plant.preload_velocity_loop();
            let sp = Setpoint {
                tool: Some(tool),
                ..Setpoint::hold(qt)
            };
            let start = (plant.tool() - tool.position_m).norm();
            let mut errors = Vec::new();
            let mut rot = Vec::new();
            plant.run(&mut c, DT, 10, 4.0, &mut |_| sp, &mut |s| {
                assert!(s.out.velocity_rad_s.is_some());
                errors.push((s.tool - tool.position_m).norm());
            });
            let st = *c.status();
            rot.push(Vector3::new(st.error[3], st.error[4], st.error[5]).norm());
            let worst = errors.iter().copied().fold(0.0, f64::max);
            let last = errors[errors.len() - 200..]
                .iter()
                .copied()
                .fold(0.0, f64::max);
            println!(
                "velocity form, {n} joints: start {start:.4} m, worst {worst:.4} m, last second \
                 {last:.2e} m, final orientation error {:.2e} rad",
                rot[0]
            );
            assert_eq!(st.task_dim, if n >= 6 { 6 } else { 3 });
            assert!(worst < 1.1 * start, "{n} joints: grew to {worst} m");
            assert!(last < 1e-3, "{n} joints: final error {last} m");
            assert!(
                rot[0] < 1e-3,
                "{n} joints: orientation error {} rad",
                rot[0]
            );
        }
    }

    /// The velocity form pressing a 5 kN/m wall with 10 N (the force loop moving the reference,
    /// the devices' velocity loops holding it): (steady mean, worst steady error, peak) N.
    fn velocity_contact_run(source: ForceSource, sensor: bool) -> (f64, f64, f64) {
        let nominal = bravo_like();
        let truth = perturbed(&nominal, 1.2, 0.8, 1.2);
        let (wall, free, press) = wall_task(&nominal);
        let d = wall.normal;
        let mut c = velocity_smc(&nominal, ForceConfig::with_source(source));
        let mut plant = Plant::new(&truth, &Q0);
        plant.preload_velocity_loop();
        plant.wall = Some(wall);
        plant.sensor = sensor;
        let mut f = Vec::new();
        let sp = |t: f64| if t < 1.5 { free } else { press };
        plant.run(&mut c, DT, 10, 7.0, &mut |t| sp(t), &mut |s| {
            f.push(-s.f_env.dot(&d));
            assert_eq!(s.out.force_source, Some(source));
        });
        let tail = &f[f.len() - 200..];
        let mean = tail.iter().sum::<f64>() / tail.len() as f64;
        let worst = tail.iter().map(|x| (x - 10.0).abs()).fold(0.0, f64::max);
        let peak = f.iter().copied().fold(0.0, f64::max);
        println!(
            "velocity form, {source:?}: steady force {mean:.3} N, worst steady error {worst:.3} N, \
             peak {peak:.2} N"
        );
        (mean, worst, peak)
    }

    #[test]
    fn the_velocity_form_presses_10_n_on_a_5_kn_per_m_wall() {
        for (source, sensor, bound) in [
            (ForceSource::Sensor, true, 0.5),
            (ForceSource::Observer, false, 0.5),
        ] {
            let (mean, worst, peak) = velocity_contact_run(source, sensor);
            assert!(
                worst < bound,
                "{source:?}: steady force {mean} N, worst error {worst} N"
            );
            assert!(peak < 15.0, "{source:?}: peak {peak} N");
        }
    }

    #[test]
    fn the_alpha_runs_a_3d_task_with_a_posture() {
        let nominal = alpha_like();
        let truth = perturbed(&nominal, 1.2, 0.8, 1.2);
        let q0 = [0.3, 1.2, 1.4, 0.2];
        let (qt, tool0) = target(&nominal, &[0.35, 1.15, 1.45, 0.25]);
        let tool = ToolSetpoint::at(tool0.position_m, None);
        let mut c = smc(&nominal, ForceConfig::default());
        let mut plant = Plant::new(&truth, &q0);
        let sp = Setpoint {
            tool: Some(tool),
            ..Setpoint::hold(qt)
        };
        let mut last = Vector3::zeros();
        plant.run(&mut c, DT, 10, 4.0, &mut |_| sp, &mut |s| last = s.tool);
        assert_eq!(c.status().task_dim, 3);
        let e = (last - tool.position_m).norm();
        assert!(e < 2e-3, "alpha position error {e} m");
    }
}
