//! One lock for the machine's time, in three kinds:
//!
//! - [`lock`], exclusive: a real-time test (a demo, `mavarm-sitl serve` + `mavarm run`, the
//!   plant or the vehicle on the wall clock, a Python peer with tight timeouts such as the
//!   dynamixel-sdk's);
//! - [`shared`]: a test that keeps a core busy (the plant simulated faster than real time);
//! - [`timed`]: a test with timing bounds of its own (the bus drivers against the emulators
//!   on ptys and loopback, with read timeouts of milliseconds).
//!
//! Tests of one kind share the machine with each other ([`shared`] with [`shared`], [`timed`]
//! with [`timed`], as they did within their own binaries before), never with another kind; a
//! light pure test takes none and runs alongside anything. In one test binary everything would
//! otherwise run side by side: a real-time test sharing the cores misses its deadlines (a
//! `mavarm run` sees its joint states go stale and faults; the dynamixel-sdk times out on a
//! ping), and a bus driver's read beside a plant simulation times out.
//!
//! A test that panics while holding the lock releases it as it unwinds (the guard's drop).

use std::sync::{Condvar, Mutex};

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Kind {
    RealTime,
    Heavy,
    Timed,
}

/// Who holds the machine: the kind and how many of it.
struct Holders {
    kind: Option<Kind>,
    count: usize,
}

static HOLDERS: Mutex<Holders> = Mutex::new(Holders {
    kind: None,
    count: 0,
});
static RELEASED: Condvar = Condvar::new();

/// Held for the whole of a test: `let _rt = crate::realtime::lock();` (or `shared()`,
/// `timed()`) first thing. An async test holds it across its awaits on purpose: each test owns
/// its runtime and takes the guard once, before anything else runs on it.
#[must_use = "the machine is released when the guard is dropped"]
pub struct Machine {
    _kind: Kind,
}

fn take(kind: Kind) -> Machine {
    let mut h = HOLDERS.lock().unwrap_or_else(|p| p.into_inner());
    loop {
        let free = match h.kind {
            None => true,
            Some(k) => k == kind && kind != Kind::RealTime,
        };
        if free {
            break;
        }
        h = RELEASED.wait(h).unwrap_or_else(|p| p.into_inner());
    }
    h.kind = Some(kind);
    h.count += 1;
    Machine { _kind: kind }
}

impl Drop for Machine {
    fn drop(&mut self) {
        let mut h = HOLDERS.lock().unwrap_or_else(|p| p.into_inner());
        h.count = h.count.saturating_sub(1);
        if h.count == 0 {
            h.kind = None;
        }
        RELEASED.notify_all();
    }
}

/// The machine to this test alone (among those that take a guard).
pub fn lock() -> Machine {
    take(Kind::RealTime)
}

/// The machine shared with the other heavy computations only.
pub fn shared() -> Machine {
    take(Kind::Heavy)
}

/// The machine shared with the other timing-bound tests only.
pub fn timed() -> Machine {
    take(Kind::Timed)
}
