//! Loopback analysis: an input square wave is passed through to the output
//! card and read back on an echo channel.
//!
//! Definitions (mirrored by `scripts/check_recording.py`):
//! * midpoint = (min + max)/2 of the input channel over the whole recording
//!   (f32 values widened to f64); a sample is "high" when its value > midpoint.
//! * an edge is at sample k when samples k−1 and k both exist and differ in
//!   level; k is the first sample showing the new level. Edges with k within
//!   20 samples of the first or last input sample are ignored.
//! * passthrough: the first `/inject/output` with reason "passthrough" and
//!   trace.origin_sample == k; passthrough_us = (t_write_ns − trace.t_acq_ns)/1e3,
//!   and passthrough_periods = passthrough_us / sample_period_us.
//! * echo: the first j in k..=k+20 where echo samples j−1 and j exist and the
//!   echo crosses the *input's* midpoint in the edge's direction (j is the
//!   first sample at the new level); echo delay = j − k samples. The input's
//!   midpoint is used so that a dead echo channel shows up as missed edges
//!   rather than as crossings of its own noise.
//! * an edge is missed when it has no passthrough write or no echo.

use std::collections::HashMap;
use std::fmt::Write as _;

use serde::{Deserialize, Serialize};

use crate::latency::{diff_ns, dist_header, dist_line, sample_rate_hz};
use crate::stats::Distribution;
use hybrot_algo::WriteReason;
use hybrot_recording::records::OutputRecord;
use hybrot_recording::Recording;

/// Edges this close to either end are ignored, and echoes are searched this far.
pub const EDGE_MARGIN_SAMPLES: u64 = 20;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LoopbackReport {
    /// Channel names the report was computed for (so a checker can redo it).
    pub input_channel: String,
    pub echo_channel: String,
    pub edges: usize,
    pub edges_missed: usize,
    pub passthrough_us: Option<Distribution>,
    pub passthrough_periods: Option<Distribution>,
    pub echo_delay_samples: Option<Distribution>,
    pub sample_period_us: f64,
    /// How much the machine stalled threads during the run (put beside any tail).
    pub stall_baseline: Option<crate::latency::StallSummary>,
    pub missed_deadlines: Option<u64>,
    /// Coverage and timing of the samples (absent in reports made before it existed).
    #[serde(default)]
    pub sample_clock: Option<crate::sample_clock::SampleClockStats>,
}

/// (sample index, value) of one channel, in file order.
fn channel_series(rec: &Recording, name: &str) -> Vec<(u64, f64)> {
    let mut out = Vec::new();
    for block in &rec.samples {
        if let Some(values) = block.channels.get(name) {
            out.extend(
                values
                    .iter()
                    .enumerate()
                    .map(|(i, v)| (block.first_sample + i as u64, f64::from(*v))),
            );
        }
    }
    out
}

fn midpoint(series: &[(u64, f64)]) -> Option<f64> {
    let mut values = series.iter().map(|(_, v)| *v).filter(|v| !v.is_nan());
    let first = values.next()?;
    let (min, max) = values.fold((first, first), |(lo, hi), v| (lo.min(v), hi.max(v)));
    Some((min + max) / 2.0)
}

/// (k, rising) for every level change between consecutive samples.
fn crossings(series: &[(u64, f64)], mid: f64) -> Vec<(u64, bool)> {
    series
        .windows(2)
        .filter(|w| w[1].0 == w[0].0 + 1)
        .filter_map(|w| {
            let (before, after) = (w[0].1 > mid, w[1].1 > mid);
            (before != after).then_some((w[1].0, after))
        })
        .collect()
}

