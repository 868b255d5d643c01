//! Hybrot configuration: one TOML file describes every stage of the pipeline
//! (acquire → window → classify → fsm → control → inject, plus record).
//!
//! Loading is done in two steps, in the style of ripgrep's config handling:
//!
//! 1. [`raw`]: serde structs that mirror the file exactly. Every field is
//!    optional (absent = default), unknown keys are rejected, and every value
//!    that still needs checking keeps its byte span in the text.
//! 2. `resolve`: turns the raw tree into the typed [`Settings`] that the
//!    daemons use, checking ranges and cross-field rules. Because each value
//!    kept its span, every error can name `file:line:column`, the dotted key,
//!    what was expected and what was found.
//!
//! Every daemon loads the same file, so one file fully determines a run; the
//! verbatim text is kept in [`Settings::text`] so the recorder can store it
//! next to the data it describes.
//!
//! `config/sim.toml` (closed-loop simulation) is the commented reference for
//! every key; `config/model.toml` is the same run on the conductance-based
//! pyloric network (`card = "pyloric-model"`, the reference for
//! `[acquire.model]`); `config/loopback.toml` is the square-wave delay test.
//! `config/lab.toml` and `config/lab-loopback.toml` are the same two runs on
//! a Comedi board (`[acquire.card] kind = "comedi"`).
//!
//! A text with one key set, and one that is out of range:
//!
//! ```
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let text = "[window]\ncalibration_s = 2.5\n";
//! let settings = hybrot_config::parse(text, "short.toml")?;
//! assert_eq!(settings.window.front_end.calibration_samples, 25_000); // at the default 10 kHz
//! assert_eq!(settings.window.front_end.hop_samples, 100); // absent = default
//! assert_eq!(settings.text, text);
//!
//! let bad = hybrot_config::parse("[window]\nwindow_samples = 1000\n", "bad.toml");
//! let err = bad.err().ok_or("1000-sample windows were accepted")?;
//! assert_eq!((err.file.as_str(), err.line), ("bad.toml", 2));
//! assert!(err.message.contains("window.window_samples"), "{err}");
//! # Ok(())
//! # }
//! ```

use std::path::Path;

pub use hybrot_algo::frontend::FrontEndSettings;
pub use hybrot_algo::fsm::FsmParams;
pub use hybrot_algo::safety::SafetyLimits;
pub use hybrot_algo::stimulation::BurstTrigger;
pub use hybrot_algo::threshold_calibration::{CalibrationSettings, Level};
pub use hybrot_algo::{Label, LabelRotation};
/// The value types of the settings, defined once in the crates that own them; the
/// file's text resolves to them through their `name` methods.
pub use hybrot_preparation::pyloric_model::{ChannelSignal, CircuitParameters, PreparationParams};
pub use hybrot_preparation::square::SquareParams;
pub use hybrot_preparation::synthetic::SyntheticParams;
pub use hybrot_recording::{Compression, SampleEncoding};
pub use hybrot_robot_control::oscillators::Gait;
pub use hybrot_robot_control::rescue::RescueParams;

mod library;
pub mod raw;
mod resolve;
mod span;

/// A configuration problem, located in the file it came from.
///
/// `line` and `column` are 1-based (column counts characters). An I/O error
/// while reading the file has no position: line 0, column 0.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{file}:{line}:{column}: {message}")]
pub struct ConfigError {
    pub file: String,
    pub line: usize,
    pub column: usize,
    pub message: String,
}

/// Read and resolve a configuration file.
pub fn load(path: &Path) -> Result<Settings, ConfigError> {
    load_for(path, resolve::Purpose::Run)
}

fn load_for(path: &Path, purpose: resolve::Purpose) -> Result<Settings, ConfigError> {
    let file = path.display().to_string();
    match std::fs::read_to_string(path) {
        Ok(text) => parse_for(&text, &file, purpose),
        Err(e) => Err(ConfigError {
            file,
            line: 0,
            column: 0,
            message: format!("cannot read configuration file: {e}"),
        }),
    }
}

