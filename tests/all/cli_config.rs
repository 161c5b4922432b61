//! `mavarm check-config`: the shipped configs pass, bad ones name the file and the field.

use std::path::Path;

use crate::common::mavarm;

#[test]
fn shipped_configs_resolve() {
    for cfg in ["config/mavarm.toml", "config/sitl.toml"] {
        let (code, out, err) = mavarm(&["check-config", "--config", cfg]);
        assert_eq!(code, 0, "{cfg}: {err}");
        assert!(out.contains("arms/bravo7.toml"), "{out}");
        assert!(out.contains("motor_torque_constant_nm_per_a"), "{out}");
        // which torque interface is in use, first
        assert!(
            out.starts_with("# torque interface: current (MODE 0x04, CURRENT 0x05 in mA)"),
            "{out}"
        );
        assert!(out.contains("torque_interface = \"current\""), "{out}");
    }
}

fn write_case(dir: &Path, name: &str, arm_edit: (&str, &str), bus_joints: &str) -> String {
    let arm = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("config/arms/alpha5.toml"),
    )
    .unwrap()
    .replacen(arm_edit.0, arm_edit.1, 1);
    let arm_path = dir.join(format!("{name}-arm.toml"));
    std::fs::write(&arm_path, arm).unwrap();
    let cfg = format!(
        "[arm]\nfile = {:?}\n[bus]\nprotocol = \"bpl\"\nport = \"/dev/null\"\nbaud = 115200\njoints = [{bus_joints}]\n",
        arm_path
    );
    let cfg_path = dir.join(format!("{name}.toml"));
    std::fs::write(&cfg_path, cfg).unwrap();
    cfg_path.to_string_lossy().into_owned()
}

