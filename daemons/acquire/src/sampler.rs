//! The sampling thread: reads the card on the run's sample grid (software
//! timing) or takes the card's own scans (hardware timing) into a lock-free
//! ring the publisher empties.

use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU64, Ordering};
use std::sync::Arc;

use hybrot_algo::wake::{WakeDetector, WakeRule};
use hybrot_cards::{
    CardError, ComediError, ScanBlock, ScanClock, Source, StreamedSource, TickedSource,
};
use hybrot_config::Realtime;
use hybrot_ipc_schema::MAX_CHANNELS;
use hybrot_runtime::clock::{
    monotonic_ns, sleep_until, spin_until, tighten_timer_slack, PeriodicTimer,
};
use hybrot_runtime::persist::StateFile;
use hybrot_runtime::realtime;

use crate::grid::SampleGrid;

/// One tick of every input.
#[derive(Debug, Clone, Copy)]
pub struct Tick {
    pub index: u64,
    pub t_acq_ns: u64,
    pub values: [f32; MAX_CHANNELS],
}

/// Counters the sampling thread shares with the publisher.
#[derive(Debug, Default)]
pub struct SamplerStats {
    pub stop: AtomicBool,
    pub missed_deadlines: AtomicU64,
    pub ring_overflows: AtomicU64,
    pub truth_overflows: AtomicU64,
    pub card_overruns: AtomicU64,
    pub clock_drift_ppb: AtomicI64,
    pub failed: AtomicBool,
}

/// Longest a hardware-timed read waits before the thread looks at its stop flag.
const READ_TIMEOUT_MS: i32 = 100;
/// A hardware-timed stream that delivers nothing for this long has stopped.
const SILENT_STREAM_NS: u64 = 2_000_000_000;

/// The grid and the first index of this process: the saved grid's index of
/// `first_ns`, or a new grid whose index 0 is at `first_ns` (saved for a restart).
pub fn anchor_grid(cx: &SamplerContext, first_ns: u64) -> (SampleGrid, u64) {
    let (grid, first) = match cx.grid {
        Some(g) => (g, g.first_index_from(first_ns)),
        None => {
            let g = SampleGrid {
                origin_ns: first_ns,
                period_ns: cx.period_ns,
            };
            cx.grid_state.save_or_warn(&g);
            (g, 0)
        }
    };
    cx.first_index.store(first, Ordering::Relaxed);
    (grid, first)
}

/// What the sampling thread needs besides the card.
pub struct SamplerContext {
    pub stats: Arc<SamplerStats>,
    pub ring: rtrb::Producer<Tick>,
    pub channels: usize,
    pub period_ns: u64,
    pub spin_ns: u64,
    /// Ticks per publisher wake-up (software timing).
    pub publish_every: u64,
    /// `acquire.publish = "on-demand"`: the wake rules the publisher receives
    /// (software timing), and the largest block (`block_max_samples`).
    pub on_demand: Option<OnDemand>,
    pub park: bool,
    pub publisher: std::thread::Thread,
    /// The run's grid when this process is a restart.
    pub grid: Option<SampleGrid>,
    pub grid_state: StateFile,
    /// The index of the first sample this process takes (0 on a run's first
    /// start); the truth sink adds it to the card's own sample counts.
    pub first_index: Arc<AtomicU64>,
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

/// What on-demand publishing needs in the sampling thread.
pub struct OnDemand {
    /// Wake rules in the card's units, newest last (the publisher receives them).
    pub rules: rtrb::Consumer<WakeRule>,
    pub block_max: u64,
}

/// When the sampler wakes the publisher: every `every` ticks, or, once a wake
/// rule is in force, at each tick the rule marks and whenever `block_max` ticks
/// are waiting. Decides only when ticks are handed over, never which.
#[derive(Debug, Clone)]
pub struct PublishPacer {
    every: u64,
    block_max: u64,
    detector: Option<WakeDetector>,
    pending: u64,
}

impl PublishPacer {
    /// `acquire.publish = "every-block"`.
    pub fn every_block(every: u64) -> Self {
        Self {
            every: every.max(1),
            block_max: every.max(1),
            detector: None,
            pending: 0,
        }
    }

    /// `acquire.publish = "on-demand"`: blocks of `every` until a rule arrives.
    pub fn on_demand(every: u64, block_max: u64) -> Self {
        Self {
            every: every.max(1),
            block_max: block_max.max(1),
            detector: Some(WakeDetector::new(WakeRule::NONE)),
            pending: 0,
        }
    }

    /// A new rule (on-demand only; an empty one brings back blocks of `every`).
    pub fn set_rule(&mut self, rule: WakeRule) {
        if let Some(d) = &mut self.detector {
            d.set_rule(rule);
        }
    }

    /// Whether a rule is in force.
    pub fn rule_active(&self) -> bool {
        self.detector.as_ref().is_some_and(|d| !d.rule().is_empty())
    }

