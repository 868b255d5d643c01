//! The threshold classifier's thresholds calibrated per preparation.
//!
//! A fixed `threshold_lp` of 5 z is a parameter of one preparation, not of the method:
//! on the real recording LP's small units peak near 4 z, on the virtual preparation PY
//! passes 5 z. [`ThresholdCalibrator`] is fed the first `span_samples` normalised
//! samples (the calibration span, after the window stage's normaliser is calibrated)
//! and sets each threshold that is [`Level::Auto`]:
//!
//! - `threshold_lp`, from the extracellular: a robust noise level σ = median(|z|) /
//!   0.6745 (median absolute deviation of the z-scored, mean-free signal), spike peaks
//!   = the maximum of each excursion above 4σ (an excursion ends 1 ms after its last
//!   sample above 4σ), and Otsu's split of the log peak amplitudes, applied again to
//!   the upper class while both sides keep at least [`MIN_CLASS_PEAKS`] peaks (the
//!   largest unit class against the rest, at each level). A split counts only if the
//!   log-amplitude histogram ([`LOG_BIN`] bins, 3-bin moving average) has a valley
//!   between the two classes' modes no higher than [`MAX_VALLEY`] of the lower mode;
//!   of those, the deepest valley wins. The threshold is the geometric mean of the
//!   two peak amplitudes either side of the split. (Otsu's effectiveness alone does
//!   not do here: the rest is several units and noise, broad in log amplitude, which
//!   keeps η low for a clear largest class, while nested splits of one unimodal
//!   class reach η 0.8 by chance.)
//! - `threshold_pd`, from the intracellular PD: Otsu's split of the sample values
//!   (burst, i.e. plateau and spikes, against the trough), if its separation is at
//!   least [`MIN_SEPARATION`] and each side holds at least [`MIN_CLASS_FRACTION`] of
//!   the samples. The threshold is the midpoint of the two values either side.
//!
//! The separation is Otsu's effectiveness η = between-class variance / total
//! variance (0..1): 2/π ≈ 0.64 for one Gaussian, 0.75 for a uniform distribution,
//! towards 1 for two narrow, distant classes. A distribution that cannot be split
//! (too few peaks, or no split reaching [`MIN_SEPARATION`]) keeps the thesis default
//! for that threshold ([`ThresholdParams::default`]) and says why
//! ([`LevelReport::Fallback`]).
//!
//! [`CalibratedThreshold`] wraps the calibrator and the classifier: it labels every
//! sample of the calibration span [`Label::Noise`] and classifies from the next
//! sample on. The live classify stage and the offline re-sort both run it.
//!
//! Nothing here allocates after construction: the span's samples, a scratch copy and
//! the peak list live in buffers sized by the constructor.

use crate::threshold::{ThresholdClassifier, ThresholdParams};
use crate::{AlgoError, Label};

/// Peaks are excursions above this many robust noise σ.
pub const PEAK_SIGMAS: f32 = 4.0;
/// An excursion ends this long (seconds) after its last sample above the peak level.
pub const DEAD_TIME_S: f64 = 1e-3;
/// Otsu's effectiveness the intracellular split must reach to count as two classes.
pub const MIN_SEPARATION: f64 = 0.8;
/// Peaks each side of an extracellular split must hold at least.
pub const MIN_CLASS_PEAKS: usize = 8;
/// Bin width of the log-amplitude histogram (natural log: 10 % amplitude steps).
pub const LOG_BIN: f32 = 0.1;
/// The most the smoothed histogram may hold at the valley of an extracellular split,
/// as a share of the lower of its two modes.
pub const MAX_VALLEY: f64 = 0.5;
/// Histogram bins at most (log-amplitude range 25.6, far beyond any recording).
const MAX_BINS: usize = 256;
/// Share of the span's samples each side of the intracellular split must hold.
pub const MIN_CLASS_FRACTION: f64 = 0.02;
/// Median absolute deviation of a Gaussian, in σ.
const MAD_PER_SIGMA: f32 = 0.6745;

/// One threshold: set by hand, or calibrated from the span.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Level {
    Auto,
    Fixed(f32),
}

/// What [`ThresholdCalibrator`] needs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibrationSettings {
    pub threshold_lp: Level,
    pub threshold_pd: Level,
    /// The classifier's LP resistance (samples), passed through.
    pub lp_resistance: u32,
    /// Samples in the calibration span (unused when both levels are fixed).
    pub span_samples: usize,
    /// For the peak detector's dead time.
    pub sample_rate_hz: f64,
}

