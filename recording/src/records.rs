//! Plain serde record structs, one MCAP topic each, and their JSON Schemas.
//!
//! These structs are the on-disk contract: the recorder daemon converts IPC
//! payloads into them, and the readers (this crate, `scripts/check_recording.py`,
//! Foxglove) decode them from JSON. Renaming a field breaks old recordings.

use std::borrow::Cow;
use std::collections::BTreeMap;

use schemars::generate::{Contract, SchemaSettings};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use serde_json::Value;

/// serde_json writes non-finite floats as `null`; these helpers read such a
/// `null` back as NaN so that one bad value does not make a whole recording
/// undecodable.
mod null_float {
    use std::collections::BTreeMap;

    use serde::{Deserialize, Deserializer};

    pub fn f64<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
    }

    pub fn f32<'de, D: Deserializer<'de>>(d: D) -> Result<f32, D::Error> {
        Ok(Option::<f32>::deserialize(d)?.unwrap_or(f32::NAN))
    }

    pub fn channels<'de, D: Deserializer<'de>>(
        d: D,
    ) -> Result<BTreeMap<String, Vec<f32>>, D::Error> {
        let raw = BTreeMap::<String, Vec<Option<f32>>>::deserialize(d)?;
        Ok(raw
            .into_iter()
            .map(|(name, values)| {
                let values = values.into_iter().map(|v| v.unwrap_or(f32::NAN)).collect();
                (name, values)
            })
            .collect())
    }
}

/// One stage's receive/publish stamp in a message's trace.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct StampRecord {
    /// "acquire", "window", "classify", "fsm", "control", "inject".
    pub stage: String,
    /// CLOCK_MONOTONIC ns when the stage received the input.
    pub recv_ns: u64,
    /// CLOCK_MONOTONIC ns when the stage published its output.
    pub pub_ns: u64,
}

/// The causal trace carried along the pipeline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TraceRecord {
    /// Sample index that started this causal chain.
    pub origin_sample: u64,
    /// Acquisition time (CLOCK_MONOTONIC ns) of `origin_sample`.
    pub t_acq_ns: u64,
    /// Stamps in pipeline order.
    pub stamps: Vec<StampRecord>,
}

/// `/run/info`, written once at start.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct RunInfoRecord {
    /// Hybrot version.
    pub hybrot_version: String,
    /// Path of the configuration file.
    pub config_file: String,
    /// The full configuration text.
    pub config_toml: String,
    /// Acquisition rate, Hz.
    #[serde(deserialize_with = "null_float::f64")]
    #[schemars(with = "Option<f64>")]
    pub sample_rate_hz: f64,
    /// Acquired channel names, in card order.
    pub channels: Vec<String>,
    /// Backend and board, e.g. `comedi ni_pcimio pci-6251`, `synthetic`.
    pub card: String,
    /// `hardware` (the card's scan clock) or `software` (the sampler's deadlines);
    /// absent in recordings made before Comedi boards were supported.
    #[serde(default)]
    pub card_timing: String,
    /// CLOCK_MONOTONIC ns when the recorder started.
    pub started_ns: u64,
    /// `threshold`, `kmeans` or `mlp` (after command-line overrides); absent in
    /// recordings made before trained sorters existed.
    #[serde(default)]
    pub classifier: String,
    /// The model file of a trained sorter, "" for the threshold method.
    #[serde(default)]
    pub model_file: String,
    /// The recording this run replayed (`hybrot replay`), "" for a live run.
    #[serde(default)]
    pub replay_of: String,
    /// The replay's pace, a factor of real time or "max" ("" for a live run).
    #[serde(default)]
    pub replay_speed: String,
    /// True when the injected current could not act on the input: a replay
    /// feeds recorded samples, which no injection changes.
    #[serde(default)]
    pub open_loop: bool,
    /// Each channel's conversion from the converter's codes to volts, as the
    /// card declared it (absent for a card without one, and in recordings made
    /// before codes were recorded).
    #[serde(default)]
    pub conversions: BTreeMap<String, hybrot_algo::codes::CodeConversion>,
}

/// How long one `/acq/samples` record spans: 50 ms. Every record repeats its
/// header, times and each channel's conversion, about 90 bytes after
/// compression plus 16 in the chunk's index, so at 10 kHz records of 64 samples
/// cost 0.4 bytes a sample, and records of 500 0.05 (measured: a 60 s
/// `hybrot simulate` of config/model.toml, 1.83 MB with 64-sample records,
/// 1.44 MB with 1000). Times inside a record are interpolated between its
/// first and last, so a record is not made longer than this.
pub const SAMPLE_RECORD_SPAN_S: f64 = 0.05;

/// Samples in one `/acq/samples` record at `sample_rate_hz` (what the recorder
/// merges acquisition's blocks into, and `hybrot simulate` writes): 500 at
/// 10 kHz, at least 1, at most 65536.
pub fn samples_per_record(sample_rate_hz: f64) -> usize {
    let n = (sample_rate_hz * SAMPLE_RECORD_SPAN_S).round();
    if n.is_finite() {
        (n as usize).clamp(1, 65_536)
    } else {
        1
    }
}

/// `/acq/samples`: one block of acquired samples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SamplesRecord {
    /// Index of the block's first sample.
    pub first_sample: u64,
    /// Samples per channel in the block.
    pub count: u32,
    /// Acquisition time of the first sample (ns).
    pub t_first_ns: u64,
    /// Acquisition time of the block's last sample (ns).
    pub t_acq_ns: u64,
    /// Channel name ("extracellular", "intracellular", ...) to values (volts).
    #[serde(deserialize_with = "null_float::channels")]
    #[schemars(with = "BTreeMap<String, Vec<Option<f32>>>")]
    pub channels: BTreeMap<String, Vec<f32>>,
}

