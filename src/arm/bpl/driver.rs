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

use super::codec::{self, PacketId};
use super::protocol::{
    check_joint_ids, number_string, protocol_mode, push_commands, version_string, Core, Tx, CUR,
    FIRST_BACKOFF, POS, VEL,
};
pub use super::protocol::{FT_DEVICE, POLL_IDS};
use crate::arm::reconnect::{write_unawaited, Reconnect};
use crate::arm::{
    ArmBus, ArmHealth, ArmMode, ArmState, BusConfig, BusError, BusStats, CommandKinds, DeviceInfo,
    JointCommand, Protocol, MAX_JOINTS,
};
use codec::Packet;

const MAX_WANTED: usize = 4 * MAX_JOINTS + 1;
/// Wire bytes of a reply carrying one f32 (raw 8 bytes, COBS 9, delimiter 1).
const F32_REPLY_WIRE: usize = 10;

/// One packet a round of requests waits for.
#[derive(Debug, Clone, Copy)]
struct Wanted {
    device_id: u8,
    packet_id: PacketId,
    got: Option<(Packet, Instant)>,
}

/// Reach Alpha/Bravo on one serial port.
pub struct BplBus {
    core: Core,
    link: Reconnect<SerialStream>,
    wanted: [Option<Wanted>; MAX_WANTED],
    n_wanted: usize,
    stream_hz: u8,
    streaming: bool,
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
        check_joint_ids(cfg)?;
        let mut bus = Self {
            core: Core::new(cfg),
            link: Reconnect::open(cfg, "BPL", FIRST_BACKOFF)?,
            wanted: [None; MAX_WANTED],
            n_wanted: 0,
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
        &self.core.cfg
    }

    /// True while the port is open (false between a disconnect and a successful reopen).
    pub fn is_connected(&self) -> bool {
        self.link.is_open()
    }

    /// True while the devices were told to stream.
    pub fn is_streaming(&self) -> bool {
        self.streaming
    }

    fn wire(&self, bytes: usize) -> Duration {
        Duration::from_secs_f64(codec::wire_time_s(bytes, self.core.cfg.baud))
    }

    /// The port went away: drop it and schedule a reopen.
    fn lost(&mut self, reason: String) -> BusError {
        self.streaming = false;
        self.core.torque_armed = [false; MAX_JOINTS];
        self.core.decoder.clear();
        self.link.lose(Instant::now(), reason)
    }

    /// Reopen a lost port if its back-off has run out; streams are asked for again.
    async fn ensure_open(&mut self) -> Result<(), BusError> {
        if self.link.reopen_if_due(&self.core.cfg)? {
            self.core.decoder.clear();
            self.core.torque_armed = [false; MAX_JOINTS];
            if self.stream_hz > 0 && self.core.mode != Some(ArmMode::Disabled) {
                self.start_streaming().await?;
            }
        }
        Ok(())
    }

