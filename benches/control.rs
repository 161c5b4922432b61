//! One full control update for the configured Bravo 7: the model terms (FK + Jacobian, CRBA,
//! RNEA bias, J̇q̇, Coriolis matrix), the momentum observer, the sliding-mode law and the
//! limiter; and the other laws and force sources beside it.
//! `cargo bench --bench control -- --quick`. Times are the thread's CPU time.

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use mavarm::control::*;
use mavarm::joints::{JointLimits, JointVec};
use mavarm::model::*;
use nalgebra::{UnitQuaternion, Vector3};

mod common;
use common::{configured, cpu_criterion, CpuTime};

fn bench_laws(c: &mut Criterion<CpuTime>, label: &str, p: &ModelParams) {
    let model = Model::new(p).expect("valid arm");
    let n = model.dof();
    let mut ws = model.workspace();
    let q = JointVec::from_slice(&[0.1, 0.6, 2.0, 1.0, 1.3, 0.1, 0.0, 0.0][..n]).unwrap();
    let qd = JointVec::from_slice(&[0.1, -0.2, 0.3, -0.1, 0.2, 0.05, 0.0, 0.0][..n]).unwrap();
    let tau = JointVec::from_slice(&[1.0, -2.0, 3.0, 0.5, 0.2, 0.1, 0.0, 0.0][..n]).unwrap();
    let base = BaseMotion {
        omega: Vector3::new(0.1, -0.2, 0.3),
        domega: Vector3::new(0.5, 0.1, -0.2),
        linear_velocity: Vector3::new(0.3, 0.0, -0.1),
        linear_acceleration: Vector3::new(0.2, 1.0, -0.5),
        gravity: Vector3::new(0.5, -0.3, 9.7),
        water_velocity: Vector3::new(0.2, 0.1, 0.0),
    };
    let pose = model.forward_kinematics(&q, &mut ws).unwrap();
    let sp = Setpoint {
        tool: Some(ToolSetpoint::at(
            pose.translation + Vector3::new(0.01, -0.01, 0.005),
            Some(UnitQuaternion::from_matrix(&pose.rotation)),
        )),
        force: Some(ForceSetpoint {
            force_n: 10.0,
            direction: Vector3::new(0.0, 0.0, 1.0),
            surface: SurfaceFrame::Earth,
        }),
        ..Setpoint::hold(q)
    };
    let limits = vec![
        JointLimits::default()
            .with_position(-3.0, 3.0)
            .with_velocity(1.0)
            .with_effort(30.0);
        n
    ];
    let limiter = Limiter::new(&limits, LimiterConfig::default());
    let mut stats = LimiterStats::default();
    let input = ControlInput {
        dt_s: 0.005,
        q: &q,
        qd: &qd,
        tau_measured: &tau,
        base: &base,
        setpoint: &sp,
        sensor_wrench: None,
    };
    let mut g = c.benchmark_group(label);
    for (name, source) in [
        ("smc_observer+limiter", ForceSource::Observer),
        ("smc_residual+limiter", ForceSource::Residual),
    ] {
        let mut smc = Smc::for_period(p, 0.005, ForceConfig::with_source(source)).unwrap();
        let mut out = ControlOutput::zeros(n);
        smc.update(&input, &mut out).unwrap();
        assert!(!smc.status().singular, "the bench pose must be regular");
        g.bench_function(name, |b| {
            b.iter(|| {
                smc.update(black_box(&input), &mut out).unwrap();
                let mut t = out.torque_nm;
                limiter.apply(
                    &LimiterInput {
                        q: &q,
                        qd: &qd,
                        jacobian: Some(smc.jacobian()),
                        contact_force_n: out.force_estimate_n,
                    },
                    &mut t,
                    &mut stats,
                );
                t
            })
        });
    }
    for kind in [
        ControllerKind::Impedance,
        ControllerKind::Ctpd,
        ControllerKind::JointPd,
    ] {
        let mut law = AnyController::build(kind, p, &BuildOptions::new(0.005)).unwrap();
        let mut out = ControlOutput::zeros(n);
        g.bench_function(kind.as_str(), |b| {
            b.iter(|| law.update(black_box(&input), &mut out).unwrap())
        });
    }
    let mut obs = MomentumObserver::new(n, ObserverGains::default());
    g.bench_function("observer_alone", |b| {
        b.iter(|| {
            obs.update(&model, &mut ws, black_box(&q), &qd, &tau, &base, 0.005)
                .unwrap()
        })
    });
    g.finish();
}

fn benches(c: &mut Criterion<CpuTime>) {
    bench_laws(c, "bravo7", &configured("bravo7", 1025.0));
}

criterion_group! {
    name = control;
    config = cpu_criterion();
    targets = benches
}
criterion_main!(control);
