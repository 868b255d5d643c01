//! hybrot-analysis: what a recorded run says, computed from a [`Recording`].
//!
//! The file format lives in `hybrot-recording`; this crate holds the analyses
//! the CLI reports (all pure functions of a recording, no I/O):
//!
//! * [`latency_report`] and [`loopback_report`]: definitions that
//!   `scripts/check_recording.py` reproduces independently.
//! * [`sample_clock_stats`]: were the samples all there, once, on their clock's grid.
//! * [`invariants_report`]: R² of the pyloric intervals against the period.
//! * [`evaluate_against_truth`]: detections scored against the ground truth (events
//!   matched one-to-one to true bursts, [`evaluate::match_onsets`]); without a
//!   reference, [`evaluate::internal_report`].
//! * [`cluster::silhouette`]: cluster quality of a sorting in any feature space.
//! * [`status`]: what `hybrot status` shows of a running pipeline, from its raw
//!   readings.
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
    hop_values, latency_report, reaction_values_ms, render_comparison, render_text, HopStats,
    LatencyReport, SampleStats,
};
pub use loopback::{loopback_report, render_loopback_text, LoopbackReport};
pub use sample_clock::{sample_clock_stats, SampleClockStats};
pub use stats::Distribution;
