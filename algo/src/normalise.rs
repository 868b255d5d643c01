//! Per-channel z-scoring with statistics from a calibration period (thesis: 5 s).

use crate::AlgoError;

/// Welford's running mean and variance; numerically stable for long calibrations.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Welford {
    n: u64,
    mean: f64,
    m2: f64,
}

impl Welford {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn push(&mut self, x: f64) {
        self.n += 1;
        let delta = x - self.mean;
        self.mean += delta / self.n as f64;
        self.m2 += delta * (x - self.mean);
    }

    pub fn count(&self) -> u64 {
        self.n
    }

    /// Mean of the values pushed so far (0 when none).
    pub fn mean(&self) -> f64 {
        self.mean
    }

    /// Population variance M2/n; 0 with fewer than two values.
    pub fn variance(&self) -> f64 {
        if self.n < 2 {
            0.0
        } else {
            self.m2 / self.n as f64
        }
    }

    pub fn std_dev(&self) -> f64 {
        self.variance().sqrt()
    }
}

/// Maximum number of channels a [`Normaliser`] accepts.
pub const MAX_CHANNELS: usize = 16;

/// A normaliser's frozen statistics per channel (what a restarted window stage
/// takes over, so a restart costs no new calibration).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Calibration {
    pub mean: Vec<f64>,
    /// Used for scaling: > 0 (a channel's 0 is saved as 1).
    pub std: Vec<f64>,
}

impl crate::persistent::Persistent for Calibration {
    const VERSION: u32 = 1;

    /// One mean and one std per channel, all finite, every std > 0.
    fn is_usable(&self) -> bool {
        self.mean.len() == self.std.len()
            && self.mean.iter().all(|m| m.is_finite())
            && self.std.iter().all(|s| s.is_finite() && *s > 0.0)
    }
}

/// Z-scores multi-channel samples once a calibration period has been observed.
#[derive(Debug, Clone)]
pub struct Normaliser {
    calibration_samples: u64,
    stats: Vec<Welford>,
    // Frozen at the end of calibration so scaling cannot drift afterwards.
    mean: Vec<f64>,
    inv_std: Vec<f64>,
    std: Vec<f64>,
    calibrated: bool,
    rejected: u64,
    /// Samples fed during calibration (the calibration length counts these, not
    /// the finite values a channel happened to get).
    calibration_seen: u64,
    /// Non-finite values (NaN, ±inf) left out of the calibration statistics.
    non_finite: u64,
}

impl Normaliser {
    /// `channels` in 1..=16, `calibration_samples` >= 1.
    pub fn new(channels: usize, calibration_samples: u64) -> Result<Self, AlgoError> {
        if channels == 0 || channels > MAX_CHANNELS {
            return Err(AlgoError::invalid(
                "channels",
                format!("{channels} is outside 1..={MAX_CHANNELS}"),
            ));
        }
        if calibration_samples == 0 {
            return Err(AlgoError::invalid(
                "calibration_samples",
                "must be at least 1",
            ));
        }
        Ok(Self {
            calibration_samples,
            stats: vec![Welford::new(); channels],
            mean: vec![0.0; channels],
            inv_std: vec![1.0; channels],
            std: vec![1.0; channels],
            calibrated: false,
            rejected: 0,
            calibration_seen: 0,
            non_finite: 0,
        })
    }

    pub fn channels(&self) -> usize {
        self.stats.len()
    }

    /// Feeds one multi-channel sample (`x.len() == channels`). During calibration the
    /// per-channel statistics are updated and `false` is returned: as in the thesis,
    /// calibration samples (including the one that completes calibration) are not
    /// emitted. Afterwards `out[c] = (x[c] - mean[c]) / std[c]` (std 0 replaced by 1)
    /// and `true` is returned.
    ///
    /// A non-finite value (a NaN from a railed or faulty input) is left out of the
    /// calibration statistics, so one bad sample cannot poison the mean and the
    /// scale for the rest of the run; it is counted in [`Normaliser::non_finite`].
    /// After calibration it is passed through (z-scored, so still non-finite).
    ///
    /// A sample whose `x` length differs from `channels`, or whose `out` is shorter,
    /// is ignored (returns `false`) and counted in [`Normaliser::rejected`].
    pub fn push(&mut self, x: &[f32], out: &mut [f32]) -> bool {
        let ch = self.stats.len();
        if x.len() != ch || (self.calibrated && out.len() < ch) {
            self.rejected += 1;
            return false;
        }
        if !self.calibrated {
            for (s, &v) in self.stats.iter_mut().zip(x) {
                if v.is_finite() {
                    s.push(f64::from(v));
                } else {
                    self.non_finite += 1;
                }
            }
            self.calibration_seen += 1;
            if self.calibration_seen >= self.calibration_samples {
                self.finish_calibration();
            }
            return false;
        }
        for c in 0..ch {
            out[c] = ((f64::from(x[c]) - self.mean[c]) * self.inv_std[c]) as f32;
        }
        true
    }

