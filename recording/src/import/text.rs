//! CSV / TSV / whitespace-separated text (the lab's `.dat`).
//!
//! * Delimiter: auto-detected from the first data or header line (tab, then
//!   semicolon, then comma, else runs of whitespace), or forced.
//! * Header: the first non-blank, non-comment (`#`, `%`) line is a header when one
//!   of its fields is not a number. A header name may carry a unit: `Vm (mV)` or
//!   `Vm [mV]` is channel `Vm`, unit `mV`. Without a header the channels are `ch0`,
//!   `ch1`... (the column index).
//! * Values: anything Rust parses as a float (`1e-3`, `NaN`, `inf`), surrounding
//!   quotes allowed. With `;` as the delimiter a decimal comma (`1,5`) is accepted.
//!   An empty or non-numeric value, or a row with another number of values than
//!   the first, is an error with its 1-based line and column.
//! * Time column: column 0 is time when its header name is `time`, `t`, `time_s`,
//!   `seconds` or `s` (unit `s` or `ms` in the name, default s), or, in a file with
//!   no header, at least two columns and three rows, when it rises uniformly (every
//!   value within a quarter step of `t0 + i·dt`) from 0 or one step. The rate is then 1/dt; a named time column that
//!   is not uniform is an error. Without a time column the rate must be given.

use std::io::BufRead;

use super::{check_rate, Channel, ImportError, Imported, SourceFormat, Sweep};
use crate::records::SamplesRecord;

/// Field separator.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Delimiter {
    Comma,
    Tab,
    Semicolon,
    /// One or more spaces or tabs.
    Whitespace,
}

impl Delimiter {
    pub fn name(self) -> &'static str {
        match self {
            Delimiter::Comma => "comma",
            Delimiter::Tab => "tab",
            Delimiter::Semicolon => "semicolon",
            Delimiter::Whitespace => "whitespace",
        }
    }

    fn detect(line: &str) -> Self {
        if line.contains('\t') {
            Delimiter::Tab
        } else if line.contains(';') {
            Delimiter::Semicolon
        } else if line.contains(',') {
            Delimiter::Comma
        } else {
            Delimiter::Whitespace
        }
    }

    fn split(self, line: &str) -> Vec<&str> {
        match self {
            Delimiter::Comma => line.split(',').map(str::trim).collect(),
            Delimiter::Tab => line.split('\t').map(str::trim).collect(),
            Delimiter::Semicolon => line.split(';').map(str::trim).collect(),
            Delimiter::Whitespace => line.split_whitespace().collect(),
        }
    }
}

/// Whether the first line may be a header.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum HeaderMode {
    /// A header when a field of the first line is not a number.
    #[default]
    Auto,
    /// Every line is data (the lab's `.dat`).
    Never,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TextOptions {
    /// `None`: detected.
    pub delimiter: Option<Delimiter>,
    pub header: HeaderMode,
}

/// A parsed text table, every column kept.
#[derive(Debug, Clone, PartialEq)]
pub struct TextTable {
    pub delimiter: Delimiter,
    pub has_header: bool,
    /// Column names (header, or `ch<i>`), and units ("" when none).
    pub names: Vec<String>,
    pub units: Vec<String>,
    /// One array per column, every row.
    pub columns: Vec<Vec<f32>>,
    /// The rate derived from column 0 when it is a time column.
    pub time_rate_hz: Option<f64>,
}

/// The text of `bytes` (a leading BOM dropped); an error names the line of the
/// first byte that is not UTF-8.
pub(crate) fn utf8<'a>(bytes: &'a [u8], file: &str) -> Result<&'a str, ImportError> {
    match std::str::from_utf8(bytes) {
        Ok(t) => Ok(t.strip_prefix('\u{feff}').unwrap_or(t)),
        Err(e) => {
            let good = &bytes[..e.valid_up_to()];
            let line = good.iter().filter(|&&b| b == b'\n').count() + 1;
            let column = good.iter().rev().take_while(|&&b| b != b'\n').count() + 1;
            Err(ImportError::Text {
                file: file.to_string(),
                line,
                column,
                reason: format!("not UTF-8 text (byte {})", e.valid_up_to()),
            })
        }
    }
}

fn unquote(field: &str) -> &str {
    let f = field.trim();
    f.strip_prefix('"')
        .and_then(|f| f.strip_suffix('"'))
        .unwrap_or(f)
        .trim()
}

