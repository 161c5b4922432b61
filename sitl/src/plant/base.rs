//! Where the arm's base is and how it moves: the trait the plant samples each step, a base at
//! rest, and a sinusoidally heaving and pitching test vehicle.

use nalgebra::{Isometry3, UnitQuaternion, Vector3};

use mavarm::model::BaseMotion;

use super::GRAVITY_M_S2;

/// The base (vehicle) at one instant: its motion in the model's terms (base frame) and its pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaseSample {
    pub motion: BaseMotion,
    pub t_world_base: Isometry3<f64>,
}

/// Where the base motion comes from (the vehicle motion model, or a test source).
pub trait BaseMotionSource {
    fn sample(&mut self, t_s: f64) -> BaseSample;
}

impl<F: FnMut(f64) -> BaseSample> BaseMotionSource for F {
    fn sample(&mut self, t_s: f64) -> BaseSample {
        self(t_s)
    }
}

/// A base at rest in the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FixedBase {
    pub t_world_base: Isometry3<f64>,
    pub gravity_world: Vector3<f64>,
}

impl FixedBase {
    /// A base whose frame is the world's, gravity `gravity_base` in it.
    pub fn with_gravity(gravity_base: Vector3<f64>) -> Self {
        Self {
            t_world_base: Isometry3::identity(),
            gravity_world: gravity_base,
        }
    }
}

impl BaseMotionSource for FixedBase {
    fn sample(&mut self, _t: f64) -> BaseSample {
        let g = self.t_world_base.rotation.inverse() * self.gravity_world;
        BaseSample {
            motion: BaseMotion::fixed(g),
            t_world_base: self.t_world_base,
        }
    }
}

/// A test vehicle that heaves (world z) and pitches (about its own y) sinusoidally about its
/// nominal pose; the arm base sits at `t_vehicle_base` on it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SinusoidalVehicle {
    pub t_world_vehicle0: Isometry3<f64>,
    pub t_vehicle_base: Isometry3<f64>,
    pub heave_amplitude_m: f64,
    pub heave_period_s: f64,
    pub pitch_amplitude_rad: f64,
    pub pitch_period_s: f64,
    /// NED: (0, 0, +g).
    pub gravity_world: Vector3<f64>,
}

impl SinusoidalVehicle {
    pub fn new(
        t_vehicle_base: Isometry3<f64>,
        heave_amplitude_m: f64,
        heave_period_s: f64,
        pitch_amplitude_rad: f64,
        pitch_period_s: f64,
    ) -> Self {
        Self {
            t_world_vehicle0: Isometry3::identity(),
            t_vehicle_base,
            heave_amplitude_m,
            heave_period_s,
            pitch_amplitude_rad,
            pitch_period_s,
            gravity_world: Vector3::new(0.0, 0.0, GRAVITY_M_S2),
        }
    }
}

/// (value, first, second derivative) of `a sin(2π t / T)`.
fn sine(a: f64, period: f64, t: f64) -> (f64, f64, f64) {
    if period <= 0.0 || a == 0.0 {
        return (0.0, 0.0, 0.0);
    }
    let w = std::f64::consts::TAU / period;
    let (s, c) = (w * t).sin_cos();
    (a * s, a * w * c, -a * w * w * s)
}

impl BaseMotionSource for SinusoidalVehicle {
    fn sample(&mut self, t: f64) -> BaseSample {
        let (z, zd, zdd) = sine(self.heave_amplitude_m, self.heave_period_s, t);
        let (th, thd, thdd) = sine(self.pitch_amplitude_rad, self.pitch_period_s, t);
        let r0 = self
            .t_world_vehicle0
            .rotation
            .to_rotation_matrix()
            .into_inner();
        let r_wv = r0 * *nalgebra::Rotation3::from_axis_angle(&Vector3::y_axis(), th).matrix();
        let p_wv = self.t_world_vehicle0.translation.vector + Vector3::new(0.0, 0.0, z);
        let v_wv = Vector3::new(0.0, 0.0, zd);
        let a_wv = Vector3::new(0.0, 0.0, zdd);
        let w_v = Vector3::new(0.0, thd, 0.0);
        let al_v = Vector3::new(0.0, thdd, 0.0);
        let p_vb = self.t_vehicle_base.translation.vector;
        let r_vb = self
            .t_vehicle_base
            .rotation
            .to_rotation_matrix()
            .into_inner();
        let p_wb = p_wv + r_wv * p_vb;
        let v_wb = v_wv + r_wv * w_v.cross(&p_vb);
        let a_wb = a_wv + r_wv * (al_v.cross(&p_vb) + w_v.cross(&w_v.cross(&p_vb)));
        let r_wb = r_wv * r_vb;
        let rot = UnitQuaternion::from_matrix(&r_wb);
        let motion = BaseMotion {
            omega: r_vb.transpose() * w_v,
            domega: r_vb.transpose() * al_v,
            linear_velocity: r_wb.transpose() * v_wb,
            linear_acceleration: r_wb.transpose() * a_wb,
            gravity: r_wb.transpose() * self.gravity_world,
            water_velocity: Vector3::zeros(),
        };
        BaseSample {
            motion,
            t_world_base: Isometry3::from_parts(p_wb.into(), rot),
        }
    }
}
