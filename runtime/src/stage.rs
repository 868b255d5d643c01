//! What every stage process shares: start-up (logging, signals, node), the
//! health report, and the wait-then-step loop.

use std::cell::RefCell;
use std::rc::Rc;

use hybrot_algo::latency_histogram::LatencyHistogram;
use std::time::Duration;

use hybrot_ipc_schema::{service, Stage, StageHealth};
use iceoryx2::prelude::*;

use crate::clock::{monotonic_ns, sleep_until, tighten_timer_slack};
use crate::doorbell::{self, Doorbell};
use crate::ipc::{prefix_from_env, Input, Ipc, Output, Rate};
use crate::{signals, RuntimeError};

/// The environment variable a supervisor sets to tell a stage how often it
/// has been started again during this run.
pub const RESTARTS_ENV: &str = "HYBROT_RESTARTS";

/// Longest a loop sleeps without looking at the termination flag.
const MAX_IDLE_NS: u64 = 100_000_000;

/// How a stage waits for its inputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Waiting {
    /// Sleep on the inputs' doorbells until a publisher rings (a futex wake-up, no CPU while idle).
    Event,
    /// Poll the inputs in a busy loop (sub-µs hops, one core burnt).
    Spin,
    /// Poll the inputs at a fixed period (off-hot-path stages such as the recorder).
    Poll(Duration),
}

impl From<hybrot_config::Wait> for Waiting {
    fn from(w: hybrot_config::Wait) -> Self {
        match w {
            hybrot_config::Wait::Event => Waiting::Event,
            hybrot_config::Wait::Spin => Waiting::Spin,
        }
    }
}

/// What a loop step asks for next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Next {
    /// Wait for input, but wake no later than this time (CLOCK_MONOTONIC ns), if given.
    WaitUntil(Option<u64>),
    /// Leave the loop.
    Stop,
}

/// The counters a stage reports in its health messages.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    pub messages_in: u64,
    pub messages_out: u64,
    pub drops: u64,
    pub missed_deadlines: u64,
    pub ring_overflows: u64,
    pub card_overruns: u64,
    pub clock_drift_ppb: i64,
    pub last_sample: u64,
    /// The recorder: messages it could not write after a failed write.
    pub unwritten: u64,
    /// The recorder: bytes its segments hold, and bytes free on their filesystem.
    pub recorded_bytes: u64,
    pub disk_free_bytes: u64,
}

/// Where a stage records its own latency (ns) for its health reports
/// ([`StageRuntime::track_latency`]); clones share one histogram.
#[derive(Debug, Clone)]
pub struct LatencyTracker(Rc<RefCell<LatencyHistogram>>);

impl LatencyTracker {
    /// Adds one latency, in ns (allocates nothing).
    pub fn record(&self, ns: i64) {
        self.0.borrow_mut().record(ns);
    }
}

/// Counts the samples a stream skipped: each block should start where the
/// previous one ended; anything in between was lost upstream.
#[derive(Debug, Clone, Copy, Default)]
pub struct GapCounter {
    expected: Option<u64>,
}

impl GapCounter {
    /// Notes a block of `len` samples starting at `first`; returns how many
    /// samples were skipped before it.
    pub fn observe(&mut self, first: u64, len: u64) -> u64 {
        let skipped = self.expected.map_or(0, |e| first.saturating_sub(e));
        self.expected = Some(first + len);
        skipped
    }

    /// The sample the next block should start with.
    pub fn expected(&self) -> Option<u64> {
        self.expected
    }
}

/// Drops the messages a consumer has already seen: after an upstream stage
/// restarts, it processes the history it was handed again and republishes
/// messages for samples that went downstream before it died. Each message is
/// named by the newest sample it speaks for (its trace origin), which grows
/// along a stream; a message not newer than the last one taken is a repeat.
#[derive(Debug, Clone, Copy, Default)]
pub struct RepeatFilter {
    newest: Option<u64>,
}

impl RepeatFilter {
    /// Whether a message for `origin_sample` is new; takes it if so.
    pub fn take(&mut self, origin_sample: u64) -> bool {
        if self.newest.is_some_and(|n| origin_sample <= n) {
            return false;
        }
        self.newest = Some(origin_sample);
        true
    }
}

/// A running stage: its node, its health publisher and counters.
pub struct StageRuntime {
    stage: Stage,
    ipc: Ipc,
    health: Output<StageHealth>,
    pub counters: Counters,
    started_ns: u64,
    health_period_ns: u64,
    next_health_ns: u64,
    restarts: u64,
    /// systemd's READY / watchdog notifications (inert without `NOTIFY_SOCKET`).
    notifier: crate::notify::Notifier,
    /// The stage's own latency since it started ([`StageRuntime::track_latency`]).
    latency: Option<LatencyTracker>,
    /// Held for the stage's life: one copy per stage and prefix, and others can
    /// see when this one dies (`liveness`).
    _lock: crate::liveness::StageLock,
}

