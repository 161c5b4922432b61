//! The runtime's cycle allocates nothing per cycle: 10,000 cycles of read -> supervise ->
//! joint PD -> limit -> write against an in-memory bus, under a counting global allocator.
//! (A real driver's `health()` returns its devices in a `Vec`: once per health poll, 1 Hz by
//! default; the fake bus here answers with an empty one, which does not allocate.)

use std::future::Future;
use std::path::Path;
use std::pin::pin;
use std::task::{Context, Poll, Waker};

use mavarm::arm::{
    ArmBus, ArmHealth, ArmMode, ArmState, BusError, BusStats, CommandKinds, DeviceInfo,
    JointCommand,
};
use mavarm::config::{to_model, ArmFile, BusConfig, BusJoint, JointMap, Protocol};
use mavarm::control::{JointPd, JointPdGains};
use mavarm::joints::{JointState, JointVec};
use mavarm::model::Model;
use mavarm::runtime::{Command, Cycle, CycleConfig};

use crate::common::thread_allocs;

/// Drive a future that never waits (the fake bus is always ready) without an executor.
fn ready<F: Future>(f: F) -> F::Output {
    let mut f = pin!(f);
    let mut cx = Context::from_waker(Waker::noop());
    loop {
        if let Poll::Ready(v) = f.as_mut().poll(&mut cx) {
            return v;
        }
    }
}

/// The Bravo 7's arm file, its joint map (the bus in reverse order when `reverse`, so that the
/// map's permutation is exercised) and its model parameters in sea water.
fn bravo(reverse: bool) -> (ArmFile, JointMap, mavarm::model::ModelParams) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let arm_path = root.join("config/arms/bravo7.toml");
    let arm = ArmFile::load(&arm_path).unwrap();
    let mut bus_cfg = BusConfig::new(Protocol::Bpl, "/dev/null", 115200);
    let joints: Vec<_> = if reverse {
        arm.joint.iter().rev().collect()
    } else {
        arm.joint.iter().collect()
    };
    for j in joints {
        bus_cfg = bus_cfg.joint(BusJoint::new(&j.name, j.device_id));
    }
    let map = JointMap::resolve(&arm, &bus_cfg, &arm_path).unwrap();
    let params = to_model::model_params(&arm, 1025.0).unwrap();
    (arm, map, params)
}

/// The fake arm at `q`, bus order.
fn bus_at(q: impl Iterator<Item = f64>) -> FakeBus {
    let mut bus = FakeBus {
        state: ArmState {
            n: 6,
            ..ArmState::default()
        },
        writes: 0,
    };
    for (i, q) in q.enumerate() {
        bus.state.joints[i] = JointState {
            position: q,
            stale: false,
            ..JointState::default()
        };
    }
    bus
}

/// The cycle's configuration for `arm` with the default supervisor and limiter.
fn cycle_config(arm: &ArmFile) -> CycleConfig {
    CycleConfig {
        safe_mode: ArmMode::Hold,
        supervisor: Default::default(),
        t_body_base: to_model::mount_pose(arm),
        limiter: Default::default(),
    }
}

/// An arm in memory: each joint moves by the commanded current times a gain, or at the
/// commanded velocity for 5 ms.
struct FakeBus {
    state: ArmState,
    writes: u64,
}

impl ArmBus for FakeBus {
    async fn identify(&mut self) -> Result<Vec<DeviceInfo>, BusError> {
        Ok(Vec::new())
    }
    async fn read_state(&mut self, out: &mut ArmState) -> Result<(), BusError> {
        *out = self.state;
        Ok(())
    }
    async fn write(&mut self, commands: &[JointCommand]) -> Result<(), BusError> {
        for (j, c) in self.state.joints.iter_mut().zip(commands) {
            match c {
                JointCommand::Current(i) => {
                    j.velocity = 0.01 * i;
                    j.position += 0.001 * i;
                }
                JointCommand::Velocity(v) => {
                    j.velocity = *v;
                    j.position += 0.005 * v;
                }
                _ => {}
            }
        }
        self.writes += 1;
        Ok(())
    }
    async fn set_mode(&mut self, _mode: ArmMode) -> Result<(), BusError> {
        Ok(())
    }
    async fn health(&mut self) -> Result<ArmHealth, BusError> {
        Ok(ArmHealth::default())
    }
    fn command_kinds(&self) -> CommandKinds {
        CommandKinds::ALL
    }
    fn stats(&self) -> BusStats {
        BusStats::default()
    }
}

