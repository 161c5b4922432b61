//! The vehicle's motion as the autopilot streams it, folded into a snapshot the control cycle
//! reads without waiting.
//!
//! [`VehicleMotion::fold`] is pure: it takes one decoded message and the time it arrived.
//! [`VehicleLink`] is the I/O around it: one MAVLink connection to the vehicle's router, our
//! HEARTBEAT at 1 Hz, the stream requests ArduSub needs (ATTITUDE and HIGHRES_IMU are not sent
//! fast enough, or at all, by default), renewed now and then because ground stations reset rates.

use std::sync::Arc;
use std::time::{Duration, Instant};

use mavlink::{AsyncConnection, AsyncMavConnection, MavHeader, MessageData};
use nalgebra::{UnitQuaternion, Vector3};
use tokio::sync::watch;

use super::dialect::{self as d, MavMessage};

/// Standard gravity, m/s²: what an accelerometer at rest reads, upwards, and what takes the
/// IMU's specific force to the vehicle's acceleration. The protocol's own, so that `link`
/// needs nothing of the model (the model's constant is the same value: a test checks).
pub const STANDARD_GRAVITY_M_S2: f64 = 9.80665;

/// What the controller knows of the vehicle's motion, body frame FRD / world NED.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleMotion {
    /// Attitude, NED <- body.
    pub q_ned_body: UnitQuaternion<f64>,
    /// Body angular velocity, rad/s, FRD.
    pub omega_body: Vector3<f64>,
    /// Specific force measured by the IMU, m/s², FRD (reads (0, 0, -9.81) at rest, level).
    pub specific_force_body: Option<Vector3<f64>>,
    /// Velocity, m/s, NED (from LOCAL_POSITION_NED).
    pub velocity_ned: Option<Vector3<f64>>,
    /// Position, m, local NED (from LOCAL_POSITION_NED).
    pub position_ned: Option<Vector3<f64>>,
    /// When the attitude last arrived; `None` before the first ATTITUDE.
    pub attitude_stamp: Option<Instant>,
    pub imu_stamp: Option<Instant>,
    /// When LOCAL_POSITION_NED last arrived.
    pub position_stamp: Option<Instant>,
    /// Messages folded in, by kind.
    pub attitude_count: u64,
    pub imu_count: u64,
    /// Which message the attitude and the specific force last came from.
    pub attitude_source: AttitudeSource,
    pub imu_source: ImuSource,
    /// What the stamps are: the autopilot's own sample times on our clock (through TIMESYNC),
    /// or the arrival times.
    pub time_source: TimeSource,
    /// How long the last attitude took from the autopilot's sample to its arrival here (known
    /// with [`TimeSource::Timesync`] only).
    pub attitude_latency: Option<Duration>,
    /// The IMU's acceleration error, learned from the navigation's velocity.
    pub acceleration_bias: AccelerationBias,
}

/// The IMU's acceleration error, NED: what its offset and the attitude's error make of
/// gravity, learned from how far the velocity the IMU integrates strays from the navigation's
/// between two LOCAL_POSITION_NED (see [`VehicleMotion::predicted`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AccelerationBias {
    bias_ned: Vector3<f64>,
    /// The IMU's acceleration (less the bias) integrated since the last LOCAL_POSITION_NED.
    velocity_gain_ned: Vector3<f64>,
}

impl AccelerationBias {
    /// The bias learned so far, NED, m/s².
    pub fn ned(&self) -> Vector3<f64> {
        self.bias_ned
    }
}

/// What a [`VehicleMotion`]'s stamps mean.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum TimeSource {
    /// When the message arrived (no clock sync with the autopilot yet).
    #[default]
    Arrival,
    /// The message's own timestamp, on our clock through [`ClockSync`].
    Timesync,
}

/// Where the attitude comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum AttitudeSource {
    #[default]
    None,
    /// ATTITUDE (Euler angles; what ArduSub streams by default).
    Euler,
    /// ATTITUDE_QUATERNION.
    Quaternion,
}

/// Where the specific force comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ImuSource {
    #[default]
    None,
    /// HIGHRES_IMU (m/s²), preferred.
    Highres,
    /// SCALED_IMU / SCALED_IMU2 / RAW_IMU in milli-g (ArduPilot's units), used only while no
    /// HIGHRES_IMU has come for [`IMU_FALLBACK_AFTER`].
    MilliG,
}

/// The oldest a synced sample time may be at its arrival; older, the sync is taken as wrong.
pub const MAX_LATENCY: Duration = Duration::from_millis(500);

/// The autopilot's clock against ours, from TIMESYNC round trips (MAVLink's time
/// synchronisation: we send `tc1 = 0, ts1 = our time`, the autopilot answers with `tc1 = its
/// time`, `ts1` echoed). Each round trip gives an offset, exact if the two legs took as long;
/// the error is at most half the round trip, so the estimate is the offset of the shortest
/// of the last [`ClockSync::WINDOW`] round trips. Our time is ns since an epoch of the
/// caller's (the component's start). Pure: no clock of its own.
#[derive(Debug, Clone, Default)]
pub struct ClockSync {
    /// (round trip, offset = autopilot's time - ours), ns; the newest last.
    samples: [(i64, i64); Self::WINDOW],
    len: usize,
    next: usize,
    /// The `ts1` of the last request sent (only its answer is taken).
    pending: Option<i64>,
    /// Answers taken, and answers refused (unknown ts1, or a round trip too long).
    pub taken: u64,
    pub refused: u64,
}

