//! `hybrot train`: the flags, a call to [`hybrot_sorting::training`], and what it
//! prints and writes (the evidence, the picture, the model). Every rule is the
//! library's.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use hybrot_sorting::class_map::{parse_map, parse_roles};
use hybrot_sorting::kmeans::FeatureSet;
use hybrot_sorting::mlp::MlpOptions;
use hybrot_sorting::scoring::recorded_settings;
use hybrot_sorting::spike_report::{format_confidences, DEFAULT_MIN_CONFIDENCE};
use hybrot_sorting::train::Progress;
use hybrot_sorting::training::{
    Decision, LabelSource, SorterChoice, TrainOutcome, TrainRequest, TrainingRun,
};
use indicatif::{ProgressBar, ProgressStyle};

/// Exit status of a refused model.
const LOW_CONFIDENCE_EXIT: u8 = 3;

#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// Recording to train on (needs /acq/samples).
    #[arg(long)]
    from: PathBuf,
    /// kmeans (hand features), mlp (encoder + MLP) or spikes (the spike sorter).
    #[arg(long, value_enum)]
    classifier: SorterChoice,
    /// Window labels: threshold (the two-electrode classifier, as in the thesis),
    /// truth (a synthetic card's ground truth; for the spike sorter each lvn unit
    /// is mapped to the neuron most of its spikes are) or none (one electrode,
    /// neurons found from firing order, silences and amplitude).
    #[arg(long, value_enum, default_value = "none")]
    labels: LabelSource,
    /// Where to write the model (JSON).
    #[arg(long)]
    out: PathBuf,
    /// Pipeline configuration [default: the one recorded in the file].
    #[arg(long)]
    config: Option<PathBuf>,
    /// k-means features: log (ln energy, ln amplitude) or thesis (energy,
    /// amplitude, prevailing frequency).
    #[arg(long, value_enum, default_value = "log")]
    features: FeatureSet,
    /// k-means clusters (k = 4: LP, PY, PD, noise).
    #[arg(long, default_value_t = 4)]
    clusters: usize,
    /// Most epochs per network (autoencoder, then classifier).
    #[arg(long, default_value_t = MlpOptions::default().max_epochs)]
    epochs: usize,
    /// Epochs without improvement before early stopping.
    #[arg(long, default_value_t = MlpOptions::default().patience)]
    patience: usize,
    /// Seed of the network's initial weights and batch order.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Lowest class-map confidence accepted without --accept-low-confidence
    /// (per neuron for the spike sorter).
    #[arg(long, default_value_t = DEFAULT_MIN_CONFIDENCE)]
    min_confidence: f64,
    /// Write the model even when the class map's confidence is below
    /// --min-confidence (the command then exits 0).
    #[arg(long)]
    accept_low_confidence: bool,
    /// Set classes by hand: "3=PY,5=noise" (class index = unit for the spike
    /// sorter, cluster for k-means; `hybrot train` prints them).
    #[arg(long, value_name = "CLASS=NEURON,...")]
    map: Option<String>,
    /// Picture of the units (spike sorter) [default: the model's path with .png].
    #[arg(long)]
    picture: Option<PathBuf>,
    /// The spike sorter's electrode roles, one per recorded channel:
    /// "lvn,pdn,unused" (lvn, pdn, pyn, pd-intracellular or unused)
    /// [default: the configuration's [classify.spikes] roles].
    #[arg(long, value_name = "ROLE,...")]
    roles: Option<String>,
    /// Train on at most this many seconds after the normaliser's calibration;
    /// the rest of the recording is not read. Memory grows with it: about
    /// 0.25 MB per second of 4 channels (samples, z-scores and windows).
    #[arg(long, default_value_t = DEFAULT_TRAIN_SECONDS, value_parser = crate::positive_finite)]
    train_seconds: f64,
}

/// The default training span, s: ten minutes, far more than any of the
/// shipped figures trained on, and a bounded memory for any recording.
const DEFAULT_TRAIN_SECONDS: f64 = 600.0;

fn bar_style() -> ProgressStyle {
    ProgressStyle::with_template("{prefix:>12} [{bar:30}] {pos}/{len} epochs {msg}")
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> ")
}