    async fn send(&mut self, tx: &Tx) -> Result<(), BusError> {
        if tx.len == 0 {
            return Ok(());
        }
        let bound = self.core.timeout() + self.wire(tx.len) * 2;
        let Some(port) = self.link.port() else {
            return Err(self.lost("port not open".into()));
        };
        match tokio::time::timeout(bound, AsyncWriteExt::write_all(port, tx.bytes())).await {
            Ok(Ok(())) => {
                self.core.stats.frames_sent += tx.frames;
                Ok(())
            }
            Ok(Err(e)) => Err(self.lost(format!("write: {e}"))),
            Err(_) => {
                self.core.stats.timeouts += 1;
                Err(BusError::Io {
                    port: self.core.cfg.port.clone(),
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
        while let Some(p) = self.core.decoder.next_packet(&mut rest) {
            self.absorb(&p, now);
        }
    }

    /// Take in one good packet: caches, then the wanted table.
    fn absorb(&mut self, p: &Packet, now: Instant) {
        self.core.absorb(p, now);
        for w in self.wanted[..self.n_wanted].iter_mut().flatten() {
            if w.got.is_none() && w.device_id == p.device_id && w.packet_id == p.packet_id {
                w.got = Some((*p, now));
                break;
            }
        }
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
        let timeout = self.core.timeout();
        if self.core.cfg.half_duplex {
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
        self.core.stats.timeouts += missing as u64;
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
            self.core
                .rtt
                .push(t.saturating_duration_since(sent).as_secs_f64());
        }
    }

    /// Tell every joint to stream position, velocity and current.
    async fn start_streaming(&mut self) -> Result<(), BusError> {
        let mut tx = Tx::new();
        for j in &self.core.cfg.joints {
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
        for j in &self.core.cfg.joints {
            let d = j.device_id;
            tx.push(|o| codec::encode_heartbeat_frequency(d, 0, o))?;
        }
        self.send(&tx).await?;
        self.streaming = false;
        Ok(())
    }

    async fn read_polled(&mut self) -> Result<(), BusError> {
        for c in &mut self.core.joints {
            c.fresh = 0;
        }
        let mut reqs: [(u8, &[PacketId]); MAX_JOINTS] = [(0, &POLL_IDS); MAX_JOINTS];
        let n = self.core.n();
        for (r, j) in reqs.iter_mut().zip(&self.core.cfg.joints) {
            r.0 = j.device_id;
        }
        self.request_round(&reqs[..n]).await?;
        Ok(())
    }

    async fn read_streamed(&mut self) -> Result<(), BusError> {
        self.drain()?;
        let mut items = [(0u8, PacketId::POSITION); 3 * MAX_JOINTS];
        let mut k = 0;
        for (i, j) in self.core.cfg.joints.iter().enumerate() {
            for (bit, id) in [(POS, POLL_IDS[0]), (VEL, POLL_IDS[1]), (CUR, POLL_IDS[2])] {
                if self.core.joints[i].fresh & bit == 0 {
                    items[k] = (j.device_id, id);
                    k += 1;
                }
            }
        }
        if k == 0 {
            return Ok(());
        }
        self.set_wanted(items[..k].iter().copied());
        let deadline = Instant::now() + self.core.timeout();
        self.recv_until(deadline, None).await?;
        self.core.stats.timeouts += self.core.stale_joints() as u64;
        Ok(())
    }
}

impl ArmBus for BplBus {
    async fn identify(&mut self) -> Result<Vec<DeviceInfo>, BusError> {
        self.ensure_open().await?;
        const IDS: [PacketId; 3] = [
            PacketId::SERIAL_NUMBER,
            PacketId::MODEL_NUMBER,
            PacketId::SOFTWARE_VERSION,
        ];
        let n = self.core.n();
        let mut infos: Vec<DeviceInfo> = self
            .core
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
        for (r, j) in reqs.iter_mut().zip(&self.core.cfg.joints) {
            r.0 = j.device_id;
        }
        let mut todo = n;
        for attempt in 0..2 {
            if attempt > 0 {
                self.core.stats.retries += todo as u64;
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
                    info.firmware = version_string(self.got(d, PacketId::SOFTWARE_VERSION));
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
        self.core.fill_state(out);
        Ok(())
    }

    async fn write(&mut self, commands: &[JointCommand]) -> Result<(), BusError> {
        if !self.core.check_write(commands)? {
            return Ok(());
        }
        self.ensure_open().await?;
        let mut tx = Tx::new();
        let mut armed = self.core.torque_armed;
        push_commands(&self.core.cfg, commands, &mut armed, &mut tx)?;
        self.send(&tx).await?;
        self.core.torque_armed = armed;
        Ok(())
    }

    async fn set_mode(&mut self, mode: ArmMode) -> Result<(), BusError> {
        self.ensure_open().await?;
        let m = protocol_mode(mode);
        let mut tx = Tx::new();
        self.core.push_modes(m, &mut tx)?;
        self.send(&tx).await?;
        self.core.mode = Some(mode);
        self.core.torque_armed = [false; MAX_JOINTS];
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
        let n = self.core.n();
        let mut reqs: [(u8, &[PacketId]); MAX_JOINTS + 1] = [(0, &IDS); MAX_JOINTS + 1];
        for (r, j) in reqs.iter_mut().zip(&self.core.cfg.joints) {
            r.0 = j.device_id;
        }
        let mut k = n;
        let ask_ft = self.core.ft_due();
        if ask_ft {
            reqs[k] = (FT_DEVICE, &FT);
            k += 1;
        }
        self.request_round(&reqs[..k]).await?;
        if ask_ft {
            let answered = self.got(FT_DEVICE, PacketId::FORCE_TORQUE).is_some();
            if !answered {
                // An arm without the sensor: not a fault, and not counted as one.
                self.core.stats.timeouts = self.core.stats.timeouts.saturating_sub(1);
            }
            self.core.ft_answered(answered);
        }
        Ok(self.core.health())
    }

    fn command_kinds(&self) -> CommandKinds {
        self.core.command_kinds()
    }

    fn stats(&self) -> BusStats {
        self.core.stats(self.link.reconnects())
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
        let safe = protocol_mode(self.core.cfg.safe_mode);
        for j in &self.core.cfg.joints {
            let d = j.device_id;
            if self.streaming {
                let _ = tx.push(|o| codec::encode_heartbeat_frequency(d, 0, o));
            }
            let _ = tx.push(|o| codec::encode_mode(d, safe, o));
        }
        match write_unawaited(port, tx.bytes()) {
            Ok(n) if n < tx.len => log::warn!(
                "BPL port {}: safe mode on drop: {n} of {} bytes sent",
                self.core.cfg.port,
                tx.len
            ),
            Ok(_) => {}
            Err(e) => log::warn!(
                "BPL port {}: safe mode on drop not sent: {e}",
                self.core.cfg.port
            ),
        }
    }
}
