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

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use tokio::sync::watch;

use crate::arm::{ArmBus, BusError, Driver};
use crate::config::{to_model, Config, ForceSourceChoice, Transport};
use crate::control::guard::{ForceGuard, GuardMargins};
use crate::control::observer::{default_torque_delay_s, UDP_SAMPLE_AFTER_COMMAND_S};
use crate::control::{
    Actuation, AnyController, BreakawayRule, BuildOptions, ControllerKind, ForceConfig,
    ForceSource, LimiterConfig, RobustLaw, Setpoint, Tuning,
};
use crate::joints::{ArmMode, ArmState, JointCommand, JointLimits, JointVec, MAX_JOINTS};
use crate::link::intent::{ControllerKind as LinkKind, Progress, Report};
use crate::link::telemetry::WrenchSource;
use crate::link::vehicle::VehicleMotion;
use crate::link::{channels, endpoint, ComponentConfig, ParamValues, RuntimeSide};
use crate::model::{Model, ModelError, ModelParams};

use super::blackbox::{write_csv, BlackBox, CycleRecord};
use super::clock::{Clock, MonotonicClock};
use super::cycle::{
    probe_bus_period, run, Command, Commander, Cycle, CycleConfig, CycleReport, CycleStats,
    SensorPath,
};
use super::executive::{fault_bits, ExecConfig, Executive, Observed, Order};
use super::notify::Notifier;
use super::recorder::Recorder;
use super::supervisor::Fault;
use super::timing::{CycleTiming, Histogram};

/// How often an arm bus that cannot be opened is tried again.
const BUS_RETRY: Duration = Duration::from_secs(1);
/// How often it is warned about while it cannot.
const BUS_WARN_EVERY: Duration = Duration::from_secs(5);

/// How often `mavarm run` logs its timing at debug level, s.
const TIMING_LOG_EVERY_S: f64 = 10.0;

/// The arm taken for this process: an exclusive lock (flock) on a file named after the arm's
/// bus, held until dropped, so that a second `mavarm run` (or `mavarm calibrate`) on the same
/// arm refuses to start instead of fighting the first one for it.
#[derive(Debug)]
pub struct ArmLock {
    _file: std::fs::File,
    pub path: PathBuf,
}

/// Where the arm locks live: /run/lock where it can be written, else the temporary directory.
fn lock_dir() -> PathBuf {
    let run = Path::new("/run/lock");
    let probe = run.join(format!(".mavarm-probe-{}", std::process::id()));
    if std::fs::write(&probe, b"").is_ok() {
        let _ = std::fs::remove_file(&probe);
        return run.to_owned();
    }
    std::env::temp_dir()
}

/// The lock file of the arm on `cfg.bus`: keyed by the serial device (its resolved path, so
/// that a symlink and its target are one arm) or by the arm's UDP endpoint.
pub fn arm_lock_path(cfg: &Config, dir: &Path) -> PathBuf {
    let key = match cfg.bus.transport {
        Transport::Serial => std::fs::canonicalize(&cfg.bus.port)
            .unwrap_or_else(|_| PathBuf::from(&cfg.bus.port))
            .display()
            .to_string(),
        Transport::Udp => cfg.bus.endpoint(),
    };
    let safe: String = key
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '.' {
                c
            } else {
                '_'
            }
        })
        .collect();
    dir.join(format!("mavarm-arm{safe}.lock"))
}

/// An exclusive flock on `file` without waiting: false if another open file holds it.
fn try_flock(file: &std::fs::File) -> std::io::Result<bool> {
    use std::os::fd::AsRawFd;
    // SAFETY: flock on a file descriptor this `File` owns and keeps open; no memory passed.
    let r = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
    if r == 0 {
        return Ok(true);
    }
    let e = std::io::Error::last_os_error();
    if e.kind() == std::io::ErrorKind::WouldBlock {
        Ok(false)
    } else {
        Err(e)
    }
}

