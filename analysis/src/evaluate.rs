//! Sorting accuracy of a recording against its ground truth, with the
//! thesis's metric: the Jaccard index of detection periods (a neuron's period
//! runs from the moment the sorter switches to it until it switches to
//! another), per neuron and averaged over LP, PY and PD, before the FSM (the
//! classifier's labels, `/classify/labels`) and after it (the FSM's onsets,
//! `/fsm/events`); beside it, the FSM's events matched one-to-one to the true
//! bursts ([`match_onsets`]): missed bursts, spurious events, onset error and
//! decision delay per neuron.
//!
//! The reference periods come from `/truth/bursts`: each true onset opens a
//! period that lasts until the next true onset of any neuron, so they have the
//! same switch-to-switch shape as the sorter's. Only the scored span is
//! compared ([`scored_span`]): the span the classifier saw (first to last
//! labelled sample), from the end of every calibration or training span
//! ([`ExcludedSpan`]: the normaliser's, the threshold classifier's, a live
//! training span), because in those the sorter labels noise or is still being
//! fitted and its misses say nothing about how it sorts.
//!
//! Without a reference (one electrode, no truth), [`internal_report`] says what
//! the events themselves show: the pyloric order, the periods, the burst
//! durations, and the units' silhouette ([`crate::cluster`]).

use std::collections::BTreeMap;

use hybrot_algo::invariants::cycles_in_order;
use hybrot_algo::jaccard::{jaccard_of, onset_segments, JaccardReport, Segment};
use hybrot_algo::switch_log::SwitchLog;
use hybrot_algo::Label;
use serde::{Deserialize, Serialize};

use crate::cluster::ClusterQuality;
use crate::stats::{nearest_rank, Distribution};
use hybrot_recording::records::{BurstEventRecord, TruthBurstRecord};
use hybrot_recording::Recording;

/// Default matching window: an event may start up to this long before a true onset…
pub const MATCH_BEFORE_MS: f64 = 50.0;
/// …and up to this long after it.
pub const MATCH_AFTER_MS: f64 = 100.0;

/// Where an FSM event's onset must lie, around a true onset, to match that burst:
/// `[true onset − before_ms, true onset + after_ms]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MatchWindow {
    pub before_ms: f64,
    pub after_ms: f64,
}

impl Default for MatchWindow {
    fn default() -> Self {
        Self {
            before_ms: MATCH_BEFORE_MS,
            after_ms: MATCH_AFTER_MS,
        }
    }
}

impl MatchWindow {
    /// (before, after) in samples at `rate` (rounded).
    pub fn samples(&self, rate: f64) -> Result<(u64, u64), EvaluationError> {
        let ok = |ms: f64| ms.is_finite() && ms >= 0.0;
        if !(ok(self.before_ms) && ok(self.after_ms) && rate.is_finite() && rate > 0.0) {
            return Err(EvaluationError::BadWindow(self.before_ms, self.after_ms));
        }
        let n = |ms: f64| (ms * rate / 1000.0).round() as u64;
        Ok((n(self.before_ms), n(self.after_ms)))
    }
}

/// How the events were matched, as the report states it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MatchingRule {
    pub before_ms: f64,
    pub after_ms: f64,
    pub before_samples: u64,
    pub after_samples: u64,
    /// The rule in words.
    pub rule: String,
}

/// The rule [`match_onsets`] applies, in words.
pub const MATCHING_RULE: &str =
    "one-to-one per neuron: each true burst matches at most one event of its \
neuron and each event at most one burst, when the event's onset lies in [burst onset - before, \
burst onset + after]; the matching has the most pairs, and of those the least total |onset error|";

/// Median and interquartile range (nearest rank: the 25th, 50th and 75th
/// percentiles are values of the set).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Spread {
    pub count: usize,
    pub median: f64,
    pub p25: f64,
    pub p75: f64,
}

impl Spread {
    /// `None` for no (non-NaN) values.
    pub fn of(mut values: Vec<f64>) -> Option<Self> {
        values.retain(|v| !v.is_nan());
        if values.is_empty() {
            return None;
        }
        values.sort_by(f64::total_cmp);
        let at = |q| values[nearest_rank(q, values.len()) - 1];
        Some(Self {
            count: values.len(),
            median: at(50),
            p25: at(25),
            p75: at(75),
        })
    }
}

/// One neuron's FSM events against its true bursts (onsets inside the compared
/// span). `true_bursts = matched + missed_bursts`, `events = matched + spurious_events`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NeuronScore {
    pub true_bursts: usize,
    pub events: usize,
    pub matched: usize,
    pub missed_bursts: usize,
    pub spurious_events: usize,
    /// Event onset_sample − true onset of the matched pairs, ms.
    pub onset_error_ms: Option<Spread>,
    /// Event decided_sample − true onset of the matched pairs, ms.
    pub decision_delay_ms: Option<Spread>,
}

/// Jaccard indices of one comparison.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JaccardSummary {
    pub lp: Option<f64>,
    pub py: Option<f64>,
    pub pd: Option<f64>,
    /// Mean over the neurons present in either input.
    pub mean: Option<f64>,
}

impl From<JaccardReport> for JaccardSummary {
    fn from(r: JaccardReport) -> Self {
        Self {
            lp: r.per_neuron[0],
            py: r.per_neuron[1],
            pd: r.per_neuron[2],
            mean: r.mean,
        }
    }
}

/// What `hybrot evaluate` reports.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvaluationReport {
    /// What the sorter was compared with ("truth" or "threshold").
    pub against: String,
    /// Which sorting was evaluated ("recorded" labels and events, or an offline
    /// re-sort such as "mlp model.json").
    pub sorter: String,
    /// First and last sample compared.
    pub first_sample: u64,
    pub last_sample: u64,
    pub sample_rate_hz: f64,
    pub before_fsm: JaccardSummary,
    pub after_fsm: JaccardSummary,
    /// How FSM events were matched to reference bursts.
    pub matching: MatchingRule,
    /// Per neuron (LP, PY, PD): the matched counts, onset error and decision delay.
    pub neurons: BTreeMap<String, NeuronScore>,
    /// Per neuron: FSM decision sample − reference onset, for matched bursts.
    pub detection_delay_samples: BTreeMap<String, Distribution>,
    /// Per neuron: reference bursts inside the compared span that no event matched.
    pub missed_bursts: BTreeMap<String, usize>,
    /// Per neuron: events inside the compared span that matched no reference burst.
    pub spurious_events: BTreeMap<String, usize>,
    /// What was scored (`first_sample..=last_sample` above) and why it starts
    /// there: the calibration and training spans left out. Absent in reports
    /// written before it existed.
    #[serde(default)]
    pub scored_span: ScoredSpan,
}

/// A span of samples that is not scored: a calibration or training span, in
/// which the sorter (or the reference) labels noise or is still being fitted.
/// Half-open: `start_sample..end_sample`.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ExcludedSpan {
    /// What the span is, as the report prints it ("the normaliser's calibration").
    pub name: String,
    pub start_sample: u64,
    /// The first sample after the span.
    pub end_sample: u64,
}

impl ExcludedSpan {
    pub fn new(name: impl Into<String>, start_sample: u64, end_sample: u64) -> Self {
        Self {
            name: name.into(),
            start_sample,
            end_sample,
        }
    }
}

/// The samples a report scores, and why they start where they do.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ScoredSpan {
    /// First and last sample scored (inclusive).
    pub first_sample: u64,
    pub last_sample: u64,
    /// The calibration and training spans left out (non-empty ones, by start).
    pub excluded: Vec<ExcludedSpan>,
    /// Why the span starts where it does, in words.
    pub reason: String,
    /// What the recording did not say and was assumed instead (old recordings).
    #[serde(default)]
    pub notes: Vec<String>,
}

/// The calibration lengths of the pipeline that sorted (from its configuration),
/// in samples.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CalibrationLengths {
    /// `window.calibration_s`: the normaliser emits nothing before it ends.
    pub normaliser_samples: u64,
    /// `classify.threshold.calibration_s` when the threshold classifier sorts with a
    /// threshold `"auto"` (it labels noise over the span); `None` otherwise.
    pub threshold_samples: Option<u64>,
}

/// Name of the normaliser's calibration span.
pub const NORMALISER_SPAN: &str = "the normaliser's calibration";
/// Name of the threshold classifier's calibration span.
pub const THRESHOLD_SPAN: &str = "the threshold calibration";

