//! Deterministic 6-DOF motion of the vehicle (the arm's moving base): waves, slow drift, current.
//!
//! # Model
//!
//! Frames: world NED, vehicle body FRD (as MAVLink). The attitude is the ZYX Euler sequence
//! `R_ned_body = Rz(yaw) * Ry(pitch) * Rx(roll)`.
//!
//! **Sea state.** The surface elevation is a sum of `N` sinusoids,
//! `eta(t) = sum_i a_i cos(w_i t + phi_i)`, drawn from a JONSWAP spectrum of significant height
//! `Hs` and peak period `Tp` (`gamma = 1` gives Pierson-Moskowitz):
//! `S(w) ~ w^-5 exp(-5/4 (wp/w)^4) gamma^exp(-(w - wp)^2 / (2 sigma^2 wp^2))`,
//! `sigma = 0.07` below the peak and `0.09` above. The band `[0.5 wp, 3.5 wp]` is cut into `N`
//! equal bins; each component takes a random frequency inside its bin, a random phase and a
//! random direction of travel `beta_i` (mean `wave_direction_rad`, uniform spread
//! `+- wave_spreading_rad`), all from a ChaCha8 generator seeded with `seed`. The amplitudes are
//! `a_i ~ sqrt(2 S(w_i) dw)`, scaled so that the variance `sum a_i^2 / 2` is exactly `(Hs/4)^2`.
//!
//! **Response (a small body following the water).** The vehicle is much smaller than the wave
//! lengths, so it is taken to move with the water particles around it (linear deep-water
//! theory, `k_i = w_i^2 / g`, amplitude attenuated by `e_i = exp(-k_i d)` at the vehicle's mean
//! depth `d`), each axis scaled by a gain:
//! - heave (down): `z = -heave_gain * sum e_i a_i cos(theta_i)` (`theta_i = w_i t + phi_i`),
//! - horizontal: `(n, e) = horizontal_gain * sum e_i a_i sin(theta_i) (cos beta_i, sin beta_i)`,
//! - pitch and roll follow the wave slope seen along and across the mean heading `psi0`:
//!   `pitch = pitch_gain * sum e_i k_i a_i sin(theta_i) cos(beta_i - psi0)`,
//!   `roll = roll_gain * sum e_i k_i a_i sin(theta_i) sin(beta_i - psi0)`,
//! - yaw: `yaw_gain * sum e_i k_i a_i cos(theta_i) sin(beta_i - psi0)` (a weak wave moment).
//!
//! On top: a slow horizontal and yaw wander of the station keeping (sinusoids of period around
//! `drift_period_s`, random phases), a trim (`trim_roll_rad`, `trim_pitch_rad`), the mean pose,
//! and a constant water current `current_ned_m_s` of which the vehicle follows the fraction
//! `current_follow_fraction` (0: perfect station keeping, the water flows past; 1: the vehicle
//! drifts with the water).
//!
//! Every quantity is a sum of sinusoids (plus a linear term), so [`VehicleMotion::sample`]
//! returns exact analytic derivatives: no numerical differentiation anywhere.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::{PI, TAU};

/// Standard gravity \[m/s^2\], as used by ArduPilot.
pub const GRAVITY_M_S2: f64 = mavarm::model::STANDARD_GRAVITY_M_S2;

