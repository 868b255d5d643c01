//! Sections whose keys a library's parameter type defines.
//!
//! A key such as `acquire.synthetic.period_cv` is a field of the library's own
//! parameter struct (`hybrot_preparation::synthetic::SyntheticParams`): its meaning is
//! the field's doc comment, its default the struct's `Default`, its range the
//! struct's `validate`. This module deserializes the section's text straight into
//! that struct (so a type error or an unknown key keeps toml's span) and maps a
//! field the library refuses back to where the file wrote it. Nothing here
//! repeats a key, a default or a range.

use std::ops::Range;

use serde::Deserialize;
use serde_spanned::Spanned;
use toml::de::{DeTable, DeValue, ValueDeserializer};

/// One section of the file as toml's spanned tree; empty when the file has no
/// such section.
pub(crate) struct Section<'i> {
    /// Dotted name, `acquire.synthetic`.
    pub name: String,
    /// Where the section is written; `None` when it is not.
    pub span: Option<Range<usize>>,
    table: DeTable<'i>,
}

impl<'i> Section<'i> {
    /// The section at `path` of `text`. The caller has parsed the text once
    /// already (the raw tree), so a syntax error cannot happen here; if it did,
    /// the section reads as absent and the library's defaults apply.
    pub fn find(text: &'i str, path: &[&str]) -> Self {
        let name = path.join(".");
        let Ok(root) = DeTable::parse(text) else {
            return Self::absent(name);
        };
        let mut table = root.into_inner();
        let mut span = None;
        for key in path {
            match table.remove(*key).map(|v| (v.span(), v.into_inner())) {
                Some((s, DeValue::Table(t))) => {
                    span = Some(s);
                    table = t;
                }
                _ => return Self::absent(name),
            }
        }
        Self { name, span, table }
    }

    /// A section whose keys the configuration layer maps itself (other units,
    /// other names): a refusal then names one of the caller's keys.
    pub fn absent_named(name: &str) -> Self {
        Self::absent(name.to_owned())
    }

    fn absent(name: String) -> Self {
        Self {
            name,
            span: None,
            table: DeTable::default(),
        }
    }

    /// Where the file writes `key`'s value in this section, if it does (values,
    /// as every other error of the file points at them).
    pub fn key_span(&self, key: &str) -> Option<Range<usize>> {
        self.table.get(key).map(Spanned::span)
    }

    /// Moves the keys named in `keys` into a section of their own: keys the
    /// configuration layer owns (a card's wiring) beside those the library owns.
    pub fn split_off(&mut self, keys: &[&str]) -> Section<'i> {
        let mut own = DeTable::default();
        for key in keys {
            if let Some((k, v)) = self.table.remove_entry(*key) {
                own.insert(k, v);
            }
        }
        Section {
            name: self.name.clone(),
            span: self.span.clone(),
            table: own,
        }
    }

    /// The section deserialized into `T` (a library's `#[serde(default,
    /// deny_unknown_fields)]` parameter struct): keys left out take `T`'s
    /// defaults. Errors carry toml's span in the whole file.
    pub fn parse<T: Deserialize<'i>>(&self) -> Result<T, toml::de::Error> {
        let span = self.span.clone().unwrap_or(0..0);
        T::deserialize(ValueDeserializer::from(Spanned::new(
            span,
            DeValue::Table(self.table.clone()),
        )))
    }

    /// Of the keys a library names in a refusal (`"lp_pd_slope/lp_pd_offset_s"`:
    /// either), the one written last in the file and its span: the one the reader
    /// most likely just changed. `None` when none is written.
    pub fn refused_key<'n>(&self, names: &'n str) -> Option<(&'n str, Range<usize>)> {
        names
            .split('/')
            .filter_map(|n| self.key_span(n).map(|s| (n, s)))
            .max_by_key(|(_, s)| s.start)
    }
}
