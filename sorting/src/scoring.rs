//! `hybrot evaluate` as a library call: which sorting is scored (the recorded
//! one, or an offline re-sort through the stages' own code), against which
//! reference (the synthetic card's truth, or the threshold classifier run over
//! the recording), from where (after every calibration and training span), or,
//! without a reference, the internal report. The CLI reads the file, calls
//! [`evaluate`] and prints the result.

use std::path::{Path, PathBuf};

use hybrot_algo::fsm::Onset;
use hybrot_algo::switch_log::SwitchLog;
use hybrot_algo::Label;
use hybrot_analysis::evaluate::{
    calibration_spans, evaluate_with, internal_report, recorded_sorting, reference_from_switches,
    sample_rate_of, take_truth_reference, CalibrationLengths, EvaluationReport, ExcludedSpan,
    InternalReport, MatchWindow, Reference, Sorting,
};
use hybrot_config::{Classify, Level, Method, Settings};
use hybrot_recording::{BurstEventRecord, Recording, RecordingError, SamplesBlock, TraceRecord};

use crate::offline;
use crate::SortError;

/// What a sorting is scored against.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
pub enum Against {
    Truth,
    Threshold,
}

/// What to score and how.
#[derive(Debug, Clone, Default)]
pub struct EvaluateRequest {
    /// How the recording is named in messages (its path).
    pub recording_name: String,
    /// `None`: truth, or the internal report when the recording has no truth.
    pub against: Option<Against>,
    /// The internal report even when a reference exists.
    pub internal: bool,
    /// Re-sort offline with this classifier (`classify.method`'s name).
    pub classifier: Option<String>,
    pub model: Option<PathBuf>,
    /// The pipeline to re-run; `None`: the one recorded in the file.
    pub config: Option<PathBuf>,
    pub window: MatchWindow,
}

impl EvaluateRequest {
    /// Whether the recording's samples must be read: only to re-run something
    /// offline (an hour of decoded samples is hundreds of MB).
    pub fn needs_samples(&self) -> bool {
        self.classifier.is_some() || self.against == Some(Against::Threshold)
    }
}

/// The result of an evaluation.
#[derive(Debug, Clone)]
pub enum Scored {
    Against(Box<EvaluationReport>),
    Internal(Box<InternalReport>),
}

#[derive(Debug, Clone)]
pub struct Evaluation {
    /// The scored sorting (its events, spans and notes).
    pub sorting: Sorting,
    pub scored: Scored,
    /// Why the evaluation is not what was asked, for the user (e.g. the
    /// internal report for want of a ground truth).
    pub notices: Vec<String>,
}

/// The pipeline the recording was made with, or the one given.
pub fn recorded_settings(
    rec: &Recording,
    name: &str,
    config: Option<&Path>,
) -> Result<Settings, SortError> {
    if let Some(c) = config {
        return hybrot_config::load_for_analysis(c).map_err(|cause| SortError::Config {
            context: format!("loading {}", c.display()),
            cause,
        });
    }
    let info = rec
        .run_info
        .as_ref()
        .ok_or_else(|| SortError::Request(format!("{name} has no /run/info; pass --config")))?;
    hybrot_config::parse_for_analysis(&info.config_toml, &info.config_file).map_err(|cause| {
        SortError::Config {
            context: format!(
                "the configuration recorded in {name} does not load here; pass --config"
            ),
            cause,
        }
    })
}

fn event(seq: usize, neuron: Label, onset: u64, decided: u64) -> BurstEventRecord {
    BurstEventRecord {
        seq: seq as u64,
        neuron: neuron.name().into(),
        onset_sample: onset,
        decided_sample: decided,
        t_acq_onset_ns: 0,
        t_acq_ns: 0,
        t_pub_ns: 0,
        trace: TraceRecord {
            origin_sample: decided,
            t_acq_ns: 0,
            stamps: vec![],
        },
    }
}

