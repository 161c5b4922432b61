//! Control laws: pure functions of the measured state, the base's motion and the setpoint.
//!
//! Every law implements [`Controller`]: `reset`, then `update` once per cycle from a
//! [`ControlInput`] to joint torques in a [`ControlOutput`] (or, for smc in velocity-resolved
//! actuation, joint velocities, which the runtime limits and writes as velocity commands). No
//! law does I/O, reads a clock or allocates in `update`; the runtime measures the time step and
//! passes it in. The runtime turns
//! the torques into motor currents through each joint's
//! [`Transmission`](crate::joints::Transmission) and clamps them to the joint's
//! [`JointLimits`](crate::joints::JointLimits) before anything reaches the bus.
//!
//! - [`jointpd`]: the joint-space PD(+I) hold with gravity and buoyancy compensation, the
//!   baseline every other law is compared with.
//! - [`smc`]: the seed's parallel position/force sliding-mode law in operational space (the
//!   default), with the Lyapunov argument in its doc.
//! - [`observer`]: the sensorless contact-force estimates (generalised-momentum observer,
//!   torque residual) and the choice between them and the wrist sensor.
//! - [`impedance`], [`ctpd`]: the operational-space impedance and the joint-space computed
//!   torque with PD, the baselines beside [`jointpd`].
//! - [`guard`]: the law-independent contact force (the raw sensor, or the untared observer
//!   with its uncertainty) that the force limit acts on.
//! - [`limiter`]: the clamps applied after every law (torque, velocity, position envelope,
//!   contact force, tool speed), each counted.
//! - [`factory`]: a law by name ([`ControllerKind`], [`AnyController`], [`build`]).
//! - [`ik`]: damped-least-squares inverse kinematics (full pose, or position first).
//! - [`trajectory`]: time scalings and rotation interpolation for reference trajectories.

pub(crate) mod common;
pub mod ctpd;
pub(crate) mod dls;
pub mod factory;
pub mod guard;
pub mod ik;
pub mod impedance;
pub mod jointpd;
pub mod keepout;
pub mod limiter;
pub mod observer;
pub mod smc;
pub mod trajectory;

#[cfg(test)]
pub(crate) mod testplant;

pub use ctpd::{Ctpd, CtpdGains};
pub use factory::{
    build, AnyController, BreakawayRule, BuildOptions, ControllerKind, Tuning, UnknownName,
};
pub use ik::{ik_dls, rotation_error, IkOptions, IkSolution, OrientationMode};
pub use impedance::{Impedance, ImpedanceGains};
pub use jointpd::{JointPd, JointPdGains};
pub use limiter::{Limiter, LimiterConfig, LimiterInput, LimiterStats};
pub use observer::{
    ForceConfig, ForceEstimator, MomentumObserver, ObserverGains, ResidualConfig, TorqueResidual,
};
pub use smc::{Actuation, RobustLaw, Smc, SmcGains, SmcStatus};
pub use trajectory::{min_jerk, min_jerk_rate, slerp};

use nalgebra::{UnitQuaternion, Vector3};

use crate::joints::JointVec;
use crate::model::{BaseMotion, ModelError};

/// A tool-point target in the arm's base frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ToolSetpoint {
    /// Tool-point position, m, base frame.
    pub position_m: Vector3<f64>,
    /// Tool orientation (base <- tool); `None`: position only (the orientation is free, or
    /// held by a posture term on an arm with fewer than six joints).
    pub rotation: Option<UnitQuaternion<f64>>,
    /// Feed-forward tool velocity, m/s, base frame.
    pub velocity_m_s: Vector3<f64>,
    /// Feed-forward angular velocity, rad/s, base frame.
    pub angular_velocity_rad_s: Vector3<f64>,
}

impl ToolSetpoint {
    /// Hold the tool point at `position_m` (and the orientation at `rotation` if given).
    pub fn at(position_m: Vector3<f64>, rotation: Option<UnitQuaternion<f64>>) -> Self {
        Self {
            position_m,
            rotation,
            velocity_m_s: Vector3::zeros(),
            angular_velocity_rad_s: Vector3::zeros(),
        }
    }
}

