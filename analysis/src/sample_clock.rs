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
    let first = rec.samples.iter().map(|b| b.first_sample).min()?;
    let last = rec
        .samples
        .iter()
        .filter(|b| b.count > 0)
        .map(|b| b.first_sample + u64::from(b.count) - 1)
        .max()?;
    let span = usize::try_from(last - first + 1).ok()?;
    let mut seen = vec![0u64; span.div_ceil(64)];
    let mut duplicates = 0u64;
    let mut distinct = 0u64;
    let period_ns = 1e9 / sample_rate_hz(rec);
    let mut ends: Vec<(u64, u64)> = Vec::with_capacity(rec.samples.len() * 2);
    for b in rec.samples.iter().filter(|b| b.count > 0) {
        for i in b.first_sample..b.first_sample + u64::from(b.count) {
            let k = (i - first) as usize;
            let (word, bit) = (k / 64, 1u64 << (k % 64));
            if seen[word] & bit != 0 {
                duplicates += 1;
            } else {
                seen[word] |= bit;
                distinct += 1;
            }
        }
        ends.push((b.first_sample, b.t_first_ns));
        ends.push((b.first_sample + u64::from(b.count) - 1, b.t_acq_ns));
    }
    let raw: Vec<f64> = ends
        .iter()
        .map(|&(i, t)| t as f64 - (i - first) as f64 * period_ns)
        .collect();
    let floor = raw.iter().copied().fold(f64::INFINITY, f64::min);
    let offsets: Vec<f64> = raw.iter().map(|r| (r - floor) / 1e3).collect();
    let late = offsets.iter().filter(|o| **o * 1e3 > period_ns).count() as u64;
    // A replay's block times are when it emitted them, not a sample clock:
    // only the coverage means something there.
    let replay = rec
        .run_info
        .as_ref()
        .is_some_and(|i| !i.replay_of.is_empty());
    Some(SampleClockStats {
        samples: distinct,
        first_sample: first,
        last_sample: last,
        duplicates,
        missing: (span as u64) - distinct,
        offset_us: if replay {
            None
        } else {
            Distribution::from_values(offsets)
        },
        late: if replay { 0 } else { late },
    })
}

/// One text line for the reports.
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
