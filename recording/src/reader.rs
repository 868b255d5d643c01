//! Tolerant and strict MCAP readers.
//!
//! The file is scanned record by record from the start (never through the
//! summary), because a recorder killed with -9 leaves no summary or footer.
//! Chunks are taken whole: a chunk's messages are used only once the entire
//! chunk record is in the file and decompresses with a matching CRC, so a cut
//! anywhere yields exactly the messages of the chunks that were complete.
//!
//! What counts as damage (strict readers fail, tolerant ones describe it in
//! `damage` and keep everything read before it):
//! * the file ends before the footer and closing magic (truncation);
//! * a record or chunk is malformed, or a chunk/data/summary CRC mismatches;
//! * the Statistics record disagrees with the number of messages found.
//!
//! A file without a summary section is *not* damaged as long as it has its
//! DataEnd, Footer and closing magic (the footer then says `summary_start =
//! 0`): the summary is optional in the MCAP spec. Nor is a message whose
//! channel was never defined: it is counted under the topic
//! `(undefined channel N)` and otherwise ignored.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{ErrorKind, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use mcap::records::{MessageHeader, Record as McapRecord};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use mcap::MAGIC;

use crate::cdr::{decode_samples, decode_samples_block, SamplesBlock};
use crate::codes::{decode_sample_codes, decode_sample_codes_block, SAMPLE_CODES_SCHEMA_NAME};
use crate::error::RecordingError;
use crate::records::*;
use crate::robot_cdr;

/// Everything decoded from one recording.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Recording {
    pub run_info: Option<RunInfoRecord>,
    pub samples: Vec<SamplesRecord>,
    pub labels: Vec<LabelRunRecord>,
    pub events: Vec<BurstEventRecord>,
    pub intervals: Vec<IntervalsRecord>,
    /// Both controllers' records (real and rotated), told apart by `rotation`.
    pub oscillators: Vec<OscillatorsRecord>,
    pub joints: Vec<JointsRecord>,
    /// `/robot/state`: every robot's state (simulated or real), told apart by
    /// `rotation` (see [`Recording::robot_states`]).
    pub robot_states: Vec<RobotStateRecord>,
    pub commands: Vec<CommandRecord>,
    pub outputs: Vec<OutputRecord>,
    /// `/classify/training`: the live training's changes of phase.
    pub training: Vec<TrainingRecord>,
    pub truth_spikes: Vec<TruthSpikeRecord>,
    pub truth_bursts: Vec<TruthBurstRecord>,
    /// Keyed by the record's `stage` field.
    pub health: BTreeMap<String, Vec<HealthRecord>>,
    /// The recorder's stall baseline, one record a second.
    pub stalls: Vec<StallRecord>,
    /// Message count of every topic found, known or not.
    pub topics: BTreeMap<String, u64>,
    /// `Some(description)` when the file is damaged (e.g. the recorder was
    /// killed and the file ends early); everything before the damage is kept.
    pub damage: Option<String>,
    /// Messages on a known topic that did not decode as its record type,
    /// per topic: the tolerant reader skips them (the strict one fails).
    pub undecodable: BTreeMap<String, u64>,
}

impl Recording {
    /// Whether this is a Hybrot recording: it has `/run/info`, or a topic
    /// Hybrot writes.
    pub fn is_hybrot(&self) -> bool {
        self.run_info.is_some()
            || self
                .topics
                .keys()
                .any(|t| t.starts_with('/') && crate::records::RecordKind::from_topic(t).is_some())
    }

    /// The [first, end) sample span of `/acq/samples` (`None` without samples,
    /// or when they were not read).
    pub fn sample_span(&self) -> Option<(u64, u64)> {
        self.samples
            .iter()
            .map(|b| (b.first_sample, b.first_sample + b.count as u64))
            .reduce(|(a, b), (x, y)| (a.min(x), b.max(y)))
    }

