//! The thesis's three hand-made window features for the k-means sorter: energy,
//! maximum amplitude and "prevailing frequency" (the FFT-magnitude-weighted mean bin).
//!
//! [`FeatureExtractor`] plans its FFT and allocates its buffers once in
//! [`FeatureExtractor::new`]; [`FeatureExtractor::extract`] does no allocation, so it can
//! run on the per-window path.
//!
//! A property of the thesis's definition worth knowing: for a real window the FFT
//! magnitudes are symmetric (|X_k| = |X_{N-k}|), and each symmetric pair's weights sum
//! to (k+1) + (N-k+1) = N+2. Bin N/2 (even N) has weight (N+2)/2 on its own. So the
//! prevailing frequency of any real window with S = Σ|X_k| > 0 is exactly
//! `(N+2)/2 - (N/2)·|X_0|/S`: it only measures how much of the spectral magnitude sits
//! in the DC bin, not where the energy sits among the other bins. We reproduce the
//! definition as written (to match the thesis's k-means); the tests pin this identity.

use std::fmt;
use std::sync::Arc;

use rustfft::num_complex::Complex;
use rustfft::{Fft, FftPlanner};

use crate::window::MAX_WINDOW_LEN;
use crate::AlgoError;

/// The features of one window, as the thesis's k-means uses them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandFeatures {
    /// Σ x² over the window (in squared input units, e.g. z-units²).
    pub energy: f32,
    /// max x over the window (signed: the largest value, not the largest magnitude).
    pub amplitude: f32,
    /// Σ |X_k|·(k+1) / Σ |X_k| over all N FFT bins k = 0..N-1: a unitless, 1-based bin
    /// index in 1..=N, not Hz (multiply `(value - 1)` by `fs / N` for Hz). 0 for an
    /// all-zero window, whose spectrum has no magnitude to weight.
    pub prevailing_frequency: f32,
}

/// Computes [`HandFeatures`] for windows of one fixed length.
///
/// Expected cost per window: one complex FFT of N points, O(N log N) (for N = 200,
/// mixed radix 2³·5², a few microseconds on a desktop core), plus three O(N) passes. No
/// allocation. Speed is measured by benchmarks, not by the unit tests.
#[derive(Clone)]
pub struct FeatureExtractor {
    len: usize,
    fft: Arc<dyn Fft<f32>>,
    /// The window copied into complex form; the FFT runs in place on it.
    buffer: Vec<Complex<f32>>,
    /// Scratch the in-place FFT needs, sized by the plan.
    scratch: Vec<Complex<f32>>,
}

impl fmt::Debug for FeatureExtractor {
    // `dyn Fft` has no Debug; the length says everything about the plan.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("FeatureExtractor")
            .field("window_len", &self.len)
            .finish_non_exhaustive()
    }
}

impl FeatureExtractor {
    /// `1 <= window_len <= 4096` (the [`crate::window::Windower`] limit).
    pub fn new(window_len: usize) -> Result<Self, AlgoError> {
        if !(1..=MAX_WINDOW_LEN).contains(&window_len) {
            return Err(AlgoError::invalid(
                "window_len",
                format!("{window_len} is outside 1..={MAX_WINDOW_LEN}"),
            ));
        }
        let fft = FftPlanner::<f32>::new().plan_fft_forward(window_len);
        let scratch_len = fft.get_inplace_scratch_len();
        Ok(Self {
            len: window_len,
            fft,
            buffer: vec![Complex::new(0.0, 0.0); window_len],
            scratch: vec![Complex::new(0.0, 0.0); scratch_len],
        })
    }

    /// Window length this extractor was planned for.
    pub fn window_len(&self) -> usize {
        self.len
    }

