//! The executive: what the operator asked ([`Intent`]s from the MAVLink component) turned
//! into the cycle's setpoint, cycle by cycle, with the state the component reports
//! (MANIPULATOR_STATE) and the runtime's failsafes.
//!
//! It owns the reference the law tracks: a joint posture `q_ref` and the tool pose it puts the
//! tool at (both given to the law, so joint-space and operational-space laws see the same
//! target), and a contact-force target when a contact task pushes. Each task moves that
//! reference:
//!
//! | task | reference |
//! |---|---|
//! | hold | where the arm was when it was asked to hold |
//! | move joints, stow, move the tool | a minimum-jerk joint path to the goal (a tool goal is solved by IK once, when it is accepted) |
//! | contact | the tool point moved along the direction at the approach speed (IK each cycle), on a leash of 20 mm to the measured tool, until contact: the force estimate above half the target (3 N at least) for 0.25 s, above twice that once the tool has slowed, or the tool held back at the end of its leash for 0.75 s (sensorless, a light touch reads as stiction); the estimate's tare is kept once the tool slows; then the force target along that direction with the tool held where it touched |
//! | teleoperation | the tool point moved by the pilot's velocity, on a leash to the measured tool |
//! | streamed setpoints | the tool point moved toward the latest streamed target at a capped speed |
//!
//! [`Executive::on_request`] puts a request through the state machine's guard
//! ([`StateMachine::ARM`], the one table of states and transitions, shared with the link),
//! then hands it to its task, which judges it (its limits, the law's abilities) and answers
//! with [`Report`]s; [`Executive::update`] runs once per cycle, never waits and allocates
//! nothing (a report's text is made only when something ends).
//!
//! Each task is a type in its own file with its start, its cycle (`advance`) and its end:
//! `path` (which `joint_move`, `tool_move` and `stow` start), `contact`, `stream`,
//! `joint_stream` and `teleop`. The failsafes (`failsafe`) are transitions of the state
//! table; `reference` moves the reference the tasks share; `publish` fills the telemetry.
//! A new task is a new file, a variant of the task enum and a row of the state table.

// Joint loops index several parallel fixed-size arrays at once.
#![allow(clippy::needless_range_loop)]

mod contact;
mod failsafe;
mod jaws;
mod joint_move;
mod joint_stream;
mod path;
mod publish;
mod reference;
mod stow;
mod stream;
mod teleop;
#[cfg(test)]
mod tests;
mod tool_move;

use nalgebra::{Isometry3, Vector3};

use crate::control::guard::GuardReading;
use crate::control::{
    ForceSetpoint, IkOptions, OrientationMode, Setpoint, SurfaceFrame, ToolSetpoint,
};
use crate::joints::{JointCommand, JointLimits, JointVec, MAX_JOINTS};
use crate::link::vehicle::VehicleMotion;
use crate::model::{Jacobian, Model, Workspace};
use crate::task::{
    refusal, ControllerKind, Event, ForceSource, Intent, OperatingState, Progress, Report, Request,
    StateMachine, Telemetry,
};
use contact::ContactTask;
use joint_stream::JointStream;
use path::JointPath;
use stream::Stream;
use teleop::Teleop;

pub use crate::task::fault_bits;
pub use crate::task::Transition;
pub use jaws::GripLossAction;

/// Every transition of the arm's state, requests and failsafes ([`StateMachine::ARM`]).
pub const TRANSITIONS: &[Transition] = StateMachine::ARM.rows;

/// The state table as a Markdown table (the README's).
pub fn transitions_markdown() -> String {
    StateMachine::ARM.markdown()
}

/// A joint target the arm's limits forbid.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum LimitError {
    #[error("joint {joint} target is not a number")]
    NotANumber { joint: usize },
    #[error("joint {joint} target {value:.3} rad is outside its limits [{min:.3}, {max:.3}]")]
    OutsideLimits {
        joint: usize,
        value: f64,
        min: f64,
        max: f64,
    },
}

