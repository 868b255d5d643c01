//! The figures' data (series, bins, fits), computed from a recording by pure
//! functions and drawn by [`super::draw`].

use hybrot_algo::intervals::{linear_fit, LinearFit};
use hybrot_algo::{Label, LabelRotation};
use hybrot_recording::Recording;

use crate::invariants::IntervalPoints;
use crate::latency::sample_rate_hz;

/// Keeps the spikes of a long trace in few points: the samples are split into
/// `buckets` runs of (nearly) equal length and each run gives its minimum and its
/// maximum, in the order they occur, so a one-sample spike survives any ratio.
/// Non-finite values are skipped. Fewer samples than `2 × buckets` come back
/// whole.
pub fn decimate_min_max<T: Copy + Into<f64>>(
    x: &[f64],
    y: &[T],
    buckets: usize,
) -> Vec<(f64, f64)> {
    let n = x.len().min(y.len());
    let y: Vec<f64> = y[..n].iter().map(|v| (*v).into()).collect();
    let finite = |i: usize| y[i].is_finite().then(|| (x[i], y[i]));
    if buckets == 0 || n <= 2 * buckets {
        return (0..n).filter_map(finite).collect();
    }
    let mut out = Vec::with_capacity(2 * buckets);
    for b in 0..buckets {
        let (lo, hi) = (b * n / buckets, (b + 1) * n / buckets);
        let (mut min, mut max): (Option<usize>, Option<usize>) = (None, None);
        for i in lo..hi {
            if !y[i].is_finite() {
                continue;
            }
            if min.is_none_or(|m| y[i] < y[m]) {
                min = Some(i);
            }
            if max.is_none_or(|m| y[i] > y[m]) {
                max = Some(i);
            }
        }
        match (min, max) {
            (Some(a), Some(b)) if a == b => out.extend(finite(a)),
            (Some(a), Some(b)) => {
                let (first, second) = if a < b { (a, b) } else { (b, a) };
                out.extend(finite(first));
                out.extend(finite(second));
            }
            _ => {}
        }
    }
    out
}

/// Counts of values in consecutive bins `[edges[i], edges[i+1])` (the last bin
/// also takes its upper edge); values outside the edges are counted apart.
#[derive(Debug, Clone, PartialEq)]
pub struct Histogram {
    pub edges: Vec<f64>,
    pub counts: Vec<u64>,
    /// Values below the first edge (on a log axis: also every value ≤ 0).
    pub below: u64,
    /// Values above the last edge.
    pub above: u64,
    /// Non-finite values, not counted anywhere else.
    pub non_finite: u64,
}

impl Histogram {
    /// `bins` equal bins over `[lo, hi]`; `None` unless `lo < hi` and `bins > 0`.
    pub fn linear(values: &[f64], lo: f64, hi: f64, bins: usize) -> Option<Self> {
        if lo.partial_cmp(&hi) != Some(std::cmp::Ordering::Less)
            || bins == 0
            || !lo.is_finite()
            || !hi.is_finite()
        {
            return None;
        }
        let edges = (0..=bins)
            .map(|i| lo + (hi - lo) * i as f64 / bins as f64)
            .collect();
        Some(Self::with_edges(values, edges))
    }

    /// Bins equal on a log10 axis, `per_decade` of them in each decade, from the
    /// decade at or below the smallest positive value to the one at or above the
    /// largest; `None` without a positive finite value.
    pub fn log10(values: &[f64], per_decade: usize) -> Option<Self> {
        let positive = values.iter().filter(|v| v.is_finite() && **v > 0.0);
        let min = positive.clone().copied().fold(f64::INFINITY, f64::min);
        let max = positive.copied().fold(f64::NEG_INFINITY, f64::max);
        if !min.is_finite() || per_decade == 0 {
            return None;
        }
        let lo = min.log10().floor() as i32;
        let hi = (max.log10().ceil() as i32).max(lo + 1);
        let steps = (hi - lo) as usize * per_decade;
        let edges = (0..=steps)
            .map(|i| 10f64.powf(f64::from(lo) + i as f64 / per_decade as f64))
            .collect();
        Some(Self::with_edges(values, edges))
    }

