//! The offline twin of `hybrot-window`: the same [`Normaliser`] and [`Windower`], fed
//! sample by sample, so that a model is trained on (and a recording replayed through)
//! exactly the windows the live classify stage receives. Also the two ways of labelling
//! windows for supervised training: from the threshold classifier (the thesis) or from
//! a synthetic card's ground-truth spikes.

use hybrot_algo::threshold::{ThresholdClassifier, ThresholdParams};
use hybrot_algo::{Label, Normaliser, Windower};

use crate::SortError;

/// A window whose maximum is below this (z units) is labelled noise (the thesis's rule).
pub const NOISE_MAX_Z: f32 = 0.5;

/// What the window stage does, as numbers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrontEndSettings {
    pub sample_rate_hz: f64,
    pub channels: usize,
    pub calibration_samples: u64,
    pub window_samples: usize,
    pub hop_samples: usize,
    /// Index of the channel that is windowed (the extracellular electrode).
    pub window_channel: usize,
}

/// Windows in arrival order, stored flat.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct WindowSet {
    pub window_len: usize,
    /// `len() × window_len` centred samples.
    pub values: Vec<f32>,
    /// The sample each window's maximum came from (the time its label speaks for).
    pub peak_samples: Vec<u64>,
    /// The newest sample of each window (when the live stage could publish it).
    pub end_samples: Vec<u64>,
}

impl WindowSet {
    pub fn len(&self) -> usize {
        self.peak_samples.len()
    }

    pub fn is_empty(&self) -> bool {
        self.peak_samples.is_empty()
    }

    pub fn window(&self, i: usize) -> &[f32] {
        &self.values[i * self.window_len..(i + 1) * self.window_len]
    }

    /// The window's maximum, which centring put at `len / 2`.
    pub fn peak_value(&self, i: usize) -> f32 {
        self.window(i)[self.window_len / 2]
    }
}

/// Normalised samples and windows of a whole recording.
#[derive(Debug, Clone, Default)]
pub struct Replayed {
    /// Sample index of each normalised sample (calibration samples are not emitted).
    pub samples: Vec<u64>,
    /// `z[channel][i]` for `samples[i]`.
    pub z: Vec<Vec<f32>>,
    pub windows: WindowSet,
}

/// The window stage's algorithm in one struct.
#[derive(Debug, Clone)]
pub struct FrontEnd {
    settings: FrontEndSettings,
    normaliser: Normaliser,
    windower: Windower,
}

impl FrontEnd {
    pub fn new(settings: FrontEndSettings) -> Result<Self, SortError> {
        if settings.window_channel >= settings.channels {
            return Err(SortError::data(format!(
                "window channel {} does not exist ({} channels)",
                settings.window_channel, settings.channels
            )));
        }
        Ok(Self {
            settings,
            normaliser: Normaliser::new(settings.channels, settings.calibration_samples)?,
            windower: Windower::new(settings.window_samples, settings.hop_samples)?,
        })
    }

    pub fn settings(&self) -> &FrontEndSettings {
        &self.settings
    }

    /// Runs a recording through the front end. `channels[c][i]` is the raw value of
    /// channel `c` at `sample_index[i]`; gaps in the indices restart the window, as
    /// they do live.
    pub fn replay(
        mut self,
        sample_index: &[u64],
        channels: &[Vec<f32>],
    ) -> Result<Replayed, SortError> {
        let n_ch = self.settings.channels;
        if channels.len() != n_ch || channels.iter().any(|c| c.len() != sample_index.len()) {
            return Err(SortError::data(format!(
                "replay needs {n_ch} channels of {} samples each",
                sample_index.len()
            )));
        }
        let len = self.settings.window_samples;
        let mut out = Replayed {
            z: vec![Vec::with_capacity(sample_index.len()); n_ch],
            windows: WindowSet {
                window_len: len,
                ..WindowSet::default()
            },
            ..Replayed::default()
        };
        let mut x = vec![0.0f32; n_ch];
        let mut z = vec![0.0f32; n_ch];
        let mut window = vec![0.0f32; len];
        for (i, &index) in sample_index.iter().enumerate() {
            for (xc, column) in x.iter_mut().zip(channels) {
                *xc = column[i];
            }
            if !self.normaliser.push(&x, &mut z) {
                continue;
            }
            out.samples.push(index);
            for (column, &zc) in out.z.iter_mut().zip(&z) {
                column.push(zc);
            }
            if let Some(info) =
                self.windower
                    .push(index, z[self.settings.window_channel], &mut window)
            {
                out.windows.values.extend_from_slice(&window);
                out.windows.peak_samples.push(info.peak_sample);
                out.windows.end_samples.push(index);
            }
        }
        Ok(out)
    }
}

/// The threshold classifier's per-sample labels over normalised samples (two electrodes).
pub fn threshold_sample_labels(
    extracellular: &[f32],
    intracellular: &[f32],
    params: ThresholdParams,
) -> Result<Vec<Label>, SortError> {
    let mut c = ThresholdClassifier::new(params)?;
    Ok(extracellular
        .iter()
        .zip(intracellular)
        .map(|(&e, &i)| c.classify(e, i))
        .collect())
}