/// What the executive needs to know of the arm and the site.
#[derive(Debug, Clone)]
pub struct ExecConfig {
    /// Model joint limits (model order).
    pub limits: [JointLimits; MAX_JOINTS],
    /// The jaws' travel (closed, open), m, when the arm has jaws on its bus.
    pub jaw_range_m: Option<(f64, f64)>,
    /// The jaws' grip and grasp detection, when the arm has jaws on its bus.
    pub grip: Option<crate::task::GripConfig>,
    /// The stow posture (model order), when configured.
    pub stow_q: Option<JointVec>,
    /// The arm's mount: base frame in the vehicle's FRD body frame.
    pub t_body_base: Isometry3<f64>,
    /// Contact-force limit, N (FORCE_MAX_N).
    pub force_max_n: f64,
    /// Fastest a joint path moves a joint, rad/s (its peak).
    pub joint_speed_rad_s: f64,
    /// Fastest the tool reference moves toward a streamed target, m/s.
    pub tool_speed_m_s: f64,
    /// Whether the tool's orientation is part of the task (six joints or more).
    pub orientation: bool,
    /// A task degrades to hold when more than this fraction of a second's deadlines were
    /// skipped (the cycle ran at less than (1 - this) of its rate).
    pub overrun_hold_fraction: f64,
    /// The arm's safe mode holds its joints (the devices' own position hold): the hold
    /// watchdog also watches the arm in standby. Not for a passive (limp) safe mode.
    pub safe_mode_holds: bool,
}

/// What the arm is doing: standing by, holding, or one of the tasks.
#[derive(Debug, Clone, Copy)]
enum Task {
    Standby,
    Hold,
    Path(JointPath),
    Contact(ContactTask),
    Teleop(Teleop),
    /// Streamed tool setpoints.
    Stream(Stream),
    /// Streamed joint setpoints.
    JointStream(JointStream),
}

/// A request as a task's start sees it: its ticket, the cycle's time and the vehicle's motion.
#[derive(Debug, Clone, Copy)]
struct Asked<'a> {
    ticket: u64,
    t_s: f64,
    vehicle: &'a VehicleMotion,
}

/// What the cycle reported, as the executive needs it.
#[derive(Debug, Clone, Copy)]
pub struct Observed<'a> {
    pub t_s: f64,
    /// Every model joint fresh this cycle.
    pub fresh: bool,
    /// Measured joint positions and velocities, model order.
    pub q: &'a JointVec,
    pub qd: &'a JointVec,
    pub current_a: &'a JointVec,
    /// Joint torques from the motor currents.
    pub torque_nm: &'a JointVec,
    /// The torques the cycle commanded (after the limiter); `None` when it wrote nothing.
    pub torque_setpoint_nm: Option<&'a JointVec>,
    /// What the limiter did to each joint ([`crate::control::limiter::flags`]).
    pub limit_flags: &'a [u8; crate::joints::MAX_JOINTS],
    /// The cycle's supervisor holds the arm for a fault: its MANIPULATOR_FAULT bits.
    pub cycle_fault: Option<u32>,
    /// The law's contact-force estimate (the environment's force on the tool, base frame).
    pub force_estimate_n: Option<Vector3<f64>>,
    /// The force guard's reading: what the force limit judges (the law's estimate without it).
    pub guard: Option<GuardReading>,
    pub force_source: Option<ForceSource>,
    pub period_s: f64,
    pub deadline_misses: u64,
    pub compute_s: f64,
    /// The jaw's reading this cycle, when the arm has jaws and they were read.
    pub jaw: Option<crate::task::JawReading>,
}

/// The executive's output for one cycle.
#[derive(Debug, Clone, Copy)]
pub struct Order {
    pub active: bool,
    pub setpoint: Setpoint,
    pub jaw: JointCommand,
    pub vehicle: VehicleMotion,
}

