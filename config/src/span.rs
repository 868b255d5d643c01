//! Byte spans → `line:column`, and toml's own errors → [`ConfigError`].

use std::ops::Range;

use serde_spanned::Spanned;
use toml::de::{DeTable, DeValue};

use crate::ConfigError;

/// 1-based line and column (in characters) of byte `offset` in `text`.
///
/// An offset at the very end of a text that ends with a newline (where toml
/// reports "unexpected end of file") would name a line that does not exist;
/// it is reported at the end of the last line instead.
pub(crate) fn line_column(text: &str, offset: usize) -> (usize, usize) {
    let mut offset = offset.min(text.len());
    while !text.is_char_boundary(offset) {
        offset -= 1;
    }
    if offset == text.len() && offset > 0 && text.ends_with('\n') {
        offset -= 1;
        if offset > 0 && text[..offset].ends_with('\r') {
            offset -= 1;
        }
    }
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    let column = before[line_start..].chars().count() + 1;
    (line, column)
}

pub(crate) fn error_at(
    text: &str,
    file: &str,
    span: &Range<usize>,
    message: String,
) -> ConfigError {
    let (line, column) = line_column(text, span.start);
    ConfigError {
        file: file.to_owned(),
        line,
        column,
        message,
    }
}

/// Convert a toml syntax or serde error, naming the key it is about.
///
/// toml reports a span but not which key it belongs to, so the text is parsed
/// again into a spanned tree and the key whose name or value has exactly that
/// span is looked up. That costs nothing that matters (errors only) and turns
/// `invalid type: string "x", expected a number` into
/// `inject.max_duty: invalid type: ...`.
pub(crate) fn from_toml(err: &toml::de::Error, text: &str, file: &str) -> ConfigError {
    let span = err.span().unwrap_or(0..0);
    let message = plain_types(err.message().trim_end());
    let path = DeTable::parse(text)
        .ok()
        .and_then(|root| find_path(root.get_ref(), &span));
    let message = match (unknown_field(&message), path) {
        (Some((key, expected)), Some(path)) => {
            let section = &path[..path.len().saturating_sub(1)];
            let place = if section.is_empty() {
                "at top level".to_owned()
            } else {
                format!("in [{}]", join_path(section))
            };
            format!("unknown key `{key}` {place}; {expected}")
        }
        (Some((key, expected)), None) => format!("unknown key `{key}`; {expected}"),
        (None, Some(path)) if !path.is_empty() => format!("{}: {message}", join_path(&path)),
        (None, _) => message,
    };
    error_at(text, file, &span, message)
}

/// serde names Rust types in what it expected (a library's parameter struct is
/// deserialized directly); a reader of the file wants TOML's words.
fn plain_types(message: &str) -> String {
    const WORDS: [(&str, &str); 7] = [
        ("expected f64", "expected a number"),
        ("expected f32", "expected a number"),
        ("expected u64", "expected a non-negative integer"),
        ("expected u32", "expected a non-negative integer"),
        ("expected usize", "expected a non-negative integer"),
        ("expected i64", "expected an integer"),
        ("expected u8", "expected an integer in 0..=255"),
    ];
    let mut out = message.to_owned();
    for (from, to) in WORDS {
        if let Some(at) = out.find(from) {
            let end = at + from.len();
            // Whole word only: `expected u32` but not `expected u32x`.
            if !out[end..].starts_with(|c: char| c.is_alphanumeric()) {
                out.replace_range(at..end, to);
            }
        }
    }
    out
}

/// `["pipeline", "channels", "[1]"]` → `pipeline.channels[1]`.
fn join_path(parts: &[String]) -> String {
    let mut out = String::new();
    for part in parts {
        if !out.is_empty() && !part.starts_with('[') {
            out.push('.');
        }
        out.push_str(part);
    }
    out
}

/// Split serde's "unknown field `k`, expected ..." into the key and the
/// expectation.
fn unknown_field(message: &str) -> Option<(&str, &str)> {
    let rest = message.strip_prefix("unknown field `")?;
    let (key, expected) = rest.split_once("`, ")?;
    Some((key, expected))
}

/// Dotted path (array elements as `name[i]`) of the key whose name or value
/// sits exactly at `span`.
fn find_path(table: &DeTable<'_>, span: &Range<usize>) -> Option<Vec<String>> {
    for (key, value) in table.iter() {
        if key.span() == *span || value.span() == *span {
            return Some(vec![key.get_ref().to_string()]);
        }
        if let Some(mut inner) = find_in_value(value, span) {
            let mut path = vec![key.get_ref().to_string()];
            path.append(&mut inner);
            return Some(path);
        }
    }
    None
}

fn find_in_value(value: &Spanned<DeValue<'_>>, span: &Range<usize>) -> Option<Vec<String>> {
    match value.get_ref() {
        DeValue::Table(table) => find_path(table, span),
        DeValue::Array(items) => {
            for (i, item) in items.iter().enumerate() {
                if item.span() == *span {
                    return Some(vec![format!("[{i}]")]);
                }
                if let Some(inner) = find_in_value(item, span) {
                    let mut path = vec![format!("[{i}]")];
                    path.extend(inner);
                    return Some(path);
                }
            }
            None
        }
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::line_column;

    #[test]
    fn rust_type_names_become_toml_words() {
        assert_eq!(
            super::plain_types("invalid type: string \"x\", expected f64"),
            "invalid type: string \"x\", expected a number"
        );
        assert_eq!(
            super::plain_types("invalid value: integer `-1`, expected u32"),
            "invalid value: integer `-1`, expected a non-negative integer"
        );
        assert_eq!(super::plain_types("expected u32x"), "expected u32x");
    }

    #[test]
    fn positions_are_one_based() {
        assert_eq!(line_column("", 0), (1, 1));
        assert_eq!(line_column("ab\ncd", 4), (2, 2));
        assert_eq!(line_column("µx", 2), (1, 2));
        // Inside a multi-byte character: its start.
        assert_eq!(line_column("µx", 1), (1, 1));
    }

    #[test]
    fn end_of_file_stays_on_the_last_line() {
        assert_eq!(line_column("ab\n", 3), (1, 3));
        assert_eq!(line_column("ab\r\n", 4), (1, 3));
        assert_eq!(line_column("ab\n\n", 4), (2, 1));
        assert_eq!(line_column("ab", 99), (1, 3));
    }
}
