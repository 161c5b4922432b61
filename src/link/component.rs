//! The MAVLink component, without I/O: decoded frames and the time in, frames to send out.
//!
//! [`Component::handle`] takes one inbound frame from a numbered link; [`Component::poll`]
//! sends what is due (HEARTBEAT at 1 Hz, the telemetry streams, STATUSTEXT on state changes,
//! the outcome of long commands); [`Component::take_outgoing`] hands the encoded frames to the
//! I/O, each for one link ([`Dest::Link`], the link a request came from) or all of them.
//!
//! The runtime is reached through channels made by [`channels`]: requests ([`Request`]) in a
//! bounded queue the cycle reads with `try_recv`, reports ([`Report`]) back, the [`Telemetry`]
//! snapshot and the parameter values in watch channels.

use std::collections::HashMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use mavlink::{MavHeader, MessageData};
use nalgebra::Vector3;
use tokio::sync::{mpsc, watch};

use super::dialect::{self as d, MavCmd, MavMessage, MavResult};
use super::endpoint::WarnEvery;
use super::frame::{self, Inbound};
use super::intent::{
    ControllerKind, Intent, OutputAction, OutputLevel, Progress, Report, Request, ToolFrame,
};
use super::params::{Applies, ParamStore, ParamType, ParamValues, SetError, PARAMS};
use super::telemetry::{ArmState, Telemetry};
use super::vehicle::{ClockSync, VehicleMotion};

/// Identity and files of the component.
#[derive(Debug, Clone)]
pub struct ComponentConfig {
    pub system_id: u8,
    pub component_id: u8,
    pub mav_type: d::MavType,
    /// Where parameters persist; `None`: in memory only.
    pub param_file: Option<PathBuf>,
    /// Capacity of the request queue to the runtime.
    pub queue: usize,
    /// The autopilot (system, component) whose ATTITUDE, HIGHRES_IMU and LOCAL_POSITION_NED
    /// are folded into the vehicle-motion snapshot, and the rates asked of it, Hz (renewed
    /// every 10 s, since ground stations reset them); `None`: no vehicle-motion intake.
    pub autopilot: Option<(u8, u8)>,
    pub vehicle_rates_hz: VehicleRates,
    /// The system ids whose commands, setpoints, teleoperation and parameter sets are taken;
    /// empty: everyone's. (The autopilot's vehicle motion is folded whatever its system id.)
    pub allowed_system_ids: Vec<u8>,
    /// MAV_CMD_DO_SET_ACTUATOR: what each of param1..param6 does (a value above 0.5 is high,
    /// below -0.5 low; NaN leaves it).
    pub actuator_actions: [Option<OutputAction>; 6],
    /// The autopilot's SERVO_OUTPUT_RAW channels (1-16) that drive arm actions: acted on when
    /// a channel changes level (above 1700 µs high, below 1300 µs low).
    pub servo_actions: Vec<(u8, OutputAction)>,
}

/// The stream rates asked of the autopilot, Hz (0: not asked).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleRates {
    pub attitude_hz: f64,
    pub imu_hz: f64,
    pub position_hz: f64,
}

impl Default for VehicleRates {
    fn default() -> Self {
        Self {
            attitude_hz: 50.0,
            imu_hz: 50.0,
            position_hz: 10.0,
        }
    }
}

impl Default for ComponentConfig {
    fn default() -> Self {
        Self {
            system_id: 1,
            component_id: 25,
            mav_type: d::MavType::MAV_TYPE_GRIPPER,
            param_file: None,
            queue: 64,
            autopilot: Some((1, 1)),
            vehicle_rates_hz: VehicleRates::default(),
            allowed_system_ids: Vec::new(),
            actuator_actions: [None; 6],
            servo_actions: Vec::new(),
        }
    }
}

/// Where an outgoing frame goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dest {
    All,
    Link(usize),
}

#[derive(Debug, Clone, PartialEq)]
pub struct Outgoing {
    pub dest: Dest,
    pub bytes: Vec<u8>,
}

/// The component's ends of the channels to the runtime.
pub struct ComponentSide {
    pub requests: mpsc::Sender<Request>,
    pub reports: mpsc::Receiver<Report>,
    pub telemetry: watch::Receiver<Telemetry>,
    pub params: watch::Sender<ParamValues>,
    pub vehicle: watch::Sender<VehicleMotion>,
    /// Why the arm's bus cannot be opened (`None`: open, or not tried yet).
    pub bus: watch::Receiver<Option<String>>,
}

/// The runtime's ends: read `requests` with `try_recv` each cycle, send `reports` for long
/// requests, publish `telemetry` with `send_replace`, read `params` with `borrow`.
pub struct RuntimeSide {
    pub requests: mpsc::Receiver<Request>,
    pub reports: mpsc::Sender<Report>,
    pub telemetry: watch::Sender<Telemetry>,
    pub params: watch::Receiver<ParamValues>,
    /// The vehicle's motion from the autopilot's streams (see [`ComponentConfig::autopilot`]).
    pub vehicle: watch::Receiver<VehicleMotion>,
    /// Why the arm's bus cannot be opened, e.g. "arm bus /dev/ttyUSB0: No such file or
    /// directory; retrying every 1 s" (`None` once it is open): told to the ground station.
    pub bus: watch::Sender<Option<String>>,
}

/// Make the channels between the component and the runtime.
pub fn channels(queue: usize) -> (ComponentSide, RuntimeSide) {
    let (rq_tx, rq_rx) = mpsc::channel(queue.max(1));
    let (rp_tx, rp_rx) = mpsc::channel(256);
    let (t_tx, t_rx) = watch::channel(Telemetry::default());
    let (p_tx, p_rx) = watch::channel(ParamValues::default());
    let (v_tx, v_rx) = watch::channel(VehicleMotion::default());
    let (b_tx, b_rx) = watch::channel(None);
    (
        ComponentSide {
            requests: rq_tx,
            reports: rp_rx,
            telemetry: t_rx,
            params: p_tx,
            vehicle: v_tx,
            bus: b_rx,
        },
        RuntimeSide {
            requests: rq_rx,
            reports: rp_tx,
            telemetry: t_tx,
            params: p_rx,
            vehicle: v_rx,
            bus: b_tx,
        },
    )
}

/// A stream of one message at a rate.
#[derive(Debug, Clone, Copy)]
struct Stream {
    msg_id: u32,
    param: &'static str,
    /// Set by MAV_CMD_SET_MESSAGE_INTERVAL: `Some(None)` = off, `Some(Some(d))` = every d.
    overridden: Option<Option<Duration>>,
    next: Option<Instant>,
}

/// A long command waiting for the runtime.
#[derive(Debug, Clone)]
struct Pending {
    command: MavCmd,
    link: usize,
    requester: (u8, u8),
    last_news: Instant,
}

/// Counters of what the component did with its input.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ComponentCounters {
    pub commands: u64,
    pub commands_unsupported: u64,
    pub not_for_us: u64,
    pub texts_sent: u64,
    pub texts_dropped: u64,
    pub undecodable: u64,
    /// Setpoint messages with non-finite or out-of-range fields, or sent while disabled.
    pub setpoints_rejected: u64,
    /// Commands, setpoints, MANUAL_CONTROL and PARAM_SETs from a system id not in
    /// [`ComponentConfig::allowed_system_ids`].
    pub not_allowed: u64,
    /// Every link's frame counters (the causes frames were dropped for: CRC, signature,
    /// replay, unsigned, unknown id, ...), copied in by the endpoint.
    pub frames: frame::FrameCounters,
}

impl ComponentCounters {
    /// Frames and messages refused for security: bad signatures, replays, unsigned where
    /// refused, and senders not allowed.
    pub fn security_refusals(&self) -> u64 {
        self.frames.signature + self.frames.replay + self.frames.unsigned + self.not_allowed
    }
}

const HEARTBEAT_PERIOD: Duration = Duration::from_secs(1);
/// How long a state a forwarded request leads to is assumed before the telemetry shows it.
const ASSUME_FOR: Duration = Duration::from_secs(1);
/// Silence from the autopilot after which its streams are asked for again when it speaks.
const AUTOPILOT_SILENT: Duration = Duration::from_secs(3);
/// How often our clock is compared with the autopilot's (TIMESYNC).
const TIMESYNC_EVERY: Duration = Duration::from_secs(1);
/// How often the stream requests to the autopilot are renewed.
const RENEW_STREAMS: Duration = Duration::from_secs(10);
const TEXT_BURST: f64 = 5.0;
/// The longest STATUSTEXT sent: 4 chunks of 50 bytes.
const MAX_TEXT_CHUNKS: usize = 4;
/// At most one STATUSTEXT summary of security refusals per this period.
const SECURITY_SUMMARY_EVERY: Duration = Duration::from_secs(10);

/// How often the ground station is told that the arm's bus cannot be opened.
const BUS_WARN_EVERY: Duration = Duration::from_secs(5);

/// The component's state.
pub struct Component {
    cfg: ComponentConfig,
    side: ComponentSide,
    params: ParamStore,
    start: Instant,
    seq: u8,
    out: Vec<Outgoing>,
    next_heartbeat: Option<Instant>,
    streams: [Stream; 5],
    pending: HashMap<u64, Pending>,
    next_ticket: u64,
    text_tokens: f64,
    text_id: u16,
    text_refill: Option<Instant>,
    last_state: Option<(ArmState, u32)>,
    /// Teleoperation on (since an accepted TELEOP 1) and when the pilot was last heard.
    teleop: bool,
    last_pilot_input: Option<Instant>,
    last_gcs_heartbeat: Option<Instant>,
    /// The last level of each SERVO_OUTPUT_RAW channel that drives an action (1-16).
    servo_levels: [Option<OutputLevel>; 16],
    next_stream_request: Option<Instant>,
    next_timesync: Option<Instant>,
    clock_sync: ClockSync,
    /// When the autopilot was last heard from.
    autopilot_heard: Option<Instant>,
    /// A state a forwarded request leads to, the telemetry's state when it was sent, and when:
    /// used to judge what follows until the telemetry moves on (at most ASSUME_FOR).
    assumed: Option<(ArmState, ArmState, Instant)>,
    /// The security refusals last reported in a STATUSTEXT, and when.
    security_reported: (u64, Option<Instant>),
    /// The last PARAM_SET that selected or rebuilt the law: its request's ticket, the
    /// parameter's index and its value before, put back if the runtime refuses the request.
    law_param: Option<(u64, usize, f32)>,
    /// The STATUSTEXT that says the arm's bus cannot be opened, rate-limited.
    bus_warn: WarnEvery,
    pub counters: ComponentCounters,
}

fn stream(msg_id: u32, param: &'static str) -> Stream {
    Stream {
        msg_id,
        param,
        overridden: None,
        next: None,
    }
}

fn is_finite(v: f32) -> bool {
    v.is_finite()
}

fn opt_duration(p: f32) -> Result<Option<f64>, &'static str> {
    if !p.is_finite() || p < 0.0 {
        return Err("the duration must be a finite number >= 0");
    }
    Ok(if p == 0.0 { None } else { Some(f64::from(p)) })
}

/// A command as the component sees it, from COMMAND_LONG or COMMAND_INT.
#[derive(Debug, Clone, Copy)]
struct Cmd {
    command: MavCmd,
    p: [f32; 7],
}

impl Component {
    /// A component with its parameters loaded (warnings are also sent as STATUSTEXT once the
    /// component runs).
    pub fn new(cfg: ComponentConfig, side: ComponentSide, now: Instant) -> (Self, Vec<String>) {
        let (params, warnings) = match &cfg.param_file {
            Some(p) => ParamStore::load(p),
            None => (ParamStore::in_memory(), Vec::new()),
        };
        side.params.send_replace(params.values().clone());
        let mut c = Self {
            cfg,
            side,
            params,
            start: now,
            seq: 0,
            out: Vec::new(),
            next_heartbeat: None,
            streams: [
                stream(d::MANIPULATOR_STATUS_DATA::ID, "TLM_STATUS_HZ"),
                stream(d::MANIPULATOR_JOINT_STATE_DATA::ID, "TLM_JOINT_HZ"),
                stream(d::MANIPULATOR_TOOL_STATE_DATA::ID, "TLM_TOOL_HZ"),
                stream(d::MANIPULATOR_WRENCH_DATA::ID, "TLM_WRENCH_HZ"),
                stream(d::MANIPULATOR_LINK_STATS_DATA::ID, "TLM_LINK_HZ"),
            ],
            pending: HashMap::new(),
            next_ticket: 1,
            text_tokens: TEXT_BURST,
            text_id: 0,
            text_refill: None,
            last_state: None,
            teleop: false,
            last_pilot_input: None,
            last_gcs_heartbeat: None,
            servo_levels: [None; 16],
            next_stream_request: None,
            next_timesync: None,
            clock_sync: ClockSync::default(),
            autopilot_heard: None,
            assumed: None,
            security_reported: (0, None),
            law_param: None,
            bus_warn: WarnEvery::new(BUS_WARN_EVERY),
            counters: ComponentCounters::default(),
        };
        for w in &warnings {
            log::warn!("{w}");
            c.text(d::MavSeverity::MAV_SEVERITY_WARNING, w, Dest::All, now);
        }
        (c, warnings)
    }

    pub fn params(&self) -> &ParamStore {
        &self.params
    }

    /// The arm's state for judging a request: the runtime's, or the one a request just
    /// forwarded leads to while the runtime has not published it yet.
    fn state(&mut self, now: Instant) -> ArmState {
        let published = self.side.telemetry.borrow().state;
        match self.assumed {
            Some((s, before, t))
                if published == before && now.saturating_duration_since(t) < ASSUME_FOR =>
            {
                s
            }
            _ => {
                self.assumed = None;
                published
            }
        }
    }

    pub fn config(&self) -> &ComponentConfig {
        &self.cfg
    }

    /// Frames produced since the last call.
    pub fn take_outgoing(&mut self) -> Vec<Outgoing> {
        std::mem::take(&mut self.out)
    }

