//! The simulated vehicle over real MAVLink on loopback: pymavlink as the ground station over
//! UDP, the mavlink crate as a component over TCP.

use crate::peers::python;
use mavarm::link::dialect::{self as d, MavMessage};
use mavarm_sitl::autopilot::{
    spawn_motion_publisher, Autopilot, AutopilotConfig, Clock, MonotonicClock,
};
use mavarm_sitl::hub::{Hub, HubConfig, RawFrame};
use mavarm_sitl::vehicle_motion::{VehicleMotion, VehicleMotionConfig};
use mavlink::{AsyncMavConnection, MavHeader, MavlinkVersion, MessageData};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::time::timeout;

fn loopback_hub() -> HubConfig {
    HubConfig {
        udp_listen: Some(SocketAddr::from(([127, 0, 0, 1], 0))),
        tcp_listen: Some(SocketAddr::from(([127, 0, 0, 1], 0))),
        ..HubConfig::default()
    }
}

fn known_motion() -> VehicleMotionConfig {
    VehicleMotionConfig {
        seed: 42,
        significant_height_m: 1.5,
        peak_period_s: 5.0,
        roll_gain: 6.0,
        pitch_gain: 6.0,
        yaw_gain: 3.0,
        heading_rad: 1.0,
        mean_position_ned_m: [0.0, 0.0, 2.0],
        ..VehicleMotionConfig::default()
    }
}