#[test]
fn ten_thousand_cycles_allocate_nothing() {
    // the bus in reverse order, so the map's permutation is exercised too
    let (arm, map, params) = bravo(true);
    let model = Model::new(&params).unwrap();
    let q0 = [std::f64::consts::PI, 2.4, 1.0, 0.0, 2.6, 0.0];
    let limits = map.model_limits();
    let gains =
        JointPdGains::for_period(&model, &mut model.workspace(), &q0, &limits[..6], 0.005).unwrap();
    let law = JointPd::new(&params, gains).unwrap();
    let mut cycle = Cycle::new(map, law, cycle_config(&arm));
    let mut bus = bus_at(q0.iter().rev().copied());
    let mut target = JointVec::from_slice(&q0).unwrap();
    target[1] += 0.05;
    let cmd = Command::hold(target);
    // warm up (the first cycles set up nothing lazily, but say so by measuring after them)
    for k in 0..10 {
        ready(cycle.step(&mut bus, k as f64 * 0.005, &cmd));
    }
    let before = thread_allocs();
    for k in 10..10_010 {
        let s = ready(cycle.step(&mut bus, k as f64 * 0.005, &cmd));
        assert!(s.controlled, "cycle {k}: {s:?}");
    }
    let allocs = thread_allocs() - before;
    assert_eq!(allocs, 0, "{allocs} allocations in 10,000 cycles");
    assert_eq!(bus.writes, 10_010);
    assert_eq!(cycle.stats().controlled_cycles, 10_010);
    // the timing histograms were fed every cycle, allocation-free too
    assert_eq!(cycle.timing().compute.count(), 10_010);
    assert_eq!(cycle.timing().bus.count(), 10_010);
    // and the law did act: joint F (model index 1, bus index 4) was pushed toward its target
    assert!(
        bus.state.joints[4].position > q0[1],
        "{:?}",
        bus.state.joints[4]
    );
}