/// The operator's requests turned into setpoints; see the module's doc.
pub struct Executive {
    model: Model,
    ws: Workspace,
    jac: Jacobian,
    cfg: ExecConfig,
    n: usize,
    ik: IkOptions,
    task: Task,
    /// Latched by a protective stop until faults are cleared.
    stopped: bool,
    initialised: bool,
    q_ref: JointVec,
    qd_ref: JointVec,
    tool_ref: ToolSetpoint,
    force: Option<ForceSetpoint>,
    jaw: JointCommand,
    gripper: Option<crate::task::Gripper>,
    /// The ticket of a running "open, wait, close".
    jaw_ticket: Option<u64>,
    grasp_width_m: Option<f64>,
    /// A grasp was lost since the last one was made.
    grasp_lost: bool,
    grip_loss: jaws::GripLossAction,
    measured: JointVec,
    fault_bits: u32,
    last_fault: Option<u32>,
    /// The law in use and whether it estimates the contact force.
    law: ControllerKind,
    law_has_force: bool,
    law_request: Option<ControllerKind>,
    tare_request: bool,
    /// The force direction in the world (NED) when a force setpoint gave it there: moved into
    /// the base frame every cycle of a stream.
    force_ned: Option<Vector3<f64>>,
    enable_on_init: bool,
    teleop: bool,
    over_force: u32,
    /// The hold watchdog: since when the arm has been told to hold still (HOLD, or standby
    /// in a safe mode that holds), and since when it has been moving.
    still_since: Option<f64>,
    /// Since when a joint has been over the joint-speed failsafe's threshold.
    over_speed_since: Option<f64>,
    /// When the operator was last told a streamed target is out of reach.
    reach_warned_s: Option<f64>,
    /// Since when the force guard has been blind while enabled, and when that was last said.
    blind_since: Option<f64>,
    blind_said_s: Option<f64>,
    moving_since: Option<f64>,
    /// The tool's and the fastest joint's measured speeds, low-passed, m/s and rad/s.
    tool_speed: f64,
    joint_speed: f64,
    /// Deadline misses at the start of the current 1 s window, and its start.
    miss_window: (f64, u64, u64),
    last_t: f64,
    telemetry: Telemetry,
    /// The pilot states the base still ([`Executive::set_base_still`]).
    base_still: bool,
}

/// A streamed setpoint older than this ends its stream, s.
const STREAM_TIMEOUT_S: f64 = 0.5;
const VEHICLE_STALE_S: f64 = 0.5;
const VEHICLE_FADE_S: f64 = 1.0;

impl Executive {
    /// An executive for `model` with `law` in use; the arm starts in standby.
    pub fn new(model: Model, cfg: ExecConfig, law: ControllerKind) -> Self {
        let n = model.dof();
        let ws = model.workspace();
        Self {
            ik: IkOptions {
                orientation: if cfg.orientation {
                    OrientationMode::Full
                } else {
                    OrientationMode::Free
                },
                ..IkOptions::default()
            },
            model,
            ws,
            jac: Jacobian::zeros(),
            n,
            task: Task::Standby,
            stopped: false,
            initialised: false,
            q_ref: JointVec::zeros(n),
            qd_ref: JointVec::zeros(n),
            tool_ref: ToolSetpoint::at(Vector3::zeros(), None),
            force: None,
            jaw: JointCommand::None,
            gripper: jaws::gripper(&cfg),
            jaw_ticket: None,
            grasp_width_m: None,
            grasp_lost: false,
            grip_loss: jaws::GripLossAction::default(),
            measured: JointVec::zeros(n),
            fault_bits: 0,
            last_fault: None,
            law,
            law_has_force: law.has_force_estimate(),
            law_request: None,
            tare_request: false,
            force_ned: None,
            enable_on_init: false,
            teleop: false,
            over_force: 0,
            still_since: None,
            over_speed_since: None,
            reach_warned_s: None,
            blind_since: None,
            blind_said_s: None,
            moving_since: None,
            tool_speed: 0.0,
            joint_speed: 0.0,
            miss_window: (0.0, 0, 0),
            last_t: 0.0,
            telemetry: Telemetry::default(),
            base_still: false,
            cfg,
        }
    }

    /// The state as MANIPULATOR_STATE numbers it.
    pub fn state(&self) -> OperatingState {
        if !self.initialised {
            OperatingState::Init
        } else if self.stopped || self.last_fault.is_some() {
            OperatingState::Fault
        } else {
            match self.task {
                Task::Standby => OperatingState::Standby,
                Task::Hold => OperatingState::Hold,
                _ => OperatingState::Active,
            }
        }
    }

    /// The telemetry snapshot of the last cycle.
    pub fn telemetry(&self) -> &Telemetry {
        &self.telemetry
    }