/// A contact-force target: push with `force_n` along `direction` (a unit vector, base frame,
/// pointing from the tool into the surface).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForceSetpoint {
    pub force_n: f64,
    pub direction: Vector3<f64>,
    /// What the surface is fixed to, as far as the runtime knows.
    pub surface: SurfaceFrame,
}

/// What the surface pushed on is fixed to, and so how the law can tell the tool's motion
/// against it (smc's contact spring, [`observer::ContactSpring`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SurfaceFrame {
    /// Not known, or the vehicle's velocity is not: the tool's motion against it is not used.
    #[default]
    Unknown,
    /// Fixed to the earth, with the vehicle's velocity known ([`BaseMotion`]'s
    /// `linear_velocity` and `omega`): the tool moves against it with its own velocity plus
    /// the base's.
    ///
    /// [`BaseMotion`]: crate::model::BaseMotion
    Earth,
    /// Fixed to the arm's base (something on the vehicle, or a rig's bench): the tool moves
    /// against it with its own velocity in the base frame.
    Base,
}

pub use crate::task::ForceSource;

/// What the controller is asked to do this cycle (model order, SI).
///
/// A law in joint space follows `q`/`qd`; a law in operational space follows `tool` when it is
/// given (and `q` as its posture reference), and `force` along its direction when given.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setpoint {
    /// Joint positions, rad.
    pub q: JointVec,
    /// Joint velocities, rad/s (feed-forward; zeros for a hold).
    pub qd: JointVec,
    /// The tool-point target, base frame.
    pub tool: Option<ToolSetpoint>,
    /// The contact-force target.
    pub force: Option<ForceSetpoint>,
    /// A contact is expected (a contact task's approach, before its force target): the law
    /// keeps the force estimate's tare where it is instead of tracking it as it does in free
    /// motion, so a contact force that builds slowly (a joint stuck against the surface while
    /// the reference moves on) shows in the estimate instead of being tared away.
    pub contact_expected: bool,
}

impl Setpoint {
    /// Whether the force estimate's tare may track its offset this cycle: in free motion, with
    /// no force target and no contact expected.
    pub fn tracks_tare(&self) -> bool {
        self.force.is_none() && !self.contact_expected
    }

    /// Hold the joints at `q`.
    pub fn hold(q: JointVec) -> Self {
        Self {
            q,
            qd: JointVec::zeros(q.len()),
            tool: None,
            force: None,
            contact_expected: false,
        }
    }
}

/// A measured wrench at the tool point, base frame: force N, moment N·m.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ToolWrench {
    pub force_n: Vector3<f64>,
    pub moment_nm: Vector3<f64>,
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
    /// The wrist force/torque sensor's reading moved to the tool point (base frame), when
    /// fitted and fresh: the environment's wrench ON the tool.
    pub sensor_wrench: Option<&'a ToolWrench>,
}

/// One cycle's outputs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlOutput {
    /// Joint torques to apply, N·m (before the limiter); zeros when the law commands
    /// velocities instead.
    pub torque_nm: JointVec,
    /// Joint velocities to command, rad/s (before the limiter), from a law that resolves its
    /// task into joint velocities (smc with [`Actuation::Velocity`]); `None` for every torque
    /// law. When `Some`, the runtime writes velocity commands and ignores `torque_nm`.
    pub velocity_rad_s: Option<JointVec>,
    /// The contact force the law estimated (the environment's force ON the tool), N, base
    /// frame, and where the estimate came from; `None` for a law without one.
    pub force_estimate_n: Option<Vector3<f64>>,
    pub force_source: Option<ForceSource>,
}

impl ControlOutput {
    pub fn zeros(n: usize) -> Self {
        Self {
            torque_nm: JointVec::zeros(n),
            velocity_rad_s: None,
            force_estimate_n: None,
            force_source: None,
        }
    }
}

/// Why an update produced nothing usable.
#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    #[error("model: {0}")]
    Model(#[from] ModelError),
    #[error(transparent)]
    UnknownName(#[from] UnknownName),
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