impl ClockSync {
    pub const WINDOW: usize = 8;
    /// A round trip longer than this says nothing useful about the offset.
    pub const MAX_ROUND_TRIP_NS: i64 = 200_000_000;

    /// A request is going out at our time `now_ns`: the `ts1` to put in it.
    pub fn request(&mut self, now_ns: i64) -> i64 {
        let ts1 = now_ns.max(1);
        self.pending = Some(ts1);
        ts1
    }

    /// A TIMESYNC answer (`tc1` the autopilot's time, `ts1` ours echoed) arrived at our time
    /// `now_ns`. False if it answers no request of ours.
    pub fn answer(&mut self, tc1: i64, ts1: i64, now_ns: i64) -> bool {
        let rtt = now_ns - ts1;
        if self.pending != Some(ts1) || tc1 <= 0 || !(0..=Self::MAX_ROUND_TRIP_NS).contains(&rtt) {
            self.refused += 1;
            return false;
        }
        self.pending = None;
        let offset = tc1 - (ts1 + rtt / 2);
        // far from what we had: the autopilot's clock restarted (a reboot); start again
        if let Some((known, known_rtt)) = self.offset_ns() {
            if offset.saturating_sub(known).saturating_abs() > 100_000_000 + rtt + known_rtt {
                let (taken, refused) = (self.taken, self.refused);
                *self = Self {
                    taken,
                    refused,
                    ..Self::default()
                };
            }
        }
        self.samples[self.next] = (rtt, offset);
        self.next = (self.next + 1) % Self::WINDOW;
        self.len = (self.len + 1).min(Self::WINDOW);
        self.taken += 1;
        true
    }

    /// The autopilot's time minus ours, ns, and the round trip it was measured with.
    pub fn offset_ns(&self) -> Option<(i64, i64)> {
        self.samples[..self.len]
            .iter()
            .min_by_key(|(rtt, _)| *rtt)
            .map(|&(rtt, off)| (off, rtt))
    }

    /// The autopilot's time `boot_us` (µs since its boot) on our clock, given our epoch.
    pub fn local(&self, boot_us: u64, epoch: Instant) -> Option<Instant> {
        let (offset, _) = self.offset_ns()?;
        let ours_ns = i64::try_from(boot_us)
            .ok()?
            .checked_mul(1000)?
            .checked_sub(offset)?;
        let ours_ns = u64::try_from(ours_ns).ok()?;
        epoch.checked_add(Duration::from_nanos(ours_ns))
    }

    /// Forget everything (the autopilot rebooted).
    pub fn reset(&mut self) {
        *self = Self::default();
    }
}

/// How long HIGHRES_IMU may be missing before the milli-g IMU messages are used instead.
pub const IMU_FALLBACK_AFTER: Duration = Duration::from_millis(500);

impl Default for VehicleMotion {
    fn default() -> Self {
        Self {
            q_ned_body: UnitQuaternion::identity(),
            omega_body: Vector3::zeros(),
            specific_force_body: None,
            velocity_ned: None,
            position_ned: None,
            attitude_stamp: None,
            imu_stamp: None,
            position_stamp: None,
            time_source: TimeSource::Arrival,
            attitude_latency: None,
            acceleration_bias: AccelerationBias::default(),
            attitude_count: 0,
            imu_count: 0,
            attitude_source: AttitudeSource::None,
            imu_source: ImuSource::None,
        }
    }
}

impl VehicleMotion {
    /// Fold one message from the autopilot in, stamped with its arrival time. Returns true
    /// when it changed the snapshot.
    pub fn fold(&mut self, msg: &MavMessage, now: Instant) -> bool {
        self.fold_synced(msg, now, None)
    }

    /// Fold one message in, stamped with its own sample time where `sync` maps the
    /// autopilot's clock to ours (else with its arrival `now`). A mapped time after `now` is
    /// taken as `now`; one more than [`MAX_LATENCY`] before it means the sync is wrong (an
    /// autopilot reboot, say): the arrival time is used.
    pub fn fold_synced(
        &mut self,
        msg: &MavMessage,
        now: Instant,
        sync: Option<(&ClockSync, Instant)>,
    ) -> bool {
        let boot_us = match msg {
            MavMessage::ATTITUDE(a) => Some(u64::from(a.time_boot_ms) * 1000),
            MavMessage::ATTITUDE_QUATERNION(a) => Some(u64::from(a.time_boot_ms) * 1000),
            MavMessage::LOCAL_POSITION_NED(a) => Some(u64::from(a.time_boot_ms) * 1000),
            MavMessage::HIGHRES_IMU(a) => Some(a.time_usec),
            MavMessage::SCALED_IMU(a) => Some(u64::from(a.time_boot_ms) * 1000),
            MavMessage::SCALED_IMU2(a) => Some(u64::from(a.time_boot_ms) * 1000),
            MavMessage::RAW_IMU(a) => Some(a.time_usec),
            _ => None,
        };
        let sampled = match (boot_us, sync) {
            (Some(us), Some((sync, epoch))) => sync.local(us, epoch).and_then(|t| {
                let t = t.min(now);
                (now.saturating_duration_since(t) <= MAX_LATENCY).then_some(t)
            }),
            _ => None,
        };
        let stamp = sampled.unwrap_or(now);
        let changed = self.fold_at(msg, now, stamp);
        if changed {
            self.time_source = if sampled.is_some() {
                TimeSource::Timesync
            } else {
                TimeSource::Arrival
            };
            if matches!(
                msg,
                MavMessage::ATTITUDE(_) | MavMessage::ATTITUDE_QUATERNION(_)
            ) {
                self.attitude_latency = sampled.map(|t| now.saturating_duration_since(t));
            }
        }
        changed
    }

