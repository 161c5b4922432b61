//! An ArduSub-like autopilot (system 1, component 1) on the [`hub`](crate::hub), and
//! [`serve_vehicle`]: hub + autopilot + the vehicle motion published in real time.
//!
//! What it sends, from the vehicle's kinematics read from a
//! `tokio::sync::watch::Receiver<VehicleKinematics>` (published by the plant, by
//! [`serve_vehicle`]'s motion task, or by a test):
//!
//! | message              | default rate | content |
//! |----------------------|--------------|---------|
//! | HEARTBEAT            | 1 Hz         | MAV_TYPE_SUBMARINE, MAV_AUTOPILOT_ARDUPILOTMEGA, custom mode 19 (MANUAL), disarmed |
//! | ATTITUDE             | 10 Hz        | roll, pitch, yaw \[rad\]; body rates p, q, r \[rad/s\] (SRx_EXTRA1) |
//! | LOCAL_POSITION_NED   | 3 Hz         | position \[m\], velocity \[m/s\], NED (SRx_POSITION) |
//! | RAW_IMU              | 2 Hz         | specific force in mG (gravity included: level at rest z = -1000), rates in mrad/s, field in mgauss (SRx_RAW_SENS) |
//! | SYSTEM_TIME          | 1 Hz         | unix time, boot time |
//! | HIGHRES_IMU          | off          | specific force \[m/s^2\], rates \[rad/s\], field \[gauss\], pressure \[hPa\] |
//! | ATTITUDE_QUATERNION  | off          | q_ned_body \[w, x, y, z\], body rates |
//!
//! The specific force in RAW_IMU and HIGHRES_IMU is the accelerometer's reading: the true one
//! with an offset per axis and white noise ([`ImuErrors`], figures of the MEMS IMUs in the
//! vehicles' autopilots); the rest is the kinematics as they are.
//!
//! Commands (COMMAND_LONG or COMMAND_INT, only when addressed to our system id and to our
//! component id or 0), each answered with COMMAND_ACK:
//! - MAV_CMD_SET_MESSAGE_INTERVAL (param1 message id, param2 interval in us; -1 = off,
//!   0 = default rate): ACCEPTED; UNSUPPORTED for a message we do not stream; DENIED for a bad
//!   interval.
//! - MAV_CMD_GET_MESSAGE_INTERVAL, or MAV_CMD_REQUEST_MESSAGE for MESSAGE_INTERVAL (param2 the
//!   message id): MESSAGE_INTERVAL, then ACCEPTED.
//! - MAV_CMD_REQUEST_MESSAGE (param1 message id): ACCEPTED and one instance of the message
//!   (also AUTOPILOT_VERSION), UNSUPPORTED otherwise.
//! - anything else: UNSUPPORTED.
//!
//! TIMESYNC requests (tc1 = 0) are answered with tc1 = the boot clock in ns. The boot clock is
//! the [`Clock`]; motion messages are stamped with the time of their kinematics sample
//! (`VehicleKinematics::t_s`, same clock).

use crate::hub::{Hub, HubConfig, HubError, HubPort, HubSender, RawFrame};
use crate::vehicle_motion::{
    VehicleKinematics, VehicleMotion, VehicleMotionConfig, VehicleMotionError,
};
use mavarm::link::dialect::{self as d, MavMessage};
use mavlink::{MavHeader, MessageData};
use nalgebra::Vector3;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, watch};
use tokio::task::JoinHandle;

/// ArduSub's MANUAL flight mode number (HEARTBEAT custom_mode).
pub const ARDUSUB_MODE_MANUAL: u32 = 19;

/// The simulation's time source is the library's [`Clock`]; real time is
/// [`MonotonicClock`] (the plant's own time is `system::PlantClock`).
pub use mavarm::runtime::{Clock, MonotonicClock};