    /// The acquired samples of the named channels as one array each, with the
    /// sample index of every element: blocks in sample order, overlaps dropped,
    /// gaps left as gaps (the indices jump). `Err` names a missing channel.
    pub fn channel_arrays(&self, names: &[String]) -> Result<(Vec<u64>, Vec<Vec<f32>>), String> {
        let mut blocks: Vec<&SamplesRecord> = self.samples.iter().collect();
        blocks.sort_by_key(|b| b.first_sample);
        let total: usize = blocks.iter().map(|b| b.count as usize).sum();
        let mut index = Vec::with_capacity(total);
        let mut channels = vec![Vec::with_capacity(total); names.len()];
        let mut next = 0u64;
        for b in blocks {
            let columns: Vec<&Vec<f32>> = names
                .iter()
                .map(|n| {
                    b.channels.get(n).ok_or_else(|| {
                        let known: Vec<&String> = b.channels.keys().collect();
                        format!("the recording has no channel \"{n}\" (it has {known:?})")
                    })
                })
                .collect::<Result<_, _>>()?;
            let n = columns
                .iter()
                .map(|c| c.len())
                .min()
                .unwrap_or(0)
                .min(b.count as usize);
            for i in 0..n {
                let sample = b.first_sample + i as u64;
                if sample < next {
                    continue;
                }
                index.push(sample);
                for (out, column) in channels.iter_mut().zip(&columns) {
                    out.push(column[i]);
                }
                next = sample + 1;
            }
        }
        Ok((index, channels))
    }

    /// The `/robot/state` records of each robot, keyed by rotation ("none" = the
    /// real labels' robot first, then "forward" / "backward"), in time order.
    pub fn robot_states(&self) -> Vec<(String, Vec<&RobotStateRecord>)> {
        let mut by: BTreeMap<(u8, &str), Vec<&RobotStateRecord>> = BTreeMap::new();
        for r in &self.robot_states {
            let order = u8::from(r.rotation != "none");
            by.entry((order, r.rotation.as_str())).or_default().push(r);
        }
        by.into_iter()
            .map(|((_, rotation), mut v)| {
                v.sort_by_key(|r| (r.t_ns, r.seq));
                (rotation.to_owned(), v)
            })
            .collect()
    }

    fn add(&mut self, record: Record) {
        match record {
            // Written once; should a file hold more, the first describes the run.
            Record::RunInfo(r) => {
                if self.run_info.is_none() {
                    self.run_info = Some(r);
                }
            }
            Record::Samples(r) => self.samples.push(r),
            Record::Labels(r) => self.labels.push(r),
            Record::Event(r) => self.events.push(r),
            Record::Intervals(r) => self.intervals.push(r),
            Record::Oscillators(r) => self.oscillators.push(r),
            Record::Joints(r) => self.joints.push(r),
            Record::RobotState(r) => self.robot_states.push(r),
            Record::Command(r) => self.commands.push(r),
            Record::Output(r) => self.outputs.push(r),
            Record::Training(r) => self.training.push(r),
            Record::TruthSpike(r) => self.truth_spikes.push(r),
            Record::TruthBurst(r) => self.truth_bursts.push(r),
            Record::Health(r) => self.health.entry(r.stage.clone()).or_default().push(r),
            Record::Stall(r) => self.stalls.push(r),
        }
    }
}

/// Reads a recording, tolerating damage: returns every message of every
/// complete chunk before the damage and describes the damage in
/// [`Recording::damage`]; a message on a known topic that does not decode is
/// skipped and counted in [`Recording::undecodable`]. Fails only when the file
/// is not MCAP (bad magic), not even its header record is readable, a known
/// topic has an encoding Hybrot does not read, or the file cannot be read.
///
/// Built on [`RecordingStream`]: the file is read chunk by chunk; what stays in
/// memory is the decoded records.
pub fn read_recording(path: &Path) -> Result<Recording, RecordingError> {
    read(RecordingStream::open(path)?)
}

/// Like [`read_recording`] but without the samples (`samples` stays empty; the
/// `/acq/samples` messages are counted in `topics`, not decoded): every other
/// topic of an hour-long run in a few MB, for analyses that need no samples
/// (accuracy against the truth, the intervals).
pub fn read_recording_without_samples(path: &Path) -> Result<Recording, RecordingError> {
    read(RecordingStream::open_without_samples(path)?)
}

/// [`read_recording_without_samples`] that also drops the ground-truth spikes
/// (decoded and counted, not kept): what `hybrot latency` needs (it matches
/// events to truth bursts, never to spikes), whose 12-hour simulated run holds
/// two million of them.
pub fn read_recording_without_samples_or_spikes(path: &Path) -> Result<Recording, RecordingError> {
    read_keeping(RecordingStream::open_without_samples(path)?, |r| {
        !matches!(r, Record::TruthSpike(_))
    })
}

