//! [`BplUdpBus`]: the [`ArmBus`] of a Reach arm on its Ethernet port (BPL in UDP datagrams).
//!
//! The packets are the serial ones (the same sans-I/O [`codec`]); only the carrier differs.
//! Every received datagram stands alone ([`codec::split_datagram`]): it may hold one packet or
//! several, junk between them is counted and skipped, and a partial packet at its end is
//! dropped, never joined to the next datagram.
//!
//! One datagram per control cycle goes out: [`ArmBus::write`] sends every joint's command
//! packet followed by one REQUEST to the broadcast id for POSITION, VELOCITY and CURRENT (and
//! a REQUEST of FORCE_TORQUE from 0x0D with `bus.force_torque`). The cycle is the
//! controller's: [`ArmBus::read_state`] takes the replies that have arrived since the last
//! read, waiting for the rest only until `reply_wait_s` after the request went out (which has
//! passed already unless the cycle began early); a joint not refreshed is stale, with the
//! stamp of its last reply. Only a read with no request in flight (nothing was written since the last
//! read) asks itself and waits, at most `read_timeout_s`.
//!
//! The watchdog: while the arm is enabled, when no joint has been refreshed for `watchdog_s`
//! the driver sends `watchdog_mode` (position hold or zero velocity) to every joint in place
//! of the controller's set-points (the arm would otherwise keep its last current set-point),
//! until fresh feedback returns. No reply at all for `lost_after_s` after a send, an ICMP
//! unreachable (`ECONNREFUSED`) or a send error is a lost arm: [`BusError::Disconnected`],
//! then the reconnect back-off the serial drivers use; a reopen counts only when the arm
//! answers a probe REQUEST within `read_timeout_s`.
//!
//! A cycle that commands nothing still asks ([`ArmBus::poll`]), and a health poll while the
//! cycle runs does not wait for its answers: its REQUEST rides in the next cycle's datagram
//! and [`ArmBus::health`] gives what the devices last said (temperatures, voltages and flags
//! at most a poll interval old). Only a health poll with no cycle running asks and waits.
//!
//! Torque mode (`torque_interface = "torque"`) is the serial driver's: TORQUE packets, each
//! joint's first one after a mode change (enabling, the watchdog, a reconnect, another kind of
//! command) preceded by MODE 0x30 in the same datagram.

use std::io::Read;
use std::net::SocketAddr;
use std::time::{Duration, Instant};

use tokio::net::UdpSocket;

use super::codec::{self, Decoder, Mode, Packet, PacketId, BROADCAST};
use super::driver::{
    bpl_command_kinds, health_of, number_string, parse_temperature, push_commands, BplBus,
    HealthCache, JointCache, TorqueArmed, Tx, ALL, CUR, FT_DEVICE, POLL_IDS, POS, VEL,
};
use crate::arm::reconnect::Reconnect;
use crate::arm::{
    ArmBus, ArmHealth, ArmMode, ArmState, BusConfig, BusError, BusStats, CommandKinds, DeviceInfo,
    JointCommand, JointState, Protocol, RttRing, Transport, WatchdogMode, Wrench, MAX_JOINTS,
};

/// Receive buffer: a whole Ethernet MTU and more.
const RX_BUF: usize = 2048;
/// The pause between a loss and the first reopen attempt (then doubled per failure).
const FIRST_BACKOFF: Duration = Duration::from_millis(50);
/// While the watchdog holds, its MODE packets are repeated at most this often.
const WATCHDOG_REPEAT: Duration = Duration::from_millis(100);
/// What a health poll asks every device.
const HEALTH_IDS: [PacketId; 3] = [
    PacketId::TEMPERATURE,
    PacketId::VOLTAGE,
    PacketId::HARDWARE_STATUS_FLAGS,
];
const FT_MISSES_BEFORE_BACKOFF: u32 = 3;
const FT_RETRY_EVERY: u32 = 20;
/// A write or poll this recent means the cycle runs: health polls ride in its datagrams.
const CYCLING_WITHIN: Duration = Duration::from_millis(100);

