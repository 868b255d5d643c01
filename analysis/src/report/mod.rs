//! `hybrot report`: a recording as pictures (PNG and SVG, drawn with `plotters`)
//! and an `index.html` that shows them beside the run's summary.
//!
//! Three layers, so that what is drawn can be tested apart from the drawing:
//! * [`data`]: the figures' data (decimated traces, histogram bins, fitted lines),
//!   pure functions of a [`Recording`];
//! * [`draw`]: those data drawn into a PNG and an SVG in memory;
//! * [`build_report`] puts it together (and the HTML), [`write_report`] is the only
//!   function that writes files.
//!
//! The figures: the raw trace with the classifier's labels, the FSM's onsets and
//! the ground truth (thesis figures 3.3, 3.5); latency per hop, from
//! [`crate::hop_values`] (what `hybrot latency` summarises); the reaction time
//! against the budget (figure 3.11); intervals against the period with fitted lines
//! (figures 3.8, 3.9, from [`crate::interval_points`] and [`crate::invariants_report`]);
//! the robot's joint angles and oscillators; the robot's walk (`/robot/state`: distance
//! and hip angle per robot). A figure whose topics the recording
//! lacks is skipped, and the index says why.

pub mod data;
pub mod draw;
pub mod units;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use hybrot_recording::Recording;

use crate::invariants::{
    interval_points, invariants_report, render_invariants, IntervalSource, InvariantsReport,
};
use crate::latency::{
    hop_values, latency_report_with_samples, reaction_values_ms, render_text, sample_rate_hz,
};
use data::*;
use draw::*;

/// What to draw.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportOptions {
    /// Start of the trace figure, s of sample time; `None`: where the classifier
    /// starts (after the normaliser's calibration), [`default_from_s`].
    pub from_s: Option<f64>,
    /// Length of the trace figure, s.
    pub span_s: f64,
    /// Reaction-time budget, ms.
    pub budget_ms: f64,
    /// Where the intervals come from; `None`: truth when present, else events.
    pub source: Option<IntervalSource>,
    /// The recording's name, for titles.
    pub name: String,
}

impl Default for ReportOptions {
    fn default() -> Self {
        Self {
            from_s: None,
            span_s: 10.0,
            budget_ms: 250.0,
            source: None,
            name: "recording".into(),
        }
    }
}

/// One figure, drawn.
#[derive(Debug, Clone)]
pub struct Figure {
    /// File name without extension: `<stem>.png`, `<stem>.svg`.
    pub stem: String,
    pub title: String,
    /// What it shows, for the index.
    pub caption: String,
    pub rendered: Rendered,
}

/// A report ready to be written.
#[derive(Debug, Clone)]
pub struct Report {
    pub figures: Vec<Figure>,
    /// (figure, why it was not drawn).
    pub skipped: Vec<(String, String)>,
    pub html: String,
}

/// Why a report could not be made or written.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("drawing {figure}: {message}")]
    Draw { figure: String, message: String },
    #[error("{0} holds a report already: pass --force to overwrite it")]
    Exists(PathBuf),
    #[error("writing {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
}

fn figure(
    stem: &str,
    title: String,
    caption: String,
    drawing: &impl Draw,
) -> Result<Figure, ReportError> {
    let rendered = render(drawing).map_err(|message| ReportError::Draw {
        figure: stem.to_string(),
        message,
    })?;
    Ok(Figure {
        stem: stem.to_string(),
        title,
        caption,
        rendered,
    })
}

/// The figures drawn so far and the ones left out with the reason, in the order
/// the index lists them.
#[derive(Default)]
struct Sections {
    figures: Vec<Figure>,
    skipped: Vec<(String, String)>,
}

impl Sections {
    /// A figure left out is recorded with its reason, so the index explains the
    /// gap instead of leaving the reader to guess.
    fn skip(&mut self, what: &str, why: String) {
        self.skipped.push((what.to_string(), why));
    }
}

/// Draws every figure the recording has the data for and builds the index.
/// `samples` summarises every sample block of the run ([`SampleSummary::of`] a
/// whole recording; `hybrot report` streams them), while `rec.samples` need
/// hold only the blocks of the trace's span.
pub fn build_report(
    rec: &Recording,
    samples: SampleSummary,
    opts: &ReportOptions,
) -> Result<Report, ReportError> {
    let origin = samples.time_origin_ns(rec).unwrap_or(0);
    let from_s = opts.from_s.unwrap_or_else(|| default_from_s(rec, &samples));
    let rows = summary_rows(rec, &samples);
    let mut sections = Sections::default();
    trace_section(rec, from_s, samples.blocks > 0, opts, &mut sections)?;
    latency_section(rec, &opts.name, &mut sections)?;
    reaction_section(rec, opts, &mut sections)?;
    let invariants_text = interval_sections(rec, opts, &mut sections)?;
    joints_section(rec, origin, &opts.name, &mut sections)?;
    oscillators_section(rec, origin, &opts.name, &mut sections)?;
    robot_section(rec, origin, &opts.name, &mut sections)?;

    let Sections { figures, skipped } = sections;
    let replay = rec
        .run_info
        .as_ref()
        .is_some_and(|i| !i.replay_of.is_empty());
    let latency_text = render_text(&latency_report_with_samples(
        rec,
        opts.budget_ms,
        samples.sample_stats(replay),
    ));
    let html = index_html(
        rec,
        &rows,
        opts,
        &figures,
        &skipped,
        &latency_text,
        &invariants_text,
    );
    Ok(Report {
        figures,
        skipped,
        html,
    })
}

