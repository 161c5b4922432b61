//! The BPL protocol core both transports share: what the devices last said (the joint and
//! health caches, the F/T sensor's wrench), how a received packet lands in them
//! ([`Core::absorb`]), how they become an [`ArmState`] ([`Core::fill_state`]), and the command,
//! mode and request packets that go out. [`super::driver`] (serial) and [`super::udp`] carry
//! the bytes and decide when to wait; nothing here does I/O.

use std::time::{Duration, Instant};

use super::codec::{self, Decoder, Mode, Packet, PacketId, MAX_WIRE};
use crate::arm::{
    ArmHealth, ArmMode, ArmState, BusConfig, BusError, BusJoint, BusStats, CommandKinds,
    DeviceHealth, JointCommand, JointState, RttRing, TorqueInterface, Wrench, MAX_JOINTS,
};

/// The router of Bravo arms, which also carries the optional force/torque sensor.
pub const FT_DEVICE: u8 = 0x0D;
/// What one poll asks of each joint.
pub const POLL_IDS: [PacketId; 3] = [PacketId::POSITION, PacketId::VELOCITY, PacketId::CURRENT];

/// The pause between a loss and the first reopen attempt (then doubled per failure).
pub(super) const FIRST_BACKOFF: Duration = Duration::from_millis(50);
/// After this many unanswered asks, the F/T sensor is asked only every `FT_RETRY_EVERY` calls.
const FT_MISSES_BEFORE_BACKOFF: u32 = 3;
const FT_RETRY_EVERY: u32 = 20;
const TX_CAP: usize = 4 * MAX_JOINTS * MAX_WIRE;

/// The quantities a joint reports, as bits of [`JointCache::fresh`].
pub(super) const POS: u8 = 1;
pub(super) const VEL: u8 = 2;
pub(super) const CUR: u8 = 4;
pub(super) const ALL: u8 = POS | VEL | CUR;

/// The last values received from one joint, in protocol units.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct JointCache {
    pub(super) position: f32,
    pub(super) velocity: f32,
    pub(super) current_ma: f32,
    /// Quantities received since the last `read_state` (POS | VEL | CUR).
    pub(super) fresh: u8,
    /// Quantities ever received.
    pub(super) ever: u8,
    pub(super) stamp: Option<Instant>,
}

#[derive(Debug, Clone, Copy, Default)]
pub(super) struct HealthCache {
    pub(super) temperature_c: Option<f64>,
    pub(super) voltage_v: Option<f64>,
    pub(super) flags: u32,
}

/// Per bus joint: put in torque mode (MODE 0x30) since its last mode change.
pub(super) type TorqueArmed = [bool; MAX_JOINTS];

/// Fixed transmit buffer for one burst of packets (a serial write, a datagram).
pub(super) struct Tx {
    buf: [u8; TX_CAP],
    pub(super) len: usize,
    pub(super) frames: u64,
}

impl Tx {
    pub(super) fn new() -> Self {
        Self {
            buf: [0; TX_CAP],
            len: 0,
            frames: 0,
        }
    }
    pub(super) fn push(
        &mut self,
        f: impl FnOnce(&mut [u8]) -> Result<usize, codec::EncodeError>,
    ) -> Result<(), BusError> {
        let n = f(&mut self.buf[self.len..])
            .map_err(|e| BusError::Config(format!("cannot encode a BPL packet: {e}")))?;
        self.len += n;
        self.frames += 1;
        Ok(())
    }
    pub(super) fn bytes(&self) -> &[u8] {
        &self.buf[..self.len]
    }
}

/// No joint on the broadcast id (which every device answers).
pub(super) fn check_joint_ids(cfg: &BusConfig) -> Result<(), BusError> {
    match cfg.joints.iter().find(|j| j.device_id == codec::BROADCAST) {
        Some(j) => Err(BusError::Config(format!(
            "bus.joints: joint {} uses the broadcast id {:#04x}",
            j.name,
            codec::BROADCAST
        ))),
        None => Ok(()),
    }
}

