//! The Dynamixel driver against the emulated servos, over a real pty.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use mavarm::arm::dynamixel::DxlBus;
use mavarm::arm::{
    ArmBus, ArmMode, ArmState, BusConfig, BusError, BusJoint, JointCommand, Protocol,
};
use mavarm_sitl::dxl_device::DxlEmulator;
use mavarm_sitl::io::{DeviceMode, SharedArm, SimArm, SimDevice, WireFaults};
use mavarm_sitl::pty::{PtyMaster, PtyPort};
use tokio::sync::oneshot;
use tokio::time::timeout;

const T: Duration = Duration::from_secs(5);
const POS_Q: f64 = std::f64::consts::TAU / 4096.0;

struct Harness {
    port: PtyPort,
    arm: SharedArm,
    faults: Arc<Mutex<WireFaults>>,
    emu_stats: Arc<Mutex<mavarm_sitl::dxl_device::DxlEmuStats>>,
    stop: Option<oneshot::Sender<()>>,
    task: Option<tokio::task::JoinHandle<(DxlEmulator, std::io::Result<PtyMaster>)>>,
    cfg: BusConfig,
}

fn spawn(
    mut emu: DxlEmulator,
    master: PtyMaster,
) -> (
    oneshot::Sender<()>,
    tokio::task::JoinHandle<(DxlEmulator, std::io::Result<PtyMaster>)>,
) {
    let (tx, rx) = oneshot::channel::<()>();
    let task = tokio::spawn(async move {
        let r = emu
            .serve_until(master, async {
                let _ = rx.await;
            })
            .await;
        (emu, r)
    });
    (tx, task)
}

impl Harness {
    fn start(name: &str, ids: &[u8], baud: u32) -> Self {
        let arm: SharedArm = Arc::new(Mutex::new(SimArm {
            devices: ids
                .iter()
                .map(|&id| SimDevice::new(id, format!("j{id}"), false))
                .collect(),
            force_torque: None,
        }));
        let dir = std::env::temp_dir().join(format!("mavarm-dxl-{}-{name}", std::process::id()));
        let (port, master) = PtyPort::create(dir.join("bus")).unwrap();
        let emu = DxlEmulator::new(arm.clone(), baud, WireFaults::default(), 7);
        let faults = emu.faults();
        let emu_stats = emu.stats();
        let (stop, task) = spawn(emu, master);
        let cfg = BusConfig {
            protocol: Protocol::Dxl,
            port: port.link().to_string_lossy().into_owned(),
            baud,
            half_duplex: true,
            read_timeout_s: 0.2,
            reconnect_backoff_max_s: 0.1,
            stream_rate_hz: 0.0,
            reply_spin_s: 0.0,
            safe_mode: ArmMode::Passive,
            joints: ids
                .iter()
                .map(|&id| BusJoint {
                    name: format!("j{id}"),
                    device_id: id,
                    scale: 1.0,
                    offset: 0.0,
                    direction: 1.0,
                    linear: false,
                })
                .collect(),
            ..Default::default()
        };
        Self {
            port,
            arm,
            faults,
            emu_stats,
            stop: Some(stop),
            task: Some(task),
            cfg,
        }
    }

    async fn unplug(&mut self) -> DxlEmulator {
        let _ = self.stop.take().unwrap().send(());
        let (emu, master) = timeout(T, self.task.take().unwrap())
            .await
            .unwrap()
            .unwrap();
        self.port.unplug(master.unwrap());
        emu
    }

    fn replug(&mut self, emu: DxlEmulator) {
        let master = self.port.plug().unwrap();
        let (stop, task) = spawn(emu, master);
        self.stop = Some(stop);
        self.task = Some(task);
    }

    fn mode(&self, k: usize) -> DeviceMode {
        self.arm.lock().unwrap().devices[k].mode
    }