impl CalibrationSettings {
    /// The ranges of every field, the one place they are written (the
    /// configuration's `[classify.threshold]` is checked here too). The span
    /// is checked only when a level is calibrated.
    pub fn validate(&self) -> Result<(), AlgoError> {
        if let Level::Fixed(x) = self.threshold_lp {
            if !(x.is_finite() && x > 0.0) {
                return Err(AlgoError::invalid(
                    "threshold_lp",
                    format!("{x}: expected a level > 0 (z) or auto"),
                ));
            }
        }
        if let Level::Fixed(x) = self.threshold_pd {
            if !x.is_finite() {
                return Err(AlgoError::invalid(
                    "threshold_pd",
                    format!("{x}: expected a finite level (z) or auto"),
                ));
            }
        }
        if self.lp_resistance == 0 {
            return Err(AlgoError::invalid(
                "lp_resistance",
                "0: expected at least 1 sample",
            ));
        }
        let calibrated = self.threshold_lp == Level::Auto || self.threshold_pd == Level::Auto;
        if calibrated && self.span_samples < 2 {
            return Err(AlgoError::invalid(
                "span_samples",
                format!("must be at least 2, found {}", self.span_samples),
            ));
        }
        if !(self.sample_rate_hz.is_finite() && self.sample_rate_hz > 0.0) {
            return Err(AlgoError::invalid(
                "sample_rate_hz",
                format!("must be finite and > 0, found {}", self.sample_rate_hz),
            ));
        }
        Ok(())
    }
}

/// A split that was accepted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Split {
    /// The threshold set (z).
    pub threshold: f32,
    /// Values split (spike peaks for LP, samples for PD) and how many lie above.
    pub values: usize,
    pub above: usize,
    /// Otsu's effectiveness η of the split (0..1).
    pub separation: f64,
    /// Extracellular only (NaN for PD): the smoothed log-amplitude histogram at the
    /// valley between the two classes' modes, as a share of the lower mode (0..1,
    /// 0 = an empty gap).
    pub valley: f64,
    /// Mean of each side (z; for LP the geometric mean of the peak amplitudes).
    pub lower_mean: f32,
    pub upper_mean: f32,
}

/// Why a distribution was not split.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum NotSeparable {
    #[error(
        "{found} spike peaks above {level:.2} z ({PEAK_SIGMAS} robust σ), at least {needed} needed"
    )]
    TooFewPeaks {
        found: usize,
        needed: usize,
        level: f32,
    },
    #[error("{found} finite samples in the calibration span, at least {needed} needed")]
    TooFewSamples { found: usize, needed: usize },
    #[error(
        "no clear split of {values} values: best separation {best:.3}, at least {MIN_SEPARATION} needed"
    )]
    NoSplit { values: usize, best: f64 },
    #[error(
        "no clear split of {values} spike peaks: shallowest valley {best:.3} of the lower mode, at most {MAX_VALLEY} needed"
    )]
    NoValley { values: usize, best: f64 },
}

/// How one threshold was set.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LevelReport {
    HandSet,
    Calibrated(Split),
    /// The thesis default, for this reason.
    Fallback(NotSeparable),
}

/// The calibrated parameters and how each threshold came about.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calibration {
    pub params: ThresholdParams,
    pub lp: LevelReport,
    pub pd: LevelReport,
    /// Samples the calibration used (0 when both levels are hand-set).
    pub span_samples: usize,
    /// The extracellular's robust noise σ (z); NaN when `threshold_lp` is hand-set.
    pub lp_noise_sigma: f32,
}

/// Collects the calibration span and computes [`Calibration`] once it is full.
#[derive(Debug, Clone)]
pub struct ThresholdCalibrator {
    settings: CalibrationSettings,
    extracellular: Vec<f32>,
    intracellular: Vec<f32>,
    scratch: Vec<f32>,
    peaks: Vec<f32>,
    hist: Vec<f32>,
    dead_samples: usize,
    result: Option<Calibration>,
}

