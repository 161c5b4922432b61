//! # mavarm: position/force control for underwater manipulators
//!
//! mavarm runs on an ROV/AUV companion computer as a MAVLink component. It takes manipulation
//! commands from the ground station, the vehicle's motion from the autopilot, and drives the arm
//! over a serial line with a parallel position/force sliding-mode law in operational space
//! (Barbalata, Dunnigan, Petillot, RAS 100, 2018).
//!
//! ```text
//!  ground station / scripts                 autopilot (ArduSub)
//!          \______________ MAVLink ______________/
//!                            |
//!                         link/        protocol only
//!                            |  intent, vehicle motion  ^ telemetry
//!                         runtime/     fixed-rate cycle, supervisor, log
//!                            |
//!     arm/ read --> control/ (pure) --> limiter --> arm/ write
//!                        uses model/ (pure)
//! ```
//!
//! Dependencies point one way: [`model`] <- [`control`] <- `runtime` -> [`arm`], [`link`].
//! `model` and `control` do no I/O, read no clock and allocate nothing per cycle.
//! Units are SI everywhere; protocol units are converted in the codecs.

pub mod arm;
pub mod config;
pub mod control;
pub mod identify;
pub mod joints;
pub mod link;
pub mod model;
pub mod runtime;
pub mod task;
pub mod web;
