//! The BPL driver over UDP against the BPL emulator (and a hand-made arm) on loopback.
//!
//! Every wait is bounded; timing bounds are loose (the machine may be loaded).

use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use mavarm::arm::bpl::codec::{self, Decoder, PacketId, MAX_WIRE};
use mavarm::arm::bpl::BplUdpBus;
use mavarm::arm::{
    ArmBus, ArmMode, ArmState, BusConfig, BusError, BusJoint, Driver, JointCommand,
    TorqueInterface, WatchdogMode,
};
use mavarm::config::{to_model, ArmFile, JointMap};
use mavarm::control::{JointPd, JointPdGains};
use mavarm::joints::JointVec;
use mavarm::model::Model;
use mavarm::runtime::{Command, Cycle, CycleConfig};
use mavarm_sitl::bpl_device::{BplEmulator, BplUdpServer};
use mavarm_sitl::io::{DeviceMode, SharedArm, SimArm, SimDevice, WireFaults};
use mavarm_sitl::plant::{FixedBase, Plant, PlantConfig};
use mavarm_sitl::scenario::SimSetup;
use tokio::net::UdpSocket;
use tokio::time::timeout;

const T: Duration = Duration::from_secs(10);
/// Bravo 7: G..B = 7..2, jaws A = 1.
const IDS: [u8; 7] = [7, 6, 5, 4, 3, 2, 1];
const FT: [f64; 6] = [1.5, -2.0, 10.25, 0.125, -0.5, 0.75];

fn bravo7(ft: bool) -> SharedArm {
    let mut arm = SimArm::default();
    for id in IDS {
        let jaw = id == 1;
        let mut d = SimDevice::new(id, format!("j{id}"), jaw);
        if jaw {
            d.position = 0.025;
            d.velocity = 0.004;
        } else {
            d.position = 0.1 * id as f64;
            d.velocity = -0.01 * id as f64;
        }
        d.current_a = 0.25 * id as f64;
        arm.devices.push(d);
    }
    arm.force_torque = ft.then_some(FT);
    Arc::new(Mutex::new(arm))
}

fn config(addr: SocketAddr) -> BusConfig {
    let mut c = BusConfig::udp(addr.to_string());
    c.bind = "127.0.0.1:0".into();
    c.read_timeout_s = 0.2;
    c.reconnect_backoff_max_s = 0.2;
    c.lost_after_s = 2.0;
    for id in IDS {
        c.joints.push(if id == 1 {
            BusJoint::jaw(1)
        } else {
            BusJoint::new(&format!("j{id}"), id)
        });
    }
    c
}

async fn serve(arm: &SharedArm, faults: WireFaults) -> BplUdpServer {
    let emu = BplEmulator::new(arm.clone(), 115_200, faults, 3).with_precise_timing(false);
    BplUdpServer::start("127.0.0.1:0".parse().unwrap(), emu)
        .await
        .unwrap()
}

async fn open(cfg: &BusConfig) -> BplUdpBus {
    timeout(T, BplUdpBus::open(cfg)).await.unwrap().unwrap()
}

async fn read(bus: &mut BplUdpBus) -> ArmState {
    let mut s = ArmState::default();
    timeout(T, bus.read_state(&mut s)).await.unwrap().unwrap();
    s
}

