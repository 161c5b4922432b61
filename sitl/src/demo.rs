//! `mavarm-sitl demo`: the simulated vehicle + arm and a controller that reaches them only
//! through the arm's serial protocol (the library's driver on the pty) and MAVLink (the
//! library's vehicle link through the hub), for a whole scenario, then the report.
//!
//! The controller is the library's: mavarm's runtime cycle ([`mavarm::runtime::run`]) with its
//! supervisor, driving one of the library's control laws (chosen by name through
//! [`make_controller`]) through the library's driver. The simulator only plays the world and, as
//! a ground station would, tells the controller each phase's targets: the joint targets (by the
//! library's IK), the tool target in the base frame, the contact-force target along the wall's
//! normal, and the wrist force/torque sensor's reading moved to the tool point.
//! `--compare` ([`compare`]) runs every available law on the same scenario and seed.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Translation3, Vector3};
use tokio::sync::watch;

use mavarm::arm::{ArmBus, Driver, Wrench};
use mavarm::config::{to_model, ArmFile, JointMap, SupervisorConfig};
use mavarm::control::{ControlError, ForceSource, Setpoint, ToolWrench};
use mavarm::joints::{ArmMode, JointCommand, JointLimits, JointVec};
use mavarm::link::vehicle::{LinkIdentity, VehicleLink, VehicleMotion};
use mavarm::model::{Model, ModelParams, Workspace};
use mavarm::runtime::{
    tool_wrench_from_sensor, Command, Commander, Cycle, CycleConfig, CycleReport,
};

use crate::hub::HubConfig;
use crate::report::{self, RunMeta};
use crate::scenario::Scenario;
use crate::system::{ControllerNote, SimSystem, SystemOptions};
use crate::targets::PhaseTracker;

/// The control laws the demo can run, by the names the CLI and the reports use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ControllerKind {
    /// The seed's parallel position/force sliding-mode law in operational space.
    Smc,
    /// Operational-space impedance.
    Impedance,
    /// Computed torque with PD.
    Ctpd,
    /// The joint-space PD hold with gravity and buoyancy compensation.
    JointPd,
}

impl ControllerKind {
    /// Every law, in the order `--compare` runs them.
    pub const ALL: [ControllerKind; 4] = [
        ControllerKind::Smc,
        ControllerKind::Impedance,
        ControllerKind::Ctpd,
        ControllerKind::JointPd,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            ControllerKind::Smc => "smc",
            ControllerKind::Impedance => "impedance",
            ControllerKind::Ctpd => "ctpd",
            ControllerKind::JointPd => "jointpd",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.as_str() == name)
    }

    /// Whether the library has this law yet (see [`make_controller`]).
    pub fn is_available(self) -> bool {
        // every law of the library runs here
        let _ = self;
        true
    }

    /// The laws that can run, in `--compare` order.
    pub fn available() -> Vec<ControllerKind> {
        Self::ALL.into_iter().filter(|k| k.is_available()).collect()
    }

    /// The default law: the seed's `smc`, the only one that regulates the contact force
    /// (`jointpd` holds the joints; `--controller` picks another).
    pub fn default_kind() -> Self {
        ControllerKind::Smc
    }
}

impl std::fmt::Display for ControllerKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// What a law is built from: the controller's (nominal) arm, the posture it starts in, the
/// joint limits, the cycle period it runs at and the force-estimate source asked for.
#[derive(Debug, Clone, Copy)]
pub struct ControllerSpec<'a> {
    pub params: &'a ModelParams,
    pub model: &'a Model,
    pub q_ref: &'a [f64],
    pub limits: &'a [JointLimits],
    pub period_s: f64,
    pub force_source: ForceSource,
}

/// A law chosen at run time (the library's [`mavarm::control::AnyController`]), with what the
/// report says of it.
pub struct ChosenLaw {
    pub law: mavarm::control::AnyController,
    /// The report's `controller`: the law's name first, then how it was set up.
    pub description: String,
}