/// The trace's span, samples `[lo, hi)` at the recording's rate, for a reader
/// that keeps only those blocks.
pub fn trace_span_samples(rec: &Recording, from_s: f64, span_s: f64) -> (u64, u64) {
    let rate = sample_rate_hz(rec);
    (
        (from_s.max(0.0) * rate).floor() as u64,
        ((from_s.max(0.0) + span_s) * rate).ceil() as u64,
    )
}

/// Reads a run's sample blocks for the report in bounded memory: every block
/// into the returned [`SampleSummary`], and only those that overlap the trace's
/// span into `rec.samples` (read without its samples). Returns the summary and
/// the trace's start (s), which goes into [`ReportOptions::from_s`].
///
/// `open` starts a stream of the run's blocks. The span is known before the
/// samples when `opts.from_s` is given or the classifier's first label or event
/// fixes it (one pass); when it starts at the first sample, or the samples begin
/// after the classifier's first label, a second pass fetches its blocks.
pub fn gather_samples<I>(
    rec: &mut Recording,
    opts: &ReportOptions,
    mut open: impl FnMut() -> Result<I, hybrot_recording::RecordingError>,
) -> Result<(SampleSummary, f64), hybrot_recording::RecordingError>
where
    I: Iterator<Item = Result<hybrot_recording::SamplesBlock, hybrot_recording::RecordingError>>,
{
    rec.samples.clear();
    let rate = sample_rate_hz(rec);
    let guess = opts
        .from_s
        .or_else(|| classifier_start(rec).map(|s| s as f64 / rate));
    let mut summary = SampleSummary::new(rate);
    let mut kept = Vec::new();
    let guessed_span = guess.map(|from| trace_span_samples(rec, from, opts.span_s));
    for block in open()? {
        let block = block?;
        summary.push_block(&block);
        if let Some(span) = guessed_span {
            if overlaps(&block, span) {
                kept.push(block.to_record());
            }
        }
    }
    let from_s = opts.from_s.unwrap_or_else(|| default_from_s(rec, &summary));
    if guess != Some(from_s) {
        kept.clear();
        let span = trace_span_samples(rec, from_s, opts.span_s);
        for block in open()? {
            let block = block?;
            if overlaps(&block, span) {
                kept.push(block.to_record());
            }
        }
    }
    rec.samples = kept;
    Ok((summary, from_s))
}

fn overlaps(block: &hybrot_recording::SamplesBlock, (lo, hi): (u64, u64)) -> bool {
    block.first_sample < hi && block.first_sample + u64::from(block.count) > lo
}

/// The raw trace (thesis figures 3.3, 3.5): the one figure a reader checks the
/// classifier against, so it says what it cannot show (no labels, no truth).
fn trace_section(
    rec: &Recording,
    from_s: f64,
    has_samples: bool,
    opts: &ReportOptions,
    out: &mut Sections,
) -> Result<(), ReportError> {
    let name = &opts.name;
    match trace_data(rec, from_s, opts.span_s, 1300) {
        Some(d) => {
            let title = format!(
                "{name}: raw trace {:.1}–{:.1} s with detections",
                d.from_s, d.to_s
            );
            let caption = trace_caption(&d);
            out.figures.push(figure(
                "trace",
                title.clone(),
                caption,
                &TraceFigure { data: &d, title },
            )?);
        }
        None => out.skip(
            "raw trace",
            if !has_samples {
                "the recording has no /acq/samples".to_string()
            } else {
                format!(
                    "no samples from {from_s:.1} s for {:.1} s (--from / --span)",
                    opts.span_s
                )
            },
        ),
    }
    Ok(())
}

/// The trace's caption names the topics it drew from, and those it lacked, so a
/// plain grey trace is not mistaken for a classifier that found nothing.
fn trace_caption(d: &TraceData) -> String {
    let mut caption = format!(
        "Each recorded channel from {:.1} s to {:.1} s (sample time), min/max decimated \
         so every spike stays visible. ",
        d.from_s, d.to_s
    );
    caption += if d.has_labels {
        "The trace is coloured by the classifier's label (/classify/labels; LP blue, \
         PY red, PD green, grey noise); "
    } else {
        "The recording has no /classify/labels, so the trace is not coloured; "
    };
    caption += &format!(
        "vertical lines are the FSM's burst onsets (/fsm/events, {} in the span); ",
        d.onsets.len()
    );
    caption += if d.has_truth {
        "light bands are the ground-truth bursts (/truth/bursts). As thesis figures 3.3 and 3.5."
    } else {
        "the recording has no /truth/bursts, so no ground truth is shown. As thesis figures 3.3 and 3.5."
    };
    caption
}

