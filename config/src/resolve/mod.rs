//! Raw tree → [`Settings`]: defaults, range checks and cross-field checks.
//!
//! Sections are resolved in pipeline order, so the first error reported is
//! usually the first one in the file. A cross-field error points at the later
//! of the fields involved (the one the reader most likely just changed); a
//! field left at its default has no position and is never pointed at.
//!
//! This module holds the shared readers (a number, an integer, a choice, a
//! channel, a library's refusal mapped back to its key) and `[pipeline]`; each
//! group of sections has its file: [`acquire`] (the cards), [`signal`]
//! (`[window]`, `[classify]`, `[fsm]`), [`control`] (`[control]`, `[inject]`)
//! and [`record_and_robot`].

mod acquire;
mod control;
mod record_and_robot;
mod signal;

use std::fmt::Display;
use std::ops::{Range, RangeInclusive};
use std::path::{Path, PathBuf};

use hybrot_algo::payload::{
    block_samples_for, MAX_BLOCK_SAMPLES, MAX_BLOCK_VALUES, MAX_CHANNELS, MAX_WINDOW_SAMPLES,
};
use hybrot_algo::threshold::ThresholdParams;
use hybrot_algo::ElectrodeRole;
use serde_spanned::Spanned;

use crate::library::Section;
use crate::raw::{self, Field, Int, Num};
use crate::span::error_at;
use crate::{
    Acquire, AnalogReference, BurstTrigger, CalibrationSettings, CardSettings, CircuitParameters,
    CircuitSource, Classify, ComediInput, ComediSettings, ComediTiming, Compression, ConfigError,
    Control, FrontEndSettings, Fsm, Gait, Inject, Label, LabelRotation, Level, Method, ModelKind,
    ModelMethod, Passthrough, Pipeline, Policy, PreparationParams, PublishMode, PublisherWait,
    PyloricModelSettings, Realtime, Record, RescueParams, Respawn, Robot, RobotKind, RobotSettings,
    RobotUdp, SafetyLimits, SampleEncoding, Settings, SquareParams, SquareSettings,
    SyntheticParams, SyntheticSettings, ThresholdMethod, Wait, WindowStage, CHAIN_FIFO_CEILING,
    CHAIN_LENGTH,
};
use hybrot_preparation::pyloric_model::parameters::{CURRENTS, NEURON_NAMES, SYNAPSES};
use hybrot_preparation::pyloric_model::preparation::{default_channel_signals, ChannelSignal};

type Res<T> = Result<T, ConfigError>;

const WAITS: &[(&str, Wait)] = &[("event", Wait::Event), ("spin", Wait::Spin)];
const AREFS: &[(&str, AnalogReference)] = &[
    ("ground", AnalogReference::Ground),
    ("common", AnalogReference::Common),
    ("diff", AnalogReference::Diff),
];
const U32_MAX: i128 = u32::MAX as i128;
/// Above this a CPU index cannot be put in a `cpu_set_t`.
const MAX_CPU: i128 = 1023;

/// What the settings are for: running the pipeline, or analysing a recording
/// offline (training, evaluation), where a one-electrode file may leave the
/// classifier to the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Purpose {
    Run,
    Analysis,
}

