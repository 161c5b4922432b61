//! The runtime: the only part of mavarm that owns time and wires the others.
//!
//! - [`clock`]: the [`Clock`] trait (the vehicle's monotonic clock, or the simulator's plant
//!   time) and the [`Pacer`] of absolute deadlines.
//! - [`supervisor`]: when the arm is controlled, skipped or put in its safe mode.
//! - [`vehicle`]: the vehicle's reported motion turned into the arm base's motion.
//! - [`cycle`]: read -> assess -> update -> limit -> write, generic over the bus and the clock.
//! - [`timing`]: allocation-free histograms of the cycle's jitter, compute and bus time.
//! - [`executive`]: the operator's requests turned into each cycle's order.
//! - [`program`]: `mavarm run` (bring-up, the cycle's commander, the law's tuning);
//!   [`calibrate`]: `mavarm calibrate`.

pub mod blackbox;
pub mod calibrate;
pub mod clock;
pub mod cycle;
pub mod executive;
pub mod notify;
pub mod program;
pub mod realtime;
pub mod recorder;
pub mod supervisor;
pub mod timing;
pub mod vehicle;

pub use clock::{sleep_until, sleep_until_fine, Clock, MonotonicClock, Pacer, SteppedClock};
pub use cycle::{
    probe_bus_period, run, tool_wrench_from_sensor, Command, Commander, Cycle, CycleConfig,
    CycleReport, CycleStats, SensorPath, Step,
};
pub use recorder::{Recorder, RecorderError};
pub use supervisor::{Fault, Supervisor, Verdict};
pub use timing::{CycleTiming, Histogram};
pub use vehicle::base_motion;
