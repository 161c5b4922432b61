//! [`DxlBus`]: an [`ArmBus`] for a chain of Dynamixel X-series servos on one serial line.
//!
//! One control cycle is one SYNC_READ of Present Current, Velocity and Position (addresses
//! 126..136, 10 bytes) for every servo and one SYNC_WRITE per command kind in use (Goal
//! Current 102, Goal Velocity 104, Goal Position 116): with one kind, one SYNC_WRITE.
//!
//! - Command kinds: current, velocity and position are all supported, per joint. A servo's
//!   Operating Mode follows the kind it is commanded with (0 current, 1 velocity, 3 position);
//!   a switch is torque off -> write the mode -> the goal -> torque on, each confirmed by the
//!   servo's status reply.
//! - Modes: `Enabled` = torque on in the operating mode of the joint's last commands (position
//!   mode holding the present position when none came yet), each with a neutral goal written
//!   before the torque goes on (0 A, 0 rad/s or the present position); `Disabled` and
//!   `Passive` = torque off; `Hold` = position mode holding the present position. `write`
//!   acts only while `Enabled`: in the other (safe) modes commands are dropped.
//! - Units: position 4096 ticks per turn with tick 2048 = 0 rad (the centre of the single-turn
//!   range; [`BusJoint`]'s offset moves the zero anywhere else), velocity 0.229 rpm per unit,
//!   current 2.69 mA per unit (XM430), all signed. Conversion lives in [`super::codec`].
//! - Every wait is bounded: the reply deadline is `read_timeout_s` plus the wire time of the
//!   expected replies at the configured baud. A servo missing from a SYNC_READ's replies is
//!   marked stale (its last values are kept with their old stamp, never passed off as new) and
//!   counted as a timeout. Bytes already waiting before a request (late replies) are dropped.
//! - `reply_spin_s` > 0 (default 0): each reply wait first spins on non-blocking reads for
//!   that long (within the deadline), then sleeps on the port. It keeps a core busy while
//!   replies are awaited; it is for hosts where waking a sleeping thread costs more than the
//!   replies take (see the `dxl_rate` example for the trade).
//! - A disconnect (read `Ok(0)`, an I/O error, the device gone) drops the port and returns
//!   [`BusError::Disconnected`]; later calls reopen it with exponential back-off (20 ms
//!   after the loss, the pause doubling per failed attempt up to `reconnect_backoff_max_s`; the
//!   policy both drivers share, in `arm::reconnect`), counting reconnects. The servos' modes are then re-checked.
//! - Dropping the driver leaves the arm in `safe_mode`, best effort and without waiting:
//!   `Passive` = torque off; `Hold` = position mode holding the last positions read (torque
//!   off when they are not known).

use std::time::{Duration, Instant};

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio_serial::SerialStream;

use super::codec::{self, addr, mode, Decoder, Event, Frame, Packet, PresentCvp};
use crate::arm::reconnect::{write_unawaited, Reconnect};
use crate::arm::{
    ArmBus, ArmHealth, ArmMode, ArmState, BusConfig, BusError, BusJoint, BusStats, CommandKinds,
    DeviceHealth, DeviceInfo, JointCommand, JointState, RttRing, MAX_JOINTS,
};

/// The pause between a disconnect and the first reopen attempt (then doubled per failure).
const BACKOFF_MIN: Duration = Duration::from_millis(20);

/// What the driver knows of one servo (None = unknown, e.g. after a reconnect).
#[derive(Debug, Clone, Copy, Default)]
struct ServoKnown {
    operating_mode: Option<u8>,
    torque: Option<bool>,
}

fn op_mode_of(c: &JointCommand) -> Option<u8> {
    match c {
        JointCommand::Current(_) => Some(mode::CURRENT),
        JointCommand::Velocity(_) => Some(mode::VELOCITY),
        JointCommand::Position(_) => Some(mode::POSITION),
        // refused by `write` before this is asked
        JointCommand::Torque(_) | JointCommand::None => None,
    }
}

