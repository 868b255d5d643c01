//! How a command or an input sample becomes a write of the output: through
//! the [`OutputPlanner`]'s safety limits, then [`Writer::apply`], which writes
//! the card, stamps the write and publishes it. Times come from the caller
//! (monotonic live, sample time in a replay).

use hybrot_algo::safety::{OutputChange, OutputPlanner, Request};
use hybrot_algo::timeline::catch_up;
use hybrot_cards::AnalogOutput;
use hybrot_ipc_schema::{
    CommandKind, InjectionCommand, OutputWrite, SampleBlock, Stage, TraceHeader, WriteReason,
    NO_SAMPLE,
};
use hybrot_runtime::{monotonic_ns, Counters, Output};

/// Writes the output and publishes what was written.
pub struct Writer {
    pub output: Box<dyn AnalogOutput>,
    pub channel: usize,
    pub na_per_volt: f32,
    pub published: Output<OutputWrite>,
    /// Writes published so far (the next one's `seq`).
    pub seq: u64,
    /// Onset to current of each write a burst onset caused, for the stage's
    /// health (`hybrot status`); `None` records nothing.
    pub reactions: Option<hybrot_runtime::LatencyTracker>,
}

impl Writer {
    /// Writes one change; `trace` is the causal chain of the request
    /// (with `recv_ns` the time this stage received it).
    pub fn apply(
        &mut self,
        change: OutputChange,
        mut trace: TraceHeader,
        recv_ns: u64,
        t_acq_onset_ns: u64,
        passthrough: bool,
    ) -> anyhow::Result<()> {
        let volts = change.current_na / self.na_per_volt;
        self.output.write(self.channel, volts)?;
        let t_write_ns = monotonic_ns();
        trace.push_stamp(Stage::Inject, recv_ns, t_write_ns);
        // The planner's Command is a passthrough policy's copy of the input.
        let reason = match change.reason {
            WriteReason::Command if passthrough => WriteReason::Passthrough,
            r => r,
        };
        let caused = reason == WriteReason::Command;
        if caused && t_acq_onset_ns > 0 {
            if let Some(l) = &self.reactions {
                l.record(t_write_ns as i64 - t_acq_onset_ns as i64);
            }
        }
        self.published.send(&OutputWrite {
            trace,
            seq: self.seq,
            current_na: change.current_na,
            volts,
            t_write_ns,
            cause_onset_sample: if caused { change.cause } else { NO_SAMPLE },
            t_acq_onset_ns: if caused { t_acq_onset_ns } else { 0 },
            channel: self.channel as u32,
            clamped: change.clamped as u8,
            reason: reason.as_u8(),
            _reserved: [0; 2],
        })?;
        self.seq += 1;
        Ok(())
    }
}

/// The planner's request a command asks for; `None` for an unknown kind.
pub fn request_of(cmd: &InjectionCommand) -> Option<Request> {
    Some(match CommandKind::from_u8(cmd.kind)? {
        CommandKind::Heartbeat => Request::Heartbeat,
        CommandKind::Pulse => Request::Pulse {
            current_na: cmd.current_na,
            duration_ns: cmd.duration_ns,
        },
        CommandKind::Level => Request::Level {
            current_na: cmd.current_na,
        },
    })
}

/// One command, acted on at `now` (the stage's clock), received at `recv_ns`
/// (monotonic, for the trace).
pub fn apply_command(
    counters: &mut Counters,
    planner: &mut OutputPlanner,
    writer: &mut Writer,
    last_seq: &mut Option<u64>,
    cmd: &InjectionCommand,
    (now, recv_ns): (u64, u64),
) -> anyhow::Result<()> {
    if let Some(s) = *last_seq {
        counters.drops += cmd.seq.saturating_sub(s + 1);
    }
    *last_seq = Some(cmd.seq);
    let Some(request) = request_of(cmd) else {
        tracing::warn!("unknown command kind {}; ignored", cmd.kind);
        return Ok(());
    };
    if let Some(change) = planner.request(now, request, cmd.cause_onset_sample) {
        writer.apply(change, cmd.trace, recv_ns, cmd.t_acq_onset_ns, false)?;
        counters.messages_out += 1;
    }
    if cmd.cause_onset_sample != NO_SAMPLE {
        counters.last_sample = cmd.cause_onset_sample;
    }
    Ok(())
}

/// Replay: every pulse end, duty limit and watchdog expiry up to `t`, each at
/// its own sample time.
pub fn catch_up_planner(
    counters: &mut Counters,
    planner: &mut OutputPlanner,
    writer: &mut Writer,
    t: u64,
) -> anyhow::Result<()> {
    catch_up(planner, t, OutputPlanner::next_deadline, |p, due| {
        if let Some(change) = p.tick(due) {
            writer.apply(
                change,
                TraceHeader::new(NO_SAMPLE, 0),
                monotonic_ns(),
                0,
                false,
            )?;
            counters.messages_out += 1;
        }
        anyhow::Ok(())
    })?;
    Ok(())
}

/// The time-driven part of every step at `now`: a pulse's end, the watchdog,
/// the duty limit. Returns the planner's next deadline.
pub fn tick(
    counters: &mut Counters,
    planner: &mut OutputPlanner,
    writer: &mut Writer,
    now: u64,
) -> anyhow::Result<Option<u64>> {
    if let Some(change) = planner.tick(now) {
        if change.reason == WriteReason::Watchdog {
            tracing::warn!(
                "no command for {} ms: output forced to 0",
                planner.limits().watchdog_ns as f64 / 1e6
            );
        }
        writer.apply(change, TraceHeader::new(NO_SAMPLE, 0), now, 0, false)?;
        counters.messages_out += 1;
    }
    Ok(planner.next_deadline())
}

/// The loopback test's copy of one block of input channel `channel` to the
/// output, acted on at `now`, received at `recv_ns`: each sample a level of
/// its value × the amplifier gain, through the safety limits; each write's
/// cause is the sample whose value it copies.
#[allow(clippy::too_many_arguments)]
pub fn pass_through(
    counters: &mut Counters,
    planner: &mut OutputPlanner,
    writer: &mut Writer,
    block: &SampleBlock,
    channel: usize,
    na_per_volt: f32,
    (now, recv_ns): (u64, u64),
) -> anyhow::Result<()> {
    for i in 0..block.len() {
        let sample = block.first_sample + i as u64;
        let request = Request::Level {
            current_na: block.value(channel, i) * na_per_volt,
        };
        if let Some(change) = planner.request(now, request, sample) {
            let mut trace = block.trace;
            trace.origin_sample = sample;
            trace.t_acq_ns = block.t_acq_ns[i];
            writer.apply(change, trace, recv_ns, 0, true)?;
            counters.messages_out += 1;
        }
    }
    counters.last_sample = block.last_sample();
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_command_kind_asks_for_its_request_and_an_unknown_one_for_none() {
        let cmd = |kind: u8| InjectionCommand {
            kind,
            current_na: -2.5,
            duration_ns: 7_000_000,
            ..InjectionCommand::default()
        };
        assert_eq!(
            request_of(&cmd(CommandKind::Heartbeat as u8)),
            Some(Request::Heartbeat)
        );
        assert_eq!(
            request_of(&cmd(CommandKind::Pulse as u8)),
            Some(Request::Pulse {
                current_na: -2.5,
                duration_ns: 7_000_000
            })
        );
        assert_eq!(
            request_of(&cmd(CommandKind::Level as u8)),
            Some(Request::Level { current_na: -2.5 })
        );
        assert_eq!(request_of(&cmd(200)), None);
    }
}
