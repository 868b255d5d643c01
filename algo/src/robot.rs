//! The robot side of the loop as one pure object: accepted burst onsets → cycles
//! ([`CycleTracker`]) → the invariant controller's multiples ([`InvariantController`])
//! → the three coupled oscillators ([`CoupledOscillators`]) → four joint targets.
//!
//! A [`RobotDrive`] applies its own [`LabelRotation`] to every onset before tracking
//! cycles, so the thesis's "other intervals" robot is just a second drive with
//! another rotation fed the same onsets. Until calibration completes the oscillators
//! run at their base parameters (multiples 1). Onsets and steps are independent: the
//! caller steps at its control rate and feeds onsets as they arrive. Neither path
//! allocates.

use crate::intervals::{Cycle, CycleTracker};
use crate::invariants::{InvariantController, LabelRotation};
use crate::oscillators::{CoupledOscillators, Gait, Joints, OscillatorState};
use crate::{AlgoError, Label};

/// One invariant-driven robot: tracker, controller and oscillators.
#[derive(Debug, Clone)]
pub struct RobotDrive {
    rotation: LabelRotation,
    tracker: CycleTracker,
    controller: InvariantController,
    oscillators: CoupledOscillators,
    cycles: u64,
}

impl RobotDrive {
    /// `calibration_cycles` is 10 in the thesis; the gait must lie in the GA's gene space.
    pub fn new(
        gait: Gait,
        calibration_cycles: usize,
        rotation: LabelRotation,
        sample_rate_hz: f64,
    ) -> Result<Self, AlgoError> {
        Ok(Self {
            rotation,
            tracker: CycleTracker::new(sample_rate_hz)?,
            controller: InvariantController::new(calibration_cycles)?,
            oscillators: CoupledOscillators::new(gait)?,
            cycles: 0,
        })
    }

    /// Feeds one accepted onset, labelled as the sorter gave it (the drive rotates it).
    /// Returns the cycle the onset closed, if any; after calibration that cycle's
    /// multiples are already applied to the oscillators.
    pub fn push_onset(&mut self, label: Label, onset_sample: u64) -> Option<Cycle> {
        let cycle = self
            .tracker
            .push(self.rotation.apply(label), onset_sample)?;
        self.cycles += 1;
        if let Some(m) = self.controller.push(&cycle) {
            // Usable cycles only give finite, positive multiples, which set_multiples
            // accepts; should one not, the previous multiples stay, which is the safe
            // choice for a walking robot.
            let _ = self.oscillators.set_multiples(m.frequency, m.amplitude);
        }
        Some(cycle)
    }

    /// One Euler step of `dt_s` seconds (clamped to
    /// [`crate::oscillators::MAX_DT_S`]; a non-positive one is ignored).
    pub fn step(&mut self, dt_s: f64) -> Joints {
        self.oscillators.step(dt_s)
    }

    pub fn rotation(&self) -> LabelRotation {
        self.rotation
    }

    /// Complete cycles seen (usable or not).
    pub fn cycles(&self) -> u64 {
        self.cycles
    }

    pub fn is_calibrated(&self) -> bool {
        self.controller.is_calibrated()
    }

    /// (frequency multiple, [hip, knee1, knee2] amplitude multiples) in force.
    pub fn multiples(&self) -> (f64, [f64; 3]) {
        self.oscillators.multiples()
    }

    /// [hip, knee1, knee2] after the latest step.
    pub fn state(&self) -> [OscillatorState; 3] {
        self.oscillators.state()
    }

    pub fn joints(&self) -> Joints {
        self.oscillators.joints()
    }

    /// What a restarted controller takes over, as text: the invariant
    /// calibration, the cycle count and the multiples in force. The oscillators'
    /// phases are not kept: they restart from the gait's initial state.
    pub fn state_text(&self) -> String {
        let (f, a) = self.oscillators.multiples();
        format!(
            "{}\ncycles {}\nmultiples {} {} {} {}\n",
            self.controller.state_text(),
            self.cycles,
            f,
            a[0],
            a[1],
            a[2]
        )
    }