/// The calibration spans of a run whose first acquired sample is `run_start` and
/// whose classifier received its first (normalised) sample at `classifier_start`:
/// the normaliser's first `normaliser_samples` samples, then the threshold
/// classifier's span, which starts at the classifier's first sample (it counts
/// the samples it is given; a gap inside the span would end it later than this
/// says). Spans of zero length are left out.
pub fn calibration_spans(
    run_start: u64,
    classifier_start: u64,
    lengths: CalibrationLengths,
) -> Vec<ExcludedSpan> {
    let mut spans = vec![ExcludedSpan::new(
        NORMALISER_SPAN,
        run_start,
        run_start.saturating_add(lengths.normaliser_samples),
    )];
    if let Some(n) = lengths.threshold_samples {
        spans.push(ExcludedSpan::new(
            THRESHOLD_SPAN,
            classifier_start,
            classifier_start.saturating_add(n),
        ));
    }
    spans.retain(|s| s.end_sample > s.start_sample);
    spans
}

/// Seconds of a sample index, for the report's words.
fn secs(sample: u64, rate: f64) -> f64 {
    sample as f64 / rate
}

/// The scored span of a sorting that labelled `first..=last`, given the spans not
/// to score: it starts after the end of every one of them (they may overlap, touch
/// or leave gaps; the latest end counts, so a gap between two spans is not scored
/// either) and never before `first`. Empty or inverted spans are ignored. `Err`
/// when nothing is left (the recording ends inside a span).
pub fn scored_span(
    first: u64,
    last: u64,
    excluded: &[ExcludedSpan],
    sample_rate_hz: f64,
) -> Result<ScoredSpan, EvaluationError> {
    let mut spans: Vec<ExcludedSpan> = excluded
        .iter()
        .filter(|s| s.end_sample > s.start_sample)
        .cloned()
        .collect();
    spans.sort_by_key(|s| (s.start_sample, s.end_sample));
    let start = spans.iter().map(|s| s.end_sample).fold(first, u64::max);
    let rate = if sample_rate_hz.is_finite() && sample_rate_hz > 0.0 {
        sample_rate_hz
    } else {
        10_000.0
    };
    let words = |s: &ExcludedSpan| {
        format!(
            "{} ({:.1}–{:.1} s)",
            s.name,
            secs(s.start_sample, rate),
            secs(s.end_sample, rate)
        )
    };
    let listed: Vec<String> = spans.iter().map(words).collect();
    if start > last {
        return Err(EvaluationError::NothingScored {
            first,
            last,
            spans: listed.join(", "),
        });
    }
    let reason = match listed.as_slice() {
        [] => "the classifier's first to last labelled sample (no calibration or training span)"
            .to_string(),
        [one] => format!("after {one}"),
        [init @ .., tail] => format!("after {} and {tail}", init.join(", ")),
    };
    Ok(ScoredSpan {
        first_sample: start,
        last_sample: last,
        excluded: spans,
        reason,
        notes: Vec::new(),
    })
}

impl ScoredSpan {
    /// "scored samples A..=B (x–y s): after ..." and the notes, one line each.
    pub fn render(&self, sample_rate_hz: f64) -> String {
        let rate = if sample_rate_hz.is_finite() && sample_rate_hz > 0.0 {
            sample_rate_hz
        } else {
            10_000.0
        };
        let mut out = format!(
            "scored samples {}..={} ({:.1}–{:.1} s): {}\n",
            self.first_sample,
            self.last_sample,
            secs(self.first_sample, rate),
            secs(self.last_sample.saturating_add(1), rate),
            self.reason
        );
        for n in &self.notes {
            out.push_str(&format!("note: {n}\n"));
        }
        out
    }
}

/// Why a recording cannot be evaluated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EvaluationError {
    #[error("the recording has no /truth/bursts (only synthetic cards publish ground truth); try --against threshold, or --internal")]
    NoTruth,
    #[error("the recording has no /classify/labels: the classifier never ran")]
    NoLabels,
    #[error("the reference has no bursts")]
    EmptyReference,
    #[error("inconsistent segments: {0}")]
    Segments(String),
    #[error("matching window {0} ms before, {1} ms after: both must be finite and >= 0")]
    BadWindow(f64, f64),
    #[error(
        "nothing to score: the classifier labelled samples {first}..={last}, all inside {spans}"
    )]
    NothingScored {
        first: u64,
        last: u64,
        spans: String,
    },
}

/// The label a recorded neuron name stands for; a name that is no label
/// ([`Label::from_name`]) counts as noise.
pub fn label_of(name: &str) -> Label {
    Label::from_name(name).unwrap_or(Label::Noise)
}

/// Onsets in sample order: a sorter's switches already are and are read where
/// they lie; others (events from several neurons) are copied and sorted.
#[derive(Clone)]
enum InOrder<I> {
    AsGiven(I),
    Sorted(std::vec::IntoIter<(Label, u64)>),
}

impl<I: Iterator<Item = (Label, u64)> + Clone> InOrder<I> {
    fn of(onsets: I) -> Self {
        let mut prev = 0u64;
        let sorted = onsets.clone().all(|(_, s)| {
            let ok = s >= prev;
            prev = s;
            ok
        });
        if sorted {
            Self::AsGiven(onsets)
        } else {
            let mut owned: Vec<(Label, u64)> = onsets.collect();
            owned.sort_by_key(|&(_, s)| s);
            Self::Sorted(owned.into_iter())
        }
    }
}

impl<I: Iterator<Item = (Label, u64)>> Iterator for InOrder<I> {
    type Item = (Label, u64);
    fn next(&mut self) -> Option<(Label, u64)> {
        match self {
            Self::AsGiven(i) => i.next(),
            Self::Sorted(i) => i.next(),
        }
    }
}

/// Switch-to-switch detection periods of onsets in sample order, cut to
/// `first..=last`, one at a time: a long run's periods are never a list.
fn periods(
    sorted: impl Iterator<Item = (Label, u64)>,
    first: u64,
    last: u64,
) -> impl Iterator<Item = Segment> {
    onset_segments(sorted, last.saturating_add(1))
        .filter(move |s| s.last_sample >= first && s.first_sample <= last)
        .map(move |mut s| {
            s.first_sample = s.first_sample.max(first);
            s.last_sample = s.last_sample.min(last);
            s
        })
}

/// One sorting of a recording: where the classifier switched label (before the
/// FSM) and the FSM's onsets (after it).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Sorting {
    /// Who sorted ("recorded", or the offline sorter's name).
    pub name: String,
    /// (label, sample) at every change of the classifier's label, in order.
    pub switches: SwitchLog,
    /// The FSM's onsets as the recorder writes them (onset and decision samples).
    pub events: Vec<BurstEventRecord>,
    /// The span the classifier saw.
    pub first_sample: u64,
    pub last_sample: u64,
    /// The sorter's calibration and training spans ([`calibration_spans`], a live
    /// training span): not scored.
    pub excluded: Vec<ExcludedSpan>,
    /// What the recording did not say about those spans (printed with them).
    pub notes: Vec<String>,
}

/// What a sorting is compared with: bursts with onsets (and offsets).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Reference {
    pub name: String,
    pub bursts: Vec<TruthBurstRecord>,
    /// Spans in which the reference itself is not valid (a threshold reference's
    /// calibration, labelled noise): not scored either.
    pub excluded: Vec<ExcludedSpan>,
}

/// (label, sample) at each change of label in a time-ordered (sample, label) stream.
pub fn switches(labelled: impl IntoIterator<Item = (u64, Label)>) -> SwitchLog {
    SwitchLog::from_labelled(labelled)
}

/// The thesis's Jaccard index of the switch-to-switch detection periods of
/// `sorter` against those of `reference` (both (label, onset) lists), over
/// `first..=last`.
pub fn period_jaccard<A, B>(
    sorter: A,
    reference: B,
    first: u64,
    last: u64,
) -> Result<JaccardSummary, EvaluationError>
where
    A: IntoIterator<Item = (Label, u64)>,
    A::IntoIter: Clone,
    B: IntoIterator<Item = (Label, u64)>,
    B::IntoIter: Clone,
{
    let sorter = InOrder::of(sorter.into_iter());
    let reference = InOrder::of(reference.into_iter());
    jaccard_of(
        periods(sorter, first, last),
        periods(reference, first, last),
    )
    .map(JaccardSummary::from)
    .map_err(|e| EvaluationError::Segments(e.to_string()))
}

