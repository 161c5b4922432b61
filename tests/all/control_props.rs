//! Every law's output is finite for random and extreme inputs (NaN, infinities, huge angles
//! and rates, wild setpoints), and a singular pose never yields torques beyond the limits.

use mavarm::control::*;
use mavarm::joints::{JointLimits, JointVec};
use mavarm::model::sample::{alpha_like, bravo_like};
use mavarm::model::{BaseMotion, ModelParams};
use nalgebra::{UnitQuaternion, Vector3};
use proptest::prelude::*;

fn value() -> impl Strategy<Value = f64> {
    prop_oneof![
        6 => -4.0..4.0f64,
        2 => -1e3..1e3f64,
        1 => Just(1e12),
        1 => Just(-1e12),
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(0.0),
    ]
}

fn vec3() -> impl Strategy<Value = Vector3<f64>> {
    (value(), value(), value()).prop_map(|(a, b, c)| Vector3::new(a, b, c))
}

fn limits(n: usize) -> Vec<JointLimits> {
    vec![
        JointLimits::default()
            .with_position(-3.0, 3.0)
            .with_velocity(1.0)
            .with_effort(30.0);
        n
    ]
}

fn laws(p: &ModelParams, force: ForceSource) -> Vec<AnyController> {
    let opts = BuildOptions {
        force: ForceConfig::with_source(force),
        tuning: Default::default(),
        ..BuildOptions::new(0.005)
    };
    ControllerKind::ALL
        .into_iter()
        .map(|k| AnyController::build(k, p, &opts).unwrap())
        .collect()
}

#[derive(Debug, Clone)]
struct Case {
    q: Vec<f64>,
    qd: Vec<f64>,
    tau: Vec<f64>,
    sp_q: Vec<f64>,
    tool: Vector3<f64>,
    rot: (f64, f64, f64),
    force: Option<(f64, Vector3<f64>)>,
    gravity: Vector3<f64>,
    omega: Vector3<f64>,
    accel: Vector3<f64>,
    sensor: Option<Vector3<f64>>,
    dt: f64,
    alpha: bool,
    source: u8,
}

fn case() -> impl Strategy<Value = Case> {
    (
        (
            prop::collection::vec(value(), 6),
            prop::collection::vec(value(), 6),
            prop::collection::vec(value(), 6),
            prop::collection::vec(value(), 6),
        ),
        (vec3(), (value(), value(), value())),
        (prop::option::of((value(), vec3())), vec3(), vec3(), vec3()),
        (prop::option::of(vec3()), value(), any::<bool>(), 0u8..3),
    )
        .prop_map(
            |(
                (q, qd, tau, sp_q),
                (tool, rot),
                (force, gravity, omega, accel),
                (sensor, dt, alpha, source),
            )| Case {
                q,
                qd,
                tau,
                sp_q,
                tool,
                rot,
                force,
                gravity,
                omega,
                accel,
                sensor,
                dt,
                alpha,
                source,
            },
        )
}

