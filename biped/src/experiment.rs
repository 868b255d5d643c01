//! The thesis's offline falls experiment (section 3.3): two robots in one world
//! receive the same burst onsets, one with the labels as sorted (its intervals are
//! the dynamical invariants), one with rotated labels (uncorrelated intervals).
//! Experiment 1 respawns both once both have fallen and compares the distance and
//! time walked before falling; experiment 2 respawns each as soon as it falls and
//! compares the falls.
//!
//! Each drive is the control stage's own [`RobotDrive`]; an onset acts at the
//! time of the sample that decided it (as it reaches the live controller), the
//! oscillators step at `control_hz` and the physics at [`PHYSICS_STEP_S`], all on
//! the recording's sample clock, so the experiment runs as fast as the CPU allows.

use hybrot_algo::invariants::LabelRotation;
use hybrot_algo::Label;
use hybrot_robot_control::oscillators::Gait;
use hybrot_robot_control::robot::RobotDrive;

use crate::{BipedError, Fall, Respawn, World, WorldSettings, PHYSICS_STEP_S};

/// One accepted burst onset, as the FSM published it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TimedOnset {
    pub neuron: Label,
    pub onset_sample: u64,
    /// The sample whose arrival decided the onset: when it acts.
    pub decided_sample: u64,
}

impl From<&hybrot_algo::fsm::Onset> for TimedOnset {
    fn from(o: &hybrot_algo::fsm::Onset) -> Self {
        Self {
            neuron: o.neuron,
            onset_sample: o.onset_sample,
            decided_sample: o.decided_sample,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FallsSettings {
    pub gait: Gait,
    /// Cycles of the invariant controller's calibration (10 in the thesis).
    pub calibration_cycles: usize,
    pub sample_rate_hz: f64,
    /// Oscillator steps per second (the control stage's `rate_hz`).
    pub control_hz: f64,
    pub respawn: Respawn,
    /// The experiment starts at this sample (the recording's first)...
    pub start_sample: u64,
    /// ...and runs this long (s).
    pub duration_s: f64,
    /// The labels of the comparison robot (not `None`).
    pub other_rotation: LabelRotation,
    pub seed: u64,
}

/// One robot's life between two respawns.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Walk {
    pub distance_m: f64,
    pub duration_s: f64,
    /// False for the walk still going when the experiment ended.
    pub fell: bool,
}

/// What one robot did.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotTally {
    pub rotation: LabelRotation,
    /// Every walk in order, the last one possibly unfinished.
    pub walks: Vec<Walk>,
    /// Complete cycles its controller saw.
    pub cycles: u64,
}

impl RobotTally {
    pub fn falls(&self) -> u64 {
        self.walks.iter().filter(|w| w.fell).count() as u64
    }

    /// Mean over the walks that ended in a fall (`None` without a fall).
    pub fn mean_distance_before_falling_m(&self) -> Option<f64> {
        mean(self.walks.iter().filter(|w| w.fell).map(|w| w.distance_m))
    }

