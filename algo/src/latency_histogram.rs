//! Latency percentiles in bounded memory: an HDR histogram of nanoseconds.
//!
//! A run's latencies (sample to event, onset to injected current, each hop) are
//! summarised without keeping them: count, sum, minimum and maximum exactly,
//! the percentiles from an HDR histogram (`hdrhistogram`) with
//! [`SIGNIFICANT_DIGITS`] significant digits over 1 ns ..= 1 hour. A
//! percentile is the nearest-rank value (the ceil(q·n/100)-th smallest, the
//! rank in integers as in the exact statistics) rounded up to the top of its
//! histogram bucket: never below the exact nearest-rank value and at most
//! [`RELATIVE_PRECISION`] above it (and never above the exact maximum). The
//! histogram is allocated once (33,792 u64 counters, 270 kB, by its bucket layout); recording allocates nothing, so
//! a stage keeps one on its hot path.

use hdrhistogram::Histogram;

/// Significant decimal digits the histogram keeps.
pub const SIGNIFICANT_DIGITS: u8 = 3;

/// How far above the exact nearest-rank value a percentile may be, relative
/// (one bucket: 2^-10 of the value at 3 significant digits, under 0.1 %).
pub const RELATIVE_PRECISION: f64 = 1.0 / 1024.0;

/// Largest value kept apart from the others: 1 hour in ns. Larger values are
/// counted at this value (and the exact maximum still says how large).
pub const HIGHEST_NS: u64 = 3_600_000_000_000;

/// Count, mean, extremes (exact) and nearest-rank percentiles (HDR) of latencies, in ns.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LatencySummary {
    pub count: u64,
    pub mean_ns: f64,
    pub min_ns: i64,
    pub p50_ns: i64,
    pub p90_ns: i64,
    pub p99_ns: i64,
    pub max_ns: i64,
}

/// Latencies recorded one at a time (see the module documentation).
#[derive(Debug, Clone)]
pub struct LatencyHistogram {
    hist: Histogram<u64>,
    sum_ns: f64,
    min_ns: i64,
    max_ns: i64,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self::new()
    }
}

/// The 1-based nearest rank ceil(q·n/100) for an integer percent q, in integers.
fn nearest_rank(percent: u64, n: u64) -> u64 {
    (percent * n).div_ceil(100).clamp(1, n.max(1))
}

impl LatencyHistogram {
    pub fn new() -> Self {
        // The bounds are constants that new_with_bounds accepts (1 <= low,
        // high >= 2 * low, digits <= 5): this cannot fail.
        #[allow(clippy::expect_used)]
        let hist = Histogram::new_with_bounds(1, HIGHEST_NS, SIGNIFICANT_DIGITS)
            .expect("constant histogram bounds");
        Self {
            hist,
            sum_ns: 0.0,
            min_ns: i64::MAX,
            max_ns: i64::MIN,
        }
    }

    /// Records one latency. A negative one (clocks out of order) counts in the
    /// histogram as 0 (a percentile among them reads 0); the exact minimum keeps it.
    pub fn record(&mut self, ns: i64) {
        // Cannot fail: the value is clamped into the histogram's range.
        let _ = self.hist.record((ns.max(0) as u64).min(HIGHEST_NS));
        self.sum_ns += ns as f64;
        self.min_ns = self.min_ns.min(ns);
        self.max_ns = self.max_ns.max(ns);
    }

    /// How many latencies were recorded.
    pub fn count(&self) -> u64 {
        self.hist.len()
    }

    /// Forgets every latency recorded.
    pub fn clear(&mut self) {
        self.hist.reset();
        self.sum_ns = 0.0;
        self.min_ns = i64::MAX;
        self.max_ns = i64::MIN;
    }

    /// The nearest-rank `percent`-th percentile (see the module documentation).
    fn percentile(&self, percent: u64) -> i64 {
        let n = self.count();
        let rank = nearest_rank(percent, n);
        // (rank − ½) / n: the crate takes ceil(q·n) as the rank, which is then
        // exactly `rank` whatever the float rounding of q·n.
        let q = (rank as f64 - 0.5) / n as f64;
        let v = self.hist.value_at_quantile(q) as i64;
        v.clamp(self.min_ns, self.max_ns)
    }

    /// The summary, or `None` when nothing was recorded.
    pub fn summary(&self) -> Option<LatencySummary> {
        let count = self.count();
        (count > 0).then(|| LatencySummary {
            count,
            mean_ns: self.sum_ns / count as f64,
            min_ns: self.min_ns,
            p50_ns: self.percentile(50),
            p90_ns: self.percentile(90),
            p99_ns: self.percentile(99),
            max_ns: self.max_ns,
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn exact(values: &[i64], percent: u64) -> i64 {
        let mut v = values.to_vec();
        v.sort_unstable();
        v[nearest_rank(percent, v.len() as u64) as usize - 1]
    }

    #[test]
    fn nothing_recorded_is_no_summary() {
        assert_eq!(LatencyHistogram::new().summary(), None);
    }

    #[test]
    fn small_values_are_exact_and_ranks_are_nearest_rank() {
        let mut h = LatencyHistogram::new();
        for v in 1..=100 {
            h.record(v);
        }
        let s = h.summary().unwrap();
        assert_eq!((s.count, s.min_ns, s.max_ns), (100, 1, 100));
        // Below 2048 ns every value has its own bucket: exact.
        assert_eq!((s.p50_ns, s.p90_ns, s.p99_ns), (50, 90, 99));
        assert_eq!(s.mean_ns, 50.5);
        h.clear();
        assert_eq!(h.summary(), None);
    }

    #[test]
    fn negative_and_huge_values_keep_their_exact_extremes() {
        let mut h = LatencyHistogram::new();
        h.record(-5);
        h.record(10);
        h.record(i64::MAX / 2);
        let s = h.summary().unwrap();
        assert_eq!(s.min_ns, -5);
        assert_eq!(s.max_ns, i64::MAX / 2);
        assert!(s.p50_ns == 10, "{s:?}");
    }

    proptest! {
        /// Every percentile is at least the exact nearest-rank value and at
        /// most RELATIVE_PRECISION above it.
        #[test]
        fn percentiles_are_within_the_stated_precision(
            values in prop::collection::vec(0i64..2_000_000_000, 1..400),
        ) {
            let mut h = LatencyHistogram::new();
            for &v in &values {
                h.record(v);
            }
            let s = h.summary().unwrap();
            prop_assert_eq!(s.count, values.len() as u64);
            prop_assert_eq!(s.min_ns, *values.iter().min().unwrap());
            prop_assert_eq!(s.max_ns, *values.iter().max().unwrap());
            for (p, got) in [(50, s.p50_ns), (90, s.p90_ns), (99, s.p99_ns)] {
                let want = exact(&values, p);
                prop_assert!(got >= want, "p{} {} < exact {}", p, got, want);
                prop_assert!(
                    got as f64 <= want as f64 * (1.0 + RELATIVE_PRECISION) + 1.0,
                    "p{} {} > exact {} + precision", p, got, want
                );
            }
        }
    }
}
