//! What the control stage decides with, apart from the runtime: the interval
//! tracker, the command scheduler and the robots, each fed with the time the
//! caller passes (monotonic live, sample time in a replay).

use hybrot_algo::intervals::CycleTracker;
use hybrot_algo::stimulation::{BurstTrigger, CommandScheduler, Due};
use hybrot_algo::timeline::catch_up;
use hybrot_algo::Label;
use hybrot_ipc_schema::{
    BurstEvent, CommandKind, CycleIntervals, InjectionCommand, Stage, TraceHeader, NO_SAMPLE,
};
use hybrot_runtime::persist::StateFile;
use hybrot_runtime::{monotonic_ns, Counters, Output};

use crate::robots::RobotLoop;

/// What caused a pulse, for its command: an onset (the event, when it was
/// received) or a robot state (its trace, when it was received).
#[derive(Debug, Clone, Copy)]
pub enum Cause {
    Onset(BurstEvent, u64),
    Robot(TraceHeader, u64),
}

/// Everything the stage decides with, apart from the runtime: the interval
/// tracker, the command scheduler and the robots. Its methods take the time
/// from the caller (monotonic live, sample time in a replay).
pub struct Control {
    pub tracker: CycleTracker,
    pub trigger: Option<BurstTrigger>,
    pub scheduler: CommandScheduler<Cause>,
    pub robot: Option<RobotLoop>,
    pub state: StateFile,
    pub intervals_out: Output<CycleIntervals>,
    pub commands_out: Output<InjectionCommand>,
    /// The newest event (decided sample, its acquisition time).
    pub cause: (u64, u64),
}

impl Control {
    /// One accepted onset, acted on at `now` (the stage's clock), received at
    /// `recv_ns` (monotonic, for the trace).
    pub fn on_event(
        &mut self,
        counters: &mut Counters,
        event: &BurstEvent,
        now: u64,
        recv_ns: u64,
    ) -> anyhow::Result<()> {
        counters.last_sample = event.decided_sample;
        let Some(neuron) = Label::from_u8(event.neuron) else {
            return Ok(());
        };
        self.cause = (event.decided_sample, event.t_acq_ns);
        if let Some(r) = &mut self.robot {
            if r.push_onset(neuron, event.onset_sample) {
                self.state.save_or_warn(&r.saved_state());
            }
        }
        if let Some(cycle) = self.tracker.push(neuron, event.onset_sample) {
            let mut trace = event.trace;
            trace.push_stamp(Stage::Control, recv_ns, monotonic_ns());
            self.intervals_out.send(&CycleIntervals {
                trace,
                cycle_onset_sample: cycle.lp_onset,
                py_onset_sample: cycle.py_onset,
                pd_onset_sample: cycle.pd_onset,
                next_lp_onset_sample: cycle.next_lp_onset,
                period_s: cycle.period_s,
                lp_pd_s: cycle.lp_pd_s,
                py_pd_s: cycle.py_pd_s,
            })?;
            counters.messages_out += 1;
        }
        if !self
            .scheduler
            .on_onset(neuron, now, Cause::Onset(*event, recv_ns))
            && self.trigger.is_some_and(|t| t.neuron == neuron)
        {
            counters.drops += 1;
            tracing::warn!("too many pulses pending their delay; one dropped");
        }
        Ok(())
    }

    /// The commands due at `now`, then a robot step if one is due; returns the
    /// next deadline.
    pub fn run_due(&mut self, counters: &mut Counters, now: u64) -> anyhow::Result<u64> {
        let mut sent = Ok(());
        let last_sample = counters.last_sample;
        let (commands_out, pulses) = (&mut self.commands_out, &mut counters.messages_out);
        self.scheduler.due(now, |due| {
            let command = command_of(due, last_sample, now);
            if command.kind == CommandKind::Pulse as u8 {
                *pulses += 1;
            }
            if sent.is_ok() {
                sent = commands_out.send(&command);
            }
        });
        sent?;
        let mut next = self.scheduler.next_deadline();
        if let Some(r) = &mut self.robot {
            next = next.min(r.tick(counters, now, self.cause)?);
        }
        Ok(next)
    }