/// Take the arm on `cfg.bus` for this process (see [`ArmLock`]), in `dir` (`None`: /run/lock
/// or the temporary directory). Fails, naming the arm, the lock and the holder's pid, when
/// another process holds it.
pub fn lock_arm(cfg: &Config, dir: Option<&Path>) -> Result<ArmLock, ProgramError> {
    use std::io::{Read, Seek, Write};
    let dir = dir.map_or_else(lock_dir, Path::to_owned);
    let path = arm_lock_path(cfg, &dir);
    let io = |what: &str, e: std::io::Error| {
        ProgramError::Other(format!("the arm's lock {}: {what}: {e}", path.display()))
    };
    let mut file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(|e| io("cannot open", e))?;
    match try_flock(&file) {
        Ok(true) => {}
        Ok(false) => {
            let mut holder = String::new();
            let _ = file.read_to_string(&mut holder);
            let holder = holder.trim();
            return Err(ProgramError::ArmInUse {
                arm: cfg.bus.endpoint(),
                lock: path.clone(),
                holder: if holder.is_empty() {
                    "another process".to_owned()
                } else {
                    format!("process {holder}")
                },
            });
        }
        Err(e) => return Err(io("cannot lock", e)),
    }
    // the holder's pid, for the message of the next one
    let _ = file.set_len(0);
    let _ = file.rewind();
    let _ = write!(file, "{}", std::process::id());
    Ok(ArmLock { _file: file, path })
}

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
    #[error("arm bus {port}: {source}")]
    Bus {
        port: String,
        #[source]
        source: BusError,
    },
    #[error("the arm's model: {0}")]
    Model(#[from] ModelError),
    #[error("{0}")]
    Other(String),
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

/// What the law's constructor needs, kept to build another law when one is selected.
struct LawInputs {
    params: ModelParams,
    period_s: f64,
    limits: [JointLimits; MAX_JOINTS],
    force: ForceConfig,
    /// The bus hands each cycle the joints' readings of the cycle before (see [`tuning`]).
    reads_late: bool,
}

impl LawInputs {
    /// `kind` at `q_ref`, with the gains the parameters set (0: the law's own).
    fn build(
        &self,
        kind: ControllerKind,
        q_ref: &JointVec,
        params: &ParamValues,
    ) -> Result<AnyController, String> {
        let n = q_ref.len();
        let opts = BuildOptions {
            period_s: self.period_s,
            limits: &self.limits[..n],
            q_ref,
            force: self.force,
            tuning: tuning(params, self.reads_late),
        };
        AnyController::build(kind, &self.params, &opts).map_err(|e| format!("{kind}: {e}"))
    }
}

/// The law's name, with smc's robust term (and its actuation when velocity-resolved).
fn law_summary(law: &AnyController) -> String {
    match law {
        AnyController::Smc(s) => match s.gains().actuation {
            Actuation::Torque => format!("smc ({} robust term)", s.gains().robust.as_str()),
            Actuation::Velocity => format!(
                "smc (velocity-resolved, {} robust term)",
                s.gains().robust.as_str()
            ),
        },
        other => crate::control::Controller::name(other).to_owned(),
    }
}

/// The gain parameters a user set (a positive value; 0 keeps the law's own), and smc's robust
/// term, actuation and breakaway rule, as the law's tuning. `reads_late`: each cycle reads the
/// joints as they were a cycle before (BPL over UDP: the replies to the previous cycle's
/// datagram), so the breakaway is pulsed (`SMC_BREAKAWAY` 1).
pub fn tuning(p: &ParamValues, reads_late: bool) -> Tuning {
    let get = |id: &str| {
        let v = f64::from(p.get(id));
        (v.is_finite() && v > 0.0).then_some(v)
    };
    Tuning {
        smc_lambda: get("SMC_LAMBDA"),
        smc_k: get("SMC_K"),
        smc_phi: get("SMC_PHI"),
        force_ki: get("FORCE_KI"),
        force_blind: get("FORCE_BLIND"),
        contact_stiffness: get("CONTACT_K"),
        contact_spring: Some(p.get("FORCE_SPRING") >= 0.5),
        torque_delay_s: get("OBS_LAG_MS").map(|ms| ms / 1000.0),
        smc_robust: match p.get("SMC_ROBUST") {
            v if v >= 0.5 => Some(RobustLaw::SuperTwisting),
            _ => None,
        },
        smc_actuation: match p.get("SMC_ACTUATION") {
            v if v >= 0.5 => Some(Actuation::Velocity),
            _ => None,
        },
        smc_breakaway: Some(match p.get("SMC_BREAKAWAY") {
            v if v < 0.5 => BreakawayRule::Off,
            v if v < 1.5 && reads_late => BreakawayRule::Pulsed,
            _ => BreakawayRule::EveryCycle,
        }),
        imp_k: get("IMP_K"),
        imp_d: get("IMP_D"),
        ctpd_kp: get("CTPD_KP"),
        ctpd_kd: get("CTPD_KD"),
        jpd_kp: get("JPD_KP"),
        jpd_kd: get("JPD_KD"),
    }
}

fn lib_kind(k: LinkKind) -> ControllerKind {
    match k {
        LinkKind::Smc => ControllerKind::Smc,
        LinkKind::Impedance => ControllerKind::Impedance,
        LinkKind::Ctpd => ControllerKind::Ctpd,
        LinkKind::Jointpd => ControllerKind::JointPd,
    }
}

fn wrench_source(s: ForceSource) -> WrenchSource {
    match s {
        ForceSource::Observer => WrenchSource::Observer,
        ForceSource::Residual => WrenchSource::Residual,
        ForceSource::Sensor => WrenchSource::Sensor,
    }
}

/// The cycle's commander on the vehicle: the MAVLink component's requests through the
/// [`Executive`], the telemetry back, the black box and the service manager's watchdog.
struct Operator {
    exec: Executive,
    rt: RuntimeSide,
    stop: watch::Receiver<bool>,
    law: LawInputs,
    order: Order,
    // the last cycle, as observed
    fresh: bool,
    q: JointVec,
    qd: JointVec,
    current_a: JointVec,
    torque_nm: JointVec,
    /// The last cycle's torques after the limiter (None: it wrote nothing), and its flags.
    torque_setpoint_nm: Option<JointVec>,
    limit_flags: [u8; crate::joints::MAX_JOINTS],
    cycle_fault: Option<u32>,
    force_estimate: Option<nalgebra::Vector3<f64>>,
    guard: Option<crate::control::guard::GuardReading>,
    force_source: Option<WrenchSource>,
    period_s: f64,
    deadline_misses: u64,
    compute_s: f64,
    /// The arrival of the latest streamed setpoint no write has carried yet.
    setpoint_pending: Option<std::time::Instant>,
    setpoint_latency: Histogram,
    setpoint_queue: Histogram,
    setpoints_superseded: u64,
    /// The p99 figures for the telemetry, refreshed at 10 Hz: jitter, compute, bus, latency.
    p99_s: [f32; 4],
    next_p99_s: f64,
    next_timing_log_s: f64,
    notifier: Notifier,
    next_watchdog_s: f64,
    ready_sent: bool,
    /// The last 10 s of cycles at 200 Hz, written to `log_dir` when a fault fires.
    blackbox: BlackBox<2000>,
    log_dir: Option<PathBuf>,
    /// The law uses the wrist sensor (the cycle turns its readings into the tool's wrench).
    has_sensor: bool,
}

/// The cycle's limiter for the force limit `force_max_n` (FORCE_MAX_N): the last line of
/// defence, past the executive's own back-off at that force, holds 10 % above it (the margin
/// the safety tests allow, less their 2 N).
pub fn cycle_limiter(force_max_n: f64) -> LimiterConfig {
    LimiterConfig {
        max_contact_force_n: limiter_force_n(force_max_n),
        ..LimiterConfig::default()
    }
}

/// The limiter's contact-force limit for FORCE_MAX_N.
pub fn limiter_force_n(force_max_n: f64) -> f64 {
    1.1 * force_max_n.max(1.0)
}

impl Operator {
    fn emit(reports: &tokio::sync::mpsc::Sender<Report>) -> impl FnMut(Report) + '_ {
        move |r| {
            if reports.try_send(r).is_err() {
                log::debug!("a report to the component was dropped (queue full)");
            }
        }
    }
}