    /// Counts `values` into the bins between `edges` (ascending, at least two).
    pub fn with_edges(values: &[f64], edges: Vec<f64>) -> Self {
        let bins = edges.len().saturating_sub(1);
        let mut h = Histogram {
            counts: vec![0; bins],
            edges,
            below: 0,
            above: 0,
            non_finite: 0,
        };
        let (Some(&first), Some(&last)) = (h.edges.first(), h.edges.last()) else {
            return h;
        };
        for &v in values {
            if !v.is_finite() {
                h.non_finite += 1;
            } else if v < first || bins == 0 {
                h.below += 1;
            } else if v > last {
                h.above += 1;
            } else {
                // The first edge above v, less one; v == last goes in the last bin.
                let i = h.edges.partition_point(|e| *e <= v).saturating_sub(1);
                h.counts[i.min(bins - 1)] += 1;
            }
        }
        h
    }

    pub fn total(&self) -> u64 {
        self.counts.iter().sum::<u64>() + self.below + self.above
    }

    pub fn max_count(&self) -> u64 {
        self.counts.iter().copied().max().unwrap_or(0)
    }
}

/// A polyline in one colour: the neuron (`None`: noise or unlabelled) and its points.
pub type Piece = (Option<String>, Vec<(f64, f64)>);

/// A span of samples in one neuron's colour.
#[derive(Debug, Clone, PartialEq)]
pub struct Band {
    pub neuron: String,
    /// Seconds from the recording's first sample.
    pub from_s: f64,
    pub to_s: f64,
}

/// One channel's trace in the span, decimated, split into pieces coloured by the
/// classifier's label (`None`: noise or unlabelled).
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelTrace {
    pub name: String,
    pub pieces: Vec<Piece>,
    /// (min, max) of the values drawn.
    pub range: (f64, f64),
}

/// What the trace figure (thesis figures 3.3 and 3.5) shows.
#[derive(Debug, Clone, PartialEq)]
pub struct TraceData {
    pub from_s: f64,
    pub to_s: f64,
    pub channels: Vec<ChannelTrace>,
    /// The FSM's burst onsets in the span: (neuron, onset s).
    pub onsets: Vec<(String, f64)>,
    /// `/truth/bursts` in the span (clipped to it).
    pub truth: Vec<Band>,
    /// Whether the recording has any `/truth/bursts` / `/classify/labels`.
    pub has_truth: bool,
    pub has_labels: bool,
}

/// The span the classifier saw starts at its first label (the normaliser's
/// calibration precedes it), else at the first event, else at the first sample.
pub fn default_from_s(rec: &Recording, samples: &SampleSummary) -> f64 {
    let first_sample = samples.first_sample().unwrap_or(0);
    let start = classifier_start(rec).unwrap_or(first_sample);
    start.max(first_sample) as f64 / sample_rate_hz(rec)
}

/// The classifier's first label, else the FSM's first onset (sample index).
pub fn classifier_start(rec: &Recording) -> Option<u64> {
    rec.labels
        .iter()
        .map(|l| l.first_sample)
        .min()
        .or_else(|| rec.events.iter().map(|e| e.onset_sample).min())
}

