//! The Prinz (2003) membrane currents: steady states and time constants of every
//! gate, as `mackelab/pyloric`'s `simulator.pyx` writes them (its `*data` tables,
//! `getINatauh`, `getIHtaum`), and a lookup table of them over the membrane
//! potential.
//!
//! Every gate is integrated with the exponential Euler rule
//! `x ← x∞(V) + (x − x∞(V))·exp(−dt/τ(V))`, so for a fixed `dt` a gate's update
//! depends on V alone: the table holds `x∞(V)` and `exp(−dt/τ(V))` for each gate on a
//! fine grid and interpolates linearly. That replaces about 25 `exp` calls per neuron
//! and step with one row lookup; [`GateTable`]'s tests bound the difference from the
//! exact functions.

/// Gates in table order: seven activations, then four inactivations.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Gate {
    MNa,
    MCaT,
    MCaS,
    MA,
    /// Voltage part only; the calcium factor `Ca/(Ca+3)` is applied by the caller.
    MKCa,
    MKd,
    MH,
    HNa,
    HCaT,
    HCaS,
    HA,
}

pub(crate) const GATES: usize = 11;

impl Gate {
    pub const ALL: [Gate; GATES] = [
        Gate::MNa,
        Gate::MCaT,
        Gate::MCaS,
        Gate::MA,
        Gate::MKCa,
        Gate::MKd,
        Gate::MH,
        Gate::HNa,
        Gate::HCaT,
        Gate::HCaS,
        Gate::HA,
    ];
}

/// `1 / (1 + exp((V + num) / den))`, pyloric's `mhtt`.
fn sigmoid(v: f64, num: f64, den: f64) -> f64 {
    1.0 / (1.0 + ((v + num) / den).exp())
}

/// `1 / (exp((V + num1) / den1) + exp((V + num2) / den2))`, pyloric's `mhtt2`.
fn sigmoid2(v: f64, num1: f64, den1: f64, num2: f64, den2: f64) -> f64 {
    1.0 / (((v + num1) / den1).exp() + ((v + num2) / den2).exp())
}

/// Steady state of `gate` at `v` (mV).
pub fn steady_state(gate: Gate, v: f64) -> f64 {
    match gate {
        Gate::MNa => sigmoid(v, 25.5, -5.29),
        Gate::MCaT => sigmoid(v, 27.1, -7.2),
        Gate::MCaS => sigmoid(v, 33.0, -8.1),
        Gate::MA => sigmoid(v, 27.2, -8.7),
        Gate::MKCa => sigmoid(v, 28.3, -12.6),
        Gate::MKd => sigmoid(v, 12.3, -11.8),
        Gate::MH => sigmoid(v, 75.0, 5.5),
        Gate::HNa => sigmoid(v, 48.9, 5.18),
        Gate::HCaT => sigmoid(v, 32.1, 5.5),
        Gate::HCaS => sigmoid(v, 60.0, 6.2),
        Gate::HA => sigmoid(v, 56.9, 4.9),
    }
}

/// Time constant of `gate` at `v` (ms), at the reference temperature (283 K).
pub fn time_constant_ms(gate: Gate, v: f64) -> f64 {
    match gate {
        Gate::MNa => 2.64 - 2.52 * sigmoid(v, 120.0, -25.0),
        Gate::MCaT => 43.4 - 42.6 * sigmoid(v, 68.1, -20.5),
        Gate::MCaS => 2.8 + 14.0 * sigmoid2(v, 27.0, 10.0, 70.0, -13.0),
        Gate::MA => 23.2 - 20.8 * sigmoid(v, 32.9, -15.2),
        Gate::MKCa => 180.6 - 150.2 * sigmoid(v, 46.0, -22.7),
        Gate::MKd => 14.4 - 12.8 * sigmoid(v, 28.3, -19.2),
        Gate::MH => 2.0 / ((-14.59 - 0.086 * v).exp() + (-1.87 + 0.0701 * v).exp()),
        Gate::HNa => (1.34 / (1.0 + ((v + 62.9) / -10.0).exp())) * (1.5 + sigmoid(v, 34.9, 3.6)),
        Gate::HCaT => 210.0 - 179.6 * sigmoid(v, 55.0, -16.9),
        Gate::HCaS => 120.0 + 300.0 * sigmoid2(v, 55.0, 9.0, 65.0, -16.0),
        Gate::HA => 77.2 - 58.4 * sigmoid(v, 38.9, -26.5),
    }
}

/// Steady state of a graded synapse driven by the presynaptic potential `v`
/// (threshold −35 mV, slope 5 mV; Prinz et al. 2004).
pub fn synapse_steady_state(v: f64) -> f64 {
    1.0 / (1.0 + ((-35.0 - v) / 5.0).exp())
}

/// Lowest potential the table covers (mV); a potential below is read at this edge.
pub const TABLE_MIN_MV: f64 = -150.0;
/// Highest potential the table covers (mV).
pub const TABLE_MAX_MV: f64 = 100.0;
/// Grid spacing (mV). The tests bound the interpolation error at this spacing.
pub const TABLE_STEP_MV: f64 = 0.02;

/// Columns of a table row: per gate its steady state and decay factor, then the
/// synapse steady state.
const COLUMNS: usize = 2 * GATES + 1;

/// One row of the table, interpolated at a potential.
#[derive(Debug, Clone, Copy, Default)]
pub struct GateRates {
    /// Steady state of each gate ([`Gate::ALL`] order).
    pub steady: [f64; GATES],
    /// `exp(−dt/τ)` of each gate for the table's `dt`.
    pub decay: [f64; GATES],
    /// Steady state of a synapse this neuron drives.
    pub synapse: f64,
}

