//! An emulated bus of Reach "BPL" devices on a pty, backed by [`SharedArm`].
//!
//! The emulator reads the measured state of each [`SimDevice`](crate::io::SimDevice) and
//! writes its commanded `mode` from the control packets it receives, with the device's rules:
//! any control packet (POSITION, VELOCITY, CURRENT) switches the mode, and control packets
//! are ignored in disable and passive. It answers REQUEST (one packet per id, from the
//! addressed device; every device for the broadcast id), streams HEARTBEAT_SET packets at
//! HEARTBEAT_FREQUENCY, sends HARDWARE_STATUS_FLAGS at 1 Hz while a flag is set, and answers
//! FORCE_TORQUE from the router (0x0D) when the arm has a sensor.
//!
//! Torque mode (MODE 0x30, TORQUE 0x0B in N·m) exists only where the arm declares it
//! ([`BplEmulator::with_torque_mode`], from the arm file's `[capabilities] torque_mode`): the
//! device then applies the torque through the same actuator as a current (its clamps included),
//! and accepts TORQUE only while in torque mode. Elsewhere both are ignored as a Bravo MKI or
//! an Alpha ignores what it does not know (no reply, no mode change; counted in
//! [`EmuStats::unsupported`]).
//!
//! Wire time: a pty delivers at once, so the emulator keeps the line's clocks itself. Every
//! received byte takes 10 bit times at the configured baud (host-to-device clock); a packet is
//! acted on when its last byte would have arrived; every reply starts when the
//! device-to-host line is free (plus the half-duplex turnaround and any injected latency) and
//! is written when its last byte would have left. All times are absolute deadlines on those
//! two clocks, so sleep error never accumulates.
//!
//! Over UDP ([`BplUdpServer`], the Bravo's Ethernet port) the same devices answer datagrams:
//! each received datagram is split on its delimiters on its own (a partial packet is dropped),
//! and every reply goes back to the sender's address in a datagram of its own, as a real arm
//! appears to send them. There is no wire time there; instead a turnaround model
//! ([`BplEmulator::with_udp_turnaround`], default [`UDP_TURNAROUND`]) makes the replies to the
//! requests of one datagram ready that long after it arrived, one datagram after the other,
//! which caps a lock-step host at about 400 cycles/s as measured on real arms.
//!
//! Positions are reported as a real arm reports them: a continuous joint (no hard stops) in
//! [0, 2π) (shared/reference/README.md, "Bravo 7: figures from real arms": G, D, B
//! continuous, "positions reported in [0, 2π)"), on the pty and over UDP alike; the plant's
//! truth stays unwrapped, and a POSITION set-point to such a joint is taken to the turn
//! nearest where it is ([`SimDevice::position_goal`](crate::io::SimDevice::position_goal)).
//!
//! On a half-duplex line ([`BplEmulator::with_half_duplex`], RS-485) a REQUEST to the broadcast
//! id is answered by every device at once, as the protocol warns: the replies collide and
//! reach the host garbled (each fails its CRC; counted in [`EmuStats::collided`]). Over UDP and
//! on a full-duplex line every device answers it in turn.
//!
//! Faults come from [`WireFaults`] (shared, changeable while serving) with a seeded ChaCha RNG,
//! so a run is deterministic for a given seed and input.

