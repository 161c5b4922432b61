//! Free-motion calibration (`mavarm-sitl demo --calibrate`) on the contact scenario's arm: it
//! finds the seed's torque constants and friction, and the sensorless force estimate it
//! feeds is better for it, measured on the same seed with and without.

use crate::plant_common::*;
use mavarm::config::ArmFile;
use mavarm::control::ForceSource;
use mavarm_sitl::demo::{calibrate_offline, run_offline_report, DemoOptions};
use mavarm_sitl::report::Report;
use mavarm_sitl::scenario::{Scenario, SimSetup};

fn steady(r: &Report, phase: &str) -> (f64, f64) {
    let p = r
        .phases
        .iter()
        .find(|p| p.phase == phase)
        .unwrap_or_else(|| panic!("no phase {phase}"));
    (
        p.force_steady_rms_error_n.expect("a force phase"),
        p.force_estimate_steady_rms_error_n.expect("an estimate"),
    )
}

#[test]
fn calibration_finds_the_seeds_arm_and_the_observer_reads_the_contact_better_for_it() {
    let _rt = crate::realtime::shared();
    let scn = Scenario::load(&scenario_path("contact.toml")).unwrap();
    let arm = ArmFile::load(&repo_path("config/arms/bravo7.toml")).unwrap();
    let cal = calibrate_offline(&scn, &arm, None).unwrap();

    // What the simulator drew for this seed, beside what the calibration found.
    let setup = SimSetup::from_arm(&arm, scn.water_density_kg_m3).unwrap();
    let (truth, true_acts) = scn
        .mismatch
        .apply(&setup.nominal, &setup.actuators, scn.seed);
    assert_eq!(
        cal.joint.len(),
        6,
        "every joint of the Bravo 7 moved enough"
    );
    let (mut err_nominal, mut err_fit) = (0.0, 0.0);
    for (k, (j, e)) in setup.nominal.joints.iter().zip(&cal.joint).enumerate() {
        assert_eq!(e.name, j.name);
        let t = &truth.joints[k];
        let kt_true =
            true_acts[k].torque_per_amp_nm_per_a / setup.actuators[k].torque_per_amp_nm_per_a;
        // The regression sees the friction through the current (κ and the links' weights share
        // what the currents cannot tell apart, see control::calibrate): what it must get right
        // is the friction over κ, the share of the measured torque it explains.
        let kf = e.torque_constant_scale;
        err_nominal += (j.friction_coulomb - t.friction_coulomb / kt_true).abs()
            + 0.1 * (j.friction_viscous - t.friction_viscous / kt_true).abs();
        err_fit += (e.friction_coulomb_nm / kf - t.friction_coulomb / kt_true).abs()
            + 0.1 * (e.friction_viscous_nm_s_per_rad / kf - t.friction_viscous / kt_true).abs();
        assert!(
            e.rms_after_nm < 0.5 * e.rms_before_nm,
            "{}: the fit explains the free-motion torque ({} -> {} N·m)",
            e.name,
            e.rms_before_nm,
            e.rms_after_nm
        );
        // κ itself is only asked to land near the truth on the shoulder, the joint with the
        // most gravity load to tell it by.
        if j.name == "F" {
            assert!(
                (e.torque_constant_scale - kt_true).abs() < 0.1,
                "F: κ {} against the true {kt_true}",
                e.torque_constant_scale
            );
        }
    }
    assert!(
        err_fit < 0.5 * err_nominal,
        "the calibrated friction is nearer the seed's arm than the arm file's: {err_fit} vs {err_nominal}"
    );

    // The same seed, the sensorless observer, without and with the calibration.
    let mut opts = DemoOptions::new(std::env::temp_dir().join("unused-link"));
    opts.force_source = ForceSource::Observer;
    opts.seconds = Some(14.0);
    let plain = run_offline_report(&scn, &arm, &opts).unwrap();
    opts.calibration = Some(cal);
    let calibrated = run_offline_report(&scn, &arm, &opts).unwrap();
    let (mut sum_plain, mut sum_cal) = (0.0, 0.0);
    for phase in ["contact", "slide"] {
        let (f0, e0) = steady(&plain, phase);
        let (f1, e1) = steady(&calibrated, phase);
        println!("{phase}: force error {f0:.2} -> {f1:.2} N, estimate error {e0:.2} -> {e1:.2} N");
        assert!(
            f1 < f0 && e1 < e0,
            "{phase}: calibrated {f1}/{e1} against {f0}/{e0}"
        );
        sum_plain += f0;
        sum_cal += f1;
    }
    assert!(
        sum_cal < 0.8 * sum_plain,
        "the calibration takes a fifth or more off the steady force error: {sum_cal} vs {sum_plain}"
    );
}

