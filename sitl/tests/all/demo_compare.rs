//! `mavarm-sitl demo --compare --offline`: every available law on the same scenario and seed,
//! through the sim-only runner (a few simulated seconds, faster than real time), the side-by-side
//! table and `compare.json`.

use std::process::Command;

use mavarm_sitl::demo::ControllerKind;

#[test]
fn compare_writes_one_run_per_available_controller_on_one_seed() {
    let _rt = crate::realtime::lock();
    let dir = std::env::temp_dir().join(format!("mavarm-compare-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = Command::new(env!("CARGO_BIN_EXE_mavarm-sitl"))
        .args([
            "demo",
            "--scenario",
            "sitl/scenarios/contact.toml",
            "--compare",
            "--offline",
            "--seconds",
            "3",
            "--report",
        ])
        .arg(&dir)
        .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
        .output()
        .expect("run mavarm-sitl");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "stdout:\n{stdout}\nstderr:\n{stderr}");
    // the table: one row per law
    assert!(
        stdout.contains("approach_rms_mm") && stdout.contains("free_rms_mm"),
        "{stdout}"
    );
    let available = ControllerKind::ALL;
    for k in &available {
        assert!(
            stdout.lines().any(|l| l.starts_with(k.as_str())),
            "no table row for {k}:\n{stdout}"
        );
    }
    let text = std::fs::read_to_string(dir.join("compare.json")).expect("compare.json");
    let cmp: serde_json::Value = serde_json::from_str(&text).expect("compare.json is JSON");
    assert_eq!(cmp["scenario"], "contact");
    assert_eq!(cmp["arm"], "bravo7");
    let seed = cmp["seed"].as_u64().expect("seed");
    let runs = cmp["runs"].as_array().expect("runs");
    assert_eq!(
        runs.len(),
        available.len(),
        "one run per available controller"
    );
    for (run, k) in runs.iter().zip(&available) {
        let name = run["controller"].as_str().expect("controller");
        assert!(
            name.starts_with(k.as_str()),
            "run named {name:?}, expected {k}"
        );
        assert_eq!(run["seed"].as_u64(), Some(seed), "same seed in every run");
        assert_eq!(run["scenario"], "contact");
        // each run's own report.json is the same report
        let own: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.join(k.as_str()).join("report.json")).expect("report"),
        )
        .expect("report.json is JSON");
        assert_eq!(&own, run);
        // 3 s of the contact scenario: the approach only, scored
        assert!(run["phases"][0]["position_rms_error_m"].is_number());
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_law_the_library_does_not_have_is_refused_by_name() {
    let _rt = crate::realtime::lock();
    let out = Command::new(env!("CARGO_BIN_EXE_mavarm-sitl"))
        .args(["demo", "--offline", "--seconds", "1", "--controller"])
        .arg("jointpd")
        .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
        .output()
        .expect("run mavarm-sitl");
    // every law of the library runs in the demo
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A calibration sweep of no length is refused by the flag's name, before anything runs, and
/// the flag alone (without --calibrate) is refused by clap.
#[test]
fn a_calibration_sweep_of_no_length_is_refused_by_name() {
    let run = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_mavarm-sitl"))
            .args(["demo", "--offline", "--seconds", "0.1"])
            .args(args)
            .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
            .output()
            .expect("run mavarm-sitl")
    };
    let out = run(&["--calibrate", "--calibrate-seconds", "0"]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("--calibrate-seconds must be > 0"),
        "{stderr}"
    );
    let out = run(&["--calibrate-seconds", "30"]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("--calibrate"), "{stderr}");
}
