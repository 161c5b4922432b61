//! `mavarm-sitl demo`: the simulated vehicle + arm and a controller that reaches them only
//! through the arm's serial protocol (the library's driver on the pty) and MAVLink (the
//! library's vehicle link through the hub), for a whole scenario, then the report.
//!
//! Until mavarm's own control law and runtime exist, the controller here is the simulator's
//! built-in joint hold (PD + gravity/buoyancy compensation from the nominal model, tool
//! targets by IK). It says so in its output and in the report's `controller` field.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use tokio::sync::watch;

use mavarm::arm::{ArmBus, ArmMode, ArmState, Driver, JointCommand, MAX_JOINTS};
use mavarm::config::{to_model, ArmFile};
use mavarm::link::vehicle::{LinkIdentity, VehicleLink, VehicleMotion};
use mavarm::model::{Model, MAX_DOF};

use crate::hold::HoldController;
use crate::hub::HubConfig;
use crate::report::{self, RunMeta};
use crate::scenario::Scenario;
use crate::system::{ControllerNote, SimSystem, SystemOptions};
use crate::targets::PhaseTracker;

/// What the report calls the controller that ran.
pub const HOLD_CONTROLLER: &str =
    "sitl-joint-hold (built-in placeholder: mavarm's control law is not built yet)";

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
}

/// Statistics of the controller's cycle.
#[derive(Debug, Clone, Copy, Default)]
pub struct CycleStats {
    pub cycles: u64,
    pub stale_cycles: u64,
    pub bus_errors: u64,
    /// Faults answered with the safe mode (a lost link, stale joints, a device flag).
    pub faults: u64,
    /// Cycles spent in the safe mode.
    pub safe_cycles: u64,
    /// Reopens of the serial port by the driver.
    pub reconnects: u64,
    pub deadline_misses: u64,
    pub rate_hz: f64,
    pub attitude_messages: u64,
}

/// Why the arm went to its safe mode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fault {
    /// The serial link failed (the port vanished, a write or read error).
    LinkLost,
    /// Some joint's state was not refreshed for longer than the grace time.
    Stale,
    /// A device reported a hardware status flag (over-temperature, stall, ...).
    DeviceFlags { device_id: u8, flags: u32 },
}

impl std::fmt::Display for Fault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Fault::LinkLost => write!(f, "the arm's serial link is lost"),
            Fault::Stale => write!(f, "joint states are stale"),
            Fault::DeviceFlags { device_id, flags } => {
                write!(f, "device {device_id} reports hardware flags {flags:#010x}")
            }
        }
    }
}

/// What the controller does this cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// Compute and send commands.
    Control,
    /// Send nothing this cycle (a stale read inside the grace time).
    Skip,
    /// Put the arm in its safe mode now.
    Enter(Fault),
    /// Stay in the safe mode.
    Holding,
    /// The fault has cleared for long enough: enable the arm and control again.
    Resume,
}

/// The demo's fault policy, a stand-in for the runtime's supervisor: the configured safe mode
/// on a lost link, on joints stale for longer than `grace_s`, or on a device's hardware flag;
/// back to control after `resume_after` fresh cycles with no fault (stale blips shorter than
/// the grace time in between are tolerated, as they are while controlling). Pure: time comes
/// in as `t_s`.
#[derive(Debug, Clone)]
pub struct SafetyLatch {
    pub grace_s: f64,
    pub resume_after: u32,
    safe: Option<Fault>,
    stale_since: Option<f64>,
    clean: u32,
}

impl SafetyLatch {
    pub fn new(grace_s: f64, resume_after: u32) -> Self {
        Self {
            grace_s,
            resume_after,
            safe: None,
            stale_since: None,
            clean: 0,
        }
    }

    /// Hold the arm for `f` from now on, whatever the latch thought (e.g. enabling it again
    /// failed); the clean count starts again.
    pub fn hold(&mut self, f: Fault) {
        self.safe = Some(f);
        self.clean = 0;
    }

    /// The fault the arm is held for, if it is.
    pub fn fault(&self) -> Option<Fault> {
        self.safe
    }