fn parse_value(field: &str, delimiter: Delimiter) -> Option<f64> {
    let f = unquote(field);
    if f.is_empty() {
        return None;
    }
    match f.parse::<f64>() {
        Ok(v) => Some(v),
        Err(_) if delimiter == Delimiter::Semicolon && f.contains(',') && !f.contains('.') => {
            f.replace(',', ".").parse().ok()
        }
        Err(_) => None,
    }
}

/// `Vm (mV)` → (`Vm`, `mV`); `Vm [mV]` likewise; otherwise (name, "").
fn split_unit(name: &str) -> (String, String) {
    let n = unquote(name);
    for (open, close) in [('(', ')'), ('[', ']')] {
        if let Some(stripped) = n.strip_suffix(close) {
            if let Some(pos) = stripped.rfind(open) {
                let base = stripped[..pos].trim();
                let unit = stripped[pos + open.len_utf8()..].trim();
                if !base.is_empty() {
                    return (base.to_string(), unit.to_string());
                }
            }
        }
    }
    (n.to_string(), String::new())
}

fn is_time_name(name: &str, unit: &str) -> bool {
    let n = name.to_ascii_lowercase();
    let named = matches!(
        n.as_str(),
        "time" | "t" | "time_s" | "times" | "seconds" | "s" | "time_ms" | "t_s" | "t_ms"
    );
    named && matches!(unit, "" | "s" | "ms" | "sec")
}

fn time_scale(name: &str, unit: &str) -> f64 {
    let n = name.to_ascii_lowercase();
    if unit == "ms" || n.ends_with("_ms") {
        1e-3
    } else {
        1.0
    }
}

/// The lines of a text source one at a time, numbered from 1 as in the file,
/// each checked as UTF-8 (the same error [`utf8`] gives for the whole file).
struct Lines<R> {
    reader: R,
    file: String,
    line: usize,
    /// Bytes read before the current line.
    offset: usize,
    buf: Vec<u8>,
}

impl<R: BufRead> Lines<R> {
    fn new(reader: R, file: &str) -> Self {
        Self {
            reader,
            file: file.to_string(),
            line: 0,
            offset: 0,
            buf: Vec::new(),
        }
    }

    /// The next line that holds data or a header (not blank, not a `#` or `%`
    /// comment), with its line number, without its line ending (`\n` or `\r\n`,
    /// as [`str::lines`] takes them).
    fn next_content(&mut self) -> Result<Option<(usize, &str)>, ImportError> {
        let (from, to) = loop {
            let start = self.offset;
            self.buf.clear();
            let n =
                self.reader
                    .read_until(b'\n', &mut self.buf)
                    .map_err(|e| ImportError::Invalid {
                        file: self.file.clone(),
                        reason: format!("reading line {}: {e}", self.line + 1),
                    })?;
            if n == 0 {
                return Ok(None);
            }
            self.offset += n;
            self.line += 1;
            let mut to = self.buf.len();
            if self.buf[..to].ends_with(b"\n") {
                to -= 1;
                if self.buf[..to].ends_with(b"\r") {
                    to -= 1;
                }
            }
            let from = if start == 0 && self.buf[..to].starts_with("\u{feff}".as_bytes()) {
                3
            } else {
                0
            };
            match std::str::from_utf8(&self.buf[from..to]) {
                Ok(text) => {
                    let t = text.trim();
                    if !t.is_empty() && !t.starts_with('#') && !t.starts_with('%') {
                        break (from, to);
                    }
                }
                Err(e) => {
                    return Err(ImportError::Text {
                        file: self.file.clone(),
                        line: self.line,
                        column: from + e.valid_up_to() + 1,
                        reason: format!("not UTF-8 text (byte {})", start + from + e.valid_up_to()),
                    })
                }
            }
        };
        // Checked as UTF-8 above.
        let text = std::str::from_utf8(&self.buf[from..to]).unwrap_or_default();
        Ok(Some((self.line, text)))
    }
}

/// What a text file's first line says: how its rows split, its columns' names
/// and units, whether column 0 is named as time.
#[derive(Debug, Clone, PartialEq)]
pub struct TextHeader {
    pub delimiter: Delimiter,
    pub has_header: bool,
    pub names: Vec<String>,
    pub units: Vec<String>,
    time_named: bool,
}

