//! `hybrot simulate`: the configured simulated preparation (card `synthetic` or
//! `pyloric-model`) sampled offline, as fast as it goes, into a recording.
//!
//! The samples come from the same preparation the card in `hybrot-acquire` samples
//! ([`open_preparation`]), tick by tick, with its ground truth; times are the sample
//! clock's (sample i at i × the sample period from 0). The current injected at each
//! tick comes from an [`Injection`] schedule instead of the injection stage, and every
//! change of it is recorded on `/inject/output` (as the injection stage records its
//! writes), so a reader sees what was injected: reason `command` when a current is
//! switched on, `pulse-end` when a pulse ends, `shutdown` when the run ends with a
//! current on. Nothing real is driven, so `[inject]`'s safety limits do not apply;
//! the volts recorded are the current through `inject.amplifier_na_per_volt`.
//!
//! The per-sample path allocates nothing: block buffers are sized up front and
//! records are built once per 64-sample block.

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use hybrot_algo::WriteReason;
use hybrot_config::Settings;
use hybrot_preparation::synthetic::TruthRecord;
use hybrot_recording::{
    OutputRecord, Record, RecordingError, RecordingWriter, RunInfoRecord, SamplesRecord,
    TraceRecord, TruthBurstRecord, TruthSpikeRecord, WriterOptions,
};

use crate::simulated::open_preparation;
use crate::CardError;
use hybrot_algo::codes::CodeConversion;

/// Samples between two progress reports.
const PROGRESS_EVERY: u64 = 10_000;

/// What can stop a simulation.
#[derive(Debug, thiserror::Error)]
pub enum SimulateError {
    /// The card is not a simulated preparation, or its parameters are refused.
    #[error(transparent)]
    Card(#[from] CardError),
    #[error(transparent)]
    Recording(#[from] RecordingError),
    /// The output exists and overwriting was not asked for.
    #[error("{} exists: refusing to overwrite a recording (pass --force)", .0.display())]
    Exists(PathBuf),
    /// A duration or injection schedule that cannot be run.
    #[error("{0}")]
    Invalid(String),
}

impl SimulateError {
    /// Whether the error is in what the user asked for (a card that cannot be
    /// simulated, a bad duration or schedule) rather than a failure while running.
    pub fn is_bad_input(&self) -> bool {
        matches!(
            self,
            SimulateError::Card(CardError::NotAPreparation(_) | CardError::Parameters(_))
                | SimulateError::Invalid(_)
        )
    }
}

/// A pulse train: `amplitude_na` for `duration_ms`, every `every_ms`, the first
/// at `start_s`. Written `AMP_NA,DURATION_MS,EVERY_MS[,START_S]` (e.g.
/// `-0.01,100,1000` or `-0.01,100,1000,2.5`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PulseTrain {
    pub amplitude_na: f32,
    pub duration_ms: f64,
    pub every_ms: f64,
    pub start_s: f64,
}

/// A `--inject-pulses` text that is not a pulse train.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("pulse train `{text}`: {reason} (expected AMP_NA,DURATION_MS,EVERY_MS[,START_S], e.g. -0.01,100,1000)")]
pub struct PulseSpecError {
    pub text: String,
    pub reason: String,
}

impl FromStr for PulseTrain {
    type Err = PulseSpecError;

    fn from_str(text: &str) -> Result<Self, Self::Err> {
        let fail = |reason: String| PulseSpecError {
            text: text.to_owned(),
            reason,
        };
        let fields: Vec<&str> = text.split(',').map(str::trim).collect();
        if !(3..=4).contains(&fields.len()) {
            return Err(fail(format!("{} fields", fields.len())));
        }
        const NAMES: [&str; 4] = ["AMP_NA", "DURATION_MS", "EVERY_MS", "START_S"];
        let mut values = [0.0f64; 4];
        for (i, f) in fields.iter().enumerate() {
            values[i] = f
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| fail(format!("{} = `{f}` is not a finite number", NAMES[i])))?;
        }
        let [amplitude_na, duration_ms, every_ms, start_s] = values;
        if amplitude_na.abs() > f64::from(f32::MAX) {
            return Err(fail(format!("AMP_NA = {amplitude_na} does not fit")));
        }
        if duration_ms <= 0.0 {
            return Err(fail(format!("DURATION_MS = {duration_ms}: expected > 0")));
        }
        if every_ms <= duration_ms {
            return Err(fail(format!(
                "EVERY_MS = {every_ms}: expected more than DURATION_MS = {duration_ms}"
            )));
        }
        if start_s < 0.0 {
            return Err(fail(format!("START_S = {start_s}: expected >= 0")));
        }
        Ok(PulseTrain {
            amplitude_na: amplitude_na as f32,
            duration_ms,
            every_ms,
            start_s,
        })
    }
}