/// The protocol state of one BPL arm, whatever carries its bytes.
pub(super) struct Core {
    pub(super) cfg: BusConfig,
    pub(super) decoder: Decoder,
    pub(super) joints: [JointCache; MAX_JOINTS],
    pub(super) health: [HealthCache; MAX_JOINTS],
    /// The F/T sensor's latest reading.
    pub(super) wrench: Option<Wrench>,
    ft_misses: u32,
    ft_calls: u32,
    pub(super) stats: BusStats,
    pub(super) rtt: RttRing,
    /// The mode last set (None: not set since open; commands are refused until Enabled).
    pub(super) mode: Option<ArmMode>,
    /// Joints put in torque mode (MODE 0x30) since their last mode change.
    pub(super) torque_armed: TorqueArmed,
}

impl Core {
    pub(super) fn new(cfg: &BusConfig) -> Self {
        Self {
            cfg: cfg.clone(),
            decoder: Decoder::new(),
            joints: [JointCache::default(); MAX_JOINTS],
            health: [HealthCache::default(); MAX_JOINTS],
            wrench: None,
            ft_misses: 0,
            ft_calls: 0,
            stats: BusStats::default(),
            rtt: RttRing::new(),
            mode: None,
            torque_armed: [false; MAX_JOINTS],
        }
    }

    /// The configured joints.
    pub(super) fn n(&self) -> usize {
        self.cfg.joints.len()
    }

    /// `read_timeout_s`.
    pub(super) fn timeout(&self) -> Duration {
        Duration::from_secs_f64(self.cfg.read_timeout_s)
    }

    pub(super) fn joint_index(&self, device_id: u8) -> Option<usize> {
        self.cfg
            .joints
            .iter()
            .position(|j| j.device_id == device_id)
    }

    /// Take in one good packet received at `now`: the joint and health caches and the F/T
    /// sensor's wrench. Returns the joint it came from, for what a transport keeps itself.
    pub(super) fn absorb(&mut self, p: &Packet, now: Instant) -> Option<usize> {
        self.stats.frames_received += 1;
        let joint = self.joint_index(p.device_id);
        match (p.packet_id, joint, p.f32()) {
            (PacketId::POSITION, Some(i), Some(v)) => self.joint_value(i, POS, v, now),
            (PacketId::VELOCITY, Some(i), Some(v)) => self.joint_value(i, VEL, v, now),
            (PacketId::CURRENT, Some(i), Some(v)) => self.joint_value(i, CUR, v, now),
            (PacketId::TEMPERATURE, Some(i), _) => {
                self.health[i].temperature_c = parse_temperature(p.data())
            }
            (PacketId::VOLTAGE, Some(i), Some(v)) => self.health[i].voltage_v = Some(v as f64),
            (PacketId::HARDWARE_STATUS_FLAGS, Some(i), _) => {
                if let Some(f) = codec::parse_status_flags(p.data()) {
                    self.health[i].flags = f;
                }
            }
            (PacketId::FORCE_TORQUE, _, _) if p.device_id == FT_DEVICE => {
                if let Some(ft) = codec::parse_force_torque(p.data()) {
                    self.wrench = Some(Wrench {
                        force_n: [ft[0] as f64, ft[1] as f64, ft[2] as f64],
                        torque_nm: [ft[3] as f64, ft[4] as f64, ft[5] as f64],
                        stamp: Some(now),
                    });
                }
            }
            _ => {}
        }
        joint
    }

    fn joint_value(&mut self, i: usize, bit: u8, v: f32, now: Instant) {
        let c = &mut self.joints[i];
        match bit {
            POS => c.position = v,
            VEL => c.velocity = v,
            _ => c.current_ma = v,
        }
        c.fresh |= bit;
        c.ever |= bit;
        c.stamp = Some(now);
    }

    /// Every joint reported all its quantities since the last read.
    pub(super) fn all_fresh(&self) -> bool {
        self.joints[..self.n()].iter().all(|c| c.fresh == ALL)
    }

    /// Joints that did not report all their quantities since the last read.
    pub(super) fn stale_joints(&self) -> usize {
        self.joints[..self.n()]
            .iter()
            .filter(|c| c.fresh != ALL)
            .count()
    }

    /// When every joint is fresh, its round trip from `sent` to the last joint's reply.
    pub(super) fn note_rtt_if_fresh(&mut self, sent: Instant) {
        if !self.all_fresh() {
            return;
        }
        let last = self.joints[..self.n()].iter().filter_map(|c| c.stamp).max();
        if let Some(t) = last {
            self.rtt
                .push(t.saturating_duration_since(sent).as_secs_f64());
        }
    }