/// The classifier's label (not noise) of each sample of a sorted list of runs.
fn label_at<'a>(runs: &'a [(u64, u64, &'a str)], sample: u64) -> Option<&'a str> {
    let k = runs.partition_point(|r| r.0 <= sample);
    let &(first, last, neuron) = runs.get(k.checked_sub(1)?)?;
    (first <= sample && sample <= last && Label::neuron_from_name(neuron).is_some())
        .then_some(neuron)
}

/// The trace figure's data over `[from_s, from_s + span_s)` (seconds of sample
/// time: sample index / rate), `width` points wide (min/max decimated).
pub fn trace_data(rec: &Recording, from_s: f64, span_s: f64, width: usize) -> Option<TraceData> {
    let rate = sample_rate_hz(rec);
    let names: Vec<String> = match &rec.run_info {
        Some(info) if !info.channels.is_empty() => info.channels.clone(),
        _ => rec
            .samples
            .first()
            .map(|b| b.channels.keys().cloned().collect())
            .unwrap_or_default(),
    };
    let names: Vec<String> = names
        .into_iter()
        .filter(|n| rec.samples.iter().any(|b| b.channels.contains_key(n)))
        .collect();
    if names.is_empty() {
        return None;
    }
    let (index, values) = rec.channel_arrays(&names).ok()?;
    let (lo, hi) = super::trace_span_samples(rec, from_s, span_s);
    let a = index.partition_point(|&s| s < lo);
    let b = index.partition_point(|&s| s < hi);
    if a >= b {
        return None;
    }
    let mut runs: Vec<(u64, u64, &str)> = rec
        .labels
        .iter()
        .map(|l| (l.first_sample, l.last_sample, l.neuron.as_str()))
        .collect();
    runs.sort_unstable();
    let x: Vec<f64> = index[a..b].iter().map(|&s| s as f64 / rate).collect();
    let channels = names
        .iter()
        .zip(&values)
        .map(|(name, v)| {
            let points = decimate_min_max(&x, &v[a..b], width);
            let range = points
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |r, p| {
                    (r.0.min(p.1), r.1.max(p.1))
                });
            ChannelTrace {
                name: name.clone(),
                pieces: colour_pieces(&points, |t| label_at(&runs, (t * rate).round() as u64)),
                range,
            }
        })
        .collect();
    let (from, to) = (lo as f64 / rate, hi as f64 / rate);
    let mut onsets: Vec<(String, f64)> = rec
        .events
        .iter()
        .filter(|e| (lo..hi).contains(&e.onset_sample))
        .map(|e| (e.neuron.clone(), e.onset_sample as f64 / rate))
        .collect();
    onsets.sort_by(|p, q| p.1.total_cmp(&q.1));
    let truth = rec
        .truth_bursts
        .iter()
        .filter(|t| t.offset_sample >= lo && t.onset_sample < hi)
        .map(|t| Band {
            neuron: t.neuron.clone(),
            from_s: (t.onset_sample.max(lo)) as f64 / rate,
            to_s: (t.offset_sample.min(hi)) as f64 / rate,
        })
        .collect();
    Some(TraceData {
        from_s: from,
        to_s: to,
        channels,
        onsets,
        truth,
        has_truth: !rec.truth_bursts.is_empty(),
        has_labels: !rec.labels.is_empty(),
    })
}

/// Splits a polyline into pieces of equal colour; consecutive pieces share their
/// joining point so the line stays unbroken.
pub fn colour_pieces<'a>(
    points: &[(f64, f64)],
    colour_of: impl Fn(f64) -> Option<&'a str>,
) -> Vec<Piece> {
    let mut pieces: Vec<Piece> = Vec::new();
    for &p in points {
        let c = colour_of(p.0).map(str::to_string);
        match pieces.last_mut() {
            Some((last, pts)) if *last == c => pts.push(p),
            Some((_, pts)) => {
                let join = pts.last().copied();
                pieces.push((c, join.into_iter().chain([p]).collect()));
            }
            None => pieces.push((c, vec![p])),
        }
    }
    pieces
}

/// One latency panel: a hop's values (µs) in log-spaced bins.
#[derive(Debug, Clone, PartialEq)]
pub struct HopHistogram {
    pub name: String,
    pub histogram: Histogram,
    pub p50: f64,
    pub p99: f64,
    pub count: usize,
}