/// Autopilot configuration. Rates in Hz; 0 = not streamed.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AutopilotConfig {
    /// MAVLink system id (ArduSub: 1).
    pub system_id: u8,
    /// MAVLink component id (MAV_COMP_ID_AUTOPILOT1 = 1).
    pub component_id: u8,
    /// HEARTBEAT rate.
    pub heartbeat_hz: f64,
    /// ATTITUDE rate (ArduSub SRx_EXTRA1 default 10 Hz).
    pub attitude_hz: f64,
    /// LOCAL_POSITION_NED rate (SRx_POSITION default 3 Hz).
    pub local_position_ned_hz: f64,
    /// RAW_IMU rate (SRx_RAW_SENS default 2 Hz).
    pub raw_imu_hz: f64,
    /// SYSTEM_TIME rate.
    pub system_time_hz: f64,
    /// HIGHRES_IMU rate (off by default).
    pub highres_imu_hz: f64,
    /// ATTITUDE_QUATERNION rate (off by default).
    pub attitude_quaternion_hz: f64,
    /// Earth's magnetic field in NED \[gauss\].
    pub mag_field_ned_gauss: [f64; 3],
    /// Air pressure at the surface \[hPa\].
    pub surface_pressure_hpa: f64,
    /// Water density for the depth-to-pressure mapping \[kg/m^3\].
    pub water_density_kg_m3: f64,
    /// Water temperature \[degC\].
    pub temperature_degc: f64,
    /// The accelerometer's noise density \[µg/√Hz\] (the ICM-20602 of a Pixhawk or a Navigator:
    /// 100 µg/√Hz in its datasheet), over `accel_noise_bandwidth_hz`.
    pub accel_noise_density_ug_per_sqrt_hz: f64,
    /// The bandwidth of the specific force the autopilot reports \[Hz\] (ArduPilot's
    /// INS_ACCEL_FILTER, 20 Hz by default).
    pub accel_noise_bandwidth_hz: f64,
    /// What the accelerometer calibration leaves of each axis's offset \[mg\]: drawn per axis
    /// in ± this from the seed (an ICM-20948's zero-g level moves ±0.8 mg/°C in its datasheet;
    /// a few °C between the calibration in air and the water).
    pub accel_bias_mg: f64,
    /// Seeds the IMU's errors (the scenario's seed).
    pub seed: u64,
}

impl Default for AutopilotConfig {
    fn default() -> Self {
        Self {
            system_id: 1,
            component_id: 1,
            heartbeat_hz: 1.0,
            attitude_hz: 10.0,
            local_position_ned_hz: 3.0,
            raw_imu_hz: 2.0,
            system_time_hz: 1.0,
            highres_imu_hz: 0.0,
            attitude_quaternion_hz: 0.0,
            mag_field_ned_gauss: [0.2, 0.0, 0.45],
            surface_pressure_hpa: 1013.25,
            water_density_kg_m3: mavarm::model::SEA_WATER_DENSITY_KG_M3,
            temperature_degc: 15.0,
            accel_noise_density_ug_per_sqrt_hz: 100.0,
            accel_noise_bandwidth_hz: 20.0,
            accel_bias_mg: 5.0,
            seed: 0,
        }
    }
}

/// The accelerometer's errors on the specific force the IMU messages report: a constant
/// offset per axis and white noise, both from [`AutopilotConfig`] and its seed.
#[derive(Debug, Clone)]
pub struct ImuErrors {
    bias_m_s2: Vector3<f64>,
    noise_std_m_s2: f64,
    rng: rand_chacha::ChaCha8Rng,
}

impl ImuErrors {
    pub fn new(config: &AutopilotConfig) -> Self {
        use rand::{Rng, SeedableRng};
        let mg = crate::vehicle_motion::GRAVITY_M_S2 * 1e-3;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(config.seed ^ 0x1A0C_E1E7);
        let b = config.accel_bias_mg.abs() * mg;
        let bias_m_s2 = if b > 0.0 {
            Vector3::from_fn(|_, _| rng.gen_range(-b..=b))
        } else {
            Vector3::zeros()
        };
        // the noise density over the reported bandwidth (a first-order filter's noise
        // bandwidth is π/2 its corner)
        let bw = config.accel_noise_bandwidth_hz.max(0.0) * std::f64::consts::FRAC_PI_2;
        let noise_std_m_s2 =
            config.accel_noise_density_ug_per_sqrt_hz.max(0.0) * 1e-3 * mg * bw.sqrt();
        Self {
            bias_m_s2,
            noise_std_m_s2,
            rng,
        }
    }

    /// The offsets drawn, m/s², body axes.
    pub fn bias_m_s2(&self) -> Vector3<f64> {
        self.bias_m_s2
    }