    fn header(&mut self) -> MavHeader {
        let h = MavHeader {
            system_id: u32::from(self.cfg.system_id),
            component_id: self.cfg.component_id,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        h
    }

    fn send(&mut self, dest: Dest, msg: &MavMessage) {
        let h = self.header();
        self.out.push(Outgoing {
            dest,
            bytes: frame::encode_v2(h, msg),
        });
    }

    fn time_boot_ms(&self, now: Instant) -> u32 {
        now.saturating_duration_since(self.start).as_millis() as u32
    }

    /// Our TIMESYNC clock: ns since the component started.
    fn boot_ns(&self, now: Instant) -> i64 {
        i64::try_from(now.saturating_duration_since(self.start).as_nanos()).unwrap_or(i64::MAX)
    }

    /// The autopilot's clock against ours (see [`ClockSync`]).
    pub fn clock_sync(&self) -> &ClockSync {
        &self.clock_sync
    }

    /// A STATUSTEXT, rate-limited by TLM_TEXT_HZ (a burst of 5, then that rate).
    fn text(&mut self, severity: d::MavSeverity, text: &str, dest: Dest, now: Instant) {
        let rate = f64::from(self.params.get("TLM_TEXT_HZ"));
        if let Some(t) = self.text_refill {
            let dt = now.saturating_duration_since(t).as_secs_f64();
            self.text_tokens = (self.text_tokens + dt * rate).min(TEXT_BURST);
        }
        self.text_refill = Some(now);
        if self.text_tokens < 1.0 {
            self.counters.texts_dropped += 1;
            log::info!("STATUSTEXT dropped (rate limit): {text}");
            return;
        }
        self.text_tokens -= 1.0;
        self.counters.texts_sent += 1;
        // Up to 50 bytes in one message (id 0); longer texts in chunks of 50 sharing a
        // non-zero id, numbered by chunk_seq, the last one NUL-terminated (MAVLink 2).
        let src = text.as_bytes();
        let id = if src.len() > 50 {
            self.text_id = self.text_id.wrapping_add(1).max(1);
            self.text_id
        } else {
            0
        };
        for (seq, chunk) in src.chunks(50).take(MAX_TEXT_CHUNKS).enumerate() {
            let mut bytes = [0u8; 50];
            bytes[..chunk.len()].copy_from_slice(chunk);
            let msg = MavMessage::STATUSTEXT(d::STATUSTEXT_DATA {
                severity,
                text: bytes.into(),
                id,
                chunk_seq: seq as u8,
            });
            self.send(dest, &msg);
        }
        if src.len() > 50 && src.len() % 50 == 0 && src.len() < 50 * MAX_TEXT_CHUNKS {
            // the text ends on a chunk boundary: an empty chunk terminates it
            let msg = MavMessage::STATUSTEXT(d::STATUSTEXT_DATA {
                severity,
                text: [0u8; 50].into(),
                id,
                chunk_seq: (src.len() / 50) as u8,
            });
            self.send(dest, &msg);
        }
    }

    fn heartbeat(&self) -> MavMessage {
        let t = *self.side.telemetry.borrow();
        let system_status = match t.state {
            ArmState::Init => d::MavState::MAV_STATE_BOOT,
            ArmState::Standby => d::MavState::MAV_STATE_STANDBY,
            ArmState::Hold | ArmState::Active => d::MavState::MAV_STATE_ACTIVE,
            ArmState::Fault => d::MavState::MAV_STATE_CRITICAL,
        };
        let mut base_mode = d::MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if t.state.enabled() {
            base_mode |= d::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        MavMessage::HEARTBEAT(d::HEARTBEAT_DATA {
            // low byte: MANIPULATOR_STATE, next byte: MANIPULATOR_MODE
            custom_mode: t.state as u32 | (u32::from(t.mode) << 8),
            mavtype: self.cfg.mav_type,
            autopilot: d::MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode,
            system_status,
            mavlink_version: 3,
        })
    }

    fn stream_interval(&self, s: &Stream) -> Option<Duration> {
        if let Some(o) = s.overridden {
            return o;
        }
        let hz = self.params.get(s.param);
        (hz > 0.0).then(|| Duration::from_secs_f64(1.0 / f64::from(hz)))
    }

    fn stream_message(&self, msg_id: u32, now: Instant) -> Option<MavMessage> {
        let t = *self.side.telemetry.borrow();
        let us = |s: f64| (s.max(0.0) * 1e6) as u64;
        Some(match msg_id {
            d::MANIPULATOR_STATUS_DATA::ID => {
                MavMessage::MANIPULATOR_STATUS(d::MANIPULATOR_STATUS_DATA {
                    time_boot_ms: self.time_boot_ms(now),
                    state: manipulator_state(t.state),
                    mode: manipulator_mode(t.mode),
                    fault_flags: d::ManipulatorFault::from_bits_truncate(t.fault_flags),
                    x: t.tool.position_base_m[0],
                    y: t.tool.position_base_m[1],
                    z: t.tool.position_base_m[2],
                    q: t.tool.q_base_tool,
                    force: t.wrench.force_n,
                    torque: t.wrench.torque_nm,
                    force_setpoint: t.wrench.force_setpoint_n,
                    cycle_rate: t.timing.cycle_rate_hz,
                    deadline_misses: t.timing.deadline_misses,
                })
            }
            d::MANIPULATOR_JOINT_STATE_DATA::ID => {
                MavMessage::MANIPULATOR_JOINT_STATE(d::MANIPULATOR_JOINT_STATE_DATA {
                    time_usec: us(t.joints.t_s),
                    count: t.joints.count,
                    position: t.joints.position,
                    velocity: t.joints.velocity,
                    current: t.joints.current_a,
                    torque: t.joints.torque_nm,
                    torque_setpoint: t.joints.torque_setpoint_nm,
                    limit_flags: t.joints.limit_flags,
                })
            }
            d::MANIPULATOR_TOOL_STATE_DATA::ID => {
                let p = t.tool.position_ned_m.unwrap_or([f32::NAN; 3]);
                MavMessage::MANIPULATOR_TOOL_STATE(d::MANIPULATOR_TOOL_STATE_DATA {
                    time_usec: us(t.tool.t_s),
                    x: t.tool.position_base_m[0],
                    y: t.tool.position_base_m[1],
                    z: t.tool.position_base_m[2],
                    q: t.tool.q_base_tool,
                    vx: t.tool.velocity_base_m_s[0],
                    vy: t.tool.velocity_base_m_s[1],
                    vz: t.tool.velocity_base_m_s[2],
                    wx: t.tool.angular_velocity_base_rad_s[0],
                    wy: t.tool.angular_velocity_base_rad_s[1],
                    wz: t.tool.angular_velocity_base_rad_s[2],
                    x_ned: p[0],
                    y_ned: p[1],
                    z_ned: p[2],
                    q_ned: t.tool.q_ned_tool.unwrap_or([f32::NAN; 4]),
                })
            }
            d::MANIPULATOR_WRENCH_DATA::ID => {
                MavMessage::MANIPULATOR_WRENCH(d::MANIPULATOR_WRENCH_DATA {
                    time_usec: us(t.wrench.t_s),
                    force: t.wrench.force_n,
                    torque: t.wrench.torque_nm,
                    force_setpoint: t.wrench.force_setpoint_n,
                    force_limit: t.wrench.force_limit_n,
                    source: wrench_source(t.wrench.source),
                    guard_force: t.wrench.guard_force_n,
                    guard_uncertainty: t.wrench.guard_uncertainty_n,
                    guard_source: wrench_source(t.wrench.guard_source),
                })
            }
            d::MANIPULATOR_LINK_STATS_DATA::ID => {
                let c = &self.counters;
                let f = &c.frames;
                // wrapping, as the message says
                let w = |v: u64| v as u32;
                MavMessage::MANIPULATOR_LINK_STATS(d::MANIPULATOR_LINK_STATS_DATA {
                    time_boot_ms: self.time_boot_ms(now),
                    frames_ok: w(f.frames_ok),
                    junk_bytes: w(f.junk_bytes),
                    crc: w(f.crc),
                    unknown_id: w(f.unknown_id),
                    bad_flags: w(f.flags),
                    truncated: w(f.truncated),
                    bad_payload: w(f.payload),
                    bad_signature: w(f.signature),
                    replay: w(f.replay),
                    unsigned: w(f.unsigned),
                    not_allowed: w(c.not_allowed),
                    not_for_us: w(c.not_for_us),
                    undecodable: w(c.undecodable),
                    commands: w(c.commands),
                    commands_unsupported: w(c.commands_unsupported),
                    setpoints_rejected: w(c.setpoints_rejected),
                })
            }
            d::HEARTBEAT_DATA::ID => self.heartbeat(),
            _ => return None,
        })
    }

    /// Send what is due at `now`.
    pub fn poll(&mut self, now: Instant) {
        // The arm's bus that cannot be opened: said at once and every few seconds.
        let bus = self.side.bus.borrow().clone();
        match bus {
            Some(why) => {
                if self.bus_warn.due(now) {
                    self.text(d::MavSeverity::MAV_SEVERITY_WARNING, &why, Dest::All, now);
                }
            }
            None => self.bus_warn.clear(),
        }
        // Heartbeat.
        if self.next_heartbeat.is_none_or(|t| now >= t) {
            let hb = self.heartbeat();
            self.send(Dest::All, &hb);
            let next = self.next_heartbeat.map_or(now, |t| t) + HEARTBEAT_PERIOD;
            // Late by more than a period (a stall): start again from now.
            self.next_heartbeat = Some(if next <= now {
                now + HEARTBEAT_PERIOD
            } else {
                next
            });
        }
        // The autopilot's streams of the vehicle's motion, and its clock against ours.
        if let Some((sys, comp)) = self.cfg.autopilot {
            if self.next_timesync.is_none_or(|t| now >= t) {
                self.next_timesync = Some(now + TIMESYNC_EVERY);
                let ts1 = self.clock_sync.request(self.boot_ns(now));
                let m = MavMessage::TIMESYNC(d::TIMESYNC_DATA {
                    tc1: 0,
                    ts1,
                    target_system: sys,
                    target_component: comp,
                });
                self.send(Dest::All, &m);
            }
            if self.next_stream_request.is_none_or(|t| now >= t) {
                self.next_stream_request = Some(now + RENEW_STREAMS);
                let r = self.cfg.vehicle_rates_hz;
                for (id, hz) in [
                    (d::ATTITUDE_DATA::ID, r.attitude_hz),
                    (d::HIGHRES_IMU_DATA::ID, r.imu_hz),
                    (d::LOCAL_POSITION_NED_DATA::ID, r.position_hz),
                ] {
                    if hz > 0.0 {
                        let m = interval_request(sys, comp, id, hz);
                        self.send(Dest::All, &m);
                    }
                }
                // the servo outputs that drive actions, fast enough for a button press
                if !self.cfg.servo_actions.is_empty() {
                    let m = interval_request(sys, comp, d::SERVO_OUTPUT_RAW_DATA::ID, 10.0);
                    self.send(Dest::All, &m);
                }
            }
        }
        // Reports of long commands.
        while let Ok(r) = self.side.reports.try_recv() {
            self.on_report(r, now);
        }
        // Long commands the runtime went silent about.
        let timeout = Duration::from_secs_f64(f64::from(self.params.get("CMD_TIMEOUT_S")));
        let stale: Vec<u64> = self
            .pending
            .iter()
            .filter(|(_, p)| now.saturating_duration_since(p.last_news) > timeout)
            .map(|(k, _)| *k)
            .collect();
        for k in stale {
            self.on_report(
                Report {
                    ticket: k,
                    progress: Progress::Failed("no news from the controller".into()),
                },
                now,
            );
        }
        // Teleoperation stops (hold) when the pilot's input or the ground station's heartbeat
        // is lost for TELEOP_TIMEOUT_S, or when the arm is no longer enabled.
        if self.teleop {
            let limit = Duration::from_secs_f64(f64::from(self.params.get("TELEOP_TIMEOUT_S")));
            let lost =
                |t: Option<Instant>| t.is_none_or(|t| now.saturating_duration_since(t) > limit);
            let input_lost = lost(self.last_pilot_input);
            let gcs_lost = self.last_gcs_heartbeat.is_some() && lost(self.last_gcs_heartbeat);
            if input_lost || gcs_lost {
                self.teleop = false;
                let ticket = self.next_ticket;
                self.next_ticket += 1;
                let _ = self.side.requests.try_send(Request {
                    ticket,
                    intent: Intent::Hold,
                    received: None,
                });
                let why = if input_lost {
                    "teleoperation stopped, holding: pilot input lost"
                } else {
                    "teleoperation stopped, holding: ground station lost"
                };
                log::warn!("{why}");
                self.text(d::MavSeverity::MAV_SEVERITY_WARNING, why, Dest::All, now);
            } else if !self.side.telemetry.borrow().state.enabled() {
                self.teleop = false;
            }
        }
        // State changes and faults.
        let (state, faults) = {
            let t = self.side.telemetry.borrow();
            (t.state, t.fault_flags)
        };
        if self.last_state != Some((state, faults)) {
            if let Some((s0, f0)) = self.last_state {
                if s0 != state {
                    let sev = if state == ArmState::Fault {
                        d::MavSeverity::MAV_SEVERITY_ERROR
                    } else {
                        d::MavSeverity::MAV_SEVERITY_INFO
                    };
                    let msg = format!("arm {} -> {}", s0.as_str(), state.as_str());
                    self.text(sev, &msg, Dest::All, now);
                }
                let new = faults & !f0;
                if new != 0 {
                    let msg = format!("fault {}", fault_names(new));
                    self.text(d::MavSeverity::MAV_SEVERITY_ERROR, &msg, Dest::All, now);
                }
            }
            self.last_state = Some((state, faults));
        }
        self.security_summary(now);
        // Streams.
        for i in 0..self.streams.len() {
            let s = self.streams[i];
            let Some(iv) = self.stream_interval(&s) else {
                self.streams[i].next = None;
                continue;
            };
            let due = s.next.is_none_or(|t| now >= t);
            if due {
                if let Some(m) = self.stream_message(s.msg_id, now) {
                    self.send(Dest::All, &m);
                }
                let next = s.next.map_or(now, |t| t) + iv;
                self.streams[i].next = Some(if next <= now { now + iv } else { next });
            }
        }
    }

    /// A STATUSTEXT when frames or messages were refused for security since the last one (at
    /// most every SECURITY_SUMMARY_EVERY): the ground station learns that someone is knocking.
    fn security_summary(&mut self, now: Instant) {
        let n = self.counters.security_refusals();
        let (last_n, last_t) = self.security_reported;
        if n == last_n
            || last_t.is_some_and(|t| now.saturating_duration_since(t) < SECURITY_SUMMARY_EVERY)
        {
            return;
        }
        self.security_reported = (n, Some(now));
        let c = self.counters;
        let msg = format!(
            "refused since start: {} bad signature, {} replay, {} unsigned, {} not allowed",
            c.frames.signature, c.frames.replay, c.frames.unsigned, c.not_allowed
        );
        log::warn!("MAVLink {msg}");
        self.text(d::MavSeverity::MAV_SEVERITY_WARNING, &msg, Dest::All, now);
    }

    /// Whether commands and streams from `system_id` are taken.
    fn allowed(&self, system_id: u8) -> bool {
        let a = &self.cfg.allowed_system_ids;
        a.is_empty() || a.contains(&system_id)
    }

    fn not_allowed_why(system_id: u8) -> String {
        format!("system {system_id} is not in mavlink.allowed_system_ids")
    }

    /// When [`Self::poll`] next has something to do (at the latest).
    pub fn next_deadline(&self, now: Instant) -> Instant {
        let mut t = self.next_heartbeat.unwrap_or(now);
        for s in &self.streams {
            if self.stream_interval(s).is_some() {
                t = t.min(s.next.unwrap_or(now));
            }
        }
        // Reports are polled at least every 20 ms.
        t.min(now + Duration::from_millis(20))
    }

    /// Take one inbound frame from link `link`.
    pub fn handle(&mut self, link: usize, inbound: Inbound, now: Instant) {
        match inbound {
            Inbound::Message(h, m) => self.on_message(link, h, m, now),
            Inbound::Undecodable {
                header,
                msg_id,
                payload,
            } => {
                self.counters.undecodable += 1;
                let Some((command, ts, tc)) = frame::raw_command_fields(msg_id, &payload) else {
                    return;
                };
                if !self.for_us(ts, tc) || tc == 0 {
                    self.counters.not_for_us += 1;
                    return;
                }
                let sys = header.system_id as u8;
                let result = if self.allowed(sys) {
                    self.counters.commands += 1;
                    self.counters.commands_unsupported += 1;
                    MavResult::MAV_RESULT_UNSUPPORTED
                } else {
                    self.counters.not_allowed += 1;
                    MavResult::MAV_RESULT_DENIED
                };
                let p =
                    frame::raw_command_ack_payload(command, result as u8, sys, header.component_id);
                let h = self.header();
                self.out.push(Outgoing {
                    dest: Dest::Link(link),
                    bytes: frame::frame_v2(h, d::COMMAND_ACK_DATA::ID, &p),
                });
                if result == MavResult::MAV_RESULT_DENIED {
                    let msg = format!("command {command}: {}", Self::not_allowed_why(sys));
                    log::info!("command refused: {msg}");
                    self.text(
                        d::MavSeverity::MAV_SEVERITY_WARNING,
                        &msg,
                        Dest::Link(link),
                        now,
                    );
                }
            }
        }
    }

    fn for_us(&self, ts: u8, tc: u8) -> bool {
        (ts == 0 || ts == self.cfg.system_id) && (tc == 0 || tc == self.cfg.component_id)
    }

    fn on_message(&mut self, link: usize, h: MavHeader, m: MavMessage, now: Instant) {
        let requester = (h.system_id as u8, h.component_id);
        if Some(requester) == self.cfg.autopilot {
            // first heard of (or again, after a silence: a reboot, a new link): ask for its
            // streams and its clock now, not at the next renewal (over `udpin` what was sent
            // before it spoke never reached it)
            let silent = self
                .autopilot_heard
                .is_none_or(|t| now.saturating_duration_since(t) > AUTOPILOT_SILENT);
            if silent {
                self.next_stream_request = None;
                self.next_timesync = None;
            }
            self.autopilot_heard = Some(now);
            let sync = Some((&self.clock_sync, self.start));
            self.side
                .vehicle
                .send_if_modified(|v| v.fold_synced(&m, now, sync));
        }
        match m {
            MavMessage::COMMAND_LONG(c) => {
                if !self.for_us(c.target_system, c.target_component) {
                    self.counters.not_for_us += 1;
                    return;
                }
                let cmd = Cmd {
                    command: c.command,
                    p: [
                        c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7,
                    ],
                };
                self.on_command(link, requester, c.target_component, cmd, now);
            }
            MavMessage::COMMAND_INT(c) => {
                if !self.for_us(c.target_system, c.target_component) {
                    self.counters.not_for_us += 1;
                    return;
                }
                // Spatial commands carry x, y as integers (1e-4 m here, as for local frames
                // scaled by 1e4) and z as a float.
                let cmd = Cmd {
                    command: c.command,
                    p: [
                        c.param1,
                        c.param2,
                        c.param3,
                        c.param4,
                        c.x as f32 * 1e-4,
                        c.y as f32 * 1e-4,
                        c.z,
                    ],
                };
                self.on_command(link, requester, c.target_component, cmd, now);
            }
            MavMessage::PARAM_REQUEST_LIST(r) => {
                if !self.for_us(r.target_system, r.target_component) {
                    self.counters.not_for_us += 1;
                    return;
                }
                for i in 0..PARAMS.len() {
                    self.send_param(Dest::Link(link), i);
                }
            }
            MavMessage::PARAM_REQUEST_READ(r) => {
                if !self.for_us(r.target_system, r.target_component) {
                    self.counters.not_for_us += 1;
                    return;
                }
                let idx = if r.param_index >= 0 {
                    Some(r.param_index as usize).filter(|i| *i < PARAMS.len())
                } else {
                    r.param_id.to_str().ok().and_then(super::params::index_of)
                };
                match idx {
                    Some(i) => self.send_param(Dest::Link(link), i),
                    None => {
                        let id = r.param_id.to_str().unwrap_or("?").to_owned();
                        let msg = format!("no parameter {id:?} (index {})", r.param_index);
                        self.text(
                            d::MavSeverity::MAV_SEVERITY_WARNING,
                            &msg,
                            Dest::Link(link),
                            now,
                        );
                    }
                }
            }
            MavMessage::PARAM_SET(s) => {
                if !self.for_us(s.target_system, s.target_component) {
                    self.counters.not_for_us += 1;
                    return;
                }
                let id = s.param_id.to_str().unwrap_or("").to_owned();
                if !self.allowed(requester.0) {
                    self.counters.not_allowed += 1;
                    let msg = format!("PARAM_SET refused: {}", Self::not_allowed_why(requester.0));
                    log::info!("{msg}");
                    // the value unchanged, as for any refused set
                    if let Some(i) = super::params::index_of(&id) {
                        self.send_param(Dest::Link(link), i);
                    }
                    self.text(
                        d::MavSeverity::MAV_SEVERITY_WARNING,
                        &msg,
                        Dest::Link(link),
                        now,
                    );
                    return;
                }
                self.on_param_set(link, &id, s.param_value, now);
            }
            // (a guard that fails has counted why; nothing else takes these messages)
            MavMessage::MANIPULATOR_SETPOINT(sp)
                if self.admit_stream(sp.target_system, sp.target_component, requester.0) =>
            {
                self.stream_or_count(setpoint_intent(&sp), now);
            }
            MavMessage::MANIPULATOR_JOINT_SETPOINT(js)
                if self.admit_stream(js.target_system, js.target_component, requester.0) =>
            {
                self.stream_or_count(joint_setpoint_intent(&js), now);
            }
            MavMessage::MANIPULATOR_FORCE_SETPOINT(fs)
                if self.admit_stream(fs.target_system, fs.target_component, requester.0) =>
            {
                let limit = f64::from(self.params.get("FORCE_MAX_N"));
                self.stream_or_count(force_intent(&fs, limit), now);
            }
            // a ground station not allowed to command us does not keep teleoperation alive
            MavMessage::HEARTBEAT(hb)
                if hb.mavtype == d::MavType::MAV_TYPE_GCS && self.allowed(requester.0) =>
            {
                self.last_gcs_heartbeat = Some(now);
            }
            MavMessage::SERVO_OUTPUT_RAW(o)
                if Some(requester) == self.cfg.autopilot && !self.cfg.servo_actions.is_empty() =>
            {
                let pwm = [
                    o.servo1_raw,
                    o.servo2_raw,
                    o.servo3_raw,
                    o.servo4_raw,
                    o.servo5_raw,
                    o.servo6_raw,
                    o.servo7_raw,
                    o.servo8_raw,
                    o.servo9_raw,
                    o.servo10_raw,
                    o.servo11_raw,
                    o.servo12_raw,
                    o.servo13_raw,
                    o.servo14_raw,
                    o.servo15_raw,
                    o.servo16_raw,
                ];
                // port 0: servos 1-16 (ArduSub sends one message for all)
                if o.port == 0 {
                    self.on_servo_outputs(&pwm, now);
                }
            }
            MavMessage::MANUAL_CONTROL(mc) => {
                if mc.target != self.cfg.system_id {
                    self.counters.not_for_us += 1;
                    return;
                }
                if !self.allowed(requester.0) {
                    self.counters.not_allowed += 1;
                    return;
                }
                self.last_pilot_input = Some(now);
                if !self.teleop {
                    return;
                }
                let db = f64::from(self.params.get("TELEOP_DEADBAND"));
                let scale = f64::from(self.params.get("TELEOP_SCALE"));
                let v = Vector3::new(
                    stick(f64::from(mc.x) / 1000.0, db),
                    stick(f64::from(mc.y) / 1000.0, db),
                    // ArduSub's joystick: z (throttle) in 0..1000, 500 = neutral, up = lower z.
                    -stick((f64::from(mc.z) - 500.0) / 500.0, db),
                ) * scale;
                let req = Request {
                    ticket: 0,
                    intent: Intent::TeleopVelocity { v_vehicle_m_s: v },
                    received: None,
                };
                // A full queue drops this sample: the next one follows within 50 ms.
                let _ = self.side.requests.try_send(req);
            }
            MavMessage::TIMESYNC(t) => {
                // the autopilot's answer to our request: its clock against ours
                if t.tc1 != 0 && Some(requester) == self.cfg.autopilot {
                    let now_ns = self.boot_ns(now);
                    if self.clock_sync.answer(t.tc1, t.ts1, now_ns) {
                        if let Some((off, rtt)) = self.clock_sync.offset_ns() {
                            log::debug!(
                                "TIMESYNC: autopilot clock {:.3} ms ahead (round trip {:.3} ms)",
                                off as f64 * 1e-6,
                                rtt as f64 * 1e-6
                            );
                        }
                    }
                    return;
                }
                if t.tc1 != 0 || !self.for_us(t.target_system, t.target_component) {
                    return;
                }
                let ns = self.boot_ns(now);
                let reply = MavMessage::TIMESYNC(d::TIMESYNC_DATA {
                    tc1: ns.max(1),
                    ts1: t.ts1,
                    target_system: requester.0,
                    target_component: requester.1,
                });
                self.send(Dest::Link(link), &reply);
            }
            _ => {}
        }
    }

    /// Whether a streamed setpoint to (`ts`, `tc`) from system `sys` is ours to take; counted
    /// when not (wrong target, or a sender not allowed).
    fn admit_stream(&mut self, ts: u8, tc: u8, sys: u8) -> bool {
        if !self.for_us(ts, tc) {
            self.counters.not_for_us += 1;
            false
        } else if !self.allowed(sys) {
            self.counters.not_allowed += 1;
            false
        } else {
            true
        }
    }

    /// A parsed setpoint streamed on, or counted as rejected if it did not parse.
    fn stream_or_count(&mut self, intent: Option<Intent>, now: Instant) {
        match intent {
            Some(i) => self.stream_intent(i, now),
            None => self.counters.setpoints_rejected += 1,
        }
    }

    /// A streamed setpoint to the runtime: dropped (and counted) when the arm is not enabled
    /// or the queue is full; no COMMAND_ACK (it is not a command).
    fn stream_intent(&mut self, intent: Intent, now: Instant) {
        let state = self.state(now);
        if forbidden(&intent, state).is_some() {
            self.counters.setpoints_rejected += 1;
            return;
        }
        let ticket = self.next_ticket;
        self.next_ticket += 1;
        if self
            .side
            .requests
            .try_send(Request {
                ticket,
                intent,
                received: Some(now),
            })
            .is_err()
        {
            self.counters.setpoints_rejected += 1;
        }
    }

    fn send_param(&mut self, dest: Dest, i: usize) {
        let Some((def, v)) = self.params.value_at(i) else {
            return;
        };
        let mut id = [0u8; 16];
        let n = def.id.len().min(16);
        id[..n].copy_from_slice(&def.id.as_bytes()[..n]);
        let msg = MavMessage::PARAM_VALUE(d::PARAM_VALUE_DATA {
            param_value: v,
            param_count: PARAMS.len() as u16,
            param_index: i as u16,
            param_id: id.into(),
            param_type: match def.ty {
                ParamType::Real32 => d::MavParamType::MAV_PARAM_TYPE_REAL32,
                ParamType::Int32 => d::MavParamType::MAV_PARAM_TYPE_INT32,
                ParamType::Uint8 => d::MavParamType::MAV_PARAM_TYPE_UINT8,
            },
        });
        self.send(dest, &msg);
    }

    fn on_param_set(&mut self, link: usize, id: &str, value: f32, now: Instant) {
        let state = self.state(now);
        let applies = Applies::of(id);
        if let Some(i) = super::params::index_of(id) {
            // a value that changes nothing is taken (and echoed) in every state
            let changes = self.params.get(id) != value;
            if let Some(why) = changes.then(|| param_refusal(applies, state)).flatten() {
                // the parameter protocol's refusal: the value in force, and the reason
                let msg = format!("{id}: {why}");
                log::info!("PARAM_SET refused: {msg}");
                self.send_param(Dest::Link(link), i);
                self.text(
                    d::MavSeverity::MAV_SEVERITY_WARNING,
                    &msg,
                    Dest::Link(link),
                    now,
                );
                return;
            }
        }
        let before = self.params.get(id);
        match self.params.set(id, value) {
            Ok(i) => {
                self.after_params_changed(Some(PARAMS[i].id));
                if before != value {
                    if let Err(why) = self.apply_param(i, applies, before, state, now) {
                        // not carried out: the value in force stays
                        let _ = self.params.set(id, before);
                        self.after_params_changed(Some(PARAMS[i].id));
                        let msg = format!("{id}: {why}");
                        log::warn!("PARAM_SET refused: {msg}");
                        self.send_param(Dest::Link(link), i);
                        self.text(
                            d::MavSeverity::MAV_SEVERITY_WARNING,
                            &msg,
                            Dest::Link(link),
                            now,
                        );
                        return;
                    }
                }
                if let Err(e) = self.params.persist() {
                    let msg = format!("{id} set but not saved: {e}");
                    log::error!("{msg}");
                    self.text(
                        d::MavSeverity::MAV_SEVERITY_ERROR,
                        &msg,
                        Dest::Link(link),
                        now,
                    );
                }
                // Every component on the link learns the new value.
                self.send_param(Dest::All, i);
            }
            Err(e) => {
                let msg = format!("PARAM_SET refused: {e}");
                log::warn!("{msg}");
                if let SetError::Unknown(_) = e {
                } else if let Some(i) = super::params::index_of(id) {
                    self.send_param(Dest::Link(link), i);
                }
                self.text(
                    d::MavSeverity::MAV_SEVERITY_WARNING,
                    &msg,
                    Dest::Link(link),
                    now,
                );
            }
        }
    }

    /// Make a parameter's new value (already in the store) take effect: CTRL_KIND selects its
    /// law and a law's gain rebuilds the law in force, both as SELECT_CONTROLLER does (while
    /// INIT the law is still to be built from the parameters); a parameter read at start says
    /// so. `Err`: why it could not be carried out.
    fn apply_param(
        &mut self,
        i: usize,
        applies: Applies,
        before: f32,
        state: ArmState,
        now: Instant,
    ) -> Result<(), String> {
        let id = PARAMS[i].id;
        let value = self.params.get(id);
        let kind = match applies {
            Applies::Now => return Ok(()),
            Applies::AtStart => {
                let msg = format!("{id} saved: it takes effect when mavarm run starts again");
                log::info!("{msg}");
                self.text(d::MavSeverity::MAV_SEVERITY_INFO, &msg, Dest::All, now);
                return Ok(());
            }
            _ if state == ArmState::Init => return Ok(()),
            Applies::SelectsLaw => ControllerKind::from_number(value)
                .ok_or_else(|| format!("{value} is not a MANIPULATOR_CONTROLLER"))?,
            Applies::Law => {
                let in_force = self.side.telemetry.borrow().controller;
                match in_force.or_else(|| ControllerKind::from_number(self.params.get("CTRL_KIND")))
                {
                    Some(k) => k,
                    None => return Ok(()),
                }
            }
        };
        let ticket = self.next_ticket;
        self.side
            .requests
            .try_send(Request {
                ticket,
                intent: Intent::SelectController(kind),
                received: None,
            })
            .map_err(|e| match e {
                mpsc::error::TrySendError::Full(_) => "the controller is busy (queue full)",
                mpsc::error::TrySendError::Closed(_) => "the controller is not running",
            })?;
        self.next_ticket += 1;
        // the runtime's refusal (the state changed meanwhile) puts the value back
        self.law_param = Some((ticket, i, before));
        log::info!(
            "{id} = {value}: the {} law from the next cycle",
            kind.as_str()
        );
        Ok(())
    }

    fn after_params_changed(&mut self, id: Option<&str>) {
        self.side.params.send_replace(self.params.values().clone());
        for s in self.streams.iter_mut() {
            if id.is_none() || id == Some(s.param) {
                // A new rate parameter wins over a SET_MESSAGE_INTERVAL of this session.
                s.overridden = None;
                s.next = None;
            }
        }
    }

    fn ack(&mut self, link: usize, requester: (u8, u8), command: MavCmd, result: MavResult) {
        self.ack_progress(link, requester, command, result, 0);
    }

    fn ack_progress(
        &mut self,
        link: usize,
        requester: (u8, u8),
        command: MavCmd,
        result: MavResult,
        progress: u8,
    ) {
        let msg = MavMessage::COMMAND_ACK(d::COMMAND_ACK_DATA {
            command,
            result,
            progress,
            result_param2: 0,
            target_system: requester.0,
            target_component: requester.1,
        });
        self.send(Dest::Link(link), &msg);
    }

    /// Why `intent` cannot be done now: [`forbidden`], with the reason the controller is
    /// still starting when it is that the arm's bus cannot be opened.
    fn why_forbidden(&self, intent: &Intent, state: ArmState) -> Option<String> {
        let why = forbidden(intent, state)?;
        match (state, self.side.bus.borrow().as_deref()) {
            (ArmState::Init, Some(bus)) => Some(format!("the arm is not reachable ({bus})")),
            _ => Some(why),
        }
    }

    /// A request that no command carries (an autopilot output's action): judged in the
    /// current state, sent to the runtime, a refusal said in a STATUSTEXT. True if sent.
    fn submit_action(&mut self, what: &str, intent: Intent, now: Instant) -> bool {
        let state = self.state(now);
        let why = match self.why_forbidden(&intent, state) {
            Some(why) => why,
            None => {
                let ticket = self.next_ticket;
                self.next_ticket += 1;
                match self.side.requests.try_send(Request {
                    ticket,
                    intent,
                    received: None,
                }) {
                    Ok(()) => {
                        log::info!("{what}");
                        return true;
                    }
                    Err(_) => "the controller is busy or not running".to_owned(),
                }
            }
        };
        let msg = format!("{what}: {why}");
        log::info!("refused: {msg}");
        self.text(d::MavSeverity::MAV_SEVERITY_WARNING, &msg, Dest::All, now);
        false
    }

    /// The autopilot's servo outputs: an action on each configured channel that changed level.
    fn on_servo_outputs(&mut self, pwm: &[u16; 16], now: Instant) {
        for k in 0..self.cfg.servo_actions.len() {
            let (channel, action) = self.cfg.servo_actions[k];
            let Some(i) = (channel as usize).checked_sub(1).filter(|i| *i < 16) else {
                continue;
            };
            let level = OutputLevel::of_pwm(pwm[i]);
            let before = self.servo_levels[i].replace(level);
            // the first reading only sets the level: an output already high at start-up is
            // not a button press
            if before.is_none() || before == Some(level) {
                continue;
            }
            if let Some(intent) = action.intent(level) {
                let what = format!("servo {channel} ({}, {} µs)", action.as_str(), pwm[i]);
                self.submit_action(&what, intent, now);
            }
        }
    }

    fn refuse(
        &mut self,
        link: usize,
        requester: (u8, u8),
        command: MavCmd,
        result: MavResult,
        why: &str,
        now: Instant,
    ) {
        self.ack(link, requester, command, result);
        let msg = format!("{}: {why}", command_name(command));
        log::info!("command refused: {msg}");
        self.text(
            d::MavSeverity::MAV_SEVERITY_WARNING,
            &msg,
            Dest::Link(link),
            now,
        );
    }

    fn on_command(
        &mut self,
        link: usize,
        requester: (u8, u8),
        target_component: u8,
        cmd: Cmd,
        now: Instant,
    ) {
        use MavCmd as C;
        let command = cmd.command;
        // Commands sent to every component (target 0): only the harmless ones are ours to
        // answer; an action command broadcast is meant for someone else.
        let query = matches!(
            command,
            C::MAV_CMD_SET_MESSAGE_INTERVAL | C::MAV_CMD_REQUEST_MESSAGE
        );
        if target_component == 0 && !query {
            self.counters.not_for_us += 1;
            return;
        }
        if !self.allowed(requester.0) {
            self.counters.not_allowed += 1;
            let why = Self::not_allowed_why(requester.0);
            self.refuse(
                link,
                requester,
                command,
                MavResult::MAV_RESULT_DENIED,
                &why,
                now,
            );
            return;
        }
        self.counters.commands += 1;
        let p = cmd.p;
        let state = self.state(now);
        let bad = |s: &mut Self, why: &str| {
            s.refuse(
                link,
                requester,
                command,
                MavResult::MAV_RESULT_DENIED,
                why,
                now,
            )
        };
        let intent = match command {
            C::MAV_CMD_SET_MESSAGE_INTERVAL => {
                self.on_set_interval(link, requester, p, now);
                return;
            }
            C::MAV_CMD_REQUEST_MESSAGE => {
                let id = p[0];
                let m = (id.is_finite() && id >= 0.0)
                    .then(|| self.stream_message(id as u32, now))
                    .flatten();
                match m {
                    Some(m) => {
                        self.ack(link, requester, command, MavResult::MAV_RESULT_ACCEPTED);
                        self.send(Dest::Link(link), &m);
                    }
                    None => {
                        self.counters.commands_unsupported += 1;
                        self.ack(link, requester, command, MavResult::MAV_RESULT_UNSUPPORTED);
                    }
                }
                return;
            }
            C::MAV_CMD_PREFLIGHT_STORAGE => {
                self.on_storage(link, requester, p, state, now);
                return;
            }
            C::MAV_CMD_COMPONENT_ARM_DISARM | C::MAV_CMD_USER_2 => {
                if p[0] == 1.0 {
                    Intent::Enable(true)
                } else if p[0] == 0.0 {
                    Intent::Enable(false)
                } else {
                    return bad(self, "param1 must be 0 or 1");
                }
            }
            C::MAV_CMD_DO_GRIPPER => {
                if p[1] == d::GripperActions::GRIPPER_ACTION_GRAB as u32 as f32 {
                    Intent::Jaws { close: true }
                } else if p[1] == d::GripperActions::GRIPPER_ACTION_RELEASE as u32 as f32 {
                    Intent::Jaws { close: false }
                } else {
                    return bad(self, "param2 must be 0 (release) or 1 (grab)");
                }
            }
            C::MAV_CMD_SPATIAL_USER_1 | C::MAV_CMD_SPATIAL_USER_2 => {
                let duration_s = match opt_duration(p[0]) {
                    Ok(d) => d,
                    Err(e) => return bad(self, e),
                };
                if !p[4..7].iter().copied().all(is_finite) {
                    return bad(self, "the position (param5-7) must be finite");
                }
                let rpy = [p[1], p[2], p[3]];
                let rpy_rad = if rpy.iter().all(|v| v.is_nan()) {
                    None
                } else if rpy.iter().copied().all(is_finite) {
                    Some(Vector3::new(rpy[0], rpy[1], rpy[2]).cast::<f64>())
                } else {
                    return bad(self, "roll, pitch, yaw must be all finite or all NaN");
                };
                Intent::MoveTool {
                    frame: if command == C::MAV_CMD_SPATIAL_USER_1 {
                        ToolFrame::Base
                    } else {
                        ToolFrame::WorldNed
                    },
                    position_m: Vector3::new(p[4], p[5], p[6]).cast::<f64>(),
                    rpy_rad,
                    duration_s,
                }
            }
            C::MAV_CMD_WAYPOINT_USER_1 => {
                let duration_s = match opt_duration(p[0]) {
                    Ok(d) => d,
                    Err(e) => return bad(self, e),
                };
                let mut positions = [None; 6];
                for (k, v) in p[1..7].iter().enumerate() {
                    if v.is_finite() {
                        positions[k] = Some(f64::from(*v));
                    } else if !v.is_nan() {
                        return bad(self, "joint positions must be finite (NaN = keep)");
                    }
                }
                if positions.iter().all(Option::is_none) {
                    return bad(self, "no joint position given");
                }
                Intent::MoveJoints {
                    positions,
                    duration_s,
                }
            }
            C::MAV_CMD_SPATIAL_USER_3 => {
                let limit = self.params.get("FORCE_MAX_N");
                let dir = Vector3::new(p[4], p[5], p[6]).cast::<f64>();
                let n = dir.norm();
                if !(n.is_finite() && n > 1e-6) {
                    return bad(self, "the direction (param5-7) must be a non-zero vector");
                }
                if !(p[0].is_finite() && p[0] > 0.0 && p[0] <= limit) {
                    let msg = format!("force must be in (0, {limit}] N (FORCE_MAX_N)");
                    return bad(self, &msg);
                }
                if !(p[1].is_finite() && p[1] > 0.0) {
                    return bad(self, "the approach speed must be > 0 m/s");
                }
                if !(p[2].is_finite() && p[2] > 0.0) {
                    return bad(self, "the maximum travel must be > 0 m");
                }
                Intent::Contact {
                    direction: dir / n,
                    force_n: f64::from(p[0]),
                    approach_speed_m_s: f64::from(p[1]),
                    max_travel_m: f64::from(p[2]),
                }
            }
            C::MAV_CMD_WAYPOINT_USER_2 => Intent::Hold,
            C::MAV_CMD_WAYPOINT_USER_3 => match opt_duration(p[0]) {
                Ok(duration_s) => Intent::Stow { duration_s },
                Err(e) => return bad(self, e),
            },
            C::MAV_CMD_WAYPOINT_USER_4 => Intent::ProtectiveStop,
            C::MAV_CMD_WAYPOINT_USER_5 => {
                if p[0] == 1.0 {
                    Intent::Teleop(true)
                } else if p[0] == 0.0 {
                    Intent::Teleop(false)
                } else {
                    return bad(self, "param1 must be 0 or 1");
                }
            }
            C::MAV_CMD_USER_1 => {
                if !(p[0].is_finite() && (0.0..=4.0).contains(&p[0]) && p[0].fract() == 0.0) {
                    return bad(self, "param1 must be a MANIPULATOR_MODE (0-4)");
                }
                Intent::SetMode {
                    mode: p[0] as u8,
                    activate: p[1] == 1.0,
                }
            }
            C::MAV_CMD_DO_SET_ACTUATOR => {
                if p[6] != 0.0 {
                    return bad(self, "param7: only actuator set 0 is ours");
                }
                let mut triggered: Vec<(usize, OutputAction, Intent)> = Vec::new();
                for (k, v) in p[..6].iter().enumerate() {
                    let Some(action) = self.cfg.actuator_actions[k] else {
                        continue;
                    };
                    if let Some(intent) = v
                        .is_finite()
                        .then(|| action.intent(OutputLevel::of_actuator(*v)))
                        .flatten()
                    {
                        triggered.push((k, action, intent));
                    }
                }
                let mut it = triggered.into_iter();
                let Some((_, _, first)) = it.next() else {
                    return bad(
                        self,
                        "no action: set mavlink.actuators for param1-6, and a value above 0.5 \
                         or below -0.5",
                    );
                };
                // the others go as actions of their own (their refusals in STATUSTEXT)
                for (k, action, intent) in it {
                    let what = format!("DO_SET_ACTUATOR param{} ({})", k + 1, action.as_str());
                    self.submit_action(&what, intent, now);
                }
                first
            }
            C::MAV_CMD_USER_3 => Intent::ClearFaults,
            C::MAV_CMD_USER_4 => Intent::Tare,
            C::MAV_CMD_USER_5 => match ControllerKind::from_number(p[0]) {
                Some(k) => Intent::SelectController(k),
                None => {
                    return bad(
                        self,
                        "param1 must be a MANIPULATOR_CONTROLLER: 0 smc, 1 impedance, 2 ctpd, 3 jointpd",
                    )
                }
            },
            _ => {
                self.counters.commands_unsupported += 1;
                self.ack(link, requester, command, MavResult::MAV_RESULT_UNSUPPORTED);
                return;
            }
        };
        if let Some(why) = self.why_forbidden(&intent, state) {
            self.refuse(
                link,
                requester,
                command,
                MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
                &why,
                now,
            );
            return;
        }
        let ticket = self.next_ticket;
        let long = intent.is_long();
        let assumed_next = match &intent {
            Intent::Enable(true) if state == ArmState::Standby => Some(ArmState::Hold),
            Intent::Enable(false) if state.enabled() => Some(ArmState::Standby),
            Intent::ProtectiveStop => Some(ArmState::Fault),
            _ => None,
        };
        match self.side.requests.try_send(Request {
            ticket,
            intent,
            received: None,
        }) {
            Ok(()) => {}
            Err(mpsc::error::TrySendError::Full(_)) => {
                return self.refuse(
                    link,
                    requester,
                    command,
                    MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
                    "the controller is busy (queue full)",
                    now,
                );
            }
            Err(mpsc::error::TrySendError::Closed(_)) => {
                return self.refuse(
                    link,
                    requester,
                    command,
                    MavResult::MAV_RESULT_FAILED,
                    "the controller is not running",
                    now,
                );
            }
        }
        self.next_ticket += 1;
        // the state this request puts the arm in, for the commands that follow it before the
        // runtime's telemetry says so (a script that enables and at once sends a move)
        self.assumed = match (&assumed_next, self.side.telemetry.borrow().state) {
            (Some(s), now_state) if *s != now_state => Some((*s, now_state, now)),
            _ => self.assumed,
        };
        match command {
            C::MAV_CMD_WAYPOINT_USER_5 => {
                self.teleop = p[0] == 1.0;
                self.last_pilot_input = Some(now);
            }
            C::MAV_CMD_WAYPOINT_USER_4
            | C::MAV_CMD_WAYPOINT_USER_2
            | C::MAV_CMD_COMPONENT_ARM_DISARM
            | C::MAV_CMD_USER_2 => self.teleop = false,
            _ => {}
        }
        if long {
            self.pending.insert(
                ticket,
                Pending {
                    command,
                    link,
                    requester,
                    last_news: now,
                },
            );
            self.ack_progress(
                link,
                requester,
                command,
                MavResult::MAV_RESULT_IN_PROGRESS,
                0,
            );
        } else {
            self.ack(link, requester, command, MavResult::MAV_RESULT_ACCEPTED);
        }
    }

    fn on_report(&mut self, r: Report, now: Instant) {
        if let Some((ticket, i, before)) = self.law_param {
            if let (true, Progress::Failed(why) | Progress::Denied(why)) =
                (ticket == r.ticket, &r.progress)
            {
                self.law_param = None;
                let id = PARAMS[i].id;
                let _ = self.params.set(id, before);
                self.after_params_changed(Some(id));
                if let Err(e) = self.params.persist() {
                    log::error!("{id} put back but not saved: {e}");
                }
                self.send_param(Dest::All, i);
                let msg = format!("{id} put back to {before}: {why}");
                log::warn!("{msg}");
                self.text(d::MavSeverity::MAV_SEVERITY_WARNING, &msg, Dest::All, now);
                return;
            }
        }
        let Some(p) = self.pending.get_mut(&r.ticket) else {
            // A short command already acknowledged that the runtime could not carry out: say
            // why, at least; and news of no command (a stream that ended) as it is.
            match &r.progress {
                Progress::Failed(why) | Progress::Denied(why) => {
                    self.text(d::MavSeverity::MAV_SEVERITY_WARNING, why, Dest::All, now)
                }
                Progress::Note(text) => {
                    self.text(d::MavSeverity::MAV_SEVERITY_INFO, text, Dest::All, now)
                }
                Progress::InProgress(_) | Progress::Done => {}
            }
            return;
        };
        p.last_news = now;
        let p = p.clone();
        match r.progress {
            Progress::InProgress(pct) => self.ack_progress(
                p.link,
                p.requester,
                p.command,
                MavResult::MAV_RESULT_IN_PROGRESS,
                pct.min(100),
            ),
            Progress::Done => {
                self.pending.remove(&r.ticket);
                self.ack_progress(
                    p.link,
                    p.requester,
                    p.command,
                    MavResult::MAV_RESULT_ACCEPTED,
                    100,
                );
            }
            Progress::Failed(why) => {
                self.pending.remove(&r.ticket);
                self.refuse(
                    p.link,
                    p.requester,
                    p.command,
                    MavResult::MAV_RESULT_FAILED,
                    &why,
                    now,
                );
            }
            Progress::Denied(why) => {
                self.pending.remove(&r.ticket);
                self.refuse(
                    p.link,
                    p.requester,
                    p.command,
                    MavResult::MAV_RESULT_DENIED,
                    &why,
                    now,
                );
            }
            Progress::Note(text) => {
                self.text(d::MavSeverity::MAV_SEVERITY_INFO, &text, Dest::All, now)
            }
        }
    }

    fn on_set_interval(&mut self, link: usize, requester: (u8, u8), p: [f32; 7], now: Instant) {
        let command = MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL;
        let id = p[0];
        let idx = (id.is_finite() && id >= 0.0)
            .then(|| self.streams.iter().position(|s| s.msg_id == id as u32))
            .flatten();
        let Some(i) = idx else {
            self.counters.commands_unsupported += 1;
            self.ack(link, requester, command, MavResult::MAV_RESULT_UNSUPPORTED);
            return;
        };
        let us = p[1];
        let set = if us == -1.0 {
            Some(None)
        } else if us == 0.0 {
            None
        } else if (5000.0..=60e6).contains(&us) {
            Some(Some(Duration::from_micros(us as u64)))
        } else {
            return self.refuse(
                link,
                requester,
                command,
                MavResult::MAV_RESULT_DENIED,
                "interval must be -1, 0 or 5000..60e6 us",
                now,
            );
        };
        self.streams[i].overridden = set;
        self.streams[i].next = None;
        self.ack(link, requester, command, MavResult::MAV_RESULT_ACCEPTED);
    }

    fn on_storage(
        &mut self,
        link: usize,
        requester: (u8, u8),
        p: [f32; 7],
        state: ArmState,
        now: Instant,
    ) {
        let command = MavCmd::MAV_CMD_PREFLIGHT_STORAGE;
        let action = p[0];
        if ![0.0, 1.0, 2.0].contains(&action) {
            return self.refuse(
                link,
                requester,
                command,
                MavResult::MAV_RESULT_DENIED,
                "param1 must be 0 (read), 1 (write) or 2 (defaults)",
                now,
            );
        }
        let no_file = self.cfg.param_file.is_none();
        if no_file && action != 2.0 {
            // nothing to read or write: say so rather than accept and do nothing
            return self.refuse(
                link,
                requester,
                command,
                MavResult::MAV_RESULT_DENIED,
                "no parameter file: set [runtime].param_file to keep the parameters \
                 (they are in memory only)",
                now,
            );
        }
        if action != 1.0 && matches!(state, ArmState::Active | ArmState::Fault) {
            // a reload or a reset changes the laws' parameters, which take effect only when
            // the law is rebuilt, in STANDBY or HOLD
            let why = format!(
                "the parameters are read or reset only in STANDBY or HOLD (the arm is {})",
                state.as_str()
            );
            return self.refuse(
                link,
                requester,
                command,
                MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
                &why,
                now,
            );
        }
        let law_before = law_values(self.params.values());
        let result = if action == 0.0 {
            let w = self.params.reload();
            for m in &w {
                self.text(
                    d::MavSeverity::MAV_SEVERITY_WARNING,
                    m,
                    Dest::Link(link),
                    now,
                );
            }
            self.after_params_changed(None);
            Ok(())
        } else if action == 1.0 {
            self.params.persist()
        } else {
            self.params.reset_defaults();
            self.after_params_changed(None);
            if no_file {
                self.text(
                    d::MavSeverity::MAV_SEVERITY_INFO,
                    "parameters reset to their defaults in memory only: no \
                     [runtime].param_file to write",
                    Dest::Link(link),
                    now,
                );
            }
            self.params.persist()
        };
        if action != 1.0 && law_values(self.params.values()) != law_before {
            // the law in force is rebuilt with the parameters now in force
            if let Some(kind) = ControllerKind::from_number(self.params.get("CTRL_KIND")) {
                if state != ArmState::Init
                    && self.submit_action(
                        "PREFLIGHT_STORAGE: the law rebuilt with the parameters",
                        Intent::SelectController(kind),
                        now,
                    )
                {
                    self.law_param = None;
                }
            }
        }
        match result {
            Ok(()) => self.ack(link, requester, command, MavResult::MAV_RESULT_ACCEPTED),
            Err(e) => {
                let why = format!("parameter file: {e}");
                self.refuse(
                    link,
                    requester,
                    command,
                    MavResult::MAV_RESULT_FAILED,
                    &why,
                    now,
                )
            }
        }
    }
}

fn vec3(a: f32, b: f32, c: f32) -> Option<Vector3<f64>> {
    let v = Vector3::new(a, b, c).cast::<f64>();
    v.iter().all(|x| x.is_finite()).then_some(v)
}

/// MANIPULATOR_SETPOINT to an intent; `None` if a field it uses is not finite.
pub fn setpoint_intent(sp: &d::MANIPULATOR_SETPOINT_DATA) -> Option<Intent> {
    use d::ManipulatorSetpointTypeMask as M;
    let m = sp.type_mask;
    let position_m = if m.contains(M::MANIPULATOR_SETPOINT_TYPE_MASK_POSITION_IGNORE) {
        None
    } else {
        Some(vec3(sp.x, sp.y, sp.z)?)
    };
    let q_frame_tool = if m.contains(M::MANIPULATOR_SETPOINT_TYPE_MASK_ORIENTATION_IGNORE) {
        None
    } else {
        let q = sp.q.map(f64::from);
        let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
        if !(n.is_finite() && n > 1e-6) {
            return None;
        }
        Some(q.map(|x| x / n))
    };
    let velocity_m_s = if m.contains(M::MANIPULATOR_SETPOINT_TYPE_MASK_LINEAR_VELOCITY_IGNORE) {
        None
    } else {
        Some(vec3(sp.vx, sp.vy, sp.vz)?)
    };
    let angular_velocity_rad_s =
        if m.contains(M::MANIPULATOR_SETPOINT_TYPE_MASK_ANGULAR_VELOCITY_IGNORE) {
            None
        } else {
            Some(vec3(sp.wx, sp.wy, sp.wz)?)
        };
    let force_normal_n = if m.contains(M::MANIPULATOR_SETPOINT_TYPE_MASK_FORCE_IGNORE) {
        None
    } else if sp.force_normal.is_finite() {
        Some(f64::from(sp.force_normal))
    } else {
        return None;
    };
    Some(Intent::ToolSetpoint {
        frame: sp.frame as u8,
        position_m,
        q_frame_tool,
        velocity_m_s,
        angular_velocity_rad_s,
        force_normal_n,
    })
}

/// The longest a streamed joint setpoint may stand (MANIPULATOR_JOINT_SETPOINT.timeout_ms).
pub const JOINT_SETPOINT_MAX_TIMEOUT_MS: u16 = 5000;

/// MANIPULATOR_JOINT_SETPOINT to an intent; `None` if a target is infinite, a velocity
/// infinite, or the timeout above [`JOINT_SETPOINT_MAX_TIMEOUT_MS`].
pub fn joint_setpoint_intent(js: &d::MANIPULATOR_JOINT_SETPOINT_DATA) -> Option<Intent> {
    let mut positions = [None; crate::joints::MAX_JOINTS];
    let mut velocities = [0.0; crate::joints::MAX_JOINTS];
    for k in 0..crate::joints::MAX_JOINTS {
        let p = f64::from(js.position[k]);
        if p.is_infinite() {
            return None;
        }
        positions[k] = p.is_finite().then_some(p);
        let v = f64::from(js.velocity[k]);
        if v.is_infinite() {
            return None;
        }
        velocities[k] = if v.is_nan() { 0.0 } else { v };
    }
    if positions.iter().all(Option::is_none) || js.timeout_ms > JOINT_SETPOINT_MAX_TIMEOUT_MS {
        return None;
    }
    let timeout_s = match js.timeout_ms {
        0 => 0.5,
        ms => f64::from(ms) * 1e-3,
    };
    Some(Intent::JointSetpoint {
        positions,
        velocities,
        timeout_s,
    })
}

/// MANIPULATOR_FORCE_SETPOINT to an intent; `None` if not finite or above `limit_n`.
pub fn force_intent(fs: &d::MANIPULATOR_FORCE_SETPOINT_DATA, limit_n: f64) -> Option<Intent> {
    let force_n = vec3(fs.force[0], fs.force[1], fs.force[2])?;
    let torque_nm = vec3(fs.torque[0], fs.torque[1], fs.torque[2])?;
    if force_n.norm() > limit_n || !fs.approach_speed.is_finite() || fs.approach_speed < 0.0 {
        return None;
    }
    let max = f64::from(fs.max_force);
    if !max.is_finite() || max < 0.0 {
        return None;
    }
    Some(Intent::ForceSetpoint {
        frame: fs.frame as u8,
        force_n,
        torque_nm,
        approach_speed_m_s: (fs.approach_speed > 0.0).then_some(f64::from(fs.approach_speed)),
        max_force_n: (max > 0.0).then_some(max.min(limit_n)),
    })
}

/// One joystick axis (-1..1) through the dead band, rescaled so that the output starts at 0 at
/// the band's edge and reaches 1 at full deflection.
pub fn stick(a: f64, deadband: f64) -> f64 {
    let a = a.clamp(-1.0, 1.0);
    if a.abs() <= deadband || deadband >= 1.0 {
        0.0
    } else {
        a.signum() * (a.abs() - deadband) / (1.0 - deadband)
    }
}

/// MAV_CMD_SET_MESSAGE_INTERVAL for `msg_id` at `hz`, to (`sys`, `comp`).
fn interval_request(sys: u8, comp: u8, msg_id: u32, hz: f64) -> MavMessage {
    MavMessage::COMMAND_LONG(d::COMMAND_LONG_DATA {
        target_system: sys,
        target_component: comp,
        command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        confirmation: 0,
        param1: msg_id as f32,
        param2: (1e6 / hz) as f32,
        param3: 0.0,
        param4: 0.0,
        param5: 0.0,
        param6: 0.0,
        param7: 0.0,
    })
}

/// The values of the parameters the law is built from (CTRL_KIND and the gains).
fn law_values(v: &ParamValues) -> Vec<f32> {
    PARAMS
        .iter()
        .filter(|p| matches!(Applies::of(p.id), Applies::Law | Applies::SelectsLaw))
        .map(|p| v.get(p.id))
        .collect()
}

/// Why a change of a parameter that `applies` so cannot take effect in `state` (the PARAM_SET is then
/// answered with the value in force): the law is selected or rebuilt only in STANDBY or HOLD
/// (and while INIT, when it is still to be built from the parameters).
pub fn param_refusal(applies: Applies, state: ArmState) -> Option<String> {
    use ArmState as S;
    let what = match applies {
        Applies::SelectsLaw => "the law changes",
        Applies::Law => "a gain of the laws changes (the law is rebuilt with it)",
        Applies::Now | Applies::AtStart => return None,
    };
    let then = match applies {
        Applies::SelectsLaw => "; use SELECT_CONTROLLER then",
        _ => "",
    };
    match state {
        S::Init | S::Standby | S::Hold => None,
        S::Active => Some(format!(
            "{what} only in STANDBY or HOLD (the arm is ACTIVE: hold first){then}"
        )),
        S::Fault => Some(format!(
            "{what} only in STANDBY or HOLD (a fault is latched: clear faults first){then}"
        )),
    }
}

/// Why `intent` cannot be done in `state` (answered TEMPORARILY_REJECTED: it can be done once
/// the state changes).
pub fn forbidden(intent: &Intent, state: ArmState) -> Option<String> {
    use ArmState as S;
    let needs_enabled = matches!(
        intent,
        Intent::Jaws { .. }
            | Intent::MoveTool { .. }
            | Intent::MoveJoints { .. }
            | Intent::Contact { .. }
            | Intent::Hold
            | Intent::Stow { .. }
            | Intent::Teleop(true)
            | Intent::TeleopVelocity { .. }
            | Intent::ToolSetpoint { .. }
            | Intent::JointSetpoint { .. }
            | Intent::ForceSetpoint { .. }
    );
    match (intent, state) {
        // Stopping is always possible.
        (Intent::ProtectiveStop | Intent::Enable(false) | Intent::Teleop(false), _) => None,
        (_, S::Init) => Some("the controller is starting".into()),
        (Intent::Enable(true), S::Fault) => Some("a fault is latched: clear faults first".into()),
        (Intent::SelectController(_) | Intent::SetMode { .. }, S::Active) => {
            Some("not while ACTIVE: hold first".into())
        }
        (Intent::SelectController(_) | Intent::SetMode { .. }, S::Fault) => {
            Some("a fault is latched: clear faults first".into())
        }
        (_, s) if needs_enabled && !s.enabled() => Some(format!(
            "the arm is {}: enable it first (MAV_CMD_COMPONENT_ARM_DISARM)",
            s.as_str()
        )),
        _ => None,
    }
}

fn command_name(c: MavCmd) -> &'static str {
    use MavCmd as C;
    match c {
        C::MAV_CMD_COMPONENT_ARM_DISARM => "ARM_DISARM",
        C::MAV_CMD_DO_GRIPPER => "GRIPPER",
        C::MAV_CMD_DO_SET_ACTUATOR => "DO_SET_ACTUATOR",
        C::MAV_CMD_SET_MESSAGE_INTERVAL => "SET_MESSAGE_INTERVAL",
        C::MAV_CMD_REQUEST_MESSAGE => "REQUEST_MESSAGE",
        C::MAV_CMD_PREFLIGHT_STORAGE => "PREFLIGHT_STORAGE",
        C::MAV_CMD_USER_1 => "SET_MODE",
        C::MAV_CMD_USER_2 => "ENABLE",
        C::MAV_CMD_USER_3 => "CLEAR_FAULTS",
        C::MAV_CMD_USER_4 => "TARE",
        C::MAV_CMD_USER_5 => "SELECT_CONTROLLER",
        C::MAV_CMD_WAYPOINT_USER_1 => "MOVE_JOINTS",
        C::MAV_CMD_WAYPOINT_USER_2 => "HOLD",
        C::MAV_CMD_WAYPOINT_USER_3 => "STOW",
        C::MAV_CMD_WAYPOINT_USER_4 => "PROTECTIVE_STOP",
        C::MAV_CMD_WAYPOINT_USER_5 => "TELEOP",
        C::MAV_CMD_SPATIAL_USER_1 => "MOVE_TOOL",
        C::MAV_CMD_SPATIAL_USER_2 => "MOVE_TOOL_WORLD",
        C::MAV_CMD_SPATIAL_USER_3 => "CONTACT",
        _ => "command",
    }
}

fn fault_names(bits: u32) -> String {
    const NAMES: [&str; 10] = [
        "BUS_TIMEOUT",
        "DEVICE",
        "DEADLINE",
        "JOINT_LIMIT",
        "FORCE_LIMIT",
        "VEHICLE_MOTION_STALE",
        "SETPOINT_STALE",
        "GCS_LOST",
        "ESTOP",
        "HOLD_MOTION",
    ];
    let v: Vec<&str> = NAMES
        .iter()
        .enumerate()
        .filter(|(i, _)| bits & (1 << i) != 0)
        .map(|(_, n)| *n)
        .collect();
    if v.is_empty() {
        format!("{bits:#x}")
    } else {
        v.join(",")
    }
}

fn manipulator_state(s: ArmState) -> d::ManipulatorState {
    match s {
        ArmState::Init => d::ManipulatorState::MANIPULATOR_STATE_INIT,
        ArmState::Standby => d::ManipulatorState::MANIPULATOR_STATE_STANDBY,
        ArmState::Hold => d::ManipulatorState::MANIPULATOR_STATE_HOLD,
        ArmState::Active => d::ManipulatorState::MANIPULATOR_STATE_ACTIVE,
        ArmState::Fault => d::ManipulatorState::MANIPULATOR_STATE_FAULT,
    }
}

fn manipulator_mode(m: u8) -> d::ManipulatorMode {
    use d::ManipulatorMode as M;
    match m {
        1 => M::MANIPULATOR_MODE_JOINT,
        2 => M::MANIPULATOR_MODE_TASK_POSITION,
        3 => M::MANIPULATOR_MODE_TASK_POSITION_FORCE,
        4 => M::MANIPULATOR_MODE_IMPEDANCE,
        _ => M::MANIPULATOR_MODE_NONE,
    }
}

fn wrench_source(s: super::telemetry::WrenchSource) -> d::ManipulatorWrenchSource {
    use super::telemetry::WrenchSource as W;
    use d::ManipulatorWrenchSource as S;
    match s {
        W::None => S::MANIPULATOR_WRENCH_SOURCE_NONE,
        W::Observer => S::MANIPULATOR_WRENCH_SOURCE_OBSERVER,
        W::Residual => S::MANIPULATOR_WRENCH_SOURCE_RESIDUAL,
        W::Sensor => S::MANIPULATOR_WRENCH_SOURCE_SENSOR,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::frame::FrameParser;
    use crate::link::telemetry::Telemetry;

    fn gcs() -> MavHeader {
        MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 0,
        }
    }

    fn setup() -> (Component, RuntimeSide, Instant) {
        let (c, r) = channels(8);
        let now = Instant::now();
        let (comp, w) = Component::new(ComponentConfig::default(), c, now);
        assert!(w.is_empty());
        (comp, r, now)
    }

    fn decode(out: Vec<Outgoing>) -> Vec<MavMessage> {
        let mut p = FrameParser::new();
        for o in out {
            p.push(&o.bytes);
        }
        p.drain()
            .into_iter()
            .filter_map(|f| match f {
                Inbound::Message(_, m) => Some(m),
                Inbound::Undecodable { .. } => None,
            })
            .collect()
    }

    fn long(command: MavCmd, p: [f32; 7]) -> Inbound {
        Inbound::Message(
            gcs(),
            MavMessage::COMMAND_LONG(d::COMMAND_LONG_DATA {
                target_system: 1,
                target_component: 25,
                command,
                param1: p[0],
                param2: p[1],
                param3: p[2],
                param4: p[3],
                param5: p[4],
                param6: p[5],
                param7: p[6],
                confirmation: 0,
            }),
        )
    }

    fn statustexts(out: Vec<Outgoing>) -> Vec<d::STATUSTEXT_DATA> {
        decode(out)
            .into_iter()
            .filter_map(|m| match m {
                MavMessage::STATUSTEXT(t) => Some(t),
                _ => None,
            })
            .collect()
    }

    fn acks(out: Vec<Outgoing>) -> Vec<(MavCmd, MavResult, u8)> {
        decode(out)
            .into_iter()
            .filter_map(|m| match m {
                MavMessage::COMMAND_ACK(a) => Some((a.command, a.result, a.progress)),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn a_command_right_after_enable_is_judged_as_enabled() {
        let (mut c, mut r, t0) = setup();
        r.telemetry.send_replace(Telemetry {
            state: ArmState::Standby,
            ..Default::default()
        });
        let mv = long(
            MavCmd::MAV_CMD_SPATIAL_USER_1,
            [0.0, f32::NAN, f32::NAN, f32::NAN, 0.3, 0.0, 0.1],
        );
        c.handle(
            0,
            long(
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                [1.0, 0., 0., 0., 0., 0., 0.],
            ),
            t0,
        );
        // the runtime has not published HOLD yet: the move is still taken, after the enable
        c.handle(0, mv.clone(), t0 + Duration::from_millis(5));
        let a = acks(c.take_outgoing());
        assert_eq!(
            a.last(),
            Some(&(
                MavCmd::MAV_CMD_SPATIAL_USER_1,
                MavResult::MAV_RESULT_IN_PROGRESS,
                0
            )),
            "{a:?}"
        );
        let got: Vec<_> = std::iter::from_fn(|| r.requests.try_recv().ok())
            .map(|q| q.intent)
            .collect();
        assert!(
            matches!(got[..], [Intent::Enable(true), Intent::MoveTool { .. }]),
            "{got:?}"
        );
        // but not for ever: a runtime that never enables gets the move refused again
        c.handle(0, mv, t0 + Duration::from_secs(2));
        assert_eq!(
            acks(c.take_outgoing()).last(),
            Some(&(
                MavCmd::MAV_CMD_SPATIAL_USER_1,
                MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
                0
            ))
        );
    }

    #[test]
    fn a_long_text_goes_out_in_chunks_a_short_one_whole() {
        let (mut c, _r, t0) = setup();
        c.poll(t0);
        let _ = c.take_outgoing();
        let long_text = "x".repeat(60) + " and the rest of the reason";
        c.text(
            d::MavSeverity::MAV_SEVERITY_WARNING,
            &long_text,
            Dest::All,
            t0,
        );
        c.text(d::MavSeverity::MAV_SEVERITY_INFO, "short", Dest::All, t0);
        let texts = statustexts(c.take_outgoing());
        assert_eq!(texts.len(), 3, "{texts:?}");
        assert!(texts[0].id != 0 && texts[0].id == texts[1].id);
        assert_eq!((texts[0].chunk_seq, texts[1].chunk_seq), (0, 1));
        let joined: Vec<u8> = texts[..2]
            .iter()
            .flat_map(|t| t.text.iter().copied())
            .take_while(|b| *b != 0)
            .collect();
        assert_eq!(String::from_utf8(joined).unwrap(), long_text);
        assert_eq!(texts[2].id, 0);
    }

    #[test]
    fn the_autopilots_motion_is_folded_and_its_streams_asked_for() {
        let (mut c, r, t0) = setup();
        c.poll(t0);
        let asked: Vec<u32> = decode(c.take_outgoing())
            .into_iter()
            .filter_map(|m| match m {
                MavMessage::COMMAND_LONG(l)
                    if l.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL
                        && (l.target_system, l.target_component) == (1, 1) =>
                {
                    Some(l.param1 as u32)
                }
                _ => None,
            })
            .collect();
        assert_eq!(
            asked,
            vec![
                d::ATTITUDE_DATA::ID,
                d::HIGHRES_IMU_DATA::ID,
                d::LOCAL_POSITION_NED_DATA::ID
            ]
        );
        // renewed after 10 s, not before
        c.poll(t0 + Duration::from_secs(5));
        assert!(decode(c.take_outgoing())
            .iter()
            .all(|m| !matches!(m, MavMessage::COMMAND_LONG(_))));
        let attitude = MavMessage::ATTITUDE(d::ATTITUDE_DATA {
            time_boot_ms: 0,
            roll: 0.2,
            pitch: 0.0,
            yaw: 0.0,
            rollspeed: 0.5,
            pitchspeed: 0.0,
            yawspeed: 0.0,
        });
        // from someone else: ignored
        c.handle(0, Inbound::Message(gcs(), attitude.clone()), t0);
        assert_eq!(r.vehicle.borrow().attitude_count, 0);
        let autopilot = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 0,
        };
        c.handle(0, Inbound::Message(autopilot, attitude), t0);
        let v = *r.vehicle.borrow();
        assert_eq!(v.attitude_count, 1);
        assert!((v.omega_body.x - 0.5).abs() < 1e-6);
    }

    #[test]
    fn the_autopilots_clock_is_synced_and_its_motion_stamped_with_its_sample_times() {
        let (mut c, r, t0) = setup();
        let autopilot = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 0,
        };
        c.poll(t0);
        let _ = c.take_outgoing();
        // the autopilot speaks for the first time: its streams and clock are asked for at once
        let hb = MavMessage::HEARTBEAT(d::HEARTBEAT_DATA::default());
        c.handle(0, Inbound::Message(autopilot, hb), t0);
        c.poll(t0);
        let out = decode(c.take_outgoing());
        assert!(
            out.iter().any(|m| matches!(m, MavMessage::COMMAND_LONG(l)
                if l.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL)),
            "{out:?}"
        );
        let requests: Vec<d::TIMESYNC_DATA> = out
            .into_iter()
            .filter_map(|m| match m {
                MavMessage::TIMESYNC(t) => Some(t),
                _ => None,
            })
            .collect();
        assert_eq!(requests.len(), 1, "{requests:?}");
        let q = &requests[0];
        assert_eq!((q.tc1, q.target_system, q.target_component), (0, 1, 1));
        // the autopilot booted 100 s before us; the answer comes back 2 ms later
        let answer = MavMessage::TIMESYNC(d::TIMESYNC_DATA {
            tc1: q.ts1 + 100_000_000_000 + 1_000_000,
            ts1: q.ts1,
            target_system: 1,
            target_component: 25,
        });
        let t_answer = t0 + Duration::from_nanos(q.ts1 as u64) + Duration::from_millis(2);
        c.handle(0, Inbound::Message(autopilot, answer), t_answer);
        // the answer is not answered
        assert!(decode(c.take_outgoing()).is_empty());
        let (offset, rtt) = c.clock_sync().offset_ns().expect("synced");
        assert_eq!(rtt, 2_000_000);
        assert_eq!(offset, 100_000_000_000);
        // an ATTITUDE sampled at our 1.000 s arrives at our 1.025 s
        let attitude = MavMessage::ATTITUDE(d::ATTITUDE_DATA {
            time_boot_ms: 101_000,
            roll: 0.2,
            ..Default::default()
        });
        let now = t0 + Duration::from_millis(1025);
        c.handle(0, Inbound::Message(autopilot, attitude), now);
        let v = *r.vehicle.borrow();
        assert_eq!(v.time_source, crate::link::vehicle::TimeSource::Timesync);
        assert_eq!(v.attitude_latency, Some(Duration::from_millis(25)));
        assert_eq!(v.attitude_age(now), Some(Duration::from_millis(25)));
        // the next request a second later
        c.poll(t0 + Duration::from_millis(500));
        assert!(!decode(c.take_outgoing())
            .iter()
            .any(|m| matches!(m, MavMessage::TIMESYNC(_))));
        c.poll(t0 + Duration::from_millis(1001));
        assert!(decode(c.take_outgoing())
            .iter()
            .any(|m| matches!(m, MavMessage::TIMESYNC(t) if t.tc1 == 0)));
    }

    #[test]
    fn heartbeat_once_a_second_with_our_identity() {
        let (mut c, _r, t0) = setup();
        let mut beats = 0;
        for k in 0..300 {
            c.poll(t0 + Duration::from_millis(10 * k));
            beats += decode(c.take_outgoing())
                .iter()
                .filter(|m| matches!(m, MavMessage::HEARTBEAT(h) if h.autopilot == d::MavAutopilot::MAV_AUTOPILOT_INVALID))
                .count();
        }
        assert_eq!(beats, 3);
    }

    #[test]
    fn a_move_while_disabled_is_rejected_and_accepted_once_enabled_then_completes() {
        let (mut c, mut r, t0) = setup();
        r.telemetry.send_replace(Telemetry {
            state: ArmState::Standby,
            ..Default::default()
        });
        let mv = long(
            MavCmd::MAV_CMD_SPATIAL_USER_1,
            [0.0, f32::NAN, f32::NAN, f32::NAN, 0.3, 0.0, 0.1],
        );
        c.handle(0, mv.clone(), t0);
        assert_eq!(
            acks(c.take_outgoing()),
            vec![(
                MavCmd::MAV_CMD_SPATIAL_USER_1,
                MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
                0
            )]
        );
        assert!(r.requests.try_recv().is_err());
        r.telemetry.send_replace(Telemetry {
            state: ArmState::Hold,
            ..Default::default()
        });
        c.handle(0, mv, t0);
        assert_eq!(
            acks(c.take_outgoing()),
            vec![(
                MavCmd::MAV_CMD_SPATIAL_USER_1,
                MavResult::MAV_RESULT_IN_PROGRESS,
                0
            )]
        );
        let req = r.requests.try_recv().unwrap();
        assert!(matches!(
            req.intent,
            Intent::MoveTool {
                frame: ToolFrame::Base,
                rpy_rad: None,
                ..
            }
        ));
        let note = "contact: touched after 152 mm (6.4 N estimated); pushing 10.0 N";
        for p in [
            Progress::InProgress(40),
            Progress::Note(note.into()),
            Progress::Done,
        ] {
            r.reports
                .try_send(Report {
                    ticket: req.ticket,
                    progress: p,
                })
                .unwrap();
        }
        c.poll(t0);
        let out = c.take_outgoing();
        // the note: a STATUSTEXT at info severity, the command still running
        let texts = statustexts(out.clone());
        assert!(
            texts
                .iter()
                .all(|t| t.severity == d::MavSeverity::MAV_SEVERITY_INFO),
            "{texts:?}"
        );
        let said: Vec<u8> = texts
            .iter()
            .flat_map(|t| t.text.iter().copied().take_while(|b| *b != 0))
            .collect();
        assert_eq!(String::from_utf8(said).unwrap(), note);
        let a = acks(out);
        assert_eq!(
            a,
            vec![
                (
                    MavCmd::MAV_CMD_SPATIAL_USER_1,
                    MavResult::MAV_RESULT_IN_PROGRESS,
                    40
                ),
                (
                    MavCmd::MAV_CMD_SPATIAL_USER_1,
                    MavResult::MAV_RESULT_ACCEPTED,
                    100
                )
            ]
        );
    }

    #[test]
    fn unknown_commands_and_bad_params_get_an_answer() {
        let (mut c, _r, t0) = setup();
        c.handle(0, long(MavCmd::MAV_CMD_NAV_LAND, [0.0; 7]), t0);
        c.handle(
            0,
            long(MavCmd::MAV_CMD_USER_5, [7.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
            t0,
        );
        let a = acks(c.take_outgoing());
        assert_eq!(a[0].1, MavResult::MAV_RESULT_UNSUPPORTED);
        assert_eq!(a[1].1, MavResult::MAV_RESULT_DENIED);
    }

    #[test]
    fn a_long_command_the_runtime_forgets_fails() {
        let (mut c, r, t0) = setup();
        r.telemetry.send_replace(Telemetry {
            state: ArmState::Hold,
            ..Default::default()
        });
        c.handle(0, long(MavCmd::MAV_CMD_WAYPOINT_USER_3, [0.0; 7]), t0);
        let _ = c.take_outgoing();
        c.poll(t0 + Duration::from_secs(121));
        let a = acks(c.take_outgoing());
        assert_eq!(
            a,
            vec![(
                MavCmd::MAV_CMD_WAYPOINT_USER_3,
                MavResult::MAV_RESULT_FAILED,
                0
            )]
        );
    }

    #[test]
    fn joystick_drives_the_tool_while_teleop_is_on_and_loss_of_input_holds() {
        let (mut c, mut r, t0) = setup();
        r.telemetry.send_replace(Telemetry {
            state: ArmState::Hold,
            ..Default::default()
        });
        let mc = |x: i16, z: i16| {
            Inbound::Message(
                gcs(),
                MavMessage::MANUAL_CONTROL(d::MANUAL_CONTROL_DATA {
                    x,
                    y: 20,
                    z,
                    target: 1,
                    ..Default::default()
                }),
            )
        };
        c.handle(0, mc(1000, 500), t0);
        assert!(r.requests.try_recv().is_err(), "teleop is off");
        c.handle(
            0,
            long(
                MavCmd::MAV_CMD_WAYPOINT_USER_5,
                [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            ),
            t0,
        );
        assert_eq!(r.requests.try_recv().unwrap().intent, Intent::Teleop(true));
        c.handle(0, mc(1000, 1000), t0);
        let Intent::TeleopVelocity { v_vehicle_m_s: v } = r.requests.try_recv().unwrap().intent
        else {
            panic!()
        };
        // full forward, y inside the dead band, full up (z = 1000)
        assert!(
            (v.x - 0.1).abs() < 1e-6 && v.y == 0.0 && (v.z + 0.1).abs() < 1e-6,
            "{v}"
        );
        c.poll(t0 + Duration::from_millis(500));
        assert!(r.requests.try_recv().is_err());
        c.poll(t0 + Duration::from_millis(1100));
        assert_eq!(r.requests.try_recv().unwrap().intent, Intent::Hold);
        c.handle(0, mc(1000, 500), t0 + Duration::from_millis(1200));
        assert!(r.requests.try_recv().is_err(), "teleop stopped");
    }

    #[test]
    fn the_dead_band_rescales() {
        assert_eq!(stick(0.04, 0.05), 0.0);
        assert!((stick(1.0, 0.05) - 1.0).abs() < 1e-12);
        assert!((stick(-0.525, 0.05) + 0.5).abs() < 1e-12);
    }

    #[test]
    fn joint_setpoint_messages_become_intents_and_bad_ones_are_counted() {
        let (mut c, mut r, t0) = setup();
        r.telemetry.send_replace(Telemetry {
            state: ArmState::Active,
            ..Default::default()
        });
        let mut js = d::MANIPULATOR_JOINT_SETPOINT_DATA {
            target_system: 1,
            target_component: 25,
            position: [f32::NAN; 8],
            velocity: [f32::NAN; 8],
            ..Default::default()
        };
        js.position[1] = 1.25;
        js.velocity[1] = 0.5;
        c.handle(
            0,
            Inbound::Message(gcs(), MavMessage::MANIPULATOR_JOINT_SETPOINT(js.clone())),
            t0,
        );
        let Intent::JointSetpoint {
            positions,
            velocities,
            timeout_s,
        } = r.requests.try_recv().unwrap().intent
        else {
            panic!()
        };
        assert_eq!(positions[..3], [None, Some(1.25), None]);
        assert_eq!(velocities[..3], [0.0, 0.5, 0.0]);
        assert_eq!(timeout_s, 0.5, "0 ms: the default");
        // an infinite target, nothing to move, a timeout past 5 s: refused and counted
        let mut inf = js.clone();
        inf.position[0] = f32::INFINITY;
        let mut none = js.clone();
        none.position = [f32::NAN; 8];
        let mut long = js.clone();
        long.timeout_ms = 6000;
        for bad in [inf, none, long] {
            let m = Inbound::Message(gcs(), MavMessage::MANIPULATOR_JOINT_SETPOINT(bad));
            c.handle(0, m, t0);
        }
        assert!(r.requests.try_recv().is_err());
        assert_eq!(c.counters.setpoints_rejected, 3);
        // to someone else
        let mut other = js;
        other.target_component = 26;
        let m = Inbound::Message(gcs(), MavMessage::MANIPULATOR_JOINT_SETPOINT(other));
        c.handle(0, m, t0);
        assert!(r.requests.try_recv().is_err());
    }

    #[test]
    fn setpoint_messages_become_intents_while_enabled() {
        let (mut c, mut r, t0) = setup();
        let sp = d::MANIPULATOR_SETPOINT_DATA {
            target_system: 1,
            target_component: 25,
            frame: d::ManipulatorFrame::MANIPULATOR_FRAME_BASE,
            type_mask: d::ManipulatorSetpointTypeMask::MANIPULATOR_SETPOINT_TYPE_MASK_ANGULAR_VELOCITY_IGNORE,
            x: 0.3,
            q: [2.0, 0.0, 0.0, 0.0],
            force_normal: 5.0,
            ..Default::default()
        };
        let msg = Inbound::Message(gcs(), MavMessage::MANIPULATOR_SETPOINT(sp.clone()));
        c.handle(0, msg.clone(), t0);
        assert!(r.requests.try_recv().is_err(), "dropped while INIT");
        assert_eq!(c.counters.setpoints_rejected, 1);
        r.telemetry.send_replace(Telemetry {
            state: ArmState::Active,
            ..Default::default()
        });
        c.handle(0, msg, t0);
        let Intent::ToolSetpoint {
            position_m,
            q_frame_tool,
            angular_velocity_rad_s,
            force_normal_n,
            ..
        } = r.requests.try_recv().unwrap().intent
        else {
            panic!()
        };
        assert!((position_m.unwrap().x - 0.3).abs() < 1e-6);
        assert_eq!(q_frame_tool, Some([1.0, 0.0, 0.0, 0.0]));
        assert_eq!(angular_velocity_rad_s, None);
        assert_eq!(force_normal_n, Some(5.0));
        assert!(c.take_outgoing().iter().all(|o| !decode(vec![o.clone()])
            .iter()
            .any(|m| matches!(m, MavMessage::COMMAND_ACK(_)))));
        let too_strong = d::MANIPULATOR_FORCE_SETPOINT_DATA {
            target_system: 1,
            target_component: 25,
            force: [0.0, 0.0, 500.0],
            ..Default::default()
        };
        c.handle(
            0,
            Inbound::Message(gcs(), MavMessage::MANIPULATOR_FORCE_SETPOINT(too_strong)),
            t0,
        );
        assert!(r.requests.try_recv().is_err());
        assert_eq!(c.counters.setpoints_rejected, 2);
    }

    #[test]
    fn autopilot_outputs_and_do_set_actuator_drive_the_configured_actions() {
        let (cs, mut r) = channels(8);
        let t0 = Instant::now();
        let cfg = ComponentConfig {
            servo_actions: vec![(9, OutputAction::Jaws), (10, OutputAction::Stow)],
            actuator_actions: [
                Some(OutputAction::Hold),
                Some(OutputAction::Jaws),
                None,
                None,
                None,
                None,
            ],
            ..Default::default()
        };
        let (mut c, _) = Component::new(cfg, cs, t0);
        r.telemetry.send_replace(Telemetry {
            state: ArmState::Hold,
            ..Default::default()
        });
        c.poll(t0);
        // the servo outputs are asked for with the vehicle's streams
        assert!(decode(c.take_outgoing()).iter().any(|m| matches!(m,
            MavMessage::COMMAND_LONG(l) if l.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL
                && l.param1 as u32 == d::SERVO_OUTPUT_RAW_DATA::ID)));
        let autopilot = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 0,
        };
        let servo = |ch9: u16, ch10: u16| {
            Inbound::Message(
                autopilot,
                MavMessage::SERVO_OUTPUT_RAW(d::SERVO_OUTPUT_RAW_DATA {
                    servo9_raw: ch9,
                    servo10_raw: ch10,
                    ..Default::default()
                }),
            )
        };
        let requests = |r: &mut RuntimeSide| {
            let mut v = Vec::new();
            while let Ok(q) = r.requests.try_recv() {
                v.push(q.intent);
            }
            v
        };
        // the first reading sets the levels, high or not: no action
        c.handle(0, servo(1900, 1500), t0);
        assert!(requests(&mut r).is_empty());
        // channel 9 low: open; then high: close; channel 10 high: stow; held high: nothing more
        c.handle(0, servo(1100, 1500), t0);
        c.handle(0, servo(1900, 1900), t0);
        c.handle(0, servo(1900, 1900), t0);
        assert_eq!(
            requests(&mut r),
            vec![
                Intent::Jaws { close: false },
                Intent::Jaws { close: true },
                Intent::Stow { duration_s: None },
            ]
        );
        // from anyone but the autopilot: ignored
        c.handle(
            0,
            Inbound::Message(
                gcs(),
                MavMessage::SERVO_OUTPUT_RAW(d::SERVO_OUTPUT_RAW_DATA {
                    servo9_raw: 1100,
                    ..Default::default()
                }),
            ),
            t0,
        );
        assert!(requests(&mut r).is_empty());
        // DO_SET_ACTUATOR: param1 hold, param2 -1 opens the jaws
        c.handle(
            0,
            long(
                MavCmd::MAV_CMD_DO_SET_ACTUATOR,
                [1.0, -1.0, f32::NAN, 0.0, 0.0, 0.0, 0.0],
            ),
            t0,
        );
        let got = requests(&mut r);
        assert!(
            got.contains(&Intent::Hold) && got.contains(&Intent::Jaws { close: false }),
            "{got:?}"
        );
        // nothing configured for param3: denied with the reason
        c.take_outgoing();
        c.handle(
            0,
            long(
                MavCmd::MAV_CMD_DO_SET_ACTUATOR,
                [f32::NAN, f32::NAN, 1.0, 0.0, 0.0, 0.0, 0.0],
            ),
            t0,
        );
        assert!(decode(c.take_outgoing()).iter().any(|m| matches!(m,
            MavMessage::COMMAND_ACK(a) if a.command == MavCmd::MAV_CMD_DO_SET_ACTUATOR
                && a.result == MavResult::MAV_RESULT_DENIED)));
        // in standby the jaws are refused, with a STATUSTEXT
        r.telemetry.send_replace(Telemetry {
            state: ArmState::Standby,
            ..Default::default()
        });
        c.handle(0, servo(1100, 1900), t0 + Duration::from_secs(2));
        assert!(requests(&mut r).is_empty());
        assert!(decode(c.take_outgoing())
            .iter()
            .any(|m| matches!(m, MavMessage::STATUSTEXT(_))));
    }

    #[test]
    fn a_system_not_allowed_is_denied_commands_and_its_streams_dropped() {
        let (cs, mut r) = channels(8);
        let t0 = Instant::now();
        let cfg = ComponentConfig {
            allowed_system_ids: vec![200],
            ..Default::default()
        };
        let (mut c, _) = Component::new(cfg, cs, t0);
        r.telemetry.send_replace(Telemetry {
            state: ArmState::Hold,
            ..Default::default()
        });
        c.poll(t0);
        c.take_outgoing();
        // from 255 (not in the list): DENIED with a reason, nothing reaches the runtime
        c.handle(0, long(MavCmd::MAV_CMD_WAYPOINT_USER_2, [0.0; 7]), t0);
        let out = c.take_outgoing();
        assert!(out.iter().all(|o| o.dest == Dest::Link(0)));
        let msgs = decode(out);
        assert!(msgs.iter().any(|m| matches!(m, MavMessage::COMMAND_ACK(a)
            if a.command == MavCmd::MAV_CMD_WAYPOINT_USER_2
                && a.result == MavResult::MAV_RESULT_DENIED)));
        assert!(
            msgs.iter().any(|m| matches!(m, MavMessage::STATUSTEXT(t)
                if String::from_utf8_lossy(&t.text.iter().copied().collect::<Vec<u8>>()).contains("system 255 is not in"))),
            "{msgs:?}"
        );
        let manual = MavMessage::MANUAL_CONTROL(d::MANUAL_CONTROL_DATA {
            target: 1,
            x: 500,
            ..Default::default()
        });
        c.handle(0, Inbound::Message(gcs(), manual.clone()), t0);
        let set = MavMessage::PARAM_SET(d::PARAM_SET_DATA {
            param_value: 80.0,
            target_system: 1,
            target_component: 25,
            param_id: {
                let mut id = [0u8; 16];
                id[..11].copy_from_slice(b"FORCE_MAX_N");
                id.into()
            },
            param_type: d::MavParamType::MAV_PARAM_TYPE_REAL32,
        });
        c.handle(0, Inbound::Message(gcs(), set.clone()), t0);
        assert_ne!(c.params().get("FORCE_MAX_N"), 80.0, "the set was refused");
        assert_eq!(c.counters.not_allowed, 3);
        assert_eq!(c.counters.commands, 0);
        assert!(r.requests.try_recv().is_err(), "nothing for the runtime");
        // the summary STATUSTEXT goes to every link
        c.take_outgoing();
        c.poll(t0 + Duration::from_millis(10));
        let summary = decode(c.take_outgoing());
        assert!(
            summary.iter().any(|m| matches!(m, MavMessage::STATUSTEXT(t)
                if String::from_utf8_lossy(&t.text.iter().copied().collect::<Vec<u8>>()).contains("3 not allowed"))),
            "{summary:?}"
        );
        // from 200 (in the list): taken
        let ok = MavHeader {
            system_id: 200,
            ..gcs()
        };
        c.handle(0, Inbound::Message(ok, set), t0);
        assert_eq!(c.params().get("FORCE_MAX_N"), 80.0);
        let Inbound::Message(_, hold) = long(MavCmd::MAV_CMD_WAYPOINT_USER_2, [0.0; 7]) else {
            unreachable!()
        };
        c.handle(0, Inbound::Message(ok, hold), t0);
        assert!(matches!(
            r.requests.try_recv().map(|q| q.intent),
            Ok(Intent::Hold)
        ));
        assert_eq!(c.counters.not_allowed, 3);
    }
}

#[cfg(test)]
mod semantics_tests {
    use super::*;
    use crate::link::frame::FrameParser;
    use crate::link::telemetry::Telemetry;

    fn gcs() -> MavHeader {
        MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 0,
        }
    }

    fn setup(state: ArmState) -> (Component, RuntimeSide, Instant) {
        let (c, r) = channels(8);
        let now = Instant::now();
        let (comp, _) = Component::new(ComponentConfig::default(), c, now);
        r.telemetry.send_replace(Telemetry {
            state,
            controller: Some(ControllerKind::Smc),
            ..Default::default()
        });
        (comp, r, now)
    }

    fn decode(out: Vec<Outgoing>) -> Vec<MavMessage> {
        let mut p = FrameParser::new();
        for o in out {
            p.push(&o.bytes);
        }
        p.drain()
            .into_iter()
            .filter_map(|f| match f {
                Inbound::Message(_, m) => Some(m),
                Inbound::Undecodable { .. } => None,
            })
            .collect()
    }

    fn text_of(t: &d::STATUSTEXT_DATA) -> String {
        let b: Vec<u8> = t.text.iter().copied().take_while(|b| *b != 0).collect();
        String::from_utf8_lossy(&b).into_owned()
    }

    /// The ACKs, the PARAM_VALUEs (id, value) and the STATUSTEXTs sent.
    fn answers(c: &mut Component) -> (Vec<MavResult>, Vec<(String, f32)>, Vec<String>) {
        let (mut a, mut v, mut t) = (Vec::new(), Vec::new(), Vec::new());
        for m in decode(c.take_outgoing()) {
            match m {
                MavMessage::COMMAND_ACK(x) => a.push(x.result),
                MavMessage::PARAM_VALUE(x) => {
                    let b: Vec<u8> = x.param_id.iter().copied().take_while(|b| *b != 0).collect();
                    v.push((String::from_utf8_lossy(&b).into_owned(), x.param_value));
                }
                MavMessage::STATUSTEXT(x) => t.push(text_of(&x)),
                _ => {}
            }
        }
        // a long text comes in chunks: the texts of one batch joined
        let joined = t.concat();
        (a, v, if joined.is_empty() { t } else { vec![joined] })
    }

    fn storage(p1: f32) -> Inbound {
        Inbound::Message(
            gcs(),
            MavMessage::COMMAND_LONG(d::COMMAND_LONG_DATA {
                target_system: 1,
                target_component: 25,
                command: MavCmd::MAV_CMD_PREFLIGHT_STORAGE,
                param1: p1,
                ..Default::default()
            }),
        )
    }

    fn param_set(id: &str, value: f32) -> Inbound {
        let mut b = [0u8; 16];
        b[..id.len()].copy_from_slice(id.as_bytes());
        Inbound::Message(
            gcs(),
            MavMessage::PARAM_SET(d::PARAM_SET_DATA {
                param_value: value,
                target_system: 1,
                target_component: 25,
                param_id: b.into(),
                param_type: d::MavParamType::MAV_PARAM_TYPE_REAL32,
            }),
        )
    }

    fn requests(r: &mut RuntimeSide) -> Vec<(u64, Intent)> {
        std::iter::from_fn(|| r.requests.try_recv().ok())
            .map(|q| (q.ticket, q.intent))
            .collect()
    }

    #[test]
    fn preflight_storage_without_a_param_file_is_denied_with_the_key_to_set() {
        let (mut c, _r, t0) = setup(ArmState::Standby);
        c.poll(t0);
        c.take_outgoing();
        for p1 in [0.0, 1.0] {
            c.handle(0, storage(p1), t0);
            let (acks, _, texts) = answers(&mut c);
            assert_eq!(acks, vec![MavResult::MAV_RESULT_DENIED], "param1 {p1}");
            assert!(
                texts.iter().any(|t| t.contains("[runtime].param_file")),
                "param1 {p1}: {texts:?}"
            );
        }
        // the defaults can be restored in memory: done, and said to be in memory only
        c.handle(0, param_set("FORCE_MAX_N", 80.0), t0);
        c.take_outgoing();
        c.handle(0, storage(2.0), t0 + Duration::from_secs(1));
        let (acks, _, texts) = answers(&mut c);
        assert_eq!(acks, vec![MavResult::MAV_RESULT_ACCEPTED]);
        assert!(
            texts.iter().any(|t| t.contains("in memory only")),
            "{texts:?}"
        );
        assert_eq!(c.params().get("FORCE_MAX_N"), 50.0);
    }

    #[test]
    fn preflight_storage_with_a_param_file_writes_it() {
        let dir = std::env::temp_dir().join(format!("mavarm-storage-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("params.json");
        let (cs, r) = channels(8);
        let t0 = Instant::now();
        let cfg = ComponentConfig {
            param_file: Some(file.clone()),
            ..Default::default()
        };
        let (mut c, _) = Component::new(cfg, cs, t0);
        r.telemetry.send_replace(Telemetry {
            state: ArmState::Standby,
            ..Default::default()
        });
        c.handle(0, storage(1.0), t0);
        let (acks, _, _) = answers(&mut c);
        assert_eq!(acks, vec![MavResult::MAV_RESULT_ACCEPTED]);
        assert!(file.exists());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn ctrl_kind_while_active_is_refused_with_the_value_in_force_and_why() {
        let (mut c, mut r, t0) = setup(ArmState::Active);
        c.poll(t0);
        c.take_outgoing();
        c.handle(0, param_set("CTRL_KIND", 1.0), t0);
        let (_, values, texts) = answers(&mut c);
        assert_eq!(
            values,
            vec![("CTRL_KIND".to_owned(), 0.0)],
            "the value in force"
        );
        assert!(
            texts.iter().any(|t| t.contains("CTRL_KIND")
                && t.contains("STANDBY or HOLD")
                && t.contains("ACTIVE")),
            "{texts:?}"
        );
        assert_eq!(c.params().get("CTRL_KIND"), 0.0);
        assert!(requests(&mut r).is_empty(), "nothing for the runtime");
        // the value in force again changes nothing: echoed, in any state
        c.handle(0, param_set("CTRL_KIND", 0.0), t0);
        let (_, values, texts) = answers(&mut c);
        assert_eq!(values, vec![("CTRL_KIND".to_owned(), 0.0)]);
        assert!(texts.is_empty(), "{texts:?}");
        // a gain of the laws is refused the same way while ACTIVE
        c.handle(0, param_set("SMC_LAMBDA", 5.0), t0);
        let (_, values, texts) = answers(&mut c);
        assert_eq!(values, vec![("SMC_LAMBDA".to_owned(), 0.0)]);
        assert!(
            texts.iter().any(|t| t.starts_with("SMC_LAMBDA")),
            "{texts:?}"
        );
        assert!(requests(&mut r).is_empty());
        // so is anything that would change the law while a fault is latched
        r.telemetry.send_replace(Telemetry {
            state: ArmState::Fault,
            ..Default::default()
        });
        c.handle(0, param_set("CTRL_KIND", 1.0), t0);
        let (_, values, texts) = answers(&mut c);
        assert_eq!(values, vec![("CTRL_KIND".to_owned(), 0.0)]);
        assert!(
            texts.iter().any(|t| t.contains("clear faults")),
            "{texts:?}"
        );
    }

    #[test]
    fn ctrl_kind_in_standby_or_hold_selects_the_law_as_select_controller_does() {
        let (mut c, mut r, t0) = setup(ArmState::Standby);
        c.handle(0, param_set("CTRL_KIND", 1.0), t0);
        let (_, values, _) = answers(&mut c);
        assert_eq!(values, vec![("CTRL_KIND".to_owned(), 1.0)]);
        let got = requests(&mut r);
        assert!(
            matches!(
                got[..],
                [(_, Intent::SelectController(ControllerKind::Impedance))]
            ),
            "{got:?}"
        );
        // a gain in HOLD rebuilds the law in force with it
        r.telemetry.send_replace(Telemetry {
            state: ArmState::Hold,
            controller: Some(ControllerKind::Impedance),
            ..Default::default()
        });
        c.handle(0, param_set("IMP_K", 800.0), t0);
        let got = requests(&mut r);
        assert!(
            matches!(
                got[..],
                [(_, Intent::SelectController(ControllerKind::Impedance))]
            ),
            "{got:?}"
        );
        assert_eq!(c.params().get("IMP_K"), 800.0);
        c.take_outgoing();
        // the runtime refuses the selection (the arm went ACTIVE meanwhile): the value is
        // put back and every link learns it
        c.handle(0, param_set("CTRL_KIND", 2.0), t0);
        let ticket = match requests(&mut r)[..] {
            [(t, Intent::SelectController(ControllerKind::Ctpd))] => t,
            ref other => panic!("{other:?}"),
        };
        c.take_outgoing();
        r.reports
            .try_send(Report {
                ticket,
                progress: Progress::Denied("not while ACTIVE: hold first".into()),
            })
            .unwrap();
        c.poll(t0 + Duration::from_millis(10));
        let (_, values, texts) = answers(&mut c);
        assert!(
            values.contains(&("CTRL_KIND".to_owned(), 1.0)),
            "{values:?}"
        );
        assert_eq!(c.params().get("CTRL_KIND"), 1.0);
        assert!(
            texts.iter().any(|t| t.contains("CTRL_KIND put back")),
            "{texts:?}"
        );
    }

    #[test]
    fn a_parameter_read_at_start_says_when_it_takes_effect() {
        let (mut c, mut r, t0) = setup(ArmState::Hold);
        c.handle(0, param_set("CTRL_PERIOD_S", 0.01), t0);
        let (_, values, texts) = answers(&mut c);
        assert_eq!(values, vec![("CTRL_PERIOD_S".to_owned(), 0.01)]);
        assert!(
            texts.iter().any(|t| t.contains("starts again")),
            "{texts:?}"
        );
        assert!(requests(&mut r).is_empty());
    }

    #[test]
    fn an_arm_bus_that_cannot_be_opened_is_said_every_few_seconds_and_refusals_say_why() {
        let (mut c, r, t0) = setup(ArmState::Init);
        let why = "arm bus /dev/ttyUSB9: serial port /dev/ttyUSB9: No such file or directory; \
                   retrying every 1 s";
        r.bus.send_replace(Some(why.to_owned()));
        let said = |c: &mut Component, t: Instant| {
            c.poll(t);
            let (_, _, texts) = answers(c);
            texts
                .iter()
                .any(|x| x.contains("/dev/ttyUSB9: No such file or directory"))
        };
        assert!(said(&mut c, t0), "at once");
        assert!(!said(&mut c, t0 + Duration::from_secs(1)), "rate-limited");
        assert!(said(&mut c, t0 + Duration::from_secs(5)), "again after 5 s");
        // a command meanwhile is refused because the arm cannot be reached, not "starting"
        c.handle(
            0,
            Inbound::Message(
                gcs(),
                MavMessage::COMMAND_LONG(d::COMMAND_LONG_DATA {
                    target_system: 1,
                    target_component: 25,
                    command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                    param1: 1.0,
                    ..Default::default()
                }),
            ),
            t0 + Duration::from_secs(6),
        );
        let (acks, _, texts) = answers(&mut c);
        assert_eq!(acks, vec![MavResult::MAV_RESULT_TEMPORARILY_REJECTED]);
        assert!(
            texts.iter().any(
                |x| x.contains("ARM_DISARM: the arm is not reachable") && x.contains("ttyUSB9")
            ),
            "{texts:?}"
        );
        // once open, no more
        r.bus.send_replace(None);
        assert!(!said(&mut c, t0 + Duration::from_secs(20)));
    }
}
