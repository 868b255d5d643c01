//! `hybrot up` (and the loopback test's run): the configuration and the
//! classifier override checked before any stage starts, the recording claimed,
//! the stages [`plan`] names started and supervised with a live status line,
//! then the latency summary of what was recorded.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use hybrot_config::CardSettings;
use hybrot_ipc_schema::Stage;
use hybrot_runtime::restart::RestartPolicy;
use hybrot_runtime::{plan, ClassifierChoice};

use crate::live_training;
use crate::supervisor::{supervise, Pipeline};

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
    pub fn stage_args(&self) -> anyhow::Result<Vec<std::ffi::OsString>> {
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
    let unwritten = count(p, Stage::Record, |h| h.unwritten);
    let stopped = if unwritten > 0 {
        format!(" | RECORDING STOPPED, {unwritten} messages not written")
    } else {
        String::new()
    };
    format!(
        "[{elapsed:6.1} s] samples {samples} | events {} | writes {} | recorded {} | drops {drops} | missed deadlines {} | ring overflows {} | restarts {}",
        count(p, Stage::Fsm, |h| h.messages_out),
        count(p, Stage::Inject, |h| h.messages_out),
        count(p, Stage::Record, |h| h.messages_out),
        count(p, Stage::Acquire, |h| h.missed_deadlines),
        count(p, Stage::Acquire, |h| h.ring_overflows),
        p.restarts(),
    ) + &stopped
}

/// Starts `stages` (sinks first), supervises, stops; returns failures.
pub fn run_pipeline(
    stages: &[Stage],
    config: &Path,
    record: &Path,
    duration: Option<Duration>,
    extra_args: &[std::ffi::OsString],
    policy: RestartPolicy,
    replay: Option<hybrot_runtime::plan::ReplayLaunch>,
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
pub fn up(
    config: Option<PathBuf>,
    duration: Option<f64>,
    record: Option<PathBuf>,
    force: bool,
    ignore_disk_space: bool,
    budget_ms: f64,
    policy: RestartPolicy,
    classifier: &ClassifierArgs,
    live: &live_training::LiveTrainingArgs,
) -> anyhow::Result<ExitCode> {
    let config = crate::resolve_config(config, "model.toml")?;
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
    check_disk_space(&record, &settings, duration, ignore_disk_space)?;
    claim_recording(&record, force)?;
    let stages = plan::up_stages(&settings);
    let duration = duration.map(Duration::from_secs_f64);
    let policy = plan::with_health_period(policy, settings.pipeline.health_period_ms);
    let failures = run_pipeline(
        &stages,
        &config,
        &record,
        duration,
        &extra_args,
        policy,
        None,
    )?;
    // Read back in bounded memory: a 12-hour run's samples are streamed.
    let crate::analyse::StreamedLatency { rec, report, .. } =
        crate::analyse::streamed_latency(&record, budget_ms)
            .with_context(|| format!("reading back {}", record.display()))?;
    println!("{}", hybrot_analysis::render_text(&report));
    println!("recording: {}", record.display());
    let refused = live.train_for.is_some() && live_training::summarise(&rec);
    if failures.is_empty() && refused {
        return Ok(ExitCode::from(live_training::REFUSED_EXIT));
    }
    report_failures(&failures)
}

pub fn report_failures(failures: &[String]) -> anyhow::Result<ExitCode> {
    if failures.is_empty() {
        Ok(ExitCode::SUCCESS)
    } else {
        for f in failures {
            eprintln!("hybrot: {f}");
        }
        Ok(ExitCode::FAILURE)
    }
}

/// A Comedi board is checked before any stage starts, so a missing library, device,
/// channel, range or rate is one clear message rather than a stage dying at start-up.
pub fn preflight_card(settings: &hybrot_config::Settings, config: &Path) -> anyhow::Result<()> {
    if let CardSettings::Comedi(c) = &settings.acquire.card {
        // The run's prefix, fixed now: a board's library may key shared state by it
        // (the stand-in board does), and the run's clean-up removes what is under it.
        // Still single-threaded here, so changing the environment is sound.
        std::env::set_var(
            hybrot_runtime::ipc::PREFIX_ENV,
            crate::supervisor::run_prefix(),
        );
        let board = hybrot_cards::comedi::preflight(c, settings)
            .with_context(|| format!("{}: acquire.card", config.display()))?;
        eprintln!("hybrot: card {board}");
    }
    Ok(())
}

/// Refuses a run of `duration` whose recording would not fit the free space
/// at the configuration's estimated rate (`hybrot_recording::space`); without
/// a duration, says how long the space lasts.
fn check_disk_space(
    record: &Path,
    settings: &hybrot_config::Settings,
    duration: Option<f64>,
    ignore: bool,
) -> anyhow::Result<()> {
    let dir = match record.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let free = hybrot_recording::space::free_bytes(&dir)
        .with_context(|| format!("statvfs {}", dir.display()))?;
    let rate = hybrot_recording::space::estimated_bytes_per_second(
        settings.pipeline.sample_rate_hz,
        settings.pipeline.channels.len(),
        settings.record.sample_encoding,
    );
    let mb = |b: f64| b / 1e6;
    let describe = format!(
        "{} channels at {} Hz, {} samples: about {:.0} kB/s, {:.0} MB/h",
        settings.pipeline.channels.len(),
        settings.pipeline.sample_rate_hz,
        settings.record.sample_encoding.name(),
        rate / 1e3,
        mb(rate * 3600.0)
    );
    match duration {
        Some(secs) => {
            if let Some(needed) = hybrot_recording::space::shortfall(free, rate, secs) {
                let msg = format!(
                    "{} has {:.1} MB free; a {secs} s run needs about {:.1} MB ({describe})",
                    dir.display(),
                    mb(free as f64),
                    mb(needed as f64)
                );
                if !ignore {
                    anyhow::bail!(
                        "{msg}: free space, shorten --duration, or pass --ignore-disk-space"
                    );
                }
                eprintln!("hybrot: {msg}; starting anyway (--ignore-disk-space)");
            }
        }
        None => eprintln!(
            "hybrot: {:.1} MB free on {}: about {:.1} h of recording ({describe})",
            mb(free as f64),
            dir.display(),
            free as f64 / rate / 3600.0
        ),
    }
    Ok(())
}

/// Makes sure the recorder can write `path` and its segments
/// ([`hybrot_recording::segments::claim`]).
pub fn claim_recording(path: &Path, force: bool) -> anyhow::Result<()> {
    Ok(hybrot_recording::segments::claim(path, force)?)
}