/// What `mavarm run` does per cycle on top of the cycle: the executive turning a task into the
/// setpoint (a joint path, then a contact approach with IK each cycle) and publishing the
/// telemetry, with the seed's law: no allocation either.
#[test]
fn the_executive_and_the_smc_law_allocate_nothing_per_cycle() {
    use mavarm::control::{AnyController, BuildOptions, ControllerKind};
    use mavarm::link::vehicle::VehicleMotion;
    use mavarm::runtime::executive::{ExecConfig, Executive, Observed, Order};
    use mavarm::task::{Intent, Request};
    use nalgebra::Vector3;

    let (arm, map, params) = bravo(false);
    let model = Model::new(&params).unwrap();
    let q0 = JointVec::from_slice(&[std::f64::consts::PI, 2.4, 1.0, 0.0, 2.6, 0.0]).unwrap();
    let limits = map.model_limits();
    let opts = BuildOptions {
        limits: &limits[..6],
        q_ref: &q0,
        ..BuildOptions::new(0.005)
    };
    let law = AnyController::build(ControllerKind::Smc, &params, &opts).unwrap();
    let mut cycle = Cycle::new(map, law, cycle_config(&arm))
        // the limiter's contact-force and tool-speed limits take the Jacobian every cycle
        .with_model(Model::new(&params).unwrap())
        // and the force guard its own model terms and observer
        .with_guard(mavarm::control::guard::ForceGuard::new(
            Model::new(&params).unwrap(),
            mavarm::control::ForceConfig::default(),
            mavarm::control::guard::GuardMargins::UNCALIBRATED,
        ));
    let mut exec = Executive::new(
        model,
        ExecConfig {
            limits,
            jaw_range_m: None,
            grip: None,
            stow_q: None,
            t_body_base: to_model::mount_pose(&arm),
            force_max_n: 50.0,
            joint_speed_rad_s: 0.4,
            tool_speed_m_s: 0.1,
            orientation: true,
            overrun_hold_fraction: 0.5,
            safe_mode_holds: true,
        },
        ControllerKind::Smc,
    );
    let mut bus = bus_at(q0.iter().copied());
    let vehicle = VehicleMotion::default();
    let mut order = Order {
        active: false,
        setpoint: mavarm::control::Setpoint::hold(q0),
        jaw: JointCommand::None,
        vehicle,
    };
    let zeros = JointVec::zeros(6);
    let mut reports = 0u64;
    let mut cmd = Command::hold(q0);
    let mut step = |exec: &mut Executive,
                    cycle: &mut Cycle<AnyController>,
                    bus: &mut FakeBus,
                    order: &mut Order,
                    k: usize| {
        let t = k as f64 * 0.005;
        let q = *cycle.q();
        let obs = Observed {
            t_s: t,
            fresh: true,
            q: &q,
            qd: &zeros,
            current_a: &zeros,
            torque_nm: &zeros,
            torque_setpoint_nm: Some(cycle.limited_torque_nm()),
            limit_flags: &[0; mavarm::joints::MAX_JOINTS],
            cycle_fault: None,
            force_estimate_n: cycle.output().force_estimate_n,
            guard: cycle.guard_reading().copied(),
            force_source: None,
            period_s: 0.005,
            deadline_misses: 0,
            compute_s: 0.0,
            jaw: None,
        };
        exec.update(&obs, &vehicle, Some(0.01), order, &mut |_| reports += 1);
        cmd.active = order.active;
        cmd.setpoint = order.setpoint;
        ready(cycle.step(bus, t, &cmd));
    };
    for k in 0..10 {
        step(&mut exec, &mut cycle, &mut bus, &mut order, k);
    }
    let ask = |exec: &mut Executive, intent: Intent| {
        exec.on_request(
            Request {
                ticket: 1,
                intent,
                received: None,
            },
            0.05,
            &vehicle,
            &mut |_| {},
        );
    };
    ask(&mut exec, Intent::Enable(true));
    let mut positions = [None; 6];
    positions[1] = Some(2.2);
    ask(
        &mut exec,
        Intent::MoveJoints {
            positions,
            duration_s: Some(200.0),
        },
    );
    for k in 10..20 {
        step(&mut exec, &mut cycle, &mut bus, &mut order, k);
    }
    let before = thread_allocs();
    for k in 20..10_020 {
        step(&mut exec, &mut cycle, &mut bus, &mut order, k);
    }
    let path_allocs = thread_allocs() - before;
    ask(
        &mut exec,
        Intent::Contact {
            direction: Vector3::x(),
            force_n: 10.0,
            approach_speed_m_s: 0.001,
            max_travel_m: 0.2,
        },
    );
    for k in 10_020..10_030 {
        step(&mut exec, &mut cycle, &mut bus, &mut order, k);
    }
    let before = thread_allocs();
    for k in 10_030..20_030 {
        step(&mut exec, &mut cycle, &mut bus, &mut order, k);
    }
    let contact_allocs = thread_allocs() - before;
    assert_eq!(
        path_allocs, 0,
        "{path_allocs} allocations in 10,000 cycles of a joint path"
    );
    assert_eq!(
        contact_allocs, 0,
        "{contact_allocs} allocations in 10,000 cycles of a contact approach"
    );
    assert_eq!(exec.state(), mavarm::task::OperatingState::Active);
    assert!(reports > 10, "progress was reported ({reports})");
    assert!(bus.writes > 20_000);
}

/// The limiter is in the cycle, between the law and the write: a joint inside the soft margin
/// of its position limit is not pushed further toward it, and the clamp is counted.
#[test]
fn the_cycle_limits_the_laws_torques_before_writing_them() {
    let (arm, map, params) = bravo(false);
    let model = Model::new(&params).unwrap();
    // joint F (model 1) 0.01 rad inside its 3.2 rad limit, asked to go past it
    let q0 = [std::f64::consts::PI, 3.19, 1.0, 0.0, 2.6, 0.0];
    let limits = map.model_limits();
    assert_eq!(limits[1].max_position, 3.2);
    let gains =
        JointPdGains::for_period(&model, &mut model.workspace(), &q0, &limits[..6], 0.005).unwrap();
    let law = JointPd::new(&params, gains).unwrap();
    let mut cycle =
        Cycle::new(map, law, cycle_config(&arm)).with_model(Model::new(&params).unwrap());
    let mut bus = bus_at(q0.iter().copied());
    let mut target = JointVec::from_slice(&q0).unwrap();
    target[1] = 3.25;
    let s = ready(cycle.step(&mut bus, 0.0, &Command::hold(target)));
    assert!(s.controlled, "{s:?}");
    let asked = cycle.torque_nm()[1];
    let given = cycle.limited_torque_nm()[1];
    // the law pushes toward the limit; at 0.01 of the 0.05 rad margin a fifth of it is left
    // (then the 40 N·m effort limit)
    assert!(asked > 1.0, "the law pushes F toward its limit: {asked}");
    assert!(
        (given - (0.2 * asked).min(40.0)).abs() < 1e-9,
        "asked {asked}, given {given}"
    );
    assert!(
        cycle.stats().limiter.position >= 1,
        "{:?}",
        cycle.stats().limiter
    );
    // flagged for the telemetry: F at its upper limit, the others free
    use mavarm::control::limiter::flags;
    let f = cycle.limit_flags();
    assert!(f[1] & flags::POSITION_MAX != 0, "{f:?}");
    assert_eq!(f[1] & flags::POSITION_MIN, 0, "{f:?}");
    assert_eq!(f[3], 0, "{f:?}");
    // and what was written is the limited torque as current
    let JointCommand::Current(i) = cycle.bus_commands()[1] else {
        panic!("{:?}", cycle.bus_commands()[1]);
    };
    let tr = &cycle.map().model_joint(1).transmission;
    assert!(
        (tr.torque_from_current(i) - given).abs() < 1e-6,
        "{i} A for {given} N·m"
    );
}

