//! Per-cycle intervals of the pyloric rhythm and the least-squares check of the
//! dynamical invariants (LP-PD and PY-PD intervals linear in the period).

use crate::{AlgoError, Label};

/// One complete LP → PY → PD → LP cycle (onsets in samples, intervals in seconds).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cycle {
    pub lp_onset: u64,
    pub py_onset: u64,
    pub pd_onset: u64,
    pub next_lp_onset: u64,
    /// next LP − LP.
    pub period_s: f64,
    /// PD − LP.
    pub lp_pd_s: f64,
    /// PD − PY.
    pub py_pd_s: f64,
}

/// Builds [`Cycle`]s from accepted onsets.
#[derive(Debug, Clone)]
pub struct CycleTracker {
    sample_rate_hz: f64,
    lp: Option<u64>,
    py: Option<u64>,
    pd: Option<u64>,
    last_seen: Option<u64>,
}

impl CycleTracker {
    pub fn new(sample_rate_hz: f64) -> Result<Self, AlgoError> {
        if !(sample_rate_hz.is_finite() && sample_rate_hz > 0.0) {
            return Err(AlgoError::invalid(
                "sample_rate_hz",
                format!("{sample_rate_hz} must be finite and > 0"),
            ));
        }
        Ok(Self {
            sample_rate_hz,
            lp: None,
            py: None,
            pd: None,
            last_seen: None,
        })
    }

    /// Feeds accepted onsets in time order. At each LP onset, when the previous LP
    /// onset, then a PY onset, then a PD onset came in that order (the latest PY since
    /// the previous LP and the latest PD after that PY), returns the cycle. An onset
    /// earlier than one already seen is ignored; Noise is ignored.
    pub fn push(&mut self, neuron: Label, onset_sample: u64) -> Option<Cycle> {
        if neuron == Label::Noise {
            return None;
        }
        if self.last_seen.is_some_and(|t| onset_sample < t) {
            return None;
        }
        self.last_seen = Some(onset_sample);
        match neuron {
            Label::Lp => {
                let cycle = match (self.lp, self.py, self.pd) {
                    (Some(lp), Some(py), Some(pd)) if lp < py && py < pd && pd < onset_sample => {
                        let s = |n: u64| n as f64 / self.sample_rate_hz;
                        Some(Cycle {
                            lp_onset: lp,
                            py_onset: py,
                            pd_onset: pd,
                            next_lp_onset: onset_sample,
                            period_s: s(onset_sample - lp),
                            lp_pd_s: s(pd - lp),
                            py_pd_s: s(pd - py),
                        })
                    }
                    _ => None,
                };
                self.lp = Some(onset_sample);
                self.py = None;
                self.pd = None;
                cycle
            }
            Label::Py => {
                if self.lp.is_some() {
                    self.py = Some(onset_sample);
                    // A PD before this PY cannot close the cycle any more.
                    self.pd = None;
                }
                None
            }
            Label::Pd => {
                if self.py.is_some() {
                    self.pd = Some(onset_sample);
                }
                None
            }
            Label::Noise => None,
        }
    }
}

/// Result of [`linear_fit`]: `y ≈ slope·x + intercept`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinearFit {
    pub slope: f64,
    pub intercept: f64,
    /// Coefficient of determination; 1 when y is constant (the fit is exact).
    pub r_squared: f64,
}

