//! `hybrot-inject`: the writer of the card's analog output (the only one in
//! normal operation; after its death the acquisition stage's guard sets 0 V).
//!
//! Whatever it is told, it enforces the configured safety limits (max
//! |current|, max pulse length, max duty over 1 s), converts nA to volts with
//! the amplifier gain, writes, stamps the write and publishes it. It fails
//! safe: the output goes to 0 when commands stop for longer than the
//! watchdog, when the acquired data stops for as long, on shutdown, on any
//! error, and while a panic unwinds.
//!
//! With the `passthrough` control policy (the loopback test) it follows an
//! input channel straight from the acquisition stage, one hop.
//!
//! In a replay it runs on the sample clock: a command acts at the time control
//! issued it (`t_issue_ns`), pulse ends, the duty window and the watchdog at
//! their own sample times, and the clock advances only as far as control's
//! progress says every command has arrived. It writes the simulated card's
//! output register, never a real card (a replay is open loop).

use anyhow::Context;
use hybrot_algo::safety::{DataFreshness, DutyRecord, OutputChange, OutputPlanner, Request};
use hybrot_algo::timeline::catch_up;
use hybrot_cards::AnalogOutput;
use hybrot_config::{Policy, Settings};
use hybrot_ipc_schema::{
    service, CommandKind, InjectionCommand, OutputWrite, Progress, SampleBlock, Stage, TraceHeader,
    WriteReason, NO_SAMPLE,
};
use hybrot_runtime::{
    monotonic_ns, run_loop, GapCounter, Input, Next, Output, Rate, SampleClock, StageRuntime,
};

fn main() -> anyhow::Result<()> {
    let settings = hybrot_runtime::stage_settings()?;
    run(&settings)
}

/// Writes the output and publishes what was written.
struct Writer {
    output: Box<dyn AnalogOutput>,
    channel: usize,
    na_per_volt: f32,
    published: Output<OutputWrite>,
    seq: u64,
}

