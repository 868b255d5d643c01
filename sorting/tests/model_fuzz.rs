//! Model files come from disk: whatever their bytes, loading returns a model or an
//! error, never a panic, and a model that loads can classify any window.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use hybrot_sorting::mapping::map_unsupervised;
use hybrot_sorting::model::ModelFile;
use hybrot_sorting::Sorter;
use proptest::prelude::*;

/// A valid model of each kind, small enough to mutate quickly.
fn valid_models() -> Vec<String> {
    let pipeline = r#""pipeline": {"sample_rate_hz": 10000.0, "window_samples": 4, "hop_samples": 2,
        "centring": "max-at-centre", "normaliser": "z-score, Welford over the calibration samples",
        "calibration_samples": 100, "window_channel": "extracellular"}"#;
    let training = r#""training": {"recording": "r", "labels": "none", "windows": 1,
        "class_windows": [1, 1], "mapping_confidence": 0.5, "mapping_notes": [], "hybrot_version": "t"}"#;
    vec![
        format!(
            r#"{{"format": "hybrot-sorter", "version": 1, {pipeline}, "classes": ["noise", "LP"],
            "sorter": {{"kind": "kmeans", "features": ["ln_energy", "ln_amplitude"],
            "feature_mean": [1.0, 0.0], "feature_scale": [2.0, 1.0],
            "centroids": [[0.0, 0.0], [3.0, 2.0]]}}, {training}}}"#
        ),
        format!(
            r#"{{"format": "hybrot-sorter", "version": 1, {pipeline}, "classes": ["noise", "PD"],
            "sorter": {{"kind": "mlp", "leaky_relu_slope": 0.3,
            "encoder": {{"inputs": 4, "outputs": 2, "weights": [1, 0, 0, 1, 0, 1, 1, 0], "bias": [0, 0]}},
            "hidden": {{"inputs": 2, "outputs": 2, "weights": [1, 0, 0, 1], "bias": [0, 0]}},
            "output": {{"inputs": 2, "outputs": 2, "weights": [1, -1, -1, 1], "bias": [0, 0.1]}}}},
            {training}}}"#
        ),
    ]
}

#[test]
fn the_seed_models_are_valid() {
    for text in valid_models() {
        let m = ModelFile::from_json(&text, "seed").unwrap();
        let mut s = Sorter::from_model(&m).unwrap();
        s.classify(&[0.0, 1.0, 5.0, 0.0]).unwrap();
    }
}

proptest! {
    #[test]
    fn mutated_model_files_never_panic(
        which in 0usize..2,
        edits in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 0..6),
        cut in any::<prop::sample::Index>(),
        window in proptest::collection::vec(-1e6f32..1e6, 4),
    ) {
        let mut bytes = valid_models()[which].clone().into_bytes();
        for (at, byte) in edits {
            let i = at.index(bytes.len());
            bytes[i] = byte;
        }
        if cut.index(4) == 0 {
            let keep = cut.index(bytes.len());
            bytes.truncate(keep);
        }
        let text = String::from_utf8_lossy(&bytes);
        if let Ok(model) = ModelFile::from_json(&text, "fuzz") {
            let mut sorter = Sorter::from_model(&model).unwrap();
            let _ = sorter.classify(&window);
            let _ = sorter.classify(&window[..3]);
        }
    }

    #[test]
    fn unsupervised_mapping_never_panics(
        clusters in proptest::collection::vec(0usize..5, 0..400),
        amplitudes in proptest::collection::vec(-5.0f32..20.0, 0..6),
        step in 1u64..500,
    ) {
        let peaks: Vec<u64> = (0..clusters.len() as u64).map(|i| i * step).collect();
        if let Ok(m) = map_unsupervised(&peaks, &clusters, &amplitudes, 10_000.0) {
            prop_assert_eq!(m.labels.len(), amplitudes.len());
            prop_assert!((0.0..=1.0).contains(&m.confidence));
        }
    }
}
