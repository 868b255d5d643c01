//! `hybrot latency`, `hybrot invariants` and `hybrot loopback`: a recording (or
//! a loopback run's) read, the analysis library's report printed as text or
//! JSON.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use hybrot_analysis::loopback_report;
use hybrot_recording::read_run;
use hybrot_runtime::plan;
use hybrot_runtime::restart::RestartPolicy;

use crate::up::{claim_recording, preflight_card, report_failures, run_pipeline};

pub fn latency(files: &[PathBuf], json: bool, budget_ms: f64) -> anyhow::Result<ExitCode> {
    let reports = files
        .iter()
        .map(|f| streamed_latency_report(f, budget_ms))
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

/// A run's latency report read in bounded memory, with the run it was read from
/// (every topic but the samples and the truth spikes) and a tally of its samples.
pub(crate) struct StreamedLatency {
    pub rec: hybrot_recording::Recording,
    pub report: hybrot_analysis::LatencyReport,
    /// Samples per channel over all blocks.
    pub samples: u64,
    /// The first block's first stamp and the last block's last stamp (file
    /// order), ns.
    pub acquired_ns: Option<(u64, u64)>,
}

/// The latency report of a run read in bounded memory: every topic but the
/// samples and the truth spikes in memory (events, outputs, truth bursts,
/// health: a few MB an hour), the samples streamed block by block into the
/// sample statistics.
pub(crate) fn streamed_latency(file: &Path, budget_ms: f64) -> anyhow::Result<StreamedLatency> {
    let rec = crate::read::read_without_samples_or_spikes(file)?;
    let replay = rec
        .run_info
        .as_ref()
        .is_some_and(|i| !i.replay_of.is_empty());
    let mut accumulator = hybrot_analysis::SampleAccumulator::new(
        rec.run_info
            .as_ref()
            .map(|i| i.sample_rate_hz)
            .filter(|r| r.is_finite() && *r > 0.0)
            .unwrap_or(hybrot_analysis::latency::DEFAULT_SAMPLE_RATE_HZ),
    );
    let (mut samples, mut acquired_ns) = (0u64, None::<(u64, u64)>);
    let mut stream = hybrot_recording::RunSampleStream::open(file)
        .with_context(|| format!("reading {}", file.display()))?;
    for block in stream.by_ref() {
        match block {
            Ok(b) => {
                accumulator.push_block(&b);
                samples += u64::from(b.count);
                acquired_ns = Some((acquired_ns.map_or(b.t_first_ns, |a| a.0), b.t_acq_ns));
            }
            // The samples up to a damage count, as the whole-file reader's do;
            // the damage itself was reported reading the other topics.
            Err(e) => return Err(e).with_context(|| format!("reading {}", file.display())),
        }
    }
    let report =
        hybrot_analysis::latency_report_with_samples(&rec, budget_ms, accumulator.finish(replay));
    Ok(StreamedLatency {
        rec,
        report,
        samples,
        acquired_ns,
    })
}

fn streamed_latency_report(
    file: &Path,
    budget_ms: f64,
) -> anyhow::Result<hybrot_analysis::LatencyReport> {
    Ok(streamed_latency(file, budget_ms)?.report)
}

/// Where `hybrot invariants` takes the intervals from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum IntervalSourceChoice {
    Truth,
    Events,
}

pub fn invariants(
    file: &Path,
    source: Option<IntervalSourceChoice>,
    json: bool,
) -> anyhow::Result<ExitCode> {
    use hybrot_analysis::IntervalSource;
    let wanted = source.map(|s| match s {
        IntervalSourceChoice::Truth => IntervalSource::Truth,
        IntervalSourceChoice::Events => IntervalSource::Events,
    });
    // The intervals come from events and truth bursts: neither the samples nor
    // the truth spikes are kept.
    let rec = crate::read::read_without_samples_or_spikes(file)?;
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

pub fn loopback(
    config: Option<PathBuf>,
    duration: f64,
    record: Option<PathBuf>,
    force: bool,
    json: bool,
) -> anyhow::Result<ExitCode> {
    let config = crate::resolve_config(config, "loopback.toml")?;
    let settings = hybrot_config::load(&config)?;
    let (input, echo) =
        plan::loopback_channels(&settings).with_context(|| format!("{}", config.display()))?;
    preflight_card(&settings, &config)?;
    // The default is this run's own scratch file: a stale one may be replaced.
    let force = force || record.is_none();
    let record = record.unwrap_or_else(|| {
        std::env::temp_dir().join(format!("hybrot-loopback-{}.mcap", std::process::id()))
    });
    claim_recording(&record, force)?;
    let failures = run_pipeline(
        &plan::LOOPBACK_STAGES,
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
    let report = loopback_report(&rec, input, echo);
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!("{}", hybrot_analysis::render_loopback_text(&report));
        println!("recording: {}", record.display());
    }
    report_failures(&failures)
}
