//! The thesis pipeline (threshold classifier with its defaults + sequence FSM) on a real
//! recording from the thesis lab (GNB-UAM, Sanchez-Martin et al.): 5.1 s of crab
//! pyloric extracellular + PD intracellular at 10 kHz with 5 PD bursts.

use crate::fsm::{FsmParams, SequenceFsm};
use crate::normalise::Normaliser;
use crate::test_data::shared_data;
use crate::threshold::{ThresholdClassifier, ThresholdParams};
use crate::Label;

fn load() -> Vec<[f32; 2]> {
    let path = shared_data("gnb-interplay/example_var_exp1.csv");
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next().map(str::trim),
        Some("Extracellular,Intracellular_PD1")
    );
    let rows: Vec<[f32; 2]> = lines
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let mut it = l.split(',').map(|v| v.trim().parse::<f32>().unwrap());
            [it.next().unwrap(), it.next().unwrap()]
        })
        .collect();
    rows
}

/// The PD bursts as the intracellular shows them: runs of samples above `threshold`
/// (z) joined across gaps shorter than `gap` samples, as (first, last) sample.
fn bursts_above(z: &[f32], threshold: f32, gap: usize) -> Vec<(usize, usize)> {
    let mut out: Vec<(usize, usize)> = Vec::new();
    for (i, &v) in z.iter().enumerate() {
        if v > threshold {
            match out.last_mut() {
                Some(last) if i - last.1 <= gap => last.1 = i,
                _ => out.push((i, i)),
            }
        }
    }
    out
}

/// With the thesis defaults (5 z / 400 samples / 2 z, FSM 1 / 2), z-scored over the
/// whole file, the PD intracellular shows 5 bursts (runs above 2 z joined across gaps
/// under 40 ms), starting at 0.164, 1.009, 2.909, 3.772 and 4.646 s.
///
/// The pipeline used to report 5 PD onsets that were not these 5 bursts: the first
/// was lost because the classifier and the FSM started in PD (so a PD burst at the
/// start was no transition), and the 1.009 s burst was counted twice, because PD's
/// own unit on the nerve passes 5 z 10 ms into that burst (between two intracellular
/// spikes) and the classifier went PD → LP, then 40 ms later through PY straight back
/// to PD, which the FSM took as an LP → PD jump; likewise an extracellular spike
/// above 5 z at 3.058 s, 4 ms after the third burst's last intracellular spike,
/// opened LP 130 ms before the LP burst (3.188 s). Now both start unknown, and
/// PD hands over to LP only once the intracellular has been quiet for the LP
/// resistance (40 ms), so every true burst is found once, in order.
#[test]
#[ignore = "needs ../shared/data (beside the checkout): cargo test -- --include-ignored"]
fn thesis_defaults_on_real_recording() {
    let rows = load();
    assert_eq!(rows.len(), 51_000);
    // The file is shorter than the thesis's 5 s calibration plus data, so the
    // statistics come from a first pass over the whole file.
    let mut norm = Normaliser::new(2, rows.len() as u64).unwrap();
    let mut z = [0.0f32; 2];
    for r in &rows {
        norm.push(r, &mut z);
    }
    assert!(norm.is_calibrated());
    let scale = |r: &[f32; 2]| {
        [
            ((f64::from(r[0]) - norm.mean(0)) / norm.std_dev(0)) as f32,
            ((f64::from(r[1]) - norm.mean(1)) / norm.std_dev(1)) as f32,
        ]
    };
    let params = ThresholdParams::default();
    let mut classifier = ThresholdClassifier::new(params).unwrap();
    let mut fsm = SequenceFsm::new(FsmParams::default());
    let mut onsets = Vec::new();
    let mut max_z = [f32::NEG_INFINITY; 2];
    let mut intracellular = Vec::with_capacity(rows.len());
    for (i, r) in rows.iter().enumerate() {
        let z = scale(r);
        intracellular.push(z[1]);
        max_z = [max_z[0].max(z[0]), max_z[1].max(z[1])];
        let label = classifier.classify(z[0], z[1]);
        if let Some(o) = fsm.push(label, i as u64, i as u64 * 100_000) {
            onsets.push(o);
        }
    }
    let summary: Vec<(Label, f64)> = onsets
        .iter()
        .map(|o| (o.neuron, o.onset_sample as f64 / 1e4))
        .collect();
    println!("max z {max_z:?}; onsets (neuron, s): {summary:?}");
    let gap = params.lp_resistance as usize;
    let pd_bursts = bursts_above(&intracellular, params.threshold_pd, gap);
    let starts: Vec<usize> = pd_bursts.iter().map(|b| b.0).collect();
    assert_eq!(
        starts,
        vec![1640, 10092, 29092, 37716, 46459],
        "{pd_bursts:?}"
    );
    // Every PD burst has exactly one PD onset, at its first sample, and no PD onset
    // is outside a burst.
    let pd: Vec<u64> = onsets
        .iter()
        .filter(|o| o.neuron == Label::Pd)
        .map(|o| o.onset_sample)
        .collect();
    assert_eq!(
        pd,
        starts.iter().map(|&s| s as u64).collect::<Vec<_>>(),
        "PD onsets against the intracellular bursts {pd_bursts:?}"
    );
    // No LP onset inside a PD burst or within the 40 ms after it.
    for o in onsets.iter().filter(|o| o.neuron == Label::Lp) {
        let s = o.onset_sample as usize;
        assert!(
            !pd_bursts.iter().any(|b| s >= b.0 && s <= b.1 + gap),
            "LP onset at {s} inside a PD burst {pd_bursts:?}"
        );
    }
    let lp = onsets.iter().filter(|o| o.neuron == Label::Lp).count();
    assert_eq!(lp, 5, "LP onsets");
    let in_order = onsets
        .windows(2)
        .filter(|w| w[1].neuron == w[0].neuron.next_in_sequence())
        .count();
    let pairs = onsets.len().saturating_sub(1);
    println!("{in_order}/{pairs} consecutive onsets in LP→PY→PD order");
    assert_eq!(onsets.len(), 15);
    assert_eq!(in_order, pairs, "{in_order}/{pairs} in order");
}
