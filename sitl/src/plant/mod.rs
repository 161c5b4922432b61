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
//!
//! # Layout
//!
//! `spec` holds the parts' specifications (actuators, jaws, stops, device loops, sensors, plant
//! faults), `base` the sources of base motion, `step` the physics step, one function per stage
//! (actuators and stops, kinematics and contact, the F/T sensor, the truth, dynamics with
//! stick/slip friction, integration, the jaws, the devices' sensors).

// Joint loops index several parallel fixed-size arrays at once.
#![allow(clippy::needless_range_loop)]

mod base;
pub mod objects;
mod spec;
mod step;

use nalgebra::{Isometry3, Matrix3, Point3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use mavarm::model::{
    Jacobian, JointMatrix, Model, ModelError, ModelParams, Terms, Workspace, MAX_DOF,
};

use crate::contact::{ContactState, Environment};
use crate::io::{DeviceMode, SimArm, SimDevice};

pub use base::{BaseMotionSource, BaseSample, FixedBase, SinusoidalVehicle};
pub use spec::{
    ActuatorSpec, DeviceLoopGains, ForceTorqueSpec, JawSpec, PlantFault, PlantFaultKind,
    SensorSpec, StopSpec,
};

/// Standard gravity, m/s² (the library model's value).
pub const GRAVITY_M_S2: f64 = mavarm::model::STANDARD_GRAVITY_M_S2;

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
    /// The joints' friction is the model's smooth one (viscous plus Coulomb through the model's
    /// smooth sign, as the controller's model computes it) instead of stick/slip with
    /// breakaway: the plant whose friction the controller knows exactly.
    pub smooth_friction: bool,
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
    /// Objects the jaws can pick up ([`objects`]).
    pub objects: Vec<objects::ObjectSpec>,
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
            smooth_friction: false,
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
            objects: Vec::new(),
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
    objects: objects::Objects,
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
            objects: objects::Objects::new(cfg.objects.clone()),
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
            // no hard stops: a continuous joint, reported within a turn
            d.continuous = d.position_limits.is_none();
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

    /// The objects' truth.
    pub fn objects(&self) -> &objects::Objects {
        &self.objects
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

/// The arm's mechanical energy: the model's.
pub use mavarm::model::mechanical_energy;

/// Rotation matrix of an isometry.
pub fn rotation(t: &Isometry3<f64>) -> Matrix3<f64> {
    t.rotation.to_rotation_matrix().into_inner()
}

/// Point of an isometry's origin.
pub fn origin(t: &Isometry3<f64>) -> Vector3<f64> {
    (t * Point3::origin()).coords
}
