//! The sim-only runner: a scenario played in-process against the plant, through the library's
//! real-time cycle ([`mavarm::runtime::run`], the loop `mavarm run` runs) on an in-process
//! bus and a simulated clock, with no serial protocol or MAVLink in between.
//!
//! Only the world is simulated here: the [`SimBus`] hands the cycle the plant's devices as a
//! driver would (positions as the devices report them, a continuous joint's within a turn;
//! velocities, motor currents, the wrist sensor; commands as device modes), the library's [`SteppedClock`] jumps to each deadline instead of sleeping, and the scenario's
//! commander steps the physics up to the cycle's time, asks the phase tracker for the target
//! and tells the cycle the vehicle's true motion (as the autopilot would report it). Reading,
//! the supervisor, the law, the limiter, the joint map and writing are the runtime's own.

use std::cell::RefCell;
use std::rc::Rc;

use nalgebra::{Isometry3, Vector3};

use mavarm::arm::{
    ArmBus, ArmHealth, BusError, BusStats, CommandKinds, DeviceHealth, DeviceInfo, Wrench,
};
use mavarm::config::{JointMap, JointRole, MappedJoint, SupervisorConfig, TorqueInterface};
use mavarm::control::factory::ControllerKind;
use mavarm::control::{AnyController, ForceSource, Setpoint, SmcStatus, SurfaceFrame};
use mavarm::identify::{
    Excitation, ExcitationConfig, Identifier, IdentifierConfig, JointCalibration,
};
use mavarm::joints::{ArmMode, ArmState, JointCommand, JointLimits, JointVec, Transmission};
use mavarm::link::params::ParamStore;
use mavarm::link::vehicle::VehicleMotion;
use mavarm::model::{Model, MAX_DOF, STANDARD_GRAVITY_M_S2};
use mavarm::runtime::program::cycle_limiter;
use mavarm::runtime::SensorPath;
use mavarm::runtime::{Command, Commander, Cycle, CycleConfig, CycleReport, SteppedClock};

use mavarm::task::{GraspEvent, GripConfig, Gripper, JawReading};

use crate::io::{DeviceMode, SimArm};
use crate::law::{make_controller, ControllerSpec};
use crate::plant::objects::ObjectEvent;
use crate::plant::{BaseMotionSource, BaseSample, Plant};
use crate::report::{normal_force_estimate, PhaseInfo, ReportSample};
use crate::targets::PhaseTracker;

use super::{Scenario, ScenarioError, SimSetup};

/// The result of a sim-only run.
#[derive(Debug, Clone)]
pub struct RunOutput {
    pub phases: Vec<PhaseInfo>,
    pub samples: Vec<ReportSample>,
    pub controller_rate_hz: f64,
    /// The report's `controller`: the law's name first.
    pub controller: String,
    /// One row per controller cycle of the sliding-mode law's status (empty for the other
    /// laws), for `smc_status.csv`.
    pub smc_trace: Vec<SmcTraceRow>,
    /// The runtime cycle's counters (controlled cycles, faults, limiter clamps).
    pub cycle: mavarm::runtime::CycleStats,
    /// What the library's grasp detector said, when.
    pub grasp_events: Vec<GraspRecord>,
    /// The objects' truth: every change of phase, when.
    pub object_events: Vec<ObjectEvent>,
}

/// One thing the library's grasp detector said in a run, at `t_s`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct GraspRecord {
    pub t_s: f64,
    /// `grasped`, `closed_empty` or `lost`.
    pub event: &'static str,
    /// The object's width, m (0 for an empty close).
    pub width_m: f64,
}

impl GraspRecord {
    fn of(t_s: f64, e: GraspEvent) -> Self {
        let (event, width_m) = match e {
            GraspEvent::Grasped { width_m } => ("grasped", width_m),
            GraspEvent::ClosedEmpty => ("closed_empty", 0.0),
            GraspEvent::Lost { width_m, .. } => ("lost", width_m),
        };
        Self {
            t_s,
            event,
            width_m,
        }
    }
}

/// One controller cycle of the sliding-mode law: when, the phase, its status, and the torques
/// it asked for (before the limiter) and those that reached the joints (after it).
#[derive(Debug, Clone, Copy)]
pub struct SmcTraceRow {
    pub t_s: f64,
    pub phase: usize,
    pub status: SmcStatus,
    pub n: usize,
    pub q_rad: [f64; MAX_DOF],
    pub qd_rad_s: [f64; MAX_DOF],
    pub torque_nm: [f64; MAX_DOF],
    pub torque_applied_nm: [f64; MAX_DOF],
    /// The joint torques read from the motor currents this cycle, as the law got them, N·m.
    pub torque_measured_nm: [f64; MAX_DOF],
    /// The momentum observer's external torque per joint, after the stiction rule, N·m.
    pub external_torque_nm: [f64; MAX_DOF],
    /// The true normal contact force at that instant (the plant's), N.
    pub force_true_n: f64,
}

