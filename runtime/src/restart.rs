//! When a supervisor starts a dead stage again: the decision alone, with time
//! passed in, so that `hybrot up`'s policy is tested without processes.
//!
//! - The first restart after a stage has run stably is immediate (the living
//!   preparation does not wait); a stage that dies again soon after its restart
//!   waits `backoff_start`, doubling each time, at most `backoff_max`.
//! - More than `max_restarts` restarts within `window` means the stage cannot run
//!   (a bad config, a missing card): the supervisor gives up and stops the run.
//! - A stage whose health report is older than `hung_after` is hung: it is
//!   killed and then treated as dead.

use std::collections::VecDeque;

/// The supervisor's restart settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RestartPolicy {
    /// Off: any stage's death stops the run (`hybrot up --no-restart`).
    pub enabled: bool,
    pub backoff_start_ns: u64,
    pub backoff_max_ns: u64,
    /// A stage alive this long after its start has run stably: the backoff resets.
    pub stable_after_ns: u64,
    pub max_restarts: usize,
    pub window_ns: u64,
    pub hung_after_ns: u64,
    /// How long a (re)started stage may take to send its first health report
    /// (opening a card or a model can take seconds).
    pub start_timeout_ns: u64,
}

impl Default for RestartPolicy {
    fn default() -> Self {
        Self {
            enabled: true,
            backoff_start_ns: 100_000_000,
            backoff_max_ns: 5_000_000_000,
            stable_after_ns: 10_000_000_000,
            max_restarts: 5,
            window_ns: 60_000_000_000,
            // Health goes out every 100 ms by default; the VM stalls threads for
            // up to ~200 ms, so only a silence ten times longer means a hang.
            hung_after_ns: 2_000_000_000,
            start_timeout_ns: 15_000_000_000,
        }
    }
}

/// What to do about a stage that has just died.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Decision {
    /// Start it again at this time (ns, same clock as the calls).
    RestartAt(u64),
    /// Stop the run: the reason says why.
    GiveUp(String),
}

/// One stage's restart history.
#[derive(Debug, Clone)]
pub struct RestartTracker {
    policy: RestartPolicy,
    started_ns: u64,
    /// Times of the restarts within the policy's window.
    recent: VecDeque<u64>,
    /// Deaths in a row, each within `stable_after` of its start.
    quick_deaths: u32,
    restarts: u64,
}

impl RestartTracker {
    /// A stage first started at `started_ns`.
    pub fn new(policy: RestartPolicy, started_ns: u64) -> Self {
        Self {
            policy,
            started_ns,
            recent: VecDeque::with_capacity(policy.max_restarts + 1),
            quick_deaths: 0,
            restarts: 0,
        }
    }

    /// Restarts so far (the count the stage reports on its health topic).
    pub fn restarts(&self) -> u64 {
        self.restarts
    }

    /// The stage died at `now_ns`.
    pub fn on_death(&mut self, now_ns: u64) -> Decision {
        if !self.policy.enabled {
            return Decision::GiveUp("restarts are off".into());
        }
        if now_ns.saturating_sub(self.started_ns) >= self.policy.stable_after_ns {
            self.quick_deaths = 0;
        }
        let delay = match self.quick_deaths {
            0 => 0,
            n => self
                .policy
                .backoff_start_ns
                .saturating_mul(1u64 << (n - 1).min(32))
                .min(self.policy.backoff_max_ns),
        };
        let at = now_ns + delay;
        while self
            .recent
            .front()
            .is_some_and(|&t| at.saturating_sub(t) >= self.policy.window_ns)
        {
            self.recent.pop_front();
        }
        if self.recent.len() >= self.policy.max_restarts {
            return Decision::GiveUp(format!(
                "{} restarts within {} s",
                self.recent.len(),
                self.policy.window_ns / 1_000_000_000
            ));
        }
        self.quick_deaths += 1;
        Decision::RestartAt(at)
    }

