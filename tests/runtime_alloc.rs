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

mod alloc_common;
use alloc_common::ALLOCS;
use std::sync::atomic::Ordering;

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

/// An arm in memory: each joint moves by the commanded current times a gain.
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
            if let JointCommand::Current(i) = c {
                j.velocity = 0.01 * i;
                j.position += 0.001 * i;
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
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let arm_path = root.join("config/arms/bravo7.toml");
    let arm = ArmFile::load(&arm_path).unwrap();
    // the bus in reverse order, so the map's permutation is exercised too
    let mut bus_cfg = BusConfig::new(Protocol::Bpl, "/dev/null", 115200);
    for j in arm.joint.iter().rev() {
        bus_cfg = bus_cfg.joint(BusJoint::new(&j.name, j.device_id));
    }
    let map = JointMap::resolve(&arm, &bus_cfg, &arm_path).unwrap();
    let params = to_model::model_params(&arm, 1025.0).unwrap();
    let model = Model::new(&params).unwrap();
    let q0 = [std::f64::consts::PI, 2.4, 1.0, 0.0, 2.6, 0.0];
    let limits = map.model_limits();
    let gains =
        JointPdGains::for_period(&model, &mut model.workspace(), &q0, &limits[..6], 0.005).unwrap();
    let law = JointPd::new(&params, gains).unwrap();
    let mut cycle = Cycle::new(
        map,
        law,
        CycleConfig {
            safe_mode: ArmMode::Hold,
            supervisor: Default::default(),
            t_body_base: to_model::mount_pose(&arm),
        },
    );
    let mut bus = FakeBus {
        state: ArmState {
            n: 6,
            ..ArmState::default()
        },
        writes: 0,
    };
    for (i, q) in q0.iter().rev().enumerate() {
        bus.state.joints[i] = JointState {
            position: *q,
            stale: false,
            ..JointState::default()
        };
    }
    let mut target = JointVec::from_slice(&q0).unwrap();
    target[1] += 0.05;
    let cmd = Command::hold(target);
    // warm up (the first cycles set up nothing lazily, but say so by measuring after them)
    for k in 0..10 {
        ready(cycle.step(&mut bus, k as f64 * 0.005, &cmd));
    }
    let before = ALLOCS.load(Ordering::SeqCst);
    for k in 10..10_010 {
        let s = ready(cycle.step(&mut bus, k as f64 * 0.005, &cmd));
        assert!(s.controlled, "cycle {k}: {s:?}");
    }
    let allocs = ALLOCS.load(Ordering::SeqCst) - before;
    assert_eq!(allocs, 0, "{allocs} allocations in 10,000 cycles");
    assert_eq!(bus.writes, 10_010);
    assert_eq!(cycle.stats().controlled_cycles, 10_010);
    // and the law did act: joint F (model index 1, bus index 4) was pushed toward its target
    assert!(
        bus.state.joints[4].position > q0[1],
        "{:?}",
        bus.state.joints[4]
    );
}
