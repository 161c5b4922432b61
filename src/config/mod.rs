//! Configuration: the controller's file (`config/mavarm.toml`) and the arm descriptions
//! (`config/arms/*.toml`).
//!
//! Every struct denies unknown fields, and every key carries its unit in its name. Loading is
//! two steps: serde parses (an unknown or mistyped key is reported with its path by toml), then
//! [`validate`](ArmFile::validate) rejects impossible values with the field path and the value.
//! [`ConfigError`] always names the file.

mod arm;
mod bus;
pub mod calibration;
pub mod connection;
mod joint_map;
pub mod to_model;
pub mod vehicle;
pub mod web;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

// An arm action is the operator's vocabulary, not link's: it goes with the intents to the
// neutral module that holds them (the one path to change when they move).
use crate::task::OutputAction;

pub use arm::*;
pub use bus::{BusConfig, BusJoint, Protocol, TorqueInterface, Transport, WatchdogMode};
pub use calibration::CalibrationFile;
pub use joint_map::{Freshness, JointMap, JointRole, MappedJoint};

/// A configuration error: which file, which field, what is wrong.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// (its cause is the source: printed after it by `{:#}`, not in the message too)
    #[error("{file}: cannot read")]
    Read {
        file: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A file that a key of another one names (`[arm] file`), which cannot be read: said
    /// with the key, since the path is the key's value resolved against the naming file.
    #[error("{file}: {key} = {value:?}: cannot read {path}")]
    ReadNamed {
        file: PathBuf,
        key: &'static str,
        value: PathBuf,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{file}: {message}")]
    Parse { file: PathBuf, message: String },
    #[error("{file}: {field}: {message}")]
    Invalid {
        file: PathBuf,
        field: String,
        message: String,
    },
}

impl ConfigError {
    /// This error, if it is that the file `file`'s `key` names as `value` cannot be read, as
    /// [`ConfigError::ReadNamed`].
    fn named_by(self, file: &Path, key: &'static str, value: &Path) -> Self {
        match self {
            ConfigError::Read { file: path, source } => ConfigError::ReadNamed {
                file: file.to_owned(),
                key,
                value: value.to_owned(),
                path,
                source,
            },
            e => e,
        }
    }
}

/// A validation failure before the file name is attached.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldError {
    pub field: String,
    pub message: String,
}

impl FieldError {
    pub fn new(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            message: message.into(),
        }
    }
    /// This error in `file`.
    pub fn in_file(self, file: &Path) -> ConfigError {
        ConfigError::Invalid {
            file: file.to_owned(),
            field: self.field,
            message: self.message,
        }
    }
}

impl std::fmt::Display for FieldError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.field, self.message)
    }
}

impl std::error::Error for FieldError {}

pub(crate) fn read_toml<T: for<'de> Deserialize<'de>>(file: &Path) -> Result<T, ConfigError> {
    let text = std::fs::read_to_string(file).map_err(|source| ConfigError::Read {
        file: file.to_owned(),
        source,
    })?;
    toml::from_str(&text).map_err(|e| ConfigError::Parse {
        file: file.to_owned(),
        message: e.to_string().trim_end().to_owned(),
    })
}

fn default_density() -> f64 {
    crate::model::SEA_WATER_DENSITY_KG_M3
}
fn default_true() -> bool {
    true
}

/// `[arm]`: which arm description to use.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmRef {
    /// Path of the arm description, relative to this config file (or absolute).
    pub file: PathBuf,
    /// A joint calibration to apply over it (`mavarm calibrate`'s output; see
    /// [`calibration`]), relative to this config file (or absolute).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<PathBuf>,
}

/// `[water]`: where the vehicle dives.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WaterConfig {
    /// 1025 for sea water, 1000 for fresh water.
    #[serde(default = "default_density")]
    pub density_kg_m3: f64,
}

impl Default for WaterConfig {
    fn default() -> Self {
        Self {
            density_kg_m3: default_density(),
        }
    }
}