    /// The caches in SI and the joint mapping, into `out`; every joint counts as not fresh
    /// again from here.
    pub(super) fn fill_state(&mut self, out: &mut ArmState) {
        let n = self.n();
        out.n = n;
        for (i, j) in self.cfg.joints.iter().enumerate() {
            let c = &mut self.joints[i];
            out.joints[i] = if c.ever == 0 {
                JointState::default()
            } else {
                JointState {
                    position: j.position_from_device(codec::motion_to_si(c.position, j.linear)),
                    velocity: j.rate_from_device(codec::motion_to_si(c.velocity, j.linear)),
                    current_a: j.current_from_device(codec::current_to_si(c.current_ma)),
                    stamp: c.stamp,
                    stale: c.fresh != ALL,
                }
            };
            c.fresh = 0;
        }
        for s in &mut out.joints[n..] {
            *s = JointState::default();
        }
    }

    /// Whether `commands` may be written: no more than the joints, and none but
    /// [`JointCommand::None`] unless the arm is enabled. Returns whether any is not `None`.
    pub(super) fn check_write(&self, commands: &[JointCommand]) -> Result<bool, BusError> {
        if commands.len() > self.n() {
            return Err(BusError::Config(format!(
                "{} commands for {} joints",
                commands.len(),
                self.n()
            )));
        }
        let Some(i) = commands
            .iter()
            .position(|c| !matches!(c, JointCommand::None))
        else {
            return Ok(false);
        };
        if self.mode != Some(ArmMode::Enabled) {
            return Err(BusError::Unsupported {
                joint: self.cfg.joints[i].name.clone(),
                what: format!(
                    "commands while the arm is in {:?} mode (set_mode(Enabled) first)",
                    self.mode
                ),
            });
        }
        Ok(true)
    }

    /// MODE `m` to every joint.
    pub(super) fn push_modes(&self, m: Mode, tx: &mut Tx) -> Result<(), BusError> {
        for j in &self.cfg.joints {
            let d = j.device_id;
            tx.push(|o| codec::encode_mode(d, m, o))?;
        }
        Ok(())
    }

    /// Whether this health poll asks the F/T sensor too (it is not a joint; found by asking,
    /// then asked less often after repeated silence).
    pub(super) fn ft_due(&mut self) -> bool {
        self.ft_calls = self.ft_calls.wrapping_add(1);
        self.joint_index(FT_DEVICE).is_none()
            && (self.ft_misses < FT_MISSES_BEFORE_BACKOFF || self.ft_calls % FT_RETRY_EVERY == 0)
    }

    /// Whether the F/T sensor answered the last ask.
    pub(super) fn ft_answered(&mut self, answered: bool) {
        if answered {
            self.ft_misses = 0;
        } else {
            self.ft_misses = self.ft_misses.saturating_add(1);
        }
    }

    /// The devices' health as last heard, and the F/T sensor's latest reading.
    pub(super) fn health(&self) -> ArmHealth {
        let devices = self
            .cfg
            .joints
            .iter()
            .zip(&self.health)
            .map(|(j, h)| DeviceHealth {
                device_id: j.device_id,
                temperature_c: h.temperature_c,
                supply_voltage_v: h.voltage_v,
                hardware_flags: h.flags,
            })
            .collect();
        ArmHealth {
            devices,
            force_torque: self.wrench,
        }
    }

    pub(super) fn command_kinds(&self) -> CommandKinds {
        bpl_command_kinds(&self.cfg)
    }

    /// The counters, with the decoder's errors, `reconnects` and the round-trip times.
    pub(super) fn stats(&self, reconnects: u64) -> BusStats {
        self.stats.with(
            self.decoder.crc_errors(),
            self.decoder.framing_errors(),
            reconnects,
            &self.rtt,
        )
    }
}