/// A Dynamixel Protocol 2.0 bus.
pub struct DxlBus {
    cfg: BusConfig,
    read_timeout: Duration,
    link: Reconnect<SerialStream>,
    decoder: Decoder,
    stats: BusStats,
    rtt: RttRing,
    mode: ArmMode,
    known: [ServoKnown; MAX_JOINTS],
    /// The operating mode of each joint's last command.
    wanted: [Option<u8>; MAX_JOINTS],
    last: [JointState; MAX_JOINTS],
    /// How long a reply wait spins on non-blocking reads before it sleeps (zero: never);
    /// `reply_spin_s`.
    reply_spin: Duration,
    rx: [u8; 512],
    /// When the state's SYNC_READ went out ahead of the next read (with the last write or
    /// poll), its replies not taken yet; any other request drains them and clears this.
    prefetched: Option<Instant>,
}

fn is_gone(e: &std::io::Error) -> bool {
    !matches!(
        e.kind(),
        std::io::ErrorKind::Interrupted | std::io::ErrorKind::WouldBlock
    )
}

impl DxlBus {
    /// Open the port. Opening does not move the arm (it does not even talk to it).
    pub fn open(cfg: &BusConfig) -> Result<Self, BusError> {
        cfg.validate()
            .map_err(|e| BusError::Config(e.to_string()))?;
        if cfg.protocol != crate::arm::Protocol::Dxl {
            return Err(BusError::Config(
                "bus.protocol: DxlBus needs \"dxl\"".into(),
            ));
        }
        if let Some(j) = cfg.joints.iter().find(|j| j.device_id > codec::MAX_ID) {
            return Err(BusError::Config(format!(
                "bus.joints: joint {} device_id {} is above {}",
                j.name,
                j.device_id,
                codec::MAX_ID
            )));
        }
        Ok(Self {
            cfg: cfg.clone(),
            read_timeout: Duration::from_secs_f64(cfg.read_timeout_s),
            link: Reconnect::open(cfg, "dynamixel", BACKOFF_MIN)?,
            decoder: Decoder::new(),
            stats: BusStats::default(),
            rtt: RttRing::new(),
            mode: ArmMode::Disabled,
            known: [ServoKnown::default(); MAX_JOINTS],
            wanted: [None; MAX_JOINTS],
            last: [JointState::default(); MAX_JOINTS],
            reply_spin: Duration::from_secs_f64(cfg.reply_spin_s),
            rx: [0; 512],
            prefetched: None,
        })
    }

    fn n(&self) -> usize {
        self.cfg.joints.len()
    }

    fn joint(&self, i: usize) -> &BusJoint {
        &self.cfg.joints[i]
    }

    /// Wire time of `bytes` bytes at the configured baud (10 bits per byte).
    fn wire_time(&self, bytes: usize) -> Duration {
        Duration::from_secs_f64(bytes as f64 * 10.0 / self.cfg.baud as f64)
    }

    /// The port went away: drop it (reopened with back-off by later calls) and forget what
    /// the servos were doing.
    fn disconnected(&mut self, reason: String) -> BusError {
        self.decoder.reset();
        self.known = [ServoKnown::default(); MAX_JOINTS];
        self.link.lose(Instant::now(), reason)
    }

    /// The open port, reopening it (with back-off) if it was lost.
    fn ensure_port(&mut self) -> Result<(), BusError> {
        if self.link.reopen_if_due(&self.cfg)? {
            self.decoder.reset();
        }
        Ok(())
    }

    /// Drop whatever is already waiting (late replies); count what was wrong in it.
    fn drain(&mut self) -> Result<(), BusError> {
        loop {
            let Some(port) = self.link.port() else {
                return Ok(());
            };
            match port.try_read(&mut self.rx) {
                Ok(0) => return Err(self.disconnected("end of file".into())),
                Ok(n) => self.decoder.push(&self.rx[..n], |_| {}),
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(self.disconnected(format!("read: {e}"))),
            }
        }
        self.decoder.reset();
        Ok(())
    }