    /// Takes over [`RobotDrive::state_text`]; false (nothing changed) when it
    /// does not parse or does not fit this drive's calibration length.
    pub fn restore_state(&mut self, text: &str) -> bool {
        let mut lines = text.lines();
        let (Some(calibration), Some(cycles), Some(multiples)) =
            (lines.next(), lines.next(), lines.next())
        else {
            return false;
        };
        let cycles = match cycles.split_whitespace().collect::<Vec<_>>().as_slice() {
            ["cycles", n] => n.parse::<u64>().ok(),
            _ => None,
        };
        let m: Vec<f64> = match multiples.split_whitespace().collect::<Vec<_>>().as_slice() {
            ["multiples", rest @ ..] if rest.len() == 4 => {
                rest.iter().filter_map(|v| v.parse().ok()).collect()
            }
            _ => Vec::new(),
        };
        let (Some(cycles), [f, a0, a1, a2]) = (cycles, m.as_slice()) else {
            return false;
        };
        let mut controller = self.controller.clone();
        if !controller.restore_state(calibration) {
            return false;
        }
        let mut oscillators = self.oscillators.clone();
        if oscillators.set_multiples(*f, [*a0, *a1, *a2]).is_err() {
            return false;
        }
        self.controller = controller;
        self.oscillators = oscillators;
        self.cycles = cycles;
        true
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    const RATE: f64 = 1000.0;

    /// Feeds one LP, PY, PD triple starting at `t` (samples) with the given period
    /// (samples) and LP-PD / PY-PD fractions; returns the next LP onset.
    fn feed_cycle(d: &mut RobotDrive, t: u64, period: u64) -> u64 {
        d.push_onset(Label::Lp, t);
        d.push_onset(Label::Py, t + period * 3 / 10);
        d.push_onset(Label::Pd, t + period * 6 / 10);
        t + period
    }

    #[test]
    fn base_parameters_until_calibrated_then_multiples() {
        let mut d = RobotDrive::new(Gait::kinematic_seed(), 3, LabelRotation::None, RATE).unwrap();
        let mut t = 0;
        // Cycles close at the next LP: 4 LP onsets give 3 cycles.
        for _ in 0..3 {
            t = feed_cycle(&mut d, t, 1000);
            assert!(!d.is_calibrated());
            assert_eq!(d.multiples(), (1.0, [1.0; 3]));
        }
        t = feed_cycle(&mut d, t, 500);
        assert_eq!(d.cycles(), 3);
        assert!(d.is_calibrated());
        assert_eq!(
            d.multiples(),
            (1.0, [1.0; 3]),
            "calibration cycles give no multiples"
        );
        // The 500-sample cycle closes at the next LP: its frequency is twice the base;
        // the intervals scale with the period, so the amplitudes do not change.
        feed_cycle(&mut d, t, 500);
        let (f, a) = d.multiples();
        assert!((f - 2.0).abs() < 1e-9, "frequency multiple {f}");
        assert!(a.iter().all(|m| (m - 1.0).abs() < 1e-9), "{a:?}");
    }

    #[test]
    fn joint_targets_stay_within_the_gait_amplitudes() {
        let mut d = RobotDrive::new(Gait::kinematic_seed(), 10, LabelRotation::None, RATE).unwrap();
        let seed = Gait::kinematic_seed();
        for _ in 0..3000 {
            let j = d.step(0.01);
            assert_eq!(j.hip_left, -j.hip_right);
            assert!(j.hip_left.abs() <= seed.hip_amplitude_rad * (1.0 + 1e-9));
            assert!(j.knee1.abs() <= seed.knees_amplitude_rad * (1.0 + 1e-9));
        }
        assert_eq!(d.joints(), d.step(0.0));
    }

    #[test]
    fn rotated_drive_tracks_other_intervals() {
        let mk = |r| RobotDrive::new(Gait::kinematic_seed(), 2, r, RATE).unwrap();
        let (mut plain, mut fwd) = (mk(LabelRotation::None), mk(LabelRotation::Forward));
        assert_eq!(fwd.rotation(), LabelRotation::Forward);
        let mut t = 0;
        for p in [1000, 1000, 1000, 800, 1200] {
            let onsets = [
                (Label::Lp, t),
                (Label::Py, t + p * 3 / 10),
                (Label::Pd, t + p * 6 / 10),
            ];
            for (l, s) in onsets {
                plain.push_onset(l, s);
                fwd.push_onset(l, s);
            }
            t += p;
        }
        plain.push_onset(Label::Lp, t);
        fwd.push_onset(Label::Lp, t);
        // Forward rotation: the tracked "LP" is the PD onset, so it sees cycles too,
        // but with other intervals and so other multiples.
        assert!(plain.is_calibrated() && fwd.is_calibrated());
        assert_ne!(plain.multiples(), fwd.multiples());
    }

    #[test]
    fn rejects_bad_parameters() {
        let seed = Gait::kinematic_seed();
        assert!(RobotDrive::new(seed, 0, LabelRotation::None, RATE).is_err());
        assert!(RobotDrive::new(seed, 10, LabelRotation::None, 0.0).is_err());
        let bad = Gait {
            hip_frequency_hz: 3.0,
            ..seed
        };
        assert!(RobotDrive::new(bad, 10, LabelRotation::None, RATE).is_err());
    }

    #[test]
    fn a_restored_drive_continues_as_the_original_would() {
        let new = || RobotDrive::new(Gait::kinematic_seed(), 3, LabelRotation::None, RATE).unwrap();
        for cycles_before in [0u64, 2, 3, 6] {
            let mut original = new();
            let mut t = 1000;
            for k in 0..cycles_before {
                t = feed_cycle(&mut original, t, 900 + 40 * k);
            }
            let mut restored = new();
            assert!(restored.restore_state(&original.state_text()));
            assert_eq!(restored.is_calibrated(), original.is_calibrated());
            assert_eq!(restored.cycles(), original.cycles());
            assert_eq!(restored.multiples(), original.multiples());
            // The same onsets afterwards give the same multiples, once the
            // restored tracker has seen its first LP onset (the cycle open at the
            // restart is not kept: at most one cycle is lost).
            for k in 0..5 {
                let start = t;
                t = feed_cycle(&mut original, t, 1100 - 30 * k);
                feed_cycle(&mut restored, start, 1100 - 30 * k);
                if k >= 1 && cycles_before > 3 {
                    assert_eq!(
                        restored.multiples(),
                        original.multiples(),
                        "{cycles_before} {k}"
                    );
                }
            }
            // A calibration in progress goes on where it was (one cycle late).
            assert!(restored.is_calibrated());
        }
    }

    #[test]
    fn a_state_for_another_calibration_or_garbage_is_refused() {
        let mut d = RobotDrive::new(Gait::kinematic_seed(), 3, LabelRotation::None, RATE).unwrap();
        let other = RobotDrive::new(Gait::kinematic_seed(), 10, LabelRotation::None, RATE).unwrap();
        assert!(!d.restore_state(&other.state_text()));
        for bad in [
            "",
            "calibration 3 1 1 1 1\ncycles x\nmultiples 1 1 1 1\n",
            "calibration 3 4 1 1 1\ncycles 1\nmultiples 1 1 1 1\n",
            "calibration 3 1 1 1 1\ncycles 1\nmultiples 1 -1 1 1\n",
            "calibration 3 1 0 1 1\ncycles 1\nmultiples 1 1 1 1\n",
        ] {
            assert!(!d.restore_state(bad), "{bad:?}");
        }
        assert_eq!(d.cycles(), 0);
        assert!(!d.is_calibrated());
    }
}