/// Like [`read_recording`] but any damage is an error.
pub fn read_recording_strict(path: &Path) -> Result<Recording, RecordingError> {
    read(RecordingStream::open_strict(path)?)
}

fn read(stream: RecordingStream) -> Result<Recording, RecordingError> {
    read_keeping(stream, |_| true)
}

fn read_keeping(
    mut stream: RecordingStream,
    keep: impl Fn(&Record) -> bool,
) -> Result<Recording, RecordingError> {
    let mut rec = Recording::default();
    for record in stream.by_ref() {
        let record = record?;
        if keep(&record) {
            rec.add(record);
        }
    }
    let core = stream.core;
    rec.topics = core.state.topics;
    rec.damage = core.damage;
    rec.undecodable = core.state.undecodable;
    Ok(rec)
}

/// Counts the messages of ANY MCAP file (any encoding, any profile).
///
/// Returns (total messages, messages per topic, damage). With `strict`,
/// damage is an error; otherwise the counts cover what was read before it.
pub fn count_messages(path: &Path, strict: bool) -> Result<MessageCounts, RecordingError> {
    let mut core = Core::open(path, strict, Select::Nothing)?;
    while core.advance()?.is_some() {}
    Ok((core.state.messages, core.state.topics, core.damage))
}

/// What [`count_messages`] returns: total messages, per-topic counts, damage.
pub type MessageCounts = (u64, BTreeMap<String, u64>, Option<String>);

/// The records of a recording, one at a time, in file order, read from the file
/// chunk by chunk: memory holds one chunk (8 MiB at most as Hybrot writes them,
/// 1 GiB at most accepted), never the file.
///
/// It yields what [`read_recording`] (from [`RecordingStream::open`]) or
/// [`read_recording_strict`] (from [`RecordingStream::open_strict`]) would
/// collect, with the same rules: a tolerant stream ends at the first damage
/// (then [`RecordingStream::damage`] says what), skips undecodable messages
/// (counted in [`RecordingStream::undecodable`]); a strict one yields the error
/// and ends. The counters are complete once the iterator has returned `None`.
pub struct RecordingStream {
    core: Core,
}

impl RecordingStream {
    /// A tolerant stream of every record of `path`. Fails at once when the file
    /// cannot be opened or does not start with the MCAP magic.
    pub fn open(path: &Path) -> Result<Self, RecordingError> {
        Ok(Self {
            core: Core::open(path, false, Select::All)?,
        })
    }

    /// A strict stream: damage or an undecodable message is an `Err` item.
    pub fn open_strict(path: &Path) -> Result<Self, RecordingError> {
        Ok(Self {
            core: Core::open(path, true, Select::All)?,
        })
    }

    /// A tolerant stream of every record but the samples, which it counts
    /// without decoding (the small topics of a long recording, quickly).
    pub fn open_without_samples(path: &Path) -> Result<Self, RecordingError> {
        Ok(Self {
            core: Core::open(path, false, Select::AllButSamples)?,
        })
    }

    /// What was found damaged (tolerant streams), once the stream has ended.
    pub fn damage(&self) -> Option<&str> {
        self.core.damage.as_deref()
    }

    /// Messages per topic read so far (known topics or not).
    pub fn topics(&self) -> &BTreeMap<String, u64> {
        &self.core.state.topics
    }

    /// Undecodable messages skipped so far, per topic (tolerant streams).
    pub fn undecodable(&self) -> &BTreeMap<String, u64> {
        &self.core.state.undecodable
    }
}

impl Iterator for RecordingStream {
    type Item = Result<Record, RecordingError>;

    fn next(&mut self) -> Option<Self::Item> {
        match self.core.advance() {
            Ok(Some(Decoded::Record(r))) => Some(Ok(r)),
            // Only a samples stream makes blocks.
            Ok(Some(Decoded::Block(b))) => Some(Ok(Record::Samples(b.to_record()))),
            Ok(None) => None,
            Err(e) => Some(Err(e)),
        }
    }
}

