//! Sensorless contact-force estimates and the choice between them and the wrist sensor.
//!
//! - [`MomentumObserver`] (`momentum.rs`): the generalised-momentum observer, the external
//!   torque through a first-order lag, without differentiating q̇.
//! - [`TorqueResidual`] (`residual.rs`): the measured torque against the model's, with a dead
//!   band for stiction.
//! - [`ForceEstimator`] (`estimator.rs`): the sensor, the observer or the residual as
//!   [`ForceConfig`] says, the observer through the stiction rule, and how much of a force
//!   along a direction the joints can show ([`ForceEstimator::visibility`]).
//! - [`ForceTare`] (`tare.rs`): the estimate's free-motion offset, tracked and subtracted.
//! - [`ContactSpring`] (`spring.rs`): the push carried on through the tool's motion against
//!   the surface while stuck joints hide it.
//!
//! The measured figures behind the defaults are in docs/force-estimation.md.

mod estimator;
mod momentum;
mod residual;
mod spring;
mod tare;
#[cfg(test)]
mod tests;

pub use estimator::{
    default_torque_delay_s, tool_force_from_residual, EstimatorTerms, ForceConfig, ForceEstimator,
    UDP_SAMPLE_AFTER_COMMAND_S, VELOCITY_LAG_S,
};
pub use momentum::{MomentumObserver, ObserverGains};
pub use residual::{ResidualConfig, TorqueResidual};
pub use spring::{ContactSpring, SpringParams};
pub use tare::ForceTare;

/// Below this [`ForceEstimator::visibility`] along the contact normal the sensorless estimate
/// is blind: most of the torque the push puts on the joints falls on joints held by their
/// friction, so the estimate is the last one they showed, not the force now. The force loop
/// bounds what it adds while blind, and the status says since when.
pub const BLIND_VISIBILITY: f64 = 0.5;