impl SmcTraceRow {
    /// The CSV header of [`SmcTraceRow::csv_line`] for `n` joints.
    pub fn csv_header(n: usize) -> String {
        let mut h = String::from(
            "t_s,phase,task_dim,singular,condition,manipulability,damping,lyapunov,\
             push_n,force_true_n,force_offset_m,in_contact,visibility,spring_n",
        );
        for what in ["e", "s", "dhat"] {
            for i in 0..6 {
                h.push_str(&format!(",{what}{i}"));
            }
        }
        for what in ["q", "qd", "tau", "tau_applied", "tau_measured", "tau_ext"] {
            for i in 0..n {
                h.push_str(&format!(",{what}{i}"));
            }
        }
        h
    }

    pub fn csv_line(&self) -> String {
        let st = &self.status;
        let mut l = format!(
            "{:.4},{},{},{},{:.3},{:.4},{:.4},{:.5e},{:.3},{:.3},{:.5},{},{:.3},{:.3}",
            self.t_s,
            self.phase,
            st.task_dim,
            u8::from(st.singular),
            st.condition_number,
            st.manipulability,
            st.damping,
            st.lyapunov,
            st.push_force_n,
            self.force_true_n,
            st.force_offset_m,
            u8::from(st.in_contact),
            st.estimate_visibility,
            st.spring_n
        );
        for v in [&st.error, &st.s, &st.adaptive] {
            for x in v.iter() {
                l.push_str(&format!(",{x:.5}"));
            }
        }
        for v in [
            &self.q_rad,
            &self.qd_rad_s,
            &self.torque_nm,
            &self.torque_applied_nm,
            &self.torque_measured_nm,
            &self.external_torque_nm,
        ] {
            for x in &v[..self.n] {
                l.push_str(&format!(",{x:.4}"));
            }
        }
        l
    }
}

/// What a sim-only run runs.
#[derive(Debug, Clone, PartialEq)]
pub struct OfflineOptions {
    pub controller: ControllerKind,
    pub force_source: ForceSource,
    /// Tare the wrist sensor on its first reading.
    pub tare: bool,
    /// smc's robust term.
    pub robust: mavarm::control::RobustLaw,
    /// smc's actuation: torques (motor currents) or velocity-resolved joint velocities.
    pub actuation: mavarm::control::Actuation,
    /// The MAVLink parameters a ground station would have set (gains; `demo --param`).
    pub params: Vec<(&'static str, f32)>,
    /// How much of the vehicle's motion the controller is told: all of it, or less, to show
    /// what the compensation does (`demo --offline --vehicle-compensation`).
    pub compensation: VehicleCompensation,
    /// The joints' readings reach the cycle this many cycles late (0: read at the cycle's
    /// instant; 1: as over the Bravo's UDP port, where each cycle reads the replies to the
    /// previous cycle's datagram). `demo --offline --read-latency-cycles`.
    pub read_latency_cycles: usize,
    /// With a latency of one cycle: each cycle's readings are the devices' state this long
    /// after the previous cycle's command reached them, s (0: at the previous cycle's instant,
    /// before the command). The Bravo's UDP port answers a datagram's requests after its
    /// commands, in about 2.5 ms ([`crate::bpl_device::UDP_TURNAROUND`]).
    /// `demo --offline --read-after-command-ms`.
    pub read_after_command_s: f64,
}

/// What the controller is told of the vehicle's motion in the sim-only runner.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum VehicleCompensation {
    /// The attitude, rates, specific force and velocity (the moving base's terms in the
    /// model), and world-frame targets re-solved against the vehicle's pose: as the runtime.
    #[default]
    Full,
    /// Targets held in the world, but the base taken at rest (no rates, accelerations or
    /// velocity: the model's moving-base terms are off); gravity's direction from the attitude.
    Kinematic,
    /// Neither: world-frame targets are held where they were in the vehicle's frame at the
    /// start (they move with the vehicle), and the base is taken at rest; gravity's direction
    /// still from the attitude.
    Off,
}

impl Default for OfflineOptions {
    /// The joint hold: the plant tests' reference law (the demo's default is
    /// `ControllerKind::default()`).
    fn default() -> Self {
        Self {
            controller: ControllerKind::JointPd,
            force_source: ForceSource::Observer,
            tare: true,
            robust: mavarm::control::RobustLaw::BoundaryLayer,
            actuation: mavarm::control::Actuation::Torque,
            params: Vec::new(),
            compensation: VehicleCompensation::Full,
            read_latency_cycles: 0,
            read_after_command_s: 0.0,
        }
    }
}