impl Writer {
    /// Writes one change; `trace` is the causal chain of the request
    /// (with `recv_ns` the time this stage received it).
    fn apply(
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

fn run(settings: &Settings) -> anyhow::Result<()> {
    let mut rt = StageRuntime::start(Stage::Inject, settings)?;
    let inj = &settings.inject;
    let limits = inj.limits;
    let mut planner = OutputPlanner::new(limits)?;
    let prefix = rt.ipc().prefix().to_string();
    let replay = hybrot_runtime::replay_clock();
    // A restart must not reset the duty limit: take over the on-time the previous
    // process of this pipeline recorded.
    let mut duty = DutyFile::new(&prefix, limits.max_duty < 1.0);
    duty.restore_into(&mut planner, monotonic_ns(), limits.duty_window_ns);
    let mut writer = Writer {
        // Zeroed on drop: a panic anywhere below unwinds through here and stops
        // the current before the process ends.
        output: Box::new(hybrot_cards::ZeroOnDrop::new(
            match replay {
                // Open loop: a replay must never drive a real card.
                Some(_) => hybrot_cards::open_replay_output(&prefix),
                None => hybrot_cards::open_output(settings, &prefix),
            }
            .context("opening the analog output")?,
            inj.output_channel,
        )),
        channel: inj.output_channel,
        na_per_volt: inj.amplifier_na_per_volt,
        published: rt.output::<OutputWrite>(service::INJECT_OUTPUT, Rate::Sparse)?,
        seq: 0,
    };
    // Start from a known state, whatever a previous run left on the card.
    writer.output.write(inj.output_channel, 0.0)?;

    let result = match &settings.control.policy {
        Policy::Passthrough(p) => run_passthrough(
            &mut rt,
            settings,
            p.input_channel,
            &mut planner,
            &mut writer,
            &mut duty,
            replay,
        ),
        _ => match replay {
            None => run_commands(&mut rt, settings, &mut planner, &mut writer, &mut duty),
            Some(clock) => run_commands_replay(
                &mut rt,
                settings,
                &mut planner,
                &mut writer,
                &mut duty,
                clock,
            ),
        },
    };
    let reason = if result.is_ok() {
        WriteReason::Shutdown
    } else {
        WriteReason::Error
    };
    let now = monotonic_ns();
    match planner.force_zero(reason) {
        Some(change) => writer.apply(change, TraceHeader::new(NO_SAMPLE, 0), now, 0, false)?,
        // Already 0 by the plan, but write anyway: the card must end at 0 V.
        None => writer.output.write(inj.output_channel, 0.0)?,
    }
    duty.save_if_changed(&planner, writer.seq);
    rt.publish_health(monotonic_ns())?;
    result
}

/// The time-driven part of every step: pulse ends, watchdog, duty limit,
/// health; returns when the loop must wake next.
fn timed_step(
    rt: &mut StageRuntime,
    planner: &mut OutputPlanner,
    writer: &mut Writer,
    watchdog_ms: f64,
) -> anyhow::Result<Next> {
    let now = monotonic_ns();
    if let Some(change) = planner.tick(now) {
        if change.reason == WriteReason::Watchdog {
            tracing::warn!("no command for {watchdog_ms} ms: output forced to 0");
        }
        writer.apply(change, TraceHeader::new(NO_SAMPLE, 0), now, 0, false)?;
        rt.counters.messages_out += 1;
    }
    let health = rt.health_tick(now)?;
    let wake = planner.next_deadline().map_or(health, |d| d.min(health));
    Ok(Next::WaitUntil(Some(wake)))
}

fn run_commands(
    rt: &mut StageRuntime,
    settings: &Settings,
    planner: &mut OutputPlanner,
    writer: &mut Writer,
    duty: &mut DutyFile,
) -> anyhow::Result<()> {
    let input = rt.input_from_now::<InjectionCommand>(service::CONTROL_COMMANDS, Rate::Sparse)?;
    // Read for their times only, and not waited on: the loop wakes by the data's
    // own deadline (below), not per block.
    let samples = rt.input_from_now::<SampleBlock>(service::ACQ_SAMPLES, Rate::Samples)?;
    let mut freshness = DataFreshness::new(settings.inject.limits.watchdog_ns);
    let mut last_seq: Option<u64> = None;
    run_loop(settings.inject.wait.into(), &[input.listener()], |_| {
        while let Some(t) = samples.receive_with(|b| b.trace.t_acq_ns)? {
            freshness.note(t);
        }
        while let Some(cmd) = input.receive()? {
            let now = monotonic_ns();
            apply_command(rt, planner, writer, &mut last_seq, &cmd, (now, now))?;
        }
        let now = monotonic_ns();
        if freshness.stale(now) {
            if let Some(change) = planner.force_zero_at(now, WriteReason::DataStopped) {
                tracing::warn!(
                    "no sample for {} ms: the acquisition stopped; output forced to 0",
                    settings.inject.limits.watchdog_ns as f64 / 1e6
                );
                writer.apply(change, TraceHeader::new(NO_SAMPLE, 0), now, 0, false)?;
                rt.counters.messages_out += 1;
            }
        }
        let next = timed_step(
            rt,
            planner,
            writer,
            settings.inject.limits.watchdog_ns as f64 / 1e6,
        )?;
        duty.save_if_changed(planner, writer.seq);
        Ok(match (next, freshness.deadline()) {
            (Next::WaitUntil(Some(wake)), Some(stale_at)) if !freshness.stale(now) => {
                Next::WaitUntil(Some(wake.min(stale_at + 1)))
            }
            (next, _) => next,
        })
    })?;
    Ok(())
}

/// One command, acted on at `now` (the stage's clock), received at `recv_ns`
/// (monotonic, for the trace).
fn apply_command(
    rt: &mut StageRuntime,
    planner: &mut OutputPlanner,
    writer: &mut Writer,
    last_seq: &mut Option<u64>,
    cmd: &InjectionCommand,
    (now, recv_ns): (u64, u64),
) -> anyhow::Result<()> {
    rt.counters.messages_in += 1;
    if let Some(s) = *last_seq {
        rt.counters.drops += cmd.seq.saturating_sub(s + 1);
    }
    *last_seq = Some(cmd.seq);
    let request = match CommandKind::from_u8(cmd.kind) {
        Some(CommandKind::Heartbeat) => Request::Heartbeat,
        Some(CommandKind::Pulse) => Request::Pulse {
            current_na: cmd.current_na,
            duration_ns: cmd.duration_ns,
        },
        Some(CommandKind::Level) => Request::Level {
            current_na: cmd.current_na,
        },
        None => {
            tracing::warn!("unknown command kind {}; ignored", cmd.kind);
            return Ok(());
        }
    };
    if let Some(change) = planner.request(now, request, cmd.cause_onset_sample) {
        writer.apply(change, cmd.trace, recv_ns, cmd.t_acq_onset_ns, false)?;
        rt.counters.messages_out += 1;
    }
    if cmd.cause_onset_sample != NO_SAMPLE {
        rt.counters.last_sample = cmd.cause_onset_sample;
    }
    Ok(())
}

/// Replay: every pulse end, duty limit and watchdog expiry up to `t`, each at
/// its own sample time.
fn catch_up_planner(
    rt: &mut StageRuntime,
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
            rt.counters.messages_out += 1;
        }
        anyhow::Ok(())
    })?;
    Ok(())
}