/// `/classify/labels`: a run of equal classifier labels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct LabelRunRecord {
    /// "LP" | "PY" | "PD" | "noise".
    pub neuron: String,
    /// First sample of the run.
    pub first_sample: u64,
    /// Last sample of the run (inclusive).
    pub last_sample: u64,
}

/// `/fsm/events`: a burst onset decided by the state machine.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct BurstEventRecord {
    /// Event sequence number.
    pub seq: u64,
    /// "LP" | "PY" | "PD".
    pub neuron: String,
    /// Sample of the burst onset.
    pub onset_sample: u64,
    /// Sample at which the onset was decided.
    pub decided_sample: u64,
    /// Acquisition time of `onset_sample`, ns.
    pub t_acq_onset_ns: u64,
    /// Acquisition time of `decided_sample`.
    pub t_acq_ns: u64,
    /// Publish time of the event, ns.
    pub t_pub_ns: u64,
    /// Causal trace along the pipeline.
    pub trace: TraceRecord,
}

/// `/control/intervals`: the intervals of one completed cycle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct IntervalsRecord {
    /// LP onset opening the cycle.
    pub cycle_onset_sample: u64,
    /// PY onset.
    pub py_onset_sample: u64,
    /// PD onset.
    pub pd_onset_sample: u64,
    /// LP onset closing the cycle.
    pub next_lp_onset_sample: u64,
    /// LP onset to the next LP onset, s.
    #[serde(deserialize_with = "null_float::f64")]
    #[schemars(with = "Option<f64>")]
    pub period_s: f64,
    /// LP onset to PD onset, s.
    #[serde(deserialize_with = "null_float::f64")]
    #[schemars(with = "Option<f64>")]
    pub lp_pd_s: f64,
    /// PY onset to PD onset, s.
    #[serde(deserialize_with = "null_float::f64")]
    #[schemars(with = "Option<f64>")]
    pub py_pd_s: f64,
    /// Causal trace along the pipeline.
    pub trace: TraceRecord,
}

/// One oscillator inside an [`OscillatorsRecord`] (angles in radians).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct OscillatorRecord {
    /// φ, unwrapped.
    #[serde(deserialize_with = "null_float::f64")]
    #[schemars(with = "Option<f64>")]
    pub phase_rad: f64,
    /// Amplitude state r, rad.
    #[serde(deserialize_with = "null_float::f64")]
    #[schemars(with = "Option<f64>")]
    pub r: f64,
    /// Offset state x, rad.
    #[serde(deserialize_with = "null_float::f64")]
    #[schemars(with = "Option<f64>")]
    pub x: f64,
    /// θ = x + r·sin(φ + initial phase).
    #[serde(deserialize_with = "null_float::f64")]
    #[schemars(with = "Option<f64>")]
    pub theta: f64,
    /// The invariant controller's amplitude multiple for this oscillator.
    #[serde(deserialize_with = "null_float::f64")]
    #[schemars(with = "Option<f64>")]
    pub amplitude_multiple: f64,
}

/// `/control/oscillators`: the robot's three oscillators after one control step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct OscillatorsRecord {
    /// Step number (shared with the `/control/joints` record of the same step).
    pub seq: u64,
    /// "none" (the real labels) | "forward" | "backward" (the rotated comparison).
    pub rotation: String,
    /// CLOCK_MONOTONIC ns of the step.
    pub t_ns: u64,
    /// Euler step used, s.
    #[serde(deserialize_with = "null_float::f64")]
    #[schemars(with = "Option<f64>")]
    pub dt_s: f64,
    /// Complete cycles the controller has seen.
    pub cycles: u64,
    /// The controller's bases are set (before that every multiple is 1).
    pub calibrated: bool,
    /// The invariant controller's frequency multiple.
    #[serde(deserialize_with = "null_float::f64")]
    #[schemars(with = "Option<f64>")]
    pub frequency_multiple: f64,
    /// Hip oscillator.
    pub hip: OscillatorRecord,
    /// Knee 1 oscillator.
    pub knee1: OscillatorRecord,
    /// Knee 2 oscillator.
    pub knee2: OscillatorRecord,
    /// Origin = the newest burst event's decided sample; one `control` stamp.
    pub trace: TraceRecord,
}

/// `/control/joints`: the four servo targets of one control step (radians).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct JointsRecord {
    /// Step number (shared with `/control/oscillators`).
    pub seq: u64,
    /// "none" | "forward" | "backward".
    pub rotation: String,
    /// CLOCK_MONOTONIC ns of the step.
    pub t_ns: u64,
    /// The controller's bases are set.
    pub calibrated: bool,
    /// +θ hip, rad.
    #[serde(deserialize_with = "null_float::f64")]
    #[schemars(with = "Option<f64>")]
    pub hip_left_rad: f64,
    /// −θ hip, rad.
    #[serde(deserialize_with = "null_float::f64")]
    #[schemars(with = "Option<f64>")]
    pub hip_right_rad: f64,
    /// θ knee 1, rad.
    #[serde(deserialize_with = "null_float::f64")]
    #[schemars(with = "Option<f64>")]
    pub knee1_rad: f64,
    /// θ knee 2, rad.
    #[serde(deserialize_with = "null_float::f64")]
    #[schemars(with = "Option<f64>")]
    pub knee2_rad: f64,
    /// As in `/control/oscillators`.
    pub trace: TraceRecord,
}

