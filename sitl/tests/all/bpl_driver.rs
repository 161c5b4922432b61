//! The BPL driver against the BPL emulator over ptys.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use mavarm::arm::bpl::codec::{self, Decoder, Mode, PacketId, MAX_WIRE};
use mavarm::arm::bpl::BplBus;
use mavarm::arm::{
    ArmBus, ArmMode, ArmState, BusConfig, BusError, BusJoint, JointCommand, Protocol,
    TorqueInterface,
};
use mavarm_sitl::bpl_device::{self, BplEmulator, BplLink};
use mavarm_sitl::io::{DeviceMode, SharedArm, SimArm, SimDevice, WireFaults};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::time::timeout;
use tokio_serial::SerialPortBuilderExt;

const T: Duration = Duration::from_secs(5);

fn link_path(name: &str) -> PathBuf {
    std::env::temp_dir()
        .join(format!("mavarm-bpl-{}", std::process::id()))
        .join(name)
}

/// Alpha 5: E=5, D=4, C=3, B=2, jaws A=1.
fn alpha5() -> SharedArm {
    let mut arm = SimArm::default();
    for (id, name) in [(5, "E"), (4, "D"), (3, "C"), (2, "B")] {
        let mut d = SimDevice::new(id, name, false);
        d.position = 0.1 * id as f64;
        d.velocity = -0.01 * id as f64;
        d.current_a = 0.25 * id as f64;
        arm.devices.push(d);
    }
    let mut jaw = SimDevice::new(1, "jaw", true);
    jaw.position = 0.025; // 25 mm
    jaw.velocity = 0.004; // 4 mm/s
    jaw.current_a = 0.3;
    arm.devices.push(jaw);
    Arc::new(Mutex::new(arm))
}

fn config(path: &std::path::Path) -> BusConfig {
    let j = |name: &str, id: u8, linear: bool| BusJoint {
        name: name.into(),
        device_id: id,
        scale: 1.0,
        offset: 0.0,
        direction: 1.0,
        linear,
    };
    BusConfig {
        protocol: Protocol::Bpl,
        port: path.to_string_lossy().into_owned(),
        baud: 115_200,
        half_duplex: false,
        read_timeout_s: 0.1,
        reconnect_backoff_max_s: 0.2,
        stream_rate_hz: 0.0,
        reply_spin_s: 0.0,
        safe_mode: ArmMode::Hold,
        joints: vec![
            j("E", 5, false),
            j("D", 4, false),
            j("C", 3, false),
            j("B", 2, false),
            j("jaw", 1, true),
        ],
        ..Default::default()
    }
}

fn start(name: &str, arm: &SharedArm, emu: impl FnOnce(BplEmulator) -> BplEmulator) -> BplLink {
    // Tests run in parallel on a small machine: no sub-millisecond spinning here.
    let e = emu(BplEmulator::new(
        arm.clone(),
        115_200,
        WireFaults::default(),
        7,
    ))
    .with_precise_timing(false);
    BplLink::start(link_path(name), e).unwrap()
}

async fn open(cfg: &BusConfig) -> BplBus {
    timeout(T, BplBus::open(cfg)).await.unwrap().unwrap()
}

async fn read(bus: &mut BplBus) -> ArmState {
    let mut s = ArmState::default();
    timeout(T, bus.read_state(&mut s)).await.unwrap().unwrap();
    s
}

