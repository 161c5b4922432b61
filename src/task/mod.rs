//! The operator's vocabulary: what a ground station can ask of the arm ([`Intent`] in a
//! [`Request`]), how the runtime answers ([`Report`]s of [`Progress`]), what the arm can be
//! ([`OperatingState`], moved by the one [`StateMachine`]) and what it publishes
//! ([`Telemetry`]), with the names an operator picks among ([`ControllerKind`],
//! [`ForceSource`]).
//!
//! `link` translates MAVLink to and from these types and `runtime` executes them; neither
//! defines them, so a new command or state is written here once and both sides see it.

pub mod grasp;
pub mod intent;
pub mod kind;
pub mod machine;
pub mod owner;
pub mod telemetry;

pub use grasp::{GraspDetector, GraspEvent, GripConfig, Gripper, JawReading, LossCause};
pub use intent::{
    Intent, JawAction, OutputAction, OutputLevel, Progress, Report, Request, ToolFrame,
};
pub use kind::{ControllerKind, ForceSource};
pub use machine::{
    fault_bits, refusal, ControlMode, Event, OperatingState, Refusal, StateMachine, States,
    Transition,
};
pub use owner::{Client, NotOwner, OwnerChange, OwnerPolicy, Ownership};
pub use telemetry::{
    GripTelemetry, JointTelemetry, Telemetry, TimingTelemetry, ToolTelemetry, WrenchTelemetry,
};
