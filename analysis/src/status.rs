//! What `hybrot status` shows of a running pipeline, as data: each stage's
//! state, counters, message rate, CPU and memory; the loop's latency over the
//! whole run (defined as `hybrot latency` defines it, kept by the FSM and the
//! injection stage in HDR histograms and sent in their health); and the table. The CLI
//! gathers the raw readings (stage locks, health topics, /proc); the rules
//! that turn them into figures live here.

use std::fmt::Write as _;

use serde::Serialize;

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
    /// The stage's own latency since it started (FSM: sample to event;
    /// inject: onset to current), from its health report; `None` for a stage
    /// that measures none or has measured nothing yet.
    pub latency: Option<StageLatency>,
    /// The recorder: what the run's recording holds and the disk it is on.
    pub disk: Option<DiskView>,
}

/// The recorder's disk as `hybrot status` shows it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DiskView {
    pub recorded_bytes: u64,
    pub free_bytes: u64,
    /// Recording growth between the first and the last health report heard.
    pub bytes_per_s: Option<f64>,
    /// How long the free space lasts at that rate.
    pub time_left_s: Option<f64>,
}

impl DiskView {
    /// From the first and last health reports of the recorder (their stamps
    /// and byte counts); `None` before the recorder reported its disk.
    pub fn from_reports(first: (u64, u64), last: (u64, u64), free_bytes: u64) -> Option<Self> {
        let ((t0, b0), (t1, b1)) = (first, last);
        if b1 == 0 && free_bytes == 0 {
            return None;
        }
        let dt = t1.saturating_sub(t0) as f64 / 1e9;
        let bytes_per_s = (dt > 0.0).then(|| b1.saturating_sub(b0) as f64 / dt);
        Some(Self {
            recorded_bytes: b1,
            free_bytes,
            bytes_per_s,
            time_left_s: bytes_per_s
                .and_then(|r| hybrot_recording::space::time_left_s(free_bytes, r)),
        })
    }
}

/// A stage's latency over its whole life as its health reports it (an HDR
/// histogram in the stage: percentiles at most 2^-10 above the exact values).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StageLatency {
    pub count: u64,
    pub p50_ns: u64,
    pub p99_ns: u64,
    pub max_ns: u64,
}

impl StageLatency {
    /// From a health report's fields; `None` when it counted nothing.
    pub fn from_health(count: u64, p50_ns: u64, p99_ns: u64, max_ns: u64) -> Option<Self> {
        (count > 0).then_some(Self {
            count,
            p50_ns,
            p99_ns,
            max_ns,
        })
    }
}

/// The loop's latency as `hybrot latency` defines it, over the whole run so
/// far: the FSM's and the injection stage's own histograms (since each last
/// started: a restarted stage starts its histogram again).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LatencyView {
    /// t_pub − t_acq of FSM events (sample to event).
    pub event_processing: Option<StageLatency>,
    /// t_write − t_acq_onset of outputs caused by an onset.
    pub reaction: Option<StageLatency>,
}

