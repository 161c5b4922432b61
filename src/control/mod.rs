//! Control laws: pure functions of the measured state, the base's motion and the setpoint.
//!
//! Every law implements [`Controller`]: `reset`, then `update` once per cycle from a
//! [`ControlInput`] to joint torques in a [`ControlOutput`]. No law does I/O, reads a clock or
//! allocates in `update`; the runtime measures the time step and passes it in. The runtime turns
//! the torques into motor currents through each joint's
//! [`Transmission`](crate::joints::Transmission) and clamps them to the joint's
//! [`JointLimits`](crate::joints::JointLimits) before anything reaches the bus.
//!
//! - [`jointpd`]: the joint-space PD(+I) hold with gravity and buoyancy compensation, the
//!   baseline every other law is compared with.
//! - [`ik`]: damped-least-squares inverse kinematics (full pose, or position first).
//! - [`trajectory`]: time scalings and rotation interpolation for reference trajectories.

pub mod ik;
pub mod jointpd;
pub mod trajectory;

pub use ik::{ik_dls, rotation_error, IkOptions, IkSolution, OrientationMode};
pub use jointpd::{JointPd, JointPdGains};
pub use trajectory::{min_jerk, min_jerk_rate, slerp};

use crate::joints::JointVec;
use crate::model::{BaseMotion, ModelError};

/// What the controller is asked to do this cycle (model order, SI).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setpoint {
    /// Joint positions, rad.
    pub q: JointVec,
    /// Joint velocities, rad/s (feed-forward; zeros for a hold).
    pub qd: JointVec,
}

impl Setpoint {
    /// Hold the joints at `q`.
    pub fn hold(q: JointVec) -> Self {
        Self {
            q,
            qd: JointVec::zeros(q.len()),
        }
    }
}

/// One cycle's inputs (model order, SI; base-frame vectors).
#[derive(Debug, Clone, Copy)]
pub struct ControlInput<'a> {
    /// Time since the previous update, s, as the runtime measured it (0 on the first).
    pub dt_s: f64,
    /// Measured joint positions, rad.
    pub q: &'a JointVec,
    /// Measured joint velocities, rad/s.
    pub qd: &'a JointVec,
    /// Joint torques from the measured motor currents, N·m.
    pub tau_measured: &'a JointVec,
    /// The base's (vehicle's) motion and gravity, base frame.
    pub base: &'a BaseMotion,
    pub setpoint: &'a Setpoint,
}

/// One cycle's outputs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlOutput {
    /// Joint torques to apply, N·m (before the limiter).
    pub torque_nm: JointVec,
}

impl ControlOutput {
    pub fn zeros(n: usize) -> Self {
        Self {
            torque_nm: JointVec::zeros(n),
        }
    }
}

/// Why an update produced nothing usable.
#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    #[error("model: {0}")]
    Model(#[from] ModelError),
    #[error("input: {what} has {got} joints, the model {expected}")]
    Dimension {
        what: &'static str,
        expected: usize,
        got: usize,
    },
}

/// A control law.
pub trait Controller {
    /// Its short name (`jointpd`, `smc`, ...), as the report and the parameters name it.
    fn name(&self) -> &'static str;
    /// Forget the internal state (integrators, filters, the time base).
    fn reset(&mut self);
    /// One cycle. On error `out` is left as zero torques.
    fn update(
        &mut self,
        input: &ControlInput<'_>,
        out: &mut ControlOutput,
    ) -> Result<(), ControlError>;
}