/// Window labels from per-sample labels, as the thesis trains its MLP: the label of the
/// window's peak sample, or noise if the window's maximum is below [`NOISE_MAX_Z`].
/// `samples` must be increasing (as [`Replayed::samples`] is).
pub fn window_labels_from_samples(
    windows: &WindowSet,
    samples: &[u64],
    labels: &[Label],
) -> Vec<Label> {
    (0..windows.len())
        .map(|w| {
            if windows.peak_value(w) < NOISE_MAX_Z {
                return Label::Noise;
            }
            match samples.binary_search(&windows.peak_samples[w]) {
                Ok(i) => labels.get(i).copied().unwrap_or(Label::Noise),
                Err(_) => Label::Noise,
            }
        })
        .collect()
}

/// Window labels from ground-truth spike peaks: the neuron whose spike peak lies
/// within `tolerance` samples of the window's maximum (the nearest one), else noise.
/// `spikes` must be sorted by sample.
pub fn window_labels_from_truth(
    windows: &WindowSet,
    spikes: &[(Label, u64)],
    tolerance: u64,
) -> Vec<Label> {
    (0..windows.len())
        .map(|w| {
            let peak = windows.peak_samples[w];
            let i = spikes.partition_point(|&(_, s)| s < peak);
            let mut best: Option<(u64, Label)> = None;
            for &(label, s) in spikes[i.saturating_sub(1)..spikes.len().min(i + 1)].iter() {
                let d = s.abs_diff(peak);
                if d <= tolerance && best.is_none_or(|(bd, _)| d < bd) {
                    best = Some((d, label));
                }
            }
            best.map_or(Label::Noise, |(_, l)| l)
        })
        .collect()
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    fn settings() -> FrontEndSettings {
        FrontEndSettings {
            sample_rate_hz: 10_000.0,
            channels: 2,
            calibration_samples: 100,
            window_samples: 20,
            hop_samples: 10,
            window_channel: 0,
        }
    }

    fn signal(n: usize) -> (Vec<u64>, Vec<Vec<f32>>) {
        let idx: Vec<u64> = (0..n as u64).collect();
        let a: Vec<f32> = (0..n).map(|i| ((i * 7919) % 13) as f32 / 13.0).collect();
        let b: Vec<f32> = (0..n).map(|i| ((i * 104_729) % 11) as f32 / 11.0).collect();
        (idx, vec![a, b])
    }

    #[test]
    #[allow(clippy::needless_range_loop)] // `i` is also the sample index
    fn replay_matches_the_algorithms_used_one_by_one() {
        let (idx, ch) = signal(400);
        let r = FrontEnd::new(settings())
            .unwrap()
            .replay(&idx, &ch)
            .unwrap();
        let mut norm = Normaliser::new(2, 100).unwrap();
        let mut win = Windower::new(20, 10).unwrap();
        let (mut z, mut w) = ([0.0f32; 2], [0.0f32; 20]);
        let mut windows = 0;
        let mut emitted = 0;
        for i in 0..400 {
            if norm.push(&[ch[0][i], ch[1][i]], &mut z) {
                assert_eq!(r.z[0][emitted], z[0]);
                assert_eq!(r.z[1][emitted], z[1]);
                assert_eq!(r.samples[emitted], i as u64);
                emitted += 1;
                if let Some(info) = win.push(i as u64, z[0], &mut w) {
                    assert_eq!(r.windows.window(windows), &w);
                    assert_eq!(r.windows.peak_samples[windows], info.peak_sample);
                    assert_eq!(r.windows.end_samples[windows], i as u64);
                    windows += 1;
                }
            }
        }
        assert_eq!(emitted, 300);
        assert_eq!(r.windows.len(), windows);
        assert_eq!(windows, (300 - 20) / 10 + 1);
    }

    #[test]
    fn replay_rejects_ragged_input_and_bad_channel() {
        let (idx, mut ch) = signal(50);
        ch[1].pop();
        assert!(FrontEnd::new(settings())
            .unwrap()
            .replay(&idx, &ch)
            .is_err());
        let bad = FrontEndSettings {
            window_channel: 2,
            ..settings()
        };
        assert!(FrontEnd::new(bad).is_err());
    }

    fn set_with_peaks(peaks: &[(u64, f32)]) -> WindowSet {
        let mut s = WindowSet {
            window_len: 4,
            ..WindowSet::default()
        };
        for &(p, v) in peaks {
            s.values.extend_from_slice(&[0.0, 0.0, v, 0.0]);
            s.peak_samples.push(p);
            s.end_samples.push(p + 2);
        }
        s
    }

    #[test]
    fn truth_labels_take_the_nearest_spike_within_tolerance() {
        let w = set_with_peaks(&[(100, 3.0), (205, 3.0), (300, 3.0), (409, 3.0)]);
        let spikes = [
            (Label::Lp, 99),
            (Label::Py, 203),
            (Label::Pd, 207),
            (Label::Pd, 350),
            (Label::Py, 402),
        ];
        let labels = window_labels_from_truth(&w, &spikes, 3);
        // 205: PY at 203 (d 2) and PD at 207 (d 2): the first nearest wins.
        assert_eq!(
            labels,
            vec![Label::Lp, Label::Py, Label::Noise, Label::Noise]
        );
        assert_eq!(window_labels_from_truth(&w, &[], 3), vec![Label::Noise; 4]);
    }

    #[test]
    fn sample_labels_follow_the_peak_and_the_noise_rule() {
        let w = set_with_peaks(&[(10, 3.0), (12, 0.4), (99, 3.0)]);
        let samples: Vec<u64> = (10..20).collect();
        let labels = vec![Label::Py; 10];
        // Peak below 0.5 z → noise; peak outside the labelled samples → noise.
        assert_eq!(
            window_labels_from_samples(&w, &samples, &labels),
            vec![Label::Py, Label::Noise, Label::Noise]
        );
    }
}