/// Only the `/acq/samples` blocks of a recording, as compact [`SamplesBlock`]s,
/// in file order, read chunk by chunk like [`RecordingStream`]. Messages of
/// other topics are counted but not decoded (so their damage inside an intact
/// chunk goes unnoticed); CDR samples are copied straight into one `f32` array
/// per block, and consecutive blocks share their channel names.
///
/// Blocks come in file order: a recording of a restarted pipeline can repeat or
/// skip sample indices (see `docs/recording.md`), which the caller sees in
/// `first_sample`.
pub struct SampleStream {
    core: Core,
}

impl SampleStream {
    /// A tolerant stream of the samples of `path` (ends at the first damage).
    pub fn open(path: &Path) -> Result<Self, RecordingError> {
        Ok(Self {
            core: Core::open(path, false, Select::Samples)?,
        })
    }

    /// A strict stream: damage or an undecodable samples message is an `Err` item.
    pub fn open_strict(path: &Path) -> Result<Self, RecordingError> {
        Ok(Self {
            core: Core::open(path, true, Select::Samples)?,
        })
    }

    /// What was found damaged (tolerant streams), once the stream has ended.
    pub fn damage(&self) -> Option<&str> {
        self.core.damage.as_deref()
    }

    /// Messages per topic read so far (known topics or not).
    pub fn topics(&self) -> &BTreeMap<String, u64> {
        &self.core.state.topics
    }

    /// Undecodable samples messages skipped so far (tolerant streams).
    pub fn undecodable(&self) -> &BTreeMap<String, u64> {
        &self.core.state.undecodable
    }
}

impl Iterator for SampleStream {
    type Item = Result<SamplesBlock, RecordingError>;

    fn next(&mut self) -> Option<Self::Item> {
        match self.core.advance() {
            Ok(Some(Decoded::Block(b))) => Some(Ok(b)),
            // Only a records stream makes records.
            Ok(Some(Decoded::Record(_))) => None,
            Ok(None) => None,
            Err(e) => Some(Err(e)),
        }
    }
}

/// Which messages a scan decodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Select {
    /// Every known topic, as [`Record`]s.
    All,
    /// `/acq/samples` only, as [`SamplesBlock`]s.
    Samples,
    /// Every known topic but `/acq/samples` (not decoded: a replay's first look).
    AllButSamples,
    /// Nothing (counting).
    Nothing,
}

enum Decoded {
    Record(Record),
    Block(SamplesBlock),
}

/// A channel as the scanner knows it.
#[derive(Debug)]
struct ChannelInfo {
    topic: String,
    encoding: String,
    /// The `codes` sample encoding (told from the f32 one by its schema).
    codes: bool,
}

/// Why a scan stopped early.
enum Stop {
    /// The file is damaged here; the description says how.
    Damage(String),
    /// Not a damage: an error to return as is (decode error, I/O error).
    Fatal(RecordingError),
}

/// The scan's bookkeeping, apart from the bytes being read (so a message can be
/// decoded while it is borrowed from the chunk or the reader's buffer).
struct State {
    strict: bool,
    select: Select,
    channels: HashMap<u16, ChannelInfo>,
    /// Schema id -> name, for the channels that follow.
    schemas: HashMap<u16, String>,
    messages: u64,
    topics: BTreeMap<String, u64>,
    undecodable: BTreeMap<String, u64>,
    /// The names of the last samples block, shared with the next when equal.
    names: Option<Arc<[String]>>,
}

impl State {
    fn schema(&mut self, header: &mcap::records::SchemaHeader) {
        self.schemas.insert(header.id, header.name.clone());
    }

    fn channel(&mut self, channel: mcap::records::Channel) {
        let codes = self
            .schemas
            .get(&channel.schema_id)
            .is_some_and(|name| name == SAMPLE_CODES_SCHEMA_NAME);
        self.channels.insert(
            channel.id,
            ChannelInfo {
                topic: channel.topic,
                encoding: channel.message_encoding,
                codes,
            },
        );
    }