proptest! {
    // A fixed seed: the same 256 cases every run, and a failure reproduces.
    #![proptest_config(ProptestConfig {
        cases: 256,
        rng_seed: proptest::test_runner::RngSeed::Fixed(0x5EED_C0DE),
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    #[test]
    fn every_output_is_finite(c in case()) {
        let p = if c.alpha { alpha_like() } else { bravo_like() };
        let n = p.joints.len();
        let source = [ForceSource::Observer, ForceSource::Residual, ForceSource::Sensor][c.source as usize];
        let q = JointVec::from_slice(&c.q[..n]).unwrap();
        let qd = JointVec::from_slice(&c.qd[..n]).unwrap();
        let tau = JointVec::from_slice(&c.tau[..n]).unwrap();
        let mut base = BaseMotion::fixed(c.gravity);
        base.omega = c.omega;
        base.linear_acceleration = c.accel;
        let rot = UnitQuaternion::from_euler_angles(c.rot.0, c.rot.1, c.rot.2);
        let sp = Setpoint {
            q: JointVec::from_slice(&c.sp_q[..n]).unwrap(),
            qd: JointVec::zeros(n),
            tool: Some(ToolSetpoint::at(c.tool, Some(rot))),
            force: c.force.map(|(f, d)| ForceSetpoint { force_n: f, direction: d, surface: SurfaceFrame::Earth }),
            contact_expected: false,
        };
        let wrench = c.sensor.map(|f| ToolWrench { force_n: f, moment_nm: Vector3::zeros() });
        let limiter = Limiter::new(&limits(n), LimiterConfig::default());
        let mut stats = LimiterStats::default();
        for mut law in laws(&p, source) {
            // a sane cycle first (the laws have state), then the case twice
            let q0 = JointVec::from_slice(&[0.1, 0.6, 2.0, 1.0, 1.3, 0.1][..n]).unwrap();
            let z = JointVec::zeros(n);
            let fixed = BaseMotion::fixed(Vector3::new(0.0, 0.0, -9.81));
            let hold = Setpoint::hold(q0);
            let sane = ControlInput {
                dt_s: 0.005, q: &q0, qd: &z, tau_measured: &z, base: &fixed,
                setpoint: &hold, sensor_wrench: None,
            };
            let mut out = ControlOutput::zeros(n);
            law.update(&sane, &mut out).unwrap();
            for _ in 0..2 {
                let input = ControlInput {
                    dt_s: c.dt, q: &q, qd: &qd, tau_measured: &tau, base: &base,
                    setpoint: &sp, sensor_wrench: wrench.as_ref(),
                };
                law.update(&input, &mut out).unwrap();
                prop_assert!(out.torque_nm.is_finite(), "{}: {:?}", law.name(), out.torque_nm);
                if let Some(f) = out.force_estimate_n {
                    prop_assert!(f.iter().all(|x| x.is_finite()), "{}: estimate {f:?}", law.name());
                }
                let mut t = out.torque_nm;
                limiter.apply(&LimiterInput { q: &q, qd: &qd, jacobian: None,
                    contact_force_n: out.force_estimate_n }, &mut t, &mut stats);
                prop_assert!(t.is_finite());
                prop_assert!(t.iter().all(|x| x.abs() <= 30.0));
            }
            // and it recovers on a sane input afterwards
            law.update(&sane, &mut out).unwrap();
            prop_assert!(out.torque_nm.is_finite());
        }
    }
}

/// At a wrist singularity of the Bravo, with a target far out of reach: the law stops task
/// motion and says so, and after the limiter no torque exceeds its limit.
#[test]
fn a_singular_pose_never_yields_torques_beyond_the_limits() {
    let p = bravo_like();
    let n = 6;
    // the wrist's condition number here is about 1e5 (weighted)
    let q = JointVec::from_slice(&[0.1, 0.6, 0.8, 0.2, 1.3, 0.1]).unwrap();
    let lims = limits(n);
    let limiter = Limiter::new(&lims, LimiterConfig::default());
    let mut stats = LimiterStats::default();
    let mut smc = Smc::for_period(&p, 0.005, ForceConfig::default()).unwrap();
    let base = BaseMotion::fixed(Vector3::new(0.0, 0.0, -9.81));
    let z = JointVec::zeros(n);
    let sp = Setpoint {
        tool: Some(ToolSetpoint::at(
            Vector3::new(2.0, -1.0, 1.5),
            Some(UnitQuaternion::from_euler_angles(1.0, 2.0, 3.0)),
        )),
        force: Some(ForceSetpoint {
            force_n: 200.0,
            direction: Vector3::x(),
            surface: SurfaceFrame::Earth,
        }),
        ..Setpoint::hold(q)
    };
    let mut out = ControlOutput::zeros(n);
    let mut jac = mavarm::model::Jacobian::zeros();
    let model = mavarm::model::Model::new(&p).unwrap();
    let mut ws = model.workspace();
    model.tool_jacobian(&q, &mut ws, &mut jac).unwrap();
    for k in 0..50 {
        let input = ControlInput {
            dt_s: if k == 0 { 0.0 } else { 0.005 },
            q: &q,
            qd: &z,
            tau_measured: &z,
            base: &base,
            setpoint: &sp,
            sensor_wrench: None,
        };
        smc.update(&input, &mut out).unwrap();
        assert!(
            smc.status().singular,
            "cond {}",
            smc.status().condition_number
        );
        let mut t = out.torque_nm;
        limiter.apply(
            &LimiterInput {
                q: &q,
                qd: &z,
                jacobian: Some(&jac),
                contact_force_n: out.force_estimate_n,
            },
            &mut t,
            &mut stats,
        );
        for i in 0..n {
            assert!(
                t[i].is_finite() && t[i].abs() <= lims[i].max_effort,
                "{t:?}"
            );
        }
    }
    // holding where it is: the law's own torque is the model's gravity, well inside the limits
    assert!(out.torque_nm.max_abs() <= 30.0, "{:?}", out.torque_nm);
}

