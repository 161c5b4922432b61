//! `mavarm-sitl demo`: the simulated vehicle + arm and a controller that reaches them only
//! through the arm's serial protocol (the library's driver on the pty) and MAVLink (the
//! library's vehicle link through the hub), for a whole scenario, then the report.
//!
//! The controller is the library's: mavarm's runtime cycle ([`mavarm::runtime::run`]) with its
//! supervisor, driving the library's joint hold ([`mavarm::control::JointPd`]) through the
//! library's driver. The simulator only plays the world and, as a ground station would, tells
//! the controller each phase's targets (tool targets by the library's IK). Until the seed's
//! control law lands, the hold is what runs; the output and the report's `controller` say so.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Translation3, Vector3};
use tokio::sync::watch;

use mavarm::arm::{ArmBus, Driver};
use mavarm::config::{to_model, ArmFile, JointMap, SupervisorConfig};
use mavarm::control::{JointPd, JointPdGains, Setpoint};
use mavarm::joints::{ArmMode, JointCommand, JointVec};
use mavarm::link::vehicle::{LinkIdentity, VehicleLink, VehicleMotion};
use mavarm::model::Model;
use mavarm::runtime::{Command, Commander, Cycle, CycleConfig, CycleReport};

use crate::hub::HubConfig;
use crate::report::{self, RunMeta};
use crate::scenario::Scenario;
use crate::system::{ControllerNote, SimSystem, SystemOptions};
use crate::targets::PhaseTracker;

/// What the report calls the controller that ran.
pub const HOLD_CONTROLLER: &str =
    "jointpd (mavarm's joint-space hold, a placeholder until the seed's control law lands)";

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
}

impl Commander for ScenarioCommander<'_> {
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
        cmd.setpoint = Setpoint::hold(JointVec::from_array(&self.target.q_rad, n));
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
        {
            let mut note = match self.sys.note.lock() {
                Ok(g) => g,
                Err(p) => p.into_inner(),
            };
            *note = ControllerNote {
                q_target_rad: self.target.q_rad,
                tool_target_m: self.target.tool_m.map(Into::into),
                force_estimate_n: None,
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

/// Run mavarm's runtime cycle with the joint hold against the system until `end_s`
/// (simulated time).
async fn run_controller(
    sys: &SimSystem,
    end_s: f64,
    mavlink_address: &str,
    opts: &DemoOptions,
) -> Result<CycleStats, DemoError> {
    let scn = &sys.scenario;
    let arm: &ArmFile = &sys.arm_file;
    let mut bus_cfg = sys.bus_config();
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
        bus_cfg.port,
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
    let gains = {
        let mut ws = tracker.model().workspace();
        JointPdGains::for_period(
            tracker.model(),
            &mut ws,
            q_ref,
            &limits[..n],
            period.as_secs_f64(),
        )?
    };
    let hold = JointPd::new(&sys.setup.nominal, gains)?;
    let mut cycle = Cycle::new(
        map,
        hold,
        CycleConfig {
            safe_mode: bus_cfg.safe_mode,
            supervisor: SupervisorConfig::default(),
            t_body_base,
        },
    );
    let q0 = JointVec::from_slice(&q_ref[..n.min(q_ref.len())]).unwrap_or(JointVec::zeros(n));
    let started = Instant::now();
    let mut commander = ScenarioCommander {
        sys,
        target: crate::targets::Target {
            phase: 0,
            q_rad: *q0.as_array(),
            tool_m: None,
            jaw_m: None,
        },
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
    Ok(stats)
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
    let sys = SimSystem::start(
        scenario,
        arm_file,
        SystemOptions {
            link: opts.link.clone(),
            hub,
            baud,
            start_holding: true,
            bpl_udp: None,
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
    println!("controller: {HOLD_CONTROLLER}");
    let stats = run_controller(&sys, end, &format!("tcpout:{tcp}"), opts).await;
    let (sim_s, wall_s, rtf) = (
        sys.now_s(),
        sys.clock.wall_s(),
        sys.clock.real_time_factor(),
    );
    let scn = sys.scenario.clone();
    let arm_name = sys.arm_file.name.clone();
    let samples = sys.stop();
    let stats = stats?;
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
        controller: HOLD_CONTROLLER.into(),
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