    fn message(&mut self, header: &MessageHeader, data: &[u8]) -> Result<Option<Decoded>, Stop> {
        // The spec wants a Channel record before its messages, but a message
        // without one is still intact data (the mcap crate's own fixture
        // zstd_chunk_with_padding.mcap has such messages). Count it under a
        // placeholder topic that no Hybrot decoder claims.
        let channel = self
            .channels
            .entry(header.channel_id)
            .or_insert_with(|| ChannelInfo {
                topic: format!("(undefined channel {})", header.channel_id),
                encoding: String::new(),
                codes: false,
            });
        // get_mut first: cloning the topic for every message would cost an
        // allocation per message on big recordings.
        let index = match self.topics.get_mut(&channel.topic) {
            Some(count) => {
                *count += 1;
                *count - 1
            }
            None => {
                self.topics.insert(channel.topic.clone(), 1);
                0
            }
        };
        self.messages += 1;
        if self.select == Select::Nothing {
            return Ok(None);
        }
        let Some(kind) = RecordKind::from_topic(&channel.topic) else {
            return Ok(None);
        };
        if self.select == Select::Samples && kind != RecordKind::Samples {
            return Ok(None);
        }
        if self.select == Select::AllButSamples && kind == RecordKind::Samples {
            return Ok(None);
        }
        let topic = || channel.topic.clone();
        let decoded = match (channel.encoding.as_str(), kind) {
            ("cdr", RecordKind::Samples) if channel.codes => {
                let r = if self.select == Select::Samples {
                    decode_sample_codes_block(data, self.names.as_ref()).map(Decoded::Block)
                } else {
                    decode_sample_codes(data).map(|r| Decoded::Record(Record::Samples(r)))
                };
                r.map_err(|reason| RecordingError::DecodeCdr {
                    topic: topic(),
                    index,
                    reason,
                })
            }
            ("cdr", RecordKind::Samples) => {
                let r = if self.select == Select::Samples {
                    decode_samples_block(data, self.names.as_ref()).map(Decoded::Block)
                } else {
                    decode_samples(data).map(|r| Decoded::Record(Record::Samples(r)))
                };
                r.map_err(|reason| RecordingError::DecodeCdr {
                    topic: topic(),
                    index,
                    reason,
                })
            }
            ("cdr", RecordKind::Oscillators | RecordKind::Joints | RecordKind::RobotState) => {
                let r = match kind {
                    RecordKind::Oscillators => {
                        robot_cdr::decode_oscillators(data).map(Record::Oscillators)
                    }
                    RecordKind::Joints => robot_cdr::decode_joints(data).map(Record::Joints),
                    _ => robot_cdr::decode_robot_state(data).map(Record::RobotState),
                };
                r.map(Decoded::Record)
                    .map_err(|reason| RecordingError::DecodeCdr {
                        topic: topic(),
                        index,
                        reason,
                    })
            }
            ("json", _) => Record::from_json(kind, data)
                .map(|r| match r {
                    Record::Samples(s) if self.select == Select::Samples => {
                        Decoded::Block(SamplesBlock::from_record(s, self.names.as_ref()))
                    }
                    r => Decoded::Record(r),
                })
                .map_err(|source| RecordingError::Decode {
                    topic: topic(),
                    index,
                    source,
                }),
            (encoding, _) => {
                return Err(Stop::Fatal(RecordingError::Encoding {
                    topic: topic(),
                    encoding: encoding.to_string(),
                }))
            }
        };
        match decoded {
            Ok(d) => {
                if let Decoded::Block(b) = &d {
                    self.names = Some(Arc::clone(&b.names));
                }
                Ok(Some(d))
            }
            Err(e) if self.strict => Err(Stop::Fatal(e)),
            Err(_) => {
                *self.undecodable.entry(channel.topic.clone()).or_default() += 1;
                Ok(None)
            }
        }
    }
}

/// The scanner: walks every record of the file in order, from the start (never
/// through the summary), reading the file as it goes.
struct Core {
    path: PathBuf,
    file: File,
    reader: LinearReader,
    state: State,
    chunks: u64,
    seen_header: bool,
    seen_data_end: bool,
    statistics_messages: Option<u64>,
    /// The decompressed chunk whose records are being handed out, and the
    /// (opcode, start, end) of each of its records, checked before the first
    /// is used.
    chunk: Vec<u8>,
    spans: Vec<(u8, usize, usize)>,
    next_span: usize,
    damage: Option<String>,
    finished: bool,
}

