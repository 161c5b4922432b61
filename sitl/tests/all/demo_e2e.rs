//! `mavarm-sitl demo` end to end: the simulator and the controller in one process, through the
//! arm's serial protocol on a pty and MAVLink through the hub; the report it writes.

use std::process::Command;
use std::time::Duration;

/// Run `mavarm-sitl demo ARGS --report DIR`: stdout, stderr and the report.
fn run_demo(args: &[&str], dir: &std::path::Path) -> (String, String, serde_json::Value) {
    let _rt = crate::realtime::lock();
    let mut child = Command::new(env!("CARGO_BIN_EXE_mavarm-sitl"))
        .arg("demo")
        .args(args)
        .arg("--report")
        .arg(dir)
        .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("start mavarm-sitl");
    // bounded: the run is a few simulated seconds in real time
    let deadline = std::time::Instant::now() + Duration::from_secs(120);
    loop {
        if child.try_wait().expect("wait").is_some() {
            break;
        }
        if std::time::Instant::now() > deadline {
            let _ = child.kill();
            panic!("demo did not finish in 120 s");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let out = child.wait_with_output().expect("output");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(
        out.status.success(),
        "demo failed\nstdout:\n{stdout}\nstderr:\n{stderr}"
    );
    let json = std::fs::read_to_string(dir.join("report.json")).expect("report.json written");
    (
        stdout,
        stderr,
        serde_json::from_str(&json).expect("report.json is JSON"),
    )
}

#[test]
fn demo_runs_the_contact_scenario_through_the_real_protocols() {
    let dir = std::env::temp_dir().join(format!("mavarm-demo-{}", std::process::id()));
    let (stdout, stderr, rep) = run_demo(&["--seconds", "6"], &dir);
    // it says what controller ran (the default: smc), that mavarm's runtime reached the Bravo
    // over UDP (BPL datagrams, its Ethernet port: the default for this arm), and that the
    // scenario was commanded over MAVLink: the law selected and the arm enabled by commands
    // (each acknowledged), the phases streamed as setpoints
    assert!(
        stdout.contains("controller: smc (force estimate asked for: "),
        "{stdout}"
    );
    assert!(
        stderr.contains("arm: 7 devices on udp://127.0.0.1:"),
        "identify over BPL in UDP: {stderr}"
    );
    assert!(
        stdout.contains("gcs: arm enabled with the smc law"),
        "{stdout}"
    );
    // enabled, the arm holds until the first setpoint makes it ACTIVE: the ground station sees
    // STANDBY -> HOLD -> ACTIVE, or STANDBY -> ACTIVE when the hold was shorter than one of
    // its status reports
    assert!(
        stdout.contains("mavarm: arm STANDBY -> ACTIVE")
            || (stdout.contains("mavarm: arm STANDBY -> HOLD")
                && stdout.contains("mavarm: arm HOLD -> ACTIVE")),
        "{stdout}"
    );
    let sent: u64 = stdout
        .lines()
        .find(|l| l.starts_with("gcs: ") && l.contains(" setpoints and "))
        .and_then(|l| l["gcs: ".len()..].split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no setpoint count in {stdout}"));
    // 50 Hz over the ~5 s after start-up
    assert!(sent > 150, "{sent} setpoints: {stdout}");
    assert!(stdout.contains(" commands sent, 0 refused"), "{stdout}");
    // the flight recorder wrote the run's MAVLink next to the report
    let tlogs = std::fs::read_dir(&dir)
        .expect("report dir")
        .filter_map(Result::ok)
        .filter(|e| e.path().extension().is_some_and(|x| x == "tlog"))
        .count();
    assert_eq!(tlogs, 1, "one .tlog in {}", dir.display());
    let attitude: u64 = stdout
        .split("cycles at")
        .nth(1)
        .and_then(|s| s.split(" ATTITUDE messages").next())
        .and_then(|s| s.rsplit(", ").next())
        .and_then(|s| s.trim().parse().ok())
        .unwrap_or_else(|| panic!("no ATTITUDE count in {stdout}"));
    assert!(
        attitude > 20,
        "the controller heard the autopilot over MAVLink: {attitude}"
    );
    assert_eq!(rep["scenario"], "contact");
    assert_eq!(rep["link"]["attitude_messages"].as_u64(), Some(attitude));
    assert_eq!(rep["arm"], "bravo7");
    // the report names the law that ran first
    let controller = rep["controller"].as_str().unwrap();
    assert!(controller.starts_with("smc"), "{controller}");
    let rate = rep["cycle_rate_hz"].as_f64().unwrap();
    assert!(rate > 10.0, "cycle rate {rate}");
    let phases = rep["phases"].as_array().unwrap();
    assert_eq!(phases[0]["phase"], "approach");
    let err = phases[0]["position_max_error_m"]
        .as_f64()
        .expect("tool target scored");
    // the hold follows the approach trajectory: not perfect, but on its way
    assert!(err < 0.3, "approach error {err} m");
    let svgs = std::fs::read_dir(&dir)
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .path()
                .extension()
                .is_some_and(|x| x == "svg")
        })
        .count();
    assert!(svgs >= 3, "plots written: {svgs}");
    // the time series behind the report: one row per logged sample, every row as wide as the
    // header, the phase named, times increasing
    let csv = std::fs::read_to_string(dir.join("samples.csv")).expect("samples.csv written");
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    assert_eq!(header[..2], ["t_s", "phase"]);
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert!(rows.len() > 300, "{} rows over 6 s at 100 Hz", rows.len());
    assert!(rows.iter().all(|r| r.len() == header.len()));
    assert_eq!(rows[0][1], "approach");
    let t: Vec<f64> = rows.iter().map(|r| r[0].parse().expect("time")).collect();
    assert!(t.windows(2).all(|w| w[1] > w[0]), "times increase");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The number in `text` right before `suffix` (e.g. "entered 5 times" with suffix " times").
fn count_before(text: &str, suffix: &str) -> u64 {
    text.split(suffix)
        .next()
        .and_then(|s| s.rsplit(' ').next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no count before {suffix:?} in {text}"))
}

#[test]
fn demo_puts_the_arm_in_its_safe_mode_on_every_fault_and_recovers() {
    let dir = std::env::temp_dir().join(format!("mavarm-demo-faults-{}", std::process::id()));
    // the faults are the serial wire's (an unplugged port among them): the pty, not UDP
    let (stdout, stderr, rep) = run_demo(
        &[
            "--scenario",
            "sitl/scenarios/faults.toml",
            "--transport",
            "serial",
        ],
        &dir,
    );
    assert_eq!(rep["scenario"], "faults");
    // Each of the four faults of faults.toml is seen and answered with the safe mode:
    // device 4 silent (stale joints), the port unplugged (the link), joint E stalled
    // (device 5's flag), joint F over-temperature (device 6's flag).
    for what in [
        "joint states are stale: arm to Hold",
        "the arm's serial link is lost: arm to Hold",
        "device 5 reports hardware flags 0x00000002: arm to Hold",
        "device 6 reports hardware flags 0x00000001: arm to Hold",
        "the arm's link is back",
    ] {
        assert!(stderr.contains(what), "{what:?} not in\n{stderr}");
    }
    let safe_line = stdout
        .lines()
        .find(|l| l.contains("faults answered with the safe mode"))
        .unwrap_or_else(|| panic!("no safe-mode line in {stdout}"));
    let entries = count_before(safe_line, " faults answered");
    let reconnects = count_before(safe_line, " reconnects");
    assert!(entries >= 4, "{safe_line}");
    assert!(reconnects >= 1, "{safe_line}");
    // every fault cleared, and control came back after the last one
    let last_hold = stderr.rfind("arm to Hold").expect("held");
    let last_resume = stderr
        .rfind("fault cleared, controlling again")
        .expect("resumed");
    assert!(last_resume > last_hold, "{stderr}");
    let cycles = count_before(
        stdout
            .lines()
            .find(|l| l.contains("cycles at"))
            .expect("cycle line"),
        " cycles at",
    );
    let held = count_before(safe_line, " cycles in it");
    assert!(
        held > 10 && held < cycles / 2,
        "{held} of {cycles} cycles held"
    );
    // report.json carries the same counts
    let link = &rep["link"];
    assert_eq!(link["faults"].as_u64(), Some(entries), "{link}");
    assert_eq!(link["reconnects"].as_u64(), Some(reconnects), "{link}");
    assert_eq!(link["safe_cycles"].as_u64(), Some(held), "{link}");
    assert!(link["stale_cycles"].as_u64().unwrap() > 0, "{link}");
    assert!(link["real_time_factor"].as_f64().unwrap() > 0.5, "{link}");
    // back in control at the end: the rest pose is held again
    let phases = rep["phases"].as_array().unwrap();
    let rest = phases.last().unwrap();
    assert_eq!(rest["phase"], "rest");
    // The phase opens 0.15-0.19 m away (pose_c was cut short by the over-temperature hold)
    // and the move back is held to the joints' speed limit, so its RMS measures the transient;
    // what matters is where the arm ends: its last second on the pose (1.6-5.4 mm on seed 4)
    let csv = std::fs::read_to_string(dir.join("samples.csv")).expect("samples.csv written");
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).expect(name);
    let (t_col, phase_col, err_col) = (col("t_s"), col("phase"), col("position_error_m"));
    let rest_rows: Vec<(f64, f64)> = lines
        .map(|l| l.split(',').collect::<Vec<_>>())
        .filter(|r| r[phase_col] == "rest")
        .map(|r| {
            (
                r[t_col].parse().expect("time"),
                r[err_col].parse().expect("error"),
            )
        })
        .collect();
    let end = rest_rows.last().expect("rest rows").0;
    let last_second: Vec<f64> = rest_rows
        .iter()
        .filter(|(t, _)| *t > end - 1.0)
        .map(|(_, e)| *e)
        .collect();
    let worst = last_second.iter().cloned().fold(0.0, f64::max);
    assert!(
        last_second.len() > 50 && worst < 0.02,
        "rest pose error {worst} m over its last second ({} samples)",
        last_second.len()
    );
    let _ = std::fs::remove_dir_all(&dir);
}
