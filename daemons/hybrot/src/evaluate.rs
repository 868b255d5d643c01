//! `hybrot evaluate`: a sorting (the recorded one, or an offline re-sort through the
//! stages' own code) scored against a reference (the synthetic card's truth or the
//! two-electrode threshold classifier), with the FSM's events matched one-to-one to
//! the reference's bursts inside a stated window; or, without a reference, the
//! internal report (order, periods, burst durations, the units' silhouette).

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use hybrot_algo::Label;
use hybrot_analysis::cluster::{unit_silhouette, ClusterQuality};
use hybrot_analysis::evaluate::{
    calibration_spans, evaluate_with, internal_report, recorded_sorting, reference_from_switches,
    render_internal, sample_rate_of, switches, truth_reference, CalibrationLengths, ExcludedSpan,
    MatchWindow, Reference, Sorting, MATCH_AFTER_MS, MATCH_BEFORE_MS,
};
use hybrot_config::{Method, ModelKind, Settings, ThresholdLevel};
use hybrot_recording::{BurstEventRecord, Recording};
use hybrot_runtime::ClassifierChoice;
use hybrot_sorting::frontend::Replayed;
use hybrot_sorting::kmeans::{window_features, FeatureSet};
use hybrot_sorting::offline;
use hybrot_sorting::train::OfflineSort;

use crate::sorting::{settings_for, sorting_of};

/// What `hybrot evaluate` scores against.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Against {
    Truth,
    Threshold,
}

#[derive(Debug, clap::Args)]
pub struct EvaluateArgs {
    file: PathBuf,
    /// The reference: truth (the synthetic card's ground truth) or threshold (the
    /// two-electrode threshold classifier run over the recording) [default: truth;
    /// without /truth/bursts in the recording, the internal report].
    #[arg(long, value_enum, conflicts_with = "internal")]
    against: Option<Against>,
    /// No reference: what the FSM's events and the sorter's clusters show (order,
    /// period, burst durations, silhouette), for unlabelled recordings.
    #[arg(long)]
    internal: bool,
    /// Re-sort the recording offline with this classifier instead of scoring the
    /// labels and events it holds.
    #[arg(long, value_enum)]
    classifier: Option<ClassifierChoice>,
    /// Model for --classifier kmeans / mlp.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Pipeline configuration [default: the one recorded in the file].
    #[arg(long)]
    config: Option<PathBuf>,
    /// An event matches a reference burst when its onset is at most this long
    /// before the burst's onset (ms).
    #[arg(long, default_value_t = MATCH_BEFORE_MS, value_parser = non_negative_ms)]
    match_before_ms: f64,
    /// ...and at most this long after it (ms).
    #[arg(long, default_value_t = MATCH_AFTER_MS, value_parser = non_negative_ms)]
    match_after_ms: f64,
    /// Write every event of the evaluated sorting to this CSV
    /// (neuron,onset_sample,decided_sample; overwritten if present).
    #[arg(long, value_name = "OUT.csv")]
    events: Option<PathBuf>,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
}

fn non_negative_ms(text: &str) -> Result<f64, String> {
    let v: f64 = text
        .trim()
        .parse()
        .map_err(|_| format!("expected a number of ms, found {text:?}"))?;
    if v.is_finite() && (0.0..=1e6).contains(&v) {
        Ok(v)
    } else {
        Err(format!(
            "expected a finite number of ms, 0 to 1e6, found {text}"
        ))
    }
}

/// What the features of the silhouette are.
const WINDOW_FEATURES: &str = "windows: ln energy, ln peak amplitude";
const SPIKE_FEATURES: &str = "lvn spikes: the spike sorter's principal components";

