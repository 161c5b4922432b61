//! The MAVLink component on loopback UDP with pymavlink as the ground station (a real peer),
//! and a small stand-in for the runtime that answers the component's requests.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use mavarm::link::component::{channels, ComponentConfig, RuntimeSide};
use mavarm::link::endpoint;
use mavarm::task::{Intent, Progress, Report};
use mavarm::task::{JointTelemetry, OperatingState, Telemetry};
use serde_json::Value;

fn python() -> PathBuf {
    if let Ok(p) = std::env::var("MAVARM_PYTHON") {
        return PathBuf::from(p);
    }
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python");
    assert!(
        p.exists(),
        "no Python interpreter: set MAVARM_PYTHON or run scripts/setup-python"
    );
    p
}

fn run(cmd: &mut std::process::Command, limit: Duration) -> String {
    let mut child = cmd
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("cannot start the Python peer");
    let mut stdout = child.stdout.take().expect("stdout");
    let mut stderr = child.stderr.take().expect("stderr");
    let out_t = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = std::io::Read::read_to_string(&mut stdout, &mut s);
        s
    });
    let err_t = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = std::io::Read::read_to_string(&mut stderr, &mut s);
        s
    });
    let start = Instant::now();
    let status = loop {
        if let Some(st) = child.try_wait().expect("wait") {
            break st;
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            panic!(
                "the Python peer took more than {limit:?}: {}",
                err_t.join().unwrap_or_default()
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let out = out_t.join().unwrap_or_default();
    let err = err_t.join().unwrap_or_default();
    assert!(status.success(), "python failed ({status}): {out} {err}");
    out
}

/// The Python module of our dialect, built once per test run as users build it
/// (scripts/pymavlink-dialect).
fn dialect_dir() -> PathBuf {
    static DIR: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    DIR.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("mavarm-link-py-{}", std::process::id()));
        let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
        let built = run(
            std::process::Command::new(root.join("scripts/pymavlink-dialect"))
                .arg(&dir)
                .env("PYTHON", python()),
            Duration::from_secs(120),
        );
        assert!(dir.join("mavarm.py").exists(), "{built}");
        dir
    })
    .clone()
}

