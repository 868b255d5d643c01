//! A deterministic synthetic two-channel pyloric recording with exact ground truth, for
//! testing the pipeline without a preparation.
//!
//! Model, per cycle (a cycle starts at the first spike of an LP burst):
//! - Period `T` = mean + a slow AR(1) deviation (CV `period_cv`, time constant
//!   `period_correlation_cycles`) + `current_gain_s_per_na · (−mean current injected over
//!   the previous cycle)`, clamped to [0.4, 3] s: hyperpolarising current into PD
//!   lengthens the next cycle.
//! - PD onset at `a·T + b` after LP onset, PY onset `c·T + d` before PD onset (each with
//!   ±3 ms jitter), so LP-PD and PY-PD are linear in `T` (the dynamical invariants).
//! - Bursts: LP `0.12 + 0.05 T` s, PY `0.2 T` s, PD `0.12 + 0.06 T` s, each capped so
//!   that LP ends well before PY starts, PY ends before PD starts and PD ends before the
//!   next LP. Spikes at 35 / 45 / 30 Hz (LP / PY / PD) with ±20 % interval jitter.
//! - Extracellular channel: per-neuron biphasic spikes (~1.5 ms; LP largest, then PD,
//!   then PY) plus Gaussian noise `noise_v`.
//! - PD intracellular channel (volts at about ×10 gain): rest −0.6 V, a depolarised
//!   slow-wave plateau with raised-cosine edges rising over 25 ms up to the first PD
//!   spike and falling over 50 ms after the burst, 1 V spikes (~2 ms) on top during
//!   the burst, and noise `noise_v / 2`. The injected current only acts on the period,
//!   not on the membrane trace.
//!
//! Test-bed options, each off by default (the default card's output does not depend on
//! them, sample for sample; their randomness comes from a second generator seeded from
//! `seed`, so the first one's stream is untouched):
//! - `py_units` PY neurons (1..=6): the first has the PY shape above at `py_spike_v`,
//!   each further one its own shape (amplitude `py_spike_v` × U(0.7, 1.3), peak and
//!   trough widths, trough ratio and firing rate varied), its own spike times and its
//!   burst onset and end each jittered by up to ±4 ms per cycle around the first's.
//!   Every unit's spikes are truth PY spikes; the truth PY burst runs from the first
//!   PY spike of any unit to the last one.
//! - `lp_py_overlap_s`: LP's burst lasts until that long after PY's onset (capped at
//!   half of PY-PD), so the end of LP overlaps the start of PY.
//! - `amplitude_drift` / `noise_drift`: every extracellular unit's amplitude, and the
//!   noise σ on both channels, is multiplied by `1 + d(t)`, `d` the sum of two
//!   sinusoids with that amplitude, random phases and periods in [20, 60] s (so `d`
//!   has standard deviation `amplitude_drift` / `noise_drift`); each unit and the
//!   noise drift independently.
//! - `mains_v` / `mains_hz`: `mains_v · (sin φ + sin 3φ / 3)`, φ = 2π·`mains_hz`·t + a
//!   random phase, added to both channels.
//! - `burst_drop_probability`: each cycle, LP, PY (all units together) and PD each
//!   skip their burst with this probability: no spikes, no truth burst, and for PD no
//!   intracellular slow wave either. The period process runs on regardless.
//!
//! Truth: a [`TruthRecord::Spike`] is reported in the call that produces the spike's
//! peak sample (`sample` is that peak); a [`TruthRecord::Burst`] is reported at its
//! last spike's peak, with `onset_sample` / `offset_sample` the first / last spike
//! peaks.

use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

use hybrot_algo::{AlgoError, Label};

/// Shortest and longest period the model produces, in seconds.
pub const MIN_PERIOD_S: f64 = 0.4;
pub const MAX_PERIOD_S: f64 = 3.0;
/// Bound of the uniform jitter on PD and PY onsets.
const ONSET_JITTER_S: f64 = 0.003;
const INTRA_REST_V: f64 = -0.6;
/// Plateau height: low enough that, once z-scored, the slow wave alone stays below the
/// thesis's 2 z PD threshold and only the first spike on top of it crosses.
const SLOW_WAVE_V: f64 = 0.2;
const SLOW_WAVE_RISE_S: f64 = 0.025;
const SLOW_WAVE_FALL_S: f64 = 0.05;
const INTRA_SPIKE_V: f64 = 1.0;
const INTRA_SPIKE_SIGMA_S: f64 = 0.000_35;
/// Delay of the first LP onset after sample 0.
const FIRST_ONSET_S: f64 = 0.05;
/// Most PY units [`SyntheticParams::py_units`] allows.
pub const MAX_PY_UNITS: u32 = 6;
/// Bound of the uniform per-cycle jitter of further PY units' burst onsets and ends.
const PY_UNIT_JITTER_S: f64 = 0.004;
/// Range of the drift sinusoids' periods.
const DRIFT_PERIOD_S: (f64, f64) = (20.0, 60.0);
/// Seed offset of the test-bed options' generator.
const TESTBED_SEED: u64 = 0x7e57_bed5_5eed_0001;

/// Parameters of [`PyloricGenerator`], and the keys of the configuration's
/// `[acquire.synthetic]` section: the file is deserialized into this struct (a
/// key left out takes [`Default`]'s value) and checked by [`Self::validate`], so
/// each key has its meaning, default and range here only.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SyntheticParams {
    /// The pipeline's rate (`pipeline.sample_rate_hz`), not a key of the section.
    #[serde(skip)]
    pub sample_rate_hz: f64,
    pub seed: u64,
    pub mean_period_s: f64,
    /// Coefficient of variation of the period.
    pub period_cv: f64,
    /// AR(1) time constant of the period process, in cycles (0: independent cycles).
    pub period_correlation_cycles: f64,
    /// `a` in LP-PD = a·T + b.
    pub lp_pd_slope: f64,
    pub lp_pd_offset_s: f64,
    /// `c` in PY-PD = c·T + d.
    pub py_pd_slope: f64,
    pub py_pd_offset_s: f64,
    /// Extracellular noise σ (volts); the intracellular noise is half of it.
    pub noise_v: f32,
    pub lp_spike_v: f32,
    pub py_spike_v: f32,
    pub pd_spike_v: f32,
    /// Period lengthening per nA of hyperpolarising mean current (s/nA).
    pub current_gain_s_per_na: f64,
    /// Number of PY units, 1..=6 (see the module docs).
    pub py_units: u32,
    /// How long LP's burst runs past PY's onset (s, 0: not at all).
    pub lp_py_overlap_s: f64,
    /// Relative standard deviation of the slow drift of each unit's amplitude.
    pub amplitude_drift: f64,
    /// Relative standard deviation of the slow drift of the noise σ.
    pub noise_drift: f64,
    /// Amplitude of the mains interference on both channels (V, 0: none).
    pub mains_v: f32,
    /// Mains frequency (Hz); a third harmonic at a third of `mains_v` rides on it.
    pub mains_hz: f64,
    /// Probability that a neuron skips its burst in a cycle.
    pub burst_drop_probability: f64,
}

