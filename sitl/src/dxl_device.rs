//! An emulated bus of Dynamixel X-series servos (Protocol 2.0) on a pty.
//!
//! One [`DxlEmulator`] answers for every device of a [`SharedArm`]: each gets a control table
//! (the X-series layout, XM430-W350 factory values) whose Present fields are refreshed from
//! the plant's measurements and whose Torque Enable, Operating Mode and Goal fields become the
//! device's [`DeviceMode`]. The emulator speaks on the master side of a [`PtyMaster`]:
//!
//! - Instructions: PING (unicast and broadcast), READ, WRITE (unicast and broadcast),
//!   SYNC_READ, SYNC_WRITE. Any other instruction to one servo is answered with the
//!   instruction error (ERR 2); a packet with a bad CRC addressed to a servo gets ERR 3.
//! - Access rules: read-only fields (model, firmware, hardware error status, everything from
//!   Realtime Tick on) and the EEPROM area (addresses 7..63) while the torque is on answer the
//!   access error (ERR 7); addresses past the table the data range error (ERR 4); a bad
//!   Operating Mode or Torque Enable value the data range error too.
//! - Hardware errors: the plant's `over_temperature` / `stalled` flags become Overheating /
//!   Overload in Hardware Error Status (70); while it is non-zero every status packet carries
//!   the alert bit (0x80) and the torque is switched off, as the servos' shutdown does.
//! - Status Return Level (68): 0 answers PING only, 1 PING and reads, 2 (default) everything.
//! - Timing: a pty delivers bytes at once, so the emulator keeps the wire's clock itself: 10 bits
//!   per byte at the configured baud, a request is acted on when its last byte would have
//!   arrived, each reply starts after the servo's Return Delay Time (2 µs units; factory 250,
//!   here [`DEFAULT_RETURN_DELAY`]) after the line went quiet, SYNC_READ replies follow one
//!   another in the order of the ids in the request, and each is written whole at the moment
//!   its last byte would have left. Deadlines are absolute (late work does not push the wire
//!   clock); see [`pace_until`] for how microsecond waits are made, and
//!   [`DxlEmulator::with_busy_poll`] for a servo that polls instead of sleeping.
//! - Faults ([`WireFaults`], changeable while serving through [`DxlEmulator::faults`]): dropped
//!   replies, one flipped bit in a reply, added latency, silent ids (which neither answer nor
//!   act), drawn from a seeded ChaCha RNG so that runs repeat.
//! - Input: lenient about stuffing, so the official dynamixel-sdk (which does not stuff) is
//!   understood; see [`mavarm::arm::dynamixel::codec`].

use std::future::Future;
use std::io;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use mavarm::arm::dynamixel::codec::{self, addr, hw_error, inst, mode, Decoder, Event, Frame};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tokio::io::{AsyncReadExt, AsyncWriteExt};

use crate::io::{DeviceMode, SharedArm, WireFaults};
use crate::pty::PtyMaster;

/// Bytes of control table each servo has (the X-series table up to Present Temperature and a
/// little more; the indirect area is not emulated).
pub const TABLE_LEN: usize = 148;
/// The Return Delay Time the emulated servos start with, 2 µs units.
pub const DEFAULT_RETURN_DELAY: u8 = 2;
/// XM430-W350.
pub const MODEL_NUMBER: u16 = 1020;
pub const FIRMWARE_VERSION: u8 = 45;

/// Counters of an emulator.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct DxlEmuStats {
    pub packets: u64,
    pub crc_errors: u64,
    pub framing_errors: u64,
    /// Packets whose sender had not stuffed an FF FF FD (the dynamixel-sdk).
    pub unstuffed_packets: u64,
    pub replies: u64,
    pub replies_dropped: u64,
    pub replies_corrupted: u64,
}

struct Servo {
    /// Index into `SimArm::devices`.
    dev: usize,
    table: [u8; TABLE_LEN],
}

