//! The control cycle: read the arm, let the supervisor judge, update the law, limit, write —
//! generic over the bus ([`ArmBus`]) and the clock ([`Clock`]), so the simulator runs exactly
//! the code that runs on the vehicle.
//!
//! [`Cycle::step`] is one cycle (its stages in `step`). [`run`] paces cycles on absolute
//! deadlines ([`Pacer`]) and asks a [`Commander`] for each cycle's setpoint and the vehicle's
//! motion: the simulator's scenario, or (on the vehicle) the MAVLink intent. The cycle reads
//! time only from the [`Clock`] it runs on: its time base for deadlines and `dt`, its instants
//! ([`Clock::instant`]) for the age of samples and the time the bus and the law take.

mod sensor;
mod step;

pub use sensor::{tool_wrench_from_sensor, SensorPath};

use nalgebra::{Isometry3, Vector3};

use crate::arm::{ArmBus, BusError, Wrench};
use crate::config::{JointMap, SupervisorConfig};
use crate::control::guard::{ForceGuard, GuardReading};
use crate::control::{ControlOutput, Controller, Limiter, LimiterConfig, LimiterStats, Setpoint};
use crate::joints::{ArmMode, ArmState, JointCommand, JointVec, MAX_JOINTS};
use crate::link::vehicle::VehicleMotion;
use crate::model::{BaseMotion, Jacobian, Model, Workspace};

use super::clock::{sleep_until_fine, Clock, MonotonicClock, Pacer};
use super::supervisor::{Fault, Supervisor};
use super::timing::CycleTiming;

/// What the cycle needs besides the joint map and the law.
#[derive(Debug, Clone)]
pub struct CycleConfig {
    /// The mode the arm is put in on a fault and at the end (`[bus].safe_mode`).
    pub safe_mode: ArmMode,
    pub supervisor: SupervisorConfig,
    /// The arm's mount: its base frame in the vehicle's FRD body frame.
    pub t_body_base: Isometry3<f64>,
    /// The limiter every law's torques pass through before the joint map turns them into
    /// commands (see [`crate::control::limiter`]).
    pub limiter: LimiterConfig,
}

/// Counters of the cycle since it started.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct CycleStats {
    pub cycles: u64,
    /// Cycles whose read left some model joint stale.
    pub stale_cycles: u64,
    /// Of those, the cycles controlled all the same, on the late joints' previous samples
    /// (at most `supervisor.max_sample_age_s` old).
    pub held_cycles: u64,
    pub bus_errors: u64,
    /// Faults answered with the safe mode (a lost link, stale joints, a device flag).
    pub faults: u64,
    /// Cycles spent in the safe mode.
    pub safe_cycles: u64,
    /// Cycles the law computed and wrote commands.
    pub controlled_cycles: u64,
    /// Deadlines skipped after an overrun.
    pub deadline_misses: u64,
    /// The cycles that overran, by what took the time ([`Overruns`]).
    pub overruns: Overruns,
    /// Joint commands the joint map clamped to their effort or current limit.
    pub clamped_commands: u64,
    /// What the limiter did, clamp by clamp.
    pub limiter: LimiterStats,
}

/// The cycles that overran their period (and so skipped deadlines), by the largest share of
/// the time: the bus (the read and the write), the thread waking late for its deadline
/// (scheduling: another thread had the core), or the rest (the law, the commander, a health
/// poll, or the thread preempted mid-cycle).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct Overruns {
    pub bus: u64,
    pub late_wake: u64,
    pub other: u64,
}

impl Overruns {
    /// Count one overrun: `late_s` after its deadline the cycle started, `bus_s` in the bus,
    /// `total_s` from its start to its end.
    pub fn record(&mut self, late_s: f64, bus_s: f64, total_s: f64) {
        let rest = (total_s - bus_s).max(0.0);
        if bus_s >= late_s && bus_s >= rest {
            self.bus += 1;
        } else if late_s >= rest {
            self.late_wake += 1;
        } else {
            self.other += 1;
        }
    }
}

#[cfg(test)]
mod overrun_tests {
    use super::Overruns;

    #[test]
    fn an_overrun_is_put_down_to_its_largest_share() {
        let mut o = Overruns::default();
        o.record(0.0001, 0.006, 0.0065); // a bus read that waited
        o.record(0.004, 0.0002, 0.0015); // woke 4 ms late
        o.record(0.0, 0.0003, 0.007); // preempted, or a slow law
        assert_eq!(
            o,
            Overruns {
                bus: 1,
                late_wake: 1,
                other: 1
            }
        );
    }
}

