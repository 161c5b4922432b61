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

pub use crate::config::{BusConfig, BusJoint, Protocol, TorqueInterface, Transport, WatchdogMode};
pub use crate::joints::{ArmMode, ArmState, JointCommand, JointState, MAX_JOINTS};

/// Bytes as one string of upper-case hex digit pairs, no separators ("0A1BFF"): the form
/// `mavarm decode` prints for both protocols and reads back as input.
pub(crate) fn hex_string(bytes: &[u8]) -> String {
    use std::fmt::Write;
    bytes.iter().fold(String::new(), |mut s, b| {
        let _ = write!(s, "{b:02X}");
        s
    })
}

/// What a driver can command; `ArmBus::write` refuses the others with [`BusError::Unsupported`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct CommandKinds {
    pub current: bool,
    pub velocity: bool,
    pub position: bool,
    /// Joint torque as such ([`JointCommand::Torque`]): BPL with `torque_interface = "torque"`.
    pub torque: bool,
}

impl CommandKinds {
    /// Current, velocity and position (every driver; torque only where configured).
    pub const ALL: CommandKinds = CommandKinds {
        current: true,
        velocity: true,
        position: true,
        torque: false,
    };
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
    #[error("bus {port} disconnected: {reason}")]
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
    /// A cycle that writes no command (stale joints, a fault, standby) still asks for the
    /// next state, where the transport's read takes the replies to a request sent with the
    /// cycle's write (BPL over UDP): without it, the next read would have to ask and wait, a
    /// whole bus round trip inside the cycle. Elsewhere nothing (the default).
    async fn poll(&mut self) -> Result<(), BusError> {
        Ok(())
    }
    /// Which command kinds this driver accepts.
    fn command_kinds(&self) -> CommandKinds;
    /// Counters since the bus was opened.
    fn stats(&self) -> BusStats;
    /// The force/torque sensor's latest reading when the driver gets it with every cycle's
    /// read (no I/O here); `None` when it comes only with [`ArmBus::health`].
    fn latest_force_torque(&self) -> Option<Wrench> {
        None
    }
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

/// Any driver, chosen by `bus.protocol` and `bus.transport` at run time (the trait's async methods make it
/// unusable as a trait object; this enum is the dispatch).
pub enum Driver {
    Bpl(Box<bpl::BplBus>),
    BplUdp(Box<bpl::BplUdpBus>),
    Dxl(Box<dynamixel::DxlBus>),
}

impl Driver {
    /// Open the bus `cfg` describes. Opening never moves the arm.
    pub async fn open(cfg: &BusConfig) -> Result<Self, BusError> {
        Ok(match cfg.protocol {
            Protocol::Bpl if cfg.transport == Transport::Udp => {
                Driver::BplUdp(Box::new(bpl::BplUdpBus::open(cfg).await?))
            }
            Protocol::Bpl => Driver::Bpl(Box::new(bpl::BplBus::open(cfg).await?)),
            Protocol::Dxl => Driver::Dxl(Box::new(dynamixel::DxlBus::open(cfg)?)),
        })
    }
}

impl ArmBus for Driver {
    async fn identify(&mut self) -> Result<Vec<DeviceInfo>, BusError> {
        match self {
            Driver::Bpl(b) => b.identify().await,
            Driver::BplUdp(b) => b.identify().await,
            Driver::Dxl(b) => b.identify().await,
        }
    }
    async fn read_state(&mut self, out: &mut ArmState) -> Result<(), BusError> {
        match self {
            Driver::Bpl(b) => b.read_state(out).await,
            Driver::BplUdp(b) => b.read_state(out).await,
            Driver::Dxl(b) => b.read_state(out).await,
        }
    }
    async fn write(&mut self, commands: &[JointCommand]) -> Result<(), BusError> {
        match self {
            Driver::Bpl(b) => b.write(commands).await,
            Driver::BplUdp(b) => b.write(commands).await,
            Driver::Dxl(b) => b.write(commands).await,
        }
    }
    async fn set_mode(&mut self, mode: ArmMode) -> Result<(), BusError> {
        match self {
            Driver::Bpl(b) => b.set_mode(mode).await,
            Driver::BplUdp(b) => b.set_mode(mode).await,
            Driver::Dxl(b) => b.set_mode(mode).await,
        }
    }
    async fn health(&mut self) -> Result<ArmHealth, BusError> {
        match self {
            Driver::Bpl(b) => b.health().await,
            Driver::BplUdp(b) => b.health().await,
            Driver::Dxl(b) => b.health().await,
        }
    }
    async fn poll(&mut self) -> Result<(), BusError> {
        match self {
            Driver::BplUdp(b) => b.poll().await,
            _ => Ok(()),
        }
    }
    fn command_kinds(&self) -> CommandKinds {
        match self {
            Driver::Bpl(b) => b.command_kinds(),
            Driver::BplUdp(b) => b.command_kinds(),
            Driver::Dxl(b) => b.command_kinds(),
        }
    }
    fn stats(&self) -> BusStats {
        match self {
            Driver::Bpl(b) => b.stats(),
            Driver::BplUdp(b) => b.stats(),
            Driver::Dxl(b) => b.stats(),
        }
    }
    fn latest_force_torque(&self) -> Option<Wrench> {
        match self {
            Driver::BplUdp(b) => b.latest_force_torque(),
            _ => None,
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
}
