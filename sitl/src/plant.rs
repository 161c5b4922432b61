//! The true arm: rigid-body + hydrodynamic dynamics from the library's model with the TRUE
//! parameters, actuators, friction with stiction, joint stops, the jaws, the devices' own loops,
//! the sensors, contact and a moving base.
//!
//! # Integration
//!
//! Semi-implicit (symplectic) Euler at a fixed physics rate (default 2 kHz, at least 1 kHz):
//! `q̇ₖ₊₁ = q̇ₖ + q̈(qₖ, q̇ₖ) dt`, `qₖ₊₁ = qₖ + q̇ₖ₊₁ dt`. Chosen over RK4 because the plant is
//! non-smooth (stick/slip transitions, penalty stops, penalty contact, saturations, sampled device
//! loops): RK4's higher order is lost across every such event while it costs four dynamics
//! evaluations per step, and a stick state cannot be carried consistently through its stages.
//! Semi-implicit Euler is symplectic, so with drag and friction off the energy oscillates with a
//! bounded O(dt) error instead of drifting (tested), and one dynamics evaluation per step leaves
//! room for a high rate, which keeps the stiff stops and contact well resolved.
//!
//! # Friction
//!
//! The model is evaluated with its own (smoothed) friction OFF; the plant applies
//! `τ_f = −F_c sign(q̇) − F_v q̇` while a joint slips, and a stick state (Karnopp) at rest: a stuck
//! joint is held with whatever torque it takes (solved jointly with the other joints' accelerations
//! from `M q̈ = τ + τ_f`, `q̈_stuck = 0`) as long as that torque is within the static friction; a
//! slipping joint whose velocity would cross zero in a step stops and sticks.
//!
//! # Frames
//!
//! Joint quantities and the model's outputs are in the arm BASE frame; the world is NED with
//! the vehicle's nominal start position at the origin; [`BaseSample::t_world_base`] places the base.

// Joint loops index several parallel fixed-size arrays at once.
#![allow(clippy::needless_range_loop)]

use nalgebra::{Isometry3, Matrix3, Point3, UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use mavarm::model::{
    cholesky_solve, BaseMotion, Jacobian, JointMatrix, Model, ModelError, ModelParams, Terms,
    Workspace, Wrench, MAX_DOF,
};

use crate::contact::{ContactState, Environment};
use crate::io::{DeviceMode, SimArm, SimDevice};

/// Standard gravity, m/s².
pub const GRAVITY_M_S2: f64 = 9.80665;

/// Errors building or running the plant.
#[derive(Debug, thiserror::Error)]
pub enum PlantError {
    #[error("true model: {0}")]
    Model(#[from] ModelError),
    #[error("{field}: {reason}")]
    Config { field: String, reason: String },
    #[error("device for joint {joint:?} is missing from the simulated arm")]
    MissingDevice { joint: String },
    #[error("simulation diverged at t = {t_s:.4} s (joint {joint}: q = {q}, q̇ = {qd})")]
    Diverged {
        t_s: f64,
        joint: usize,
        q: f64,
        qd: f64,
    },
}

fn cfg_err(field: impl Into<String>, reason: impl Into<String>) -> PlantError {
    PlantError::Config {
        field: field.into(),
        reason: reason.into(),
    }
}

/// One joint's actuator and limits (the TRUE values in the plant; the nominal ones in a controller).
#[derive(Debug, Clone, PartialEq)]
pub struct ActuatorSpec {
    /// Output torque per motor ampere: Kt × gear ratio × efficiency, N·m/A.
    pub torque_per_amp_nm_per_a: f64,
    pub current_max_a: f64,
    pub effort_max_nm: f64,
    /// Hard stops, rad; `None` for a continuous joint.
    pub position_limits_rad: Option<(f64, f64)>,
    /// Breakaway (static friction) torque, N·m; ≥ the Coulomb level of the joint.
    pub friction_static_nm: f64,
}

impl ActuatorSpec {
    /// From the config's actuator constants (`Kt`, gear ratio, efficiency).
    pub fn new(
        motor_torque_constant_nm_per_a: f64,
        gear_ratio: f64,
        efficiency: f64,
        current_max_a: f64,
        effort_max_nm: f64,
        position_limits_rad: Option<(f64, f64)>,
        friction_static_nm: f64,
    ) -> Self {
        Self {
            torque_per_amp_nm_per_a: motor_torque_constant_nm_per_a * gear_ratio * efficiency,
            current_max_a,
            effort_max_nm,
            position_limits_rad,
            friction_static_nm,
        }
    }
}

/// The jaws: a 1-DOF linear axis outside the chain (its load does not act on the chain).
#[derive(Debug, Clone, PartialEq)]
pub struct JawSpec {
    pub name: String,
    pub moving_mass_kg: f64,
    /// Jaw force per motor ampere, N/A (an estimate: not in the datasheets).
    pub force_per_amp_n_per_a: f64,
    pub current_max_a: f64,
    pub position_min_m: f64,
    pub position_max_m: f64,
    pub friction_viscous_n_s_per_m: f64,
    pub friction_coulomb_n: f64,
    pub friction_static_n: f64,
}

impl JawSpec {
    pub fn new(position_min_m: f64, position_max_m: f64, current_max_a: f64) -> Self {
        Self {
            name: "jaw".into(),
            moving_mass_kg: 0.1,
            force_per_amp_n_per_a: 60.0,
            current_max_a,
            position_min_m,
            position_max_m,
            friction_viscous_n_s_per_m: 200.0,
            friction_coulomb_n: 5.0,
            friction_static_n: 6.0,
        }
    }
}

/// Joint stops as stiff spring-dampers (they push, never pull).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StopSpec {
    pub stiffness_nm_per_rad: f64,
    pub damping_nm_s_per_rad: f64,
    pub jaw_stiffness_n_per_m: f64,
    pub jaw_damping_n_s_per_m: f64,
}

impl Default for StopSpec {
    fn default() -> Self {
        Self {
            stiffness_nm_per_rad: 2000.0,
            damping_nm_s_per_rad: 5.0,
            jaw_stiffness_n_per_m: 2.0e4,
            jaw_damping_n_s_per_m: 100.0,
        }
    }
}

/// Gains of a device's own loops, in output units (N·m per rad etc.; converted to current with
/// the device's torque constant). The jaws use the same numbers per metre.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeviceLoopGains {
    /// Hold mode: stiff PD about the position held on entry.
    pub hold_kp: f64,
    pub hold_kd: f64,
    /// Position mode PD.
    pub position_kp: f64,
    pub position_kd: f64,
    /// Velocity mode PI.
    pub velocity_kp: f64,
    pub velocity_ki: f64,
}