/// A hop histogram from the values [`crate::hop_values`] gives (10 bins a decade).
pub fn hop_histogram(name: &str, values: &[f64]) -> Option<HopHistogram> {
    let dist = crate::Distribution::from_values(values.to_vec())?;
    Some(HopHistogram {
        name: name.to_string(),
        histogram: Histogram::log10(values, 10)?,
        p50: dist.p50,
        p99: dist.p99,
        count: dist.count,
    })
}

/// The reaction-time panel (figure 3.11): log-spaced bins (ms) wide enough to
/// show the budget beside the values.
#[derive(Debug, Clone, PartialEq)]
pub struct ReactionHistogram {
    pub histogram: Histogram,
    pub budget_ms: f64,
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
    pub count: usize,
    pub over_budget: usize,
}

pub fn reaction_histogram(values_ms: &[f64], budget_ms: f64) -> Option<ReactionHistogram> {
    let dist = crate::Distribution::from_values(values_ms.to_vec())?;
    let mut with_budget = values_ms.to_vec();
    with_budget.push(budget_ms * 1.5);
    let edges = Histogram::log10(&with_budget, 10)?.edges;
    Some(ReactionHistogram {
        histogram: Histogram::with_edges(values_ms, edges),
        budget_ms,
        p50: dist.p50,
        p99: dist.p99,
        max: dist.max,
        count: dist.count,
        over_budget: values_ms.iter().filter(|v| **v > budget_ms).count(),
    })
}

/// One interval-against-period panel (figures 3.8, 3.9).
#[derive(Debug, Clone, PartialEq)]
pub struct IntervalScatter {
    pub name: String,
    pub invariant: bool,
    pub estimated: bool,
    /// (period, interval), s.
    pub points: Vec<(f64, f64)>,
    /// Least-squares line of interval on period; `None` with fewer than 2
    /// cycles or a constant period.
    pub fit: Option<LinearFit>,
}

pub fn interval_scatter(p: &IntervalPoints) -> IntervalScatter {
    let (x, y): (Vec<f64>, Vec<f64>) = p.points.iter().copied().unzip();
    IntervalScatter {
        name: p.name.clone(),
        invariant: p.invariant,
        estimated: p.estimated,
        points: p.points.clone(),
        fit: linear_fit(&x, &y),
    }
}

/// Joint angles (degrees) over time of one controller (rotation).
#[derive(Debug, Clone, PartialEq)]
pub struct JointSeries {
    pub rotation: String,
    /// (name, (s, degrees)).
    pub series: Vec<(String, Vec<(f64, f64)>)>,
    /// Time the controller was calibrated (first calibrated step), s.
    pub calibrated_at_s: Option<f64>,
}

/// What the report needs of every sample block: the summary rows, the time
/// origin, the trace's default start and the latency text's sample statistics.
/// Gathered block by block, so a run of any length is summarised in memory
/// bounded by its block count (the sample clock keeps two stamps a block, as
/// `hybrot latency` does), and only the trace's span needs its blocks in
/// [`Recording::samples`].
#[derive(Debug)]
pub struct SampleSummary {
    rate: f64,
    /// Samples per channel over all blocks.
    pub samples: u64,
    pub blocks: u64,
    /// The lowest first sample and that block's first stamp (ns).
    pub first: Option<(u64, u64)>,
    /// One past the highest sample.
    pub end: Option<u64>,
    /// Earliest first stamp and latest last stamp of any block (ns).
    pub acquired_ns: Option<(u64, u64)>,
    clock: crate::sample_clock::SampleAccumulator,
}

impl SampleSummary {
    /// An empty summary of a run sampled at `sample_rate_hz`.
    pub fn new(sample_rate_hz: f64) -> Self {
        Self {
            rate: sample_rate_hz,
            samples: 0,
            blocks: 0,
            first: None,
            end: None,
            acquired_ns: None,
            clock: crate::sample_clock::SampleAccumulator::new(sample_rate_hz),
        }
    }

