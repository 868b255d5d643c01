//! Sorting accuracy of a recording against its ground truth, with the
//! thesis's metric: the Jaccard index of detection periods (a neuron's period
//! runs from the moment the sorter switches to it until it switches to
//! another), per neuron and averaged over LP, PY and PD, before the FSM (the
//! classifier's labels, `/classify/labels`) and after it (the FSM's onsets,
//! `/fsm/events`), plus onset-detection delay, missed and spurious bursts.
//!
//! The reference periods come from `/truth/bursts`: each true onset opens a
//! period that lasts until the next true onset of any neuron, so they have the
//! same switch-to-switch shape as the sorter's. Only the span the classifier
//! saw (first to last labelled sample) is compared: the normaliser's
//! calibration precedes it.

use std::collections::BTreeMap;

use hybrot_algo::jaccard::{jaccard, onsets_to_segments, JaccardReport, Segment};
use hybrot_algo::Label;
use serde::{Deserialize, Serialize};

use crate::latency::match_truth;
use crate::stats::Distribution;
use hybrot_recording::records::{BurstEventRecord, TruthBurstRecord};
use hybrot_recording::Recording;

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
    pub before_fsm: JaccardSummary,
    pub after_fsm: JaccardSummary,
    /// Per neuron: FSM decision sample − reference onset, for matched bursts.
    pub detection_delay_samples: BTreeMap<String, Distribution>,
    /// Reference bursts inside the compared span that no event matched.
    pub missed_bursts: BTreeMap<String, usize>,
    /// Events that matched no reference burst.
    pub spurious_events: BTreeMap<String, usize>,
}

/// Why a recording cannot be evaluated.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EvaluationError {
    #[error("the recording has no /truth/bursts (only synthetic cards publish ground truth); try --against threshold")]
    NoTruth,
    #[error("the recording has no /classify/labels: the classifier never ran")]
    NoLabels,
    #[error("the reference has no bursts")]
    EmptyReference,
    #[error("inconsistent segments: {0}")]
    Segments(String),
}

/// The label a recorded neuron name stands for; a name that is no label
/// ([`Label::from_name`]) counts as noise.
pub fn label_of(name: &str) -> Label {
    Label::from_name(name).unwrap_or(Label::Noise)
}

/// Cuts segments to `first..=last`, dropping what falls outside.
fn clip(segments: Vec<Segment>, first: u64, last: u64) -> Vec<Segment> {
    segments
        .into_iter()
        .filter(|s| s.last_sample >= first && s.first_sample <= last)
        .map(|s| Segment {
            first_sample: s.first_sample.max(first),
            last_sample: s.last_sample.min(last),
            ..s
        })
        .collect()
}

/// Switch-to-switch detection periods of a list of onsets, within `first..=last`.
fn periods(mut onsets: Vec<(Label, u64)>, first: u64, last: u64) -> Vec<Segment> {
    onsets.sort_by_key(|&(_, s)| s);
    clip(
        onsets_to_segments(&onsets, last.saturating_add(1)),
        first,
        last,
    )
}

/// One sorting of a recording: where the classifier switched label (before the
/// FSM) and the FSM's onsets (after it).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Sorting {
    /// Who sorted ("recorded", or the offline sorter's name).
    pub name: String,
    /// (label, sample) at every change of the classifier's label, in order.
    pub switches: Vec<(Label, u64)>,
    /// The FSM's onsets as the recorder writes them (onset and decision samples).
    pub events: Vec<BurstEventRecord>,
    /// The span the classifier saw.
    pub first_sample: u64,
    pub last_sample: u64,
}

/// What a sorting is compared with: bursts with onsets (and offsets).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Reference {
    pub name: String,
    pub bursts: Vec<TruthBurstRecord>,
}

/// (label, sample) at each change of label in a time-ordered (sample, label) stream.
pub fn switches(labelled: impl IntoIterator<Item = (u64, Label)>) -> Vec<(Label, u64)> {
    let mut out: Vec<(Label, u64)> = Vec::new();
    for (sample, label) in labelled {
        if out.last().is_none_or(|&(prev, _)| prev != label) {
            out.push((label, sample));
        }
    }
    out
}

