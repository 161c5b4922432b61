//! The sensorless force estimate against the simulated Bravo 7 in free motion: its joints stick
//! and slip (breakaway above the Coulomb level, as identified on a real arm) and its encoders
//! are quantised, which is what a current-based estimate has to live with.

use mavarm::control::observer::{EstimatorTerms, ForceConfig, ForceEstimator};
use mavarm::control::ForceSource;
use mavarm::model::{BaseMotion, Jacobian, JointMatrix, Model, Terms, MAX_DOF};
use mavarm_sitl::io::DeviceMode;
use mavarm_sitl::plant::{FixedBase, Plant, PlantConfig};
use mavarm_sitl::scenario::SimSetup;
use nalgebra::Vector3;

/// RMS and peak of the force the estimator reads over 12 s of free motion, N: every joint
/// tracks a 0.15 rad sinusoid of its own phase (up to 0.24 rad/s, the approach's speeds, and a
/// reversal every 2 s) under a joint PD with the model's gravity and friction fed forward.
fn free_motion_force(setup: &SimSetup, cfg: ForceConfig) -> (f64, f64) {
    let params = setup.nominal.clone();
    let model = Model::new(&params).unwrap();
    let mut ws = model.workspace();
    let mut pc = PlantConfig::new(params.clone(), setup.actuators.clone());
    let q0 = [std::f64::consts::PI, 2.4, 1.0, 0.0, 2.6, 0.0];
    pc.q0 = q0.to_vec();
    pc.seed = 3;
    let g = Vector3::new(0.0, 0.0, -9.80665);
    let mut plant = Plant::new(pc).unwrap();
    let ids: Vec<u8> = (1..=6).collect();
    let mut sim = plant.make_sim_arm(&ids, None).unwrap();
    let mut base = FixedBase::with_gravity(g);
    let bm = BaseMotion::fixed(g);
    let mut est = ForceEstimator::new(&model, cfg);
    let (mut m, mut jac) = (JointMatrix::zeros(), Jacobian::zeros());
    let no_friction = Terms {
        friction: false,
        ..Terms::all()
    };
    let (mut sum, mut peak, mut count) = (0.0, 0.0f64, 0);
    let dt = 0.005;
    for k in 0..2400 {
        let t = k as f64 * dt;
        let q: Vec<f64> = sim.devices.iter().map(|d| d.position).collect();
        let qd: Vec<f64> = sim.devices.iter().map(|d| d.velocity).collect();
        let tau: Vec<f64> = sim
            .devices
            .iter()
            .zip(&setup.actuators)
            .map(|(d, a)| d.current_a * a.torque_per_amp_nm_per_a)
            .collect();
        let (mut h, mut h_nf) = ([0.0; MAX_DOF], [0.0; MAX_DOF]);
        model
            .mass_matrix(&q, Terms::all(), &mut ws, &mut m)
            .unwrap();
        model
            .bias(&q, &qd, &bm, Terms::all(), &mut ws, &mut h[..6])
            .unwrap();
        model
            .bias(&q, &qd, &bm, no_friction, &mut ws, &mut h_nf[..6])
            .unwrap();
        model.tool_jacobian(&q, &mut ws, &mut jac).unwrap();
        let terms = EstimatorTerms {
            mass: &m,
            bias: &h[..6],
            bias_no_friction: &h_nf[..6],
            jacobian: &jac,
        };
        let (f, _) = est.update(&terms, &qd, &tau, None, dt);
        if k >= 200 {
            sum += f.norm_squared();
            peak = peak.max(f.norm());
            count += 1;
        }
        for (i, d) in sim.devices.iter_mut().enumerate() {
            let w = std::f64::consts::TAU / 4.0;
            let ph = i as f64;
            let q_ref = q0[i] + 0.15 * ((w * t + ph).sin() - ph.sin());
            let qd_ref = 0.15 * w * (w * t + ph).cos();
            let j = &params.joints[i];
            let friction = |v: f64| j.friction_viscous * v + j.friction_coulomb * (v / 0.01).tanh();
            let cmd = h_nf[i] + friction(qd_ref) + 300.0 * (q_ref - q[i]) + 10.0 * (qd_ref - qd[i]);
            d.mode = DeviceMode::Torque(cmd);
        }
        for _ in 0..10 {
            plant.step(&mut sim, &mut base).unwrap();
        }
    }
    ((sum / count as f64).sqrt(), peak)
}

/// Nothing touches the arm, so every newton read is an error. Without the stiction rule the
/// momentum observer reads the friction of each stuck joint (at every reversal) as a force;
/// with it (the default) the phantom force drops by a factor of several.
#[test]
fn the_observer_reads_little_force_in_free_motion_on_the_stick_slip_arm() {
    let arm =
        mavarm::config::ArmFile::load(&crate::plant_common::repo_path("config/arms/bravo7.toml"))
            .unwrap();
    let setup = SimSetup::from_arm(&arm, 1025.0).unwrap();
    let fs = setup.identified_static_friction_nm;
    assert!(fs[..6].iter().all(|&f| f > 10.0), "{fs:?}");
    let with = ForceConfig {
        static_friction_nm: fs,
        ..ForceConfig::sensorless(ForceSource::Observer)
    };
    let (rms, peak) = free_motion_force(&setup, with);
    let (rms_off, peak_off) = free_motion_force(
        &setup,
        ForceConfig {
            stiction_hold: false,
            ..with
        },
    );
    assert!(
        rms < 2.0 && peak < 6.0,
        "with the rule: RMS {rms:.2} N, peak {peak:.2} N"
    );
    assert!(
        rms_off > 4.0 * rms && peak_off > 20.0,
        "without it: RMS {rms_off:.2} N, peak {peak_off:.2} N (with: {rms:.2}, {peak:.2})"
    );
}