impl Default for SyntheticParams {
    fn default() -> Self {
        Self {
            sample_rate_hz: 10_000.0,
            seed: 1,
            mean_period_s: 1.0,
            period_cv: 0.03,
            period_correlation_cycles: 5.0,
            lp_pd_slope: 0.55,
            lp_pd_offset_s: 0.05,
            py_pd_slope: 0.25,
            py_pd_offset_s: 0.02,
            noise_v: 0.02,
            lp_spike_v: 1.0,
            py_spike_v: 0.08,
            pd_spike_v: 0.15,
            current_gain_s_per_na: 0.05,
            py_units: 1,
            lp_py_overlap_s: 0.0,
            amplitude_drift: 0.0,
            noise_drift: 0.0,
            mains_v: 0.0,
            mains_hz: 50.0,
            burst_drop_probability: 0.0,
        }
    }
}

impl SyntheticParams {
    /// Checks ranges and that LP < PY < PD < next LP, with room for each burst, for
    /// every period in [0.4, 3] s (the onsets are linear in T, so the ends suffice).
    pub fn validate(&self) -> Result<(), AlgoError> {
        // Generic so that an f32 shows as f32 (`-0.01`, not its f64 widening).
        fn finite_in<T: Into<f64> + Copy + std::fmt::Display>(
            name: &'static str,
            v: T,
            lo: f64,
            hi: f64,
        ) -> Result<(), AlgoError> {
            let x: f64 = v.into();
            if x.is_finite() && x >= lo && x <= hi {
                Ok(())
            } else {
                Err(AlgoError::invalid(
                    name,
                    format!("{v} is outside [{lo}, {hi}]"),
                ))
            }
        }
        finite_in("sample_rate_hz", self.sample_rate_hz, 1_000.0, 1_000_000.0)?;
        finite_in(
            "mean_period_s",
            self.mean_period_s,
            MIN_PERIOD_S,
            MAX_PERIOD_S,
        )?;
        finite_in("period_cv", self.period_cv, 0.0, 0.5)?;
        finite_in(
            "period_correlation_cycles",
            self.period_correlation_cycles,
            0.0,
            1e6,
        )?;
        finite_in("lp_pd_slope", self.lp_pd_slope, 0.0, 1.0)?;
        finite_in("lp_pd_offset_s", self.lp_pd_offset_s, -1.0, 1.0)?;
        finite_in("py_pd_slope", self.py_pd_slope, 0.0, 1.0)?;
        finite_in("py_pd_offset_s", self.py_pd_offset_s, -1.0, 1.0)?;
        finite_in("noise_v", self.noise_v, 0.0, 1e3)?;
        finite_in("lp_spike_v", self.lp_spike_v, 0.0, 1e3)?;
        finite_in("py_spike_v", self.py_spike_v, 0.0, 1e3)?;
        finite_in("pd_spike_v", self.pd_spike_v, 0.0, 1e3)?;
        finite_in(
            "current_gain_s_per_na",
            self.current_gain_s_per_na,
            -1e3,
            1e3,
        )?;
        if !(1..=MAX_PY_UNITS).contains(&self.py_units) {
            return Err(AlgoError::invalid(
                "py_units",
                format!("{} is outside 1..={MAX_PY_UNITS}", self.py_units),
            ));
        }
        finite_in("lp_py_overlap_s", self.lp_py_overlap_s, 0.0, 0.05)?;
        finite_in("amplitude_drift", self.amplitude_drift, 0.0, 0.4)?;
        finite_in("noise_drift", self.noise_drift, 0.0, 0.4)?;
        finite_in("mains_v", self.mains_v, 0.0, 1e3)?;
        finite_in("mains_hz", self.mains_hz, 10.0, 100.0)?;
        if 3.0 * self.mains_hz >= 0.5 * self.sample_rate_hz {
            return Err(AlgoError::invalid(
                "mains_hz",
                format!(
                    "its third harmonic {} Hz is not below the Nyquist frequency {} Hz",
                    3.0 * self.mains_hz,
                    0.5 * self.sample_rate_hz
                ),
            ));
        }
        finite_in(
            "burst_drop_probability",
            self.burst_drop_probability,
            0.0,
            0.5,
        )?;
        for t in [MIN_PERIOD_S, MAX_PERIOD_S] {
            let lp_pd = self.lp_pd_slope * t + self.lp_pd_offset_s;
            let py_pd = self.py_pd_slope * t + self.py_pd_offset_s;
            if py_pd < 0.03 {
                return Err(AlgoError::invalid(
                    "py_pd_slope/py_pd_offset_s",
                    format!("PY-PD {py_pd:.3} s at T = {t} s leaves no room for PY (< 30 ms)"),
                ));
            }
            if lp_pd - py_pd < 0.05 {
                return Err(AlgoError::invalid(
                    "lp_pd_slope/lp_pd_offset_s/py_pd_slope/py_pd_offset_s",
                    format!(
                        "LP-PY {:.3} s at T = {t} s leaves no room for LP (< 50 ms)",
                        lp_pd - py_pd
                    ),
                ));
            }
            if t - lp_pd < 0.05 {
                return Err(AlgoError::invalid(
                    "lp_pd_slope/lp_pd_offset_s",
                    format!(
                        "PD-LP {:.3} s at T = {t} s leaves no room for PD (< 50 ms)",
                        t - lp_pd
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// Ground truth emitted by [`PyloricGenerator::next_sample`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TruthRecord {
    /// A spike; `sample` is its peak.
    Spike { neuron: Label, sample: u64 },
    /// A burst, reported at its end; onset / offset are the first / last spike peaks.
    Burst {
        neuron: Label,
        onset_sample: u64,
        offset_sample: u64,
    },
}

impl TruthRecord {
    /// The same record with every sample index moved by `offset` (a card that
    /// counts from 0 while the run's numbering starts later).
    pub fn shifted(self, offset: u64) -> Self {
        match self {
            Self::Spike { neuron, sample } => Self::Spike {
                neuron,
                sample: sample + offset,
            },
            Self::Burst {
                neuron,
                onset_sample,
                offset_sample,
            } => Self::Burst {
                neuron,
                onset_sample: onset_sample + offset,
                offset_sample: offset_sample + offset,
            },
        }
    }
}

/// Extracellular spike: a Gaussian peak at t = 0 followed by a wider, delayed trough.
#[derive(Debug, Clone, Copy)]
struct Shape {
    amp: f64,
    sigma: f64,
    trough_ratio: f64,
    trough_delay: f64,
    trough_sigma: f64,
    /// Support in samples before / after the peak.
    pre: i64,
    post: i64,
}

impl Shape {
    fn new(rate: f64, amp: f32, sigma: f64, ratio: f64, delay: f64, tsigma: f64) -> Self {
        Self {
            amp: f64::from(amp),
            sigma,
            trough_ratio: ratio,
            trough_delay: delay,
            trough_sigma: tsigma,
            pre: (4.0 * sigma * rate).ceil() as i64,
            post: ((delay + 4.0 * tsigma) * rate).ceil() as i64,
        }
    }

    fn at(&self, t: f64) -> f64 {
        let g = |x: f64, s: f64| (-0.5 * (x / s) * (x / s)).exp();
        self.amp
            * (g(t, self.sigma) - self.trough_ratio * g(t - self.trough_delay, self.trough_sigma))
    }
}

/// Multiplier `1 + d(t)` of a slow drift, `d` a sum of two sinusoids (see the module
/// docs); exactly 1 when the drift is off.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Drift {
    amp: f64,
    /// Radians per sample.
    w: [f64; 2],
    phase: [f64; 2],
}

impl Drift {
    pub(crate) fn new(rng: &mut SmallRng, amp: f64, rate: f64) -> Self {
        let mut d = Self {
            amp,
            ..Self::default()
        };
        for k in 0..2 {
            let period = rng.random_range(DRIFT_PERIOD_S.0..=DRIFT_PERIOD_S.1);
            d.w[k] = std::f64::consts::TAU / (period * rate);
            d.phase[k] = rng.random_range(0.0..std::f64::consts::TAU);
        }
        d
    }

    pub(crate) fn factor(&self, i: u64) -> f64 {
        if self.amp == 0.0 {
            return 1.0;
        }
        let x = i as f64;
        1.0 + self.amp
            * ((self.w[0] * x + self.phase[0]).sin() + (self.w[1] * x + self.phase[1]).sin())
    }
}

/// The bursts of one neuron class (LP, PY or PD) in the cycle in progress: how many
/// of its units are still to finish, and the span of their spikes so far.
#[derive(Debug, Clone, Copy)]
struct Group {
    active: u32,
    onset: u64,
    offset: u64,
}

#[derive(Debug, Clone, Copy)]
struct Neuron {
    label: Label,
    /// LP, PY or PD: its [`Group`].
    class: usize,
    drift: Drift,
    rate_hz: f64,
    shape: Shape,
    last_peak: Option<u64>,
    next_peak: Option<u64>,
    burst_onset: u64,
    burst_end: u64,
}

/// Samples of the PD slow wave's corners: rise start, plateau start/end, fall end.
#[derive(Debug, Clone, Copy, Default)]
struct SlowWave {
    start: u64,
    top: u64,
    plateau_end: u64,
    end: u64,
}

impl SlowWave {
    fn at(&self, i: u64) -> f64 {
        let edge = |num: u64, den: u64| {
            let x = num as f64 / den.max(1) as f64;
            0.5 - 0.5 * (std::f64::consts::PI * x).cos()
        };
        if i < self.start || i >= self.end {
            0.0
        } else if i < self.top {
            SLOW_WAVE_V * edge(i - self.start, self.top - self.start)
        } else if i <= self.plateau_end {
            SLOW_WAVE_V
        } else {
            SLOW_WAVE_V * edge(self.end - i, self.end - self.plateau_end)
        }
    }
}

const LP: usize = 0;
const PY: usize = 1;
const PD: usize = 2;

#[derive(Debug, Clone)]
pub struct PyloricGenerator {
    p: SyntheticParams,
    rate: f64,
    rng: SmallRng,
    spare_gauss: Option<f64>,
    i: u64,
    ar: f64,
    rho: f64,
    innovation_sd: f64,
    first_cycle: bool,
    next_cycle_start: u64,
    period_s: f64,
    injected_sum: f64,
    injected_n: u64,
    /// LP, PY, PD, then the further PY units.
    neurons: Vec<Neuron>,
    groups: [Group; 3],
    intra_spike_support: i64,
    slow_waves: [SlowWave; 2],
    /// The test-bed options' randomness (never drawn from with every option off).
    rng2: SmallRng,
    noise_drift: Drift,
    /// Mains radians per sample, and phase.
    mains_w: f64,
    mains_phase: f64,
}

impl PyloricGenerator {
    pub fn new(params: SyntheticParams) -> Result<Self, AlgoError> {
        params.validate()?;
        let rate = params.sample_rate_hz;
        let tau = params.period_correlation_cycles;
        let rho = if tau > 0.0 { (-1.0 / tau).exp() } else { 0.0 };
        let sd = params.period_cv * params.mean_period_s;
        let first = (FIRST_ONSET_S * rate).round() as u64;
        let mut rng2 = SmallRng::seed_from_u64(params.seed ^ TESTBED_SEED);
        let mut neuron = |label, class, rate_hz, shape| Neuron {
            label,
            class,
            drift: Drift::new(&mut rng2, params.amplitude_drift, rate),
            rate_hz,
            shape,
            last_peak: None,
            next_peak: None,
            burst_onset: 0,
            burst_end: 0,
        };
        let mut neurons = vec![
            neuron(
                Label::Lp,
                LP,
                35.0,
                Shape::new(rate, params.lp_spike_v, 0.000_25, 0.45, 0.000_7, 0.000_4),
            ),
            neuron(
                Label::Py,
                PY,
                45.0,
                Shape::new(rate, params.py_spike_v, 0.000_2, 0.6, 0.000_5, 0.000_3),
            ),
            neuron(
                Label::Pd,
                PD,
                30.0,
                Shape::new(rate, params.pd_spike_v, 0.000_3, 0.3, 0.000_9, 0.000_6),
            ),
        ];
        for _ in 1..params.py_units {
            let mut u = |lo: f64, hi: f64| rng2.random_range(lo..=hi);
            let amp = params.py_spike_v * u(0.7, 1.3) as f32;
            let shape = Shape::new(
                rate,
                amp,
                0.000_2 * u(0.8, 1.25),
                u(0.4, 0.8),
                0.000_5 * u(0.8, 1.3),
                0.000_3 * u(0.8, 1.3),
            );
            let rate_hz = 45.0 * u(0.85, 1.15);
            let drift = Drift::new(&mut rng2, params.amplitude_drift, rate);
            neurons.push(Neuron {
                label: Label::Py,
                class: PY,
                drift,
                rate_hz,
                shape,
                last_peak: None,
                next_peak: None,
                burst_onset: 0,
                burst_end: 0,
            });
        }
        let noise_drift = Drift::new(&mut rng2, params.noise_drift, rate);
        let mains_phase = rng2.random_range(0.0..std::f64::consts::TAU);
        neurons[LP].next_peak = Some(first);
        neurons[LP].burst_onset = first;
        neurons[LP].burst_end = u64::MAX;
        let mut g = Self {
            p: params,
            rate,
            rng: SmallRng::seed_from_u64(params.seed),
            spare_gauss: None,
            i: 0,
            ar: 0.0,
            rho,
            innovation_sd: sd * (1.0 - rho * rho).sqrt(),
            first_cycle: true,
            next_cycle_start: first,
            period_s: params.mean_period_s,
            injected_sum: 0.0,
            injected_n: 0,
            neurons,
            groups: [Group {
                active: 0,
                onset: u64::MAX,
                offset: 0,
            }; 3],
            intra_spike_support: (4.0 * INTRA_SPIKE_SIGMA_S * rate).ceil() as i64,
            slow_waves: [SlowWave::default(); 2],
            rng2,
            noise_drift,
            mains_w: std::f64::consts::TAU * params.mains_hz / rate,
            mains_phase,
        };
        // Start the period process in its stationary distribution.
        g.ar = sd * g.gauss();
        Ok(g)
    }

    fn gauss(&mut self) -> f64 {
        if let Some(z) = self.spare_gauss.take() {
            return z;
        }
        // Box–Muller; 1 − U keeps the logarithm's argument in (0, 1].
        let u1 = 1.0 - self.rng.random::<f64>();
        let u2 = self.rng.random::<f64>();
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (std::f64::consts::TAU * u2).sin_cos();
        self.spare_gauss = Some(r * s);
        r * c
    }

    fn samples(&self, seconds: f64) -> u64 {
        (seconds.max(0.0) * self.rate).round() as u64
    }

    fn plan_cycle(&mut self, s0: u64) {
        let p = self.p;
        let mean_current = if self.injected_n > 0 {
            self.injected_sum / self.injected_n as f64
        } else {
            0.0
        };
        self.injected_sum = 0.0;
        self.injected_n = 0;
        if !self.first_cycle {
            self.ar = self.rho * self.ar + self.innovation_sd * self.gauss();
        }
        self.first_cycle = false;
        let t = (p.mean_period_s + self.ar - p.current_gain_s_per_na * mean_current)
            .clamp(MIN_PERIOD_S, MAX_PERIOD_S);
        self.period_s = t;
        let jitter_pd = self.rng.random_range(-ONSET_JITTER_S..=ONSET_JITTER_S);
        let jitter_py = self.rng.random_range(-ONSET_JITTER_S..=ONSET_JITTER_S);
        let lp_pd = p.lp_pd_slope * t + p.lp_pd_offset_s;
        let py_pd = p.py_pd_slope * t + p.py_pd_offset_s;
        let pd_on_s = lp_pd + jitter_pd;
        let py_on_s = pd_on_s - (py_pd + jitter_py);
        let mut lp_dur = (0.12 + 0.05 * t).min(0.7 * py_on_s);
        if p.lp_py_overlap_s > 0.0 {
            lp_dur = lp_dur.max(py_on_s + p.lp_py_overlap_s.min(0.5 * py_pd));
        }
        let py_dur = (0.2 * t).min(0.85 * py_pd);
        let pd_dur = (0.12 + 0.06 * t).min(0.7 * (t - lp_pd));

        let pd_on = s0 + self.samples(pd_on_s);
        let py_on = s0 + self.samples(py_on_s);
        self.next_cycle_start = s0 + self.samples(t).max(1);
        let lp_end = s0 + self.samples(lp_dur);
        let py_end = py_on + self.samples(py_dur);
        let pd_end = pd_on + self.samples(pd_dur);
        let mut dropped = [false; 3];
        if p.burst_drop_probability > 0.0 {
            for d in &mut dropped {
                *d = self.rng2.random::<f64>() < p.burst_drop_probability;
            }
        }
        let lp = &mut self.neurons[LP];
        lp.burst_onset = s0;
        lp.burst_end = lp_end;
        // The first LP spike of this cycle was scheduled at s0 when the previous
        // burst ended (or by `new`); a dropped burst cancels it.
        lp.next_peak = (!dropped[LP]).then_some(s0);
        for (n, on, end) in [(PY, py_on, py_end), (PD, pd_on, pd_end)] {
            let nr = &mut self.neurons[n];
            nr.next_peak = (!dropped[n]).then_some(on);
            nr.burst_onset = on;
            nr.burst_end = end;
        }
        for n in 3..self.neurons.len() {
            let mut jitter = || {
                let s = self.rng2.random_range(-PY_UNIT_JITTER_S..=PY_UNIT_JITTER_S);
                (s * self.rate).round() as i64
            };
            let on = py_on.saturating_add_signed(jitter());
            let end = py_end.saturating_add_signed(jitter()).max(on);
            let nr = &mut self.neurons[n];
            nr.next_peak = (!dropped[PY]).then_some(on);
            nr.burst_onset = on;
            nr.burst_end = end;
        }
        for (c, g) in self.groups.iter_mut().enumerate() {
            let units = if c == PY { self.p.py_units } else { 1 };
            *g = Group {
                active: if dropped[c] { 0 } else { units },
                onset: u64::MAX,
                offset: 0,
            };
        }
        self.slow_waves[0] = self.slow_waves[1];
        self.slow_waves[1] = if dropped[PD] {
            SlowWave::default()
        } else {
            SlowWave {
                start: pd_on.saturating_sub(self.samples(SLOW_WAVE_RISE_S)),
                top: pd_on,
                plateau_end: pd_end,
                end: pd_end + self.samples(SLOW_WAVE_FALL_S),
            }
        };
    }

    /// Produces the next sample (index = [`Self::sample_index`]) given the current (nA)
    /// injected into PD at this tick: `out[0]` extracellular volts, `out[1]` PD
    /// intracellular volts. Calls `truth` for each record completed at this sample (see
    /// the module docs). Non-finite currents count as 0.
    pub fn next_sample(
        &mut self,
        injected_na: f32,
        out: &mut [f32; 2],
        truth: &mut dyn FnMut(TruthRecord),
    ) {
        let i = self.i;
        if i == self.next_cycle_start {
            self.plan_cycle(i);
        }
        if injected_na.is_finite() {
            self.injected_sum += f64::from(injected_na);
        }
        self.injected_n += 1;

        let noise = f64::from(self.p.noise_v) * self.noise_drift.factor(i);
        let mut ext = noise * self.gauss();
        let mut intra = INTRA_REST_V + 0.5 * noise * self.gauss();
        intra += self.slow_waves[0].at(i) + self.slow_waves[1].at(i);
        if self.p.mains_v > 0.0 {
            let phi = self.mains_w * i as f64 + self.mains_phase;
            let m = f64::from(self.p.mains_v) * (phi.sin() + (3.0 * phi).sin() / 3.0);
            ext += m;
            intra += m;
        }
        for (k, n) in self.neurons.iter().enumerate() {
            for peak in [n.last_peak, n.next_peak].into_iter().flatten() {
                let off = i as i64 - peak as i64;
                if off >= -n.shape.pre && off <= n.shape.post {
                    ext += n.drift.factor(i) * n.shape.at(off as f64 / self.rate);
                }
                if k == PD && off.abs() <= self.intra_spike_support {
                    let x = off as f64 / self.rate / INTRA_SPIKE_SIGMA_S;
                    intra += INTRA_SPIKE_V * (-0.5 * x * x).exp();
                }
            }
        }

        for k in 0..self.neurons.len() {
            if self.neurons[k].next_peak != Some(i) {
                continue;
            }
            // The further PY units draw from the test-bed generator, so that the
            // first three neurons' stream is the default card's.
            let jitter = if k < 3 {
                self.rng.random_range(0.8..=1.2)
            } else {
                self.rng2.random_range(0.8..=1.2)
            };
            let n = &mut self.neurons[k];
            truth(TruthRecord::Spike {
                neuron: n.label,
                sample: i,
            });
            n.last_peak = Some(i);
            let interval = ((jitter / n.rate_hz) * self.rate).round().max(1.0) as u64;
            let candidate = i + interval;
            if candidate <= n.burst_end {
                n.next_peak = Some(candidate);
                continue;
            }
            let g = &mut self.groups[n.class];
            g.active = g.active.saturating_sub(1);
            g.onset = g.onset.min(n.burst_onset);
            g.offset = g.offset.max(i);
            if g.active == 0 {
                truth(TruthRecord::Burst {
                    neuron: n.label,
                    onset_sample: g.onset,
                    offset_sample: g.offset,
                });
            }
            if k == LP {
                // The next cycle's first LP spike is already fixed; its end is planned
                // when that cycle starts.
                n.next_peak = Some(self.next_cycle_start);
                n.burst_onset = self.next_cycle_start;
                n.burst_end = u64::MAX;
            } else {
                n.next_peak = None;
            }
        }

        out[0] = ext as f32;
        out[1] = intra as f32;
        self.i += 1;
    }

    /// Index of the next sample to be produced (= samples produced so far).
    pub fn sample_index(&self) -> u64 {
        self.i
    }

    /// Period of the cycle in progress, in seconds.
    pub fn period_s(&self) -> f64 {
        self.period_s
    }

    pub fn params(&self) -> SyntheticParams {
        self.p
    }

    /// The next `n` samples with no current injected, as channel arrays, and the
    /// truth they produced (open loop: for offline training and evaluation).
    pub fn record(&mut self, n: usize) -> SyntheticRecording {
        let mut r = SyntheticRecording {
            first_sample: self.i,
            extracellular: Vec::with_capacity(n),
            intracellular: Vec::with_capacity(n),
            truth: Vec::new(),
        };
        let mut out = [0.0f32; 2];
        for _ in 0..n {
            self.next_sample(0.0, &mut out, &mut |t| r.truth.push(t));
            r.extracellular.push(out[0]);
            r.intracellular.push(out[1]);
        }
        r
    }
}

/// A stretch of [`PyloricGenerator::record`]ed samples.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SyntheticRecording {
    /// Index of the first sample.
    pub first_sample: u64,
    pub extracellular: Vec<f32>,
    pub intracellular: Vec<f32>,
    /// Spikes and bursts, in the order the generator reported them.
    pub truth: Vec<TruthRecord>,
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
pub(crate) mod tests {
    use super::*;
    use hybrot_algo::intervals::linear_fit;
    use hybrot_algo::normalise::Normaliser;

    pub(crate) fn generate(
        params: SyntheticParams,
        n: u64,
        current: impl Fn(u64) -> f32,
    ) -> (Vec<[f32; 2]>, Vec<TruthRecord>) {
        let mut g = PyloricGenerator::new(params).unwrap();
        let mut samples = Vec::with_capacity(n as usize);
        let mut truth = Vec::new();
        let mut out = [0.0f32; 2];
        for i in 0..n {
            assert_eq!(g.sample_index(), i);
            g.next_sample(current(i), &mut out, &mut |r| truth.push(r));
            samples.push(out);
        }
        (samples, truth)
    }

    /// FNV-1a over the samples' bits and the truth records.
    fn checksum(samples: &[[f32; 2]], truth: &[TruthRecord]) -> u64 {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        let mut eat = |x: u64| {
            for b in x.to_le_bytes() {
                h ^= u64::from(b);
                h = h.wrapping_mul(0x0000_0100_0000_01b3);
            }
        };
        for s in samples {
            eat(u64::from(s[0].to_bits()));
            eat(u64::from(s[1].to_bits()));
        }
        for r in truth {
            match *r {
                TruthRecord::Spike { neuron, sample } => {
                    eat(neuron as u64);
                    eat(sample);
                }
                TruthRecord::Burst {
                    neuron,
                    onset_sample,
                    offset_sample,
                } => {
                    eat(100 + neuron as u64);
                    eat(onset_sample);
                    eat(offset_sample);
                }
            }
        }
        h
    }

    /// The default card's output, sample for sample, as it was before the test-bed
    /// options (py_units, drift, mains, dropped bursts, LP/PY overlap) were added:
    /// each option is off by default and must not touch the default stream.
    #[test]
    fn default_output_is_unchanged() {
        let (s, t) = generate(SyntheticParams::default(), 300_000, |_| 0.0);
        let (s2, t2) = generate(
            SyntheticParams {
                seed: 7,
                ..SyntheticParams::default()
            },
            100_000,
            |i| if i > 50_000 { -1.0 } else { 0.0 },
        );
        // Computed from the generator at commit a54fbf9, before the options existed.
        assert_eq!(checksum(&s, &t), 0x1dfd_1250_c85a_c648);
        assert_eq!(checksum(&s2, &t2), 0x4175_d0b4_47bc_eb98);
    }

    #[test]
    fn record_is_next_sample_in_channel_arrays() {
        let p = SyntheticParams::default();
        let (samples, truth) = generate(p, 5_000, |_| 0.0);
        let r = PyloricGenerator::new(p).unwrap().record(5_000);
        assert_eq!(r.first_sample, 0);
        assert_eq!(r.truth, truth);
        for (i, s) in samples.iter().enumerate() {
            assert_eq!([r.extracellular[i], r.intracellular[i]], *s);
        }
    }

    pub(crate) fn bursts(truth: &[TruthRecord]) -> Vec<(Label, u64, u64)> {
        truth
            .iter()
            .filter_map(|r| match *r {
                TruthRecord::Burst {
                    neuron,
                    onset_sample,
                    offset_sample,
                } => Some((neuron, onset_sample, offset_sample)),
                TruthRecord::Spike { .. } => None,
            })
            .collect()
    }

    fn z_score(samples: &[[f32; 2]], calibration: u64) -> Vec<Option<[f32; 2]>> {
        let mut n = Normaliser::new(2, calibration).unwrap();
        let mut z = [0.0f32; 2];
        samples
            .iter()
            .map(|s| n.push(s, &mut z).then_some(z))
            .collect()
    }

    #[test]
    fn validate_rejects_bad_parameters() {
        assert!(SyntheticParams::default().validate().is_ok());
        let d = SyntheticParams::default();
        let bad = [
            SyntheticParams {
                sample_rate_hz: 0.0,
                ..d
            },
            SyntheticParams {
                mean_period_s: 5.0,
                ..d
            },
            SyntheticParams {
                period_cv: f64::NAN,
                ..d
            },
            SyntheticParams { noise_v: -1.0, ..d },
            // PD onset after the shortest period ends.
            SyntheticParams {
                lp_pd_slope: 0.95,
                ..d
            },
            // PY onset before LP onset.
            SyntheticParams {
                py_pd_slope: 0.6,
                ..d
            },
        ];
        for b in bad {
            assert!(PyloricGenerator::new(b).is_err(), "{b:?}");
        }
    }

    #[test]
    fn deterministic_per_seed() {
        let p = SyntheticParams::default();
        let (a, ta) = generate(p, 20_000, |_| 0.0);
        let (b, tb) = generate(p, 20_000, |_| 0.0);
        assert_eq!(a, b);
        assert_eq!(ta, tb);
        let (c, _) = generate(SyntheticParams { seed: 2, ..p }, 20_000, |_| 0.0);
        assert_ne!(a, c);
    }

    #[test]
    fn bursts_follow_the_triphasic_order_and_invariants() {
        let p = SyntheticParams::default();
        let (_, truth) = generate(p, 600_000, |_| 0.0);
        let b = bursts(&truth);
        assert!(b.len() >= 3 * 55, "{} bursts", b.len());
        let order = [Label::Lp, Label::Py, Label::Pd];
        for (k, w) in b.windows(2).enumerate() {
            assert_eq!(w[0].0, order[k % 3]);
            // Each burst is over before the next one starts.
            assert!(w[0].2 < w[1].1, "{:?} overlaps {:?}", w[0], w[1]);
            if w[0].0 == Label::Lp {
                assert!(
                    w[1].1 - w[0].2 >= 300,
                    "LP ends only {} samples before PY",
                    w[1].1 - w[0].2
                );
            }
        }
        // Spikes are inside their bursts and each burst starts with a spike.
        for r in &truth {
            if let TruthRecord::Spike { neuron, sample } = *r {
                assert!(b
                    .iter()
                    .any(|&(l, on, off)| l == neuron && on <= sample && sample <= off));
            }
        }
        let (mut period, mut lp_pd, mut py_pd) = (vec![], vec![], vec![]);
        for c in b.chunks(3).collect::<Vec<_>>().windows(2) {
            let (cur, next) = (c[0], c[1]);
            if cur.len() < 3 || next.is_empty() {
                continue;
            }
            period.push((next[0].1 - cur[0].1) as f64 / 1e4);
            lp_pd.push((cur[2].1 - cur[0].1) as f64 / 1e4);
            py_pd.push((cur[2].1 - cur[1].1) as f64 / 1e4);
        }
        let mean = period.iter().sum::<f64>() / period.len() as f64;
        assert!((mean - 1.0).abs() < 0.05, "mean period {mean}");
        let f = linear_fit(&period, &lp_pd).unwrap();
        assert!((f.slope - 0.55).abs() < 0.08, "{f:?}");
        assert!(f.r_squared > 0.8, "{f:?}");
        let f = linear_fit(&period, &py_pd).unwrap();
        assert!((f.slope - 0.25).abs() < 0.08, "{f:?}");
    }

    #[test]
    fn extracellular_spike_sizes_after_z_scoring() {
        let (s, truth) = generate(SyntheticParams::default(), 100_000, |_| 0.0);
        let z = z_score(&s, 50_000);
        let (mut lp_min, mut py_max, mut pd_max) =
            (f32::INFINITY, f32::NEG_INFINITY, f32::NEG_INFINITY);
        let mut counts = [0usize; 4];
        for r in &truth {
            if let TruthRecord::Spike { neuron, sample } = *r {
                let Some(v) = z[sample as usize] else {
                    continue;
                };
                let v = v[0];
                counts[neuron as usize] += 1;
                match neuron {
                    Label::Lp => lp_min = lp_min.min(v),
                    Label::Py => py_max = py_max.max(v),
                    Label::Pd => pd_max = pd_max.max(v),
                    Label::Noise => {}
                }
            }
        }
        println!(
            "LP min {lp_min:.2} z, PY max {py_max:.2} z, PD max {pd_max:.2} z, counts {counts:?}"
        );
        assert!(counts[1] > 20 && counts[2] > 20 && counts[3] > 20);
        assert!(lp_min > 5.0, "LP spike peak {lp_min} z");
        assert!(py_max < 4.0, "PY spike peak {py_max} z");
        assert!(pd_max < 4.0, "PD spike peak {pd_max} z");
        // The spike peaks are the waveform maxima at this resolution.
        let lp_peak = truth.iter().find_map(|r| match *r {
            TruthRecord::Spike {
                neuron: Label::Lp,
                sample,
            } if sample > 60_000 => Some(sample as usize),
            _ => None,
        });
        let k = lp_peak.unwrap();
        assert!(s[k][0] > s[k - 1][0] && s[k][0] > s[k + 1][0]);
    }

    #[test]
    fn intracellular_crosses_two_z_only_at_pd_bursts() {
        let (s, truth) = generate(SyntheticParams::default(), 100_000, |_| 0.0);
        let z = z_score(&s, 50_000);
        let b: Vec<(u64, u64)> = bursts(&truth)
            .into_iter()
            .filter(|&(l, on, _)| l == Label::Pd && on > 50_100)
            .map(|(_, on, off)| (on, off))
            .collect();
        assert!(b.len() >= 4);
        let intra = |i: u64| z[i as usize].map_or(f32::NAN, |v| v[1]);
        for w in b.windows(2) {
            let (on, off) = w[0];
            let next_on = w[1].0;
            // The first crossing is within 1 ms before the first spike's peak.
            let first = (on - 30..=on).find(|&i| intra(i) > 2.0);
            let first = first.unwrap_or_else(|| panic!("no 2 z crossing at PD onset {on}"));
            assert!(on - first <= 10, "crossing {} samples early", on - first);
            // From the end of the last spike until the next burst's first spike rises.
            let max_between = (off + 15..next_on - 10)
                .map(intra)
                .fold(f32::NEG_INFINITY, f32::max);
            println!("PD burst {on}: crossing {} samples early, {:.2} z just before, max {max_between:.2} z between", on - first, intra(on - 1));
            assert!(
                max_between < 2.0,
                "intracellular {max_between} z between bursts {off}..{next_on}"
            );
        }
    }

    /// The three test beds' options (config/testbeds/*.toml) at `period` s.
    fn testbed(period: f64) -> SyntheticParams {
        SyntheticParams {
            mean_period_s: period,
            pd_spike_v: 0.08,
            py_units: 3,
            lp_py_overlap_s: 0.02,
            amplitude_drift: 0.2,
            noise_drift: 0.2,
            mains_v: 0.02,
            burst_drop_probability: 0.05,
            ..SyntheticParams::default()
        }
    }

    fn onsets(truth: &[TruthRecord], label: Label) -> Vec<u64> {
        bursts(truth)
            .into_iter()
            .filter(|b| b.0 == label)
            .map(|b| b.1)
            .collect()
    }

    #[test]
    fn validate_rejects_bad_testbed_options() {
        let d = SyntheticParams::default();
        let bad = [
            SyntheticParams { py_units: 0, ..d },
            SyntheticParams { py_units: 7, ..d },
            SyntheticParams {
                lp_py_overlap_s: 0.06,
                ..d
            },
            SyntheticParams {
                amplitude_drift: 0.41,
                ..d
            },
            SyntheticParams {
                noise_drift: f64::NAN,
                ..d
            },
            SyntheticParams { mains_v: -0.1, ..d },
            SyntheticParams {
                mains_hz: 120.0,
                ..d
            },
            // The 150 Hz harmonic would alias at 250 Hz.
            SyntheticParams {
                sample_rate_hz: 500.0,
                ..d
            },
            SyntheticParams {
                burst_drop_probability: 0.6,
                ..d
            },
        ];
        for b in bad {
            assert!(PyloricGenerator::new(b).is_err(), "{b:?}");
        }
        for period in [0.5, 1.0, 2.0] {
            assert!(testbed(period).validate().is_ok());
        }
    }

    #[test]
    fn fast_and_slow_periods_give_triphasic_rhythms() {
        for period in [0.5, 2.0] {
            let p = SyntheticParams {
                mean_period_s: period,
                ..SyntheticParams::default()
            };
            let (_, truth) = generate(p, (60.0 * 1e4) as u64, |_| 0.0);
            let b = bursts(&truth);
            let order = [Label::Lp, Label::Py, Label::Pd];
            for (k, w) in b.windows(2).enumerate() {
                assert_eq!(w[0].0, order[k % 3], "T = {period}");
                assert!(
                    w[0].2 < w[1].1,
                    "T = {period}: {:?} overlaps {:?}",
                    w[0],
                    w[1]
                );
            }
            let lp = onsets(&truth, Label::Lp);
            let mean = (lp[lp.len() - 1] - lp[0]) as f64 / (lp.len() - 1) as f64 / 1e4;
            // Bursts scale with the period: PY's lasts 0.2 T.
            let py: Vec<f64> = b
                .iter()
                .filter(|x| x.0 == Label::Py)
                .map(|x| (x.2 - x.1) as f64 / 1e4)
                .collect();
            let py_mean = py.iter().sum::<f64>() / py.len() as f64;
            println!("T = {period}: mean period {mean:.3} s, PY burst {py_mean:.3} s");
            assert!((mean - period).abs() < 0.05 * period, "mean period {mean}");
            assert!(
                (py_mean - 0.2 * period).abs() < 0.06 * period,
                "PY burst {py_mean} s at T = {period}"
            );
        }
    }

    #[test]
    fn testbed_options_are_deterministic_and_leave_the_first_stream_alone() {
        let p = testbed(1.0);
        let (a, ta) = generate(p, 50_000, |_| 0.0);
        let (b, tb) = generate(p, 50_000, |_| 0.0);
        assert_eq!(a, b);
        assert_eq!(ta, tb);
        let (c, _) = generate(SyntheticParams { seed: 2, ..p }, 50_000, |_| 0.0);
        assert_ne!(a, c);
    }

    #[test]
    fn several_py_units_burst_together_as_one_truth_burst() {
        let one = SyntheticParams::default();
        let three = SyntheticParams { py_units: 3, ..one };
        let count = |truth: &[TruthRecord]| {
            truth
                .iter()
                .filter(|r| {
                    matches!(
                        r,
                        TruthRecord::Spike {
                            neuron: Label::Py,
                            ..
                        }
                    )
                })
                .count()
        };
        let (_, t1) = generate(one, 300_000, |_| 0.0);
        let (_, t3) = generate(three, 300_000, |_| 0.0);
        let ratio = count(&t3) as f64 / count(&t1) as f64;
        println!(
            "PY spikes: {} with one unit, {} with three",
            count(&t1),
            count(&t3)
        );
        assert!((2.6..3.4).contains(&ratio), "ratio {ratio}");
        // Still one PY burst per cycle, in the LP → PY → PD order.
        assert_eq!(onsets(&t3, Label::Py).len(), onsets(&t1, Label::Py).len());
        let b = bursts(&t3);
        let last = b[b.len() - 1].2;
        for r in &t3 {
            if let TruthRecord::Spike { neuron, sample } = *r {
                // (Spikes after the last reported burst belong to one still open.)
                assert!(
                    sample > last
                        || b.iter()
                            .any(|&(l, on, off)| l == neuron && on <= sample && sample <= off),
                    "{neuron:?} spike at {sample} outside the truth bursts"
                );
            }
        }
        // Some PY spikes fall within 1 ms of another PY spike (overlaps).
        let mut py: Vec<u64> = t3
            .iter()
            .filter_map(|r| match *r {
                TruthRecord::Spike {
                    neuron: Label::Py,
                    sample,
                } => Some(sample),
                _ => None,
            })
            .collect();
        py.sort_unstable();
        let close = py.windows(2).filter(|w| w[1] - w[0] <= 10).count();
        println!("{close} of {} PY spikes within 1 ms of the next", py.len());
        assert!(close > py.len() / 20, "{close} close pairs");
        // The extracellular peaks of the PY spikes vary more than one unit's do.
        let spread = |s: &[[f32; 2]], t: &[TruthRecord]| {
            let v: Vec<f64> = t
                .iter()
                .filter_map(|r| match *r {
                    TruthRecord::Spike {
                        neuron: Label::Py,
                        sample,
                    } => Some(f64::from(s[sample as usize][0])),
                    _ => None,
                })
                .collect();
            let m = v.iter().sum::<f64>() / v.len() as f64;
            (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / v.len() as f64).sqrt()
        };
        let low_noise = |p: SyntheticParams| {
            generate(
                SyntheticParams {
                    noise_v: 0.002,
                    ..p
                },
                300_000,
                |_| 0.0,
            )
        };
        let ((s1, t1), (s3, t3)) = (low_noise(one), low_noise(three));
        let (sd1, sd3) = (spread(&s1, &t1), spread(&s3, &t3));
        println!("PY peak sd {sd1:.4} V with one unit, {sd3:.4} V with three");
        assert!(sd3 > 1.3 * sd1, "{sd3} vs {sd1}");
    }

    #[test]
    fn lp_overlaps_py_by_the_configured_time() {
        let p = SyntheticParams {
            lp_py_overlap_s: 0.02,
            ..SyntheticParams::default()
        };
        let (_, truth) = generate(p, 300_000, |_| 0.0);
        let b = bursts(&truth);
        let mut overlaps = vec![];
        for w in b.windows(2) {
            if w[0].0 == Label::Lp && w[1].0 == Label::Py {
                // The truth LP burst ends at its last spike, up to one interval
                // (≤ 1.2 / 35 Hz) before the planned end.
                overlaps.push(w[0].2 as f64 / 1e4 - w[1].1 as f64 / 1e4);
            }
        }
        let lo = overlaps.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = overlaps.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        println!(
            "LP end - PY onset in [{lo:.4}, {hi:.4}] s over {} cycles",
            overlaps.len()
        );
        assert!(overlaps.len() > 25);
        assert!(
            hi <= 0.0201 && lo > 0.02 - 1.2 / 35.0 - 1e-4,
            "[{lo}, {hi}]"
        );
        assert!(overlaps.iter().filter(|&&o| o > 0.0).count() > overlaps.len() / 3);
    }

    #[test]
    fn dropped_bursts_leave_no_spikes_and_no_pd_slow_wave() {
        let p = SyntheticParams {
            burst_drop_probability: 0.2,
            ..SyntheticParams::default()
        };
        let n = 1_200_000;
        let (s, truth) = generate(p, n, |_| 0.0);
        let (_, full) = generate(SyntheticParams::default(), n, |_| 0.0);
        let cycles = onsets(&full, Label::Lp).len() as f64;
        for label in [Label::Lp, Label::Py, Label::Pd] {
            let kept = onsets(&truth, label).len() as f64;
            let dropped = 1.0 - kept / cycles;
            println!("{label:?}: {kept} of ~{cycles} bursts, {dropped:.3} dropped");
            assert!(
                (0.12..0.28).contains(&dropped),
                "{label:?} dropped {dropped}"
            );
        }
        // Every spike is inside a truth burst of its neuron.
        let b = bursts(&truth);
        for r in &truth {
            if let TruthRecord::Spike { neuron, sample } = *r {
                assert!(b
                    .iter()
                    .any(|&(l, on, off)| l == neuron && on <= sample && sample <= off));
            }
        }
        // Between consecutive kept PD bursts more than 1.5 periods apart, the
        // intracellular trace stays near rest (no slow wave, no spikes).
        let pd: Vec<(u64, u64)> = b
            .iter()
            .filter(|x| x.0 == Label::Pd)
            .map(|x| (x.1, x.2))
            .collect();
        let mut gaps = 0;
        for w in pd.windows(2) {
            if w[1].0 - w[0].1 > 15_000 {
                gaps += 1;
                let quiet = (w[0].1 + 1_000..w[0].1 + 10_000)
                    .map(|i| s[i as usize][1])
                    .fold(f32::NEG_INFINITY, f32::max);
                assert!(
                    quiet < INTRA_REST_V as f32 + 0.1,
                    "intracellular {quiet} V in a dropped PD burst"
                );
            }
        }
        assert!(gaps > 10, "{gaps} dropped PD bursts seen");
    }

    /// Amplitude of the `hz` component of `x` (least-squares sinusoid).
    fn tone(x: &[f64], hz: f64, rate: f64) -> f64 {
        let (mut c, mut s) = (0.0, 0.0);
        for (i, v) in x.iter().enumerate() {
            let ph = std::f64::consts::TAU * hz * i as f64 / rate;
            c += v * ph.cos();
            s += v * ph.sin();
        }
        2.0 * (c * c + s * s).sqrt() / x.len() as f64
    }

    #[test]
    fn mains_adds_50_and_150_hz_to_both_channels() {
        let quiet = SyntheticParams::default();
        let mains = SyntheticParams {
            mains_v: 0.03,
            ..quiet
        };
        let (q, _) = generate(quiet, 100_000, |_| 0.0);
        let (m, _) = generate(mains, 100_000, |_| 0.0);
        for ch in 0..2 {
            let x: Vec<f64> = m.iter().map(|v| f64::from(v[ch])).collect();
            let y: Vec<f64> = q.iter().map(|v| f64::from(v[ch])).collect();
            let (a50, a150, q50) = (
                tone(&x, 50.0, 1e4),
                tone(&x, 150.0, 1e4),
                tone(&y, 50.0, 1e4),
            );
            println!(
                "channel {ch}: 50 Hz {a50:.4} V, 150 Hz {a150:.4} V, without mains {q50:.4} V"
            );
            assert!((a50 - 0.03).abs() < 0.003, "{a50}");
            assert!((a150 - 0.01).abs() < 0.003, "{a150}");
            assert!(q50 < 0.003, "{q50}");
        }
    }

    #[test]
    fn amplitude_and_noise_drift_by_the_configured_relative_sd() {
        let rel_sd = |v: &[f64]| {
            let m = v.iter().sum::<f64>() / v.len() as f64;
            (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / v.len() as f64).sqrt() / m
        };
        let lp_peaks = |p: SyntheticParams| {
            let (s, t) = generate(p, 3_000_000, |_| 0.0);
            let v: Vec<f64> = t
                .iter()
                .filter_map(|r| match *r {
                    TruthRecord::Spike {
                        neuron: Label::Lp,
                        sample,
                    } => Some(f64::from(s[sample as usize][0])),
                    _ => None,
                })
                .collect();
            rel_sd(&v)
        };
        let still = lp_peaks(SyntheticParams::default());
        let drifting = lp_peaks(SyntheticParams {
            amplitude_drift: 0.2,
            ..SyntheticParams::default()
        });
        println!("LP peak relative sd over 300 s: {still:.3} still, {drifting:.3} drifting");
        assert!(still < 0.05, "{still}");
        assert!((0.1..0.3).contains(&drifting), "{drifting}");

        // Noise only (no spikes): the σ of 1 s blocks drifts.
        let silent = SyntheticParams {
            lp_spike_v: 0.0,
            py_spike_v: 0.0,
            pd_spike_v: 0.0,
            noise_drift: 0.2,
            ..SyntheticParams::default()
        };
        let (s, _) = generate(silent, 3_000_000, |_| 0.0);
        let sds: Vec<f64> = s
            .chunks(10_000)
            .map(|c| {
                let v: Vec<f64> = c.iter().map(|x| f64::from(x[0])).collect();
                let m = v.iter().sum::<f64>() / v.len() as f64;
                (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / v.len() as f64).sqrt()
            })
            .collect();
        let r = rel_sd(&sds);
        println!("noise σ per second: relative sd {r:.3}");
        assert!((0.1..0.3).contains(&r), "{r}");
    }

    #[test]
    fn hyperpolarising_current_lengthens_the_period() {
        let p = SyntheticParams::default();
        let mean_period = |current: f32| {
            let (_, truth) = generate(p, 300_000, |_| current);
            let lp: Vec<u64> = bursts(&truth)
                .into_iter()
                .filter(|b| b.0 == Label::Lp)
                .map(|b| b.1)
                .collect();
            (lp[lp.len() - 1] - lp[1]) as f64 / (lp.len() - 2) as f64 / 1e4
        };
        let (free, held) = (mean_period(0.0), mean_period(-2.0));
        println!("mean period {free:.3} s free, {held:.3} s at -2 nA");
        assert!(held > free + 0.05, "{held} vs {free}");
    }
}
