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
//! [`Executive::on_request`] judges a request (its limits, the law's abilities) and answers
//! with [`Report`]s; [`Executive::update`] runs once per cycle, never waits and allocates
//! nothing (a report's text is made only when something ends).
//!
//! # The state machine
//!
//! [`TRANSITIONS`] is the one table of which request or failsafe moves the arm from which
//! state to which; the README's table is generated from it (`mavarm states --markdown`).

// Joint loops index several parallel fixed-size arrays at once.
#![allow(clippy::needless_range_loop)]

use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3, Vector6};

use crate::control::dls::dls_factor;
use crate::control::guard::GuardReading;
use crate::control::limiter::flags as limit_flags;
use crate::control::{
    ik_dls, min_jerk, min_jerk_rate, ForceSetpoint, IkOptions, OrientationMode, Setpoint,
    SurfaceFrame, ToolSetpoint,
};
use crate::joints::{JointCommand, JointLimits, JointVec, MAX_JOINTS};
use crate::link::intent::{ControllerKind, Intent, Progress, Report, Request, ToolFrame};
use crate::link::telemetry::{ArmState, Telemetry, WrenchSource};
use crate::link::vehicle::VehicleMotion;
use crate::model::{Jacobian, Model, ModelError, Workspace};

/// MANIPULATOR_FAULT bits the executive sets.
pub mod fault_bits {
    pub const BUS_TIMEOUT: u32 = 1;
    pub const DEVICE: u32 = 2;
    pub const DEADLINE: u32 = 4;
    pub const FORCE_LIMIT: u32 = 16;
    pub const VEHICLE_MOTION_STALE: u32 = 32;
    pub const SETPOINT_STALE: u32 = 64;
    pub const ESTOP: u32 = 256;
    /// The arm moved while it was told to hold still (the hold watchdog): safe mode.
    pub const HOLD_MOTION: u32 = 512;
    /// The bits that stay set until CLEAR_FAULTS.
    pub const LATCHED: u32 = ESTOP | FORCE_LIMIT | HOLD_MOTION;
}

/// MANIPULATOR_MODE values.
mod mode {
    pub const NONE: u8 = 0;
    pub const JOINT: u8 = 1;
    pub const TASK_POSITION: u8 = 2;
    pub const TASK_POSITION_FORCE: u8 = 3;
    pub const IMPEDANCE: u8 = 4;
}

/// One row of the state machine: in `from`, `on` leads to `to`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Transition {
    pub from: &'static str,
    pub on: &'static str,
    pub to: &'static str,
}

const fn t(from: &'static str, on: &'static str, to: &'static str) -> Transition {
    Transition { from, on, to }
}

/// Every transition of the arm's state (MANIPULATOR_STATE), requests and failsafes. A request
/// not listed for a state is refused (TEMPORARILY_REJECTED, with the reason).
pub const TRANSITIONS: &[Transition] = &[
    t("INIT", "the first fresh read of every joint", "STANDBY"),
    t("STANDBY", "enable (ARM_DISARM 1)", "HOLD"),
    t("HOLD, ACTIVE", "disable (ARM_DISARM 0)", "STANDBY"),
    t(
        "HOLD, ACTIVE",
        "move joints, move the tool, stow",
        "ACTIVE (moving), then HOLD at the goal",
    ),
    t(
        "HOLD, ACTIVE",
        "contact task",
        "ACTIVE (approach, then push), stays pushing until hold",
    ),
    t(
        "HOLD, ACTIVE",
        "teleoperation on; streamed tool or force setpoints",
        "ACTIVE",
    ),
    t("ACTIVE", "hold; teleoperation off", "HOLD where the arm is"),
    t(
        "ACTIVE",
        "a streamed setpoint older than 0.5 s (the stream ended: info, no fault)",
        "HOLD where the arm is",
    ),
    t(
        "ACTIVE (teleop)",
        "pilot input or ground-station heartbeat lost (TELEOP_TIMEOUT_S)",
        "HOLD",
    ),
    t(
        "HOLD, ACTIVE",
        "the force guard's contact force surely above FORCE_MAX_N",
        "ACTIVE (backing off: a contact task to where its approach began, else 20 mm off the surface), then HOLD",
    ),
    t(
        "HOLD",
        "the arm still moving 0.8 s after the hold began (hold watchdog: the tool over 4 mm/s or a joint over 0.05 rad/s, over 0.1 s)",
        "STANDBY (safe mode), HOLD_MOTION latched",
    ),
    t(
        "HOLD, ACTIVE",
        "deadline misses above supervisor.overrun_hold_fraction (0.5) of 1 s of cycles",
        "HOLD",
    ),
    t(
        "any",
        "vehicle motion older than 0.5 s",
        "same state, the compensation fades out over 1 s",
    ),
    t(
        "any",
        "protective stop",
        "FAULT (latched; outputs in the safe mode)",
    ),
    t(
        "STANDBY, HOLD, ACTIVE",
        "arm bus stale or lost, a device fault flag",
        "FAULT (safe mode)",
    ),
    t(
        "FAULT (bus)",
        "the bus fresh again",
        "HOLD where the arm is if it was enabled, else STANDBY",
    ),
    t("FAULT", "clear faults, the cause gone", "STANDBY"),
    t(
        "STANDBY, HOLD, ACTIVE",
        "clear faults",
        "same state, the latched flags cleared (the task goes on)",
    ),
    t(
        "STANDBY, HOLD",
        "select controller",
        "same state, the new law from the next cycle",
    ),
    t(
        "any",
        "SIGINT / SIGTERM",
        "the safe mode, the recorder flushed, exit 0",
    ),
];

/// The state table as a Markdown table (the README's).
pub fn transitions_markdown() -> String {
    let mut s = String::from("| from | on | to |\n|---|---|---|\n");
    for r in TRANSITIONS {
        s.push_str(&format!("| {} | {} | {} |\n", r.from, r.on, r.to));
    }
    s
}

