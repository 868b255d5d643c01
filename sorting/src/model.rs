//! The model file: one JSON document holding a trained sorter and everything the
//! running pipeline must agree with before the sorter may label its windows (see
//! `docs/models.md`). Loading validates shapes and values; [`ModelFile::check_pipeline`]
//! refuses a model trained for another window, hop, normaliser or sample rate.

use std::path::Path;

use hybrot_algo::Label;
use serde::{Deserialize, Serialize};

use crate::SortError;

/// The `format` field's value.
pub const FORMAT: &str = "hybrot-sorter";
/// The version this build reads and writes.
pub const VERSION: u32 = 1;
/// The only centring the window stage does.
pub const CENTRING: &str = "max-at-centre";
/// The only normaliser the window stage has.
pub const NORMALISER: &str = "z-score, Welford over the calibration samples";
/// The hand features, in the order a k-means model stores them.
pub const HAND_FEATURES: [&str; 3] = ["energy", "amplitude", "prevailing_frequency"];
/// The log-compressed features (the default k-means feature set).
pub const LOG_FEATURES: [&str; 2] = ["ln_energy", "ln_amplitude"];

/// What the window stage did to produce the windows a model was trained on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PipelineSignature {
    pub sample_rate_hz: f64,
    pub window_samples: usize,
    pub hop_samples: usize,
    pub centring: String,
    pub normaliser: String,
    pub calibration_samples: u64,
    /// Name of the windowed channel (the extracellular electrode).
    pub window_channel: String,
}

impl PipelineSignature {
    /// The differences from `running`, each as a sentence naming the config key.
    pub fn mismatches(&self, running: &PipelineSignature) -> Vec<String> {
        let mut out = Vec::new();
        let mut check = |what: &str, key: &str, model: String, pipeline: String| {
            if model != pipeline {
                out.push(format!(
                    "{what}: the model was trained with {model}, the pipeline has {pipeline} ({key})"
                ));
            }
        };
        check(
            "sample rate",
            "pipeline.sample_rate_hz",
            format!("{} Hz", self.sample_rate_hz),
            format!("{} Hz", running.sample_rate_hz),
        );
        check(
            "window length",
            "window.window_samples",
            format!("{} samples", self.window_samples),
            format!("{} samples", running.window_samples),
        );
        check(
            "window hop",
            "window.hop_samples",
            format!("{} samples", self.hop_samples),
            format!("{} samples", running.hop_samples),
        );
        check(
            "centring",
            "window stage",
            self.centring.clone(),
            running.centring.clone(),
        );
        check(
            "normaliser",
            "window stage",
            self.normaliser.clone(),
            running.normaliser.clone(),
        );
        check(
            "normaliser calibration",
            "window.calibration_s",
            format!("{} samples", self.calibration_samples),
            format!("{} samples", running.calibration_samples),
        );
        check(
            "windowed channel",
            "window.window_channel",
            format!("\"{}\"", self.window_channel),
            format!("\"{}\"", running.window_channel),
        );
        out
    }
}

/// A fully connected layer: `y = W x + b`, `W` row-major `outputs × inputs`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Dense {
    pub inputs: usize,
    pub outputs: usize,
    pub weights: Vec<f32>,
    pub bias: Vec<f32>,
}

impl Dense {
    fn validate(&self, name: &str, inputs: usize) -> Result<(), String> {
        if self.inputs != inputs {
            return Err(format!(
                "{name} takes {} inputs where {inputs} were expected",
                self.inputs
            ));
        }
        if self.outputs == 0 || self.weights.len() != self.inputs * self.outputs {
            return Err(format!(
                "{name} has {} weights for {} × {}",
                self.weights.len(),
                self.outputs,
                self.inputs
            ));
        }
        if self.bias.len() != self.outputs {
            return Err(format!(
                "{name} has {} biases for {} outputs",
                self.bias.len(),
                self.outputs
            ));
        }
        if !self.weights.iter().chain(&self.bias).all(|v| v.is_finite()) {
            return Err(format!("{name} holds a non-finite weight"));
        }
        Ok(())
    }
}

