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
use crate::config::{to_model, Config};
use crate::control::{JointPd, JointPdGains, Setpoint};
use crate::joints::{ArmMode, ArmState, JointCommand, JointVec};
use crate::link::vehicle::{LinkIdentity, VehicleLink, VehicleMotion};
use crate::model::{Model, ModelError};

use super::blackbox::{write_csv, BlackBox, CycleRecord};
use super::clock::MonotonicClock;
use super::cycle::{
    probe_bus_period, run, Command, Commander, Cycle, CycleConfig, CycleReport, CycleStats,
};
use super::notify::Notifier;
use super::supervisor::Fault;

/// Why the program stopped short.
#[derive(Debug, thiserror::Error)]
pub enum ProgramError {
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

/// What the operator (through MAVLink) asks of the arm; the cycle reads the latest.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Intent {
    /// Control the arm (hold or move); false: standby.
    pub enabled: bool,
    /// Joint targets, model order; `None`: hold where the arm was when it was enabled.
    pub joints: Option<JointVec>,
    /// The jaws' target position, m.
    pub jaw_m: Option<f64>,
}

/// What the run did.
#[derive(Debug, Clone, Copy)]
pub struct Summary {
    pub stats: CycleStats,
    pub period_s: f64,
}

/// The cycle's commander on the vehicle: the latest intent and vehicle motion, a stop flag.
struct IntentCommander {
    intent: watch::Receiver<Intent>,
    vehicle: watch::Receiver<VehicleMotion>,
    stop: watch::Receiver<bool>,
    /// Where the arm is held when enabled without joint targets (set at each enable).
    hold_q: Option<JointVec>,
    measured: JointVec,
    notifier: Notifier,
    next_watchdog_s: f64,
    ready_sent: bool,
    /// The last 10 s of cycles at 200 Hz, written to `log_dir` when a fault fires.
    blackbox: BlackBox<2000>,
    log_dir: Option<PathBuf>,
}

impl Commander for IntentCommander {
    fn command(&mut self, _t_s: f64, cmd: &mut Command) -> bool {
        if *self.stop.borrow() {
            return false;
        }
        let intent = *self.intent.borrow();
        cmd.vehicle = *self.vehicle.borrow();
        cmd.active = intent.enabled;
        if !intent.enabled {
            self.hold_q = None;
            cmd.setpoint = Setpoint::hold(self.measured);
            return true;
        }
        let q = match intent.joints {
            Some(q) if q.len() == self.measured.len() => q,
            _ => *self.hold_q.get_or_insert(self.measured),
        };
        cmd.setpoint = Setpoint::hold(q);
        cmd.jaw = intent
            .jaw_m
            .map(JointCommand::Position)
            .unwrap_or(JointCommand::None);
        true
    }