use std::collections::{BTreeMap, VecDeque};
use std::future::Future;
use std::io;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use mavarm::arm::bpl::codec::{
    self, status_flags, Decoder, Mode, Packet, PacketId, BROADCAST, MAX_PACKET, MAX_WIRE,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::UdpSocket;
use tokio::sync::oneshot;
use tokio::task::JoinHandle;
use tokio::time::Instant;

use crate::io::{DeviceMode, SharedArm, SimArm, WireFaults};
use crate::pty::{PtyMaster, PtyPort};

/// The router / force-torque sensor id of Bravo arms.
pub const FT_DEVICE: u8 = 0x0D;
/// MODEL_NUMBER every emulated device reports.
pub const MODEL_NUMBER: u32 = 5005;
/// SOFTWARE_VERSION every emulated device reports.
pub const SOFTWARE_VERSION: [u8; 3] = [1, 12, 5];

/// Where `mavarm-sitl` serves BPL over UDP unless told otherwise (Reach arms use port 6789).
pub const UDP_DEFAULT_ADDR: &str = "127.0.0.1:6789";
/// The default turnaround of one request datagram over UDP (about 400 cycles/s lock-step).
pub const UDP_TURNAROUND: Duration = Duration::from_micros(2500);

/// SERIAL_NUMBER the emulated device `id` reports.
pub fn serial_number_of(id: u8) -> u32 {
    40_000 + id as u32
}

/// Counters of what the emulator saw and did.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct EmuStats {
    pub frames_received: u64,
    pub frames_sent: u64,
    pub crc_errors: u64,
    pub framing_errors: u64,
    /// Replies sent with a corrupted byte.
    pub corrupted: u64,
    /// Replies not sent (dropped or from a silent device).
    pub dropped: u64,
    /// REQUESTs to the broadcast id (they collide on RS-485).
    pub broadcast_reads: u64,
    /// Replies garbled by a collision: on a half-duplex (RS-485) line every device answers a
    /// broadcast REQUEST at once.
    pub collided: u64,
    /// Control packets ignored because the device was disabled or passive (or, for TORQUE,
    /// not in torque mode).
    pub ignored_commands: u64,
    /// Packets of a mode this arm does not have (MODE 0x30 and TORQUE without torque mode),
    /// ignored.
    pub unsupported: u64,
    /// The latest TORQUE set-point a device in torque mode took: device id, N·m.
    pub last_torque: Option<(u8, f32)>,
    /// Bytes received and sent.
    pub bytes_received: u64,
    pub bytes_sent: u64,
    /// UDP: datagrams received and sent.
    pub datagrams_received: u64,
    pub datagrams_sent: u64,
    /// When the latest packet that commands (POSITION, VELOCITY, CURRENT, MODE) arrived.
    pub last_command_at: Option<std::time::Instant>,
    /// The value of the latest MODE packet received.
    pub last_mode: Option<u8>,
}

/// Protocol-side state of one emulated device.
#[derive(Debug, Clone)]
struct DevState {
    mode: Mode,
    heartbeat_set: [u8; 10],
    heartbeat_hz: u8,
    next_heartbeat: Option<Instant>,
    position_limits: (f32, f32),
    velocity_limits: (f32, f32),
    current_limits: (f32, f32),
}

impl Default for DevState {
    fn default() -> Self {
        Self {
            mode: Mode::Standby,
            heartbeat_set: [0; 10],
            heartbeat_hz: 0,
            next_heartbeat: None,
            position_limits: (0.0, 0.0),
            velocity_limits: (0.0, 0.0),
            current_limits: (0.0, 0.0),
        }
    }
}

/// One frame waiting for its wire time.
struct Outgoing {
    due: Instant,
    len: usize,
    bytes: [u8; MAX_WIRE],
}

/// The emulated bus.
pub struct BplEmulator {
    arm: SharedArm,
    baud: u32,
    faults: Arc<Mutex<WireFaults>>,
    stats: Arc<Mutex<EmuStats>>,
    rng: ChaCha8Rng,
    half_duplex_turnaround: Option<Duration>,
    corrupt_every: Option<u64>,
    replies: u64,
    precise: bool,
    decoder: Decoder,
    devices: BTreeMap<u8, DevState>,
    /// When the host-to-device line finishes the bytes received so far.
    rx_clock: Instant,
    /// When the device-to-host line is free.
    tx_clock: Instant,
    rx_queue: VecDeque<(Instant, Packet)>,
    tx_queue: VecDeque<Outgoing>,
    next_status: Instant,
    /// Serving UDP: no wire time, the turnaround model instead.
    on_udp: bool,
    udp_turnaround: Duration,
    /// When the arm has finished its latest request cycle (the last reply sent).
    cycle_clock: Instant,
    /// How long sending one request's replies takes here (a running average): they start
    /// that much before the cycle's end, so that the turnaround is the whole request cycle.
    udp_emit: Duration,
    /// The burst being sent: its due time and when its first reply went out.
    burst: Option<(Instant, Instant)>,
    /// The arm's devices have a torque mode (Bravo MKII).
    torque_mode: bool,
    /// The replies being queued answer a broadcast on a shared line: they collide.
    colliding: bool,
}