/// The trained parameters, by kind.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum SorterParams {
    /// Nearest centroid in standardised hand-feature space.
    Kmeans {
        /// Feature names: [`HAND_FEATURES`] or [`LOG_FEATURES`].
        features: Vec<String>,
        /// Per feature: `standardised = (value − mean) / scale`.
        feature_mean: Vec<f32>,
        feature_scale: Vec<f32>,
        /// One row per cluster, in standardised units.
        centroids: Vec<Vec<f32>>,
    },
    /// `encoder` (LeakyReLU) → `hidden` (ReLU) → `output` (argmax).
    Mlp {
        leaky_relu_slope: f32,
        encoder: Dense,
        hidden: Dense,
        output: Dense,
    },
    /// The spike-level sorter ([`crate::spikes`]): one class per unit.
    Spikes {
        detect: crate::spikes::detect::DetectSettings,
        electrodes: Vec<crate::spikes::ElectrodeParams>,
        #[serde(default)]
        phase_windows: Vec<crate::spikes::assign::PhaseWindow>,
        #[serde(default)]
        phase_tables: Vec<crate::spikes::UnitPhaseTable>,
    },
}

impl SorterParams {
    /// The spike sorter's parameters, if this is one.
    pub fn spike_params(&self) -> Option<crate::spikes::SpikeSorterParams> {
        match self {
            SorterParams::Spikes {
                detect,
                electrodes,
                phase_windows,
                phase_tables,
            } => Some(crate::spikes::SpikeSorterParams {
                detect: *detect,
                electrodes: electrodes.clone(),
                phase_windows: phase_windows.clone(),
                phase_tables: phase_tables.clone(),
            }),
            _ => None,
        }
    }
}

/// How the class map was obtained, for the user and for `docs/accuracy.md`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingInfo {
    /// The recording the model was trained on.
    pub recording: String,
    /// "threshold", "truth" or "none".
    pub labels: String,
    pub windows: usize,
    /// Training windows per class index.
    pub class_windows: Vec<usize>,
    /// Confidence of the class map in [0, 1] (1 when labels decided it).
    pub mapping_confidence: f64,
    /// What the mapping saw, in words.
    pub mapping_notes: Vec<String>,
    /// Confidence per neuron (LP, PY, PD), where the sorter gives one.
    #[serde(default)]
    pub neuron_confidence: Vec<f64>,
    /// Classes a person set with `hybrot train --map` ("3=PY").
    #[serde(default)]
    pub mapping_overrides: Vec<String>,
    pub hybrot_version: String,
}

/// A whole model file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelFile {
    pub format: String,
    pub version: u32,
    pub pipeline: PipelineSignature,
    /// Neuron of each class index ("noise", "LP", "PY", "PD").
    pub classes: Vec<String>,
    pub sorter: SorterParams,
    pub training: TrainingInfo,
}

