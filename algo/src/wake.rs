//! Which acquired samples must go down the pipeline at once.
//!
//! Every block acquisition publishes wakes the window, classify and fsm stages
//! once each, and on a 2-core VM that wake-up, not the work, is what a block
//! costs (docs/performance.md, "Cost model"). Most samples decide nothing: the
//! threshold classifier changes state only where a signal crosses a threshold
//! or has stayed below one for its resistance span, and the FSM accepts a
//! neuron a fixed number of labels after that. A [`WakeRule`] says where those
//! samples are, in the units of the signal it is applied to; the
//! [`WakeDetector`] runs it over every tick and says which ticks must leave at
//! once. The other ticks wait and go out together in a larger block.
//!
//! The rule decides *when* samples are published, never *what* they say or
//! whether they arrive: a wrong or missing rule costs latency, not data. So it
//! may be approximate (a sample exactly at a threshold may count either way).

use crate::fsm::FsmParams;
use crate::payload::MAX_CHANNELS;
use crate::threshold::ThresholdParams;

/// Offsets after a trigger a rule can ask for (bits of [`WakeRule::offsets`]).
pub const MAX_WAKE_OFFSET: u32 = 31;

/// A trigger on one channel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChannelTrigger {
    /// A tick whose value rises above this (the previous tick's was not above)
    /// is a trigger; NaN: none.
    pub above: f32,
    /// The tick this many ticks after the last one above `above` is a trigger
    /// (a quiet span ends there); 0: none.
    pub quiet_ticks: u32,
}

impl ChannelTrigger {
    pub const NONE: Self = Self {
        above: f32::NAN,
        quiet_ticks: 0,
    };
}

/// Where the samples that decide something are: per channel a rising edge
/// and the end of a quiet span, each sending the ticks `k` after it
/// (`offsets` bit `k`) at once.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WakeRule {
    pub channels: [ChannelTrigger; MAX_CHANNELS],
    /// Bit `k` (0..=[`MAX_WAKE_OFFSET`]): the tick `k` ticks after a trigger
    /// goes out at once.
    pub offsets: u32,
}

impl WakeRule {
    /// The rule that sends nothing at once.
    pub const NONE: Self = Self {
        channels: [ChannelTrigger::NONE; MAX_CHANNELS],
        offsets: 0,
    };

    /// Whether the rule can mark any tick.
    pub fn is_empty(&self) -> bool {
        self.offsets == 0
            || self
                .channels
                .iter()
                .all(|c| c.above.is_nan() && c.quiet_ticks == 0)
    }

    /// The threshold classifier's decisions behind the sequence FSM
    /// (`threshold::ThresholdClassifier`, `fsm::SequenceFsm`), in z units:
    /// LP starts at an extracellular rise above `threshold_lp`, PY once the
    /// extracellular has stayed below it for `lp_resistance` ticks, PD at an
    /// intracellular rise above `threshold_pd`; the FSM accepts the new
    /// neuron `num_checks_normal` (in order) or `num_checks_jump` (out of
    /// order) labels later, and that label is where the event is decided. Each
    /// tick from a trigger to the later decision goes out at once.
    pub fn for_threshold(
        params: &ThresholdParams,
        extracellular: usize,
        intracellular: usize,
        fsm: &FsmParams,
    ) -> Self {
        let mut rule = Self::NONE;
        if let Some(c) = rule.channels.get_mut(extracellular) {
            *c = ChannelTrigger {
                above: params.threshold_lp,
                quiet_ticks: params.lp_resistance,
            };
        }
        if let Some(c) = rule.channels.get_mut(intracellular) {
            c.above = params.threshold_pd;
        }
        // Every tick from the trigger to the later of the two decisions: the
        // deciding tick is the one that must not wait, and the ones before it
        // wake the stages a period earlier, so that it finds them warm (a stage
        // woken after milliseconds asleep takes two to eight times longer per
        // hop on the CI VM: its caches and TLB are cold; docs/performance.md).
        let last = fsm
            .num_checks_normal
            .max(fsm.num_checks_jump)
            .min(MAX_WAKE_OFFSET);
        rule.offsets = u32::MAX >> (MAX_WAKE_OFFSET - last);
        rule
    }

    /// The rule in the units of the signal before z-scoring, `x = mean + z × sd`
    /// per channel (the window stage's normaliser, whose `sd` is > 0). A
    /// channel without statistics loses its level trigger.
    pub fn to_signal_units(&self, mean: &[f64], sd: &[f64]) -> Self {
        let mut out = *self;
        for (c, trigger) in out.channels.iter_mut().enumerate() {
            trigger.above = match (mean.get(c), sd.get(c)) {
                (Some(&m), Some(&s)) if s > 0.0 => (m + f64::from(trigger.above) * s) as f32,
                _ => f32::NAN,
            };
        }
        out
    }
}