    /// Features of `window`, which must have exactly [`Self::window_len`] samples, all
    /// finite (a NaN or infinity would poison every feature and the clustering after it).
    pub fn extract(&mut self, window: &[f32]) -> Result<HandFeatures, AlgoError> {
        if window.len() != self.len {
            return Err(AlgoError::invalid(
                "window",
                format!("length {} != window_len {}", window.len(), self.len),
            ));
        }
        // Energy and the magnitude sums accumulate in f64 so that long windows of
        // large values do not lose the small terms.
        let mut energy = 0.0f64;
        let mut amplitude = f32::NEG_INFINITY;
        for (slot, &x) in self.buffer.iter_mut().zip(window) {
            if !x.is_finite() {
                return Err(AlgoError::invalid(
                    "window",
                    format!("non-finite sample {x}"),
                ));
            }
            energy += f64::from(x) * f64::from(x);
            amplitude = amplitude.max(x);
            *slot = Complex::new(x, 0.0);
        }
        self.fft
            .process_with_scratch(&mut self.buffer, &mut self.scratch);
        let mut weighted = 0.0f64;
        let mut total = 0.0f64;
        for (k, c) in self.buffer.iter().enumerate() {
            let mag = f64::from(c.norm());
            weighted += mag * (k as f64 + 1.0);
            total += mag;
        }
        let prevailing_frequency = if total > 0.0 {
            (weighted / total) as f32
        } else {
            0.0
        };
        Ok(HandFeatures {
            energy: energy as f32,
            amplitude,
            prevailing_frequency,
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn close(a: f32, b: f32, tol: f32) -> bool {
        (a - b).abs() <= tol * b.abs().max(1.0)
    }

    #[test]
    fn rejects_bad_lengths() {
        assert!(FeatureExtractor::new(0).is_err());
        assert!(FeatureExtractor::new(MAX_WINDOW_LEN + 1).is_err());
        let mut fx = FeatureExtractor::new(8).unwrap();
        assert_eq!(fx.window_len(), 8);
        assert!(fx.extract(&[0.0; 7]).is_err());
        assert!(fx.extract(&[0.0; 9]).is_err());
        assert!(fx.extract(&[]).is_err());
    }

    #[test]
    fn rejects_non_finite_samples() {
        let mut fx = FeatureExtractor::new(4).unwrap();
        assert!(fx.extract(&[0.0, f32::NAN, 1.0, 2.0]).is_err());
        assert!(fx.extract(&[0.0, 1.0, f32::INFINITY, 2.0]).is_err());
        // The extractor still works after a rejected window.
        assert!(fx.extract(&[0.0, 1.0, 2.0, 3.0]).is_ok());
    }

    #[test]
    fn energy_and_amplitude_of_known_vectors() {
        let mut fx = FeatureExtractor::new(4).unwrap();
        let f = fx.extract(&[1.0, -2.0, 3.0, 0.5]).unwrap();
        // 1 + 4 + 9 + 0.25
        assert_eq!(f.energy, 14.25);
        assert_eq!(f.amplitude, 3.0);

        // Amplitude is the signed maximum, not the largest magnitude.
        let f = fx.extract(&[-5.0, -1.0, -3.0, -2.0]).unwrap();
        assert_eq!(f.amplitude, -1.0);
        assert_eq!(f.energy, 25.0 + 1.0 + 9.0 + 4.0);
    }

    #[test]
    fn all_zero_window_gives_zero_without_nan() {
        let mut fx = FeatureExtractor::new(200).unwrap();
        let f = fx.extract(&[0.0; 200]).unwrap();
        assert_eq!(
            f,
            HandFeatures {
                energy: 0.0,
                amplitude: 0.0,
                prevailing_frequency: 0.0
            }
        );
    }

    #[test]
    fn constant_window_has_only_bin_zero() {
        // X_0 = N·c, every other bin 0, so the weighted mean is weight(0) = 1.
        let mut fx = FeatureExtractor::new(200).unwrap();
        let f = fx.extract(&[0.7; 200]).unwrap();
        assert!(close(f.prevailing_frequency, 1.0, 1e-5), "{f:?}");
        // Negative constants too: magnitudes, not signed values, are weighted.
        let f = fx.extract(&[-2.0; 200]).unwrap();
        assert!(close(f.prevailing_frequency, 1.0, 1e-5), "{f:?}");
    }

    #[test]
    fn pure_cosine_counts_both_symmetric_bins() {
        // x_n = cos(2π m n / N) has |X_m| = |X_{N-m}| = N/2 and nothing elsewhere, so
        //   Σ|X_k|(k+1) / Σ|X_k| = (N/2·(m+1) + N/2·(N-m+1)) / N = (N+2)/2,
        // whatever m is (0 < m < N/2). For N = 200: 101.
        let n = 200usize;
        let mut fx = FeatureExtractor::new(n).unwrap();
        for m in [1usize, 7, 40, 99] {
            let w: Vec<f32> = (0..n)
                .map(|i| (2.0 * PI * (m * i) as f64 / n as f64).cos() as f32)
                .collect();
            let f = fx.extract(&w).unwrap();
            assert!(close(f.prevailing_frequency, 101.0, 1e-4), "m={m}: {f:?}");
            // Energy of a unit cosine over whole periods is N/2.
            assert!(close(f.energy, 100.0, 1e-4), "m={m}: {f:?}");
            assert!(close(f.amplitude, 1.0, 1e-6));
        }
        // The Nyquist bin N/2 is its own mirror: weight N/2 + 1 = 101 as well.
        let w: Vec<f32> = (0..n)
            .map(|i| if i % 2 == 0 { 1.0 } else { -1.0 })
            .collect();
        let f = fx.extract(&w).unwrap();
        assert!(close(f.prevailing_frequency, 101.0, 1e-4), "{f:?}");
    }

    #[test]
    fn cosine_on_odd_length_uses_the_same_identity() {
        // N = 9, m = 2: (9/2·3 + 9/2·8) / 9 = 5.5 = (N+2)/2.
        let n = 9usize;
        let mut fx = FeatureExtractor::new(n).unwrap();
        let w: Vec<f32> = (0..n)
            .map(|i| (2.0 * PI * (2 * i) as f64 / n as f64).cos() as f32)
            .collect();
        let f = fx.extract(&w).unwrap();
        assert!(close(f.prevailing_frequency, 5.5, 1e-4), "{f:?}");
    }

    #[test]
    fn real_windows_follow_the_dc_fraction_identity() {
        // See the module comment: value = (N+2)/2 - (N/2)·|X_0|/S for real input.
        let n = 200usize;
        let mut fx = FeatureExtractor::new(n).unwrap();
        let w: Vec<f32> = (0..n)
            .map(|i| {
                let t = i as f64;
                (0.3 + (t * 0.37).sin() * 1.5 + (t * 1.9).cos() * 0.4 + (t * t * 0.01).sin()) as f32
            })
            .collect();
        let f = fx.extract(&w).unwrap();
        // Brute-force DFT in f64 to get |X_0| and S independently of rustfft.
        let mut s = 0.0f64;
        let mut x0 = 0.0f64;
        for k in 0..n {
            let (mut re, mut im) = (0.0f64, 0.0f64);
            for (i, &x) in w.iter().enumerate() {
                let a = -2.0 * PI * (k * i) as f64 / n as f64;
                re += f64::from(x) * a.cos();
                im += f64::from(x) * a.sin();
            }
            let mag = re.hypot(im);
            if k == 0 {
                x0 = mag;
            }
            s += mag;
        }
        let expected = (n as f64 + 2.0) / 2.0 - (n as f64 / 2.0) * x0 / s;
        assert!(
            close(f.prevailing_frequency, expected as f32, 1e-4),
            "{f:?} vs {expected}"
        );
    }

    #[test]
    fn extracting_twice_gives_identical_results() {
        let mut fx = FeatureExtractor::new(200).unwrap();
        let a: Vec<f32> = (0..200).map(|i| ((i as f32) * 0.11).sin() * 3.0).collect();
        let b: Vec<f32> = (0..200).map(|i| (i as f32 * 0.05) - 4.0).collect();
        let first = fx.extract(&a).unwrap();
        // A different window in between must not leak into the next result.
        let _ = fx.extract(&b).unwrap();
        let second = fx.extract(&a).unwrap();
        assert_eq!(first, second);
        // A fresh extractor agrees bit for bit.
        let fresh = FeatureExtractor::new(200).unwrap().extract(&a).unwrap();
        assert_eq!(first, fresh);
    }
}