/// Run a scenario in-process: the plant (the true arm) under the library's cycle with the law
/// `opts.controller` (built by [`make_controller`]) at the scenario's `controller_rate_hz` (200
/// Hz in the shipped scenarios, the Bravo 7's rate over Ethernet), commanding motor current as
/// the real driver's `JointCommand::Current` does through the emulator, with the torque measured
/// from the devices' currents and the wrist sensor's reading moved to the tool point. The
/// vehicle's motion reaches the cycle as the autopilot would report it (attitude, rates, specific
/// force, velocity; the base's frame as the body frame), and world-frame targets are re-solved
/// every cycle against the base pose the plant last saw (a real controller would use the
/// vehicle's navigation estimate).
pub fn run_offline(
    scn: &Scenario,
    setup: &SimSetup,
    base: &mut dyn BaseMotionSource,
    opts: &OfflineOptions,
) -> Result<RunOutput, ScenarioError> {
    run_inner(scn, setup, base, opts, None).map(|(out, _)| out)
}

/// A calibration run ([`run_calibration`]): the sweep each joint followed, what the
/// identification found (model order), and the run itself.
#[derive(Debug, Clone)]
pub struct CalibrationRun {
    pub amplitude_rad: Vec<f64>,
    pub fit: Vec<JointCalibration>,
    pub output: RunOutput,
}

/// `scn` as a calibration would be made on its arm: the same arm (the seed's true plant) at
/// the same initial pose, in calm water (no waves or drift; the current stays) clear of
/// every obstacle, without faults, for `duration_s` of holding (the sweep replaces the hold).
pub fn calibration_scenario(scn: &Scenario, duration_s: f64) -> Scenario {
    let mut c = scn.clone();
    c.name = format!("{}-calibration", scn.name);
    c.description = format!("calibration sweep on the arm of {}", scn.name);
    for key in [
        "significant_height_m",
        "drift_amplitude_m",
        "yaw_drift_amplitude_rad",
    ] {
        c.vehicle.insert(key.into(), toml::Value::Float(0.0));
    }
    c.contact.obstacle.clear();
    c.faults = Default::default();
    c.duration_s = None;
    c.phase = vec![super::Phase {
        name: "calibration".into(),
        kind: super::PhaseKind::Hold,
        duration_s,
        frame: Default::default(),
        tool_position_m: None,
        tool_rpy_rad: None,
        orientation: None,
        joint_positions_rad: Some(scn.initial.joint_positions_rad.clone()),
        force_setpoint_n: 0.0,
        trajectory: Default::default(),
        move_time_s: None,
        circle: None,
        jaw_position_m: None,
        jaw: None,
    }];
    c.object.clear();
    c
}

/// The calibration of `setup`'s arm on `scn`'s true plant ([`calibration_scenario`]): the
/// library's sweep ([`Excitation`]) about the initial pose, tracked by the computed-torque law
/// through the runtime's cycle, with every controlled cycle fed to the library's
/// [`Identifier`]. What a user runs on the vehicle before sensorless force work.
pub fn run_calibration(
    scn: &Scenario,
    setup: &SimSetup,
    t_vehicle_base: Isometry3<f64>,
    excitation: &ExcitationConfig,
    identifier: IdentifierConfig,
) -> Result<CalibrationRun, ScenarioError> {
    let cal = calibration_scenario(scn, excitation.duration_s);
    let mut base = cal.vehicle_base(t_vehicle_base)?;
    let bad = |e: mavarm::identify::CalibrationError| ScenarioError::Invalid {
        field: "calibration".into(),
        reason: e.to_string(),
    };
    let exc = Excitation::new(&cal.initial.joint_positions_rad, &setup.limits, excitation)
        .map_err(bad)?;
    let id = Identifier::new(&Model::new(&setup.nominal)?, identifier).map_err(bad)?;
    let opts = OfflineOptions {
        controller: ControllerKind::Ctpd,
        ..OfflineOptions::default()
    };
    let amplitude_rad = exc.amplitude_rad().to_vec();
    let (output, c) = run_inner(
        &cal,
        setup,
        &mut base,
        &opts,
        Some(Calibrating {
            excitation: exc,
            identifier: id,
            error: None,
        }),
    )?;
    let c = c.ok_or_else(|| ScenarioError::Invalid {
        field: "calibration".into(),
        reason: "the run lost its identification".into(),
    })?;
    if let Some(e) = c.error {
        return Err(ScenarioError::Invalid {
            field: "calibration".into(),
            reason: e,
        });
    }
    Ok(CalibrationRun {
        amplitude_rad,
        fit: c.identifier.solve(),
        output,
    })
}