impl fmt::Display for PulseTrain {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{},{},{},{}",
            self.amplitude_na, self.duration_ms, self.every_ms, self.start_s
        )
    }
}

/// A `--inject-dc` current: a finite number of nA.
pub fn parse_current_na(text: &str) -> Result<f32, String> {
    text.trim()
        .parse::<f32>()
        .ok()
        .filter(|v| v.is_finite())
        .ok_or_else(|| format!("expected a finite current in nA, found {text:?}"))
}

/// The current injected into the preparation over the run.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Injection {
    /// No current.
    #[default]
    None,
    /// A constant current (nA) from the first sample on.
    Dc(f32),
    Pulses(PulseTrain),
}

impl fmt::Display for Injection {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Injection::None => f.write_str("none"),
            Injection::Dc(na) => write!(f, "dc {na} nA"),
            Injection::Pulses(p) => write!(f, "pulses {p}"),
        }
    }
}

/// An [`Injection`] in samples: the current at any sample index, in integer
/// arithmetic (no drift over hours).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Schedule {
    amplitude_na: f32,
    /// First sample of the first pulse (0 for a constant current).
    start: u64,
    /// Samples a pulse lasts; `u64::MAX` for a constant current.
    on: u64,
    /// Samples from one pulse onset to the next.
    every: u64,
}

impl Schedule {
    pub fn new(injection: Injection, sample_rate_hz: f64) -> Result<Self, SimulateError> {
        let samples = |ms: f64| (ms * sample_rate_hz / 1000.0).round() as u64;
        Ok(match injection {
            Injection::None => Schedule {
                amplitude_na: 0.0,
                start: 0,
                on: u64::MAX,
                every: u64::MAX,
            },
            Injection::Dc(na) => {
                if !na.is_finite() {
                    return Err(SimulateError::Invalid(format!(
                        "DC current {na} nA: expected a finite number"
                    )));
                }
                Schedule {
                    amplitude_na: na,
                    start: 0,
                    on: u64::MAX,
                    every: u64::MAX,
                }
            }
            Injection::Pulses(p) => {
                let on = samples(p.duration_ms);
                let every = samples(p.every_ms);
                if on == 0 || every <= on {
                    return Err(SimulateError::Invalid(format!(
                        "pulse train {p}: at {sample_rate_hz} Hz a pulse lasts {on} samples \
                         and repeats every {every}; expected at least one sample on and one off"
                    )));
                }
                Schedule {
                    amplitude_na: p.amplitude_na,
                    start: samples(p.start_s * 1000.0),
                    on,
                    every,
                }
            }
        })
    }

    /// The current (nA) injected at sample `i`.
    pub fn at(&self, i: u64) -> f32 {
        if i < self.start {
            return 0.0;
        }
        let into = if self.every == u64::MAX {
            i - self.start
        } else {
            (i - self.start) % self.every
        };
        if into < self.on {
            self.amplitude_na
        } else {
            0.0
        }
    }
}

/// What to simulate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimulateOptions {
    /// Seconds of preparation time (after the model's warm-up).
    pub duration_s: f64,
    pub injection: Injection,
    /// Replace an existing output file (refused otherwise).
    pub overwrite: bool,
}

/// What a simulation wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SimulateSummary {
    /// Samples per channel.
    pub samples: u64,
    pub truth_spikes: u64,
    pub truth_bursts: u64,
    /// `/inject/output` records (changes of the injected current).
    pub output_writes: u64,
    /// The card as `/run/info.card` names it.
    pub card: String,
}