    /// `k` as message `msg_id` reports it: as the accelerometer reads it in the IMU messages,
    /// as it is in the others.
    pub fn for_message(&mut self, msg_id: u32, k: &VehicleKinematics) -> VehicleKinematics {
        if msg_id == d::RAW_IMU_DATA::ID || msg_id == d::HIGHRES_IMU_DATA::ID {
            self.apply(k)
        } else {
            *k
        }
    }

    /// `k` as the accelerometer reads it (for the IMU messages).
    pub fn apply(&mut self, k: &VehicleKinematics) -> VehicleKinematics {
        use rand_distr::{Distribution, StandardNormal};
        let mut out = *k;
        let sd = self.noise_std_m_s2;
        let rng = &mut self.rng;
        let noise = Vector3::from_fn(|_, _| {
            let z: f64 = StandardNormal.sample(rng);
            z * sd
        });
        out.specific_force_body_m_s2 += self.bias_m_s2 + noise;
        out
    }
}

/// The messages the autopilot streams, with their ids.
const STREAMS: [u32; 7] = [
    d::HEARTBEAT_DATA::ID,
    d::ATTITUDE_DATA::ID,
    d::LOCAL_POSITION_NED_DATA::ID,
    d::RAW_IMU_DATA::ID,
    d::SYSTEM_TIME_DATA::ID,
    d::HIGHRES_IMU_DATA::ID,
    d::ATTITUDE_QUATERNION_DATA::ID,
];

fn interval_of(hz: f64) -> Option<Duration> {
    (hz.is_finite() && hz > 0.0).then(|| Duration::from_secs_f64(1.0 / hz))
}

impl AutopilotConfig {
    fn default_interval(&self, msg_id: u32) -> Option<Duration> {
        let hz = match msg_id {
            d::HEARTBEAT_DATA::ID => self.heartbeat_hz,
            d::ATTITUDE_DATA::ID => self.attitude_hz,
            d::LOCAL_POSITION_NED_DATA::ID => self.local_position_ned_hz,
            d::RAW_IMU_DATA::ID => self.raw_imu_hz,
            d::SYSTEM_TIME_DATA::ID => self.system_time_hz,
            d::HIGHRES_IMU_DATA::ID => self.highres_imu_hz,
            d::ATTITUDE_QUATERNION_DATA::ID => self.attitude_quaternion_hz,
            _ => 0.0,
        };
        interval_of(hz)
    }
}

#[derive(Debug, Clone, Copy)]
struct Stream {
    msg_id: u32,
    interval: Option<Duration>,
    next: Instant,
}

/// Mapping of a sample to the messages (pure; also used by tests).
pub struct MessageBuilder<'a> {
    /// The configuration.
    pub config: &'a AutopilotConfig,
}

fn clamp_i16(v: f64) -> i16 {
    v.round().clamp(i16::MIN as f64, i16::MAX as f64) as i16
}