/// Build the law `kind` for this arm and rate through the library's factory: the one place a
/// name becomes a law.
pub fn make_controller(
    kind: ControllerKind,
    spec: &ControllerSpec<'_>,
) -> Result<ChosenLaw, DemoError> {
    let lib_kind: mavarm::control::ControllerKind = kind
        .as_str()
        .parse()
        .map_err(|e| DemoError::Other(format!("{e}")))?;
    let opts = mavarm::control::BuildOptions {
        period_s: spec.period_s,
        limits: spec.limits,
        q_ref: spec.q_ref,
        force: mavarm::control::ForceConfig::with_source(spec.force_source),
    };
    let law = mavarm::control::AnyController::build(lib_kind, spec.params, &opts)?;
    let description = match kind {
        ControllerKind::Smc => format!(
            "smc (the seed's parallel position/force sliding-mode law in operational space, \
             force from the {})",
            spec.force_source.as_str()
        ),
        ControllerKind::Impedance => format!(
            "impedance (operational-space impedance, force from the {})",
            spec.force_source.as_str()
        ),
        ControllerKind::Ctpd => "ctpd (computed torque with joint PD; no force estimate)".into(),
        ControllerKind::JointPd => "jointpd (mavarm's joint-space PD hold with gravity and \
                                    buoyancy compensation, gains for the cycle period; no force \
                                    estimate)"
            .into(),
    };
    let _ = spec.model;
    Ok(ChosenLaw { law, description })
}