/// `[model]`: which terms the controller's model includes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// Buoyancy, added mass and drag.
    #[serde(default = "default_true")]
    pub hydrodynamics: bool,
    #[serde(default = "default_true")]
    pub friction: bool,
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            hydrodynamics: true,
            friction: true,
        }
    }
}

fn default_stale_grace_s() -> f64 {
    0.25
}
fn default_resume_after_cycles() -> u32 {
    5
}
fn default_health_poll_s() -> f64 {
    1.0
}

/// `[supervisor]`: when the arm goes to its safe mode and when it comes back.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SupervisorConfig {
    /// Joints may go unrefreshed this long before the arm is put in its safe mode, s (shorter
    /// stale spells only skip the cycle's commands).
    #[serde(default = "default_stale_grace_s")]
    pub stale_grace_s: f64,
    /// Clean cycles in a row after a fault before the arm is controlled again.
    #[serde(default = "default_resume_after_cycles")]
    pub resume_after_cycles: u32,
    /// How often the devices' health (temperatures, hardware flags) is polled, s.
    #[serde(default = "default_health_poll_s")]
    pub health_poll_s: f64,
    /// A move, contact or teleoperation degrades to hold when more than this fraction of one
    /// second's deadlines were skipped (the cycle ran below (1 - this) of its rate), 0-1.
    #[serde(default = "default_overrun_hold_fraction")]
    pub overrun_hold_fraction: f64,
    /// A joint whose reply to this cycle's request is late is used at its previous sample when
    /// that is at most this old, s (0: only this cycle's replies). The default, 8 ms, lets a
    /// 200-400 Hz cycle ride over one late reply (network jitter) instead of skipping its
    /// commands; on a slower bus the previous sample is always older, so nothing changes.
    #[serde(default = "default_max_sample_age_s")]
    pub max_sample_age_s: f64,
}

fn default_max_sample_age_s() -> f64 {
    0.008
}

fn default_overrun_hold_fraction() -> f64 {
    0.5
}

impl Default for SupervisorConfig {
    fn default() -> Self {
        Self {
            stale_grace_s: default_stale_grace_s(),
            resume_after_cycles: default_resume_after_cycles(),
            health_poll_s: default_health_poll_s(),
            overrun_hold_fraction: default_overrun_hold_fraction(),
            max_sample_age_s: default_max_sample_age_s(),
        }
    }
}

impl SupervisorConfig {
    /// Range checks; the error names the field.
    pub fn validate(&self) -> Result<(), FieldError> {
        if !(self.stale_grace_s.is_finite() && (0.0..=10.0).contains(&self.stale_grace_s)) {
            return Err(FieldError::new(
                "supervisor.stale_grace_s",
                format!("must be in [0, 10], got {}", self.stale_grace_s),
            ));
        }
        if !(self.overrun_hold_fraction.is_finite()
            && (0.0..=1.0).contains(&self.overrun_hold_fraction))
        {
            return Err(FieldError::new(
                "supervisor.overrun_hold_fraction",
                format!("must be in [0, 1], got {}", self.overrun_hold_fraction),
            ));
        }
        if self.resume_after_cycles == 0 {
            return Err(FieldError::new(
                "supervisor.resume_after_cycles",
                "must be >= 1",
            ));
        }
        if !(self.health_poll_s.is_finite() && self.health_poll_s > 0.0) {
            return Err(FieldError::new(
                "supervisor.health_poll_s",
                format!("must be > 0, got {}", self.health_poll_s),
            ));
        }
        if !(self.max_sample_age_s.is_finite() && (0.0..=0.1).contains(&self.max_sample_age_s)) {
            return Err(FieldError::new(
                "supervisor.max_sample_age_s",
                format!("must be in [0, 0.1], got {}", self.max_sample_age_s),
            ));
        }
        Ok(())
    }
}

fn default_connections() -> Vec<Connection> {
    vec![Connection::Address("tcpout:127.0.0.1:5777".into())]
}
fn yes() -> bool {
    true
}

/// One entry of `[mavlink].connections`: an address, or a table with the address and its
/// signing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Connection {
    Address(String),
    Link(ConnectionConfig),
}

