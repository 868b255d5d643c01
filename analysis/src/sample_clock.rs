//! Were the samples timed by their clock? Checks of `/acq/samples` alone.
//!
//! Definitions (mirrored by `scripts/check_recording.py`):
//! * coverage: every index from the lowest to the highest recorded sample should
//!   appear exactly once; `duplicates` counts indices seen again, `missing` indices
//!   never seen.
//! * offset of a block end (its first and its last sample, the two times a block
//!   record carries): `t − index × period`, with period = 1e9 / sample_rate_hz ns,
//!   minus the smallest such value in the recording, in µs. Samples stamped by a
//!   sample clock sit on one grid (offset ≈ 0, growing only with clock drift);
//!   samples stamped when they were read show how late each read was.
//! * `late`: block ends whose offset exceeds one sample period.

use serde::{Deserialize, Serialize};

use crate::latency::sample_rate_hz;
use crate::stats::Distribution;
use hybrot_recording::Recording;

/// Coverage and timing of the recorded samples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SampleClockStats {
    /// Distinct sample indices recorded.
    pub samples: u64,
    pub first_sample: u64,
    pub last_sample: u64,
    pub duplicates: u64,
    pub missing: u64,
    /// Offsets of block ends from the sample grid, µs.
    pub offset_us: Option<Distribution>,
    /// Block ends more than one period off the grid.
    pub late: u64,
}

/// `None` when the recording has no samples.
pub fn sample_clock_stats(rec: &Recording) -> Option<SampleClockStats> {
    let replay = rec
        .run_info
        .as_ref()
        .is_some_and(|i| !i.replay_of.is_empty());
    let mut acc = SampleAccumulator::new(sample_rate_hz(rec));
    for b in &rec.samples {
        acc.push_record(b);
    }
    acc.finish(replay).1
}

/// Which sample indices were seen, as sorted disjoint ranges: a run's blocks
/// arrive in order, so each extends the last range and memory follows the
/// run's gaps and reorderings, not its length (a bitset was a bit a sample:
/// 54 MB for 12 hours at 10 kHz).
#[derive(Debug, Default)]
struct SeenSamples {
    /// `[start, end)`, sorted, disjoint and not touching.
    ranges: Vec<(u64, u64)>,
}

impl SeenSamples {
    /// Marks `start..end`; returns how many of them were not marked before.
    fn insert(&mut self, start: u64, end: u64) -> u64 {
        if start >= end {
            return 0;
        }
        // The ranges that overlap or touch [start, end) form one run of the
        // list, from the first whose end reaches start to the last whose start
        // does not pass end.
        let from = self.ranges.partition_point(|r| r.1 < start);
        let to = self.ranges.partition_point(|r| r.0 <= end);
        let mut covered = 0;
        let (mut lo, mut hi) = (start, end);
        for &(a, b) in &self.ranges[from..to] {
            covered += b.min(end).saturating_sub(a.max(start));
            lo = lo.min(a);
            hi = hi.max(b);
        }
        self.ranges.splice(from..to, std::iter::once((lo, hi)));
        (end - start) - covered
    }
}

/// `hybrot latency`'s sample statistics ([`crate::SampleStats`]) and sample
/// clock ([`SampleClockStats`]) of a run, fed one block at a time: what a
/// streaming reader needs, in memory bounded by its block count (two stamps
/// a block) and its gaps, never by its samples.
#[derive(Debug)]
pub struct SampleAccumulator {
    period_ns: f64,
    stats: crate::SampleStats,
    expected: Option<u64>,
    seen: SeenSamples,
    duplicates: u64,
    distinct: u64,
    first: Option<u64>,
    last: Option<u64>,
    /// Each block end's `t − (index − origin) × period` (ns), `origin` the
    /// first block's first sample: the offset from the grid up to a constant,
    /// which the floor in [`Self::finish`] removes (8 bytes an end, where the
    /// (index, stamp) pair took 16).
    ends: Vec<f64>,
    origin: Option<u64>,
}