/// `/robot/state`: one robot's state after a step of the robot stage (the
/// simulated NeuroBip, or the real robot over UDP), one record per robot and
/// publication (>= 50 Hz each).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RobotStateRecord {
    /// Publication number (shared by the robots of one publication in the simulation).
    pub seq: u64,
    /// "none" (the real labels) | "forward" | "backward" (the rotated comparison),
    /// as on `/control/joints`.
    pub rotation: String,
    /// "sim" (hybrot-biped) | "udp" (the real robot).
    pub source: String,
    /// CLOCK_MONOTONIC ns of the step.
    pub t_ns: u64,
    /// `seq` of the `/control/joints` message the robot was following; null
    /// before the first one and for the real robot.
    pub joint_seq: Option<u64>,
    /// From the step the robot fell until it is respawned (|hip angle| >= 45°).
    pub fallen: bool,
    /// Falls so far.
    pub falls: u64,
    /// Hip body angle to the vertical (the gyro), rad, signed.
    #[serde(deserialize_with = "null_float::f64")]
    #[schemars(with = "Option<f64>")]
    pub gyro_rad: f64,
    /// Servo angles, rad: hip left.
    #[serde(deserialize_with = "null_float::f64")]
    #[schemars(with = "Option<f64>")]
    pub servo_hip_left_rad: f64,
    /// Hip right.
    #[serde(deserialize_with = "null_float::f64")]
    #[schemars(with = "Option<f64>")]
    pub servo_hip_right_rad: f64,
    /// Knee left (knee 1).
    #[serde(deserialize_with = "null_float::f64")]
    #[schemars(with = "Option<f64>")]
    pub servo_knee_left_rad: f64,
    /// Knee right (knee 2).
    #[serde(deserialize_with = "null_float::f64")]
    #[schemars(with = "Option<f64>")]
    pub servo_knee_right_rad: f64,
    /// Hip position, m (x forward, y up); null for the real robot, which does not report it.
    #[serde(deserialize_with = "null_float::f64")]
    #[schemars(with = "Option<f64>")]
    pub x_m: f64,
    /// Hip height, m; null for the real robot.
    #[serde(deserialize_with = "null_float::f64")]
    #[schemars(with = "Option<f64>")]
    pub y_m: f64,
    /// Walked since the last respawn, m; null for the real robot.
    #[serde(deserialize_with = "null_float::f64")]
    #[schemars(with = "Option<f64>")]
    pub distance_m: f64,
    /// The applied joint message's trace with a `robot` stamp appended (the real
    /// robot: the newest event's).
    pub trace: TraceRecord,
}

/// `/control/commands`: what the controller asked the injector to do.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CommandRecord {
    /// Command sequence number.
    pub seq: u64,
    /// "heartbeat" | "pulse" | "level".
    pub kind: String,
    /// Requested current, nA.
    #[serde(deserialize_with = "null_float::f32")]
    #[schemars(with = "Option<f32>")]
    pub current_na: f32,
    /// Pulse duration, ns.
    pub duration_ns: u64,
    /// Onset sample of the causing burst, null if none.
    pub cause_onset_sample: Option<u64>,
    /// Acquisition time of that onset, ns; null if none.
    pub t_acq_onset_ns: Option<u64>,
    /// Causal trace along the pipeline.
    pub trace: TraceRecord,
}

/// `/inject/output`: one value written to the output card.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct OutputRecord {
    /// Write sequence number.
    pub seq: u64,
    /// Current, nA.
    #[serde(deserialize_with = "null_float::f32")]
    #[schemars(with = "Option<f32>")]
    pub current_na: f32,
    /// Volts written to the card.
    #[serde(deserialize_with = "null_float::f32")]
    #[schemars(with = "Option<f32>")]
    pub volts: f32,
    /// Output channel.
    pub channel: u32,
    /// CLOCK_MONOTONIC ns of the write.
    pub t_write_ns: u64,
    /// `None` (JSON null) when the write has no causing burst.
    pub cause_onset_sample: Option<u64>,
    /// Acquisition time of the causing onset, ns; null if none.
    pub t_acq_onset_ns: Option<u64>,
    /// The value was clamped to the limits.
    pub clamped: bool,
    /// "command" | "pulse-end" | "watchdog" | "shutdown" | "error" | "passthrough" |
    /// "duty-limit" | "guard" | "data-stopped" (see docs/recording.md).
    pub reason: String,
    /// In passthrough mode `origin_sample` is the input sample whose value was
    /// written and `t_acq_ns` its acquisition time.
    pub trace: TraceRecord,
}

/// `/classify/training`: the classify stage's live training (`hybrot up
/// --train-for`) at each change of phase: `collecting` (the first training
/// sample), `training` (the samples are in, the model is being trained),
/// `switched` (the trained sorter labels from `switched_sample` on) or
/// `refused` (low confidence or a failed training: no labels for the rest of
/// the run, so no current is injected).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TrainingRecord {
    /// "collecting" | "training" | "switched" | "refused".
    pub phase: String,
    /// First sample of the training data.
    pub train_first_sample: u64,
    /// Last sample of the training data; null while collecting.
    pub train_last_sample: Option<u64>,
    /// CLOCK_MONOTONIC ns when the training data was complete; null before.
    pub training_started_ns: Option<u64>,
    /// CLOCK_MONOTONIC ns when the model was trained; null before.
    pub trained_ns: Option<u64>,
    /// CLOCK_MONOTONIC ns when the classify stage started using it; null unless switched.
    pub switched_ns: Option<u64>,
    /// First sample the trained sorter labelled; null unless switched.
    pub switched_sample: Option<u64>,
    /// Confidence of LP, PY and PD (0 for a neuron no class stands for; all 0 before training).
    pub confidence: Vec<f64>,
    /// The minimum every neuron's confidence must reach.
    #[serde(deserialize_with = "null_float::f64")]
    #[schemars(with = "Option<f64>")]
    pub min_confidence: f64,
    /// Why the model was refused (empty otherwise).
    pub reason: String,
}

