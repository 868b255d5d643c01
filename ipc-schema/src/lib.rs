//! Zero-copy payloads exchanged between Hybrot stages over iceoryx2.
//!
//! Every payload is `#[repr(C)]`, holds no heap data, derives iceoryx2's
//! `ZeroCopySend` and carries an explicit `#[type_name]` so that processes
//! built from different crates agree on the type. Every payload starts with a
//! [`TraceHeader`]: the sample that caused it, that sample's acquisition time,
//! and one [`StageStamp`] per stage it crossed, so the latency of every hop can
//! be read from the last message of a causal chain.
//!
//! Service names live in [`service`]; the settings each service is declared
//! with live in the runtime crate, the one place that opens services.
//!
//! The trace of a message that crossed two stages:
//!
//! ```
//! use hybrot_ipc_schema::{service, Stage, TraceHeader};
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let mut trace = TraceHeader::new(42, 1_000); // caused by sample 42, acquired at t = 1 µs
//! trace.push_stamp(Stage::Acquire, 1_500, 2_000);
//! trace.push_stamp(Stage::Window, 2_600, 3_000);
//! assert_eq!(trace.stamps().len(), 2);
//! let window = trace.stamp_of(Stage::Window).ok_or("no window stamp")?;
//! assert_eq!(window.recv_ns - trace.stamps()[0].pub_ns, 600); // acquire → window hop
//! assert_eq!(service::health(Stage::Window.name()), "hybrot/stages/window/health");
//! # Ok(())
//! # }
//! ```

use hybrot_algo::codes::{CodeConversion, MAX_COEFFICIENTS};
use iceoryx2::prelude::*;

/// The types whose wire values (`as_u8` / `from_u8`) the payloads' `u8` fields
/// carry, defined once in `hybrot-algo` and re-exported here for the stages.
pub use hybrot_algo::{Label, LabelRotation, WriteReason};

/// A payload for which every byte pattern is a valid value: only integers,
/// floats and arrays of them, no `bool`, enum or padding-sensitive field. The
/// runtime lets a publisher write such a payload in place, in the slot it was
/// loaned, whatever the slot held before.
///
/// # Safety
/// Implement only for `#[repr(C)]` types made of integers, floats and arrays
/// of those (and of other `PlainData` types).
pub unsafe trait PlainData: Copy {}

/// Most analog input channels one block carries, most samples one block
/// carries (6.4 ms at 10 kHz), most values (samples × channels) in one block,
/// longest analysis window a [`Window`] carries: `hybrot_algo::payload`'s,
/// which the configuration checks a file against.
pub use hybrot_algo::payload::{
    block_samples_for, MAX_BLOCK_SAMPLES, MAX_BLOCK_VALUES, MAX_CHANNELS, MAX_WINDOW_SAMPLES,
};
/// Most stage stamps one trace header carries.
pub const MAX_STAMPS: usize = 8;
/// Marker for "no sample" in `u64` sample-index fields.
pub const NO_SAMPLE: u64 = u64::MAX;

/// Service names, one per topic. Each pub-sub service has a doorbell of the
/// same name (`hybrot_runtime::doorbell`) that wakes subscribers that wait.
pub mod service {
    pub const ACQ_SAMPLES: &str = "hybrot/acq/samples";
    pub const TRUTH: &str = "hybrot/truth";
    pub const WINDOW_SAMPLES: &str = "hybrot/window/samples";
    pub const WINDOW_WINDOWS: &str = "hybrot/window/windows";
    pub const CLASSIFY_LABELS: &str = "hybrot/classify/labels";
    pub const FSM_EVENTS: &str = "hybrot/fsm/events";
    pub const CONTROL_INTERVALS: &str = "hybrot/control/intervals";
    pub const CONTROL_COMMANDS: &str = "hybrot/control/commands";
    pub const CONTROL_OSCILLATORS: &str = "hybrot/control/oscillators";
    pub const CONTROL_JOINTS: &str = "hybrot/control/joints";
    /// Each robot's state (simulated or real), one message per robot and step.
    pub const ROBOT_STATE: &str = "hybrot/robot/state";
    pub const INJECT_OUTPUT: &str = "hybrot/inject/output";
    /// The classify stage's live training (`hybrot up --train-for`): one message
    /// at each change of phase (collecting, training, switched, refused).
    pub const CLASSIFY_TRAINING: &str = "hybrot/classify/training";
    /// What card the acquisition stage opened, sent once it is open.
    pub const ACQ_CARD: &str = "hybrot/acq/card";
    /// Which samples the classify stage must see at once, in z units (the
    /// threshold classifier's decision points; `hybrot_algo::wake`).
    pub const CLASSIFY_WAKE: &str = "hybrot/classify/wake";
    /// The same rule in the card's units (the window stage converts it with its
    /// calibration), which acquisition's card reader runs over every tick.
    pub const WINDOW_WAKE: &str = "hybrot/window/wake";
    /// Replay only: the sample up to which the FSM has published every event.
    pub const FSM_PROGRESS: &str = "hybrot/fsm/progress";
    /// Replay only: the sample time up to which control has sent every command.
    pub const CONTROL_PROGRESS: &str = "hybrot/control/progress";

