//! The injection stage's output planner: decides what current to write, whatever is
//! asked, under hard limits on amplitude, pulse length, duty cycle and a watchdog.
//!
//! The planner is pure: every call gets the time (`u64` ns, any epoch) and returns the
//! output change to write, if any. The caller must call [`OutputPlanner::tick`] at or
//! after [`OutputPlanner::next_deadline`]; the limits are exact when it does so at the
//! deadline and late ticks overrun by at most their lateness. Times that go backwards
//! are treated as the latest time seen.
//!
//! Duty: on-time (time with output ≠ 0) in any window of `duty_window_ns` is kept
//! ≤ `max_duty · duty_window_ns`. When an output starts (or is re-commanded) at `t`
//! it gets the longest run `L` such that `on(t + L − W, t) + L ≤ budget`, where `on`
//! is the recorded on-time; since that expression only grows with `L`, every window
//! ending inside the run is then within budget, and windows ending later contain less.

use std::collections::VecDeque;

use crate::AlgoError;

/// Hard ceilings no configuration may exceed, whatever the file says: they bound
/// what a mistyped limit can do to a living preparation. Config validation refuses
/// values above them, and [`SafetyLimits::validate`] (so the planner) refuses them too.
pub const CEILING_CURRENT_NA: f32 = 20.0;
/// Longest pulse: 10 s.
pub const CEILING_PULSE_NS: u64 = 10_000_000_000;
/// Longest watchdog: 5 s without a command before the output returns to 0.
pub const CEILING_WATCHDOG_NS: u64 = 5_000_000_000;

/// Hard limits on the injected current.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafetyLimits {
    pub max_current_na: f32,
    pub max_pulse_ns: u64,
    /// Fraction of any `duty_window_ns` window the output may be non-zero, in (0, 1].
    pub max_duty: f64,
    pub duty_window_ns: u64,
    /// Output returns to 0 when no request came for this long.
    pub watchdog_ns: u64,
}

impl Default for SafetyLimits {
    /// Conservative defaults, and the `[inject]` keys' defaults: 5 nA, 500 ms
    /// pulses, 50 % duty over any second, 500 ms watchdog.
    fn default() -> Self {
        Self {
            max_current_na: 5.0,
            max_pulse_ns: 500_000_000,
            max_duty: 0.5,
            duty_window_ns: 1_000_000_000,
            watchdog_ns: 500_000_000,
        }
    }
}

impl SafetyLimits {
    pub fn validate(&self) -> Result<(), AlgoError> {
        if !(self.max_current_na.is_finite()
            && self.max_current_na > 0.0
            && self.max_current_na <= CEILING_CURRENT_NA)
        {
            return Err(AlgoError::invalid(
                "max_current_na",
                format!(
                    "{} nA is outside (0, {CEILING_CURRENT_NA}] nA (Hybrot's hard ceiling)",
                    self.max_current_na
                ),
            ));
        }
        if self.max_pulse_ns == 0 || self.max_pulse_ns > CEILING_PULSE_NS {
            return Err(AlgoError::invalid(
                "max_pulse_ns",
                format!(
                    "{} ms is outside (0, {}] ms (Hybrot's hard ceiling)",
                    self.max_pulse_ns as f64 / 1e6,
                    CEILING_PULSE_NS / 1_000_000
                ),
            ));
        }
        if !(self.max_duty > 0.0 && self.max_duty <= 1.0) {
            return Err(AlgoError::invalid(
                "max_duty",
                format!("{} is outside (0, 1]", self.max_duty),
            ));
        }
        if self.duty_window_ns == 0 {
            return Err(AlgoError::invalid("duty_window_ns", "must be > 0"));
        }
        if self.watchdog_ns == 0 || self.watchdog_ns > CEILING_WATCHDOG_NS {
            return Err(AlgoError::invalid(
                "watchdog_ns",
                format!(
                    "{} ms is outside (0, {}] ms (Hybrot's hard ceiling)",
                    self.watchdog_ns as f64 / 1e6,
                    CEILING_WATCHDOG_NS / 1_000_000
                ),
            ));
        }
        Ok(())
    }

    /// Allowed on-time per window, in ns.
    pub fn duty_budget_ns(&self) -> u64 {
        ((self.max_duty * self.duty_window_ns as f64).floor() as u64).min(self.duty_window_ns)
    }
}

/// What the controller asks for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Request {
    /// Feeds the watchdog only.
    Heartbeat,
    /// `current_na` for `duration_ns`, then 0. Replaces whatever is on.
    Pulse { current_na: f32, duration_ns: u64 },
    /// `current_na` until changed (bounded by the watchdog and the duty limit).
    Level { current_na: f32 },
}

