//! `[bus]`: which wire the arm is on, and its joints in BUS order (the order the devices are
//! addressed in, which need not be the arm description's base-to-tip order: the
//! [`JointMap`](super::JointMap) resolves one into the other at load, by name).

use serde::{Deserialize, Serialize};

use super::FieldError;
use crate::joints::{ArmMode, Transmission, MAX_JOINTS};

/// Which protocol a bus speaks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Protocol {
    /// Reach Robotics serial protocol (Alpha 5, Bravo 7).
    Bpl,
    /// ROBOTIS Dynamixel Protocol 2.0.
    Dxl,
}

/// Which wire carries a bus's packets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Transport {
    /// A serial port (`port`, `baud`).
    #[default]
    Serial,
    /// UDP datagrams to `address` from `bind` (BPL only: the Bravo's Ethernet port).
    Udp,
}

/// What the BPL driver commands when fresh feedback stops for `watchdog_s`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WatchdogMode {
    /// MODE 0x1D: the device holds its present position.
    #[default]
    PositionHold,
    /// MODE 0x15: the device drives its velocity to zero.
    ZeroVelocity,
}

/// How joint torques are commanded (`[bus] torque_interface`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TorqueInterface {
    /// Motor current (BPL CURRENT 0x05 in mA, through the arm file's torque constant and gear
    /// ratio): every Reach arm, the default.
    #[default]
    Current,
    /// Joint torque (BPL MODE 0x30, TORQUE 0x0B in N·m): only where the arm file declares
    /// `[capabilities] torque_mode = true` (Bravo MKII; not the Alpha nor the Bravo MKI).
    Torque,
}

impl TorqueInterface {
    /// What logs and `check-config` call it.
    pub fn describe(self) -> &'static str {
        match self {
            TorqueInterface::Current => "current (MODE 0x04, CURRENT 0x05 in mA)",
            TorqueInterface::Torque => "torque (MODE 0x30, TORQUE 0x0B in N·m)",
        }
    }
}

fn default_baud() -> u32 {
    115_200
}
fn default_bind() -> String {
    "0.0.0.0:0".into()
}
fn default_watchdog_s() -> f64 {
    0.3
}
fn default_lost_after_s() -> f64 {
    1.0
}
fn default_one() -> f64 {
    1.0
}
fn default_reply_wait_s() -> f64 {
    0.003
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

/// One joint on the bus. The joint value the controller sees is
/// `direction * scale * device_value + offset` (offset in rad, or m for the jaws), where
/// `device_value` is already SI (the codec converts mm, ticks, 0.229 rpm, ...).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BusJoint {
    /// Joint name, as in the arm description ("E", "G", ..., "jaw").
    pub name: String,
    /// Must agree with the arm description's `device_id` for this joint.
    pub device_id: u8,
    #[serde(default = "default_one")]
    pub scale: f64,
    #[serde(default)]
    pub offset: f64,
    /// +1 or -1.
    #[serde(default = "default_one")]
    pub direction: f64,
    /// The jaws: a linear axis (m, m/s; BPL reports mm). Must be true for the jaws and only
    /// for them.
    #[serde(default)]
    pub linear: bool,
}

impl BusJoint {
    /// A rotary joint with the identity mapping.
    pub fn new(name: &str, device_id: u8) -> Self {
        Self {
            name: name.into(),
            device_id,
            scale: 1.0,
            offset: 0.0,
            direction: 1.0,
            linear: false,
        }
    }
    /// The jaws (a linear axis) with the identity mapping.
    pub fn jaw(device_id: u8) -> Self {
        Self {
            linear: true,
            ..Self::new(super::JAW_NAME, device_id)
        }
    }
    /// The device half of this joint's transmission (no torque constant: that is the arm's).
    pub fn transmission(&self) -> Transmission {
        Transmission::device(self.scale, self.offset, self.direction)
    }
    /// Device (SI) position to joint position.
    pub fn position_from_device(&self, device: f64) -> f64 {
        self.transmission().position_from_device(device)
    }
    /// Joint position to device (SI) position.
    pub fn position_to_device(&self, joint: f64) -> f64 {
        self.transmission().position_to_device(joint)
    }
    /// Device velocity to the joint's sense.
    pub fn rate_from_device(&self, device: f64) -> f64 {
        self.transmission().rate_from_device(device)
    }
    /// Joint velocity to device velocity.
    pub fn rate_to_device(&self, joint: f64) -> f64 {
        self.transmission().rate_to_device(joint)
    }
    /// Motor currents carry only the direction (their scale is the device's own).
    pub fn current_from_device(&self, device_a: f64) -> f64 {
        self.transmission().current_from_device(device_a)
    }
    pub fn current_to_device(&self, joint_a: f64) -> f64 {
        self.transmission().current_to_device(joint_a)
    }
    /// Joint torque to the device's (torque mode): direction and scale, no torque constant.
    pub fn torque_to_device(&self, joint_nm: f64) -> f64 {
        self.transmission().torque_to_device(joint_nm)
    }
}

