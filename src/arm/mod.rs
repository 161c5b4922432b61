//! Arm bus drivers.
//!
//! The control cycle talks to an arm through [`ArmBus`], whatever the wire: Reach Robotics'
//! serial protocol ("BPL", [`bpl`]) or ROBOTIS Dynamixel Protocol 2.0 ([`dynamixel`]). Every
//! quantity at this boundary is SI (rad, rad/s, m and m/s for the jaws, A, N·m, V, °C); protocol
//! units stay inside the drivers. Each driver is split into a sans-I/O `codec` (pure
//! encode/decode, fixed buffers, no allocation per frame) and the I/O part on tokio-serial.

pub mod bpl;
pub mod dynamixel;

use std::time::{Duration, Instant};

/// Most joints a bus addresses (Bravo 7: six rotary joints + the jaws).
pub const MAX_JOINTS: usize = 8;

/// The kind of set-point a joint is commanded with.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub enum JointCommand {
    /// Motor current in A (the torque interface: torque = current × output torque constant).
    Current(f64),
    /// Joint velocity in rad/s (m/s for the jaws).
    Velocity(f64),
    /// Joint position in rad (m for the jaws).
    Position(f64),
    /// Leave this joint as it is this cycle.
    None,
}

/// What a driver can command; `ArmBus::write` refuses the others with [`BusError::Unsupported`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct CommandKinds {
    pub current: bool,
    pub velocity: bool,
    pub position: bool,
}

/// The bus-wide mode the arm is put in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ArmMode {
    /// Accepting commands (the control mode follows the commands written).
    Enabled,
    /// Motors off; on BPL the device ignores control packets.
    Disabled,
    /// Holding the present position with the device's own loop (a safe state).
    Hold,
    /// Back-drivable, no torque (a safe state).
    Passive,
}

/// One joint's measured state. `stale` is true when this cycle's read did not refresh it; the
/// values are then the last ones received, stamped with the time they arrived.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct JointState {
    /// rad (m for the jaws)
    pub position: f64,
    /// rad/s (m/s for the jaws)
    pub velocity: f64,
    /// motor current, A
    pub current_a: f64,
    #[serde(skip)]
    pub stamp: Option<Instant>,
    pub stale: bool,
}

impl Default for JointState {
    fn default() -> Self {
        Self {
            position: 0.0,
            velocity: 0.0,
            current_a: 0.0,
            stamp: None,
            stale: true,
        }
    }
}

/// The state of every joint on the bus, in the configured joint order (base to tip, jaws last).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ArmState {
    pub n: usize,
    pub joints: [JointState; MAX_JOINTS],
}

impl Default for ArmState {
    fn default() -> Self {
        Self {
            n: 0,
            joints: [JointState::default(); MAX_JOINTS],
        }
    }
}

impl ArmState {
    pub fn joints(&self) -> &[JointState] {
        &self.joints[..self.n]
    }
    /// True when no joint is stale.
    pub fn all_fresh(&self) -> bool {
        self.joints().iter().all(|j| !j.stale)
    }
}

/// What a device says about itself.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct DeviceInfo {
    /// Joint name from the config ("E", "jaw", ...).
    pub joint: String,
    pub device_id: u8,
    pub model: Option<String>,
    pub serial_number: Option<String>,
    pub firmware: Option<String>,
}

/// Health of one device; `None` where the device did not (yet) tell.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct DeviceHealth {
    pub device_id: u8,
    pub temperature_c: Option<f64>,
    pub supply_voltage_v: Option<f64>,
    /// Raw hardware-status/error flags as the protocol reports them (0 = none).
    pub hardware_flags: u32,
}

/// A force/torque measurement (Bravo's optional wrist sensor): N and N·m, sensor frame.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Wrench {
    pub force_n: [f64; 3],
    pub torque_nm: [f64; 3],
    #[serde(skip)]
    pub stamp: Option<Instant>,
}

#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct ArmHealth {
    pub devices: Vec<DeviceHealth>,
    pub force_torque: Option<Wrench>,
}

/// Counters of one bus since it was opened (they survive reconnects).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct BusStats {
    pub frames_sent: u64,
    pub frames_received: u64,
    pub crc_errors: u64,
    pub framing_errors: u64,
    pub timeouts: u64,
    pub retries: u64,
    pub reconnects: u64,
    /// Request-to-reply round-trip time percentiles over a recent window, s.
    pub rtt_p50_s: f64,
    pub rtt_p99_s: f64,
    pub rtt_max_s: f64,
}

/// Errors at the arm boundary, with the joint or device they concern.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error("serial port {port}: {source}")]
    Open {
        port: String,
        #[source]
        source: tokio_serial::Error,
    },
    #[error("serial port {port} disconnected: {reason}")]
    Disconnected { port: String, reason: String },
    #[error("I/O on {port}: {source}")]
    Io {
        port: String,
        #[source]
        source: std::io::Error,
    },
    #[error("device {device_id:#04x} (joint {joint}) did not answer within {timeout:?}")]
    Timeout {
        joint: String,
        device_id: u8,
        timeout: Duration,
    },
    #[error("device {device_id:#04x} (joint {joint}) reported an error: {reason}")]
    Device {
        joint: String,
        device_id: u8,
        reason: String,
    },
    #[error("joint {joint}: the driver does not support {what}")]
    Unsupported { joint: String, what: String },
    #[error("bad bus configuration: {0}")]
    Config(String),
}

/// One arm on one serial bus.
///
/// Opening never moves the arm. Dropping a driver, or a fault, leaves the arm in the configured
/// safe mode as far as the protocol allows. A disconnect is reported as
/// [`BusError::Disconnected`]; the driver then reopens with back-off on the next calls, and the
/// caller (the supervisor) decides to hold or go limp.
#[allow(async_fn_in_trait)]
pub trait ArmBus {
    /// Ask every configured device who it is.
    async fn identify(&mut self) -> Result<Vec<DeviceInfo>, BusError>;
    /// Read position, velocity and current of every joint. Joints that did not answer in time
    /// are marked stale (never silently reused) and counted; the call itself fails only when
    /// the bus is gone.
    async fn read_state(&mut self, out: &mut ArmState) -> Result<(), BusError>;
    /// Write one command per joint (`commands[i]` for joint i; [`JointCommand::None`] skips it).
    async fn write(&mut self, commands: &[JointCommand]) -> Result<(), BusError>;
    /// Put every joint in `mode`.
    async fn set_mode(&mut self, mode: ArmMode) -> Result<(), BusError>;
    /// Temperatures, voltages, flags and the force/torque sensor where fitted.
    async fn health(&mut self) -> Result<ArmHealth, BusError>;
    /// Which command kinds this driver accepts.
    fn command_kinds(&self) -> CommandKinds;
    /// Counters since the bus was opened.
    fn stats(&self) -> BusStats;
}