    /// The health service of one stage: `hybrot/stages/<name>/health`.
    pub fn health(stage: &str) -> String {
        format!("hybrot/stages/{stage}/health")
    }
}

/// The stages of the pipeline, as they appear in stamps and health reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u8)]
pub enum Stage {
    Acquire = 1,
    Window = 2,
    Classify = 3,
    Fsm = 4,
    Control = 5,
    Inject = 6,
    Record = 7,
    /// The robot: the simulated NeuroBip or the link to the real one.
    Robot = 8,
}

impl Stage {
    pub const ALL: [Stage; 8] = [
        Stage::Acquire,
        Stage::Window,
        Stage::Classify,
        Stage::Fsm,
        Stage::Control,
        Stage::Inject,
        Stage::Record,
        Stage::Robot,
    ];

    /// The stage's short name, as in binary names (`hybrot-<name>`) and topics.
    pub fn name(self) -> &'static str {
        match self {
            Stage::Acquire => "acquire",
            Stage::Window => "window",
            Stage::Classify => "classify",
            Stage::Fsm => "fsm",
            Stage::Control => "control",
            Stage::Inject => "inject",
            Stage::Record => "record",
            Stage::Robot => "robot",
        }
    }

    pub fn from_u8(v: u8) -> Option<Stage> {
        Stage::ALL.into_iter().find(|s| *s as u8 == v)
    }

    pub fn from_name(name: &str) -> Option<Stage> {
        Stage::ALL.into_iter().find(|s| s.name() == name)
    }
}

/// When one stage received the message that caused its output and when it
/// published that output (CLOCK_MONOTONIC, ns). Acquisition stamps its
/// publication only (`recv_ns` is the ring pop).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("hybrot::StageStamp")]
#[repr(C)]
pub struct StageStamp {
    pub stage: u8,
    pub _reserved: [u8; 7],
    pub recv_ns: u64,
    pub pub_ns: u64,
}

/// The causal trace every payload starts with.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("hybrot::TraceHeader")]
#[repr(C)]
pub struct TraceHeader {
    /// Index, counted from acquisition start, of the newest sample that caused this message.
    pub origin_sample: u64,
    /// CLOCK_MONOTONIC time at which `origin_sample` was acquired.
    pub t_acq_ns: u64,
    pub stamp_count: u32,
    pub _reserved: u32,
    pub stamps: [StageStamp; MAX_STAMPS],
}

impl TraceHeader {
    pub fn new(origin_sample: u64, t_acq_ns: u64) -> Self {
        Self {
            origin_sample,
            t_acq_ns,
            ..Self::default()
        }
    }

    /// Appends one stage's stamp; a full header keeps its first stamps, since
    /// the chain's head is what hop latencies are read from.
    pub fn push_stamp(&mut self, stage: Stage, recv_ns: u64, pub_ns: u64) {
        let i = self.stamp_count as usize;
        if i < MAX_STAMPS {
            self.stamps[i] = StageStamp {
                stage: stage as u8,
                _reserved: [0; 7],
                recv_ns,
                pub_ns,
            };
            self.stamp_count += 1;
        }
    }

    /// The stamps in use, oldest first.
    pub fn stamps(&self) -> &[StageStamp] {
        let n = (self.stamp_count as usize).min(MAX_STAMPS);
        &self.stamps[..n]
    }

    /// The stamp a given stage left, if any.
    pub fn stamp_of(&self, stage: Stage) -> Option<&StageStamp> {
        self.stamps().iter().find(|s| s.stage == stage as u8)
    }
}

/// A block of consecutive samples of every channel, raw (acquisition) or
/// normalised (window stage). Its size is fixed whatever the channel count:
/// `values` holds [`MAX_BLOCK_VALUES`], channel-major, each channel a column
/// of [`SampleBlock::capacity`] samples (64 up to four channels, 32 at eight).
/// Set `channel_count` before writing the columns: it fixes where each lies.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("hybrot::SampleBlock")]
#[repr(C)]
pub struct SampleBlock {
    pub trace: TraceHeader,
    /// Index of the first sample of each column, counted from acquisition start.
    pub first_sample: u64,
    pub len: u32,
    pub channel_count: u32,
    /// Acquisition time of each sample (CLOCK_MONOTONIC, ns).
    pub t_acq_ns: [u64; MAX_BLOCK_SAMPLES],
    /// Channel-major samples: channel `c`'s column starts at
    /// `c * capacity()` (volts raw, z-units normalised).
    pub values: [f32; MAX_BLOCK_VALUES],
}

