//! The configuration file exactly as written.
//!
//! Every field is optional so that an empty file is a valid configuration,
//! and every section rejects unknown keys so that a typo is an error rather
//! than a silently ignored setting. Values are wrapped in [`Spanned`] so that
//! the resolver can point at them; numbers use [`Num`] and [`Int`] so that a
//! type error says "expected a number" instead of naming a Rust type.

use std::fmt;

use std::marker::PhantomData;

use serde::de::value::MapAccessDeserializer;
use serde::de::{self, Deserializer, MapAccess, SeqAccess, Visitor};
use serde::Deserialize;
use serde_spanned::Spanned;

/// An optional value that remembers where it was written.
pub type Field<T> = Option<Spanned<T>>;

/// A TOML integer or float.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Num(pub f64);

impl<'de> Deserialize<'de> for Num {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl Visitor<'_> for V {
            type Value = Num;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("a number")
            }
            fn visit_f64<E: de::Error>(self, v: f64) -> Result<Num, E> {
                Ok(Num(v))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<Num, E> {
                Ok(Num(v as f64))
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<Num, E> {
                Ok(Num(v as f64))
            }
        }
        d.deserialize_any(V)
    }
}

/// A TOML number or a string (the resolver accepts only `"auto"`; any other
/// string is kept so that its error can point at it).
#[derive(Debug, Clone, PartialEq)]
pub enum NumOrAuto {
    Num(f64),
    Str(String),
}

impl<'de> Deserialize<'de> for NumOrAuto {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl Visitor<'_> for V {
            type Value = NumOrAuto;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("a number or \"auto\"")
            }
            fn visit_f64<E: de::Error>(self, v: f64) -> Result<NumOrAuto, E> {
                Ok(NumOrAuto::Num(v))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<NumOrAuto, E> {
                Ok(NumOrAuto::Num(v as f64))
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<NumOrAuto, E> {
                Ok(NumOrAuto::Num(v as f64))
            }
            fn visit_str<E: de::Error>(self, v: &str) -> Result<NumOrAuto, E> {
                Ok(NumOrAuto::Str(v.to_owned()))
            }
        }
        d.deserialize_any(V)
    }
}

/// A TOML integer. Held as i128 so that both signed values and the full u64
/// range reach the resolver, which then gives one uniform range message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Int(pub i128);

impl<'de> Deserialize<'de> for Int {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl Visitor<'_> for V {
            type Value = Int;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("an integer")
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<Int, E> {
                Ok(Int(i128::from(v)))
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<Int, E> {
                Ok(Int(i128::from(v)))
            }
        }
        d.deserialize_any(V)
    }
}

/// Accepts only a TOML table. serde's derived structs also accept a
/// sequence (fields by position), which would turn `[[acquire]]` into the
/// baffling "invalid type: map, expected a string"; this says "expected a
/// table" instead.
struct Table<T>(T);

impl<'de, T: Deserialize<'de>> Deserialize<'de> for Table<T> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V<T>(PhantomData<T>);
        impl<'de, T: Deserialize<'de>> Visitor<'de> for V<T> {
            type Value = Table<T>;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("a table")
            }
            fn visit_map<A: MapAccess<'de>>(self, map: A) -> Result<Table<T>, A::Error> {
                T::deserialize(MapAccessDeserializer::new(map)).map(Table)
            }
        }
        d.deserialize_map(V(PhantomData))
    }
}

fn table<'de, D: Deserializer<'de>, T: Deserialize<'de>>(d: D) -> Result<T, D::Error> {
    Table::deserialize(d).map(|t| t.0)
}

fn spanned_table<'de, D: Deserializer<'de>, T: Deserialize<'de>>(
    d: D,
) -> Result<Field<T>, D::Error> {
    let t = Spanned::<Table<T>>::deserialize(d)?;
    Ok(Some(Spanned::new(t.span(), t.into_inner().0)))
}