/// One cycle's command: the setpoint, the jaws, the latest vehicle motion, and whether to take
/// the wrist sensor's next reading as its tare (the cycle moves the sensor's readings to the
/// tool point itself, in the cycle that reads them: [`Cycle::with_sensor`]).
#[derive(Debug, Clone, Copy)]
pub struct Command {
    /// Control the arm (true), or leave it in its safe mode (standby: the devices hold, or go
    /// limp, by themselves). Going active enables the arm and resets the law; going back to
    /// standby puts the arm in its safe mode.
    pub active: bool,
    pub setpoint: Setpoint,
    pub jaw: JointCommand,
    pub vehicle: VehicleMotion,
    /// Take the wrist sensor's next reading as its tare (a request: set it for one cycle).
    pub tare_sensor: bool,
    /// The limiter's contact-force limit from this cycle on, N, when it changes (FORCE_MAX_N
    /// set while running); `None` keeps it.
    pub max_contact_force_n: Option<f64>,
}

impl Command {
    /// Hold `q` with the vehicle at rest, the jaws left alone.
    pub fn hold(q: JointVec) -> Self {
        Self {
            active: true,
            setpoint: Setpoint::hold(q),
            jaw: JointCommand::None,
            vehicle: VehicleMotion::default(),
            tare_sensor: false,
            max_contact_force_n: None,
        }
    }
}

/// What one cycle did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// The bus answered the read.
    pub link_ok: bool,
    /// Every model joint was fresh.
    pub fresh: bool,
    /// The law ran and its commands were written.
    pub controlled: bool,
    /// The fault the arm is held for, if it is.
    pub fault: Option<Fault>,
    /// A fault was entered this cycle.
    pub entered: Option<Fault>,
}

/// The cycle's state: the bus-side buffers, the supervisor and the law.
pub struct Cycle<C: Controller> {
    /// The clock of a [`Cycle::step`] called without one (tests, lock-step hosts).
    clock: MonotonicClock,
    map: JointMap,
    controller: C,
    supervisor: Supervisor,
    cfg: CycleConfig,
    state: ArmState,
    q: JointVec,
    qd: JointVec,
    current_a: JointVec,
    tau_measured: JointVec,
    base: BaseMotion,
    out: ControlOutput,
    model_cmds: [JointCommand; MAX_JOINTS],
    bus_cmds: [JointCommand; MAX_JOINTS],
    last_control_t: Option<f64>,
    safe_pending: bool,
    link_down: bool,
    flags: Option<(u8, u32)>,
    force_torque: Option<Wrench>,
    next_health_s: f64,
    /// Whether the last cycle was active (see [`Command::active`]).
    active: bool,
    /// Wall time of the law's last update, s.
    compute_s: f64,
    /// Wall time of the last write, s (0 when the cycle wrote nothing).
    write_s: f64,
    /// Wall time of the last cycle's read + write, s.
    bus_s: f64,
    /// When the last write returned (the commands handed to the wire), if this cycle wrote.
    written_at: Option<std::time::Instant>,
    stats: CycleStats,
    timing: CycleTiming,
    limiter: Limiter,
    /// The torques after the limiter, model order (zeros while the law commands velocities).
    limited: JointVec,
    /// The joint velocities after the limiter, model order, while the law commands velocities
    /// ([`ControlOutput::velocity_rad_s`]); `None` while it commands torques.
    limited_velocity: Option<JointVec>,
    /// What the limiter did to each joint in the last controlled cycle (model order).
    limit_flags: [u8; MAX_JOINTS],
    /// The arm's kinematics for the limiter's contact-force and tool-speed limits (without
    /// them, only the per-joint limits act).
    kinematics: Option<Box<Kinematics>>,
    /// The keep-out checks' last report.
    keepout_report: Option<crate::control::keepout::KeepoutReport>,
    /// The wrist sensor's path to the tool point, when the law uses it.
    sensor: Option<Box<SensorPath>>,
    /// The law-independent contact force the limiter's force limit acts on, and its last
    /// reading (none before the first controlled cycle, or when the guard failed).
    guard: Option<Box<ForceGuard>>,
    guard_reading: Option<GuardReading>,
}