impl SampleAccumulator {
    pub fn new(sample_rate_hz: f64) -> Self {
        Self {
            period_ns: 1e9 / sample_rate_hz,
            stats: crate::SampleStats::default(),
            expected: None,
            seen: SeenSamples::default(),
            duplicates: 0,
            distinct: 0,
            first: None,
            last: None,
            ends: Vec::new(),
            origin: None,
        }
    }

    /// A block as the in-memory reader gives it.
    pub fn push_record(&mut self, b: &hybrot_recording::SamplesRecord) {
        self.push(
            b.first_sample,
            b.count,
            b.t_first_ns,
            b.t_acq_ns,
            b.channels.iter().map(|(n, v)| (n.as_str(), v.len())),
        );
    }

    /// A block as the streaming reader gives it.
    pub fn push_block(&mut self, b: &hybrot_recording::SamplesBlock) {
        self.push(
            b.first_sample,
            b.count,
            b.t_first_ns,
            b.t_acq_ns,
            b.names
                .iter()
                .enumerate()
                .map(|(i, n)| (n.as_str(), b.channel(i).map_or(0, <[f32]>::len))),
        );
    }

    /// One block: its first sample, count, first and last stamps, and each
    /// channel's name and number of values.
    pub fn push<'a>(
        &mut self,
        first_sample: u64,
        count: u32,
        t_first_ns: u64,
        t_acq_ns: u64,
        channels: impl Iterator<Item = (&'a str, usize)>,
    ) {
        let stats = &mut self.stats;
        stats.blocks += 1;
        if let Some(expected) = self.expected {
            if first_sample != expected {
                stats.gap_count += 1;
                if stats.gaps.len() < crate::latency::MAX_GAPS_LISTED {
                    stats.gaps.push(crate::latency::Gap {
                        expected,
                        got: first_sample,
                    });
                }
                stats.missing_samples += first_sample.saturating_sub(expected);
            }
        }
        self.expected = Some(first_sample.saturating_add(u64::from(count)));
        for (name, len) in channels {
            let entry =
                match stats.channels.get_mut(name) {
                    Some(e) => e,
                    None => stats.channels.entry(name.to_string()).or_insert(
                        crate::latency::ChannelStats {
                            samples: 0,
                            first_sample: None,
                            last_sample: None,
                        },
                    ),
                };
            entry.samples += len as u64;
            if len > 0 {
                let last = first_sample.saturating_add(len as u64 - 1);
                entry.first_sample = Some(
                    entry
                        .first_sample
                        .map_or(first_sample, |f| f.min(first_sample)),
                );
                entry.last_sample = Some(entry.last_sample.map_or(last, |l| l.max(last)));
            }
        }
        self.first = Some(self.first.map_or(first_sample, |f| f.min(first_sample)));
        if count == 0 {
            return;
        }
        let last = first_sample + u64::from(count) - 1;
        self.last = Some(self.last.map_or(last, |l| l.max(last)));
        let fresh = self.seen.insert(first_sample, last + 1);
        self.distinct += fresh;
        self.duplicates += u64::from(count) - fresh;
        let origin = *self.origin.get_or_insert(first_sample);
        let period_ns = self.period_ns;
        let off = |i: u64, t: u64| t as f64 - (i as f64 - origin as f64) * period_ns;
        self.ends.push(off(first_sample, t_first_ns));
        self.ends.push(off(last, t_acq_ns));
    }

    /// The sample statistics, and the sample clock (`None` without a sample;
    /// no offsets for a replay, which stamps when it emitted each block).
    pub fn finish(self, replay: bool) -> (crate::SampleStats, Option<SampleClockStats>) {
        let (Some(first), Some(last)) = (self.first, self.last) else {
            return (self.stats, None);
        };
        let span = last - first + 1;
        let period_ns = self.period_ns;
        let floor = self.ends.iter().copied().fold(f64::INFINITY, f64::min);
        // In place: the ends are the run's largest array.
        let mut offsets = self.ends;
        for r in &mut offsets {
            *r = (*r - floor) / 1e3;
        }
        let late = offsets.iter().filter(|o| **o * 1e3 > period_ns).count() as u64;
        let clock = SampleClockStats {
            samples: self.distinct,
            first_sample: first,
            last_sample: last,
            duplicates: self.duplicates,
            missing: span - self.distinct,
            offset_us: if replay {
                None
            } else {
                Distribution::from_values(offsets)
            },
            late: if replay { 0 } else { late },
        };
        (self.stats, Some(clock))
    }
}

