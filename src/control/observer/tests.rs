// Joint loops index several parallel fixed-size arrays at once.
#![allow(clippy::needless_range_loop)]

use super::*;
use crate::control::{ForceSource, ToolWrench};
use crate::model::sample::bravo_like;
use crate::model::{BaseMotion, Jacobian, JointMatrix, Model, Terms, Workspace, Wrench, MAX_DOF};
use nalgebra::Vector3;

/// A constant force on the tool of a moving, gravity-loaded arm (the plant is the model
/// itself, torque from a joint PD): the observer's force converges to it within 5%.
#[test]
fn momentum_observer_finds_a_constant_tool_force() {
    let p = bravo_like();
    let model = Model::new(&p).unwrap();
    let mut ws = model.workspace();
    let n = model.dof();
    let base = BaseMotion::fixed(Vector3::new(0.0, 0.0, -9.80665));
    let f_env = Vector3::new(4.0, -3.0, 8.0);
    // forward_dynamics takes the wrench the tool exerts: minus the environment's
    let w = Wrench::new(-f_env.x, -f_env.y, -f_env.z, 0.0, 0.0, 0.0);
    let mut obs = MomentumObserver::new(n, ObserverGains::default());
    let q0 = [0.1, 0.6, 1.2, 0.2, 0.5, 0.1];
    let mut q = q0;
    let mut qd = [0.0; 6];
    let dt = 1e-3;
    let mut jac = Jacobian::zeros();
    let mut g = [0.0; 6];
    let mut est = Vector3::zeros();
    let mut m = JointMatrix::zeros();
    model
        .mass_matrix(&q0, Terms::all(), &mut ws, &mut m)
        .unwrap();
    for k in 0..3000 {
        let t = k as f64 * dt;
        model
            .gravity_torques(&q, &base.gravity, Terms::all(), &mut ws, &mut g)
            .unwrap();
        let mut tau = [0.0; 6];
        for i in 0..n {
            let target = q0[i] + 0.2 * (1.5 * t + i as f64).sin();
            // a 5 rad/s PD on each joint's own inertia (the plant steps at 1 ms)
            tau[i] = g[i] + m[(i, i)] * (25.0 * (target - q[i]) - 10.0 * qd[i]);
        }
        obs.update(&model, &mut ws, &q, &qd, &tau, &base, dt)
            .unwrap();
        model.tool_jacobian(&q, &mut ws, &mut jac).unwrap();
        est = tool_force_from_residual(&jac, n, obs.residual(), 1e-3);
        let mut qdd = [0.0; 6];
        model
            .forward_dynamics(
                &q,
                &qd,
                &tau,
                Some(&w),
                &base,
                Terms::all(),
                &mut ws,
                &mut qdd,
            )
            .unwrap();
        for i in 0..n {
            qd[i] += dt * qdd[i];
            q[i] += dt * qd[i];
        }
    }
    let err = (est - f_env).norm() / f_env.norm();
    assert!(
        err < 0.05,
        "estimate {est:?} vs {f_env:?}: {:.1}%",
        err * 100.0
    );
}

/// The torque is taken `torque_delay_s` late, interpolated between the cycles: with a
/// ramp of one N·m per cycle, 1.5 cycles late reads 1.5 N·m less; never more than the
/// samples seen since a reset, nor more than two cycles.
#[test]
fn the_torque_is_taken_late_by_the_configured_delay() {
    let model = Model::new(&bravo_like()).unwrap();
    let mut est = ForceEstimator::new(
        &model,
        ForceConfig {
            torque_delay_s: 0.0075,
            ..ForceConfig::default()
        },
    );
    let got: Vec<f64> = (0..5)
        .map(|k| est.delayed_torque(&[k as f64; 6], 0.005)[0])
        .collect();
    assert_eq!(got, vec![0.0, 0.0, 0.5, 1.5, 2.5]);
    est.reset();
    assert_eq!(est.delayed_torque(&[7.0; 6], 0.005)[3], 7.0, "reset");
    // ten cycles asked for: two at most
    est.cfg.torque_delay_s = 0.05;
    for k in 0..4 {
        est.delayed_torque(&[k as f64; 6], 0.005);
    }
    assert_eq!(est.delayed_torque(&[4.0; 6], 0.005)[0], 2.0);
    // none: as read
    est.cfg.torque_delay_s = 0.0;
    assert_eq!(est.delayed_torque(&[9.0; 6], 0.005)[0], 9.0);
}