/// A health REQUEST waiting for the next cycle's datagram, or sent with one.
#[derive(Debug, Clone, Copy)]
struct HealthAsk {
    /// The F/T sensor is asked too (it is not polled with every cycle).
    ft: bool,
    /// The sensor's last reading when it was asked (a new stamp: it answered).
    ft_before: Option<Instant>,
}

/// Reach Alpha/Bravo over UDP.
pub struct BplUdpBus {
    cfg: BusConfig,
    peer: SocketAddr,
    bind: SocketAddr,
    endpoint: String,
    link: Reconnect<UdpSocket>,
    decoder: Decoder,
    joints: [JointCache; MAX_JOINTS],
    health: [HealthCache; MAX_JOINTS],
    /// Devices' replies to identify(): serial, model, firmware.
    info: [[Option<Packet>; 3]; MAX_JOINTS],
    wrench: Option<Wrench>,
    ft_misses: u32,
    ft_calls: u32,
    stats: BusStats,
    rtt: RttRing,
    mode: Option<ArmMode>,
    /// Joints put in torque mode (MODE 0x30) since their last mode change.
    torque_armed: TorqueArmed,
    /// When the cycle request now in flight was sent (None: nothing written since the read).
    in_flight: Option<Instant>,
    /// The first send not yet followed by any reply (None: every send was answered).
    unanswered_since: Option<Instant>,
    /// The moment the arm was last enabled (the watchdog's reference before any reply).
    enabled_at: Instant,
    /// The watchdog holds the arm (and when it last sent its MODE packets).
    tripped: Option<Instant>,
    /// The last cycle datagram (a write or a poll): while recent, health polls do not wait.
    cycle_sent: Option<Instant>,
    /// A health request for the next cycle datagram.
    health_pending: Option<HealthAsk>,
    /// A health request sent with a cycle datagram, not yet accounted for.
    health_sent: Option<HealthAsk>,
}

fn io_err(endpoint: &str, source: std::io::Error) -> BusError {
    BusError::Io {
        port: endpoint.to_owned(),
        source,
    }
}

async fn open_socket(bind: SocketAddr, peer: SocketAddr) -> std::io::Result<UdpSocket> {
    let s = UdpSocket::bind(bind).await?;
    s.connect(peer).await?;
    Ok(s)
}

impl BplUdpBus {
    /// Bind the local socket and aim it at the arm. Opening never moves the arm and does not
    /// wait for it: an arm that never answers shows as stale joints, then as lost.
    pub async fn open(cfg: &BusConfig) -> Result<Self, BusError> {
        cfg.validate()
            .map_err(|e| BusError::Config(e.to_string()))?;
        if cfg.protocol != Protocol::Bpl || cfg.transport != Transport::Udp {
            return Err(BusError::Config(
                "bus.transport: the BPL UDP driver needs protocol = \"bpl\", transport = \"udp\""
                    .into(),
            ));
        }
        if let Some(j) = cfg.joints.iter().find(|j| j.device_id == BROADCAST) {
            return Err(BusError::Config(format!(
                "bus.joints: joint {} uses the broadcast id {BROADCAST:#04x}",
                j.name
            )));
        }
        let peer = cfg
            .udp_address()
            .map_err(|e| BusError::Config(e.to_string()))?;
        let bind = cfg
            .udp_bind()
            .map_err(|e| BusError::Config(e.to_string()))?;
        let endpoint = cfg.endpoint();
        let sock = open_socket(bind, peer)
            .await
            .map_err(|e| io_err(&endpoint, e))?;
        let now = Instant::now();
        Ok(Self {
            link: Reconnect::new(
                sock,
                &endpoint,
                "BPL/UDP",
                FIRST_BACKOFF,
                Reconnect::<UdpSocket>::max_of(cfg),
            ),
            cfg: cfg.clone(),
            peer,
            bind,
            endpoint,
            decoder: Decoder::new(),
            joints: [JointCache::default(); MAX_JOINTS],
            health: [HealthCache::default(); MAX_JOINTS],
            info: [[None; 3]; MAX_JOINTS],
            wrench: None,
            ft_misses: 0,
            ft_calls: 0,
            stats: BusStats::default(),
            rtt: RttRing::new(),
            mode: None,
            torque_armed: [false; MAX_JOINTS],
            in_flight: None,
            unanswered_since: None,
            enabled_at: now,
            tripped: None,
            cycle_sent: None,
            health_pending: None,
            health_sent: None,
        })
    }

