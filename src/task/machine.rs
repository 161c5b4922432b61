//! The arm's states and the one table of what moves it between them.
//!
//! [`OperatingState`] is what MANIPULATOR_STATE reports. [`StateMachine::ARM`] holds every
//! request and failsafe that moves the arm ([`Transition`]s: from which states, on which
//! [`Event`], to where). Its guard ([`StateMachine::guard`], or [`refusal`]) is the one check
//! every source of commands goes through, the MAVLink component before it answers and the
//! runtime before it acts: a request with no row from the current state is refused, with the
//! reason ([`Refusal`]). The README's state table is generated from the same rows
//! ([`StateMachine::markdown`]), so the documentation cannot drift from what the code allows.

use super::intent::Intent;

/// The arm's state as MANIPULATOR_STATE numbers it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum OperatingState {
    #[default]
    Init = 0,
    Standby = 1,
    Hold = 2,
    Active = 3,
    Fault = 4,
}

impl OperatingState {
    pub const ALL: [OperatingState; 5] = [
        OperatingState::Init,
        OperatingState::Standby,
        OperatingState::Hold,
        OperatingState::Active,
        OperatingState::Fault,
    ];

    pub fn as_str(&self) -> &'static str {
        match self {
            OperatingState::Init => "INIT",
            OperatingState::Standby => "STANDBY",
            OperatingState::Hold => "HOLD",
            OperatingState::Active => "ACTIVE",
            OperatingState::Fault => "FAULT",
        }
    }

    /// Outputs on (holding or tracking).
    pub fn enabled(&self) -> bool {
        matches!(self, OperatingState::Hold | OperatingState::Active)
    }
}

impl std::fmt::Display for OperatingState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// What the arm's outputs do, as MANIPULATOR_MODE numbers it (set by the task and the law,
/// never asked for directly).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ControlMode {
    #[default]
    None = 0,
    Joint = 1,
    TaskPosition = 2,
    TaskPositionForce = 3,
    Impedance = 4,
}

/// MANIPULATOR_FAULT bits.
pub mod fault_bits {
    pub const BUS_TIMEOUT: u32 = 1;
    pub const DEVICE: u32 = 2;
    pub const DEADLINE: u32 = 4;
    /// A joint far over its speed limit (the joint-speed failsafe): safe mode.
    pub const JOINT_LIMIT: u32 = 8;
    pub const FORCE_LIMIT: u32 = 16;
    pub const VEHICLE_MOTION_STALE: u32 = 32;
    pub const SETPOINT_STALE: u32 = 64;
    pub const ESTOP: u32 = 256;
    /// The arm moved while it was told to hold still (the hold watchdog): safe mode.
    pub const HOLD_MOTION: u32 = 512;
    /// The bits that stay set until CLEAR_FAULTS.
    pub const LATCHED: u32 = ESTOP | FORCE_LIMIT | HOLD_MOTION | JOINT_LIMIT;
}

/// A set of states: where a transition may start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct States(u8);

impl States {
    pub const ANY: States = States(0b1_1111);

    pub const fn of(states: &[OperatingState]) -> Self {
        let mut bits = 0u8;
        let mut i = 0;
        while i < states.len() {
            bits |= 1 << states[i] as u8;
            i += 1;
        }
        States(bits)
    }

    pub fn contains(self, s: OperatingState) -> bool {
        self.0 & (1 << s as u8) != 0
    }

    /// `any`, or the states' names (`HOLD, ACTIVE`).
    pub fn describe(self) -> String {
        if self == States::ANY {
            return "any".into();
        }
        let names: Vec<&str> = OperatingState::ALL
            .iter()
            .filter(|s| self.contains(**s))
            .map(|s| s.as_str())
            .collect();
        names.join(", ")
    }
}