/// A calibration fed random motion (wild torques, speeds that start and stop windows, now and
/// then a NaN or an infinity) and solved with a short window: every value it returns is finite,
/// every κ and link scale inside its believable range (or held at 1), no identified friction
/// negative, and a joint it did not identify keeps the configured values.
mod calibration {
    use super::*;
    use mavarm::identify::{Identifier, IdentifierConfig};
    use mavarm::model::Model;

    fn sample() -> impl Strategy<Value = (Vec<f64>, Vec<f64>, Vec<f64>)> {
        let speed = prop_oneof![8 => -0.6..0.6f64, 1 => Just(0.0), 1 => value()];
        let torque = prop_oneof![8 => -40.0..40.0f64, 1 => value()];
        (
            proptest::collection::vec(-3.0..3.0f64, 6),
            proptest::collection::vec(speed, 6),
            proptest::collection::vec(torque, 6),
        )
    }

    proptest! {
        #![proptest_config(ProptestConfig {
            cases: 64,
            rng_seed: proptest::test_runner::RngSeed::Fixed(0xCA11_B8A7),
            failure_persistence: None,
            ..ProptestConfig::default()
        })]

        #[test]
        fn the_fit_of_any_motion_is_finite_and_in_range(
            samples in proptest::collection::vec(sample(), 50..400),
            alpha in any::<bool>(),
        ) {
            let p = if alpha { alpha_like() } else { bravo_like() };
            let n = p.joints.len();
            let model = Model::new(&p).unwrap();
            let cfg = IdentifierConfig {
                window_s: 0.02,
                min_windows: 3,
                ..IdentifierConfig::default()
            };
            let mut id = Identifier::new(&model, cfg).unwrap();
            let base = BaseMotion::fixed(Vector3::new(0.0, 0.0, -9.81));
            for (q, qd, tau) in &samples {
                id.push(&q[..n], &qd[..n], &tau[..n], &base, 0.005).unwrap();
            }
            let [klo, khi] = cfg.torque_scale_range;
            let [llo, lhi] = cfg.link_scale_range;
            for (i, f) in id.solve().iter().enumerate() {
                let values = [f.torque_scale, f.coulomb_nm, f.viscous_nm_s_per_rad,
                    f.mass_scale, f.volume_scale, f.rms_before_nm, f.rms_after_nm];
                prop_assert!(values.iter().all(|x| x.is_finite()), "joint {i}: {f:?}");
                prop_assert!((klo..=khi).contains(&f.torque_scale), "joint {i}: {f:?}");
                prop_assert!((llo..=lhi).contains(&f.mass_scale), "joint {i}: {f:?}");
                prop_assert!((llo..=lhi).contains(&f.volume_scale), "joint {i}: {f:?}");
                if f.identified {
                    prop_assert!(f.coulomb_nm >= 0.0 && f.viscous_nm_s_per_rad >= 0.0);
                } else {
                    prop_assert_eq!(f.torque_scale, 1.0);
                    prop_assert_eq!(f.coulomb_nm, p.joints[i].friction_coulomb);
                    prop_assert_eq!(f.viscous_nm_s_per_rad, p.joints[i].friction_viscous);
                }
            }
        }
    }
}
