//! `hybrot import`: an ABF, CSV/TSV or `.dat` file from elsewhere as a Hybrot
//! recording (`/run/info`, `/acq/samples`, optionally `/truth/bursts`, and an MCAP
//! Metadata record `import` with the source's header). The parsing is
//! `hybrot_recording::import`; this verb reads the files and writes the MCAP.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use hybrot_recording::import::{
    abf, import, import_abf_header, import_text_header, parse_channel_map, parse_truth_csv, text,
    ImportError, ImportOptions, Imported, SourceFormat, DEFAULT_BLOCK,
};
use hybrot_recording::{Record, RecordingWriter, SamplesRecord, WriterOptions};

use crate::BadInput;

/// The source file's format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum FormatArg {
    /// Axon Binary Format 1.x / 2.x (pCLAMP, AxoScope).
    Abf,
    /// Comma, tab, semicolon or whitespace separated text, header or not.
    Csv,
    /// The lab's whitespace-separated numbers, no header.
    Dat,
}

impl From<FormatArg> for SourceFormat {
    fn from(f: FormatArg) -> Self {
        match f {
            FormatArg::Abf => SourceFormat::Abf,
            FormatArg::Csv => SourceFormat::Csv,
            FormatArg::Dat => SourceFormat::Dat,
        }
    }
}

#[derive(Debug, clap::Args)]
pub struct ImportArgs {
    /// The file to import (.abf, .csv, .tsv, .txt, .dat).
    pub file: PathBuf,
    /// The recording to write (.mcap).
    #[arg(long)]
    pub out: PathBuf,
    /// Source format [default: from the file's magic bytes and name].
    #[arg(long, value_enum)]
    pub format: Option<FormatArg>,
    /// Channels to keep, renamed: NAME=INDEX,... (INDEX: 0-based column of a text
    /// file, time column included, or ABF channel), e.g.
    /// `extracellular=0,intracellular=1` for the pipeline's configured names
    /// [default: every channel, names from the file].
    #[arg(long)]
    pub channels: Option<String>,
    /// Sample rate, Hz: required for text files without a time column; overrides a
    /// time column or the ABF header.
    #[arg(long)]
    pub rate: Option<f64>,
    /// Ground-truth bursts, a CSV of `neuron,on_s,off_s` (seconds from the first
    /// sample), written as /truth/bursts.
    #[arg(long)]
    pub truth: Option<PathBuf>,
    /// Overwrite --out if it exists (refused otherwise).
    #[arg(long)]
    pub force: bool,
}

fn file_name(p: &Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| p.display().to_string())
}

/// An ABF file's header parsed from the bytes before its data section, with
/// the file to read its samples from; `None` for a file that is not ABF (by
/// `--format` or its magic) or whose header does not lie before its data.
fn open_abf_header(
    path: &Path,
    source: &str,
    options: &ImportOptions,
) -> anyhow::Result<Option<(Imported, abf::AbfLayout, std::fs::File)>> {
    use std::io::{Read, Seek};
    let reading = || format!("reading {}", path.display());
    let mut file = std::fs::File::open(path).with_context(reading)?;
    let len = file.metadata().with_context(reading)?.len();
    let mut head = Vec::new();
    (&mut file)
        .take(512)
        .read_to_end(&mut head)
        .with_context(reading)?;
    let format = options
        .format
        .unwrap_or_else(|| SourceFormat::guess(source, &head));
    let start = match abf::data_section_start(&head) {
        Some(start) if format == SourceFormat::Abf && start > 0 && start <= len => start,
        _ => return Ok(None),
    };
    let mut head = Vec::new();
    file.rewind().with_context(reading)?;
    (&mut file)
        .take(start)
        .read_to_end(&mut head)
        .with_context(reading)?;
    match import_abf_header(&head, len, source, options) {
        Ok((imported, layout)) => Ok(Some((imported, layout, file))),
        Err(ImportError::AbfHeaderAfterData { .. }) => Ok(None),
        Err(e) => Err(BadInput(e.to_string()).into()),
    }
}

/// How the samples of the file being imported are read while writing.
enum Streamed {
    /// From the ABF file, block by block after its header.
    Abf(abf::AbfLayout, std::fs::File),
    /// From the text file, row by row after its first pass.
    Text(text::TextLayout),
    /// From the whole file, read before.
    No,
}

fn open_text(path: &Path) -> std::io::Result<std::io::BufReader<std::fs::File>> {
    Ok(std::io::BufReader::with_capacity(
        1 << 16,
        std::fs::File::open(path)?,
    ))
}

/// The file's format when it is text (CSV or `.dat`, by `--format` or its name
/// and first bytes), else `None`.
fn text_format(
    path: &Path,
    source: &str,
    options: &ImportOptions,
) -> anyhow::Result<Option<SourceFormat>> {
    use std::io::Read;
    let format = match options.format {
        Some(f) => f,
        None => {
            let mut head = Vec::new();
            std::fs::File::open(path)
                .and_then(|f| f.take(512).read_to_end(&mut head))
                .with_context(|| format!("reading {}", path.display()))?;
            SourceFormat::guess(source, &head)
        }
    };
    Ok(matches!(format, SourceFormat::Csv | SourceFormat::Dat).then_some(format))
}