/// The recording's own sorting: the recorded label runs and FSM events.
pub fn recorded_sorting(rec: &Recording) -> Result<Sorting, EvaluationError> {
    let (Some(first_run), Some(last_run)) = (rec.labels.first(), rec.labels.last()) else {
        return Err(EvaluationError::NoLabels);
    };
    let switches = switches(
        rec.labels
            .iter()
            .map(|r| (r.first_sample, label_of(&r.neuron))),
    );
    Ok(Sorting {
        name: "recorded".into(),
        switches,
        events: rec.events.clone(),
        first_sample: first_run.first_sample,
        last_sample: last_run.last_sample,
        excluded: Vec::new(),
        notes: Vec::new(),
    })
}

/// The synthetic card's ground truth.
pub fn truth_reference(rec: &Recording) -> Result<Reference, EvaluationError> {
    if rec.truth_bursts.is_empty() {
        return Err(EvaluationError::NoTruth);
    }
    Ok(Reference {
        name: "truth".into(),
        bursts: rec.truth_bursts.clone(),
        excluded: Vec::new(),
    })
}

/// [`truth_reference`], moving the bursts out of `rec` rather than copying them.
pub fn take_truth_reference(rec: &mut Recording) -> Result<Reference, EvaluationError> {
    if rec.truth_bursts.is_empty() {
        return Err(EvaluationError::NoTruth);
    }
    Ok(Reference {
        name: "truth".into(),
        bursts: std::mem::take(&mut rec.truth_bursts),
        excluded: Vec::new(),
    })
}

/// A reference from a classifier's label switches (e.g. the threshold classifier's
/// per-sample states): each non-noise switch opens a burst that ends before the next
/// switch; the last ends at `last_sample`.
pub fn reference_from_switches(name: &str, switches: &SwitchLog, last_sample: u64) -> Reference {
    let mut next = switches.iter().skip(1).map(|(_, s)| s);
    let bursts = switches
        .iter()
        .filter_map(|(l, on)| {
            let offset = next
                .next()
                .map_or(last_sample, |next| next.saturating_sub(1).max(on));
            (l != Label::Noise).then(|| TruthBurstRecord {
                neuron: l.name().into(),
                onset_sample: on,
                offset_sample: offset,
            })
        })
        .collect();
    Reference {
        name: name.into(),
        bursts,
        excluded: Vec::new(),
    }
}

#[derive(Clone, Copy)]
enum Step {
    /// The burst of this row is left unmatched.
    Up,
    /// The event of this column is left unmatched.
    Left,
    /// The burst and the event are a pair.
    Pair,
}

/// (pairs, total |error|): more pairs is better, then less error.
type Score = (usize, std::cmp::Reverse<u64>);

/// One row of [`match_onsets`]'s table: burst `r`'s best scores over the first
/// `j` events, for `j` in `start..=end` (below `start` its events cannot match;
/// above `end` nothing changes).
struct Row {
    start: usize,
    end: usize,
    score: Vec<Score>,
    step: Vec<Step>,
}

impl Row {
    fn at(&self, j: usize) -> Score {
        self.score[j.min(self.end) - self.start]
    }
}

/// One-to-one matching of event onsets to true onsets (one neuron): a pair needs
/// `true − before <= event <= true + after`; each true onset and each event is in at
/// most one pair. Of all such matchings it returns one with the most pairs, and of
/// those one with the least total |event − true|. Returns (truth index, event index)
/// pairs, in time order; inputs need not be sorted.
///
/// Why this is optimal: every window has the same length, so windows are ordered
/// alike by start and by end. If a matching crosses (events e1 < e2 paired with
/// true onsets t1 > t2), swapping the partners keeps both pairs in their windows
/// (t2 − before <= e1 <= e2 <= t2 + after, and likewise for t1) and does not increase
/// |e1 − t2| + |e2 − t1| (|x − y| is a Monge cost), so some optimal matching has no
/// crossing. The dynamic programme below finds the best non-crossing matching exactly
/// (the longest-common-subsequence recurrence over the sorted onsets, restricted to the
/// events inside each burst's window): O(pairs inside windows + bursts + events). A
/// unit test checks it against exhaustive search.
pub fn match_onsets(truth: &[u64], events: &[u64], before: u64, after: u64) -> Vec<(usize, usize)> {
    let mut t_order: Vec<usize> = (0..truth.len()).collect();
    t_order.sort_by_key(|&i| (truth[i], i));
    let mut e_order: Vec<usize> = (0..events.len()).collect();
    e_order.sort_by_key(|&i| (events[i], i));
    let ev: Vec<u64> = e_order.iter().map(|&i| events[i]).collect();
    let zero: Score = (0, std::cmp::Reverse(0));
    // Row 0: no burst yet. Events are numbered 1..=m; j = 0 is "none".
    let base = || Row {
        start: 0,
        end: 0,
        score: vec![zero],
        step: vec![Step::Up],
    };
    // The table is kept for one block of bursts at a time, so a long run's
    // matching needs memory for its longest block, not for all its bursts. A burst
    // whose window starts past every event the bursts before it could reach
    // (start >= the previous row's end) reads that row only at its end, i.e. the
    // best score so far, a constant: the bursts before it and those from it on
    // are then matched independently, and as the score is a sum, the best of the
    // whole is the best of each (with the same choice among ties: the traceback
    // of the whole table enters that row at its end as well).
    let mut rows = vec![base()];
    let mut first_of_block = 0usize;
    let mut pairs = Vec::new();
    for (k, &ti) in t_order.iter().enumerate() {
        let on = truth[ti];
        // Events lo..=hi (1-based) lie in the window; lo and hi never decrease
        // from one burst to the next, nor does start = lo − 1.
        let lo = ev.partition_point(|&x| x < on.saturating_sub(before)) + 1;
        let hi = ev.partition_point(|&x| x <= on.saturating_add(after));
        let start = lo - 1;
        if rows.len() > 1 && start >= rows[rows.len() - 1].end {
            trace_back(&rows, &t_order[first_of_block..], &e_order, &mut pairs);
            rows.clear();
            rows.push(base());
            first_of_block = k;
        }
        let row = next_row(&rows[rows.len() - 1], on, lo, hi, &ev);
        rows.push(row);
    }
    trace_back(&rows, &t_order[first_of_block..], &e_order, &mut pairs);
    pairs
}

/// [`match_onsets`]'s row for the burst at `on` whose window holds events
/// `lo..=hi` (1-based, of the sorted `ev`), after the row `prev`.
fn next_row(prev: &Row, on: u64, lo: usize, hi: usize, ev: &[u64]) -> Row {
    let start = lo - 1;
    let mut row = Row {
        start,
        end: hi.max(start),
        score: vec![prev.at(start)],
        step: vec![Step::Up],
    };
    for j in lo..=hi {
        let up = prev.at(j);
        let left = row.score[j - 1 - start];
        let (pairs, std::cmp::Reverse(cost)) = prev.at(j - 1);
        let pair = (pairs + 1, std::cmp::Reverse(cost + on.abs_diff(ev[j - 1])));
        let (best, step) = if pair > up && pair > left {
            (pair, Step::Pair)
        } else if left > up {
            (left, Step::Left)
        } else {
            (up, Step::Up)
        };
        row.score.push(best);
        row.step.push(step);
    }
    row
}

/// Appends the pairs of one block of [`match_onsets`]'s table (rows 1.. for the
/// bursts `t_order[0..]`), in time order, entering its last row at its end.
fn trace_back(rows: &[Row], t_order: &[usize], e_order: &[usize], pairs: &mut Vec<(usize, usize)>) {
    let from = pairs.len();
    let (mut r, mut j) = (rows.len() - 1, e_order.len());
    while r > 0 {
        let row = &rows[r];
        j = j.min(row.end);
        match row.step[j - row.start] {
            Step::Up => r -= 1,
            Step::Left => j -= 1,
            Step::Pair => {
                pairs.push((t_order[r - 1], e_order[j - 1]));
                r -= 1;
                j -= 1;
            }
        }
    }
    pairs[from..].reverse();
}