/// An offline sort as the evaluation's events: its label switches and onsets
/// over its normalised span (first, last sample).
pub fn sorting_of(
    name: String,
    switches: SwitchLog,
    onsets: &[Onset],
    (first_sample, last_sample): (u64, u64),
) -> Sorting {
    Sorting {
        name,
        switches,
        events: onsets
            .iter()
            .enumerate()
            .map(|(i, o)| event(i, o.neuron, o.onset_sample, o.decided_sample))
            .collect(),
        first_sample,
        last_sample,
        excluded: Vec::new(),
        notes: Vec::new(),
    }
}

/// The threshold classifier's calibration span (samples), when a threshold is
/// `"auto"`: it labels noise over that span.
pub fn threshold_calibration(classify: &Classify) -> Option<u64> {
    let t = classify.threshold.as_ref()?;
    let c = &t.calibration;
    let auto = c.threshold_lp == Level::Auto || c.threshold_pd == Level::Auto;
    auto.then_some(c.span_samples as u64)
}

/// The calibration lengths of a pipeline whose sorter is the threshold
/// classifier or not.
pub fn calibration_lengths(settings: &Settings, threshold_sorts: bool) -> CalibrationLengths {
    CalibrationLengths {
        normaliser_samples: settings.window.front_end.calibration_samples,
        threshold_samples: threshold_sorts
            .then(|| threshold_calibration(&settings.classify))
            .flatten(),
    }
}

/// The live training's span (`hybrot up --train-for`, its `/classify/training`
/// records): from its first training sample to the first sample the trained
/// sorter labelled, or, before a switch, to the end of its training data. No
/// label comes before the switch, so without this span those seconds would
/// count as missed bursts.
pub fn training_spans(rec: &Recording) -> Vec<ExcludedSpan> {
    let Some(first) = rec.training.iter().map(|t| t.train_first_sample).min() else {
        return Vec::new();
    };
    let end = rec
        .training
        .iter()
        .find_map(|t| t.switched_sample)
        .or_else(|| {
            rec.training
                .iter()
                .filter_map(|t| t.train_last_sample)
                .max()
                .map(|l| l + 1)
        });
    end.map(|end| {
        vec![ExcludedSpan::new(
            "the live training (--train-for)",
            first,
            end,
        )]
    })
    .unwrap_or_default()
}

/// The recording's first acquired sample: from the samples when they were read,
/// else 0 for a live run (the card's sample clock starts at 0); a replay keeps
/// the replayed file's indices, which only its samples tell.
pub fn run_start(rec: &Recording) -> Option<u64> {
    let decoded = rec.samples.iter().map(|b| b.first_sample).min();
    let live = rec
        .run_info
        .as_ref()
        .is_some_and(|i| i.replay_of.is_empty());
    decoded.or(live.then_some(0))
}

/// The recorded sorting's calibration and training spans, from the configuration
/// the recording holds (the classify stage's calibration starts at the first
/// sample it labelled); notes for what the recording does not say.
pub fn recorded_spans(rec: &Recording, name: &str, sorting: &mut Sorting) {
    let settings = match recorded_settings(rec, name, None) {
        Ok(s) => s,
        Err(e) => {
            sorting.notes.push(format!(
                "{e}: the calibration spans are unknown, so scoring starts at the \
classifier's first label and a threshold calibration after it counts as missed bursts"
            ));
            sorting.excluded = training_spans(rec);
            return;
        }
    };
    // The classifier after `hybrot up --classifier` (the recorded text is the file's).
    let recorded = rec.run_info.as_ref().map_or("", |i| i.classifier.as_str());
    let threshold_sorts = if recorded.is_empty() {
        settings.classify.method == Method::Threshold
    } else {
        recorded == "threshold"
    };
    let lengths = calibration_lengths(&settings, threshold_sorts);
    let classifier_start = sorting.first_sample;
    let start = run_start(rec).unwrap_or_else(|| {
        sorting.notes.push(
            "a replay's first sample is not read without its samples: the normaliser's \
calibration is placed just before the classifier's first label"
                .into(),
        );
        classifier_start.saturating_sub(lengths.normaliser_samples)
    });
    sorting.excluded = calibration_spans(start, classifier_start, lengths);
    sorting.excluded.extend(training_spans(rec));
}