/// Parse and resolve configuration text; `file` is only used in errors and
/// stored in [`Settings::file`].
pub fn parse(text: &str, file: &str) -> Result<Settings, ConfigError> {
    parse_for(text, file, resolve::Purpose::Run)
}

/// Like [`parse`], for analysing recordings offline (`hybrot train`, `hybrot
/// evaluate`): a one-channel file need not name a runnable classifier, since the
/// command line chooses one (`classify.threshold` is then `None`).
pub fn parse_for_analysis(text: &str, file: &str) -> Result<Settings, ConfigError> {
    parse_for(text, file, resolve::Purpose::Analysis)
}

/// [`load`] for offline analysis; see [`parse_for_analysis`].
pub fn load_for_analysis(path: &Path) -> Result<Settings, ConfigError> {
    load_for(path, resolve::Purpose::Analysis)
}

fn parse_for(text: &str, file: &str, purpose: resolve::Purpose) -> Result<Settings, ConfigError> {
    let raw: raw::Config = toml::from_str(text).map_err(|e| span::from_toml(&e, text, file))?;
    resolve::resolve(&raw, text, file, purpose)
}

/// The fully checked configuration of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    /// Where the configuration came from (a path, or `<defaults>`).
    pub file: String,
    /// The verbatim text, recorded into the MCAP so a recording documents
    /// exactly how it was made.
    pub text: String,
    pub pipeline: Pipeline,
    pub acquire: Acquire,
    pub window: WindowStage,
    pub classify: Classify,
    pub fsm: Fsm,
    pub control: Control,
    pub inject: Inject,
    pub record: Record,
    /// The robot stage (`[robot]`).
    pub robot: RobotSettings,
}

/// A `--classifier` / `--model` override that cannot apply.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct OverrideError(pub String);

impl Settings {
    /// Applies the command line's `--classifier` and `--model` over the file's
    /// `classify.method` and `classify.model`. A model given alone keeps the file's
    /// model method; a model method with no model takes the file's model when the
    /// file names one of the same kind.
    pub fn override_classifier(
        &mut self,
        classifier: Option<&str>,
        model: Option<&std::path::Path>,
    ) -> Result<(), OverrideError> {
        let current = self.classify.method.clone();
        let kind = match classifier {
            None => match (&current, model) {
                (_, None) => return Ok(()),
                (Method::Model(m), Some(_)) => m.kind,
                (Method::Threshold, Some(_)) => {
                    return Err(OverrideError(
                        "--model needs --classifier kmeans, mlp or spikes (the configuration's method is threshold)"
                            .into(),
                    ))
                }
            },
            Some("threshold") => {
                if model.is_some() {
                    return Err(OverrideError(
                        "--model goes with --classifier kmeans, mlp or spikes, not threshold".into(),
                    ));
                }
                if self.classify.threshold.is_none() {
                    return Err(OverrideError(
                        "--classifier threshold needs two electrodes (pipeline.channels has one)"
                            .into(),
                    ));
                }
                self.classify.method = Method::Threshold;
                return Ok(());
            }
            Some(name) => ModelKind::from_name(name).ok_or_else(|| {
                OverrideError(format!(
                    "--classifier {name}: expected threshold, kmeans, mlp or spikes"
                ))
            })?,
        };
        let path = match (model, &current) {
            (Some(p), _) => p.to_path_buf(),
            (None, Method::Model(m)) if m.kind == kind => m.path.clone(),
            (None, _) => {
                return Err(OverrideError(format!(
                    "--classifier {} needs --model FILE (the configuration names no {} model)",
                    kind.name(),
                    kind.name()
                )))
            }
        };
        if !path.is_file() {
            return Err(OverrideError(format!(
                "--model {}: no such file",
                path.display()
            )));
        }
        self.classify.method = Method::Model(ModelMethod { kind, path });
        Ok(())
    }
}

impl Settings {
    /// `hybrot up --train-for`: the spike sorter, trained on the live run and
    /// written to `model_out` (which need not exist yet, unlike `--model`).
    pub fn override_live_training(&mut self, model_out: &std::path::Path) {
        self.classify.method = Method::Model(ModelMethod {
            kind: ModelKind::Spikes,
            path: model_out.to_path_buf(),
        });
    }
}

