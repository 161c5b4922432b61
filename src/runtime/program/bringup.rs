//! Bringing the arm up for `mavarm run`: the bus opened (retried until it is there), the
//! devices named, one cycle on the wire measured for the period, the force source and the
//! force guard chosen, the law built, the executive and the cycle made. The arm stays in its
//! safe mode throughout, except for the ten probe cycles that hold it where it is.

use tokio::sync::watch;

use crate::arm::{ArmBus, BusError, Driver};
use crate::config::{to_model, Config, ForceSourceChoice, JointMap, Transport};
use crate::control::guard::{ForceGuard, GuardMargins};
use crate::control::observer::{default_torque_delay_s, UDP_SAMPLE_AFTER_COMMAND_S};
use crate::control::{AnyController, ControllerKind, ForceConfig, ForceSource};
use crate::joints::{ArmMode, ArmState, JointLimits, JointVec, MAX_JOINTS};
use crate::link::RuntimeSide;
use crate::model::{Model, ModelParams};

use super::super::clock::{Clock, MonotonicClock};
use super::super::cycle::{probe_bus_period, Cycle, CycleConfig, SensorPath};
use super::super::executive::{ExecConfig, Executive};
use super::operator::Operator;
use super::tuning::{choose_period, cycle_limiter, LawInputs};
use super::{arm_model, ProgramError, RunOptions, BUS_RETRY, BUS_WARN_EVERY};

/// What the run starts from.
pub(super) struct Ready {
    pub(super) bus: Driver,
    pub(super) cycle: Cycle<AnyController>,
    pub(super) operator: Operator,
    pub(super) period_s: f64,
}

/// The arm brought up on `cfg.bus`, in standby, with the cycle and its commander.
pub(super) async fn bring_up(
    cfg: &Config,
    rt: RuntimeSide,
    stop: watch::Receiver<bool>,
    opts: &RunOptions,
) -> Result<Ready, ProgramError> {
    let port = cfg.bus.endpoint();
    let bus_err = |source| ProgramError::Bus {
        port: port.clone(),
        source,
    };
    let mut bus = open_bus(cfg, &rt, &stop).await?;
    name_devices(&mut bus, cfg).await.map_err(bus_err)?;
    let mut map = cfg.joint_map.clone();
    log::info!(
        "arm: torque interface {}",
        map.torque_interface().describe()
    );
    let n = map.dof();
    let period_s = measure_period(&mut bus, cfg, &map, &rt, opts.clock.as_deref())
        .await
        .map_err(bus_err)?;
    log::info!("cycle: {:.1} Hz", 1.0 / period_s);
    let params = arm_model(cfg)?;
    let model = Model::new(&params)?;
    let mut state = ArmState::default();
    bus.read_state(&mut state).await.map_err(bus_err)?;
    let (mut q0, mut qd, mut ia) = (JointVec::zeros(n), JointVec::zeros(n), JointVec::zeros(n));
    map.model_state(&state, &mut q0, &mut qd, &mut ia);
    let limits = map.model_limits();
    let (source, force) = force_config(cfg, &params, n)?;
    let use_sensor = source == ForceSource::Sensor;
    let guard = force_guard(cfg, &params, force, use_sensor)?;
    let inputs = LawInputs {
        params: params.clone(),
        period_s,
        limits,
        force,
        reads_late: cfg.bus.transport == Transport::Udp,
    };
    log_force_source(cfg, source);
    for (warn, text) in startup_news(
        cfg,
        source,
        f64::from(rt.params.borrow().get("BASE_STILL")) >= 0.5,
    ) {
        tell(&rt, warn, text);
    }
    let kind = ControllerKind::from_number(rt.params.borrow().get("CTRL_KIND"))
        .unwrap_or(ControllerKind::Smc);
    let params_now = rt.params.borrow().clone();
    let law = inputs.build(kind, &q0, &params_now)?;
    log::info!("law: {}", kind.as_str());
    let t_body_base = to_model::mount_pose(&cfg.arm);
    let force_max_n = f64::from(params_now.get("FORCE_MAX_N"));
    let exec_cfg = exec_config(cfg, &map, limits, t_body_base, force_max_n);
    let mut exec = Executive::new(model, exec_cfg, kind);
    let mut supervisor = cfg.supervisor.clone();
    let stale = f64::from(params_now.get("CTRL_STALE_S"));
    if stale > 0.0 {
        supervisor.stale_grace_s = stale;
    }
    let mut cycle = Cycle::new(
        map,
        law,
        CycleConfig {
            safe_mode: cfg.bus.safe_mode,
            supervisor,
            t_body_base,
            limiter: cycle_limiter(force_max_n),
        },
    )
    .with_model(Model::new(&params)?)
    .with_guard(guard)
    .in_standby();
    if let Some(v) = &cfg.vehicle {
        cycle = cycle.with_keepout(keepout(v, &params, t_body_base)?);
    }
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
    let log_dir = cfg.runtime.log_dir.clone();
    let operator = Operator::new(exec, rt, stop, inputs, q0, log_dir, use_sensor)
        .with_base_still(cfg.runtime.base_still);
    Ok(Ready {
        bus,
        cycle,
        operator,
        period_s,
    })
}

