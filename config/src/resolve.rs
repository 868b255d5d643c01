//! Raw tree → [`Settings`]: defaults, range checks and cross-field checks.
//!
//! Sections are resolved in pipeline order, so the first error reported is
//! usually the first one in the file. A cross-field error points at the later
//! of the fields involved (the one the reader most likely just changed); a
//! field left at its default has no position and is never pointed at.

use std::fmt::Display;
use std::ops::{Range, RangeInclusive};
use std::path::{Path, PathBuf};

use hybrot_algo::payload::{MAX_BLOCK_SAMPLES, MAX_CHANNELS, MAX_WINDOW_SAMPLES};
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
    ModelMethod, Passthrough, Pipeline, Policy, PreparationParams, PublisherWait,
    PyloricModelSettings, Realtime, Record, RescueParams, Respawn, Robot, RobotKind, RobotSettings,
    RobotUdp, SafetyLimits, SampleEncoding, Settings, SquareParams, SquareSettings,
    SyntheticParams, SyntheticSettings, ThresholdMethod, Wait, WindowStage,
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
        Ok(Pipeline {
            sample_rate_hz,
            channels,
            health_period_ms,
        })
    }

    fn acquire(&self, a: &raw::Acquire, rp: &raw::Pipeline, p: &Pipeline) -> Res<Acquire> {
        let card = self.card(a, rp, p)?;
        let block_max_samples = self.int(
            &a.block_max_samples,
            "acquire.block_max_samples",
            MAX_BLOCK_SAMPLES as i128,
            1..=MAX_BLOCK_SAMPLES as i128,
            &format!("an integer in 1..={MAX_BLOCK_SAMPLES}"),
        )? as usize;
        let ring_capacity = self.int(
            &a.ring_capacity,
            "acquire.ring_capacity",
            65_536,
            1024..=U32_MAX,
            "an integer in 1024..=4294967295 (samples)",
        )? as usize;
        let publisher_wait = self.choice(
            &a.publisher_wait,
            "acquire.publisher_wait",
            PublisherWait::Park,
            &[("park", PublisherWait::Park), ("spin", PublisherWait::Spin)],
        )?;
        let spin_us = self.num(
            &a.spin_us,
            "acquire.spin_us",
            20.0,
            "a number >= 0 (microseconds)",
            |x| x >= 0.0,
        )?;
        let spin_ns = (spin_us * 1000.0).round() as u64;
        let period_ns = p.sample_period_ns();
        if spin_ns >= period_ns {
            return Err(self.err(
                later(&[span_of(&a.spin_us), span_of(&rp.sample_rate_hz)]),
                "acquire.spin_us",
                format!(
                    "expected a spin time shorter than the sample period ({} µs at \
                     pipeline.sample_rate_hz = {}), found {}",
                    show(period_ns as f64 / 1000.0),
                    show(p.sample_rate_hz),
                    show(spin_us)
                ),
            ));
        }
        let publish_every = self.int(
            &a.publish_every,
            "acquire.publish_every",
            1,
            1..=64,
            "an integer in 1..=64 (samples per published block)",
        )? as usize;
        if publish_every > block_max_samples {
            return Err(self.err(
                later(&[span_of(&a.publish_every), span_of(&a.block_max_samples)]),
                "acquire.publish_every",
                format!(
                    "expected at most acquire.block_max_samples ({block_max_samples}), \
                     found {publish_every}"
                ),
            ));
        }
        let fifo_priority = self.int(
            &a.realtime.fifo_priority,
            "acquire.realtime.fifo_priority",
            0,
            0..=99,
            "an integer in 0..=99 (0 = no real-time priority)",
        )?;
        let realtime = Realtime {
            fifo_priority: (fifo_priority > 0).then_some(fifo_priority as u8),
            cpu: self.cpu(&a.realtime.cpu, "acquire.realtime.cpu")?,
            lock_memory: a.realtime.lock_memory.unwrap_or(false),
        };
        let publisher_cpu = self.cpu(&a.publisher_cpu, "acquire.publisher_cpu")?;
        Ok(Acquire {
            card,
            block_max_samples,
            ring_capacity,
            publisher_wait,
            spin_ns,
            publish_every,
            realtime,
            publisher_cpu,
        })
    }

    /// `acquire.card`, in either form, and the card's own settings.
    fn card(&self, a: &raw::Acquire, rp: &raw::Pipeline, p: &Pipeline) -> Res<CardSettings> {
        const KINDS: &[(&str, Kind)] = &[
            ("synthetic", Kind::Synthetic),
            ("pyloric-model", Kind::Model),
            ("square", Kind::Square),
            ("comedi", Kind::Comedi),
        ];
        #[derive(Clone, Copy, PartialEq, Eq)]
        enum Kind {
            Synthetic,
            Model,
            Square,
            Comedi,
        }
        let name = |kind: Kind| match kind {
            Kind::Synthetic => "synthetic",
            Kind::Model => "pyloric-model",
            Kind::Square => "square",
            Kind::Comedi => "comedi",
        };
        let no_table = raw::CardTable::default();
        // `selector` is the key the user chose the card with, for messages.
        let (selector, kind, table) = match &a.card {
            None => ("acquire.card", Kind::Synthetic, &no_table),
            Some(card) => match card.get_ref() {
                raw::Card::Name(n) => {
                    let written = Some(Spanned::new(card.span(), n.clone()));
                    let kind = self.choice(&written, "acquire.card", Kind::Synthetic, KINDS)?;
                    ("acquire.card", kind, &no_table)
                }
                raw::Card::Table(t) => {
                    if t.kind.is_none() {
                        return Err(self.err(
                            Some(card.span()),
                            "acquire.card.kind",
                            "expected kind = \"synthetic\", \"pyloric-model\", \"square\" or \
                             \"comedi\" in [acquire.card], found no kind key",
                        ));
                    }
                    let kind = self.choice(&t.kind, "acquire.card.kind", Kind::Synthetic, KINDS)?;
                    ("acquire.card.kind", kind, &**t)
                }
            },
        };
        let selected = name(kind);
        if kind != Kind::Synthetic {
            self.unused_section(
                &a.synthetic,
                "acquire.synthetic",
                selector,
                "synthetic",
                selected,
            )?;
        }
        if kind != Kind::Model {
            self.unused_section(
                &a.model,
                "acquire.model",
                selector,
                "pyloric-model",
                selected,
            )?;
        }
        if kind != Kind::Square {
            self.unused_section(&a.square, "acquire.square", selector, "square", selected)?;
        }
        if kind != Kind::Comedi {
            self.comedi_keys_unused(table, selected)?;
        }
        Ok(match kind {
            Kind::Synthetic => CardSettings::Synthetic(self.synthetic(span_of(&a.card), rp, p)?),
            Kind::Model => {
                CardSettings::PyloricModel(Box::new(self.model(span_of(&a.card), rp, p)?))
            }
            Kind::Square => CardSettings::Square(self.square(rp, p)?),
            Kind::Comedi => CardSettings::Comedi(self.comedi(table, rp, p)?),
        })
    }

    /// A comedi key in an `[acquire.card]` table of another kind: an error at
    /// the first such key in the file.
    fn comedi_keys_unused(&self, t: &raw::CardTable, selected: &str) -> Res<()> {
        let keys = [
            ("device", span_of(&t.device)),
            ("library", span_of(&t.library)),
            ("timing", span_of(&t.timing)),
            ("inputs", span_of(&t.inputs)),
            ("output_range", span_of(&t.output_range)),
            ("output_aref", span_of(&t.output_aref)),
        ];
        let first = keys
            .into_iter()
            .filter_map(|(key, span)| span.map(|s| (key, s)))
            .min_by_key(|(_, s)| s.start);
        match first {
            None => Ok(()),
            Some((key, span)) => Err(self.err(
                Some(span),
                &format!("acquire.card.{key}"),
                format!(
                    "allowed only with kind = \"comedi\", but acquire.card.kind is \
                     \"{selected}\"; expected no {key} key (remove it or set kind = \"comedi\")"
                ),
            )),
        }
    }

    fn comedi(&self, t: &raw::CardTable, rp: &raw::Pipeline, p: &Pipeline) -> Res<ComediSettings> {
        let device = match &t.device {
            None => PathBuf::from("/dev/comedi0"),
            Some(d) if d.get_ref().trim().is_empty() => {
                return Err(self.expected(d, "acquire.card.device", "a non-empty device path"))
            }
            Some(d) => PathBuf::from(d.get_ref()),
        };
        let library = match &t.library {
            None => None,
            Some(l) if l.get_ref().trim().is_empty() => {
                return Err(self.expected(
                    l,
                    "acquire.card.library",
                    "a non-empty library path (or no library key: the default comedilib)",
                ))
            }
            Some(l) => Some(self.relative_to_file(l.get_ref())),
        };
        let timing = self.choice(
            &t.timing,
            "acquire.card.timing",
            ComediTiming::Hardware,
            &[
                ("hardware", ComediTiming::Hardware),
                ("software", ComediTiming::Software),
            ],
        )?;
        let output_range = self.int(
            &t.output_range,
            "acquire.card.output_range",
            0,
            0..=255,
            "a range index in 0..=255",
        )? as u32;
        let output_aref = self.choice(
            &t.output_aref,
            "acquire.card.output_aref",
            AnalogReference::Ground,
            AREFS,
        )?;
        let n = p.channels.len();
        let inputs = match &t.inputs {
            None => (0..n)
                .map(|i| ComediInput {
                    channel: i as u32,
                    range: 0,
                    aref: AnalogReference::Ground,
                })
                .collect(),
            Some(list) => {
                let items = list.get_ref();
                if items.len() != n {
                    return Err(self.err(
                        later(&[Some(list.span()), span_of(&rp.channels)]),
                        "acquire.card.inputs",
                        format!(
                            "expected one [[acquire.card.inputs]] entry per pipeline.channels \
                             entry ({n}), found {}",
                            plural(items.len(), "entry", "entries")
                        ),
                    ));
                }
                let mut inputs = Vec::with_capacity(n);
                for (i, item) in items.iter().enumerate() {
                    let input = item.get_ref();
                    let k = |name: &str| format!("acquire.card.inputs[{i}].{name}");
                    inputs.push(ComediInput {
                        channel: self.int(
                            &input.channel,
                            &k("channel"),
                            i as i128,
                            0..=65_535,
                            "a channel number in 0..=65535",
                        )? as u32,
                        range: self.int(
                            &input.range,
                            &k("range"),
                            0,
                            0..=255,
                            "a range index in 0..=255",
                        )? as u32,
                        aref: self.choice(
                            &input.aref,
                            &k("aref"),
                            AnalogReference::Ground,
                            AREFS,
                        )?,
                    });
                }
                inputs
            }
        };
        Ok(ComediSettings {
            device,
            library,
            timing,
            inputs,
            output_range,
            output_aref,
        })
    }

    /// `[acquire.synthetic]`: the card's wiring here, every other key
    /// [`SyntheticParams`]' (its defaults and its `validate`).
    fn synthetic(
        &self,
        fallback: Option<Range<usize>>,
        rp: &raw::Pipeline,
        p: &Pipeline,
    ) -> Res<SyntheticSettings> {
        let mut section = Section::find(self.text, &["acquire", "synthetic"]);
        let card: raw::SyntheticCard = section
            .split_off(raw::SyntheticCard::KEYS)
            .parse()
            .map_err(|e| self.toml(&e))?;
        let mut generator: SyntheticParams = section.parse().map_err(|e| self.toml(&e))?;
        generator.sample_rate_hz = p.sample_rate_hz;
        generator.validate().map_err(|e| {
            self.refused(
                &section,
                e,
                "the synthetic preparation",
                later(&[section.span.clone(), fallback]),
                &[Elsewhere::at(
                    "sample_rate_hz",
                    "pipeline.sample_rate_hz",
                    span_of(&rp.sample_rate_hz),
                )],
            )
        })?;
        Ok(SyntheticSettings {
            generator,
            injection_channel: self.output(
                &card.injection_channel,
                "acquire.synthetic.injection_channel",
            )?,
            publish_truth: card.publish_truth.unwrap_or(true),
        })
    }

    /// `[acquire.model]`: the card's circuit and wiring here, every other key
    /// [`PreparationParams`]' (its defaults and its `validate`).
    fn model(
        &self,
        fallback: Option<Range<usize>>,
        rp: &raw::Pipeline,
        p: &Pipeline,
    ) -> Res<PyloricModelSettings> {
        let mut section = Section::find(self.text, &["acquire", "model"]);
        let card: raw::ModelCard = section
            .split_off(raw::ModelCard::KEYS)
            .parse()
            .map_err(|e| self.toml(&e))?;
        let mut model: PreparationParams = section.parse().map_err(|e| self.toml(&e))?;
        model.sample_rate_hz = p.sample_rate_hz;
        let (circuit, circuit_source) = self.circuit(&card)?;
        model.circuit = circuit;
        model.channel_signals = self.channel_signals(&card, p)?;
        model.validate().map_err(|e| {
            let rate = span_of(&rp.sample_rate_hz);
            self.refused(
                &section,
                e,
                "the pyloric model",
                later(&[section.span.clone(), fallback]),
                &[
                    Elsewhere::at("sample_rate_hz", "pipeline.sample_rate_hz", rate.clone()),
                    Elsewhere::at("mains_hz", "pipeline.sample_rate_hz", rate),
                ],
            )
        })?;
        Ok(PyloricModelSettings {
            model,
            circuit_source,
            injection_channel: self
                .output(&card.injection_channel, "acquire.model.injection_channel")?,
            publish_truth: card.publish_truth.unwrap_or(true),
        })
    }

    /// `[acquire.model] channel_signals`: what each card channel carries, one per
    /// pipeline channel; absent, the nerve and PD's membrane on the first two.
    fn channel_signals(&self, m: &raw::ModelCard, p: &Pipeline) -> Res<Vec<ChannelSignal>> {
        let key = "acquire.model.channel_signals";
        let Some(list) = m.channel_signals.as_ref() else {
            return Ok(default_channel_signals());
        };
        let n = p.channels.len();
        let items = list.get_ref();
        if items.len() != n {
            return Err(self.err(
                Some(list.span()),
                key,
                format!(
                    "expected one signal per pipeline.channels entry ({n}), found {}",
                    items.len()
                ),
            ));
        }
        let mut signals = Vec::with_capacity(n);
        for item in items {
            let Some(s) = ChannelSignal::ALL
                .into_iter()
                .find(|s| s.name() == item.get_ref().as_str())
            else {
                return Err(self.expected(
                    item,
                    key,
                    "\"lvn\", \"pdn\", \"pd-intracellular\" or \"unused\"",
                ));
            };
            signals.push(s);
        }
        Ok(signals)
    }

    /// The model's circuit: from `parameter_file` (and `row`), from the
    /// `[acquire.model.conductances]` table, or the embedded default.
    fn circuit(&self, m: &raw::ModelCard) -> Res<(CircuitParameters, CircuitSource)> {
        if let (Some(f), Some(t)) = (&m.parameter_file, &m.conductances) {
            let (key, span) = if t.span().start > f.span().start {
                ("acquire.model.conductances", t.span())
            } else {
                ("acquire.model.parameter_file", f.span())
            };
            return Err(self.err(
                Some(span),
                key,
                "expected either parameter_file (with row) or an [acquire.model.conductances] \
                 table, found both",
            ));
        }
        if let (Some(r), None) = (&m.row, &m.parameter_file) {
            return Err(self.err(
                Some(r.span()),
                "acquire.model.row",
                "expected a parameter_file to take the row from, found a row and no \
                 parameter_file",
            ));
        }
        if let Some(f) = &m.parameter_file {
            return self.circuit_from_file(f, &m.row);
        }
        if let Some(t) = &m.conductances {
            return self.circuit_from_table(t);
        }
        Ok((CircuitParameters::default(), CircuitSource::Default))
    }

    /// A data row of a file in the published CSV format: a header line of 31
    /// column names, then one parameter set per line.
    fn circuit_from_file(
        &self,
        f: &Spanned<String>,
        row: &Field<Int>,
    ) -> Res<(CircuitParameters, CircuitSource)> {
        let key = "acquire.model.parameter_file";
        let written = f.get_ref();
        if written.trim().is_empty() {
            return Err(self.expected(f, key, "a non-empty path"));
        }
        let path = self.relative_to_file(written);
        let text = std::fs::read_to_string(&path).map_err(|e| {
            self.err(
                Some(f.span()),
                key,
                format!(
                    "expected a readable parameter file, found \"{written}\" ({}: {e})",
                    path.display()
                ),
            )
        })?;
        let mut lines = text.lines();
        let header = lines.next().unwrap_or("");
        let fields: Vec<&str> = header.split(',').collect();
        if fields.len() != 31 || fields[0].trim().parse::<f64>().is_ok() {
            let shown: String = header.chars().take(60).collect();
            return Err(self.err(
                Some(f.span()),
                key,
                format!(
                    "expected the published CSV format (a header line of 31 column names, \
                     then one parameter set of 31 numbers per line), found {} line 1: `{shown}`",
                    path.display()
                ),
            ));
        }
        let mut rows: Vec<&str> = lines.collect();
        while rows.last().is_some_and(|l| l.trim().is_empty()) {
            rows.pop();
        }
        let r = self.int(
            row,
            "acquire.model.row",
            0,
            0..=U32_MAX,
            "a row index (a non-negative integer)",
        )? as usize;
        // An error about the row points at `row`, or at the file when no row is written.
        let (row_key, row_span) = match row {
            Some(v) => ("acquire.model.row", Some(v.span())),
            None => (key, Some(f.span())),
        };
        let Some(line) = rows.get(r) else {
            return Err(self.err(
                row_span,
                row_key,
                format!(
                    "expected a row below {} ({} has {}), found row {r}",
                    rows.len(),
                    path.display(),
                    plural(rows.len(), "parameter set", "parameter sets")
                ),
            ));
        };
        let circuit = CircuitParameters::from_csv_line(line).map_err(|e| {
            self.err(
                row_span,
                row_key,
                format!(
                    "expected a valid parameter set, found {} line {} (row {r}): {e}",
                    path.display(),
                    r + 2
                ),
            )
        })?;
        Ok((circuit, CircuitSource::File { path, row: r }))
    }

    /// `[acquire.model.conductances]`: a list left out is the embedded default's.
    fn circuit_from_table(
        &self,
        t: &Spanned<raw::Conductances>,
    ) -> Res<(CircuitParameters, CircuitSource)> {
        let default = CircuitParameters::default();
        let c = t.get_ref();
        let mut values = Vec::with_capacity(31);
        let neurons = [("ab_pd", &c.ab_pd), ("lp", &c.lp), ("py", &c.py)];
        for (n, (name, field)) in neurons.into_iter().enumerate() {
            let key = format!("acquire.model.conductances.{name}");
            let Some(list) = field else {
                values.extend(default.conductances[n]);
                continue;
            };
            let items = list.get_ref();
            if items.len() != CURRENTS.len() {
                return Err(self.err(
                    Some(list.span()),
                    &key,
                    format!(
                        "expected 8 maximal conductances of {} (mS/cm²: {}), found {}",
                        NEURON_NAMES[n],
                        CURRENTS.join(", "),
                        plural(items.len(), "number", "numbers")
                    ),
                ));
            }
            for (i, item) in items.iter().enumerate() {
                let g = item.get_ref().0;
                if !(g.is_finite() && (0.0..=2000.0).contains(&g)) {
                    return Err(self.expected(
                        item,
                        &format!("{key}[{i}]"),
                        &format!("a conductance in [0, 2000] (mS/cm², {})", CURRENTS[i]),
                    ));
                }
                values.push(g);
            }
        }
        let key = "acquire.model.conductances.synapses_ln_ms";
        match &c.synapses_ln_ms {
            None => values.extend(default.synapses_ln_ms),
            Some(list) => {
                let items = list.get_ref();
                if items.len() != SYNAPSES.len() {
                    return Err(self.err(
                        Some(list.span()),
                        key,
                        format!(
                            "expected 7 synaptic conductances as natural logs of mS ({}), \
                             found {}",
                            SYNAPSES.join(", "),
                            plural(items.len(), "number", "numbers")
                        ),
                    ));
                }
                for (i, item) in items.iter().enumerate() {
                    let s = item.get_ref().0;
                    if !(s.is_finite() && s <= 0.0) {
                        return Err(self.expected(
                            item,
                            &format!("{key}[{i}]"),
                            &format!(
                                "the natural log of a conductance in mS, at most 0 ({})",
                                SYNAPSES[i]
                            ),
                        ));
                    }
                    values.push(s);
                }
            }
        }
        let circuit = CircuitParameters::from_columns(&values).map_err(|e| {
            self.err(
                Some(t.span()),
                "acquire.model.conductances",
                format!("expected a valid circuit, found: {e}"),
            )
        })?;
        Ok((circuit, CircuitSource::Table))
    }

    /// `[acquire.square]`: the card's wiring here, the wave [`SquareParams`]'.
    fn square(&self, rp: &raw::Pipeline, p: &Pipeline) -> Res<SquareSettings> {
        let mut section = Section::find(self.text, &["acquire", "square"]);
        let s: raw::SquareCard = section
            .split_off(raw::SquareCard::KEYS)
            .parse()
            .map_err(|e| self.toml(&e))?;
        let wave: SquareParams = section.parse().map_err(|e| self.toml(&e))?;
        wave.validate(p.sample_rate_hz).map_err(|e| {
            self.refused(
                &section,
                e,
                "the square wave",
                section.span.clone(),
                &[Elsewhere::at(
                    "frequency_hz",
                    "pipeline.sample_rate_hz",
                    span_of(&rp.sample_rate_hz),
                )],
            )
        })?;
        let output_channel = self.output(&s.output_channel, "acquire.square.output_channel")?;
        let key = "acquire.square.wired_input";
        if let Some(v) = &s.wired_input {
            if v.get_ref().0 == 0 {
                return Err(self.expected(
                    v,
                    key,
                    "an input other than 0 (input 0 carries the square wave)",
                ));
            }
        }
        let wired_input = self.channel(&s.wired_input, key, 1, &rp.channels, p.channels.len())?;
        Ok(SquareSettings {
            wave,
            output_channel,
            wired_input,
        })
    }

    fn window(&self, w: &raw::Window, rp: &raw::Pipeline, p: &Pipeline) -> Res<WindowStage> {
        let calibration_s = self.num(
            &w.calibration_s,
            "window.calibration_s",
            5.0,
            "a number >= 0 (seconds)",
            |x| x >= 0.0,
        )?;
        let samples = (calibration_s * p.sample_rate_hz).round();
        // 2^53: beyond that the sample count is no longer exact (and it is
        // millennia of calibration anyway).
        if !(1.0..=9_007_199_254_740_992.0).contains(&samples) {
            return Err(self.err(
                later(&[span_of(&w.calibration_s), span_of(&rp.sample_rate_hz)]),
                "window.calibration_s",
                format!(
                    "expected a duration of at least one sample (1 / pipeline.sample_rate_hz = \
                     {} s), found {}",
                    show(1.0 / p.sample_rate_hz),
                    show(calibration_s)
                ),
            ));
        }
        // The window travels in one IPC payload: the live pipeline's limit,
        // below the algorithm's own.
        let window_samples = self.int(
            &w.window_samples,
            "window.window_samples",
            200,
            0..=MAX_WINDOW_SAMPLES as i128,
            &format!("an integer of at most {MAX_WINDOW_SAMPLES} (the window payload's size)"),
        )? as usize;
        let hop_samples = self.int(
            &w.hop_samples,
            "window.hop_samples",
            100,
            0..=U32_MAX,
            "a whole number of samples",
        )? as usize;
        let window_channel = self.channel(
            &w.window_channel,
            "window.window_channel",
            0,
            &rp.channels,
            p.channels.len(),
        )?;
        let front_end = FrontEndSettings {
            sample_rate_hz: p.sample_rate_hz,
            channels: p.channels.len(),
            calibration_samples: samples as u64,
            window_samples,
            hop_samples,
            window_channel,
        };
        front_end.validate().map_err(|e| {
            let elsewhere = [
                Elsewhere::at(
                    "window_samples",
                    "window.window_samples",
                    span_of(&w.window_samples),
                ),
                Elsewhere::at("hop_samples", "window.hop_samples", span_of(&w.hop_samples)),
                Elsewhere::at(
                    "calibration_samples",
                    "window.calibration_s",
                    span_of(&w.calibration_s),
                ),
                Elsewhere::at(
                    "window_channel",
                    "window.window_channel",
                    span_of(&w.window_channel),
                ),
            ];
            self.refused(
                &Section::absent_named("window"),
                e,
                "the window stage",
                None,
                &elsewhere,
            )
        })?;
        Ok(WindowStage {
            front_end,
            wait: self.wait(&w.wait, "window.wait")?,
            cpu: self.cpu(&w.cpu, "window.cpu")?,
        })
    }

    fn classify(&self, c: &raw::Classify, rp: &raw::Pipeline, p: &Pipeline) -> Res<Classify> {
        let method = match &c.method {
            None => Method::Threshold,
            Some(m) => match m.get_ref().as_str() {
                "threshold" => Method::Threshold,
                name => {
                    let Some(kind) = ModelKind::from_name(name) else {
                        return Err(self.expected(
                            m,
                            "classify.method",
                            "\"threshold\", \"kmeans\", \"mlp\" or \"spikes\"",
                        ));
                    };
                    let Some(model) = &c.model else {
                        return Err(self.err(
                            Some(m.span()),
                            "classify.model",
                            format!(
                                "method \"{name}\" needs a model file: expected classify.model = \"PATH\" \
                                 (made by `hybrot train --classifier {name}`)"
                            ),
                        ));
                    };
                    let path = self.relative_to_file(model.get_ref());
                    if !path.is_file() {
                        return Err(self.err(
                            Some(model.span()),
                            "classify.model",
                            format!(
                                "expected an existing model file, found \"{}\" (looked for {})",
                                model.get_ref(),
                                path.display()
                            ),
                        ));
                    }
                    Method::Model(ModelMethod { kind, path })
                }
            },
        };
        let n = p.channels.len();
        // A one-electrode pipeline has no threshold classifier to offer: fine for a
        // trained sorter, and for offline analysis (where the command line picks the
        // classifier); asking for the threshold classifier later is an error there.
        let one_electrode = n < 2 && c.threshold.is_none();
        let threshold = if one_electrode
            && (matches!(method, Method::Model(_)) || self.purpose == Purpose::Analysis)
        {
            None
        } else {
            Some(self.threshold(c, rp, n, p.sample_rate_hz)?)
        };
        let electrode_roles = self.electrode_roles(c, threshold.as_ref(), n)?;
        Ok(Classify {
            method,
            threshold,
            electrode_roles,
            wait: self.wait(&c.wait, "classify.wait")?,
            cpu: self.cpu(&c.cpu, "classify.cpu")?,
        })
    }

    /// `[classify.spikes] roles`, one per channel; by default the threshold
    /// classifier's extracellular channel is an lvn and its intracellular channel
    /// PD's membrane (the thesis's setup), other channels unused.
    fn electrode_roles(
        &self,
        c: &raw::Classify,
        threshold: Option<&ThresholdMethod>,
        n: usize,
    ) -> Res<Vec<ElectrodeRole>> {
        let key = "classify.spikes.roles";
        let expectation = "\"lvn\", \"pdn\", \"pyn\", \"pd-intracellular\" or \"unused\"";
        let Some(list) = c.spikes.as_ref().and_then(|s| s.get_ref().roles.as_ref()) else {
            let mut roles = vec![ElectrodeRole::Unused; n];
            match threshold {
                Some(t) => {
                    roles[t.extracellular_channel] = ElectrodeRole::Lvn;
                    roles[t.intracellular_channel] = ElectrodeRole::PdIntracellular;
                }
                None => {
                    if let Some(r) = roles.first_mut() {
                        *r = ElectrodeRole::Lvn;
                    }
                }
            }
            return Ok(roles);
        };
        let items = list.get_ref();
        if items.len() != n {
            return Err(self.err(
                Some(list.span()),
                key,
                format!(
                    "expected one role per pipeline.channels entry ({n}), found {}",
                    items.len()
                ),
            ));
        }
        let mut roles = Vec::with_capacity(n);
        for item in items {
            let Some(r) = ElectrodeRole::from_name(item.get_ref()) else {
                return Err(self.expected(item, key, expectation));
            };
            roles.push(r);
        }
        if !roles.contains(&ElectrodeRole::Lvn) {
            return Err(self.err(
                Some(list.span()),
                key,
                "expected at least one \"lvn\" channel (the nerve whose units are sorted)",
            ));
        }
        Ok(roles)
    }

    fn threshold(
        &self,
        c: &raw::Classify,
        rp: &raw::Pipeline,
        n: usize,
        rate_hz: f64,
    ) -> Res<ThresholdMethod> {
        let default = raw::Threshold::default();
        let t = c.threshold.as_ref().map_or(&default, |t| t.get_ref());
        let k = |name: &str| format!("classify.threshold.{name}");
        let threshold_lp = self.level(&t.threshold_lp, &k("threshold_lp"))?;
        let lp_resistance = self.int(
            &t.lp_resistance_samples,
            &k("lp_resistance_samples"),
            i128::from(ThresholdParams::default().lp_resistance),
            0..=U32_MAX,
            "a whole number of samples",
        )? as u32;
        let threshold_pd = self.level(&t.threshold_pd, &k("threshold_pd"))?;
        let calibration_s = self.num(
            &t.calibration_s,
            "classify.threshold.calibration_s",
            10.0,
            "a number of seconds in 1..=600",
            |x| (1.0..=600.0).contains(&x),
        )?;
        // 1..=600 s at any valid sample rate is a usize.
        let calibration_samples = (calibration_s * rate_hz).round().max(2.0) as usize;
        let extracellular_channel = self.channel(
            &t.extracellular_channel,
            "classify.threshold.extracellular_channel",
            0,
            &rp.channels,
            n,
        )?;
        let intracellular_channel = self.channel(
            &t.intracellular_channel,
            "classify.threshold.intracellular_channel",
            1,
            &rp.channels,
            n,
        )?;
        if extracellular_channel == intracellular_channel {
            return Err(self.err(
                later(&[
                    span_of(&t.extracellular_channel),
                    span_of(&t.intracellular_channel),
                ]),
                "classify.threshold.intracellular_channel",
                format!(
                    "expected a channel different from classify.threshold.extracellular_channel, \
                     found both = {intracellular_channel}"
                ),
            ));
        }
        let calibration = CalibrationSettings {
            threshold_lp,
            threshold_pd,
            lp_resistance,
            span_samples: calibration_samples,
            sample_rate_hz: rate_hz,
        };
        calibration.validate().map_err(|e| {
            let written = [
                ("threshold_lp", "threshold_lp", span_of(&t.threshold_lp)),
                ("threshold_pd", "threshold_pd", span_of(&t.threshold_pd)),
                (
                    "lp_resistance",
                    "lp_resistance_samples",
                    span_of(&t.lp_resistance_samples),
                ),
                ("span_samples", "calibration_s", span_of(&t.calibration_s)),
            ];
            let keys: Vec<String> = written.iter().map(|(_, key, _)| k(key)).collect();
            let elsewhere: Vec<Elsewhere<'_>> = written
                .iter()
                .zip(&keys)
                .map(|((param, _, span), key)| Elsewhere::at(param, key, span.clone()))
                .collect();
            self.refused(
                &Section::absent_named("classify.threshold"),
                e,
                "the threshold calibration",
                span_of(&c.threshold),
                &elsewhere,
            )
        })?;
        Ok(ThresholdMethod {
            calibration,
            extracellular_channel,
            intracellular_channel,
        })
    }

    /// `[fsm]`: the stage's `wait` and `cpu` here, the rest [`FsmParams`]'.
    fn fsm(&self) -> Res<Fsm> {
        let mut section = Section::find(self.text, &["fsm"]);
        let stage: raw::FsmStage = section
            .split_off(raw::FsmStage::KEYS)
            .parse()
            .map_err(|e| self.toml(&e))?;
        Ok(Fsm {
            params: section.parse().map_err(|e| self.toml(&e))?,
            wait: self.wait(&stage.wait, "fsm.wait")?,
            cpu: self.cpu(&stage.cpu, "fsm.cpu")?,
        })
    }

    fn control(&self, c: &raw::Control, rp: &raw::Pipeline, p: &Pipeline) -> Res<Control> {
        #[derive(Clone, Copy)]
        enum Kind {
            None,
            Burst,
            Pass,
            Rescue,
        }
        let kind = self.choice(
            &c.policy,
            "control.policy",
            Kind::None,
            &[
                ("none", Kind::None),
                ("burst-triggered", Kind::Burst),
                ("passthrough", Kind::Pass),
                ("robot-rescue", Kind::Rescue),
            ],
        )?;
        let selected = match kind {
            Kind::None => "none",
            Kind::Burst => "burst-triggered",
            Kind::Pass => "passthrough",
            Kind::Rescue => "robot-rescue",
        };
        if !matches!(kind, Kind::Burst) {
            self.unused_section(
                &c.burst_triggered,
                "control.burst_triggered",
                "control.policy",
                "burst-triggered",
                selected,
            )?;
        }
        if !matches!(kind, Kind::Pass) {
            self.unused_section(
                &c.passthrough,
                "control.passthrough",
                "control.policy",
                "passthrough",
                selected,
            )?;
        }
        if !matches!(kind, Kind::Rescue) {
            self.unused_section(
                &c.robot_rescue,
                "control.robot_rescue",
                "control.policy",
                "robot-rescue",
                selected,
            )?;
        }
        let robot = self.robot(&c.robot)?;
        let policy = match kind {
            Kind::None => Policy::None,
            Kind::Rescue => {
                if !robot.enabled {
                    return Err(self.err(
                        span_of(&c.policy),
                        "control.robot.enabled",
                        "control.policy = \"robot-rescue\" acts on the robot's hip angle, so \
                         it needs the robot: expected control.robot.enabled = true, found false",
                    ));
                }
                Policy::RobotRescue(self.robot_rescue(c)?)
            }
            Kind::Burst => Policy::BurstTriggered(self.burst_triggered(c)?),
            Kind::Pass => {
                let default = raw::Passthrough::default();
                let t = c.passthrough.as_ref().map_or(&default, |t| t.get_ref());
                Policy::Passthrough(Passthrough {
                    input_channel: self.channel(
                        &t.input_channel,
                        "control.passthrough.input_channel",
                        0,
                        &rp.channels,
                        p.channels.len(),
                    )?,
                })
            }
        };
        Ok(Control {
            policy,
            robot,
            heartbeat_ms: self.int(
                &c.heartbeat_ms,
                "control.heartbeat_ms",
                100,
                10..=10_000,
                "an integer in 10..=10000 (milliseconds)",
            )? as u64,
            wait: self.wait(&c.wait, "control.wait")?,
            cpu: self.cpu(&c.cpu, "control.cpu")?,
        })
    }

    /// `[control.burst_triggered]` as [`BurstTrigger`] (its `Default`, its
    /// `validate`): the file gives milliseconds.
    fn burst_triggered(&self, c: &raw::Control) -> Res<BurstTrigger> {
        let default = raw::BurstTriggered::default();
        let b = c.burst_triggered.as_ref().map_or(&default, |b| b.get_ref());
        let k = |name: &str| format!("control.burst_triggered.{name}");
        let d = BurstTrigger::default();
        let any = |_: f64| true;
        let ms = |f: &Field<Num>, name: &str, default_ns: u64| -> Res<u64> {
            let ms = self.num(
                f,
                &k(name),
                default_ns as f64 / 1e6,
                "a number >= 0 (milliseconds)",
                |x| x >= 0.0,
            )?;
            Ok((ms * 1e6).round() as u64)
        };
        let trigger = BurstTrigger {
            neuron: self.named(
                &b.neuron,
                &k("neuron"),
                d.neuron,
                &Label::NEURONS,
                Label::name,
            )?,
            current_na: self.num32(
                &b.current_na,
                &k("current_na"),
                d.current_na,
                "a finite number (nA)",
                any,
            )?,
            duration_ns: ms(&b.duration_ms, "duration_ms", d.duration_ns)?,
            delay_ns: ms(&b.delay_ms, "delay_ms", d.delay_ns)?,
        };
        trigger.validate().map_err(|e| {
            let keys = [
                Elsewhere::at(
                    "neuron",
                    "control.burst_triggered.neuron",
                    span_of(&b.neuron),
                ),
                Elsewhere::at(
                    "current_na",
                    "control.burst_triggered.current_na",
                    span_of(&b.current_na),
                ),
                Elsewhere::at(
                    "duration_ns",
                    "control.burst_triggered.duration_ms",
                    span_of(&b.duration_ms),
                ),
            ];
            self.refused(
                &Section::absent_named("control.burst_triggered"),
                e,
                "the burst trigger",
                None,
                &keys,
            )
        })?;
        Ok(trigger)
    }

    /// `[control.robot_rescue]` as [`RescueParams`] (its `Default`, its
    /// `validate`): the file gives degrees and milliseconds.
    fn robot_rescue(&self, c: &raw::Control) -> Res<RescueParams> {
        let default = raw::RobotRescue::default();
        let r = c.robot_rescue.as_ref().map_or(&default, |r| r.get_ref());
        let k = |name: &str| format!("control.robot_rescue.{name}");
        let d = RescueParams::default();
        let any = |_: f64| true;
        let ns = |ms: f64| (ms * 1e6).round().max(0.0) as u64;
        let params = RescueParams {
            threshold_rad: self
                .num(
                    &r.threshold_deg,
                    &k("threshold_deg"),
                    d.threshold_rad.to_degrees(),
                    "a number (degrees)",
                    any,
                )?
                .to_radians(),
            current_na: self.num32(
                &r.current_na,
                &k("current_na"),
                d.current_na,
                "a number (nA)",
                any,
            )?,
            duration_ns: ns(self.num(
                &r.duration_ms,
                &k("duration_ms"),
                d.duration_ns as f64 / 1e6,
                "a number (milliseconds)",
                any,
            )?),
            refractory_ns: ns(self.num(
                &r.refractory_ms,
                &k("refractory_ms"),
                d.refractory_ns as f64 / 1e6,
                "a number (milliseconds)",
                any,
            )?),
        };
        params.validate().map_err(|e| {
            let keys = [
                Elsewhere::at(
                    "threshold_rad",
                    "control.robot_rescue.threshold_deg",
                    span_of(&r.threshold_deg),
                ),
                Elsewhere::at(
                    "current_na",
                    "control.robot_rescue.current_na",
                    span_of(&r.current_na),
                ),
                Elsewhere::at(
                    "duration_ns",
                    "control.robot_rescue.duration_ms",
                    span_of(&r.duration_ms),
                ),
                Elsewhere::at(
                    "refractory_ns",
                    "control.robot_rescue.refractory_ms",
                    span_of(&r.refractory_ms),
                ),
            ];
            self.refused(
                &Section::absent_named("control.robot_rescue"),
                e,
                "the rescue trigger",
                None,
                &keys,
            )
        })?;
        Ok(params)
    }

    fn robot(&self, r: &raw::Robot) -> Res<Robot> {
        let k = |name: &str| format!("control.robot.{name}");
        Ok(Robot {
            gait: self.gait(r)?,
            enabled: r.enabled.unwrap_or(true),
            rate_hz: self.num(
                &r.rate_hz,
                &k("rate_hz"),
                100.0,
                "a number in [1, 1000] (Hz)",
                |x| (1.0..=1000.0).contains(&x),
            )?,
            calibration_cycles: self.int(
                &r.calibration_cycles,
                &k("calibration_cycles"),
                10,
                1..=10_000,
                "an integer in 1..=10000 (cycles)",
            )? as u32,
            label_rotation: self.named(
                &r.label_rotation,
                &k("label_rotation"),
                LabelRotation::None,
                &LabelRotation::ALL,
                LabelRotation::name,
            )?,
        })
    }

    /// The genome keys as [`Gait`] (its kinematic seed the defaults, its
    /// `validate` the ranges); the file gives degrees.
    fn gait(&self, r: &raw::Robot) -> Res<Gait> {
        let k = |name: &str| format!("control.robot.{name}");
        let seed = Gait::kinematic_seed();
        let any = |_: f64| true;
        let deg = |f: &Field<Num>, name: &str, default_rad: f64| -> Res<f64> {
            Ok(self
                .num(
                    f,
                    &k(name),
                    default_rad.to_degrees(),
                    "a number (degrees)",
                    any,
                )?
                .to_radians())
        };
        let gait = Gait {
            hip_frequency_hz: self.num(
                &r.hip_frequency_hz,
                &k("hip_frequency_hz"),
                seed.hip_frequency_hz,
                "a number (Hz)",
                any,
            )?,
            hip_amplitude_rad: deg(
                &r.hip_amplitude_deg,
                "hip_amplitude_deg",
                seed.hip_amplitude_rad,
            )?,
            knees_amplitude_rad: deg(
                &r.knees_amplitude_deg,
                "knees_amplitude_deg",
                seed.knees_amplitude_rad,
            )?,
            phase_knee1_rad: deg(&r.phase_knee1_deg, "phase_knee1_deg", seed.phase_knee1_rad)?,
            phase_knee2_rad: deg(&r.phase_knee2_deg, "phase_knee2_deg", seed.phase_knee2_rad)?,
        };
        gait.validate().map_err(|e| {
            let keys = [
                Elsewhere::at(
                    "hip_frequency_hz",
                    "control.robot.hip_frequency_hz",
                    span_of(&r.hip_frequency_hz),
                ),
                Elsewhere::at(
                    "hip_amplitude_rad",
                    "control.robot.hip_amplitude_deg",
                    span_of(&r.hip_amplitude_deg),
                ),
                Elsewhere::at(
                    "knees_amplitude_rad",
                    "control.robot.knees_amplitude_deg",
                    span_of(&r.knees_amplitude_deg),
                ),
                Elsewhere::at(
                    "phase_knee1_rad",
                    "control.robot.phase_knee1_deg",
                    span_of(&r.phase_knee1_deg),
                ),
                Elsewhere::at(
                    "phase_knee2_rad",
                    "control.robot.phase_knee2_deg",
                    span_of(&r.phase_knee2_deg),
                ),
            ];
            self.refused(
                &Section::absent_named("control.robot"),
                e,
                "the gait genome",
                None,
                &keys,
            )
        })?;
        Ok(gait)
    }

    fn inject(&self, i: &raw::Inject, rc: &raw::Control, c: &Control) -> Res<Inject> {
        let positive = |x: f64| x > 0.0;
        let inject = Inject {
            output_channel: self.output(&i.output_channel, "inject.output_channel")?,
            amplifier_na_per_volt: self.num32(
                &i.amplifier_na_per_volt,
                "inject.amplifier_na_per_volt",
                10.0,
                "a number > 0 (nA per volt)",
                positive,
            )?,
            limits: self.safety_limits(i)?,
            wait: self.wait(&i.wait, "inject.wait")?,
            cpu: self.cpu(&i.cpu, "inject.cpu")?,
        };
        // Control sends a heartbeat at least every heartbeat_ms; a watchdog
        // that is not longer would cut off a healthy controller. Passthrough
        // streams every sample, so it needs no heartbeat margin.
        let passthrough = matches!(c.policy, Policy::Passthrough(_));
        if !passthrough && inject.limits.watchdog_ns <= c.heartbeat_ms.saturating_mul(1_000_000) {
            return Err(self.err(
                later(&[span_of(&i.watchdog_ms), span_of(&rc.heartbeat_ms)]),
                "inject.watchdog_ms",
                format!(
                    "expected more than control.heartbeat_ms = {} (the watchdog would trip \
                     between heartbeats), found {}",
                    c.heartbeat_ms,
                    show(inject.limits.watchdog_ns as f64 / 1e6)
                ),
            ));
        }
        Ok(inject)
    }

    /// `inject`'s limits as [`SafetyLimits`], whose `Default` and `validate` (the
    /// hard ceilings) are the only ones: the file gives milliseconds, the
    /// limits hold nanoseconds; the duty window is the limits' own.
    fn safety_limits(&self, i: &raw::Inject) -> Res<SafetyLimits> {
        let d = SafetyLimits::default();
        let any = |_: f64| true;
        let ns = |ms: f64| (ms * 1e6).round().max(0.0) as u64;
        let limits = SafetyLimits {
            max_current_na: self.num32(
                &i.max_current_na,
                "inject.max_current_na",
                d.max_current_na,
                "a number (nA)",
                any,
            )?,
            max_pulse_ns: ns(self.num(
                &i.max_pulse_ms,
                "inject.max_pulse_ms",
                d.max_pulse_ns as f64 / 1e6,
                "a number (milliseconds)",
                any,
            )?),
            max_duty: self.num(&i.max_duty, "inject.max_duty", d.max_duty, "a number", any)?,
            watchdog_ns: ns(self.num(
                &i.watchdog_ms,
                "inject.watchdog_ms",
                d.watchdog_ns as f64 / 1e6,
                "a number (milliseconds)",
                any,
            )?),
            ..d
        };
        limits.validate().map_err(|e| {
            let keys = [
                Elsewhere::at(
                    "max_current_na",
                    "inject.max_current_na",
                    span_of(&i.max_current_na),
                ),
                Elsewhere::at(
                    "max_pulse_ns",
                    "inject.max_pulse_ms",
                    span_of(&i.max_pulse_ms),
                ),
                Elsewhere::at("max_duty", "inject.max_duty", span_of(&i.max_duty)),
                Elsewhere::at("watchdog_ns", "inject.watchdog_ms", span_of(&i.watchdog_ms)),
            ];
            self.refused(
                &Section::absent_named("inject"),
                e,
                "the safety limits",
                None,
                &keys,
            )
        })?;
        Ok(limits)
    }

    fn record(&self, r: &raw::Record) -> Res<Record> {
        Ok(Record {
            chunk_duration_ms: self.int(
                &r.chunk_duration_ms,
                "record.chunk_duration_ms",
                500,
                10..=1000,
                "an integer in 10..=1000 (milliseconds)",
            )? as u64,
            compression: self.named(
                &r.compression,
                "record.compression",
                Compression::Zstd,
                &Compression::ALL,
                Compression::name,
            )?,
            sample_encoding: self.named(
                &r.sample_encoding,
                "record.sample_encoding",
                SampleEncoding::Cdr,
                &SampleEncoding::ALL,
                SampleEncoding::name,
            )?,
            cpu: self.cpu(&r.cpu, "record.cpu")?,
        })
    }
    fn robot_stage(
        &self,
        r: &raw::RobotStage,
        rc: &raw::Control,
        c: &Control,
    ) -> Res<RobotSettings> {
        #[derive(Clone, Copy, PartialEq)]
        enum Kind {
            None,
            Sim,
            Udp,
        }
        let kind = self.choice(
            &r.kind,
            "robot.kind",
            Kind::None,
            &[("none", Kind::None), ("sim", Kind::Sim), ("udp", Kind::Udp)],
        )?;
        let selected = match kind {
            Kind::None => "none",
            Kind::Sim => "sim",
            Kind::Udp => "udp",
        };
        if kind != Kind::Udp {
            self.unused_section(&r.udp, "robot.udp", "robot.kind", "udp", selected)?;
        }
        // Keys of the simulation only: written for another kind they would do nothing.
        if kind != Kind::Sim {
            for (span, key) in [
                (span_of(&r.respawn), "robot.respawn"),
                (span_of(&r.pid_rescue), "robot.pid_rescue"),
                (span_of(&r.seed), "robot.seed"),
            ] {
                if let Some(span) = span {
                    return Err(self.err(
                        Some(span),
                        key,
                        format!(
                            "applies only when robot.kind = \"sim\", but robot.kind is \
                             \"{selected}\"; remove it or set robot.kind = \"sim\""
                        ),
                    ));
                }
            }
        }
        // Both kinds follow the control stage's output (joints) or the FSM's
        // events, and passthrough runs neither stage.
        if kind != Kind::None && matches!(c.policy, Policy::Passthrough(_)) {
            return Err(self.err(
                later(&[span_of(&r.kind), span_of(&rc.policy)]),
                "robot.kind",
                format!(
                    "robot.kind = \"{selected}\" needs the fsm and control stages, which \
                     control.policy = \"passthrough\" does not run; expected robot.kind = \"none\""
                ),
            ));
        }
        if kind == Kind::Sim && !c.robot.enabled {
            return Err(self.err(
                span_of(&r.kind),
                "robot.kind",
                "robot.kind = \"sim\" walks on /control/joints, which control.robot.enabled \
                 = false turns off; expected control.robot.enabled = true (or robot.kind = \"none\")",
            ));
        }
        let kind = match kind {
            Kind::None => RobotKind::None,
            Kind::Sim => RobotKind::Sim,
            Kind::Udp => RobotKind::Udp(self.robot_udp(&r.udp, span_of(&r.kind))?),
        };
        Ok(RobotSettings {
            kind,
            respawn: self.named(
                &r.respawn,
                "robot.respawn",
                Respawn::Each,
                &Respawn::ALL,
                Respawn::name,
            )?,
            pid_rescue: r.pid_rescue.as_ref().is_some_and(|v| *v.get_ref()),
            publish_hz: self.num(
                &r.publish_hz,
                "robot.publish_hz",
                60.0,
                "a number in [50, 1000] (Hz)",
                |x| (50.0..=1000.0).contains(&x),
            )?,
            seed: self.int(
                &r.seed,
                "robot.seed",
                1,
                0..=i128::from(u64::MAX),
                "a non-negative integer",
            )? as u64,
            cpu: self.cpu(&r.cpu, "robot.cpu")?,
        })
    }

    fn robot_udp(&self, u: &Field<raw::RobotUdp>, kind: Option<Range<usize>>) -> Res<RobotUdp> {
        let Some(section) = u else {
            return Err(self.err(
                kind,
                "robot.udp",
                "robot.kind = \"udp\" needs a [robot.udp] section with address and listen_port",
            ));
        };
        let t = section.get_ref();
        let port_of = |f: &Field<Int>, key: &str| -> Res<Option<u16>> {
            if f.is_none() {
                return Ok(None);
            }
            Ok(Some(
                self.int(f, key, 0, 1..=65_535, "a UDP port in 1..=65535")? as u16,
            ))
        };
        let Some(address) = &t.address else {
            return Err(self.err(
                Some(section.span()),
                "robot.udp.address",
                "missing: expected the robot's \"IP:port\" (or a host with robot.udp.port)",
            ));
        };
        let written = address.get_ref().trim();
        let given_port = port_of(&t.port, "robot.udp.port")?;
        // "IP:port" (IPv6 as "[::1]:port") or "host:port" carries its port; a bare
        // IP address or host name takes robot.udp.port.
        let host_name = |h: &str| {
            !h.is_empty()
                && h.chars()
                    .all(|ch| ch.is_ascii_alphanumeric() || matches!(ch, '.' | '-'))
        };
        let with_port = match written.parse::<std::net::SocketAddr>() {
            Ok(sa) => Some((sa.ip().to_string(), sa.port())),
            Err(_) => written
                .rsplit_once(':')
                .filter(|(h, _)| host_name(h))
                .and_then(|(h, p)| Some((h.to_owned(), p.parse::<u16>().ok()?))),
        };
        let (host, port) = match with_port {
            Some((host, p)) => {
                if let Some(extra) = &t.port {
                    return Err(self.err(
                        Some(extra.span()),
                        "robot.udp.port",
                        format!(
                            "robot.udp.address {} already names port {p}; expected one of the two",
                            self.found(&address.span()),
                        ),
                    ));
                }
                if p == 0 {
                    return Err(self.expected(address, "robot.udp.address", "a port in 1..=65535"));
                }
                (host, p)
            }
            None => {
                if written.parse::<std::net::IpAddr>().is_err() && !host_name(written) {
                    return Err(self.expected(
                        address,
                        "robot.udp.address",
                        "\"IP:port\", an IP address or a host name",
                    ));
                }
                let Some(p) = given_port else {
                    return Err(self.err(
                        Some(address.span()),
                        "robot.udp.address",
                        format!(
                            "{} names no port; expected \"IP:port\" or robot.udp.port",
                            self.found(&address.span())
                        ),
                    ));
                };
                (written.to_owned(), p)
            }
        };
        let Some(listen_port) = port_of(&t.listen_port, "robot.udp.listen_port")? else {
            return Err(self.err(
                Some(section.span()),
                "robot.udp.listen_port",
                "missing: expected the local UDP port the robot sends its state to",
            ));
        };
        Ok(RobotUdp {
            host,
            port,
            listen_port,
        })
    }
}
