//! `hybrot-acquire`: samples the card at the configured rate and publishes
//! sample blocks (and a simulated preparation's ground truth).
//!
//! A sampling thread, optionally SCHED_FIFO and pinned, fills a lock-free `rtrb`
//! ring; the main thread pops the ring and publishes blocks over iceoryx2.
//!
//! - Software timing (simulated cards, a Comedi board with `timing = "software"`):
//!   the thread wakes at absolute deadlines (a periodic timerfd on the deadline grid,
//!   falling back to clock_nanosleep TIMER_ABSTIME, finished by a short spin) and
//!   reads every input once. A sample's time is when it was read.
//! - Hardware timing (a Comedi board's streaming command): the board's scan clock
//!   takes the samples; the thread blocks on the device file and stamps each scan
//!   with the time its scan clock gives (`hybrot_cards::ScanClock`), not the time it
//!   was read, so a stalled reader catches up without mis-timing anything. A buffer
//!   overrun stops acquisition with an error: samples are never renumbered.
//!
//! - On demand (`acquire.publish = "on-demand"`, software timing): every tick is
//!   read at its deadline, and the publisher is woken at the ticks the
//!   classifier's wake rule marks (`hybrot/window/wake`, `hybrot_algo::wake`) and
//!   otherwise every `block_max_samples` ticks, so the stages downstream wake for
//!   what decides something and seldom else.
//!
//! Sample indices follow the run's sample clock ([`hybrot_acquire::grid::SampleGrid`], taken over by a
//! restarted acquisition), so they never repeat and a restart leaves a gap of
//! its true length. Opening the card never writes the output: after a restart
//! the injection stage, not acquisition, owns what the neuron receives.
//!
//! Missed deadlines (late scans), ring overflows and card overruns are counted and
//! reported on the health topic, never silent.
//!
//! With `--replay FILE` (started so by `hybrot replay`) a recording takes the
//! card's place ((`replay.rs`)): its samples go out with their recorded indices,
//! paced by `--speed`, and nothing is lost (delivery blocks in a replay).

mod replay;

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use anyhow::Context;
use hybrot_acquire::blocks::BlockCutter;
use hybrot_acquire::grid::saved_grid;
use hybrot_acquire::guard::{
    publish_guard_writes, publish_truth, spawn_output_guard, sync_counters, truth_ring,
};
use hybrot_acquire::sampler::{spawn_sampler, OnDemand, SamplerContext, SamplerStats, Tick};
use hybrot_algo::wake::WakeRule;
use hybrot_cards::Source;
use hybrot_config::{PublishMode, PublisherWait, Settings};
use hybrot_ipc_schema::{
    block_samples_for, service, CardInfo, CardTiming, OutputWrite, SampleBlock, Stage, TruthEvent,
    WakeRuleMsg, MAX_CHANNELS,
};
use hybrot_runtime::clock::monotonic_ns;
use hybrot_runtime::persist::StateFile;
use hybrot_runtime::{signals, Input, Rate, StageRuntime};

/// The stage's command line: every stage's, plus the replay source.
#[derive(Debug, clap::Parser)]
struct AcquireArgs {
    #[command(flatten)]
    stage: hybrot_runtime::StageArgs,
    /// Feed this recording instead of the card (`hybrot replay` passes it).
    #[arg(long)]
    replay: Option<std::path::PathBuf>,
    /// Replay pace: a factor of real time (1 = as recorded) or `max`.
    #[arg(long, default_value = "1")]
    speed: hybrot_runtime::replay::ReplaySpeed,
}

/// Longest the publisher goes without its chores (health, guard writes, truth,
/// the wake rule) while the ring never empties.
const CHORES_NS: u64 = 1_000_000;

/// On demand: the window stage's wake rule, handed to the sampling thread
/// when it differs from the one in force there.
struct WakeRuleFeed {
    input: Input<WakeRuleMsg>,
    to_sampler: rtrb::Producer<WakeRule>,
    in_force: Option<WakeRuleMsg>,
}

