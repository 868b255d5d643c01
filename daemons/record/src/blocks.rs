//! The recorder's two pieces of logic that are more than a copy: merging
//! consecutive sample blocks into records of about 50 ms
//! ([`hybrot_recording::samples_per_record`]), and turning labels
//! into runs of one label (dropping the blocks a restarted classifier repeats).

use std::collections::BTreeMap;

use hybrot_ipc_schema::{Label, LabelBlock, SampleBlock, LABELS_PER_WINDOW};
use hybrot_recording::{LabelRunRecord, SamplesRecord};
use hybrot_runtime::RepeatFilter;

/// The name a neuron code is recorded under ("unknown" for no label).
pub fn neuron_name(v: u8) -> String {
    Label::from_u8(v).map_or("unknown", Label::name).to_string()
}

/// Accumulates consecutive sample blocks into records of at most `per_record` samples.
pub struct SampleMerger {
    names: Vec<String>,
    per_record: usize,
    pending: Option<SamplesRecord>,
}

impl SampleMerger {
    /// Records with one column per channel name, in this order, of at most
    /// `per_record` samples (at least 1).
    pub fn new(names: Vec<String>, per_record: usize) -> Self {
        Self {
            names,
            per_record: per_record.max(1),
            pending: None,
        }
    }

    /// Adds a block; records completed by it go to `out`.
    pub fn push(&mut self, block: &SampleBlock, out: &mut Vec<SamplesRecord>) {
        let n = block.len();
        if n == 0 {
            return;
        }
        if let Some(p) = &self.pending {
            let contiguous = p.first_sample + p.count as u64 == block.first_sample;
            if !contiguous || p.count as usize + n > self.per_record {
                out.extend(self.pending.take());
            }
        }
        let names = &self.names;
        let per_record = self.per_record;
        let p = self.pending.get_or_insert_with(|| SamplesRecord {
            first_sample: block.first_sample,
            count: 0,
            t_first_ns: block.t_acq_ns[0],
            t_acq_ns: 0,
            channels: names
                .iter()
                .map(|name| (name.clone(), Vec::with_capacity(per_record)))
                .collect::<BTreeMap<_, _>>(),
        });
        for (c, name) in names.iter().enumerate().take(block.channels()) {
            if let Some(v) = p.channels.get_mut(name) {
                v.extend_from_slice(block.channel(c));
            }
        }
        p.count += n as u32;
        p.t_acq_ns = block.t_acq_ns[n - 1];
    }

    /// Hands over the record in progress.
    pub fn flush(&mut self, out: &mut Vec<SamplesRecord>) {
        out.extend(self.pending.take());
    }
}

/// Turns per-sample labels into runs of one label.
#[derive(Default)]
pub struct LabelRuns {
    /// The run in progress and its label's code (compared per label, so a
    /// name is built only when a run starts: labels come per sample).
    current: Option<(u8, LabelRunRecord)>,
    /// A restarted classifier labels its history again: those blocks are repeats.
    repeats: RepeatFilter,
}

impl LabelRuns {
    /// Adds a block of labels; runs it ended go to `out`.
    pub fn push(&mut self, block: &LabelBlock, out: &mut Vec<LabelRunRecord>) {
        if !self.repeats.take(block.trace.origin_sample) {
            return;
        }
        for i in 0..block.len() {
            // Codes that are no label all record as "unknown": one run.
            let code = Label::from_u8(block.labels[i]).map_or(u8::MAX, |l| l as u8);
            let sample = block.samples[i];
            // Per-sample labels must be contiguous to extend a run; window labels
            // are a hop apart, so a run of them is the same label in a row.
            let follows = |run: &LabelRunRecord| match block.granularity {
                LABELS_PER_WINDOW => sample >= run.last_sample,
                _ => run.last_sample + 1 == sample,
            };
            match &mut self.current {
                Some((c, run)) if *c == code && follows(run) => {
                    run.last_sample = sample;
                }
                _ => {
                    out.extend(self.current.take().map(|(_, run)| run));
                    self.current = Some((
                        code,
                        LabelRunRecord {
                            neuron: neuron_name(block.labels[i]),
                            first_sample: sample,
                            last_sample: sample,
                        },
                    ));
                }
            }
        }
    }

