//! `hybrot train` and `hybrot evaluate`: the offline side of spike sorting. Both
//! replay a recording's raw samples through the same normaliser and windower the
//! live window stage runs, so a model is trained on, and scored with, exactly what
//! the live classify stage would see.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use hybrot_algo::Label;
use hybrot_analysis::evaluate::{
    evaluate as score, label_of, sample_rate_of, switches, truth_reference, Sorting,
};
use hybrot_config::{ModelKind, ModelMethod, Settings};
use hybrot_recording::{BurstEventRecord, Recording, TraceRecord};
use hybrot_sorting::frontend::{window_labels_from_samples, window_labels_from_truth, Replayed};
use hybrot_sorting::kmeans::FeatureSet;
use hybrot_sorting::mlp::MlpOptions;
use hybrot_sorting::offline;
use hybrot_sorting::pipeline::pipeline_signature;
use hybrot_sorting::train::{OfflineSort, Progress, SorterKind, TrainOptions, TrainingData};
use indicatif::{ProgressBar, ProgressStyle};

/// Ground-truth spikes label a window when within this of its peak.
const TRUTH_TOLERANCE_S: f64 = 0.0005;

/// A sorter `hybrot train` can fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum TrainedSorter {
    Kmeans,
    Mlp,
    /// The spike-level sorter (detection, PCA, Gaussian mixture; no labels).
    Spikes,
}

/// Where training labels come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum LabelSource {
    Threshold,
    Truth,
    None,
}

impl LabelSource {
    fn name(self) -> &'static str {
        match self {
            Self::Threshold => "threshold",
            Self::Truth => "truth",
            Self::None => "none",
        }
    }
}

/// k-means feature set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum FeatureChoice {
    Log,
    Thesis,
}

#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// Recording to train on (needs /acq/samples).
    #[arg(long)]
    pub(crate) from: PathBuf,
    /// kmeans (hand features) or mlp (encoder + MLP).
    #[arg(long, value_enum)]
    pub(crate) classifier: TrainedSorter,
    /// Window labels: threshold (the two-electrode classifier, as in the thesis),
    /// truth (a synthetic card's ground truth; for the spike sorter each lvn unit
    /// is mapped to the neuron most of its spikes are) or none (one electrode,
    /// neurons found from firing order, silences and amplitude).
    #[arg(long, value_enum, default_value = "none")]
    pub(crate) labels: LabelSource,
    /// Where to write the model (JSON).
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// Pipeline configuration [default: the one recorded in the file].
    #[arg(long)]
    pub(crate) config: Option<PathBuf>,
    /// k-means features: log (ln energy, ln amplitude) or thesis (energy,
    /// amplitude, prevailing frequency).
    #[arg(long, value_enum, default_value = "log")]
    features: FeatureChoice,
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
    pub(crate) seed: u64,
    /// Lowest class-map confidence accepted without --accept-low-confidence
    /// (per neuron for the spike sorter).
    #[arg(long, default_value_t = crate::train_checks::DEFAULT_MIN_CONFIDENCE)]
    pub(crate) min_confidence: f64,
    /// Write the model even when the class map's confidence is below
    /// --min-confidence (the command then exits 0).
    #[arg(long)]
    pub(crate) accept_low_confidence: bool,
    /// Set classes by hand: "3=PY,5=noise" (class index = unit for the spike
    /// sorter, cluster for k-means; `hybrot train` prints them).
    #[arg(long, value_name = "CLASS=NEURON,...")]
    pub(crate) map: Option<String>,
    /// Picture of the units (spike sorter) [default: the model's path with .png].
    #[arg(long)]
    pub(crate) picture: Option<PathBuf>,
    /// The spike sorter's electrode roles, one per recorded channel:
    /// "lvn,pdn,unused" (lvn, pdn, pyn, pd-intracellular or unused)
    /// [default: the configuration's [classify.spikes] roles].
    #[arg(long, value_name = "ROLE,...")]
    pub(crate) roles: Option<String>,
}