/// A stand-in for the runtime: a state machine fed by the component's requests.
async fn fake_runtime(mut rt: RuntimeSide, stop: tokio::sync::watch::Receiver<bool>) {
    let mut t = Telemetry {
        state: OperatingState::Standby,
        joints: JointTelemetry {
            t_s: 1.5,
            count: 5,
            position: [0.5, -1.0, 1.5, 0.25, 0.015625, f32::NAN, f32::NAN, f32::NAN],
            velocity: [0.0; 8],
            current_a: [0.25; 8],
            torque_nm: [12.5, -3.0, 0.5, 0.0, 0.25, f32::NAN, f32::NAN, f32::NAN],
            torque_setpoint_nm: [12.0, -2.5, 0.5, 0.0, 0.25, f32::NAN, f32::NAN, f32::NAN],
            limit_flags: [0, 4, 1, 0, 8, 0, 0, 0],
        },
        ..Default::default()
    };
    t.tool.position_base_m = [0.3, 0.0, 0.1];
    t.timing.cycle_rate_hz = 100.0;
    let mut jobs: Vec<(u64, Instant, bool, bool)> = Vec::new();
    loop {
        if *stop.borrow() {
            return;
        }
        while let Ok(r) = rt.requests.try_recv() {
            let now = Instant::now();
            match r.intent {
                Intent::Enable(true) if t.state == OperatingState::Standby => {
                    t.state = OperatingState::Hold
                }
                Intent::Enable(false) => t.state = OperatingState::Standby,
                Intent::ProtectiveStop => {
                    t.state = OperatingState::Fault;
                    t.fault_flags |= 256;
                }
                Intent::ClearFaults => {
                    t.state = OperatingState::Standby;
                    t.fault_flags = 0;
                    jobs.push((r.ticket, now, false, false));
                }
                Intent::Contact { force_n, .. } => {
                    jobs.push((r.ticket, now, force_n > 40.0, false))
                }
                Intent::MoveTool { .. } | Intent::MoveJoints { .. } | Intent::Stow { .. } => {
                    jobs.push((r.ticket, now, false, false))
                }
                _ => {}
            }
        }
        let now = Instant::now();
        jobs.retain_mut(|(ticket, since, fails, half)| {
            let age = now - *since;
            let progress = if age > Duration::from_millis(200) {
                if *fails {
                    Progress::Failed("no contact within the maximum travel".into())
                } else {
                    Progress::Done
                }
            } else if age > Duration::from_millis(100) && !*half {
                *half = true;
                Progress::InProgress(50)
            } else {
                return true;
            };
            let last = !matches!(progress, Progress::InProgress(_));
            let _ = rt.reports.try_send(Report {
                ticket: *ticket,
                progress,
            });
            !last
        });
        rt.telemetry.send_replace(t);
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

async fn start(
    param_file: &std::path::Path,
) -> (endpoint::Running, tokio::sync::watch::Sender<bool>, String) {
    let (cside, rside) = channels(64);
    let cfg = ComponentConfig {
        param_file: Some(param_file.to_owned()),
        ..Default::default()
    };
    let running = endpoint::start(cfg, &["udpin:127.0.0.1:0".to_string()], cside)
        .await
        .expect("the component starts");
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    tokio::spawn(fake_runtime(rside, stop_rx));
    let addr = running.local_addrs[0].expect("a UDP address").to_string();
    (running, stop_tx, addr)
}

fn acks(v: &Value, name: &str) -> Vec<(u64, u64)> {
    v["commands"][name]["acks"]
        .as_array()
        .unwrap_or_else(|| panic!("{name}: {}", v["commands"][name]))
        .iter()
        .map(|a| (a[0].as_u64().unwrap_or(999), a[1].as_u64().unwrap_or(999)))
        .collect()
}

fn results(v: &Value, name: &str) -> Vec<u64> {
    acks(v, name).into_iter().map(|a| a.0).collect()
}

fn texts(v: &Value, name: &str) -> String {
    v["commands"][name]["texts"].to_string()
}

const ACCEPTED: u64 = 0;
const TEMPORARILY_REJECTED: u64 = 1;
const DENIED: u64 = 2;
const UNSUPPORTED: u64 = 3;
const FAILED: u64 = 4;
const IN_PROGRESS: u64 = 5;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pymavlink_ground_station_drives_the_component() {
    let dir = std::env::temp_dir().join(format!("mavarm-link-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let param_file = dir.join("params.json");
    let dialect_dir = tokio::task::spawn_blocking(dialect_dir).await.unwrap();
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let py = python();

    let (running, stop, addr) = start(&param_file).await;
    let script = root.join("tests/py/link_gcs.py");
    let (py2, script2, addr2, dd) = (
        py.clone(),
        script.clone(),
        addr.clone(),
        dialect_dir.clone(),
    );
    let out = tokio::task::spawn_blocking(move || {
        run(
            std::process::Command::new(py2)
                .arg(script2)
                .arg("main")
                .arg(addr2)
                .arg(dd),
            Duration::from_secs(90),
        )
    })
    .await
    .unwrap();
    let v: Value = serde_json::from_str(out.trim()).unwrap_or_else(|e| panic!("{e}: {out}"));
    assert!(v.get("error").is_none(), "{v}");
    let stats = running.stats();
    eprintln!("endpoint stats: {stats:?}");
    let _ = stop.send(true);
    running.stop().await;

    // Heartbeat: our identity, 1 Hz.
    assert_eq!(v["heartbeat"]["type"], 48, "MAV_TYPE_GRIPPER");
    assert_eq!(v["heartbeat"]["autopilot"], 8, "MAV_AUTOPILOT_INVALID");
    assert_eq!(v["heartbeat"]["system_status"], 3, "MAV_STATE_STANDBY");
    let hz = v["heartbeat_hz"].as_f64().unwrap();
    assert!((hz - 1.0).abs() < 0.1, "heartbeat at {hz} Hz");

    // Parameters: all of them, indices 0..count, in table order.
    let n = mavarm::link::PARAMS.len();
    assert_eq!(v["param_count"], n as u64);
    let idx: Vec<u64> = v["param_indices"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_u64().unwrap())
        .collect();
    assert_eq!(idx, (0..n as u64).collect::<Vec<_>>());
    let ids: Vec<&str> = v["param_ids"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_str().unwrap())
        .collect();
    let want: Vec<&str> = mavarm::link::PARAMS.iter().map(|p| p.id).collect();
    assert_eq!(ids, want);
    assert_eq!(v["set_ok"]["value"], 80.0);
    assert_eq!(
        v["set_out_of_range"]["value"], 80.0,
        "the old value is sent back"
    );
    assert!(
        v["set_out_of_range"]["texts"]
            .to_string()
            .contains("outside"),
        "{v}"
    );
    assert!(
        v["set_unknown"]["texts"]
            .to_string()
            .contains("NO_SUCH_PARAM"),
        "{v}"
    );
    assert_eq!(v["read_back"][0], 80.0);

    // Commands, in the states the stand-in runtime went through.
    assert_eq!(results(&v, "move_tool_standby"), vec![TEMPORARILY_REJECTED]);
    assert!(
        texts(&v, "move_tool_standby").contains("enable it first"),
        "{}",
        texts(&v, "move_tool_standby")
    );
    assert_eq!(results(&v, "arm"), vec![ACCEPTED]);
    assert_eq!(
        acks(&v, "move_tool"),
        vec![(IN_PROGRESS, 0), (IN_PROGRESS, 50), (ACCEPTED, 100)]
    );
    assert_eq!(results(&v, "move_tool_nan_position"), vec![DENIED]);
    assert_eq!(
        results(&v, "move_joints"),
        vec![IN_PROGRESS, IN_PROGRESS, ACCEPTED]
    );
    assert_eq!(
        results(&v, "contact"),
        vec![IN_PROGRESS, IN_PROGRESS, ACCEPTED]
    );
    assert_eq!(
        results(&v, "contact_fails"),
        vec![IN_PROGRESS, IN_PROGRESS, FAILED]
    );
    assert!(
        texts(&v, "contact_fails").contains("no contact"),
        "{}",
        texts(&v, "contact_fails")
    );
    assert_eq!(
        results(&v, "contact_too_strong"),
        vec![DENIED],
        "above FORCE_MAX_N (80)"
    );
    assert!(texts(&v, "contact_too_strong").contains("FORCE_MAX_N"));
    assert_eq!(results(&v, "gripper"), vec![ACCEPTED]);
    assert_eq!(results(&v, "hold"), vec![ACCEPTED]);
    assert_eq!(
        results(&v, "stow"),
        vec![IN_PROGRESS, IN_PROGRESS, ACCEPTED]
    );
    assert_eq!(results(&v, "tare"), vec![ACCEPTED]);
    assert_eq!(results(&v, "select_impedance"), vec![ACCEPTED]);
    assert_eq!(results(&v, "select_bad"), vec![DENIED]);
    assert_eq!(results(&v, "teleop_on"), vec![ACCEPTED]);
    assert_eq!(results(&v, "teleop_off"), vec![ACCEPTED]);
    assert_eq!(
        results(&v, "unknown_4242"),
        vec![UNSUPPORTED],
        "a command id MavCmd lacks"
    );
    assert_eq!(results(&v, "takeoff"), vec![UNSUPPORTED]);
    assert_eq!(results(&v, "storage_write"), vec![ACCEPTED]);
    assert_eq!(results(&v, "interval_unknown"), vec![UNSUPPORTED]);
    assert_eq!(results(&v, "request_status"), vec![ACCEPTED]);
    assert_eq!(results(&v, "request_unknown"), vec![UNSUPPORTED]);
    assert_eq!(results(&v, "disarm"), vec![ACCEPTED]);
    assert_eq!(results(&v, "gripper_disarmed"), vec![TEMPORARILY_REJECTED]);
    assert_eq!(results(&v, "arm_again"), vec![ACCEPTED]);
    assert_eq!(results(&v, "stop"), vec![ACCEPTED]);
    assert_eq!(results(&v, "arm_in_fault"), vec![TEMPORARILY_REJECTED]);
    assert!(texts(&v, "arm_in_fault").contains("clear faults"));
    assert_eq!(
        results(&v, "clear_faults"),
        vec![IN_PROGRESS, IN_PROGRESS, ACCEPTED]
    );

    // TIMESYNC answered with our clock.
    assert!(
        v["timesync"]["tc1"].as_i64().unwrap_or(0) > 0,
        "{}",
        v["timesync"]
    );

    // Our messages as pymavlink decodes them with the dialect from mavarm.xml.
    let ours = &v["ours"];
    for m in [
        "MANIPULATOR_STATUS",
        "MANIPULATOR_JOINT_STATE",
        "MANIPULATOR_TOOL_STATE",
        "MANIPULATOR_WRENCH",
        "MANIPULATOR_LINK_STATS",
    ] {
        assert!(ours.get(m).is_some(), "pymavlink never decoded {m}: {ours}");
    }
    let j = &ours["MANIPULATOR_JOINT_STATE"];
    assert_eq!(j["count"], 5);
    assert_eq!(j["time_usec"], 1_500_000);
    assert_eq!(j["position"][0], 0.5);
    assert_eq!(j["position"][4], 0.015625);
    // the extension fields: measured and commanded torques, the limiter's flags
    assert_eq!(j["torque"][0], 12.5, "{j}");
    assert_eq!(j["torque_setpoint"][1], -2.5, "{j}");
    assert_eq!(
        j["limit_flags"],
        serde_json::json!([0, 4, 1, 0, 8, 0, 0, 0]),
        "{j}"
    );
    // the frame counters: every frame this ground station sent so far was taken in
    let ls = &ours["MANIPULATOR_LINK_STATS"];
    assert!(ls["frames_ok"].as_u64().unwrap_or(0) > 10, "{ls}");
    assert_eq!(ls["crc"], 0, "{ls}");
    assert_eq!(
        ours["MANIPULATOR_TOOL_STATE"]["x"]
            .as_f64()
            .map(|x| (x * 1e6).round()),
        Some(300_000.0)
    );
    let d0 = v["joint_hz_default"].as_f64().unwrap();
    let d1 = v["joint_hz_after"].as_f64().unwrap();
    assert!((d0 - 20.0).abs() < 3.0, "default joint state rate {d0} Hz");
    assert_eq!(v["interval_ack"]["acks"][0][0], ACCEPTED);
    assert!(
        (d1 - 10.0).abs() < 1.5,
        "joint state rate after SET_MESSAGE_INTERVAL {d1} Hz"
    );
    assert_eq!(v["interval_off"]["acks"][0][0], ACCEPTED);
    assert!(
        v["joint_count_off"].as_u64().unwrap() <= 1,
        "stream not stopped: {v}"
    );

    // Every frame the ground station sent was taken in.
    let f = stats.links[0].frames;
    assert_eq!(f.rejected_frames(), 0, "{stats:?}");
    assert!(f.frames_ok > 50);

    // Restart with the same file: the value set survives.
    let (running, stop, addr) = start(&param_file).await;
    assert!(running.warnings.is_empty(), "{:?}", running.warnings);
    let out = tokio::task::spawn_blocking(move || {
        run(
            std::process::Command::new(py)
                .arg(script)
                .arg("readback")
                .arg(addr),
            Duration::from_secs(30),
        )
    })
    .await
    .unwrap();
    let _ = stop.send(true);
    running.stop().await;
    let v: Value = serde_json::from_str(out.trim()).unwrap_or_else(|e| panic!("{e}: {out}"));
    assert_eq!(v["read_back"][0], 80.0, "{v}");
    assert_eq!(v["read_back"][2], n as u64);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Hostile input built with pymavlink (tests/py/link_hostile.py): first 10,000 datagrams of
/// chaos (random bytes, frames cut and mangled anywhere), then 100,000 datagrams whose fate
/// the parser's rules decide: valid frames of every message with random field contents, CRC
/// errors, truncations, unknown ids, unknown flags, junk. No stall (every 100th datagram is a
/// request that must be answered), the heartbeat never more than 100 ms late, and the
/// component's own MANIPULATOR_LINK_STATS accounts for every datagram of the second phase.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_frames_from_pymavlink_are_all_accounted_for() {
    let dir = std::env::temp_dir().join(format!("mavarm-link-hostile-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    let dialect = tokio::task::spawn_blocking(dialect_dir).await.unwrap();
    let (running, stop, addr) = start(&dir.join("params.json")).await;
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/py/link_hostile.py");
    let out = tokio::task::spawn_blocking(move || {
        run(
            std::process::Command::new(python())
                .arg(script)
                .arg(addr)
                .arg(dialect)
                .arg("100000"),
            Duration::from_secs(300),
        )
    })
    .await
    .unwrap();
    let stats = running.stats();
    let _ = stop.send(true);
    running.stop().await;
    let _ = std::fs::remove_dir_all(&dir);
    let v: Value = serde_json::from_str(out.trim()).unwrap_or_else(|e| panic!("{e}: {out}"));
    eprintln!("{v}");
    assert!(v.get("error").is_none(), "{v}");
    assert_eq!(v["pings_unanswered"], 0, "the component stalled: {v}");
    // every datagram of phase 2, by the component's own count
    assert!(
        !v["delta"].is_null(),
        "no MANIPULATOR_LINK_STATS after the bursts: {v}"
    );
    assert_eq!(v["delta"], v["expected"], "{v}");
    let tally = &v["tally"];
    for k in ["valid", "crc", "truncated", "unknown", "flags", "junk"] {
        assert!(tally[k].as_u64().unwrap_or(0) > 1000, "{k}: {tally}");
    }
    // and what the component did with the valid ones: some were for us and got answers
    assert!(v["after"]["commands"].as_u64().unwrap_or(0) > 1000, "{v}");
    assert!(
        v["after"]["commands_unsupported"].as_u64().unwrap_or(0) > 100,
        "{v}"
    );
    assert!(v["after"]["not_for_us"].as_u64().unwrap_or(0) > 1000, "{v}");
    assert!(v["after"]["undecodable"].as_u64().unwrap_or(0) > 0, "{v}");
    // the message and the endpoint's own counters agree
    let f = stats.links[0].frames;
    assert_eq!(Some(f.crc), v["after"]["crc"].as_u64(), "{f:?}");
    // the heartbeat: 1 Hz, never more than 100 ms late
    let spent = v["spent_s"].as_f64().unwrap_or(0.0);
    let beats = v["heartbeats"].as_f64().unwrap_or(0.0);
    assert!(beats >= spent - 2.0, "{beats} heartbeats in {spent} s");
    let gap = v["heartbeat_max_gap_s"].as_f64().unwrap_or(f64::INFINITY);
    assert!(gap <= 1.1, "a heartbeat came {gap} s after the one before");
}

/// A component on a signed link that refuses unsigned frames, allowing system 255 only.
async fn start_signed(
    key_file: &std::path::Path,
    param_file: &std::path::Path,
) -> (endpoint::Running, tokio::sync::watch::Sender<bool>, String) {
    use mavarm::link::endpoint::{LinkSpec, SigningSpec};
    use mavarm::link::signing::SigningKey;
    let (cside, rside) = channels(64);
    let cfg = ComponentConfig {
        param_file: Some(param_file.to_owned()),
        allowed_system_ids: vec![255],
        ..Default::default()
    };
    let key = SigningKey::load(key_file).expect("the key file");
    let links = [LinkSpec {
        address: "udpin:127.0.0.1:0".into(),
        signing: Some(SigningSpec {
            key,
            link_id: 7,
            accept_unsigned: false,
            timestamp_file: Some(key_file.with_extension("timestamp")),
        }),
    }];
    let running = endpoint::start_links(cfg, &links, cside, None)
        .await
        .expect("the component starts");
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    tokio::spawn(fake_runtime(rside, stop_rx));
    let addr = running.local_addrs[0].expect("a UDP address").to_string();
    (running, stop_tx, addr)
}

/// pymavlink with the same key as the real peer: its signed traffic is taken and our signed
/// replies verify in it; unsigned frames, a replayed frame, another key's frames are refused and
/// counted; a system outside the allow-list is DENIED; the signing clock survives a restart.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn signed_link_with_pymavlink() {
    let dir = std::env::temp_dir().join(format!("mavarm-link-sign-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let key_hex = "3f1c9a0e5b7d2468ace013579bdf02468ace13579bdf0246a8c1e3f5b7d90123";
    let key_file = dir.join("gcs.key");
    std::fs::write(&key_file, format!("{key_hex}\n")).unwrap();
    let param_file = dir.join("params.json");
    let (running, stop, addr) = start_signed(&key_file, &param_file).await;
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let (py, script) = (python(), root.join("tests/py/link_gcs.py"));
    let out = tokio::task::spawn_blocking(move || {
        run(
            std::process::Command::new(py)
                .arg(script)
                .arg("signing")
                .arg(addr)
                .arg(key_hex),
            Duration::from_secs(60),
        )
    })
    .await
    .unwrap();
    let stamp = running.signing_timestamp();
    let _ = stop.send(true);
    let stats = running.stop().await;
    eprintln!("{}\n{stats:?}", stats.summary());
    let v: Value = serde_json::from_str(out.trim()).unwrap_or_else(|e| panic!("{e}: {out}"));
    assert!(v.get("error").is_none(), "{v}");

    // Signed both ways.
    assert_eq!(v["heartbeat"]["signed"], true, "{v}");
    assert_eq!(v["heartbeat"]["link_id"], 7, "{v}");
    assert_eq!(v["signed_cmd"]["acks"][0][0], ACCEPTED, "{v}");
    let rx = &v["signed_rx"];
    assert_eq!(
        rx["bad_data"], 0,
        "every frame of ours verified in pymavlink: {v}"
    );
    assert_eq!(rx["unsigned"], 0, "{v}");
    assert!(rx["signed"].as_u64().unwrap() >= 5, "{v}");
    let f = stats.frames();
    assert!(f.signed_ok >= 5, "{f:?}");

    // The same signed bytes twice: the second is a replay.
    assert_eq!(v["replay"]["signed"], true);
    assert_eq!(
        v["replay"]["first"].as_array().map(Vec::len),
        Some(1),
        "{v}"
    );
    assert_eq!(
        v["replay"]["second"].as_array().map(Vec::len),
        Some(0),
        "{v}"
    );
    assert_eq!(f.replay, 1, "{f:?}");

    // Unsigned and wrongly signed frames: no answer, counted.
    assert_eq!(v["unsigned_cmd"]["acks"], serde_json::json!([]), "{v}");
    assert_eq!(v["wrong_key_cmd"]["acks"], serde_json::json!([]), "{v}");
    assert!(
        f.unsigned >= 2,
        "the unsigned GCS's heartbeat and command: {f:?}"
    );
    assert!(
        f.signature >= 2,
        "the other key's heartbeat and command: {f:?}"
    );

    // A good signature from system 77, not in the allow-list.
    assert_eq!(v["stranger_cmd"]["acks"][0][0], DENIED, "{v}");
    assert!(
        v["stranger_cmd"]["texts"]
            .to_string()
            .contains("system 77 is not in"),
        "{v}"
    );
    assert_eq!(v["stranger_param_set"]["value"], 50.0, "unchanged: {v}");
    assert!(stats.component.not_allowed >= 2, "{stats:?}");
    assert_eq!(
        stats.component.frames, f,
        "the component sees the links' counters"
    );
    assert!(stats.summary().contains(&format!("{} replay", f.replay)));

    // Restart: the signing clock starts past where it stopped.
    let saved: u64 = std::fs::read_to_string(key_file.with_extension("timestamp"))
        .unwrap()
        .trim()
        .parse()
        .unwrap();
    assert!(saved >= stamp && stamp > 0, "{saved} {stamp}");
    let (running, stop, _) = start_signed(&key_file, &param_file).await;
    assert!(running.signing_timestamp() > saved, "the clock went back");
    let _ = stop.send(true);
    running.stop().await;
    let _ = std::fs::remove_dir_all(&dir);
}

/// A pymavlink autopilot streams a known motion, stamped with its sample times and sent 30 ms
/// late, and answers TIMESYNC on a clock 100 s ahead of ours: the snapshot the control cycle
/// reads matches the motion, and its ages count the 30 ms the messages spent in transit.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_pymavlink_autopilots_motion_reaches_the_snapshot_with_its_ages() {
    use mavarm::link::vehicle::{AttitudeSource, ImuSource, TimeSource};
    let (cside, rside) = channels(64);
    let vehicle = rside.vehicle.clone();
    let cfg = ComponentConfig::default();
    assert_eq!(cfg.autopilot, Some((1, 1)));
    let running = endpoint::start(cfg, &["udpin:127.0.0.1:0".to_string()], cside)
        .await
        .expect("the component starts");
    let (stop, stop_rx) = tokio::sync::watch::channel(false);
    tokio::spawn(fake_runtime(rside, stop_rx));
    let addr = running.local_addrs[0].expect("a UDP address").to_string();
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/py/link_autopilot.py");
    let out = tokio::task::spawn_blocking(move || {
        run(
            std::process::Command::new(python())
                .arg(script)
                .arg(addr)
                .arg("3.5")
                .arg("30"),
            Duration::from_secs(60),
        )
    })
    .await
    .unwrap();
    // the snapshot right after the last message
    let now = Instant::now();
    let v = *vehicle.borrow();
    let _ = stop.send(true);
    running.stop().await;
    let sent: Value = serde_json::from_str(out.trim()).unwrap_or_else(|e| panic!("{e}: {out}"));
    eprintln!("{sent}\n{}", v.summary(now));
    assert!(
        sent["timesyncs_answered"].as_u64().unwrap_or(0) >= 3,
        "{sent}"
    );
    // asked as soon as it spoke (ATTITUDE, HIGHRES_IMU, LOCAL_POSITION_NED)
    assert!(sent["stream_requests"].as_u64().unwrap_or(0) >= 3, "{sent}");
    // every ATTITUDE taken (loopback drops nothing at 50 Hz)
    assert_eq!(Some(v.attitude_count), sent["sent"]["ATTITUDE"].as_u64());
    assert_eq!(v.attitude_source, AttitudeSource::Euler);
    assert_eq!(v.imu_source, ImuSource::Highres);
    let (r, p, y) = v.q_ned_body.euler_angles();
    for (got, want) in [(r, 0.2), (p, -0.1), (y, 1.0)] {
        assert!((got - want).abs() < 1e-6, "attitude {r} {p} {y}");
    }
    let w = v.omega_body;
    assert!(
        (w - nalgebra::Vector3::new(0.05, -0.02, 0.01)).norm() < 1e-6,
        "{w}"
    );
    let f = v.specific_force_body.expect("specific force");
    assert!(
        (f - nalgebra::Vector3::new(0.5, -0.25, -9.81)).norm() < 1e-5,
        "{f}"
    );
    let pos = v.position_ned.expect("position");
    assert!(
        (pos - nalgebra::Vector3::new(1.0, 2.0, 3.0)).norm() < 1e-6,
        "{pos}"
    );
    let vel = v.velocity_ned.expect("velocity");
    assert!(
        (vel - nalgebra::Vector3::new(0.1, 0.0, 0.0)).norm() < 1e-6,
        "{vel}"
    );
    // the stamps are the autopilot's sample times: 30 ms (+ the loopback and the ms
    // rounding of time_boot_ms) before the arrival
    assert_eq!(v.time_source, TimeSource::Timesync);
    let lat = v.attitude_latency.expect("latency").as_secs_f64();
    assert!((0.028..0.045).contains(&lat), "attitude in transit {lat} s");
    let age = v.attitude_age(now).unwrap().as_secs_f64();
    assert!(age >= lat && age < lat + 0.25, "attitude age {age} s");
}