impl TextHeader {
    fn width(&self) -> usize {
        self.names.len()
    }
}

/// The data rows of a text source one at a time, each checked (its number of
/// values, each a number) as the module docs say.
struct Rows<R> {
    lines: Lines<R>,
    header: TextHeader,
    /// The first content line when it is data (no header), not yet handed out.
    pending: Option<(usize, String)>,
    /// The values of the current row.
    values: Vec<f64>,
    file: String,
}

impl<R: BufRead> Rows<R> {
    /// Reads the first content line of `reader` and decides the header from it.
    fn open(reader: R, file: &str, options: &TextOptions) -> Result<Self, ImportError> {
        let mut lines = Lines::new(reader, file);
        let Some((first_line, first)) = lines.next_content()? else {
            return Err(ImportError::Invalid {
                file: file.to_string(),
                reason: "no data (the file is empty or has only comments)".into(),
            });
        };
        let delimiter = options
            .delimiter
            .unwrap_or_else(|| Delimiter::detect(first));
        let first_fields = delimiter.split(first);
        let width = first_fields.len();
        let has_header = options.header == HeaderMode::Auto
            && first_fields
                .iter()
                .any(|f| parse_value(f, delimiter).is_none() && !unquote(f).is_empty());
        let (mut names, units): (Vec<String>, Vec<String>) = if has_header {
            first_fields.iter().map(|f| split_unit(f)).unzip()
        } else {
            (
                (0..width).map(|i| format!("ch{i}")).collect(),
                vec![String::new(); width],
            )
        };
        for (i, n) in names.iter_mut().enumerate() {
            if n.is_empty() {
                *n = format!("ch{i}");
            }
        }
        // Units of a time column are about time, not the values.
        let time_named = has_header && width >= 2 && is_time_name(&names[0], &units[0]);
        let pending = (!has_header).then(|| (first_line, first.to_string()));
        Ok(Self {
            lines,
            header: TextHeader {
                delimiter,
                has_header,
                names,
                units,
                time_named,
            },
            pending,
            values: Vec::with_capacity(width),
            file: file.to_string(),
        })
    }

    /// Reads the next data row into `self.values`; its line number, or `None`
    /// at the end.
    fn next_row(&mut self) -> Result<Option<usize>, ImportError> {
        let pending = self.pending.take();
        let (line, l) = match &pending {
            Some((line, l)) => (*line, l.as_str()),
            None => match self.lines.next_content()? {
                Some(x) => x,
                None => return Ok(None),
            },
        };
        let file = &self.file;
        let err = |column: usize, reason: String| ImportError::Text {
            file: file.clone(),
            line,
            column,
            reason,
        };
        let delimiter = self.header.delimiter;
        let width = self.header.names.len();
        let fields = delimiter.split(l);
        if fields.len() != width {
            return Err(err(
                fields.len().min(width) + 1,
                format!(
                    "expected {width} values ({} delimiter), found {}",
                    delimiter.name(),
                    fields.len()
                ),
            ));
        }
        self.values.clear();
        for (c, f) in fields.iter().enumerate() {
            let Some(v) = parse_value(f, delimiter) else {
                let shown: String = f.chars().take(40).collect();
                return Err(err(
                    c + 1,
                    if f.is_empty() {
                        "empty value".to_string()
                    } else {
                        format!("not a number: {shown:?}")
                    },
                ));
            };
            self.values.push(v);
        }
        Ok(Some(line))
    }
}

/// A text source read through once: its header, how many rows it has and
/// whether column 0 is a time column (then its rate). The samples are then
/// read with [`crate::import::Imported::text_blocks`], one block at a time.
#[derive(Debug, Clone, PartialEq)]
pub struct TextLayout {
    pub header: TextHeader,
    pub options: TextOptions,
    pub rows: usize,
    pub time_rate_hz: Option<f64>,
}