impl Servo {
    fn id(&self) -> u8 {
        self.table[addr::ID as usize]
    }
    fn u8(&self, a: u16) -> u8 {
        self.table[a as usize]
    }
    fn i16(&self, a: u16) -> i16 {
        let a = a as usize;
        i16::from_le_bytes([self.table[a], self.table[a + 1]])
    }
    fn i32(&self, a: u16) -> i32 {
        let a = a as usize;
        i32::from_le_bytes([
            self.table[a],
            self.table[a + 1],
            self.table[a + 2],
            self.table[a + 3],
        ])
    }
    fn put(&mut self, a: u16, data: &[u8]) {
        let a = a as usize;
        self.table[a..a + data.len()].copy_from_slice(data);
    }
    fn torque_on(&self) -> bool {
        self.u8(addr::TORQUE_ENABLE) != 0
    }
    /// The ERR byte's alert bit.
    fn alert(&self) -> u8 {
        if self.u8(addr::HARDWARE_ERROR_STATUS) != 0 {
            codec::ERR_ALERT
        } else {
            0
        }
    }
    fn return_delay(&self) -> Duration {
        Duration::from_micros(2 * self.u8(addr::RETURN_DELAY_TIME) as u64)
    }
    fn status_level(&self) -> u8 {
        self.u8(addr::STATUS_RETURN_LEVEL)
    }
}

fn writable(a: usize) -> bool {
    matches!(a, 7..=63 | 64..=68 | 76..=119)
}

fn baud_code(baud: u32) -> u8 {
    match baud {
        0..=9_600 => 0,
        9_601..=57_600 => 1,
        57_601..=115_200 => 2,
        115_201..=1_000_000 => 3,
        1_000_001..=2_000_000 => 4,
        2_000_001..=3_000_000 => 5,
        3_000_001..=4_000_000 => 6,
        _ => 7,
    }
}

/// The emulated bus.
pub struct DxlEmulator {
    arm: SharedArm,
    baud: u32,
    faults: Arc<Mutex<WireFaults>>,
    stats: Arc<Mutex<DxlEmuStats>>,
    rng: ChaCha8Rng,
    servos: Vec<Servo>,
    decoder: Decoder,
    /// When the last byte on the (half-duplex) line is, or was, done.
    wire_free_at: Instant,
    /// Poll the line and the clock in a spin loop instead of sleeping (see
    /// [`DxlEmulator::with_busy_poll`]).
    busy_poll: bool,
}

/// A reply to send: which servo, what.
struct Reply {
    servo: usize,
    frame: Frame,
}

impl DxlEmulator {
    /// One servo per device of `arm`, with its `device_id` as id.
    pub fn new(arm: SharedArm, baud: u32, faults: WireFaults, seed: u64) -> Self {
        let servos = {
            let a = arm.lock().unwrap_or_else(|e| e.into_inner());
            a.devices
                .iter()
                .enumerate()
                .map(|(dev, d)| {
                    let mut s = Servo {
                        dev,
                        table: [0; TABLE_LEN],
                    };
                    s.put(addr::MODEL_NUMBER, &MODEL_NUMBER.to_le_bytes());
                    s.put(addr::FIRMWARE_VERSION, &[FIRMWARE_VERSION]);
                    s.put(addr::ID, &[d.device_id]);
                    s.put(addr::BAUD_RATE, &[baud_code(baud)]);
                    s.put(addr::RETURN_DELAY_TIME, &[DEFAULT_RETURN_DELAY]);
                    s.put(addr::OPERATING_MODE, &[mode::POSITION]);
                    s.put(13, &[2]); // Protocol Type
                    s.put(31, &[80]); // Temperature Limit, °C
                    s.put(32, &160u16.to_le_bytes()); // Max Voltage Limit, 0.1 V
                    s.put(34, &95u16.to_le_bytes()); // Min Voltage Limit
                    s.put(36, &885u16.to_le_bytes()); // PWM Limit
                    s.put(addr::CURRENT_LIMIT, &1193u16.to_le_bytes());
                    s.put(addr::VELOCITY_LIMIT, &200u32.to_le_bytes());
                    s.put(addr::MAX_POSITION_LIMIT, &4095u32.to_le_bytes());
                    s.put(addr::MIN_POSITION_LIMIT, &0u32.to_le_bytes());
                    s.put(63, &[0x34]); // Shutdown: overheating, electrical shock, overload
                    s.put(addr::STATUS_RETURN_LEVEL, &[2]);
                    s
                })
                .collect()
        };
        Self {
            arm,
            baud,
            faults: Arc::new(Mutex::new(faults)),
            stats: Arc::new(Mutex::new(DxlEmuStats::default())),
            rng: ChaCha8Rng::seed_from_u64(seed),
            servos,
            decoder: Decoder::new(),
            wire_free_at: Instant::now(),
            busy_poll: false,
        }
    }

