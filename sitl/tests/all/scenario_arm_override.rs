//! `[arm_override.<arm>]`: the merge, the per-arm checks (errors name the field), the shipped
//! scenarios on the Alpha 5 (reachable with its config and mount), and the contact experiment run
//! on the Alpha 5 end to end.

use crate::plant_common::scenario_path;
use mavarm::control::OrientationMode;
use mavarm::model::Model;
use mavarm_sitl::scenario::{
    merge_override, run_offline, ArmName, OfflineOptions, Scenario, ScenarioError, SimSetup,
};

const FILES: [&str; 4] = [
    "contact.toml",
    "tracking.toml",
    "station_keeping.toml",
    "faults.toml",
];

fn shipped(arm: &str) -> (mavarm::config::ArmFile, SimSetup) {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let a = mavarm::config::ArmFile::load(&root.join(format!("config/arms/{arm}.toml"))).unwrap();
    let s = SimSetup::from_arm(&a, mavarm::model::SEA_WATER_DENSITY_KG_M3).unwrap();
    (a, s)
}

/// contact.toml on the shipped Alpha 5, run to `after_s` past its approach: the scenario, the
/// setup, the vehicle base and the approach's end, s.
fn alpha5_contact(after_s: f64) -> (Scenario, SimSetup, mavarm_sitl::scenario::VehicleBase, f64) {
    let (arm, setup) = shipped("alpha5");
    let mut s =
        Scenario::load_for_arm(&scenario_path("contact.toml"), Some(ArmName::Alpha5)).unwrap();
    let approach_end = s.phase[0].duration_s;
    s.duration_s = Some(approach_end + after_s);
    let base = s
        .vehicle_base(mavarm::config::to_model::mount_pose(&arm))
        .unwrap();
    (s, setup, base, approach_end)
}

fn invalid_field(e: &ScenarioError) -> String {
    match e {
        ScenarioError::Invalid { field, .. } => field.clone(),
        other => panic!("expected an Invalid error, got {other}"),
    }
}

#[test]
fn merge_is_deep_for_tables_by_name_for_named_arrays_and_replaces_the_rest() {
    let _rt = crate::realtime::shared();
    let mut base: toml::Value = toml::from_str(
        r#"
        a = 1
        list = [1, 2, 3]
        [t]
        x = 1
        y = { p = 1, q = 2 }
        [[phase]]
        name = "one"
        d = 1
        e = 2
        [[phase]]
        name = "two"
        d = 3
        [[event]]
        k = "a"
        [[event]]
        k = "b"
        "#,
    )
    .unwrap();
    let over: toml::Value = toml::from_str(
        r#"
        list = [9]
        new = "n"
        [t]
        y = { q = 20, r = 30 }
        [[phase]]
        name = "two"
        d = 33
        [[phase]]
        name = "three"
        d = 4
        [[event]]
        k = "c"
        "#,
    )
    .unwrap();
    merge_override(&mut base, over);
    let want: toml::Value = toml::from_str(
        r#"
        a = 1
        list = [9]
        new = "n"
        [t]
        x = 1
        y = { p = 1, q = 20, r = 30 }
        [[phase]]
        name = "one"
        d = 1
        e = 2
        [[phase]]
        name = "two"
        d = 33
        [[phase]]
        name = "three"
        d = 4
        [[event]]
        k = "c"
        "#,
    )
    .unwrap();
    assert_eq!(base, want);
}

