//! Latency analysis: pure functions over a [`Recording`].
//!
//! Definitions (mirrored by `scripts/check_recording.py`, which must agree):
//! * hops, in µs, from trace stamps. For the first stamp `s0`:
//!   "sample→`<s0>` publish" = s0.pub_ns − trace.t_acq_ns; for consecutive stamps
//!   a, b: "a→b" = b.recv_ns − a.pub_ns and "b processing" = b.pub_ns −
//!   b.recv_ns; for outputs also "`<last>` write" = t_write_ns − last.recv_ns.
//!   Hops that involve only acquire…fsm come from `/fsm/events`; hops that
//!   involve control or inject come from `/inject/output` records with reason
//!   "command" (every other hop of an output would count an event twice).
//! * event processing (µs) = t_pub_ns − t_acq_ns of each event.
//! * reaction (ms) = (t_write_ns − t_acq_onset_ns)/1e6 of each output with
//!   reason "command" and a cause (both `cause_onset_sample` and
//!   `t_acq_onset_ns` present).
//! * Differences of u64 nanoseconds are taken exactly (i128), then converted
//!   to f64 and divided by 1e3 (µs) or 1e6 (ms).

use hybrot_algo::latency_histogram::LatencyHistogram;
use std::collections::{BTreeMap, HashMap};
use std::fmt::Write as _;

use serde::{Deserialize, Serialize};

use crate::stats::Distribution;
use hybrot_algo::{Label, WriteReason};
use hybrot_recording::records::{BurstEventRecord, TraceRecord, TruthBurstRecord};
use hybrot_recording::Recording;

/// Pipeline order of the stages, for ordering hops.
pub const STAGES: [&str; 6] = ["acquire", "window", "classify", "fsm", "control", "inject"];

/// Used when the recording has no `/run/info`: Hybrot's nominal rate.
pub const DEFAULT_SAMPLE_RATE_HZ: f64 = 10_000.0;

/// How many gaps [`SampleStats::gaps`] lists (all are counted).
pub const MAX_GAPS_LISTED: usize = 1000;

/// Minimum distance (s) between an event onset and a truth burst onset for a match.
pub const MATCH_WINDOW_S: f64 = 0.3;

/// Sample counts of one channel.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChannelStats {
    /// Values recorded for this channel (sum of block lengths).
    pub samples: u64,
    /// Lowest sample index with a value.
    pub first_sample: Option<u64>,
    /// Highest sample index with a value.
    pub last_sample: Option<u64>,
}

