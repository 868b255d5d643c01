//! The training driver behind `hybrot train`, and the offline sorter run that
//! `hybrot evaluate --classifier` and the accuracy table use.

use hybrot_algo::fsm::{FsmParams, Onset};
use hybrot_algo::Label;

use crate::frontend::WindowSet;
use crate::kmeans::{self, FeatureSet};
use crate::mapping::{map_by_vote, map_unsupervised, Mapping};
use crate::mlp::{self, EpochReport, MlpOptions};
use crate::model::{ModelFile, PipelineSignature, SorterParams, TrainingInfo, FORMAT, VERSION};
use crate::offline::{SpikeSort, WindowSort};
use crate::sorter::Sorter;
use crate::SortError;

/// Which sorter to train.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SorterKind {
    Kmeans,
    Mlp,
}

/// Training settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrainOptions {
    pub kind: SorterKind,
    /// k-means clusters (thesis text: 4).
    pub clusters: usize,
    /// Features k-means clusters on (also when it labels windows for the MLP).
    pub features: FeatureSet,
    pub mlp: MlpOptions,
}

impl Default for TrainOptions {
    fn default() -> Self {
        Self {
            kind: SorterKind::Kmeans,
            clusters: 4,
            features: FeatureSet::default(),
            mlp: MlpOptions::default(),
        }
    }
}

/// What the training windows are and where their labels came from.
#[derive(Debug, Clone)]
pub struct TrainingData<'a> {
    pub windows: &'a WindowSet,
    pub signature: PipelineSignature,
    /// One label per window, or `None` to find the neurons without labels.
    pub labels: Option<&'a [Label]>,
    /// "threshold", "truth" or "none", written into the model.
    pub label_source: String,
    pub recording: String,
}

/// Progress of a training run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Progress {
    /// A step without epochs began (its name).
    Step(&'static str),
    Epoch(EpochReport),
}

/// What training found, beside the model.
#[derive(Debug, Clone)]
pub struct TrainReport {
    pub mapping: Mapping,
    /// k-means clusters' mean window maximum, when k-means ran.
    pub cluster_amplitudes: Vec<f32>,
    pub mlp: Option<mlp::MlpFit>,
}

fn cluster_amplitudes(windows: &WindowSet, assignments: &[usize], k: usize) -> Vec<f32> {
    let mut sum = vec![0.0f64; k];
    let mut n = vec![0usize; k];
    for (i, &c) in assignments.iter().enumerate() {
        sum[c] += f64::from(windows.peak_value(i));
        n[c] += 1;
    }
    sum.iter()
        .zip(&n)
        .map(|(s, &c)| if c == 0 { 0.0 } else { (s / c as f64) as f32 })
        .collect()
}

/// k-means and its cluster → neuron map (by vote with labels, else unsupervised).
fn kmeans_with_mapping(
    data: &TrainingData<'_>,
    k: usize,
    set: FeatureSet,
    progress: &mut dyn FnMut(Progress),
) -> Result<(kmeans::KmeansFit, Mapping, Vec<f32>), SortError> {
    progress(Progress::Step("k-means"));
    let fit = kmeans::fit(data.windows, set, k)?;
    let amplitudes = cluster_amplitudes(data.windows, &fit.assignments, k);
    progress(Progress::Step("cluster → neuron mapping"));
    let mapping = match data.labels {
        Some(labels) => map_by_vote(&fit.assignments, labels, k),
        None => map_unsupervised(
            &data.windows.peak_samples,
            &fit.assignments,
            &amplitudes,
            data.signature.sample_rate_hz,
        )?,
    };
    Ok((fit, mapping, amplitudes))
}

