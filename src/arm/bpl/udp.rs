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

use super::codec::{self, Mode, Packet, PacketId, BROADCAST};
use super::protocol::{
    check_joint_ids, number_string, protocol_mode, push_commands, version_string, Core, Tx,
    FIRST_BACKOFF, FT_DEVICE, POLL_IDS,
};
use crate::arm::reconnect::Reconnect;
use crate::arm::{
    ArmBus, ArmHealth, ArmMode, ArmState, BusConfig, BusError, BusStats, CommandKinds, DeviceInfo,
    JointCommand, Protocol, Transport, WatchdogMode, Wrench, MAX_JOINTS,
};

/// Receive buffer: a whole Ethernet MTU and more.
const RX_BUF: usize = 2048;
/// While the watchdog holds, its MODE packets are repeated at most this often.
const WATCHDOG_REPEAT: Duration = Duration::from_millis(100);
/// What a health poll asks every device.
const HEALTH_IDS: [PacketId; 3] = [
    PacketId::TEMPERATURE,
    PacketId::VOLTAGE,
    PacketId::HARDWARE_STATUS_FLAGS,
];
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
    core: Core,
    peer: SocketAddr,
    bind: SocketAddr,
    endpoint: String,
    link: Reconnect<UdpSocket>,
    /// Devices' replies to identify(): serial, model, firmware.
    info: [[Option<Packet>; 3]; MAX_JOINTS],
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