impl MessageBuilder<'_> {
    /// The message `msg_id` for sample `k` at boot time `now_s`, if we produce it.
    pub fn build(&self, msg_id: u32, k: &VehicleKinematics, now_s: f64) -> Option<MavMessage> {
        let ms = |t: f64| (t.max(0.0) * 1000.0) as u32;
        let us = |t: f64| (t.max(0.0) * 1e6) as u64;
        let r_body_ned = k.q_ned_body.inverse();
        let mag_body_gauss: Vector3<f64> =
            r_body_ned * Vector3::from(self.config.mag_field_ned_gauss);
        let w = k.omega_body_rad_s;
        let f = k.specific_force_body_m_s2;
        Some(match msg_id {
            d::HEARTBEAT_DATA::ID => MavMessage::HEARTBEAT(d::HEARTBEAT_DATA {
                custom_mode: ARDUSUB_MODE_MANUAL,
                mavtype: d::MavType::MAV_TYPE_SUBMARINE,
                autopilot: d::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                base_mode: d::MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                    | d::MavModeFlag::MAV_MODE_FLAG_MANUAL_INPUT_ENABLED,
                system_status: d::MavState::MAV_STATE_STANDBY,
                mavlink_version: 3,
            }),
            d::ATTITUDE_DATA::ID => MavMessage::ATTITUDE(d::ATTITUDE_DATA {
                time_boot_ms: ms(k.t_s),
                roll: k.roll_rad as f32,
                pitch: k.pitch_rad as f32,
                yaw: k.yaw_rad as f32,
                rollspeed: w.x as f32,
                pitchspeed: w.y as f32,
                yawspeed: w.z as f32,
            }),
            d::ATTITUDE_QUATERNION_DATA::ID => {
                let q = k.q_ned_body.quaternion();
                MavMessage::ATTITUDE_QUATERNION(d::ATTITUDE_QUATERNION_DATA {
                    time_boot_ms: ms(k.t_s),
                    q1: q.w as f32,
                    q2: q.i as f32,
                    q3: q.j as f32,
                    q4: q.k as f32,
                    rollspeed: w.x as f32,
                    pitchspeed: w.y as f32,
                    yawspeed: w.z as f32,
                    ..Default::default()
                })
            }
            d::LOCAL_POSITION_NED_DATA::ID => {
                MavMessage::LOCAL_POSITION_NED(d::LOCAL_POSITION_NED_DATA {
                    time_boot_ms: ms(k.t_s),
                    x: k.position_ned_m.x as f32,
                    y: k.position_ned_m.y as f32,
                    z: k.position_ned_m.z as f32,
                    vx: k.velocity_ned_m_s.x as f32,
                    vy: k.velocity_ned_m_s.y as f32,
                    vz: k.velocity_ned_m_s.z as f32,
                })
            }
            d::RAW_IMU_DATA::ID => {
                let mg = f / crate::vehicle_motion::GRAVITY_M_S2 * 1000.0;
                let mrad = w * 1000.0;
                let mgauss = mag_body_gauss * 1000.0;
                MavMessage::RAW_IMU(d::RAW_IMU_DATA {
                    time_usec: us(k.t_s),
                    xacc: clamp_i16(mg.x),
                    yacc: clamp_i16(mg.y),
                    zacc: clamp_i16(mg.z),
                    xgyro: clamp_i16(mrad.x),
                    ygyro: clamp_i16(mrad.y),
                    zgyro: clamp_i16(mrad.z),
                    xmag: clamp_i16(mgauss.x),
                    ymag: clamp_i16(mgauss.y),
                    zmag: clamp_i16(mgauss.z),
                    id: 0,
                    temperature: clamp_i16(self.config.temperature_degc * 100.0),
                })
            }
            d::HIGHRES_IMU_DATA::ID => {
                let depth = k.position_ned_m.z.max(0.0);
                let pressure_hpa = self.config.surface_pressure_hpa
                    + self.config.water_density_kg_m3 * crate::vehicle_motion::GRAVITY_M_S2 * depth
                        / 100.0;
                MavMessage::HIGHRES_IMU(d::HIGHRES_IMU_DATA {
                    time_usec: us(k.t_s),
                    xacc: f.x as f32,
                    yacc: f.y as f32,
                    zacc: f.z as f32,
                    xgyro: w.x as f32,
                    ygyro: w.y as f32,
                    zgyro: w.z as f32,
                    xmag: mag_body_gauss.x as f32,
                    ymag: mag_body_gauss.y as f32,
                    zmag: mag_body_gauss.z as f32,
                    abs_pressure: pressure_hpa as f32,
                    diff_pressure: 0.0,
                    pressure_alt: -(depth as f32),
                    temperature: self.config.temperature_degc as f32,
                    // accel, gyro, mag (9 bits), abs pressure, pressure alt, temperature.
                    fields_updated: d::HighresImuUpdatedFlags::from_bits_truncate(
                        0x01FF | 0x0200 | 0x0800 | 0x1000,
                    ),
                    id: 0,
                })
            }
            d::SYSTEM_TIME_DATA::ID => {
                let unix_us = std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map(|d| d.as_micros() as u64)
                    .unwrap_or(0);
                MavMessage::SYSTEM_TIME(d::SYSTEM_TIME_DATA {
                    time_unix_usec: unix_us,
                    time_boot_ms: ms(now_s),
                })
            }
            d::AUTOPILOT_VERSION_DATA::ID => {
                MavMessage::AUTOPILOT_VERSION(d::AUTOPILOT_VERSION_DATA {
                    capabilities: d::MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2
                        | d::MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
                    // ArduPilot packs major.minor.patch.type: 4.5.0 official.
                    flight_sw_version: (4 << 24) | (5 << 16) | 0xFF,
                    ..Default::default()
                })
            }
            _ => return None,
        })
    }
}

