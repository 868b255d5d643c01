//! hybrot-recording: the on-disk format of Hybrot runs (the analyses are in hybrot-analysis).
//!
//! Every message that crosses the pipeline is recorded to one MCAP file, one
//! topic per record type (see [`records`]), JSON-encoded with a JSON Schema per
//! topic (derived from the types) so that Foxglove and the Python `mcap` reader
//! can decode it without this crate; `/acq/samples` is by default a ROS 2
//! message in CDR of the converter's codes instead (see [`codes`]), of f32 volts
//! with [`SampleEncoding::Cdr`] ([`cdr`]), JSON with [`SampleEncoding::Json`].
//! The crate is deliberately independent of the IPC layer: the
//! recorder daemon converts IPC payloads into the plain structs here.
//!
//! * [`RecordingWriter`]: buffered, chunked writer; [`RecordingWriter::flush_chunk`]
//!   bounds what a killed recorder loses.
//! * [`read_recording`] / [`read_recording_strict`]: tolerant and strict readers;
//!   [`count_messages`] works on any MCAP file.
//! * [`read_run`] ([`segments`]): the segments of a run whose recorder was restarted,
//!   as one recording.
//! * [`import`]: ABF, CSV/TSV and `.dat` files from elsewhere, as Hybrot records.
//! * [`RecordingStream`] / [`SampleStream`]: the same records (or only the sample
//!   blocks, as compact [`SamplesBlock`]s) one at a time, read chunk by chunk in
//!   bounded memory; the readers above are built on them.
//!
//! The format is described in `docs/recording.md`.
//!
//! A sample block and a label run written to a file and read back:
//!
//! ```
//! use hybrot_recording::{
//!     read_recording, LabelRunRecord, Record, RecordingWriter, SamplesRecord, WriterOptions,
//! };
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let dir = tempfile::tempdir()?;
//! let path = dir.path().join("run.mcap");
//! let samples = SamplesRecord {
//!     first_sample: 0,
//!     count: 3,
//!     t_first_ns: 1_000,
//!     t_acq_ns: 201_000,
//!     channels: [("extracellular".to_string(), vec![0.1, -0.2, 0.3])].into(),
//! };
//! let labels = LabelRunRecord { neuron: "PD".into(), first_sample: 0, last_sample: 2 };
//!
//! let mut writer = RecordingWriter::create(&path, WriterOptions::default())?;
//! writer.write(&Record::Samples(samples.clone()), 202_000, 201_000)?;
//! writer.write(&Record::Labels(labels.clone()), 203_000, 203_000)?;
//! writer.finish()?;
//!
//! let rec = read_recording(&path)?;
//! assert_eq!(rec.damage, None);
//! assert_eq!(rec.samples, vec![samples]); // bit for bit (no conversion set: as volts)
//! assert_eq!(rec.labels, vec![labels]); // JSON
//! # Ok(())
//! # }
//! ```

pub mod cdr;
pub mod codes;
mod error;
pub mod import;
mod reader;
pub mod records;
pub mod robot_cdr;
pub mod segments;
pub mod space;
mod writer;

pub use cdr::SamplesBlock;
pub use error::RecordingError;
pub use reader::{
    count_messages, read_recording, read_recording_strict, read_recording_without_samples,
    read_recording_without_samples_or_spikes, Recording, RecordingStream, SampleStream,
};
pub use records::*;
pub use segments::{
    read_run, read_run_truth_spikes, read_run_without_samples, read_run_without_samples_or_spikes,
    segments_of, RunSampleStream,
};
pub use writer::{Compression, RecordingWriter, SampleEncoding, WriterOptions};