/// Why a reopened socket does not count yet: the probe REQUEST's way out and back.
#[derive(Debug, thiserror::Error)]
enum ProbeError {
    #[error("bind/connect: {0}")]
    Open(#[source] std::io::Error),
    #[error("{0}")]
    Encode(#[source] BusError),
    #[error("send: {0}")]
    Send(#[source] std::io::Error),
    #[error("no answer within {0:?}")]
    NoAnswer(Duration),
    #[error("recv: {0}")]
    Receive(#[source] std::io::Error),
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
        check_joint_ids(cfg)?;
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
            core: Core::new(cfg),
            peer,
            bind,
            endpoint,
            info: [[None; 3]; MAX_JOINTS],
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
        &self.core.cfg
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
            self.recv_until(sent + self.core.timeout(), Self::all_fresh)
                .await?;
            self.core.note_rtt_if_fresh(sent);
        }
        Ok(self.core.all_fresh())
    }

    /// True while the watchdog has replaced the set-points by the safe mode.
    pub fn watchdog_tripped(&self) -> bool {
        self.tripped.is_some()
    }

    fn lost(&mut self, reason: String) -> BusError {
        self.in_flight = None;
        self.core.torque_armed = [false; MAX_JOINTS];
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
            self.core.torque_armed = [false; MAX_JOINTS];
        }
        Ok(())
    }

    async fn probe(&mut self) -> Result<UdpSocket, ProbeError> {
        let sock = open_socket(self.bind, self.peer)
            .await
            .map_err(ProbeError::Open)?;
        let mut tx = Tx::new();
        let d = self.core.cfg.joints[0].device_id;
        tx.push(|o| codec::encode_request(d, &[PacketId::POSITION], o))
            .map_err(ProbeError::Encode)?;
        sock.send(tx.bytes()).await.map_err(ProbeError::Send)?;
        let deadline = tokio::time::Instant::now() + self.core.timeout();
        let mut buf = [0u8; RX_BUF];
        loop {
            match tokio::time::timeout_at(deadline, sock.recv(&mut buf)).await {
                Err(_) => return Err(ProbeError::NoAnswer(self.core.timeout())),
                Ok(Err(e)) => return Err(ProbeError::Receive(e)),
                Ok(Ok(n)) => {
                    let mut good = false;
                    let now = Instant::now();
                    let mut got = [None; 64];
                    let mut k = 0;
                    codec::split_datagram(&mut self.core.decoder, &buf[..n], |p| {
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
                self.core.stats.frames_sent += tx.frames;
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
        codec::split_datagram(&mut self.core.decoder, datagram, |p| {
            if k < got.len() {
                got[k] = Some(p);
                k += 1;
            }
        });
        for p in got[..k].iter().flatten() {
            self.absorb(p, now);
        }
    }

    /// Take in one good packet: the caches, and the devices' identities.
    fn absorb(&mut self, p: &Packet, now: Instant) {
        let joint = self.core.absorb(p, now);
        match (p.packet_id, joint) {
            (PacketId::SERIAL_NUMBER, Some(i)) => self.info[i][0] = Some(*p),
            (PacketId::MODEL_NUMBER, Some(i)) => self.info[i][1] = Some(*p),
            (PacketId::SOFTWARE_VERSION, Some(i)) => self.info[i][2] = Some(*p),
            _ => {}
        }
    }

    fn all_fresh(&self) -> bool {
        self.core.all_fresh()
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
        if self.core.cfg.force_torque {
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
        let due = self.core.ft_due();
        !self.core.cfg.force_torque && due
    }

    fn count_ft_answer(&mut self, before: Option<Instant>) {
        let answered = self.core.wrench.and_then(|w| w.stamp) != before;
        self.core.ft_answered(answered);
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
        if silent.as_secs_f64() > self.core.cfg.lost_after_s {
            return Err(self.lost(format!(
                "no reply for {:.3} s (bus.lost_after_s = {})",
                silent.as_secs_f64(),
                self.core.cfg.lost_after_s
            )));
        }
        Ok(())
    }

    /// How long since every joint was last heard of (since enabling, if later).
    fn feedback_age(&self, now: Instant) -> Duration {
        let oldest = self.core.joints[..self.core.n()]
            .iter()
            .map(|c| c.stamp.unwrap_or(self.enabled_at).max(self.enabled_at))
            .min()
            .unwrap_or(self.enabled_at);
        now.saturating_duration_since(oldest)
    }

    /// Trip or release the watchdog; true while it holds.
    fn watchdog(&mut self, now: Instant) -> bool {
        if self.core.mode != Some(ArmMode::Enabled) || self.core.cfg.watchdog_s <= 0.0 {
            self.tripped = None;
            return false;
        }
        let age = self.feedback_age(now);
        let stale = age.as_secs_f64() > self.core.cfg.watchdog_s;
        match (stale, self.tripped) {
            (true, None) => {
                log::warn!(
                    "BPL {}: no fresh feedback for {:.3} s: commanding {:?}",
                    self.endpoint,
                    age.as_secs_f64(),
                    self.core.cfg.watchdog_mode
                );
                self.tripped = Some(now - WATCHDOG_REPEAT);
                // the watchdog's mode takes every joint out of torque mode
                self.core.torque_armed = [false; MAX_JOINTS];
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
        match self.core.cfg.watchdog_mode {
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
        self.core.push_modes(self.watchdog_protocol_mode(), tx)?;
        self.tripped = Some(now);
        Ok(true)
    }

    /// One lock-step round: send `tx`, receive until `done` or `read_timeout_s`.
    async fn round(&mut self, tx: &Tx, done: impl Fn(&Self) -> bool) -> Result<(), BusError> {
        let sent = Instant::now();
        self.send(tx).await?;
        self.recv_until(sent + self.core.timeout(), done).await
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
                let missing = self.info[..self.core.n()]
                    .iter()
                    .filter(|i| i.iter().any(Option::is_none))
                    .count();
                if missing == 0 {
                    break;
                }
                self.core.stats.retries += missing as u64;
            }
            let mut tx = Tx::new();
            tx.push(|o| codec::encode_request(BROADCAST, &IDS, o))?;
            let n = self.core.n();
            self.round(&tx, |b| {
                b.info[..n].iter().all(|i| i.iter().all(Option::is_some))
            })
            .await?;
        }
        Ok(self
            .core
            .cfg
            .joints
            .iter()
            .zip(&self.info)
            .map(|(j, [sn, model, fw])| DeviceInfo {
                joint: j.name.clone(),
                device_id: j.device_id,
                serial_number: number_string(*sn),
                model: number_string(*model),
                firmware: version_string(*fw),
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
            self.core.note_rtt_if_fresh(sent);
        } else if let Some(sent) = self.in_flight.filter(|_| !self.all_fresh()) {
            // replies still missing: wait for them up to reply_wait_s after the request
            // (nothing when that is already past: the usual case, a period after the write)
            let until = sent + Duration::from_secs_f64(self.core.cfg.reply_wait_s);
            if until > Instant::now() {
                self.recv_until(until, Self::all_fresh).await?;
            }
        }
        self.in_flight = None;
        let now = Instant::now();
        self.core.stats.timeouts += self.core.stale_joints() as u64;
        self.core.fill_state(out);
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
        self.core.check_write(commands)?;
        self.ensure_open().await?;
        self.drain()?;
        let now = Instant::now();
        self.check_lost(now)?;
        let mut tx = Tx::new();
        let mut armed = self.core.torque_armed;
        if self.watchdog(now) {
            self.push_watchdog_mode(now, &mut tx)?;
            armed = self.core.torque_armed;
        } else {
            push_commands(&self.core.cfg, commands, &mut armed, &mut tx)?;
        }
        self.push_cycle_request(&mut tx)?;
        self.send(&tx).await?;
        self.core.torque_armed = armed;
        self.in_flight = Some(now);
        self.cycle_sent = Some(now);
        Ok(())
    }

    async fn set_mode(&mut self, mode: ArmMode) -> Result<(), BusError> {
        self.ensure_open().await?;
        let mut tx = Tx::new();
        self.core.push_modes(protocol_mode(mode), &mut tx)?;
        self.send(&tx).await?;
        if mode == ArmMode::Enabled && self.core.mode != Some(ArmMode::Enabled) {
            self.enabled_at = Instant::now();
        }
        self.core.mode = Some(mode);
        self.tripped = None;
        self.core.torque_armed = [false; MAX_JOINTS];
        Ok(())
    }

    fn latest_force_torque(&self) -> Option<Wrench> {
        // asked for in every cycle's datagram when the sensor is configured
        if self.core.cfg.force_torque {
            self.core.wrench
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
        let before_ft = self.core.wrench.and_then(|w| w.stamp);
        if self.cycling(Instant::now()) {
            // the cycle runs: the request rides in its next datagram, the answers come with
            // its replies (no round trip inside the cycle)
            self.health_pending = Some(HealthAsk {
                ft: ask_ft,
                ft_before: before_ft,
            });
            return Ok(self.core.health());
        }
        let mut tx = Tx::new();
        tx.push(|o| codec::encode_request(BROADCAST, &HEALTH_IDS, o))?;
        if ask_ft {
            tx.push(|o| codec::encode_request(FT_DEVICE, &[PacketId::FORCE_TORQUE], o))?;
        }
        for h in &mut self.core.health[..self.core.cfg.joints.len()] {
            h.temperature_c = None;
            h.voltage_v = None;
        }
        let n = self.core.n();
        self.round(&tx, |b| {
            b.core.health[..n]
                .iter()
                .all(|h| h.temperature_c.is_some() && h.voltage_v.is_some())
                && (!ask_ft || b.core.wrench.and_then(|w| w.stamp) != before_ft)
        })
        .await?;
        if ask_ft {
            self.count_ft_answer(before_ft);
        }
        Ok(self.core.health())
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
        self.core.command_kinds()
    }

    fn stats(&self) -> BusStats {
        self.core.stats(self.link.reconnects())
    }
}

impl Drop for BplUdpBus {
    /// Best effort, without an executor: one datagram putting every device in the safe mode.
    fn drop(&mut self) {
        let mut tx = Tx::new();
        let _ = self
            .core
            .push_modes(protocol_mode(self.core.cfg.safe_mode), &mut tx);
        let Some(sock) = self.link.port() else {
            return;
        };
        if let Err(e) = sock.try_send(tx.bytes()) {
            log::warn!("BPL {}: safe mode on drop not sent: {e}", self.endpoint);
        }
    }
}
