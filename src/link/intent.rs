//! The requests and reports now live in [`crate::task`]; these names stay until the link's
//! users import them from there.

pub use crate::task::intent::*;
pub use crate::task::ControllerKind;