    async fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        // a state request sent ahead: its replies first (the bus is the servos' until they are
        // out), then the drain below drops them
        self.settle_prefetch().await;
        self.ensure_port()?;
        self.drain()?;
        let limit = self.read_timeout + self.wire_time(frame.len());
        let Some(port) = self.link.port() else {
            return Err(self.disconnected("port closed".into()));
        };
        let res =
            tokio::time::timeout(limit, AsyncWriteExt::write_all(port, frame.as_bytes())).await;
        match res {
            Ok(Ok(())) => {
                self.stats.frames_sent += 1;
                Ok(())
            }
            Ok(Err(e)) => Err(self.disconnected(format!("write: {e}"))),
            Err(_) => Err(self.disconnected("write did not complete in time".into())),
        }
    }

    /// Read until `on_packet` says it has all it wants (returns true) or `deadline` passes.
    /// Returns whether it completed.
    async fn receive(
        &mut self,
        deadline: Instant,
        mut on_packet: impl FnMut(&Packet) -> bool,
    ) -> Result<bool, BusError> {
        let mut done = false;
        // Events already buffered first.
        while let Some(ev) = self.decoder.next_event() {
            if let Event::Packet(p) = ev {
                self.stats.frames_received += 1;
                done |= on_packet(&p);
            }
        }
        // The bounded busy-wait: non-blocking reads in a spin loop until then.
        let spin_end =
            (!self.reply_spin.is_zero()).then(|| (Instant::now() + self.reply_spin).min(deadline));
        while !done {
            let Some(port) = self.link.port() else {
                return Err(self.disconnected("port closed".into()));
            };
            let res = match spin_end {
                Some(end) if Instant::now() < end => match port.try_read(&mut self.rx) {
                    Err(e) if !is_gone(&e) => {
                        std::hint::spin_loop();
                        continue;
                    }
                    r => r,
                },
                _ => match tokio::time::timeout_at(
                    deadline.into(),
                    AsyncReadExt::read(port, &mut self.rx),
                )
                .await
                {
                    Err(_elapsed) => return Ok(false),
                    Ok(r) => r,
                },
            };
            let n = match res {
                Ok(0) => return Err(self.disconnected("end of file".into())),
                Ok(n) => n,
                Err(e) if is_gone(&e) => return Err(self.disconnected(format!("read: {e}"))),
                Err(_) => continue,
            };
            let Self {
                decoder, stats, rx, ..
            } = self;
            decoder.push(&rx[..n], |ev| {
                if let Event::Packet(p) = ev {
                    stats.frames_received += 1;
                    if !done {
                        done |= on_packet(&p);
                    }
                }
            });
        }
        Ok(true)
    }

    /// The state's SYNC_READ (present current, velocity and position of every joint).
    fn state_request(&self) -> Result<(Frame, usize), BusError> {
        let n = self.n();
        let mut ids = [0u8; MAX_JOINTS];
        for (k, j) in self.cfg.joints.iter().enumerate() {
            ids[k] = j.device_id;
        }
        let frame = codec::sync_read(addr::PRESENT_CURRENT, codec::PRESENT_CVP_LEN, &ids[..n])
            .map_err(|e| BusError::Config(format!("cannot encode SYNC_READ: {e}")))?;
        Ok((frame, n))
    }

    /// Send the state's SYNC_READ now, for the next [`ArmBus::read_state`] to take the replies
    /// without asking and waiting.
    async fn prefetch_state(&mut self) -> Result<(), BusError> {
        let (frame, _) = self.state_request()?;
        self.send(&frame).await?;
        self.prefetched = Some(Instant::now());
        Ok(())
    }

    /// When the state's replies to a request sent at `t0` are due at the latest: the read
    /// timeout after the request and the replies on the wire, and at least the replies' wire
    /// time from now (they may still be coming).
    fn prefetch_deadline(&self, t0: Instant, n: usize) -> Instant {
        let replies = self.wire_time(n * (codec::OVERHEAD + 11));
        (t0 + self.read_timeout + replies + self.wire_time(codec::OVERHEAD + 4 + n))
            .max(Instant::now() + replies)
    }

    /// Wait out the replies of a state request sent ahead (another request must not go out
    /// while the servos answer on a half-duplex bus); they are dropped.
    async fn settle_prefetch(&mut self) {
        let Some(t0) = self.prefetched.take() else {
            return;
        };
        let n = self.n();
        let deadline = self.prefetch_deadline(t0, n);
        let mut count = 0;
        if let Err(e) = self
            .receive(deadline, |p| {
                count += usize::from(p.is_status());
                count >= n
            })
            .await
        {
            log::debug!("dynamixel: the state's replies were not all in: {e}");
        }
    }

    fn deadline_for(&self, reply_bytes: usize) -> Instant {
        Instant::now() + self.read_timeout + self.wire_time(reply_bytes)
    }

    /// One request to joint `i` and its status reply. `Ok(None)` when it did not answer in
    /// time (counted).
    async fn transact(
        &mut self,
        i: usize,
        frame: &Frame,
        reply_data: usize,
    ) -> Result<Option<Packet>, BusError> {
        let id = self.joint(i).device_id;
        let t0 = Instant::now();
        self.send(frame).await?;
        let deadline = t0 + self.read_timeout + self.wire_time(frame.len() + 11 + reply_data);
        let mut reply = None;
        let complete = self
            .receive(deadline, |p| {
                if p.is_status() && p.id == id {
                    reply = Some(p.clone());
                    true
                } else {
                    false
                }
            })
            .await?;
        if complete {
            self.rtt.push(t0.elapsed().as_secs_f64());
        } else {
            self.stats.timeouts += 1;
        }
        Ok(reply)
    }

    fn timeout_error(&self, i: usize) -> BusError {
        let j = self.joint(i);
        BusError::Timeout {
            joint: j.name.clone(),
            device_id: j.device_id,
            timeout: self.read_timeout,
        }
    }

    fn device_error(&self, i: usize, reason: String) -> BusError {
        let j = self.joint(i);
        BusError::Device {
            joint: j.name.clone(),
            device_id: j.device_id,
            reason,
        }
    }

    /// Check a status reply's ERR byte: the code must be 0 (the alert bit alone is reported
    /// by `health`).
    fn check_status(&self, i: usize, p: &Packet) -> Result<(), BusError> {
        let err = p.status_error().unwrap_or(0);
        if err & 0x7F != 0 {
            return Err(self.device_error(i, codec::describe_err(err)));
        }
        Ok(())
    }

    /// WRITE to joint `i`, confirmed by its status reply.
    async fn write_reg(&mut self, i: usize, address: u16, data: &[u8]) -> Result<(), BusError> {
        let frame = codec::write(self.joint(i).device_id, address, data)
            .map_err(|e| self.device_error(i, format!("cannot encode WRITE: {e}")))?;
        match self.transact(i, &frame, 0).await? {
            Some(p) => self.check_status(i, &p),
            None => Err(self.timeout_error(i)),
        }
    }

    /// READ from joint `i`: its data bytes.
    async fn read_reg(&mut self, i: usize, address: u16, len: u16) -> Result<Packet, BusError> {
        let frame = codec::read(self.joint(i).device_id, address, len)
            .map_err(|e| self.device_error(i, format!("cannot encode READ: {e}")))?;
        match self.transact(i, &frame, len as usize).await? {
            Some(p) => {
                self.check_status(i, &p)?;
                if p.data().len() != len as usize {
                    return Err(self.device_error(
                        i,
                        format!(
                            "READ {address}: {} bytes returned, {len} asked",
                            p.data().len()
                        ),
                    ));
                }
                Ok(p)
            }
            None => Err(self.timeout_error(i)),
        }
    }

    async fn set_torque(&mut self, i: usize, on: bool) -> Result<(), BusError> {
        self.write_reg(i, addr::TORQUE_ENABLE, &[on as u8]).await?;
        self.known[i].torque = Some(on);
        Ok(())
    }

    /// Put joint `i` in `op` (torque off first when it changes); leaves the torque off if it
    /// had to switch.
    async fn ensure_operating_mode(&mut self, i: usize, op: u8) -> Result<bool, BusError> {
        if self.known[i].operating_mode == Some(op) {
            return Ok(false);
        }
        if self.known[i].torque != Some(false) {
            self.set_torque(i, false).await?;
        }
        self.write_reg(i, addr::OPERATING_MODE, &[op]).await?;
        self.known[i].operating_mode = Some(op);
        Ok(true)
    }

    /// Present position of joint `i`, raw ticks.
    async fn present_position_raw(&mut self, i: usize) -> Result<i32, BusError> {
        let p = self.read_reg(i, addr::PRESENT_POSITION, 4).await?;
        let d = p.data();
        Ok(i32::from_le_bytes([d[0], d[1], d[2], d[3]]))
    }

    /// Torque on in `op` with a neutral goal (0 A, 0 rad/s, the present position).
    async fn enable_joint(&mut self, i: usize, op: u8) -> Result<(), BusError> {
        let switched = self.ensure_operating_mode(i, op).await?;
        if switched || self.known[i].torque != Some(true) {
            match op {
                mode::CURRENT => {
                    self.write_reg(i, addr::GOAL_CURRENT, &0i16.to_le_bytes())
                        .await?
                }
                mode::VELOCITY => {
                    self.write_reg(i, addr::GOAL_VELOCITY, &0i32.to_le_bytes())
                        .await?
                }
                _ => {
                    let pos = self.present_position_raw(i).await?;
                    self.write_reg(i, addr::GOAL_POSITION, &pos.to_le_bytes())
                        .await?
                }
            }
            self.set_torque(i, true).await?;
        }
        Ok(())
    }

    /// Run `f` on every joint; the first error is returned after all were tried (a safe-mode
    /// change must reach every servo it can).
    async fn for_all_joints(&mut self, what: ArmMode) -> Result<(), BusError> {
        let mut first_err = None;
        for i in 0..self.n() {
            let r = match what {
                ArmMode::Enabled => {
                    let op = self.wanted[i].unwrap_or(mode::POSITION);
                    self.enable_joint(i, op).await
                }
                ArmMode::Hold => {
                    // Always re-anchor the goal at the present position.
                    self.known[i].torque = None;
                    self.enable_joint(i, mode::POSITION).await
                }
                ArmMode::Disabled | ArmMode::Passive => self.set_torque(i, false).await,
            };
            if let Err(e) = r {
                if matches!(e, BusError::Disconnected { .. }) {
                    return Err(e);
                }
                log::warn!("dynamixel: set_mode {what:?}: {e}");
                first_err.get_or_insert(e);
            }
        }
        first_err.map_or(Ok(()), Err)
    }

    /// The best-effort safe state without awaiting (for `Drop`).
    fn safe_state_now(&mut self) {
        let Some(port) = self.link.port() else {
            return;
        };
        let n = self.cfg.joints.len();
        let ids: Vec<u8> = self.cfg.joints.iter().map(|j| j.device_id).collect();
        let off = [0u8];
        let mut frames = Vec::new();
        if let Ok(f) =
            codec::sync_write(addr::TORQUE_ENABLE, 1, ids.iter().map(|&id| (id, &off[..])))
        {
            frames.push(f);
        }
        let positions_known = self.last[..n].iter().all(|s| s.stamp.is_some());
        if self.cfg.safe_mode == ArmMode::Hold && positions_known {
            let m = [mode::POSITION];
            let on = [1u8];
            let goals: Vec<[u8; 4]> = (0..n)
                .map(|i| {
                    let j = &self.cfg.joints[i];
                    let dev = j.position_to_device(self.last[i].position);
                    codec::rad_to_position(dev).to_le_bytes()
                })
                .collect();
            let f1 = codec::sync_write(addr::OPERATING_MODE, 1, ids.iter().map(|&id| (id, &m[..])));
            let f2 = codec::sync_write(
                addr::GOAL_POSITION,
                4,
                ids.iter().zip(goals.iter()).map(|(&id, g)| (id, &g[..])),
            );
            let f3 = codec::sync_write(addr::TORQUE_ENABLE, 1, ids.iter().map(|&id| (id, &on[..])));
            if let (Ok(f1), Ok(f2), Ok(f3)) = (f1, f2, f3) {
                frames.extend([f1, f2, f3]);
            }
        }
        for f in &frames {
            match write_unawaited(port, f.as_bytes()) {
                Ok(k) if k == f.len() => {}
                Ok(k) => {
                    log::warn!(
                        "dynamixel bus {}: safe state on drop: {k} of {} bytes of a frame sent",
                        self.cfg.port,
                        f.len()
                    );
                    return;
                }
                Err(e) => {
                    log::warn!(
                        "dynamixel bus {}: safe state on drop not sent: {e}",
                        self.cfg.port
                    );
                    return;
                }
            }
        }
    }
}