/// Accepts only a TOML array of tables (`[[a.b]]` or `b = [{...}, ...]`),
/// each element keeping its span: "expected an array of tables" rather than
/// serde's "expected a sequence", and "expected a table" for a bad element.
struct Tables<T>(Vec<Spanned<T>>);

impl<'de, T: Deserialize<'de>> Deserialize<'de> for Tables<T> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V<T>(PhantomData<T>);
        impl<'de, T: Deserialize<'de>> Visitor<'de> for V<T> {
            type Value = Tables<T>;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("an array of tables")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Tables<T>, A::Error> {
                let mut items = Vec::new();
                while let Some(t) = seq.next_element::<Spanned<Table<T>>>()? {
                    items.push(Spanned::new(t.span(), t.into_inner().0));
                }
                Ok(Tables(items))
            }
        }
        d.deserialize_seq(V(PhantomData))
    }
}

fn spanned_tables<'de, D: Deserializer<'de>, T: Deserialize<'de>>(
    d: D,
) -> Result<Field<Vec<Spanned<T>>>, D::Error> {
    let t = Spanned::<Tables<T>>::deserialize(d)?;
    Ok(Some(Spanned::new(t.span(), t.into_inner().0)))
}

#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    #[serde(deserialize_with = "table")]
    pub pipeline: Pipeline,
    #[serde(deserialize_with = "table")]
    pub acquire: Acquire,
    #[serde(deserialize_with = "table")]
    pub window: Window,
    #[serde(deserialize_with = "table")]
    pub classify: Classify,
    #[serde(deserialize_with = "table")]
    pub fsm: LibrarySection,
    #[serde(deserialize_with = "table")]
    pub control: Control,
    #[serde(deserialize_with = "table")]
    pub inject: Inject,
    #[serde(deserialize_with = "table")]
    pub record: Record,
    #[serde(deserialize_with = "table")]
    pub robot: RobotStage,
}

#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Pipeline {
    pub sample_rate_hz: Field<Num>,
    pub channels: Field<Vec<Spanned<String>>>,
    pub health_period_ms: Field<Int>,
    pub chain_fifo_priority: Field<Int>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Acquire {
    pub card: Field<Card>,
    #[serde(deserialize_with = "spanned_table")]
    pub synthetic: Field<LibrarySection>,
    #[serde(deserialize_with = "spanned_table")]
    pub square: Field<LibrarySection>,
    #[serde(deserialize_with = "spanned_table")]
    pub model: Field<LibrarySection>,
    pub block_max_samples: Field<Int>,
    pub ring_capacity: Field<Int>,
    pub publisher_wait: Field<String>,
    pub spin_us: Field<Num>,
    pub publish_every: Field<Int>,
    pub publish: Field<String>,
    #[serde(deserialize_with = "table")]
    pub realtime: Realtime,
    pub publisher_cpu: Field<Int>,
    pub converter_bits: Field<Int>,
    pub converter_range_v: Field<Num>,
}

/// `acquire.card`: either a card name (`card = "square"`, every card setting
/// at its default or in `[acquire.synthetic]` / `[acquire.square]` /
/// `[acquire.model]`) or an
/// `[acquire.card]` table whose `kind` names the card.
///
/// Not a `#[serde(untagged)]` enum: serde buffers an untagged value before
/// trying the variants, which loses the spans of the fields inside the table
/// (and turns every error in it into "did not match any variant"). This
/// dispatches on the TOML value's type instead, so the table is deserialized
/// straight from the document, spans and unknown-key errors included.
#[derive(Debug)]
pub enum Card {
    /// `card = "NAME"`.
    Name(String),
    /// `[acquire.card]` or `card = { kind = "NAME", ... }` (boxed: it is far
    /// larger than a name).
    Table(Box<CardTable>),
}