impl WakeRuleFeed {
    fn new(input: Input<WakeRuleMsg>, to_sampler: rtrb::Producer<WakeRule>) -> Self {
        Self {
            input,
            to_sampler,
            in_force: None,
        }
    }

    /// Takes what the window stage sent (its rule again every second).
    fn forward(&mut self) -> anyhow::Result<()> {
        while let Some(msg) = self.input.receive()? {
            if self.in_force == Some(msg) {
                continue;
            }
            // Only a rule handed over is in force: a full ring retries with
            // the window stage's next send of the same rule.
            if self.to_sampler.push(msg.rule()).is_ok() {
                self.in_force = Some(msg);
                tracing::info!("wake rule in force: {:?}", msg.rule());
            } else {
                tracing::warn!("wake rule ring full; the rule is handed over at its next send");
            }
        }
        Ok(())
    }
}

fn main() -> anyhow::Result<()> {
    let args = <AcquireArgs as clap::Parser>::parse();
    let settings = args.stage.settings()?;
    match &args.replay {
        Some(file) => replay::run(&settings, file, args.speed),
        None => run(&settings),
    }
}

fn run(settings: &Settings) -> anyhow::Result<()> {
    let mut rt = StageRuntime::start(Stage::Acquire, settings)?;
    let prefix = rt.ipc().prefix().to_string();
    let channels = settings.pipeline.channels.len().min(MAX_CHANNELS);
    let block_max = settings
        .acquire
        .block_max_samples
        .clamp(1, block_samples_for(channels));
    let stats = Arc::new(SamplerStats::default());
    let first_index = Arc::new(AtomicU64::new(0));
    let (truth_sink, mut truth_rx) = truth_ring(Arc::clone(&stats), Arc::clone(&first_index));
    let opened =
        hybrot_cards::open_source(settings, &prefix, truth_sink).context("opening the card")?;
    let mut samples_out = rt.output::<SampleBlock>(service::ACQ_SAMPLES, Rate::Samples)?;
    let mut truth_out = rt.output::<TruthEvent>(service::TRUTH, Rate::Recorded)?;
    let mut card_out = rt.output::<CardInfo>(service::ACQ_CARD, Rate::Sparse)?;
    let (timing, period_ns) = match &opened.source {
        Source::Ticked(_) => (CardTiming::Software, settings.pipeline.sample_period_ns()),
        Source::Streamed(s) => (CardTiming::Hardware, s.scan_period_ns()),
    };
    let guard_events = spawn_output_guard(settings, &prefix, false)?;
    let mut guard_out = rt.output::<OutputWrite>(service::INJECT_OUTPUT, Rate::Sparse)?;
    let description = opened.description.to_string();
    tracing::info!("card: {description}, {} timing", timing.name());
    card_out.send(&CardInfo::new(
        &description,
        timing,
        period_ns,
        &opened.description.conversions,
    ))?;

    let grid_state = StateFile::new(&prefix, Stage::Acquire, "sample_clock");
    let grid = saved_grid(&grid_state, settings.pipeline.sample_period_ns().max(1));
    let (ring_tx, mut ring_rx) = rtrb::RingBuffer::<Tick>::new(settings.acquire.ring_capacity);
    let truth_enabled = settings.acquire.card.publishes_truth();
    let park = settings.acquire.publisher_wait == PublisherWait::Park;
    let publisher_thread = std::thread::current();
    // On demand: the window stage's wake rule (the card's units) goes to the
    // sampling thread through a ring of its own, checked once per wake-up there.
    let on_demand = settings.acquire.publish == PublishMode::OnDemand;
    let (mut rules_feed, rules_rx) = if on_demand {
        let (tx, rx) = rtrb::RingBuffer::<WakeRule>::new(8);
        let input = rt.input::<WakeRuleMsg>(service::WINDOW_WAKE, Rate::Latest)?;
        (Some(WakeRuleFeed::new(input, tx)), Some(rx))
    } else {
        (None, None)
    };
    // The publisher's backstop wake-up while the sampler has handed nothing
    // over: on demand, blocks come every block_max_samples ticks or at a
    // marked tick, so it needs waking far less often than once a tick.
    let park_timeout = std::time::Duration::from_millis(if on_demand { 10 } else { 1 });

    let sampler = {
        let cx = SamplerContext {
            stats: Arc::clone(&stats),
            ring: ring_tx,
            channels,
            // An integral period keeps the deadlines and the kernel timer on one
            // grid (at 10 kHz exactly 100 µs; other rates are off by < 1 ns a tick).
            period_ns: settings.pipeline.sample_period_ns().max(1),
            spin_ns: settings.acquire.spin_ns,
            publish_every: settings.acquire.publish_every.max(1) as u64,
            on_demand: rules_rx.map(|rules| OnDemand {
                rules,
                block_max: block_max as u64,
            }),
            park,
            publisher: publisher_thread.clone(),
            grid,
            grid_state,
            first_index: Arc::clone(&first_index),
        };
        spawn_sampler(opened.source, cx, settings.acquire.realtime)
            .context("spawning the sampling thread")?
    };

    let mut cutter = BlockCutter::default();
    let mut stopping = false;
    let mut next_connect_ns = 0u64;
    let mut next_chores_ns = 0u64;
    loop {
        if !stopping && (signals::termination_requested() || stats.failed.load(Ordering::Relaxed)) {
            stats.stop.store(true, Ordering::Relaxed);
            stopping = true;
            hybrot_runtime::notify::stopping();
        }
        let available = ring_rx.slots();
        if available > 0 {
            let recv_ns = monotonic_ns();
            let take = available.min(block_max);
            let drops = &mut rt.counters.drops;
            let mut published = (0u64, 0u64);
            // Written where the subscribers read it: no block is built and copied.
            samples_out.publish_in_place(|block| {
                let cut = cutter.cut(&mut ring_rx, block, take, channels, recv_ns, drops);
                if cut {
                    published = (block.len as u64, block.last_sample());
                }
                cut
            })?;
            if published.0 > 0 {
                rt.counters.messages_in += published.0;
                rt.counters.messages_out += 1;
                rt.counters.last_sample = published.1;
            }
            // The chores below wait for an empty ring, but not longer than
            // CHORES_NS: a publisher that falls behind (an overloaded core) must
            // still report its health, or it is killed as hung while it works,
            // and still take the wake rule that would relieve it.
            if recv_ns < next_chores_ns {
                continue;
            }
        } else if stopping && sampler.is_finished() {
            break;
        }
        let now = monotonic_ns();
        next_chores_ns = now + CHORES_NS;
        publish_guard_writes(&guard_events, &mut guard_out, settings)?;
        if now >= next_connect_ns {
            guard_out.update_connections();
            card_out.update_connections();
            next_connect_ns = now + 10_000_000;
        }
        sync_counters(&mut rt, &stats);
        rt.health_tick(now)?;
        publish_truth(&mut truth_rx, &mut truth_out, &mut rt, truth_enabled)?;
        if let Some(feed) = &mut rules_feed {
            feed.forward()?;
        }
        if available > 0 {
            continue;
        }
        if park && !stopping {
            // The sampler unparks this thread when a block is ready and when
            // it ends; the timeout is a backstop only (a timed park arms a
            // kernel timer each time).
            std::thread::park_timeout(park_timeout);
        } else {
            std::hint::spin_loop();
        }
    }
    if sampler.join().is_err() {
        tracing::error!("the sampling thread panicked");
    }
    publish_truth(&mut truth_rx, &mut truth_out, &mut rt, truth_enabled)?;
    publish_guard_writes(&guard_events, &mut guard_out, settings)?;
    sync_counters(&mut rt, &stats);
    rt.publish_health(monotonic_ns())?;
    let failed = stats.failed.load(Ordering::Relaxed);
    tracing::info!(
        "acquire stopped at sample {} ({} missed deadlines, {} ring overflows)",
        cutter.next_index().unwrap_or(0),
        rt.counters.missed_deadlines,
        rt.counters.ring_overflows
    );
    if failed {
        anyhow::bail!("the card failed; acquisition stopped");
    }
    Ok(())
}