    fn finish_calibration(&mut self) {
        for (c, s) in self.stats.iter().enumerate() {
            let sd = s.std_dev();
            // A flat (or non-finite) channel would otherwise divide by zero.
            let sd = if sd > 0.0 && sd.is_finite() { sd } else { 1.0 };
            self.mean[c] = s.mean();
            self.std[c] = sd;
            self.inv_std[c] = 1.0 / sd;
        }
        self.calibrated = true;
    }

    pub fn is_calibrated(&self) -> bool {
        self.calibrated
    }

    /// The channel's mean: running during calibration, frozen afterwards. NaN for a
    /// channel index out of range.
    pub fn mean(&self, channel: usize) -> f64 {
        match self.stats.get(channel) {
            None => f64::NAN,
            Some(s) if !self.calibrated => s.mean(),
            Some(_) => self.mean[channel],
        }
    }

    /// The standard deviation used for scaling once calibrated (0 replaced by 1); the
    /// running value during calibration. NaN for a channel index out of range.
    pub fn std_dev(&self, channel: usize) -> f64 {
        match self.stats.get(channel) {
            None => f64::NAN,
            Some(s) if !self.calibrated => s.std_dev(),
            Some(_) => self.std[channel],
        }
    }

    /// The frozen calibration, for a restarted stage to take over; `None` while
    /// still calibrating.
    pub fn calibration(&self) -> Option<Calibration> {
        self.calibrated.then(|| Calibration {
            mean: self.mean.clone(),
            std: self.std.clone(),
        })
    }

    /// Takes over a calibration [`Normaliser::calibration`] gave: the normaliser
    /// is calibrated at once, with exactly those statistics. Returns false (and
    /// changes nothing) when it is for another channel count or is not usable.
    pub fn restore_calibration(&mut self, calibration: &Calibration) -> bool {
        use crate::persistent::Persistent;
        if calibration.mean.len() != self.stats.len() || !calibration.is_usable() {
            return false;
        }
        self.inv_std = calibration.std.iter().map(|s| 1.0 / s).collect();
        self.mean = calibration.mean.clone();
        self.std = calibration.std.clone();
        self.calibrated = true;
        true
    }

    /// Samples ignored because of a channel-count mismatch.
    pub fn rejected(&self) -> u64 {
        self.rejected
    }

