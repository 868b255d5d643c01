//! End-to-end: synthetic recording → normaliser → threshold classifier → sequence FSM →
//! cycle tracker, checked against the generator's ground truth.

use crate::synthetic::tests::{bursts, generate};
use crate::synthetic::SyntheticParams;
use hybrot_algo::fsm::{FsmParams, Onset, SequenceFsm};
use hybrot_algo::intervals::{linear_fit, CycleTracker};
use hybrot_algo::normalise::Normaliser;
use hybrot_algo::threshold::{ThresholdClassifier, ThresholdParams};
use hybrot_algo::Label;

const RATE: f64 = 10_000.0;
const NS_PER_SAMPLE: u64 = 100_000;

#[test]
fn synthetic_recording_through_the_threshold_pipeline() {
    let params = SyntheticParams::default();
    let (samples, truth) = generate(params, 300_000, |_| 0.0);
    let mut norm = Normaliser::new(2, 50_000).unwrap();
    let mut classifier = ThresholdClassifier::new(ThresholdParams::default()).unwrap();
    let mut fsm = SequenceFsm::new(FsmParams::default());
    let mut tracker = CycleTracker::new(RATE).unwrap();
    let mut onsets: Vec<Onset> = Vec::new();
    let mut cycles = Vec::new();
    let mut z = [0.0f32; 2];
    for (i, s) in samples.iter().enumerate() {
        if !norm.push(s, &mut z) {
            continue;
        }
        let label = classifier.classify(z[0], z[1]);
        let i = i as u64;
        if let Some(o) = fsm.push(label, i, i * NS_PER_SAMPLE) {
            cycles.extend(tracker.push(o.neuron, o.onset_sample));
            onsets.push(o);
        }
    }
    for w in onsets.windows(2) {
        assert_eq!(
            w[1].neuron,
            w[0].neuron.next_in_sequence(),
            "out of order at {:?}",
            w[1]
        );
    }
    assert!(cycles.len() >= 20, "{} cycles", cycles.len());

    let truth_bursts = bursts(&truth);
    let truth_onsets = |l: Label| -> Vec<u64> {
        truth_bursts
            .iter()
            .filter(|b| b.0 == l)
            .map(|b| b.1)
            .collect()
    };
    for neuron in [Label::Lp, Label::Pd] {
        let t = truth_onsets(neuron);
        // Truth bursts are reported when they end, so leave out the last half second.
        let detected: Vec<u64> = onsets
            .iter()
            .filter(|o| o.neuron == neuron && o.onset_sample < 295_000)
            .map(|o| o.onset_sample)
            .collect();
        for &d in &detected {
            let err = t.iter().map(|&x| x.abs_diff(d)).min().unwrap();
            assert!(
                err <= 50,
                "{neuron:?} onset {d} is {err} samples from the truth"
            );
        }
        // Every truth onset well after calibration is found.
        let expected = t.iter().filter(|&&x| x > 51_000 && x < 295_000).count();
        assert!(
            detected.len() >= expected,
            "{neuron:?}: {} detected, {expected} expected",
            detected.len()
        );
    }
    let period: Vec<f64> = cycles.iter().map(|c| c.period_s).collect();
    let lp_pd: Vec<f64> = cycles.iter().map(|c| c.lp_pd_s).collect();
    let fit = linear_fit(&period, &lp_pd).unwrap();
    println!("{} cycles, LP-PD vs period: {fit:?}", cycles.len());
    assert!((fit.slope - params.lp_pd_slope).abs() < 0.1, "{fit:?}");
    assert!(fit.r_squared > 0.8, "{fit:?}");
}

/// The threshold calibration on the synthetic card: from here because the card
/// is this crate's and the calibration `hybrot-algo`'s.
mod threshold_calibration {
    use super::*;
    use hybrot_algo::jaccard::{jaccard, onsets_to_segments};
    use hybrot_algo::threshold_calibration::{
        robust_sigma, spike_peaks, CalibratedThreshold, Calibration, CalibrationSettings, Level,
        LevelReport, PEAK_SIGMAS,
    };

    fn settings(lp: Level, pd: Level, span: usize) -> CalibrationSettings {
        CalibrationSettings {
            threshold_lp: lp,
            threshold_pd: pd,
            lp_resistance: 400,
            span_samples: span,
            sample_rate_hz: RATE,
        }
    }

