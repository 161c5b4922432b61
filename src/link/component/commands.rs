//! Commands (COMMAND_LONG, COMMAND_INT) to intents, table-driven: [`COMMANDS`] maps each
//! MAV_CMD we take to its name and one small decoder from its params to what it asks (an
//! [`Intent`] for the runtime, or a query the component answers itself). The decoded request
//! is then judged in the arm's state, forwarded, and acknowledged (IN_PROGRESS for a long
//! one, its outcome later from the runtime's reports).
//!
//! Adding a command: one decoder below and one row in [`COMMANDS`].

use std::borrow::Cow;
use std::time::Instant;

use nalgebra::Vector3;
use tokio::sync::mpsc;

use super::acks::Pending;
use super::{Component, Dest, OutputAction};
use crate::link::dialect::{self as d, MavCmd, MavResult};
use crate::task::{Client, ControllerKind, Intent, JawAction, OperatingState, Request, ToolFrame};

/// A command as the component sees it, from COMMAND_LONG or COMMAND_INT.
#[derive(Debug, Clone, Copy)]
pub(super) struct Cmd {
    command: MavCmd,
    p: [f32; 7],
}

impl Cmd {
    pub(super) fn from_long(c: &d::COMMAND_LONG_DATA) -> Self {
        Self {
            command: c.command,
            p: [
                c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7,
            ],
        }
    }

    /// Spatial commands carry x, y as integers (1e-4 m here, as for local frames scaled by
    /// 1e4) and z as a float.
    pub(super) fn from_int(c: &d::COMMAND_INT_DATA) -> Self {
        Self {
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
        }
    }
}

/// What a decoder makes of a command's params.
enum Decoded {
    /// One request for the runtime.
    Intent(Intent),
    /// DO_SET_ACTUATOR: the first action triggered is the command's request, the others go
    /// as actions of their own (param index, action, request).
    Actions(Intent, Vec<(usize, OutputAction, Intent)>),
    /// A query or a store the component answers itself.
    Local(Local),
}

#[derive(Debug, Clone, Copy)]
enum Local {
    SetMessageInterval,
    RequestMessage,
    Storage,
    /// MANIPULATOR_COMMAND_CONTROL: take (true) or release control of the arm.
    Control(bool),
}

/// Why a command's params are refused (answered DENIED, the reason in STATUSTEXT).
type Refusal = Cow<'static, str>;

/// A command's params to what it asks; the component for what it may read (parameters,
/// configuration).
type Decoder = fn(&Component, &[f32; 7]) -> Result<Decoded, Refusal>;

/// One command we take.
struct Row {
    command: MavCmd,
    /// Its name in refusals (the dialect's name for our MAV_CMD_USER_n and _WAYPOINT_USER_n).
    name: &'static str,
    decode: Decoder,
}

