//! `mavarm run`, the real controller binary, against `mavarm-sitl serve` (the arm on a pty,
//! the vehicle behind the hub), with pymavlink as the ground station: it finds the arm and
//! the vehicle, answers the ground station's commands through the hub (enable, move, a 10 N
//! contact, slide, retract, disable), and on SIGTERM leaves the arm in its safe mode and
//! exits 0.

use crate::peers::{python, root};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::SystemTime;
use std::time::{Duration, Instant};

/// The `mavarm` binary next to this package's own (one workspace, one target directory).
fn mavarm_bin() -> PathBuf {
    let sitl = PathBuf::from(env!("CARGO_BIN_EXE_mavarm-sitl"));
    let p = sitl.with_file_name("mavarm");
    assert!(
        p.exists(),
        "{} not built: `cargo build --bin mavarm` (cargo test --workspace builds it)",
        p.display()
    );
    p
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

struct Kill(Child);
impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Lines of `child`'s stderr as they come.
fn lines(child: &mut Child) -> mpsc::Receiver<String> {
    let (tx, rx) = mpsc::channel();
    let err = child.stderr.take().expect("piped stderr");
    std::thread::spawn(move || {
        for l in BufReader::new(err).lines().map_while(Result::ok) {
            if tx.send(l).is_err() {
                break;
            }
        }
    });
    rx
}

fn wait_for(rx: &mpsc::Receiver<String>, what: &str, within: Duration, seen: &mut Vec<String>) {
    let end = Instant::now() + within;
    while Instant::now() < end {
        if let Ok(l) = rx.recv_timeout(Duration::from_millis(100)) {
            let hit = l.contains(what);
            seen.push(l);
            if hit {
                return;
            }
        }
    }
    panic!("{what:?} not seen within {within:?}:\n{}", seen.join("\n"));
}

/// The simulator serving on fresh loopback ports, and a `mavarm run` configuration for it.
struct Sim {
    _serve: Kill,
    /// The truth lines (`truth {json}`) as they come, with the wall-clock time they came.
    truth: mpsc::Receiver<(f64, String)>,
    dir: PathBuf,
    cfg: PathBuf,
    /// The arm's serial link (the pty's symlink).
    link: PathBuf,
    udp: u16,
    tcp: u16,
    /// Where the sim answers BPL over UDP (the Bravo's Ethernet port).
    bpl: u16,
}

fn unix_s() -> f64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

fn sim(name: &str) -> Sim {
    sim_with(name, None)
}

/// [`sim`] on `scenario` (the serve's default, sitl/scenarios/contact.toml, if none).
fn sim_with(name: &str, scenario: Option<&Path>) -> Sim {
    let root = root();
    let dir = std::env::temp_dir().join(format!("mavarm-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let link = dir.join("arm");
    let (tcp, udp, bpl) = (free_port(), free_port(), free_port());
    let mut serve = Command::new(env!("CARGO_BIN_EXE_mavarm-sitl"));
    serve
        .current_dir(&root)
        .args(["serve", "--link"])
        .arg(&link)
        .args(["--tcp", &format!("127.0.0.1:{tcp}")])
        .args(["--udp", &format!("127.0.0.1:{udp}")])
        .args(["--bpl-udp", &format!("127.0.0.1:{bpl}")])
        .args(["--truth-every-s", "0.1"]);
    if let Some(s) = scenario {
        serve.arg("--scenario").arg(s);
    }
    let mut serve = serve
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("start mavarm-sitl serve");
    let out = serve.stdout.take().expect("piped stdout");
    let (tx, truth) = mpsc::channel();
    std::thread::spawn(move || {
        for l in BufReader::new(out).lines().map_while(Result::ok) {
            if let Some(j) = l.strip_prefix("truth ") {
                if tx.send((unix_s(), j.to_owned())).is_err() {
                    break;
                }
            }
        }
    });
    let serve = Kill(serve);
    let end = Instant::now() + Duration::from_secs(20);
    while !link.exists() && Instant::now() < end {
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(
        link.exists(),
        "the sim's arm link {} never appeared",
        link.display()
    );
    let cfg = dir.join("mavarm.toml");
    write_config(&cfg, &link, &dir, tcp, 25);
    Sim {
        _serve: serve,
        truth,
        dir,
        cfg,
        link,
        udp,
        tcp,
        bpl,
    }
}

/// config/sitl.toml at `cfg`, pointed at the arm on `link` and the hub's TCP port `tcp`, as
/// component `component`, its logs and parameter file in `dir`.
fn write_config(cfg: &Path, link: &Path, dir: &Path, tcp: u16, component: u8) {
    let root = root();
    let text = std::fs::read_to_string(root.join("config/sitl.toml")).unwrap();
    let arm = root.join("config/arms/bravo7.toml");
    let text = text
        .replace(
            "\"/tmp/mavarm-sitl/arm\"",
            &format!("{:?}", link.display().to_string()),
        )
        .replace(
            "\"arms/bravo7.toml\"",
            &format!("{:?}", arm.display().to_string()),
        )
        .replace(
            "log_dir = \"logs\"",
            &format!(
                "log_dir = {:?}\nparam_file = {:?}",
                dir.join("logs").display().to_string(),
                dir.join("params.json").display().to_string()
            ),
        );
    // 25 Hz: the serial bus carries about 30 cycles a second; the margin keeps a loaded test
    // machine from skipping deadlines (and the executive from degrading moves to hold)
    let text = text.replace("[runtime]\n", "[runtime]\nperiod_s = 0.04\n");
    // its [mavlink] section on this hub, as this component
    let text = text
        .replace("component_id = 25", &format!("component_id = {component}"))
        .replace("tcpout:127.0.0.1:5777", &format!("tcpout:127.0.0.1:{tcp}"));
    // A CI machine with two cores shared with builds stalls a process for a few hundred ms at
    // times: a longer grace for stale joint states (0.25 s by default) and for skipped deadlines
    // keeps those stalls from faulting the arm in the tests that are not about them (an
    // unplugged bus still faults it within the second)
    let text = format!("{text}\n[supervisor]\nstale_grace_s = 1.0\noverrun_hold_fraction = 0.8\n");
    std::fs::write(cfg, text).unwrap();
}

fn start_run(cfg: &Path, extra: &[&str]) -> (Child, mpsc::Receiver<String>) {
    let mut run = Command::new(mavarm_bin())
        .arg("run")
        .args(extra)
        .arg("--config")
        .arg(cfg)
        .env("RUST_LOG", "info")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start mavarm run");
    let rx = lines(&mut run);
    (run, rx)
}

/// SIGTERM, then the exit status and the rest of the log.
fn terminate(run: &mut Child, rx: &mpsc::Receiver<String>, seen: &mut Vec<String>) -> i32 {
    let pid = run.id().to_string();
    let killed = Command::new("kill").args(["-TERM", &pid]).status().unwrap();
    assert!(killed.success());
    let end = Instant::now() + Duration::from_secs(15);
    let status = loop {
        if let Some(s) = run.try_wait().unwrap() {
            break s;
        }
        assert!(
            Instant::now() < end,
            "mavarm run did not stop within 15 s of SIGTERM"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    while let Ok(l) = rx.recv_timeout(Duration::from_millis(500)) {
        seen.push(l);
    }
    status.code().unwrap_or(-1)
}

/// Once the arm is enabled, 2 s of cycles, then SIGTERM ([`terminate`]).
fn enabled_for_2_s_then_terminated(
    run: &mut Child,
    rx: &mpsc::Receiver<String>,
    seen: &mut Vec<String>,
) -> i32 {
    wait_for(rx, "cycle: arm enabled", Duration::from_secs(30), seen);
    std::thread::sleep(Duration::from_secs(2));
    terminate(run, rx, seen)
}

#[test]
fn mavarm_run_holds_the_simulated_arm_and_stops_on_sigterm() {
    let _rt = crate::realtime::lock();
    let sim = sim("run-e2e");
    let (mut run, rx) = start_run(&sim.cfg, &["--hold-on-start"]);
    let run_guard = &mut run;
    let mut seen = Vec::new();
    wait_for(&rx, "connected", Duration::from_secs(30), &mut seen);
    wait_for(&rx, "arm: 7 devices", Duration::from_secs(30), &mut seen);
    let code = enabled_for_2_s_then_terminated(run_guard, &rx, &mut seen);
    let log = seen.join("\n");
    assert_eq!(code, 0, "{log}");
    assert!(log.contains("SIGTERM: stopping"), "{log}");
    // sensorless without a calibration: the log says what would sharpen it
    assert!(log.contains("`mavarm calibrate`"), "{log}");
    let stopped = seen
        .iter()
        .find(|l| l.contains("stopped after"))
        .unwrap_or_else(|| panic!("no summary in {log}"));
    assert!(stopped.contains("the arm is in Hold"), "{stopped}");
    let cycles: u64 = stopped
        .split("stopped after ")
        .nth(1)
        .and_then(|s| s.split(' ').next())
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    assert!(cycles >= 20, "{stopped}");
    let _ = std::fs::remove_dir_all(&sim.dir);
}

/// The dialect's Python module, built as users build it, in the sim's folder.
fn dialect(sim: &Sim) -> PathBuf {
    let dialect = sim.dir.join("py");
    let built = Command::new(root().join("scripts/pymavlink-dialect"))
        .arg(&dialect)
        .env("PYTHON", python())
        .output()
        .expect("scripts/pymavlink-dialect");
    assert!(
        dialect.join("mavarm.py").exists(),
        "{}",
        String::from_utf8_lossy(&built.stderr)
    );
    dialect
}

#[test]
fn sigterm_during_a_move_leaves_the_safe_mode_and_a_tlog_pymavlink_reads() {
    let _rt = crate::realtime::lock();
    let sim = sim("sigterm-e2e");
    let (mut run, rx) = start_run(&sim.cfg, &[]);
    let mut seen = Vec::new();
    wait_for(&rx, "law: ", Duration::from_secs(60), &mut seen);
    let (py, dialect) = (python(), dialect(&sim));
    let mut gcs = Command::new(&py)
        .arg(root().join("sitl/tests/py/run_gcs.py"))
        .arg(format!("127.0.0.1:{}", sim.udp))
        .arg(&dialect)
        .args(["3", "moving"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("run the ground station");
    let mut out = BufReader::new(gcs.stdout.take().expect("piped stdout")).lines();
    let first = out.next().and_then(Result::ok).unwrap_or_default();
    assert!(
        first.contains("\"moving\": true"),
        "{first}\n{}",
        seen.join("\n")
    );
    let code = terminate(&mut run, &rx, &mut seen);
    let last = out.next().and_then(Result::ok).unwrap_or_default();
    let _ = gcs.wait();
    let log = seen.join("\n");
    assert_eq!(code, 0, "{log}");
    assert!(log.contains("SIGTERM: stopping"), "{log}");
    assert!(log.contains("the arm is in Hold"), "{log}");
    let v: serde_json::Value =
        serde_json::from_str(&last).unwrap_or_else(|e| panic!("{e}: {last}\n{log}"));
    // moving when the signal came, in the safe mode (standby) after it, as the ground
    // station heard it
    // (enabled straight into a move, the arm may go STANDBY -> ACTIVE without the brief HOLD)
    let heard = v["texts"].to_string();
    let (active, standby) = (heard.find("-> ACTIVE"), heard.rfind("-> STANDBY"));
    assert!(
        active.is_some() && standby.is_some() && active < standby,
        "{v}\n{log}"
    );
    // the flight recorder: one .tlog, complete, that pymavlink reads
    let rec = seen
        .iter()
        .find(|l| l.contains("recorder: "))
        .unwrap_or_else(|| panic!("no recorder summary in {log}"));
    assert!(rec.contains("(0 dropped)"), "{rec}");
    let tlogs: Vec<PathBuf> = std::fs::read_dir(sim.dir.join("logs"))
        .map(|d| {
            d.filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|x| x == "tlog"))
                .collect()
        })
        .unwrap_or_default();
    assert_eq!(tlogs.len(), 1, "{tlogs:?}");
    let read = Command::new(&py)
        .env("PYTHONPATH", &dialect)
        .arg("-c")
        .arg(
            "import sys, json, os\n\
             os.environ['MAVLINK20'] = '1'\n\
             from pymavlink import mavutil\n\
             import mavarm\n\
             m = mavutil.mavlink_connection(sys.argv[1], dialect='common')\n\
             m.mav = mavarm.MAVLink(None); m.mav.robust_parsing = True\n\
             n = {}; texts = []; bad = 0\n\
             while True:\n\
             \x20   msg = m.recv_match()\n\
             \x20   if msg is None: break\n\
             \x20   t = msg.get_type()\n\
             \x20   if t == 'BAD_DATA': bad += 1; continue\n\
             \x20   k = '%s/%d' % (t, msg.get_srcComponent()); n[k] = n.get(k, 0) + 1\n\
             \x20   if t == 'STATUSTEXT': texts.append(msg.text)\n\
             print(json.dumps({'n': n, 'texts': texts, 'bad': bad}))\n",
        )
        .arg(&tlogs[0])
        .output()
        .expect("read the tlog with pymavlink");
    let t: serde_json::Value = serde_json::from_slice(&read.stdout).unwrap_or_else(|e| {
        panic!(
            "{e}: {}{}",
            String::from_utf8_lossy(&read.stdout),
            String::from_utf8_lossy(&read.stderr)
        )
    });
    let n = |k: &str| t["n"][k].as_u64().unwrap_or(0);
    assert_eq!(t["bad"], 0, "{t}");
    // ours out, the ground station's and the autopilot's in
    assert!(n("HEARTBEAT/25") >= 3, "{t}");
    assert!(n("MANIPULATOR_STATUS/25") >= 3, "{t}");
    assert!(n("COMMAND_ACK/25") >= 2, "{t}");
    assert!(n("COMMAND_LONG/190") >= 2, "{t}");
    assert!(n("ATTITUDE/1") >= 10, "{t}");
    let texts = t["texts"].to_string();
    assert!(texts.contains("-> STANDBY"), "the end is in the log: {t}");
    let _ = std::fs::remove_dir_all(&sim.dir);
}

/// `[[result, progress], ...]` of one command in the script's answer.
fn acks(v: &serde_json::Value, key: &str) -> Vec<(i64, i64)> {
    v[key]
        .as_array()
        .unwrap_or_else(|| panic!("no {key} in {v}"))
        .iter()
        .map(|a| (a[0].as_i64().unwrap_or(-1), a[1].as_i64().unwrap_or(-1)))
        .collect()
}

fn final_result(v: &serde_json::Value, key: &str) -> i64 {
    acks(v, key).last().map_or(-1, |a| a.0)
}

fn vec3(v: &serde_json::Value, key: &str) -> [f64; 3] {
    let a = v[key]
        .as_array()
        .unwrap_or_else(|| panic!("no {key} in {v}"));
    [0, 1, 2].map(|i| a[i].as_f64().unwrap_or(f64::NAN))
}

const ACCEPTED: i64 = 0;
const TEMPORARILY_REJECTED: i64 = 1;
const FAILED: i64 = 4;
const IN_PROGRESS: i64 = 5;

#[test]
fn a_ground_station_drives_mavarm_run_through_the_hub() {
    let _rt = crate::realtime::lock();
    let sim = sim("gcs-e2e");
    let (mut run, rx) = start_run(&sim.cfg, &[]);
    let mut seen = Vec::new();
    wait_for(&rx, "law: ", Duration::from_secs(60), &mut seen);
    let (py, dialect) = (python(), dialect(&sim));
    // law 1 = impedance (see the note in the assertions below)
    let gcs = Command::new(&py)
        .arg(root().join("sitl/tests/py/run_gcs.py"))
        .arg(format!("127.0.0.1:{}", sim.udp))
        .arg(&dialect)
        .arg("1")
        .stderr(Stdio::piped())
        .output()
        .expect("run the ground station");
    let code = terminate(&mut run, &rx, &mut seen);
    let log = seen.join("\n");
    let stdout = String::from_utf8_lossy(&gcs.stdout);
    let v: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap_or_else(|e| {
        panic!(
            "the ground station's answer ({e}): {stdout}\n{}\n{log}",
            String::from_utf8_lossy(&gcs.stderr)
        )
    });
    let ctx = format!("{v:#}\n{log}");
    assert_eq!(code, 0, "{ctx}");
    assert_eq!(v["standby"], true, "{ctx}");
    // a move while disabled: refused with the reason, the arm untouched
    assert_eq!(
        acks(&v, "refused_while_disabled"),
        vec![(TEMPORARILY_REJECTED, 0)],
        "{ctx}"
    );
    assert!(
        v["texts"].as_array().is_some_and(|t| t
            .iter()
            .any(|t| t.as_str().is_some_and(|t| t.contains("enable it first")))),
        "{ctx}"
    );
    assert_eq!(final_result(&v, "enable"), ACCEPTED, "{ctx}");
    assert_eq!(final_result(&v, "select"), ACCEPTED, "{ctx}");
    // the move: IN_PROGRESS with rising progress, then ACCEPTED, the tool within 2 cm
    let mv = acks(&v, "move");
    assert!(mv.len() >= 3 && mv[0] == (IN_PROGRESS, 0), "{ctx}");
    assert!(mv.windows(2).all(|w| w[1].1 >= w[0].1), "{ctx}");
    assert_eq!(mv.last().map(|a| a.0), Some(ACCEPTED), "{ctx}");
    let (goal, reached) = (vec3(&v, "move_goal"), vec3(&v, "move_reached"));
    let err = (0..3)
        .map(|i| (goal[i] - reached[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(err < 0.02, "move ended {err:.3} m from its goal\n{ctx}");
    // the contact task: IN_PROGRESS through the approach (0-50 %) and the push (50-100 %),
    // then ACCEPTED once the force estimate has settled on 10 N, or FAILED with the reason
    // (it did not settle; the force limit tripped and the arm backed off): on this plant the
    // laws here do not regulate the force well enough for one outcome every run (see below)
    let contact = acks(&v, "contact");
    assert!(contact.first() == Some(&(IN_PROGRESS, 0)), "{ctx}");
    let texts = v["texts"].to_string();
    assert!(texts.contains("contact: touched after"), "{ctx}");
    match contact.last().map(|a| a.0) {
        Some(ACCEPTED) => assert!(contact.iter().any(|a| a.1 >= 50), "{ctx}"),
        Some(FAILED) => assert!(
            texts.contains("did not settle") || texts.contains("above the limit"),
            "{ctx}"
        ),
        other => panic!("contact ended with {other:?}\n{ctx}"),
    }
    let est: Vec<f64> = v["push_estimate_n"]
        .as_array()
        .map(|a| a.iter().filter_map(|x| x.as_f64()).collect())
        .unwrap_or_default();
    assert!(!est.is_empty(), "{ctx}");
    let est_mean = est.iter().sum::<f64>() / est.len() as f64;
    // what the simulator says: the tool really reached the wall, and did not crush it
    let t_sent = v["contact_sent"].as_f64().unwrap_or(0.0);
    let (t0, t1) = (
        v["push"][0].as_f64().unwrap_or(0.0),
        v["push"][1].as_f64().unwrap_or(0.0),
    );
    let truth: Vec<(f64, f64)> = sim
        .truth
        .try_iter()
        .filter(|(t, _)| *t >= t_sent && *t <= t1)
        .filter_map(|(t, j)| {
            let j = serde_json::from_str::<serde_json::Value>(&j).ok()?;
            Some((t, j["force_true_n"].as_f64()?))
        })
        .collect();
    let push: Vec<f64> = truth
        .iter()
        .filter(|(t, _)| *t >= t0)
        .map(|(_, f)| *f)
        .collect();
    assert!(
        push.len() >= 10,
        "{} truth samples in the push\n{ctx}",
        push.len()
    );
    let peak = truth.iter().map(|(_, f)| *f).fold(0.0, f64::max);
    let true_mean = push.iter().sum::<f64>() / push.len() as f64;
    let touching = push.iter().filter(|f| **f > 0.5).count() as f64 / push.len() as f64;
    eprintln!(
        "push: estimate {est_mean:.1} N, true force mean {true_mean:.1} N, touching {:.0} % of \
         the push, peak {peak:.1} N",
        touching * 100.0
    );
    for l in log.lines().filter(|l| l.contains("contact: ")) {
        eprintln!("push: {l}");
    }
    // On this plant (identified friction with stiction, waves, 20 % mismatch), uncalibrated
    // and sensorless at 25 Hz, the impedance law (its force target fed forward, no force
    // feedback) does not regulate the true force to 10 N: over 7 runs the true mean was
    // 9-14 N, touching 73-100 % of the push (the wall is fixed in the world, the vehicle
    // rolls), peaks 25-30 N, the contact taken 83-86 mm out every time. (Before the approach
    // waited where it was once the push showed, about 1 run in 7 took contact 50-65 mm short
    // of the wall, and the law, having no force loop to search with, then touched the wall for
    // 0-10 % of the push.) The bounds say "reached the wall, did not crush it".
    assert!(
        peak > 2.0 && peak < 80.0,
        "true force peak {peak:.1} N during the contact task\n{ctx}"
    );
    // the slide: at least 15 mm along the wall, still pushing
    let (a, b) = (vec3(&v, "slide_from"), vec3(&v, "slide_to"));
    assert!(b[1] - a[1] > 0.015, "slid {:.3} m\n{ctx}", b[1] - a[1]);
    assert_eq!(v["slide_state"], 3, "ACTIVE while sliding\n{ctx}");
    assert_eq!(final_result(&v, "hold"), ACCEPTED, "{ctx}");
    assert_eq!(final_result(&v, "retract"), ACCEPTED, "{ctx}");
    assert!(
        v["retract_error_rad"].as_f64().is_some_and(|e| e < 0.06),
        "{ctx}"
    );
    assert_eq!(final_result(&v, "disable"), ACCEPTED, "{ctx}");
    assert_eq!(v["standby_at_end"], true, "{ctx}");
    let _ = std::fs::remove_dir_all(&sim.dir);
}

// ---------------------------------------------------------------------------------------------
// The failsafes through the real binary: sitl/tests/py/failsafe_gcs.py provokes and watches
// them as a ground station; the tests judge what it saw.

const STANDBY: i64 = 1;
const HOLD: i64 = 2;
const ACTIVE: i64 = 3;
const FAULT: i64 = 4;
const BUS_TIMEOUT: u64 = 1;
const FORCE_LIMIT: u64 = 16;

/// `failsafe_gcs.py HUB DIALECT what` on the sim's hub, at most `limit`: its JSON answer.
fn failsafe_gcs(sim: &Sim, what: &str, limit: Duration, seen: &[String]) -> serde_json::Value {
    let (py, dialect) = (python(), dialect(sim));
    let mut gcs = Command::new(py)
        .arg(root().join("sitl/tests/py/failsafe_gcs.py"))
        .arg(format!("127.0.0.1:{}", sim.udp))
        .arg(&dialect)
        .arg(what)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run the ground station");
    let (out, err) = (gcs.stdout.take(), gcs.stderr.take());
    let read = |p: Option<Box<dyn std::io::Read + Send>>| {
        std::thread::spawn(move || {
            let mut s = String::new();
            if let Some(mut p) = p {
                let _ = p.read_to_string(&mut s);
            }
            s
        })
    };
    let (out, err) = (
        read(out.map(|o| Box::new(o) as Box<dyn std::io::Read + Send>)),
        read(err.map(|e| Box::new(e) as Box<dyn std::io::Read + Send>)),
    );
    let mut gcs = Kill(gcs);
    let end = Instant::now() + limit;
    while gcs.0.try_wait().unwrap().is_none() {
        assert!(
            Instant::now() < end,
            "the ground station ({what}) did not finish within {limit:?}\n{}",
            seen.join("\n")
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let (out, err) = (out.join().unwrap(), err.join().unwrap());
    serde_json::from_str(out.trim()).unwrap_or_else(|e| {
        panic!(
            "the ground station's answer ({e}): {out}\n{err}\n{}",
            seen.join("\n")
        )
    })
}

/// Component `comp`'s MANIPULATOR_STATUS as the ground station saw them: (wall-clock time,
/// state, fault_flags, tool position in the base frame).
fn statuses(v: &serde_json::Value, comp: u8) -> Vec<(f64, i64, u64, [f64; 3])> {
    v["statuses"][comp.to_string()]
        .as_array()
        .unwrap_or_else(|| panic!("no statuses of {comp} in {v}"))
        .iter()
        .map(|s| {
            let f = |i: usize| s[i].as_f64().unwrap_or(f64::NAN);
            (
                f(0),
                s[1].as_i64().unwrap_or(-1),
                s[2].as_u64().unwrap_or(0),
                [f(3), f(4), f(5)],
            )
        })
        .collect()
}

/// Component `comp`'s STATUSTEXTs (a long one's chunks joined back), with the time each came.
fn texts(v: &serde_json::Value, comp: u8) -> Vec<(f64, String)> {
    v["texts"][comp.to_string()]
        .as_array()
        .unwrap_or_else(|| panic!("no texts of {comp} in {v}"))
        .iter()
        .map(|t| {
            (
                t[0].as_f64().unwrap_or(0.0),
                t[1].as_str().unwrap_or("").to_owned(),
            )
        })
        .collect()
}

/// The index of the first text containing `what` at or after `from`.
fn text_at(texts: &[(f64, String)], what: &str, from: usize, ctx: &str) -> usize {
    texts
        .iter()
        .skip(from)
        .position(|(_, t)| t.contains(what))
        .map(|k| k + from)
        .unwrap_or_else(|| panic!("no STATUSTEXT {what:?} (from #{from})\n{ctx}"))
}

#[test]
fn an_unplugged_arm_faults_with_bus_timeout_and_holds_once_the_bus_is_back() {
    let _rt = crate::realtime::lock();
    // the default scenario with the arm's serial line unplugged from t = 25 s to 29 s on the
    // simulator's clock: mavarm is up and holding by then on a loaded machine
    let scn = std::env::temp_dir().join(format!("mavarm-unplug-{}.toml", std::process::id()));
    let text = std::fs::read_to_string(root().join("sitl/scenarios/contact.toml")).unwrap();
    std::fs::write(
        &scn,
        format!("{text}\n[[faults.event]]\nkind = \"unplug\"\nstart_s = 25.0\nend_s = 29.0\n"),
    )
    .unwrap();
    let sim = sim_with("unplug-e2e", Some(&scn));
    let (run, rx) = start_run(&sim.cfg, &["--hold-on-start"]);
    let mut run = Kill(run);
    let mut seen = Vec::new();
    wait_for(&rx, "law: ", Duration::from_secs(60), &mut seen);
    let v = failsafe_gcs(&sim, "bus", Duration::from_secs(150), &seen);
    let code = terminate(&mut run.0, &rx, &mut seen);
    let ctx = format!("{v:#}\n{}", seen.join("\n"));
    assert_eq!(code, 0, "{ctx}");
    assert_eq!(v["hold"], true, "never held before the unplug\n{ctx}");
    assert_eq!(v["fault"], true, "no FAULT\n{ctx}");
    assert_eq!(v["back"], true, "not back in HOLD after the replug\n{ctx}");
    // HOLD, then FAULT with BUS_TIMEOUT for the unplug (about 4 s), then HOLD with it cleared
    let st = statuses(&v, 25);
    let first_hold = st.iter().position(|s| s.1 == HOLD).expect("held");
    let faults: Vec<_> = st
        .iter()
        .enumerate()
        .filter(|(k, s)| *k > first_hold && s.1 == FAULT && s.2 & BUS_TIMEOUT != 0)
        .map(|(k, s)| (k, s.0))
        .collect();
    let (k0, t0) = *faults.first().expect("FAULT with BUS_TIMEOUT");
    let (k1, t1) = *faults.last().expect("FAULT with BUS_TIMEOUT");
    eprintln!(
        "unplug: FAULT (BUS_TIMEOUT) for {:.1} s of the 4 s unplug",
        t1 - t0
    );
    assert!(t1 - t0 > 2.0, "the fault lasted {:.1} s\n{ctx}", t1 - t0);
    let back = st
        .iter()
        .skip(k1 + 1)
        .find(|s| s.1 == HOLD)
        .unwrap_or_else(|| panic!("no HOLD after the fault\n{ctx}"));
    assert_eq!(
        back.2 & BUS_TIMEOUT,
        0,
        "BUS_TIMEOUT still set in HOLD\n{ctx}"
    );
    assert!(st[k0..k1].iter().all(|s| s.1 == FAULT), "{ctx}");
    let tx = texts(&v, 25);
    let a = text_at(&tx, "arm HOLD -> FAULT", 0, &ctx);
    text_at(&tx, "fault BUS_TIMEOUT", a, &ctx);
    text_at(&tx, "arm FAULT -> HOLD", a, &ctx);
    let log = seen.join("\n");
    assert!(log.contains("the arm's serial link is lost"), "{ctx}");
    let _ = std::fs::remove_dir_all(&sim.dir);
    let _ = std::fs::remove_file(&scn);
}

#[test]
fn teleoperation_holds_when_the_pilot_goes_silent() {
    let _rt = crate::realtime::lock();
    let sim = sim("teleop-e2e");
    let (run, rx) = start_run(&sim.cfg, &[]);
    let mut run = Kill(run);
    let mut seen = Vec::new();
    wait_for(&rx, "law: ", Duration::from_secs(60), &mut seen);
    let v = failsafe_gcs(&sim, "teleop", Duration::from_secs(120), &seen);
    let code = terminate(&mut run.0, &rx, &mut seen);
    let ctx = format!("{v:#}\n{}", seen.join("\n"));
    assert_eq!(code, 0, "{ctx}");
    assert_eq!(v["standby"], true, "{ctx}");
    assert_eq!(
        v["timeout_s"].as_f64(),
        Some(2.0),
        "TELEOP_TIMEOUT_S set\n{ctx}"
    );
    assert_eq!(final_result(&v, "enable"), ACCEPTED, "{ctx}");
    assert_eq!(final_result(&v, "teleop"), ACCEPTED, "{ctx}");
    // ACTIVE all the while the pilot's input comes (past the first half second)
    let st = statuses(&v, 25);
    let (t_in, t_end) = (
        v["input"][0].as_f64().unwrap_or(0.0),
        v["input"][1].as_f64().unwrap_or(0.0),
    );
    let during: Vec<_> = st
        .iter()
        .filter(|s| s.0 > t_in + 0.5 && s.0 < t_end)
        .collect();
    assert!(
        during.len() >= 10,
        "{} statuses in the input\n{ctx}",
        during.len()
    );
    assert!(during.iter().all(|s| s.1 == ACTIVE), "{ctx}");
    // the input moved the tool (0.015 m/s for 3 s, less the dead band)
    let (a, b) = (vec3(&v, "tool_before"), vec3(&v, "tool_after"));
    let moved = (0..3).map(|i| (b[i] - a[i]).powi(2)).sum::<f64>().sqrt();
    assert!(moved > 0.005, "the tool moved {moved:.4} m\n{ctx}");
    // silence: HOLD after TELEOP_TIMEOUT_S (2 s, not the default 1 s), within a margin for a
    // loaded machine and the 10 Hz status
    let silence = v["silence"].as_f64().unwrap_or(0.0);
    assert_eq!(v["held"], true, "no HOLD after the silence\n{ctx}");
    let held = st
        .iter()
        .find(|s| s.0 > silence && s.1 == HOLD)
        .unwrap_or_else(|| panic!("no HOLD status\n{ctx}"));
    let after = held.0 - silence;
    eprintln!("teleop: HOLD {after:.2} s after the silence (TELEOP_TIMEOUT_S 2 s)");
    assert!(
        (1.8..5.0).contains(&after),
        "HOLD {after:.2} s after the silence\n{ctx}"
    );
    assert!(
        st.iter()
            .filter(|s| s.0 > silence && s.0 < held.0)
            .all(|s| s.1 == ACTIVE),
        "{ctx}"
    );
    let tx = texts(&v, 25);
    let k = text_at(&tx, "teleoperation stopped, holding", 0, &ctx);
    assert!(tx[k].0 > silence, "{ctx}");
    text_at(&tx, "arm ACTIVE -> HOLD", k, &ctx);
    let _ = std::fs::remove_dir_all(&sim.dir);
}

#[test]
fn a_contact_force_above_force_max_n_fails_the_task_and_backs_off() {
    let _rt = crate::realtime::lock();
    let sim = sim("force-e2e");
    let (run, rx) = start_run(&sim.cfg, &[]);
    let mut run = Kill(run);
    let mut seen = Vec::new();
    wait_for(&rx, "law: ", Duration::from_secs(60), &mut seen);
    let v = failsafe_gcs(&sim, "force", Duration::from_secs(150), &seen);
    let code = terminate(&mut run.0, &rx, &mut seen);
    let ctx = format!("{v:#}\n{}", seen.join("\n"));
    assert_eq!(code, 0, "{ctx}");
    assert_eq!(final_result(&v, "enable"), ACCEPTED, "{ctx}");
    assert_eq!(final_result(&v, "select"), ACCEPTED, "{ctx}");
    assert_eq!(final_result(&v, "tare"), ACCEPTED, "{ctx}");
    // the push began (the wall reached), the limit went down to 2 N under it, and the task
    // failed with the reason
    let contact = acks(&v, "contact");
    assert_eq!(contact.first(), Some(&(IN_PROGRESS, 0)), "{ctx}");
    assert!(
        contact.iter().any(|a| a.1 >= 50),
        "the push never began\n{ctx}"
    );
    assert_eq!(contact.last().map(|a| a.0), Some(FAILED), "{ctx}");
    let limit_set = v["limit_set"]
        .as_f64()
        .unwrap_or_else(|| panic!("FORCE_MAX_N never lowered\n{ctx}"));
    assert_eq!(v["limit_raised"].as_f64(), Some(120.0), "{ctx}");
    assert_eq!(v["force_max_n"].as_f64(), Some(2.0), "{ctx}");
    let tx = texts(&v, 25);
    // the pilot was told where the tool touched, before the push began
    let touched = text_at(&tx, "contact: touched after", 0, &ctx);
    assert!(tx[touched].1.contains("pushing 10.0 N"), "{ctx}");
    let k = text_at(&tx, "above the limit", touched, &ctx);
    assert!(tx[k].0 >= limit_set, "{ctx}");
    assert!(tx[k].1.contains("backing off"), "{ctx}");
    // the FORCE_LIMIT fault: its STATUSTEXT; the bit in MANIPULATOR_STATUS (20 Hz) while it
    // lasts, which a status may miss (it clears once the force is under 80 % of the limit)
    let said = text_at(&tx, "fault FORCE_LIMIT", 0, &ctx);
    assert!(tx[said].0 >= limit_set, "{ctx}");
    let st = statuses(&v, 25);
    let bit = st.iter().any(|s| s.2 & FORCE_LIMIT != 0);
    eprintln!("force limit: the bit seen in MANIPULATOR_STATUS: {bit}");
    // the back-off: away from the wall (base -x), then HOLD, never FAULT
    assert_eq!(v["held"], true, "no HOLD after the back-off\n{ctx}");
    let at_wall = st
        .iter()
        .rev()
        .find(|s| s.0 <= limit_set)
        .unwrap_or_else(|| panic!("no status before the limit\n{ctx}"))
        .3;
    let end = vec3(&v, "tool_end");
    eprintln!(
        "force limit: backed off {:.3} m along base -x",
        at_wall[0] - end[0]
    );
    assert!(
        at_wall[0] - end[0] > 0.005,
        "backed off {:.4} m\n{ctx}",
        at_wall[0] - end[0]
    );
    assert!(st.iter().all(|s| s.1 != FAULT), "{ctx}");
    assert_eq!(st.last().map(|s| s.1), Some(HOLD), "{ctx}");
    // what the simulator says: the tool really reached the wall, and was off it once held
    let held_at = v["held_at"].as_f64().unwrap_or(0.0);
    let sent = v["contact_sent"].as_f64().unwrap_or(0.0);
    let truth: Vec<(f64, f64)> = sim
        .truth
        .try_iter()
        .filter_map(|(t, j)| {
            Some((
                t,
                serde_json::from_str::<serde_json::Value>(&j).ok()?["force_true_n"].as_f64()?,
            ))
        })
        .collect();
    let peak = truth
        .iter()
        .filter(|(t, _)| *t >= sent && *t <= held_at)
        .map(|(_, f)| *f)
        .fold(0.0, f64::max);
    eprintln!("force limit: true force peak {peak:.1} N in the task");
    for l in seen.iter().filter(|l| l.contains("contact: ")) {
        eprintln!("force limit: {l}");
    }
    assert!(peak > 1.0, "the tool never touched the wall\n{ctx}");
    // the approach found the wall without pressing far past it: sensorless at 25 Hz, the
    // reference on a leash and waiting where it is once the estimate shows the push, the tare
    // kept from the first sign of the wall. Peaks (truth at 10 Hz) over 14 runs: 4.8-12.8 N,
    // the contact taken 152-161 mm out. With the reference sent back to the tool and the tare
    // tracking between bounces, the tool bounced on the wall as the vehicle rolled, for up
    // to 17 s: 4-31 N over 17 runs, contact 117-161 mm out; 73-79 N when the tare tracked a
    // force that built on a stuck joint as the reference ran on.
    assert!(peak < 20.0, "true force peak {peak:.1} N\n{ctx}");
    let after: Vec<f64> = truth
        .iter()
        .filter(|(t, _)| *t >= held_at + 0.5)
        .map(|(_, f)| *f)
        .collect();
    assert!(!after.is_empty(), "{ctx}");
    assert!(
        after.iter().all(|f| *f < 1.0),
        "true force after the back-off {after:?}\n{ctx}"
    );
    let _ = std::fs::remove_dir_all(&sim.dir);
}

#[test]
fn two_arms_on_one_vehicle_answer_as_their_own_components() {
    let _rt = crate::realtime::lock();
    // arm 25 on the first simulator's bus, arm 26 on the second's; both on the first one's
    // hub (one vehicle, one MAVLink network), each with its own parameter file
    let a = sim("two-25");
    let b = sim("two-26");
    let cfg26 = b.dir.join("mavarm-26.toml");
    write_config(&cfg26, &b.link, &b.dir, a.tcp, 26);
    let (run25, rx25) = start_run(&a.cfg, &[]);
    let mut run25 = Kill(run25);
    let (run26, rx26) = start_run(&cfg26, &[]);
    let mut run26 = Kill(run26);
    let (mut seen25, mut seen26) = (Vec::new(), Vec::new());
    wait_for(&rx25, "law: ", Duration::from_secs(60), &mut seen25);
    wait_for(&rx26, "law: ", Duration::from_secs(60), &mut seen26);
    assert!(
        seen26.iter().any(|l| l.contains("component 1/26")),
        "{seen26:?}"
    );
    let v = failsafe_gcs(&a, "two", Duration::from_secs(120), &seen25);
    let code25 = terminate(&mut run25.0, &rx25, &mut seen25);
    let code26 = terminate(&mut run26.0, &rx26, &mut seen26);
    let ctx = format!(
        "{v:#}\n== 25\n{}\n== 26\n{}",
        seen25.join("\n"),
        seen26.join("\n")
    );
    assert_eq!((code25, code26), (0, 0), "{ctx}");
    assert_eq!(v["both"], true, "both heartbeats\n{ctx}");
    assert_eq!(v["standby"], serde_json::json!([true, true]), "{ctx}");
    // IMP_K set on 26 only
    assert_eq!(
        v["imp_k_before"],
        // the default, 0: the law's own gains
        serde_json::json!([0.0, 0.0]),
        "{ctx}"
    );
    assert_eq!(v["imp_k_set"].as_f64(), Some(555.0), "{ctx}");
    assert_eq!(v["imp_k_after"], serde_json::json!([0.0, 555.0]), "{ctx}");
    let file = |s: &Sim| std::fs::read_to_string(s.dir.join("params.json")).unwrap_or_default();
    assert!(
        file(&b).contains("555"),
        "26's parameter file: {}",
        file(&b)
    );
    assert!(
        !file(&a).contains("555"),
        "25's parameter file: {}",
        file(&a)
    );
    // ARM to 26 enables 26 only
    assert_eq!(final_result(&v, "arm26"), ACCEPTED, "{ctx}");
    assert_eq!(v["hold26"], true, "{ctx}");
    let t = v["after_arm"].as_f64().unwrap_or(0.0);
    let (st25, st26) = (statuses(&v, 25), statuses(&v, 26));
    let late25: Vec<_> = st25.iter().filter(|s| s.0 > t).collect();
    let late26: Vec<_> = st26.iter().filter(|s| s.0 > t).collect();
    assert!(!late25.is_empty() && !late26.is_empty(), "{ctx}");
    assert!(
        late25.iter().all(|s| s.1 == STANDBY),
        "25 left standby\n{ctx}"
    );
    assert!(late26.iter().all(|s| s.1 == HOLD), "26 not holding\n{ctx}");
    assert!(
        texts(&v, 26)
            .iter()
            .any(|(_, t)| t.contains("arm STANDBY -> HOLD")),
        "{ctx}"
    );
    assert!(
        !texts(&v, 25).iter().any(|(_, t)| t.contains("-> HOLD")),
        "{ctx}"
    );
    for s in [&a, &b] {
        let _ = std::fs::remove_dir_all(&s.dir);
    }
}

/// `mavarm calibrate` on the simulated Bravo 7 over its Ethernet port (calm water, the wall
/// out of reach): without --go it plans and moves nothing; with it the sweep runs through the
/// cycle and writes a calibration whose friction is nearer the seed's arm than the arm file's,
/// and which `check-config` takes; stopped by SIGTERM mid-sweep, or too short to identify any
/// joint, it leaves the arm in its safe mode and writes nothing.
#[test]
fn mavarm_calibrate_identifies_the_simulated_arm_and_a_stopped_sweep_writes_nothing() {
    use mavarm_sitl::scenario::{Scenario, SimSetup};
    let _rt = crate::realtime::lock();
    let root = root();
    let contact = std::fs::read_to_string(root.join("sitl/scenarios/contact.toml")).unwrap();
    let calm: String = contact
        .lines()
        .map(|l| {
            if l.starts_with("significant_height_m") || l.starts_with("drift_amplitude_m") {
                format!("{} = 0.0", l.split('=').next().unwrap_or_default().trim())
            } else if l.starts_with("position_m = [0.70") {
                "position_m = [5.0, 0.0, 0.3]".to_owned()
            } else {
                l.to_owned()
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    assert_ne!(calm, contact.trim_end(), "the scenario was edited");
    let dir =
        std::env::temp_dir().join(format!("mavarm-calibrate-scenario-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let scn_path = dir.join("calm.toml");
    std::fs::write(&scn_path, &calm).unwrap();
    let sim = sim_with("calibrate", Some(&scn_path));
    // config/sitl-udp.toml on this sim's Ethernet port
    let udp_config = |sim: &Sim| {
        let text = std::fs::read_to_string(root.join("config/sitl-udp.toml"))
            .unwrap()
            .replace(
                "\"arms/bravo7.toml\"",
                &format!(
                    "{:?}",
                    root.join("config/arms/bravo7.toml").display().to_string()
                ),
            )
            .replace("127.0.0.1:6789", &format!("127.0.0.1:{}", sim.bpl))
            .replace(
                "log_dir = \"logs\"",
                &format!("log_dir = {:?}", sim.dir.join("logs").display().to_string()),
            );
        let cfg = sim.dir.join("udp.toml");
        std::fs::write(&cfg, text).unwrap();
        cfg
    };
    let cfg = udp_config(&sim);
    let out = sim.dir.join("calibration.toml");
    let calibrate_with = |cfg: &Path, out: &Path, extra: &[&str]| {
        let mut c = Command::new(mavarm_bin());
        c.arg("calibrate")
            .arg("--config")
            .arg(cfg)
            .arg("--out")
            .arg(out)
            .args(extra)
            .env("RUST_LOG", "info")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        c
    };
    let calibrate = |extra: &[&str]| calibrate_with(&cfg, &out, extra);

    // the plan only
    let plan = calibrate(&[]).output().unwrap();
    let text = String::from_utf8_lossy(&plan.stdout);
    assert!(
        plan.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&plan.stderr)
    );
    assert!(text.contains("nothing moved"), "{text}");
    assert_eq!(text.matches('±').count(), 6, "a stroke per joint: {text}");
    assert!(!out.exists(), "a plan writes nothing");

    // stopped mid-sweep
    let mut child = calibrate(&["--go", "--seconds", "30"]).spawn().unwrap();
    let rx = lines(&mut child);
    let mut seen = Vec::new();
    let code = enabled_for_2_s_then_terminated(&mut child, &rx, &mut seen);
    let log = seen.join("\n");
    assert_eq!(code, 1, "{log}");
    assert!(
        log.contains("stopped by a signal") && log.contains("nothing written"),
        "{log}"
    );
    assert!(!out.exists(), "a stopped sweep writes nothing");

    // too short a sweep to identify any joint
    let short = calibrate(&["--go", "--seconds", "2"]).output().unwrap();
    let err = String::from_utf8_lossy(&short.stderr);
    assert_eq!(short.status.code(), Some(1), "{err}");
    assert!(err.contains("no joint was identified"), "{err}");
    assert!(!out.exists(), "an empty calibration is not written");

    // the whole sweep
    let run = calibrate(&["--go", "--seconds", "30"]).output().unwrap();
    let text = String::from_utf8_lossy(&run.stdout);
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{text}{err}");
    assert!(text.contains("6 joints identified"), "{text}{err}");
    let cal = mavarm::config::CalibrationFile::load(&out).unwrap();
    assert_eq!(cal.arm, "bravo7");

    // against what the simulator drew for this seed (as the offline calibration test does)
    let scn = Scenario::load(&scn_path).unwrap();
    let arm = mavarm::config::ArmFile::load(&root.join("config/arms/bravo7.toml")).unwrap();
    let setup = SimSetup::from_arm(&arm, scn.water_density_kg_m3).unwrap();
    let (truth, true_acts) = scn
        .mismatch
        .apply(&setup.nominal, &setup.actuators, scn.seed);
    let (mut err_nominal, mut err_fit) = (0.0, 0.0);
    for e in &cal.joint {
        let k = setup
            .nominal
            .joints
            .iter()
            .position(|j| j.name == e.name)
            .unwrap_or_else(|| panic!("joint {} not in the arm", e.name));
        let (j, t) = (&setup.nominal.joints[k], &truth.joints[k]);
        let kt = true_acts[k].torque_per_amp_nm_per_a / setup.actuators[k].torque_per_amp_nm_per_a;
        let kf = e.torque_constant_scale;
        err_nominal += (j.friction_coulomb - t.friction_coulomb / kt).abs()
            + 0.1 * (j.friction_viscous - t.friction_viscous / kt).abs();
        err_fit += (e.friction_coulomb_nm / kf - t.friction_coulomb / kt).abs()
            + 0.1 * (e.friction_viscous_nm_s_per_rad / kf - t.friction_viscous / kt).abs();
    }
    println!(
        "friction error against the seed's arm: arm file {err_nominal:.2}, calibrated {err_fit:.2}"
    );
    assert!(
        err_fit < 0.5 * err_nominal,
        "the live calibration's friction is nearer the seed's arm than the arm file's: \
         {err_fit} vs {err_nominal}\n{text}"
    );

    // the config takes it
    let with = std::fs::read_to_string(&cfg).unwrap().replacen(
        "[water]",
        &format!("calibration = {:?}\n\n[water]", out.display().to_string()),
        1,
    );
    let cfg2 = sim.dir.join("calibrated.toml");
    std::fs::write(&cfg2, with).unwrap();
    let check = Command::new(mavarm_bin())
        .args(["check-config", "--config"])
        .arg(&cfg2)
        .output()
        .unwrap();
    assert!(
        check.status.success(),
        "{}",
        String::from_utf8_lossy(&check.stderr)
    );
    // and a second run does not replace it without --force
    let again = calibrate(&["--go", "--seconds", "30"]).output().unwrap();
    assert_eq!(again.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&again.stderr).contains("--force"));
    let _ = std::fs::remove_dir_all(&sim.dir);
    drop(sim);

    // the contact scenario as it is: the wall is within the elbow's stroke, and the contact
    // guard (here the wrist sensor's) stops the sweep before it presses hard
    let wall = sim_with("calibrate-wall", None);
    let cfg = udp_config(&wall);
    let out = wall.dir.join("calibration.toml");
    let hit = calibrate_with(&cfg, &out, &["--go", "--seconds", "40"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&hit.stderr);
    assert_eq!(hit.status.code(), Some(1), "{err}");
    assert!(
        err.contains("unexpected contact") && err.contains("wrist sensor"),
        "{err}"
    );
    assert!(!out.exists(), "a sweep stopped by a contact writes nothing");
    let peak = wall
        .truth
        .try_iter()
        .filter_map(|(_, j)| {
            serde_json::from_str::<serde_json::Value>(&j).ok()?["force_true_n"].as_f64()
        })
        .fold(0.0, f64::max);
    assert!(
        peak < 35.0,
        "the guard stops the sweep before it presses: {peak} N on the wall\n{err}"
    );
    let _ = std::fs::remove_dir_all(&wall.dir);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_second_mavarm_run_on_the_same_arm_refuses_to_start() {
    let _rt = crate::realtime::lock();
    let sim = sim("run-twice");
    let (mut first, rx) = start_run(&sim.cfg, &[]);
    let mut seen = Vec::new();
    wait_for(&rx, "arm: 7 devices", Duration::from_secs(30), &mut seen);
    let (mut second, rx2) = start_run(&sim.cfg, &[]);
    let end = Instant::now() + Duration::from_secs(15);
    let code = loop {
        if let Some(s) = second.try_wait().unwrap() {
            break s.code();
        }
        if Instant::now() > end {
            let _ = second.kill();
            panic!("the second mavarm run did not exit within 15 s");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut log2 = Vec::new();
    while let Ok(l) = rx2.recv_timeout(Duration::from_millis(300)) {
        log2.push(l);
    }
    let log2 = log2.join("\n");
    assert_eq!(code, Some(1), "{log2}");
    assert!(
        log2.contains("is in use by process") && log2.contains(&first.id().to_string()),
        "{log2}"
    );
    // the first one runs on, and stops as usual
    assert_eq!(
        terminate(&mut first, &rx, &mut seen),
        0,
        "{}",
        seen.join("\n")
    );
    let _ = std::fs::remove_dir_all(&sim.dir);
}
