//! mavarm-sitl: the simulated arm, water, contact and vehicle, speaking the real protocols.
//!
//! The plant uses the library's model with its OWN (true) parameters; the controller only ever
//! sees it through the serial protocols and MAVLink, exactly as it sees a real vehicle.

pub mod autopilot;
pub mod bpl_device;
pub mod contact;
pub mod demo;
pub mod dxl_device;
pub mod error;
pub mod gcs;
pub mod hub;
pub mod io;
pub mod law;
pub mod plant;
pub mod pty;
pub mod report;
pub mod scenario;
pub mod system;
pub mod targets;
pub mod vehicle_motion;
