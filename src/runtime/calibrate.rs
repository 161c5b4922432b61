//! `mavarm calibrate`: the free-motion identification of the arm's torque constants and
//! friction ([`crate::identify`]) on the real arm, through the same cycle, limiter
//! and supervisor as `mavarm run`.
//!
//! The arm sweeps every joint about the pose it is in (strokes sized to its position and
//! velocity limits, fades in and out), tracked by the computed-torque law on the arm file's
//! model as shipped (a calibration already named in the config is left out: a new one is made
//! against the arm file). Every controlled cycle feeds the identifier; a skipped cycle breaks
//! its windows. The vehicle must be still (on the bottom, in a tank or on a stand with the arm
//! in water): no vehicle motion is read, the base is taken at rest and level, as mounted.
//!
//! A fault (the supervisor's: a stale joint, a lost bus, a limit), a stop request, or an
//! unexpected contact ends the sweep with the arm in its safe mode and nothing written. The
//! contact guard is the momentum observer on the arm file's model: its residual on a joint is
//! the external torque plus the model's error, and past the joint's guard (its breakaway
//! torque plus a margin, [`guard_limit_nm`]) the arm has hit something; with a wrist sensor,
//! also a change of its force reading past [`SENSOR_GUARD_N`].

use tokio::sync::watch;

use crate::arm::{ArmBus, Driver};
use crate::config::{to_model, CalibrationFile, Config};
use crate::control::observer::{MomentumObserver, ObserverGains};
use crate::control::{AnyController, BuildOptions, ControllerKind, ForceConfig, Setpoint};
use crate::identify::{
    Excitation, ExcitationConfig, Identifier, IdentifierConfig, JointCalibration,
};
use crate::joints::{ArmMode, ArmState, JointCommand, JointVec};
use crate::link::params::ParamStore;
use crate::model::{Model, ModelParams, Workspace, MAX_DOF};

use super::clock::MonotonicClock;
use super::cycle::{probe_bus_period, run, Command, Commander, Cycle, CycleConfig, CycleReport};
use super::program::{choose_period, cycle_limiter, tuning, ProgramError};

/// How `mavarm calibrate` runs (by default: the library's sweep and fit, plan only).
#[derive(Debug, Clone, Copy, Default)]
pub struct CalibrateOptions {
    /// The sweep; its duration is the run's.
    pub excitation: ExcitationConfig,
    pub identifier: IdentifierConfig,
    /// Move the arm (false: read its pose, plan the sweep and stop there).
    pub go: bool,
    /// The contact guard's margin over each joint's breakaway torque, N·m
    /// ([`GUARD_MARGIN_NM`] if none).
    pub guard_margin_nm: Option<f64>,
}

/// What a calibration found (or, without `go`, planned).
#[derive(Debug, Clone)]
pub struct CalibrateOutcome {
    /// The joints' names, model order.
    pub names: Vec<String>,
    /// Each joint's half-stroke, rad (0: no room to sweep it).
    pub amplitude_rad: Vec<f64>,
    /// The pose swept about, rad.
    pub center_rad: Vec<f64>,
    pub period_s: f64,
    pub duration_s: f64,
    /// The fit, per joint (none without `go`).
    pub fit: Option<Vec<JointCalibration>>,
    /// The calibration file of the identified joints (none without `go`).
    pub file: Option<CalibrationFile>,
    /// Cycles run, and of those the ones the law controlled.
    pub cycles: u64,
    pub controlled: u64,
    /// The contact guard's largest residual per joint over the sweep, N·m, and its bound.
    pub guard_peak_nm: Vec<f64>,
    pub guard_limit_nm: Vec<f64>,
    /// The wrist sensor's largest force change over the sweep, N, if the arm has one.
    pub sensor_peak_n: Option<f64>,
}

/// A joint's contact guard, N·m: its breakaway torque (or 1.5 times its Coulomb friction where
/// the arm file gives none), the model error a sticking joint leaves in the residual, plus
/// `margin_nm`.
pub fn guard_limit_nm(static_friction_nm: f64, coulomb_nm: f64, margin_nm: f64) -> f64 {
    let stick = if static_friction_nm > 0.0 {
        static_friction_nm
    } else {
        1.5 * coulomb_nm
    };
    stick.max(0.0) + margin_nm.max(0.0)
}

/// The contact guard's margin over a joint's breakaway torque by default, N·m (the simulated
/// Bravo 7's free-motion residual stays 4.5 N·m or more below its guards with it).
pub const GUARD_MARGIN_NM: f64 = 6.0;

