//! One lock for the machine's time. A real-time test (a demo, `mavarm-sitl serve` + `mavarm
//! run`, the plant or the vehicle on the wall clock, a Python peer with tight timeouts such as
//! the dynamixel-sdk's) holds [`lock`], exclusive; a test that keeps a core busy (the plant
//! simulated faster than real time) or that has timing bounds of its own (the bus drivers
//! against the emulators on ptys and loopback) holds [`shared`]; a light pure test takes
//! neither.
//!
//! In one test binary everything would otherwise run side by side: a real-time test sharing
//! the cores with the others misses its deadlines (a `mavarm run` sees its joint states go stale
//! and faults; the dynamixel-sdk times out on a ping). So the real-time tests run one after
//! another and never beside a [`shared`] one, and the [`shared`] ones run in parallel with each
//! other, as they did within their own binaries before.
//!
//! A test that panics while holding the lock poisons it; the next one takes it anyway (the lock
//! guards no data, only the machine's time).

use std::sync::{RwLock, RwLockReadGuard, RwLockWriteGuard};

static MACHINE: RwLock<()> = RwLock::new(());

/// Held for the whole of a real-time test: `let _rt = crate::realtime::lock();` first thing.
/// An async test holds it across its awaits on purpose: each test owns its runtime and takes
/// the lock once, before anything else runs on it.
#[must_use = "the lock is released when the guard is dropped"]
pub struct RealTime {
    _guard: RwLockWriteGuard<'static, ()>,
}

/// Held for the whole of a heavy or timing-bound test: `let _rt = crate::realtime::shared();`.
#[must_use = "the lock is released when the guard is dropped"]
pub struct Heavy {
    _guard: RwLockReadGuard<'static, ()>,
}

/// The machine to this test alone (among those that take the lock).
pub fn lock() -> RealTime {
    RealTime {
        _guard: MACHINE.write().unwrap_or_else(|p| p.into_inner()),
    }
}

/// The machine shared with the other heavy tests, never with a real-time one.
pub fn shared() -> Heavy {
    Heavy {
        _guard: MACHINE.read().unwrap_or_else(|p| p.into_inner()),
    }
}