/// smc's velocity-resolved form through the cycle: its joint velocities become velocity
/// commands on the bus, after the limiter (a joint inside the soft margin of its position limit
/// is slowed toward it, counted), within each joint's velocity limit; and 1,000 such cycles
/// allocate nothing.
#[test]
fn the_cycle_writes_the_laws_velocities_limited_as_velocity_commands() {
    use mavarm::control::{
        limiter::flags, Actuation, AnyController, BuildOptions, ControllerKind, Tuning,
    };
    let (arm, map, params) = bravo(false);
    // joint F (model 1) 0.01 rad inside its 3.2 rad limit, asked to go past it
    let q0 = [std::f64::consts::PI, 3.19, 1.0, 0.0, 2.6, 0.0];
    let limits = map.model_limits();
    assert_eq!(limits[1].max_position, 3.2);
    let opts = BuildOptions {
        limits: &limits[..6],
        q_ref: &q0,
        tuning: Tuning {
            smc_actuation: Some(Actuation::Velocity),
            ..Tuning::default()
        },
        ..BuildOptions::new(0.005)
    };
    let law = AnyController::build(ControllerKind::Smc, &params, &opts).unwrap();
    let mut cycle =
        Cycle::new(map, law, cycle_config(&arm)).with_model(Model::new(&params).unwrap());
    let mut bus = bus_at(q0.iter().copied());
    let mut target = JointVec::from_slice(&q0).unwrap();
    target[1] = 3.25;
    let cmd = Command::hold(target);
    let s = ready(cycle.step(&mut bus, 0.0, &cmd));
    assert!(s.controlled, "{s:?}");
    let asked = cycle
        .output()
        .velocity_rad_s
        .expect("the law gives velocities");
    let given = *cycle
        .limited_velocity_rad_s()
        .expect("the cycle limited velocities");
    // the law moves F toward its limit; the joints are slowed together to their velocity
    // limits, then at 0.01 of the 0.05 rad margin a fifth of F's is left
    assert!(
        asked[1] > 0.05,
        "the law moves F toward its limit: {asked:?}"
    );
    let scale = (0..6).fold(1.0f64, |s, k| {
        s.min(limits[k].max_velocity / asked[k].abs().max(1e-12))
    });
    assert!(
        (given[1] - 0.2 * scale * asked[1]).abs() < 1e-9,
        "asked {asked:?}, given {given:?}"
    );
    for k in [0, 2, 3, 4, 5] {
        assert!(
            (given[k] - scale * asked[k]).abs() < 1e-9,
            "joint {k}: asked {asked:?}, given {given:?}"
        );
    }
    assert!(
        cycle.stats().limiter.position >= 1,
        "{:?}",
        cycle.stats().limiter
    );
    assert!(cycle.limit_flags()[1] & flags::POSITION_MAX != 0);
    assert_eq!(&cycle.limited_torque_nm()[..], &[0.0; 6]);
    // on the bus: a velocity command per joint, the limited one, within its limit
    for k in 0..6 {
        let JointCommand::Velocity(v) = cycle.bus_commands()[k] else {
            panic!("joint {k}: {:?}", cycle.bus_commands()[k]);
        };
        assert_eq!(v, given[k], "joint {k}");
        assert!(v.abs() <= limits[k].max_velocity, "joint {k}: {v}");
    }
    // a joint asked far too fast is clamped to its velocity limit, and counted
    let mut far = target;
    far[2] += 1.5;
    let cmd_far = Command::hold(far);
    let before = cycle.stats().limiter.velocity;
    ready(cycle.step(&mut bus, 0.005, &cmd_far));
    let given = *cycle.limited_velocity_rad_s().unwrap();
    assert!(
        cycle.stats().limiter.velocity > before,
        "{:?}",
        cycle.stats().limiter
    );
    for k in 0..6 {
        assert!(
            given[k].abs() <= limits[k].max_velocity + 1e-12,
            "{given:?}"
        );
    }
    // no allocation per cycle
    for k in 2..10 {
        ready(cycle.step(&mut bus, k as f64 * 0.005, &cmd));
    }
    let before = thread_allocs();
    for k in 10..1_010 {
        let s = ready(cycle.step(&mut bus, k as f64 * 0.005, &cmd));
        assert!(s.controlled, "cycle {k}: {s:?}");
    }
    let allocs = thread_allocs() - before;
    assert_eq!(allocs, 0, "{allocs} allocations in 1,000 velocity cycles");
}

