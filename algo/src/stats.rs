//! Latency / jitter summaries with nearest-rank percentiles.

/// Summary of a set of values. Percentiles use the nearest-rank definition: the
/// p-th percentile is the `ceil(p·n)`-th smallest value (1-based), so it is always one
/// of the observed values (p50 of [1, 2, 3, 4] is 2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Summary {
    pub count: usize,
    pub mean: f64,
    pub min: f64,
    pub p50: f64,
    pub p90: f64,
    pub p99: f64,
    pub max: f64,
}

/// Summarises `values`, reordering the slice in place: NaNs are moved to the end and
/// excluded, the rest sorted ascending with `total_cmp`. `None` if no non-NaN value.
pub fn summarize(values: &mut [f64]) -> Option<Summary> {
    let mut n = 0;
    for i in 0..values.len() {
        if !values[i].is_nan() {
            values.swap(n, i);
            n += 1;
        }
    }
    if n == 0 {
        return None;
    }
    let v = &mut values[..n];
    v.sort_unstable_by(f64::total_cmp);
    // Integer rank arithmetic avoids ceil(0.99·100) landing on 100 through rounding.
    let rank = |pct: usize| v[(pct * n).div_ceil(100).clamp(1, n) - 1];
    Some(Summary {
        count: n,
        mean: v.iter().sum::<f64>() / n as f64,
        min: v[0],
        p50: rank(50),
        p90: rank(90),
        p99: rank(99),
        max: v[n - 1],
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_small() {
        let s = summarize(&mut [4.0, 1.0, 3.0, 2.0]).unwrap();
        assert_eq!(s.count, 4);
        assert_eq!(
            (s.min, s.p50, s.p90, s.p99, s.max),
            (1.0, 2.0, 4.0, 4.0, 4.0)
        );
        assert_eq!(s.mean, 2.5);
    }

    #[test]
    fn nearest_rank_hundred() {
        let mut v: Vec<f64> = (1..=100).rev().map(f64::from).collect();
        let s = summarize(&mut v).unwrap();
        assert_eq!((s.p50, s.p90, s.p99, s.max), (50.0, 90.0, 99.0, 100.0));
        assert_eq!(v[0], 1.0);
    }

    #[test]
    fn nans_are_filtered() {
        let mut v = [f64::NAN, 5.0, f64::NAN, -1.0];
        let s = summarize(&mut v).unwrap();
        assert_eq!(s.count, 2);
        assert_eq!((s.min, s.max, s.p50), (-1.0, 5.0, -1.0));
        assert!(summarize(&mut [f64::NAN]).is_none());
        assert!(summarize(&mut []).is_none());
    }
}