/// The `[bus]` section of the controller's config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BusConfig {
    pub protocol: Protocol,
    /// `serial` (the default) or `udp`.
    #[serde(default)]
    pub transport: Transport,
    /// Serial device; prefer `/dev/serial/by-id/...`, which survives re-enumeration. Serial
    /// only (required there).
    #[serde(default)]
    pub port: String,
    /// Serial only.
    #[serde(default = "default_baud")]
    pub baud: u32,
    /// UDP only (required there): the arm's `ip:port`. Site-specific, so there is no default
    /// (Reach documents 192.168.2.3:6789).
    #[serde(default)]
    pub address: Option<String>,
    /// UDP only: the local address to send from and receive on (`0.0.0.0:0`: any).
    #[serde(default = "default_bind")]
    pub bind: String,
    /// UDP only: no reply at all for this long and the arm counts as lost (a
    /// [`BusError::Disconnected`](crate::arm::BusError), then the reconnect back-off), s.
    #[serde(default = "default_lost_after_s")]
    pub lost_after_s: f64,
    /// UDP only: no fresh feedback for this long and the driver commands `watchdog_mode`
    /// instead of the controller's set-points (the arm keeps its last current set-point on a
    /// silent host), s; 0 disables.
    #[serde(default = "default_watchdog_s")]
    pub watchdog_s: f64,
    #[serde(default)]
    pub watchdog_mode: WatchdogMode,
    /// UDP only: ask the force/torque sensor (FORCE_TORQUE 0xD8 from 0x0D) in every cycle's
    /// datagram.
    #[serde(default)]
    pub force_torque: bool,
    /// Where the force/torque sensor's origin sits in the tool frame (its axes are the tool's),
    /// m: by default the Bravo 7's wrist flange, 0.12 m behind the tool point along tool x.
    #[serde(default = "default_ft_origin_tool_m")]
    pub force_torque_origin_tool_m: [f64; 3],
    /// How the law's joint torques reach the devices: `current` (the default: motor current
    /// through the torque constant and gear ratio) or `torque` (the devices' torque mode, N·m
    /// sent as such; only where the arm file declares `[capabilities] torque_mode = true`).
    #[serde(default)]
    pub torque_interface: TorqueInterface,
    /// RS-485 half duplex: one request in flight at a time, never the broadcast id for reads.
    #[serde(default)]
    pub half_duplex: bool,
    /// Bound on every reply wait, s.
    #[serde(default = "default_read_timeout_s")]
    pub read_timeout_s: f64,
    /// BPL over UDP: a cycle's read waits for the replies still missing until this long after
    /// the request went out (the arm answers a datagram in about 2.5 ms), s; what arrives
    /// later marks its joint stale. It only waits when the cycle began early (jitter), as the
    /// request left a period before; 0 never waits. At most 0.02.
    #[serde(default = "default_reply_wait_s")]
    pub reply_wait_s: f64,
    /// Longest pause between reopen attempts after a disconnect, s.
    #[serde(default = "default_backoff_max_s")]
    pub reconnect_backoff_max_s: f64,
    /// BPL only: ask the devices to stream position/velocity/current at this rate (Hz)
    /// instead of polling them (0 = poll).
    #[serde(default)]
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
    /// Joints in bus order (any order: they are matched to the arm's joints by name).
    pub joints: Vec<BusJoint>,
}

impl Default for BusConfig {
    /// A BPL serial bus with no port and no joints (it fails validation until given them):
    /// the base for struct literals that set only some fields.
    fn default() -> Self {
        Self::new(Protocol::Bpl, "", default_baud())
    }
}

