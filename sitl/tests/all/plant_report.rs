//! Report metrics on synthetic logs with known answers, JSON nulls, files and the table.

use mavarm_sitl::report::{
    compute, summary_table, to_json, write, PhaseInfo, ReportSample, RunMeta,
};

fn sample(t: f64, phase: usize, err_m: f64, force: f64, sp: f64, est: Option<f64>) -> ReportSample {
    ReportSample {
        t_s: t,
        phase,
        n: 2,
        q_rad: [0.0; 8],
        q_target_rad: [0.0; 8],
        tool_m: [0.5 + err_m, 0.0, 0.2],
        tool_target_m: Some([0.5, 0.0, 0.2]),
        orientation_error_rad: None,
        force_true_n: force,
        force_setpoint_n: sp,
        force_estimate_n: est,
        force_source: est.map(|_| mavarm::control::ForceSource::Observer),
        base_position_world_m: [0.0; 3],
        base_rpy_rad: [0.0; 3],
        cycle_period_s: Some(0.005),
    }
}

fn meta() -> RunMeta {
    RunMeta {
        controller: "test".into(),
        arm: "bravo7".into(),
        scenario: "synthetic".into(),
        seed: 9,
        cycle_rate_hz: 200.0,
        deadline_misses: 3,
        link: None,
    }
}

fn phases() -> Vec<PhaseInfo> {
    vec![
        PhaseInfo {
            name: "free".into(),
            kind: "free".into(),
            start_s: 0.0,
            duration_s: 1.0,
            force_setpoint_n: 0.0,
        },
        PhaseInfo {
            name: "push".into(),
            kind: "contact".into(),
            start_s: 1.0,
            duration_s: 1.0,
            force_setpoint_n: 10.0,
        },
    ]
}

fn log() -> Vec<ReportSample> {
    let mut v = Vec::new();
    for k in 0..100 {
        let t = k as f64 * 0.01;
        // error 20 mm for the first 0.3 s, then 3 mm
        v.push(sample(
            t,
            0,
            if t < 0.3 { 0.02 } else { 0.003 },
            0.0,
            0.0,
            None,
        ));
    }
    for k in 0..100 {
        let t = 1.0 + k as f64 * 0.01;
        // force 12 N (2 N over), estimate 1 N under the truth
        v.push(sample(
            t,
            1,
            0.001,
            if k == 50 { 15.0 } else { 12.0 },
            10.0,
            Some(11.0),
        ));
    }
    v
}

#[test]
fn metrics_match_the_known_answers() {
    let r = compute(&meta(), &phases(), &log());
    let f = &r.phases[0];
    let expect_rms = ((30.0 * 0.02f64.powi(2) + 70.0 * 0.003f64.powi(2)) / 100.0).sqrt();
    assert!((f.position_rms_error_m.unwrap() - expect_rms).abs() < 1e-12);
    assert!((f.position_max_error_m.unwrap() - 0.02).abs() < 1e-12);
    assert!(
        (f.settling_time_s.unwrap() - 0.30).abs() < 1e-9,
        "settling {:?}",
        f.settling_time_s
    );
    assert_eq!(f.force_estimate_rms_error_n, None);
    assert_eq!(f.orientation_rms_error_rad, None);
    let p = &r.phases[1];
    let expect_f = ((99.0 * 4.0 + 25.0) / 100.0f64).sqrt();
    assert!((p.force_rms_error_n - expect_f).abs() < 1e-12);
    assert_eq!(p.peak_force_n, 15.0);
    let est = ((99.0 * 1.0 + 16.0) / 100.0f64).sqrt();
    assert!((p.force_estimate_rms_error_n.unwrap() - est).abs() < 1e-12);
    // 2 N over a 10 N set-point stays outside the 1 N band: never settles
    assert_eq!(p.settling_time_s, None);
}

