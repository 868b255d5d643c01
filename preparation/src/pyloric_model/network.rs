//! The three-neuron network and one exponential-Euler step of it, in the order and
//! units of `mackelab/pyloric`'s `simulator.pyx` (mV, ms, mS, µF, µA, µM), so a
//! trace of ours can be compared with one of the reference, step for step.

use super::channels::{Gate, GateTable, GATES};
use super::parameters::{CircuitParameters, MEMBRANE_AREA_CM2, NEURONS, PY, WIRING};
use hybrot_algo::AlgoError;

/// Membrane capacitance of each neuron (µF): 1 µF/cm² over the reference's area.
pub const CAPACITANCE_UF: f64 = 0.6283e-3;
const E_NA: f64 = 50.0;
const E_K: f64 = -80.0;
const E_H: f64 = -20.0;
const E_LEAK: f64 = -50.0;
/// Calcium buffer: time constant (ms), current-to-concentration factor (µM/µA),
/// resting and external concentration (µM).
const CA_TAU_MS: f64 = 200.0;
const CA_F: f64 = 14961.0;
const CA_REST: f64 = 0.05;
const CA_OUT: f64 = 3000.0;
/// Exponents of the activation gates (Na, CaT, CaS, A: m³; KCa, Kd: m⁴; H: m).
const M_POWER: [i32; 7] = [3, 3, 3, 3, 4, 4, 1];
/// Reference temperature (K): the published sets were fitted at 10 °C.
pub const TEMPERATURE_K: f64 = 283.0;
/// RT/zF for calcium at [`TEMPERATURE_K`] (mV).
fn rt_over_zf() -> f64 {
    8.31451e3 * TEMPERATURE_K / (2.0 * 96485.3415)
}

/// Largest step the model accepts (ms): the Na activation's fastest time constant is
/// 0.12 ms, and Prinz et al. integrate at 0.025 ms.
pub const MAX_DT_MS: f64 = 0.025;

/// State of one neuron.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NeuronState {
    /// Membrane potential (mV).
    pub v_mv: f64,
    /// Intracellular calcium (µM).
    pub ca_um: f64,
    /// Gates in [`Gate::ALL`] order.
    pub gates: [f64; GATES],
}

impl NeuronState {
    /// The reference's initial state (`init=None`): V = E_leak, resting calcium, every
    /// gate at 0 (its `start_val` overwrites the inactivations it first sets to 1).
    pub const REFERENCE_START: NeuronState = NeuronState {
        v_mv: E_LEAK,
        ca_um: CA_REST,
        gates: [0.0; GATES],
    };
}

/// A further PY cell beside the model's PY: its own membrane and maximal
/// conductances, the same synapses onto it as onto PY (AB→PY, PD→PY, LP→PY: their
/// activations depend on the presynaptic cell only, so every PY cell shares them) and
/// its own PY→LP activation (driven by its own potential).
#[derive(Debug, Clone)]
struct ExtraPyCell {
    g_ms: [f64; 8],
    state: NeuronState,
    py_lp_activation: f64,
}

/// The pyloric network: AB/PD, LP and PY with their synapses, and optionally further
/// independent PY cells (the crab has several PY neurons; the published model lumps
/// them into one).
#[derive(Debug, Clone)]
pub struct Network {
    table: GateTable,
    /// Maximal conductances (mS), per neuron and current.
    g_ms: [[f64; 8]; NEURONS],
    /// Synaptic maximal conductances (mS).
    g_syn_ms: [f64; 7],
    neurons: [NeuronState; NEURONS],
    synapses: [f64; 7],
    rt_over_zf: f64,
    ca_decay: f64,
    /// Further PY cells; empty for the published three-cell network.
    extra_py: Vec<ExtraPyCell>,
    /// 1 / (number of PY cells): the PY→LP synapse is the mean of the PY cells'
    /// activations, so that all of them together drive LP as the one PY did.
    py_lp_share: f64,
}

/// Index of the PY→LP synapse in [`super::parameters::SYNAPSES`].
const PY_LP_SYNAPSE: usize = 6;