/// Wait (bounded) until `f` holds on the simulated arm.
async fn until_arm(arm: &SharedArm, what: &str, f: impl Fn(&SimArm) -> bool) {
    let t0 = tokio::time::Instant::now();
    loop {
        if f(&arm.lock().unwrap()) {
            return;
        }
        assert!(
            t0.elapsed() < T,
            "timed out waiting for {what}: {:?}",
            arm.lock().unwrap()
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

fn mode_of(arm: &SharedArm, id: u8) -> DeviceMode {
    arm.lock().unwrap().device(id).unwrap().mode
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn identify_reports_serial_model_and_firmware() {
    let _rt = crate::realtime::timed();
    let arm = alpha5();
    let link = start("identify", &arm, |e| e);
    let mut bus = open(&config(link.path())).await;
    let infos = timeout(T, bus.identify()).await.unwrap().unwrap();
    assert_eq!(infos.len(), 5);
    for info in &infos {
        assert_eq!(
            info.serial_number.as_deref(),
            Some(
                bpl_device::serial_number_of(info.device_id)
                    .to_string()
                    .as_str()
            ),
            "{info:?}"
        );
        assert_eq!(info.model.as_deref(), Some("5005"));
        assert_eq!(info.firmware.as_deref(), Some("1.12.5"));
    }
    assert_eq!(infos[4].joint, "jaw");
    assert_eq!(infos[4].device_id, 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn read_state_converts_units_and_stamps() {
    let _rt = crate::realtime::timed();
    let arm = alpha5();
    let link = start("units", &arm, |e| e);
    let mut bus = open(&config(link.path())).await;
    let before = std::time::Instant::now();
    let s = read(&mut bus).await;
    assert_eq!(s.n, 5);
    assert!(s.all_fresh(), "{s:?}");
    for (i, id) in [5u8, 4, 3, 2].iter().enumerate() {
        let j = &s.joints[i];
        assert!((j.position - 0.1 * *id as f64).abs() < 1e-6, "{j:?}");
        assert!((j.velocity + 0.01 * *id as f64).abs() < 1e-6, "{j:?}");
        assert!((j.current_a - 0.25 * *id as f64).abs() < 1e-6, "{j:?}");
        assert!(j.stamp.unwrap() >= before);
    }
    let jaw = &s.joints[4];
    assert!((jaw.position - 0.025).abs() < 1e-7, "jaws mm -> m: {jaw:?}");
    assert!(
        (jaw.velocity - 0.004).abs() < 1e-7,
        "jaws mm/s -> m/s: {jaw:?}"
    );
    assert!((jaw.current_a - 0.3).abs() < 1e-6, "mA -> A: {jaw:?}");
    let st = bus.stats();
    assert_eq!(st.frames_sent, 5, "one REQUEST per device: {st:?}");
    assert_eq!(st.frames_received, 15);
    assert!(st.rtt_p50_s > 0.0 && st.rtt_max_s >= st.rtt_p99_s && st.rtt_p99_s >= st.rtt_p50_s);
    // Full duplex: every reply is on the wire back to back, so the last RTT is close to the
    // wire time of 5 requests' first bytes plus 15 replies (~14 ms), not 5 round trips.
    assert!(st.rtt_max_s > 0.012, "wire time is emulated: {st:?}");
    assert_eq!(link.stats().broadcast_reads, 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn emulator_speaks_protocol_units_on_the_wire() {
    let _rt = crate::realtime::timed();
    let arm = alpha5();
    let link = start("raw", &arm, |e| e);
    let mut port = tokio_serial::new(link.path().to_string_lossy(), 115_200)
        .open_native_async()
        .unwrap();
    let mut out = [0u8; 64];
    let mut wire = Vec::new();
    let n = codec::encode_request(1, &[PacketId::POSITION, PacketId::CURRENT], &mut out).unwrap();
    wire.extend_from_slice(&out[..n]);
    // Passive devices ignore control packets.
    let n = codec::encode_mode(2, Mode::Passive, &mut out).unwrap();
    wire.extend_from_slice(&out[..n]);
    let n = codec::encode_f32(2, PacketId::CURRENT, 800.0, &mut out).unwrap();
    wire.extend_from_slice(&out[..n]);
    let n = codec::encode_mode(3, Mode::PositionHold, &mut out).unwrap();
    wire.extend_from_slice(&out[..n]);
    let n = codec::encode_f32(3, PacketId::CURRENT, 800.0, &mut out).unwrap();
    wire.extend_from_slice(&out[..n]);
    let n = codec::encode_limits(4, PacketId::POSITION_LIMITS, 1.5, -1.0, &mut out).unwrap();
    wire.extend_from_slice(&out[..n]);
    AsyncWriteExt::write_all(&mut port, &wire).await.unwrap();

    let mut dec = Decoder::new();
    let mut got = Vec::new();
    let mut buf = [0u8; 256];
    while got.len() < 2 {
        let n = timeout(T, port.read(&mut buf)).await.unwrap().unwrap();
        let mut rest = &buf[..n];
        while let Some(p) = dec.next_packet(&mut rest) {
            got.push(p);
        }
    }
    assert_eq!(got[0].packet_id, PacketId::POSITION);
    assert_eq!(got[0].device_id, 1);
    assert_eq!(got[0].f32(), Some(25.0), "jaws report mm");
    assert_eq!(got[1].packet_id, PacketId::CURRENT);
    assert_eq!(got[1].f32(), Some(300.0), "current in mA");
    until_arm(&arm, "current on device 3", |a| {
        a.device(3).unwrap().mode == DeviceMode::Current(0.8)
    })
    .await;
    until_arm(&arm, "limits on device 4", |a| {
        a.device(4).unwrap().position_limits == Some((-1.0, 1.5))
    })
    .await;
    assert_eq!(mode_of(&arm, 2), DeviceMode::Off, "passive ignores CURRENT");
    assert_eq!(link.stats().ignored_commands, 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn commands_and_modes_reach_the_arm() {
    let _rt = crate::realtime::timed();
    let arm = alpha5();
    let link = start("commands", &arm, |e| e);
    let mut bus = open(&config(link.path())).await;
    let kinds = bus.command_kinds();
    assert!(kinds.current && kinds.velocity && kinds.position);
    // Not enabled yet: refused, and nothing is sent.
    let cmds = [
        JointCommand::Current(0.5),
        JointCommand::Position(0.3),
        JointCommand::Velocity(0.2),
        JointCommand::None,
        JointCommand::Position(0.01),
    ];
    let r = timeout(T, bus.write(&cmds)).await.unwrap();
    assert!(matches!(r, Err(BusError::Unsupported { .. })), "{r:?}");

    timeout(T, bus.set_mode(ArmMode::Enabled))
        .await
        .unwrap()
        .unwrap();
    until_arm(&arm, "hold after enable", |a| {
        a.devices.iter().all(|d| d.mode == DeviceMode::Hold)
    })
    .await;
    timeout(T, bus.write(&cmds)).await.unwrap().unwrap();
    until_arm(&arm, "commands", |a| {
        a.device(5).unwrap().mode == DeviceMode::Current(0.5)
            && a.device(4).unwrap().mode == DeviceMode::Position(0.3f32 as f64)
            && a.device(3).unwrap().mode == DeviceMode::Velocity(0.2f32 as f64)
            && a.device(2).unwrap().mode == DeviceMode::Hold
            && matches!(a.device(1).unwrap().mode, DeviceMode::Position(x) if (x - 0.01).abs() < 1e-7)
    })
    .await;

    timeout(T, bus.set_mode(ArmMode::Passive))
        .await
        .unwrap()
        .unwrap();
    until_arm(&arm, "passive", |a| {
        a.devices.iter().all(|d| d.mode == DeviceMode::Off)
    })
    .await;
    let r = timeout(T, bus.write(&cmds)).await.unwrap();
    assert!(matches!(r, Err(BusError::Unsupported { .. })), "{r:?}");

    timeout(T, bus.set_mode(ArmMode::Hold))
        .await
        .unwrap()
        .unwrap();
    until_arm(&arm, "hold", |a| {
        a.devices.iter().all(|d| d.mode == DeviceMode::Hold)
    })
    .await;

    timeout(T, bus.set_mode(ArmMode::Enabled))
        .await
        .unwrap()
        .unwrap();
    timeout(T, bus.write(&cmds)).await.unwrap().unwrap();
    until_arm(&arm, "current again", |a| {
        a.device(5).unwrap().mode == DeviceMode::Current(0.5)
    })
    .await;
    // Dropping the driver leaves the arm in the safe mode (hold).
    drop(bus);
    until_arm(&arm, "safe mode on drop", |a| {
        a.devices.iter().all(|d| d.mode == DeviceMode::Hold)
    })
    .await;
}

/// Torque mode over the serial line, on an arm whose emulator declares it (as a Bravo MKII
/// would; the Alpha's own file does not): MODE 0x30 and TORQUE in N·m reach the devices.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn torque_commands_reach_a_torque_mode_arm_over_the_pty() {
    let _rt = crate::realtime::timed();
    let arm = alpha5();
    let link = start("torque", &arm, |e| e.with_torque_mode(true));
    let mut cfg = config(link.path());
    cfg.torque_interface = TorqueInterface::Torque;
    cfg.joints[1].direction = -1.0;
    let mut bus = open(&cfg).await;
    assert!(bus.command_kinds().torque);
    timeout(T, bus.set_mode(ArmMode::Enabled))
        .await
        .unwrap()
        .unwrap();
    let cmds = [
        JointCommand::Torque(1.5),
        JointCommand::Torque(0.5),
        JointCommand::None,
        JointCommand::Current(0.2),
        JointCommand::None,
    ];
    timeout(T, bus.write(&cmds)).await.unwrap().unwrap();
    until_arm(&arm, "torque set-points", |a| {
        a.device(5).unwrap().mode == DeviceMode::Torque(1.5)
            && a.device(4).unwrap().mode == DeviceMode::Torque(-0.5)
            && a.device(3).unwrap().mode == DeviceMode::Hold
            && matches!(a.device(2).unwrap().mode, DeviceMode::Current(i) if (i - 0.2).abs() < 1e-9)
    })
    .await;
    let st = link.stats();
    assert_eq!(st.last_torque, Some((4, -0.5)));
    assert_eq!(st.unsupported + st.ignored_commands, 0, "{st:?}");
    // the state still reads (the devices report current in torque mode too)
    assert!(read(&mut bus).await.all_fresh());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_silent_device_goes_stale_the_others_stay_fresh() {
    let _rt = crate::realtime::timed();
    let arm = alpha5();
    let link = start("silent", &arm, |e| e);
    let mut bus = open(&config(link.path())).await;
    let s0 = read(&mut bus).await;
    assert!(s0.all_fresh());
    link.faults().lock().unwrap().silent_devices = vec![3];
    arm.lock().unwrap().device_mut(5).unwrap().position = 0.77;
    let t0 = std::time::Instant::now();
    let s1 = read(&mut bus).await;
    let took = t0.elapsed();
    let c = &s1.joints[2];
    assert!(c.stale, "{c:?}");
    assert_eq!(
        c.stamp, s0.joints[2].stamp,
        "stale keeps the stamp of arrival"
    );
    assert_eq!(c.position, s0.joints[2].position);
    for i in [0, 1, 3, 4] {
        assert!(!s1.joints[i].stale, "joint {i}: {:?}", s1.joints[i]);
    }
    assert!((s1.joints[0].position - 0.77).abs() < 1e-6);
    assert!(bus.stats().timeouts >= 1);
    assert!(took < Duration::from_millis(500), "bounded wait: {took:?}");
    // Back again.
    link.faults().lock().unwrap().silent_devices.clear();
    let s2 = read(&mut bus).await;
    assert!(s2.all_fresh(), "{s2:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn corrupted_frames_are_counted_and_dropped() {
    let _rt = crate::realtime::timed();
    let arm = alpha5();
    let link = start("corrupt", &arm, |e| e.with_corrupt_every(40));
    let mut bus = open(&config(link.path())).await;
    let mut stale = 0u64;
    for _ in 0..24 {
        let s = read(&mut bus).await;
        stale += s.joints().iter().filter(|j| j.stale).count() as u64;
    }
    tokio::time::sleep(Duration::from_millis(20)).await;
    let emu = link.stats();
    let st = bus.stats();
    assert_eq!(emu.corrupted, 24 * 15 / 40, "{emu:?}");
    // A flipped bit is a CRC error, or a length error when it hits the LENGTH byte.
    let bad = st.crc_errors + st.framing_errors;
    assert_eq!(
        bad, emu.corrupted,
        "every corrupted frame is caught: {st:?}"
    );
    assert!(st.crc_errors > 0);
    assert_eq!(st.frames_received + bad, emu.frames_sent);
    // Each corrupted reply costs exactly one joint one cycle; the next frames are good.
    assert_eq!(stale, emu.corrupted);
    assert_eq!(st.timeouts, emu.corrupted);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unplug_and_replug_reconnects() {
    let _rt = crate::realtime::timed();
    let arm = alpha5();
    let mut link = start("plug", &arm, |e| e);
    let mut bus = open(&config(link.path())).await;
    assert!(read(&mut bus).await.all_fresh());
    timeout(T, link.unplug()).await.unwrap().unwrap();
    let mut s = ArmState::default();
    let r = timeout(T, bus.read_state(&mut s)).await.unwrap();
    assert!(matches!(r, Err(BusError::Disconnected { .. })), "{r:?}");
    assert!(!bus.is_connected());
    // While unplugged every call fails fast with Disconnected.
    for _ in 0..5 {
        let r = timeout(T, bus.read_state(&mut s)).await.unwrap();
        assert!(matches!(r, Err(BusError::Disconnected { .. })), "{r:?}");
        tokio::time::sleep(Duration::from_millis(30)).await;
    }
    link.replug().unwrap();
    let t0 = tokio::time::Instant::now();
    loop {
        match timeout(T, bus.read_state(&mut s)).await.unwrap() {
            Ok(()) => break,
            Err(BusError::Disconnected { .. }) => {}
            Err(e) => panic!("{e}"),
        }
        assert!(t0.elapsed() < Duration::from_secs(3), "no reconnect");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert!(s.all_fresh(), "{s:?}");
    assert_eq!(bus.stats().reconnects, 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn streaming_mode_reads_without_requests() {
    let _rt = crate::realtime::timed();
    let arm = alpha5();
    let link = start("stream", &arm, |e| e);
    let mut cfg = config(link.path());
    cfg.stream_rate_hz = 50.0;
    let mut bus = open(&cfg).await;
    assert!(bus.is_streaming());
    let sent_after_open = bus.stats().frames_sent;
    assert_eq!(
        sent_after_open, 10,
        "HEARTBEAT_SET + HEARTBEAT_FREQUENCY per device"
    );
    let t0 = std::time::Instant::now();
    let mut fresh = 0;
    for _ in 0..10 {
        let s = read(&mut bus).await;
        fresh += usize::from(s.all_fresh());
        assert!((s.joints[4].position - 0.025).abs() < 1e-7);
    }
    let dt = t0.elapsed().as_secs_f64();
    assert!(fresh >= 9, "{fresh}");
    assert_eq!(
        bus.stats().frames_sent,
        sent_after_open,
        "no requests while streaming"
    );
    // 10 fresh sets at 50 Hz take about 0.2 s.
    assert!(dt > 0.12 && dt < 1.0, "{dt}");
    // Disable stops the stream.
    timeout(T, bus.set_mode(ArmMode::Disabled))
        .await
        .unwrap()
        .unwrap();
    assert!(!bus.is_streaming());
    tokio::time::sleep(Duration::from_millis(100)).await;
    let a = link.stats().frames_sent;
    tokio::time::sleep(Duration::from_millis(150)).await;
    assert_eq!(link.stats().frames_sent, a, "stream stopped");
    // Enabling starts it again; dropping stops it.
    timeout(T, bus.set_mode(ArmMode::Enabled))
        .await
        .unwrap()
        .unwrap();
    assert!(read(&mut bus).await.all_fresh());
    drop(bus);
    tokio::time::sleep(Duration::from_millis(100)).await;
    let a = link.stats().frames_sent;
    tokio::time::sleep(Duration::from_millis(150)).await;
    assert_eq!(link.stats().frames_sent, a, "stream stopped on drop");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_and_force_torque() {
    let _rt = crate::realtime::timed();
    let arm = alpha5();
    {
        let mut a = arm.lock().unwrap();
        let d = a.device_mut(4).unwrap();
        d.temperature_c = 41.5;
        d.supply_voltage_v = 23.5;
        d.over_temperature = true;
    }
    let link = start("health", &arm, |e| e);
    let mut bus = open(&config(link.path())).await;
    let h = timeout(T, bus.health()).await.unwrap().unwrap();
    assert_eq!(h.devices.len(), 5);
    let d = h.devices.iter().find(|d| d.device_id == 4).unwrap();
    assert_eq!(d.temperature_c, Some(41.5));
    assert_eq!(d.supply_voltage_v, Some(23.5));
    assert_eq!(d.hardware_flags, codec::status_flags::OVER_TEMPERATURE);
    let e = h.devices.iter().find(|d| d.device_id == 5).unwrap();
    assert_eq!(e.temperature_c, Some(25.0));
    assert_eq!(e.hardware_flags, 0);
    assert!(h.force_torque.is_none(), "Alpha 5 has no F/T sensor");
    assert_eq!(
        bus.stats().timeouts,
        0,
        "a missing F/T sensor is not a timeout"
    );

    arm.lock().unwrap().force_torque = Some([1.0, -2.0, 3.0, 0.1, -0.2, 0.3]);
    let h = timeout(T, bus.health()).await.unwrap().unwrap();
    let w = h.force_torque.unwrap();
    assert_eq!(w.force_n, [1.0, -2.0, 3.0]);
    for (a, b) in w.torque_nm.iter().zip([0.1, -0.2, 0.3]) {
        assert!((a - b).abs() < 1e-6);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn half_duplex_one_device_at_a_time() {
    let _rt = crate::realtime::timed();
    let arm = alpha5();
    let link = start("rs485", &arm, |e| {
        e.with_half_duplex(Duration::from_micros(200))
    });
    let mut cfg = config(link.path());
    cfg.half_duplex = true;
    let mut bus = open(&cfg).await;
    for _ in 0..3 {
        assert!(read(&mut bus).await.all_fresh());
    }
    let infos = timeout(T, bus.identify()).await.unwrap().unwrap();
    assert!(infos.iter().all(|i| i.serial_number.is_some()));
    let st = bus.stats();
    // Half duplex: per-device RTT ~ request + 3 replies + turnaround (~3.5 ms), far below
    // the full-duplex pipelined figure (~14 ms for the last device).
    // (the upper bound leaves room for a loaded machine and still tells half from full duplex)
    assert!(st.rtt_p50_s > 0.003 && st.rtt_p50_s < 0.012, "{st:?}");
    assert_eq!(link.stats().broadcast_reads, 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn status_flags_are_sent_at_1_hz_while_set() {
    let _rt = crate::realtime::timed();
    let arm = alpha5();
    arm.lock().unwrap().device_mut(2).unwrap().stalled = true;
    let link = start("flags", &arm, |e| e);
    let mut port = tokio_serial::new(link.path().to_string_lossy(), 115_200)
        .open_native_async()
        .unwrap();
    let mut dec = Decoder::new();
    let mut buf = [0u8; MAX_WIRE];
    let t0 = tokio::time::Instant::now();
    let mut seen = Vec::new();
    while seen.len() < 2 {
        let n = timeout(Duration::from_secs(3), port.read(&mut buf))
            .await
            .unwrap()
            .unwrap();
        let mut rest = &buf[..n];
        while let Some(p) = dec.next_packet(&mut rest) {
            assert_eq!(p.packet_id, PacketId::HARDWARE_STATUS_FLAGS);
            assert_eq!(p.device_id, 2);
            assert_eq!(
                codec::parse_status_flags(p.data()),
                Some(codec::status_flags::STALLED)
            );
            seen.push(t0.elapsed());
        }
    }
    // 1 Hz, with room for a loaded machine's scheduling (0.5 or 2 Hz would fail)
    let gap = seen[1] - seen[0];
    assert!(
        gap > Duration::from_millis(800) && gap < Duration::from_millis(1250),
        "{gap:?}"
    );
}

/// A real Bravo reports its continuous joints (G, D, B) in [0, 2π): so does the emulator on a
/// pty, the plant's truth unwrapped; a POSITION at the reading holds the joint where it is.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn continuous_joints_are_reported_within_a_turn_and_held_where_they_are() {
    use std::f64::consts::TAU;
    let _rt = crate::realtime::timed();
    let arm = alpha5();
    {
        let mut a = arm.lock().unwrap();
        let d = a.device_mut(4).unwrap(); // D at -0.05, continuous
        d.continuous = true;
        d.position = -0.05;
        let b = a.device_mut(2).unwrap(); // B at 10 rad, continuous
        b.continuous = true;
        b.position = 10.0;
        let c = a.device_mut(3).unwrap(); // C limited: as it is, out of a turn or not
        c.position = -0.4;
    }
    let link = start("continuous", &arm, |e| e);
    let mut bus = open(&config(link.path())).await;
    let s = read(&mut bus).await;
    // bus order E D C B jaw
    assert!((s.joints[1].position - (TAU - 0.05)).abs() < 1e-5, "{s:?}");
    assert!((s.joints[3].position - (10.0 - TAU)).abs() < 1e-5, "{s:?}");
    assert!((s.joints[2].position + 0.4).abs() < 1e-5, "{s:?}");
    assert!((s.joints[0].position - 0.5).abs() < 1e-5, "{s:?}");
    assert_eq!(arm.lock().unwrap().device(4).unwrap().position, -0.05);
    // a position set-point at the reading: the joint stays, it does not turn round
    timeout(T, bus.set_mode(ArmMode::Enabled))
        .await
        .unwrap()
        .unwrap();
    let mut cmd = [JointCommand::None; 5];
    cmd[1] = JointCommand::Position(s.joints[1].position);
    cmd[3] = JointCommand::Position(s.joints[3].position);
    timeout(T, bus.write(&cmd)).await.unwrap().unwrap();
    until_arm(&arm, "position modes", |a| {
        matches!(a.device(4).map(|d| d.mode), Some(DeviceMode::Position(_)))
            && matches!(a.device(2).map(|d| d.mode), Some(DeviceMode::Position(_)))
    })
    .await;
    let goal = |id| match mode_of(&arm, id) {
        DeviceMode::Position(p) => p,
        m => panic!("{m:?}"),
    };
    assert!((goal(4) + 0.05).abs() < 1e-5, "{}", goal(4));
    assert!((goal(2) - 10.0).abs() < 1e-5, "{}", goal(2));
}