/// The keep-out checks of the arm `params` mounted at `t_body_base` on vehicle `v` (link pairs
/// already within the margin at the zero pose left out), announced in the log.
fn keepout(
    v: &crate::config::vehicle::VehicleFile,
    params: &ModelParams,
    t_body_base: nalgebra::Isometry3<f64>,
) -> Result<crate::control::keepout::Keepout, ProgramError> {
    let model = Model::new(params)?;
    let mut ws = model.workspace();
    model.forward_kinematics(&vec![0.0; model.dof()], &mut ws)?;
    let zero: Vec<_> = (0..model.dof()).map(|i| ws.body_pose(i)).collect();
    let volumes = v.volumes();
    let k = crate::control::keepout::Keepout::new(
        params,
        &volumes,
        &t_body_base,
        1,
        &zero,
        v.keepout_config(),
    )?;
    let (vp, sp) = k.pair_counts();
    log::info!(
        "keep-out: {} ({} volumes; {vp} link-volume and {sp} link-link pairs checked)",
        v.name,
        volumes.len()
    );
    Ok(k)
}

/// The arm's bus, tried every [`BUS_RETRY`] until it opens: a port that is not there is said
/// in the log and to the ground station (the component's STATUSTEXT) at once and every few
/// seconds. Gives up, with the last error, once `stop` is set.
async fn open_bus(
    cfg: &Config,
    rt: &RuntimeSide,
    stop: &watch::Receiver<bool>,
) -> Result<Driver, ProgramError> {
    let mut warn = crate::link::endpoint::WarnEvery::new(BUS_WARN_EVERY);
    loop {
        match Driver::open(&cfg.bus).await {
            Ok(b) => {
                if rt.bus.send_replace(None).is_some() {
                    log::info!("arm bus {}: open", cfg.bus.endpoint());
                }
                return Ok(b);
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
                    return Err(ProgramError::Bus {
                        port: cfg.bus.endpoint(),
                        source: e,
                    });
                }
                tokio::time::sleep(BUS_RETRY).await;
            }
        }
    }
}

/// The devices on the bus, in the log.
async fn name_devices(bus: &mut Driver, cfg: &Config) -> Result<(), BusError> {
    let devices = bus.identify().await?;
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
    Ok(())
}

/// The cycle's period ([`choose_period`]) from what one cycle costs on this wire: ten cycles
/// of reads and position commands at the measured positions (the arm stays where it is),
/// timed on `clock` (none: the machine's), with a 15 % margin. The arm is left in its safe
/// mode.
async fn measure_period(
    bus: &mut Driver,
    cfg: &Config,
    map: &JointMap,
    rt: &RuntimeSide,
    clock: Option<&dyn Clock>,
) -> Result<f64, BusError> {
    bus.set_mode(ArmMode::Enabled).await?;
    let probe = match clock {
        Some(clock) => probe_bus_period(bus, clock, map.bus_len()).await,
        None => probe_bus_period(bus, &MonotonicClock::new(), map.bus_len()).await,
    };
    bus.set_mode(cfg.bus.safe_mode).await?;
    let bus_period_s = probe?.as_secs_f64() * 1.15;
    // CTRL_PERIOD_S (a parameter a ground station may set) over runtime.period_s
    let period_s = choose_period(
        cfg,
        f64::from(rt.params.borrow().get("CTRL_PERIOD_S")),
        bus_period_s,
    );
    // the safe state: standby until enabled
    bus.set_mode(cfg.bus.safe_mode).await?;
    Ok(period_s)
}

