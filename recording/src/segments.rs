//! The segments of one run: a recorder that is restarted mid-run writes the
//! next file (`run.mcap`, `run.1.mcap`, `run.2.mcap`, ...) and is handed, by the
//! IPC services' history, what was published while it was down. Consecutive
//! segments therefore overlap; [`read_run`] reads them all and merges them into
//! one [`Recording`] with every message once.
//!
//! What "once" means per record type: sample blocks and label runs are cut so
//! that no sample index is covered twice (where two segments hold the same
//! sample they hold the same message, so which copy is kept does not matter);
//! every other record is dropped when an identical record (same JSON) is
//! already in. The recorder's own stall records are kept from every segment.

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::cdr::SamplesBlock;
use crate::error::RecordingError;
use crate::reader::{read_recording, Recording, SampleStream};
use crate::records::{LabelRunRecord, SamplesRecord};

/// The path of segment `n` of the run whose first file is `base`
/// (`run.mcap` → `run.1.mcap`; a name without an extension gets `.1`).
pub fn segment_path(base: &Path, n: usize) -> PathBuf {
    if n == 0 {
        return base.to_path_buf();
    }
    let stem = base
        .file_stem()
        .map_or_else(Default::default, |s| s.to_os_string());
    let mut name = stem;
    name.push(format!(".{n}"));
    if let Some(ext) = base.extension() {
        name.push(".");
        name.push(ext);
    }
    base.with_file_name(name)
}

/// The segments of the run `base` that exist, in order (stops at the first
/// missing one: a recorder always writes the first free segment).
pub fn segments_of(base: &Path) -> Vec<PathBuf> {
    (0..)
        .map(|n| segment_path(base, n))
        .take_while(|p| p.exists())
        .collect()
}

