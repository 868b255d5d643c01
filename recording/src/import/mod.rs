//! Import of recordings made elsewhere: Axon ABF 1.x / 2.x ([`abf`]), CSV / TSV and the
//! lab's whitespace-separated `.dat` files ([`text`]).
//!
//! Everything here is pure: bytes or text in, an [`Imported`] recording and its
//! records out; nothing is printed and no file is touched. A damaged or unexpected
//! file gives an [`ImportError`] that names the file and the position (line and
//! column for text, byte offset for ABF); no field read from a file sizes an
//! allocation before it has been checked against the file's length.
//!
//! `hybrot import` (the CLI) writes the result with [`crate::RecordingWriter`]:
//! `/run/info`, `/acq/samples` blocks, optionally `/truth/bursts`
//! ([`parse_truth_csv`]), and an MCAP Metadata record `import`
//! ([`Imported::import_metadata`]). The format is described in `docs/recording.md`.

pub mod abf;
pub mod text;

use std::collections::BTreeMap;

use hybrot_algo::Label;

use crate::records::{RunInfoRecord, SamplesRecord, TruthBurstRecord};

/// Samples per `/acq/samples` block written by [`Imported::sample_blocks`] by default.
pub const DEFAULT_BLOCK: usize = 1000;

/// The highest sample rate accepted (Hz): beyond it a rate is a typo or damage.
pub const MAX_RATE_HZ: f64 = 10e6;

/// What went wrong while importing. Every variant names the file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ImportError {
    /// A text file's value or row is not what it should be (1-based line and column).
    #[error("{file}: line {line}, column {column}: {reason}")]
    Text {
        file: String,
        line: usize,
        column: usize,
        reason: String,
    },
    /// An ABF file is damaged or inconsistent at this byte offset.
    #[error("{file}: byte {offset}: {reason}")]
    Abf {
        file: String,
        offset: u64,
        reason: String,
    },
    /// A header field of an ABF file lies past the bytes read as its header
    /// (before the data section): the file must be read whole.
    #[error("{file}: byte {offset}: a header field lies after the data section")]
    AbfHeaderAfterData { file: String, offset: u64 },
    /// A valid ABF file of a kind this reader does not handle.
    #[error("{file}: unsupported ABF file: {reason}")]
    AbfUnsupported { file: String, reason: String },
    /// The file as a whole cannot be imported (empty, no data, no rate...).
    #[error("{file}: {reason}")]
    Invalid { file: String, reason: String },
    /// An import option (`--channels`, `--rate`) does not fit the file.
    #[error("{file}: {option}: {reason}")]
    Option {
        file: String,
        option: String,
        reason: String,
    },
}

/// The file formats [`import`] reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SourceFormat {
    /// Axon Binary Format 1.x or 2.x (pCLAMP, AxoScope).
    Abf,
    /// Comma, tab, semicolon or whitespace separated text, header or not.
    Csv,
    /// The lab's `.dat`: whitespace-separated numbers, no header.
    Dat,
}

impl SourceFormat {
    pub fn name(self) -> &'static str {
        match self {
            SourceFormat::Abf => "abf",
            SourceFormat::Csv => "csv",
            SourceFormat::Dat => "dat",
        }
    }

    /// The format of a file from its name and first bytes: `ABF ` / `ABF2` magic is
    /// ABF, a `.dat` name is dat, anything else csv.
    pub fn guess(file_name: &str, head: &[u8]) -> Self {
        if head.starts_with(b"ABF ") || head.starts_with(b"ABF2") {
            return SourceFormat::Abf;
        }
        let lower = file_name.to_ascii_lowercase();
        if lower.ends_with(".abf") {
            SourceFormat::Abf
        } else if lower.ends_with(".dat") {
            SourceFormat::Dat
        } else {
            SourceFormat::Csv
        }
    }
}

