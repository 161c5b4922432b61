//! `mavarm run`: the program that runs on the vehicle. It wires the configured arm bus, the
//! MAVLink link to the vehicle and the runtime's cycle:
//!
//! - the cycle runs on a thread of its own, with a current-thread tokio runtime for the bus
//!   driver's I/O, on absolute deadlines ([`super::run`]);
//! - the MAVLink side runs on the caller's runtime and reaches the cycle only through
//!   snapshots (the vehicle's motion, the intent) that the cycle reads without waiting;
//! - on start the arm is in standby (its configured safe mode) until it is enabled; on a stop
//!   request (SIGINT/SIGTERM in `main`) the cycle ends, leaves the arm in its safe mode, and the
//!   program returns.

mod bringup;
mod lock;
mod operator;
mod tuning;
mod web;

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use tokio::sync::watch;

use crate::arm::{ArmBus, BusError};
use crate::config::{to_model, Config, FieldError};
use crate::control::ControlError;
use crate::identify::CalibrationError;
use crate::joints::ArmMode;
use crate::link::endpoint::EndpointError;
use crate::link::{channels, endpoint, ComponentConfig, RuntimeSide};
use crate::model::{ModelError, ModelParams};

use super::clock::{Clock, MonotonicClock};
use super::cycle::{run, CycleStats};
use super::recorder::Recorder;
use super::timing::{CycleTiming, Histogram};
use bringup::{bring_up, Ready};

pub use lock::{arm_lock_path, lock_arm, ArmLock};
pub(crate) use tuning::choose_period;
pub use tuning::{cycle_limiter, limiter_force_n, tuning, LawError};

/// How often an arm bus that cannot be opened is tried again.
const BUS_RETRY: Duration = Duration::from_secs(1);
/// How often it is warned about while it cannot.
const BUS_WARN_EVERY: Duration = Duration::from_secs(5);

