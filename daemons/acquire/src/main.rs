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
//! Sample indices follow the run's sample clock ([`SampleGrid`], taken over by a
//! restarted acquisition), so they never repeat and a restart leaves a gap of
//! its true length. Opening the card never writes the output: after a restart
//! the injection stage, not acquisition, owns what the neuron receives.
//!
//! Missed deadlines (late scans), ring overflows and card overruns are counted and
//! reported on the health topic, never silent.
//!
//! With `--replay FILE` (started so by `hybrot replay`) a recording takes the
//! card's place ([`replay`]): its samples go out with their recorded indices,
//! paced by `--speed`, and nothing is lost (delivery blocks in a replay).

mod replay;

use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU64, Ordering};
use std::sync::Arc;

use anyhow::Context;
use hybrot_algo::synthetic::TruthRecord;
use hybrot_cards::{
    CardError, ComediError, ScanBlock, ScanClock, Source, StreamedSource, TickedSource,
};
use hybrot_config::{PublisherWait, Settings};
use hybrot_ipc_schema::{
    service, CardInfo, CardTiming, OutputWrite, SampleBlock, Stage, TraceHeader, TruthEvent,
    TruthKind, WriteReason, MAX_BLOCK_SAMPLES, MAX_CHANNELS, NO_SAMPLE,
};
use hybrot_runtime::clock::{
    monotonic_ns, sleep_until, spin_until, tighten_timer_slack, PeriodicTimer,
};
use hybrot_runtime::persist::StateFile;
use hybrot_runtime::{liveness, realtime, signals, Rate, StageRuntime};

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
    card_overruns: AtomicU64,
    clock_drift_ppb: AtomicI64,
    failed: AtomicBool,
}

/// Longest a hardware-timed read waits before the thread looks at its stop flag.
const READ_TIMEOUT_MS: i32 = 100;
/// A hardware-timed stream that delivers nothing for this long has stopped.
const SILENT_STREAM_NS: u64 = 2_000_000_000;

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

fn main() -> anyhow::Result<()> {
    let args = <AcquireArgs as clap::Parser>::parse();
    let settings = args.stage.settings()?;
    match &args.replay {
        Some(file) => replay::run(&settings, file, args.speed),
        None => run(&settings),
    }
}

/// The pipeline's sample clock: sample `i` is due at `origin_ns + i * period_ns`.
/// Saved by the first acquisition process of a run and taken over by a restarted
/// one, so indices go on growing with the time elapsed: none is reused, and the
/// samples missed while acquisition was down show as a gap of their true length.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct SampleGrid {
    origin_ns: u64,
    period_ns: u64,
}

impl SampleGrid {
    fn to_text(self) -> String {
        format!(
            "origin_ns {} period_ns {}\n",
            self.origin_ns, self.period_ns
        )
    }

    fn parse(text: &str) -> Option<Self> {
        let f: Vec<&str> = text.split_whitespace().collect();
        let ["origin_ns", o, "period_ns", p] = f.as_slice() else {
            return None;
        };
        let grid = Self {
            origin_ns: o.parse().ok()?,
            period_ns: p.parse().ok()?,
        };
        (grid.period_ns > 0).then_some(grid)
    }

    /// The first index whose time is at or after `now_ns`.
    fn first_index_from(self, now_ns: u64) -> u64 {
        now_ns
            .saturating_sub(self.origin_ns)
            .div_ceil(self.period_ns)
    }

    fn time_of(self, index: u64) -> u64 {
        self.origin_ns + index * self.period_ns
    }
}

/// The saved grid when this is a restart (and the period has not changed);
/// `None` on a run's first start, whose sampler then anchors a new grid at its
/// first sample ([`anchor_grid`]).
fn saved_grid(state: &StateFile, period_ns: u64) -> Option<SampleGrid> {
    match state.take_over(SampleGrid::parse) {
        Some(g) if g.period_ns == period_ns => {
            tracing::info!(
                "took over the sample clock of the previous acquisition: indices continue from {}",
                g.first_index_from(monotonic_ns())
            );
            Some(g)
        }
        Some(_) => {
            tracing::warn!("the saved sample clock has another period; starting a new one");
            None
        }
        None => None,
    }
}