/// One imported channel.
#[derive(Debug, Clone, PartialEq)]
pub struct Channel {
    /// Name in the recording (`/acq/samples` key): unique, not empty.
    pub name: String,
    /// Unit of the values as the source gives it (`mV`, `pA`, `V`; "" when unknown).
    pub unit: String,
    /// Column (text) or ADC channel (ABF) in the source, 0-based.
    pub source_index: usize,
    /// How the source's integer codes became these values (an ABF file's int16
    /// samples with the channel's gain and offset); `None` for float data.
    pub conversion: Option<hybrot_algo::codes::CodeConversion>,
}

/// One sweep (episode): a stretch of contiguous samples. Gap-free and text files
/// have one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sweep {
    /// Sample index of the sweep's first sample in the recording.
    pub first_sample: u64,
    /// Samples per channel.
    pub len: usize,
}

/// A recording read from a foreign file.
#[derive(Debug, Clone, PartialEq)]
pub struct Imported {
    pub format: SourceFormat,
    pub sample_rate_hz: f64,
    pub channels: Vec<Channel>,
    /// One array per channel, the sweeps one after the other (`sweeps[k].len` each).
    pub data: Vec<Vec<f32>>,
    pub sweeps: Vec<Sweep>,
    /// Header fields of the source (ABF version, protocol, gains, creation date...).
    pub metadata: BTreeMap<String, String>,
}

/// How to read a file: [`import`]'s options (the CLI's flags).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ImportOptions {
    /// Format; guessed from the name and magic when `None`.
    pub format: Option<SourceFormat>,
    /// `NAME=INDEX` pairs: keep only these source channels (columns), renamed.
    pub channels: Option<Vec<(String, usize)>>,
    /// Sample rate for text files without a time column (Hz); overrides a time column.
    pub rate_hz: Option<f64>,
}

/// Reads `bytes` (the whole file, named `file` in errors) as `options` say.
pub fn import(bytes: &[u8], file: &str, options: &ImportOptions) -> Result<Imported, ImportError> {
    check_rate_option(options, file)?;
    let format = options
        .format
        .unwrap_or_else(|| SourceFormat::guess(file, bytes));
    let imported = match format {
        SourceFormat::Abf => with_abf_rate(abf::parse_abf(bytes, file)?, options),
        SourceFormat::Csv | SourceFormat::Dat => {
            let table = text::parse_text(bytes, file, &text_options(format))?;
            table.into_imported(file, format, options.rate_hz)?
        }
    };
    selected(imported, options, file)
}

/// `--rate` over an ABF header's rate (the header's kept in the metadata).
fn with_abf_rate(mut imported: Imported, options: &ImportOptions) -> Imported {
    if let Some(rate) = options.rate_hz {
        imported.metadata.insert(
            "abf_sample_rate_hz".into(),
            imported.sample_rate_hz.to_string(),
        );
        imported.sample_rate_hz = rate;
    }
    imported
}

/// [`import`] of an ABF file from its header alone: `head` is the file's first
/// bytes, up to its data section at least ([`abf::data_section_start`]),
/// `file_len` its length. The samples are then read with
/// [`Imported::abf_blocks`]. [`ImportError::AbfHeaderAfterData`] when the
/// header does not lie before the data (read the file whole then).
pub fn import_abf_header(
    head: &[u8],
    file_len: u64,
    file: &str,
    options: &ImportOptions,
) -> Result<(Imported, abf::AbfLayout), ImportError> {
    check_rate_option(options, file)?;
    let (imported, layout) = abf::parse_abf_header(head, file_len, file)?;
    let imported = selected(with_abf_rate(imported, options), options, file)?;
    Ok((imported, layout))
}

/// How a text file of `format` (CSV or `.dat`) is read.
fn text_options(format: SourceFormat) -> text::TextOptions {
    let dat = format == SourceFormat::Dat;
    text::TextOptions {
        delimiter: dat.then_some(text::Delimiter::Whitespace),
        header: if dat {
            text::HeaderMode::Never
        } else {
            text::HeaderMode::Auto
        },
    }
}