/// Runs a [`WakeRule`] over consecutive ticks.
#[derive(Debug, Clone)]
pub struct WakeDetector {
    rule: WakeRule,
    /// Bit `k`: the tick `k` after the last one pushed must go out at once.
    due: u64,
    last_index: Option<u64>,
    was_above: [bool; MAX_CHANNELS],
    last_above: [Option<u64>; MAX_CHANNELS],
}

impl WakeDetector {
    pub fn new(rule: WakeRule) -> Self {
        Self {
            rule,
            due: 0,
            last_index: None,
            was_above: [false; MAX_CHANNELS],
            last_above: [None; MAX_CHANNELS],
        }
    }

    pub fn rule(&self) -> &WakeRule {
        &self.rule
    }

    /// Replaces the rule; triggers already seen keep their due ticks.
    pub fn set_rule(&mut self, rule: WakeRule) {
        self.rule = rule;
    }

    /// One tick (`index`, one value per channel, indices increasing; a gap
    /// forgets what was due in it); true when this tick must go out at once.
    pub fn push(&mut self, index: u64, values: &[f32]) -> bool {
        if let Some(last) = self.last_index {
            let step = index.saturating_sub(last);
            self.due = if step >= 64 { 0 } else { self.due >> step };
        }
        self.last_index = Some(index);
        let mut triggered = false;
        for (c, (&x, trigger)) in values.iter().zip(&self.rule.channels).enumerate() {
            // NaN compares false: no level, or no value, never triggers.
            let above = x > trigger.above;
            if above && !self.was_above[c] {
                triggered = true;
            }
            self.was_above[c] = above;
            if above {
                self.last_above[c] = Some(index);
            } else if trigger.quiet_ticks > 0
                && self.last_above[c]
                    .is_some_and(|l| index.checked_sub(l) == Some(u64::from(trigger.quiet_ticks)))
            {
                triggered = true;
            }
        }
        if triggered {
            self.due |= u64::from(self.rule.offsets);
        }
        self.due & 1 == 1
    }
}

/// When to send a value again: at once when it differs from the one sent
/// last, otherwise once `period` has passed since, so that a receiver started
/// (or restarted) later has it soon. Time counts in whatever clock the caller
/// passes (sample indices, nanoseconds). Compare bit for bit where a value
/// holds NaN (`WakeRuleMsg`, not [`WakeRule`]).
#[derive(Debug, Clone)]
pub struct ResendPacer<T> {
    period: u64,
    sent: Option<(T, u64)>,
}

impl<T: PartialEq + Copy> ResendPacer<T> {
    pub fn new(period: u64) -> Self {
        Self { period, sent: None }
    }