    /// Fold `msg` (arrived at `now`) with its sample stamped at `stamp`.
    fn fold_at(&mut self, msg: &MavMessage, now: Instant, stamp: Instant) -> bool {
        match msg {
            MavMessage::ATTITUDE(a) => {
                let (r, p, y) = (a.roll as f64, a.pitch as f64, a.yaw as f64);
                if !(r.is_finite() && p.is_finite() && y.is_finite()) {
                    return false;
                }
                self.q_ned_body = UnitQuaternion::from_euler_angles(r, p, y);
                let w = Vector3::new(a.rollspeed as f64, a.pitchspeed as f64, a.yawspeed as f64);
                if w.iter().all(|v| v.is_finite()) {
                    self.omega_body = w;
                }
                self.attitude_stamp = Some(stamp);
                self.attitude_count += 1;
                self.attitude_source = AttitudeSource::Euler;
                true
            }
            MavMessage::ATTITUDE_QUATERNION(a) => {
                let q = nalgebra::Quaternion::new(a.q1, a.q2, a.q3, a.q4).cast::<f64>();
                let w = Vector3::new(a.rollspeed, a.pitchspeed, a.yawspeed).cast::<f64>();
                let n = q.norm();
                if !(n.is_finite() && n > 0.5 && n < 1.5) {
                    return false;
                }
                self.q_ned_body = UnitQuaternion::from_quaternion(q);
                if w.iter().all(|v| v.is_finite()) {
                    self.omega_body = w;
                }
                self.attitude_stamp = Some(stamp);
                self.attitude_count += 1;
                self.attitude_source = AttitudeSource::Quaternion;
                true
            }
            MavMessage::SCALED_IMU(m) => self.fold_milli_g([m.xacc, m.yacc, m.zacc], now, stamp),
            MavMessage::SCALED_IMU2(m) => self.fold_milli_g([m.xacc, m.yacc, m.zacc], now, stamp),
            MavMessage::RAW_IMU(m) => self.fold_milli_g([m.xacc, m.yacc, m.zacc], now, stamp),
            MavMessage::HIGHRES_IMU(m) => {
                let f = Vector3::new(m.xacc as f64, m.yacc as f64, m.zacc as f64);
                if !f.iter().all(|v| v.is_finite()) {
                    return false;
                }
                self.integrate_acceleration(stamp);
                self.specific_force_body = Some(f);
                self.imu_stamp = Some(stamp);
                self.imu_count += 1;
                self.imu_source = ImuSource::Highres;
                true
            }
            MavMessage::LOCAL_POSITION_NED(m) => {
                let v = Vector3::new(m.vx as f64, m.vy as f64, m.vz as f64);
                let p = Vector3::new(m.x as f64, m.y as f64, m.z as f64);
                if !(v.iter().chain(p.iter()).all(|x| x.is_finite())) {
                    return false;
                }
                self.learn_acceleration_bias(v, stamp);
                self.velocity_ned = Some(v);
                self.position_ned = Some(p);
                self.position_stamp = Some(stamp);
                true
            }
            _ => false,
        }
    }

    /// A milli-g accelerometer reading (SCALED_IMU, RAW_IMU as ArduPilot fills it), taken only
    /// while HIGHRES_IMU is missing.
    fn fold_milli_g(&mut self, acc_mg: [i16; 3], now: Instant, stamp: Instant) -> bool {
        let highres_fresh = self.imu_source == ImuSource::Highres
            && self
                .imu_stamp
                .is_some_and(|t| now.saturating_duration_since(t) < IMU_FALLBACK_AFTER);
        if highres_fresh {
            return false;
        }
        const MILLI_G: f64 = 9.80665e-3;
        self.integrate_acceleration(stamp);
        self.specific_force_body = Some(Vector3::from(acc_mg.map(|a| f64::from(a) * MILLI_G)));
        self.imu_stamp = Some(stamp);
        self.imu_count += 1;
        self.imu_source = ImuSource::MilliG;
        true
    }

    /// How long the IMU's acceleration is trusted to carry the position and velocity forward
    /// (and how old it may be), s.
    pub const ACCELERATION_MAX_AGE_S: f64 = 0.2;
    /// The time constant of the acceleration bias's estimate, s.
    pub const ACCELERATION_BIAS_S: f64 = 3.0;
    /// A velocity older than this is not the vehicle's any more, s: four missed messages at
    /// ArduSub's default LOCAL_POSITION_NED rate (SRx_POSITION, 3 Hz). Past it
    /// [`Self::predicted`] leaves the velocity out (the position stays where it was carried).
    pub const VELOCITY_MAX_AGE_S: f64 = 1.5;
    /// The largest acceleration bias taken, m/s² (a larger one is a fault, not an offset).
    pub const ACCELERATION_BIAS_MAX_M_S2: f64 = 0.5;