/// The membrane currents of one cell and its conductance-weighted drive, from its
/// maximal conductances and gates.
#[inline(always)]
fn membrane_step(
    g: &[f64; 8],
    old: &NeuronState,
    rates: &super::channels::GateRates,
    syn_g: f64,
    syn_i: f64,
    external_ua: f64,
    constants: (f64, f64, f64),
) -> NeuronState {
    let (dt, rt_over_zf, ca_decay) = constants;
    let m = &old.gates;
    let c_na = g[0] * m[0].powi(M_POWER[0]) * m[7];
    let c_cat = g[1] * m[1].powi(M_POWER[1]) * m[8];
    let c_cas = g[2] * m[2].powi(M_POWER[2]) * m[9];
    let c_a = g[3] * m[3].powi(M_POWER[3]) * m[10];
    let c_kca = g[4] * m[4].powi(M_POWER[4]);
    let c_kd = g[5] * m[5].powi(M_POWER[5]);
    let c_h = g[6] * m[6].powi(M_POWER[6]);
    let c_leak = g[7];

    let e_ca = rt_over_zf * (CA_OUT / old.ca_um).ln();
    let i_ca = (c_cat + c_cas) * (old.v_mv - e_ca);
    let ca_steady = CA_REST - CA_F * i_ca;
    let ca = ca_steady + (old.ca_um - ca_steady) * ca_decay;

    let v_coeff = syn_g + c_na + c_cat + c_cas + c_a + c_kca + c_kd + c_h + c_leak;
    let v_drive = syn_i
        + c_na * E_NA
        + (c_cat + c_cas) * e_ca
        + (c_a + c_kca + c_kd) * E_K
        + c_h * E_H
        + c_leak * E_LEAK
        + external_ua;
    let v = if v_coeff == 0.0 {
        old.v_mv + dt * v_drive / CAPACITANCE_UF
    } else {
        let v_inf = v_drive / v_coeff;
        v_inf + (old.v_mv - v_inf) * (-dt * v_coeff / CAPACITANCE_UF).exp()
    };

    let mut gates = [0.0; GATES];
    for k in 0..GATES {
        let mut steady = rates.steady[k];
        if Gate::ALL[k] == Gate::MKCa {
            steady *= old.ca_um / (old.ca_um + 3.0);
        }
        gates[k] = steady + (m[k] - steady) * rates.decay[k];
    }
    NeuronState {
        v_mv: v,
        ca_um: ca,
        gates,
    }
}

/// One synapse activation step towards `steady` (the reference's rule).
#[inline(always)]
fn synapse_step(activation: f64, steady: f64, k_minus_ms: f64, dt: f64) -> f64 {
    let tau = k_minus_ms * (1.0 - steady);
    if dt > tau {
        steady
    } else {
        activation + (steady - activation) * dt / tau
    }
}

impl Network {
    /// A network at the reference's initial state, stepped with `dt_ms`.
    pub fn new(params: &CircuitParameters, dt_ms: f64) -> Result<Self, AlgoError> {
        Self::with_py_cells(params, dt_ms, &[])
    }

