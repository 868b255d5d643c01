//! The network as a preparation sampled by a card: the model steps several times per
//! sample; a seeded Ornstein–Uhlenbeck current into each neuron gives the
//! cycle-to-cycle variability; the card's injected current reaches one neuron.
//! Each card channel carries one [`ChannelSignal`]:
//! - the lvn is a weighted sum of each neuron's dV/dt (biphasic spikes whose shape and
//!   size are the neuron's own), with extra PY neurons either as jittered copies of
//!   the model's PY (`py_copies`) or as independent model cells (`py_cells`), each
//!   neuron delayed by its conduction delay (`lp_lvn_delay_ms`, ...);
//! - the pdn sees PD alone (its dV/dt, delayed by `pd_pdn_delay_ms`) and its own noise;
//! - the intracellular channel is the PD membrane potential through an amplifier gain.
//!
//! Optionally each nerve unit's size and each nerve's noise drift slowly
//! (`amplitude_drift`, `noise_drift`) and mains hum rides on every channel (`mains_v`,
//! `mains_hz`), with the synthetic card's meaning ([`crate::synthetic`]).
//!
//! Truth: a spike is a local maximum of V above −10 mV, reported at the sample it
//! reaches the lvn (its peak plus the neuron's lvn delay, rounded to a sample);
//! bursts are separated by more than 150 ms without a spike and last more than 40 ms
//! (the reference's summary statistics, `pyloric/summary_statistics.py`). PY's burst
//! is the PY group's: every PY cell's spikes together.

use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

use super::network::{Network, MAX_DT_MS};
use super::parameters::{CircuitParameters, AB_PD, LP, NEURONS, PY};
use crate::synthetic::{Drift, TruthRecord};
use hybrot_algo::{AlgoError, Label};

/// Potential a spike's peak must pass (mV).
pub const SPIKE_THRESHOLD_MV: f64 = -10.0;
/// Longest interval between two spikes of one burst (ms).
pub const BURST_GAP_MS: f64 = 150.0;
/// A burst must last longer than this, first to last spike (ms); a shorter group of
/// spikes is spikes, not a burst (the reference's `bl_thresh`).
pub const MIN_BURST_MS: f64 = 40.0;
/// Longest delay of a PY copy (ms).
pub const PY_COPY_MAX_DELAY_MS: f64 = 12.0;
/// Model PY spikes remembered for the copies: more than fit in the longest delay.
const PY_SPIKE_RING: usize = 32;
/// Most PY neurons on the nerve (the crab has about eight).
pub const PY_COPIES_MAX: usize = 8;
/// Most independent PY model cells (the crab has about eight PY neurons).
pub const PY_CELLS_MAX: usize = 8;
/// Longest conduction delay to a nerve electrode (ms): a few ms is what pyloric
/// axons show over the lvn's and pdn's lengths; 20 bounds the delay lines.
pub const MAX_CONDUCTION_DELAY_MS: f64 = 20.0;
/// Largest relative spread of an extra PY cell's maximal conductances.
pub const MAX_PY_CONDUCTANCE_SPREAD: f64 = 0.5;
/// Nerve spikes of one neuron in flight between its membrane and the lvn: more
/// than fit in [`MAX_CONDUCTION_DELAY_MS`] (spikes are at least ~2 ms apart).
const IN_FLIGHT_RING: usize = 32;

/// What one card channel of the virtual preparation carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ChannelSignal {
    /// The lateral ventricular nerve: LP, PY (every cell) and PD units.
    Lvn,
    /// The pyloric dilator nerve: PD's units only.
    Pdn,
    /// PD's membrane potential through the amplifier gain.
    PdIntracellular,
    /// Nothing wired: reads 0.
    Unused,
}

impl ChannelSignal {
    pub const ALL: [ChannelSignal; 4] = [
        ChannelSignal::Lvn,
        ChannelSignal::Pdn,
        ChannelSignal::PdIntracellular,
        ChannelSignal::Unused,
    ];

    /// The name in configuration files.
    pub fn name(self) -> &'static str {
        match self {
            ChannelSignal::Lvn => "lvn",
            ChannelSignal::Pdn => "pdn",
            ChannelSignal::PdIntracellular => "pd-intracellular",
            ChannelSignal::Unused => "unused",
        }
    }
}

/// The channels of the published two-channel preparation: the nerve, then PD's
/// membrane (any further card channel reads 0).
pub fn default_channel_signals() -> Vec<ChannelSignal> {
    vec![ChannelSignal::Lvn, ChannelSignal::PdIntracellular]
}