/// Holds `cmd` for `cycles` cycles and keeps what each report said it commanded.
struct Recorder {
    cmd: Command,
    cycles: usize,
    torques: Vec<Option<JointVec>>,
    velocities: Vec<Option<JointVec>>,
}

impl<C> mavarm::runtime::Commander<C> for Recorder {
    fn command(&mut self, _t_s: f64, cmd: &mut Command) -> bool {
        *cmd = self.cmd;
        self.torques.len() < self.cycles
    }
    fn observe(&mut self, _t_s: f64, report: &mavarm::runtime::CycleReport<'_, C>) {
        self.torques.push(report.commanded.map(|(t, _)| *t));
        self.velocities.push(report.commanded_velocity.copied());
    }
}

/// What each cycle commanded reaches its commander: the limited torques from a torque law,
/// and from a velocity-resolved one the limited velocities (its torques are zeros, which the
/// telemetry must not report as a torque setpoint).
#[test]
fn the_report_says_whether_the_cycle_commanded_torques_or_velocities() {
    use mavarm::control::{Actuation, AnyController, BuildOptions, ControllerKind, Tuning};
    let (arm, map, params) = bravo(false);
    let q0 = [std::f64::consts::PI, 2.4, 1.0, 0.0, 2.6, 0.0];
    let limits = map.model_limits();
    for actuation in [Actuation::Torque, Actuation::Velocity] {
        let opts = BuildOptions {
            limits: &limits[..6],
            q_ref: &q0,
            tuning: Tuning {
                smc_actuation: Some(actuation),
                ..Tuning::default()
            },
            ..BuildOptions::new(0.005)
        };
        let law = AnyController::build(ControllerKind::Smc, &params, &opts).unwrap();
        let mut cycle = Cycle::new(map.clone(), law, cycle_config(&arm))
            .with_model(Model::new(&params).unwrap());
        let mut bus = bus_at(q0.iter().copied());
        let mut target = JointVec::from_slice(&q0).unwrap();
        target[2] += 0.05;
        let mut rec = Recorder {
            cmd: Command::hold(target),
            cycles: 5,
            torques: Vec::new(),
            velocities: Vec::new(),
        };
        let stats = ready(mavarm::runtime::run(
            &mut cycle,
            &mut bus,
            &mavarm::runtime::SteppedClock::new(),
            0.005,
            &mut rec,
        ));
        assert_eq!(stats.controlled_cycles, 5, "{stats:?}");
        assert!(rec.torques.iter().all(Option::is_some));
        match actuation {
            Actuation::Torque => {
                assert!(rec.velocities.iter().all(Option::is_none));
                let t = rec.torques[4].unwrap();
                assert!(t.iter().any(|x| *x != 0.0), "{t:?}");
            }
            Actuation::Velocity => {
                let v = rec.velocities[4].expect("velocities commanded");
                assert!(v[2].abs() > 1e-3, "joint E moves toward its target: {v:?}");
                assert!(rec.torques[4].unwrap().iter().all(|x| *x == 0.0));
            }
        }
    }
}