/// `/truth/spikes`: a ground-truth spike (simulated or annotated input).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TruthSpikeRecord {
    /// Neuron name.
    pub neuron: String,
    /// Sample of the spike.
    pub sample: u64,
}

/// `/truth/bursts`: a ground-truth burst.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TruthBurstRecord {
    /// Neuron name.
    pub neuron: String,
    /// First sample of the burst.
    pub onset_sample: u64,
    /// Last sample of the burst.
    pub offset_sample: u64,
}

/// `/stages/<stage>/health`: periodic counters of one stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct HealthRecord {
    /// Stage name.
    pub stage: String,
    /// Process id.
    pub pid: u32,
    /// CLOCK_MONOTONIC ns of the report.
    pub t_ns: u64,
    /// Time since the stage started, ns.
    pub uptime_ns: u64,
    /// Messages received.
    pub messages_in: u64,
    /// Messages published.
    pub messages_out: u64,
    /// Messages dropped.
    pub drops: u64,
    /// Deadlines missed by more than a period (hardware timing: scans read more than a period late).
    pub missed_deadlines: u64,
    /// Ring buffer overflows.
    pub ring_overflows: u64,
    /// Card buffer overruns (hardware timing); absent in older recordings.
    #[serde(default)]
    pub card_overruns: u64,
    /// Scan clock against CLOCK_MONOTONIC, ppm (hardware timing; 0 otherwise).
    #[serde(default, deserialize_with = "null_float::f64")]
    #[schemars(with = "Option<f64>")]
    pub clock_drift_ppm: f64,
    /// Restarts of the stage.
    pub restarts: u64,
    /// Last sample index processed.
    pub last_sample: u64,
    /// The recorder: messages not written since a write failed; absent in
    /// older recordings.
    #[serde(default)]
    pub unwritten: u64,
    /// How many latencies the stage measured since it started (the FSM's
    /// sample to event, the injection stage's onset to current); 0 for the
    /// other stages and absent in older recordings.
    #[serde(default)]
    pub latency_count: u64,
    /// Their median, ns (HDR histogram: at most 2^-10 above the exact value).
    #[serde(default)]
    pub latency_p50_ns: u64,
    /// Their 99th percentile, ns (HDR, as the median).
    #[serde(default)]
    pub latency_p99_ns: u64,
    /// The largest, ns (exact).
    #[serde(default)]
    pub latency_max_ns: u64,
    /// The recorder: bytes its run's segments hold on disk at its last chunk;
    /// 0 for the other stages and absent in older recordings.
    #[serde(default)]
    pub recorded_bytes: u64,
    /// The recorder: bytes free on the recording's filesystem then.
    #[serde(default)]
    pub disk_free_bytes: u64,
}

/// `/run/stalls`: the stall baseline of the recording machine, once a second.
/// A probe thread in the recorder sleeps `period_ns` at a time and counts how
/// late it wakes; a VM that stalls threads shows up here, beside the tails.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct StallRecord {
    /// CLOCK_MONOTONIC ns of the report.
    pub t_ns: u64,
    /// Probe sleep period, ns.
    pub period_ns: u64,
    /// Probe wake-ups.
    pub wakeups: u64,
    /// Wake-ups more than 1 ms late.
    pub late_over_1ms: u64,
    /// Total lateness of those wake-ups, ns.
    pub late_total_ns: u64,
    /// Largest lateness, ns.
    pub max_late_ns: u64,
    /// Time the probe covered, ns.
    pub span_ns: u64,
}

/// Any record the recorder can write, tagged by its topic.
#[derive(Debug, Clone, PartialEq)]
pub enum Record {
    RunInfo(RunInfoRecord),
    Samples(SamplesRecord),
    Labels(LabelRunRecord),
    Event(BurstEventRecord),
    Intervals(IntervalsRecord),
    Oscillators(OscillatorsRecord),
    Joints(JointsRecord),
    RobotState(RobotStateRecord),
    Command(CommandRecord),
    Output(OutputRecord),
    Training(TrainingRecord),
    TruthSpike(TruthSpikeRecord),
    TruthBurst(TruthBurstRecord),
    Health(HealthRecord),
    Stall(StallRecord),
}

pub const TOPIC_RUN_INFO: &str = "/run/info";
pub const TOPIC_SAMPLES: &str = "/acq/samples";
pub const TOPIC_LABELS: &str = "/classify/labels";
pub const TOPIC_EVENTS: &str = "/fsm/events";
pub const TOPIC_INTERVALS: &str = "/control/intervals";
pub const TOPIC_OSCILLATORS: &str = "/control/oscillators";
pub const TOPIC_JOINTS: &str = "/control/joints";
pub const TOPIC_ROBOT_STATE: &str = "/robot/state";
pub const TOPIC_COMMANDS: &str = "/control/commands";
pub const TOPIC_OUTPUT: &str = "/inject/output";
pub const TOPIC_TRAINING: &str = "/classify/training";
pub const TOPIC_TRUTH_SPIKES: &str = "/truth/spikes";
pub const TOPIC_TRUTH_BURSTS: &str = "/truth/bursts";
pub const TOPIC_STALLS: &str = "/run/stalls";

/// The health topic of a stage: `/stages/<stage>/health`.
pub fn health_topic(stage: &str) -> String {
    format!("/stages/{stage}/health")
}

/// The stage name if `topic` is a health topic.
pub fn health_topic_stage(topic: &str) -> Option<&str> {
    topic
        .strip_prefix("/stages/")?
        .strip_suffix("/health")
        .filter(|s| !s.is_empty() && !s.contains('/'))
}

