//! `hybrot train` as a library call: a recording, its pipeline and the user's
//! choices in; the model, the evidence a person reads, the picture and the
//! decision whether the model may be written out. The CLI only parses, calls,
//! prints and writes the files; every rule (which labels, the truth tolerances,
//! a person's map, the confidence floor) lives here, tested here.

use std::path::Path;

use hybrot_algo::{ElectrodeRole, Label};
use hybrot_analysis::evaluate::switches;
use hybrot_analysis::evaluate::{evaluate as score, label_of, sample_rate_of, truth_reference};
use hybrot_config::{ModelKind, ModelMethod, Settings};
use hybrot_recording::{Recording, RecordingError, SamplesBlock};

use crate::class_map::apply_map;
use crate::frontend::{window_labels_from_samples, window_labels_from_truth, Replayed};
use crate::kmeans::FeatureSet;
use crate::mlp::MlpOptions;
use crate::offline;
use crate::pipeline::pipeline_signature;
use crate::scoring::sorting_of;
use crate::spike_report::{confidence_by_neuron, low_confidence, units_picture, units_report};
use crate::spikes::classes_from_truth;
use crate::train::{train_spike_model_with, Progress, SorterKind, TrainOptions, TrainingData};
use crate::{ModelFile, SortError};

/// Ground-truth spikes label a window when within this of its peak.
pub const WINDOW_TRUTH_TOLERANCE_S: f64 = 0.0005;

/// A detected spike is a true one within this of a true spike's peak.
pub const SPIKE_TRUTH_TOLERANCE_S: f64 = 0.001;

/// A sorter `hybrot train` can fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
pub enum SorterChoice {
    Kmeans,
    Mlp,
    /// The spike-level sorter (detection, PCA, Gaussian mixture; no labels).
    Spikes,
}

impl SorterChoice {
    fn model_kind(self) -> ModelKind {
        match self {
            Self::Kmeans => ModelKind::Kmeans,
            Self::Mlp => ModelKind::Mlp,
            Self::Spikes => ModelKind::Spikes,
        }
    }
}

/// Where training labels come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
pub enum LabelSource {
    Threshold,
    Truth,
    None,
}

impl LabelSource {
    /// The name the model file records.
    pub fn name(self) -> &'static str {
        match self {
            Self::Threshold => "threshold",
            Self::Truth => "truth",
            Self::None => "none",
        }
    }
}

/// What to train, on what, and how strictly to judge it.
#[derive(Debug, Clone)]
pub struct TrainRequest {
    /// How the recording is named in the model and the picture (its path).
    pub recording_name: String,
    pub sorter: SorterChoice,
    pub labels: LabelSource,
    /// k-means features and clusters (also when k-means labels the MLP's windows).
    pub features: FeatureSet,
    pub clusters: usize,
    pub mlp: MlpOptions,
    /// A person's map (`--map`), already parsed; checked against the model here.
    pub map: Vec<(usize, Label)>,
    /// The spike sorter's electrode roles; `None`: the configuration's.
    pub roles: Option<Vec<ElectrodeRole>>,
    /// Lowest confidence per neuron accepted without `accept_low_confidence`.
    pub min_confidence: f64,
    pub accept_low_confidence: bool,
    /// Train on at most this many seconds after the normaliser's calibration
    /// (the rest of the recording is not read); `None`: all of it.
    pub max_seconds: Option<f64>,
}

/// Whether the model may be written, and why.
#[derive(Debug, Clone, PartialEq)]
pub enum Decision {
    /// Every neuron reaches the floor.
    Confident,
    /// A person (or the ground truth) set classes: the confidence is the
    /// automatic map's, so it does not judge the result. The overrides as the
    /// model records them.
    SetByHand(Vec<String>),
    /// Below the floor, written because the user accepted it.
    AcceptedLow(Vec<(Label, f64)>),
    /// Below the floor and not accepted: the model must not be written.
    Refused(Vec<(Label, f64)>),
}

impl Decision {
    /// The rule `hybrot train` and the live training share: a neuron below
    /// `min` (or missing from the map) refuses the model unless a person set
    /// classes or the user accepts a low confidence.
    pub fn of(model: &ModelFile, min: f64, accept_low: bool) -> Self {
        if !model.training.mapping_overrides.is_empty() {
            return Self::SetByHand(model.training.mapping_overrides.clone());
        }
        let low = low_confidence(model, min);
        match (low.is_empty(), accept_low) {
            (true, _) => Self::Confident,
            (false, true) => Self::AcceptedLow(low),
            (false, false) => Self::Refused(low),
        }
    }

