//! hybrot-analysis: what a recorded run says, computed from a [`Recording`].
//!
//! The file format lives in `hybrot-recording`; this crate holds the analyses
//! the CLI reports (all pure functions of a recording, no I/O):
//!
//! * [`latency_report`] ([`latency`]) and [`loopback_report`] ([`loopback`]):
//!   definitions that `scripts/check_recording.py` reproduces independently.
//! * [`sample_clock_stats`] ([`sample_clock`]): were the samples all there, once,
//!   on their clock's grid.
//! * [`invariants_report`] ([`invariants`]): R² of the pyloric intervals against
//!   the period.
//! * [`evaluate_against_truth`] ([`evaluate`]): detections scored against the
//!   ground truth (events matched one-to-one to true bursts,
//!   [`evaluate::match_onsets`]); without a reference, [`evaluate::internal_report`].
//! * [`cluster::silhouette`] ([`cluster`]): cluster quality of a sorting in any
//!   feature space.
//! * [`status`]: what `hybrot status` shows of a running pipeline, from its raw
//!   readings.
//! * [`report`]: `hybrot report`, the figures (PNG, SVG) and an `index.html`
//!   ([`report::write_report`] is the one function here that writes files).
//! * [`stats`]: exact nearest-rank summaries ([`Distribution`]) the reports share.
//!
//! A recording with one sample missing between its two blocks:
//!
//! ```
//! use hybrot_analysis::sample_clock_stats;
//! use hybrot_recording::{Recording, SamplesRecord};
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! // 10 kHz (the default without `/run/info`): one sample every 100 µs.
//! let block = |first_sample: u64, count: u32| SamplesRecord {
//!     first_sample,
//!     count,
//!     t_first_ns: first_sample * 100_000,
//!     t_acq_ns: (first_sample + u64::from(count) - 1) * 100_000,
//!     channels: Default::default(),
//! };
//! let rec = Recording {
//!     samples: vec![block(0, 4), block(5, 5)], // samples 0..=3 and 5..=9
//!     ..Recording::default()
//! };
//! let stats = sample_clock_stats(&rec).ok_or("no samples")?;
//! assert_eq!((stats.first_sample, stats.last_sample), (0, 9));
//! assert_eq!((stats.samples, stats.missing, stats.duplicates), (9, 1, 0));
//! assert_eq!(stats.late, 0); // every block end on the grid
//! # Ok(())
//! # }
//! ```
//!
//! [`Recording`]: hybrot_recording::Recording

pub mod cluster;
pub mod evaluate;
pub mod invariants;
pub mod latency;
pub mod loopback;
pub mod report;
pub mod sample_clock;
pub mod stats;
pub mod status;

pub use evaluate::{evaluate_against_truth, render_evaluation, EvaluationError, EvaluationReport};
pub use invariants::{
    interval_points, invariants_report, render_invariants, IntervalPoints, IntervalSource,
    InvariantsError, InvariantsReport,
};
pub use latency::{
    hop_values, latency_report, latency_report_with_samples, reaction_values_ms, render_comparison,
    render_text, HopStats, LatencyReport, SampleStats,
};
pub use loopback::{loopback_report, render_loopback_text, LoopbackReport};
pub use sample_clock::{sample_clock_stats, SampleAccumulator, SampleClockStats};
pub use stats::Distribution;
