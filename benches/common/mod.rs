//! What the benches share: the thread-CPU-time measurement and the configured arms.
//!
//! Included by each bench that needs it (`mod common;`); a folder without `main.rs` is not a
//! bench target of its own.

use criterion::measurement::{Measurement, ValueFormatter};
use criterion::Throughput;
use mavarm::model::ModelParams;

/// The calling thread's CPU time (`CLOCK_THREAD_CPUTIME_ID`), in ns: on a shared, loaded
/// machine wall time mostly measures the other processes; CPU time measures this code.
pub struct CpuTime;

fn thread_cpu_ns() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec into the pointer passed; the clock id is
    // valid on Linux.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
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

/// The model of the arm file `config/arms/<name>.toml` in water of `density_kg_m3`.
pub fn configured(name: &str, density_kg_m3: f64) -> ModelParams {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("config/arms")
        .join(format!("{name}.toml"));
    let arm = mavarm::config::ArmFile::load(&path).expect("arm file");
    mavarm::config::to_model::model_params(&arm, density_kg_m3).expect("model params")
}

/// Criterion on thread CPU time, with the short warm-up and measurement the benches use.
pub fn cpu_criterion() -> criterion::Criterion<CpuTime> {
    criterion::Criterion::default()
        .with_measurement(CpuTime)
        .warm_up_time(std::time::Duration::from_millis(300))
        .measurement_time(std::time::Duration::from_secs(1))
}
