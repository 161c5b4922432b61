// Joint loops index several parallel fixed-size arrays at once.
#![allow(clippy::needless_range_loop)]

use super::*;
use crate::joints::JointLimits;
use crate::model::sample::bravo_like;
use crate::model::{BaseMotion, Model, Terms};
use nalgebra::Vector3;

fn limits(n: usize) -> Vec<JointLimits> {
    (0..n)
        .map(|_| {
            JointLimits::default()
                .with_velocity(0.5)
                .with_position(-1.0, 3.0)
        })
        .collect()
}

#[test]
fn the_sweep_stays_inside_the_limits_and_its_velocity_is_the_positions_rate() {
    let n = 6;
    let center = [0.0, 2.6, 1.0, 0.0, 2.0, -0.95];
    let cfg = ExcitationConfig::default();
    let e = Excitation::new(&center, &limits(n), &cfg).unwrap();
    // joint 5 is 0.05 rad from its stop: less than the margin, no room, not swept
    assert_eq!(e.amplitude_rad()[5], 0.0);
    assert!(e.amplitude_rad()[..5].iter().all(|&a| a > 0.05));
    let (mut q, mut qd) = ([0.0; 6], [0.0; 6]);
    let (mut q2, mut qd2) = ([0.0; 6], [0.0; 6]);
    let h = 1e-5;
    let mut peak = [0.0f64; 6];
    let mut t = 0.0;
    while t < cfg.duration_s {
        e.sample(t, &mut q, &mut qd);
        e.sample(t + h, &mut q2, &mut qd2);
        for i in 0..n {
            let m = if e.amplitude_rad()[i] > 0.0 {
                cfg.margin_rad
            } else {
                0.0
            };
            assert!(
                q[i] >= -1.0 + m - 1e-9 && q[i] <= 3.0 - m + 1e-9,
                "joint {i}"
            );
            assert!(
                ((q2[i] - q[i]) / h - qd[i]).abs() < 1e-3,
                "joint {i} at {t}"
            );
            peak[i] = peak[i].max(qd[i].abs());
        }
        t += 0.01;
    }
    for i in 0..5 {
        assert!(peak[i] <= 0.7 * 0.5 + 1e-9, "joint {i}: {}", peak[i]);
        assert!(peak[i] > 0.2, "joint {i} barely moves: {}", peak[i]);
    }
    // at rest at the centre at both ends
    e.sample(0.0, &mut q, &mut qd);
    assert_eq!(&q[..], &center[..]);
    e.sample(cfg.duration_s, &mut q, &mut qd);
    assert!(q.iter().zip(&center).all(|(a, b)| (a - b).abs() < 1e-12));
    assert!(qd.iter().all(|v| v.abs() < 1e-12));
    // bad sweeps are refused with the field
    let bad = ExcitationConfig {
        ramp_s: 50.0,
        ..cfg
    };
    let err = Excitation::new(&center, &limits(n), &bad).unwrap_err();
    assert!(err.to_string().contains("ramp_s"), "{err}");
    assert!(Excitation::new(&center, &limits(3), &cfg).is_err());
}