/// Settings of a [`VirtualPreparation`], and the keys of the configuration's
/// `[acquire.model]` section: the file is deserialized into this struct (a key
/// left out takes [`Default`]'s value) and checked by [`Self::validate`], so each
/// key has its meaning, default and range here only. The sample rate, the
/// circuit and the channels' signals are the configuration's to set (the
/// pipeline's rate, a parameter file or table, one per pipeline channel).
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PreparationParams {
    /// The pipeline's rate (`pipeline.sample_rate_hz`), not a key of the section.
    #[serde(skip)]
    pub sample_rate_hz: f64,
    /// From `parameter_file`/`row`, the `[acquire.model.conductances]` table or
    /// the embedded default.
    #[serde(skip)]
    pub circuit: CircuitParameters,
    /// Longest model step (ms); the step used divides the sample period.
    pub max_dt_ms: f64,
    pub seed: u64,
    /// Standard deviation of the noise current into each neuron (nA).
    pub noise_na: f64,
    /// Correlation time of the noise current (ms).
    pub noise_tau_ms: f64,
    /// Neuron the card's output current reaches: "LP", "PY" or "PD".
    #[serde(deserialize_with = "hybrot_algo::neuron_by_name")]
    pub injection_target: Label,
    /// Model time run before the first sample, so the rhythm has settled (s).
    pub warm_up_s: f64,
    /// Nerve volts per V/s of LP's dV/dt.
    pub lp_nerve_gain: f64,
    /// Nerve volts per V/s of PY's dV/dt (every PY cell's and copy's).
    pub py_nerve_gain: f64,
    /// Nerve volts per V/s of PD's dV/dt.
    pub pd_nerve_gain: f64,
    /// PY neurons on the nerve: the model's PY and `py_copies - 1` delayed copies.
    pub py_copies: usize,
    /// Standard deviation of each copy's wandering delay (ms).
    pub py_copy_jitter_ms: f64,
    /// White noise on the nerve channel (V, standard deviation).
    pub nerve_noise_v: f64,
    /// Intracellular amplifier gain (V out per V of membrane potential).
    pub intracellular_gain: f64,
    /// What card channel `c` carries; channels past the list read 0.
    #[serde(skip)]
    pub channel_signals: Vec<ChannelSignal>,
    /// PY model cells: the published PY and `py_cells - 1` further independent cells.
    pub py_cells: usize,
    /// Relative spread of each further PY cell's maximal conductances: each is the
    /// published PY's times `exp(spread · z)`, z standard normal, seeded.
    pub py_conductance_spread: f64,
    /// Conduction delay of LP to the lvn electrode (ms).
    pub lp_lvn_delay_ms: f64,
    /// Conduction delay of PY to the lvn electrode (ms).
    pub py_lvn_delay_ms: f64,
    /// Conduction delay of PD to the lvn electrode (ms).
    pub pd_lvn_delay_ms: f64,
    /// Conduction delay of PD to the pdn electrode (ms).
    pub pd_pdn_delay_ms: f64,
    /// Pdn volts per V/s of PD's dV/dt.
    pub pdn_gain: f64,
    /// White noise on the pdn channel (V, standard deviation).
    pub pdn_noise_v: f64,
    /// Relative standard deviation of each nerve unit's slow size drift.
    pub amplitude_drift: f64,
    /// Relative standard deviation of each nerve's slow noise drift.
    pub noise_drift: f64,
    /// Mains amplitude on every channel (V); a third harmonic at a third rides on it.
    pub mains_v: f64,
    /// Mains frequency (Hz).
    pub mains_hz: f64,
}

impl Default for PreparationParams {
    fn default() -> Self {
        Self {
            sample_rate_hz: 10_000.0,
            circuit: CircuitParameters::default(),
            max_dt_ms: MAX_DT_MS,
            seed: 1,
            noise_na: 0.005,
            noise_tau_ms: 200.0,
            injection_target: Label::Pd,
            warm_up_s: 5.0,
            lp_nerve_gain: 0.004,
            py_nerve_gain: 0.001,
            pd_nerve_gain: 0.001,
            py_copies: 2,
            py_copy_jitter_ms: 0.5,
            nerve_noise_v: 0.01,
            intracellular_gain: 10.0,
            channel_signals: default_channel_signals(),
            py_cells: 1,
            py_conductance_spread: 0.1,
            lp_lvn_delay_ms: 0.0,
            py_lvn_delay_ms: 0.0,
            pd_lvn_delay_ms: 0.0,
            pd_pdn_delay_ms: 0.0,
            pdn_gain: 0.002,
            pdn_noise_v: 0.01,
            amplitude_drift: 0.0,
            noise_drift: 0.0,
            mains_v: 0.0,
            mains_hz: 50.0,
        }
    }
}