impl Default for SampleBlock {
    fn default() -> Self {
        Self {
            trace: TraceHeader::default(),
            first_sample: 0,
            len: 0,
            channel_count: 0,
            t_acq_ns: [0; MAX_BLOCK_SAMPLES],
            values: [0.0; MAX_BLOCK_VALUES],
        }
    }
}

impl SampleBlock {
    #[inline]
    pub fn len(&self) -> usize {
        (self.len as usize).min(self.capacity())
    }

    #[inline]
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    #[inline]
    pub fn channels(&self) -> usize {
        (self.channel_count as usize).min(MAX_CHANNELS)
    }

    /// Most samples the block holds at its channel count.
    #[inline]
    pub fn capacity(&self) -> usize {
        block_samples_for(self.channels())
    }

    /// The samples of one channel (empty past the channel count).
    #[inline]
    pub fn channel(&self, c: usize) -> &[f32] {
        if c >= self.channels() {
            return &[];
        }
        let start = c * self.capacity();
        &self.values[start..start + self.len()]
    }

    /// Sample `i` of channel `c` (0 outside the block).
    #[inline]
    pub fn value(&self, c: usize, i: usize) -> f32 {
        if c < self.channels() && i < self.len() {
            self.values[c * self.capacity() + i]
        } else {
            0.0
        }
    }

    /// The whole column of one channel, [`Self::capacity`] samples, to write
    /// into (empty past the channel count).
    #[inline]
    pub fn column_mut(&mut self, c: usize) -> &mut [f32] {
        if c >= self.channels() {
            return &mut [];
        }
        let capacity = self.capacity();
        let start = c * capacity;
        &mut self.values[start..start + capacity]
    }

    /// Index of the block's newest sample.
    #[inline]
    pub fn last_sample(&self) -> u64 {
        self.first_sample + (self.len() as u64).saturating_sub(1)
    }
}

/// One analysis window of one channel, centred on its maximum.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("hybrot::Window")]
#[repr(C)]
pub struct Window {
    pub trace: TraceHeader,
    /// Index of the first sample of the window before centring.
    pub first_sample: u64,
    /// Index of the sample that holds the maximum (now at `len / 2`).
    pub peak_sample: u64,
    pub channel: u32,
    pub len: u32,
    /// How far the window was shifted to centre it (positive: moved left).
    pub shift: i32,
    pub _reserved: u32,
    pub values: [f32; MAX_WINDOW_SAMPLES],
}

impl Default for Window {
    fn default() -> Self {
        Self {
            trace: TraceHeader::default(),
            first_sample: 0,
            peak_sample: 0,
            channel: 0,
            len: 0,
            shift: 0,
            _reserved: 0,
            values: [0.0; MAX_WINDOW_SAMPLES],
        }
    }
}

/// Labels given by a classifier, each for one sample (threshold method) or
/// one window (later methods), in order.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("hybrot::LabelBlock")]
#[repr(C)]
pub struct LabelBlock {
    pub trace: TraceHeader,
    pub len: u32,
    /// [`LABELS_PER_SAMPLE`] (threshold method: consecutive samples) or
    /// [`LABELS_PER_WINDOW`] (trained sorters: one label per window or per spike,
    /// at its peak).
    pub granularity: u32,
    /// [`Label`] as `u8` ([`Label::as_u8`]).
    pub labels: [u8; MAX_BLOCK_SAMPLES],
    /// The sample each label speaks for.
    pub samples: [u64; MAX_BLOCK_SAMPLES],
    /// Acquisition time of that sample.
    pub t_acq_ns: [u64; MAX_BLOCK_SAMPLES],
}

/// [`LabelBlock::granularity`]: one label per consecutive sample.
pub const LABELS_PER_SAMPLE: u32 = 0;
/// [`LabelBlock::granularity`]: one label per analysis window (at the window's peak)
/// or per detected spike (at the spike's peak), decided at the trace's origin.
pub const LABELS_PER_WINDOW: u32 = 1;

impl Default for LabelBlock {
    fn default() -> Self {
        Self {
            trace: TraceHeader::default(),
            len: 0,
            granularity: LABELS_PER_SAMPLE,
            labels: [0; MAX_BLOCK_SAMPLES],
            samples: [0; MAX_BLOCK_SAMPLES],
            t_acq_ns: [0; MAX_BLOCK_SAMPLES],
        }
    }
}