/// Commands on the sample clock: each acts at its `t_issue_ns`; the clock
/// moves only as far as control's progress (control sends its commands before
/// its progress). The data-stopped check has no meaning on sample time.
fn run_commands_replay(
    rt: &mut StageRuntime,
    settings: &Settings,
    planner: &mut OutputPlanner,
    writer: &mut Writer,
    duty: &mut DutyFile,
    _clock: SampleClock,
) -> anyhow::Result<()> {
    let input = rt.input_from_now::<InjectionCommand>(service::CONTROL_COMMANDS, Rate::Sparse)?;
    let progress: Input<Progress> =
        rt.input_from_now::<Progress>(service::CONTROL_PROGRESS, Rate::Sparse)?;
    let mut last_seq: Option<u64> = None;
    let mut reached: u64 = 0;
    run_loop(
        settings.inject.wait.into(),
        &[input.listener(), progress.listener()],
        |_| {
            let mut upstream = None;
            while let Some(p) = progress.receive()? {
                upstream = Some(p.t_ns);
            }
            while let Some(cmd) = input.receive()? {
                reached = reached.max(cmd.t_issue_ns);
                catch_up_planner(rt, planner, writer, reached)?;
                let recv_ns = monotonic_ns();
                apply_command(rt, planner, writer, &mut last_seq, &cmd, (reached, recv_ns))?;
            }
            if let Some(t) = upstream {
                reached = reached.max(t);
                catch_up_planner(rt, planner, writer, reached)?;
            }
            duty.save_if_changed(planner, writer.seq);
            Ok(Next::WaitUntil(Some(rt.health_tick(monotonic_ns())?)))
        },
    )?;
    Ok(())
}

fn run_passthrough(
    rt: &mut StageRuntime,
    settings: &Settings,
    channel: usize,
    planner: &mut OutputPlanner,
    writer: &mut Writer,
    duty: &mut DutyFile,
    replay: Option<SampleClock>,
) -> anyhow::Result<()> {
    let input = rt.input_from_now::<SampleBlock>(service::ACQ_SAMPLES, Rate::Samples)?;
    let na_per_volt = settings.inject.amplifier_na_per_volt;
    let mut gaps = GapCounter::default();
    run_loop(settings.inject.wait.into(), &[input.listener()], |_| {
        while let Some(block) = input.receive()? {
            // Live the write happens now; a replay's at the block's sample time.
            let recv_ns = monotonic_ns();
            let now = match replay {
                Some(clock) => {
                    let t = clock.time_of(block.last_sample());
                    catch_up_planner(rt, planner, writer, t)?;
                    t
                }
                None => recv_ns,
            };
            rt.counters.messages_in += 1;
            rt.counters.drops += gaps.observe(block.first_sample, block.len() as u64);
            for i in 0..block.len() {
                let sample = block.first_sample + i as u64;
                let request = Request::Level {
                    current_na: block.values[channel][i] * na_per_volt,
                };
                if let Some(change) = planner.request(now, request, sample) {
                    // The write's cause is the sample whose value it copies.
                    let mut trace = block.trace;
                    trace.origin_sample = sample;
                    trace.t_acq_ns = block.t_acq_ns[i];
                    writer.apply(change, trace, recv_ns, 0, true)?;
                    rt.counters.messages_out += 1;
                }
            }
            rt.counters.last_sample = block.last_sample();
        }
        let next = match replay {
            Some(_) => Next::WaitUntil(Some(rt.health_tick(monotonic_ns())?)),
            None => timed_step(
                rt,
                planner,
                writer,
                settings.inject.limits.watchdog_ns as f64 / 1e6,
            )?,
        };
        duty.save_if_changed(planner, writer.seq);
        Ok(next)
    })?;
    Ok(())
}

/// The duty record of this pipeline's injection stage, in `/dev/shm`: saved after
/// every change of the output, reloaded by the next process (a restart).
struct DutyFile {
    file: hybrot_runtime::persist::StateFile,
    /// With `max_duty` 1 there is no duty limit to protect: nothing is saved.
    enabled: bool,
    saved_seq: Option<u64>,
}

impl DutyFile {
    fn new(prefix: &str, enabled: bool) -> Self {
        Self {
            file: hybrot_runtime::persist::StateFile::new(prefix, Stage::Inject, "duty"),
            enabled,
            saved_seq: None,
        }
    }

    fn restore_into(&self, planner: &mut OutputPlanner, now_ns: u64, window_ns: u64) {
        if !self.enabled {
            return;
        }
        let record = match self.file.load() {
            Ok(None) => return,
            Ok(Some(text)) => DutyRecord::from_text(&text),
            Err(_) => None,
        };
        let record = record.unwrap_or_else(|| {
            tracing::warn!(
                "{}: unreadable duty record; assuming the output was on for the last window",
                self.file.path().display()
            );
            DutyRecord::worst_case(now_ns, window_ns)
        });
        if !record.closed.is_empty() || record.open_since.is_some() {
            tracing::info!(
                "took over the duty record of a previous injection stage ({} intervals{})",
                record.closed.len(),
                if record.open_since.is_some() {
                    ", it died with the output on"
                } else {
                    ""
                }
            );
        }
        planner.restore(&record, now_ns);
    }

    /// Saves the record when the output changed since the last save (the write
    /// itself is already done: this never delays current reaching the cell).
    fn save_if_changed(&mut self, planner: &OutputPlanner, writes: u64) {
        if !self.enabled || self.saved_seq == Some(writes) {
            return;
        }
        match self.file.save(&planner.duty_record().to_text()) {
            Ok(()) => self.saved_seq = Some(writes),
            Err(e) => tracing::warn!("saving the duty record {}: {e}", self.file.path().display()),
        }
    }
}