    /// A law the operator selected, once (the runtime builds it and calls [`Self::law_changed`]).
    pub fn take_law_request(&mut self) -> Option<ControllerKind> {
        self.law_request.take()
    }

    /// The law in use is now `kind`: the reference is held where the arm is.
    pub fn law_changed(&mut self, kind: ControllerKind) {
        self.law = kind;
        self.law_has_force = kind.has_force_estimate();
        if matches!(self.task, Task::Hold) {
            self.hold_here();
        }
    }

    /// FORCE_MAX_N as the parameters now say.
    pub fn set_force_max_n(&mut self, f: f64) {
        self.cfg.force_max_n = f;
    }

    /// Whether the pilot states the base still (`runtime.base_still`, BASE_STILL).
    pub fn set_base_still(&mut self, still: bool) {
        self.base_still = still;
    }

    /// Enable and hold as soon as the arm is read (bench tests, `--hold-on-start`).
    pub fn enable_when_ready(&mut self) {
        self.enable_on_init = true;
    }

    /// A tare of the wrist sensor was asked, once.
    pub fn take_tare_request(&mut self) -> bool {
        std::mem::take(&mut self.tare_request)
    }

    /// Hold the reference at the measured posture (no force target).
    fn hold_here(&mut self) {
        self.q_ref = self.measured;
        self.qd_ref = JointVec::zeros(self.n);
        self.force = None;
        self.force_ned = None;
        if let Ok((p, r)) = self.tool_pose(&self.measured.clone()) {
            self.tool_ref = ToolSetpoint::at(p, self.rotation_of(&r));
        }
        self.task = Task::Hold;
    }

    /// End the current long task (if any) with `progress`.
    fn end_task(&mut self, progress: impl FnOnce() -> Progress, emit: &mut impl FnMut(Report)) {
        let ticket = match &self.task {
            Task::Path(p) if !p.quiet => Some(p.ticket),
            Task::Contact(c) => c.open_ticket(),
            _ => None,
        };
        if let Some(ticket) = ticket {
            emit(Report {
                ticket,
                progress: progress(),
            });
        }
    }

    /// A long task began: IN_PROGRESS, and what the operator should know of how it runs.
    fn started(ticket: u64, note: Option<String>, emit: &mut impl FnMut(Report)) {
        emit(Report {
            ticket,
            progress: Progress::InProgress(0),
        });
        if let Some(note) = note {
            log::info!("{note}");
            emit(Report {
                ticket,
                progress: Progress::Note(note),
            });
        }
    }

    /// News that belongs to no command (a STATUSTEXT at info severity).
    fn note(text: &str, emit: &mut impl FnMut(Report)) {
        log::info!("{text}");
        emit(Report {
            ticket: 0,
            progress: Progress::Note(text.into()),
        });
    }

    fn deny(ticket: u64, why: String, emit: &mut impl FnMut(Report)) {
        log::warn!("request refused: {why}");
        emit(Report {
            ticket,
            progress: Progress::Denied(why),
        });
    }

    /// Something the runtime saw moves the arm: the state table's row for it, logged.
    fn fired(&self, event: Event) {
        let state = self.state();
        match StateMachine::ARM.row(event, state) {
            Some(r) => log::debug!("{state}: {} -> {}", r.when, r.to),
            None => log::debug!("{state}: {event:?} (no row)"),
        }
    }