pub fn render_sample_clock(out: &mut String, s: Option<&SampleClockStats>) {
    use std::fmt::Write as _;
    let Some(s) = s else {
        return;
    };
    let _ = write!(
        out,
        "samples {}..={}: {} distinct, {} missing, {} duplicated; ",
        s.first_sample, s.last_sample, s.samples, s.missing, s.duplicates
    );
    match &s.offset_us {
        Some(d) => {
            let _ = writeln!(
                out,
                "off the sample grid p50 {:.1} us, p99 {:.1} us, max {:.1} us, {} block ends > 1 period",
                d.p50, d.p99, d.max, s.late
            );
        }
        None => {
            out.push_str("no sample-clock times (a replay stamps when it emitted each block)\n")
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use hybrot_recording::records::SamplesRecord;
    use std::collections::BTreeMap;

    fn block(first: u64, count: u32, t_first: u64, t_last: u64) -> SamplesRecord {
        SamplesRecord {
            first_sample: first,
            count,
            t_first_ns: t_first,
            t_acq_ns: t_last,
            channels: BTreeMap::from([("a".to_string(), vec![0.0; count as usize])]),
        }
    }

    #[test]
    fn clock_stamped_samples_sit_on_the_grid_and_late_reads_do_not() {
        // 10 kHz without /run/info. Blocks of 10: the third was read 5 ms late
        // and stamped then (software timing after a stall).
        let mut rec = Recording::default();
        rec.samples.push(block(0, 10, 1_000_000, 1_900_000));
        rec.samples.push(block(10, 10, 2_000_000, 2_900_000));
        rec.samples.push(block(20, 10, 8_000_000, 8_900_000));
        let s = sample_clock_stats(&rec).unwrap();
        assert_eq!((s.samples, s.missing, s.duplicates), (30, 0, 0));
        let d = s.offset_us.unwrap();
        assert_eq!(d.min, 0.0);
        assert_eq!(d.max, 5_000.0);
        assert_eq!(s.late, 2, "both ends of the late block");
    }

    #[test]
    fn seen_ranges_count_what_a_set_of_indices_counts() {
        // Blocks in order, repeated, overlapping, out of order and far apart,
        // from a fixed pseudo-random sequence, against a plain set.
        let mut seen = SeenSamples::default();
        let mut set = std::collections::BTreeSet::new();
        let mut x = 12_345u64;
        for _ in 0..5_000 {
            x = x.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
            let start = (x >> 33) % 3_000;
            let len = (x >> 20) % 40;
            let fresh = (start..start + len).filter(|&i| set.insert(i)).count() as u64;
            assert_eq!(seen.insert(start, start + len), fresh, "{start}+{len}");
            assert!(seen
                .ranges
                .windows(2)
                .all(|w| w[0].0 < w[0].1 && w[0].1 < w[1].0));
        }
        let covered: u64 = seen.ranges.iter().map(|r| r.1 - r.0).sum();
        assert_eq!(covered, set.len() as u64);
        // In-order blocks keep one range.
        let mut in_order = SeenSamples::default();
        for k in 0..1_000 {
            in_order.insert(k * 64, (k + 1) * 64);
        }
        assert_eq!(in_order.ranges, [(0, 64_000)]);
    }

    #[test]
    fn gaps_and_repeats_are_counted() {
        let mut rec = Recording::default();
        rec.samples.push(block(0, 10, 0, 900_000));
        rec.samples.push(block(5, 10, 500_000, 1_400_000)); // 5..=9 again
        rec.samples.push(block(20, 5, 2_000_000, 2_400_000)); // 15..=19 missing
        let s = sample_clock_stats(&rec).unwrap();
        assert_eq!((s.first_sample, s.last_sample), (0, 24));
        assert_eq!((s.samples, s.duplicates, s.missing), (20, 5, 5));
        assert_eq!(s.late, 0);
    }

    #[test]
    fn no_samples_no_stats() {
        assert!(sample_clock_stats(&Recording::default()).is_none());
    }
}
