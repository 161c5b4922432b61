//! One lock for every test that runs in real time (a demo, `mavarm-sitl serve` + `mavarm run`,
//! the plant or the vehicle on the wall clock, a Python peer with timing bounds). In one test
//! binary these would otherwise run side by side with everything else and share the machine's
//! cores several ways, missing their deadlines; holding [`lock`] makes them run one after
//! another while the pure tests still run in parallel around them.
//!
//! A test that panics while holding the lock poisons it; the next one takes it anyway (the lock
//! guards no data, only the machine's time).

use std::sync::{Mutex, MutexGuard};

static REAL_TIME: Mutex<()> = Mutex::new(());

/// Held for the whole of a real-time test: `let _rt = realtime::lock();` first thing. An async
/// test holds it across its awaits on purpose: each test owns its runtime and takes the lock
/// once, before anything else runs on it.
#[must_use = "the lock is released when the guard is dropped"]
pub struct RealTime {
    _guard: MutexGuard<'static, ()>,
}

pub fn lock() -> RealTime {
    RealTime {
        _guard: REAL_TIME.lock().unwrap_or_else(|p| p.into_inner()),
    }
}
