//! When the controller sends commands to the injection stage: activity-triggered
//! pulses (each accepted onset of one neuron, optionally after a delay) and the
//! heartbeat that tells inject's watchdog the controller is alive. It decides
//! when current reaches a neuron, so it is pure code: times are passed in.
//!
//! Also the robot's step clock: oscillator steps at a fixed rate, each with the
//! real time elapsed since the previous one, capped so a stall cannot take a
//! destabilising Euler step.

use std::collections::VecDeque;

use crate::{AlgoError, Label};

/// `burst-triggered`: a pulse of `current_na` for `duration_ns` at each onset of
/// `neuron`, `delay_ns` after the onset was received. Also
/// `[control.burst_triggered]`'s keys (the file gives milliseconds; the config
/// converts and runs [`Self::validate`], so its defaults and ranges are these).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BurstTrigger {
    /// LP, PY or PD (never [`Label::Noise`]).
    pub neuron: Label,
    /// Finite; clamped by the injection stage's limits like any pulse.
    pub current_na: f32,
    /// > 0.
    pub duration_ns: u64,
    pub delay_ns: u64,
}

impl Default for BurstTrigger {
    /// −2 nA for 100 ms into PD at each PD onset, at once.
    fn default() -> Self {
        Self {
            neuron: Label::Pd,
            current_na: -2.0,
            duration_ns: 100_000_000,
            delay_ns: 0,
        }
    }
}

impl BurstTrigger {
    pub fn validate(&self) -> Result<(), AlgoError> {
        if self.neuron == Label::Noise {
            return Err(AlgoError::invalid(
                "neuron",
                "noise has no burst onsets: expected LP, PY or PD",
            ));
        }
        if !self.current_na.is_finite() {
            return Err(AlgoError::invalid(
                "current_na",
                format!("{} nA is not finite", self.current_na),
            ));
        }
        if self.duration_ns == 0 {
            return Err(AlgoError::invalid(
                "duration_ns",
                "0 ms (under half a nanosecond): must be > 0",
            ));
        }
        Ok(())
    }
}

/// A command the scheduler says is due now.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Due<T> {
    /// A pulse; `context` is what the caller gave with the onset that caused it.
    Pulse {
        seq: u64,
        current_na: f32,
        duration_ns: u64,
        context: T,
    },
    Heartbeat {
        seq: u64,
    },
}

/// A pulse waiting for its time.
#[derive(Debug, Clone, Copy)]
struct Pending<T> {
    due_ns: u64,
    current_na: f32,
    duration_ns: u64,
    context: T,
}

/// Pulses waiting for their delay, and the heartbeat, in one sequence-numbered
/// stream of commands. Besides the burst trigger's pulses, a caller can queue a
/// pulse of its own for now ([`CommandScheduler::pulse_now`]: `robot-rescue`).
#[derive(Debug, Clone)]
pub struct CommandScheduler<T> {
    trigger: Option<BurstTrigger>,
    heartbeat_ns: u64,
    next_heartbeat: u64,
    pending: VecDeque<Pending<T>>,
    capacity: usize,
    seq: u64,
    dropped: u64,
}

impl<T: Copy> CommandScheduler<T> {
    /// `trigger`: `None` for policies that never stimulate (heartbeats only).
    /// `capacity` (≥ 1) bounds the pulses waiting for their delay; the first
    /// heartbeat is due at `now_ns`.
    pub fn new(
        trigger: Option<BurstTrigger>,
        heartbeat_ns: u64,
        capacity: usize,
        now_ns: u64,
    ) -> Result<Self, AlgoError> {
        if heartbeat_ns == 0 {
            return Err(AlgoError::invalid("heartbeat_ns", "must be > 0"));
        }
        if capacity == 0 {
            return Err(AlgoError::invalid("capacity", "must be at least 1"));
        }
        if let Some(t) = trigger {
            t.validate()?;
        }
        Ok(Self {
            trigger,
            heartbeat_ns,
            next_heartbeat: now_ns,
            pending: VecDeque::with_capacity(capacity),
            capacity,
            seq: 0,
            dropped: 0,
        })
    }