    /// One cycle: was the link usable, were all joints fresh, does a device report a flag.
    pub fn assess(
        &mut self,
        t_s: f64,
        link_ok: bool,
        fresh: bool,
        flags: Option<(u8, u32)>,
    ) -> Verdict {
        if link_ok && fresh {
            self.stale_since = None;
        } else if link_ok {
            self.stale_since.get_or_insert(t_s);
        }
        let fault = if !link_ok {
            Some(Fault::LinkLost)
        } else if let Some((device_id, flags)) = flags {
            Some(Fault::DeviceFlags { device_id, flags })
        } else {
            match self.stale_since {
                Some(since) if t_s - since > self.grace_s => Some(Fault::Stale),
                _ => None,
            }
        };
        match (self.safe, fault) {
            (None, None) if fresh => Verdict::Control,
            (None, None) => Verdict::Skip,
            (None, Some(f)) => {
                self.safe = Some(f);
                self.clean = 0;
                Verdict::Enter(f)
            }
            (Some(cur), Some(f)) => {
                self.clean = 0;
                if f == cur {
                    Verdict::Holding
                } else {
                    // a new fault while held: said, and the safe mode asked for again
                    self.safe = Some(f);
                    Verdict::Enter(f)
                }
            }
            (Some(_), None) if fresh => {
                self.clean += 1;
                if self.clean >= self.resume_after {
                    self.safe = None;
                    self.clean = 0;
                    Verdict::Resume
                } else {
                    Verdict::Holding
                }
            }
            // a stale blip inside the grace time neither counts nor restarts the count
            (Some(_), None) => Verdict::Holding,
        }
    }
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

/// Joints may miss this long of reads before the arm is put in its safe mode, s.
const STALE_GRACE_S: f64 = 0.25;
/// Clean cycles in a row after a fault before the arm is controlled again.
const RESUME_AFTER: u32 = 5;
/// How often the devices' health (temperature, flags) is polled, simulated s.
const HEALTH_EVERY_S: f64 = 1.0;

/// Run the built-in joint hold against the system until `end_s` (simulated time).
async fn run_hold_controller(
    sys: &SimSystem,
    end_s: f64,
    mavlink_address: &str,
    progress_every_s: f64,
) -> Result<CycleStats, DemoError> {
    let scn = &sys.scenario;
    let arm: &ArmFile = &sys.arm_file;
    let n = sys.setup.nominal.joints.len();
    let bus_cfg = sys.bus_config();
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

    let n_bus = bus_cfg.joints.len();
    let model = Model::new(&sys.setup.nominal)?;
    let limits: Vec<Option<(f64, f64)>> = sys
        .setup
        .actuators
        .iter()
        .map(|a| a.position_limits_rad)
        .collect();
    let mut tracker = PhaseTracker::new(scn, model, limits)?;
    let t_body_base = to_model::mount_pose(arm);
    let r_body_base: UnitQuaternion<f64> = t_body_base.rotation;
    let origin = sys.base.world_origin_ned();

    // The configured rate, unless the bus cannot carry it: a few cycles that read the state and
    // command the arm to stay where it is measure what a cycle costs on this wire.
    let mut period = Duration::from_secs_f64(1.0 / scn.controller_rate_hz.max(1.0));
    let probe = probe_bus(&mut bus, n_bus).await?;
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
    let mut hold = HoldController::new(
        &sys.setup.nominal,
        &sys.setup.actuators,
        &scn.initial.joint_positions_rad,
        Some(gains_for_period(
            tracker.model(),
            &sys.setup.actuators,
            &scn.initial.joint_positions_rad,
            period.as_secs_f64(),
        )?),
    )?;
    let mut next = Instant::now();
    let mut state = ArmState::default();
    let mut commands = [JointCommand::None; MAX_JOINTS];
    let mut stats = CycleStats::default();
    let mut last = Instant::now();
    let started = Instant::now();
    let mut next_progress = progress_every_s;
    let mut q_meas = [0.0; MAX_DOF];
    let mut qd_meas = [0.0; MAX_DOF];
    let safe_mode = bus_cfg.safe_mode;
    let mut latch = SafetyLatch::new(STALE_GRACE_S, RESUME_AFTER);
    let mut safe_pending = false;
    let mut link_down = false;
    let mut flags: Option<(u8, u32)> = None;
    let mut next_health = 0.0;
    loop {
        let t = sys.now_s();
        if t >= end_s {
            break;
        }
        let link_ok = match bus.read_state(&mut state).await {
            Ok(()) => {
                if link_down {
                    log::info!("controller: the arm's serial link is back");
                    link_down = false;
                }
                true
            }
            Err(e) => {
                stats.bus_errors += 1;
                if !link_down {
                    log::warn!("controller: reading the arm failed: {e}");
                    link_down = true;
                }
                false
            }
        };
        // The devices' own flags, once a second (each poll costs a round of the bus).
        if link_ok && t >= next_health {
            next_health = t + HEALTH_EVERY_S;
            match bus.health().await {
                Ok(h) => {
                    flags = h
                        .devices
                        .iter()
                        .find(|d| d.hardware_flags != 0)
                        .map(|d| (d.device_id, d.hardware_flags));
                }
                Err(e) => log::debug!("controller: health poll failed: {e}"),
            }
        }
        let fresh = link_ok && state.joints()[..n].iter().all(|j| !j.stale);
        if link_ok && !fresh {
            stats.stale_cycles += 1;
        }
        let vm = *vm_rx.borrow();
        let t_wb = base_pose_from_link(&vm, &t_body_base, &origin);
        let target = tracker.update(scn, t, &t_wb)?;
        let mut control = false;
        match latch.assess(t, link_ok, fresh, flags) {
            Verdict::Control => control = true,
            Verdict::Skip => {}
            Verdict::Enter(f) => {
                stats.faults += 1;
                log::warn!("controller: {f}: arm to {safe_mode:?}");
                safe_pending = true;
            }
            Verdict::Holding => {}
            Verdict::Resume => match bus.set_mode(ArmMode::Enabled).await {
                Ok(()) => {
                    log::info!("controller: fault cleared, controlling again");
                    hold.reset();
                    control = true;
                }
                Err(e) => {
                    log::warn!("controller: could not enable the arm again: {e}");
                    latch.hold(Fault::LinkLost);
                    safe_pending = true;
                }
            },
        }
        if latch.fault().is_some() {
            stats.safe_cycles += 1;
            // Until the safe mode is known to be set (the link may be down), ask again.
            if safe_pending && link_ok {
                match bus.set_mode(safe_mode).await {
                    Ok(()) => safe_pending = false,
                    Err(e) => log::debug!("controller: safe mode not set yet: {e}"),
                }
            }
        }
        if control {
            for i in 0..n {
                q_meas[i] = state.joints[i].position;
                qd_meas[i] = state.joints[i].velocity;
            }
            hold.set_gravity_base(vm.base_motion(&r_body_base).gravity);
            let cur = hold.currents(t, &q_meas[..n], &qd_meas[..n], &target.q_rad[..n]);
            for i in 0..n {
                commands[i] = JointCommand::Current(cur[i]);
            }
            if n_bus > n {
                commands[n] = target
                    .jaw_m
                    .map(JointCommand::Position)
                    .unwrap_or(JointCommand::None);
            }
            if let Err(e) = bus.write(&commands[..n_bus]).await {
                stats.bus_errors += 1;
                log::warn!("controller: writing the arm failed: {e}");
            }
        }
        if !link_ok {
            // the driver reconnects with its own back-off; do not spin on a dead port
            tokio::time::sleep(period).await;
        }
        let now = Instant::now();
        let dt = now.duration_since(last).as_secs_f64();
        last = now;
        stats.cycles += 1;
        {
            let mut note = match sys.note.lock() {
                Ok(g) => g,
                Err(p) => p.into_inner(),
            };
            *note = ControllerNote {
                q_target_rad: target.q_rad,
                tool_target_m: target.tool_m.map(Into::into),
                force_estimate_n: None,
                cycle_period_s: Some(dt),
            };
        }
        if progress_every_s > 0.0 && t >= next_progress {
            next_progress += progress_every_s;
            let wall = started.elapsed().as_secs_f64();
            println!(
                "t = {t:6.1} s / {end_s:.1} s  phase {:<10}  cycle {:5.1} Hz  real-time factor {:.2}",
                scn.phase[target.phase].name,
                stats.cycles as f64 / wall.max(1e-9),
                sys.clock.real_time_factor(),
            );
        }
        next += period;
        let now = Instant::now();
        if next > now {
            tokio::time::sleep_until(next.into()).await;
        } else {
            if now.duration_since(next) > period {
                stats.deadline_misses += 1;
            }
            // a bus slower than the configured rate sets the pace: resynchronise
            next = now;
        }
    }
    stats.rate_hz = stats.cycles as f64 / started.elapsed().as_secs_f64().max(1e-9);
    stats.reconnects = bus.stats().reconnects;
    stats.attitude_messages = vm_rx.borrow().attitude_count;
    if let Err(e) = bus.set_mode(ArmMode::Hold).await {
        log::warn!("controller: could not leave the arm holding: {e}");
    }
    let _ = stop_tx.send(true);
    let _ = tokio::time::timeout(Duration::from_secs(2), link_task).await;
    Ok(stats)
}

/// Time one cycle of this bus: read the state, then command every joint to stay where it is
/// (a position command at the measured position), ten times.
async fn probe_bus(bus: &mut Driver, n_bus: usize) -> Result<Duration, DemoError> {
    const CYCLES: u32 = 10;
    let mut state = ArmState::default();
    let mut commands = [JointCommand::None; MAX_JOINTS];
    bus.read_state(&mut state).await?;
    let t0 = Instant::now();
    for _ in 0..CYCLES {
        bus.read_state(&mut state).await?;
        for (c, j) in commands[..n_bus].iter_mut().zip(state.joints()) {
            *c = if j.stale {
                JointCommand::None
            } else {
                JointCommand::Position(j.position)
            };
        }
        bus.write(&commands[..n_bus]).await?;
    }
    Ok(t0.elapsed() / CYCLES)
}

/// The hold's gains for a loop period T: the automatic ones (about 4 Hz), softened so that
/// each joint's closed loop stays well inside what a sampled loop with one period of delay
/// can carry: natural frequency ω ≤ 0.25/T and derivative gain kd ≤ 0.5·M_kk/T.
fn gains_for_period(
    model: &Model,
    actuators: &[crate::plant::ActuatorSpec],
    q_ref: &[f64],
    period_s: f64,
) -> Result<crate::hold::HoldGains, DemoError> {
    let mut ws = model.workspace();
    let mut g = HoldController::auto_gains(model, &mut ws, q_ref, actuators)?;
    let mut m = mavarm::model::JointMatrix::zeros();
    model.mass_matrix(q_ref, mavarm::model::Terms::all(), &mut ws, &mut m)?;
    let w_max = 0.25 / period_s;
    for k in 0..model.dof() {
        let mk = m[(k, k)].max(1e-4);
        let kp_max = mk * w_max * w_max;
        if g.kp[k] > kp_max {
            g.ki[k] *= kp_max / g.kp[k];
            g.kp[k] = kp_max;
        }
        g.kd[k] = g.kd[k]
            .min(2.0 * 0.8 * (g.kp[k] * mk).sqrt())
            .min(0.5 * mk / period_s);
    }
    Ok(g)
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
    let stats =
        run_hold_controller(&sys, end, &format!("tcpout:{tcp}"), opts.progress_every_s).await;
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
        stats.cycles, stats.rate_hz, stats.stale_cycles, stats.bus_errors, stats.deadline_misses, stats.attitude_messages
    );
    println!(
        "sim: {:.1} s simulated in {:.1} s (real-time factor {:.2})",
        sim_s, wall_s, rtf
    );
    println!(
        "controller: {} faults answered with the safe mode, {} cycles in it, {} reconnects of the serial port",
        stats.faults, stats.safe_cycles, stats.reconnects
    );
    let meta = RunMeta {
        controller: HOLD_CONTROLLER.into(),
        arm: arm_name,
        scenario: scn.name.clone(),
        seed: scn.seed,
        cycle_rate_hz: stats.rate_hz,
        deadline_misses: stats.deadline_misses,
        link: Some(report::LinkSummary {
            stale_cycles: stats.stale_cycles,
            bus_errors: stats.bus_errors,
            faults: stats.faults,
            safe_cycles: stats.safe_cycles,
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

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 0.02;

    #[test]
    fn fresh_cycles_are_controlled() {
        let mut l = SafetyLatch::new(0.25, 5);
        for k in 0..10 {
            assert_eq!(l.assess(k as f64 * DT, true, true, None), Verdict::Control);
        }
        assert_eq!(l.fault(), None);
    }

    #[test]
    fn a_short_stale_spell_is_skipped_a_long_one_holds_the_arm() {
        let mut l = SafetyLatch::new(0.25, 5);
        assert_eq!(l.assess(0.0, true, true, None), Verdict::Control);
        // 0.2 s of stale reads: inside the grace time, nothing is commanded
        for k in 1..=10 {
            assert_eq!(l.assess(k as f64 * DT, true, false, None), Verdict::Skip);
        }
        assert_eq!(l.assess(0.22, true, true, None), Verdict::Control);
        // stale from 0.24 s on: held once more than 0.25 s have passed
        let mut entered = None;
        for k in 12..40 {
            if let Verdict::Enter(f) = l.assess(k as f64 * DT, true, false, None) {
                entered = Some((k, f));
                break;
            }
        }
        let (k, f) = entered.expect("held");
        assert_eq!(f, Fault::Stale);
        let held_after = (k - 12) as f64 * DT;
        assert!(
            held_after > 0.25 && held_after <= 0.25 + 2.0 * DT,
            "{held_after}"
        );
        assert_eq!(l.fault(), Some(Fault::Stale));
    }

    #[test]
    fn a_lost_link_holds_at_once_and_resumes_after_clean_cycles() {
        let mut l = SafetyLatch::new(0.25, 5);
        assert_eq!(
            l.assess(0.0, false, false, None),
            Verdict::Enter(Fault::LinkLost)
        );
        assert_eq!(l.assess(DT, false, false, None), Verdict::Holding);
        // back: a stale blip does not count, a fault restarts the count
        for k in 2..5 {
            assert_eq!(l.assess(k as f64 * DT, true, true, None), Verdict::Holding);
        }
        assert_eq!(l.assess(5.0 * DT, true, false, None), Verdict::Holding);
        assert_eq!(l.assess(6.0 * DT, true, true, None), Verdict::Holding);
        assert_eq!(l.assess(7.0 * DT, false, false, None), Verdict::Holding);
        for k in 8..12 {
            assert_eq!(l.assess(k as f64 * DT, true, true, None), Verdict::Holding);
        }
        assert_eq!(l.assess(12.0 * DT, true, true, None), Verdict::Resume);
        assert_eq!(l.fault(), None);
        assert_eq!(l.assess(12.0 * DT, true, true, None), Verdict::Control);
    }

    #[test]
    fn a_new_fault_while_held_is_entered_again() {
        let mut l = SafetyLatch::new(0.0, 3);
        assert_eq!(l.assess(0.0, true, false, None), Verdict::Skip);
        assert_eq!(
            l.assess(DT, true, false, None),
            Verdict::Enter(Fault::Stale)
        );
        assert_eq!(l.assess(2.0 * DT, true, false, None), Verdict::Holding);
        assert_eq!(
            l.assess(3.0 * DT, false, false, None),
            Verdict::Enter(Fault::LinkLost)
        );
        assert_eq!(l.assess(4.0 * DT, false, false, None), Verdict::Holding);
        assert_eq!(l.fault(), Some(Fault::LinkLost));
    }

    #[test]
    fn a_failed_resume_holds_again() {
        let mut l = SafetyLatch::new(0.25, 1);
        assert_eq!(
            l.assess(0.0, false, false, None),
            Verdict::Enter(Fault::LinkLost)
        );
        assert_eq!(l.assess(DT, true, true, None), Verdict::Resume);
        l.hold(Fault::LinkLost);
        assert_eq!(l.fault(), Some(Fault::LinkLost));
        assert_eq!(l.assess(2.0 * DT, true, true, None), Verdict::Resume);
    }

    #[test]
    fn a_device_flag_holds_until_it_clears() {
        let mut l = SafetyLatch::new(0.25, 2);
        let flag = Some((3u8, 0x4u32));
        assert_eq!(
            l.assess(0.0, true, true, flag),
            Verdict::Enter(Fault::DeviceFlags {
                device_id: 3,
                flags: 4
            })
        );
        for k in 1..20 {
            assert_eq!(l.assess(k as f64 * DT, true, true, flag), Verdict::Holding);
        }
        assert_eq!(l.assess(0.5, true, true, None), Verdict::Holding);
        assert_eq!(l.assess(0.52, true, true, None), Verdict::Resume);
    }
}