/// Reads the text source that `open` opens (from its start, each time) once to
/// check every row and count them, and a second time, only when column 0 may be
/// time, to check that it is uniform: memory does not grow with the file.
/// The errors are [`parse_text`]'s, at the same line and column.
pub fn scan_text<R: BufRead>(
    mut open: impl FnMut() -> std::io::Result<R>,
    file: &str,
    options: &TextOptions,
) -> Result<TextLayout, ImportError> {
    let reopen = |open: &mut dyn FnMut() -> std::io::Result<R>| {
        let reader = open().map_err(|e| ImportError::Invalid {
            file: file.to_string(),
            reason: format!("opening: {e}"),
        })?;
        Rows::open(reader, file, options)
    };
    let mut rows = reopen(&mut open)?;
    let header = rows.header.clone();
    let width = header.width();
    let mut count = 0usize;
    // Column 0's first and last values, and the lines of the first two rows
    // (where an error about a too-short or falling time column points).
    let (mut t0, mut t_last) = (0.0f64, 0.0f64);
    let mut first_lines = [0usize; 2];
    while let Some(line) = rows.next_row()? {
        if count < 2 {
            first_lines[count] = line;
        }
        if width >= 2 {
            if count == 0 {
                t0 = rows.values[0];
            }
            t_last = rows.values[0];
        }
        count += 1;
    }
    if count == 0 {
        return Err(ImportError::Invalid {
            file: file.to_string(),
            reason: "no data rows (only a header)".into(),
        });
    }
    let headerless_auto = !header.has_header && width >= 2 && options.header == HeaderMode::Auto;
    let mut time_rate_hz = None;
    if header.time_named || headerless_auto {
        // Uniform: every value within a quarter step of t0 + i·dt; the row
        // (1-based) of the first that is not.
        let uniform: Result<f64, (usize, usize)> = if count < 2 {
            Err((1, first_lines[0]))
        } else {
            let dt = (t_last - t0) / (count - 1) as f64;
            if !(dt.is_finite() && dt > 0.0) {
                Err((2, first_lines[1]))
            } else {
                let mut rows = reopen(&mut open)?;
                let mut i = 0usize;
                let mut off_grid = None;
                while let Some(line) = rows.next_row()? {
                    let off = (rows.values[0] - (t0 + i as f64 * dt)).abs();
                    if off.is_nan() || off > 0.25 * dt {
                        off_grid = Some((i + 1, line));
                        break;
                    }
                    i += 1;
                }
                off_grid.map_or(Ok(dt), Err)
            }
        };
        if header.time_named {
            match uniform {
                Ok(dt) => {
                    time_rate_hz = Some(1.0 / (dt * time_scale(&header.names[0], &header.units[0])))
                }
                Err((_, line)) => {
                    return Err(ImportError::Text {
                        file: file.to_string(),
                        line,
                        column: 1,
                        reason: format!(
                            "the time column {:?} is not uniformly sampled here (more than a \
                             quarter step off t0 + i*dt)",
                            header.names[0]
                        ),
                    })
                }
            }
        } else {
            // A headerless first column is time only when it looks like one: at
            // least three rows, uniform, starting at 0 or one step.
            time_rate_hz = uniform
                .ok()
                .filter(|&dt| count >= 3 && t0 >= 0.0 && t0 < 1.5 * dt)
                .map(|dt| 1.0 / dt);
        }
    }
    let mut header = header;
    if time_rate_hz.is_some() && !header.has_header {
        header.names[0] = "time".into();
        header.units[0] = "s".into();
    }
    Ok(TextLayout {
        header,
        options: *options,
        rows: count,
        time_rate_hz,
    })
}

/// Parses a whole text file (see the module docs): [`scan_text`] over the
/// bytes, then every column collected.
pub fn parse_text(
    bytes: &[u8],
    file: &str,
    options: &TextOptions,
) -> Result<TextTable, ImportError> {
    // The whole file's first non-UTF-8 byte is the error, wherever it lies.
    utf8(bytes, file)?;
    let layout = scan_text(|| Ok(std::io::Cursor::new(bytes)), file, options)?;
    let mut rows = Rows::open(std::io::Cursor::new(bytes), file, options)?;
    let mut columns: Vec<Vec<f32>> = (0..layout.header.width())
        .map(|_| Vec::with_capacity(layout.rows))
        .collect();
    while rows.next_row()?.is_some() {
        for (column, &v) in columns.iter_mut().zip(&rows.values) {
            column.push(v as f32);
        }
    }
    let TextHeader {
        delimiter,
        has_header,
        names,
        units,
        ..
    } = layout.header;
    Ok(TextTable {
        delimiter,
        has_header,
        names,
        units,
        columns,
        time_rate_hz: layout.time_rate_hz,
    })
}