/// An arm in free motion whose reported velocity comes through a 40 Hz first-order filter
/// (as the simulated joints' does), under a torque that changes from cycle to cycle (a
/// robust term's chatter): the momentum lags the torque, and the observer reads the
/// changes of the torque as a force. Taken [`VELOCITY_LAG_S`] late, the torque lines up
/// with the momentum and the phantom force shrinks (here 0.46 N RMS as read; 0.31, 0.21,
/// 0.22, 0.35 and 0.51 N at 1, 2, 3, 4 and 5 ms: the interpolation between cycles smooths
/// as well as delays, so less than the filter's 4 ms is best).
#[test]
fn a_torque_delayed_like_the_velocity_reads_less_force_in_free_motion() {
    let model = Model::new(&bravo_like()).unwrap();
    let n = model.dof();
    let base = BaseMotion::fixed(Vector3::new(0.0, 0.0, -9.80665));
    let phantom = |delay_s: f64| {
        let mut ws = model.workspace();
        let mut est = ForceEstimator::new(
            &model,
            ForceConfig {
                torque_delay_s: delay_s,
                ..ForceConfig::default()
            },
        );
        let q0 = [0.1, 0.6, 1.2, 0.2, 0.5, 0.1];
        let (mut q, mut qd, mut qd_read) = (q0, [0.0; 6], [0.0; 6]);
        let (plant_dt, every) = (1e-3, 5);
        let alpha = 1.0 - (-std::f64::consts::TAU * 40.0 * plant_dt).exp();
        let (mut m, mut jac, mut g) = (JointMatrix::zeros(), Jacobian::zeros(), [0.0; 6]);
        let (mut sum, mut count) = (0.0, 0);
        let mut tau = [0.0; 6];
        let mut lcg: u64 = 7;
        for k in 0..4000 {
            let t = k as f64 * plant_dt;
            if k % every == 0 {
                // the cycle: read (the filtered velocity), estimate, command
                model
                    .mass_matrix(&q, Terms::all(), &mut ws, &mut m)
                    .unwrap();
                model.tool_jacobian(&q, &mut ws, &mut jac).unwrap();
                let (h, h_nf, _) = bias_at(&model, &mut ws, &q, &qd_read, &base);
                let terms = EstimatorTerms {
                    mass: &m,
                    bias: &h,
                    bias_no_friction: &h_nf,
                    jacobian: &jac,
                };
                let (f, _) = est.update(&terms, &qd_read, &tau, None, plant_dt * every as f64);
                if t > 1.0 {
                    sum += f.norm_squared();
                    count += 1;
                }
                model
                    .gravity_torques(&q, &base.gravity, Terms::all(), &mut ws, &mut g)
                    .unwrap();
                for i in 0..n {
                    let target = q0[i] + 0.3 * (3.0 * t + i as f64).sin();
                    // and a robust term's chatter: ±2 N·m, changing from cycle to cycle
                    lcg = lcg
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    let chatter = 2.0 * (((lcg >> 33) as f64 / (1u64 << 31) as f64) - 0.5);
                    tau[i] =
                        g[i] + m[(i, i)] * (100.0 * (target - q[i]) - 20.0 * qd[i]) + 2.0 * chatter;
                }
            }
            let mut qdd = [0.0; 6];
            model
                .forward_dynamics(&q, &qd, &tau, None, &base, Terms::all(), &mut ws, &mut qdd)
                .unwrap();
            for i in 0..n {
                qd[i] += plant_dt * qdd[i];
                q[i] += plant_dt * qd[i];
                qd_read[i] += alpha * (qd[i] - qd_read[i]);
            }
        }
        (sum / count as f64).sqrt()
    };
    let (as_read, lined_up) = (phantom(0.0), phantom(VELOCITY_LAG_S));
    assert!(
        as_read > 0.3,
        "the filter's lag reads as a force: {as_read:.3} N ({lined_up:.3} N delayed)"
    );
    assert!(
        lined_up < 0.6 * as_read,
        "delayed {lined_up:.3} N, as read {as_read:.3} N"
    );
}