/// What the executive needs to know of the arm and the site.
#[derive(Debug, Clone)]
pub struct ExecConfig {
    /// Model joint limits (model order).
    pub limits: [JointLimits; MAX_JOINTS],
    /// The jaws' travel (closed, open), m, when the arm has jaws on its bus.
    pub jaw_range_m: Option<(f64, f64)>,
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

/// A joint path of the executive.
#[derive(Debug, Clone, Copy)]
struct JointPath {
    ticket: u64,
    t0: f64,
    duration: f64,
    q0: JointVec,
    q1: JointVec,
    /// Settled once past the end and within this, rad.
    tolerance: f64,
    /// After a contact's back-off: no report when done.
    quiet: bool,
    /// A tool move's goal (base frame): done when the tool is there, whatever the joints.
    tool_goal: Option<(Vector3<f64>, Matrix3<f64>)>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum ContactPhase {
    Approach,
    /// Pushing since `since`; force within tolerance since `settled`.
    Push {
        since: f64,
        settled: Option<f64>,
        reported: bool,
    },
}

#[derive(Debug, Clone, Copy)]
struct ContactTask {
    ticket: u64,
    direction: Vector3<f64>,
    force_n: f64,
    speed: f64,
    max_travel: f64,
    p0: Vector3<f64>,
    rotation: Option<UnitQuaternion<f64>>,
    t0: f64,
    /// Where the approach began (the back-off goes there).
    q_start: JointVec,
    phase: ContactPhase,
    /// Since when the force has been above the contact threshold.
    over_since: Option<f64>,
    /// Since when the tool has been held back at the end of its leash.
    stalled_since: Option<f64>,
    /// The tool's last distance along the direction, m, and its speed along it (low-passed
    /// over APPROACH_SPEED_FILTER_S), m/s.
    along_last: Option<f64>,
    speed_along: f64,
    /// The tool has moved at half the approach speed at least.
    was_moving: bool,
    /// How far the reference has moved along the direction, m.
    travel: f64,
    /// The base frame in the local NED frame when the task began, if the vehicle's position
    /// was known: the task then stays put in the world while the vehicle moves (positions
    /// and directions are kept in that start frame and moved to the current base frame each
    /// cycle), else it is held in the base frame.
    t_ned_base0: Option<Isometry3<f64>>,
    /// Where the tool touched, in the start frame.
    p_hold: Vector3<f64>,
    /// In the approach, the tool has slowed under half the approach speed after moving at
    /// it, or is at the end of its leash, or the push is above the contact threshold: the law
    /// then keeps the force estimate's tare
    /// (`Setpoint::contact_expected`). While the tool moves on, the tare tracks the estimate's
    /// offset as the pose changes (whatever the law's lag behind its reference); once
    /// something holds the tool back, a force that builds slowly there is not tared away,
    /// and the tool stays held back until it has moved on a leash past there (`held_from`):
    /// a tool that bounces on a surface as the vehicle rolls is held back all the while.
    held_back: bool,
    /// Where the tool was (along the direction, m) when it was first held back: it stays
    /// held back until it has moved on a leash past there.
    held_from: Option<f64>,
}

#[derive(Debug, Clone, Copy)]
enum Task {
    Standby,
    Hold,
    Path(JointPath),
    Contact(ContactTask),
    /// Teleoperation: the pilot's velocity (base frame) and when it came.
    Teleop {
        v_base: Vector3<f64>,
        stamp: f64,
    },
    /// Streamed tool setpoints.
    Stream(Stream),
    /// Streamed joint setpoints.
    JointStream(JointStream),
}

/// The last streamed joint setpoint and the joint reference walking to it (each joint at most
/// `joint_speed_rad_s`).
#[derive(Debug, Clone, Copy)]
struct JointStream {
    target: JointVec,
    velocity: JointVec,
    timeout_s: f64,
    stamp: f64,
}

/// The last streamed tool setpoint, kept in its frame: the arm's base, or the world of
/// LOCAL_POSITION_NED (`world`), where the target stays put while the vehicle moves and is
/// moved into the base frame every cycle. The reference walks to the target (extrapolated
/// with the velocity feed-forward) at the capped tool speed, in the same frame, so that the
/// cap limits the operator's motion, not the vehicle-motion compensation. The law is given the
/// walk's own velocity (the stream's, or the capped walk's), plus for a world target what the
/// vehicle's rates and velocity do to it, and the joints' reference velocity solved from that:
/// never the reference's change over a cycle, which jumps whenever a setpoint arrives early or
/// late.
#[derive(Debug, Clone, Copy)]
struct Stream {
    world: bool,
    target: Vector3<f64>,
    rotation: Option<UnitQuaternion<f64>>,
    velocity: Vector3<f64>,
    reference: Vector3<f64>,
    stamp: f64,
    /// The target was found out of reach (said once per stream).
    out_of_reach: bool,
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
    pub force_source: Option<WrenchSource>,
    pub period_s: f64,
    pub deadline_misses: u64,
    pub compute_s: f64,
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
    moving_since: Option<f64>,
    /// The tool's and the fastest joint's measured speeds, low-passed, m/s and rad/s.
    tool_speed: f64,
    joint_speed: f64,
    /// Deadline misses at the start of the current 1 s window, and its start.
    miss_window: (f64, u64, u64),
    last_t: f64,
    telemetry: Telemetry,
}

const STREAM_TIMEOUT_S: f64 = 0.5;
/// How long the force estimate must stay above the contact threshold to count as contact.
const CONTACT_CONFIRM_S: f64 = 0.25;
/// How long a contact task's tool must stay held back at the end of its leash to count as
/// touching, s.
const CONTACT_STALL_S: f64 = 0.75;
/// The low-pass on the approaching tool's measured speed, s.
const APPROACH_SPEED_FILTER_S: f64 = 0.05;
/// A move is done when the tool is this close to its goal (and every joint within 0.05 rad).
const TOOL_TOLERANCE_M: f64 = 0.02;
const TOOL_TOLERANCE_RAD: f64 = 0.1;
const TELEOP_LEASH_M: f64 = 0.05;
/// How far a contact task's approach reference may run ahead of the tool, m.
const APPROACH_LEASH_M: f64 = 0.02;
const VEHICLE_STALE_S: f64 = 0.5;
/// How far a force above the limit backs the tool off the surface, m (a task with no start
/// to go back to).
const BACK_OFF_M: f64 = 0.02;
/// The hold watchdog: once the arm has held for HOLD_SETTLE_S, the tool faster than
/// HOLD_TOOL_SPEED_M_S or a joint faster than HOLD_JOINT_SPEED_RAD_S, both low-passed over
/// HOLD_SPEED_FILTER_S (a joint's stick-slip, a fraction of a millimetre in a few
/// milliseconds, is no motion), for HOLD_MOVING_S is a fault. The settling time is inside the
/// second in which a hold must come to rest.
const HOLD_SETTLE_S: f64 = 0.8;
const HOLD_TOOL_SPEED_M_S: f64 = 0.004;
const HOLD_JOINT_SPEED_RAD_S: f64 = 0.05;
const HOLD_SPEED_FILTER_S: f64 = 0.1;
const HOLD_MOVING_S: f64 = 0.02;
/// How far a streamed reference may run ahead of the measured tool, m.
const STREAM_LEASH_M: f64 = 0.05;
/// A streamed target farther than this from where the IK gets the tool is out of reach, m.
const REACH_TOLERANCE_M: f64 = 0.01;
const VEHICLE_FADE_S: f64 = 1.0;

fn is_op_space(k: ControllerKind) -> bool {
    matches!(k, ControllerKind::Smc | ControllerKind::Impedance)
}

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
            measured: JointVec::zeros(n),
            fault_bits: 0,
            last_fault: None,
            law,
            law_has_force: is_op_space(law),
            law_request: None,
            tare_request: false,
            force_ned: None,
            enable_on_init: false,
            teleop: false,
            over_force: 0,
            still_since: None,
            moving_since: None,
            tool_speed: 0.0,
            joint_speed: 0.0,
            miss_window: (0.0, 0, 0),
            last_t: 0.0,
            telemetry: Telemetry::default(),
            cfg,
        }
    }

    /// The state as MANIPULATOR_STATE numbers it.
    pub fn state(&self) -> ArmState {
        if !self.initialised {
            ArmState::Init
        } else if self.stopped || self.last_fault.is_some() {
            ArmState::Fault
        } else {
            match self.task {
                Task::Standby => ArmState::Standby,
                Task::Hold => ArmState::Hold,
                _ => ArmState::Active,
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
        self.law_has_force = is_op_space(kind);
        if matches!(self.task, Task::Hold) {
            self.hold_here();
        }
    }

    /// FORCE_MAX_N as the parameters now say.
    pub fn set_force_max_n(&mut self, f: f64) {
        self.cfg.force_max_n = f;
    }

    /// Enable and hold as soon as the arm is read (bench tests, `--hold-on-start`).
    pub fn enable_when_ready(&mut self) {
        self.enable_on_init = true;
    }

    /// A tare of the wrist sensor was asked, once.
    pub fn take_tare_request(&mut self) -> bool {
        std::mem::take(&mut self.tare_request)
    }

    fn tool_pose(&mut self, q: &JointVec) -> Result<(Vector3<f64>, Matrix3<f64>), ModelError> {
        let p = self.model.forward_kinematics(q, &mut self.ws)?;
        Ok((p.translation, p.rotation))
    }

    fn rotation_of(&self, r: &Matrix3<f64>) -> Option<UnitQuaternion<f64>> {
        self.cfg.orientation.then(|| UnitQuaternion::from_matrix(r))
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
            Task::Contact(c) => match c.phase {
                ContactPhase::Push { reported: true, .. } => None,
                _ => Some(c.ticket),
            },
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

    fn check_limits(&self, q: &JointVec) -> Result<(), String> {
        for k in 0..self.n {
            let l = &self.cfg.limits[k];
            if !q[k].is_finite() {
                return Err(format!("joint {} target is not a number", k + 1));
            }
            if l.has_position_limits && (q[k] < l.min_position || q[k] > l.max_position) {
                return Err(format!(
                    "joint {} target {:.3} rad is outside its limits [{:.3}, {:.3}]",
                    k + 1,
                    q[k],
                    l.min_position,
                    l.max_position
                ));
            }
        }
        Ok(())
    }

    /// The fastest a joint path may move joint `k`, rad/s at its peak: the executive's joint
    /// speed, and within 90 % of the joint's own velocity limit.
    fn path_speed(&self, k: usize) -> f64 {
        let l = &self.cfg.limits[k];
        let own = if l.has_velocity_limits {
            0.9 * l.max_velocity
        } else {
            f64::INFINITY
        };
        self.cfg.joint_speed_rad_s.min(own).max(1e-3)
    }

    /// A joint path from the reference to `q1`, timed so that no joint's peak speed is above
    /// [`Self::path_speed`]: a duration asked for that is shorter is stretched to fit, and the
    /// note saying so is returned (to be told to the operator).
    fn start_path(
        &mut self,
        ticket: u64,
        t_s: f64,
        mut q1: JointVec,
        duration: Option<f64>,
    ) -> Option<String> {
        let q0 = self.q_ref;
        for k in 0..self.n {
            // a continuous joint the shortest way round
            q1[k] = self.cfg.limits[k].nearest_turn(q1[k], q0[k]);
        }
        // the min-jerk profile peaks at 1.875 x the mean speed
        let mut needed = 0.0f64;
        let mut slowest = 0;
        for k in 0..self.n {
            let t = 1.875 * (q1[k] - q0[k]).abs() / self.path_speed(k);
            if t > needed {
                needed = t;
                slowest = k;
            }
        }
        let needed = needed.max(0.2);
        let asked = duration.filter(|d| d.is_finite() && *d > 0.0);
        let note = asked.filter(|d| *d < needed).map(|d| {
            format!(
                "move: {d:.1} s asked, {needed:.1} s taken to keep joint {} within {:.2} rad/s",
                slowest + 1,
                self.path_speed(slowest)
            )
        });
        let duration = asked.map_or(needed, |d| d.max(needed));
        self.force = None;
        self.task = Task::Path(JointPath {
            ticket,
            t0: t_s,
            duration,
            q0,
            q1,
            tolerance: 0.05,
            quiet: false,
            tool_goal: None,
        });
        note
    }

    /// Take one request at `t_s` (the cycle's time), reporting on it (and on a task it ends)
    /// through `emit`.
    pub fn on_request(
        &mut self,
        req: Request,
        t_s: f64,
        vehicle: &VehicleMotion,
        emit: &mut impl FnMut(Report),
    ) {
        let ticket = req.ticket;
        let state = self.state();
        if let Some(why) = crate::link::component::forbidden(&req.intent, state) {
            return Self::deny(ticket, why, emit);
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
        match req.intent {
            Intent::Enable(on) => {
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
            Intent::ClearFaults => {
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
            Intent::Jaws { close } => match self.cfg.jaw_range_m {
                Some((closed, open)) => {
                    self.jaw = JointCommand::Position(if close { closed } else { open });
                }
                None => Self::deny(ticket, "this arm has no jaws on its bus".into(), emit),
            },
            Intent::MoveJoints {
                positions,
                duration_s,
            } => {
                let mut q1 = self.q_ref;
                for (k, p) in positions.iter().enumerate().take(self.n) {
                    if let Some(p) = p {
                        q1[k] = *p;
                    }
                }
                if let Err(why) = self.check_limits(&q1) {
                    return Self::deny(ticket, why, emit);
                }
                self.end_task(
                    || Progress::Failed("superseded by a joint move".into()),
                    emit,
                );
                self.teleop = false;
                let note = self.start_path(ticket, t_s, q1, duration_s);
                Self::started(ticket, note, emit);
            }
            Intent::Stow { duration_s } => {
                let Some(q1) = self.cfg.stow_q else {
                    return Self::deny(
                        ticket,
                        "no stow posture configured ([runtime] stow_rad)".into(),
                        emit,
                    );
                };
                self.end_task(|| Progress::Failed("superseded by stow".into()), emit);
                self.teleop = false;
                let note = self.start_path(ticket, t_s, q1, duration_s);
                Self::started(ticket, note, emit);
            }
            Intent::MoveTool {
                frame,
                position_m,
                rpy_rad,
                duration_s,
            } => {
                let (p_base, r_base) = match frame {
                    ToolFrame::Base => (
                        position_m,
                        rpy_rad.map(|r| {
                            *UnitQuaternion::from_euler_angles(r.x, r.y, r.z)
                                .to_rotation_matrix()
                                .matrix()
                        }),
                    ),
                    ToolFrame::WorldNed => {
                        let Some(t_ned_base) = ned_base(vehicle, &self.cfg.t_body_base) else {
                            return Self::deny(
                                ticket,
                                "a world-frame target needs LOCAL_POSITION_NED from the autopilot"
                                    .into(),
                                emit,
                            );
                        };
                        let inv = t_ned_base.inverse();
                        let p = inv.transform_point(&position_m.into()).coords;
                        let r = rpy_rad.map(|r| {
                            let q = inv.rotation * UnitQuaternion::from_euler_angles(r.x, r.y, r.z);
                            *q.to_rotation_matrix().matrix()
                        });
                        (p, r)
                    }
                };
                let (_, r_now) = match self.tool_pose(&self.q_ref.clone()) {
                    Ok(x) => x,
                    Err(e) => return Self::deny(ticket, format!("model: {e}"), emit),
                };
                let r_goal = r_base.unwrap_or(r_now);
                let sol = ik_dls(
                    &self.model,
                    &mut self.ws,
                    &self.q_ref,
                    &p_base,
                    Some(&r_goal),
                    &self.cfg.limits[..self.n],
                    &self.ik,
                );
                let sol = match sol {
                    Ok(s) if s.converged || s.position_error_m < 0.005 => s,
                    Ok(s) => {
                        return Self::deny(
                            ticket,
                            format!(
                                "out of reach: the closest the arm gets is {:.0} mm off",
                                s.position_error_m * 1e3
                            ),
                            emit,
                        )
                    }
                    Err(e) => return Self::deny(ticket, format!("model: {e}"), emit),
                };
                let q1 = JointVec::from_array(&sol.q, self.n);
                log::info!(
                    "move tool: to [{:.3}, {:.3}, {:.3}] m (base), {} IK iterations, {:.1} mm",
                    p_base.x,
                    p_base.y,
                    p_base.z,
                    sol.iterations,
                    sol.position_error_m * 1e3
                );
                self.end_task(
                    || Progress::Failed("superseded by a tool move".into()),
                    emit,
                );
                self.teleop = false;
                let note = self.start_path(ticket, t_s, q1, duration_s);
                if let Task::Path(p) = &mut self.task {
                    p.tool_goal = Some((p_base, r_goal));
                }
                Self::started(ticket, note, emit);
            }
            Intent::Contact {
                direction,
                force_n,
                approach_speed_m_s,
                max_travel_m,
            } => {
                if !self.law_has_force {
                    return Self::deny(
                        ticket,
                        format!(
                            "the {} law has no contact-force estimate: select smc or impedance",
                            self.law.as_str()
                        ),
                        emit,
                    );
                }
                if force_n > self.cfg.force_max_n {
                    return Self::deny(
                        ticket,
                        format!(
                            "{force_n:.1} N is above the force limit FORCE_MAX_N {:.1} N",
                            self.cfg.force_max_n
                        ),
                        emit,
                    );
                }
                let d = direction.try_normalize(1e-9).unwrap_or_else(Vector3::z);
                self.end_task(
                    || Progress::Failed("superseded by a contact task".into()),
                    emit,
                );
                self.teleop = false;
                let (p0, rotation) = (self.tool_ref.position_m, self.tool_ref.rotation);
                self.task = Task::Contact(ContactTask {
                    ticket,
                    direction: d,
                    force_n,
                    speed: approach_speed_m_s,
                    max_travel: max_travel_m,
                    p0,
                    rotation,
                    t0: t_s,
                    q_start: self.q_ref,
                    phase: ContactPhase::Approach,
                    over_since: None,
                    stalled_since: None,
                    along_last: None,
                    speed_along: 0.0,
                    was_moving: false,
                    travel: 0.0,
                    t_ned_base0: ned_base(vehicle, &self.cfg.t_body_base),
                    p_hold: p0,
                    held_back: false,
                    held_from: None,
                });
                emit(Report {
                    ticket,
                    progress: Progress::InProgress(0),
                });
            }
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
            Intent::Teleop(on) => {
                self.teleop = on;
                if on {
                    self.end_task(
                        || Progress::Failed("superseded by teleoperation".into()),
                        emit,
                    );
                    self.hold_here();
                    self.task = Task::Teleop {
                        v_base: Vector3::zeros(),
                        stamp: t_s,
                    };
                } else if matches!(self.task, Task::Teleop { .. }) {
                    self.hold_here();
                }
            }
            Intent::TeleopVelocity { v_vehicle_m_s } => {
                if let Task::Teleop { v_base, stamp } = &mut self.task {
                    *v_base = self.cfg.t_body_base.rotation.inverse() * v_vehicle_m_s;
                    *stamp = t_s;
                }
            }
            Intent::ToolSetpoint {
                frame,
                position_m,
                q_frame_tool,
                velocity_m_s,
                force_normal_n,
                ..
            } => {
                // base <- the setpoint's frame, now
                let t_bf =
                    match frame_to_base(frame, vehicle, &self.cfg.t_body_base, &self.tool_ref) {
                        Some(t) => t,
                        None => {
                            return Self::deny(
                                ticket,
                                format!("frame {frame}: unknown, or LOCAL_POSITION_NED missing"),
                                emit,
                            )
                        }
                    };
                // a world setpoint is kept in the world; the others in the base frame
                let world = frame == 2;
                let (t_sf, t_sb) = if world {
                    (Isometry3::identity(), t_bf.inverse())
                } else {
                    (t_bf, Isometry3::identity())
                };
                let prev = match self.task {
                    Task::Stream(st) if st.world == world => Some(st),
                    _ => None,
                };
                let here = t_sb
                    .transform_point(&self.tool_ref.position_m.into())
                    .coords;
                let target = position_m
                    .map(|p| t_sf.transform_point(&p.into()).coords)
                    .or(prev.map(|st| st.target))
                    .unwrap_or(here);
                // a new target out of reach is held at the closest point the arm reaches, and
                // the operator told once per stream
                let mut out_of_reach = prev.is_some_and(|st| st.out_of_reach);
                let moved = prev.is_none_or(|st| (st.target - target).norm() > 1e-3);
                let target = match moved
                    .then(|| self.reachable(&t_sb.inverse_transform_point(&target.into()).coords))
                    .flatten()
                {
                    Some((closest, off)) => {
                        if !out_of_reach {
                            out_of_reach = true;
                            let msg = format!(
                                "streamed target out of reach ({:.0} mm beyond): the tool held \
                                 at the closest point the arm reaches",
                                off * 1e3
                            );
                            log::warn!("{msg}");
                            emit(Report {
                                ticket: 0,
                                progress: Progress::Failed(msg),
                            });
                        }
                        t_sb.transform_point(&closest.into()).coords
                    }
                    None if moved => {
                        out_of_reach = false;
                        target
                    }
                    // (a target that has not moved keeps what its check found)
                    None if out_of_reach => prev.map_or(target, |st| st.target),
                    None => target,
                };
                let rotation = match (q_frame_tool, self.cfg.orientation) {
                    (Some(q), true) => Some(
                        t_sf.rotation
                            * UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                                q[0], q[1], q[2], q[3],
                            )),
                    ),
                    _ => prev.map_or_else(
                        || self.tool_ref.rotation.map(|r| t_sb.rotation * r),
                        |st| st.rotation,
                    ),
                };
                if prev.is_none() && !matches!(self.task, Task::Stream(_)) {
                    self.end_task(
                        || Progress::Failed("superseded by streamed setpoints".into()),
                        emit,
                    );
                    self.teleop = false;
                }
                self.force = match force_normal_n {
                    Some(f) if f > 0.0 && self.law_has_force => Some(ForceSetpoint {
                        force_n: f.min(self.cfg.force_max_n),
                        direction: self.force.map_or(Vector3::z(), |f| f.direction),
                        surface: SurfaceFrame::Unknown,
                    }),
                    Some(_) => {
                        self.force_ned = None;
                        None
                    }
                    None => self.force,
                };
                self.task = Task::Stream(Stream {
                    world,
                    target,
                    rotation,
                    velocity: velocity_m_s.map_or(Vector3::zeros(), |v| t_sf.rotation * v),
                    reference: prev.map_or(here, |st| st.reference),
                    stamp: t_s,
                    out_of_reach,
                });
            }
            Intent::JointSetpoint {
                positions,
                velocities,
                timeout_s,
            } => {
                let prev = match self.task {
                    Task::JointStream(js) => Some(js),
                    _ => None,
                };
                let mut target = prev.map_or(self.q_ref, |js| js.target);
                let mut velocity = JointVec::zeros(self.n);
                for k in 0..self.n {
                    if let Some(p) = positions[k] {
                        target[k] = self.cfg.limits[k].nearest_turn(p, target[k]);
                    }
                    velocity[k] = velocities[k];
                }
                if let Err(why) = self.check_limits(&target) {
                    return Self::deny(ticket, why, emit);
                }
                if prev.is_none() {
                    self.end_task(
                        || Progress::Failed("superseded by streamed joint setpoints".into()),
                        emit,
                    );
                    self.teleop = false;
                    self.force = None;
                    self.force_ned = None;
                }
                self.task = Task::JointStream(JointStream {
                    target,
                    velocity,
                    timeout_s,
                    stamp: t_s,
                });
            }
            Intent::ForceSetpoint {
                frame,
                force_n,
                max_force_n,
                ..
            } => {
                if !self.law_has_force {
                    return Self::deny(
                        ticket,
                        format!(
                            "the {} law has no contact-force estimate",
                            self.law.as_str()
                        ),
                        emit,
                    );
                }
                // base <- the frame (a tool-frame force is the tool's reference rotation)
                let rot = match frame_to_base(frame, vehicle, &self.cfg.t_body_base, &self.tool_ref)
                {
                    Some(t) => t.rotation,
                    None => {
                        return Self::deny(
                            ticket,
                            format!("frame {frame}: unknown, or LOCAL_POSITION_NED missing"),
                            emit,
                        )
                    }
                };
                self.force_ned = if frame == 2 {
                    force_n.try_normalize(1e-6)
                } else {
                    None
                };
                let f = rot * force_n;
                let limit = max_force_n
                    .unwrap_or(self.cfg.force_max_n)
                    .min(self.cfg.force_max_n);
                self.force = f.try_normalize(1e-6).map(|d| ForceSetpoint {
                    force_n: f.norm().min(limit),
                    direction: d,
                    surface: SurfaceFrame::Unknown,
                });
                if matches!(self.task, Task::Hold) {
                    let p = self.tool_ref.position_m;
                    self.task = Task::Stream(Stream {
                        world: false,
                        target: p,
                        rotation: self.tool_ref.rotation,
                        velocity: Vector3::zeros(),
                        reference: p,
                        stamp: t_s,
                        out_of_reach: false,
                    });
                }
            }
        }
    }

    /// Move the tool reference to `p` (and `rot`), solving the joints from the last reference
    /// (a few IK iterations: the reference moves little per cycle); the velocities are the
    /// references' changes over the cycle.
    fn track_tool(&mut self, p: Vector3<f64>, rot: Option<UnitQuaternion<f64>>, dt: f64) {
        let q_prev = self.q_ref;
        let p_prev = self.tool_ref.position_m;
        if self.solve_tool(p, rot).is_some() {
            for k in 0..self.n {
                self.qd_ref[k] = if dt > 0.0 {
                    (self.q_ref[k] - q_prev[k]) / dt
                } else {
                    0.0
                };
            }
        }
        self.tool_ref.velocity_m_s = if dt > 0.0 {
            (p - p_prev) / dt
        } else {
            Vector3::zeros()
        };
    }

    /// As [`Self::track_tool`], with the tool's velocity given (base frame) and the joints'
    /// solved from it ([`Self::joint_velocity_from_tool`]).
    fn track_tool_at(
        &mut self,
        p: Vector3<f64>,
        rot: Option<UnitQuaternion<f64>>,
        velocity: Vector3<f64>,
    ) {
        self.solve_tool(p, rot);
        self.tool_ref.velocity_m_s = velocity;
        self.joint_velocity_from_tool(rot.is_some());
    }

    /// The tool reference at `p` (and `rot`) and the joint reference solved for it; the IK's
    /// position error, m, or `None` when it failed (the joint reference is then left where
    /// it was).
    fn solve_tool(&mut self, p: Vector3<f64>, rot: Option<UnitQuaternion<f64>>) -> Option<f64> {
        let opts = IkOptions {
            max_iterations: 4,
            ..self.ik
        };
        let r = rot.map(|q| *q.to_rotation_matrix().matrix());
        let solved = ik_dls(
            &self.model,
            &mut self.ws,
            &self.q_ref,
            &p,
            r.as_ref(),
            &self.cfg.limits[..self.n],
            &opts,
        );
        if let Ok(sol) = &solved {
            self.q_ref[..self.n].copy_from_slice(&sol.q[..self.n]);
        }
        self.tool_ref.position_m = p;
        self.tool_ref.rotation = rot;
        solved.ok().map(|s| s.position_error_m)
    }

    /// One cycle: judge what the cycle saw, advance the task, fill `order`; reports through
    /// `emit`.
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
                self.initialised = true;
                self.q_ref = self.measured;
                if self.enable_on_init && !self.stopped {
                    self.hold_here();
                }
            }
        }
        // the cycle's own faults (the bus, the devices)
        match (self.last_fault, obs.cycle_fault) {
            (None, Some(bits)) => {
                self.end_task(
                    || Progress::Failed("the arm's bus failed: safe mode".into()),
                    emit,
                );
                self.teleop = false;
                if !matches!(self.task, Task::Standby) {
                    self.task = Task::Hold;
                }
                self.last_fault = Some(bits);
            }
            (Some(_), None) => {
                self.last_fault = None;
                if !matches!(self.task, Task::Standby) {
                    self.hold_here();
                }
            }
            (Some(_), Some(bits)) => self.last_fault = Some(bits),
            (None, None) => {}
        }
        self.force_failsafe(obs, emit);
        self.deadline_failsafe(obs, emit);
        self.hold_watchdog(obs, emit);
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
            contact_expected: matches!(
                self.task,
                Task::Contact(ContactTask {
                    phase: ContactPhase::Approach,
                    held_back: true,
                    ..
                })
            ),
        };
        self.publish(obs, &vm);
    }

    /// What the surface the law pushes on is fixed to, as far as the task tells: the earth for
    /// a target held in the world (a world-frame stream, a contact task begun with the
    /// vehicle's position known) while the vehicle's velocity is known (`vm` after the
    /// staleness fade), else unknown. A target in the vehicle frame says nothing of the surface
    /// (a structure the vehicle holds station by, or something on the vehicle).
    fn contact_surface(&self, vm: &VehicleMotion) -> SurfaceFrame {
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

    /// The force limit: the guard's force surely above FORCE_MAX_N for three cycles ends the
    /// task and backs off (a contact task to where its approach began, anything else away
    /// from the surface along the force).
    fn force_failsafe(&mut self, obs: &Observed<'_>, emit: &mut impl FnMut(Report)) {
        let limit = self.cfg.force_max_n;
        // the limit lowered under the force a task pushes with: that task cannot go on
        let target = self.force.map_or(0.0, |f| f.force_n);
        if target > limit && !matches!(self.task, Task::Standby) {
            let msg = format!(
                "the force target {target:.1} N is above the limit FORCE_MAX_N {limit:.1} N: \
                 backing off"
            );
            return self.trip(
                obs,
                msg,
                obs.guard.map_or(Vector3::zeros(), |g| g.force_n),
                emit,
            );
        }
        let (over, force, low) = match (obs.guard, obs.force_estimate_n) {
            (Some(g), _) => (g.surely_above(limit), g.force_n, g.lower_bound_n()),
            (None, Some(f)) => (f.norm() > limit, f, f.norm()),
            (None, None) => {
                self.over_force = 0;
                return;
            }
        };
        if !over || !force.norm().is_finite() {
            self.over_force = 0;
            if low < 0.8 * limit {
                self.fault_bits &= !fault_bits::FORCE_LIMIT;
            }
            return;
        }
        // three cycles in a row; and again whatever the task becomes while it stays above
        // (a stream that goes on pushing after a back-off)
        self.over_force = self.over_force.saturating_add(1);
        if self.over_force < 3 || matches!(self.task, Task::Standby) {
            return;
        }
        // Already backing off (the force lags the arm leaving the surface and may cross the
        // limit again): keep backing off, as a hold here would stop the arm at the surface
        // it is leaving.
        if matches!(self.task, Task::Path(ref p) if p.quiet) {
            self.fault_bits |= fault_bits::FORCE_LIMIT;
            return;
        }
        let msg = match obs.guard {
            Some(g) if g.source != crate::control::ForceSource::Sensor => format!(
                "contact force {:.1} N (at least {low:.1} N) above the limit {limit:.1} N: \
                 backing off",
                force.norm()
            ),
            _ => format!(
                "contact force {:.1} N above the limit {limit:.1} N: backing off",
                force.norm()
            ),
        };
        self.trip(obs, msg, force, emit);
    }

    /// The force limit trips: the task ends with `msg` and the arm backs off (see
    /// [`Self::force_failsafe`]), away from `force` where the task has no start to go back to.
    fn trip(
        &mut self,
        obs: &Observed<'_>,
        msg: String,
        force: Vector3<f64>,
        emit: &mut impl FnMut(Report),
    ) {
        log::warn!("{msg}");
        self.fault_bits |= fault_bits::FORCE_LIMIT;
        let back = match self.task {
            Task::Contact(c) => Some(c.q_start),
            _ => self.away_from(&force),
        };
        self.end_task(|| Progress::Failed(msg.clone()), emit);
        self.teleop = false;
        match back {
            Some(q1) => {
                self.force = None;
                self.force_ned = None;
                // as fast as the joints may go (a short back-off at once), 0.5 s at least
                let mut duration = 0.5f64;
                for k in 0..self.n {
                    let t = 1.875 * (q1[k] - self.measured[k]).abs() / self.path_speed(k);
                    duration = duration.max(t);
                }
                self.task = Task::Path(JointPath {
                    ticket: 0,
                    t0: obs.t_s,
                    duration,
                    q0: self.measured,
                    q1,
                    tolerance: 0.05,
                    quiet: true,
                    tool_goal: None,
                });
            }
            None => self.hold_here(),
        }
    }

    /// The joints that put the tool [`BACK_OFF_M`] away from where it is now along `force`
    /// (the environment's force on the tool points away from the surface), solved from the
    /// measured posture; `None` where the IK cannot get there.
    fn away_from(&mut self, force: &Vector3<f64>) -> Option<JointVec> {
        let d = force.try_normalize(1e-9)?;
        let q = self.measured;
        let (p, r) = self.tool_pose(&q).ok()?;
        let goal = p + d * BACK_OFF_M;
        let sol = ik_dls(
            &self.model,
            &mut self.ws,
            &q,
            &goal,
            self.cfg.orientation.then_some(&r),
            &self.cfg.limits[..self.n],
            &self.ik,
        )
        .ok()?;
        (sol.position_error_m < 0.5 * BACK_OFF_M).then(|| JointVec::from_array(&sol.q, self.n))
    }

    /// The joint reference moves no joint faster than 90 % of its velocity limit, whatever the
    /// task made of it (a stream's IK near a singularity, a world target carried through a
    /// roll): a faster step is scaled down, every joint together so that the tool keeps its
    /// direction, and the tool reference is put where the joints then put the tool. A standby
    /// follows the arm and is left alone.
    fn limit_reference_speed(&mut self, q_before: &JointVec, dt: f64) {
        if dt <= 0.0 || matches!(self.task, Task::Standby) {
            return;
        }
        let mut scale = 1.0f64;
        for k in 0..self.n {
            let l = &self.cfg.limits[k];
            if !l.has_velocity_limits {
                continue;
            }
            let top = 0.9 * l.max_velocity;
            let step = (self.q_ref[k] - q_before[k]).abs();
            if step > top * dt {
                scale = scale.min(top * dt / step);
            }
            if self.qd_ref[k].abs() > top {
                scale = scale.min(top / self.qd_ref[k].abs());
            }
        }
        if scale >= 1.0 || !scale.is_finite() {
            return;
        }
        for k in 0..self.n {
            self.q_ref[k] = q_before[k] + (self.q_ref[k] - q_before[k]) * scale;
            self.qd_ref[k] *= scale;
        }
        if let Ok((p, r)) = self.tool_pose(&self.q_ref.clone()) {
            self.tool_ref.position_m = p;
            if self.tool_ref.rotation.is_some() {
                self.tool_ref.rotation = self.rotation_of(&r);
            }
            self.tool_ref.velocity_m_s *= scale;
            self.tool_ref.angular_velocity_rad_s *= scale;
        }
    }

    /// HOLD holds: the arm told to hold still (HOLD, or standby in a safe mode that holds)
    /// that still moves once it has had [`HOLD_SETTLE_S`] to settle is put in its safe mode
    /// with the HOLD_MOTION fault (in standby it is already there: the fault says it moves).
    fn hold_watchdog(&mut self, obs: &Observed<'_>, emit: &mut impl FnMut(Report)) {
        let watched = match self.task {
            Task::Hold => !self.stopped && self.last_fault.is_none(),
            Task::Standby => self.cfg.safe_mode_holds && self.last_fault.is_none(),
            _ => false,
        };
        if !watched || !obs.fresh {
            self.still_since = None;
            self.moving_since = None;
            self.tool_speed = 0.0;
            self.joint_speed = 0.0;
            return;
        }
        let since = *self.still_since.get_or_insert(obs.t_s);
        let dt = obs.period_s.max(1e-4);
        let v = match self.model.tool_jacobian(obs.q, &mut self.ws, &mut self.jac) {
            Ok(_) => {
                let mut v = Vector3::zeros();
                for k in 0..self.n {
                    v += Vector3::new(self.jac[(0, k)], self.jac[(1, k)], self.jac[(2, k)])
                        * obs.qd[k];
                }
                v.norm()
            }
            Err(_) => 0.0,
        };
        let (mut joint, mut fastest) = (0, 0.0f64);
        for k in 0..self.n {
            if obs.qd[k].abs() > fastest {
                fastest = obs.qd[k].abs();
                joint = k;
            }
        }
        let a = dt / (HOLD_SPEED_FILTER_S + dt);
        if v.is_finite() && fastest.is_finite() {
            self.tool_speed += (v - self.tool_speed) * a;
            self.joint_speed += (fastest - self.joint_speed) * a;
        }
        let moving =
            self.tool_speed > HOLD_TOOL_SPEED_M_S || self.joint_speed > HOLD_JOINT_SPEED_RAD_S;
        if obs.t_s - since < HOLD_SETTLE_S || !moving {
            self.moving_since = None;
            return;
        }
        let from = *self.moving_since.get_or_insert(obs.t_s);
        let told = self.fault_bits & fault_bits::HOLD_MOTION != 0;
        if obs.t_s - from < HOLD_MOVING_S || (told && matches!(self.task, Task::Standby)) {
            return;
        }
        self.fault_bits |= fault_bits::HOLD_MOTION;
        let what = if matches!(self.task, Task::Hold) {
            "holding"
        } else {
            "in standby"
        };
        let msg = format!(
            "the arm moved while {what}: the tool at {:.0} mm/s, joint {} at {:.2} rad/s: \
             safe mode (HOLD_MOTION)",
            self.tool_speed * 1e3,
            joint + 1,
            self.joint_speed
        );
        log::warn!("{msg}");
        emit(Report {
            ticket: 0,
            progress: Progress::Failed(msg),
        });
        self.teleop = false;
        self.force = None;
        self.force_ned = None;
        self.task = Task::Standby;
    }

    fn deadline_failsafe(&mut self, obs: &Observed<'_>, emit: &mut impl FnMut(Report)) {
        let (t0, misses0, cycles) = &mut self.miss_window;
        *cycles += 1;
        if obs.t_s - *t0 < 1.0 {
            return;
        }
        let misses = obs.deadline_misses.saturating_sub(*misses0);
        // the share of the second's deadlines that were skipped
        let slots = misses + *cycles;
        let overloaded =
            misses > 0 && misses as f64 > self.cfg.overrun_hold_fraction * slots as f64;
        *t0 = obs.t_s;
        *misses0 = obs.deadline_misses;
        *cycles = 0;
        if overloaded {
            self.fault_bits |= fault_bits::DEADLINE;
            if matches!(
                self.task,
                Task::Path(_)
                    | Task::Contact(_)
                    | Task::Teleop { .. }
                    | Task::Stream(_)
                    | Task::JointStream(_)
            ) {
                let msg = format!("{misses} deadlines missed in 1 s: holding");
                log::warn!("{msg}");
                self.end_task(|| Progress::Failed(msg.clone()), emit);
                self.teleop = false;
                self.hold_here();
            }
        } else {
            self.fault_bits &= !fault_bits::DEADLINE;
        }
    }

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
            Task::Path(path) => {
                let s = (t_s - path.t0) / path.duration;
                let (a, ad) = (min_jerk(s), min_jerk_rate(s) / path.duration);
                for k in 0..self.n {
                    let d = path.q1[k] - path.q0[k];
                    self.q_ref[k] = path.q0[k] + a * d;
                    self.qd_ref[k] = ad * d;
                }
                self.tool_ref_from_joints();
                if s >= 1.0 {
                    let mut err = 0.0f64;
                    for k in 0..self.n {
                        err = err.max((self.measured[k] - path.q1[k]).abs());
                    }
                    // the tool within TOOL_TOLERANCE_M of where the goal puts it, and for a
                    // tool move its orientation within TOOL_TOLERANCE_RAD (whatever the
                    // joints); for a joint move every joint within the path's tolerance
                    let (goal_p, goal_r) = match path.tool_goal {
                        Some(g) => g,
                        None => (self.tool_ref.position_m, Matrix3::identity()),
                    };
                    let (tool_err, rot_err) = self.tool_pose(&self.measured.clone()).map_or(
                        (f64::INFINITY, f64::INFINITY),
                        |(p, r)| {
                            let e = crate::control::rotation_error(&(goal_r * r.transpose()));
                            ((p - goal_p).norm(), e.norm())
                        },
                    );
                    let there = match path.tool_goal {
                        Some(_) => {
                            tool_err <= TOOL_TOLERANCE_M
                                && (!self.cfg.orientation || rot_err <= TOOL_TOLERANCE_RAD)
                        }
                        None => err <= path.tolerance && tool_err <= TOOL_TOLERANCE_M,
                    };
                    if there {
                        if !path.quiet {
                            emit(Report {
                                ticket: path.ticket,
                                progress: Progress::Done,
                            });
                        }
                        self.task = Task::Hold;
                    } else if t_s - path.t0 > path.duration + 5.0 {
                        let msg = if path.tool_goal.is_some() {
                            format!(
                                "the arm did not reach the goal: the tool {:.0} mm and {:.2} \
                                 rad off after {:.1} s",
                                tool_err * 1e3,
                                rot_err,
                                t_s - path.t0
                            )
                        } else {
                            format!(
                                "the arm did not reach the goal: a joint {:.3} rad, the tool \
                                 {:.0} mm off after {:.1} s",
                                err,
                                tool_err * 1e3,
                                t_s - path.t0
                            )
                        };
                        self.end_task(|| Progress::Failed(msg), emit);
                        self.task = Task::Hold;
                    }
                } else if !path.quiet && progress_tick(t_s, dt) {
                    emit(Report {
                        ticket: path.ticket,
                        progress: Progress::InProgress((s * 100.0) as u8),
                    });
                }
            }
            Task::Contact(mut c) => {
                // the start frame -> the base frame now (identity without the vehicle's pose)
                let corr = match (c.t_ned_base0, ned_base(vehicle, &self.cfg.t_body_base)) {
                    (Some(a), Some(b)) => b.inverse() * a,
                    _ => Isometry3::identity(),
                };
                let d_now = corr.rotation * c.direction;
                let rot_now = c.rotation.map(|r| corr.rotation * r);
                let push = match obs.force_estimate_n {
                    Some(f) => -f.dot(&d_now),
                    None => 0.0,
                };
                match c.phase {
                    ContactPhase::Approach => {
                        // contact: the push above half the target (3 N at least), and not under
                        // half of that since, for CONTACT_CONFIRM_S: not one noisy sample of
                        // the estimate. Meanwhile the reference waits where it is: no further
                        // into a stiff surface, and not back to the tool either (the arm lags
                        // its reference; taking the lag away let the surface push the tool off
                        // before the contact was confirmed, and the approach bounced on the
                        // wall for seconds, the force growing with each bounce as the
                        // estimate's tare took it in between them)
                        let threshold = (0.5 * c.force_n).max(3.0);
                        // how far the tool itself has gone along the direction, and how fast
                        let p_meas = self.tool_pose(&self.measured.clone()).ok().map(|t| t.0);
                        let along_raw = p_meas.map(|p| {
                            (corr.inverse_transform_point(&p.into()).coords - c.p0)
                                .dot(&c.direction)
                        });
                        if let (Some(a), Some(a0)) = (along_raw, c.along_last) {
                            if dt > 0.0 {
                                let k = dt / (APPROACH_SPEED_FILTER_S + dt);
                                c.speed_along += ((a - a0) / dt - c.speed_along) * k;
                            }
                        }
                        c.along_last = along_raw;
                        let along = along_raw.map(|a| a.max(0.0));
                        // (an estimate that hovers about the threshold is a contact, not noise)
                        c.over_since = if push > threshold {
                            c.over_since.or(Some(t_s))
                        } else if push > 0.5 * threshold {
                            c.over_since
                        } else {
                            None
                        };
                        if c.over_since.is_none() {
                            c.travel = (c.travel + c.speed * dt).min(c.max_travel);
                            // on a leash: a tool held back (a stuck joint, or a surface whose
                            // push the estimate does not show yet) is not left behind by a
                            // reference that goes on into the surface
                            if let Some(a) = along {
                                c.travel = c.travel.min(a + APPROACH_LEASH_M);
                            }
                        }
                        // slowed: the tool moved on at the approach speed and now does not
                        // (at rest at the start it has not slowed: the law's own transient as
                        // the approach sets off is no hit)
                        c.was_moving |= c.speed_along >= 0.5 * c.speed;
                        let slowed = c.was_moving && c.speed_along < 0.5 * c.speed;
                        // held back at the end of the leash: the tool has stopped against
                        // something whose push the estimate does not show (sensorless, a
                        // light contact reads as the joints' stiction)
                        let at_leash = along
                            .is_some_and(|a| c.travel - a >= 0.9 * APPROACH_LEASH_M)
                            && c.travel < c.max_travel;
                        let held_now = c.over_since.is_some() || slowed || at_leash;
                        if held_now {
                            c.held_from = c.held_from.or(along);
                        } else if let (Some(h), Some(a)) = (c.held_from, along) {
                            if a > h + APPROACH_LEASH_M {
                                c.held_from = None;
                            }
                        }
                        c.held_back = held_now || c.held_from.is_some();
                        let travel = c.travel;
                        let p = corr
                            .transform_point(&(c.p0 + c.direction * travel).into())
                            .coords;
                        self.track_tool(p, rot_now, dt);
                        c.stalled_since = if at_leash {
                            c.stalled_since.or(Some(t_s))
                        } else {
                            None
                        };
                        let stalled = c
                            .stalled_since
                            .is_some_and(|t0| t_s - t0 >= CONTACT_STALL_S);
                        // (a clear hit, twice the threshold, needs no confirmation, but the
                        // tool must have slowed: a sensorless estimate's transient in free
                        // motion, as a joint breaks away, can pass it for a cycle or two)
                        let hit = push > 2.0 * threshold && slowed;
                        let touched = c.over_since.is_some_and(|t0| t_s - t0 >= CONTACT_CONFIRM_S)
                            || hit
                            || stalled;
                        // a joint at its limit (or its torque at its own) stops the tool and
                        // loads the estimate as a surface would: that is no contact
                        if let Some(why) = touched.then(|| self.held_by_a_limit(obs)).flatten() {
                            let msg = format!("no contact: {why}");
                            log::warn!("contact: {msg}");
                            self.end_task(|| Progress::Failed(msg), emit);
                            self.hold_here();
                            return;
                        }
                        if touched {
                            // said to the pilot too: where it touched, and whether the
                            // estimate showed it or only the stop did
                            let how = if stalled && push <= threshold {
                                format!(
                                    "the tool stopped, {push:.1} N estimated, under the \
                                     {threshold:.1} N threshold"
                                )
                            } else {
                                format!("{push:.1} N estimated")
                            };
                            let note = format!(
                                "contact: touched after {:.0} mm ({how}); pushing {:.1} N",
                                along.unwrap_or(travel) * 1e3,
                                c.force_n
                            );
                            log::info!("{note}");
                            emit(Report {
                                ticket: c.ticket,
                                progress: Progress::Note(note),
                            });
                            // hold the tool where it touched, push with the force target
                            let p_now = p_meas.unwrap_or(p);
                            c.p_hold = corr.inverse_transform_point(&p_now.into()).coords;
                            self.track_tool(p_now, rot_now, dt);
                            self.force = Some(ForceSetpoint {
                                force_n: c.force_n,
                                direction: d_now,
                                surface: SurfaceFrame::Unknown,
                            });
                            c.phase = ContactPhase::Push {
                                since: t_s,
                                settled: None,
                                reported: false,
                            };
                        } else if travel >= c.max_travel
                            && t_s - c.t0 > c.max_travel / c.speed.max(1e-3) + 1.0
                        {
                            let msg = format!("no contact within {:.0} mm", c.max_travel * 1e3);
                            log::warn!("contact: {msg}");
                            self.end_task(|| Progress::Failed(msg), emit);
                            self.hold_here();
                            return;
                        } else if progress_tick(t_s, dt) {
                            emit(Report {
                                ticket: c.ticket,
                                progress: Progress::InProgress(
                                    (50.0 * travel / c.max_travel.max(1e-6)) as u8,
                                ),
                            });
                        }
                    }
                    ContactPhase::Push {
                        since,
                        settled,
                        reported,
                    } => {
                        // the touch point and the direction stay put in the world
                        let p = corr.transform_point(&c.p_hold.into()).coords;
                        self.track_tool(p, rot_now, dt);
                        if let Some(f) = &mut self.force {
                            f.direction = d_now;
                        }
                        let ok = (push - c.force_n).abs() <= (0.15 * c.force_n).max(1.0);
                        let settled = if ok { settled.or(Some(t_s)) } else { None };
                        let mut reported = reported;
                        if !reported {
                            if settled.is_some_and(|s| t_s - s >= 0.5) {
                                log::info!(
                                    "contact: pushing {push:.1} N (target {:.1} N)",
                                    c.force_n
                                );
                                emit(Report {
                                    ticket: c.ticket,
                                    progress: Progress::Done,
                                });
                                reported = true;
                            } else if t_s - since > 15.0 {
                                let msg = format!(
                                    "the force did not settle: {push:.1} N of {:.1} N after 15 s",
                                    c.force_n
                                );
                                self.end_task(|| Progress::Failed(msg), emit);
                                reported = true;
                            } else if progress_tick(t_s, dt) {
                                emit(Report {
                                    ticket: c.ticket,
                                    progress: Progress::InProgress(
                                        (50.0 + 50.0 * (push / c.force_n).clamp(0.0, 0.99)) as u8,
                                    ),
                                });
                            }
                        }
                        c.phase = ContactPhase::Push {
                            since,
                            settled,
                            reported,
                        };
                    }
                }
                if let Task::Contact(_) = self.task {
                    self.task = Task::Contact(c);
                }
            }
            Task::Teleop { v_base, stamp } => {
                let v = if t_s - stamp > STREAM_TIMEOUT_S {
                    Vector3::zeros()
                } else {
                    v_base
                };
                let mut p = self.tool_ref.position_m + v * dt;
                if let Ok((p_meas, _)) = self.tool_pose(&self.measured.clone()) {
                    let off = p - p_meas;
                    if off.norm() > TELEOP_LEASH_M {
                        p = p_meas + off * (TELEOP_LEASH_M / off.norm());
                    }
                }
                let rot = self.tool_ref.rotation;
                self.track_tool(p, rot, dt);
            }
            Task::JointStream(js) => {
                if t_s - js.stamp > js.timeout_s {
                    Self::note(
                        "streamed joint setpoints ended: holding where the arm is",
                        emit,
                    );
                    self.hold_here();
                    return;
                }
                let step = self.cfg.joint_speed_rad_s * dt;
                let ahead = t_s - js.stamp;
                for k in 0..self.n {
                    let l = &self.cfg.limits[k];
                    let mut goal = js.target[k] + js.velocity[k] * ahead;
                    if l.has_position_limits {
                        goal = goal.clamp(l.min_position, l.max_position);
                    }
                    let q = self.q_ref[k] + (goal - self.q_ref[k]).clamp(-step, step);
                    self.qd_ref[k] = if dt > 0.0 {
                        (q - self.q_ref[k]) / dt
                    } else {
                        0.0
                    };
                    self.q_ref[k] = q;
                }
                self.tool_ref_from_joints();
            }
            Task::Stream(mut st) => {
                if t_s - st.stamp > STREAM_TIMEOUT_S {
                    Self::note("streamed setpoints ended: holding where the arm is", emit);
                    self.hold_here();
                    return;
                }
                let ned = ned_base(vehicle, &self.cfg.t_body_base);
                // base <- the stream's frame, this cycle
                let t_bs = match (st.world, ned) {
                    (false, _) => Isometry3::identity(),
                    (true, Some(t)) => t.inverse(),
                    (true, None) => {
                        self.hold_here();
                        return;
                    }
                };
                let goal = st.target + st.velocity * (t_s - st.stamp);
                let off = goal - st.reference;
                let step = self.cfg.tool_speed_m_s * dt;
                // the reference and its velocity in the stream's frame: walking at the capped
                // speed, or on the stream's own path at the stream's own velocity
                let (reference, walk_velocity) = if off.norm() > step {
                    (
                        st.reference + off * (step / off.norm()),
                        off * (self.cfg.tool_speed_m_s / off.norm()),
                    )
                } else {
                    (goal, st.velocity)
                };
                st.reference = reference;
                if let (Some(d), Some(f), Some(t)) = (self.force_ned, self.force.as_mut(), ned) {
                    f.direction = t.inverse().rotation * d;
                }
                let mut p = t_bs.transform_point(&st.reference.into()).coords;
                // on a leash to the measured tool: a tool held back (a surface, a limit) is not
                // left behind by a reference that goes on into it
                if let Ok((p_meas, _)) = self.tool_pose(&self.measured.clone()) {
                    let off = p - p_meas;
                    if off.norm() > STREAM_LEASH_M {
                        p = p_meas + off * (STREAM_LEASH_M / off.norm());
                        st.reference = t_bs.inverse_transform_point(&p.into()).coords;
                    }
                }
                // the reference's velocity in the base frame: the stream's, plus, for a point
                // held in the world, what the vehicle's rates and velocity do to it. Not the
                // change of the reference over the cycle: that jumps at every setpoint by its
                // velocity times the jitter of its arrival, and at every navigation update by
                // the prediction's error (live, over UDP, it doubled the cycle-to-cycle change
                // of smc's torques and the sensorless estimate's error in free motion)
                let carried = if st.world {
                    world_point_velocity(vehicle, &self.cfg.t_body_base, &p)
                } else {
                    Vector3::zeros()
                };
                // (the joints' velocity from it too: the IK's change over the cycle jumps with
                // the reference)
                let rot = st.rotation.map(|r| t_bs.rotation * r);
                self.track_tool_at(p, rot, t_bs.rotation * walk_velocity + carried);
                self.task = Task::Stream(st);
            }
        }
    }

    /// Where the arm gets the tool closest to `p` (base frame), and how far off that is, when
    /// it cannot get there (the IK from the joint reference, its position only); `None` when
    /// it can, or the IK fails.
    fn reachable(&mut self, p: &Vector3<f64>) -> Option<(Vector3<f64>, f64)> {
        let opts = IkOptions {
            orientation: OrientationMode::Free,
            ..self.ik
        };
        let sol = ik_dls(
            &self.model,
            &mut self.ws,
            &self.q_ref,
            p,
            None,
            &self.cfg.limits[..self.n],
            &opts,
        )
        .ok()?;
        if sol.position_error_m <= REACH_TOLERANCE_M {
            return None;
        }
        let q = JointVec::from_array(&sol.q, self.n);
        let (closest, _) = self.tool_pose(&q).ok()?;
        Some((closest, (closest - p).norm()))
    }

    /// What holds the arm back if it is a limit, not a surface: a joint inside its position
    /// limit's margin, or at its effort limit, as the limiter flagged it this cycle.
    fn held_by_a_limit(&self, obs: &Observed<'_>) -> Option<String> {
        use limit_flags::{EFFORT, POSITION_MAX, POSITION_MIN};
        (0..self.n).find_map(|k| {
            let f = obs.limit_flags[k];
            let what = if f & (POSITION_MIN | POSITION_MAX) != 0 {
                "at its position limit"
            } else if f & EFFORT != 0 {
                "at its effort limit"
            } else {
                return None;
            };
            Some(format!(
                "joint {} is {what} at {:.3} rad: the tool cannot go on",
                k + 1,
                obs.q[k]
            ))
        })
    }

    /// The joint reference's velocity from the tool reference's: the damped least-squares
    /// solution of `J q̇ = (v, 0)` at the joint reference, with the IK's damping (`v` alone when
    /// the orientation is not held). Left as it is where the Jacobian fails or the solve does.
    fn joint_velocity_from_tool(&mut self, hold_orientation: bool) {
        let q = self.q_ref;
        if self
            .model
            .tool_jacobian(&q, &mut self.ws, &mut self.jac)
            .is_err()
        {
            return;
        }
        let v = self.tool_ref.velocity_m_s;
        let rows = if hold_orientation { 6 } else { 3 };
        // (the laws' own factor of J Jᵀ + μ² I, damped with the IK's μ throughout)
        let dls = dls_factor(
            &self.jac,
            self.n,
            rows,
            self.ik.damping,
            f64::INFINITY,
            f64::INFINITY,
            1.0,
            None,
        );
        let rhs = Vector6::new(v.x, v.y, v.z, 0.0, 0.0, 0.0);
        let Some(y) = dls.chol.map(|c| c.solve(&rhs)) else {
            return;
        };
        for k in 0..self.n {
            let qd: f64 = (0..rows).map(|r| self.jac[(r, k)] * y[r]).sum();
            if qd.is_finite() {
                self.qd_ref[k] = qd;
            }
        }
    }

    /// The tool reference from the joint reference (a joint path).
    fn tool_ref_from_joints(&mut self) {
        let q = self.q_ref;
        if let Ok(pose) = self.model.tool_jacobian(&q, &mut self.ws, &mut self.jac) {
            let mut v = Vector3::zeros();
            let mut w = Vector3::zeros();
            for k in 0..self.n {
                for r in 0..3 {
                    v[r] += self.jac[(r, k)] * self.qd_ref[k];
                    w[r] += self.jac[(r + 3, k)] * self.qd_ref[k];
                }
            }
            self.tool_ref = ToolSetpoint {
                position_m: pose.translation,
                rotation: self.rotation_of(&pose.rotation),
                velocity_m_s: v,
                angular_velocity_rad_s: w,
            };
        }
    }

    fn publish(&mut self, obs: &Observed<'_>, vm: &VehicleMotion) {
        let state = self.state();
        let t = &mut self.telemetry;
        t.state = state;
        t.fault_flags = self.fault_bits
            | obs.cycle_fault.unwrap_or(0)
            | if self.stopped { fault_bits::ESTOP } else { 0 };
        t.teleop = self.teleop;
        t.controller = Some(self.law);
        t.mode = match (state, self.law) {
            (ArmState::Hold | ArmState::Active, ControllerKind::Impedance) => mode::IMPEDANCE,
            (ArmState::Hold | ArmState::Active, ControllerKind::Smc) if self.force.is_some() => {
                mode::TASK_POSITION_FORCE
            }
            (ArmState::Hold | ArmState::Active, ControllerKind::Smc) => mode::TASK_POSITION,
            (ArmState::Hold | ArmState::Active, _) => mode::JOINT,
            _ => mode::NONE,
        };
        let n = self.n.min(8);
        t.joints.t_s = obs.t_s;
        t.joints.count = n as u8;
        for k in 0..n {
            t.joints.position[k] = obs.q[k] as f32;
            t.joints.velocity[k] = obs.qd[k] as f32;
            t.joints.current_a[k] = obs.current_a[k] as f32;
            t.joints.torque_nm[k] = obs.torque_nm[k] as f32;
            t.joints.torque_setpoint_nm[k] =
                obs.torque_setpoint_nm.map_or(f32::NAN, |v| v[k] as f32);
            t.joints.limit_flags[k] = obs.limit_flags[k];
        }
        if let Ok(pose) = self.model.tool_jacobian(obs.q, &mut self.ws, &mut self.jac) {
            let mut v = [0.0f32; 3];
            let mut w = [0.0f32; 3];
            for k in 0..self.n {
                for r in 0..3 {
                    v[r] += (self.jac[(r, k)] * obs.qd[k]) as f32;
                    w[r] += (self.jac[(r + 3, k)] * obs.qd[k]) as f32;
                }
            }
            let q = UnitQuaternion::from_matrix(&pose.rotation);
            t.tool.t_s = obs.t_s;
            t.tool.position_base_m = [
                pose.translation.x as f32,
                pose.translation.y as f32,
                pose.translation.z as f32,
            ];
            t.tool.q_base_tool = [q.w as f32, q.i as f32, q.j as f32, q.k as f32];
            t.tool.velocity_base_m_s = v;
            t.tool.angular_velocity_base_rad_s = w;
            match ned_base(vm, &self.cfg.t_body_base) {
                Some(t_ned_base) => {
                    let p = t_ned_base.transform_point(&pose.translation.into());
                    let qn = t_ned_base.rotation * q;
                    t.tool.position_ned_m = Some([p.x as f32, p.y as f32, p.z as f32]);
                    t.tool.q_ned_tool = Some([qn.w as f32, qn.i as f32, qn.j as f32, qn.k as f32]);
                }
                None => {
                    t.tool.position_ned_m = None;
                    t.tool.q_ned_tool = None;
                }
            }
        }
        t.wrench.t_s = obs.t_s;
        match obs.force_estimate_n {
            Some(f) => {
                t.wrench.force_n = [f.x as f32, f.y as f32, f.z as f32];
                t.wrench.source = obs.force_source.unwrap_or(WrenchSource::None);
            }
            None => {
                t.wrench.force_n = [f32::NAN; 3];
                t.wrench.source = WrenchSource::None;
            }
        }
        match obs.guard {
            Some(g) => {
                let f = g.force_n;
                t.wrench.guard_force_n = [f.x as f32, f.y as f32, f.z as f32];
                t.wrench.guard_uncertainty_n = g.uncertainty_n as f32;
                t.wrench.guard_source = match g.source {
                    crate::control::ForceSource::Sensor => WrenchSource::Sensor,
                    crate::control::ForceSource::Residual => WrenchSource::Residual,
                    crate::control::ForceSource::Observer => WrenchSource::Observer,
                };
            }
            None => {
                t.wrench.guard_force_n = [f32::NAN; 3];
                t.wrench.guard_uncertainty_n = f32::NAN;
                t.wrench.guard_source = WrenchSource::None;
            }
        }
        t.wrench.force_setpoint_n = self.force.map_or(0.0, |f| f.force_n as f32);
        t.wrench.force_limit_n = self.cfg.force_max_n as f32;
        t.timing.cycle_rate_hz = if obs.period_s > 0.0 {
            (1.0 / obs.period_s) as f32
        } else {
            0.0
        };
        t.timing.deadline_misses = obs.deadline_misses.min(u64::from(u32::MAX)) as u32;
        t.timing.compute_s = obs.compute_s as f32;
    }
}

