//! `robot-rescue`: a hyperpolarising pulse into PD when the robot tilts towards a
//! fall. Fed every state of the robot (its hip angle to the vertical and whether it
//! lies fallen), the trigger answers with a pulse when |angle| rises past the
//! threshold, an edge with hysteresis:
//!
//! - it fires only while *armed*; firing disarms it, and it re-arms once |angle|
//!   is back below [`REARM_FRACTION`] × threshold, or when a fallen robot is
//!   respawned. So an angle wavering around the threshold fires once, not a burst;
//! - never twice within `refractory_ns` (an edge inside the refractory period
//!   fires when it ends, if the robot is still past the threshold then);
//! - never while the robot lies fallen (the fall has happened: current would
//!   change nothing), and a non-finite angle is no information (ignored).
//!
//! It starts disarmed: a pulse needs a crossing that was seen, so a stage that
//! starts (or restarts) beside an already tilted robot waits for it to come back
//! up first. Pure and allocation-free: time is passed in.

use hybrot_algo::AlgoError;

/// Re-arm level as a fraction of the threshold.
pub const REARM_FRACTION: f64 = 0.8;

/// The trigger's parameters: also `[control.robot_rescue]`'s (the file gives
/// degrees and milliseconds; the config converts and runs [`Self::validate`], so
/// its defaults and ranges are these).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RescueParams {
    /// |hip angle| past which a pulse is sent (rad, in (0, π/4): π/4 is the fall).
    pub threshold_rad: f64,
    /// Pulse current (nA, finite, < 0: hyperpolarising, which delays PD's burst).
    pub current_na: f32,
    /// Pulse length (ns, > 0).
    pub duration_ns: u64,
    /// Shortest time between two pulses' starts (ns, >= `duration_ns`).
    pub refractory_ns: u64,
}

impl Default for RescueParams {
    /// 20°, −2 nA for 200 ms, at most one pulse a second.
    fn default() -> Self {
        Self {
            threshold_rad: 20f64.to_radians(),
            current_na: -2.0,
            duration_ns: 200_000_000,
            refractory_ns: 1_000_000_000,
        }
    }
}

impl RescueParams {
    pub fn validate(&self) -> Result<(), AlgoError> {
        let p = self;
        let fall = std::f64::consts::FRAC_PI_4;
        if !(p.threshold_rad > 0.0 && p.threshold_rad < fall) {
            return Err(AlgoError::invalid(
                "threshold_rad",
                format!(
                    "{}° is outside (0°, 45°) (45° is the fall)",
                    p.threshold_rad.to_degrees()
                ),
            ));
        }
        if !(p.current_na.is_finite() && p.current_na < 0.0) {
            return Err(AlgoError::invalid(
                "current_na",
                format!("{} nA is not < 0 (hyperpolarising)", p.current_na),
            ));
        }
        if p.duration_ns == 0 {
            return Err(AlgoError::invalid("duration_ns", "0 ms: must be > 0"));
        }
        if p.refractory_ns < p.duration_ns {
            return Err(AlgoError::invalid(
                "refractory_ns/duration_ns",
                format!(
                    "{} ms is shorter than the pulse's duration ({} ms): a pulse must end \
                     before the next may start",
                    p.refractory_ns as f64 / 1e6,
                    p.duration_ns as f64 / 1e6
                ),
            ));
        }
        Ok(())
    }
}

/// A pulse the trigger asks for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RescuePulse {
    pub current_na: f32,
    pub duration_ns: u64,
}

/// The edge detector (see the module docs).
#[derive(Debug, Clone)]
pub struct RescueTrigger {
    params: RescueParams,
    rearm_rad: f64,
    armed: bool,
    fallen: bool,
    last_pulse_ns: Option<u64>,
    pulses: u64,
}