/// The model, its workspace and the tool Jacobian the limiter reads.
struct Kinematics {
    model: Model,
    ws: Workspace,
    jac: Jacobian,
}

impl<C: Controller> Cycle<C> {
    /// A cycle whose arm is already enabled (the caller set `ArmMode::Enabled`); a
    /// [`Command`] with `active: false` puts it in standby.
    pub fn new(map: JointMap, controller: C, cfg: CycleConfig) -> Self {
        let n = map.dof();
        let limits = map.model_limits();
        Self {
            clock: MonotonicClock::new(),
            limiter: Limiter::new(&limits[..n], cfg.limiter),
            limited: JointVec::zeros(n),
            limited_velocity: None,
            limit_flags: [0; MAX_JOINTS],
            kinematics: None,
            keepout_report: None,
            sensor: None,
            guard: None,
            guard_reading: None,
            supervisor: Supervisor::from_config(&cfg.supervisor),
            controller,
            cfg,
            state: ArmState::default(),
            q: JointVec::zeros(n),
            qd: JointVec::zeros(n),
            current_a: JointVec::zeros(n),
            tau_measured: JointVec::zeros(n),
            base: BaseMotion::fixed(Vector3::zeros()),
            out: ControlOutput::zeros(n),
            model_cmds: [JointCommand::None; MAX_JOINTS],
            bus_cmds: [JointCommand::None; MAX_JOINTS],
            last_control_t: None,
            safe_pending: false,
            link_down: false,
            flags: None,
            force_torque: None,
            next_health_s: 0.0,
            active: true,
            compute_s: 0.0,
            write_s: 0.0,
            bus_s: 0.0,
            written_at: None,
            stats: CycleStats::default(),
            timing: CycleTiming::default(),
            map,
        }
    }

    /// The same cycle with the arm's model (the controller's nominal one), so that the
    /// limiter also holds the contact force and the tool speed.
    pub fn with_model(mut self, model: Model) -> Self {
        let ws = model.workspace();
        self.kinematics = Some(Box::new(Kinematics {
            model,
            ws,
            jac: Jacobian::zeros(),
        }));
        self
    }

    /// The same cycle with the wrist force/torque sensor as the law's force feedback: each
    /// cycle turns the reading it read into the wrench at the tool point at the joints it read
    /// with it, so the law acts on the reading in the cycle that brought it. The tool pose
    /// comes from the cycle's model ([`Cycle::with_model`]; without it, no wrench).
    pub fn with_sensor(mut self, sensor: SensorPath) -> Self {
        self.sensor = Some(Box::new(sensor));
        self
    }

    /// The same cycle with the force guard ([`ForceGuard`]): its force, not the law's
    /// estimate, is the one the limiter's contact-force limit acts on, and the one the
    /// runtime's force failsafe judges. Without it, the law's estimate.
    pub fn with_guard(mut self, guard: ForceGuard) -> Self {
        self.guard = Some(Box::new(guard));
        self
    }

    /// The guard's last reading.
    pub fn guard_reading(&self) -> Option<&GuardReading> {
        self.guard_reading.as_ref()
    }

    /// The same cycle with the keep-out checks before the limiter's clamps (they need the
    /// model: [`Cycle::with_model`]).
    pub fn with_keepout(mut self, keepout: crate::control::keepout::Keepout) -> Self {
        self.limiter = self.limiter.clone().with_keepout(keepout);
        self
    }

    /// What the keep-out checks found in the last controlled cycle (nearest obstacle).
    pub fn keepout_report(&self) -> Option<&crate::control::keepout::KeepoutReport> {
        self.keepout_report.as_ref()
    }

    /// The same cycle with its arm in standby (the caller put it in its safe mode): it is
    /// controlled once a [`Command`] is active.
    pub fn in_standby(mut self) -> Self {
        self.active = false;
        self
    }

