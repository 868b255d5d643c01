//! The lab's two-electrode threshold classifier, used as the "ground truth" labeller.
//! It runs one z-scored sample at a time over the states LP → PY → PD → LP.

use crate::{AlgoError, Label};

/// Parameters of [`ThresholdClassifier`] (z units and samples).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThresholdParams {
    /// Extracellular level that marks an LP spike.
    pub threshold_lp: f32,
    /// Samples the extracellular signal must stay below `threshold_lp` to end LP.
    pub lp_resistance: u32,
    /// Intracellular PD level that marks the PD burst.
    pub threshold_pd: f32,
}

impl Default for ThresholdParams {
    /// The thesis experiments: 5 z, 400 samples (40 ms at 10 kHz), 2 z.
    fn default() -> Self {
        Self {
            threshold_lp: 5.0,
            lp_resistance: 400,
            threshold_pd: 2.0,
        }
    }
}

impl ThresholdParams {
    pub fn validate(&self) -> Result<(), AlgoError> {
        if !self.threshold_lp.is_finite() {
            return Err(AlgoError::invalid("threshold_lp", "must be finite"));
        }
        if !self.threshold_pd.is_finite() {
            return Err(AlgoError::invalid("threshold_pd", "must be finite"));
        }
        if self.lp_resistance == 0 {
            return Err(AlgoError::invalid("lp_resistance", "must be at least 1"));
        }
        Ok(())
    }
}

#[derive(Debug, Clone)]
pub struct ThresholdClassifier {
    params: ThresholdParams,
    state: Label,
    below: u32,
    /// Consecutive samples with the intracellular at or below `threshold_pd`.
    pd_quiet: u32,
}

impl ThresholdClassifier {
    /// Starts in the unknown state ([`Label::Noise`]): the first LP spike or PD
    /// burst decides where in the cycle the recording is. (Starting in PD, as the
    /// classifier once did, swallowed a PD burst at the start: the real recording's
    /// first burst, `real_data_tests.rs`.)
    pub fn new(params: ThresholdParams) -> Result<Self, AlgoError> {
        params.validate()?;
        Ok(Self {
            params,
            state: Label::Noise,
            below: 0,
            pd_quiet: params.lp_resistance,
        })
    }

    /// One z-scored sample of each electrode; returns the state after this sample.
    /// LP → PY once extracellular has stayed below `threshold_lp` for `lp_resistance`
    /// consecutive samples; PY → PD when intracellular > `threshold_pd`; PD → LP when
    /// extracellular > `threshold_lp` once the PD burst is over, i.e. the
    /// intracellular has stayed at or below `threshold_pd` for `lp_resistance`
    /// samples (the LP rule's burst gap applied to PD: PD's own units on the nerve
    /// can pass `threshold_lp` inside its burst, and LP, inhibited by PD, does not
    /// fire then). From the unknown start: PD when intracellular >
    /// `threshold_pd`, else LP as from PD. NaN inputs never cross a threshold but do
    /// break a run of below-threshold samples.
    pub fn classify(&mut self, extracellular: f32, intracellular: f32) -> Label {
        let p = &self.params;
        if intracellular <= p.threshold_pd {
            self.pd_quiet = self.pd_quiet.saturating_add(1);
        } else {
            self.pd_quiet = 0;
        }
        let pd_over = self.pd_quiet >= p.lp_resistance;
        match self.state {
            Label::Lp => {
                if extracellular < p.threshold_lp {
                    self.below += 1;
                    if self.below >= p.lp_resistance {
                        self.state = Label::Py;
                    }
                } else {
                    self.below = 0;
                }
            }
            Label::Py => {
                if intracellular > p.threshold_pd {
                    self.state = Label::Pd;
                }
            }
            Label::Noise if intracellular > p.threshold_pd => self.state = Label::Pd,
            Label::Pd | Label::Noise => {
                if extracellular > p.threshold_lp && pd_over {
                    self.state = Label::Lp;
                    self.below = 0;
                }
            }
        }
        self.state
    }