    pub fn config(&self) -> &BusConfig {
        &self.cfg
    }

    /// The local address the socket is bound to (None while lost).
    pub fn local_addr(&mut self) -> Option<SocketAddr> {
        self.link.port().and_then(|s| s.local_addr().ok())
    }

    pub fn is_connected(&self) -> bool {
        self.link.is_open()
    }

    /// Wait for the replies to the request in flight until every joint is fresh or
    /// `read_timeout_s` after it was sent (a lock-step host, a benchmark; a control loop on
    /// its own clock just reads). Returns whether every joint is fresh.
    pub async fn settle(&mut self) -> Result<bool, BusError> {
        if let Some(sent) = self.in_flight {
            self.recv_until(sent + self.timeout(), Self::all_fresh)
                .await?;
            if self.all_fresh() {
                let last = self.joints[..self.n()].iter().filter_map(|c| c.stamp).max();
                if let Some(t) = last {
                    self.rtt
                        .push(t.saturating_duration_since(sent).as_secs_f64());
                }
            }
        }
        Ok(self.all_fresh())
    }

    /// True while the watchdog has replaced the set-points by the safe mode.
    pub fn watchdog_tripped(&self) -> bool {
        self.tripped.is_some()
    }

    fn n(&self) -> usize {
        self.cfg.joints.len()
    }

    fn timeout(&self) -> Duration {
        Duration::from_secs_f64(self.cfg.read_timeout_s)
    }

    fn joint_index(&self, device_id: u8) -> Option<usize> {
        self.cfg
            .joints
            .iter()
            .position(|j| j.device_id == device_id)
    }

    fn lost(&mut self, reason: String) -> BusError {
        self.in_flight = None;
        self.torque_armed = [false; MAX_JOINTS];
        self.link.lose(Instant::now(), reason)
    }

    /// Reopen a lost socket when its back-off has run out: bind, aim, and ask the first
    /// joint for its position; only an answer within `read_timeout_s` counts as reopened.
    async fn ensure_open(&mut self) -> Result<(), BusError> {
        let now = Instant::now();
        match self.link.wait(now) {
            None => return Ok(()),
            Some(left) if !left.is_zero() => {
                return self
                    .link
                    .ensure(now, || Err::<UdpSocket, &str>("not due"))
                    .map(|_| ())
            }
            Some(_) => {}
        }
        let probe = self.probe().await;
        let reopened = self.link.ensure(Instant::now(), || probe)?;
        if reopened {
            self.unanswered_since = None;
            self.in_flight = None;
            self.torque_armed = [false; MAX_JOINTS];
        }
        Ok(())
    }

    async fn probe(&mut self) -> Result<UdpSocket, String> {
        let sock = open_socket(self.bind, self.peer)
            .await
            .map_err(|e| format!("bind/connect: {e}"))?;
        let mut tx = Tx::new();
        let d = self.cfg.joints[0].device_id;
        tx.push(|o| codec::encode_request(d, &[PacketId::POSITION], o))
            .map_err(|e| e.to_string())?;
        sock.send(tx.bytes())
            .await
            .map_err(|e| format!("send: {e}"))?;
        let deadline = tokio::time::Instant::now() + self.timeout();
        let mut buf = [0u8; RX_BUF];
        loop {
            match tokio::time::timeout_at(deadline, sock.recv(&mut buf)).await {
                Err(_) => return Err(format!("no answer within {:?}", self.timeout())),
                Ok(Err(e)) => return Err(format!("recv: {e}")),
                Ok(Ok(n)) => {
                    let mut good = false;
                    let now = Instant::now();
                    let mut got = [None; 64];
                    let mut k = 0;
                    codec::split_datagram(&mut self.decoder, &buf[..n], |p| {
                        if k < got.len() {
                            got[k] = Some(p);
                            k += 1;
                        }
                    });
                    for p in got[..k].iter().flatten() {
                        good = true;
                        self.absorb(p, now);
                    }
                    if good {
                        return Ok(sock);
                    }
                }
            }
        }
    }