    /// Hands over the run in progress.
    pub fn flush(&mut self, out: &mut Vec<LabelRunRecord>) {
        out.extend(self.current.take().map(|(_, run)| run));
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use hybrot_ipc_schema::{TraceHeader, LABELS_PER_SAMPLE};

    fn samples(first: u64, n: usize) -> SampleBlock {
        let mut b = SampleBlock {
            first_sample: first,
            len: n as u32,
            channel_count: 2,
            ..SampleBlock::default()
        };
        for i in 0..n {
            let k = first + i as u64;
            b.t_acq_ns[i] = k * 100;
            b.column_mut(0)[i] = k as f32;
            b.column_mut(1)[i] = -(k as f32);
        }
        b
    }

    fn labels(granularity: u32, at: &[(u64, Label)]) -> LabelBlock {
        let mut b = LabelBlock {
            granularity,
            len: at.len() as u32,
            ..LabelBlock::default()
        };
        for (i, (s, n)) in at.iter().enumerate() {
            b.samples[i] = *s;
            b.labels[i] = n.as_u8();
        }
        let newest = at.iter().map(|(s, _)| *s).max().unwrap_or(0);
        b.trace = TraceHeader::new(newest, 0);
        b
    }

    #[test]
    fn contiguous_blocks_become_records_of_at_most_100_samples_and_a_gap_cuts_one() {
        let mut m = SampleMerger::new(vec!["a".into(), "b".into()], 100);
        let mut out = Vec::new();
        for k in 0..30 {
            m.push(&samples(k * 4, 4), &mut out);
        }
        // 120 samples: one full record of 100, 20 pending.
        assert_eq!(out.len(), 1);
        assert_eq!((out[0].first_sample, out[0].count), (0, 100));
        assert_eq!(out[0].channels["a"][99], 99.0);
        assert_eq!(out[0].channels["b"][99], -99.0);
        assert_eq!((out[0].t_first_ns, out[0].t_acq_ns), (0, 9900));
        // A gap closes the pending record at the gap.
        m.push(&samples(500, 3), &mut out);
        assert_eq!((out[1].first_sample, out[1].count), (100, 20));
        m.flush(&mut out);
        assert_eq!((out[2].first_sample, out[2].count), (500, 3));
        assert_eq!(out[2].channels["a"], vec![500.0, 501.0, 502.0]);
        // Empty blocks change nothing.
        m.push(&samples(503, 0), &mut out);
        m.flush(&mut out);
        assert_eq!(out.len(), 3);
    }

    #[test]
    fn per_sample_labels_become_runs_and_repeated_blocks_are_dropped() {
        let mut r = LabelRuns::default();
        let mut out = Vec::new();
        r.push(
            &labels(
                LABELS_PER_SAMPLE,
                &[(0, Label::Noise), (1, Label::Lp), (2, Label::Lp)],
            ),
            &mut out,
        );
        // A restarted classifier repeats samples 1..=2: dropped.
        r.push(
            &labels(LABELS_PER_SAMPLE, &[(1, Label::Lp), (2, Label::Lp)]),
            &mut out,
        );
        r.push(
            &labels(LABELS_PER_SAMPLE, &[(3, Label::Lp), (4, Label::Pd)]),
            &mut out,
        );
        // A gap ends a run even with the same label.
        r.push(&labels(LABELS_PER_SAMPLE, &[(9, Label::Pd)]), &mut out);
        r.flush(&mut out);
        let runs: Vec<(&str, u64, u64)> = out
            .iter()
            .map(|r| (r.neuron.as_str(), r.first_sample, r.last_sample))
            .collect();
        assert_eq!(
            runs,
            vec![("noise", 0, 0), ("LP", 1, 3), ("PD", 4, 4), ("PD", 9, 9)]
        );
    }

    #[test]
    fn window_labels_a_hop_apart_extend_a_run() {
        let mut r = LabelRuns::default();
        let mut out = Vec::new();
        for (s, n) in [(100, Label::Py), (200, Label::Py), (300, Label::Pd)] {
            r.push(&labels(LABELS_PER_WINDOW, &[(s, n)]), &mut out);
        }
        r.flush(&mut out);
        let runs: Vec<(&str, u64, u64)> = out
            .iter()
            .map(|r| (r.neuron.as_str(), r.first_sample, r.last_sample))
            .collect();
        assert_eq!(runs, vec![("PY", 100, 200), ("PD", 300, 300)]);
    }
}
