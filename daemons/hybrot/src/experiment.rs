//! `hybrot experiment falls`: the flags, the recording's onsets
//! ([`hybrot_sorting::offline::burst_onsets`]), the thesis's offline falls
//! experiment (section 3.3, [`hybrot_biped::experiment`]) as fast as the CPU
//! allows, and its tables ([`hybrot_biped::falls_table`]) printed.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use hybrot_algo::invariants::LabelRotation;
use hybrot_analysis::evaluate::sample_rate_of;
use hybrot_biped::experiment::{
    experiment_span, run_falls, FallsSettings, ObservedState, TimedOnset,
};
use hybrot_biped::falls_table::{live_run, render, render_live, FallsSummary, LiveRun};
use hybrot_biped::Respawn;
use hybrot_recording::Recording;
use hybrot_sorting::offline::burst_onsets;
use hybrot_sorting::scoring::recorded_settings;
use indicatif::{ProgressBar, ProgressStyle};

#[derive(Debug, clap::Subcommand)]
pub enum ExperimentCmd {
    /// Two robots driven from the same burst onsets, one by the real labels
    /// (dynamical invariants), one by rotated labels (other intervals): falls,
    /// mean distance and mean time before falling, beside the thesis's tables 3.3
    /// and 3.4.
    Falls(FallsArgs),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RotationChoice {
    Forward,
    Backward,
}

#[derive(Debug, clap::Args)]
pub struct FallsArgs {
    /// Recording whose /fsm/events drive the robots; without events its samples are
    /// sorted offline with the configuration's classifier first.
    file: PathBuf,
    /// Minutes of the recording to use (at most the recording's length).
    #[arg(long, default_value_t = 30.0, value_parser = crate::positive_finite)]
    minutes: f64,
    #[arg(long, value_enum, default_value = "each")]
    respawn: Respawn,
    /// The comparison robot's labels [default: the configuration's
    /// control.robot.label_rotation, or forward when that is none].
    #[arg(long, value_enum)]
    rotation: Option<RotationChoice>,
    /// Pipeline configuration (gait, calibration, control rate, classifier)
    /// [default: the one recorded in the file].
    #[arg(long)]
    config: Option<PathBuf>,
    /// Sort the samples offline even when the recording holds events.
    #[arg(long)]
    resort: bool,
    /// Seed of the physics world.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
}

pub fn experiment(cmd: &ExperimentCmd) -> anyhow::Result<ExitCode> {
    match cmd {
        ExperimentCmd::Falls(args) => falls(args),
    }
}

/// The live run's own robots, from its `/robot/state`.
fn recorded_robots(rec: &Recording) -> Option<LiveRun> {
    live_run(
        rec.robot_states()
            .into_iter()
            .filter_map(|(rotation, states)| {
                let rotation = LabelRotation::from_name(&rotation)?;
                let observed = states
                    .iter()
                    .map(|s| ObservedState {
                        t_s: s.t_ns as f64 * 1e-9,
                        distance_m: s.distance_m,
                        fallen: s.fallen,
                        falls: s.falls,
                    })
                    .collect();
                Some((rotation, observed))
            }),
    )
}

fn falls(args: &FallsArgs) -> anyhow::Result<ExitCode> {
    // Every topic but the samples in memory; the samples streamed, for the
    // offline re-sort and for the span they cover.
    let rec = crate::read::read_without_samples_or_spikes(&args.file)?;
    let name = args.file.display().to_string();
    let settings = recorded_settings(&rec, &name, args.config.as_deref())?;
    let rate = sample_rate_of(&rec);
    let mut sample_span: Option<(u64, u64)> = None;
    let mut blocks = hybrot_recording::RunSampleStream::open(&args.file)
        .with_context(|| format!("reading {name}"))?
        .inspect(|b| {
            if let Ok(b) = b {
                let (first, end) = (b.first_sample, b.first_sample + u64::from(b.count));
                sample_span =
                    Some(sample_span.map_or((first, end), |(a, z)| (a.min(first), z.max(end))));
            }
        });
    let (onsets, source) = burst_onsets(&rec, &mut blocks, &settings, args.resort)
        .with_context(|| format!("no burst onsets from {name}"))?;
    // The recorded events need no samples, but the span does: the rest of them.
    for block in blocks.by_ref() {
        block.with_context(|| format!("reading the samples of {name}"))?;
    }
    drop(blocks);
    let onsets: Vec<TimedOnset> = onsets.iter().map(TimedOnset::from).collect();
    let (start_sample, duration_s, span_s) =
        experiment_span(sample_span, &onsets, rate, args.minutes * 60.0)
            .with_context(|| format!("{name} has no samples and no events"))?;
    if duration_s < args.minutes * 60.0 {
        eprintln!(
            "hybrot: {name} holds {:.1} min; the experiment runs {:.1} min, not {}",
            span_s / 60.0,
            duration_s / 60.0,
            args.minutes
        );
    }
    let r = &settings.control.robot;
    let other_rotation = match args.rotation {
        Some(RotationChoice::Forward) => LabelRotation::Forward,
        Some(RotationChoice::Backward) => LabelRotation::Backward,
        None if r.label_rotation == LabelRotation::None => LabelRotation::Forward,
        None => r.label_rotation,
    };
    let falls_settings = FallsSettings {
        gait: r.gait,
        calibration_cycles: r.calibration_cycles as usize,
        sample_rate_hz: rate,
        control_hz: r.rate_hz,
        respawn: args.respawn,
        start_sample,
        duration_s,
        other_rotation,
        seed: args.seed,
    };
    let bar = ProgressBar::new(duration_s.ceil() as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} simulated s ({elapsed}, eta {eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    if args.json {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let started = std::time::Instant::now();
    let report = run_falls(&onsets, &falls_settings, |t| bar.set_position(t as u64))?;
    bar.finish_and_clear();
    let wall_s = started.elapsed().as_secs_f64();
    let live = recorded_robots(&rec);
    if args.json {
        let summary = FallsSummary::of(&report, args.respawn, wall_s, live.as_ref());
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        print!("{}", render(&report, args.respawn, source, wall_s));
        if let Some(l) = &live {
            print!("{}", render_live(l));
        }
    }
    Ok(ExitCode::SUCCESS)
}