impl LabelBlock {
    pub fn len(&self) -> usize {
        (self.len as usize).min(MAX_BLOCK_SAMPLES)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// One burst onset accepted by the sequence FSM.
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("hybrot::BurstEvent")]
#[repr(C)]
pub struct BurstEvent {
    pub trace: TraceHeader,
    pub seq: u64,
    /// [`Label`] as `u8` ([`Label::as_u8`]).
    pub neuron: u8,
    pub _reserved: [u8; 7],
    /// First sample of the run of detections that was accepted.
    pub onset_sample: u64,
    /// Newest sample whose arrival produced the decision.
    pub decided_sample: u64,
    /// Acquisition time of `onset_sample`.
    pub t_acq_onset_ns: u64,
    /// Acquisition time of `decided_sample`.
    pub t_acq_ns: u64,
    pub t_pub_ns: u64,
}

/// Replay only: how far a stage's output is complete. A stage that runs on
/// sample time (control, inject) may advance its clock to `t_ns` once it has
/// this from its upstream stage: everything for earlier samples was sent before.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("hybrot::Progress")]
#[repr(C)]
pub struct Progress {
    /// Every message for samples up to and including this one was sent.
    pub sample: u64,
    /// The same instant on the sample clock (ns from the replay's origin).
    pub t_ns: u64,
}

/// A [`hybrot_algo::wake::WakeRule`] on the wire: which ticks acquisition sends
/// down the pipeline at once. Converted in [`WakeRuleMsg::new`] and
/// [`WakeRuleMsg::rule`] only.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("hybrot::WakeRuleMsg")]
#[repr(C)]
pub struct WakeRuleMsg {
    /// Per channel: a rise above this is a trigger (NaN: none).
    pub above: [f32; MAX_CHANNELS],
    /// Per channel: the tick this many after the last one above is a trigger (0: none).
    pub quiet_ticks: [u32; MAX_CHANNELS],
    /// Bit `k`: the tick `k` after a trigger goes out at once.
    pub offsets: u32,
    pub _reserved: u32,
}

/// Bit for bit, so that a rule with unused (NaN) levels equals itself.
impl PartialEq for WakeRuleMsg {
    fn eq(&self, other: &Self) -> bool {
        self.above.map(f32::to_bits) == other.above.map(f32::to_bits)
            && self.quiet_ticks == other.quiet_ticks
            && self.offsets == other.offsets
    }
}

impl WakeRuleMsg {
    pub fn new(rule: &hybrot_algo::wake::WakeRule) -> Self {
        Self {
            above: rule.channels.map(|c| c.above),
            quiet_ticks: rule.channels.map(|c| c.quiet_ticks),
            offsets: rule.offsets,
            _reserved: 0,
        }
    }

    pub fn rule(&self) -> hybrot_algo::wake::WakeRule {
        let mut rule = hybrot_algo::wake::WakeRule::NONE;
        for (c, trigger) in rule.channels.iter_mut().enumerate() {
            trigger.above = self.above[c];
            trigger.quiet_ticks = self.quiet_ticks[c];
        }
        rule.offsets = self.offsets;
        rule
    }
}

/// The intervals of one complete LP → PY → PD cycle.
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("hybrot::CycleIntervals")]
#[repr(C)]
pub struct CycleIntervals {
    pub trace: TraceHeader,
    /// LP onset that opened the cycle.
    pub cycle_onset_sample: u64,
    pub py_onset_sample: u64,
    pub pd_onset_sample: u64,
    /// LP onset that closed the cycle (and opens the next).
    pub next_lp_onset_sample: u64,
    pub period_s: f64,
    pub lp_pd_s: f64,
    pub py_pd_s: f64,
}

/// The three coupled oscillators (index 0 hip, 1 knee 1, 2 knee 2) after one
/// control step, with the invariant controller's multiples in force.
///
/// The trace names the newest burst event the controller had seen (its
/// decided sample and acquisition time) and one control stamp: `recv_ns` is
/// the step's scheduled time, `pub_ns` the publish time.
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("hybrot::OscillatorStates")]
#[repr(C)]
pub struct OscillatorStates {
    pub trace: TraceHeader,
    /// Step number, shared with the [`JointTargets`] of the same step.
    pub seq: u64,
    /// CLOCK_MONOTONIC time of the step.
    pub t_ns: u64,
    /// Euler step used (s), after the cap.
    pub dt_s: f64,
    /// Complete cycles the controller has seen.
    pub cycles: u64,
    /// [`LabelRotation`] as `u8` ([`LabelRotation::as_u8`]).
    pub rotation: u8,
    /// 1 once the controller's calibration is complete.
    pub calibrated: u8,
    pub _reserved: [u8; 6],
    pub frequency_multiple: f64,
    pub amplitude_multiples: [f64; 3],
    /// φ (rad, unwrapped).
    pub phase_rad: [f64; 3],
    /// r (rad).
    pub r: [f64; 3],
    /// x (rad).
    pub x: [f64; 3],
    /// θ = x + r·sin(φ + initial phase) (rad).
    pub theta: [f64; 3],
}

/// The four servo targets of one control step (rad, 0 = vertical).
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("hybrot::JointTargets")]
#[repr(C)]
pub struct JointTargets {
    pub trace: TraceHeader,
    pub seq: u64,
    pub t_ns: u64,
    /// [`LabelRotation`] as `u8` ([`LabelRotation::as_u8`]).
    pub rotation: u8,
    /// 1 once the controller's calibration is complete.
    pub calibrated: u8,
    pub _reserved: [u8; 6],
    /// +θ_hip.
    pub hip_left_rad: f64,
    /// −θ_hip.
    pub hip_right_rad: f64,
    pub knee1_rad: f64,
    pub knee2_rad: f64,
}

