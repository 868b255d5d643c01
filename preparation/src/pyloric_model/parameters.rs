//! Circuit parameters of the pyloric network: eight maximal conductances per neuron
//! and seven synapses, in the units of the published sets (Prinz et al. 2004;
//! Deistler, Macke & Gonçalves 2022): mS/cm² for the membrane, natural logs of mS for
//! the synapses.

use hybrot_algo::AlgoError;

/// Neurons of the model, in the reference's order.
pub const NEURONS: usize = 3;
/// The AB/PD pacemaker kernel (one compartment for AB and the two PDs).
pub const AB_PD: usize = 0;
pub const LP: usize = 1;
pub const PY: usize = 2;

/// Membrane currents in column order: Na, CaT, CaS, A, KCa, Kd, H, leak.
pub const CURRENTS: [&str; 8] = ["Na", "CaT", "CaS", "A", "KCa", "Kd", "H", "Leak"];
/// Synapses in column order, named presynaptic-postsynaptic.
pub const SYNAPSES: [&str; 7] = [
    "AB-LP", "PD-LP", "AB-PY", "PD-PY", "LP-PD", "LP-PY", "PY-LP",
];

/// Neuron names in the order of [`CircuitParameters::conductances`].
pub const NEURON_NAMES: [&str; NEURONS] = ["AB/PD", "LP", "PY"];

/// Transmitter of a synapse: reversal potential and unbinding time constant
/// (Prinz et al. 2004, p. 1351).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transmitter {
    pub reversal_mv: f64,
    pub k_minus_ms: f64,
}

pub const GLUTAMATE: Transmitter = Transmitter {
    reversal_mv: -70.0,
    k_minus_ms: 40.0,
};
pub const ACETYLCHOLINE: Transmitter = Transmitter {
    reversal_mv: -80.0,
    k_minus_ms: 100.0,
};

/// One synapse: presynaptic and postsynaptic neuron and transmitter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SynapseWiring {
    pub pre: usize,
    pub post: usize,
    pub transmitter: Transmitter,
}

/// The wiring of [`SYNAPSES`]: AB is glutamatergic, PD cholinergic.
pub const WIRING: [SynapseWiring; 7] = [
    SynapseWiring {
        pre: AB_PD,
        post: LP,
        transmitter: GLUTAMATE,
    },
    SynapseWiring {
        pre: AB_PD,
        post: LP,
        transmitter: ACETYLCHOLINE,
    },
    SynapseWiring {
        pre: AB_PD,
        post: PY,
        transmitter: GLUTAMATE,
    },
    SynapseWiring {
        pre: AB_PD,
        post: PY,
        transmitter: ACETYLCHOLINE,
    },
    SynapseWiring {
        pre: LP,
        post: AB_PD,
        transmitter: GLUTAMATE,
    },
    SynapseWiring {
        pre: LP,
        post: PY,
        transmitter: GLUTAMATE,
    },
    SynapseWiring {
        pre: PY,
        post: LP,
        transmitter: GLUTAMATE,
    },
];

/// Membrane area of each model neuron (cm²): conductances in mS/cm² times this
/// are the model's mS, as in the reference (`0.628e-3`).
pub const MEMBRANE_AREA_CM2: f64 = 0.628e-3;

/// A pyloric circuit: the 31 numbers of one published parameter set.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CircuitParameters {
    /// Maximal conductances (mS/cm²) per neuron ([`NEURON_NAMES`] order), per current
    /// ([`CURRENTS`] order).
    pub conductances: [[f64; 8]; NEURONS],
    /// Synaptic conductances as natural logs of mS ([`SYNAPSES`] order).
    pub synapses_ln_ms: [f64; 7],
}

impl Default for CircuitParameters {
    /// Row 0 of `derived_close_to_xo_circuit_parameters_078.csv` (Deistler et al.
    /// 2022, CC BY 4.0 via GNB-UAM/Sanchez-Martin_Burst_Info_Reset), the set that
    /// repository simulates.
    fn default() -> Self {
        Self {
            conductances: [
                [
                    157.883, 4.27377, 4.65334, 13.287, 10.2561, 148.899, 0.01423, 0.00428885,
                ],
                [
                    115.587, 0.0759391, 7.03853, 57.8364, 9.17234, 82.3708, 0.0259682, 0.0254532,
                ],
                [
                    577.819, 7.72547, 3.16481, 46.7128, 2.25917, 135.926, 0.0509149, 0.0318333,
                ],
            ],
            synapses_ln_ms: [
                -7.71633, -18.0814, -7.97438, -8.82013, -8.30003, -13.7826, -12.1716,
            ],
        }
    }
}