/// Configuration of the vehicle motion. Every key carries its unit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VehicleMotionConfig {
    /// Seed of the random phases, frequencies and directions.
    pub seed: u64,
    /// Significant wave height Hs \[m\] (4 x the standard deviation of the elevation). 0 = calm.
    pub significant_height_m: f64,
    /// Peak period Tp \[s\].
    pub peak_period_s: f64,
    /// JONSWAP peak enhancement gamma (1 = Pierson-Moskowitz, 3.3 = typical JONSWAP).
    pub jonswap_gamma: f64,
    /// Number of wave components.
    pub wave_components: usize,
    /// Mean direction the waves travel toward, from north, clockwise \[rad\].
    pub wave_direction_rad: f64,
    /// Half-width of the uniform spread of the component directions \[rad\].
    pub wave_spreading_rad: f64,
    /// Heave response gain (1 = moves with the water).
    pub heave_gain: f64,
    /// Horizontal (surge/sway) response gain.
    pub horizontal_gain: f64,
    /// Roll response gain on the cross-heading wave slope.
    pub roll_gain: f64,
    /// Pitch response gain on the along-heading wave slope.
    pub pitch_gain: f64,
    /// Yaw response gain.
    pub yaw_gain: f64,
    /// Mean position of the vehicle, NED \[m\]; its down component is the depth used for the
    /// attenuation of the wave motion (clamped at 0).
    pub mean_position_ned_m: [f64; 3],
    /// Mean heading (yaw) \[rad\].
    pub heading_rad: f64,
    /// Constant roll trim \[rad\].
    pub trim_roll_rad: f64,
    /// Constant pitch trim \[rad\].
    pub trim_pitch_rad: f64,
    /// Amplitude of the slow horizontal wander of the station keeping \[m\].
    pub drift_amplitude_m: f64,
    /// Amplitude of the slow yaw wander \[rad\].
    pub yaw_drift_amplitude_rad: f64,
    /// Period of the slow wander \[s\].
    pub drift_period_s: f64,
    /// Water current, NED \[m/s\].
    pub current_ned_m_s: [f64; 3],
    /// Fraction of the current the vehicle drifts with (0 = holds station, 1 = drifts).
    pub current_follow_fraction: f64,
}

impl Default for VehicleMotionConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            significant_height_m: 0.5,
            peak_period_s: 7.0,
            jonswap_gamma: 3.3,
            wave_components: 40,
            wave_direction_rad: 0.0,
            wave_spreading_rad: 0.5,
            heave_gain: 1.0,
            horizontal_gain: 1.0,
            roll_gain: 1.0,
            pitch_gain: 1.0,
            yaw_gain: 0.2,
            mean_position_ned_m: [0.0, 0.0, 5.0],
            heading_rad: 0.0,
            trim_roll_rad: 0.0,
            trim_pitch_rad: 0.0,
            drift_amplitude_m: 0.2,
            yaw_drift_amplitude_rad: 0.03,
            drift_period_s: 120.0,
            current_ned_m_s: [0.2, 0.0, 0.0],
            current_follow_fraction: 0.0,
        }
    }
}

impl VehicleMotionConfig {
    /// A vehicle at rest at `mean_position_ned_m` (no waves, no drift, no current).
    pub fn calm() -> Self {
        Self {
            significant_height_m: 0.0,
            drift_amplitude_m: 0.0,
            yaw_drift_amplitude_rad: 0.0,
            current_ned_m_s: [0.0; 3],
            ..Self::default()
        }
    }

