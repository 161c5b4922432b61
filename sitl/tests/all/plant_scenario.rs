//! Scenario files: parsing, validation, reachability, and the sim-only run end to end.

use crate::plant_common::*;
use mavarm::model::Model;
use mavarm_sitl::report::{compute, to_json, RunMeta};
use mavarm_sitl::scenario::{run_offline, OfflineOptions, Scenario, ScenarioError};

const FILES: [&str; 4] = [
    "contact.toml",
    "tracking.toml",
    "station_keeping.toml",
    "faults.toml",
];

#[test]
fn every_scenario_parses_and_every_phase_is_reachable() {
    let _rt = crate::realtime::shared();
    let setup = bravo_setup();
    let model = Model::new(&setup.nominal).unwrap();
    let limits = setup.limits.clone();
    for f in FILES {
        let s = Scenario::load(&scenario_path(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        let targets = s
            .joint_targets(&model, &mount(), &limits)
            .unwrap_or_else(|e| panic!("{f}: {e}"));
        assert_eq!(targets.len(), s.phase.len());
        s.vehicle_base(mount())
            .unwrap_or_else(|e| panic!("{f}: vehicle: {e}"));
        for q in &targets {
            for (k, l) in limits.iter().enumerate() {
                if let Some((lo, hi)) = l.position_range() {
                    assert!(
                        q[k] >= lo && q[k] <= hi,
                        "{f}: joint {k} target {} outside its limits",
                        q[k]
                    );
                }
            }
        }
    }
    let c = Scenario::load(&scenario_path("contact.toml")).unwrap();
    assert_eq!(
        c.phase
            .iter()
            .map(|p| p.force_setpoint_n)
            .fold(0.0, f64::max),
        10.0
    );
    assert!(c.mismatch.mass_scale != mavarm_sitl::scenario::Draw::Fixed(1.0));
    let faults = Scenario::load(&scenario_path("faults.toml")).unwrap();
    let names: Vec<String> = NAMES.iter().map(|s| s.to_string()).collect();
    let pf = faults
        .plant_faults(&names, &setup.joint_device_ids, setup.jaw_device_id)
        .unwrap();
    assert_eq!(pf.len(), 2, "stall and over-temperature are the plant's");
    assert_eq!(
        faults.wire_events().count(),
        2,
        "silent and unplug are the wire's"
    );
}

#[test]
fn bad_files_are_rejected_with_the_field() {
    let _rt = crate::realtime::shared();
    let text = std::fs::read_to_string(scenario_path("contact.toml")).unwrap();
    let typo = text.replace("force_setpoint_n = 10.0", "force_set_point_n = 10.0");
    assert!(matches!(
        Scenario::parse(&typo),
        Err(ScenarioError::Parse { .. })
    ));
    let no_target = text.replace("tool_position_m = [0.64, 0.0, 0.30]", "");
    let e = Scenario::parse(&no_target).unwrap_err().to_string();
    assert!(e.contains("approach") && e.contains("tool target"), "{e}");
    let slow = text.replace("physics_rate_hz = 2000.0", "physics_rate_hz = 500.0");
    assert!(Scenario::parse(&slow)
        .unwrap_err()
        .to_string()
        .contains("physics_rate_hz"));
    let far = text.replace(
        "tool_position_m = [0.64, 0.0, 0.30]",
        "tool_position_m = [2.0, 0.0, 0.30]",
    );
    let s = Scenario::parse(&far).unwrap();
    let setup = bravo_setup();
    let model = Model::new(&setup.nominal).unwrap();
    let limits = setup.limits.clone();
    let e = s.joint_targets(&model, &mount(), &limits).unwrap_err();
    assert!(
        matches!(&e, ScenarioError::Unreachable { phase, .. } if phase == "approach"),
        "{e}"
    );
}

fn run_contact(seed: u64, duration: f64) -> (String, mavarm_sitl::scenario::RunOutput, Scenario) {
    let mut s = Scenario::load(&scenario_path("contact.toml")).unwrap();
    s.seed = seed;
    s.duration_s = Some(duration);
    let out = run_offline(&s, &bravo_setup(), &mut waves(), &OfflineOptions::default()).unwrap();
    let meta = RunMeta {
        controller: "hold".into(),
        arm: s.arm.as_str().into(),
        scenario: s.name.clone(),
        seed,
        cycle_rate_hz: out.controller_rate_hz,
        deadline_misses: 0,
        link: None,
    };
    let r = compute(&meta, &out.phases, &out.samples);
    (to_json(&r).unwrap(), out, s)
}

#[test]
fn same_scenario_and_seed_give_a_bit_identical_report() {
    let _rt = crate::realtime::shared();
    let (a, out_a, _) = run_contact(1, 2.0);
    let (b, out_b, _) = run_contact(1, 2.0);
    assert_eq!(a, b);
    assert!(out_a.samples == out_b.samples, "logs differ");
    let (c, _, _) = run_contact(2, 2.0);
    assert_ne!(a, c, "a different seed must draw a different true arm");
}

#[test]
fn contact_scenario_reaches_the_wall_and_pushes() {
    let _rt = crate::realtime::shared();
    let (_, out, s) = run_contact(1, 8.0);
    let approach_end = s.phase[0].duration_s;
    // at the end of the approach the tool is near its target, off the wall
    let last_approach = out.samples.iter().rfind(|x| x.phase == 0).unwrap();
    let e = last_approach.position_error_m().unwrap();
    assert!(e < 0.03, "approach error {e} m");
    assert_eq!(last_approach.force_true_n, 0.0);
    // in the contact phase the tool is at the wall (x = 0.70 m, world) and presses on it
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
        (mean_x - 0.70).abs() < 0.005,
        "mean tool x {mean_x} m vs the wall at 0.70 m"
    );
    let r = compute(
        &RunMeta {
            controller: "hold".into(),
            arm: "bravo7".into(),
            scenario: s.name.clone(),
            seed: 1,
            cycle_rate_hz: 200.0,
            deadline_misses: 0,
            link: None,
        },
        &out.phases,
        &out.samples,
    );
    assert_eq!(r.phases[1].force_setpoint_n, 10.0);
    assert!(r.phases[1].peak_force_n > 0.5);
    assert_eq!(r.phases[0].peak_force_n, 0.0, "no contact in free space");
}

#[test]
fn vehicle_base_motion_is_consistent_with_its_pose() {
    let _rt = crate::realtime::shared();
    use mavarm_sitl::plant::BaseMotionSource;
    let s = Scenario::load(&scenario_path("station_keeping.toml")).unwrap();
    let mut b = s.vehicle_base(mount()).unwrap();
    let h = 1e-4;
    let mut moved = 0.0f64;
    for k in 0..20 {
        let t = 0.37 * k as f64 + 1.0;
        let (m, p, a) = (b.sample(t - h), b.sample(t), b.sample(t + h));
        let r = p.t_world_base.rotation.to_rotation_matrix().into_inner();
        let v_fd =
            (a.t_world_base.translation.vector - m.t_world_base.translation.vector) / (2.0 * h);
        let v = r * p.motion.linear_velocity;
        assert!(
            (v - v_fd).norm() < 1e-5 * (1.0 + v.norm()),
            "t {t}: v {v:?} vs finite difference {v_fd:?}"
        );
        let ra = a.t_world_base.rotation.to_rotation_matrix().into_inner();
        let rm = m.t_world_base.rotation.to_rotation_matrix().into_inner();
        let acc_fd = (ra * a.motion.linear_velocity - rm * m.motion.linear_velocity) / (2.0 * h);
        let acc = r * p.motion.linear_acceleration;
        assert!(
            (acc - acc_fd).norm() < 1e-5 * (1.0 + acc.norm()),
            "t {t}: a {acc:?} vs {acc_fd:?}"
        );
        // angular velocity (base frame) from R(t)ᵀ Ṙ(t)
        let w_hat = r.transpose() * (ra - rm) / (2.0 * h);
        let w_fd = nalgebra::Vector3::new(w_hat[(2, 1)], w_hat[(0, 2)], w_hat[(1, 0)]);
        assert!(
            (p.motion.omega - w_fd).norm() < 1e-5,
            "t {t}: ω {:?} vs {w_fd:?}",
            p.motion.omega
        );
        assert!((p.motion.gravity.norm() - mavarm::model::STANDARD_GRAVITY_M_S2).abs() < 1e-9);
        moved = moved.max(p.t_world_base.translation.vector.z - 0.2);
    }
    assert!(moved > 0.01, "the vehicle should heave");
}

/// The shipped Bravo 7 arm file and the controller's setup from it.
fn shipped_bravo7() -> (mavarm::config::ArmFile, mavarm_sitl::scenario::SimSetup) {
    let arm = mavarm::config::ArmFile::load(&repo_path("config/arms/bravo7.toml")).unwrap();
    let setup =
        mavarm_sitl::scenario::SimSetup::from_arm(&arm, mavarm::model::SEA_WATER_DENSITY_KG_M3)
            .unwrap();
    (arm, setup)
}

/// The shipped Bravo 7 config drives the same pipeline: every phase of every scenario is
/// reachable with the configured arm and mount, and a short contact run on the vehicle model works.
#[test]
fn shipped_bravo7_config_runs_the_scenarios() {
    let _rt = crate::realtime::shared();
    let (arm, setup) = shipped_bravo7();
    assert_eq!(setup.joint_device_ids, vec![7, 6, 5, 4, 3, 2]);
    let model = Model::new(&setup.nominal).unwrap();
    let limits = setup.limits.clone();
    let t_vehicle_base = mavarm::config::to_model::mount_pose(&arm);
    for f in FILES {
        let s = Scenario::load(&scenario_path(f)).unwrap();
        s.joint_targets(&model, &t_vehicle_base, &limits)
            .unwrap_or_else(|e| panic!("{f}: {e}"));
    }
    let mut s = Scenario::load(&scenario_path("contact.toml")).unwrap();
    s.duration_s = Some(3.0);
    let mut base = s.vehicle_base(t_vehicle_base).unwrap();
    let out = run_offline(&s, &setup, &mut base, &OfflineOptions::default()).unwrap();
    let last = out.samples.last().unwrap();
    assert!(
        last.position_error_m().unwrap() < 0.1,
        "tracking error {:?}",
        last.position_error_m()
    );
}

/// The sim-only run is the runtime's cycle (`mavarm::runtime::run`): every cycle on the
/// scenario's grid is read, controlled and written, none missed; and a device's
/// over-temperature flag, polled with its health, is a fault the supervisor answers with the
/// safe mode until the flag clears, then control resumes.
#[test]
fn the_sim_only_run_is_the_runtime_cycle_with_its_supervisor() {
    let _rt = crate::realtime::shared();
    let (arm, setup) = shipped_bravo7();
    let text = std::fs::read_to_string(scenario_path("faults.toml")).unwrap();
    let hot = text.replace("start_s = 16.0\nend_s = 18.0", "start_s = 0.9\nend_s = 1.4");
    assert_ne!(hot, text, "the over-temperature event moved to 0.9-1.4 s");
    let run = |text: &str| {
        let mut s = Scenario::parse(text).unwrap();
        s.duration_s = Some(3.0);
        let mut base = s
            .vehicle_base(mavarm::config::to_model::mount_pose(&arm))
            .unwrap();
        run_offline(&s, &setup, &mut base, &OfflineOptions::default()).unwrap()
    };
    let calm = run(&text);
    let st = calm.cycle;
    assert_eq!(st.cycles, 600, "3 s at 200 Hz: {st:?}");
    assert_eq!(st.controlled_cycles, st.cycles, "{st:?}");
    assert_eq!((st.faults, st.safe_cycles, st.deadline_misses), (0, 0, 0));
    let out = run(&hot);
    let st = out.cycle;
    assert_eq!(st.faults, 1, "{st:?}");
    // seen at the 1 s health poll, cleared at the 2 s one (then a few clean cycles)
    assert!(
        (180..=260).contains(&st.safe_cycles),
        "{} cycles in the safe mode",
        st.safe_cycles
    );
    assert!(st.controlled_cycles + st.safe_cycles <= st.cycles, "{st:?}");
    assert!(
        st.controlled_cycles >= st.cycles - 260,
        "control resumed after the fault: {st:?}"
    );
}

/// The sim-only runner's joint limits are the ones `mavarm run` resolves from the same arm
/// file (through config/sitl-udp.toml): the velocity limits with the rest, so that its limiter
/// clamps where the runtime's does.
#[test]
fn the_sim_only_runner_limits_the_joints_as_the_runtime_does() {
    let (_, setup) = shipped_bravo7();
    let cfg = mavarm::config::Config::load(&repo_path("config/sitl-udp.toml")).unwrap();
    let runtime = cfg.joint_map.model_limits();
    assert_eq!(setup.limits.len(), cfg.joint_map.dof());
    for (k, l) in setup.limits.iter().enumerate() {
        assert_eq!(*l, runtime[k], "joint {k}");
        assert!(
            l.has_velocity_limits && l.max_velocity > 0.0,
            "joint {k}: {l:?}"
        );
    }
}

/// Station keeping on the same seed with the vehicle's motion given to the controller as
/// `mavarm run` gives it, with only its pose (the model's moving-base terms off), and with
/// nothing (the world-fixed target rides with the vehicle): the pose is what holds the tool
/// in the world, to about a millimetre against tens of millimetres.
#[test]
fn station_keeping_holds_the_tool_in_the_world_only_with_the_vehicle_motion() {
    use mavarm_sitl::demo::{run_offline_report, DemoOptions};
    use mavarm_sitl::scenario::VehicleCompensation;
    let _rt = crate::realtime::shared();
    let scn = Scenario::load(&scenario_path("station_keeping.toml")).unwrap();
    let arm = mavarm::config::ArmFile::load(&repo_path("config/arms/bravo7.toml")).unwrap();
    let mut opts = DemoOptions::new(std::env::temp_dir().join("unused-link"));
    opts.seconds = Some(14.0);
    let mut hold_rms_mm = |c: VehicleCompensation| {
        opts.compensation = c;
        let r = run_offline_report(&scn, &arm, &opts).unwrap();
        let p = r
            .phases
            .iter()
            .find(|p| p.phase == "station_keep")
            .expect("the hold phase");
        1e3 * p.position_rms_error_m.expect("a position target")
    };
    let full = hold_rms_mm(VehicleCompensation::Full);
    let kinematic = hold_rms_mm(VehicleCompensation::Kinematic);
    let off = hold_rms_mm(VehicleCompensation::Off);
    println!(
        "station keeping, RMS: full {full:.2} mm, pose only {kinematic:.2} mm, off {off:.2} mm"
    );
    assert!(full < 2.0, "held in the world: {full} mm");
    assert!(kinematic < 2.0, "the pose alone holds it: {kinematic} mm");
    assert!(
        off > 10.0 * full,
        "without the vehicle's pose it rides the waves: {off} vs {full} mm"
    );
}

/// The sim-only runner's UDP timing (`demo --offline --read-latency-cycles 1
/// --read-after-command-ms`). A Bravo's UDP port answers a datagram's requests after its
/// commands, so the current each cycle reads is that of the command the previous cycle wrote
/// (lag 1), as the live bus reads it; read at the previous cycle's instant instead (the
/// runner's plain latency), it is the one of the cycle before (lag 2). Each run's measured
/// torques are fitted to the commanded ones at both lags; the better lag must be the UDP
/// port's, by far. A delay that is not below the period, or without the latency, is refused by
/// name.
#[test]
fn read_after_the_command_the_current_is_that_commands() {
    let _rt = crate::realtime::shared();
    let mut s = Scenario::load(&scenario_path("contact.toml")).unwrap();
    s.duration_s = Some(2.0);
    let run = |after_s: f64| {
        let opts = OfflineOptions {
            controller: mavarm_sitl::demo::ControllerKind::Smc,
            read_latency_cycles: 1,
            read_after_command_s: after_s,
            ..OfflineOptions::default()
        };
        let out = run_offline(&s, &bravo_setup(), &mut waves(), &opts).unwrap();
        let tr = &out.smc_trace;
        assert!(tr.len() > 300, "{} cycles traced", tr.len());
        // the residual of the measured torque against the command `lag` cycles before it
        let misfit = |lag: usize| {
            let (mut e, mut m) = (0.0, 0.0);
            for k in lag..tr.len() {
                for j in 0..tr[k].n {
                    let d = tr[k].torque_measured_nm[j] - tr[k - lag].torque_applied_nm[j];
                    e += d * d;
                    m += tr[k].torque_measured_nm[j].powi(2);
                }
            }
            (e / m).sqrt()
        };
        (misfit(1), misfit(2))
    };
    let (udp1, udp2) = run(0.0025);
    let (plain1, plain2) = run(0.0);
    println!(
        "after the command: lag 1 {udp1:.4}, lag 2 {udp2:.4}; before it: {plain1:.4}, {plain2:.4}"
    );
    assert!(udp1 < 0.5 * udp2, "{udp1} at lag 1 against {udp2}");
    assert!(plain2 < 0.5 * plain1, "{plain2} at lag 2 against {plain1}");
    for (after_s, latency) in [(0.005, 1), (0.0025, 0), (f64::NAN, 1)] {
        let opts = OfflineOptions {
            read_latency_cycles: latency,
            read_after_command_s: after_s,
            ..OfflineOptions::default()
        };
        match run_offline(&s, &bravo_setup(), &mut waves(), &opts) {
            Err(ScenarioError::Invalid { field, .. }) => assert_eq!(field, "read_after_command_s"),
            other => panic!("{after_s} s at latency {latency}: {:?}", other.map(|_| ())),
        }
    }
}