impl DeviceLoopGains {
    pub fn joints_default() -> Self {
        Self {
            hold_kp: 300.0,
            hold_kd: 3.0,
            position_kp: 150.0,
            position_kd: 2.0,
            velocity_kp: 10.0,
            velocity_ki: 100.0,
        }
    }
    pub fn jaw_default() -> Self {
        Self {
            hold_kp: 2.0e4,
            hold_kd: 100.0,
            position_kp: 1.0e4,
            position_kd: 80.0,
            velocity_kp: 200.0,
            velocity_ki: 5000.0,
        }
    }
}

/// What the devices measure and how.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorSpec {
    /// Joint encoder resolution, rad per count.
    pub position_resolution_rad: f64,
    /// Jaw encoder resolution, m per count.
    pub position_resolution_m: f64,
    /// Cut-off of the first-order filter on the encoder's difference velocity, Hz.
    pub velocity_filter_hz: f64,
    /// Standard deviation of the current measurement noise, A.
    pub current_noise_std_a: f64,
    /// Physics steps between a measurement and its appearance in the device (≥ 0; 1 = one sample).
    pub delay_steps: usize,
    pub temperature_c: f64,
    pub over_temperature_c: f64,
    pub supply_voltage_v: f64,
}

impl Default for SensorSpec {
    fn default() -> Self {
        Self {
            position_resolution_rad: std::f64::consts::TAU / 65536.0,
            position_resolution_m: 1.0e-5,
            velocity_filter_hz: 40.0,
            current_noise_std_a: 0.01,
            delay_steps: 1,
            temperature_c: 30.0,
            over_temperature_c: 85.0,
            supply_voltage_v: 24.0,
        }
    }
}

/// The wrist force/torque sensor (the Bravo 7's option).
///
/// Its reading is the wrench the environment applies to the TOOL at the contact point (the tool
/// point), referred to the sensor origin and expressed in the sensor frame:
/// `f_s = R_base_sensorᵀ f`, `τ_s = R_base_sensorᵀ ((p_tool − p_sensor) × f)` with `f` the contact
/// force on the tool (base frame); then `bias` is added and white Gaussian noise (per axis).
/// Force in N, torque in N·m, ordered fx, fy, fz, tx, ty, tz as in the BPL FORCE_TORQUE packet.
/// The jaws' weight and buoyancy are not included (as after a tare). The reading is of the
/// state at the start of the step, like [`Truth::contact`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForceTorqueSpec {
    /// The sensor frame in the tool frame (`T_tool_sensor`).
    pub t_tool_sensor: Isometry3<f64>,
    pub force_noise_std_n: f64,
    pub torque_noise_std_nm: f64,
    /// Constant offset, N (first three) and N·m (last three), sensor frame.
    pub bias: [f64; 6],
}

impl ForceTorqueSpec {
    /// The noise- and bias-free reading for a contact force on the tool `f_on_tool_base` (base
    /// frame) with the tool at `t_base_tool`.
    pub fn ideal_reading(
        &self,
        t_base_tool: &Isometry3<f64>,
        f_on_tool_base: &Vector3<f64>,
    ) -> [f64; 6] {
        let t_base_sensor = t_base_tool * self.t_tool_sensor;
        let r_bs = t_base_sensor.rotation.to_rotation_matrix().into_inner();
        let lever = t_base_tool.translation.vector - t_base_sensor.translation.vector;
        let f = r_bs.transpose() * f_on_tool_base;
        let t = r_bs.transpose() * lever.cross(f_on_tool_base);
        [f.x, f.y, f.z, t.x, t.y, t.z]
    }
}

/// A fault the plant itself produces (wire faults are the emulators').
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PlantFaultKind {
    /// The joint (chain index) is mechanically locked and its device reports a stall.
    Stall { joint: usize },
    /// The device (chain index, or `n` for the jaws) reports over-temperature.
    OverTemperature { device: usize },
}

/// A fault active from `start_s` to `end_s` (exclusive; `None` = to the end).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantFault {
    pub kind: PlantFaultKind,
    pub start_s: f64,
    pub end_s: Option<f64>,
}

impl PlantFault {
    pub fn active_at(&self, t: f64) -> bool {
        t >= self.start_s && self.end_s.is_none_or(|e| t < e)
    }
}

/// Everything that defines a plant.
#[derive(Debug, Clone)]
pub struct PlantConfig {
    /// The TRUE arm (the controller's config perturbed by the scenario's mismatch).
    pub params: ModelParams,
    /// The TRUE actuators, one per joint of `params`, chain order.
    pub actuators: Vec<ActuatorSpec>,
    pub jaw: Option<JawSpec>,
    /// Physical terms; `terms.friction` switches the plant's joint friction (with stiction).
    pub terms: Terms,
    pub physics_rate_hz: f64,
    /// Rate of the sampled log, Hz (0 = no log).
    pub log_rate_hz: f64,
    /// Samples preallocated for the log (recording stops when full).
    pub log_capacity: usize,
    pub stops: StopSpec,
    pub joint_loops: DeviceLoopGains,
    pub jaw_loops: DeviceLoopGains,
    pub sensors: SensorSpec,
    pub environment: Environment,
    /// Water current relative to the earth, world (NED) frame, m/s; added to the base source's.
    pub water_current_world_m_s: Vector3<f64>,
    pub faults: Vec<PlantFault>,
    /// The wrist force/torque sensor, if the arm has one.
    pub force_torque: Option<ForceTorqueSpec>,
    /// Seeds the sensor noise.
    pub seed: u64,
    /// Initial joint positions, rad (chain order); velocities start at zero.
    pub q0: Vec<f64>,
    pub jaw0_m: f64,
}