    /// The IMU's acceleration in NED (gravity taken out with the attitude), m/s².
    fn acceleration_ned(&self) -> Option<Vector3<f64>> {
        self.specific_force_body
            .map(|f| self.q_ned_body * f + Vector3::new(0.0, 0.0, STANDARD_GRAVITY_M_S2))
    }

    /// The last acceleration (less the bias), held from its sample to `until` (within the
    /// span since the last position message), added to the velocity the IMU integrates.
    fn integrate_acceleration(&mut self, until: Instant) {
        let (Some(a), Some(t_a), Some(t_p)) =
            (self.acceleration_ned(), self.imu_stamp, self.position_stamp)
        else {
            return;
        };
        let from = t_a.max(t_p);
        let dt = until
            .saturating_duration_since(from)
            .as_secs_f64()
            .min(Self::ACCELERATION_MAX_AGE_S);
        self.acceleration_bias.velocity_gain_ned += (a - self.acceleration_bias.bias_ned) * dt;
    }

    /// A new velocity `v` from the navigation at `stamp`: the velocity the IMU integrated
    /// since the last one strays from it by what the bias (less its estimate) did.
    fn learn_acceleration_bias(&mut self, v: Vector3<f64>, stamp: Instant) {
        let fresh_imu = self
            .imu_stamp
            .zip(self.position_stamp)
            .is_some_and(|(a, p)| a > p);
        if let (Some(v0), Some(t0), true) = (self.velocity_ned, self.position_stamp, fresh_imu) {
            let span = stamp.saturating_duration_since(t0).as_secs_f64();
            if span > 0.0 && span <= 1.0 {
                self.integrate_acceleration(stamp);
                // v = v0 + Δv_true; the IMU's: v0 + Δv_true + (b − b̂)·span
                let stray = (v0 + self.acceleration_bias.velocity_gain_ned - v) / span;
                let k = span / (Self::ACCELERATION_BIAS_S + span);
                let b = self.acceleration_bias.bias_ned + stray * k;
                let max = Self::ACCELERATION_BIAS_MAX_M_S2;
                self.acceleration_bias.bias_ned = b.map(|x| x.clamp(-max, max));
            }
        }
        self.acceleration_bias.velocity_gain_ned = Vector3::zeros();
    }

    /// The motion carried forward to `now`: the position by the velocity over its age (and by
    /// the IMU's acceleration, fresh, over at most [`Self::ACCELERATION_MAX_AGE_S`] of it), the
    /// attitude by the body rate over its age (each age capped, so that a stalled stream is
    /// not extrapolated far). The autopilot sends the position at a few Hz and the attitude at
    /// tens: a target held still in the world moves in the arm's base frame in steps between
    /// messages, and a step is a velocity spike to the control law; carried forward, it moves
    /// smoothly. A velocity older than [`Self::VELOCITY_MAX_AGE_S`] is left out: a stream that
    /// stopped (a DVL that lost the bottom) must not hold the last velocity for what the
    /// vehicle does now. Stamps and counts are kept.
    pub fn predicted(&self, now: Instant) -> Self {
        let mut m = *self;
        let age = |t: Option<Instant>, cap: f64| {
            t.map_or(0.0, |t| {
                now.saturating_duration_since(t).as_secs_f64().min(cap)
            })
        };
        if let (Some(p), Some(v)) = (m.position_ned.as_mut(), m.velocity_ned) {
            let dt = age(self.position_stamp, 0.5);
            *p += v * dt;
            // and by the IMU's acceleration over the first 0.2 s of that (a fresh one only):
            // in waves the velocity changes by tens of mm/s between two position messages
            // (less its bias: what an offset and the attitude's error make of gravity)
            if let (Some(a), true) = (
                self.acceleration_ned(),
                age(self.imu_stamp, 1.0) < Self::ACCELERATION_MAX_AGE_S,
            ) {
                let a = a - self.acceleration_bias.bias_ned;
                let ta = dt.min(Self::ACCELERATION_MAX_AGE_S);
                *p += a * (0.5 * ta * ta);
                m.velocity_ned = Some(v + a * ta);
            }
        }
        let dt = age(self.attitude_stamp, 0.2);
        if dt > 0.0 {
            m.q_ned_body = self.q_ned_body * UnitQuaternion::from_scaled_axis(self.omega_body * dt);
        }
        // the position stays as carried (its 0.5 s cap reached long before), without a step
        if let Some(t) = self.position_stamp {
            if now.saturating_duration_since(t).as_secs_f64() > Self::VELOCITY_MAX_AGE_S {
                m.velocity_ned = None;
            }
        }
        m
    }