/// Which kind of record a topic carries (used for schema lookup and decoding).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RecordKind {
    RunInfo,
    Samples,
    Labels,
    Event,
    Intervals,
    Oscillators,
    Joints,
    RobotState,
    Command,
    Output,
    Training,
    TruthSpike,
    TruthBurst,
    Health,
    Stall,
}

impl RecordKind {
    /// The kind carried by `topic`, or `None` for topics this crate does not know.
    pub fn from_topic(topic: &str) -> Option<Self> {
        Some(match topic {
            TOPIC_RUN_INFO => Self::RunInfo,
            TOPIC_SAMPLES => Self::Samples,
            TOPIC_LABELS => Self::Labels,
            TOPIC_EVENTS => Self::Event,
            TOPIC_INTERVALS => Self::Intervals,
            TOPIC_OSCILLATORS => Self::Oscillators,
            TOPIC_JOINTS => Self::Joints,
            TOPIC_ROBOT_STATE => Self::RobotState,
            TOPIC_COMMANDS => Self::Command,
            TOPIC_OUTPUT => Self::Output,
            TOPIC_TRAINING => Self::Training,
            TOPIC_TRUTH_SPIKES => Self::TruthSpike,
            TOPIC_TRUTH_BURSTS => Self::TruthBurst,
            TOPIC_STALLS => Self::Stall,
            t if health_topic_stage(t).is_some() => Self::Health,
            _ => return None,
        })
    }

    /// MCAP schema name: the struct name prefixed with `hybrot.`.
    pub fn schema_name(self) -> &'static str {
        match self {
            Self::RunInfo => "hybrot.RunInfoRecord",
            Self::Samples => "hybrot.SamplesRecord",
            Self::Labels => "hybrot.LabelRunRecord",
            Self::Event => "hybrot.BurstEventRecord",
            Self::Intervals => "hybrot.IntervalsRecord",
            Self::Oscillators => "hybrot.OscillatorsRecord",
            Self::Joints => "hybrot.JointsRecord",
            Self::RobotState => "hybrot.RobotStateRecord",
            Self::Command => "hybrot.CommandRecord",
            Self::Output => "hybrot.OutputRecord",
            Self::Training => "hybrot.TrainingRecord",
            Self::TruthSpike => "hybrot.TruthSpikeRecord",
            Self::TruthBurst => "hybrot.TruthBurstRecord",
            Self::Health => "hybrot.HealthRecord",
            Self::Stall => "hybrot.StallRecord",
        }
    }

    /// The JSON Schema (draft 2020-12) of the record, derived from its type
    /// (`schemars`), so that it cannot drift from what is written: every field
    /// is required (the writer always writes it), floats are `["number","null"]`
    /// (NaN and infinities are written as `null`), nested types are inlined.
    pub fn json_schema(self) -> Value {
        match self {
            Self::RunInfo => derived::<RunInfoRecord>(),
            Self::Samples => derived::<SamplesRecord>(),
            Self::Labels => derived::<LabelRunRecord>(),
            Self::Event => derived::<BurstEventRecord>(),
            Self::Intervals => derived::<IntervalsRecord>(),
            Self::Oscillators => derived::<OscillatorsRecord>(),
            Self::Joints => derived::<JointsRecord>(),
            Self::RobotState => derived::<RobotStateRecord>(),
            Self::Command => derived::<CommandRecord>(),
            Self::Output => derived::<OutputRecord>(),
            Self::Training => derived::<TrainingRecord>(),
            Self::TruthSpike => derived::<TruthSpikeRecord>(),
            Self::TruthBurst => derived::<TruthBurstRecord>(),
            Self::Health => derived::<HealthRecord>(),
            Self::Stall => derived::<StallRecord>(),
        }
    }
}

/// The schema of `T` as the writer's output has it: the serialisation contract
/// (a `#[serde(default)]` field is still always written, so required), draft
/// 2020-12, with nested types inlined rather than in `$defs` (simpler for
/// readers that follow no `$ref`).
fn derived<T: JsonSchema>() -> Value {
    SchemaSettings::draft2020_12()
        .with(|s| {
            s.inline_subschemas = true;
            s.contract = Contract::Serialize;
        })
        .into_generator()
        .into_root_schema_for::<T>()
        .to_value()
}

impl Record {
    /// The MCAP topic this record is written to.
    pub fn topic(&self) -> String {
        self.topic_cow().into_owned()
    }