fn run_inner(
    scn: &Scenario,
    setup: &SimSetup,
    base: &mut dyn BaseMotionSource,
    opts: &OfflineOptions,
    calibration: Option<Calibrating>,
) -> Result<(RunOutput, Option<Calibrating>), ScenarioError> {
    let n = setup.nominal.joints.len();
    let (plant_params, plant_acts) = setup.plant_nominal();
    let (true_params, true_acts) = scn.mismatch.apply(plant_params, plant_acts, scn.seed);
    let names = setup.joint_names();
    let faults = scn.plant_faults(&names, &setup.joint_device_ids, setup.jaw_device_id)?;
    let cfg = scn.plant_config(true_params, true_acts, setup.jaw.clone(), faults)?;
    let plant = Plant::new(cfg)?;
    let arm = plant.make_sim_arm(&setup.joint_device_ids, setup.jaw_device_id)?;
    let nominal = Model::new(&setup.nominal)?;
    let limits: Vec<JointLimits> = setup.limits.clone();
    let first = base.sample(0.0);
    let t0 = first.t_world_base;
    // Reachability against the base's pose at t = 0 (the waves may have it displaced from its
    // nominal pose, against which `joint_targets` is the hard check): warn only.
    if let Err(e) = scn.joint_targets(&nominal, &t0, &limits) {
        log::warn!("scenario {}: {e} (base pose at t = 0)", scn.name);
    }
    let ctrl_every = (scn.physics_rate_hz / scn.controller_rate_hz)
        .round()
        .max(1.0) as u64;
    // the period on the physics grid, so that every cycle falls on a physics step
    let period_s = ctrl_every as f64 / scn.physics_rate_hz;
    // readings taken after the previous cycle's command (a cycle late only), in physics steps
    let a = opts.read_after_command_s;
    if !(a.is_finite() && a >= 0.0 && a < period_s) || (a > 0.0 && opts.read_latency_cycles != 1) {
        return Err(ScenarioError::Invalid {
            field: "read_after_command_s".into(),
            reason: format!(
                "must be in [0, {period_s}) s, and only with a latency of one cycle; got {a} s \
                 at a latency of {}",
                opts.read_latency_cycles
            ),
        });
    }
    let after_steps = ((a * scn.physics_rate_hz).round() as u64).min(ctrl_every - 1);
    let after_command_s = after_steps as f64 / scn.physics_rate_hz;
    let mid_sample = Rc::new(RefCell::new(MidSample::default()));
    let law = make_controller(
        opts.controller,
        &ControllerSpec {
            params: &setup.nominal,
            model: &nominal,
            q_ref: &scn.initial.joint_positions_rad,
            limits: &limits,
            period_s,
            force_source: opts.force_source,
            robust: opts.robust,
            actuation: opts.actuation,
            mavlink_params: &opts.params,
            static_friction_nm: setup.identified_static_friction_nm,
            reads_late: opts.read_latency_cycles > 0,
            sample_after_command_s: after_command_s,
        },
    )
    .map_err(|e| ScenarioError::Invalid {
        field: "controller".into(),
        reason: e.to_string(),
    })?;
    let description = law.description.clone();
    let map = sim_joint_map(setup)?;
    let n_bus = map.bus_len();
    let force_max_n = f64::from(ParamStore::in_memory().get("FORCE_MAX_N"));
    let mut cycle = Cycle::new(
        map,
        law.law,
        CycleConfig {
            safe_mode: ArmMode::Hold,
            supervisor: SupervisorConfig::default(),
            // the base's frame is the vehicle's body frame of the motion below
            t_body_base: Isometry3::identity(),
            limiter: cycle_limiter(force_max_n),
        },
    )
    .with_model(Model::new(&setup.nominal)?);
    if let Some(s) = scn.sensors.force_torque_spec() {
        cycle = cycle.with_sensor(SensorPath::new(s.t_tool_sensor, opts.tare));
    }
    let arm = Rc::new(RefCell::new(arm));
    let mut bus = SimBus {
        arm: Rc::clone(&arm),
        n: n_bus,
        latency: opts.read_latency_cycles,
        history: std::collections::VecDeque::with_capacity(opts.read_latency_cycles + 1),
        ft_history: std::collections::VecDeque::with_capacity(opts.read_latency_cycles + 1),
        mid: (after_steps > 0).then(|| Rc::clone(&mid_sample)),
    };
    let log_every = (scn.physics_rate_hz / scn.log_rate_hz).round().max(1.0) as u64;
    let steps = (scn.total_duration_s() * scn.physics_rate_hz).round() as u64;
    let mut q_target = [0.0; MAX_DOF];
    q_target[..n].copy_from_slice(&scn.initial.joint_positions_rad);
    let mut world = ScenarioCommander {
        scn,
        n,
        has_jaw: setup.jaw.is_some(),
        plant,
        arm,
        base: RecordedBase {
            inner: base,
            last: first,
        },
        tracker: PhaseTracker::new(scn, nominal, limits)?,
        steps_done: 0,
        steps_total: steps,
        log_every,
        period_s,
        q_target,
        tool_target: None,
        last_tool_m: None,
        phase: 0,
        force: None,
        estimate: None,
        force_source: None,
        samples: Vec::with_capacity((steps / log_every + 2) as usize),
        smc_trace: Vec::new(),
        error: None,
        calibration,
        compensation: opts.compensation,
        t_world_base0: t0,
        after_steps,
        mid: mid_sample,
        gripper: setup.jaw.as_ref().map(|j| {
            let mut c = GripConfig::new(
                j.position_min_m,
                j.position_max_m,
                0.5 * j.current_max_a,
                j.current_max_a,
                0.003,
            );
            if let Some(a) = scn.grip_current_a {
                c.grip_current_a = a.abs().min(j.current_max_a);
            }
            Gripper::new(c)
        }),
        jaw_phase: None,
        jaw_reading: None,
        grasp_events: Vec::new(),
    };
    let clock = SteppedClock::new();
    let stats = run_ready(mavarm::runtime::run(
        &mut cycle, &mut bus, &clock, period_s, &mut world,
    ))
    .ok_or_else(|| ScenarioError::Invalid {
        field: "offline".into(),
        reason: "the cycle waited on I/O, which the in-process bus never does".into(),
    })?;
    if let Some(e) = world.error {
        return Err(e);
    }
    Ok((
        RunOutput {
            phases: scn.phase_infos(),
            samples: world.samples,
            controller_rate_hz: 1.0 / period_s,
            controller: description,
            smc_trace: world.smc_trace,
            cycle: stats,
            grasp_events: world.grasp_events,
            object_events: world.plant.objects().events().to_vec(),
        },
        world.calibration,
    ))
}