/// The threshold classifier run over the samples as a reference (its label
/// switches, over the normalised span); it labels noise over its own calibration
/// span, which is excluded.
pub fn threshold_reference(
    settings: &Settings,
    switches: &SwitchLog,
    (first, last): (u64, u64),
) -> Reference {
    let mut reference = reference_from_switches("threshold", switches, last);
    if let Some(n) = threshold_calibration(&settings.classify) {
        reference.excluded = vec![ExcludedSpan::new(
            "the reference's threshold calibration",
            first,
            first.saturating_add(n),
        )];
    }
    reference
}

/// Scores a recording as `request` asks. `rec` need not hold its samples:
/// when [`EvaluateRequest::needs_samples`], they are read from `blocks` (in
/// sample order: a file's [`hybrot_recording::RunSampleStream`], or
/// [`offline::recorded_blocks`] of a recording in memory) in one pass, in
/// bounded memory; otherwise `blocks` is not touched.
pub fn evaluate(
    mut rec: Recording,
    blocks: &mut dyn Iterator<Item = Result<SamplesBlock, RecordingError>>,
    request: &EvaluateRequest,
) -> Result<Evaluation, SortError> {
    let name = request.recording_name.as_str();
    let mut notices = Vec::new();
    let internal = request.internal || (request.against.is_none() && rec.truth_bursts.is_empty());
    if internal && !request.internal {
        notices.push(format!(
            "{name} has no /truth/bursts and no --against was given: internal report (no reference)"
        ));
    }
    if request.model.is_some() && request.classifier.is_none() {
        return Err(SortError::Request("--model goes with --classifier".into()));
    }
    let against = request.against.unwrap_or(Against::Truth);
    // The configuration and one pass over the samples, when something is re-run offline.
    let mut offline = if request.needs_samples() {
        let mut settings = recorded_settings(&rec, name, request.config.as_deref())?;
        if request.classifier.is_some() {
            settings
                .override_classifier(request.classifier.as_deref(), request.model.as_deref())
                .map_err(|e| SortError::Request(e.0))?;
        }
        let resort = request.classifier.is_some();
        let reference = !internal && against == Against::Threshold;
        let pass = offline::run_pass(blocks, &settings, resort, resort, reference)?;
        Some((settings, pass))
    } else {
        None
    };
    // Handed over, not copied: on a long run they are the evaluation's largest arrays.
    let (switches, onsets) = offline
        .as_mut()
        .and_then(|(_, pass)| pass.sorter.as_mut())
        .map(|s| (s.take_switches(), s.take_onsets()))
        .unwrap_or_default();
    let resorted = offline
        .as_ref()
        .and_then(|(s, pass)| Some((s, pass, pass.sorter.as_ref()?)));
    let (mut sorting, quality, why_none) = match resorted {
        Some((s, pass, sorter)) => {
            let (label, why_none) = match &s.classify.method {
                Method::Threshold => (
                    "threshold (offline)".to_string(),
                    "the threshold classifier labels samples, not windows: no feature space",
                ),
                Method::Model(m) => (
                    format!("{} {} (offline)", m.kind.name(), m.path.display()),
                    "fewer than two units labelled",
                ),
            };
            (
                sorting_of(label, switches, &onsets, pass.span),
                sorter.quality(),
                why_none.to_string(),
            )
        }
        None => (
            recorded_sorting(&rec)?,
            None,
            "re-sort with --classifier kmeans|mlp|spikes --model M for the units' silhouette"
                .into(),
        ),
    };
    // Scoring starts after the sorter's calibration and training spans: an offline
    // re-sort's are its own pipeline's (its normaliser from the recording's first
    // sample, its threshold classifier from the normaliser's end), the recorded
    // sorting's those of the run that recorded it.
    match resorted {
        Some((s, pass, _)) => {
            let threshold_sorts = s.classify.method == Method::Threshold;
            sorting.excluded = calibration_spans(
                pass.first_raw_sample,
                pass.span.0,
                calibration_lengths(s, threshold_sorts),
            );
        }
        None => recorded_spans(&rec, name, &mut sorting),
    }
    let rate = sample_rate_of(&rec);
    if internal {
        let note = quality.is_none().then_some(why_none);
        let report = internal_report(&sorting, rate, quality, note);
        return Ok(Evaluation {
            sorting,
            scored: Scored::Internal(Box::new(report)),
            notices,
        });
    }
    let reference = match (against, &offline) {
        (Against::Truth, _) => take_truth_reference(&mut rec)?,
        (Against::Threshold, Some((s, pass))) => match &pass.reference {
            Some(t) => threshold_reference(s, &t.trace.switches, pass.span),
            None => {
                return Err(SortError::Request(
                    "--against threshold: the reference did not run".into(),
                ))
            }
        },
        // needs_samples() is true for --against threshold, so the pass ran.
        (Against::Threshold, None) => {
            return Err(SortError::Request(
                "--against threshold: nothing replayed".into(),
            ))
        }
    };
    let report = evaluate_with(&sorting, &reference, rate, request.window)?;
    Ok(Evaluation {
        sorting,
        scored: Scored::Against(Box::new(report)),
        notices,
    })
}