#[test]
fn contact_on_the_alpha5_takes_its_override_and_the_bravo_keeps_the_file() {
    let _rt = crate::realtime::shared();
    let path = scenario_path("contact.toml");
    let b = Scenario::load(&path).unwrap();
    let b2 = Scenario::load_for_arm(&path, Some(ArmName::Bravo7)).unwrap();
    assert_eq!(b, b2, "the file's own arm: the file as written");
    assert_eq!(b.arm, ArmName::Bravo7);
    assert_eq!(b.initial.joint_positions_rad.len(), 6);
    assert_eq!(b.contact.obstacle[0].position_m, [0.70, 0.0, 0.3]);
    assert!(b.sensors.force_torque);
    assert_eq!(b.phase[0].orientation_mode(6), OrientationMode::Full);

    let a = Scenario::load_for_arm(&path, Some(ArmName::Alpha5)).unwrap();
    assert_eq!(a.arm, ArmName::Alpha5);
    assert_eq!(a.initial.joint_positions_rad.len(), 4);
    assert!(!a.sensors.force_torque, "the Alpha 5 has no F/T sensor");
    // merged by name: the wall moved, the rest of it (kind, normal, frame) kept
    assert_eq!(a.contact.obstacle.len(), 1);
    assert_eq!(a.contact.obstacle[0].position_m, [0.51, 0.0, 0.10]);
    assert_eq!(a.contact.obstacle[0].normal, b.contact.obstacle[0].normal);
    // phases: same names, order, kinds, durations and set-points; Alpha targets
    assert_eq!(a.phase.len(), b.phase.len());
    for (pa, pb) in a.phase.iter().zip(&b.phase) {
        assert_eq!(pa.name, pb.name);
        assert_eq!(pa.kind, pb.kind);
        assert_eq!(pa.duration_s, pb.duration_s);
        assert_eq!(pa.force_setpoint_n, pb.force_setpoint_n);
        assert_eq!(pa.move_time_s, pb.move_time_s);
        assert_ne!(pa.tool_position_m, pb.tool_position_m);
        assert_eq!(pa.orientation, Some(OrientationMode::PositionFirst));
    }
    // untouched sections are the file's
    assert_eq!(a.mismatch, b.mismatch);
    assert_eq!(a.vehicle, b.vehicle);
    assert_eq!(a.seed, b.seed);
}

#[test]
fn every_scenario_on_the_alpha5_is_reachable_with_its_config_and_mount() {
    let _rt = crate::realtime::shared();
    let (arm, setup) = shipped("alpha5");
    let model = Model::new(&setup.nominal).unwrap();
    let limits = setup.limits.clone();
    let mount = mavarm::config::to_model::mount_pose(&arm);
    for f in FILES {
        let s = Scenario::load_for_arm(&scenario_path(f), Some(ArmName::Alpha5))
            .unwrap_or_else(|e| panic!("{f}: {e}"));
        assert_eq!(s.arm, ArmName::Alpha5);
        let targets = s
            .joint_targets(&model, &mount, &limits)
            .unwrap_or_else(|e| panic!("{f} on the alpha5: {e}"));
        assert_eq!(targets.len(), s.phase.len());
        let names = setup.joint_names();
        s.plant_faults(&names, &setup.joint_device_ids, setup.jaw_device_id)
            .unwrap_or_else(|e| panic!("{f}: faults: {e}"));
        s.vehicle_base(mount).unwrap();
    }
    // without its override a Bravo posture does not fit the Alpha 5
    let text = std::fs::read_to_string(scenario_path("contact.toml")).unwrap();
    let cut = &text[..text.find("[arm_override.alpha5]").unwrap()];
    let e = Scenario::parse_for_arm(cut, Some(ArmName::Alpha5)).unwrap_err();
    assert_eq!(invalid_field(&e), "initial.joint_positions_rad", "{e}");
    assert!(e.to_string().contains("arm_override.alpha5"), "{e}");
}

