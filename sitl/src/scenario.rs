//! Scenario files (`sitl/scenarios/*.toml`): the arm, the seed, the model mismatch, the water,
//! the vehicle (opaque table for the vehicle-motion model), the contact environment, the faults
//! and the task as a list of phases; and an in-process runner of a scenario with the built-in
//! [`HoldController`] (the sim-only demo, and the tests' end-to-end check).
//!
//! Frames: `world` is NED with the vehicle's nominal start position at the origin (yaw 0);
//! `base` is the arm's base frame (DH {0}, as mounted on the vehicle). Every key carries its unit.
//!
//! One file serves several arms: `[arm_override.<arm>]` (`alpha5`, `bravo7`) holds a partial
//! scenario that is deep-merged into the file when that arm is selected
//! ([`Scenario::load_for_arm`], [`merge_override`]): tables merge key by key, `[[phase]]` and
//! `[[contact.obstacle]]` element by element on their `name`, anything else replaces. A tool
//! target's orientation is treated per phase as `orientation = "full" | "position_first" |
//! "free"` ([`OrientationMode`]; an arm with fewer than 6 joints cannot take "full"). `[sensors]`
//! switches on the Bravo 7's wrist force/torque sensor ([`Sensors`]).

// Joint loops index several parallel fixed-size arrays at once.
#![allow(clippy::needless_range_loop)]
// Checks are written `!(x > lo)` on purpose: NaN must fail them.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use std::path::Path;

use nalgebra::{Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;

use mavarm::model::{Model, ModelError, ModelParams, MAX_DOF};

use crate::contact::{rpy, ContactFrame, Environment, Obstacle, Shape, SurfaceParams};
use crate::hold::{ik_dls, HoldController, IkOptions, OrientationMode};
use crate::io::{DeviceMode, WireFaults};
use crate::plant::{
    ActuatorSpec, BaseMotionSource, JawSpec, Plant, PlantConfig, PlantError, PlantFault,
    PlantFaultKind, GRAVITY_M_S2,
};
use crate::report::{PhaseInfo, ReportSample};
use crate::targets::PhaseTracker;

/// Errors loading, validating or running a scenario; they name the file or field.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("{path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: {source}")]
    Parse {
        path: String,
        source: Box<toml::de::Error>,
    },
    #[error("{field}: {reason}")]
    Invalid { field: String, reason: String },
    #[error("phase {phase:?}: tool target not reachable (IK residual {residual_m:.4} m)")]
    Unreachable { phase: String, residual_m: f64 },
    #[error("plant: {0}")]
    Plant(#[from] PlantError),
    #[error("model: {0}")]
    Model(#[from] ModelError),
}

fn invalid(field: impl Into<String>, reason: impl Into<String>) -> ScenarioError {
    ScenarioError::Invalid {
        field: field.into(),
        reason: reason.into(),
    }
}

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

impl Draw {
    fn draw(&self, rng: &mut ChaCha8Rng) -> f64 {
        match *self {
            Draw::Fixed(v) => v,
            Draw::Range([lo, hi]) => {
                let u: f64 = rng.gen();
                lo + (hi - lo) * u
            }
        }
    }
    fn check(&self, field: &str, min: f64) -> Result<(), ScenarioError> {
        let ok = match *self {
            Draw::Fixed(v) => v.is_finite() && v >= min,
            Draw::Range([lo, hi]) => lo.is_finite() && hi.is_finite() && lo <= hi && lo >= min,
        };
        if ok {
            Ok(())
        } else {
            Err(invalid(
                format!("mismatch.{field}"),
                format!("must be finite, >= {min} (ranges lo <= hi)"),
            ))
        }
    }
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
        }
    }
}

impl Mismatch {
    fn validate(&self) -> Result<(), ScenarioError> {
        self.mass_scale.check("mass_scale", 0.0)?;
        self.inertia_scale.check("inertia_scale", 0.0)?;
        self.volume_scale.check("volume_scale", 0.0)?;
        self.cob_offset_m.check("cob_offset_m", f64::NEG_INFINITY)?;
        self.drag_coefficient_scale
            .check("drag_coefficient_scale", 0.0)?;
        self.added_mass_scale.check("added_mass_scale", 0.0)?;
        self.friction_scale.check("friction_scale", 0.0)?;
        self.torque_constant_scale
            .check("torque_constant_scale", 0.0)?;
        if !(self.static_friction_ratio.is_finite() && self.static_friction_ratio >= 1.0) {
            return Err(invalid("mismatch.static_friction_ratio", "must be >= 1"));
        }
        Ok(())
    }