impl BusConfig {
    /// A bus with the defaults of a config file that gives only these three keys, and no
    /// joints yet (add them with [`BusConfig::joint`] or by pushing to `joints`).
    pub fn new(protocol: Protocol, port: impl Into<String>, baud: u32) -> Self {
        Self {
            protocol,
            transport: Transport::Serial,
            port: port.into(),
            baud,
            address: None,
            bind: default_bind(),
            lost_after_s: default_lost_after_s(),
            watchdog_s: default_watchdog_s(),
            watchdog_mode: WatchdogMode::PositionHold,
            torque_interface: TorqueInterface::Current,
            force_torque: false,
            force_torque_origin_tool_m: default_ft_origin_tool_m(),
            half_duplex: false,
            read_timeout_s: default_read_timeout_s(),
            reply_wait_s: default_reply_wait_s(),
            reconnect_backoff_max_s: default_backoff_max_s(),
            stream_rate_hz: 0.0,
            reply_spin_s: 0.0,
            safe_mode: default_safe_mode(),
            joints: Vec::new(),
        }
    }

    /// A BPL bus over UDP to `address` (`ip:port`), with the defaults of a file that gives
    /// only `protocol`, `transport` and `address`.
    pub fn udp(address: impl Into<String>) -> Self {
        Self {
            transport: Transport::Udp,
            address: Some(address.into()),
            ..Self::new(Protocol::Bpl, "", default_baud())
        }
    }

    /// The arm's address of a UDP bus, parsed.
    pub fn udp_address(&self) -> Result<std::net::SocketAddr, FieldError> {
        let Some(a) = &self.address else {
            return Err(FieldError::new(
                "bus.address",
                "required with transport = \"udp\" (the arm's ip:port, e.g. 192.168.2.3:6789)",
            ));
        };
        a.parse().map_err(|e| {
            FieldError::new(
                "bus.address",
                format!("{a:?} is not an ip:port ({e}); e.g. 192.168.2.3:6789"),
            )
        })
    }

    /// The local address of a UDP bus, parsed.
    pub fn udp_bind(&self) -> Result<std::net::SocketAddr, FieldError> {
        self.bind.parse().map_err(|e| {
            FieldError::new(
                "bus.bind",
                format!("{:?} is not an ip:port ({e}); e.g. 0.0.0.0:0", self.bind),
            )
        })
    }

    /// What errors and logs call this bus: the serial device, or `udp://ip:port`.
    pub fn endpoint(&self) -> String {
        match self.transport {
            Transport::Serial => self.port.clone(),
            Transport::Udp => format!("udp://{}", self.address.as_deref().unwrap_or("?")),
        }
    }

    /// This bus with one more joint.
    pub fn joint(mut self, j: BusJoint) -> Self {
        self.joints.push(j);
        self
    }

    /// Structural checks, in the order a reader meets the fields; the error names the field
    /// (`bus.…`).
    pub fn validate(&self) -> Result<(), FieldError> {
        if self.joints.is_empty() {
            return Err(FieldError::new(
                "bus.joints",
                "at least one joint is needed",
            ));
        }
        if self.joints.len() > MAX_JOINTS {
            return Err(FieldError::new(
                "bus.joints",
                format!("{} joints, at most {MAX_JOINTS}", self.joints.len()),
            ));
        }
        self.validate_transport()?;
        self.validate_timing()?;
        self.validate_each_joint()
    }

    /// Each joint's direction, scale, offset, device id and name.
    fn validate_each_joint(&self) -> Result<(), FieldError> {
        for (i, j) in self.joints.iter().enumerate() {
            if j.direction != 1.0 && j.direction != -1.0 {
                return Err(FieldError::new(
                    format!("bus.joints[{i}].direction"),
                    format!("must be 1 or -1, got {}", j.direction),
                ));
            }
            if !(j.scale.is_finite() && j.scale > 0.0) {
                return Err(FieldError::new(
                    format!("bus.joints[{i}].scale"),
                    format!("must be > 0, got {}", j.scale),
                ));
            }
            if !j.offset.is_finite() {
                return Err(FieldError::new(
                    format!("bus.joints[{i}].offset"),
                    format!("must be finite, got {}", j.offset),
                ));
            }
            if let Some(k) = self.joints[..i]
                .iter()
                .position(|o| o.device_id == j.device_id)
            {
                return Err(FieldError::new(
                    format!("bus.joints[{i}].device_id"),
                    format!("{} is also bus.joints[{k}]'s device id", j.device_id),
                ));
            }
            if let Some(k) = self.joints[..i].iter().position(|o| o.name == j.name) {
                return Err(FieldError::new(
                    format!("bus.joints[{i}].name"),
                    format!("{:?} is also bus.joints[{k}]'s name", j.name),
                ));
            }
        }
        Ok(())
    }