/// Counters of the autopilot.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct AutopilotStats {
    /// Frames sent.
    pub sent: u64,
    /// Commands answered.
    pub commands: u64,
    /// Frames received that our dialect could not decode (unknown ids are normal on a bus).
    pub undecodable: u64,
}

/// The running autopilot.
pub struct Autopilot {
    task: JoinHandle<()>,
    stats: watch::Receiver<AutopilotStats>,
}

impl Autopilot {
    /// Starts the autopilot on `port`.
    pub fn spawn(
        port: HubPort,
        kinematics: watch::Receiver<VehicleKinematics>,
        clock: Arc<dyn Clock>,
        config: AutopilotConfig,
    ) -> Self {
        let (stats_tx, stats) = watch::channel(AutopilotStats::default());
        let (sender, rx) = port.split();
        let task = tokio::spawn(run(sender, rx, kinematics, clock, config, stats_tx));
        Self { task, stats }
    }

    /// The counters.
    pub fn stats(&self) -> AutopilotStats {
        *self.stats.borrow()
    }
}

impl Drop for Autopilot {
    fn drop(&mut self) {
        self.task.abort();
    }
}

struct State {
    sender: HubSender,
    config: AutopilotConfig,
    seq: u8,
    streams: Vec<Stream>,
    stats: AutopilotStats,
    imu: ImuErrors,
}

impl State {
    fn send(&mut self, msg: &MavMessage) {
        let header = MavHeader {
            system_id: self.config.system_id as u32,
            component_id: self.config.component_id,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        match RawFrame::encode_v2(header, msg) {
            Ok(frame) => {
                self.sender.send(&frame);
                self.stats.sent += 1;
            }
            Err(e) => log::warn!("autopilot: {e}"),
        }
    }

    fn ack(&mut self, to: &MavHeader, command: d::MavCmd, result: d::MavResult) {
        self.stats.commands += 1;
        self.send(&MavMessage::COMMAND_ACK(d::COMMAND_ACK_DATA {
            command,
            result,
            progress: 0,
            result_param2: 0,
            target_system: to.system_id as u8,
            target_component: to.component_id,
        }));
    }

    fn addressed_to_us(&self, target_system: u8, target_component: u8) -> bool {
        target_system == self.config.system_id
            && (target_component == self.config.component_id || target_component == 0)
    }

    fn handle_command(
        &mut self,
        from: &MavHeader,
        command: d::MavCmd,
        p: [f32; 4],
        k: &VehicleKinematics,
        now_s: f64,
    ) {
        match command {
            d::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                let (id, interval_us) = (p[0], p[1]);
                let Some(idx) = stream_index(id) else {
                    return self.ack(from, command, d::MavResult::MAV_RESULT_UNSUPPORTED);
                };
                let interval = if interval_us == -1.0 {
                    None
                } else if interval_us == 0.0 {
                    self.config.default_interval(self.streams[idx].msg_id)
                } else if interval_us.is_finite() && interval_us > 0.0 {
                    // At most 1 kHz, as a real autopilot would refuse more.
                    Some(Duration::from_micros((interval_us as u64).max(1000)))
                } else {
                    return self.ack(from, command, d::MavResult::MAV_RESULT_DENIED);
                };
                let s = &mut self.streams[idx];
                s.interval = interval;
                s.next = Instant::now();
                self.ack(from, command, d::MavResult::MAV_RESULT_ACCEPTED);
            }
            // Superseded by REQUEST_MESSAGE(MESSAGE_INTERVAL) but still sent by ground stations.
            #[allow(deprecated)]
            d::MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL => {
                let result = self.send_message_interval(p[0]);
                self.ack(from, command, result);
            }
            d::MavCmd::MAV_CMD_REQUEST_MESSAGE if p[0] == d::MESSAGE_INTERVAL_DATA::ID as f32 => {
                let result = self.send_message_interval(p[1]);
                self.ack(from, command, result);
            }
            d::MavCmd::MAV_CMD_REQUEST_MESSAGE => {
                let msg = (p[0].is_finite() && p[0] >= 0.0)
                    .then(|| {
                        let id = p[0] as u32;
                        let k = self.imu.for_message(id, k);
                        MessageBuilder {
                            config: &self.config,
                        }
                        .build(id, &k, now_s)
                    })
                    .flatten();
                match msg {
                    Some(m) => {
                        self.ack(from, command, d::MavResult::MAV_RESULT_ACCEPTED);
                        self.send(&m);
                    }
                    None => self.ack(from, command, d::MavResult::MAV_RESULT_UNSUPPORTED),
                }
            }
            other => self.ack(from, other, d::MavResult::MAV_RESULT_UNSUPPORTED),
        }
    }

