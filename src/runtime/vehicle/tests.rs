use super::*;
use crate::link::dialect::{self as d, MavMessage};
use nalgebra::{Translation3, UnitQuaternion};
use std::time::Instant;

fn mount_only(r: UnitQuaternion<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::identity(), r)
}

fn attitude(r: f32, p: f32, y: f32) -> MavMessage {
    MavMessage::ATTITUDE(d::ATTITUDE_DATA {
        time_boot_ms: 0,
        roll: r,
        pitch: p,
        yaw: y,
        rollspeed: 0.1,
        pitchspeed: -0.2,
        yawspeed: 0.0,
    })
}

#[test]
fn level_vehicle_gives_the_mounted_gravity() {
    let mut m = VehicleMotion::default();
    assert!(m.fold(&attitude(0.0, 0.0, 1.0), Instant::now()));
    // base z up (mount roll pi): gravity along -z of the base
    let mount = UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0);
    let b = base_motion(&m, &mount_only(mount), &Vector3::zeros());
    assert!(
        (b.gravity - Vector3::new(0.0, 0.0, -STANDARD_GRAVITY_M_S2)).norm() < 1e-9,
        "{:?}",
        b.gravity
    );
    // rates turn with the mount: body (0.1, -0.2, 0) -> base (0.1, 0.2, 0)
    assert!(
        (b.omega - Vector3::new(0.1, 0.2, 0.0)).norm() < 1e-6,
        "{:?}",
        b.omega
    );
}

#[test]
fn rolled_vehicle_tilts_gravity_and_imu_gives_acceleration() {
    let mut m = VehicleMotion::default();
    let roll = 0.3_f32;
    m.fold(&attitude(roll, 0.0, 0.0), Instant::now());
    let mount = UnitQuaternion::identity();
    let g = base_motion(&m, &mount_only(mount), &Vector3::zeros()).gravity;
    // rolled right: gravity has a +y body component
    assert!(
        (g.y - STANDARD_GRAVITY_M_S2 * (roll as f64).sin()).abs() < 1e-6 && g.z > 0.0,
        "{g:?}"
    );
    // an IMU reading exactly -g (at rest) means zero linear acceleration
    let f = -g;
    m.fold(
        &MavMessage::HIGHRES_IMU(d::HIGHRES_IMU_DATA {
            xacc: f.x as f32,
            yacc: f.y as f32,
            zacc: f.z as f32,
            ..Default::default()
        }),
        Instant::now(),
    );
    assert!(
        base_motion(&m, &mount_only(mount), &Vector3::zeros())
            .linear_acceleration
            .norm()
            < 1e-5
    );
    assert_eq!((m.attitude_count, m.imu_count), (1, 1));
}

#[test]
fn a_level_vehicle_at_rest_gives_gravity_down_the_body_z() {
    let vm = VehicleMotion::default();
    let b = base_motion(&vm, &Isometry3::identity(), &Vector3::zeros());
    assert!((b.gravity - Vector3::new(0.0, 0.0, STANDARD_GRAVITY_M_S2)).norm() < 1e-12);
    assert_eq!(b.linear_acceleration, Vector3::zeros());
}

#[test]
fn the_lever_arm_terms_match_a_hand_computation() {
    // the base 0.5 m forward and 0.2 m down of the IMU, turned 90° about z (yaw)
    let r = Vector3::new(0.5, 0.0, 0.2);
    let rot = UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2);
    let mount = Isometry3::from_parts(Translation3::from(r), rot);
    // level, spinning at 2 rad/s about the body z, accelerating its spin at 3 rad/s², the
    // IMU reading exactly gravity's reaction (no linear acceleration at the IMU)
    let vm = VehicleMotion {
        omega_body: Vector3::new(0.0, 0.0, 2.0),
        specific_force_body: Some(Vector3::new(0.0, 0.0, -STANDARD_GRAVITY_M_S2)),
        velocity_ned: Some(Vector3::zeros()),
        ..VehicleMotion::default()
    };
    let dw = Vector3::new(0.0, 0.0, 3.0);
    let b = base_motion(&vm, &mount, &dw);
    // by hand, body frame: centripetal -ω² r_xy = (-2, 0, 0); tangential ω̇ × r = (0, 1.5, 0)
    let a_body = Vector3::new(-2.0, 1.5, 0.0);
    let v_body = Vector3::new(0.0, 1.0, 0.0); // ω × r = (0, 2·0.5, 0)
                                              // into the base frame (yawed +90°): body x -> base -y, body y -> base x
    let to_base = |v: Vector3<f64>| Vector3::new(v.y, -v.x, v.z);
    assert!(
        (b.linear_acceleration - to_base(a_body)).norm() < 1e-12,
        "{}",
        b.linear_acceleration
    );
    assert!((b.linear_velocity - to_base(v_body)).norm() < 1e-12);
    assert!((b.omega - Vector3::new(0.0, 0.0, 2.0)).norm() < 1e-12);
    assert!((b.domega - Vector3::new(0.0, 0.0, 3.0)).norm() < 1e-12);
    assert!((b.gravity - Vector3::new(0.0, 0.0, STANDARD_GRAVITY_M_S2)).norm() < 1e-12);
}