    /// One datagram out; a send error is a lost arm.
    async fn send(&mut self, tx: &Tx) -> Result<(), BusError> {
        if tx.len == 0 {
            return Ok(());
        }
        let Some(sock) = self.link.port() else {
            return Err(self.lost("socket not open".into()));
        };
        match sock.send(tx.bytes()).await {
            Ok(_) => {
                self.stats.frames_sent += tx.frames;
                self.unanswered_since.get_or_insert_with(Instant::now);
                Ok(())
            }
            Err(e) => Err(self.lost(format!("send: {e}"))),
        }
    }

    fn ingest(&mut self, datagram: &[u8], now: Instant) {
        self.unanswered_since = None;
        let mut got = [None; 64];
        let mut k = 0;
        codec::split_datagram(&mut self.decoder, datagram, |p| {
            if k < got.len() {
                got[k] = Some(p);
                k += 1;
            }
        });
        for p in got[..k].iter().flatten() {
            self.absorb(p, now);
        }
    }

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
            (PacketId::SERIAL_NUMBER, Some(i), _) => self.info[i][0] = Some(*p),
            (PacketId::MODEL_NUMBER, Some(i), _) => self.info[i][1] = Some(*p),
            (PacketId::SOFTWARE_VERSION, Some(i), _) => self.info[i][2] = Some(*p),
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

    fn all_fresh(&self) -> bool {
        self.joints[..self.n()].iter().all(|c| c.fresh == ALL)
    }

    /// Take every datagram already queued, without waiting. The receive is the socket's own
    /// non-blocking call, not tokio's `try_recv`: that one answers "would block" from the
    /// readiness tokio's reactor last saw, without asking the socket, and the cycle's thread
    /// sleeps through the last milliseconds before its deadline without running the reactor
    /// ([`sleep_until_fine`](crate::runtime::clock::sleep_until_fine)). Replies that came in
    /// that sleep were left for the next cycle: 12-20 % of the cycles at 200 Hz read joints
    /// stale whose replies had been waiting in the socket for 2 ms.
    fn drain(&mut self) -> Result<(), BusError> {
        let mut buf = [0u8; RX_BUF];
        loop {
            let Some(sock) = self.link.port() else {
                return Err(self.lost("socket not open".into()));
            };
            match (&*socket2::SockRef::from(&*sock)).read(&mut buf) {
                Ok(n) => self.ingest(&buf[..n], Instant::now()),
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return Ok(()),
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(self.lost(format!("receive: {e}"))),
            }
        }
    }

    /// Receive until `done` holds or `deadline`.
    async fn recv_until(
        &mut self,
        deadline: Instant,
        done: impl Fn(&Self) -> bool,
    ) -> Result<(), BusError> {
        let mut buf = [0u8; RX_BUF];
        loop {
            if done(self) {
                return Ok(());
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(());
            }
            let Some(sock) = self.link.port() else {
                return Err(self.lost("socket not open".into()));
            };
            match tokio::time::timeout(deadline - now, sock.recv(&mut buf)).await {
                Err(_) => return Ok(()),
                Ok(Ok(n)) => self.ingest(&buf[..n], Instant::now()),
                Ok(Err(e)) => return Err(self.lost(format!("receive: {e}"))),
            }
        }
    }

    /// The cycle's request packets: state of every device, and the F/T sensor if configured;
    /// a health request waiting for a cycle goes with them.
    fn push_cycle_request(&mut self, tx: &mut Tx) -> Result<(), BusError> {
        tx.push(|o| codec::encode_request(BROADCAST, &POLL_IDS, o))?;
        if self.cfg.force_torque {
            tx.push(|o| codec::encode_request(FT_DEVICE, &[PacketId::FORCE_TORQUE], o))?;
        }
        if let Some(ask) = self.health_pending.take() {
            tx.push(|o| codec::encode_request(BROADCAST, &HEALTH_IDS, o))?;
            if ask.ft {
                tx.push(|o| codec::encode_request(FT_DEVICE, &[PacketId::FORCE_TORQUE], o))?;
            }
            self.health_sent = Some(ask);
        }
        Ok(())
    }