impl PreparationParams {
    pub fn validate(&self) -> Result<(), AlgoError> {
        if !(self.sample_rate_hz.is_finite()
            && self.sample_rate_hz >= 1000.0
            && self.sample_rate_hz <= 100_000.0)
        {
            return Err(AlgoError::invalid(
                "sample_rate_hz",
                format!(
                    "{} Hz: the model needs [1000, 100000] Hz",
                    self.sample_rate_hz
                ),
            ));
        }
        if !(self.max_dt_ms > 0.0 && self.max_dt_ms <= MAX_DT_MS) {
            return Err(AlgoError::invalid(
                "max_dt_ms",
                format!("{} ms: expected (0, {MAX_DT_MS}]", self.max_dt_ms),
            ));
        }
        let finite_non_negative = |name: &'static str, x: f64, max: f64, unit: &str| {
            if x.is_finite() && (0.0..=max).contains(&x) {
                Ok(())
            } else {
                Err(AlgoError::invalid(
                    name,
                    format!("{x}: expected [0, {max}] ({unit})"),
                ))
            }
        };
        finite_non_negative("noise_na", self.noise_na, 10.0, "nA")?;
        finite_non_negative("warm_up_s", self.warm_up_s, 600.0, "seconds")?;
        finite_non_negative("py_copy_jitter_ms", self.py_copy_jitter_ms, 5.0, "ms")?;
        finite_non_negative("nerve_noise_v", self.nerve_noise_v, 10.0, "volts")?;
        let amplifier = "volts per volt";
        finite_non_negative(
            "intracellular_gain",
            self.intracellular_gain,
            1000.0,
            amplifier,
        )?;
        let nerve = "nerve volts per V/s of dV/dt";
        finite_non_negative("lp_nerve_gain", self.lp_nerve_gain, 1.0, nerve)?;
        finite_non_negative("py_nerve_gain", self.py_nerve_gain, 1.0, nerve)?;
        finite_non_negative("pd_nerve_gain", self.pd_nerve_gain, 1.0, nerve)?;
        if !(self.noise_tau_ms.is_finite()
            && self.noise_tau_ms >= 0.1
            && self.noise_tau_ms <= 10_000.0)
        {
            return Err(AlgoError::invalid(
                "noise_tau_ms",
                format!("{} ms: expected [0.1, 10000]", self.noise_tau_ms),
            ));
        }
        if !(1..=PY_COPIES_MAX).contains(&self.py_copies) {
            return Err(AlgoError::invalid(
                "py_copies",
                format!("{}: expected 1..={PY_COPIES_MAX}", self.py_copies),
            ));
        }
        if !(1..=PY_CELLS_MAX).contains(&self.py_cells) {
            return Err(AlgoError::invalid(
                "py_cells",
                format!("{}: expected 1..={PY_CELLS_MAX}", self.py_cells),
            ));
        }
        finite_non_negative(
            "py_conductance_spread",
            self.py_conductance_spread,
            MAX_PY_CONDUCTANCE_SPREAD,
            "relative spread",
        )?;
        let delay = MAX_CONDUCTION_DELAY_MS;
        finite_non_negative("lp_lvn_delay_ms", self.lp_lvn_delay_ms, delay, "ms")?;
        finite_non_negative("py_lvn_delay_ms", self.py_lvn_delay_ms, delay, "ms")?;
        finite_non_negative("pd_lvn_delay_ms", self.pd_lvn_delay_ms, delay, "ms")?;
        finite_non_negative("pd_pdn_delay_ms", self.pd_pdn_delay_ms, delay, "ms")?;
        finite_non_negative("pdn_gain", self.pdn_gain, 1.0, "pdn volts per V/s of dV/dt")?;
        finite_non_negative("pdn_noise_v", self.pdn_noise_v, 10.0, "volts")?;
        let relative = "relative standard deviation";
        finite_non_negative("amplitude_drift", self.amplitude_drift, 0.4, relative)?;
        finite_non_negative("noise_drift", self.noise_drift, 0.4, relative)?;
        finite_non_negative("mains_v", self.mains_v, 1000.0, "volts")?;
        if !(self.mains_hz.is_finite()
            && (10.0..=100.0).contains(&self.mains_hz)
            && 3.0 * self.mains_hz < 0.5 * self.sample_rate_hz)
        {
            return Err(AlgoError::invalid(
                "mains_hz",
                format!(
                    "{} Hz: expected [10, 100] Hz with its third harmonic below Nyquist",
                    self.mains_hz
                ),
            ));
        }
        let most = hybrot_algo::payload::MAX_CHANNELS;
        if self.channel_signals.is_empty() || self.channel_signals.len() > most {
            return Err(AlgoError::invalid(
                "channel_signals",
                format!(
                    "{} entries: expected 1 to {most}",
                    self.channel_signals.len()
                ),
            ));
        }
        if self.injection_target == Label::Noise {
            return Err(AlgoError::invalid(
                "injection_target",
                "expected a neuron (LP, PY or PD)",
            ));
        }
        self.circuit.validate()
    }
}