    /// Give every servo this Return Delay Time (2 µs units).
    pub fn with_return_delay(mut self, units: u8) -> Self {
        for s in &mut self.servos {
            s.put(addr::RETURN_DELAY_TIME, &[units]);
        }
        self
    }

    /// Busy-poll, as a servo's MCU polls its UART: the emulator never sleeps while it serves,
    /// it checks the line and the clock in a spin loop (yielding to the runtime between checks,
    /// so that the reactor looks at the pty each turn). Replies then leave within microseconds
    /// of their wire time even where waking a sleeping thread takes milliseconds (an idle
    /// virtual CPU), at the cost of one core kept busy. Off by default; run a busy-polling
    /// emulator on a thread (or runtime) of its own.
    pub fn with_busy_poll(mut self, on: bool) -> Self {
        self.busy_poll = on;
        self
    }

    /// The faults in force; change them while the emulator serves.
    pub fn faults(&self) -> Arc<Mutex<WireFaults>> {
        self.faults.clone()
    }

    pub fn stats(&self) -> Arc<Mutex<DxlEmuStats>> {
        self.stats.clone()
    }

    /// Serve until the master fails.
    pub async fn serve(&mut self, master: PtyMaster) -> io::Result<()> {
        self.serve_until(master, std::future::pending::<()>())
            .await
            .map(|_| ())
    }

    /// Serve until `stop` completes; hands the master back (to unplug it, say).
    pub async fn serve_until(
        &mut self,
        mut master: PtyMaster,
        stop: impl Future<Output = ()>,
    ) -> io::Result<PtyMaster> {
        tokio::pin!(stop);
        let mut buf = [0u8; 512];
        let mut replies: Vec<Reply> = Vec::with_capacity(16);
        loop {
            let n = if self.busy_poll {
                tokio::select! {
                    biased;
                    _ = &mut stop => return Ok(master),
                    r = master.read(&mut buf) => r?,
                    _ = spin_once() => continue,
                }
            } else {
                tokio::select! {
                    _ = &mut stop => return Ok(master),
                    r = master.read(&mut buf) => r?,
                }
            };
            if n == 0 {
                continue;
            }
            let now = Instant::now();
            let byte_time = self.byte_time();
            // The request is on the wire until its last byte is in.
            let request_end = self.wire_free_at.max(now) + byte_time * n as u32;
            self.wire_free_at = request_end;
            let mut events = Vec::new();
            self.decoder.push(&buf[..n], |ev| events.push(ev));
            if events.is_empty() {
                continue;
            }
            self.pace(request_end).await;
            for ev in events {
                replies.clear();
                self.handle(ev, &mut replies);
                self.send_replies(&mut master, &mut replies).await?;
            }
        }
    }

    async fn pace(&self, deadline: Instant) {
        if self.busy_poll {
            spin_until(deadline).await
        } else {
            pace_until(deadline).await
        }
    }

    fn byte_time(&self) -> Duration {
        Duration::from_secs_f64(10.0 / self.baud.max(1) as f64)
    }

    async fn send_replies(
        &mut self,
        master: &mut PtyMaster,
        replies: &mut [Reply],
    ) -> io::Result<()> {
        if replies.is_empty() {
            return Ok(());
        }
        let faults = self
            .faults
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone();
        let byte_time = self.byte_time();
        for r in replies.iter_mut() {
            let start = self.wire_free_at
                + self.servos[r.servo].return_delay()
                + Duration::from_secs_f64(faults.added_latency_s.max(0.0));
            let end = start + byte_time * r.frame.len() as u32;
            let drop_it = self.rng.gen_bool(faults.drop_reply_rate.clamp(0.0, 1.0));
            let corrupt = self.rng.gen_bool(faults.corrupt_byte_rate.clamp(0.0, 1.0));
            let mut bytes = [0u8; codec::MAX_PACKET];
            let len = r.frame.len();
            bytes[..len].copy_from_slice(r.frame.as_bytes());
            if corrupt {
                let k = self.rng.gen_range(0..len);
                bytes[k] ^= 1 << self.rng.gen_range(0..8);
            }
            let mut st = *self.stats.lock().unwrap_or_else(|e| e.into_inner());
            if drop_it {
                // The servo stays quiet; the line is free again after its turn would have been.
                st.replies_dropped += 1;
                self.wire_free_at = start;
            } else {
                self.pace(end).await;
                master.write_all(&bytes[..len]).await?;
                self.wire_free_at = end;
                st.replies += 1;
                if corrupt {
                    st.replies_corrupted += 1;
                }
            }
            *self.stats.lock().unwrap_or_else(|e| e.into_inner()) = st;
        }
        Ok(())
    }

