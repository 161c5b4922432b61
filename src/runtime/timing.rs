//! The cycle's timing, as histograms that never allocate: period jitter (a cycle's start
//! after its deadline), compute time (the law's update), bus time (read + write), and the
//! latency from a streamed setpoint's arrival to the first arm write after it.
//!
//! [`Histogram`] keeps counts in log-linear bins of microseconds: exact below 32 µs, then 16
//! bins per octave (each bin at most 1/16 = 6.25 % wide) up to 2^26 µs (67 s), everything
//! above in the last bin. A percentile is answered with the upper edge of its bin (never
//! above the exact maximum, which is kept beside the bins), so it errs high by under 6.25 %.

use std::fmt;
use std::time::Duration;

/// Values below this many µs have a bin each.
const LINEAR: u64 = 32;
/// log2 of [`LINEAR`].
const LINEAR_BITS: u32 = 5;
/// Bins per octave above [`LINEAR`] (a power of two).
const SUB: u64 = 16;
const SUB_BITS: u32 = 4;
/// Octaves above [`LINEAR`]: 2^5 .. 2^26 µs.
const OCTAVES: usize = 21;
/// Bins in all.
pub const BINS: usize = LINEAR as usize + OCTAVES * SUB as usize;

/// Counts of durations in log-spaced µs bins, with the exact maximum and the sum.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct Histogram {
    counts: [u32; BINS],
    n: u64,
    sum_us: u64,
    max_us: u64,
}

impl Default for Histogram {
    fn default() -> Self {
        Self::new()
    }
}

impl fmt::Debug for Histogram {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Histogram")
            .field("n", &self.n)
            .field("p50_us", &self.p50_us())
            .field("p99_us", &self.p99_us())
            .field("max_us", &self.max_us)
            .finish()
    }
}

/// The bin of a value in µs.
fn bin_of(us: u64) -> usize {
    if us < LINEAR {
        return us as usize;
    }
    // the octave [2^e, 2^(e+1)) with e >= 5, then the top SUB_BITS bits below the leading one
    let e = 63 - us.leading_zeros();
    let octave = (e - LINEAR_BITS) as usize;
    if octave >= OCTAVES {
        return BINS - 1;
    }
    let sub = ((us >> (e - SUB_BITS)) & (SUB - 1)) as usize;
    LINEAR as usize + octave * SUB as usize + sub
}

/// The largest value in µs that falls in bin `b`.
fn upper_of(b: usize) -> u64 {
    if b < LINEAR as usize {
        return b as u64;
    }
    let k = b - LINEAR as usize;
    let (octave, sub) = ((k / SUB as usize) as u32, (k % SUB as usize) as u64);
    let e = octave + LINEAR_BITS;
    let width = 1u64 << (e - SUB_BITS);
    (1u64 << e) + (sub + 1) * width - 1
}

impl Histogram {
    pub const fn new() -> Self {
        Self {
            counts: [0; BINS],
            n: 0,
            sum_us: 0,
            max_us: 0,
        }
    }

    /// Count one value, µs.
    pub fn record_us(&mut self, us: u64) {
        let b = bin_of(us);
        self.counts[b] = self.counts[b].saturating_add(1);
        self.n += 1;
        self.sum_us = self.sum_us.saturating_add(us);
        self.max_us = self.max_us.max(us);
    }

    /// Count one duration (rounded down to the µs).
    pub fn record(&mut self, d: Duration) {
        self.record_us(u64::try_from(d.as_micros()).unwrap_or(u64::MAX));
    }

    /// Count one duration in seconds; negative ones count as 0.
    pub fn record_s(&mut self, s: f64) {
        let us = if s.is_finite() && s > 0.0 {
            (s * 1e6) as u64
        } else {
            0
        };
        self.record_us(us);
    }

    pub fn count(&self) -> u64 {
        self.n
    }
    pub fn max_us(&self) -> u64 {
        self.max_us
    }
    pub fn mean_us(&self) -> f64 {
        if self.n == 0 {
            0.0
        } else {
            self.sum_us as f64 / self.n as f64
        }
    }

    /// The value at or below which a fraction `q` (0..=1) of the counts lie, µs: the upper
    /// edge of that value's bin, at most the maximum. 0 with no counts.
    pub fn quantile_us(&self, q: f64) -> u64 {
        if self.n == 0 {
            return 0;
        }
        // the rank of the value: ceil(q n), at least 1
        let rank = ((q.clamp(0.0, 1.0) * self.n as f64).ceil() as u64).max(1);
        let mut seen = 0u64;
        for (b, &c) in self.counts.iter().enumerate() {
            seen += u64::from(c);
            if seen >= rank {
                // the overflow bin has no upper edge but the maximum
                return if b == BINS - 1 {
                    self.max_us
                } else {
                    upper_of(b).min(self.max_us)
                };
            }
        }
        self.max_us
    }
    pub fn p50_us(&self) -> u64 {
        self.quantile_us(0.50)
    }
    pub fn p99_us(&self) -> u64 {
        self.quantile_us(0.99)
    }

