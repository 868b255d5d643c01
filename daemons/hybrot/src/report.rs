//! `hybrot report REC.mcap --out DIR`: the recording's figures (PNG and SVG) and an
//! `index.html` with the run's summary; the figures are drawn by
//! `hybrot_analysis::report`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use hybrot_analysis::report::{build_report, gather_samples, write_report, ReportOptions};
use hybrot_analysis::IntervalSource;

use crate::{positive_finite, IntervalSourceChoice};

#[derive(Debug, clap::Args)]
pub struct ReportArgs {
    /// The recording (a run's first segment reads all its segments).
    pub file: PathBuf,
    /// Directory for the figures and index.html (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Overwrite a report already in --out.
    #[arg(long)]
    pub force: bool,
    /// Start of the trace figure, s of sample time [default: where the classifier
    /// starts, after the normaliser's calibration].
    #[arg(long, value_parser = non_negative_finite)]
    pub from: Option<f64>,
    /// Length of the trace figure, s.
    #[arg(long, default_value_t = 10.0, value_parser = positive_finite)]
    pub span: f64,
    /// Reaction-time budget drawn on the reaction figure, ms.
    #[arg(long, default_value_t = 250.0, value_parser = positive_finite)]
    pub budget_ms: f64,
    /// Intervals from truth (/truth/bursts) or events [default: truth when present].
    #[arg(long, value_enum)]
    pub source: Option<IntervalSourceChoice>,
}

fn non_negative_finite(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
        _ => Err(format!("expected a finite number ≥ 0, found {text:?}")),
    }
}

pub fn report(args: &ReportArgs) -> anyhow::Result<ExitCode> {
    // Every topic but the samples and the truth spikes in memory; the samples
    // streamed, keeping only the trace's span.
    let mut rec = crate::read::read_without_samples_or_spikes(&args.file)?;
    let name = args.file.file_name().map_or_else(
        || args.file.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    );
    let mut opts = ReportOptions {
        from_s: args.from,
        span_s: args.span,
        budget_ms: args.budget_ms,
        source: args.source.map(|s| match s {
            IntervalSourceChoice::Truth => IntervalSource::Truth,
            IntervalSourceChoice::Events => IntervalSource::Events,
        }),
        name,
    };
    let (samples, from_s) = gather_samples(&mut rec, &opts, || {
        hybrot_recording::RunSampleStream::open(&args.file)
    })
    .with_context(|| format!("reading {}", args.file.display()))?;
    opts.from_s = Some(from_s);
    let report = build_report(&rec, samples, &opts)
        .with_context(|| format!("drawing the report of {}", args.file.display()))?;
    let written = write_report(&report, &args.out, args.force)?;
    for (what, why) in &report.skipped {
        eprintln!("hybrot: report: no {what} figure: {why}");
    }
    println!(
        "{} figures ({} files) in {}; open {}",
        report.figures.len(),
        written.len(),
        args.out.display(),
        args.out.join("index.html").display()
    );
    Ok(ExitCode::SUCCESS)
}