/// The joint map of the simulated arm as the runtime would resolve it from its config: the
/// model's joints in order with their nominal transmissions (the torque per ampere the
/// controller knows) and limits, then the jaws; motor current as the torque interface.
fn sim_joint_map(setup: &SimSetup) -> Result<JointMap, ScenarioError> {
    let mut joints = Vec::new();
    for (k, ((a, j), l)) in setup
        .actuators
        .iter()
        .zip(&setup.nominal.joints)
        .zip(&setup.limits)
        .enumerate()
    {
        joints.push(MappedJoint {
            name: j.name.clone(),
            device_id: setup.joint_device_ids.get(k).copied().unwrap_or(0),
            bus_index: k,
            role: JointRole::Model(k),
            transmission: Transmission {
                motor_torque_constant_nm_per_a: a.torque_per_amp_nm_per_a,
                ..Transmission::default()
            },
            limits: *l,
        });
    }
    if let (Some(jaw), Some(id)) = (&setup.jaw, setup.jaw_device_id) {
        joints.push(MappedJoint {
            name: mavarm::config::JAW_NAME.into(),
            device_id: id,
            bus_index: joints.len(),
            role: JointRole::Jaw,
            transmission: Transmission::default(),
            limits: JointLimits::default()
                .with_position(jaw.position_min_m, jaw.position_max_m)
                .with_current(jaw.current_max_a),
        });
    }
    JointMap::from_joints(TorqueInterface::Current, joints).map_err(|e| ScenarioError::Invalid {
        field: format!("arm.{}", e.field),
        reason: e.message,
    })
}

/// Poll a future that never waits to its end; `None` if it would have waited.
fn run_ready<F: std::future::Future>(f: F) -> Option<F::Output> {
    let mut f = std::pin::pin!(f);
    let mut cx = std::task::Context::from_waker(std::task::Waker::noop());
    match f.as_mut().poll(&mut cx) {
        std::task::Poll::Ready(v) => Some(v),
        std::task::Poll::Pending => None,
    }
}

/// The plant's devices as a driver hands them to the cycle (bus order = the joint map's:
/// the model's joints, then the jaws). Every read is fresh (or `latency` cycles old, as the
/// runner is told); commands become device modes.
pub struct SimBus {
    arm: Rc<RefCell<SimArm>>,
    n: usize,
    /// Readings this many cycles old are handed out ([`OfflineOptions::read_latency_cycles`]).
    latency: usize,
    /// The last `latency + 1` readings (position, velocity, current per device), oldest first.
    history: std::collections::VecDeque<Vec<(f64, f64, f64)>>,
    /// The wrist sensor's last `latency + 1` readings, oldest first: it comes in the same
    /// replies as the joints' states.
    ft_history: std::collections::VecDeque<Option<[f64; 6]>>,
    /// The readings the commander took part-way through the last interval, handed out in
    /// place of the history's once there are some ([`OfflineOptions::read_after_command_s`]).
    mid: Option<Rc<RefCell<MidSample>>>,
}

impl SimBus {
    /// The commander's part-way readings, once it has taken some.
    fn mid_sample(&self) -> Option<std::cell::Ref<'_, MidSample>> {
        self.mid
            .as_ref()
            .map(|m| m.borrow())
            .filter(|m| !m.devices.is_empty())
    }
}

impl ArmBus for SimBus {
    async fn identify(&mut self) -> Result<Vec<DeviceInfo>, BusError> {
        Ok(self
            .arm
            .borrow()
            .devices
            .iter()
            .map(|d| DeviceInfo {
                joint: d.joint.clone(),
                device_id: d.device_id,
                model: Some("mavarm-sitl plant".into()),
                serial_number: None,
                firmware: None,
            })
            .collect())
    }