impl Default for Settings {
    /// Every key at its default: the same as parsing an empty file.
    fn default() -> Self {
        match parse("", "<defaults>") {
            Ok(settings) => settings,
            // The defaults are covered by tests; failing here is a bug in
            // this crate, not in anybody's file.
            Err(e) => unreachable!("the built-in defaults are invalid: {e}"),
        }
    }
}

/// Settings shared by every stage.
#[derive(Debug, Clone, PartialEq)]
pub struct Pipeline {
    /// Samples per second per channel.
    pub sample_rate_hz: f64,
    /// Names of the acquired channels, in card order (1 to 8).
    pub channels: Vec<String>,
    /// How often each stage publishes its health message.
    pub health_period_ms: u64,
    /// SCHED_FIFO priority of the acquire publisher; window, classify, fsm,
    /// control and inject each get one more, in that order, so that on a
    /// shared core a notification hands the CPU straight to its receiver.
    /// `None` (0 or absent) = normal scheduling. Always below the card
    /// reader's priority, never with a spinning stage ([`CHAIN_LENGTH`]).
    pub chain_fifo_priority: Option<u8>,
}

/// Processes in the prioritised chain: the acquire publisher, window, classify,
/// fsm, control, inject. The last one runs at `chain_fifo_priority + CHAIN_LENGTH - 1`.
pub const CHAIN_LENGTH: u8 = 6;

/// Highest priority the chain may reach: 99 is left to the kernel's own
/// threads (and to nothing of ours).
pub const CHAIN_FIFO_CEILING: u8 = 98;

impl Pipeline {
    /// Nanoseconds between two samples, rounded to the nearest nanosecond.
    pub fn sample_period_ns(&self) -> u64 {
        // `as` saturates, so even an absurdly slow rate cannot wrap around.
        (1e9 / self.sample_rate_hz).round() as u64
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Acquire {
    pub card: CardSettings,
    /// Largest block of samples the card reader hands over at once.
    pub block_max_samples: usize,
    /// Capacity, in samples, of the ring between the card reader and the
    /// publisher.
    pub ring_capacity: usize,
    pub publisher_wait: PublisherWait,
    /// How long the publisher busy-waits before it parks or polls again
    /// (`spin_us` in the file).
    pub spin_ns: u64,
    /// Software timing: ticks the card reader takes before it wakes the
    /// publisher, i.e. samples per published block (1 = every tick).
    pub publish_every: usize,
    /// When the card reader wakes the publisher (`acquire.publish`).
    pub publish: PublishMode,
    pub realtime: Realtime,
    /// CPU to pin the publisher thread to.
    pub publisher_cpu: Option<usize>,
    /// The converter the simulated cards (synthetic, pyloric model, square)
    /// read their inputs through, as a board would (`acquire.converter_bits`,
    /// default 16, and `acquire.converter_range_v`, default ±10 V). A Comedi
    /// board's comes from its own range and calibration.
    pub virtual_converter: hybrot_algo::codes::CodeConversion,
}

/// When acquisition publishes what the card reader took (software timing).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PublishMode {
    /// Every `publish_every` ticks (`"every-block"`, the default).
    EveryBlock,
    /// Each tick the classifier's wake rule marks at once (its decision
    /// points, `hybrot_algo::wake`), the others in blocks of
    /// `block_max_samples`; every `publish_every` ticks until a rule arrives
    /// (`"on-demand"`).
    OnDemand,
}

/// How the acquire publisher waits for new samples from the card reader.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PublisherWait {
    Park,
    Spin,
}

/// Real-time settings of the card reader thread. Each one is best effort: a
/// daemon without the privilege warns and runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Realtime {
    /// SCHED_FIFO priority 1..=99; `None` (0 or absent in the file) = normal
    /// scheduling.
    pub fifo_priority: Option<u8>,
    pub cpu: Option<usize>,
    /// mlockall() so that page faults cannot stall the loop.
    pub lock_memory: bool,
}

