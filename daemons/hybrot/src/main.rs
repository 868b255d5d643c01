//! `hybrot`: the user's command line.
//!
//! - `hybrot up`: runs the whole closed loop (every stage its own process),
//!   shows a live status line, stops cleanly, prints the latency summary
//!   (`--train-for SECS`: trains the spike sorter on the run's first seconds,
//!   then switches to it);
//! - `hybrot replay FILE.mcap`: a recording through the stage processes (open
//!   loop, deterministic, `--speed 1|N|max`), into a new recording;
//! - `hybrot latency FILE.mcap [B.mcap]`: the latency report of a recording (two side by side);
//! - `hybrot loopback`: the square-wave pass-through delay test;
//! - `hybrot train --from FILE.mcap --classifier kmeans|mlp|spikes --out MODEL`:
//!   trains a sorter;
//! - `hybrot evaluate FILE.mcap`: sorting accuracy against ground truth or the
//!   threshold classifier, of the recorded sorting or of an offline re-sort
//!   (without a reference, the internal report);
//! - `hybrot invariants FILE.mcap`: R² of the pyloric intervals against the period;
//! - `hybrot report FILE.mcap --out DIR`: the recording's figures (PNG, SVG) and an index.html;
//! - `hybrot import FILE --out REC.mcap`: an ABF, CSV/TSV or `.dat` file as a recording;
//! - `hybrot simulate --duration SECS --out REC.mcap`: the configured simulated
//!   preparation (the pyloric model by default) offline, as fast as it goes, with an
//!   optional DC or pulsed current;
//! - `hybrot evolve --out genome.toml`: the thesis's genetic algorithm on the
//!   simulated biped, into a `[control.robot]` table;
//! - `hybrot experiment falls FILE.mcap`: the thesis's falls experiment on a
//!   recording (two robots, real and rotated labels), faster than real time;
//! - `hybrot devices`: the Comedi boards present, their subdevices and ranges;
//! - `hybrot status`: the stages of a running pipeline, alive or dead, with their counters;
//! - `hybrot reset-state`: clears the stages' saved state before a new run (systemd);
//! - `hybrot zero-output`: the card's analog outputs to 0 V once inject has stopped
//!   (systemd's `ExecStopPost=`).

// The doc comments on the argument structs are clap's `--help` text, printed
// verbatim: `<FILE>` and `[,START_S]` are what a user reads there, not rustdoc
// markup to escape.
#![allow(rustdoc::invalid_html_tags, rustdoc::broken_intra_doc_links)]

mod devices;
mod evaluate;
mod evolve;
mod experiment;
mod import;
mod live_training;
mod replay;
mod report;
mod simulate;
mod status;
mod supervisor;
mod train;
mod zero;

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use clap::{Parser, Subcommand};
use hybrot_analysis::{latency_report, loopback_report};
use hybrot_config::{CardSettings, Policy};
use hybrot_ipc_schema::Stage;
use hybrot_recording::read_run;
use hybrot_runtime::restart::RestartPolicy;
use hybrot_runtime::ClassifierChoice;
use supervisor::{supervise, Pipeline};

#[derive(Debug, Parser)]
#[command(
    name = "hybrot",
    version,
    about = "Closed-loop neural circuit / robot pipeline"
)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

/// The classifier override every verb that runs the pipeline takes.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ClassifierArgs {
    /// Spike sorter [default: classify.method].
    #[arg(long, value_enum)]
    pub classifier: Option<ClassifierChoice>,
    /// Model file for kmeans / mlp (from `hybrot train`) [default: classify.model].
    #[arg(long)]
    pub model: Option<PathBuf>,
}