    /// Whether the F/T sensor is asked with this health poll (when it is not configured and
    /// not a joint: found by asking, then asked less often after repeated silence).
    fn health_asks_ft(&mut self) -> bool {
        self.ft_calls = self.ft_calls.wrapping_add(1);
        !self.cfg.force_torque
            && self.joint_index(FT_DEVICE).is_none()
            && (self.ft_misses < FT_MISSES_BEFORE_BACKOFF || self.ft_calls % FT_RETRY_EVERY == 0)
    }

    fn count_ft_answer(&mut self, before: Option<Instant>) {
        if self.wrench.and_then(|w| w.stamp) != before {
            self.ft_misses = 0;
        } else {
            self.ft_misses = self.ft_misses.saturating_add(1);
        }
    }

    /// Whether the control cycle is running (it sent a datagram within [`CYCLING_WITHIN`]).
    fn cycling(&self, now: Instant) -> bool {
        self.cycle_sent
            .is_some_and(|t| now.saturating_duration_since(t) < CYCLING_WITHIN)
    }

    /// Sent to, and no reply for `lost_after_s`: the arm is gone.
    fn check_lost(&mut self, now: Instant) -> Result<(), BusError> {
        let Some(since) = self.unanswered_since else {
            return Ok(());
        };
        let silent = now.saturating_duration_since(since);
        if silent.as_secs_f64() > self.cfg.lost_after_s {
            return Err(self.lost(format!(
                "no reply for {:.3} s (bus.lost_after_s = {})",
                silent.as_secs_f64(),
                self.cfg.lost_after_s
            )));
        }
        Ok(())
    }

    /// How long since every joint was last heard of (since enabling, if later).
    fn feedback_age(&self, now: Instant) -> Duration {
        let oldest = self.joints[..self.n()]
            .iter()
            .map(|c| c.stamp.unwrap_or(self.enabled_at).max(self.enabled_at))
            .min()
            .unwrap_or(self.enabled_at);
        now.saturating_duration_since(oldest)
    }

    /// Trip or release the watchdog; true while it holds.
    fn watchdog(&mut self, now: Instant) -> bool {
        if self.mode != Some(ArmMode::Enabled) || self.cfg.watchdog_s <= 0.0 {
            self.tripped = None;
            return false;
        }
        let age = self.feedback_age(now);
        let stale = age.as_secs_f64() > self.cfg.watchdog_s;
        match (stale, self.tripped) {
            (true, None) => {
                log::warn!(
                    "BPL {}: no fresh feedback for {:.3} s: commanding {:?}",
                    self.endpoint,
                    age.as_secs_f64(),
                    self.cfg.watchdog_mode
                );
                self.tripped = Some(now - WATCHDOG_REPEAT);
                // the watchdog's mode takes every joint out of torque mode
                self.torque_armed = [false; MAX_JOINTS];
            }
            (false, Some(_)) => {
                log::info!("BPL {}: feedback back, watchdog released", self.endpoint);
                self.tripped = None;
            }
            _ => {}
        }
        self.tripped.is_some()
    }

    fn watchdog_protocol_mode(&self) -> Mode {
        match self.cfg.watchdog_mode {
            WatchdogMode::PositionHold => Mode::PositionHold,
            WatchdogMode::ZeroVelocity => Mode::ZeroVelocity,
        }
    }