impl Core {
    fn open(path: &Path, strict: bool, select: Select) -> Result<Self, RecordingError> {
        let io_err = |source| RecordingError::Io {
            path: path.to_path_buf(),
            source,
        };
        let mut file = File::open(path).map_err(io_err)?;
        let file_len = file.metadata().map_err(io_err)?.len();

        // Check the magic ourselves: "not MCAP" is an error in every mode.
        let mut magic = [0u8; 8];
        let got = read_full(&mut file, &mut magic).map_err(io_err)?;
        if got < MAGIC.len() || magic[..] != *MAGIC {
            return Err(RecordingError::NotMcap {
                path: path.to_path_buf(),
                reason: if got < MAGIC.len() {
                    format!("only {got} bytes, shorter than the magic")
                } else {
                    "bad magic bytes".into()
                },
            });
        }

        let options = LinearReaderOptions::default()
            // Whole chunk records, so we decide when a chunk counts (see above).
            .with_emit_chunks(true)
            .with_validate_data_section_crc(true)
            .with_validate_summary_section_crc(true)
            // No record can be longer than the file; this stops a garbage length
            // (e.g. the placeholder of a never-closed chunk) from allocating.
            .with_record_length_limit(usize::try_from(file_len).unwrap_or(usize::MAX));
        // Start over so the reader sees (and CRCs) the magic itself.
        file.seek(SeekFrom::Start(0)).map_err(io_err)?;
        Ok(Self {
            path: path.to_path_buf(),
            file,
            reader: LinearReader::new_with_options(options),
            state: State {
                strict,
                select,
                channels: HashMap::new(),
                schemas: HashMap::new(),
                messages: 0,
                topics: BTreeMap::new(),
                undecodable: BTreeMap::new(),
                names: None,
            },
            chunks: 0,
            seen_header: false,
            seen_data_end: false,
            statistics_messages: None,
            chunk: Vec::new(),
            spans: Vec::new(),
            next_span: 0,
            damage: None,
            finished: false,
        })
    }

    /// The next decoded message, `None` at the end (or after an error).
    fn advance(&mut self) -> Result<Option<Decoded>, RecordingError> {
        if self.finished {
            return Ok(None);
        }
        match self.step() {
            Ok(Some(d)) => Ok(Some(d)),
            Ok(None) => {
                self.finished = true;
                self.finish().map(|()| None)
            }
            Err(Stop::Damage(d)) => {
                self.damage = Some(d);
                self.finished = true;
                self.finish().map(|()| None)
            }
            Err(Stop::Fatal(e)) => {
                self.finished = true;
                Err(e)
            }
        }
    }

    /// Reads on until a message decodes; `Ok(None)` at the end of the file.
    fn step(&mut self) -> Result<Option<Decoded>, Stop> {
        loop {
            // First the rest of the current chunk.
            while let Some(&(opcode, start, end)) = self.spans.get(self.next_span) {
                self.next_span += 1;
                let record = mcap::parse_record(opcode, &self.chunk[start..end]).map_err(|e| {
                    Stop::Damage(format!("chunk {} is unreadable: {e}", self.chunks))
                })?;
                match record {
                    McapRecord::Channel(channel) => self.state.channel(channel),
                    McapRecord::Schema { header, .. } => self.state.schema(&header),
                    McapRecord::Message { header, data } => {
                        if let Some(d) = self.state.message(&header, &data)? {
                            return Ok(Some(d));
                        }
                    }
                    // The topic says what a message is, the samples' schema
                    // which encoding; other records inside chunks are not
                    // allowed by the spec and carry nothing we use.
                    _ => {}
                }
            }
            let event = match self.reader.next_event() {
                None => return Ok(None),
                Some(Err(e)) => {
                    let what = match e {
                        mcap::McapError::UnexpectedEof => {
                            "file ends in the middle of a record".into()
                        }
                        mcap::McapError::RecordTooLarge { opcode, len } => format!(
                            "record (opcode {opcode:#04x}) claims {len} bytes, more than the file \
                             holds (a chunk that was never closed?)"
                        ),
                        other => other.to_string(),
                    };
                    return Err(Stop::Damage(describe(
                        self.seen_data_end,
                        self.chunks,
                        self.state.messages,
                        &what,
                    )));
                }
                Some(Ok(event)) => event,
            };
            match event {
                LinearReadEvent::ReadRequest(need) => {
                    let buf = self.reader.insert(need);
                    match read_some(&mut self.file, buf) {
                        Ok(n) => self.reader.notify_read(n),
                        Err(source) => {
                            return Err(Stop::Fatal(RecordingError::Io {
                                path: self.path.clone(),
                                source,
                            }))
                        }
                    }
                }
                LinearReadEvent::Record { opcode, data } => {
                    let parsed = mcap::parse_record(opcode, data).map_err(|e| {
                        Stop::Damage(format!("malformed record (opcode {opcode:#04x}): {e}"))
                    })?;
                    match parsed {
                        McapRecord::Header(_) => self.seen_header = true,
                        McapRecord::Schema { header, .. } => self.state.schema(&header),
                        McapRecord::Channel(channel) => self.state.channel(channel),
                        McapRecord::Message { header, data } => {
                            if let Some(d) = self.state.message(&header, &data)? {
                                return Ok(Some(d));
                            }
                        }
                        McapRecord::Chunk { header, data } => {
                            // Decode and check the whole chunk before using any
                            // of it, so that a chunk that fails half-way
                            // contributes nothing.
                            let n = self.chunks + 1;
                            let unreadable =
                                |e: String| Stop::Damage(format!("chunk {n} is unreadable: {e}"));
                            self.chunk = decode_chunk(&header, &data).map_err(unreadable)?;
                            self.spans = chunk_records(&self.chunk).map_err(unreadable)?;
                            self.next_span = 0;
                            self.chunks += 1;
                        }
                        McapRecord::DataEnd(_) => self.seen_data_end = true,
                        McapRecord::Statistics(stats) => {
                            self.statistics_messages = Some(stats.message_count)
                        }
                        _ => {}
                    }
                }
            }
        }
    }