/// The model neuron behind a label (PD is the AB/PD kernel).
pub fn model_neuron(label: Label) -> Option<usize> {
    match label {
        Label::Pd => Some(AB_PD),
        Label::Lp => Some(LP),
        Label::Py => Some(PY),
        Label::Noise => None,
    }
}

const LABELS: [Label; NEURONS] = [Label::Pd, Label::Lp, Label::Py];

/// Online spike and burst detection on one neuron's potential.
#[derive(Debug, Clone, Copy)]
struct SpikeDetector {
    previous_mv: f64,
    rising: bool,
    /// Whether it peaked in the sample being produced (further PY cells only).
    peaked: bool,
    burst_onset: Option<u64>,
    last_spike: u64,
}

impl SpikeDetector {
    fn new(v: f64) -> Self {
        Self {
            previous_mv: v,
            rising: false,
            peaked: false,
            burst_onset: None,
            last_spike: 0,
        }
    }

    /// Feeds one model step ending in sample `sample`; returns true at a peak.
    fn step(&mut self, v: f64) -> bool {
        let peak = self.rising && v < self.previous_mv && self.previous_mv > SPIKE_THRESHOLD_MV;
        self.rising = v > self.previous_mv;
        self.previous_mv = v;
        peak
    }
}

/// Ornstein–Uhlenbeck process sampled exactly on a fixed step.
#[derive(Debug, Clone, Copy)]
struct OrnsteinUhlenbeck {
    value: f64,
    decay: f64,
    innovation: f64,
}

impl OrnsteinUhlenbeck {
    fn new(sd: f64, tau_ms: f64, step_ms: f64) -> Self {
        let decay = (-step_ms / tau_ms).exp();
        Self {
            value: 0.0,
            decay,
            innovation: sd * (1.0 - decay * decay).sqrt(),
        }
    }

    fn step(&mut self, gauss: f64) -> f64 {
        self.value = self.value * self.decay + self.innovation * gauss;
        self.value
    }
}

/// Two independent standard normal values (Box–Muller).
fn gauss_pair(rng: &mut SmallRng) -> (f64, f64) {
    let u1 = 1.0 - rng.random::<f64>();
    let u2 = rng.random::<f64>();
    let r = (-2.0 * u1.ln()).sqrt();
    let (s, c) = (std::f64::consts::TAU * u2).sin_cos();
    (r * c, r * s)
}

/// A neuron's dV/dt over the last samples, read back at a fractional delay: the
/// signal its axon brings to an electrode that far away.
#[derive(Debug, Clone)]
struct DelayLine {
    history: Vec<f64>,
    head: usize,
    /// Delay (samples): whole part and fraction.
    whole: usize,
    frac: f64,
}

impl DelayLine {
    fn new(delay_ms: f64, sample_period_ms: f64) -> Self {
        let back = delay_ms / sample_period_ms;
        let whole = back.floor() as usize;
        Self {
            history: vec![0.0; whole + 2],
            head: 0,
            whole,
            frac: back - whole as f64,
        }
    }

    /// Stores this sample's value and returns the delayed one (linear interpolation
    /// between the two samples around the delay; exact at a whole delay).
    fn push(&mut self, x: f64) -> f64 {
        let len = self.history.len();
        self.head = (self.head + 1) % len;
        self.history[self.head] = x;
        let at = |d: usize| self.history[(self.head + len - d) % len];
        if self.frac == 0.0 {
            at(self.whole)
        } else {
            at(self.whole) * (1.0 - self.frac) + at(self.whole + 1) * self.frac
        }
    }
}

/// Spikes of one neuron between its membrane and the lvn, oldest first.
#[derive(Debug, Clone, Copy)]
struct InFlight {
    peaks: [u64; IN_FLIGHT_RING],
    pushed: u64,
    arrived: u64,
    delay_samples: u64,
}

impl InFlight {
    fn new(delay_samples: u64) -> Self {
        Self {
            peaks: [0; IN_FLIGHT_RING],
            pushed: 0,
            arrived: 0,
            delay_samples,
        }
    }

    fn push(&mut self, peak: u64) {
        self.peaks[(self.pushed % IN_FLIGHT_RING as u64) as usize] = peak;
        self.pushed += 1;
        // A ring overrun drops the oldest (cannot happen at spike rates below
        // IN_FLIGHT_RING per MAX_CONDUCTION_DELAY_MS).
        self.arrived = self
            .arrived
            .max(self.pushed.saturating_sub(IN_FLIGHT_RING as u64));
    }