/// The rows of a text source that [`scan_text`] read, in blocks of the kept
/// columns ([`crate::import::Imported::text_blocks`]).
pub struct TextBlocks<R> {
    rows: Option<Rows<R>>,
    /// (source column, channel name) of each kept channel.
    columns: Vec<(usize, String)>,
    rate_hz: f64,
    block: usize,
    next_sample: u64,
    left: usize,
    file: String,
    failed: bool,
    open_error: Option<ImportError>,
}

impl<R: BufRead> TextBlocks<R> {
    pub(crate) fn new(
        reader: R,
        layout: &TextLayout,
        columns: Vec<(usize, String)>,
        rate_hz: f64,
        block: usize,
        file: &str,
    ) -> Self {
        let (rows, open_error) = match Rows::open(reader, file, &layout.options) {
            Ok(rows) => (Some(rows), None),
            Err(e) => (None, Some(e)),
        };
        Self {
            rows,
            columns,
            rate_hz,
            block: block.max(1),
            next_sample: 0,
            left: layout.rows,
            file: file.to_string(),
            failed: false,
            open_error,
        }
    }
}

impl<R: BufRead> Iterator for TextBlocks<R> {
    type Item = Result<SamplesRecord, ImportError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        if let Some(e) = self.open_error.take() {
            self.failed = true;
            return Some(Err(e));
        }
        if self.left == 0 {
            return None;
        }
        let rows = self.rows.as_mut()?;
        let n = self.block.min(self.left);
        let mut values: Vec<Vec<f32>> =
            self.columns.iter().map(|_| Vec::with_capacity(n)).collect();
        for _ in 0..n {
            match rows.next_row() {
                Ok(Some(_)) => {
                    for ((source, _), column) in self.columns.iter().zip(&mut values) {
                        column.push(rows.values.get(*source).copied().unwrap_or(f64::NAN) as f32);
                    }
                }
                // The file changed since it was scanned.
                Ok(None) => {
                    self.failed = true;
                    return Some(Err(ImportError::Invalid {
                        file: self.file.clone(),
                        reason: format!(
                            "the file ended {} rows early (changed since it was read?)",
                            self.left
                        ),
                    }));
                }
                Err(e) => {
                    self.failed = true;
                    return Some(Err(e));
                }
            }
            self.left -= 1;
        }
        let first = self.next_sample;
        self.next_sample += n as u64;
        Some(Ok(SamplesRecord {
            first_sample: first,
            count: u32::try_from(n).unwrap_or(u32::MAX),
            t_first_ns: super::sample_time_ns(self.rate_hz, first),
            t_acq_ns: super::sample_time_ns(self.rate_hz, first + n as u64 - 1),
            channels: self
                .columns
                .iter()
                .map(|(_, name)| name.clone())
                .zip(values)
                .collect(),
        }))
    }
}

impl TextTable {
    /// The table as a recording: every column but a time column, one sweep from
    /// sample 0, at `rate_hz` (given) or the time column's rate.
    pub fn into_imported(
        self,
        file: &str,
        format: SourceFormat,
        rate_hz: Option<f64>,
    ) -> Result<Imported, ImportError> {
        let len = self.columns.first().map_or(0, Vec::len);
        imported(
            Described {
                delimiter: self.delimiter,
                has_header: self.has_header,
                names: &self.names,
                units: &self.units,
                time_rate_hz: self.time_rate_hz,
                rows: len,
            },
            Some(self.columns),
            file,
            format,
            rate_hz,
        )
    }
}

impl TextLayout {
    /// The recording [`TextTable::into_imported`] gives, without its samples
    /// (`data` empty): they are read with [`Imported::text_blocks`].
    pub fn header_only(
        &self,
        file: &str,
        format: SourceFormat,
        rate_hz: Option<f64>,
    ) -> Result<Imported, ImportError> {
        imported(
            Described {
                delimiter: self.header.delimiter,
                has_header: self.header.has_header,
                names: &self.header.names,
                units: &self.header.units,
                time_rate_hz: self.time_rate_hz,
                rows: self.rows,
            },
            None,
            file,
            format,
            rate_hz,
        )
    }
}

