//! `mavarm-sitl demo` end to end: the simulator and the controller in one process, through the
//! arm's serial protocol on a pty and MAVLink through the hub; the report it writes.

use std::process::Command;
use std::time::Duration;

fn run_demo(args: &[&str], dir: &std::path::Path) -> (String, serde_json::Value) {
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
        serde_json::from_str(&json).expect("report.json is JSON"),
    )
}

#[test]
fn demo_runs_the_contact_scenario_through_the_real_protocols() {
    let dir = std::env::temp_dir().join(format!("mavarm-demo-{}", std::process::id()));
    let (stdout, rep) = run_demo(&["--seconds", "6"], &dir);
    // it says what controller ran, and that it reached the arm over the pty
    assert!(stdout.contains("built-in placeholder"), "{stdout}");
    assert!(
        stdout.contains("controller: 7 devices"),
        "identify over BPL: {stdout}"
    );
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
    assert_eq!(rep["arm"], "bravo7");
    assert!(rep["controller"].as_str().unwrap().contains("placeholder"));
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
    let _ = std::fs::remove_dir_all(&dir);
}