#[test]
fn per_arm_checks_name_the_field() {
    let _rt = crate::realtime::shared();
    let text = std::fs::read_to_string(scenario_path("contact.toml")).unwrap();
    let alpha = Some(ArmName::Alpha5);
    // a 6-D orientation on a 4-joint arm
    let approach = "tool_position_m = [0.46, 0.0, 0.10]\ntool_rpy_rad = [-1.5707963, 0.0, 0.0]\n";
    let pf = format!("{approach}orientation = \"position_first\"");
    assert!(text.contains(&pf));
    let full = text.replace(&pf, &format!("{approach}orientation = \"full\""));
    let e = Scenario::parse_for_arm(&full, alpha).unwrap_err();
    assert_eq!(invalid_field(&e), "phase[0] (approach).orientation", "{e}");
    // ... which also breaks loading the file for the Bravo: every override is checked
    let e = Scenario::parse(&full).unwrap_err();
    assert_eq!(
        invalid_field(&e),
        "arm_override.alpha5: phase[0] (approach).orientation",
        "{e}"
    );
    // the F/T sensor on the Alpha 5
    let ft = text.replace(
        "[arm_override.alpha5.sensors]\nforce_torque = false",
        "[arm_override.alpha5.sensors]\nforce_torque = true",
    );
    assert_ne!(ft, text);
    let e = Scenario::parse_for_arm(&ft, alpha).unwrap_err();
    assert_eq!(invalid_field(&e), "sensors.force_torque", "{e}");
    assert!(e.to_string().contains("no force/torque sensor"), "{e}");
    // an unknown arm
    let bad = text.replace("[arm_override.alpha5]", "[arm_override.alpha7]");
    let bad = bad.replace("arm_override.alpha5.", "arm_override.alpha7.");
    let e = Scenario::parse(&bad).unwrap_err();
    assert_eq!(invalid_field(&e), "arm_override.alpha7", "{e}");
    // an override cannot change the arm
    let arm = text.replace(
        "[arm_override.alpha5]\n",
        "[arm_override.alpha5]\narm = \"bravo7\"\n",
    );
    let e = Scenario::parse(&arm).unwrap_err();
    assert_eq!(invalid_field(&e), "arm_override.alpha5", "{e}");
    // a typo inside an override is a parse error naming the override
    let typo = text.replace(&pf, &format!("{approach}orientaton = \"position_first\""));
    match Scenario::parse_for_arm(&typo, alpha) {
        Err(ScenarioError::Parse { path, source }) => {
            assert!(path.contains("arm_override.alpha5"), "{path}");
            assert!(source.to_string().contains("orientaton"), "{source}");
        }
        other => panic!("expected a parse error, got {other:?}"),
    }
    // an orientation mode needs an orientation
    let bravo_no_rpy = text.replacen(
        "tool_rpy_rad = [-1.5707963, -1.5707963, 0.0]\n",
        "orientation = \"full\"\n",
        1,
    );
    let e = Scenario::parse(&bravo_no_rpy).unwrap_err();
    assert_eq!(invalid_field(&e), "phase[0] (approach).orientation", "{e}");
    // load_for_arm puts the file in front of the field
    let dir = std::env::temp_dir().join(format!("mavarm-scn-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("ft.toml");
    std::fs::write(&p, &ft).unwrap();
    let e = Scenario::load_for_arm(&p, alpha).unwrap_err();
    assert_eq!(
        invalid_field(&e),
        format!("{}: sensors.force_torque", p.display())
    );
}

/// The seed's experiment on the Alpha 5: the shipped config, its mount on the vehicle model,
/// the hold controller: it reaches the wall (x = 0.51 m, world) and presses on it.
#[test]
fn contact_runs_on_the_alpha5_reaches_the_wall_and_pushes() {
    let _rt = crate::realtime::shared();
    let (s, setup, mut base, approach_end) = alpha5_contact(4.0);
    let out = run_offline(&s, &setup, &mut base, &OfflineOptions::default()).unwrap();
    assert!(out.samples.iter().all(|x| x.n == 4));
    let last_approach = out.samples.iter().rfind(|x| x.phase == 0).unwrap();
    let e = last_approach.position_error_m().unwrap();
    assert!(e < 0.03, "approach error {e} m");
    assert_eq!(last_approach.force_true_n, 0.0, "off the wall at 0.46 m");
    let touching: Vec<_> = out
        .samples
        .iter()
        .filter(|x| x.t_s > approach_end + 2.5)
        .collect();
    assert!(!touching.is_empty());
    let peak = touching.iter().map(|x| x.force_true_n).fold(0.0, f64::max);
    let mean_x = touching.iter().map(|x| x.tool_m[0]).sum::<f64>() / touching.len() as f64;
    assert!(peak > 0.5 && peak < 60.0, "peak contact force {peak} N");
    assert!(
        (mean_x - 0.51).abs() < 0.01,
        "mean tool x {mean_x} m vs the wall at 0.51 m"
    );
    // a position-first target is not scored on its orientation
    assert!(out
        .samples
        .iter()
        .all(|x| x.orientation_error_rad.is_none()));
}

/// The free-space scenarios on the Alpha 5 (its config and mount, the vehicle model): at the end
/// of the first phase the tool is at its target.
#[test]
fn free_space_scenarios_run_on_the_alpha5() {
    let _rt = crate::realtime::shared();
    let (arm, setup) = shipped("alpha5");
    for f in ["tracking.toml", "station_keeping.toml"] {
        let mut s = Scenario::load_for_arm(&scenario_path(f), Some(ArmName::Alpha5)).unwrap();
        let first = s.phase[0].duration_s;
        s.duration_s = Some(first + 0.1);
        let mut base = s
            .vehicle_base(mavarm::config::to_model::mount_pose(&arm))
            .unwrap();
        let out = run_offline(&s, &setup, &mut base, &OfflineOptions::default()).unwrap();
        let last = out.samples.iter().rfind(|x| x.phase == 0).unwrap();
        let e = last.position_error_m().unwrap();
        assert!(
            e < 0.03,
            "{f} on the alpha5: error {e} m at the end of the first phase"
        );
        assert!(out.samples.iter().all(|x| x.force_true_n == 0.0));
    }
}

/// smc velocity-resolved on the Alpha 5 through the runtime's cycle: every cycle writes
/// velocity commands (the plant's devices end in their velocity loops), the approach ends on
/// its target, and the force loop presses on the wall.
#[test]
fn the_velocity_resolved_smc_runs_the_alpha5_contact_through_the_cycle() {
    let _rt = crate::realtime::shared();
    let (s, setup, mut base, approach_end) = alpha5_contact(4.0);
    let opts = OfflineOptions {
        controller: mavarm_sitl::demo::ControllerKind::Smc,
        actuation: mavarm::control::Actuation::Velocity,
        ..OfflineOptions::default()
    };
    let out = run_offline(&s, &setup, &mut base, &opts).unwrap();
    assert_eq!(
        out.cycle.controlled_cycles, out.cycle.cycles,
        "{:?}",
        out.cycle
    );
    assert!(out.controller.contains("velocity"), "{}", out.controller);
    let last_approach = out.samples.iter().rfind(|x| x.phase == 0).unwrap();
    let e = last_approach.position_error_m().unwrap();
    assert!(e < 0.003, "approach error {e} m");
    let pressing = out
        .samples
        .iter()
        .filter(|x| x.t_s > approach_end + 2.0)
        .map(|x| x.force_true_n)
        .fold(0.0, f64::max);
    assert!(pressing > 3.0 && pressing < 40.0, "peak force {pressing} N");
    // the law's trace (smc_status.csv): one field per header column, and the observer's
    // external torques, which the contact shows in
    let rows = &out.smc_trace;
    let cols = mavarm_sitl::scenario::SmcTraceRow::csv_header(rows[0].n)
        .split(',')
        .count();
    assert!(rows.iter().all(|r| r.csv_line().split(',').count() == cols));
    // sensorless against a wall fixed to the earth, the contact spring acted in contact
    let sprung = rows
        .iter()
        .filter(|r| r.status.in_contact)
        .map(|r| r.status.spring_n.abs())
        .fold(0.0, f64::max);
    assert!(
        sprung > 0.05,
        "the spring moved the push by {sprung} N at most"
    );
    let ext = |r: &mavarm_sitl::scenario::SmcTraceRow| {
        r.external_torque_nm[..r.n]
            .iter()
            .map(|x| x * x)
            .sum::<f64>()
            .sqrt()
    };
    let in_contact = rows
        .iter()
        .filter(|r| r.force_true_n > 3.0)
        .map(ext)
        .fold(0.0, f64::max);
    assert!(in_contact > 0.2, "external torque {in_contact} N·m");
}