impl<'de> Deserialize<'de> for Card {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Card;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("a card name or an [acquire.card] table")
            }
            fn visit_str<E: de::Error>(self, v: &str) -> Result<Card, E> {
                Ok(Card::Name(v.to_owned()))
            }
            fn visit_string<E: de::Error>(self, v: String) -> Result<Card, E> {
                Ok(Card::Name(v))
            }
            fn visit_map<A: MapAccess<'de>>(self, map: A) -> Result<Card, A::Error> {
                CardTable::deserialize(MapAccessDeserializer::new(map))
                    .map(|t| Card::Table(Box::new(t)))
            }
        }
        d.deserialize_any(V)
    }
}

/// `[acquire.card]`. Every key but `kind` belongs to the comedi card.
#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CardTable {
    pub kind: Field<String>,
    pub device: Field<String>,
    pub library: Field<String>,
    pub timing: Field<String>,
    #[serde(deserialize_with = "spanned_tables")]
    pub inputs: Field<Vec<Spanned<CardInput>>>,
    pub output_range: Field<Int>,
    pub output_aref: Field<String>,
}

/// One `[[acquire.card.inputs]]` entry.
#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CardInput {
    pub channel: Field<Int>,
    pub range: Field<Int>,
    pub aref: Field<String>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Realtime {
    pub fifo_priority: Field<Int>,
    pub cpu: Field<Int>,
    pub lock_memory: Option<bool>,
}

/// A section whose keys a library's parameter type defines (`[acquire.synthetic]`
/// is `hybrot_preparation::synthetic::SyntheticParams` plus the card's wiring): the raw
/// tree only notes that it is a table and where; the resolver deserializes its
/// text into the library's type (see `library`), so its keys are not listed here.
#[derive(Debug, Default)]
pub struct LibrarySection;

impl<'de> Deserialize<'de> for LibrarySection {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        de::IgnoredAny::deserialize(d).map(|_| LibrarySection)
    }
}

/// The synthetic card's own keys in `[acquire.synthetic]` (the rest are the
/// generator's, `SyntheticParams`).
#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SyntheticCard {
    pub injection_channel: Field<Int>,
    pub publish_truth: Option<bool>,
}

impl SyntheticCard {
    pub const KEYS: &'static [&'static str] = &["injection_channel", "publish_truth"];
}

/// The pyloric-model card's own keys in `[acquire.model]`: its circuit and its
/// wiring (the rest are the model's, `PreparationParams`').
#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ModelCard {
    pub parameter_file: Field<String>,
    pub row: Field<Int>,
    #[serde(deserialize_with = "spanned_table")]
    pub conductances: Field<Conductances>,
    pub injection_channel: Field<Int>,
    pub channel_signals: Field<Vec<Spanned<String>>>,
    pub publish_truth: Option<bool>,
}

impl ModelCard {
    pub const KEYS: &'static [&'static str] = &[
        "parameter_file",
        "row",
        "conductances",
        "injection_channel",
        "channel_signals",
        "publish_truth",
    ];
}

/// `[acquire.model.conductances]`: one circuit written out. Each list element
/// keeps its span, so an error points at the offending number.
#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Conductances {
    pub ab_pd: Field<Vec<Spanned<Num>>>,
    pub lp: Field<Vec<Spanned<Num>>>,
    pub py: Field<Vec<Spanned<Num>>>,
    pub synapses_ln_ms: Field<Vec<Spanned<Num>>>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SquareCard {
    pub output_channel: Field<Int>,
    pub wired_input: Field<Int>,
}

impl SquareCard {
    /// The square card's own keys in `[acquire.square]`; the rest are
    /// `hybrot_preparation::square::SquareParams`'.
    pub const KEYS: &'static [&'static str] = &["output_channel", "wired_input"];
}