/// The pipeline the recording was made with, or the one given.
pub(crate) fn settings_for(
    rec: &Recording,
    file: &Path,
    config: Option<&Path>,
) -> anyhow::Result<Settings> {
    if let Some(c) = config {
        return Ok(hybrot_config::load_for_analysis(c)?);
    }
    let info = rec
        .run_info
        .as_ref()
        .with_context(|| format!("{} has no /run/info; pass --config", file.display()))?;
    hybrot_config::parse_for_analysis(&info.config_toml, &info.config_file).with_context(|| {
        format!(
            "the configuration recorded in {} does not load here; pass --config",
            file.display()
        )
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

/// An offline sort as the evaluation's events.
pub(crate) fn sorting_of(name: String, sort: &OfflineSort, replayed: &Replayed) -> Sorting {
    Sorting {
        name,
        switches: switches(sort.labels.iter().copied()),
        events: sort
            .onsets
            .iter()
            .enumerate()
            .map(|(i, o)| event(i, o.neuron, o.onset_sample, o.decided_sample))
            .collect(),
        first_sample: replayed.samples[0],
        last_sample: *replayed.samples.last().unwrap_or(&0),
        excluded: Vec::new(),
        notes: Vec::new(),
    }
}

fn bar_style() -> ProgressStyle {
    ProgressStyle::with_template("{prefix:>12} [{bar:30}] {pos}/{len} epochs {msg}")
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> ")
}

/// The training recording re-sorted with the new model, when it has truth: a
/// sanity check, not an accuracy figure (use another recording for that).
pub(crate) fn report_on_training_recording(
    rec: &Recording,
    replayed: &Replayed,
    settings: &Settings,
    method: &ModelMethod,
) -> anyhow::Result<()> {
    if rec.truth_bursts.is_empty() {
        return Ok(());
    }
    let sorting = sorting_of(
        format!(
            "{} {} (training recording)",
            method.kind.name(),
            method.path.display()
        ),
        &offline::sort_model(replayed, settings, method)?,
        replayed,
    );
    if let Ok(r) = score(&sorting, &truth_reference(rec)?, sample_rate_of(rec)) {
        println!(
            "on the training recording: mean Jaccard {:.1} % before the FSM, {:.1} % after",
            100.0 * r.before_fsm.mean.unwrap_or(0.0),
            100.0 * r.after_fsm.mean.unwrap_or(0.0)
        );
    }
    Ok(())
}

pub fn train(args: &TrainArgs) -> anyhow::Result<ExitCode> {
    let kind = match args.classifier {
        TrainedSorter::Kmeans => SorterKind::Kmeans,
        TrainedSorter::Mlp => SorterKind::Mlp,
        TrainedSorter::Spikes => return crate::train_checks::train_spikes(args),
    };
    let features = match args.features {
        FeatureChoice::Log => FeatureSet::Log,
        FeatureChoice::Thesis => FeatureSet::Thesis,
    };
    let rec = crate::read_with_warning(&args.from)?;
    let settings = settings_for(&rec, &args.from, args.config.as_deref())?;
    let replayed = offline::front_end_of(&rec, &settings)?;
    let windows = &replayed.windows;
    let labels: Option<Vec<Label>> = match args.labels {
        LabelSource::None => None,
        LabelSource::Truth => {
            if rec.truth_spikes.is_empty() {
                anyhow::bail!(
                    "--labels truth: {} has no /truth/spikes (only synthetic cards record them)",
                    args.from.display()
                );
            }
            let mut spikes: Vec<(Label, u64)> = rec
                .truth_spikes
                .iter()
                .map(|s| (label_of(&s.neuron), s.sample))
                .collect();
            spikes.sort_by_key(|s| s.1);
            let tol = (TRUTH_TOLERANCE_S * settings.pipeline.sample_rate_hz).round() as u64;
            Some(window_labels_from_truth(windows, &spikes, tol))
        }
        LabelSource::Threshold => {
            let per_sample = offline::threshold_labels(&replayed, &settings)?;
            Some(window_labels_from_samples(
                windows,
                &replayed.samples,
                &per_sample,
            ))
        }
    };
    eprintln!(
        "hybrot: {} windows of {} samples from {} ({:.1} s after calibration), labels: {}",
        windows.len(),
        windows.window_len,
        args.from.display(),
        replayed.samples.len() as f64 / settings.pipeline.sample_rate_hz,
        args.labels.name()
    );
    let opts = TrainOptions {
        kind,
        clusters: args.clusters,
        features,
        mlp: MlpOptions {
            max_epochs: args.epochs,
            patience: args.patience,
            seed: args.seed,
            ..MlpOptions::default()
        },
    };
    let data = TrainingData {
        windows,
        signature: pipeline_signature(&settings),
        labels: labels.as_deref(),
        label_source: args.labels.name().to_string(),
        recording: args.from.display().to_string(),
    };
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
    let (mut model, report) = hybrot_sorting::train::train(&data, &opts, &mut progress)?;
    if let Some(b) = bar {
        b.finish();
    }
    if kind == SorterKind::Mlp && args.map.is_some() {
        anyhow::bail!("--map sets k-means clusters or spike units; the MLP's classes are fixed");
    }
    crate::train_checks::apply_map(&mut model, args.map.as_deref())?;
    println!(
        "classes ({} sorter): {}",
        model.kind(),
        model
            .classes
            .iter()
            .enumerate()
            .map(|(i, c)| format!("{i}={c}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    println!(
        "class map confidence: {:.2} (labels: {})",
        report.mapping.confidence,
        args.labels.name()
    );
    for note in &model.training.mapping_notes {
        println!("  {note}");
    }
    if let Some(code) = crate::train_checks::refuse_low_confidence(&model, args) {
        return Ok(code);
    }
    model.save(&args.out)?;
    println!("model: {} ({} sorter)", args.out.display(), model.kind());
    let method = ModelMethod {
        kind: if kind == SorterKind::Kmeans {
            ModelKind::Kmeans
        } else {
            ModelKind::Mlp
        },
        path: args.out.clone(),
    };
    report_on_training_recording(&rec, &replayed, &settings, &method)?;
    Ok(ExitCode::SUCCESS)
}
