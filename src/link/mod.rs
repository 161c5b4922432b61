//! MAVLink component (dialect bindings, connections, telemetry).
//!
//! [`dialect`] is the project's one MAVLink dialect: the messages of `dialects/mavarm.xml`
//! (ids 61000-61099) together with everything of common.xml, standard.xml and minimal.xml,
//! generated with mavlink-bindgen by the `mavarm-dialect` crate (dialects/). Use
//! `dialect::MavMessage` everywhere (library, sitl, tests) so that every part parses the same
//! set of messages.

pub use mavarm_dialect::dialect;

pub mod vehicle;

#[cfg(test)]
mod tests;
