//! The time source of the cycle. The runtime owns time: the laws get `dt` from it, never read a
//! clock themselves. On the vehicle it is [`MonotonicClock`]; the simulator implements [`Clock`]
//! with its plant's own time, which lags real time on a machine too slow to keep up.

use std::time::{Duration, Instant};

/// A monotonic time source in seconds.
pub trait Clock: Send + Sync {
    /// Time since the clock's origin, s; never goes backwards.
    fn now_s(&self) -> f64;
    /// How long to sleep (real time) before asking again whether `t_s` has come; `None` once it
    /// has. A clock that follows real time returns the whole remaining time; one that may lag
    /// returns a short poll interval.
    fn wait_hint(&self, t_s: f64) -> Option<Duration> {
        let now = self.now_s();
        (now < t_s).then(|| Duration::from_secs_f64(t_s - now))
    }
    /// The instant now on the clock the drivers stamp their readings with and the link its
    /// setpoints' arrival: the cycle judges the age of samples, and times its bus and its law,
    /// with it. Real time by default, also for a simulated time base: a reply's age and the
    /// time a computation takes are real whatever the plant's time does.
    fn instant(&self) -> Instant {
        Instant::now()
    }
}

/// Until `clock` reaches `t_s`.
pub async fn sleep_until<C: Clock + ?Sized>(clock: &C, t_s: f64) {
    while let Some(d) = clock.wait_hint(t_s) {
        tokio::time::sleep(d).await;
    }
}

/// Until `clock` reaches `t_s`, to within tens of microseconds rather than tokio's millisecond:
/// tokio's timer for all but the last 2.5 ms, then a blocking sleep of the thread for the rest.
/// Tokio's timer ticks in whole milliseconds and rounds a deadline up, so a sleep can end up to
/// about 2 ms after it was due (measured: up to 1.2 ms late with a 1.5 ms lead, which made the
/// cycle miss deadlines at 380-400 Hz); the lead covers that. The thread is blocked for at most
/// 3 ms before each deadline: for a task on a runtime of its own, as `mavarm run`'s cycle is.
pub async fn sleep_until_fine<C: Clock + ?Sized>(clock: &C, t_s: f64) {
    const BLOCK_BELOW: Duration = Duration::from_millis(3);
    const TIMER_LEAD: Duration = Duration::from_micros(2500);
    while let Some(d) = clock.wait_hint(t_s) {
        if d > BLOCK_BELOW {
            tokio::time::sleep(d - TIMER_LEAD).await;
        } else {
            std::thread::sleep(d);
        }
    }
}

/// Real (monotonic) time since the clock was made.
#[derive(Debug, Clone, Copy)]
pub struct MonotonicClock {
    start: Instant,
}

impl MonotonicClock {
    /// Starts at 0 now.
    pub fn new() -> Self {
        Self {
            start: Instant::now(),
        }
    }
    /// The instant of time 0.
    pub fn start(&self) -> Instant {
        self.start
    }
}

impl Default for MonotonicClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for MonotonicClock {
    fn now_s(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }
}

/// Time that jumps to each deadline the cycle waits for, so the cycle runs as fast as it
/// computes, and identically on every machine (no deadline can be missed): for the runtime
/// against a simulated world faster than real time (the simulator's offline runner), and tests.
#[derive(Debug, Default)]
pub struct SteppedClock {
    bits: std::sync::atomic::AtomicU64,
}

impl SteppedClock {
    /// At 0.
    pub fn new() -> Self {
        Self::default()
    }
}

impl Clock for SteppedClock {
    fn now_s(&self) -> f64 {
        f64::from_bits(self.bits.load(std::sync::atomic::Ordering::SeqCst))
    }
    /// The wait is over at once: time moves to `t_s` (never back).
    fn wait_hint(&self, t_s: f64) -> Option<Duration> {
        if t_s > self.now_s() {
            self.bits
                .store(t_s.to_bits(), std::sync::atomic::Ordering::SeqCst);
        }
        None
    }
}

/// Absolute deadlines at a fixed period: `next += period`. After an overrun the missed
/// deadlines are skipped (and counted), never run back to back to catch up.
#[derive(Debug, Clone, Copy)]
pub struct Pacer {
    period_s: f64,
    next_s: f64,
    missed: u64,
}

impl Pacer {
    /// The first deadline is `start_s + period_s`.
    pub fn new(start_s: f64, period_s: f64) -> Self {
        Self {
            period_s,
            next_s: start_s + period_s,
            missed: 0,
        }
    }
    pub fn period_s(&self) -> f64 {
        self.period_s
    }
    /// The deadline to sleep until, given the time now: the next one on the grid that has not
    /// passed yet. Every grid point skipped counts as a missed deadline.
    pub fn next_deadline(&mut self, now_s: f64) -> f64 {
        if now_s > self.next_s {
            let late = ((now_s - self.next_s) / self.period_s).floor() + 1.0;
            self.missed += late as u64;
            self.next_s += late * self.period_s;
        }
        let d = self.next_s;
        self.next_s += self.period_s;
        d
    }
    /// Deadlines missed so far.
    pub fn missed(&self) -> u64 {
        self.missed
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicU64, Ordering};

    #[test]
    fn the_pacer_keeps_its_grid_and_skips_missed_deadlines() {
        let mut p = Pacer::new(0.0, 0.01);
        assert!((p.next_deadline(0.0) - 0.01).abs() < 1e-12);
        assert!(
            (p.next_deadline(0.0101) - 0.02).abs() < 1e-12,
            "slightly late: still on the grid"
        );
        assert_eq!(p.missed(), 0);
        // 35 ms late: the deadlines at 0.03, 0.04 and 0.05 have passed at 0.055
        let d = p.next_deadline(0.055);
        assert!((d - 0.06).abs() < 1e-12, "{d}");
        assert_eq!(p.missed(), 3);
        assert!((p.next_deadline(0.06) - 0.07).abs() < 1e-12);
    }

    struct Manual(AtomicU64);
    impl Clock for Manual {
        fn now_s(&self) -> f64 {
            f64::from_bits(self.0.load(Ordering::SeqCst))
        }
    }

    #[test]
    fn the_stepped_clock_jumps_to_each_deadline_and_never_back() {
        let c = SteppedClock::new();
        assert_eq!(c.now_s(), 0.0);
        assert_eq!(c.wait_hint(0.005), None);
        assert_eq!(c.now_s(), 0.005);
        assert_eq!(c.wait_hint(0.001), None, "a past deadline: no wait");
        assert_eq!(c.now_s(), 0.005, "and no step back");
        // the cycle's wait returns at once, at the deadline
        use std::future::Future;
        let mut f = std::pin::pin!(sleep_until_fine(&c, 0.25));
        let mut cx = std::task::Context::from_waker(std::task::Waker::noop());
        assert!(f.as_mut().poll(&mut cx).is_ready());
        assert_eq!(c.now_s(), 0.25);
    }

    #[test]
    fn the_default_hint_is_the_remaining_time() {
        let c = Manual(AtomicU64::new(1.0f64.to_bits()));
        assert_eq!(c.wait_hint(0.5), None);
        let h = c.wait_hint(1.25).unwrap();
        assert!((h.as_secs_f64() - 0.25).abs() < 1e-9);
        let m = MonotonicClock::new();
        assert!(m.now_s() >= 0.0 && m.now_s() < 10.0);
    }
}
