//! MAVLink component (dialect bindings, connections, telemetry).
//!
//! - [`frame`]: framing without I/O (checked frames in, every dropped one counted by cause).
//! - [`component`]: the component without I/O: heartbeat, commands -> [`Intent`](crate::task::Intent)s with their
//!   COMMAND_ACKs, parameters, telemetry streams, STATUSTEXT, TIMESYNC, teleoperation.
//! - [`params`]: the table of every parameter (docs/parameters.md) and its persistent store.
//! - [`endpoint`]: the component on `udpout:`/`udpin:`/`tcpout:` links.
//! - [`reference`](mod@reference): the message and command reference in docs/mavlink.md,
//!   rendered from mavarm.xml.
//! - [`signing`]: MAVLink 2 message signing per link (keys, the timestamp clock, checks).
//! - [`vehicle`]: the vehicle's motion from the autopilot.
//!
//! What goes to the runtime and what comes back (the intents, reports, telemetry) is
//! [`crate::task`]'s: link only translates MAVLink to and from it.
//!
//! The runtime's side:
//!
//! ```no_run
//! # async fn f() -> Result<(), Box<dyn std::error::Error>> {
//! use mavarm::link::{channels, endpoint, ComponentConfig};
//! use mavarm::task::{Progress, Report, Telemetry};
//! let (component_side, mut rt) = channels(64);
//! let running = endpoint::start(
//!     ComponentConfig { param_file: Some("/var/lib/mavarm/params.json".into()), ..Default::default() },
//!     &["tcpout:127.0.0.1:5777".to_string()],
//!     component_side,
//! )
//! .await?;
//! // once per cycle, never waiting:
//! while let Ok(req) = rt.requests.try_recv() {
//!     // act on req.intent; for a long one (req.intent.is_long()) report later:
//!     let _ = rt.reports.try_send(Report { ticket: req.ticket, progress: Progress::Done });
//! }
//! let gains = rt.params.borrow().get("SMC_LAMBDA");
//! rt.telemetry.send_replace(Telemetry::default());
//! # let _ = (gains, running); Ok(()) }
//! ```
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
pub mod params;
pub mod reference;
pub mod signing;
pub mod vehicle;

pub use component::{
    channels, Component, ComponentConfig, ComponentSide, Dest, Outgoing, RuntimeSide, VehicleRates,
};
pub use params::{ParamStore, ParamValues, PARAMS};

#[cfg(test)]
mod tests;
