//! The telemetry now lives in [`crate::task`]; these names stay until the link's users
//! import them from there.

pub use crate::task::telemetry::*;
pub use crate::task::OperatingState as ArmState;
pub use crate::task::WrenchSource;