/// Trains a model on the windows.
pub fn train(
    data: &TrainingData<'_>,
    opts: &TrainOptions,
    progress: &mut dyn FnMut(Progress),
) -> Result<(ModelFile, TrainReport), SortError> {
    if let Some(l) = data.labels {
        if l.len() != data.windows.len() {
            return Err(SortError::data(format!(
                "{} labels for {} windows",
                l.len(),
                data.windows.len()
            )));
        }
    }
    // `class_of_window`: each training window's class index.
    let (sorter, classes, mapping, amplitudes, mlp_fit, class_of_window) = match opts.kind {
        SorterKind::Kmeans => {
            let (fit, mapping, amplitudes) =
                kmeans_with_mapping(data, opts.clusters, opts.features, progress)?;
            // Clusters are the classes (two clusters may share a neuron).
            let per_window = fit.assignments.clone();
            let sorter = SorterParams::Kmeans {
                features: fit.set.names().iter().map(|s| s.to_string()).collect(),
                feature_mean: fit.mean[..fit.set.dims()].to_vec(),
                feature_scale: fit.scale[..fit.set.dims()].to_vec(),
                centroids: fit
                    .centroids
                    .iter()
                    .map(|c| c[..fit.set.dims()].to_vec())
                    .collect(),
            };
            let classes = mapping.labels.clone();
            (sorter, classes, mapping, amplitudes, None, per_window)
        }
        SorterKind::Mlp => {
            let (labels, mapping, amplitudes) = match data.labels {
                Some(l) => (
                    l.to_vec(),
                    Mapping {
                        labels: vec![Label::Noise, Label::Lp, Label::Py, Label::Pd],
                        confidence: 1.0,
                        notes: vec![format!("labels from {}", data.label_source)],
                    },
                    Vec::new(),
                ),
                None => {
                    // No labels: k-means finds and names the neurons, the MLP learns them.
                    let (fit, mapping, amplitudes) =
                        kmeans_with_mapping(data, opts.clusters, opts.features, progress)?;
                    let l = fit.assignments.iter().map(|&c| mapping.labels[c]).collect();
                    (l, mapping, amplitudes)
                }
            };
            let fit = mlp::train(data.windows, &labels, &opts.mlp, &mut |e| {
                progress(Progress::Epoch(*e))
            })?;
            let sorter = SorterParams::Mlp {
                leaky_relu_slope: opts.mlp.leaky_relu_slope,
                encoder: fit.encoder.clone(),
                hidden: fit.hidden.clone(),
                output: fit.output.clone(),
            };
            let classes = vec![Label::Noise, Label::Lp, Label::Py, Label::Pd];
            let per_window = labels.iter().map(|l| usize::from(l.as_u8())).collect();
            (sorter, classes, mapping, amplitudes, Some(fit), per_window)
        }
    };
    let mut class_windows = vec![0usize; classes.len()];
    for &i in &class_of_window {
        if let Some(n) = class_windows.get_mut(i) {
            *n += 1;
        }
    }
    let mut notes = mapping.notes.clone();
    if let Some(f) = &mlp_fit {
        notes.push(format!(
            "autoencoder {} epochs (validation MAE {:.4} z), classifier {} epochs (validation accuracy {:.1} %)",
            f.autoencoder_epochs,
            f.reconstruction_mae,
            f.classifier_epochs,
            100.0 * f.validation_accuracy
        ));
    }
    let model = ModelFile {
        format: FORMAT.into(),
        version: VERSION,
        pipeline: data.signature.clone(),
        classes: classes.iter().map(|l| l.name().to_string()).collect(),
        sorter,
        training: TrainingInfo {
            recording: data.recording.clone(),
            labels: data.label_source.clone(),
            windows: data.windows.len(),
            class_windows,
            mapping_confidence: mapping.confidence,
            mapping_notes: notes,
            neuron_confidence: vec![],
            mapping_overrides: vec![],
            hybrot_version: env!("CARGO_PKG_VERSION").into(),
        },
    };
    Ok((
        model,
        TrainReport {
            mapping,
            cluster_amplitudes: amplitudes,
            mlp: mlp_fit,
        },
    ))
}

/// A recording sorted offline: one label per window (at its peak sample) and the
/// FSM's onsets, exactly as the live classify and fsm stages would produce them.
#[derive(Debug, Clone, Default)]
pub struct OfflineSort {
    /// (peak sample, label) per window, in window order.
    pub labels: Vec<(u64, Label)>,
    pub onsets: Vec<Onset>,
}

/// Runs `sorter` and the FSM over the windows (the same [`WindowSort`] a
/// streamed pass runs).
pub fn sort_windows(
    windows: &WindowSet,
    sorter: Sorter,
    fsm: FsmParams,
) -> Result<OfflineSort, SortError> {
    let mut sort = WindowSort::new(sorter, fsm, windows.window_len, false, true)?;
    for i in 0..windows.len() {
        sort.push(
            windows.window(i),
            windows.peak_samples[i],
            windows.end_samples[i],
        )?;
    }
    Ok(sort.trace.into_offline_sort())
}

/// Trains the spike sorter on replayed samples and wraps it in a model file.
pub fn train_spike_model(
    z: &[Vec<f32>],
    samples: &[u64],
    roles: &[hybrot_algo::ElectrodeRole],
    channel_names: &[String],
    signature: PipelineSignature,
    recording: &str,
) -> Result<(ModelFile, crate::spikes::SpikeTraining), SortError> {
    train_spike_model_with(z, samples, roles, channel_names, signature, recording, &[])
}

