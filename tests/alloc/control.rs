//! No law, estimator or limiter allocates per update: a counting global allocator around
//! `update` (after the first, warm-up call) for every controller and force source.

use mavarm::control::*;
use mavarm::joints::{JointLimits, JointVec};
use mavarm::model::sample::{alpha_like, bravo_like};
use mavarm::model::{BaseMotion, Model, MAX_DOF};
use nalgebra::{UnitQuaternion, Vector3};

use crate::common::count;

#[test]
fn no_update_allocates() {
    for (p, q0) in [
        (bravo_like(), &[0.1, 0.6, 2.0, 1.0, 1.3, 0.1][..]),
        (alpha_like(), &[0.3, 1.2, 1.4, 0.2][..]),
    ] {
        let n = p.joints.len();
        let q = JointVec::from_slice(q0).unwrap();
        let qd = JointVec::from_slice(&[0.1, -0.2, 0.3, -0.1, 0.2, 0.05][..n]).unwrap();
        let tau = JointVec::from_slice(&[1.0, -2.0, 3.0, 0.5, 0.2, 0.1][..n]).unwrap();
        let mut base = BaseMotion::fixed(Vector3::new(0.0, 0.0, -9.81));
        base.omega = Vector3::new(0.05, -0.02, 0.1);
        base.linear_acceleration = Vector3::new(0.3, 0.1, -0.2);
        let model = Model::new(&p).unwrap();
        let mut ws = model.workspace();
        let pose = model.forward_kinematics(&q, &mut ws).unwrap();
        let sp = Setpoint {
            tool: Some(ToolSetpoint::at(
                pose.translation + Vector3::new(0.01, 0.0, -0.01),
                Some(UnitQuaternion::from_matrix(&pose.rotation)),
            )),
            force: Some(ForceSetpoint {
                force_n: 10.0,
                direction: -Vector3::z(),
                surface: SurfaceFrame::Earth,
            }),
            ..Setpoint::hold(q)
        };
        let wrench = ToolWrench {
            force_n: Vector3::new(0.0, 0.0, 5.0),
            moment_nm: Vector3::zeros(),
        };
        for source in [
            ForceSource::Observer,
            ForceSource::Residual,
            ForceSource::Sensor,
        ] {
            let opts = BuildOptions {
                force: ForceConfig::with_source(source),
                tuning: Default::default(),
                ..BuildOptions::new(0.005)
            };
            // every law, and smc's velocity-resolved form too
            let velocity = Tuning {
                smc_actuation: Some(Actuation::Velocity),
                ..Tuning::default()
            };
            let laws = ControllerKind::ALL
                .into_iter()
                .map(|k| (k, Tuning::default()))
                .chain([(ControllerKind::Smc, velocity)]);
            for (kind, tuning) in laws {
                let opts = BuildOptions { tuning, ..opts };
                let mut law = AnyController::build(kind, &p, &opts).unwrap();
                let mut out = ControlOutput::zeros(n);
                let input = ControlInput {
                    dt_s: 0.005,
                    q: &q,
                    qd: &qd,
                    tau_measured: &tau,
                    base: &base,
                    setpoint: &sp,
                    sensor_wrench: Some(&wrench),
                };
                law.update(&input, &mut out).unwrap();
                let (a, r) = count(|| {
                    for _ in 0..10 {
                        law.update(&input, &mut out)?;
                    }
                    Ok::<(), ControlError>(())
                });
                r.unwrap();
                assert_eq!(
                    a, 0,
                    "{kind} ({source:?}, {tuning:?}) on {n} joints allocated {a} times"
                );
                assert_eq!(out.velocity_rad_s.is_some(), tuning == velocity);
            }
        }
        // the observer alone, and the limiter
        let mut obs = MomentumObserver::new(n, ObserverGains::default());
        obs.update(&model, &mut ws, &q, &qd, &tau, &base, 0.005)
            .unwrap();
        let (a, _) = count(|| obs.update(&model, &mut ws, &q, &qd, &tau, &base, 0.005));
        assert_eq!(a, 0, "observer allocated");
        let lims = vec![
            JointLimits::default()
                .with_effort(1.0)
                .with_position(-0.1, 0.1);
            n
        ];
        let limiter = Limiter::new(&lims, LimiterConfig::default());
        let mut jac = mavarm::model::Jacobian::zeros();
        model.tool_jacobian(&q, &mut ws, &mut jac).unwrap();
        let mut stats = LimiterStats::default();
        let mut t = JointVec::repeat(n, 5.0);
        let (a, _) = count(|| {
            limiter.apply(
                &LimiterInput {
                    q: &q,
                    qd: &qd,
                    jacobian: Some(&jac),
                    contact_force_n: Some(Vector3::new(0.0, 0.0, 80.0)),
                },
                &mut t,
                &mut stats,
            )
        });
        assert_eq!(a, 0, "limiter allocated");
        assert!(stats.total() > 0);
        let _ = MAX_DOF;
    }
}