/// Why the output changed: the one reason type, from the planner to the wire
/// (`OutputWrite::reason`, the discriminants) to the recordings' text
/// ([`WriteReason::name`]).
///
/// One enum rather than a planner subset mapped into a wire reason: the planner
/// produces every variant but [`WriteReason::Passthrough`] and
/// [`WriteReason::Guard`], which the injection stage (a passthrough policy's
/// command) and the acquisition stage's guard set themselves; everything that reads
/// a reason (status, recorder, analysis) treats all nine alike, and a second enum
/// would need a mapping with a passthrough special case beside it.
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum WriteReason {
    /// A request set the value.
    Command = 0,
    /// A pulse reached its (possibly shortened) end.
    PulseEnd = 1,
    /// No request for longer than the watchdog period.
    Watchdog = 2,
    /// Orderly stop.
    Shutdown = 3,
    /// Stop because something failed.
    Error = 4,
    /// A passthrough policy's command (the input copied to the output); set by the
    /// injection stage, never by the planner.
    Passthrough = 5,
    /// A level ran out of duty allowance.
    DutyLimit = 6,
    /// Written by the acquisition stage's guard after the injection stage died;
    /// never by the planner.
    Guard = 7,
    /// The acquisition stopped delivering samples: current must not stay on a
    /// preparation nobody observes.
    DataStopped = 8,
}

impl WriteReason {
    /// Every reason, in wire order.
    pub const ALL: [WriteReason; 9] = [
        WriteReason::Command,
        WriteReason::PulseEnd,
        WriteReason::Watchdog,
        WriteReason::Shutdown,
        WriteReason::Error,
        WriteReason::Passthrough,
        WriteReason::DutyLimit,
        WriteReason::Guard,
        WriteReason::DataStopped,
    ];

    /// The wire value.
    pub fn as_u8(self) -> u8 {
        self as u8
    }

    /// The reason for a wire value, `None` for values other than 0..=8.
    pub fn from_u8(value: u8) -> Option<WriteReason> {
        Self::ALL.into_iter().find(|r| r.as_u8() == value)
    }

    /// The name recordings use ("command", "pulse-end", …; see docs/recording.md).
    pub fn name(self) -> &'static str {
        match self {
            WriteReason::Command => "command",
            WriteReason::PulseEnd => "pulse-end",
            WriteReason::Watchdog => "watchdog",
            WriteReason::Shutdown => "shutdown",
            WriteReason::Error => "error",
            WriteReason::Passthrough => "passthrough",
            WriteReason::DutyLimit => "duty-limit",
            WriteReason::Guard => "guard",
            WriteReason::DataStopped => "data-stopped",
        }
    }

    /// The reason [`WriteReason::name`] gives, or `None` (case-sensitive).
    pub fn from_name(name: &str) -> Option<WriteReason> {
        Self::ALL.into_iter().find(|r| r.name() == name)
    }
}

impl std::fmt::Display for WriteReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The on-time of an [`OutputPlanner`], as a restarted injection stage reloads it
/// (times ns, CLOCK_MONOTONIC).
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct DutyRecord {
    /// Closed on-intervals `[start, end)`, ns.
    pub closed: Vec<(u64, u64)>,
    /// Start of the on-interval still open when the record was taken.
    pub open_since: Option<u64>,
}

impl crate::persistent::Persistent for DutyRecord {
    const VERSION: u32 = 1;

    /// Every closed interval ends at or after its start.
    fn is_usable(&self) -> bool {
        self.closed.iter().all(|(s, e)| e >= s)
    }
}

impl DutyRecord {
    /// The record to assume when none can be read: on for the whole window before
    /// `now_ns`, so no current flows until a window has passed.
    pub fn worst_case(now_ns: u64, window_ns: u64) -> Self {
        Self {
            closed: vec![(now_ns.saturating_sub(window_ns), now_ns)],
            open_since: None,
        }
    }
}

/// How fresh the acquired data is, for the injection stage: the newest sample's
/// acquisition time against a limit. Stale data (acquisition stopped, hung or died)
/// means the output goes to 0.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DataFreshness {
    limit_ns: u64,
    newest_ns: Option<u64>,
}

impl DataFreshness {
    pub fn new(limit_ns: u64) -> Self {
        Self {
            limit_ns,
            newest_ns: None,
        }
    }

    /// Notes a sample acquired at `t_acq_ns`.
    pub fn note(&mut self, t_acq_ns: u64) {
        self.newest_ns = Some(self.newest_ns.map_or(t_acq_ns, |n| n.max(t_acq_ns)));
    }

    /// When the data goes stale unless more arrives; `None` before the first sample
    /// (no data yet is not stale data: the pipeline may be starting).
    pub fn deadline(&self) -> Option<u64> {
        self.newest_ns.map(|t| t.saturating_add(self.limit_ns))
    }

    pub fn stale(&self, now_ns: u64) -> bool {
        self.deadline().is_some_and(|d| now_ns > d)
    }
}

/// A value to write to the output.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OutputChange {
    pub current_na: f32,
    /// A limit changed what was asked.
    pub clamped: bool,
    pub reason: WriteReason,
    /// The cause id of the request this value stems from (for timer-driven changes, the
    /// request that set the value being ended).
    pub cause: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Mode {
    Off,
    Pulse,
    Level,
}

