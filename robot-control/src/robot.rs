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

use crate::oscillators::{CoupledOscillators, Gait, Joints, OscillatorState};
use hybrot_algo::intervals::{Cycle, CycleTracker};
use hybrot_algo::invariants::{InvariantController, LabelRotation};
use hybrot_algo::{AlgoError, Label};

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

    /// What a restarted controller takes over: the invariant calibration, the
    /// cycle count and the multiples in force. The oscillators' phases are not
    /// kept: they restart from the gait's initial state.
    pub fn saved_state(&self) -> DriveState {
        let (frequency, amplitude) = self.oscillators.multiples();
        DriveState {
            calibration: self.controller.calibration().clone(),
            cycles: self.cycles,
            frequency_multiple: frequency,
            amplitude_multiples: amplitude,
        }
    }

    /// Takes over [`RobotDrive::saved_state`]; false (nothing changed) when it
    /// does not fit this drive's calibration length or holds impossible values.
    pub fn restore_state(&mut self, state: &DriveState) -> bool {
        let mut controller = self.controller.clone();
        if !controller.restore_calibration(&state.calibration) {
            return false;
        }
        let mut oscillators = self.oscillators.clone();
        if oscillators
            .set_multiples(state.frequency_multiple, state.amplitude_multiples)
            .is_err()
        {
            return false;
        }
        self.controller = controller;
        self.oscillators = oscillators;
        self.cycles = state.cycles;
        true
    }
}

/// What a restarted control stage takes over of one robot's drive.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DriveState {
    pub calibration: hybrot_algo::invariants::InvariantCalibration,
    pub cycles: u64,
    pub frequency_multiple: f64,
    /// [hip, knee1, knee2].
    pub amplitude_multiples: [f64; 3],
}

impl hybrot_algo::persistent::Persistent for DriveState {
    const VERSION: u32 = 1;

    /// A calibration the controller could have reached; the multiples are
    /// checked against the gait when restored.
    fn is_usable(&self) -> bool {
        self.calibration.is_consistent()
            && self.frequency_multiple.is_finite()
            && self.amplitude_multiples.iter().all(|m| m.is_finite())
    }
}

/// What a restarted control stage takes over of all its robots: one
/// [`DriveState`] per label rotation (the real robot's and the comparison's).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RobotsState {
    /// (rotation name, as `label_rotation` spells it; the drive's state).
    pub drives: Vec<(String, DriveState)>,
}

impl RobotsState {
    /// Every drive's state.
    pub fn of(drives: &[RobotDrive]) -> Self {
        Self {
            drives: drives
                .iter()
                .map(|d| (d.rotation().to_string(), d.saved_state()))
                .collect(),
        }
    }

    /// Gives each drive the state saved for its rotation; true when every one
    /// found its own and took it (a drive that did not is left as it was).
    pub fn restore_into(&self, drives: &mut [RobotDrive]) -> bool {
        let mut all = true;
        for drive in drives {
            let name = drive.rotation().to_string();
            all &= self
                .drives
                .iter()
                .find(|(rotation, _)| *rotation == name)
                .is_some_and(|(_, state)| drive.restore_state(state));
        }
        all
    }
}

impl hybrot_algo::persistent::Persistent for RobotsState {
    const VERSION: u32 = 1;

    fn is_usable(&self) -> bool {
        self.drives.iter().all(|(_, d)| d.is_usable())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    const RATE: f64 = 1000.0;

    fn round_trip(s: &DriveState) -> DriveState {
        use hybrot_algo::persistent::Persistent;
        let back: DriveState = serde_json::from_str(&serde_json::to_string(s).unwrap()).unwrap();
        assert!(back.is_usable());
        back
    }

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
            assert!(restored.restore_state(&round_trip(&original.saved_state())));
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
        assert!(!d.restore_state(&other.saved_state()));
        let good = d.saved_state();
        let text = serde_json::to_string(&good).unwrap();
        for bad in [
            text.replace("\"cycles\":0", "\"cycles\":\"x\""),
            text.replace("\"count\":0", "\"count\":-1"),
            text.replace(
                "\"amplitude_multiples\":[1.0,1.0,1.0]",
                "\"amplitude_multiples\":[1.0,1.0]",
            ),
        ] {
            assert_ne!(bad, text);
            assert!(serde_json::from_str::<DriveState>(&bad).is_err(), "{bad}");
        }
        let with = |f: &dyn Fn(&mut DriveState)| {
            let mut s = good.clone();
            f(&mut s);
            s
        };
        let edited = |from: &str, to: &str| {
            assert!(text.contains(from), "{text}");
            serde_json::from_str::<DriveState>(&text.replace(from, to)).unwrap()
        };
        for bad in [
            // More cycles taken than the calibration wants.
            edited("\"count\":0", "\"count\":4"),
            // A cycle taken but zero sums.
            edited("\"count\":0", "\"count\":1"),
            edited("\"sum_a1\":0.0", "\"sum_a1\":-1.0"),
            with(&|s| s.amplitude_multiples[1] = -1.0),
            with(&|s| s.frequency_multiple = f64::NAN),
        ] {
            assert!(!d.restore_state(&bad), "{bad:?}");
        }
        assert_eq!(d.cycles(), 0);
        assert!(!d.is_calibrated());
    }

    #[test]
    fn each_robot_takes_over_its_own_rotations_state() {
        let new = |rotation| RobotDrive::new(Gait::kinematic_seed(), 3, rotation, RATE).unwrap();
        let mut before = vec![new(LabelRotation::None), new(LabelRotation::Forward)];
        let mut t = 1000;
        for k in 0..6 {
            for d in &mut before {
                feed_cycle(d, t, 900 + 40 * k);
            }
            t += 900 + 40 * k;
        }
        let saved: RobotsState =
            serde_json::from_str(&serde_json::to_string(&RobotsState::of(&before)).unwrap())
                .unwrap();
        // Listed the other way round: each finds its own by name.
        let mut after = vec![new(LabelRotation::Forward), new(LabelRotation::None)];
        assert!(saved.restore_into(&mut after));
        assert_eq!(after[0].multiples(), before[1].multiples());
        assert_eq!(after[1].multiples(), before[0].multiples());
        assert_ne!(before[0].multiples(), before[1].multiples());
        // A rotation nobody saved is not taken over.
        let mut other = vec![new(LabelRotation::Backward)];
        assert!(!saved.restore_into(&mut other));
        assert_eq!(other[0].cycles(), 0);
    }
}
