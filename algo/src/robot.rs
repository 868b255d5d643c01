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
}
