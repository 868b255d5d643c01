//! The open-loop walk: a gait's coupled oscillators (multiples 1) driving one
//! simulated robot, the GA's fitness.
//!
//! The oscillators step at `control_hz` (the control stage's `rate_hz`, 100 Hz) and
//! the physics at [`PHYSICS_STEP_S`] in between: control tick k is at k / control_hz
//! and is followed by the physics steps that bring the world's time up to the next
//! tick. Targets are the oscillators' [`Joints`] in servo order [hip_left,
//! hip_right, knee1, knee2], exactly what the control stage publishes on
//! `/control/joints`.

use hybrot_robot_control::oscillators::{CoupledOscillators, Gait, Joints};

use crate::{BipedError, Respawn, World, WorldSettings, PHYSICS_STEP_S};

/// The control stage's default rate (Hz).
pub const CONTROL_HZ: f64 = 100.0;

/// Where one walk ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WalkOutcome {
    /// Hip x at the fall (or at the end) minus hip x at the start (m); positive =
    /// forward (+x).
    pub distance_m: f64,
    /// True if the robot fell before `seconds`.
    pub fell: bool,
    /// Simulated time walked: the fall's time, or `seconds`.
    pub time_s: f64,
}

/// Joint targets in servo order.
pub fn targets(j: &Joints) -> [f64; 4] {
    [j.hip_left, j.hip_right, j.knee1, j.knee2]
}

/// Walks `gait` open loop for up to `seconds` and stops at the first fall.
/// `seed` goes to [`World::new`]. Rejects a gait outside the gene space, a
/// non-positive or non-finite `seconds`, and a `control_hz` outside 1..=1000.
pub fn distance_before_fall(
    gait: &Gait,
    seconds: f64,
    control_hz: f64,
    seed: u64,
) -> Result<WalkOutcome, BipedError> {
    trace(gait, seconds, control_hz, seed, |_, _| {})
}

/// As [`distance_before_fall`], calling `each_step(time_s, world)` after every
/// physics step (for traces and figures).
pub fn trace(
    gait: &Gait,
    seconds: f64,
    control_hz: f64,
    seed: u64,
    each_step: impl FnMut(f64, &World),
) -> Result<WalkOutcome, BipedError> {
    let oscillators = CoupledOscillators::new(*gait).map_err(|e| BipedError::Invalid {
        name: "gait",
        reason: e.to_string(),
    })?;
    trace_oscillators(oscillators, seconds, control_hz, seed, each_step)
}

/// As [`trace`] for any oscillators (their multiples as set).
pub fn trace_oscillators(
    mut oscillators: CoupledOscillators,
    seconds: f64,
    control_hz: f64,
    seed: u64,
    mut each_step: impl FnMut(f64, &World),
) -> Result<WalkOutcome, BipedError> {
    if !(seconds.is_finite() && seconds > 0.0) {
        return Err(BipedError::Invalid {
            name: "seconds",
            reason: format!("{seconds} must be finite and > 0"),
        });
    }
    if !(control_hz.is_finite() && (1.0..=1000.0).contains(&control_hz)) {
        return Err(BipedError::Invalid {
            name: "control_hz",
            reason: format!("{control_hz} must be in 1..=1000"),
        });
    }
    let mut world = World::new(
        WorldSettings {
            robots: 1,
            respawn: Respawn::Each,
            pid_rescue: None,
        },
        seed,
    )?;
    let control_dt = 1.0 / control_hz;
    let physics_steps = (seconds / PHYSICS_STEP_S).round() as u64;
    let mut tick: u64 = 0;
    let mut fall = None;
    for step in 0..physics_steps {
        // Control ticks due at or before this physics step's start.
        let t = step as f64 * PHYSICS_STEP_S;
        while tick as f64 * control_dt <= t + 1e-12 {
            let j = oscillators.step(control_dt);
            world.set_targets(0, targets(&j));
            tick += 1;
        }
        world.step(|f| fall = Some(f));
        each_step(world.time_s(), &world);
        if let Some(f) = fall {
            return Ok(WalkOutcome {
                distance_m: f.distance_m,
                fell: true,
                time_s: f.t_s,
            });
        }
    }
    let s = world.state(0);
    Ok(WalkOutcome {
        distance_m: s.distance_m,
        fell: false,
        time_s: world.time_s(),
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn bad_inputs_are_rejected() {
        let g = Gait::kinematic_seed();
        for (s, hz) in [(0.0, 100.0), (f64::NAN, 100.0), (1.0, 0.5), (1.0, 2000.0)] {
            assert!(distance_before_fall(&g, s, hz, 0).is_err(), "{s} {hz}");
        }
        let bad = Gait {
            hip_frequency_hz: 3.0,
            ..g
        };
        assert!(distance_before_fall(&bad, 1.0, 100.0, 0).is_err());
    }

    #[test]
    fn a_still_gait_stands_and_goes_nowhere() {
        let still = Gait {
            hip_frequency_hz: 0.0,
            hip_amplitude_rad: 0.0,
            knees_amplitude_rad: 0.0,
            phase_knee1_rad: 0.0,
            phase_knee2_rad: 0.0,
        };
        let o = distance_before_fall(&still, 10.0, CONTROL_HZ, 0).unwrap();
        assert!(!o.fell && (o.time_s - 10.0).abs() < 1e-9);
        assert!(o.distance_m.abs() < 0.002, "{o:?}");
    }

    #[test]
    fn a_walk_is_reproducible_and_moves() {
        let g = Gait::kinematic_seed();
        let a = distance_before_fall(&g, 10.0, CONTROL_HZ, 3).unwrap();
        let b = distance_before_fall(&g, 10.0, CONTROL_HZ, 3).unwrap();
        assert_eq!(a, b);
        assert!(a.distance_m.abs() > 0.01, "{a:?}");
        // The trace sees every physics step, and its last state is the outcome's.
        let (mut n, mut last) = (0, 0.0);
        let c = trace(&g, 10.0, CONTROL_HZ, 3, |_, w| {
            n += 1;
            last = w.state(0).distance_m;
        })
        .unwrap();
        assert_eq!(c, a);
        assert_eq!(n, (10.0 / PHYSICS_STEP_S).round() as usize);
        assert_eq!(last, a.distance_m);
    }

    #[test]
    fn the_knees_swing_between_zero_and_minus_a_as_the_authors_did() {
        let g = Gait::kinematic_seed();
        let mut osc = CoupledOscillators::new(g).unwrap();
        let (mut lo, mut hi) = (f64::MAX, f64::MIN);
        for k in 0..6000 {
            let j = osc.step(0.01);
            if k > 3000 {
                lo = lo.min(j.knee1);
                hi = hi.max(j.knee1);
            }
        }
        let a = g.knees_amplitude_rad;
        assert!((lo + a).abs() < 0.01 && hi.abs() < 0.01, "{lo} {hi}");
    }
}