/// One neuron's events against its true bursts; also the matched decision delays
/// in samples.
fn score_neuron(
    bursts: &[&TruthBurstRecord],
    events: &[&BurstEventRecord],
    window: (u64, u64),
    rate: f64,
) -> (NeuronScore, Vec<f64>) {
    let truth: Vec<u64> = bursts.iter().map(|b| b.onset_sample).collect();
    let onsets: Vec<u64> = events.iter().map(|e| e.onset_sample).collect();
    let pairs = match_onsets(&truth, &onsets, window.0, window.1);
    let ms = |samples: f64| samples * 1000.0 / rate;
    let signed = |a: u64, b: u64| (i128::from(a) - i128::from(b)) as f64;
    let delays: Vec<f64> = pairs
        .iter()
        .map(|&(t, e)| signed(events[e].decided_sample, truth[t]))
        .collect();
    let score = NeuronScore {
        true_bursts: bursts.len(),
        events: events.len(),
        matched: pairs.len(),
        missed_bursts: bursts.len() - pairs.len(),
        spurious_events: events.len() - pairs.len(),
        onset_error_ms: Spread::of(
            pairs
                .iter()
                .map(|&(t, e)| ms(signed(onsets[e], truth[t])))
                .collect(),
        ),
        decision_delay_ms: Spread::of(delays.iter().map(|&d| ms(d)).collect()),
    };
    (score, delays)
}

/// Scores a sorting against a reference with the thesis's metric, plus the
/// events matched one-to-one to the reference's bursts in the default
/// [`MatchWindow`].
pub fn evaluate(
    sorting: &Sorting,
    reference: &Reference,
    sample_rate_hz: f64,
) -> Result<EvaluationReport, EvaluationError> {
    evaluate_with(sorting, reference, sample_rate_hz, MatchWindow::default())
}

/// [`evaluate`] with the given matching window. Bursts and events count when their
/// onset lies in the scored span ([`scored_span`]: the classifier's first to last
/// sample, from the end of the sorting's and the reference's excluded spans).
pub fn evaluate_with(
    sorting: &Sorting,
    reference: &Reference,
    sample_rate_hz: f64,
    window: MatchWindow,
) -> Result<EvaluationReport, EvaluationError> {
    if reference.bursts.is_empty() {
        return Err(EvaluationError::EmptyReference);
    }
    let samples = window.samples(sample_rate_hz)?;
    let excluded: Vec<ExcludedSpan> = sorting
        .excluded
        .iter()
        .chain(&reference.excluded)
        .cloned()
        .collect();
    let mut span = scored_span(
        sorting.first_sample,
        sorting.last_sample,
        &excluded,
        sample_rate_hz,
    )?;
    span.notes = sorting.notes.clone();
    let (first, last) = (span.first_sample, span.last_sample);
    let truth: Vec<(Label, u64)> = reference
        .bursts
        .iter()
        .map(|t| (label_of(&t.neuron), t.onset_sample))
        .collect();
    let event_onsets = sorting
        .events
        .iter()
        .map(|e| (label_of(&e.neuron), e.onset_sample));
    let before_fsm = period_jaccard(&sorting.switches, truth.iter().copied(), first, last)?;
    let event_onsets: Vec<(Label, u64)> = event_onsets.collect();
    let after_fsm = period_jaccard(
        event_onsets.iter().copied(),
        truth.iter().copied(),
        first,
        last,
    )?;
    let inside = |s: u64| (first..=last).contains(&s);
    let mut neurons = BTreeMap::new();
    let mut detection_delay_samples = BTreeMap::new();
    for label in Label::NEURONS {
        let bursts: Vec<&TruthBurstRecord> = reference
            .bursts
            .iter()
            .filter(|b| label_of(&b.neuron) == label && inside(b.onset_sample))
            .collect();
        let events: Vec<&BurstEventRecord> = sorting
            .events
            .iter()
            .filter(|e| label_of(&e.neuron) == label && inside(e.onset_sample))
            .collect();
        let (score, delays) = score_neuron(&bursts, &events, samples, sample_rate_hz);
        if let Some(d) = Distribution::from_values(delays) {
            detection_delay_samples.insert(label.name().to_string(), d);
        }
        neurons.insert(label.name().to_string(), score);
    }
    let count = |f: fn(&NeuronScore) -> usize| {
        neurons
            .iter()
            .map(|(n, s)| (n.clone(), f(s)))
            .collect::<BTreeMap<_, _>>()
    };
    Ok(EvaluationReport {
        against: reference.name.clone(),
        sorter: sorting.name.clone(),
        first_sample: first,
        last_sample: last,
        sample_rate_hz,
        before_fsm,
        after_fsm,
        matching: MatchingRule {
            before_ms: window.before_ms,
            after_ms: window.after_ms,
            before_samples: samples.0,
            after_samples: samples.1,
            rule: MATCHING_RULE.into(),
        },
        missed_bursts: count(|s| s.missed_bursts),
        spurious_events: count(|s| s.spurious_events),
        neurons,
        detection_delay_samples,
        scored_span: span,
    })
}

/// Evaluates the recording's own sorting against its ground truth.
pub fn evaluate_against_truth(rec: &Recording) -> Result<EvaluationReport, EvaluationError> {
    let reference = truth_reference(rec)?;
    let sorting = recorded_sorting(rec)?;
    evaluate(&sorting, &reference, sample_rate_of(rec))
}

/// The recording's sample rate (10 kHz when it does not say).
pub fn sample_rate_of(rec: &Recording) -> f64 {
    rec.run_info
        .as_ref()
        .map(|r| r.sample_rate_hz)
        .filter(|r| r.is_finite() && *r > 0.0)
        .unwrap_or(10_000.0)
}

/// LP, PY, PD (those present), then any other name.
fn in_pyloric_order<T>(map: &BTreeMap<String, T>) -> Vec<(&str, &T)> {
    let mut v: Vec<(&str, &T)> = map.iter().map(|(k, t)| (k.as_str(), t)).collect();
    v.sort_by_key(|(k, _)| {
        Label::NEURONS
            .iter()
            .position(|l| l.name() == *k)
            .unwrap_or(Label::NEURONS.len())
    });
    v
}

fn fmt_spread(s: Option<&Spread>) -> String {
    s.map_or("-".to_string(), |s| {
        format!("{:.1} [{:.1}, {:.1}]", s.median, s.p25, s.p75)
    })
}

/// A compact human-readable rendering.
pub fn render_evaluation(r: &EvaluationReport) -> String {
    use std::fmt::Write;
    let f = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{:.2} %", 100.0 * x));
    let mut out = String::new();
    let _ = writeln!(
        out,
        "accuracy of the {} sorting against {} over samples {}..={} ({:.1} s)",
        r.sorter,
        r.against,
        r.first_sample,
        r.last_sample,
        (r.last_sample.saturating_sub(r.first_sample) + 1) as f64 / r.sample_rate_hz
    );
    out.push_str(&r.scored_span.render(r.sample_rate_hz));
    let _ = writeln!(out, "Jaccard index of detection periods:");
    let _ = writeln!(
        out,
        "{:<12} {:>9} {:>9} {:>9} {:>9}",
        "", "LP", "PY", "PD", "mean"
    );
    for (name, j) in [("before FSM", &r.before_fsm), ("after FSM", &r.after_fsm)] {
        let _ = writeln!(
            out,
            "{name:<12} {:>9} {:>9} {:>9} {:>9}",
            f(j.lp),
            f(j.py),
            f(j.pd),
            f(j.mean)
        );
    }
    let m = &r.matching;
    let _ = writeln!(
        out,
        "FSM events against {}'s bursts, matched one-to-one per neuron: an event matches a burst when its \
onset lies in [burst onset - {} ms, burst onset + {} ms] ({} / {} samples); most pairs, then least total |onset error|",
        r.against, m.before_ms, m.after_ms, m.before_samples, m.after_samples
    );
    let _ = writeln!(
        out,
        "{:<6} {:>7} {:>7} {:>8} {:>7} {:>9}  {:<28} decision delay ms: p50 [IQR]",
        "neuron", "bursts", "events", "matched", "missed", "spurious", "onset error ms: p50 [IQR]",
    );
    for (neuron, n) in in_pyloric_order(&r.neurons) {
        let _ = writeln!(
            out,
            "{neuron:<6} {:>7} {:>7} {:>8} {:>7} {:>9}  {:<28} {}",
            n.true_bursts,
            n.events,
            n.matched,
            n.missed_bursts,
            n.spurious_events,
            fmt_spread(n.onset_error_ms.as_ref()),
            fmt_spread(n.decision_delay_ms.as_ref())
        );
    }
    out
}