/// The contact force's source and the estimators' configuration: the wrist sensor when the
/// driver reads it with every cycle (BPL over UDP with force_torque), else the sensorless
/// momentum observer (or the residual, if asked for).
fn force_config(
    cfg: &Config,
    params: &ModelParams,
    n: usize,
) -> Result<(ForceSource, ForceConfig), ProgramError> {
    let streamed = cfg.bus.force_torque && cfg.bus.transport == Transport::Udp;
    let source = match cfg.runtime.force_source {
        ForceSourceChoice::Auto if streamed => ForceSource::Sensor,
        ForceSourceChoice::Auto | ForceSourceChoice::Observer => ForceSource::Observer,
        ForceSourceChoice::Residual => ForceSource::Residual,
        ForceSourceChoice::Sensor if streamed => ForceSource::Sensor,
        ForceSourceChoice::Sensor => {
            return Err(ProgramError::SensorNotStreamed {
                file: cfg.file.clone(),
            })
        }
    };
    let mut force = ForceConfig::with_source(source);
    force.static_friction_nm = to_model::static_friction_nm(&cfg.arm, params);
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
    Ok((source, force))
}

/// The force limit's own estimate: the sensor as read, or the observer, untared; its margins
/// tighter on a calibrated arm.
fn force_guard(
    cfg: &Config,
    params: &ModelParams,
    force: ForceConfig,
    use_sensor: bool,
) -> Result<ForceGuard, ProgramError> {
    Ok(ForceGuard::new(
        Model::new(params)?,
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
    ))
}

/// Where the contact force comes from, and where the torque constants do, in the log.
fn log_force_source(cfg: &Config, source: ForceSource) {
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
}

/// The executive's configuration for this arm.
fn exec_config(
    cfg: &Config,
    map: &JointMap,
    limits: [JointLimits; MAX_JOINTS],
    t_body_base: nalgebra::Isometry3<f64>,
    force_max_n: f64,
) -> ExecConfig {
    ExecConfig {
        limits,
        jaw_range_m: map.jaw().and_then(|j| j.limits.position_range()),
        grip: match (
            map.jaw().and_then(|j| j.limits.position_range()),
            &cfg.arm.jaw,
        ) {
            (Some((closed, open)), Some(j)) => Some(crate::task::GripConfig::new(
                closed,
                open,
                j.grip_current_a(),
                j.current_max_a,
                j.velocity_max_m_s,
            )),
            _ => None,
        },
        stow_q: cfg
            .runtime
            .stow_rad
            .as_deref()
            .and_then(JointVec::from_slice),
        t_body_base,
        force_max_n,
        joint_speed_rad_s: 0.4,
        tool_speed_m_s: 0.1,
        orientation: map.dof() >= 6,
        overrun_hold_fraction: cfg.supervisor.overrun_hold_fraction,
        safe_mode_holds: cfg.bus.safe_mode == ArmMode::Hold,
    }
}

/// What the run starts with and without, each item with whether a pilot should be warned:
/// the force source, the calibration, and whether the base is stated still (`base_still`:
/// `runtime.base_still` or the BASE_STILL parameter). The autopilot's is said once it had a
/// few seconds to be heard ([`autopilot_news`]).
pub(super) fn startup_news(
    cfg: &Config,
    source: ForceSource,
    base_still_param: bool,
) -> Vec<(bool, String)> {
    let mut news = vec![(
        false,
        format!(
            "start: contact force from {}",
            match source {
                ForceSource::Sensor => "the wrist force/torque sensor",
                ForceSource::Observer => "the momentum observer (sensorless)",
                ForceSource::Residual => "the torque residual (sensorless)",
            }
        ),
    )];
    news.push(match &cfg.calibration_file {
        Some(f) => (false, format!("start: calibration {} applied", f.display())),
        None => (
            source != ForceSource::Sensor,
            "start: no calibration applied (the arm file's torque constants and friction)"
                .to_owned(),
        ),
    });
    news.push(if cfg.runtime.base_still || base_still_param {
        (
            false,
            "start: base stated still (BASE_STILL): contact motion from the joints alone".to_owned(),
        )
    } else {
        (
            false,
            "start: base not stated still (BASE_STILL 0): contact motion needs the vehicle's velocity"
                .to_owned(),
        )
    });
    news
}