    /// The summary of the blocks a recording holds in memory.
    pub fn of(rec: &Recording) -> Self {
        let mut summary = Self::new(sample_rate_hz(rec));
        for b in &rec.samples {
            summary.push_record(b);
        }
        summary
    }

    /// A block as the in-memory reader gives it.
    pub fn push_record(&mut self, b: &hybrot_recording::SamplesRecord) {
        self.clock.push_record(b);
        self.note(b.first_sample, b.count, b.t_first_ns, b.t_acq_ns);
    }

    /// A block as the streaming reader gives it.
    pub fn push_block(&mut self, b: &hybrot_recording::SamplesBlock) {
        self.clock.push_block(b);
        self.note(b.first_sample, b.count, b.t_first_ns, b.t_acq_ns);
    }

    fn note(&mut self, first_sample: u64, count: u32, t_first_ns: u64, t_acq_ns: u64) {
        self.samples += u64::from(count);
        self.blocks += 1;
        if self.first.is_none_or(|(f, _)| first_sample < f) {
            self.first = Some((first_sample, t_first_ns));
        }
        let end = first_sample + u64::from(count);
        self.end = Some(self.end.map_or(end, |e| e.max(end)));
        self.acquired_ns = Some(match self.acquired_ns {
            None => (t_first_ns, t_acq_ns),
            Some((a, b)) => (a.min(t_first_ns), b.max(t_acq_ns)),
        });
    }

    /// The lowest sample index of any block.
    pub fn first_sample(&self) -> Option<u64> {
        self.first.map(|(f, _)| f)
    }

    /// The time origin of the run, ns: the acquisition time of sample 0 (from
    /// the block with the lowest first sample), else `/run/info`'s start.
    pub fn time_origin_ns(&self, rec: &Recording) -> Option<u64> {
        self.first
            .map(|(first_sample, t_first_ns)| {
                let back = (first_sample as f64 * 1e9 / self.rate) as u64;
                t_first_ns.saturating_sub(back)
            })
            .or_else(|| rec.run_info.as_ref().map(|r| r.started_ns))
    }

    /// The sample statistics and sample clock `hybrot latency` reports.
    pub fn sample_stats(
        self,
        replay: bool,
    ) -> (
        crate::SampleStats,
        Option<crate::sample_clock::SampleClockStats>,
    ) {
        self.clock.finish(replay)
    }
}

/// [`SampleSummary::time_origin_ns`] of the blocks a recording holds.
pub fn time_origin_ns(rec: &Recording) -> Option<u64> {
    SampleSummary::of(rec).time_origin_ns(rec)
}

fn seconds_since(origin: u64, t_ns: u64) -> f64 {
    crate::latency::diff_ns(t_ns, origin) / 1e9
}

/// Points for a line `width` pixels wide: min/max decimated when longer.
fn thin(points: Vec<(f64, f64)>, width: usize) -> Vec<(f64, f64)> {
    if points.len() <= 2 * width {
        return points;
    }
    let (x, y): (Vec<f64>, Vec<f64>) = points.into_iter().unzip();
    decimate_min_max(&x, &y, width)
}

/// Line width of the time-series figures, in points (min/max pairs).
const SERIES_WIDTH: usize = 1300;

/// `/control/joints` per rotation ("none" first), in degrees against run time
/// (s since `origin`, ns: [`SampleSummary::time_origin_ns`]).
pub fn joint_series(rec: &Recording, origin: u64) -> Vec<JointSeries> {
    let mut rotations: Vec<&str> = rec.joints.iter().map(|j| j.rotation.as_str()).collect();
    rotations.sort_by_key(|r| (*r != LabelRotation::None.name(), *r));
    rotations.dedup();
    rotations
        .into_iter()
        .map(|rot| {
            let mut steps: Vec<_> = rec.joints.iter().filter(|j| j.rotation == rot).collect();
            steps.sort_by_key(|j| j.t_ns);
            let series = |name: &str, f: fn(&hybrot_recording::JointsRecord) -> f64| {
                (
                    name.to_string(),
                    steps
                        .iter()
                        .map(|j| (seconds_since(origin, j.t_ns), f(j).to_degrees()))
                        .filter(|p| p.1.is_finite())
                        .collect::<Vec<_>>(),
                )
            };
            JointSeries {
                rotation: rot.to_string(),
                series: thin_all(vec![
                    series("hip left", |j| j.hip_left_rad),
                    series("hip right", |j| j.hip_right_rad),
                    series("knee 1", |j| j.knee1_rad),
                    series("knee 2", |j| j.knee2_rad),
                ]),
                calibrated_at_s: steps
                    .iter()
                    .find(|j| j.calibrated)
                    .map(|j| seconds_since(origin, j.t_ns)),
            }
        })
        .collect()
}

