//! The BPL driver over UDP against the BPL emulator (and a hand-made arm) on loopback.
//!
//! Every wait is bounded; timing bounds are loose (the machine may be loaded).

use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use mavarm::arm::bpl::codec::{self, Decoder, PacketId, MAX_WIRE};
use mavarm::arm::bpl::BplUdpBus;
use mavarm::arm::{
    ArmBus, ArmMode, ArmState, BusConfig, BusError, BusJoint, Driver, JointCommand, WatchdogMode,
};
use mavarm_sitl::bpl_device::{BplEmulator, BplUdpServer};
use mavarm_sitl::io::{DeviceMode, SharedArm, SimArm, SimDevice, WireFaults};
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

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn commands_and_the_request_share_one_datagram_per_cycle() {
    let arm = bravo7(false);
    let server = serve(&arm, WireFaults::default()).await;
    let mut bus = open(&config(server.addr())).await;
    timeout(T, bus.set_mode(ArmMode::Enabled))
        .await
        .unwrap()
        .unwrap();
    // A lock-step read: the emulator has handled the MODE packets by its end.
    read(&mut bus).await;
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

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_between_packets_is_counted_and_the_good_packets_read() {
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
    silent_arm_goes_to(WatchdogMode::PositionHold, 0x1D).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_silent_arm_gives_stale_joints_then_zero_velocity() {
    silent_arm_goes_to(WatchdogMode::ZeroVelocity, 0x15).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reconnects_after_the_emulator_restarts() {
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
    let mut cfg = config("127.0.0.1:6789".parse().unwrap());
    cfg.address = None;
    let e = BplUdpBus::open(&cfg).await.err().expect("opened");
    assert!(e.to_string().contains("bus.address"), "{e}");
    let mut cfg = config("127.0.0.1:6789".parse().unwrap());
    cfg.torque_mode = true;
    let e = BplUdpBus::open(&cfg).await.err().expect("opened");
    assert!(e.to_string().contains("torque_mode"), "{e}");
}