    /// `p50/p99/max` in ms, for a log line.
    pub fn brief(&self) -> Brief<'_> {
        Brief(self)
    }
}

/// `p50 0.012 p99 0.034 max 0.100 ms (n 2000)`.
pub struct Brief<'a>(&'a Histogram);

impl fmt::Display for Brief<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let h = self.0;
        let ms = |us: u64| us as f64 / 1e3;
        write!(
            f,
            "p50 {:.3} p99 {:.3} max {:.3} ms (n {})",
            ms(h.p50_us()),
            ms(h.p99_us()),
            ms(h.max_us()),
            h.count()
        )
    }
}

/// The cycle's timing since it started.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CycleTiming {
    /// A cycle's start minus its deadline (the wake-up's lateness), every cycle after the
    /// first.
    pub jitter: Histogram,
    /// The law's update, every controlled cycle.
    pub compute: Histogram,
    /// Reading the arm plus writing it (the write on controlled cycles only), every cycle the
    /// read was tried.
    pub bus: Histogram,
}

impl CycleTiming {
    /// One line: `jitter ... | compute ... | bus ...`.
    pub fn summary(&self) -> Summary<'_> {
        Summary(self)
    }
}

pub struct Summary<'a>(&'a CycleTiming);

impl fmt::Display for Summary<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "jitter {} | compute {} | bus {}",
            self.0.jitter.brief(),
            self.0.compute.brief(),
            self.0.bus.brief()
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bins_cover_the_range_in_order_and_edges_are_consistent() {
        let mut last = 0;
        for us in 0..200_000u64 {
            let b = bin_of(us);
            assert!(b >= last, "{us}: bin {b} after {last}");
            assert!(
                us <= upper_of(b),
                "{us} above its bin's edge {}",
                upper_of(b)
            );
            if b > 0 {
                assert!(us > upper_of(b - 1), "{us} also fits bin {}", b - 1);
            }
            last = b;
        }
        assert_eq!(bin_of(u64::MAX), BINS - 1);
        assert_eq!(upper_of(BINS - 1), (1u64 << 26) - 1);
        // each bin above the linear range is at most 1/16 of its lower edge wide
        for b in LINEAR as usize + 1..BINS {
            let (lo, hi) = (upper_of(b - 1) + 1, upper_of(b));
            assert!((hi - lo + 1) * 16 <= lo, "bin {b}: {lo}..={hi}");
        }
    }

    #[test]
    fn percentiles_of_a_uniform_distribution() {
        // 1..=10_000 µs once each: p50 = 5000, p99 = 9900, max = 10_000
        let mut h = Histogram::new();
        for us in 1..=10_000 {
            h.record_us(us);
        }
        assert_eq!(h.count(), 10_000);
        assert_eq!(h.max_us(), 10_000);
        assert!((h.mean_us() - 5000.5).abs() < 1e-9);
        let within = |got: u64, exact: u64| got >= exact && got as f64 <= exact as f64 * 1.0625;
        assert!(within(h.p50_us(), 5000), "p50 {}", h.p50_us());
        assert!(within(h.p99_us(), 9900), "p99 {}", h.p99_us());
        assert_eq!(h.quantile_us(1.0), 10_000);
        assert_eq!(h.quantile_us(0.0), 1, "the smallest value's bin");
    }

    #[test]
    fn percentiles_of_a_long_tail_are_exact_in_the_linear_range() {
        // 98 % at 10 µs, 1 % at 20 µs, 1 % at 5 ms
        let mut h = Histogram::new();
        for k in 0..1000 {
            h.record_us(match k % 100 {
                0 => 5000,
                1 => 20,
                _ => 10,
            });
        }
        assert_eq!(h.p50_us(), 10);
        assert_eq!(h.quantile_us(0.98), 10);
        assert_eq!(h.p99_us(), 20);
        assert_eq!(h.quantile_us(0.995), 5000);
        assert_eq!(h.max_us(), 5000);
    }

    #[test]
    fn an_empty_histogram_and_odd_inputs() {
        let mut h = Histogram::new();
        assert_eq!((h.p50_us(), h.p99_us(), h.max_us()), (0, 0, 0));
        h.record_s(-1e-3);
        h.record_s(f64::NAN);
        h.record(Duration::from_secs(1000));
        assert_eq!(h.count(), 3);
        assert_eq!(h.p50_us(), 0, "negative and NaN count as 0");
        assert_eq!(h.max_us(), 1_000_000_000);
        assert_eq!(
            h.quantile_us(1.0),
            1_000_000_000,
            "the overflow bin answers the max"
        );
        assert_eq!(
            format!("{}", h.brief()),
            "p50 0.000 p99 1000000.000 max 1000000.000 ms (n 3)"
        );
    }
}
