//! The thesis pipeline (threshold classifier with its defaults + sequence FSM) on a real
//! recording from the thesis lab (GNB-UAM, Sanchez-Martin et al.): 5.1 s of crab
//! pyloric extracellular + PD intracellular at 10 kHz with 5 PD bursts.

use crate::fsm::{FsmParams, SequenceFsm};
use crate::normalise::Normaliser;
use crate::test_data::shared_data;
use crate::threshold::{ThresholdClassifier, ThresholdParams};
use crate::Label;

fn load() -> Option<Vec<[f32; 2]>> {
    let rel = "gnb-interplay/example_var_exp1.csv";
    let Some(path) = shared_data(rel) else {
        println!("SKIPPED: ../shared/data/{rel} not found");
        return None;
    };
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
    Some(rows)
}

/// Findings with the thesis defaults (5 z / 400 samples / 2 z, FSM 1 / 2), z-scored
/// over the whole file: the PD intracellular crosses 2 z at 0.164, 1.009, 2.909, 3.772
/// and 4.646 s (the 5 bursts). The first is not an onset (the classifier starts in PD).
/// The FSM accepts 5 PD onsets: the four later bursts plus a spurious second one at
/// 1.060 s, because an extracellular event above 5 z 10 ms into the 1.009 s PD burst
/// puts the classifier into LP, and 40 ms later it passes through PY straight back to
/// PD (the intracellular is still above 2 z); the FSM takes that as an LP → PD jump.
/// 14 of 15 consecutive onsets are in LP → PY → PD order. So the count check passes,
/// but only with one true burst missed (the first) and one counted twice.
#[test]
fn thesis_defaults_on_real_recording() {
    let Some(rows) = load() else { return };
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
    let mut classifier = ThresholdClassifier::new(ThresholdParams::default()).unwrap();
    let mut fsm = SequenceFsm::new(FsmParams::default());
    let mut onsets = Vec::new();
    let mut max_z = [f32::NEG_INFINITY; 2];
    for (i, r) in rows.iter().enumerate() {
        let z = scale(r);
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
    let pd = onsets.iter().filter(|o| o.neuron == Label::Pd).count();
    assert!((4..=6).contains(&pd), "{pd} PD onsets");
    let in_order = onsets
        .windows(2)
        .filter(|w| w[1].neuron == w[0].neuron.next_in_sequence())
        .count();
    let pairs = onsets.len().saturating_sub(1);
    println!("{in_order}/{pairs} consecutive onsets in LP→PY→PD order");
    assert!(
        pairs >= 9 && in_order * 10 >= pairs * 8,
        "{in_order}/{pairs} in order"
    );
}
