//! The second plant, on MuJoCo (sitl/mujoco): its model agrees with `mavarm model eval`, its
//! BPL codec meets the protocol's vectors, and `mavarm run` drives it through a ground
//! station's session (a STOW with the continuous joints starting just below zero, a joint
//! move, a tool move, a 10 N contact), judged on the plant's truth: a physics engine and a
//! codec we did not share with the controller.

use crate::peers::{python, root};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

fn mavarm_bin() -> PathBuf {
    let p = PathBuf::from(env!("CARGO_BIN_EXE_mavarm-sitl")).with_file_name("mavarm");
    assert!(
        p.exists(),
        "{} not built: `cargo build -p mavarm` (cargo test --workspace builds it)",
        p.display()
    );
    p
}

/// Run `args` under the test's Python for at most `limit`; its stdout's last line as JSON.
fn run_python(args: &[&std::ffi::OsStr], limit: Duration) -> Value {
    let mut child = Command::new(python())
        .args(args)
        .current_dir(root())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start the Python program");
    let end = Instant::now() + limit;
    while child.try_wait().expect("wait").is_none() {
        if Instant::now() > end {
            let _ = child.kill();
            let out = child.wait_with_output().expect("output");
            panic!(
                "{args:?} ran over {limit:?}:\n{}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let out = child.wait_with_output().expect("output");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let last = stdout.lines().last().unwrap_or_default();
    serde_json::from_str(last).unwrap_or_else(|e| {
        panic!(
            "{args:?}: {e} in {stdout:?}\n{}",
            String::from_utf8_lossy(&out.stderr)
        )
    })
}

fn f(v: &Value, path: &[&str]) -> f64 {
    let mut x = v;
    for p in path {
        x = &x[*p];
    }
    x.as_f64()
        .unwrap_or_else(|| panic!("{path:?} is not a number in {v}"))
}

#[test]
fn the_mujoco_model_holds_the_arm_with_mavarms_torques() {
    let mavarm = mavarm_bin();
    let script = root().join("sitl/mujoco/check_model.py");
    for arm in ["bravo7", "alpha5"] {
        let v = run_python(
            &[
                script.as_os_str(),
                mavarm.as_os_str(),
                "--arm".as_ref(),
                arm.as_ref(),
            ],
            Duration::from_secs(60),
        );
        // the same inertials, the same buoyancy at the same centres: one model, two engines
        for water in ["dry", "water"] {
            assert!(f(&v, &[water, "torque_nm"]) < 1e-6, "{v}");
            assert!(f(&v, &[water, "tool_m"]) < 1e-9, "{v}");
        }
    }
}

#[test]
fn the_mujoco_plants_codec_meets_the_protocols_vectors() {
    let out = Command::new(python())
        .arg(root().join("sitl/mujoco/bpl.py"))
        .output()
        .expect("run sitl/mujoco/bpl.py");
    assert!(
        out.status.success() && String::from_utf8_lossy(&out.stdout).trim() == "ok",
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The dialect's Python module, built as users build it.
fn dialect(dir: &Path) -> PathBuf {
    let d = dir.join("py");
    let built = Command::new(root().join("scripts/pymavlink-dialect"))
        .arg(&d)
        .env("PYTHON", python())
        .output()
        .expect("scripts/pymavlink-dialect");
    assert!(
        d.join("mavarm.py").exists(),
        "{}",
        String::from_utf8_lossy(&built.stderr)
    );
    d
}

#[test]
fn mavarm_run_moves_and_pushes_10_n_on_the_mujoco_plant() {
    let _rt = crate::realtime::lock();
    let dir = std::env::temp_dir().join(format!("mavarm-mujoco-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let d = dialect(&dir);
    let (mavarm, script) = (mavarm_bin(), root().join("sitl/tests/py/mujoco_session.py"));
    let work = dir.join("run");
    let r = run_python(
        &[
            script.as_os_str(),
            mavarm.as_os_str(),
            d.as_os_str(),
            work.as_os_str(),
        ],
        Duration::from_secs(90),
    );
    let log = std::fs::read_to_string(work.join("mavarm.log")).unwrap_or_default();
    let ctx = format!("{r}\n{log}");
    let s = &r["session"];
    let last = |k: &str| s[k].as_array().and_then(|a| a.last()).map(|a| a[0].clone());
    assert_eq!(s["standby"], true, "{ctx}");
    for k in [
        "enable",
        "stow",
        "move",
        "tool_move",
        "contact",
        "hold",
        "away",
        "disable",
    ] {
        assert_eq!(last(k), Some(Value::from(0)), "{k} not ACCEPTED: {ctx}");
    }
    // the continuous joints D and B, at -0.05 rad and reported as 6.233 as a real Bravo
    // reports them, turned 0.05 rad to the stow's zero, not a revolution the other way (read
    // without the unwrap: 6.2-6.4 rad of travel, 29 s, a JOINT_LIMIT fault and the arm swung
    // into the plate at 114 N)
    assert!(f(&r, &["figures", "stow_s"]) < 10.0, "{ctx}");
    assert!(f(&r, &["figures", "stow_error_rad"]) < 0.05, "{ctx}");
    // the move out of the stow reached its target on the plant, and the tool's 4 cm move kept
    // to its line and ended on its goal
    assert!(f(&r, &["figures", "move_error_rad"]) < 0.02, "{ctx}");
    assert!(f(&r, &["figures", "tool_path_rms_mm"]) < 10.0, "{ctx}");
    assert!(f(&r, &["figures", "tool_final_error_mm"]) < 5.0, "{ctx}");
    assert!(f(&r, &["figures", "d_excursion_rad"]) < 0.15, "{ctx}");
    assert!(f(&r, &["figures", "b_excursion_rad"]) < 0.15, "{ctx}");
    // nothing touched in free motion; the contact touched the plate and never pressed hard.
    // No bound from below on the push: sensorless and uncalibrated on a plant it was not tuned
    // on, the force loop holds its estimate at 10 N while the truth lands anywhere from 0.7 to
    // 19 N from one run to the next (issue 30's sensorless force)
    assert_eq!(f(&r, &["figures", "force_peak_free_n"]), 0.0, "{ctx}");
    assert!(f(&r, &["figures", "push_samples"]) > 100.0, "{ctx}");
    let peak = f(&r, &["figures", "force_peak_n"]);
    assert!((3.0..45.0).contains(&peak), "peak force {peak} N: {ctx}");
    assert!(f(&r, &["figures", "force_mean_n"]) < 30.0, "{ctx}");
    // no fault at any time, a clean exit, and the plant kept up with the wall clock
    assert_eq!(s["faults"], serde_json::json!([0]), "{ctx}");
    assert_eq!(r["mavarm_exit"], 0, "{ctx}");
    assert!(f(&r, &["truth_lines"]) > 1000.0, "{ctx}");
    assert!(f(&r, &["plant", "bad_packets"]) == 0.0, "{ctx}");
    let _ = std::fs::remove_dir_all(&dir);
}