impl RescueTrigger {
    pub fn new(params: RescueParams) -> Result<Self, AlgoError> {
        params.validate()?;
        let p = params;
        Ok(Self {
            params,
            rearm_rad: REARM_FRACTION * p.threshold_rad,
            armed: false,
            fallen: false,
            last_pulse_ns: None,
            pulses: 0,
        })
    }

    pub fn params(&self) -> RescueParams {
        self.params
    }

    /// One state of the robot at `now_ns`: its hip angle to the vertical (rad,
    /// signed) and whether it lies fallen. Returns the pulse to send now, if any.
    pub fn update(&mut self, gyro_rad: f64, fallen: bool, now_ns: u64) -> Option<RescuePulse> {
        if fallen {
            self.fallen = true;
            self.armed = false;
            return None;
        }
        if self.fallen {
            // Respawned: a new start.
            self.fallen = false;
            self.armed = true;
        }
        if !gyro_rad.is_finite() {
            return None;
        }
        let tilt = gyro_rad.abs();
        if tilt < self.rearm_rad {
            self.armed = true;
            return None;
        }
        if !self.armed || tilt < self.params.threshold_rad {
            return None;
        }
        let rested = self
            .last_pulse_ns
            .is_none_or(|last| now_ns.saturating_sub(last) >= self.params.refractory_ns);
        if !rested {
            return None;
        }
        self.armed = false;
        self.last_pulse_ns = Some(now_ns);
        self.pulses += 1;
        Some(RescuePulse {
            current_na: self.params.current_na,
            duration_ns: self.params.duration_ns,
        })
    }