impl ClassifierArgs {
    /// The same override for the stage processes (absolute model path, since
    /// stages may run elsewhere).
    fn stage_args(&self) -> anyhow::Result<Vec<std::ffi::OsString>> {
        let mut args = Vec::new();
        if let Some(c) = self.classifier {
            args.extend(["--classifier".into(), c.name().into()]);
        }
        if let Some(m) = &self.model {
            let abs =
                std::fs::canonicalize(m).with_context(|| format!("--model {}", m.display()))?;
            args.extend(["--model".into(), abs.into_os_string()]);
        }
        Ok(args)
    }
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Start every stage as its own process and run the closed loop.
    Up {
        /// Pipeline configuration [default: config/model.toml, the virtual
        /// preparation; config/sim.toml runs the faster phenomenological card].
        #[arg(long)]
        config: Option<PathBuf>,
        /// Stop after this many seconds (default: run until Ctrl-C).
        #[arg(long, value_parser = positive_finite)]
        duration: Option<f64>,
        /// Where to write the MCAP recording [default: hybrot-<time>.mcap].
        #[arg(long)]
        record: Option<PathBuf>,
        /// Overwrite the recording if the file exists (refused otherwise).
        #[arg(long)]
        force: bool,
        /// Reaction-time budget for the summary, ms.
        #[arg(long, default_value_t = 250.0, value_parser = positive_finite)]
        budget_ms: f64,
        /// Stop the run when a stage dies instead of starting it again.
        #[arg(long)]
        no_restart: bool,
        #[command(flatten)]
        classifier: ClassifierArgs,
        #[command(flatten)]
        live: live_training::LiveTrainingArgs,
    },
    /// Feed a recording through the stage processes in place of the card (open
    /// loop; the same input gives the same events, intervals and outputs at
    /// every speed) and record what they do.
    Replay(replay::ReplayArgs),
    /// Train a sorter on a recording: k-means or encoder + MLP on windows, or
    /// the spike sorter (detection, principal components, Gaussian mixture).
    Train(train::TrainArgs),
    /// Latency report of a recording; of two, side by side (a live run and its
    /// replay, say).
    Latency {
        #[arg(num_args = 1..=2, required = true)]
        files: Vec<PathBuf>,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
        /// Reaction-time budget, ms: exit status 1 when its p99 exceeds it.
        #[arg(long, default_value_t = 250.0, value_parser = positive_finite)]
        budget_ms: f64,
    },
    /// Sorting accuracy of a recording: Jaccard index of detection periods
    /// (the thesis's metric) before and after the FSM, and the FSM's events
    /// matched one-to-one to the reference's bursts in a stated window (missed
    /// bursts, spurious events, onset error, decision delay); without a
    /// reference (--internal), order, periods, burst durations and silhouette.
    Evaluate(evaluate::EvaluateArgs),
    /// The thesis's robot experiments on a recording, faster than real time.
    Experiment {
        #[command(subcommand)]
        experiment: experiment::ExperimentCmd,
    },
    /// R² against the period of the dynamical invariants (LP-on→PD-on,
    /// PY-on→PD-on) and the weak intervals (LP-off→PD-on, LP and PD bursts),
    /// with the cycle count and the period's mean ± sd.
    Invariants {
        file: PathBuf,
        /// truth (/truth/bursts) or events (FSM onsets, offsets estimated
        /// from the classifier's labels) [default: truth when present, else events].
        #[arg(long, value_enum)]
        source: Option<IntervalSourceChoice>,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Figures of a recording (PNG and SVG: trace with detections, latency per
    /// hop, reaction time, intervals against the period, joint angles) and an
    /// index.html with the run's summary.
    Report(report::ReportArgs),
    /// Import an Axon ABF (1.x, 2.x), CSV/TSV or the lab's `.dat` file as a
    /// Hybrot recording (train, evaluate and invariants take it).
    Import(import::ImportArgs),
    /// Run the configured simulated preparation (pyloric-model or synthetic)
    /// offline, as fast as it goes, into a recording with its ground truth and the
    /// current injected (none, DC or pulses).
    Simulate(simulate::SimulateArgs),
    /// The thesis's genetic algorithm: evolve the gait genome on the simulated
    /// biped (fitness = distance walked before falling), on every core, into a
    /// `[control.robot]` table.
    Evolve(evolve::EvolveArgs),
    /// Every stage of a running pipeline: alive or dead, counters, message rate,
    /// CPU and memory (beside `hybrot up` or a pipeline started otherwise).
    Status(status::StatusArgs),
    /// Comedi boards: subdevices (type, channels, ranges, maxdata, streaming
    /// support); exit status 1 when there is none or comedilib is missing.
    Devices(devices::DevicesArgs),
    /// Set the configured card's analog outputs to 0 V (0 nA), for a service
    /// manager to run after hybrot-inject has stopped (systemd ExecStopPost=);
    /// refused while an injection stage runs under the prefix.
    ZeroOutput(zero::ZeroOutputArgs),
    /// Start of a new run under a service manager: remove the state the stages of
    /// the previous run saved for their restarts (refused while a stage runs).
    ResetState(zero::ResetStateArgs),
    /// Square-wave loopback: pass-through delay of acquire → inject.
    Loopback {
        /// Loopback configuration [default: config/loopback.toml].
        #[arg(long)]
        config: Option<PathBuf>,
        /// Seconds to run.
        #[arg(long, default_value_t = 10.0, value_parser = positive_finite)]
        duration: f64,
        #[arg(long)]
        record: Option<PathBuf>,
        /// Overwrite the recording if the file exists (refused otherwise).
        #[arg(long)]
        force: bool,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Cmd::Up {
            config,
            duration,
            record,
            force,
            budget_ms,
            no_restart,
            classifier,
            live,
        } => {
            if let Err(msg) = live_training::check_flags(&live, &classifier) {
                use clap::CommandFactory as _;
                Cli::command()
                    .error(clap::error::ErrorKind::ArgumentConflict, msg)
                    .exit();
            }
            up(
                config,
                duration,
                record,
                force,
                budget_ms,
                RestartPolicy {
                    enabled: !no_restart,
                    ..RestartPolicy::default()
                },
                &classifier,
                &live,
            )
        }
        Cmd::Train(args) => train::train(&args),
        Cmd::Replay(args) => replay::replay(&args),
        Cmd::Latency {
            files,
            json,
            budget_ms,
        } => latency(&files, json, budget_ms),
        Cmd::Loopback {
            config,
            duration,
            record,
            force,
            json,
        } => loopback(config, duration, record, force, json),
        Cmd::Evaluate(args) => evaluate::evaluate(&args),
        Cmd::Experiment { experiment } => experiment::experiment(&experiment),
        Cmd::Devices(args) => devices::devices(&args),
        Cmd::Status(args) => status::status(&args),
        Cmd::ZeroOutput(args) => zero::zero_output(&args),
        Cmd::ResetState(args) => zero::reset_state(&args),
        Cmd::Invariants { file, source, json } => invariants(&file, source, json),
        Cmd::Report(args) => report::report(&args),
        Cmd::Import(args) => import::run(&args),
        Cmd::Simulate(args) => simulate::simulate(&args),
        Cmd::Evolve(args) => evolve::evolve(&args),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("hybrot: {e:#}");
            exit_code_of(&e)
        }
    }
}

/// A file given on the command line that cannot be used as what it was given for.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub(crate) struct BadInput(pub(crate) String);

/// 2 for bad input (a file that is not a readable recording, as clap uses 2 for a
/// bad command line), 1 for every other failure.
fn exit_code_of(e: &anyhow::Error) -> ExitCode {
    let bad_input = e.chain().any(|c| {
        c.is::<BadInput>()
            || matches!(
                c.downcast_ref::<hybrot_recording::RecordingError>(),
                Some(
                    hybrot_recording::RecordingError::NotMcap { .. }
                        | hybrot_recording::RecordingError::Unreadable { .. }
                        | hybrot_recording::RecordingError::Damaged { .. }
                        | hybrot_recording::RecordingError::Decode { .. }
                        | hybrot_recording::RecordingError::DecodeCdr { .. }
                        | hybrot_recording::RecordingError::Encoding { .. }
                )
            )
    });
    if bad_input {
        ExitCode::from(2)
    } else {
        ExitCode::FAILURE
    }
}

/// A number of seconds or milliseconds: finite and > 0 (`nan`, `inf` and negative
/// values would otherwise reach `Duration::from_secs_f64`, which panics on them).
fn positive_finite(text: &str) -> Result<f64, String> {
    let v: f64 = text
        .trim()
        .parse()
        .map_err(|_| format!("expected a number, found {text:?}"))?;
    if v.is_finite() && v > 0.0 && v <= 1e9 {
        Ok(v)
    } else {
        Err(format!(
            "expected a finite number > 0 (and at most 1e9), found {text}"
        ))
    }
}

/// The configuration to use: the one given, else `config/<name>` in the
/// working directory, else the one shipped beside the build.
fn resolve_config(given: Option<PathBuf>, name: &str) -> anyhow::Result<PathBuf> {
    if let Some(p) = given {
        return Ok(p);
    }
    let local = Path::new("config").join(name);
    if local.exists() {
        return Ok(local);
    }
    let exe = std::env::current_exe()?;
    // target/<profile>/hybrot -> <workspace>/config/<name>
    if let Some(ws) = exe.parent().and_then(Path::parent).and_then(Path::parent) {
        let shipped = ws.join("config").join(name);
        if shipped.exists() {
            return Ok(shipped);
        }
    }
    anyhow::bail!("config/{name} not found; pass --config FILE")
}

fn default_recording() -> PathBuf {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    PathBuf::from(format!("hybrot-{secs}.mcap"))
}

fn count(p: &Pipeline, stage: Stage, f: impl Fn(&hybrot_ipc_schema::StageHealth) -> u64) -> u64 {
    p.health_of(stage).map_or(0, f)
}

fn status_line(p: &Pipeline, elapsed: f64) -> String {
    let samples = p.health_of(Stage::Acquire).map_or(0, |h| {
        if h.messages_in > 0 {
            h.last_sample + 1
        } else {
            0
        }
    });
    let drops: u64 = Stage::ALL.iter().map(|s| count(p, *s, |h| h.drops)).sum();
    format!(
        "[{elapsed:6.1} s] samples {samples} | events {} | writes {} | recorded {} | drops {drops} | missed deadlines {} | ring overflows {} | restarts {}",
        count(p, Stage::Fsm, |h| h.messages_out),
        count(p, Stage::Inject, |h| h.messages_out),
        count(p, Stage::Record, |h| h.messages_out),
        count(p, Stage::Acquire, |h| h.missed_deadlines),
        count(p, Stage::Acquire, |h| h.ring_overflows),
        p.restarts(),
    )
}

/// Starts `stages` (sinks first), supervises, stops; returns failures.
fn run_pipeline(
    stages: &[Stage],
    config: &Path,
    record: &Path,
    duration: Option<Duration>,
    extra_args: &[std::ffi::OsString],
    policy: RestartPolicy,
    replay: Option<supervisor::ReplayLaunch>,
) -> anyhow::Result<Vec<String>> {
    hybrot_runtime::signals::install()?;
    let config = std::fs::canonicalize(config)
        .with_context(|| format!("config file {}", config.display()))?;
    let mut pipeline = Pipeline::start(stages, &config, record, extra_args, policy, replay)?;
    eprintln!(
        "hybrot: {} stages up (ipc prefix {}), recording to {}",
        stages.len(),
        pipeline.prefix(),
        record.display()
    );
    let problem = supervise(&mut pipeline, duration, status_line)?;
    let mut failures = pipeline.stop();
    if let Some(p) = problem {
        failures.insert(0, p);
    }
    Ok(failures)
}

// The `up` subcommand's flags, as clap parsed them.
#[allow(clippy::too_many_arguments)]
fn up(
    config: Option<PathBuf>,
    duration: Option<f64>,
    record: Option<PathBuf>,
    force: bool,
    budget_ms: f64,
    policy: RestartPolicy,
    classifier: &ClassifierArgs,
    live: &live_training::LiveTrainingArgs,
) -> anyhow::Result<ExitCode> {
    let config = resolve_config(config, "model.toml")?;
    let mut settings = hybrot_config::load(&config)?;
    let record = record.unwrap_or_else(default_recording);
    // Check the override and the model here, so a bad one fails before any
    // stage starts, with the model's own message.
    let extra_args = if let Some(secs) = live.train_for {
        // The model is written by the run, so there is none to check yet.
        let model = live_training::model_path(classifier, &record);
        live_training::prepare(live, secs, &model, force, &mut settings)?.1
    } else {
        settings.override_classifier(
            classifier.classifier.map(ClassifierChoice::name),
            classifier.model.as_deref(),
        )?;
        classifier.stage_args()?
    };
    if let (hybrot_config::Method::Model(m), None) = (&settings.classify.method, live.train_for) {
        hybrot_sorting::pipeline::check_model(&settings, m)?;
        eprintln!(
            "hybrot: classifier {} from {}",
            m.kind.name(),
            m.path.display()
        );
    }
    preflight_card(&settings, &config)?;
    claim_recording(&record, force)?;
    let mut stages = vec![Stage::Record];
    // The robot follows control's joints (or the FSM's events): a sink, started
    // before them; `[robot]` refuses a robot with passthrough, which runs neither.
    if settings.robot.kind != hybrot_config::RobotKind::None {
        stages.push(Stage::Robot);
    }
    stages.push(Stage::Inject);
    if !matches!(settings.control.policy, Policy::Passthrough(_)) {
        stages.extend([Stage::Control, Stage::Fsm, Stage::Classify, Stage::Window]);
    }
    stages.push(Stage::Acquire);
    let duration = duration.map(Duration::from_secs_f64);
    // A stage is hung when it misses several health reports in a row.
    let policy = RestartPolicy {
        hung_after_ns: (5 * settings.pipeline.health_period_ms * 1_000_000)
            .max(policy.hung_after_ns),
        ..policy
    };
    let failures = run_pipeline(
        &stages,
        &config,
        &record,
        duration,
        &extra_args,
        policy,
        None,
    )?;
    let rec = read_run(&record).with_context(|| format!("reading back {}", record.display()))?;
    let report = latency_report(&rec, budget_ms);
    println!("{}", hybrot_analysis::render_text(&report));
    println!("recording: {}", record.display());
    let refused = live.train_for.is_some() && live_training::summarise(&rec);
    if failures.is_empty() && refused {
        return Ok(ExitCode::from(live_training::REFUSED_EXIT));
    }
    report_failures(&failures)
}

fn report_failures(failures: &[String]) -> anyhow::Result<ExitCode> {
    if failures.is_empty() {
        Ok(ExitCode::SUCCESS)
    } else {
        for f in failures {
            eprintln!("hybrot: {f}");
        }
        Ok(ExitCode::FAILURE)
    }
}

fn latency(files: &[PathBuf], json: bool, budget_ms: f64) -> anyhow::Result<ExitCode> {
    let reports = files
        .iter()
        .map(|f| Ok(latency_report(&read_with_warning(f)?, budget_ms)))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let within = reports.iter().all(|r| r.within_budget);
    match (reports.as_slice(), json) {
        ([report], true) => println!("{}", serde_json::to_string_pretty(report)?),
        ([report], false) => println!("{}", hybrot_analysis::render_text(report)),
        ([a, b], true) => println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({ "a": a, "b": b }))?
        ),
        ([a, b], false) => print!(
            "{}",
            hybrot_analysis::render_comparison(
                a,
                b,
                &files[0].display().to_string(),
                &files[1].display().to_string()
            )
        ),
        _ => anyhow::bail!("give one or two recordings"),
    }
    Ok(if within {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

/// Reads a recording tolerantly, warning about damage; a run whose recorder was
/// restarted is read with all its segments (`run.mcap`, `run.1.mcap`, ...).
pub(crate) fn read_with_warning(file: &Path) -> anyhow::Result<hybrot_recording::Recording> {
    read_checked(file, read_run)
}

/// [`read_with_warning`] without the samples, for analyses that need none: an
/// hour-long run then costs a few MB, not the decoded samples' hundreds.
pub(crate) fn read_without_samples(file: &Path) -> anyhow::Result<hybrot_recording::Recording> {
    read_checked(file, hybrot_recording::read_run_without_samples)
}

fn read_checked(
    file: &Path,
    read: fn(&Path) -> Result<hybrot_recording::Recording, hybrot_recording::RecordingError>,
) -> anyhow::Result<hybrot_recording::Recording> {
    let segments = hybrot_recording::segments_of(file);
    if segments.len() > 1 {
        eprintln!(
            "hybrot: {} is a run of {} segments (its recorder was restarted); reading them together",
            file.display(),
            segments.len()
        );
    }
    let rec = read(file).with_context(|| format!("reading {}", file.display()))?;
    if rec.run_info.is_none()
        && !rec
            .topics
            .keys()
            .any(|t| t.starts_with('/') && rec_knows(t))
    {
        return Err(BadInput(format!(
            "{} is an MCAP file but not a Hybrot recording (no /run/info and none of its \
             topics: {:?})",
            file.display(),
            rec.topics.keys().collect::<Vec<_>>()
        ))
        .into());
    }
    for (topic, n) in &rec.undecodable {
        eprintln!(
            "hybrot: warning: {}: {n} messages on {topic} did not decode and were skipped",
            file.display()
        );
    }
    if let Some(d) = &rec.damage {
        eprintln!(
            "hybrot: warning: {}: {d} (read up to the damage)",
            file.display()
        );
    }
    Ok(rec)
}

/// Whether a topic is one of a Hybrot recording's.
fn rec_knows(topic: &str) -> bool {
    hybrot_recording::records::RecordKind::from_topic(topic).is_some()
}

/// Where `hybrot invariants` takes the intervals from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum IntervalSourceChoice {
    Truth,
    Events,
}

fn invariants(
    file: &Path,
    source: Option<IntervalSourceChoice>,
    json: bool,
) -> anyhow::Result<ExitCode> {
    use hybrot_analysis::IntervalSource;
    let wanted = source.map(|s| match s {
        IntervalSourceChoice::Truth => IntervalSource::Truth,
        IntervalSourceChoice::Events => IntervalSource::Events,
    });
    // The intervals come from events and truth: the samples are not read.
    let rec = read_without_samples(file)?;
    let source = wanted.unwrap_or_else(|| IntervalSource::default_for(&rec));
    let report = hybrot_analysis::invariants_report(&rec, source)
        .with_context(|| format!("analysing {}", file.display()))?;
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", hybrot_analysis::render_invariants(&report));
    }
    Ok(ExitCode::SUCCESS)
}