/// What moves the arm: an operator's request, or something the runtime saw.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Event {
    // requests
    Enable,
    Disable,
    /// A joint move, a tool move or stow.
    Move,
    Contact,
    /// Teleoperation on, its velocities, streamed tool, joint or force setpoints.
    Stream,
    Hold,
    TeleopOff,
    Jaws,
    Tare,
    SelectController,
    SetMode,
    ProtectiveStop,
    ClearFaults,
    // what the runtime sees
    Ready,
    StreamEnded,
    TeleopLost,
    ForceLimit,
    HoldMotion,
    JointSpeed,
    Overrun,
    VehicleStale,
    BusFault,
    BusBack,
    Shutdown,
    /// A held grasp lost (the jaws closed further, or their current dropped).
    GraspLost,
}

impl Event {
    /// The event a request is.
    pub fn of(intent: &Intent) -> Event {
        match intent {
            Intent::Enable(true) => Event::Enable,
            Intent::Enable(false) => Event::Disable,
            Intent::Jaws(_) => Event::Jaws,
            Intent::MoveTool { .. } | Intent::MoveJoints { .. } | Intent::Stow { .. } => {
                Event::Move
            }
            Intent::Contact { .. } => Event::Contact,
            Intent::Hold => Event::Hold,
            Intent::ProtectiveStop => Event::ProtectiveStop,
            Intent::ClearFaults => Event::ClearFaults,
            Intent::Tare => Event::Tare,
            Intent::SelectController(_) => Event::SelectController,
            Intent::SetMode { .. } => Event::SetMode,
            Intent::Teleop(false) => Event::TeleopOff,
            Intent::Teleop(true)
            | Intent::TeleopVelocity { .. }
            | Intent::ToolSetpoint { .. }
            | Intent::JointSetpoint { .. }
            | Intent::ForceSetpoint { .. } => Event::Stream,
        }
    }
}

/// One row of the state machine: in one of `from` (`from_note` says which when it is
/// narrower than the states), `on` (what `when` says) leads to `to`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Transition {
    pub from: States,
    pub from_note: Option<&'static str>,
    pub on: Event,
    pub when: &'static str,
    pub to: &'static str,
}

/// Why a request cannot be done in the arm's state (answered TEMPORARILY_REJECTED: it can be
/// done once the state changes).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Refusal {
    #[error("the controller is starting")]
    Starting,
    #[error("a fault is latched: clear faults first")]
    FaultLatched,
    #[error("not while ACTIVE: hold first")]
    NotWhileActive,
    #[error("the arm is {0}: enable it first (MAV_CMD_COMPONENT_ARM_DISARM)")]
    NotEnabled(OperatingState),
}

/// The states and their transitions (as ros2_control's lifecycle owns a component's states).
#[derive(Debug, Clone, Copy)]
pub struct StateMachine {
    pub rows: &'static [Transition],
}

use OperatingState as S;

const ENABLED: States = States::of(&[S::Hold, S::Active]);
const RUNNING: States = States::of(&[S::Standby, S::Hold, S::Active]);
const STARTED: States = States::of(&[S::Standby, S::Hold, S::Active, S::Fault]);

const fn row(from: States, on: Event, when: &'static str, to: &'static str) -> Transition {
    Transition {
        from,
        from_note: None,
        on,
        when,
        to,
    }
}

const fn narrow(
    from: States,
    note: &'static str,
    on: Event,
    when: &'static str,
    to: &'static str,
) -> Transition {
    Transition {
        from,
        from_note: Some(note),
        on,
        when,
        to,
    }
}