    /// Takes the oldest spike that has reached the electrode by sample `i`.
    fn arrival(&mut self, i: u64) -> bool {
        if self.arrived < self.pushed
            && self.peaks[(self.arrived % IN_FLIGHT_RING as u64) as usize] + self.delay_samples <= i
        {
            self.arrived += 1;
            true
        } else {
            false
        }
    }
}

/// A further PY cell's signal-side state: its own size on the lvn, drift, delay
/// line, noise current and spike detection.
#[derive(Debug, Clone)]
struct PyCellSignal {
    /// Size on the lvn relative to the model PY's (`py_nerve_gain` × this).
    lvn_gain: f64,
    drift: Drift,
    delay: DelayLine,
    noise: OrnsteinUhlenbeck,
    detector: SpikeDetector,
    previous_sample_mv: f64,
    in_flight: InFlight,
}

/// The pyloric network sampled as a preparation. Per-sample work allocates nothing.
#[derive(Debug, Clone)]
pub struct VirtualPreparation {
    p: PreparationParams,
    network: Network,
    substeps: usize,
    sample: u64,
    /// The network's noise current.
    rng: SmallRng,
    spare_gauss: Option<f64>,
    /// The nerve's noise and the PY copies: a stream of its own, so signal settings
    /// never change the network's trajectory.
    signal_rng: SmallRng,
    /// The further PY cells' noise currents: a stream of their own, so the network's
    /// noise is the same with or without them.
    py_cell_rng: SmallRng,
    /// The pdn's noise: its own stream, so the lvn is the same with or without it.
    pdn_rng: SmallRng,
    noise: [OrnsteinUhlenbeck; NEURONS],
    target: usize,
    previous_sample_mv: [f64; NEURONS],
    detectors: [SpikeDetector; NEURONS],
    burst_gap_samples: u64,
    min_burst_samples: u64,
    sample_period_ms: f64,
    /// dV/dt of PY per sample (V/s), for the copies' delays.
    py_history: Vec<f64>,
    py_head: usize,
    py_delay_base: Vec<f64>,
    py_delay_jitter: Vec<OrnsteinUhlenbeck>,
    /// Each copy's delay at this sample (samples).
    py_copy_back: Vec<f64>,
    /// The model PY's latest spikes (a ring) and how many there have been, so each
    /// copy reports its own spike when the delayed signal reaches it.
    py_spikes: [u64; PY_SPIKE_RING],
    py_spike_count: u64,
    /// Model PY spikes each copy has reported.
    py_copy_reported: Vec<u64>,
    py_copy_gain: Vec<f64>,
    /// The further PY cells (`py_cells - 1`).
    py_cells: Vec<PyCellSignal>,
    /// Per-sample noise currents into the further PY cells (µA), reused.
    py_cell_current_ua: Vec<f64>,
    /// Lvn delay lines of the three neurons, and PD's to the pdn.
    lvn_delay: [DelayLine; NEURONS],
    pdn_delay: DelayLine,
    /// The three neurons' spikes on their way to the lvn.
    in_flight: [InFlight; NEURONS],
    /// Size drift of the three neurons' lvn units and of PD's pdn unit.
    lvn_drift: [Drift; NEURONS],
    pdn_drift: Drift,
    /// Noise drift of the lvn and the pdn.
    lvn_noise_drift: Drift,
    pdn_noise_drift: Drift,
    /// Mains: radians per sample and phase.
    mains_w: f64,
    mains_phase: f64,
    has_pdn: bool,
}

/// Seed offsets of the independent random streams.
const SIGNAL_STREAM: u64 = 0x5349_474e_414c_5321;
const BED_STREAM: u64 = 0x5245_414c_4953_5449;
const PY_CELL_STREAM: u64 = 0x5059_4345_4c4c_5321;
const PDN_STREAM: u64 = 0x5044_4e4e_4f49_5345;

