//! MCAP writer for Hybrot records.
//!
//! Chunks are buffered in memory and written whole (mcap's "no seeking"
//! mode). The alternative, streaming a chunk into the file and patching its
//! header at the end, leaves a chunk with placeholder lengths on disk when the
//! recorder is killed; buffering means the file only ever holds complete
//! chunks plus, at worst, one partially written tail that readers recognise
//! as truncation.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Metadata};
use mcap::{WriteOptions, Writer};

use crate::cdr::{encode_samples, SAMPLES_MSG_DEFINITION, SAMPLES_SCHEMA_NAME};
use crate::codes::{encode_sample_codes, SAMPLE_CODES_MSG_DEFINITION, SAMPLE_CODES_SCHEMA_NAME};
use crate::error::RecordingError;
use crate::records::{health_topic_stage, Record};
use crate::robot_cdr;
use hybrot_algo::codes::{CodeConversion, CodeFinder};

/// A CDR topic's schema: its name, and how to build its `ros2msg` definition.
type CdrSchema = (&'static str, fn() -> String);

/// The zstd level of every chunk. Level 1 against zstd's default 3, measured
/// on 2026-12-25 (docs/performance.md, "Replay speed"): the recorder's CPU in a
/// 10-minute replay at `max` 0.74 s against 1.44 s, the file 7.5 % larger
/// (synthetic noise); a live config/model.toml minute 1.3 % larger. The
/// samples' codes are mostly noise, which no level compresses much.
pub const ZSTD_LEVEL: u32 = 1;

/// Chunk compression: the one type, which the configuration's
/// `record.compression` resolves to by [`Compression::name`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Compression {
    Zstd,
    None,
}

impl Compression {
    /// Every compression.
    pub const ALL: [Compression; 2] = [Compression::Zstd, Compression::None];

    /// "zstd" or "none", as in configuration files.
    pub fn name(self) -> &'static str {
        match self {
            Self::Zstd => "zstd",
            Self::None => "none",
        }
    }

    /// The compression [`Compression::name`] gives, or `None` (case-sensitive).
    pub fn from_name(name: &str) -> Option<Compression> {
        Self::ALL.into_iter().find(|c| c.name() == name)
    }
}

/// How `/acq/samples` messages are encoded (every other topic is JSON).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SampleEncoding {
    /// The converter's codes and each channel's conversion to volts, a ROS 2
    /// message in little-endian CDR ([`crate::codes`]): 2 bytes a value for a
    /// converter of up to 16 bits, volts where a value is not a code's.
    #[default]
    Codes,
    /// ROS 2 message (`ros2msg` schema) in little-endian CDR of the volts as
    /// f32: 4 bytes a value.
    Cdr,
    /// JSON with a JSON Schema, like the other topics (the format before CDR).
    Json,
}

impl SampleEncoding {
    /// Every encoding.
    pub const ALL: [SampleEncoding; 3] = [
        SampleEncoding::Codes,
        SampleEncoding::Cdr,
        SampleEncoding::Json,
    ];

    /// "codes", "cdr" or "json": the name in configuration files
    /// (`record.sample_encoding`) and in the `hybrot` metadata record.
    pub fn name(self) -> &'static str {
        match self {
            Self::Codes => "codes",
            Self::Cdr => "cdr",
            Self::Json => "json",
        }
    }

    /// The MCAP message encoding of the samples channel ("cdr" for both CDR
    /// encodings; the schema tells them apart).
    pub fn message_encoding(self) -> &'static str {
        match self {
            Self::Codes | Self::Cdr => "cdr",
            Self::Json => "json",
        }
    }

    /// The encoding [`SampleEncoding::name`] gives, or `None` (case-sensitive).
    pub fn from_name(name: &str) -> Option<SampleEncoding> {
        Self::ALL.into_iter().find(|e| e.name() == name)
    }
}

