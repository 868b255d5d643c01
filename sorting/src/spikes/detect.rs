//! Spike detection on one electrode: a high-pass filter (the slow wave, drift and
//! most of the mains go), a threshold at a multiple of the noise's median absolute
//! deviation, tracked slowly, and snippets aligned on the largest excursion.
//!
//! One [`ChannelDetector`] per electrode; live and offline run the same code, one
//! sample at a time, with no allocation after construction.

use crate::SortError;

/// How spikes are found and cut; stored in the model so that live detection is
/// the training's.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectSettings {
    pub sample_rate_hz: f64,
    /// Corner of the two cascaded first-order high-pass stages (Hz).
    pub highpass_hz: f64,
    /// Threshold in noise standard deviations (σ = MAD / 0.6745).
    pub threshold_sd: f32,
    /// Snippet samples before the peak.
    pub pre_samples: usize,
    /// Snippet samples after the peak (the spike is classified this long after
    /// its peak).
    pub post_samples: usize,
    /// Samples after a crossing in which the largest excursion is the peak.
    pub search_samples: usize,
    /// No new crossing this long after a peak (refractory, and the spike's own
    /// second phase); for 5 ms after a peak a new crossing must also exceed a
    /// quarter of that peak (the high-pass filter's tail of a large spike).
    pub dead_samples: usize,
    /// Samples per noise estimate (every 4th sample's |x| is kept).
    pub noise_window_samples: usize,
    /// Weight of each new noise estimate (0 < w ≤ 1; small = slow tracking).
    pub noise_tracking: f32,
}

/// Highest detection threshold, in noise σ. An intracellular membrane's spikes
/// stand thousands of σ above its high-passed noise (the virtual preparation's PD:
/// about 27,000 σ, its synaptic potentials up to a few hundred), so the threshold
/// between the two is far above an extracellular electrode's few σ.
pub const MAX_THRESHOLD_SD: f32 = 100_000.0;

impl DetectSettings {
    /// Defaults for a sample rate: 150 Hz high-pass, 3.5 σ, 0.8 ms before and
    /// 1.6 ms after the peak, a 0.8 ms peak search, 2 ms dead time, a noise
    /// estimate per second tracked with weight 0.1 (about 10 s).
    pub fn for_rate(sample_rate_hz: f64) -> Self {
        let ms = |m: f64| ((m * 1e-3 * sample_rate_hz).round() as usize).max(1);
        Self {
            sample_rate_hz,
            highpass_hz: 150.0,
            threshold_sd: 3.5,
            pre_samples: ms(0.8),
            post_samples: ms(1.6),
            search_samples: ms(0.8),
            dead_samples: ms(2.0),
            noise_window_samples: ms(1000.0),
            noise_tracking: 0.1,
        }
    }

    pub fn snippet_len(&self) -> usize {
        self.pre_samples + 1 + self.post_samples
    }

    pub fn validate(&self) -> Result<(), SortError> {
        let bad = |what: String| Err(SortError::data(format!("spike detection: {what}")));
        if !(self.sample_rate_hz.is_finite() && self.sample_rate_hz > 0.0) {
            return bad(format!("sample rate {} Hz", self.sample_rate_hz));
        }
        if !(self.highpass_hz.is_finite()
            && self.highpass_hz > 0.0
            && self.highpass_hz < self.sample_rate_hz / 4.0)
        {
            return bad(format!(
                "high-pass corner {} Hz is not in (0, rate / 4)",
                self.highpass_hz
            ));
        }
        if !(self.threshold_sd.is_finite() && (1.0..=MAX_THRESHOLD_SD).contains(&self.threshold_sd))
        {
            return bad(format!(
                "threshold {} σ is not in [1, {MAX_THRESHOLD_SD}]",
                self.threshold_sd
            ));
        }
        if self.snippet_len() > MAX_SNIPPET || self.post_samples < self.search_samples {
            return bad(format!(
                "snippet {} + 1 + {} samples (at most {MAX_SNIPPET}, post ≥ search {})",
                self.pre_samples, self.post_samples, self.search_samples
            ));
        }
        if self.search_samples == 0 || self.dead_samples < self.search_samples {
            return bad("search must be ≥ 1 sample and dead time ≥ search".into());
        }
        if !(40..=10_000_000).contains(&self.noise_window_samples) {
            return bad(format!(
                "noise window {} samples is not in [40, 1e7]",
                self.noise_window_samples
            ));
        }
        if !(self.noise_tracking > 0.0 && self.noise_tracking <= 1.0) {
            return bad(format!(
                "noise tracking weight {} is not in (0, 1]",
                self.noise_tracking
            ));
        }
        Ok(())
    }
}