/// Where due frames go.
enum Sink<'a> {
    Pty(&'a mut PtyMaster),
    Udp(&'a UdpSocket, Option<SocketAddr>),
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl BplEmulator {
    /// An emulator of every device in `arm` (plus the F/T sensor at 0x0D when the arm has
    /// one), at `baud`, with `faults` drawn from a ChaCha RNG seeded with `seed`.
    pub fn new(arm: SharedArm, baud: u32, faults: WireFaults, seed: u64) -> Self {
        let now = Instant::now();
        Self {
            arm,
            baud: baud.max(1),
            faults: Arc::new(Mutex::new(faults)),
            stats: Arc::new(Mutex::new(EmuStats::default())),
            rng: ChaCha8Rng::seed_from_u64(seed),
            half_duplex_turnaround: None,
            corrupt_every: None,
            replies: 0,
            precise: true,
            decoder: Decoder::new(),
            devices: BTreeMap::new(),
            rx_clock: now,
            tx_clock: now,
            rx_queue: VecDeque::new(),
            tx_queue: VecDeque::new(),
            next_status: now + Duration::from_secs(1),
            on_udp: false,
            udp_turnaround: UDP_TURNAROUND,
            cycle_clock: now,
            udp_emit: Duration::ZERO,
            burst: None,
            torque_mode: false,
            colliding: false,
        }
    }

    /// The devices have a torque mode (MODE 0x30, TORQUE 0x0B): the arm file's
    /// `[capabilities] torque_mode`. Off by default, as on an Alpha or a Bravo MKI.
    pub fn with_torque_mode(mut self, on: bool) -> Self {
        self.torque_mode = on;
        self
    }

    /// Share `faults` with another emulator of the same arm (the pty and the UDP port).
    pub fn with_faults_handle(mut self, faults: Arc<Mutex<WireFaults>>) -> Self {
        self.faults = faults;
        self
    }

    /// Over UDP, the replies to one datagram's requests are ready `t` after it arrived (and
    /// after the previous datagram's); zero turns the model off.
    pub fn with_udp_turnaround(mut self, t: Duration) -> Self {
        self.udp_turnaround = t;
        self
    }

    /// RS-485: one shared line; a reply starts `turnaround` after the request's last byte and
    /// not before the line is free in both directions.
    pub fn with_half_duplex(mut self, turnaround: Duration) -> Self {
        self.half_duplex_turnaround = Some(turnaround);
        self
    }

    /// Corrupt one byte of every `n`-th reply (deterministic, on top of the random rate).
    pub fn with_corrupt_every(mut self, n: u64) -> Self {
        self.corrupt_every = (n > 0).then_some(n);
        self
    }

    /// Sub-millisecond pacing (the tokio timer has 1 ms resolution: the last part of each wait
    /// is spent yielding). On by default; off saves CPU where exact timing does not matter.
    pub fn with_precise_timing(mut self, on: bool) -> Self {
        self.precise = on;
        self
    }

    /// The faults, changeable while serving.
    pub fn faults(&self) -> Arc<Mutex<WireFaults>> {
        self.faults.clone()
    }

    /// The counters, readable while serving.
    pub fn stats_handle(&self) -> Arc<Mutex<EmuStats>> {
        self.stats.clone()
    }

    pub fn stats(&self) -> EmuStats {
        *lock(&self.stats)
    }

    fn wire(&self, bytes: usize) -> Duration {
        if self.on_udp {
            return Duration::ZERO;
        }
        Duration::from_secs_f64(codec::wire_time_s(bytes, self.baud))
    }

    fn reset_clocks(&mut self) {
        let now = Instant::now();
        self.rx_clock = now;
        self.tx_clock = now;
        self.cycle_clock = now;
        self.decoder.clear();
        self.rx_queue.clear();
        self.tx_queue.clear();
    }

    /// Serve datagrams on `sock` until it fails or `stop` completes. Replies go to the
    /// address the latest datagram came from.
    pub async fn serve_udp_until<F: Future<Output = ()>>(
        &mut self,
        sock: &UdpSocket,
        stop: F,
    ) -> io::Result<()> {
        tokio::pin!(stop);
        self.on_udp = true;
        self.reset_clocks();
        let mut peer: Option<SocketAddr> = None;
        let mut buf = [0u8; 2048];
        let r = loop {
            let wake = self.next_event();
            let precise = self.precise;
            tokio::select! {
                biased;
                _ = &mut stop => break Ok(()),
                _ = wait_until_fine(wake, precise) => {
                    if let Err(e) = self.run_due(&mut Sink::Udp(sock, peer)).await {
                        break Err(e);
                    }
                }
                r = sock.recv_from(&mut buf) => match r {
                    Ok((n, from)) => {
                        peer = Some(from);
                        self.on_datagram(&buf[..n], Instant::now());
                    }
                    // A reply to a host that went away bounces back as ICMP: not ours to mind.
                    Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => {}
                    Err(e) => break Err(e),
                },
            }
        };
        self.on_udp = false;
        r
    }

    /// One datagram from the host: split on its own; commands act at once, requests are
    /// answered after the turnaround.
    fn on_datagram(&mut self, bytes: &[u8], now: Instant) {
        let mut got: Vec<Packet> = Vec::new();
        codec::split_datagram(&mut self.decoder, bytes, |p| got.push(p));
        let ready = if got.iter().any(|p| p.packet_id == PacketId::REQUEST) {
            let end = self.cycle_clock.max(now) + self.udp_turnaround;
            self.cycle_clock = end;
            // the replies leave early by the time sending them takes (at most half the
            // turnaround), so that the last is out when the arm's cycle ends
            (end - self.udp_emit.min(self.udp_turnaround / 2)).max(now)
        } else {
            now
        };
        let commands = got.iter().any(|p| {
            matches!(
                p.packet_id,
                PacketId::POSITION
                    | PacketId::VELOCITY
                    | PacketId::CURRENT
                    | PacketId::TORQUE
                    | PacketId::MODE
            )
        });
        {
            let mut s = lock(&self.stats);
            s.datagrams_received += 1;
            s.bytes_received += bytes.len() as u64;
            s.crc_errors = self.decoder.crc_errors();
            s.framing_errors = self.decoder.framing_errors();
            if commands {
                s.last_command_at = Some(now.into_std());
            }
        }
        for p in got {
            let due = if p.packet_id == PacketId::REQUEST {
                ready
            } else {
                now
            };
            let at = self
                .rx_queue
                .iter()
                .rposition(|(d, _)| *d <= due)
                .map_or(0, |i| i + 1);
            self.rx_queue.insert(at, (due, p));
        }
    }

    /// Serve until the master fails or `stop` completes; gives the master back so that the
    /// caller can unplug it.
    pub async fn serve_until<F: Future<Output = ()>>(
        &mut self,
        mut master: PtyMaster,
        stop: F,
    ) -> io::Result<PtyMaster> {
        tokio::pin!(stop);
        self.reset_clocks();
        let mut buf = [0u8; 1024];
        loop {
            let wake = self.next_event();
            let precise = self.precise;
            tokio::select! {
                biased;
                _ = &mut stop => return Ok(master),
                _ = wait_until(wake, precise) => {
                    self.run_due(&mut Sink::Pty(&mut master)).await?;
                }
                r = master.read(&mut buf) => {
                    let n = r?;
                    if n == 0 {
                        return Ok(master);
                    }
                    self.on_bytes(&buf[..n], Instant::now());
                }
            }
        }
    }

    /// Serve until the master fails (or is closed from the other side and reads EOF).
    pub async fn serve(&mut self, master: PtyMaster) -> io::Result<()> {
        self.serve_until(master, std::future::pending()).await?;
        Ok(())
    }

    fn next_event(&self) -> Instant {
        let mut t = self.next_status;
        if let Some((due, _)) = self.rx_queue.front() {
            t = t.min(*due);
        }
        if let Some(o) = self.tx_queue.front() {
            t = t.min(o.due);
        }
        for d in self.devices.values() {
            if let Some(h) = d.next_heartbeat {
                t = t.min(h);
            }
        }
        t
    }

    /// Received bytes: each takes its wire time on the host-to-device clock; a packet is
    /// queued for the moment its last byte arrives.
    fn on_bytes(&mut self, bytes: &[u8], now: Instant) {
        let byte = self.wire(1);
        self.rx_clock = self.rx_clock.max(now);
        lock(&self.stats).bytes_received += bytes.len() as u64;
        for i in 0..bytes.len() {
            self.rx_clock += byte;
            let mut one = &bytes[i..i + 1];
            while let Some(ev) = self.decoder.next_event(&mut one) {
                if let Ok(p) = ev {
                    self.rx_queue.push_back((self.rx_clock, p));
                }
            }
        }
        let mut s = lock(&self.stats);
        s.crc_errors = self.decoder.crc_errors();
        s.framing_errors = self.decoder.framing_errors();
    }

    /// Handle everything due by now, in time order.
    async fn run_due(&mut self, sink: &mut Sink<'_>) -> io::Result<()> {
        loop {
            let now = Instant::now();
            if let Some(o) = self.tx_queue.front() {
                if o.due <= now {
                    if let Some(o) = self.tx_queue.pop_front() {
                        let sent = match sink {
                            Sink::Pty(master) => {
                                AsyncWriteExt::write_all(*master, &o.bytes[..o.len]).await?;
                                true
                            }
                            Sink::Udp(sock, Some(peer)) => {
                                if self.burst.is_none_or(|(due, _)| due != o.due) {
                                    self.burst = Some((o.due, now));
                                }
                                // counted before it leaves: a host that has the datagram
                                // must find it in the counters already (undone if it fails)
                                {
                                    let mut s = lock(&self.stats);
                                    s.frames_sent += 1;
                                    s.bytes_sent += o.len as u64;
                                    s.datagrams_sent += 1;
                                }
                                let r = match sock.send_to(&o.bytes[..o.len], *peer).await {
                                    Ok(_) => true,
                                    Err(e) => {
                                        log::debug!("BPL/UDP reply to {peer} not sent: {e}");
                                        let mut s = lock(&self.stats);
                                        s.frames_sent -= 1;
                                        s.bytes_sent -= o.len as u64;
                                        s.datagrams_sent -= 1;
                                        false
                                    }
                                };
                                // the burst's last reply: how long it took, averaged
                                if let Some((due, first)) = self.burst {
                                    if self.tx_queue.front().is_none_or(|n| n.due != due) {
                                        let took = Instant::now().saturating_duration_since(first);
                                        self.udp_emit = (self.udp_emit * 3 + took) / 4;
                                        self.burst = None;
                                    }
                                }
                                r
                            }
                            Sink::Udp(_, None) => false,
                        };
                        let mut s = lock(&self.stats);
                        if !sent {
                            s.dropped += 1;
                        } else if matches!(sink, Sink::Pty(_)) {
                            s.frames_sent += 1;
                            s.bytes_sent += o.len as u64;
                        }
                    }
                    continue;
                }
            }
            if let Some(&(due, p)) = self.rx_queue.front() {
                if due <= now {
                    self.rx_queue.pop_front();
                    lock(&self.stats).frames_received += 1;
                    self.on_packet(&p, due);
                    continue;
                }
            }
            let hb = self
                .devices
                .iter()
                .filter_map(|(id, d)| d.next_heartbeat.map(|t| (t, *id)))
                .min();
            if let Some((due, id)) = hb {
                if due <= now {
                    self.heartbeat(id, due, now);
                    continue;
                }
            }
            if self.next_status <= now {
                let due = self.next_status;
                self.status_flags(due);
                self.next_status = if now - due > Duration::from_secs(1) {
                    now + Duration::from_secs(1)
                } else {
                    due + Duration::from_secs(1)
                };
                continue;
            }
            return Ok(());
        }
    }

    fn exists(arm: &SimArm, id: u8) -> bool {
        arm.device(id).is_some() || (id == FT_DEVICE && arm.force_torque.is_some())
    }

    fn silent(&self, id: u8) -> bool {
        lock(&self.faults).silent_devices.contains(&id)
    }

    /// One packet from the host, at the time its last byte arrived.
    fn on_packet(&mut self, p: &Packet, at: Instant) {
        let targets: Vec<u8> = {
            let arm = lock(&self.arm);
            if p.device_id == BROADCAST {
                let mut ids: Vec<u8> = arm.devices.iter().map(|d| d.device_id).collect();
                if arm.force_torque.is_some() && !ids.contains(&FT_DEVICE) {
                    ids.push(FT_DEVICE);
                }
                ids
            } else if Self::exists(&arm, p.device_id) {
                vec![p.device_id]
            } else {
                Vec::new()
            }
        };
        let broadcast_read = p.device_id == BROADCAST && p.packet_id == PacketId::REQUEST;
        if broadcast_read {
            lock(&self.stats).broadcast_reads += 1;
        }
        // RS-485: every device answers a broadcast at once, and their replies collide
        self.colliding = broadcast_read
            && self.half_duplex_turnaround.is_some()
            && !self.on_udp
            && targets.iter().filter(|&&id| !self.silent(id)).count() > 1;
        for id in targets {
            if self.silent(id) {
                continue;
            }
            self.device_packet(id, p, at);
        }
        self.colliding = false;
    }

    fn device_packet(&mut self, id: u8, p: &Packet, at: Instant) {
        let data = p.data();
        let state = self.devices.entry(id).or_default();
        match p.packet_id {
            PacketId::REQUEST => {
                let mut ids = [0u8; codec::MAX_REQUEST_IDS];
                let n = data.len().min(ids.len());
                ids[..n].copy_from_slice(&data[..n]);
                for &rid in &ids[..n] {
                    self.reply(id, PacketId(rid), at);
                }
            }
            PacketId::MODE => {
                if let Some(&b) = data.first() {
                    lock(&self.stats).last_mode = Some(b);
                }
                let mode = data.first().and_then(|b| Mode::from_u8(*b));
                if mode == Some(Mode::Torque) && !self.torque_mode {
                    // an unknown mode to this arm: ignored, the device stays as it was
                    lock(&self.stats).unsupported += 1;
                    return;
                }
                if let Some(m) = mode {
                    state.mode = m;
                    let mut arm = lock(&self.arm);
                    if let Some(d) = arm.device_mut(id) {
                        d.mode = match m {
                            Mode::Standby | Mode::Disable | Mode::Passive => DeviceMode::Off,
                            Mode::ZeroVelocity | Mode::PositionHold => DeviceMode::Hold,
                            Mode::Position => DeviceMode::Position(d.position),
                            Mode::Velocity => DeviceMode::Velocity(0.0),
                            Mode::Current => DeviceMode::Current(0.0),
                            Mode::Torque => DeviceMode::Torque(0.0),
                        };
                    }
                }
            }
            PacketId::POSITION | PacketId::VELOCITY | PacketId::CURRENT => {
                let Some(v) = p.f32() else { return };
                if state.mode.ignores_control() {
                    lock(&self.stats).ignored_commands += 1;
                    return;
                }
                let mut arm = lock(&self.arm);
                let Some(d) = arm.device_mut(id) else { return };
                let (mode, dm) = match p.packet_id {
                    PacketId::POSITION => (
                        Mode::Position,
                        DeviceMode::Position(d.position_goal(codec::motion_to_si(v, d.linear))),
                    ),
                    PacketId::VELOCITY => (
                        Mode::Velocity,
                        DeviceMode::Velocity(codec::motion_to_si(v, d.linear)),
                    ),
                    _ => (Mode::Current, DeviceMode::Current(codec::current_to_si(v))),
                };
                state.mode = mode;
                d.mode = dm;
            }
            PacketId::TORQUE => {
                if !self.torque_mode {
                    lock(&self.stats).unsupported += 1;
                    return;
                }
                let Some(v) = p.f32() else { return };
                // a set-point of the torque mode: taken only in it (MODE 0x30 first)
                if state.mode != Mode::Torque {
                    lock(&self.stats).ignored_commands += 1;
                    return;
                }
                let mut arm = lock(&self.arm);
                let Some(d) = arm.device_mut(id) else { return };
                d.mode = DeviceMode::Torque(v as f64);
                lock(&self.stats).last_torque = Some((id, v));
            }
            PacketId::POSITION_LIMITS | PacketId::VELOCITY_LIMITS | PacketId::CURRENT_LIMITS => {
                let Some((max, min)) = codec::parse_limits(data) else {
                    return;
                };
                let mut arm = lock(&self.arm);
                let Some(d) = arm.device_mut(id) else { return };
                match p.packet_id {
                    PacketId::POSITION_LIMITS => {
                        state.position_limits = (max, min);
                        d.position_limits = Some((
                            codec::motion_to_si(min, d.linear),
                            codec::motion_to_si(max, d.linear),
                        ));
                    }
                    PacketId::VELOCITY_LIMITS => {
                        state.velocity_limits = (max, min);
                        d.velocity_limit = Some(codec::motion_to_si(max, d.linear));
                    }
                    _ => {
                        state.current_limits = (max, min);
                        d.current_limit_a = Some(codec::current_to_si(max));
                    }
                }
            }
            PacketId::HEARTBEAT_SET => {
                let mut set = [0u8; 10];
                let n = data.len().min(10);
                set[..n].copy_from_slice(&data[..n]);
                state.heartbeat_set = set;
            }
            PacketId::HEARTBEAT_FREQUENCY => {
                if let Some(&hz) = data.first() {
                    state.heartbeat_hz = hz;
                    state.next_heartbeat =
                        (hz > 0).then(|| at + Duration::from_secs_f64(1.0 / hz as f64));
                }
            }
            _ => {}
        }
    }

    /// The payload device `id` answers for `rid`, or None when it has no such packet.
    fn payload(&self, id: u8, rid: PacketId, out: &mut [u8; MAX_PACKET]) -> Option<usize> {
        let arm = lock(&self.arm);
        let state = self.devices.get(&id).cloned().unwrap_or_default();
        let f = |out: &mut [u8; MAX_PACKET], v: &[f32]| codec::put_f32s(v, out);
        if rid == PacketId::FORCE_TORQUE {
            let ft = arm.force_torque.filter(|_| id == FT_DEVICE)?;
            let v = ft.map(|x| x as f32);
            return Some(f(out, &v));
        }
        match rid {
            PacketId::SERIAL_NUMBER => return Some(f(out, &[serial_number_of(id) as f32])),
            PacketId::MODEL_NUMBER => return Some(f(out, &[MODEL_NUMBER as f32])),
            PacketId::SOFTWARE_VERSION => {
                out[..3].copy_from_slice(&SOFTWARE_VERSION);
                return Some(3);
            }
            PacketId::DEVICE_ID => {
                out[0] = id;
                return Some(1);
            }
            _ => {}
        }
        let d = arm.device(id)?;
        Some(match rid {
            PacketId::POSITION => f(
                out,
                &[codec::motion_from_si(d.reported_position(), d.linear)],
            ),
            PacketId::VELOCITY => f(out, &[codec::motion_from_si(d.velocity, d.linear)]),
            PacketId::CURRENT => f(out, &[codec::current_from_si(d.current_a)]),
            PacketId::MODE => {
                out[0] = state.mode as u8;
                1
            }
            PacketId::TEMPERATURE => f(out, &[d.temperature_c as f32]),
            PacketId::VOLTAGE => f(out, &[d.supply_voltage_v as f32]),
            PacketId::HARDWARE_STATUS_FLAGS => {
                let mut w = 0u32;
                if d.over_temperature {
                    w |= status_flags::OVER_TEMPERATURE;
                }
                if d.stalled {
                    w |= status_flags::STALLED;
                }
                out[..4].copy_from_slice(&w.to_le_bytes());
                4
            }
            PacketId::HEARTBEAT_SET => {
                out[..10].copy_from_slice(&state.heartbeat_set);
                10
            }
            PacketId::HEARTBEAT_FREQUENCY => {
                out[0] = state.heartbeat_hz;
                1
            }
            PacketId::POSITION_LIMITS => {
                f(out, &[state.position_limits.0, state.position_limits.1])
            }
            PacketId::VELOCITY_LIMITS => {
                f(out, &[state.velocity_limits.0, state.velocity_limits.1])
            }
            PacketId::CURRENT_LIMITS => f(out, &[state.current_limits.0, state.current_limits.1]),
            _ => return None,
        })
    }

    /// Queue device `id`'s answer for `rid`, ready at `ready`.
    fn reply(&mut self, id: u8, rid: PacketId, ready: Instant) {
        let mut data = [0u8; MAX_PACKET];
        let Some(n) = self.payload(id, rid, &mut data) else {
            return;
        };
        self.send_packet(id, rid, &data[..n], ready);
    }

    /// Encode (with faults) and schedule one packet on the device-to-host line.
    fn send_packet(&mut self, id: u8, pid: PacketId, data: &[u8], ready: Instant) {
        let faults = lock(&self.faults).clone();
        if faults.silent_devices.contains(&id) {
            return;
        }
        if faults.drop_reply_rate > 0.0 && self.rng.gen_bool(faults.drop_reply_rate.min(1.0)) {
            lock(&self.stats).dropped += 1;
            return;
        }
        let mut raw = [0u8; MAX_PACKET];
        let Ok(n) = codec::build_raw(id, pid, data, &mut raw) else {
            return;
        };
        self.replies += 1;
        let every = self.corrupt_every.is_some_and(|k| self.replies % k == 0);
        let random =
            faults.corrupt_byte_rate > 0.0 && self.rng.gen_bool(faults.corrupt_byte_rate.min(1.0));
        if self.colliding {
            lock(&self.stats).collided += 1;
        }
        if every || random || self.colliding {
            // One flipped bit in the raw packet: the CRC always catches it.
            let at = self.rng.gen_range(0..n);
            let bit = self.rng.gen_range(0..8);
            raw[at] ^= 1 << bit;
            lock(&self.stats).corrupted += 1;
        }
        let mut o = Outgoing {
            due: ready,
            len: 0,
            bytes: [0; MAX_WIRE],
        };
        let Ok(len) = codec::encode_raw(&raw[..n], &mut o.bytes) else {
            return;
        };
        o.len = len;
        let mut start = ready + Duration::from_secs_f64(faults.added_latency_s.max(0.0));
        if let Some(t) = self.half_duplex_turnaround {
            start = start.max(self.rx_clock) + t;
        }
        start = start.max(self.tx_clock);
        o.due = start + self.wire(len);
        self.tx_clock = o.due;
        self.tx_queue.push_back(o);
    }

    /// Device `id`'s heartbeat is due: send its HEARTBEAT_SET packets, schedule the next.
    fn heartbeat(&mut self, id: u8, due: Instant, now: Instant) {
        let Some(state) = self.devices.get(&id).cloned() else {
            return;
        };
        let next = (state.heartbeat_hz > 0).then(|| {
            let period = Duration::from_secs_f64(1.0 / state.heartbeat_hz as f64);
            let next = due + period;
            // Fell behind by more than a period (a saturated line): restart the grid.
            if next < now {
                now + period
            } else {
                next
            }
        });
        if let Some(d) = self.devices.get_mut(&id) {
            d.next_heartbeat = next;
        }
        if self.silent(id) {
            return;
        }
        // A saturated line: the device's transmit buffer would overflow; skip this beat.
        if self.tx_clock > now + Duration::from_millis(50) {
            lock(&self.stats).dropped += 1;
            return;
        }
        for &rid in state.heartbeat_set.iter().filter(|&&b| b != 0) {
            self.reply(id, PacketId(rid), due);
        }
    }

    /// HARDWARE_STATUS_FLAGS from every device that has a flag set.
    fn status_flags(&mut self, due: Instant) {
        let flagged: Vec<u8> = lock(&self.arm)
            .devices
            .iter()
            .filter(|d| d.over_temperature || d.stalled)
            .map(|d| d.device_id)
            .collect();
        for id in flagged {
            self.reply(id, PacketId::HARDWARE_STATUS_FLAGS, due);
        }
    }
}

/// Sleep until `t`; with `precise`, the last 2 ms are spent yielding (tokio's timer may wake a
/// sleep up to about 2 ms after its deadline: its ticks are whole milliseconds, rounded up).
async fn wait_until(t: Instant, precise: bool) {
    const SLACK: Duration = Duration::from_micros(2100);
    if !precise {
        tokio::time::sleep_until(t).await;
        return;
    }
    if t > Instant::now() + SLACK {
        tokio::time::sleep_until(t - SLACK).await;
    }
    while Instant::now() < t {
        tokio::task::yield_now().await;
    }
}

/// Sleep until `t` to within a fraction of a millisecond without spinning: tokio's timer
/// (whole milliseconds, rounded up: a wake up to about 2 ms late) for all but the last 2 ms,
/// then the OS's sleep (nanosleep) on the blocking pool. Over UDP the arm's 2.5 ms turnaround
/// would otherwise come out at 3-4 ms, later than a real arm answers, and replies would miss
/// a cycle's read. With `precise`, [`wait_until`]'s yielding instead.
async fn wait_until_fine(t: Instant, precise: bool) {
    const TICK: Duration = Duration::from_millis(3);
    if precise {
        return wait_until(t, true).await;
    }
    if t > Instant::now() + TICK {
        tokio::time::sleep_until(t - TICK).await;
    }
    let rest = t.saturating_duration_since(Instant::now());
    if !rest.is_zero() {
        let _ = tokio::task::spawn_blocking(move || std::thread::sleep(rest)).await;
    }
}

mod transport;
pub use transport::{run_on_link, BplLink, BplUdpServer};
