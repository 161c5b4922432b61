//! Fused `sin` and `cos` of one angle with ONE range reduction, for the joint transforms.
//!
//! For |x| ≤ [`FAST_LIMIT`] the angle is reduced to r ∈ [−π/4, π/4] as `x − k π/2` with π/2 split
//! in a 33-bit head (so `k · head` is exact for the k that occur) and a 53-bit tail, the rounding
//! error of the subtraction kept as a correction term; then both minimax polynomials (the classic
//! degree-13 odd / degree-14 even pair on [−π/4, π/4]) are evaluated and swapped/negated by the
//! quadrant k mod 4. Error ≤ 1 ulp, or ≤ 1e-20 absolute next to a zero (tested against the
//! standard library below); larger or non-finite angles fall back to `f64::sin_cos`.

// The constants are written with more digits than a double holds (they name the exact values).
#![allow(clippy::excessive_precision)]

/// Largest |x| handled by the fast reduction; beyond it (or for NaN/∞) `f64::sin_cos` is used.
pub(crate) const FAST_LIMIT: f64 = 1.0e5;

/// 2/π.
const TWO_OVER_PI: f64 = std::f64::consts::FRAC_2_PI;
/// First 33 bits of π/2 (so that k · PIO2_HI is exact for |k| < 2^20).
const PIO2_HI: f64 = 1.570_796_326_734_125_614_17e+00;
/// π/2 − PIO2_HI.
const PIO2_LO: f64 = 6.077_100_506_506_192_249_32e-11;
/// 1.5 · 2^52: adding and subtracting it rounds a |v| < 2^51 to the nearest integer.
const ROUND_MAGIC: f64 = 6_755_399_441_055_744.0;

// sin(r) ≈ r + r³ (S1 + r² S2 + …), cos(r) ≈ 1 − r²/2 + r⁴ (C1 + r² C2 + …) on [−π/4, π/4].
const S1: f64 = -1.666_666_666_666_663_243_48e-01;
const S2: f64 = 8.333_333_333_322_489_461_24e-03;
const S3: f64 = -1.984_126_982_985_794_931_34e-04;
const S4: f64 = 2.755_731_370_707_006_767_89e-06;
const S5: f64 = -2.505_076_025_340_686_341_95e-08;
const S6: f64 = 1.589_690_995_211_550_102_21e-10;
const C1: f64 = 4.166_666_666_666_660_190_37e-02;
const C2: f64 = -1.388_888_888_887_410_957_49e-03;
const C3: f64 = 2.480_158_728_947_672_941_78e-05;
const C4: f64 = -2.755_731_435_139_066_330_35e-07;
const C5: f64 = 2.087_572_321_298_174_827_90e-09;
const C6: f64 = -1.135_964_755_778_819_482_65e-11;

/// `(sin x, cos x)`.
#[inline(always)]
pub(crate) fn sin_cos(x: f64) -> (f64, f64) {
    // False for NaN too.
    let fast = x.abs() <= FAST_LIMIT;
    if !fast {
        return x.sin_cos();
    }
    let kf = (x * TWO_OVER_PI + ROUND_MAGIC) - ROUND_MAGIC;
    // Exact: kf is an integer with |kf| < 2^17 and PIO2_HI has 33 significant bits.
    let t = x - kf * PIO2_HI;
    let w = kf * PIO2_LO;
    let r = t - w;
    // What the rounding of `t − w` lost (t − w = r + rr exactly up to w's own rounding).
    let rr = (t - r) - w;
    let (s, c) = kernel(r, rr);
    match (kf as i64) & 3 {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    }
}

