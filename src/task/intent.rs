//! What an operator asks ([`Intent`]s, each in a [`Request`] with a ticket), and what the
//! runtime answers about them ([`Report`]s of [`Progress`]).
//!
//! The runtime reads requests with `try_recv` (never waiting) once per cycle. A long request
//! (a move, a contact task, stow, clearing faults) is answered on MAVLink with IN_PROGRESS at
//! once; the runtime then reports progress and the outcome with its ticket, and the component
//! sends the final COMMAND_ACK (ACCEPTED, FAILED or DENIED, with a STATUSTEXT saying why).

use nalgebra::Vector3;

use super::kind::ControllerKind;

/// The frame of a tool target.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ToolFrame {
    /// The arm's base frame (moves with the vehicle).
    Base,
    /// The world frame of LOCAL_POSITION_NED (stays put while the vehicle moves).
    WorldNed,
}

/// What the jaws are asked to do (MAV_CMD_DO_GRIPPER's GRIPPER_ACTIONS, and ours: see
/// [`super::grasp`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JawAction {
    /// To the open end of their travel (RELEASE).
    Open,
    /// To the closed end of their travel (GRAB).
    Close,
    /// Stopped at the present opening (HOLD), whatever they hold staying held.
    Hold,
    /// Release what is grabbed, or grab (the pilot's one button).
    Toggle,
    /// Open, wait `wait_ms`, then grab (a long request, with progress).
    OpenWaitClose { wait_ms: u32 },
}

/// One request of a ground station, checked (finite, in range) but not yet judged against the
/// arm's limits: that is the runtime's job.
#[derive(Debug, Clone, PartialEq)]
pub enum Intent {
    /// true: outputs on, hold the current pose; false: outputs off (standby).
    Enable(bool),
    /// The jaws: open, close, or hold where they are.
    Jaws(JawAction),
    /// Move the tool point to `position_m` (in `frame`) with the orientation `rpy_rad` (roll,
    /// pitch, yaw of the tool in that frame; `None` = keep the current one), in `duration_s`
    /// (`None` = the default speed).
    MoveTool {
        frame: ToolFrame,
        position_m: Vector3<f64>,
        rpy_rad: Option<Vector3<f64>>,
        duration_s: Option<f64>,
    },
    /// Move joints 1..6 from the base outwards (`None` = keep that joint).
    MoveJoints {
        positions: [Option<f64>; 6],
        duration_s: Option<f64>,
    },
    /// Approach along `direction` (unit vector, base frame) at `approach_speed_m_s` until
    /// contact, then push with `force_n`; give up after `max_travel_m`.
    Contact {
        direction: Vector3<f64>,
        force_n: f64,
        approach_speed_m_s: f64,
        max_travel_m: f64,
    },
    Hold,
    Stow {
        duration_s: Option<f64>,
    },
    ProtectiveStop,
    ClearFaults,
    Tare,
    SelectController(ControllerKind),
    /// MANIPULATOR_COMMAND_SET_MODE: a MANIPULATOR_MODE value, and whether to enter ACTIVE.
    SetMode {
        mode: u8,
        activate: bool,
    },
    Teleop(bool),
    /// A streamed tool setpoint (MANIPULATOR_SETPOINT), fields the sender masked out as `None`.
    /// `frame` is a MANIPULATOR_FRAME value; quaternion [w, x, y, z] normalised.
    ToolSetpoint {
        frame: u8,
        position_m: Option<Vector3<f64>>,
        q_frame_tool: Option<[f64; 4]>,
        velocity_m_s: Option<Vector3<f64>>,
        angular_velocity_rad_s: Option<Vector3<f64>>,
        force_normal_n: Option<f64>,
    },
    /// A streamed joint setpoint (MANIPULATOR_JOINT_SETPOINT), model order: a joint's target
    /// `None` keeps its last one; the velocity feed-forward is 0 where not given; the
    /// setpoint stands for `timeout_s`.
    JointSetpoint {
        positions: [Option<f64>; crate::joints::MAX_JOINTS],
        velocities: [f64; crate::joints::MAX_JOINTS],
        timeout_s: f64,
    },
    /// A force setpoint (MANIPULATOR_FORCE_SETPOINT): force and torque in `frame`, approach
    /// speed (`None` = the default) and a force limit (`None` = FORCE_MAX_N, never above it).
    ForceSetpoint {
        frame: u8,
        force_n: Vector3<f64>,
        torque_nm: Vector3<f64>,
        approach_speed_m_s: Option<f64>,
        max_force_n: Option<f64>,
    },
    /// Tool velocity from the pilot's joystick (vehicle frame FRD, m/s), dead band and scale
    /// applied. Sent only while teleoperation is on.
    TeleopVelocity {
        v_vehicle_m_s: Vector3<f64>,
    },
}