/// Why the program stopped short.
#[derive(Debug, thiserror::Error)]
pub enum ProgramError {
    #[error(
        "the arm on {arm} is in use by {holder} (another mavarm run or calibrate; lock {}): \
         stop it first, or give this one its own arm ([bus].port)",
        lock.display()
    )]
    ArmInUse {
        arm: String,
        lock: PathBuf,
        holder: String,
    },
    #[error("the arm's lock {}: {what}: {source}", path.display())]
    Lock {
        path: PathBuf,
        what: &'static str,
        #[source]
        source: std::io::Error,
    },
    #[error("arm bus {port}: {source}")]
    Bus {
        port: String,
        #[source]
        source: BusError,
    },
    #[error("{}: {source}", path.display())]
    ArmFile {
        path: PathBuf,
        #[source]
        source: FieldError,
    },
    #[error("the arm's model: {0}")]
    Model(#[from] ModelError),
    #[error(
        "{}: runtime.force_source = \"sensor\" needs the wrist sensor read with every cycle: \
         bus.transport = \"udp\" and bus.force_torque = true",
        file.display()
    )]
    SensorNotStreamed { file: PathBuf },
    #[error("the control law: {0}")]
    Law(#[from] LawError),
    #[error("the vehicle's keep-out volumes: {0}")]
    Keepout(#[from] crate::control::keepout::KeepoutError),
    #[error("mavlink.connections[{index}].signing_key_file: {source}")]
    SigningKey {
        index: usize,
        #[source]
        source: crate::config::connection::KeyError,
    },
    #[error("web.listen: {0}")]
    WebConfig(String),
    #[error("MAVLink: {0}")]
    Mavlink(#[source] EndpointError),
    #[error("cannot start the cycle's runtime: {0}")]
    CycleRuntime(#[source] std::io::Error),
    #[error("cannot start the cycle's thread: {0}")]
    CycleThread(#[source] std::io::Error),
    #[error("the cycle's thread: {0}")]
    CycleJoin(#[source] tokio::task::JoinError),
    #[error("the cycle's thread panicked")]
    CyclePanicked,
    #[error("the calibration: {0}")]
    Calibration(#[source] CalibrationError),
    #[error("the computed-torque law: {0}")]
    CalibrationLaw(#[source] ControlError),
    #[error("calibration ended after {cycles} cycles: {why}; the arm is in {safe_mode:?}, nothing written")]
    CalibrationEnded {
        cycles: u64,
        why: String,
        safe_mode: ArmMode,
    },
}

/// How `mavarm run` starts.
#[derive(Clone, Default)]
pub struct RunOptions {
    /// Enable the arm and hold it where it is as soon as the bus answers (bench tests).
    pub hold_on_start: bool,
    /// The cycle's time base; none: the machine's monotonic clock. A simulator whose plant may
    /// lag real time passes the plant's clock, so that the cycle's deadlines and measured dt
    /// are the plant's.
    pub clock: Option<Arc<dyn Clock>>,
}

impl std::fmt::Debug for RunOptions {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RunOptions")
            .field("hold_on_start", &self.hold_on_start)
            .field("clock", &self.clock.as_ref().map(|_| "given"))
            .finish()
    }
}

/// What the run did.
#[derive(Debug, Clone, Copy)]
pub struct Summary {
    pub stats: CycleStats,
    pub period_s: f64,
    /// Reconnections of the arm's bus.
    pub reconnects: u64,
    /// ATTITUDE messages folded into the vehicle's motion.
    pub attitude_messages: u64,
    /// The cycle's jitter, compute and bus time.
    pub timing: CycleTiming,
    /// A streamed setpoint's arrival at the component to the first arm write after it.
    pub setpoint_latency: Histogram,
    /// The part of that spent in the queue to the cycle: arrival to the cycle taking it.
    pub setpoint_queue: Histogram,
    /// Streamed setpoints replaced by a newer one before a write carried them.
    pub setpoints_superseded: u64,
}

/// The arm's model as its arm file describes it, in the configured water.
pub(crate) fn arm_model(cfg: &Config) -> Result<ModelParams, ProgramError> {
    to_model::model_params(&cfg.arm, cfg.water.density_kg_m3).map_err(|source| {
        ProgramError::ArmFile {
            path: cfg.arm_file.clone(),
            source,
        }
    })
}

/// The cycle's thread's real-time rights (priority, locked memory), as configured; a warning
/// with what to grant when they were asked for and not given.
fn apply_realtime(cfg: &Config) {
    let rt_outcome = super::realtime::apply(cfg.runtime.realtime_priority, cfg.runtime.lock_memory);
    let asked = cfg.runtime.realtime_priority > 0 || cfg.runtime.lock_memory;
    if rt_outcome.complete() {
        log::info!("cycle thread: {}", rt_outcome.describe());
    } else if asked {
        log::warn!(
            "cycle thread: {}: the cycle runs, with more jitter; grant real-time rights (LimitRTPRIO and \
             LimitMEMLOCK=infinity as deploy/systemd/mavarm.service does, or CAP_SYS_NICE and \
             CAP_IPC_LOCK in a container), or set \
             runtime.realtime_priority = 0 and runtime.lock_memory = false to silence this",
            rt_outcome.describe()
        );
    }
}

/// The cycle's thread: bring the arm up (retrying the bus until `stop`), run the cycle until
/// `stop`, leave the arm in its safe mode.
fn cycle_thread(
    cfg: Config,
    rt: RuntimeSide,
    stop: watch::Receiver<bool>,
    opts: RunOptions,
) -> Result<Summary, ProgramError> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(ProgramError::CycleRuntime)?;
    apply_realtime(&cfg);
    runtime.block_on(async move {
        let Ready {
            mut bus,
            mut cycle,
            mut operator,
            period_s,
        } = bring_up(&cfg, rt, stop, &opts).await?;
        let stats = match &opts.clock {
            Some(clock) => run(&mut cycle, &mut bus, &**clock, period_s, &mut operator).await,
            None => {
                run(
                    &mut cycle,
                    &mut bus,
                    &MonotonicClock::new(),
                    period_s,
                    &mut operator,
                )
                .await
            }
        };
        let attitude_messages = operator.vehicle_summary();
        log_limiter(&stats);
        operator.stopped();
        let (setpoint_latency, setpoint_queue, setpoints_superseded) = operator.setpoint_figures();
        Ok(Summary {
            stats,
            period_s,
            reconnects: bus.stats().reconnects,
            attitude_messages,
            timing: *cycle.timing(),
            setpoint_latency,
            setpoint_queue,
            setpoints_superseded,
        })
    })
}

/// What the limiter clamped over the run, in the log.
fn log_limiter(stats: &CycleStats) {
    let l = stats.limiter;
    log::info!(
        "limiter: {} clamps over {} cycles ({} contact force, {} tool speed, {} joint \
         velocity, {} position envelope, {} effort, {} non-finite); {} commands at their \
         current limit",
        l.total(),
        l.cycles,
        l.contact_force,
        l.tool_speed,
        l.velocity,
        l.position,
        l.effort,
        l.non_finite,
        stats.clamped_commands
    );
}

/// The configured connections with their signing keys read.
fn link_specs(m: &crate::config::MavlinkConfig) -> Result<Vec<endpoint::LinkSpec>, ProgramError> {
    let mut out = Vec::new();
    for (i, c) in m.connections.iter().enumerate() {
        let signing = match c.link() {
            Some(l) => match &l.signing_key_file {
                Some(k) => {
                    let key = crate::link::signing::SigningKey::load(k)
                        .map_err(|source| ProgramError::SigningKey { index: i, source })?;
                    Some(endpoint::SigningSpec {
                        key,
                        link_id: l.link_id.unwrap_or(i.min(255) as u8),
                        accept_unsigned: l.accept_unsigned,
                        timestamp_file: l.timestamp_file(),
                    })
                }
                None => None,
            },
            None => None,
        };
        out.push(endpoint::LinkSpec {
            address: c.address().to_owned(),
            signing,
        });
    }
    Ok(out)
}

/// Run mavarm with `cfg` until `stop` turns true: the MAVLink component on the configured
/// connections (commands, parameters, telemetry, the vehicle's motion) and the cycle.
pub async fn run_program(
    cfg: &Config,
    opts: RunOptions,
    stop: watch::Receiver<bool>,
) -> Result<Summary, ProgramError> {
    // the arm is ours alone before anything is opened or said on MAVLink
    let _lock = lock_arm(cfg, None)?;
    let (component_side, mut rt) = channels(64);
    let page = web::start(cfg, &component_side, &mut rt, stop.clone()).await?;
    let component = ComponentConfig {
        system_id: cfg.mavlink.system_id,
        component_id: cfg.mavlink.component_id,
        param_file: cfg.runtime.param_file.clone(),
        autopilot: Some((cfg.mavlink.system_id, 1)),
        allowed_system_ids: cfg.mavlink.allowed_system_ids.clone(),
        pilot_takes_control: cfg.mavlink.pilot_takes_control,
        actuator_actions: {
            let mut a = [None; 6];
            for (slot, action) in a.iter_mut().zip(&cfg.mavlink.actuators) {
                *slot = Some(*action);
            }
            a
        },
        servo_actions: cfg
            .mavlink
            .servo_outputs
            .iter()
            .map(|o| (o.channel, o.action))
            .collect(),
        ..ComponentConfig::default()
    };
    let links = link_specs(&cfg.mavlink)?;
    // the flight recorder: every frame in and out, one .tlog per run in [runtime].log_dir
    let recorder = match &cfg.runtime.log_dir {
        Some(dir) => match Recorder::create_in(dir, 4096) {
            Ok(r) => {
                log::info!("recording MAVLink to {}", r.path().display());
                Some(Arc::new(r))
            }
            Err(e) => {
                log::warn!("flight recorder off: {e}");
                None
            }
        },
        None => None,
    };
    let tap = recorder
        .clone()
        .map(|r| r as Arc<dyn crate::link::endpoint::FrameTap>);
    let running = endpoint::start_links(component, &links, component_side, tap)
        .await
        .map_err(ProgramError::Mavlink)?;
    let described: Vec<String> = links
        .iter()
        .map(|l| match &l.signing {
            Some(s) if s.accept_unsigned => {
                format!("{} (signed, link id {})", l.address, s.link_id)
            }
            Some(s) => format!(
                "{} (signed, link id {}, unsigned refused)",
                l.address, s.link_id
            ),
            None => l.address.clone(),
        })
        .collect();
    log::info!(
        "MAVLink: component {}/{} on {}",
        cfg.mavlink.system_id,
        cfg.mavlink.component_id,
        described.join(", ")
    );
    let cfg_c = cfg.clone();
    let stop_c = stop.clone();
    let cycle = std::thread::Builder::new()
        .name("cycle".into())
        // the cycle's future lives on this stack (block_on); 2 MiB is Rust's default, half
        // of it holds the cycle many times over and is resident once the memory is locked
        .stack_size(1024 * 1024)
        .spawn(move || cycle_thread(cfg_c, rt, stop_c, opts))
        .map_err(ProgramError::CycleThread)?;
    let out = tokio::task::spawn_blocking(move || cycle.join())
        .await
        .map_err(ProgramError::CycleJoin)?
        .map_err(|_| ProgramError::CyclePanicked)?;
    if let Some(p) = page {
        p.task.abort();
    }
    // the last heartbeats and texts (standby) out before the links close
    tokio::time::sleep(Duration::from_millis(100)).await;
    let stats = running.stop().await;
    log::info!("{}", stats.summary());
    if let Some(r) = recorder.and_then(Arc::into_inner) {
        let path = r.path().to_owned();
        let (frames, dropped) = r.finish();
        log::info!(
            "recorder: {frames} frames in {} ({dropped} dropped)",
            path.display()
        );
    }
    out
}

#[cfg(test)]
mod tests;
