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

use super::{check_rate, Channel, ImportError, Imported, SourceFormat, Sweep};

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

/// Column 0's uniform step (s), or the 1-based index of the first sample that is
/// off the grid (more than a quarter step from `t0 + i·dt`).
fn uniform_step(time: &[f64]) -> Result<f64, usize> {
    let n = time.len();
    if n < 2 {
        return Err(1);
    }
    let dt = (time[n - 1] - time[0]) / (n - 1) as f64;
    if !(dt.is_finite() && dt > 0.0) {
        return Err(2);
    }
    for (i, &t) in time.iter().enumerate() {
        let expected = time[0] + i as f64 * dt;
        let off = (t - expected).abs();
        if off.is_nan() || off > 0.25 * dt {
            return Err(i + 1);
        }
    }
    Ok(dt)
}

/// Parses a whole text file (see the module docs).
pub fn parse_text(
    bytes: &[u8],
    file: &str,
    options: &TextOptions,
) -> Result<TextTable, ImportError> {
    let text = utf8(bytes, file)?;
    let err = |line: usize, column: usize, reason: String| ImportError::Text {
        file: file.to_string(),
        line,
        column,
        reason,
    };
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l))
        .filter(|(_, l)| {
            let t = l.trim();
            !t.is_empty() && !t.starts_with('#') && !t.starts_with('%')
        })
        .peekable();
    let Some(&(_, first)) = lines.peek() else {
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
    let (mut names, mut units): (Vec<String>, Vec<String>) = if has_header {
        lines.next();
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
    // Capacity from the text's size (each row takes at least `width` bytes), never
    // from a field of the file.
    let estimate = (text.len() / (2 * width.max(1))).min(1 << 24);
    let mut columns: Vec<Vec<f32>> = (0..width).map(|_| Vec::with_capacity(estimate)).collect();
    let mut time: Vec<f64> = Vec::new();
    // The line of each data row, kept only to name a bad row of a named time column.
    let mut time_lines: Vec<usize> = Vec::new();
    for (line, l) in lines {
        let fields = delimiter.split(l);
        if fields.len() != width {
            return Err(err(
                line,
                fields.len().min(width) + 1,
                format!(
                    "expected {width} values ({} delimiter), found {}",
                    delimiter.name(),
                    fields.len()
                ),
            ));
        }
        for (c, f) in fields.iter().enumerate() {
            let Some(v) = parse_value(f, delimiter) else {
                let shown: String = f.chars().take(40).collect();
                return Err(err(
                    line,
                    c + 1,
                    if f.is_empty() {
                        "empty value".to_string()
                    } else {
                        format!("not a number: {shown:?}")
                    },
                ));
            };
            if c == 0 && width >= 2 {
                time.push(v);
                if time_named {
                    time_lines.push(line);
                }
            }
            columns[c].push(v as f32);
        }
    }
    if columns.first().is_none_or(Vec::is_empty) {
        return Err(ImportError::Invalid {
            file: file.to_string(),
            reason: "no data rows (only a header)".into(),
        });
    }
    let time_rate_hz = if time_named {
        let scale = time_scale(&names[0], &units[0]);
        match uniform_step(&time) {
            Ok(dt) => Some(1.0 / (dt * scale)),
            Err(row) => {
                return Err(ImportError::Text {
                    file: file.to_string(),
                    line: time_lines.get(row.saturating_sub(1)).copied().unwrap_or(0),
                    column: 1,
                    reason: format!(
                        "the time column {:?} is not uniformly sampled here (more than a \
                         quarter step off t0 + i*dt)",
                        names[0]
                    ),
                })
            }
        }
    } else if !has_header && width >= 2 && options.header == HeaderMode::Auto {
        // A headerless first column is time only when it looks like one: at least
        // three rows, uniform, starting at 0 or one step.
        uniform_step(&time)
            .ok()
            .filter(|&dt| time.len() >= 3 && time[0] >= 0.0 && time[0] < 1.5 * dt)
            .map(|dt| 1.0 / dt)
    } else {
        None
    };
    if time_rate_hz.is_some() && !has_header {
        names[0] = "time".into();
        units[0] = "s".into();
    }
    Ok(TextTable {
        delimiter,
        has_header,
        names,
        units,
        columns,
        time_rate_hz,
    })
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
        let rate = match (rate_hz, self.time_rate_hz) {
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
        metadata.insert("text_delimiter".into(), self.delimiter.name().into());
        metadata.insert("text_header".into(), self.has_header.to_string());
        metadata.insert("text_columns".into(), self.names.join(","));
        if let Some(r) = self.time_rate_hz {
            metadata.insert("text_time_column".into(), self.names[0].clone());
            metadata.insert("text_time_column_rate_hz".into(), r.to_string());
        }
        let skip = usize::from(self.time_rate_hz.is_some());
        let len = self.columns.first().map_or(0, Vec::len);
        let mut channels: Vec<Channel> = Vec::new();
        let mut data = Vec::new();
        for (i, ((name, unit), column)) in self
            .names
            .iter()
            .zip(&self.units)
            .zip(self.columns)
            .enumerate()
        {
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
            data.push(column);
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
                len,
            }],
            metadata,
        })
    }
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