/// `{ address = "udpin:0.0.0.0:14551", signing_key_file = "/etc/mavarm/gcs.key", ... }`
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConnectionConfig {
    pub address: String,
    /// The MAVLink 2 signing key of this link (64 hex digits, or exactly 32 raw bytes);
    /// relative to the working directory. With a key, every frame sent is signed and every
    /// signed frame received is checked (bad signatures and replays are dropped).
    #[serde(default)]
    pub signing_key_file: Option<PathBuf>,
    /// Take unsigned (and MAVLink 1) frames on this link; `false` needs a key.
    #[serde(default = "yes")]
    pub accept_unsigned: bool,
    /// The link id in our signatures; by default the connection's index in the list.
    #[serde(default)]
    pub link_id: Option<u8>,
    /// Where the last signing timestamp is kept across restarts; by default the key file's
    /// path with `.timestamp` appended.
    #[serde(default)]
    pub signing_timestamp_file: Option<PathBuf>,
}

impl Connection {
    pub fn address(&self) -> &str {
        match self {
            Self::Address(a) => a,
            Self::Link(l) => &l.address,
        }
    }

    /// The signing options, if the entry is a table.
    pub fn link(&self) -> Option<&ConnectionConfig> {
        match self {
            Self::Address(_) => None,
            Self::Link(l) => Some(l),
        }
    }
}

impl From<&str> for Connection {
    fn from(a: &str) -> Self {
        Self::Address(a.to_owned())
    }
}

impl ConnectionConfig {
    /// The timestamp file: as given, or next to the key.
    pub fn timestamp_file(&self) -> Option<PathBuf> {
        self.signing_timestamp_file.clone().or_else(|| {
            self.signing_key_file.as_ref().map(|k| {
                let mut p = k.clone().into_os_string();
                p.push(".timestamp");
                PathBuf::from(p)
            })
        })
    }
}
fn default_system_id() -> u8 {
    1
}
fn default_component_id() -> u8 {
    25
}

/// `[mavlink]`: mavarm on the vehicle's MAVLink network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MavlinkConfig {
    /// Connections in the mavlink crate's syntax (`tcpout:host:port`, `udpout:`, `udpin:`,
    /// `tcpin:`, `serial:/dev/ttyUSB0:57600`); BlueOS's router answers on `tcpout:127.0.0.1:5777`. An entry is the address,
    /// or a table with the address and the link's signing ([`ConnectionConfig`]).
    #[serde(default = "default_connections")]
    pub connections: Vec<Connection>,
    /// Our system id: the vehicle's (ArduSub's default is 1).
    #[serde(default = "default_system_id")]
    pub system_id: u8,
    /// Our component id (25 = MAV_COMP_ID_USER1); give each arm on a vehicle its own.
    #[serde(default = "default_component_id")]
    pub component_id: u8,
    /// The system ids whose commands, setpoints, teleoperation and parameter sets are taken
    /// (a ground station is usually 255); empty: everyone's.
    #[serde(default)]
    pub allowed_system_ids: Vec<u8>,
    /// MAV_CMD_DO_SET_ACTUATOR: the action of param1, param2, ... (`jaws`: above 0.5 closes,
    /// below -0.5 opens; `stow`, `hold`: above 0.5); at most 6.
    #[serde(default)]
    pub actuators: Vec<OutputAction>,
    /// The autopilot's servo outputs (SERVO_OUTPUT_RAW) that drive arm actions, e.g. the
    /// channel ArduSub's gripper buttons move: `{ channel = 9, action = "jaws" }` (above
    /// 1700 µs: close, below 1300 µs: open; `stow` and `hold` act above 1700 µs).
    #[serde(default)]
    pub servo_outputs: Vec<ServoOutput>,
    /// The pilot (the sender of MANUAL_CONTROL) may always take control of the arm
    /// (MANIPULATOR_COMMAND_CONTROL), from whoever has it.
    #[serde(default = "default_true")]
    pub pilot_takes_control: bool,
}

/// One entry of `mavlink.servo_outputs`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServoOutput {
    /// 1-16, as SERVO_OUTPUT_RAW numbers them (ArduSub's SERVOn).
    pub channel: u8,
    pub action: OutputAction,
}