    /// Checks every field; the error names the offending key.
    pub fn validate(&self) -> Result<(), VehicleMotionError> {
        fn finite(field: &'static str, v: f64) -> Result<(), VehicleMotionError> {
            if v.is_finite() {
                Ok(())
            } else {
                Err(VehicleMotionError::Invalid {
                    field,
                    reason: format!("{v} is not finite"),
                })
            }
        }
        let bad = |field: &'static str, reason: String| {
            Err(VehicleMotionError::Invalid { field, reason })
        };
        for (field, v) in [
            ("significant_height_m", self.significant_height_m),
            ("peak_period_s", self.peak_period_s),
            ("jonswap_gamma", self.jonswap_gamma),
            ("wave_direction_rad", self.wave_direction_rad),
            ("wave_spreading_rad", self.wave_spreading_rad),
            ("heave_gain", self.heave_gain),
            ("horizontal_gain", self.horizontal_gain),
            ("roll_gain", self.roll_gain),
            ("pitch_gain", self.pitch_gain),
            ("yaw_gain", self.yaw_gain),
            ("heading_rad", self.heading_rad),
            ("trim_roll_rad", self.trim_roll_rad),
            ("trim_pitch_rad", self.trim_pitch_rad),
            ("drift_amplitude_m", self.drift_amplitude_m),
            ("yaw_drift_amplitude_rad", self.yaw_drift_amplitude_rad),
            ("drift_period_s", self.drift_period_s),
            ("current_follow_fraction", self.current_follow_fraction),
        ] {
            finite(field, v)?;
        }
        for v in self.mean_position_ned_m {
            finite("mean_position_ned_m", v)?;
        }
        for v in self.current_ned_m_s {
            finite("current_ned_m_s", v)?;
        }
        if self.significant_height_m < 0.0 {
            return bad("significant_height_m", "must be >= 0".into());
        }
        if self.peak_period_s <= 0.0 {
            return bad("peak_period_s", "must be > 0".into());
        }
        if self.jonswap_gamma < 1.0 {
            return bad("jonswap_gamma", "must be >= 1".into());
        }
        if !(1..=1024).contains(&self.wave_components) {
            return bad(
                "wave_components",
                format!("{} not in 1..=1024", self.wave_components),
            );
        }
        if self.wave_spreading_rad < 0.0 || self.wave_spreading_rad > PI {
            return bad("wave_spreading_rad", "must be in [0, pi]".into());
        }
        if self.drift_period_s <= 0.0 {
            return bad("drift_period_s", "must be > 0".into());
        }
        if !(0.0..=1.0).contains(&self.current_follow_fraction) {
            return bad("current_follow_fraction", "must be in [0, 1]".into());
        }
        if self.trim_pitch_rad.abs() >= 1.4 {
            return bad(
                "trim_pitch_rad",
                "must be within +-1.4 rad (away from the Euler singularity)".into(),
            );
        }
        Ok(())
    }
}

/// Errors of the vehicle motion.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum VehicleMotionError {
    /// A configuration field is out of range.
    #[error("vehicle motion config: `{field}`: {reason}")]
    Invalid {
        /// The key.
        field: &'static str,
        /// Why.
        reason: String,
    },
}

/// The vehicle's motion at one instant. Frames: NED world, FRD body.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleKinematics {
    /// Time of the sample (simulation time) \[s\].
    pub t_s: f64,
    /// Position of the body origin, NED \[m\].
    pub position_ned_m: Vector3<f64>,
    /// Attitude: rotates body FRD vectors into NED.
    pub q_ned_body: UnitQuaternion<f64>,
    /// Roll \[rad\].
    pub roll_rad: f64,
    /// Pitch \[rad\].
    pub pitch_rad: f64,
    /// Yaw, wrapped to (-pi, pi] \[rad\].
    pub yaw_rad: f64,
    /// Angular velocity of the body, body FRD \[rad/s\].
    pub omega_body_rad_s: Vector3<f64>,
    /// Angular acceleration of the body, body FRD \[rad/s^2\] (the derivative of
    /// `omega_body_rad_s`; it is the same seen from NED or from the body).
    pub alpha_body_rad_s2: Vector3<f64>,
    /// Velocity of the body origin, NED \[m/s\].
    pub velocity_ned_m_s: Vector3<f64>,
    /// Velocity of the body origin, in body FRD axes \[m/s\].
    pub velocity_body_m_s: Vector3<f64>,
    /// Acceleration of the body origin (inertial, without gravity), NED \[m/s^2\].
    pub accel_ned_m_s2: Vector3<f64>,
    /// Acceleration of the body origin (inertial, without gravity), in body FRD axes \[m/s^2\]:
    /// `R^T a_ned`. (The rate of change of `velocity_body_m_s` is this minus
    /// `omega x velocity_body`.)
    pub accel_body_m_s2: Vector3<f64>,
    /// Specific force an accelerometer at the body origin measures, body FRD \[m/s^2\]:
    /// `R^T (a_ned - g_ned)`; level and at rest it reads (0, 0, -9.80665).
    pub specific_force_body_m_s2: Vector3<f64>,
    /// Water current, NED \[m/s\].
    pub current_ned_m_s: Vector3<f64>,
    /// Velocity of the water relative to the body, body FRD axes \[m/s\].
    pub water_velocity_body_m_s: Vector3<f64>,
}