    fn count(&self, f: impl FnOnce(&mut DxlEmuStats)) {
        f(&mut self.stats.lock().unwrap_or_else(|e| e.into_inner()));
    }

    fn servo_of(&self, id: u8) -> Option<usize> {
        let silent = self
            .faults
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .silent_devices
            .contains(&id);
        if silent {
            return None;
        }
        self.servos.iter().position(|s| s.id() == id)
    }

    /// Refresh Present fields and Hardware Error Status from the plant; apply the shutdown.
    fn refresh(&mut self, k: usize) {
        let dev = self.servos[k].dev;
        let d = {
            let a = self.arm.lock().unwrap_or_else(|e| e.into_inner());
            match a.devices.get(dev) {
                Some(d) => d.clone(),
                None => return,
            }
        };
        let s = &mut self.servos[k];
        let mut hw = 0u8;
        if d.over_temperature {
            hw |= hw_error::OVERHEATING;
        }
        if d.stalled {
            hw |= hw_error::OVERLOAD;
        }
        // The input-voltage bit is not derived: the plant's arms run at 24 V, beyond an
        // XM430's limits, and the controller only reads the voltage.
        s.put(addr::HARDWARE_ERROR_STATUS, &[hw]);
        s.put(
            addr::PRESENT_CURRENT,
            &codec::a_to_current(d.current_a).to_le_bytes(),
        );
        s.put(
            addr::PRESENT_VELOCITY,
            &codec::rad_s_to_velocity(d.velocity).to_le_bytes(),
        );
        s.put(
            addr::PRESENT_POSITION,
            &codec::rad_to_position(d.position).to_le_bytes(),
        );
        s.put(
            addr::PRESENT_INPUT_VOLTAGE,
            &codec::v_to_voltage(d.supply_voltage_v).to_le_bytes(),
        );
        s.put(
            addr::PRESENT_TEMPERATURE,
            &[d.temperature_c.round().clamp(-128.0, 127.0) as i8 as u8],
        );
        if hw & s.u8(63) != 0 && s.torque_on() {
            s.put(addr::TORQUE_ENABLE, &[0]);
            self.apply_mode(k);
        }
    }

    /// Tell the plant what servo `k` now does.
    fn apply_mode(&mut self, k: usize) {
        let s = &self.servos[k];
        let m = if !s.torque_on() {
            DeviceMode::Off
        } else {
            match s.u8(addr::OPERATING_MODE) {
                mode::CURRENT => {
                    let lim = s.i16(addr::CURRENT_LIMIT).max(0);
                    DeviceMode::Current(codec::current_to_a(
                        s.i16(addr::GOAL_CURRENT).clamp(-lim, lim),
                    ))
                }
                mode::VELOCITY => {
                    let lim = s.i32(addr::VELOCITY_LIMIT).max(0);
                    DeviceMode::Velocity(codec::velocity_to_rad_s(
                        s.i32(addr::GOAL_VELOCITY).clamp(-lim, lim),
                    ))
                }
                mode::POSITION => {
                    let (lo, hi) = (
                        s.i32(addr::MIN_POSITION_LIMIT),
                        s.i32(addr::MAX_POSITION_LIMIT),
                    );
                    let g = s.i32(addr::GOAL_POSITION);
                    DeviceMode::Position(codec::position_to_rad(if lo <= hi {
                        g.clamp(lo, hi)
                    } else {
                        g
                    }))
                }
                mode::EXTENDED_POSITION | mode::CURRENT_BASED_POSITION => {
                    DeviceMode::Position(codec::position_to_rad(s.i32(addr::GOAL_POSITION)))
                }
                // PWM control is not modelled by the plant.
                _ => DeviceMode::Off,
            }
        };
        let position_limits = (s.u8(addr::OPERATING_MODE) == mode::POSITION).then(|| {
            (
                codec::position_to_rad(s.i32(addr::MIN_POSITION_LIMIT)),
                codec::position_to_rad(s.i32(addr::MAX_POSITION_LIMIT)),
            )
        });
        let velocity_limit = codec::velocity_to_rad_s(s.i32(addr::VELOCITY_LIMIT));
        let current_limit = codec::current_to_a(s.i16(addr::CURRENT_LIMIT));
        let dev = s.dev;
        let mut a = self.arm.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(d) = a.devices.get_mut(dev) {
            d.mode = m;
            d.position_limits = position_limits;
            d.velocity_limit = Some(velocity_limit);
            d.current_limit_a = Some(current_limit);
        }
    }

