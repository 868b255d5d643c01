//! End-to-end: synthetic recording → normaliser → threshold classifier → sequence FSM →
//! cycle tracker, checked against the generator's ground truth.

use crate::fsm::{FsmParams, Onset, SequenceFsm};
use crate::intervals::{linear_fit, CycleTracker};
use crate::normalise::Normaliser;
use crate::synthetic::tests::{bursts, generate};
use crate::synthetic::SyntheticParams;
use crate::threshold::{ThresholdClassifier, ThresholdParams};
use crate::Label;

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