impl VehicleKinematics {
    /// Level, at rest at the origin, time 0.
    pub fn at_rest() -> Self {
        Self {
            t_s: 0.0,
            position_ned_m: Vector3::zeros(),
            q_ned_body: UnitQuaternion::identity(),
            roll_rad: 0.0,
            pitch_rad: 0.0,
            yaw_rad: 0.0,
            omega_body_rad_s: Vector3::zeros(),
            alpha_body_rad_s2: Vector3::zeros(),
            velocity_ned_m_s: Vector3::zeros(),
            velocity_body_m_s: Vector3::zeros(),
            accel_ned_m_s2: Vector3::zeros(),
            accel_body_m_s2: Vector3::zeros(),
            specific_force_body_m_s2: Vector3::new(0.0, 0.0, -GRAVITY_M_S2),
            current_ned_m_s: Vector3::zeros(),
            water_velocity_body_m_s: Vector3::zeros(),
        }
    }
}

impl Default for VehicleKinematics {
    fn default() -> Self {
        Self::at_rest()
    }
}

/// One sinusoid `amp * cos(omega t + phase)`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Harmonic {
    amp: f64,
    omega: f64,
    phase: f64,
}

/// Value and its first two time derivatives.
#[derive(Debug, Clone, Copy, Default)]
struct Jet {
    x: f64,
    dx: f64,
    ddx: f64,
}

fn eval(harmonics: &[Harmonic], t: f64) -> Jet {
    let mut j = Jet::default();
    for h in harmonics {
        let (s, c) = (h.omega * t + h.phase).sin_cos();
        j.x += h.amp * c;
        j.dx -= h.amp * h.omega * s;
        j.ddx -= h.amp * h.omega * h.omega * c;
    }
    j
}

/// The deterministic vehicle motion of a [`VehicleMotionConfig`].
#[derive(Debug, Clone)]
pub struct VehicleMotion {
    config: VehicleMotionConfig,
    /// north, east, down, roll, pitch, yaw: sums of harmonics around the mean values.
    dof: [Vec<Harmonic>; 6],
    mean: [f64; 6],
    /// Linear drift velocity (followed current), NED.
    drift_velocity_ned: Vector3<f64>,
}

/// JONSWAP spectral shape (unnormalised) at `w` for the peak `wp`.
fn jonswap_shape(w: f64, wp: f64, gamma: f64) -> f64 {
    if w <= 0.0 {
        return 0.0;
    }
    let sigma = if w <= wp { 0.07 } else { 0.09 };
    let r = (-(w - wp).powi(2) / (2.0 * sigma * sigma * wp * wp)).exp();
    w.powi(-5) * (-1.25 * (wp / w).powi(4)).exp() * gamma.powf(r)
}

