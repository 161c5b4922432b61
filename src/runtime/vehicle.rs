//! The vehicle's motion (as the autopilot reports it, at the vehicle's IMU) turned into the
//! motion of the arm's base, for the model.
//!
//! The arm's base sits at `r` from the IMU (the mount offset, body frame), so its acceleration
//! is not the IMU's: `a_base = a_imu + ω̇ × r + ω × (ω × r)`, and its velocity
//! `v_base = v_imu + ω × r`. The IMU is taken at the body frame's origin (where ArduSub's
//! navigation reports the vehicle).

use nalgebra::{Isometry3, Vector3};

use crate::link::vehicle::VehicleMotion;
use crate::model::{BaseMotion, STANDARD_GRAVITY_M_S2};

/// The base's motion for the model, base frame. `t_body_base` is the mount (the base frame in
/// the vehicle's FRD body frame); `domega_body` the vehicle's angular acceleration, rad/s², FRD
/// (not measured by the autopilot: zero, or a filtered derivative of the rate).
///
/// Gravity comes from the attitude; the linear acceleration from the IMU's specific force
/// (`a = f + g`) when there is one, else zero; the velocity from LOCAL_POSITION_NED when there
/// is one, else zero.
pub fn base_motion(
    vm: &VehicleMotion,
    t_body_base: &Isometry3<f64>,
    domega_body: &Vector3<f64>,
) -> BaseMotion {
    let r_base_body = t_body_base.rotation.inverse();
    let r = t_body_base.translation.vector;
    let w = vm.omega_body;
    let g_body = vm.q_ned_body.inverse() * Vector3::new(0.0, 0.0, STANDARD_GRAVITY_M_S2);
    let a_imu = vm
        .specific_force_body
        .map(|f| f + g_body)
        .unwrap_or_else(Vector3::zeros);
    let v_imu = vm
        .velocity_ned
        .map(|v| vm.q_ned_body.inverse() * v)
        .unwrap_or_else(Vector3::zeros);
    let a_base = a_imu + domega_body.cross(&r) + w.cross(&w.cross(&r));
    let v_base = v_imu + w.cross(&r);
    BaseMotion {
        omega: r_base_body * w,
        domega: r_base_body * domega_body,
        linear_velocity: r_base_body * v_base,
        linear_acceleration: r_base_body * a_base,
        gravity: r_base_body * g_body,
        water_velocity: Vector3::zeros(),
    }
}

#[cfg(test)]
mod tests;