/// The events as CSV: `neuron,onset_sample,decided_sample`, one row per event.
pub fn events_csv(events: &[BurstEventRecord]) -> String {
    let mut out = String::from("neuron,onset_sample,decided_sample\n");
    for e in events {
        out.push_str(&format!(
            "{},{},{}\n",
            e.neuron, e.onset_sample, e.decided_sample
        ));
    }
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use hybrot_recording::TrainingRecord;

    fn training(first: u64, last: Option<u64>, switched: Option<u64>) -> TrainingRecord {
        TrainingRecord {
            phase: "switched".into(),
            train_first_sample: first,
            train_last_sample: last,
            training_started_ns: None,
            trained_ns: None,
            switched_ns: None,
            switched_sample: switched,
            confidence: vec![],
            min_confidence: 0.7,
            reason: String::new(),
        }
    }

    #[test]
    fn the_live_training_span_ends_at_the_switch_or_after_its_data() {
        let mut rec = Recording::default();
        assert!(training_spans(&rec).is_empty());
        rec.training = vec![training(100, Some(400), None)];
        let span = &training_spans(&rec)[0];
        assert_eq!((span.start_sample, span.end_sample), (100, 401));
        rec.training.push(training(100, Some(400), Some(900)));
        let span = &training_spans(&rec)[0];
        assert_eq!((span.start_sample, span.end_sample), (100, 900));
    }

    #[test]
    fn a_threshold_calibration_counts_only_when_a_threshold_is_auto_and_it_sorts() {
        let settings = Settings::default();
        let auto = threshold_calibration(&settings.classify);
        let lengths = calibration_lengths(&settings, true);
        assert_eq!(lengths.threshold_samples, auto);
        assert_eq!(
            lengths.normaliser_samples,
            settings.window.front_end.calibration_samples
        );
        assert_eq!(
            calibration_lengths(&settings, false).threshold_samples,
            None
        );
    }

    #[test]
    fn a_model_without_a_classifier_is_refused_before_anything_is_read() {
        let request = EvaluateRequest {
            model: Some("m.json".into()),
            ..EvaluateRequest::default()
        };
        let err = evaluate(Recording::default(), &mut std::iter::empty(), &request).unwrap_err();
        assert!(
            err.to_string().contains("--model goes with --classifier"),
            "{err}"
        );
    }

    #[test]
    fn events_are_written_one_row_each() {
        let e = event(0, Label::Pd, 10, 12);
        assert_eq!(
            events_csv(&[e]),
            "neuron,onset_sample,decided_sample\nPD,10,12\n"
        );
    }
}