/// What a text file's recording is made from, whole or streamed.
struct Described<'a> {
    delimiter: Delimiter,
    has_header: bool,
    names: &'a [String],
    units: &'a [String],
    time_rate_hz: Option<f64>,
    rows: usize,
}

/// The recording of a text table: every column but a time column (`columns`,
/// when given, the values; `None`: the header alone).
fn imported(
    d: Described<'_>,
    columns: Option<Vec<Vec<f32>>>,
    file: &str,
    format: SourceFormat,
    rate_hz: Option<f64>,
) -> Result<Imported, ImportError> {
    let rate = match (rate_hz, d.time_rate_hz) {
        (Some(r), _) => r,
        (None, Some(r)) => r,
        (None, None) => {
            return Err(ImportError::Option {
                file: file.to_string(),
                option: "--rate".into(),
                reason: "the file has no time column: give the sample rate (--rate HZ)".into(),
            })
        }
    };
    check_rate(rate).map_err(|reason| ImportError::Invalid {
        file: file.to_string(),
        reason: format!("the time column gives a bad rate: {reason}"),
    })?;
    let mut metadata = std::collections::BTreeMap::new();
    metadata.insert("text_delimiter".into(), d.delimiter.name().into());
    metadata.insert("text_header".into(), d.has_header.to_string());
    metadata.insert("text_columns".into(), d.names.join(","));
    if let Some(r) = d.time_rate_hz {
        metadata.insert("text_time_column".into(), d.names[0].clone());
        metadata.insert("text_time_column_rate_hz".into(), r.to_string());
    }
    let skip = usize::from(d.time_rate_hz.is_some());
    let mut channels: Vec<Channel> = Vec::new();
    let mut data = Vec::new();
    let mut columns = columns.map(Vec::into_iter);
    for (i, (name, unit)) in d.names.iter().zip(d.units).enumerate() {
        let column = columns.as_mut().and_then(Iterator::next);
        if i < skip {
            continue;
        }
        let name = super::unique_name(name, i, &channels);
        channels.push(Channel {
            name,
            unit: unit.clone(),
            source_index: i,
            conversion: None,
        });
        data.extend(column);
    }
    if channels.is_empty() {
        return Err(ImportError::Invalid {
            file: file.to_string(),
            reason: "no data column (only a time column)".into(),
        });
    }
    Ok(Imported {
        format,
        sample_rate_hz: rate,
        channels,
        data,
        sweeps: vec![Sweep {
            first_sample: 0,
            len: d.rows,
        }],
        metadata,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::import::{import, ImportOptions};

    fn parse(text: &str) -> Result<TextTable, ImportError> {
        parse_text(text.as_bytes(), "f.csv", &TextOptions::default())
    }

    #[test]
    fn header_and_comma() {
        let t = parse("Extracellular,Intracellular_PD1\n0.1,0.2\n-1e-3,3\n").unwrap();
        assert!(t.has_header);
        assert_eq!(t.delimiter, Delimiter::Comma);
        assert_eq!(t.names, vec!["Extracellular", "Intracellular_PD1"]);
        assert_eq!(t.columns[0], vec![0.1, -1e-3]);
        assert_eq!(t.columns[1], vec![0.2, 3.0]);
        assert_eq!(t.time_rate_hz, None);
    }

    #[test]
    fn no_header_and_every_delimiter() {
        for (text, d) in [
            ("1,2\n3,4\n", Delimiter::Comma),
            ("1\t2\n3\t4\n", Delimiter::Tab),
            ("1;2\n3;4\n", Delimiter::Semicolon),
            ("1   2\n 3 4 \n", Delimiter::Whitespace),
        ] {
            let t = parse(text).unwrap();
            assert_eq!(t.delimiter, d, "{text:?}");
            assert!(!t.has_header);
            assert_eq!(t.names, vec!["ch0", "ch1"]);
            assert_eq!(t.columns, vec![vec![1.0, 3.0], vec![2.0, 4.0]], "{text:?}");
        }
    }

    #[test]
    fn decimal_comma_with_semicolons_and_units_in_names() {
        let t = parse("Vm (mV);I [pA]\r\n1,5;2\r\n").unwrap();
        assert_eq!(t.names, vec!["Vm", "I"]);
        assert_eq!(t.units, vec!["mV", "pA"]);
        assert_eq!(t.columns[0], vec![1.5]);
    }

    #[test]
    fn bad_row_names_line_and_column() {
        let e = parse("a,b\n1,2\n3,x4\n").unwrap_err();
        assert_eq!(
            e,
            ImportError::Text {
                file: "f.csv".into(),
                line: 3,
                column: 2,
                reason: "not a number: \"x4\"".into()
            }
        );
        assert!(e.to_string().starts_with("f.csv: line 3, column 2"), "{e}");
        let e = parse("1,2\n\n3\n").unwrap_err();
        assert!(
            matches!(
                e,
                ImportError::Text {
                    line: 3,
                    column: 2,
                    ..
                }
            ),
            "{e}"
        );
        let e = parse("1,2\n3,\n").unwrap_err();
        assert!(
            matches!(e, ImportError::Text { line: 2, column: 2, ref reason, .. } if reason == "empty value"),
            "{e}"
        );
        let e = parse_text(b"1,2\n\xff\n", "f.csv", &TextOptions::default()).unwrap_err();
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
    }

    #[test]
    fn empty_file_and_header_only() {
        for text in ["", "\n\n", "# only a comment\n"] {
            assert!(
                matches!(parse(text), Err(ImportError::Invalid { .. })),
                "{text:?}"
            );
        }
        assert!(matches!(parse("a,b\n"), Err(ImportError::Invalid { .. })));
    }

    #[test]
    fn nan_values_are_kept() {
        let t = parse("a,b\nNaN,1\n2,nan\n").unwrap();
        assert!(t.columns[0][0].is_nan());
        assert!(t.columns[1][1].is_nan());
        assert_eq!(t.columns[0][1], 2.0);
    }

    #[test]
    fn time_column_gives_the_rate() {
        let t = parse("time (ms),v\n0,1\n0.1,2\n0.2,3\n").unwrap();
        let rate = t.time_rate_hz.unwrap();
        assert!((rate - 10_000.0).abs() < 1e-6, "{rate}");
        // No header: a uniformly rising first column is time.
        let imp = import(
            b"0.0 5\n0.001 6\n0.002 7\n",
            "x.csv",
            &ImportOptions::default(),
        )
        .unwrap();
        assert!((imp.sample_rate_hz - 1000.0).abs() < 1e-6);
        assert_eq!(imp.channels.len(), 1);
        assert_eq!(imp.channels[0].name, "ch1");
        assert_eq!(imp.channels[0].source_index, 1);
        // A named time column that is not uniform is an error.
        let e = parse("t,v\n0,1\n1,2\n5,3\n").unwrap_err();
        assert!(
            matches!(
                e,
                ImportError::Text {
                    line: 3,
                    column: 1,
                    ..
                }
            ),
            "{e}"
        );
    }

    #[test]
    fn rate_is_required_without_a_time_column() {
        let e = import(b"a,b\n1,2\n", "x.csv", &ImportOptions::default()).unwrap_err();
        assert!(e.to_string().contains("--rate"), "{e}");
        let imp = import(
            b"a,b\n1,2\n",
            "x.csv",
            &ImportOptions {
                rate_hz: Some(10_000.0),
                ..ImportOptions::default()
            },
        )
        .unwrap();
        assert_eq!(imp.sample_rate_hz, 10_000.0);
        assert_eq!(
            imp.sweeps,
            vec![Sweep {
                first_sample: 0,
                len: 1
            }]
        );
    }

    #[test]
    fn dat_has_no_header() {
        let opts = ImportOptions {
            format: Some(SourceFormat::Dat),
            rate_hz: Some(1e4),
            ..ImportOptions::default()
        };
        let imp = import(b"-50.1 -60\n-49 -61\n", "x.dat", &opts).unwrap();
        assert_eq!(imp.channels.len(), 2);
        let e = import(b"pd lp\n1 2\n", "x.dat", &opts).unwrap_err();
        assert!(
            matches!(
                e,
                ImportError::Text {
                    line: 1,
                    column: 1,
                    ..
                }
            ),
            "{e}"
        );
    }

    #[test]
    fn duplicate_names_are_made_unique() {
        let imp = import(
            b"v,v\n1,2\n",
            "x.csv",
            &ImportOptions {
                rate_hz: Some(1.0),
                ..ImportOptions::default()
            },
        )
        .unwrap();
        let names: Vec<&str> = imp.channels.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(names, vec!["v", "v_1"]);
    }
}