#[test]
fn residual_dead_band_at_rest_and_friction_removed_in_motion() {
    let mut p = bravo_like();
    for j in &mut p.joints {
        j.friction_coulomb = 5.0;
        j.friction_viscous = 10.0;
        j.friction_smoothing_velocity = 0.01;
    }
    let model = Model::new(&p).unwrap();
    let mut res = TorqueResidual::new(&model, ResidualConfig::default());
    let m = JointMatrix::zeros();
    let h = [0.0; 6];
    // at rest: 3 N·m of unexplained torque is inside the stiction band
    for _ in 0..200 {
        res.update_with_terms(&m, &h, &[0.0; 6], &[3.0; 6], 0.005);
    }
    assert!(res.residual().iter().all(|r| r.abs() < 1e-9));
    // moving at 0.5 rad/s with 2 N·m more than the friction: an external −2 N·m remains
    let mut res = TorqueResidual::new(&model, ResidualConfig::default());
    let tau = [5.0 * (50.0f64).tanh() + 10.0 * 0.5 + 2.0; 6];
    for _ in 0..400 {
        res.update_with_terms(&m, &h, &[0.5; 6], &tau, 0.005);
    }
    assert!(res.residual().iter().all(|r| (r + 2.0).abs() < 1e-3));
}

/// A Bravo-like arm with a Bravo's friction (Coulomb 6.5 N·m, viscous 20 N·m·s/rad) at
/// rest in a fixed pose: the model, the pose, M and the tool Jacobian there, the base.
fn arm_at_rest() -> (Model, [f64; 6], JointMatrix, Jacobian, BaseMotion) {
    let mut p = bravo_like();
    for j in &mut p.joints {
        j.friction_coulomb = 6.5;
        j.friction_viscous = 20.0;
        j.friction_smoothing_velocity = 0.01;
    }
    let model = Model::new(&p).unwrap();
    let mut ws = model.workspace();
    let q = [0.1, 0.6, 1.2, 0.2, 0.5, 0.1];
    let mut m = JointMatrix::zeros();
    let mut jac = Jacobian::zeros();
    model
        .mass_matrix(&q, Terms::all(), &mut ws, &mut m)
        .unwrap();
    model.tool_jacobian(&q, &mut ws, &mut jac).unwrap();
    let base = BaseMotion::fixed(Vector3::new(0.0, 0.0, -9.80665));
    (model, q, m, jac, base)
}

type Torques = [f64; 6];

/// The bias with and without friction, and the restoring torques, at (q, q̇).
fn bias_at(
    model: &Model,
    ws: &mut Workspace,
    q: &[f64],
    qd: &[f64],
    base: &BaseMotion,
) -> (Torques, Torques, Torques) {
    let no_friction = Terms {
        friction: false,
        ..Terms::all()
    };
    let (mut h, mut h_nf, mut g) = ([0.0; 6], [0.0; 6], [0.0; 6]);
    model.bias(q, qd, base, Terms::all(), ws, &mut h).unwrap();
    model.bias(q, qd, base, no_friction, ws, &mut h_nf).unwrap();
    model
        .gravity_torques(q, &base.gravity, Terms::all(), ws, &mut g)
        .unwrap();
    (h, h_nf, g)
}

/// An arm at rest whose measured velocity is a few mrad/s of noise (encoder quantisation):
/// through the model's narrow smooth sign the Coulomb term flips with the noise, and the
/// observer without the stiction rule reads a contact that is not there; with the rule
/// (the default) it does not.
#[test]
fn velocity_noise_at_rest_does_not_read_as_a_contact() {
    let (model, q, m, jac, base) = arm_at_rest();
    let n = model.dof();
    let worst = |cfg: ForceConfig| {
        let mut est = ForceEstimator::new(&model, cfg);
        let mut ws = model.workspace();
        let mut worst: f64 = 0.0;
        for k in 0..2000 {
            // the joints stand still; the motors hold gravity exactly; the velocity reads
            // ±4 mrad/s of slow noise (a quantised position through a velocity filter
            // wanders at a few hertz: here 2 Hz, a phase per joint)
            let t = k as f64 * 0.005;
            let qd: Vec<f64> = (0..n)
                .map(|i| 0.004 * (std::f64::consts::TAU * 2.0 * t + i as f64).sin())
                .collect();
            let (h, h_nf, g) = bias_at(&model, &mut ws, &q, &qd, &base);
            let terms = EstimatorTerms {
                mass: &m,
                bias: &h,
                bias_no_friction: &h_nf,
                jacobian: &jac,
            };
            let (f, _) = est.update(&terms, &qd, &g, None, 0.005);
            if k > 200 {
                worst = worst.max(f.norm());
            }
        }
        worst
    };
    // the rule needs the breakaway torque (a Bravo's: about 10 N·m)
    let with_breakaway = ForceConfig {
        static_friction_nm: [10.0; MAX_DOF],
        ..ForceConfig::default()
    };
    let without = worst(ForceConfig {
        stiction_hold: false,
        ..with_breakaway
    });
    let with = worst(with_breakaway);
    // and without one the rule leaves the joints alone
    let unknown = worst(ForceConfig::default());
    assert!((unknown - without).abs() < 1e-9, "{unknown} N, {without} N");
    assert!(
        without > 5.0,
        "without the rule the noise reads {without} N"
    );
    assert!(
        with < 0.5,
        "with the rule {with} N (without it {without} N)"
    );
}