/// Segments of `base` that exist anywhere in the numbering (for refusing to
/// overwrite a run, or removing one with `--force`).
pub fn existing_segments(base: &Path) -> Vec<PathBuf> {
    // A gap in the numbering is possible only if someone removed a file;
    // look a little past it.
    let mut found = Vec::new();
    let mut missing = 0;
    for n in 0.. {
        let p = segment_path(base, n);
        if p.exists() {
            found.push(p);
            missing = 0;
        } else {
            missing += 1;
            if missing > 8 {
                break;
            }
        }
    }
    found
}
/// Why a recording's path cannot be claimed for a new run.
#[derive(Debug, thiserror::Error)]
pub enum ClaimError {
    #[error("{} exists: refusing to overwrite a recording (pass --force, or choose another --record)", .0.display())]
    Exists(PathBuf),
    #[error("removing {}: {source}", .path.display())]
    Remove {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// Makes sure a new run can record to `base` and its segments. The recorder
/// never overwrites a file (it creates each exclusively), so an existing run
/// (any of its segments) is refused before any stage starts, unless `force`
/// removes it.
pub fn claim(base: &Path, force: bool) -> Result<(), ClaimError> {
    let existing = existing_segments(base);
    match existing.first() {
        None => Ok(()),
        Some(first) if !force => Err(ClaimError::Exists(first.clone())),
        Some(_) => existing.iter().try_for_each(|p| {
            std::fs::remove_file(p).map_err(|source| ClaimError::Remove {
                path: p.clone(),
                source,
            })
        }),
    }
}

/// An MCAP file's leading magic: a file shorter than it has no header.
const MCAP_MAGIC_LEN: u64 = 8;

/// Whether `path` is too short to hold an MCAP header (a recorder that could
/// not write one).
fn headless(path: &Path) -> bool {
    std::fs::metadata(path).is_ok_and(|m| m.len() < MCAP_MAGIC_LEN)
}

/// The first segment of `base` not yet written.
pub fn next_segment(base: &Path) -> PathBuf {
    (0..)
        .map(|n| segment_path(base, n))
        .find(|p| !p.exists())
        .unwrap_or_else(|| base.to_path_buf())
}

/// Reads every segment of the run `base` (tolerantly: a segment whose recorder
/// was killed ends early) and merges them. Damage is reported per segment; a
/// segment that is not followed by another and is damaged is still damage.
pub fn read_run(base: &Path) -> Result<Recording, RecordingError> {
    read_run_with(base, read_recording)
}

/// [`read_run`] without the samples ([`crate::read_recording_without_samples`]).
pub fn read_run_without_samples(base: &Path) -> Result<Recording, RecordingError> {
    read_run_with(base, crate::read_recording_without_samples)
}

/// [`read_run`] without the samples or the ground-truth spikes
/// ([`crate::read_recording_without_samples_or_spikes`]).
pub fn read_run_without_samples_or_spikes(base: &Path) -> Result<Recording, RecordingError> {
    read_run_with(base, crate::read_recording_without_samples_or_spikes)
}

/// The ground-truth spikes of the run `base` before sample `below`, every
/// segment streamed without its samples and nothing else kept: what `hybrot
/// train --labels truth` needs of a long run (a 12-hour simulation holds two
/// million spikes) when it trains on its first minutes. Sorted by sample; a
/// spike recorded twice (a restarted recorder's overlap) is kept once.
pub fn read_run_truth_spikes(
    base: &Path,
    below: u64,
) -> Result<Vec<crate::TruthSpikeRecord>, RecordingError> {
    let mut spikes = Vec::new();
    for p in segments_of(base) {
        if headless(&p) {
            continue;
        }
        for record in crate::RecordingStream::open_without_samples(&p)? {
            if let crate::Record::TruthSpike(s) = record? {
                if s.sample < below {
                    spikes.push(s);
                }
            }
        }
    }
    spikes.sort_by(|a, b| (a.sample, &a.neuron).cmp(&(b.sample, &b.neuron)));
    spikes.dedup();
    Ok(spikes)
}

fn read_run_with(
    base: &Path,
    read_one: fn(&Path) -> Result<Recording, RecordingError>,
) -> Result<Recording, RecordingError> {
    let paths = segments_of(base);
    if paths.len() <= 1 {
        return read_one(base);
    }
    let mut parts = Vec::with_capacity(paths.len());
    let mut skipped = Vec::new();
    for p in &paths {
        let name = p
            .file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into());
        // A segment with no header (a recorder that could not write one: a full
        // disk) holds nothing: the run is read without it, and says so.
        if headless(p) {
            skipped.push(format!("{name}: empty or headless segment skipped"));
            continue;
        }
        let mut rec = read_one(p)?;
        if let Some(d) = rec.damage.take() {
            rec.damage = Some(format!("{name}: {d}"));
        }
        parts.push(rec);
    }
    let mut run = merge_segments(parts);
    if !skipped.is_empty() {
        skipped.extend(run.damage.take());
        run.damage = Some(skipped.join("; "));
    }
    Ok(run)
}

/// Merges the recordings of consecutive segments (in order) into one.
pub fn merge_segments(parts: Vec<Recording>) -> Recording {
    let mut out = Recording::default();
    let mut damage = Vec::new();
    let mut seen = Seen::default();
    let mut samples = Vec::new();
    let mut labels = Vec::new();
    for part in parts {
        if out.run_info.is_none() {
            out.run_info = part.run_info;
        }
        samples.extend(part.samples);
        labels.extend(part.labels);
        seen.extend("events", &mut out.events, part.events);
        seen.extend("intervals", &mut out.intervals, part.intervals);
        seen.extend("oscillators", &mut out.oscillators, part.oscillators);
        seen.extend("joints", &mut out.joints, part.joints);
        seen.extend("robot_states", &mut out.robot_states, part.robot_states);
        seen.extend("commands", &mut out.commands, part.commands);
        seen.extend("outputs", &mut out.outputs, part.outputs);
        seen.extend("truth_spikes", &mut out.truth_spikes, part.truth_spikes);
        seen.extend("truth_bursts", &mut out.truth_bursts, part.truth_bursts);
        for (stage, records) in part.health {
            let into = out.health.entry(stage.clone()).or_default();
            seen.extend(&format!("health/{stage}"), into, records);
        }
        out.stalls.extend(part.stalls);
        for (topic, n) in part.topics {
            *out.topics.entry(topic).or_default() += n;
        }
        for (topic, n) in part.undecodable {
            *out.undecodable.entry(topic).or_default() += n;
        }
        damage.extend(part.damage);
    }
    out.samples = merge_sample_blocks(samples);
    out.labels = merge_label_runs(labels);
    out.damage = (!damage.is_empty()).then(|| damage.join("; "));
    out
}

/// Identical records already taken, per record type.
#[derive(Default)]
struct Seen {
    keys: HashSet<(String, String)>,
}

impl Seen {
    fn extend<T: Serialize>(&mut self, kind: &str, into: &mut Vec<T>, from: Vec<T>) {
        for r in from {
            // A record that does not serialise cannot be compared: keep it.
            let key = serde_json::to_string(&r).unwrap_or_default();
            if key.is_empty() || self.keys.insert((kind.to_string(), key)) {
                into.push(r);
            }
        }
    }
}

/// Sample blocks in sample order with every sample once: a block that starts
/// inside what an earlier-starting block covers loses its covered head (its first sample's
/// time interpolated between the block's end times).
pub fn merge_sample_blocks(mut blocks: Vec<SamplesRecord>) -> Vec<SamplesRecord> {
    blocks.sort_by_key(|b| b.first_sample);
    let mut out: Vec<SamplesRecord> = Vec::with_capacity(blocks.len());
    let mut next = 0u64;
    for mut b in blocks {
        let end = b.first_sample + u64::from(b.count);
        if b.count == 0 || end <= next {
            continue;
        }
        if b.first_sample < next {
            let cut = (next - b.first_sample) as usize;
            let n = b.count as usize;
            if n > 1 {
                let span = b.t_acq_ns.saturating_sub(b.t_first_ns) as f64;
                b.t_first_ns += (span * cut as f64 / (n - 1) as f64) as u64;
            }
            for v in b.channels.values_mut() {
                v.drain(..cut.min(v.len()));
            }
            b.first_sample = next;
            b.count -= cut as u32;
        }
        next = end;
        out.push(b);
    }
    out
}

/// The samples of every segment of a run, streamed: segment after segment (the
/// same files as [`read_run`]), each read with a tolerant [`SampleStream`], and
/// every sample index given once, as [`merge_sample_blocks`] does: a block
/// wholly covered by what came before is dropped, one that overlaps it loses its
/// covered head (the overlap is the next segment's history). A segment's damage
/// ends that segment, not the run; [`RunSampleStream::damage`] lists each
/// damaged segment with its file name. Blocks are taken in file order (the
/// recorder writes them in sample order), not sorted, so where segments
/// overlap the blocks may be cut elsewhere than [`read_run`] cuts them; the
/// samples and their values are the same.
pub struct RunSampleStream {
    paths: Vec<PathBuf>,
    next_path: usize,
    current: Option<(String, SampleStream)>,
    next_sample: u64,
    damage: Vec<String>,
}

impl RunSampleStream {
    /// The samples of the run whose first segment is `base`.
    pub fn open(base: &Path) -> Result<Self, RecordingError> {
        let mut paths = segments_of(base);
        if paths.is_empty() {
            // Let the open below name the missing file.
            paths.push(base.to_path_buf());
        }
        Ok(Self {
            paths,
            next_path: 0,
            current: None,
            next_sample: 0,
            damage: Vec::new(),
        })
    }