#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    #[error(transparent)]
    System(#[from] crate::system::SystemError),
    #[error("arm bus: {0}")]
    Bus(#[from] mavarm::arm::BusError),
    #[error("vehicle link: {0}")]
    Link(#[from] mavarm::link::vehicle::LinkError),
    #[error("model: {0}")]
    Model(#[from] mavarm::model::ModelError),
    #[error("report: {0}")]
    Report(#[from] crate::report::ReportError),
    #[error("controller: {0}")]
    Control(#[from] ControlError),
    #[error("scenario: {0}")]
    Scenario(#[from] crate::scenario::ScenarioError),
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{0}")]
    Other(String),
}

/// Options of one demo run.
#[derive(Debug, Clone)]
pub struct DemoOptions {
    pub report_dir: Option<PathBuf>,
    /// Run only this long (default: the scenario's duration).
    pub seconds: Option<f64>,
    /// Where the arm's pty appears.
    pub link: PathBuf,
    /// Print a progress line every this many seconds (0 = never).
    pub progress_every_s: f64,
    /// List the controller's bus joints in reverse order (the joint map must put each one
    /// back in its place: a wiring order is not the kinematic order).
    pub reverse_bus: bool,
    /// The law to run.
    pub controller: ControllerKind,
    /// The contact-force estimate the law should use.
    pub force_source: ForceSource,
    /// Tare the wrist force/torque sensor on its first reading (the arm in free space).
    pub tare: bool,
    /// Reach a BPL arm over UDP (its Ethernet port) instead of the pty.
    pub udp: bool,
}

impl DemoOptions {
    /// The defaults of `mavarm-sitl demo` with the arm's pty at `link`.
    pub fn new(link: PathBuf) -> Self {
        Self {
            report_dir: None,
            seconds: None,
            link,
            progress_every_s: 5.0,
            reverse_bus: false,
            controller: ControllerKind::default_kind(),
            force_source: ForceSource::Observer,
            tare: true,
            udp: false,
        }
    }
}

/// Statistics of the controller's run: the runtime's cycle counters and what the demo adds.
#[derive(Debug, Clone, Copy, Default)]
pub struct CycleStats {
    pub cycle: mavarm::runtime::CycleStats,
    /// Reopens of the serial port by the driver.
    pub reconnects: u64,
    pub rate_hz: f64,
    pub attitude_messages: u64,
}

/// The base pose in the scenario's world as the controller reconstructs it from MAVLink:
/// LOCAL_POSITION_NED and ATTITUDE, the mount, and the world origin it was told.
fn base_pose_from_link(
    vm: &VehicleMotion,
    t_body_base: &Isometry3<f64>,
    world_origin_ned: &Vector3<f64>,
) -> Isometry3<f64> {
    let p = vm.position_ned.unwrap_or(*world_origin_ned) - world_origin_ned;
    Isometry3::from_parts(Translation3::from(p), vm.q_ned_body) * t_body_base
}

/// The scenario as a ground station would command it: each cycle's joint targets from the
/// phase tracker, the vehicle's motion from the link; the controller's note for the report and
/// the progress line.
struct ScenarioCommander<'a> {
    sys: &'a SimSystem,
    tracker: PhaseTracker,
    vm_rx: watch::Receiver<VehicleMotion>,
    t_body_base: Isometry3<f64>,
    origin: Vector3<f64>,
    end_s: f64,
    phase: usize,
    target: crate::targets::Target,
    error: Option<mavarm::model::ModelError>,
    progress_every_s: f64,
    next_progress: f64,
    started: Instant,
    cycles: u64,
    /// For the sensor's transform: the forward kinematics at the measured joints.
    ws: Workspace,
    t_tool_sensor: Option<Isometry3<f64>>,
    tare_enabled: bool,
    tare: Option<Wrench>,
    sensor_wrench: Option<ToolWrench>,
    /// A sensor reading older than this is not used, s.
    sensor_max_age_s: f64,
}

impl ScenarioCommander<'_> {
    /// The sensor's latest reading at the tool point, base frame (the tare taken on the first).
    fn sensor_at_tool(&mut self, q: &JointVec, ft: Option<&Wrench>) -> Option<ToolWrench> {
        let t_tool_sensor = self.t_tool_sensor?;
        let ft = ft?;
        let fresh = ft
            .stamp
            .is_some_and(|s| s.elapsed().as_secs_f64() <= self.sensor_max_age_s);
        if !fresh {
            return None;
        }
        if self.tare_enabled && self.tare.is_none() {
            self.tare = Some(*ft);
        }
        let pose = self
            .tracker
            .model()
            .forward_kinematics(&q[..], &mut self.ws)
            .ok()?;
        let t_base_tool = Isometry3::from_parts(
            Translation3::from(pose.translation),
            nalgebra::UnitQuaternion::from_rotation_matrix(
                &nalgebra::Rotation3::from_matrix_unchecked(pose.rotation),
            ),
        );
        Some(tool_wrench_from_sensor(
            ft,
            self.tare.as_ref(),
            &t_base_tool,
            &t_tool_sensor,
        ))
    }
}

impl<C> Commander<C> for ScenarioCommander<'_> {
    fn command(&mut self, t_s: f64, cmd: &mut Command) -> bool {
        if t_s >= self.end_s {
            return false;
        }
        let vm = *self.vm_rx.borrow();
        let t_wb = base_pose_from_link(&vm, &self.t_body_base, &self.origin);
        match self.tracker.update(&self.sys.scenario, t_s, &t_wb) {
            Ok(target) => self.target = target,
            Err(e) => {
                self.error = Some(e);
                return false;
            }
        }
        let n = self.tracker.model().dof();
        self.phase = self.target.phase;
        cmd.setpoint = Setpoint {
            tool: self.target.tool,
            force: self.target.force,
            ..Setpoint::hold(JointVec::from_array(&self.target.q_rad, n))
        };
        cmd.sensor_wrench = self.sensor_wrench;
        cmd.jaw = self
            .target
            .jaw_m
            .map(JointCommand::Position)
            .unwrap_or(JointCommand::None);
        cmd.vehicle = vm;
        true
    }

    fn observe(&mut self, t_s: f64, report: &CycleReport<'_>) {
        self.cycles = report.stats.cycles;
        self.sensor_wrench = self.sensor_at_tool(report.q, report.force_torque);
        let estimate = normal_force_estimate(
            report.output.force_estimate_n.as_ref(),
            self.target.force.as_ref(),
        );
        {
            let mut note = match self.sys.note.lock() {
                Ok(g) => g,
                Err(p) => p.into_inner(),
            };
            *note = ControllerNote {
                q_target_rad: self.target.q_rad,
                tool_target_m: self.target.tool_m.map(Into::into),
                force_estimate_n: estimate,
                force_source: report.output.force_source,
                cycle_period_s: (report.period_s > 0.0).then_some(report.period_s),
            };
        }
        if self.progress_every_s > 0.0 && t_s >= self.next_progress {
            self.next_progress += self.progress_every_s;
            let wall = self.started.elapsed().as_secs_f64();
            println!(
                "t = {t_s:6.1} s / {:.1} s  phase {:<10}  cycle {:5.1} Hz  real-time factor {:.2}",
                self.end_s,
                self.sys.scenario.phase[self.phase].name,
                self.cycles as f64 / wall.max(1e-9),
                self.sys.clock.real_time_factor(),
            );
        }
    }
}

/// The estimate as the report scores it against the true normal force: the push along the
/// force set-point's direction (the estimate is the force ON the tool, so its opposite), or its
/// magnitude without a set-point.
pub fn normal_force_estimate(
    estimate_on_tool: Option<&Vector3<f64>>,
    force: Option<&mavarm::control::ForceSetpoint>,
) -> Option<f64> {
    let e = estimate_on_tool?;
    let v = match force {
        Some(f) => -e.dot(&f.direction),
        None => e.norm(),
    };
    v.is_finite().then_some(v)
}

/// The wrist sensor's frame in the tool frame, if the scenario fits the sensor.
fn sensor_in_tool(scn: &Scenario) -> Option<Isometry3<f64>> {
    scn.sensors.force_torque_spec().map(|s| s.t_tool_sensor)
}

/// Run mavarm's runtime cycle with the chosen law against the system until `end_s`
/// (simulated time). Returns the stats and the report's description of the law.
async fn run_controller(
    sys: &SimSystem,
    end_s: f64,
    mavlink_address: &str,
    opts: &DemoOptions,
) -> Result<(CycleStats, String), DemoError> {
    let scn = &sys.scenario;
    let arm: &ArmFile = &sys.arm_file;
    let mut bus_cfg = if opts.udp {
        sys.bus_config_udp().ok_or_else(|| {
            DemoError::Other("--transport udp: only a BPL arm answers over UDP".into())
        })?
    } else {
        sys.bus_config()
    };
    if opts.reverse_bus {
        bus_cfg.joints.reverse();
    }
    let map = JointMap::resolve(arm, &bus_cfg, std::path::Path::new(&arm.name))
        .map_err(|e| DemoError::Other(format!("the controller's bus config: {e}")))?;
    let mut bus = Driver::open(&bus_cfg).await?;
    let infos = bus.identify().await?;
    println!(
        "controller: {} devices on {} ({:?}): {}",
        infos.len(),
        bus_cfg.endpoint(),
        bus_cfg.protocol,
        infos
            .iter()
            .map(|d| format!("{}={}", d.joint, d.device_id))
            .collect::<Vec<_>>()
            .join(" ")
    );
    bus.set_mode(ArmMode::Enabled).await?;

    let (vm_tx, vm_rx) = watch::channel(VehicleMotion::default());
    let (stop_tx, stop_rx) = watch::channel(false);
    let link = VehicleLink::connect(mavlink_address, LinkIdentity::default()).await?;
    let link_task = tokio::spawn(link.run(vm_tx, stop_rx));
    // Do not act before the vehicle's attitude and position are known: world-frame targets
    // and the gravity direction come from them.
    let mut vm_wait = vm_rx.clone();
    let ready = tokio::time::timeout(
        Duration::from_secs(10),
        vm_wait.wait_for(|m| m.attitude_stamp.is_some() && m.position_ned.is_some()),
    )
    .await
    .is_ok_and(|r| r.is_ok());
    if !ready {
        return Err(DemoError::Other(format!(
            "no ATTITUDE and LOCAL_POSITION_NED from the autopilot on {mavlink_address} within 10 s"
        )));
    }

    let model = Model::new(&sys.setup.nominal)?;
    let limits = map.model_limits();
    let n = map.dof();
    let tracker = PhaseTracker::new(scn, model, limits[..n].to_vec())?;
    let t_body_base = to_model::mount_pose(arm);
    let origin = sys.base.world_origin_ned();

    // The configured rate, unless the bus cannot carry it.
    let mut period = Duration::from_secs_f64(1.0 / scn.controller_rate_hz.max(1.0));
    let probe = mavarm::runtime::probe_bus_period(&mut bus, map.bus_len()).await?;
    let bus_period = probe.mul_f64(1.15);
    if bus_period > period {
        println!(
            "controller: the bus carries a cycle every {:.1} ms: running at {:.1} Hz instead of {:.0} Hz",
            probe.as_secs_f64() * 1e3,
            1.0 / bus_period.as_secs_f64(),
            scn.controller_rate_hz
        );
        period = bus_period;
    }
    let q_ref = &scn.initial.joint_positions_rad;
    let law = make_controller(
        opts.controller,
        &ControllerSpec {
            params: &sys.setup.nominal,
            model: tracker.model(),
            q_ref,
            limits: &limits[..n],
            period_s: period.as_secs_f64(),
            force_source: opts.force_source,
        },
    )?;
    let description = law.description.clone();
    let t_tool_sensor = sensor_in_tool(scn);
    let mut supervisor = SupervisorConfig::default();
    // over UDP the driver asks the sensor in every cycle's datagram
    let streamed_ft = opts.udp && bus_cfg.force_torque;
    if opts.force_source == ForceSource::Sensor && t_tool_sensor.is_some() && !streamed_ft {
        // the driver reads the sensor with the devices' health: poll it every cycle
        supervisor.health_poll_s = period.as_secs_f64();
        println!("controller: the F/T sensor is polled every cycle (with the devices' health)");
    }
    let sensor_max_age_s = 3.0 * supervisor.health_poll_s.max(period.as_secs_f64()) + 0.05;
    let mut cycle = Cycle::new(
        map,
        law.law,
        CycleConfig {
            safe_mode: bus_cfg.safe_mode,
            supervisor,
            t_body_base,
        },
    );
    let q0 = JointVec::from_slice(&q_ref[..n.min(q_ref.len())]).unwrap_or(JointVec::zeros(n));
    let started = Instant::now();
    let mut commander = ScenarioCommander {
        sys,
        target: crate::targets::Target::hold(*q0.as_array()),
        ws: tracker.model().workspace(),
        t_tool_sensor,
        tare_enabled: opts.tare,
        tare: None,
        sensor_wrench: None,
        sensor_max_age_s,
        tracker,
        vm_rx: vm_rx.clone(),
        t_body_base,
        origin,
        end_s,
        phase: 0,
        error: None,
        progress_every_s: opts.progress_every_s,
        next_progress: opts.progress_every_s,
        started,
        cycles: 0,
    };
    let cycle_stats = mavarm::runtime::run(
        &mut cycle,
        &mut bus,
        &*sys.clock,
        period.as_secs_f64(),
        &mut commander,
    )
    .await;
    if let Some(e) = commander.error.take() {
        return Err(e.into());
    }
    let stats = CycleStats {
        cycle: cycle_stats,
        rate_hz: cycle_stats.cycles as f64 / started.elapsed().as_secs_f64().max(1e-9),
        reconnects: bus.stats().reconnects,
        attitude_messages: vm_rx.borrow().attitude_count,
    };
    let _ = stop_tx.send(true);
    let _ = tokio::time::timeout(Duration::from_secs(2), link_task).await;
    Ok((stats, description))
}

/// The whole demo: system, controller, report. Returns the report.
pub async fn run(
    scenario: Scenario,
    arm_file: ArmFile,
    opts: &DemoOptions,
) -> Result<report::Report, DemoError> {
    let hub = HubConfig {
        udp_listen: Some(([127, 0, 0, 1], 0).into()),
        tcp_listen: Some(([127, 0, 0, 1], 0).into()),
        ..HubConfig::default()
    };
    let end = opts
        .seconds
        .unwrap_or_else(|| scenario.total_duration_s())
        .min(scenario.total_duration_s());
    let baud = default_baud(scenario.protocol);
    let is_bpl = scenario.protocol == crate::scenario::Protocol::Bpl;
    let sys = SimSystem::start(
        scenario,
        arm_file,
        SystemOptions {
            link: opts.link.clone(),
            hub,
            baud,
            start_holding: true,
            // the Ethernet port, on any free loopback port
            bpl_udp: (opts.udp && is_bpl).then(|| std::net::SocketAddr::from(([127, 0, 0, 1], 0))),
        },
    )
    .await?;
    let tcp = sys
        .hub
        .tcp_local_addr()
        .ok_or_else(|| DemoError::Other("the hub has no TCP server".into()))?;
    println!(
        "sim: {} on {} ({} arm, {:?}), vehicle on MAVLink tcp {tcp}, {:.0} s scenario {:?}",
        sys.arm_file.description,
        sys.link.display(),
        sys.arm_file.name,
        sys.scenario.protocol,
        end,
        sys.scenario.name,
    );
    println!(
        "controller: {} (force estimate asked for: {})",
        opts.controller,
        opts.force_source.as_str()
    );
    let stats = run_controller(&sys, end, &format!("tcpout:{tcp}"), opts).await;
    let (sim_s, wall_s, rtf) = (
        sys.now_s(),
        sys.clock.wall_s(),
        sys.clock.real_time_factor(),
    );
    let scn = sys.scenario.clone();
    let arm_name = sys.arm_file.name.clone();
    let samples = sys.stop();
    let (stats, description) = stats?;
    println!(
        "controller: {} cycles at {:.1} Hz, {} with stale joints, {} bus errors, {} deadline misses, {} ATTITUDE messages",
        stats.cycle.cycles, stats.rate_hz, stats.cycle.stale_cycles, stats.cycle.bus_errors, stats.cycle.deadline_misses, stats.attitude_messages
    );
    println!(
        "sim: {:.1} s simulated in {:.1} s (real-time factor {:.2})",
        sim_s, wall_s, rtf
    );
    println!(
        "controller: {} faults answered with the safe mode, {} cycles in it, {} reconnects of the serial port",
        stats.cycle.faults, stats.cycle.safe_cycles, stats.reconnects
    );
    let meta = RunMeta {
        controller: description,
        arm: arm_name,
        scenario: scn.name.clone(),
        seed: scn.seed,
        cycle_rate_hz: stats.rate_hz,
        deadline_misses: stats.cycle.deadline_misses,
        link: Some(report::LinkSummary {
            stale_cycles: stats.cycle.stale_cycles,
            bus_errors: stats.cycle.bus_errors,
            faults: stats.cycle.faults,
            safe_cycles: stats.cycle.safe_cycles,
            reconnects: stats.reconnects,
            attitude_messages: stats.attitude_messages,
            real_time_factor: rtf,
        }),
    };
    let phases: Vec<_> = scn
        .phase_infos()
        .into_iter()
        .filter(|p| p.start_s < end)
        .collect();
    let rep = report::compute(&meta, &phases, &samples);
    println!("{}", report::summary_table(&rep));
    if let Some(dir) = &opts.report_dir {
        report::write(dir, &rep, &phases, &samples)?;
        println!("report: {}", dir.join("report.json").display());
    }
    Ok(rep)
}

/// 115200 for the Reach arms' serial link; 1 Mbaud for a Dynamixel bus.
fn default_baud(protocol: crate::scenario::Protocol) -> u32 {
    match protocol {
        crate::scenario::Protocol::Bpl => 115_200,
        crate::scenario::Protocol::Dxl => 1_000_000,
    }
}

/// A fresh link path for this process.
pub fn temp_link(tag: &str) -> PathBuf {
    Path::new("/tmp")
        .join(format!("mavarm-sitl-{}", std::process::id()))
        .join(tag)
}

/// The sim-only runner ([`crate::scenario::run_offline`]) with a report: the same scenario,
/// plant and law as the demo, in-process, faster than real time.
pub fn run_offline_report(
    scenario: &Scenario,
    arm_file: &ArmFile,
    opts: &DemoOptions,
) -> Result<report::Report, DemoError> {
    let mut scn = scenario.clone();
    if let Some(s) = opts.seconds {
        if !(s.is_finite() && s > 0.0) {
            return Err(DemoError::Other(format!("--seconds {s}: must be > 0")));
        }
        scn.duration_s = Some(s.min(scenario.total_duration_s()));
    }
    let setup = crate::scenario::SimSetup::from_arm(arm_file, scn.water_density_kg_m3)?;
    let mut base = scn.vehicle_base(to_model::mount_pose(arm_file))?;
    println!(
        "offline: {} ({} arm), {:.0} s, controller {} (force estimate asked for: {})",
        scn.name,
        arm_file.name,
        scn.total_duration_s(),
        opts.controller,
        opts.force_source.as_str()
    );
    let out = crate::scenario::run_offline(
        &scn,
        &setup,
        &mut base,
        &crate::scenario::OfflineOptions {
            controller: opts.controller,
            force_source: opts.force_source,
            tare: opts.tare,
        },
    )?;
    let meta = RunMeta {
        controller: out.controller.clone(),
        arm: arm_file.name.clone(),
        scenario: scn.name.clone(),
        seed: scn.seed,
        cycle_rate_hz: out.controller_rate_hz,
        deadline_misses: 0,
        link: None,
    };
    // only the phases the run reached
    let end = scn.total_duration_s();
    let phases: Vec<_> = out
        .phases
        .iter()
        .filter(|p| p.start_s < end)
        .cloned()
        .collect();
    let rep = report::compute(&meta, &phases, &out.samples);
    println!("{}", report::summary_table(&rep));
    if let Some(dir) = &opts.report_dir {
        report::write(dir, &rep, &phases, &out.samples)?;
        println!("report: {}", dir.join("report.json").display());
        if let Some(first) = out.smc_trace.first() {
            let path = dir.join("smc_status.csv");
            let mut csv = crate::scenario::SmcTraceRow::csv_header(first.n);
            csv.push('\n');
            for row in &out.smc_trace {
                csv.push_str(&row.csv_line());
                csv.push('\n');
            }
            std::fs::write(&path, csv).map_err(|source| DemoError::Io {
                path: path.display().to_string(),
                source,
            })?;
            println!(
                "report: {} (the sliding-mode law, per cycle)",
                path.display()
            );
        }
    }
    Ok(rep)
}

/// `compare.json`: every law's report on one scenario and seed.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Comparison {
    pub scenario: String,
    pub arm: String,
    pub seed: u64,
    pub runs: Vec<report::Report>,
}

/// `--compare`: every available law on the same scenario and seed, one after the other (each
/// report in `<report>/<law>/`), one table side by side, and `<report>/compare.json`.
/// `offline`: through the sim-only runner instead of the real-time system.
pub async fn compare(
    scenario: Scenario,
    arm_file: ArmFile,
    opts: &DemoOptions,
    offline: bool,
) -> Result<Comparison, DemoError> {
    let mut runs = Vec::new();
    for kind in ControllerKind::available() {
        let mut o = opts.clone();
        o.controller = kind;
        o.report_dir = opts.report_dir.as_ref().map(|d| d.join(kind.as_str()));
        let file = opts
            .link
            .file_name()
            .map_or("arm".into(), |f| f.to_string_lossy().into_owned());
        o.link = opts.link.with_file_name(format!("{file}-{kind}"));
        println!("compare: {kind}");
        let rep = if offline {
            run_offline_report(&scenario, &arm_file, &o)?
        } else {
            run(scenario.clone(), arm_file.clone(), &o).await?
        };
        runs.push(rep);
    }
    let cmp = Comparison {
        scenario: scenario.name.clone(),
        arm: arm_file.name.clone(),
        seed: scenario.seed,
        runs,
    };
    println!("{}", report::compare_table(&cmp.runs));
    if let Some(dir) = &opts.report_dir {
        std::fs::create_dir_all(dir).map_err(|source| DemoError::Io {
            path: dir.display().to_string(),
            source,
        })?;
        let path = dir.join("compare.json");
        let json = serde_json::to_string_pretty(&cmp)
            .map_err(|e| DemoError::Report(report::ReportError::Json(e)))?;
        std::fs::write(&path, json + "\n").map_err(|source| DemoError::Io {
            path: path.display().to_string(),
            source,
        })?;
        println!("compare: {}", path.display());
    }
    Ok(cmp)
}