#[test]
fn bad_configs_name_file_and_field() {
    let dir = std::env::temp_dir().join(format!("mavarm-cfg-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let all = r#"{name="E",device_id=5},{name="D",device_id=4},{name="C",device_id=3},{name="B",device_id=2},{name="jaw",device_id=1,linear=true}"#;
    let cases = [
        (
            "mass",
            ("mass_kg = 0.38", "mass_kg = -0.38"),
            all,
            "link[2].mass_kg",
            "-0.38",
        ),
        (
            "limits",
            ("position_max_rad = 3.49", "position_max_rad = -1.0"),
            all,
            "joint[1].position_min_rad",
            "-1",
        ),
        (
            "unknown-key",
            ("gear_ratio = 340.4", "gear_ration = 340.4"),
            all,
            "gear_ration",
            "arm.toml",
        ),
        (
            "unknown-joint",
            ("name = \"alpha5\"", "name = \"alpha5\""),
            r#"{name="E",device_id=5},{name="Z",device_id=9}"#,
            "bus.joints[1].name",
            "\"Z\"",
        ),
        (
            "missing-joint",
            ("name = \"alpha5\"", "name = \"alpha5\""),
            r#"{name="E",device_id=5}"#,
            "bus.joints",
            "\"D\"",
        ),
        (
            // a device id given in both files must agree
            "device-id-mismatch",
            ("name = \"alpha5\"", "name = \"alpha5\""),
            r#"{name="B",device_id=2},{name="C",device_id=3},{name="D",device_id=6},{name="E",device_id=5}"#,
            "bus.joints[2].device_id",
            "device_id 4",
        ),
        (
            "jaw-not-linear",
            ("name = \"alpha5\"", "name = \"alpha5\""),
            r#"{name="jaw",device_id=1},{name="E",device_id=5},{name="D",device_id=4},{name="C",device_id=3},{name="B",device_id=2}"#,
            "bus.joints[0].linear",
            "linear = true",
        ),
    ];
    for (name, edit, joints, field, value) in cases {
        let cfg = write_case(&dir, name, edit, joints);
        let (code, _out, err) = mavarm(&["check-config", "--config", &cfg]);
        assert_eq!(code, 2, "{name}: exit code; stderr {err}");
        assert!(
            err.contains(field),
            "{name}: field {field} not named in {err}"
        );
        assert!(err.contains(value), "{name}: value {value} not in {err}");
        assert!(err.contains(".toml"), "{name}: file not named in {err}");
    }
    // torque mode on an arm file that does not declare it (the Alpha has none): refused,
    // naming the field and the arm file
    let cfg = write_case(
        &dir,
        "torque",
        ("name = \"alpha5\"", "name = \"alpha5\""),
        all,
    );
    let text = std::fs::read_to_string(&cfg).unwrap().replacen(
        "[bus]\n",
        "[bus]\ntorque_interface = \"torque\"\n",
        1,
    );
    std::fs::write(&cfg, text).unwrap();
    let (code, _out, err) = mavarm(&["check-config", "--config", &cfg]);
    assert_eq!(code, 2, "torque: exit code; stderr {err}");
    for w in [
        "bus.torque_interface",
        "torque-arm.toml",
        "[capabilities] torque_mode = true",
    ] {
        assert!(err.contains(w), "torque: {w:?} not in {err}");
    }
    // check-config on the Alpha 5 case with `line` added under [runtime]
    let check_runtime = |name: &str, line: &str| {
        let cfg = write_case(&dir, name, ("name = \"alpha5\"", "name = \"alpha5\""), all);
        let text = std::fs::read_to_string(&cfg).unwrap() + &format!("[runtime]\n{line}\n");
        std::fs::write(&cfg, text).unwrap();
        let (code, _out, err) = mavarm(&["check-config", "--config", &cfg]);
        (code, err)
    };
    // the estimator's settings: a per-joint list must have one value per arm joint, and the
    // friction velocity must be positive; each refusal names its field
    for (name, line, field, value) in [
        (
            "bw-list",
            "observer_bandwidth_rad_s = [25.0, 25.0]",
            "runtime.observer_bandwidth_rad_s",
            "got 2",
        ),
        (
            "bw-neg",
            "observer_bandwidth_rad_s = -3.0",
            "runtime.observer_bandwidth_rad_s",
            "-3",
        ),
        (
            "fric-v",
            "friction_velocity_rad_s = 0.0",
            "runtime.friction_velocity_rad_s",
            "got 0",
        ),
        (
            "tau-delay",
            "torque_delay_s = 0.05",
            "runtime.torque_delay_s",
            "got 0.05",
        ),
    ] {
        let (code, err) = check_runtime(name, line);
        assert_eq!(code, 2, "{name}: exit code; stderr {err}");
        assert!(err.contains(field), "{name}: {field} not in {err}");
        assert!(err.contains(value), "{name}: {value} not in {err}");
    }
    // the age up to which a late joint's previous sample is used: 0.1 s at most
    let cfg = write_case(&dir, "age", ("name = \"alpha5\"", "name = \"alpha5\""), all);
    let text = std::fs::read_to_string(&cfg).unwrap() + "[supervisor]\nmax_sample_age_s = 0.5\n";
    std::fs::write(&cfg, text).unwrap();
    let (code, _out, err) = mavarm(&["check-config", "--config", &cfg]);
    assert_eq!(code, 2, "age: exit code; stderr {err}");
    assert!(err.contains("supervisor.max_sample_age_s"), "{err}");
    assert!(err.contains("0.5"), "{err}");
    // and good ones pass: one value, or one per joint (the Alpha 5 has four)
    for (name, line) in [
        (
            "bw-one",
            "observer_bandwidth_rad_s = 40.0\nfriction_velocity_rad_s = 0.08\ntorque_delay_s = 0.004",
        ),
        (
            "bw-four",
            "observer_bandwidth_rad_s = [20.0, 25.0, 30.0, 35.0]",
        ),
    ] {
        let (code, err) = check_runtime(name, line);
        assert_eq!(code, 0, "{name}: {err}");
    }
    // a reordered but consistent bus is accepted, and the printed map puts each joint in place
    let cfg = write_case(
        &dir,
        "reversed",
        ("name = \"alpha5\"", "name = \"alpha5\""),
        r#"{name="jaw",device_id=1,linear=true},{name="B",device_id=2},{name="C",device_id=3},{name="D",device_id=4},{name="E",device_id=5}"#,
    );
    let (code, out, err) = mavarm(&["check-config", "--config", &cfg]);
    assert_eq!(code, 0, "{err}");
    let map_e = out
        .split("[[joint_map.joints]]")
        .skip(1)
        .find(|b| b.contains("name = \"E\""))
        .unwrap_or_else(|| panic!("no joint E in the map: {out}"));
    assert!(map_e.contains("bus_index = 4"), "{map_e}");
    assert!(map_e.contains("model = 0"), "{map_e}");
    let (code, _out, err) = mavarm(&["check-config", "--config", "/nonexistent/x.toml"]);
    assert_eq!(code, 2);
    assert!(err.contains("/nonexistent/x.toml: cannot read: "), "{err}");
    // the cause once (it was printed twice: in the error's message and as its source)
    assert_eq!(err.matches("os error 2").count(), 1, "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `[arm] calibration`: a calibration.toml (what `mavarm-sitl demo --calibrate` writes) applied
/// over the arm file; a bad one is refused naming its file and field.
#[test]
fn a_calibration_applies_over_the_arm_file_and_a_bad_one_names_its_field() {
    let dir = std::env::temp_dir().join(format!("mavarm-cfg-cal-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let all = r#"{name="E",device_id=5},{name="D",device_id=4},{name="C",device_id=3},{name="B",device_id=2},{name="jaw",device_id=1,linear=true}"#;
    let base = write_case(&dir, "cal", ("name = \"alpha5\"", "name = \"alpha5\""), all);
    let with_cal = |name: &str, body: &str| {
        let cal = dir.join(format!("{name}-calibration.toml"));
        std::fs::write(&cal, body).unwrap();
        let text = std::fs::read_to_string(&base).unwrap().replacen(
            "[bus]\n",
            &format!("calibration = {cal:?}\n[bus]\n"),
            1,
        );
        let cfg = dir.join(format!("{name}-cfg.toml"));
        std::fs::write(&cfg, text).unwrap();
        cfg.to_string_lossy().into_owned()
    };
    let entry = |coulomb: &str| {
        format!(
            "arm = \"alpha5\"\nnote = \"test\"\n[[joint]]\nname = \"D\"\ntorque_constant_scale = 1.1\n\
             friction_coulomb_nm = {coulomb}\nfriction_viscous_nm_s_per_rad = 0.2\nwindows = 100\n\
             rms_before_nm = 0.5\nrms_after_nm = 0.1\n"
        )
    };
    let (code, out, err) = mavarm(&["check-config", "--config", &with_cal("good", &entry("0.3"))]);
    assert_eq!(code, 0, "{err}");
    // D's torque constant 0.0134 N·m/A × 1.1, its friction replaced
    assert!(out.contains("0.01474"), "{out}");
    assert!(out.contains("friction_coulomb_nm = 0.3"), "{out}");

    for (name, body, field) in [
        ("negative", entry("-0.3"), "friction_coulomb_nm"),
        (
            "other-arm",
            entry("0.3").replacen("alpha5", "bravo7", 1),
            "arm",
        ),
        (
            "unknown-joint",
            entry("0.3").replacen("name = \"D\"", "name = \"Z\"", 1),
            "joint[0].name",
        ),
    ] {
        let (code, _out, err) = mavarm(&["check-config", "--config", &with_cal(name, &body)]);
        assert_eq!(code, 2, "{name}: exit code; stderr {err}");
        assert!(err.contains(field), "{name}: field {field} not in {err}");
        assert!(
            err.contains(&format!("{name}-calibration.toml")),
            "{name}: file not named in {err}"
        );
    }
}

#[test]
fn a_vehicle_file_is_validated_and_its_volumes_printed() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = std::env::temp_dir().join(format!("mavarm-vehicle-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let sitl = std::fs::read_to_string(root.join("config/sitl.toml"))
        .unwrap()
        .replace(
            "file = \"arms/bravo7.toml\"",
            &format!("file = {:?}", root.join("config/arms/bravo7.toml")),
        );
    let write = |name: &str, vehicle: &Path| {
        let p = dir.join(format!("{name}.toml"));
        std::fs::write(&p, format!("{sitl}\n[vehicle]\nfile = {vehicle:?}\n")).unwrap();
        p.to_string_lossy().into_owned()
    };
    let good = write("good", &root.join("config/vehicles/bluerov2_heavy.toml"));
    let (code, out, err) = mavarm(&["check-config", "--config", &good]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("[[vehicle.keepout]]"), "{out}");
    assert!(out.contains("name = \"camera dome\""), "{out}");
    // a cylinder without its length: the vehicle file and the field named
    let bad_vehicle = dir.join("bad-vehicle.toml");
    std::fs::write(
        &bad_vehicle,
        "name = \"x\"\n[[keepout]]\nname = \"pipe\"\nshape = \"cylinder\"\nposition_m = [0.0, 0.0, 0.0]\nradius_m = 0.1\n",
    )
    .unwrap();
    let bad = write("bad", &bad_vehicle);
    let (code, _, err) = mavarm(&["check-config", "--config", &bad]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("bad-vehicle.toml"), "{err}");
    assert!(err.contains("keepout[0].length_m"), "{err}");
}