impl VirtualPreparation {
    pub fn new(params: PreparationParams) -> Result<Self, AlgoError> {
        params.validate()?;
        let sample_period_ms = 1000.0 / params.sample_rate_hz;
        let substeps = (sample_period_ms / params.max_dt_ms).ceil().max(1.0) as usize;
        let dt = sample_period_ms / substeps as f64;
        let rate = params.sample_rate_hz;
        // The realistic bed's draws (cell conductances and sizes, drifts, mains
        // phase) come from a stream of their own, so none of it moves anything else.
        let mut bed_rng = SmallRng::seed_from_u64(params.seed ^ BED_STREAM);
        let extra_cells = params.py_cells - 1;
        let mut extra_conductances = Vec::with_capacity(extra_cells);
        for _ in 0..extra_cells {
            let mut row = params.circuit.conductances[PY];
            for g in &mut row {
                let z = gauss_pair(&mut bed_rng).0;
                *g *= (params.py_conductance_spread * z).exp();
            }
            extra_conductances.push(row);
        }
        let network = Network::with_py_cells(&params.circuit, dt, &extra_conductances)?;
        let rng = SmallRng::seed_from_u64(params.seed);
        let mut signal_rng = SmallRng::seed_from_u64(params.seed ^ SIGNAL_STREAM);
        let history = ((PY_COPY_MAX_DELAY_MS / sample_period_ms).ceil() as usize + 2).max(4);
        let copies = params.py_copies;
        let py_delay_base = (0..copies)
            .map(|k| {
                if k == 0 {
                    0.0
                } else {
                    signal_rng.random_range(1.0..PY_COPY_MAX_DELAY_MS - 3.0)
                }
            })
            .collect();
        let py_copy_gain = (0..copies)
            .map(|k| {
                if k == 0 {
                    1.0
                } else {
                    signal_rng.random_range(0.5..0.9)
                }
            })
            .collect();
        let jitter = OrnsteinUhlenbeck::new(params.py_copy_jitter_ms, 100.0, sample_period_ms);
        let noise = OrnsteinUhlenbeck::new(params.noise_na, params.noise_tau_ms, sample_period_ms);
        let target = model_neuron(params.injection_target).unwrap_or(AB_PD);
        let burst_gap_samples = (BURST_GAP_MS / sample_period_ms).round() as u64;
        let min_burst_samples = (MIN_BURST_MS / sample_period_ms).round() as u64;
        let lvn_delay_of = |n: usize| match n {
            LP => params.lp_lvn_delay_ms,
            PY => params.py_lvn_delay_ms,
            _ => params.pd_lvn_delay_ms,
        };
        let truth_delay = |ms: f64| (ms / sample_period_ms).round() as u64;
        let mut lvn_drift = [Drift::default(); NEURONS];
        for d in &mut lvn_drift {
            *d = Drift::new(&mut bed_rng, params.amplitude_drift, rate);
        }
        let py_cells = (0..extra_cells)
            .map(|_| PyCellSignal {
                lvn_gain: bed_rng.random_range(0.6..1.0),
                drift: Drift::new(&mut bed_rng, params.amplitude_drift, rate),
                delay: DelayLine::new(lvn_delay_of(PY), sample_period_ms),
                noise,
                detector: SpikeDetector::new(0.0),
                previous_sample_mv: 0.0,
                in_flight: InFlight::new(truth_delay(lvn_delay_of(PY))),
            })
            .collect();
        let pdn_drift = Drift::new(&mut bed_rng, params.amplitude_drift, rate);
        let lvn_noise_drift = Drift::new(&mut bed_rng, params.noise_drift, rate);
        let pdn_noise_drift = Drift::new(&mut bed_rng, params.noise_drift, rate);
        let mains_phase = bed_rng.random_range(0.0..std::f64::consts::TAU);
        let has_pdn = params.channel_signals.contains(&ChannelSignal::Pdn);
        let mut prep = Self {
            network,
            substeps,
            sample: 0,
            rng,
            spare_gauss: None,
            signal_rng,
            py_cell_rng: SmallRng::seed_from_u64(params.seed ^ PY_CELL_STREAM),
            pdn_rng: SmallRng::seed_from_u64(params.seed ^ PDN_STREAM),
            noise: [noise; NEURONS],
            target,
            previous_sample_mv: [0.0; NEURONS],
            detectors: [SpikeDetector::new(0.0); NEURONS],
            burst_gap_samples,
            min_burst_samples,
            sample_period_ms,
            py_history: vec![0.0; history],
            py_head: 0,
            py_delay_base,
            py_delay_jitter: vec![jitter; copies],
            py_copy_back: vec![0.0; copies],
            py_spikes: [0; PY_SPIKE_RING],
            py_spike_count: 0,
            py_copy_reported: vec![0; copies],
            py_copy_gain,
            py_cells,
            py_cell_current_ua: vec![0.0; extra_cells],
            lvn_delay: [0, 1, 2].map(|n| DelayLine::new(lvn_delay_of(n), sample_period_ms)),
            pdn_delay: DelayLine::new(params.pd_pdn_delay_ms, sample_period_ms),
            in_flight: [0, 1, 2].map(|n| InFlight::new(truth_delay(lvn_delay_of(n)))),
            lvn_drift,
            pdn_drift,
            lvn_noise_drift,
            pdn_noise_drift,
            mains_w: std::f64::consts::TAU * params.mains_hz / rate,
            mains_phase,
            has_pdn,
            p: params,
        };
        let warm_up = (prep.p.warm_up_s * prep.p.sample_rate_hz).round() as u64;
        for _ in 0..warm_up {
            prep.advance(0.0);
        }
        for n in 0..NEURONS {
            let v = prep.network.v_mv(n);
            prep.previous_sample_mv[n] = v;
            prep.detectors[n] = SpikeDetector::new(v);
        }
        for (k, cell) in prep.py_cells.iter_mut().enumerate() {
            let v = prep.network.extra_py_v_mv(k).unwrap_or(0.0);
            cell.previous_sample_mv = v;
            cell.detector = SpikeDetector::new(v);
        }
        Ok(prep)
    }