#[derive(Debug, Clone, PartialEq)]
pub enum CardSettings {
    Synthetic(SyntheticSettings),
    /// The conductance-based pyloric network (`"pyloric-model"`; boxed: its
    /// circuit alone is 31 numbers, four times any other card's settings).
    PyloricModel(Box<PyloricModelSettings>),
    Square(SquareSettings),
    Comedi(ComediSettings),
}

impl CardSettings {
    /// The `kind` as written in the file.
    pub fn kind(&self) -> &'static str {
        match self {
            CardSettings::Synthetic(_) => "synthetic",
            CardSettings::PyloricModel(_) => "pyloric-model",
            CardSettings::Square(_) => "square",
            CardSettings::Comedi(_) => "comedi",
        }
    }

    /// Whether the card is a simulated preparation with ground truth that it
    /// publishes (`publish_truth`).
    pub fn publishes_truth(&self) -> bool {
        match self {
            CardSettings::Synthetic(s) => s.publish_truth,
            CardSettings::PyloricModel(m) => m.publish_truth,
            CardSettings::Square(_) | CardSettings::Comedi(_) => false,
        }
    }

    /// The random seed of a simulated preparation; `None` for a card without one.
    pub fn seed(&self) -> Option<u64> {
        match self {
            CardSettings::Synthetic(s) => Some(s.generator.seed),
            CardSettings::PyloricModel(m) => Some(m.model.seed),
            CardSettings::Square(_) | CardSettings::Comedi(_) => None,
        }
    }

    /// The random seed of a simulated preparation, to override it (`hybrot
    /// simulate --seed`); `None` for a card without one.
    pub fn seed_mut(&mut self) -> Option<&mut u64> {
        match self {
            CardSettings::Synthetic(s) => Some(&mut s.generator.seed),
            CardSettings::PyloricModel(m) => Some(&mut m.model.seed),
            CardSettings::Square(_) | CardSettings::Comedi(_) => None,
        }
    }
}

/// A Comedi DAQ board (`[acquire.card] kind = "comedi"`), opened by the
/// acquisition stage (inputs) and the injection stage (the analog output
/// `inject.output_channel`).
#[derive(Debug, Clone, PartialEq)]
pub struct ComediSettings {
    /// Device file (`device`, default `/dev/comedi0`).
    pub device: std::path::PathBuf,
    /// comedilib to load (`library`, relative to the config file's folder);
    /// `None`: `HYBROT_COMEDI_LIBRARY` if set, else `libcomedi.so.0`. The
    /// environment variable, when set, overrides this key.
    pub library: Option<std::path::PathBuf>,
    pub timing: ComediTiming,
    /// One entry per `pipeline.channels` entry, in the same order
    /// (`[[acquire.card.inputs]]`; default: AI channel i, range 0, ground).
    pub inputs: Vec<ComediInput>,
    /// Range index of the analog output (`output_range`, default 0).
    pub output_range: u32,
    /// Reference of the analog output (`output_aref`, default ground).
    pub output_aref: AnalogReference,
}

/// Who clocks the samples of a Comedi board.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ComediTiming {
    /// The board's scan clock (a streaming `comedi_command`): the production mode.
    Hardware,
    /// One `comedi_data_read` per channel at each software deadline (the
    /// thesis's method).
    Software,
}

impl ComediTiming {
    /// The name used in the file (`timing`).
    pub fn name(self) -> &'static str {
        match self {
            ComediTiming::Hardware => "hardware",
            ComediTiming::Software => "software",
        }
    }
}

/// One acquired analog input of a Comedi board.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ComediInput {
    /// Channel number on the AI subdevice.
    pub channel: u32,
    /// Range index (`hybrot devices` lists them).
    pub range: u32,
    pub aref: AnalogReference,
}

/// Analog reference of a channel (comedi's `AREF_*`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AnalogReference {
    Ground,
    Common,
    Diff,
}

impl AnalogReference {
    /// The name used in the file (`aref`, `output_aref`).
    pub fn name(self) -> &'static str {
        match self {
            AnalogReference::Ground => "ground",
            AnalogReference::Common => "common",
            AnalogReference::Diff => "diff",
        }
    }
}