/// Latency per hop, from the same values `hybrot latency` summarises, so the
/// histograms and the index's latency text cannot disagree.
fn latency_section(rec: &Recording, name: &str, out: &mut Sections) -> Result<(), ReportError> {
    let hops: Vec<HopHistogram> = hop_values(rec)
        .iter()
        .filter_map(|(n, v)| hop_histogram(n, v))
        .collect();
    if hops.is_empty() {
        out.skip(
            "latency per hop",
            "no traced messages: the recording has no /fsm/events and no /inject/output \
             commands"
                .into(),
        );
        return Ok(());
    }
    let title = format!("{name}: latency per hop");
    let caption = format!(
        "The {} hops `hybrot latency` reports (from the stamps of /fsm/events and of the \
         /inject/output commands), each a histogram on a log axis (µs) with its p50 and p99.",
        hops.len()
    );
    out.figures.push(figure(
        "latency",
        title.clone(),
        caption,
        &HopsFigure { hops: &hops, title },
    )?);
    Ok(())
}

/// The reaction time against the budget (thesis figure 3.11): the closed loop's
/// one end-to-end number, so the caption counts the misses.
fn reaction_section(
    rec: &Recording,
    opts: &ReportOptions,
    out: &mut Sections,
) -> Result<(), ReportError> {
    let name = &opts.name;
    match reaction_histogram(&reaction_values_ms(rec), opts.budget_ms) {
        Some(r) => {
            let title = format!(
                "{name}: reaction time against the {} ms budget",
                opts.budget_ms
            );
            let caption = format!(
                "Burst onset acquired → current written (/inject/output commands), log axis, with \
                 the {} ms budget; as thesis figure 3.11. {} of {} over budget.",
                opts.budget_ms, r.over_budget, r.count
            );
            out.figures.push(figure(
                "reaction",
                title.clone(),
                caption,
                &ReactionFigure { data: &r, title },
            )?);
        }
        None => out.skip(
            "reaction time",
            "no /inject/output command with a cause (no burst led to a write)".into(),
        ),
    }
    Ok(())
}

/// One of the two interval figures: which intervals it shows and where the
/// thesis has it.
struct IntervalFigureSpec {
    stem: &'static str,
    invariant: bool,
    title: &'static str,
    thesis_figure: &'static str,
}

/// The invariants apart from the other intervals, as the thesis separates them.
const INTERVAL_FIGURES: [IntervalFigureSpec; 2] = [
    IntervalFigureSpec {
        stem: "invariants",
        invariant: true,
        title: "dynamical invariants against the period",
        thesis_figure: "3.8",
    },
    IntervalFigureSpec {
        stem: "intervals",
        invariant: false,
        title: "other intervals against the period",
        thesis_figure: "3.9",
    },
];

/// Intervals against the period (thesis figures 3.8, 3.9). Both figures and the
/// index's text come from one invariants report, so the R² drawn is the R²
/// `hybrot invariants` prints; returns that text.
fn interval_sections(
    rec: &Recording,
    opts: &ReportOptions,
    out: &mut Sections,
) -> Result<String, ReportError> {
    let source = opts
        .source
        .unwrap_or_else(|| IntervalSource::default_for(rec));
    let invariants = invariants_report(rec, source);
    let invariants_text = match &invariants {
        Ok(r) => render_invariants(r),
        Err(e) => format!("{e}\n"),
    };
    match (&invariants, interval_points(rec, source)) {
        (Ok(report), Ok(points)) if report.cycles >= 2 => {
            let scatters: Vec<(IntervalScatter, Option<f64>)> = points
                .iter()
                .map(|p| {
                    let r2 = report.interval(&p.key).and_then(|f| f.r2);
                    (interval_scatter(p), r2)
                })
                .collect();
            for spec in &INTERVAL_FIGURES {
                out.figures.push(interval_figure(
                    &opts.name, spec, &scatters, report, source,
                )?);
            }
        }
        (Ok(report), _) => {
            let why = format!(
                "only {} complete cycles (2 needed for a fit)",
                report.cycles
            );
            out.skip("dynamical invariants", why.clone());
            out.skip("other intervals", why);
        }
        (Err(e), _) => {
            out.skip("dynamical invariants", e.to_string());
            out.skip("other intervals", e.to_string());
        }
    }
    Ok(invariants_text)
}