    pub fn next_deadline(&self) -> u64 {
        let next = self.scheduler.next_deadline();
        self.robot
            .as_ref()
            .map_or(next, |r| next.min(r.clock.next_deadline()))
    }

    /// Replay: runs every deadline up to `t` at its own time.
    pub fn catch_up(&mut self, counters: &mut Counters, t: u64) -> anyhow::Result<()> {
        catch_up(
            self,
            t,
            |c| Some(c.next_deadline()),
            |c, due| c.run_due(counters, due).map(|_| ()),
        )?;
        Ok(())
    }
}

/// The injection command for a due pulse or heartbeat issued at `now`.
fn command_of(due: Due<Cause>, last_sample: u64, now: u64) -> InjectionCommand {
    match due {
        Due::Pulse {
            seq,
            current_na,
            duration_ns,
            context,
        } => {
            let (mut trace, recv_ns, cause_onset_sample, t_acq_onset_ns) = match context {
                Cause::Onset(event, recv_ns) => (
                    event.trace,
                    recv_ns,
                    event.onset_sample,
                    event.t_acq_onset_ns,
                ),
                Cause::Robot(trace, recv_ns) => (trace, recv_ns, NO_SAMPLE, 0),
            };
            trace.push_stamp(Stage::Control, recv_ns, monotonic_ns());
            InjectionCommand {
                trace,
                seq,
                kind: CommandKind::Pulse as u8,
                _reserved: [0; 3],
                current_na,
                duration_ns,
                cause_onset_sample,
                t_acq_onset_ns,
                t_issue_ns: now,
            }
        }
        Due::Heartbeat { seq } => InjectionCommand {
            trace: TraceHeader::new(last_sample, 0),
            seq,
            kind: CommandKind::Heartbeat as u8,
            _reserved: [0; 3],
            current_na: 0.0,
            duration_ns: 0,
            cause_onset_sample: NO_SAMPLE,
            t_acq_onset_ns: 0,
            t_issue_ns: now,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn onset_event() -> BurstEvent {
        BurstEvent {
            trace: TraceHeader::new(1_234, 9_000),
            onset_sample: 1_200,
            t_acq_onset_ns: 8_000,
            ..BurstEvent::default()
        }
    }

    #[test]
    fn a_pulse_carries_its_onset_and_a_robot_pulse_none() {
        let pulse = |context| Due::Pulse {
            seq: 7,
            current_na: -2.0,
            duration_ns: 200_000_000,
            context,
        };
        let c = command_of(pulse(Cause::Onset(onset_event(), 9_500)), 99, 10_000);
        assert_eq!(c.kind, CommandKind::Pulse as u8);
        assert_eq!((c.seq, c.current_na, c.duration_ns), (7, -2.0, 200_000_000));
        assert_eq!((c.cause_onset_sample, c.t_acq_onset_ns), (1_200, 8_000));
        assert_eq!(c.t_issue_ns, 10_000);
        // The onset's trace goes on, stamped by control at its arrival.
        assert_eq!(c.trace.origin_sample, 1_234);
        let stamp = c.trace.stamp_of(Stage::Control).copied();
        assert_eq!(stamp.map(|s| s.recv_ns), Some(9_500));
        // A rescue pulse has no causing onset: inject must not count it as one.
        let robot = command_of(
            pulse(Cause::Robot(TraceHeader::new(55, 6_000), 9_700)),
            99,
            10_000,
        );
        assert_eq!(robot.kind, CommandKind::Pulse as u8);
        assert_eq!(
            (robot.cause_onset_sample, robot.t_acq_onset_ns),
            (NO_SAMPLE, 0)
        );
        assert_eq!(robot.trace.origin_sample, 55);
    }

    #[test]
    fn a_heartbeat_asks_for_nothing_and_names_the_newest_sample() {
        let c = command_of(Due::Heartbeat { seq: 3 }, 4_321, 77);
        assert_eq!(c.kind, CommandKind::Heartbeat as u8);
        assert_eq!((c.current_na, c.duration_ns), (0.0, 0));
        assert_eq!(c.cause_onset_sample, NO_SAMPLE);
        assert_eq!((c.trace.origin_sample, c.seq, c.t_issue_ns), (4_321, 3, 77));
        assert!(c.trace.stamps().is_empty());
    }
}
