//! `hybrot experiment falls`: the thesis's offline falls experiment (section 3.3)
//! on a recording's burst onsets, as fast as the CPU allows
//! ([`hybrot_biped::experiment`]), with its tables 3.3 and 3.4 beside ours.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use hybrot_algo::invariants::LabelRotation;
use hybrot_algo::Label;
use hybrot_analysis::evaluate::sample_rate_of;
use hybrot_biped::experiment::{
    run_falls, walks_from_states, FallsReport, FallsSettings, ObservedState, RobotTally, TimedOnset,
};
use hybrot_biped::Respawn;
use hybrot_config::{Method, Settings};
use hybrot_sorting::offline;
use indicatif::{ProgressBar, ProgressStyle};

/// The thesis's figures for its 30 minutes (robot.md): experiment 1 (respawn both)
/// distance (cm) and time (s) before falling, experiment 2 (respawn each) falls,
/// for the invariant robot and the other-interval robot.
const THESIS_BOTH: [(f64, f64); 2] = [(209.36, 39.68), (81.82, 17.28)];
const THESIS_EACH_FALLS: [u64; 2] = [47, 106];

#[derive(Debug, clap::Subcommand)]
pub enum ExperimentCmd {
    /// Two robots driven from the same burst onsets, one by the real labels
    /// (dynamical invariants), one by rotated labels (other intervals): falls,
    /// mean distance and mean time before falling, beside the thesis's tables 3.3
    /// and 3.4.
    Falls(FallsArgs),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RespawnChoice {
    /// Each robot as soon as it falls (the thesis's experiment 2, table 3.4).
    Each,
    /// Both once both have fallen (experiment 1, table 3.3).
    Both,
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
    respawn: RespawnChoice,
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

/// The recording's onsets: recorded, or sorted offline by the same code the
/// classify and FSM stages run.
fn onsets_of(
    rec: &hybrot_recording::Recording,
    settings: &Settings,
    resort: bool,
) -> anyhow::Result<(Vec<TimedOnset>, &'static str)> {
    if !resort && !rec.events.is_empty() {
        let onsets = rec
            .events
            .iter()
            .filter_map(|e| {
                let neuron = Label::NEURONS.into_iter().find(|l| l.name() == e.neuron)?;
                Some(TimedOnset {
                    neuron,
                    onset_sample: e.onset_sample,
                    decided_sample: e.decided_sample,
                })
            })
            .collect();
        return Ok((onsets, "recorded /fsm/events"));
    }
    let replayed = offline::front_end_of(rec, settings)?;
    let sort = match &settings.classify.method {
        Method::Threshold => offline::sort_threshold(&replayed, settings)?,
        Method::Model(m) => offline::sort_model(&replayed, settings, m)?,
    };
    let onsets = sort
        .onsets
        .iter()
        .map(|o| TimedOnset {
            neuron: o.neuron,
            onset_sample: o.onset_sample,
            decided_sample: o.decided_sample,
        })
        .collect();
    Ok((onsets, "offline sort of /acq/samples"))
}

fn falls(args: &FallsArgs) -> anyhow::Result<ExitCode> {
    let rec = crate::read_with_warning(&args.file)?;
    let settings = crate::sorting::settings_for(&rec, &args.file, args.config.as_deref())?;
    let rate = sample_rate_of(&rec);
    let (onsets, source) = onsets_of(&rec, &settings, args.resort)
        .with_context(|| format!("no burst onsets from {}", args.file.display()))?;
    let (first, last) = rec
        .samples
        .iter()
        .map(|b| (b.first_sample, b.first_sample + b.count as u64))
        .fold(None, |acc: Option<(u64, u64)>, (a, b)| {
            Some(acc.map_or((a, b), |(x, y)| (x.min(a), y.max(b))))
        })
        .or_else(|| {
            let lo = onsets.iter().map(|o| o.decided_sample).min()?;
            let hi = onsets.iter().map(|o| o.decided_sample).max()?;
            Some((lo, hi))
        })
        .with_context(|| format!("{} has no samples and no events", args.file.display()))?;
    let span_s = (last - first) as f64 / rate;
    let duration_s = (args.minutes * 60.0).min(span_s);
    if duration_s < args.minutes * 60.0 {
        eprintln!(
            "hybrot: {} holds {:.1} min; the experiment runs {:.1} min, not {}",
            args.file.display(),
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
    let respawn = match args.respawn {
        RespawnChoice::Each => Respawn::Each,
        RespawnChoice::Both => Respawn::Both,
    };
    let falls_settings = FallsSettings {
        gait: r.gait,
        calibration_cycles: r.calibration_cycles as usize,
        sample_rate_hz: rate,
        control_hz: r.rate_hz,
        respawn,
        start_sample: first,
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
    let live = live_run(&rec);
    if args.json {
        let mut json = json_of(&report, respawn, wall_s);
        if let Some(l) = &live {
            json["live_run"] = serde_json::json!({
                "duration_s": l.duration_s,
                "robots": l.robots.iter().map(tally_json(l.duration_s)).collect::<Vec<_>>(),
            });
        }
        println!("{}", serde_json::to_string_pretty(&json)?);
    } else {
        print!("{}", render(&report, respawn, source, wall_s));
        if let Some(l) = &live {
            print!("{}", render_live(l));
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// What the robots of a live run did, from the recording's `/robot/state`.
struct LiveRun {
    duration_s: f64,
    robots: Vec<RobotTally>,
}

fn live_run(rec: &hybrot_recording::Recording) -> Option<LiveRun> {
    let mut duration_s: f64 = 0.0;
    let robots: Vec<RobotTally> = rec
        .robot_states()
        .into_iter()
        .filter_map(|(rotation, states)| {
            let rotation = LabelRotation::ALL
                .into_iter()
                .find(|r| r.name() == rotation)?;
            let t0 = states.first()?.t_ns;
            let observed = states.iter().map(|s| ObservedState {
                t_s: s.t_ns.saturating_sub(t0) as f64 * 1e-9,
                distance_m: s.distance_m,
                fallen: s.fallen,
                falls: s.falls,
            });
            let walks = walks_from_states(observed);
            duration_s = duration_s.max(states.last()?.t_ns.saturating_sub(t0) as f64 * 1e-9);
            Some(RobotTally {
                rotation,
                walks,
                cycles: 0,
            })
        })
        .collect();
    (!robots.is_empty()).then_some(LiveRun { duration_s, robots })
}

fn show(v: Option<f64>, scale: f64) -> String {
    v.map_or("-".to_string(), |v| format!("{:.2}", v * scale))
}

fn render_live(l: &LiveRun) -> String {
    let mut out = format!(
        "\nthe live run's own robots (/robot/state, {:.1} min, respawn as the run's [robot] setting had it):\n\n\
         | robot | falls | falls / 30 min | mean distance before falling (cm) | mean time before falling (s) |\n|---|---|---|---|---|\n",
        l.duration_s / 60.0
    );
    for t in &l.robots {
        out.push_str(&format!(
            "| {} | {} | {:.1} | {} | {} |\n",
            robot_name(t),
            t.falls(),
            per_30_min(t, l.duration_s),
            show(t.mean_distance_before_falling_m(), 100.0),
            show(t.mean_time_before_falling_s(), 1.0),
        ));
    }
    out
}

fn tally_json(duration_s: f64) -> impl Fn(&RobotTally) -> serde_json::Value {
    move |t| {
        serde_json::json!({
            "rotation": t.rotation.name(),
            "cycles": t.cycles,
            "falls": t.falls(),
            "falls_per_30_min": per_30_min(t, duration_s),
            "mean_distance_before_falling_m": t.mean_distance_before_falling_m(),
            "mean_time_before_falling_s": t.mean_time_before_falling_s(),
            "walks": t.walks.iter().map(|w| serde_json::json!({
                "distance_m": w.distance_m, "duration_s": w.duration_s, "fell": w.fell,
            })).collect::<Vec<_>>(),
        })
    }
}

fn robot_name(t: &RobotTally) -> String {
    match t.rotation {
        LabelRotation::None => "invariants (real labels)".into(),
        other => format!("other intervals ({other} labels)"),
    }
}

/// Falls scaled to the thesis's 30 minutes.
fn per_30_min(t: &RobotTally, duration_s: f64) -> f64 {
    t.falls() as f64 * 1800.0 / duration_s.max(1e-9)
}

fn render(report: &FallsReport, respawn: Respawn, source: &str, wall_s: f64) -> String {
    let mut out = format!(
        "falls experiment: {:.1} min simulated in {:.1} s ({:.0}x real time), {} onsets from {source}, respawn {}\n\n",
        report.duration_s / 60.0,
        wall_s,
        report.duration_s / wall_s.max(1e-9),
        report.onsets_used,
        match respawn {
            Respawn::Each => "each (thesis table 3.4)",
            Respawn::Both => "both (thesis table 3.3)",
        }
    );
    out.push_str(
        "| robot | cycles | falls | falls / 30 min | mean distance before falling (cm) | mean time before falling (s) | thesis |\n|---|---|---|---|---|---|---|\n",
    );
    for (i, t) in report.robots.iter().enumerate() {
        let thesis = match respawn {
            Respawn::Each => format!("{} falls / 30 min", THESIS_EACH_FALLS[i]),
            Respawn::Both => format!("{} cm, {} s", THESIS_BOTH[i].0, THESIS_BOTH[i].1),
        };
        out.push_str(&format!(
            "| {} | {} | {} | {:.1} | {} | {} | {} |\n",
            robot_name(t),
            t.cycles,
            t.falls(),
            per_30_min(t, report.duration_s),
            show(t.mean_distance_before_falling_m(), 100.0),
            show(t.mean_time_before_falling_s(), 1.0),
            thesis
        ));
    }
    out
}

fn json_of(report: &FallsReport, respawn: Respawn, wall_s: f64) -> serde_json::Value {
    let robots: Vec<serde_json::Value> = report
        .robots
        .iter()
        .map(tally_json(report.duration_s))
        .collect();
    serde_json::json!({
        "duration_s": report.duration_s,
        "wall_s": wall_s,
        "onsets_used": report.onsets_used,
        "respawn": match respawn { Respawn::Each => "each", Respawn::Both => "both" },
        "robots": robots,
    })
}