    /// SYNC_WRITE has no reply: wait (bounded) until the plant sees `want`.
    async fn wait_mode(&self, k: usize, want: impl Fn(DeviceMode) -> bool) -> DeviceMode {
        let t0 = std::time::Instant::now();
        loop {
            let m = self.mode(k);
            if want(m) || t0.elapsed() > T {
                return m;
            }
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn identify_reports_model_and_firmware() {
    let _rt = crate::realtime::timed();
    let h = Harness::start("identify", &[1, 2, 3], 1_000_000);
    let mut bus = DxlBus::open(&h.cfg).unwrap();
    let info = timeout(T, bus.identify()).await.unwrap().unwrap();
    assert_eq!(info.len(), 3);
    for (i, d) in info.iter().enumerate() {
        assert_eq!(d.device_id, i as u8 + 1);
        assert_eq!(d.joint, format!("j{}", i + 1));
        assert_eq!(d.model.as_deref(), Some("XM430-W350 (1020)"));
        assert_eq!(d.firmware.as_deref(), Some("v45"));
    }
    let s = bus.stats();
    assert_eq!(s.frames_sent, 3);
    assert_eq!(s.frames_received, 3);
    assert!(s.rtt_p50_s > 0.0 && s.rtt_max_s < 0.05, "{s:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn read_state_converts_units() {
    let _rt = crate::realtime::timed();
    let mut h = Harness::start("units", &[1, 2, 3], 1_000_000);
    h.cfg.joints[1].direction = -1.0;
    h.cfg.joints[1].offset = 0.25;
    h.cfg.joints[2].scale = 0.5;
    {
        let mut a = h.arm.lock().unwrap();
        for (k, d) in a.devices.iter_mut().enumerate() {
            d.position = 0.5 + k as f64;
            d.velocity = -1.0 + 0.5 * k as f64;
            d.current_a = 0.3 - 0.2 * k as f64;
            d.temperature_c = 31.0 + k as f64;
            d.supply_voltage_v = 12.1;
        }
    }
    let mut bus = DxlBus::open(&h.cfg).unwrap();
    let mut st = ArmState::default();
    timeout(T, bus.read_state(&mut st)).await.unwrap().unwrap();
    assert_eq!(st.n, 3);
    assert!(st.all_fresh());
    let j = st.joints();
    let close = |got: f64, want: f64, tol: f64| {
        assert!((got - want).abs() <= tol, "got {got}, want {want} ± {tol}")
    };
    let vq = 0.229 * std::f64::consts::TAU / 60.0;
    close(j[0].position, 0.5, POS_Q / 2.0 + 1e-12);
    close(j[0].velocity, -1.0, vq / 2.0 + 1e-12);
    close(j[0].current_a, 0.3, 0.00269 / 2.0 + 1e-12);
    close(j[1].position, -1.5 + 0.25, POS_Q / 2.0 + 1e-12);
    close(j[1].velocity, 0.5, vq / 2.0 + 1e-12);
    close(j[1].current_a, -0.1, 0.00269 / 2.0 + 1e-12);
    close(j[2].position, 0.5 * 2.5, POS_Q / 4.0 + 1e-12);
    close(j[2].velocity, 0.0, 1e-12);
    assert!(j.iter().all(|s| s.stamp.is_some()));

    let health = timeout(T, bus.health()).await.unwrap().unwrap();
    for (k, d) in health.devices.iter().enumerate() {
        assert_eq!(d.temperature_c, Some(31.0 + k as f64));
        assert_eq!(d.supply_voltage_v, Some(12.1));
        assert_eq!(d.hardware_flags, 0);
    }
    h.arm.lock().unwrap().devices[2].stalled = true;
    let health = timeout(T, bus.health()).await.unwrap().unwrap();
    assert_eq!(health.devices[2].hardware_flags, 0x20);
    assert_eq!(bus.stats().timeouts, 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn commands_reach_the_plant_with_the_right_operating_mode() {
    let _rt = crate::realtime::timed();
    let h = Harness::start("commands", &[1, 2, 3], 1_000_000);
    h.arm.lock().unwrap().devices[2].position = 1.0;
    let mut bus = DxlBus::open(&h.cfg).unwrap();
    assert!(bus.command_kinds().current && bus.command_kinds().position);

    // Not enabled: commands are dropped.
    timeout(T, bus.write(&[JointCommand::Current(0.5); 3]))
        .await
        .unwrap()
        .unwrap();
    tokio::time::sleep(Duration::from_millis(20)).await;
    assert_eq!(h.mode(0), DeviceMode::Off);

    // Enabled before any command: position mode holding the present position.
    timeout(T, bus.set_mode(ArmMode::Enabled))
        .await
        .unwrap()
        .unwrap();
    match h.mode(2) {
        DeviceMode::Position(p) => assert!((p - 1.0).abs() <= POS_Q),
        m => panic!("{m:?}"),
    }
    // Current commands: mode switch (torque off, mode 0, goal, torque on) then SYNC_WRITE.
    timeout(
        T,
        bus.write(&[
            JointCommand::Current(0.5),
            JointCommand::Current(-0.25),
            JointCommand::Current(0.1),
        ]),
    )
    .await
    .unwrap()
    .unwrap();
    for (k, want) in [0.5, -0.25, 0.1].into_iter().enumerate() {
        match h
            .wait_mode(k, |m| matches!(m, DeviceMode::Current(_)))
            .await
        {
            DeviceMode::Current(a) => assert!((a - want).abs() <= 0.00135, "{a} vs {want}"),
            m => panic!("joint {k}: {m:?}"),
        }
    }
    // The cycle path: one SYNC_WRITE, no switch, and the next state's SYNC_READ behind it.
    let sent = bus.stats().frames_sent;
    timeout(T, bus.write(&[JointCommand::Current(0.2); 3]))
        .await
        .unwrap()
        .unwrap();
    assert_eq!(bus.stats().frames_sent, sent + 2);
    let m = h
        .wait_mode(
            1,
            |m| matches!(m, DeviceMode::Current(a) if (a - 0.2).abs() < 0.002),
        )
        .await;
    assert!(
        matches!(m, DeviceMode::Current(a) if (a - 0.2).abs() < 0.002),
        "{m:?}"
    );

    // Mixed kinds.
    timeout(
        T,
        bus.write(&[
            JointCommand::Velocity(0.3),
            JointCommand::Position(-0.7),
            JointCommand::None,
        ]),
    )
    .await
    .unwrap()
    .unwrap();
    let m = h
        .wait_mode(0, |m| matches!(m, DeviceMode::Velocity(_)))
        .await;
    assert!(
        matches!(m, DeviceMode::Velocity(v) if (v - 0.3).abs() < 0.013),
        "{m:?}"
    );
    let m = h
        .wait_mode(1, |m| matches!(m, DeviceMode::Position(_)))
        .await;
    assert!(
        matches!(m, DeviceMode::Position(p) if (p + 0.7).abs() <= POS_Q),
        "{m:?}"
    );
    assert!(matches!(h.mode(2), DeviceMode::Current(_)));

    // Disabled: torque off everywhere.
    timeout(T, bus.set_mode(ArmMode::Disabled))
        .await
        .unwrap()
        .unwrap();
    assert!((0..3).all(|k| h.mode(k) == DeviceMode::Off));
    // Hold: position mode at the present position.
    h.arm.lock().unwrap().devices[0].position = -0.4;
    timeout(T, bus.set_mode(ArmMode::Hold))
        .await
        .unwrap()
        .unwrap();
    assert!(matches!(h.mode(0), DeviceMode::Position(p) if (p + 0.4).abs() <= POS_Q));
    assert!(matches!(h.mode(2), DeviceMode::Position(p) if (p - 1.0).abs() <= POS_Q));
    // Enabled again: back to each joint's last command kind, with a neutral goal.
    timeout(T, bus.set_mode(ArmMode::Enabled))
        .await
        .unwrap()
        .unwrap();
    assert_eq!(h.mode(0), DeviceMode::Velocity(0.0));
    assert_eq!(h.mode(2), DeviceMode::Current(0.0));

    // Dropping the driver switches the torque off (best effort, Passive safe mode).
    drop(bus);
    for k in 0..3 {
        assert_eq!(
            h.wait_mode(k, |m| m == DeviceMode::Off).await,
            DeviceMode::Off
        );
    }
}

/// The state is asked for behind each write (and by a poll when the cycle writes nothing), so
/// the next read takes replies that came in while the law ran: no frame, no round trip in the
/// cycle. Any other request drains them, and the read then asks and waits as before.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_state_is_asked_for_behind_each_write_and_read_without_a_round_trip() {
    let _rt = crate::realtime::timed();
    let h = Harness::start("prefetch", &[1, 2, 3], 1_000_000);
    let mut bus = DxlBus::open(&h.cfg).unwrap();
    let mut st = ArmState::default();
    timeout(T, bus.set_mode(ArmMode::Enabled))
        .await
        .unwrap()
        .unwrap();
    timeout(T, bus.write(&[JointCommand::Current(0.0); 3]))
        .await
        .unwrap()
        .unwrap();
    h.arm.lock().unwrap().devices[1].position = 0.4;
    for _ in 0..5 {
        // the replies of the request sent with the write, in the time the law would run
        tokio::time::sleep(Duration::from_millis(5)).await;
        let (sent, received) = (bus.stats().frames_sent, bus.stats().frames_received);
        timeout(T, bus.read_state(&mut st)).await.unwrap().unwrap();
        assert_eq!(bus.stats().frames_sent, sent, "the read sent nothing");
        assert_eq!(bus.stats().frames_received, received + 3);
        assert!(st.all_fresh(), "{st:?}");
        assert!((st.joints[1].position - 0.4).abs() <= POS_Q);
        timeout(T, bus.write(&[JointCommand::Current(0.0); 3]))
            .await
            .unwrap()
            .unwrap();
        assert_eq!(
            bus.stats().frames_sent,
            sent + 2,
            "SYNC_WRITE and SYNC_READ"
        );
    }
    // a health poll between them drains the replies: the read asks again, and is fresh
    timeout(T, bus.health()).await.unwrap().unwrap();
    let sent = bus.stats().frames_sent;
    timeout(T, bus.read_state(&mut st)).await.unwrap().unwrap();
    assert_eq!(bus.stats().frames_sent, sent + 1, "asked and waited");
    assert!(st.all_fresh(), "{st:?}");
    // a cycle that writes nothing polls: one request, read without one
    timeout(T, bus.poll()).await.unwrap().unwrap();
    timeout(T, bus.poll()).await.unwrap().unwrap();
    assert_eq!(bus.stats().frames_sent, sent + 2, "two polls, one request");
    timeout(T, bus.read_state(&mut st)).await.unwrap().unwrap();
    assert_eq!(bus.stats().frames_sent, sent + 2);
    assert!(st.all_fresh(), "{st:?}");
    assert_eq!(bus.stats().timeouts, 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn silent_servo_is_stale_and_counted_while_others_stay_fresh() {
    let _rt = crate::realtime::timed();
    let h = Harness::start("silent", &[1, 2, 3, 4], 1_000_000);
    let mut bus = DxlBus::open(&h.cfg).unwrap();
    let mut st = ArmState::default();
    h.arm.lock().unwrap().devices[1].position = 0.3;
    timeout(T, bus.read_state(&mut st)).await.unwrap().unwrap();
    assert!(st.all_fresh());
    let stamp = st.joints[1].stamp;

    h.faults.lock().unwrap().silent_devices = vec![2];
    h.arm.lock().unwrap().devices[1].position = 0.9;
    for cycle in 1..=5u64 {
        timeout(T, bus.read_state(&mut st)).await.unwrap().unwrap();
        assert!(st.joints[1].stale);
        // The old value is kept with its old stamp, never passed off as new.
        assert!((st.joints[1].position - 0.3).abs() <= POS_Q);
        assert_eq!(st.joints[1].stamp, stamp);
        assert!(!st.joints[0].stale && !st.joints[2].stale && !st.joints[3].stale);
        assert_eq!(bus.stats().timeouts, cycle);
    }
    h.faults.lock().unwrap().silent_devices.clear();
    timeout(T, bus.read_state(&mut st)).await.unwrap().unwrap();
    assert!(st.all_fresh());
    assert!((st.joints[1].position - 0.9).abs() <= POS_Q);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn corrupted_and_dropped_replies_are_counted_and_dropped() {
    let _rt = crate::realtime::timed();
    let h = Harness::start("corrupt", &[1, 2, 3], 1_000_000);
    let mut bus = DxlBus::open(&h.cfg).unwrap();
    let mut st = ArmState::default();
    {
        let mut f = h.faults.lock().unwrap();
        f.corrupt_byte_rate = 0.5;
        f.drop_reply_rate = 0.1;
    }
    let mut stale = 0;
    for _ in 0..40 {
        timeout(T, bus.read_state(&mut st)).await.unwrap().unwrap();
        stale += st.joints().iter().filter(|j| j.stale).count() as u64;
        for j in st.joints().iter().filter(|j| !j.stale) {
            // Whatever passes is the true value (0 rad): a bad frame never gets through.
            assert!(j.position.abs() < 1e-9 && j.velocity.abs() < 1e-9, "{j:?}");
        }
    }
    let s = bus.stats();
    let e = *h.emu_stats.lock().unwrap();
    assert!(e.replies_corrupted > 10 && e.replies_dropped > 0, "{e:?}");
    assert!(s.crc_errors + s.framing_errors > 10, "{s:?}");
    assert_eq!(s.timeouts, stale);
    assert!(stale > 10 && stale < 120, "{stale}");
    {
        let mut f = h.faults.lock().unwrap();
        f.corrupt_byte_rate = 0.0;
        f.drop_reply_rate = 0.0;
    }
    timeout(T, bus.read_state(&mut st)).await.unwrap().unwrap();
    assert!(st.all_fresh());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unplug_gives_disconnected_then_the_bus_recovers() {
    let _rt = crate::realtime::timed();
    let mut h = Harness::start("unplug", &[1, 2], 1_000_000);
    let mut bus = DxlBus::open(&h.cfg).unwrap();
    let mut st = ArmState::default();
    timeout(T, bus.read_state(&mut st)).await.unwrap().unwrap();
    assert!(st.all_fresh());

    let emu = h.unplug().await;
    let mut saw_disconnect = false;
    for _ in 0..20 {
        match timeout(T, bus.read_state(&mut st)).await.unwrap() {
            Err(BusError::Disconnected { .. }) => {
                saw_disconnect = true;
                assert!(!st.all_fresh());
            }
            Err(e) => panic!("{e}"),
            Ok(()) => assert!(!st.all_fresh()),
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    assert!(saw_disconnect);
    assert_eq!(bus.stats().reconnects, 0);

    h.replug(emu);
    h.arm.lock().unwrap().devices[0].position = 0.6;
    let t0 = std::time::Instant::now();
    loop {
        // Back-off is at most 0.1 s here.
        assert!(t0.elapsed() < Duration::from_secs(3), "no recovery");
        if timeout(T, bus.read_state(&mut st)).await.unwrap().is_ok() && st.all_fresh() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert!((st.joints[0].position - 0.6).abs() <= POS_Q);
    assert_eq!(bus.stats().reconnects, 1);
    // Commands work again after the reconnect (modes are re-established).
    timeout(T, bus.set_mode(ArmMode::Enabled))
        .await
        .unwrap()
        .unwrap();
    timeout(T, bus.write(&[JointCommand::Current(0.05); 2]))
        .await
        .unwrap()
        .unwrap();
    let m = h
        .wait_mode(1, |m| matches!(m, DeviceMode::Current(_)))
        .await;
    assert!(
        matches!(m, DeviceMode::Current(a) if (a - 0.05).abs() < 0.002),
        "{m:?}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reply_spin_against_a_busy_polling_emulator_reads_times_out_and_sees_an_unplug() {
    let _rt = crate::realtime::timed();
    // The harness's plant, pty and config, with its emulator moved to a thread of its own and
    // busy-polling there (as `dxl_rate --busy-poll` runs it).
    let mut h = Harness::start("spin", &[1, 2, 3], 1_000_000);
    let emu = h.unplug().await;
    let master = h.port.plug().unwrap();
    let (stop_tx, stop_rx) = oneshot::channel::<()>();
    let emu_thread = std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        rt.block_on(async move {
            let mut emu = emu.with_busy_poll(true);
            emu.serve_until(master, async {
                let _ = stop_rx.await;
            })
            .await
        })
    });
    let mut cfg = h.cfg.clone();
    cfg.reply_spin_s = 0.002;
    let mut bus = DxlBus::open(&cfg).unwrap();
    let mut st = ArmState::default();
    h.arm.lock().unwrap().devices[2].position = -0.7;
    for _ in 0..20 {
        timeout(T, bus.read_state(&mut st)).await.unwrap().unwrap();
        assert!(st.all_fresh(), "{st:?}");
    }
    assert!((st.joints[2].position + 0.7).abs() <= POS_Q);
    assert_eq!(bus.stats().timeouts, 0);

    // A silent servo: the spin gives up at its bound, the wait at the deadline.
    h.faults.lock().unwrap().silent_devices = vec![3];
    let t0 = std::time::Instant::now();
    timeout(T, bus.read_state(&mut st)).await.unwrap().unwrap();
    let took = t0.elapsed();
    assert!(st.joints[2].stale && !st.joints[0].stale && !st.joints[1].stale);
    assert_eq!(bus.stats().timeouts, 1);
    // read_timeout_s is 0.2 s: the wait ends near it, not at the 5 s test bound.
    assert!(
        took >= Duration::from_millis(200) && took < Duration::from_secs(1),
        "{took:?}"
    );
    h.faults.lock().unwrap().silent_devices.clear();

    // Unplugged while spinning: the non-blocking reads see the hang-up.
    let _ = stop_tx.send(());
    let master = emu_thread.join().unwrap().unwrap();
    h.port.unplug(master);
    let mut saw = false;
    for _ in 0..5 {
        if let Err(e) = timeout(T, bus.read_state(&mut st)).await.unwrap() {
            assert!(matches!(e, BusError::Disconnected { .. }), "{e}");
            saw = true;
            break;
        }
    }
    assert!(saw, "no disconnect seen");
}