impl LatencyView {
    /// The FSM's and the injection stage's figures among `stages`.
    pub fn of(stages: &[StageStatus]) -> Self {
        let of = |name: &str| {
            stages
                .iter()
                .find(|s| s.stage == name)
                .and_then(|s| s.health.as_ref())
                .and_then(|h| h.latency)
        };
        Self {
            event_processing: of("fsm"),
            reaction: of("inject"),
        }
    }
}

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
        if let Some(d) = s.health.as_ref().and_then(|h| h.disk) {
            let _ = writeln!(
                out,
                "recording: {:.1} MB written, {:.1} GB free{}",
                d.recorded_bytes as f64 / 1e6,
                d.free_bytes as f64 / 1e9,
                match (d.bytes_per_s, d.time_left_s) {
                    (Some(r), Some(t)) =>
                        format!(", {:.0} kB/s: about {:.1} h left", r / 1e3, t / 3600.0),
                    _ => String::new(),
                }
            );
        }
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
    let figures = |l: Option<StageLatency>, unit_ns: f64, unit: &str| {
        l.map_or_else(
            || "-".to_string(),
            |l| {
                let u = |ns: u64| ns as f64 / unit_ns;
                format!(
                    "p50 {:.3} {unit}, p99 {:.3} {unit}, max {:.3} {unit} ({} since the stage started)",
                    u(l.p50_ns),
                    u(l.p99_ns),
                    u(l.max_ns),
                    l.count
                )
            },
        )
    };
    let _ = writeln!(
        out,
        "latency (whole run): event processing {}\n                     reaction {}",
        figures(latency.event_processing, 1e3, "us"),
        figures(latency.reaction, 1e6, "ms")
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
    fn the_latency_line_is_the_fsm_and_inject_stages_whole_run_figures() {
        assert_eq!(
            HealthView::rate_per_s(0, 0, 2_000_000_000, 20_000),
            Some(10_000.0)
        );
        assert_eq!(HealthView::rate_per_s(5, 0, 5, 10), None);
        assert_eq!(StageLatency::from_health(0, 5, 5, 5), None);
        let stage = |name, latency| StageStatus {
            stage: name,
            alive: true,
            pid: Some(1),
            health: Some(HealthView {
                latency,
                ..health(0)
            }),
            cpu_percent: None,
            resident_mib: None,
        };
        let stages = [
            stage(
                "fsm",
                StageLatency::from_health(1000, 21_500, 80_000, 900_000),
            ),
            stage(
                "inject",
                StageLatency::from_health(40, 250_000, 410_000, 2_000_000),
            ),
            stage("window", None),
        ];
        let view = LatencyView::of(&stages);
        assert_eq!(view.event_processing.map(|l| l.count), Some(1000));
        assert_eq!(view.reaction.map(|l| l.p50_ns), Some(250_000));
        let text = render("p", &stages, &view);
        assert!(
            text.contains(
                "event processing p50 21.500 us, p99 80.000 us, max 900.000 us (1000 since"
            ),
            "{text}"
        );
        assert!(
            text.contains("reaction p50 0.250 ms, p99 0.410 ms"),
            "{text}"
        );
    }

    fn health(unwritten: u64) -> HealthView {
        HealthView {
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
            latency: None,
            disk: None,
        }
    }

    #[test]
    fn the_recorder_line_says_how_long_the_disk_lasts() {
        assert_eq!(DiskView::from_reports((0, 0), (1, 0), 0), None);
        // 100 kB in 2 s: 50 kB/s; 180 MB free last an hour.
        let d = DiskView::from_reports((0, 1_000_000), (2_000_000_000, 1_100_000), 180_000_000)
            .unwrap();
        assert_eq!(d.bytes_per_s, Some(50_000.0));
        assert_eq!(d.time_left_s, Some(3600.0));
        let stage = StageStatus {
            stage: "record",
            alive: true,
            pid: Some(3),
            health: Some(HealthView {
                disk: Some(d),
                ..health(0)
            }),
            cpu_percent: None,
            resident_mib: None,
        };
        let text = render("p", &[stage], &LatencyView::of(&[]));
        assert!(
            text.contains("recording: 1.1 MB written, 0.2 GB free, 50 kB/s: about 1.0 h left"),
            "{text}"
        );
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
        let text = render("p", &stages, &LatencyView::of(&stages));
        assert!(text.contains("acquire    dead"), "{text}");
        assert!(text.contains("event processing -"), "{text}");
        assert!(text.contains("reaction -"), "{text}");
    }

    #[test]
    fn a_recorder_that_could_not_write_is_shown_loudly() {
        let stage = |unwritten| StageStatus {
            stage: "record",
            alive: true,
            pid: Some(7),
            health: Some(health(unwritten)),
            cpu_percent: None,
            resident_mib: None,
        };
        let view = LatencyView::of(&[]);
        let text = render("p", &[stage(0)], &view);
        assert!(!text.contains("RECORDING STOPPED"), "{text}");
        let text = render("p", &[stage(42)], &view);
        assert!(
            text.contains("record: RECORDING STOPPED: 42 messages not written"),
            "{text}"
        );
    }
}