/// The stiction rule on one stuck joint of a Bravo-like arm (breakaway 10 N·m, Coulomb
/// 6.5): a torque the joint's friction can hold leaves the estimate where it was; beyond
/// the band the estimate follows the excess; and when the joint slips again the observer
/// goes on from the kept value instead of the friction it saw while stuck.
#[test]
fn the_stiction_rule_keeps_what_a_stuck_joint_cannot_tell() {
    let (model, q, m, jac, base) = arm_at_rest();
    let mut ws = model.workspace();
    let cfg = ForceConfig {
        static_friction_nm: [10.0; MAX_DOF],
        ..ForceConfig::default()
    };
    let mut est = ForceEstimator::new(&model, cfg);
    // joint 1 holds `extra` N·m above gravity at speed `v` for `steps` cycles; the external
    // torque it reports through the rule
    let mut run = |est: &mut ForceEstimator, extra: f64, v: f64, steps: usize| {
        let mut qd = [0.0; 6];
        qd[1] = v;
        let (h, h_nf, g) = bias_at(&model, &mut ws, &q, &qd, &base);
        let mut tau = g;
        tau[1] += extra;
        let terms = EstimatorTerms {
            mass: &m,
            bias: &h,
            bias_no_friction: &h_nf,
            jacobian: &jac,
        };
        let mut peak: f64 = 0.0;
        for _ in 0..steps {
            let (f, _) = est.update(&terms, &qd, &tau, None, 0.005);
            peak = peak.max(f.norm());
        }
        (est.held[1], peak)
    };
    run(&mut est, 0.0, 0.0, 50);
    // 8 N·m held by a stuck joint: within its 10 N·m, the estimate stays at zero
    let (held, peak) = run(&mut est, 8.0, 0.0, 400);
    assert!(held.abs() < 1e-9 && peak < 1e-6, "{held} N·m, {peak} N");
    // the observer without the rule takes all 8 N·m for an external torque
    assert!((est.observer().residual()[1] + 8.0).abs() < 0.05);
    // 14 N·m: the 4 N·m beyond the band is an external torque (against the push)
    let (held, _) = run(&mut est, 14.0, 0.0, 400);
    assert!((held + 4.0).abs() < 0.05, "{held} N·m");
    // back to 8 N·m (the contact may still be there): nothing tells, the 4 N·m stays
    let (held, _) = run(&mut est, 8.0, 0.0, 400);
    assert!((held + 4.0).abs() < 0.05, "{held} N·m");
    // the joint slips at 0.2 rad/s with exactly the model's friction applied: no external
    // torque; the estimate goes from the kept −4 N·m towards 0 without passing through the
    // −8 N·m the observer held while stuck
    let fric = 20.0 * 0.2 + 6.5 * (0.2f64 / 0.01).tanh();
    let (first, _) = run(&mut est, fric, 0.2, 1);
    assert!((first + 4.0).abs() < 0.05, "{first} N·m at breakaway");
    let (held, _) = run(&mut est, fric, 0.2, 400);
    assert!(held.abs() < 0.05, "{held} N·m after slipping");
}