pub(crate) fn resolve(
    raw: &raw::Config,
    text: &str,
    file: &str,
    purpose: Purpose,
) -> Res<Settings> {
    let cx = Cx {
        text,
        file,
        purpose,
    };
    let pipeline = cx.pipeline(&raw.pipeline)?;
    let acquire = cx.acquire(&raw.acquire, &raw.pipeline, &pipeline)?;
    let window = cx.window(&raw.window, &raw.pipeline, &pipeline)?;
    let classify = cx.classify(&raw.classify, &raw.pipeline, &pipeline)?;
    let fsm = cx.fsm()?;
    let control = cx.control(&raw.control, &raw.pipeline, &pipeline)?;
    let inject = cx.inject(&raw.inject, &raw.control, &control)?;
    if acquire.publish == PublishMode::OnDemand && matches!(control.policy, Policy::Passthrough(_))
    {
        return Err(cx.err(
            later(&[span_of(&raw.acquire.publish), span_of(&raw.control.policy)]),
            "acquire.publish",
            "expected \"every-block\" with control.policy = \"passthrough\" (it copies every \
             sample to the output as it arrives), found \"on-demand\""
                .to_string(),
        ));
    }
    cx.chain_priorities(
        raw,
        &pipeline,
        &acquire,
        [
            window.wait,
            classify.wait,
            fsm.wait,
            control.wait,
            inject.wait,
        ],
    )?;
    let record = cx.record(&raw.record)?;
    let robot = cx.robot_stage(&raw.robot, &raw.control, &control)?;
    Ok(Settings {
        file: file.to_owned(),
        text: text.to_owned(),
        pipeline,
        acquire,
        window,
        classify,
        fsm,
        control,
        inject,
        record,
        robot,
    })
}

fn span_of<T>(f: &Field<T>) -> Option<Range<usize>> {
    f.as_ref().map(Spanned::span)
}

/// The latest of the given positions; `None` when every field involved was
/// left at its default.
fn later(spans: &[Option<Range<usize>>]) -> Option<Range<usize>> {
    spans.iter().flatten().max_by_key(|s| s.start).cloned()
}

/// Shortest decimal form, so messages show `0.5` and `10000` rather than
/// `0.5000000` or `10000.0`.
fn show(x: f64) -> String {
    format!("{x}")
}

/// `1 entry`, `3 entries`.
fn plural(n: usize, one: &str, many: &str) -> String {
    format!("{n} {}", if n == 1 { one } else { many })
}

/// A parameter of a library's struct that the file writes outside the section
/// the struct is deserialized from (see [`Cx::refused`]).
struct Elsewhere<'k> {
    param: &'k str,
    key: &'k str,
    written: Option<Range<usize>>,
}

impl<'k> Elsewhere<'k> {
    fn at(param: &'k str, key: &'k str, written: Option<Range<usize>>) -> Self {
        Self {
            param,
            key,
            written,
        }
    }
}

struct Cx<'a> {
    text: &'a str,
    file: &'a str,
    purpose: Purpose,
}