/// `x∞(V)`, `exp(−dt/τ(V))` of every gate and the synapse's `s∞(V)`, tabulated
/// for one step `dt`. Built once (it allocates); lookups do not allocate.
#[derive(Debug, Clone)]
pub struct GateTable {
    dt_ms: f64,
    rows: Vec<[f64; COLUMNS]>,
}

impl GateTable {
    /// The table for steps of `dt_ms` (ms), at the reference temperature (283 K,
    /// where every Q10 factor of the reference is 1).
    pub fn new(dt_ms: f64) -> Self {
        let n = ((TABLE_MAX_MV - TABLE_MIN_MV) / TABLE_STEP_MV).round() as usize + 1;
        let rows = (0..n)
            .map(|i| {
                let v = TABLE_MIN_MV + i as f64 * TABLE_STEP_MV;
                let mut row = [0.0; COLUMNS];
                for (k, gate) in Gate::ALL.into_iter().enumerate() {
                    row[k] = steady_state(gate, v);
                    row[GATES + k] = (-dt_ms / time_constant_ms(gate, v)).exp();
                }
                row[2 * GATES] = synapse_steady_state(v);
                row
            })
            .collect();
        Self { dt_ms, rows }
    }

    pub fn dt_ms(&self) -> f64 {
        self.dt_ms
    }

    /// The rates at `v` (mV), linearly interpolated; clamped to the table's range
    /// (a non-finite potential reads the lower edge).
    pub fn at(&self, v: f64) -> GateRates {
        let x = ((v - TABLE_MIN_MV) / TABLE_STEP_MV).clamp(0.0, (self.rows.len() - 2) as f64);
        // NaN clamps to NaN; `as usize` turns it into 0, the lower edge.
        let i = x as usize;
        let frac = if x.is_finite() { x - i as f64 } else { 0.0 };
        let (lo, hi) = (&self.rows[i], &self.rows[i + 1]);
        let mut r = GateRates::default();
        for k in 0..GATES {
            r.steady[k] = lo[k] + (hi[k] - lo[k]) * frac;
            r.decay[k] = lo[GATES + k] + (hi[GATES + k] - lo[GATES + k]) * frac;
        }
        r.synapse = lo[2 * GATES] + (hi[2 * GATES] - lo[2 * GATES]) * frac;
        r
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    fn the_table_matches_the_exact_functions_between_its_grid_points() {
        let dt = 0.025;
        let table = GateTable::new(dt);
        let mut worst_steady: f64 = 0.0;
        let mut worst_decay: f64 = 0.0;
        // Off-grid points across the physiological range.
        let mut v = -99.993;
        while v < 59.0 {
            let r = table.at(v);
            for (k, gate) in Gate::ALL.into_iter().enumerate() {
                worst_steady = worst_steady.max((r.steady[k] - steady_state(gate, v)).abs());
                let exact = (-dt / time_constant_ms(gate, v)).exp();
                worst_decay = worst_decay.max((r.decay[k] - exact).abs());
            }
            assert!((r.synapse - synapse_steady_state(v)).abs() < 1e-6);
            v += 0.0137;
        }
        assert!(worst_steady < 2e-6, "steady state error {worst_steady}");
        assert!(worst_decay < 1e-7, "decay error {worst_decay}");
    }

    #[test]
    fn reference_values_of_the_gating_functions() {
        // Hand-evaluated from simulator.pyx's formulas at V = -50 mV.
        let v = -50.0;
        let m_na = 1.0 / (1.0 + ((-50.0f64 + 25.5) / -5.29).exp());
        assert!((steady_state(Gate::MNa, v) - m_na).abs() < 1e-15);
        assert!((steady_state(Gate::MNa, v) - 0.00960).abs() < 1e-4);
        // τ_h(Na) at -50 mV: 1.34 / (1 + e^-1.29) * (1.5 + 1 / (1 + e^(-15.1/3.6))).
        let tau_h = 1.34 / (1.0 + (-1.29f64).exp()) * (1.5 + 1.0 / (1.0 + (-15.1f64 / 3.6).exp()));
        assert!((time_constant_ms(Gate::HNa, v) - tau_h).abs() < 1e-12);
        // The H current's activation is slow at rest (429 ms at -50 mV) and half active
        // at -75 mV.
        assert!((time_constant_ms(Gate::MH, v) - 428.7347).abs() < 1e-3);
        assert!((steady_state(Gate::MH, -75.0) - 0.5).abs() < 1e-12);
        assert!((synapse_steady_state(-35.0) - 0.5).abs() < 1e-12);
        // Every time constant is positive and finite over the table's range.
        let mut v = TABLE_MIN_MV;
        while v <= TABLE_MAX_MV {
            for gate in Gate::ALL {
                let tau = time_constant_ms(gate, v);
                assert!(tau.is_finite() && tau > 0.0, "{gate:?} at {v}: {tau}");
            }
            v += 0.5;
        }
    }

    #[test]
    fn potentials_outside_the_table_read_its_edges() {
        let table = GateTable::new(0.025);
        let below = table.at(-1e6);
        let edge = table.at(TABLE_MIN_MV);
        assert_eq!(below.steady, edge.steady);
        let nan = table.at(f64::NAN);
        assert!(nan.steady.iter().all(|x| x.is_finite()));
        let above = table.at(1e6);
        assert!(above.steady.iter().all(|x| x.is_finite()));
    }
}