/// The estimate's visibility of a force: 0 with every joint that carries it stuck, the
/// moving joints' share of its torque otherwise, 1 for the sensor and without the rule.
#[test]
fn a_force_carried_only_by_stuck_joints_is_not_seen() {
    let (model, q, m, jac, base) = arm_at_rest();
    let n = model.dof();
    let cfg = ForceConfig {
        static_friction_nm: [10.0; MAX_DOF],
        ..ForceConfig::default()
    };
    let d = Vector3::new(1.0, 0.0, 0.0);
    let carried: Vec<f64> = (0..n)
        .map(|k| (jac[(0, k)] * d.x + jac[(1, k)] * d.y + jac[(2, k)] * d.z).powi(2))
        .collect();
    let total: f64 = carried.iter().sum();
    let mover = (0..n)
        .max_by(|&a, &b| carried[a].total_cmp(&carried[b]))
        .unwrap();
    assert!(carried[mover] > 0.1 * total && carried[mover] < 0.99 * total);
    let step = |est: &mut ForceEstimator, qd: &[f64; 6], sensor: Option<&ToolWrench>| {
        let mut ws = model.workspace();
        let (h, h_nf, g) = bias_at(&model, &mut ws, &q, qd, &base);
        let terms = EstimatorTerms {
            mass: &m,
            bias: &h,
            bias_no_friction: &h_nf,
            jacobian: &jac,
        };
        est.update(&terms, qd, &g, sensor, 0.005);
    };
    let mut est = ForceEstimator::new(&model, cfg);
    step(&mut est, &[0.0; 6], None);
    assert_eq!(est.visibility(&jac, &d), 0.0, "every joint stuck");
    let mut qd = [0.0; 6];
    qd[mover] = 0.2;
    step(&mut est, &qd, None);
    let seen = est.visibility(&jac, &d);
    assert!((seen - carried[mover] / total).abs() < 1e-9, "{seen}");
    // the same arm all stuck, but read by the sensor, or by the observer without the rule
    let mut with_sensor =
        ForceEstimator::new(&model, ForceConfig::with_source(ForceSource::Sensor));
    let w = ToolWrench {
        force_n: Vector3::new(0.0, 0.0, 5.0),
        moment_nm: Vector3::zeros(),
    };
    step(&mut with_sensor, &[0.0; 6], Some(&w));
    assert_eq!(with_sensor.visibility(&jac, &d), 1.0);
    let mut no_rule = ForceEstimator::new(
        &model,
        ForceConfig {
            stiction_hold: false,
            ..cfg
        },
    );
    step(&mut no_rule, &[0.0; 6], None);
    assert_eq!(no_rule.visibility(&jac, &d), 1.0);
}

/// The contact spring: seen, it follows the estimate within its time constant; blind, it
/// carries the push on through the motion alone (k d·v per second) and ignores the
/// estimate; in between, in proportion; never below zero; a bad input resets it.
#[test]
fn the_contact_spring_follows_the_estimate_it_sees_and_the_motion_it_does_not() {
    let dt = 0.005;
    let (k, tau) = (5000.0, 0.05);
    let free = SpringParams {
        stiffness_n_per_m: k,
        time_s: tau,
        max_offset_n: 0.0,
    };
    let mut s = ContactSpring::default();
    // the first step is the estimate
    assert_eq!(s.update(10.0, 0.0, 1.0, &free, dt), 10.0);
    // seen, still: a step of the estimate to 12 N is followed as a first-order lag of tau
    let mut p = 0.0;
    for _ in 0..10 {
        p = s.update(12.0, 0.0, 1.0, &free, dt);
    }
    let expect = 12.0 - 2.0 * (1.0 - dt / tau).powi(10);
    assert!((p - expect).abs() < 1e-9, "{p} against {expect}");
    // blind: the estimate (stuck at 12, now reading 3) is ignored, and 1 mm/s into the
    // surface for 0.2 s adds 1 N
    let start = p;
    for _ in 0..40 {
        p = s.update(3.0, 0.001, 0.0, &free, dt);
    }
    assert!((p - (start + 1.0)).abs() < 1e-9, "{p}");
    // half seen: pulled toward the estimate at half the rate
    let before = p;
    let half = s.update(3.0, 0.0, 0.5, &free, dt);
    assert!((half - (before + 0.5 * dt / tau * (3.0 - before))).abs() < 1e-9);
    // moving off the surface while blind: down to zero, not below
    for _ in 0..400 {
        p = s.update(3.0, -0.01, 0.0, &free, dt);
    }
    assert_eq!(p, 0.0);
    // a bad input returns the estimate and starts afresh from it
    assert_eq!(s.update(7.0, f64::NAN, 1.0, &free, dt), 7.0);
    assert_eq!(s.update(8.0, 0.002, 0.0, &free, dt), 8.0);
    // bounded: 10 mm/s for 1 s while blind (a velocity bias) would be 50 N; it stays within
    // 6 N of the estimate
    let capped = SpringParams {
        max_offset_n: 6.0,
        ..free
    };
    let mut s = ContactSpring::default();
    for _ in 0..200 {
        p = s.update(10.0, 0.01, 0.0, &capped, dt);
    }
    assert_eq!(p, 16.0);
    // off (no time constant): the estimate as it is
    let off = SpringParams {
        time_s: 0.0,
        ..free
    };
    assert_eq!(s.update(4.0, 0.002, 0.0, &off, dt), 4.0);
}