impl Commander<AnyController> for Operator {
    fn command(&mut self, t_s: f64, cmd: &mut Command) -> bool {
        if *self.stop.borrow() {
            return false;
        }
        let now = std::time::Instant::now();
        let vehicle = self.rt.vehicle.borrow().predicted(now);
        let age = vehicle.attitude_age(now).map(|a| a.as_secs_f64());
        let force_max = f64::from(self.rt.params.borrow().get("FORCE_MAX_N"));
        if force_max.is_finite() {
            self.exec.set_force_max_n(force_max);
        }
        cmd.max_contact_force_n = force_max.is_finite().then(|| limiter_force_n(force_max));
        {
            let mut emit = Self::emit(&self.rt.reports);
            while let Ok(req) = self.rt.requests.try_recv() {
                if let Some(at) = req.received {
                    self.setpoint_queue.record(at.elapsed());
                    if self.setpoint_pending.replace(at).is_some() {
                        self.setpoints_superseded += 1;
                    }
                }
                self.exec.on_request(req, t_s, &vehicle, &mut emit);
            }
            let obs = Observed {
                t_s,
                fresh: self.fresh,
                q: &self.q,
                qd: &self.qd,
                current_a: &self.current_a,
                torque_nm: &self.torque_nm,
                torque_setpoint_nm: self.torque_setpoint_nm.as_ref(),
                limit_flags: &self.limit_flags,
                cycle_fault: self.cycle_fault,
                force_estimate_n: self.force_estimate,
                guard: self.guard,
                force_source: self.force_source,
                period_s: self.period_s,
                deadline_misses: self.deadline_misses,
                compute_s: self.compute_s,
            };
            self.exec
                .update(&obs, &vehicle, age, &mut self.order, &mut emit);
        }
        let mut telemetry = *self.exec.telemetry();
        let [jitter, compute, bus, latency] = self.p99_s;
        telemetry.timing.jitter_p99_s = jitter;
        telemetry.timing.compute_p99_s = compute;
        telemetry.timing.bus_p99_s = bus;
        telemetry.timing.setpoint_latency_p99_s = latency;
        self.rt.telemetry.send_replace(telemetry);
        cmd.active = self.order.active;
        cmd.setpoint = self.order.setpoint;
        cmd.jaw = self.order.jaw;
        cmd.vehicle = self.order.vehicle;
        cmd.tare_sensor = false;
        if self.exec.take_tare_request() {
            if self.has_sensor {
                cmd.tare_sensor = true;
            } else {
                log::info!("tare: the observer tares its offset by itself while out of contact")
            }
        }
        true
    }