pub fn loopback_report(rec: &Recording, input_channel: &str, echo_channel: &str) -> LoopbackReport {
    let sample_period_us = 1e6 / sample_rate_hz(rec);
    let input = channel_series(rec, input_channel);
    let echo = channel_series(rec, echo_channel);
    let mut report = LoopbackReport {
        input_channel: input_channel.into(),
        echo_channel: echo_channel.into(),
        edges: 0,
        edges_missed: 0,
        passthrough_us: None,
        passthrough_periods: None,
        echo_delay_samples: None,
        sample_period_us,
        stall_baseline: crate::latency::stall_summary(rec),
        missed_deadlines: crate::latency::missed_deadlines(rec),
        sample_clock: crate::sample_clock::sample_clock_stats(rec),
    };
    let Some(mid) = midpoint(&input) else {
        return report;
    };
    let first = input.iter().map(|(k, _)| *k).min().unwrap_or(0);
    let last = input.iter().map(|(k, _)| *k).max().unwrap_or(0);

    let mut writes: HashMap<u64, &OutputRecord> = HashMap::new();
    for o in rec
        .outputs
        .iter()
        .filter(|o| o.reason == WriteReason::Passthrough.name())
    {
        writes.entry(o.trace.origin_sample).or_insert(o);
    }
    // Echo crossings sorted by sample, for a range search per edge.
    let mut echo_crossings = crossings(&echo, mid);
    echo_crossings.sort_by_key(|(j, _)| *j);

    let mut passthrough = Vec::new();
    let mut echo_delays = Vec::new();
    for (k, rising) in crossings(&input, mid) {
        if k < first.saturating_add(EDGE_MARGIN_SAMPLES)
            || k > last.saturating_sub(EDGE_MARGIN_SAMPLES)
        {
            continue;
        }
        report.edges += 1;
        let write = writes.get(&k);
        if let Some(w) = write {
            passthrough.push(diff_ns(w.t_write_ns, w.trace.t_acq_ns) / 1e3);
        }
        // The write that sample k causes reaches the card at tick k + 1 at the
        // earliest, so a crossing at k or before is a late echo of an earlier
        // edge (after a stall the injector can replay several edges within one
        // tick, and the card then shows only the last one).
        let start = echo_crossings.partition_point(|(j, _)| *j <= k);
        let echo_at = echo_crossings[start..]
            .iter()
            .take_while(|(j, _)| *j <= k + EDGE_MARGIN_SAMPLES)
            .find(|(_, r)| *r == rising)
            .map(|(j, _)| *j);
        if let Some(j) = echo_at {
            echo_delays.push((j - k) as f64);
        }
        if write.is_none() || echo_at.is_none() {
            report.edges_missed += 1;
        }
    }
    report.passthrough_periods =
        Distribution::from_values(passthrough.iter().map(|us| us / sample_period_us).collect());
    report.passthrough_us = Distribution::from_values(passthrough);
    report.echo_delay_samples = Distribution::from_values(echo_delays);
    report
}

