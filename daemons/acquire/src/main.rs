//! `hybrot-acquire`: samples the card at the configured rate and publishes
//! sample blocks (and a synthetic card's ground truth).
//!
//! A sampling thread, optionally SCHED_FIFO and pinned, wakes at absolute
//! deadlines (a periodic timerfd on the absolute deadline grid, falling back
//! to clock_nanosleep TIMER_ABSTIME, finished by a short spin), reads
//! every input and pushes the sample into a lock-free `rtrb` ring. The main
//! thread pops the ring and publishes blocks over iceoryx2. Missed deadlines
//! and ring overflows are counted and reported, never silent.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;

use anyhow::Context;
use hybrot_algo::synthetic::TruthRecord;
use hybrot_config::{Card as CardSettings, PublisherWait, Settings};
use hybrot_ipc_schema::{
    service, SampleBlock, Stage, TraceHeader, TruthEvent, TruthKind, MAX_BLOCK_SAMPLES,
    MAX_CHANNELS,
};
use hybrot_runtime::clock::{
    monotonic_ns, sleep_until, spin_until, tighten_timer_slack, PeriodicTimer,
};
use hybrot_runtime::{card, realtime, signals, Rate, StageRuntime};

/// One tick of every input.
#[derive(Debug, Clone, Copy)]
struct Tick {
    index: u64,
    t_acq_ns: u64,
    values: [f32; MAX_CHANNELS],
}

/// Counters the sampling thread shares with the publisher.
#[derive(Debug, Default)]
struct SamplerStats {
    stop: AtomicBool,
    missed_deadlines: AtomicU64,
    ring_overflows: AtomicU64,
    truth_overflows: AtomicU64,
    failed: AtomicBool,
}

fn main() -> anyhow::Result<()> {
    let settings = hybrot_runtime::stage_settings()?;
    run(&settings)
}