impl ThresholdCalibrator {
    /// Sizes every buffer; hand-set levels are checked here, and with both hand-set
    /// the calibrator is done at once (no span).
    pub fn new(settings: CalibrationSettings) -> Result<Self, AlgoError> {
        settings.validate()?;
        let fixed = |l: Level| match l {
            Level::Fixed(x) => Some(x),
            Level::Auto => None,
        };
        let defaults = ThresholdParams::default();
        let hand = ThresholdParams {
            threshold_lp: fixed(settings.threshold_lp).unwrap_or(defaults.threshold_lp),
            lp_resistance: settings.lp_resistance,
            threshold_pd: fixed(settings.threshold_pd).unwrap_or(defaults.threshold_pd),
        };
        hand.validate()?;
        let all_fixed =
            settings.threshold_lp != Level::Auto && settings.threshold_pd != Level::Auto;
        if all_fixed {
            return Ok(Self {
                settings,
                extracellular: Vec::new(),
                intracellular: Vec::new(),
                scratch: Vec::new(),
                peaks: Vec::new(),
                hist: Vec::new(),
                dead_samples: 1,
                result: Some(Calibration {
                    params: hand,
                    lp: LevelReport::HandSet,
                    pd: LevelReport::HandSet,
                    span_samples: 0,
                    lp_noise_sigma: f32::NAN,
                }),
            });
        }
        let n = settings.span_samples;
        Ok(Self {
            settings,
            extracellular: Vec::with_capacity(n),
            intracellular: Vec::with_capacity(n),
            scratch: Vec::with_capacity(n),
            peaks: Vec::with_capacity(n),
            hist: vec![0.0; 2 * MAX_BINS],
            dead_samples: ((settings.sample_rate_hz * DEAD_TIME_S).round() as usize).max(1),
            result: None,
        })
    }

    /// The calibration, once done.
    pub fn calibration(&self) -> Option<&Calibration> {
        self.result.as_ref()
    }

    /// One normalised sample of each electrode. Returns the calibration at the sample
    /// that completes the span (once); later samples are ignored.
    pub fn push(&mut self, extracellular: f32, intracellular: f32) -> Option<Calibration> {
        if self.result.is_some() {
            return None;
        }
        self.extracellular.push(extracellular);
        self.intracellular.push(intracellular);
        if self.extracellular.len() < self.settings.span_samples {
            return None;
        }
        let c = self.compute();
        self.result = Some(c);
        Some(c)
    }

    fn compute(&mut self) -> Calibration {
        let d = ThresholdParams::default();
        let mut sigma = f32::NAN;
        let (threshold_lp, lp) = match self.settings.threshold_lp {
            Level::Fixed(x) => (x, LevelReport::HandSet),
            Level::Auto => {
                let (s, r) = lp_split(
                    &self.extracellular,
                    &mut self.scratch,
                    &mut self.peaks,
                    &mut self.hist,
                    self.dead_samples,
                );
                sigma = s;
                match r {
                    Ok(split) => (split.threshold, LevelReport::Calibrated(split)),
                    Err(why) => (d.threshold_lp, LevelReport::Fallback(why)),
                }
            }
        };
        let (threshold_pd, pd) = match self.settings.threshold_pd {
            Level::Fixed(x) => (x, LevelReport::HandSet),
            Level::Auto => match pd_split(&self.intracellular, &mut self.scratch) {
                Ok(split) => (split.threshold, LevelReport::Calibrated(split)),
                Err(why) => (d.threshold_pd, LevelReport::Fallback(why)),
            },
        };
        Calibration {
            params: ThresholdParams {
                threshold_lp,
                lp_resistance: self.settings.lp_resistance,
                threshold_pd,
            },
            lp,
            pd,
            span_samples: self.settings.span_samples,
            lp_noise_sigma: sigma,
        }
    }
}

/// Robust noise σ of `x` (median |x| / 0.6745), using `scratch`.
pub fn robust_sigma(x: &[f32], scratch: &mut Vec<f32>) -> Option<f32> {
    scratch.clear();
    scratch.extend(x.iter().filter(|v| v.is_finite()).map(|v| v.abs()));
    if scratch.is_empty() {
        return None;
    }
    let mid = scratch.len() / 2;
    let (_, m, _) = scratch.select_nth_unstable_by(mid, f32::total_cmp);
    Some(*m / MAD_PER_SIGMA)
}

