//! A recording as a card: the source `hybrot replay` puts in place of the
//! board. Pure: the recording's samples (and ground truth) in, consecutive
//! blocks out, with the original sample indices, so a replay of a live run
//! names every sample as the live run did.

use hybrot_algo::synthetic::TruthRecord;
use hybrot_algo::Label;
use hybrot_recording::Recording;

use crate::CardError;

/// The samples of a recording in the pipeline's channel order.
#[derive(Debug, Clone)]
pub struct ReplaySource {
    indices: Vec<u64>,
    channels: Vec<Vec<f32>>,
    pos: usize,
    /// Ground truth with the sample after which it may be published (a burst
    /// once it has ended, as a live synthetic card reports it).
    truth: Vec<(u64, TruthRecord)>,
    truth_pos: usize,
}

/// Where the next block lies in the source.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BlockSpan {
    /// Position of its first sample in the source's arrays.
    pub start: usize,
    pub len: usize,
    /// Its first sample's index.
    pub first_sample: u64,
}

impl ReplaySource {
    /// The samples of `rec` for the pipeline's `channels` (by name), at
    /// `sample_rate_hz`. Refuses a recording of another rate or lacking a channel.
    pub fn from_recording(
        rec: &Recording,
        channels: &[String],
        sample_rate_hz: f64,
    ) -> Result<Self, CardError> {
        if let Some(info) = &rec.run_info {
            if (info.sample_rate_hz - sample_rate_hz).abs() > 1e-6 * sample_rate_hz.max(1.0) {
                return Err(CardError::Parameters(format!(
                    "the recording was sampled at {} Hz, the configuration runs at {} Hz",
                    info.sample_rate_hz, sample_rate_hz
                )));
            }
        }
        let (indices, channels) = rec.channel_arrays(channels).map_err(|e| {
            CardError::Parameters(format!("the recording cannot feed this configuration: {e}"))
        })?;
        if indices.is_empty() {
            return Err(CardError::Parameters(
                "the recording holds no samples".into(),
            ));
        }
        let mut truth: Vec<(u64, TruthRecord)> = Vec::new();
        for s in &rec.truth_spikes {
            if let Some(neuron) = Label::from_name(&s.neuron) {
                let t = TruthRecord::Spike {
                    neuron,
                    sample: s.sample,
                };
                truth.push((s.sample, t));
            }
        }
        for b in &rec.truth_bursts {
            if let Some(neuron) = Label::from_name(&b.neuron) {
                let t = TruthRecord::Burst {
                    neuron,
                    onset_sample: b.onset_sample,
                    offset_sample: b.offset_sample,
                };
                truth.push((b.offset_sample, t));
            }
        }
        // Stable: records ready at the same sample keep the recording's order.
        truth.sort_by_key(|&(ready, _)| ready);
        Ok(Self {
            indices,
            channels,
            pos: 0,
            truth,
            truth_pos: 0,
        })
    }

    /// Samples in all.
    pub fn len(&self) -> usize {
        self.indices.len()
    }

    pub fn is_empty(&self) -> bool {
        self.indices.is_empty()
    }

    pub fn first_sample(&self) -> u64 {
        self.indices.first().copied().unwrap_or(0)
    }

    /// The values of channel `c` (the pipeline's order).
    pub fn channel(&self, c: usize) -> &[f32] {
        &self.channels[c]
    }

    /// Samples already handed out.
    pub fn position(&self) -> usize {
        self.pos
    }

    /// The next block: up to `max` samples with consecutive indices (a gap in
    /// the recording starts a new block, as a gap does live). `None` at the end.
    pub fn next_block(&mut self, max: usize) -> Option<BlockSpan> {
        let start = self.pos;
        let first_sample = *self.indices.get(start)?;
        let mut len = 1;
        while len < max.max(1)
            && self
                .indices
                .get(start + len)
                .is_some_and(|&i| i == first_sample + len as u64)
        {
            len += 1;
        }
        self.pos += len;
        Some(BlockSpan {
            start,
            len,
            first_sample,
        })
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
    use hybrot_recording::{RunInfoRecord, SamplesRecord, TruthBurstRecord, TruthSpikeRecord};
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

    fn recording() -> Recording {
        Recording {
            run_info: Some(RunInfoRecord {
                sample_rate_hz: 10_000.0,
                ..RunInfoRecord::default()
            }),
            // Out of order, with a gap after sample 4.
            samples: vec![
                block(10, &[10.0, 11.0], &[-10.0, -11.0]),
                block(
                    0,
                    &[0.0, 1.0, 2.0, 3.0, 4.0],
                    &[0.0, -1.0, -2.0, -3.0, -4.0],
                ),
            ],
            truth_spikes: vec![TruthSpikeRecord {
                neuron: "PD".into(),
                sample: 3,
            }],
            truth_bursts: vec![TruthBurstRecord {
                neuron: "LP".into(),
                onset_sample: 1,
                offset_sample: 10,
            }],
            ..Recording::default()
        }
    }

    fn names(n: &[&str]) -> Vec<String> {
        n.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn blocks_follow_the_recording_in_order_and_break_at_gaps() {
        let mut src = ReplaySource::from_recording(
            &recording(),
            &names(&["intracellular", "extracellular"]),
            10_000.0,
        )
        .unwrap();
        assert_eq!(src.len(), 7);
        let spans: Vec<BlockSpan> = std::iter::from_fn(|| src.next_block(3)).collect();
        let got: Vec<(u64, usize)> = spans.iter().map(|s| (s.first_sample, s.len)).collect();
        assert_eq!(got, vec![(0, 3), (3, 2), (10, 2)]);
        // The pipeline's channel order, not the recording's.
        assert_eq!(src.channel(0)[spans[1].start..][..2], [-3.0, -4.0]);
        assert_eq!(src.channel(1)[spans[2].start..][..2], [10.0, 11.0]);
        assert_eq!(src.next_block(3), None);
    }

    #[test]
    fn truth_goes_out_once_its_samples_have() {
        let mut src =
            ReplaySource::from_recording(&recording(), &names(&["extracellular"]), 10_000.0)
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
    fn another_rate_or_a_missing_channel_is_refused() {
        let e = ReplaySource::from_recording(&recording(), &names(&["extracellular"]), 20_000.0)
            .unwrap_err();
        assert!(e.to_string().contains("10000 Hz"), "{e}");
        let e = ReplaySource::from_recording(&recording(), &names(&["pdn"]), 10_000.0).unwrap_err();
        assert!(e.to_string().contains("pdn"), "{e}");
        let empty = Recording::default();
        assert!(ReplaySource::from_recording(&empty, &names(&["x"]), 10_000.0).is_err());
    }
}
