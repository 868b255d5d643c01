//! The window stage's algorithm ([`FrontEnd`], in `hybrot-algo`, which the live
//! `hybrot-window` stage runs too), so that a model is trained on (and a recording
//! re-sorted through) exactly the windows the live classify stage receives. Also the
//! two ways of labelling windows for supervised training: from the threshold
//! classifier (the thesis) or from a synthetic card's ground-truth spikes.

pub use hybrot_algo::frontend::{FrontEnd, FrontEndSettings, Replayed, WindowSet};
use hybrot_algo::threshold::{ThresholdClassifier, ThresholdParams};
use hybrot_algo::Label;

use crate::SortError;

/// A window whose maximum is below this (z units) is labelled noise (the thesis's rule).
pub const NOISE_MAX_Z: f32 = 0.5;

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
