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

mod analyse;
mod devices;
mod evaluate;
mod evolve;
mod experiment;
mod flags;
mod import;
mod live_training;
mod read;
mod replay;
mod report;
mod simulate;
mod spawn;
mod status;
mod supervisor;
mod train;
mod up;
mod zero;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use hybrot_runtime::restart::RestartPolicy;

use analyse::{invariants, latency, loopback, IntervalSourceChoice};
pub(crate) use flags::{positive_finite, resolve_config};
pub(crate) use read::BadInput;
use up::up;
pub use up::ClassifierArgs;
pub(crate) use up::{claim_recording, report_failures, run_pipeline};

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
        /// Start even when the recording's filesystem has less free space than
        /// `--duration` needs at the configuration's estimated rate.
        #[arg(long)]
        ignore_disk_space: bool,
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
            ignore_disk_space,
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
                ignore_disk_space,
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