    async fn read_state(&mut self, out: &mut ArmState) -> Result<(), BusError> {
        let arm = self.arm.borrow();
        let now = std::time::Instant::now();
        out.n = self.n.min(arm.devices.len());
        // what the devices read now, handed out `latency` cycles later (the UDP bus hands the
        // cycle the replies to the previous cycle's datagram)
        let mut reading = if self.history.len() > self.latency {
            self.history.pop_front().unwrap_or_default()
        } else {
            Vec::with_capacity(out.n)
        };
        reading.clear();
        reading.extend(
            arm.devices
                .iter()
                .take(out.n)
                .map(|d| (d.reported_position(), d.velocity, d.current_a)),
        );
        self.history.push_back(reading);
        if self.ft_history.len() > self.latency {
            self.ft_history.pop_front();
        }
        self.ft_history.push_back(arm.force_torque);
        let mid = self.mid_sample();
        let oldest = match (&mid, self.history.front()) {
            (Some(m), _) => &m.devices,
            (None, Some(h)) => h,
            (None, None) => return Ok(()),
        };
        for (j, &(position, velocity, current_a)) in out.joints.iter_mut().zip(oldest) {
            j.position = position;
            j.velocity = velocity;
            j.current_a = current_a;
            j.stamp = Some(now);
            j.stale = false;
        }
        Ok(())
    }

    async fn write(&mut self, commands: &[JointCommand]) -> Result<(), BusError> {
        let mut arm = self.arm.borrow_mut();
        for (d, c) in arm.devices.iter_mut().zip(commands) {
            d.mode = match *c {
                JointCommand::Current(i) => DeviceMode::Current(i),
                JointCommand::Torque(t) => DeviceMode::Torque(t),
                JointCommand::Velocity(v) => DeviceMode::Velocity(v),
                JointCommand::Position(p) => DeviceMode::Position(d.position_goal(p)),
                JointCommand::None => continue,
            };
        }
        Ok(())
    }

    async fn set_mode(&mut self, mode: ArmMode) -> Result<(), BusError> {
        let mut arm = self.arm.borrow_mut();
        for d in &mut arm.devices {
            d.mode = match mode {
                // enabled: the devices follow the next commands; until then they hold
                ArmMode::Enabled if d.mode == DeviceMode::Off => DeviceMode::Hold,
                ArmMode::Enabled => d.mode,
                ArmMode::Hold => DeviceMode::Hold,
                ArmMode::Disabled | ArmMode::Passive => DeviceMode::Off,
            };
        }
        Ok(())
    }

    async fn health(&mut self) -> Result<ArmHealth, BusError> {
        let arm = self.arm.borrow();
        Ok(ArmHealth {
            // the flags the emulators report (over-temperature, stall), as one word
            devices: arm
                .devices
                .iter()
                .map(|d| DeviceHealth {
                    device_id: d.device_id,
                    temperature_c: Some(d.temperature_c),
                    supply_voltage_v: Some(d.supply_voltage_v),
                    hardware_flags: u32::from(d.over_temperature) | u32::from(d.stalled) << 1,
                })
                .collect(),
            force_torque: None,
        })
    }

    fn command_kinds(&self) -> CommandKinds {
        CommandKinds::ALL
    }

    fn stats(&self) -> BusStats {
        BusStats::default()
    }

    fn latest_force_torque(&self) -> Option<Wrench> {
        let reading = match self.mid_sample() {
            Some(m) => m.force_torque,
            None => self.ft_history.front().copied().flatten(),
        };
        reading.map(|r| Wrench {
            force_n: [r[0], r[1], r[2]],
            torque_nm: [r[3], r[4], r[5]],
            stamp: Some(std::time::Instant::now()),
        })
    }
}

/// The base's motion source, keeping the sample of the last physics step (the vehicle's
/// motion the autopilot would report).
struct RecordedBase<'a> {
    inner: &'a mut dyn BaseMotionSource,
    last: BaseSample,
}

impl BaseMotionSource for RecordedBase<'_> {
    fn sample(&mut self, t_s: f64) -> BaseSample {
        self.last = self.inner.sample(t_s);
        self.last
    }
}

/// The vehicle's motion as the autopilot reports it, from the base's true motion, with the
/// base's frame as the body frame: attitude, body rates, the IMU's specific force, velocity
/// and position.
fn vehicle_motion(bs: &BaseSample) -> VehicleMotion {
    let r = bs.t_world_base.rotation;
    let g_base = r.inverse() * Vector3::new(0.0, 0.0, STANDARD_GRAVITY_M_S2);
    let now = std::time::Instant::now();
    VehicleMotion {
        q_ned_body: r,
        omega_body: bs.motion.omega,
        specific_force_body: Some(bs.motion.linear_acceleration - g_base),
        velocity_ned: Some(r * bs.motion.linear_velocity),
        position_ned: Some(bs.t_world_base.translation.vector),
        attitude_stamp: Some(now),
        imu_stamp: Some(now),
        position_stamp: Some(now),
        ..VehicleMotion::default()
    }
}

