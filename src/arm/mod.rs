//! Arm bus drivers.
//!
//! The control cycle talks to an arm through [`ArmBus`], whatever the wire: Reach Robotics'
//! serial protocol ("BPL", [`bpl`]) or ROBOTIS Dynamixel Protocol 2.0 ([`dynamixel`]). Every
//! quantity at this boundary is SI (rad, rad/s, m and m/s for the jaws, A, N·m, V, °C); protocol
//! units stay inside the drivers. Each driver is split into a sans-I/O `codec` (pure
//! encode/decode, fixed buffers, no allocation per frame) and the I/O part on tokio-serial.

pub mod bpl;
pub mod dynamixel;
mod reconnect;

use std::time::{Duration, Instant};

/// Bytes as one string of upper-case hex digit pairs, no separators ("0A1BFF"): the form
/// `mavarm decode` prints for both protocols and reads back as input.
pub(crate) fn hex_string(bytes: &[u8]) -> String {
    use std::fmt::Write;
    bytes.iter().fold(String::new(), |mut s, b| {
        let _ = write!(s, "{b:02X}");
        s
    })
}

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

impl CommandKinds {
    /// Current, velocity and position.
    pub const ALL: CommandKinds = CommandKinds {
        current: true,
        velocity: true,
        position: true,
    };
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

impl BusStats {
    /// These counters completed with what a driver keeps elsewhere: its decoder's error
    /// counts, its reconnects and its round-trip times.
    pub(crate) fn with(
        self,
        crc_errors: u64,
        framing_errors: u64,
        reconnects: u64,
        rtt: &RttRing,
    ) -> BusStats {
        let (rtt_p50_s, rtt_p99_s, rtt_max_s) = rtt.percentiles();
        BusStats {
            crc_errors,
            framing_errors,
            reconnects,
            rtt_p50_s,
            rtt_p99_s,
            rtt_max_s,
            ..self
        }
    }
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

/// Round-trip times kept for the percentiles in [`BusStats`].
pub(crate) const RTT_WINDOW: usize = 256;

/// The last [`RTT_WINDOW`] round-trip times, s, in a fixed ring (no allocation).
#[derive(Debug, Clone)]
pub(crate) struct RttRing {
    buf: [f64; RTT_WINDOW],
    next: usize,
    len: usize,
}

impl RttRing {
    pub(crate) fn new() -> Self {
        Self {
            buf: [0.0; RTT_WINDOW],
            next: 0,
            len: 0,
        }
    }
    pub(crate) fn push(&mut self, s: f64) {
        self.buf[self.next] = s;
        self.next = (self.next + 1) % RTT_WINDOW;
        self.len = (self.len + 1).min(RTT_WINDOW);
    }
    /// (p50, p99, max); zeros when empty.
    pub(crate) fn percentiles(&self) -> (f64, f64, f64) {
        if self.len == 0 {
            return (0.0, 0.0, 0.0);
        }
        let mut v = self.buf;
        let v = &mut v[..self.len];
        v.sort_unstable_by(f64::total_cmp);
        let at = |p: usize| v[((v.len() - 1) * p + 50) / 100];
        (at(50), at(99), v[v.len() - 1])
    }
}

/// Which protocol a bus speaks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Protocol {
    /// Reach Robotics serial protocol (Alpha 5, Bravo 7).
    Bpl,
    /// ROBOTIS Dynamixel Protocol 2.0.
    Dxl,
}

fn default_one() -> f64 {
    1.0
}
fn default_read_timeout_s() -> f64 {
    0.01
}
fn default_backoff_max_s() -> f64 {
    2.0
}
fn default_safe_mode() -> ArmMode {
    ArmMode::Hold
}
fn default_stream_hz() -> f64 {
    0.0
}

/// One joint on the bus. The joint value the controller sees is
/// `direction * scale * device_value + offset` (offset in rad, or m for the jaws), where
/// `device_value` is already SI (the codec converts mm, ticks, 0.229 rpm, ...).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BusJoint {
    /// Joint name, as in the arm description ("E", "G", ..., "jaw").
    pub name: String,
    pub device_id: u8,
    #[serde(default = "default_one")]
    pub scale: f64,
    #[serde(default)]
    pub offset: f64,
    /// +1 or -1.
    #[serde(default = "default_one")]
    pub direction: f64,
    /// The jaws: a linear axis (m, m/s; BPL reports mm).
    #[serde(default)]
    pub linear: bool,
}