    /// The stage was started again at `now_ns`.
    pub fn on_restart(&mut self, now_ns: u64) {
        self.started_ns = now_ns;
        self.recent.push_back(now_ns);
        self.restarts += 1;
    }

    /// Whether a stage whose newest health report (from its current process)
    /// is from `last_health_ns` is hung at `now_ns`: silent for longer than
    /// `hung_after` since that report, or for longer than `start_timeout` since
    /// its start when it has sent none yet.
    pub fn is_hung(&self, last_health_ns: Option<u64>, now_ns: u64) -> bool {
        match last_health_ns.filter(|&t| t >= self.started_ns) {
            Some(t) => now_ns.saturating_sub(t) > self.policy.hung_after_ns,
            None => now_ns.saturating_sub(self.started_ns) > self.policy.start_timeout_ns,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;
    const MS: u64 = 1_000_000;

    #[test]
    fn first_restart_is_immediate_then_backoff_doubles_and_resets_when_stable() {
        let mut t = RestartTracker::new(RestartPolicy::default(), 0);
        assert_eq!(t.on_death(30 * S), Decision::RestartAt(30 * S));
        t.on_restart(30 * S);
        // Dies again 1 s later: 100 ms, then 200 ms.
        assert_eq!(t.on_death(31 * S), Decision::RestartAt(31 * S + 100 * MS));
        t.on_restart(31 * S + 100 * MS);
        assert_eq!(t.on_death(32 * S), Decision::RestartAt(32 * S + 200 * MS));
        t.on_restart(32 * S + 200 * MS);
        // Runs 20 s: immediate again.
        assert_eq!(t.on_death(52 * S), Decision::RestartAt(52 * S));
        assert_eq!(t.restarts(), 3);
    }

    #[test]
    fn backoff_is_capped() {
        let p = RestartPolicy {
            max_restarts: 100,
            window_ns: 1,
            ..RestartPolicy::default()
        };
        let mut t = RestartTracker::new(p, 0);
        let mut now = S;
        let mut last = 0;
        for _ in 0..20 {
            let Decision::RestartAt(at) = t.on_death(now) else {
                panic!("gave up");
            };
            last = at - now;
            t.on_restart(at);
            now = at + MS;
        }
        assert_eq!(last, p.backoff_max_ns);
    }

    #[test]
    fn gives_up_past_the_start_rate_limit_and_forgives_old_restarts() {
        let mut t = RestartTracker::new(RestartPolicy::default(), 0);
        let mut now = 20 * S;
        for _ in 0..5 {
            match t.on_death(now) {
                Decision::RestartAt(at) => t.on_restart(at),
                d => panic!("{d:?}"),
            }
            now += 11 * S; // stable each time: no backoff
        }
        // Five restarts in the last 55 s: the sixth is refused.
        assert!(matches!(t.on_death(now), Decision::GiveUp(r) if r.contains("5 restarts")));
        // Long after, the window has emptied.
        let mut t2 = t.clone();
        assert!(matches!(t2.on_death(now + 120 * S), Decision::RestartAt(_)));
    }

    #[test]
    fn disabled_policy_never_restarts() {
        let p = RestartPolicy {
            enabled: false,
            ..RestartPolicy::default()
        };
        let mut t = RestartTracker::new(p, 0);
        assert!(matches!(t.on_death(100 * S), Decision::GiveUp(_)));
    }

    #[test]
    fn hung_means_silent_longer_than_the_limit_since_start_or_last_report() {
        let t = RestartTracker::new(RestartPolicy::default(), 10 * S);
        // Before the first report the start timeout applies.
        assert!(!t.is_hung(None, 24 * S));
        assert!(t.is_hung(None, 25 * S + 1));
        // After it, the silence since the newest report.
        assert!(!t.is_hung(Some(11 * S), 13 * S));
        assert!(t.is_hung(Some(11 * S), 13 * S + 1));
        // A report from before the (re)start does not count.
        assert!(!t.is_hung(Some(5 * S), 20 * S));
        assert!(t.is_hung(Some(5 * S), 25 * S + 1));
    }
}
