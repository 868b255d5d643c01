//! The sequence rectifier: turns a noisy stream of neuron labels into burst onsets that
//! respect the LP → PY → PD order, demanding more evidence for out-of-order jumps.

use crate::Label;

/// Repeat counts demanded before a transition (thesis wrapper defaults 1 and 2);
/// also the keys of the configuration's `[fsm]` section (with the stage's `wait`
/// and `cpu`), deserialized straight into this struct.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FsmParams {
    /// Extra repeats needed to move to the expected next neuron (0 = move at once).
    pub num_checks_normal: u32,
    /// Extra repeats needed to jump to the out-of-order neuron.
    pub num_checks_jump: u32,
}

impl Default for FsmParams {
    fn default() -> Self {
        Self {
            num_checks_normal: 1,
            num_checks_jump: 2,
        }
    }
}

/// One accepted burst onset.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Onset {
    pub neuron: Label,
    /// Sample of the first label of the accepted run.
    pub onset_sample: u64,
    /// Sample of the label that completed the run.
    pub decided_sample: u64,
    pub onset_t_ns: u64,
    pub decided_t_ns: u64,
}

#[derive(Debug, Clone, Copy)]
struct Wait {
    target: Label,
    remaining: u32,
    onset_sample: u64,
    onset_t_ns: u64,
}

#[derive(Debug, Clone)]
pub struct SequenceFsm {
    params: FsmParams,
    base: Label,
    wait: Option<Wait>,
}

impl SequenceFsm {
    /// Starts with no neuron accepted yet (base [`Label::Noise`]): the first neuron
    /// seen is taken as the expected one (`num_checks_normal`), whichever it is, so
    /// a recording that starts with a PD burst reports it. (Base PD, as the FSM once
    /// started, swallowed such a burst; [`SequenceFsm::with_base`] still does that.)
    pub fn new(params: FsmParams) -> Self {
        Self::with_base(params, Label::Noise)
    }

    /// Starts as if `base` had just been accepted (`Label::Pd`: LP expected next).
    pub fn with_base(params: FsmParams, base: Label) -> Self {
        Self {
            params,
            base,
            wait: None,
        }
    }

    /// One classifier label for `sample` acquired at `t_ns`. See the module docs and
    /// [`FsmParams`]; a label that breaks a wait drops back to the base state without
    /// starting a new wait, and repeats of the base neuron or Noise are ignored.
    pub fn push(&mut self, label: Label, sample: u64, t_ns: u64) -> Option<Onset> {
        self.push_decided(label, sample, t_ns, sample, t_ns)
    }

    /// [`Self::push`] for a label that speaks for `sample` but only became
    /// available at `decided_sample` (a window's label is its peak's, yet the
    /// window is complete only at its newest sample): an onset this label
    /// completes is decided there.
    pub fn push_decided(
        &mut self,
        label: Label,
        sample: u64,
        t_ns: u64,
        decided_sample: u64,
        decided_t_ns: u64,
    ) -> Option<Onset> {
        if let Some(w) = self.wait.as_mut() {
            if label != w.target {
                self.wait = None;
                return None;
            }
            w.remaining -= 1;
            if w.remaining > 0 {
                return None;
            }
            let w = *w;
            return Some(self.accept(
                w.target,
                w.onset_sample,
                w.onset_t_ns,
                decided_sample,
                decided_t_ns,
            ));
        }
        if label == self.base || label == Label::Noise {
            return None;
        }
        let needed = if self.base == Label::Noise || label == self.base.next_in_sequence() {
            self.params.num_checks_normal
        } else {
            self.params.num_checks_jump
        };
        if needed == 0 {
            return Some(self.accept(label, sample, t_ns, decided_sample, decided_t_ns));
        }
        self.wait = Some(Wait {
            target: label,
            remaining: needed,
            onset_sample: sample,
            onset_t_ns: t_ns,
        });
        None
    }

    fn accept(
        &mut self,
        neuron: Label,
        onset_sample: u64,
        onset_t_ns: u64,
        decided_sample: u64,
        decided_t_ns: u64,
    ) -> Onset {
        self.base = neuron;
        self.wait = None;
        Onset {
            neuron,
            onset_sample,
            decided_sample,
            onset_t_ns,
            decided_t_ns,
        }
    }

    /// The last accepted neuron.
    pub fn base(&self) -> Label {
        self.base
    }

    /// The neuron currently being confirmed, if any.
    pub fn waiting_for(&self) -> Option<Label> {
        self.wait.map(|w| w.target)
    }

    pub fn params(&self) -> FsmParams {
        self.params
    }
}

/// The last event a FSM stage published, saved after each one: a restarted
/// stage numbers on from `seq` and does not publish an onset again.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct LastEvent {
    pub seq: u64,
    pub onset_sample: u64,
}

impl crate::persistent::Persistent for LastEvent {
    const VERSION: u32 = 1;
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use Label::*;

    fn run(fsm: &mut SequenceFsm, labels: &[Label]) -> Vec<Onset> {
        labels
            .iter()
            .enumerate()
            .filter_map(|(i, &l)| fsm.push(l, i as u64, i as u64 * 100))
            .collect()
    }

    #[test]
    fn expected_neuron_needs_one_repeat_by_default() {
        let mut f = SequenceFsm::with_base(FsmParams::default(), Pd);
        assert_eq!(f.base(), Pd);
        let on = run(&mut f, &[Noise, Lp, Lp, Lp]);
        assert_eq!(on.len(), 1);
        assert_eq!(
            on[0],
            Onset {
                neuron: Lp,
                onset_sample: 1,
                decided_sample: 2,
                onset_t_ns: 100,
                decided_t_ns: 200
            }
        );
        assert_eq!(f.base(), Lp);
    }

