//! `mavarm-sitl`: the simulated vehicle and arm (`serve`), or the whole system with a report
//! (`demo`).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand, ValueEnum};

use mavarm::config::{arm_path, ArmFile};
use mavarm::control::ForceSource;
use mavarm_sitl::demo::{self, ControllerKind, DemoOptions};
use mavarm_sitl::hub::HubConfig;
use mavarm_sitl::scenario::{ArmName, Protocol, Scenario};
use mavarm_sitl::system::{SimSystem, SystemOptions};

#[derive(Parser)]
#[command(
    name = "mavarm-sitl",
    version,
    about = "Simulated underwater arm, water, contact and vehicle for mavarm"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, ValueEnum)]
enum ArmArg {
    Alpha5,
    Bravo7,
}

#[derive(Clone, Copy, ValueEnum)]
enum ProtocolArg {
    Bpl,
    Dxl,
}

#[derive(Clone, Copy, ValueEnum)]
enum ControllerArg {
    Smc,
    Impedance,
    Ctpd,
    Jointpd,
}

impl From<ControllerArg> for ControllerKind {
    fn from(c: ControllerArg) -> Self {
        match c {
            ControllerArg::Smc => ControllerKind::Smc,
            ControllerArg::Impedance => ControllerKind::Impedance,
            ControllerArg::Ctpd => ControllerKind::Ctpd,
            ControllerArg::Jointpd => ControllerKind::JointPd,
        }
    }
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum ActuationArg {
    Torque,
    Velocity,
}

#[derive(Clone, Copy, ValueEnum)]
enum RobustArg {
    BoundaryLayer,
    SuperTwisting,
}

#[derive(Clone, Copy, ValueEnum)]
enum ForceSourceArg {
    Observer,
    Residual,
    Sensor,
}

impl From<ForceSourceArg> for ForceSource {
    fn from(f: ForceSourceArg) -> Self {
        match f {
            ForceSourceArg::Observer => ForceSource::Observer,
            ForceSourceArg::Residual => ForceSource::Residual,
            ForceSourceArg::Sensor => ForceSource::Sensor,
        }
    }
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum CompensationArg {
    Full,
    Kinematic,
    Off,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum TransportArg {
    Serial,
    Udp,
}

#[derive(Subcommand)]
enum Command {
    /// The simulator alone: the arm on a pty, the vehicle behind a MAVLink hub (UDP for ground
    /// stations, TCP for components), in real time until Ctrl-C.
    Serve {
        /// A scenario file, or the name of one in sitl/scenarios (contact, tracking,
        /// station_keeping, faults); from any directory.
        #[arg(long, default_value = "sitl/scenarios/contact.toml")]
        scenario: PathBuf,
        /// Override the scenario's arm.
        #[arg(long)]
        arm: Option<ArmArg>,
        /// Override the scenario's protocol.
        #[arg(long)]
        protocol: Option<ProtocolArg>,
        /// Where the arm's serial device appears (a symlink to the pty).
        #[arg(long, default_value = "/tmp/mavarm-sitl/arm")]
        link: PathBuf,
        #[arg(long, default_value = "0.0.0.0:14550")]
        udp: std::net::SocketAddr,
        #[arg(long, default_value = "127.0.0.1:5777")]
        tcp: std::net::SocketAddr,
        /// Serial speed of the emulated arm.
        #[arg(long, default_value_t = 115_200)]
        baud: u32,
        /// Print the plant's truth every this many seconds (wall clock) on stdout, one line
        /// `truth {json}` (0 = never): what the controller cannot see, for tests and tuning.
        /// The true tool position is `tool_world_m` (world NED) and `tool_base_m` (arm base
        /// frame); `base_position_world_m` is the arm base's. Fields: `t_s` (simulated time), `force_true_n` (normal contact force, N),
        /// `force_on_env_base_n` (the tool's force on the surfaces, arm base frame, N),
        /// `contact` (touching), `q_rad` and `qd_rad_s` (joints, model order, base outwards;
        /// a continuous joint's angle unwrapped), `jaw_m` and `jaw_m_s`, `tool_base_m` and
        /// `tool_v_base_m_s` (the tool point and its velocity relative to the arm base, base
        /// frame), `tool_world_m` (the tool point, world NED), `base_position_world_m` (the arm
        /// base, world NED). The plant's latest state at each tick (it steps every ~1 ms);
        /// 0.02 s (50 lines a second) costs the simulator little.
        #[arg(long, default_value_t = 0.0)]
        truth_every_s: f64,
        /// BPL arms also answer over UDP here (the Ethernet port; config/sitl-udp.toml).
        #[arg(long, default_value = mavarm_sitl::bpl_device::UDP_DEFAULT_ADDR)]
        bpl_udp: std::net::SocketAddr,
    },
    /// The whole system in one process: the simulator, and a controller that reaches it through
    /// the real serial protocol and real MAVLink; runs the scenario and writes a report.
    Demo {
        /// A scenario file, or the name of one in sitl/scenarios; from any directory.
        #[arg(long, default_value = "sitl/scenarios/contact.toml")]
        scenario: PathBuf,
        #[arg(long)]
        arm: Option<ArmArg>,
        #[arg(long)]
        protocol: Option<ProtocolArg>,
        /// Write report.json and SVG plots here.
        #[arg(long)]
        report: Option<PathBuf>,
        /// Run only the first N seconds of the scenario.
        #[arg(long)]
        seconds: Option<f64>,
        /// List the controller's bus joints in reverse order (the joint map puts each back in
        /// its place: the run must be the same).
        #[arg(long)]
        reverse_bus: bool,
        /// The control law (default: smc).
        #[arg(long, value_enum)]
        controller: Option<ControllerArg>,
        /// Where the law's contact-force estimate comes from. Default: the wrist sensor when
        /// the scenario fits one (and the controller gets it every cycle, over UDP), else the
        /// sensorless momentum observer.
        #[arg(long, value_enum)]
        force_source: Option<ForceSourceArg>,
        /// smc's robust term: the boundary layer (default) or super-twisting (the SMC_ROBUST
        /// parameter, which the simulated ground station sets before selecting the law).
        #[arg(long, value_enum, default_value = "boundary-layer")]
        robust: RobustArg,
        /// smc's actuation: joint torques as motor currents (default) or velocity-resolved
        /// joint velocities (the SMC_ACTUATION parameter, which the simulated ground station
        /// sets before selecting the law; with --offline, the law is built with it).
        #[arg(long, value_enum, default_value = "torque")]
        actuation: ActuationArg,
        /// A parameter the simulated ground station sets (PARAM_SET) before selecting the
        /// law, as ID=VALUE (e.g. SMC_LAMBDA=3); repeatable.
        #[arg(long = "param", value_name = "ID=VALUE")]
        params: Vec<String>,
        /// Do not tare the wrist force/torque sensor on its first reading.
        #[arg(long)]
        no_tare: bool,
        /// How the controller reaches a BPL arm: `serial` (the pty) or `udp` (BPL datagrams,
        /// as on a Bravo's Ethernet port). Default: udp for the Bravo 7 on BPL (real
        /// installations control it over Ethernet), serial otherwise (the Alpha 5 has no
        /// Ethernet port).
        #[arg(long, value_enum)]
        transport: Option<TransportArg>,
        /// Run every available law on the same scenario and seed, print one table side by
        /// side and write <report>/compare.json (each law's report in <report>/<law>/).
        #[arg(long, conflicts_with = "controller")]
        compare: bool,
        /// The sim-only runner (in-process, no serial protocol or MAVLink, faster than real
        /// time) instead of the real-time system.
        #[arg(long, conflicts_with = "reverse_bus")]
        offline: bool,
        /// Give the simulated arm exactly the friction of the controller's model (no draw, no
        /// breakaway above the Coulomb level); every other mismatch stays as the scenario and
        /// seed draw it. Compared with a normal run, it tells how much of an error friction
        /// mismatch explains.
        #[arg(long)]
        friction_as_model: bool,
        /// Calibrate first: sweep the scenario's arm (the same seed's arm) in calm water and
        /// identify each joint's torque constant and friction (sim-only, through the runtime's
        /// cycle), write <report>/calibration.toml, then run with the controller using it.
        #[arg(long, conflicts_with = "calibration")]
        calibrate: bool,
        /// How long --calibrate sweeps the arm, s (as `mavarm calibrate --seconds`).
        #[arg(long, default_value_t = 90.0, requires = "calibrate")]
        calibrate_seconds: f64,
        /// Run with the controller using this joint calibration (a calibration.toml, as
        /// `mavarm calibrate` or --calibrate writes it).
        #[arg(long)]
        calibration: Option<PathBuf>,
        /// What the controller is told of the vehicle's motion (with --offline): `full` (as
        /// `mavarm run`), `kinematic` (world targets held, but the base taken at rest: the
        /// model's moving-base terms off), `off` (neither: world targets move with the
        /// vehicle). Side by side on the same seed, it shows what the compensation does.
        #[arg(long, value_enum, default_value = "full", requires = "offline")]
        vehicle_compensation: CompensationArg,
        /// The joints' readings reach the controller this many cycles late (with --offline;
        /// 0 by default: read at the cycle's instant). 1 is what the Bravo's UDP port does:
        /// each cycle reads the replies to the previous cycle's datagram.
        #[arg(long, default_value_t = 0, requires = "offline")]
        read_latency_cycles: usize,
        /// With --read-latency-cycles 1: each cycle's readings are the joints' state this long
        /// (ms) after the previous cycle's command reached them, as the Bravo's UDP port
        /// answers (its reply turnaround, about 2.5 ms); 0 by default: at the previous cycle's
        /// instant, before its command.
        #[arg(long, default_value_t = 0.0, requires = "read_latency_cycles")]
        read_after_command_ms: f64,
    },
}

fn load(
    scenario: &std::path::Path,
    arm: Option<ArmArg>,
    protocol: Option<ProtocolArg>,
) -> Result<(Scenario, ArmFile)> {
    // the scenario's [arm_override.<arm>] tables apply to the chosen arm
    let mut scn = Scenario::load_for_arm(
        &mavarm_sitl::scenario::scenario_path(scenario),
        arm.map(|a| match a {
            ArmArg::Alpha5 => ArmName::Alpha5,
            ArmArg::Bravo7 => ArmName::Bravo7,
        }),
    )?;
    if let Some(p) = protocol {
        scn.protocol = match p {
            ProtocolArg::Bpl => Protocol::Bpl,
            ProtocolArg::Dxl => Protocol::Dxl,
        };
    }
    let arm_file = ArmFile::load(&arm_path(scn.arm.as_str()))?;
    Ok((scn, arm_file))
}

/// How to connect `mavarm run` to this simulator: the shipped configuration that describes the
/// bus and the MAVLink port in use (config/sitl-udp.toml, config/sitl.toml, by absolute path
/// so that the line works from any directory), and the keys to change in a copy when the
/// simulator was started on other ports.
fn controller_hint(
    sys: &SimSystem,
    link: &std::path::Path,
    tcp: std::net::SocketAddr,
    baud: u32,
) -> Vec<String> {
    let config_dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
    let config_dir = config_dir.canonicalize().unwrap_or(config_dir);
    let read = |name: &str| -> Option<(std::path::PathBuf, toml::Value)> {
        let path = config_dir.join(name);
        let value = std::fs::read_to_string(&path).ok()?.parse().ok()?;
        Some((path, value))
    };
    let connection = format!("tcpout:{tcp}");
    let mut buses = Vec::new();
    if let Some(a) = sys.bpl_udp {
        buses.push((
            "sitl-udp.toml",
            "the arm over UDP",
            "address",
            a.to_string(),
        ));
    }
    if sys.scenario.protocol == Protocol::Bpl {
        buses.push((
            "sitl.toml",
            "the serial line",
            "port",
            link.display().to_string(),
        ));
    }
    let mut lines = Vec::new();
    for (name, what, key, want) in buses {
        let Some((path, cfg)) = read(name) else {
            continue;
        };
        let has = cfg
            .get("bus")
            .and_then(|b| b.get(key))
            .and_then(|v| v.as_str());
        let conns = cfg
            .get("mavlink")
            .and_then(|m| m.get("connections"))
            .and_then(|c| c.as_array());
        // mavarm's default connection is BlueOS's, the simulator's default TCP port
        let joins = conns.map_or(connection == "tcpout:127.0.0.1:5777", |c| {
            c.iter().any(|v| v.as_str() == Some(&connection))
        });
        let mut changes = Vec::new();
        if has != Some(want.as_str()) {
            changes.push(format!("[bus] {key} = \"{want}\""));
        }
        if !joins {
            changes.push(format!("[mavlink] connections = [\"{connection}\"]"));
        }
        if changes.is_empty() {
            lines.push(format!("mavarm run --config {} ({what})", path.display()));
        } else {
            lines.push(format!(
                "a copy of {} with {} ({what})",
                path.display(),
                changes.join(", ")
            ));
        }
    }
    if lines.is_empty() {
        // Dynamixel: config/sitl.toml's bus with the servos' protocol
        lines.push(format!(
            "a copy of {} with [bus] protocol = \"dxl\", port = \"{}\", baud = {baud}, \
             [mavlink] connections = [\"{connection}\"]",
            config_dir.join("sitl.toml").display(),
            link.display()
        ));
    }
    lines
}

/// One `truth` line of `serve --truth-every-s` (see that flag for the fields).
fn truth_json(t: &mavarm_sitl::plant::Truth) -> serde_json::Value {
    let v3 = |v: &nalgebra::Vector3<f64>| [v.x, v.y, v.z];
    serde_json::json!({
        "t_s": t.t_s,
        "force_true_n": t.contact.normal_force_n,
        "force_on_env_base_n": v3(&t.contact.force_on_env_base),
        "contact": t.contact.active,
        "q_rad": &t.q[..t.n],
        "qd_rad_s": &t.qd[..t.n],
        "jaw_m": t.jaw_m,
        "jaw_m_s": t.jaw_m_s,
        "tool_base_m": v3(&t.t_base_tool.translation.vector),
        "tool_v_base_m_s": &t.twist_tool_base[..3],
        "tool_world_m": v3(&t.t_world_tool.translation.vector),
        "base_position_world_m": v3(&t.t_world_base.translation.vector),
    })
}

/// `ID=VALUE` as a parameter of the table (its id, its value), or why not.
fn parse_param(s: &str) -> Result<(&'static str, f32)> {
    let (id, value) = s
        .split_once('=')
        .with_context(|| format!("--param {s:?}: expected ID=VALUE"))?;
    let def = mavarm::link::params::PARAMS
        .iter()
        .find(|p| p.id.eq_ignore_ascii_case(id.trim()))
        .with_context(|| format!("--param {s:?}: no parameter {:?}", id.trim()))?;
    let v: f32 = value
        .trim()
        .parse()
        .with_context(|| format!("--param {s:?}: {:?} is not a number", value.trim()))?;
    Ok((def.id, v))
}

async fn run(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Command::Serve {
            scenario,
            arm,
            protocol,
            link,
            udp,
            tcp,
            baud,
            bpl_udp,
            truth_every_s,
        } => {
            let (scn, arm_file) = load(&scenario, arm, protocol)?;
            let sys = SimSystem::start(
                scn,
                arm_file,
                SystemOptions {
                    link: link.clone(),
                    hub: HubConfig {
                        udp_listen: Some(udp),
                        tcp_listen: Some(tcp),
                        ..HubConfig::default()
                    },
                    baud,
                    start_holding: true,
                    bpl_udp: Some(bpl_udp),
                },
            )
            .await?;
            println!(
                "arm: {} ({:?}, {baud} baud) on {}",
                sys.arm_file.description,
                sys.scenario.protocol,
                link.display()
            );
            if let Some(a) = sys.bpl_udp {
                println!("arm over UDP: BPL datagrams on {a}");
            }
            println!("vehicle: MAVLink UDP {udp} (ground stations), TCP {tcp} (components)");
            for line in controller_hint(&sys, &link, tcp, baud) {
                println!("controller: {line}");
            }
            println!("Ctrl-C stops the simulator");
            let sys = std::sync::Arc::new(sys);
            let printer = (truth_every_s > 0.0).then(|| {
                let sys = sys.clone();
                tokio::spawn(async move {
                    let mut every =
                        tokio::time::interval(std::time::Duration::from_secs_f64(truth_every_s));
                    // after a stall, one line for now rather than a burst of the same state
                    every.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
                    loop {
                        every.tick().await;
                        if let Some(t) = sys.latest_truth() {
                            println!("truth {}", truth_json(&t));
                        }
                    }
                })
            });
            tokio::signal::ctrl_c()
                .await
                .context("waiting for Ctrl-C")?;
            if let Some(p) = printer {
                p.abort();
                let _ = p.await;
            }
            if let Ok(sys) = std::sync::Arc::try_unwrap(sys) {
                let _ = sys.stop();
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Demo {
            scenario,
            arm,
            protocol,
            report,
            seconds,
            reverse_bus,
            controller,
            force_source,
            robust,
            actuation,
            params,
            no_tare,
            transport,
            compare,
            offline,
            friction_as_model,
            calibrate,
            calibrate_seconds,
            calibration,
            vehicle_compensation,
            read_latency_cycles,
            read_after_command_ms,
        } => {
            let (mut scn, arm_file) = load(&scenario, arm, protocol)?;
            scn.mismatch.friction_as_model |= friction_as_model;
            let calibration = if calibrate {
                Some(demo::calibrate_offline_for(
                    &scn,
                    &arm_file,
                    report.as_deref(),
                    calibrate_seconds,
                )?)
            } else if let Some(f) = &calibration {
                Some(mavarm::config::CalibrationFile::load(f)?)
            } else {
                None
            };
            let udp = match transport {
                Some(t) => matches!(t, TransportArg::Udp),
                None => {
                    scn.arm == mavarm_sitl::scenario::ArmName::Bravo7
                        && scn.protocol == mavarm_sitl::scenario::Protocol::Bpl
                }
            };
            let opts = DemoOptions {
                report_dir: report,
                seconds,
                reverse_bus,
                controller: controller.map_or_else(ControllerKind::default, Into::into),
                force_source: match force_source {
                    Some(f) => f.into(),
                    None if udp && scn.sensors.force_torque_spec().is_some() => {
                        mavarm::control::ForceSource::Sensor
                    }
                    None => mavarm::control::ForceSource::Observer,
                },
                tare: !no_tare,
                udp,
                robust: match robust {
                    RobustArg::BoundaryLayer => mavarm::control::RobustLaw::BoundaryLayer,
                    RobustArg::SuperTwisting => mavarm::control::RobustLaw::SuperTwisting,
                },
                actuation: match actuation {
                    ActuationArg::Torque => mavarm::control::Actuation::Torque,
                    ActuationArg::Velocity => mavarm::control::Actuation::Velocity,
                },
                params: params
                    .iter()
                    .map(|p| parse_param(p))
                    .collect::<Result<Vec<_>>>()?,
                calibration,
                compensation: match vehicle_compensation {
                    CompensationArg::Full => mavarm_sitl::scenario::VehicleCompensation::Full,
                    CompensationArg::Kinematic => {
                        mavarm_sitl::scenario::VehicleCompensation::Kinematic
                    }
                    CompensationArg::Off => mavarm_sitl::scenario::VehicleCompensation::Off,
                },
                read_latency_cycles,
                read_after_command_s: read_after_command_ms / 1000.0,
                ..DemoOptions::new(demo::temp_link("arm"))
            };
            if compare {
                demo::compare(scn, arm_file, &opts, offline).await?;
            } else if offline {
                demo::run_offline_report(&scn, &arm_file, &opts)?;
            } else {
                demo::run(scn, arm_file, &opts).await?;
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn main() -> ExitCode {
    env_logger::Builder::from_env(
        env_logger::Env::default()
            .default_filter_or("warn,mavarm_sitl::demo=info,mavarm::runtime=info"),
    )
    .init();
    let rt = match tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("error: cannot start the runtime: {e}");
            return ExitCode::from(2);
        }
    };
    match rt.block_on(run(Cli::parse())) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