impl ModelFile {
    /// Reads and validates a model file.
    pub fn load(path: &Path) -> Result<Self, SortError> {
        let shown = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| SortError::ModelFile {
            path: shown.clone(),
            reason: format!("cannot read it: {e}"),
        })?;
        Self::from_json(&text, &shown)
    }

    /// Parses and validates model JSON; `path` only names it in errors.
    pub fn from_json(text: &str, path: &str) -> Result<Self, SortError> {
        let err = |reason: String| SortError::ModelFile {
            path: path.to_string(),
            reason,
        };
        let model: ModelFile = serde_json::from_str(text).map_err(|e| {
            err(format!(
                "line {}, column {}: {e} (expected a {FORMAT} version {VERSION} JSON document)",
                e.line(),
                e.column()
            ))
        })?;
        model.validate().map_err(err)?;
        Ok(model)
    }

    /// Writes the model as pretty JSON.
    pub fn save(&self, path: &Path) -> Result<(), SortError> {
        self.validate().map_err(|reason| SortError::ModelFile {
            path: path.display().to_string(),
            reason,
        })?;
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| SortError::data(format!("cannot serialise the model: {e}")))?;
        std::fs::write(path, text + "\n")?;
        Ok(())
    }

    /// The class map as labels.
    pub fn class_labels(&self) -> Vec<Label> {
        self.classes
            .iter()
            .map(|c| Label::from_name(c).unwrap_or(Label::Noise))
            .collect()
    }

    /// Kind name as the config and CLI spell it.
    pub fn kind(&self) -> &'static str {
        match self.sorter {
            SorterParams::Kmeans { .. } => "kmeans",
            SorterParams::Mlp { .. } => "mlp",
            SorterParams::Spikes { .. } => "spikes",
        }
    }

    /// Refuses a model whose window or normaliser settings differ from the pipeline's.
    pub fn check_pipeline(&self, running: &PipelineSignature, path: &str) -> Result<(), SortError> {
        let mut mismatches = self.pipeline.mismatches(running);
        if matches!(self.sorter, SorterParams::Spikes { .. }) {
            // The spike sorter reads the normalised samples, not the windows.
            mismatches.retain(|m| {
                !(m.starts_with("window length")
                    || m.starts_with("window hop")
                    || m.starts_with("centring")
                    || m.starts_with("windowed channel"))
            });
        }
        if mismatches.is_empty() {
            Ok(())
        } else {
            Err(SortError::Mismatch {
                path: path.to_string(),
                mismatches,
            })
        }
    }

    fn validate(&self) -> Result<(), String> {
        if self.format != FORMAT {
            return Err(format!(
                "format is \"{}\", expected \"{FORMAT}\"",
                self.format
            ));
        }
        if self.version != VERSION {
            return Err(format!(
                "version {} is not supported (this build reads version {VERSION})",
                self.version
            ));
        }
        let p = &self.pipeline;
        if !(p.sample_rate_hz.is_finite() && p.sample_rate_hz > 0.0) {
            return Err(format!(
                "pipeline.sample_rate_hz {} is not positive",
                p.sample_rate_hz
            ));
        }
        if p.window_samples < 2 || p.hop_samples == 0 || p.hop_samples > p.window_samples {
            return Err(format!(
                "pipeline window {} / hop {} is not a valid window (2 ≤ hop ≤ window)",
                p.window_samples, p.hop_samples
            ));
        }
        if self.classes.is_empty() {
            return Err("classes is empty".into());
        }
        for c in &self.classes {
            if Label::from_name(c).is_none() {
                return Err(format!(
                    "class \"{c}\" is not one of \"noise\", \"LP\", \"PY\", \"PD\""
                ));
            }
        }
        let n_classes = self.classes.len();
        match &self.sorter {
            SorterParams::Kmeans {
                features,
                feature_mean,
                feature_scale,
                centroids,
            } => {
                let Some(set) = crate::kmeans::FeatureSet::from_names(features) else {
                    return Err(format!(
                        "k-means features {features:?} are neither {HAND_FEATURES:?} nor {LOG_FEATURES:?}"
                    ));
                };
                let d = set.dims();
                if feature_mean.len() != d || feature_scale.len() != d {
                    return Err(format!("k-means needs {d} feature means and scales"));
                }
                if !feature_mean.iter().all(|v| v.is_finite())
                    || !feature_scale.iter().all(|v| v.is_finite() && *v > 0.0)
                {
                    return Err("k-means feature scaling must be finite with scales > 0".into());
                }
                if centroids.len() != n_classes {
                    return Err(format!(
                        "{} centroids for {n_classes} classes",
                        centroids.len()
                    ));
                }
                if centroids
                    .iter()
                    .any(|c| c.len() != d || !c.iter().all(|v| v.is_finite()))
                {
                    return Err(format!("every centroid needs {d} finite values"));
                }
            }
            SorterParams::Mlp {
                leaky_relu_slope,
                encoder,
                hidden,
                output,
            } => {
                if !leaky_relu_slope.is_finite() {
                    return Err("leaky_relu_slope must be finite".into());
                }
                encoder.validate("encoder", p.window_samples)?;
                hidden.validate("hidden", encoder.outputs)?;
                output.validate("output", hidden.outputs)?;
                if output.outputs != n_classes {
                    return Err(format!(
                        "output layer has {} outputs for {n_classes} classes",
                        output.outputs
                    ));
                }
            }
            SorterParams::Spikes { .. } => {
                if let Some(sp) = self.sorter.spike_params() {
                    sp.validate(n_classes)?;
                    if (sp.detect.sample_rate_hz - p.sample_rate_hz).abs() > 1e-9 {
                        return Err(format!(
                            "spike detection at {} Hz in a {} Hz pipeline",
                            sp.detect.sample_rate_hz, p.sample_rate_hz
                        ));
                    }
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
pub(crate) mod tests {
    use super::*;

    /// The thesis pipeline: the default configuration's window stage.
    pub(crate) fn signature() -> PipelineSignature {
        crate::pipeline::pipeline_signature(&hybrot_config::Settings::default())
    }

    pub(crate) fn kmeans_model() -> ModelFile {
        ModelFile {
            format: FORMAT.into(),
            version: VERSION,
            pipeline: signature(),
            classes: vec!["noise".into(), "LP".into(), "PY".into(), "PD".into()],
            sorter: SorterParams::Kmeans {
                features: HAND_FEATURES.iter().map(|s| s.to_string()).collect(),
                feature_mean: vec![0.0; 3],
                feature_scale: vec![1.0; 3],
                centroids: vec![
                    vec![0.0, 0.0, 0.0],
                    vec![9.0, 9.0, 0.0],
                    vec![1.0, 1.0, 0.0],
                    vec![3.0, 3.0, 0.0],
                ],
            },
            training: TrainingInfo {
                recording: "a.mcap".into(),
                labels: "none".into(),
                windows: 10,
                class_windows: vec![1, 2, 3, 4],
                mapping_confidence: 0.9,
                mapping_notes: vec![],
                neuron_confidence: vec![],
                mapping_overrides: vec![],
                hybrot_version: "test".into(),
            },
        }
    }

    #[test]
    fn round_trips_through_a_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.json");
        let m = kmeans_model();
        m.save(&path).unwrap();
        assert_eq!(ModelFile::load(&path).unwrap(), m);
        assert_eq!(m.kind(), "kmeans");
        assert_eq!(
            m.class_labels(),
            vec![Label::Noise, Label::Lp, Label::Py, Label::Pd]
        );
    }

    #[test]
    fn rejects_broken_files_with_the_reason() {
        let m = kmeans_model();
        let good = serde_json::to_string(&m).unwrap();
        let cases = [
            (good.replace("hybrot-sorter", "other"), "format"),
            (good.replace("\"version\":1", "\"version\":7"), "version 7"),
            (good.replace("\"PY\"", "\"XX\""), "class \"XX\""),
            (good.replace("\"noise\",", ""), "centroids for 3 classes"),
            (
                good.replace("[9.0,9.0,0.0]", "[9.0,9.0]"),
                "3 finite values",
            ),
            (good.replace("\"labels\"", "\"lables\""), "unknown field"),
            (good[..good.len() / 2].to_string(), "line 1"),
        ];
        for (text, needle) in cases {
            let e = ModelFile::from_json(&text, "m.json")
                .unwrap_err()
                .to_string();
            assert!(e.contains(needle) && e.contains("m.json"), "{needle}: {e}");
        }
    }

    #[test]
    fn refuses_another_pipeline_naming_each_difference() {
        let m = kmeans_model();
        assert!(m.check_pipeline(&signature(), "m.json").is_ok());
        let running = PipelineSignature {
            window_samples: 256,
            calibration_samples: 20_000,
            ..signature()
        };
        let e = m
            .check_pipeline(&running, "m.json")
            .unwrap_err()
            .to_string();
        assert!(e.contains("window length"), "{e}");
        assert!(
            e.contains("200 samples") && e.contains("256 samples"),
            "{e}"
        );
        assert!(e.contains("window.calibration_s"), "{e}");
        assert!(!e.contains("hop"), "{e}");
    }

    #[test]
    fn mlp_shapes_are_checked_layer_by_layer() {
        let dense = |i: usize, o: usize| Dense {
            inputs: i,
            outputs: o,
            weights: vec![0.1; i * o],
            bias: vec![0.0; o],
        };
        let mut m = kmeans_model();
        m.sorter = SorterParams::Mlp {
            leaky_relu_slope: 0.3,
            encoder: dense(200, 32),
            hidden: dense(32, 16),
            output: dense(16, 4),
        };
        let json = serde_json::to_string(&m).unwrap();
        assert!(ModelFile::from_json(&json, "m").is_ok());
        m.pipeline.window_samples = 100;
        m.pipeline.hop_samples = 50;
        let e = ModelFile::from_json(&serde_json::to_string(&m).unwrap(), "m")
            .unwrap_err()
            .to_string();
        assert!(e.contains("encoder takes 200 inputs where 100"), "{e}");
    }
}