/// One interval figure, its panels the scatters `spec` selects; the caption warns
/// when intervals rest on estimated burst offsets rather than measured ones.
fn interval_figure(
    name: &str,
    spec: &IntervalFigureSpec,
    scatters: &[(IntervalScatter, Option<f64>)],
    report: &InvariantsReport,
    source: IntervalSource,
) -> Result<Figure, ReportError> {
    let panels: Vec<(&IntervalScatter, Option<f64>)> = scatters
        .iter()
        .filter(|(s, _)| s.invariant == spec.invariant)
        .map(|(s, r)| (s, *r))
        .collect();
    let names: Vec<&str> = panels.iter().map(|(s, _)| s.name.as_str()).collect();
    let title = format!("{name}: {}", spec.title);
    let caption = format!(
        "{} against the period, cycle by cycle, with the fitted line and R² (as \
         `hybrot invariants`, source {}); as thesis figure {}.{}",
        names.join(", "),
        report.source,
        spec.thesis_figure,
        if spec.invariant || source == IntervalSource::Truth {
            ""
        } else {
            " Intervals marked (est.) use burst offsets estimated from the labels."
        }
    );
    let subtitle = format!(
        "source {} ({} cycles); the line is the least-squares fit of interval on period",
        report.source, report.cycles
    );
    figure(
        spec.stem,
        title.clone(),
        caption,
        &ScatterFigure {
            panels,
            title,
            subtitle,
        },
    )
}

/// The servo targets, one panel per controller, so the controller on the real
/// labels can be set against those on rotated labels.
fn joints_section(
    rec: &Recording,
    origin: u64,
    name: &str,
    out: &mut Sections,
) -> Result<(), ReportError> {
    let joints = joint_series(rec, origin);
    if joints.is_empty() {
        out.skip(
            "joint angles",
            "the recording has no /control/joints (robot disabled?)".into(),
        );
        return Ok(());
    }
    let title = format!("{name}: the robot's joint angles");
    let rotations: Vec<&str> = joints.iter().map(|j| j.rotation.as_str()).collect();
    let caption = format!(
        "The four servo targets of /control/joints (degrees) over time, one panel per \
         controller (rotation {}); the dashed black line is where the controller's invariant \
         calibration ended.",
        rotations.join(", ")
    );
    out.figures.push(figure(
        "joints",
        title.clone(),
        caption,
        &SeriesFigure {
            panels: &joints,
            title,
            subtitle: "servo targets, degrees".into(),
            y_desc: "angle (°)".into(),
        },
    )?);
    Ok(())
}

/// The controllers' oscillator outputs, a figure apart from the joints because a
/// recording may carry either topic without the other.
fn oscillators_section(
    rec: &Recording,
    origin: u64,
    name: &str,
    out: &mut Sections,
) -> Result<(), ReportError> {
    let oscillators = oscillator_series(rec, origin);
    if oscillators.is_empty() {
        out.skip(
            "oscillators",
            "the recording has no /control/oscillators".into(),
        );
        return Ok(());
    }
    let title = format!("{name}: the robot's oscillators");
    let caption = "θ = x + r·sin(φ + phase) of each oscillator (/control/oscillators, \
                   degrees) over time, one panel per controller."
        .to_string();
    out.figures.push(figure(
        "oscillators",
        title.clone(),
        caption,
        &SeriesFigure {
            panels: &oscillators,
            title,
            subtitle: "oscillator outputs θ, degrees".into(),
            y_desc: "θ (°)".into(),
        },
    )?);
    Ok(())
}

/// The robot's walk (`/robot/state`): the experiment's outcome, distance and
/// falls per robot, beside the commands that produced it.
fn robot_section(
    rec: &Recording,
    origin: u64,
    name: &str,
    out: &mut Sections,
) -> Result<(), ReportError> {
    let Some(robots) = robot_series(rec, origin) else {
        out.skip(
            "robot",
            "the recording has no /robot/state (robot.kind = \"none\"?)".into(),
        );
        return Ok(());
    };
    let title = format!("{name}: the robot's walk");
    let names: Vec<&str> = robots.hip_angle.iter().map(|s| s.0.as_str()).collect();
    let caption = format!(
        "/robot/state over time, one line per robot ({}): the distance walked since \
         the last respawn (m) and the hip body's angle to the vertical (degrees; a \
         robot has fallen at ±45°).",
        names.join(", ")
    );
    out.figures.push(figure(
        "robot",
        title.clone(),
        caption,
        &RobotFigure {
            data: &robots,
            title,
            subtitle: "distance and hip angle".into(),
        },
    )?);
    Ok(())
}

/// Escapes text for HTML.
pub fn escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            _ => out.push(c),
        }
    }
    out
}