    /// Whether `value` should be sent at `now`; if so, it counts as sent.
    pub fn due(&mut self, value: T, now: u64) -> bool {
        if let Some((last, at)) = self.sent {
            if last == value && now < at.saturating_add(self.period) {
                return false;
            }
        }
        self.sent = Some((value, now));
        true
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn threshold_rule() -> WakeRule {
        WakeRule::for_threshold(
            &ThresholdParams {
                threshold_lp: 5.0,
                lp_resistance: 4,
                threshold_pd: 2.0,
            },
            0,
            1,
            &FsmParams {
                num_checks_normal: 1,
                num_checks_jump: 2,
            },
        )
    }

    /// The ticks of `signal` (pairs of extracellular, intracellular) that go out at once.
    fn marked(rule: WakeRule, signal: &[(f32, f32)]) -> Vec<u64> {
        let mut d = WakeDetector::new(rule);
        (0..signal.len() as u64)
            .filter(|&i| {
                let (e, n) = signal[i as usize];
                d.push(i, &[e, n])
            })
            .collect()
    }

    #[test]
    fn a_rise_sends_the_ticks_the_fsm_decides_on() {
        let mut s = vec![(0.0, 0.0); 20];
        // An LP spike at 3..=4: rise at 3, the FSM decides at 4 (in order) or 5 (a jump).
        s[3].0 = 9.0;
        s[4].0 = 9.0;
        // Below for 4 ticks after 4: PY's state at 8, decided at 9 or 10. The
        // trigger ticks themselves go too (they wake the stages first).
        let got = marked(threshold_rule(), &s);
        assert_eq!(got, vec![3, 4, 5, 8, 9, 10]);
    }

    #[test]
    fn a_level_held_is_one_trigger_and_a_new_rise_is_another() {
        let mut s = vec![(0.0, 0.0); 30];
        for v in &mut s[2..12] {
            v.1 = 3.0; // the PD slow wave above threshold_pd for 10 ticks
        }
        s[20].1 = 3.0; // a second rise
        let got = marked(threshold_rule(), &s);
        assert_eq!(got, vec![2, 3, 4, 20, 21, 22]);
    }

    #[test]
    fn the_quiet_span_restarts_at_every_tick_above() {
        let mut s = vec![(0.0, 0.0); 30];
        s[0].0 = 9.0;
        s[3].0 = 9.0; // before the 4 quiet ticks are over
        let got = marked(threshold_rule(), &s);
        // Rises at 0 and 3 (each + 0..=2); only the last quiet span ends (3 + 4 = 7).
        assert_eq!(got, vec![0, 1, 2, 3, 4, 5, 7, 8, 9]);
    }

    #[test]
    fn the_rule_matches_the_classifier_and_fsm_it_stands_for() {
        use crate::fsm::SequenceFsm;
        use crate::threshold::ThresholdClassifier;
        // A pyloric-like cycle, repeated: LP spikes, a pause, PD's slow wave.
        let params = ThresholdParams {
            threshold_lp: 5.0,
            lp_resistance: 40,
            threshold_pd: 2.0,
        };
        let fsm_params = FsmParams::default();
        let mut s = Vec::new();
        for cycle in 0..5 {
            for i in 0..400u32 {
                let e = if i < 100 && i % 10 < 2 { 8.0 } else { 0.3 };
                let n = if (250..330).contains(&i) {
                    2.5 + (i % 7) as f32 * 0.1
                } else {
                    -0.5
                };
                s.push((e + cycle as f32 * 0.01, n));
            }
        }
        let mut classifier = ThresholdClassifier::new(params).unwrap();
        let mut fsm = SequenceFsm::new(fsm_params);
        let mut decided = Vec::new();
        for (i, &(e, n)) in s.iter().enumerate() {
            let label = classifier.classify(e, n);
            if let Some(o) = fsm.push(label, i as u64, 0) {
                decided.push(o.decided_sample);
            }
        }
        assert!(decided.len() >= 12, "{decided:?}");
        let urgent = marked(WakeRule::for_threshold(&params, 0, 1, &fsm_params), &s);
        for d in &decided {
            assert!(
                urgent.contains(d),
                "event decided at {d} is not sent at once"
            );
        }
        // ... and it marks a small part of the ticks (the point of the rule).
        assert!(
            urgent.len() * 10 < s.len(),
            "{} of {}",
            urgent.len(),
            s.len()
        );
    }

    #[test]
    fn conversion_to_signal_units_is_the_inverse_z_score() {
        let rule = threshold_rule().to_signal_units(&[1.0, -2.0], &[0.5, 0.1]);
        assert_eq!(rule.channels[0].above, 3.5);
        assert!((rule.channels[1].above - (-1.8)).abs() < 1e-6);
        assert_eq!(rule.channels[0].quiet_ticks, 4);
        // No statistics for a channel: its level never triggers.
        assert!(rule.channels[2].above.is_nan());
        let no_sd = threshold_rule().to_signal_units(&[1.0, 1.0], &[0.0, 1.0]);
        assert!(no_sd.channels[0].above.is_nan());
    }

    #[test]
    fn an_empty_rule_marks_nothing_and_a_gap_forgets_what_was_due() {
        assert!(WakeRule::NONE.is_empty());
        assert!(!threshold_rule().is_empty());
        let mut s = vec![(0.0, 0.0); 10];
        s[1].0 = 9.0;
        assert!(marked(WakeRule::NONE, &s).is_empty());
        let mut d = WakeDetector::new(threshold_rule());
        assert!(
            d.push(10, &[9.0, 0.0]),
            "the trigger tick itself goes at once"
        );
        // Ticks 11 and 12 were due; the next tick is 100.
        assert!(!d.push(100, &[0.0, 0.0]));
        // A NaN never rises.
        assert!(!d.push(101, &[f32::NAN, f32::NAN]));
        assert!(!d.push(102, &[0.0, 0.0]));
    }

    #[test]
    fn the_offsets_run_from_the_trigger_to_the_later_decision_within_the_mask() {
        let offsets = |num_checks_normal, num_checks_jump| {
            WakeRule::for_threshold(
                &ThresholdParams::default(),
                0,
                1,
                &FsmParams {
                    num_checks_normal,
                    num_checks_jump,
                },
            )
            .offsets
        };
        assert_eq!(offsets(1, 2), 0b111);
        assert_eq!(offsets(0, 0), 0b1);
        assert_eq!(offsets(3, 1), 0b1111);
        assert_eq!(offsets(0, 40), u32::MAX);
    }

    #[test]
    fn a_value_goes_out_at_once_when_new_or_changed_and_again_each_period() {
        let mut pacer = ResendPacer::new(10);
        assert!(pacer.due(1u32, 100), "the first value goes out");
        assert!(!pacer.due(1, 101));
        assert!(!pacer.due(1, 109), "not again within the period");
        assert!(pacer.due(1, 110), "again once the period has passed");
        assert!(!pacer.due(1, 115));
        assert!(pacer.due(2, 116), "a changed value goes out at once");
        assert!(!pacer.due(2, 125));
        assert!(pacer.due(1, 125), "so does changing back");
        // A clock near its end does not wrap into "always due".
        let mut late = ResendPacer::new(u64::MAX);
        assert!(late.due(7u8, 5));
        assert!(!late.due(7, u64::MAX - 1));
    }
}