impl PlantConfig {
    /// Sensible defaults around a true model and its actuators.
    pub fn new(params: ModelParams, actuators: Vec<ActuatorSpec>) -> Self {
        let n = params.joints.len();
        Self {
            params,
            actuators,
            jaw: None,
            terms: Terms::all(),
            physics_rate_hz: 2000.0,
            log_rate_hz: 100.0,
            log_capacity: 0,
            stops: StopSpec::default(),
            joint_loops: DeviceLoopGains::joints_default(),
            jaw_loops: DeviceLoopGains::jaw_default(),
            sensors: SensorSpec::default(),
            environment: Environment::default(),
            water_current_world_m_s: Vector3::zeros(),
            faults: Vec::new(),
            force_torque: None,
            seed: 0,
            q0: vec![0.0; n],
            jaw0_m: 0.0,
        }
    }
}

/// The base (vehicle) at one instant: its motion in the model's terms (base frame) and its pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaseSample {
    pub motion: BaseMotion,
    pub t_world_base: Isometry3<f64>,
}

/// Where the base motion comes from (the vehicle motion model, or a test source).
pub trait BaseMotionSource {
    fn sample(&mut self, t_s: f64) -> BaseSample;
}

impl<F: FnMut(f64) -> BaseSample> BaseMotionSource for F {
    fn sample(&mut self, t_s: f64) -> BaseSample {
        self(t_s)
    }
}

/// A base at rest in the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FixedBase {
    pub t_world_base: Isometry3<f64>,
    pub gravity_world: Vector3<f64>,
}

impl FixedBase {
    /// A base whose frame is the world's, gravity `gravity_base` in it.
    pub fn with_gravity(gravity_base: Vector3<f64>) -> Self {
        Self {
            t_world_base: Isometry3::identity(),
            gravity_world: gravity_base,
        }
    }
}

impl BaseMotionSource for FixedBase {
    fn sample(&mut self, _t: f64) -> BaseSample {
        let g = self.t_world_base.rotation.inverse() * self.gravity_world;
        BaseSample {
            motion: BaseMotion::fixed(g),
            t_world_base: self.t_world_base,
        }
    }
}

/// A test vehicle that heaves (world z) and pitches (about its own y) sinusoidally about its
/// nominal pose; the arm base sits at `t_vehicle_base` on it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SinusoidalVehicle {
    pub t_world_vehicle0: Isometry3<f64>,
    pub t_vehicle_base: Isometry3<f64>,
    pub heave_amplitude_m: f64,
    pub heave_period_s: f64,
    pub pitch_amplitude_rad: f64,
    pub pitch_period_s: f64,
    /// NED: (0, 0, +g).
    pub gravity_world: Vector3<f64>,
}

impl SinusoidalVehicle {
    pub fn new(
        t_vehicle_base: Isometry3<f64>,
        heave_amplitude_m: f64,
        heave_period_s: f64,
        pitch_amplitude_rad: f64,
        pitch_period_s: f64,
    ) -> Self {
        Self {
            t_world_vehicle0: Isometry3::identity(),
            t_vehicle_base,
            heave_amplitude_m,
            heave_period_s,
            pitch_amplitude_rad,
            pitch_period_s,
            gravity_world: Vector3::new(0.0, 0.0, GRAVITY_M_S2),
        }
    }
}

/// (value, first, second derivative) of `a sin(2π t / T)`.
fn sine(a: f64, period: f64, t: f64) -> (f64, f64, f64) {
    if period <= 0.0 || a == 0.0 {
        return (0.0, 0.0, 0.0);
    }
    let w = std::f64::consts::TAU / period;
    let (s, c) = (w * t).sin_cos();
    (a * s, a * w * c, -a * w * w * s)
}

impl BaseMotionSource for SinusoidalVehicle {
    fn sample(&mut self, t: f64) -> BaseSample {
        let (z, zd, zdd) = sine(self.heave_amplitude_m, self.heave_period_s, t);
        let (th, thd, thdd) = sine(self.pitch_amplitude_rad, self.pitch_period_s, t);
        let r0 = self
            .t_world_vehicle0
            .rotation
            .to_rotation_matrix()
            .into_inner();
        let r_wv = r0 * *nalgebra::Rotation3::from_axis_angle(&Vector3::y_axis(), th).matrix();
        let p_wv = self.t_world_vehicle0.translation.vector + Vector3::new(0.0, 0.0, z);
        let v_wv = Vector3::new(0.0, 0.0, zd);
        let a_wv = Vector3::new(0.0, 0.0, zdd);
        let w_v = Vector3::new(0.0, thd, 0.0);
        let al_v = Vector3::new(0.0, thdd, 0.0);
        let p_vb = self.t_vehicle_base.translation.vector;
        let r_vb = self
            .t_vehicle_base
            .rotation
            .to_rotation_matrix()
            .into_inner();
        let p_wb = p_wv + r_wv * p_vb;
        let v_wb = v_wv + r_wv * w_v.cross(&p_vb);
        let a_wb = a_wv + r_wv * (al_v.cross(&p_vb) + w_v.cross(&w_v.cross(&p_vb)));
        let r_wb = r_wv * r_vb;
        let rot = UnitQuaternion::from_matrix(&r_wb);
        let motion = BaseMotion {
            omega: r_vb.transpose() * w_v,
            domega: r_vb.transpose() * al_v,
            linear_velocity: r_wb.transpose() * v_wb,
            linear_acceleration: r_wb.transpose() * a_wb,
            gravity: r_wb.transpose() * self.gravity_world,
            water_velocity: Vector3::zeros(),
        };
        BaseSample {
            motion,
            t_world_base: Isometry3::from_parts(p_wb.into(), rot),
        }
    }
}