/// A discontinuity between consecutive `/acq/samples` blocks (file order):
/// the block started at `got` instead of `expected` = previous first_sample +
/// previous count.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Gap {
    pub expected: u64,
    pub got: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct SampleStats {
    pub blocks: usize,
    pub channels: BTreeMap<String, ChannelStats>,
    /// The first [`MAX_GAPS_LISTED`] gaps.
    pub gaps: Vec<Gap>,
    /// All gaps.
    pub gap_count: usize,
    /// Samples skipped by forward gaps (sum of got − expected where got > expected).
    pub missing_samples: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HopStats {
    pub name: String,
    /// Always "us".
    pub unit: String,
    pub dist: Distribution,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LatencyReport {
    pub sample_rate_hz: f64,
    pub samples: SampleStats,
    /// In pipeline order.
    pub hops: Vec<HopStats>,
    /// Sample to event (`t_pub − t_acq`), µs. This, `reaction_ms` and each hop
    /// are HDR summaries: their percentiles are at most
    /// `percentile_precision` (relative) above the exact nearest-rank values.
    pub event_processing_us: Option<Distribution>,
    /// Per neuron: decided_sample − matched truth onset_sample.
    pub detection_delay_samples: BTreeMap<String, Distribution>,
    pub truth_bursts_missed: BTreeMap<String, usize>,
    pub events_unmatched: BTreeMap<String, usize>,
    pub reaction_ms: Option<Distribution>,
    pub budget_ms: f64,
    /// reaction p99 <= budget (true when there are no reactions).
    pub within_budget: bool,
    pub events_by_neuron: BTreeMap<String, usize>,
    /// LP→PY→PD→LP sequences among events ordered by onset_sample.
    pub complete_cycles: usize,
    /// Number of `/inject/output` records.
    pub outputs: usize,
    pub damage: Option<String>,
    /// How much the machine stalled threads during the run (put beside any tail).
    pub stall_baseline: Option<StallSummary>,
    /// Samples the acquisition stage took more than a period late (its last health report).
    pub missed_deadlines: Option<u64>,
    /// Coverage and timing of the samples (absent in reports made before it existed).
    #[serde(default)]
    pub sample_clock: Option<crate::sample_clock::SampleClockStats>,
    /// How far (relative) the latency percentiles may lie above the exact
    /// values: `hybrot_algo::latency_histogram::RELATIVE_PRECISION`; 0 in
    /// reports made before HDR histograms (exact).
    #[serde(default)]
    pub percentile_precision: f64,
}

/// The `/run/stalls` records of a run, summed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StallSummary {
    /// Time the probe covered, s.
    pub seconds: f64,
    pub probe_period_us: f64,
    pub wakeups: u64,
    /// Probe wake-ups more than 1 ms late.
    pub stalls_over_1ms: u64,
    /// Their total lateness, ms, and as a fraction of the covered time.
    pub stalled_ms: f64,
    pub stalled_fraction: f64,
    pub max_stall_ms: f64,
}

/// Sums the recorder's stall probe over the run; None when it recorded none.
pub fn stall_summary(rec: &Recording) -> Option<StallSummary> {
    if rec.stalls.is_empty() {
        return None;
    }
    let span: u64 = rec.stalls.iter().map(|s| s.span_ns).sum();
    let late: u64 = rec.stalls.iter().map(|s| s.late_total_ns).sum();
    Some(StallSummary {
        seconds: span as f64 / 1e9,
        probe_period_us: rec.stalls[0].period_ns as f64 / 1e3,
        wakeups: rec.stalls.iter().map(|s| s.wakeups).sum(),
        stalls_over_1ms: rec.stalls.iter().map(|s| s.late_over_1ms).sum(),
        stalled_ms: late as f64 / 1e6,
        stalled_fraction: if span > 0 {
            late as f64 / span as f64
        } else {
            0.0
        },
        max_stall_ms: rec.stalls.iter().map(|s| s.max_late_ns).max().unwrap_or(0) as f64 / 1e6,
    })
}

/// One line for a text report.
pub fn render_stalls(out: &mut String, stalls: Option<&StallSummary>, missed: Option<u64>) {
    if let Some(s) = stalls {
        let _ = writeln!(
            out,
            "stall baseline (probe sleeping {:.0} us, {:.1} s): {} wake-ups > 1 ms late, {:.1} ms stalled ({:.2} %), max {:.1} ms",
            s.probe_period_us,
            s.seconds,
            s.stalls_over_1ms,
            s.stalled_ms,
            100.0 * s.stalled_fraction,
            s.max_stall_ms
        );
    }
    if let Some(m) = missed {
        let _ = writeln!(
            out,
            "acquisition: {m} samples taken more than one period late"
        );
    }
}

/// The acquisition stage's missed deadlines, from its last health report.
pub fn missed_deadlines(rec: &Recording) -> Option<u64> {
    rec.health
        .get("acquire")
        .and_then(|h| h.last())
        .map(|h| h.missed_deadlines)
}

/// The recording's sample rate (from `/run/info`, else the nominal 10 kHz).
pub fn sample_rate_hz(rec: &Recording) -> f64 {
    rec.run_info
        .as_ref()
        .map(|r| r.sample_rate_hz)
        .filter(|r| r.is_finite() && *r > 0.0)
        .unwrap_or(DEFAULT_SAMPLE_RATE_HZ)
}

/// `a − b` nanoseconds, exact, as f64.
pub(crate) fn diff_ns(a: u64, b: u64) -> f64 {
    (i128::from(a) - i128::from(b)) as f64
}

pub fn sample_stats(rec: &Recording) -> SampleStats {
    let mut acc = crate::sample_clock::SampleAccumulator::new(sample_rate_hz(rec));
    for b in &rec.samples {
        acc.push_record(b);
    }
    acc.finish(false).0
}

/// A hop value with what it takes to order and filter it.
struct Hop {
    /// (stage rank, sub-order) along the chain.
    order: (usize, u8),
    name: String,
    /// Stages the hop touches.
    stages: Vec<String>,
    us: f64,
}

fn stage_rank(stage: &str) -> usize {
    STAGES
        .iter()
        .position(|s| *s == stage)
        .unwrap_or(STAGES.len())
}

fn trace_hops(trace: &TraceRecord, t_write_ns: Option<u64>) -> Vec<Hop> {
    let mut hops = Vec::new();
    let Some(first) = trace.stamps.first() else {
        return hops;
    };
    hops.push(Hop {
        order: (stage_rank(&first.stage), 1),
        name: format!("sample→{} publish", first.stage),
        stages: vec![first.stage.clone()],
        us: diff_ns(first.pub_ns, trace.t_acq_ns) / 1e3,
    });
    for pair in trace.stamps.windows(2) {
        let (a, b) = (&pair[0], &pair[1]);
        hops.push(Hop {
            order: (stage_rank(&b.stage), 0),
            name: format!("{}→{}", a.stage, b.stage),
            stages: vec![a.stage.clone(), b.stage.clone()],
            us: diff_ns(b.recv_ns, a.pub_ns) / 1e3,
        });
        hops.push(Hop {
            order: (stage_rank(&b.stage), 1),
            name: format!("{} processing", b.stage),
            stages: vec![b.stage.clone()],
            us: diff_ns(b.pub_ns, b.recv_ns) / 1e3,
        });
    }
    if let (Some(t_write), Some(last)) = (t_write_ns, trace.stamps.last()) {
        hops.push(Hop {
            order: (stage_rank(&last.stage), 2),
            name: format!("{} write", last.stage),
            stages: vec![last.stage.clone()],
            us: diff_ns(t_write, last.recv_ns) / 1e3,
        });
    }
    hops
}

fn involves_output_side(hop: &Hop) -> bool {
    hop.stages.iter().any(|s| s == "control" || s == "inject")
}

/// Every hop's values (µs) in pipeline order, by the definitions at the top of
/// this module: what [`LatencyReport::hops`] summarises (and the report's
/// histograms draw).
pub fn hop_values(rec: &Recording) -> Vec<(String, Vec<f64>)> {
    let mut by_name: BTreeMap<((usize, u8), String), Vec<f64>> = BTreeMap::new();
    let mut add = |hop: Hop| {
        by_name
            .entry((hop.order, hop.name))
            .or_default()
            .push(hop.us)
    };
    for event in &rec.events {
        for hop in trace_hops(&event.trace, None) {
            if !involves_output_side(&hop) {
                add(hop);
            }
        }
    }
    for output in rec
        .outputs
        .iter()
        .filter(|o| o.reason == WriteReason::Command.name())
    {
        for hop in trace_hops(&output.trace, Some(output.t_write_ns)) {
            if involves_output_side(&hop) {
                add(hop);
            }
        }
    }
    by_name
        .into_iter()
        .map(|((_, name), values)| (name, values))
        .collect()
}

/// The reaction times (ms) [`LatencyReport::reaction_ms`] summarises: each
/// output with reason "command" and a cause, write time − onset acquisition time.
pub fn reaction_values_ms(rec: &Recording) -> Vec<f64> {
    rec.outputs
        .iter()
        .filter(|o| o.reason == WriteReason::Command.name() && o.cause_onset_sample.is_some())
        .filter_map(|o| o.t_acq_onset_ns.map(|t| diff_ns(o.t_write_ns, t) / 1e6))
        .collect()
}

/// The latencies (µs, as f64) summarised in an HDR histogram of ns.
fn latencies_us(values: impl IntoIterator<Item = f64>, unit_ns: f64) -> Option<Distribution> {
    let mut h = LatencyHistogram::new();
    for v in values {
        if !v.is_nan() {
            h.record((v * unit_ns).round() as i64);
        }
    }
    Distribution::from_latencies(&h, unit_ns)
}

fn hop_stats(rec: &Recording) -> Vec<HopStats> {
    hop_values(rec)
        .into_iter()
        .filter_map(|(name, values)| {
            latencies_us(values, 1e3).map(|dist| HopStats {
                name,
                unit: "us".into(),
                dist,
            })
        })
        .collect()
}

/// Counts LP→PY→PD→LP windows in the onset-ordered event sequence; the
/// closing LP opens the next cycle, so back-to-back cycles both count.
fn complete_cycles(events: &[BurstEventRecord]) -> usize {
    let mut ordered: Vec<&BurstEventRecord> = events.iter().collect();
    ordered.sort_by_key(|e| e.onset_sample); // stable: ties keep file order
    ordered
        .windows(4)
        .filter(|w| {
            let cycle = [Label::Lp, Label::Py, Label::Pd, Label::Lp];
            w.iter().zip(cycle).all(|(e, l)| e.neuron == l.name())
        })
        .count()
}

pub(crate) struct Matching {
    /// Decision sample − onset sample, per neuron.
    pub(crate) delays: BTreeMap<String, Vec<f64>>,
    pub(crate) truth_missed: BTreeMap<String, usize>,
    pub(crate) events_unmatched: BTreeMap<String, usize>,
}

/// Matches events to truth bursts of the same neuron. Events are taken in file
/// order; each takes the still-unmatched truth burst whose onset is nearest to
/// its onset_sample (earlier burst on ties), if the distance is at most
/// max(0.3 s, that burst's duration).
///
/// A truth burst counts as missed only if its onset lies in the span the
/// classifier saw (`analysed`, first to last labelled sample): bursts during
/// the normaliser's calibration were never offered to it.
pub(crate) fn match_truth(
    events: &[BurstEventRecord],
    truth: &[TruthBurstRecord],
    rate: f64,
    analysed: Option<(u64, u64)>,
) -> Matching {
    let window = (MATCH_WINDOW_S * rate).round() as u64;
    let mut by_neuron: HashMap<&str, Vec<(usize, &TruthBurstRecord)>> = HashMap::new();
    for (i, t) in truth.iter().enumerate() {
        by_neuron.entry(&t.neuron).or_default().push((i, t));
    }
    let mut used = vec![false; truth.len()];
    let mut m = Matching {
        delays: BTreeMap::new(),
        truth_missed: BTreeMap::new(),
        events_unmatched: BTreeMap::new(),
    };
    for event in events {
        let best = by_neuron
            .get(event.neuron.as_str())
            .into_iter()
            .flatten()
            .filter(|(i, _)| !used[*i])
            .filter_map(|(i, t)| {
                let distance = t.onset_sample.abs_diff(event.onset_sample);
                let allowed = window.max(t.offset_sample.saturating_sub(t.onset_sample));
                (distance <= allowed).then_some((distance, t.onset_sample, *i))
            })
            .min();
        match best {
            Some((_, onset, i)) => {
                used[i] = true;
                m.delays
                    .entry(event.neuron.clone())
                    .or_default()
                    .push(diff_ns(event.decided_sample, onset));
            }
            None => *m.events_unmatched.entry(event.neuron.clone()).or_insert(0) += 1,
        }
    }
    if !truth.is_empty() {
        for (i, t) in truth.iter().enumerate() {
            let missed = m.truth_missed.entry(t.neuron.clone()).or_insert(0);
            let offered = analysed.is_none_or(|(a, b)| (a..=b).contains(&t.onset_sample));
            if !used[i] && offered {
                *missed += 1;
            }
        }
    }
    m
}

/// Computes the latency report of a recording against a reaction budget (ms).
pub fn latency_report(rec: &Recording, budget_ms: f64) -> LatencyReport {
    let replay = rec
        .run_info
        .as_ref()
        .is_some_and(|i| !i.replay_of.is_empty());
    let mut samples = crate::sample_clock::SampleAccumulator::new(sample_rate_hz(rec));
    for b in &rec.samples {
        samples.push_record(b);
    }
    latency_report_with_samples(rec, budget_ms, samples.finish(replay))
}

/// [`latency_report`] of a recording read without its samples (`rec.samples`
/// is not looked at) and the sample statistics of its blocks, accumulated
/// while streaming them ([`crate::sample_clock::SampleAccumulator`]): the
/// same report in memory bounded by the run's events, not its samples.
pub fn latency_report_with_samples(
    rec: &Recording,
    budget_ms: f64,
    (samples, sample_clock): (SampleStats, Option<crate::sample_clock::SampleClockStats>),
) -> LatencyReport {
    let rate = sample_rate_hz(rec);
    let event_processing_us = latencies_us(
        rec.events
            .iter()
            .map(|e| diff_ns(e.t_pub_ns, e.t_acq_ns) / 1e3),
        1e3,
    );
    let reaction_ms = latencies_us(reaction_values_ms(rec), 1e6);
    let within_budget = reaction_ms.as_ref().is_none_or(|d| d.p99 <= budget_ms);
    let mut events_by_neuron = BTreeMap::new();
    for e in &rec.events {
        *events_by_neuron.entry(e.neuron.clone()).or_insert(0) += 1;
    }
    // Without ground truth there is nothing to match, so report no misses
    // rather than every event as unmatched.
    let matching = if rec.truth_bursts.is_empty() {
        Matching {
            delays: BTreeMap::new(),
            truth_missed: BTreeMap::new(),
            events_unmatched: BTreeMap::new(),
        }
    } else {
        let analysed = match (rec.labels.first(), rec.labels.last()) {
            (Some(a), Some(b)) => Some((a.first_sample, b.last_sample)),
            _ => None,
        };
        match_truth(&rec.events, &rec.truth_bursts, rate, analysed)
    };
    LatencyReport {
        sample_rate_hz: rate,
        samples,
        hops: hop_stats(rec),
        event_processing_us,
        detection_delay_samples: matching
            .delays
            .into_iter()
            .filter_map(|(n, v)| Distribution::from_values(v).map(|d| (n, d)))
            .collect(),
        truth_bursts_missed: matching.truth_missed,
        events_unmatched: matching.events_unmatched,
        reaction_ms,
        budget_ms,
        within_budget,
        events_by_neuron,
        complete_cycles: complete_cycles(&rec.events),
        outputs: rec.outputs.len(),
        damage: rec.damage.clone(),
        stall_baseline: stall_summary(rec),
        missed_deadlines: missed_deadlines(rec),
        sample_clock,
        percentile_precision: hybrot_algo::latency_histogram::RELATIVE_PRECISION,
    }
}

pub(crate) fn dist_line(out: &mut String, name: &str, dist: Option<&Distribution>, unit: &str) {
    match dist {
        Some(d) => {
            let _ = writeln!(
                out,
                "{name:<28} {:>8} {:>11.3} {:>11.3} {:>11.3} {:>11.3} {:>11.3}  {unit}",
                d.count, d.mean, d.p50, d.p90, d.p99, d.max
            );
        }
        None => {
            let _ = writeln!(out, "{name:<28} {:>8} {:>11}  {unit}", 0, "-");
        }
    }
}

pub(crate) fn dist_header(out: &mut String) {
    let _ = writeln!(
        out,
        "{:<28} {:>8} {:>11} {:>11} {:>11} {:>11} {:>11}  unit",
        "", "count", "mean", "p50", "p90", "p99", "max"
    );
}

/// A compact human-readable table of the report.
pub fn render_text(report: &LatencyReport) -> String {
    let mut out = String::new();
    if let Some(damage) = &report.damage {
        let _ = writeln!(out, "WARNING: damaged recording: {damage}");
    }
    let s = &report.samples;
    let _ = writeln!(
        out,
        "samples @ {} Hz: {} blocks, {} gaps ({} samples missing)",
        report.sample_rate_hz, s.blocks, s.gap_count, s.missing_samples
    );
    for (name, c) in &s.channels {
        let range = match (c.first_sample, c.last_sample) {
            (Some(f), Some(l)) => format!("{f}..={l}"),
            _ => "-".into(),
        };
        let _ = writeln!(out, "  {name:<26} {:>10} samples  {range}", c.samples);
    }
    for gap in s.gaps.iter().take(5) {
        let _ = writeln!(out, "  gap: expected {} got {}", gap.expected, gap.got);
    }
    let events: Vec<String> = report
        .events_by_neuron
        .iter()
        .map(|(n, c)| format!("{n} {c}"))
        .collect();
    let _ = writeln!(
        out,
        "events: {} ({} complete cycles); outputs: {}",
        if events.is_empty() {
            "none".into()
        } else {
            events.join(", ")
        },
        report.complete_cycles,
        report.outputs
    );
    dist_header(&mut out);
    for hop in &report.hops {
        dist_line(&mut out, &hop.name, Some(&hop.dist), &hop.unit);
    }
    dist_line(
        &mut out,
        "event processing",
        report.event_processing_us.as_ref(),
        "us",
    );
    for (neuron, d) in &report.detection_delay_samples {
        dist_line(
            &mut out,
            &format!("detection delay {neuron}"),
            Some(d),
            "samples",
        );
    }
    for (neuron, missed) in &report.truth_bursts_missed {
        let unmatched = report.events_unmatched.get(neuron).copied().unwrap_or(0);
        let _ = writeln!(
            out,
            "truth {neuron}: {missed} bursts missed, {unmatched} events unmatched"
        );
    }
    dist_line(&mut out, "reaction", report.reaction_ms.as_ref(), "ms");
    match &report.reaction_ms {
        Some(d) => {
            let _ = writeln!(
                out,
                "reaction p99 {:.3} ms {} budget {} ms",
                d.p99,
                if report.within_budget {
                    "within"
                } else {
                    "EXCEEDS"
                },
                report.budget_ms
            );
        }
        None => {
            let _ = writeln!(
                out,
                "no reactions recorded (budget {} ms trivially met)",
                report.budget_ms
            );
        }
    }
    crate::sample_clock::render_sample_clock(&mut out, report.sample_clock.as_ref());
    render_stalls(
        &mut out,
        report.stall_baseline.as_ref(),
        report.missed_deadlines,
    );
    out
}

/// Two runs side by side (e.g. a live run and its replay, on identical input):
/// the median and p99 of every hop and of the reaction, events per neuron,
/// missed bursts and the stall baseline of each. Rows follow `a`'s order, then
/// what only `b` has; a dash where a run lacks a row.
pub fn render_comparison(
    a: &LatencyReport,
    b: &LatencyReport,
    name_a: &str,
    name_b: &str,
) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "A: {name_a}\nB: {name_b}");
    let _ = writeln!(
        out,
        "{:<28} {:>7} {:>7} {:>12} {:>12} {:>12} {:>12}",
        "", "n A", "n B", "p50 A", "p50 B", "p99 A", "p99 B"
    );
    let cell = |d: Option<&Distribution>, f: fn(&Distribution) -> f64| {
        d.map_or_else(|| "-".to_string(), |d| format!("{:.3}", f(d)))
    };
    let count =
        |d: Option<&Distribution>| d.map_or_else(|| "-".to_string(), |d| d.count.to_string());
    let mut row = |label: &str, unit: &str, x: Option<&Distribution>, y: Option<&Distribution>| {
        let _ = writeln!(
            out,
            "{:<28} {:>7} {:>7} {:>12} {:>12} {:>12} {:>12}  {unit}",
            label,
            count(x),
            count(y),
            cell(x, |d| d.p50),
            cell(y, |d| d.p50),
            cell(x, |d| d.p99),
            cell(y, |d| d.p99),
        );
    };
    let mut names: Vec<&str> = a.hops.iter().map(|h| h.name.as_str()).collect();
    for h in &b.hops {
        if !names.contains(&h.name.as_str()) {
            names.push(&h.name);
        }
    }
    let hop = |r: &'_ LatencyReport, n: &str| -> Option<Distribution> {
        r.hops.iter().find(|h| h.name == n).map(|h| h.dist.clone())
    };
    for n in names {
        row(n, "us", hop(a, n).as_ref(), hop(b, n).as_ref());
    }
    row(
        "event processing",
        "us",
        a.event_processing_us.as_ref(),
        b.event_processing_us.as_ref(),
    );
    row(
        "reaction",
        "ms",
        a.reaction_ms.as_ref(),
        b.reaction_ms.as_ref(),
    );
    let mut neurons: Vec<&String> = a.events_by_neuron.keys().collect();
    for k in b.events_by_neuron.keys() {
        if !neurons.contains(&k) {
            neurons.push(k);
        }
    }
    let num = |m: &BTreeMap<String, usize>, k: &str| {
        m.get(k)
            .map_or_else(|| "-".into(), |v: &usize| v.to_string())
    };
    for k in neurons {
        let _ = writeln!(
            out,
            "events {k:<21} {:>7} {:>7}   truth bursts missed {:>5} {:>5}",
            num(&a.events_by_neuron, k),
            num(&b.events_by_neuron, k),
            num(&a.truth_bursts_missed, k),
            num(&b.truth_bursts_missed, k),
        );
    }
    let _ = writeln!(
        out,
        "{:<28} {:>7} {:>7}",
        "complete cycles", a.complete_cycles, b.complete_cycles
    );
    let _ = writeln!(out, "{:<28} {:>7} {:>7}", "outputs", a.outputs, b.outputs);
    for (name, r) in [("A", a), ("B", b)] {
        match &r.stall_baseline {
            Some(st) => {
                let _ = writeln!(
                    out,
                    "stall baseline {name}: {} wake-ups > 1 ms late, {:.1} ms stalled ({:.2} %) over {:.1} s",
                    st.stalls_over_1ms,
                    st.stalled_ms,
                    100.0 * st.stalled_fraction,
                    st.seconds
                );
            }
            None => {
                let _ = writeln!(out, "stall baseline {name}: none recorded");
            }
        }
    }
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use hybrot_recording::records::*;

    fn stamp(stage: &str, recv_ns: u64, pub_ns: u64) -> StampRecord {
        StampRecord {
            stage: stage.into(),
            recv_ns,
            pub_ns,
        }
    }

    /// acquire publishes 1 µs after acquisition, each transfer takes 2 µs,
    /// each stage processes for 3 µs.
    fn chain(stages: &[&str], t_acq: u64) -> TraceRecord {
        let mut stamps = Vec::new();
        let mut t = t_acq + 1_000;
        stamps.push(stamp(stages[0], t_acq, t));
        for s in &stages[1..] {
            let recv = t + 2_000;
            t = recv + 3_000;
            stamps.push(stamp(s, recv, t));
        }
        TraceRecord {
            origin_sample: 0,
            t_acq_ns: t_acq,
            stamps,
        }
    }

    fn event(seq: u64, neuron: &str, onset: u64, decided: u64) -> BurstEventRecord {
        let t_acq = decided * 100_000;
        let trace = chain(&["acquire", "window", "classify", "fsm"], t_acq);
        BurstEventRecord {
            seq,
            neuron: neuron.into(),
            onset_sample: onset,
            decided_sample: decided,
            t_acq_onset_ns: onset * 100_000,
            t_acq_ns: t_acq,
            t_pub_ns: trace.stamps.last().map_or(0, |s| s.pub_ns),
            trace,
        }
    }

    fn output(
        reason: &str,
        onset: Option<u64>,
        t_acq_onset: u64,
        write_after_us: u64,
    ) -> OutputRecord {
        let trace = chain(
            &["acquire", "window", "classify", "fsm", "control", "inject"],
            t_acq_onset,
        );
        let inject_recv = trace.stamps.last().map_or(0, |s| s.recv_ns);
        OutputRecord {
            seq: 0,
            current_na: 1.0,
            volts: 0.1,
            channel: 0,
            t_write_ns: inject_recv + write_after_us * 1_000,
            cause_onset_sample: onset,
            t_acq_onset_ns: onset.map(|_| t_acq_onset),
            clamped: false,
            reason: reason.into(),
            trace,
        }
    }

    #[test]
    fn hops_follow_the_chain_without_double_counting() {
        let rec = Recording {
            events: vec![event(0, "LP", 10, 20), event(1, "PY", 30, 40)],
            outputs: vec![
                output("command", Some(10), 1_000_000, 4),
                output("watchdog", None, 0, 4),
            ],
            ..Default::default()
        };
        let report = latency_report(&rec, 5.0);
        let names: Vec<&str> = report.hops.iter().map(|h| h.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "sample→acquire publish",
                "acquire→window",
                "window processing",
                "window→classify",
                "classify processing",
                "classify→fsm",
                "fsm processing",
                "fsm→control",
                "control processing",
                "control→inject",
                "inject processing",
                "inject write",
            ]
        );
        for hop in &report.hops {
            let expected_count = if hop.name.contains("control") || hop.name.contains("inject") {
                1 // the command output only; the watchdog output is ignored
            } else {
                2 // the two events; the output's upstream stamps are not recounted
            };
            assert_eq!(hop.dist.count, expected_count, "{}", hop.name);
            assert_eq!(hop.unit, "us");
            let expected = match hop.name.as_str() {
                "sample→acquire publish" => 1.0,
                "inject write" => 4.0,
                n if n.contains('→') => 2.0,
                _ => 3.0,
            };
            assert_eq!(hop.dist.p50, expected, "{}", hop.name);
        }
        // Event processing = 1 + 3 * (2 + 3) µs.
        let ep = report.event_processing_us.expect("events");
        assert_eq!((ep.count, ep.p50), (2, 16.0));
        // Reaction: t_write - t_acq_onset = 1 + 5 * 5 - 3 + 4 µs... computed:
        let out = &rec.outputs[0];
        let reaction = report.reaction_ms.expect("reaction");
        assert_eq!(reaction.count, 1);
        assert_eq!(reaction.p50, (out.t_write_ns - 1_000_000) as f64 / 1e6);
        assert!(report.within_budget);
        assert_eq!(report.outputs, 2);
    }

    #[test]
    fn budget_verdict_uses_p99() {
        let mut rec = Recording::default();
        for i in 0..100 {
            // 99 fast reactions and one slow one: p99 is the 99th smallest.
            let after = if i == 99 { 10_000 } else { 100 };
            rec.outputs
                .push(output("command", Some(i), 1_000_000, after));
        }
        let report = latency_report(&rec, 1.0);
        assert!(report.within_budget);
        rec.outputs[0] = output("command", Some(0), 1_000_000, 10_000);
        let report = latency_report(&rec, 1.0);
        assert!(!report.within_budget);
        assert!(render_text(&report).contains("EXCEEDS budget 1 ms"));
        let empty = latency_report(&Recording::default(), 1.0);
        assert!(empty.within_budget);
        assert!(empty.reaction_ms.is_none());
    }

    #[test]
    fn gaps_and_channel_counts() {
        let block = |first: u64, n: u32| SamplesRecord {
            first_sample: first,
            count: n,
            t_first_ns: 0,
            t_acq_ns: 0,
            channels: BTreeMap::from([("ex".to_string(), vec![0.0; n as usize])]),
        };
        let rec = Recording {
            samples: vec![block(0, 10), block(10, 10), block(25, 5), block(20, 5)],
            ..Default::default()
        };
        let s = sample_stats(&rec);
        assert_eq!(s.blocks, 4);
        assert_eq!(
            s.gaps,
            [
                Gap {
                    expected: 20,
                    got: 25
                },
                Gap {
                    expected: 30,
                    got: 20
                }
            ]
        );
        assert_eq!((s.gap_count, s.missing_samples), (2, 5));
        let c = &s.channels["ex"];
        assert_eq!(
            (c.samples, c.first_sample, c.last_sample),
            (30, Some(0), Some(29))
        );
    }

    #[test]
    fn cycles_and_truth_matching() {
        let events = vec![
            event(0, "LP", 100, 150),
            event(1, "PY", 2000, 2050),
            event(2, "PD", 5000, 5060),
            event(3, "LP", 12000, 12040),
            event(4, "PY", 14000, 14050),
            event(5, "PD", 17000, 17070),
            event(6, "LP", 24000, 24030),
            event(7, "PD", 90000, 90010), // no truth near it
        ];
        let truth = |n: &str, on: u64| TruthBurstRecord {
            neuron: n.into(),
            onset_sample: on,
            offset_sample: on + 500,
        };
        let rec = Recording {
            events,
            truth_bursts: vec![
                truth("LP", 90),
                truth("LP", 11990),
                truth("LP", 24010),
                truth("PY", 1990),
                truth("PY", 40000), // never detected
                truth("PD", 4990),
                truth("PD", 16990),
            ],
            ..Default::default()
        };
        let report = latency_report(&rec, 10.0);
        assert_eq!(report.complete_cycles, 2);
        assert_eq!(report.events_by_neuron["LP"], 3);
        let lp = &report.detection_delay_samples["LP"];
        assert_eq!((lp.count, lp.min, lp.max), (3, 20.0, 60.0));
        assert_eq!(report.truth_bursts_missed["PY"], 1);
        assert_eq!(report.truth_bursts_missed["LP"], 0);
        assert_eq!(report.events_unmatched.get("PD"), Some(&1));
        assert_eq!(report.events_unmatched.get("LP"), None);
    }

    #[test]
    fn truth_bursts_outside_the_classified_span_are_not_missed() {
        // The classifier saw samples 10_000..=30_000 only (calibration before).
        let truth = |on: u64| TruthBurstRecord {
            neuron: "PD".into(),
            onset_sample: on,
            offset_sample: on + 500,
        };
        let label = |first: u64, last: u64| LabelRunRecord {
            neuron: "PD".into(),
            first_sample: first,
            last_sample: last,
        };
        let rec = Recording {
            events: vec![event(0, "PD", 12_000, 12_001)],
            truth_bursts: vec![truth(2_000), truth(12_000), truth(20_000), truth(40_000)],
            labels: vec![label(10_000, 15_000), label(15_001, 30_000)],
            ..Default::default()
        };
        let report = latency_report(&rec, 250.0);
        // 2_000 (calibration) and 40_000 (after the end) were never offered.
        assert_eq!(report.truth_bursts_missed["PD"], 1);
    }

    #[test]
    fn stall_baseline_sums_the_probe_records() {
        let stall = |late_total_ns: u64, max_late_ns: u64| StallRecord {
            t_ns: 0,
            period_ns: 1_000_000,
            wakeups: 900,
            late_over_1ms: 2,
            late_total_ns,
            max_late_ns,
            span_ns: 1_000_000_000,
        };
        let rec = Recording {
            stalls: vec![
                stall(50_000_000, 40_000_000),
                stall(150_000_000, 90_000_000),
            ],
            ..Default::default()
        };
        let s = stall_summary(&rec).expect("summary");
        assert_eq!((s.wakeups, s.stalls_over_1ms), (1800, 4));
        assert!((s.seconds - 2.0).abs() < 1e-12);
        assert!((s.stalled_ms - 200.0).abs() < 1e-9);
        assert!((s.stalled_fraction - 0.1).abs() < 1e-12);
        assert!((s.max_stall_ms - 90.0).abs() < 1e-9);
        assert!(stall_summary(&Recording::default()).is_none());
        let text = render_text(&latency_report(&rec, 250.0));
        assert!(text.contains("stall baseline"), "{text}");
    }

    #[test]
    fn each_truth_burst_matches_once() {
        let rec = Recording {
            events: vec![event(0, "LP", 100, 150), event(1, "LP", 110, 160)],
            truth_bursts: vec![TruthBurstRecord {
                neuron: "LP".into(),
                onset_sample: 100,
                offset_sample: 200,
            }],
            ..Default::default()
        };
        let report = latency_report(&rec, 10.0);
        assert_eq!(report.detection_delay_samples["LP"].count, 1);
        assert_eq!(report.events_unmatched["LP"], 1);
    }

    #[test]
    fn report_json_has_the_documented_fields() {
        let rec = Recording {
            events: vec![event(0, "LP", 100, 150)],
            ..Default::default()
        };
        let report = latency_report(&rec, 10.0);
        let json = serde_json::to_value(&report).expect("json");
        for key in [
            "sample_rate_hz",
            "samples",
            "hops",
            "event_processing_us",
            "detection_delay_samples",
            "truth_bursts_missed",
            "events_unmatched",
            "reaction_ms",
            "budget_ms",
            "within_budget",
            "events_by_neuron",
            "complete_cycles",
            "outputs",
            "damage",
        ] {
            assert!(json.get(key).is_some(), "{key}");
        }
        let back: LatencyReport = serde_json::from_value(json).expect("round trip");
        assert_eq!(back, report);
        assert_eq!(report.sample_rate_hz, DEFAULT_SAMPLE_RATE_HZ);
    }

    #[test]
    fn two_runs_side_by_side_have_one_row_per_hop_of_either() {
        let dist = |v: Vec<f64>| Distribution::from_values(v).unwrap();
        let base = |hops: Vec<(&str, Vec<f64>)>| LatencyReport {
            hops: hops
                .into_iter()
                .map(|(n, v)| HopStats {
                    name: n.into(),
                    unit: "us".into(),
                    dist: dist(v),
                })
                .collect(),
            ..latency_report(&Recording::default(), 250.0)
        };
        let a = base(vec![
            ("acquire→window", vec![1.0, 2.0, 3.0]),
            ("only A", vec![5.0]),
        ]);
        let b = base(vec![
            ("acquire→window", vec![10.0, 20.0]),
            ("only B", vec![7.0]),
        ]);
        let text = render_comparison(&a, &b, "live.mcap", "replay.mcap");
        assert!(text.starts_with("A: live.mcap\nB: replay.mcap\n"), "{text}");
        let line = |name: &str| {
            text.lines()
                .find(|l| l.starts_with(name))
                .unwrap_or_else(|| panic!("no row {name}: {text}"))
                .split_whitespace()
                .collect::<Vec<_>>()
                .join(" ")
        };
        assert_eq!(
            line("acquire→window"),
            "acquire→window 3 2 2.000 10.000 3.000 20.000 us"
        );
        assert_eq!(line("only A"), "only A 1 - 5.000 - 5.000 - us");
        assert_eq!(line("only B"), "only B - 1 - 7.000 - 7.000 us");
    }
}