    pub fn stats(&self) -> CycleStats {
        self.stats
    }
    /// The histograms of the cycle's timing (jitter, compute, bus) since it started.
    pub fn timing(&self) -> &CycleTiming {
        &self.timing
    }
    /// Run `controller` from the next cycle on (reset, with no time base).
    pub fn set_controller(&mut self, controller: C) {
        self.controller = controller;
        self.controller.reset();
        self.last_control_t = None;
    }
    pub fn map(&self) -> &JointMap {
        &self.map
    }
    pub fn controller(&self) -> &C {
        &self.controller
    }
    /// The last state read, bus order.
    pub fn arm_state(&self) -> &ArmState {
        &self.state
    }
    /// The last measured joint positions, model order.
    pub fn q(&self) -> &JointVec {
        &self.q
    }
    /// The last torques the law asked for (before the limiter), model order.
    pub fn torque_nm(&self) -> &JointVec {
        &self.out.torque_nm
    }
    /// The last torques after the limiter (what was commanded), model order.
    pub fn limited_torque_nm(&self) -> &JointVec {
        &self.limited
    }
    /// The last joint velocities after the limiter (what was commanded), model order, when the
    /// law commands velocities; `None` when it commands torques.
    pub fn limited_velocity_rad_s(&self) -> Option<&JointVec> {
        self.limited_velocity.as_ref()
    }
    /// What the limiter did to each joint in the last controlled cycle
    /// ([`crate::control::limiter::flags`]), model order.
    pub fn limit_flags(&self) -> &[u8; MAX_JOINTS] {
        &self.limit_flags
    }
    /// The law's last output (torques before the limiter, its force estimate and source).
    pub fn output(&self) -> &ControlOutput {
        &self.out
    }
    /// The wrist force/torque sensor's last reading (sensor frame), from the health poll.
    pub fn force_torque(&self) -> Option<&Wrench> {
        self.force_torque.as_ref()
    }
    /// The commands last written, bus order.
    pub fn bus_commands(&self) -> &[JointCommand] {
        &self.bus_cmds[..self.map.bus_len()]
    }

    /// One cycle at time `t_s`, its work timed on the machine's monotonic clock (see
    /// [`Self::step_on`]).
    pub async fn step<B: ArmBus>(&mut self, bus: &mut B, t_s: f64, cmd: &Command) -> Step {
        let clock = self.clock;
        self.step_on(bus, &clock, t_s, cmd).await
    }

    /// Leave the arm in the configured safe mode (at the end of a run).
    pub async fn finish<B: ArmBus>(&mut self, bus: &mut B) -> Result<(), BusError> {
        bus.set_mode(self.cfg.safe_mode).await
    }
}

/// What one cycle costs on this bus: read the state, then command every joint to stay where it
/// is (a position command at the measured position, stale joints left alone), ten times. The
/// runtime's period must not be shorter.
pub async fn probe_bus_period<B: ArmBus, K: Clock + ?Sized>(
    bus: &mut B,
    clock: &K,
    n_bus: usize,
) -> Result<std::time::Duration, BusError> {
    const CYCLES: u32 = 10;
    let mut state = ArmState::default();
    let mut commands = [JointCommand::None; MAX_JOINTS];
    let n_bus = n_bus.min(MAX_JOINTS);
    bus.read_state(&mut state).await?;
    let t0 = clock.instant();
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
    Ok(clock.instant().duration_since(t0) / CYCLES)
}

/// What the cycle reports to its [`Commander`] after each step; `C` is the law's type.
#[derive(Debug, Clone, Copy)]
pub struct CycleReport<'a, C> {
    pub step: Step,
    /// The law as it is after this cycle's update (its status, for a trace).
    pub law: &'a C,
    /// Time since the previous cycle's start, s (0 on the first).
    pub period_s: f64,
    pub stats: &'a CycleStats,
    /// The base's motion and gravity the law was given this cycle (base frame).
    pub base: &'a BaseMotion,
    /// Model-order measured positions, velocities and motor currents.
    pub q: &'a JointVec,
    pub qd: &'a JointVec,
    pub current_a: &'a JointVec,
    /// Model-order joint torques from the motor currents, through the transmissions.
    pub torque_measured_nm: &'a JointVec,
    /// This cycle's torques after the limiter, if it wrote any; with what the limiter did to
    /// each joint ([`crate::control::limiter::flags`]).
    pub commanded: Option<(&'a JointVec, &'a [u8; MAX_JOINTS])>,
    /// This cycle's joint velocities after the limiter, when it wrote velocity commands (a
    /// velocity-resolved law; `commanded`'s torques are then zeros, not what the joints got).
    pub commanded_velocity: Option<&'a JointVec>,
    /// Wall time the law's last update took, s.
    pub compute_s: f64,
    /// The law's last output: torques, the contact-force estimate and its source.
    pub output: &'a ControlOutput,
    /// The force guard's last reading ([`Cycle::with_guard`]).
    pub guard: Option<&'a GuardReading>,
    /// The wrist force/torque sensor's last reading (sensor frame), if the arm has one.
    pub force_torque: Option<&'a Wrench>,
    /// When this cycle's write returned (its commands handed to the wire); none if it wrote
    /// nothing.
    pub written_at: Option<std::time::Instant>,
    /// The histograms of the cycle's timing since it started.
    pub timing: &'a CycleTiming,
    /// The jaws' last reading (joint units), when they are on the bus.
    pub jaw: Option<&'a crate::joints::JointState>,
    /// The keep-out checks and what they found in this cycle ([`Cycle::with_keepout`]).
    pub keepout: Option<(
        &'a crate::control::keepout::Keepout,
        &'a crate::control::keepout::KeepoutReport,
    )>,
}