impl std::fmt::Debug for StageRuntime {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StageRuntime")
            .field("stage", &self.stage)
            .field("counters", &self.counters)
            .finish()
    }
}

/// Starts tracing output on stderr (`HYBROT_LOG` sets the filter, default `info`).
pub fn init_logging(stage_name: &str) {
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_env("HYBROT_LOG").unwrap_or_else(|_| EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .try_init();
    tracing::debug!("{stage_name} starting");
}

impl StageRuntime {
    /// Starts a stage: logging, signal handlers, node (which also cleans up
    /// after dead nodes), health publisher. The first health report goes out
    /// at the first [`StageRuntime::health_tick`], i.e. once the stage has
    /// created its ports and entered its loop: a supervisor that waits for it
    /// knows the stage is connected.
    pub fn start(stage: Stage, settings: &hybrot_config::Settings) -> Result<Self, RuntimeError> {
        init_logging(stage.name());
        signals::install().map_err(RuntimeError::Signals)?;
        tighten_timer_slack();
        // A replay at `max` is throughput, not latency: the live placement (the
        // hot path's six stages on one core, SCHED_FIFO up the chain) would leave
        // them sharing one core while the recorder had the other mostly idle
        // (measured: docs/performance.md, "Replay speed"). The scheduler spreads
        // them instead. A paced replay keeps the live placement and its latencies.
        let placed = live_placement(crate::replay::replay_poll());
        if let Some(cpu) = stage_cpu(stage, settings).filter(|_| placed) {
            // Pinned before any thread is spawned, so they all inherit it.
            crate::realtime::pin_current_thread(cpu, stage.name());
        }
        if let Some(priority) = stage_fifo_priority(stage, settings).filter(|_| placed) {
            // Before any thread is spawned too: the acquire sampler sets its
            // own (higher) priority, a background thread drops back to normal
            // scheduling (`realtime::background_current_thread`), the rest
            // inherit this one.
            crate::realtime::set_fifo(priority, stage.name());
        }
        let prefix = prefix_from_env();
        // Opening the node validates the prefix, which then names the lock file.
        let ipc = Ipc::open(&format!("hybrot-{}", stage.name()), &prefix)?;
        let lock = crate::liveness::StageLock::acquire(&prefix, stage)?;
        let health = ipc.output::<StageHealth>(&service::health(stage.name()), Rate::Health)?;
        let restarts = std::env::var(RESTARTS_ENV)
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(0);
        let now = monotonic_ns();
        let rt = Self {
            stage,
            ipc,
            health,
            counters: Counters::default(),
            started_ns: now,
            health_period_ns: settings.pipeline.health_period_ms * 1_000_000,
            next_health_ns: now,
            restarts,
            notifier: crate::notify::Notifier::from_env(now),
            latency: None,
            _lock: lock,
        };
        tracing::info!(
            "{} up (pid {}, ipc prefix {prefix:?})",
            stage.name(),
            std::process::id()
        );
        Ok(rt)
    }

    pub fn stage(&self) -> Stage {
        self.stage
    }

    pub fn ipc(&self) -> &Ipc {
        &self.ipc
    }

    pub fn output<T: ZeroCopySend + std::fmt::Debug + Copy + 'static>(
        &self,
        name: &str,
        rate: Rate,
    ) -> Result<Output<T>, RuntimeError> {
        self.ipc.output(name, rate)
    }

    pub fn input<T: ZeroCopySend + std::fmt::Debug + Copy + 'static>(
        &self,
        name: &str,
        rate: Rate,
    ) -> Result<Input<T>, RuntimeError> {
        self.ipc.input(name, rate)
    }

    /// Like [`StageRuntime::input`] but without the service's history.
    pub fn input_from_now<T: ZeroCopySend + std::fmt::Debug + Copy + 'static>(
        &self,
        name: &str,
        rate: Rate,
    ) -> Result<Input<T>, RuntimeError> {
        self.ipc.input_from_now(name, rate)
    }

    /// How often this stage was started again during this run (0 the first time).
    pub fn restarts(&self) -> u64 {
        self.restarts
    }

    /// Keeps a histogram of this stage's latency, reported in every health
    /// message: allocated here, once, so that recording on the hot path
    /// allocates nothing. The tracker records into it from wherever the stage
    /// measures (its loop, its output writer).
    pub fn track_latency(&mut self) -> LatencyTracker {
        self.latency
            .get_or_insert_with(|| LatencyTracker(Rc::new(RefCell::new(LatencyHistogram::new()))))
            .clone()
    }

    /// Publishes a health report now.
    pub fn publish_health(&mut self, now: u64) -> Result<(), RuntimeError> {
        let c = self.counters;
        let latency = self.latency.as_ref().and_then(|t| t.0.borrow().summary());
        let ns = |f: fn(&hybrot_algo::latency_histogram::LatencySummary) -> i64| {
            latency.as_ref().map_or(0, |s| f(s).max(0) as u64)
        };
        let report = StageHealth {
            stage: self.stage as u8,
            _reserved: [0; 3],
            pid: std::process::id(),
            t_ns: now,
            uptime_ns: now.saturating_sub(self.started_ns),
            messages_in: c.messages_in,
            messages_out: c.messages_out,
            drops: c.drops,
            missed_deadlines: c.missed_deadlines,
            ring_overflows: c.ring_overflows,
            card_overruns: c.card_overruns,
            clock_drift_ppb: c.clock_drift_ppb,
            restarts: self.restarts,
            last_sample: c.last_sample,
            unwritten: c.unwritten,
            latency_count: latency.as_ref().map_or(0, |s| s.count),
            latency_p50_ns: ns(|s| s.p50_ns),
            latency_p99_ns: ns(|s| s.p99_ns),
            latency_max_ns: ns(|s| s.max_ns),
            recorded_bytes: c.recorded_bytes,
            disk_free_bytes: c.disk_free_bytes,
        };
        self.health.send(&report)?;
        self.next_health_ns = now + self.health_period_ns;
        // The first report goes out from the loop, once every port exists: the
        // moment `hybrot up` takes as "started", and the one systemd gets too.
        let (stage, restarts) = (self.stage, self.restarts);
        self.notifier.ready(|| {
            format!(
                "{} running (pid {}, {restarts} restarts)",
                stage.name(),
                std::process::id()
            )
        });
        Ok(())
    }

    /// Publishes a health report if one is due and pings systemd's watchdog if
    /// that is due; returns when the next of the two is. Every stage calls it
    /// from its loop, so a hung loop stops the pings.
    pub fn health_tick(&mut self, now: u64) -> Result<u64, RuntimeError> {
        if now >= self.next_health_ns {
            self.publish_health(now)?;
        }
        let next_ping = self.notifier.tick(now);
        Ok(self.next_health_ns.min(next_ping))
    }
}