/// How long the run waits for the autopilot before it says whether it heard one, s.
pub(super) const AUTOPILOT_WAIT_S: f64 = 3.0;

/// Whether the autopilot was heard (its attitude) and with it the vehicle's velocity, once
/// [`AUTOPILOT_WAIT_S`] has passed: what that means for the vehicle compensation, and whether
/// to warn (no autopilot and no statement that the base is still).
pub(super) fn autopilot_news(heard: bool, velocity: bool, base_still: bool) -> (bool, String) {
    match (heard, velocity) {
        (true, true) => (
            false,
            "start: autopilot heard: vehicle compensation on (attitude, rates, velocity)"
                .to_owned(),
        ),
        (true, false) => (
            !base_still,
            "start: autopilot heard without the vehicle's velocity: vehicle compensation on, \
             contact motion against the earth unknown"
                .to_owned(),
        ),
        (false, _) => (
            !base_still,
            format!(
                "start: no autopilot heard in {AUTOPILOT_WAIT_S:.0} s: vehicle compensation off \
                 (the base taken at rest)"
            ),
        ),
    }
}

/// One piece of start-up news in the log and to the ground station (a STATUSTEXT: at warning
/// severity when `warn`, else info).
pub(super) fn tell(rt: &RuntimeSide, warn: bool, text: String) {
    if warn {
        log::warn!("{text}");
    } else {
        log::info!("{text}");
    }
    let progress = if warn {
        crate::task::Progress::Failed(text)
    } else {
        crate::task::Progress::Note(text)
    };
    let _ = rt.reports.try_send(crate::task::Report {
        ticket: 0,
        progress,
    });
}

#[cfg(test)]
mod news_tests {
    use super::*;

    /// Start-up says what it has and lacks: the force source, the calibration or its
    /// absence (a warning when sensorless), the base's statement; and after the wait, the
    /// autopilot or its absence (a warning unless the base is stated still).
    #[test]
    fn start_up_says_what_it_has_and_lacks() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let mut cfg = Config::load(&root.join("config/sitl.toml")).expect("sitl.toml");
        cfg.calibration_file = None;
        let news = startup_news(&cfg, ForceSource::Observer, false);
        let text =
            |n: &[(bool, String)], what: &str| n.iter().find(|(_, t)| t.contains(what)).cloned();
        assert_eq!(
            text(&news, "contact force").map(|(w, _)| w),
            Some(false),
            "{news:?}"
        );
        assert!(text(&news, "momentum observer").is_some(), "{news:?}");
        assert_eq!(text(&news, "no calibration").map(|(w, _)| w), Some(true));
        assert!(text(&news, "not stated still").is_some(), "{news:?}");
        // with the sensor, a missing calibration is no warning; stated still by the parameter
        let news = startup_news(&cfg, ForceSource::Sensor, true);
        assert_eq!(text(&news, "no calibration").map(|(w, _)| w), Some(false));
        assert!(
            text(&news, "stated still (BASE_STILL)").is_some(),
            "{news:?}"
        );
        cfg.calibration_file = Some("cal.toml".into());
        let news = startup_news(&cfg, ForceSource::Observer, false);
        assert!(
            text(&news, "calibration cal.toml applied").is_some(),
            "{news:?}"
        );
        // the autopilot
        let (warn, t) = autopilot_news(false, false, false);
        assert!(
            warn && t.contains("no autopilot") && t.contains("compensation off"),
            "{t}"
        );
        assert!(
            !autopilot_news(false, false, true).0,
            "the base stated still"
        );
        let (warn, t) = autopilot_news(true, true, false);
        assert!(!warn && t.contains("compensation on"), "{t}");
        assert!(autopilot_news(true, false, false).0);
    }
}