/// One robot's state after a step of the robot stage (simulated NeuroBip or the
/// real one over UDP), published at >= 50 Hz per robot.
///
/// `trace` is the trace of the joint message the robot was following (with the
/// robot stage's stamp appended), so the latency from a neural event to the
/// robot's motion can be read from it; `joint_seq` is that message's `seq`
/// (`NO_SAMPLE` before the first one).
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("hybrot::RobotState")]
#[repr(C)]
pub struct RobotState {
    pub trace: TraceHeader,
    pub seq: u64,
    /// CLOCK_MONOTONIC time of the step (live) or the sample clock (replay).
    pub t_ns: u64,
    /// `seq` of the applied [`JointTargets`], or [`NO_SAMPLE`].
    pub joint_seq: u64,
    /// [`LabelRotation`] as `u8`, as on the joints topic.
    pub rotation: u8,
    /// 1 from the step the robot fell until it is respawned.
    pub fallen: u8,
    /// 0 simulated, 1 the real robot over UDP.
    pub source: u8,
    pub _reserved: [u8; 5],
    /// Falls so far.
    pub falls: u64,
    /// Hip body angle to the vertical (rad, signed).
    pub gyro_rad: f64,
    /// Servo angles [hip left, hip right, knee left, knee right] (rad).
    pub servo_rad: [f64; 4],
    /// Hip position (m; x forward, y up).
    pub x_m: f64,
    pub y_m: f64,
    /// Walked since the last respawn (m).
    pub distance_m: f64,
}

/// What a command asks of the output.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum CommandKind {
    /// Keep-alive: nothing new, but the controller is alive (feeds the watchdog).
    Heartbeat = 0,
    /// Inject `current_na` for `duration_ns`, then return to 0.
    Pulse = 1,
    /// Set the output to `current_na` until the next command (passthrough).
    Level = 2,
}

impl CommandKind {
    pub fn from_u8(v: u8) -> Option<CommandKind> {
        match v {
            0 => Some(CommandKind::Heartbeat),
            1 => Some(CommandKind::Pulse),
            2 => Some(CommandKind::Level),
            _ => None,
        }
    }
}

/// A request to the injection stage.
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("hybrot::InjectionCommand")]
#[repr(C)]
pub struct InjectionCommand {
    pub trace: TraceHeader,
    pub seq: u64,
    /// [`CommandKind`] as `u8`.
    pub kind: u8,
    pub _reserved: [u8; 3],
    pub current_na: f32,
    pub duration_ns: u64,
    /// Onset of the burst that caused the command, or [`NO_SAMPLE`].
    pub cause_onset_sample: u64,
    /// Acquisition time of `cause_onset_sample` (0 when none).
    pub t_acq_onset_ns: u64,
    /// When control issued it, on control's clock: monotonic ns live, sample
    /// time in a replay (where inject acts on it at this time, not on arrival).
    pub t_issue_ns: u64,
}

/// One write to the analog output that changed it.
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("hybrot::OutputWrite")]
#[repr(C)]
pub struct OutputWrite {
    pub trace: TraceHeader,
    pub seq: u64,
    /// The current requested after the safety limits.
    pub current_na: f32,
    /// The voltage written to the card.
    pub volts: f32,
    pub t_write_ns: u64,
    /// Onset of the burst that caused the write, or [`NO_SAMPLE`].
    pub cause_onset_sample: u64,
    /// Acquisition time of `cause_onset_sample` (0 when none).
    pub t_acq_onset_ns: u64,
    pub channel: u32,
    /// 1 when a safety limit changed what was asked.
    pub clamped: u8,
    /// Why the output changed: [`WriteReason`] as `u8` ([`WriteReason::as_u8`]).
    pub reason: u8,
    pub _reserved: [u8; 2],
}

/// What a ground-truth record says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum TruthKind {
    Spike = 0,
    Burst = 1,
}

/// Ground truth published by a synthetic card: a spike (`sample`) or a whole
/// burst (`sample` = onset, `offset_sample` = offset), sent once it is over.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("hybrot::TruthEvent")]
#[repr(C)]
pub struct TruthEvent {
    /// [`TruthKind`] as `u8`.
    pub kind: u8,
    /// [`Label`] as `u8` ([`Label::as_u8`]).
    pub neuron: u8,
    pub _reserved: [u8; 6],
    pub sample: u64,
    pub offset_sample: u64,
}

