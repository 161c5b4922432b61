//! Model term timings: FK + Jacobian, CRBA, RNEA rigid and with hydrodynamics, forward dynamics,
//! Coriolis matrix, for the configured Bravo 7 (6-DOF) and Alpha 5 (4-DOF) arms.
//! `cargo bench --bench model -- --quick`

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use mavarm::model::*;
use nalgebra::Vector3;

fn bench_arm(c: &mut Criterion, label: &str, params: &ModelParams) {
    let model = Model::new(params).expect("valid arm");
    let n = model.dof();
    let mut ws = model.workspace();
    let q = [0.3, -0.7, 1.1, 0.4, -1.9, 0.8, 0.0, 0.0];
    let qd = [0.5, 0.2, -0.4, 1.0, 0.3, -0.6, 0.0, 0.0];
    let qdd = [1.0, -2.0, 0.5, 0.1, 3.0, -1.0, 0.0, 0.0];
    let (q, qd, qdd) = (&q[..n], &qd[..n], &qdd[..n]);
    let mut out = [0.0; MAX_DOF];
    let mut jac = Jacobian::zeros();
    let mut m = JointMatrix::zeros();
    let base = BaseMotion {
        omega: Vector3::new(0.1, -0.2, 0.3),
        domega: Vector3::new(0.5, 0.1, -0.2),
        linear_velocity: Vector3::new(0.3, 0.0, -0.1),
        linear_acceleration: Vector3::new(0.2, 1.0, -0.5),
        gravity: Vector3::new(0.5, -0.3, 9.7),
        water_velocity: Vector3::new(0.2, 0.1, 0.0),
    };
    let mut g = c.benchmark_group(label);
    g.bench_function("fk+jacobian", |b| {
        b.iter(|| {
            model
                .tool_jacobian(black_box(q), &mut ws, &mut jac)
                .unwrap()
        })
    });
    g.bench_function("crba", |b| {
        b.iter(|| {
            model
                .mass_matrix(black_box(q), Terms::rigid(), &mut ws, &mut m)
                .unwrap()
        })
    });
    g.bench_function("crba_added_mass", |b| {
        b.iter(|| {
            model
                .mass_matrix(black_box(q), Terms::all(), &mut ws, &mut m)
                .unwrap()
        })
    });
    g.bench_function("rnea_rigid", |b| {
        b.iter(|| {
            model
                .inverse_dynamics(
                    black_box(q),
                    qd,
                    qdd,
                    &base,
                    Terms::rigid(),
                    &mut ws,
                    &mut out[..n],
                )
                .unwrap()
        })
    });
    g.bench_function("rnea_hydro", |b| {
        b.iter(|| {
            model
                .inverse_dynamics(
                    black_box(q),
                    qd,
                    qdd,
                    &base,
                    Terms::all(),
                    &mut ws,
                    &mut out[..n],
                )
                .unwrap()
        })
    });
    g.bench_function("forward_dynamics_hydro", |b| {
        b.iter(|| {
            model
                .forward_dynamics(
                    black_box(q),
                    qd,
                    qdd,
                    None,
                    &base,
                    Terms::all(),
                    &mut ws,
                    &mut out[..n],
                )
                .unwrap()
        })
    });
    g.bench_function("coriolis_matrix", |b| {
        b.iter(|| {
            model
                .coriolis_matrix(black_box(q), qd, Terms::all(), &mut ws, &mut m)
                .unwrap()
        })
    });
    g.finish();
}

fn configured(name: &str) -> ModelParams {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("config/arms")
        .join(format!("{name}.toml"));
    let arm = mavarm::config::ArmFile::load(&path).expect("arm file");
    mavarm::config::to_model::model_params(&arm, 1000.0).expect("model params")
}

fn benches(c: &mut Criterion) {
    bench_arm(c, "bravo7_6dof", &configured("bravo7"));
    bench_arm(c, "alpha5_4dof", &configured("alpha5"));
}

criterion_group! {
    name = model;
    config = Criterion::default()
        .warm_up_time(std::time::Duration::from_millis(300))
        .measurement_time(std::time::Duration::from_secs(1));
    targets = benches
}
criterion_main!(model);
