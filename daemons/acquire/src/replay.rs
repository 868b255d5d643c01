//! The replay source: a recording in place of the card.
//!
//! The samples go out in blocks of consecutive recorded indices, each block
//! stamped with the time it was emitted (so the output recording's
//! `/acq/samples` span measures the replay's throughput), paced by the speed:
//! as recorded, N× faster, or `max` (as fast as the pipeline takes them; a
//! replay's delivery blocks, so a slow stage slows the source, never loses).
//! The recording's ground truth goes out once its samples have. When the last
//! block is out the stage exits, and `hybrot replay` stops the others in
//! order, each first handling what is queued.

use std::path::Path;

use anyhow::Context;
use hybrot_cards::replay::ReplaySource;
use hybrot_config::Settings;
use hybrot_ipc_schema::{
    block_samples_for, service, CardInfo, CardTiming, OutputWrite, SampleBlock, Stage, TraceHeader,
    TruthEvent, MAX_CHANNELS,
};
use hybrot_runtime::clock::sleep_until;
use hybrot_runtime::replay::ReplaySpeed;
use hybrot_runtime::{monotonic_ns, signals, Rate, StageRuntime};

pub fn run(settings: &Settings, file: &Path, speed: ReplaySpeed) -> anyhow::Result<()> {
    let mut rt = StageRuntime::start(Stage::Acquire, settings)?;
    let clock = hybrot_runtime::replay_clock().context(
        "a replay source runs only under `hybrot replay` (HYBROT_REPLAY is not set), \
         whose stages run on the sample clock",
    )?;
    let prefix = rt.ipc().prefix().to_string();
    let channels = settings.pipeline.channels.len().min(MAX_CHANNELS);
    let block_max = settings
        .acquire
        .block_max_samples
        .clamp(1, block_samples_for(channels));
    let mut source = ReplaySource::open(
        file,
        &settings.pipeline.channels[..channels],
        settings.pipeline.sample_rate_hz,
    )
    .with_context(|| format!("replaying {}", file.display()))?;
    for d in source.damage() {
        tracing::warn!("{d}");
    }
    let mut samples_out = rt.output::<SampleBlock>(service::ACQ_SAMPLES, Rate::Samples)?;
    let mut truth_out = rt.output::<TruthEvent>(service::TRUTH, Rate::Recorded)?;
    let mut card_out = rt.output::<CardInfo>(service::ACQ_CARD, Rate::Sparse)?;
    let guard_events = hybrot_acquire::guard::spawn_output_guard(settings, &prefix, true)?;
    let mut guard_out = rt.output::<OutputWrite>(service::INJECT_OUTPUT, Rate::Sparse)?;
    let description = format!("replay {}", file.display());
    card_out.send(&CardInfo::new(
        &description,
        CardTiming::Software,
        clock.period_ns,
        &source.conversions(),
    ))?;
    tracing::info!("replaying {} at speed {speed}", file.display());

    let start_ns = monotonic_ns();
    let mut next_connect_ns = 0u64;
    // At `max` the blocking sends hold the stop signals back for a millisecond of
    // blocks at a time (one mask change each way), not per block: a signal that
    // arrives meanwhile is taken when the guard is renewed, before the next block.
    let batch_signals = matches!(speed, ReplaySpeed::Max);
    let mut held: Option<signals::Deferred> = None;
    let mut held_until_ns = 0u64;
    while let Some(span) = source.next_block(block_max)? {
        if batch_signals {
            let now = monotonic_ns();
            if now >= held_until_ns {
                drop(held.take());
                held = Some(signals::Deferred::new());
                held_until_ns = now + 1_000_000;
            }
        }
        if signals::termination_requested() {
            tracing::warn!("replay stopped after {} samples", source.emitted());
            break;
        }
        let last_sample = span.last_sample();
        if let Some(due) = speed.due_ns(start_ns, clock.time_of(last_sample)) {
            sleep_until(due);
        }
        let emitted_ns = monotonic_ns();
        let src = &source;
        // A subscriber that joined since the last block gets the card's message
        // (its history) before this block: the recorder names the card in
        // `/run/info` once samples arrive, and a replay publishes its first
        // blocks at once (not a hot path: a replay runs on the sample clock).
        card_out.update_connections();
        samples_out.publish_in_place(|block| {
            block.first_sample = span.first_sample;
            block.len = span.len as u32;
            block.channel_count = channels as u32;
            block.t_acq_ns[..span.len].fill(emitted_ns);
            for c in 0..channels {
                block.column_mut(c)[..span.len].copy_from_slice(src.values(c));
            }
            block.trace = TraceHeader::new(last_sample, emitted_ns);
            block
                .trace
                .push_stamp(Stage::Acquire, emitted_ns, monotonic_ns());
            true
        })?;
        rt.counters.messages_in += span.len as u64;
        rt.counters.messages_out += 1;
        rt.counters.last_sample = last_sample;
        for t in source.truth_until(last_sample) {
            truth_out.send(&hybrot_acquire::guard::truth_event(t))?;
            rt.counters.messages_out += 1;
        }
        let now = monotonic_ns();
        if now >= next_connect_ns {
            guard_out.update_connections();
            card_out.update_connections();
            next_connect_ns = now + 10_000_000;
        }
        hybrot_acquire::guard::publish_guard_writes(&guard_events, &mut guard_out, settings)?;
        rt.health_tick(now)?;
    }
    drop(held);
    rt.publish_health(monotonic_ns())?;
    tracing::info!(
        "replay done: {} samples in {:.3} s",
        source.emitted(),
        (monotonic_ns() - start_ns) as f64 / 1e9
    );
    Ok(())
}
