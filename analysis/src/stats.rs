//! Exact summary statistics.
//!
//! Percentiles use the nearest-rank method on the exact values: the q-th
//! percentile of n values is the ceil(q·n/100)-th smallest (1-based). The rank
//! is computed in integer arithmetic so that an independent reader (see
//! `scripts/check_recording.py`) gets bit-identical percentiles; no histogram
//! bucketing is involved. Latencies, which a run produces without end, are
//! summarised in an HDR histogram instead ([`Distribution::from_latencies`]):
//! the same fields, the percentiles to `hybrot_algo::latency_histogram`'s
//! stated precision.

use serde::{Deserialize, Serialize};

/// Count, mean, extremes and nearest-rank percentiles of a set of values.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Distribution {
    pub count: usize,
    /// Arithmetic mean, summed in input order.
    pub mean: f64,
    pub min: f64,
    pub p50: f64,
    pub p90: f64,
    pub p99: f64,
    pub max: f64,
}

/// The 1-based nearest rank ceil(q·n/100) for an integer percent q.
pub fn nearest_rank(percent: u64, n: usize) -> usize {
    let n = n as u64;
    let rank = (percent * n).div_ceil(100).max(1);
    rank.min(n) as usize
}

impl Distribution {
    /// The distribution of latencies recorded in `histogram` (ns), in units of
    /// `unit_ns` ns (1e3: µs, 1e6: ms); `None` when it is empty. Count, mean,
    /// min and max are exact; p50, p90 and p99 are at least the exact
    /// nearest-rank values and at most
    /// [`hybrot_algo::latency_histogram::RELATIVE_PRECISION`] above them.
    pub fn from_latencies(
        histogram: &hybrot_algo::latency_histogram::LatencyHistogram,
        unit_ns: f64,
    ) -> Option<Self> {
        let s = histogram.summary()?;
        let u = |ns: i64| ns as f64 / unit_ns;
        Some(Self {
            count: s.count as usize,
            mean: s.mean_ns / unit_ns,
            min: u(s.min_ns),
            p50: u(s.p50_ns),
            p90: u(s.p90_ns),
            p99: u(s.p99_ns),
            max: u(s.max_ns),
        })
    }

    /// Builds the distribution; `None` for no values. NaNs are dropped
    /// (they have no rank), so `count` is the number of finite-or-infinite
    /// values used.
    pub fn from_values(mut values: Vec<f64>) -> Option<Self> {
        values.retain(|v| !v.is_nan());
        if values.is_empty() {
            return None;
        }
        let sum: f64 = values.iter().sum();
        let count = values.len();
        values.sort_by(f64::total_cmp);
        let at = |percent| values[nearest_rank(percent, count) - 1];
        Some(Self {
            count,
            mean: sum / count as f64,
            min: values[0],
            p50: at(50),
            p90: at(90),
            p99: at(99),
            max: values[count - 1],
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn empty_is_none() {
        assert_eq!(Distribution::from_values(vec![]), None);
        assert_eq!(Distribution::from_values(vec![f64::NAN]), None);
    }

    #[test]
    fn nearest_rank_examples() {
        // 1..=10: p50 is the 5th, p90 the 9th, p99 the 10th smallest.
        let d =
            Distribution::from_values((1..=10).rev().map(f64::from).collect()).expect("non-empty");
        assert_eq!(d.count, 10);
        assert_eq!(
            (d.min, d.p50, d.p90, d.p99, d.max),
            (1.0, 5.0, 9.0, 10.0, 10.0)
        );
        assert_eq!(d.mean, 5.5);
        // 1..=100: ranks land exactly on 50, 90, 99.
        let d = Distribution::from_values((1..=100).map(f64::from).collect()).expect("non-empty");
        assert_eq!((d.p50, d.p90, d.p99), (50.0, 90.0, 99.0));
        // A single value is every percentile.
        let d = Distribution::from_values(vec![3.5]).expect("non-empty");
        assert_eq!((d.min, d.p50, d.p99, d.max), (3.5, 3.5, 3.5, 3.5));
    }

    #[test]
    fn rank_is_integer_exact() {
        // 0.99 * 100 style float products would be off by one ulp; integers are not.
        assert_eq!(nearest_rank(99, 100), 99);
        assert_eq!(nearest_rank(99, 101), 100);
        assert_eq!(nearest_rank(50, 1), 1);
        assert_eq!(nearest_rank(50, 3), 2);
    }

    proptest! {
        #[test]
        fn percentiles_are_members_and_ordered(values in prop::collection::vec(-1e9f64..1e9, 1..200)) {
            let d = Distribution::from_values(values.clone()).expect("non-empty");
            prop_assert_eq!(d.count, values.len());
            prop_assert!(d.min <= d.p50 && d.p50 <= d.p90 && d.p90 <= d.p99 && d.p99 <= d.max);
            for p in [d.min, d.p50, d.p90, d.p99, d.max] {
                prop_assert!(values.contains(&p));
            }
            // Nearest rank: at least q% of values are <= the q-th percentile.
            let below = values.iter().filter(|v| **v <= d.p90).count();
            prop_assert!(below * 100 >= 90 * values.len());
            let strictly_below = values.iter().filter(|v| **v < d.p90).count();
            prop_assert!(strictly_below * 100 < 90 * values.len());
        }
    }
}