    /// The damaged segments so far, `name: description`, joined by "; " (as
    /// [`read_run`] reports them), `None` if none.
    pub fn damage(&self) -> Option<String> {
        (!self.damage.is_empty()).then(|| self.damage.join("; "))
    }
}

impl Iterator for RunSampleStream {
    type Item = Result<SamplesBlock, RecordingError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            let Some((name, stream)) = &mut self.current else {
                let path = self.paths.get(self.next_path)?;
                self.next_path += 1;
                let name = path
                    .file_name()
                    .map_or_else(String::new, |n| n.to_string_lossy().into());
                if self.paths.len() > 1 && headless(path) {
                    self.damage
                        .push(format!("{name}: empty or headless segment skipped"));
                    continue;
                }
                match SampleStream::open(path) {
                    Ok(s) => self.current = Some((name, s)),
                    Err(e) => {
                        self.next_path = self.paths.len();
                        return Some(Err(e));
                    }
                }
                continue;
            };
            match stream.next() {
                Some(Ok(mut b)) => {
                    let end = b.first_sample + u64::from(b.count);
                    if b.count == 0 || end <= self.next_sample {
                        continue;
                    }
                    if b.first_sample < self.next_sample {
                        b.skip_front((self.next_sample - b.first_sample) as usize);
                    }
                    self.next_sample = end;
                    return Some(Ok(b));
                }
                Some(Err(e)) => {
                    self.next_path = self.paths.len();
                    self.current = None;
                    return Some(Err(e));
                }
                None => {
                    if let Some(d) = stream.damage() {
                        self.damage.push(format!("{name}: {d}"));
                    }
                    self.current = None;
                }
            }
        }
    }
}

