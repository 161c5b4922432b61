//! Time scalings and interpolation of reference trajectories.

use nalgebra::UnitQuaternion;

/// The minimum-jerk (quintic) time scaling `10s³ − 15s⁴ + 6s⁵` on `[0, 1]`, clamped outside:
/// zero velocity and acceleration at both ends.
pub fn min_jerk(s: f64) -> f64 {
    let s = s.clamp(0.0, 1.0);
    s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
}

/// d/ds of [`min_jerk`] (`30s²(1 − s)²`), zero outside `[0, 1]`.
pub fn min_jerk_rate(s: f64) -> f64 {
    if !(0.0..=1.0).contains(&s) {
        return 0.0;
    }
    30.0 * s * s * (1.0 - s) * (1.0 - s)
}

/// The rotation a fraction `s` of the way from `from` to `to` along the shortest arc (spherical
/// linear interpolation); `to` when the two are opposite (no unique arc).
pub fn slerp(from: &UnitQuaternion<f64>, to: &UnitQuaternion<f64>, s: f64) -> UnitQuaternion<f64> {
    from.try_slerp(to, s.clamp(0.0, 1.0), 1e-9).unwrap_or(*to)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn min_jerk_starts_and_ends_at_rest() {
        assert_eq!(min_jerk(-1.0), 0.0);
        assert_eq!(min_jerk(0.0), 0.0);
        assert!((min_jerk(0.5) - 0.5).abs() < 1e-15);
        assert_eq!(min_jerk(1.0), 1.0);
        assert_eq!(min_jerk(2.0), 1.0);
        assert_eq!(min_jerk_rate(0.0), 0.0);
        assert_eq!(min_jerk_rate(1.0), 0.0);
        // the rate is the derivative
        for s in [0.1, 0.3, 0.77] {
            let h = 1e-6;
            let d = (min_jerk(s + h) - min_jerk(s - h)) / (2.0 * h);
            assert!((d - min_jerk_rate(s)).abs() < 1e-6);
        }
        assert!((min_jerk_rate(0.5) - 1.875).abs() < 1e-12);
    }

    #[test]
    fn slerp_turns_at_a_constant_rate_about_one_axis() {
        let a = UnitQuaternion::identity();
        let b = UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, 1.2));
        let m = slerp(&a, &b, 0.25);
        assert!((m.scaled_axis() - Vector3::new(0.0, 0.0, 0.3)).norm() < 1e-12);
        assert_eq!(slerp(&a, &b, 1.5), b);
    }
}
