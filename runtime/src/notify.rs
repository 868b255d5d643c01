//! systemd service notifications (`sd_notify(3)`), for stages run as
//! `Type=notify` units: `READY=1` once the stage is connected, `WATCHDOG=1`
//! from its loop, `STOPPING=1` when it leaves the loop.
//!
//! Everything is decided once at start from the environment systemd sets
//! (`NOTIFY_SOCKET`, `WATCHDOG_USEC`, `WATCHDOG_PID`). Without `NOTIFY_SOCKET`
//! (a stage started by `hybrot up` or by hand) nothing is ever sent and the
//! loop pays one integer comparison per step. With it, a ping costs a
//! datagram every half watchdog interval (a few per second at most), which
//! `sd-notify` builds on the heap: far off the per-sample path.
//!
//! A failed notification warns once and the stage runs on: systemd notices a
//! missing READY or ping on its own (start timeout, watchdog), and stopping
//! the stimulation loop over a logging channel would be worse.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use sd_notify::NotifyState;

/// Whether this process was given a notification socket (set by
/// [`Notifier::from_env`]); lets [`stopping`] be called from anywhere.
static ENABLED: AtomicBool = AtomicBool::new(false);
static STOPPING_SENT: AtomicBool = AtomicBool::new(false);
static WARNED: AtomicBool = AtomicBool::new(false);

/// When watchdog pings are due: every half of systemd's interval, the margin
/// `sd_watchdog_enabled(3)` recommends, so one late loop step (this VM stalls
/// threads up to ~200 ms; the loop looks at least every 100 ms) does not cost
/// the stage a restart.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WatchdogClock {
    period_ns: u64,
    next_ns: u64,
}

impl WatchdogClock {
    /// A clock for systemd's watchdog `interval`; the first ping is due at `now_ns`.
    pub fn new(interval: Duration, now_ns: u64) -> Self {
        let half = u64::try_from(interval.as_nanos() / 2).unwrap_or(u64::MAX);
        Self {
            // A zero interval would ask for a ping at every step.
            period_ns: half.max(1_000_000),
            next_ns: now_ns,
        }
    }

    /// True when a ping is due at `now_ns`. The next one is then due a period
    /// after `now_ns`, not after the missed deadline: after a stall one ping
    /// goes out, not a burst of them.
    pub fn due(&mut self, now_ns: u64) -> bool {
        if now_ns < self.next_ns {
            return false;
        }
        self.next_ns = now_ns.saturating_add(self.period_ns);
        true
    }

    /// When the next ping is due (CLOCK_MONOTONIC ns).
    pub fn next_ns(&self) -> u64 {
        self.next_ns
    }

    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }
}

/// A stage's notifications to systemd.
#[derive(Debug)]
pub struct Notifier {
    enabled: bool,
    ready_sent: bool,
    watchdog: Option<WatchdogClock>,
}

impl Notifier {
    /// Reads the environment once: nothing is sent without `NOTIFY_SOCKET`; pings
    /// only when `WATCHDOG_USEC` is set (and `WATCHDOG_PID`, if present, is ours).
    pub fn from_env(now_ns: u64) -> Self {
        let enabled = std::env::var_os("NOTIFY_SOCKET").is_some_and(|s| !s.is_empty());
        ENABLED.store(enabled, Ordering::Relaxed);
        let watchdog = enabled
            .then(sd_notify::watchdog_enabled)
            .flatten()
            .map(|interval| WatchdogClock::new(interval, now_ns));
        if let Some(w) = &watchdog {
            tracing::debug!(
                "systemd watchdog: a ping every {} ms",
                w.period_ns() / 1_000_000
            );
        }
        Self {
            enabled,
            ready_sent: false,
            watchdog,
        }
    }

    /// A notifier that never sends (tests, tools).
    pub fn disabled() -> Self {
        Self {
            enabled: false,
            ready_sent: false,
            watchdog: None,
        }
    }

    /// Whether notifications go anywhere.
    pub fn enabled(&self) -> bool {
        self.enabled
    }

    /// Sends `READY=1` with `status` the first time it is called; later calls do nothing.
    pub fn ready(&mut self, status: impl FnOnce() -> String) {
        if self.ready_sent || !self.enabled {
            return;
        }
        self.ready_sent = true;
        let status = status();
        send(&[NotifyState::Ready, NotifyState::Status(&status)]);
    }

    /// Pings the watchdog if a ping is due; returns when the next one is
    /// (`u64::MAX` without a watchdog).
    #[inline]
    pub fn tick(&mut self, now_ns: u64) -> u64 {
        match &mut self.watchdog {
            None => u64::MAX,
            Some(w) => {
                if w.due(now_ns) {
                    send(&[NotifyState::Watchdog]);
                }
                w.next_ns()
            }
        }
    }
}

/// Sends `STOPPING=1` once per process, if notifications are enabled: the
/// stage is leaving its loop (systemd shows it deactivating rather than hung).
pub fn stopping() {
    if ENABLED.load(Ordering::Relaxed) && !STOPPING_SENT.swap(true, Ordering::Relaxed) {
        send(&[NotifyState::Stopping]);
    }
}

fn send(states: &[NotifyState<'_>]) {
    if let Err(e) = sd_notify::notify(states) {
        if !WARNED.swap(true, Ordering::Relaxed) {
            tracing::warn!("notifying systemd failed: {e} (further failures are not logged)");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn pings_come_every_half_interval_starting_at_once() {
        let mut w = WatchdogClock::new(Duration::from_millis(400), 1_000 * MS);
        assert_eq!(w.period_ns(), 200 * MS);
        assert!(w.due(1_000 * MS), "the first ping is due at start");
        assert!(!w.due(1_000 * MS), "not twice at the same time");
        assert!(!w.due(1_199 * MS));
        assert_eq!(w.next_ns(), 1_200 * MS);
        assert!(w.due(1_200 * MS));
        assert_eq!(w.next_ns(), 1_400 * MS);
    }

    #[test]
    fn a_stall_gives_one_ping_and_restarts_the_grid_from_now() {
        let mut w = WatchdogClock::new(Duration::from_millis(400), 0);
        assert!(w.due(0));
        // Three periods late: one ping, the next a full period later.
        assert!(w.due(650 * MS));
        assert!(!w.due(700 * MS));
        assert_eq!(w.next_ns(), 850 * MS);
    }

    #[test]
    fn a_zero_interval_does_not_ping_at_every_step() {
        let mut w = WatchdogClock::new(Duration::ZERO, 0);
        assert!(w.due(0));
        assert!(!w.due(MS / 2));
        assert!(w.due(MS));
    }

    #[test]
    fn a_disabled_notifier_never_asks_for_a_wake_up() {
        let mut n = Notifier::disabled();
        assert!(!n.enabled());
        n.ready(|| unreachable!("no status is built when nothing is sent"));
        assert_eq!(n.tick(123), u64::MAX);
    }
}