/// [`import`] of a text file (CSV or `.dat`, by `format`) read through without
/// keeping its rows: `open` opens it from its start (once, or twice when column 0
/// may be time, [`text::scan_text`]). The samples are then read with
/// [`Imported::text_blocks`]; memory does not grow with the file. The same
/// recording and the same errors as [`import`] of the whole file.
pub fn import_text_header<R: std::io::BufRead>(
    open: impl FnMut() -> std::io::Result<R>,
    format: SourceFormat,
    file: &str,
    options: &ImportOptions,
) -> Result<(Imported, text::TextLayout), ImportError> {
    check_rate_option(options, file)?;
    let layout = text::scan_text(open, file, &text_options(format))?;
    let imported = layout.header_only(file, format, options.rate_hz)?;
    Ok((selected(imported, options, file)?, layout))
}

/// `--rate`, when given, is a rate a recording can have.
fn check_rate_option(options: &ImportOptions, file: &str) -> Result<(), ImportError> {
    match options.rate_hz {
        Some(rate) => check_rate(rate).map_err(|reason| ImportError::Option {
            file: file.to_string(),
            option: "--rate".into(),
            reason,
        }),
        None => Ok(()),
    }
}

/// The channels `--channels` keeps, when given.
fn selected(
    imported: Imported,
    options: &ImportOptions,
    file: &str,
) -> Result<Imported, ImportError> {
    match &options.channels {
        Some(map) => imported.select_channels(map, file),
        None => Ok(imported),
    }
}

fn check_rate(rate: f64) -> Result<(), String> {
    if rate.is_finite() && rate > 0.0 && rate <= MAX_RATE_HZ {
        Ok(())
    } else {
        Err(format!(
            "a sample rate must be finite, > 0 and at most {MAX_RATE_HZ} Hz, found {rate}"
        ))
    }
}

fn sample_time_ns(rate_hz: f64, sample: u64) -> u64 {
    let t = (sample as f64 / rate_hz * 1e9).round();
    if t.is_finite() && t >= 0.0 {
        t as u64
    } else {
        0
    }
}

/// An ABF file's `/acq/samples` records read block by block
/// ([`Imported::abf_blocks`]).
pub struct AbfBlocks<R> {
    reader: R,
    layout: abf::AbfLayout,
    /// Each kept channel's position in the file's frames, and its name.
    columns: Vec<(usize, String)>,
    sweeps: Vec<Sweep>,
    rate: f64,
    block: usize,
    sweep: usize,
    /// Samples of the current sweep already given.
    at: usize,
    started: bool,
    buf: Vec<u8>,
    file: String,
}

impl<R: std::io::Read + std::io::Seek> Iterator for AbfBlocks<R> {
    type Item = Result<SamplesRecord, ImportError>;

    fn next(&mut self) -> Option<Self::Item> {
        let read_error = |e: std::io::Error, file: &str| ImportError::Invalid {
            file: file.to_string(),
            reason: format!("reading the data section: {e}"),
        };
        if !self.started {
            self.started = true;
            if let Err(e) = self
                .reader
                .seek(std::io::SeekFrom::Start(self.layout.data_start))
            {
                self.sweep = self.sweeps.len();
                return Some(Err(read_error(e, &self.file)));
            }
        }
        // The sweeps' frames follow each other in the data section.
        let sweep = loop {
            let sweep = *self.sweeps.get(self.sweep)?;
            if self.at < sweep.len {
                break sweep;
            }
            self.sweep += 1;
            self.at = 0;
        };
        let n = self.block.min(sweep.len - self.at);
        let frame_bytes = self.layout.frame_bytes();
        self.buf.resize(n * frame_bytes, 0);
        if let Err(e) = self.reader.read_exact(&mut self.buf) {
            self.sweep = self.sweeps.len();
            return Some(Err(read_error(e, &self.file)));
        }
        let first = sweep.first_sample + self.at as u64;
        self.at += n;
        let channels = self
            .columns
            .iter()
            .map(|(position, name)| {
                let values = self
                    .buf
                    .chunks_exact(frame_bytes)
                    .map(|frame| self.layout.value(frame, *position))
                    .collect();
                (name.clone(), values)
            })
            .collect();
        Some(Ok(SamplesRecord {
            first_sample: first,
            count: u32::try_from(n).unwrap_or(u32::MAX),
            t_first_ns: sample_time_ns(self.rate, first),
            t_acq_ns: sample_time_ns(self.rate, first + n as u64 - 1),
            channels,
        }))
    }
}

