//! What `hybrot status` shows of a running pipeline, as data: each stage's
//! state, counters, message rate, CPU and memory; the loop's recent latency
//! medians (defined as `hybrot latency` defines them); and the table. The CLI
//! gathers the raw readings (stage locks, health topics, /proc); the rules
//! that turn them into figures live here.

use std::collections::VecDeque;
use std::fmt::Write as _;

use serde::Serialize;

use crate::stats::Distribution;

/// One stage as `hybrot status` reports it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StageStatus {
    pub stage: &'static str,
    /// Holds its stage lock now.
    pub alive: bool,
    pub pid: Option<u32>,
    /// Its newest health report, if one came while we listened.
    pub health: Option<HealthView>,
    /// User + system CPU over the sampling interval, % of one core.
    pub cpu_percent: Option<f64>,
    pub resident_mib: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HealthView {
    pub uptime_s: f64,
    pub messages_in: u64,
    pub messages_out: u64,
    /// Messages per second over the sampling interval (needs two reports).
    pub messages_in_per_s: Option<f64>,
    pub drops: u64,
    pub missed_deadlines: u64,
    pub ring_overflows: u64,
    pub card_overruns: u64,
    pub restarts: u64,
    pub last_sample: u64,
    /// The recorder: messages not written since a write failed (a full disk).
    pub unwritten: u64,
}

/// The loop's latency as `hybrot latency` defines it, over the recent messages.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LatencyView {
    /// Median of t_pub − t_acq of FSM events (sample to event), µs.
    pub event_processing_us_p50: Option<f64>,
    pub events: usize,
    /// Median of t_write − t_acq_onset of outputs caused by an onset, ms.
    pub reaction_ms_p50: Option<f64>,
    pub reactions: usize,
}

/// How many of the newest values the medians are taken over.
pub const LATENCY_WINDOW: usize = 256;

impl HealthView {
    /// Messages per second between two health reports of one process (their
    /// monotonic stamps and input counters); `None` without time between them.
    pub fn rate_per_s(first_t_ns: u64, first_in: u64, last_t_ns: u64, last_in: u64) -> Option<f64> {
        let dt = last_t_ns.saturating_sub(first_t_ns) as f64 / 1e9;
        (dt > 0.0).then(|| last_in.saturating_sub(first_in) as f64 / dt)
    }
}

/// CPU use over an interval, % of one core, from a process's utime + stime
/// before and after (clock ticks).
pub fn cpu_percent(before_ticks: u64, after_ticks: u64, ticks_per_s: f64, elapsed_s: f64) -> f64 {
    after_ticks.saturating_sub(before_ticks) as f64 / ticks_per_s.max(1.0) / elapsed_s.max(1e-9)
        * 100.0
}

/// utime + stime (clock ticks) from the text of `/proc/PID/stat`.
pub fn cpu_ticks_of_stat(stat: &str) -> Option<u64> {
    // Fields after the command name (which may contain spaces) start after ')'.
    let rest = stat.rsplit_once(')')?.1;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    // utime and stime are fields 14 and 15 of the whole line: 12 and 13 here.
    let utime: u64 = fields.get(11)?.parse().ok()?;
    let stime: u64 = fields.get(12)?.parse().ok()?;
    Some(utime + stime)
}

/// The newest latencies of a running loop: FSM events' t_pub − t_acq (µs) and
/// command outputs' t_write − t_acq_onset (ms), each over the last
/// [`LATENCY_WINDOW`] values.
#[derive(Debug, Clone, Default)]
pub struct RecentLatencies {
    event_us: VecDeque<f64>,
    reaction_ms: VecDeque<f64>,
}

fn push(q: &mut VecDeque<f64>, v: f64) {
    if q.len() == LATENCY_WINDOW {
        q.pop_front();
    }
    q.push_back(v);
}

/// The nearest-rank median, as `hybrot latency` computes its p50.
fn median(values: &VecDeque<f64>) -> Option<f64> {
    Distribution::from_values(values.iter().copied().collect()).map(|d| d.p50)
}

impl RecentLatencies {
    pub fn event(&mut self, t_acq_ns: u64, t_pub_ns: u64) {
        push(
            &mut self.event_us,
            t_pub_ns.saturating_sub(t_acq_ns) as f64 / 1e3,
        );
    }

    /// An output a burst onset caused (a command, not a fail-safe write).
    pub fn reaction(&mut self, t_acq_onset_ns: u64, t_write_ns: u64) {
        push(
            &mut self.reaction_ms,
            t_write_ns.saturating_sub(t_acq_onset_ns) as f64 / 1e6,
        );
    }

    pub fn view(&self) -> LatencyView {
        LatencyView {
            event_processing_us_p50: median(&self.event_us),
            events: self.event_us.len(),
            reaction_ms_p50: median(&self.reaction_ms),
            reactions: self.reaction_ms.len(),
        }
    }
}