/// Longest snippet a detector keeps.
pub const MAX_SNIPPET: usize = 96;
/// Ring length (a power of two > MAX_SNIPPET + search).
const RING: usize = 256;
/// MAD → standard deviation of Gaussian noise.
const MAD_TO_SD: f32 = 1.0 / 0.6745;
/// Every this many samples one |x| goes into the noise estimate.
const NOISE_DECIMATION: usize = 4;

/// Two cascaded first-order high-pass sections, then a 3-sample mean (a mild
/// low-pass: white noise's σ drops by √3 while a spike of a millisecond or more
/// keeps nearly all of its peak).
#[derive(Debug, Clone, Copy)]
struct HighPass {
    a: f32,
    x1: [f32; 2],
    y1: [f32; 2],
    last: [f32; 2],
    primed: bool,
}

impl HighPass {
    fn new(corner_hz: f64, rate_hz: f64) -> Self {
        let rc = 1.0 / (2.0 * std::f64::consts::PI * corner_hz);
        let dt = 1.0 / rate_hz;
        Self {
            a: (rc / (rc + dt)) as f32,
            x1: [0.0; 2],
            y1: [0.0; 2],
            last: [0.0; 2],
            primed: false,
        }
    }

    fn push(&mut self, x: f32) -> f32 {
        if !self.primed {
            // Start at rest on the first value, not with a step from zero.
            self.x1 = [x, 0.0];
            self.primed = true;
            return 0.0;
        }
        let mut v = x;
        for s in 0..2 {
            let y = self.a * (self.y1[s] + v - self.x1[s]);
            self.x1[s] = v;
            self.y1[s] = y;
            v = y;
        }
        let mean = (v + self.last[0] + self.last[1]) / 3.0;
        self.last = [v, self.last[0]];
        mean
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum State {
    /// Waiting for a crossing; the last spike's peak and |peak|.
    Idle { peak: u64, peak_abs: f32 },
    /// A crossing at `since`; the largest |x| so far is at `peak`.
    Pending {
        since: u64,
        peak: u64,
        peak_abs: f32,
    },
    Dead {
        until: u64,
        peak: u64,
        peak_abs: f32,
    },
}

const IDLE: State = State::Idle {
    peak: 0,
    peak_abs: 0.0,
};
/// For this many ms after a spike's peak a new crossing must also exceed
/// [`TAIL_SHARE`] of that peak.
const RECOVERY_MS: u64 = 5;
const TAIL_SHARE: f32 = 0.25;

/// A detected spike: its peak, and its snippet (ready in [`ChannelDetector::snippet`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    /// Sample index of the peak.
    pub peak_sample: u64,
    /// Filtered value at the peak (signed).
    pub peak_value: f32,
}

/// Spike detection on one channel (see the module docs).
#[derive(Debug, Clone)]
pub struct ChannelDetector {
    settings: DetectSettings,
    filter: HighPass,
    ring: [f32; RING],
    /// Samples pushed so far (the ring's write position).
    pushed: u64,
    /// Sample index of the first push.
    first_sample: u64,
    state: State,
    sigma: Option<f32>,
    noise: Vec<f32>,
    scratch: Vec<f32>,
    noise_len: usize,
    estimates: u64,
}

impl ChannelDetector {
    /// `initial_sigma`: the noise σ to detect with before the first estimate
    /// (a model's); `None` waits for the first estimate.
    pub fn new(settings: DetectSettings, initial_sigma: Option<f32>) -> Result<Self, SortError> {
        settings.validate()?;
        let n = (settings.noise_window_samples / NOISE_DECIMATION).max(10);
        Ok(Self {
            settings,
            filter: HighPass::new(settings.highpass_hz, settings.sample_rate_hz),
            ring: [0.0; RING],
            pushed: 0,
            first_sample: 0,
            state: IDLE,
            sigma: initial_sigma.filter(|s| s.is_finite() && *s > 0.0),
            noise: vec![0.0; n],
            scratch: vec![0.0; n],
            noise_len: 0,
            estimates: 0,
        })
    }

