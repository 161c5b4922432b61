//! Identification (calibration) of what a current-based force estimate leans on most: each joint's
//! torque
//! constant and its friction, and the links' weight in water, identified from the arm's own
//! free motion.
//!
//! # Why
//!
//! Without a force sensor the contact force is read from the motor currents, so every newton
//! the model gets wrong in free motion reads as a contact. On a Bravo 7 the joints' Coulomb
//! friction is 6-7 N·m and their viscous friction 11-34 N·m·s/rad, most of the torque the
//! motors deliver; a torque constant 10 % off the datasheet's, or a friction 20 % off the
//! identified one, is then several newtons at the tool (docs/calibration.md has the figures).
//!
//! # The regression (`regression.rs`)
//!
//! The momentum balance the observer uses (see [`crate::control::observer`]) holds in free motion
//! with
//! the true torque `κ_i τ_m,i` (`τ_m` read with the configured torque constant, `κ_i` the ratio
//! of the true one to it), the true friction `f_c,i sgn(q̇_i) + f_v,i q̇_i`, and the true
//! weight in water of the links: body `b`'s mass and displaced volume are the configured ones
//! times `(1 + μ_b)` and `(1 + ν_b)`, so that the restoring torques are
//! `g₀ + Σ_b μ_b W_b(q) + ν_b B_b(q)` with `W_b`, `B_b` what the joints hold against body `b`'s
//! weight and its buoyancy
//! ([`Model::restoring_torques_by_body`](crate::model::Model::restoring_torques_by_body)):
//!
//! ```text
//! ṗ_i = κ_i τ_m,i + (Ṁ q̇ − h₀)_i − f_c,i sgn(q̇_i) − f_v,i q̇_i − Σ_b (μ_b W_ib + ν_b B_ib)
//! ```
//!
//! (h₀: the bias without friction, with the configured weights). Integrated over a window
//! `[t_a, t_b]` of the joint's motion it is linear in the joint's `(κ_i, f_c,i, f_v,i)` and in
//! the links' `(μ_b, ν_b)`, and needs no acceleration:
//!
//! ```text
//! p_i(t_b) − p_i(t_a) − ∫(Ṁq̇ − h₀)_i dt
//!     = κ_i ∫τ_m,i dt − f_c,i ∫sgn(q̇_i) dt − f_v,i (q_i(t_b) − q_i(t_a)) − Σ_b (μ_b ∫W_ib dt +
//!   ν_b ∫B_ib dt)
//! ```
//!
//! Each window (divided by its length, so that every row is in N·m) is one row of one least
//! squares over every joint (a link's weight is felt by every joint nearer the base). A window
//! holds only samples where the joint moves faster than `min_speed_rad_s`: a joint at rest or
//! reversing is held by stiction, whose torque is anything up to its breakaway level, and would
//! corrupt the fit. The normal equations are accumulated in place, per joint over the unknowns
//! its rows touch, so a sample costs one mass matrix, one bias and one pass over the bodies'
//! restoring torques and allocates nothing; the solve at the end adds a Gaussian prior around
//! the arm file's values (`κ = 1`, its friction, its links), which keeps what the motion cannot
//! tell apart where the prior's widths put it (see below) and weighs little where the data is
//! rich.
//!
//! # What it can and cannot separate
//!
//! `κ` is told from the friction by the torque that does not follow the joint's velocity:
//! gravity and buoyancy varying along the stroke, and inertia. A joint whose axis stays
//! vertical carries no gravity: only its inertia tells `κ` from the friction, badly. Beyond
//! `torque_scale_std_max`, and outside `torque_scale_range`, `κ` is held at 1 and the friction
//! alone fitted, as `f/κ`, which predicts the joint's torque as well; the reason is reported.
//!
//! A link's weight error and a `κ` error both scale the gravity torque a joint holds, and the
//! currents cannot tell them apart (only the shape of the gravity torque along the strokes of
//! several joints can, a little): the priors share the difference out. An arm file's link
//! weights in water are the less certain (mass and volume each from CAD, and their difference
//! is what counts), so by default the links take most of it and `κ` stays near the datasheet's
//! torque constant. That matters for a contact: a `κ` that has absorbed a link's weight error
//! reads the contact's torque wrong by as much (docs/calibration.md: the fits with the links
//! held and fitted).
//!
//! # The excitation (`excitation.rs`)
//!
//! [`Excitation`] moves every joint at once on a sinusoid about a centre pose (the pose the
//! arm is in when calibration starts), each joint at its own period so that their motions do
//! not stay in step, with a smooth fade in and out. Each half-stroke is capped by the joint's
//! range less a margin and by the speed the joint may reach (a share of its velocity limit), so
//! a sinusoid sweeps the joint over the speeds from zero to that one: what tells Coulomb from
//! viscous friction. The arm must have room to move: on a vehicle, in open water, away from
//! the hull and anything on it.

use crate::model::ModelError;

mod excitation;
pub mod payload;
mod regression;
mod report;
#[cfg(test)]
mod tests;

pub use excitation::{Excitation, ExcitationConfig};
pub use payload::{PayloadEstimate, PayloadEstimator};
pub use regression::{Identifier, IdentifierConfig, JointCalibration};
pub use report::{identifiability, GLOBAL_SCALE_NOTE};

/// Why a calibration cannot run or gave nothing usable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    #[error("calibration: {field} {message}")]
    Invalid {
        field: &'static str,
        message: String,
    },
    #[error("calibration: {what} has {got} joints, the model {expected}")]
    Dimension {
        what: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("calibration: model: {0}")]
    Model(#[from] ModelError),
}

pub(crate) fn invalid(field: &'static str, message: impl Into<String>) -> CalibrationError {
    CalibrationError::Invalid {
        field,
        message: message.into(),
    }
}