    /// An accepted onset of `neuron`, received at `now_ns`. Returns whether it
    /// scheduled a pulse (false: not the trigger neuron, or no room: counted in
    /// [`CommandScheduler::dropped`]).
    pub fn on_onset(&mut self, neuron: Label, now_ns: u64, context: T) -> bool {
        let Some(t) = self.trigger else {
            return false;
        };
        if neuron != t.neuron {
            return false;
        }
        self.push(Pending {
            due_ns: now_ns.saturating_add(t.delay_ns),
            current_na: t.current_na,
            duration_ns: t.duration_ns,
            context,
        })
    }

    /// A pulse of `current_na` for `duration_ns`, due at `now_ns` (emitted by the
    /// next [`CommandScheduler::due`] at or after it, after the pulses queued
    /// before it). Returns false when refused: no room (counted in
    /// [`CommandScheduler::dropped`]), a non-finite current or a zero duration.
    pub fn pulse_now(
        &mut self,
        current_na: f32,
        duration_ns: u64,
        now_ns: u64,
        context: T,
    ) -> bool {
        if !current_na.is_finite() || duration_ns == 0 {
            return false;
        }
        // The queue is emitted in order: behind a delayed pulse it waits for that
        // one (only when a caller mixes the two; `robot-rescue` has no trigger).
        let due_ns = self.pending.back().map_or(now_ns, |p| p.due_ns.max(now_ns));
        self.push(Pending {
            due_ns,
            current_na,
            duration_ns,
            context,
        })
    }

    fn push(&mut self, pending: Pending<T>) -> bool {
        if self.pending.len() >= self.capacity {
            self.dropped += 1;
            return false;
        }
        self.pending.push_back(pending);
        true
    }

    /// Hands every command due at `now_ns` to `emit`, pulses first (each also
    /// counts as a heartbeat), then a heartbeat if one is due.
    pub fn due(&mut self, now_ns: u64, mut emit: impl FnMut(Due<T>)) {
        while let Some(&p) = self.pending.front() {
            if p.due_ns > now_ns {
                break;
            }
            self.pending.pop_front();
            emit(Due::Pulse {
                seq: self.seq,
                current_na: p.current_na,
                duration_ns: p.duration_ns,
                context: p.context,
            });
            self.seq += 1;
            self.next_heartbeat = now_ns.saturating_add(self.heartbeat_ns);
        }
        if now_ns >= self.next_heartbeat {
            emit(Due::Heartbeat { seq: self.seq });
            self.seq += 1;
            self.next_heartbeat = now_ns.saturating_add(self.heartbeat_ns);
        }
    }

    /// When the next command is due.
    pub fn next_deadline(&self) -> u64 {
        self.pending
            .front()
            .map_or(self.next_heartbeat, |p| p.due_ns.min(self.next_heartbeat))
    }

    /// Pulses that found no room in the queue.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }
}

/// A step of the robot's oscillators that is due.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// Time to integrate, s: the real time since the previous step, at most the cap.
    pub dt_s: f64,
    /// The step came more than a whole period late.
    pub late: bool,
    /// The deadline this step was scheduled for.
    pub scheduled_ns: u64,
}

/// Fixed-rate steps that keep wall-clock time: each step integrates the time
/// really elapsed (capped at `max_dt_s`); after a stall the grid restarts from
/// now instead of replaying the missed steps.
#[derive(Debug, Clone)]
pub struct StepClock {
    step_ns: u64,
    max_dt_s: f64,
    next_step: u64,
    last_step: Option<u64>,
}

impl StepClock {
    /// The first step is due at `now_ns`.
    pub fn new(step_ns: u64, max_dt_s: f64, now_ns: u64) -> Result<Self, AlgoError> {
        if step_ns == 0 || !(max_dt_s > 0.0 && max_dt_s.is_finite()) {
            return Err(AlgoError::invalid(
                "step clock",
                "the step must be > 0 ns and the cap a finite number > 0",
            ));
        }
        Ok(Self {
            step_ns,
            max_dt_s,
            next_step: now_ns,
            last_step: None,
        })
    }