pub fn render(prefix: &str, stages: &[StageStatus], latency: &LatencyView) -> String {
    let mut out = format!(
        "pipeline {prefix}\n{:<9} {:>5} {:>8} {:>9} {:>10} {:>7} {:>7} {:>9} {:>6} {:>8}\n",
        "stage",
        "state",
        "pid",
        "uptime s",
        "in/s",
        "drops",
        "missed",
        "restarts",
        "cpu %",
        "rss MiB"
    );
    for s in stages {
        let dash = || "-".to_string();
        let h = s.health.as_ref();
        let _ = writeln!(
            out,
            "{:<9} {:>5} {:>8} {:>9} {:>10} {:>7} {:>7} {:>9} {:>6} {:>8}",
            s.stage,
            if s.alive { "alive" } else { "dead" },
            s.pid.map_or_else(dash, |p| p.to_string()),
            h.map_or_else(dash, |h| format!("{:.1}", h.uptime_s)),
            h.and_then(|h| h.messages_in_per_s)
                .map_or_else(dash, |r| format!("{r:.0}")),
            h.map_or_else(dash, |h| h.drops.to_string()),
            h.map_or_else(dash, |h| h.missed_deadlines.to_string()),
            h.map_or_else(dash, |h| h.restarts.to_string()),
            s.cpu_percent.map_or_else(dash, |c| format!("{c:.1}")),
            s.resident_mib.map_or_else(dash, |m| format!("{m:.1}")),
        );
    }
    for s in stages {
        if let Some(h) = s.health.as_ref().filter(|h| h.unwritten > 0) {
            let _ = writeln!(
                out,
                "{}: RECORDING STOPPED: {} messages not written (a write failed: see its log)",
                s.stage, h.unwritten
            );
        }
    }
    let p50 = |v: Option<f64>, unit: &str, n: usize| {
        v.map_or_else(|| "-".to_string(), |v| format!("{v:.3} {unit} (last {n})"))
    };
    let _ = writeln!(
        out,
        "latency p50: event processing {}, reaction {}",
        p50(latency.event_processing_us_p50, "us", latency.events),
        p50(latency.reaction_ms_p50, "ms", latency.reactions)
    );
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    fn cpu_ticks_are_read_after_a_command_name_with_spaces() {
        let stat = "42 (hybrot acq) S 1 42 42 0 -1 4194560 100 0 0 0 70 30 0 0 20 0 1 0";
        assert_eq!(cpu_ticks_of_stat(stat), Some(100));
        assert_eq!(cpu_ticks_of_stat("garbage"), None);
        // 50 ticks of 100 per second over 1 s: half a core.
        assert_eq!(cpu_percent(100, 150, 100.0, 1.0), 50.0);
    }

    #[test]
    fn latency_medians_cover_only_the_newest_window() {
        let mut l = RecentLatencies::default();
        assert_eq!(l.view().event_processing_us_p50, None);
        for _ in 0..LATENCY_WINDOW {
            l.event(0, 1_000_000);
        }
        for _ in 0..LATENCY_WINDOW / 2 + 1 {
            l.event(0, 2_000);
        }
        let v = l.view();
        assert_eq!(v.events, LATENCY_WINDOW);
        assert_eq!(v.event_processing_us_p50, Some(2.0));
        l.reaction(1_000_000, 251_000_000);
        assert_eq!(l.view().reaction_ms_p50, Some(250.0));
        assert_eq!(
            HealthView::rate_per_s(0, 0, 2_000_000_000, 20_000),
            Some(10_000.0)
        );
        assert_eq!(HealthView::rate_per_s(5, 0, 5, 10), None);
    }

    #[test]
    fn the_table_shows_a_dead_stage_with_dashes() {
        let stages = [StageStatus {
            stage: "acquire",
            alive: false,
            pid: None,
            health: None,
            cpu_percent: None,
            resident_mib: None,
        }];
        let text = render("p", &stages, &RecentLatencies::default().view());
        assert!(text.contains("acquire    dead"), "{text}");
        assert!(text.contains("event processing -, reaction -"), "{text}");
    }

    #[test]
    fn a_recorder_that_could_not_write_is_shown_loudly() {
        let health = |unwritten| HealthView {
            uptime_s: 10.0,
            messages_in: 100,
            messages_out: 50,
            messages_in_per_s: None,
            drops: 0,
            missed_deadlines: 0,
            ring_overflows: 0,
            card_overruns: 0,
            restarts: 0,
            last_sample: 99,
            unwritten,
        };
        let stage = |unwritten| StageStatus {
            stage: "record",
            alive: true,
            pid: Some(7),
            health: Some(health(unwritten)),
            cpu_percent: None,
            resident_mib: None,
        };
        let view = RecentLatencies::default().view();
        let text = render("p", &[stage(0)], &view);
        assert!(!text.contains("RECORDING STOPPED"), "{text}");
        let text = render("p", &[stage(42)], &view);
        assert!(
            text.contains("record: RECORDING STOPPED: 42 messages not written"),
            "{text}"
        );
    }
}