pub fn render_loopback_text(report: &LoopbackReport) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "loopback {} -> {}: {} edges, {} missed (sample period {} us)",
        report.input_channel,
        report.echo_channel,
        report.edges,
        report.edges_missed,
        report.sample_period_us
    );
    dist_header(&mut out);
    dist_line(
        &mut out,
        "passthrough",
        report.passthrough_us.as_ref(),
        "us",
    );
    dist_line(
        &mut out,
        "passthrough (periods)",
        report.passthrough_periods.as_ref(),
        "samples",
    );
    dist_line(
        &mut out,
        "echo delay",
        report.echo_delay_samples.as_ref(),
        "samples",
    );
    crate::sample_clock::render_sample_clock(&mut out, report.sample_clock.as_ref());
    crate::latency::render_stalls(
        &mut out,
        report.stall_baseline.as_ref(),
        report.missed_deadlines,
    );
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use std::collections::BTreeMap;

    use super::*;
    use hybrot_recording::records::*;

    /// A square wave of period 100 samples on "in", echoed `delay` samples
    /// later on "echo", with passthrough writes `write_us` after acquisition
    /// for every sample except `skip_write`.
    fn loop_recording(n: u64, delay: u64, write_us: u64, skip_write: u64) -> Recording {
        let level = |k: i64| {
            if k >= 0 && (k / 50) % 2 == 1 {
                1.0f32
            } else {
                -1.0
            }
        };
        let mut rec = Recording::default();
        for start in (0..n).step_by(10) {
            let input: Vec<f32> = (start..start + 10).map(|k| level(k as i64)).collect();
            let echo: Vec<f32> = (start..start + 10)
                .map(|k| 0.5 * level(k as i64 - delay as i64))
                .collect();
            rec.samples.push(SamplesRecord {
                first_sample: start,
                count: 10,
                t_first_ns: start * 100_000,
                t_acq_ns: (start + 9) * 100_000,
                channels: BTreeMap::from([("in".to_string(), input), ("echo".to_string(), echo)]),
            });
        }
        for k in 0..n {
            if k == skip_write {
                continue;
            }
            rec.outputs.push(OutputRecord {
                seq: k,
                current_na: 0.0,
                volts: level(k as i64),
                channel: 0,
                t_write_ns: k * 100_000 + write_us * 1_000,
                cause_onset_sample: None,
                t_acq_onset_ns: None,
                clamped: false,
                reason: "passthrough".into(),
                trace: TraceRecord {
                    origin_sample: k,
                    t_acq_ns: k * 100_000,
                    stamps: vec![],
                },
            });
        }
        rec
    }

    #[test]
    fn edges_passthrough_and_echo() {
        // 1000 samples: edges at 50, 100, ..., 950; margin drops none of them
        // (first edge 50 >= 20, last 950 <= 979).
        let rec = loop_recording(1000, 3, 150, u64::MAX);
        let r = loopback_report(&rec, "in", "echo");
        assert_eq!(r.edges, 19);
        assert_eq!(r.edges_missed, 0);
        assert_eq!(r.sample_period_us, 100.0);
        let p = r.passthrough_us.as_ref().expect("writes");
        assert_eq!((p.count, p.min, p.max), (19, 150.0, 150.0));
        assert_eq!(r.passthrough_periods.as_ref().map(|d| d.p50), Some(1.5));
        let e = r.echo_delay_samples.as_ref().expect("echo");
        assert_eq!((e.count, e.p50), (19, 3.0));
        assert!(render_loopback_text(&r).contains("19 edges, 0 missed"));
    }

    #[test]
    fn a_crossing_on_the_edge_sample_is_not_its_echo() {
        // Echo "delay" 0: the echo channel equals the input, so every crossing sits on
        // its edge's own sample; none can be that edge's echo, and the next same-way
        // crossing is 100 samples later, outside the margin: every edge is missed.
        let rec = loop_recording(1000, 0, 150, u64::MAX);
        let r = loopback_report(&rec, "in", "echo");
        assert_eq!(r.edges, 19);
        assert_eq!(r.edges_missed, 19);
        assert!(r.echo_delay_samples.is_none());
        // One sample later is the earliest possible echo.
        let r = loopback_report(&loop_recording(1000, 1, 150, u64::MAX), "in", "echo");
        assert_eq!(
            r.echo_delay_samples.map(|e| (e.min, e.p50)),
            Some((1.0, 1.0))
        );
    }

    #[test]
    fn missing_write_or_late_echo_is_missed() {
        let rec = loop_recording(1000, 3, 150, 100);
        let r = loopback_report(&rec, "in", "echo");
        assert_eq!((r.edges, r.edges_missed), (19, 1));
        assert_eq!(r.passthrough_us.as_ref().map(|d| d.count), Some(18));
        // Echo 25 samples late: outside the 20-sample window, every edge missed.
        let rec = loop_recording(1000, 25, 150, u64::MAX);
        let r = loopback_report(&rec, "in", "echo");
        assert_eq!((r.edges, r.edges_missed), (19, 19));
        assert!(r.echo_delay_samples.is_none());
    }

    #[test]
    fn dead_echo_and_missing_channel() {
        let mut rec = loop_recording(1000, 3, 150, u64::MAX);
        for b in &mut rec.samples {
            b.channels.insert("echo".into(), vec![0.0; 10]);
        }
        let r = loopback_report(&rec, "in", "echo");
        assert_eq!(r.edges_missed, r.edges);
        let r = loopback_report(&rec, "nope", "echo");
        assert_eq!((r.edges, r.edges_missed), (0, 0));
    }

    #[test]
    fn edges_near_the_ends_are_ignored() {
        // 60 samples: the only edge is at 50 > 59 - 20.
        let rec = loop_recording(60, 3, 150, u64::MAX);
        assert_eq!(loopback_report(&rec, "in", "echo").edges, 0);
    }
}