    pub fn writes_model(&self) -> bool {
        !matches!(self, Self::Refused(_))
    }
}

/// A training set up: the recording replayed through the pipeline's front end.
#[derive(Debug)]
pub struct TrainingRun<'a> {
    recording: &'a Recording,
    settings: &'a Settings,
    request: TrainRequest,
    replayed: Replayed,
}

/// What a training produced.
#[derive(Debug)]
pub struct TrainOutcome {
    pub model: ModelFile,
    /// The evidence a person reads before the confidence (classes, the units
    /// report, the map's notes), one line each.
    pub evidence: Vec<String>,
    /// The units' picture (PNG), for the spike sorter.
    pub picture: Option<Vec<u8>>,
    pub confidence: Vec<(Label, f64)>,
    pub decision: Decision,
}

/// A model's mean Jaccard on the recording it was trained on: a sanity check,
/// not an accuracy figure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrainingRecordingScore {
    pub before_fsm: f64,
    pub after_fsm: f64,
}

/// A trained model, its evidence and its picture (PNG).
type Trained = (ModelFile, Vec<String>, Option<Vec<u8>>);

fn request_error(reason: impl Into<String>) -> SortError {
    SortError::Request(reason.into())
}

impl<'a> TrainingRun<'a> {
    /// Checks the request against the recording and replays its front end over
    /// `blocks` (the recording's samples in sample order; `recording` need not
    /// hold them), up to [`TrainRequest::max_seconds`].
    pub fn prepare(
        recording: &'a Recording,
        blocks: &mut dyn Iterator<Item = Result<SamplesBlock, RecordingError>>,
        settings: &'a Settings,
        request: TrainRequest,
    ) -> Result<Self, SortError> {
        match (request.sorter, request.labels) {
            (SorterChoice::Spikes, LabelSource::Threshold) => {
                return Err(request_error(
                    "the spike sorter finds the neurons without labels: use --labels none (or truth, on a recording with a ground truth)",
                ))
            }
            (SorterChoice::Mlp, _) if !request.map.is_empty() => {
                return Err(request_error(
                    "--map sets k-means clusters or spike units; the MLP's classes are fixed",
                ))
            }
            (_, LabelSource::Truth) if recording.truth_spikes.is_empty() => {
                return Err(request_error(format!(
                    "--labels truth: {} has no /truth/spikes (only synthetic cards record them)",
                    request.recording_name
                )))
            }
            _ => {}
        }
        if let Some(roles) = &request.roles {
            if request.sorter != SorterChoice::Spikes {
                return Err(request_error(
                    "--roles is the spike sorter's (--classifier spikes)",
                ));
            }
            if roles.len() != settings.pipeline.channels.len() {
                return Err(request_error(format!(
                    "--roles: {} roles given, the recording has {} channels (one role each)",
                    roles.len(),
                    settings.pipeline.channels.len()
                )));
            }
        }
        let limit = match request.max_seconds {
            Some(s) if s.is_finite() && s > 0.0 => {
                Some((s * settings.pipeline.sample_rate_hz).ceil() as u64)
            }
            Some(s) => {
                return Err(request_error(format!(
                    "the training span must be a positive number of seconds, found {s}"
                )))
            }
            None => None,
        };
        let keep = offline::Keep {
            z: request.sorter == SorterChoice::Spikes || request.labels == LabelSource::Threshold,
            windows: request.sorter != SorterChoice::Spikes,
        };
        let replayed = offline::front_end_of_blocks(blocks, settings, limit, keep)?;
        Ok(Self {
            recording,
            settings,
            request,
            replayed,
        })
    }

    fn rate(&self) -> f64 {
        self.settings.pipeline.sample_rate_hz
    }

    fn roles(&self) -> &[ElectrodeRole] {
        self.request
            .roles
            .as_deref()
            .unwrap_or(&self.settings.classify.electrode_roles)
    }