/// Runs a Python script with arguments, bounded in time; returns its stdout.
fn run_python(script: &str, args: &[String], limit: Duration) -> String {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/py")
        .join(script);
    let mut child = std::process::Command::new(python())
        .arg(&path)
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("cannot start python (MAVARM_PYTHON / .venv)");
    let mut stdout = child.stdout.take().unwrap();
    let mut stderr = child.stderr.take().unwrap();
    let out_t = std::thread::spawn(move || {
        let mut s = String::new();
        std::io::Read::read_to_string(&mut stdout, &mut s).unwrap();
        s
    });
    let err_t = std::thread::spawn(move || {
        let mut s = String::new();
        std::io::Read::read_to_string(&mut stderr, &mut s).unwrap();
        s
    });
    let start = Instant::now();
    let status = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break st;
        }
        if start.elapsed() > limit {
            child.kill().unwrap();
            let _ = child.wait();
            panic!(
                "{script} took more than {limit:?}; stderr: {}",
                err_t.join().unwrap()
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let out = out_t.join().unwrap();
    let err = err_t.join().unwrap();
    assert!(
        status.success(),
        "{script} failed ({status}): stdout {out} stderr {err}"
    );
    out
}

fn within(measured: f64, expected: f64, rel: f64, what: &str) {
    assert!(
        (measured - expected).abs() <= rel * expected,
        "{what}: measured {measured:.3} Hz, expected {expected} Hz +-{:.0}%",
        rel * 100.0
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pymavlink_gcs_sees_default_rates_raises_highres_imu_and_reads_the_motion() {
    let _rt = crate::realtime::lock();
    let hub = Hub::start(&loopback_hub()).await.unwrap();
    let udp = hub.udp_local_addr().unwrap();
    let motion = VehicleMotion::new(known_motion()).unwrap();
    let clock = Arc::new(MonotonicClock::new());
    let (tx, rx) = tokio::sync::watch::channel(motion.sample(0.0));
    let _publisher = spawn_motion_publisher(motion.clone(), clock.clone(), tx, 500.0);
    let _ap = Autopilot::spawn(hub.attach(), rx, clock.clone(), AutopilotConfig::default());

    let args = vec![udp.to_string()];
    let out = tokio::task::spawn_blocking(move || {
        run_python("gcs_rates.py", &args, Duration::from_secs(40))
    })
    .await
    .unwrap();
    let v: serde_json::Value =
        serde_json::from_str(out.trim()).unwrap_or_else(|e| panic!("{e}: {out}"));
    assert!(v.get("error").is_none(), "{v}");

    eprintln!(
        "measured by pymavlink: HEARTBEAT {:.3} Hz, ATTITUDE {:.3} Hz, LOCAL_POSITION_NED {:.3} Hz, \
         HIGHRES_IMU after SET_MESSAGE_INTERVAL 20000 us: {:.3} Hz",
        v["heartbeat_hz"], v["attitude_hz"], v["local_position_ned_hz"], v["highres_hz"]
    );
    assert_eq!(v["heartbeat"]["type"], 12, "MAV_TYPE_SUBMARINE");
    assert_eq!(
        v["heartbeat"]["autopilot"], 3,
        "MAV_AUTOPILOT_ARDUPILOTMEGA"
    );
    within(v["heartbeat_hz"].as_f64().unwrap(), 1.0, 0.15, "HEARTBEAT");
    assert!(v["heartbeat_count"].as_u64().unwrap() >= 5);
    within(v["attitude_hz"].as_f64().unwrap(), 10.0, 0.10, "ATTITUDE");
    within(
        v["local_position_ned_hz"].as_f64().unwrap(),
        3.0,
        0.15,
        "LOCAL_POSITION_NED",
    );
    assert_eq!(v["highres_before"], 0, "HIGHRES_IMU must be off by default");

    let acks = v["set_interval_acks"].as_array().unwrap();
    assert_eq!(acks.len(), 1, "{acks:?}");
    assert_eq!(acks[0][0], 511);
    assert_eq!(acks[0][1], 0, "MAV_RESULT_ACCEPTED");
    within(v["highres_hz"].as_f64().unwrap(), 50.0, 0.10, "HIGHRES_IMU");

    let others = v["other_acks"].as_array().unwrap();
    assert_eq!(
        others.len(),
        1,
        "only the command addressed to 1/1 is answered: {others:?}"
    );
    assert_eq!(
        others[0][1], 3,
        "MAV_RESULT_UNSUPPORTED for a message not streamed"
    );

    // What the ground station read is the published motion at the stamped time.
    let samples = v["attitude_samples"].as_array().unwrap();
    assert!(samples.len() > 40);
    let mut max_roll = 0.0f64;
    for s in samples {
        let t = s[0].as_f64().unwrap() / 1000.0;
        let k = motion.sample(t);
        let got: Vec<f64> = (1..7).map(|i| s[i].as_f64().unwrap()).collect();
        let want = [
            k.roll_rad,
            k.pitch_rad,
            k.yaw_rad,
            k.omega_body_rad_s.x,
            k.omega_body_rad_s.y,
            k.omega_body_rad_s.z,
        ];
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            // ms stamps and f32: allow 2 ms of motion plus rounding.
            assert!(
                (g - w).abs() < 2e-3,
                "ATTITUDE field {i} at t={t}: {g} vs {w}"
            );
        }
        max_roll = max_roll.max(k.roll_rad.abs());
    }
    assert!(
        max_roll > 0.01,
        "the motion must be visible (max roll {max_roll})"
    );
    // the accelerometer's reading: the truth, its offset (the same draw as the autopilot's,
    // from the config's seed) and its noise (0.55 mg RMS: within 5 of it)
    let bias = mavarm_sitl::autopilot::ImuErrors::new(&AutopilotConfig::default()).bias_m_s2();
    let noise_bound = 5.0 * 0.55e-3 * 9.81;
    for s in v["highres_samples"].as_array().unwrap() {
        let t = s[0].as_f64().unwrap() / 1e6;
        let k = motion.sample(t);
        let f = k.specific_force_body_m_s2 + bias;
        for (i, w) in [f.x, f.y, f.z].into_iter().enumerate() {
            let g = s[1 + i].as_f64().unwrap();
            assert!(
                (g - w).abs() < noise_bound + 1e-3,
                "HIGHRES_IMU acc {i} at t={t}: {g} vs {w}"
            );
        }
    }
}

async fn recv_until<F: Fn(&MavHeader, &MavMessage) -> bool>(
    conn: &mavlink::AsyncConnection<MavMessage>,
    limit: Duration,
    pred: F,
) -> Option<(MavHeader, MavMessage)> {
    let deadline = tokio::time::Instant::now() + limit;
    loop {
        let left = deadline.saturating_duration_since(tokio::time::Instant::now());
        match timeout(left, conn.recv()).await {
            Err(_) => return None,
            Ok(Ok((h, m))) if pred(&h, &m) => return Some((h, m)),
            Ok(_) => {}
        }
    }
}

fn status_msg() -> MavMessage {
    MavMessage::MANIPULATOR_STATUS(d::MANIPULATOR_STATUS_DATA {
        time_boot_ms: 1234,
        state: d::ManipulatorState::MANIPULATOR_STATE_HOLD,
        mode: d::ManipulatorMode::MANIPULATOR_MODE_TASK_POSITION,
        q: [1.0, 0.0, 0.0, 0.0],
        x: 0.3,
        cycle_rate: 500.0,
        ..Default::default()
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tcp_component_and_udp_ground_station_reach_each_other() {
    let _rt = crate::realtime::lock();
    let hub = Hub::start(&loopback_hub()).await.unwrap();
    let (udp, tcp) = (hub.udp_local_addr().unwrap(), hub.tcp_local_addr().unwrap());
    let clock = Arc::new(MonotonicClock::new());
    let motion = VehicleMotion::new(known_motion()).unwrap();
    let (tx, rx) = tokio::sync::watch::channel(motion.sample(clock.now_s()));
    let _publisher = spawn_motion_publisher(motion, clock.clone(), tx, 100.0);
    let clock2 = *clock;
    let _ap = Autopilot::spawn(hub.attach(), rx, clock, AutopilotConfig::default());

    let mut gcs = timeout(
        Duration::from_secs(2),
        mavlink::connect_async::<MavMessage>(&format!("udpout:{udp}")),
    )
    .await
    .unwrap()
    .unwrap();
    gcs.set_protocol_version(MavlinkVersion::V2);
    let mut comp = timeout(
        Duration::from_secs(2),
        mavlink::connect_async::<MavMessage>(&format!("tcpout:{tcp}")),
    )
    .await
    .unwrap()
    .unwrap();
    comp.set_protocol_version(MavlinkVersion::V2);
    let gcs_h = MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 0,
    };
    let comp_h = MavHeader {
        system_id: 1,
        component_id: 25,
        sequence: 0,
    };
    let gcs_hb = MavMessage::HEARTBEAT(d::HEARTBEAT_DATA {
        mavtype: d::MavType::MAV_TYPE_GCS,
        autopilot: d::MavAutopilot::MAV_AUTOPILOT_INVALID,
        ..Default::default()
    });
    timeout(Duration::from_secs(1), gcs.send(&gcs_h, &gcs_hb))
        .await
        .unwrap()
        .unwrap();

    // Component -> ground station: our dialect's message (resent until seen: registration of
    // the endpoints races with the first frames).
    let comp2 = &comp;
    let sender = async {
        for _ in 0..50 {
            let _ = timeout(Duration::from_secs(1), comp2.send(&comp_h, &status_msg())).await;
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    };
    let got = tokio::select! {
        r = recv_until(&gcs, Duration::from_secs(5), |h, m| h.component_id == 25 && matches!(m, MavMessage::MANIPULATOR_STATUS(_))) => r,
        _ = sender => None,
    };
    let (h, m) =
        got.expect("the ground station never got MANIPULATOR_STATUS from the TCP component");
    assert_eq!((h.system_id, h.component_id), (1, 25));
    assert_eq!(m, status_msg());

    // Ground station -> component: a command to component 25.
    let cmd = MavMessage::COMMAND_LONG(d::COMMAND_LONG_DATA {
        target_system: 1,
        target_component: 25,
        command: d::MavCmd::MAV_CMD_USER_1,
        param1: d::ManipulatorMode::MANIPULATOR_MODE_TASK_POSITION_FORCE as u32 as f32,
        param2: 1.0,
        ..Default::default()
    });
    let gcs2 = &gcs;
    let sender = async {
        for _ in 0..50 {
            let _ = timeout(Duration::from_secs(1), gcs2.send(&gcs_h, &cmd)).await;
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    };
    let got = tokio::select! {
        r = recv_until(&comp, Duration::from_secs(5), |h, m| h.system_id == 255 && matches!(m, MavMessage::COMMAND_LONG(_))) => r,
        _ = sender => None,
    };
    assert_eq!(
        got.expect("the component never got the COMMAND_LONG").1,
        cmd
    );

    // The component also hears the autopilot (1/1) through the hub.
    let hb = recv_until(&comp, Duration::from_secs(3), |h, m| {
        (h.system_id, h.component_id) == (1, 1) && matches!(m, MavMessage::HEARTBEAT(_))
    })
    .await
    .expect("no autopilot HEARTBEAT on TCP");
    let MavMessage::HEARTBEAT(hb) = hb.1 else {
        unreachable!()
    };
    assert_eq!(hb.mavtype, d::MavType::MAV_TYPE_SUBMARINE);

    // TIMESYNC: the autopilot answers with its boot clock (the sim clock, in ns).
    let ts = MavMessage::TIMESYNC(d::TIMESYNC_DATA {
        tc1: 0,
        ts1: 424242,
        target_system: 1,
        target_component: 1,
    });
    let before = clock_now_ns(&clock2);
    timeout(Duration::from_secs(1), comp.send(&comp_h, &ts))
        .await
        .unwrap()
        .unwrap();
    let (_, reply) = recv_until(&comp, Duration::from_secs(3), |h, m| {
        (h.system_id, h.component_id) == (1, 1)
            && matches!(m, MavMessage::TIMESYNC(t) if t.ts1 == 424242)
    })
    .await
    .expect("no TIMESYNC reply");
    let after = clock_now_ns(&clock2);
    let MavMessage::TIMESYNC(reply) = reply else {
        unreachable!()
    };
    assert!(
        reply.tc1 >= before && reply.tc1 <= after,
        "tc1 {} not in [{before}, {after}]",
        reply.tc1
    );
    assert_eq!((reply.target_system, reply.target_component), (1, 25));

    // REQUEST_MESSAGE: ACK then the message; an unknown id is UNSUPPORTED.
    for (id, expect) in [
        (
            d::AUTOPILOT_VERSION_DATA::ID,
            d::MavResult::MAV_RESULT_ACCEPTED,
        ),
        (60999, d::MavResult::MAV_RESULT_UNSUPPORTED),
    ] {
        let req = MavMessage::COMMAND_LONG(d::COMMAND_LONG_DATA {
            target_system: 1,
            target_component: 0,
            command: d::MavCmd::MAV_CMD_REQUEST_MESSAGE,
            param1: id as f32,
            ..Default::default()
        });
        timeout(Duration::from_secs(1), comp.send(&comp_h, &req))
            .await
            .unwrap()
            .unwrap();
        let (_, ack) = recv_until(&comp, Duration::from_secs(3), |_, m| {
            matches!(m, MavMessage::COMMAND_ACK(_))
        })
        .await
        .expect("no COMMAND_ACK");
        let MavMessage::COMMAND_ACK(ack) = ack else {
            unreachable!()
        };
        assert_eq!(
            (ack.command, ack.result),
            (d::MavCmd::MAV_CMD_REQUEST_MESSAGE, expect)
        );
        assert_eq!((ack.target_system, ack.target_component), (1, 25));
        if expect == d::MavResult::MAV_RESULT_ACCEPTED {
            recv_until(&comp, Duration::from_secs(3), |_, m| {
                matches!(m, MavMessage::AUTOPILOT_VERSION(_))
            })
            .await
            .expect("no AUTOPILOT_VERSION after REQUEST_MESSAGE");
        }
    }
}

fn clock_now_ns(c: &MonotonicClock) -> i64 {
    (c.now_s() * 1e9) as i64
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unknown_and_signed_frames_are_forwarded_untouched() {
    let _rt = crate::realtime::timed();
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let hub = Hub::start(&loopback_hub()).await.unwrap();
    let (udp, tcp) = (hub.udp_local_addr().unwrap(), hub.tcp_local_addr().unwrap());

    // A raw UDP ground station (registers with one datagram) and a raw TCP component.
    let gs = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    gs.connect(udp).await.unwrap();
    let hello = RawFrame::encode_v2(
        MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 0,
        },
        &MavMessage::HEARTBEAT(d::HEARTBEAT_DATA::default()),
    )
    .unwrap();
    gs.send(hello.as_bytes()).await.unwrap();
    let mut comp = timeout(Duration::from_secs(1), tokio::net::TcpStream::connect(tcp))
        .await
        .unwrap()
        .unwrap();

    // The component gets the ground station's hello, byte for byte.
    let mut buf = [0u8; 512];
    let n = timeout(Duration::from_secs(3), async {
        loop {
            // the hello was sent before the TCP client registered: resend until it arrives
            gs.send(hello.as_bytes()).await.unwrap();
            if let Ok(r) = timeout(Duration::from_millis(200), comp.read(&mut buf)).await {
                break r.unwrap();
            }
        }
    })
    .await
    .unwrap();
    // (one or more copies of it, as it may have been resent)
    let hl = hello.as_bytes().len();
    assert!(n >= hl && n % hl == 0, "{n} bytes");
    assert!(buf[..n].chunks(hl).all(|c| c == hello.as_bytes()));

    // Message id 42424 is in no dialect; and a signed frame with a (fake) signature.
    let unknown = [
        0xFD, 3, 0, 0, 9, 1, 25, 0xB8, 0xA5, 0x00, 1, 2, 3, 0x12, 0x34,
    ];
    let mut signed = hello.as_bytes().to_vec();
    signed[2] |= 0x01;
    let end = signed.len() - 2;
    let crc = x25(&signed[1..end], 50); // HEARTBEAT's CRC extra
    signed[end..].copy_from_slice(&crc.to_le_bytes());
    signed.extend_from_slice(&[0x5A; 13]);
    let mut burst = Vec::new();
    for _ in 0..200 {
        burst.extend_from_slice(&unknown);
    }
    burst.extend_from_slice(&signed);
    timeout(Duration::from_secs(2), comp.write_all(&burst))
        .await
        .unwrap()
        .unwrap();

    let mut got = Vec::new();
    let t0 = Instant::now();
    timeout(Duration::from_secs(5), async {
        while got.len() < 201 {
            let mut d = [0u8; 300];
            let n = gs.recv(&mut d).await.unwrap();
            got.push(d[..n].to_vec());
        }
    })
    .await
    .expect("the UDP ground station did not get every frame");
    assert!(t0.elapsed() < Duration::from_secs(2));
    assert!(got[..200].iter().all(|f| f[..] == unknown[..]));
    assert_eq!(got[200], signed);
    assert_eq!(hub.stats().frames_dropped_full, 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stuck_tcp_client_loses_frames_and_never_slows_the_others() {
    let _rt = crate::realtime::lock();
    use tokio::io::AsyncReadExt;
    let hub = Hub::start(&HubConfig {
        queue_frames: 2048,
        ..loopback_hub()
    })
    .await
    .unwrap();
    let tcp = hub.tcp_local_addr().unwrap();
    // Connected, tiny receive buffer, never reads.
    let sock = tokio::net::TcpSocket::new_v4().unwrap();
    sock.set_recv_buffer_size(4096).unwrap();
    let _stuck = timeout(Duration::from_secs(1), sock.connect(tcp))
        .await
        .unwrap()
        .unwrap();
    // A TCP client that reads everything.
    let mut reader = timeout(Duration::from_secs(1), tokio::net::TcpStream::connect(tcp))
        .await
        .unwrap()
        .unwrap();
    while hub.stats().tcp_clients < 2 {
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    tokio::time::sleep(Duration::from_millis(50)).await;

    // 40000 maximum-size frames of an unknown message id (11 MB) from an in-process endpoint.
    let mut raw = vec![0xFD, 255, 0, 0, 0, 7, 7, 0xB8, 0xA5, 0x00];
    raw.extend((0..255).map(|i| i as u8));
    raw.extend_from_slice(&[0x55, 0xAA]);
    let frame = RawFrame::from_bytes(&raw).unwrap();
    let n_frames = 40_000usize;
    let total = n_frames * raw.len();
    let src = hub.attach();
    let read_all = async {
        let mut n = 0usize;
        let mut buf = vec![0u8; 65536];
        while n < total {
            let k = reader.read(&mut buf).await.unwrap();
            assert!(k > 0);
            n += k;
        }
        n
    };
    let send_all = async {
        for _ in 0..n_frames / 50 {
            for _ in 0..50 {
                src.send(&frame);
            }
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
    };
    let t0 = Instant::now();
    let (n, ()) = timeout(Duration::from_secs(20), async {
        tokio::join!(read_all, send_all)
    })
    .await
    .expect("the reading client did not get its frames: the stuck one blocked it?");
    assert_eq!(n, total);
    let stats = hub.stats();
    assert!(
        stats.frames_dropped_full > 0,
        "the stuck client should have lost frames: {stats:?}"
    );
    eprintln!("40000 frames in {:?}; {stats:?}", t0.elapsed());
}

fn x25(data: &[u8], extra: u8) -> u16 {
    let mut crc = 0xFFFFu16;
    for &b in data.iter().chain(std::iter::once(&extra)) {
        let mut t = b ^ (crc & 0xFF) as u8;
        t ^= t << 4;
        let t = t as u16;
        crc = (crc >> 8) ^ (t << 8) ^ (t << 3) ^ (t >> 4);
    }
    crc
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pymavlink_reads_our_dialect_built_with_mavgen_and_sends_it_back() {
    let _rt = crate::realtime::lock();
    let hub = Hub::start(&loopback_hub()).await.unwrap();
    let udp = hub.udp_local_addr().unwrap();
    let mut comp = hub.attach();
    let header = MavHeader {
        system_id: 1,
        component_id: 25,
        sequence: 0,
    };
    let status = MavMessage::MANIPULATOR_STATUS(d::MANIPULATOR_STATUS_DATA {
        time_boot_ms: 987_654,
        state: d::ManipulatorState::MANIPULATOR_STATE_ACTIVE,
        mode: d::ManipulatorMode::MANIPULATOR_MODE_TASK_POSITION_FORCE,
        fault_flags: d::ManipulatorFault::MANIPULATOR_FAULT_FORCE_LIMIT,
        x: 0.25,
        y: -0.5,
        z: 0.125,
        q: [0.5, 0.5, 0.5, 0.5],
        force: [1.5, -2.0, 30.0],
        torque: [0.25, 0.0, -0.75],
        force_setpoint: 20.0,
        cycle_rate: 500.0,
        deadline_misses: 7,
        grip_flags: d::ManipulatorGrip::MANIPULATOR_GRIP_SQUEEZING,
        jaw_opening: 0.004,
        grasp_width: f32::NAN,
        force_blind_time: 0.0,
        owner: d::ManipulatorOwner::MANIPULATOR_OWNER_MAVLINK,
        owner_system: 255,
        owner_component: 190,
    });
    let joints = MavMessage::MANIPULATOR_JOINT_STATE(d::MANIPULATOR_JOINT_STATE_DATA {
        time_usec: 123_456_789,
        count: 5,
        position: [0.5, -1.0, 1.5, 0.25, 0.015625, 0.0, 0.0, 0.0],
        velocity: [0.0, 0.5, -0.5, 0.0, 0.0, 0.0, 0.0, 0.0],
        current: [0.25, 0.5, 0.75, 1.0, 1.25, 0.0, 0.0, 0.0],
        torque: [40.0, -12.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        torque_setpoint: [0.0; 8],
        limit_flags: [2, 0, 0, 0, 0, 0, 0, 0],
    });
    let frames = [
        RawFrame::encode_v2(header, &status).unwrap(),
        RawFrame::encode_v2(header, &joints).unwrap(),
    ];
    let xml = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../dialects/mavarm.xml");
    let out_dir = std::env::temp_dir().join(format!("mavarm-dialect-py-{}", std::process::id()));
    let args = vec![
        udp.to_string(),
        xml.display().to_string(),
        out_dir.display().to_string(),
    ];
    let py = tokio::task::spawn_blocking(move || {
        run_python("mavarm_dialect.py", &args, Duration::from_secs(120))
    });
    // Stream our messages at 20 Hz while the script runs; collect what comes back.
    let mut setpoint = None;
    let mut tick = tokio::time::interval(Duration::from_millis(50));
    tokio::pin!(py);
    let out = loop {
        tokio::select! {
            r = &mut py => break r.unwrap(),
            _ = tick.tick() => {
                for f in &frames {
                    comp.send(f);
                }
            }
            f = comp.recv() => {
                if let Some(f) = f {
                    if let Ok((h, MavMessage::MANIPULATOR_SETPOINT(s))) = f.decode() {
                        setpoint = Some((h, s));
                    }
                }
            }
        }
    };
    // The last message of the script may still be in flight.
    if setpoint.is_none() {
        let deadline = tokio::time::Instant::now() + Duration::from_secs(2);
        while let Ok(Some(f)) = tokio::time::timeout_at(deadline, comp.recv()).await {
            if let Ok((h, MavMessage::MANIPULATOR_SETPOINT(s))) = f.decode() {
                setpoint = Some((h, s));
                break;
            }
        }
    }
    let _ = std::fs::remove_dir_all(&out_dir);
    let v: serde_json::Value =
        serde_json::from_str(out.trim()).unwrap_or_else(|e| panic!("{e}: {out}"));
    assert!(v.get("error").is_none(), "{v}");
    let s = &v["status"];
    assert!(
        !s.is_null(),
        "pymavlink never decoded MANIPULATOR_STATUS (CRC_EXTRA mismatch?): {v}"
    );
    assert_eq!(s["time_boot_ms"], 987_654);
    assert_eq!(s["state"], 3);
    assert_eq!(s["mode"], 3);
    assert_eq!(s["fault_flags"], 16);
    assert_eq!(
        (s["x"].as_f64(), s["y"].as_f64(), s["z"].as_f64()),
        (Some(0.25), Some(-0.5), Some(0.125))
    );
    assert_eq!(s["q"], serde_json::json!([0.5, 0.5, 0.5, 0.5]));
    assert_eq!(s["force"], serde_json::json!([1.5, -2.0, 30.0]));
    assert_eq!(s["torque"], serde_json::json!([0.25, 0.0, -0.75]));
    assert_eq!(s["force_setpoint"], 20.0);
    assert_eq!(s["cycle_rate"], 500.0);
    assert_eq!(s["deadline_misses"], 7);
    assert_eq!((s["sys"].as_u64(), s["comp"].as_u64()), (Some(1), Some(25)));
    let j = &v["joints"];
    assert!(!j.is_null(), "no MANIPULATOR_JOINT_STATE: {v}");
    assert_eq!(j["time_usec"], 123_456_789);
    assert_eq!(j["count"], 5);
    assert_eq!(
        j["position"],
        serde_json::json!([0.5, -1.0, 1.5, 0.25, 0.015625, 0.0, 0.0, 0.0])
    );
    assert_eq!(
        j["current"],
        serde_json::json!([0.25, 0.5, 0.75, 1.0, 1.25, 0.0, 0.0, 0.0])
    );
    // the extension fields
    assert_eq!(
        j["torque"],
        serde_json::json!([40.0, -12.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    );
    assert_eq!(
        j["limit_flags"],
        serde_json::json!([2, 0, 0, 0, 0, 0, 0, 0])
    );
    assert_eq!(
        v["enum"]["MANIPULATOR_COMMAND_SET_MODE"],
        v["enum"]["MAV_CMD_USER_1"]
    );

    let (h, sp) = setpoint.expect("no MANIPULATOR_SETPOINT from pymavlink");
    assert_eq!((h.system_id, h.component_id), (255, 190));
    assert_eq!(sp.time_boot_ms, 77);
    assert_eq!((sp.target_system, sp.target_component), (1, 25));
    assert_eq!(sp.frame, d::ManipulatorFrame::MANIPULATOR_FRAME_LOCAL_NED);
    assert_eq!(sp.type_mask.bits(), 8);
    assert_eq!((sp.x, sp.y, sp.z), (0.5, -0.25, 1.5));
    assert_eq!((sp.vx, sp.vy, sp.vz), (0.1, 0.2, 0.3));
    assert_eq!(sp.force_normal, 12.5);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn serve_vehicle_runs_hub_autopilot_and_motion() {
    let _rt = crate::realtime::lock();
    use mavarm_sitl::autopilot::{serve_vehicle, VehicleServeConfig};
    let cfg = VehicleServeConfig {
        hub: loopback_hub(),
        motion: known_motion(),
        ..VehicleServeConfig::default()
    };
    let v = serve_vehicle(&cfg).await.unwrap();
    let udp = v.hub.udp_local_addr().unwrap();
    let gs = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    gs.connect(udp).await.unwrap();
    let hello = RawFrame::encode_v2(
        MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 0,
        },
        &MavMessage::HEARTBEAT(d::HEARTBEAT_DATA::default()),
    )
    .unwrap();
    gs.send(hello.as_bytes()).await.unwrap();
    let mut attitude = None;
    timeout(Duration::from_secs(3), async {
        let mut buf = [0u8; 512];
        while attitude.is_none() {
            let n = gs.recv(&mut buf).await.unwrap();
            if let Ok((h, MavMessage::ATTITUDE(a))) =
                RawFrame::from_bytes(&buf[..n]).unwrap().decode()
            {
                assert_eq!((h.system_id, h.component_id), (1, 1));
                attitude = Some(a);
            }
        }
    })
    .await
    .expect("no ATTITUDE from serve_vehicle");
    // The published kinematics advance in real time and are the configured motion.
    let mut rx = v.kinematics.clone();
    let t0 = rx.borrow_and_update().t_s;
    tokio::time::sleep(Duration::from_millis(200)).await;
    let k = *rx.borrow_and_update();
    assert!(k.t_s > t0 + 0.1, "{t0} -> {}", k.t_s);
    let want = VehicleMotion::new(known_motion()).unwrap().sample(k.t_s);
    assert_eq!(k, want);
    let a = attitude.unwrap();
    let at = VehicleMotion::new(known_motion())
        .unwrap()
        .sample(a.time_boot_ms as f64 / 1000.0);
    assert!((a.roll as f64 - at.roll_rad).abs() < 2e-3);
}
