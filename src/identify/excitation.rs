//! The sweep that excites the joints for the identification (see the module doc).

// Joint loops index several parallel fixed-size arrays at once.
#![allow(clippy::needless_range_loop)]

use crate::joints::JointLimits;
use crate::model::MAX_DOF;

use super::{invalid, CalibrationError};

/// How the joints are swept.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExcitationConfig {
    /// The whole run, s, fades included.
    pub duration_s: f64,
    /// The largest half-stroke per joint (model order), rad.
    pub amplitude_rad: [f64; MAX_DOF],
    /// Each joint's peak speed as a share of its velocity limit.
    pub speed_fraction: f64,
    /// The peak speed of a joint without a velocity limit, rad/s.
    pub default_speed_rad_s: f64,
    /// The room kept from each position limit, rad.
    pub margin_rad: f64,
    /// The first joint's period, s; the others are shorter by ratios that never line up.
    pub period_s: f64,
    /// The fade in at the start and out at the end, s.
    pub ramp_s: f64,
}

impl Default for ExcitationConfig {
    /// 90 s, half-strokes up to 0.5 rad at up to 70 % of the velocity limit, periods 8 s and
    /// shorter, 3 s fades.
    fn default() -> Self {
        Self {
            duration_s: 90.0,
            amplitude_rad: [0.5; MAX_DOF],
            speed_fraction: 0.7,
            default_speed_rad_s: 0.3,
            margin_rad: 0.1,
            period_s: 12.0,
            ramp_s: 5.0,
        }
    }
}

/// The joint-space sweep of a calibration: `q_i(t) = c_i + A_i e(t) sin(ω_i t)`, `e` the fade.
#[derive(Debug, Clone, PartialEq)]
pub struct Excitation {
    n: usize,
    center: [f64; MAX_DOF],
    amplitude: [f64; MAX_DOF],
    omega: [f64; MAX_DOF],
    ramp_s: f64,
    duration_s: f64,
}

/// The ratios of the joints' frequencies to the first one's (none a small-integer multiple of
/// another, so the joints' phases keep changing against each other over a run).
const FREQUENCY_RATIOS: [f64; MAX_DOF] = [1.0, 1.31, 1.73, 2.09, 2.53, 2.97, 3.41, 3.89];

impl Excitation {
    /// The sweep about `center` (model order) within `limits` (one per joint, or none).
    pub fn new(
        center: &[f64],
        limits: &[JointLimits],
        cfg: &ExcitationConfig,
    ) -> Result<Self, CalibrationError> {
        let n = center.len();
        if n == 0 || n > MAX_DOF {
            return Err(invalid(
                "centre",
                format!("needs 1 to {MAX_DOF} joints, got {n}"),
            ));
        }
        if !limits.is_empty() && limits.len() != n {
            return Err(CalibrationError::Dimension {
                what: "limits",
                expected: n,
                got: limits.len(),
            });
        }
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if !positive(cfg.duration_s) || !positive(cfg.period_s) {
            return Err(invalid("duration_s/period_s", "must be > 0"));
        }
        if !(cfg.ramp_s.is_finite() && cfg.ramp_s >= 0.0 && 2.0 * cfg.ramp_s < cfg.duration_s) {
            return Err(invalid(
                "ramp_s",
                format!(
                    "must be >= 0 and leave time between the fades (duration {} s), got {}",
                    cfg.duration_s, cfg.ramp_s
                ),
            ));
        }
        let checks = [
            (
                "speed_fraction",
                positive(cfg.speed_fraction) && cfg.speed_fraction <= 1.0,
                "must be in (0, 1]",
                cfg.speed_fraction,
            ),
            (
                "default_speed_rad_s",
                positive(cfg.default_speed_rad_s),
                "must be > 0",
                cfg.default_speed_rad_s,
            ),
            (
                "margin_rad",
                cfg.margin_rad.is_finite() && cfg.margin_rad >= 0.0,
                "must be >= 0",
                cfg.margin_rad,
            ),
        ];
        if let Some((field, _, what, got)) = checks.iter().find(|c| !c.1) {
            return Err(invalid(field, format!("{what}, got {got}")));
        }
        let mut e = Self {
            n,
            center: [0.0; MAX_DOF],
            amplitude: [0.0; MAX_DOF],
            omega: [0.0; MAX_DOF],
            ramp_s: cfg.ramp_s,
            duration_s: cfg.duration_s,
        };
        for i in 0..n {
            let c = center[i];
            if !c.is_finite() {
                return Err(invalid("centre", format!("joint {i} is not finite")));
            }
            let l = limits.get(i).copied().unwrap_or_default();
            let w = 2.0 * std::f64::consts::PI / cfg.period_s * FREQUENCY_RATIOS[i];
            let speed = if l.has_velocity_limits && l.max_velocity.is_finite() {
                cfg.speed_fraction * l.max_velocity
            } else {
                cfg.default_speed_rad_s
            };
            let room = if l.has_position_limits {
                ((c - l.min_position).min(l.max_position - c) - cfg.margin_rad).max(0.0)
            } else {
                f64::INFINITY
            };
            let a = cfg.amplitude_rad[i].max(0.0);
            e.center[i] = c;
            e.omega[i] = w;
            // the fade adds A ė to the speed: keep the peak inside `speed`
            let fade_speed = if cfg.ramp_s > 0.0 {
                1.5 / cfg.ramp_s
            } else {
                0.0
            };
            e.amplitude[i] = a.min(room).min(speed / (w + fade_speed));
        }
        Ok(e)
    }

    pub fn dof(&self) -> usize {
        self.n
    }
    pub fn duration_s(&self) -> f64 {
        self.duration_s
    }
    /// Each joint's half-stroke, rad (0: the joint has no room and is not swept).
    pub fn amplitude_rad(&self) -> &[f64] {
        &self.amplitude[..self.n]
    }

    /// The fade and its rate at `t`.
    fn envelope(&self, t: f64) -> (f64, f64) {
        if !(0.0..=self.duration_s).contains(&t) {
            return (0.0, 0.0);
        }
        let r = self.ramp_s;
        if r <= 0.0 {
            return (1.0, 0.0);
        }
        let smooth = |x: f64| (x * x * (3.0 - 2.0 * x), 6.0 * x * (1.0 - x) / r);
        if t < r {
            smooth(t / r)
        } else if t > self.duration_s - r {
            let (s, ds) = smooth((self.duration_s - t) / r);
            (s, -ds)
        } else {
            (1.0, 0.0)
        }
    }

    /// Positions and velocities at `t` s from the start (the centre before and after).
    pub fn sample(&self, t: f64, q: &mut [f64], qd: &mut [f64]) {
        let (e, de) = self.envelope(t);
        for i in 0..self.n.min(q.len()).min(qd.len()) {
            let (s, c) = (self.omega[i] * t).sin_cos();
            let a = self.amplitude[i];
            q[i] = self.center[i] + a * e * s;
            qd[i] = a * (de * s + e * self.omega[i] * c);
        }
    }
}