impl Drop for DxlBus {
    fn drop(&mut self) {
        self.safe_state_now();
    }
}

impl ArmBus for DxlBus {
    async fn identify(&mut self) -> Result<Vec<DeviceInfo>, BusError> {
        let mut out = Vec::with_capacity(self.n());
        for i in 0..self.n() {
            let j = self.joint(i).clone();
            let frame = codec::ping(j.device_id)
                .map_err(|e| self.device_error(i, format!("cannot encode PING: {e}")))?;
            let mut info = DeviceInfo {
                joint: j.name.clone(),
                device_id: j.device_id,
                ..Default::default()
            };
            match self.transact(i, &frame, 3).await? {
                Some(p) if p.data().len() >= 3 && p.status_error().unwrap_or(0) & 0x7F == 0 => {
                    let d = p.data();
                    let model = u16::from_le_bytes([d[0], d[1]]);
                    info.model = Some(match codec::model_name(model) {
                        Some(name) => format!("{name} ({model})"),
                        None => format!("model {model}"),
                    });
                    info.firmware = Some(format!("v{}", d[2]));
                }
                Some(p) => log::warn!(
                    "dynamixel: joint {} (id {}): bad PING reply {p:?}",
                    j.name,
                    j.device_id
                ),
                None => log::warn!(
                    "dynamixel: joint {} (id {}) did not answer PING",
                    j.name,
                    j.device_id
                ),
            }
            out.push(info);
        }
        Ok(out)
    }