/// The calibration serves the wrist sensor's force loop too: on seed 3 of the contact scenario
/// the arm file's friction leaves the joints' stick/slip to the loop (the force hunts between
/// about 4 and 16 N); with the calibrated friction compensated the steady error falls by more
/// than half and the first touch stays under 15 N.
#[test]
fn with_the_wrist_sensor_the_calibrated_friction_stops_the_force_hunting() {
    let _rt = crate::realtime::shared();
    let (scn, arm, cal, mut opts) = seeded(3, ForceSource::Sensor);
    let plain = run_offline_report(&scn, &arm, &opts).unwrap();
    opts.calibration = Some(cal);
    let calibrated = run_offline_report(&scn, &arm, &opts).unwrap();
    let peak = |r: &Report| {
        r.phases
            .iter()
            .find(|p| p.phase == "contact")
            .and_then(|p| p.force_overshoot_n)
            .expect("the contact phase's overshoot")
            + 10.0
    };
    for phase in ["contact", "slide"] {
        let (f0, _) = steady(&plain, phase);
        let (f1, _) = steady(&calibrated, phase);
        println!("{phase}: sensor force error {f0:.2} -> {f1:.2} N");
        assert!(f1 < 0.5 * f0, "{phase}: calibrated {f1} against {f0}");
    }
    println!(
        "contact peak {:.1} -> {:.1} N",
        peak(&plain),
        peak(&calibrated)
    );
    assert!(peak(&calibrated) < 15.0, "peak {}", peak(&calibrated));
}

/// The joints' stiction against the wrist sensor's loop, on the contact scenario's seed with
/// its calibration: compensated at the Coulomb level alone, a stuck joint waits for the
/// error to build the rest of its breakaway torque and then slips, and each slip is a jolt
/// in the force; given its breakaway torque when the reference moves it, the steady force
/// error is about halved, under 0.3 N in both contact phases.
#[test]
fn the_breakaway_compensation_halves_the_wrist_sensor_loops_error() {
    let _rt = crate::realtime::shared();
    let (scn, arm, mut opts) = calibrated_with_the_sensor();
    let with = run_offline_report(&scn, &arm, &opts).unwrap();
    opts.params = vec![("SMC_BREAKAWAY", 0.0)];
    let without = run_offline_report(&scn, &arm, &opts).unwrap();
    let (mut sum_with, mut sum_without) = (0.0, 0.0);
    for phase in ["contact", "slide"] {
        let (f1, _) = steady(&with, phase);
        let (f0, _) = steady(&without, phase);
        println!("{phase}: sensor force error {f0:.2} (Coulomb only) -> {f1:.2} N (breakaway)");
        assert!(f1 < 0.3, "{phase}: {f1} N with the breakaway compensated");
        sum_with += f1;
        sum_without += f0;
    }
    assert!(
        sum_with < 0.7 * sum_without,
        "{sum_with} against {sum_without} without"
    );
}

/// The offline runner with the Bravo's UDP bus's one cycle of read latency
/// (`--read-latency-cycles 1`: each cycle gets the joints and the wrist sensor as they were a
/// cycle before) on the contact scenario's seed, calibrated, with the wrist sensor. A stuck
/// joint given its breakaway torque in every cycle it reads as stuck gets it again while it is
/// already slipping, and the late readings cost the force loop (`SMC_BREAKAWAY` 2); given it
/// every other cycle, as smc does where the readings come late (the default, 1), the loop
/// holds the force as it does with fresh readings.
#[test]
fn a_cycle_of_read_latency_costs_the_force_loop_unless_the_breakaway_is_pulsed() {
    let _rt = crate::realtime::shared();
    let (scn, arm, mut opts) = calibrated_with_the_sensor();
    let fresh = run_offline_report(&scn, &arm, &opts).unwrap();
    opts.read_latency_cycles = 1;
    let pulsed = run_offline_report(&scn, &arm, &opts).unwrap();
    opts.params.push(("SMC_BREAKAWAY", 2.0));
    let every = run_offline_report(&scn, &arm, &opts).unwrap();
    for phase in ["contact", "slide"] {
        let (f0, _) = steady(&fresh, phase);
        let (fp, _) = steady(&pulsed, phase);
        let (fe, _) = steady(&every, phase);
        println!(
            "{phase}: sensor force error {f0:.2} (read at the cycle), a cycle late {fp:.2} \
             (breakaway pulsed) and {fe:.2} N (in every cycle)"
        );
        assert!(
            fe > 1.15 * fp,
            "{phase}: {fe} in every cycle against {fp} pulsed"
        );
        assert!(
            fp < 1.4 * f0 && fp < 0.35,
            "{phase}: {fp} pulsed, a cycle late, against {f0}"
        );
    }
}