/// Parses `NAME=INDEX,NAME=INDEX,...` (the `--channels` option; INDEX 0-based).
pub fn parse_channel_map(text: &str) -> Result<Vec<(String, usize)>, String> {
    let mut map = Vec::new();
    for part in text.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let (name, index) = part
            .split_once('=')
            .ok_or_else(|| format!("expected NAME=INDEX, found {part:?}"))?;
        let name = name.trim();
        if name.is_empty() {
            return Err(format!("empty channel name in {part:?}"));
        }
        let index: usize = index
            .trim()
            .parse()
            .map_err(|_| format!("expected a 0-based column index in {part:?}"))?;
        if map.iter().any(|(n, _): &(String, usize)| n == name) {
            return Err(format!("channel name {name:?} given twice"));
        }
        map.push((name.to_string(), index));
    }
    if map.is_empty() {
        return Err("no channel given (expected NAME=INDEX,...)".into());
    }
    Ok(map)
}

/// A name that is unique among `taken`: `name`, else `name_<index>`, `name_<index>_2`...
fn unique_name(name: &str, index: usize, taken: &[Channel]) -> String {
    let base = if name.is_empty() {
        format!("ch{index}")
    } else {
        name.to_string()
    };
    if !taken.iter().any(|c| c.name == base) {
        return base;
    }
    let mut candidate = format!("{base}_{index}");
    let mut k = 2;
    while taken.iter().any(|c| c.name == candidate) {
        candidate = format!("{base}_{index}_{k}");
        k += 1;
    }
    candidate
}

impl Imported {
    /// Samples per channel, all sweeps together (from the sweeps when the
    /// samples are not in `data`: an ABF header read for streaming).
    pub fn samples_per_channel(&self) -> usize {
        self.data
            .first()
            .map_or_else(|| self.sweeps.iter().map(|s| s.len).sum(), Vec::len)
    }

    /// Keeps only the channels of `map` (name → source index), in its order, renamed.
    pub fn select_channels(
        mut self,
        map: &[(String, usize)],
        file: &str,
    ) -> Result<Self, ImportError> {
        let mut data = Vec::with_capacity(map.len());
        let mut channels = Vec::with_capacity(map.len());
        for (name, index) in map {
            let Some(pos) = self.channels.iter().position(|c| c.source_index == *index) else {
                let known: Vec<String> = self
                    .channels
                    .iter()
                    .map(|c| format!("{}={}", c.name, c.source_index))
                    .collect();
                return Err(ImportError::Option {
                    file: file.to_string(),
                    option: "--channels".into(),
                    reason: format!(
                        "{name}={index}: the file has no channel {index} (it has {})",
                        known.join(", ")
                    ),
                });
            };
            if let Some(values) = self.data.get(pos) {
                data.push(values.clone());
            }
            let mut channel = self.channels[pos].clone();
            self.metadata
                .insert(format!("channel.{name}.source_name"), channel.name.clone());
            channel.name = name.clone();
            channels.push(channel);
        }
        self.data = data;
        self.channels = channels;
        Ok(self)
    }

    /// Acquisition time of a sample (ns from the first sample, at the sample rate).
    pub fn sample_time_ns(&self, sample: u64) -> u64 {
        sample_time_ns(self.sample_rate_hz, sample)
    }