impl BusJoint {
    /// Device (SI) position to joint position.
    pub fn position_from_device(&self, device: f64) -> f64 {
        self.direction * self.scale * device + self.offset
    }
    /// Joint position to device (SI) position.
    pub fn position_to_device(&self, joint: f64) -> f64 {
        (joint - self.offset) / (self.direction * self.scale)
    }
    /// Device velocity (or current: any quantity without an offset) to the joint's sense.
    pub fn rate_from_device(&self, device: f64) -> f64 {
        self.direction * self.scale * device
    }
    /// Joint velocity to device velocity.
    pub fn rate_to_device(&self, joint: f64) -> f64 {
        joint / (self.direction * self.scale)
    }
    /// Motor currents carry only the direction (their scale is the device's own).
    pub fn current_from_device(&self, device_a: f64) -> f64 {
        self.direction * device_a
    }
    pub fn current_to_device(&self, joint_a: f64) -> f64 {
        self.direction * joint_a
    }
}

/// The `[bus]` section of the controller's config.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BusConfig {
    pub protocol: Protocol,
    /// Serial device; prefer `/dev/serial/by-id/...`, which survives re-enumeration.
    pub port: String,
    pub baud: u32,
    /// RS-485 half duplex: one request in flight at a time, never the broadcast id for reads.
    #[serde(default)]
    pub half_duplex: bool,
    /// Bound on every reply wait, s.
    #[serde(default = "default_read_timeout_s")]
    pub read_timeout_s: f64,
    /// Longest pause between reopen attempts after a disconnect, s.
    #[serde(default = "default_backoff_max_s")]
    pub reconnect_backoff_max_s: f64,
    /// BPL only: ask the devices to stream position/velocity/current at this rate (Hz)
    /// instead of polling them (0 = poll).
    #[serde(default = "default_stream_hz")]
    pub stream_rate_hz: f64,
    /// Dynamixel only: how long each wait for status replies busy-waits (non-blocking reads in
    /// a spin loop) before it sleeps on the port, s; 0 (the default) never spins. This costs
    /// CPU, up to a whole core while replies are awaited; it pays only where waking a sleeping
    /// thread takes longer than the replies do (a virtual machine's idle vCPU, deep C-states).
    /// At most 0.01.
    #[serde(default)]
    pub reply_spin_s: f64,
    /// The mode the arm is left in when the driver is dropped or faults.
    #[serde(default = "default_safe_mode")]
    pub safe_mode: ArmMode,
    /// Joints in controller order: base to tip, then the jaws.
    pub joints: Vec<BusJoint>,
}

impl BusConfig {
    /// Structural checks; the messages name the field.
    pub fn validate(&self) -> Result<(), String> {
        if self.joints.is_empty() {
            return Err("bus.joints: at least one joint is needed".into());
        }
        if self.joints.len() > MAX_JOINTS {
            return Err(format!(
                "bus.joints: {} joints, at most {MAX_JOINTS}",
                self.joints.len()
            ));
        }
        if self.baud == 0 {
            return Err("bus.baud: must be > 0".into());
        }
        if !(self.read_timeout_s > 0.0 && self.read_timeout_s.is_finite()) {
            return Err(format!(
                "bus.read_timeout_s: must be > 0, got {}",
                self.read_timeout_s
            ));
        }
        if !(self.stream_rate_hz >= 0.0 && self.stream_rate_hz <= 255.0) {
            return Err(format!(
                "bus.stream_rate_hz: must be in [0, 255], got {}",
                self.stream_rate_hz
            ));
        }
        if !(self.reply_spin_s >= 0.0 && self.reply_spin_s <= 0.01) {
            return Err(format!(
                "bus.reply_spin_s: must be in [0, 0.01], got {}",
                self.reply_spin_s
            ));
        }
        if !matches!(self.safe_mode, ArmMode::Hold | ArmMode::Passive) {
            return Err("bus.safe_mode: must be \"hold\" or \"passive\"".into());
        }
        for (i, j) in self.joints.iter().enumerate() {
            if j.direction != 1.0 && j.direction != -1.0 {
                return Err(format!(
                    "bus.joints[{i}].direction: must be 1 or -1, got {}",
                    j.direction
                ));
            }
            if !(j.scale.is_finite() && j.scale > 0.0) {
                return Err(format!(
                    "bus.joints[{i}].scale: must be > 0, got {}",
                    j.scale
                ));
            }
            if self.joints[..i].iter().any(|o| o.device_id == j.device_id) {
                return Err(format!(
                    "bus.joints[{i}].device_id: {} is used twice",
                    j.device_id
                ));
            }
        }
        Ok(())
    }
}