pub fn run(args: &ImportArgs) -> anyhow::Result<ExitCode> {
    let channels = args
        .channels
        .as_deref()
        .map(parse_channel_map)
        .transpose()
        .map_err(|e| BadInput(format!("--channels: {e}")))?;
    let source = file_name(&args.file);
    let options = ImportOptions {
        format: args.format.map(SourceFormat::from),
        channels,
        rate_hz: args.rate,
    };
    // Everything is parsed before --out is touched: bad input leaves no file.
    // An ABF file's header is parsed from the bytes before its data section, a
    // text file is read through once (twice when column 0 may be time) without
    // keeping its rows; then the samples are read block by block while writing,
    // so memory does not grow with the file. Only an ABF file whose header
    // sections follow its data is read whole.
    let (imported, streamed) = match open_abf_header(&args.file, &source, &options)? {
        Some((imported, layout, file)) => (imported, Streamed::Abf(layout, file)),
        None => match text_format(&args.file, &source, &options)? {
            Some(format) => {
                let (imported, layout) =
                    import_text_header(|| open_text(&args.file), format, &source, &options)
                        .map_err(|e| BadInput(e.to_string()))?;
                (imported, Streamed::Text(layout))
            }
            None => {
                let bytes = std::fs::read(&args.file)
                    .with_context(|| format!("reading {}", args.file.display()))?;
                let imported =
                    import(&bytes, &source, &options).map_err(|e| BadInput(e.to_string()))?;
                (imported, Streamed::No)
            }
        },
    };
    let truth = match &args.truth {
        Some(t) => {
            let text = std::fs::read(t).with_context(|| format!("reading {}", t.display()))?;
            parse_truth_csv(&text, &file_name(t), imported.sample_rate_hz)
                .map_err(|e| BadInput(e.to_string()))?
        }
        None => Vec::new(),
    };
    if std::fs::canonicalize(&args.out).ok() == std::fs::canonicalize(&args.file).ok()
        && args.out.exists()
    {
        return Err(BadInput(format!(
            "--out {} is the file being imported",
            args.out.display()
        ))
        .into());
    }
    crate::claim_recording(&args.out, args.force)?;
    let mut writer = RecordingWriter::create_new(&args.out, WriterOptions::default())
        .with_context(|| format!("creating {}", args.out.display()))?;
    let mut metadata = imported.import_metadata(&source);
    metadata.insert("source_path".into(), args.file.display().to_string());
    if let Some(t) = &args.truth {
        metadata.insert("truth_file".into(), file_name(t));
    }
    writer.write_metadata("import", metadata)?;
    writer.write(&Record::RunInfo(imported.run_info(&source)), 0, 0)?;
    let records: Box<dyn Iterator<Item = Result<SamplesRecord, ImportError>>> = match streamed {
        Streamed::Abf(layout, file) => Box::new(imported.abf_blocks(
            std::io::BufReader::new(file),
            layout,
            DEFAULT_BLOCK,
            &source,
        )),
        Streamed::Text(layout) => Box::new(imported.text_blocks(
            open_text(&args.file).with_context(|| format!("reading {}", args.file.display()))?,
            &layout,
            DEFAULT_BLOCK,
            &source,
        )),
        Streamed::No => Box::new(imported.sample_blocks(DEFAULT_BLOCK).map(Ok)),
    };
    let mut blocks = 0u64;
    let mut samples = 0u64;
    for block in records {
        let block = match block {
            Ok(block) => block,
            Err(e) => {
                // A file that cannot be read to its end leaves no recording.
                drop(writer);
                let _ = std::fs::remove_file(&args.out);
                return Err(BadInput(e.to_string()).into());
            }
        };
        let t = block.t_acq_ns;
        blocks += 1;
        samples += u64::from(block.count);
        writer.write(&Record::Samples(block), t, t)?;
    }
    for burst in &truth {
        let t = imported.sample_time_ns(burst.onset_sample);
        writer.write(&Record::TruthBurst(burst.clone()), t, t)?;
    }
    writer.finish()?;
    let names: Vec<String> = imported
        .channels
        .iter()
        .map(|c| {
            if c.unit.is_empty() {
                c.name.clone()
            } else {
                format!("{} ({})", c.name, c.unit)
            }
        })
        .collect();
    println!(
        "hybrot: imported {} ({}): {} channels [{}], {} Hz, {} samples per channel in {} \
         blocks, {} sweep(s){} -> {}",
        source,
        imported.format.name(),
        imported.channels.len(),
        names.join(", "),
        imported.sample_rate_hz,
        samples,
        blocks,
        imported.sweeps.len(),
        if truth.is_empty() {
            String::new()
        } else {
            format!(", {} truth bursts", truth.len())
        },
        args.out.display()
    );
    Ok(ExitCode::SUCCESS)
}