/// Sensorless, on the contact scenario in calm water (seeds 1-3, calibrated, a cycle late as
/// over UDP). Pressed on the wall with no waves to break them loose, the joints that carry the
/// normal force stick for long stretches, and an estimate held by the stiction rule is then the
/// last force the joints showed; a force integral that ran on it at its contact gain moved the
/// reference millimetres into or out of the wall while the arm crept along the joints that
/// still moved (in the waves, on seed 4, the true force swung to 5 and 17 N while the estimate
/// held 10). Two remedies, each checked against the run without it:
/// - on the bare estimate (`FORCE_SPRING` 0), the integral run at a fifth of its rate while the
///   estimate cannot see (`FORCE_BLIND`, 0.2 by default): the steady errors of the three seeds
///   add up to a fifth less or better;
/// - the contact spring (`FORCE_SPRING` 1, the default), which carries the estimate on through
///   the tool's motion against the wall while the joints stick: the force's steady errors add
///   up to a fifth less or better again, the estimate's to a quarter less.
///
/// With the spring, this runner no longer shows a gain from the slowed integral (0.70 against
/// 1.30 N in contact with the UDP port's timing, calm, seeds 1-6, with `FORCE_BLIND=1`); live
/// over UDP it still does (seeds 1-12 in waves 0.67 / 0.70 against 0.83 / 0.66 N in contact /
/// sliding, calm seeds 1-6 1.00 / 0.68 against 1.07 / 1.10 N), so the default stays.
#[test]
fn a_blind_estimate_slows_the_force_integral_and_the_contact_spring_carries_it() {
    let _rt = crate::realtime::shared();
    let (mut slowed, mut full, mut spring, mut spring_est, mut bare_est) =
        (0.0, 0.0, 0.0, 0.0, 0.0);
    for seed in 1..=3 {
        let (mut scn, arm, cal, mut opts) = seeded(seed, ForceSource::Observer);
        scn.vehicle
            .insert("significant_height_m".into(), toml::Value::Float(0.0));
        scn.vehicle
            .insert("drift_amplitude_m".into(), toml::Value::Float(0.0));
        opts.calibration = Some(cal);
        opts.read_latency_cycles = 1;
        let with_spring = run_offline_report(&scn, &arm, &opts).unwrap();
        opts.params.push(("FORCE_SPRING", 0.0));
        let bare = run_offline_report(&scn, &arm, &opts).unwrap();
        opts.params.push(("FORCE_BLIND", 1.0));
        let bare_full = run_offline_report(&scn, &arm, &opts).unwrap();
        for phase in ["contact", "slide"] {
            let (fw, ew) = steady(&with_spring, phase);
            let (fs, es) = steady(&bare, phase);
            let (ff, _) = steady(&bare_full, phase);
            println!(
                "seed {seed} calm {phase}: observer force error {fw:.2} N with the spring \
                 (estimate {ew:.2}); without it {fs:.2} N slowed while blind (estimate \
                 {es:.2}), {ff:.2} N not"
            );
            spring += fw;
            spring_est += ew;
            slowed += fs;
            bare_est += es;
            full += ff;
        }
    }
    assert!(slowed < 0.8 * full, "{slowed} slowed against {full}");
    assert!(
        spring < 0.8 * slowed,
        "{spring} with the spring against {slowed}"
    );
    assert!(
        spring_est < 0.75 * bare_est,
        "the estimate {spring_est} off with the spring against {bare_est}"
    );
}

/// The contact scenario as it is (seed 1), the shipped Bravo 7, and the demo's options for
/// 14 s with the wrist sensor and the seed's calibration.
fn calibrated_with_the_sensor() -> (Scenario, ArmFile, DemoOptions) {
    let (scn, arm, cal, mut opts) = seeded(1, ForceSource::Sensor);
    opts.calibration = Some(cal);
    (scn, arm, opts)
}

/// The contact scenario with `seed`, the shipped Bravo 7, the seed's calibration, and the
/// demo's options for 14 s with `source` (no calibration in them yet).
fn seeded(
    seed: u64,
    source: ForceSource,
) -> (
    Scenario,
    ArmFile,
    mavarm::config::CalibrationFile,
    DemoOptions,
) {
    let scn = contact_seeded(seed);
    let arm = ArmFile::load(&repo_path("config/arms/bravo7.toml")).unwrap();
    let cal = calibrate_offline(&scn, &arm, None).unwrap();
    let mut opts = DemoOptions::new(std::env::temp_dir().join("unused-link"));
    opts.force_source = source;
    opts.seconds = Some(14.0);
    (scn, arm, cal, opts)
}

/// The contact scenario with `seed` (the shipped one when it has that seed).
fn contact_seeded(seed: u64) -> Scenario {
    let shipped = Scenario::load(&scenario_path("contact.toml")).unwrap();
    if shipped.seed == seed {
        return shipped;
    }
    let text = std::fs::read_to_string(scenario_path("contact.toml")).unwrap();
    let line = format!("seed = {seed}");
    let seeded: String = text
        .lines()
        .map(|l| {
            if l.starts_with("seed = ") {
                line.as_str()
            } else {
                l
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    assert_ne!(seeded.trim_end(), text.trim_end());
    let path = std::env::temp_dir().join(format!(
        "mavarm-contact-seed{seed}-{}.toml",
        std::process::id()
    ));
    std::fs::write(&path, seeded).unwrap();
    let scn = Scenario::load(&path).unwrap();
    let _ = std::fs::remove_file(&path);
    assert_eq!(scn.seed, seed);
    scn
}