/// The run's summary rows: (what, value).
pub fn summary_rows(rec: &Recording, samples: &SampleSummary) -> Vec<(String, String)> {
    let mut rows = Vec::new();
    let rate = sample_rate_hz(rec);
    match &rec.run_info {
        Some(i) => {
            rows.push(("hybrot version".into(), i.hybrot_version.clone()));
            rows.push(("config file".into(), i.config_file.clone()));
            rows.push((
                "card".into(),
                format!(
                    "{}{}",
                    i.card,
                    if i.card_timing.is_empty() {
                        String::new()
                    } else {
                        format!(" ({} timing)", i.card_timing)
                    }
                ),
            ));
            rows.push(("sample rate".into(), format!("{} Hz", i.sample_rate_hz)));
            rows.push(("channels".into(), i.channels.join(", ")));
            let classifier = if i.classifier.is_empty() {
                "-".to_string()
            } else if i.model_file.is_empty() {
                i.classifier.clone()
            } else {
                format!("{} ({})", i.classifier, i.model_file)
            };
            rows.push(("classifier".into(), classifier));
        }
        None => rows.push(("run info".into(), "none (/run/info missing)".into())),
    }
    if let (Some(first), Some(last)) = (samples.first_sample(), samples.end) {
        rows.push((
            "samples".into(),
            format!(
                "{} in {} blocks, samples {first}..={} = {:.2} s of sample time",
                samples.samples,
                samples.blocks,
                last.saturating_sub(1),
                (last - first) as f64 / rate
            ),
        ));
    }
    if let Some((a, b)) = samples.acquired_ns {
        rows.push((
            "acquisition wall time".into(),
            format!("{:.2} s", crate::latency::diff_ns(b, a) / 1e9),
        ));
    }
    if let Some(d) = &rec.damage {
        rows.push(("damage".into(), d.clone()));
    }
    for (topic, n) in &rec.undecodable {
        rows.push(("undecodable".into(), format!("{n} messages on {topic}")));
    }
    rows
}

