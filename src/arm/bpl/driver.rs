//! [`BplBus`]: the [`ArmBus`] of a Reach arm on a serial line (tokio-serial).
//!
//! Reads are pipelined at wire speed. One REQUEST per device asks for position, velocity and
//! current at once (the device answers one packet per id). In full duplex (RS-232) every
//! device's request goes on the wire in one write before any reply is read; in half duplex
//! (RS-485) one device is asked and answered at a time, and the broadcast id is never used
//! for reads. With `stream_rate_hz > 0` the devices stream those packets themselves
//! (HEARTBEAT_SET / HEARTBEAT_FREQUENCY) and `read_state` only collects what arrived.
//!
//! Every wait is bounded: a round of requests waits at most `read_timeout_s` plus the wire
//! time of the bytes it sends and expects. Joints not refreshed are marked stale and counted
//! as timeouts (per device). A disconnect (EOF, a failed read or write, the device file gone)
//! gives [`BusError::Disconnected`]; later calls reopen the port with exponential back-off
//! (50 ms after the loss, the pause doubling per failed attempt up to
//! `reconnect_backoff_max_s`; the policy both drivers share, in `arm::reconnect`).
//!
//! The driver converts protocol units (mm, mm/s, mA) to SI through [`codec`] and applies the
//! joint mapping of [`BusJoint`]; nothing above it sees protocol units.
//!
//! Torque mode (`torque_interface = "torque"`, Bravo MKII): a [`JointCommand::Torque`] goes out
//! as TORQUE (0x0B, f32 N·m at the device). Enabling puts the devices in position hold, as in
//! current mode; a joint's first TORQUE after that (or after any other mode change: another
//! kind of command, the safe mode, a reconnect) is preceded, in the same write, by MODE 0x30
//! to that joint, so no device sits in torque mode without a set-point. Without the torque
//! interface a torque command is refused ([`BusError::Unsupported`]), never sent.

use std::time::{Duration, Instant};

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio_serial::SerialStream;

use super::codec::{self, Decoder, Mode, Packet, PacketId, MAX_WIRE};
use crate::arm::reconnect::{write_unawaited, Reconnect};
use crate::arm::{
    ArmBus, ArmHealth, ArmMode, ArmState, BusConfig, BusError, BusJoint, BusStats, CommandKinds,
    DeviceHealth, DeviceInfo, JointCommand, JointState, Protocol, RttRing, TorqueInterface, Wrench,
    MAX_JOINTS,
};

/// The router of Bravo arms, which also carries the optional force/torque sensor.
pub const FT_DEVICE: u8 = 0x0D;
/// What one poll asks of each joint.
pub const POLL_IDS: [PacketId; 3] = [PacketId::POSITION, PacketId::VELOCITY, PacketId::CURRENT];

const MAX_WANTED: usize = 4 * MAX_JOINTS + 1;
const TX_CAP: usize = 4 * MAX_JOINTS * MAX_WIRE;
/// Wire bytes of a reply carrying one f32 (raw 8 bytes, COBS 9, delimiter 1).
const F32_REPLY_WIRE: usize = 10;
/// The pause between a disconnect and the first reopen attempt (then doubled per failure).
const FIRST_BACKOFF: Duration = Duration::from_millis(50);
/// After this many unanswered asks, the F/T sensor is asked only every `FT_RETRY_EVERY` calls.
const FT_MISSES_BEFORE_BACKOFF: u32 = 3;
const FT_RETRY_EVERY: u32 = 20;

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

/// The devices' health as last heard, and the F/T sensor's latest reading.
pub(super) fn health_of(
    cfg: &BusConfig,
    health: &[HealthCache; MAX_JOINTS],
    wrench: Option<Wrench>,
) -> ArmHealth {
    let devices = cfg
        .joints
        .iter()
        .zip(health)
        .map(|(j, h)| DeviceHealth {
            device_id: j.device_id,
            temperature_c: h.temperature_c,
            supply_voltage_v: h.voltage_v,
            hardware_flags: h.flags,
        })
        .collect();
    ArmHealth {
        devices,
        force_torque: wrench,
    }
}

/// One packet a round of requests waits for.
#[derive(Debug, Clone, Copy)]
struct Wanted {
    device_id: u8,
    packet_id: PacketId,
    got: Option<(Packet, Instant)>,
}

