//! Model term timings: FK + Jacobian, CRBA, RNEA rigid and with hydrodynamics, forward dynamics,
//! Coriolis matrix, for the configured Bravo 7 (6-DOF) and Alpha 5 (4-DOF) arms.
//! `cargo bench --bench model -- --quick`. Times are the thread's CPU time (see `CpuTime`).

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use mavarm::model::*;
use nalgebra::Vector3;

mod common;
use common::{configured, cpu_criterion, CpuTime};

fn bench_arm(c: &mut Criterion<CpuTime>, label: &str, params: &ModelParams) {
    let model = Model::new(params).expect("valid arm");
    let n = model.dof();
    let mut ws = model.workspace();
    // two poses a hair apart, taken in turn: the workspace keeps the joint transforms of the
    // last q, and a call at the same q again would skip their sin/cos (a control cycle
    // shares them between its model calls; a bench of one call must not)
    let q0 = [0.3, -0.7, 1.1, 0.4, -1.9, 0.8, 0.0, 0.0];
    let q1 = q0.map(|x| x + 1e-9);
    let qs = [q0, q1];
    let mut k = 0usize;
    let mut next_q = move || {
        k ^= 1;
        qs[k]
    };
    let qd = [0.5, 0.2, -0.4, 1.0, 0.3, -0.6, 0.0, 0.0];
    let qdd = [1.0, -2.0, 0.5, 0.1, 3.0, -1.0, 0.0, 0.0];
    let (qd, qdd) = (&qd[..n], &qdd[..n]);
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
                .tool_jacobian(black_box(&next_q()[..n]), &mut ws, &mut jac)
                .unwrap()
        })
    });
    for (name, terms) in [("crba", Terms::rigid()), ("crba_added_mass", Terms::all())] {
        g.bench_function(name, |b| {
            b.iter(|| {
                model
                    .mass_matrix(black_box(&next_q()[..n]), terms, &mut ws, &mut m)
                    .unwrap()
            })
        });
    }
    for (name, terms) in [("rnea_rigid", Terms::rigid()), ("rnea_hydro", Terms::all())] {
        g.bench_function(name, |b| {
            b.iter(|| {
                model
                    .inverse_dynamics(
                        black_box(&next_q()[..n]),
                        qd,
                        qdd,
                        &base,
                        terms,
                        &mut ws,
                        &mut out[..n],
                    )
                    .unwrap()
            })
        });
    }
    g.bench_function("forward_dynamics_hydro", |b| {
        b.iter(|| {
            model
                .forward_dynamics(
                    black_box(&next_q()[..n]),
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
                .coriolis_matrix(black_box(&next_q()[..n]), qd, Terms::all(), &mut ws, &mut m)
                .unwrap()
        })
    });
    g.finish();
}

fn benches(c: &mut Criterion<CpuTime>) {
    bench_arm(c, "bravo7_6dof", &configured("bravo7", 1000.0));
    bench_arm(c, "alpha5_4dof", &configured("alpha5", 1000.0));
}

criterion_group! {
    name = model;
    config = cpu_criterion();
    targets = benches
}
criterion_main!(model);
