//! The built-in hold controller on the true (mismatched) plant in water, through the devices'
//! current mode and the delayed, quantised sensors.

mod plant_common;

use mavarm::model::Terms;
use mavarm_sitl::hold::HoldController;
use mavarm_sitl::io::DeviceMode;
use mavarm_sitl::plant::{BaseMotionSource, FixedBase, Plant, PlantConfig};
use mavarm_sitl::scenario::{Draw, Mismatch};
use nalgebra::Vector3;
use plant_common::*;

fn hold_run(base: &mut dyn BaseMotionSource, seconds: f64) -> (Vec<f64>, Vec<f64>, [f64; 6], f64) {
    let nominal = bravo_params();
    let acts = bravo_actuators();
    let mismatch = Mismatch {
        mass_scale: Draw::Range([0.8, 1.2]),
        inertia_scale: Draw::Range([0.8, 1.2]),
        volume_scale: Draw::Range([0.8, 1.2]),
        friction_scale: Draw::Range([0.8, 1.2]),
        drag_coefficient_scale: Draw::Range([0.8, 1.2]),
        ..Mismatch::default()
    };
    let (true_params, true_acts) = mismatch.apply(&nominal, &acts, 11);
    assert_ne!(true_params, nominal);
    let q0 = vec![std::f64::consts::PI, 2.4, 1.0, 0.0, 2.6, 0.0];
    let target = [3.3, 2.1, 1.4, 0.3, 2.3, 0.4];
    let mut cfg = PlantConfig::new(true_params, true_acts);
    cfg.terms = Terms::all();
    cfg.q0 = q0.clone();
    let mut plant = Plant::new(cfg).unwrap();
    let mut arm = plant.make_sim_arm(&[7, 6, 5, 4, 3, 2], None).unwrap();
    let mut hold = HoldController::new(&nominal, &acts, &q0, None).unwrap();
    let steps = (seconds / plant.dt_s()).round() as usize;
    let mut max_current: f64 = 0.0;
    for s in 0..steps {
        if s % 10 == 0 {
            // 200 Hz controller on the measured state
            let q: Vec<f64> = arm.devices.iter().map(|d| d.position).collect();
            let qd: Vec<f64> = arm.devices.iter().map(|d| d.velocity).collect();
            let i = hold.currents(plant.time_s(), &q, &qd, &target);
            for k in 0..6 {
                arm.devices[k].mode = DeviceMode::Current(i[k]);
                max_current = max_current.max(i[k].abs() / acts[k].current_max_a);
            }
        }
        plant.step(&mut arm, base).unwrap();
    }
    (plant.q().to_vec(), plant.qd().to_vec(), target, max_current)
}

#[test]
fn hold_reaches_and_keeps_a_joint_target_in_water_with_mismatch() {
    let mut base = FixedBase::with_gravity(Vector3::new(0.0, 0.0, -9.80665));
    let (q, qd, target, imax) = hold_run(&mut base, 5.0);
    for k in 0..6 {
        assert!(
            (q[k] - target[k]).abs() < 0.01,
            "joint {k}: q = {} target {}",
            q[k],
            target[k]
        );
        assert!(qd[k].abs() < 0.02, "joint {k} still moving: {}", qd[k]);
    }
    assert!(imax <= 1.0 + 1e-12);
}

#[test]
fn hold_keeps_the_target_while_the_vehicle_heaves_and_pitches() {
    let (q, _, target, _) = hold_run(&mut waves(), 6.0);
    for k in 0..6 {
        assert!(
            (q[k] - target[k]).abs() < 0.03,
            "joint {k}: q = {} target {}",
            q[k],
            target[k]
        );
    }
}
