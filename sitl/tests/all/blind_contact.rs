//! A sensorless 10 N push held on a still base with the vehicle's velocity unknown (the
//! contact spring off): the simulator's true force must not creep while the joints that carry
//! the push stick and the estimate is blind. `mavarm-sitl demo --offline` on the contact
//! scenario made still (no waves, drift or current; an 8 s contact phase, no slide), judged
//! on the plant's true force in `smc_status.csv`.

use std::path::Path;
use std::process::Command;

/// The contact scenario, still, with the contact phase held for 8 s and no slide.
fn still_scenario(seed: u64) -> String {
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/contact.toml");
    let mut s = std::fs::read_to_string(root).expect("contact.toml");
    for (from, to) in [
        ("significant_height_m = 0.2", "significant_height_m = 0.0"),
        ("drift_amplitude_m = 0.02", "drift_amplitude_m = 0.0"),
        (
            "current_ned_m_s = [0.1, 0.05, 0.0]",
            "current_ned_m_s = [0.0, 0.0, 0.0]",
        ),
        (
            "duration_s = 4.0\nframe = \"world\"\ntool_position_m = [0.702",
            "duration_s = 8.0\nframe = \"world\"\ntool_position_m = [0.702",
        ),
        ("seed = 1\n", &format!("seed = {seed}\n")),
    ] {
        assert!(s.contains(from), "contact.toml no longer has {from:?}");
        s = s.replacen(from, to, 1);
    }
    for (start, end) in [
        (
            "[[phase]]\nname = \"slide\"",
            "[[phase]]\nname = \"retract\"",
        ),
        (
            "[[arm_override.alpha5.phase]]\nname = \"slide\"",
            "[[arm_override.alpha5.phase]]\nname = \"retract\"",
        ),
    ] {
        let (i, j) = (s.find(start).expect(start), s.find(end).expect(end));
        s.replace_range(i..j, "");
    }
    s
}

/// The true force over the last `hold_s` of the contact phase (phase 1): its least-squares
/// trend, N/s, and its peak, N.
fn hold_trend(csv: &str, hold_s: f64) -> (f64, f64) {
    let mut lines = csv.lines();
    let head: Vec<&str> = lines.next().expect("header").split(',').collect();
    let col = |name: &str| head.iter().position(|h| *h == name).expect(name);
    let (t, phase, f) = (col("t_s"), col("phase"), col("force_true_n"));
    let rows: Vec<(f64, f64)> = lines
        .map(|l| l.split(',').collect::<Vec<_>>())
        .filter(|r| r[phase] == "1")
        .map(|r| (r[t].parse().unwrap(), r[f].parse().unwrap()))
        .collect();
    let end = rows.last().expect("a contact phase").0;
    let hold: Vec<(f64, f64)> = rows
        .into_iter()
        .filter(|(t, _)| *t >= end - hold_s)
        .collect();
    let n = hold.len() as f64;
    let (tm, fm) = (
        hold.iter().map(|p| p.0).sum::<f64>() / n,
        hold.iter().map(|p| p.1).sum::<f64>() / n,
    );
    let sxy: f64 = hold.iter().map(|(t, f)| (t - tm) * (f - fm)).sum();
    let sxx: f64 = hold.iter().map(|(t, _)| (t - tm) * (t - tm)).sum();
    let peak = hold.iter().map(|p| p.1).fold(f64::MIN, f64::max);
    (sxy / sxx, peak)
}

/// Seed 1: the true force held 6 s after the touch settled trended +0.76 N/s (10.2 to
/// 14.4 N) before the force loop was bounded while blind; the target is 0.1 N/s.
#[test]
fn a_blind_sensorless_push_on_a_still_base_does_not_creep() {
    let _rt = crate::realtime::shared();
    let dir = std::env::temp_dir().join(format!("mavarm-blind-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let scenario = dir.join("still.toml");
    std::fs::write(&scenario, still_scenario(1)).unwrap();
    let report = dir.join("report");
    let out = Command::new(env!("CARGO_BIN_EXE_mavarm-sitl"))
        .args(["demo", "--offline", "--force-source", "observer"])
        .args(["--vehicle-compensation", "kinematic", "--scenario"])
        .arg(&scenario)
        .arg("--report")
        .arg(&report)
        .current_dir(Path::new(env!("CARGO_MANIFEST_DIR")).join(".."))
        .output()
        .expect("run mavarm-sitl");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let csv = std::fs::read_to_string(report.join("smc_status.csv")).expect("smc_status.csv");
    let (trend, peak) = hold_trend(&csv, 6.0);
    assert!(
        trend.abs() <= 0.1,
        "the true force trended {trend:+.3} N/s over the hold (peak {peak:.1} N)"
    );
    assert!(
        peak <= 15.0,
        "the true force peaked at {peak:.1} N in the hold"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