/// The wrist sensor's guard, N: a change of the force reading from its value at the sweep's
/// start larger than this is a contact (the jaw's weight in water turning with the wrist
/// moves the reading by a few newtons).
pub const SENSOR_GUARD_N: f64 = 20.0;

/// The sweep as a [`Commander`]: the excitation's targets, the identifier fed, the contact
/// guard watching.
struct Sweep {
    excitation: Excitation,
    identifier: Identifier,
    model: Model,
    ws: Workspace,
    guard: MomentumObserver,
    guard_limit: [f64; MAX_DOF],
    guard_peak: [f64; MAX_DOF],
    /// The wrist sensor's force at the sweep's start (its tare), and its largest change since.
    sensor_tare: Option<[f64; 3]>,
    sensor_peak_n: Option<f64>,
    names: Vec<String>,
    n: usize,
    stop: watch::Receiver<bool>,
    t0: Option<f64>,
    next_log_s: f64,
    /// Why the sweep ended early.
    ended: Option<String>,
    cycles: u64,
    controlled: u64,
}

/// How often the sweep logs its progress, s.
const PROGRESS_EVERY_S: f64 = 10.0;

impl Commander<AnyController> for Sweep {
    fn command(&mut self, t_s: f64, cmd: &mut Command) -> bool {
        if *self.stop.borrow() {
            self.ended
                .get_or_insert_with(|| "stopped by a signal".into());
            return false;
        }
        if self.ended.is_some() {
            return false;
        }
        let t0 = *self.t0.get_or_insert(t_s);
        let t = t_s - t0;
        if t > self.excitation.duration_s() {
            return false;
        }
        let mut q = JointVec::zeros(self.n);
        let mut qd = JointVec::zeros(self.n);
        self.excitation.sample(t, &mut q, &mut qd);
        cmd.active = true;
        cmd.setpoint = Setpoint {
            qd,
            ..Setpoint::hold(q)
        };
        cmd.jaw = JointCommand::None;
        cmd.tare_sensor = false;
        true
    }

    fn observe(&mut self, t_s: f64, report: &CycleReport<'_, AnyController>) {
        self.cycles += 1;
        if let Some(f) = report.step.fault {
            self.ended
                .get_or_insert_with(|| format!("the arm faulted: {f}"));
            return;
        }
        if !report.step.controlled {
            self.identifier.break_windows();
            return;
        }
        self.controlled += 1;
        let n = self.n;
        let t = t_s - self.t0.unwrap_or(t_s);
        if let Some(why) = self.watch_contact(t, report) {
            self.ended.get_or_insert(why);
            return;
        }
        if let Err(e) = self.identifier.push(
            &report.q[..n],
            &report.qd[..n],
            &report.torque_measured_nm[..n],
            report.base,
            report.period_s,
        ) {
            self.ended
                .get_or_insert_with(|| format!("the identification: {e}"));
        }
        if t >= self.next_log_s {
            self.next_log_s += PROGRESS_EVERY_S;
            log::info!(
                "calibration: {t:.0}/{:.0} s, windows per joint {:?}",
                self.excitation.duration_s(),
                self.identifier.windows()
            );
        }
    }
}

/// The observer's first second, s: its residual settles from the sweep's start.
const GUARD_SETTLE_S: f64 = 1.0;

impl Sweep {
    /// The contact guard on this cycle: why the sweep must stop, if it must.
    fn watch_contact(&mut self, t: f64, report: &CycleReport<'_, AnyController>) -> Option<String> {
        let n = self.n;
        if let Err(e) = self.guard.update(
            &self.model,
            &mut self.ws,
            &report.q[..n],
            &report.qd[..n],
            &report.torque_measured_nm[..n],
            report.base,
            report.period_s,
        ) {
            return Some(format!("the contact guard's model: {e}"));
        }
        if let Some(w) = report.force_torque {
            let tare = *self.sensor_tare.get_or_insert(w.force_n);
            let change = (0..3)
                .map(|k| (w.force_n[k] - tare[k]).powi(2))
                .sum::<f64>()
                .sqrt();
            let peak = self.sensor_peak_n.get_or_insert(0.0);
            *peak = peak.max(change);
            if change > SENSOR_GUARD_N {
                return Some(format!(
                    "unexpected contact: the wrist sensor's force changed by {change:.1} N since \
                     the sweep's start (its guard is {SENSOR_GUARD_N:.0} N); clear the strokes \
                     the plan prints"
                ));
            }
        }
        for (i, r) in self.guard.residual().iter().enumerate().take(n) {
            if t >= GUARD_SETTLE_S {
                self.guard_peak[i] = self.guard_peak[i].max(r.abs());
            }
            if t >= GUARD_SETTLE_S && r.abs() > self.guard_limit[i] {
                return Some(format!(
                    "unexpected contact: joint {} feels {:.1} N·m from outside (its guard is {:.1} N·m); \
                     clear the strokes the plan prints (if nothing touched the arm, its friction is \
                     far from the arm file's: a larger --guard-margin-nm lets the sweep measure it)",
                    self.names.get(i).map_or("?", String::as_str),
                    r,
                    self.guard_limit[i]
                ));
            }
        }
        None
    }
}

