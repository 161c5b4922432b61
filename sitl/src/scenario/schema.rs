//! The scenario file's tables as serde types, with their defaults and the small queries on
//! them (phase timing, tool targets, orientation modes).

use nalgebra::{Matrix3, Vector3};
use serde::Deserialize;

use crate::contact::{rpy, ContactFrame, SurfaceParams};
use crate::io::WireFaults;
use mavarm::control::min_jerk;
use mavarm::control::{IkOptions, OrientationMode};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ArmName {
    Alpha5,
    Bravo7,
}

impl ArmName {
    pub const ALL: [ArmName; 2] = [ArmName::Alpha5, ArmName::Bravo7];

    pub fn as_str(&self) -> &'static str {
        match self {
            ArmName::Alpha5 => "alpha5",
            ArmName::Bravo7 => "bravo7",
        }
    }

    /// The name as written in a scenario (`"alpha5"`, `"bravo7"`).
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|a| a.as_str() == name)
    }

    /// Joints of the arm's chain (jaws excluded), as in `config/arms/<name>.toml`.
    pub fn dof(&self) -> usize {
        match self {
            ArmName::Alpha5 => 4,
            ArmName::Bravo7 => 6,
        }
    }

    /// Whether the arm can carry the wrist force/torque sensor (an option of the Bravo arms).
    pub fn has_force_torque_option(&self) -> bool {
        matches!(self, ArmName::Bravo7)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Protocol {
    Bpl,
    Dxl,
}

/// A number, or a `[lo, hi]` range drawn uniformly from the seed.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(untagged)]
pub enum Draw {
    Fixed(f64),
    Range([f64; 2]),
}

fn one() -> Draw {
    Draw::Fixed(1.0)
}
fn zero() -> Draw {
    Draw::Fixed(0.0)
}

/// `[mismatch]`: how the TRUE arm differs from the controller's config. Scales multiply, the
/// centre-of-buoyancy offset adds (per axis, body frame). Per-body / per-joint draws.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Mismatch {
    pub mass_scale: Draw,
    pub inertia_scale: Draw,
    pub volume_scale: Draw,
    pub cob_offset_m: Draw,
    pub drag_coefficient_scale: Draw,
    pub added_mass_scale: Draw,
    pub friction_scale: Draw,
    pub torque_constant_scale: Draw,
    /// Static / Coulomb friction of the true joints.
    pub static_friction_ratio: f64,
    /// The true joints' friction is the controller's model: viscous and Coulomb as the arm
    /// file says, through the model's smooth sign, with no stick/slip and no breakaway (the
    /// draws of the other terms are unchanged). The run that tells how much of an error
    /// friction mismatch explains.
    pub friction_as_model: bool,
}

impl Default for Mismatch {
    fn default() -> Self {
        Self {
            mass_scale: one(),
            inertia_scale: one(),
            volume_scale: one(),
            cob_offset_m: zero(),
            drag_coefficient_scale: one(),
            added_mass_scale: one(),
            friction_scale: one(),
            torque_constant_scale: one(),
            static_friction_ratio: 1.3,
            friction_as_model: false,
        }
    }
}

/// `[initial]`
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Initial {
    pub joint_positions_rad: Vec<f64>,
    #[serde(default)]
    pub jaw_position_m: f64,
}

/// `[water]`
#[derive(Debug, Clone, PartialEq, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Water {
    /// Current relative to the earth, world (NED) frame.
    pub current_world_m_s: [f64; 3],
}

/// `[sensors]`: optional sensors of the simulated arm.
///
/// `force_torque = true` fits the Bravo 7's optional wrist force/torque sensor (refused for an
/// arm without that option: the Alpha 5). The plant then fills `SimArm::force_torque` every
/// physics step and the BPL emulator answers FORCE_TORQUE (0xD8) for device 0x0D with it.
/// What it reads: the wrench the environment (contact) applies to the tool, referred to the
/// sensor origin and expressed in the sensor frame, force N then torque N·m (the order of the
/// FORCE_TORQUE packet: fx, fy, fz, tx, ty, tz). The sensor frame has the TOOL frame's axes and
/// its origin at `ft_origin_tool_m` (tool frame), by default the Bravo 7's wrist flange, 0.12 m
/// behind the tool point along the tool x axis (the last, fixed DH row of
/// `config/arms/bravo7.toml`): the sensor sits between the wrist-rotate joint and the jaws. The
/// jaws' own weight and buoyancy are not in the reading (as after a tare); `ft_*_bias` add a
/// constant offset, `ft_*_noise_std` white Gaussian noise per axis drawn from the scenario's
/// seed (its own stream: switching the sensor on does not change any other draw).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Sensors {
    pub force_torque: bool,
    pub ft_origin_tool_m: [f64; 3],
    pub ft_force_noise_std_n: f64,
    pub ft_torque_noise_std_nm: f64,
    pub ft_force_bias_n: [f64; 3],
    pub ft_torque_bias_nm: [f64; 3],
}