    #[test]
    fn jump_needs_two_repeats() {
        let mut f = SequenceFsm::with_base(FsmParams::default(), Pd);
        // From PD the out-of-order neuron is PY.
        let on = run(&mut f, &[Py, Py, Py]);
        assert_eq!(on.len(), 1);
        assert_eq!(
            (on[0].neuron, on[0].onset_sample, on[0].decided_sample),
            (Py, 0, 2)
        );
        let mut f = SequenceFsm::with_base(FsmParams::default(), Pd);
        assert!(run(&mut f, &[Py, Py, Noise, Py, Py]).is_empty());
        assert_eq!(f.base(), Pd);
    }

    #[test]
    fn interruption_drops_back_without_new_wait() {
        let mut f = SequenceFsm::with_base(FsmParams::default(), Pd);
        // Waiting on LP, a PY breaks it and does not itself start a wait.
        // The first PY only breaks the wait, so three PYs are one short of a jump.
        assert!(run(&mut f, &[Lp, Py, Py, Py]).is_empty());
        assert_eq!(f.base(), Pd);
        assert_eq!(
            f.push(Py, 4, 0).map(|o| (o.neuron, o.onset_sample)),
            Some((Py, 2))
        );
        let mut f = SequenceFsm::with_base(FsmParams::default(), Pd);
        assert_eq!(f.push(Lp, 0, 0), None);
        assert_eq!(f.waiting_for(), Some(Lp));
        assert_eq!(f.push(Py, 1, 0), None);
        assert_eq!(f.waiting_for(), None);
        assert_eq!(f.push(Py, 2, 0), None);
        assert_eq!(f.waiting_for(), Some(Py));
        // Base repeats while waiting also break the wait.
        assert_eq!(f.push(Pd, 3, 0), None);
        assert_eq!(f.waiting_for(), None);
        assert_eq!(f.base(), Pd);
    }

    #[test]
    fn the_first_neuron_after_the_start_is_expected() {
        // A PD burst at the start is an onset (one repeat, like the expected neuron).
        let mut f = SequenceFsm::new(FsmParams::default());
        assert_eq!(f.base(), Noise);
        let on = run(&mut f, &[Noise, Pd, Pd, Lp, Lp]);
        let seq: Vec<(Label, u64)> = on.iter().map(|o| (o.neuron, o.onset_sample)).collect();
        assert_eq!(seq, vec![(Pd, 1), (Lp, 3)]);
        // So is a PY: nothing is out of order before the first neuron.
        let mut f = SequenceFsm::new(FsmParams::default());
        let on = run(&mut f, &[Py, Py]);
        assert_eq!((on[0].neuron, on[0].decided_sample), (Py, 1));
    }

    #[test]
    fn zero_checks_move_at_once_and_base_repeats_are_ignored() {
        let mut f = SequenceFsm::new(FsmParams {
            num_checks_normal: 0,
            num_checks_jump: 0,
        });
        let on = run(&mut f, &[Lp, Lp, Noise, Py, Lp, Pd]);
        let seq: Vec<(Label, u64)> = on.iter().map(|o| (o.neuron, o.onset_sample)).collect();
        assert_eq!(seq, vec![(Lp, 0), (Py, 3), (Lp, 4), (Pd, 5)]);
        assert!(on.iter().all(|o| o.onset_sample == o.decided_sample));
    }

    #[test]
    fn full_cycle_with_defaults() {
        let mut f = SequenceFsm::new(FsmParams::default());
        let on = run(&mut f, &[Lp, Lp, Py, Py, Pd, Pd, Lp, Lp]);
        let seq: Vec<Label> = on.iter().map(|o| o.neuron).collect();
        assert_eq!(seq, vec![Lp, Py, Pd, Lp]);
        assert_eq!(on[3].onset_sample, 6);
    }

    #[test]
    fn push_decided_keeps_the_onset_and_moves_the_decision() {
        let mut f = SequenceFsm::new(FsmParams::default());
        // LP windows peaking at 100 and 200, complete at 150 and 250.
        assert_eq!(f.push_decided(Label::Lp, 100, 10, 150, 15), None);
        let o = f.push_decided(Label::Lp, 200, 20, 250, 25).unwrap();
        assert_eq!((o.onset_sample, o.onset_t_ns), (100, 10));
        assert_eq!((o.decided_sample, o.decided_t_ns), (250, 25));
        // With zero checks the one label decides at once, still at its completion.
        let mut f = SequenceFsm::new(FsmParams {
            num_checks_normal: 0,
            num_checks_jump: 0,
        });
        let o = f.push_decided(Label::Lp, 300, 30, 350, 35).unwrap();
        assert_eq!((o.onset_sample, o.decided_sample), (300, 350));
    }

    #[test]
    fn the_last_event_is_saved_whole_or_not_taken_over() {
        let e = LastEvent {
            seq: 41,
            onset_sample: 123_456_789,
        };
        let text = serde_json::to_string(&e).unwrap();
        assert_eq!(serde_json::from_str::<LastEvent>(&text).unwrap(), e);
        for bad in [
            "{\"seq\":1}",
            "{\"seq\":\"x\",\"onset_sample\":2}",
            "{\"seq\":-1,\"onset_sample\":2}",
        ] {
            assert!(serde_json::from_str::<LastEvent>(bad).is_err(), "{bad}");
        }
    }
}
