//! hybrot-recording: the on-disk format of Hybrot runs and its analysis.
//!
//! Every message that crosses the pipeline is recorded to one MCAP file, one
//! topic per record type (see [`records`]), JSON-encoded with a JSON Schema per
//! topic so that Foxglove and the Python `mcap` reader can decode it without
//! this crate. The crate is deliberately independent of the IPC layer: the
//! recorder daemon converts IPC payloads into the plain structs here.
//!
//! * [`RecordingWriter`]: buffered, chunked writer; [`RecordingWriter::flush_chunk`]
//!   bounds what a killed recorder loses.
//! * [`read_recording`] / [`read_recording_strict`]: tolerant and strict readers;
//!   [`count_messages`] works on any MCAP file.
//! * [`latency_report`] and [`loopback_report`]: pure analyses whose
//!   definitions `scripts/check_recording.py` reproduces independently.
//! * [`read_run`]: the segments of a run whose recorder was restarted, as one recording.
//! * [`sample_clock_stats`]: were the samples all there, once, on their clock's grid.
//! * [`invariants_report`]: R² of the pyloric intervals against the period.
//!
//! The format is described in `docs/recording.md`.

mod error;
pub mod evaluate;
pub mod invariants;
pub mod latency;
pub mod loopback;
mod reader;
pub mod records;
pub mod sample_clock;
pub mod segments;
pub mod stats;
mod writer;

pub use error::RecordingError;
pub use evaluate::{evaluate_against_truth, render_evaluation, EvaluationError, EvaluationReport};
pub use invariants::{
    invariants_report, render_invariants, IntervalSource, InvariantsError, InvariantsReport,
};
pub use latency::{latency_report, render_text, HopStats, LatencyReport, SampleStats};
pub use loopback::{loopback_report, render_loopback_text, LoopbackReport};
pub use reader::{count_messages, read_recording, read_recording_strict, Recording};
pub use records::*;
pub use sample_clock::{sample_clock_stats, SampleClockStats};
pub use segments::{read_run, segments_of};
pub use stats::Distribution;
pub use writer::{Compression, RecordingWriter, WriterOptions};