impl Default for MavlinkConfig {
    fn default() -> Self {
        Self {
            connections: default_connections(),
            system_id: default_system_id(),
            component_id: default_component_id(),
            allowed_system_ids: Vec::new(),
            actuators: Vec::new(),
            servo_outputs: Vec::new(),
            pilot_takes_control: true,
        }
    }
}

impl MavlinkConfig {
    pub fn validate(&self) -> Result<(), FieldError> {
        if self.connections.is_empty() {
            return Err(FieldError::new(
                "mavlink.connections",
                "at least one connection is needed",
            ));
        }
        if self.actuators.len() > 6 {
            return Err(FieldError::new(
                "mavlink.actuators",
                format!(
                    "DO_SET_ACTUATOR has 6 params, got {} actions",
                    self.actuators.len()
                ),
            ));
        }
        for (i, o) in self.servo_outputs.iter().enumerate() {
            if !(1..=16).contains(&o.channel) {
                return Err(FieldError::new(
                    format!("mavlink.servo_outputs[{i}].channel"),
                    format!(
                        "must be 1..=16 (SERVO_OUTPUT_RAW's servo1-16), got {}",
                        o.channel
                    ),
                ));
            }
        }
        for (i, conn) in self.connections.iter().enumerate() {
            let c = conn.address();
            if let Err(e) = connection::Address::parse(c) {
                return Err(FieldError::new(
                    format!("mavlink.connections[{i}]"),
                    e.to_string(),
                ));
            }
            let Some(l) = conn.link() else { continue };
            let field = |f: &str| format!("mavlink.connections[{i}].{f}");
            match &l.signing_key_file {
                Some(k) => {
                    if let Err(e) = connection::SigningKey::load(k) {
                        return Err(FieldError::new(field("signing_key_file"), e.to_string()));
                    }
                }
                None => {
                    if !l.accept_unsigned {
                        return Err(FieldError::new(
                            field("accept_unsigned"),
                            "refusing unsigned frames needs a signing_key_file",
                        ));
                    }
                    if l.link_id.is_some() || l.signing_timestamp_file.is_some() {
                        return Err(FieldError::new(
                            field("signing_key_file"),
                            "link_id and signing_timestamp_file need a signing_key_file",
                        ));
                    }
                }
            }
        }
        if let Some(k) = self.allowed_system_ids.iter().position(|s| *s == 0) {
            return Err(FieldError::new(
                format!("mavlink.allowed_system_ids[{k}]"),
                "0 is the broadcast address, not a system: 1..=255",
            ));
        }
        if self.system_id == 0 {
            return Err(FieldError::new("mavlink.system_id", "must be 1..=255"));
        }
        if self.component_id == 0 {
            return Err(FieldError::new("mavlink.component_id", "must be 1..=255"));
        }
        Ok(())
    }
}