/// Period of one neuron: successive onsets of its events.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PeriodStats {
    /// Intervals between successive onsets.
    pub count: usize,
    pub median_s: f64,
    /// Standard deviation (n − 1) / mean; `None` below two intervals.
    pub cv: Option<f64>,
}

/// One neuron's events, without a reference.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InternalNeuron {
    pub events: usize,
    pub period: Option<PeriodStats>,
    /// From each onset to the next event of another neuron, ms.
    pub burst_duration_ms: Option<Spread>,
}

/// What the FSM's events (and the sorter's clusters) say without a reference:
/// `hybrot evaluate --internal`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InternalReport {
    /// Always "internal" (tells this report from an [`EvaluationReport`]).
    pub kind: String,
    pub sorter: String,
    pub first_sample: u64,
    pub last_sample: u64,
    pub sample_rate_hz: f64,
    /// Of the spans from one LP onset to the next, those holding exactly one PY
    /// then one PD onset ([`cycles_in_order`]).
    pub cycles: usize,
    pub cycles_in_order: usize,
    pub in_order_fraction: Option<f64>,
    /// LP, PY and PD.
    pub neurons: BTreeMap<String, InternalNeuron>,
    /// The units' silhouette, where the sorter has a feature space.
    pub cluster_quality: Option<ClusterQuality>,
    /// Why there is no cluster quality, when there is none.
    pub cluster_quality_note: Option<String>,
}

/// The internal report of a sorting's events (those with onsets in its span).
/// `cluster` comes from the caller (the sorter's features: see
/// [`crate::cluster::unit_silhouette`]); `note` says why it is absent.
pub fn internal_report(
    sorting: &Sorting,
    sample_rate_hz: f64,
    cluster: Option<ClusterQuality>,
    note: Option<String>,
) -> InternalReport {
    let (first, last) = (sorting.first_sample, sorting.last_sample);
    let mut onsets: Vec<(Label, u64)> = sorting
        .events
        .iter()
        .map(|e| (label_of(&e.neuron), e.onset_sample))
        .filter(|&(l, s)| l != Label::Noise && (first..=last).contains(&s))
        .collect();
    onsets.sort_by_key(|&(l, s)| (s, l.as_u8()));
    let (in_order, cycles) = cycles_in_order(&onsets);
    let mut neurons = BTreeMap::new();
    for label in Label::NEURONS {
        let mine: Vec<usize> = (0..onsets.len())
            .filter(|&i| onsets[i].0 == label)
            .collect();
        let periods: Vec<f64> = mine
            .windows(2)
            .map(|w| (onsets[w[1]].1 - onsets[w[0]].1) as f64 / sample_rate_hz)
            .collect();
        let durations: Vec<f64> = mine
            .iter()
            .filter_map(|&i| {
                onsets[i + 1..]
                    .iter()
                    .find(|(l, _)| *l != label)
                    .map(|&(_, next)| (next - onsets[i].1) as f64 * 1000.0 / sample_rate_hz)
            })
            .collect();
        neurons.insert(
            label.name().to_string(),
            InternalNeuron {
                events: mine.len(),
                period: period_stats(&periods),
                burst_duration_ms: Spread::of(durations),
            },
        );
    }
    InternalReport {
        kind: "internal".into(),
        sorter: sorting.name.clone(),
        first_sample: first,
        last_sample: last,
        sample_rate_hz,
        cycles,
        cycles_in_order: in_order,
        in_order_fraction: (cycles > 0).then(|| in_order as f64 / cycles as f64),
        neurons,
        cluster_quality: cluster,
        cluster_quality_note: note,
    }
}