    /// [`Imported::sample_blocks`] of an ABF file whose header gave `self` and
    /// `layout` ([`abf::parse_abf_header`]; `self.data` is empty), read from
    /// `reader` (the file) one block at a time: the same records, in memory
    /// for one block whatever the file's length.
    pub fn abf_blocks<R: std::io::Read + std::io::Seek>(
        &self,
        reader: R,
        layout: abf::AbfLayout,
        block: usize,
        file: &str,
    ) -> AbfBlocks<R> {
        AbfBlocks {
            reader,
            columns: self
                .channels
                .iter()
                .map(|c| (c.source_index, c.name.clone()))
                .collect(),
            layout,
            sweeps: self.sweeps.clone(),
            rate: self.sample_rate_hz,
            block: block.max(1),
            sweep: 0,
            at: 0,
            started: false,
            buf: Vec::new(),
            file: file.to_string(),
        }
    }

    /// [`Imported::sample_blocks`] of a text file whose first pass gave `self`
    /// and `layout` ([`import_text_header`]; `self.data` is empty), read from
    /// `reader` (the file, from its start) one block at a time: the same
    /// records, in memory for one block whatever the file's length.
    pub fn text_blocks<R: std::io::BufRead>(
        &self,
        reader: R,
        layout: &text::TextLayout,
        block: usize,
        file: &str,
    ) -> text::TextBlocks<R> {
        text::TextBlocks::new(
            reader,
            layout,
            self.channels
                .iter()
                .map(|c| (c.source_index, c.name.clone()))
                .collect(),
            self.sample_rate_hz,
            block,
            file,
        )
    }

    /// The `/acq/samples` records: blocks of at most `block` samples (≥ 1), no block
    /// crossing a sweep boundary, `first_sample` from each sweep's start.
    pub fn sample_blocks(&self, block: usize) -> impl Iterator<Item = SamplesRecord> + '_ {
        let block = block.max(1);
        let mut offset = 0usize;
        self.sweeps.iter().flat_map(move |sweep| {
            let start = offset;
            offset += sweep.len;
            (0..sweep.len).step_by(block).map(move |i| {
                let n = block.min(sweep.len - i);
                let first = sweep.first_sample + i as u64;
                let channels = self
                    .channels
                    .iter()
                    .zip(&self.data)
                    .map(|(c, d)| {
                        let values = d.get(start + i..start + i + n).unwrap_or(&[]).to_vec();
                        (c.name.clone(), values)
                    })
                    .collect();
                SamplesRecord {
                    first_sample: first,
                    count: u32::try_from(n).unwrap_or(u32::MAX),
                    t_first_ns: self.sample_time_ns(first),
                    t_acq_ns: self.sample_time_ns(first + n as u64 - 1),
                    channels,
                }
            })
        })
    }

    /// `/run/info` of the imported recording: `card` is `import <format> <file>`,
    /// `card_timing` is `imported`, `config_file` the source file.
    pub fn run_info(&self, source_file: &str) -> RunInfoRecord {
        RunInfoRecord {
            hybrot_version: env!("CARGO_PKG_VERSION").to_string(),
            config_file: source_file.to_string(),
            config_toml: String::new(),
            sample_rate_hz: self.sample_rate_hz,
            channels: self.channels.iter().map(|c| c.name.clone()).collect(),
            card: format!("import {} {source_file}", self.format.name()),
            card_timing: "imported".into(),
            started_ns: 0,
            classifier: String::new(),
            model_file: String::new(),
            conversions: self
                .channels
                .iter()
                .filter_map(|c| c.conversion.map(|conv| (c.name.clone(), conv)))
                .collect(),
            ..RunInfoRecord::default()
        }
    }

    /// The `import` MCAP Metadata record: the source file and format, the channels
    /// with their units and source indices, the sweeps (`[[first_sample, len], ...]`
    /// as JSON) and every header field of the source (`metadata`).
    pub fn import_metadata(&self, source_file: &str) -> BTreeMap<String, String> {
        let mut m = self.metadata.clone();
        m.insert("source_file".into(), source_file.to_string());
        m.insert("source_format".into(), self.format.name().into());
        m.insert(
            "time_base".into(),
            "ns from the source's first sample (sample index / rate)".into(),
        );
        m.insert("sample_rate_hz".into(), self.sample_rate_hz.to_string());
        m.insert(
            "channels".into(),
            self.channels
                .iter()
                .map(|c| c.name.as_str())
                .collect::<Vec<_>>()
                .join(","),
        );
        for c in &self.channels {
            m.insert(format!("channel.{}.unit", c.name), c.unit.clone());
            m.insert(
                format!("channel.{}.source_index", c.name),
                c.source_index.to_string(),
            );
        }
        m.insert("sweep_count".into(), self.sweeps.len().to_string());
        let sweeps: Vec<[u64; 2]> = self
            .sweeps
            .iter()
            .map(|s| [s.first_sample, s.len as u64])
            .collect();
        m.insert(
            "sweeps".into(),
            serde_json::to_string(&sweeps).unwrap_or_default(),
        );
        m.insert(
            "samples_per_channel".into(),
            self.samples_per_channel().to_string(),
        );
        m
    }
}