/// One joint's command packet in protocol units; a non-finite set-point is refused.
pub(super) fn command_packet(j: &BusJoint, cmd: JointCommand, tx: &mut Tx) -> Result<(), BusError> {
    let d = j.device_id;
    let bad = |v: f64| -> Result<(), BusError> {
        if v.is_finite() {
            Ok(())
        } else {
            Err(BusError::Config(format!(
                "joint {}: non-finite set-point {v}",
                j.name
            )))
        }
    };
    match cmd {
        JointCommand::None => Ok(()),
        JointCommand::Current(a) => {
            bad(a)?;
            let ma = codec::current_from_si(j.current_to_device(a));
            tx.push(|o| codec::encode_f32(d, PacketId::CURRENT, ma, o))
        }
        JointCommand::Torque(t) => {
            bad(t)?;
            let nm = j.torque_to_device(t) as f32;
            tx.push(|o| codec::encode_f32(d, PacketId::TORQUE, nm, o))
        }
        JointCommand::Velocity(v) => {
            bad(v)?;
            let p = codec::motion_from_si(j.rate_to_device(v), j.linear);
            tx.push(|o| codec::encode_f32(d, PacketId::VELOCITY, p, o))
        }
        JointCommand::Position(x) => {
            bad(x)?;
            let p = codec::motion_from_si(j.position_to_device(x), j.linear);
            tx.push(|o| codec::encode_f32(d, PacketId::POSITION, p, o))
        }
    }
}

/// The device mode for an arm mode.
pub(super) fn protocol_mode(mode: ArmMode) -> Mode {
    match mode {
        // Enabled: hold still until the first command switches the control mode.
        ArmMode::Enabled | ArmMode::Hold => Mode::PositionHold,
        ArmMode::Disabled => Mode::Disable,
        ArmMode::Passive => Mode::Passive,
    }
}

/// One write's command packets, in bus order, into `tx`. Refuses (before pushing anything) a
/// torque command without the torque interface or to the jaws. In torque mode a joint's
/// TORQUE is preceded by MODE 0x30 unless `armed` says it is in torque mode already; any other
/// command takes it out. `armed` is updated as the devices will be once `tx` is sent: commit
/// it only then.
pub(super) fn push_commands(
    cfg: &BusConfig,
    commands: &[JointCommand],
    armed: &mut TorqueArmed,
    tx: &mut Tx,
) -> Result<(), BusError> {
    for (j, c) in cfg.joints.iter().zip(commands) {
        if let JointCommand::Torque(t) = c {
            if cfg.torque_interface != TorqueInterface::Torque {
                return Err(BusError::Unsupported {
                    joint: j.name.clone(),
                    what: format!(
                        "a torque command ({t} N·m) with bus.torque_interface = \"current\" \
                         (torque mode needs \"torque\", and an arm file that declares it)"
                    ),
                });
            }
            if j.linear {
                return Err(BusError::Unsupported {
                    joint: j.name.clone(),
                    what: "a torque command to the jaws (a linear axis)".into(),
                });
            }
        }
    }
    for (i, (j, c)) in cfg.joints.iter().zip(commands).enumerate() {
        match c {
            JointCommand::None => {}
            JointCommand::Torque(_) => {
                if !armed[i] {
                    let d = j.device_id;
                    tx.push(|o| codec::encode_mode(d, Mode::Torque, o))?;
                    armed[i] = true;
                }
            }
            _ => armed[i] = false,
        }
        command_packet(j, *c, tx)?;
    }
    Ok(())
}

/// What a BPL bus commands: everything, and torque where configured.
pub(super) fn bpl_command_kinds(cfg: &BusConfig) -> CommandKinds {
    CommandKinds {
        torque: cfg.torque_interface == TorqueInterface::Torque,
        ..CommandKinds::ALL
    }
}

pub(super) fn parse_temperature(data: &[u8]) -> Option<f64> {
    match data {
        [c] => Some(*c as f64),
        _ => codec::parse_f32(data).map(|v| v as f64),
    }
}

/// A number reply (serial, model) as text.
pub(super) fn number_string(p: Option<Packet>) -> Option<String> {
    p.and_then(|p| codec::parse_number(p.data()))
        .map(|n| n.to_string())
}

/// A SOFTWARE_VERSION reply as `a.b.c`.
pub(super) fn version_string(p: Option<Packet>) -> Option<String> {
    p.and_then(|p| codec::parse_software_version(p.data()))
        .map(|[a, b, c]| format!("{a}.{b}.{c}"))
}

#[cfg(test)]
mod tests;