    pub fn settings(&self) -> &DetectSettings {
        &self.settings
    }

    /// The current noise σ of the filtered signal, once known.
    pub fn sigma(&self) -> Option<f32> {
        self.sigma
    }

    /// How many noise estimates have been made.
    pub fn noise_estimates(&self) -> u64 {
        self.estimates
    }

    fn update_noise(&mut self, y: f32) {
        if !self.pushed.is_multiple_of(NOISE_DECIMATION as u64) {
            return;
        }
        self.noise[self.noise_len] = y.abs();
        self.noise_len += 1;
        if self.noise_len < self.noise.len() {
            return;
        }
        self.noise_len = 0;
        self.scratch.copy_from_slice(&self.noise);
        let mid = self.scratch.len() / 2;
        let (_, median, _) = self.scratch.select_nth_unstable_by(mid, f32::total_cmp);
        let estimate = *median * MAD_TO_SD;
        if !(estimate.is_finite() && estimate > 0.0) {
            return;
        }
        self.estimates += 1;
        let w = self.settings.noise_tracking;
        self.sigma = Some(match self.sigma {
            // The first estimate replaces the initial value only when there was none.
            Some(s) => (1.0 - w) * s + w * estimate,
            None => estimate,
        });
    }

    /// One raw (normalised) sample at `sample`; a spike whose snippet has just
    /// completed, if any. Samples must come in order; a gap resets detection.
    pub fn push(&mut self, sample: u64, x: f32) -> Option<Detection> {
        let x = if x.is_finite() { x } else { 0.0 };
        if self.pushed == 0 {
            self.first_sample = sample;
        } else if sample != self.first_sample + self.pushed {
            // A gap: the ring no longer holds contiguous samples.
            self.first_sample = sample - self.pushed;
            self.state = IDLE;
        }
        let y = self.filter.push(x);
        self.ring[(self.pushed as usize) % RING] = y;
        self.pushed += 1;
        self.update_noise(y);
        let now = sample;
        let s = &self.settings;
        match self.state {
            State::Dead { until, .. } if now < until => None,
            State::Dead { peak, peak_abs, .. } | State::Idle { peak, peak_abs } => {
                let mut threshold = self.sigma? * s.threshold_sd;
                // The high-pass leaves a large spike a tail of several percent of its
                // peak for a few ms: that tail is not a second spike.
                if now < peak + RECOVERY_MS * s.sample_rate_hz as u64 / 1000 {
                    threshold = threshold.max(TAIL_SHARE * peak_abs);
                }
                self.state = State::Idle { peak, peak_abs };
                // The snippet needs `pre` samples before the peak.
                if y.abs() > threshold && self.pushed > s.pre_samples as u64 + 2 {
                    self.state = State::Pending {
                        since: now,
                        peak: now,
                        peak_abs: y.abs(),
                    };
                }
                None
            }
            State::Pending {
                since,
                peak,
                peak_abs,
            } => {
                let (mut peak, mut peak_abs) = (peak, peak_abs);
                if now < since + s.search_samples as u64 && y.abs() > peak_abs {
                    peak = now;
                    peak_abs = y.abs();
                }
                if now >= peak + s.post_samples as u64 && now >= since + s.search_samples as u64 {
                    self.state = State::Dead {
                        until: peak + s.dead_samples as u64 + 1,
                        peak,
                        peak_abs,
                    };
                    return Some(Detection {
                        peak_sample: peak,
                        peak_value: self.value_at(peak),
                    });
                }
                self.state = State::Pending {
                    since,
                    peak,
                    peak_abs,
                };
                None
            }
        }
    }