/// Cluster quality of a window sorter: its windows' (ln energy, ln peak amplitude),
/// labelled as it labelled them. Another sorter with its own feature space would
/// give [`unit_silhouette`] its features instead.
fn window_cluster_quality(
    replayed: &Replayed,
    sort: &OfflineSort,
) -> anyhow::Result<Option<ClusterQuality>> {
    let features: Vec<[f32; 2]> = window_features(&replayed.windows, FeatureSet::Log)?
        .into_iter()
        .map(|f| [f[0], f[1]])
        .collect();
    let labels: Vec<Label> = sort.labels.iter().map(|&(_, l)| l).collect();
    anyhow::ensure!(
        features.len() == labels.len(),
        "{} windows but {} window labels",
        features.len(),
        labels.len()
    );
    Ok(unit_silhouette(WINDOW_FEATURES, &features, &labels))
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

fn write_events(path: &Path, events: &[BurstEventRecord]) -> anyhow::Result<()> {
    let mut f = std::fs::File::create(path)
        .with_context(|| format!("cannot write the events to {}", path.display()))?;
    f.write_all(events_csv(events).as_bytes())
        .and_then(|()| f.sync_all())
        .with_context(|| format!("cannot write the events to {}", path.display()))
}

/// The sorting to evaluate, and its cluster quality (or why there is none).
type Sorted = (Sorting, Option<ClusterQuality>, String);

fn resort(settings: &Settings, replayed: &Replayed) -> anyhow::Result<Sorted> {
    Ok(match &settings.classify.method {
        Method::Threshold => (
            sorting_of(
                "threshold (offline)".into(),
                &offline::sort_threshold(replayed, settings)?,
                replayed,
            ),
            None,
            "the threshold classifier labels samples, not windows: no feature space".into(),
        ),
        Method::Model(m) => {
            let sort = offline::sort_model(replayed, settings, m)?;
            let quality = if m.kind == ModelKind::Spikes {
                let (features, labels) = offline::spike_features(replayed, settings, m)?;
                unit_silhouette(SPIKE_FEATURES, &features, &labels)
            } else {
                window_cluster_quality(replayed, &sort)?
            };
            (
                sorting_of(
                    format!("{} {} (offline)", m.kind.name(), m.path.display()),
                    &sort,
                    replayed,
                ),
                quality,
                "fewer than two units labelled".into(),
            )
        }
    })
}

/// The threshold classifier's calibration span under `settings` (samples), when a
/// threshold is `"auto"`: it labels noise over that span.
fn threshold_calibration(settings: &Settings) -> Option<u64> {
    let t = settings.classify.threshold.as_ref()?;
    let auto = matches!(t.threshold_lp, ThresholdLevel::Auto)
        || matches!(t.threshold_pd, ThresholdLevel::Auto);
    auto.then_some(t.calibration_samples as u64)
}

/// The calibration lengths of a pipeline whose sorter is the threshold classifier
/// or not.
fn lengths(settings: &Settings, threshold_sorts: bool) -> CalibrationLengths {
    CalibrationLengths {
        normaliser_samples: settings.window.calibration_samples,
        threshold_samples: threshold_sorts
            .then(|| threshold_calibration(settings))
            .flatten(),
    }
}

/// The live training's span (`hybrot up --train-for`, its `/classify/training`
/// records): from its first training sample to the first sample the trained
/// sorter labelled, or, before a switch, to the end of its training data. No
/// label comes before the switch, so without this span those seconds would
/// count as missed bursts.
fn training_spans(rec: &Recording) -> Vec<ExcludedSpan> {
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
fn run_start(rec: &Recording) -> Option<u64> {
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
fn recorded_spans(rec: &Recording, file: &Path, sorting: &mut Sorting) {
    let settings = match crate::sorting::settings_for(rec, file, None) {
        Ok(s) => s,
        Err(e) => {
            sorting.notes.push(format!(
                "{e:#}: the calibration spans are unknown, so scoring starts at the \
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
    let lengths = lengths(&settings, threshold_sorts);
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

pub fn evaluate(args: &EvaluateArgs) -> anyhow::Result<ExitCode> {
    let needs_replay = args.classifier.is_some() || args.against == Some(Against::Threshold);
    // Scoring the recorded sorting needs no samples (an hour of them decoded is
    // hundreds of MB): they are read only to re-sort.
    let rec = if needs_replay {
        crate::read_with_warning(&args.file)?
    } else {
        crate::read_without_samples(&args.file)?
    };
    let rate = sample_rate_of(&rec);
    let context = || format!("evaluating {}", args.file.display());
    // The internal report when asked, or when nothing was asked of a recording
    // without ground truth.
    let internal = args.internal || (args.against.is_none() && rec.truth_bursts.is_empty());
    if internal && !args.internal {
        eprintln!(
            "hybrot: {} has no /truth/bursts and no --against was given: internal report (no reference)",
            args.file.display()
        );
    }
    // The configuration and the replayed samples, when something is re-run offline.
    let offline = if needs_replay {
        let mut settings = settings_for(&rec, &args.file, args.config.as_deref())?;
        if args.classifier.is_some() {
            settings.override_classifier(
                args.classifier.map(ClassifierChoice::name),
                args.model.as_deref(),
            )?;
        } else if args.model.is_some() {
            anyhow::bail!("--model goes with --classifier");
        }
        let replayed = offline::front_end_of(&rec, &settings)?;
        Some((settings, replayed))
    } else {
        if args.model.is_some() {
            anyhow::bail!("--model goes with --classifier");
        }
        None
    };
    let (mut sorting, quality, why_none) = match (&args.classifier, &offline) {
        (Some(_), Some((s, r))) => resort(s, r)?,
        _ => (
            recorded_sorting(&rec).with_context(context)?,
            None,
            "re-sort with --classifier kmeans|mlp|spikes --model M for the units' silhouette"
                .into(),
        ),
    };
    // Scoring starts after the sorter's calibration and training spans: an offline
    // re-sort's are its own pipeline's (its normaliser from the recording's first
    // sample, its threshold classifier from the normaliser's end), the recorded
    // sorting's those of the run that recorded it.
    match (&args.classifier, &offline) {
        (Some(_), Some((s, r))) => {
            let threshold_sorts = s.classify.method == Method::Threshold;
            let first = r.samples.first().copied().unwrap_or(sorting.first_sample);
            let start = run_start(&rec).unwrap_or(0);
            sorting.excluded = calibration_spans(start, first, lengths(s, threshold_sorts));
        }
        _ => recorded_spans(&rec, &args.file, &mut sorting),
    }
    if let Some(path) = &args.events {
        write_events(path, &sorting.events)?;
    }
    if internal {
        let note = quality.is_none().then_some(why_none);
        let report = internal_report(&sorting, rate, quality, note);
        if args.json {
            println!("{}", serde_json::to_string_pretty(&report)?);
        } else {
            print!("{}", render_internal(&report));
        }
        return Ok(ExitCode::SUCCESS);
    }
    let reference: Reference = match (args.against.unwrap_or(Against::Truth), &offline) {
        (Against::Truth, _) => truth_reference(&rec).with_context(context)?,
        (Against::Threshold, Some((s, r))) => {
            let labels = offline::threshold_labels(r, s)?;
            let sw = switches(r.samples.iter().copied().zip(labels));
            let mut reference =
                reference_from_switches("threshold", &sw, *r.samples.last().unwrap_or(&0));
            // The reference labels noise over its own calibration span.
            if let (Some(n), Some(&first)) = (threshold_calibration(s), r.samples.first()) {
                reference.excluded = vec![ExcludedSpan::new(
                    "the reference's threshold calibration",
                    first,
                    first.saturating_add(n),
                )];
            }
            reference
        }
        // needs_replay is true for --against threshold, so the replay exists.
        (Against::Threshold, None) => anyhow::bail!("--against threshold: nothing replayed"),
    };
    let window = MatchWindow {
        before_ms: args.match_before_ms,
        after_ms: args.match_after_ms,
    };
    let report = evaluate_with(&sorting, &reference, rate, window).with_context(context)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", hybrot_analysis::render_evaluation(&report));
    }
    Ok(ExitCode::SUCCESS)
}