/// sin and cos of `r + rr` for |r| ≤ π/4 (+ a little), |rr| ≪ ulp(r).
#[inline(always)]
fn kernel(r: f64, rr: f64) -> (f64, f64) {
    let z = r * r;
    let w = z * z;
    // sin: r + r³ S1 + r⁵ (S2 + …) with the first-order tail correction (1 − r²/2) rr.
    let ps = S2 + z * (S3 + z * S4) + z * w * (S5 + z * S6);
    let v = z * r;
    let s = r - ((z * (0.5 * rr - v * ps) - rr) - v * S1);
    // cos: 1 − z/2 + z² (C1 + …) − r rr, with 1 − z/2 split so its rounding error is kept.
    let pc = z * (C1 + z * (C2 + z * C3)) + w * w * (C4 + z * (C5 + z * C6));
    let hz = 0.5 * z;
    let one_m = 1.0 - hz;
    let c = one_m + (((1.0 - one_m) - hz) + (z * pc - r * rr));
    (s, c)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Distance in units in the last place between two finite doubles of the same sign.
    fn ulps(a: f64, b: f64) -> u64 {
        if a == b {
            return 0;
        }
        if a.signum() != b.signum() {
            return u64::MAX;
        }
        (a.to_bits() as i64 - b.to_bits() as i64).unsigned_abs()
    }

    /// Error of one result against the standard library's: ulps, and the absolute error.
    fn check(x: f64) -> Result<(), String> {
        let (s, c) = sin_cos(x);
        let (s0, c0) = x.sin_cos();
        for (name, got, want) in [("sin", s, s0), ("cos", c, c0)] {
            let u = ulps(got, want);
            let abs = (got - want).abs();
            if u > MAX_ULPS && abs > MAX_ABS {
                return Err(format!(
                    "{name}({x:e}) = {got:e}, std {want:e}: {u} ulp, {abs:e} absolute"
                ));
            }
        }
        Ok(())
    }

    const MAX_ULPS: u64 = 1;
    const MAX_ABS: f64 = 1e-20;

    #[test]
    fn dense_sweep_matches_std() {
        // Every 1e-4 rad over ±40 rad (all quadrants many times), then coarser out to the limit.
        let mut x = -40.0;
        while x <= 40.0 {
            check(x).unwrap();
            x += 1e-4;
        }
        let mut x = -1.2 * FAST_LIMIT;
        while x <= 1.2 * FAST_LIMIT {
            check(x).unwrap();
            x += 0.0937;
        }
    }

    #[test]
    fn next_to_multiples_of_half_pi() {
        // The doubles nearest k π/2 (the worst cancellation in the reduction) and their neighbours.
        for k in -70_000i64..=70_000 {
            let x0 = k as f64 * std::f64::consts::FRAC_PI_2;
            let mut x = x0;
            for _ in 0..3 {
                x = x.next_down();
            }
            for _ in 0..7 {
                check(x).unwrap();
                x = x.next_up();
            }
        }
    }

    #[test]
    fn small_special_and_fallback_inputs() {
        for x in [
            0.0,
            -0.0,
            1e-300,
            -1e-300,
            f64::MIN_POSITIVE,
            1e-8,
            -3e-5,
            std::f64::consts::FRAC_PI_4,
            -std::f64::consts::FRAC_PI_4,
            FAST_LIMIT,
            -FAST_LIMIT,
            FAST_LIMIT * 1.000001,
            1e22,
            -1e300,
        ] {
            check(x).unwrap();
        }
        assert_eq!(sin_cos(-0.0).0.to_bits(), (-0.0f64).to_bits());
        for x in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let (s, c) = sin_cos(x);
            assert!(s.is_nan() && c.is_nan(), "{x}");
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig {
            cases: 20_000,
            rng_seed: proptest::test_runner::RngSeed::Fixed(0x0051_4C05),
            failure_persistence: None,
            ..ProptestConfig::default()
        })]
        #[test]
        fn matches_std_in_range(x in -1.5 * FAST_LIMIT..1.5 * FAST_LIMIT) {
            prop_assert!(check(x).is_ok(), "{}", check(x).unwrap_err());
        }
        #[test]
        fn matches_std_near_zero(x in -10.0f64..10.0) {
            prop_assert!(check(x).is_ok(), "{}", check(x).unwrap_err());
        }
    }
}
