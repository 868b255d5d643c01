//! `hybrot replay REC.mcap`: a recording through the stage processes.
//!
//! The recording's samples take the card's place in `hybrot-acquire`; every
//! other stage is the live one, unchanged, on the sample clock and with
//! blocking delivery (runtime::replay). The output is a new recording that
//! names its source and says it is open loop; its `/acq/samples` times are
//! when the replay emitted each block, so their span is the throughput.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use hybrot_config::Policy;
use hybrot_ipc_schema::Stage;
use hybrot_runtime::replay::ReplaySpeed;
use hybrot_runtime::restart::RestartPolicy;
use hybrot_runtime::{ClassifierChoice, SampleClock};

use crate::{BadInput, ClassifierArgs};
use hybrot_runtime::plan::ReplayLaunch;

#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// The recording to replay (a Hybrot recording or an imported one).
    pub file: PathBuf,
    /// Pace: 1 as recorded, N for N× faster, `max` as fast as the pipeline goes.
    #[arg(long, default_value = "1")]
    pub speed: ReplaySpeed,
    /// Pipeline configuration [default: config/sim.toml]; its channels must be
    /// in the recording, at its sample rate. Its card is not used.
    #[arg(long)]
    pub config: Option<PathBuf>,
    #[command(flatten)]
    pub classifier: ClassifierArgs,
    /// Where to write the replay's recording [default: <FILE>.replay-<time>.mcap].
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Overwrite the output recording if it exists.
    #[arg(long)]
    pub force: bool,
    /// Reaction-time budget for the summary, ms.
    #[arg(long, default_value_t = 250.0, value_parser = crate::positive_finite)]
    pub budget_ms: f64,
}

fn default_output(file: &Path) -> PathBuf {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let stem = file
        .file_stem()
        .map_or_else(|| "recording".into(), |s| s.to_string_lossy().into_owned());
    file.with_file_name(format!("{stem}.replay-{secs}.mcap"))
}

pub fn replay(args: &ReplayArgs) -> anyhow::Result<ExitCode> {
    let config = crate::resolve_config(args.config.clone(), "sim.toml")?;
    let mut settings = hybrot_config::load(&config)?;
    let extra_args = args.classifier.stage_args()?;
    settings.override_classifier(
        args.classifier.classifier.map(ClassifierChoice::name),
        args.classifier.model.as_deref(),
    )?;
    if let hybrot_config::Method::Model(m) = &settings.classify.method {
        hybrot_sorting::pipeline::check_model(&settings, m)?;
    }
    let file = std::fs::canonicalize(&args.file)
        .map_err(|e| BadInput(format!("{}: {e}", args.file.display())))?;
    // Checked here, before any stage starts: the file is a recording this
    // configuration can be fed (acquisition checks the same again).
    let origin = {
        // The first look streams the small topics and the first sample block
        // only; acquisition streams the samples again as it feeds them.
        let source = hybrot_cards::replay::ReplaySource::open(
            &file,
            &settings.pipeline.channels,
            settings.pipeline.sample_rate_hz,
        )
        .map_err(|e| BadInput(format!("{}: {e}", file.display())))?;
        for d in source.damage() {
            eprintln!("hybrot: {d}");
        }
        eprintln!(
            "hybrot: replaying {} at speed {}",
            file.display(),
            args.speed
        );
        source.next_sample().unwrap_or(0)
    };
    let record = args.record.clone().unwrap_or_else(|| default_output(&file));
    if std::fs::canonicalize(&record).is_ok_and(|r| r == file) {
        return Err(BadInput("--record names the recording being replayed".into()).into());
    }
    crate::claim_recording(&record, args.force)?;
    let mut stages = vec![Stage::Record, Stage::Inject];
    if !matches!(settings.control.policy, Policy::Passthrough(_)) {
        stages.extend([Stage::Control, Stage::Fsm, Stage::Classify, Stage::Window]);
    }
    stages.push(Stage::Acquire);
    let replay = ReplayLaunch {
        file: file.clone(),
        speed: args.speed.to_string(),
        clock: SampleClock {
            origin_sample: origin,
            period_ns: settings.pipeline.sample_period_ns().max(1),
        },
    };
    // A replay is not an experiment: a stage that dies ends it (its output
    // would have a hole). A stage held up by back-pressure sends no health
    // report while it waits (at `max` the slowest stage sets everyone's
    // pace), so only a long silence counts as hung.
    let policy = RestartPolicy {
        enabled: false,
        hung_after_ns: 30_000_000_000,
        ..RestartPolicy::default()
    };
    let started = std::time::Instant::now();
    let failures = crate::run_pipeline(
        &stages,
        &config,
        &record,
        None,
        &extra_args,
        policy,
        Some(replay),
    )?;
    let wall_s = started.elapsed().as_secs_f64();
    let crate::analyse::StreamedLatency {
        report,
        samples,
        acquired_ns,
        ..
    } = crate::analyse::streamed_latency(&record, args.budget_ms)
        .with_context(|| format!("reading back {}", record.display()))?;
    println!("{}", hybrot_analysis::render_text(&report));
    let span_s = acquired_ns.map_or(0.0, |(a, b)| b.saturating_sub(a) as f64 / 1e9);
    let recorded_s = samples as f64 / settings.pipeline.sample_rate_hz;
    println!(
        "replay: {samples} samples ({recorded_s:.1} s of recording) through the pipeline in \
         {span_s:.2} s ({:.0}x real time); {wall_s:.1} s with start-up and shut-down",
        if span_s > 0.0 {
            recorded_s / span_s
        } else {
            0.0
        }
    );
    println!(
        "recording: {} (open loop, replay of {})",
        record.display(),
        file.display()
    );
    crate::report_failures(&failures)
}
