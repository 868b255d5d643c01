//! The thesis's accuracy metric: per-neuron Jaccard index of detection periods.
//!
//! A neuron's "detection period" runs from the moment a sorter switches to that neuron
//! until it switches to another. Two sorters' outputs (e.g. a classifier and the
//! threshold-classifier ground truth) are given as run-length [`Segment`]s over sample
//! indices; for each of LP, PY, PD the index is |A∩B| / |A∪B| counted in samples (total
//! overlapping time over total covered time), and the reported accuracy is the mean over
//! the neurons that occur at all. Noise segments belong to no neuron and are ignored;
//! samples covered by no segment count for nobody.
//!
//! [`jaccard`] is a single linear merge of the two sorted segment lists, so it is
//! O(|a| + |b|) and does not allocate; [`jaccard_of`] is the same merge over lazily
//! produced lists, so a long run's periods need never be held at once.

use crate::{AlgoError, Label};

/// A run of samples `first_sample..=last_sample` (inclusive) carrying one label.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Segment {
    /// What the sorter said for these samples.
    pub label: Label,
    /// The segment's first sample index.
    pub first_sample: u64,
    /// Inclusive: the segment's last sample, not one past it.
    pub last_sample: u64,
}

impl Segment {
    /// Number of samples covered (`u128` because `0..=u64::MAX` has 2⁶⁴ samples).
    fn len(&self) -> u128 {
        u128::from(self.last_sample - self.first_sample) + 1
    }
}

/// Result of [`jaccard`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JaccardReport {
    /// Index for LP, PY, PD in that order; `None` where neither input has the neuron
    /// (union of 0 samples, the ratio is undefined).
    pub per_neuron: [Option<f64>; 3],
    /// Mean of the `Some` entries of `per_neuron`; `None` if all are `None`.
    pub mean: Option<f64>,
}

impl JaccardReport {
    /// The index for one neuron; `None` for [`Label::Noise`] or an absent neuron.
    pub fn index(&self, label: Label) -> Option<f64> {
        neuron_slot(label).and_then(|i| self.per_neuron[i])
    }
}

/// Slot of a neuron in [`JaccardReport::per_neuron`]; noise has none.
fn neuron_slot(label: Label) -> Option<usize> {
    match label {
        Label::Lp => Some(0),
        Label::Py => Some(1),
        Label::Pd => Some(2),
        Label::Noise => None,
    }
}

/// Checks one list as [`jaccard`] requires, a segment at a time: every segment
/// non-empty (`first <= last`), the list sorted and non-overlapping (each segment
/// starts after the previous one ends). Gaps between segments are allowed. Keeps the
/// first violation, so a list is judged whole even when it is read lazily.
struct Checked {
    name: &'static str,
    index: usize,
    prev_last: Option<u64>,
    error: Option<AlgoError>,
}

impl Checked {
    fn new(name: &'static str) -> Self {
        Self {
            name,
            index: 0,
            prev_last: None,
            error: None,
        }
    }

    fn see(&mut self, s: &Segment) {
        let i = self.index;
        self.index += 1;
        if self.error.is_some() {
            return;
        }
        if s.first_sample > s.last_sample {
            self.error = Some(AlgoError::invalid(
                self.name,
                format!(
                    "segment {i} has first_sample {} > last_sample {}",
                    s.first_sample, s.last_sample
                ),
            ));
            return;
        }
        if let Some(p) = self.prev_last {
            if s.first_sample <= p {
                self.error = Some(AlgoError::invalid(
                    self.name,
                    format!(
                        "segment {i} starts at {} but the previous one ends at {p} \
                         (segments must be sorted and non-overlapping)",
                        s.first_sample
                    ),
                ));
                return;
            }
        }
        self.prev_last = Some(s.last_sample);
    }
}

/// Per-neuron Jaccard index of `a`'s detection periods against `b`'s.
///
/// Both lists must be sorted and non-overlapping with `first_sample <= last_sample`
/// (else [`AlgoError::InvalidParameter`] naming `a` or `b`). The index is symmetric in
/// `a` and `b`.
pub fn jaccard(a: &[Segment], b: &[Segment]) -> Result<JaccardReport, AlgoError> {
    jaccard_of(a.iter().copied(), b.iter().copied())
}