/// Simulated pyloric CPG (LP, PY, PD) whose period responds to current
/// injected into PD: `[acquire.synthetic]`.
#[derive(Debug, Clone, PartialEq)]
pub struct SyntheticSettings {
    /// The generator's parameters (every key of the section but the two below),
    /// at the pipeline's sample rate and valid: resolution runs
    /// [`SyntheticParams::validate`].
    pub generator: SyntheticParams,
    /// Analog output that reaches PD.
    pub injection_channel: usize,
    pub publish_truth: bool,
}

/// The conductance-based pyloric network (Prinz et al. 2004) as a virtual
/// preparation: `[acquire.model]`, card `"pyloric-model"`.
#[derive(Debug, Clone, PartialEq)]
pub struct PyloricModelSettings {
    /// The model, at the pipeline's sample rate, valid
    /// ([`PreparationParams::validate`]): every key of the section is one of its
    /// fields but the two below and the circuit's (`parameter_file`, `row`, the
    /// `conductances` table, which set `model.circuit`); `channel_signals` is
    /// checked against the pipeline's channels.
    pub model: PreparationParams,
    /// Where `model.circuit` came from.
    pub circuit_source: CircuitSource,
    /// Analog output whose current reaches `model.injection_target`.
    pub injection_channel: usize,
    pub publish_truth: bool,
}

/// Where a model card's circuit came from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CircuitSource {
    /// Row 0 of the published file, embedded ([`CircuitParameters::default`]).
    Default,
    /// Data row `row` (0-based, after the header) of `path` (resolved against
    /// the config file's folder).
    File {
        path: std::path::PathBuf,
        row: usize,
    },
    /// The `[acquire.model.conductances]` table.
    Table,
}

/// Square-wave generator on input 0, with one analog output wired back to
/// another input: the loopback delay test.
#[derive(Debug, Clone, PartialEq)]
pub struct SquareSettings {
    /// The wave (every key of the section but the two below), valid at the
    /// pipeline's rate: resolution runs [`SquareParams::validate`].
    pub wave: SquareParams,
    pub output_channel: usize,
    pub wired_input: usize,
}

/// How a stage waits for input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wait {
    /// Sleep until woken by an iceoryx2 WaitSet event.
    Event,
    /// Busy-poll (lowest latency, burns a CPU).
    Spin,
}

#[derive(Debug, Clone, PartialEq)]
pub struct WindowStage {
    /// What the stage computes ([`FrontEndSettings::validate`]): the
    /// normaliser's calibration (`calibration_s` in the file, in samples), the
    /// window and hop, the windowed channel, at the pipeline's rate and
    /// channels.
    pub front_end: FrontEndSettings,
    pub wait: Wait,
    /// CPU to pin this stage's process to; absent = not pinned.
    pub cpu: Option<usize>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Classify {
    pub method: Method,
    /// The threshold classifier's settings: the method itself when `method` is
    /// threshold, and the reference for `hybrot train --labels threshold` and
    /// `hybrot evaluate --against threshold` otherwise. `None` only for a
    /// one-channel pipeline running a trained sorter (no second electrode).
    pub threshold: Option<ThresholdMethod>,
    /// What each channel records, for the spike sorter (`[classify.spikes] roles`),
    /// one per `pipeline.channels`.
    pub electrode_roles: Vec<hybrot_algo::ElectrodeRole>,
    pub wait: Wait,
    /// CPU to pin this stage's process to; absent = not pinned.
    pub cpu: Option<usize>,
}

#[derive(Debug, Clone, PartialEq)]
pub enum Method {
    /// The lab's two-electrode threshold classifier (settings in `Classify::threshold`).
    Threshold,
    /// A trained window sorter loaded from a model file.
    Model(ModelMethod),
}

impl Method {
    /// The name the config and the CLI use.
    pub fn name(&self) -> &'static str {
        match self {
            Method::Threshold => "threshold",
            Method::Model(m) => m.kind.name(),
        }
    }
}