/// The true state at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Truth {
    pub t_s: f64,
    pub n: usize,
    pub q: [f64; MAX_DOF],
    pub qd: [f64; MAX_DOF],
    /// Joint torque the motors produce, N·m.
    pub tau_motor: [f64; MAX_DOF],
    /// Motor current actually flowing (after the device's clamp), A.
    pub current_a: [f64; MAX_DOF],
    pub jaw_m: f64,
    pub jaw_m_s: f64,
    pub t_base_tool: Isometry3<f64>,
    pub t_world_tool: Isometry3<f64>,
    /// Tool twist relative to the base, base frame (linear, angular).
    pub twist_tool_base: [f64; 6],
    /// Tool twist relative to the earth, world frame (linear, angular).
    pub twist_tool_world: [f64; 6],
    pub contact: ContactState,
    pub t_world_base: Isometry3<f64>,
}

impl Default for Truth {
    fn default() -> Self {
        Self {
            t_s: 0.0,
            n: 0,
            q: [0.0; MAX_DOF],
            qd: [0.0; MAX_DOF],
            tau_motor: [0.0; MAX_DOF],
            current_a: [0.0; MAX_DOF],
            jaw_m: 0.0,
            jaw_m_s: 0.0,
            t_base_tool: Isometry3::identity(),
            t_world_tool: Isometry3::identity(),
            twist_tool_base: [0.0; 6],
            twist_tool_world: [0.0; 6],
            contact: ContactState::default(),
            t_world_base: Isometry3::identity(),
        }
    }
}

/// Most measurement samples a device's delay line holds.
const MAX_DELAY: usize = 16;

#[derive(Debug, Clone, Copy, Default)]
struct Measured {
    position: f64,
    velocity: f64,
    current_a: f64,
}

/// Per-device state: what the device's firmware keeps.
#[derive(Debug, Clone, Copy)]
struct DevState {
    /// Index into `SimArm::devices` (re-resolved when it no longer matches).
    index: Option<usize>,
    last_mode: DeviceMode,
    hold_position: f64,
    integral: f64,
    enc_prev: f64,
    enc_vel: f64,
    enc_init: bool,
    /// Encoder reading of this step (undelayed), used by the device's own loops.
    enc_pos: f64,
    delay: [Measured; MAX_DELAY],
    delay_head: usize,
    current_a: f64,
}

impl Default for DevState {
    fn default() -> Self {
        Self {
            index: None,
            last_mode: DeviceMode::Off,
            hold_position: 0.0,
            integral: 0.0,
            enc_prev: 0.0,
            enc_vel: 0.0,
            enc_init: false,
            enc_pos: 0.0,
            delay: [Measured::default(); MAX_DELAY],
            delay_head: 0,
            current_a: 0.0,
        }
    }
}

/// The simulated arm.
#[derive(Debug)]
pub struct Plant {
    cfg: PlantConfig,
    model: Model,
    ws: Workspace,
    n: usize,
    dt: f64,
    steps: u64,
    t: f64,
    q: [f64; MAX_DOF],
    qd: [f64; MAX_DOF],
    stuck: [bool; MAX_DOF],
    jaw_x: f64,
    jaw_v: f64,
    jaw_stuck: bool,
    dev: [DevState; MAX_DOF + 1],
    names: Vec<String>,
    rng: ChaCha8Rng,
    /// The F/T sensor's noise: its own stream, so that the sensor leaves the others' draws alone.
    ft_rng: ChaCha8Rng,
    truth: Truth,
    log: Vec<Truth>,
    log_every: u64,
    m: JointMatrix,
    jac: Jacobian,
}

