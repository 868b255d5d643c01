//! A recording as a card: the source `hybrot replay` puts in place of the
//! board. The samples stream from the file (one MCAP chunk in memory at a
//! time, so an hour-long recording replays in bounded memory), in the
//! recording's blocks cut to the pipeline's block size, with their original
//! sample indices, so a replay of a live run names every sample as the live
//! run did. Ground truth (small) is read first, in a pass that skips the samples.

use std::path::Path;

use hybrot_algo::Label;
use hybrot_preparation::synthetic::TruthRecord;
use hybrot_recording::{Record, RecordingError, RecordingStream, RunSampleStream, SamplesBlock};

use crate::CardError;

type Blocks = Box<dyn Iterator<Item = Result<SamplesBlock, RecordingError>> + Send>;

/// The samples of a recording in the pipeline's channel order, block by block.
pub struct ReplaySource {
    blocks: Blocks,
    channels: Vec<String>,
    /// The block being handed out, with the column of each pipeline channel.
    current: Option<(SamplesBlock, Vec<usize>)>,
    /// Samples of `current` already handed out, and the span handed out last.
    offset: usize,
    span: Option<BlockSpan>,
    emitted: u64,
    /// Ground truth with the sample after which it may be published (a burst
    /// once it has ended, as a live synthetic card reports it).
    truth: Vec<(u64, TruthRecord)>,
    truth_pos: usize,
    /// Each damaged segment: what is wrong and how many sample blocks precede it.
    damage: Vec<String>,
    /// The recorded card's conversions by channel name (its first `/run/info`).
    conversions: std::collections::BTreeMap<String, hybrot_algo::codes::CodeConversion>,
}

impl std::fmt::Debug for ReplaySource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ReplaySource")
            .field("channels", &self.channels)
            .field("emitted", &self.emitted)
            .finish()
    }
}

/// The samples handed out last.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BlockSpan {
    /// Index of the first sample.
    pub first_sample: u64,
    pub len: usize,
    /// Where they start in the current recorded block.
    start: usize,
}

impl BlockSpan {
    pub fn last_sample(&self) -> u64 {
        self.first_sample + self.len as u64 - 1
    }
}

fn replay_error(e: impl std::fmt::Display) -> CardError {
    CardError::Parameters(format!("the recording cannot be replayed: {e}"))
}

/// A recorded truth record as the card's.
fn truth_of(record: &Record) -> Option<(u64, TruthRecord)> {
    match record {
        Record::TruthSpike(s) => Some((
            s.sample,
            TruthRecord::Spike {
                neuron: Label::from_name(&s.neuron)?,
                sample: s.sample,
            },
        )),
        Record::TruthBurst(b) => Some((
            b.offset_sample,
            TruthRecord::Burst {
                neuron: Label::from_name(&b.neuron)?,
                onset_sample: b.onset_sample,
                offset_sample: b.offset_sample,
            },
        )),
        _ => None,
    }
}

impl ReplaySource {
    /// The run whose first segment is `path`, for the pipeline's `channels` (by
    /// name) at `sample_rate_hz`: refuses a recording of another rate, without
    /// samples, or lacking a channel (as far as its first block shows).
    pub fn open(path: &Path, channels: &[String], sample_rate_hz: f64) -> Result<Self, CardError> {
        let mut rate = None;
        let mut conversions = None;
        let mut truth = Vec::new();
        let mut damage = Vec::new();
        for segment in hybrot_recording::segments_of(path) {
            let mut stream =
                RecordingStream::open_without_samples(&segment).map_err(replay_error)?;
            for record in stream.by_ref() {
                let record = record.map_err(replay_error)?;
                if let Record::RunInfo(info) = &record {
                    rate.get_or_insert(info.sample_rate_hz);
                    conversions.get_or_insert_with(|| info.conversions.clone());
                }
                truth.extend(truth_of(&record));
            }
            if let Some(d) = stream.damage() {
                let blocks = stream
                    .topics()
                    .get(hybrot_recording::TOPIC_SAMPLES)
                    .copied()
                    .unwrap_or(0);
                damage.push(format!(
                    "{} is damaged ({d}); replaying what is readable: {blocks} sample blocks \
                     before the damage, nothing after it",
                    segment.display()
                ));
            }
        }
        if let Some(r) = rate {
            if (r - sample_rate_hz).abs() > 1e-6 * sample_rate_hz.max(1.0) {
                return Err(CardError::Parameters(format!(
                    "the recording was sampled at {r} Hz, the configuration runs at {sample_rate_hz} Hz"
                )));
            }
        }
        let blocks = RunSampleStream::open(path).map_err(replay_error)?;
        let mut source = Self::from_blocks(Box::new(blocks), channels, truth)?;
        source.damage = damage;
        source.conversions = conversions.unwrap_or_default();
        Ok(source)
    }