/// A stage's counters, published about once a second.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("hybrot::StageHealth")]
#[repr(C)]
pub struct StageHealth {
    /// [`Stage`] as `u8`.
    pub stage: u8,
    pub _reserved: [u8; 3],
    pub pid: u32,
    pub t_ns: u64,
    pub uptime_ns: u64,
    pub messages_in: u64,
    pub messages_out: u64,
    /// Messages lost: overwritten in a full buffer, or refused.
    pub drops: u64,
    /// Software timing: sampling deadlines missed by more than a period.
    /// Hardware timing: scans read more than a period after they were sampled.
    pub missed_deadlines: u64,
    pub ring_overflows: u64,
    /// Hardware timing: buffer overruns of the card (each one stops acquisition).
    pub card_overruns: u64,
    /// Hardware timing: the card's scan clock against CLOCK_MONOTONIC, parts per
    /// billion (positive: scans further apart than nominal); 0 otherwise.
    pub clock_drift_ppb: i64,
    /// How many times this stage was started again during the run.
    pub restarts: u64,
    /// The newest sample this stage has handled.
    pub last_sample: u64,
    /// The recorder: messages it received and could not write, since a write
    /// failed (a full disk); 0 for every other stage.
    pub unwritten: u64,
    /// The stage's own latency since it started, from an HDR histogram
    /// (`hybrot_algo::latency_histogram`): the FSM's sample to event
    /// (t_pub − t_acq), the injection stage's onset to current (t_write −
    /// t_acq_onset); count 0 for the other stages. Nanoseconds.
    pub latency_count: u64,
    pub latency_p50_ns: u64,
    pub latency_p99_ns: u64,
    pub latency_max_ns: u64,
    /// The recorder: bytes its run's segments hold on disk, and the bytes free
    /// on their filesystem (statvfs), read at the last chunk; 0 elsewhere.
    pub recorded_bytes: u64,
    pub disk_free_bytes: u64,
}

/// Longest card description a [`CardInfo`] carries.
pub const MAX_CARD_TEXT: usize = 120;

/// The card the acquisition stage opened: backend and board
/// (`comedi ni_pcimio pci-6251`), and how its samples are timed.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("hybrot::CardInfo")]
#[repr(C)]
pub struct CardInfo {
    /// UTF-8, `text_len` bytes used.
    pub text: [u8; MAX_CARD_TEXT],
    pub text_len: u32,
    /// [`CardTiming`] as `u8`.
    pub timing: u8,
    pub _reserved: [u8; 3],
    /// Sample (scan) period in use, ns.
    pub period_ns: u64,
    /// Each input's conversion from codes to volts, in input order.
    pub conversions: [ChannelConversion; MAX_CHANNELS],
}

/// One input's [`CodeConversion`] as plain data (`present` 0: none).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("hybrot::ChannelConversion")]
#[repr(C)]
pub struct ChannelConversion {
    pub max_code: u32,
    pub order: u8,
    pub present: u8,
    pub _reserved: [u8; 2],
    pub expansion_origin: f64,
    pub coefficients: [f64; MAX_COEFFICIENTS],
}

impl From<Option<CodeConversion>> for ChannelConversion {
    fn from(c: Option<CodeConversion>) -> Self {
        match c {
            None => Self::default(),
            Some(c) => Self {
                max_code: c.max_code,
                order: c.order,
                present: 1,
                _reserved: [0; 2],
                expansion_origin: c.expansion_origin,
                coefficients: c.coefficients,
            },
        }
    }
}

impl ChannelConversion {
    /// The conversion, checked (`None` when absent or not a valid one).
    pub fn conversion(&self) -> Option<CodeConversion> {
        (self.present != 0).then_some(())?;
        CodeConversion {
            max_code: self.max_code,
            expansion_origin: self.expansion_origin,
            coefficients: self.coefficients,
            order: self.order,
        }
        .validated()
        .ok()
    }
}

impl Default for CardInfo {
    fn default() -> Self {
        Self {
            text: [0; MAX_CARD_TEXT],
            text_len: 0,
            timing: CardTiming::Software as u8,
            _reserved: [0; 3],
            period_ns: 0,
            conversions: [ChannelConversion::default(); MAX_CHANNELS],
        }
    }
}

impl CardInfo {
    /// `description` is cut (at a character boundary) to [`MAX_CARD_TEXT`] bytes;
    /// `conversions` past [`MAX_CHANNELS`] are dropped.
    pub fn new(
        description: &str,
        timing: CardTiming,
        period_ns: u64,
        conversions: &[Option<CodeConversion>],
    ) -> Self {
        let mut end = description.len().min(MAX_CARD_TEXT);
        while !description.is_char_boundary(end) {
            end -= 1;
        }
        let mut info = Self {
            timing: timing as u8,
            period_ns,
            text_len: end as u32,
            ..Self::default()
        };
        info.text[..end].copy_from_slice(&description.as_bytes()[..end]);
        for (slot, c) in info.conversions.iter_mut().zip(conversions) {
            *slot = ChannelConversion::from(*c);
        }
        info
    }