    /// The true model and actuators from the nominal ones; deterministic in `seed`.
    pub fn apply(
        &self,
        nominal: &ModelParams,
        actuators: &[ActuatorSpec],
        seed: u64,
    ) -> (ModelParams, Vec<ActuatorSpec>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x6d69_736d_6174_6368);
        let mut p = nominal.clone();
        for j in &mut p.joints {
            for b in &mut j.bodies {
                b.mass_kg *= self.mass_scale.draw(&mut rng);
                b.inertia_com_kg_m2 *= self.inertia_scale.draw(&mut rng);
                b.volume_m3 *= self.volume_scale.draw(&mut rng);
                for k in 0..3 {
                    b.cob_m[k] += self.cob_offset_m.draw(&mut rng);
                }
            }
            let f = self.friction_scale.draw(&mut rng);
            j.friction_viscous *= f;
            j.friction_coulomb *= f;
        }
        let d = self.drag_coefficient_scale.draw(&mut rng);
        p.water.drag_coefficient_normal *= d;
        p.water.drag_coefficient_axial *= d;
        p.water.linear_drag_n_s_per_m2 *= d;
        p.water.added_mass_coefficient *= self.added_mass_scale.draw(&mut rng);
        let acts = actuators
            .iter()
            .zip(&p.joints)
            .map(|(a, j)| ActuatorSpec {
                torque_per_amp_nm_per_a: a.torque_per_amp_nm_per_a
                    * self.torque_constant_scale.draw(&mut rng),
                friction_static_nm: j.friction_coulomb * self.static_friction_ratio,
                ..a.clone()
            })
            .collect();
        (p, acts)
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

impl Sensors {
    fn validate(&self) -> Result<(), ScenarioError> {
        let finite = |k: &str, v: &[f64]| {
            if v.iter().all(|x| x.is_finite()) {
                Ok(())
            } else {
                Err(invalid(format!("sensors.{k}"), "must be finite"))
            }
        };
        finite("ft_origin_tool_m", &self.ft_origin_tool_m)?;
        finite("ft_force_bias_n", &self.ft_force_bias_n)?;
        finite("ft_torque_bias_nm", &self.ft_torque_bias_nm)?;
        for (k, v) in [
            ("ft_force_noise_std_n", self.ft_force_noise_std_n),
            ("ft_torque_noise_std_nm", self.ft_torque_noise_std_nm),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(invalid(format!("sensors.{k}"), "must be finite and >= 0"));
            }
        }
        Ok(())
    }

