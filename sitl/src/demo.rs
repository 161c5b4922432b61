//! `mavarm-sitl demo`: the simulated vehicle + arm and mavarm's runtime, the one `mavarm run`
//! is ([`mavarm::runtime::program::run_program`], in this process, on the plant's clock), for a
//! whole scenario, then the report.
//!
//! The runtime reaches the world only as it reaches a real one: the arm through its protocol
//! (the library's driver on the pty or over UDP) and the vehicle and the operator through
//! MAVLink (its component on the hub). The scenario is played by a ground station on the hub
//! ([`crate::gcs`]): commands with their acknowledgements and streamed setpoints. The
//! simulator keeps the truth for the report. `--compare` ([`compare`]) runs every available
//! law on the same scenario and seed.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use std::sync::Arc;

use tokio::sync::watch;

use mavarm::config::{
    to_model, ArmFile, Config, ForceSourceChoice, JointMap, MavlinkConfig, ModelConfig,
    RuntimeConfig, SupervisorConfig, WaterConfig,
};
use mavarm::control::{Actuation, ForceSource, RobustLaw};
use mavarm::model::Model;
use mavarm::runtime::program::{run_program, RunOptions};
use mavarm::runtime::Clock;

pub use crate::error::DemoError;
use crate::gcs::GcsConfig;
use crate::hub::HubConfig;
use crate::law::{law_description, smc_params};
use crate::report::{self, RunMeta};
use crate::scenario::Scenario;
use crate::system::{SimSystem, SystemOptions};
use crate::targets::PhaseTracker;