    pub fn mean_time_before_falling_s(&self) -> Option<f64> {
        mean(self.walks.iter().filter(|w| w.fell).map(|w| w.duration_s))
    }
}

fn mean(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    (n > 0).then(|| sum / n as f64)
}

#[derive(Debug, Clone, PartialEq)]
pub struct FallsReport {
    /// Simulated time (s).
    pub duration_s: f64,
    /// Onsets that acted within the experiment's span.
    pub onsets_used: usize,
    /// [real labels, rotated labels].
    pub robots: [RobotTally; 2],
}

/// Runs the experiment; `progress` gets the simulated seconds done now and then.
pub fn run_falls(
    onsets: &[TimedOnset],
    settings: &FallsSettings,
    mut progress: impl FnMut(f64),
) -> Result<FallsReport, BipedError> {
    let invalid = |name, reason: &str| BipedError::Invalid {
        name,
        reason: reason.into(),
    };
    if settings.other_rotation == LabelRotation::None {
        return Err(invalid(
            "other_rotation",
            "the comparison robot needs rotated labels",
        ));
    }
    if !(settings.control_hz.is_finite() && settings.control_hz > 0.0) {
        return Err(invalid("control_hz", "must be a positive number"));
    }
    if !(settings.duration_s.is_finite() && settings.duration_s >= 0.0) {
        return Err(invalid("duration_s", "must be a number >= 0"));
    }
    if !(settings.sample_rate_hz.is_finite() && settings.sample_rate_hz > 0.0) {
        return Err(invalid("sample_rate_hz", "must be a positive number"));
    }
    let drive = |rotation| {
        RobotDrive::new(
            settings.gait,
            settings.calibration_cycles,
            rotation,
            settings.sample_rate_hz,
        )
        .map_err(|e| invalid("gait", &e.to_string()))
    };
    let mut drives = [drive(LabelRotation::None)?, drive(settings.other_rotation)?];
    let mut world = World::new(
        WorldSettings {
            robots: 2,
            respawn: settings.respawn,
            pid_rescue: None,
        },
        settings.seed,
    )?;
    let mut ordered: Vec<TimedOnset> = onsets
        .iter()
        .copied()
        .filter(|o| o.decided_sample >= settings.start_sample)
        .collect();
    ordered.sort_by_key(|o| o.decided_sample);
    let time_of = |sample: u64| (sample - settings.start_sample) as f64 / settings.sample_rate_hz;
    let mut walks: [Vec<Walk>; 2] = [Vec::new(), Vec::new()];
    let control_dt = 1.0 / settings.control_hz;
    let physics_steps = (settings.duration_s / PHYSICS_STEP_S).round() as u64;
    let mut next_onset = 0;
    let mut next_control_s = 0.0;
    let mut next_progress_s = 0.0;
    for step in 0..physics_steps {
        let t = step as f64 * PHYSICS_STEP_S;
        if t + 1e-12 >= next_control_s {
            while let Some(o) = ordered.get(next_onset) {
                if time_of(o.decided_sample) > t {
                    break;
                }
                for d in &mut drives {
                    d.push_onset(o.neuron, o.onset_sample);
                }
                next_onset += 1;
            }
            for (robot, d) in drives.iter_mut().enumerate() {
                let j = d.step(control_dt);
                world.set_targets(robot, [j.hip_left, j.hip_right, j.knee1, j.knee2]);
            }
            next_control_s += control_dt;
        }
        world.step(|fall: Fall| {
            if let Some(w) = walks.get_mut(fall.robot) {
                w.push(Walk {
                    distance_m: fall.distance_m,
                    duration_s: fall.duration_s,
                    fell: true,
                });
            }
        });
        if t >= next_progress_s {
            progress(t);
            next_progress_s += 10.0;
        }
    }
    for (robot, w) in walks.iter_mut().enumerate() {
        let s = world.state(robot);
        if !s.fallen {
            w.push(Walk {
                distance_m: s.distance_m,
                duration_s: s.since_respawn_s,
                fell: false,
            });
        }
    }
    progress(settings.duration_s);
    let [w0, w1] = walks;
    let [d0, d1] = drives;
    Ok(FallsReport {
        duration_s: physics_steps as f64 * PHYSICS_STEP_S,
        onsets_used: next_onset,
        robots: [
            RobotTally {
                rotation: d0.rotation(),
                walks: w0,
                cycles: d0.cycles(),
            },
            RobotTally {
                rotation: d1.rotation(),
                walks: w1,
                cycles: d1.cycles(),
            },
        ],
    })
}

/// Where the experiment runs: from the first sample of `samples` (the
/// recording's [first, end) sample span) or, without samples, of the onsets'
/// decisions; for `wanted_s`, or as much of it as the span holds. Returns
/// (start sample, duration s, span s); `None` with neither samples nor onsets.
pub fn experiment_span(
    samples: Option<(u64, u64)>,
    onsets: &[TimedOnset],
    sample_rate_hz: f64,
    wanted_s: f64,
) -> Option<(u64, f64, f64)> {
    let (first, last) = samples.or_else(|| {
        let lo = onsets.iter().map(|o| o.decided_sample).min()?;
        let hi = onsets.iter().map(|o| o.decided_sample).max()?;
        Some((lo, hi))
    })?;
    let span_s = last.saturating_sub(first) as f64 / sample_rate_hz;
    Some((first, wanted_s.min(span_s), span_s))
}

/// One robot state as a live run records it (`/robot/state`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObservedState {
    pub t_s: f64,
    pub distance_m: f64,
    pub fallen: bool,
    /// The robot's fall counter.
    pub falls: u64,
}