    /// The line: a serial port and its baud, or a BPL arm's UDP addresses.
    fn validate_transport(&self) -> Result<(), FieldError> {
        match self.transport {
            Transport::Serial => {
                if self.port.is_empty() {
                    return Err(FieldError::new(
                        "bus.port",
                        "required with transport = \"serial\"",
                    ));
                }
                if self.baud == 0 {
                    return Err(FieldError::new("bus.baud", "must be > 0"));
                }
            }
            Transport::Udp => {
                if self.protocol != Protocol::Bpl {
                    return Err(FieldError::new(
                        "bus.transport",
                        "\"udp\" is for protocol = \"bpl\" only",
                    ));
                }
                if self.half_duplex {
                    return Err(FieldError::new(
                        "bus.half_duplex",
                        "has no meaning with transport = \"udp\"",
                    ));
                }
                if self.stream_rate_hz != 0.0 {
                    return Err(FieldError::new(
                        "bus.stream_rate_hz",
                        "must be 0 with transport = \"udp\" (every cycle asks for the state)",
                    ));
                }
                let a = self.udp_address()?;
                if a.port() == 0 || a.ip().is_unspecified() {
                    return Err(FieldError::new(
                        "bus.address",
                        format!("{a} cannot be sent to; e.g. 192.168.2.3:6789"),
                    ));
                }
                let b = self.udp_bind()?;
                if b.is_ipv4() != a.is_ipv4() {
                    return Err(FieldError::new(
                        "bus.bind",
                        format!("{b} and bus.address {a} are not the same IP version"),
                    ));
                }
            }
        }
        Ok(())
    }

    /// The bus's times, rates, torque interface and safe mode.
    fn validate_timing(&self) -> Result<(), FieldError> {
        if !(self.lost_after_s > 0.0 && self.lost_after_s <= 3600.0) {
            return Err(FieldError::new(
                "bus.lost_after_s",
                format!("must be in (0, 3600], got {}", self.lost_after_s),
            ));
        }
        if !(self.watchdog_s >= 0.0 && self.watchdog_s <= 60.0) {
            return Err(FieldError::new(
                "bus.watchdog_s",
                format!("must be in [0, 60] (0: off), got {}", self.watchdog_s),
            ));
        }
        if self.torque_interface == TorqueInterface::Torque && self.protocol != Protocol::Bpl {
            return Err(FieldError::new(
                "bus.torque_interface",
                "\"torque\" is a BPL (Bravo MKII) mode; use \"current\"",
            ));
        }
        if !(self.read_timeout_s > 0.0 && self.read_timeout_s.is_finite()) {
            return Err(FieldError::new(
                "bus.read_timeout_s",
                format!("must be > 0, got {}", self.read_timeout_s),
            ));
        }
        if !(self.reply_wait_s >= 0.0 && self.reply_wait_s <= 0.02) {
            return Err(FieldError::new(
                "bus.reply_wait_s",
                format!("must be in [0, 0.02], got {}", self.reply_wait_s),
            ));
        }
        if !(self.reconnect_backoff_max_s >= 0.0 && self.reconnect_backoff_max_s.is_finite()) {
            return Err(FieldError::new(
                "bus.reconnect_backoff_max_s",
                format!("must be >= 0, got {}", self.reconnect_backoff_max_s),
            ));
        }
        if !(self.stream_rate_hz >= 0.0 && self.stream_rate_hz <= 255.0) {
            return Err(FieldError::new(
                "bus.stream_rate_hz",
                format!("must be in [0, 255], got {}", self.stream_rate_hz),
            ));
        }
        if !(self.reply_spin_s >= 0.0 && self.reply_spin_s <= 0.01) {
            return Err(FieldError::new(
                "bus.reply_spin_s",
                format!("must be in [0, 0.01], got {}", self.reply_spin_s),
            ));
        }
        if !matches!(self.safe_mode, ArmMode::Hold | ArmMode::Passive) {
            return Err(FieldError::new(
                "bus.safe_mode",
                "must be \"hold\" or \"passive\"",
            ));
        }
        Ok(())
    }
}

fn default_ft_origin_tool_m() -> [f64; 3] {
    [-0.12, 0.0, 0.0]
}

