//! The `mavarm` command line.

mod model_cli;

use std::process::ExitCode;

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand, ValueEnum};

#[derive(Parser)]
#[command(
    name = "mavarm",
    version,
    about = "Position/force controller for underwater manipulators"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the controller: the arm on its bus, the vehicle on MAVLink, until SIGINT/SIGTERM
    /// (the arm is left in its configured safe mode). The arm starts in standby.
    /// Exit codes: 0 stopped by a signal once the arm was reached, 1 the run failed (the bus
    /// never reached, the model), 2 bad configuration or arguments.
    Run {
        #[arg(long, default_value = "config/mavarm.toml")]
        config: PathBuf,
        /// Enable the arm at start and hold it where it is (for bench tests and the simulator;
        /// a vehicle waits for the operator's enable).
        #[arg(long)]
        hold_on_start: bool,
    },
    /// Identify the arm's torque constants and friction from free motion and write them as a
    /// calibration file (name it in the config: `[arm] calibration = "<file>"`). Every joint
    /// sweeps about the pose it is in (the planned strokes are printed first); the vehicle must
    /// be still and the arm in water, clear of everything within the strokes. Without --go
    /// only the plan is printed and nothing moves. Exit codes: 0 written (or planned), 1 the
    /// sweep failed or was stopped (the arm is in its safe mode, nothing written), 2 bad
    /// configuration or arguments.
    Calibrate {
        #[arg(long, default_value = "config/mavarm.toml")]
        config: PathBuf,
        /// Where to write the calibration (an existing file is kept unless --force).
        #[arg(long, default_value = "calibration.toml")]
        out: PathBuf,
        /// The sweep's length, s (the fit wants 60 or more; 90 by default).
        #[arg(long, default_value_t = 90.0)]
        seconds: f64,
        /// Move the arm: run the sweep.
        #[arg(long)]
        go: bool,
        /// Replace --out if it exists.
        #[arg(long)]
        force: bool,
        /// The contact guard: a joint whose torque from outside (the momentum observer's
        /// residual on the arm file's model) exceeds its breakaway torque by this much, N·m,
        /// stops the sweep; so does a wrist sensor's force changing by 20 N.
        #[arg(long, default_value_t = mavarm::runtime::calibrate::GUARD_MARGIN_NM)]
        guard_margin_nm: f64,
    },
    /// Validate a configuration and print it resolved (exit 2 with the field named on error).
    CheckConfig {
        #[arg(long, default_value = "config/mavarm.toml")]
        config: PathBuf,
    },
    /// The arm model: URDF export and evaluation of its terms.
    Model {
        #[command(subcommand)]
        what: ModelCommand,
    },
    /// Every tunable parameter: MAVLink id (<= 16 characters), type, unit, range, default.
    Params {
        /// A Markdown table (the README's parameter reference) instead of plain text.
        #[arg(long)]
        markdown: bool,
    },
    /// Decode captured serial bytes, one JSON object per frame on stdout (exit 1 if any frame is bad);
    /// the frame bytes in it are hex digits without separators, as this command accepts them.
    Decode {
        protocol: DecodeProtocol,
        /// Hex bytes; spaces optional; several arguments are joined.
        #[arg(required = true)]
        hex: Vec<String>,
    },
}