    pub fn description(&self) -> String {
        let n = (self.text_len as usize).min(MAX_CARD_TEXT);
        String::from_utf8_lossy(&self.text[..n]).into_owned()
    }

    /// The conversions of the first `channels` inputs.
    pub fn conversions(&self, channels: usize) -> Vec<Option<CodeConversion>> {
        self.conversions
            .iter()
            .take(channels)
            .map(ChannelConversion::conversion)
            .collect()
    }
}

/// Who clocks the samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum CardTiming {
    /// The sampling thread's deadlines (simulated cards, Comedi software timing).
    Software = 0,
    /// The card's scan clock (Comedi streaming command).
    Hardware = 1,
}

impl CardTiming {
    pub fn from_u8(v: u8) -> Option<Self> {
        match v {
            0 => Some(Self::Software),
            1 => Some(Self::Hardware),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Software => "software",
            Self::Hardware => "hardware",
        }
    }
}

// SAFETY: each is #[repr(C)] of integers, floats and arrays of them (and of
// TraceHeader / StageStamp, themselves plain).
unsafe impl PlainData for StageStamp {}
unsafe impl PlainData for TraceHeader {}
unsafe impl PlainData for RobotState {}
unsafe impl PlainData for SampleBlock {}
unsafe impl PlainData for Window {}
unsafe impl PlainData for LabelBlock {}

/// Longest reason a [`TrainingStatusMsg`] carries.
pub const MAX_REASON_TEXT: usize = 200;

/// The classify stage's live training at a change of phase (the sorting
/// library's `TrainingStatus` in fixed size). Samples are [`NO_SAMPLE`] and
/// times 0 while unknown.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("hybrot::TrainingStatusMsg")]
#[repr(C)]
pub struct TrainingStatusMsg {
    /// 0 collecting, 1 training, 2 switched, 3 refused.
    pub phase: u8,
    pub _reserved: [u8; 3],
    pub reason_len: u32,
    pub train_first_sample: u64,
    pub train_last_sample: u64,
    pub training_started_ns: u64,
    pub trained_ns: u64,
    pub switched_ns: u64,
    pub switched_sample: u64,
    /// LP, PY, PD.
    pub confidence: [f64; 3],
    pub min_confidence: f64,
    /// UTF-8, `reason_len` bytes used: why the model was refused.
    pub reason: [u8; MAX_REASON_TEXT],
}

impl Default for TrainingStatusMsg {
    fn default() -> Self {
        Self {
            phase: 0,
            _reserved: [0; 3],
            reason_len: 0,
            train_first_sample: NO_SAMPLE,
            train_last_sample: NO_SAMPLE,
            training_started_ns: 0,
            trained_ns: 0,
            switched_ns: 0,
            switched_sample: NO_SAMPLE,
            confidence: [0.0; 3],
            min_confidence: 0.0,
            reason: [0; MAX_REASON_TEXT],
        }
    }
}

impl TrainingStatusMsg {
    pub const PHASES: [&'static str; 4] = ["collecting", "training", "switched", "refused"];

    /// `reason` is cut (at a character boundary) to [`MAX_REASON_TEXT`] bytes.
    pub fn set_reason(&mut self, reason: &str) {
        let mut end = reason.len().min(MAX_REASON_TEXT);
        while !reason.is_char_boundary(end) {
            end -= 1;
        }
        self.reason = [0; MAX_REASON_TEXT];
        self.reason[..end].copy_from_slice(&reason.as_bytes()[..end]);
        self.reason_len = end as u32;
    }

    pub fn reason(&self) -> String {
        let n = (self.reason_len as usize).min(MAX_REASON_TEXT);
        String::from_utf8_lossy(&self.reason[..n]).into_owned()
    }

    pub fn phase_name(&self) -> &'static str {
        Self::PHASES
            .get(self.phase as usize)
            .copied()
            .unwrap_or("unknown")
    }
}

/// A payload that carries the causal trace of what it speaks for.
pub trait Traced {
    fn trace(&self) -> &TraceHeader;
}

macro_rules! traced {
    ($($t:ty),* $(,)?) => {
        $(impl Traced for $t {
            fn trace(&self) -> &TraceHeader {
                &self.trace
            }
        })*
    };
}

traced!(
    SampleBlock,
    Window,
    LabelBlock,
    BurstEvent,
    CycleIntervals,
    OscillatorStates,
    JointTargets,
    RobotState,
    InjectionCommand,
    OutputWrite,
);

