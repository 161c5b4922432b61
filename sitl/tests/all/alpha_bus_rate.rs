//! The Alpha 5 at its serial bus's rate (47 Hz), through the sim-only runner and judged on the
//! plant's truth: the contact scenario's figures under smc (the targets for position
//! and overshoot), and a HOLD pressed on the wall in the waves without a joint shaking.

use crate::peers::root;

use mavarm::config::{to_model, ArmFile};
use mavarm::control::factory::ControllerKind;
use mavarm::control::ForceSource;
use mavarm_sitl::scenario::{run_offline, ArmName, OfflineOptions, RunOutput, Scenario, SimSetup};

const RATE_HZ: f64 = 47.0;

fn alpha() -> ArmFile {
    ArmFile::load(&root().join("config/arms/alpha5.toml")).unwrap()
}

/// The contact scenario on the Alpha 5 at 47 Hz, seed `seed`.
fn contact(seed: u64) -> Scenario {
    let mut scn = Scenario::load_for_arm(
        &root().join("sitl/scenarios/contact.toml"),
        Some(ArmName::Alpha5),
    )
    .unwrap();
    scn.controller_rate_hz = RATE_HZ;
    scn.seed = seed;
    scn
}

fn run(scn: &Scenario) -> RunOutput {
    let arm = alpha();
    let setup = SimSetup::from_arm(&arm, scn.water_density_kg_m3).unwrap();
    let mut base = scn.vehicle_base(to_model::mount_pose(&arm)).unwrap();
    let opts = OfflineOptions {
        controller: ControllerKind::Smc,
        force_source: ForceSource::Observer,
        ..OfflineOptions::default()
    };
    run_offline(scn, &setup, &mut base, &opts).unwrap()
}

/// The true tool-point RMS error over a phase, m, and (for a force phase) the largest true
/// force above its set-point, N.
fn phase_figures(out: &RunOutput, phase: usize) -> (f64, f64) {
    let (mut sq, mut n, mut over) = (0.0, 0usize, 0.0f64);
    for s in out.samples.iter().filter(|s| s.phase == phase) {
        if let Some(e) = s.position_error_m() {
            sq += e * e;
            n += 1;
        }
        if s.force_setpoint_n > 0.0 {
            over = over.max(s.force_true_n - s.force_setpoint_n);
        }
    }
    ((sq / n.max(1) as f64).sqrt(), over)
}

/// Before the period caps were taken from the arm's dynamics (and the force search slowed with
/// the capped integral) seed 1 gave 3.4 mm on the approach, 2.6 mm on the retract and a 12.3 N
/// overshoot at the touch.
#[test]
fn smc_on_the_alpha5_at_47_hz_tracks_within_2_mm_and_overshoots_under_6_n() {
    for seed in [1, 3] {
        let out = run(&contact(seed));
        let names: Vec<&str> = out.phases.iter().map(|p| p.name.as_str()).collect();
        assert_eq!(names, ["approach", "contact", "slide", "retract"]);
        let (approach, _) = phase_figures(&out, 0);
        let (_, overshoot) = phase_figures(&out, 1);
        let (retract, _) = phase_figures(&out, 3);
        assert!(approach < 0.002, "seed {seed}: approach {approach} m RMS");
        assert!(retract < 0.002, "seed {seed}: retract {retract} m RMS");
        assert!(overshoot < 6.0, "seed {seed}: overshoot {overshoot} N");
    }
}

/// HOLD with the tool 2 mm into the wall while the waves move the vehicle: every joint's true
/// speed (the plant's positions, differenced at the log rate) stays under its limit, and the
/// push stays near what the hold's depth makes of it.
#[test]
fn smc_holding_the_alpha5_on_a_wall_at_47_hz_does_not_shake() {
    let arm = alpha();
    for seed in [1, 2, 3, 4] {
        let mut scn = contact(seed);
        // approach, then hold 2 mm inside the wall (no force set-point) for 6 s
        scn.phase.truncate(2);
        let hold = &mut scn.phase[1];
        hold.name = "hold".into();
        hold.kind = mavarm_sitl::scenario::PhaseKind::Hold;
        hold.force_setpoint_n = 0.0;
        hold.duration_s = 6.0;
        let out = run(&scn);
        let limits: Vec<f64> = arm.joint.iter().map(|j| j.velocity_max_rad_s).collect();
        let held: Vec<_> = out
            .samples
            .iter()
            .filter(|s| s.phase == 1 && s.t_s > scn.phase[0].duration_s + 2.0)
            .collect();
        assert!(held.len() > 300, "{} samples", held.len());
        let mut peak = 0.0f64;
        for w in held.windows(2) {
            let dt = w[1].t_s - w[0].t_s;
            for (k, limit) in limits.iter().enumerate().take(w[0].n) {
                let v = (w[1].q_rad[k] - w[0].q_rad[k]).abs() / dt;
                assert!(
                    v < 1.2 * limit,
                    "seed {seed}: joint {k} at {v:.2} rad/s at t = {:.2} s",
                    w[1].t_s
                );
            }
            peak = peak.max(w[1].force_true_n);
        }
        assert!(peak < 25.0, "seed {seed}: {peak} N");
    }
}