fn index_html(
    rec: &Recording,
    rows: &[(String, String)],
    opts: &ReportOptions,
    figures: &[Figure],
    skipped: &[(String, String)],
    latency_text: &str,
    invariants_text: &str,
) -> String {
    let mut h = String::new();
    let title = format!("Hybrot report: {}", opts.name);
    let _ = write!(
        h,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n\
         <title>{}</title>\n<style>\n\
         body {{ font-family: sans-serif; max-width: 1450px; margin: 1em auto; padding: 0 1em; }}\n\
         table {{ border-collapse: collapse; }} td, th {{ padding: 2px 10px; text-align: left; \
         border-bottom: 1px solid #ddd; }}\n\
         img {{ max-width: 100%; border: 1px solid #ccc; }} pre {{ background: #f6f6f6; \
         padding: 8px; overflow-x: auto; }}\n\
         .skipped {{ color: #a00; }}\n</style>\n</head>\n<body>\n<h1>{}</h1>\n",
        escape(&title),
        escape(&title)
    );
    h += "<h2>Run</h2>\n<table>\n";
    for (k, v) in rows {
        let _ = writeln!(h, "<tr><th>{}</th><td>{}</td></tr>", escape(k), escape(v));
    }
    h += "</table>\n<h3>Messages per topic</h3>\n<table>\n";
    for (topic, n) in &rec.topics {
        let _ = writeln!(
            h,
            "<tr><td><code>{}</code></td><td>{n}</td></tr>",
            escape(topic)
        );
    }
    h += "</table>\n<h2>Figures</h2>\n";
    if !figures.is_empty() {
        h += "<ul>\n";
        for f in figures {
            let _ = writeln!(
                h,
                "<li><a href=\"#{0}\">{1}</a></li>",
                escape(&f.stem),
                escape(&f.title)
            );
        }
        h += "</ul>\n";
    }
    if !skipped.is_empty() {
        h += "<p>Not drawn:</p>\n<ul class=\"skipped\">\n";
        for (what, why) in skipped {
            let _ = writeln!(h, "<li>{}: {}</li>", escape(what), escape(why));
        }
        h += "</ul>\n";
    }
    for f in figures {
        let _ = write!(
            h,
            "<h3 id=\"{0}\">{1}</h3>\n<p>{2}</p>\n<p><a href=\"{0}.svg\"><img src=\"{0}.png\" \
             alt=\"{1}\"></a><br><a href=\"{0}.png\">PNG</a> · <a href=\"{0}.svg\">SVG</a></p>\n",
            escape(&f.stem),
            escape(&f.title),
            escape(&f.caption)
        );
    }
    let _ = write!(
        h,
        "<h2>Latency (hybrot latency)</h2>\n<pre>{}</pre>\n\
         <h2>Intervals against the period (hybrot invariants)</h2>\n<pre>{}</pre>\n</body>\n</html>\n",
        escape(latency_text),
        escape(invariants_text)
    );
    h
}

/// Writes the report's files into `dir` (created if missing): `<stem>.png` and
/// `<stem>.svg` per figure and `index.html`. A directory that holds an
/// `index.html` already is refused unless `overwrite`. Returns the files written.
pub fn write_report(
    report: &Report,
    dir: &Path,
    overwrite: bool,
) -> Result<Vec<PathBuf>, ReportError> {
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| ReportError::Io { path, source }
    };
    let index = dir.join("index.html");
    if index.exists() && !overwrite {
        return Err(ReportError::Exists(dir.to_path_buf()));
    }
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let mut written = Vec::new();
    for f in &report.figures {
        let png = dir.join(format!("{}.png", f.stem));
        std::fs::write(&png, &f.rendered.png).map_err(io(&png))?;
        let svg = dir.join(format!("{}.svg", f.stem));
        std::fs::write(&svg, &f.rendered.svg).map_err(io(&svg))?;
        written.extend([png, svg]);
    }
    std::fs::write(&index, &report.html).map_err(io(&index))?;
    written.push(index);
    Ok(written)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use std::collections::BTreeMap;

    use hybrot_recording::*;

    use super::*;

    const RATE: u64 = 1000;

    fn trace(sample: u64) -> TraceRecord {
        let t = sample * 1_000_000;
        TraceRecord {
            origin_sample: sample,
            t_acq_ns: t,
            stamps: vec![
                StampRecord {
                    stage: "acquire".into(),
                    recv_ns: t,
                    pub_ns: t + 50_000,
                },
                StampRecord {
                    stage: "window".into(),
                    recv_ns: t + 60_000,
                    pub_ns: t + 61_000,
                },
            ],
        }
    }

    /// 20 s at 1 kHz: one channel, LP/PY/PD bursts with a period that varies
    /// (intervals linear in it), labels, events and truth; with the robot's topics
    /// when `robot`.
    fn recording(robot: bool) -> Recording {
        let mut rec = Recording {
            run_info: Some(RunInfoRecord {
                hybrot_version: "test".into(),
                config_file: "t.toml".into(),
                config_toml: String::new(),
                sample_rate_hz: RATE as f64,
                channels: vec!["extracellular".into()],
                card: "synthetic".into(),
                card_timing: "software".into(),
                started_ns: 0,
                classifier: "threshold".into(),
                model_file: String::new(),
                ..RunInfoRecord::default()
            }),
            ..Default::default()
        };
        let n = 20 * RATE;
        for first in (0..n).step_by(100) {
            let mut channels = BTreeMap::new();
            channels.insert(
                "extracellular".to_string(),
                (first..first + 100)
                    .map(|k| ((k as f32) * 0.3).sin() * 0.1)
                    .collect(),
            );
            rec.samples.push(SamplesRecord {
                first_sample: first,
                count: 100,
                t_first_ns: first * 1_000_000,
                t_acq_ns: (first + 99) * 1_000_000,
                channels,
            });
        }
        let mut t = 0u64;
        let mut seq = 0;
        for c in 0..18u64 {
            let period = 900 + (c * 37) % 200; // samples
            for (neuron, on, off) in [
                ("LP", 0, period / 5),
                ("PY", period * 3 / 10, period / 2),
                ("PD", period * 6 / 10, period * 8 / 10),
            ] {
                rec.truth_bursts.push(TruthBurstRecord {
                    neuron: neuron.into(),
                    onset_sample: t + on,
                    offset_sample: t + off,
                });
                rec.labels.push(LabelRunRecord {
                    neuron: neuron.into(),
                    first_sample: t + on,
                    last_sample: t + off,
                });
                seq += 1;
                rec.events.push(BurstEventRecord {
                    seq,
                    neuron: neuron.into(),
                    onset_sample: t + on,
                    decided_sample: t + on + 2,
                    t_acq_onset_ns: (t + on) * 1_000_000,
                    t_acq_ns: (t + on + 2) * 1_000_000,
                    t_pub_ns: (t + on + 2) * 1_000_000 + 70_000,
                    trace: trace(t + on + 2),
                });
            }
            t += period;
        }
        if robot {
            for k in 0..2000u64 {
                let a = (k as f64 * 0.05).sin();
                rec.joints.push(JointsRecord {
                    seq: k,
                    rotation: "none".into(),
                    t_ns: k * 10_000_000,
                    calibrated: k > 1000,
                    hip_left_rad: a,
                    hip_right_rad: -a,
                    knee1_rad: a * 0.5,
                    knee2_rad: a * 0.5,
                    trace: trace(k * 10),
                });
            }
            for k in 0..1200u64 {
                for (rotation, speed) in [("none", 0.01), ("forward", 0.004)] {
                    let d = (k % 600) as f64 * speed;
                    rec.robot_states.push(RobotStateRecord {
                        seq: k,
                        rotation: rotation.into(),
                        source: "sim".into(),
                        t_ns: k * 16_666_667,
                        joint_seq: Some(k),
                        fallen: k % 600 == 599,
                        falls: k / 600,
                        gyro_rad: (k as f64 * 0.03).sin() * 0.5,
                        servo_hip_left_rad: 0.0,
                        servo_hip_right_rad: 0.0,
                        servo_knee_left_rad: 0.0,
                        servo_knee_right_rad: 0.0,
                        x_m: d,
                        y_m: 0.1,
                        distance_m: d,
                        trace: trace(k * 10),
                    });
                }
            }
        }
        for (topic, count) in [
            (TOPIC_SAMPLES, rec.samples.len()),
            (TOPIC_EVENTS, rec.events.len()),
            (TOPIC_JOINTS, rec.joints.len()),
        ] {
            if count > 0 {
                rec.topics.insert(topic.to_string(), count as u64);
            }
        }
        rec
    }

    #[test]
    fn the_fitted_r2_is_the_invariants_report_s() {
        let rec = recording(false);
        for source in [IntervalSource::Truth, IntervalSource::Events] {
            let report = invariants_report(&rec, source).unwrap();
            assert!(report.cycles >= 10, "{} cycles", report.cycles);
            for p in interval_points(&rec, source).unwrap() {
                assert_eq!(p.points.len(), report.cycles);
                let fit = interval_scatter(&p).fit.map(|f| f.r_squared);
                let reported = report.interval(&p.key).unwrap().r2;
                match (fit, reported) {
                    (Some(a), Some(b)) => assert!((a - b).abs() < 1e-12, "{}: {a} vs {b}", p.key),
                    (a, b) => assert_eq!(a, b, "{}", p.key),
                }
            }
        }
    }

    #[test]
    fn hop_values_are_what_the_latency_report_summarises() {
        let rec = recording(false);
        let report = crate::latency::latency_report(&rec, 250.0);
        let values = hop_values(&rec);
        assert_eq!(values.len(), report.hops.len());
        for ((name, v), hop) in values.iter().zip(&report.hops) {
            assert_eq!(name, &hop.name);
            assert_eq!(
                crate::Distribution::from_values(v.clone()).as_ref(),
                Some(&hop.dist)
            );
        }
    }

    #[test]
    fn a_report_draws_what_the_recording_has_and_says_what_it_lacks() {
        let rec = recording(true);
        let report =
            build_report(&rec, SampleSummary::of(&rec), &ReportOptions::default()).unwrap();
        let stems: Vec<&str> = report.figures.iter().map(|f| f.stem.as_str()).collect();
        assert_eq!(
            stems,
            [
                "trace",
                "latency",
                "invariants",
                "intervals",
                "joints",
                "robot"
            ]
        );
        for f in &report.figures {
            assert!(
                f.rendered.png.starts_with(b"\x89PNG\r\n\x1a\n"),
                "{}",
                f.stem
            );
            assert!(
                f.rendered.png.len() > 5_000,
                "{}: {} bytes",
                f.stem,
                f.rendered.png.len()
            );
            assert!(f.rendered.svg.starts_with("<svg"), "{}", f.stem);
            assert!(report.html.contains(&format!("src=\"{}.png\"", f.stem)));
        }
        let skipped: Vec<&str> = report.skipped.iter().map(|s| s.0.as_str()).collect();
        assert_eq!(skipped, ["reaction time", "oscillators"]);
        assert!(report.html.contains("/control/oscillators"));
        assert!(report.html.contains("Not drawn"));
        // Without the robot: the joints and the walk are skipped too.
        let report = report_of(&recording(false));
        assert!(report.skipped.iter().any(|s| s.0 == "joint angles"));
        assert!(report.skipped.iter().any(|s| s.0 == "robot"));
    }

    #[test]
    fn the_walk_has_one_line_per_robot_real_labels_first() {
        let rec = recording(true);
        let r = robot_series(&rec, time_origin_ns(&rec).unwrap()).unwrap();
        let names: Vec<&str> = r.distance.iter().map(|s| s.0.as_str()).collect();
        assert_eq!(names, ["real labels", "labels rotated forward"]);
        assert_eq!(
            r.falls,
            [
                ("real labels".into(), 1),
                ("labels rotated forward".into(), 1)
            ]
        );
        // Distance in metres, angle in degrees, on the run's clock.
        let (t, d) = r.distance[0].1[599];
        assert!((t - 599.0 * 0.016_666_667).abs() < 1e-6, "{t}");
        assert!((d - 5.99).abs() < 1e-9, "{d}");
        let peak = r.hip_angle[0].1.iter().map(|p| p.1).fold(0.0, f64::max);
        assert!((peak - 0.5f64.to_degrees()).abs() < 0.1, "{peak}");
        assert!(robot_series(&recording(false), 0).is_none());
    }

    #[test]
    fn the_trace_starts_after_calibration_and_keeps_its_events() {
        let mut rec = recording(false);
        rec.labels.retain(|l| l.first_sample >= 2000);
        assert!(
            (data::default_from_s(&rec, &SampleSummary::of(&rec))
                - rec.labels[0].first_sample as f64 / 1000.0)
                .abs()
                < 1e-12
        );
        let d = trace_data(&rec, 2.0, 5.0, 200).unwrap();
        assert_eq!((d.from_s, d.to_s), (2.0, 7.0));
        let expected = rec
            .events
            .iter()
            .filter(|e| (2000..7000).contains(&e.onset_sample))
            .count();
        assert_eq!(d.onsets.len(), expected);
        assert!(d.channels[0]
            .pieces
            .iter()
            .any(|p| p.0.as_deref() == Some("PD")));
        assert!(trace_data(&rec, 100.0, 5.0, 200).is_none(), "past the end");
    }

    #[test]
    fn writing_refuses_an_existing_report_unless_forced() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("r");
        let report = report_of(&recording(false));
        let written = write_report(&report, &out, false).unwrap();
        assert_eq!(written.len(), 2 * report.figures.len() + 1);
        assert!(matches!(
            write_report(&report, &out, false),
            Err(ReportError::Exists(_))
        ));
        write_report(&report, &out, true).unwrap();
    }

    fn report_of(rec: &Recording) -> Report {
        build_report(rec, SampleSummary::of(rec), &ReportOptions::default()).unwrap()
    }

    /// The report of `rec` with its samples gathered as `hybrot report` streams
    /// them, and how many passes over the blocks it took.
    fn gathered_report(rec: &Recording, opts: &ReportOptions) -> (Report, Recording, usize) {
        let mut without = rec.clone();
        without.samples.clear();
        let mut passes = 0;
        let (summary, from_s) = gather_samples(&mut without, opts, || {
            passes += 1;
            let mut names = None;
            Ok(rec
                .samples
                .iter()
                .map(|b| {
                    let block = SamplesBlock::from_record(b.clone(), names.as_ref());
                    names = Some(block.names.clone());
                    Ok(block)
                })
                .collect::<Vec<_>>()
                .into_iter())
        })
        .unwrap();
        let opts = ReportOptions {
            from_s: Some(from_s),
            ..opts.clone()
        };
        (
            build_report(&without, summary, &opts).unwrap(),
            without,
            passes,
        )
    }

    fn assert_same_report(a: &Report, b: &Report) {
        assert_eq!(a.html, b.html);
        assert_eq!(a.figures.len(), b.figures.len());
        for (x, y) in a.figures.iter().zip(&b.figures) {
            assert_eq!(x.stem, y.stem);
            assert!(x.rendered.svg == y.rendered.svg, "{} differs", x.stem);
        }
    }

    #[test]
    fn gathered_samples_keep_the_traces_span_and_give_the_whole_recordings_report() {
        let rec = recording(true);
        let whole = report_of(&rec);
        let (gathered, kept, passes) = gathered_report(&rec, &ReportOptions::default());
        assert_same_report(&whole, &gathered);
        // The classifier's first label fixes the span: one pass, and only the
        // blocks of the 10 s trace (of 20 s) kept.
        assert_eq!(passes, 1);
        let span = trace_span_samples(&rec, default_from_s(&rec, &SampleSummary::of(&rec)), 10.0);
        assert!(!kept.samples.is_empty());
        assert!(
            kept.samples.len() < rec.samples.len() * 6 / 10,
            "{}",
            kept.samples.len()
        );
        assert!(kept
            .samples
            .iter()
            .all(|b| b.first_sample < span.1 && b.first_sample + u64::from(b.count) > span.0));

        // Without labels or events the trace starts at the first sample, which
        // only the blocks tell: a second pass.
        let mut unlabelled = rec.clone();
        unlabelled.labels.clear();
        unlabelled.events.clear();
        let (gathered, _, passes) = gathered_report(&unlabelled, &ReportOptions::default());
        assert_same_report(&report_of(&unlabelled), &gathered);
        assert_eq!(passes, 2);

        // Samples that begin after the first label: the start moves to them.
        let mut late = rec.clone();
        late.samples.retain(|b| b.first_sample >= 5000);
        let (gathered, kept, passes) = gathered_report(&late, &ReportOptions::default());
        assert_same_report(&report_of(&late), &gathered);
        assert_eq!((passes, kept.samples[0].first_sample), (2, 5000));

        // An explicit --from: one pass.
        let opts = ReportOptions {
            from_s: Some(3.0),
            ..ReportOptions::default()
        };
        let (gathered, _, passes) = gathered_report(&unlabelled, &opts);
        let whole = build_report(&unlabelled, SampleSummary::of(&unlabelled), &opts).unwrap();
        assert_same_report(&whole, &gathered);
        assert_eq!(passes, 1);
    }

    #[test]
    fn html_is_escaped() {
        assert_eq!(escape("<a & \"b\">"), "&lt;a &amp; &quot;b&quot;&gt;");
    }
}