/// The grid and the first index of this process: the saved grid's index of
/// `first_ns`, or a new grid whose index 0 is at `first_ns` (saved for a restart).
fn anchor_grid(cx: &SamplerContext, first_ns: u64) -> (SampleGrid, u64) {
    let (grid, first) = match cx.grid {
        Some(g) => (g, g.first_index_from(first_ns)),
        None => {
            let g = SampleGrid {
                origin_ns: first_ns,
                period_ns: cx.period_ns,
            };
            cx.grid_state.save_or_warn(&g.to_text());
            (g, 0)
        }
    };
    cx.first_index.store(first, Ordering::Relaxed);
    (grid, first)
}

/// What the sampling thread needs besides the card.
struct SamplerContext {
    stats: Arc<SamplerStats>,
    ring: rtrb::Producer<Tick>,
    channels: usize,
    period_ns: u64,
    spin_ns: u64,
    /// Ticks per publisher wake-up (software timing).
    publish_every: u64,
    park: bool,
    publisher: std::thread::Thread,
    /// The run's grid when this process is a restart.
    grid: Option<SampleGrid>,
    grid_state: StateFile,
    /// The index of the first sample this process takes (0 on a run's first
    /// start); the truth sink adds it to the card's own sample counts.
    first_index: Arc<AtomicU64>,
}