    /// The step due at `now_ns`, if any (then the clock moves on).
    pub fn due(&mut self, now_ns: u64) -> Option<Step> {
        if now_ns < self.next_step {
            return None;
        }
        let scheduled_ns = self.next_step;
        let late = now_ns >= self.next_step.saturating_add(self.step_ns);
        let elapsed_ns = self
            .last_step
            .map_or(self.step_ns, |t| now_ns.saturating_sub(t));
        let dt_s = (elapsed_ns as f64 / 1e9).min(self.max_dt_s);
        self.last_step = Some(now_ns);
        self.next_step = self.next_step.saturating_add(self.step_ns);
        if self.next_step <= now_ns {
            self.next_step = now_ns.saturating_add(self.step_ns);
        }
        Some(Step {
            dt_s,
            late,
            scheduled_ns,
        })
    }

    pub fn next_deadline(&self) -> u64 {
        self.next_step
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn pd_trigger(delay_ms: u64) -> Option<BurstTrigger> {
        Some(BurstTrigger {
            neuron: Label::Pd,
            current_na: -2.0,
            duration_ns: 100 * MS,
            delay_ns: delay_ms * MS,
        })
    }

    fn collect<T: Copy>(s: &mut CommandScheduler<T>, now: u64) -> Vec<Due<T>> {
        let mut out = Vec::new();
        s.due(now, |d| out.push(d));
        out
    }

    #[test]
    fn a_trigger_onset_becomes_a_pulse_after_its_delay() {
        let mut s = CommandScheduler::new(pd_trigger(30), 100 * MS, 8, 0).unwrap();
        assert_eq!(collect(&mut s, 0), vec![Due::Heartbeat { seq: 0 }]);
        assert!(s.on_onset(Label::Pd, 10 * MS, 7u64));
        assert_eq!(s.next_deadline(), 40 * MS);
        assert!(collect(&mut s, 39 * MS).is_empty(), "not before its delay");
        assert_eq!(
            collect(&mut s, 40 * MS),
            vec![Due::Pulse {
                seq: 1,
                current_na: -2.0,
                duration_ns: 100 * MS,
                context: 7
            }]
        );
        // The pulse fed the watchdog: the next heartbeat is a full period later.
        assert_eq!(s.next_deadline(), 140 * MS);
        assert!(collect(&mut s, 139 * MS).is_empty());
        assert_eq!(collect(&mut s, 140 * MS), vec![Due::Heartbeat { seq: 2 }]);
    }

    #[test]
    fn other_neurons_and_no_policy_never_stimulate() {
        let mut s = CommandScheduler::new(pd_trigger(0), 100 * MS, 8, 0).unwrap();
        assert!(!s.on_onset(Label::Lp, 0, ()));
        assert!(!s.on_onset(Label::Py, 0, ()));
        let mut none = CommandScheduler::<()>::new(None, 100 * MS, 8, 0).unwrap();
        assert!(!none.on_onset(Label::Pd, 0, ()));
        let all: Vec<_> = (0..10)
            .flat_map(|i| collect(&mut none, i * 50 * MS))
            .collect();
        assert!(all.iter().all(|d| matches!(d, Due::Heartbeat { .. })));
        // Heartbeats every 100 ms: at 0, 100, 200, ..., 400 of 0..=450 ms.
        assert_eq!(all.len(), 5);
    }

    #[test]
    fn a_full_queue_drops_and_counts_and_sequence_numbers_never_repeat() {
        let mut s = CommandScheduler::new(pd_trigger(1000), 100 * MS, 2, 0).unwrap();
        assert!(s.on_onset(Label::Pd, 0, 1));
        assert!(s.on_onset(Label::Pd, 1, 2));
        assert!(!s.on_onset(Label::Pd, 2, 3));
        assert_eq!(s.dropped(), 1);
        let mut seqs = Vec::new();
        for t in (0..=1200).step_by(50) {
            s.due(t * MS, |d| {
                seqs.push(match d {
                    Due::Pulse { seq, .. } | Due::Heartbeat { seq } => seq,
                })
            });
        }
        assert!(seqs.windows(2).all(|w| w[1] == w[0] + 1), "{seqs:?}");
    }

    #[test]
    fn a_late_call_emits_everything_due_once() {
        let mut s = CommandScheduler::new(pd_trigger(10), 100 * MS, 8, 0).unwrap();
        s.on_onset(Label::Pd, 0, 'a');
        s.on_onset(Label::Pd, 5 * MS, 'b');
        // A stall: nothing ran until 500 ms.
        let due = collect(&mut s, 500 * MS);
        let pulses: Vec<char> = due
            .iter()
            .filter_map(|d| match d {
                Due::Pulse { context, .. } => Some(*context),
                Due::Heartbeat { .. } => None,
            })
            .collect();
        assert_eq!(pulses, vec!['a', 'b']);
        assert!(collect(&mut s, 500 * MS).is_empty());
    }

    #[test]
    fn a_pulse_now_goes_out_at_once_with_its_own_parameters_and_feeds_the_watchdog() {
        let mut s = CommandScheduler::<u8>::new(None, 100 * MS, 2, 0).unwrap();
        assert_eq!(collect(&mut s, 0), vec![Due::Heartbeat { seq: 0 }]);
        assert!(s.pulse_now(-3.0, 200 * MS, 30 * MS, 9));
        assert_eq!(s.next_deadline(), 30 * MS);
        assert_eq!(
            collect(&mut s, 30 * MS),
            vec![Due::Pulse {
                seq: 1,
                current_na: -3.0,
                duration_ns: 200 * MS,
                context: 9
            }]
        );
        assert_eq!(s.next_deadline(), 130 * MS);
        // Refused: nonsense parameters (not a drop), then a full queue (a drop).
        assert!(!s.pulse_now(f32::NAN, 1, 40 * MS, 0));
        assert!(!s.pulse_now(-1.0, 0, 40 * MS, 0));
        assert_eq!(s.dropped(), 0);
        assert!(s.pulse_now(-1.0, MS, 40 * MS, 1) && s.pulse_now(-1.0, MS, 40 * MS, 2));
        assert!(!s.pulse_now(-1.0, MS, 40 * MS, 3));
        assert_eq!(s.dropped(), 1);
        let contexts: Vec<u8> = collect(&mut s, 40 * MS)
            .into_iter()
            .filter_map(|d| match d {
                Due::Pulse { context, .. } => Some(context),
                Due::Heartbeat { .. } => None,
            })
            .collect();
        assert_eq!(contexts, vec![1, 2]);
    }

    #[test]
    fn bad_parameters_are_refused() {
        assert!(CommandScheduler::<()>::new(None, 0, 8, 0).is_err());
        assert!(CommandScheduler::<()>::new(None, 1, 0, 0).is_err());
        let nan = BurstTrigger {
            current_na: f32::NAN,
            ..pd_trigger(0).unwrap()
        };
        assert!(CommandScheduler::<()>::new(Some(nan), 1, 1, 0).is_err());
        assert!(StepClock::new(0, 0.1, 0).is_err());
        assert!(StepClock::new(1, f64::NAN, 0).is_err());
    }

    #[test]
    fn steps_keep_wall_clock_time_and_cap_a_stall() {
        let mut c = StepClock::new(10 * MS, 0.1, 0).unwrap();
        let first = c.due(0).unwrap();
        assert_eq!((first.dt_s, first.late), (0.01, false));
        assert_eq!(c.due(5 * MS), None);
        // Woken 2 ms late: that step integrates 12 ms.
        let s = c.due(12 * MS).unwrap();
        assert!((s.dt_s - 0.012).abs() < 1e-12 && !s.late);
        assert_eq!(c.next_deadline(), 20 * MS);
        // A 1 s stall: one step of at most 0.1 s, counted late, grid restarted.
        let s = c.due(1_020 * MS).unwrap();
        assert_eq!((s.dt_s, s.late, s.scheduled_ns), (0.1, true, 20 * MS));
        assert_eq!(c.next_deadline(), 1_030 * MS);
    }
}