impl Cx<'_> {
    /// `pipeline.chain_fifo_priority` against the rest: the card reader must
    /// outrank every stage of the chain (its deadlines come first), and no
    /// stage of the chain may spin (a spinning SCHED_FIFO thread keeps its
    /// core from everything below it, up to the kernel's 95 % throttle).
    fn chain_priorities(
        &self,
        raw: &raw::Config,
        pipeline: &Pipeline,
        acquire: &Acquire,
        downstream_waits: [Wait; 5],
    ) -> Res<()> {
        let Some(base) = pipeline.chain_fifo_priority else {
            return Ok(());
        };
        let key = "pipeline.chain_fifo_priority";
        let top = base + (CHAIN_LENGTH - 1);
        let at = |other: Option<Range<usize>>| {
            later(&[span_of(&raw.pipeline.chain_fifo_priority), other])
        };
        match acquire.realtime.fifo_priority {
            Some(reader) if reader > top => {}
            Some(reader) => {
                return Err(self.err(
                    at(span_of(&raw.acquire.realtime.fifo_priority)),
                    key,
                    format!(
                        "expected at most {} so that the card reader \
                         (acquire.realtime.fifo_priority = {reader}) outranks the chain's last \
                         stage ({base} + {}), found {base}",
                        i16::from(reader) - i16::from(CHAIN_LENGTH),
                        CHAIN_LENGTH - 1
                    ),
                ))
            }
            None => {
                return Err(self.err(
                    at(span_of(&raw.acquire.realtime.fifo_priority)),
                    key,
                    format!(
                        "expected 0 while acquire.realtime.fifo_priority is 0 (the chain would \
                         outrank the card reader), found {base}"
                    ),
                ))
            }
        }
        let spinning = [
            (
                "acquire.publisher_wait",
                acquire.publisher_wait == PublisherWait::Spin,
                span_of(&raw.acquire.publisher_wait),
            ),
            (
                "window.wait",
                downstream_waits[0] == Wait::Spin,
                span_of(&raw.window.wait),
            ),
            (
                "classify.wait",
                downstream_waits[1] == Wait::Spin,
                span_of(&raw.classify.wait),
            ),
            // [fsm] is read apart (a library section); its spin points at the chain key.
            ("fsm.wait", downstream_waits[2] == Wait::Spin, None),
            (
                "control.wait",
                downstream_waits[3] == Wait::Spin,
                span_of(&raw.control.wait),
            ),
            (
                "inject.wait",
                downstream_waits[4] == Wait::Spin,
                span_of(&raw.inject.wait),
            ),
        ];
        if let Some((name, _, span)) = spinning.into_iter().find(|(_, spins, _)| *spins) {
            return Err(self.err(
                at(span),
                key,
                format!(
                    "expected 0 while {name} = \"spin\" (a spinning SCHED_FIFO stage starves its \
                     core), found {base}"
                ),
            ));
        }
        Ok(())
    }

    fn err(&self, span: Option<Range<usize>>, key: &str, message: impl Display) -> ConfigError {
        error_at(
            self.text,
            self.file,
            &span.unwrap_or(0..0),
            format!("{key}: {message}"),
        )
    }

    /// A toml type error or unknown key, located and named.
    fn toml(&self, e: &toml::de::Error) -> ConfigError {
        crate::span::from_toml(e, self.text, self.file)
    }

    /// A library's refusal of the parameters a [`Section`] resolved to, at the
    /// key it names: the section's own key when written, else one of `elsewhere`,
    /// else `fallback` (where the section or its card is chosen). Each entry of
    /// `elsewhere` is a parameter the file writes under another key (another
    /// section's, another unit's). Of the keys a refusal names
    /// (`"refractory_ns/duration_ns"`), the one written last is pointed at: the
    /// one the reader most likely just changed.
    fn refused(
        &self,
        section: &Section<'_>,
        e: hybrot_algo::AlgoError,
        owner: &str,
        fallback: Option<Range<usize>>,
        elsewhere: &[Elsewhere<'_>],
    ) -> ConfigError {
        let hybrot_algo::AlgoError::InvalidParameter { name, reason } = e;
        let message = format!("refused by {owner}: {reason}");
        let named = |n: &str| name.split('/').any(|p| p == n);
        if let Some((key, span)) = section.refused_key(name) {
            let message = format!("{message}; found {}", self.found(&span));
            // A value the section's key is checked against (the sample rate a
            // frequency must fit) may be the later one.
            let against = elsewhere
                .iter()
                .filter(|w| named(w.param))
                .map(|w| w.written.clone());
            let at = later(&[Some(span)].into_iter().chain(against).collect::<Vec<_>>());
            return self.err(at, &format!("{}.{key}", section.name), message);
        }
        let matching = elsewhere.iter().filter(|w| named(w.param));
        let written = matching
            .clone()
            .filter_map(|w| w.written.clone().map(|s| (w, s)))
            .max_by_key(|(_, s)| s.start);
        if let Some((w, span)) = written {
            let message = format!("{message}; found {}", self.found(&span));
            return self.err(Some(span), w.key, message);
        }
        if let Some(w) = matching.clone().next() {
            return self.err(fallback, w.key, message);
        }
        let first = name.split('/').next().unwrap_or(name);
        self.err(fallback, &format!("{}.{first}", section.name), message)
    }

    /// The value exactly as written, for "found ..." (keeps quotes on
    /// strings and the user's number formatting).
    fn found(&self, span: &Range<usize>) -> &str {
        self.text.get(span.clone()).unwrap_or("?")
    }

    fn expected<T>(&self, v: &Spanned<T>, key: &str, expected: &str) -> ConfigError {
        let span = v.span();
        let found = self.found(&span).to_owned();
        self.err(
            Some(span),
            key,
            format!("expected {expected}, found {found}"),
        )
    }

    fn num(
        &self,
        f: &Field<Num>,
        key: &str,
        default: f64,
        expected: &str,
        ok: impl Fn(f64) -> bool,
    ) -> Res<f64> {
        match f {
            None => Ok(default),
            Some(v) if v.get_ref().0.is_finite() && ok(v.get_ref().0) => Ok(v.get_ref().0),
            Some(v) => Err(self.expected(v, key, expected)),
        }
    }

    /// A number with no default: absent stays absent.
    fn optional_num(
        &self,
        f: &Field<Num>,
        key: &str,
        expected: &str,
        ok: impl Fn(f64) -> bool,
    ) -> Res<Option<f64>> {
        match f {
            None => Ok(None),
            Some(_) => self.num(f, key, 0.0, expected, ok).map(Some),
        }
    }

    /// A number stored as f32: it must also fit (toml floats are f64, and
    /// `as f32` would silently turn 1e300 into infinity).
    fn num32(
        &self,
        f: &Field<Num>,
        key: &str,
        default: f32,
        expected: &str,
        ok: impl Fn(f64) -> bool,
    ) -> Res<f32> {
        let fits = |x: f64| x.abs() <= f64::from(f32::MAX) && ok(x);
        self.num(f, key, f64::from(default), expected, fits)
            .map(|x| x as f32)
    }

    /// A threshold: `"auto"` (also when absent) or a finite number that fits an
    /// f32 (its range is the library's).
    fn level(&self, f: &Field<raw::NumOrAuto>, key: &str) -> Res<Level> {
        let Some(v) = f else {
            return Ok(Level::Auto);
        };
        match v.get_ref() {
            raw::NumOrAuto::Str(s) if s == "auto" => Ok(Level::Auto),
            raw::NumOrAuto::Num(x) if x.is_finite() && x.abs() <= f64::from(f32::MAX) => {
                Ok(Level::Fixed(*x as f32))
            }
            _ => Err(self.expected(v, key, "\"auto\" or a number (z-units)")),
        }
    }

    fn int(
        &self,
        f: &Field<Int>,
        key: &str,
        default: i128,
        range: RangeInclusive<i128>,
        expected: &str,
    ) -> Res<i128> {
        match f {
            None => Ok(default),
            Some(v) if range.contains(&v.get_ref().0) => Ok(v.get_ref().0),
            Some(v) => Err(self.expected(v, key, expected)),
        }
    }

    fn choice<T: Copy>(
        &self,
        f: &Field<String>,
        key: &str,
        default: T,
        options: &[(&str, T)],
    ) -> Res<T> {
        let Some(v) = f else { return Ok(default) };
        if let Some((_, t)) = options.iter().find(|(name, _)| name == v.get_ref()) {
            return Ok(*t);
        }
        let names: Vec<String> = options.iter().map(|(n, _)| format!("\"{n}\"")).collect();
        Err(self.expected(v, key, &format!("one of {}", names.join(", "))))
    }

    /// [`Self::choice`] among `values`, each spelt as its type's `name` method
    /// spells it (the one text form of labels, rotations, compressions, …).
    fn named<T: Copy>(
        &self,
        f: &Field<String>,
        key: &str,
        default: T,
        values: &[T],
        name: fn(T) -> &'static str,
    ) -> Res<T> {
        let options: Vec<(&str, T)> = values.iter().map(|v| (name(*v), *v)).collect();
        self.choice(f, key, default, &options)
    }

    fn wait(&self, f: &Field<String>, key: &str) -> Res<Wait> {
        self.choice(f, key, Wait::Event, WAITS)
    }

    /// An index into `pipeline.channels`.
    fn channel(
        &self,
        f: &Field<Int>,
        key: &str,
        default: usize,
        raw_channels: &Field<Vec<Spanned<String>>>,
        count: usize,
    ) -> Res<usize> {
        let v = self.int(
            f,
            key,
            default as i128,
            0..=U32_MAX,
            "a channel index (a non-negative integer)",
        )? as usize;
        if v >= count {
            return Err(self.err(
                later(&[span_of(f), span_of(raw_channels)]),
                key,
                format!(
                    "expected a channel index below {count} (pipeline.channels has {count} \
                     entries), found {v}"
                ),
            ));
        }
        Ok(v)
    }

    /// An analog output index; the card decides how many exist.
    fn output(&self, f: &Field<Int>, key: &str) -> Res<usize> {
        let v = self.int(
            f,
            key,
            0,
            0..=U32_MAX,
            "an output index (a non-negative integer)",
        )?;
        Ok(v as usize)
    }

    /// A cpu index, `None` when absent.
    fn cpu(&self, f: &Field<Int>, key: &str) -> Res<Option<usize>> {
        if f.is_none() {
            return Ok(None);
        }
        let v = self.int(f, key, 0, 0..=MAX_CPU, "a CPU index in 0..=1023")?;
        Ok(Some(v as usize))
    }

    /// A path as written in the file: relative paths are the config file's
    /// folder's, so a config and the files it names can move together.
    fn relative_to_file(&self, written: &str) -> PathBuf {
        let written = Path::new(written);
        match Path::new(self.file).parent() {
            Some(dir) if written.is_relative() => dir.join(written),
            _ => written.to_path_buf(),
        }
    }

    /// A section configuring something that is not selected: an error, since
    /// the user clearly expected it to take effect.
    fn unused_section<T>(
        &self,
        section: &Field<T>,
        key: &str,
        selector: &str,
        wanted: &str,
        selected: &str,
    ) -> Res<()> {
        match section {
            None => Ok(()),
            Some(s) => Err(self.err(
                Some(s.span()),
                key,
                format!(
                    "this section only applies when {selector} = \"{wanted}\", but {selector} \
                     is \"{selected}\"; expected no [{key}] section (remove it or set \
                     {selector} = \"{wanted}\")"
                ),
            )),
        }
    }

    fn pipeline(&self, p: &raw::Pipeline) -> Res<Pipeline> {
        let sample_rate_hz = self.num(
            &p.sample_rate_hz,
            "pipeline.sample_rate_hz",
            10_000.0,
            "a number in (0, 100000]",
            |x| x > 0.0 && x <= 100_000.0,
        )?;
        let channels = match &p.channels {
            None => vec!["extracellular".to_owned(), "intracellular".to_owned()],
            Some(list) => {
                let key = "pipeline.channels";
                let items = list.get_ref();
                if items.is_empty() || items.len() > MAX_CHANNELS {
                    return Err(self.err(
                        Some(list.span()),
                        key,
                        format!(
                            "expected a list of 1 to {MAX_CHANNELS} channel names, found {} names",
                            items.len()
                        ),
                    ));
                }
                let mut names: Vec<String> = Vec::with_capacity(items.len());
                for item in items {
                    let name = item.get_ref();
                    if name.trim().is_empty() {
                        return Err(self.expected(item, key, "a non-empty channel name"));
                    }
                    if names.contains(name) {
                        return Err(self.expected(item, key, "unique channel names"));
                    }
                    names.push(name.clone());
                }
                names
            }
        };
        let health_period_ms = self.int(
            &p.health_period_ms,
            "pipeline.health_period_ms",
            1000,
            100..=10_000,
            "an integer in 100..=10000 (milliseconds)",
        )? as u64;
        let top = i128::from(CHAIN_FIFO_CEILING - (CHAIN_LENGTH - 1));
        let chain_fifo_priority = self.int(
            &p.chain_fifo_priority,
            "pipeline.chain_fifo_priority",
            0,
            0..=top,
            &format!(
                "an integer in 0..={top} (0 = normal scheduling; the chain's last stage runs \
                 {} above it, at most {CHAIN_FIFO_CEILING})",
                CHAIN_LENGTH - 1
            ),
        )?;
        Ok(Pipeline {
            sample_rate_hz,
            channels,
            health_period_ms,
            chain_fifo_priority: (chain_fifo_priority > 0).then_some(chain_fifo_priority as u8),
        })
    }
}