/// Calibrate the arm of `cfg` (load it with [`Config::load_calibrated`]`(file, false)`): open
/// its bus, plan the sweep about its pose, and with `opts.go` run it and identify. Runs on the
/// caller's thread (the cycle blocks the last 2 ms before each deadline): give it a runtime of
/// its own.
pub async fn calibrate(
    cfg: &Config,
    opts: &CalibrateOptions,
    stop: watch::Receiver<bool>,
) -> Result<CalibrateOutcome, ProgramError> {
    let port = cfg.bus.endpoint();
    let bus_err = |source| ProgramError::Bus {
        port: port.clone(),
        source,
    };
    let mut bus = Driver::open(&cfg.bus).await.map_err(bus_err)?;
    let devices = bus.identify().await.map_err(bus_err)?;
    log::info!("arm: {} devices on {}", devices.len(), cfg.bus.endpoint());
    let mut map = cfg.joint_map.clone();
    let n = map.dof();
    let params = super::program::arm_model(cfg)?;
    let model = Model::new(&params)?;
    let names: Vec<String> = params.joints.iter().map(|j| j.name.clone()).collect();
    let limits = map.model_limits();
    let mut state = ArmState::default();
    bus.read_state(&mut state).await.map_err(bus_err)?;
    let (mut q0, mut qd0, mut ia) = (JointVec::zeros(n), JointVec::zeros(n), JointVec::zeros(n));
    map.model_state(&state, &mut q0, &mut qd0, &mut ia);
    let bad = ProgramError::Calibration;
    let excitation = Excitation::new(&q0, &limits[..n], &opts.excitation).map_err(bad)?;
    let identifier = Identifier::new(&model, opts.identifier).map_err(bad)?;
    let params_store = load_params(cfg);
    // what one cycle costs on this wire, the arm held where it is
    bus.set_mode(ArmMode::Enabled).await.map_err(bus_err)?;
    let probe = probe_bus_period(&mut bus, &MonotonicClock::new(), map.bus_len()).await;
    bus.set_mode(cfg.bus.safe_mode).await.map_err(bus_err)?;
    let bus_period_s = probe.map_err(bus_err)?.as_secs_f64() * 1.15;
    let period_s = choose_period(
        cfg,
        f64::from(params_store.get("CTRL_PERIOD_S")),
        bus_period_s,
    );
    let mut outcome = CalibrateOutcome {
        names,
        amplitude_rad: excitation.amplitude_rad().to_vec(),
        center_rad: q0.to_vec(),
        period_s,
        duration_s: excitation.duration_s(),
        fit: None,
        file: None,
        cycles: 0,
        controlled: 0,
        guard_peak_nm: Vec::new(),
        guard_limit_nm: Vec::new(),
        sensor_peak_n: None,
    };
    if !opts.go {
        return Ok(outcome);
    }
    let law = AnyController::build(
        ControllerKind::Ctpd,
        &params,
        &BuildOptions {
            period_s,
            limits: &limits[..n],
            q_ref: &q0,
            force: ForceConfig::default(),
            // (the computed-torque law has no breakaway rule: the bus's latency does not matter)
            tuning: tuning(params_store.values(), false),
        },
    )
    .map_err(ProgramError::CalibrationLaw)?;
    let mut cycle = Cycle::new(
        map,
        law,
        CycleConfig {
            safe_mode: cfg.bus.safe_mode,
            supervisor: cfg.supervisor.clone(),
            t_body_base: to_model::mount_pose(&cfg.arm),
            limiter: cycle_limiter(f64::from(params_store.get("FORCE_MAX_N"))),
        },
    )
    .with_model(Model::new(&params)?)
    .in_standby();
    let guard_limit = guard_limits(cfg, &params, n, opts);
    let mut sweep = Sweep {
        excitation,
        identifier,
        ws: model.workspace(),
        model,
        guard: MomentumObserver::new(n, ObserverGains::default()),
        guard_limit,
        guard_peak: [0.0; MAX_DOF],
        sensor_tare: None,
        sensor_peak_n: None,
        names: outcome.names.clone(),
        n,
        stop,
        t0: None,
        next_log_s: PROGRESS_EVERY_S,
        ended: None,
        cycles: 0,
        controlled: 0,
    };
    log::info!(
        "calibration: {:.0} s sweep at {:.1} Hz",
        outcome.duration_s,
        1.0 / period_s
    );
    run(
        &mut cycle,
        &mut bus,
        &MonotonicClock::new(),
        period_s,
        &mut sweep,
    )
    .await;
    outcome.cycles = sweep.cycles;
    outcome.controlled = sweep.controlled;
    outcome.guard_peak_nm = sweep.guard_peak[..n].to_vec();
    outcome.guard_limit_nm = sweep.guard_limit[..n].to_vec();
    outcome.sensor_peak_n = sweep.sensor_peak_n;
    log_guards(&outcome);
    if let Some(why) = sweep.ended {
        return Err(ProgramError::CalibrationEnded {
            cycles: sweep.cycles,
            why,
            safe_mode: cfg.bus.safe_mode,
        });
    }
    let fit = sweep.identifier.solve();
    let told = crate::identify::identifiability(&fit, &outcome.names);
    for line in &told {
        log::info!("calibration: {line}");
    }
    let note = format!(
        "{}\n{}",
        sweep_note(cfg, &outcome, &sweep, period_s),
        told.join("\n")
    );
    outcome.file = Some(CalibrationFile::from_fit(
        &cfg.arm.name,
        &outcome.names,
        &fit,
        &note,
    ));
    outcome.fit = Some(fit);
    Ok(outcome)
}