    /// One line per damaged segment of the recording (empty when none is).
    pub fn damage(&self) -> &[String] {
        &self.damage
    }

    /// The recorded card's conversion of each pipeline channel, in pipeline
    /// order (`None` where the recording declares none): the replay hands them
    /// on as its card's, so that its own recording stores the same codes.
    pub fn conversions(&self) -> Vec<Option<hybrot_algo::codes::CodeConversion>> {
        self.channels
            .iter()
            .map(|name| self.conversions.get(name).copied())
            .collect()
    }

    /// A source over `blocks` (in sample order) with `truth` (any order).
    pub fn from_blocks(
        blocks: Blocks,
        channels: &[String],
        mut truth: Vec<(u64, TruthRecord)>,
    ) -> Result<Self, CardError> {
        // Stable: records ready at the same sample keep the recording's order.
        truth.sort_by_key(|&(ready, _)| ready);
        let mut source = Self {
            blocks,
            channels: channels.to_vec(),
            current: None,
            offset: 0,
            span: None,
            emitted: 0,
            truth,
            truth_pos: 0,
            damage: Vec::new(),
            conversions: Default::default(),
        };
        if !source.advance()? {
            return Err(CardError::Parameters(
                "the recording holds no samples".into(),
            ));
        }
        Ok(source)
    }

    /// Moves to the next recorded block with samples; false at the end.
    fn advance(&mut self) -> Result<bool, CardError> {
        loop {
            let Some(block) = self.blocks.next() else {
                self.current = None;
                return Ok(false);
            };
            let block = block.map_err(replay_error)?;
            if block.count == 0 {
                continue;
            }
            let columns = self
                .channels
                .iter()
                .map(|name| {
                    block.names.iter().position(|n| n == name).ok_or_else(|| {
                        CardError::Parameters(format!(
                            "the recording has no channel {name:?} at sample {} (it has {:?})",
                            block.first_sample, block.names
                        ))
                    })
                })
                .collect::<Result<Vec<usize>, CardError>>()?;
            self.current = Some((block, columns));
            self.offset = 0;
            return Ok(true);
        }
    }

    /// The index of the next sample to be handed out (the first, before any).
    pub fn next_sample(&self) -> Option<u64> {
        self.current
            .as_ref()
            .map(|(b, _)| b.first_sample + self.offset as u64)
    }

    /// Samples handed out so far.
    pub fn emitted(&self) -> u64 {
        self.emitted
    }

    /// The next block: up to `max` consecutive samples (a recorded block's end
    /// ends it: a gap in the recording stays a gap). `None` at the end.
    pub fn next_block(&mut self, max: usize) -> Result<Option<BlockSpan>, CardError> {
        if let Some((block, _)) = &self.current {
            if self.offset >= block.count as usize && !self.advance()? {
                return Ok(None);
            }
        }
        let Some((block, _)) = &self.current else {
            return Ok(None);
        };
        let start = self.offset;
        let len = (block.count as usize - start).min(max.max(1));
        self.offset += len;
        self.emitted += len as u64;
        let span = BlockSpan {
            first_sample: block.first_sample + start as u64,
            len,
            start,
        };
        self.span = Some(span);
        Ok(Some(span))
    }

    /// The values of pipeline channel `c` in the span handed out last.
    pub fn values(&self, c: usize) -> &[f32] {
        let (Some((block, columns)), Some(span)) = (&self.current, &self.span) else {
            return &[];
        };
        columns
            .get(c)
            .and_then(|&col| block.channel(col))
            .and_then(|v| v.get(span.start..span.start + span.len))
            .unwrap_or(&[])
    }

    /// The ground truth that may go out once sample `up_to` has.
    pub fn truth_until(&mut self, up_to: u64) -> impl Iterator<Item = TruthRecord> + '_ {
        let from = self.truth_pos;
        let n = self.truth[from..].partition_point(|&(ready, _)| ready <= up_to);
        self.truth_pos += n;
        self.truth[from..from + n].iter().map(|&(_, t)| t)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use hybrot_recording::{
        RecordingWriter, RunInfoRecord, SamplesRecord, TruthBurstRecord, TruthSpikeRecord,
        WriterOptions,
    };
    use std::collections::BTreeMap;