    /// WRITE `data` at `a` into servo `k`: the ERR code (0 = done).
    fn write_table(&mut self, k: usize, a: u16, data: &[u8]) -> u8 {
        let start = a as usize;
        let end = start + data.len();
        if data.is_empty() || end > TABLE_LEN {
            return codec::ErrorCode::DataRange as u8;
        }
        let torque = self.servos[k].torque_on();
        for x in start..end {
            if !writable(x) || (x < addr::RAM_START as usize && torque) {
                return codec::ErrorCode::Access as u8;
            }
        }
        let covers = |field: u16| (start..end).contains(&(field as usize));
        let byte_at = |field: u16| data[field as usize - start];
        if covers(addr::OPERATING_MODE)
            && !matches!(byte_at(addr::OPERATING_MODE), 0 | 1 | 3 | 4 | 5 | 16)
        {
            return codec::ErrorCode::DataRange as u8;
        }
        if covers(addr::TORQUE_ENABLE) && byte_at(addr::TORQUE_ENABLE) > 1 {
            return codec::ErrorCode::DataRange as u8;
        }
        if covers(addr::ID) && byte_at(addr::ID) > codec::MAX_ID {
            return codec::ErrorCode::DataRange as u8;
        }
        self.servos[k].put(a, data);
        self.apply_mode(k);
        0
    }

    fn reply(&self, k: usize, err: u8, data: &[u8], out: &mut Vec<Reply>) {
        let s = &self.servos[k];
        if let Ok(frame) = codec::status(s.id(), err | s.alert(), data) {
            out.push(Reply { servo: k, frame });
        }
    }