#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Window {
    pub calibration_s: Field<Num>,
    pub window_samples: Field<Int>,
    pub hop_samples: Field<Int>,
    pub window_channel: Field<Int>,
    pub wait: Field<String>,
    pub cpu: Field<Int>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Classify {
    pub method: Field<String>,
    pub model: Field<String>,
    #[serde(deserialize_with = "spanned_table")]
    pub threshold: Field<Threshold>,
    #[serde(deserialize_with = "spanned_table")]
    pub spikes: Field<Spikes>,
    pub wait: Field<String>,
    pub cpu: Field<Int>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Spikes {
    pub roles: Field<Vec<Spanned<String>>>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Threshold {
    pub threshold_lp: Field<NumOrAuto>,
    pub lp_resistance_samples: Field<Int>,
    pub threshold_pd: Field<NumOrAuto>,
    pub calibration_s: Field<Num>,
    pub extracellular_channel: Field<Int>,
    pub intracellular_channel: Field<Int>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FsmStage {
    pub wait: Field<String>,
    pub cpu: Field<Int>,
}

impl FsmStage {
    /// The stage's own keys in `[fsm]`; the rest are `hybrot_algo::fsm::FsmParams`'.
    pub const KEYS: &'static [&'static str] = &["wait", "cpu"];
}

#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Control {
    pub policy: Field<String>,
    #[serde(deserialize_with = "spanned_table")]
    pub burst_triggered: Field<BurstTriggered>,
    #[serde(deserialize_with = "spanned_table")]
    pub passthrough: Field<Passthrough>,
    #[serde(deserialize_with = "spanned_table")]
    pub robot_rescue: Field<RobotRescue>,
    #[serde(deserialize_with = "table")]
    pub robot: Robot,
    pub heartbeat_ms: Field<Int>,
    pub wait: Field<String>,
    pub cpu: Field<Int>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BurstTriggered {
    pub neuron: Field<String>,
    pub current_na: Field<Num>,
    pub duration_ms: Field<Num>,
    pub delay_ms: Field<Num>,
}

/// `[control.robot_rescue]`: a hyperpolarising pulse when the robot tilts.
#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobotRescue {
    pub threshold_deg: Field<Num>,
    pub current_na: Field<Num>,
    pub duration_ms: Field<Num>,
    pub refractory_ms: Field<Num>,
}

/// `[control.robot]`: the invariant-driven robot. Angles are written in degrees
/// (`*_deg`), because the thesis states the gait that way and TOML has no π.
#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Robot {
    pub enabled: Option<bool>,
    pub rate_hz: Field<Num>,
    pub calibration_cycles: Field<Int>,
    pub label_rotation: Field<String>,
    pub hip_frequency_hz: Field<Num>,
    pub hip_amplitude_deg: Field<Num>,
    pub knees_amplitude_deg: Field<Num>,
    pub phase_knee1_deg: Field<Num>,
    pub phase_knee2_deg: Field<Num>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Passthrough {
    pub input_channel: Field<Int>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Inject {
    pub output_channel: Field<Int>,
    pub amplifier_na_per_volt: Field<Num>,
    pub max_current_na: Field<Num>,
    pub max_pulse_ms: Field<Num>,
    pub max_duty: Field<Num>,
    pub watchdog_ms: Field<Num>,
    pub wait: Field<String>,
    pub cpu: Field<Int>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Record {
    pub chunk_duration_ms: Field<Int>,
    pub compression: Field<String>,
    pub sample_encoding: Field<String>,
    pub segment_mb: Field<Num>,
    pub segment_minutes: Field<Num>,
    pub cpu: Field<Int>,
}

/// `[robot]`: the robot stage (`hybrot-robot`): the simulated NeuroBip or the
/// UDP link to the real one.
#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobotStage {
    pub kind: Field<String>,
    pub respawn: Field<String>,
    pub pid_rescue: Field<bool>,
    pub publish_hz: Field<Num>,
    pub seed: Field<Int>,
    #[serde(deserialize_with = "spanned_table")]
    pub udp: Field<RobotUdp>,
    pub cpu: Field<Int>,
}

/// `[robot.udp]`: where the real robot is and where its datagrams arrive.
#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobotUdp {
    pub address: Field<String>,
    pub port: Field<Int>,
    pub listen_port: Field<Int>,
}