const ROWS: &[Transition] = &[
    row(
        States::of(&[S::Init]),
        Event::Ready,
        "the first fresh read of every joint",
        "STANDBY",
    ),
    row(
        States::of(&[S::Standby]),
        Event::Enable,
        "enable (ARM_DISARM 1)",
        "HOLD",
    ),
    row(ENABLED, Event::Enable, "enable (ARM_DISARM 1)", "same state"),
    row(
        States::ANY,
        Event::Disable,
        "disable (ARM_DISARM 0)",
        "STANDBY (a latched fault stays)",
    ),
    row(
        ENABLED,
        Event::Move,
        "move joints, move the tool, stow",
        "ACTIVE (moving), then HOLD at the goal",
    ),
    row(
        ENABLED,
        Event::Contact,
        "contact task",
        "ACTIVE (approach, then push), stays pushing until hold",
    ),
    row(
        ENABLED,
        Event::Stream,
        "teleoperation on; streamed tool, joint or force setpoints",
        "ACTIVE",
    ),
    row(ENABLED, Event::Hold, "hold", "HOLD where the arm is"),
    row(
        States::ANY,
        Event::TeleopOff,
        "teleoperation off",
        "HOLD where the arm is if it was teleoperated, else the same state",
    ),
    row(
        ENABLED,
        Event::Jaws,
        "jaws (GRIPPER)",
        "same state, the jaws open, closed or held at their opening",
    ),
    row(
        States::of(&[S::Standby, S::Hold]),
        Event::SelectController,
        "select controller",
        "same state, the new law from the next cycle",
    ),
    row(
        States::of(&[S::Standby, S::Hold]),
        Event::SetMode,
        "set mode",
        "same state: refused, the task sets the mode",
    ),
    row(
        STARTED,
        Event::Tare,
        "tare the wrist sensor",
        "same state",
    ),
    row(
        States::of(&[S::Active]),
        Event::StreamEnded,
        "a streamed setpoint older than 0.5 s (the stream ended: info, no fault)",
        "HOLD where the arm is",
    ),
    narrow(
        States::of(&[S::Active]),
        "ACTIVE (teleop)",
        Event::TeleopLost,
        "pilot input or ground-station heartbeat lost (TELEOP_TIMEOUT_S)",
        "HOLD",
    ),
    row(
        ENABLED,
        Event::ForceLimit,
        "the force guard's contact force surely above FORCE_MAX_N",
        "ACTIVE (backing off: a contact task to where its approach began, else 20 mm off the surface), then HOLD",
    ),
    row(
        States::of(&[S::Hold]),
        Event::HoldMotion,
        "the arm still moving 0.8 s after the hold began (hold watchdog: the tool over 4 mm/s or a joint over 0.05 rad/s, over 0.1 s)",
        "STANDBY (safe mode), HOLD_MOTION latched",
    ),
    row(
        ENABLED,
        Event::JointSpeed,
        "a joint over 1.5 x its speed limit for 0.1 s, whatever the task (a loop gone unstable)",
        "STANDBY (safe mode), JOINT_LIMIT latched",
    ),
    row(
        ENABLED,
        Event::Overrun,
        "deadline misses above supervisor.overrun_hold_fraction (0.5) of 1 s of cycles",
        "HOLD",
    ),
    row(
        States::ANY,
        Event::VehicleStale,
        "vehicle motion older than 0.5 s",
        "same state, the compensation fades out over 1 s",
    ),
    row(
        States::ANY,
        Event::ProtectiveStop,
        "protective stop",
        "FAULT (latched; outputs in the safe mode)",
    ),
    row(
        RUNNING,
        Event::BusFault,
        "arm bus stale or lost, a device fault flag",
        "FAULT (safe mode)",
    ),
    narrow(
        States::of(&[S::Fault]),
        "FAULT (bus)",
        Event::BusBack,
        "the bus fresh again",
        "HOLD where the arm is if it was enabled, else STANDBY",
    ),
    row(
        States::of(&[S::Fault]),
        Event::ClearFaults,
        "clear faults, the cause gone",
        "STANDBY",
    ),
    row(
        RUNNING,
        Event::ClearFaults,
        "clear faults",
        "same state, the latched flags cleared (the task goes on)",
    ),
    row(
        States::ANY,
        Event::Shutdown,
        "SIGINT / SIGTERM",
        "the safe mode, the recorder flushed, exit 0 (1 if the arm was never reached)",
    ),
    row(
        ENABLED,
        Event::GraspLost,
        "a held grasp lost: the jaws closed further or their current dropped (a warning)",
        "as GRIP_LOSS_ACT says: the same state (0), HOLD where the arm is (1), or STANDBY by a protective stop (2)",
    ),
];