fn check_values(s: &ArmState) {
    assert_eq!(s.n, 7);
    for (i, id) in IDS.iter().enumerate() {
        let j = &s.joints[i];
        assert!(!j.stale, "joint {id} stale: {s:?}");
        let (p, v) = if *id == 1 {
            (0.025, 0.004)
        } else {
            (0.1 * *id as f64, -0.01 * *id as f64)
        };
        assert!((j.position - p).abs() < 1e-5, "{id}: {}", j.position);
        assert!((j.velocity - v).abs() < 1e-5, "{id}: {}", j.velocity);
        assert!((j.current_a - 0.25 * *id as f64).abs() < 1e-4, "{id}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reads_positions_velocities_currents_and_force_torque() {
    let _rt = crate::realtime::timed();
    let arm = bravo7(true);
    let server = serve(&arm, WireFaults::default()).await;
    let mut cfg = config(server.addr());
    cfg.force_torque = true;
    // Through Driver::open: nothing above the driver knows the transport.
    let mut bus = timeout(T, Driver::open(&cfg)).await.unwrap().unwrap();
    assert!(matches!(bus, Driver::BplUdp(_)));
    let mut s = ArmState::default();
    timeout(T, bus.read_state(&mut s)).await.unwrap().unwrap();
    check_values(&s);
    let infos = timeout(T, bus.identify()).await.unwrap().unwrap();
    assert_eq!(infos.len(), 7);
    for i in &infos {
        assert_eq!(
            i.serial_number.as_deref(),
            Some(&*(40_000 + i.device_id as u32).to_string())
        );
        assert_eq!(i.firmware.as_deref(), Some("1.12.5"));
    }
    // The F/T sensor rides in every cycle's datagram with bus.force_torque.
    let t0 = tokio::time::Instant::now();
    let w = loop {
        timeout(T, bus.read_state(&mut s)).await.unwrap().unwrap();
        let h = timeout(T, bus.health()).await.unwrap().unwrap();
        if let Some(w) = h.force_torque {
            assert_eq!(h.devices.len(), 7);
            assert_eq!(h.devices[0].supply_voltage_v, Some(24.0));
            break w;
        }
        assert!(t0.elapsed() < T, "no wrench");
    };
    for k in 0..3 {
        assert!((w.force_n[k] - FT[k]).abs() < 1e-5);
        assert!((w.torque_nm[k] - FT[3 + k]).abs() < 1e-5);
    }
    let st = bus.stats();
    assert_eq!(st.crc_errors + st.framing_errors, 0, "{st:?}");
    assert!(st.rtt_p50_s > 0.0);
    // One reply per datagram from the emulator, many packets per datagram from the host.
    let es = server.stats();
    assert_eq!(es.datagrams_sent, es.frames_sent, "{es:?}");
    assert!(es.frames_received > es.datagrams_received, "{es:?}");
}

/// An emulated arm and the driver on it, enabled, after one lock-step read (by its end the
/// emulator has handled the MODE packets).
async fn enabled(arm: &SharedArm) -> (BplUdpServer, BplUdpBus) {
    let server = serve(arm, WireFaults::default()).await;
    let mut bus = open(&config(server.addr())).await;
    timeout(T, bus.set_mode(ArmMode::Enabled))
        .await
        .unwrap()
        .unwrap();
    read(&mut bus).await;
    (server, bus)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn commands_and_the_request_share_one_datagram_per_cycle() {
    let _rt = crate::realtime::timed();
    let arm = bravo7(false);
    let (server, mut bus) = enabled(&arm).await;
    let before = server.stats();
    let mut cmds = [JointCommand::Current(0.5); 7];
    cmds[6] = JointCommand::Position(0.01);
    timeout(T, bus.write(&cmds)).await.unwrap().unwrap();
    assert!(timeout(T, bus.settle()).await.unwrap().unwrap());
    let s = read(&mut bus).await;
    assert!(s.all_fresh());
    let after = server.stats();
    assert_eq!(after.datagrams_received - before.datagrams_received, 1);
    // 7 commands + one REQUEST to 0xFF.
    assert_eq!(after.frames_received - before.frames_received, 8);
    assert_eq!(after.frames_sent - before.frames_sent, 21);
    let a = arm.lock().unwrap();
    assert_eq!(a.device(7).unwrap().mode, DeviceMode::Current(0.5));
    assert_eq!(a.device(1).unwrap().mode, DeviceMode::Position(0.01));
}

/// The emulator's counters once `done` holds (bounded), and 20 ms more for any excess to show.
async fn settled(
    server: &BplUdpServer,
    done: impl Fn(&mavarm_sitl::bpl_device::EmuStats) -> bool,
) -> mavarm_sitl::bpl_device::EmuStats {
    let t0 = tokio::time::Instant::now();
    while !done(&server.stats()) {
        assert!(
            t0.elapsed() < T,
            "emulator never got there: {:?}",
            server.stats()
        );
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    tokio::time::sleep(Duration::from_millis(20)).await;
    server.stats()
}

/// While the cycle runs, a health poll sends nothing and waits for nothing: its REQUEST goes
/// in the next cycle datagram, and the answers are there at the poll after. A cycle that
/// writes nothing polls, so that the next read does not have to ask and wait.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_health_poll_and_a_poll_ride_in_the_cycles_datagrams() {
    let _rt = crate::realtime::timed();
    let arm = bravo7(false);
    let (server, mut bus) = enabled(&arm).await;
    let cmds = [JointCommand::Current(0.5); 7];
    timeout(T, bus.write(&cmds)).await.unwrap().unwrap();
    assert!(timeout(T, bus.settle()).await.unwrap().unwrap());
    read(&mut bus).await;
    // cycling: the health poll returns what is known (nothing yet) without a datagram
    let before = server.stats();
    let h = timeout(T, bus.health()).await.unwrap().unwrap();
    assert_eq!(server.stats().datagrams_received, before.datagrams_received);
    assert_eq!(h.devices.len(), 7);
    assert!(h.devices.iter().all(|d| d.temperature_c.is_none()), "{h:?}");
    // the next write carries it: 7 commands + the cycle REQUEST + the health REQUEST + the
    // F/T sensor's (not configured: the health poll looks for it)
    timeout(T, bus.write(&cmds)).await.unwrap().unwrap();
    assert!(timeout(T, bus.settle()).await.unwrap().unwrap());
    // (the emulator counts a packet when it acts on it: the replies to the first request
    // may be out before the last request is counted)
    let after = settled(&server, |s| s.frames_sent - before.frames_sent >= 42).await;
    let s = read(&mut bus).await;
    assert!(s.all_fresh());
    assert_eq!(after.datagrams_received - before.datagrams_received, 1);
    assert_eq!(after.frames_received - before.frames_received, 10);
    // 21 state replies + 7 × (temperature, voltage, flags)
    assert_eq!(after.frames_sent - before.frames_sent, 42);
    let h = timeout(T, bus.health()).await.unwrap().unwrap();
    for d in &h.devices {
        assert!(d.temperature_c.is_some(), "{d:?}");
        assert_eq!(d.supply_voltage_v, Some(24.0), "{d:?}");
    }
    // a cycle without commands: poll() sends the requests (the cycle's, and the health poll's
    // just asked for) once, and the next read finds the replies without asking again
    let before = server.stats();
    timeout(T, bus.poll()).await.unwrap().unwrap();
    timeout(T, bus.poll()).await.unwrap().unwrap();
    assert!(timeout(T, bus.settle()).await.unwrap().unwrap());
    let after = settled(&server, |s| s.frames_received - before.frames_received >= 3).await;
    let s = read(&mut bus).await;
    assert!(s.all_fresh());
    assert_eq!(after.datagrams_received - before.datagrams_received, 1);
    assert_eq!(
        after.frames_received - before.frames_received,
        3,
        "{after:?}"
    );
}

/// A hand-made arm on a socket: answers each datagram with `reply(request)`.
async fn fake_arm(
    reply: impl Fn(&[u8]) -> Vec<u8> + Send + 'static,
) -> (SocketAddr, tokio::task::JoinHandle<()>) {
    let sock = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let addr = sock.local_addr().unwrap();
    let h = tokio::spawn(async move {
        let mut buf = [0u8; 2048];
        while let Ok((n, from)) = sock.recv_from(&mut buf).await {
            let out = reply(&buf[..n]);
            if !out.is_empty() {
                let _ = sock.send_to(&out, from).await;
            }
        }
    });
    (addr, h)
}

/// Every joint's POSITION (0.1·id), VELOCITY, CURRENT wire bytes, one after the other.
fn all_replies(garbage: bool) -> Vec<u8> {
    let mut out = Vec::new();
    let mut b = [0u8; MAX_WIRE];
    for id in IDS {
        if garbage {
            out.extend_from_slice(&[0x42, 0x17, 0x99, 0x00]);
        }
        for (pid, v) in [
            (
                PacketId::POSITION,
                if id == 1 { 25.0 } else { 0.1 * id as f32 },
            ),
            (
                PacketId::VELOCITY,
                if id == 1 { 4.0 } else { -0.01 * id as f32 },
            ),
            (PacketId::CURRENT, 250.0 * id as f32),
        ] {
            let n = codec::encode_f32(id, pid, v, &mut b).unwrap();
            out.extend_from_slice(&b[..n]);
        }
    }
    if garbage {
        out.extend_from_slice(&[0x07, 0x01, 0x02]); // a partial packet at the end
    }
    out
}

fn is_cycle_request(d: &[u8]) -> bool {
    let mut dec = Decoder::new();
    let mut yes = false;
    codec::split_datagram(&mut dec, d, |p| {
        yes |= p.packet_id == PacketId::REQUEST && p.device_id == 0xFF;
    });
    yes
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn all_replies_in_one_datagram_are_understood() {
    let _rt = crate::realtime::timed();
    let (addr, h) = fake_arm(|d| {
        if is_cycle_request(d) {
            all_replies(false)
        } else {
            Vec::new()
        }
    })
    .await;
    let mut bus = open(&config(addr)).await;
    let s = read(&mut bus).await;
    check_values(&s);
    let st = bus.stats();
    assert_eq!(st.frames_received, 21);
    assert_eq!(st.crc_errors + st.framing_errors, 0);
    h.abort();
}

/// Replies that came while the cycle's thread slept through the end of its period (a blocking
/// sleep, as `sleep_until_fine` ends, during which no reactor runs) are read by the next read,
/// not left stale: the runtime here has one thread, so its reactor runs only when the test
/// awaits something that is not ready, and the arm is a plain socket on a thread of its own.
#[tokio::test]
async fn replies_that_came_while_the_thread_slept_are_read() {
    let _rt = crate::realtime::timed();
    let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    sock.set_read_timeout(Some(T)).unwrap();
    let addr = sock.local_addr().unwrap();
    let arm = std::thread::spawn(move || {
        let mut buf = [0u8; 2048];
        let mut answered = 0;
        while answered < 6 {
            let Ok((n, from)) = sock.recv_from(&mut buf) else {
                break;
            };
            if is_cycle_request(&buf[..n]) {
                sock.send_to(&all_replies(false), from).unwrap();
                answered += 1;
            }
        }
        answered
    });
    let mut bus = open(&config(addr)).await;
    read(&mut bus).await;
    for k in 0..5 {
        timeout(T, bus.write(&[JointCommand::None; 7]))
            .await
            .unwrap()
            .unwrap();
        std::thread::sleep(Duration::from_millis(20));
        let s = read(&mut bus).await;
        let stale = s.joints[..7].iter().filter(|j| j.stale).count();
        assert_eq!(stale, 0, "cycle {k}: {stale} joints stale");
        check_values(&s);
    }
    assert_eq!(arm.join().unwrap(), 6);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_between_packets_is_counted_and_the_good_packets_read() {
    let _rt = crate::realtime::timed();
    let (addr, h) = fake_arm(|d| {
        if is_cycle_request(d) {
            all_replies(true)
        } else {
            Vec::new()
        }
    })
    .await;
    let mut bus = open(&config(addr)).await;
    let s = read(&mut bus).await;
    check_values(&s);
    let st = bus.stats();
    assert_eq!(st.frames_received, 21, "{st:?}");
    // 7 junk frames and the partial tail.
    assert!(st.framing_errors + st.crc_errors >= 8, "{st:?}");
    h.abort();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn corrupt_and_dropped_replies_leave_stale_joints_not_wrong_ones() {
    let _rt = crate::realtime::timed();
    let arm = bravo7(false);
    let faults = WireFaults {
        corrupt_byte_rate: 0.2,
        drop_reply_rate: 0.1,
        ..WireFaults::default()
    };
    let server = serve(&arm, faults).await;
    let mut cfg = config(server.addr());
    cfg.read_timeout_s = 0.05;
    let mut bus = open(&cfg).await;
    let mut stale = 0;
    for _ in 0..30 {
        let s = read(&mut bus).await;
        for (i, id) in IDS.iter().enumerate() {
            let j = &s.joints[i];
            if j.stale {
                stale += 1;
            } else if *id != 1 {
                assert!((j.position - 0.1 * *id as f64).abs() < 1e-5);
            }
        }
    }
    let st = bus.stats();
    assert!(st.crc_errors > 0, "{st:?}");
    assert!(stale > 0 && st.timeouts > 0, "{st:?}");
    assert!(server.stats().dropped > 0);
}

async fn silent_arm_goes_to(mode: WatchdogMode, byte: u8) {
    let arm = bravo7(false);
    let server = serve(&arm, WireFaults::default()).await;
    let mut cfg = config(server.addr());
    cfg.watchdog_mode = mode;
    cfg.read_timeout_s = 0.05;
    cfg.lost_after_s = 1.5;
    let mut bus = open(&cfg).await;
    timeout(T, bus.set_mode(ArmMode::Enabled))
        .await
        .unwrap()
        .unwrap();
    let cmds = [JointCommand::Current(0.3); 7];
    timeout(T, bus.write(&cmds)).await.unwrap().unwrap();
    assert!(timeout(T, bus.settle()).await.unwrap().unwrap());
    let s = read(&mut bus).await;
    assert!(s.all_fresh());
    assert_eq!(
        arm.lock().unwrap().device(4).unwrap().mode,
        DeviceMode::Current(0.3)
    );
    // The arm still listens but stops answering.
    server.faults().lock().unwrap().drop_reply_rate = 1.0;
    let t0 = tokio::time::Instant::now();
    let mut saw_stale = false;
    let mut tripped_at = None;
    let lost = loop {
        let mut s = ArmState::default();
        let r = timeout(T, bus.read_state(&mut s)).await.unwrap();
        if let Err(e) = r {
            break e;
        }
        if s.joints[..7].iter().all(|j| j.stale && j.stamp.is_some()) {
            saw_stale = true;
        }
        if let Err(e) = timeout(T, bus.write(&cmds)).await.unwrap() {
            break e;
        }
        if bus.watchdog_tripped() && tripped_at.is_none() {
            tripped_at = Some(t0.elapsed());
        }
        assert!(t0.elapsed() < T, "never lost");
        tokio::time::sleep(Duration::from_millis(5)).await;
    };
    assert!(saw_stale);
    let tripped_at = tripped_at.expect("the watchdog never tripped");
    assert!(
        tripped_at >= Duration::from_millis(250) && tripped_at < Duration::from_millis(1500),
        "{tripped_at:?}"
    );
    // The emulator saw the safe mode; the devices hold.
    assert_eq!(server.stats().last_mode, Some(byte));
    for id in IDS {
        assert_eq!(
            arm.lock().unwrap().device(id).unwrap().mode,
            DeviceMode::Hold,
            "{id}"
        );
    }
    // And no reply for lost_after_s is a lost arm.
    assert!(matches!(lost, BusError::Disconnected { .. }), "{lost:?}");
    assert!(
        t0.elapsed() >= Duration::from_millis(1400),
        "{:?}",
        t0.elapsed()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_silent_arm_gives_stale_joints_then_position_hold() {
    let _rt = crate::realtime::timed();
    silent_arm_goes_to(WatchdogMode::PositionHold, 0x1D).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_silent_arm_gives_stale_joints_then_zero_velocity() {
    let _rt = crate::realtime::timed();
    silent_arm_goes_to(WatchdogMode::ZeroVelocity, 0x15).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reconnects_after_the_emulator_restarts() {
    let _rt = crate::realtime::timed();
    let arm = bravo7(false);
    let mut server = serve(&arm, WireFaults::default()).await;
    let mut bus = open(&config(server.addr())).await;
    check_values(&read(&mut bus).await);
    server.halt().await.unwrap();
    // ICMP port unreachable (or silence) makes the arm lost.
    let t0 = tokio::time::Instant::now();
    loop {
        let mut s = ArmState::default();
        match timeout(T, bus.read_state(&mut s)).await.unwrap() {
            Err(BusError::Disconnected { port, .. }) => {
                assert!(port.starts_with("udp://"), "{port}");
                break;
            }
            Err(e) => panic!("{e:?}"),
            Ok(()) => assert!(s.joints[..7].iter().all(|j| j.stale)),
        }
        assert!(t0.elapsed() < T, "never lost");
    }
    assert!(!bus.is_connected());
    // Down while it is: every call says so at once, the back-off keeps trying.
    let mut s = ArmState::default();
    assert!(bus.read_state(&mut s).await.is_err());
    server.restart().await.unwrap();
    let t0 = tokio::time::Instant::now();
    loop {
        let mut s = ArmState::default();
        if timeout(T, bus.read_state(&mut s)).await.unwrap().is_ok() && s.all_fresh() {
            check_values(&s);
            break;
        }
        assert!(t0.elapsed() < T, "never reconnected");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert_eq!(bus.stats().reconnects, 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_turnaround_model_paces_lock_step_cycles() {
    let _rt = crate::realtime::timed();
    let arm = bravo7(false);
    let emu = BplEmulator::new(arm.clone(), 115_200, WireFaults::default(), 3)
        .with_udp_turnaround(Duration::from_millis(20));
    let server = BplUdpServer::start("127.0.0.1:0".parse().unwrap(), emu)
        .await
        .unwrap();
    let mut bus = open(&config(server.addr())).await;
    let t0 = tokio::time::Instant::now();
    for _ in 0..10 {
        assert!(read(&mut bus).await.all_fresh());
    }
    // 10 cycles at 20 ms each: at least 200 ms, far less than 5x that.
    let e = t0.elapsed();
    assert!(
        e >= Duration::from_millis(195) && e < Duration::from_millis(1000),
        "{e:?}"
    );
}

#[tokio::test]
async fn udp_config_errors_refuse_to_open() {
    let _rt = crate::realtime::timed();
    let mut cfg = config("127.0.0.1:6789".parse().unwrap());
    cfg.address = None;
    let e = BplUdpBus::open(&cfg).await.err().expect("opened");
    assert!(e.to_string().contains("bus.address"), "{e}");
}

/// A torque-mode arm (its emulator declares the capability, as a Bravo MKII): torque commands
/// reach it as MODE 0x30 then TORQUE in N·m, direction applied; an arm without the capability
/// (a Bravo MKI) ignores both, and a bus on the current interface refuses to send them.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn torque_commands_reach_a_torque_mode_arm_and_an_mk1_ignores_them() {
    let _rt = crate::realtime::timed();
    let torques = [1.5, -2.0, 0.75, 3.0, -0.5, 0.25];
    let mut cmds = [JointCommand::None; 7];
    for (c, t) in cmds.iter_mut().zip(torques) {
        *c = JointCommand::Torque(t);
    }
    cmds[6] = JointCommand::Position(0.01);
    for capable in [true, false] {
        let arm = bravo7(false);
        let emu = BplEmulator::new(arm.clone(), 115_200, WireFaults::default(), 3)
            .with_precise_timing(false)
            .with_torque_mode(capable);
        let server = BplUdpServer::start("127.0.0.1:0".parse().unwrap(), emu)
            .await
            .unwrap();
        let mut cfg = config(server.addr());
        // the current interface refuses torque commands, sending nothing
        let mut bus = open(&cfg).await;
        timeout(T, bus.set_mode(ArmMode::Enabled))
            .await
            .unwrap()
            .unwrap();
        let e = timeout(T, bus.write(&cmds)).await.unwrap().unwrap_err();
        assert!(
            matches!(e, BusError::Unsupported { .. }) && e.to_string().contains("torque_interface"),
            "{e}"
        );
        drop(bus);
        cfg.torque_interface = TorqueInterface::Torque;
        cfg.joints[1].direction = -1.0; // j6 reversed on the bus
        let mut bus = open(&cfg).await;
        assert!(bus.command_kinds().torque);
        timeout(T, bus.set_mode(ArmMode::Enabled))
            .await
            .unwrap()
            .unwrap();
        read(&mut bus).await;
        let before = server.stats();
        timeout(T, bus.write(&cmds)).await.unwrap().unwrap();
        assert!(timeout(T, bus.settle()).await.unwrap().unwrap());
        read(&mut bus).await;
        let after = server.stats();
        // one datagram: 6 x (MODE 0x30, TORQUE), the jaws' POSITION, the REQUEST
        assert_eq!(after.datagrams_received - before.datagrams_received, 1);
        assert_eq!(after.frames_received - before.frames_received, 14);
        assert_eq!(after.last_mode, Some(0x30));
        {
            let a = arm.lock().unwrap();
            for (i, t) in torques.iter().enumerate() {
                let id = IDS[i];
                let sign = if id == 6 { -1.0 } else { 1.0 };
                let mode = a.device(id).unwrap().mode;
                if capable {
                    assert_eq!(mode, DeviceMode::Torque(sign * t), "{id}");
                } else {
                    // MODE 0x30 and TORQUE ignored: still holding from the enable
                    assert_eq!(mode, DeviceMode::Hold, "{id}");
                }
            }
            assert_eq!(a.device(1).unwrap().mode, DeviceMode::Position(0.01));
        }
        if capable {
            assert_eq!(after.last_torque, Some((2, 0.25)));
            assert_eq!(after.unsupported, 0);
            // in torque mode already: the next cycle's datagram has no MODE packets
            let mut next = cmds;
            next[0] = JointCommand::Torque(-4.0);
            timeout(T, bus.write(&next)).await.unwrap().unwrap();
            assert!(timeout(T, bus.settle()).await.unwrap().unwrap());
            read(&mut bus).await;
            let again = server.stats();
            assert_eq!(again.frames_received - after.frames_received, 8);
            assert_eq!(
                arm.lock().unwrap().device(7).unwrap().mode,
                DeviceMode::Torque(-4.0)
            );
            // a mode change (the safe mode) and back: MODE 0x30 is sent again
            timeout(T, bus.set_mode(ArmMode::Hold))
                .await
                .unwrap()
                .unwrap();
            timeout(T, bus.set_mode(ArmMode::Enabled))
                .await
                .unwrap()
                .unwrap();
            read(&mut bus).await;
            let held = server.stats();
            timeout(T, bus.write(&next)).await.unwrap().unwrap();
            assert!(timeout(T, bus.settle()).await.unwrap().unwrap());
            read(&mut bus).await;
            assert_eq!(server.stats().frames_received - held.frames_received, 14);
            assert_eq!(
                arm.lock().unwrap().device(5).unwrap().mode,
                DeviceMode::Torque(0.75)
            );
        } else {
            assert_eq!(after.unsupported, 12, "{after:?}");
            assert_eq!(after.last_torque, None);
        }
    }
}

/// One joint hold with the joint PD law through the runtime's cycle, the driver over UDP, the
/// emulator and the plant (the Bravo 7 from its arm file, no mismatch), in lock step: each
/// 5 ms cycle, 10 physics steps, then one cycle, then the replies. Returns the final joint
/// positions, the target, and the devices' last modes.
async fn udp_hold(
    interface: TorqueInterface,
    seconds: f64,
) -> (Vec<f64>, [f64; 6], Vec<DeviceMode>) {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let arm_path = root.join("config/arms/bravo7.toml");
    let mut arm_file = ArmFile::load(&arm_path).unwrap();
    // a Bravo MKII: the test arm declares torque mode (the shipped file does not)
    arm_file.capabilities.torque_mode = true;
    let setup = SimSetup::from_arm(&arm_file, mavarm::model::SEA_WATER_DENSITY_KG_M3).unwrap();
    let q0 = [std::f64::consts::PI, 2.4, 1.0, 0.0, 2.6, 0.0];
    let target = [3.3, 2.1, 1.4, 0.3, 2.3, 0.4];
    let mut pcfg = PlantConfig::new(setup.nominal.clone(), setup.actuators.clone());
    pcfg.q0 = q0.to_vec();
    let mut plant = Plant::new(pcfg).unwrap();
    let mut gravity = FixedBase::with_gravity(setup.nominal.gravity_base_default);
    let arm: SharedArm = Arc::new(Mutex::new(
        plant.make_sim_arm(&setup.joint_device_ids, None).unwrap(),
    ));
    let emu = BplEmulator::new(arm.clone(), 115_200, WireFaults::default(), 5)
        .with_precise_timing(false)
        .with_udp_turnaround(Duration::ZERO)
        .with_torque_mode(arm_file.capabilities.torque_mode);
    let server = BplUdpServer::start("127.0.0.1:0".parse().unwrap(), emu)
        .await
        .unwrap();
    let mut cfg = BusConfig::udp(server.addr().to_string());
    cfg.bind = "127.0.0.1:0".into();
    cfg.read_timeout_s = 0.2;
    cfg.torque_interface = interface;
    for j in &arm_file.joint {
        cfg.joints.push(BusJoint::new(&j.name, j.device_id));
    }
    let map = JointMap::resolve(&arm_file, &cfg, &arm_path).unwrap();
    assert_eq!(map.torque_interface(), interface);
    let model = Model::new(&setup.nominal).unwrap();
    let limits = map.model_limits();
    let gains = JointPdGains::auto(&model, &mut model.workspace(), &q0, &limits[..6]).unwrap();
    let law = JointPd::new(&setup.nominal, gains).unwrap();
    let mut cycle = Cycle::new(
        map,
        law,
        CycleConfig {
            safe_mode: ArmMode::Hold,
            supervisor: Default::default(),
            t_body_base: to_model::mount_pose(&arm_file),
            limiter: Default::default(),
        },
    );
    let mut bus = open(&cfg).await;
    timeout(T, bus.set_mode(ArmMode::Enabled))
        .await
        .unwrap()
        .unwrap();
    let cmd = Command::hold(JointVec::from_slice(&target).unwrap());
    let steps_per_cycle = (0.005 / plant.dt_s()).round() as usize;
    let cycles = (seconds / 0.005).round() as usize;
    for c in 0..cycles {
        {
            let mut a = arm.lock().unwrap();
            for _ in 0..steps_per_cycle {
                plant.step(&mut a, &mut gravity).unwrap();
            }
        }
        let step = timeout(T, cycle.step(&mut bus, c as f64 * 0.005, &cmd))
            .await
            .unwrap();
        assert!(step.controlled, "cycle {c}: {step:?}");
        assert!(timeout(T, bus.settle()).await.unwrap().unwrap());
    }
    let modes = arm.lock().unwrap().devices.iter().map(|d| d.mode).collect();
    (plant.q().to_vec(), target, modes)
}

/// The torque interface holds the arm as the current interface does: the same law, the same
/// torques, only the conversion moved from the driver to the device.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_torque_mode_hold_holds_like_a_current_mode_hold() {
    let _rt = crate::realtime::lock();
    let (q_cur, target, modes_cur) = udp_hold(TorqueInterface::Current, 4.0).await;
    let (q_tor, _, modes_tor) = udp_hold(TorqueInterface::Torque, 4.0).await;
    assert!(
        modes_cur
            .iter()
            .all(|m| matches!(m, DeviceMode::Current(_))),
        "{modes_cur:?}"
    );
    assert!(
        modes_tor.iter().all(|m| matches!(m, DeviceMode::Torque(_))),
        "{modes_tor:?}"
    );
    println!("current: {q_cur:?}\ntorque:  {q_tor:?}\ntarget:  {target:?}");
    for k in 0..6 {
        // within the stiction band of the identified friction (plant_hold's bound)
        assert!(
            (q_cur[k] - target[k]).abs() < 0.03,
            "current, joint {k}: {q_cur:?}"
        );
        assert!(
            (q_tor[k] - target[k]).abs() < 0.03,
            "torque, joint {k}: {q_tor:?}"
        );
        assert!(
            (q_tor[k] - q_cur[k]).abs() < 0.01,
            "joint {k}: {q_tor:?} vs {q_cur:?}"
        );
    }
}

/// Over UDP as on the pty: a continuous joint is reported in [0, 2π), as a real Bravo reports
/// G, D and B; the plant's truth stays unwrapped.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn continuous_joints_are_reported_within_a_turn() {
    use std::f64::consts::TAU;
    let _rt = crate::realtime::timed();
    let arm = bravo7(false);
    {
        let mut a = arm.lock().unwrap();
        for (id, p) in [(7, 10.0), (4, -0.05), (2, -6.3)] {
            let d = a.device_mut(id).unwrap();
            d.continuous = true;
            d.position = p;
        }
    }
    let server = serve(&arm, WireFaults::default()).await;
    let mut bus = open(&config(server.addr())).await;
    let s = read(&mut bus).await;
    // bus order G F E D C B jaw
    assert!((s.joints[0].position - (10.0 - TAU)).abs() < 1e-5, "{s:?}");
    assert!((s.joints[3].position - (TAU - 0.05)).abs() < 1e-5, "{s:?}");
    assert!(
        (s.joints[5].position - (2.0 * TAU - 6.3)).abs() < 1e-5,
        "{s:?}"
    );
    assert!((s.joints[1].position - 0.6).abs() < 1e-5, "{s:?}");
    for j in &s.joints[..6] {
        assert!((0.0..TAU).contains(&j.position), "{s:?}");
    }
    assert_eq!(arm.lock().unwrap().device(7).unwrap().position, 10.0);
}

/// Issue 28: a STOW from D = B = -0.05 rad (read 6.233 on a real Bravo) through the emulator
/// over UDP, the library's cycle and its executive: D and B move by about 0.05 rad, the short
/// way, and the stow is done in well under a second (it used to turn both a full revolution,
/// 28.9 s). G starts at pi, where its reading may fall either side of the half turn.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stow_from_just_below_zero_goes_the_short_way_round() {
    use mavarm::link::vehicle::VehicleMotion;
    use mavarm::runtime::executive::{ExecConfig, Executive, Observed, Order};
    use mavarm::task::OperatingState as TaskState;
    use mavarm::task::{ControllerKind, Intent, Progress, Request};
    let _rt = crate::realtime::lock();
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let arm_path = root.join("config/arms/bravo7.toml");
    let arm_file = ArmFile::load(&arm_path).unwrap();
    let setup = SimSetup::from_arm(&arm_file, mavarm::model::SEA_WATER_DENSITY_KG_M3).unwrap();
    let q0 = [std::f64::consts::PI, 2.4, 1.0, -0.05, 2.6, -0.05];
    // config/sitl.toml's stow_rad, G = 3.1416 (a hair past pi)
    let stow = [std::f64::consts::PI + 7.35e-6, 2.4, 1.0, 0.0, 2.6, 0.0];
    let mut pcfg = PlantConfig::new(setup.nominal.clone(), setup.actuators.clone());
    pcfg.q0 = q0.to_vec();
    let mut plant = Plant::new(pcfg).unwrap();
    let mut gravity = FixedBase::with_gravity(setup.nominal.gravity_base_default);
    let arm: SharedArm = Arc::new(Mutex::new(
        plant.make_sim_arm(&setup.joint_device_ids, None).unwrap(),
    ));
    let continuous: Vec<bool> = arm
        .lock()
        .unwrap()
        .devices
        .iter()
        .map(|d| d.continuous)
        .collect();
    assert_eq!(continuous, [true, false, false, true, false, true]);
    let emu = BplEmulator::new(arm.clone(), 115_200, WireFaults::default(), 5)
        .with_precise_timing(false)
        .with_udp_turnaround(Duration::ZERO);
    let server = BplUdpServer::start("127.0.0.1:0".parse().unwrap(), emu)
        .await
        .unwrap();
    let mut cfg = BusConfig::udp(server.addr().to_string());
    cfg.bind = "127.0.0.1:0".into();
    cfg.read_timeout_s = 0.2;
    for j in &arm_file.joint {
        cfg.joints.push(BusJoint::new(&j.name, j.device_id));
    }
    let map = JointMap::resolve(&arm_file, &cfg, &arm_path).unwrap();
    let model = Model::new(&setup.nominal).unwrap();
    let limits = map.model_limits();
    let gains = JointPdGains::auto(&model, &mut model.workspace(), &q0, &limits[..6]).unwrap();
    let law = JointPd::new(&setup.nominal, gains).unwrap();
    let mut cycle = Cycle::new(
        map,
        law,
        CycleConfig {
            safe_mode: ArmMode::Hold,
            supervisor: Default::default(),
            t_body_base: to_model::mount_pose(&arm_file),
            limiter: Default::default(),
        },
    );
    let mut exec = Executive::new(
        Model::new(&setup.nominal).unwrap(),
        ExecConfig {
            limits,
            jaw_range_m: None,
            grip: None,
            stow_q: Some(JointVec::from_slice(&stow).unwrap()),
            t_body_base: to_model::mount_pose(&arm_file),
            force_max_n: 50.0,
            joint_speed_rad_s: 0.4,
            tool_speed_m_s: 0.1,
            orientation: true,
            overrun_hold_fraction: 0.5,
            safe_mode_holds: false,
        },
        ControllerKind::JointPd,
    );
    let mut bus = open(&cfg).await;
    timeout(T, bus.set_mode(ArmMode::Enabled))
        .await
        .unwrap()
        .unwrap();
    let vehicle = VehicleMotion::default();
    let mut order = Order {
        active: false,
        setpoint: mavarm::control::Setpoint::hold(JointVec::from_slice(&q0).unwrap()),
        jaw: JointCommand::None,
        vehicle,
    };
    let mut reports = Vec::new();
    let zeros = JointVec::zeros(6);
    let flags = [0u8; mavarm::joints::MAX_JOINTS];
    let dt = 0.005;
    let steps_per_cycle = (dt / plant.dt_s()).round() as usize;
    let mut farthest = [0.0f64; 6];
    let mut done_at = None;
    for c in 0..400 {
        let t = c as f64 * dt;
        {
            let mut a = arm.lock().unwrap();
            for _ in 0..steps_per_cycle {
                plant.step(&mut a, &mut gravity).unwrap();
            }
        }
        for (f, (q, q0)) in farthest.iter_mut().zip(plant.q().iter().zip(&q0)) {
            *f = f.max((q - q0).abs());
        }
        let cmd = Command {
            active: order.active,
            setpoint: order.setpoint,
            jaw: order.jaw,
            vehicle: order.vehicle,
            tare_sensor: false,
            max_contact_force_n: None,
        };
        let step = timeout(T, cycle.step(&mut bus, t, &cmd)).await.unwrap();
        assert!(step.fresh, "cycle {c}: {step:?}");
        let q = *cycle.q();
        let obs = Observed {
            t_s: t,
            fresh: step.fresh,
            q: &q,
            qd: &zeros,
            current_a: &zeros,
            torque_nm: &zeros,
            torque_setpoint_nm: None,
            limit_flags: &flags,
            cycle_fault: None,
            force_estimate_n: None,
            guard: None,
            force_source: None,
            period_s: dt,
            deadline_misses: 0,
            compute_s: 1e-5,
            jaw: None,
        };
        let emit = &mut |r| reports.push(r);
        exec.update(&obs, &vehicle, None, &mut order, emit);
        if c == 2 {
            // the first unwrapped readings: D and B at -0.05, not 6.233
            assert!((q[3] + 0.05).abs() < 0.01, "{q:?}");
            assert!((q[5] + 0.05).abs() < 0.01, "{q:?}");
            let ask = |i| Request {
                ticket: i,
                intent: if i == 1 {
                    Intent::Enable(true)
                } else {
                    Intent::Stow { duration_s: None }
                },
                received: None,
            };
            exec.on_request(ask(1), t, &vehicle, emit);
            exec.on_request(ask(2), t, &vehicle, emit);
        }
        if done_at.is_none()
            && reports
                .iter()
                .any(|r| r.ticket == 2 && matches!(r.progress, Progress::Done))
        {
            done_at = Some(t);
        }
        assert!(timeout(T, bus.settle()).await.unwrap().unwrap());
    }
    let q = plant.q().to_vec();
    println!(
        "q {q:?}, farthest {farthest:?}, done at {done_at:?}, {:?}",
        exec.state()
    );
    let failed: Vec<_> = reports
        .iter()
        .filter(|r| matches!(r.progress, Progress::Failed(_) | Progress::Denied(_)))
        .collect();
    assert!(failed.is_empty(), "{failed:?}");
    let done = done_at.expect("the stow completed");
    assert!(done < 1.5, "the stow took {done} s");
    // D and B went the 0.05 rad to 0 (the plant's truth, unwrapped), never further than that
    for k in [3, 5] {
        assert!(q[k].abs() < 0.03, "joint {k} at {} rad: {q:?}", q[k]);
        assert!(farthest[k] < 0.1, "joint {k} strayed {} rad", farthest[k]);
    }
    // G at pi stayed there, the others too
    for k in [0, 1, 2, 4] {
        assert!(
            farthest[k] < 0.05,
            "joint {k} strayed {} rad: {q:?}",
            farthest[k]
        );
    }
    assert_ne!(exec.state(), TaskState::Fault);
}