/// Reach Alpha/Bravo on one serial port.
pub struct BplBus {
    cfg: BusConfig,
    link: Reconnect<SerialStream>,
    decoder: Decoder,
    joints: [JointCache; MAX_JOINTS],
    health: [HealthCache; MAX_JOINTS],
    wrench: Option<Wrench>,
    ft_misses: u32,
    ft_calls: u32,
    wanted: [Option<Wanted>; MAX_WANTED],
    n_wanted: usize,
    stats: BusStats,
    rtt: RttRing,
    /// The mode last set (None: not set since open; commands are refused until Enabled).
    mode: Option<ArmMode>,
    /// Joints put in torque mode (MODE 0x30) since their last mode change.
    torque_armed: TorqueArmed,
    stream_hz: u8,
    streaming: bool,
}

/// Fixed transmit buffer for one burst of packets.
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

impl BplBus {
    /// Open the port. With streaming configured, the devices are told to stream position,
    /// velocity and current. Opening never moves the arm.
    pub async fn open(cfg: &BusConfig) -> Result<Self, BusError> {
        cfg.validate()
            .map_err(|e| BusError::Config(e.to_string()))?;
        if cfg.transport != crate::arm::Transport::Serial {
            return Err(BusError::Config(
                "bus.transport: the serial BPL driver was given a UDP bus".into(),
            ));
        }
        if cfg.protocol != Protocol::Bpl {
            return Err(BusError::Config(format!(
                "bus.protocol: {:?} given to the BPL driver",
                cfg.protocol
            )));
        }
        if let Some(j) = cfg.joints.iter().find(|j| j.device_id == codec::BROADCAST) {
            return Err(BusError::Config(format!(
                "bus.joints: joint {} uses the broadcast id {:#04x}",
                j.name,
                codec::BROADCAST
            )));
        }
        let mut bus = Self {
            cfg: cfg.clone(),
            link: Reconnect::open(cfg, "BPL", FIRST_BACKOFF)?,
            decoder: Decoder::new(),
            joints: [JointCache::default(); MAX_JOINTS],
            health: [HealthCache::default(); MAX_JOINTS],
            wrench: None,
            ft_misses: 0,
            ft_calls: 0,
            wanted: [None; MAX_WANTED],
            n_wanted: 0,
            stats: BusStats::default(),
            rtt: RttRing::new(),
            mode: None,
            torque_armed: [false; MAX_JOINTS],
            stream_hz: cfg.stream_rate_hz.round() as u8,
            streaming: false,
        };
        if bus.stream_hz > 0 {
            bus.start_streaming().await?;
        }
        Ok(bus)
    }

    /// The configuration this bus was opened with.
    pub fn config(&self) -> &BusConfig {
        &self.cfg
    }

    /// True while the port is open (false between a disconnect and a successful reopen).
    pub fn is_connected(&self) -> bool {
        self.link.is_open()
    }

    /// True while the devices were told to stream.
    pub fn is_streaming(&self) -> bool {
        self.streaming
    }

    fn n(&self) -> usize {
        self.cfg.joints.len()
    }

    fn timeout(&self) -> Duration {
        Duration::from_secs_f64(self.cfg.read_timeout_s)
    }

    fn wire(&self, bytes: usize) -> Duration {
        Duration::from_secs_f64(codec::wire_time_s(bytes, self.cfg.baud))
    }

    fn joint_index(&self, device_id: u8) -> Option<usize> {
        self.cfg
            .joints
            .iter()
            .position(|j| j.device_id == device_id)
    }

    /// The port went away: drop it and schedule a reopen.
    fn lost(&mut self, reason: String) -> BusError {
        self.streaming = false;
        self.torque_armed = [false; MAX_JOINTS];
        self.decoder.clear();
        self.link.lose(Instant::now(), reason)
    }

    /// Reopen a lost port if its back-off has run out; streams are asked for again.
    async fn ensure_open(&mut self) -> Result<(), BusError> {
        if self.link.reopen_if_due(&self.cfg)? {
            self.decoder.clear();
            self.torque_armed = [false; MAX_JOINTS];
            if self.stream_hz > 0 && self.mode != Some(ArmMode::Disabled) {
                self.start_streaming().await?;
            }
        }
        Ok(())
    }