/// `[runtime]`: the cycle and the flight recorder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RuntimeConfig {
    /// The control period, s; by default the bus's: the slowest of 200 Hz and what one cycle
    /// on this bus measurably costs (plus 15 %). A period shorter than that cost is not kept:
    /// the cycle runs at the bus's pace, with a warning.
    #[serde(default)]
    pub period_s: Option<f64>,
    /// Where the force-controlling laws take the contact force from: `auto` (the wrist sensor
    /// when the bus reads it with every cycle, i.e. BPL over UDP with `bus.force_torque`; else
    /// the momentum observer), `sensor`, `observer` or `residual` (current minus the model).
    #[serde(default)]
    pub force_source: ForceSourceChoice,
    /// The momentum observer's bandwidth, rad/s: one value for every joint, or one per arm
    /// joint from the base; none: 25 rad/s. Higher follows a contact faster and lets more
    /// velocity noise and model error through.
    #[serde(default)]
    pub observer_bandwidth_rad_s: Option<OneOrPerJoint>,
    /// The width of the smooth sign through which the momentum observer takes the model's
    /// Coulomb friction, rad/s; none: 0.01, the model's own (a wider sign misplaces the
    /// friction of the joints that move; the joints at rest are the stiction rule's).
    #[serde(default)]
    pub friction_velocity_rad_s: Option<f64>,
    /// The momentum observer's stiction rule on the joints whose breakaway torque the arm file
    /// gives (`friction_static_nm`): a stuck joint's external torque is kept within that band
    /// instead of its friction read as a force. Default on; off to compare.
    #[serde(default = "default_true")]
    pub stiction_rule: bool,
    /// How much later than it was read the sensorless estimate takes the measured torque, s
    /// (0-0.02), to line it up with the joints' momentum, which their velocity filter delays;
    /// none: 2.5 ms, plus the reply turnaround (2.5 ms) over UDP, where a reading is taken after
    /// the command sent with its request reached the arm. The `OBS_LAG_MS` parameter overrides
    /// it while running.
    #[serde(default)]
    pub torque_delay_s: Option<f64>,
    /// Where the flight recorder writes one .tlog per run (relative to the working
    /// directory); none: no recording.
    #[serde(default)]
    pub log_dir: Option<PathBuf>,
    /// Where the MAVLink parameters persist (JSON, written atomically on every change);
    /// none: in memory only, the defaults at every start.
    #[serde(default)]
    pub param_file: Option<PathBuf>,
    /// The stow posture, rad (or m), one per arm joint from the base outwards; none: stow is
    /// refused.
    #[serde(default)]
    pub stow_rad: Option<Vec<f64>>,
    /// SCHED_FIFO priority of the cycle's thread (1-99; 0: normal scheduling). Where the
    /// system does not permit it, the cycle runs at normal priority with one warning.
    #[serde(default = "default_realtime_priority")]
    pub realtime_priority: u8,
    /// Lock the process's memory (mlockall), so that no page fault lands in a cycle.
    #[serde(default = "default_true")]
    pub lock_memory: bool,
    /// The pilot's statement that the arm's base is still (a bench, a vehicle resting on the
    /// bottom): a surface pushed on is then taken as fixed to the base, and the tool's motion
    /// against it comes from the joints alone, so that the sensorless contact force is carried
    /// on through it while stuck joints hide it, with no vehicle velocity needed. The
    /// `BASE_STILL` parameter states it while running. Default false.
    #[serde(default)]
    pub base_still: bool,
}

fn default_realtime_priority() -> u8 {
    40
}

impl Default for RuntimeConfig {
    fn default() -> Self {
        Self {
            period_s: None,
            force_source: ForceSourceChoice::default(),
            observer_bandwidth_rad_s: None,
            friction_velocity_rad_s: None,
            stiction_rule: true,
            torque_delay_s: None,
            log_dir: None,
            param_file: None,
            stow_rad: None,
            realtime_priority: default_realtime_priority(),
            lock_memory: true,
            base_still: false,
        }
    }
}

/// A setting given once for every joint or once per joint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum OneOrPerJoint {
    One(f64),
    PerJoint(Vec<f64>),
}

impl OneOrPerJoint {
    /// The value of joint `k` (of `n`), if the list fits.
    pub fn get(&self, k: usize, n: usize) -> Option<f64> {
        match self {
            Self::One(v) => Some(*v),
            Self::PerJoint(v) if v.len() == n => v.get(k).copied(),
            Self::PerJoint(_) => None,
        }
    }
}

/// `runtime.force_source`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ForceSourceChoice {
    #[default]
    Auto,
    Sensor,
    Observer,
    Residual,
}

