//! `hybrot invariants`: how linear each pyloric interval is in the period over a
//! recording (R² of a least-squares line, [`interval_r2`]), for the two dynamical
//! invariants (LP-on→PD-on, PY-on→PD-on) and the weak intervals (LP-off→PD-on, LP
//! burst, PD burst), with the cycle count and the period's mean ± sd.
//!
//! Cycles are built from burst onsets with the control stage's own rule
//! ([`CycleTracker`](hybrot_algo::intervals::CycleTracker): LP, then the latest PY, then the latest PD, closed by the next
//! LP), from one of two sources:
//! - `truth`: `/truth/bursts`, onsets and offsets both known;
//! - `events`: the FSM's onsets (`/fsm/events`), with each burst's offset
//!   *estimated* from the classifier's label runs (`/classify/labels`) as the last
//!   sample labelled that neuron before the next onset of another neuron. Every
//!   interval that uses an offset is marked as estimated in the report; a cycle
//!   with a burst that has no such label is left out and counted.

use std::collections::HashMap;

use hybrot_algo::invariants::{
    cycles_in_order, cycles_of_bursts, interval_r2, BurstSpan, CycleBursts,
};
use hybrot_algo::Label;
use serde::{Deserialize, Serialize};

use hybrot_recording::Recording;

/// Where the bursts come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IntervalSource {
    /// `/truth/bursts`.
    Truth,
    /// `/fsm/events` onsets, offsets estimated from `/classify/labels`.
    Events,
}

impl IntervalSource {
    pub fn name(self) -> &'static str {
        match self {
            IntervalSource::Truth => "truth",
            IntervalSource::Events => "events",
        }
    }

    /// "truth" or "events".
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "truth" => Some(IntervalSource::Truth),
            "events" => Some(IntervalSource::Events),
            _ => None,
        }
    }

    /// Truth when the recording has any, else events.
    pub fn default_for(rec: &Recording) -> Self {
        if rec.truth_bursts.is_empty() {
            IntervalSource::Events
        } else {
            IntervalSource::Truth
        }
    }
}

/// One interval's fit against the period.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IntervalFit {
    /// `lp_on_pd_on`, `py_on_pd_on`, `lp_off_pd_on`, `lp_burst`, `pd_burst`.
    pub key: String,
    /// Human name, e.g. "LP-on → PD-on".
    pub name: String,
    /// One of the two dynamical invariants (expected R² near 1).
    pub invariant: bool,
    /// Uses a burst offset that was estimated rather than measured.
    pub estimated: bool,
    /// `None` with fewer than 2 cycles or a constant period.
    pub r2: Option<f64>,
    /// Mean interval over the cycles, s.
    pub mean_s: Option<f64>,
}

/// Period statistics over the cycles used.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PeriodSummary {
    pub mean_s: f64,
    /// Sample standard deviation (n − 1); 0 for one cycle.
    pub sd_s: f64,
    pub min_s: f64,
    pub max_s: f64,
}

/// What `hybrot invariants` reports.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InvariantsReport {
    /// "truth" or "events".
    pub source: String,
    pub sample_rate_hz: f64,
    /// Cycles used.
    pub cycles: usize,
    /// Complete cycles left out because a burst offset could not be estimated.
    pub cycles_without_offsets: usize,
    /// LP-to-LP spans whose bursts in between are exactly PY then PD.
    #[serde(default)]
    pub cycles_in_order: usize,
    /// Every LP-to-LP span (the order fraction's denominator).
    #[serde(default)]
    pub spans_for_order: usize,
    pub period: Option<PeriodSummary>,
    pub intervals: Vec<IntervalFit>,
    /// How the offsets were obtained.
    pub offsets: String,
}

impl InvariantsReport {
    /// The fit with this key.
    pub fn interval(&self, key: &str) -> Option<&IntervalFit> {
        self.intervals.iter().find(|f| f.key == key)
    }
}

/// Why a recording cannot be analysed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum InvariantsError {
    #[error("the recording has no /run/info, so its sample rate is unknown")]
    NoRunInfo,
    #[error("the recording has no /truth/bursts (only synthetic cards publish ground truth); try --source events")]
    NoTruth,
    #[error("the recording has no /fsm/events")]
    NoEvents,
    #[error(
        "the recording has no /classify/labels, so burst offsets cannot be estimated from events"
    )]
    NoLabels,
}

