//! The sampling thread: reads the card on the run's sample grid (software
//! timing) or takes the card's own scans (hardware timing) into a lock-free
//! ring the publisher empties.

use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU64, Ordering};
use std::sync::Arc;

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

/// Software timing: one read of every input per deadline.
pub fn sample_on_deadlines(card: &mut dyn TickedSource, cx: &mut SamplerContext) {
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