/// Either driver, chosen by `bus.protocol` at run time (the trait's async methods make it
/// unusable as a trait object; this enum is the dispatch).
pub enum Driver {
    Bpl(Box<bpl::BplBus>),
    Dxl(Box<dynamixel::DxlBus>),
}

impl Driver {
    /// Open the bus `cfg` describes. Opening never moves the arm.
    pub async fn open(cfg: &BusConfig) -> Result<Self, BusError> {
        Ok(match cfg.protocol {
            Protocol::Bpl => Driver::Bpl(Box::new(bpl::BplBus::open(cfg).await?)),
            Protocol::Dxl => Driver::Dxl(Box::new(dynamixel::DxlBus::open(cfg)?)),
        })
    }
}

impl ArmBus for Driver {
    async fn identify(&mut self) -> Result<Vec<DeviceInfo>, BusError> {
        match self {
            Driver::Bpl(b) => b.identify().await,
            Driver::Dxl(b) => b.identify().await,
        }
    }
    async fn read_state(&mut self, out: &mut ArmState) -> Result<(), BusError> {
        match self {
            Driver::Bpl(b) => b.read_state(out).await,
            Driver::Dxl(b) => b.read_state(out).await,
        }
    }
    async fn write(&mut self, commands: &[JointCommand]) -> Result<(), BusError> {
        match self {
            Driver::Bpl(b) => b.write(commands).await,
            Driver::Dxl(b) => b.write(commands).await,
        }
    }
    async fn set_mode(&mut self, mode: ArmMode) -> Result<(), BusError> {
        match self {
            Driver::Bpl(b) => b.set_mode(mode).await,
            Driver::Dxl(b) => b.set_mode(mode).await,
        }
    }
    async fn health(&mut self) -> Result<ArmHealth, BusError> {
        match self {
            Driver::Bpl(b) => b.health().await,
            Driver::Dxl(b) => b.health().await,
        }
    }
    fn command_kinds(&self) -> CommandKinds {
        match self {
            Driver::Bpl(b) => b.command_kinds(),
            Driver::Dxl(b) => b.command_kinds(),
        }
    }
    fn stats(&self) -> BusStats {
        match self {
            Driver::Bpl(b) => b.stats(),
            Driver::Dxl(b) => b.stats(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rtt_percentiles_over_the_window() {
        let mut r = RttRing::new();
        assert_eq!(r.percentiles(), (0.0, 0.0, 0.0));
        for i in 1..=100 {
            r.push(i as f64);
        }
        let (p50, p99, max) = r.percentiles();
        assert!((p50 - 50.0).abs() <= 1.0, "{p50}");
        assert!((p99 - 99.0).abs() <= 1.0, "{p99}");
        assert_eq!(max, 100.0);
        for i in 101..=1000 {
            r.push(i as f64);
        }
        // the window keeps the last 256: 745..=1000
        let (p50, p99, max) = r.percentiles();
        assert_eq!(max, 1000.0);
        assert!((p50 - 872.0).abs() <= 1.0, "{p50}");
        assert!((p99 - 997.0).abs() <= 1.0, "{p99}");
    }

    #[test]
    fn reply_spin_defaults_to_off_and_is_bounded() {
        let text = r#"
            protocol = "dxl"
            port = "/dev/ttyUSB0"
            baud = 4000000
            joints = [{ name = "E", device_id = 1 }]
        "#;
        let mut cfg: BusConfig = toml::from_str(text).unwrap();
        assert_eq!(cfg.reply_spin_s, 0.0);
        assert_eq!(cfg.validate(), Ok(()));
        cfg.reply_spin_s = 0.001;
        assert_eq!(cfg.validate(), Ok(()));
        for bad in [-1e-6, 0.011, f64::NAN] {
            cfg.reply_spin_s = bad;
            let e = cfg.validate().unwrap_err();
            assert!(e.contains("bus.reply_spin_s"), "{e}");
        }
    }

    #[test]
    fn joint_mapping_round_trips() {
        let j = BusJoint {
            name: "E".into(),
            device_id: 5,
            scale: 2.0,
            offset: 0.3,
            direction: -1.0,
            linear: false,
        };
        let q = 1.234;
        assert!((j.position_from_device(j.position_to_device(q)) - q).abs() < 1e-12);
        assert!((j.rate_from_device(j.rate_to_device(q)) - q).abs() < 1e-12);
        assert_eq!(j.position_from_device(0.0), 0.3);
        assert_eq!(j.current_from_device(1.0), -1.0);
    }
}