    fn handle(&mut self, ev: Event, out: &mut Vec<Reply>) {
        let p = match ev {
            Event::Packet(p) => p,
            Event::Error(kind) => {
                match kind {
                    codec::FrameErrorKind::Crc { id, .. } => {
                        self.count(|s| s.crc_errors += 1);
                        if let Some(k) = self.servo_of(id) {
                            self.reply(k, codec::ErrorCode::Crc as u8, &[], out);
                        }
                    }
                    _ => self.count(|s| s.framing_errors += 1),
                }
                return;
            }
        };
        let unstuffed = p.unstuffed_input;
        self.count(|s| {
            s.packets += 1;
            if unstuffed {
                s.unstuffed_packets += 1;
            }
        });
        let params = p.params();
        let u16_at = |i: usize| u16::from_le_bytes([params[i], params[i + 1]]);
        let broadcast = p.id == codec::BROADCAST_ID;
        match p.instruction {
            inst::STATUS => {}
            inst::PING => {
                let mut ks: Vec<usize> = if broadcast {
                    let mut ids: Vec<u8> = self.servos.iter().map(|s| s.id()).collect();
                    ids.sort_unstable();
                    ids.into_iter().filter_map(|id| self.servo_of(id)).collect()
                } else {
                    self.servo_of(p.id).into_iter().collect()
                };
                for k in ks.drain(..) {
                    self.refresh(k);
                    let s = &self.servos[k];
                    let mut d = [0u8; 3];
                    d[..2].copy_from_slice(&s.table[0..2]);
                    d[2] = s.u8(addr::FIRMWARE_VERSION);
                    self.reply(k, 0, &d, out);
                }
            }
            inst::READ => {
                let Some(k) = self.servo_of(p.id) else { return };
                self.refresh(k);
                if self.servos[k].status_level() < 1 {
                    return;
                }
                if params.len() != 4 {
                    self.reply(k, codec::ErrorCode::DataLength as u8, &[], out);
                    return;
                }
                let (a, len) = (u16_at(0) as usize, u16_at(2) as usize);
                if len == 0 || a + len > TABLE_LEN {
                    self.reply(k, codec::ErrorCode::DataRange as u8, &[], out);
                    return;
                }
                let data = self.servos[k].table;
                self.reply(k, 0, &data[a..a + len], out);
            }
            inst::WRITE => {
                let targets: Vec<usize> = if broadcast {
                    (0..self.servos.len())
                        .filter(|&k| self.servo_of(self.servos[k].id()).is_some())
                        .collect()
                } else {
                    self.servo_of(p.id).into_iter().collect()
                };
                for k in targets {
                    self.refresh(k);
                    let err = if params.len() < 3 {
                        codec::ErrorCode::DataLength as u8
                    } else {
                        self.write_table(k, u16_at(0), &params[2..])
                    };
                    if !broadcast && self.servos[k].status_level() >= 2 {
                        self.reply(k, err, &[], out);
                    }
                }
            }
            inst::SYNC_READ => {
                if !broadcast || params.len() < 5 {
                    return;
                }
                let (a, len) = (u16_at(0) as usize, u16_at(2) as usize);
                for &id in &params[4..] {
                    let Some(k) = self.servo_of(id) else { continue };
                    self.refresh(k);
                    if self.servos[k].status_level() < 1 {
                        continue;
                    }
                    if len == 0 || a + len > TABLE_LEN {
                        self.reply(k, codec::ErrorCode::DataRange as u8, &[], out);
                        continue;
                    }
                    let data = self.servos[k].table;
                    self.reply(k, 0, &data[a..a + len], out);
                }
            }
            inst::SYNC_WRITE => {
                if !broadcast || params.len() < 4 {
                    return;
                }
                let (a, len) = (u16_at(0), u16_at(2) as usize);
                let body = &params[4..];
                if len == 0 || body.len() % (len + 1) != 0 {
                    return;
                }
                for chunk in body.chunks_exact(len + 1) {
                    if let Some(k) = self.servo_of(chunk[0]) {
                        self.refresh(k);
                        // No status for SYNC_WRITE; refused writes are simply not applied.
                        let _ = self.write_table(k, a, &chunk[1..]);
                    }
                }
            }
            _ => {
                if broadcast {
                    return;
                }
                if let Some(k) = self.servo_of(p.id) {
                    if self.servos[k].status_level() >= 2 {
                        self.reply(k, codec::ErrorCode::Instruction as u8, &[], out);
                    }
                }
            }
        }
    }
}

/// Wait until `deadline`: tokio's timer for the bulk (it has millisecond resolution), then a
/// short blocking sleep with the thread's timer slack cut to 1 ns (the wire needs microseconds;
/// spinning instead would take a core from the kernel work that moves pty bytes), then yields
/// for the last few microseconds. The blocking part is under 1.5 ms: run the emulator on its own
/// thread or a multi-thread runtime so that it does not hold up other tasks.
pub async fn pace_until(deadline: Instant) {
    loop {
        let now = Instant::now();
        if now >= deadline {
            return;
        }
        let left = deadline - now;
        if left > Duration::from_micros(1500) {
            tokio::time::sleep_until((deadline - Duration::from_millis(1)).into()).await;
        } else if left > Duration::from_micros(15) {
            // SAFETY: PR_SET_TIMERSLACK only changes this thread's timer slack.
            unsafe {
                nix::libc::prctl(nix::libc::PR_SET_TIMERSLACK, 1 as nix::libc::c_ulong);
            }
            std::thread::sleep(left - Duration::from_micros(8));
        } else {
            tokio::task::yield_now().await;
        }
    }
}

/// One turn of a busy-poll loop: a spin hint, then a yield (the runtime polls its reactor
/// before it resumes the task).
async fn spin_once() {
    std::hint::spin_loop();
    tokio::task::yield_now().await;
}