    /// Like [`Record::topic`] but without allocating for the fixed topics,
    /// because the writer looks the topic up on every message.
    pub(crate) fn topic_cow(&self) -> Cow<'static, str> {
        Cow::Borrowed(match self {
            Record::RunInfo(_) => TOPIC_RUN_INFO,
            Record::Samples(_) => TOPIC_SAMPLES,
            Record::Labels(_) => TOPIC_LABELS,
            Record::Event(_) => TOPIC_EVENTS,
            Record::Intervals(_) => TOPIC_INTERVALS,
            Record::Oscillators(_) => TOPIC_OSCILLATORS,
            Record::Joints(_) => TOPIC_JOINTS,
            Record::RobotState(_) => TOPIC_ROBOT_STATE,
            Record::Command(_) => TOPIC_COMMANDS,
            Record::Output(_) => TOPIC_OUTPUT,
            Record::Training(_) => TOPIC_TRAINING,
            Record::TruthSpike(_) => TOPIC_TRUTH_SPIKES,
            Record::TruthBurst(_) => TOPIC_TRUTH_BURSTS,
            Record::Health(h) => return Cow::Owned(health_topic(&h.stage)),
            Record::Stall(_) => TOPIC_STALLS,
        })
    }

    pub fn kind(&self) -> RecordKind {
        match self {
            Record::RunInfo(_) => RecordKind::RunInfo,
            Record::Samples(_) => RecordKind::Samples,
            Record::Labels(_) => RecordKind::Labels,
            Record::Event(_) => RecordKind::Event,
            Record::Intervals(_) => RecordKind::Intervals,
            Record::Oscillators(_) => RecordKind::Oscillators,
            Record::Joints(_) => RecordKind::Joints,
            Record::RobotState(_) => RecordKind::RobotState,
            Record::Command(_) => RecordKind::Command,
            Record::Output(_) => RecordKind::Output,
            Record::Training(_) => RecordKind::Training,
            Record::TruthSpike(_) => RecordKind::TruthSpike,
            Record::TruthBurst(_) => RecordKind::TruthBurst,
            Record::Health(_) => RecordKind::Health,
            Record::Stall(_) => RecordKind::Stall,
        }
    }

    /// Serialises the inner struct (untagged: the topic says what it is).
    pub(crate) fn write_json(&self, out: &mut Vec<u8>) -> Result<(), serde_json::Error> {
        match self {
            Record::RunInfo(r) => serde_json::to_writer(out, r),
            Record::Samples(r) => serde_json::to_writer(out, r),
            Record::Labels(r) => serde_json::to_writer(out, r),
            Record::Event(r) => serde_json::to_writer(out, r),
            Record::Intervals(r) => serde_json::to_writer(out, r),
            Record::Oscillators(r) => serde_json::to_writer(out, r),
            Record::Joints(r) => serde_json::to_writer(out, r),
            Record::RobotState(r) => serde_json::to_writer(out, r),
            Record::Command(r) => serde_json::to_writer(out, r),
            Record::Output(r) => serde_json::to_writer(out, r),
            Record::Training(r) => serde_json::to_writer(out, r),
            Record::TruthSpike(r) => serde_json::to_writer(out, r),
            Record::TruthBurst(r) => serde_json::to_writer(out, r),
            Record::Health(r) => serde_json::to_writer(out, r),
            Record::Stall(r) => serde_json::to_writer(out, r),
        }
    }

    /// Decodes a message of a known kind.
    pub(crate) fn from_json(kind: RecordKind, data: &[u8]) -> Result<Self, serde_json::Error> {
        Ok(match kind {
            RecordKind::RunInfo => Record::RunInfo(serde_json::from_slice(data)?),
            RecordKind::Samples => Record::Samples(serde_json::from_slice(data)?),
            RecordKind::Labels => Record::Labels(serde_json::from_slice(data)?),
            RecordKind::Event => Record::Event(serde_json::from_slice(data)?),
            RecordKind::Intervals => Record::Intervals(serde_json::from_slice(data)?),
            RecordKind::Oscillators => Record::Oscillators(serde_json::from_slice(data)?),
            RecordKind::Joints => Record::Joints(serde_json::from_slice(data)?),
            RecordKind::RobotState => Record::RobotState(serde_json::from_slice(data)?),
            RecordKind::Command => Record::Command(serde_json::from_slice(data)?),
            RecordKind::Output => Record::Output(serde_json::from_slice(data)?),
            RecordKind::Training => Record::Training(serde_json::from_slice(data)?),
            RecordKind::TruthSpike => Record::TruthSpike(serde_json::from_slice(data)?),
            RecordKind::TruthBurst => Record::TruthBurst(serde_json::from_slice(data)?),
            RecordKind::Health => Record::Health(serde_json::from_slice(data)?),
            RecordKind::Stall => Record::Stall(serde_json::from_slice(data)?),
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    pub(crate) fn trace() -> TraceRecord {
        TraceRecord {
            origin_sample: 7,
            t_acq_ns: 100,
            stamps: vec![StampRecord {
                stage: "acquire".into(),
                recv_ns: 110,
                pub_ns: 120,
            }],
        }
    }

    fn all_kinds_samples() -> Vec<Record> {
        vec![
            Record::RunInfo(RunInfoRecord {
                hybrot_version: "0.1.0".into(),
                config_file: "a.toml".into(),
                config_toml: "x = 1".into(),
                sample_rate_hz: 10_000.0,
                channels: vec!["extracellular".into()],
                card: "sim".into(),
                card_timing: "software".to_string(),
                started_ns: 5,
                classifier: "mlp".into(),
                model_file: "m.json".into(),
                replay_of: "live.mcap".into(),
                replay_speed: "max".into(),
                open_loop: true,
                conversions: BTreeMap::from([(
                    "extracellular".to_string(),
                    hybrot_algo::codes::CodeConversion::new(65535, 32768.0, &[0.0, 3e-4, 1e-12])
                        .expect("a valid conversion"),
                )]),
            }),
            Record::Samples(SamplesRecord {
                first_sample: 0,
                count: 2,
                t_first_ns: 1,
                t_acq_ns: 2,
                channels: BTreeMap::from([("extracellular".to_string(), vec![0.5, -0.25])]),
            }),
            Record::Labels(LabelRunRecord {
                neuron: "noise".into(),
                first_sample: 0,
                last_sample: 9,
            }),
            Record::Event(BurstEventRecord {
                seq: 1,
                neuron: "LP".into(),
                onset_sample: 10,
                decided_sample: 20,
                t_acq_onset_ns: 1,
                t_acq_ns: 2,
                t_pub_ns: 3,
                trace: trace(),
            }),
            Record::Intervals(IntervalsRecord {
                cycle_onset_sample: 1,
                py_onset_sample: 2,
                pd_onset_sample: 3,
                next_lp_onset_sample: 4,
                period_s: 1.25,
                lp_pd_s: 0.5,
                py_pd_s: 0.25,
                trace: trace(),
            }),
            Record::Command(CommandRecord {
                seq: 2,
                kind: "pulse".into(),
                current_na: 1.5,
                duration_ns: 10,
                cause_onset_sample: Some(10),
                t_acq_onset_ns: None,
                trace: trace(),
            }),
            Record::Output(OutputRecord {
                seq: 3,
                current_na: 1.5,
                volts: 0.15,
                channel: 0,
                t_write_ns: 99,
                cause_onset_sample: None,
                t_acq_onset_ns: None,
                clamped: false,
                reason: "watchdog".into(),
                trace: trace(),
            }),
            Record::TruthSpike(TruthSpikeRecord {
                neuron: "PD".into(),
                sample: 4,
            }),
            Record::TruthBurst(TruthBurstRecord {
                neuron: "PD".into(),
                onset_sample: 4,
                offset_sample: 40,
            }),
            Record::Oscillators(OscillatorsRecord {
                seq: 4,
                rotation: "forward".into(),
                t_ns: 5,
                dt_s: 0.01,
                cycles: 11,
                calibrated: true,
                frequency_multiple: 1.25,
                hip: OscillatorRecord {
                    phase_rad: 1.0,
                    r: 0.25,
                    x: 0.0,
                    theta: 0.5,
                    amplitude_multiple: 0.75,
                },
                knee1: OscillatorRecord {
                    phase_rad: 2.0,
                    r: 0.5,
                    x: 0.0,
                    theta: -0.25,
                    amplitude_multiple: 1.5,
                },
                knee2: OscillatorRecord {
                    phase_rad: 2.0,
                    r: 0.5,
                    x: 0.0,
                    theta: -0.25,
                    amplitude_multiple: 1.5,
                },
                trace: trace(),
            }),
            Record::Joints(JointsRecord {
                seq: 4,
                rotation: "none".into(),
                t_ns: 5,
                calibrated: false,
                hip_left_rad: 0.125,
                hip_right_rad: -0.125,
                knee1_rad: 0.25,
                knee2_rad: 0.25,
                trace: trace(),
            }),
            Record::RobotState(RobotStateRecord {
                seq: 5,
                rotation: "forward".into(),
                source: "sim".into(),
                t_ns: 6,
                joint_seq: Some(4),
                fallen: true,
                falls: 2,
                gyro_rad: -0.875,
                servo_hip_left_rad: 0.125,
                servo_hip_right_rad: -0.125,
                servo_knee_left_rad: 0.25,
                servo_knee_right_rad: 0.5,
                x_m: 0.75,
                y_m: 0.0625,
                distance_m: 0.5,
                trace: trace(),
            }),
            Record::Stall(StallRecord {
                t_ns: 1,
                period_ns: 1_000_000,
                wakeups: 999,
                late_over_1ms: 1,
                late_total_ns: 2_000_000,
                max_late_ns: 2_000_000,
                span_ns: 1_000_000_000,
            }),
            Record::Health(HealthRecord {
                stage: "fsm".into(),
                pid: 1,
                t_ns: 2,
                uptime_ns: 3,
                messages_in: 4,
                messages_out: 5,
                drops: 6,
                missed_deadlines: 7,
                ring_overflows: 8,
                card_overruns: 0,
                clock_drift_ppm: 0.0,
                restarts: 9,
                last_sample: 10,
                unwritten: 0,
                latency_count: 0,
                latency_p50_ns: 0,
                latency_p99_ns: 0,
                latency_max_ns: 0,
                recorded_bytes: 0,
                disk_free_bytes: 0,
            }),
        ]
    }

    #[test]
    fn json_round_trip_and_topic_kind_agree() {
        for record in all_kinds_samples() {
            let mut buf = Vec::new();
            record.write_json(&mut buf).expect("serialise");
            let kind = RecordKind::from_topic(&record.topic()).expect("known topic");
            assert_eq!(kind, record.kind());
            assert_eq!(Record::from_json(kind, &buf).expect("decode"), record);
        }
    }

    /// Checks `value` against the parts of JSON Schema the derived schemas use
    /// (type, properties, required, items, additionalProperties, minimum), and
    /// that an object has exactly the schema's properties, all of them required.
    fn conforms(schema: &Value, value: &Value, at: &str) -> Result<(), String> {
        if let Some(t) = schema.get("type") {
            let types: Vec<&str> = match t {
                Value::String(t) => vec![t.as_str()],
                Value::Array(ts) => ts.iter().filter_map(Value::as_str).collect(),
                other => return Err(format!("{at}: odd type {other}")),
            };
            let ok = types.iter().any(|t| match *t {
                "null" => value.is_null(),
                "boolean" => value.is_boolean(),
                "string" => value.is_string(),
                "integer" => value.is_u64() || value.is_i64(),
                "number" => value.is_number(),
                "array" => value.is_array(),
                "object" => value.is_object(),
                _ => false,
            });
            if !ok {
                return Err(format!("{at}: {value} is not of type {types:?}"));
            }
        } else {
            return Err(format!("{at}: the schema gives no type"));
        }
        if let (Some(min), Some(v)) = (
            schema.get("minimum").and_then(Value::as_f64),
            value.as_f64(),
        ) {
            if v < min {
                return Err(format!("{at}: {v} < minimum {min}"));
            }
        }
        match value {
            Value::Object(fields) => {
                if let Some(props) = schema.get("properties").and_then(Value::as_object) {
                    let mut want: Vec<&String> = props.keys().collect();
                    let mut got: Vec<&String> = fields.keys().collect();
                    want.sort();
                    got.sort();
                    if want != got {
                        return Err(format!("{at}: properties {want:?}, fields {got:?}"));
                    }
                    let mut required: Vec<&str> = schema
                        .get("required")
                        .and_then(Value::as_array)
                        .map(|r| r.iter().filter_map(Value::as_str).collect())
                        .unwrap_or_default();
                    required.sort();
                    let got: Vec<&str> = got.iter().map(|s| s.as_str()).collect();
                    if required != got {
                        return Err(format!("{at}: required {required:?}, fields {got:?}"));
                    }
                    for (name, v) in fields {
                        conforms(&props[name], v, &format!("{at}.{name}"))?;
                    }
                } else if let Some(extra) = schema.get("additionalProperties") {
                    for (name, v) in fields {
                        conforms(extra, v, &format!("{at}.{name}"))?;
                    }
                } else {
                    return Err(format!("{at}: an object schema without properties"));
                }
            }
            Value::Array(items) => {
                let Some(item) = schema.get("items") else {
                    return Err(format!("{at}: an array schema without items"));
                };
                for (i, v) in items.iter().enumerate() {
                    conforms(item, v, &format!("{at}[{i}]"))?;
                }
            }
            _ => {}
        }
        Ok(())
    }

    #[test]
    fn every_record_conforms_to_its_derived_schema() {
        let mut kinds = std::collections::HashSet::new();
        for record in all_kinds_samples() {
            let mut buf = Vec::new();
            record.write_json(&mut buf).expect("serialise");
            let value: Value = serde_json::from_slice(&buf).expect("json");
            let schema = record.kind().json_schema();
            let name = record.kind().schema_name();
            assert_eq!(
                schema["$schema"],
                "https://json-schema.org/draft/2020-12/schema"
            );
            assert_eq!(
                Some(schema["title"].as_str().unwrap_or("")),
                name.strip_prefix("hybrot.")
            );
            assert!(
                schema.get("$defs").is_none(),
                "{name}: nested types are inlined"
            );
            conforms(&schema, &value, name).unwrap_or_else(|e| panic!("{e}\n{schema:#}"));
            for (field, prop) in schema["properties"].as_object().expect("properties") {
                assert!(
                    prop.get("description").is_some(),
                    "{name}.{field} has no doc comment"
                );
            }
            kinds.insert(record.kind());
        }
        assert_eq!(kinds.len(), 14, "one example of every kind");
    }

    #[test]
    fn schemas_say_null_for_floats_and_options_and_reject_wrong_types() {
        let schema = RecordKind::Intervals.json_schema();
        let nan = Record::Intervals(IntervalsRecord {
            cycle_onset_sample: 1,
            py_onset_sample: 2,
            pd_onset_sample: 3,
            next_lp_onset_sample: 4,
            period_s: f64::NAN,
            lp_pd_s: f64::INFINITY,
            py_pd_s: 0.25,
            trace: trace(),
        });
        let mut buf = Vec::new();
        nan.write_json(&mut buf).expect("serialise");
        let mut value: Value = serde_json::from_slice(&buf).expect("json");
        assert!(value["period_s"].is_null());
        conforms(&schema, &value, "intervals").expect("NaN as null conforms");
        // The validator does fail: a string for an integer, a missing and an
        // extra field, a negative sample.
        let mut wrong = value.clone();
        wrong["trace"]["stamps"][0]["recv_ns"] = Value::from("110");
        assert!(conforms(&schema, &wrong, "x")
            .unwrap_err()
            .contains("recv_ns"));
        let mut wrong = value.clone();
        wrong.as_object_mut().expect("object").remove("py_pd_s");
        assert!(conforms(&schema, &wrong, "x").is_err());
        let mut wrong = value.clone();
        wrong["extra"] = Value::from(1);
        assert!(conforms(&schema, &wrong, "x").is_err());
        value["pd_onset_sample"] = Value::from(-1);
        assert!(conforms(&schema, &value, "x").is_err());
        // Options are nullable integers; samples map names to nullable floats.
        let out = RecordKind::Output.json_schema();
        assert_eq!(
            out["properties"]["cause_onset_sample"]["type"],
            serde_json::json!(["integer", "null"])
        );
        let samples = RecordKind::Samples.json_schema();
        assert_eq!(
            samples["properties"]["channels"]["additionalProperties"]["items"]["type"],
            serde_json::json!(["number", "null"])
        );
        // Doc comments become descriptions.
        let health = RecordKind::Health.json_schema();
        assert!(health["properties"]["card_overruns"]["description"]
            .as_str()
            .is_some_and(|d| d.contains("overruns")));
    }

    #[test]
    fn option_none_is_written_as_null() {
        let rec = all_kinds_samples().remove(6);
        let mut buf = Vec::new();
        rec.write_json(&mut buf).expect("serialise");
        let value: Value = serde_json::from_slice(&buf).expect("json");
        assert!(value["cause_onset_sample"].is_null());
    }

    #[test]
    fn nan_survives_as_null() {
        let mut rec = IntervalsRecord {
            cycle_onset_sample: 1,
            py_onset_sample: 2,
            pd_onset_sample: 3,
            next_lp_onset_sample: 4,
            period_s: f64::NAN,
            lp_pd_s: 0.5,
            py_pd_s: 0.25,
            trace: trace(),
        };
        let mut buf = Vec::new();
        Record::Intervals(rec.clone())
            .write_json(&mut buf)
            .expect("serialise");
        let Record::Intervals(back) =
            Record::from_json(RecordKind::Intervals, &buf).expect("decode")
        else {
            panic!("wrong kind");
        };
        assert!(back.period_s.is_nan());
        rec.period_s = back.period_s;
        assert_ne!(back, rec, "NaN never compares equal");
        assert_eq!(back.lp_pd_s, 0.5);
    }

    #[test]
    fn health_topics() {
        assert_eq!(health_topic("inject"), "/stages/inject/health");
        assert_eq!(health_topic_stage("/stages/inject/health"), Some("inject"));
        assert_eq!(health_topic_stage("/stages//health"), None);
        assert_eq!(health_topic_stage("/stages/a/b/health"), None);
        assert_eq!(RecordKind::from_topic("/other"), None);
    }
}