/// The CPU a stage's process is pinned to, if the configuration says so.
/// Keeping the hot path (acquire → window → classify → fsm) on one core turns
/// every hop's wake-up into a same-core switch, which on a VM avoids an
/// inter-processor interrupt per message.
pub fn stage_cpu(stage: Stage, settings: &hybrot_config::Settings) -> Option<usize> {
    match stage {
        Stage::Acquire => settings.acquire.publisher_cpu,
        Stage::Window => settings.window.cpu,
        Stage::Classify => settings.classify.cpu,
        Stage::Fsm => settings.fsm.cpu,
        Stage::Control => settings.control.cpu,
        Stage::Inject => settings.inject.cpu,
        Stage::Record => settings.record.cpu,
        Stage::Robot => settings.robot.cpu,
    }
}

/// The SCHED_FIFO priority of a stage's main thread, from
/// `pipeline.chain_fifo_priority`: one more at each hop of the chain, so a
/// notification preempts the sender in favour of its receiver when both share
/// a core, instead of the receiver waiting for the sender to go back to sleep.
/// The recorder and the robot are not on the event path and keep normal
/// scheduling.
pub fn stage_fifo_priority(stage: Stage, settings: &hybrot_config::Settings) -> Option<u8> {
    let base = settings.pipeline.chain_fifo_priority?;
    let hop = match stage {
        Stage::Acquire => 0,
        Stage::Window => 1,
        Stage::Classify => 2,
        Stage::Fsm => 3,
        Stage::Control => 4,
        Stage::Inject => 5,
        Stage::Record | Stage::Robot => return None,
    };
    debug_assert!(hop < hybrot_config::CHAIN_LENGTH);
    Some(base + hop)
}

/// Runs `step` until it returns [`Next::Stop`] or SIGINT/SIGTERM arrives.
/// `step` receives the current time, drains its inputs and says how long the
/// loop may wait; between steps the loop waits on `bells` (the inputs'
/// doorbells) as `waiting` says.
/// Leaving it, by any way, tells systemd the stage is stopping.
pub fn run_loop(
    waiting: Waiting,
    bells: &[&Doorbell],
    step: impl FnMut(u64) -> anyhow::Result<Next>,
) -> anyhow::Result<()> {
    let poll = crate::replay::replay_poll();
    let result = loop_until_stopped(batched(waiting, poll), poll.is_some(), bells, step);
    crate::notify::stopping();
    result
}

