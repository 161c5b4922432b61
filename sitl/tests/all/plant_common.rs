//! Shared helpers of the plant tests: a Bravo-7-like arm (the model's sample geometry with the
//! config's joint names and actuator constants), its mount and a test vehicle.
#![allow(dead_code)]

use mavarm::model::{sample, ModelParams};
use mavarm_sitl::plant::{ActuatorSpec, JawSpec, SinusoidalVehicle};
use mavarm_sitl::scenario::SimSetup;
use nalgebra::{Isometry3, Translation3, UnitQuaternion};

pub const NAMES: [&str; 6] = ["G", "F", "E", "D", "C", "B"];

/// The joint friction identified on a real Bravo 7 (as config/arms/bravo7.toml has it; source
/// in shared/reference/README.md): Coulomb N·m, viscous N·m·s/rad, static N·m (400 mA).
pub const BRAVO_COULOMB_NM: [f64; 6] = [5.88, 6.82, 7.29, 6.59, 7.14, 6.94];
pub const BRAVO_VISCOUS_NM_S: [f64; 6] = [34.4, 27.3, 14.8, 11.4, 15.7, 18.3];
pub const BRAVO_STATIC_NM: [f64; 6] = [10.656, 10.656, 10.32, 10.32, 10.32, 10.032];

pub fn bravo_params() -> ModelParams {
    let mut p = sample::bravo_like();
    for (k, (j, n)) in p.joints.iter_mut().zip(NAMES).enumerate() {
        j.name = n.to_string();
        j.friction_viscous = BRAVO_VISCOUS_NM_S[k];
        j.friction_coulomb = BRAVO_COULOMB_NM[k];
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
        .map(|k| {
            ActuatorSpec::new(
                kt[k],
                120.0,
                0.8,
                imax[k],
                effort[k],
                lim[k],
                BRAVO_STATIC_NM[k],
            )
        })
        .collect()
}

pub fn bravo_setup() -> SimSetup {
    SimSetup {
        nominal: bravo_params(),
        actuators: bravo_actuators(),
        // the arm file's 0.5 rad/s on every joint
        limits: bravo_actuators()
            .iter()
            .map(|a| a.limits().with_velocity(0.5))
            .collect(),
        jaw: Some(JawSpec::new(0.0, 0.01, 1.0)),
        joint_device_ids: vec![7, 6, 5, 4, 3, 2],
        jaw_device_id: Some(1),
        identified_static_friction_nm: {
            let mut s = [0.0; mavarm::model::MAX_DOF];
            s[..6].copy_from_slice(&BRAVO_STATIC_NM);
            s
        },
        uncalibrated: None,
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

/// A path from the repository's root.
pub fn repo_path(rel: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(rel)
}