impl SamplerContext {
    fn push(&mut self, tick: Tick) {
        if self.ring.push(tick).is_err() {
            self.stats.ring_overflows.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn wake_publisher(&self) {
        if self.park {
            self.publisher.unpark();
        }
    }

    fn fail(&self, e: &CardError) {
        tracing::error!("card read failed: {e}");
        if matches!(
            e,
            CardError::Comedi(ComediError::Overrun { .. } | ComediError::StreamEnded { .. })
        ) {
            self.stats.card_overruns.fetch_add(1, Ordering::Relaxed);
        }
        self.stats.failed.store(true, Ordering::Relaxed);
    }
}

/// Software timing: one read of every input per deadline.
fn sample_on_deadlines(card: &mut dyn TickedSource, cx: &mut SamplerContext) {
    let (period_ns, spin_ns) = (cx.period_ns, cx.spin_ns);
    // The first deadline at least 1 ms ahead, on the run's grid.
    let (grid, first) = anchor_grid(cx, monotonic_ns() + 1_000_000);
    let start = grid.time_of(first);
    let timer = match PeriodicTimer::new(start - spin_ns, period_ns) {
        Ok(t) => Some(t),
        Err(e) => {
            tracing::warn!("no periodic timer ({e}); pacing with clock_nanosleep");
            None
        }
    };
    let mut values = [0.0f32; MAX_CHANNELS];
    let mut taken: u64 = 0;
    while !cx.stats.stop.load(Ordering::Relaxed) {
        let deadline = start + taken * period_ns;
        let index = first + taken;
        // Sleep most of the way, spin the rest: the wake-up jitter lands inside the
        // spin, not on the sample. The timer expires spin_ns before every deadline;
        // after a stall its backlog is consumed until the current deadline is near.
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
        if let Err(e) = card.read_tick(&mut values[..cx.channels]) {
            cx.fail(&e);
            break;
        }
        let t_acq_ns = monotonic_ns();
        if t_acq_ns > deadline + period_ns {
            cx.stats.missed_deadlines.fetch_add(1, Ordering::Relaxed);
        }
        cx.push(Tick {
            index,
            t_acq_ns,
            values,
        });
        taken += 1;
        // Each wake-up of the publisher costs a context switch here and one
        // per stage downstream (the whole chain runs per block): waking every
        // n-th tick divides that by n, for at most n - 1 periods of delay.
        if taken.is_multiple_of(cx.publish_every) {
            cx.wake_publisher();
        }
    }
}

/// Hardware timing: the card's scan clock takes the samples; each scan keeps its
/// hardware index and the time its scan clock gives.
fn sample_from_stream(card: &mut dyn StreamedSource, cx: &mut SamplerContext) {
    // The board counts scans from 0 at its start: they take the run's index of
    // that moment, so a restarted acquisition continues the numbering.
    let (_, base) = anchor_grid(cx, monotonic_ns());
    if let Err(e) = card.start() {
        cx.fail(&e);
        return;
    }
    let period_ns = card.scan_period_ns();
    // Re-measure the scan clock's rate every second of scans.
    let mut clock = ScanClock::new(period_ns, (1_000_000_000 / period_ns.max(1)).max(1));
    let mut block = ScanBlock::default();
    let mut last_data_ns = monotonic_ns();
    while !cx.stats.stop.load(Ordering::Relaxed) {
        block.clear();
        let n = match card.read_scans(&mut block, READ_TIMEOUT_MS) {
            Ok(n) => n,
            Err(e) => {
                cx.fail(&e);
                break;
            }
        };
        let arrival_ns = monotonic_ns();
        let Some(newest) = block.last_index() else {
            if arrival_ns.saturating_sub(last_data_ns) > SILENT_STREAM_NS {
                tracing::error!("the card delivered no scan for 2 s; acquisition stops");
                cx.stats.failed.store(true, Ordering::Relaxed);
                break;
            }
            continue;
        };
        last_data_ns = arrival_ns;
        clock.observe(newest, n, arrival_ns);
        for (i, row) in block.values[..block.len].iter().enumerate() {
            let scan = block.first_index + i as u64;
            // A scan row has the tick's layout: channels past `cx.channels` are
            // never read.
            cx.push(Tick {
                index: base + scan,
                t_acq_ns: clock.stamp(scan),
                values: *row,
            });
        }
        cx.stats
            .missed_deadlines
            .store(clock.late_scans(), Ordering::Relaxed);
        cx.stats.clock_drift_ppb.store(
            (clock.drift_ppm() * 1000.0).round() as i64,
            Ordering::Relaxed,
        );
        cx.wake_publisher();
    }
    card.stop();
    tracing::info!(
        "scan clock: drift {:.2} ppm, {} re-anchorings, {} late scans, longest delay {:.1} ms",
        clock.drift_ppm(),
        clock.reanchors(),
        clock.late_scans(),
        clock.max_delay_ns() as f64 / 1e6
    );
}

fn run(settings: &Settings) -> anyhow::Result<()> {
    let mut rt = StageRuntime::start(Stage::Acquire, settings)?;
    let prefix = rt.ipc().prefix().to_string();
    let channels = settings.pipeline.channels.len().min(MAX_CHANNELS);
    let block_max = settings
        .acquire
        .block_max_samples
        .clamp(1, MAX_BLOCK_SAMPLES);
    let (mut truth_tx, mut truth_rx) = rtrb::RingBuffer::<TruthRecord>::new(16_384);
    let stats = Arc::new(SamplerStats::default());
    let first_index = Arc::new(AtomicU64::new(0));
    let truth_sink = {
        let stats = Arc::clone(&stats);
        let first_index = Arc::clone(&first_index);
        Box::new(move |t: TruthRecord| {
            let base = first_index.load(Ordering::Relaxed);
            if truth_tx.push(t.shifted(base)).is_err() {
                stats.truth_overflows.fetch_add(1, Ordering::Relaxed);
            }
        })
    };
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
    card_out.send(&CardInfo::new(&description, timing, period_ns))?;

    let grid_state = StateFile::new(&prefix, Stage::Acquire, "sample_clock");
    let grid = saved_grid(&grid_state, settings.pipeline.sample_period_ns().max(1));
    let (ring_tx, mut ring_rx) = rtrb::RingBuffer::<Tick>::new(settings.acquire.ring_capacity);
    let truth_enabled = settings.acquire.card.publishes_truth();
    let park = settings.acquire.publisher_wait == PublisherWait::Park;
    let publisher_thread = std::thread::current();

    let sampler = {
        let mut cx = SamplerContext {
            stats: Arc::clone(&stats),
            ring: ring_tx,
            channels,
            // An integral period keeps the deadlines and the kernel timer on one
            // grid (at 10 kHz exactly 100 µs; other rates are off by < 1 ns a tick).
            period_ns: settings.pipeline.sample_period_ns().max(1),
            spin_ns: settings.acquire.spin_ns,
            publish_every: settings.acquire.publish_every.max(1) as u64,
            park,
            publisher: publisher_thread.clone(),
            grid,
            grid_state,
            first_index: Arc::clone(&first_index),
        };
        let realtime_settings = settings.acquire.realtime;
        let mut source = opened.source;
        std::thread::Builder::new()
            .name("hybrot-sampler".into())
            .spawn(move || {
                let granted = realtime::apply_to_current_thread(&realtime_settings, "sampler");
                tracing::info!("sampler thread: {granted:?}");
                tighten_timer_slack();
                match &mut source {
                    Source::Ticked(card) => sample_on_deadlines(card.as_mut(), &mut cx),
                    Source::Streamed(card) => sample_from_stream(card.as_mut(), &mut cx),
                }
                // The publisher may be parked: let it see that we are done.
                cx.publisher.unpark();
            })
            .context("spawning the sampling thread")?
    };

    let mut next_index: Option<u64> = None;
    let mut stopping = false;
    let mut next_connect_ns = 0u64;
    loop {
        if !stopping && (signals::termination_requested() || stats.failed.load(Ordering::Relaxed)) {
            stats.stop.store(true, Ordering::Relaxed);
            stopping = true;
            hybrot_runtime::notify::stopping();
        }
        let available = ring_rx.slots();
        if available == 0 {
            if stopping && sampler.is_finished() {
                break;
            }
            let now = monotonic_ns();
            publish_guard_writes(&guard_events, &mut guard_out, settings)?;
            if now >= next_connect_ns {
                guard_out.update_connections();
                card_out.update_connections();
                next_connect_ns = now + 10_000_000;
            }
            sync_counters(&mut rt, &stats);
            rt.health_tick(now)?;
            publish_truth(&mut truth_rx, &mut truth_out, &mut rt, truth_enabled)?;
            if park && !stopping {
                // The sampler unparks this thread at every tick and when it
                // ends; the 1 ms timeout is a backstop only (a timed park arms
                // a kernel timer each time, a cost paid at most once a tick).
                std::thread::park_timeout(std::time::Duration::from_millis(1));
            } else {
                std::hint::spin_loop();
            }
            continue;
        }
        let recv_ns = monotonic_ns();
        let take = available.min(block_max);
        let drops = &mut rt.counters.drops;
        let mut published = (0u64, 0u64);
        // Written where the subscribers read it: no block is built and copied.
        samples_out.publish_in_place(|block| {
            block.len = 0;
            block.channel_count = channels as u32;
            for _ in 0..take {
                let Some(tick) = ring_rx.peek().ok().copied() else {
                    break;
                };
                // A block holds consecutive samples only; a gap (ring overflow) starts a new one.
                if block.len > 0 && tick.index != block.first_sample + block.len as u64 {
                    break;
                }
                let _ = ring_rx.pop();
                if let Some(expected) = next_index {
                    *drops += tick.index.saturating_sub(expected);
                }
                next_index = Some(tick.index + 1);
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
            let Some(last) = block.len().checked_sub(1) else {
                return false;
            };
            block.trace = TraceHeader::new(block.first_sample + last as u64, block.t_acq_ns[last]);
            block
                .trace
                .push_stamp(Stage::Acquire, recv_ns, monotonic_ns());
            published = (block.len as u64, block.last_sample());
            true
        })?;
        if published.0 > 0 {
            rt.counters.messages_in += published.0;
            rt.counters.messages_out += 1;
            rt.counters.last_sample = published.1;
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
        next_index.unwrap_or(0),
        rt.counters.missed_deadlines,
        rt.counters.ring_overflows
    );
    if failed {
        anyhow::bail!("the card failed; acquisition stopped");
    }
    Ok(())
}

/// The output guard: a thread that waits, on the injection stage's lock, for that
/// stage to die, and then sets the output to 0 V from here (a dead process cannot,
/// and a DAC holds its last value). Its writes come back as times, which the main
/// thread publishes on `/inject/output` with reason "guard". In normal operation it
/// never writes: the supervisor stops acquisition before injection.
fn spawn_output_guard(
    settings: &Settings,
    prefix: &str,
    replaying: bool,
) -> anyhow::Result<crossbeam_channel::Receiver<u64>> {
    let mut output = if replaying {
        hybrot_cards::open_replay_output(prefix)
    } else {
        hybrot_cards::open_output(settings, prefix)
    }
    .context("opening the analog output for the guard")?;
    let channel = settings.inject.output_channel;
    let (tx, rx) = crossbeam_channel::bounded::<u64>(64);
    let prefix = prefix.to_string();
    std::thread::Builder::new()
        .name("hybrot-guard".into())
        .spawn(move || {
            hybrot_cards::guard_output(
                output.as_mut(),
                channel,
                || liveness::is_alive(&prefix, Stage::Inject).unwrap_or(false),
                || {
                    if let Err(e) = liveness::wait_for_death(&prefix, Stage::Inject) {
                        tracing::error!("output guard: {e}");
                    }
                },
                || !signals::termination_requested(),
                monotonic_ns,
                |zeroed| match zeroed {
                    Ok(t) => {
                        tracing::warn!("hybrot-inject died: the guard set the output to 0 V");
                        let _ = tx.try_send(t);
                    }
                    Err(e) => tracing::error!("hybrot-inject died and the guard failed: {e}"),
                },
            )
        })
        .context("spawning the output guard")?;
    Ok(rx)
}

fn publish_guard_writes(
    events: &crossbeam_channel::Receiver<u64>,
    out: &mut hybrot_runtime::Output<OutputWrite>,
    settings: &Settings,
) -> anyhow::Result<()> {
    while let Ok(t_write_ns) = events.try_recv() {
        out.send(&OutputWrite {
            trace: TraceHeader::new(NO_SAMPLE, 0),
            seq: 0,
            current_na: 0.0,
            volts: 0.0,
            t_write_ns,
            cause_onset_sample: NO_SAMPLE,
            t_acq_onset_ns: 0,
            channel: settings.inject.output_channel as u32,
            clamped: 0,
            reason: WriteReason::Guard.as_u8(),
            _reserved: [0; 2],
        })?;
    }
    Ok(())
}

fn sync_counters(rt: &mut StageRuntime, stats: &SamplerStats) {
    rt.counters.missed_deadlines = stats.missed_deadlines.load(Ordering::Relaxed);
    rt.counters.ring_overflows = stats.ring_overflows.load(Ordering::Relaxed)
        + stats.truth_overflows.load(Ordering::Relaxed);
    rt.counters.card_overruns = stats.card_overruns.load(Ordering::Relaxed);
    rt.counters.clock_drift_ppb = stats.clock_drift_ppb.load(Ordering::Relaxed);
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
        out.send(&truth_event(t))?;
        rt.counters.messages_out += 1;
    }
    Ok(())
}

/// The wire form of a ground-truth record.
fn truth_event(t: TruthRecord) -> TruthEvent {
    {
        match t {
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
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_grid_continues_the_numbering_with_the_time_elapsed() {
        let g = SampleGrid {
            origin_ns: 1_000_000,
            period_ns: 100_000,
        };
        assert_eq!(SampleGrid::parse(&g.to_text()), Some(g));
        assert_eq!(g.first_index_from(0), 0);
        assert_eq!(g.first_index_from(1_000_000), 0);
        assert_eq!(g.first_index_from(1_000_001), 1);
        // 2.5 s later: index 25 000, on the grid.
        assert_eq!(g.first_index_from(2_501_000_000), 25_000);
        assert_eq!(g.time_of(25_000), 2_501_000_000);
        for bad in [
            "",
            "origin_ns 1 period_ns 0",
            "origin_ns x period_ns 1",
            "period_ns 1 origin_ns 1",
        ] {
            assert_eq!(SampleGrid::parse(bad), None, "{bad:?}");
        }
    }
}