fn run(settings: &Settings) -> anyhow::Result<()> {
    let mut rt = StageRuntime::start(Stage::Acquire, settings)?;
    let prefix = rt.ipc().prefix().to_string();
    let channels = settings.pipeline.channels.len().min(MAX_CHANNELS);
    let block_max = settings
        .acquire
        .block_max_samples
        .clamp(1, MAX_BLOCK_SAMPLES);
    let mut card = card::open_card(settings, &prefix).context("opening the card")?;
    let mut samples_out = rt.output::<SampleBlock>(service::ACQ_SAMPLES, Rate::Stream)?;
    let mut truth_out = rt.output::<TruthEvent>(service::TRUTH, Rate::Stream)?;

    let (mut ring_tx, mut ring_rx) = rtrb::RingBuffer::<Tick>::new(settings.acquire.ring_capacity);
    let (mut truth_tx, mut truth_rx) = rtrb::RingBuffer::<TruthRecord>::new(16_384);
    let stats = Arc::new(SamplerStats::default());
    let truth_enabled =
        matches!(&settings.acquire.card, CardSettings::Synthetic(s) if s.publish_truth);
    let park = settings.acquire.publisher_wait == PublisherWait::Park;
    let publisher_thread = std::thread::current();

    let sampler = {
        let stats = Arc::clone(&stats);
        let realtime_settings = settings.acquire.realtime;
        // An integral period keeps the deadlines and the kernel timer on one
        // grid (at 10 kHz exactly 100 µs; other rates are off by < 1 ns a tick).
        let period_ns = (1e9 / settings.pipeline.sample_rate_hz).round().max(1.0) as u64;
        let spin_ns = settings.acquire.spin_ns;
        std::thread::Builder::new()
            .name("hybrot-sampler".into())
            .spawn(move || {
                let granted = realtime::apply_to_current_thread(&realtime_settings, "sampler");
                tracing::info!("sampler thread: {granted:?}");
                tighten_timer_slack();
                let start = monotonic_ns() + 1_000_000;
                let timer = match PeriodicTimer::new(start - spin_ns, period_ns) {
                    Ok(t) => Some(t),
                    Err(e) => {
                        tracing::warn!("no periodic timer ({e}); pacing with clock_nanosleep");
                        None
                    }
                };
                let mut values = [0.0f32; MAX_CHANNELS];
                let mut index: u64 = 0;
                let mut on_truth = |t: TruthRecord| {
                    if truth_tx.push(t).is_err() {
                        stats.truth_overflows.fetch_add(1, Ordering::Relaxed);
                    }
                };
                while !stats.stop.load(Ordering::Relaxed) {
                    let deadline = start + index * period_ns;
                    // Sleep most of the way, spin the rest: the wake-up jitter
                    // lands inside the spin, not on the sample. The timer
                    // expires spin_ns before every deadline; after a stall its
                    // backlog is consumed until the current deadline is near.
                    while monotonic_ns() + spin_ns < deadline {
                        match &timer {
                            Some(t) => {
                                if t.wait().is_err() {
                                    sleep_until(deadline - spin_ns);
                                }
                            }
                            None => sleep_until(deadline - spin_ns),
                        }
                    }
                    spin_until(deadline);
                    if let Err(e) = card.read(&mut values[..channels], &mut on_truth) {
                        tracing::error!("card read failed: {e}");
                        stats.failed.store(true, Ordering::Relaxed);
                        break;
                    }
                    let t_acq_ns = monotonic_ns();
                    if t_acq_ns > deadline + period_ns {
                        stats.missed_deadlines.fetch_add(1, Ordering::Relaxed);
                    }
                    let tick = Tick {
                        index,
                        t_acq_ns,
                        values,
                    };
                    if ring_tx.push(tick).is_err() {
                        stats.ring_overflows.fetch_add(1, Ordering::Relaxed);
                    }
                    index += 1;
                    if park {
                        publisher_thread.unpark();
                    }
                }
                // The publisher may be parked: let it see that we are done.
                publisher_thread.unpark();
            })
            .context("spawning the sampling thread")?
    };

    let mut block = SampleBlock {
        channel_count: channels as u32,
        ..SampleBlock::default()
    };
    let mut next_index: u64 = 0;
    let mut stopping = false;
    loop {
        if !stopping && (signals::termination_requested() || stats.failed.load(Ordering::Relaxed)) {
            stats.stop.store(true, Ordering::Relaxed);
            stopping = true;
        }
        let available = ring_rx.slots();
        if available == 0 {
            if stopping && sampler.is_finished() {
                break;
            }
            let now = monotonic_ns();
            sync_counters(&mut rt, &stats);
            rt.health_tick(now)?;
            publish_truth(&mut truth_rx, &mut truth_out, &mut rt, truth_enabled)?;
            if park && !stopping {
                // No timeout: the sampler unparks at every tick and when it
                // ends, and a timed park would arm a kernel timer each time
                // (which delays whatever runs next on this core).
                std::thread::park_timeout(std::time::Duration::from_millis(1));
            } else {
                std::hint::spin_loop();
            }
            continue;
        }
        let recv_ns = monotonic_ns();
        block.len = 0;
        let take = available.min(block_max);
        for _ in 0..take {
            let Some(tick) = ring_rx.peek().ok().copied() else {
                break;
            };
            // A block holds consecutive samples only; a gap (ring overflow) starts a new one.
            if block.len > 0 && tick.index != block.first_sample + block.len as u64 {
                break;
            }
            let _ = ring_rx.pop();
            if tick.index != next_index {
                rt.counters.drops += tick.index.saturating_sub(next_index);
            }
            next_index = tick.index + 1;
            let i = block.len as usize;
            if i == 0 {
                block.first_sample = tick.index;
            }
            block.t_acq_ns[i] = tick.t_acq_ns;
            for c in 0..channels {
                block.values[c][i] = tick.values[c];
            }
            block.len += 1;
        }
        let last = block.len() - 1;
        block.trace = TraceHeader::new(block.first_sample + last as u64, block.t_acq_ns[last]);
        block
            .trace
            .push_stamp(Stage::Acquire, recv_ns, monotonic_ns());
        samples_out.send(&block)?;
        rt.counters.messages_in += block.len as u64;
        rt.counters.messages_out += 1;
        rt.counters.last_sample = block.last_sample();
    }
    if sampler.join().is_err() {
        tracing::error!("the sampling thread panicked");
    }
    publish_truth(&mut truth_rx, &mut truth_out, &mut rt, truth_enabled)?;
    sync_counters(&mut rt, &stats);
    rt.publish_health(monotonic_ns())?;
    let failed = stats.failed.load(Ordering::Relaxed);
    tracing::info!(
        "acquire stopped after {} samples ({} missed deadlines, {} ring overflows)",
        next_index,
        rt.counters.missed_deadlines,
        rt.counters.ring_overflows
    );
    if failed {
        anyhow::bail!("the card failed; acquisition stopped");
    }
    Ok(())
}

fn sync_counters(rt: &mut StageRuntime, stats: &SamplerStats) {
    rt.counters.missed_deadlines = stats.missed_deadlines.load(Ordering::Relaxed);
    rt.counters.ring_overflows = stats.ring_overflows.load(Ordering::Relaxed)
        + stats.truth_overflows.load(Ordering::Relaxed);
}

fn publish_truth(
    rx: &mut rtrb::Consumer<TruthRecord>,
    out: &mut hybrot_runtime::Output<TruthEvent>,
    rt: &mut StageRuntime,
    enabled: bool,
) -> anyhow::Result<()> {
    while let Ok(t) = rx.pop() {
        if !enabled {
            continue;
        }
        let event = match t {
            TruthRecord::Spike { neuron, sample } => TruthEvent {
                kind: TruthKind::Spike as u8,
                neuron: neuron.as_u8(),
                _reserved: [0; 6],
                sample,
                offset_sample: sample,
            },
            TruthRecord::Burst {
                neuron,
                onset_sample,
                offset_sample,
            } => TruthEvent {
                kind: TruthKind::Burst as u8,
                neuron: neuron.as_u8(),
                _reserved: [0; 6],
                sample: onset_sample,
                offset_sample,
            },
        };
        out.send(&event)?;
        rt.counters.messages_out += 1;
    }
    Ok(())
}