    /// The replies to the state request sent with the last write (or poll) when there was one
    /// (in a cycle they arrived while the law ran: nothing to wait for), else a request now
    /// and its replies.
    async fn read_state(&mut self, out: &mut ArmState) -> Result<(), BusError> {
        let (frame, n) = self.state_request()?;
        let mut ids = [0u8; MAX_JOINTS];
        for (k, j) in self.cfg.joints.iter().enumerate() {
            ids[k] = j.device_id;
        }
        let reply_bytes = n * (codec::OVERHEAD + 11);
        // a round trip is timed only when this read asked and waited
        let ahead = self.prefetched.is_some();
        let (t0, deadline) = match self.prefetched.take() {
            Some(t0) => (t0, self.prefetch_deadline(t0, n)),
            None => {
                let t0 = Instant::now();
                if let Err(e) = self.send(&frame).await {
                    for s in &mut self.last[..n] {
                        s.stale = true;
                    }
                    out.n = n;
                    out.joints = self.last;
                    return Err(e);
                }
                (t0, self.deadline_for(reply_bytes))
            }
        };
        let mut got = [None::<(PresentCvp, Instant)>; MAX_JOINTS];
        let mut count = 0;
        let ids_ref = &ids[..n];
        let complete = self
            .receive(deadline, |p| {
                if !p.is_status() {
                    return false;
                }
                let Some(k) = ids_ref.iter().position(|&id| id == p.id) else {
                    return false;
                };
                // An error code means the data is not valid; the alert bit alone does not.
                if p.status_error().unwrap_or(0) & 0x7F != 0 {
                    return false;
                }
                if let (None, Some(v)) = (got[k], PresentCvp::parse(p.data())) {
                    got[k] = Some((v, Instant::now()));
                    count += 1;
                }
                count == n
            })
            .await;
        if let Err(e) = complete {
            for s in &mut self.last[..n] {
                s.stale = true;
            }
            out.n = n;
            out.joints = self.last;
            return Err(e);
        }
        if count == n && !ahead {
            self.rtt.push(t0.elapsed().as_secs_f64());
        }
        for (i, g) in got.iter().enumerate().take(n) {
            let j = &self.cfg.joints[i];
            match g {
                Some((v, stamp)) => {
                    self.last[i] = JointState {
                        position: j.position_from_device(codec::position_to_rad(v.position)),
                        velocity: j.rate_from_device(codec::velocity_to_rad_s(v.velocity)),
                        current_a: j.current_from_device(codec::current_to_a(v.current)),
                        stamp: Some(*stamp),
                        stale: false,
                    };
                }
                None => {
                    self.stats.timeouts += 1;
                    self.last[i].stale = true;
                }
            }
        }
        out.n = n;
        out.joints = self.last;
        Ok(())
    }

