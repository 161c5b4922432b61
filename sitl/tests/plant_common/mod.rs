//! Shared helpers of the plant tests: a Bravo-7-like arm (the model's sample geometry with the
//! config's joint names and actuator constants), its mount and a test vehicle.
#![allow(dead_code)]

use mavarm::model::{sample, ModelParams};
use mavarm_sitl::plant::{ActuatorSpec, JawSpec, SinusoidalVehicle};
use mavarm_sitl::scenario::SimSetup;
use nalgebra::{Isometry3, Translation3, UnitQuaternion};

pub const NAMES: [&str; 6] = ["G", "F", "E", "D", "C", "B"];

pub fn bravo_params() -> ModelParams {
    let mut p = sample::bravo_like();
    for (j, n) in p.joints.iter_mut().zip(NAMES) {
        j.name = n.to_string();
        j.friction_viscous = 2.0;
        j.friction_coulomb = 0.8;
    }
    p.water.density_kg_m3 = mavarm::model::SEA_WATER_DENSITY_KG_M3;
    p
}

pub fn bravo_actuators() -> Vec<ActuatorSpec> {
    let lim = [
        None,
        Some((0.0, 3.2)),
        Some((0.0, 3.2)),
        None,
        Some((0.0, 3.2)),
        None,
    ];
    let kt = [0.222, 0.222, 0.215, 0.215, 0.215, 0.209];
    let effort = [40.0, 40.0, 40.0, 20.0, 20.0, 20.0];
    let imax = [2.0, 2.0, 2.0, 1.0, 1.0, 1.0];
    (0..6)
        .map(|k| ActuatorSpec::new(kt[k], 120.0, 0.8, imax[k], effort[k], lim[k], 1.04))
        .collect()
}

pub fn bravo_setup() -> SimSetup {
    SimSetup {
        nominal: bravo_params(),
        actuators: bravo_actuators(),
        jaw: Some(JawSpec::new(0.0, 0.01, 1.0)),
        joint_device_ids: vec![7, 6, 5, 4, 3, 2],
        jaw_device_id: Some(1),
    }
}

/// The Bravo 7 config's default mount: base 0.25 m forward, 0.2 m down, z up (roll π).
pub fn mount() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.25, 0.0, 0.2),
        UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
    )
}

pub fn waves() -> SinusoidalVehicle {
    SinusoidalVehicle::new(mount(), 0.05, 6.0, 0.03, 8.0)
}

pub fn scenario_path(name: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("scenarios")
        .join(name)
}