/// The arm as the plant the identification sees: the model itself with other torque
/// constants and friction, driven along the sweep by a computed-torque law on the
/// configured model; its currents read with the configured torque constants.
#[test]
fn it_finds_the_torque_constants_and_friction_of_a_mismatched_arm() {
    let nominal = bravo_like();
    let n = nominal.joints.len();
    let kappa = [1.08, 0.93, 1.06, 0.91, 1.04, 0.95];
    let fscale = [0.85, 1.15, 1.2, 0.82, 1.1, 0.9];
    let mut truth = nominal.clone();
    // a geared joint's friction and reflected inertia (heavy against the links)
    let (fc, fv) = (3.0, 8.0);
    for (i, j) in truth.joints.iter_mut().enumerate() {
        j.friction_coulomb = fc * fscale[i];
        j.friction_viscous = fv * fscale[i];
        j.friction_smoothing_velocity = 0.02;
        j.armature_kg_m2 = 0.3;
    }
    let mut configured = truth.clone();
    for j in &mut configured.joints {
        j.friction_coulomb = fc;
        j.friction_viscous = fv;
    }
    // and the links heavier or lighter, bigger or smaller than the configured ones
    let mscale = [1.0, 1.15, 0.85, 1.1, 0.9, 1.1];
    let vscale = [1.0, 0.9, 1.1, 1.0, 1.15, 0.9];
    for (i, j) in truth.joints.iter_mut().enumerate() {
        for b in &mut j.bodies {
            b.mass_kg *= mscale[i];
            b.inertia_com_kg_m2 *= mscale[i];
            b.volume_m3 *= vscale[i];
        }
    }
    let plant = Model::new(&truth).unwrap();
    let model = Model::new(&configured).unwrap();
    let mut pws = plant.workspace();
    let mut mws = model.workspace();
    let base = BaseMotion::fixed(Vector3::new(0.0, 0.0, -9.80665));
    let center = [0.3, 0.8, 1.2, 0.2, 0.9, 0.1];
    let cfg = ExcitationConfig {
        duration_s: 60.0,
        ..ExcitationConfig::default()
    };
    let exc = Excitation::new(&center, &limits(n), &cfg).unwrap();
    let mut id = Identifier::new(&model, IdentifierConfig::default()).unwrap();
    let mut fixed_weights = Identifier::new(
        &model,
        IdentifierConfig {
            mass_scale_std: 1e-9,
            volume_scale_std: 1e-9,
            torque_scale_std: 0.2,
            ..IdentifierConfig::default()
        },
    )
    .unwrap();
    let dt_ctrl = 0.005;
    let sub = 20;
    let dt = dt_ctrl / sub as f64;
    let (mut q, mut qd) = (center, [0.0; 6]);
    let (mut qr, mut qdr) = ([0.0; 6], [0.0; 6]);
    let mut tau = [0.0; 6];
    let mut qdd = [0.0; 6];
    let mut k = 0u32;
    while f64::from(k) * dt_ctrl < cfg.duration_s {
        let t = f64::from(k) * dt_ctrl;
        exc.sample(t, &mut qr, &mut qdr);
        // computed torque on the configured model, its friction included
        let mut a = [0.0; 6];
        for i in 0..n {
            a[i] = 100.0 * (qr[i] - q[i]) + 20.0 * (qdr[i] - qd[i]);
        }
        model
            .inverse_dynamics(&q, &qd, &a, &base, Terms::all(), &mut mws, &mut tau)
            .unwrap();
        // the motors deliver κ × what was asked; the currents read back as asked
        let applied: Vec<f64> = (0..n).map(|i| kappa[i] * tau[i]).collect();
        for _ in 0..sub {
            plant
                .forward_dynamics(
                    &q,
                    &qd,
                    &applied,
                    None,
                    &base,
                    Terms::all(),
                    &mut pws,
                    &mut qdd,
                )
                .unwrap();
            for i in 0..n {
                qd[i] += dt * qdd[i];
                q[i] += dt * qd[i];
            }
        }
        for i in [&mut id, &mut fixed_weights] {
            i.push(&q, &qd, &tau, &base, if k == 0 { 0.0 } else { dt_ctrl })
                .unwrap();
        }
        k += 1;
    }
    let fit = id.solve();
    for i in 0..n {
        let f = &fit[i];
        assert!(f.identified, "joint {i}: {:?}", f.reason);
        assert!(f.windows >= 100, "joint {i}: {} windows", f.windows);
        // what every joint tells: its friction against its torque constant (f / κ), which
        // predicts the torque it needs
        let (c, v) = (fc * fscale[i] / kappa[i], fv * fscale[i] / kappa[i]);
        let (c_hat, v_hat) = (
            f.coulomb_nm / f.torque_scale,
            f.viscous_nm_s_per_rad / f.torque_scale,
        );
        assert!(
            (c_hat / c - 1.0).abs() < 0.02,
            "joint {i}: f_c/κ {c_hat} vs {c}"
        );
        assert!(
            (v_hat / v - 1.0).abs() < 0.02,
            "joint {i}: f_v/κ {v_hat} vs {v}"
        );
        assert!(f.rms_after_nm < 0.1 * f.rms_before_nm, "joint {i}: {f:?}");
    }
    // κ itself where gravity varies along the stroke (the shoulder and the elbow), though
    // the links they carry are 10-15 % heavier or lighter than configured: the links'
    // weights take their error. Held at the configured weights (as this fit was before it
    // fitted them), κ takes it instead and lands 4-9 % off on these two joints.
    let fixed = fixed_weights.solve();
    for i in [1, 2] {
        let k = fit[i].torque_scale;
        assert!(
            (k - kappa[i]).abs() < 0.02,
            "joint {i}: κ {k} vs {}",
            kappa[i]
        );
        let k_fixed = fixed[i].torque_scale;
        assert!(
            (k_fixed - kappa[i]).abs() > 1.5 * (k - kappa[i]).abs() + 0.01,
            "joint {i}: with the weights held, κ {k_fixed} vs {}",
            kappa[i]
        );
    }
    // and the fitted weights are the ones the currents read with the fitted κ show: the
    // model's restoring torque at the sweep's centre is the truth's × κ̂/κ
    let mut cal = configured.clone();
    for (i, j) in cal.joints.iter_mut().enumerate() {
        for b in &mut j.bodies {
            b.mass_kg *= fit[i].mass_scale;
            b.volume_m3 *= fit[i].volume_scale;
        }
    }
    let (mut g_true, mut g_cal, mut g_cfg) = ([0.0; 6], [0.0; 6], [0.0; 6]);
    for (params, g) in [
        (&truth, &mut g_true),
        (&cal, &mut g_cal),
        (&configured, &mut g_cfg),
    ] {
        let m = Model::new(params).unwrap();
        m.gravity_torques(&center, &base.gravity, Terms::all(), &mut m.workspace(), g)
            .unwrap();
    }
    for i in [1, 2] {
        let (seen, c, before) = (
            g_true[i] * fit[i].torque_scale / kappa[i],
            g_cal[i],
            g_cfg[i],
        );
        assert!(
            (c - seen).abs() < 0.01 * seen.abs() && (before - seen).abs() > 0.03 * seen.abs(),
            "joint {i}: restoring torque {c} (configured {before}), seen {seen}"
        );
    }
}