    /// Take one request at `t_s` (the cycle's time), reporting on it (and on a task it ends)
    /// through `emit`: the state machine's guard first, then the request's task.
    pub fn on_request(
        &mut self,
        req: Request,
        t_s: f64,
        vehicle: &VehicleMotion,
        emit: &mut impl FnMut(Report),
    ) {
        let ticket = req.ticket;
        if let Some(why) = refusal(&req.intent, self.state()) {
            return Self::deny(ticket, why.to_string(), emit);
        }
        // backing off from a force above the limit: a stream that goes on is not taken up
        // until the back-off is done (the arm then holds, and the stream starts again)
        let backing_off = matches!(self.task, Task::Path(ref p) if p.quiet);
        if backing_off
            && matches!(
                req.intent,
                Intent::ToolSetpoint { .. }
                    | Intent::JointSetpoint { .. }
                    | Intent::ForceSetpoint { .. }
                    | Intent::TeleopVelocity { .. }
            )
        {
            return;
        }
        let asked = Asked {
            ticket,
            t_s,
            vehicle,
        };
        let intent = &req.intent;
        match *intent {
            Intent::Enable(on) => self.enable(on, emit),
            Intent::Hold => {
                self.end_task(|| Progress::Failed("stopped by a hold".into()), emit);
                self.teleop = false;
                self.hold_here();
            }
            Intent::ProtectiveStop => {
                self.end_task(|| Progress::Failed("protective stop".into()), emit);
                log::warn!("protective stop: the arm to its safe mode until faults are cleared");
                self.stopped = true;
                self.teleop = false;
                self.task = Task::Standby;
            }
            Intent::ClearFaults => self.clear_faults(ticket, emit),
            Intent::Jaws(action) => jaws::start(self, ticket, action, emit),
            Intent::MoveJoints {
                positions,
                duration_s,
            } => joint_move::start(self, &asked, positions, duration_s, emit),
            Intent::Stow { duration_s } => stow::start(self, &asked, duration_s, emit),
            Intent::MoveTool {
                frame,
                position_m,
                rpy_rad,
                duration_s,
            } => tool_move::start(self, &asked, frame, position_m, rpy_rad, duration_s, emit),
            Intent::Contact {
                direction,
                force_n,
                approach_speed_m_s,
                max_travel_m,
            } => ContactTask::start(
                self,
                &asked,
                direction,
                force_n,
                approach_speed_m_s,
                max_travel_m,
                emit,
            ),
            Intent::Tare => self.tare_request = true,
            Intent::SelectController(kind) => self.law_request = Some(kind),
            Intent::SetMode { mode, .. } => {
                Self::deny(
                    ticket,
                    format!(
                        "mode {mode} is set by the task (joint moves, tool moves, contact); \
                         select the law with SELECT_CONTROLLER"
                    ),
                    emit,
                );
            }
            Intent::Teleop(on) => Teleop::switch(self, &asked, on, emit),
            Intent::TeleopVelocity { v_vehicle_m_s } => {
                Teleop::velocity(self, &asked, v_vehicle_m_s)
            }
            Intent::ToolSetpoint { .. } => Stream::setpoint(self, &asked, intent, emit),
            Intent::JointSetpoint {
                positions,
                velocities,
                timeout_s,
            } => JointStream::setpoint(self, &asked, positions, velocities, timeout_s, emit),
            Intent::ForceSetpoint {
                frame,
                force_n,
                max_force_n,
                ..
            } => Stream::force(self, &asked, frame, force_n, max_force_n, emit),
        }
    }

    /// Enable: hold where the arm is (from standby); disable: standby.
    fn enable(&mut self, on: bool, emit: &mut impl FnMut(Report)) {
        if on {
            if matches!(self.task, Task::Standby) {
                self.hold_here();
            }
        } else {
            self.end_task(|| Progress::Failed("disabled".into()), emit);
            self.task = Task::Standby;
            self.teleop = false;
        }
    }

    /// Clear what is latched, denied while the cause of a cycle fault remains.
    fn clear_faults(&mut self, ticket: u64, emit: &mut impl FnMut(Report)) {
        if let Some(bits) = self.last_fault {
            let why = if bits & fault_bits::DEVICE != 0 {
                "a device still reports a fault"
            } else {
                "the arm's bus is still stale or lost"
            };
            return Self::deny(ticket, format!("cannot clear: {why}"), emit);
        }
        // what is latched is cleared; with nothing latched nothing changes (the task
        // in progress goes on), and after a protective stop the arm stays in standby
        if self.stopped {
            self.stopped = false;
            self.task = Task::Standby;
        }
        self.fault_bits &= !fault_bits::LATCHED;
        emit(Report {
            ticket,
            progress: Progress::Done,
        });
    }