    fn value_at(&self, sample: u64) -> f32 {
        let pos = sample - self.first_sample;
        self.ring[(pos as usize) % RING]
    }

    /// Copies the snippet of a detection just returned by [`Self::push`] into
    /// `out` (length [`DetectSettings::snippet_len`]).
    pub fn snippet(&self, d: &Detection, out: &mut [f32]) {
        let start = d.peak_sample - self.settings.pre_samples as u64;
        for (i, o) in out.iter_mut().enumerate() {
            *o = self.value_at(start + i as u64);
        }
    }
}

/// Every spike of a whole channel (training): peaks, signed peak values and the
/// snippets one after another.
#[derive(Debug, Clone, Default)]
pub struct DetectedSpikes {
    pub peaks: Vec<u64>,
    pub peak_values: Vec<f32>,
    /// `snippet_len` values per spike.
    pub snippets: Vec<f32>,
    pub snippet_len: usize,
    /// σ after the last sample.
    pub final_sigma: Option<f32>,
    /// σ of the first estimate (what a model starts from).
    pub first_sigma: Option<f32>,
}

impl DetectedSpikes {
    pub fn len(&self) -> usize {
        self.peaks.len()
    }
    pub fn is_empty(&self) -> bool {
        self.peaks.is_empty()
    }
    pub fn snippet(&self, i: usize) -> &[f32] {
        &self.snippets[i * self.snippet_len..(i + 1) * self.snippet_len]
    }
}

/// Runs a [`ChannelDetector`] over a whole channel, starting from the σ of its
/// first noise window.
pub fn detect_all(
    samples: &[u64],
    values: &[f32],
    settings: DetectSettings,
) -> Result<DetectedSpikes, SortError> {
    // The first noise window's σ to start from, as a model gives the live sorter
    // one: otherwise the first second would go undetected.
    let mut filter = HighPass::new(settings.highpass_hz, settings.sample_rate_hz);
    let mut first: Vec<f32> = values
        .iter()
        .take(settings.noise_window_samples)
        .map(|&x| filter.push(if x.is_finite() { x } else { 0.0 }).abs())
        .collect();
    let initial = if first.len() >= 40 {
        let mid = first.len() / 2;
        let (_, m, _) = first.select_nth_unstable_by(mid, f32::total_cmp);
        Some(*m * MAD_TO_SD)
    } else {
        None
    };
    let mut det = ChannelDetector::new(settings, initial)?;
    let len = settings.snippet_len();
    let mut out = DetectedSpikes {
        snippet_len: len,
        ..DetectedSpikes::default()
    };
    let mut buf = vec![0.0f32; len];
    for (&s, &x) in samples.iter().zip(values) {
        if let Some(d) = det.push(s, x) {
            det.snippet(&d, &mut buf);
            out.peaks.push(d.peak_sample);
            out.peak_values.push(d.peak_value);
            out.snippets.extend_from_slice(&buf);
        }
        if out.first_sigma.is_none() {
            out.first_sigma = det.sigma();
        }
    }
    out.final_sigma = det.sigma();
    Ok(out)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn noise(n: usize, sd: f32, seed: u64) -> Vec<f32> {
        let mut rng = rand::rngs::SmallRng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                // Sum of uniforms: near-Gaussian, enough for a MAD test.
                let u: f32 = (0..12).map(|_| rng.random::<f32>()).sum::<f32>() - 6.0;
                u * sd
            })
            .collect()
    }

    fn add_spike(x: &mut [f32], at: usize, amp: f32) {
        // A biphasic spike about 1 ms long at 10 kHz.
        for k in 0..12 {
            let t = k as f32 - 3.0;
            x[at + k] +=
                amp * (-t * t / 2.0).exp() - 0.5 * amp * (-(t - 4.0) * (t - 4.0) / 4.0).exp();
        }
    }

    #[test]
    fn finds_every_spike_above_the_noise_and_none_in_noise_alone() {
        let rate = 10_000.0;
        let n = 100_000;
        let mut x = noise(n, 0.1, 1);
        let spikes: Vec<usize> = (20_000..n - 100).step_by(997).collect();
        for &s in &spikes {
            add_spike(&mut x, s, 1.5);
        }
        let idx: Vec<u64> = (0..n as u64).collect();
        let d = detect_all(&idx, &x, DetectSettings::for_rate(rate)).unwrap();
        // Every planted spike is found within 1 ms of its peak (sample s + 3).
        for &s in &spikes {
            let want = (s + 3) as u64;
            assert!(
                d.peaks.iter().any(|&p| p.abs_diff(want) <= 10),
                "spike at {s} missed"
            );
        }
        // Noise alone crosses 3.5 σ a few times a second (Gaussian: 2 × 2.3e-4 of
        // the samples, fewer once filtered): at most 6/s over these 10 s.
        assert!(d.len() <= spikes.len() + 60, "{} detections", d.len());
        let pure_x = noise(n, 0.1, 2);
        let pure = detect_all(&idx, &pure_x, DetectSettings::for_rate(rate)).unwrap();
        assert!(pure.len() < 60, "{} detections in noise", pure.len());
        // The tracked σ is the filtered noise's standard deviation (MAD-based).
        let mut f = HighPass::new(150.0, rate);
        let y: Vec<f32> = pure_x.iter().map(|&v| f.push(v)).collect();
        let sd = (y.iter().map(|v| v * v).sum::<f32>() / y.len() as f32).sqrt();
        let s = pure.final_sigma.unwrap();
        assert!((s / sd - 1.0).abs() < 0.1, "σ {s} against {sd}");
    }

    #[test]
    fn the_noise_estimate_follows_a_change_slowly() {
        let rate = 10_000.0;
        let mut x = noise(100_000, 0.1, 3);
        x.extend(noise(300_000, 0.3, 4));
        let idx: Vec<u64> = (0..x.len() as u64).collect();
        let mut det = ChannelDetector::new(DetectSettings::for_rate(rate), None).unwrap();
        let mut at = Vec::new();
        for (&s, &v) in idx.iter().zip(&x) {
            det.push(s, v);
            if s % 10_000 == 9_999 {
                at.push(det.sigma().unwrap());
            }
        }
        let before = at[8];
        let soon = at[12];
        let late = at[38];
        assert!(late > 2.5 * before, "{before} → {late}");
        // Two seconds after the change the estimate has moved less than half-way.
        assert!(
            soon < before + 0.5 * (late - before),
            "{before} {soon} {late}"
        );
    }

    #[test]
    fn snippets_are_aligned_on_the_peak() {
        let rate = 10_000.0;
        let n = 40_000;
        let mut x = noise(n, 0.05, 5);
        for s in (15_000..n - 100).step_by(1000) {
            add_spike(&mut x, s, 2.0);
        }
        let idx: Vec<u64> = (0..n as u64).collect();
        let set = DetectSettings::for_rate(rate);
        let d = detect_all(&idx, &x, set).unwrap();
        assert!(d.len() >= 20);
        for i in 0..d.len() {
            let snip = d.snippet(i);
            let (argmax, _) = snip
                .iter()
                .enumerate()
                .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
                .unwrap();
            assert_eq!(argmax, set.pre_samples);
            assert_eq!(snip[set.pre_samples], d.peak_values[i]);
        }
    }

    #[test]
    fn settings_out_of_range_are_refused() {
        let mut s = DetectSettings::for_rate(10_000.0);
        s.post_samples = 200;
        assert!(ChannelDetector::new(s, None).is_err());
        let mut s = DetectSettings::for_rate(10_000.0);
        s.highpass_hz = 4_000.0;
        assert!(s.validate().is_err());
        let mut s = DetectSettings::for_rate(10_000.0);
        s.threshold_sd = f32::NAN;
        assert!(s.validate().is_err());
    }
}
