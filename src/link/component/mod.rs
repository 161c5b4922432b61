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
//!
//! The component is a translator: MAVLink in, [`Intent`]s out, the runtime's news back as
//! MAVLink. Its parts, one job each:
//!
//! - `channels`: the queues and snapshots shared with the runtime;
//! - `streams`: HEARTBEAT, the telemetry streams and their intervals, STATUSTEXT;
//! - `inbound`: each message to its handler, the allow-list, the autopilot's intake;
//! - `commands`: a table from MAV_CMD to one small decoder into an [`Intent`];
//! - `setpoints`: streamed setpoints and the joystick, to intents without an acknowledgement;
//! - `actions`: the autopilot's servo outputs and DO_SET_ACTUATOR as arm actions;
//! - `parameters`: the parameter protocol and PREFLIGHT_STORAGE;
//! - `acks`: COMMAND_ACK, refusals and the progress of long commands;
//! - `guard`: whether a request may be done in the arm's state, and by whom (the owner);
//! - `names`: the dialect's names for the arm's states, modes and faults.

use std::collections::HashMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use mavlink::MavHeader;

use super::dialect::{self as d, MavMessage};
use super::endpoint::WarnEvery;
use super::frame;
use super::params::ParamStore;
use super::vehicle::ClockSync;
use crate::task::{OperatingState, OwnerPolicy, Ownership};
use crate::task::{OutputAction, OutputLevel};

mod acks;
mod actions;
mod channels;
mod commands;
mod guard;
mod inbound;
mod names;
mod parameters;
mod setpoints;
mod streams;

pub use channels::{channels, ComponentSide, RuntimeSide};
pub use parameters::param_refusal;
pub use setpoints::{
    force_intent, joint_setpoint_intent, setpoint_intent, stick, JOINT_SETPOINT_MAX_TIMEOUT_MS,
};

#[cfg(test)]
mod owner_tests;
#[cfg(test)]
mod semantics_tests;
#[cfg(test)]
mod tests;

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
    /// The pilot (MANUAL_CONTROL's sender) may always take control of the arm.
    pub pilot_takes_control: bool,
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
            pilot_takes_control: true,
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
    /// Commands and setpoints refused because another client has control of the arm.
    pub not_owner: u64,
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

/// How long a state a forwarded request leads to is assumed before the telemetry shows it.
const ASSUME_FOR: Duration = Duration::from_secs(1);

/// The component's state.
pub struct Component {
    cfg: ComponentConfig,
    side: ComponentSide,
    params: ParamStore,
    start: Instant,
    seq: u8,
    out: Vec<Outgoing>,
    next_heartbeat: Option<Instant>,
    streams: [streams::Stream; 5],
    pending: HashMap<u64, acks::Pending>,
    next_ticket: u64,
    text_tokens: f64,
    text_id: u16,
    text_refill: Option<Instant>,
    last_state: Option<(OperatingState, u32)>,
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
    assumed: Option<(OperatingState, OperatingState, Instant)>,
    /// The security refusals last reported in a STATUSTEXT, and when.
    security_reported: (u64, Option<Instant>),
    /// The last PARAM_SET that selected or rebuilt the law: its request's ticket, the
    /// parameter's index and its value before, put back if the runtime refuses the request.
    law_param: Option<(u64, usize, f32)>,
    /// The law in force last seen in the telemetry ([`Self::follow_law_in_force`]).
    law_seen: Option<crate::task::ControllerKind>,
    /// The STATUSTEXT that says the arm's bus cannot be opened, rate-limited.
    bus_warn: WarnEvery,
    /// Who has control of the arm.
    ownership: Ownership,
    pub counters: ComponentCounters,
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
        let pilot = cfg.pilot_takes_control;
        let mut c = Self {
            cfg,
            side,
            params,
            start: now,
            seq: 0,
            out: Vec::new(),
            next_heartbeat: None,
            streams: streams::telemetry_streams(),
            pending: HashMap::new(),
            next_ticket: 1,
            text_tokens: streams::TEXT_BURST,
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
            law_seen: None,
            bus_warn: WarnEvery::new(streams::BUS_WARN_EVERY),
            ownership: Ownership::new(OwnerPolicy {
                timeout: Duration::from_secs(3),
                pilot_takes_over: pilot,
            }),
            counters: ComponentCounters::default(),
        };
        for w in &warnings {
            log::warn!("{w}");
            c.text(d::MavSeverity::MAV_SEVERITY_WARNING, w, Dest::All, now);
        }
        (c, warnings)
    }

    /// Who has control of the arm.
    pub fn owner(&self) -> Option<crate::task::Client> {
        self.ownership.owner()
    }

    pub fn params(&self) -> &ParamStore {
        &self.params
    }

    /// The arm's state for judging a request: the runtime's, or the one a request just
    /// forwarded leads to while the runtime has not published it yet.
    fn state(&mut self, now: Instant) -> OperatingState {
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

    /// Send what is due at `now`.
    pub fn poll(&mut self, now: Instant) {
        self.warn_bus(now);
        self.heartbeat_if_due(now);
        self.ask_autopilot(now);
        self.take_reports(now);
        self.follow_law_in_force();
        self.expire_pending(now);
        self.teleop_watchdog(now);
        self.owner_watchdog(now);
        self.say_state_changes(now);
        self.security_summary(now);
        self.send_streams(now);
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

    /// A ticket for a request to the runtime.
    fn take_ticket(&mut self) -> u64 {
        let ticket = self.next_ticket;
        self.next_ticket += 1;
        ticket
    }
}