/// The walks of a live run, from one robot's states in time order: a walk ends
/// where the fall counter rises (its distance is the last one seen before, since a
/// robot respawned at once may already read 0), and the next one starts at the
/// first state after that which is not fallen. States are sampled, so a walk's
/// distance and time are those of the last state before the fall.
pub fn walks_from_states(states: impl IntoIterator<Item = ObservedState>) -> Vec<Walk> {
    let mut walks = Vec::new();
    let mut start: Option<f64> = None;
    let mut last: Option<ObservedState> = None;
    for s in states {
        if let Some(prev) = last {
            if s.falls > prev.falls {
                if let Some(t0) = start.take() {
                    walks.push(Walk {
                        distance_m: prev.distance_m,
                        duration_s: prev.t_s - t0,
                        fell: true,
                    });
                }
            }
        }
        if start.is_none() && !s.fallen {
            start = Some(s.t_s);
        }
        last = Some(s);
    }
    if let (Some(t0), Some(s)) = (start, last) {
        walks.push(Walk {
            distance_m: s.distance_m,
            duration_s: s.t_s - t0,
            fell: false,
        });
    }
    walks
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    fn the_span_is_the_samples_or_else_the_onsets_clipped_to_what_is_there() {
        let onset = |decided_sample| TimedOnset {
            neuron: Label::Pd,
            onset_sample: decided_sample,
            decided_sample,
        };
        let onsets = [onset(2_000), onset(12_000)];
        assert_eq!(
            experiment_span(Some((0, 100_000)), &onsets, 10_000.0, 5.0),
            Some((0, 5.0, 10.0))
        );
        assert_eq!(
            experiment_span(None, &onsets, 10_000.0, 60.0),
            Some((2_000, 1.0, 1.0))
        );
        assert_eq!(experiment_span(None, &[], 10_000.0, 60.0), None);
    }

    const RATE: f64 = 10_000.0;

    /// A steady rhythm with the given period (s): LP, PY, PD at 0, 0.3, 0.6 of it.
    fn rhythm(period_s: f64, cycles: u64) -> Vec<TimedOnset> {
        let p = (period_s * RATE) as u64;
        (0..cycles)
            .flat_map(|k| {
                [(Label::Lp, 0), (Label::Py, 3), (Label::Pd, 6)].map(|(neuron, tenth)| {
                    let onset = k * p + tenth * p / 10;
                    TimedOnset {
                        neuron,
                        onset_sample: onset,
                        decided_sample: onset + 200,
                    }
                })
            })
            .collect()
    }

    fn settings(respawn: Respawn, duration_s: f64) -> FallsSettings {
        FallsSettings {
            gait: Gait::kinematic_seed(),
            calibration_cycles: 3,
            sample_rate_hz: RATE,
            control_hz: 100.0,
            respawn,
            start_sample: 0,
            duration_s,
            other_rotation: LabelRotation::Forward,
            seed: 1,
        }
    }

    #[test]
    fn both_robots_see_every_onset_and_the_same_onsets_give_the_same_result() {
        let onsets = rhythm(1.0, 30);
        let s = settings(Respawn::Each, 20.0);
        let a = run_falls(&onsets, &s, |_| {}).unwrap();
        let b = run_falls(&onsets, &s, |_| {}).unwrap();
        assert_eq!(a, b, "deterministic for a seed");
        // Onsets decided after 20 s do not act: 20 cycles' worth (60), minus the
        // ones decided at or after 20 s.
        let acting = onsets
            .iter()
            .filter(|o| (o.decided_sample as f64 / RATE) <= 20.0 - PHYSICS_STEP_S)
            .count();
        assert_eq!(a.onsets_used, acting);
        // Cycles close at LP onsets: 20 LP onsets act, closing 19 cycles for the
        // real-label drive; the rotated one tracks PD as its "LP".
        assert_eq!(a.robots[0].cycles, 19);
        assert_eq!(a.robots[0].rotation, LabelRotation::None);
        assert_eq!(a.robots[1].rotation, LabelRotation::Forward);
        assert!(a.robots[1].cycles >= 18, "{}", a.robots[1].cycles);
        assert!((a.duration_s - 20.0).abs() < PHYSICS_STEP_S);
        // Every robot ends with exactly one unfinished walk or lies fallen under
        // `Each` (respawned at once, so never fallen at the end).
        for r in &a.robots {
            assert_eq!(r.walks.iter().filter(|w| !w.fell).count(), 1);
            let total: f64 = r.walks.iter().map(|w| w.duration_s).sum();
            assert!(
                (total - a.duration_s).abs() < 0.05,
                "walk times add up: {total}"
            );
        }
    }

    #[test]
    fn the_comparison_robot_must_have_rotated_labels() {
        let mut s = settings(Respawn::Both, 1.0);
        s.other_rotation = LabelRotation::None;
        assert!(run_falls(&[], &s, |_| {}).is_err());
        let mut s = settings(Respawn::Both, 1.0);
        s.control_hz = 0.0;
        assert!(run_falls(&[], &s, |_| {}).is_err());
    }

    fn observed(t_s: f64, distance_m: f64, fallen: bool, falls: u64) -> ObservedState {
        ObservedState {
            t_s,
            distance_m,
            fallen,
            falls,
        }
    }

    #[test]
    fn walks_of_a_live_run() {
        // Respawn each: the fall and the respawn fall between two samples.
        let each = [
            observed(0.0, 0.0, false, 0),
            observed(1.0, 0.1, false, 0),
            observed(2.0, 0.2, false, 0),
            observed(3.0, 0.0, false, 1),
            observed(4.0, 0.05, false, 1),
        ];
        let w = walks_from_states(each);
        assert_eq!(w.len(), 2);
        assert_eq!(
            (w[0].distance_m, w[0].duration_s, w[0].fell),
            (0.2, 2.0, true)
        );
        assert_eq!(
            (w[1].distance_m, w[1].duration_s, w[1].fell),
            (0.05, 1.0, false)
        );
        // Respawn both: the robot lies fallen until the other falls too.
        let both = [
            observed(0.0, 0.0, false, 0),
            observed(1.0, 0.3, false, 0),
            observed(2.0, 0.31, true, 1),
            observed(3.0, 0.31, true, 1),
            observed(4.0, 0.0, false, 1),
            observed(5.0, 0.1, false, 1),
            observed(6.0, 0.12, true, 2),
        ];
        let w = walks_from_states(both);
        assert_eq!(w.len(), 2, "{w:?}");
        assert_eq!((w[0].distance_m, w[0].duration_s), (0.3, 1.0));
        assert_eq!(
            (w[1].distance_m, w[1].duration_s, w[1].fell),
            (0.1, 1.0, true)
        );
        assert!(walks_from_states([]).is_empty());
    }

    #[test]
    fn tallies_count_only_finished_walks() {
        let tally = RobotTally {
            rotation: LabelRotation::None,
            walks: vec![
                Walk {
                    distance_m: 1.0,
                    duration_s: 10.0,
                    fell: true,
                },
                Walk {
                    distance_m: 3.0,
                    duration_s: 30.0,
                    fell: true,
                },
                Walk {
                    distance_m: 100.0,
                    duration_s: 100.0,
                    fell: false,
                },
            ],
            cycles: 0,
        };
        assert_eq!(tally.falls(), 2);
        assert_eq!(tally.mean_distance_before_falling_m(), Some(2.0));
        assert_eq!(tally.mean_time_before_falling_s(), Some(20.0));
        let none = RobotTally {
            walks: vec![],
            ..tally
        };
        assert_eq!(none.mean_distance_before_falling_m(), None);
    }
}
