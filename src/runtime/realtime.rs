//! Real-time scheduling for the cycle's thread, where the system permits it: SCHED_FIFO at a
//! configured priority (the thread sleeps between cycles, so it takes the core only for the
//! cycle's work) and the process's memory locked, so that no page fault lands in a cycle.
//!
//! Neither is a condition to run: on a machine that does not permit them (no CAP_SYS_NICE, a
//! low RLIMIT_MEMLOCK, a container without the rights) the cycle runs at normal priority and
//! [`apply`] says so in one warning.

/// Why a real-time right is not in force.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum NotGranted {
    /// The configuration did not ask for it (the setting that says so).
    #[error("{0}")]
    NotAsked(&'static str),
    /// The system refused the call, with its errno.
    #[error("{call}: {}", std::io::Error::from_raw_os_error(*errno))]
    Refused { call: &'static str, errno: i32 },
    /// The system has no such call.
    #[error("{0}: not on this system")]
    Unsupported(&'static str),
}

impl NotGranted {
    #[cfg(target_os = "linux")]
    fn last_os_error(call: &'static str) -> Self {
        Self::Refused {
            call,
            errno: std::io::Error::last_os_error().raw_os_error().unwrap_or(0),
        }
    }
}

/// What [`apply`] could do.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Outcome {
    /// The SCHED_FIFO priority the calling thread now has, or why it has none.
    pub fifo: Result<i32, NotGranted>,
    /// Whether the memory is locked, or why not.
    pub locked: Result<(), NotGranted>,
}

impl Outcome {
    /// One line for the log.
    pub fn describe(&self) -> String {
        let fifo = match &self.fifo {
            Ok(p) => format!("SCHED_FIFO priority {p}"),
            Err(e) => format!("normal priority ({e})"),
        };
        let mem = match &self.locked {
            Ok(()) => "memory locked".to_owned(),
            Err(e) => format!("memory not locked ({e})"),
        };
        format!("{fifo}, {mem}")
    }

    /// Whether everything asked for was granted.
    pub fn complete(&self) -> bool {
        self.fifo.is_ok() && self.locked.is_ok()
    }
}

/// Put the calling thread on SCHED_FIFO at `priority` (1..=99; 0: leave it alone) and, when
/// `lock_memory`, lock the process's present and future pages.
pub fn apply(priority: u8, lock_memory: bool) -> Outcome {
    let fifo = if priority == 0 {
        Err(NotGranted::NotAsked("runtime.realtime_priority = 0"))
    } else {
        set_fifo(i32::from(priority.min(99)))
    };
    let locked = if lock_memory {
        lock_all()
    } else {
        Err(NotGranted::NotAsked("runtime.lock_memory = false"))
    };
    Outcome { fifo, locked }
}

#[cfg(target_os = "linux")]
fn set_fifo(priority: i32) -> Result<i32, NotGranted> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: `param` is a valid sched_param for the duration of the call; pid 0 is this thread.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(priority)
    } else {
        Err(NotGranted::last_os_error("SCHED_FIFO"))
    }
}

#[cfg(target_os = "linux")]
fn lock_all() -> Result<(), NotGranted> {
    // SAFETY: mlockall takes flags only and touches no memory of ours.
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    if rc == 0 {
        Ok(())
    } else {
        Err(NotGranted::last_os_error("mlockall"))
    }
}

#[cfg(not(target_os = "linux"))]
fn set_fifo(_priority: i32) -> Result<i32, NotGranted> {
    Err(NotGranted::Unsupported("SCHED_FIFO"))
}

#[cfg(not(target_os = "linux"))]
fn lock_all() -> Result<(), NotGranted> {
    Err(NotGranted::Unsupported("mlockall"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nothing_asked_is_nothing_done_and_said_so() {
        let o = apply(0, false);
        assert!(!o.complete());
        let d = o.describe();
        assert!(
            d.contains("normal priority (runtime.realtime_priority = 0)"),
            "{d}"
        );
        assert!(
            d.contains("memory not locked (runtime.lock_memory = false)"),
            "{d}"
        );
    }

    #[test]
    fn a_fifo_request_is_granted_or_refused_with_the_systems_reason() {
        // on a thread of its own, so that the test runner's threads keep their policy
        let o = std::thread::spawn(|| apply(10, false)).join().unwrap();
        match &o.fifo {
            Ok(p) => assert_eq!(*p, 10),
            Err(e) => assert!(e.to_string().starts_with("SCHED_FIFO: "), "{e}"),
        }
    }
}