/// Default capacity of the on-interval history.
pub const DEFAULT_HISTORY: usize = 256;

#[derive(Debug, Clone)]
pub struct OutputPlanner {
    limits: SafetyLimits,
    budget_ns: u64,
    output: f32,
    mode: Mode,
    /// Pulse end or duty exhaustion of the current output.
    end_ns: Option<u64>,
    last_feed_ns: Option<u64>,
    /// Start of the on-interval not yet recorded. It stays set after `force_zero`
    /// (which has no time) until the next timed call closes it, so that the unknown
    /// stretch is counted as on-time rather than lost.
    open_start: Option<u64>,
    /// Closed on-intervals `[start, end)` in time order; capacity fixed in `new`.
    history: VecDeque<(u64, u64)>,
    capacity: usize,
    now_ns: u64,
    cause: u64,
    clamp_count: u64,
}

impl OutputPlanner {
    pub fn new(limits: SafetyLimits) -> Result<Self, AlgoError> {
        Self::with_history_capacity(limits, DEFAULT_HISTORY)
    }

    /// As [`OutputPlanner::new`] with a given number of remembered on-intervals
    /// (>= 2). When the history is full the two oldest intervals are merged, gap
    /// included, which can only overstate the on-time.
    pub fn with_history_capacity(limits: SafetyLimits, capacity: usize) -> Result<Self, AlgoError> {
        limits.validate()?;
        if capacity < 2 {
            return Err(AlgoError::invalid("capacity", "must be at least 2"));
        }
        Ok(Self {
            limits,
            budget_ns: limits.duty_budget_ns(),
            output: 0.0,
            mode: Mode::Off,
            end_ns: None,
            last_feed_ns: None,
            open_start: None,
            history: VecDeque::with_capacity(capacity),
            capacity,
            now_ns: 0,
            cause: 0,
            clamp_count: 0,
        })
    }

    pub fn limits(&self) -> SafetyLimits {
        self.limits
    }

    /// A request arriving at `now_ns` with the caller's `cause` id. Feeds the watchdog
    /// and returns the change to write if the output value changes. Any limit that
    /// alters the request sets `clamped` and is counted in [`Self::clamp_count`], even
    /// when the value does not change (then `None` is returned). A pulse or level
    /// replaces whatever is on; a zero current or zero duration turns the output off.
    pub fn request(&mut self, now_ns: u64, req: Request, cause: u64) -> Option<OutputChange> {
        let now = self.advance(now_ns);
        let before = self.output;
        let expired = self.expire(now);
        self.last_feed_ns = Some(now);
        let (target, clamped, mode, end) = match req {
            Request::Heartbeat => return expired,
            Request::Pulse {
                current_na,
                duration_ns,
            } => self.plan(now, current_na, Some(duration_ns)),
            Request::Level { current_na } => self.plan(now, current_na, None),
        };
        if clamped {
            self.clamp_count += 1;
        }
        self.set(now, target, mode, end);
        self.cause = cause;
        if self.output.to_bits() != before.to_bits() {
            Some(OutputChange {
                current_na: self.output,
                clamped,
                reason: WriteReason::Command,
                cause,
            })
        } else {
            None
        }
    }

    /// Works out (value, clamped, mode, end) for a pulse (`Some(duration)`) or a level.
    fn plan(
        &self,
        now: u64,
        current_na: f32,
        duration: Option<u64>,
    ) -> (f32, bool, Mode, Option<u64>) {
        const REFUSED: (f32, bool, Mode, Option<u64>) = (0.0, true, Mode::Off, None);
        if !current_na.is_finite() {
            return REFUSED;
        }
        let max = self.limits.max_current_na;
        let mut clamped = current_na.abs() > max;
        let value = current_na.clamp(-max, max);
        if value == 0.0 || duration == Some(0) {
            return (0.0, clamped, Mode::Off, None);
        }
        match duration {
            Some(d) => {
                let want = d.min(self.limits.max_pulse_ns);
                clamped |= want < d;
                let allowed = self.max_on(now, want);
                if allowed == 0 {
                    return REFUSED;
                }
                clamped |= allowed < want;
                (
                    value,
                    clamped,
                    Mode::Pulse,
                    Some(now.saturating_add(allowed)),
                )
            }
            None => {
                if self.budget_ns >= self.limits.duty_window_ns {
                    return (value, clamped, Mode::Level, None);
                }
                let allowed = self.max_on(now, self.limits.duty_window_ns);
                if allowed == 0 {
                    return REFUSED;
                }
                (
                    value,
                    clamped,
                    Mode::Level,
                    Some(now.saturating_add(allowed)),
                )
            }
        }
    }