    pub fn params(&self) -> &PreparationParams {
        &self.p
    }

    pub fn network(&self) -> &Network {
        &self.network
    }

    /// Index of the next sample (= samples produced so far; the warm-up is not counted).
    pub fn sample_index(&self) -> u64 {
        self.sample
    }

    /// Model steps per sample.
    pub fn substeps(&self) -> usize {
        self.substeps
    }

    fn gauss(&mut self) -> f64 {
        if let Some(z) = self.spare_gauss.take() {
            return z;
        }
        let (a, b) = gauss_pair(&mut self.rng);
        self.spare_gauss = Some(b);
        a
    }

    fn signal_gauss(&mut self) -> f64 {
        gauss_pair(&mut self.signal_rng).0
    }

    /// One sample period of the model; returns for each neuron whether it peaked
    /// (the further PY cells' peaks are in their detectors' `peaked`).
    fn advance(&mut self, injected_na: f64) -> [bool; NEURONS] {
        let mut current_ua = [0.0; NEURONS];
        for (n, c) in current_ua.iter_mut().enumerate() {
            let g = self.gauss();
            *c = self.noise[n].step(g) * 1e-3;
        }
        current_ua[self.target] += injected_na * 1e-3;
        for (cell, c) in self.py_cells.iter_mut().zip(&mut self.py_cell_current_ua) {
            let g = gauss_pair(&mut self.py_cell_rng).0;
            *c = cell.noise.step(g) * 1e-3;
            cell.detector.peaked = false;
        }
        if self.target == PY {
            // Current injected into "PY" reaches every PY cell, as a bath or a
            // dynamic clamp of the PY group would.
            for c in &mut self.py_cell_current_ua {
                *c += injected_na * 1e-3;
            }
        }
        let mut peaked = [false; NEURONS];
        for _ in 0..self.substeps {
            self.network
                .step_with_py_cells(&current_ua, &self.py_cell_current_ua);
            for (n, d) in self.detectors.iter_mut().enumerate() {
                peaked[n] |= d.step(self.network.v_mv(n));
            }
            for (k, cell) in self.py_cells.iter_mut().enumerate() {
                let v = self.network.extra_py_v_mv(k).unwrap_or(0.0);
                let p = cell.detector.step(v);
                cell.detector.peaked |= p;
            }
        }
        peaked
    }

