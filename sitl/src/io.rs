//! The device-level interface between the simulated plant and the device emulators.
//!
//! The plant writes what the sensors measure (already quantised, delayed and noisy) and reads
//! what the devices were commanded; the emulators (BPL, Dynamixel) do the opposite, speaking
//! their protocol on a pty. Everything here is SI; the emulators convert to protocol units.

use std::sync::{Arc, Mutex};

use serde::Deserialize;

/// What a simulated device is doing, in protocol-neutral terms.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum DeviceMode {
    /// Motor off, the joint is free (BPL standby/disable/passive, Dynamixel torque off).
    #[default]
    Off,
    /// Holding the position it had when the mode was entered (BPL position hold, zero velocity).
    Hold,
    /// Tracking a motor-current set-point, A.
    Current(f64),
    /// Tracking a joint-torque set-point, N·m (N for the jaws): the torque mode of a Bravo
    /// MKII (BPL MODE 0x30), the current mode's actuator without the torque constant.
    Torque(f64),
    /// Tracking a velocity set-point, rad/s (m/s jaws).
    Velocity(f64),
    /// Tracking a position set-point, rad (m jaws).
    Position(f64),
}

/// One simulated actuator (a joint or the jaws).
#[derive(Debug, Clone, PartialEq)]
pub struct SimDevice {
    pub device_id: u8,
    /// Joint name from the arm config ("G", "jaw", ...).
    pub joint: String,
    /// True for the jaws (positions in m, protocol in mm).
    pub linear: bool,
    /// A continuous joint (no hard stops): a real Bravo reports G, D and B in [0, 2π)
    /// (shared/reference/README.md, "Bravo 7: figures from real arms"), so the emulators
    /// report [`SimDevice::reported_position`]; `position` stays the plant's unwrapped truth.
    pub continuous: bool,
    // --- measured by the plant, read by the emulator ---
    pub position: f64,
    pub velocity: f64,
    pub current_a: f64,
    pub temperature_c: f64,
    pub supply_voltage_v: f64,
    /// Protocol-neutral fault flags; the emulator maps them to its status bits.
    pub over_temperature: bool,
    pub stalled: bool,
    // --- commanded by the emulator, read by the plant ---
    pub mode: DeviceMode,
    /// Limits the device was configured with (protocol LIMIT packets / control table).
    pub position_limits: Option<(f64, f64)>,
    pub velocity_limit: Option<f64>,
    pub current_limit_a: Option<f64>,
}

impl SimDevice {
    pub fn new(device_id: u8, joint: impl Into<String>, linear: bool) -> Self {
        Self {
            device_id,
            joint: joint.into(),
            linear,
            continuous: false,
            position: 0.0,
            velocity: 0.0,
            current_a: 0.0,
            temperature_c: 25.0,
            supply_voltage_v: 24.0,
            over_temperature: false,
            stalled: false,
            mode: DeviceMode::Off,
            position_limits: None,
            velocity_limit: None,
            current_limit_a: None,
        }
    }

    /// The position as the device reports it: in [0, 2π) for a continuous joint, as measured
    /// otherwise.
    pub fn reported_position(&self) -> f64 {
        if self.continuous {
            mavarm::joints::wrap_into(self.position, 0.0, mavarm::joints::TURN_RAD)
        } else {
            self.position
        }
    }

    /// The true position a commanded `position` stands for: for a continuous joint, which
    /// knows its angle only within a turn, the one nearest where it is (a command at its
    /// reading holds it); as commanded otherwise.
    pub fn position_goal(&self, position: f64) -> f64 {
        if self.continuous {
            mavarm::joints::nearest_period(position, self.position, mavarm::joints::TURN_RAD)
        } else {
            position
        }
    }
}

/// Every device of the simulated arm, plus the optional wrist force/torque sensor.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SimArm {
    pub devices: Vec<SimDevice>,
    /// N, N·m in the sensor frame; `None` when the arm has no sensor.
    pub force_torque: Option<[f64; 6]>,
}

impl SimArm {
    pub fn device(&self, id: u8) -> Option<&SimDevice> {
        self.devices.iter().find(|d| d.device_id == id)
    }
    pub fn device_mut(&mut self, id: u8) -> Option<&mut SimDevice> {
        self.devices.iter_mut().find(|d| d.device_id == id)
    }
}

/// Shared between the plant task and the emulator task. Locks are held for a copy, never
/// across an await or a wire-time sleep.
pub type SharedArm = Arc<Mutex<SimArm>>;

/// Faults an emulator injects on its wire, from the scenario. All rates are per frame, 0..1.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WireFaults {
    /// Probability that one byte of a reply is flipped.
    pub corrupt_byte_rate: f64,
    /// Probability that a reply is not sent.
    pub drop_reply_rate: f64,
    /// Extra latency before every reply, s.
    pub added_latency_s: f64,
    /// Device ids that answer nothing at all.
    pub silent_devices: Vec<u8>,
}