    /// Sends MESSAGE_INTERVAL for stream `id` (as a float param).
    fn send_message_interval(&mut self, id: f32) -> d::MavResult {
        let Some(idx) = stream_index(id) else {
            return d::MavResult::MAV_RESULT_UNSUPPORTED;
        };
        let s = self.streams[idx];
        let interval_us = s
            .interval
            .map(|i| i.as_micros().min(i32::MAX as u128) as i32)
            .unwrap_or(-1);
        self.send(&MavMessage::MESSAGE_INTERVAL(d::MESSAGE_INTERVAL_DATA {
            message_id: s.msg_id as u16,
            interval_us,
        }));
        d::MavResult::MAV_RESULT_ACCEPTED
    }

    fn handle_frame(&mut self, frame: &RawFrame, k: &VehicleKinematics, now_s: f64) {
        let (from, msg) = match frame.decode() {
            Ok(x) => x,
            Err(_) => {
                self.stats.undecodable += 1;
                return;
            }
        };
        let command = match &msg {
            MavMessage::COMMAND_LONG(c) => Some((
                c.target_system,
                c.target_component,
                c.command,
                [c.param1, c.param2, c.param3, c.param4],
            )),
            MavMessage::COMMAND_INT(c) => Some((
                c.target_system,
                c.target_component,
                c.command,
                [c.param1, c.param2, c.param3, c.param4],
            )),
            _ => None,
        };
        if let Some((ts, tc, command, params)) = command {
            if self.addressed_to_us(ts, tc) {
                self.handle_command(&from, command, params, k, now_s);
            }
            return;
        }
        if let MavMessage::TIMESYNC(t) = msg {
            let for_us =
                t.target_system == 0 || self.addressed_to_us(t.target_system, t.target_component);
            if t.tc1 == 0 && for_us {
                self.send(&MavMessage::TIMESYNC(d::TIMESYNC_DATA {
                    tc1: (now_s * 1e9) as i64,
                    ts1: t.ts1,
                    target_system: from.system_id as u8,
                    target_component: from.component_id,
                }));
            }
        }
    }
}

fn stream_index(id: f32) -> Option<usize> {
    if !(id.is_finite() && id >= 0.0) {
        return None;
    }
    STREAMS.iter().position(|&s| s == id as u32)
}

async fn run(
    sender: HubSender,
    mut rx: mpsc::Receiver<RawFrame>,
    kinematics: watch::Receiver<VehicleKinematics>,
    clock: Arc<dyn Clock>,
    config: AutopilotConfig,
    stats_tx: watch::Sender<AutopilotStats>,
) {
    let start = Instant::now();
    let streams = STREAMS
        .iter()
        .map(|&msg_id| Stream {
            msg_id,
            interval: config.default_interval(msg_id),
            next: start,
        })
        .collect();
    let mut st = State {
        sender,
        imu: ImuErrors::new(&config),
        config,
        seq: 0,
        streams,
        stats: AutopilotStats::default(),
    };
    loop {
        let next_due = st
            .streams
            .iter()
            .filter(|s| s.interval.is_some())
            .map(|s| s.next)
            .min();
        let sleep_until = next_due.unwrap_or_else(|| Instant::now() + Duration::from_secs(1));
        tokio::select! {
            frame = rx.recv() => {
                let Some(frame) = frame else { return };
                let k = *kinematics.borrow();
                st.handle_frame(&frame, &k, clock.now_s());
            }
            _ = tokio::time::sleep_until(sleep_until.into()) => {
                let now = Instant::now();
                let k = *kinematics.borrow();
                let now_s = clock.now_s();
                for i in 0..st.streams.len() {
                    let s = st.streams[i];
                    let Some(interval) = s.interval else { continue };
                    if s.next > now {
                        continue;
                    }
                    let k = st.imu.for_message(s.msg_id, &k);
                    let msg = MessageBuilder { config: &st.config }.build(s.msg_id, &k, now_s);
                    if let Some(msg) = msg {
                        st.send(&msg);
                    }
                    // Absolute schedule (no drift); after a stall, restart from now.
                    let mut next = s.next + interval;
                    if next <= now {
                        next = now + interval;
                    }
                    st.streams[i].next = next;
                }
            }
        }
        stats_tx.send_replace(st.stats);
    }
}