/// Reads a ground-truth burst table (`--truth`): CSV lines `neuron,on_s,off_s` (a
/// header line is optional; `#` lines and blank lines are skipped), times in seconds
/// from the recording's first sample, neuron `LP`, `PY` or `PD` (any case). Returns
/// `/truth/bursts` records at `rate_hz`, ordered by onset.
pub fn parse_truth_csv(
    bytes: &[u8],
    file: &str,
    rate_hz: f64,
) -> Result<Vec<TruthBurstRecord>, ImportError> {
    let text = text::utf8(bytes, file)?;
    let mut out = Vec::new();
    let mut first_data = true;
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let l = raw.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        let fields: Vec<&str> = if l.contains(',') {
            l.split(',').map(str::trim).collect()
        } else if l.contains(';') {
            l.split(';').map(str::trim).collect()
        } else {
            l.split_whitespace().collect()
        };
        let err = |column: usize, reason: String| ImportError::Text {
            file: file.to_string(),
            line,
            column,
            reason,
        };
        if fields.len() != 3 {
            return Err(err(
                fields.len().min(3) + 1,
                format!(
                    "expected 3 values (neuron,on_s,off_s), found {}",
                    fields.len()
                ),
            ));
        }
        let header_like = fields[1].parse::<f64>().is_err() && fields[2].parse::<f64>().is_err();
        if first_data && header_like {
            first_data = false;
            continue;
        }
        first_data = false;
        let name = fields[0].trim_matches('"').to_ascii_uppercase();
        let Some(neuron) = Label::neuron_from_name(&name) else {
            return Err(err(
                1,
                format!("neuron must be LP, PY or PD, found {:?}", fields[0]),
            ));
        };
        let time = |column: usize| -> Result<f64, ImportError> {
            let v: f64 = fields[column - 1].parse().map_err(|_| {
                err(
                    column,
                    format!("expected a time in seconds, found {:?}", fields[column - 1]),
                )
            })?;
            if !(v.is_finite() && v >= 0.0 && v * rate_hz < 1e15) {
                return Err(err(column, format!("time {v} s is not finite and ≥ 0")));
            }
            Ok(v)
        };
        let (on, off) = (time(2)?, time(3)?);
        if off < on {
            return Err(err(3, format!("offset {off} s is before the onset {on} s")));
        }
        out.push(TruthBurstRecord {
            neuron: neuron.name().to_string(),
            onset_sample: (on * rate_hz).round() as u64,
            offset_sample: (off * rate_hz).round() as u64,
        });
    }
    if out.is_empty() {
        return Err(ImportError::Invalid {
            file: file.to_string(),
            reason: "no burst in the truth file (expected lines neuron,on_s,off_s)".into(),
        });
    }
    out.sort_by_key(|b| b.onset_sample);
    Ok(out)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    fn two_sweeps() -> Imported {
        Imported {
            format: SourceFormat::Abf,
            sample_rate_hz: 1000.0,
            channels: vec![
                Channel {
                    name: "a".into(),
                    unit: "mV".into(),
                    source_index: 0,
                    conversion: None,
                },
                Channel {
                    name: "b".into(),
                    unit: "pA".into(),
                    source_index: 1,
                    conversion: None,
                },
            ],
            data: vec![(0..25).map(|v| v as f32).collect(), vec![0.5; 25]],
            sweeps: vec![
                Sweep {
                    first_sample: 0,
                    len: 10,
                },
                Sweep {
                    first_sample: 100,
                    len: 15,
                },
            ],
            metadata: BTreeMap::new(),
        }
    }

    #[test]
    fn blocks_respect_sweeps_and_times() {
        let imp = two_sweeps();
        let blocks: Vec<SamplesRecord> = imp.sample_blocks(4).collect();
        let firsts: Vec<(u64, u32)> = blocks.iter().map(|b| (b.first_sample, b.count)).collect();
        assert_eq!(
            firsts,
            vec![
                (0, 4),
                (4, 4),
                (8, 2),
                (100, 4),
                (104, 4),
                (108, 4),
                (112, 3)
            ]
        );
        assert_eq!(blocks[3].channels["a"], vec![10.0, 11.0, 12.0, 13.0]);
        assert_eq!(blocks[3].t_first_ns, 100_000_000);
        assert_eq!(blocks[3].t_acq_ns, 103_000_000);
        let meta = imp.import_metadata("x.abf");
        assert_eq!(meta["sweeps"], "[[0,10],[100,15]]");
        assert_eq!(meta["channel.b.unit"], "pA");
    }

    #[test]
    fn channel_map_selects_and_renames() {
        let imp = two_sweeps()
            .select_channels(&[("intracellular".into(), 1)], "x")
            .unwrap();
        assert_eq!(imp.channels.len(), 1);
        assert_eq!(imp.channels[0].name, "intracellular");
        assert_eq!(imp.data[0][0], 0.5);
        let err = two_sweeps()
            .select_channels(&[("x".into(), 7)], "f.abf")
            .unwrap_err();
        assert!(err.to_string().contains("no channel 7"), "{err}");
    }

    #[test]
    fn channel_map_parses() {
        assert_eq!(
            parse_channel_map("extracellular=0, intracellular=1").unwrap(),
            vec![("extracellular".into(), 0), ("intracellular".into(), 1)]
        );
        for bad in ["", "a", "a=x", "=1", "a=1,a=2", "a=-1"] {
            assert!(parse_channel_map(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn truth_csv() {
        let t =
            parse_truth_csv(b"neuron,on_s,off_s\nPD,0.5,0.7\nlp,0.1,0.2\n", "t.csv", 1e4).unwrap();
        assert_eq!(t.len(), 2);
        assert_eq!(
            (t[0].neuron.as_str(), t[0].onset_sample, t[0].offset_sample),
            ("LP", 1000, 2000)
        );
        let e = parse_truth_csv(b"PD,0.5,0.7\nXX,1,2\n", "t.csv", 1e4).unwrap_err();
        assert!(
            matches!(
                e,
                ImportError::Text {
                    line: 2,
                    column: 1,
                    ..
                }
            ),
            "{e}"
        );
        let e = parse_truth_csv(b"PD,0.5,0.4\n", "t.csv", 1e4).unwrap_err();
        assert!(matches!(e, ImportError::Text { column: 3, .. }), "{e}");
        assert!(parse_truth_csv(b"", "t.csv", 1e4).is_err());
        assert!(parse_truth_csv(b"PD,nan,1\n", "t.csv", 1e4).is_err());
    }

    #[test]
    fn guesses_formats() {
        assert_eq!(SourceFormat::guess("a.txt", b"ABF2...."), SourceFormat::Abf);
        assert_eq!(SourceFormat::guess("a.DAT", b"1 2"), SourceFormat::Dat);
        assert_eq!(SourceFormat::guess("a.tsv", b"1\t2"), SourceFormat::Csv);
    }

    #[test]
    fn bad_rate_is_an_option_error() {
        let opts = ImportOptions {
            rate_hz: Some(f64::NAN),
            ..ImportOptions::default()
        };
        let e = import(b"1\n2\n", "a.csv", &opts).unwrap_err();
        assert!(matches!(e, ImportError::Option { .. }), "{e}");
    }
}