    async fn write(&mut self, commands: &[JointCommand]) -> Result<(), BusError> {
        let n = self.n();
        if commands.len() > n {
            return Err(BusError::Config(format!(
                "{} commands for {n} joints",
                commands.len()
            )));
        }
        for (i, c) in commands.iter().enumerate() {
            let finite = match c {
                JointCommand::Current(v)
                | JointCommand::Velocity(v)
                | JointCommand::Position(v) => v.is_finite(),
                JointCommand::Torque(_) => {
                    return Err(BusError::Unsupported {
                        joint: self.cfg.joints[i].name.clone(),
                        what: "a torque command: Dynamixel servos take current (the BPL \
                               torque mode is the Bravo MKII's)"
                            .into(),
                    })
                }
                JointCommand::None => true,
            };
            if !finite {
                return Err(self.device_error(i, format!("command {c:?} is not finite")));
            }
        }
        if self.mode != ArmMode::Enabled {
            return Ok(());
        }
        for (i, c) in commands.iter().enumerate() {
            if let Some(op) = op_mode_of(c) {
                self.wanted[i] = Some(op);
            }
        }
        // Switch the operating modes that do not match the commands (rare: torque off, mode).
        let mut switched = [false; MAX_JOINTS];
        for (i, c) in commands.iter().enumerate() {
            if let Some(op) = op_mode_of(c) {
                if self.known[i].operating_mode != Some(op) || self.known[i].torque != Some(true) {
                    self.ensure_operating_mode(i, op).await?;
                    switched[i] = true;
                }
            }
        }
        // One SYNC_WRITE per kind in use.
        let mut cur = [(0u8, [0u8; 2]); MAX_JOINTS];
        let mut vel = [(0u8, [0u8; 4]); MAX_JOINTS];
        let mut pos = [(0u8, [0u8; 4]); MAX_JOINTS];
        let (mut nc, mut nv, mut np) = (0, 0, 0);
        for (i, c) in commands.iter().enumerate() {
            let j = &self.cfg.joints[i];
            match *c {
                JointCommand::Current(a) => {
                    cur[nc] = (
                        j.device_id,
                        codec::a_to_current(j.current_to_device(a)).to_le_bytes(),
                    );
                    nc += 1;
                }
                JointCommand::Velocity(v) => {
                    vel[nv] = (
                        j.device_id,
                        codec::rad_s_to_velocity(j.rate_to_device(v)).to_le_bytes(),
                    );
                    nv += 1;
                }
                JointCommand::Position(p) => {
                    pos[np] = (
                        j.device_id,
                        codec::rad_to_position(j.position_to_device(p)).to_le_bytes(),
                    );
                    np += 1;
                }
                JointCommand::Torque(_) | JointCommand::None => {}
            }
        }
        let enc =
            |e: codec::EncodeError| BusError::Config(format!("cannot encode SYNC_WRITE: {e}"));
        if nc > 0 {
            let f = codec::sync_write(
                addr::GOAL_CURRENT,
                2,
                cur[..nc].iter().map(|(id, d)| (*id, &d[..])),
            )
            .map_err(enc)?;
            self.send(&f).await?;
        }
        if nv > 0 {
            let f = codec::sync_write(
                addr::GOAL_VELOCITY,
                4,
                vel[..nv].iter().map(|(id, d)| (*id, &d[..])),
            )
            .map_err(enc)?;
            self.send(&f).await?;
        }
        if np > 0 {
            let f = codec::sync_write(
                addr::GOAL_POSITION,
                4,
                pos[..np].iter().map(|(id, d)| (*id, &d[..])),
            )
            .map_err(enc)?;
            self.send(&f).await?;
        }
        for (i, s) in switched.iter().enumerate().take(n) {
            if *s {
                self.set_torque(i, true).await?;
            }
        }
        // the next state asked for now, behind the commands: its replies come while the cycle
        // waits for its next deadline, and the next read takes them without a round trip
        self.prefetch_state().await
    }