fn loopback(
    config: Option<PathBuf>,
    duration: f64,
    record: Option<PathBuf>,
    force: bool,
    json: bool,
) -> anyhow::Result<ExitCode> {
    let config = resolve_config(config, "loopback.toml")?;
    let settings = hybrot_config::load(&config)?;
    let Policy::Passthrough(passthrough) = &settings.control.policy else {
        anyhow::bail!(
            "{}: the loopback test needs control.policy = \"passthrough\"",
            config.display()
        );
    };
    let echo_channel = loopback_echo_channel(
        &settings.acquire.card,
        passthrough.input_channel,
        settings.pipeline.channels.len(),
    )
    .with_context(|| format!("{}", config.display()))?;
    preflight_card(&settings, &config)?;
    // The default is this run's own scratch file: a stale one may be replaced.
    let force = force || record.is_none();
    let record = record.unwrap_or_else(|| {
        std::env::temp_dir().join(format!("hybrot-loopback-{}.mcap", std::process::id()))
    });
    claim_recording(&record, force)?;
    let stages = [Stage::Record, Stage::Inject, Stage::Acquire];
    let failures = run_pipeline(
        &stages,
        &config,
        &record,
        Some(Duration::from_secs_f64(duration)),
        &[],
        // A restart would cut the square wave the delay is measured on.
        RestartPolicy {
            enabled: false,
            ..RestartPolicy::default()
        },
        None,
    )?;
    let rec = read_run(&record).with_context(|| format!("reading back {}", record.display()))?;
    let channels = &settings.pipeline.channels;
    let (Some(input), Some(echo)) = (
        channels.get(passthrough.input_channel),
        channels.get(echo_channel),
    ) else {
        anyhow::bail!("{}: the loopback channels are not named", config.display());
    };
    let report = loopback_report(&rec, input, echo);
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!("{}", hybrot_analysis::render_loopback_text(&report));
        println!("recording: {}", record.display());
    }
    report_failures(&failures)
}