/// The scenario as the cycle's commander: the physics stepped up to each cycle's time, the
/// phase tracker's target, the vehicle's motion, and the report's samples and trace.
struct ScenarioCommander<'a> {
    scn: &'a Scenario,
    n: usize,
    has_jaw: bool,
    plant: Plant,
    arm: Rc<RefCell<SimArm>>,
    base: RecordedBase<'a>,
    tracker: PhaseTracker,
    steps_done: u64,
    steps_total: u64,
    log_every: u64,
    period_s: f64,
    q_target: [f64; MAX_DOF],
    tool_target: Option<Vector3<f64>>,
    /// The last cycle's tool target, base frame.
    last_tool_m: Option<Vector3<f64>>,
    phase: usize,
    force: Option<mavarm::control::ForceSetpoint>,
    estimate: Option<f64>,
    force_source: Option<ForceSource>,
    samples: Vec<ReportSample>,
    smc_trace: Vec<SmcTraceRow>,
    /// What ended the run early, if anything did.
    error: Option<ScenarioError>,
    /// A calibration run: the sweep that replaces the phases' targets, and the identification
    /// fed every cycle.
    calibration: Option<Calibrating>,
    compensation: VehicleCompensation,
    /// The base's pose at the start (where [`VehicleCompensation::Off`] holds it).
    t_world_base0: Isometry3<f64>,
    /// The devices' readings are taken this many physics steps into each cycle's interval,
    /// for the bus to hand out at the next cycle (0: the bus reads at the cycle's instant).
    after_steps: u64,
    mid: Rc<RefCell<MidSample>>,
    /// The library's gripper, once a phase has told the jaws something (`[[phase]] jaw`).
    gripper: Option<Gripper>,
    /// The phase whose jaw action was taken last.
    jaw_phase: Option<usize>,
    jaw_reading: Option<JawReading>,
    grasp_events: Vec<GraspRecord>,
}

/// The devices' readings taken part-way through a cycle's interval (as the Bravo's UDP port
/// answers a datagram's requests after its commands): position, velocity and current per
/// device, and the wrist sensor's reading.
#[derive(Default)]
struct MidSample {
    /// Empty until the first is taken.
    devices: Vec<(f64, f64, f64)>,
    force_torque: Option<[f64; 6]>,
}

/// The library's calibration as the commander runs it.
struct Calibrating {
    excitation: Excitation,
    identifier: Identifier,
    error: Option<String>,
}

impl ScenarioCommander<'_> {
    /// The physics up to step `to` (the samples logged on the way).
    fn advance(&mut self, to: u64) -> Result<(), ScenarioError> {
        let start = self.steps_done;
        while self.steps_done < to {
            self.plant
                .step(&mut self.arm.borrow_mut(), &mut self.base)?;
            if self.after_steps > 0 && self.steps_done + 1 - start == self.after_steps {
                let arm = self.arm.borrow();
                let mut mid = self.mid.borrow_mut();
                mid.devices.clear();
                mid.devices.extend(
                    arm.devices
                        .iter()
                        .map(|d| (d.reported_position(), d.velocity, d.current_a)),
                );
                mid.force_torque = arm.force_torque;
            }
            if self.steps_done % self.log_every == 0 {
                self.samples.push(self.scn.report_sample(
                    self.plant.truth(),
                    self.q_target,
                    self.tool_target.map(Into::into),
                    self.estimate,
                    self.force_source,
                    Some(self.period_s),
                ));
            }
            self.steps_done += 1;
        }
        Ok(())
    }
}

