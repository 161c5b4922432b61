//! What the arm publishes: the [`Telemetry`] snapshot, written by the cycle into a
//! `tokio::sync::watch` channel (never waiting) and read by the link when a stream is due.

use super::kind::{ControllerKind, ForceSource};
use super::machine::OperatingState;

/// Joint state, up to 8 joints from the base outwards (rad or m; rad/s or m/s; A; N.m or N).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointTelemetry {
    pub t_s: f64,
    pub count: u8,
    pub position: [f32; 8],
    pub velocity: [f32; 8],
    pub current_a: [f32; 8],
    /// Measured from the motor currents through the joints' transmissions.
    pub torque_nm: [f32; 8],
    /// Commanded in the last cycle, after the limiter; NaN while the outputs are off.
    pub torque_setpoint_nm: [f32; 8],
    /// The limiter's clamps on each joint in the last cycle ([`crate::control::limiter::flags`],
    /// the dialect's MANIPULATOR_JOINT_LIMIT bits).
    pub limit_flags: [u8; 8],
}

impl Default for JointTelemetry {
    fn default() -> Self {
        Self {
            t_s: 0.0,
            count: 0,
            position: [f32::NAN; 8],
            velocity: [f32::NAN; 8],
            current_a: [f32::NAN; 8],
            torque_nm: [f32::NAN; 8],
            torque_setpoint_nm: [f32::NAN; 8],
            limit_flags: [0; 8],
        }
    }
}

/// Tool point: pose and twist in the base frame; pose in the world frame when known.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ToolTelemetry {
    pub t_s: f64,
    pub position_base_m: [f32; 3],
    /// q_base_tool [w, x, y, z].
    pub q_base_tool: [f32; 4],
    pub velocity_base_m_s: [f32; 3],
    pub angular_velocity_base_rad_s: [f32; 3],
    pub position_ned_m: Option<[f32; 3]>,
    pub q_ned_tool: Option<[f32; 4]>,
}

impl Default for ToolTelemetry {
    fn default() -> Self {
        Self {
            t_s: 0.0,
            position_base_m: [f32::NAN; 3],
            q_base_tool: [1.0, 0.0, 0.0, 0.0],
            velocity_base_m_s: [0.0; 3],
            angular_velocity_base_rad_s: [0.0; 3],
            position_ned_m: None,
            q_ned_tool: None,
        }
    }
}

/// Contact wrench on the tool (base frame, N and N.m) and the force setpoint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WrenchTelemetry {
    pub t_s: f64,
    pub force_n: [f32; 3],
    pub torque_nm: [f32; 3],
    pub source: Option<ForceSource>,
    pub force_setpoint_n: f32,
    pub force_limit_n: f32,
    /// The force guard's force (what the force limit judges), its uncertainty and source.
    pub guard_force_n: [f32; 3],
    pub guard_uncertainty_n: f32,
    pub guard_source: Option<ForceSource>,
    /// How long the sensorless estimate has been blind in contact, s (0 while it sees, out
    /// of contact, or with the sensor): MANIPULATOR_STATUS.force_blind_time.
    pub blind_s: f32,
}

impl Default for WrenchTelemetry {
    fn default() -> Self {
        Self {
            t_s: 0.0,
            force_n: [f32::NAN; 3],
            torque_nm: [f32::NAN; 3],
            source: None,
            force_setpoint_n: 0.0,
            force_limit_n: 0.0,
            guard_force_n: [f32::NAN; 3],
            guard_uncertainty_n: f32::NAN,
            guard_source: None,
            blind_s: 0.0,
        }
    }
}

/// The cycle's timing.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TimingTelemetry {
    pub cycle_rate_hz: f32,
    pub deadline_misses: u32,
    /// Compute time of the last cycle, s.
    pub compute_s: f32,
    /// 99th percentiles since the start, s: a cycle's start after its deadline, the law's
    /// update, the bus's read + write, and a streamed setpoint's arrival to the first arm
    /// write after it. MANIPULATOR_STATUS has no fields for them: the log carries them.
    pub jitter_p99_s: f32,
    pub compute_p99_s: f32,
    pub bus_p99_s: f32,
    pub setpoint_latency_p99_s: f32,
}

/// Everything the component streams, as the runtime last published it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Telemetry {
    pub state: OperatingState,
    /// MANIPULATOR_MODE value.
    pub mode: u8,
    pub controller: Option<ControllerKind>,
    /// MANIPULATOR_FAULT bits.
    pub fault_flags: u32,
    pub teleop: bool,
    pub joints: JointTelemetry,
    pub tool: ToolTelemetry,
    pub wrench: WrenchTelemetry,
    pub timing: TimingTelemetry,
    pub grip: GripTelemetry,
}

/// The jaws (MANIPULATOR_STATUS's grip fields).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct GripTelemetry {
    /// MANIPULATOR_GRIP bits ([`GripTelemetry::SQUEEZING`], ...).
    pub flags: u8,
    /// The jaws' opening, m, when they were read.
    pub opening_m: Option<f32>,
    /// The width of the object held, m.
    pub grasp_width_m: Option<f32>,
}

impl GripTelemetry {
    pub const SQUEEZING: u8 = 1;
    pub const GRASPED: u8 = 2;
    pub const LOST: u8 = 4;
}