/// Which trained sorter a model file holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ModelKind {
    /// k-means on hand features.
    Kmeans,
    /// Encoder + MLP.
    Mlp,
    /// The spike-level sorter (detection, principal components, Gaussian mixture).
    Spikes,
}

impl ModelKind {
    pub fn name(self) -> &'static str {
        match self {
            ModelKind::Kmeans => "kmeans",
            ModelKind::Mlp => "mlp",
            ModelKind::Spikes => "spikes",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "kmeans" => Some(ModelKind::Kmeans),
            "mlp" => Some(ModelKind::Mlp),
            "spikes" => Some(ModelKind::Spikes),
            _ => None,
        }
    }
}

/// A window sorter and its model file (resolved against the config file's folder).
#[derive(Debug, Clone, PartialEq)]
pub struct ModelMethod {
    pub kind: ModelKind,
    pub path: std::path::PathBuf,
}

/// The lab's two-electrode threshold classifier.
#[derive(Debug, Clone, PartialEq)]
pub struct ThresholdMethod {
    /// The calibrator's settings ([`CalibrationSettings::validate`]): each
    /// level hand-set or calibrated per preparation (`"auto"`, the default),
    /// the LP resistance (`lp_resistance_samples`), and the span
    /// (`calibration_s` × the pipeline's rate, after the normaliser's
    /// calibration; used only when a level is [`Level::Auto`]).
    pub calibration: CalibrationSettings,
    pub extracellular_channel: usize,
    pub intracellular_channel: usize,
}

/// Sequence FSM (rectifier).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Fsm {
    /// The rectifier's parameters (`[fsm]`'s other keys).
    pub params: FsmParams,
    pub wait: Wait,
    /// CPU to pin this stage's process to; absent = not pinned.
    pub cpu: Option<usize>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Control {
    pub policy: Policy,
    /// The invariant-driven robot (oscillators and joint targets).
    pub robot: Robot,
    pub heartbeat_ms: u64,
    pub wait: Wait,
    /// CPU to pin this stage's process to; absent = not pinned.
    pub cpu: Option<usize>,
}

/// The invariant controller driving the robot's coupled oscillators. Angles are
/// radians here (the file gives degrees).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Robot {
    /// Whether the control stage runs the robot at all.
    pub enabled: bool,
    /// Oscillator steps (and published joint targets) per second.
    pub rate_hz: f64,
    /// Cycles averaged into the controller's bases (10 in the thesis).
    pub calibration_cycles: u32,
    /// The thesis's "other intervals" comparison; anything but `None` runs a second,
    /// rotated-label robot beside the real one.
    pub label_rotation: LabelRotation,
    /// The GA genome (the file's `hip_frequency_hz` and `*_deg` keys, in
    /// radians here; valid: resolution runs [`Gait::validate`]).
    pub gait: Gait,
}

impl Robot {
    /// Nanoseconds between two oscillator steps.
    pub fn step_period_ns(&self) -> u64 {
        (1e9 / self.rate_hz).round() as u64
    }
}