impl RuntimeConfig {
    pub fn validate(&self) -> Result<(), FieldError> {
        if let Some(p) = self.period_s {
            if !(p.is_finite() && (0.0005..=1.0).contains(&p)) {
                return Err(FieldError::new(
                    "runtime.period_s",
                    format!("must be in [0.0005, 1], got {p}"),
                ));
            }
        }
        if let Some(v) = self.friction_velocity_rad_s {
            if !(v.is_finite() && v > 0.0 && v <= 1.0) {
                return Err(FieldError::new(
                    "runtime.friction_velocity_rad_s",
                    format!("must be in (0, 1] rad/s, got {v}"),
                ));
            }
        }
        if let Some(v) = self.torque_delay_s {
            if !(v.is_finite() && (0.0..=0.02).contains(&v)) {
                return Err(FieldError::new(
                    "runtime.torque_delay_s",
                    format!("must be in [0, 0.02] s, got {v}"),
                ));
            }
        }
        let bw: &[f64] = match &self.observer_bandwidth_rad_s {
            Some(OneOrPerJoint::One(v)) => std::slice::from_ref(v),
            Some(OneOrPerJoint::PerJoint(v)) => v,
            None => &[],
        };
        if let Some(b) = bw
            .iter()
            .find(|b| !(b.is_finite() && **b > 0.0 && **b <= 1000.0))
        {
            return Err(FieldError::new(
                "runtime.observer_bandwidth_rad_s",
                format!("must be in (0, 1000] rad/s, got {b}"),
            ));
        }
        Ok(())
    }
}

/// The controller's configuration file as written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConfigFile {
    pub arm: ArmRef,
    #[serde(default)]
    pub water: WaterConfig,
    #[serde(default)]
    pub model: ModelConfig,
    #[serde(default)]
    pub supervisor: SupervisorConfig,
    #[serde(default)]
    pub mavlink: MavlinkConfig,
    #[serde(default)]
    pub runtime: RuntimeConfig,
    pub bus: BusConfig,
    /// The vehicle the arm is on: its keep-out volumes (`config/vehicles/*.toml`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vehicle: Option<vehicle::VehicleRef>,
    #[serde(default)]
    pub web: web::WebConfig,
}

/// The resolved configuration: the file plus the arm description it points to.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Config {
    pub file: PathBuf,
    pub water: WaterConfig,
    pub model: ModelConfig,
    pub supervisor: SupervisorConfig,
    pub mavlink: MavlinkConfig,
    pub runtime: RuntimeConfig,
    pub bus: BusConfig,
    pub web: web::WebConfig,
    pub arm_file: PathBuf,
    /// The joint calibration applied over the arm file (`[arm] calibration`), if any.
    pub calibration_file: Option<PathBuf>,
    /// The arm file with the calibration applied.
    pub arm: ArmFile,
    /// The bus's joints resolved against the arm's, once (see [`JointMap`]).
    pub joint_map: JointMap,
    /// The vehicle description (`[vehicle] file`) and its path, if any.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub vehicle_file: Option<PathBuf>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub vehicle: Option<vehicle::VehicleFile>,
}

impl Config {
    /// Read, resolve and validate `file`.
    pub fn load(file: &Path) -> Result<Self, ConfigError> {
        Self::load_calibrated(file, true)
    }