    /// The end-of-file checks (statistics, header, strictness).
    fn finish(&mut self) -> Result<(), RecordingError> {
        // The last chunk is spent; free it.
        self.chunk = Vec::new();
        self.spans = Vec::new();
        if self.damage.is_none() {
            if let Some(expected) = self.statistics_messages {
                if expected != self.state.messages {
                    self.damage = Some(format!(
                        "the Statistics record says {expected} messages but {} were found",
                        self.state.messages
                    ));
                }
            }
        }
        if !self.seen_header {
            return Err(RecordingError::Unreadable {
                path: self.path.clone(),
                description: self
                    .damage
                    .clone()
                    .unwrap_or_else(|| "no header record".into()),
            });
        }
        if self.state.strict {
            if let Some(description) = &self.damage {
                return Err(RecordingError::Damaged {
                    path: self.path.clone(),
                    description: description.clone(),
                });
            }
        }
        Ok(())
    }
}

fn describe(seen_data_end: bool, chunks: u64, messages: u64, what: &str) -> String {
    let part = if seen_data_end {
        "in the summary section (all data-section messages were read)".to_string()
    } else {
        format!(
            "after {chunks} complete chunks and {messages} messages; the recorder probably \
             stopped without finishing the file (e.g. killed)"
        )
    };
    format!("{what} {part}")
}

/// The most a chunk may claim to hold uncompressed: far above anything the
/// recorder writes (8 MiB chunks), far below what a corrupted size field can say
/// (an allocation of that size aborts the process instead of failing).
const MAX_CHUNK_UNCOMPRESSED: u64 = 1 << 30;

thread_local! {
    /// One zstd decompression context per thread, reused for every chunk: making
    /// one per chunk (`zstd::bulk::decompress`) allocated and initialised ~100 kB
    /// two to three times a second of recording, a few per cent of a replay's
    /// source and of every analysis command.
    static ZSTD_DCTX: std::cell::RefCell<Option<zstd::bulk::Decompressor<'static>>> =
        const { std::cell::RefCell::new(None) };
}

fn decompress_zstd(data: &[u8], size: usize) -> std::io::Result<Vec<u8>> {
    ZSTD_DCTX.with(|cell| {
        let mut slot = cell.borrow_mut();
        let d = match &mut *slot {
            Some(d) => d,
            empty => empty.insert(zstd::bulk::Decompressor::new()?),
        };
        d.decompress(data, size)
    })
}