fn truth_bursts(rec: &Recording) -> Vec<BurstSpan> {
    rec.truth_bursts
        .iter()
        .filter_map(|b| {
            Some(BurstSpan {
                label: Label::neuron_from_name(&b.neuron)?,
                onset: b.onset_sample,
                offset: Some(b.offset_sample),
            })
        })
        .collect()
}

/// The FSM's onsets, each with the last sample labelled its neuron before the next
/// other-neuron onset.
fn event_bursts(rec: &Recording) -> Vec<BurstSpan> {
    let mut onsets: Vec<(Label, u64)> = rec
        .events
        .iter()
        .filter_map(|e| Some((Label::neuron_from_name(&e.neuron)?, e.onset_sample)))
        .collect();
    onsets.sort_by_key(|&(_, s)| s);
    // Per neuron, label runs sorted by first sample (runs of one neuron never overlap).
    let mut runs: HashMap<Label, Vec<(u64, u64)>> = HashMap::new();
    for r in &rec.labels {
        if let Some(l) = Label::neuron_from_name(&r.neuron) {
            runs.entry(l)
                .or_default()
                .push((r.first_sample, r.last_sample));
        }
    }
    for v in runs.values_mut() {
        v.sort_unstable();
    }
    onsets
        .iter()
        .enumerate()
        .map(|(i, &(label, onset))| {
            let end = onsets[i + 1..]
                .iter()
                .find(|(l, _)| *l != label)
                .map_or(u64::MAX, |&(_, s)| s);
            let offset = runs.get(&label).and_then(|v| {
                // The last run that starts before `end` ends latest; it counts if it
                // reaches the onset.
                let k = v.partition_point(|&(first, _)| first < end);
                let (_, last) = *v.get(k.checked_sub(1)?)?;
                (last >= onset).then(|| last.min(end.saturating_sub(1)))
            });
            BurstSpan {
                label,
                onset,
                offset,
            }
        })
        .collect()
}

fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

fn period_summary(period: &[f64]) -> Option<PeriodSummary> {
    let m = mean(period)?;
    let n = period.len();
    let var = if n > 1 {
        period.iter().map(|p| (p - m) * (p - m)).sum::<f64>() / (n - 1) as f64
    } else {
        0.0
    };
    Some(PeriodSummary {
        mean_s: m,
        sd_s: var.sqrt(),
        min_s: period.iter().copied().fold(f64::INFINITY, f64::min),
        max_s: period.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    })
}

/// What [`source_cycles`] finds.
struct SourceCycles {
    cycles: Vec<CycleBursts>,
    /// Complete cycles left out for lack of an offset.
    dropped: usize,
    rate: f64,
    offsets: &'static str,
    /// LP-to-LP spans in LP → PY → PD order, and all spans ([`cycles_in_order`]).
    order: (usize, usize),
}

/// The cycles (seconds) a report over `source` uses, with the count left out for
/// lack of an offset, the sample rate and how the offsets were obtained.
fn source_cycles(rec: &Recording, source: IntervalSource) -> Result<SourceCycles, InvariantsError> {
    let rate = rec
        .run_info
        .as_ref()
        .map(|r| r.sample_rate_hz)
        .filter(|r| r.is_finite() && *r > 0.0)
        .ok_or(InvariantsError::NoRunInfo)?;
    let (bursts, offsets) = match source {
        IntervalSource::Truth => {
            if rec.truth_bursts.is_empty() {
                return Err(InvariantsError::NoTruth);
            }
            (truth_bursts(rec), "measured (/truth/bursts)")
        }
        IntervalSource::Events => {
            if rec.events.is_empty() {
                return Err(InvariantsError::NoEvents);
            }
            if rec.labels.is_empty() {
                return Err(InvariantsError::NoLabels);
            }
            (
                event_bursts(rec),
                "estimated: the last sample labelled that neuron (/classify/labels) before the \
                 next other-neuron onset (/fsm/events); a classifier that holds its state until \
                 the next neuron (the threshold method) makes it that onset minus one sample",
            )
        }
    };
    let onsets: Vec<(Label, u64)> = bursts.iter().map(|b| (b.label, b.onset)).collect();
    let order = cycles_in_order(&onsets);
    let (cycles, dropped) = cycles_of_bursts(bursts, rate);
    Ok(SourceCycles {
        cycles,
        dropped,
        rate,
        offsets,
        order,
    })
}