impl Commander<AnyController> for ScenarioCommander<'_> {
    fn command(&mut self, t_s: f64, cmd: &mut Command) -> bool {
        let to = ((t_s * self.scn.physics_rate_hz).round() as u64).min(self.steps_total);
        if let Err(e) = self.advance(to) {
            self.error = Some(e);
            return false;
        }
        if self.steps_done >= self.steps_total {
            return false;
        }
        let t_wb = match self.compensation {
            VehicleCompensation::Off => self.t_world_base0,
            _ => self.base.last.t_world_base,
        };
        let target = match self.tracker.update(self.scn, t_s, &t_wb) {
            Ok(t) => t,
            Err(e) => {
                self.error = Some(e.into());
                return false;
            }
        };
        self.q_target = target.q_rad;
        self.tool_target = target.tool_m;
        self.phase = target.phase;
        self.force = target.force;
        // the tool target's velocity in the base frame, as the runtime's executive gives it:
        // its path's and the vehicle's motion together (a world-frame target moves in the base
        // frame with the waves), by the difference over the period
        let mut tool = target.tool;
        if let Some(t) = tool.as_mut() {
            if let Some(last) = self.last_tool_m {
                t.velocity_m_s = (t.position_m - last) / self.period_s;
            }
            self.last_tool_m = Some(t.position_m);
        } else {
            self.last_tool_m = None;
        }
        cmd.active = true;
        cmd.setpoint = Setpoint {
            tool,
            force: target.force,
            ..Setpoint::hold(JointVec::from_array(&self.q_target, self.n))
        };
        if let Some(c) = &self.calibration {
            let mut q = JointVec::zeros(self.n);
            let mut qd = JointVec::zeros(self.n);
            c.excitation.sample(t_s, &mut q, &mut qd);
            self.q_target[..self.n].copy_from_slice(&q);
            cmd.setpoint = Setpoint {
                qd,
                ..Setpoint::hold(q)
            };
        }
        cmd.jaw = self.jaw_command(t_s, target.phase, target.jaw_m);
        cmd.vehicle = vehicle_motion(&self.base.last);
        if self.compensation != VehicleCompensation::Full {
            cmd.vehicle.omega_body = Vector3::zeros();
            cmd.vehicle.specific_force_body = None;
            cmd.vehicle.velocity_ned = None;
            // without the vehicle's velocity the tool's motion against an earth-fixed surface
            // is not known (as the runtime's executive says)
            if let Some(f) = cmd.setpoint.force.as_mut() {
                if f.surface == SurfaceFrame::Earth {
                    f.surface = SurfaceFrame::Unknown;
                }
            }
        }
        true
    }

    fn observe(&mut self, t_s: f64, report: &CycleReport<'_, AnyController>) {
        self.jaw_reading = report.jaw.filter(|j| !j.stale).map(|j| JawReading {
            position_m: j.position,
            velocity_m_s: j.velocity,
            current_a: j.current_a,
        });
        self.estimate =
            normal_force_estimate(report.output.force_estimate_n.as_ref(), self.force.as_ref());
        self.force_source = report.output.force_source;
        if let Some(c) = &mut self.calibration {
            if report.step.controlled {
                let n = self.n;
                if let Err(e) = c.identifier.push(
                    &report.q[..n],
                    &report.qd[..n],
                    &report.torque_measured_nm[..n],
                    report.base,
                    report.period_s,
                ) {
                    c.error.get_or_insert(e.to_string());
                }
            } else {
                c.identifier.break_windows();
            }
        }
        if let (Some(st), Some((applied, _))) = (report.law.smc_status(), report.commanded) {
            self.smc_trace
                .push(self.trace_row(t_s, st, report, applied));
        }
    }
}

impl ScenarioCommander<'_> {
    /// The jaws' command: the phase's jaw action through the library's gripper (from the
    /// first phase that gives one), else the phase's jaw position.
    fn jaw_command(&mut self, t_s: f64, phase: usize, jaw_m: Option<f64>) -> JointCommand {
        if !self.has_jaw {
            return JointCommand::None;
        }
        let action = self.scn.phase[phase].jaw;
        if let (Some(g), Some(a)) = (self.gripper.as_mut(), action) {
            if self.jaw_phase != Some(phase) {
                self.jaw_phase = Some(phase);
                g.act(a.action());
            }
        }
        match (self.gripper.as_mut(), self.jaw_phase) {
            (Some(g), Some(_)) => {
                let out = g.update(self.jaw_reading.as_ref(), t_s);
                if let Some(e) = out.event {
                    self.grasp_events.push(GraspRecord::of(t_s, e));
                }
                out.command
            }
            _ => jaw_m.map_or(JointCommand::None, JointCommand::Position),
        }
    }

    fn trace_row(
        &self,
        t_s: f64,
        status: &SmcStatus,
        report: &CycleReport<'_, AnyController>,
        applied: &JointVec,
    ) -> SmcTraceRow {
        let n = self.n;
        let mut row = SmcTraceRow {
            t_s,
            phase: self.phase,
            status: *status,
            n,
            q_rad: [0.0; MAX_DOF],
            qd_rad_s: [0.0; MAX_DOF],
            torque_nm: [0.0; MAX_DOF],
            torque_applied_nm: [0.0; MAX_DOF],
            torque_measured_nm: [0.0; MAX_DOF],
            external_torque_nm: [0.0; MAX_DOF],
            force_true_n: self.plant.truth().contact.normal_force_n,
        };
        if let mavarm::control::AnyController::Smc(c) = report.law {
            let r = c.estimator().external_torques();
            let k = n.min(r.len());
            row.external_torque_nm[..k].copy_from_slice(&r[..k]);
        }
        row.q_rad[..n].copy_from_slice(&report.q[..n]);
        row.qd_rad_s[..n].copy_from_slice(&report.qd[..n]);
        row.torque_nm[..n].copy_from_slice(&report.output.torque_nm[..n]);
        row.torque_applied_nm[..n].copy_from_slice(&applied[..n]);
        row.torque_measured_nm[..n].copy_from_slice(&report.torque_measured_nm[..n]);
        row
    }
}