/// A chunk's records, decompressed and checked against its CRC, with every size
/// field checked against what is there before anything is allocated for it.
fn decode_chunk(header: &mcap::records::ChunkHeader, data: &[u8]) -> Result<Vec<u8>, String> {
    if header.uncompressed_size > MAX_CHUNK_UNCOMPRESSED {
        return Err(format!(
            "it claims {} bytes uncompressed (at most {MAX_CHUNK_UNCOMPRESSED} accepted)",
            header.uncompressed_size
        ));
    }
    let size = header.uncompressed_size as usize;
    let out = match header.compression.as_str() {
        "" => {
            if data.len() != size {
                return Err(format!(
                    "it holds {} bytes but claims {size} uncompressed",
                    data.len()
                ));
            }
            data.to_vec()
        }
        "zstd" => {
            let out = decompress_zstd(data, size).map_err(|e| format!("zstd: {e}"))?;
            if out.len() != size {
                return Err(format!(
                    "it decompresses to {} bytes, not the {size} it claims",
                    out.len()
                ));
            }
            out
        }
        other => return Err(format!("unsupported compression {other:?}")),
    };
    // A CRC of 0 means "not computed" in MCAP.
    if header.uncompressed_crc != 0 && crc32fast::hash(&out) != header.uncompressed_crc {
        return Err("its CRC does not match".into());
    }
    Ok(out)
}

/// The records of a decoded chunk: opcode (1 byte), length (u64 LE), body; a
/// length past the end of the chunk is damage, not an allocation. Every record
/// is parsed once here, so that a malformed one fails the whole chunk; the
/// result is each record's (opcode, start, end) in `buf`.
fn chunk_records(buf: &[u8]) -> Result<Vec<(u8, usize, usize)>, String> {
    let mut spans = Vec::new();
    let mut pos = 0;
    while pos < buf.len() {
        let (Some(&opcode), Some(len)) = (buf.get(pos), buf.get(pos + 1..pos + 9)) else {
            return Err("a record header is cut short".into());
        };
        let mut le = [0u8; 8];
        le.copy_from_slice(len);
        let len = u64::from_le_bytes(le);
        let start = pos + 9;
        let rest = buf.len() - start;
        let Some(end) = usize::try_from(len)
            .ok()
            .filter(|&n| n <= rest)
            .map(|n| start + n)
        else {
            return Err(format!(
                "a record (opcode {opcode:#04x}) claims {len} bytes, {rest} remain"
            ));
        };
        mcap::parse_record(opcode, &buf[start..end])
            .map_err(|e| format!("malformed record (opcode {opcode:#04x}): {e}"))?;
        spans.push((opcode, start, end));
        pos = end;
    }
    Ok(spans)
}

fn read_some(file: &mut File, buf: &mut [u8]) -> std::io::Result<usize> {
    loop {
        match file.read(buf) {
            Err(e) if e.kind() == ErrorKind::Interrupted => continue,
            other => return other,
        }
    }
}

fn read_full(file: &mut File, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut filled = 0;
    while filled < buf.len() {
        let n = read_some(file, &mut buf[filled..])?;
        if n == 0 {
            break;
        }
        filled += n;
    }
    Ok(filled)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    fn channel_arrays_join_blocks_in_sample_order_and_name_missing_channels() {
        let block = |first: u64, a: Vec<f32>, b: Vec<f32>| SamplesRecord {
            first_sample: first,
            count: a.len() as u32,
            t_first_ns: 0,
            t_acq_ns: 0,
            channels: BTreeMap::from([("a".to_string(), a), ("b".to_string(), b)]),
        };
        let rec = Recording {
            samples: vec![
                block(3, vec![3.0, 4.0], vec![-3.0, -4.0]),
                block(0, vec![0.0, 1.0, 2.0], vec![0.0, -1.0, -2.0]),
                // Overlaps sample 4, then a gap to 8.
                block(4, vec![9.0], vec![9.0]),
                block(8, vec![8.0], vec![-8.0]),
            ],
            ..Default::default()
        };
        let (idx, ch) = rec
            .channel_arrays(&["b".to_string(), "a".to_string()])
            .unwrap();
        assert_eq!(idx, vec![0, 1, 2, 3, 4, 8]);
        assert_eq!(ch[1], vec![0.0, 1.0, 2.0, 3.0, 4.0, 8.0]);
        assert_eq!(ch[0], vec![0.0, -1.0, -2.0, -3.0, -4.0, -8.0]);
        let e = rec.channel_arrays(&["c".to_string()]).unwrap_err();
        assert!(e.contains("\"c\"") && e.contains("\"a\""), "{e}");
    }
}