    /// The network with further PY cells, one per entry of `extra_py_conductances`
    /// (mS/cm², [`super::parameters::CURRENTS`] order), each starting at the
    /// reference's initial state like the others.
    pub fn with_py_cells(
        params: &CircuitParameters,
        dt_ms: f64,
        extra_py_conductances: &[[f64; 8]],
    ) -> Result<Self, AlgoError> {
        params.validate()?;
        if !(dt_ms > 0.0 && dt_ms <= MAX_DT_MS) {
            return Err(AlgoError::invalid(
                "dt_ms",
                format!("{dt_ms} ms: expected (0, {MAX_DT_MS}] ms"),
            ));
        }
        let mut g_ms = [[0.0; 8]; NEURONS];
        for (n, row) in params.conductances.iter().enumerate() {
            for (c, g) in row.iter().enumerate() {
                g_ms[n][c] = g * MEMBRANE_AREA_CM2;
            }
        }
        let mut extra_py = Vec::with_capacity(extra_py_conductances.len());
        for row in extra_py_conductances {
            if let Some(bad) = row
                .iter()
                .find(|g| !(g.is_finite() && (0.0..=2000.0).contains(*g)))
            {
                return Err(AlgoError::invalid(
                    "PY cell conductances",
                    format!("{bad} mS/cm²: expected a number in [0, 2000]"),
                ));
            }
            let mut g = [0.0; 8];
            for (c, x) in row.iter().enumerate() {
                g[c] = x * MEMBRANE_AREA_CM2;
            }
            extra_py.push(ExtraPyCell {
                g_ms: g,
                state: NeuronState::REFERENCE_START,
                py_lp_activation: 0.0,
            });
        }
        let mut g_syn_ms = [0.0; 7];
        for (k, ln) in params.synapses_ln_ms.iter().enumerate() {
            g_syn_ms[k] = ln.exp();
        }
        Ok(Self {
            table: GateTable::new(dt_ms),
            g_ms,
            g_syn_ms,
            neurons: [NeuronState::REFERENCE_START; NEURONS],
            synapses: [0.0; 7],
            rt_over_zf: rt_over_zf(),
            ca_decay: (-dt_ms / CA_TAU_MS).exp(),
            py_lp_share: 1.0 / (1 + extra_py.len()) as f64,
            extra_py,
        })
    }

    pub fn dt_ms(&self) -> f64 {
        self.table.dt_ms()
    }

    pub fn neurons(&self) -> &[NeuronState; NEURONS] {
        &self.neurons
    }

    /// Membrane potential of neuron `n` (mV).
    pub fn v_mv(&self, n: usize) -> f64 {
        self.neurons[n].v_mv
    }

    /// Further PY cells (beside the model's PY).
    pub fn extra_py_cells(&self) -> usize {
        self.extra_py.len()
    }

    /// Membrane potential of further PY cell `k` (mV); `None` past the last.
    pub fn extra_py_v_mv(&self, k: usize) -> Option<f64> {
        self.extra_py.get(k).map(|c| c.state.v_mv)
    }

    /// Synaptic activations ([`super::parameters::SYNAPSES`] order; PY→LP is the
    /// model PY's own).
    pub fn synapses(&self) -> &[f64; 7] {
        &self.synapses
    }

    /// One step of `dt`, with `external_ua[n]` injected into neuron `n` (µA, positive
    /// depolarises: the reference's `Ix`). Order and rules as the reference: synaptic
    /// drive from the previous activations; calcium, then V (exponential Euler); the
    /// gates and synapses from the previous V and calcium.
    pub fn step(&mut self, external_ua: &[f64; NEURONS]) {
        self.step_with_py_cells(external_ua, &[]);
    }