    fn replace_law(&mut self) -> Option<AnyController> {
        let kind = self.exec.take_law_request()?;
        let params = self.rt.params.borrow().clone();
        match self.law.build(lib_kind(kind), &self.q, &params) {
            Ok(law) => {
                log::info!("law: {} from the next cycle", law_summary(&law));
                self.exec.law_changed(kind);
                Some(law)
            }
            Err(e) => {
                log::warn!("law: cannot build {e}; keeping the current one");
                let _ = self.rt.reports.try_send(Report {
                    ticket: 0,
                    progress: Progress::Failed(format!("cannot build the {} law", kind.as_str())),
                });
                None
            }
        }
    }

    fn observe(&mut self, t_s: f64, report: &CycleReport<'_, AnyController>) {
        let st = report.step;
        self.fresh = st.link_ok && st.fresh;
        if self.fresh {
            self.q = *report.q;
            self.qd = *report.qd;
            self.current_a = *report.current_a;
            self.torque_nm = *report.torque_measured_nm;
        }
        match report.commanded {
            Some((tau, flags)) => {
                // velocity commands: no torque setpoint (NaN in MANIPULATOR_JOINTS)
                self.torque_setpoint_nm = report.commanded_velocity.is_none().then_some(*tau);
                self.limit_flags = *flags;
            }
            None => {
                self.torque_setpoint_nm = None;
                self.limit_flags = [0; crate::joints::MAX_JOINTS];
            }
        }
        self.cycle_fault = st.fault.map(|f| match f {
            Fault::DeviceFlags { .. } => fault_bits::DEVICE,
            Fault::LinkLost | Fault::Stale => fault_bits::BUS_TIMEOUT,
        });
        self.force_estimate = report.output.force_estimate_n;
        self.guard = report.guard.copied();
        self.force_source = report.output.force_source.map(wrench_source);
        self.period_s = report.period_s;
        self.deadline_misses = report.stats.deadline_misses;
        self.compute_s = report.compute_s;
        // the first write after a streamed setpoint carries the command made from it
        if let (Some(at), Some(written)) = (self.setpoint_pending, report.written_at) {
            self.setpoint_latency
                .record(written.saturating_duration_since(at));
            self.setpoint_pending = None;
        }
        if t_s >= self.next_p99_s {
            self.next_p99_s = t_s + 0.1;
            let tm = report.timing;
            self.p99_s = [
                tm.jitter.p99_us(),
                tm.compute.p99_us(),
                tm.bus.p99_us(),
                self.setpoint_latency.p99_us(),
            ]
            .map(|us| us as f32 * 1e-6);
        }
        if t_s >= self.next_timing_log_s {
            if self.next_timing_log_s > 0.0 {
                log::debug!(
                    "timing: {} | setpoint to arm write {}",
                    report.timing.summary(),
                    self.setpoint_latency.brief()
                );
                log::debug!(
                    "vehicle motion: {}",
                    self.rt.vehicle.borrow().summary(std::time::Instant::now())
                );
            }
            self.next_timing_log_s = t_s + TIMING_LOG_EVERY_S;
        }
        self.blackbox.push(CycleRecord {
            t_s,
            period_s: report.period_s,
            link_ok: st.link_ok,
            fresh: st.fresh,
            controlled: st.controlled,
            fault: match st.fault {
                None => 0,
                Some(Fault::LinkLost) => 1,
                Some(Fault::Stale) => 2,
                Some(Fault::DeviceFlags { .. }) => 3,
            },
            q: *report.q,
            torque_nm: report.output.torque_nm,
        });
        if let (Some(f), Some(dir)) = (st.entered, &self.log_dir) {
            // rare: the copy and the file are made off the cycle, on a thread of their own
            let records = self.blackbox.to_vec();
            let path = dir.join(format!(
                "blackbox-{}.csv",
                super::recorder::unix_us() / 1000
            ));
            log::warn!(
                "black box: {f}: the last {} cycles to {}",
                records.len(),
                path.display()
            );
            std::thread::spawn(move || {
                if let Err(e) = std::fs::create_dir_all(path.parent().unwrap_or(Path::new(".")))
                    .and_then(|()| write_csv(&path, &records))
                {
                    log::warn!("black box: writing {} failed: {e}", path.display());
                }
            });
        }
        if !self.ready_sent && report.step.link_ok {
            self.notifier.ready();
            self.ready_sent = true;
        }
        if let Some(every) = self.notifier.watchdog_every() {
            if t_s >= self.next_watchdog_s {
                self.notifier.watchdog();
                self.next_watchdog_s = t_s + every.as_secs_f64();
            }
        }
    }
}