    /// The watchdog's MODE packets, when due (true if pushed).
    fn push_watchdog_mode(&mut self, now: Instant, tx: &mut Tx) -> Result<bool, BusError> {
        let Some(last) = self.tripped else {
            return Ok(false);
        };
        if now.saturating_duration_since(last) < WATCHDOG_REPEAT {
            return Ok(false);
        }
        let m = self.watchdog_protocol_mode();
        for j in &self.cfg.joints {
            let d = j.device_id;
            tx.push(|o| codec::encode_mode(d, m, o))?;
        }
        self.tripped = Some(now);
        Ok(true)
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

    /// One lock-step round: send `tx`, receive until `done` or `read_timeout_s`.
    async fn round(&mut self, tx: &Tx, done: impl Fn(&Self) -> bool) -> Result<(), BusError> {
        let sent = Instant::now();
        self.send(tx).await?;
        self.recv_until(sent + self.timeout(), done).await
    }
}

impl ArmBus for BplUdpBus {
    async fn identify(&mut self) -> Result<Vec<DeviceInfo>, BusError> {
        self.ensure_open().await?;
        const IDS: [PacketId; 3] = [
            PacketId::SERIAL_NUMBER,
            PacketId::MODEL_NUMBER,
            PacketId::SOFTWARE_VERSION,
        ];
        self.info = [[None; 3]; MAX_JOINTS];
        for attempt in 0..2 {
            if attempt > 0 {
                let missing = self.info[..self.n()]
                    .iter()
                    .filter(|i| i.iter().any(Option::is_none))
                    .count();
                if missing == 0 {
                    break;
                }
                self.stats.retries += missing as u64;
            }
            let mut tx = Tx::new();
            tx.push(|o| codec::encode_request(BROADCAST, &IDS, o))?;
            let n = self.n();
            self.round(&tx, |b| {
                b.info[..n].iter().all(|i| i.iter().all(Option::is_some))
            })
            .await?;
        }
        Ok(self
            .cfg
            .joints
            .iter()
            .zip(&self.info)
            .map(|(j, [sn, model, fw])| DeviceInfo {
                joint: j.name.clone(),
                device_id: j.device_id,
                serial_number: number_string(*sn),
                model: number_string(*model),
                firmware: fw
                    .and_then(|p| codec::parse_software_version(p.data()))
                    .map(|[a, b, c]| format!("{a}.{b}.{c}")),
            })
            .collect())
    }

    async fn read_state(&mut self, out: &mut ArmState) -> Result<(), BusError> {
        self.ensure_open().await?;
        self.drain()?;
        if self.in_flight.is_none() {
            // Nothing written since the last read: ask now and wait (bounded).
            let mut tx = Tx::new();
            self.push_cycle_request(&mut tx)?;
            let sent = Instant::now();
            self.round(&tx, Self::all_fresh).await?;
            if self.all_fresh() {
                let last = self.joints[..self.n()].iter().filter_map(|c| c.stamp).max();
                if let Some(t) = last {
                    self.rtt
                        .push(t.saturating_duration_since(sent).as_secs_f64());
                }
            }
        } else if let Some(sent) = self.in_flight.filter(|_| !self.all_fresh()) {
            // replies still missing: wait for them up to reply_wait_s after the request
            // (nothing when that is already past: the usual case, a period after the write)
            let until = sent + Duration::from_secs_f64(self.cfg.reply_wait_s);
            if until > Instant::now() {
                self.recv_until(until, Self::all_fresh).await?;
            }
        }
        self.in_flight = None;
        let now = Instant::now();
        let stale = self.joints[..self.n()]
            .iter()
            .filter(|c| c.fresh != ALL)
            .count();
        self.stats.timeouts += stale as u64;
        self.fill_state(out);
        self.check_lost(now)?;
        if self.watchdog(now) {
            let mut tx = Tx::new();
            if self.push_watchdog_mode(now, &mut tx)? {
                self.push_cycle_request(&mut tx)?;
                self.send(&tx).await?;
                self.in_flight = Some(now);
            }
        }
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
        let any = commands.iter().any(|c| !matches!(c, JointCommand::None));
        if any && self.mode != Some(ArmMode::Enabled) {
            let i = commands
                .iter()
                .position(|c| !matches!(c, JointCommand::None))
                .unwrap_or(0);
            return Err(BusError::Unsupported {
                joint: self.cfg.joints[i].name.clone(),
                what: format!(
                    "commands while the arm is in {:?} mode (set_mode(Enabled) first)",
                    self.mode
                ),
            });
        }
        self.ensure_open().await?;
        self.drain()?;
        let now = Instant::now();
        self.check_lost(now)?;
        let mut tx = Tx::new();
        let mut armed = self.torque_armed;
        if self.watchdog(now) {
            self.push_watchdog_mode(now, &mut tx)?;
            armed = self.torque_armed;
        } else {
            push_commands(&self.cfg, commands, &mut armed, &mut tx)?;
        }
        self.push_cycle_request(&mut tx)?;
        self.send(&tx).await?;
        self.torque_armed = armed;
        self.in_flight = Some(now);
        self.cycle_sent = Some(now);
        Ok(())
    }