/// Whether a stage takes its configured CPU and SCHED_FIFO priority: not in a
/// replay at `max` (`replay_poll` is `Some` only there).
fn live_placement(replay_poll: Option<Duration>) -> bool {
    replay_poll.is_none()
}

/// How a stage waits, given the replay's poll period (`Some` only in a replay
/// at `max`): there every stage polls at that period instead of being woken
/// (or spinning) per message; a stage that polls more slowly keeps its period.
fn batched(waiting: Waiting, replay_poll: Option<Duration>) -> Waiting {
    match (waiting, replay_poll) {
        (Waiting::Poll(own), Some(p)) => Waiting::Poll(own.max(p)),
        (_, Some(p)) => Waiting::Poll(p),
        (w, None) => w,
    }
}

/// `hold_signals`: each step runs inside one [`signals::Deferred`] (a replay at
/// `max`, whose blocking sends would otherwise mask and unmask per message).
fn loop_until_stopped(
    waiting: Waiting,
    hold_signals: bool,
    bells: &[&Doorbell],
    mut step: impl FnMut(u64) -> anyhow::Result<Next>,
) -> anyhow::Result<()> {
    if bells.len() > doorbell::MAX_BELLS {
        return Err(RuntimeError::Ipc(format!(
            "a stage waits on at most {} inputs, not {}",
            doorbell::MAX_BELLS,
            bells.len()
        ))
        .into());
    }
    let mut seen = [0u32; doorbell::MAX_BELLS];
    loop {
        // A stop request still gets one more step: the stage handles what is
        // already in its queues before it leaves. The supervisor stops stages
        // source first, so each one's last step sees everything its upstream
        // sent (a replay ends with nothing lost in flight).
        let stopping = signals::termination_requested();
        // Read before the step drains: a message published during the step
        // moves a sequence, and the wait below returns at once. A spinning
        // stage never sleeps, so it leaves the publishers' cache line alone.
        if waiting == Waiting::Event {
            for (s, b) in seen.iter_mut().zip(bells) {
                *s = b.sequence();
            }
        }
        let now = monotonic_ns();
        let held = hold_signals.then(signals::Deferred::new);
        let next = step(now)?;
        drop(held);
        let wake_at = match next {
            Next::Stop => return Ok(()),
            Next::WaitUntil(_) if stopping => return Ok(()),
            Next::WaitUntil(at) => at.unwrap_or(u64::MAX).min(now + MAX_IDLE_NS),
        };
        match waiting {
            Waiting::Spin => std::hint::spin_loop(),
            Waiting::Event => {
                if wake_at <= monotonic_ns() {
                    continue;
                }
                // Rung, timed out or interrupted: either way the next step polls
                // (no bells: a sleep until the deadline).
                let _ = doorbell::wait_any(bells, &seen[..bells.len()], wake_at);
            }
            Waiting::Poll(period) => {
                let at = (now + period.as_nanos() as u64).min(wake_at);
                sleep_until(at);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_replay_at_max_polls_and_every_other_run_waits_as_configured() {
        let ms = Duration::from_millis;
        for w in [Waiting::Event, Waiting::Spin, Waiting::Poll(ms(5))] {
            assert_eq!(batched(w, None), w);
        }
        assert_eq!(batched(Waiting::Event, Some(ms(1))), Waiting::Poll(ms(1)));
        assert_eq!(batched(Waiting::Spin, Some(ms(1))), Waiting::Poll(ms(1)));
        // The recorder's own 5 ms stays.
        assert_eq!(
            batched(Waiting::Poll(ms(5)), Some(ms(1))),
            Waiting::Poll(ms(5))
        );
        // And only there the stages leave their CPUs and priorities to the scheduler.
        assert!(live_placement(None));
        assert!(!live_placement(Some(ms(1))));
    }

    #[test]
    fn repeat_filter_takes_each_origin_once_in_order() {
        let mut f = RepeatFilter::default();
        assert!(f.take(5));
        assert!(f.take(9));
        // A restarted upstream stage replays 3..=9: all repeats.
        assert!(!f.take(3));
        assert!(!f.take(9));
        assert!(f.take(10));
        // The first message may be sample 0.
        let mut g = RepeatFilter::default();
        assert!(g.take(0));
        assert!(!g.take(0));
    }

    #[test]
    fn gap_counter_counts_skipped_samples_only() {
        let mut g = GapCounter::default();
        assert_eq!(g.observe(0, 10), 0);
        assert_eq!(g.observe(10, 5), 0);
        assert_eq!(g.observe(20, 1), 5);
        // A repeated or older block is not a gap.
        assert_eq!(g.observe(3, 1), 0);
        assert_eq!(g.expected(), Some(4));
    }
}