/// A progress report is due about twice a second.
fn progress_tick(t_s: f64, dt: f64) -> bool {
    dt > 0.0 && (t_s / 0.5).floor() != ((t_s - dt) / 0.5).floor()
}

/// The velocity, in the base frame, of a point at `p` (base frame) that stays put in the world
/// while the vehicle moves: `−(v_o + ω × p)`, with the base's angular velocity ω and its
/// origin's velocity v_o (the vehicle's navigation velocity plus ω × the lever arm; none
/// without a navigation velocity), both in the base frame.
fn world_point_velocity(
    vm: &VehicleMotion,
    t_body_base: &Isometry3<f64>,
    p: &Vector3<f64>,
) -> Vector3<f64> {
    let base_body = t_body_base.rotation.inverse();
    let omega_base = base_body * vm.omega_body;
    let v_body = vm
        .velocity_ned
        .map_or_else(Vector3::zeros, |v| vm.q_ned_body.inverse() * v)
        + vm.omega_body.cross(&t_body_base.translation.vector);
    -(base_body * v_body + omega_base.cross(p))
}

/// The arm's base frame in the local NED frame, when the vehicle's position is known.
fn ned_base(vm: &VehicleMotion, t_body_base: &Isometry3<f64>) -> Option<Isometry3<f64>> {
    let p = vm.position_ned?;
    vm.attitude_stamp?;
    let t_ned_body = Isometry3::from_parts(Translation3::from(p), vm.q_ned_body);
    Some(t_ned_body * t_body_base)
}