/// The intervals a report shows, in its order: key, human name, invariant, value.
type IntervalRow = (&'static str, &'static str, bool, fn(&CycleBursts) -> f64);

const INTERVAL_ROWS: [IntervalRow; 5] = [
    ("lp_on_pd_on", "LP-on → PD-on", true, |c| {
        c.pd_on - c.lp_on
    }),
    ("py_on_pd_on", "PY-on → PD-on", true, |c| {
        c.pd_on - c.py_on
    }),
    ("lp_off_pd_on", "LP-off → PD-on", false, |c| {
        c.pd_on - c.lp_off
    }),
    ("lp_burst", "LP burst", false, |c| c.lp_off - c.lp_on),
    ("pd_burst", "PD burst", false, |c| c.pd_off - c.pd_on),
];

/// One interval against the period, cycle by cycle (the points behind an
/// [`IntervalFit`]'s R²).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IntervalPoints {
    /// As [`IntervalFit::key`].
    pub key: String,
    pub name: String,
    pub invariant: bool,
    pub estimated: bool,
    /// (period, interval) of each cycle, s; cycles [`interval_r2`] leaves out
    /// (a non-finite time or a non-positive period) are left out here too.
    pub points: Vec<(f64, f64)>,
}

/// The per-cycle points of each interval of [`invariants_report`] over the same
/// cycles, in the same order as its `intervals`.
pub fn interval_points(
    rec: &Recording,
    source: IntervalSource,
) -> Result<Vec<IntervalPoints>, InvariantsError> {
    let cycles = source_cycles(rec, source)?.cycles;
    let estimated = source == IntervalSource::Events;
    let usable: Vec<&CycleBursts> = cycles
        .iter()
        .filter(|c| {
            let all = [
                c.lp_on,
                c.lp_off,
                c.py_on,
                c.py_off,
                c.pd_on,
                c.pd_off,
                c.next_lp_on,
            ];
            all.iter().all(|v| v.is_finite()) && c.next_lp_on - c.lp_on > 0.0
        })
        .collect();
    Ok(INTERVAL_ROWS
        .iter()
        .map(|&(key, name, invariant, f)| IntervalPoints {
            key: key.to_string(),
            name: name.to_string(),
            invariant,
            estimated: estimated && !invariant,
            points: usable
                .iter()
                .map(|c| (c.next_lp_on - c.lp_on, f(c)))
                .collect(),
        })
        .collect())
}

/// The report over a recording from `source`.
pub fn invariants_report(
    rec: &Recording,
    source: IntervalSource,
) -> Result<InvariantsReport, InvariantsError> {
    let SourceCycles {
        cycles,
        dropped: cycles_without_offsets,
        rate,
        offsets,
        order,
    } = source_cycles(rec, source)?;
    let r2 = interval_r2(&cycles);
    let estimated = source == IntervalSource::Events;
    let period: Vec<f64> = cycles.iter().map(|c| c.next_lp_on - c.lp_on).collect();
    let r2_of = |key: &str| match key {
        "lp_on_pd_on" => r2.lp_on_pd_on,
        "py_on_pd_on" => r2.py_on_pd_on,
        "lp_off_pd_on" => r2.lp_off_pd_on,
        "lp_burst" => r2.lp_burst,
        _ => r2.pd_burst,
    };
    let intervals = INTERVAL_ROWS
        .iter()
        .map(|&(key, name, invariant, f)| {
            let values: Vec<f64> = cycles.iter().map(f).collect();
            IntervalFit {
                key: key.to_string(),
                name: name.to_string(),
                invariant,
                estimated: estimated && !invariant,
                r2: r2_of(key),
                mean_s: mean(&values),
            }
        })
        .collect();
    Ok(InvariantsReport {
        source: source.name().to_string(),
        sample_rate_hz: rate,
        cycles: cycles.len(),
        cycles_without_offsets,
        cycles_in_order: order.0,
        spans_for_order: order.1,
        period: period_summary(&period),
        intervals,
        offsets: offsets.to_string(),
    })
}