/// The maximum of each excursion of `x` above `level`; an excursion ends once
/// `dead` samples have passed since its last sample above `level`.
pub fn spike_peaks(x: &[f32], level: f32, dead: usize, peaks: &mut Vec<f32>) {
    peaks.clear();
    let mut current: Option<(f32, usize)> = None;
    for (i, &v) in x.iter().enumerate() {
        if v > level {
            current = Some(match current {
                Some((m, _)) => (m.max(v), i),
                None => (v, i),
            });
        } else if let Some((m, last)) = current {
            if i - last >= dead {
                peaks.push(m);
                current = None;
            }
        }
    }
    if let Some((m, _)) = current {
        peaks.push(m);
    }
}

/// Otsu's split of sorted `v`: (k, η) where classes are `v[..k]` and `v[k..]`, each
/// at least `min_class` long; `None` when no such split exists or `v` is constant.
pub fn otsu_sorted(v: &[f32], min_class: usize) -> Option<(usize, f64)> {
    let n = v.len();
    let min_class = min_class.max(1);
    if n < 2 * min_class {
        return None;
    }
    let total: f64 = v.iter().map(|&x| f64::from(x)).sum();
    let mean = total / n as f64;
    let var_t: f64 = v
        .iter()
        .map(|&x| (f64::from(x) - mean).powi(2))
        .sum::<f64>()
        / n as f64;
    if var_t <= 0.0 || !var_t.is_finite() {
        return None;
    }
    let mut best: Option<(usize, f64)> = None;
    let mut sum0 = 0.0;
    for k in 1..n {
        sum0 += f64::from(v[k - 1]);
        if k < min_class || n - k < min_class || v[k] == v[k - 1] {
            continue;
        }
        let w0 = k as f64 / n as f64;
        let m0 = sum0 / k as f64;
        let m1 = (total - sum0) / (n - k) as f64;
        let var_b = w0 * (1.0 - w0) * (m0 - m1).powi(2);
        if best.is_none_or(|(_, b)| var_b > b) {
            best = Some((k, var_b));
        }
    }
    best.map(|(k, b)| (k, (b / var_t).min(1.0)))
}

fn mean(v: &[f32]) -> f32 {
    (v.iter().map(|&x| f64::from(x)).sum::<f64>() / v.len().max(1) as f64) as f32
}

/// The valley between the modes either side of `t` (log amplitude) in the smoothed
/// histogram of sorted `v`, as a share of the lower mode; `hist` holds at least
/// 2 × [`MAX_BINS`] values.
fn valley_depth(v: &[f32], t: f32, hist: &mut [f32]) -> f64 {
    let (lo, hi) = (v[0], v[v.len() - 1]);
    let bins = (((hi - lo) / LOG_BIN) as usize + 1).min(MAX_BINS);
    let (h, s) = hist.split_at_mut(MAX_BINS);
    let (h, s) = (&mut h[..bins], &mut s[..bins]);
    h.fill(0.0);
    let bin = |x: f32| (((x - lo) / LOG_BIN) as usize).min(bins - 1);
    for &x in v {
        h[bin(x)] += 1.0;
    }
    for b in 0..bins {
        let a = if b > 0 { h[b - 1] } else { 0.0 };
        let c = if b + 1 < bins { h[b + 1] } else { 0.0 };
        s[b] = (a + h[b] + c) / 3.0;
    }
    let bt = bin(t);
    let argmax = |r: std::ops::Range<usize>| {
        r.fold(None, |best: Option<usize>, b| match best {
            Some(m) if s[m] >= s[b] => Some(m),
            _ => Some(b),
        })
    };
    // Modes strictly either side of the threshold's bin where possible.
    let (Some(ml), Some(mh)) = (argmax(0..bt.max(1)), argmax((bt + 1).min(bins - 1)..bins)) else {
        return 1.0;
    };
    if mh <= ml {
        return 1.0;
    }
    let valley = s[ml..=mh].iter().copied().fold(f32::INFINITY, f32::min);
    let lower_mode = s[ml].min(s[mh]);
    if lower_mode <= 0.0 {
        return 1.0;
    }
    f64::from(valley / lower_mode)
}