    fn block(first: u64, a: &[f32], b: &[f32]) -> SamplesRecord {
        let mut channels = BTreeMap::new();
        channels.insert("extracellular".to_string(), a.to_vec());
        channels.insert("intracellular".to_string(), b.to_vec());
        SamplesRecord {
            first_sample: first,
            count: a.len() as u32,
            t_first_ns: 0,
            t_acq_ns: 0,
            channels,
        }
    }

    /// A recording on disk: blocks 0..5 and 10..12 (a gap), truth, 10 kHz.
    fn recording(dir: &Path) -> std::path::PathBuf {
        let path = dir.join("rec.mcap");
        let mut w = RecordingWriter::create(&path, WriterOptions::default()).unwrap();
        let records = [
            Record::RunInfo(RunInfoRecord {
                sample_rate_hz: 10_000.0,
                ..RunInfoRecord::default()
            }),
            Record::Samples(block(
                0,
                &[0.0, 1.0, 2.0, 3.0, 4.0],
                &[0.0, -1.0, -2.0, -3.0, -4.0],
            )),
            Record::TruthSpike(TruthSpikeRecord {
                neuron: "PD".into(),
                sample: 3,
            }),
            Record::Samples(block(10, &[10.0, 11.0], &[-10.0, -11.0])),
            Record::TruthBurst(TruthBurstRecord {
                neuron: "LP".into(),
                onset_sample: 1,
                offset_sample: 10,
            }),
        ];
        for r in &records {
            w.write(r, 0, 0).unwrap();
        }
        w.finish().unwrap();
        path
    }

    fn names(n: &[&str]) -> Vec<String> {
        n.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn blocks_follow_the_recording_and_break_at_its_blocks() {
        let dir = tempfile::tempdir().unwrap();
        let path = recording(dir.path());
        let mut src =
            ReplaySource::open(&path, &names(&["intracellular", "extracellular"]), 10_000.0)
                .unwrap();
        assert_eq!(src.next_sample(), Some(0));
        let mut got = Vec::new();
        while let Some(span) = src.next_block(3).unwrap() {
            got.push((
                span.first_sample,
                span.len,
                src.values(0).to_vec(),
                src.values(1).to_vec(),
            ));
        }
        assert_eq!(
            got,
            vec![
                (0, 3, vec![0.0, -1.0, -2.0], vec![0.0, 1.0, 2.0]),
                (3, 2, vec![-3.0, -4.0], vec![3.0, 4.0]),
                (10, 2, vec![-10.0, -11.0], vec![10.0, 11.0]),
            ],
            "the pipeline's channel order, not the recording's"
        );
        assert_eq!(src.emitted(), 7);
        assert_eq!(src.next_block(3).unwrap(), None);
    }

    #[test]
    fn truth_goes_out_once_its_samples_have() {
        let dir = tempfile::tempdir().unwrap();
        let mut src =
            ReplaySource::open(&recording(dir.path()), &names(&["extracellular"]), 10_000.0)
                .unwrap();
        assert_eq!(src.truth_until(2).count(), 0);
        let spikes: Vec<_> = src.truth_until(4).collect();
        assert_eq!(
            spikes,
            vec![TruthRecord::Spike {
                neuron: Label::Pd,
                sample: 3
            }]
        );
        assert_eq!(src.truth_until(4).count(), 0, "each record once");
        assert_eq!(src.truth_until(11).count(), 1);
    }

    #[test]
    fn another_rate_a_missing_channel_or_no_samples_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = recording(dir.path());
        let e = ReplaySource::open(&path, &names(&["extracellular"]), 20_000.0).unwrap_err();
        assert!(e.to_string().contains("10000 Hz"), "{e}");
        let e = ReplaySource::open(&path, &names(&["pdn"]), 10_000.0).unwrap_err();
        assert!(e.to_string().contains("pdn"), "{e}");
        let empty = ReplaySource::from_blocks(Box::new(std::iter::empty()), &names(&["x"]), vec![]);
        assert!(empty.is_err());
        let junk = dir.path().join("junk.mcap");
        std::fs::write(&junk, b"not mcap").unwrap();
        assert!(ReplaySource::open(&junk, &names(&["x"]), 10_000.0).is_err());
    }
}