/// [`jaccard`] of two lazily produced lists (e.g. [`onset_segments`] of a long run's
/// label switches), in one pass and constant memory: the same checks (the first
/// violation in `a`, else the first in `b`) and the same figures.
pub fn jaccard_of(
    a: impl IntoIterator<Item = Segment>,
    b: impl IntoIterator<Item = Segment>,
) -> Result<JaccardReport, AlgoError> {
    let (mut a, mut b) = (a.into_iter(), b.into_iter());
    let (mut check_a, mut check_b) = (Checked::new("a"), Checked::new("b"));
    let mut covered = [0u128; 3];
    let mut pull = |it: &mut dyn Iterator<Item = Segment>, check: &mut Checked| {
        let s = it.next()?;
        check.see(&s);
        if let Some(n) = neuron_slot(s.label) {
            if s.first_sample <= s.last_sample {
                covered[n] += s.len();
            }
        }
        Some(s)
    };

    // Both lists are sorted and non-overlapping, so every overlapping pair is visited
    // by advancing whichever current segment ends first.
    let mut inter = [0u128; 3];
    let mut sa = pull(&mut a, &mut check_a);
    let mut sb = pull(&mut b, &mut check_b);
    while let (Some(x), Some(y)) = (sa, sb) {
        if x.label == y.label {
            if let Some(n) = neuron_slot(x.label) {
                let lo = x.first_sample.max(y.first_sample);
                let hi = x.last_sample.min(y.last_sample);
                if lo <= hi {
                    inter[n] += u128::from(hi - lo) + 1;
                }
            }
        }
        if x.last_sample <= y.last_sample {
            sa = pull(&mut a, &mut check_a);
        } else {
            sb = pull(&mut b, &mut check_b);
        }
    }
    // What is left of either list overlaps nothing, but counts as covered.
    while pull(&mut a, &mut check_a).is_some() {}
    while pull(&mut b, &mut check_b).is_some() {}
    if let Some(e) = check_a.error.or(check_b.error) {
        return Err(e);
    }

    let mut per_neuron = [None; 3];
    let mut sum = 0.0f64;
    let mut count = 0u32;
    for n in 0..3 {
        // |A∪B| = |A| + |B| - |A∩B|.
        let union = covered[n] - inter[n];
        if union > 0 {
            let v = inter[n] as f64 / union as f64;
            per_neuron[n] = Some(v);
            sum += v;
            count += 1;
        }
    }
    let mean = (count > 0).then(|| sum / f64::from(count));
    Ok(JaccardReport { per_neuron, mean })
}

/// Run-length encodes per-sample labels, `labels[i]` being sample `first_sample + i`.
/// Noise runs are kept (as segments that [`jaccard`] ignores). Labels whose sample
/// index would exceed `u64::MAX` are dropped.
pub fn segments_from_labels(first_sample: u64, labels: &[Label]) -> Vec<Segment> {
    let mut out: Vec<Segment> = Vec::new();
    for (i, &label) in labels.iter().enumerate() {
        let Some(sample) = u64::try_from(i)
            .ok()
            .and_then(|i| first_sample.checked_add(i))
        else {
            break;
        };
        match out.last_mut() {
            Some(last) if last.label == label => last.last_sample = sample,
            _ => out.push(Segment {
                label,
                first_sample: sample,
                last_sample: sample,
            }),
        }
    }
    out
}

/// Detection periods from burst onsets (the FSM's output): each onset's period runs
/// from its sample up to, not including, the next onset's sample, and the last one up
/// to, not including, `end_sample` (one past the last sample of the recording).
/// Samples before the first onset belong to no period.
///
/// Periods that would be empty (an onset at or after the next onset, or at or after
/// `end_sample`) are dropped. If `onsets` are not in increasing sample order the result
/// may overlap, which [`jaccard`] then rejects rather than silently miscounting.
pub fn onsets_to_segments(onsets: &[(Label, u64)], end_sample: u64) -> Vec<Segment> {
    onset_segments(onsets.iter().copied(), end_sample).collect()
}