impl VehicleMotion {
    /// Builds the motion (draws the wave components from the seed).
    pub fn new(config: VehicleMotionConfig) -> Result<Self, VehicleMotionError> {
        config.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        let n = config.wave_components;
        let wp = TAU / config.peak_period_s;
        let (w_lo, w_hi) = (0.5 * wp, 3.5 * wp);
        let dw = (w_hi - w_lo) / n as f64;

        // Draw every component (frequency, phase, direction) first, so that the draws do not
        // depend on the gains.
        struct Component {
            a: f64,
            w: f64,
            phase: f64,
            beta: f64,
        }
        let mut comps = Vec::with_capacity(n);
        for i in 0..n {
            let w = w_lo + (i as f64 + rng.gen::<f64>()) * dw;
            let phase = rng.gen::<f64>() * TAU;
            let beta = config.wave_direction_rad
                + config.wave_spreading_rad * (2.0 * rng.gen::<f64>() - 1.0);
            let a = (2.0 * jonswap_shape(w, wp, config.jonswap_gamma) * dw).sqrt();
            comps.push(Component { a, w, phase, beta });
        }
        let variance: f64 = comps.iter().map(|c| c.a * c.a / 2.0).sum();
        let target_std = config.significant_height_m / 4.0;
        let scale = if variance > 0.0 {
            target_std / variance.sqrt()
        } else {
            0.0
        };
        let drift_phases: [f64; 3] = [
            rng.gen::<f64>() * TAU,
            rng.gen::<f64>() * TAU,
            rng.gen::<f64>() * TAU,
        ];

        let depth = config.mean_position_ned_m[2].max(0.0);
        let psi0 = config.heading_rad;
        let mut dof: [Vec<Harmonic>; 6] = Default::default();
        for c in &comps {
            let a = c.a * scale;
            let k = c.w * c.w / GRAVITY_M_S2;
            let e = (-k * depth).exp();
            let cosd = c.phase; // phase of cos(theta)
            let sind = c.phase - PI / 2.0; // sin(theta) = cos(theta - pi/2)
            let rel = c.beta - psi0;
            let push = |v: &mut Vec<Harmonic>, amp: f64, phase: f64| {
                if amp != 0.0 {
                    v.push(Harmonic {
                        amp,
                        omega: c.w,
                        phase,
                    });
                }
            };
            push(
                &mut dof[0],
                config.horizontal_gain * e * a * c.beta.cos(),
                sind,
            );
            push(
                &mut dof[1],
                config.horizontal_gain * e * a * c.beta.sin(),
                sind,
            );
            push(&mut dof[2], -config.heave_gain * e * a, cosd);
            push(&mut dof[3], config.roll_gain * e * k * a * rel.sin(), sind);
            push(&mut dof[4], config.pitch_gain * e * k * a * rel.cos(), sind);
            push(&mut dof[5], config.yaw_gain * e * k * a * rel.sin(), cosd);
        }
        let wd = TAU / config.drift_period_s;
        if config.drift_amplitude_m != 0.0 {
            dof[0].push(Harmonic {
                amp: config.drift_amplitude_m,
                omega: wd,
                phase: drift_phases[0],
            });
            // An incommensurate period, so the wander does not trace a closed curve.
            dof[1].push(Harmonic {
                amp: config.drift_amplitude_m,
                omega: wd * 0.618,
                phase: drift_phases[1],
            });
        }
        if config.yaw_drift_amplitude_rad != 0.0 {
            dof[5].push(Harmonic {
                amp: config.yaw_drift_amplitude_rad,
                omega: wd * 0.77,
                phase: drift_phases[2],
            });
        }
        let p = config.mean_position_ned_m;
        let mean = [
            p[0],
            p[1],
            p[2],
            config.trim_roll_rad,
            config.trim_pitch_rad,
            config.heading_rad,
        ];
        let drift_velocity_ned =
            Vector3::from(config.current_ned_m_s) * config.current_follow_fraction;
        Ok(Self {
            config,
            dof,
            mean,
            drift_velocity_ned,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &VehicleMotionConfig {
        &self.config
    }

    /// The wave part of the heave at `t_s`: down displacement from the mean depth \[m\]
    /// (without the followed current).
    pub fn heave_m(&self, t_s: f64) -> f64 {
        eval(&self.dof[2], t_s).x
    }

    /// The motion at time `t_s` \[s\], with analytic derivatives.
    pub fn sample(&self, t_s: f64) -> VehicleKinematics {
        let j: [Jet; 6] = std::array::from_fn(|i| {
            let mut jet = eval(&self.dof[i], t_s);
            jet.x += self.mean[i];
            jet
        });
        let position_ned_m = Vector3::new(j[0].x, j[1].x, j[2].x) + self.drift_velocity_ned * t_s;
        let velocity_ned_m_s = Vector3::new(j[0].dx, j[1].dx, j[2].dx) + self.drift_velocity_ned;
        let accel_ned_m_s2 = Vector3::new(j[0].ddx, j[1].ddx, j[2].ddx);

        let (phi, theta, psi) = (j[3].x, j[4].x, j[5].x);
        let (dphi, dtheta, dpsi) = (j[3].dx, j[4].dx, j[5].dx);
        let (ddphi, ddtheta, ddpsi) = (j[3].ddx, j[4].ddx, j[5].ddx);
        let (sphi, cphi) = phi.sin_cos();
        let (sth, cth) = theta.sin_cos();

        // Body rates from ZYX Euler rates, and their time derivative.
        let omega_body_rad_s = Vector3::new(
            dphi - dpsi * sth,
            dtheta * cphi + dpsi * sphi * cth,
            -dtheta * sphi + dpsi * cphi * cth,
        );
        let alpha_body_rad_s2 = Vector3::new(
            ddphi - ddpsi * sth - dpsi * dtheta * cth,
            ddtheta * cphi - dtheta * dphi * sphi + ddpsi * sphi * cth + dpsi * dphi * cphi * cth
                - dpsi * dtheta * sphi * sth,
            -ddtheta * sphi - dtheta * dphi * cphi + ddpsi * cphi * cth
                - dpsi * dphi * sphi * cth
                - dpsi * dtheta * cphi * sth,
        );

        let q_ned_body = UnitQuaternion::from_euler_angles(phi, theta, psi);
        let r_body_ned: Matrix3<f64> = q_ned_body.to_rotation_matrix().matrix().transpose();
        let g_ned = Vector3::new(0.0, 0.0, GRAVITY_M_S2);
        let current_ned_m_s = Vector3::from(self.config.current_ned_m_s);

        VehicleKinematics {
            t_s,
            position_ned_m,
            q_ned_body,
            roll_rad: phi,
            pitch_rad: theta,
            yaw_rad: wrap_pi(psi),
            omega_body_rad_s,
            alpha_body_rad_s2,
            velocity_ned_m_s,
            velocity_body_m_s: r_body_ned * velocity_ned_m_s,
            accel_ned_m_s2,
            accel_body_m_s2: r_body_ned * accel_ned_m_s2,
            specific_force_body_m_s2: r_body_ned * (accel_ned_m_s2 - g_ned),
            current_ned_m_s,
            water_velocity_body_m_s: r_body_ned * (current_ned_m_s - velocity_ned_m_s),
        }
    }
}

/// Wraps an angle to (-pi, pi].
pub fn wrap_pi(a: f64) -> f64 {
    let w = (a + PI).rem_euclid(TAU) - PI;
    if w <= -PI {
        w + TAU
    } else {
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rough() -> VehicleMotionConfig {
        VehicleMotionConfig {
            seed: 7,
            significant_height_m: 2.0,
            peak_period_s: 6.0,
            mean_position_ned_m: [1.0, -2.0, 3.0],
            roll_gain: 4.0,
            pitch_gain: 5.0,
            yaw_gain: 2.0,
            heading_rad: 3.0,
            drift_amplitude_m: 0.5,
            drift_period_s: 60.0,
            yaw_drift_amplitude_rad: 0.4,
            current_ned_m_s: [0.3, -0.1, 0.05],
            current_follow_fraction: 0.5,
            trim_pitch_rad: 0.1,
            ..VehicleMotionConfig::default()
        }
    }

    fn assert_close(a: Vector3<f64>, b: Vector3<f64>, tol: f64, what: &str) {
        let err = (a - b).norm();
        let scale = 1.0 + b.norm();
        assert!(err <= tol * scale, "{what}: {a:?} vs {b:?} (err {err:e})");
    }

    #[test]
    fn derivatives_match_finite_differences() {
        let m = VehicleMotion::new(rough()).unwrap();
        let h = 1e-4;
        let mut max_rate = 0.0f64;
        for k in 0..200 {
            let t = 13.7 + k as f64 * 1.37;
            let (a, b, c) = (m.sample(t - h), m.sample(t), m.sample(t + h));
            assert_close(
                (c.position_ned_m - a.position_ned_m) / (2.0 * h),
                b.velocity_ned_m_s,
                1e-6,
                "velocity",
            );
            assert_close(
                (c.velocity_ned_m_s - a.velocity_ned_m_s) / (2.0 * h),
                b.accel_ned_m_s2,
                1e-6,
                "accel",
            );
            // Body rates: q(t+h) = q(t-h) * exp(omega 2h) in the body frame.
            let dq = a.q_ned_body.inverse() * c.q_ned_body;
            assert_close(
                dq.scaled_axis() / (2.0 * h),
                b.omega_body_rad_s,
                1e-6,
                "omega",
            );
            assert_close(
                (c.omega_body_rad_s - a.omega_body_rad_s) / (2.0 * h),
                b.alpha_body_rad_s2,
                1e-6,
                "alpha",
            );
            // Body-axes velocity: d/dt v_body = a_body - omega x v_body.
            let dvb = (c.velocity_body_m_s - a.velocity_body_m_s) / (2.0 * h);
            assert_close(
                dvb,
                b.accel_body_m_s2 - b.omega_body_rad_s.cross(&b.velocity_body_m_s),
                1e-6,
                "v_body rate",
            );
            // Consistency of frames.
            assert_close(
                b.q_ned_body * b.velocity_body_m_s,
                b.velocity_ned_m_s,
                1e-12,
                "v frames",
            );
            assert_close(
                b.q_ned_body * b.specific_force_body_m_s2,
                b.accel_ned_m_s2 - Vector3::new(0.0, 0.0, GRAVITY_M_S2),
                1e-12,
                "specific force",
            );
            let (r, p, y) = b.q_ned_body.euler_angles();
            assert!((r - b.roll_rad).abs() < 1e-9 && (p - b.pitch_rad).abs() < 1e-9);
            assert!(wrap_pi(y - b.yaw_rad).abs() < 1e-9);
            max_rate = max_rate.max(b.omega_body_rad_s.norm());
        }
        // The test means something only if the motion is not trivial.
        assert!(max_rate > 0.05, "max body rate {max_rate}");
    }

    #[test]
    fn deterministic_and_seed_dependent() {
        let a = VehicleMotion::new(rough()).unwrap();
        let b = VehicleMotion::new(rough()).unwrap();
        let c = VehicleMotion::new(VehicleMotionConfig { seed: 8, ..rough() }).unwrap();
        for k in 0..50 {
            let t = k as f64 * 0.77;
            assert_eq!(a.sample(t), b.sample(t));
        }
        let diff = (a.sample(10.0).position_ned_m - c.sample(10.0).position_ned_m).norm();
        assert!(diff > 1e-3, "another seed gives the same motion");
    }

    #[test]
    fn significant_height_is_reproduced() {
        for (hs, tp, gamma) in [(1.0, 8.0, 3.3), (2.5, 5.0, 1.0)] {
            let cfg = VehicleMotionConfig {
                significant_height_m: hs,
                peak_period_s: tp,
                jonswap_gamma: gamma,
                heave_gain: 1.0,
                mean_position_ned_m: [0.0, 0.0, 0.0],
                ..VehicleMotionConfig::calm()
            };
            let m = VehicleMotion::new(cfg).unwrap();
            let dt = 0.1;
            let n = 60_000; // 6000 s, ~ 1000 peak periods
            let (mut s, mut s2) = (0.0, 0.0);
            for k in 0..n {
                let z = m.sample(k as f64 * dt).position_ned_m.z;
                s += z;
                s2 += z * z;
            }
            let mean = s / n as f64;
            let std = (s2 / n as f64 - mean * mean).sqrt();
            assert!(
                (std - hs / 4.0).abs() < 0.05 * hs / 4.0,
                "Hs {hs}: heave std {std}"
            );
            assert!(mean.abs() < 0.05 * hs, "mean heave {mean}");
        }
    }

    #[test]
    fn depth_attenuates_and_calm_is_at_rest() {
        let shallow = VehicleMotion::new(VehicleMotionConfig {
            mean_position_ned_m: [0.0, 0.0, 0.0],
            ..rough()
        })
        .unwrap();
        let deep = VehicleMotion::new(VehicleMotionConfig {
            mean_position_ned_m: [0.0, 0.0, 30.0],
            ..rough()
        })
        .unwrap();
        let rms = |m: &VehicleMotion| {
            (0..2000)
                .map(|k| m.heave_m(k as f64 * 0.3).powi(2))
                .sum::<f64>()
                .sqrt()
        };
        assert!(rms(&deep) < 0.5 * rms(&shallow));

        let calm = VehicleMotion::new(VehicleMotionConfig {
            heading_rad: 0.0,
            mean_position_ned_m: [0.0, 0.0, 2.0],
            ..VehicleMotionConfig::calm()
        })
        .unwrap();
        let k = calm.sample(42.0);
        assert_eq!(k.velocity_ned_m_s, Vector3::zeros());
        assert_eq!(k.position_ned_m, Vector3::new(0.0, 0.0, 2.0));
        assert_close(
            k.specific_force_body_m_s2,
            Vector3::new(0.0, 0.0, -GRAVITY_M_S2),
            1e-12,
            "at rest",
        );
    }

    #[test]
    fn current_drift_and_water_velocity() {
        let cfg = VehicleMotionConfig {
            current_ned_m_s: [0.4, 0.2, 0.0],
            current_follow_fraction: 0.25,
            ..VehicleMotionConfig::calm()
        };
        let m = VehicleMotion::new(cfg).unwrap();
        let (a, b) = (m.sample(0.0), m.sample(100.0));
        assert_close(
            b.position_ned_m - a.position_ned_m,
            Vector3::new(10.0, 5.0, 0.0),
            1e-9,
            "drift",
        );
        assert_close(
            b.water_velocity_body_m_s,
            Vector3::new(0.3, 0.15, 0.0),
            1e-9,
            "relative water",
        );
    }

    #[test]
    fn config_rejects_bad_fields_and_unknown_keys() {
        let e = VehicleMotion::new(VehicleMotionConfig {
            peak_period_s: 0.0,
            ..Default::default()
        })
        .unwrap_err();
        assert!(matches!(
            e,
            VehicleMotionError::Invalid {
                field: "peak_period_s",
                ..
            }
        ));
        let e = VehicleMotionConfig {
            significant_height_m: f64::NAN,
            ..Default::default()
        }
        .validate()
        .unwrap_err();
        assert!(e.to_string().contains("significant_height_m"));
        let parsed: VehicleMotionConfig = toml::from_str(
            "significant_height_m = 1.5\npeak_period_s = 9.0\ncurrent_ned_m_s = [0.1, 0.0, 0.0]",
        )
        .unwrap();
        assert_eq!(parsed.significant_height_m, 1.5);
        assert_eq!(parsed.current_ned_m_s, [0.1, 0.0, 0.0]);
        assert!(toml::from_str::<VehicleMotionConfig>("significant_height = 1.5").is_err());
    }

    #[test]
    fn wrap() {
        assert!((wrap_pi(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap_pi(-PI) - PI).abs() < 1e-12);
        assert!((wrap_pi(0.5) - 0.5).abs() < 1e-12);
    }
}