impl StateMachine {
    /// The arm's state machine.
    pub const ARM: StateMachine = StateMachine { rows: ROWS };

    /// The row `event` takes from `state`, if any.
    pub fn row(&self, event: Event, state: OperatingState) -> Option<&'static Transition> {
        self.rows
            .iter()
            .find(|r| r.on == event && r.from.contains(state))
    }

    /// Whether `intent` may be done in `state`: a request with no row from there is refused.
    pub fn guard(&self, intent: &Intent, state: OperatingState) -> Result<(), Refusal> {
        let event = Event::of(intent);
        if self.row(event, state).is_some() {
            return Ok(());
        }
        Err(match (state, event) {
            (S::Init, _) => Refusal::Starting,
            (S::Fault, Event::Enable | Event::SelectController | Event::SetMode) => {
                Refusal::FaultLatched
            }
            (S::Active, Event::SelectController | Event::SetMode) => Refusal::NotWhileActive,
            (s, _) => Refusal::NotEnabled(s),
        })
    }

    /// The table in Markdown (the README's, between its `states` markers).
    pub fn markdown(&self) -> String {
        let mut s = String::from("| from | on | to |\n|---|---|---|\n");
        for r in self.rows {
            let from = r.from_note.map_or_else(|| r.from.describe(), String::from);
            s.push_str(&format!("| {from} | {} | {} |\n", r.when, r.to));
        }
        s
    }
}

/// Why `intent` cannot be done in `state`, if it cannot ([`StateMachine::guard`] of
/// [`StateMachine::ARM`]).
pub fn refusal(intent: &Intent, state: OperatingState) -> Option<Refusal> {
    StateMachine::ARM.guard(intent, state).err()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stopping_is_always_possible_and_nothing_else_while_starting() {
        for s in OperatingState::ALL {
            for i in [
                Intent::ProtectiveStop,
                Intent::Enable(false),
                Intent::Teleop(false),
            ] {
                assert_eq!(refusal(&i, s), None, "{i:?} in {s}");
            }
        }
        assert_eq!(
            refusal(&Intent::Tare, OperatingState::Init),
            Some(Refusal::Starting)
        );
    }

    #[test]
    fn the_reasons_name_what_is_in_the_way() {
        let select = Intent::SelectController(super::super::ControllerKind::Ctpd);
        assert_eq!(
            refusal(&select, OperatingState::Active),
            Some(Refusal::NotWhileActive)
        );
        assert_eq!(
            refusal(&select, OperatingState::Fault),
            Some(Refusal::FaultLatched)
        );
        assert_eq!(
            refusal(&Intent::Enable(true), OperatingState::Fault),
            Some(Refusal::FaultLatched)
        );
        assert_eq!(
            refusal(&Intent::Hold, OperatingState::Standby)
                .map(|r| r.to_string())
                .as_deref(),
            Some("the arm is STANDBY: enable it first (MAV_CMD_COMPONENT_ARM_DISARM)")
        );
        assert_eq!(refusal(&Intent::ClearFaults, OperatingState::Fault), None);
        assert_eq!(refusal(&select, OperatingState::Hold), None);
    }

    #[test]
    fn every_event_has_a_row() {
        use Event as E;
        for e in [
            E::Enable,
            E::Disable,
            E::Move,
            E::Contact,
            E::Stream,
            E::Hold,
            E::TeleopOff,
            E::Jaws,
            E::Tare,
            E::SelectController,
            E::SetMode,
            E::ProtectiveStop,
            E::ClearFaults,
            E::Ready,
            E::StreamEnded,
            E::TeleopLost,
            E::ForceLimit,
            E::HoldMotion,
            E::JointSpeed,
            E::Overrun,
            E::VehicleStale,
            E::BusFault,
            E::BusBack,
            E::Shutdown,
            E::GraspLost,
        ] {
            assert!(
                StateMachine::ARM.rows.iter().any(|r| r.on == e),
                "{e:?} has no row"
            );
        }
    }
}