/// [`onsets_to_segments`] one period at a time, without the list (the onsets
/// may be a [`crate::switch_log::SwitchLog`]'s).
pub fn onset_segments(
    onsets: impl IntoIterator<Item = (Label, u64)>,
    end_sample: u64,
) -> impl Iterator<Item = Segment> {
    let mut onsets = onsets.into_iter().peekable();
    std::iter::from_fn(move || loop {
        let (label, start) = onsets.next()?;
        let next = onsets.peek().map_or(end_sample, |&(_, s)| s);
        let stop = next.min(end_sample);
        if start < stop {
            return Some(Segment {
                label,
                first_sample: start,
                last_sample: stop - 1,
            });
        }
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn seg(label: Label, first_sample: u64, last_sample: u64) -> Segment {
        Segment {
            label,
            first_sample,
            last_sample,
        }
    }

    #[test]
    fn identical_sequences_score_one() {
        let a = [
            seg(Label::Lp, 0, 99),
            seg(Label::Py, 100, 149),
            seg(Label::Noise, 150, 159),
            seg(Label::Pd, 160, 300),
        ];
        let r = jaccard(&a, &a).unwrap();
        assert_eq!(r.per_neuron, [Some(1.0), Some(1.0), Some(1.0)]);
        assert_eq!(r.mean, Some(1.0));
    }

    #[test]
    fn disjoint_periods_score_zero() {
        // Same samples, every neuron labelled differently.
        let a = [
            seg(Label::Lp, 0, 9),
            seg(Label::Py, 10, 19),
            seg(Label::Pd, 20, 29),
        ];
        let b = [
            seg(Label::Py, 0, 9),
            seg(Label::Pd, 10, 19),
            seg(Label::Lp, 20, 29),
        ];
        let r = jaccard(&a, &b).unwrap();
        assert_eq!(r.per_neuron, [Some(0.0), Some(0.0), Some(0.0)]);
        assert_eq!(r.mean, Some(0.0));
        // Disjoint in time as well.
        let c = [seg(Label::Lp, 100, 109)];
        let r = jaccard(&a, &c).unwrap();
        assert_eq!(r.index(Label::Lp), Some(0.0));
    }

    #[test]
    fn hand_worked_partial_overlap() {
        // a: LP 0..=9 (10), PY 10..=19 (10), PD 20..=29 (10)
        // b: LP 0..=4 (5), PY 5..=14 (10), noise 15..=19, PD 25..=34 (10)
        // LP: ∩ = 0..=4 = 5,   ∪ = 10 + 5 - 5 = 10   → 0.5
        // PY: ∩ = 10..=14 = 5, ∪ = 10 + 10 - 5 = 15  → 1/3
        // PD: ∩ = 25..=29 = 5, ∪ = 10 + 10 - 5 = 15  → 1/3
        // mean = (1/2 + 1/3 + 1/3) / 3 = 7/18
        let a = [
            seg(Label::Lp, 0, 9),
            seg(Label::Py, 10, 19),
            seg(Label::Pd, 20, 29),
        ];
        let b = [
            seg(Label::Lp, 0, 4),
            seg(Label::Py, 5, 14),
            seg(Label::Noise, 15, 19),
            seg(Label::Pd, 25, 34),
        ];
        let r = jaccard(&a, &b).unwrap();
        let expect = [0.5, 1.0 / 3.0, 1.0 / 3.0];
        for (got, want) in r.per_neuron.iter().zip(expect) {
            assert!((got.unwrap() - want).abs() < 1e-12, "{r:?}");
        }
        assert!((r.mean.unwrap() - 7.0 / 18.0).abs() < 1e-12);
        assert_eq!(r.index(Label::Noise), None);
    }

    #[test]
    fn one_segment_overlapping_several() {
        // a: PD 0..=99 (100). b: PD 10..=19, PD 30..=39, LP 40..=49, PD 90..=109.
        // ∩ = 10 + 10 + 10 (90..=99) = 30; |B_PD| = 10 + 10 + 20 = 40;
        // ∪ = 100 + 40 - 30 = 110 → 3/11. LP: ∩ 0, ∪ 10 → 0.
        let a = [seg(Label::Pd, 0, 99)];
        let b = [
            seg(Label::Pd, 10, 19),
            seg(Label::Pd, 30, 39),
            seg(Label::Lp, 40, 49),
            seg(Label::Pd, 90, 109),
        ];
        let r = jaccard(&a, &b).unwrap();
        assert!((r.index(Label::Pd).unwrap() - 3.0 / 11.0).abs() < 1e-12);
        assert_eq!(r.index(Label::Lp), Some(0.0));
        assert_eq!(r.index(Label::Py), None);
        assert_eq!(jaccard(&b, &a).unwrap(), r);
    }

    #[test]
    fn absent_neuron_is_none_and_left_out_of_the_mean() {
        // No PY in either. LP: 1.0; PD: ∩ 5, ∪ 10 → 0.5; mean (1 + 0.5) / 2.
        let a = [seg(Label::Lp, 0, 9), seg(Label::Pd, 10, 19)];
        let b = [seg(Label::Lp, 0, 9), seg(Label::Pd, 15, 19)];
        let r = jaccard(&a, &b).unwrap();
        assert_eq!(r.per_neuron, [Some(1.0), None, Some(0.5)]);
        assert_eq!(r.mean, Some(0.75));
    }

    #[test]
    fn only_noise_or_nothing_gives_no_mean() {
        let a = [seg(Label::Noise, 0, 99)];
        let r = jaccard(&a, &a).unwrap();
        assert_eq!(r.per_neuron, [None, None, None]);
        assert_eq!(r.mean, None);
        assert_eq!(jaccard(&[], &[]).unwrap().mean, None);
    }

    #[test]
    fn unsorted_overlapping_or_inverted_input_is_rejected() {
        let ok = [seg(Label::Lp, 0, 9)];
        let unsorted = [seg(Label::Lp, 10, 19), seg(Label::Py, 0, 9)];
        let overlapping = [seg(Label::Lp, 0, 10), seg(Label::Py, 10, 19)];
        let inverted = [seg(Label::Lp, 5, 4)];
        for bad in [&unsorted[..], &overlapping[..], &inverted[..]] {
            assert!(matches!(
                jaccard(bad, &ok),
                Err(AlgoError::InvalidParameter { name: "a", .. })
            ));
            assert!(matches!(
                jaccard(&ok, bad),
                Err(AlgoError::InvalidParameter { name: "b", .. })
            ));
        }
        // Gaps are fine.
        assert!(jaccard(&[seg(Label::Lp, 0, 9), seg(Label::Py, 20, 29)], &ok).is_ok());
    }

    #[test]
    fn a_fault_late_in_a_lazy_list_is_still_found_and_named_before_b() {
        // The merge stops comparing when `b` runs out; `a`'s fault lies beyond that
        // point and `b`'s at its start, and `a` is still the list named, as when
        // both lists were checked whole before counting.
        let a = (0..1000u64)
            .map(|i| seg(Label::Lp, i * 10, i * 10 + 9))
            .chain([seg(Label::Py, 5, 6)]);
        let b = [seg(Label::Lp, 5, 4)];
        let e = jaccard_of(a, b).unwrap_err();
        assert!(
            matches!(e, AlgoError::InvalidParameter { name: "a", .. }),
            "{e}"
        );
        assert!(e.to_string().contains("segment 1000 starts at 5"), "{e}");
        // Lazily produced periods score as their collected list does.
        let onsets = [
            (Label::Lp, 0),
            (Label::Py, 7),
            (Label::Pd, 7),
            (Label::Lp, 30),
        ];
        let truth = [(Label::Lp, 2), (Label::Pd, 9), (Label::Py, 25)];
        assert_eq!(
            jaccard_of(
                onset_segments(onsets.iter().copied(), 40),
                onset_segments(truth.iter().copied(), 40)
            )
            .unwrap(),
            jaccard(
                &onsets_to_segments(&onsets, 40),
                &onsets_to_segments(&truth, 40)
            )
            .unwrap()
        );
    }

    #[test]
    fn extreme_sample_indices_do_not_overflow() {
        let a = [seg(Label::Lp, 0, u64::MAX)];
        let b = [seg(Label::Lp, u64::MAX, u64::MAX)];
        let r = jaccard(&a, &b).unwrap();
        assert_eq!(r.index(Label::Lp), Some(1.0 / 2f64.powi(64)));
    }

    #[test]
    fn run_length_encoding() {
        use Label::*;
        let s = segments_from_labels(100, &[Lp, Lp, Noise, Noise, Lp, Py, Py, Pd]);
        assert_eq!(
            s,
            vec![
                seg(Lp, 100, 101),
                seg(Noise, 102, 103),
                seg(Lp, 104, 104),
                seg(Py, 105, 106),
                seg(Pd, 107, 107),
            ]
        );
        assert!(segments_from_labels(0, &[]).is_empty());
        // Indices past u64::MAX are dropped instead of wrapping.
        assert_eq!(
            segments_from_labels(u64::MAX, &[Pd, Pd, Pd]),
            vec![seg(Pd, u64::MAX, u64::MAX)]
        );
    }

    #[test]
    fn onsets_become_periods_until_the_next_onset() {
        use Label::*;
        let s = onsets_to_segments(&[(Lp, 10), (Py, 50), (Pd, 80)], 120);
        assert_eq!(s, vec![seg(Lp, 10, 49), seg(Py, 50, 79), seg(Pd, 80, 119)]);
        // Empty periods (same sample, at/after the end) are dropped.
        let s = onsets_to_segments(&[(Lp, 10), (Py, 10), (Pd, 30), (Lp, 40)], 40);
        assert_eq!(s, vec![seg(Py, 10, 29), seg(Pd, 30, 39)]);
        assert!(onsets_to_segments(&[], 100).is_empty());
        // Out-of-order onsets give overlapping segments, which jaccard rejects.
        let s = onsets_to_segments(&[(Lp, 10), (Py, 50), (Pd, 30)], 100);
        assert!(jaccard(&s, &[]).is_err());
    }

    #[test]
    fn onset_periods_match_per_sample_labels() {
        use Label::*;
        // The same sorter output seen as onsets and as per-sample labels scores 1.0.
        let onsets = [(Pd, 0), (Lp, 3), (Py, 5), (Pd, 9)];
        let labels = [Pd, Pd, Pd, Lp, Lp, Py, Py, Py, Py, Pd, Pd];
        let a = onsets_to_segments(&onsets, labels.len() as u64);
        let b = segments_from_labels(0, &labels);
        assert_eq!(a, b);
        assert_eq!(jaccard(&a, &b).unwrap().mean, Some(1.0));
    }

    fn label_strategy() -> impl Strategy<Value = Label> {
        (0u8..4).prop_map(|v| Label::from_u8(v).unwrap_or(Label::Noise))
    }

    proptest! {
        #[test]
        fn index_is_in_unit_range_symmetric_and_matches_brute_force(
            la in proptest::collection::vec(label_strategy(), 0..200),
            lb in proptest::collection::vec(label_strategy(), 0..200),
            offset in 0u64..50,
        ) {
            let a = segments_from_labels(0, &la);
            let b = segments_from_labels(offset, &lb);
            let r = jaccard(&a, &b).unwrap();
            let rs = jaccard(&b, &a).unwrap();
            prop_assert_eq!(r, rs);
            for v in r.per_neuron.iter().chain(std::iter::once(&r.mean)).flatten() {
                prop_assert!((0.0..=1.0).contains(v), "{:?}", r);
            }
            // Per-sample brute force over the union of both sample ranges.
            let at = |labels: &[Label], first: u64, s: u64| {
                s.checked_sub(first)
                    .and_then(|i| labels.get(i as usize).copied())
            };
            for (n, label) in [Label::Lp, Label::Py, Label::Pd].into_iter().enumerate() {
                let (mut inter, mut union) = (0u64, 0u64);
                for s in 0..(offset + 200) {
                    let x = at(&la, 0, s) == Some(label);
                    let y = at(&lb, offset, s) == Some(label);
                    inter += u64::from(x && y);
                    union += u64::from(x || y);
                }
                let want = (union > 0).then(|| inter as f64 / union as f64);
                prop_assert_eq!(r.per_neuron[n], want);
            }
        }
    }
}
