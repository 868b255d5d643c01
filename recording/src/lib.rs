//! hybrot-recording: the on-disk format of Hybrot runs (the analyses are in hybrot-analysis).
//!
//! Every message that crosses the pipeline is recorded to one MCAP file, one
//! topic per record type (see [`records`]), JSON-encoded with a JSON Schema per
//! topic (derived from the types) so that Foxglove and the Python `mcap` reader
//! can decode it without this crate; `/acq/samples` is by default a ROS 2
//! message in CDR instead (see [`cdr`]), JSON with [`SampleEncoding::Json`]. The crate is deliberately independent of the IPC layer: the
//! recorder daemon converts IPC payloads into the plain structs here.
//!
//! * [`RecordingWriter`]: buffered, chunked writer; [`RecordingWriter::flush_chunk`]
//!   bounds what a killed recorder loses.
//! * [`read_recording`] / [`read_recording_strict`]: tolerant and strict readers;
//!   [`count_messages`] works on any MCAP file.
//! * [`read_run`]: the segments of a run whose recorder was restarted, as one recording.
//! * [`import`]: ABF, CSV/TSV and `.dat` files from elsewhere, as Hybrot records.
//! * [`RecordingStream`] / [`SampleStream`]: the same records (or only the sample
//!   blocks, as compact [`SamplesBlock`]s) one at a time, read chunk by chunk in
//!   bounded memory; the readers above are built on them.
//!
//! The format is described in `docs/recording.md`.

pub mod cdr;
mod error;
pub mod import;
mod reader;
pub mod records;
pub mod segments;
mod writer;

pub use cdr::SamplesBlock;
pub use error::RecordingError;
pub use reader::{
    count_messages, read_recording, read_recording_strict, read_recording_without_samples,
    Recording, RecordingStream, SampleStream,
};
pub use records::*;
pub use segments::{read_run, read_run_without_samples, segments_of, RunSampleStream};
pub use writer::{Compression, RecordingWriter, SampleEncoding, WriterOptions};