/// The laws, as the library names them (`DemoOptions::controller`, `--compare`'s order).
pub use mavarm::control::factory::ControllerKind;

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
    /// smc's robust term (the SMC_ROBUST parameter, set by the ground station).
    pub robust: RobustLaw,
    /// smc's actuation (the SMC_ACTUATION parameter, set by the ground station).
    pub actuation: Actuation,
    /// More parameters the ground station sets before selecting the law (`--param`).
    pub params: Vec<(&'static str, f32)>,
    /// A joint calibration the controller applies over the arm file (`--calibrate`,
    /// `--calibration`); the simulated arm is the same either way.
    pub calibration: Option<mavarm::config::CalibrationFile>,
    /// What the controller is told of the vehicle's motion (the sim-only runner only).
    pub compensation: crate::scenario::VehicleCompensation,
    /// The joints' readings this many cycles late (the sim-only runner only).
    pub read_latency_cycles: usize,
    /// With a latency of one cycle: the readings taken this long after the previous cycle's
    /// command, s (the sim-only runner only).
    pub read_after_command_s: f64,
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
            controller: ControllerKind::default(),
            force_source: ForceSource::Observer,
            tare: true,
            udp: false,
            robust: RobustLaw::BoundaryLayer,
            actuation: Actuation::Torque,
            params: Vec::new(),
            calibration: None,
            compensation: crate::scenario::VehicleCompensation::Full,
            read_latency_cycles: 0,
            read_after_command_s: 0.0,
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

/// The configuration `mavarm run` would read for this simulated system: the scenario's arm,
/// its bus (the pty, or the Ethernet port over UDP), the hub's TCP server as the MAVLink
/// connection, the scenario's rate, and the flight recorder next to the report.
fn runtime_config(
    sys: &SimSystem,
    mavlink_address: &str,
    opts: &DemoOptions,
) -> Result<Config, DemoError> {
    let scn = &sys.scenario;
    let mut bus = if opts.udp {
        sys.bus_config_udp().ok_or_else(|| {
            DemoError::Other("--transport udp: only a BPL arm answers over UDP".into())
        })?
    } else {
        sys.bus_config()
    };
    if opts.reverse_bus {
        bus.joints.reverse();
    }
    let force_source = match opts.force_source {
        ForceSource::Sensor if !(opts.udp && bus.force_torque) => {
            return Err(DemoError::Other(
                "--force-source sensor: the runtime reads the wrist sensor with every cycle \
                 over UDP only (--transport udp)"
                    .into(),
            ))
        }
        ForceSource::Sensor => ForceSourceChoice::Sensor,
        ForceSource::Observer => ForceSourceChoice::Observer,
        ForceSource::Residual => ForceSourceChoice::Residual,
    };
    bus.force_torque &= force_source == ForceSourceChoice::Sensor;
    let arm_path = PathBuf::from(format!("<the scenario's {} arm>", sys.arm_file.name));
    let arm = match &opts.calibration {
        Some(c) => sys
            .arm_file
            .calibrated(c)
            .map_err(|e| DemoError::Other(format!("the calibration: {e}")))?,
        None => sys.arm_file.clone(),
    };
    let joint_map = JointMap::resolve(&arm, &bus, &arm_path)
        .map_err(|e| DemoError::Other(format!("the controller's bus config: {e}")))?;
    Ok(Config {
        file: PathBuf::from("<mavarm-sitl demo>"),
        water: WaterConfig {
            density_kg_m3: scn.water_density_kg_m3,
        },
        model: ModelConfig::default(),
        supervisor: SupervisorConfig::default(),
        mavlink: MavlinkConfig {
            connections: vec![mavarm::config::Connection::from(mavlink_address)],
            ..MavlinkConfig::default()
        },
        // the demo's controller serves no page
        web: Default::default(),
        runtime: RuntimeConfig {
            period_s: Some(1.0 / scn.controller_rate_hz.max(1.0)),
            log_dir: opts.report_dir.clone(),
            force_source,
            // the simulator shares this process: no real-time priority over its plant, no
            // locking of its memory
            realtime_priority: 0,
            lock_memory: false,
            ..RuntimeConfig::default()
        },
        bus,
        arm_file: arm_path,
        calibration_file: opts
            .calibration
            .as_ref()
            .map(|_| PathBuf::from("<mavarm-sitl demo --calibrate>")),
        arm,
        joint_map,
        vehicle_file: None,
        vehicle: None,
    })
}

/// Run mavarm's runtime (the library's `mavarm run`, in this process, on the plant's clock)
/// against the system until `end_s` (simulated time), the scenario played by a ground
/// station over MAVLink. Returns the stats and the report's description of the law.
async fn run_controller(
    sys: &SimSystem,
    end_s: f64,
    mavlink_address: &str,
    opts: &DemoOptions,
) -> Result<(CycleStats, String), DemoError> {
    let scn = &sys.scenario;
    let cfg = runtime_config(sys, mavlink_address, opts)?;
    let model = Model::new(&sys.setup.nominal)?;
    let limits = cfg.joint_map.model_limits();
    let n = cfg.joint_map.dof();
    let tracker = PhaseTracker::new(scn, model, limits[..n].to_vec())?;
    println!(
        "controller: mavarm's runtime (as `mavarm run`), component {}/{} on {}, arm on {}",
        cfg.mavlink.system_id,
        cfg.mavlink.component_id,
        mavlink_address,
        cfg.bus.endpoint()
    );
    let description = law_description(
        opts.controller,
        opts.force_source,
        opts.robust,
        opts.actuation,
    );
    let gcs_cfg = GcsConfig {
        manipulator: (cfg.mavlink.system_id, cfg.mavlink.component_id),
        controller: opts.controller,
        tare: opts.tare && opts.force_source == ForceSource::Sensor,
        progress_every_s: opts.progress_every_s,
        // the robust term and the actuation are parameters of the law: set before the law is
        // selected
        params: [
            smc_params(opts.controller, opts.robust, opts.actuation),
            opts.params.clone(),
        ]
        .concat(),
        ..GcsConfig::default()
    };
    let (stop_tx, stop_rx) = watch::channel(false);
    let run_opts = RunOptions {
        hold_on_start: false,
        clock: Some(sys.clock.clone() as Arc<dyn Clock>),
    };
    let started = Instant::now();
    let mut runtime = tokio::spawn(async move { run_program(&cfg, run_opts, stop_rx).await });
    let played = tokio::select! {
        r = crate::gcs::play(sys, end_s, &gcs_cfg, tracker) => r,
        r = &mut runtime => {
            let why = match r {
                Ok(Ok(_)) => "stopped".to_owned(),
                Ok(Err(e)) => e.to_string(),
                Err(e) => e.to_string(),
            };
            return Err(DemoError::Other(format!("mavarm's runtime: {why}")));
        }
    };
    let _ = stop_tx.send(true);
    let summary = tokio::time::timeout(Duration::from_secs(10), runtime)
        .await
        .map_err(|_| DemoError::Other("mavarm's runtime did not stop within 10 s".into()))?
        .map_err(|e| DemoError::Other(format!("mavarm's runtime: {e}")))?
        .map_err(|e| DemoError::Other(format!("mavarm's runtime: {e}")))?;
    let played = played?;
    println!(
        "gcs: {} setpoints and {} commands sent, {} refused{}, {} texts received",
        played.setpoints_sent,
        played.commands_sent,
        played.refused.len(),
        if played.refused.is_empty() {
            String::new()
        } else {
            format!(" ({})", played.refused.join("; "))
        },
        played.texts.len()
    );
    let stats = CycleStats {
        cycle: summary.stats,
        // the paced rate: every deadline from the first cycle to the last either ran a cycle
        // or was skipped (the wall time since `started` would count the start-up too)
        rate_hz: paced_rate_hz(
            summary.period_s,
            summary.stats.cycles,
            summary.stats.deadline_misses,
        )
        .unwrap_or_else(|| summary.stats.cycles as f64 / started.elapsed().as_secs_f64().max(1e-9)),
        reconnects: summary.reconnects,
        attitude_messages: summary.attitude_messages,
    };
    Ok((stats, description))
}

/// The rate a cycle paced at `period_s` ran at: `cycles` over the deadlines they and the
/// `misses` took. None without a period or a cycle.
pub fn paced_rate_hz(period_s: f64, cycles: u64, misses: u64) -> Option<f64> {
    (period_s.is_finite() && period_s > 0.0 && cycles > 0)
        .then(|| cycles as f64 / ((cycles + misses) as f64 * period_s))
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
    let o = stats.cycle.overruns;
    println!(
        "controller: {} cycles at {:.1} Hz, {} with stale joints ({} of them controlled on a late joint's previous sample), {} bus errors, {} deadline misses ({} overruns: {} in the bus, {} woken late, {} other), {} ATTITUDE messages",
        stats.cycle.cycles, stats.rate_hz, stats.cycle.stale_cycles, stats.cycle.held_cycles, stats.cycle.bus_errors, stats.cycle.deadline_misses,
        o.bus + o.late_wake + o.other, o.bus, o.late_wake, o.other, stats.attitude_messages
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
            held_cycles: stats.cycle.held_cycles,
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
/// plant, law and runtime cycle as the demo, in-process on a simulated clock, faster than real
/// time (without the MAVLink command path).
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
    let mut setup = crate::scenario::SimSetup::from_arm(arm_file, scn.water_density_kg_m3)?;
    if let Some(c) = &opts.calibration {
        setup = setup.calibrated(arm_file, c, scn.water_density_kg_m3)?;
    }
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
            robust: opts.robust,
            actuation: opts.actuation,
            params: opts.params.clone(),
            compensation: opts.compensation,
            read_latency_cycles: opts.read_latency_cycles,
            read_after_command_s: opts.read_after_command_s,
        },
    )?;
    let st = &out.cycle;
    let l = &st.limiter;
    println!(
        "offline: {} cycles, {} controlled, {} faults ({} cycles in the safe mode), {} commands clamped; limiter: {} contact-force, {} tool-speed, {} velocity, {} position, {} effort, {} non-finite",
        st.cycles, st.controlled_cycles, st.faults, st.safe_cycles, st.clamped_commands,
        l.contact_force, l.tool_speed, l.velocity, l.position, l.effort, l.non_finite
    );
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
    let mut rep = report::compute(&meta, &phases, &out.samples);
    if !(out.grasp_events.is_empty() && out.object_events.is_empty()) {
        rep.grasp = Some(report::GraspReport {
            detected: out.grasp_events.clone(),
            truth: out.object_events.clone(),
        });
    }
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

/// The calibration a user would make of the scenario's arm before sensorless force work
/// ([`crate::scenario::run_calibration`]: the library's sweep and identification through the
/// runtime's cycle, in calm water, on the seed's true arm, sim-only), printed joint by joint and
/// written to `<report>/calibration.toml`.
pub fn calibrate_offline(
    scenario: &Scenario,
    arm_file: &ArmFile,
    report_dir: Option<&Path>,
) -> Result<mavarm::config::CalibrationFile, DemoError> {
    let seconds = mavarm::identify::ExcitationConfig::default().duration_s;
    calibrate_offline_for(scenario, arm_file, report_dir, seconds)
}

/// [`calibrate_offline`] with a sweep of `seconds` (`mavarm calibrate --seconds`).
pub fn calibrate_offline_for(
    scenario: &Scenario,
    arm_file: &ArmFile,
    report_dir: Option<&Path>,
    seconds: f64,
) -> Result<mavarm::config::CalibrationFile, DemoError> {
    use mavarm::identify::{ExcitationConfig, IdentifierConfig};
    let setup = crate::scenario::SimSetup::from_arm(arm_file, scenario.water_density_kg_m3)?;
    if !(seconds.is_finite() && seconds > 0.0) {
        return Err(DemoError::Other(format!(
            "--calibrate-seconds must be > 0, got {seconds}"
        )));
    }
    let exc = ExcitationConfig {
        duration_s: seconds,
        ..ExcitationConfig::default()
    };
    println!(
        "calibration: {} s sweep of the {} arm about the scenario's initial pose, calm water",
        exc.duration_s, arm_file.name
    );
    let run = crate::scenario::run_calibration(
        scenario,
        &setup,
        to_model::mount_pose(arm_file),
        &exc,
        IdentifierConfig::default(),
    )?;
    let names = setup.joint_names();
    // The simulator knows the arm it drew for this seed: its values beside the fit, so a reader
    // sees how close the identification came (a real arm has no such column).
    let (true_params, true_acts) =
        scenario
            .mismatch
            .apply(&setup.nominal, &setup.actuators, scenario.seed);
    println!(
        "calibration: joint  stroke_rad  windows  Kt_scale (std) [true]  coulomb_nm [true]  viscous_nms [true]  link_mass [true]  link_volume [true]  rms_before_nm  rms_after_nm"
    );
    for (i, ((name, f), a)) in names
        .iter()
        .zip(&run.fit)
        .zip(&run.amplitude_rad)
        .enumerate()
    {
        let kt_true =
            true_acts[i].torque_per_amp_nm_per_a / setup.actuators[i].torque_per_amp_nm_per_a;
        let tj = &true_params.joints[i];
        // the link's mass and volume over the arm file's (its pieces summed, as the fit sees them)
        let ratio = |what: fn(&mavarm::model::BodySpec) -> f64| {
            let sum = |j: &mavarm::model::JointSpec| j.bodies.iter().map(what).sum::<f64>();
            let nominal = sum(&setup.nominal.joints[i]);
            if nominal > 0.0 {
                sum(tj) / nominal
            } else {
                1.0
            }
        };
        let (m_true, v_true) = (ratio(|b| b.mass_kg), ratio(|b| b.volume_m3));
        println!(
            "calibration: {name:>5}  {a:>10.3}  {:>7}  {:>6.3} ({:.3}) [{kt_true:.3}]  {:>10.2} [{:5.2}]  {:>11.2} [{:5.2}]  {:>9.3} [{m_true:.3}]  {:>11.3} [{v_true:.3}]  {:>13.2}  {:>12.2}{}",
            f.windows,
            f.torque_scale,
            f.std[0],
            f.coulomb_nm,
            tj.friction_coulomb,
            f.viscous_nm_s_per_rad,
            tj.friction_viscous,
            f.mass_scale,
            f.volume_scale,
            f.rms_before_nm,
            f.rms_after_nm,
            f.reason.map_or(String::new(), |r| format!("  (kept: {r})"))
        );
    }
    let cal = mavarm::config::CalibrationFile::from_fit(
        &arm_file.name,
        &names,
        &run.fit,
        &format!(
            "mavarm-sitl demo --calibrate: scenario {}, seed {}, {} s sweep",
            scenario.name, scenario.seed, exc.duration_s
        ),
    );
    if let Some(dir) = report_dir {
        std::fs::create_dir_all(dir).map_err(|source| DemoError::Io {
            path: dir.display().to_string(),
            source,
        })?;
        let path = dir.join("calibration.toml");
        let text = cal
            .to_toml()
            .map_err(|e| DemoError::Other(format!("calibration.toml: {e}")))?;
        std::fs::write(&path, text).map_err(|source| DemoError::Io {
            path: path.display().to_string(),
            source,
        })?;
        println!("calibration: {}", path.display());
    }
    Ok(cal)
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
    for kind in ControllerKind::ALL {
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

#[cfg(test)]
mod rate_tests {
    use super::paced_rate_hz;

    #[test]
    fn the_paced_rate_counts_skipped_deadlines() {
        assert_eq!(paced_rate_hz(0.005, 1000, 0), Some(200.0));
        let r = paced_rate_hz(0.005, 900, 100).unwrap();
        assert!((r - 180.0).abs() < 1e-9, "{r}");
        assert_eq!(paced_rate_hz(0.0, 10, 0), None);
        assert_eq!(paced_rate_hz(0.005, 0, 3), None);
    }
}