    /// Non-finite values left out of the calibration.
    pub fn non_finite(&self) -> u64 {
        self.non_finite
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    fn a_restored_calibration_scales_exactly_as_the_original() {
        let mut a = Normaliser::new(2, 100).unwrap();
        let mut z = [0.0f32; 2];
        for i in 0..100 {
            let x = [(i as f32 * 0.37).sin() * 3.0 + 1.0, (i % 7) as f32 * 0.01];
            a.push(&x, &mut z);
        }
        let saved = serde_json::to_string(&a.calibration().unwrap()).unwrap();
        let mut b = Normaliser::new(2, 100).unwrap();
        assert!(b.calibration().is_none());
        assert!(b.restore_calibration(&serde_json::from_str(&saved).unwrap()));
        assert!(b.is_calibrated());
        let (mut za, mut zb) = ([0.0f32; 2], [0.0f32; 2]);
        for x in [[0.5f32, 0.02], [-4.0, 0.06], [9.0, -1.0]] {
            assert!(a.push(&x, &mut za));
            assert!(b.push(&x, &mut zb));
            assert_eq!(za, zb);
        }
    }

    #[test]
    fn a_calibration_that_does_not_fit_is_refused() {
        let mut n = Normaliser::new(2, 10).unwrap();
        let calibration = |mean: &[f64], std: &[f64]| Calibration {
            mean: mean.to_vec(),
            std: std.to_vec(),
        };
        for bad in [
            calibration(&[0.0], &[1.0]),
            calibration(&[0.0, 0.0], &[1.0]),
            calibration(&[0.0, 0.0], &[1.0, 0.0]),
            calibration(&[0.0, f64::NAN], &[1.0, 1.0]),
            calibration(&[0.0, 0.0], &[1.0, f64::INFINITY]),
            calibration(&[0.0, 0.0, 0.0], &[1.0, 1.0, 1.0]),
        ] {
            assert!(!n.restore_calibration(&bad), "{bad:?}");
            assert!(!n.is_calibrated());
        }
        assert!(n.restore_calibration(&calibration(&[0.5, -1.0], &[2.0, 1e-3])));
        let mut z = [0.0f32; 2];
        assert!(n.push(&[4.5, -1.0], &mut z));
        assert_eq!(z, [2.0, 0.0]);
    }

    #[test]
    fn welford_matches_two_pass_population_variance() {
        let xs = [2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0];
        let mut w = Welford::new();
        for &x in &xs {
            w.push(x);
        }
        assert_eq!(w.count(), 8);
        assert!((w.mean() - 5.0).abs() < 1e-12);
        assert!((w.variance() - 4.0).abs() < 1e-12);
        assert!((w.std_dev() - 2.0).abs() < 1e-12);
    }

    #[test]
    fn welford_variance_is_zero_below_two_samples() {
        let mut w = Welford::new();
        assert_eq!(w.variance(), 0.0);
        w.push(3.0);
        assert_eq!(w.variance(), 0.0);
        assert_eq!(w.mean(), 3.0);
    }

    #[test]
    fn welford_is_stable_with_a_large_offset() {
        let mut w = Welford::new();
        for i in 0..1000 {
            w.push(1e9 + f64::from(i % 2));
        }
        assert!((w.variance() - 0.25).abs() < 1e-6);
    }

    #[test]
    fn rejects_bad_parameters() {
        assert!(Normaliser::new(0, 10).is_err());
        assert!(Normaliser::new(17, 10).is_err());
        assert!(Normaliser::new(2, 0).is_err());
        assert!(Normaliser::new(16, 1).is_ok());
    }

    #[test]
    fn calibration_samples_are_not_emitted_then_z_scores() {
        let mut n = Normaliser::new(2, 4).unwrap();
        let mut out = [0.0f32; 2];
        // ch0: 1,3,1,3 -> mean 2, std 1; ch1 constant -> std replaced by 1.
        for v in [1.0, 3.0, 1.0, 3.0] {
            assert!(!n.push(&[v, 7.0], &mut out));
        }
        assert!(n.is_calibrated());
        assert_eq!(n.mean(0), 2.0);
        assert_eq!(n.std_dev(0), 1.0);
        assert_eq!(n.std_dev(1), 1.0);
        assert!(n.push(&[5.0, 8.0], &mut out));
        assert_eq!(out, [3.0, 1.0]);
    }

    #[test]
    fn a_nan_during_calibration_does_not_poison_the_statistics() {
        let mut n = Normaliser::new(2, 5).unwrap();
        let mut out = [0.0f32; 2];
        for x in [
            [1.0, 7.0],
            [f32::NAN, 7.0],
            [3.0, f32::INFINITY],
            [1.0, 7.0],
            [3.0, 7.0],
        ] {
            assert!(!n.push(&x, &mut out));
        }
        // The calibration still ends after 5 samples, with the 4 finite values of
        // channel 0 (1, 3, 1, 3) and the 4 of channel 1.
        assert!(n.is_calibrated());
        assert_eq!(n.non_finite(), 2);
        assert_eq!((n.mean(0), n.std_dev(0)), (2.0, 1.0));
        assert_eq!((n.mean(1), n.std_dev(1)), (7.0, 1.0));
        assert!(n.push(&[5.0, 8.0], &mut out));
        assert_eq!(out, [3.0, 1.0]);
    }

    #[test]
    fn a_channel_with_no_finite_value_gets_mean_0_and_scale_1() {
        let mut n = Normaliser::new(1, 3).unwrap();
        let mut out = [0.0f32; 1];
        for _ in 0..3 {
            n.push(&[f32::NAN], &mut out);
        }
        assert!(n.is_calibrated());
        assert_eq!((n.mean(0), n.std_dev(0)), (0.0, 1.0));
        assert!(n.push(&[2.0], &mut out));
        assert_eq!(out, [2.0]);
    }

    #[test]
    fn mismatched_lengths_are_ignored_and_counted() {
        let mut n = Normaliser::new(2, 1).unwrap();
        let mut out = [0.0f32; 2];
        assert!(!n.push(&[1.0], &mut out));
        assert!(!n.is_calibrated());
        assert_eq!(n.rejected(), 1);
        assert!(!n.push(&[1.0, 2.0], &mut out));
        assert!(n.is_calibrated());
        let mut short = [0.0f32; 1];
        assert!(!n.push(&[1.0, 2.0], &mut short));
        assert_eq!(n.rejected(), 2);
        assert!(n.mean(5).is_nan());
    }
}