    fn observe(&mut self, t_s: f64, report: &CycleReport<'_>) {
        let st = report.step;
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
        if report.step.link_ok && report.step.fresh {
            self.measured = *report.q;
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

/// The cycle's thread: open the bus (retrying until `stop`), measure it, run the cycle until
/// `stop`, leave the arm in its safe mode.
fn cycle_thread(
    cfg: Config,
    intent: watch::Receiver<Intent>,
    vehicle: watch::Receiver<VehicleMotion>,
    stop: watch::Receiver<bool>,
) -> Result<Summary, ProgramError> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| ProgramError::Other(format!("cannot start the cycle's runtime: {e}")))?;
    rt.block_on(async move {
        let port = cfg.bus.port.clone();
        let bus_err = |source| ProgramError::Bus {
            port: port.clone(),
            source,
        };
        let mut warned = false;
        let mut bus = loop {
            match Driver::open(&cfg.bus).await {
                Ok(b) => break b,
                Err(e) => {
                    if !warned {
                        log::warn!("arm bus {}: {e}; retrying every second", cfg.bus.port);
                        warned = true;
                    }
                    if *stop.borrow() {
                        return Err(bus_err(e));
                    }
                    tokio::time::sleep(Duration::from_secs(1)).await;
                }
            }
        };
        let devices = bus.identify().await.map_err(bus_err)?;
        log::info!(
            "arm: {} devices on {}: {}",
            devices.len(),
            cfg.bus.port,
            devices
                .iter()
                .map(|d| format!("{}={}", d.joint, d.device_id))
                .collect::<Vec<_>>()
                .join(" ")
        );
        let map = cfg.joint_map.clone();
        let n = map.dof();
        let period_s = match cfg.runtime.period_s {
            Some(p) => p,
            None => {
                // what one cycle costs on this wire: ten cycles of reads and position commands
                // at the measured positions (the arm stays where it is)
                bus.set_mode(ArmMode::Enabled).await.map_err(bus_err)?;
                let probe = probe_bus_period(&mut bus, map.bus_len()).await;
                bus.set_mode(cfg.bus.safe_mode).await.map_err(bus_err)?;
                (probe.map_err(bus_err)?.as_secs_f64() * 1.15).max(0.005)
            }
        };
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
        let gains =
            JointPdGains::for_period(&model, &mut model.workspace(), &q0, &limits[..n], period_s)?;
        let law = JointPd::new(&params, gains)?;
        let mut cycle = Cycle::new(
            map,
            law,
            CycleConfig {
                safe_mode: cfg.bus.safe_mode,
                supervisor: cfg.supervisor.clone(),
                t_body_base: to_model::mount_pose(&cfg.arm),
            },
        )
        .in_standby();
        let mut commander = IntentCommander {
            intent,
            vehicle,
            stop,
            hold_q: None,
            measured: q0,
            notifier: Notifier::from_env(),
            next_watchdog_s: 0.0,
            ready_sent: false,
            blackbox: BlackBox::new(),
            log_dir: cfg.runtime.log_dir.clone(),
        };
        let clock = MonotonicClock::new();
        let stats = run(&mut cycle, &mut bus, &clock, period_s, &mut commander).await;
        commander.notifier.stopping();
        Ok(Summary { stats, period_s })
    })
}

/// Keep one vehicle link up (reconnecting every second) until `stop`.
async fn vehicle_link_task(
    address: String,
    id: LinkIdentity,
    tx: watch::Sender<VehicleMotion>,
    mut stop: watch::Receiver<bool>,
) {
    let tx = Arc::new(tx);
    let mut warned = false;
    loop {
        if *stop.borrow() {
            return;
        }
        match VehicleLink::connect(&address, id.clone()).await {
            Ok(link) => {
                log::info!("MAVLink: connected to {address}");
                warned = false;
                let (fwd_tx, mut fwd_rx) = watch::channel(VehicleMotion::default());
                let run = tokio::spawn(link.run(fwd_tx, stop.clone()));
                loop {
                    tokio::select! {
                        c = fwd_rx.changed() => {
                            if c.is_err() { break; }
                            let m = *fwd_rx.borrow();
                            let _ = tx.send(m);
                        }
                        _ = stop.changed() => {
                            if *stop.borrow() { break; }
                        }
                    }
                }
                let _ = run.await;
            }
            Err(e) => {
                if !warned {
                    log::warn!("MAVLink: {e}; retrying every second");
                    warned = true;
                }
                tokio::select! {
                    _ = tokio::time::sleep(Duration::from_secs(1)) => {}
                    _ = stop.changed() => {}
                }
            }
        }
    }
}

/// Run mavarm with `cfg` until `stop` turns true. `intent` is what the operator asks (the
/// MAVLink component publishes it; a caller without one keeps the arm in standby).
pub async fn run_program(
    cfg: &Config,
    intent: watch::Receiver<Intent>,
    stop: watch::Receiver<bool>,
) -> Result<Summary, ProgramError> {
    let (vm_tx, vm_rx) = watch::channel(VehicleMotion::default());
    let id = LinkIdentity {
        system_id: cfg.mavlink.system_id,
        component_id: cfg.mavlink.component_id,
        ..LinkIdentity::default()
    };
    let link = tokio::spawn(vehicle_link_task(
        cfg.mavlink.connections[0].clone(),
        id,
        vm_tx,
        stop.clone(),
    ));
    let cfg_c = cfg.clone();
    let stop_c = stop.clone();
    let cycle = std::thread::Builder::new()
        .name("cycle".into())
        .spawn(move || cycle_thread(cfg_c, intent, vm_rx, stop_c))
        .map_err(|e| ProgramError::Other(format!("cannot start the cycle's thread: {e}")))?;
    let out = tokio::task::spawn_blocking(move || cycle.join())
        .await
        .map_err(|e| ProgramError::Other(format!("the cycle's thread: {e}")))?
        .map_err(|_| ProgramError::Other("the cycle's thread panicked".into()))?;
    let _ = tokio::time::timeout(Duration::from_secs(2), link).await;
    out
}