    pub fn state(&self) -> Label {
        self.state
    }

    pub fn params(&self) -> ThresholdParams {
        self.params
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    fn small() -> ThresholdClassifier {
        ThresholdClassifier::new(ThresholdParams {
            threshold_lp: 5.0,
            lp_resistance: 3,
            threshold_pd: 2.0,
        })
        .unwrap()
    }

    #[test]
    fn defaults_are_the_thesis_values() {
        let p = ThresholdParams::default();
        assert_eq!(
            (p.threshold_lp, p.lp_resistance, p.threshold_pd),
            (5.0, 400, 2.0)
        );
    }

    #[test]
    fn rejects_invalid_params() {
        let d = ThresholdParams::default();
        for bad in [
            ThresholdParams {
                lp_resistance: 0,
                ..d
            },
            ThresholdParams {
                threshold_pd: f32::NAN,
                ..d
            },
            ThresholdParams {
                threshold_lp: f32::INFINITY,
                ..d
            },
        ] {
            assert!(ThresholdClassifier::new(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn runs_the_cycle() {
        let mut c = small();
        assert_eq!(c.state(), Label::Noise);
        // From the unknown start an LP spike enters LP.
        assert_eq!(c.classify(6.0, 0.0), Label::Lp);
        assert_eq!(c.classify(1.0, 0.0), Label::Lp);
        assert_eq!(c.classify(1.0, 0.0), Label::Lp);
        // A second spike restarts the resistance count.
        assert_eq!(c.classify(7.0, 0.0), Label::Lp);
        assert_eq!(c.classify(1.0, 0.0), Label::Lp);
        assert_eq!(c.classify(1.0, 0.0), Label::Lp);
        assert_eq!(c.classify(1.0, 9.0), Label::Py);
        // PY ignores LP-sized spikes; waits for the PD electrode.
        assert_eq!(c.classify(9.0, 1.0), Label::Py);
        assert_eq!(c.classify(0.0, 2.0), Label::Py);
        assert_eq!(c.classify(0.0, 2.5), Label::Pd);
        // The PD burst is over after 3 quiet intracellular samples.
        assert_eq!(c.classify(5.0, 0.0), Label::Pd);
        assert_eq!(c.classify(0.0, 0.0), Label::Pd);
        assert_eq!(c.classify(5.1, 0.0), Label::Lp);
    }

    #[test]
    fn a_pd_burst_at_the_start_is_pd() {
        let mut c = small();
        assert_eq!(c.classify(0.0, 1.0), Label::Noise);
        assert_eq!(c.classify(0.0, 9.0), Label::Pd);
        // An intracellular burst alone does not leave PD.
        assert_eq!(c.classify(0.0, 9.0), Label::Pd);
    }

    #[test]
    fn extracellular_spikes_inside_the_pd_burst_are_not_lp() {
        let mut c = small();
        assert_eq!(c.classify(0.0, 9.0), Label::Pd);
        // PD's own unit on the nerve, between its intracellular spikes.
        assert_eq!(c.classify(9.0, 0.0), Label::Pd);
        assert_eq!(c.classify(9.0, 0.0), Label::Pd);
        assert_eq!(c.classify(0.0, 9.0), Label::Pd);
        assert_eq!(c.classify(9.0, 0.0), Label::Pd);
        assert_eq!(c.classify(0.0, 0.0), Label::Pd);
        // Three quiet intracellular samples: the burst is over, LP may start.
        assert_eq!(c.classify(0.0, 0.0), Label::Pd);
        assert_eq!(c.classify(9.0, 0.0), Label::Lp);
        // NaN breaks the quiet run.
        let mut c = small();
        assert_eq!(c.classify(0.0, 9.0), Label::Pd);
        for _ in 0..3 {
            c.classify(0.0, f32::NAN);
        }
        assert_eq!(c.classify(9.0, 0.0), Label::Pd);
    }
}
