//! Trains every sorter on one synthetic recording and measures it on another (other
//! seed), offline, with the thesis's metric: the numbers behind `docs/accuracy.md`.
//!
//! `cargo run --release -p hybrot-sorting --example synthetic_accuracy [-- SECONDS]`

use std::time::Instant;

use hybrot_algo::fsm::FsmParams;
use hybrot_algo::threshold::ThresholdParams;
use hybrot_algo::Label;
use hybrot_analysis::evaluate::{period_jaccard, switches as label_switches};
use hybrot_config::Settings;
use hybrot_preparation::synthetic::{PyloricGenerator, SyntheticParams, TruthRecord};
use hybrot_sorting::frontend::{
    threshold_sample_labels, window_labels_from_samples, window_labels_from_truth, FrontEnd,
    Replayed,
};
use hybrot_sorting::kmeans::FeatureSet;
use hybrot_sorting::pipeline::pipeline_signature;
use hybrot_sorting::train::{sort_windows, train, SorterKind, TrainOptions, TrainingData};
use hybrot_sorting::Sorter;

struct Synthetic {
    replayed: Replayed,
    spikes: Vec<(Label, u64)>,
    onsets: Vec<(Label, u64)>,
}

fn synthetic(seed: u64, seconds: f64) -> anyhow::Result<Synthetic> {
    let r = PyloricGenerator::new(SyntheticParams {
        seed,
        ..SyntheticParams::default()
    })?
    .record((seconds * 10_000.0) as usize);
    let (mut spikes, mut onsets) = (Vec::new(), Vec::new());
    for t in &r.truth {
        match *t {
            TruthRecord::Spike { neuron, sample } => spikes.push((neuron, sample)),
            TruthRecord::Burst {
                neuron,
                onset_sample,
                ..
            } => onsets.push((neuron, onset_sample)),
        }
    }
    spikes.sort_by_key(|s| s.1);
    onsets.sort_by_key(|s| s.1);
    let idx: Vec<u64> = (0..r.extracellular.len() as u64).collect();
    let replayed = FrontEnd::new(Settings::default().window.front_end)?
        .replay(&idx, &[r.extracellular, r.intracellular])?;
    Ok(Synthetic {
        replayed,
        spikes,
        onsets,
    })
}

/// [LP, PY, PD, mean] Jaccard of `switches` against the true onsets.
fn mean_jaccard(
    switches: impl IntoIterator<Item = (Label, u64), IntoIter: Clone>,
    truth: &[(Label, u64)],
    first: u64,
    last: u64,
) -> anyhow::Result<[f64; 4]> {
    let r = period_jaccard(switches, truth.iter().copied(), first, last)?;
    Ok([r.lp, r.py, r.pd, r.mean].map(|x| x.unwrap_or(f64::NAN)))
}

fn main() -> anyhow::Result<()> {
    let seconds: f64 = std::env::args().nth(1).map_or(Ok(65.0), |s| s.parse())?;
    let train_rec = synthetic(1, seconds)?;
    let test_rec = synthetic(2, seconds)?;
    let w = &train_rec.replayed.windows;
    let truth_labels = window_labels_from_truth(w, &train_rec.spikes, 5);
    let th = threshold_sample_labels(
        &train_rec.replayed.z[0],
        &train_rec.replayed.z[1],
        ThresholdParams::default(),
    )?;
    let threshold_labels = window_labels_from_samples(w, &train_rec.replayed.samples, &th);
    println!(
        "{} training windows, {} test windows",
        w.len(),
        test_rec.replayed.windows.len()
    );
    let tw = &test_rec.replayed.windows;
    let (first, last) = (
        test_rec.replayed.samples[0],
        *test_rec.replayed.samples.last().unwrap_or(&0),
    );
    for (kind, features, source, labels) in [
        (
            SorterKind::Kmeans,
            FeatureSet::Thesis,
            "threshold",
            Some(&threshold_labels),
        ),
        (
            SorterKind::Kmeans,
            FeatureSet::Thesis,
            "truth",
            Some(&truth_labels),
        ),
        (SorterKind::Kmeans, FeatureSet::Thesis, "none", None),
        (
            SorterKind::Kmeans,
            FeatureSet::Log,
            "threshold",
            Some(&threshold_labels),
        ),
        (
            SorterKind::Kmeans,
            FeatureSet::Log,
            "truth",
            Some(&truth_labels),
        ),
        (SorterKind::Kmeans, FeatureSet::Log, "none", None),
        (
            SorterKind::Mlp,
            FeatureSet::Log,
            "threshold",
            Some(&threshold_labels),
        ),
        (
            SorterKind::Mlp,
            FeatureSet::Log,
            "truth",
            Some(&truth_labels),
        ),
        (SorterKind::Mlp, FeatureSet::Log, "none", None),
    ] {
        let t0 = Instant::now();
        let data = TrainingData {
            windows: w,
            signature: pipeline_signature(&Settings::default()),
            labels: labels.map(|l| l.as_slice()),
            label_source: source.into(),
            recording: "synthetic seed 1".into(),
        };
        let (model, report) = train(
            &data,
            &TrainOptions {
                kind,
                features,
                ..TrainOptions::default()
            },
            &mut |_| {},
        )?;
        let train_s = t0.elapsed().as_secs_f64();
        let mut sorter = Sorter::from_model(&model)?;
        let sorted = sort_windows(tw, Sorter::from_model(&model)?, FsmParams::default())?;
        // Inference alone, one timed call per window, beside the cost of the
        // timing itself (two clock reads) measured the same way.
        let (mut took, mut baseline) = (Vec::new(), Vec::new());
        for _ in 0..5 {
            for i in 0..tw.len() {
                let t = Instant::now();
                std::hint::black_box(sorter.classify(std::hint::black_box(tw.window(i)))?);
                took.push(t.elapsed().as_nanos() as f64 / 1e3);
                let t = Instant::now();
                baseline.push(std::hint::black_box(t).elapsed().as_nanos() as f64 / 1e3);
            }
        }
        let pct = |v: &mut Vec<f64>, q: f64| {
            v.sort_by(f64::total_cmp);
            v[((v.len() as f64 - 1.0) * q).round() as usize]
        };
        let timing = format!(
            "inference p50 {:.2} µs p99 {:.2} µs (clock-read baseline p50 {:.2} p99 {:.2})",
            pct(&mut took, 0.5),
            pct(&mut took, 0.99),
            pct(&mut baseline, 0.5),
            pct(&mut baseline, 0.99)
        );
        let switches = label_switches(sorted.labels.iter().copied());
        let before = mean_jaccard(&switches, &test_rec.onsets, first, last)?;
        let onsets: Vec<(Label, u64)> = sorted
            .onsets
            .iter()
            .map(|o| (o.neuron, o.onset_sample))
            .collect();
        let after = mean_jaccard(onsets.iter().copied(), &test_rec.onsets, first, last)?;
        println!(
            "{kind:?}/{features:?}/{source}: before {:.1} % after {:.1} % (LP {:.1} PY {:.1} PD {:.1}); map {:?} conf {:.2}; train {train_s:.1} s; {timing}",
            100.0 * before[3],
            100.0 * after[3],
            100.0 * after[0],
            100.0 * after[1],
            100.0 * after[2],
            model.classes,
            report.mapping.confidence
        );
        for n in &report.mapping.notes {
            println!("    {n}");
        }
    }
    Ok(())
}