/// Writer settings.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WriterOptions {
    pub compression: Compression,
    /// A chunk is closed when its uncompressed size passes this; the time
    /// bound comes from the caller's [`RecordingWriter::flush_chunk`].
    pub chunk_size_bytes: u64,
    /// The encoding of `/acq/samples`.
    pub sample_encoding: SampleEncoding,
}

impl Default for WriterOptions {
    fn default() -> Self {
        Self {
            compression: Compression::Zstd,
            chunk_size_bytes: 8 * 1024 * 1024,
            sample_encoding: SampleEncoding::default(),
        }
    }
}

struct ChannelState {
    id: u16,
    sequence: u32,
}

/// Writes Hybrot records to one MCAP file.
pub struct RecordingWriter {
    path: PathBuf,
    writer: Writer<BufWriter<File>>,
    /// topic -> channel, registered on first use so that recordings only list
    /// topics that actually carry data.
    channels: HashMap<String, ChannelState>,
    buf: Vec<u8>,
    messages: u64,
    sample_encoding: SampleEncoding,
    /// Each channel's conversion from codes to volts, with its table of the
    /// codes' values (the `codes` encoding).
    conversions: BTreeMap<String, CodeFinder>,
    scratch: Vec<u32>,
    /// Sample channels of blocks written as volts instead of codes.
    channels_as_values: u64,
}

impl std::fmt::Debug for RecordingWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RecordingWriter")
            .field("path", &self.path)
            .field("topics", &self.channels.len())
            .field("messages", &self.messages)
            .finish_non_exhaustive()
    }
}

