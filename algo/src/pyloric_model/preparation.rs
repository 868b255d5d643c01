//! The network as a two-channel preparation sampled by a card: the model steps
//! several times per sample; a seeded Ornstein–Uhlenbeck current into each neuron
//! gives the cycle-to-cycle variability; the card's injected current reaches one
//! neuron; the nerve channel is a weighted sum of each neuron's dV/dt (biphasic
//! spikes whose shape and size are the neuron's own), with extra PY neurons as
//! jittered copies of the model's PY; the intracellular channel is the PD membrane
//! potential through an amplifier gain. Truth: a spike is a local maximum of V above
//! −10 mV, bursts are separated by more than 150 ms without a spike and last more
//! than 40 ms (the reference's summary statistics, `pyloric/summary_statistics.py`).

use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

use super::network::{Network, MAX_DT_MS};
use super::parameters::{CircuitParameters, AB_PD, LP, NEURONS, PY};
use crate::synthetic::TruthRecord;
use crate::{AlgoError, Label};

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

/// Settings of a [`VirtualPreparation`].
#[derive(Debug, Clone, PartialEq)]
pub struct PreparationParams {
    pub sample_rate_hz: f64,
    pub circuit: CircuitParameters,
    /// Longest model step (ms); the step used divides the sample period.
    pub max_dt_ms: f64,
    pub seed: u64,
    /// Standard deviation of the noise current into each neuron (nA).
    pub noise_na: f64,
    /// Correlation time of the noise current (ms).
    pub noise_tau_ms: f64,
    /// Neuron the card's output current reaches.
    pub injection_target: Label,
    /// Model time run before the first sample, so the rhythm has settled (s).
    pub warm_up_s: f64,
    /// Nerve volts per V/s of each neuron's dV/dt: LP, PY, PD.
    pub nerve_gain: [f64; 3],
    /// PY neurons on the nerve: the model's PY and `py_copies - 1` delayed copies.
    pub py_copies: usize,
    /// Standard deviation of each copy's wandering delay (ms).
    pub py_copy_jitter_ms: f64,
    /// White noise on the nerve channel (V, standard deviation).
    pub nerve_noise_v: f64,
    /// Intracellular amplifier gain (V out per V of membrane potential).
    pub intracellular_gain: f64,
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
            nerve_gain: [0.004, 0.001, 0.001],
            py_copies: 2,
            py_copy_jitter_ms: 0.5,
            nerve_noise_v: 0.01,
            intracellular_gain: 10.0,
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
        let finite_non_negative = |name: &'static str, x: f64, max: f64| {
            if x.is_finite() && (0.0..=max).contains(&x) {
                Ok(())
            } else {
                Err(AlgoError::invalid(
                    name,
                    format!("{x}: expected [0, {max}]"),
                ))
            }
        };
        finite_non_negative("noise_na", self.noise_na, 10.0)?;
        finite_non_negative("warm_up_s", self.warm_up_s, 600.0)?;
        finite_non_negative("py_copy_jitter_ms", self.py_copy_jitter_ms, 5.0)?;
        finite_non_negative("nerve_noise_v", self.nerve_noise_v, 10.0)?;
        finite_non_negative("intracellular_gain", self.intracellular_gain, 1000.0)?;
        for g in self.nerve_gain {
            finite_non_negative("nerve_gain", g, 1.0)?;
        }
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
    burst_onset: Option<u64>,
    last_spike: u64,
}

impl SpikeDetector {
    fn new(v: f64) -> Self {
        Self {
            previous_mv: v,
            rising: false,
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
}

impl VirtualPreparation {
    pub fn new(params: PreparationParams) -> Result<Self, AlgoError> {
        params.validate()?;
        let sample_period_ms = 1000.0 / params.sample_rate_hz;
        let substeps = (sample_period_ms / params.max_dt_ms).ceil().max(1.0) as usize;
        let dt = sample_period_ms / substeps as f64;
        let network = Network::new(&params.circuit, dt)?;
        let rng = SmallRng::seed_from_u64(params.seed);
        let mut signal_rng = SmallRng::seed_from_u64(params.seed ^ 0x5349_474e_414c_5321);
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
        let mut prep = Self {
            network,
            substeps,
            sample: 0,
            rng,
            spare_gauss: None,
            signal_rng,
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

    /// One sample period of the model; returns for each neuron whether it peaked.
    fn advance(&mut self, injected_na: f64) -> [bool; NEURONS] {
        let mut current_ua = [0.0; NEURONS];
        for (n, c) in current_ua.iter_mut().enumerate() {
            let g = self.gauss();
            *c = self.noise[n].step(g) * 1e-3;
        }
        current_ua[self.target] += injected_na * 1e-3;
        let mut peaked = [false; NEURONS];
        for _ in 0..self.substeps {
            self.network.step(&current_ua);
            for (n, d) in self.detectors.iter_mut().enumerate() {
                peaked[n] |= d.step(self.network.v_mv(n));
            }
        }
        peaked
    }

    /// Produces the next sample given the current (nA) the card injects: `out[0]` the
    /// nerve (V), `out[1]` the PD intracellular (V). Calls `truth` for each spike at its
    /// sample, and for each burst once it has ended (150 ms after its last spike).
    /// A non-finite current counts as 0.
    pub fn next_sample(
        &mut self,
        injected_na: f32,
        out: &mut [f32; 2],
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
        let [lp_gain, py_gain, pd_gain] = self.p.nerve_gain;
        let mut nerve = lp_gain * rate[LP] + pd_gain * rate[AB_PD] + py_gain * rate[PY];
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
        nerve += self.p.nerve_noise_v * self.signal_gauss();
        out[0] = nerve as f32;
        out[1] = (self.network.v_mv(AB_PD) * 1e-3 * self.p.intracellular_gain) as f32;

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
            if peaked[n] {
                truth(TruthRecord::Spike {
                    neuron: LABELS[n],
                    sample: i,
                });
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