/// Every command we take; any other is answered UNSUPPORTED.
const COMMANDS: &[Row] = {
    use MavCmd as C;
    const fn row(command: MavCmd, name: &'static str, decode: Decoder) -> Row {
        Row {
            command,
            name,
            decode,
        }
    }
    &[
        row(C::MAV_CMD_COMPONENT_ARM_DISARM, "ARM_DISARM", enable),
        row(C::MAV_CMD_DO_GRIPPER, "GRIPPER", gripper),
        row(C::MAV_CMD_DO_SET_ACTUATOR, "DO_SET_ACTUATOR", set_actuator),
        row(
            C::MAV_CMD_SET_MESSAGE_INTERVAL,
            "SET_MESSAGE_INTERVAL",
            |_, _| Ok(Decoded::Local(Local::SetMessageInterval)),
        ),
        row(C::MAV_CMD_REQUEST_MESSAGE, "REQUEST_MESSAGE", |_, _| {
            Ok(Decoded::Local(Local::RequestMessage))
        }),
        row(C::MAV_CMD_PREFLIGHT_STORAGE, "PREFLIGHT_STORAGE", |_, _| {
            Ok(Decoded::Local(Local::Storage))
        }),
        row(C::MAV_CMD_USER_1, "SET_MODE", set_mode),
        row(C::MAV_CMD_USER_2, "ENABLE", enable),
        row(C::MAV_CMD_USER_3, "CLEAR_FAULTS", |_, _| {
            Ok(Decoded::Intent(Intent::ClearFaults))
        }),
        row(C::MAV_CMD_USER_4, "TARE", |_, _| {
            Ok(Decoded::Intent(Intent::Tare))
        }),
        row(C::MAV_CMD_USER_5, "SELECT_CONTROLLER", select_controller),
        row(C::MAV_CMD_WAYPOINT_USER_1, "MOVE_JOINTS", move_joints),
        row(C::MAV_CMD_WAYPOINT_USER_2, "HOLD", |_, _| {
            Ok(Decoded::Intent(Intent::Hold))
        }),
        row(C::MAV_CMD_WAYPOINT_USER_3, "STOW", stow),
        row(C::MAV_CMD_WAYPOINT_USER_4, "PROTECTIVE_STOP", |_, _| {
            Ok(Decoded::Intent(Intent::ProtectiveStop))
        }),
        row(C::MAV_CMD_WAYPOINT_USER_5, "TELEOP", teleop),
        row(C::MAV_CMD_SPATIAL_USER_1, "MOVE_TOOL", move_tool_base),
        row(
            C::MAV_CMD_SPATIAL_USER_2,
            "MOVE_TOOL_WORLD",
            move_tool_world,
        ),
        row(C::MAV_CMD_SPATIAL_USER_3, "CONTACT", contact),
        row(C::MAV_CMD_SPATIAL_USER_4, "CONTROL", |_, p| {
            Ok(Decoded::Local(Local::Control(switch(p)?)))
        }),
    ]
};

fn row_of(c: MavCmd) -> Option<&'static Row> {
    COMMANDS.iter().find(|r| r.command == c)
}

/// A command's name in refusals.
pub(super) fn command_name(c: MavCmd) -> &'static str {
    row_of(c).map_or("command", |r| r.name)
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

/// param1 as a switch: 1 on, 0 off.
fn switch(p: &[f32; 7]) -> Result<bool, Refusal> {
    if p[0] == 1.0 {
        Ok(true)
    } else if p[0] == 0.0 {
        Ok(false)
    } else {
        Err("param1 must be 0 or 1".into())
    }
}

fn enable(_: &Component, p: &[f32; 7]) -> Result<Decoded, Refusal> {
    Ok(Decoded::Intent(Intent::Enable(switch(p)?)))
}

fn teleop(_: &Component, p: &[f32; 7]) -> Result<Decoded, Refusal> {
    Ok(Decoded::Intent(Intent::Teleop(switch(p)?)))
}

/// MAV_CMD_DO_GRIPPER: param2 is GRIPPER_ACTIONS (0 release, 1 grab, 2 hold), or ours past
/// them: 3 toggle (release what is grabbed, else grab), 4 open, wait param3 s (0-60), grab.
fn gripper(_: &Component, p: &[f32; 7]) -> Result<Decoded, Refusal> {
    use d::GripperActions as G;
    const TOGGLE: f32 = 3.0;
    const OPEN_WAIT_CLOSE: f32 = 4.0;
    if p[1] == TOGGLE {
        return Ok(Decoded::Intent(Intent::Jaws(JawAction::Toggle)));
    }
    if p[1] == OPEN_WAIT_CLOSE {
        if !(p[2].is_finite() && (0.0..=60.0).contains(&p[2])) {
            return Err("param3 (the wait) must be 0-60 s".into());
        }
        let wait_ms = (p[2] * 1000.0).round() as u32;
        return Ok(Decoded::Intent(Intent::Jaws(JawAction::OpenWaitClose {
            wait_ms,
        })));
    }
    let action = [
        (G::GRIPPER_ACTION_RELEASE, JawAction::Open),
        (G::GRIPPER_ACTION_GRAB, JawAction::Close),
        (G::GRIPPER_ACTION_HOLD, JawAction::Hold),
    ]
    .into_iter()
    .find(|(g, _)| p[1] == *g as u32 as f32)
    .map(|(_, a)| a)
    .ok_or("param2 must be 0 (release), 1 (grab), 2 (hold), 3 (toggle) or 4 (open, wait param3 s, grab)")?;
    Ok(Decoded::Intent(Intent::Jaws(action)))
}