/// Runs the settings' simulated preparation for `options.duration_s` seconds into
/// the recording `out` (`/run/info`, `/acq/samples` in the configured encoding,
/// `/truth/spikes`, `/truth/bursts`, `/inject/output`, and a `hybrot_simulate`
/// metadata record with the duration, seed and injection). `progress(done, total)`
/// is called every 10 000 samples and at the end. Everything the user gave is
/// checked before `out` is created.
pub fn simulate(
    settings: &Settings,
    out: &Path,
    options: &SimulateOptions,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<SimulateSummary, SimulateError> {
    // 1. Everything the user gave, checked before `out` is created.
    let rate = settings.pipeline.sample_rate_hz;
    let total = sample_count(options.duration_s, rate)?;
    let schedule = Schedule::new(options.injection, rate)?;
    let card = settings.acquire.card.kind();
    let opened = open_preparation(&settings.acquire.card, settings.acquire.virtual_converter)?;
    let mut preparation = opened.preparation;

    // 2. The file and what it opens with.
    let conversions: BTreeMap<String, CodeConversion> = settings
        .pipeline
        .channels
        .iter()
        .map(|name| (name.clone(), opened.conversion))
        .collect();
    let mut writer = create_writer(settings, out, options.overwrite)?;
    // The `/run/info` written first sets the writer's conversions.
    write_header(&mut writer, settings, options, total, conversions)?;

    // 3. Sample by sample, written a block at a time.
    let channels = &settings.pipeline.channels;
    let mut blocks = BlockWriter {
        writer,
        period_ns: settings.pipeline.sample_period_ns(),
        channel: opened.injection_channel as u32,
        na_per_volt: settings.inject.amplifier_na_per_volt,
        summary: SimulateSummary {
            samples: total,
            truth_spikes: 0,
            truth_bursts: 0,
            output_writes: 0,
            card: card.to_string(),
        },
    };
    let chunk_samples =
        (settings.record.chunk_duration_ms * 1_000_000 / blocks.period_ns.max(1)).max(1);
    let per_record = hybrot_recording::samples_per_record(rate);
    let mut columns: Vec<Vec<f32>> = vec![Vec::with_capacity(per_record); channels.len()];
    let mut truth: Vec<TruthRecord> = Vec::with_capacity(1024);
    // (sample, current, reason): changes of the current within the block.
    let mut writes: Vec<(u64, f32, WriteReason)> = Vec::with_capacity(16);
    let mut current = 0.0f32;
    // One value per channel, filled by the preparation each sample.
    let mut frame = vec![0.0f32; channels.len()];
    let mut first = 0u64;
    let mut flushed = 0u64;
    for i in 0..total {
        let wanted = schedule.at(i);
        if wanted != current {
            let reason = if wanted == 0.0 {
                WriteReason::PulseEnd
            } else {
                WriteReason::Command
            };
            writes.push((i, wanted, reason));
            current = wanted;
        }
        preparation.next_sample(current, &mut frame, &mut |t| truth.push(t));
        for (column, &v) in columns.iter_mut().zip(&frame) {
            column.push(v);
        }
        let last = i + 1 == total;
        if columns.first().map_or(0, Vec::len) < per_record && !last {
            continue;
        }
        if last && current != 0.0 {
            writes.push((total, 0.0, WriteReason::Shutdown));
        }
        let t_last = i * blocks.period_ns;
        blocks.outputs(writes.drain(..))?;
        blocks.samples(channels, &mut columns, first, t_last)?;
        blocks.truth(truth.drain(..), t_last)?;
        first = i + 1;
        if first - flushed >= chunk_samples {
            blocks.writer.flush_chunk()?;
            flushed = first;
        }
        if first % PROGRESS_EVERY < per_record as u64 || last {
            progress(first, total);
        }
    }
    blocks.writer.finish()?;
    Ok(blocks.summary)
}

/// Samples in `duration_s` at `rate`: at least one, and few enough to count.
fn sample_count(duration_s: f64, rate: f64) -> Result<u64, SimulateError> {
    let total = (duration_s * rate).round();
    if !(duration_s.is_finite() && (1.0..9.0e15).contains(&total)) {
        return Err(SimulateError::Invalid(format!(
            "duration {duration_s} s: expected at least one sample (1 / {rate} s) and a finite number"
        )));
    }
    Ok(total as u64)
}

/// The recording, refusing to replace an existing file unless asked to.
fn create_writer(
    settings: &Settings,
    out: &Path,
    overwrite: bool,
) -> Result<RecordingWriter, SimulateError> {
    let writer_options = WriterOptions {
        compression: settings.record.compression,
        sample_encoding: settings.record.sample_encoding,
        ..WriterOptions::default()
    };
    if overwrite {
        return Ok(RecordingWriter::create(out, writer_options)?);
    }
    RecordingWriter::create_new(out, writer_options).map_err(|e| match e {
        RecordingError::Io { source, .. } if source.kind() == std::io::ErrorKind::AlreadyExists => {
            SimulateError::Exists(out.to_path_buf())
        }
        other => SimulateError::Recording(other),
    })
}

/// The `hybrot_simulate` metadata (what was simulated) and `/run/info` (the
/// pipeline it stands in for), before any sample.
fn write_header(
    writer: &mut RecordingWriter,
    settings: &Settings,
    options: &SimulateOptions,
    total: u64,
    conversions: BTreeMap<String, CodeConversion>,
) -> Result<(), SimulateError> {
    let card = settings.acquire.card.kind();
    writer.write_metadata(
        "hybrot_simulate",
        BTreeMap::from([
            ("duration_s".to_string(), options.duration_s.to_string()),
            ("samples".to_string(), total.to_string()),
            (
                "seed".to_string(),
                settings
                    .acquire
                    .card
                    .seed()
                    .map_or_else(String::new, |s| s.to_string()),
            ),
            ("injection".to_string(), options.injection.to_string()),
            ("card".to_string(), card.to_string()),
        ]),
    )?;
    writer.write(
        &Record::RunInfo(RunInfoRecord {
            hybrot_version: env!("CARGO_PKG_VERSION").to_string(),
            config_file: settings.file.clone(),
            config_toml: settings.text.clone(),
            sample_rate_hz: settings.pipeline.sample_rate_hz,
            channels: settings.pipeline.channels.clone(),
            card: card.to_string(),
            card_timing: "software".into(),
            classifier: settings.classify.method.name().to_string(),
            conversions,
            ..RunInfoRecord::default()
        }),
        0,
        0,
    )?;
    Ok(())
}

/// Writes one block's records, on the sample clock, and counts them.
struct BlockWriter {
    writer: RecordingWriter,
    period_ns: u64,
    /// The output channel the current is recorded on.
    channel: u32,
    na_per_volt: f32,
    summary: SimulateSummary,
}

impl BlockWriter {
    /// The block's changes of the current, as the injection stage records its
    /// writes.
    fn outputs(
        &mut self,
        writes: impl Iterator<Item = (u64, f32, WriteReason)>,
    ) -> Result<(), SimulateError> {
        for (sample, na, reason) in writes {
            let t = sample * self.period_ns;
            let record = OutputRecord {
                seq: self.summary.output_writes,
                current_na: na,
                volts: na / self.na_per_volt,
                channel: self.channel,
                t_write_ns: t,
                cause_onset_sample: None,
                t_acq_onset_ns: None,
                clamped: false,
                reason: reason.name().to_string(),
                trace: TraceRecord {
                    origin_sample: sample,
                    t_acq_ns: t,
                    stamps: Vec::new(),
                },
            };
            self.writer.write(&Record::Output(record), t, t)?;
            self.summary.output_writes += 1;
        }
        Ok(())
    }

    /// The block's samples from `first` on, its last one at `t_last`; the
    /// columns are handed to the record and left empty for the next block.
    fn samples(
        &mut self,
        channels: &[String],
        columns: &mut [Vec<f32>],
        first: u64,
        t_last: u64,
    ) -> Result<(), SimulateError> {
        let count = columns.first().map_or(0, Vec::len) as u32;
        let record = SamplesRecord {
            first_sample: first,
            count,
            t_first_ns: first * self.period_ns,
            t_acq_ns: t_last,
            channels: channels
                .iter()
                .cloned()
                .zip(columns.iter_mut().map(|c| {
                    let mut block = Vec::with_capacity(c.capacity());
                    std::mem::swap(c, &mut block);
                    block
                }))
                .collect(),
        };
        self.writer
            .write(&Record::Samples(record), t_last, t_last)?;
        Ok(())
    }

    /// The ground truth completed within the block.
    fn truth(
        &mut self,
        truth: impl Iterator<Item = TruthRecord>,
        t_last: u64,
    ) -> Result<(), SimulateError> {
        for t in truth {
            let record = match t {
                TruthRecord::Spike { neuron, sample } => {
                    self.summary.truth_spikes += 1;
                    Record::TruthSpike(TruthSpikeRecord {
                        neuron: neuron.name().into(),
                        sample,
                    })
                }
                TruthRecord::Burst {
                    neuron,
                    onset_sample,
                    offset_sample,
                } => {
                    self.summary.truth_bursts += 1;
                    Record::TruthBurst(TruthBurstRecord {
                        neuron: neuron.name().into(),
                        onset_sample,
                        offset_sample,
                    })
                }
            };
            self.writer.write(&record, t_last, t_last)?;
        }
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::expect_used, clippy::unwrap_used)]
mod tests {
    use super::*;
    use hybrot_recording::read_recording_strict;

    /// The recorded changes of the current: (first sample, nA, reason).
    fn writes(rec: &hybrot_recording::Recording) -> Vec<(u64, f32, &str)> {
        rec.outputs
            .iter()
            .map(|o| (o.trace.origin_sample, o.current_na, o.reason.as_str()))
            .collect()
    }

    fn pulses(text: &str) -> PulseTrain {
        text.parse().expect("a pulse train")
    }

    #[test]
    fn pulse_trains_parse_with_and_without_a_start() {
        assert_eq!(
            pulses("-0.01,100,1000"),
            PulseTrain {
                amplitude_na: -0.01,
                duration_ms: 100.0,
                every_ms: 1000.0,
                start_s: 0.0
            }
        );
        assert_eq!(pulses(" 0.1, 50 ,500, 2.5").start_s, 2.5);
        // Display writes what parses back.
        let p = pulses("-0.01,100,1000,2");
        assert_eq!(pulses(&p.to_string()), p);
    }

    #[test]
    fn bad_pulse_trains_say_what_is_wrong() {
        for (text, needle) in [
            ("", "1 fields"),
            ("1,2", "2 fields"),
            ("1,2,3,4,5", "5 fields"),
            ("x,100,1000", "AMP_NA = `x`"),
            ("nan,100,1000", "AMP_NA = `nan`"),
            ("1,inf,1000", "DURATION_MS = `inf`"),
            ("1,0,1000", "DURATION_MS = 0: expected > 0"),
            ("1,-5,1000", "expected > 0"),
            (
                "1,100,100",
                "EVERY_MS = 100: expected more than DURATION_MS",
            ),
            ("1,100,50", "expected more than DURATION_MS"),
            ("1,100,1000,-1", "START_S = -1: expected >= 0"),
            ("1e300,100,1000", "does not fit"),
        ] {
            let e = text.parse::<PulseTrain>().unwrap_err().to_string();
            assert!(e.contains(needle), "{text:?}: `{needle}` not in {e}");
            assert!(e.contains("AMP_NA,DURATION_MS,EVERY_MS[,START_S]"), "{e}");
        }
        assert_eq!(parse_current_na(" -0.02 "), Ok(-0.02));
        assert!(parse_current_na("inf").is_err());
        assert!(parse_current_na("1nA").is_err());
    }

    #[test]
    fn a_schedule_switches_at_exact_samples() {
        // 10 kHz: 2 ms on every 5 ms, from 1 ms.
        let s = Schedule::new(Injection::Pulses(pulses("0.5,2,5,0.001")), 10_000.0).unwrap();
        let on: Vec<u64> = (0..120).filter(|&i| s.at(i) != 0.0).collect();
        let expected: Vec<u64> = (0..120)
            .filter(|&i| i >= 10 && (i - 10) % 50 < 20)
            .collect();
        assert_eq!(on, expected);
        assert_eq!(s.at(10), 0.5);
        assert_eq!(s.at(29), 0.5);
        assert_eq!(s.at(30), 0.0);
        // An hour in, still on the grid.
        let hour = 36_000_000;
        assert_eq!(s.at(hour + 10), 0.5);
        assert_eq!(s.at(hour + 30), 0.0);
        let dc = Schedule::new(Injection::Dc(-0.02), 10_000.0).unwrap();
        assert!([0, 1, u64::MAX / 2].iter().all(|&i| dc.at(i) == -0.02));
        let none = Schedule::new(Injection::None, 10_000.0).unwrap();
        assert_eq!(none.at(0), 0.0);
        // Shorter than a sample, or no sample off.
        assert!(Schedule::new(Injection::Pulses(pulses("1,0.01,1")), 10_000.0).is_err());
        assert!(Schedule::new(Injection::Pulses(pulses("1,1,1.04")), 10_000.0).is_err());
        assert!(Schedule::new(Injection::Dc(f32::NAN), 10_000.0).is_err());
    }

    fn synthetic() -> Settings {
        hybrot_config::parse(
            "[acquire.synthetic]\nmean_period_s = 0.5\n",
            "synthetic.toml",
        )
        .unwrap()
    }

    #[test]
    fn a_recording_holds_the_samples_truth_and_every_change_of_the_current() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("sim.mcap");
        let options = SimulateOptions {
            duration_s: 2.0,
            injection: Injection::Pulses(pulses("-1,100,400,0.5")),
            overwrite: false,
        };
        let mut reports = Vec::new();
        let summary = simulate(&synthetic(), &out, &options, &mut |d, t| {
            reports.push((d, t))
        })
        .expect("simulate");
        assert_eq!(summary.samples, 20_000);
        assert_eq!(reports.last(), Some(&(20_000, 20_000)));
        assert!(reports.len() >= 2, "{reports:?}");
        let rec = read_recording_strict(&out).expect("read back");
        let info = rec.run_info.as_ref().expect("run info");
        assert_eq!(info.card, "synthetic");
        assert_eq!(info.channels, ["extracellular", "intracellular"]);
        let (index, columns) = rec.channel_arrays(&info.channels).unwrap();
        assert_eq!(index, (0..20_000).collect::<Vec<u64>>());
        assert_eq!(columns.len(), 2);
        // Records of 50 ms, as the live recorder writes them.
        assert!(rec.samples.iter().all(|b| b.count as usize <= 500));
        assert!(rec.samples.iter().filter(|b| b.count == 500).count() >= 39);
        // Every sample went as a code of the ±10 V 16-bit virtual converter.
        assert_eq!(
            info.conversions["extracellular"],
            hybrot_algo::codes::CodeConversion::linear_bits(16, -10.0, 10.0).unwrap()
        );
        // Pulses at 0.5, 0.9, 1.3, 1.7 s, 100 ms each.
        let writes = writes(&rec);
        let mut expected = Vec::new();
        for start in [5_000, 9_000, 13_000, 17_000] {
            expected.push((start, -1.0, "command"));
            expected.push((start + 1_000, 0.0, "pulse-end"));
        }
        assert_eq!(writes, expected);
        assert_eq!(rec.outputs[0].volts, -0.1, "through 10 nA/V");
        assert_eq!(rec.outputs[0].t_write_ns, 5_000 * 100_000);
        assert_eq!(summary.output_writes, 8);
        assert_eq!(rec.truth_spikes.len() as u64, summary.truth_spikes);
        assert_eq!(rec.truth_bursts.len() as u64, summary.truth_bursts);
        for neuron in ["LP", "PY", "PD"] {
            assert!(
                rec.truth_bursts
                    .iter()
                    .filter(|b| b.neuron == neuron)
                    .count()
                    >= 3,
                "{neuron}"
            );
        }
    }

    #[test]
    fn the_same_settings_give_the_same_file_contents_and_a_current_left_on_is_ended() {
        let dir = tempfile::tempdir().unwrap();
        let options = SimulateOptions {
            duration_s: 0.5,
            injection: Injection::Dc(-0.5),
            overwrite: false,
        };
        let a = dir.path().join("a.mcap");
        let b = dir.path().join("b.mcap");
        simulate(&synthetic(), &a, &options, &mut |_, _| {}).unwrap();
        simulate(&synthetic(), &b, &options, &mut |_, _| {}).unwrap();
        let (ra, rb) = (
            read_recording_strict(&a).unwrap(),
            read_recording_strict(&b).unwrap(),
        );
        assert_eq!(ra.samples, rb.samples);
        assert_eq!(ra.truth_spikes, rb.truth_spikes);
        let writes = writes(&ra);
        assert_eq!(writes, [(0, -0.5, "command"), (5_000, 0.0, "shutdown")]);
    }

    #[test]
    fn an_existing_file_is_kept_unless_overwriting_is_asked_for() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("keep.mcap");
        std::fs::write(&out, b"precious").unwrap();
        let mut options = SimulateOptions {
            duration_s: 0.1,
            injection: Injection::None,
            overwrite: false,
        };
        let e = simulate(&synthetic(), &out, &options, &mut |_, _| {}).unwrap_err();
        assert!(matches!(e, SimulateError::Exists(_)), "{e}");
        assert!(!e.is_bad_input());
        assert_eq!(std::fs::read(&out).unwrap(), b"precious");
        options.overwrite = true;
        simulate(&synthetic(), &out, &options, &mut |_, _| {}).unwrap();
        assert_eq!(read_recording_strict(&out).unwrap().outputs.len(), 0);
    }

    #[test]
    fn what_cannot_be_simulated_is_refused_before_the_file_is_created() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("never.mcap");
        let square = hybrot_config::parse("[acquire]\ncard = \"square\"\n", "square.toml").unwrap();
        let options = SimulateOptions {
            duration_s: 1.0,
            injection: Injection::None,
            overwrite: false,
        };
        let e = simulate(&square, &out, &options, &mut |_, _| {}).unwrap_err();
        assert!(e.is_bad_input(), "{e}");
        assert!(
            e.to_string()
                .contains("\"square\" is not a simulated preparation"),
            "{e}"
        );
        for duration_s in [0.0, -1.0, f64::NAN, f64::INFINITY, 1e-6] {
            let e = simulate(
                &synthetic(),
                &out,
                &SimulateOptions {
                    duration_s,
                    ..options
                },
                &mut |_, _| {},
            )
            .unwrap_err();
            assert!(e.is_bad_input(), "{duration_s}: {e}");
        }
        let e = simulate(
            &synthetic(),
            &out,
            &SimulateOptions {
                injection: Injection::Pulses(pulses("1,0.01,1")),
                ..options
            },
            &mut |_, _| {},
        )
        .unwrap_err();
        assert!(e.is_bad_input(), "{e}");
        assert!(!out.exists());
    }

    #[test]
    fn the_model_card_is_simulated_with_its_truth() {
        let settings = hybrot_config::parse(
            "[acquire]\ncard = \"pyloric-model\"\n[acquire.model]\nwarm_up_s = 1.0\n",
            "model.toml",
        )
        .unwrap();
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("model.mcap");
        let options = SimulateOptions {
            duration_s: 4.0,
            injection: Injection::None,
            overwrite: false,
        };
        let summary = simulate(&settings, &out, &options, &mut |_, _| {}).unwrap();
        assert_eq!(summary.card, "pyloric-model");
        let rec = read_recording_strict(&out).unwrap();
        assert_eq!(rec.run_info.unwrap().card, "pyloric-model");
        for neuron in ["LP", "PY", "PD"] {
            assert!(
                rec.truth_bursts.iter().any(|b| b.neuron == neuron),
                "no {neuron} burst in 4 s"
            );
        }
    }
}