/// `/control/oscillators` per rotation: each oscillator's θ (degrees) over run
/// time (s since `origin`, ns).
pub fn oscillator_series(rec: &Recording, origin: u64) -> Vec<JointSeries> {
    let mut rotations: Vec<&str> = rec
        .oscillators
        .iter()
        .map(|o| o.rotation.as_str())
        .collect();
    rotations.sort_by_key(|r| (*r != LabelRotation::None.name(), *r));
    rotations.dedup();
    rotations
        .into_iter()
        .map(|rot| {
            let mut steps: Vec<_> = rec
                .oscillators
                .iter()
                .filter(|o| o.rotation == rot)
                .collect();
            steps.sort_by_key(|o| o.t_ns);
            let series = |name: &str, f: fn(&hybrot_recording::OscillatorsRecord) -> f64| {
                (
                    name.to_string(),
                    steps
                        .iter()
                        .map(|o| (seconds_since(origin, o.t_ns), f(o).to_degrees()))
                        .filter(|p| p.1.is_finite())
                        .collect::<Vec<_>>(),
                )
            };
            JointSeries {
                rotation: rot.to_string(),
                series: thin_all(vec![
                    series("hip θ", |o| o.hip.theta),
                    series("knee 1 θ", |o| o.knee1.theta),
                    series("knee 2 θ", |o| o.knee2.theta),
                ]),
                calibrated_at_s: steps
                    .iter()
                    .find(|o| o.calibrated)
                    .map(|o| seconds_since(origin, o.t_ns)),
            }
        })
        .collect()
}

/// `/robot/state` as figure data: each robot's distance walked since its last
/// respawn (m) and its hip angle to the vertical (degrees) against run time.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotSeries {
    /// (robot, (s, m)); the real robot reports no distance (no points).
    pub distance: Vec<(String, Vec<(f64, f64)>)>,
    /// (robot, (s, degrees)).
    pub hip_angle: Vec<(String, Vec<(f64, f64)>)>,
    /// (robot, falls by the end of the recording).
    pub falls: Vec<(String, u64)>,
}

/// The robots of `/robot/state` ("none", the real labels' robot, first) over run
/// time (s since `origin`, ns); `None` when the recording has no robot state.
pub fn robot_series(rec: &Recording, origin: u64) -> Option<RobotSeries> {
    let robots = rec.robot_states();
    if robots.is_empty() {
        return None;
    }
    let name = |rotation: &str, source: &str| match (rotation, source) {
        (_, "udp") => "the real robot".to_string(),
        ("none", _) => "real labels".to_string(),
        (r, _) => format!("labels rotated {r}"),
    };
    let mut out = RobotSeries {
        distance: Vec::new(),
        hip_angle: Vec::new(),
        falls: Vec::new(),
    };
    for (rotation, states) in &robots {
        let source = states.first().map_or("sim", |s| s.source.as_str());
        let n = name(rotation, source);
        let points = |f: &dyn Fn(&hybrot_recording::RobotStateRecord) -> f64| {
            thin(
                states
                    .iter()
                    .map(|s| (seconds_since(origin, s.t_ns), f(s)))
                    .filter(|p| p.1.is_finite())
                    .collect(),
                SERIES_WIDTH,
            )
        };
        out.distance.push((n.clone(), points(&|s| s.distance_m)));
        out.hip_angle
            .push((n.clone(), points(&|s| s.gyro_rad.to_degrees())));
        out.falls.push((n, states.last().map_or(0, |s| s.falls)));
    }
    Some(out)
}