/// The input the loopback echo comes back on: the square card's `wired_input`; on a
/// real board (the cable from the output back to an input), the one channel that is
/// not the square wave.
fn loopback_echo_channel(
    card: &CardSettings,
    input_channel: usize,
    channels: usize,
) -> anyhow::Result<usize> {
    match card {
        CardSettings::Square(square) => Ok(square.wired_input),
        CardSettings::Synthetic(_) | CardSettings::PyloricModel(_) => {
            anyhow::bail!("the loopback test needs a square card or a board (acquire.card)")
        }
        CardSettings::Comedi(_) => {
            if channels != 2 {
                anyhow::bail!(
                    "the loopback test on a board needs two pipeline.channels: the square wave \
                     and the input the output is wired back to"
                );
            }
            Ok(1 - input_channel.min(1))
        }
    }
}

/// A Comedi board is checked before any stage starts, so a missing library, device,
/// channel, range or rate is one clear message rather than a stage dying at start-up.
fn preflight_card(settings: &hybrot_config::Settings, config: &Path) -> anyhow::Result<()> {
    if let CardSettings::Comedi(c) = &settings.acquire.card {
        // The run's prefix, fixed now: a board's library may key shared state by it
        // (the stand-in board does), and the run's clean-up removes what is under it.
        // Still single-threaded here, so changing the environment is sound.
        std::env::set_var(hybrot_runtime::ipc::PREFIX_ENV, supervisor::run_prefix());
        let board = hybrot_cards::comedi::preflight(c, settings)
            .with_context(|| format!("{}: acquire.card", config.display()))?;
        eprintln!("hybrot: card {board}");
    }
    Ok(())
}

/// The recorder never overwrites a file (it creates it exclusively): an existing
/// recording is refused here, before any stage starts, unless `force` removes it.
/// Makes sure the recorder can write `path` and its segments: refuses an
/// existing run (any of its segments) unless `force`, which removes them.
fn claim_recording(path: &Path, force: bool) -> anyhow::Result<()> {
    let existing = hybrot_recording::segments::existing_segments(path);
    if let Some(first) = existing.first() {
        if !force {
            anyhow::bail!(
                "{} exists: refusing to overwrite a recording (pass --force, or choose \
                 another --record)",
                first.display()
            );
        }
        for p in &existing {
            std::fs::remove_file(p).with_context(|| format!("removing {}", p.display()))?;
        }
    }
    Ok(())
}