// ---------------------------------------------------------------------------------------------
// serve_vehicle
// ---------------------------------------------------------------------------------------------

/// Configuration of [`serve_vehicle`].
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VehicleServeConfig {
    /// The router.
    pub hub: HubConfig,
    /// The autopilot.
    pub autopilot: AutopilotConfig,
    /// The vehicle motion.
    pub motion: VehicleMotionConfig,
    /// Rate at which the motion is sampled and published \[Hz\] (0 = 200 Hz).
    pub publish_hz: f64,
}

/// Errors of [`serve_vehicle`].
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// The router failed to start.
    #[error(transparent)]
    Hub(#[from] HubError),
    /// The motion configuration is invalid.
    #[error(transparent)]
    Motion(#[from] VehicleMotionError),
}

/// A running simulated vehicle.
pub struct VehicleHandle {
    /// The router (attach more in-process endpoints with [`Hub::attach`]).
    pub hub: Hub,
    /// The autopilot.
    pub autopilot: Autopilot,
    /// The vehicle's kinematics as published (the plant reads its base motion here).
    pub kinematics: watch::Receiver<VehicleKinematics>,
    /// The simulation clock (time 0 = start).
    pub clock: Arc<MonotonicClock>,
    publisher: JoinHandle<()>,
}

impl Drop for VehicleHandle {
    fn drop(&mut self) {
        self.publisher.abort();
    }
}

/// Publishes `motion.sample(clock)` into `tx` at `rate_hz` until every receiver is gone.
pub fn spawn_motion_publisher(
    motion: VehicleMotion,
    clock: Arc<dyn Clock>,
    tx: watch::Sender<VehicleKinematics>,
    rate_hz: f64,
) -> JoinHandle<()> {
    let period = interval_of(rate_hz).unwrap_or(Duration::from_millis(5));
    tokio::spawn(async move {
        let mut tick = tokio::time::interval(period);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        loop {
            tick.tick().await;
            if tx.send(motion.sample(clock.now_s())).is_err() {
                return;
            }
        }
    })
}

/// Starts the simulated vehicle: the router, the autopilot on it, and the vehicle motion
/// published in real time. Prints the endpoints.
pub async fn serve_vehicle(config: &VehicleServeConfig) -> Result<VehicleHandle, ServeError> {
    let motion = VehicleMotion::new(config.motion.clone())?;
    let hub = Hub::start(&config.hub).await?;
    let clock = Arc::new(MonotonicClock::new());
    let (tx, kinematics) = watch::channel(motion.sample(0.0));
    let rate = if config.publish_hz > 0.0 {
        config.publish_hz
    } else {
        200.0
    };
    let publisher = spawn_motion_publisher(motion, clock.clone(), tx, rate);
    let autopilot = Autopilot::spawn(
        hub.attach(),
        kinematics.clone(),
        clock.clone(),
        config.autopilot.clone(),
    );
    let sys = config.autopilot.system_id;
    if let Some(a) = hub.udp_local_addr() {
        println!(
            "vehicle: MAVLink UDP server on {a} (ground stations: udpout:{a}, QGC: UDP link to it)"
        );
    }
    if let Some(a) = hub.tcp_local_addr() {
        println!("vehicle: MAVLink TCP server on {a} (components: tcpout:{a})");
    }
    println!(
        "vehicle: ArduSub-like autopilot, system {sys} component {}",
        config.autopilot.component_id
    );
    Ok(VehicleHandle {
        hub,
        autopilot,
        kinematics,
        clock,
        publisher,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vehicle_motion::GRAVITY_M_S2;

    fn level() -> VehicleKinematics {
        VehicleKinematics {
            t_s: 2.5,
            ..VehicleKinematics::at_rest()
        }
    }

    #[test]
    fn raw_imu_units_at_rest_level() {
        let cfg = AutopilotConfig::default();
        let b = MessageBuilder { config: &cfg };
        let Some(MavMessage::RAW_IMU(r)) = b.build(d::RAW_IMU_DATA::ID, &level(), 2.5) else {
            panic!()
        };
        assert_eq!((r.xacc, r.yacc, r.zacc), (0, 0, -1000));
        assert_eq!(r.time_usec, 2_500_000);
        assert_eq!((r.xmag, r.ymag, r.zmag), (200, 0, 450));
        let Some(MavMessage::HIGHRES_IMU(h)) = b.build(d::HIGHRES_IMU_DATA::ID, &level(), 2.5)
        else {
            panic!()
        };
        assert!((h.zacc as f64 + GRAVITY_M_S2).abs() < 1e-5);
    }

    #[test]
    fn messages_follow_the_kinematics() {
        let m = VehicleMotion::new(VehicleMotionConfig {
            significant_height_m: 2.0,
            roll_gain: 5.0,
            ..Default::default()
        })
        .unwrap();
        let k = m.sample(12.34);
        let cfg = AutopilotConfig::default();
        let b = MessageBuilder { config: &cfg };
        let Some(MavMessage::ATTITUDE(a)) = b.build(d::ATTITUDE_DATA::ID, &k, 13.0) else {
            panic!()
        };
        assert_eq!(a.time_boot_ms, 12_340);
        assert!(
            (a.roll as f64 - k.roll_rad).abs() < 1e-6
                && (a.yawspeed as f64 - k.omega_body_rad_s.z).abs() < 1e-6
        );
        let Some(MavMessage::RAW_IMU(r)) = b.build(d::RAW_IMU_DATA::ID, &k, 13.0) else {
            panic!()
        };
        assert!((r.xgyro as f64 - 1000.0 * k.omega_body_rad_s.x).abs() <= 0.5);
        assert!(
            (r.zacc as f64 - 1000.0 * k.specific_force_body_m_s2.z / GRAVITY_M_S2).abs() <= 0.5
        );
        let Some(MavMessage::ATTITUDE_QUATERNION(q)) =
            b.build(d::ATTITUDE_QUATERNION_DATA::ID, &k, 13.0)
        else {
            panic!()
        };
        assert!((q.q1 as f64 - k.q_ned_body.w).abs() < 1e-6);
        assert!(b.build(d::GPS_RAW_INT_DATA::ID, &k, 0.0).is_none());
    }

    /// The accelerometer's errors: an offset per axis within the configured bound, drawn from
    /// the seed (the same seed, the same offsets), white noise of the density's standard
    /// deviation over the bandwidth; none at all when both are zero.
    #[test]
    fn the_imu_reads_the_specific_force_with_an_offset_and_noise() {
        let k = level();
        let cfg = AutopilotConfig {
            seed: 7,
            ..AutopilotConfig::default()
        };
        let mut e = ImuErrors::new(&cfg);
        let b = e.bias_m_s2();
        let bound = 5e-3 * crate::vehicle_motion::GRAVITY_M_S2;
        assert!(b.iter().all(|x| x.abs() <= bound) && b.norm() > 0.0, "{b}");
        assert_eq!(ImuErrors::new(&cfg).bias_m_s2(), b);
        let other = ImuErrors::new(&AutopilotConfig {
            seed: 8,
            ..AutopilotConfig::default()
        });
        assert_ne!(other.bias_m_s2(), b);
        let n = 20_000;
        let mut sum = Vector3::zeros();
        let mut sq = 0.0;
        for _ in 0..n {
            let d = e.apply(&k).specific_force_body_m_s2 - k.specific_force_body_m_s2 - b;
            sum += d;
            sq += d.x * d.x;
        }
        // 100 µg/√Hz over 20 Hz · π/2: 0.55 mg
        let want = 100e-6
            * crate::vehicle_motion::GRAVITY_M_S2
            * (20.0 * std::f64::consts::FRAC_PI_2).sqrt();
        let sd = (sq / n as f64).sqrt();
        assert!((sd / want - 1.0).abs() < 0.05, "{sd} against {want}");
        assert!((sum / n as f64).norm() < 0.1 * want, "{sum}");
        let mut exact = ImuErrors::new(&AutopilotConfig {
            accel_bias_mg: 0.0,
            accel_noise_density_ug_per_sqrt_hz: 0.0,
            ..cfg
        });
        assert_eq!(
            exact.apply(&k).specific_force_body_m_s2,
            k.specific_force_body_m_s2
        );
    }
}