fn move_tool_base(_: &Component, p: &[f32; 7]) -> Result<Decoded, Refusal> {
    move_tool(p, ToolFrame::Base)
}

fn move_tool_world(_: &Component, p: &[f32; 7]) -> Result<Decoded, Refusal> {
    move_tool(p, ToolFrame::WorldNed)
}

fn move_tool(p: &[f32; 7], frame: ToolFrame) -> Result<Decoded, Refusal> {
    let duration_s = opt_duration(p[0])?;
    if !p[4..7].iter().copied().all(is_finite) {
        return Err("the position (param5-7) must be finite".into());
    }
    let rpy = [p[1], p[2], p[3]];
    let rpy_rad = if rpy.iter().all(|v| v.is_nan()) {
        None
    } else if rpy.iter().copied().all(is_finite) {
        Some(Vector3::new(rpy[0], rpy[1], rpy[2]).cast::<f64>())
    } else {
        return Err("roll, pitch, yaw must be all finite or all NaN".into());
    };
    Ok(Decoded::Intent(Intent::MoveTool {
        frame,
        position_m: Vector3::new(p[4], p[5], p[6]).cast::<f64>(),
        rpy_rad,
        duration_s,
    }))
}

fn move_joints(_: &Component, p: &[f32; 7]) -> Result<Decoded, Refusal> {
    let duration_s = opt_duration(p[0])?;
    let mut positions = [None; 6];
    for (k, v) in p[1..7].iter().enumerate() {
        if v.is_finite() {
            positions[k] = Some(f64::from(*v));
        } else if !v.is_nan() {
            return Err("joint positions must be finite (NaN = keep)".into());
        }
    }
    if positions.iter().all(Option::is_none) {
        return Err("no joint position given".into());
    }
    Ok(Decoded::Intent(Intent::MoveJoints {
        positions,
        duration_s,
    }))
}

fn contact(c: &Component, p: &[f32; 7]) -> Result<Decoded, Refusal> {
    let limit = c.params.get("FORCE_MAX_N");
    let dir = Vector3::new(p[4], p[5], p[6]).cast::<f64>();
    let n = dir.norm();
    if !(n.is_finite() && n > 1e-6) {
        return Err("the direction (param5-7) must be a non-zero vector".into());
    }
    if !(p[0].is_finite() && p[0] > 0.0 && p[0] <= limit) {
        return Err(format!("force must be in (0, {limit}] N (FORCE_MAX_N)").into());
    }
    if !(p[1].is_finite() && p[1] > 0.0) {
        return Err("the approach speed must be > 0 m/s".into());
    }
    if !(p[2].is_finite() && p[2] > 0.0) {
        return Err("the maximum travel must be > 0 m".into());
    }
    Ok(Decoded::Intent(Intent::Contact {
        direction: dir / n,
        force_n: f64::from(p[0]),
        approach_speed_m_s: f64::from(p[1]),
        max_travel_m: f64::from(p[2]),
    }))
}

fn stow(_: &Component, p: &[f32; 7]) -> Result<Decoded, Refusal> {
    let duration_s = opt_duration(p[0])?;
    Ok(Decoded::Intent(Intent::Stow { duration_s }))
}