impl Intent {
    /// Whether the component waits for the runtime's report before the final COMMAND_ACK.
    pub fn is_long(&self) -> bool {
        matches!(
            self,
            Intent::MoveTool { .. }
                | Intent::MoveJoints { .. }
                | Intent::Contact { .. }
                | Intent::Stow { .. }
                | Intent::ClearFaults
                | Intent::Jaws(JawAction::OpenWaitClose { .. })
        )
    }
}

/// An intent with the ticket its progress reports refer to.
#[derive(Debug, Clone, PartialEq)]
pub struct Request {
    pub ticket: u64,
    pub intent: Intent,
    /// When the component received a streamed setpoint's frame (for the runtime's
    /// setpoint-to-arm latency); none for commands.
    pub received: Option<std::time::Instant>,
}

/// How a long request is getting on.
#[derive(Debug, Clone, PartialEq)]
pub enum Progress {
    /// Running; percent done (0-100).
    InProgress(u8),
    /// Finished as asked (COMMAND_ACK ACCEPTED).
    Done,
    /// Could not be done (COMMAND_ACK FAILED and a STATUSTEXT with the reason).
    Failed(String),
    /// Refused by the runtime, e.g. a fault whose cause remains (COMMAND_ACK DENIED).
    Denied(String),
    /// News on the way that a pilot should see (a STATUSTEXT at info severity, e.g. where a
    /// contact task touched and how it knew); the request goes on.
    Note(String),
}

/// The runtime's news about one request.
#[derive(Debug, Clone, PartialEq)]
pub struct Report {
    pub ticket: u64,
    pub progress: Progress,
}

/// An arm action that an autopilot's output (SERVO_OUTPUT_RAW, as ArduSub's joystick buttons
/// drive its actuator outputs) or a mission's MAV_CMD_DO_SET_ACTUATOR can trigger.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OutputAction {
    /// High: close the jaws; low: open them.
    Jaws,
    /// High: stow.
    Stow,
    /// High: hold where the arm is.
    Hold,
    /// High: release what the jaws hold, else grab (one button for both).
    #[serde(rename = "jaws_toggle")]
    JawsToggle,
}

/// Where an output stands: high, low or in between (no action).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutputLevel {
    Low,
    Mid,
    High,
}

impl OutputLevel {
    /// A servo output's pulse width: above 1700 µs high, below 1300 µs low (1500 is neutral;
    /// 0 means the output is off).
    pub fn of_pwm(us: u16) -> Self {
        match us {
            1701.. => OutputLevel::High,
            1..=1299 => OutputLevel::Low,
            _ => OutputLevel::Mid,
        }
    }

    /// An actuator value of DO_SET_ACTUATOR, -1..1: above 0.5 high, below -0.5 low.
    pub fn of_actuator(v: f32) -> Self {
        if v > 0.5 {
            OutputLevel::High
        } else if v < -0.5 {
            OutputLevel::Low
        } else {
            OutputLevel::Mid
        }
    }
}

impl OutputAction {
    /// The request this action makes at `level`, if any.
    pub fn intent(self, level: OutputLevel) -> Option<Intent> {
        match (self, level) {
            (OutputAction::Jaws, OutputLevel::High) => Some(Intent::Jaws(JawAction::Close)),
            (OutputAction::Jaws, OutputLevel::Low) => Some(Intent::Jaws(JawAction::Open)),
            (OutputAction::Stow, OutputLevel::High) => Some(Intent::Stow { duration_s: None }),
            (OutputAction::Hold, OutputLevel::High) => Some(Intent::Hold),
            (OutputAction::JawsToggle, OutputLevel::High) => Some(Intent::Jaws(JawAction::Toggle)),
            _ => None,
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            OutputAction::Jaws => "jaws",
            OutputAction::Stow => "stow",
            OutputAction::Hold => "hold",
            OutputAction::JawsToggle => "jaws_toggle",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_toggle_button_toggles_the_jaws_when_pressed() {
        let a: OutputAction = serde_json::from_str("\"jaws_toggle\"").unwrap();
        assert_eq!(a, OutputAction::JawsToggle);
        assert_eq!(a.as_str(), "jaws_toggle");
        assert_eq!(
            a.intent(OutputLevel::High),
            Some(Intent::Jaws(JawAction::Toggle))
        );
        assert_eq!(a.intent(OutputLevel::Low), None);
    }
}
