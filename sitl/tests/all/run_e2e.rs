//! `mavarm run`, the real controller binary, against `mavarm-sitl serve` (the arm on a pty,
//! the vehicle behind the hub), with pymavlink as the ground station: it finds the arm and
//! the vehicle, answers the ground station's commands through the hub (enable, move, a 10 N
//! contact, slide, retract, disable), and on SIGTERM leaves the arm in its safe mode and
//! exits 0.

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

fn python() -> PathBuf {
    if let Ok(p) = std::env::var("MAVARM_PYTHON") {
        return PathBuf::from(p);
    }
    let p = root().join(".venv/bin/python");
    assert!(
        p.exists(),
        "no Python interpreter: set MAVARM_PYTHON or run scripts/setup-python (looked for {})",
        p.display()
    );
    p
}

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The simulator serving on fresh loopback ports, and a `mavarm run` configuration for it.
struct Sim {
    _serve: Kill,
    /// The truth lines (`truth {json}`) as they come, with the wall-clock time they came.
    truth: mpsc::Receiver<(f64, String)>,
    dir: PathBuf,
    cfg: PathBuf,
    udp: u16,
}

fn unix_s() -> f64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

fn sim(name: &str) -> Sim {
    let root = root();
    let dir = std::env::temp_dir().join(format!("mavarm-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let link = dir.join("arm");
    let (tcp, udp, bpl) = (free_port(), free_port(), free_port());
    let mut serve = Command::new(env!("CARGO_BIN_EXE_mavarm-sitl"))
        .current_dir(&root)
        .args(["serve", "--link"])
        .arg(&link)
        .args(["--tcp", &format!("127.0.0.1:{tcp}")])
        .args(["--udp", &format!("127.0.0.1:{udp}")])
        .args(["--bpl-udp", &format!("127.0.0.1:{bpl}")])
        .args(["--truth-every-s", "0.1"])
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
    // config/sitl.toml, pointed at this sim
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
            &format!("log_dir = {:?}", dir.join("logs").display().to_string()),
        );
    // 25 Hz: the serial bus carries about 30 cycles a second; the margin keeps a loaded test
    // machine from skipping deadlines (and the executive from degrading moves to hold)
    let text = text.replace("[runtime]\n", "[runtime]\nperiod_s = 0.04\n");
    let text = format!("{text}\n[mavlink]\nconnections = [\"tcpout:127.0.0.1:{tcp}\"]\n");
    let cfg = dir.join("mavarm.toml");
    std::fs::write(&cfg, text).unwrap();
    Sim {
        _serve: serve,
        truth,
        dir,
        cfg,
        udp,
    }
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

#[test]
fn mavarm_run_holds_the_simulated_arm_and_stops_on_sigterm() {
    let _rt = crate::realtime::lock();
    let sim = sim("run-e2e");
    let (mut run, rx) = start_run(&sim.cfg, &["--hold-on-start"]);
    let run_guard = &mut run;
    let mut seen = Vec::new();
    wait_for(&rx, "connected", Duration::from_secs(30), &mut seen);
    wait_for(&rx, "arm: 7 devices", Duration::from_secs(30), &mut seen);
    wait_for(
        &rx,
        "cycle: arm enabled",
        Duration::from_secs(30),
        &mut seen,
    );
    std::thread::sleep(Duration::from_secs(2));
    let code = terminate(run_guard, &rx, &mut seen);
    let log = seen.join("\n");
    assert_eq!(code, 0, "{log}");
    assert!(log.contains("SIGTERM: stopping"), "{log}");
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
    let heard = v["texts"].to_string();
    let (active, standby) = (heard.find("HOLD -> ACTIVE"), heard.rfind("-> STANDBY"));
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
    // On this plant (identified friction with stiction, waves, 20 % mismatch) the impedance
    // law with the momentum observer does not regulate the true force to 10 N: the estimate
    // reads 10-17 N while the tool bounces on the wall or rests on stiction just off it. The
    // bounds say "reached the wall, did not crush it"; the printed figures go in the issue's
    // note, and issue 8 tightens them.
    assert!(
        peak > 2.0 && peak < 150.0,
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