/// Prints the confidence and the decision; the exit code when the model must
/// not be written.
fn announce(outcome: &TrainOutcome, args: &TrainArgs) -> Option<ExitCode> {
    println!(
        "confidence per neuron: {}",
        format_confidences(&outcome.confidence)
    );
    let low = match &outcome.decision {
        Decision::Confident => return None,
        Decision::SetByHand(overrides) => {
            println!(
                "classes set by hand ({}): the confidence above is the automatic map's; checking the result is yours",
                overrides.join(", ")
            );
            return None;
        }
        Decision::AcceptedLow(low) | Decision::Refused(low) => low,
    };
    eprintln!();
    eprintln!(
        "hybrot: LOW CONFIDENCE: {} below {:.2}. The class map is probably wrong; read the evidence above{}.",
        low.iter()
            .map(|(n, c)| format!("{n} at {c:.2}"))
            .collect::<Vec<_>>()
            .join(", "),
        args.min_confidence,
        if outcome.picture.is_some() {
            " and look at the picture"
        } else {
            ""
        }
    );
    if outcome.decision.writes_model() {
        eprintln!("hybrot: written anyway (--accept-low-confidence).");
        None
    } else {
        eprintln!(
            "hybrot: model NOT written. Correct the map with --map CLASS=NEURON,..., train on a longer or cleaner span, or pass --accept-low-confidence."
        );
        Some(ExitCode::from(LOW_CONFIDENCE_EXIT))
    }
}

pub fn train(args: &TrainArgs) -> anyhow::Result<ExitCode> {
    // Every topic but the samples and the truth spikes in memory; the samples
    // streamed up to the training span's end, and with --labels truth only the
    // spikes before it (a 12-hour simulation holds two million).
    let mut rec = crate::read::read_without_samples_or_spikes(&args.from)?;
    let mut blocks = hybrot_recording::RunSampleStream::open(&args.from)
        .with_context(|| format!("reading {}", args.from.display()))?
        .peekable();
    let name = args.from.display().to_string();
    let settings = recorded_settings(&rec, &name, args.config.as_deref())?;
    if args.labels == LabelSource::Truth {
        let first_sample = match blocks.peek() {
            Some(Ok(b)) => b.first_sample,
            _ => 0,
        };
        // The span trained on, and a second beyond it for the windows and the
        // truth's matching tolerance at its end.
        let span = settings.window.front_end.calibration_samples as f64
            + (args.train_seconds + 1.0) * settings.pipeline.sample_rate_hz;
        let below = first_sample.saturating_add(span.ceil() as u64);
        rec.truth_spikes = hybrot_recording::read_run_truth_spikes(&args.from, below)
            .with_context(|| format!("reading {}", args.from.display()))?;
    }
    let request = TrainRequest {
        recording_name: name,
        sorter: args.classifier,
        labels: args.labels,
        features: args.features,
        clusters: args.clusters,
        mlp: MlpOptions {
            max_epochs: args.epochs,
            patience: args.patience,
            seed: args.seed,
            ..MlpOptions::default()
        },
        // Class numbers are checked against the trained model.
        map: match args.map.as_deref() {
            Some(text) => parse_map(text, usize::MAX)?,
            None => Vec::new(),
        },
        roles: match args.roles.as_deref() {
            Some(text) => Some(parse_roles(text, settings.pipeline.channels.len())?),
            None => None,
        },
        min_confidence: args.min_confidence,
        accept_low_confidence: args.accept_low_confidence,
        max_seconds: Some(args.train_seconds),
    };
    let run = TrainingRun::prepare(&rec, &mut blocks, &settings, request)?;
    eprintln!("hybrot: {}", run.summary());
    let mut bar: Option<ProgressBar> = None;
    let mut progress = |p: Progress| match p {
        Progress::Step(name) => eprintln!("hybrot: {name}"),
        Progress::Epoch(e) => {
            let b = bar.get_or_insert_with(|| {
                let b = ProgressBar::new(e.max_epochs as u64).with_style(bar_style());
                b.set_prefix(e.phase);
                b
            });
            if b.prefix() != e.phase {
                b.finish();
                *b = ProgressBar::new(e.max_epochs as u64).with_style(bar_style());
                b.set_prefix(e.phase);
            }
            b.set_position(e.epoch as u64);
            b.set_message(format!(
                "loss {:.4} (validation {:.4})",
                e.train_loss, e.validation_loss
            ));
        }
    };
    let outcome = run.train(&mut progress)?;
    if let Some(b) = bar {
        b.finish();
    }
    for line in &outcome.evidence {
        println!("{line}");
    }
    if let Some(png) = &outcome.picture {
        let picture = args
            .picture
            .clone()
            .unwrap_or_else(|| args.out.with_extension("png"));
        std::fs::write(&picture, png).with_context(|| format!("writing {}", picture.display()))?;
        println!("picture: {}", picture.display());
    }
    if let Some(code) = announce(&outcome, args) {
        return Ok(code);
    }
    outcome.model.save(&args.out)?;
    println!(
        "model: {} ({} sorter)",
        args.out.display(),
        outcome.model.kind()
    );
    if let Some(s) = run.score_on_training_recording(&args.out)? {
        println!(
            "on the training recording: mean Jaccard {:.1} % before the FSM, {:.1} % after",
            100.0 * s.before_fsm,
            100.0 * s.after_fsm
        );
    }
    Ok(ExitCode::SUCCESS)
}