fn set_mode(_: &Component, p: &[f32; 7]) -> Result<Decoded, Refusal> {
    if !(p[0].is_finite() && (0.0..=4.0).contains(&p[0]) && p[0].fract() == 0.0) {
        return Err("param1 must be a MANIPULATOR_MODE (0-4)".into());
    }
    Ok(Decoded::Intent(Intent::SetMode {
        mode: p[0] as u8,
        activate: p[1] == 1.0,
    }))
}

fn set_actuator(c: &Component, p: &[f32; 7]) -> Result<Decoded, Refusal> {
    if p[6] != 0.0 {
        return Err("param7: only actuator set 0 is ours".into());
    }
    let mut triggered = c.actuator_intents(&p[..6]).into_iter();
    let Some((_, _, first)) = triggered.next() else {
        return Err(
            "no action: set mavlink.actuators for param1-6, and a value above 0.5 \
                    or below -0.5"
                .into(),
        );
    };
    Ok(Decoded::Actions(first, triggered.collect()))
}

fn select_controller(_: &Component, p: &[f32; 7]) -> Result<Decoded, Refusal> {
    match ControllerKind::from_number(p[0]) {
        Some(k) => Ok(Decoded::Intent(Intent::SelectController(k))),
        None => Err(
            "param1 must be a MANIPULATOR_CONTROLLER: 0 smc, 1 impedance, 2 ctpd, 3 jointpd".into(),
        ),
    }
}

/// Who asked, on which link, for which command: where its answers go.
#[derive(Debug, Clone, Copy)]
struct Asker {
    link: usize,
    requester: (u8, u8),
    command: MavCmd,
}

impl Component {
    pub(super) fn on_command(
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
        let asker = Asker {
            link,
            requester,
            command,
        };
        if !self.allowed(requester.0) {
            self.counters.not_allowed += 1;
            let why = Self::not_allowed_why(requester.0);
            return self.refuse_to(asker, MavResult::MAV_RESULT_DENIED, &why, now);
        }
        self.counters.commands += 1;
        let state = self.state(now);
        let Some(row) = row_of(command) else {
            self.counters.commands_unsupported += 1;
            self.ack(link, requester, command, MavResult::MAV_RESULT_UNSUPPORTED);
            return;
        };
        match (row.decode)(self, &cmd.p) {
            Err(why) => self.refuse_to(asker, MavResult::MAV_RESULT_DENIED, &why, now),
            Ok(Decoded::Local(Local::SetMessageInterval)) => {
                self.on_set_interval(link, requester, cmd.p, now)
            }
            Ok(Decoded::Local(Local::RequestMessage)) => self.on_request_message(asker, cmd.p, now),
            Ok(Decoded::Local(Local::Storage)) => {
                self.on_storage(link, requester, cmd.p, state, now)
            }
            Ok(Decoded::Local(Local::Control(take))) => {
                match self.on_control(Client::mavlink(requester), take, now) {
                    Ok(()) => self.ack(link, requester, command, MavResult::MAV_RESULT_ACCEPTED),
                    Err(why) => self.refuse_to(asker, Self::NOT_OWNER, &why, now),
                }
            }
            Ok(Decoded::Intent(intent)) => self.forward(asker, cmd.p, intent, state, now),
            Ok(Decoded::Actions(first, others)) => {
                if let Some(why) = self.why_not_owner(Client::mavlink(requester), &first) {
                    return self.refuse_to(asker, Self::NOT_OWNER, &why, now);
                }
                // the others go as actions of their own (their refusals in STATUSTEXT)
                for (k, action, intent) in others {
                    let what = format!("DO_SET_ACTUATOR param{} ({})", k + 1, action.as_str());
                    self.submit_action(&what, Some(Client::mavlink(requester)), intent, now);
                }
                self.forward(asker, cmd.p, first, state, now);
            }
        }
    }

    fn refuse_to(&mut self, a: Asker, result: MavResult, why: &str, now: Instant) {
        self.refuse(a.link, a.requester, a.command, result, why, now);
    }