    /// Must be called at or after [`Self::next_deadline`]: ends pulses, levels out of
    /// duty allowance, and outputs whose watchdog expired.
    pub fn tick(&mut self, now_ns: u64) -> Option<OutputChange> {
        let now = self.advance(now_ns);
        self.expire(now)
    }

    /// The earliest time `tick` must run, if the output is on.
    pub fn next_deadline(&self) -> Option<u64> {
        if self.output == 0.0 {
            return None;
        }
        let wd = self.watchdog_deadline();
        Some(self.end_ns.map_or(wd, |e| e.min(wd)))
    }

    /// Output to 0 with `reason` (normally Shutdown or Error); `None` if already 0.
    /// Without a time the on-interval is closed at the next timed call, so prefer
    /// [`Self::force_zero_at`] when the time is known.
    pub fn force_zero(&mut self, reason: WriteReason) -> Option<OutputChange> {
        if self.output == 0.0 {
            return None;
        }
        self.output = 0.0;
        self.mode = Mode::Off;
        self.end_ns = None;
        Some(OutputChange {
            current_na: 0.0,
            clamped: false,
            reason,
            cause: self.cause,
        })
    }

    /// [`Self::force_zero`] at a known time.
    pub fn force_zero_at(&mut self, now_ns: u64, reason: WriteReason) -> Option<OutputChange> {
        let now = self.advance(now_ns);
        let change = self.force_zero(reason);
        self.close_pending(now);
        change
    }

    pub fn current_na(&self) -> f32 {
        self.output
    }

    /// Requests that a limit altered (or refused).
    pub fn clamp_count(&self) -> u64 {
        self.clamp_count
    }

    /// What a restarted injection stage must inherit so that a restart cannot reset
    /// the duty limit: the closed on-intervals that can still fall in a future
    /// window, and the start of the open one, if the output is on.
    pub fn duty_record(&self) -> DutyRecord {
        DutyRecord {
            closed: self.history.iter().copied().collect(),
            open_since: self.open_start,
        }
    }

    /// Takes over the on-time an earlier process recorded (the output itself
    /// starts at 0). An interval that was still open when that process ended is
    /// counted as on until `now_ns`: when exactly the output went to 0 after a
    /// death is not known here, so the dead time is charged, which can only
    /// overstate the on-time.
    pub fn restore(&mut self, record: &DutyRecord, now_ns: u64) {
        let now = now_ns.max(self.now_ns);
        let mut intervals: Vec<(u64, u64)> = record
            .closed
            .iter()
            .copied()
            .chain(record.open_since.map(|s| (s, now)))
            .map(|(s, e)| (s.min(now), e.min(now)))
            .collect();
        intervals.sort_unstable();
        for (s, e) in intervals {
            self.record(s, e);
        }
        self.now_ns = now;
    }

    /// Recorded on-time in `[now − window, now]` (for monitoring).
    pub fn on_time_in_window_ns(&self, now_ns: u64) -> u64 {
        let now = now_ns.max(self.now_ns);
        self.on_time(now.saturating_sub(self.limits.duty_window_ns), now, now)
    }

    fn advance(&mut self, now_ns: u64) -> u64 {
        let now = now_ns.max(self.now_ns);
        self.now_ns = now;
        self.close_pending(now);
        now
    }

    fn close_pending(&mut self, now: u64) {
        if self.output == 0.0 {
            if let Some(start) = self.open_start.take() {
                self.record(start, now);
            }
        }
    }

    fn watchdog_deadline(&self) -> u64 {
        // An output is only ever set by a request, so the feed time exists when on.
        self.last_feed_ns
            .unwrap_or(self.now_ns)
            .saturating_add(self.limits.watchdog_ns)
    }

    /// Applies due deadlines at `now`; returns the resulting change, if any.
    fn expire(&mut self, now: u64) -> Option<OutputChange> {
        if self.output == 0.0 {
            return None;
        }
        let wd = self.watchdog_deadline();
        let reason = match self.end_ns {
            Some(end) if end <= now && end <= wd => {
                if self.mode == Mode::Level {
                    WriteReason::DutyLimit
                } else {
                    WriteReason::PulseEnd
                }
            }
            _ if wd <= now => WriteReason::Watchdog,
            _ => return None,
        };
        let clamped = reason == WriteReason::DutyLimit;
        if clamped {
            self.clamp_count += 1;
        }
        self.set(now, 0.0, Mode::Off, None);
        Some(OutputChange {
            current_na: 0.0,
            clamped,
            reason,
            cause: self.cause,
        })
    }

    fn set(&mut self, now: u64, value: f32, mode: Mode, end: Option<u64>) {
        if value == 0.0 {
            if let Some(start) = self.open_start.take() {
                self.record(start, now);
            }
        } else if self.open_start.is_none() {
            self.open_start = Some(now);
        }
        self.output = value;
        self.mode = mode;
        self.end_ns = end;
    }