    /// Ask for the next state when the cycle writes nothing (see [`DxlBus::read_state`]).
    async fn poll(&mut self) -> Result<(), BusError> {
        if self.prefetched.is_none() {
            self.prefetch_state().await?;
        }
        Ok(())
    }

    async fn set_mode(&mut self, mode: ArmMode) -> Result<(), BusError> {
        // Until every servo confirmed, the driver is not Enabled (commands stay dropped).
        if mode != ArmMode::Enabled {
            self.mode = mode;
        }
        self.for_all_joints(mode).await?;
        self.mode = mode;
        Ok(())
    }

    async fn health(&mut self) -> Result<ArmHealth, BusError> {
        let n = self.n();
        let mut devices: Vec<DeviceHealth> = self
            .cfg
            .joints
            .iter()
            .map(|j| DeviceHealth {
                device_id: j.device_id,
                ..Default::default()
            })
            .collect();
        let ids: Vec<u8> = self.cfg.joints.iter().map(|j| j.device_id).collect();
        // Voltage (144, 2 bytes) and temperature (146, 1 byte) in one SYNC_READ; the hardware
        // error status (70) in a second.
        for (address, len) in [
            (addr::PRESENT_INPUT_VOLTAGE, 3u16),
            (addr::HARDWARE_ERROR_STATUS, 1),
        ] {
            let frame = codec::sync_read(address, len, &ids)
                .map_err(|e| BusError::Config(format!("cannot encode SYNC_READ: {e}")))?;
            self.send(&frame).await?;
            let deadline = self.deadline_for(n * (codec::OVERHEAD + 1 + len as usize));
            let mut seen = [false; MAX_JOINTS];
            let mut count = 0;
            let ids_ref = &ids;
            let devs = &mut devices;
            self.receive(deadline, |p| {
                let Some(k) = ids_ref.iter().position(|&id| id == p.id) else {
                    return false;
                };
                let d = p.data();
                if !p.is_status() || seen[k] || d.len() != len as usize {
                    return false;
                }
                if p.status_error().unwrap_or(0) & 0x7F != 0 {
                    return false;
                }
                seen[k] = true;
                count += 1;
                if len == 3 {
                    devs[k].supply_voltage_v =
                        Some(codec::voltage_to_v(u16::from_le_bytes([d[0], d[1]])));
                    devs[k].temperature_c = Some(d[2] as i8 as f64);
                } else {
                    devs[k].hardware_flags = d[0] as u32;
                }
                count == n
            })
            .await?;
            self.stats.timeouts += (n - count) as u64;
        }
        Ok(ArmHealth {
            devices,
            force_torque: None,
        })
    }

    fn command_kinds(&self) -> CommandKinds {
        CommandKinds::ALL
    }

    fn stats(&self) -> BusStats {
        let d = self.decoder.stats();
        self.stats.with(
            d.crc_errors,
            d.framing_errors,
            self.link.reconnects(),
            &self.rtt,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn open_refuses_a_bpl_config_and_a_missing_port() {
        let mut cfg = BusConfig {
            protocol: crate::arm::Protocol::Bpl,
            port: "/nonexistent/mavarm-dxl".into(),
            baud: 1_000_000,
            half_duplex: true,
            read_timeout_s: 0.01,
            reconnect_backoff_max_s: 1.0,
            stream_rate_hz: 0.0,
            reply_spin_s: 0.0,
            safe_mode: ArmMode::Passive,
            joints: vec![BusJoint {
                name: "a".into(),
                device_id: 1,
                scale: 1.0,
                offset: 0.0,
                direction: 1.0,
                linear: false,
            }],
            ..Default::default()
        };
        assert!(matches!(DxlBus::open(&cfg), Err(BusError::Config(_))));
        cfg.protocol = crate::arm::Protocol::Dxl;
        assert!(matches!(DxlBus::open(&cfg), Err(BusError::Open { .. })));
    }
}