    /// One tick taken; true when the publisher must be woken now.
    pub fn tick(&mut self, index: u64, values: &[f32]) -> bool {
        self.pending += 1;
        let wake = match &mut self.detector {
            Some(d) if !d.rule().is_empty() => {
                // Run over every tick, so that edges and quiet spans are seen.
                let marked = d.push(index, values);
                marked || self.pending >= self.block_max
            }
            Some(d) => {
                d.push(index, values);
                self.pending >= self.every
            }
            None => self.pending >= self.every,
        };
        if wake {
            self.pending = 0;
        }
        wake
    }
}

/// Ticks the sampler reads per wake-up: `publish_every` when the card computes
/// its ticks (a simulated preparation: the ticks of a block are read together at
/// the block's last deadline, when the publisher would take them anyway), else 1
/// (a board samples when it is read).
pub fn ticks_per_wake(computes_ticks: bool, publish_every: u64) -> u64 {
    if computes_ticks {
        publish_every.max(1)
    } else {
        1
    }
}

/// When the tick `j` (of `per_wake`) of a wake-up whose last deadline is
/// `last_deadline` was taken: a computed tick read before the last is stamped with
/// its own deadline (it is that deadline's sample); the last, like every tick of a
/// board, with the time it was read.
pub fn tick_stamp(j: u64, per_wake: u64, last_deadline: u64, period_ns: u64, read_ns: u64) -> u64 {
    if j + 1 < per_wake {
        last_deadline - (per_wake - 1 - j) * period_ns
    } else {
        read_ns
    }
}

/// Software timing: one read of every input per deadline (several per wake-up
/// when the card computes its ticks, see [`ticks_per_wake`]).
pub fn sample_on_deadlines(card: &mut dyn TickedSource, cx: &mut SamplerContext) {
    let (period_ns, spin_ns) = (cx.period_ns, cx.spin_ns);
    // On demand, a marked tick must leave at its deadline: every tick is read then.
    let per_wake = match cx.on_demand {
        Some(_) => 1,
        None => ticks_per_wake(card.computes_ticks(), cx.publish_every),
    };
    let mut pacer = match &cx.on_demand {
        Some(o) => PublishPacer::on_demand(cx.publish_every, o.block_max),
        None => PublishPacer::every_block(cx.publish_every),
    };
    // The first deadline at least 1 ms ahead, on the run's grid.
    let (grid, first) = anchor_grid(cx, monotonic_ns() + 1_000_000);
    let start = grid.time_of(first);
    let wake_period = period_ns * per_wake;
    let first_wake = start + (per_wake - 1) * period_ns;
    let timer = match PeriodicTimer::new(first_wake - spin_ns, wake_period) {
        Ok(t) => Some(t),
        Err(e) => {
            tracing::warn!("no periodic timer ({e}); pacing with clock_nanosleep");
            None
        }
    };
    let mut values = [0.0f32; MAX_CHANNELS];
    let mut taken: u64 = 0;
    let mut wake = false;
    while !cx.stats.stop.load(Ordering::Relaxed) {
        let last_deadline = start + (taken + per_wake - 1) * period_ns;
        // Sleep most of the way, spin the rest: the wake-up jitter lands inside the
        // spin, not on the sample. The timer expires spin_ns before every wake-up's
        // last deadline; after a stall its backlog is consumed until the current
        // deadline is near.
        while monotonic_ns() + spin_ns < last_deadline {
            match &timer {
                Some(t) => {
                    if t.wait().is_err() {
                        sleep_until(last_deadline - spin_ns);
                    }
                }
                None => sleep_until(last_deadline - spin_ns),
            }
        }
        spin_until(last_deadline);
        for j in 0..per_wake {
            if let Err(e) = card.read_tick(&mut values[..cx.channels]) {
                cx.fail(&e);
                return;
            }
            let read_ns = monotonic_ns();
            if read_ns > last_deadline + period_ns {
                cx.stats.missed_deadlines.fetch_add(1, Ordering::Relaxed);
            }
            cx.push(Tick {
                index: first + taken,
                t_acq_ns: tick_stamp(j, per_wake, last_deadline, period_ns, read_ns),
                values,
            });
            // Each wake-up of the publisher costs a context switch here and one
            // per stage downstream (the whole chain runs per block): waking every
            // n-th tick divides that by n, for at most n - 1 periods of delay;
            // on demand, only the ticks that decide something go at once.
            wake |= pacer.tick(first + taken, &values[..cx.channels]);
            taken += 1;
        }
        if let Some(o) = &mut cx.on_demand {
            while let Ok(rule) = o.rules.pop() {
                pacer.set_rule(rule);
            }
        }
        if std::mem::take(&mut wake) {
            cx.wake_publisher();
        }
    }
}

/// Hardware timing: the card's scan clock takes the samples; each scan keeps its
/// hardware index and the time its scan clock gives.
pub fn sample_from_stream(card: &mut dyn StreamedSource, cx: &mut SamplerContext) {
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

/// Starts the sampling thread on `source` (real-time as `realtime` asks, when
/// allowed); it runs until `cx.stats.stop` or a card failure, then wakes the
/// publisher one last time.
pub fn spawn_sampler(
    mut source: Source,
    mut cx: SamplerContext,
    realtime: Realtime,
) -> std::io::Result<std::thread::JoinHandle<()>> {
    std::thread::Builder::new()
        .name("hybrot-sampler".into())
        .spawn(move || {
            let granted = realtime::apply_to_current_thread(&realtime, "sampler");
            tracing::info!("sampler thread: {granted:?}");
            tighten_timer_slack();
            match &mut source {
                Source::Ticked(card) => sample_on_deadlines(card.as_mut(), &mut cx),
                Source::Streamed(card) => sample_from_stream(card.as_mut(), &mut cx),
            }
            // The publisher may be parked: let it see that we are done.
            cx.publisher.unpark();
        })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn only_a_card_that_computes_its_ticks_reads_several_per_wake_up() {
        assert_eq!(ticks_per_wake(true, 2), 2);
        assert_eq!(ticks_per_wake(true, 0), 1);
        assert_eq!(ticks_per_wake(false, 2), 1);
        assert_eq!(ticks_per_wake(false, 4), 1);
    }

    #[test]
    fn computed_ticks_before_the_last_keep_their_deadlines() {
        // Three ticks at 100 ns, the last deadline at 1,000, read at 1,007.
        let stamps: Vec<u64> = (0..3)
            .map(|j| tick_stamp(j, 3, 1_000, 100, 1_007))
            .collect();
        assert_eq!(stamps, [800, 900, 1_007]);
        // One tick per wake-up: the time it was read, as before.
        assert_eq!(tick_stamp(0, 1, 1_000, 100, 1_003), 1_003);
    }

    /// A card that computes its ticks: each tick's first value is its count.
    struct Counting {
        ticks: u64,
        computes: bool,
    }

    impl TickedSource for Counting {
        fn read_tick(&mut self, inputs: &mut [f32]) -> Result<(), CardError> {
            inputs[0] = self.ticks as f32;
            self.ticks += 1;
            Ok(())
        }
        fn computes_ticks(&self) -> bool {
            self.computes
        }
    }

    /// Runs the sampler on `card` until `n` ticks are in the ring.
    fn sample(card: Counting, publish_every: u64, n: usize) -> Vec<Tick> {
        let (tx, mut rx) = rtrb::RingBuffer::<Tick>::new(4096);
        let stats = Arc::new(SamplerStats::default());
        let prefix = format!(
            "samplertest{}_{publish_every}_{}_",
            std::process::id(),
            card.computes
        );
        let grid_state = StateFile::new(&prefix, hybrot_ipc_schema::Stage::Acquire, "grid");
        let mut cx = SamplerContext {
            stats: Arc::clone(&stats),
            ring: tx,
            channels: 1,
            period_ns: 100_000,
            spin_ns: 20_000,
            publish_every,
            on_demand: None,
            park: false,
            publisher: std::thread::current(),
            grid: None,
            grid_state: grid_state.clone(),
            first_index: Arc::new(AtomicU64::new(0)),
        };
        let worker = std::thread::spawn(move || {
            let mut card = card;
            sample_on_deadlines(&mut card, &mut cx);
        });
        let mut ticks = Vec::new();
        while ticks.len() < n {
            match rx.pop() {
                Ok(t) => ticks.push(t),
                Err(_) => std::thread::sleep(std::time::Duration::from_millis(1)),
            }
        }
        stats.stop.store(true, Ordering::Relaxed);
        worker.join().unwrap();
        let _ = std::fs::remove_file(grid_state.path());
        ticks
    }

    #[test]
    fn a_computed_block_is_read_at_its_last_deadline_each_tick_stamped_with_its_own() {
        let ticks = sample(
            Counting {
                ticks: 0,
                computes: true,
            },
            2,
            40,
        );
        for (i, t) in ticks.iter().enumerate() {
            assert_eq!(t.index, i as u64);
            assert_eq!(t.values[0], i as f32);
        }
        // The first tick of each pair is stamped exactly a period before its
        // block's last deadline; the second was read at or after that deadline.
        for pair in ticks.chunks(2) {
            let gap = pair[1].t_acq_ns - pair[0].t_acq_ns;
            assert!(gap >= 100_000, "{pair:?}");
        }
        let origin = ticks[0].t_acq_ns;
        for (i, t) in ticks.iter().enumerate().step_by(2) {
            assert_eq!(t.t_acq_ns - origin, i as u64 * 100_000, "tick {i}");
        }
    }

    #[test]
    fn a_board_is_read_at_every_deadline() {
        let ticks = sample(
            Counting {
                ticks: 0,
                computes: false,
            },
            2,
            20,
        );
        for (i, t) in ticks.iter().enumerate() {
            assert_eq!(t.index, i as u64);
        }
        // Every tick read at or after its own deadline: a period apart or more
        // (later after a stall), never two at once.
        for w in ticks.windows(2) {
            assert!(w[1].t_acq_ns > w[0].t_acq_ns, "{w:?}");
        }
    }
}