/// The extracellular threshold: robust σ and the split (see the module docs).
fn lp_split(
    x: &[f32],
    scratch: &mut Vec<f32>,
    peaks: &mut Vec<f32>,
    hist: &mut [f32],
    dead: usize,
) -> (f32, Result<Split, NotSeparable>) {
    let needed = 2 * MIN_CLASS_PEAKS;
    let Some(sigma) = robust_sigma(x, scratch).filter(|s| *s > 0.0) else {
        return (
            f32::NAN,
            Err(NotSeparable::TooFewPeaks {
                found: 0,
                needed,
                level: f32::NAN,
            }),
        );
    };
    let level = PEAK_SIGMAS * sigma;
    spike_peaks(x, level, dead, peaks);
    if peaks.len() < needed {
        return (
            sigma,
            Err(NotSeparable::TooFewPeaks {
                found: peaks.len(),
                needed,
                level,
            }),
        );
    }
    // Log amplitudes (peaks are > level > 0), sorted.
    for p in peaks.iter_mut() {
        *p = p.ln();
    }
    peaks.sort_unstable_by(f32::total_cmp);
    let v = &peaks[..];
    // Nested splits into the upper class; the deepest valley wins.
    let mut start = 0;
    let mut best: Option<(usize, f64, f64)> = None;
    let mut shallowest = 1.0f64;
    while let Some((k, eta)) = otsu_sorted(&v[start..], MIN_CLASS_PEAKS) {
        let k = start + k;
        let t = 0.5 * (v[k - 1] + v[k]);
        let depth = valley_depth(v, t, hist);
        shallowest = shallowest.min(depth);
        if depth <= MAX_VALLEY && best.is_none_or(|(_, _, d)| depth < d) {
            best = Some((k, eta, depth));
        }
        start = k;
    }
    let Some((k, eta, depth)) = best else {
        return (
            sigma,
            Err(NotSeparable::NoValley {
                values: v.len(),
                best: shallowest,
            }),
        );
    };
    let threshold = (0.5 * (v[k - 1] + v[k])).exp();
    (
        sigma,
        Ok(Split {
            threshold,
            values: v.len(),
            above: v.len() - k,
            separation: eta,
            valley: depth,
            lower_mean: mean(&v[..k]).exp(),
            upper_mean: mean(&v[k..]).exp(),
        }),
    )
}

/// The intracellular threshold: Otsu's split of the sample values.
fn pd_split(x: &[f32], scratch: &mut Vec<f32>) -> Result<Split, NotSeparable> {
    scratch.clear();
    scratch.extend(x.iter().copied().filter(|v| v.is_finite()));
    let min_class = ((scratch.len() as f64 * MIN_CLASS_FRACTION).ceil() as usize).max(1);
    if scratch.len() < 2 * min_class.max(MIN_CLASS_PEAKS) {
        return Err(NotSeparable::TooFewSamples {
            found: scratch.len(),
            needed: 2 * min_class.max(MIN_CLASS_PEAKS),
        });
    }
    scratch.sort_unstable_by(f32::total_cmp);
    let v = &scratch[..];
    match otsu_sorted(v, min_class) {
        Some((k, eta)) if eta >= MIN_SEPARATION => Ok(Split {
            threshold: 0.5 * (v[k - 1] + v[k]),
            values: v.len(),
            above: v.len() - k,
            separation: eta,
            valley: f64::NAN,
            lower_mean: mean(&v[..k]),
            upper_mean: mean(&v[k..]),
        }),
        other => Err(NotSeparable::NoSplit {
            values: v.len(),
            best: other.map_or(0.0, |(_, e)| e),
        }),
    }
}

/// The threshold classifier behind its calibration: [`Label::Noise`] for every sample
/// of the calibration span, then the classifier with the calibrated parameters
/// (starting in its unknown state at the first sample after the span).
#[derive(Debug, Clone)]
pub struct CalibratedThreshold {
    calibrator: ThresholdCalibrator,
    classifier: Option<ThresholdClassifier>,
    fresh: Option<Calibration>,
}

impl CalibratedThreshold {
    pub fn new(settings: CalibrationSettings) -> Result<Self, AlgoError> {
        let calibrator = ThresholdCalibrator::new(settings)?;
        let (classifier, fresh) = match calibrator.calibration() {
            Some(c) => (Some(ThresholdClassifier::new(c.params)?), Some(*c)),
            None => (None, None),
        };
        Ok(Self {
            calibrator,
            classifier,
            fresh,
        })
    }