    fn record(&mut self, start: u64, end: u64) {
        if end <= start {
            return;
        }
        let horizon = end.saturating_sub(self.limits.duty_window_ns);
        // Intervals wholly before any window that can still end in the future.
        while self.history.front().is_some_and(|&(_, e)| e <= horizon) {
            self.history.pop_front();
        }
        if self.history.len() >= self.capacity {
            if let (Some((s0, _)), Some(second)) =
                (self.history.pop_front(), self.history.front_mut())
            {
                second.0 = s0;
            }
        }
        self.history.push_back((start, end));
    }

    /// On-time within `[a, b]`, counting the open interval as on until `now`.
    fn on_time(&self, a: u64, b: u64, now: u64) -> u64 {
        let overlap = |s: u64, e: u64| e.min(b).saturating_sub(s.max(a));
        let closed: u64 = self.history.iter().map(|&(s, e)| overlap(s, e)).sum();
        closed + self.open_start.map_or(0, |s| overlap(s, now))
    }

    /// The longest run (<= `want`) that may start (or continue) at `now`.
    fn max_on(&self, now: u64, want: u64) -> u64 {
        let w = self.limits.duty_window_ns;
        let cost = |l: u64| {
            let end = now.saturating_add(l);
            self.on_time(end.saturating_sub(w), now, now) + l
        };
        if cost(want) <= self.budget_ns {
            return want;
        }
        if cost(0) > self.budget_ns {
            return 0;
        }
        // cost is non-decreasing in l: the window loses old on-time at most as fast as
        // it gains new on-time.
        let (mut lo, mut hi) = (0u64, want);
        while hi - lo > 1 {
            let mid = lo + (hi - lo) / 2;
            if cost(mid) <= self.budget_ns {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        lo
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn write_reason_wire_values_and_names_round_trip_and_nothing_else_parses() {
        for (i, r) in WriteReason::ALL.into_iter().enumerate() {
            assert_eq!(usize::from(r.as_u8()), i);
            assert_eq!(WriteReason::from_u8(r.as_u8()), Some(r));
            assert_eq!(WriteReason::from_name(r.name()), Some(r));
            assert_eq!(r.to_string(), r.name());
        }
        let names: Vec<_> = WriteReason::ALL.iter().map(|r| r.name()).collect();
        assert_eq!(
            names,
            [
                "command",
                "pulse-end",
                "watchdog",
                "shutdown",
                "error",
                "passthrough",
                "duty-limit",
                "guard",
                "data-stopped"
            ]
        );
        for v in 9u8..=255 {
            assert_eq!(WriteReason::from_u8(v), None);
        }
        for bad in ["", "Command", "pulse_end", "pulseend", "guard ", "unknown"] {
            assert_eq!(WriteReason::from_name(bad), None, "{bad:?}");
        }
    }

    fn limits() -> SafetyLimits {
        SafetyLimits {
            max_current_na: 5.0,
            max_pulse_ns: 100 * MS,
            max_duty: 0.5,
            duty_window_ns: 1000 * MS,
            watchdog_ns: 300 * MS,
        }
    }

    fn pulse(current_na: f32, ms: u64) -> Request {
        Request::Pulse {
            current_na,
            duration_ns: ms * MS,
        }
    }

    #[test]
    fn a_restarted_planner_inherits_the_on_time() {
        let lim = SafetyLimits {
            watchdog_ns: 5_000 * MS,
            ..limits()
        };
        // 400 ms of a level, then the process dies with it on (at 400 ms).
        let mut p = OutputPlanner::new(lim).unwrap();
        p.request(0, Request::Level { current_na: 1.0 }, 1);
        let record = saved_and_reloaded(&p.duty_record()).unwrap();
        assert_eq!(record.open_since, Some(0));
        // Restarted at 450 ms: 450 ms charged (the dead 50 ms included), so of the
        // 500 ms budget per second only 50 ms are left.
        let mut q = OutputPlanner::new(lim).unwrap();
        q.restore(&record, 450 * MS);
        assert_eq!(q.on_time_in_window_ns(450 * MS), 450 * MS);
        q.request(450 * MS, Request::Level { current_na: 1.0 }, 2);
        assert_eq!(q.next_deadline(), Some(500 * MS));
        // Without the record, a fresh planner would allow the whole budget again.
        let mut fresh = OutputPlanner::new(lim).unwrap();
        fresh.request(450 * MS, Request::Level { current_na: 1.0 }, 2);
        assert_eq!(fresh.next_deadline(), Some(950 * MS));
    }

    /// The record as a restarted stage gets it back: serde's form, then the
    /// owner's check.
    pub(super) fn saved_and_reloaded(r: &DutyRecord) -> Option<DutyRecord> {
        use crate::persistent::Persistent;
        let text = serde_json::to_string(r).ok()?;
        serde_json::from_str::<DutyRecord>(&text)
            .ok()
            .filter(Persistent::is_usable)
    }

    #[test]
    fn a_duty_record_that_cannot_be_taken_over_is_refused() {
        use crate::persistent::Persistent;
        let backwards = DutyRecord {
            closed: vec![(1, 2), (9, 3)],
            open_since: None,
        };
        assert!(!backwards.is_usable());
        assert_eq!(saved_and_reloaded(&backwards), None);
        for bad in [
            "{\"closed\":[[5]],\"open_since\":null}",
            "{\"closed\":[[1,2]],\"open_since\":\"x\"}",
            "{\"closed\":[[-1,2]],\"open_since\":null}",
        ] {
            assert!(serde_json::from_str::<DutyRecord>(bad).is_err(), "{bad}");
        }
        let w = DutyRecord::worst_case(1_000, 300);
        assert_eq!(w.closed, vec![(700, 1_000)]);
    }

    proptest::proptest! {
        #[test]
        fn duty_records_round_trip(s in 0u64..u64::MAX / 2, len in 0u64..1_000_000, open in proptest::option::of(0u64..u64::MAX)) {
            let r = DutyRecord { closed: vec![(s, s + len)], open_since: open };
            proptest::prop_assert_eq!(saved_and_reloaded(&r), Some(r));
        }
    }

    #[test]
    fn data_goes_stale_only_after_it_has_flowed_and_then_stopped() {
        let mut f = DataFreshness::new(300 * MS);
        assert!(!f.stale(10_000 * MS), "no data yet is not stale");
        assert_eq!(f.deadline(), None);
        f.note(1_000 * MS);
        f.note(900 * MS); // out of order: the newest counts
        assert_eq!(f.deadline(), Some(1_300 * MS));
        assert!(!f.stale(1_300 * MS));
        assert!(f.stale(1_300 * MS + 1));
        f.note(1_200 * MS);
        assert!(!f.stale(1_400 * MS));
    }

    #[test]
    fn validate_rejects_bad_limits() {
        assert!(limits().validate().is_ok());
        let bad = [
            SafetyLimits {
                max_current_na: 0.0,
                ..limits()
            },
            SafetyLimits {
                max_current_na: f32::INFINITY,
                ..limits()
            },
            SafetyLimits {
                max_pulse_ns: 0,
                ..limits()
            },
            SafetyLimits {
                max_duty: 0.0,
                ..limits()
            },
            SafetyLimits {
                max_duty: 1.5,
                ..limits()
            },
            SafetyLimits {
                max_duty: f64::NAN,
                ..limits()
            },
            SafetyLimits {
                duty_window_ns: 0,
                ..limits()
            },
            SafetyLimits {
                watchdog_ns: 0,
                ..limits()
            },
            // Just above each hard ceiling.
            SafetyLimits {
                max_current_na: CEILING_CURRENT_NA * 1.001,
                ..limits()
            },
            SafetyLimits {
                max_pulse_ns: CEILING_PULSE_NS + 1,
                ..limits()
            },
            SafetyLimits {
                watchdog_ns: CEILING_WATCHDOG_NS + 1,
                ..limits()
            },
        ];
        for b in bad {
            assert!(OutputPlanner::new(b).is_err(), "{b:?}");
        }
        // The ceilings themselves are allowed.
        let at_ceilings = SafetyLimits {
            max_current_na: CEILING_CURRENT_NA,
            max_pulse_ns: CEILING_PULSE_NS,
            watchdog_ns: CEILING_WATCHDOG_NS,
            ..limits()
        };
        assert!(OutputPlanner::new(at_ceilings).is_ok());
    }

    #[test]
    fn pulse_runs_and_ends() {
        let mut p = OutputPlanner::new(limits()).unwrap();
        let c = p.request(10 * MS, pulse(-2.0, 50), 7).unwrap();
        assert_eq!(
            (c.current_na, c.clamped, c.reason, c.cause),
            (-2.0, false, WriteReason::Command, 7)
        );
        assert_eq!(p.next_deadline(), Some(60 * MS));
        assert_eq!(p.tick(59 * MS), None);
        let c = p.tick(60 * MS).unwrap();
        assert_eq!(
            (c.current_na, c.reason, c.cause),
            (0.0, WriteReason::PulseEnd, 7)
        );
        assert_eq!(p.next_deadline(), None);
        assert_eq!(p.clamp_count(), 0);
    }

    #[test]
    fn amplitude_and_length_are_clamped() {
        let mut p = OutputPlanner::new(limits()).unwrap();
        let c = p.request(0, pulse(-20.0, 500), 1).unwrap();
        assert_eq!((c.current_na, c.clamped), (-5.0, true));
        assert_eq!(p.next_deadline(), Some(100 * MS));
        assert_eq!(p.clamp_count(), 1);
        // Same clamped value again: no change to write, but the refusal is counted.
        assert_eq!(p.request(MS, pulse(-9.0, 10), 2), None);
        assert_eq!(p.clamp_count(), 2);
    }

    #[test]
    fn non_finite_current_is_refused() {
        let mut p = OutputPlanner::new(limits()).unwrap();
        assert_eq!(p.request(0, pulse(f32::NAN, 10), 1), None);
        assert_eq!(p.clamp_count(), 1);
        p.request(MS, Request::Level { current_na: 1.0 }, 2);
        let c = p
            .request(
                2 * MS,
                Request::Level {
                    current_na: f32::INFINITY,
                },
                3,
            )
            .unwrap();
        assert_eq!((c.current_na, c.clamped), (0.0, true));
    }

    #[test]
    fn watchdog_zeroes_a_silent_level() {
        let mut p = OutputPlanner::new(SafetyLimits {
            max_duty: 1.0,
            ..limits()
        })
        .unwrap();
        p.request(0, Request::Level { current_na: 1.0 }, 1);
        assert_eq!(p.next_deadline(), Some(300 * MS));
        assert_eq!(p.request(200 * MS, Request::Heartbeat, 2), None);
        assert_eq!(p.next_deadline(), Some(500 * MS));
        let c = p.tick(500 * MS).unwrap();
        assert_eq!(
            (c.current_na, c.reason, c.cause),
            (0.0, WriteReason::Watchdog, 1)
        );
    }

    #[test]
    fn level_is_cut_by_duty_limit() {
        let mut p = OutputPlanner::new(SafetyLimits {
            watchdog_ns: 5_000 * MS,
            ..limits()
        })
        .unwrap();
        p.request(0, Request::Level { current_na: 1.0 }, 1);
        assert_eq!(p.next_deadline(), Some(500 * MS));
        let c = p.tick(500 * MS).unwrap();
        assert_eq!((c.reason, c.clamped), (WriteReason::DutyLimit, true));
        // Allowance is exhausted right now: refused.
        assert_eq!(
            p.request(500 * MS, Request::Level { current_na: 1.0 }, 2),
            None
        );
        assert_eq!(p.current_na(), 0.0);
        // As the old on-time slides out, new on-time is allowed again.
        assert!(p
            .request(1000 * MS, Request::Level { current_na: 1.0 }, 3)
            .is_some());
        assert_eq!(p.next_deadline(), Some(1500 * MS));
    }

    #[test]
    fn pulses_are_shortened_then_refused_by_duty() {
        let lim = SafetyLimits {
            max_duty: 0.15,
            ..limits()
        };
        let mut p = OutputPlanner::new(lim).unwrap();
        p.request(0, pulse(1.0, 100), 1);
        p.tick(100 * MS);
        let c = p.request(200 * MS, pulse(1.0, 100), 2).unwrap();
        assert!(c.clamped);
        assert_eq!(p.next_deadline(), Some(250 * MS));
        p.tick(250 * MS);
        assert_eq!(p.request(300 * MS, pulse(1.0, 100), 3), None);
        assert_eq!(p.clamp_count(), 2);
        assert_eq!(p.on_time_in_window_ns(300 * MS), 150 * MS);
    }

    #[test]
    fn force_zero_and_shutdown() {
        let mut p = OutputPlanner::new(limits()).unwrap();
        assert_eq!(p.force_zero(WriteReason::Shutdown), None);
        p.request(0, pulse(3.0, 50), 4);
        let c = p.force_zero(WriteReason::Error).unwrap();
        assert_eq!(
            (c.current_na, c.reason, c.cause),
            (0.0, WriteReason::Error, 4)
        );
        assert_eq!(p.next_deadline(), None);
        // The untimed stop is counted as on until the next timed call.
        p.tick(20 * MS);
        assert_eq!(p.on_time_in_window_ns(30 * MS), 20 * MS);
    }

    #[test]
    fn overdue_deadline_is_applied_by_next_request() {
        let mut p = OutputPlanner::new(limits()).unwrap();
        p.request(0, pulse(1.0, 10), 1);
        let c = p.request(400 * MS, Request::Heartbeat, 2).unwrap();
        assert_eq!(c.reason, WriteReason::PulseEnd);
        assert_eq!(p.current_na(), 0.0);
    }

    #[test]
    fn full_history_is_merged_conservatively() {
        let lim = SafetyLimits {
            max_duty: 0.5,
            ..limits()
        };
        let mut p = OutputPlanner::with_history_capacity(lim, 2).unwrap();
        for k in 0..4u64 {
            p.request(k * 100 * MS, pulse(1.0, 10), k);
            p.tick(k * 100 * MS + 10 * MS);
        }
        // True on-time 40 ms; merged history may overstate but never understate it.
        assert!(p.on_time_in_window_ns(400 * MS) >= 40 * MS);
        assert!(OutputPlanner::with_history_capacity(lim, 1).is_err());
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod proptests {
    use super::*;
    use proptest::prelude::*;

    #[derive(Debug, Clone)]
    enum Op {
        Heartbeat,
        Pulse(f32, u64),
        Level(f32),
        Tick,
        ForceZero,
        /// The injection stage dies (the output goes to 0 at once, by the guard)
        /// and a new one starts from the persisted duty record, in text form.
        Restart,
    }

    fn op() -> impl Strategy<Value = Op> {
        let current = prop_oneof![
            -20.0f32..20.0,
            Just(0.0f32),
            Just(f32::NAN),
            Just(f32::INFINITY),
        ];
        prop_oneof![
            3 => Just(Op::Heartbeat),
            4 => (current.clone(), 0u64..400).prop_map(|(c, d)| Op::Pulse(c, d)),
            2 => current.prop_map(Op::Level),
            2 => Just(Op::Tick),
            1 => Just(Op::ForceZero),
            1 => Just(Op::Restart),
        ]
    }

    fn limits() -> impl Strategy<Value = SafetyLimits> {
        (
            0.5f32..10.0,
            1u64..200,
            0.05f64..1.0,
            50u64..1000,
            20u64..500,
        )
            .prop_map(
                |(max_current_na, pulse, max_duty, window, watchdog)| SafetyLimits {
                    max_current_na,
                    max_pulse_ns: pulse,
                    max_duty,
                    duty_window_ns: window,
                    watchdog_ns: watchdog,
                },
            )
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(300))]
        #[test]
        fn limits_hold_for_any_request_sequence(
            lim in limits(),
            ops in proptest::collection::vec((0u64..150, op()), 1..120),
            cap in 2usize..16,
        ) {
            let mut p = OutputPlanner::with_history_capacity(lim, cap).unwrap();
            let budget = lim.duty_budget_ns();
            let mut t = 0u64;
            // Observed output as a step function: on-intervals [start, end).
            let mut on: Vec<(u64, u64)> = Vec::new();
            let mut on_since: Option<u64> = None;
            let mut last_request: Option<u64> = None;
            let mut pulse_started: Option<u64> = None;
            let mut observe = |p: &OutputPlanner, at: u64, on: &mut Vec<(u64, u64)>| {
                let v = p.current_na();
                assert!(v.abs() <= lim.max_current_na, "|{v}| > {}", lim.max_current_na);
                match (v != 0.0, on_since) {
                    (true, None) => on_since = Some(at),
                    (false, Some(s)) => {
                        on.push((s, at));
                        on_since = None;
                    }
                    _ => {}
                }
            };
            for (dt, op) in ops {
                let next = t + dt;
                // Ticks exactly at deadlines up to the next operation.
                while let Some(d) = p.next_deadline() {
                    if d > next {
                        break;
                    }
                    let at = d.max(t);
                    p.tick(at);
                    t = at;
                    observe(&p, t, &mut on);
                    if p.current_na() == 0.0 {
                        pulse_started = None;
                    }
                }
                t = next;
                if let Some(r) = last_request {
                    if t >= r + lim.watchdog_ns {
                        prop_assert_eq!(p.current_na(), 0.0, "watchdog expired at {}", r + lim.watchdog_ns);
                    }
                }
                if let Some(s) = pulse_started {
                    prop_assert!(t - s <= lim.max_pulse_ns || p.current_na() == 0.0);
                }
                match op {
                    Op::Heartbeat => { p.request(t, Request::Heartbeat, 0); }
                    Op::Pulse(c, d) => {
                        p.request(t, Request::Pulse { current_na: c, duration_ns: d }, 0);
                    }
                    Op::Level(c) => { p.request(t, Request::Level { current_na: c }, 0); }
                    Op::Tick => { p.tick(t); }
                    Op::ForceZero => { p.force_zero_at(t, WriteReason::Shutdown); }
                    Op::Restart => {
                        let record = super::tests::saved_and_reloaded(&p.duty_record()).unwrap();
                        p = OutputPlanner::with_history_capacity(lim, cap).unwrap();
                        p.restore(&record, t);
                        last_request = None;
                    }
                }
                if matches!(op, Op::Heartbeat | Op::Pulse(..) | Op::Level(..)) {
                    last_request = Some(t);
                    pulse_started = None;
                }
                if matches!(op, Op::Pulse(..)) && p.current_na() != 0.0 {
                    pulse_started = Some(t);
                    let d = p.next_deadline().unwrap();
                    prop_assert!(d <= t + lim.max_pulse_ns);
                }
                if p.current_na() == 0.0 {
                    pulse_started = None;
                }
                observe(&p, t, &mut on);
            }
            if let Some(s) = on_since {
                // Run the output out to its deadline to close the last interval.
                while let Some(d) = p.next_deadline() {
                    let at = d.max(t);
                    p.tick(at);
                    t = at;
                }
                on.push((s, t));
            }
            // The maximum over sliding windows is reached at a window ending at some
            // interval's end.
            for &(_, e) in &on {
                let a = e.saturating_sub(lim.duty_window_ns);
                let total: u64 = on.iter().map(|&(s2, e2)| e2.min(e).saturating_sub(s2.max(a))).sum();
                prop_assert!(total <= budget, "on-time {} > budget {} in window ending {}", total, budget, e);
            }
        }
    }
}