/// [`train_spike_model`] with a person's corrections (class, neuron), applied
/// before the rhythm maps the other units ([`crate::spikes::train_spikes_with`]).
pub fn train_spike_model_with(
    z: &[Vec<f32>],
    samples: &[u64],
    roles: &[hybrot_algo::ElectrodeRole],
    channel_names: &[String],
    signature: PipelineSignature,
    recording: &str,
    fixed: &[(usize, hybrot_algo::Label)],
) -> Result<(ModelFile, crate::spikes::SpikeTraining), SortError> {
    let opts = crate::spikes::SpikeTrainOptions::for_rate(signature.sample_rate_hz);
    let t = crate::spikes::train_spikes_with(z, samples, roles, channel_names, &opts, fixed)?;
    let a = &t.assignment;
    let mut class_windows = vec![0usize; t.classes.len()];
    let mut first = 0;
    for e in &t.electrodes {
        for &u in &e.unit_of {
            if let Some(n) = class_windows.get_mut(first + u) {
                *n += 1;
            }
        }
        first += t
            .params
            .electrodes
            .iter()
            .find(|p| p.channel == e.channel)
            .map_or(1, |p| p.unit_count());
    }
    let model = ModelFile {
        format: FORMAT.into(),
        version: VERSION,
        pipeline: signature,
        classes: t.classes.iter().map(|l| l.name().to_string()).collect(),
        sorter: SorterParams::Spikes {
            detect: t.params.detect,
            electrodes: t.params.electrodes.clone(),
            phase_windows: t.params.phase_windows.clone(),
            phase_tables: t.params.phase_tables.clone(),
        },
        training: TrainingInfo {
            recording: recording.to_string(),
            labels: "none".into(),
            windows: class_windows.iter().sum(),
            class_windows,
            mapping_confidence: a.min_confidence(),
            mapping_notes: a.notes.clone(),
            neuron_confidence: a.confidence.to_vec(),
            mapping_overrides: vec![],
            hybrot_version: env!("CARGO_PKG_VERSION").into(),
        },
    };
    Ok((model, t))
}

/// Runs the live spike sorter and the FSM over normalised samples (the same
/// [`SpikeSort`] a streamed pass runs): each spike's label speaks for its peak
/// and is decided when its snippet completes, as live; noise spikes give no
/// label.
pub fn sort_spike_samples(
    z: &[Vec<f32>],
    samples: &[u64],
    sorter: crate::spikes::SpikeSorter,
    fsm: FsmParams,
) -> OfflineSort {
    let mut sort = SpikeSort::new(sorter, fsm, false, true);
    let mut values = [0.0f32; 8];
    let n = z.len().min(values.len());
    for (i, &sample) in samples.iter().enumerate() {
        for (v, zc) in values.iter_mut().zip(z) {
            *v = zc[i];
        }
        sort.push(sample, &values[..n]);
    }
    sort.trace.into_offline_sort()
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::frontend::FrontEnd;
    use crate::model::tests::signature;
    use hybrot_preparation::synthetic::{PyloricGenerator, SyntheticParams};

    /// 30 s of the synthetic preparation through the front end (thesis settings).
    fn synthetic_windows(seed: u64) -> WindowSet {
        let r = PyloricGenerator::new(SyntheticParams {
            seed,
            ..SyntheticParams::default()
        })
        .unwrap()
        .record(300_000);
        let idx: Vec<u64> = (0..r.extracellular.len() as u64).collect();
        FrontEnd::new(hybrot_config::Settings::default().window.front_end)
            .unwrap()
            .replay(&idx, &[r.extracellular, r.intracellular])
            .unwrap()
            .windows
    }

    #[test]
    fn unsupervised_kmeans_names_every_neuron_and_its_model_sorts_another_seed() {
        let windows = synthetic_windows(1);
        let data = TrainingData {
            windows: &windows,
            signature: signature(),
            labels: None,
            label_source: "none".into(),
            recording: "synthetic".into(),
        };
        let mut steps = Vec::new();
        let (model, report) = train(&data, &TrainOptions::default(), &mut |p| {
            if let Progress::Step(s) = p {
                steps.push(s);
            }
        })
        .unwrap();
        assert_eq!(steps, ["k-means", "cluster → neuron mapping"]);
        let mut classes = model.classes.clone();
        classes.sort();
        assert_eq!(classes, ["LP", "PD", "PY", "noise"]);
        assert!(report.mapping.confidence > 0.6, "{:?}", report.mapping);
        assert_eq!(
            model.training.class_windows.iter().sum::<usize>(),
            windows.len()
        );
        assert_eq!(model.training.windows, windows.len());

        // On another seed the FSM's onsets come in LP → PY → PD order, each
        // decided at the newest sample of its confirming window.
        let other = synthetic_windows(2);
        let sorter = Sorter::from_model(&model).unwrap();
        let sorted = sort_windows(&other, sorter, FsmParams::default()).unwrap();
        assert_eq!(sorted.labels.len(), other.len());
        assert!(sorted.onsets.len() >= 60, "{} onsets", sorted.onsets.len());
        let in_order = sorted
            .onsets
            .windows(2)
            .filter(|w| w[1].neuron == w[0].neuron.next_in_sequence())
            .count();
        assert!(in_order * 10 >= (sorted.onsets.len() - 1) * 9, "{in_order}");
        for o in &sorted.onsets {
            assert!(other.end_samples.contains(&o.decided_sample));
            assert!(o.decided_sample > o.onset_sample);
        }
    }
}