impl CircuitParameters {
    /// The 31 columns of the published CSV in order (24 conductances, 7 synapses).
    pub fn from_columns(values: &[f64]) -> Result<Self, AlgoError> {
        if values.len() != 31 {
            return Err(AlgoError::invalid(
                "circuit parameters",
                format!(
                    "expected 31 values (24 conductances, 7 synapses), found {}",
                    values.len()
                ),
            ));
        }
        let mut p = Self {
            conductances: [[0.0; 8]; NEURONS],
            synapses_ln_ms: [0.0; 7],
        };
        for (n, row) in p.conductances.iter_mut().enumerate() {
            row.copy_from_slice(&values[n * 8..n * 8 + 8]);
        }
        p.synapses_ln_ms.copy_from_slice(&values[24..31]);
        p.validate()?;
        Ok(p)
    }

    /// Conductances finite and ≥ 0 (a ceiling keeps a typo from a numerically stiff
    /// model: the published prior stops at 600 mS/cm² for Na); synapse logs finite
    /// and at most ln(1 mS).
    pub fn validate(&self) -> Result<(), AlgoError> {
        for (n, row) in self.conductances.iter().enumerate() {
            for (c, &g) in row.iter().enumerate() {
                if !(g.is_finite() && (0.0..=2000.0).contains(&g)) {
                    return Err(AlgoError::invalid(
                        "conductances",
                        format!(
                            "{} {} = {g} mS/cm²: expected a number in [0, 2000]",
                            NEURON_NAMES[n], CURRENTS[c]
                        ),
                    ));
                }
            }
        }
        for (k, &s) in self.synapses_ln_ms.iter().enumerate() {
            if !(s.is_finite() && s <= 0.0) {
                return Err(AlgoError::invalid(
                    "synapses",
                    format!(
                        "{} = {s}: expected the natural log of a conductance in mS, at most 0",
                        SYNAPSES[k]
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Parses one data line of the published CSV (comma separated, 31 numbers).
    pub fn from_csv_line(line: &str) -> Result<Self, AlgoError> {
        let values = line
            .split(',')
            .map(|f| {
                f.trim().parse::<f64>().map_err(|_| {
                    AlgoError::invalid(
                        "circuit parameters",
                        format!("`{}` is not a number", f.trim()),
                    )
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        Self::from_columns(&values)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    #[ignore = "needs ../shared/data (beside the checkout): cargo test -- --include-ignored"]
    fn the_default_is_row_zero_of_the_published_file() {
        let path = crate::test_data::shared_data(
            "gnb-burst-reset/derived_close_to_xo_circuit_parameters_078.csv",
        );
        let text = std::fs::read_to_string(path).expect("read");
        let mut lines = text.lines();
        let header = lines.next().expect("header");
        assert!(header.starts_with("ABPD_Na,ABPD_CaT"), "{header}");
        let row0 = CircuitParameters::from_csv_line(lines.next().expect("row 0")).expect("parse");
        assert_eq!(row0, CircuitParameters::default());
        // Every published set parses and validates.
        let mut n = 1;
        for line in lines {
            CircuitParameters::from_csv_line(line).expect("a published set");
            n += 1;
        }
        assert_eq!(n, 6830);
    }

    #[test]
    fn malformed_rows_are_errors_that_say_what_is_wrong() {
        let e = CircuitParameters::from_csv_line("1,2,3")
            .unwrap_err()
            .to_string();
        assert!(e.contains("expected 31 values"), "{e}");
        let mut values = vec![1.0; 24];
        values.extend([-8.0; 7]);
        assert!(CircuitParameters::from_columns(&values).is_ok());
        values[3] = -1.0;
        let e = CircuitParameters::from_columns(&values)
            .unwrap_err()
            .to_string();
        assert!(e.contains("AB/PD A"), "{e}");
        values[3] = 1.0;
        values[30] = 2.0;
        let e = CircuitParameters::from_columns(&values)
            .unwrap_err()
            .to_string();
        assert!(e.contains("PY-LP"), "{e}");
        let e = CircuitParameters::from_csv_line(&"x,".repeat(30))
            .unwrap_err()
            .to_string();
        assert!(e.contains("not a number"), "{e}");
    }
}