    /// Produces the next sample given the current (nA) the card injects: `out[c]` is
    /// card channel `c`'s [`ChannelSignal`] (V; 0 past `channel_signals`). Calls
    /// `truth` for each spike at the sample it reaches the lvn, and for each burst
    /// once it has ended (150 ms after its last spike). A non-finite current
    /// counts as 0.
    pub fn next_sample(
        &mut self,
        injected_na: f32,
        out: &mut [f32],
        truth: &mut dyn FnMut(TruthRecord),
    ) {
        let injected = if injected_na.is_finite() {
            f64::from(injected_na)
        } else {
            0.0
        };
        let i = self.sample;
        let peaked = self.advance(injected);

        let mut rate = [0.0; NEURONS];
        for (n, r) in rate.iter_mut().enumerate() {
            let v = self.network.v_mv(n);
            *r = (v - self.previous_sample_mv[n]) / self.sample_period_ms; // mV/ms = V/s
            self.previous_sample_mv[n] = v;
        }
        let mut on_lvn = [0.0; NEURONS];
        for n in 0..NEURONS {
            on_lvn[n] = self.lvn_delay[n].push(rate[n]);
        }
        let (lp_gain, py_gain, pd_gain) = (
            self.p.lp_nerve_gain,
            self.p.py_nerve_gain,
            self.p.pd_nerve_gain,
        );
        let mut nerve = lp_gain * self.lvn_drift[LP].factor(i) * on_lvn[LP]
            + pd_gain * self.lvn_drift[AB_PD].factor(i) * on_lvn[AB_PD]
            + py_gain * self.lvn_drift[PY].factor(i) * on_lvn[PY];
        for (k, cell) in self.py_cells.iter_mut().enumerate() {
            let v = self.network.extra_py_v_mv(k).unwrap_or(0.0);
            let r = (v - cell.previous_sample_mv) / self.sample_period_ms;
            cell.previous_sample_mv = v;
            nerve += py_gain * cell.lvn_gain * cell.drift.factor(i) * cell.delay.push(r);
        }
        let len = self.py_history.len();
        self.py_head = (self.py_head + 1) % len;
        self.py_history[self.py_head] = rate[PY];
        for k in 1..self.py_copy_gain.len() {
            let g = self.signal_gauss();
            let delay_ms = (self.py_delay_base[k] + self.py_delay_jitter[k].step(g))
                .clamp(0.0, PY_COPY_MAX_DELAY_MS);
            let back = delay_ms / self.sample_period_ms;
            self.py_copy_back[k] = back;
            let whole = back as usize;
            let frac = back - whole as f64;
            let at = |d: usize| self.py_history[(self.py_head + len - d % len) % len];
            let delayed = at(whole) * (1.0 - frac) + at(whole + 1) * frac;
            nerve += py_gain * self.py_copy_gain[k] * delayed;
        }
        nerve += self.p.nerve_noise_v * self.lvn_noise_drift.factor(i) * self.signal_gauss();
        let on_pdn = self.pdn_delay.push(rate[AB_PD]);
        let pdn = if self.has_pdn {
            self.p.pdn_gain * self.pdn_drift.factor(i) * on_pdn
                + self.p.pdn_noise_v
                    * self.pdn_noise_drift.factor(i)
                    * gauss_pair(&mut self.pdn_rng).0
        } else {
            0.0
        };
        let intracellular = self.network.v_mv(AB_PD) * 1e-3 * self.p.intracellular_gain;
        let mains = if self.p.mains_v > 0.0 {
            let phi = self.mains_w * i as f64 + self.mains_phase;
            self.p.mains_v * (phi.sin() + (3.0 * phi).sin() / 3.0)
        } else {
            0.0
        };
        for (c, o) in out.iter_mut().enumerate() {
            let signal = self
                .p
                .channel_signals
                .get(c)
                .copied()
                .unwrap_or(ChannelSignal::Unused);
            *o = match signal {
                ChannelSignal::Lvn => (nerve + mains) as f32,
                ChannelSignal::Pdn => (pdn + mains) as f32,
                ChannelSignal::PdIntracellular => (intracellular + mains) as f32,
                ChannelSignal::Unused => 0.0,
            };
        }

        // Spikes set off on their way to the lvn; the truth reports them there.
        for (n, &p) in peaked.iter().enumerate() {
            if p {
                self.in_flight[n].push(i);
            }
        }
        for cell in &mut self.py_cells {
            if cell.detector.peaked {
                cell.in_flight.push(i);
            }
        }
        for n in 0..NEURONS {
            let d = &mut self.detectors[n];
            if let Some(onset) = d.burst_onset {
                if i.saturating_sub(d.last_spike) > self.burst_gap_samples {
                    if d.last_spike - onset > self.min_burst_samples {
                        truth(TruthRecord::Burst {
                            neuron: LABELS[n],
                            onset_sample: onset,
                            offset_sample: d.last_spike,
                        });
                    }
                    d.burst_onset = None;
                }
            }
            if peaked[n] && n == PY {
                self.py_spikes[(self.py_spike_count % PY_SPIKE_RING as u64) as usize] = i;
                self.py_spike_count += 1;
            }
            let mut arrived = 0;
            while self.in_flight[n].arrival(i) {
                arrived += 1;
            }
            if n == PY {
                for cell in &mut self.py_cells {
                    while cell.in_flight.arrival(i) {
                        arrived += 1;
                    }
                }
            }
            for _ in 0..arrived {
                truth(TruthRecord::Spike {
                    neuron: LABELS[n],
                    sample: i,
                });
            }
            if arrived > 0 {
                // PY's burst is the PY group's: any PY cell's spike extends it.
                if d.burst_onset.is_none() {
                    d.burst_onset = Some(i);
                }
                d.last_spike = i;
            }
        }
        self.report_copy_spikes(i, truth);
        self.sample += 1;
    }

    /// A PY copy's spike is the model PY's spike `back` samples later: reported at the
    /// first sample its delayed signal has reached it.
    fn report_copy_spikes(&mut self, i: u64, truth: &mut dyn FnMut(TruthRecord)) {
        let ring = PY_SPIKE_RING as u64;
        for k in 1..self.py_copy_reported.len() {
            let reported = &mut self.py_copy_reported[k];
            *reported = (*reported).max(self.py_spike_count.saturating_sub(ring));
            while *reported < self.py_spike_count {
                let spike = self.py_spikes[(*reported % ring) as usize];
                if spike as f64 + self.py_copy_back[k] > i as f64 {
                    break;
                }
                truth(TruthRecord::Spike {
                    neuron: Label::Py,
                    sample: i,
                });
                *reported += 1;
            }
        }
    }
}