/// The cycle's period: CTRL_PERIOD_S (`param_period_s`, a parameter a ground station may
/// set; 0: unset) over `runtime.period_s`, never shorter than one cycle on the wire
/// (`bus_period_s`, measured with its margin); with neither, the wire's pace, at most 200 Hz.
pub(crate) fn choose_period(cfg: &Config, param_period_s: f64, bus_period_s: f64) -> f64 {
    let configured = if param_period_s > 0.0 {
        Some(param_period_s)
    } else {
        cfg.runtime.period_s
    };
    match configured {
        // a period the wire cannot carry would miss every deadline (and the overrun
        // failsafe would hold the arm for good): run at the wire's pace instead, and say so
        Some(p) if bus_period_s > p => {
            log::warn!(
                "the configured period {p} s ({:.0} Hz) is shorter than one cycle on {}, {:.1} ms: \
                 running at {:.1} Hz",
                1.0 / p,
                cfg.bus.endpoint(),
                bus_period_s / 1.15 * 1e3,
                1.0 / bus_period_s
            );
            bus_period_s
        }
        Some(p) => p,
        None => bus_period_s.max(0.005),
    }
}

/// The cycle's thread: open the bus (retrying until `stop`), measure it, run the cycle until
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
        .map_err(|e| ProgramError::Other(format!("cannot start the cycle's runtime: {e}")))?;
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
    runtime.block_on(async move {
        let port = cfg.bus.endpoint();
        let bus_err = |source| ProgramError::Bus {
            port: port.clone(),
            source,
        };
        // a port that is not there: said in the log and to the ground station (the
        // component's STATUSTEXT) at once and every few seconds, until it opens
        let mut warn = crate::link::endpoint::WarnEvery::new(BUS_WARN_EVERY);
        let mut bus = loop {
            match Driver::open(&cfg.bus).await {
                Ok(b) => {
                    if rt.bus.send_replace(None).is_some() {
                        log::info!("arm bus {}: open", cfg.bus.endpoint());
                    }
                    break b;
                }
                Err(e) => {
                    let why = format!(
                        "arm bus {}: {e}; retrying every {} s",
                        cfg.bus.endpoint(),
                        BUS_RETRY.as_secs()
                    );
                    if warn.due(std::time::Instant::now()) {
                        log::warn!("{why}");
                    }
                    rt.bus.send_replace(Some(why));
                    if *stop.borrow() {
                        return Err(bus_err(e));
                    }
                    tokio::time::sleep(BUS_RETRY).await;
                }
            }
        };
        let devices = bus.identify().await.map_err(bus_err)?;
        log::info!(
            "arm: {} devices on {}: {}",
            devices.len(),
            cfg.bus.endpoint(),
            devices
                .iter()
                .map(|d| format!("{}={}", d.joint, d.device_id))
                .collect::<Vec<_>>()
                .join(" ")
        );
        let mut map = cfg.joint_map.clone();
        log::info!(
            "arm: torque interface {}",
            map.torque_interface().describe()
        );
        let n = map.dof();
        // what one cycle costs on this wire: ten cycles of reads and position commands at the
        // measured positions (the arm stays where it is)
        bus.set_mode(ArmMode::Enabled).await.map_err(bus_err)?;
        let probe = match &opts.clock {
            Some(clock) => probe_bus_period(&mut bus, &**clock, map.bus_len()).await,
            None => probe_bus_period(&mut bus, &MonotonicClock::new(), map.bus_len()).await,
        };
        bus.set_mode(cfg.bus.safe_mode).await.map_err(bus_err)?;
        let bus_period_s = probe.map_err(bus_err)?.as_secs_f64() * 1.15;
        // CTRL_PERIOD_S (a parameter a ground station may set) over runtime.period_s
        let period_s = choose_period(
            &cfg,
            f64::from(rt.params.borrow().get("CTRL_PERIOD_S")),
            bus_period_s,
        );
        // the safe state: standby until enabled
        bus.set_mode(cfg.bus.safe_mode).await.map_err(bus_err)?;
        log::info!("cycle: {:.1} Hz", 1.0 / period_s);
        let params = to_model::model_params(&cfg.arm, cfg.water.density_kg_m3)
            .map_err(|e| ProgramError::Other(format!("{}: {e}", cfg.arm_file.display())))?;
        let model = Model::new(&params)?;
        let mut state = ArmState::default();
        bus.read_state(&mut state).await.map_err(bus_err)?;
        let (mut q0, mut qd, mut ia) = (JointVec::zeros(n), JointVec::zeros(n), JointVec::zeros(n));
        map.model_state(&state, &mut q0, &mut qd, &mut ia);
        let limits = map.model_limits();
        // the wrist sensor when the driver reads it with every cycle (BPL over UDP with
        // force_torque); else the sensorless momentum observer
        let streamed = cfg.bus.force_torque && cfg.bus.transport == Transport::Udp;
        let source = match cfg.runtime.force_source {
            ForceSourceChoice::Auto if streamed => ForceSource::Sensor,
            ForceSourceChoice::Auto | ForceSourceChoice::Observer => ForceSource::Observer,
            ForceSourceChoice::Residual => ForceSource::Residual,
            ForceSourceChoice::Sensor if streamed => ForceSource::Sensor,
            ForceSourceChoice::Sensor => {
                return Err(ProgramError::Other(format!(
                    "{}: runtime.force_source = \"sensor\" needs the wrist sensor read with \
                     every cycle: bus.transport = \"udp\" and bus.force_torque = true",
                    cfg.file.display()
                )))
            }
        };
        let use_sensor = source == ForceSource::Sensor;
        let mut force = ForceConfig::with_source(source);
        force.static_friction_nm = to_model::static_friction_nm(&cfg.arm, &params);
        force.stiction_hold = cfg.runtime.stiction_rule;
        // over UDP a reading is taken after the command sent with its request reached the arm
        force.torque_delay_s = cfg.runtime.torque_delay_s.unwrap_or_else(|| {
            default_torque_delay_s(if cfg.bus.transport == Transport::Udp {
                UDP_SAMPLE_AFTER_COMMAND_S
            } else {
                0.0
            })
        });
        if let Some(v) = cfg.runtime.friction_velocity_rad_s {
            force.friction_velocity_rad_s = v;
        }
        if let Some(bw) = &cfg.runtime.observer_bandwidth_rad_s {
            for k in 0..n {
                if let Some(b) = bw.get(k, n) {
                    force.observer.bandwidth_rad_s[k] = b;
                }
            }
        }
        // the force limit's own estimate: the sensor as read, or the observer, untared
        let guard = ForceGuard::new(
            Model::new(&params)?,
            ForceConfig {
                source: if use_sensor {
                    ForceSource::Sensor
                } else {
                    ForceSource::Observer
                },
                stiction_hold: true,
                ..force
            },
            if cfg.calibration_file.is_some() {
                GuardMargins::CALIBRATED
            } else {
                GuardMargins::UNCALIBRATED
            },
        );
        let inputs = LawInputs {
            params: params.clone(),
            period_s,
            limits,
            force,
            reads_late: cfg.bus.transport == Transport::Udp,
        };
        log::info!(
            "contact force: {}",
            match source {
                ForceSource::Sensor => "the wrist force/torque sensor, every cycle",
                ForceSource::Observer => "the momentum observer (sensorless)",
                ForceSource::Residual => "the torque residual (sensorless)",
            }
        );
        match &cfg.calibration_file {
            Some(f) => log::info!(
                "arm: torque constants and friction from the calibration {}",
                f.display()
            ),
            None if source != ForceSource::Sensor => log::info!(
                "arm: torque constants and friction as the arm file gives them: a calibration \
                 of this arm (`mavarm calibrate`, then `[arm] calibration`) sharpens the \
                 sensorless force estimate"
            ),
            None => {}
        }
        let kind =
            LinkKind::from_number(rt.params.borrow().get("CTRL_KIND")).unwrap_or(LinkKind::Smc);
        let params_now = rt.params.borrow().clone();
        let law = inputs
            .build(lib_kind(kind), &q0, &params_now)
            .map_err(|e| ProgramError::Other(format!("the control law: {e}")))?;
        log::info!("law: {}", kind.as_str());
        let t_body_base = to_model::mount_pose(&cfg.arm);
        let exec_cfg = ExecConfig {
            limits,
            jaw_range_m: map.jaw().and_then(|j| j.limits.position_range()),
            stow_q: cfg
                .runtime
                .stow_rad
                .as_deref()
                .and_then(JointVec::from_slice),
            t_body_base,
            force_max_n: f64::from(rt.params.borrow().get("FORCE_MAX_N")),
            joint_speed_rad_s: 0.4,
            tool_speed_m_s: 0.1,
            orientation: n >= 6,
            overrun_hold_fraction: cfg.supervisor.overrun_hold_fraction,
            safe_mode_holds: cfg.bus.safe_mode == crate::joints::ArmMode::Hold,
        };
        let mut exec = Executive::new(model, exec_cfg, kind);
        let mut cycle = Cycle::new(
            map,
            law,
            CycleConfig {
                safe_mode: cfg.bus.safe_mode,
                supervisor: {
                    let mut s = cfg.supervisor.clone();
                    let stale = f64::from(params_now.get("CTRL_STALE_S"));
                    if stale > 0.0 {
                        s.stale_grace_s = stale;
                    }
                    s
                },
                t_body_base,
                limiter: cycle_limiter(f64::from(params_now.get("FORCE_MAX_N"))),
            },
        )
        .with_model(Model::new(&params)?)
        .with_guard(guard)
        .in_standby();
        if use_sensor {
            let o = cfg.bus.force_torque_origin_tool_m;
            cycle = cycle.with_sensor(SensorPath::new(
                nalgebra::Isometry3::translation(o[0], o[1], o[2]),
                true,
            ));
        }
        if opts.hold_on_start {
            exec.enable_when_ready();
        }
        let mut operator = Operator {
            exec,
            rt,
            stop,
            law: inputs,
            order: Order {
                active: false,
                setpoint: Setpoint::hold(q0),
                jaw: JointCommand::None,
                vehicle: VehicleMotion::default(),
            },
            fresh: true,
            q: q0,
            qd: JointVec::zeros(n),
            current_a: JointVec::zeros(n),
            torque_nm: JointVec::zeros(n),
            torque_setpoint_nm: None,
            limit_flags: [0; crate::joints::MAX_JOINTS],
            cycle_fault: None,
            force_estimate: None,
            guard: None,
            force_source: None,
            period_s: 0.0,
            deadline_misses: 0,
            compute_s: 0.0,
            setpoint_pending: None,
            setpoint_latency: Histogram::new(),
            setpoint_queue: Histogram::new(),
            setpoints_superseded: 0,
            p99_s: [0.0; 4],
            next_p99_s: 0.0,
            next_timing_log_s: 0.0,
            notifier: Notifier::from_env(),
            next_watchdog_s: 0.0,
            ready_sent: false,
            blackbox: BlackBox::new(),
            log_dir: cfg.runtime.log_dir.clone(),
            has_sensor: use_sensor,
        };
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
        let attitude_messages = operator.rt.vehicle.borrow().attitude_count;
        log::info!(
            "vehicle motion: {}",
            operator
                .rt
                .vehicle
                .borrow()
                .summary(std::time::Instant::now())
        );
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
        let mut last = *operator.exec.telemetry();
        last.state = crate::link::telemetry::ArmState::Standby;
        operator.rt.telemetry.send_replace(last);
        operator.notifier.stopping();
        Ok(Summary {
            stats,
            period_s,
            reconnects: bus.stats().reconnects,
            attitude_messages,
            timing: *cycle.timing(),
            setpoint_latency: operator.setpoint_latency,
            setpoint_queue: operator.setpoint_queue,
            setpoints_superseded: operator.setpoints_superseded,
        })
    })
}

