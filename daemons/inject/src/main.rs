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
use hybrot_algo::safety::{DataFreshness, OutputPlanner};
use hybrot_config::{Policy, Settings};
use hybrot_inject::apply::{apply_command, catch_up_planner, pass_through, tick, Writer};
use hybrot_inject::duty::DutyFile;
use hybrot_ipc_schema::{
    service, InjectionCommand, OutputWrite, Progress, SampleBlock, Stage, TraceHeader, WriteReason,
    NO_SAMPLE,
};
use hybrot_runtime::{
    monotonic_ns, run_loop, GapCounter, Input, Next, Rate, SampleClock, StageInput, StageRuntime,
};

fn main() -> anyhow::Result<()> {
    let settings = hybrot_runtime::stage_settings()?;
    run(&settings)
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
        // Onset to current over the stage's life, in its health (`hybrot status`).
        reactions: Some(rt.track_latency()),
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
) -> anyhow::Result<Next> {
    let now = monotonic_ns();
    let next = tick(&mut rt.counters, planner, writer, now)?;
    let health = rt.health_tick(now)?;
    Ok(Next::WaitUntil(Some(
        next.map_or(health, |d| d.min(health)),
    )))
}

fn run_commands(
    rt: &mut StageRuntime,
    settings: &Settings,
    planner: &mut OutputPlanner,
    writer: &mut Writer,
    duty: &mut DutyFile,
) -> anyhow::Result<()> {
    let input = StageInput::every(
        rt.input_from_now::<InjectionCommand>(service::CONTROL_COMMANDS, Rate::Sparse)?,
    );
    // Read for their times only, and not waited on: the loop wakes by the data's
    // own deadline (below), not per block.
    let samples = rt.input_from_now::<SampleBlock>(service::ACQ_SAMPLES, Rate::Samples)?;
    let mut freshness = DataFreshness::new(settings.inject.limits.watchdog_ns);
    let mut last_seq: Option<u64> = None;
    run_loop(
        settings.inject.wait.into(),
        &[input.input().doorbell()],
        |_| {
            while let Some(t) = samples.receive_with(|b| b.trace.t_acq_ns)? {
                freshness.note(t);
            }
            input.for_each_new(&mut rt.counters, |cmd, arrival, counters| {
                let now = arrival.recv_ns;
                apply_command(counters, planner, writer, &mut last_seq, cmd, (now, now))
            })?;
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
            let next = timed_step(rt, planner, writer)?;
            duty.save_if_changed(planner, writer.seq);
            Ok(match (next, freshness.deadline()) {
                (Next::WaitUntil(Some(wake)), Some(stale_at)) if !freshness.stale(now) => {
                    Next::WaitUntil(Some(wake.min(stale_at + 1)))
                }
                (next, _) => next,
            })
        },
    )?;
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
    let input = StageInput::every(
        rt.input_from_now::<InjectionCommand>(service::CONTROL_COMMANDS, Rate::Sparse)?,
    );
    let progress: Input<Progress> =
        rt.input_from_now::<Progress>(service::CONTROL_PROGRESS, Rate::Sparse)?;
    let mut last_seq: Option<u64> = None;
    let mut reached: u64 = 0;
    run_loop(
        settings.inject.wait.into(),
        &[input.input().doorbell(), progress.doorbell()],
        |_| {
            let mut upstream = None;
            while let Some(p) = progress.receive()? {
                upstream = Some(p.t_ns);
            }
            input.for_each_new(&mut rt.counters, |cmd, arrival, counters| {
                reached = reached.max(cmd.t_issue_ns);
                catch_up_planner(counters, planner, writer, reached)?;
                let at = (reached, arrival.recv_ns);
                apply_command(counters, planner, writer, &mut last_seq, cmd, at)
            })?;
            if let Some(t) = upstream {
                reached = reached.max(t);
                catch_up_planner(&mut rt.counters, planner, writer, reached)?;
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
    let input =
        StageInput::every(rt.input_from_now::<SampleBlock>(service::ACQ_SAMPLES, Rate::Samples)?);
    let na_per_volt = settings.inject.amplifier_na_per_volt;
    let mut gaps = GapCounter::default();
    run_loop(
        settings.inject.wait.into(),
        &[input.input().doorbell()],
        |_| {
            input.for_each_new(&mut rt.counters, |block, arrival, counters| {
                // Live the write happens now; a replay's at the block's sample time.
                let now = match replay {
                    Some(clock) => {
                        let t = clock.time_of(block.last_sample());
                        catch_up_planner(counters, planner, writer, t)?;
                        t
                    }
                    None => arrival.recv_ns,
                };
                counters.drops += gaps.observe(block.first_sample, block.len() as u64);
                let at = (now, arrival.recv_ns);
                pass_through(counters, planner, writer, block, channel, na_per_volt, at)
            })?;
            let next = match replay {
                Some(_) => Next::WaitUntil(Some(rt.health_tick(monotonic_ns())?)),
                None => timed_step(rt, planner, writer)?,
            };
            duty.save_if_changed(planner, writer.seq);
            Ok(next)
        },
    )?;
    Ok(())
}