fn thin_all(series: Vec<(String, Vec<(f64, f64)>)>) -> Vec<(String, Vec<(f64, f64)>)> {
    series
        .into_iter()
        .map(|(n, p)| (n, thin(p, SERIES_WIDTH)))
        .collect()
}

/// Smallest and largest finite value of the second coordinate, padded by 5 %
/// (a constant series gets ±1).
pub fn y_range<'a>(points: impl IntoIterator<Item = &'a (f64, f64)>) -> (f64, f64) {
    padded(points.into_iter().map(|p| p.1))
}

/// As [`y_range`] for the first coordinate.
pub fn x_range<'a>(points: impl IntoIterator<Item = &'a (f64, f64)>) -> (f64, f64) {
    padded(points.into_iter().map(|p| p.0))
}

fn padded(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |r, v| {
            (r.0.min(v), r.1.max(v))
        });
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo <= f64::EPSILON * hi.abs().max(1.0) {
        return (lo - 1.0, hi + 1.0);
    }
    let pad = (hi - lo) * 0.05;
    (lo - pad, hi + pad)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    fn decimation_keeps_the_extremes_of_every_bucket() {
        let n = 100_000;
        let x: Vec<f64> = (0..n).map(|i| i as f64 / 10_000.0).collect();
        let mut y = vec![0.0f32; n];
        y[12_345] = 5.0; // a one-sample spike
        y[777] = -3.0; // and a one-sample dip
        y[50_000] = f32::NAN;
        let d = decimate_min_max(&x, &y, 100);
        assert!(d.len() <= 200, "{} points", d.len());
        assert!(d.contains(&(x[12_345], 5.0)), "the spike survives");
        assert!(d.contains(&(x[777], -3.0)), "the dip survives");
        assert!(d.iter().all(|p| p.1.is_finite()));
        assert!(d.windows(2).all(|w| w[0].0 < w[1].0), "in time order");
        // Short input comes back whole (less the NaN).
        let short = decimate_min_max(
            &x[..10],
            &[1.0f32, 2.0, f32::NAN, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0],
            100,
        );
        assert_eq!(short.len(), 9);
        assert!(decimate_min_max::<f32>(&[], &[], 10).is_empty());
    }

    #[test]
    fn linear_bins_count_what_they_should() {
        let values = [0.0, 0.5, 1.0, 1.5, 2.0, 2.0, -1.0, 3.0, f64::NAN];
        let h = Histogram::linear(&values, 0.0, 2.0, 4).unwrap();
        assert_eq!(h.edges, vec![0.0, 0.5, 1.0, 1.5, 2.0]);
        // [0,0.5) [0.5,1) [1,1.5) [1.5,2]: the last bin takes its upper edge.
        assert_eq!(h.counts, vec![1, 1, 1, 3]);
        assert_eq!((h.below, h.above, h.non_finite), (1, 1, 1));
        assert_eq!(h.total(), 8);
        assert_eq!(h.max_count(), 3);
        assert!(Histogram::linear(&values, 1.0, 1.0, 4).is_none());
        assert!(Histogram::linear(&values, 0.0, 1.0, 0).is_none());
    }

    #[test]
    fn log_bins_span_whole_decades() {
        let h = Histogram::log10(&[0.5, 5.0, 50.0, 0.0, -1.0], 1).unwrap();
        assert_eq!(h.edges.len(), 4);
        assert!((h.edges[0] - 0.1).abs() < 1e-12 && (h.edges[3] - 100.0).abs() < 1e-9);
        assert_eq!(h.counts, vec![1, 1, 1]);
        assert_eq!(h.below, 2, "zero and negative values are below a log axis");
        let h = Histogram::log10(&[1.0, 2.0, 3.0, 10.0], 10).unwrap();
        assert_eq!(h.counts.iter().sum::<u64>(), 4);
        assert_eq!(
            h.counts.len(),
            10,
            "1..10 is one decade, the upper edge included"
        );
        assert!(Histogram::log10(&[0.0, -2.0], 10).is_none());
    }

    #[test]
    fn hop_and_reaction_histograms_count_every_value() {
        let values: Vec<f64> = (1..=1000).map(|i| f64::from(i) * 0.37).collect();
        let h = hop_histogram("a→b", &values).unwrap();
        assert_eq!(h.histogram.total(), 1000);
        assert_eq!(h.count, 1000);
        let d = crate::Distribution::from_values(values.clone()).unwrap();
        assert_eq!(
            (h.p50, h.p99),
            (d.p50, d.p99),
            "the same percentiles as hybrot latency"
        );
        let r = reaction_histogram(&[1.0, 2.0, 300.0], 250.0).unwrap();
        assert_eq!(r.over_budget, 1);
        assert_eq!(r.histogram.counts.iter().sum::<u64>(), 3);
        assert!(
            *r.histogram.edges.last().unwrap() >= 250.0,
            "the budget is on the axis"
        );
        assert!(reaction_histogram(&[], 250.0).is_none());
    }

    #[test]
    fn the_fit_matches_a_known_line() {
        let points: Vec<(f64, f64)> = (0..20)
            .map(|i| {
                let p = 0.8 + 0.02 * f64::from(i);
                (p, 0.5 * p + 0.1)
            })
            .collect();
        let ip = IntervalPoints {
            key: "lp_on_pd_on".into(),
            name: "LP-on → PD-on".into(),
            invariant: true,
            estimated: false,
            points,
        };
        let s = interval_scatter(&ip);
        let f = s.fit.unwrap();
        assert!((f.slope - 0.5).abs() < 1e-12 && (f.intercept - 0.1).abs() < 1e-12);
        assert!((f.r_squared - 1.0).abs() < 1e-12);
        let noisy = IntervalPoints {
            points: vec![(1.0, 1.0), (2.0, 3.0), (3.0, 2.0), (4.0, 4.0)],
            ..ip.clone()
        };
        let f = interval_scatter(&noisy).fit.unwrap();
        assert!((f.slope - 0.8).abs() < 1e-12 && (f.r_squared - 0.64).abs() < 1e-12);
        let one = IntervalPoints {
            points: vec![(1.0, 1.0)],
            ..ip
        };
        assert!(interval_scatter(&one).fit.is_none());
    }

    #[test]
    fn colour_pieces_join_without_gaps() {
        let pts: Vec<(f64, f64)> = (0..6).map(|i| (f64::from(i), 0.0)).collect();
        let pieces = colour_pieces(&pts, |x| {
            if (2.0..4.0).contains(&x) {
                Some("LP")
            } else {
                None
            }
        });
        let colours: Vec<Option<&str>> = pieces.iter().map(|p| p.0.as_deref()).collect();
        assert_eq!(colours, vec![None, Some("LP"), None]);
        assert_eq!(pieces[1].1, vec![(1.0, 0.0), (2.0, 0.0), (3.0, 0.0)]);
        assert_eq!(
            pieces[2].1.first(),
            Some(&(3.0, 0.0)),
            "shares the joining point"
        );
    }

    #[test]
    fn ranges_pad_and_survive_constants() {
        assert_eq!(y_range(&[(0.0, 2.0), (1.0, 2.0)]), (1.0, 3.0));
        let (lo, hi) = x_range(&[(0.0, 0.0), (10.0, 0.0)]);
        assert!((lo + 0.5).abs() < 1e-12 && (hi - 10.5).abs() < 1e-12);
        assert_eq!(y_range(&[]), (0.0, 1.0));
    }
}