/// The configured connections with their signing keys read.
fn link_specs(m: &crate::config::MavlinkConfig) -> Result<Vec<endpoint::LinkSpec>, ProgramError> {
    let mut out = Vec::new();
    for (i, c) in m.connections.iter().enumerate() {
        let signing = match c.link() {
            Some(l) => match &l.signing_key_file {
                Some(k) => {
                    let key = crate::link::signing::SigningKey::load(k).map_err(|e| {
                        ProgramError::Other(format!(
                            "mavlink.connections[{i}].signing_key_file: {e}"
                        ))
                    })?;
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
    let (component_side, rt) = channels(64);
    let component = ComponentConfig {
        system_id: cfg.mavlink.system_id,
        component_id: cfg.mavlink.component_id,
        param_file: cfg.runtime.param_file.clone(),
        autopilot: Some((cfg.mavlink.system_id, 1)),
        allowed_system_ids: cfg.mavlink.allowed_system_ids.clone(),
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
        .map_err(|e| ProgramError::Other(format!("MAVLink: {e}")))?;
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
        .map_err(|e| ProgramError::Other(format!("cannot start the cycle's thread: {e}")))?;
    let out = tokio::task::spawn_blocking(move || cycle.join())
        .await
        .map_err(|e| ProgramError::Other(format!("the cycle's thread: {e}")))?
        .map_err(|_| ProgramError::Other("the cycle's thread panicked".into()))?;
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
mod tests {
    use super::*;
    use crate::link::params::index_of;
    use crate::model::sample::bravo_like;

    /// SMC_ROBUST = 1 makes the next smc super-twisting, SMC_ACTUATION = 1 velocity-resolved;
    /// 0 keeps the boundary layer and torques.
    #[test]
    fn the_robust_term_and_actuation_parameters_reach_the_law() {
        let inputs = LawInputs {
            params: bravo_like(),
            period_s: 0.005,
            limits: [JointLimits::default(); MAX_JOINTS],
            force: ForceConfig::default(),
            reads_late: false,
        };
        let q = JointVec::zeros(6);
        let gains = |p: &ParamValues| match inputs.build(ControllerKind::Smc, &q, p) {
            Ok(AnyController::Smc(s)) => *s.gains(),
            _ => panic!("no smc"),
        };
        let mut p = ParamValues::default();
        assert_eq!(gains(&p).robust, RobustLaw::BoundaryLayer);
        assert_eq!(gains(&p).actuation, Actuation::Torque);
        let i = index_of("SMC_ROBUST").expect("SMC_ROBUST in the table");
        p.0[i] = 1.0;
        assert_eq!(gains(&p).robust, RobustLaw::SuperTwisting);
        let law = inputs.build(ControllerKind::Smc, &q, &p).unwrap();
        assert_eq!(law_summary(&law), "smc (super-twisting robust term)");
        let mut p = ParamValues::default();
        let i = index_of("SMC_ACTUATION").expect("SMC_ACTUATION in the table");
        p.0[i] = 1.0;
        assert_eq!(gains(&p).actuation, Actuation::Velocity);
        let law = inputs.build(ControllerKind::Smc, &q, &p).unwrap();
        assert_eq!(
            law_summary(&law),
            "smc (velocity-resolved, boundary layer robust term)"
        );
    }

    /// SMC_BREAKAWAY: 1 (the default) pulses the breakaway where the bus reads the joints a
    /// cycle late (UDP) and gives it every cycle otherwise; 2 every cycle; 0 never.
    #[test]
    fn the_breakaway_is_pulsed_where_the_readings_come_a_cycle_late() {
        let i = index_of("SMC_BREAKAWAY").expect("SMC_BREAKAWAY in the table");
        let q = JointVec::zeros(6);
        let gains = |reads_late: bool, v: f32| {
            let inputs = LawInputs {
                params: bravo_like(),
                period_s: 0.005,
                limits: [JointLimits::default(); MAX_JOINTS],
                force: ForceConfig::default(),
                reads_late,
            };
            let mut p = ParamValues::default();
            p.0[i] = v;
            match inputs.build(ControllerKind::Smc, &q, &p) {
                Ok(AnyController::Smc(s)) => *s.gains(),
                _ => panic!("no smc"),
            }
        };
        let default = ParamValues::default().get("SMC_BREAKAWAY");
        assert_eq!(default, 1.0);
        assert!(gains(true, default).breakaway_pulsed);
        assert!(!gains(false, default).breakaway_pulsed);
        assert!(!gains(true, 2.0).breakaway_pulsed);
        assert!(gains(true, 2.0).breakaway_velocity_rad_s > 0.0);
        assert_eq!(gains(true, 0.0).breakaway_velocity_rad_s, 0.0);
    }

    /// The parameters the laws are built from are the ones a PARAM_SET rebuilds the law for
    /// (`Applies::Law`): a gain the component took as live would change nothing.
    #[test]
    fn the_laws_parameters_are_the_ones_that_rebuild_the_law() {
        use crate::link::params::{Applies, PARAMS};
        let base = ParamValues::default();
        for (i, def) in PARAMS.iter().enumerate() {
            let mut p = base.clone();
            p.0[i] = if def.max != def.default {
                def.max
            } else {
                def.min
            };
            let read = [false, true]
                .iter()
                .any(|late| tuning(&p, *late) != tuning(&base, *late));
            assert_eq!(
                read,
                Applies::of(def.id) == Applies::Law,
                "{}: read by the laws: {read}, Applies {:?}",
                def.id,
                Applies::of(def.id)
            );
        }
    }

    /// A second taker of the same arm is refused, naming the arm and the holder; the lock is
    /// free again once dropped; another arm is another lock. Serial (a symlink and its target
    /// are one arm) and UDP (keyed by the arm's endpoint).
    #[test]
    fn a_second_taker_of_the_same_arm_is_refused_until_the_first_lets_go() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let dir = std::env::temp_dir().join(format!("mavarm-lock-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let udp = Config::load(&root.join("config/sitl-udp.toml")).expect("sitl-udp.toml");
        let first = lock_arm(&udp, Some(&dir)).expect("the first takes the arm");
        let err = lock_arm(&udp, Some(&dir)).expect_err("the second is refused");
        let msg = err.to_string();
        assert!(msg.contains("udp://127.0.0.1:6789"), "{msg}");
        assert!(
            msg.contains(&format!("process {}", std::process::id())),
            "{msg}"
        );
        let mut other = udp.clone();
        other.bus.address = Some("127.0.0.1:6790".into());
        let _other = lock_arm(&other, Some(&dir)).expect("another arm, another lock");
        drop(first);
        let _again = lock_arm(&udp, Some(&dir)).expect("free once the first let go");

        let mut serial = Config::load(&root.join("config/sitl.toml")).expect("sitl.toml");
        let dev = dir.join("ttyFAKE");
        std::fs::write(&dev, b"").unwrap();
        let link = dir.join("arm-link");
        std::os::unix::fs::symlink(&dev, &link).unwrap();
        serial.bus.port = dev.display().to_string();
        let _held = lock_arm(&serial, Some(&dir)).expect("the serial arm");
        serial.bus.port = link.display().to_string();
        let err = lock_arm(&serial, Some(&dir)).expect_err("the same device by its symlink");
        assert!(err.to_string().contains("is in use by process"), "{err}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