    /// [`Config::load`], with the arm's calibration applied or left out (`mavarm calibrate`
    /// identifies against the arm file as it is).
    pub fn load_calibrated(file: &Path, apply_calibration: bool) -> Result<Self, ConfigError> {
        let mut raw: ConfigFile = read_toml(file)?;
        if !apply_calibration {
            raw.arm.calibration = None;
        }
        let arm_file = if raw.arm.file.is_absolute() {
            raw.arm.file.clone()
        } else {
            file.parent()
                .unwrap_or_else(|| Path::new("."))
                .join(&raw.arm.file)
        };
        let arm =
            ArmFile::load(&arm_file).map_err(|e| e.named_by(file, "[arm] file", &raw.arm.file))?;
        let calibration_file = raw.arm.calibration.as_ref().map(|c| {
            if c.is_absolute() {
                c.clone()
            } else {
                file.parent().unwrap_or_else(|| Path::new(".")).join(c)
            }
        });
        let arm = match &calibration_file {
            Some(c) => {
                let named = raw.arm.calibration.as_deref().unwrap_or(c);
                let cal = CalibrationFile::load(c)
                    .map_err(|e| e.named_by(file, "[arm] calibration", named))?;
                arm.calibrated(&cal).map_err(|e| e.in_file(c))?
            }
            None => arm,
        };
        let water = raw.water;
        if !(water.density_kg_m3.is_finite() && (500.0..=2000.0).contains(&water.density_kg_m3)) {
            return Err(FieldError::new(
                "water.density_kg_m3",
                format!("must be in [500, 2000], got {}", water.density_kg_m3),
            )
            .in_file(file));
        }
        let bus = raw.bus;
        bus.validate().map_err(|e| e.in_file(file))?;
        raw.supervisor.validate().map_err(|e| e.in_file(file))?;
        raw.mavlink.validate().map_err(|e| e.in_file(file))?;
        raw.runtime.validate().map_err(|e| e.in_file(file))?;
        raw.web.validate().map_err(|e| e.in_file(file))?;
        let joint_map = JointMap::resolve(&arm, &bus, &arm_file).map_err(|e| e.in_file(file))?;
        if let Some(OneOrPerJoint::PerJoint(v)) = &raw.runtime.observer_bandwidth_rad_s {
            let n = joint_map.dof();
            if v.len() != n {
                return Err(FieldError::new(
                    "runtime.observer_bandwidth_rad_s",
                    format!(
                        "one value for every joint, or {n} (one per arm joint from the base), \
                         got {}",
                        v.len()
                    ),
                )
                .in_file(file));
            }
        }
        if let Some(stow) = &raw.runtime.stow_rad {
            let n = joint_map.dof();
            if stow.len() != n || stow.iter().any(|v| !v.is_finite()) {
                return Err(FieldError::new(
                    "runtime.stow_rad",
                    format!(
                        "must list {n} finite joint positions (the arm's joints from the base), \
                         got {}",
                        stow.len()
                    ),
                )
                .in_file(file));
            }
            for (k, v) in stow.iter().enumerate() {
                let l = joint_map.model_joint(k).limits;
                if l.has_position_limits && !(l.min_position..=l.max_position).contains(v) {
                    return Err(FieldError::new(
                        "runtime.stow_rad",
                        format!(
                            "joint {} ({}) at {} is outside its limits [{}, {}]",
                            k + 1,
                            joint_map.model_joint(k).name,
                            v,
                            l.min_position,
                            l.max_position
                        ),
                    )
                    .in_file(file));
                }
            }
        }
        let vehicle_file = raw.vehicle.as_ref().map(|v| {
            if v.file.is_absolute() {
                v.file.clone()
            } else {
                file.parent()
                    .unwrap_or_else(|| Path::new("."))
                    .join(&v.file)
            }
        });
        let vehicle = match (&vehicle_file, &raw.vehicle) {
            (Some(path), Some(r)) => Some(
                vehicle::VehicleFile::load(path)
                    .map_err(|e| e.named_by(file, "[vehicle] file", &r.file))?,
            ),
            _ => None,
        };
        Ok(Self {
            file: file.to_owned(),
            water,
            model: raw.model,
            supervisor: raw.supervisor,
            mavlink: raw.mavlink,
            runtime: raw.runtime,
            bus,
            web: raw.web,
            arm_file,
            calibration_file,
            arm,
            joint_map,
            vehicle_file,
            vehicle,
        })
    }
}