    /// Pulses asked for so far.
    pub fn pulses(&self) -> u64 {
        self.pulses
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;
    const DEG: f64 = std::f64::consts::PI / 180.0;

    fn trigger() -> RescueTrigger {
        let p = RescueParams::default();
        assert_eq!(
            (p.current_na, p.duration_ns, p.refractory_ns),
            (-2.0, 200 * MS, 1000 * MS)
        );
        assert!((p.threshold_rad - 20.0 * DEG).abs() < 1e-12);
        RescueTrigger::new(p).unwrap()
    }

    /// Feeds `(angle_deg, fallen)` states 10 ms apart from `t0`; returns the
    /// times (ms) of the pulses.
    fn feed(t: &mut RescueTrigger, t0_ms: u64, states: &[(f64, bool)]) -> Vec<u64> {
        states
            .iter()
            .enumerate()
            .filter_map(|(i, &(deg, fallen))| {
                let now = (t0_ms + 10 * i as u64) * MS;
                t.update(deg * DEG, fallen, now).map(|p| {
                    assert_eq!(
                        p,
                        RescuePulse {
                            current_na: -2.0,
                            duration_ns: 200 * MS
                        }
                    );
                    now / MS
                })
            })
            .collect()
    }

    #[test]
    fn a_tilt_past_the_threshold_fires_once_on_its_rising_edge() {
        let mut t = trigger();
        let states: Vec<(f64, bool)> = [0.0, 5.0, 10.0, 19.9, 20.0, 25.0, 30.0, 25.0, 21.0]
            .iter()
            .map(|&d| (d, false))
            .collect();
        assert_eq!(feed(&mut t, 0, &states), vec![40]);
        assert_eq!(t.pulses(), 1);
    }

    #[test]
    fn either_side_counts_the_angle_is_signed() {
        let mut t = trigger();
        assert_eq!(feed(&mut t, 0, &[(0.0, false), (-22.0, false)]), vec![10]);
    }

    #[test]
    fn noise_around_the_threshold_does_not_fire_a_burst() {
        let mut t = trigger();
        // 3 s of ±2° jitter around 20° (never below the 16° re-arm level): one pulse.
        let mut states = vec![(0.0, false)];
        states.extend((0..300).map(|i| (if i % 2 == 0 { 21.5 } else { 18.5 }, false)));
        assert_eq!(feed(&mut t, 0, &states), vec![10]);
    }

    #[test]
    fn it_re_arms_below_the_hysteresis_level_and_the_refractory_period_holds() {
        let mut t = trigger();
        // Up at 10 ms; back to 15° (below 16°: re-armed) and up again at 40 ms,
        // within the 1 s refractory period: no pulse then.
        assert_eq!(
            feed(
                &mut t,
                0,
                &[
                    (0.0, false),
                    (25.0, false),
                    (15.0, false),
                    (15.0, false),
                    (25.0, false)
                ]
            ),
            vec![10]
        );
        // Still past the threshold when the refractory period ends: the armed edge
        // fires then (1010 ms), once.
        let still: Vec<(f64, bool)> = vec![(25.0, false); 200];
        assert_eq!(feed(&mut t, 50, &still), vec![1010]);
        // Dipping only to 17° (not below 16°) does not re-arm.
        let mut t = trigger();
        assert_eq!(feed(&mut t, 0, &[(0.0, false), (25.0, false)]), vec![10]);
        assert!(feed(&mut t, 2000, &[(17.0, false), (25.0, false)]).is_empty());
        assert_eq!(
            feed(&mut t, 3000, &[(15.9, false), (25.0, false)]),
            vec![3010]
        );
    }

    #[test]
    fn a_fallen_robot_never_triggers_and_a_respawn_re_arms() {
        let mut t = trigger();
        assert_eq!(feed(&mut t, 0, &[(0.0, false), (30.0, false)]), vec![10]);
        // Falls (past 45°) and lies there, flagged fallen, for 2 s: nothing.
        let lying: Vec<(f64, bool)> = vec![(80.0, true); 200];
        assert!(feed(&mut t, 100, &lying).is_empty());
        // Respawned already tilted past the threshold (after the refractory
        // period): the respawn re-armed it, so this is a new edge.
        assert_eq!(feed(&mut t, 3000, &[(22.0, false)]), vec![3000]);
        // Fallen from the start: nothing either.
        let mut t = trigger();
        assert!(feed(&mut t, 0, &[(0.0, true), (30.0, true), (60.0, true)]).is_empty());
    }

    #[test]
    fn it_starts_disarmed_and_ignores_non_finite_angles() {
        let mut t = trigger();
        // Already tilted when first seen: no crossing seen, no pulse.
        assert!(feed(&mut t, 0, &[(25.0, false), (30.0, false)]).is_empty());
        assert!(t.update(f64::NAN, false, 100 * MS).is_none());
        assert!(t.update(f64::INFINITY, false, 110 * MS).is_none());
        // A NaN neither arms nor disarms.
        assert_eq!(
            feed(
                &mut t,
                200,
                &[(0.0, false), (f64::NAN, false), (25.0, false)]
            ),
            vec![220]
        );
    }

    #[test]
    fn time_going_backwards_does_not_fire() {
        let mut t = trigger();
        assert_eq!(
            feed(&mut t, 5000, &[(0.0, false), (25.0, false)]),
            vec![5010]
        );
        assert!(t.update(0.0, false, 5020 * MS).is_none());
        assert!(t.update(25.0 * DEG, false, 10 * MS).is_none());
    }

    #[test]
    fn bad_parameters_are_refused() {
        let ok = trigger().params();
        for bad in [
            RescueParams {
                threshold_rad: 0.0,
                ..ok
            },
            RescueParams {
                threshold_rad: f64::NAN,
                ..ok
            },
            RescueParams {
                current_na: f32::INFINITY,
                ..ok
            },
            RescueParams {
                current_na: 1.0,
                ..ok
            },
            RescueParams {
                threshold_rad: 45.0 * DEG,
                ..ok
            },
            RescueParams {
                duration_ns: 0,
                ..ok
            },
            RescueParams {
                refractory_ns: ok.duration_ns - 1,
                ..ok
            },
        ] {
            assert!(RescueTrigger::new(bad).is_err(), "{bad:?}");
        }
        assert!(RescueTrigger::new(RescueParams {
            refractory_ns: ok.duration_ns,
            ..ok
        })
        .is_ok());
    }
}