/// Wait until `deadline` without sleeping: spin, yielding to the runtime between checks.
pub async fn spin_until(deadline: Instant) {
    while Instant::now() < deadline {
        spin_once().await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::{SimArm, SimDevice};

    fn arm() -> SharedArm {
        Arc::new(Mutex::new(SimArm {
            devices: vec![SimDevice::new(1, "a", false), SimDevice::new(2, "b", false)],
            force_torque: None,
        }))
    }

    fn run(emu: &mut DxlEmulator, frame: &[u8]) -> Vec<codec::Packet> {
        let mut evs = Vec::new();
        codec::decode_all(frame, |e| evs.push(e));
        let mut out = Vec::new();
        for e in evs {
            emu.handle(e, &mut out);
        }
        out.iter()
            .map(|r| {
                let mut p = None;
                codec::decode_all(r.frame.as_bytes(), |e| {
                    if let Event::Packet(x) = e {
                        p = Some(x)
                    }
                });
                p.unwrap()
            })
            .collect()
    }

    #[test]
    fn control_table_rules() {
        let a = arm();
        let mut emu = DxlEmulator::new(a.clone(), 1_000_000, WireFaults::default(), 1);
        // EEPROM writable with torque off, refused with torque on.
        let r = run(
            &mut emu,
            codec::write(1, addr::OPERATING_MODE, &[0])
                .unwrap()
                .as_bytes(),
        );
        assert_eq!(r[0].status_error(), Some(0));
        let r = run(
            &mut emu,
            codec::write(1, addr::TORQUE_ENABLE, &[1])
                .unwrap()
                .as_bytes(),
        );
        assert_eq!(r[0].status_error(), Some(0));
        assert_eq!(a.lock().unwrap().devices[0].mode, DeviceMode::Current(0.0));
        let r = run(
            &mut emu,
            codec::write(1, addr::OPERATING_MODE, &[3])
                .unwrap()
                .as_bytes(),
        );
        assert_eq!(r[0].status_error(), Some(7));
        // Read-only, out of range, bad value, unknown instruction.
        let r = run(&mut emu, codec::write(1, 0, &[1, 2]).unwrap().as_bytes());
        assert_eq!(r[0].status_error(), Some(7));
        let r = run(&mut emu, codec::read(1, 140, 20).unwrap().as_bytes());
        assert_eq!(r[0].status_error(), Some(4));
        let r = run(
            &mut emu,
            codec::write(2, addr::OPERATING_MODE, &[9])
                .unwrap()
                .as_bytes(),
        );
        assert_eq!(r[0].status_error(), Some(4));
        let r = run(&mut emu, codec::reboot(2).unwrap().as_bytes());
        assert_eq!(r[0].status_error(), Some(2));
        assert!(run(
            &mut emu,
            codec::reboot(codec::BROADCAST_ID).unwrap().as_bytes()
        )
        .is_empty());
        // Broadcast PING: every servo, in id order.
        let r = run(
            &mut emu,
            codec::ping(codec::BROADCAST_ID).unwrap().as_bytes(),
        );
        assert_eq!(r.iter().map(|p| p.id).collect::<Vec<_>>(), [1, 2]);
        assert_eq!(r[0].data(), &[0xFC, 0x03, FIRMWARE_VERSION]);
        // A hardware error: alert bit and torque off.
        a.lock().unwrap().devices[0].over_temperature = true;
        let r = run(
            &mut emu,
            codec::read(1, addr::HARDWARE_ERROR_STATUS, 1)
                .unwrap()
                .as_bytes(),
        );
        assert_eq!(r[0].status_error(), Some(0x80));
        assert_eq!(r[0].data(), &[hw_error::OVERHEATING]);
        assert_eq!(a.lock().unwrap().devices[0].mode, DeviceMode::Off);
        // Status Return Level 0: only PING answers.
        run(
            &mut emu,
            codec::write(2, addr::STATUS_RETURN_LEVEL, &[0])
                .unwrap()
                .as_bytes(),
        );
        assert!(run(&mut emu, codec::read(2, 132, 4).unwrap().as_bytes()).is_empty());
        assert_eq!(run(&mut emu, codec::ping(2).unwrap().as_bytes()).len(), 1);
    }
}