/// The thesis's Jaccard index of the switch-to-switch detection periods of
/// `sorter` against those of `reference` (both (label, onset) lists), over
/// `first..=last`.
pub fn period_jaccard(
    sorter: Vec<(Label, u64)>,
    reference: Vec<(Label, u64)>,
    first: u64,
    last: u64,
) -> Result<JaccardSummary, EvaluationError> {
    let a = periods(sorter, first, last);
    let b = periods(reference, first, last);
    jaccard(&a, &b)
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
    })
}

/// A reference from a classifier's label switches (e.g. the threshold classifier's
/// per-sample states): each non-noise switch opens a burst that ends before the next
/// switch; the last ends at `last_sample`.
pub fn reference_from_switches(
    name: &str,
    switches: &[(Label, u64)],
    last_sample: u64,
) -> Reference {
    let bursts = switches
        .iter()
        .enumerate()
        .filter(|(_, (l, _))| *l != Label::Noise)
        .map(|(i, &(l, on))| TruthBurstRecord {
            neuron: l.name().into(),
            onset_sample: on,
            offset_sample: switches
                .get(i + 1)
                .map_or(last_sample, |&(_, next)| next.saturating_sub(1).max(on)),
        })
        .collect();
    Reference {
        name: name.into(),
        bursts,
    }
}

/// Scores a sorting against a reference with the thesis's metric, plus onset
/// delays, missed and spurious bursts (matching as in the latency report).
pub fn evaluate(
    sorting: &Sorting,
    reference: &Reference,
    sample_rate_hz: f64,
) -> Result<EvaluationReport, EvaluationError> {
    if reference.bursts.is_empty() {
        return Err(EvaluationError::EmptyReference);
    }
    let (first, last) = (sorting.first_sample, sorting.last_sample);
    let truth: Vec<(Label, u64)> = reference
        .bursts
        .iter()
        .map(|t| (label_of(&t.neuron), t.onset_sample))
        .collect();
    let event_onsets = sorting
        .events
        .iter()
        .map(|e| (label_of(&e.neuron), e.onset_sample));
    let before_fsm = period_jaccard(sorting.switches.clone(), truth.clone(), first, last)?;
    let after_fsm = period_jaccard(event_onsets.collect(), truth, first, last)?;
    let m = match_truth(
        &sorting.events,
        &reference.bursts,
        sample_rate_hz,
        Some((first, last)),
    );
    Ok(EvaluationReport {
        against: reference.name.clone(),
        sorter: sorting.name.clone(),
        first_sample: first,
        last_sample: last,
        before_fsm,
        after_fsm,
        detection_delay_samples: m
            .delays
            .into_iter()
            .filter_map(|(n, v)| Distribution::from_values(v).map(|d| (n, d)))
            .collect(),
        missed_bursts: m.truth_missed,
        spurious_events: m.events_unmatched,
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

/// A compact human-readable rendering.
pub fn render_evaluation(r: &EvaluationReport) -> String {
    use std::fmt::Write;
    let f = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{:.2} %", 100.0 * x));
    let mut out = String::new();
    let _ = writeln!(
        out,
        "accuracy of the {} sorting against {} over samples {}..={} (Jaccard index of detection periods)",
        r.sorter, r.against, r.first_sample, r.last_sample
    );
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
    for (neuron, d) in &r.detection_delay_samples {
        let _ = writeln!(
            out,
            "onset delay {neuron}: p50 {} samples (min {}, max {}, n {}); missed {}, spurious {}",
            d.p50,
            d.min,
            d.max,
            d.count,
            r.missed_bursts.get(neuron).copied().unwrap_or(0),
            r.spurious_events.get(neuron).copied().unwrap_or(0)
        );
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
        let r = reference_from_switches("threshold", &switches, 499);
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
            switches: vec![(Pd, 0), (Lp, 100), (Pd, 300), (Lp, 400)],
            events: vec![
                event("LP", 100),
                event("PD", 300),
                event("PD", 350),
                event("LP", 400),
            ],
            first_sample: 0,
            last_sample: 499,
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
}