#[derive(Subcommand)]
enum ModelCommand {
    /// Print the arm as URDF: links, joints, limits, rigid-body inertials (added mass, buoyancy
    /// and drag are not representable in URDF and are left out).
    Urdf {
        /// alpha5, bravo7, or the path of an arm description (.toml)
        #[arg(long)]
        arm: String,
    },
    /// Evaluate the model at one state: tool pose and Jacobian (base frame, rows linear then
    /// angular), M(q), g(q) (gravity + buoyancy) and the inverse-dynamics torques for q, q̇, q̈
    /// with the base at rest. Joint order is base to tip, jaws excluded (alpha5: E,D,C,B;
    /// bravo7: G,F,E,D,C,B); units rad, rad/s, rad/s², N·m.
    Eval {
        /// alpha5, bravo7, or the path of an arm description (.toml)
        #[arg(long)]
        arm: String,
        /// Joint positions, comma separated, rad.
        #[arg(long, allow_hyphen_values = true)]
        q: String,
        /// Joint velocities, rad/s (default 0).
        #[arg(long, allow_hyphen_values = true)]
        qd: Option<String>,
        /// Joint accelerations, rad/s² (default 0).
        #[arg(long, allow_hyphen_values = true)]
        qdd: Option<String>,
        /// Gravity vector in the base frame, m/s² (default: the arm's mounting, vehicle level).
        #[arg(long, allow_hyphen_values = true)]
        gravity: Option<String>,
        /// Leave out buoyancy, added mass and drag (to compare with dry-land tools).
        #[arg(long)]
        no_hydro: bool,
        /// Water density, kg/m³ (default 1025, sea water).
        #[arg(long)]
        density_kg_m3: Option<f64>,
        /// One JSON object instead of a table.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Clone, Copy, ValueEnum)]
enum DecodeProtocol {
    /// Reach Robotics serial protocol (COBS frames ending in 00)
    Bpl,
    /// ROBOTIS Dynamixel Protocol 2.0
    Dxl,
}

fn parse_hex(parts: &[String]) -> Result<Vec<u8>> {
    let s: String = parts
        .iter()
        .flat_map(|p| p.chars())
        .filter(|c| !c.is_whitespace() && *c != ':' && *c != ',')
        .collect();
    let s = s.strip_prefix("0x").unwrap_or(&s);
    if s.len() % 2 != 0 {
        bail!("odd number of hex digits ({})", s.len());
    }
    (0..s.len())
        .step_by(2)
        .map(|i| {
            u8::from_str_radix(&s[i..i + 2], 16)
                .with_context(|| format!("not a hex byte at digit {i}: {:?}", &s[i..i + 2]))
        })
        .collect()
}

/// Print a line to stdout; a closed pipe (`| head`) ends the program quietly.
fn print_out(line: &str) {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    if writeln!(out, "{line}").is_err() {
        std::process::exit(0);
    }
}

/// A stop flag that SIGTERM or SIGINT raises, and the task that waits for them (abort it when
/// done). On the caller's tokio runtime.
fn stop_on_signal() -> Result<(
    tokio::sync::watch::Receiver<bool>,
    tokio::task::JoinHandle<()>,
)> {
    use tokio::signal::unix::{signal, SignalKind};
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let mut term = signal(SignalKind::terminate()).context("installing the SIGTERM handler")?;
    let mut int = signal(SignalKind::interrupt()).context("installing the SIGINT handler")?;
    let signals = tokio::spawn(async move {
        tokio::select! {
            _ = term.recv() => log::info!("SIGTERM: stopping, the arm to its safe mode"),
            _ = int.recv() => log::info!("SIGINT: stopping, the arm to its safe mode"),
        }
        let _ = stop_tx.send(true);
    });
    Ok((stop_rx, signals))
}

/// `mavarm run`: the program until a signal.
fn run_controller(config: &std::path::Path, hold_on_start: bool) -> Result<ExitCode> {
    let cfg = mavarm::config::Config::load(config)?;
    // small stacks: with the memory locked (runtime.lock_memory) every mapped page is resident
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .max_blocking_threads(4)
        .thread_stack_size(512 * 1024)
        .enable_all()
        .build()
        .context("starting the I/O runtime")?;
    rt.block_on(async move {
        use mavarm::runtime::program::{run_program, RunOptions};
        let (stop_rx, signals) = stop_on_signal()?;
        let out = run_program(
            &cfg,
            RunOptions {
                hold_on_start,
                ..RunOptions::default()
            },
            stop_rx,
        )
        .await;
        signals.abort();
        match out {
            Ok(s) => {
                let o = s.stats.overruns;
                log::info!(
                    "stopped after {} cycles at {:.1} Hz ({} deadline misses, from {} overruns: \
                     {} in the bus, {} woken late, {} other; {} faults); the arm is in {:?}",
                    s.stats.cycles,
                    1.0 / s.period_s,
                    s.stats.deadline_misses,
                    o.bus + o.late_wake + o.other,
                    o.bus,
                    o.late_wake,
                    o.other,
                    s.stats.faults,
                    cfg.bus.safe_mode
                );
                log::info!(
                    "timing: {} | setpoint to arm write {} | of which queued {} \
                     ({} superseded; {} cycles stale, of which {} written on a late joint's previous sample)",
                    s.timing.summary(),
                    s.setpoint_latency.brief(),
                    s.setpoint_queue.brief(),
                    s.setpoints_superseded,
                    s.stats.stale_cycles,
                    s.stats.held_cycles
                );
                Ok(ExitCode::SUCCESS)
            }
            Err(e) => {
                eprintln!("error: {e}");
                Ok(ExitCode::from(1))
            }
        }
    })
}

/// `mavarm calibrate`: plan the sweep, run it with `go`, write the calibration.
fn calibrate(
    config: &std::path::Path,
    out: &std::path::Path,
    seconds: f64,
    go: bool,
    force: bool,
    guard_margin_nm: f64,
) -> Result<ExitCode> {
    use mavarm::runtime::calibrate::{calibrate, CalibrateOptions};
    if !(seconds.is_finite() && seconds > 0.0) {
        bail!("--seconds must be > 0, got {seconds}");
    }
    if !(guard_margin_nm.is_finite() && guard_margin_nm >= 0.0) {
        bail!("--guard-margin-nm must be >= 0, got {guard_margin_nm}");
    }
    if go && out.exists() && !force {
        bail!(
            "{} exists: choose another --out, or --force to replace it",
            out.display()
        );
    }
    // the calibration is made against the arm file as shipped
    let cfg = mavarm::config::Config::load_calibrated(config, false)?;
    // the arm is ours alone for the sweep (not while a `mavarm run` drives it)
    let _lock = match mavarm::runtime::program::lock_arm(&cfg, None) {
        Ok(l) => l,
        Err(e) => {
            eprintln!("error: {e}");
            return Ok(ExitCode::from(1));
        }
    };
    if let Ok(raw) = mavarm::config::Config::load(config) {
        if raw.calibration_file.is_some() {
            log::info!(
                "the config's calibration is left out: a new one is made against the arm file"
            );
        }
    }
    let mut opts = CalibrateOptions {
        go,
        guard_margin_nm: Some(guard_margin_nm),
        ..CalibrateOptions::default()
    };
    opts.excitation.duration_s = seconds;
    opts.excitation.ramp_s = opts.excitation.ramp_s.min(seconds / 4.0);
    // its own runtime: the cycle blocks the thread for the last 2 ms before each deadline
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the runtime")?;
    rt.block_on(async move {
        let (stop_rx, signals) = stop_on_signal()?;
        let outcome = calibrate(&cfg, &opts, stop_rx).await;
        signals.abort();
        let o = match outcome {
            Ok(o) => o,
            Err(e) => {
                eprintln!("error: {e}");
                return Ok(ExitCode::from(1));
            }
        };
        print_out(&format!(
            "calibration plan: {:.0} s at {:.1} Hz about the present pose\n  joint  centre_rad  stroke_rad",
            o.duration_s,
            1.0 / o.period_s
        ));
        for ((name, c), a) in o.names.iter().zip(&o.center_rad).zip(&o.amplitude_rad) {
            print_out(&format!("  {name:>5}  {c:>10.3}  ±{a:.3}"));
        }
        let (Some(fit), Some(file)) = (&o.fit, &o.file) else {
            print_out("nothing moved: --go runs the sweep");
            return Ok(ExitCode::SUCCESS);
        };
        print_out("  joint  windows  Kt_scale (std)  coulomb_nm  viscous_nm_s_per_rad  link_mass (std)  link_volume (std)  rms_before_nm  rms_after_nm");
        for (name, f) in o.names.iter().zip(fit) {
            print_out(&format!(
                "  {name:>5}  {:>7}  {:>8.3} ({:.3})  {:>10.2}  {:>20.2}  {:>9.3} ({:.3})  {:>11.3} ({:.3})  {:>13.2}  {:>12.2}{}",
                f.windows,
                f.torque_scale,
                f.std[0],
                f.coulomb_nm,
                f.viscous_nm_s_per_rad,
                f.mass_scale,
                f.link_std[0],
                f.volume_scale,
                f.link_std[1],
                f.rms_before_nm,
                f.rms_after_nm,
                match (f.identified, f.reason) {
                    (false, Some(r)) => format!("  not identified: {r}"),
                    (false, None) => "  not identified".into(),
                    (true, Some(r)) => format!("  ({r})"),
                    (true, None) => String::new(),
                }
            ));
        }
        if file.joint.is_empty() {
            eprintln!(
                "error: no joint was identified in the {} s sweep (too few windows of motion; \
                 --seconds longer, 90 by default): nothing written",
                o.duration_s
            );
            return Ok(ExitCode::from(1));
        }
        let text = file.to_toml().context("writing the calibration")?;
        std::fs::write(out, text).with_context(|| format!("writing {}", out.display()))?;
        print_out(&format!(
            "{} joints identified, written to {}; use it with `[arm] calibration = {:?}`",
            file.joint.len(),
            out.display(),
            out.display().to_string()
        ));
        Ok(ExitCode::SUCCESS)
    })
}

fn run(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Command::Calibrate {
            config,
            out,
            seconds,
            go,
            force,
            guard_margin_nm,
        } => calibrate(&config, &out, seconds, go, force, guard_margin_nm),
        Command::Run {
            config,
            hold_on_start,
        } => run_controller(&config, hold_on_start),
        Command::Params { markdown } => {
            let t = if markdown {
                mavarm::link::params::table_markdown()
            } else {
                mavarm::link::params::table_text()
            };
            print_out(t.trim_end());
            Ok(ExitCode::SUCCESS)
        }
        Command::CheckConfig { config } => {
            let cfg = mavarm::config::Config::load(&config)?;
            // a TOML comment, so that the output still parses
            print_out(&format!(
                "# torque interface: {}",
                cfg.joint_map.torque_interface().describe()
            ));
            print_out(&toml::to_string_pretty(&cfg).context("printing the configuration")?);
            Ok(ExitCode::SUCCESS)
        }
        Command::Model { what } => match what {
            ModelCommand::Urdf { arm } => {
                print_out(&model_cli::urdf(&arm)?);
                Ok(ExitCode::SUCCESS)
            }
            ModelCommand::Eval {
                arm,
                q,
                qd,
                qdd,
                gravity,
                no_hydro,
                density_kg_m3,
                json,
            } => {
                let v = model_cli::eval(&model_cli::EvalArgs {
                    arm: &arm,
                    q: &q,
                    qd: qd.as_deref(),
                    qdd: qdd.as_deref(),
                    gravity: gravity.as_deref(),
                    no_hydro,
                    density: density_kg_m3,
                })?;
                if json {
                    print_out(&v.to_string());
                } else {
                    print_out(&model_cli::eval_text(&v));
                }
                Ok(ExitCode::SUCCESS)
            }
        },
        Command::Decode { protocol, hex } => {
            let bytes = parse_hex(&hex)?;
            let frames = match protocol {
                DecodeProtocol::Bpl => mavarm::arm::bpl::decode_report(&bytes),
                DecodeProtocol::Dxl => mavarm::arm::dynamixel::decode_report(&bytes),
            };
            let mut ok = true;
            for f in &frames {
                ok &= f.get("error").is_none();
                print_out(&f.to_string());
            }
            Ok(if ok {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(1)
            })
        }
    }
}

fn main() -> ExitCode {
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("info")).init();
    match run(Cli::parse()) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