/// The parameters as `[runtime].param_file` keeps them (the defaults without one).
fn load_params(cfg: &Config) -> ParamStore {
    match &cfg.runtime.param_file {
        Some(p) => {
            let (s, warnings) = ParamStore::load(p);
            for w in warnings {
                log::warn!("{w}");
            }
            s
        }
        None => ParamStore::in_memory(),
    }
}

/// Each joint's contact guard during the sweep, N·m: its stiction and Coulomb friction plus
/// the margin.
fn guard_limits(
    cfg: &Config,
    params: &ModelParams,
    n: usize,
    opts: &CalibrateOptions,
) -> [f64; MAX_DOF] {
    let stiction = to_model::static_friction_nm(&cfg.arm, params);
    let mut guard_limit = [0.0; MAX_DOF];
    for (i, j) in params.joints.iter().enumerate().take(n) {
        guard_limit[i] = guard_limit_nm(
            stiction[i],
            j.friction_coulomb,
            opts.guard_margin_nm.unwrap_or(GUARD_MARGIN_NM),
        );
    }
    guard_limit
}

/// What the guards saw over the sweep, in the log.
fn log_guards(outcome: &CalibrateOutcome) {
    let tenths = |v: &[f64]| {
        v.iter()
            .map(|r| (r * 10.0).round() / 10.0)
            .collect::<Vec<_>>()
    };
    log::info!(
        "calibration: the contact guard's largest residual per joint {:?} N·m (guards {:?})",
        tenths(&outcome.guard_peak_nm),
        tenths(&outcome.guard_limit_nm)
    );
    if let Some(f) = outcome.sensor_peak_n {
        log::info!(
            "calibration: the wrist sensor's largest force change {f:.1} N (guard {SENSOR_GUARD_N:.0} N)"
        );
    }
}

/// The calibration file's note: how, where and about which pose the sweep ran.
fn sweep_note(cfg: &Config, outcome: &CalibrateOutcome, sweep: &Sweep, period_s: f64) -> String {
    format!(
        "mavarm calibrate: {:.0} s sweep at {:.1} Hz about q = {:?} rad ({} of {} cycles controlled), \
         bus {}, water {} kg/m³",
        outcome.duration_s,
        1.0 / period_s,
        outcome
            .center_rad
            .iter()
            .map(|q| (q * 1000.0).round() / 1000.0)
            .collect::<Vec<_>>(),
        sweep.controlled,
        sweep.cycles,
        cfg.bus.endpoint(),
        cfg.water.density_kg_m3
    )
}