    /// One normalised sample of each electrode; its label.
    pub fn classify(&mut self, extracellular: f32, intracellular: f32) -> Label {
        if let Some(c) = &mut self.classifier {
            return c.classify(extracellular, intracellular);
        }
        if let Some(cal) = self.calibrator.push(extracellular, intracellular) {
            // The calibrated values passed the same checks as hand-set ones: the
            // thresholds are finite (a split lies between two finite values).
            self.classifier = ThresholdClassifier::new(cal.params).ok();
            if self.classifier.is_none() {
                let fallback = ThresholdParams {
                    lp_resistance: cal.params.lp_resistance,
                    ..ThresholdParams::default()
                };
                self.classifier = ThresholdClassifier::new(fallback).ok();
            }
            self.fresh = Some(cal);
        }
        Label::Noise
    }

    /// The calibration, once done.
    pub fn calibration(&self) -> Option<&Calibration> {
        self.calibrator.calibration()
    }

    /// The parameters the classifier runs with, once calibrated (the thesis
    /// defaults where a calibrated value was unusable).
    pub fn params(&self) -> Option<ThresholdParams> {
        self.classifier.as_ref().map(ThresholdClassifier::params)
    }

    /// The calibration the first time it is asked for after it is done (for a log
    /// line), then `None`.
    pub fn take_new_calibration(&mut self) -> Option<Calibration> {
        self.fresh.take()
    }
}

impl std::fmt::Display for LevelReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            LevelReport::HandSet => f.write_str("set by hand"),
            LevelReport::Calibrated(s) => write!(
                f,
                "calibrated: {} of {} values above, separation {:.3}{}, class means {:.2} / {:.2} z",
                s.above,
                s.values,
                s.separation,
                if s.valley.is_finite() {
                    format!(", valley {:.3}", s.valley)
                } else {
                    String::new()
                },
                s.lower_mean,
                s.upper_mean
            ),
            LevelReport::Fallback(why) => write!(f, "thesis default ({why})"),
        }
    }
}