#[test]
fn a_joint_that_never_moves_keeps_its_configured_values() {
    let p = bravo_like();
    let model = Model::new(&p).unwrap();
    let mut id = Identifier::new(&model, IdentifierConfig::default()).unwrap();
    let base = BaseMotion::fixed(Vector3::new(0.0, 0.0, -9.80665));
    let q = [0.1, 0.6, 1.2, 0.2, 0.5, 0.1];
    // joint 0 turns at 0.2 rad/s, the others are still
    let qd = [0.2, 0.0, 0.0, 0.0, 0.0, 0.0];
    let tau = [3.0, 20.0, 5.0, 1.0, 1.0, 0.5];
    for _ in 0..4000 {
        id.push(&q, &qd, &tau, &base, 0.005).unwrap();
    }
    let fit = id.solve();
    assert!(fit[0].windows > 40);
    for f in &fit[1..] {
        assert_eq!(f.windows, 0);
        assert!(!f.identified);
        assert_eq!(f.torque_scale, 1.0);
        assert!(f.reason.unwrap().contains("too few windows"));
    }
    assert_eq!(fit[1].coulomb_nm, p.joints[1].friction_coulomb);
    // a sample of the wrong size is refused, a non-finite one breaks the windows only
    assert!(id.push(&q[..5], &qd, &tau, &base, 0.005).is_err());
    let mut bad = qd;
    bad[0] = f64::NAN;
    id.push(&q, &bad, &tau, &base, 0.005).unwrap();
    assert!(Identifier::new(
        &model,
        IdentifierConfig {
            torque_scale_range: [1.1, 2.0],
            ..IdentifierConfig::default()
        }
    )
    .is_err());
}
