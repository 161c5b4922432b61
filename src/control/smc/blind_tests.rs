//! The force loop's bound while the sensorless estimate is blind.

use nalgebra::Vector3;

use crate::control::{ForceSetpoint, Setpoint, SurfaceFrame};
use crate::joints::JointVec;

use super::super::gains::SmcGains;
use super::{blind_bound, force_loop, SmcData, SmcState, BLIND_MARGIN_N, SEEN_AGAIN_S};

const DT: f64 = 0.005;
const K_C: f64 = 5000.0;

/// A 10 N push along x into a 5 kN/m wall at x = 0, held for `hold_s` at visibility `seen`:
/// the estimate stays at `estimate_n` (what joints held by their friction last showed) while
/// the tool creeps toward the reference through stick-slip (10 % of the gap per second). The
/// target is 2 mm into the wall and the loop's offset starts at `offset_m`, as a biased
/// estimate left it. Returns the true push every cycle.
fn hold(g: &SmcGains, seen: f64, estimate_n: f64, offset_m: f64, hold_s: f64) -> Vec<f64> {
    let dir = Vector3::x();
    let mut sp = Setpoint::hold(JointVec::zeros(6));
    sp.force = Some(ForceSetpoint {
        force_n: 10.0,
        direction: dir,
        surface: SurfaceFrame::Unknown,
    });
    let mut st = SmcState {
        force_integral_m: offset_m,
        push_filtered: estimate_n,
        ..SmcState::default()
    };
    let mut d = SmcData::new(6);
    d.target.position_m = dir * 0.002;
    d.f_env = -dir * estimate_n;
    d.seen = seen;
    let mut x = 0.002;
    let mut truth = Vec::new();
    for _ in 0..(hold_s / DT) as usize {
        d.pose.translation = dir * x;
        force_loop(g, &mut st, &mut d, &sp, DT);
        x += 0.1 * (d.x_c.dot(&dir) - x) * DT;
        truth.push(K_C * x.max(0.0));
    }
    truth
}

/// The least-squares slope of `y` over the last `tail_s` seconds, per second.
fn trend(y: &[f64], tail_s: f64) -> f64 {
    let y = &y[y.len() - (tail_s / DT) as usize..];
    let n = y.len() as f64;
    let tm = (n - 1.0) / 2.0 * DT;
    let ym = y.iter().sum::<f64>() / n;
    let (mut sxy, mut sxx) = (0.0, 0.0);
    for (i, v) in y.iter().enumerate() {
        let t = i as f64 * DT - tm;
        sxy += t * (v - ym);
        sxx += t * t;
    }
    sxy / sxx
}

/// Blind, the estimate stale at 9.8 N while the arm creeps on toward a reference 0.8 mm
/// deeper: unbounded (seen), the true push climbs on toward 14 N, the creep our plant shows;
/// bounded, it goes no deeper than the estimate's 0.2 N shortfall and the margin ask for, and
/// then stays.
#[test]
fn a_blind_estimate_does_not_drive_a_growing_push() {
    let g = SmcGains::default();
    let truth = hold(&g, 0.0, 9.8, 0.0008, 6.0);
    let peak = truth.iter().cloned().fold(f64::MIN, f64::max);
    assert!(
        peak <= 10.0 + 0.2 + BLIND_MARGIN_N + 1e-6,
        "the push rose to {peak:.2} N"
    );
    let slope = trend(&truth, 3.0);
    assert!(slope.abs() < 0.05, "the push still moves at {slope:.3} N/s");
    // the same estimate, seen: nothing bounds the loop, and the push follows its reference
    let seen = hold(&g, 1.0, 9.8, 0.0008, 6.0);
    assert!(trend(&seen, 3.0) > 0.2, "{:.3} N/s", trend(&seen, 3.0));
}

/// Blind, the integral moves at most the push stuck joints can hide (`contact_spring_max_n`
/// through the design stiffness) from where it was, either way.
#[test]
fn a_blind_integral_is_bounded() {
    let g = SmcGains::default();
    let dir = Vector3::x();
    let d = SmcData::new(6);
    let mut st = SmcState {
        force_integral_m: 0.001,
        ..SmcState::default()
    };
    let room = g.contact_spring_max_n / g.contact_stiffness_n_per_m;
    blind_bound(&g, &mut st, &d, &dir, 0.2, true, DT);
    st.force_integral_m = 0.01;
    blind_bound(&g, &mut st, &d, &dir, 0.2, true, DT);
    assert!((st.force_integral_m - (0.001 + room)).abs() < 1e-12);
    st.force_integral_m = -0.01;
    blind_bound(&g, &mut st, &d, &dir, 0.2, true, DT);
    assert!((st.force_integral_m - (0.001 - room)).abs() < 1e-12);
}

/// A blind spell's bound is let go only after the estimate has seen for a while: a joint
/// that slips for a cycle does not give the loop a fresh allowance. The cap only tightens,
/// and moves with a surface the base carries into the tool.
#[test]
fn a_short_slip_keeps_the_blind_bound() {
    let g = SmcGains::default();
    let dir = Vector3::x();
    let mut d = SmcData::new(6);
    let mut st = SmcState::default();
    d.pose.translation = dir * 0.002;
    blind_bound(&g, &mut st, &d, &dir, 1.0, true, DT);
    let cap = 0.002 + (1.0 + BLIND_MARGIN_N) / g.contact_stiffness_n_per_m;
    assert_eq!(st.blind.map(|h| h.cap_m), Some(cap));
    // seen for a cycle, blind again deeper: the same cap
    blind_bound(&g, &mut st, &d, &dir, 1.0, false, DT);
    d.pose.translation = dir * 0.003;
    blind_bound(&g, &mut st, &d, &dir, 1.0, true, DT);
    assert_eq!(st.blind.map(|h| h.cap_m), Some(cap));
    // pushed back by the surface, or the estimate up to the target: it tightens
    d.pose.translation = dir * 0.0015;
    blind_bound(&g, &mut st, &d, &dir, 0.0, true, DT);
    let tight = 0.0015 + BLIND_MARGIN_N / g.contact_stiffness_n_per_m;
    assert_eq!(st.blind.map(|h| h.cap_m), Some(tight));
    // the base carried into the surface at 1 mm/s for a cycle: 5 µm less
    d.surface_rate_m_s = 0.001;
    blind_bound(&g, &mut st, &d, &dir, 0.0, true, DT);
    let moved = st.blind.map(|h| h.cap_m).unwrap_or(f64::NAN);
    assert!((moved - (tight - 0.001 * DT)).abs() < 1e-12, "{moved}");
    // seen for longer than SEEN_AGAIN_S: let go
    for _ in 0..((SEEN_AGAIN_S / DT) as usize + 1) {
        blind_bound(&g, &mut st, &d, &dir, 1.0, false, DT);
    }
    assert_eq!(st.blind, None);
}