    /// What is about to be trained on, for the user (one line).
    pub fn summary(&self) -> String {
        let seconds = self.replayed.samples.len() as f64 / self.rate();
        match self.request.sorter {
            SorterChoice::Spikes => format!(
                "spike sorter on {seconds:.1} s of {} after calibration; channels: {}",
                self.request.recording_name,
                self.settings
                    .pipeline
                    .channels
                    .iter()
                    .zip(self.roles())
                    .map(|(c, r)| format!("{c} = {r}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            _ => format!(
                "{} windows of {} samples from {} ({seconds:.1} s after calibration), labels: {}",
                self.replayed.windows.len(),
                self.replayed.windows.window_len,
                self.request.recording_name,
                self.request.labels.name()
            ),
        }
    }

    /// Trains, applies the person's map and decides.
    pub fn train(&self, progress: &mut dyn FnMut(Progress)) -> Result<TrainOutcome, SortError> {
        let (model, evidence, picture) = match self.request.sorter {
            SorterChoice::Spikes => self.train_spikes()?,
            SorterChoice::Kmeans => self.train_windows(SorterKind::Kmeans, progress)?,
            SorterChoice::Mlp => self.train_windows(SorterKind::Mlp, progress)?,
        };
        Ok(TrainOutcome {
            confidence: confidence_by_neuron(&model),
            decision: Decision::of(
                &model,
                self.request.min_confidence,
                self.request.accept_low_confidence,
            ),
            model,
            evidence,
            picture,
        })
    }

    fn window_labels(&self) -> Result<Option<Vec<Label>>, SortError> {
        let windows = &self.replayed.windows;
        Ok(match self.request.labels {
            LabelSource::None => None,
            LabelSource::Truth => {
                let mut spikes: Vec<(Label, u64)> = self
                    .recording
                    .truth_spikes
                    .iter()
                    .map(|s| (label_of(&s.neuron), s.sample))
                    .collect();
                spikes.sort_by_key(|s| s.1);
                let tol = (WINDOW_TRUTH_TOLERANCE_S * self.rate()).round() as u64;
                Some(window_labels_from_truth(windows, &spikes, tol))
            }
            LabelSource::Threshold => {
                let per_sample =
                    offline::threshold_labels(&self.replayed, &self.settings.classify)?;
                Some(window_labels_from_samples(
                    windows,
                    &self.replayed.samples,
                    &per_sample,
                ))
            }
        })
    }

    fn train_windows(
        &self,
        kind: SorterKind,
        progress: &mut dyn FnMut(Progress),
    ) -> Result<Trained, SortError> {
        let labels = self.window_labels()?;
        let opts = TrainOptions {
            kind,
            clusters: self.request.clusters,
            features: self.request.features,
            mlp: self.request.mlp,
        };
        let data = TrainingData {
            windows: &self.replayed.windows,
            signature: pipeline_signature(self.settings),
            labels: labels.as_deref(),
            label_source: self.request.labels.name().to_string(),
            recording: self.request.recording_name.clone(),
        };
        let (mut model, report) = crate::train::train(&data, &opts, progress)?;
        apply_map(&mut model, &self.request.map)?;
        let mut evidence = vec![
            format!(
                "classes ({} sorter): {}",
                model.kind(),
                model
                    .classes
                    .iter()
                    .enumerate()
                    .map(|(i, c)| format!("{i}={c}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            format!(
                "class map confidence: {:.2} (labels: {})",
                report.mapping.confidence,
                self.request.labels.name()
            ),
        ];
        evidence.extend(
            model
                .training
                .mapping_notes
                .iter()
                .map(|n| format!("  {n}")),
        );
        Ok((model, evidence, None))
    }

    /// `--labels truth` for the spike sorter: every lvn unit set to the neuron
    /// most of its spikes are in the ground truth, as a person's complete map
    /// would (what a per-unit map can reach at best); a `--map` entry still wins.
    fn map_from_truth(&self) -> Result<Vec<(usize, Label)>, SortError> {
        let mut truth: Vec<(u64, Label)> = self
            .recording
            .truth_spikes
            .iter()
            .filter_map(|t| Label::from_name(&t.neuron).map(|l| (t.sample, l)))
            .collect();
        if truth.is_empty() {
            return Err(request_error(format!(
                "--labels truth: {} has no ground-truth spikes (/truth/spikes)",
                self.request.recording_name
            )));
        }
        truth.sort_unstable();
        let (_, first) = self.spike_model(&[])?;
        let tolerance = (SPIKE_TRUTH_TOLERANCE_S * self.rate()).round() as u64;
        Ok(classes_from_truth(&first, &truth, tolerance)
            .into_iter()
            .filter(|(class, _)| !self.request.map.iter().any(|(c, _)| c == class))
            .collect())
    }

    fn spike_model(
        &self,
        fixed: &[(usize, Label)],
    ) -> Result<(ModelFile, crate::spikes::SpikeTraining), SortError> {
        train_spike_model_with(
            &self.replayed.z,
            &self.replayed.samples,
            self.roles(),
            &self.settings.pipeline.channels,
            pipeline_signature(self.settings),
            &self.request.recording_name,
            fixed,
        )
    }

    fn train_spikes(&self) -> Result<Trained, SortError> {
        // A person's map goes into the training, so the rhythm maps the other
        // units and learns every unit's phase table with the corrected neurons.
        let from_truth = if self.request.labels == LabelSource::Truth {
            self.map_from_truth()?
        } else {
            Vec::new()
        };
        let fixed: Vec<(usize, Label)> = self
            .request
            .map
            .iter()
            .chain(&from_truth)
            .copied()
            .collect();
        let (mut model, t) = self.spike_model(&fixed).map_err(|e| {
            if self.request.map.is_empty() {
                e
            } else {
                request_error(format!("--map: {e}"))
            }
        })?;
        for (class, neuron) in &fixed {
            let how = if from_truth.iter().any(|(c, _)| c == class) {
                "from the ground truth"
            } else {
                "set before the rhythm mapped the other units"
            };
            model
                .training
                .mapping_overrides
                .push(format!("{class}={} ({how})", neuron.name()));
        }
        let mut evidence = Vec::new();
        if self.request.labels == LabelSource::Truth {
            model.training.labels = "truth".into();
            evidence.push(format!(
                "map from the ground truth: {}",
                fixed
                    .iter()
                    .map(|(c, n)| format!("{c}={}", n.name()))
                    .collect::<Vec<_>>()
                    .join(",")
            ));
        }
        evidence.extend(units_report(&t, &model));
        let picture = units_picture(&t, &model, self.rate(), &self.request.recording_name)?;
        Ok((model, evidence, Some(picture)))
    }

    /// The training recording re-sorted with the written model, when it has a
    /// ground truth (`None` otherwise, or when it cannot be scored).
    pub fn score_on_training_recording(
        &self,
        model_path: &Path,
    ) -> Result<Option<TrainingRecordingScore>, SortError> {
        if self.recording.truth_bursts.is_empty() {
            return Ok(None);
        }
        let method = ModelMethod {
            kind: self.request.sorter.model_kind(),
            path: model_path.to_path_buf(),
        };
        let sort = offline::sort_model(&self.replayed, self.settings, &method)?;
        let sorting = sorting_of(
            format!(
                "{} {} (training recording)",
                method.kind.name(),
                method.path.display()
            ),
            switches(sort.labels.iter().copied()),
            &sort.onsets,
            (
                self.replayed.samples.first().copied().unwrap_or(0),
                self.replayed.samples.last().copied().unwrap_or(0),
            ),
        );
        let Ok(reference) = truth_reference(self.recording) else {
            return Ok(None);
        };
        Ok(score(&sorting, &reference, sample_rate_of(self.recording))
            .ok()
            .map(|r| TrainingRecordingScore {
                before_fsm: r.before_fsm.mean.unwrap_or(0.0),
                after_fsm: r.after_fsm.mean.unwrap_or(0.0),
            }))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    fn model(classes: &[&str], confidence: [f64; 3], overrides: &[&str]) -> ModelFile {
        let mut m = crate::model::tests::kmeans_model();
        m.classes = classes.iter().map(|c| c.to_string()).collect();
        m.training.neuron_confidence = confidence.to_vec();
        m.training.mapping_confidence = confidence.iter().copied().fold(1.0, f64::min);
        m.training.mapping_overrides = overrides.iter().map(|o| o.to_string()).collect();
        m
    }

    const ALL: [&str; 4] = ["LP", "PY", "PD", "noise"];

    #[test]
    fn a_neuron_below_the_floor_refuses_the_model_unless_accepted() {
        let m = model(&ALL, [0.95, 0.40, 0.90], &[]);
        let low = vec![(Label::Py, 0.40)];
        assert_eq!(Decision::of(&m, 0.7, false), Decision::Refused(low.clone()));
        assert!(!Decision::of(&m, 0.7, false).writes_model());
        assert_eq!(Decision::of(&m, 0.7, true), Decision::AcceptedLow(low));
        assert!(Decision::of(&m, 0.7, true).writes_model());
        assert_eq!(Decision::of(&m, 0.3, false), Decision::Confident);
    }

    #[test]
    fn a_neuron_no_class_stands_for_counts_as_zero() {
        let m = model(&["LP", "noise", "PD", "noise"], [0.99, 0.99, 0.99], &[]);
        assert_eq!(
            Decision::of(&m, 0.7, false),
            Decision::Refused(vec![(Label::Py, 0.0)])
        );
    }

    #[test]
    fn a_persons_map_is_not_judged_by_the_automatic_confidence() {
        let m = model(&ALL, [0.1, 0.1, 0.1], &["1=PY (was noise)"]);
        assert_eq!(
            Decision::of(&m, 0.7, false),
            Decision::SetByHand(vec!["1=PY (was noise)".into()])
        );
    }
}