#[test]
fn json_has_the_schema_with_nulls_and_files_are_written() {
    let r = compute(&meta(), &phases(), &log());
    let j = to_json(&r).unwrap();
    let v: serde_json::Value = serde_json::from_str(&j).unwrap();
    for k in [
        "controller",
        "arm",
        "scenario",
        "seed",
        "cycle_rate_hz",
        "deadline_misses",
        "phases",
    ] {
        assert!(v.get(k).is_some(), "missing {k}");
    }
    assert_eq!(v["deadline_misses"], 3);
    let p0 = &v["phases"][0];
    for k in [
        "phase",
        "duration_s",
        "position_rms_error_m",
        "position_max_error_m",
        "orientation_rms_error_rad",
        "force_setpoint_n",
        "force_rms_error_n",
        "force_estimate_rms_error_n",
        "peak_force_n",
        "settling_time_s",
    ] {
        assert!(p0.get(k).is_some(), "phase misses {k}");
    }
    assert!(p0["force_estimate_rms_error_n"].is_null());
    assert!(!j.contains("NaN"));
    let dir = std::env::temp_dir().join(format!("mavarm-report-test-{}", std::process::id()));
    let files = write(&dir, &r, &phases(), &log()).unwrap();
    // report.json, samples.csv and the plots
    assert_eq!(files.len(), 7);
    let csv = std::fs::read_to_string(dir.join("samples.csv")).unwrap();
    assert_eq!(
        csv.lines().count(),
        log().len() + 1,
        "a header and one row per sample"
    );
    for f in &files {
        let text = std::fs::read_to_string(f).unwrap();
        assert!(text.len() > 100, "{} is empty", f.display());
        if f.extension().is_some_and(|e| e == "svg") {
            assert!(
                text.contains("<svg") && text.contains("<polyline"),
                "{} has no lines",
                f.display()
            );
        }
    }
    let table = summary_table(&r);
    assert!(
        table.contains("push") && table.contains("free") && table.lines().count() == 4,
        "{table}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A force phase from 1 s to 3 s (set-point 10 N): the force ramps to a 14 N peak in the first
/// half, is 11 N in the third quarter and 10 N in the last; the estimate is 3 N off in the first
/// half and 0.2 N in the second. The steady figures must see exactly the second half (a shorter
/// window misses the 11 N, a longer one takes in the ramp), the overshoot only the peak.
fn force_log() -> (Vec<PhaseInfo>, Vec<ReportSample>) {
    let phases = vec![
        PhaseInfo {
            name: "free".into(),
            kind: "approach".into(),
            start_s: 0.0,
            duration_s: 1.0,
            force_setpoint_n: 0.0,
        },
        PhaseInfo {
            name: "push".into(),
            kind: "contact".into(),
            start_s: 1.0,
            duration_s: 2.0,
            force_setpoint_n: 10.0,
        },
        PhaseInfo {
            name: "soft".into(),
            kind: "contact".into(),
            start_s: 3.0,
            duration_s: 1.0,
            force_setpoint_n: 10.0,
        },
    ];
    let mut v = Vec::new();
    for k in 0..400 {
        let t = k as f64 * 0.01;
        let (phase, f, est) = if t < 1.0 {
            (0, 0.0, None)
        } else if t < 2.0 {
            // up to 14 N at 1.5 s, back to 10.5 N at 2 s
            let u = t - 1.0;
            let f = if u < 0.5 {
                28.0 * u
            } else {
                14.0 - 7.0 * (u - 0.5)
            };
            (1, f, Some(f + 3.0))
        } else if t < 2.5 {
            (1, 11.0, Some(11.2))
        } else if t < 3.0 {
            (1, 10.0, Some(10.2))
        } else {
            (2, 8.0, Some(8.0))
        };
        v.push(sample(
            t,
            phase,
            0.0,
            f,
            phases[phase].force_setpoint_n,
            est,
        ));
    }
    (phases, v)
}

#[test]
fn steady_force_error_uses_the_second_half_of_the_phase() {
    let (phases, log) = force_log();
    let r = compute(&meta(), &phases, &log);
    let push = &r.phases[1];
    let ss = push.force_steady_rms_error_n.unwrap();
    assert!(
        (ss - 0.5f64.sqrt()).abs() < 1e-9,
        "steady RMS force error {ss} (1 N for a quarter, 0 for a quarter)"
    );
    // the whole-phase figure counts the ramp: much larger
    assert!(push.force_rms_error_n > 2.0, "{}", push.force_rms_error_n);
    let es = push.force_estimate_steady_rms_error_n.unwrap();
    assert!((es - 0.2).abs() < 1e-9, "steady RMS estimate error {es}");
    assert!(push.force_estimate_rms_error_n.unwrap() > 1.5);
    // phase 2: 2 N under the set-point all along
    let soft = &r.phases[2];
    assert!((soft.force_steady_rms_error_n.unwrap() - 2.0).abs() < 1e-9);
    assert_eq!(soft.force_estimate_steady_rms_error_n, Some(0.0));
    // free space: no force figures
    let free = &r.phases[0];
    assert_eq!(free.force_steady_rms_error_n, None);
    assert_eq!(free.force_estimate_steady_rms_error_n, None);
    assert_eq!(free.force_overshoot_n, None);
    assert_eq!(
        r.force_source,
        Some(mavarm::control::ForceSource::Observer),
        "the source comes from the samples"
    );
}

#[test]
fn force_overshoot_is_the_peak_above_the_set_point() {
    let (phases, log) = force_log();
    let r = compute(&meta(), &phases, &log);
    let os = r.phases[1].force_overshoot_n.unwrap();
    assert!(
        (os - 4.0).abs() < 0.02,
        "overshoot {os} (peak 14 N over 10 N)"
    );
    assert!((r.phases[1].peak_force_n - 14.0).abs() < 0.02);
    // never above the set-point: no overshoot, not a negative one
    assert_eq!(r.phases[2].force_overshoot_n, Some(0.0));
    let json = to_json(&r).unwrap();
    for key in [
        "force_steady_rms_error_n",
        "force_estimate_steady_rms_error_n",
        "force_overshoot_n",
        "\"force_source\": \"observer\"",
    ] {
        assert!(json.contains(key), "{key} missing from the report");
    }
    let table = summary_table(&r);
    assert!(
        table.contains("F_ss_N") && table.contains("F_os_N"),
        "{table}"
    );
}