#[derive(Debug, Clone, PartialEq)]
pub enum Policy {
    /// Never inject (open loop).
    None,
    /// One pulse after each burst onset of a neuron.
    BurstTriggered(BurstTrigger),
    /// Copy an input channel to the output (loopback delay test).
    Passthrough(Passthrough),
    /// A hyperpolarising pulse into PD when the robot's hip angle passes a
    /// threshold (needs the robot: `control.robot.enabled`); the pulse is
    /// clamped by `inject.max_current_na` and cut by `inject.max_pulse_ms` like
    /// any other.
    RobotRescue(RescueParams),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Passthrough {
    pub input_channel: usize,
}

/// The injector and its safety limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Inject {
    pub output_channel: usize,
    /// Volts written = nA / this.
    pub amplifier_na_per_volt: f32,
    /// `max_current_na`, `max_pulse_ms`, `max_duty` and `watchdog_ms`, valid
    /// (resolution runs [`SafetyLimits::validate`]).
    pub limits: SafetyLimits,
    pub wait: Wait,
    /// CPU to pin this stage's process to; absent = not pinned.
    pub cpu: Option<usize>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Record {
    /// A recorder killed with -9 loses at most this much data.
    pub chunk_duration_ms: u64,
    pub compression: Compression,
    /// How `/acq/samples` is encoded: ROS 2 CDR (compact) or JSON.
    pub sample_encoding: SampleEncoding,
    /// When the recorder closes a segment and starts the next.
    pub segments: SegmentLimits,
    /// CPU to pin this stage's process to; absent = not pinned.
    pub cpu: Option<usize>,
}

/// `segment_minutes` when the file does not set it: an hour.
///
/// An MCAP writer keeps one chunk index per chunk until it writes the
/// summary at the segment's end, so the recorder's memory grows with its
/// segment, not with the run: measured on config/model.toml, 6.1 MB an hour
/// (0.85 kB a chunk at the default `chunk_duration_ms`), so a day in one
/// file would hold ~150 MB (docs/performance.md, "Long experiments").
pub const DEFAULT_SEGMENT_NS: u64 = 3_600_000_000_000;

/// `[record] segment_mb` / `segment_minutes`: a segment (`run.mcap`,
/// `run.1.mcap`, ...) is closed once either is reached, at a chunk boundary.
/// `segment_minutes` defaults to [`DEFAULT_SEGMENT_NS`]; [`Self::default`]
/// (no limit, one segment per recorder process) is for writers outside the
/// configuration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SegmentLimits {
    /// Bytes on disk (checked after each chunk, so a segment ends up to a
    /// chunk past it).
    pub max_bytes: Option<u64>,
    /// Time since the segment was opened (monotonic, ns).
    pub max_ns: Option<u64>,
}

impl SegmentLimits {
    /// Whether a segment of `bytes` on disk, opened at `opened_ns`, is full at
    /// `now_ns`.
    pub fn full(&self, bytes: u64, opened_ns: u64, now_ns: u64) -> bool {
        self.max_bytes.is_some_and(|most| bytes >= most)
            || self
                .max_ns
                .is_some_and(|most| now_ns.saturating_sub(opened_ns) >= most)
    }
}

/// The robot stage (`hybrot-robot`): what robot `/robot/state` describes.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotSettings {
    pub kind: RobotKind,
    /// When fallen simulated robots are put back on their feet.
    pub respawn: Respawn,
    /// The thesis's PID rescue (critical angle 45°) in the simulation; off by default.
    pub pid_rescue: bool,
    /// `/robot/state` messages per second per robot (50..=1000).
    pub publish_hz: f64,
    /// The simulated world's seed.
    pub seed: u64,
    /// CPU to pin this stage's process to; absent = not pinned.
    pub cpu: Option<usize>,
}

impl RobotSettings {
    /// Nanoseconds between two `/robot/state` publications of one robot.
    pub fn publish_period_ns(&self) -> u64 {
        (1e9 / self.publish_hz).round() as u64
    }
}

/// `robot.kind`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RobotKind {
    /// No robot stage runs.
    None,
    /// The simulated NeuroBip (hybrot-biped), driven by `/control/joints`.
    Sim,
    /// The real robot over UDP.
    Udp(RobotUdp),
}

impl RobotKind {
    pub fn name(&self) -> &'static str {
        match self {
            RobotKind::None => "none",
            RobotKind::Sim => "sim",
            RobotKind::Udp(_) => "udp",
        }
    }
}

/// `[robot.udp]`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RobotUdp {
    /// The robot's host name or IP address, as written.
    pub host: String,
    /// The robot's UDP port, where the 9-byte event messages go.
    pub port: u16,
    /// The local UDP port the robot's state datagrams arrive at (bound on all
    /// interfaces).
    pub listen_port: u16,
}

/// `robot.respawn`: the thesis's two experiments.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Respawn {
    /// Each robot as soon as it falls.
    Each,
    /// Every robot once all have fallen.
    Both,
}

impl Respawn {
    pub const ALL: [Respawn; 2] = [Respawn::Each, Respawn::Both];

    pub fn name(self) -> &'static str {
        match self {
            Respawn::Each => "each",
            Respawn::Both => "both",
        }
    }
}