/// The report as text.
pub fn render_invariants(r: &InvariantsReport) -> String {
    let mut out = format!("interval R² against the period, source {}\n", r.source);
    out += &format!("burst offsets: {}\n", r.offsets);
    out += &format!("cycles: {}", r.cycles);
    if r.cycles_without_offsets > 0 {
        out += &format!(
            " ({} more left out: a burst offset could not be estimated)",
            r.cycles_without_offsets
        );
    }
    out += "\n";
    if r.spans_for_order > 0 {
        out += &format!(
            "order LP → PY → PD: {} of {} LP-to-LP spans ({:.1} %)\n",
            r.cycles_in_order,
            r.spans_for_order,
            100.0 * r.cycles_in_order as f64 / r.spans_for_order as f64
        );
    }
    if let Some(p) = &r.period {
        out += &format!(
            "period: {:.4} ± {:.4} s (min {:.4}, max {:.4})\n",
            p.mean_s, p.sd_s, p.min_s, p.max_s
        );
    }
    out += &format!("{:<16} {:>7} {:>10}\n", "interval", "R²", "mean (s)");
    for f in &r.intervals {
        let r2 = f.r2.map_or("-".to_string(), |v| format!("{v:.3}"));
        let m = f.mean_s.map_or("-".to_string(), |v| format!("{v:.4}"));
        let kind = match (f.invariant, f.estimated) {
            (true, _) => "invariant",
            (false, true) => "weak, offset estimated",
            (false, false) => "weak",
        };
        out += &format!("{:<16} {:>7} {:>10}  {kind}\n", f.name, r2, m);
    }
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use hybrot_recording::records::{
        BurstEventRecord, LabelRunRecord, RunInfoRecord, TraceRecord, TruthBurstRecord,
    };

    const RATE: f64 = 1000.0;

    fn run_info() -> Option<RunInfoRecord> {
        Some(RunInfoRecord {
            hybrot_version: "t".into(),
            config_file: "t.toml".into(),
            config_toml: String::new(),
            sample_rate_hz: RATE,
            channels: vec![],
            card: "synthetic".into(),
            card_timing: "software".to_string(),
            started_ns: 0,
            classifier: "threshold".into(),
            model_file: String::new(),
            ..RunInfoRecord::default()
        })
    }

    fn event(neuron: &str, onset: u64) -> BurstEventRecord {
        BurstEventRecord {
            seq: 0,
            neuron: neuron.into(),
            onset_sample: onset,
            decided_sample: onset,
            t_acq_onset_ns: 0,
            t_acq_ns: 0,
            t_pub_ns: 0,
            trace: TraceRecord {
                origin_sample: onset,
                t_acq_ns: 0,
                stamps: vec![],
            },
        }
    }

    /// Bursts of `periods` (samples): LP-PD = 0.5 T + 50, PY-PD = 0.25 T + 20
    /// (exactly linear), LP burst 100 + a wobble, PD burst 150 + another wobble.
    fn model(periods: &[u64]) -> Vec<TruthBurstRecord> {
        let mut out = Vec::new();
        let mut t = 0;
        for (i, &p) in periods.iter().enumerate() {
            let pd = t + p / 2 + 50;
            let py = pd - (p / 4 + 20);
            // Uncorrelated with PERIODS (zero covariance), so the burst R² is 0.
            let wobble = [40, 20, 20, 10, 20, 10][i % 6];
            let b = |n: &str, on: u64, off: u64| TruthBurstRecord {
                neuron: n.into(),
                onset_sample: on,
                offset_sample: off,
            };
            out.push(b("LP", t, t + 100 + wobble));
            out.push(b("PY", py, py + 40));
            out.push(b("PD", pd, pd + 150 + (40 - wobble)));
            t += p;
        }
        out.push(TruthBurstRecord {
            neuron: "LP".into(),
            onset_sample: t,
            offset_sample: t + 100,
        });
        out
    }

    const PERIODS: [u64; 6] = [1000, 1100, 900, 1200, 1000, 800];

    #[test]
    fn truth_invariants_are_exactly_linear_and_bursts_are_not() {
        let mut truth = model(&PERIODS);
        // File order is not onset order (bursts are published at their end).
        truth.reverse();
        let rec = Recording {
            run_info: run_info(),
            truth_bursts: truth,
            ..Recording::default()
        };
        assert_eq!(IntervalSource::default_for(&rec), IntervalSource::Truth);
        let r = invariants_report(&rec, IntervalSource::Truth).unwrap();
        assert_eq!(r.cycles, PERIODS.len());
        assert_eq!(r.cycles_without_offsets, 0);
        assert_eq!((r.cycles_in_order, r.spans_for_order), (6, 6));
        assert!(render_invariants(&r).contains("order LP → PY → PD: 6 of 6"));
        let p = r.period.as_ref().unwrap();
        assert!((p.mean_s - 1.0).abs() < 1e-12, "{p:?}");
        assert!((p.min_s - 0.8).abs() < 1e-12 && (p.max_s - 1.2).abs() < 1e-12);
        // Sample sd of [1.0, 1.1, 0.9, 1.2, 1.0, 0.8].
        let sd = (0.1_f64 / 5.0).sqrt();
        assert!((p.sd_s - sd).abs() < 1e-9, "{} vs {sd}", p.sd_s);
        for key in ["lp_on_pd_on", "py_on_pd_on"] {
            let f = r.interval(key).unwrap();
            assert!(f.invariant && !f.estimated);
            assert!((f.r2.unwrap() - 1.0).abs() < 1e-6, "{key}: {f:?}");
        }
        let lp = r.interval("lp_on_pd_on").unwrap();
        assert!((lp.mean_s.unwrap() - 0.55).abs() < 1e-9);
        for key in ["lp_off_pd_on", "lp_burst", "pd_burst"] {
            let f = r.interval(key).unwrap();
            assert!(!f.invariant && !f.estimated, "{key}");
            assert!(f.r2.is_some());
        }
        assert!(r.interval("lp_burst").unwrap().r2.unwrap() < 1e-9);
        assert!(r.interval("pd_burst").unwrap().r2.unwrap() < 1e-9);
        let text = render_invariants(&r);
        assert!(
            text.contains("source truth") && text.contains("cycles: 6"),
            "{text}"
        );
        assert!(text.contains("LP-on → PD-on") && text.contains("invariant"));
    }

    #[test]
    fn a_cycle_out_of_order_is_reported() {
        let mut truth = model(&PERIODS);
        // Swap PY and PD of the third cycle: LP, PD, PY.
        let (py, pd) = (truth[7].onset_sample, truth[8].onset_sample);
        truth[7].onset_sample = pd + 10;
        truth[7].offset_sample = pd + 50;
        assert!(truth[7].onset_sample > pd && py < pd);
        let rec = Recording {
            run_info: run_info(),
            truth_bursts: truth,
            ..Recording::default()
        };
        let r = invariants_report(&rec, IntervalSource::Truth).unwrap();
        assert_eq!((r.cycles_in_order, r.spans_for_order), (5, 6));
    }

    #[test]
    fn events_estimate_offsets_from_label_runs() {
        let truth = model(&PERIODS);
        let mut events = Vec::new();
        let mut labels = Vec::new();
        for (i, b) in truth.iter().enumerate() {
            events.push(event(&b.neuron, b.onset_sample));
            // The neuron's label covers its burst, then noise until the next onset,
            // with a stray run of the same neuron after that onset (ignored).
            labels.push(LabelRunRecord {
                neuron: b.neuron.clone(),
                first_sample: b.onset_sample,
                last_sample: b.offset_sample,
            });
            if let Some(next) = truth.get(i + 1) {
                labels.push(LabelRunRecord {
                    neuron: "noise".into(),
                    first_sample: b.offset_sample + 1,
                    last_sample: next.onset_sample - 1,
                });
            }
        }
        let rec = Recording {
            run_info: run_info(),
            events,
            labels,
            ..Recording::default()
        };
        assert_eq!(IntervalSource::default_for(&rec), IntervalSource::Events);
        let r = invariants_report(&rec, IntervalSource::Events).unwrap();
        assert_eq!(r.source, "events");
        assert_eq!(r.cycles, PERIODS.len());
        assert!(r.offsets.starts_with("estimated"));
        // Every model burst ends before the next onset, so the estimates equal the
        // true offsets and the report equals the truth one.
        let truth_rec = Recording {
            run_info: run_info(),
            truth_bursts: truth,
            ..Recording::default()
        };
        let t = invariants_report(&truth_rec, IntervalSource::Truth).unwrap();
        for (a, b) in r.intervals.iter().zip(&t.intervals) {
            assert_eq!(a.key, b.key);
            assert_eq!(a.estimated, !a.invariant, "{}", a.key);
            assert!((a.r2.unwrap() - b.r2.unwrap()).abs() < 1e-9, "{}", a.key);
        }
        assert!(render_invariants(&r).contains("offset estimated"));
    }

    #[test]
    fn a_held_label_is_cut_at_the_next_onset_and_a_missing_one_drops_the_cycle() {
        let on = [("LP", 0), ("PY", 300), ("PD", 600), ("LP", 1000)];
        let rec = |labels: Vec<LabelRunRecord>| Recording {
            run_info: run_info(),
            events: on.iter().map(|&(n, s)| event(n, s)).collect(),
            labels,
            ..Recording::default()
        };
        let run = |n: &str, first, last| LabelRunRecord {
            neuron: n.into(),
            first_sample: first,
            last_sample: last,
        };
        // The LP label is held until well past PY's onset (as a stateful classifier
        // might): the estimate stops one sample before the PY onset.
        let held = rec(vec![
            run("LP", 0, 450),
            run("PY", 451, 599),
            run("PD", 600, 999),
            run("LP", 1000, 1100),
        ]);
        let bursts = event_bursts(&held);
        assert_eq!(bursts[0].offset, Some(299));
        assert_eq!(bursts[1].offset, Some(599));
        assert_eq!(bursts[2].offset, Some(999));
        let r = invariants_report(&held, IntervalSource::Events).unwrap();
        assert_eq!((r.cycles, r.cycles_without_offsets), (1, 0));
        // One cycle: no fit, but the means are there.
        assert_eq!(r.interval("lp_on_pd_on").unwrap().r2, None);
        let lp_burst = r.interval("lp_burst").unwrap().mean_s.unwrap();
        assert!((lp_burst - 0.299).abs() < 1e-12);
        // No PY label at all: that cycle cannot be used.
        let missing = rec(vec![run("LP", 0, 200), run("PD", 600, 999)]);
        let r = invariants_report(&missing, IntervalSource::Events).unwrap();
        assert_eq!((r.cycles, r.cycles_without_offsets), (0, 1));
        assert!(r.period.is_none());
        assert!(render_invariants(&r).contains("1 more left out"));
    }

    #[test]
    fn missing_inputs_are_refused() {
        let empty = Recording::default();
        assert_eq!(
            invariants_report(&empty, IntervalSource::Truth),
            Err(InvariantsError::NoRunInfo)
        );
        let info = Recording {
            run_info: run_info(),
            ..Recording::default()
        };
        assert_eq!(
            invariants_report(&info, IntervalSource::Truth),
            Err(InvariantsError::NoTruth)
        );
        assert_eq!(
            invariants_report(&info, IntervalSource::Events),
            Err(InvariantsError::NoEvents)
        );
        let events = Recording {
            events: vec![event("LP", 0)],
            ..info
        };
        assert_eq!(
            invariants_report(&events, IntervalSource::Events),
            Err(InvariantsError::NoLabels)
        );
        assert_eq!(
            IntervalSource::from_name("truth"),
            Some(IntervalSource::Truth)
        );
        assert_eq!(
            IntervalSource::from_name("events"),
            Some(IntervalSource::Events)
        );
        assert_eq!(IntervalSource::from_name("labels"), None);
    }
}