    async fn send(&mut self, tx: &Tx) -> Result<(), BusError> {
        if tx.len == 0 {
            return Ok(());
        }
        let bound = self.timeout() + self.wire(tx.len) * 2;
        let Some(port) = self.link.port() else {
            return Err(self.lost("port not open".into()));
        };
        match tokio::time::timeout(bound, AsyncWriteExt::write_all(port, tx.bytes())).await {
            Ok(Ok(())) => {
                self.stats.frames_sent += tx.frames;
                Ok(())
            }
            Ok(Err(e)) => Err(self.lost(format!("write: {e}"))),
            Err(_) => {
                self.stats.timeouts += 1;
                Err(BusError::Io {
                    port: self.cfg.port.clone(),
                    source: std::io::Error::new(
                        std::io::ErrorKind::TimedOut,
                        format!("write of {} bytes did not finish within {bound:?}", tx.len),
                    ),
                })
            }
        }
    }

    /// Feed received bytes through the decoder.
    fn ingest(&mut self, bytes: &[u8], now: Instant) {
        let mut rest = bytes;
        while let Some(p) = self.decoder.next_packet(&mut rest) {
            self.absorb(&p, now);
        }
    }

    /// Take in one good packet: caches, then the wanted table.
    fn absorb(&mut self, p: &Packet, now: Instant) {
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
        for w in self.wanted[..self.n_wanted].iter_mut().flatten() {
            if w.got.is_none() && w.device_id == p.device_id && w.packet_id == p.packet_id {
                w.got = Some((*p, now));
                break;
            }
        }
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

    fn set_wanted(&mut self, items: impl IntoIterator<Item = (u8, PacketId)>) {
        self.n_wanted = 0;
        for (device_id, packet_id) in items {
            if self.n_wanted < MAX_WANTED {
                self.wanted[self.n_wanted] = Some(Wanted {
                    device_id,
                    packet_id,
                    got: None,
                });
                self.n_wanted += 1;
            }
        }
    }

    fn device_done(&self, device_id: u8) -> bool {
        self.wanted[..self.n_wanted]
            .iter()
            .flatten()
            .filter(|w| w.device_id == device_id)
            .all(|w| w.got.is_some())
    }

    fn all_done(&self) -> bool {
        self.wanted[..self.n_wanted]
            .iter()
            .flatten()
            .all(|w| w.got.is_some())
    }

    fn got(&self, device_id: u8, packet_id: PacketId) -> Option<Packet> {
        self.wanted[..self.n_wanted]
            .iter()
            .flatten()
            .find(|w| w.device_id == device_id && w.packet_id == packet_id)
            .and_then(|w| w.got.map(|(p, _)| p))
    }

    /// Read until `done` (the whole table, or one device of it) or the deadline.
    async fn recv_until(&mut self, deadline: Instant, device: Option<u8>) -> Result<(), BusError> {
        let mut buf = [0u8; 512];
        loop {
            let done = match device {
                Some(d) => self.device_done(d),
                None => self.all_done(),
            };
            if done {
                return Ok(());
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(());
            }
            let Some(port) = self.link.port() else {
                return Err(self.lost("port not open".into()));
            };
            match tokio::time::timeout(deadline - now, port.read(&mut buf)).await {
                Err(_elapsed) => return Ok(()),
                Ok(Ok(0)) => return Err(self.lost("end of file on read".into())),
                Ok(Ok(n)) => self.ingest(&buf[..n], Instant::now()),
                Ok(Err(e)) => return Err(self.lost(format!("read: {e}"))),
            }
        }
    }

    /// Take whatever already arrived, without waiting.
    fn drain(&mut self) -> Result<(), BusError> {
        let mut buf = [0u8; 512];
        loop {
            let Some(port) = self.link.port() else {
                return Err(self.lost("port not open".into()));
            };
            match port.try_read(&mut buf) {
                Ok(0) => return Err(self.lost("end of file on read".into())),
                Ok(n) => self.ingest(&buf[..n], Instant::now()),
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return Ok(()),
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(self.lost(format!("read: {e}"))),
            }
        }
    }

    /// Estimated reply wire bytes of one requested id.
    fn reply_wire(id: PacketId) -> usize {
        match id {
            PacketId::FORCE_TORQUE | PacketId::KM_END_POS | PacketId::KM_END_VEL => 30,
            PacketId::HEARTBEAT_SET => 16,
            _ => F32_REPLY_WIRE,
        }
    }

    /// One round: each `(device, ids)` is sent a REQUEST; replies land in the wanted table
    /// and the caches. Full duplex sends every request in one write; half duplex asks one
    /// device at a time. Returns the number of devices that did not answer completely.
    async fn request_round(&mut self, reqs: &[(u8, &[PacketId])]) -> Result<usize, BusError> {
        self.set_wanted(
            reqs.iter()
                .flat_map(|(d, ids)| ids.iter().map(move |id| (*d, *id))),
        );
        let timeout = self.timeout();
        if self.cfg.half_duplex {
            for &(dev, ids) in reqs {
                let mut tx = Tx::new();
                tx.push(|o| codec::encode_request(dev, ids, o))?;
                let reply: usize = ids.iter().map(|i| Self::reply_wire(*i)).sum();
                let sent = Instant::now();
                self.send(&tx).await?;
                let deadline = sent + timeout + self.wire(tx.len + reply);
                self.recv_until(deadline, Some(dev)).await?;
                self.note_rtt(dev, sent);
            }
        } else {
            let mut tx = Tx::new();
            let mut reply = 0;
            for &(dev, ids) in reqs {
                tx.push(|o| codec::encode_request(dev, ids, o))?;
                reply += ids.iter().map(|i| Self::reply_wire(*i)).sum::<usize>();
            }
            let sent = Instant::now();
            self.send(&tx).await?;
            let deadline = sent + timeout + self.wire(tx.len + reply);
            self.recv_until(deadline, None).await?;
            for &(dev, _) in reqs {
                self.note_rtt(dev, sent);
            }
        }
        let missing = reqs.iter().filter(|(d, _)| !self.device_done(*d)).count();
        self.stats.timeouts += missing as u64;
        Ok(missing)
    }

    fn note_rtt(&mut self, dev: u8, sent: Instant) {
        if !self.device_done(dev) {
            return;
        }
        let last = self.wanted[..self.n_wanted]
            .iter()
            .flatten()
            .filter(|w| w.device_id == dev)
            .filter_map(|w| w.got.map(|(_, t)| t))
            .max();
        if let Some(t) = last {
            self.rtt
                .push(t.saturating_duration_since(sent).as_secs_f64());
        }
    }

    /// Tell every joint to stream position, velocity and current.
    async fn start_streaming(&mut self) -> Result<(), BusError> {
        let mut tx = Tx::new();
        for j in &self.cfg.joints {
            let d = j.device_id;
            tx.push(|o| codec::encode_heartbeat_set(d, &POLL_IDS, o))?;
            tx.push(|o| codec::encode_heartbeat_frequency(d, self.stream_hz, o))?;
        }
        self.send(&tx).await?;
        self.streaming = true;
        Ok(())
    }

    async fn stop_streaming(&mut self) -> Result<(), BusError> {
        let mut tx = Tx::new();
        for j in &self.cfg.joints {
            let d = j.device_id;
            tx.push(|o| codec::encode_heartbeat_frequency(d, 0, o))?;
        }
        self.send(&tx).await?;
        self.streaming = false;
        Ok(())
    }

    fn fill_state(&mut self, out: &mut ArmState) {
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

    async fn read_polled(&mut self) -> Result<(), BusError> {
        for c in &mut self.joints {
            c.fresh = 0;
        }
        let mut reqs: [(u8, &[PacketId]); MAX_JOINTS] = [(0, &POLL_IDS); MAX_JOINTS];
        let n = self.n();
        for (r, j) in reqs.iter_mut().zip(&self.cfg.joints) {
            r.0 = j.device_id;
        }
        self.request_round(&reqs[..n]).await?;
        Ok(())
    }

    async fn read_streamed(&mut self) -> Result<(), BusError> {
        self.drain()?;
        let mut items = [(0u8, PacketId::POSITION); 3 * MAX_JOINTS];
        let mut k = 0;
        for (i, j) in self.cfg.joints.iter().enumerate() {
            for (bit, id) in [(POS, POLL_IDS[0]), (VEL, POLL_IDS[1]), (CUR, POLL_IDS[2])] {
                if self.joints[i].fresh & bit == 0 {
                    items[k] = (j.device_id, id);
                    k += 1;
                }
            }
        }
        if k == 0 {
            return Ok(());
        }
        self.set_wanted(items[..k].iter().copied());
        let deadline = Instant::now() + self.timeout();
        self.recv_until(deadline, None).await?;
        let joints = &self.joints[..self.n()];
        self.stats.timeouts += joints.iter().filter(|c| c.fresh != ALL).count() as u64;
        Ok(())
    }

    pub(super) fn command_packet(
        j: &BusJoint,
        cmd: JointCommand,
        tx: &mut Tx,
    ) -> Result<(), BusError> {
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

    pub(super) fn protocol_mode(mode: ArmMode) -> Mode {
        match mode {
            // Enabled: hold still until the first command switches the control mode.
            ArmMode::Enabled | ArmMode::Hold => Mode::PositionHold,
            ArmMode::Disabled => Mode::Disable,
            ArmMode::Passive => Mode::Passive,
        }
    }
}

/// Per bus joint: put in torque mode (MODE 0x30) since its last mode change.
pub(super) type TorqueArmed = [bool; MAX_JOINTS];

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
        BplBus::command_packet(j, *c, tx)?;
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

pub(super) fn number_string(p: Option<Packet>) -> Option<String> {
    p.and_then(|p| codec::parse_number(p.data()))
        .map(|n| n.to_string())
}

impl ArmBus for BplBus {
    async fn identify(&mut self) -> Result<Vec<DeviceInfo>, BusError> {
        self.ensure_open().await?;
        const IDS: [PacketId; 3] = [
            PacketId::SERIAL_NUMBER,
            PacketId::MODEL_NUMBER,
            PacketId::SOFTWARE_VERSION,
        ];
        let n = self.n();
        let mut infos: Vec<DeviceInfo> = self
            .cfg
            .joints
            .iter()
            .map(|j| DeviceInfo {
                joint: j.name.clone(),
                device_id: j.device_id,
                ..DeviceInfo::default()
            })
            .collect();
        let mut reqs: [(u8, &[PacketId]); MAX_JOINTS] = [(0, &IDS); MAX_JOINTS];
        for (r, j) in reqs.iter_mut().zip(&self.cfg.joints) {
            r.0 = j.device_id;
        }
        let mut todo = n;
        for attempt in 0..2 {
            if attempt > 0 {
                self.stats.retries += todo as u64;
            }
            // Ask only the devices that have not answered fully.
            let mut ask: [(u8, &[PacketId]); MAX_JOINTS] = [(0, &IDS); MAX_JOINTS];
            let mut k = 0;
            for (i, info) in infos.iter().enumerate() {
                if info.serial_number.is_none() || info.model.is_none() || info.firmware.is_none() {
                    ask[k] = reqs[i];
                    k += 1;
                }
            }
            if k == 0 {
                break;
            }
            self.request_round(&ask[..k]).await?;
            for info in infos.iter_mut() {
                let d = info.device_id;
                if info.serial_number.is_none() {
                    info.serial_number = number_string(self.got(d, PacketId::SERIAL_NUMBER));
                }
                if info.model.is_none() {
                    info.model = number_string(self.got(d, PacketId::MODEL_NUMBER));
                }
                if info.firmware.is_none() {
                    info.firmware = self
                        .got(d, PacketId::SOFTWARE_VERSION)
                        .and_then(|p| codec::parse_software_version(p.data()))
                        .map(|[a, b, c]| format!("{a}.{b}.{c}"));
                }
            }
            todo = k;
        }
        Ok(infos)
    }

    async fn read_state(&mut self, out: &mut ArmState) -> Result<(), BusError> {
        self.ensure_open().await?;
        if self.streaming {
            self.read_streamed().await?;
        } else {
            self.read_polled().await?;
        }
        self.fill_state(out);
        Ok(())
    }

    async fn write(&mut self, commands: &[JointCommand]) -> Result<(), BusError> {
        if commands.len() > self.n() {
            return Err(BusError::Config(format!(
                "{} commands for {} joints",
                commands.len(),
                self.n()
            )));
        }
        if commands.iter().all(|c| matches!(c, JointCommand::None)) {
            return Ok(());
        }
        if self.mode != Some(ArmMode::Enabled) {
            let (i, _) = commands
                .iter()
                .enumerate()
                .find(|(_, c)| !matches!(c, JointCommand::None))
                .unwrap_or((0, &JointCommand::None));
            return Err(BusError::Unsupported {
                joint: self.cfg.joints[i].name.clone(),
                what: format!(
                    "commands while the arm is in {:?} mode (set_mode(Enabled) first)",
                    self.mode
                ),
            });
        }
        self.ensure_open().await?;
        let mut tx = Tx::new();
        let mut armed = self.torque_armed;
        push_commands(&self.cfg, commands, &mut armed, &mut tx)?;
        self.send(&tx).await?;
        self.torque_armed = armed;
        Ok(())
    }

    async fn set_mode(&mut self, mode: ArmMode) -> Result<(), BusError> {
        self.ensure_open().await?;
        let m = Self::protocol_mode(mode);
        let mut tx = Tx::new();
        for j in &self.cfg.joints {
            let d = j.device_id;
            tx.push(|o| codec::encode_mode(d, m, o))?;
        }
        self.send(&tx).await?;
        self.mode = Some(mode);
        self.torque_armed = [false; MAX_JOINTS];
        if self.stream_hz > 0 {
            if mode == ArmMode::Disabled && self.streaming {
                self.stop_streaming().await?;
            } else if mode != ArmMode::Disabled && !self.streaming {
                self.start_streaming().await?;
            }
        }
        Ok(())
    }

    async fn health(&mut self) -> Result<ArmHealth, BusError> {
        self.ensure_open().await?;
        const IDS: [PacketId; 3] = [
            PacketId::TEMPERATURE,
            PacketId::VOLTAGE,
            PacketId::HARDWARE_STATUS_FLAGS,
        ];
        const FT: [PacketId; 1] = [PacketId::FORCE_TORQUE];
        let n = self.n();
        let mut reqs: [(u8, &[PacketId]); MAX_JOINTS + 1] = [(0, &IDS); MAX_JOINTS + 1];
        for (r, j) in reqs.iter_mut().zip(&self.cfg.joints) {
            r.0 = j.device_id;
        }
        let mut k = n;
        self.ft_calls = self.ft_calls.wrapping_add(1);
        let ask_ft = self.joint_index(FT_DEVICE).is_none()
            && (self.ft_misses < FT_MISSES_BEFORE_BACKOFF || self.ft_calls % FT_RETRY_EVERY == 0);
        if ask_ft {
            reqs[k] = (FT_DEVICE, &FT);
            k += 1;
        }
        self.request_round(&reqs[..k]).await?;
        if ask_ft {
            if self.got(FT_DEVICE, PacketId::FORCE_TORQUE).is_some() {
                self.ft_misses = 0;
            } else {
                // An arm without the sensor: not a fault, and not counted as one.
                self.stats.timeouts = self.stats.timeouts.saturating_sub(1);
                self.ft_misses = self.ft_misses.saturating_add(1);
            }
        }
        Ok(health_of(&self.cfg, &self.health, self.wrench))
    }

    fn command_kinds(&self) -> CommandKinds {
        bpl_command_kinds(&self.cfg)
    }

    fn stats(&self) -> BusStats {
        self.stats.with(
            self.decoder.crc_errors(),
            self.decoder.framing_errors(),
            self.link.reconnects(),
            &self.rtt,
        )
    }
}

impl Drop for BplBus {
    /// Best effort, without an executor: stop the streams and put every device in the safe
    /// mode with non-blocking writes, so a dropped driver leaves the arm holding or limp.
    fn drop(&mut self) {
        let Some(port) = self.link.port() else {
            return;
        };
        let mut tx = Tx::new();
        let safe = Self::protocol_mode(self.cfg.safe_mode);
        for j in &self.cfg.joints {
            let d = j.device_id;
            if self.streaming {
                let _ = tx.push(|o| codec::encode_heartbeat_frequency(d, 0, o));
            }
            let _ = tx.push(|o| codec::encode_mode(d, safe, o));
        }
        match write_unawaited(port, tx.bytes()) {
            Ok(n) if n < tx.len => log::warn!(
                "BPL port {}: safe mode on drop: {n} of {} bytes sent",
                self.cfg.port,
                tx.len
            ),
            Ok(_) => {}
            Err(e) => log::warn!(
                "BPL port {}: safe mode on drop not sent: {e}",
                self.cfg.port
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn modes_map_to_protocol() {
        assert_eq!(BplBus::protocol_mode(ArmMode::Hold), Mode::PositionHold);
        assert_eq!(BplBus::protocol_mode(ArmMode::Passive), Mode::Passive);
        assert_eq!(BplBus::protocol_mode(ArmMode::Disabled), Mode::Disable);
    }

    #[test]
    fn commands_convert_to_protocol_units() {
        let jaw = BusJoint {
            name: "jaw".into(),
            device_id: 1,
            scale: 1.0,
            offset: 0.0,
            direction: 1.0,
            linear: true,
        };
        let mut tx = Tx::new();
        BplBus::command_packet(&jaw, JointCommand::Position(0.012), &mut tx).unwrap();
        BplBus::command_packet(&jaw, JointCommand::Current(-0.5), &mut tx).unwrap();
        assert!(BplBus::command_packet(&jaw, JointCommand::Velocity(f64::NAN), &mut tx).is_err());
        let mut dec = Decoder::new();
        let mut rest = tx.bytes();
        let p = dec.next_packet(&mut rest).unwrap();
        assert_eq!(p.packet_id, PacketId::POSITION);
        assert!((p.f32().unwrap() - 12.0).abs() < 1e-4);
        let p = dec.next_packet(&mut rest).unwrap();
        assert_eq!(p.packet_id, PacketId::CURRENT);
        assert_eq!(p.f32(), Some(-500.0));
    }

    fn decoded(tx: &Tx) -> Vec<Packet> {
        let mut dec = Decoder::new();
        let mut rest = tx.bytes();
        std::iter::from_fn(|| dec.next_packet(&mut rest)).collect()
    }

    #[test]
    fn torque_commands_go_out_as_torque_after_mode_0x30_and_only_where_configured() {
        let mut cfg = BusConfig::new(Protocol::Bpl, "/dev/null", 115200)
            .joint(BusJoint::new("G", 7))
            .joint(BusJoint {
                direction: -1.0,
                ..BusJoint::new("F", 6)
            })
            .joint(BusJoint::jaw(1));
        let cmds = [
            JointCommand::Torque(2.5),
            JointCommand::Torque(1.25),
            JointCommand::Position(0.01),
        ];
        // current interface: refused, nothing pushed
        let mut armed = [false; MAX_JOINTS];
        let mut tx = Tx::new();
        let e = push_commands(&cfg, &cmds, &mut armed, &mut tx).unwrap_err();
        assert!(e.to_string().contains("torque_interface"), "{e}");
        assert_eq!(tx.len, 0);
        assert!(!bpl_command_kinds(&cfg).torque);

        cfg.torque_interface = TorqueInterface::Torque;
        assert!(bpl_command_kinds(&cfg).torque);
        push_commands(&cfg, &cmds, &mut armed, &mut tx).unwrap();
        let got: Vec<(u8, PacketId, Vec<u8>)> = decoded(&tx)
            .iter()
            .map(|p| (p.device_id, p.packet_id, p.data().to_vec()))
            .collect();
        let f = |v: f32| v.to_le_bytes().to_vec();
        assert_eq!(
            got,
            vec![
                (7, PacketId::MODE, vec![0x30]),
                (7, PacketId::TORQUE, f(2.5)),
                (6, PacketId::MODE, vec![0x30]),
                (6, PacketId::TORQUE, f(-1.25)), // F is reversed on the bus
                (1, PacketId::POSITION, f(10.0)),
            ]
        );
        assert_eq!(&armed[..3], &[true, true, false]);
        // once in torque mode, no MODE again; another kind of command takes a joint out
        let mut tx = Tx::new();
        let cmds2 = [
            JointCommand::Torque(-3.0),
            JointCommand::Current(0.1),
            JointCommand::None,
        ];
        push_commands(&cfg, &cmds2, &mut armed, &mut tx).unwrap();
        let ids: Vec<(u8, PacketId)> = decoded(&tx)
            .iter()
            .map(|p| (p.device_id, p.packet_id))
            .collect();
        assert_eq!(ids, [(7, PacketId::TORQUE), (6, PacketId::CURRENT)]);
        assert_eq!(&armed[..2], &[true, false]);
        // never to the jaws
        let mut tx = Tx::new();
        let e = push_commands(
            &cfg,
            &[
                JointCommand::None,
                JointCommand::None,
                JointCommand::Torque(1.0),
            ],
            &mut armed,
            &mut tx,
        )
        .unwrap_err();
        assert!(
            matches!(e, BusError::Unsupported { ref joint, .. } if joint == "jaw"),
            "{e}"
        );
        assert_eq!(tx.len, 0);
    }
}