impl RecordingWriter {
    /// Creates (truncates) `path` and writes the MCAP header and a `hybrot`
    /// metadata record.
    pub fn create(path: &Path, options: WriterOptions) -> Result<Self, RecordingError> {
        let file = File::create(path).map_err(|source| RecordingError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_file(path, file, options)
    }

    /// Like [`RecordingWriter::create`], but refuses (an `AlreadyExists` I/O error)
    /// when `path` exists: a recording is never overwritten by accident. The check
    /// and the creation are one system call, so no race can slip a file in between.
    pub fn create_new(path: &Path, options: WriterOptions) -> Result<Self, RecordingError> {
        let file = File::options()
            .write(true)
            .create_new(true)
            .open(path)
            .map_err(|source| RecordingError::Io {
                path: path.to_path_buf(),
                source,
            })?;
        Self::from_file(path, file, options)
    }

    fn from_file(path: &Path, file: File, options: WriterOptions) -> Result<Self, RecordingError> {
        let compression = match options.compression {
            Compression::Zstd => Some(mcap::Compression::Zstd),
            Compression::None => None,
        };
        let write_options = WriteOptions::new()
            .profile("")
            .library(format!(
                "hybrot-recording/{} ({})",
                env!("CARGO_PKG_VERSION"),
                mcap::LIBRARY_IDENTIFIER
            ))
            .compression(compression)
            .chunk_size(Some(options.chunk_size_bytes))
            .disable_seeking(true)
            // zstd would otherwise start one worker thread per physical core,
            // which would compete with the pinned real-time stages.
            .compression_threads(0)
            .compression_level(ZSTD_LEVEL);
        let mut writer = Writer::with_options(BufWriter::new(file), write_options)?;
        writer.write_metadata(&Metadata {
            name: "hybrot".into(),
            metadata: BTreeMap::from([
                (
                    "hybrot_recording_version".to_string(),
                    env!("CARGO_PKG_VERSION").to_string(),
                ),
                ("mcap_library".to_string(), mcap::LIBRARY_IDENTIFIER.into()),
                ("message_encoding".to_string(), "json".into()),
                (
                    "sample_encoding".to_string(),
                    options.sample_encoding.name().into(),
                ),
                ("time_base".to_string(), "CLOCK_MONOTONIC ns".into()),
            ]),
        })?;
        Ok(Self {
            path: path.to_path_buf(),
            writer,
            channels: HashMap::new(),
            buf: Vec::with_capacity(4096),
            messages: 0,
            sample_encoding: options.sample_encoding,
            conversions: BTreeMap::new(),
            scratch: Vec::new(),
            channels_as_values: 0,
        })
    }

    /// Appends one record.
    ///
    /// `log_time_ns`: when the recorder received it (CLOCK_MONOTONIC ns;
    /// non-decreasing is expected but not required). `publish_time_ns`: the
    /// record's own publish time (or the log time).
    pub fn write(
        &mut self,
        record: &Record,
        log_time_ns: u64,
        publish_time_ns: u64,
    ) -> Result<(), RecordingError> {
        if let Record::RunInfo(info) = record {
            // The codes that follow are those of the card this record names.
            self.use_conversions(&info.conversions);
        }
        let topic = record.topic_cow();
        self.buf.clear();
        let encode_error = |reason| RecordingError::Encode {
            topic: topic.to_string(),
            reason,
        };
        // The schema's name and how to build its definition (built only when
        // the channel is new).
        let cdr: Option<CdrSchema> = match record {
            Record::Samples(r) if self.sample_encoding == SampleEncoding::Cdr => {
                encode_samples(r, &mut self.buf).map_err(encode_error)?;
                Some((SAMPLES_SCHEMA_NAME, || SAMPLES_MSG_DEFINITION.to_string()))
            }
            Record::Samples(r) if self.sample_encoding == SampleEncoding::Codes => {
                let written =
                    encode_sample_codes(r, &self.conversions, &mut self.scratch, &mut self.buf)
                        .map_err(encode_error)?;
                self.channels_as_values += written.as_values as u64;
                Some((SAMPLE_CODES_SCHEMA_NAME, || {
                    SAMPLE_CODES_MSG_DEFINITION.to_string()
                }))
            }
            // The robot's topics come at the control rate: CDR, not JSON.
            Record::Oscillators(r) => {
                robot_cdr::encode_oscillators(r, &mut self.buf).map_err(encode_error)?;
                Some((
                    robot_cdr::OSCILLATORS_SCHEMA_NAME,
                    robot_cdr::oscillators_msg_definition,
                ))
            }
            Record::Joints(r) => {
                robot_cdr::encode_joints(r, &mut self.buf).map_err(encode_error)?;
                Some((
                    robot_cdr::JOINTS_SCHEMA_NAME,
                    robot_cdr::joints_msg_definition,
                ))
            }
            Record::RobotState(r) => {
                robot_cdr::encode_robot_state(r, &mut self.buf).map_err(encode_error)?;
                Some((
                    robot_cdr::ROBOT_STATE_SCHEMA_NAME,
                    robot_cdr::robot_state_msg_definition,
                ))
            }
            _ => {
                record
                    .write_json(&mut self.buf)
                    .map_err(|source| RecordingError::Serialize {
                        topic: topic.to_string(),
                        source,
                    })?;
                None
            }
        };
        let channel = match self.channels.get_mut(topic.as_ref()) {
            Some(channel) => channel,
            None => {
                if let Record::Health(h) = record {
                    // Otherwise the reader would not recognise the topic and
                    // would silently drop these records.
                    if health_topic_stage(&topic).is_none() {
                        return Err(RecordingError::InvalidStage {
                            stage: h.stage.clone(),
                        });
                    }
                }
                let kind = record.kind();
                let (schema_id, encoding) = if let Some((name, definition)) = cdr {
                    let id = self
                        .writer
                        .add_schema(name, "ros2msg", definition().as_bytes())?;
                    (id, "cdr")
                } else {
                    let schema = serde_json::to_vec(&kind.json_schema()).map_err(|source| {
                        RecordingError::Serialize {
                            topic: topic.to_string(),
                            source,
                        }
                    })?;
                    // add_schema deduplicates by content, so all health topics
                    // share one schema record.
                    let id = self
                        .writer
                        .add_schema(kind.schema_name(), "jsonschema", &schema)?;
                    (id, "json")
                };
                let id = self
                    .writer
                    .add_channel(schema_id, &topic, encoding, &BTreeMap::new())?;
                self.channels
                    .entry(topic.to_string())
                    .or_insert(ChannelState { id, sequence: 0 })
            }
        };
        let header = MessageHeader {
            channel_id: channel.id,
            sequence: channel.sequence,
            log_time: log_time_ns,
            publish_time: publish_time_ns,
        };
        // The sequence field is u32 in MCAP; wrapping is what the spec allows.
        channel.sequence = channel.sequence.wrapping_add(1);
        self.writer.write_to_known_channel(&header, &self.buf)?;
        self.messages += 1;
        Ok(())
    }

    /// Closes the current chunk and flushes it to the file, so a recorder
    /// killed with -9 loses at most what came after the last call. No fsync:
    /// that protects against power loss, not process death, and costs too
    /// much at the recorder's flush rate.
    pub fn flush_chunk(&mut self) -> Result<(), RecordingError> {
        self.writer.flush()?;
        Ok(())
    }

    /// Writes the summary section and footer, flushes and syncs the file.
    pub fn finish(mut self) -> Result<(), RecordingError> {
        self.writer.finish()?;
        let path = self.path.clone();
        let io = |source| RecordingError::Io {
            path: path.clone(),
            source,
        };
        let file = self
            .writer
            .into_inner()
            .into_inner()
            .map_err(|e| io(e.into_error()))?;
        file.sync_all().map_err(io)?;
        Ok(())
    }

    /// Writes an MCAP Metadata record `name` (e.g. `import`: the source file of an
    /// imported recording and its header fields). Name `hybrot` is the writer's own.
    pub fn write_metadata(
        &mut self,
        name: &str,
        metadata: BTreeMap<String, String>,
    ) -> Result<(), RecordingError> {
        self.writer.write_metadata(&Metadata {
            name: name.to_string(),
            metadata,
        })?;
        Ok(())
    }

    /// Messages written so far (all topics).
    pub fn messages_written(&self) -> u64 {
        self.messages
    }

    /// Sets the conversion of each channel's codes to volts, for the `codes`
    /// sample encoding. Writing a `/run/info` record sets them too (to its
    /// `conversions`), so a file's codes are those of the card it names. A
    /// channel without one, or a block with a value no code of it gives, is
    /// written as volts.
    pub fn set_sample_conversions(&mut self, conversions: BTreeMap<String, CodeConversion>) {
        self.use_conversions(&conversions);
    }

    fn use_conversions(&mut self, conversions: &BTreeMap<String, CodeConversion>) {
        self.conversions = conversions
            .iter()
            .map(|(n, &c)| (n.clone(), CodeFinder::new(c)))
            .collect();
    }

    /// Channels of sample blocks written as volts instead of codes, so far.
    pub fn sample_channels_as_values(&self) -> u64 {
        self.channels_as_values
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `all`'s names are `names`, each parses back, and none of `bad` parses.
    fn names_round_trip<T: Copy + PartialEq + std::fmt::Debug>(
        all: &[T],
        name: fn(T) -> &'static str,
        from_name: fn(&str) -> Option<T>,
        names: &[&str],
        bad: &[&str],
    ) {
        assert_eq!(all.iter().map(|v| name(*v)).collect::<Vec<_>>(), names);
        for v in all {
            assert_eq!(from_name(name(*v)), Some(*v));
        }
        for b in bad {
            assert_eq!(from_name(b), None, "{b:?}");
        }
    }

    #[test]
    fn compression_and_encoding_names_round_trip_and_nothing_else_parses() {
        names_round_trip(
            &Compression::ALL,
            Compression::name,
            Compression::from_name,
            &["zstd", "none"],
            &["", "Zstd", "gzip", "lz4", "none "],
        );
        names_round_trip(
            &SampleEncoding::ALL,
            SampleEncoding::name,
            SampleEncoding::from_name,
            &["codes", "cdr", "json"],
            &["", "CDR", "ros2msg", "protobuf", "json ", "code"],
        );
    }
}