fn period_stats(periods: &[f64]) -> Option<PeriodStats> {
    let median = Spread::of(periods.to_vec())?.median;
    let n = periods.len();
    let cv = (n >= 2).then(|| {
        let mean = periods.iter().sum::<f64>() / n as f64;
        let var = periods.iter().map(|p| (p - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        var.sqrt() / mean
    });
    Some(PeriodStats {
        count: n,
        median_s: median,
        cv: cv.filter(|c| c.is_finite()),
    })
}

/// A compact human-readable rendering of the internal report.
pub fn render_internal(r: &InternalReport) -> String {
    use std::fmt::Write;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "internal report (no reference) of the {} sorting over samples {}..={} ({:.1} s)",
        r.sorter,
        r.first_sample,
        r.last_sample,
        (r.last_sample.saturating_sub(r.first_sample) + 1) as f64 / r.sample_rate_hz
    );
    let _ = writeln!(
        out,
        "cycles in LP -> PY -> PD order: {} of {}{}",
        r.cycles_in_order,
        r.cycles,
        r.in_order_fraction
            .map_or(String::new(), |f| format!(" ({:.1} %)", 100.0 * f))
    );
    let _ = writeln!(
        out,
        "{:<6} {:>7} {:>9} {:>10} {:>7}  burst duration ms (onset to the next other neuron): p50 [IQR]",
        "neuron", "events", "periods", "period s", "CV"
    );
    for (neuron, n) in in_pyloric_order(&r.neurons) {
        let (count, median, cv) =
            n.period
                .as_ref()
                .map_or(("0".to_string(), "-".to_string(), "-".to_string()), |p| {
                    (
                        p.count.to_string(),
                        format!("{:.3}", p.median_s),
                        p.cv.map_or("-".into(), |c| format!("{c:.3}")),
                    )
                });
        let _ = writeln!(
            out,
            "{neuron:<6} {:>7} {count:>9} {median:>10} {cv:>7}  {}",
            n.events,
            fmt_spread(n.burst_duration_ms.as_ref())
        );
    }
    match (&r.cluster_quality, &r.cluster_quality_note) {
        (Some(q), _) => {
            let _ = writeln!(
                out,
                "cluster quality: silhouette {:.3} of {} units over {} points ({} labelled with a neuron) in {}",
                q.silhouette, q.units, q.points_used, q.points, q.feature_space
            );
        }
        (None, Some(note)) => {
            let _ = writeln!(out, "cluster quality: - ({note})");
        }
        (None, None) => {
            let _ = writeln!(out, "cluster quality: -");
        }
    }
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use hybrot_recording::records::{
        BurstEventRecord, LabelRunRecord, TraceRecord, TruthBurstRecord,
    };

    fn truth(n: &str, on: u64) -> TruthBurstRecord {
        TruthBurstRecord {
            neuron: n.into(),
            onset_sample: on,
            offset_sample: on + 50,
        }
    }

    fn run(n: &str, first: u64, last: u64) -> LabelRunRecord {
        LabelRunRecord {
            neuron: n.into(),
            first_sample: first,
            last_sample: last,
        }
    }

    fn event(n: &str, onset: u64) -> BurstEventRecord {
        BurstEventRecord {
            seq: 0,
            neuron: n.into(),
            onset_sample: onset,
            decided_sample: onset + 1,
            t_acq_onset_ns: 0,
            t_acq_ns: 0,
            t_pub_ns: 0,
            trace: TraceRecord {
                origin_sample: onset + 1,
                t_acq_ns: 0,
                stamps: vec![],
            },
        }
    }

    #[test]
    fn a_perfect_sorter_scores_one_and_a_late_one_less() {
        // Truth: LP 100, PY 200, PD 300, LP 400; labels cover 100..=499.
        let truths = vec![
            truth("LP", 100),
            truth("PY", 200),
            truth("PD", 300),
            truth("LP", 400),
        ];
        let perfect = Recording {
            truth_bursts: truths.clone(),
            labels: vec![
                run("LP", 100, 199),
                run("PY", 200, 299),
                run("PD", 300, 399),
                run("LP", 400, 499),
            ],
            events: vec![
                event("LP", 100),
                event("PY", 200),
                event("PD", 300),
                event("LP", 400),
            ],
            ..Default::default()
        };
        let r = evaluate_against_truth(&perfect).unwrap();
        assert_eq!(r.before_fsm.mean, Some(1.0));
        assert_eq!(r.after_fsm.mean, Some(1.0));

        // The FSM decides PY 50 samples late: PY's period is 250..=299 against
        // 200..=299 (50/100), LP's grows to 100..=249 and 400..=499 against
        // 100..=199 and 400..=499 (200/250); PD is unchanged.
        let late = Recording {
            events: vec![
                event("LP", 100),
                event("PY", 250),
                event("PD", 300),
                event("LP", 400),
            ],
            ..perfect
        };
        let r = evaluate_against_truth(&late).unwrap();
        assert_eq!(r.after_fsm.py, Some(0.5));
        assert_eq!(r.after_fsm.lp, Some(0.8));
        assert_eq!(r.after_fsm.pd, Some(1.0));
        assert!((r.after_fsm.mean.unwrap() - (0.5 + 0.8 + 1.0) / 3.0).abs() < 1e-12);
        assert_eq!(r.before_fsm.mean, Some(1.0));
    }

    #[test]
    fn calibration_before_the_first_label_is_not_compared() {
        let rec = Recording {
            truth_bursts: vec![truth("PD", 0), truth("LP", 1000), truth("PY", 1100)],
            labels: vec![run("LP", 1000, 1099), run("PY", 1100, 1199)],
            events: vec![event("LP", 1000), event("PY", 1100)],
            ..Default::default()
        };
        let r = evaluate_against_truth(&rec).unwrap();
        assert_eq!((r.first_sample, r.last_sample), (1000, 1199));
        assert_eq!(r.after_fsm.mean, Some(1.0));
        assert_eq!(r.after_fsm.pd, None);
    }

    #[test]
    fn recordings_without_truth_or_labels_are_refused() {
        assert_eq!(
            evaluate_against_truth(&Recording::default()),
            Err(EvaluationError::NoTruth)
        );
        let rec = Recording {
            truth_bursts: vec![truth("LP", 1)],
            ..Default::default()
        };
        assert_eq!(evaluate_against_truth(&rec), Err(EvaluationError::NoLabels));
    }

    #[test]
    fn threshold_switches_make_a_reference_and_misses_and_spurious_are_counted() {
        use hybrot_algo::Label::{Lp, Noise, Pd, Py};
        let switches = [
            (Pd, 0),
            (Lp, 100),
            (Py, 200),
            (Noise, 250),
            (Pd, 300),
            (Lp, 400),
        ];
        let r = reference_from_switches("threshold", &SwitchLog::from(switches), 499);
        let got: Vec<(&str, u64, u64)> = r
            .bursts
            .iter()
            .map(|b| (b.neuron.as_str(), b.onset_sample, b.offset_sample))
            .collect();
        // Noise opens no burst but ends PY's.
        assert_eq!(
            got,
            [
                ("PD", 0, 99),
                ("LP", 100, 199),
                ("PY", 200, 249),
                ("PD", 300, 399),
                ("LP", 400, 499)
            ]
        );
        // A sorting that finds LP and PD but not PY, and one PD too many.
        let sorting = Sorting {
            name: "test".into(),
            switches: [(Pd, 0), (Lp, 100), (Pd, 300), (Lp, 400)].into(),
            events: vec![
                event("LP", 100),
                event("PD", 300),
                event("PD", 350),
                event("LP", 400),
            ],
            first_sample: 0,
            last_sample: 499,
            ..Default::default()
        };
        let report = evaluate(&sorting, &r, 1000.0).unwrap();
        assert_eq!(report.against, "threshold");
        assert_eq!(report.sorter, "test");
        assert_eq!(report.missed_bursts.get("PY"), Some(&1));
        assert_eq!(report.spurious_events.get("PD"), Some(&1));
        assert_eq!(report.detection_delay_samples["LP"].p50, 1.0);
        assert_eq!(report.after_fsm.py, Some(0.0));
        // LP held 100..=299 against 100..=199 (PY's period runs to PD's onset: the
        // reference's periods go onset to onset, as truth's do), and 400..=499.
        assert!((report.before_fsm.lp.unwrap() - 200.0 / 300.0).abs() < 1e-12);
        let empty = Reference::default();
        assert_eq!(
            evaluate(&sorting, &empty, 1000.0),
            Err(EvaluationError::EmptyReference)
        );
    }

    #[test]
    fn recorded_window_label_runs_switch_at_their_first_sample() {
        // Window labels leave gaps between runs; the period still runs switch to switch.
        let rec = Recording {
            truth_bursts: vec![truth("LP", 100), truth("PY", 200)],
            labels: vec![
                run("LP", 100, 150),
                run("LP", 160, 190),
                run("PY", 200, 290),
            ],
            ..Default::default()
        };
        let s = recorded_sorting(&rec).unwrap();
        assert_eq!(s.switches, vec![(Label::Lp, 100), (Label::Py, 200)]);
        let r = evaluate(&s, &truth_reference(&rec).unwrap(), 1000.0).unwrap();
        assert_eq!(r.before_fsm.mean, Some(1.0));
    }

    fn decided(n: &str, onset: u64, decided_sample: u64) -> BurstEventRecord {
        BurstEventRecord {
            decided_sample,
            ..event(n, onset)
        }
    }

    /// The best (pairs, total |error|) over every one-to-one matching, by search.
    fn brute_force(truth: &[u64], events: &[u64], before: u64, after: u64) -> (usize, u64) {
        fn go(
            t: usize,
            truth: &[u64],
            events: &[u64],
            used: &mut Vec<bool>,
            w: (u64, u64),
        ) -> (usize, std::cmp::Reverse<u64>) {
            if t == truth.len() {
                return (0, std::cmp::Reverse(0));
            }
            let mut best = go(t + 1, truth, events, used, w);
            for e in 0..events.len() {
                let fits = events[e] + w.0 >= truth[t] && events[e] <= truth[t] + w.1;
                if !used[e] && fits {
                    used[e] = true;
                    let (p, std::cmp::Reverse(c)) = go(t + 1, truth, events, used, w);
                    used[e] = false;
                    best = best.max((p + 1, std::cmp::Reverse(c + truth[t].abs_diff(events[e]))));
                }
            }
            best
        }
        let (p, std::cmp::Reverse(c)) = go(
            0,
            truth,
            events,
            &mut vec![false; events.len()],
            (before, after),
        );
        (p, c)
    }

    /// A seeded generator of `0..m`, for the matching's random cases.
    fn lcg(mut state: u64) -> impl FnMut(u64) -> u64 {
        move |m| {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (state >> 33) % m
        }
    }

    #[test]
    fn matching_is_one_to_one_inside_the_window_and_as_good_as_exhaustive_search() {
        let mut next = lcg(11);
        for case in 0..3000 {
            let truth: Vec<u64> = (0..next(6)).map(|_| next(60)).collect();
            let events: Vec<u64> = (0..next(7)).map(|_| next(60)).collect();
            let (before, after) = (next(12), next(20));
            let pairs = match_onsets(&truth, &events, before, after);
            let mut t_seen = vec![false; truth.len()];
            let mut e_seen = vec![false; events.len()];
            let mut cost = 0;
            for &(t, e) in &pairs {
                assert!(
                    !t_seen[t] && !e_seen[e],
                    "case {case}: not one-to-one {pairs:?}"
                );
                t_seen[t] = true;
                e_seen[e] = true;
                assert!(events[e] + before >= truth[t] && events[e] <= truth[t] + after);
                cost += truth[t].abs_diff(events[e]);
            }
            assert_eq!(
                (pairs.len(), cost),
                brute_force(&truth, &events, before, after),
                "case {case}: truth {truth:?} events {events:?} window -{before} +{after}"
            );
        }
    }

    /// [`match_onsets`] before it cut its table into blocks: one table for all
    /// bursts, traced back once.
    fn whole_table(truth: &[u64], events: &[u64], before: u64, after: u64) -> Vec<(usize, usize)> {
        let mut t_order: Vec<usize> = (0..truth.len()).collect();
        t_order.sort_by_key(|&i| (truth[i], i));
        let mut e_order: Vec<usize> = (0..events.len()).collect();
        e_order.sort_by_key(|&i| (events[i], i));
        let ev: Vec<u64> = e_order.iter().map(|&i| events[i]).collect();
        let mut rows = vec![Row {
            start: 0,
            end: 0,
            score: vec![(0, std::cmp::Reverse(0))],
            step: vec![Step::Up],
        }];
        for &ti in &t_order {
            let on = truth[ti];
            let lo = ev.partition_point(|&x| x < on.saturating_sub(before)) + 1;
            let hi = ev.partition_point(|&x| x <= on.saturating_add(after));
            let row = next_row(&rows[rows.len() - 1], on, lo, hi, &ev);
            rows.push(row);
        }
        let mut pairs = Vec::new();
        trace_back(&rows, &t_order, &e_order, &mut pairs);
        pairs
    }

    #[test]
    fn matching_block_by_block_picks_the_pairs_of_the_whole_table() {
        // Long spans with gaps (so the table is cut into blocks), repeated onsets
        // and equidistant candidates (ties): the same pairs, in the same order.
        let mut next = lcg(5);
        for case in 0..3000 {
            let span = 40 + next(400);
            let truth: Vec<u64> = (0..next(40)).map(|_| next(span) / 2 * 2).collect();
            let events: Vec<u64> = (0..next(45)).map(|_| next(span)).collect();
            let (before, after) = (next(12), next(20));
            let whole = whole_table(&truth, &events, before, after);
            let blocks = match_onsets(&truth, &events, before, after);
            assert_eq!(
                blocks, whole,
                "case {case}: truth {truth:?} events {events:?} window -{before} +{after}"
            );
        }
    }

    #[test]
    fn the_window_is_asymmetric_and_the_nearest_of_several_candidates_wins() {
        // Window [t - 5, t + 10]: 94 is too early, 111 too late for t = 100.
        assert!(match_onsets(&[100], &[94, 111], 5, 10).is_empty());
        assert_eq!(match_onsets(&[100], &[95], 5, 10), [(0, 0)]);
        assert_eq!(match_onsets(&[100], &[110], 5, 10), [(0, 0)]);
        // An early event and a closer late one: the closer one is the pair.
        assert_eq!(match_onsets(&[100], &[96, 102], 5, 10), [(0, 1)]);
        // Nearest-first would give 108 to 110 and leave 100 unmatched; the matching
        // keeps both.
        assert_eq!(
            match_onsets(&[100, 110], &[108, 118], 5, 10),
            [(0, 0), (1, 1)]
        );
        // Unsorted input, indices into it.
        assert_eq!(
            match_onsets(&[300, 100], &[301, 500, 99], 5, 10),
            [(1, 2), (0, 0)]
        );
    }

    #[test]
    fn events_surrounding_the_true_ones_count_as_spurious_and_bursts_without_one_as_missed() {
        // 10 kHz; true PD bursts every second (300 ms long) from 1 s on. Bursts 0..=6
        // have their detection 5 ms after onset, flanked by spurious events at -30 ms
        // and +60 ms (inside the window) and at -200 ms and +250 ms (outside it).
        // Bursts 7..=9 have only the flanks at -200 ms and +250 ms: a matcher that
        // takes anything within 300 ms (the old one did) reports them found, 200 ms
        // early.
        let ms = |v: u64| v * 10;
        let onsets: Vec<u64> = (0..10).map(|k| ms(1000 + 1000 * k)).collect();
        let mut events = Vec::new();
        for (k, &on) in onsets.iter().enumerate() {
            events.push(decided("PD", on - ms(200), on - ms(190)));
            if k < 7 {
                events.push(decided("PD", on - ms(30), on - ms(20)));
                events.push(decided("PD", on + ms(5), on + ms(15)));
                events.push(decided("PD", on + ms(60), on + ms(70)));
            }
            events.push(decided("PD", on + ms(250), on + ms(260)));
        }
        let bursts: Vec<TruthBurstRecord> = onsets
            .iter()
            .map(|&on| TruthBurstRecord {
                neuron: "PD".into(),
                onset_sample: on,
                offset_sample: on + ms(300),
            })
            .collect();
        let sorting = Sorting {
            name: "test".into(),
            switches: onsets.iter().map(|&on| (Label::Pd, on)).collect(),
            events,
            first_sample: 0,
            last_sample: ms(12_000),
            ..Default::default()
        };
        let reference = Reference {
            name: "truth".into(),
            bursts,
            ..Default::default()
        };
        let r = evaluate(&sorting, &reference, 10_000.0).unwrap();
        let pd = &r.neurons["PD"];
        assert_eq!(
            (pd.true_bursts, pd.events, pd.matched),
            (10, 7 * 5 + 3 * 2, 7)
        );
        assert_eq!(pd.missed_bursts, 3);
        assert_eq!(pd.spurious_events, 7 * 4 + 3 * 2);
        assert_eq!(r.missed_bursts["PD"], 3);
        assert_eq!(r.spurious_events["PD"], 34);
        // Every pair is the +5 ms detection, decided 10 ms later.
        let err = pd.onset_error_ms.as_ref().unwrap();
        assert_eq!(
            (err.count, err.p25, err.median, err.p75),
            (7, 5.0, 5.0, 5.0)
        );
        assert_eq!(pd.decision_delay_ms.as_ref().unwrap().median, 15.0);
        assert_eq!(r.detection_delay_samples["PD"].p50, 150.0);
        // LP and PY: nothing true, nothing found, but reported.
        assert_eq!(r.neurons["LP"].true_bursts + r.neurons["LP"].events, 0);
        assert_eq!(r.missed_bursts["PY"], 0);
        let text = render_evaluation(&r);
        assert!(
            text.contains("[burst onset - 50 ms, burst onset + 100 ms] (500 / 1000 samples)"),
            "{text}"
        );
        let row: Vec<&str> = text
            .lines()
            .find(|l| l.starts_with("PD "))
            .unwrap()
            .split_whitespace()
            .collect();
        assert_eq!(row[..6], ["PD", "10", "41", "7", "3", "34"], "{text}");
        let rows: Vec<&str> = text
            .lines()
            .filter(|l| ["LP ", "PY ", "PD "].iter().any(|n| l.starts_with(n)))
            .map(|l| &l[..2])
            .collect();
        assert_eq!(rows, ["LP", "PY", "PD"], "{text}");

        // A window wide enough for the -200 ms flank finds bursts 7..=9 (200 ms early)
        // and, for 0..=6, still prefers the +5 ms detection.
        let wide = MatchWindow {
            before_ms: 250.0,
            after_ms: 100.0,
        };
        let r = evaluate_with(&sorting, &reference, 10_000.0, wide).unwrap();
        let pd = &r.neurons["PD"];
        assert_eq!(
            (pd.matched, pd.missed_bursts, pd.spurious_events),
            (10, 0, 31)
        );
        let err = pd.onset_error_ms.as_ref().unwrap();
        assert_eq!((err.p25, err.median, err.p75), (-200.0, 5.0, 5.0));
        assert_eq!(r.matching.before_samples, 2500);
        let bad = MatchWindow {
            before_ms: -1.0,
            after_ms: 100.0,
        };
        assert_eq!(
            evaluate_with(&sorting, &reference, 10_000.0, bad),
            Err(EvaluationError::BadWindow(-1.0, 100.0))
        );
    }

    #[test]
    fn bursts_and_events_outside_the_compared_span_are_not_counted() {
        let sorting = Sorting {
            name: "test".into(),
            switches: [(Label::Lp, 1000)].into(),
            events: vec![event("LP", 500), event("LP", 1000), event("LP", 3000)],
            first_sample: 1000,
            last_sample: 2000,
            ..Default::default()
        };
        let reference = Reference {
            name: "truth".into(),
            bursts: vec![truth("LP", 500), truth("LP", 1000), truth("LP", 1900)],
            ..Default::default()
        };
        let r = evaluate(&sorting, &reference, 1000.0).unwrap();
        let lp = &r.neurons["LP"];
        assert_eq!(
            (
                lp.true_bursts,
                lp.events,
                lp.matched,
                lp.missed_bursts,
                lp.spurious_events
            ),
            (2, 1, 1, 1, 0)
        );
    }

    #[test]
    fn the_internal_report_reads_order_periods_and_durations_from_the_events() {
        // 10 kHz. Cycles of 1 s: LP at 0, PY at +300 ms, PD at +600 ms; the fourth
        // cycle has PD before PY, and the periods of LP alternate 0.9 s and 1.1 s.
        let mut events = Vec::new();
        let mut lp_on = 10_000u64;
        for k in 0..6u64 {
            let (py, pd) = if k == 3 { (6000, 3000) } else { (3000, 6000) };
            events.push(event("LP", lp_on));
            events.push(event("PY", lp_on + py));
            events.push(event("PD", lp_on + pd));
            lp_on += if k % 2 == 0 { 9000 } else { 11_000 };
        }
        events.push(event("LP", lp_on));
        let sorting = Sorting {
            name: "test".into(),
            switches: SwitchLog::new(),
            events,
            first_sample: 0,
            last_sample: lp_on + 10_000,
            ..Default::default()
        };
        let r = internal_report(&sorting, 10_000.0, None, Some("no features".into()));
        assert_eq!((r.cycles, r.cycles_in_order), (6, 5));
        assert!((r.in_order_fraction.unwrap() - 5.0 / 6.0).abs() < 1e-12);
        let lp = &r.neurons["LP"];
        assert_eq!(lp.events, 7);
        let p = lp.period.as_ref().unwrap();
        // Periods 0.9, 1.1, 0.9, 1.1, 0.9, 1.1: median (nearest rank) 0.9, CV =
        // sd / mean with sd = sqrt(6 * 0.01 / 5).
        assert_eq!(p.count, 6);
        assert!((p.median_s - 0.9).abs() < 1e-12);
        assert!((p.cv.unwrap() - (0.06f64 / 5.0).sqrt()).abs() < 1e-12);
        // LP's bursts run 300 ms to PY (PD in the swapped cycle); the last LP has
        // no next event of another neuron.
        let d = lp.burst_duration_ms.as_ref().unwrap();
        assert_eq!((d.count, d.median, d.p25, d.p75), (6, 300.0, 300.0, 300.0));
        // PD runs to the next LP: 300 ms after a 0.9 s period, 500 ms after 1.1 s,
        // and 300 ms (to PY) in the swapped cycle.
        let pd = r.neurons["PD"].burst_duration_ms.as_ref().unwrap();
        assert_eq!((pd.count, pd.median), (6, 300.0));
        assert_eq!(pd.p75, 500.0);
        let text = render_internal(&r);
        assert!(
            text.contains("cycles in LP -> PY -> PD order: 5 of 6 (83.3 %)"),
            "{text}"
        );
        assert!(text.contains("cluster quality: - (no features)"), "{text}");
    }

    fn span(name: &str, start: u64, end: u64) -> ExcludedSpan {
        ExcludedSpan::new(name, start, end)
    }

    #[test]
    fn the_scored_span_starts_after_every_excluded_span() {
        let rate = 10_000.0;
        // No spans: the classifier's own span.
        let s = scored_span(50_000, 299_644, &[], rate).unwrap();
        assert_eq!((s.first_sample, s.last_sample), (50_000, 299_644));
        assert!(s.excluded.is_empty());
        assert!(
            s.reason.contains("no calibration or training span"),
            "{}",
            s.reason
        );
        // The README's job: normaliser 0–5 s, threshold 5–10 s, given out of order.
        let spans = [
            span(THRESHOLD_SPAN, 50_000, 100_000),
            span(NORMALISER_SPAN, 0, 50_000),
        ];
        let s = scored_span(50_000, 299_644, &spans, rate).unwrap();
        assert_eq!((s.first_sample, s.last_sample), (100_000, 299_644));
        assert_eq!(s.excluded[0].name, NORMALISER_SPAN);
        assert_eq!(
            s.render(rate),
            "scored samples 100000..=299644 (10.0–30.0 s): after the normaliser's \
calibration (0.0–5.0 s) and the threshold calibration (5.0–10.0 s)\n"
        );
        // Overlapping spans: the latest end wins, whatever the order.
        let s = scored_span(
            0,
            1000,
            &[span("a", 0, 300), span("b", 100, 200), span("c", 250, 400)],
            rate,
        )
        .unwrap();
        assert_eq!(s.first_sample, 400);
        assert!(s.reason.starts_with("after a ("), "{}", s.reason);
        assert!(s.reason.contains(", b (") && s.reason.contains(" and c ("));
        // A span ending before the classifier's first sample changes nothing but is
        // listed; empty and inverted spans are dropped.
        let s = scored_span(
            500,
            1000,
            &[
                span("early", 0, 100),
                span("empty", 600, 600),
                span("inv", 900, 700),
            ],
            rate,
        )
        .unwrap();
        assert_eq!(s.first_sample, 500);
        assert_eq!(s.excluded, [span("early", 0, 100)]);
        // A gap between spans is not scored: the start is the last end.
        let s = scored_span(0, 1000, &[span("a", 0, 100), span("b", 300, 400)], rate).unwrap();
        assert_eq!(s.first_sample, 400);
        // A span to the very last sample, or past it: nothing to score.
        assert!(matches!(
            scored_span(0, 1000, &[span("train", 0, 1001)], rate),
            Err(EvaluationError::NothingScored {
                first: 0,
                last: 1000,
                ..
            })
        ));
        assert_eq!(
            scored_span(0, 1000, &[span("train", 0, 1000)], rate)
                .unwrap()
                .first_sample,
            1000
        );
    }

    #[test]
    fn calibration_spans_follow_the_configuration() {
        let lengths = CalibrationLengths {
            normaliser_samples: 50_000,
            threshold_samples: Some(50_000),
        };
        assert_eq!(
            calibration_spans(0, 50_000, lengths),
            [
                span(NORMALISER_SPAN, 0, 50_000),
                span(THRESHOLD_SPAN, 50_000, 100_000)
            ]
        );
        // The threshold span starts where the classifier started (a replay of a
        // later segment, a classifier that joined late), not at a fixed sample.
        assert_eq!(
            calibration_spans(1_000, 60_000, lengths)[1],
            span(THRESHOLD_SPAN, 60_000, 110_000)
        );
        // Thresholds set by hand: the normaliser's span only; none at all with 0.
        let hand = CalibrationLengths {
            threshold_samples: None,
            ..lengths
        };
        assert_eq!(calibration_spans(0, 50_000, hand).len(), 1);
        assert!(calibration_spans(0, 0, CalibrationLengths::default()).is_empty());
    }

    #[test]
    fn bursts_inside_a_calibration_span_are_neither_missed_nor_scored() {
        // 1 kHz. The sorter labels noise over 0..=999 (its calibration) and then
        // finds every burst; truth has a burst every 100 samples from 0.
        let truths: Vec<TruthBurstRecord> = (0..30)
            .map(|k| truth(["LP", "PY", "PD"][k % 3], 100 * k as u64))
            .collect();
        let mut switches = vec![(Label::Noise, 0)];
        let mut events = Vec::new();
        for t in truths.iter().filter(|t| t.onset_sample >= 1000) {
            switches.push((label_of(&t.neuron), t.onset_sample));
            events.push(event(&t.neuron, t.onset_sample));
        }
        let mut sorting = Sorting {
            name: "test".into(),
            switches: switches.into(),
            events,
            first_sample: 0,
            last_sample: 2999,
            ..Default::default()
        };
        let reference = Reference {
            name: "truth".into(),
            bursts: truths,
            ..Default::default()
        };
        // Without the span, the ten calibration bursts are missed.
        let r = evaluate(&sorting, &reference, 1000.0).unwrap();
        let missed: usize = r.missed_bursts.values().sum();
        assert_eq!(missed, 10);
        sorting.excluded = vec![span(THRESHOLD_SPAN, 0, 1000)];
        let r = evaluate(&sorting, &reference, 1000.0).unwrap();
        assert_eq!(r.missed_bursts.values().sum::<usize>(), 0);
        assert_eq!(r.neurons["LP"].matched, 6);
        assert_eq!((r.first_sample, r.last_sample), (1000, 2999));
        assert_eq!(r.scored_span.first_sample, 1000);
        assert_eq!(r.after_fsm.mean, Some(1.0));
        // A reference's own calibration is left out the same way.
        sorting.excluded.clear();
        let mut threshold = reference.clone();
        threshold.excluded = vec![span("the reference's threshold calibration", 0, 1000)];
        let r = evaluate(&sorting, &threshold, 1000.0).unwrap();
        assert_eq!(r.scored_span.first_sample, 1000);
        let json = serde_json::to_value(&r).unwrap();
        assert_eq!(json["scored_span"]["first_sample"], 1000);
        assert_eq!(
            json["scored_span"]["excluded"][0]["name"],
            "the reference's threshold calibration"
        );
        assert_eq!(json["scored_span"]["excluded"][0]["end_sample"], 1000);
    }
}
