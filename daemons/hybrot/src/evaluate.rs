//! `hybrot evaluate`: the flags, a call to [`hybrot_sorting::scoring::evaluate`],
//! and the report printed (text or JSON) and the events written (CSV). Which
//! sorting is scored, against what and from where is the library's.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use hybrot_analysis::evaluate::{render_internal, MatchWindow, MATCH_AFTER_MS, MATCH_BEFORE_MS};
use hybrot_recording::BurstEventRecord;
use hybrot_runtime::ClassifierChoice;
use hybrot_sorting::scoring::{events_csv, Against, EvaluateRequest, Scored};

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

fn write_events(path: &Path, events: &[BurstEventRecord]) -> anyhow::Result<()> {
    let mut f = std::fs::File::create(path)
        .with_context(|| format!("cannot write the events to {}", path.display()))?;
    f.write_all(events_csv(events).as_bytes())
        .and_then(|()| f.sync_all())
        .with_context(|| format!("cannot write the events to {}", path.display()))
}

pub fn evaluate(args: &EvaluateArgs) -> anyhow::Result<ExitCode> {
    let request = EvaluateRequest {
        recording_name: args.file.display().to_string(),
        against: args.against,
        internal: args.internal,
        classifier: args
            .classifier
            .map(|c| ClassifierChoice::name(c).to_string()),
        model: args.model.clone(),
        config: args.config.clone(),
        window: MatchWindow {
            before_ms: args.match_before_ms,
            after_ms: args.match_after_ms,
        },
    };
    // Every topic but the samples and truth spikes in memory; the samples, when a re-sort or the
    // threshold reference needs them, streamed once through the offline pass.
    let rec = crate::read::read_without_samples_or_spikes(&args.file)?;
    let mut blocks = hybrot_recording::RunSampleStream::open(&args.file)
        .with_context(|| format!("reading {}", args.file.display()))?;
    let evaluation = hybrot_sorting::scoring::evaluate(rec, &mut blocks, &request)
        .with_context(|| format!("evaluating {}", args.file.display()))?;
    for notice in &evaluation.notices {
        eprintln!("hybrot: {notice}");
    }
    if let Some(path) = &args.events {
        write_events(path, &evaluation.sorting.events)?;
    }
    match &evaluation.scored {
        Scored::Internal(report) if args.json => {
            println!("{}", serde_json::to_string_pretty(report)?)
        }
        Scored::Internal(report) => print!("{}", render_internal(report)),
        Scored::Against(report) if args.json => {
            println!("{}", serde_json::to_string_pretty(report)?)
        }
        Scored::Against(report) => print!("{}", hybrot_analysis::render_evaluation(report)),
    }
    Ok(ExitCode::SUCCESS)
}