    /// [`Network::step`] with `extra_py_ua[k]` injected into further PY cell `k`
    /// (missing entries: none). With no further cells this is the reference's step,
    /// operation for operation.
    pub fn step_with_py_cells(&mut self, external_ua: &[f64; NEURONS], extra_py_ua: &[f64]) {
        let dt = self.table.dt_ms();
        let mut syn_g = [0.0; NEURONS];
        let mut syn_i = [0.0; NEURONS];
        let mut extra_activation = 0.0;
        for cell in &self.extra_py {
            extra_activation += cell.py_lp_activation;
        }
        for (k, w) in WIRING.iter().enumerate() {
            let g = if k == PY_LP_SYNAPSE && !self.extra_py.is_empty() {
                self.g_syn_ms[k] * (self.synapses[k] + extra_activation) * self.py_lp_share
            } else {
                self.g_syn_ms[k] * self.synapses[k]
            };
            syn_g[w.post] += g;
            syn_i[w.post] += g * w.transmitter.reversal_mv;
        }
        let constants = (dt, self.rt_over_zf, self.ca_decay);
        let mut synapse_steady = [0.0; NEURONS];
        for n in 0..NEURONS {
            let old = self.neurons[n];
            let rates = self.table.at(old.v_mv);
            synapse_steady[n] = rates.synapse;
            self.neurons[n] = membrane_step(
                &self.g_ms[n],
                &old,
                &rates,
                syn_g[n],
                syn_i[n],
                external_ua[n],
                constants,
            );
        }
        // Every PY cell gets the synaptic drive onto PY; the conductance onto PY
        // does not depend on the postsynaptic cell, the current does (through its V).
        let py_lp_k_minus = WIRING[PY_LP_SYNAPSE].transmitter.k_minus_ms;
        for (k, cell) in self.extra_py.iter_mut().enumerate() {
            let old = cell.state;
            let rates = self.table.at(old.v_mv);
            let external = extra_py_ua.get(k).copied().unwrap_or(0.0);
            cell.state = membrane_step(
                &cell.g_ms, &old, &rates, syn_g[PY], syn_i[PY], external, constants,
            );
            cell.py_lp_activation =
                synapse_step(cell.py_lp_activation, rates.synapse, py_lp_k_minus, dt);
        }
        for (k, w) in WIRING.iter().enumerate() {
            self.synapses[k] = synapse_step(
                self.synapses[k],
                synapse_steady[w.pre],
                w.transmitter.k_minus_ms,
                dt,
            );
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    fn steps_outside_the_stable_range_are_refused() {
        let p = CircuitParameters::default();
        assert!(Network::new(&p, 0.05).is_err());
        assert!(Network::new(&p, 0.0).is_err());
        assert!(Network::new(&p, f64::NAN).is_err());
        assert!(Network::new(&p, 0.025).is_ok());
    }

    #[test]
    fn calcium_reversal_at_rest_is_the_nernst_potential() {
        // RT/zF · ln(3000 / 0.05) at 283 K ≈ 134 mV.
        let e = rt_over_zf() * (CA_OUT / CA_REST).ln();
        assert!((e - 134.2).abs() < 0.2, "{e}");
    }
}

/// Our network against the reference implementation: `mackelab/pyloric`'s
/// `simulator.pyx`, compiled unmodified, row 0, no noise, dt 0.025 ms, sampled every
/// 1 ms (`scripts/pyloric_reference.py`; the file is committed).
#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod reference_tests {
    use super::*;

    fn reference() -> Vec<[f64; 7]> {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/data/pyloric_reference_row0.csv"
        );
        let text = std::fs::read_to_string(path).expect("the committed reference trace");
        text.lines()
            .skip(1)
            .map(|l| {
                let v: Vec<f64> = l.split(',').map(|x| x.parse().unwrap()).collect();
                [v[0], v[1], v[2], v[3], v[4], v[5], v[6]]
            })
            .collect()
    }

    /// Largest |ΔV| (mV) and relative ΔCa in each 500 ms of the 3 s trace.
    fn deviations() -> Vec<(f64, f64)> {
        let rows = reference();
        let mut net = Network::new(&CircuitParameters::default(), 0.025).unwrap();
        let mut out = vec![(0.0f64, 0.0f64); 6];
        for (i, row) in rows.iter().enumerate() {
            if i > 0 {
                for _ in 0..40 {
                    net.step(&[0.0; NEURONS]);
                }
            }
            let bin = ((row[0] / 500.0) as usize).min(5);
            for n in 0..NEURONS {
                let s = net.neurons()[n];
                out[bin].0 = out[bin].0.max((s.v_mv - row[1 + n]).abs());
                out[bin].1 = out[bin].1.max(((s.ca_um - row[4 + n]) / row[4 + n]).abs());
            }
        }
        out
    }

    #[test]
    fn the_trace_matches_the_reference_implementation() {
        let d = deviations();
        eprintln!("max |dV| mV, rel dCa per 500 ms: {d:?}");
        // Measured: 1.8e-5 mV in the first 500 ms (slow dynamics: only the table's
        // interpolation differs), at most 0.18 mV over the 3 s with six bursts of
        // spikes (a spike shifted by well under a step); calcium within 0.11 %.
        assert!(d[0].0 < 1e-3, "first 500 ms: {} mV", d[0].0);
        for (k, (dv, dca)) in d.iter().enumerate() {
            assert!(*dv < 1.0, "{}..{} ms: |dV| {dv} mV", k * 500, k * 500 + 500);
            assert!(
                *dca < 5e-3,
                "{}..{} ms: relative dCa {dca}",
                k * 500,
                k * 500 + 500
            );
        }
    }
}