impl std::fmt::Display for Calibration {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "threshold_lp = {:.3} z ({}); threshold_pd = {:.3} z ({}); span {} samples",
            self.params.threshold_lp, self.lp, self.params.threshold_pd, self.pd, self.span_samples
        )?;
        if self.lp_noise_sigma.is_finite() {
            write!(f, ", extracellular noise σ {:.3} z", self.lp_noise_sigma)?;
        }
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    const RATE: f64 = 10_000.0;

    fn settings(lp: Level, pd: Level, span: usize) -> CalibrationSettings {
        CalibrationSettings {
            threshold_lp: lp,
            threshold_pd: pd,
            lp_resistance: 400,
            span_samples: span,
            sample_rate_hz: RATE,
        }
    }

    #[test]
    fn validate_names_the_field_out_of_range() {
        let named = |s: CalibrationSettings| match s.validate() {
            Err(AlgoError::InvalidParameter { name, .. }) => name,
            Ok(()) => "accepted",
        };
        let fixed = |lp, pd| settings(Level::Fixed(lp), Level::Fixed(pd), 0);
        assert_eq!(named(fixed(5.0, 2.0)), "accepted");
        assert_eq!(named(fixed(5.0, -3.0)), "accepted");
        assert_eq!(named(fixed(0.0, 2.0)), "threshold_lp");
        assert_eq!(named(fixed(f32::INFINITY, 2.0)), "threshold_lp");
        assert_eq!(named(fixed(5.0, f32::NAN)), "threshold_pd");
        let no_resistance = CalibrationSettings {
            lp_resistance: 0,
            ..fixed(5.0, 2.0)
        };
        assert_eq!(named(no_resistance), "lp_resistance");
        // The span matters only when a level is calibrated.
        assert_eq!(
            named(settings(Level::Auto, Level::Fixed(2.0), 1)),
            "span_samples"
        );
        assert_eq!(named(settings(Level::Auto, Level::Auto, 2)), "accepted");
        // What validate accepts, the calibrator takes; what it refuses, it refuses.
        for s in [
            fixed(5.0, 2.0),
            fixed(0.0, 2.0),
            settings(Level::Auto, Level::Auto, 1),
        ] {
            assert_eq!(ThresholdCalibrator::new(s).is_ok(), s.validate().is_ok());
        }
    }

    /// Gaussian noise of σ `noise` (z) with spikes of the given classes: (amplitude,
    /// relative jitter, spikes), each a 5-sample triangle, 20 ms apart at least.
    fn spiky(seed: u64, n: usize, noise: f32, classes: &[(f32, f32, usize)]) -> Vec<f32> {
        let mut rng = rand::rngs::SmallRng::seed_from_u64(seed);
        let mut x: Vec<f32> = (0..n)
            .map(|_| {
                // Box-Muller.
                let (u, v): (f32, f32) = (rng.random::<f32>().max(1e-9), rng.random());
                noise * (-2.0 * u.ln()).sqrt() * (std::f32::consts::TAU * v).cos()
            })
            .collect();
        let total: usize = classes.iter().map(|c| c.2).sum();
        let step = n / (total + 1);
        assert!(step >= 200, "too many spikes for {n} samples");
        let mut at = step;
        for &(amp, jitter, count) in classes {
            for _ in 0..count {
                let a = amp * (1.0 + jitter * (2.0 * rng.random::<f32>() - 1.0));
                for (d, w) in [(-2i64, 0.3f32), (-1, 0.7), (0, 1.0), (1, 0.7), (2, 0.3)] {
                    let i = (at as i64 + d) as usize;
                    x[i] = x[i].max(a * w);
                }
                at += step;
            }
        }
        x
    }

    fn calibrate_lp(x: &[f32]) -> Calibration {
        let mut c =
            ThresholdCalibrator::new(settings(Level::Auto, Level::Fixed(2.0), x.len())).unwrap();
        let mut out = None;
        for &v in x {
            if let Some(r) = c.push(v, 0.0) {
                out = Some(r);
            }
        }
        out.expect("the span completes at its last sample")
    }

    #[test]
    fn lp_at_4z_and_py_at_1_5z_split_between_them() {
        // Units interleaved as on the nerve: the split must not depend on order.
        for seed in 0..5 {
            let x = spiky(seed, 100_000, 0.25, &[(1.5, 0.1, 150), (4.0, 0.1, 80)]);
            let c = calibrate_lp(&x);
            let LevelReport::Calibrated(s) = c.lp else {
                panic!("seed {seed}: {}", c.lp);
            };
            let t = c.params.threshold_lp;
            assert!(t > 1.5 * 1.1 && t < 4.0 * 0.9, "seed {seed}: {t} z");
            assert_eq!(s.above, 80, "seed {seed}: {}", c.lp);
            assert!(
                (c.lp_noise_sigma - 0.25).abs() < 0.03,
                "{}",
                c.lp_noise_sigma
            );
            // The intracellular level was set by hand.
            assert_eq!(c.pd, LevelReport::HandSet);
            assert_eq!(c.params.threshold_pd, 2.0);
        }
    }

    #[test]
    fn the_largest_of_three_classes_is_split_off() {
        let x = spiky(
            3,
            150_000,
            0.25,
            &[(1.5, 0.1, 150), (3.0, 0.1, 150), (8.0, 0.1, 60)],
        );
        let c = calibrate_lp(&x);
        let t = c.params.threshold_lp;
        assert!(t > 3.3 && t < 7.2, "{t} z: {}", c.lp);
    }

    #[test]
    fn one_unit_class_is_not_split() {
        for seed in 0..20 {
            let x = spiky(seed, 100_000, 0.25, &[(3.0, 0.15, 200)]);
            let c = calibrate_lp(&x);
            assert!(
                matches!(c.lp, LevelReport::Fallback(NotSeparable::NoValley { .. })),
                "seed {seed}: {}",
                c.lp
            );
            assert_eq!(
                c.params.threshold_lp,
                ThresholdParams::default().threshold_lp
            );
        }
    }

    #[test]
    fn noise_alone_has_too_few_peaks() {
        let x = spiky(1, 50_000, 0.25, &[]);
        let c = calibrate_lp(&x);
        assert!(
            matches!(
                c.lp,
                LevelReport::Fallback(NotSeparable::TooFewPeaks { .. })
            ),
            "{}",
            c.lp
        );
        // A flat signal has no noise level at all.
        let c = calibrate_lp(&[0.0; 1000]);
        assert!(matches!(c.lp, LevelReport::Fallback(_)), "{}", c.lp);
        assert_eq!(c.params.threshold_lp, 5.0);
    }

    #[test]
    fn spike_peaks_are_one_per_excursion() {
        let mut peaks = Vec::new();
        // Two crossings 3 samples apart are one spike with a dead time of 5 ...
        let x = [0.0, 2.0, 0.0, 0.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 4.0];
        spike_peaks(&x, 1.0, 5, &mut peaks);
        assert_eq!(peaks, vec![3.0, 4.0]);
        // ... and two with a dead time of 2.
        spike_peaks(&x, 1.0, 2, &mut peaks);
        assert_eq!(peaks, vec![2.0, 3.0, 4.0]);
        spike_peaks(&[f32::NAN, 0.5], 1.0, 2, &mut peaks);
        assert!(peaks.is_empty());
    }

    #[test]
    fn otsu_splits_two_clusters_at_their_gap() {
        let v = [1.0, 1.1, 1.2, 1.3, 5.0, 5.1, 5.2];
        let (k, eta) = otsu_sorted(&v, 1).unwrap();
        assert_eq!(k, 4);
        assert!(eta > 0.95, "{eta}");
        assert_eq!(otsu_sorted(&[2.0; 10], 1), None);
        assert_eq!(otsu_sorted(&v, 4), None);
    }

    #[test]
    fn pd_square_slow_wave_is_split_and_a_gaussian_is_not() {
        // 20 % of the time at 3 z, else at -0.75 z, with noise.
        let mut rng = rand::rngs::SmallRng::seed_from_u64(5);
        let n = 50_000;
        let wave: Vec<f32> = (0..n)
            .map(|i| {
                let up = (i % 10_000) < 2_000;
                (if up { 3.0 } else { -0.75 }) + 0.2 * (rng.random::<f32>() - 0.5)
            })
            .collect();
        let mut c = ThresholdCalibrator::new(settings(Level::Fixed(5.0), Level::Auto, n)).unwrap();
        let r = wave.iter().find_map(|&v| c.push(0.0, v)).unwrap();
        let LevelReport::Calibrated(s) = r.pd else {
            panic!("{}", r.pd);
        };
        assert!(
            r.params.threshold_pd > -0.6 && r.params.threshold_pd < 2.8,
            "{}",
            r.pd
        );
        assert_eq!(s.above, n / 5);
        let noise: Vec<f32> = (0..n)
            .map(|_| {
                let (u, v): (f32, f32) = (rng.random::<f32>().max(1e-9), rng.random());
                (-2.0 * u.ln()).sqrt() * (std::f32::consts::TAU * v).cos()
            })
            .collect();
        let mut c = ThresholdCalibrator::new(settings(Level::Fixed(5.0), Level::Auto, n)).unwrap();
        let r = noise.iter().find_map(|&v| c.push(0.0, v)).unwrap();
        assert!(
            matches!(r.pd, LevelReport::Fallback(NotSeparable::NoSplit { .. })),
            "{}",
            r.pd
        );
        assert_eq!(r.params.threshold_pd, 2.0);
    }

    #[test]
    fn hand_set_levels_need_no_span_and_classify_at_once() {
        let mut c =
            CalibratedThreshold::new(settings(Level::Fixed(5.0), Level::Fixed(2.0), 0)).unwrap();
        let cal = c.take_new_calibration().unwrap();
        assert_eq!(cal.params, ThresholdParams::default());
        assert_eq!(
            (cal.lp, cal.pd),
            (LevelReport::HandSet, LevelReport::HandSet)
        );
        assert!(c.take_new_calibration().is_none());
        assert_eq!(c.classify(6.0, 0.0), Label::Lp);
        // Invalid hand-set values are refused as ThresholdParams refuses them.
        assert!(
            CalibratedThreshold::new(settings(Level::Fixed(f32::NAN), Level::Fixed(2.0), 0))
                .is_err()
        );
        assert!(CalibratedThreshold::new(settings(Level::Auto, Level::Fixed(2.0), 1)).is_err());
    }

    #[test]
    fn labels_noise_over_the_span_then_classifies() {
        let x = spiky(2, 20_000, 0.25, &[(1.5, 0.1, 40), (4.0, 0.1, 30)]);
        let mut c =
            CalibratedThreshold::new(settings(Level::Auto, Level::Fixed(2.0), x.len())).unwrap();
        assert!(c.calibration().is_none());
        for &v in &x {
            assert_eq!(c.classify(v, 0.0), Label::Noise);
        }
        let cal = c
            .take_new_calibration()
            .expect("calibrated at the span's end");
        assert!(c.take_new_calibration().is_none());
        // A 3 z spike is LP now (the thesis's 5 z would not see it), a 1.5 z one is not.
        let mut d = c.clone();
        assert_eq!(d.classify(1.5, 0.0), Label::Noise);
        assert_eq!(c.classify(3.0, 0.0), Label::Lp, "{cal}");
    }
}