    async fn set_mode(&mut self, mode: ArmMode) -> Result<(), BusError> {
        self.ensure_open().await?;
        let m = BplBus::protocol_mode(mode);
        let mut tx = Tx::new();
        for j in &self.cfg.joints {
            let d = j.device_id;
            tx.push(|o| codec::encode_mode(d, m, o))?;
        }
        self.send(&tx).await?;
        if mode == ArmMode::Enabled && self.mode != Some(ArmMode::Enabled) {
            self.enabled_at = Instant::now();
        }
        self.mode = Some(mode);
        self.tripped = None;
        self.torque_armed = [false; MAX_JOINTS];
        Ok(())
    }

    fn latest_force_torque(&self) -> Option<Wrench> {
        // asked for in every cycle's datagram when the sensor is configured
        if self.cfg.force_torque {
            self.wrench
        } else {
            None
        }
    }

    async fn health(&mut self) -> Result<ArmHealth, BusError> {
        self.ensure_open().await?;
        if let Some(ask) = self.health_sent.take() {
            if ask.ft {
                self.count_ft_answer(ask.ft_before);
            }
        }
        let ask_ft = self.health_asks_ft();
        let before_ft = self.wrench.and_then(|w| w.stamp);
        if self.cycling(Instant::now()) {
            // the cycle runs: the request rides in its next datagram, the answers come with
            // its replies (no round trip inside the cycle)
            self.health_pending = Some(HealthAsk {
                ft: ask_ft,
                ft_before: before_ft,
            });
            return Ok(health_of(&self.cfg, &self.health, self.wrench));
        }
        let mut tx = Tx::new();
        tx.push(|o| codec::encode_request(BROADCAST, &HEALTH_IDS, o))?;
        if ask_ft {
            tx.push(|o| codec::encode_request(FT_DEVICE, &[PacketId::FORCE_TORQUE], o))?;
        }
        for h in &mut self.health[..self.cfg.joints.len()] {
            h.temperature_c = None;
            h.voltage_v = None;
        }
        let n = self.n();
        self.round(&tx, |b| {
            b.health[..n]
                .iter()
                .all(|h| h.temperature_c.is_some() && h.voltage_v.is_some())
                && (!ask_ft || b.wrench.and_then(|w| w.stamp) != before_ft)
        })
        .await?;
        if ask_ft {
            self.count_ft_answer(before_ft);
        }
        Ok(health_of(&self.cfg, &self.health, self.wrench))
    }

    async fn poll(&mut self) -> Result<(), BusError> {
        if self.in_flight.is_some() || !self.link.is_open() {
            return Ok(());
        }
        self.drain()?;
        let now = Instant::now();
        self.check_lost(now)?;
        let mut tx = Tx::new();
        self.push_cycle_request(&mut tx)?;
        self.send(&tx).await?;
        self.in_flight = Some(now);
        self.cycle_sent = Some(now);
        Ok(())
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

impl Drop for BplUdpBus {
    /// Best effort, without an executor: one datagram putting every device in the safe mode.
    fn drop(&mut self) {
        let safe = BplBus::protocol_mode(self.cfg.safe_mode);
        let mut tx = Tx::new();
        for j in &self.cfg.joints {
            let d = j.device_id;
            let _ = tx.push(|o| codec::encode_mode(d, safe, o));
        }
        let Some(sock) = self.link.port() else {
            return;
        };
        if let Err(e) = sock.try_send(tx.bytes()) {
            log::warn!("BPL {}: safe mode on drop not sent: {e}", self.endpoint);
        }
    }
}
