//! Replay mode: `hybrot replay` feeds a recording through the stage processes.
//!
//! The supervisor sets [`REPLAY_ENV`] for every stage of a replay. It changes
//! three things, all in the runtime or the stages, none in the algorithms:
//! - delivery blocks instead of overwriting (back-pressure): a replay at `max`
//!   speed runs as fast as the slowest stage and loses nothing;
//! - stages whose logic reads a clock (control's heartbeat, pulse delay and
//!   robot steps; inject's pulse ends, duty window and watchdog) run on the
//!   sample clock ([`SampleClock`]), so a replay's decisions do not depend on
//!   its speed or on how the scheduler interleaved the processes;
//! - nothing reaches a card: inject and acquisition's guard write the
//!   simulated card's output register (replay is open loop).

use std::sync::OnceLock;
use std::time::Duration;

/// `<origin_sample>:<period_ns>` in every stage of a replay; absent live.
pub const REPLAY_ENV: &str = "HYBROT_REPLAY";

/// Microseconds between polls of a stage's inputs in a replay at `max`
/// ([`ReplaySpeed::poll`]); absent otherwise.
pub const REPLAY_POLL_ENV: &str = "HYBROT_REPLAY_POLL_US";

/// How often the stages of a replay at `max` look at their inputs. Woken per
/// message, every stage slept and woke once per 64-sample block: 94,000 futex
/// round trips per stage for 10 minutes at 10 kHz, 5.2 of the replay's 12.0
/// CPU-seconds in the kernel (docs/performance.md, "Replay speed"). Polling lets a
/// stage take what piled up at once: at 1 ms a stage drains about 150 blocks a
/// look at 1,000x, well inside the 4,096-block buffers.
pub const MAX_SPEED_POLL: Duration = Duration::from_millis(1);

/// Sample time: sample `i` is at `(i - origin_sample) * period_ns`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SampleClock {
    pub origin_sample: u64,
    pub period_ns: u64,
}

impl SampleClock {
    /// The value of [`REPLAY_ENV`] for this clock.
    pub fn to_env(self) -> String {
        format!("{}:{}", self.origin_sample, self.period_ns)
    }

    pub fn parse(text: &str) -> Option<Self> {
        let (o, p) = text.trim().split_once(':')?;
        let clock = Self {
            origin_sample: o.parse().ok()?,
            period_ns: p.parse().ok()?,
        };
        (clock.period_ns > 0).then_some(clock)
    }

    /// The time of `sample` (0 for samples before the origin).
    pub fn time_of(self, sample: u64) -> u64 {
        sample
            .saturating_sub(self.origin_sample)
            .saturating_mul(self.period_ns)
    }

    /// The newest sample at or before `t_ns`.
    pub fn sample_at(self, t_ns: u64) -> u64 {
        self.origin_sample + t_ns / self.period_ns
    }
}

/// This process's replay clock, `None` when it runs live. Read once: the
/// environment does not change under a running stage.
pub fn replay_clock() -> Option<SampleClock> {
    static CLOCK: OnceLock<Option<SampleClock>> = OnceLock::new();
    *CLOCK.get_or_init(|| {
        let text = std::env::var(REPLAY_ENV).ok()?;
        let clock = SampleClock::parse(&text);
        if clock.is_none() {
            tracing::warn!(
                "{REPLAY_ENV}={text:?} is not <origin_sample>:<period_ns>; running live"
            );
        }
        clock
    })
}

/// The poll period of this process's stages: `Some` only in a replay at `max`
/// ([`REPLAY_POLL_ENV`] set by the supervisor). Read once.
pub fn replay_poll() -> Option<Duration> {
    static POLL: OnceLock<Option<Duration>> = OnceLock::new();
    *POLL.get_or_init(|| {
        replay_clock()?;
        let text = std::env::var(REPLAY_POLL_ENV).ok()?;
        match text.trim().parse::<u64>() {
            Ok(us) if us > 0 => Some(Duration::from_micros(us)),
            _ => {
                tracing::warn!("{REPLAY_POLL_ENV}={text:?} is not a number of µs > 0; ignored");
                None
            }
        }
    })
}

/// How fast a replay feeds its samples: at the recording's pace times a
/// factor, or as fast as the pipeline takes them (`max`, back-pressure only).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ReplaySpeed {
    Times(f64),
    Max,
}

impl ReplaySpeed {
    /// When the sample at `t_ns` on the sample clock is due, for a replay that
    /// started at `start_ns` (monotonic); `None` at `max` (always due).
    pub fn due_ns(self, start_ns: u64, t_ns: u64) -> Option<u64> {
        match self {
            ReplaySpeed::Max => None,
            ReplaySpeed::Times(f) => Some(start_ns.saturating_add((t_ns as f64 / f) as u64)),
        }
    }
}

impl ReplaySpeed {
    /// How often the stages poll their inputs at this speed: at `max` every
    /// [`MAX_SPEED_POLL`] (throughput counts, latency is queueing anyway);
    /// at a paced speed they are woken per message, as live, so the replay's
    /// latencies are the pipeline's.
    pub fn poll(self) -> Option<Duration> {
        match self {
            ReplaySpeed::Max => Some(MAX_SPEED_POLL),
            ReplaySpeed::Times(_) => None,
        }
    }
}

impl std::fmt::Display for ReplaySpeed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ReplaySpeed::Max => f.write_str("max"),
            ReplaySpeed::Times(x) => write!(f, "{x}"),
        }
    }
}

impl std::str::FromStr for ReplaySpeed {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s == "max" {
            return Ok(ReplaySpeed::Max);
        }
        match s.parse::<f64>() {
            Ok(x) if x.is_finite() && x > 0.0 && x <= 1e6 => Ok(ReplaySpeed::Times(x)),
            _ => Err(format!(
                "{s:?}: expected `max` or a factor of real time (a number > 0, e.g. 1 or 50)"
            )),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn speeds_parse_and_pace() {
        assert_eq!("max".parse(), Ok(ReplaySpeed::Max));
        assert_eq!("1".parse(), Ok(ReplaySpeed::Times(1.0)));
        assert_eq!("12.5".parse(), Ok(ReplaySpeed::Times(12.5)));
        for bad in ["", "0", "-1", "inf", "NaN", "fast", "1e9"] {
            assert!(bad.parse::<ReplaySpeed>().is_err(), "{bad:?}");
        }
        assert_eq!(ReplaySpeed::Max.due_ns(5, 1_000), None);
        assert_eq!(ReplaySpeed::Times(1.0).due_ns(5, 1_000), Some(1_005));
        assert_eq!(ReplaySpeed::Times(10.0).due_ns(5, 1_000), Some(105));
        assert_eq!(ReplaySpeed::Max.poll(), Some(MAX_SPEED_POLL));
        assert_eq!(ReplaySpeed::Times(1e6).poll(), None);
    }

    #[test]
    fn the_clock_round_trips_and_maps_samples_to_time() {
        let c = SampleClock {
            origin_sample: 1000,
            period_ns: 100_000,
        };
        assert_eq!(SampleClock::parse(&c.to_env()), Some(c));
        assert_eq!(c.time_of(1000), 0);
        assert_eq!(c.time_of(999), 0);
        assert_eq!(c.time_of(1010), 1_000_000);
        assert_eq!(c.sample_at(1_000_000), 1010);
        assert_eq!(c.sample_at(1_099_999), 1010);
        for bad in ["", "1", "1:0", "a:1", "1:b", "-1:5"] {
            assert_eq!(SampleClock::parse(bad), None, "{bad:?}");
        }
    }
}