#[cfg(test)]
mod tests {
    use super::*;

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
        // torque mode is BPL's only
        let mut dxl_torque = cfg.clone();
        dxl_torque.torque_interface = TorqueInterface::Torque;
        assert_eq!(
            dxl_torque.validate().unwrap_err().field,
            "bus.torque_interface"
        );
        for bad in [-1e-6, 0.011, f64::NAN] {
            cfg.reply_spin_s = bad;
            let e = cfg.validate().unwrap_err();
            assert_eq!(e.field, "bus.reply_spin_s", "{e:?}");
        }
    }

    #[test]
    fn the_builder_matches_a_minimal_file() {
        let text = r#"
            protocol = "bpl"
            port = "/dev/ttyUSB0"
            baud = 115200
            joints = [{ name = "E", device_id = 5 }, { name = "jaw", device_id = 1, linear = true }]
        "#;
        let from_file: BusConfig = toml::from_str(text).unwrap();
        let built = BusConfig::new(Protocol::Bpl, "/dev/ttyUSB0", 115200)
            .joint(BusJoint::new("E", 5))
            .joint(BusJoint::jaw(1));
        assert_eq!(from_file, built);
    }

    #[test]
    fn each_structural_error_names_its_field() {
        let good = BusConfig::new(Protocol::Bpl, "p", 115200)
            .joint(BusJoint::new("E", 5))
            .joint(BusJoint::new("D", 4));
        assert_eq!(good.validate(), Ok(()));
        type Edit = fn(&mut BusConfig);
        let cases: [(&str, Edit); 9] = [
            ("bus.joints", |c| c.joints.clear()),
            ("bus.reply_wait_s", |c| c.reply_wait_s = 0.5),
            ("bus.baud", |c| c.baud = 0),
            ("bus.read_timeout_s", |c| c.read_timeout_s = 0.0),
            ("bus.stream_rate_hz", |c| c.stream_rate_hz = 300.0),
            ("bus.safe_mode", |c| c.safe_mode = ArmMode::Enabled),
            ("bus.joints[1].direction", |c| c.joints[1].direction = 2.0),
            ("bus.joints[1].device_id", |c| c.joints[1].device_id = 5),
            ("bus.joints[1].name", |c| c.joints[1].name = "E".into()),
        ];
        for (field, edit) in cases {
            let mut c = good.clone();
            edit(&mut c);
            let e = c.validate().unwrap_err();
            assert_eq!(e.field, field, "{e:?}");
        }
    }

    #[test]
    fn a_udp_bus_from_a_file() {
        let text = r#"
            protocol = "bpl"
            transport = "udp"
            address = "192.168.2.3:6789"
            joints = [{ name = "E", device_id = 5 }]
        "#;
        let cfg: BusConfig = toml::from_str(text).unwrap();
        assert_eq!(
            cfg,
            BusConfig::udp("192.168.2.3:6789").joint(BusJoint::new("E", 5))
        );
        assert_eq!(cfg.validate(), Ok(()));
        assert_eq!(cfg.bind, "0.0.0.0:0");
        assert_eq!(cfg.watchdog_s, 0.3);
        assert_eq!(cfg.watchdog_mode, WatchdogMode::PositionHold);
        assert_eq!(cfg.torque_interface, TorqueInterface::Current);
        assert_eq!(cfg.endpoint(), "udp://192.168.2.3:6789");
        let serial: BusConfig = toml::from_str(
            r#"
            protocol = "bpl"
            port = "/dev/ttyUSB0"
            joints = [{ name = "E", device_id = 5 }]
        "#,
        )
        .unwrap();
        assert_eq!(serial.transport, Transport::Serial);
        assert_eq!(serial.baud, 115_200);
    }

    #[test]
    fn the_udp_example_configs_load() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config");
        let c = crate::config::Config::load(&dir.join("sitl-udp.toml")).unwrap();
        assert_eq!(c.bus.transport, Transport::Udp);
        assert_eq!(c.bus.udp_address().unwrap().port(), 6789);
        assert!(c.bus.force_torque);
        let c = crate::config::Config::load(&dir.join("sitl.toml")).unwrap();
        assert_eq!(c.bus.transport, Transport::Serial);
    }

    /// A copy of `config/sitl-udp.toml` with `torque_interface = "torque"`, next to a copy of
    /// the Bravo 7's arm file with `[capabilities] torque_mode` set to `declared`, in a fresh
    /// directory. Returns the config's path.
    fn torque_config(tag: &str, declared: bool) -> std::path::PathBuf {
        let src = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config");
        let dir = std::env::temp_dir().join(format!("mavarm-torque-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("arms")).unwrap();
        let cfg = std::fs::read_to_string(src.join("sitl-udp.toml")).unwrap();
        assert!(cfg.contains("\n[bus]\n"), "sitl-udp.toml has no [bus] line");
        let cfg = cfg.replacen("\n[bus]\n", "\n[bus]\ntorque_interface = \"torque\"\n", 1);
        std::fs::write(dir.join("mavarm.toml"), cfg).unwrap();
        let arm = std::fs::read_to_string(src.join("arms/bravo7.toml")).unwrap();
        assert!(
            arm.contains("torque_mode = false"),
            "bravo7.toml declares no torque_mode"
        );
        let arm = arm.replacen(
            "torque_mode = false",
            &format!("torque_mode = {declared}"),
            1,
        );
        std::fs::write(dir.join("arms/bravo7.toml"), arm).unwrap();
        dir.join("mavarm.toml")
    }

    #[test]
    fn torque_is_refused_unless_the_arm_file_declares_it() {
        use crate::config::{Config, ConfigError};
        // the shipped Bravo 7 file does not declare it: refused at load, naming the field and
        // the arm file
        let path = torque_config("undeclared", false);
        let e = Config::load(&path).unwrap_err();
        let _ = std::fs::remove_dir_all(path.parent().unwrap());
        let ConfigError::Invalid { field, message, .. } = &e else {
            panic!("{e:?}");
        };
        assert_eq!(field, "bus.torque_interface", "{e}");
        assert!(message.contains("arms/bravo7.toml"), "{e}");
        assert!(message.contains("[capabilities] torque_mode = true"), "{e}");
        // declared: it loads, and the joint map commands torque
        let path = torque_config("declared", true);
        let c = Config::load(&path);
        let _ = std::fs::remove_dir_all(path.parent().unwrap());
        let c = c.unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(c.bus.torque_interface, TorqueInterface::Torque);
        assert!(c.arm.capabilities.torque_mode);
        assert_eq!(c.joint_map.torque_interface(), TorqueInterface::Torque);
        // the shipped configs stay on current
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config");
        for f in ["sitl-udp.toml", "sitl.toml", "mavarm.toml"] {
            let c = Config::load(&dir.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
            assert_eq!(
                c.joint_map.torque_interface(),
                TorqueInterface::Current,
                "{f}"
            );
        }
    }

    #[test]
    fn udp_errors_name_their_field() {
        let good = BusConfig::udp("127.0.0.1:6789").joint(BusJoint::new("E", 5));
        assert_eq!(good.validate(), Ok(()));
        type Edit = fn(&mut BusConfig);
        let cases: [(&str, Edit); 10] = [
            ("bus.address", |c| c.address = None),
            ("bus.address", |c| c.address = Some("192.168.2.3".into())),
            ("bus.address", |c| c.address = Some("0.0.0.0:6789".into())),
            ("bus.bind", |c| c.bind = "nowhere".into()),
            ("bus.bind", |c| c.bind = "[::]:0".into()),
            ("bus.transport", |c| c.protocol = Protocol::Dxl),
            ("bus.half_duplex", |c| c.half_duplex = true),
            ("bus.stream_rate_hz", |c| c.stream_rate_hz = 50.0),
            ("bus.watchdog_s", |c| c.watchdog_s = -1.0),
            ("bus.lost_after_s", |c| c.lost_after_s = 0.0),
        ];
        for (field, edit) in cases {
            let mut c = good.clone();
            edit(&mut c);
            let e = c.validate().unwrap_err();
            assert_eq!(e.field, field, "{e:?}");
        }
        let mut serial = BusConfig::new(Protocol::Bpl, "", 115200).joint(BusJoint::new("E", 5));
        assert_eq!(serial.validate().unwrap_err().field, "bus.port");
        serial.port = "/dev/ttyUSB0".into();
        assert_eq!(serial.validate(), Ok(()));
    }

    #[test]
    fn joint_mapping_round_trips() {
        let j = BusJoint {
            scale: 2.0,
            offset: 0.3,
            direction: -1.0,
            ..BusJoint::new("E", 5)
        };
        let q = 1.234;
        assert!((j.position_from_device(j.position_to_device(q)) - q).abs() < 1e-12);
        assert!((j.rate_from_device(j.rate_to_device(q)) - q).abs() < 1e-12);
        assert_eq!(j.position_from_device(0.0), 0.3);
        assert_eq!(j.current_from_device(1.0), -1.0);
    }
}
