use super::*;
use crate::model::sample::bravo_like;
use crate::model::Jacobian;

const G: Vector3<f64> = Vector3::new(0.0, 0.0, -9.80665);

/// The arm the guard is told of, and a true one whose links are `weight` times as heavy and
/// buoyant and whose friction is `friction` times the model's.
fn arms(weight: f64, friction: f64) -> (Model, Model) {
    let p = bravo_like();
    let mut t = p.clone();
    for j in &mut t.joints {
        j.friction_coulomb *= friction;
        j.friction_viscous *= friction;
        for b in &mut j.bodies {
            b.mass_kg *= weight;
            b.volume_m3 *= weight;
        }
    }
    (Model::new(&p).unwrap(), Model::new(&t).unwrap())
}

fn config(model: &Model) -> ForceConfig {
    let mut c = ForceConfig::sensorless(ForceSource::Observer);
    // a Bravo 7's breakaway torque (about 10 N·m), whatever the sample's Coulomb level
    for (i, j) in model.params().joints.iter().enumerate() {
        c.static_friction_nm[i] = j.friction_coulomb.max(10.0);
    }
    c
}

/// The true arm moving at a steady joint velocity `qd` with `f_env` on its tool, for 1.5 s at
/// 200 Hz: its torques as the joints read them (`torque_scale` of the true torque), and the
/// guard's last reading.
fn run(
    weight: f64,
    torque_scale: f64,
    qd: [f64; 6],
    f_env: Vector3<f64>,
    margins: GuardMargins,
) -> GuardReading {
    let (nominal, truth) = arms(weight, 1.2);
    let mut guard = ForceGuard::new(nominal.clone(), config(&nominal), margins);
    let mut ws = truth.workspace();
    let mut jac = Jacobian::zeros();
    let base = BaseMotion::fixed(G);
    let mut q = [0.1, 0.9, 1.4, 0.2, 0.8, 0.1];
    let dt = 0.005;
    let mut last = None;
    for _ in 0..300 {
        // steady velocity: M q̈ = 0, so τ = h(q, q̇) − Jᵀ f_env
        let mut h = [0.0; 6];
        truth
            .bias(&q, &qd, &base, Terms::all(), &mut ws, &mut h)
            .unwrap();
        truth.tool_jacobian(&q, &mut ws, &mut jac).unwrap();
        let mut tau = [0.0; 6];
        for k in 0..6 {
            let jt_f = jac[(0, k)] * f_env.x + jac[(1, k)] * f_env.y + jac[(2, k)] * f_env.z;
            tau[k] = torque_scale * (h[k] - jt_f);
        }
        last = Some(guard.update(&q, &qd, &tau, &base, None, dt).unwrap());
        for k in 0..6 {
            q[k] += qd[k] * dt;
        }
    }
    last.unwrap()
}

const MOVING: [f64; 6] = [0.05, -0.04, 0.06, 0.05, -0.05, 0.04];

#[test]
fn the_true_force_is_within_the_stated_uncertainty_whatever_the_model_error() {
    for weight in [0.85, 1.0, 1.15] {
        for scale in [0.9, 1.1] {
            for f in [
                Vector3::zeros(),
                Vector3::new(30.0, 0.0, -20.0),
                Vector3::new(-10.0, 25.0, 5.0),
            ] {
                let r = run(weight, scale, MOVING, f, GuardMargins::UNCALIBRATED);
                let err = (r.force_n - f).norm();
                assert!(
                    err <= r.uncertainty_n,
                    "weights x{weight}, torques x{scale}, {f:?}: off by {err:.2} N, stated {:.2}",
                    r.uncertainty_n
                );
            }
        }
    }
}

#[test]
fn an_arm_in_free_water_is_never_surely_above_the_limit_but_a_hard_push_is() {
    // the model 15 % off in weight: free water reads a force, within its uncertainty
    let free = run(
        1.15,
        1.0,
        MOVING,
        Vector3::zeros(),
        GuardMargins::UNCALIBRATED,
    );
    assert!(free.force_n.norm() > 1.0, "the model error shows: {free:?}");
    assert!(!free.surely_above(10.0), "{free:?}");
    let hard = Vector3::new(120.0, 0.0, -60.0);
    let push = run(1.15, 1.0, MOVING, hard, GuardMargins::UNCALIBRATED);
    assert!(push.surely_above(50.0), "{push:?}");
    // its uncertainty is of the model's errors, not a constant: exact model, less of it
    let exact = run(1.0, 1.0, MOVING, hard, GuardMargins::CALIBRATED);
    assert!(
        exact.uncertainty_n < push.uncertainty_n,
        "{exact:?} {push:?}"
    );
    assert!((exact.force_n - hard).norm() < 2.0, "{exact:?}");
}