/// Default sensor origin in the tool frame: the Bravo 7's wrist flange.
pub const BRAVO7_FT_ORIGIN_TOOL_M: [f64; 3] = [-0.12, 0.0, 0.0];

impl Default for Sensors {
    fn default() -> Self {
        Self {
            force_torque: false,
            ft_origin_tool_m: BRAVO7_FT_ORIGIN_TOOL_M,
            ft_force_noise_std_n: 0.0,
            ft_torque_noise_std_nm: 0.0,
            ft_force_bias_n: [0.0; 3],
            ft_torque_bias_nm: [0.0; 3],
        }
    }
}

/// `[plant]`: sensor and stop details of the simulated devices.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantSection {
    pub position_resolution_rad: f64,
    pub velocity_filter_hz: f64,
    pub current_noise_std_a: f64,
    pub sensor_delay_steps: usize,
    pub stop_stiffness_nm_per_rad: f64,
    pub stop_damping_nm_s_per_rad: f64,
    pub temperature_c: f64,
    pub supply_voltage_v: f64,
}

impl Default for PlantSection {
    fn default() -> Self {
        let s = crate::plant::SensorSpec::default();
        let st = crate::plant::StopSpec::default();
        Self {
            position_resolution_rad: s.position_resolution_rad,
            velocity_filter_hz: s.velocity_filter_hz,
            current_noise_std_a: s.current_noise_std_a,
            sensor_delay_steps: s.delay_steps,
            stop_stiffness_nm_per_rad: st.stiffness_nm_per_rad,
            stop_damping_nm_s_per_rad: st.damping_nm_s_per_rad,
            temperature_c: s.temperature_c,
            supply_voltage_v: s.supply_voltage_v,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObstacleKind {
    Plane,
    Box,
}

/// `[[contact.obstacle]]`
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObstacleConfig {
    pub name: String,
    pub kind: ObstacleKind,
    #[serde(default)]
    pub frame: ContactFrame,
    /// Plane: a point on it. Box: its centre.
    pub position_m: [f64; 3],
    /// Plane: the outward normal (into free space).
    #[serde(default)]
    pub normal: Option<[f64; 3]>,
    /// Box: half extents and orientation.
    #[serde(default)]
    pub half_extents_m: Option<[f64; 3]>,
    #[serde(default)]
    pub rpy_rad: [f64; 3],
    /// Overrides `[contact.surface]` for this obstacle.
    #[serde(default)]
    pub surface: Option<SurfaceParams>,
}

/// `[contact]`
#[derive(Debug, Clone, PartialEq, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct ContactSection {
    pub surface: SurfaceParams,
    pub obstacle: Vec<ObstacleConfig>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultKind {
    /// The device answers nothing from `start_s` to `end_s` (the emulator's).
    Silent,
    /// The serial port disappears at `start_s` (and comes back at `end_s`, if given) (the pty's).
    Unplug,
    /// The joint locks mechanically and reports a stall (the plant's).
    Stall,
    /// The device reports over-temperature (the plant's).
    OverTemperature,
}

/// `[[faults.event]]`
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultEvent {
    pub kind: FaultKind,
    pub start_s: f64,
    #[serde(default)]
    pub end_s: Option<f64>,
    /// Joint name (stall, over_temperature) ...
    #[serde(default)]
    pub joint: Option<String>,
    /// ... or device id (silent, over_temperature).
    #[serde(default)]
    pub device_id: Option<u8>,
}

impl FaultEvent {
    pub fn active_at(&self, t: f64) -> bool {
        t >= self.start_s && self.end_s.is_none_or(|e| t < e)
    }
}

/// `[faults]`
#[derive(Debug, Clone, PartialEq, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Faults {
    pub wire: WireFaults,
    pub event: Vec<FaultEvent>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PhaseKind {
    Free,
    Approach,
    Contact,
    Slide,
    Retract,
    Hold,
}

impl PhaseKind {
    pub fn as_str(&self) -> &'static str {
        match self {
            PhaseKind::Free => "free",
            PhaseKind::Approach => "approach",
            PhaseKind::Contact => "contact",
            PhaseKind::Slide => "slide",
            PhaseKind::Retract => "retract",
            PhaseKind::Hold => "hold",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Trajectory {
    /// Minimum-jerk line from where the phase starts to the target, over `move_time_s`.
    #[default]
    Line,
    /// The target at once.
    Step,
    /// A circle (see [`Circle`]), entered from the start with a line over `move_time_s`.
    Circle,
}

/// A circular tool path: `c + r (cos φ u + sin φ v)`, `φ = 2π t / period`, u, v ⟂ normal.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Circle {
    pub center_m: [f64; 3],
    pub radius_m: f64,
    pub normal: [f64; 3],
    pub period_s: f64,
}

impl Circle {
    pub(crate) fn point(&self, t: f64) -> Vector3<f64> {
        let n = Vector3::from(self.normal).normalize();
        let a = if n.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        let u = (a - n * a.dot(&n)).normalize();
        let v = n.cross(&u);
        let ph = std::f64::consts::TAU * t / self.period_s;
        Vector3::from(self.center_m) + (u * ph.cos() + v * ph.sin()) * self.radius_m
    }
}

/// `[[phase]]`: one step of the task.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Phase {
    pub name: String,
    pub kind: PhaseKind,
    pub duration_s: f64,
    /// Frame of `tool_position_m`, `tool_rpy_rad` and `circle`. (Joint-target phases are scored
    /// in the base frame, against the tool point of the joint target.)
    #[serde(default)]
    pub frame: ContactFrame,
    #[serde(default)]
    pub tool_position_m: Option<[f64; 3]>,
    #[serde(default)]
    pub tool_rpy_rad: Option<[f64; 3]>,
    /// How the IK treats `tool_rpy_rad` (see [`OrientationMode`]): `"full"` (6-D pose, needs
    /// 6 joints), `"position_first"` (the position exactly, the orientation only with the
    /// motion left over) or `"free"` (ignored). Default: `"full"` on a 6-joint arm,
    /// `"position_first"` on a smaller one, `"free"` without `tool_rpy_rad`.
    #[serde(default)]
    pub orientation: Option<OrientationMode>,
    /// A joint-space target instead of a tool target (chain order).
    #[serde(default)]
    pub joint_positions_rad: Option<Vec<f64>>,
    /// Normal force to regulate (0 in free space), N.
    #[serde(default)]
    pub force_setpoint_n: f64,
    #[serde(default)]
    pub trajectory: Trajectory,
    /// Time to reach the target (default: 60 % of the phase), s.
    #[serde(default)]
    pub move_time_s: Option<f64>,
    #[serde(default)]
    pub circle: Option<Circle>,
    #[serde(default)]
    pub jaw_position_m: Option<f64>,
    /// A jaw action taken as the phase begins, through the library's gripper (the grip
    /// current, grasp and loss detection): `"grab"`, `"release"`, `"hold"` or `"toggle"`.
    #[serde(default)]
    pub jaw: Option<JawPhaseAction>,
}

/// `[[phase]] jaw`: what the jaws are told as the phase begins.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JawPhaseAction {
    Grab,
    Release,
    Hold,
    Toggle,
}

impl JawPhaseAction {
    pub fn action(self) -> mavarm::task::JawAction {
        use mavarm::task::JawAction as J;
        match self {
            JawPhaseAction::Grab => J::Close,
            JawPhaseAction::Release => J::Open,
            JawPhaseAction::Hold => J::Hold,
            JawPhaseAction::Toggle => J::Toggle,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectShape {
    Cylinder,
    Box,
}

/// `[[object]]`: something the jaws can pick up, resting in the world (NED) until they do
/// (see `plant::objects`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectConfig {
    pub name: String,
    pub shape: ObjectShape,
    /// Cylinder: held across its diameter.
    #[serde(default)]
    pub radius_m: Option<f64>,
    #[serde(default)]
    pub length_m: Option<f64>,
    /// Box: held across `size_m[1]`.
    #[serde(default)]
    pub size_m: Option<[f64; 3]>,
    pub mass_kg: f64,
    /// Default: the shape's volume.
    #[serde(default)]
    pub volume_m3: Option<f64>,
    /// Between the finger pads and the object.
    pub friction_coefficient: f64,
    /// Where it rests, world frame (NED), m.
    pub position_m: [f64; 3],
    /// How far it slides in the fingers before it is out of them (default 10 mm), m.
    #[serde(default)]
    pub grip_depth_m: Option<f64>,
    /// The tool point this close to its centre has it between the fingers (default 20 mm), m.
    #[serde(default)]
    pub capture_radius_m: Option<f64>,
}

impl Phase {
    pub fn move_time(&self) -> f64 {
        self.move_time_s
            .unwrap_or(0.6 * self.duration_s)
            .clamp(1e-3, self.duration_s.max(1e-3))
    }

    /// Tool target (phase frame) `tau` s into the phase, starting from `start`.
    pub fn tool_target(&self, tau: f64, start: &Vector3<f64>) -> Option<Vector3<f64>> {
        let s = min_jerk(tau / self.move_time());
        match self.trajectory {
            Trajectory::Circle => {
                let c = self.circle?;
                let p0 = c.point(0.0);
                let tm = self.move_time();
                if tau < tm {
                    Some(start + (p0 - start) * s)
                } else {
                    Some(c.point(tau - tm))
                }
            }
            Trajectory::Step => self.tool_position_m.map(Vector3::from),
            Trajectory::Line => self
                .tool_position_m
                .map(|p| start + (Vector3::from(p) - start) * s),
        }
    }

    pub fn tool_rotation(&self) -> Option<Matrix3<f64>> {
        self.tool_rpy_rad.map(rpy)
    }

    /// The orientation mode on an arm of `n` joints (the default when not given, see
    /// [`Phase::orientation`]).
    pub fn orientation_mode(&self, n: usize) -> OrientationMode {
        match (self.tool_rpy_rad, self.orientation) {
            (None, _) => OrientationMode::Free,
            (Some(_), Some(m)) => m,
            (Some(_), None) if n >= 6 => OrientationMode::Full,
            (Some(_), None) => OrientationMode::PositionFirst,
        }
    }

    /// What the IK gets for this phase on an `n`-joint arm: the target rotation (base frame)
    /// if the orientation counts, and the options (`base` with the priority set).
    pub fn ik_request(
        &self,
        n: usize,
        rotation_base: Option<Matrix3<f64>>,
        base: &IkOptions,
    ) -> (Option<Matrix3<f64>>, IkOptions) {
        let mode = self.orientation_mode(n);
        let opt = IkOptions {
            orientation: mode,
            ..*base
        };
        let rot = if mode == OrientationMode::Free {
            None
        } else {
            rotation_base
        };
        (rot, opt)
    }
}

fn d_physics() -> f64 {
    2000.0
}
fn d_controller() -> f64 {
    200.0
}
fn d_log() -> f64 {
    100.0
}
fn d_rho() -> f64 {
    mavarm::model::SEA_WATER_DENSITY_KG_M3
}

/// A scenario file.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub arm: ArmName,
    pub protocol: Protocol,
    pub seed: u64,
    #[serde(default = "d_physics")]
    pub physics_rate_hz: f64,
    /// Rate of the built-in hold controller in the sim-only runner.
    #[serde(default = "d_controller")]
    pub controller_rate_hz: f64,
    #[serde(default = "d_log")]
    pub log_rate_hz: f64,
    /// Default: the sum of the phases.
    #[serde(default)]
    pub duration_s: Option<f64>,
    #[serde(default = "d_rho")]
    pub water_density_kg_m3: f64,
    pub initial: Initial,
    #[serde(default)]
    pub mismatch: Mismatch,
    #[serde(default)]
    pub water: Water,
    #[serde(default)]
    pub plant: PlantSection,
    /// The vehicle-motion model's own section (waves, heave, pitch ...), passed through.
    #[serde(default)]
    pub vehicle: toml::Table,
    #[serde(default)]
    pub contact: ContactSection,
    #[serde(default)]
    pub faults: Faults,
    #[serde(default)]
    pub sensors: Sensors,
    /// Objects the jaws can pick up.
    #[serde(default)]
    pub object: Vec<ObjectConfig>,
    /// The current the library's gripper grips with (default: half the jaw's limit), A.
    #[serde(default)]
    pub grip_current_a: Option<f64>,
    pub phase: Vec<Phase>,
    /// `[arm_override.<arm>]`: partial scenario tables deep-merged into the file when that arm
    /// is selected (see [`Scenario::parse_for_arm`]). Kept as written, for reference.
    #[serde(default)]
    pub arm_override: toml::Table,
}
