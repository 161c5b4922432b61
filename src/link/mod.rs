//! MAVLink component (dialect bindings, connections, telemetry).
//!
//! [`dialect`] is the project's one MAVLink dialect: the messages of `dialects/mavarm.xml`
//! (ids 61000-61099) together with everything of common.xml, standard.xml and minimal.xml,
//! generated with mavlink-bindgen by the `mavarm-dialect` crate (dialects/). Use
//! `dialect::MavMessage` everywhere (library, sitl, tests) so that every part parses the same
//! set of messages.

pub use mavarm_dialect::dialect;

pub mod component;
pub mod endpoint;
pub mod frame;
pub mod intent;
pub mod params;
pub mod telemetry;
pub mod vehicle;

pub use component::{
    channels, Component, ComponentConfig, ComponentSide, Dest, Outgoing, RuntimeSide,
};
pub use intent::{ControllerKind, Intent, Progress, Report, Request, ToolFrame};
pub use params::{ParamStore, ParamValues, PARAMS};
pub use telemetry::{ArmState, Telemetry};

#[cfg(test)]
mod tests;