    pub fn update(
        &mut self,
        obs: &Observed<'_>,
        vehicle: &VehicleMotion,
        vehicle_age_s: Option<f64>,
        order: &mut Order,
        emit: &mut impl FnMut(Report),
    ) {
        let t_s = obs.t_s;
        let dt = (t_s - self.last_t).clamp(0.0, 0.1);
        self.last_t = t_s;
        if obs.fresh {
            self.measured = *obs.q;
            if !self.initialised {
                self.fired(Event::Ready);
                self.initialised = true;
                self.q_ref = self.measured;
                if self.enable_on_init && !self.stopped {
                    self.hold_here();
                }
            }
        }
        self.bus_failsafe(obs, emit);
        self.force_failsafe(obs, emit);
        self.deadline_failsafe(obs, emit);
        self.hold_watchdog(obs, emit);
        self.speed_failsafe(obs, emit);
        self.blind_watch(obs, emit);
        jaws::advance(self, obs, emit);
        let q_before = self.q_ref;
        self.advance(obs, vehicle, dt, emit);
        self.limit_reference_speed(&q_before, dt);
        // the vehicle's motion: the compensation fades out when it goes stale
        let mut vm = *vehicle;
        match vehicle_age_s {
            Some(age) if age > VEHICLE_STALE_S => {
                let k = (1.0 - (age - VEHICLE_STALE_S) / VEHICLE_FADE_S).clamp(0.0, 1.0);
                vm.omega_body *= k;
                vm.specific_force_body = None;
                vm.velocity_ned = None;
                self.fault_bits |= fault_bits::VEHICLE_MOTION_STALE;
            }
            _ => self.fault_bits &= !fault_bits::VEHICLE_MOTION_STALE,
        }
        order.vehicle = vm;
        order.active = !self.stopped && !matches!(self.task, Task::Standby);
        order.jaw = self.jaw;
        order.setpoint = Setpoint {
            q: self.q_ref,
            qd: self.qd_ref,
            tool: Some(self.tool_ref),
            force: self.force.map(|f| ForceSetpoint {
                surface: self.contact_surface(&vm),
                ..f
            }),
            contact_expected: matches!(self.task, Task::Contact(c) if c.contact_expected()),
        };
        self.publish(obs, &vm);
    }

    /// One cycle of the task.
    fn advance(
        &mut self,
        obs: &Observed<'_>,
        vehicle: &VehicleMotion,
        dt: f64,
        emit: &mut impl FnMut(Report),
    ) {
        let t_s = obs.t_s;
        match self.task {
            Task::Standby => {
                self.q_ref = self.measured;
                self.qd_ref = JointVec::zeros(self.n);
                if let Ok((p, r)) = self.tool_pose(&self.measured.clone()) {
                    self.tool_ref = ToolSetpoint::at(p, self.rotation_of(&r));
                }
            }
            Task::Hold => {
                self.qd_ref = JointVec::zeros(self.n);
                self.tool_ref.velocity_m_s = Vector3::zeros();
            }
            Task::Path(path) => path.advance(self, t_s, dt, emit),
            Task::Contact(mut c) => {
                c.advance(self, obs, vehicle, dt, emit);
                // (unless the task ended on the way)
                if let Task::Contact(_) = self.task {
                    self.task = Task::Contact(c);
                }
            }
            Task::Teleop(t) => t.advance(self, t_s, dt),
            Task::JointStream(js) => js.advance(self, t_s, dt, emit),
            Task::Stream(mut st) => {
                st.advance(self, t_s, vehicle, dt, emit);
                if let Task::Stream(_) = self.task {
                    self.task = Task::Stream(st);
                }
            }
        }
    }

    /// What the surface the law pushes on is fixed to: the base when the pilot states it still;
    /// else, as far as the task tells, the earth for
    /// a target held in the world (a world-frame stream, a contact task begun with the
    /// vehicle's position known) while the vehicle's velocity is known (`vm` after the
    /// staleness fade), else unknown. A target in the vehicle frame says nothing of the surface
    /// (a structure the vehicle holds station by, or something on the vehicle).
    fn contact_surface(&self, vm: &VehicleMotion) -> SurfaceFrame {
        // a still base (the pilot's statement): whatever is pushed on is fixed to it
        if self.base_still {
            return SurfaceFrame::Base;
        }
        let world = match &self.task {
            Task::Stream(s) => s.world,
            Task::Contact(c) => c.t_ned_base0.is_some(),
            _ => false,
        };
        if world && vm.velocity_ned.is_some() {
            SurfaceFrame::Earth
        } else {
            SurfaceFrame::Unknown
        }
    }
}
