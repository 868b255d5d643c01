//! The three-neuron network and one exponential-Euler step of it, in the order and
//! units of `mackelab/pyloric`'s `simulator.pyx` (mV, ms, mS, µF, µA, µM), so a
//! trace of ours can be compared with one of the reference, step for step.

use super::channels::{Gate, GateTable, GATES};
use super::parameters::{CircuitParameters, MEMBRANE_AREA_CM2, NEURONS, WIRING};
use crate::AlgoError;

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

/// The pyloric network: AB/PD, LP and PY with their synapses.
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
}

impl Network {
    /// A network at the reference's initial state, stepped with `dt_ms`.
    pub fn new(params: &CircuitParameters, dt_ms: f64) -> Result<Self, AlgoError> {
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

    /// Synaptic activations ([`super::parameters::SYNAPSES`] order).
    pub fn synapses(&self) -> &[f64; 7] {
        &self.synapses
    }

    /// One step of `dt`, with `external_ua[n]` injected into neuron `n` (µA, positive
    /// depolarises: the reference's `Ix`). Order and rules as the reference: synaptic
    /// drive from the previous activations; calcium, then V (exponential Euler); the
    /// gates and synapses from the previous V and calcium.
    pub fn step(&mut self, external_ua: &[f64; NEURONS]) {
        let dt = self.table.dt_ms();
        let mut syn_g = [0.0; NEURONS];
        let mut syn_i = [0.0; NEURONS];
        for (k, w) in WIRING.iter().enumerate() {
            let g = self.g_syn_ms[k] * self.synapses[k];
            syn_g[w.post] += g;
            syn_i[w.post] += g * w.transmitter.reversal_mv;
        }
        let mut synapse_steady = [0.0; NEURONS];
        for n in 0..NEURONS {
            let old = self.neurons[n];
            let rates = self.table.at(old.v_mv);
            synapse_steady[n] = rates.synapse;
            let g = &self.g_ms[n];
            let m = &old.gates;
            let c_na = g[0] * m[0].powi(M_POWER[0]) * m[7];
            let c_cat = g[1] * m[1].powi(M_POWER[1]) * m[8];
            let c_cas = g[2] * m[2].powi(M_POWER[2]) * m[9];
            let c_a = g[3] * m[3].powi(M_POWER[3]) * m[10];
            let c_kca = g[4] * m[4].powi(M_POWER[4]);
            let c_kd = g[5] * m[5].powi(M_POWER[5]);
            let c_h = g[6] * m[6].powi(M_POWER[6]);
            let c_leak = g[7];

            let e_ca = self.rt_over_zf * (CA_OUT / old.ca_um).ln();
            let i_ca = (c_cat + c_cas) * (old.v_mv - e_ca);
            let ca_steady = CA_REST - CA_F * i_ca;
            let ca = ca_steady + (old.ca_um - ca_steady) * self.ca_decay;

            let v_coeff = syn_g[n] + c_na + c_cat + c_cas + c_a + c_kca + c_kd + c_h + c_leak;
            let v_drive = syn_i[n]
                + c_na * E_NA
                + (c_cat + c_cas) * e_ca
                + (c_a + c_kca + c_kd) * E_K
                + c_h * E_H
                + c_leak * E_LEAK
                + external_ua[n];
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
            self.neurons[n] = NeuronState {
                v_mv: v,
                ca_um: ca,
                gates,
            };
        }
        for (k, w) in WIRING.iter().enumerate() {
            let steady = synapse_steady[w.pre];
            let tau = w.transmitter.k_minus_ms * (1.0 - steady);
            self.synapses[k] = if dt > tau {
                steady
            } else {
                self.synapses[k] + (steady - self.synapses[k]) * dt / tau
            };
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