    /// The plant's sensor, when there is one.
    pub fn force_torque_spec(&self) -> Option<crate::plant::ForceTorqueSpec> {
        self.force_torque.then(|| crate::plant::ForceTorqueSpec {
            t_tool_sensor: nalgebra::Isometry3::translation(
                self.ft_origin_tool_m[0],
                self.ft_origin_tool_m[1],
                self.ft_origin_tool_m[2],
            ),
            force_noise_std_n: self.ft_force_noise_std_n,
            torque_noise_std_nm: self.ft_torque_noise_std_nm,
            bias: [
                self.ft_force_bias_n[0],
                self.ft_force_bias_n[1],
                self.ft_force_bias_n[2],
                self.ft_torque_bias_nm[0],
                self.ft_torque_bias_nm[1],
                self.ft_torque_bias_nm[2],
            ],
        })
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

impl ContactSection {
    pub fn environment(&self) -> Result<Environment, ScenarioError> {
        let mut obs = Vec::new();
        for (i, o) in self.obstacle.iter().enumerate() {
            let f = |k: &str| format!("contact.obstacle[{i}].{k}");
            let p = Vector3::from(o.position_m);
            let shape = match o.kind {
                ObstacleKind::Plane => {
                    let n = Vector3::from(
                        o.normal
                            .ok_or_else(|| invalid(f("normal"), "a plane needs a normal"))?,
                    );
                    if !(n.norm() > 1e-9) {
                        return Err(invalid(f("normal"), "must be non-zero"));
                    }
                    Shape::Plane {
                        point: p,
                        normal: n.normalize(),
                    }
                }
                ObstacleKind::Box => {
                    let h = o
                        .half_extents_m
                        .ok_or_else(|| invalid(f("half_extents_m"), "a box needs half extents"))?;
                    if h.iter().any(|x| !(*x > 0.0)) {
                        return Err(invalid(f("half_extents_m"), "must be > 0"));
                    }
                    Shape::Box {
                        center: p,
                        rotation: rpy(o.rpy_rad),
                        half_extents: Vector3::from(h),
                    }
                }
            };
            let surface = o.surface.unwrap_or(self.surface);
            if !(surface.stiffness_n_per_m > 0.0
                && surface.damping_n_s_per_m >= 0.0
                && surface.friction_coefficient >= 0.0)
            {
                return Err(invalid(
                    f("surface"),
                    "stiffness must be > 0, damping and friction >= 0",
                ));
            }
            obs.push(Obstacle {
                name: o.name.clone(),
                frame: o.frame,
                shape,
                surface,
            });
        }
        Ok(Environment::new(obs))
    }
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
    fn point(&self, t: f64) -> Vector3<f64> {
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
            position_first: mode == OrientationMode::PositionFirst,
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

/// `5s⁴ − … `: the minimum-jerk profile 10s³ − 15s⁴ + 6s⁵ on [0, 1], clamped.
pub fn min_jerk(s: f64) -> f64 {
    let s = s.clamp(0.0, 1.0);
    s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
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
    1025.0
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
    pub phase: Vec<Phase>,
    /// `[arm_override.<arm>]`: partial scenario tables deep-merged into the file when that arm
    /// is selected (see [`Scenario::parse_for_arm`]). Kept as written, for reference.
    #[serde(default)]
    pub arm_override: toml::Table,
}

/// Deep merge of an override into a scenario table: tables merge key by key, recursively; an
/// array of tables that all have a string `name` (`[[phase]]`, `[[contact.obstacle]]`) merges
/// element by element on `name` (a new name is appended); anything else (values, other arrays,
/// an empty override array) replaces.
pub fn merge_override(base: &mut toml::Value, over: toml::Value) {
    fn name_of(v: &toml::Value) -> Option<&str> {
        v.as_table()?.get("name")?.as_str()
    }
    fn named(a: &[toml::Value]) -> bool {
        a.iter().all(|v| name_of(v).is_some())
    }
    match (base, over) {
        (toml::Value::Table(b), toml::Value::Table(o)) => {
            for (k, v) in o {
                match b.get_mut(&k) {
                    Some(bv) => merge_override(bv, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (toml::Value::Array(b), toml::Value::Array(o))
            if !o.is_empty() && named(b) && named(&o) =>
        {
            for item in o {
                let name = name_of(&item).unwrap_or_default().to_string();
                match b.iter_mut().find(|x| name_of(x) == Some(name.as_str())) {
                    Some(bi) => merge_override(bi, item),
                    None => b.push(item),
                }
            }
        }
        (b, o) => *b = o,
    }
}

impl Scenario {
    /// [`Scenario::load_for_arm`] with the file's own arm.
    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        Self::load_for_arm(path, None)
    }

    /// Read and parse a scenario file for `arm` (`None`: the file's `arm`); see
    /// [`Scenario::parse_for_arm`]. Errors name the file.
    pub fn load_for_arm(path: &Path, arm: Option<ArmName>) -> Result<Self, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::parse_for_arm(&text, arm).map_err(|e| match e {
            ScenarioError::Parse { path: p, source } => ScenarioError::Parse {
                path: p.replacen("<text>", &path.display().to_string(), 1),
                source,
            },
            ScenarioError::Invalid { field, reason } => ScenarioError::Invalid {
                field: format!("{}: {field}", path.display()),
                reason,
            },
            other => other,
        })
    }

    /// [`Scenario::parse_for_arm`] with the file's own arm.
    pub fn parse(text: &str) -> Result<Self, ScenarioError> {
        Self::parse_for_arm(text, None)
    }

    /// Parse a scenario for `arm` (`None`: the file's `arm`). When the file has an
    /// `[arm_override.<arm>]` table for the selected arm, it is deep-merged into the file first
    /// ([`merge_override`]) and `arm` is set to the selected one; then the scenario is checked,
    /// structurally and against the arm (joint counts, orientation modes, sensors). The
    /// overrides of the OTHER arms are checked the same way, so a broken override is found
    /// whichever arm runs (their errors name `arm_override.<arm>`).
    pub fn parse_for_arm(text: &str, arm: Option<ArmName>) -> Result<Self, ScenarioError> {
        let parse_err = |path: String| {
            move |e: toml::de::Error| ScenarioError::Parse {
                path,
                source: Box::new(e),
            }
        };
        let table: toml::Table = toml::from_str(text).map_err(parse_err("<text>".into()))?;
        let overrides = match table.get("arm_override") {
            None => toml::Table::new(),
            Some(toml::Value::Table(t)) => t.clone(),
            Some(_) => {
                return Err(invalid(
                    "arm_override",
                    "must be a table of [arm_override.<arm>] tables",
                ))
            }
        };
        for (k, v) in &overrides {
            if ArmName::from_name(k).is_none() {
                return Err(invalid(
                    format!("arm_override.{k}"),
                    format!(
                        "no arm {k:?} (one of {})",
                        ArmName::ALL.map(|a| a.as_str()).join(", ")
                    ),
                ));
            }
            if !v.is_table() {
                return Err(invalid(format!("arm_override.{k}"), "must be a table"));
            }
            if let Some(t) = v.as_table() {
                if t.contains_key("arm") || t.contains_key("arm_override") {
                    return Err(invalid(
                        format!("arm_override.{k}"),
                        "cannot set arm or arm_override",
                    ));
                }
            }
        }
        let own = match table.get("arm").and_then(|v| v.as_str()) {
            Some(a) => ArmName::from_name(a),
            None => None,
        };
        let selected = arm.or(own);
        let s = match selected {
            // the file as written: deserialised from the text, so errors carry line numbers
            Some(a) if Some(a) == own && !overrides.contains_key(a.as_str()) => {
                toml::from_str::<Scenario>(text).map_err(parse_err("<text>".into()))?
            }
            Some(a) => Self::merged(&table, &overrides, a)?,
            None => toml::from_str::<Scenario>(text).map_err(parse_err("<text>".into()))?,
        };
        s.validate()?;
        s.validate_arm()?;
        for other in ArmName::ALL {
            if Some(other) == selected || !overrides.contains_key(other.as_str()) {
                continue;
            }
            let f = |field: String| format!("arm_override.{}: {field}", other.as_str());
            let o = Self::merged(&table, &overrides, other).map_err(|e| match e {
                ScenarioError::Parse { path, source } => ScenarioError::Parse {
                    path: f(path),
                    source,
                },
                e => e,
            })?;
            o.validate()
                .and_then(|_| o.validate_arm())
                .map_err(|e| match e {
                    ScenarioError::Invalid { field, reason } => ScenarioError::Invalid {
                        field: f(field),
                        reason,
                    },
                    e => e,
                })?;
        }
        Ok(s)
    }

    /// The file's table with `arm` selected and its override merged in, deserialised.
    fn merged(
        table: &toml::Table,
        overrides: &toml::Table,
        arm: ArmName,
    ) -> Result<Self, ScenarioError> {
        let mut v = toml::Value::Table(table.clone());
        if let Some(o) = overrides.get(arm.as_str()) {
            merge_override(&mut v, o.clone());
        }
        if let toml::Value::Table(t) = &mut v {
            t.insert("arm".into(), toml::Value::String(arm.as_str().into()));
        }
        v.try_into().map_err(|e| ScenarioError::Parse {
            path: format!("<text> [arm_override.{}]", arm.as_str()),
            source: Box::new(e),
        })
    }

    /// Checks against the selected arm: joint counts, orientation modes, sensors. (Reachability
    /// needs the arm's model: [`Scenario::joint_targets`].)
    pub fn validate_arm(&self) -> Result<(), ScenarioError> {
        let n = self.arm.dof();
        let arm = self.arm.as_str();
        let hint = if self.arm_override.contains_key(arm) {
            String::new()
        } else {
            format!(" (an [arm_override.{arm}] table can give them)")
        };
        if self.initial.joint_positions_rad.len() != n {
            return Err(invalid(
                "initial.joint_positions_rad",
                format!(
                    "{} values for the {arm}'s {n} joints{hint}",
                    self.initial.joint_positions_rad.len()
                ),
            ));
        }
        for (i, p) in self.phase.iter().enumerate() {
            let f = |k: &str| format!("phase[{i}] ({}).{k}", p.name);
            if let Some(j) = &p.joint_positions_rad {
                if j.len() != n {
                    return Err(invalid(
                        f("joint_positions_rad"),
                        format!("{} values for the {arm}'s {n} joints{hint}", j.len()),
                    ));
                }
            }
            if p.orientation == Some(OrientationMode::Full) && n < 6 {
                return Err(invalid(
                    f("orientation"),
                    format!(
                        "\"full\" needs 6 joints, the {arm} has {n}: use \"position_first\" or \"free\""
                    ),
                ));
            }
            if p.orientation.is_some_and(|m| m != OrientationMode::Free) && p.tool_rpy_rad.is_none()
            {
                return Err(invalid(
                    f("orientation"),
                    "an orientation mode other than \"free\" needs tool_rpy_rad",
                ));
            }
        }
        if self.sensors.force_torque && !self.arm.has_force_torque_option() {
            return Err(invalid(
                "sensors.force_torque",
                format!("the {arm} has no force/torque sensor"),
            ));
        }
        Ok(())
    }

    /// Structural checks (the arm-dependent ones are in [`Scenario::joint_targets`]).
    pub fn validate(&self) -> Result<(), ScenarioError> {
        if !(self.physics_rate_hz >= 1000.0 && self.physics_rate_hz <= 1.0e5) {
            return Err(invalid("physics_rate_hz", "must be in [1000, 100000]"));
        }
        if !(self.controller_rate_hz > 0.0 && self.controller_rate_hz <= self.physics_rate_hz) {
            return Err(invalid(
                "controller_rate_hz",
                "must be in (0, physics_rate_hz]",
            ));
        }
        if !(self.log_rate_hz > 0.0 && self.log_rate_hz <= self.physics_rate_hz) {
            return Err(invalid("log_rate_hz", "must be in (0, physics_rate_hz]"));
        }
        if !(self.water_density_kg_m3 >= 0.0 && self.water_density_kg_m3 < 2000.0) {
            return Err(invalid("water_density_kg_m3", "must be in [0, 2000)"));
        }
        if self.duration_s.is_some_and(|d| !(d > 0.0)) {
            return Err(invalid("duration_s", "must be > 0"));
        }
        self.mismatch.validate()?;
        self.sensors.validate()?;
        self.contact.environment()?;
        if self.phase.is_empty() {
            return Err(invalid("phase", "at least one [[phase]] is needed"));
        }
        for (i, p) in self.phase.iter().enumerate() {
            let f = |k: &str| format!("phase[{i}] ({}).{k}", p.name);
            if !(p.duration_s > 0.0 && p.duration_s.is_finite()) {
                return Err(invalid(f("duration_s"), "must be > 0"));
            }
            if !(p.force_setpoint_n >= 0.0 && p.force_setpoint_n.is_finite()) {
                return Err(invalid(f("force_setpoint_n"), "must be >= 0"));
            }
            let has_tool = p.tool_position_m.is_some()
                || (p.trajectory == Trajectory::Circle && p.circle.is_some());
            if !has_tool && p.joint_positions_rad.is_none() {
                return Err(invalid(
                    f("tool_position_m"),
                    "every phase needs a tool target or joint_positions_rad",
                ));
            }
            if p.trajectory == Trajectory::Circle {
                let c = p.circle.ok_or_else(|| {
                    invalid(f("circle"), "trajectory = \"circle\" needs [phase.circle]")
                })?;
                if !(c.radius_m > 0.0 && c.period_s > 0.0 && Vector3::from(c.normal).norm() > 1e-9)
                {
                    return Err(invalid(
                        f("circle"),
                        "radius_m and period_s must be > 0, normal non-zero",
                    ));
                }
            }
            if p.kind == PhaseKind::Contact || p.kind == PhaseKind::Slide {
                if self.contact.obstacle.is_empty() {
                    return Err(invalid(
                        f("kind"),
                        "a contact/slide phase needs a [[contact.obstacle]]",
                    ));
                }
            } else if p.force_setpoint_n != 0.0 {
                return Err(invalid(
                    f("force_setpoint_n"),
                    "only contact and slide phases have a force set-point",
                ));
            }
        }
        for (i, e) in self.faults.event.iter().enumerate() {
            let f = |k: &str| format!("faults.event[{i}].{k}");
            if !(e.start_s >= 0.0) || e.end_s.is_some_and(|x| !(x > e.start_s)) {
                return Err(invalid(f("end_s"), "need 0 <= start_s < end_s"));
            }
            match e.kind {
                FaultKind::Stall if e.joint.is_none() => {
                    return Err(invalid(f("joint"), "a stall names its joint"))
                }
                FaultKind::Silent if e.device_id.is_none() => {
                    return Err(invalid(f("device_id"), "silent needs a device_id"))
                }
                FaultKind::OverTemperature if e.joint.is_none() && e.device_id.is_none() => {
                    return Err(invalid(
                        f("joint"),
                        "over_temperature needs a joint or device_id",
                    ))
                }
                _ => {}
            }
        }
        Ok(())
    }

    pub fn total_duration_s(&self) -> f64 {
        self.duration_s
            .unwrap_or_else(|| self.phase.iter().map(|p| p.duration_s).sum())
    }

    /// Phase starts and metadata.
    pub fn phase_infos(&self) -> Vec<PhaseInfo> {
        let mut t = 0.0;
        self.phase
            .iter()
            .map(|p| {
                let i = PhaseInfo {
                    name: p.name.clone(),
                    kind: p.kind.as_str().into(),
                    start_s: t,
                    duration_s: p.duration_s,
                    force_setpoint_n: p.force_setpoint_n,
                };
                t += p.duration_s;
                i
            })
            .collect()
    }

    /// Index of the phase active at `t` (the last one after the end).
    pub fn phase_at(&self, t: f64) -> usize {
        let mut end = 0.0;
        for (i, p) in self.phase.iter().enumerate() {
            end += p.duration_s;
            if t < end {
                return i;
            }
        }
        self.phase.len() - 1
    }

    /// The plant's faults, resolved against the joint names (chain order) and device ids
    /// (`device_ids[k]` for joint k, `jaw_device_id` for the jaws).
    pub fn plant_faults(
        &self,
        joint_names: &[String],
        device_ids: &[u8],
        jaw_device_id: Option<u8>,
    ) -> Result<Vec<PlantFault>, ScenarioError> {
        let mut out = Vec::new();
        for (i, e) in self.faults.event.iter().enumerate() {
            let by_name = |name: &str| joint_names.iter().position(|j| j == name);
            let idx = match (&e.joint, e.device_id) {
                (Some(j), _) => Some(by_name(j).ok_or_else(|| {
                    invalid(
                        format!("faults.event[{i}].joint"),
                        format!("no joint {j:?}"),
                    )
                })?),
                (None, Some(id)) => device_ids
                    .iter()
                    .position(|d| *d == id)
                    .or((jaw_device_id == Some(id)).then_some(joint_names.len())),
                _ => None,
            };
            let kind = match e.kind {
                FaultKind::Stall => idx.map(|joint| PlantFaultKind::Stall { joint }),
                FaultKind::OverTemperature => {
                    idx.map(|device| PlantFaultKind::OverTemperature { device })
                }
                FaultKind::Silent | FaultKind::Unplug => None,
            };
            if let Some(kind) = kind {
                out.push(PlantFault {
                    kind,
                    start_s: e.start_s,
                    end_s: e.end_s,
                });
            }
        }
        Ok(out)
    }

    /// The events the emulator / pty carry out (silent device, unplug).
    pub fn wire_events(&self) -> impl Iterator<Item = &FaultEvent> {
        self.faults
            .event
            .iter()
            .filter(|e| matches!(e.kind, FaultKind::Silent | FaultKind::Unplug))
    }

    /// The plant configuration of this scenario around the TRUE model and actuators.
    pub fn plant_config(
        &self,
        true_params: ModelParams,
        true_actuators: Vec<ActuatorSpec>,
        jaw: Option<JawSpec>,
        faults: Vec<PlantFault>,
    ) -> Result<PlantConfig, ScenarioError> {
        let n = true_params.joints.len();
        if self.initial.joint_positions_rad.len() != n {
            return Err(invalid(
                "initial.joint_positions_rad",
                format!(
                    "{} values for {n} joints",
                    self.initial.joint_positions_rad.len()
                ),
            ));
        }
        let mut cfg = PlantConfig::new(true_params, true_actuators);
        cfg.jaw = jaw;
        cfg.physics_rate_hz = self.physics_rate_hz;
        cfg.log_rate_hz = self.log_rate_hz;
        cfg.log_capacity = (self.total_duration_s() * self.log_rate_hz).ceil() as usize + 2;
        let ps = &self.plant;
        cfg.sensors.position_resolution_rad = ps.position_resolution_rad;
        cfg.sensors.velocity_filter_hz = ps.velocity_filter_hz;
        cfg.sensors.current_noise_std_a = ps.current_noise_std_a;
        cfg.sensors.delay_steps = ps.sensor_delay_steps;
        cfg.sensors.temperature_c = ps.temperature_c;
        cfg.sensors.supply_voltage_v = ps.supply_voltage_v;
        cfg.stops.stiffness_nm_per_rad = ps.stop_stiffness_nm_per_rad;
        cfg.stops.damping_nm_s_per_rad = ps.stop_damping_nm_s_per_rad;
        cfg.environment = self.contact.environment()?;
        cfg.water_current_world_m_s = Vector3::from(self.water.current_world_m_s);
        cfg.faults = faults;
        cfg.seed = self.seed;
        cfg.q0 = self.initial.joint_positions_rad.clone();
        cfg.jaw0_m = self.initial.jaw_position_m;
        cfg.force_torque = self.sensors.force_torque_spec();
        Ok(cfg)
    }

    /// Joint target at the END of every phase, by DLS IK from the previous one, with the base at
    /// `t_world_base` (its nominal pose): fails with the phase's name if a target is unreachable.
    pub fn joint_targets(
        &self,
        model: &Model,
        t_world_base: &nalgebra::Isometry3<f64>,
        limits: &[Option<(f64, f64)>],
    ) -> Result<Vec<[f64; MAX_DOF]>, ScenarioError> {
        let n = model.dof();
        let mut ws = model.workspace();
        let mut q = [0.0; MAX_DOF];
        q[..n].copy_from_slice(
            &self.initial.joint_positions_rad[..n.min(self.initial.joint_positions_rad.len())],
        );
        let mut out = Vec::new();
        for p in &self.phase {
            if let Some(j) = &p.joint_positions_rad {
                if j.len() != n {
                    return Err(invalid(
                        format!("phase {:?}.joint_positions_rad", p.name),
                        format!("{} values for {n} joints", j.len()),
                    ));
                }
                q[..n].copy_from_slice(j);
            } else {
                // the end target, and for a circle points all around it
                let mut points = Vec::new();
                if let (Trajectory::Circle, Some(c)) = (p.trajectory, p.circle) {
                    points.extend((0..=16).map(|k| c.point(c.period_s * k as f64 / 16.0)));
                } else {
                    points.push(
                        p.tool_target(p.duration_s, &Vector3::zeros())
                            .ok_or_else(|| invalid(format!("phase {:?}", p.name), "no target"))?,
                    );
                }
                let mut q_end = q;
                for (k, end) in points.iter().enumerate() {
                    let (pos, rot) = to_base(p, end, t_world_base);
                    let (rot, opt) = p.ik_request(n, rot, &IkOptions::default());
                    let sol = ik_dls(
                        model,
                        &mut ws,
                        &q_end[..n],
                        &pos,
                        rot.as_ref(),
                        limits,
                        &opt,
                    )?;
                    // position_first: the orientation residual is what the arm cannot do
                    let full = p.orientation_mode(n) == OrientationMode::Full;
                    if sol.position_error_m > 2e-3 || (full && sol.orientation_error_rad > 0.02) {
                        return Err(ScenarioError::Unreachable {
                            phase: p.name.clone(),
                            residual_m: sol.position_error_m,
                        });
                    }
                    q_end = sol.q;
                    if k == 0 {
                        q = sol.q;
                    }
                }
                if points.len() == 1 {
                    q = q_end;
                }
            }
            out.push(q);
        }
        Ok(out)
    }
}

/// A phase-frame position (and the phase's orientation) in the base frame.
fn to_base(
    p: &Phase,
    pos: &Vector3<f64>,
    t_world_base: &nalgebra::Isometry3<f64>,
) -> (Vector3<f64>, Option<Matrix3<f64>>) {
    match p.frame {
        ContactFrame::Base => (*pos, p.tool_rotation()),
        ContactFrame::World => {
            let inv = t_world_base.inverse();
            let r = inv.rotation.to_rotation_matrix().into_inner();
            (
                (inv * nalgebra::Point3::from(*pos)).coords,
                p.tool_rotation().map(|rw| r * rw),
            )
        }
    }
}

impl Scenario {
    /// One logged instant for the report: the true state scored in the active phase's frame
    /// (joint-space phases in the base frame), with what the controller said of itself.
    pub fn report_sample(
        &self,
        tr: &crate::plant::Truth,
        q_target_rad: [f64; MAX_DOF],
        tool_target_m: Option<[f64; 3]>,
        force_estimate_n: Option<f64>,
        cycle_period_s: Option<f64>,
    ) -> ReportSample {
        let k = self.phase_at(tr.t_s);
        let ph = &self.phase[k];
        let frame = if ph.joint_positions_rad.is_some() {
            ContactFrame::Base
        } else {
            ph.frame
        };
        let t_tool = match frame {
            ContactFrame::Base => &tr.t_base_tool,
            ContactFrame::World => &tr.t_world_tool,
        };
        // scored only where the orientation is a hard target
        let orientation_error_rad = ph
            .tool_rotation()
            .filter(|_| {
                ph.orientation_mode(tr.n) == OrientationMode::Full
                    && ph.joint_positions_rad.is_none()
            })
            .map(|rt| {
                let r_now = t_tool.rotation.to_rotation_matrix().into_inner();
                nalgebra::Rotation3::from_matrix_unchecked(rt * r_now.transpose()).angle()
            });
        let (roll, pitch, yaw) = tr.t_world_base.rotation.euler_angles();
        ReportSample {
            t_s: tr.t_s,
            phase: k,
            n: tr.n,
            q_rad: tr.q,
            q_target_rad,
            tool_m: t_tool.translation.vector.into(),
            tool_target_m,
            orientation_error_rad,
            force_true_n: tr.contact.normal_force_n,
            force_setpoint_n: ph.force_setpoint_n,
            force_estimate_n,
            base_position_world_m: tr.t_world_base.translation.vector.into(),
            base_rpy_rad: [roll, pitch, yaw],
            cycle_period_s,
        }
    }
}

/// What the sim-only runner needs besides the scenario: the controller's (nominal) arm.
#[derive(Debug, Clone)]
pub struct SimSetup {
    pub nominal: ModelParams,
    pub actuators: Vec<ActuatorSpec>,
    pub jaw: Option<JawSpec>,
    pub joint_device_ids: Vec<u8>,
    pub jaw_device_id: Option<u8>,
}

/// The result of a sim-only run.
#[derive(Debug, Clone)]
pub struct RunOutput {
    pub phases: Vec<PhaseInfo>,
    pub samples: Vec<ReportSample>,
    pub controller_rate_hz: f64,
}

/// Run a scenario in-process: plant (true arm) + the built-in [`HoldController`] on the
/// measured states at `controller_rate_hz`, commanding `DeviceMode::Current` directly (what the
/// real driver's `JointCommand::Current` does through the emulator). World-frame targets are
/// re-solved every cycle against the base pose the plant last saw (a real controller would use
/// the vehicle's navigation estimate).
pub fn run_offline(
    scn: &Scenario,
    setup: &SimSetup,
    base: &mut dyn BaseMotionSource,
) -> Result<RunOutput, ScenarioError> {
    let n = setup.nominal.joints.len();
    let (true_params, true_acts) = scn
        .mismatch
        .apply(&setup.nominal, &setup.actuators, scn.seed);
    let names: Vec<String> = setup
        .nominal
        .joints
        .iter()
        .map(|j| j.name.clone())
        .collect();
    let faults = scn.plant_faults(&names, &setup.joint_device_ids, setup.jaw_device_id)?;
    let cfg = scn.plant_config(true_params, true_acts, setup.jaw.clone(), faults)?;
    let mut plant = Plant::new(cfg)?;
    let mut arm = plant.make_sim_arm(&setup.joint_device_ids, setup.jaw_device_id)?;
    let nominal = Model::new(&setup.nominal)?;
    let limits: Vec<Option<(f64, f64)>> = setup
        .actuators
        .iter()
        .map(|a| a.position_limits_rad)
        .collect();
    let t0 = base.sample(0.0).t_world_base;
    // Reachability against the base's pose at t = 0 (the waves may have it displaced from its
    // nominal pose, against which `joint_targets` is the hard check): warn only.
    if let Err(e) = scn.joint_targets(&nominal, &t0, &limits) {
        log::warn!("scenario {}: {e} (base pose at t = 0)", scn.name);
    }
    let mut hold = HoldController::new(
        &setup.nominal,
        &setup.actuators,
        &scn.initial.joint_positions_rad,
        None,
    )?;
    let mut tracker = PhaseTracker::new(scn, nominal, limits)?;

    let phases = scn.phase_infos();
    let total = scn.total_duration_s();
    let ctrl_every = (scn.physics_rate_hz / scn.controller_rate_hz)
        .round()
        .max(1.0) as u64;
    let log_every = (scn.physics_rate_hz / scn.log_rate_hz).round().max(1.0) as u64;
    let steps = (total * scn.physics_rate_hz).round() as u64;
    let mut samples = Vec::with_capacity((steps / log_every + 2) as usize);

    let mut q_target = [0.0; MAX_DOF];
    q_target[..n].copy_from_slice(&scn.initial.joint_positions_rad);
    let mut q_meas = [0.0; MAX_DOF];
    let mut qd_meas = [0.0; MAX_DOF];
    let mut tool_target: Option<Vector3<f64>> = None;
    let g_world = Vector3::new(0.0, 0.0, GRAVITY_M_S2);

    for step in 0..steps {
        let t = step as f64 / scn.physics_rate_hz;
        if step % ctrl_every == 0 {
            let t_wb = if step == 0 {
                t0
            } else {
                plant.truth().t_world_base
            };
            let target = tracker.update(scn, t, &t_wb)?;
            q_target = target.q_rad;
            tool_target = target.tool_m;
            for i in 0..n {
                q_meas[i] = arm.devices[i].position;
                qd_meas[i] = arm.devices[i].velocity;
            }
            let r_wb = t_wb.rotation.to_rotation_matrix().into_inner();
            hold.set_gravity_base(r_wb.transpose() * g_world);
            let cur = hold.currents(t, &q_meas[..n], &qd_meas[..n], &q_target[..n]);
            for i in 0..n {
                arm.devices[i].mode = DeviceMode::Current(cur[i]);
            }
            if let (Some(jp), Some(_)) = (target.jaw_m, &setup.jaw) {
                if let Some(d) = arm.devices.get_mut(n) {
                    d.mode = DeviceMode::Position(jp);
                }
            }
        }
        plant.step(&mut arm, base)?;
        if step % log_every == 0 {
            samples.push(scn.report_sample(
                plant.truth(),
                q_target,
                tool_target.map(Into::into),
                None,
                Some(1.0 / scn.controller_rate_hz),
            ));
        }
    }
    Ok(RunOutput {
        phases,
        samples,
        controller_rate_hz: scn.physics_rate_hz / ctrl_every as f64,
    })
}

/// The vehicle-motion model as the plant's base: the vehicle (FRD body, NED world) carries the
/// arm base at `t_vehicle_base` (the arm config's mount). The world frame of the plant is NED
/// with its origin at the vehicle's MEAN position (`mean_position_ned_m`), so scenario targets
/// are written relative to where the vehicle holds station. The model's water current (NED) is
/// passed as the base's water velocity; the scenario's `[water]` current adds to it.
#[derive(Debug, Clone)]
pub struct VehicleBase {
    pub motion: crate::vehicle_motion::VehicleMotion,
    pub t_vehicle_base: nalgebra::Isometry3<f64>,
    origin_ned: Vector3<f64>,
}

impl VehicleBase {
    pub fn new(
        motion: crate::vehicle_motion::VehicleMotion,
        t_vehicle_base: nalgebra::Isometry3<f64>,
    ) -> Self {
        let origin_ned = Vector3::from(motion.config().mean_position_ned_m);
        Self {
            motion,
            t_vehicle_base,
            origin_ned,
        }
    }
}

impl BaseMotionSource for VehicleBase {
    fn sample(&mut self, t_s: f64) -> crate::plant::BaseSample {
        let k = self.motion.sample(t_s);
        let r_nb = k.q_ned_body.to_rotation_matrix().into_inner();
        let r_vb = self
            .t_vehicle_base
            .rotation
            .to_rotation_matrix()
            .into_inner();
        let p_vb = self.t_vehicle_base.translation.vector;
        let (w, al) = (k.omega_body_rad_s, k.alpha_body_rad_s2);
        let r_wb = r_nb * r_vb;
        let p_wb = k.position_ned_m - self.origin_ned + r_nb * p_vb;
        let v_wb = k.velocity_ned_m_s + r_nb * w.cross(&p_vb);
        let a_wb = k.accel_ned_m_s2 + r_nb * (al.cross(&p_vb) + w.cross(&w.cross(&p_vb)));
        let motion = mavarm::model::BaseMotion {
            omega: r_vb.transpose() * w,
            domega: r_vb.transpose() * al,
            linear_velocity: r_wb.transpose() * v_wb,
            linear_acceleration: r_wb.transpose() * a_wb,
            gravity: r_wb.transpose() * Vector3::new(0.0, 0.0, GRAVITY_M_S2),
            water_velocity: r_wb.transpose() * k.current_ned_m_s,
        };
        let rot = nalgebra::UnitQuaternion::from_matrix(&r_wb);
        crate::plant::BaseSample {
            motion,
            t_world_base: nalgebra::Isometry3::from_parts(p_wb.into(), rot),
        }
    }
}

impl Scenario {
    /// The `[vehicle]` table as the vehicle-motion model's config; its seed defaults to the
    /// scenario's.
    pub fn vehicle_config(
        &self,
    ) -> Result<crate::vehicle_motion::VehicleMotionConfig, ScenarioError> {
        let mut t = self.vehicle.clone();
        if !t.contains_key("seed") {
            let seed = i64::try_from(self.seed)
                .map_err(|_| invalid("seed", "must fit in an i64 for the vehicle model"))?;
            t.insert("seed".into(), toml::Value::Integer(seed));
        }
        let cfg: crate::vehicle_motion::VehicleMotionConfig = toml::Value::Table(t)
            .try_into()
            .map_err(|e: toml::de::Error| invalid("vehicle", e.to_string()))?;
        cfg.validate()
            .map_err(|e| invalid("vehicle", e.to_string()))?;
        Ok(cfg)
    }

    /// The vehicle as the plant's base, the arm mounted at `t_vehicle_base`.
    pub fn vehicle_base(
        &self,
        t_vehicle_base: nalgebra::Isometry3<f64>,
    ) -> Result<VehicleBase, ScenarioError> {
        let m = crate::vehicle_motion::VehicleMotion::new(self.vehicle_config()?)
            .map_err(|e| invalid("vehicle", e.to_string()))?;
        Ok(VehicleBase::new(m, t_vehicle_base))
    }
}

impl SimSetup {
    /// The controller's arm from its config file: the model (`config::to_model::model_params`),
    /// the actuators (Kt × gear ratio × efficiency, current and effort limits, stops, a static
    /// friction of 1.3 × the Coulomb level; the plant's true value comes from the mismatch), the
    /// jaws and the device ids.
    pub fn from_arm(
        arm: &mavarm::config::ArmFile,
        water_density_kg_m3: f64,
    ) -> Result<Self, ScenarioError> {
        let nominal = mavarm::config::to_model::model_params(arm, water_density_kg_m3)
            .map_err(|e| invalid(format!("arm {}: {}", arm.name, e.field), e.message))?;
        let mut actuators = Vec::new();
        let mut ids = Vec::new();
        for j in &nominal.joints {
            let jc = arm.joint.iter().find(|c| c.name == j.name).ok_or_else(|| {
                invalid(
                    format!("arm {}", arm.name),
                    format!("no [[joint]] {}", j.name),
                )
            })?;
            let limits = match (jc.continuous, jc.position_min_rad, jc.position_max_rad) {
                (false, Some(lo), Some(hi)) => Some((lo, hi)),
                _ => None,
            };
            actuators.push(ActuatorSpec::new(
                jc.motor_torque_constant_nm_per_a,
                jc.gear_ratio,
                jc.efficiency,
                jc.current_max_a,
                jc.effort_max_nm,
                limits,
                1.3 * jc.friction_coulomb_nm,
            ));
            ids.push(jc.device_id);
        }
        let jaw = arm
            .jaw
            .as_ref()
            .map(|c| JawSpec::new(c.position_min_m, c.position_max_m, c.current_max_a));
        Ok(Self {
            nominal,
            actuators,
            jaw,
            joint_device_ids: ids,
            jaw_device_id: arm.jaw.as_ref().map(|c| c.device_id),
        })
    }
}