#[cfg(test)]
#[allow(clippy::expect_used, clippy::unwrap_used)]
mod tests {
    #[test]
    fn card_info_keeps_its_text_and_cuts_it_at_a_character_boundary() {
        let c = hybrot_algo::codes::CodeConversion::new(4095, 2048.0, &[0.0, 0.005, 1e-9])
            .expect("conversion");
        let info = super::CardInfo::new(
            "comedi ni_pcimio pci-6251",
            super::CardTiming::Hardware,
            100_000,
            &[Some(c), None],
        );
        assert_eq!(info.description(), "comedi ni_pcimio pci-6251");
        assert_eq!(info.conversions(3), vec![Some(c), None, None]);
        let mut bad = info;
        bad.conversions[0].order = 9;
        assert_eq!(bad.conversions(1), vec![None]);
        let long = "é".repeat(super::MAX_CARD_TEXT);
        let cut = super::CardInfo::new(&long, super::CardTiming::Software, 1, &[]);
        assert!(cut.description().len() <= super::MAX_CARD_TEXT);
        assert!(cut.description().chars().all(|c| c == 'é'));
    }

    use super::*;

    #[test]
    fn trace_header_keeps_stamps_in_order_and_stops_when_full() {
        let mut t = TraceHeader::new(42, 1000);
        t.push_stamp(Stage::Acquire, 1, 2);
        t.push_stamp(Stage::Window, 3, 4);
        assert_eq!(t.stamps().len(), 2);
        assert_eq!(t.stamp_of(Stage::Window).map(|s| s.pub_ns), Some(4));
        assert!(t.stamp_of(Stage::Fsm).is_none());
        for _ in 0..20 {
            t.push_stamp(Stage::Fsm, 5, 6);
        }
        assert_eq!(t.stamps().len(), MAX_STAMPS);
        assert_eq!(t.stamps()[0].stage, Stage::Acquire as u8);
    }

    #[test]
    fn type_names_are_explicit() {
        // Processes built from different crates must agree on these names.
        unsafe {
            assert_eq!(
                <SampleBlock as ZeroCopySend>::type_name(),
                "hybrot::SampleBlock"
            );
            assert_eq!(
                <BurstEvent as ZeroCopySend>::type_name(),
                "hybrot::BurstEvent"
            );
            assert_eq!(
                <OutputWrite as ZeroCopySend>::type_name(),
                "hybrot::OutputWrite"
            );
            assert_eq!(
                <OscillatorStates as ZeroCopySend>::type_name(),
                "hybrot::OscillatorStates"
            );
            assert_eq!(
                <JointTargets as ZeroCopySend>::type_name(),
                "hybrot::JointTargets"
            );
            assert_eq!(
                <WakeRuleMsg as ZeroCopySend>::type_name(),
                "hybrot::WakeRuleMsg"
            );
        }
    }

    #[test]
    fn a_wake_rule_survives_the_wire() {
        use hybrot_algo::wake::WakeRule;
        let rule = WakeRule::for_threshold(
            &hybrot_algo::threshold::ThresholdParams::default(),
            0,
            1,
            &hybrot_algo::fsm::FsmParams::default(),
        );
        let msg = WakeRuleMsg::new(&rule);
        assert_eq!(
            msg, msg,
            "unused levels are NaN, and a rule still equals itself"
        );
        let back = msg.rule();
        assert_eq!(back.offsets, rule.offsets);
        assert_eq!(back.channels[0], rule.channels[0]);
        assert_eq!(back.channels[1].above, rule.channels[1].above);
        assert!(back.channels[2].above.is_nan());
    }

    #[test]
    fn enums_round_trip_through_u8() {
        for s in Stage::ALL {
            assert_eq!(Stage::from_u8(s as u8), Some(s));
            assert_eq!(Stage::from_name(s.name()), Some(s));
        }
    }

    #[test]
    fn sample_block_accessors_clamp_len() {
        let mut b = SampleBlock {
            first_sample: 10,
            len: 3,
            channel_count: 2,
            ..SampleBlock::default()
        };
        b.column_mut(1)[2] = 7.0;
        assert_eq!(b.channel(1), &[0.0, 0.0, 7.0]);
        assert_eq!(b.last_sample(), 12);
        assert!(b.channel(2).is_empty());
        assert_eq!(b.value(1, 2), 7.0);
        assert_eq!((b.value(1, 3), b.value(2, 0)), (0.0, 0.0));
        b.len = 1000;
        assert_eq!(b.len(), MAX_BLOCK_SAMPLES);
    }

    #[test]
    fn eight_channels_share_the_values_of_four_in_half_the_samples() {
        let mut b = SampleBlock {
            len: 32,
            channel_count: 8,
            ..SampleBlock::default()
        };
        assert_eq!(b.capacity(), 32);
        for c in 0..8 {
            for (i, v) in b.column_mut(c).iter_mut().enumerate() {
                *v = (c * 1000 + i) as f32;
            }
        }
        for c in 0..8 {
            let column = b.channel(c);
            assert_eq!(column.len(), 32);
            assert_eq!(column[0], (c * 1000) as f32);
            assert_eq!(column[31], (c * 1000 + 31) as f32);
        }
        // A length beyond the capacity is clamped, not read past a column.
        b.len = 64;
        assert_eq!(b.len(), 32);
        assert!(b.column_mut(8).is_empty());
    }
}