/// Who tells the cycle what to do: the simulator's scenario, or the MAVLink intent. `C` is
/// the cycle's law type, which a commander may replace between cycles.
pub trait Commander<C> {
    /// Fill the command for the cycle at `t_s`; false ends the run.
    fn command(&mut self, t_s: f64, cmd: &mut Command) -> bool;
    /// What the cycle did (for logs, telemetry and reports).
    fn observe(&mut self, _t_s: f64, _report: &CycleReport<'_, C>) {}
    /// A new law to run from the next cycle on (checked before each cycle; rare).
    fn replace_law(&mut self) -> Option<C> {
        None
    }
}

/// Cycles every `period_s` of `clock` until the commander ends the run; the stats at the end.
/// The arm is left in the configured safe mode. The last 2 ms before each deadline block the
/// thread ([`sleep_until_fine`]): run it on a runtime of its own.
pub async fn run<B, C, K, M>(
    cycle: &mut Cycle<C>,
    bus: &mut B,
    clock: &K,
    period_s: f64,
    commander: &mut M,
) -> CycleStats
where
    B: ArmBus,
    C: Controller,
    K: Clock + ?Sized,
    M: Commander<C>,
{
    let mut cmd = Command::hold(JointVec::zeros(cycle.map.dof()));
    let mut pacer = Pacer::new(clock.now_s(), period_s);
    let mut last: Option<f64> = None;
    let mut deadline: Option<f64> = None;
    loop {
        let t = clock.now_s();
        // how late this cycle starts after its deadline (the first one has none)
        if let Some(d) = deadline {
            cycle.timing.jitter.record_s(t - d);
        }
        if let Some(law) = commander.replace_law() {
            cycle.set_controller(law);
        }
        if !commander.command(t, &mut cmd) {
            break;
        }
        let step = cycle.step_on(bus, clock, t, &cmd).await;
        let period = last.map_or(0.0, |l| t - l);
        last = Some(t);
        cycle.stats.deadline_misses = pacer.missed();
        let report = CycleReport {
            step,
            law: &cycle.controller,
            period_s: period,
            stats: &cycle.stats,
            base: &cycle.base,
            q: &cycle.q,
            qd: &cycle.qd,
            current_a: &cycle.current_a,
            torque_measured_nm: &cycle.tau_measured,
            commanded: step
                .controlled
                .then_some((&cycle.limited, &cycle.limit_flags)),
            commanded_velocity: cycle.limited_velocity.as_ref().filter(|_| step.controlled),
            output: &cycle.out,
            guard: cycle.guard_reading.as_ref(),
            force_torque: cycle.force_torque.as_ref(),
            compute_s: cycle.compute_s,
            written_at: cycle.written_at,
            timing: &cycle.timing,
            jaw: cycle
                .map
                .jaw_bus_index()
                .filter(|i| *i < cycle.state.n)
                .map(|i| &cycle.state.joints[i]),
            keepout: cycle.limiter.keepout().zip(cycle.keepout_report.as_ref()),
        };
        commander.observe(t, &report);
        let now = clock.now_s();
        let missed = pacer.missed();
        let next = pacer.next_deadline(now);
        if pacer.missed() > missed {
            let late = deadline.map_or(0.0, |d| (t - d).max(0.0));
            cycle.stats.overruns.record(late, cycle.bus_s, now - t);
        }
        deadline = Some(next);
        sleep_until_fine(clock, next).await;
    }
    cycle.stats.deadline_misses = pacer.missed();
    if let Err(e) = cycle.finish(bus).await {
        log::warn!(
            "cycle: could not leave the arm in {:?}: {e}",
            cycle.cfg.safe_mode
        );
    }
    cycle.stats
}