fn sign(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

fn quantise(x: f64, res: f64) -> f64 {
    if res > 0.0 {
        (x / res).round() * res
    } else {
        x
    }
}

impl Plant {
    pub fn new(cfg: PlantConfig) -> Result<Self, PlantError> {
        let model = Model::new(&cfg.params)?;
        let n = model.dof();
        if cfg.actuators.len() != n {
            return Err(cfg_err(
                "actuators",
                format!("{} given for {n} joints", cfg.actuators.len()),
            ));
        }
        if !(cfg.physics_rate_hz >= 1000.0 && cfg.physics_rate_hz.is_finite()) {
            return Err(cfg_err(
                "physics_rate_hz",
                format!("must be >= 1000, got {}", cfg.physics_rate_hz),
            ));
        }
        if cfg.q0.len() != n {
            return Err(cfg_err(
                "q0",
                format!("{} values for {n} joints", cfg.q0.len()),
            ));
        }
        if cfg.sensors.delay_steps >= MAX_DELAY {
            return Err(cfg_err(
                "sensors.delay_steps",
                format!("must be < {MAX_DELAY}"),
            ));
        }
        for (i, a) in cfg.actuators.iter().enumerate() {
            for (k, v) in [
                ("torque_per_amp_nm_per_a", a.torque_per_amp_nm_per_a),
                ("current_max_a", a.current_max_a),
                ("effort_max_nm", a.effort_max_nm),
                ("friction_static_nm", a.friction_static_nm),
            ] {
                if !(v.is_finite() && v >= 0.0) {
                    return Err(cfg_err(
                        format!("actuators[{i}].{k}"),
                        format!("must be finite and >= 0, got {v}"),
                    ));
                }
            }
        }
        for f in &cfg.faults {
            match f.kind {
                PlantFaultKind::Stall { joint } if joint >= n => {
                    return Err(cfg_err("faults", format!("stall: no joint {joint}")))
                }
                PlantFaultKind::OverTemperature { device } if device > n => {
                    return Err(cfg_err(
                        "faults",
                        format!("over_temperature: no device {device}"),
                    ))
                }
                _ => {}
            }
        }
        let dt = 1.0 / cfg.physics_rate_hz;
        let log_every = if cfg.log_rate_hz > 0.0 {
            (cfg.physics_rate_hz / cfg.log_rate_hz).round().max(1.0) as u64
        } else {
            0
        };
        let mut q = [0.0; MAX_DOF];
        q[..n].copy_from_slice(&cfg.q0);
        let names = cfg.params.joints.iter().map(|j| j.name.clone()).collect();
        let ws = model.workspace();
        let rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        let ft_rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x6674_5f73_656e_736f);
        if let Some(ft) = &cfg.force_torque {
            let ok = ft.force_noise_std_n.is_finite()
                && ft.force_noise_std_n >= 0.0
                && ft.torque_noise_std_nm.is_finite()
                && ft.torque_noise_std_nm >= 0.0
                && ft.bias.iter().all(|b| b.is_finite())
                && ft
                    .t_tool_sensor
                    .translation
                    .vector
                    .iter()
                    .all(|x| x.is_finite());
            if !ok {
                return Err(cfg_err(
                    "force_torque",
                    "noise must be finite and >= 0, bias and pose finite",
                ));
            }
        }
        let mut p = Self {
            model,
            ws,
            n,
            dt,
            steps: 0,
            t: 0.0,
            q,
            qd: [0.0; MAX_DOF],
            stuck: [false; MAX_DOF],
            jaw_x: cfg.jaw0_m,
            jaw_v: 0.0,
            jaw_stuck: false,
            dev: [DevState::default(); MAX_DOF + 1],
            names,
            rng,
            ft_rng,
            truth: Truth::default(),
            log: Vec::with_capacity(cfg.log_capacity),
            log_every,
            m: JointMatrix::zeros(),
            jac: Jacobian::zeros(),
            cfg,
        };
        for i in 0..=n {
            let (x, res) = if i < n {
                (p.q[i], p.cfg.sensors.position_resolution_rad)
            } else {
                (p.jaw_x, p.cfg.sensors.position_resolution_m)
            };
            let d = &mut p.dev[i];
            d.hold_position = x;
            d.enc_pos = quantise(x, res);
            d.enc_prev = d.enc_pos;
            d.enc_init = true;
            d.delay = [Measured {
                position: d.enc_pos,
                velocity: 0.0,
                current_a: 0.0,
            }; MAX_DELAY];
        }
        Ok(p)
    }

    /// A `SimArm` with one device per joint (ids given, chain order) and the jaws if configured.
    pub fn make_sim_arm(
        &self,
        joint_device_ids: &[u8],
        jaw_device_id: Option<u8>,
    ) -> Result<SimArm, PlantError> {
        if joint_device_ids.len() != self.n {
            return Err(cfg_err(
                "joint_device_ids",
                format!("{} ids for {} joints", joint_device_ids.len(), self.n),
            ));
        }
        let mut arm = SimArm::default();
        for (i, id) in joint_device_ids.iter().enumerate() {
            let mut d = SimDevice::new(*id, self.names[i].clone(), false);
            d.position = self.q[i];
            d.position_limits = self.cfg.actuators[i].position_limits_rad;
            arm.devices.push(d);
        }
        if let (Some(j), Some(id)) = (&self.cfg.jaw, jaw_device_id) {
            let mut d = SimDevice::new(id, j.name.clone(), true);
            d.position = self.jaw_x;
            d.position_limits = Some((j.position_min_m, j.position_max_m));
            arm.devices.push(d);
        }
        // no contact yet: the sensor reads its bias
        arm.force_torque = self.cfg.force_torque.map(|ft| ft.bias);
        Ok(arm)
    }

    pub fn dof(&self) -> usize {
        self.n
    }
    pub fn time_s(&self) -> f64 {
        self.t
    }
    pub fn dt_s(&self) -> f64 {
        self.dt
    }
    pub fn steps(&self) -> u64 {
        self.steps
    }
    pub fn model(&self) -> &Model {
        &self.model
    }
    pub fn config(&self) -> &PlantConfig {
        &self.cfg
    }
    /// True joint positions and velocities.
    pub fn q(&self) -> &[f64] {
        &self.q[..self.n]
    }
    pub fn qd(&self) -> &[f64] {
        &self.qd[..self.n]
    }
    pub fn jaw_position_m(&self) -> f64 {
        self.jaw_x
    }
    /// True state recorded at the start of the last step.
    pub fn truth(&self) -> &Truth {
        &self.truth
    }
    /// Sampled log (at `log_rate_hz`).
    pub fn log(&self) -> &[Truth] {
        &self.log
    }
    pub fn take_log(&mut self) -> Vec<Truth> {
        std::mem::take(&mut self.log)
    }
    /// Put the arm in a state (tests, scenario start).
    pub fn set_state(&mut self, q: &[f64], qd: &[f64]) {
        let n = self.n.min(q.len()).min(qd.len());
        self.q[..n].copy_from_slice(&q[..n]);
        self.qd[..n].copy_from_slice(&qd[..n]);
        self.stuck = [false; MAX_DOF];
    }

    fn has_friction(&self, k: usize) -> bool {
        self.cfg.params.joints[k].friction_coulomb > 0.0
            || self.cfg.actuators[k].friction_static_nm > 0.0
    }

    fn stalled(&self, j: usize) -> bool {
        self.cfg
            .faults
            .iter()
            .any(|f| f.kind == PlantFaultKind::Stall { joint: j } && f.active_at(self.t))
    }
    fn over_temperature(&self, d: usize) -> bool {
        self.cfg
            .faults
            .iter()
            .any(|f| f.kind == PlantFaultKind::OverTemperature { device: d } && f.active_at(self.t))
    }

    fn resolve(&mut self, arm: &SimArm) -> Result<(), PlantError> {
        let count = self.n + usize::from(self.cfg.jaw.is_some());
        for k in 0..count {
            let name = if k < self.n {
                self.names[k].as_str()
            } else {
                self.cfg.jaw.as_ref().map_or("jaw", |j| j.name.as_str())
            };
            let ok = self.dev[k]
                .index
                .is_some_and(|i| arm.devices.get(i).is_some_and(|d| d.joint == name));
            if !ok {
                let idx = arm.devices.iter().position(|d| d.joint == name);
                if idx.is_none() {
                    return Err(PlantError::MissingDevice {
                        joint: name.to_string(),
                    });
                }
                self.dev[k].index = idx;
            }
        }
        Ok(())
    }

    /// The motor current a device drives this step, from its mode and its own (undelayed) encoder.
    fn device_current(&mut self, k: usize, dev: &SimDevice) -> f64 {
        let linear = k >= self.n;
        let (gains, x_true, max_a) = if linear {
            let j = self.cfg.jaw.as_ref();
            (
                self.cfg.jaw_loops,
                self.jaw_x,
                j.map_or(0.0, |j| j.current_max_a),
            )
        } else {
            (
                self.cfg.joint_loops,
                self.q[k],
                self.cfg.actuators[k].current_max_a,
            )
        };
        let k_out = if linear {
            self.cfg
                .jaw
                .as_ref()
                .map_or(1.0, |j| j.force_per_amp_n_per_a)
        } else {
            self.cfg.actuators[k].torque_per_amp_nm_per_a
        };
        let k_out = if k_out > 0.0 { k_out } else { 1.0 };
        let limit = dev.current_limit_a.map_or(max_a, |l| l.abs().min(max_a));
        let st = &mut self.dev[k];
        let mode_changed =
            std::mem::discriminant(&st.last_mode) != std::mem::discriminant(&dev.mode);
        if mode_changed {
            st.integral = 0.0;
            if dev.mode == DeviceMode::Hold {
                st.hold_position = if st.enc_init { st.enc_pos } else { x_true };
            }
        }
        st.last_mode = dev.mode;
        let (x, v) = (st.enc_pos, st.enc_vel);
        let dt = self.dt;
        let i = match dev.mode {
            DeviceMode::Off => 0.0,
            DeviceMode::Current(i) => i,
            DeviceMode::Hold => {
                (gains.hold_kp * (st.hold_position - x) - gains.hold_kd * v) / k_out
            }
            DeviceMode::Position(p) => {
                let p = dev
                    .position_limits
                    .map_or(p, |(lo, hi)| if lo < hi { p.clamp(lo, hi) } else { p });
                (gains.position_kp * (p - x) - gains.position_kd * v) / k_out
            }
            DeviceMode::Velocity(vs) => {
                let vs = dev
                    .velocity_limit
                    .map_or(vs, |l| vs.clamp(-l.abs(), l.abs()));
                let e = vs - v;
                let unclamped =
                    (gains.velocity_kp * e + gains.velocity_ki * (st.integral + e * dt)) / k_out;
                // anti-windup: integrate only while not saturated in the same direction
                if unclamped.abs() < limit || unclamped.signum() != e.signum() {
                    st.integral += e * dt;
                }
                (gains.velocity_kp * e + gains.velocity_ki * st.integral) / k_out
            }
        };
        let i = if i.is_finite() {
            i.clamp(-limit, limit)
        } else {
            0.0
        };
        st.current_a = i;
        i
    }

    /// One physics step: read the devices' commands, integrate, write the sensors back.
    pub fn step(
        &mut self,
        arm: &mut SimArm,
        base: &mut dyn BaseMotionSource,
    ) -> Result<(), PlantError> {
        self.resolve(arm)?;
        let n = self.n;
        let dt = self.dt;
        let t = self.t;
        let bs = base.sample(t);
        let r_wb = bs.t_world_base.rotation.to_rotation_matrix().into_inner();
        let mut motion = bs.motion;
        motion.water_velocity += r_wb.transpose() * self.cfg.water_current_world_m_s;

        // --- actuators
        let mut tau = [0.0; MAX_DOF];
        let mut tau_motor = [0.0; MAX_DOF];
        let mut cur = [0.0; MAX_DOF];
        for k in 0..n {
            let idx = self.dev[k].index.unwrap_or(0);
            let dev = arm.devices[idx].clone_mode();
            let i = self.device_current(k, &dev);
            let a = &self.cfg.actuators[k];
            let tm = (i * a.torque_per_amp_nm_per_a).clamp(-a.effort_max_nm, a.effort_max_nm);
            cur[k] = i;
            tau_motor[k] = tm;
            tau[k] = tm;
            // stops
            if let Some((lo, hi)) = a.position_limits_rad {
                let s = &self.cfg.stops;
                let (q, qd) = (self.q[k], self.qd[k]);
                if q > hi {
                    tau[k] -=
                        (s.stiffness_nm_per_rad * (q - hi) + s.damping_nm_s_per_rad * qd).max(0.0);
                } else if q < lo {
                    tau[k] +=
                        (s.stiffness_nm_per_rad * (lo - q) - s.damping_nm_s_per_rad * qd).max(0.0);
                }
            }
        }

        // --- kinematics and contact at the present state
        let q = self.q;
        let qd = self.qd;
        let pose = self
            .model
            .tool_jacobian(&q[..n], &mut self.ws, &mut self.jac)?;
        let mut tw = [0.0; 6];
        for (r, tr) in tw.iter_mut().enumerate() {
            *tr = (0..n).map(|c| self.jac[(r, c)] * qd[c]).sum();
        }
        let p_tool = pose.translation;
        let v_tool = Vector3::new(tw[0], tw[1], tw[2]);
        let w_base_world = r_wb * motion.omega;
        let v_base_world = r_wb * motion.linear_velocity;
        let contact = self.cfg.environment.evaluate(
            &p_tool,
            &v_tool,
            &bs.t_world_base,
            &v_base_world,
            &w_base_world,
        );
        let fe = contact.force_on_env_base;
        let wrench = Wrench::new(fe.x, fe.y, fe.z, 0.0, 0.0, 0.0);
        if let Some(ft) = &self.cfg.force_torque {
            let mut r = ft.ideal_reading(&pose.isometry(), &(-fe));
            for (k, v) in r.iter_mut().enumerate() {
                let std = if k < 3 {
                    ft.force_noise_std_n
                } else {
                    ft.torque_noise_std_nm
                };
                let z: f64 = StandardNormal.sample(&mut self.ft_rng);
                *v += ft.bias[k] + std * z;
            }
            arm.force_torque = Some(r);
        }

        // truth at the start of the step
        {
            let t_base_tool = pose.isometry();
            let t_world_tool = bs.t_world_base * t_base_tool;
            let r_tool = r_wb * v_tool;
            let lin_w = v_base_world + w_base_world.cross(&(r_wb * p_tool)) + r_tool;
            let ang_w = w_base_world + r_wb * Vector3::new(tw[3], tw[4], tw[5]);
            let tr = &mut self.truth;
            tr.t_s = t;
            tr.n = n;
            tr.q = q;
            tr.qd = qd;
            tr.tau_motor = tau_motor;
            tr.current_a = cur;
            tr.jaw_m = self.jaw_x;
            tr.jaw_m_s = self.jaw_v;
            tr.t_base_tool = t_base_tool;
            tr.t_world_tool = t_world_tool;
            tr.twist_tool_base = tw;
            tr.twist_tool_world = [lin_w.x, lin_w.y, lin_w.z, ang_w.x, ang_w.y, ang_w.z];
            tr.contact = contact;
            tr.t_world_base = bs.t_world_base;
        }
        if self.log_every > 0
            && self.steps % self.log_every == 0
            && self.log.len() < self.log.capacity()
        {
            self.log.push(self.truth);
        }

        // --- dynamics: M q̈ = τ + τ_f − h − Jᵀ F  (h without friction)
        let terms = Terms {
            friction: false,
            ..self.cfg.terms
        };
        let mut h = [0.0; MAX_DOF];
        self.model
            .bias(&q[..n], &qd[..n], &motion, terms, &mut self.ws, &mut h[..n])?;
        self.model
            .mass_matrix(&q[..n], terms, &mut self.ws, &mut self.m)?;
        let mut ext = [0.0; MAX_DOF];
        for k in 0..n {
            ext[k] = tau[k] - h[k] - self.jac.column(k).dot(&wrench);
        }
        let qdd = self.solve_friction(&ext, t)?;

        // --- integrate (semi-implicit Euler) with stick on velocity reversal
        let friction_on = self.cfg.terms.friction;
        for k in 0..n {
            if self.stuck[k] || self.stalled(k) {
                self.qd[k] = 0.0;
                continue;
            }
            let v0 = self.qd[k];
            let mut v1 = v0 + qdd[k] * dt;
            if friction_on && self.has_friction(k) && v0 != 0.0 && v1 * v0 < 0.0 {
                v1 = 0.0;
                self.stuck[k] = true;
            }
            self.qd[k] = v1;
            self.q[k] += v1 * dt;
            if !self.q[k].is_finite() || !v1.is_finite() || v1.abs() > 1.0e3 {
                return Err(PlantError::Diverged {
                    t_s: t,
                    joint: k,
                    q: self.q[k],
                    qd: v1,
                });
            }
        }

        // --- jaws
        let jaw_cur = if self.cfg.jaw.is_some() {
            let idx = self.dev[n].index.unwrap_or(0);
            let dev = arm.devices[idx].clone_mode();
            let i = self.device_current(n, &dev);
            self.step_jaw(i);
            i
        } else {
            0.0
        };

        self.t = (self.steps + 1) as f64 * dt;
        self.steps += 1;

        // --- sensors (measure the new state, publish the delayed one)
        let sens = self.cfg.sensors;
        let alpha = 1.0 - (-std::f64::consts::TAU * sens.velocity_filter_hz * dt).exp();
        let count = n + usize::from(self.cfg.jaw.is_some());
        for k in 0..count {
            let (x, res, i) = if k < n {
                (self.q[k], sens.position_resolution_rad, cur[k])
            } else {
                (self.jaw_x, sens.position_resolution_m, jaw_cur)
            };
            let noise: f64 = StandardNormal.sample(&mut self.rng);
            let st = &mut self.dev[k];
            let xq = quantise(x, res);
            if st.enc_init {
                let raw = (xq - st.enc_prev) / dt;
                st.enc_vel += alpha * (raw - st.enc_vel);
            } else {
                st.enc_init = true;
            }
            st.enc_prev = xq;
            st.enc_pos = xq;
            let m = Measured {
                position: xq,
                velocity: st.enc_vel,
                current_a: i + sens.current_noise_std_a * noise,
            };
            st.delay_head = (st.delay_head + 1) % MAX_DELAY;
            st.delay[st.delay_head] = m;
            let out = st.delay[(st.delay_head + MAX_DELAY - sens.delay_steps) % MAX_DELAY];
            let stalled = k < n && self.stalled(k);
            let hot = self.over_temperature(k);
            if let Some(d) = self.dev[k].index.and_then(|i| arm.devices.get_mut(i)) {
                d.position = out.position;
                d.velocity = out.velocity;
                d.current_a = out.current_a;
                d.temperature_c = if hot {
                    sens.over_temperature_c
                } else {
                    sens.temperature_c
                };
                d.over_temperature = hot;
                d.stalled = stalled;
                d.supply_voltage_v = sens.supply_voltage_v;
            }
        }
        Ok(())
    }

    /// Accelerations with the stick/slip friction model (see the module doc).
    fn solve_friction(
        &mut self,
        ext: &[f64; MAX_DOF],
        _t: f64,
    ) -> Result<[f64; MAX_DOF], PlantError> {
        let n = self.n;
        let friction_on = self.cfg.terms.friction;
        let mut fric = [0.0; MAX_DOF];
        let mut locked = [false; MAX_DOF];
        for k in 0..n {
            let j = &self.cfg.params.joints[k];
            if self.stalled(k) {
                locked[k] = true;
                self.stuck[k] = true;
            } else if self.stuck[k] || (friction_on && self.qd[k] == 0.0 && self.has_friction(k)) {
                // at rest: held unless the holding torque exceeds the static friction
                locked[k] = true;
                self.stuck[k] = true;
            } else if friction_on {
                fric[k] = -j.friction_coulomb * sign(self.qd[k]) - j.friction_viscous * self.qd[k];
            }
        }
        let mut qdd = [0.0; MAX_DOF];
        for _ in 0..=n {
            let mut a = self.m;
            let mut b = [0.0; MAX_DOF];
            for r in 0..n {
                if locked[r] {
                    for c in 0..n {
                        a[(r, c)] = 0.0;
                        a[(c, r)] = 0.0;
                    }
                    a[(r, r)] = 1.0;
                    b[r] = 0.0;
                } else {
                    b[r] = ext[r] + fric[r];
                }
            }
            cholesky_solve(&mut a, n, &mut b[..n])?;
            qdd = b;
            // holding torques of the stuck (not stalled) joints
            let mut worst: Option<(usize, f64, f64)> = None;
            for k in 0..n {
                if !locked[k] || self.stalled(k) {
                    continue;
                }
                let mq: f64 = (0..n).map(|c| self.m[(k, c)] * qdd[c]).sum();
                let need = mq - ext[k];
                let fs = if friction_on {
                    self.cfg.actuators[k]
                        .friction_static_nm
                        .max(self.cfg.params.joints[k].friction_coulomb)
                } else {
                    0.0
                };
                let excess = need.abs() - fs;
                if excess > 1e-12 && worst.is_none_or(|(_, e, _)| excess > e) {
                    worst = Some((k, excess, need));
                }
            }
            match worst {
                None => break,
                Some((k, _, need)) => {
                    locked[k] = false;
                    self.stuck[k] = false;
                    fric[k] = if friction_on {
                        self.cfg.params.joints[k].friction_coulomb * sign(need)
                    } else {
                        0.0
                    };
                }
            }
        }
        for k in 0..n {
            if locked[k] {
                qdd[k] = 0.0;
            }
        }
        Ok(qdd)
    }

    fn step_jaw(&mut self, current_a: f64) {
        let Some(j) = self.cfg.jaw.clone() else {
            return;
        };
        let dt = self.dt;
        let s = &self.cfg.stops;
        let mut f = current_a * j.force_per_amp_n_per_a;
        let (x, v) = (self.jaw_x, self.jaw_v);
        if x > j.position_max_m {
            f -= (s.jaw_stiffness_n_per_m * (x - j.position_max_m) + s.jaw_damping_n_s_per_m * v)
                .max(0.0);
        } else if x < j.position_min_m {
            f += (s.jaw_stiffness_n_per_m * (j.position_min_m - x) - s.jaw_damping_n_s_per_m * v)
                .max(0.0);
        }
        let m = j.moving_mass_kg.max(1e-6);
        if self.jaw_stuck {
            if f.abs() <= j.friction_static_n.max(j.friction_coulomb_n) {
                self.jaw_v = 0.0;
                return;
            }
            self.jaw_stuck = false;
            let a = (f - j.friction_coulomb_n * sign(f)) / m;
            self.jaw_v = a * dt;
        } else {
            // viscous part implicit (it is stiff for a light jaw)
            let fc = -j.friction_coulomb_n * sign(v);
            let v1 = (v * m + (f + fc) * dt) / (m + j.friction_viscous_n_s_per_m * dt);
            if v != 0.0 && v1 * v < 0.0 || v == 0.0 && f.abs() <= j.friction_static_n {
                self.jaw_v = 0.0;
                self.jaw_stuck = true;
                return;
            }
            self.jaw_v = v1;
        }
        self.jaw_x += self.jaw_v * dt;
    }

    /// Step until `t_s` (at least one step when `t_s` > now), locking the shared arm per step.
    pub fn run_until(
        &mut self,
        t_s: f64,
        arm: &crate::io::SharedArm,
        base: &mut dyn BaseMotionSource,
    ) -> Result<(), PlantError> {
        while self.t + 0.5 * self.dt < t_s {
            let mut guard = match arm.lock() {
                Ok(g) => g,
                Err(p) => p.into_inner(),
            };
            self.step(&mut guard, base)?;
        }
        Ok(())
    }
}

/// The part of a device the plant reads, copied so that no borrow of the arm is held.
trait CloneMode {
    fn clone_mode(&self) -> SimDevice;
}

impl CloneMode for SimDevice {
    fn clone_mode(&self) -> SimDevice {
        // `joint` is not needed by the loops: keep the copy allocation-free.
        SimDevice {
            device_id: self.device_id,
            joint: String::new(),
            linear: self.linear,
            position: self.position,
            velocity: self.velocity,
            current_a: self.current_a,
            temperature_c: self.temperature_c,
            supply_voltage_v: self.supply_voltage_v,
            over_temperature: self.over_temperature,
            stalled: self.stalled,
            mode: self.mode,
            position_limits: self.position_limits,
            velocity_limit: self.velocity_limit,
            current_limit_a: self.current_limit_a,
        }
    }
}

pub use mavarm::model::mechanical_energy;

/// Rotation matrix of an isometry.
pub fn rotation(t: &Isometry3<f64>) -> Matrix3<f64> {
    t.rotation.to_rotation_matrix().into_inner()
}

/// Point of an isometry's origin.
pub fn origin(t: &Isometry3<f64>) -> Vector3<f64> {
    (t * Point3::origin()).coords
}
