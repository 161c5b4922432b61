//! Model term timings: FK + Jacobian, CRBA, RNEA rigid and with hydrodynamics, forward dynamics,
//! Coriolis matrix, for the configured Bravo 7 (6-DOF) and Alpha 5 (4-DOF) arms.
//! `cargo bench --bench model -- --quick`. Times are the thread's CPU time (see `CpuTime`).

use std::hint::black_box;

use criterion::measurement::{Measurement, ValueFormatter};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use mavarm::model::*;
use nalgebra::Vector3;

/// The calling thread's CPU time (`CLOCK_THREAD_CPUTIME_ID`), in ns: on a shared, loaded
/// machine wall time mostly measures the other processes; CPU time measures this code.
struct CpuTime;

#[repr(C)]
struct Timespec {
    tv_sec: i64,
    tv_nsec: i64,
}

extern "C" {
    fn clock_gettime(clock: i32, ts: *mut Timespec) -> i32;
}

const CLOCK_THREAD_CPUTIME_ID: i32 = 3;

fn thread_cpu_ns() -> f64 {
    let mut ts = Timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec into the pointer we pass; the clock id is valid
    // on Linux.
    let rc = unsafe { clock_gettime(CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_THREAD_CPUTIME_ID) failed");
    ts.tv_sec as f64 * 1e9 + ts.tv_nsec as f64
}

struct NsFormatter;

impl ValueFormatter for NsFormatter {
    fn scale_values(&self, typical: f64, values: &mut [f64]) -> &'static str {
        if typical < 1e3 {
            "ns"
        } else {
            for v in values.iter_mut() {
                *v /= 1e3;
            }
            "µs"
        }
    }
    fn scale_throughputs(
        &self,
        _typical: f64,
        _t: &Throughput,
        _values: &mut [f64],
    ) -> &'static str {
        "ns"
    }
    fn scale_for_machines(&self, _values: &mut [f64]) -> &'static str {
        "ns"
    }
}

impl Measurement for CpuTime {
    type Intermediate = f64;
    type Value = f64;
    fn start(&self) -> f64 {
        thread_cpu_ns()
    }
    fn end(&self, start: f64) -> f64 {
        thread_cpu_ns() - start
    }
    fn add(&self, a: &f64, b: &f64) -> f64 {
        a + b
    }
    fn zero(&self) -> f64 {
        0.0
    }
    fn to_f64(&self, v: &f64) -> f64 {
        *v
    }
    fn formatter(&self) -> &dyn ValueFormatter {
        &NsFormatter
    }
}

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
    g.bench_function("crba", |b| {
        b.iter(|| {
            model
                .mass_matrix(black_box(&next_q()[..n]), Terms::rigid(), &mut ws, &mut m)
                .unwrap()
        })
    });
    g.bench_function("crba_added_mass", |b| {
        b.iter(|| {
            model
                .mass_matrix(black_box(&next_q()[..n]), Terms::all(), &mut ws, &mut m)
                .unwrap()
        })
    });
    g.bench_function("rnea_rigid", |b| {
        b.iter(|| {
            model
                .inverse_dynamics(
                    black_box(&next_q()[..n]),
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
                    black_box(&next_q()[..n]),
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

fn configured(name: &str) -> ModelParams {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("config/arms")
        .join(format!("{name}.toml"));
    let arm = mavarm::config::ArmFile::load(&path).expect("arm file");
    mavarm::config::to_model::model_params(&arm, 1000.0).expect("model params")
}

fn benches(c: &mut Criterion<CpuTime>) {
    bench_arm(c, "bravo7_6dof", &configured("bravo7"));
    bench_arm(c, "alpha5_4dof", &configured("alpha5"));
}

criterion_group! {
    name = model;
    config = Criterion::default()
        .with_measurement(CpuTime)
        .warm_up_time(std::time::Duration::from_millis(300))
        .measurement_time(std::time::Duration::from_secs(1));
    targets = benches
}
criterion_main!(model);