/// Label runs in sample order with every sample labelled once.
pub fn merge_label_runs(mut runs: Vec<LabelRunRecord>) -> Vec<LabelRunRecord> {
    runs.sort_by_key(|r| r.first_sample);
    let mut out: Vec<LabelRunRecord> = Vec::with_capacity(runs.len());
    let mut covered: Option<u64> = None;
    for mut r in runs {
        if let Some(c) = covered {
            if r.last_sample <= c {
                continue;
            }
            if r.first_sample <= c {
                r.first_sample = c + 1;
            }
        }
        covered = Some(r.last_sample);
        out.push(r);
    }
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn a_run_on_disk_is_claimed_only_by_force_and_then_every_segment_goes() {
        let dir = tempfile::tempdir().unwrap();
        let base = dir.path().join("run.mcap");
        claim(&base, false).unwrap();
        std::fs::write(&base, b"x").unwrap();
        std::fs::write(segment_path(&base, 1), b"x").unwrap();
        assert!(matches!(claim(&base, false), Err(ClaimError::Exists(_))));
        assert!(base.exists());
        claim(&base, true).unwrap();
        assert!(existing_segments(&base).is_empty());
    }
    use crate::records::{BurstEventRecord, TraceRecord};
    use std::collections::BTreeMap;

    fn block(first: u64, count: u32) -> SamplesRecord {
        let values: Vec<f32> = (first..first + u64::from(count))
            .map(|i| i as f32)
            .collect();
        SamplesRecord {
            first_sample: first,
            count,
            t_first_ns: first * 100,
            t_acq_ns: (first + u64::from(count) - 1) * 100,
            channels: BTreeMap::from([("x".to_string(), values)]),
        }
    }

    fn event(seq: u64, onset: u64) -> BurstEventRecord {
        BurstEventRecord {
            seq,
            neuron: "PD".into(),
            onset_sample: onset,
            decided_sample: onset + 5,
            t_acq_onset_ns: onset * 100,
            t_acq_ns: onset * 100 + 500,
            t_pub_ns: onset * 100 + 600,
            trace: TraceRecord {
                origin_sample: onset + 5,
                t_acq_ns: onset * 100 + 500,
                stamps: Vec::new(),
            },
        }
    }

    #[test]
    fn segment_names_follow_the_first_file() {
        let base = Path::new("/data/run.mcap");
        assert_eq!(segment_path(base, 0), base);
        assert_eq!(segment_path(base, 1), Path::new("/data/run.1.mcap"));
        assert_eq!(segment_path(base, 12), Path::new("/data/run.12.mcap"));
        assert_eq!(segment_path(Path::new("rec"), 2), Path::new("rec.2"));
    }

    #[test]
    fn overlapping_segments_give_every_sample_once_with_its_value() {
        // Segment 0 holds 0..250 in blocks of 100 (the last one cut at 250 by
        // the kill); segment 1 starts with history from 180.
        let seg0 = vec![block(0, 100), block(100, 100), block(200, 50)];
        let seg1 = vec![block(180, 100), block(280, 100)];
        let merged = merge_sample_blocks(seg0.into_iter().chain(seg1).collect());
        let mut next = 0;
        for b in &merged {
            assert_eq!(b.first_sample, next);
            let v = &b.channels["x"];
            assert_eq!(v.len(), b.count as usize);
            for (i, x) in v.iter().enumerate() {
                assert_eq!(*x, (b.first_sample + i as u64) as f32);
            }
            next = b.first_sample + u64::from(b.count);
        }
        assert_eq!(next, 380);
        // The history block from 180 lost its covered head; its first time is
        // its new first sample's.
        let trimmed = merged.iter().find(|b| b.first_sample == 200).unwrap();
        assert_eq!(trimmed.t_first_ns, 200 * 100);
        assert_eq!(trimmed.count, 80);
    }

    #[test]
    fn the_run_stream_gives_what_read_run_gives() {
        use crate::{Record, RecordingWriter, WriterOptions};
        let dir = tempfile::tempdir().unwrap();
        let base = dir.path().join("run.mcap");
        let seg0 = vec![block(0, 100), block(100, 100), block(200, 50)];
        let seg1 = vec![block(180, 100), block(100, 10), block(280, 100)];
        for (n, seg) in [seg0, seg1].into_iter().enumerate() {
            let mut w =
                RecordingWriter::create(&segment_path(&base, n), WriterOptions::default()).unwrap();
            for b in seg {
                w.write(&Record::Samples(b), 0, 0).unwrap();
            }
            w.finish().unwrap();
        }
        let mut stream = RunSampleStream::open(&base).unwrap();
        let streamed: Vec<SamplesRecord> =
            stream.by_ref().map(|b| b.unwrap().to_record()).collect();
        let merged = read_run(&base).unwrap().samples;
        // Every sample once, with its value, as read_run has it (the block
        // boundaries may differ: read_run sorts, the stream keeps file order).
        let flat = |v: &[SamplesRecord]| -> Vec<(u64, f32)> {
            v.iter()
                .flat_map(|b| {
                    let first = b.first_sample;
                    b.channels["x"]
                        .iter()
                        .enumerate()
                        .map(move |(i, x)| (first + i as u64, *x))
                })
                .collect()
        };
        assert_eq!(flat(&streamed), flat(&merged));
        assert_eq!(flat(&streamed).len(), 380);
        // The cut block's first time is its new first sample's.
        let cut = streamed.iter().find(|b| b.first_sample == 250).unwrap();
        assert_eq!((cut.count, cut.t_first_ns), (30, 250 * 100));
        assert_eq!(stream.damage(), None);
        assert_eq!(streamed.last().map(|b| b.first_sample), Some(280));
    }

    #[test]
    fn the_truth_spikes_before_a_sample_come_from_every_segment_once() {
        use crate::{Record, RecordingWriter, TruthSpikeRecord, WriterOptions};
        let dir = tempfile::tempdir().unwrap();
        let base = dir.path().join("run.mcap");
        let spike = |neuron: &str, sample: u64| TruthSpikeRecord {
            neuron: neuron.into(),
            sample,
        };
        // Segment 1 repeats segment 0's last spike, as a restarted recorder's
        // history does.
        let segments = [
            vec![spike("PD", 10), spike("LP", 500), spike("PY", 900)],
            vec![spike("PY", 900), spike("LP", 1200), spike("PD", 3000)],
        ];
        for (n, spikes) in segments.iter().enumerate() {
            let mut w =
                RecordingWriter::create(&segment_path(&base, n), WriterOptions::default()).unwrap();
            w.write(&Record::Samples(block(n as u64 * 1000, 100)), 0, 0)
                .unwrap();
            for s in spikes {
                w.write(&Record::TruthSpike(s.clone()), 0, 0).unwrap();
            }
            w.finish().unwrap();
        }
        std::fs::write(segment_path(&base, 2), b"").unwrap();
        assert_eq!(
            read_run_truth_spikes(&base, 1300).unwrap(),
            [
                spike("PD", 10),
                spike("LP", 500),
                spike("PY", 900),
                spike("LP", 1200)
            ]
        );
        assert_eq!(read_run_truth_spikes(&base, u64::MAX).unwrap().len(), 5);
        assert!(read_run_truth_spikes(&base, 0).unwrap().is_empty());
    }

    #[test]
    fn an_empty_segment_is_skipped_with_a_note() {
        use crate::{Record, RecordingWriter, WriterOptions};
        let dir = tempfile::tempdir().unwrap();
        let base = dir.path().join("run.mcap");
        let mut w = RecordingWriter::create(&base, WriterOptions::default()).unwrap();
        w.write(&Record::Samples(block(0, 100)), 0, 0).unwrap();
        w.finish().unwrap();
        std::fs::write(segment_path(&base, 1), b"").unwrap();
        std::fs::write(segment_path(&base, 2), b"\x89MC").unwrap();
        let run = read_run(&base).unwrap();
        assert_eq!(run.samples.iter().map(|b| b.count).sum::<u32>(), 100);
        let damage = run.damage.unwrap();
        assert!(
            damage.contains("run.1.mcap: empty or headless segment skipped"),
            "{damage}"
        );
        assert!(damage.contains("run.2.mcap"), "{damage}");
        let mut stream = RunSampleStream::open(&base).unwrap();
        assert_eq!(stream.by_ref().map(|b| b.unwrap().count).sum::<u32>(), 100);
        assert!(stream.damage().is_some_and(|d| d.contains("run.1.mcap")));
        // Alone, an empty run is still an error: there is nothing to read.
        let lone = dir.path().join("lone.mcap");
        std::fs::write(&lone, b"").unwrap();
        assert!(read_run(&lone).is_err());
    }

    #[test]
    fn a_real_gap_stays_a_gap() {
        let merged = merge_sample_blocks(vec![block(0, 100), block(150, 10)]);
        assert_eq!(merged.len(), 2);
        assert_eq!(merged[1].first_sample, 150);
    }

    #[test]
    fn label_runs_cover_each_sample_once() {
        let run = |n: &str, a, b| LabelRunRecord {
            neuron: n.into(),
            first_sample: a,
            last_sample: b,
        };
        let merged = merge_label_runs(vec![
            run("LP", 0, 99),
            run("PD", 100, 180),
            run("PD", 150, 180), // the restarted recorder's copy
            run("PD", 150, 260),
            run("PY", 261, 300),
        ]);
        assert_eq!(
            merged,
            vec![
                run("LP", 0, 99),
                run("PD", 100, 180),
                run("PD", 181, 260),
                run("PY", 261, 300)
            ]
        );
    }

    #[test]
    fn repeated_records_are_dropped_and_distinct_ones_kept() {
        let a = Recording {
            events: vec![event(0, 100), event(1, 900)],
            ..Recording::default()
        };
        let b = Recording {
            // History: the recorder got event 1 again, then a new one.
            events: vec![event(1, 900), event(2, 1700)],
            damage: Some("x".into()),
            ..Recording::default()
        };
        let m = merge_segments(vec![a, b]);
        let seqs: Vec<u64> = m.events.iter().map(|e| e.seq).collect();
        assert_eq!(seqs, vec![0, 1, 2]);
        assert_eq!(m.damage.as_deref(), Some("x"));
    }
}