/// Resolve `--arm NAME|FILE`: a bare name is looked up as `config/arms/NAME.toml` under the
/// current directory, then next to the executable's project; anything with a `/` or a `.toml`
/// suffix is a path.
pub fn arm_path(name_or_file: &str) -> PathBuf {
    let p = Path::new(name_or_file);
    if name_or_file.contains('/') || name_or_file.ends_with(".toml") {
        return p.to_owned();
    }
    let rel = Path::new("config")
        .join("arms")
        .join(format!("{name_or_file}.toml"));
    if rel.exists() {
        return rel;
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_arm_file_that_cannot_be_read_is_told_with_the_key_that_named_it() {
        let dir = std::env::temp_dir().join(format!("mavarm-cfg-arm-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("a temporary directory");
        let text =
            std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("config/sitl.toml"))
                .expect("config/sitl.toml");
        let file = dir.join("mavarm.toml");
        let named = "arms/no-such-arm.toml";
        let text = text.replace("file = \"arms/bravo7.toml\"", &format!("file = {named:?}"));
        std::fs::write(&file, text).expect("the config file");
        let err = Config::load(&file).expect_err("the arm file is missing");
        let _ = std::fs::remove_dir_all(&dir);
        let msg = err.to_string();
        let want = format!(
            "{}: [arm] file = {named:?}: cannot read {}",
            file.display(),
            dir.join(named).display()
        );
        assert_eq!(msg, want);
        assert!(matches!(err, ConfigError::ReadNamed { .. }), "{err:?}");
    }

    fn mavlink(toml_text: &str) -> Result<MavlinkConfig, String> {
        let m: MavlinkConfig = toml::from_str(toml_text).map_err(|e| e.to_string())?;
        m.validate().map_err(|e| e.to_string())?;
        Ok(m)
    }

    #[test]
    fn connections_are_addresses_or_tables_with_their_signing() {
        let dir = std::env::temp_dir().join(format!("mavarm-cfg-sign-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let key = dir.join("gcs.key");
        std::fs::write(&key, [7u8; 32]).unwrap();
        let m = mavlink(&format!(
            "connections = [\"tcpout:127.0.0.1:5777\", {{ address = \"udpin:0.0.0.0:14551\", \
             signing_key_file = {key:?}, accept_unsigned = false }}]\n\
             allowed_system_ids = [255, 254]\n"
        ))
        .unwrap();
        assert_eq!(m.connections[0], Connection::from("tcpout:127.0.0.1:5777"));
        assert_eq!(m.connections[1].address(), "udpin:0.0.0.0:14551");
        let l = m.connections[1].link().unwrap();
        assert!(!l.accept_unsigned);
        assert_eq!(l.link_id, None);
        let mut want = key.clone().into_os_string();
        want.push(".timestamp");
        assert_eq!(l.timestamp_file(), Some(PathBuf::from(want)));
        assert_eq!(m.allowed_system_ids, vec![255, 254]);
        let m = mavlink(
            "actuators = [\"jaws\", \"stow\"]\nservo_outputs = [{ channel = 9, action = \"jaws\" }]",
        )
        .unwrap();
        use OutputAction as A;
        assert_eq!(m.actuators, vec![A::Jaws, A::Stow]);
        assert_eq!(
            m.servo_outputs,
            vec![ServoOutput {
                channel: 9,
                action: A::Jaws
            }]
        );

        // a table without signing options is just an address
        let m = mavlink("connections = [{ address = \"udpin:0.0.0.0:1\" }]").unwrap();
        assert!(m.connections[0].link().unwrap().accept_unsigned);

        for (text, field) in [
            (
                "connections = [{ address = \"udpin:0.0.0.0:1\", accept_unsigned = false }]"
                    .to_owned(),
                "mavlink.connections[0].accept_unsigned",
            ),
            (
                "connections = [{ address = \"udpin:0.0.0.0:1\", signing_key_file = \"/nonexistent/k\" }]"
                    .to_owned(),
                "mavlink.connections[0].signing_key_file",
            ),
            (
                format!(
                    "connections = [\"udpin:0.0.0.0:1\", {{ address = \"udpin:0.0.0.0:2\", \
                     signing_key_file = {:?} }}]",
                    dir.join("bad.key")
                ),
                "mavlink.connections[1].signing_key_file",
            ),
            (
                "allowed_system_ids = [255, 0]".to_owned(),
                "mavlink.allowed_system_ids[1]",
            ),
            (
                "servo_outputs = [{ channel = 17, action = \"jaws\" }]".to_owned(),
                "mavlink.servo_outputs[0].channel",
            ),
            (
                "actuators = [\"jaws\", \"jaws\", \"jaws\", \"jaws\", \"jaws\", \"jaws\", \"hold\"]"
                    .to_owned(),
                "mavlink.actuators",
            ),
            (
                "connections = [\"udpbcast:1.2.3.4:5\"]".to_owned(),
                "mavlink.connections[0]",
            ),
        ] {
            std::fs::write(dir.join("bad.key"), b"not a key").unwrap();
            let e = mavlink(&text).unwrap_err();
            assert!(e.contains(field), "{text}: {e}");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