/// A MANIPULATOR_FRAME's pose in the base frame (base <- frame).
fn frame_to_base(
    frame: u8,
    vm: &VehicleMotion,
    t_body_base: &Isometry3<f64>,
    tool: &ToolSetpoint,
) -> Option<Isometry3<f64>> {
    match frame {
        0 => Some(Isometry3::identity()),
        1 => Some(t_body_base.inverse()),
        2 => ned_base(vm, t_body_base).map(|t| t.inverse()),
        3 => Some(Isometry3::from_parts(
            Translation3::from(tool.position_m),
            tool.rotation.unwrap_or_else(UnitQuaternion::identity),
        )),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{to_model, ArmFile};
    use std::path::Path;

    /// The Bravo 7's executive, with every report collected; the arm follows the reference
    /// exactly (measured = the last setpoint) unless a test says otherwise.
    struct Rig {
        misses: u64,
        exec: Executive,
        reports: Vec<Report>,
        order: Order,
        t: f64,
        q: JointVec,
        force: Option<Vector3<f64>>,
        cycle_fault: Option<u32>,
        vehicle: VehicleMotion,
        vehicle_age: Option<f64>,
        follow: bool,
        qd: JointVec,
        flags: [u8; MAX_JOINTS],
        guard: Option<GuardReading>,
    }

    fn rig(law: ControllerKind) -> Rig {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let arm = ArmFile::load(&root.join("config/arms/bravo7.toml")).unwrap();
        let params = to_model::model_params(&arm, 1025.0).unwrap();
        let model = Model::new(&params).unwrap();
        let n = model.dof();
        let mut limits = [JointLimits::default(); MAX_JOINTS];
        for l in limits.iter_mut().take(n) {
            *l = JointLimits::default().with_position(-0.2, 6.2);
        }
        let cfg = ExecConfig {
            limits,
            jaw_range_m: Some((0.0, 0.01)),
            stow_q: None,
            t_body_base: Isometry3::identity(),
            force_max_n: 50.0,
            joint_speed_rad_s: 0.4,
            tool_speed_m_s: 0.1,
            orientation: true,
            overrun_hold_fraction: 0.5,
            safe_mode_holds: false,
        };
        let q = JointVec::from_slice(&[std::f64::consts::PI, 2.4, 1.0, 0.0, 2.6, 0.0]).unwrap();
        Rig {
            exec: Executive::new(model, cfg, law),
            reports: Vec::new(),
            order: Order {
                active: false,
                setpoint: Setpoint::hold(q),
                jaw: JointCommand::None,
                vehicle: VehicleMotion::default(),
            },
            t: 0.0,
            q,
            force: None,
            cycle_fault: None,
            vehicle: VehicleMotion::default(),
            vehicle_age: None,
            follow: true,
            misses: 0,
            qd: JointVec::zeros(6),
            flags: [0; MAX_JOINTS],
            guard: None,
        }
    }

    /// A rig past its first cycle, enabled and holding.
    fn enabled(law: ControllerKind) -> Rig {
        let mut r = rig(law);
        r.step(0.01);
        r.ask(1, Intent::Enable(true));
        r.step(0.01);
        r
    }

    impl Rig {
        fn step(&mut self, dt: f64) {
            self.t += dt;
            let zeros = JointVec::zeros(self.q.len());
            let obs = Observed {
                t_s: self.t,
                fresh: true,
                q: &self.q,
                qd: &self.qd,
                current_a: &zeros,
                torque_nm: &zeros,
                torque_setpoint_nm: None,
                limit_flags: &self.flags,
                cycle_fault: self.cycle_fault,
                force_estimate_n: self.force,
                guard: self.guard,
                force_source: self.force.map(|_| WrenchSource::Observer),
                period_s: dt,
                deadline_misses: self.misses,
                compute_s: 1e-5,
            };
            let reports = &mut self.reports;
            self.exec.update(
                &obs,
                &self.vehicle,
                self.vehicle_age,
                &mut self.order,
                &mut |r| reports.push(r),
            );
            if self.follow && self.order.active {
                self.q = self.order.setpoint.q;
            }
        }
        fn run(&mut self, seconds: f64) {
            for _ in 0..(seconds / 0.01).round() as usize {
                self.step(0.01);
            }
        }
        fn ask(&mut self, ticket: u64, intent: Intent) {
            let reports = &mut self.reports;
            let vehicle = self.vehicle;
            self.exec.on_request(
                Request {
                    ticket,
                    intent,
                    received: None,
                },
                self.t,
                &vehicle,
                &mut |r| reports.push(r),
            );
        }
        fn last(&self, ticket: u64) -> Option<&Progress> {
            self.reports
                .iter()
                .rev()
                .find(|r| r.ticket == ticket)
                .map(|r| &r.progress)
        }
        /// The last note of request `ticket`.
        fn note(&self, ticket: u64) -> Option<&str> {
            self.reports.iter().rev().find_map(|r| match &r.progress {
                Progress::Note(n) if r.ticket == ticket => Some(n.as_str()),
                _ => None,
            })
        }
    }

    #[test]
    fn starts_in_standby_enables_to_hold_where_the_arm_is() {
        let mut r = rig(ControllerKind::Jointpd);
        assert_eq!(r.exec.state(), ArmState::Init);
        r.ask(1, Intent::Enable(true));
        assert!(
            matches!(r.last(1), Some(Progress::Denied(_))),
            "refused while starting"
        );
        r.step(0.01);
        assert_eq!(r.exec.state(), ArmState::Standby);
        assert!(!r.order.active);
        r.ask(2, Intent::Enable(true));
        r.step(0.01);
        assert_eq!(r.exec.state(), ArmState::Hold);
        assert!(r.order.active);
        assert_eq!(r.order.setpoint.q, r.q);
        assert!(r.order.setpoint.tool.is_some_and(|t| t.rotation.is_some()));
        assert_eq!(r.exec.telemetry().state, ArmState::Hold);
    }

    #[test]
    fn a_joint_move_reports_progress_and_ends_at_its_goal_in_hold() {
        let mut r = enabled(ControllerKind::Jointpd);
        let mut positions = [None; 6];
        positions[1] = Some(2.0);
        r.ask(
            7,
            Intent::MoveJoints {
                positions,
                duration_s: Some(2.0),
            },
        );
        assert_eq!(r.last(7), Some(&Progress::InProgress(0)));
        r.run(1.0);
        assert_eq!(r.exec.state(), ArmState::Active);
        assert!(matches!(r.last(7), Some(Progress::InProgress(p)) if (30..=70).contains(p)));
        // halfway along a minimum-jerk path, joint 2 is halfway
        assert!(
            (r.order.setpoint.q[1] - 2.2).abs() < 0.02,
            "{:?}",
            r.order.setpoint.q
        );
        r.run(1.2);
        assert_eq!(r.last(7), Some(&Progress::Done));
        assert_eq!(r.exec.state(), ArmState::Hold);
        assert!((r.order.setpoint.q[1] - 2.0).abs() < 1e-9);
        assert!(
            (r.order.setpoint.q[2] - 1.0).abs() < 1e-9,
            "the other joints stay"
        );
    }

    #[test]
    fn a_move_the_arm_cannot_follow_fails_with_the_error_and_holds() {
        let mut r = enabled(ControllerKind::Jointpd);
        r.follow = false; // the arm is stuck
        let mut positions = [None; 6];
        positions[2] = Some(1.5);
        r.ask(
            2,
            Intent::MoveJoints {
                positions,
                duration_s: Some(3.0),
            },
        );
        r.run(9.0);
        match r.last(2) {
            Some(Progress::Failed(why)) => assert!(why.contains("did not reach"), "{why}"),
            other => panic!("{other:?}"),
        }
        assert_eq!(r.exec.state(), ArmState::Hold);
    }

    #[test]
    fn targets_outside_the_limits_are_denied_and_change_nothing() {
        let mut r = enabled(ControllerKind::Jointpd);
        let q_before = r.order.setpoint.q;
        let mut positions = [None; 6];
        positions[0] = Some(7.0);
        r.ask(
            3,
            Intent::MoveJoints {
                positions,
                duration_s: None,
            },
        );
        match r.last(3) {
            Some(Progress::Denied(why)) => assert!(why.contains("joint 1"), "{why}"),
            other => panic!("{other:?}"),
        }
        r.step(0.01);
        assert_eq!(r.order.setpoint.q, q_before);
        assert_eq!(r.exec.state(), ArmState::Hold);
        // and a stow without a configured posture
        r.ask(4, Intent::Stow { duration_s: None });
        assert!(matches!(r.last(4), Some(Progress::Denied(w)) if w.contains("stow_rad")));
    }

    #[test]
    fn a_tool_move_solves_the_goal_and_the_tool_gets_there() {
        let mut r = enabled(ControllerKind::Smc);
        let p0 = r.order.setpoint.tool.unwrap().position_m;
        let goal = p0 + Vector3::new(0.05, 0.0, 0.02);
        r.ask(
            5,
            Intent::MoveTool {
                frame: ToolFrame::Base,
                position_m: goal,
                rpy_rad: None,
                duration_s: Some(2.0),
            },
        );
        assert_eq!(r.last(5), Some(&Progress::InProgress(0)));
        r.run(2.5);
        assert_eq!(r.last(5), Some(&Progress::Done));
        let tool = r.order.setpoint.tool.unwrap();
        assert!(
            (tool.position_m - goal).norm() < 1e-3,
            "{}",
            tool.position_m
        );
        // out of reach: denied with the distance
        r.ask(
            6,
            Intent::MoveTool {
                frame: ToolFrame::Base,
                position_m: Vector3::new(3.0, 0.0, 0.0),
                rpy_rad: None,
                duration_s: None,
            },
        );
        assert!(matches!(r.last(6), Some(Progress::Denied(w)) if w.contains("out of reach")));
        // a world-frame goal without the vehicle's position
        r.ask(
            7,
            Intent::MoveTool {
                frame: ToolFrame::WorldNed,
                position_m: goal,
                rpy_rad: None,
                duration_s: None,
            },
        );
        assert!(matches!(r.last(7), Some(Progress::Denied(w)) if w.contains("LOCAL_POSITION_NED")));
    }

    fn contact(force_n: f64) -> Intent {
        Intent::Contact {
            direction: Vector3::x(),
            force_n,
            approach_speed_m_s: 0.05,
            max_travel_m: 0.1,
        }
    }

    #[test]
    fn contact_needs_a_law_with_a_force_estimate() {
        let mut r = enabled(ControllerKind::Ctpd);
        r.ask(2, contact(10.0));
        assert!(matches!(r.last(2), Some(Progress::Denied(w)) if w.contains("smc or impedance")));
        let mut r = enabled(ControllerKind::Smc);
        r.ask(3, contact(80.0));
        assert!(matches!(r.last(3), Some(Progress::Denied(w)) if w.contains("FORCE_MAX_N")));
    }

    #[test]
    fn contact_approaches_then_pushes_with_the_force_target_and_reports_when_settled() {
        let mut r = enabled(ControllerKind::Smc);
        let p0 = r.order.setpoint.tool.unwrap().position_m;
        r.ask(2, contact(10.0));
        r.run(0.5);
        let p = r.order.setpoint.tool.unwrap().position_m;
        // 0.5 s at 0.05 m/s along +x
        assert!(((p - p0).x - 0.025).abs() < 2e-3, "{}", p - p0);
        assert!((p - p0).yz().norm() < 1e-3);
        assert!(
            r.order.setpoint.force.is_none(),
            "no force target before contact"
        );
        assert!(
            !r.order.setpoint.contact_expected,
            "the tool follows: the tare tracks"
        );
        // the wall: the environment pushes back along -x
        r.force = Some(Vector3::new(-10.0, 0.0, 0.0));
        r.run(0.1);
        assert!(
            r.order.setpoint.force.is_none(),
            "one noisy tenth of a second is no contact"
        );
        r.run(0.2);
        let f = r.order.setpoint.force.expect("a force target in contact");
        assert_eq!(f.force_n, 10.0);
        assert!((f.direction - Vector3::x()).norm() < 1e-12);
        // the pilot is told where it touched and that the estimate showed it
        let note = r.note(2).expect("a note at contact");
        assert!(note.starts_with("contact: touched after 2"), "{note}");
        assert!(
            note.ends_with("(10.0 N estimated); pushing 10.0 N"),
            "{note}"
        );
        assert!(!r.order.setpoint.contact_expected);
        assert_eq!(r.exec.telemetry().mode, mode::TASK_POSITION_FORCE);
        r.run(0.7);
        assert_eq!(r.last(2), Some(&Progress::Done));
        assert_eq!(
            r.exec.state(),
            ArmState::Active,
            "it keeps pushing until told to hold"
        );
        r.ask(3, Intent::Hold);
        r.step(0.01);
        assert!(r.order.setpoint.force.is_none());
        assert_eq!(r.exec.state(), ArmState::Hold);
    }

    /// A push past twice the threshold is contact without the confirmation, once the tool
    /// has slowed; one cycle of it while the tool still moves at the approach speed (a
    /// sensorless estimate's transient as a joint breaks away), or at rest as the approach
    /// sets off, is not.
    #[test]
    fn a_clear_hit_needs_no_confirmation_but_a_transient_in_free_motion_is_no_hit() {
        let mut r = enabled(ControllerKind::Smc);
        r.ask(2, contact(10.0));
        // at rest as the approach sets off
        r.force = Some(Vector3::new(-12.0, 0.0, 0.0));
        r.step(0.01);
        r.force = Some(Vector3::zeros());
        r.run(0.5);
        assert!(r.order.setpoint.force.is_none(), "a transient at the start");
        // moving on at the approach speed
        r.force = Some(Vector3::new(-12.0, 0.0, 0.0));
        r.step(0.01);
        r.force = Some(Vector3::zeros());
        r.run(0.1);
        assert!(
            r.order.setpoint.force.is_none(),
            "a transient is no contact"
        );
        // the tool stops (the reference waits while the push is above the threshold) and
        // the hit is taken within a tenth of a second, not the quarter of the confirmation
        r.force = Some(Vector3::new(-12.0, 0.0, 0.0));
        r.run(0.1);
        assert!(r.order.setpoint.force.is_some(), "a clear hit");
    }

    /// The tool stopped by a surface, the reference a lag ahead of it: once the estimate
    /// shows the push, the reference waits where it is (not back at the tool, which let the
    /// surface push the tool off before the contact was confirmed), and a push that then
    /// hovers under the threshold (above half of it) still counts toward the confirmation.
    #[test]
    fn a_push_the_estimate_shows_stops_the_reference_where_it_is_and_is_confirmed() {
        let mut r = enabled(ControllerKind::Smc);
        r.ask(2, contact(10.0));
        r.run(0.3);
        let p_tool = r.order.setpoint.tool.unwrap().position_m;
        // stopped against the surface, whose push the estimate does not show yet
        r.follow = false;
        r.run(0.2);
        let p_ref = r.order.setpoint.tool.unwrap().position_m;
        let lead = (p_ref - p_tool).x;
        assert!((0.008..=APPROACH_LEASH_M).contains(&lead), "{lead}");
        // the threshold is 5 N
        r.force = Some(Vector3::new(-6.0, 0.0, 0.0));
        r.run(0.1);
        let p = r.order.setpoint.tool.unwrap().position_m;
        assert!((p - p_ref).norm() < 1e-9, "moved {}", p - p_ref);
        assert!(r.order.setpoint.force.is_none(), "not yet confirmed");
        r.force = Some(Vector3::new(-3.5, 0.0, 0.0));
        r.run(0.1);
        assert!(r.order.setpoint.force.is_none(), "not yet confirmed");
        let p = r.order.setpoint.tool.unwrap().position_m;
        assert!((p - p_ref).norm() < 1e-9, "moved {}", p - p_ref);
        r.run(0.1);
        let f = r
            .order
            .setpoint
            .force
            .expect("confirmed 0.25 s after the push showed");
        assert_eq!(f.force_n, 10.0);
        // under half the threshold the evidence is gone: the confirmation starts afresh
        let mut r = enabled(ControllerKind::Smc);
        r.ask(2, contact(10.0));
        r.run(0.3);
        r.force = Some(Vector3::new(-6.0, 0.0, 0.0));
        r.run(0.15);
        r.force = Some(Vector3::new(-2.0, 0.0, 0.0));
        r.step(0.01);
        r.force = Some(Vector3::new(-6.0, 0.0, 0.0));
        r.run(0.15);
        assert!(r.order.setpoint.force.is_none(), "the evidence was lost");
        r.run(0.15);
        assert!(r.order.setpoint.force.is_some());
    }

    /// Once the approach has been held back (here by a push the estimate showed, too short
    /// to confirm), the tare stays kept until the tool has moved on a leash past where it
    /// was held: a tool that bounces on a surface as the vehicle rolls keeps the force it
    /// presses with in the estimate, instead of the tare taking it in between the bounces.
    #[test]
    fn a_held_back_approach_keeps_the_tare_until_the_tool_moves_on_a_leash() {
        let mut r = enabled(ControllerKind::Smc);
        let p0 = r.order.setpoint.tool.unwrap().position_m;
        r.ask(2, contact(10.0));
        r.run(0.3);
        assert!(!r.order.setpoint.contact_expected, "moving freely");
        r.force = Some(Vector3::new(-6.0, 0.0, 0.0));
        r.run(0.1);
        assert!(r.order.setpoint.contact_expected, "held back");
        let held = (r.order.setpoint.tool.unwrap().position_m - p0).x;
        r.force = Some(Vector3::zeros());
        let mut released = None;
        for _ in 0..100 {
            r.step(0.01);
            let along = (r.order.setpoint.tool.unwrap().position_m - p0).x;
            if !r.order.setpoint.contact_expected {
                released = Some(along - held);
                break;
            }
        }
        assert!(r.order.setpoint.force.is_none(), "no contact");
        let past = released.expect("released once the tool moved on");
        assert!(
            (APPROACH_LEASH_M..APPROACH_LEASH_M + 0.002).contains(&past),
            "released {past} m past where it was held"
        );
    }

    #[test]
    fn a_contact_task_stays_put_in_the_world_while_the_vehicle_moves() {
        let mut r = enabled(ControllerKind::Smc);
        r.vehicle.position_ned = Some(Vector3::new(0.0, 0.0, 5.0));
        r.vehicle.attitude_stamp = Some(std::time::Instant::now());
        r.step(0.01);
        let p0 = r.order.setpoint.tool.unwrap().position_m;
        r.ask(2, contact(10.0));
        r.run(0.2); // 10 mm along base x, the vehicle still
        let p1 = r.order.setpoint.tool.unwrap().position_m;
        // the vehicle surges 30 mm forward (north, its body = the base frame here): the
        // reference moves 30 mm back in the base frame, the approach goes on in the world
        r.vehicle.position_ned = Some(Vector3::new(0.03, 0.0, 5.0));
        r.run(0.2);
        let p2 = r.order.setpoint.tool.unwrap().position_m;
        assert!(((p1 - p0).x - 0.01).abs() < 1.5e-3, "{}", p1 - p0);
        assert!(((p2 - p1).x - (0.01 - 0.03)).abs() < 1.5e-3, "{}", p2 - p1);
        // in contact, the touch point is held in the world too
        r.force = Some(Vector3::new(-10.0, 0.0, 0.0));
        r.run(0.3);
        assert!(r.order.setpoint.force.is_some());
        let held = r.order.setpoint.tool.unwrap().position_m;
        r.vehicle.position_ned = Some(Vector3::new(0.05, 0.0, 5.0));
        r.run(0.05);
        let moved = r.order.setpoint.tool.unwrap().position_m;
        assert!(((moved - held).x + 0.02).abs() < 1e-3, "{}", moved - held);
    }

    /// The law is told the surface is fixed to the earth (so that smc's contact spring may add
    /// the vehicle's motion to the tool's) only for a task held in the world and while the
    /// vehicle's velocity is known and fresh; a contact task begun without the vehicle's
    /// position is held in the base frame and says nothing of the surface.
    #[test]
    fn the_surface_is_taken_as_fixed_to_the_earth_only_for_a_world_task_with_the_velocity() {
        let surface = |position: bool, velocity: bool, age: f64| {
            let mut r = enabled(ControllerKind::Smc);
            if position {
                r.vehicle.position_ned = Some(Vector3::new(0.0, 0.0, 5.0));
            }
            if velocity {
                r.vehicle.velocity_ned = Some(Vector3::new(0.1, 0.0, 0.0));
            }
            r.vehicle.attitude_stamp = Some(std::time::Instant::now());
            r.step(0.01);
            r.ask(2, contact(10.0));
            r.run(0.2);
            r.force = Some(Vector3::new(-10.0, 0.0, 0.0));
            r.run(0.3);
            r.vehicle_age = Some(age);
            r.step(0.01);
            r.order.setpoint.force.expect("in contact").surface
        };
        assert_eq!(surface(true, true, 0.1), SurfaceFrame::Earth);
        assert_eq!(
            surface(true, false, 0.1),
            SurfaceFrame::Unknown,
            "no velocity"
        );
        assert_eq!(surface(true, true, 1.0), SurfaceFrame::Unknown, "stale");
        assert_eq!(
            surface(false, true, 0.1),
            SurfaceFrame::Unknown,
            "a base-frame task"
        );
    }

    /// A tool that does not follow its approach (against a surface whose push the estimate
    /// does not show): the reference stays within the leash of the tool instead of running on
    /// into the surface, the tare is kept, and a tool held back at the end of the leash for
    /// CONTACT_STALL_S is in contact.
    #[test]
    fn an_approach_held_back_keeps_its_reference_on_a_leash_and_stops_in_contact() {
        let mut r = enabled(ControllerKind::Smc);
        let p0 = r.order.setpoint.tool.unwrap().position_m;
        r.follow = false;
        r.ask(2, contact(10.0));
        // 18 mm (0.9 of the leash) at 0.05 m/s: 0.36 s; then the stall's 0.75 s
        r.run(1.0);
        let p = r.order.setpoint.tool.unwrap().position_m;
        // 1 s at 0.05 m/s would be 50 mm
        assert!(((p - p0).x - APPROACH_LEASH_M).abs() < 1e-3, "{}", p - p0);
        assert_eq!(r.last(2), Some(&Progress::InProgress(10)));
        assert!(
            r.order.setpoint.contact_expected,
            "held back: the tare kept"
        );
        assert!(r.order.setpoint.force.is_none());
        r.run(0.2);
        let f = r.order.setpoint.force.expect("in contact by the stall");
        assert_eq!(f.force_n, 10.0);
        let note = r.note(2).expect("a note at contact");
        assert!(
            note.contains("(the tool stopped, 0.0 N estimated, under the 5.0 N threshold)"),
            "{note}"
        );
        assert!(!r.order.setpoint.contact_expected);
        // held where the tool stopped, not at the end of the leash
        let p = r.order.setpoint.tool.unwrap().position_m;
        assert!((p - p0).norm() < 1e-3, "{}", p - p0);
    }

    #[test]
    fn no_contact_within_the_travel_fails_and_holds() {
        let mut r = enabled(ControllerKind::Impedance);
        r.ask(2, contact(10.0));
        r.run(4.0);
        assert!(
            matches!(r.last(2), Some(Progress::Failed(w)) if w.contains("no contact within 100 mm"))
        );
        assert_eq!(r.exec.state(), ArmState::Hold);
    }

    #[test]
    fn a_force_above_the_limit_backs_off_to_where_the_approach_began() {
        let mut r = enabled(ControllerKind::Smc);
        let q_start = r.order.setpoint.q;
        r.ask(2, contact(10.0));
        r.run(0.5);
        r.force = Some(Vector3::new(-80.0, 0.0, 0.0));
        r.run(0.05);
        assert!(matches!(r.last(2), Some(Progress::Failed(w)) if w.contains("above the limit")));
        assert!(r.exec.telemetry().fault_flags & fault_bits::FORCE_LIMIT != 0);
        assert!(r.order.setpoint.force.is_none());
        r.force = Some(Vector3::zeros());
        r.run(2.0);
        assert!((r.order.setpoint.q.max_abs() - q_start.max_abs()).abs() < 1e-9);
        for k in 0..6 {
            assert!((r.order.setpoint.q[k] - q_start[k]).abs() < 1e-9);
        }
        assert_eq!(r.exec.state(), ArmState::Hold);
        assert_eq!(r.exec.telemetry().fault_flags & fault_bits::FORCE_LIMIT, 0);
    }

    #[test]
    fn a_force_above_the_limit_again_while_backing_off_keeps_backing_off() {
        let mut r = enabled(ControllerKind::Smc);
        let q_start = r.order.setpoint.q;
        r.ask(2, contact(10.0));
        r.run(0.5);
        r.force = Some(Vector3::new(-80.0, 0.0, 0.0));
        r.run(0.05);
        assert!(matches!(r.last(2), Some(Progress::Failed(w)) if w.contains("above the limit")));
        // the estimate dips under the limit, then crosses it again on the way back
        r.force = Some(Vector3::zeros());
        r.run(0.2);
        r.force = Some(Vector3::new(-80.0, 0.0, 0.0));
        r.run(0.1);
        assert!(r.exec.telemetry().fault_flags & fault_bits::FORCE_LIMIT != 0);
        assert_eq!(r.exec.state(), ArmState::Active, "still backing off");
        r.force = Some(Vector3::zeros());
        r.run(2.0);
        for k in 0..6 {
            assert!(
                (r.order.setpoint.q[k] - q_start[k]).abs() < 1e-9,
                "joint {k}"
            );
        }
        assert_eq!(r.exec.state(), ArmState::Hold);
    }

    #[test]
    fn streamed_setpoints_move_the_tool_at_a_capped_speed_and_stop_when_they_stop() {
        let mut r = enabled(ControllerKind::Smc);
        let p0 = r.order.setpoint.tool.unwrap().position_m;
        let target = p0 + Vector3::new(0.0, 0.0, 0.2);
        for _ in 0..30 {
            r.ask(
                0,
                Intent::ToolSetpoint {
                    frame: 0,
                    position_m: Some(target),
                    q_frame_tool: None,
                    velocity_m_s: None,
                    angular_velocity_rad_s: None,
                    force_normal_n: None,
                },
            );
            r.step(0.01);
        }
        let p = r.order.setpoint.tool.unwrap().position_m;
        // 0.3 s at 0.1 m/s, not the 0.2 m jump
        assert!(((p - p0).z - 0.03).abs() < 2e-3, "{}", p - p0);
        assert_eq!(r.exec.state(), ArmState::Active);
        r.run(0.6);
        assert_eq!(r.exec.state(), ArmState::Hold);
        // a stream that ends is a hold, said at info severity, not a fault
        assert_eq!(r.exec.telemetry().fault_flags, 0);
        assert!(r.reports.iter().any(|x| x.ticket == 0
            && matches!(&x.progress, Progress::Note(t) if t.contains("streamed setpoints ended"))));
    }

    /// Setpoints on a straight path at 20 mm/s, sent every 20 ms but arriving 0 or 5 ms late
    /// in turn (as over a loaded link): the tool reference's velocity is the stream's in every
    /// cycle, where the change of the reference over a cycle jumps by 20 mm/s at each arrival,
    /// and the joints' reference velocity moves the tool at it (within the solve's damping).
    /// For a world point while the vehicle heaves at 0.1 m/s, it is the heave's, reversed.
    #[test]
    fn streamed_setpoints_give_the_stream_s_velocity_whatever_their_arrival_jitter() {
        let mut r = enabled(ControllerKind::Smc);
        let p0 = r.order.setpoint.tool.unwrap().position_m;
        let v = Vector3::new(0.02, 0.0, 0.0);
        let setpoint = |p: Vector3<f64>, frame: u8, v: Vector3<f64>| Intent::ToolSetpoint {
            frame,
            position_m: Some(p),
            q_frame_tool: None,
            velocity_m_s: Some(v),
            angular_velocity_rad_s: None,
            force_normal_n: None,
        };
        let (dt, t0) = (0.005, r.t);
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let arm = ArmFile::load(&root.join("config/arms/bravo7.toml")).unwrap();
        let model = Model::new(&to_model::model_params(&arm, 1025.0).unwrap()).unwrap();
        let (mut ws, mut jac) = (model.workspace(), Jacobian::zeros());
        let (mut worst, mut worst_joints): (f64, f64) = (0.0, 0.0);
        for k in 0..120 {
            // sent at 20 ms steps, every other one a cycle late
            if k % 4 == (k / 4) % 2 {
                let sent = t0 + 0.02 * (k / 4) as f64;
                r.ask(0, setpoint(p0 + v * (sent - t0), 0, v));
            }
            r.step(dt);
            if k >= 8 {
                let sp = r.order.setpoint;
                worst = worst.max((sp.tool.unwrap().velocity_m_s - v).norm());
                // the joints' reference velocity moves the tool at the stream's velocity too
                model.tool_jacobian(&sp.q, &mut ws, &mut jac).unwrap();
                let mut twist = [0.0; 6];
                for (row, t) in twist.iter_mut().enumerate() {
                    *t = (0..6).map(|j| jac[(row, j)] * sp.qd[j]).sum();
                }
                let lin = Vector3::new(twist[0], twist[1], twist[2]);
                let ang = Vector3::new(twist[3], twist[4], twist[5]);
                worst_joints = worst_joints.max((lin - v).norm() + ang.norm() * 0.1);
            }
        }
        assert!(
            worst < 1e-9,
            "the reference's velocity strays {worst} m/s from the stream's"
        );
        assert!(
            worst_joints < 0.1 * v.norm(),
            "the joints' reference velocity moves the tool {worst_joints} m/s off the stream"
        );
        let p = r.order.setpoint.tool.unwrap().position_m;
        assert!(((p - p0).x - 0.02 * 0.6).abs() < 1.5e-4, "{}", p - p0);
        // a world point, the vehicle heaving down at 0.1 m/s (base = body = NED axes here)
        let mut w = enabled(ControllerKind::Smc);
        let p0 = w.order.setpoint.tool.unwrap().position_m;
        let heave = Vector3::new(0.0, 0.0, 0.1);
        w.vehicle = VehicleMotion {
            position_ned: Some(Vector3::new(0.0, 0.0, 5.0)),
            velocity_ned: Some(heave),
            attitude_stamp: Some(std::time::Instant::now()),
            ..VehicleMotion::default()
        };
        w.vehicle_age = Some(0.0);
        let world = p0 + Vector3::new(0.0, 0.0, 5.0);
        for k in 0..20 {
            w.vehicle.position_ned = Some(Vector3::new(0.0, 0.0, 5.0) + heave * (k as f64 * dt));
            w.ask(0, setpoint(world, 2, Vector3::zeros()));
            w.step(dt);
        }
        let tool = w.order.setpoint.tool.unwrap();
        assert!(
            (tool.velocity_m_s + heave).norm() < 1e-9,
            "{}",
            tool.velocity_m_s
        );
    }

    #[test]
    fn streamed_joint_setpoints_walk_at_the_joint_speed_and_hold_after_their_timeout() {
        let mut r = enabled(ControllerKind::Jointpd);
        let q0 = r.order.setpoint.q;
        let mut positions = [None; MAX_JOINTS];
        positions[1] = Some(q0[1] + 0.5);
        let js = Intent::JointSetpoint {
            positions,
            velocities: [0.0; MAX_JOINTS],
            timeout_s: 0.2,
        };
        for _ in 0..50 {
            r.ask(0, js.clone());
            r.step(0.01);
        }
        let q = r.order.setpoint.q;
        // 0.5 s at 0.4 rad/s: 0.2 rad of the 0.5, the others kept
        assert!(((q[1] - q0[1]) - 0.2).abs() < 0.011, "{:?}", q[1] - q0[1]);
        assert!((r.order.setpoint.qd[1] - 0.4).abs() < 1e-9);
        assert_eq!(q[0], q0[0]);
        assert_eq!(r.exec.state(), ArmState::Active);
        // a target outside a joint's limits refuses the setpoint, the stream goes on
        let mut bad = [None; MAX_JOINTS];
        bad[2] = Some(7.0);
        r.ask(
            9,
            Intent::JointSetpoint {
                positions: bad,
                velocities: [0.0; MAX_JOINTS],
                timeout_s: 0.2,
            },
        );
        assert!(
            matches!(r.last(9), Some(Progress::Denied(_))),
            "{:?}",
            r.last(9)
        );
        // silent for more than its 0.2 s: hold, and say why
        r.run(0.1);
        assert_eq!(r.exec.state(), ArmState::Active);
        r.run(0.15);
        assert_eq!(r.exec.state(), ArmState::Hold);
        assert_eq!(r.exec.telemetry().fault_flags, 0);
        assert!(r.reports.iter().any(|x| x.ticket == 0
            && matches!(&x.progress, Progress::Note(t) if t.contains("joint setpoints ended"))));
    }

    #[test]
    fn a_world_frame_stream_stays_put_in_the_world_while_the_vehicle_moves() {
        let mut r = enabled(ControllerKind::Smc);
        r.vehicle = VehicleMotion {
            position_ned: Some(Vector3::new(0.0, 0.0, 5.0)),
            velocity_ned: Some(Vector3::zeros()),
            attitude_stamp: Some(std::time::Instant::now()),
            ..VehicleMotion::default()
        };
        r.vehicle_age = Some(0.0);
        let p0 = r.order.setpoint.tool.unwrap().position_m;
        // the tool where it is, in the world (base = body = NED axes here, vehicle at 5 m)
        let world = p0 + Vector3::new(0.0, 0.0, 5.0);
        let stream = |r: &mut Rig| {
            r.ask(
                0,
                Intent::ToolSetpoint {
                    frame: 2,
                    position_m: Some(world),
                    q_frame_tool: None,
                    velocity_m_s: None,
                    angular_velocity_rad_s: None,
                    force_normal_n: None,
                },
            )
        };
        stream(&mut r);
        r.step(0.01);
        let p = r.order.setpoint.tool.unwrap().position_m;
        assert!((p - p0).norm() < 1e-6, "{}", p - p0);
        // the vehicle heaves 0.3 m down within 0.1 s: faster than the 0.1 m/s cap on the
        // operator's motion, and the reference follows it at once, so that the tool stays
        // where it was in the world
        for k in 1..=10 {
            r.vehicle.position_ned = Some(Vector3::new(0.0, 0.0, 5.0 + 0.03 * k as f64));
            stream(&mut r);
            r.step(0.01);
        }
        let p = r.order.setpoint.tool.unwrap().position_m;
        assert!(
            (p - (p0 - Vector3::new(0.0, 0.0, 0.3))).norm() < 1e-6,
            "{}",
            p - p0
        );
        assert_eq!(r.exec.state(), ArmState::Active);
        // a base-frame stream at the same numbers is not compensated
        let mut b = enabled(ControllerKind::Smc);
        b.vehicle = r.vehicle;
        b.ask(
            0,
            Intent::ToolSetpoint {
                frame: 0,
                position_m: Some(p0),
                q_frame_tool: None,
                velocity_m_s: None,
                angular_velocity_rad_s: None,
                force_normal_n: None,
            },
        );
        b.step(0.01);
        let pb = b.order.setpoint.tool.unwrap().position_m;
        assert!((pb - p0).norm() < 1e-6, "{}", pb - p0);
    }

    #[test]
    fn a_protective_stop_latches_until_cleared() {
        let mut r = enabled(ControllerKind::Jointpd);
        r.ask(2, Intent::ProtectiveStop);
        r.step(0.01);
        assert_eq!(r.exec.state(), ArmState::Fault);
        assert!(!r.order.active);
        assert!(r.exec.telemetry().fault_flags & fault_bits::ESTOP != 0);
        r.ask(3, Intent::Enable(true));
        assert!(matches!(r.last(3), Some(Progress::Denied(w)) if w.contains("clear faults")));
        r.ask(4, Intent::ClearFaults);
        assert_eq!(r.last(4), Some(&Progress::Done));
        r.step(0.01);
        assert_eq!(r.exec.state(), ArmState::Standby);
        assert_eq!(r.exec.telemetry().fault_flags & fault_bits::ESTOP, 0);
    }

    #[test]
    fn a_bus_fault_fails_the_move_and_the_arm_holds_where_it_is_once_back() {
        let mut r = enabled(ControllerKind::Jointpd);
        let mut positions = [None; 6];
        positions[1] = Some(2.0);
        r.ask(
            2,
            Intent::MoveJoints {
                positions,
                duration_s: Some(2.0),
            },
        );
        r.run(0.5);
        r.cycle_fault = Some(fault_bits::BUS_TIMEOUT);
        r.step(0.01);
        assert!(matches!(r.last(2), Some(Progress::Failed(w)) if w.contains("bus")));
        assert_eq!(r.exec.state(), ArmState::Fault);
        r.ask(3, Intent::ClearFaults);
        assert!(matches!(r.last(3), Some(Progress::Denied(w)) if w.contains("still")));
        r.cycle_fault = None;
        r.q[1] = 2.3; // where the arm is now
        r.step(0.01);
        assert_eq!(r.exec.state(), ArmState::Hold);
        assert!((r.order.setpoint.q[1] - 2.3).abs() < 1e-12);
    }

    #[test]
    fn stale_vehicle_motion_fades_the_compensation_out() {
        let mut r = rig(ControllerKind::Jointpd);
        r.vehicle.omega_body = Vector3::new(0.4, 0.0, 0.0);
        r.vehicle.specific_force_body = Some(Vector3::new(0.0, 0.0, -9.81));
        r.vehicle_age = Some(0.1);
        r.step(0.01);
        assert_eq!(r.order.vehicle.omega_body.x, 0.4);
        assert!(r.order.vehicle.specific_force_body.is_some());
        r.vehicle_age = Some(1.0);
        r.step(0.01);
        assert!((r.order.vehicle.omega_body.x - 0.2).abs() < 1e-9);
        assert!(r.order.vehicle.specific_force_body.is_none());
        assert!(r.exec.telemetry().fault_flags & fault_bits::VEHICLE_MOTION_STALE != 0);
        r.vehicle_age = Some(2.0);
        r.step(0.01);
        assert_eq!(r.order.vehicle.omega_body.x, 0.0);
    }

    #[test]
    fn overruns_on_most_cycles_of_a_second_degrade_a_move_to_hold() {
        let mut r = enabled(ControllerKind::Jointpd);
        let mut positions = [None; 6];
        positions[1] = Some(1.5);
        r.ask(
            2,
            Intent::MoveJoints {
                positions,
                duration_s: Some(5.0),
            },
        );
        // a third of the cycles late: tolerated
        for k in 0..150 {
            if k % 3 == 0 {
                r.misses += 1;
            }
            r.step(0.01);
        }
        assert_eq!(r.exec.state(), ArmState::Active);
        // then three of every four (the cycle at a quarter of its rate)
        for _ in 0..120 {
            r.misses += 3;
            r.step(0.01);
        }
        assert!(matches!(r.last(2), Some(Progress::Failed(w)) if w.contains("deadlines missed")));
        assert_eq!(r.exec.state(), ArmState::Hold);
        assert!(r.exec.telemetry().fault_flags & fault_bits::DEADLINE != 0);
    }

    #[test]
    fn jaws_go_to_the_ends_of_their_travel() {
        let mut r = rig(ControllerKind::Jointpd);
        r.step(0.01);
        r.ask(1, Intent::Enable(true));
        r.ask(2, Intent::Jaws { close: false });
        r.step(0.01);
        assert_eq!(r.order.jaw, JointCommand::Position(0.01));
        r.ask(3, Intent::Jaws { close: true });
        r.step(0.01);
        assert_eq!(r.order.jaw, JointCommand::Position(0.0));
    }

    #[test]
    fn an_over_speed_joint_move_is_stretched_to_the_joint_speed_and_said_so() {
        let mut r = enabled(ControllerKind::Jointpd);
        let mut positions = [None; 6];
        positions[0] = Some(std::f64::consts::PI + 2.86);
        r.ask(
            3,
            Intent::MoveJoints {
                positions,
                duration_s: Some(1.0),
            },
        );
        assert!(r.reports.iter().any(|x| x.ticket == 3
            && matches!(&x.progress, Progress::Note(t) if t.contains("1.0 s asked"))));
        let mut fastest = 0.0f64;
        for _ in 0..1500 {
            r.step(0.01);
            for k in 0..6 {
                fastest = fastest.max(r.order.setpoint.qd[k].abs());
            }
        }
        assert!(fastest <= 0.4 + 1e-6, "{fastest}");
        assert_eq!(r.last(3), Some(&Progress::Done));
    }

    #[test]
    fn clearing_faults_with_none_latched_changes_nothing() {
        let mut r = enabled(ControllerKind::Jointpd);
        let mut positions = [None; 6];
        positions[2] = Some(1.3);
        r.ask(
            2,
            Intent::MoveJoints {
                positions,
                duration_s: None,
            },
        );
        r.run(0.3);
        r.ask(4, Intent::ClearFaults);
        assert_eq!(r.last(4), Some(&Progress::Done));
        assert_eq!(r.exec.state(), ArmState::Active);
        r.run(3.0);
        assert_eq!(
            r.last(2),
            Some(&Progress::Done),
            "the move went on to its end"
        );
    }

    #[test]
    fn a_hold_that_moves_puts_the_arm_in_its_safe_mode_with_a_fault() {
        let mut r = enabled(ControllerKind::Jointpd);
        r.follow = false;
        // settling: moving in the first second of a hold is allowed
        r.qd[1] = 0.2;
        r.run(0.5);
        r.qd[1] = 0.0;
        r.run(1.0);
        assert_eq!(r.exec.state(), ArmState::Hold);
        assert_eq!(r.exec.telemetry().fault_flags & fault_bits::HOLD_MOTION, 0);
        // past it, a joint creeping at 0.1 rad/s
        r.qd[1] = 0.1;
        r.run(0.2);
        assert_eq!(r.exec.state(), ArmState::Standby);
        assert_ne!(r.exec.telemetry().fault_flags & fault_bits::HOLD_MOTION, 0);
        assert!(r.reports.iter().any(|x| x.ticket == 0
            && matches!(&x.progress, Progress::Failed(t) if t.contains("HOLD_MOTION"))));
        // latched until cleared
        r.qd[1] = 0.0;
        r.ask(5, Intent::ClearFaults);
        r.step(0.01);
        assert_eq!(r.exec.telemetry().fault_flags & fault_bits::HOLD_MOTION, 0);
    }

    #[test]
    fn a_joint_at_its_limit_that_stops_the_approach_is_no_contact() {
        let mut r = enabled(ControllerKind::Smc);
        r.follow = false;
        r.flags[2] = limit_flags::POSITION_MAX;
        r.ask(6, contact(10.0));
        r.run(3.0);
        match r.last(6) {
            Some(Progress::Failed(why)) => {
                assert!(why.contains("joint 3 is at its position limit"), "{why}")
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(r.exec.state(), ArmState::Hold);
    }

    #[test]
    fn the_force_limit_judges_the_guard_not_the_law_s_estimate() {
        let mut r = enabled(ControllerKind::Smc);
        let stream = Intent::ToolSetpoint {
            frame: 0,
            position_m: Some(Vector3::new(0.5, 0.0, 0.0)),
            q_frame_tool: None,
            velocity_m_s: None,
            angular_velocity_rad_s: None,
            force_normal_n: None,
        };
        r.ask(0, stream.clone());
        r.step(0.01);
        // the law's estimate tared down to 1 N while the guard surely sees 65 N
        r.force = Some(Vector3::new(-1.0, 0.0, 0.0));
        r.guard = Some(GuardReading {
            force_n: Vector3::new(-65.0, 0.0, 0.0),
            uncertainty_n: 5.0,
            source: crate::control::ForceSource::Observer,
        });
        for _ in 0..5 {
            r.ask(0, stream.clone());
            r.step(0.01);
        }
        assert_ne!(r.exec.telemetry().fault_flags & fault_bits::FORCE_LIMIT, 0);
        // backing off, away from the surface (along the force on the tool)
        let p0 = r.order.setpoint.tool.unwrap().position_m;
        r.guard = None;
        r.force = None;
        r.run(2.0);
        let p1 = r.order.setpoint.tool.unwrap().position_m;
        assert!((p1 - p0).x < -0.015, "{}", p1 - p0);
        assert_eq!(r.exec.state(), ArmState::Hold);
        // a law estimate above the limit with the guard below it is no trip
        let mut q = enabled(ControllerKind::Smc);
        q.force = Some(Vector3::new(-80.0, 0.0, 0.0));
        q.guard = Some(GuardReading {
            force_n: Vector3::new(-40.0, 0.0, 0.0),
            uncertainty_n: 5.0,
            source: crate::control::ForceSource::Observer,
        });
        q.run(0.5);
        assert_eq!(q.exec.telemetry().fault_flags & fault_bits::FORCE_LIMIT, 0);
    }

    #[test]
    fn no_task_moves_the_joint_reference_faster_than_the_joints_may_go() {
        let mut r = enabled(ControllerKind::Smc);
        for l in r.exec.cfg.limits.iter_mut().take(6) {
            *l = l.with_velocity(0.5);
        }
        r.vehicle = VehicleMotion {
            position_ned: Some(Vector3::new(0.0, 0.0, 5.0)),
            velocity_ned: Some(Vector3::zeros()),
            attitude_stamp: Some(std::time::Instant::now()),
            ..VehicleMotion::default()
        };
        r.vehicle_age = Some(0.0);
        let world = r.order.setpoint.tool.unwrap().position_m + Vector3::new(0.0, 0.0, 5.0);
        let mut fastest = 0.0f64;
        // the vehicle heaves 0.3 m in 0.1 s: compensating it would need several rad/s
        for k in 1..=30 {
            let z = 5.0 + 0.03 * (k.min(10)) as f64;
            r.vehicle.position_ned = Some(Vector3::new(0.0, 0.0, z));
            r.ask(
                0,
                Intent::ToolSetpoint {
                    frame: 2,
                    position_m: Some(world),
                    q_frame_tool: None,
                    velocity_m_s: None,
                    angular_velocity_rad_s: None,
                    force_normal_n: None,
                },
            );
            let q0 = r.order.setpoint.q;
            r.step(0.01);
            for j in 0..6 {
                fastest = fastest.max((r.order.setpoint.q[j] - q0[j]).abs() / 0.01);
                assert!(r.order.setpoint.qd[j].abs() <= 0.45 + 1e-9);
            }
        }
        assert!(fastest <= 0.45 + 1e-9, "{fastest}");
        assert!(
            fastest > 0.4,
            "the reference did move at its cap: {fastest}"
        );
    }

    #[test]
    fn the_readme_has_the_state_table() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let readme = std::fs::read_to_string(root.join("README.md")).unwrap();
        let table = transitions_markdown();
        if std::env::var_os("MAVARM_BLESS").is_some() && !readme.contains(&table) {
            let start = readme
                .find("| from | on | to |")
                .expect("a state table to replace");
            let end = readme[start..]
                .find("\n\n")
                .map_or(readme.len(), |e| start + e + 1);
            let updated = format!("{}{}{}", &readme[..start], table, &readme[end..]);
            std::fs::write(root.join("README.md"), updated).unwrap();
            return;
        }
        assert!(
            readme.contains(&table),
            "README.md's state table is stale: run MAVARM_BLESS=1 cargo test --lib \
             the_readme_has_the_state_table (after adding a `| from | on | to |` table once)"
        );
    }
}
