//! The robot stage's real-time bookkeeping, with the time passed in by the
//! caller (CLOCK_MONOTONIC ns live): physics steps of a fixed length catching
//! up with the wall clock, publication ticks, and the joint message → robot map.

use hybrot_algo::LabelRotation;

/// Which robot of the simulated world a `/control/joints` message drives:
/// `rotation` none (the real labels) → robot 0, the configured comparison
/// rotation (`control.robot.label_rotation`, when not none) → robot 1, anything
/// else (an unknown wire value, a rotation this run does not have) → none.
pub fn robot_index(rotation: u8, comparison: LabelRotation) -> Option<usize> {
    match LabelRotation::from_u8(rotation)? {
        LabelRotation::None => Some(0),
        r if comparison != LabelRotation::None && r == comparison => Some(1),
        _ => None,
    }
}

/// The robots a world holds for a comparison rotation: 1, or 2 beside it.
pub fn robots_for(comparison: LabelRotation) -> usize {
    if comparison == LabelRotation::None {
        1
    } else {
        2
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ClockError {
    #[error("{name} must be finite and > 0, found {value}")]
    NotPositive { name: &'static str, value: f64 },
}

/// What [`PhysicsClock::due`] asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StepsDue {
    /// Steps to run now.
    pub run: u64,
    /// Steps given up (a stall longer than the catch-up bound): the simulated
    /// world loses that much time instead of running them all at once.
    pub dropped: u64,
}

/// Fixed-length physics steps kept in step with the wall clock: step `k` is due
/// once `start + k · step` has passed. Behind by more than `max_catch_up`
/// steps (the process was stalled), it runs only that many and drops the rest.
#[derive(Debug, Clone)]
pub struct PhysicsClock {
    step_ns: f64,
    start_ns: u64,
    /// Steps accounted for (run or dropped).
    done: u64,
    max_catch_up: u64,
}

impl PhysicsClock {
    pub fn new(step_s: f64, max_catch_up: u64, start_ns: u64) -> Result<Self, ClockError> {
        if !(step_s.is_finite() && step_s > 0.0) {
            return Err(ClockError::NotPositive {
                name: "physics step",
                value: step_s,
            });
        }
        Ok(Self {
            step_ns: step_s * 1e9,
            start_ns,
            done: 0,
            max_catch_up: max_catch_up.max(1),
        })
    }

    /// The steps due at `now_ns` (all of them accounted for afterwards).
    pub fn due(&mut self, now_ns: u64) -> StepsDue {
        let elapsed = now_ns.saturating_sub(self.start_ns) as f64;
        let target = (elapsed / self.step_ns).floor() as u64;
        let behind = target.saturating_sub(self.done);
        self.done = self.done.max(target);
        let run = behind.min(self.max_catch_up);
        StepsDue {
            run,
            dropped: behind - run,
        }
    }

    /// When the next step is due.
    pub fn next_deadline_ns(&self) -> u64 {
        self.start_ns + ((self.done + 1) as f64 * self.step_ns).ceil() as u64
    }
}

/// Publication ticks every `period_ns`; after a stall one tick, then the
/// grid restarts from now (no burst of late publications).
#[derive(Debug, Clone)]
pub struct PublishClock {
    period_ns: u64,
    next_ns: u64,
}

impl PublishClock {
    /// The first tick is at `start_ns`.
    pub fn new(period_ns: u64, start_ns: u64) -> Result<Self, ClockError> {
        if period_ns == 0 {
            return Err(ClockError::NotPositive {
                name: "publication period",
                value: 0.0,
            });
        }
        Ok(Self {
            period_ns,
            next_ns: start_ns,
        })
    }

    /// Whether a publication is due at `now_ns` (takes it if so).
    pub fn due(&mut self, now_ns: u64) -> bool {
        if now_ns < self.next_ns {
            return false;
        }
        self.next_ns += self.period_ns;
        if self.next_ns <= now_ns {
            self.next_ns = now_ns + self.period_ns;
        }
        true
    }

    pub fn next_deadline_ns(&self) -> u64 {
        self.next_ns
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    fn joints_go_to_the_real_robot_or_the_comparison() {
        use LabelRotation::*;
        assert_eq!(robot_index(None.as_u8(), None), Some(0));
        assert_eq!(robot_index(None.as_u8(), Forward), Some(0));
        assert_eq!(robot_index(Forward.as_u8(), Forward), Some(1));
        assert_eq!(robot_index(Backward.as_u8(), Backward), Some(1));
        // A rotation this run does not have, or none at all.
        assert_eq!(robot_index(Backward.as_u8(), Forward), Option::None);
        assert_eq!(robot_index(Forward.as_u8(), None), Option::None);
        assert_eq!(robot_index(9, Forward), Option::None);
        assert_eq!((robots_for(None), robots_for(Backward)), (1, 2));
    }

    #[test]
    fn physics_steps_follow_the_wall_clock() {
        // 4 ms steps from t = 1 s.
        let mut c = PhysicsClock::new(0.004, 10, 1_000_000_000).unwrap();
        assert_eq!(c.due(1_000_000_000).run, 0);
        assert_eq!(c.next_deadline_ns(), 1_004_000_000);
        assert_eq!(c.due(1_003_999_999).run, 0);
        assert_eq!(c.due(1_004_000_000), StepsDue { run: 1, dropped: 0 });
        // Asked again at the same time: nothing new.
        assert_eq!(c.due(1_004_000_000).run, 0);
        // 3 more steps' worth (and a bit): 3 steps.
        assert_eq!(c.due(1_017_000_000), StepsDue { run: 3, dropped: 0 });
        assert_eq!(c.next_deadline_ns(), 1_020_000_000);
        // Over a long run the count is exact: 1000 steps in 4 s.
        let mut d = PhysicsClock::new(1.0 / 240.0, 1_000_000, 0).unwrap();
        let mut total = 0;
        let mut t = 0;
        while t < 4_000_000_000 {
            t += 1_234_567;
            total += d.due(t.min(4_000_000_000)).run;
        }
        assert_eq!(total, 960);
    }

    #[test]
    fn a_stall_drops_the_excess_steps() {
        let mut c = PhysicsClock::new(0.004, 10, 0).unwrap();
        // 1 s stalled: 250 steps due, 10 run, 240 dropped.
        assert_eq!(
            c.due(1_000_000_000),
            StepsDue {
                run: 10,
                dropped: 240
            }
        );
        // And the grid goes on from there.
        assert_eq!(c.due(1_004_000_000), StepsDue { run: 1, dropped: 0 });
        assert!(PhysicsClock::new(0.0, 1, 0).is_err());
        assert!(PhysicsClock::new(f64::NAN, 1, 0).is_err());
    }

    #[test]
    fn publications_tick_once_per_period_and_restart_after_a_stall() {
        let mut p = PublishClock::new(10, 100).unwrap();
        assert!(!p.due(99));
        assert!(p.due(100));
        assert!(!p.due(105));
        assert!(p.due(112));
        // The grid is kept (next at 120, not 122).
        assert_eq!(p.next_deadline_ns(), 120);
        // A stall: one publication, then every period from now.
        assert!(p.due(500));
        assert!(!p.due(505));
        assert_eq!(p.next_deadline_ns(), 510);
        assert!(PublishClock::new(0, 0).is_err());
    }
}

/// The fall criterion for the real robot, which reports only its angles:
/// fallen while |gyro| ≥ `fall_angle_rad` (π/4, as in the simulation), a fall
/// counted each time it goes from upright to fallen.
#[derive(Debug, Clone, Copy)]
pub struct FallCounter {
    fall_angle_rad: f64,
    fallen: bool,
    falls: u64,
}

impl FallCounter {
    pub fn new(fall_angle_rad: f64) -> Self {
        Self {
            fall_angle_rad,
            fallen: false,
            falls: 0,
        }
    }

    /// Takes one gyro reading; returns (fallen now, falls so far).
    pub fn observe(&mut self, gyro_rad: f64) -> (bool, u64) {
        let fallen = gyro_rad.abs() >= self.fall_angle_rad;
        if fallen && !self.fallen {
            self.falls += 1;
        }
        self.fallen = fallen;
        (fallen, self.falls)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod fall_tests {
    use super::FallCounter;

    #[test]
    fn a_fall_is_counted_once_until_the_robot_is_upright_again() {
        let mut f = FallCounter::new(std::f64::consts::FRAC_PI_4);
        assert_eq!(f.observe(0.1), (false, 0));
        assert_eq!(f.observe(-0.8), (true, 1));
        assert_eq!(f.observe(-1.2), (true, 1));
        assert_eq!(f.observe(0.0), (false, 1));
        assert_eq!(f.observe(std::f64::consts::FRAC_PI_4), (true, 2));
    }
}