/// Ordinary least-squares fit of `y` against `x`. `None` when the lengths differ, there
/// are fewer than 2 points, any value is non-finite, or `x` is constant.
pub fn linear_fit(x: &[f64], y: &[f64]) -> Option<LinearFit> {
    if x.len() != y.len() || x.len() < 2 {
        return None;
    }
    if x.iter().chain(y).any(|v| !v.is_finite()) {
        return None;
    }
    let n = x.len() as f64;
    let mx = x.iter().sum::<f64>() / n;
    let my = y.iter().sum::<f64>() / n;
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for (&a, &b) in x.iter().zip(y) {
        let (dx, dy) = (a - mx, b - my);
        sxx += dx * dx;
        sxy += dx * dy;
        syy += dy * dy;
    }
    if sxx == 0.0 {
        return None;
    }
    let slope = sxy / sxx;
    let intercept = my - slope * mx;
    let r_squared = if syy == 0.0 {
        1.0
    } else {
        (sxy * sxy) / (sxx * syy)
    };
    Some(LinearFit {
        slope,
        intercept,
        r_squared,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::test_data::shared_data;
    use Label::*;

    #[test]
    fn rejects_bad_rate() {
        assert!(CycleTracker::new(0.0).is_err());
        assert!(CycleTracker::new(f64::NAN).is_err());
    }

    #[test]
    fn emits_cycle_in_order() {
        let mut t = CycleTracker::new(10.0).unwrap();
        assert_eq!(t.push(Lp, 10), None);
        assert_eq!(t.push(Py, 14), None);
        assert_eq!(t.push(Pd, 16), None);
        let c = t.push(Lp, 20).unwrap();
        assert_eq!(
            (c.lp_onset, c.py_onset, c.pd_onset, c.next_lp_onset),
            (10, 14, 16, 20)
        );
        assert!((c.period_s - 1.0).abs() < 1e-12);
        assert!((c.lp_pd_s - 0.6).abs() < 1e-12);
        assert!((c.py_pd_s - 0.2).abs() < 1e-12);
    }

    #[test]
    fn incomplete_or_misordered_cycles_are_not_emitted() {
        let mut t = CycleTracker::new(1.0).unwrap();
        assert_eq!(t.push(Py, 1), None);
        assert_eq!(t.push(Pd, 2), None);
        // No previous LP.
        assert_eq!(t.push(Lp, 3), None);
        // PD before PY.
        t.push(Pd, 4);
        t.push(Py, 5);
        assert_eq!(t.push(Lp, 6), None);
        // Latest PY then latest PD are used.
        t.push(Py, 7);
        t.push(Pd, 8);
        t.push(Py, 9);
        t.push(Pd, 10);
        let c = t.push(Lp, 12).unwrap();
        assert_eq!((c.py_onset, c.pd_onset), (9, 10));
        // An onset from the past is ignored.
        assert_eq!(t.push(Py, 11), None);
        t.push(Pd, 13);
        assert_eq!(t.push(Lp, 14), None);
    }

    #[test]
    fn linear_fit_exact_and_noisy() {
        let x = [1.0, 2.0, 3.0, 4.0];
        let y = [3.0, 5.0, 7.0, 9.0];
        let f = linear_fit(&x, &y).unwrap();
        assert!((f.slope - 2.0).abs() < 1e-12 && (f.intercept - 1.0).abs() < 1e-12);
        assert!((f.r_squared - 1.0).abs() < 1e-12);
        let f = linear_fit(&x, &[1.0, 3.0, 2.0, 4.0]).unwrap();
        assert!((f.slope - 0.8).abs() < 1e-12);
        assert!((f.r_squared - 0.64).abs() < 1e-12);
        assert!(linear_fit(&[1.0], &[1.0]).is_none());
        assert!(linear_fit(&[1.0, 1.0], &[1.0, 2.0]).is_none());
        assert!(linear_fit(&[1.0, 2.0], &[1.0]).is_none());
        assert!(linear_fit(&[1.0, f64::NAN], &[1.0, 2.0]).is_none());
    }

    /// The Prinz-type model cycles from mackelab/pyloric: the reference figures of the
    /// data README must come out of CycleTracker + linear_fit.
    #[test]
    #[ignore = "needs ../shared/data (beside the checkout): cargo test -- --include-ignored"]
    fn model_cycles_reproduce_published_invariants() {
        let path = shared_data("gnb-burst-reset/derived_sim_noIext_cycles.csv");
        let text = std::fs::read_to_string(&path).unwrap();
        let rate = 10_000.0;
        let to_samples = |s: f64| (s * rate).round() as u64;
        let rows: Vec<Vec<f64>> = text
            .lines()
            .skip(1)
            .filter(|l| !l.trim().is_empty())
            .map(|l| {
                l.split(',')
                    .map(|v| v.trim().parse::<f64>().unwrap())
                    .collect()
            })
            .collect();
        let mut t = CycleTracker::new(rate).unwrap();
        let mut cycles = Vec::new();
        for (i, r) in rows.iter().enumerate() {
            if r[0] != 1.0 {
                continue;
            }
            let (lp, py, pd, next) = (r[1], r[3], r[5], r[7]);
            cycles.extend(t.push(Lp, to_samples(lp)));
            t.push(Py, to_samples(py));
            t.push(Pd, to_samples(pd));
            // Rows are usually contiguous; only close the cycle explicitly if the next
            // row does not start where this one ends.
            let contiguous = rows
                .get(i + 1)
                .is_some_and(|n| n[0] == 1.0 && to_samples(n[1]) == to_samples(next));
            if !contiguous {
                cycles.extend(t.push(Lp, to_samples(next)));
            }
        }
        let valid = rows.iter().filter(|r| r[0] == 1.0).count();
        assert_eq!(cycles.len(), valid);
        let period: Vec<f64> = cycles.iter().map(|c| c.period_s).collect();
        let lp_pd: Vec<f64> = cycles.iter().map(|c| c.lp_pd_s).collect();
        let py_pd: Vec<f64> = cycles.iter().map(|c| c.py_pd_s).collect();
        let mean = period.iter().sum::<f64>() / period.len() as f64;
        let sd =
            (period.iter().map(|p| (p - mean).powi(2)).sum::<f64>() / period.len() as f64).sqrt();
        let f1 = linear_fit(&period, &lp_pd).unwrap();
        let f2 = linear_fit(&period, &py_pd).unwrap();
        println!(
            "cycles {} period {mean:.3}±{sd:.3}; R² LP-PD {:.4} PY-PD {:.4}",
            cycles.len(),
            f1.r_squared,
            f2.r_squared
        );
        assert!((mean - 1.33).abs() < 0.01, "mean period {mean}");
        assert!((sd - 0.08).abs() < 0.02, "period sd {sd}");
        assert!(
            (f1.r_squared - 0.971).abs() < 0.01,
            "LP-PD R² {}",
            f1.r_squared
        );
        assert!(
            (f2.r_squared - 0.933).abs() < 0.01,
            "PY-PD R² {}",
            f2.r_squared
        );
    }
}