    /// The synthetic card (default parameters) z-scored over 5 s, with the
    /// extracellular z divided by `shrink`.
    fn shrunk(n: u64, shrink: f32) -> (Vec<[f32; 2]>, Vec<(Label, u64)>) {
        let (samples, truth) = generate(SyntheticParams::default(), n, |_| 0.0);
        let mut norm = Normaliser::new(2, 50_000).unwrap();
        let mut z = [0.0f32; 2];
        let mut out = vec![[f32::NAN; 2]; samples.len()];
        for (i, s) in samples.iter().enumerate() {
            if norm.push(s, &mut z) {
                out[i] = [z[0] / shrink, z[1]];
            }
        }
        let truth = bursts(&truth).iter().map(|b| (b.0, b.1)).collect();
        (out, truth)
    }

    /// Mean Jaccard after the FSM against the truth, scored from `from` on.
    fn pipeline_jaccard(
        z: &[[f32; 2]],
        truth: &[(Label, u64)],
        lp: Level,
        from: u64,
    ) -> (f64, Option<Calibration>) {
        let mut c = CalibratedThreshold::new(settings(lp, Level::Fixed(2.0), 100_000)).unwrap();
        let mut fsm = SequenceFsm::new(FsmParams::default());
        let mut onsets = Vec::new();
        for (i, s) in z.iter().enumerate() {
            if s[0].is_nan() {
                continue; // the normaliser's calibration
            }
            if let Some(o) = fsm.push(c.classify(s[0], s[1]), i as u64, 0) {
                onsets.push((o.neuron, o.onset_sample));
            }
        }
        let n = z.len() as u64;
        let clip = |v: &[(Label, u64)]| -> Vec<_> {
            onsets_to_segments(v, n)
                .into_iter()
                .filter(|s| s.first_sample >= from)
                .collect()
        };
        let j = jaccard(&clip(&onsets), &clip(truth)).unwrap().mean.unwrap();
        (j, c.calibration().copied())
    }

    #[test]
    fn auto_beats_the_thesis_5z_where_lp_peaks_near_4z() {
        // The synthetic card's LP spikes peak near 15 z; divided by 3.75 (a nerve whose
        // background is 3.75 times larger) they peak near 4 z, like the real
        // recording's smaller LP units, and the thesis's 5 z sees none of them.
        let n = 400_000;
        let (z, truth) = shrunk(n, 3.75);
        let ext: Vec<f32> = z.iter().map(|s| s[0]).filter(|v| !v.is_nan()).collect();
        let (mut sc, mut peaks) = (Vec::new(), Vec::new());
        let sigma = robust_sigma(&ext[..100_000], &mut sc).unwrap();
        spike_peaks(&ext[..100_000], PEAK_SIGMAS * sigma, 10, &mut peaks);
        let top = peaks.iter().copied().fold(0.0f32, f32::max);
        assert!(top > 3.5 && top < 5.0, "LP peaks up to {top} z");
        // Scored after the calibration span (5 s + 10 s), where both classify.
        let from = 150_000;
        let (fixed, _) = pipeline_jaccard(&z, &truth, Level::Fixed(5.0), from);
        let (auto, cal) = pipeline_jaccard(&z, &truth, Level::Auto, from);
        let cal = cal.unwrap();
        println!("{cal}\nmean Jaccard after the FSM: fixed 5 z {fixed:.4}, auto {auto:.4}");
        assert!(matches!(cal.lp, LevelReport::Calibrated(_)), "{}", cal.lp);
        assert!(cal.params.threshold_lp < top, "{cal}");
        assert!(auto > fixed + 0.1, "auto {auto} against fixed {fixed}");
        // Unshrunk, auto scores as 5 z does (both split LP from the rest).
        let (z, truth) = shrunk(n, 1.0);
        let (fixed, _) = pipeline_jaccard(&z, &truth, Level::Fixed(5.0), from);
        let (auto, _) = pipeline_jaccard(&z, &truth, Level::Auto, from);
        assert!(
            (auto - fixed).abs() < 0.01,
            "auto {auto} against fixed {fixed}"
        );
    }
}