#[test]
fn stuck_joints_widen_the_uncertainty_by_their_breakaway_band() {
    let f = Vector3::new(20.0, 0.0, 0.0);
    let moving = run(1.0, 1.0, MOVING, f, GuardMargins::UNCALIBRATED);
    let stuck = run(1.0, 1.0, [0.0; 6], f, GuardMargins::UNCALIBRATED);
    assert!(
        stuck.uncertainty_n > moving.uncertainty_n + 5.0,
        "{stuck:?} {moving:?}"
    );
    assert!(
        (stuck.force_n - f).norm() <= stuck.uncertainty_n,
        "{stuck:?}"
    );
}

#[test]
fn the_sensor_is_taken_as_read_and_trips_on_its_reading() {
    let (nominal, _) = arms(1.0, 1.0);
    let mut cfg = config(&nominal);
    cfg.source = ForceSource::Sensor;
    let mut guard = ForceGuard::new(nominal, cfg, GuardMargins::UNCALIBRATED);
    let w = ToolWrench {
        force_n: Vector3::new(0.0, 52.0, 0.0),
        moment_nm: Vector3::zeros(),
    };
    let q = [0.1, 0.9, 1.4, 0.2, 0.8, 0.1];
    let r = guard
        .update(
            &q,
            &[0.0; 6],
            &[0.0; 6],
            &BaseMotion::fixed(G),
            Some(&w),
            0.005,
        )
        .unwrap();
    assert_eq!(r.source, ForceSource::Sensor);
    assert_eq!(r.force_n, w.force_n);
    assert!((r.uncertainty_n - (SENSOR_FLOOR_N + SENSOR_SHARE * 52.0)).abs() < 1e-12);
    assert!(r.surely_above(50.0) && !r.surely_above(53.0));
    assert_eq!(r.limiting_force_n(), w.force_n);
    // sensorless, the limiter acts on the lower bound along the force
    let s = GuardReading {
        force_n: Vector3::new(0.0, 0.0, 40.0),
        uncertainty_n: 15.0,
        source: ForceSource::Observer,
        blind: false,
    };
    assert!((s.limiting_force_n() - Vector3::new(0.0, 0.0, 25.0)).norm() < 1e-12);
    assert!(!s.surely_above(30.0) && s.surely_above(20.0));
}

#[test]
fn short_inputs_are_an_error_not_a_panic() {
    let (nominal, _) = arms(1.0, 1.0);
    let mut guard = ForceGuard::new(nominal.clone(), config(&nominal), GuardMargins::CALIBRATED);
    let e = guard.update(
        &[0.0; 3],
        &[0.0; 6],
        &[0.0; 6],
        &BaseMotion::fixed(G),
        None,
        0.005,
    );
    assert!(matches!(e, Err(ControlError::Dimension { .. })), "{e:?}");
}

/// Joints at rest inside their breakaway bands hide a push on the tool: the guard says it is
/// blind. A joint that moves, or one pressed past its band (it would break away), shows the
/// force; so does the sensor.
#[test]
fn stuck_joints_inside_their_bands_make_the_guard_blind() {
    let small = Vector3::new(5.0, 0.0, 0.0);
    let stuck = run(1.0, 1.0, [0.0; 6], small, GuardMargins::UNCALIBRATED);
    assert!(stuck.blind, "{stuck:?}");
    let moving = run(1.0, 1.0, MOVING, small, GuardMargins::UNCALIBRATED);
    assert!(!moving.blind, "{moving:?}");
    let hard = run(
        1.0,
        1.0,
        [0.0; 6],
        Vector3::new(80.0, 0.0, 0.0),
        GuardMargins::UNCALIBRATED,
    );
    assert!(!hard.blind, "{hard:?}");
    let (nominal, _) = arms(1.0, 1.0);
    let mut cfg = config(&nominal);
    cfg.source = ForceSource::Sensor;
    let mut guard = ForceGuard::new(nominal, cfg, GuardMargins::UNCALIBRATED);
    let w = ToolWrench {
        force_n: Vector3::new(5.0, 0.0, 0.0),
        moment_nm: Vector3::zeros(),
    };
    let q = [0.1, 0.9, 1.4, 0.2, 0.8, 0.1];
    let r = guard
        .update(
            &q,
            &[0.0; 6],
            &[0.0; 6],
            &BaseMotion::fixed(G),
            Some(&w),
            0.005,
        )
        .unwrap();
    assert!(!r.blind);
}