    /// MAV_CMD_REQUEST_MESSAGE: the message now, on the asker's link, if we send it.
    fn on_request_message(&mut self, a: Asker, p: [f32; 7], now: Instant) {
        let id = p[0];
        let m = (id.is_finite() && id >= 0.0)
            .then(|| self.stream_message(id as u32, now))
            .flatten();
        match m {
            Some(m) => {
                self.ack(
                    a.link,
                    a.requester,
                    a.command,
                    MavResult::MAV_RESULT_ACCEPTED,
                );
                self.send(Dest::Link(a.link), &m);
            }
            None => {
                self.counters.commands_unsupported += 1;
                self.ack(
                    a.link,
                    a.requester,
                    a.command,
                    MavResult::MAV_RESULT_UNSUPPORTED,
                );
            }
        }
    }

    /// A decoded command's request: judged by its sender (the owner, or anyone with nobody
    /// in control, who then takes it) and in `state`, sent to the runtime and acknowledged
    /// (IN_PROGRESS for a long one, followed by the runtime's reports).
    fn forward(
        &mut self,
        a: Asker,
        p: [f32; 7],
        intent: Intent,
        state: OperatingState,
        now: Instant,
    ) {
        let who = Client::mavlink(a.requester);
        if let Some(why) = self.why_not_owner(who, &intent) {
            return self.refuse_to(a, Self::NOT_OWNER, &why, now);
        }
        if let Some(why) = self.why_forbidden(&intent, state) {
            return self.refuse_to(a, MavResult::MAV_RESULT_TEMPORARILY_REJECTED, &why, now);
        }
        if let Err(why) = self.admit(who, &intent, now) {
            return self.refuse_to(a, Self::NOT_OWNER, &why, now);
        }
        let ticket = self.next_ticket;
        let long = intent.is_long();
        let assumed_next = match &intent {
            Intent::Enable(true) if state == OperatingState::Standby => Some(OperatingState::Hold),
            Intent::Enable(false) if state.enabled() => Some(OperatingState::Standby),
            Intent::ProtectiveStop => Some(OperatingState::Fault),
            _ => None,
        };
        match self.side.requests.try_send(Request {
            ticket,
            intent,
            received: None,
        }) {
            Ok(()) => {}
            Err(mpsc::error::TrySendError::Full(_)) => {
                let why = "the controller is busy (queue full)";
                return self.refuse_to(a, MavResult::MAV_RESULT_TEMPORARILY_REJECTED, why, now);
            }
            Err(mpsc::error::TrySendError::Closed(_)) => {
                let why = "the controller is not running";
                return self.refuse_to(a, MavResult::MAV_RESULT_FAILED, why, now);
            }
        }
        self.next_ticket += 1;
        // the state this request puts the arm in, for the commands that follow it before the
        // runtime's telemetry says so (a script that enables and at once sends a move)
        self.assumed = match (&assumed_next, self.side.telemetry.borrow().state) {
            (Some(s), now_state) if *s != now_state => Some((*s, now_state, now)),
            _ => self.assumed,
        };
        self.teleop_after(a.command, p, now);
        if long {
            self.pending.insert(
                ticket,
                Pending {
                    command: a.command,
                    link: a.link,
                    requester: a.requester,
                    last_news: now,
                },
            );
            let in_progress = MavResult::MAV_RESULT_IN_PROGRESS;
            self.ack_progress(a.link, a.requester, a.command, in_progress, 0);
        } else {
            self.ack(
                a.link,
                a.requester,
                a.command,
                MavResult::MAV_RESULT_ACCEPTED,
            );
        }
    }

    /// Teleoperation after a command forwarded: TELEOP turns it on or off; a stop, a hold or
    /// a change of enable ends it.
    fn teleop_after(&mut self, command: MavCmd, p: [f32; 7], now: Instant) {
        use MavCmd as C;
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
    }
}