    /// One line for the log: each quantity's age and source, and what the stamps mean.
    pub fn summary(&self, now: Instant) -> String {
        let age = |t: Option<Instant>| {
            t.map_or("none".to_owned(), |t| {
                format!(
                    "{:.0} ms old",
                    now.saturating_duration_since(t).as_secs_f64() * 1e3
                )
            })
        };
        let attitude = match self.attitude_source {
            AttitudeSource::None => "none",
            AttitudeSource::Euler => "ATTITUDE",
            AttitudeSource::Quaternion => "ATTITUDE_QUATERNION",
        };
        let imu = match self.imu_source {
            ImuSource::None => "none",
            ImuSource::Highres => "HIGHRES_IMU",
            ImuSource::MilliG => "SCALED_IMU/RAW_IMU",
        };
        let stamps = match (self.time_source, self.attitude_latency) {
            (TimeSource::Timesync, Some(l)) => format!(
                "sample times through TIMESYNC, attitude {:.1} ms in transit",
                l.as_secs_f64() * 1e3
            ),
            (TimeSource::Timesync, None) => "sample times through TIMESYNC".to_owned(),
            (TimeSource::Arrival, _) => "arrival times (no TIMESYNC)".to_owned(),
        };
        format!(
            "attitude {} ({attitude}, {} so far), specific force {} ({imu}), position {}; {stamps}",
            age(self.attitude_stamp),
            self.attitude_count,
            age(self.imu_stamp),
            age(self.position_stamp),
        )
    }

    /// Age of the attitude at `now`; `None` if none has arrived.
    pub fn attitude_age(&self, now: Instant) -> Option<Duration> {
        self.attitude_stamp
            .map(|t| now.saturating_duration_since(t))
    }
}

/// Our identity on the vehicle's MAVLink network.
#[derive(Debug, Clone)]
pub struct LinkIdentity {
    pub system_id: u8,
    pub component_id: u8,
    /// The autopilot to ask for streams.
    pub autopilot_system_id: u8,
    pub autopilot_component_id: u8,
    /// Rates asked of the autopilot, Hz.
    pub attitude_hz: f64,
    pub imu_hz: f64,
    pub position_hz: f64,
}

impl Default for LinkIdentity {
    fn default() -> Self {
        Self {
            system_id: 1,
            component_id: d::MavComponent::MAV_COMP_ID_USER1 as u8,
            autopilot_system_id: 1,
            autopilot_component_id: 1,
            attitude_hz: 50.0,
            imu_hz: 50.0,
            position_hz: 10.0,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error("MAVLink connection {address}: {source}")]
    Connect {
        address: String,
        #[source]
        source: std::io::Error,
    },
}

/// How often stream requests are renewed.
const RENEW_STREAMS: Duration = Duration::from_secs(10);

/// One MAVLink connection to the vehicle: it keeps a [`VehicleMotion`] up to date in a watch
/// channel and sends our heartbeat.
pub struct VehicleLink {
    conn: Arc<AsyncConnection<MavMessage>>,
    id: LinkIdentity,
}

impl VehicleLink {
    /// Connect to `address` (mavlink crate syntax: `tcpout:127.0.0.1:5777`, `udpout:...`).
    pub async fn connect(address: &str, id: LinkIdentity) -> Result<Self, LinkError> {
        let conn = mavlink::connect_async::<MavMessage>(address)
            .await
            .map_err(|source| LinkError::Connect {
                address: address.to_owned(),
                source,
            })?;
        Ok(Self {
            conn: Arc::from(conn),
            id,
        })
    }

    fn header(&self) -> MavHeader {
        MavHeader {
            system_id: u32::from(self.id.system_id),
            component_id: self.id.component_id,
            sequence: 0,
        }
    }

    fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(d::HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: d::MavType::MAV_TYPE_GENERIC,
            autopilot: d::MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: d::MavModeFlag::empty(),
            system_status: d::MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    fn interval_request(&self, msg_id: u32, hz: f64) -> MavMessage {
        MavMessage::COMMAND_LONG(d::COMMAND_LONG_DATA {
            target_system: self.id.autopilot_system_id,
            target_component: self.id.autopilot_component_id,
            command: d::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            confirmation: 0,
            param1: msg_id as f32,
            param2: if hz > 0.0 { (1e6 / hz) as f32 } else { -1.0 },
            param3: 0.0,
            param4: 0.0,
            param5: 0.0,
            param6: 0.0,
            param7: 0.0,
        })
    }

    /// Run until `stop` flips to true: receive and fold, heartbeat at 1 Hz, renew the stream
    /// requests every 10 s. Send errors are logged (rate-limited by their 1 Hz cadence) and
    /// the loop goes on; the snapshot's stamps tell the cycle how old the data is.
    pub async fn run(self, tx: watch::Sender<VehicleMotion>, mut stop: watch::Receiver<bool>) {
        let sender = self.conn.clone();
        let header = self.header();
        let requests = [
            self.interval_request(d::ATTITUDE_DATA::ID, self.id.attitude_hz),
            self.interval_request(d::HIGHRES_IMU_DATA::ID, self.id.imu_hz),
            self.interval_request(d::LOCAL_POSITION_NED_DATA::ID, self.id.position_hz),
        ];
        let mut beat = tokio::time::interval(Duration::from_secs(1));
        let mut renew = tokio::time::interval(RENEW_STREAMS);
        loop {
            tokio::select! {
                _ = stop.changed() => {
                    if *stop.borrow() { return; }
                }
                _ = beat.tick() => {
                    if let Err(e) = sender.send(&header, &Self::heartbeat()).await {
                        log::warn!("MAVLink heartbeat not sent: {e}");
                    }
                }
                _ = renew.tick() => {
                    for r in &requests {
                        if let Err(e) = sender.send(&header, r).await {
                            log::warn!("MAVLink stream request not sent: {e}");
                        }
                    }
                }
                got = self.conn.recv() => {
                    match got {
                        Ok((h, msg)) => {
                            if h.system_id == u32::from(self.id.autopilot_system_id)
                                && h.component_id == self.id.autopilot_component_id
                            {
                                let now = Instant::now();
                                tx.send_if_modified(|m| m.fold(&msg, now));
                            }
                        }
                        Err(e) => {
                            log::debug!("MAVLink receive: {e}");
                            tokio::time::sleep(Duration::from_millis(10)).await;
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_protocols_gravity_is_the_models() {
        assert_eq!(STANDARD_GRAVITY_M_S2, crate::model::STANDARD_GRAVITY_M_S2);
    }

    fn attitude(r: f32, p: f32, y: f32) -> MavMessage {
        MavMessage::ATTITUDE(d::ATTITUDE_DATA {
            time_boot_ms: 0,
            roll: r,
            pitch: p,
            yaw: y,
            rollspeed: 0.1,
            pitchspeed: -0.2,
            yawspeed: 0.0,
        })
    }

    /// One TIMESYNC round trip: the request leaves at our `t_ns`, takes `up` ns to the
    /// autopilot (whose clock reads ours + `offset`), the answer `down` ns back.
    fn round_trip(s: &mut ClockSync, t_ns: i64, offset: i64, up: i64, down: i64) -> bool {
        let ts1 = s.request(t_ns);
        s.answer(t_ns + up + offset, ts1, t_ns + up + down)
    }

    #[test]
    fn the_clock_offset_is_that_of_the_shortest_round_trip() {
        let mut s = ClockSync::default();
        assert_eq!(s.offset_ns(), None);
        let offset = 12_345_678_901; // the autopilot booted 12.3 s before us
                                     // a slow round trip, asymmetric: the estimate is off by half the difference of the legs
        assert!(round_trip(
            &mut s,
            1_000_000_000,
            offset,
            30_000_000,
            2_000_000
        ));
        let (o, rtt) = s.offset_ns().unwrap();
        assert_eq!(rtt, 32_000_000);
        assert_eq!(o - offset, 14_000_000);
        // a quick one replaces it: within half its round trip
        assert!(round_trip(&mut s, 2_000_000_000, offset, 300_000, 200_000));
        let (o, rtt) = s.offset_ns().unwrap();
        assert_eq!(rtt, 500_000);
        assert!((o - offset).abs() <= 250_000, "{}", o - offset);
        // later slow ones do not spoil it, until the window forgets the quick one
        for k in 0..ClockSync::WINDOW as i64 - 1 {
            assert!(round_trip(
                &mut s,
                3_000_000_000 + k,
                offset,
                9_000_000,
                1_000_000
            ));
            assert_eq!(s.offset_ns().unwrap().1, 500_000);
        }
        assert!(round_trip(
            &mut s,
            4_000_000_000,
            offset,
            9_000_000,
            1_000_000
        ));
        assert_eq!(s.offset_ns().unwrap().1, 10_000_000);
        // an answer to no request of ours, or a stale one, is refused
        assert!(!s.answer(offset + 5, 777, 5_000_000_000));
        let ts1 = s.request(6_000_000_000);
        assert!(!s.answer(offset + 6_000_000_000, ts1 - 1, 6_001_000_000));
        assert!(!s.answer(offset + 6_000_000_000, ts1, 6_000_000_000 + 300_000_000));
        assert_eq!(s.refused, 3);
    }

    #[test]
    fn extreme_clock_values_neither_overflow_nor_panic() {
        let epoch = Instant::now();
        let mut s = ClockSync::default();
        // the autopilot's clock behind ours: a sample time at the end of i64 overflows the sum
        assert!(round_trip(&mut s, 1_000_000, -900_000, 100, 100));
        assert_eq!(s.local(9_223_372_036_854_775, epoch), None);
        assert_eq!(s.local(u64::MAX, epoch), None);
        // an answer at the end of i64: taken as a reboot, no overflow on the way
        let ts1 = s.request(2_000_000);
        assert!(s.answer(i64::MAX, ts1, 2_000_100));
        assert!(s.offset_ns().is_some_and(|(o, _)| o > 0));
    }

    #[test]
    fn an_autopilot_reboot_starts_the_sync_again() {
        let mut s = ClockSync::default();
        let t = 50_000_000_000;
        assert!(round_trip(&mut s, t, 40_000_000_000, 100_000, 100_000));
        // rebooted: its clock now reads ours - 49 s
        assert!(round_trip(
            &mut s,
            t + 1_000_000_000,
            -49_000_000_000,
            2_000_000,
            2_000_000
        ));
        let (o, rtt) = s.offset_ns().unwrap();
        assert_eq!((o, rtt), (-49_000_000_000, 4_000_000));
    }

    #[test]
    fn synced_samples_are_stamped_with_their_own_time_and_their_latency_known() {
        let epoch = Instant::now();
        let mut s = ClockSync::default();
        // the autopilot booted 10 s before us (its clock = ours + 10 s)
        assert!(round_trip(
            &mut s,
            1_000_000_000,
            10_000_000_000,
            100_000,
            100_000
        ));
        let mut m = VehicleMotion::default();
        // at our 2.000 s an ATTITUDE sampled at its 11.960 s (our 1.960 s) arrives: 40 ms old
        let now = epoch + Duration::from_secs(2);
        let mut a = attitude(0.1, 0.0, 0.0);
        if let MavMessage::ATTITUDE(x) = &mut a {
            x.time_boot_ms = 11_960;
        }
        assert!(m.fold_synced(&a, now, Some((&s, epoch))));
        assert_eq!(m.time_source, TimeSource::Timesync);
        let age = m.attitude_age(now).unwrap();
        assert!(
            (age.as_secs_f64() - 0.040).abs() < 1e-3,
            "{age:?}: the transport's 40 ms count"
        );
        assert_eq!(m.attitude_latency, Some(age));
        // and the prediction carries the attitude over those 40 ms
        let p = m.predicted(now);
        let (roll, _, _) = p.q_ned_body.euler_angles();
        assert!((roll - (0.1 + 0.1 * 0.040)).abs() < 1e-4, "{roll}");
        // a sample time after the arrival is the arrival; one 2 s old means a wrong sync
        if let MavMessage::ATTITUDE(x) = &mut a {
            x.time_boot_ms = 12_100;
        }
        assert!(m.fold_synced(&a, now, Some((&s, epoch))));
        assert_eq!(m.attitude_age(now), Some(Duration::ZERO));
        if let MavMessage::ATTITUDE(x) = &mut a {
            x.time_boot_ms = 10_000;
        }
        assert!(m.fold_synced(&a, now, Some((&s, epoch))));
        assert_eq!(m.time_source, TimeSource::Arrival);
        assert_eq!(m.attitude_latency, None);
        // no sync: arrival times
        let mut plain = VehicleMotion::default();
        assert!(plain.fold_synced(&a, now, Some((&ClockSync::default(), epoch))));
        assert_eq!(plain.time_source, TimeSource::Arrival);
        assert_eq!(plain.attitude_age(now), Some(Duration::ZERO));
    }

    #[test]
    fn non_finite_values_are_not_folded() {
        let mut m = VehicleMotion::default();
        assert!(!m.fold(&attitude(f32::NAN, 0.0, 0.0), Instant::now()));
        assert!(m.attitude_stamp.is_none());
    }

    #[test]
    fn the_fallbacks_fill_in_for_attitude_and_highres_imu_and_say_so() {
        let t0 = Instant::now();
        let mut m = VehicleMotion::default();
        // a quarter turn of yaw as a quaternion [w, x, y, z]
        let h = std::f32::consts::FRAC_1_SQRT_2;
        assert!(m.fold(
            &MavMessage::ATTITUDE_QUATERNION(d::ATTITUDE_QUATERNION_DATA {
                q1: h,
                q4: h,
                yawspeed: 0.3,
                ..Default::default()
            }),
            t0
        ));
        assert_eq!(m.attitude_source, AttitudeSource::Quaternion);
        assert!((m.q_ned_body.euler_angles().2 - std::f64::consts::FRAC_PI_2).abs() < 1e-6);
        assert!((m.omega_body.z - 0.3).abs() < 1e-6);
        // a quaternion far from unit length is not an attitude
        assert!(!m.fold(
            &MavMessage::ATTITUDE_QUATERNION(d::ATTITUDE_QUATERNION_DATA::default()),
            t0
        ));
        // milli-g, while there is no HIGHRES_IMU
        let scaled = MavMessage::SCALED_IMU(d::SCALED_IMU_DATA {
            zacc: -1000,
            ..Default::default()
        });
        assert!(m.fold(&scaled, t0));
        assert_eq!(m.imu_source, ImuSource::MilliG);
        assert!((m.specific_force_body.unwrap().z + 9.80665).abs() < 1e-9);
        // HIGHRES_IMU takes over, and the milli-g messages are ignored while it keeps coming
        let highres = MavMessage::HIGHRES_IMU(d::HIGHRES_IMU_DATA {
            zacc: -9.7,
            ..Default::default()
        });
        assert!(m.fold(&highres, t0));
        assert!(!m.fold(&scaled, t0 + Duration::from_millis(100)));
        assert_eq!(m.imu_source, ImuSource::Highres);
        // ... and used again once it has stopped
        assert!(m.fold(&scaled, t0 + Duration::from_secs(1)));
        assert_eq!(m.imu_source, ImuSource::MilliG);
    }

    #[test]
    fn the_motion_is_carried_forward_by_the_rates_over_its_age_and_no_further_than_the_caps() {
        let t0 = Instant::now();
        let mut m = VehicleMotion::default();
        assert!(m.fold(&attitude(0.0, 0.0, 0.0), t0));
        assert!(m.fold(
            &MavMessage::LOCAL_POSITION_NED(d::LOCAL_POSITION_NED_DATA {
                time_boot_ms: 0,
                x: 1.0,
                y: 2.0,
                z: 5.0,
                vx: 0.2,
                vy: -0.1,
                vz: 0.0,
            }),
            t0
        ));
        let p = m.predicted(t0 + Duration::from_millis(100));
        let pos = p.position_ned.expect("position");
        assert!((pos - Vector3::new(1.02, 1.99, 5.0)).norm() < 1e-6, "{pos}");
        // 0.1 s at (0.1, -0.2, 0) rad/s
        let (r, pi, _) = p.q_ned_body.euler_angles();
        assert!(
            (r - 0.01).abs() < 1e-4 && (pi + 0.02).abs() < 1e-4,
            "{r} {pi}"
        );
        // stamps and counts untouched; a stalled stream is carried 0.5 s (position) at most
        assert_eq!(p.position_stamp, m.position_stamp);
        assert_eq!(p.attitude_count, 1);
        let far = m.predicted(t0 + Duration::from_secs(10));
        let pos = far.position_ned.expect("position");
        assert!((pos - Vector3::new(1.1, 1.95, 5.0)).norm() < 1e-6, "{pos}");
        // and its velocity is left out past VELOCITY_MAX_AGE_S (the position where it was
        // carried, no step)
        let late = |ms| m.predicted(t0 + Duration::from_millis(ms));
        assert!(late(1400).velocity_ned.is_some());
        let gone = late(1600);
        assert!(gone.velocity_ned.is_none() && far.velocity_ned.is_none());
        let pos = gone.position_ned.expect("position");
        assert!((pos - Vector3::new(1.1, 1.95, 5.0)).norm() < 1e-6, "{pos}");
        // nothing to carry without a velocity
        let still = VehicleMotion::default().predicted(t0);
        assert_eq!(still.position_ned, None);
    }

    #[test]
    fn the_position_is_carried_forward_by_a_fresh_imu_acceleration_too() {
        let t0 = Instant::now();
        let mut m = VehicleMotion::default();
        assert!(m.fold(&attitude(0.0, 0.0, 0.0), t0));
        assert!(m.fold(
            &MavMessage::LOCAL_POSITION_NED(d::LOCAL_POSITION_NED_DATA {
                x: 1.0,
                vx: 0.2,
                ..Default::default()
            }),
            t0
        ));
        // level, accelerating at 0.5 m/s² north: the IMU reads (0.5, 0, -g)
        let g = STANDARD_GRAVITY_M_S2 as f32;
        let imu = |at| {
            let mut m = m;
            assert!(m.fold(
                &MavMessage::HIGHRES_IMU(d::HIGHRES_IMU_DATA {
                    xacc: 0.5,
                    zacc: -g,
                    ..Default::default()
                }),
                at
            ));
            m
        };
        let p = imu(t0).predicted(t0 + Duration::from_millis(100));
        // 1 + 0.2·0.1 + ½·0.5·0.1²
        let pos = p.position_ned.expect("position");
        assert!((pos.x - 1.0225).abs() < 1e-5, "{pos}");
        let v = p.velocity_ned.expect("velocity");
        assert!((v.x - 0.25).abs() < 1e-5, "{v}");
        // the acceleration acts over 0.2 s at most, and only while the IMU is fresh
        let far = imu(t0 + Duration::from_millis(300)).predicted(t0 + Duration::from_millis(400));
        let pos = far.position_ned.expect("position");
        assert!(
            (pos.x - (1.0 + 0.2 * 0.4 + 0.25 * 0.04)).abs() < 1e-5,
            "{pos}"
        );
        let stale = imu(t0 - Duration::from_millis(300)).predicted(t0 + Duration::from_millis(100));
        let pos = stale.position_ned.expect("position");
        assert!((pos.x - 1.02).abs() < 1e-5, "{pos}");
    }

    /// An accelerometer's offset (or an attitude error, which leaks gravity) reads as an
    /// acceleration the navigation's velocity does not show: in waves (0.2 m/s² at 1 rad/s)
    /// with 50 mm/s² of offset north, the bias is learned from the velocity the IMU integrates
    /// between two LOCAL_POSITION_NED, and the position is carried by the true acceleration.
    #[test]
    fn the_imus_offset_is_learned_from_the_navigations_velocity() {
        let t0 = Instant::now();
        let mut m = VehicleMotion::default();
        assert!(m.fold(&attitude(0.0, 0.0, 0.0), t0));
        let g = STANDARD_GRAVITY_M_S2 as f32;
        let (amp, bias) = (0.2, 0.05);
        let at = |k: u32| t0 + Duration::from_millis(20 * u64::from(k));
        // 30 s: the IMU at 50 Hz, the position at 10 Hz
        for k in 0..1500u32 {
            let t = 0.02 * f64::from(k);
            assert!(m.fold(
                &MavMessage::HIGHRES_IMU(d::HIGHRES_IMU_DATA {
                    xacc: (amp * t.sin() + bias) as f32,
                    zacc: -g,
                    ..Default::default()
                }),
                at(k)
            ));
            if k % 5 == 0 {
                assert!(m.fold(
                    &MavMessage::LOCAL_POSITION_NED(d::LOCAL_POSITION_NED_DATA {
                        x: (-amp * t.sin()) as f32,
                        vx: (-amp * t.cos()) as f32 + amp as f32,
                        ..Default::default()
                    }),
                    at(k)
                ));
            }
        }
        let b = m.acceleration_bias.ned();
        assert!(
            (b.x - bias).abs() < 0.1 * bias && b.y.abs() < 1e-3 && b.z.abs() < 1e-3,
            "{b}"
        );
        // carried 0.1 s from the last position message (t = 29.9 s): by its velocity and the
        // true acceleration, not the offset's ½·0.05·0.1² = 0.25 mm
        let t_last = 29.9_f64;
        let p = m.predicted(at(1495) + Duration::from_millis(100));
        let v = -amp * t_last.cos() + amp;
        let want = -amp * t_last.sin() + v * 0.1 + 0.5 * amp * t_last.sin() * 0.01;
        let x = p.position_ned.expect("position").x;
        assert!((x - want).abs() < 0.05e-3, "{x} against {want}");
    }
}
