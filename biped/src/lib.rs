//! The simulated NeuroBip biped (`../shared/reference/robot.md`): a 2-D rigid-body
//! world (rapier2d) holding one or more robots that do not collide with each other,
//! MG90-class position servos, the fall criterion (|hip angle| ≥ π/4) and respawn.
//!
//! Pure library code: targets in, fixed physics steps, state out; no clock, no I/O.
//! The same seed and the same targets give the same trajectory.
//!
//! - [`World`]: `new`, `set_targets`, `step`, `state`; servo order everywhere is
//!   [hip left, hip right, knee left, knee right] (= `JointTargets` hip_left,
//!   hip_right, knee1, knee2).
//! - [`walk`]: a gait's open-loop walk; [`ga`]: the thesis's genetic algorithm;
//!   [`experiment`]: the thesis's two-robot falls experiment, [`falls_table`]:
//!   its tables (ours beside the thesis's, as text and data); [`model`]: the
//!   morphology in SI units.
//!
//! One robot standing a simulated second, then pushed past the fall angle:
//!
//! ```
//! use hybrot_biped::{Respawn, World, WorldSettings, PHYSICS_STEP_S};
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let settings = WorldSettings { robots: 1, respawn: Respawn::Each, pid_rescue: None };
//! let mut world = World::new(settings, 7)?;
//! world.set_targets(0, [0.0; 4]); // every servo straight
//! let mut falls = Vec::new();
//! for _ in 0..240 {
//!     world.step(|f| falls.push(f));
//! }
//! assert!((world.time_s() - 240.0 * PHYSICS_STEP_S).abs() < 1e-9);
//! assert!(falls.is_empty() && world.state(0).gyro_rad.abs() < 0.01);
//!
//! world.tilt(0, 0.5); // lean back 0.5 rad
//! for _ in 0..720 {
//!     world.step(|f| falls.push(f));
//! }
//! assert_eq!(falls.len(), 1); // fell once, then respawned upright
//! assert_eq!((falls[0].robot, world.state(0).falls), (0, 1));
//! # Ok(())
//! # }
//! ```

use thiserror::Error;

pub mod experiment;
pub mod falls_table;
pub mod ga;
pub mod model;
mod physics;
pub mod walk;

pub use physics::{SERVO_GAIN_PER_S, SOLVER_ITERATIONS};

/// Length of one physics step (s). Fixed: the trajectory depends only on the seed
/// and the targets, never on the caller's clock.
pub const PHYSICS_STEP_S: f64 = 1.0 / 240.0;

/// |hip body angle| at or beyond which a robot has fallen (π/4, robot.md).
pub const FALL_ANGLE_RAD: f64 = std::f64::consts::FRAC_PI_4;

#[derive(Debug, Error)]
pub enum BipedError {
    #[error("invalid biped setting {name}: {reason}")]
    Invalid { name: &'static str, reason: String },
}

/// When fallen robots are put back on their feet (the thesis's two experiments).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
pub enum Respawn {
    /// Each robot as soon as it falls (experiment 2).
    #[default]
    Each,
    /// All robots once every one has fallen (experiment 1).
    Both,
}

/// The thesis's PID rescue: beyond `critical_rad` of hip angle the hip servos
/// follow a PID on the hip angle instead of the oscillators.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PidRescue {
    pub critical_rad: f64,
    pub kp: f64,
    pub ki: f64,
    pub kd: f64,
}

impl PidRescue {
    /// Critical angle 45°, gains 2, 0.5, 0.2 (thesis algorithm 2.1).
    pub fn thesis() -> Self {
        Self {
            critical_rad: std::f64::consts::FRAC_PI_4,
            kp: 2.0,
            ki: 0.5,
            kd: 0.2,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorldSettings {
    /// Robots in the world (1..=8), side by side, not colliding with each other.
    pub robots: usize,
    pub respawn: Respawn,
    /// `None` = off (the thesis's experiments).
    pub pid_rescue: Option<PidRescue>,
}

/// One robot after a step. Angles in radians, lengths in metres.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BipedState {
    /// The hip body's angle to the vertical (the gyro), signed.
    pub gyro_rad: f64,
    /// The four servo (joint) angles, servo order.
    pub servo_rad: [f64; 4],
    /// Hip position (world frame; x forward, y up).
    pub x_m: f64,
    pub y_m: f64,
    /// Walked forward since the last respawn (x now − x at respawn).
    pub distance_m: f64,
    /// True from the step it fell until it is respawned.
    pub fallen: bool,
    /// Falls so far.
    pub falls: u64,
    /// Simulated time since the last respawn (s).
    pub since_respawn_s: f64,
}

/// One fall, reported by [`World::step`] on the step it happened.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fall {
    pub robot: usize,
    /// Distance walked from the respawn to the fall (m).
    pub distance_m: f64,
    /// Time from the respawn to the fall (s).
    pub duration_s: f64,
    /// World time of the fall (s).
    pub t_s: f64,
}

/// The world: ground and robots.
pub struct World {
    inner: physics::Physics,
}

impl std::fmt::Debug for World {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("World")
            .field("robots", &self.robots())
            .field("time_s", &self.time_s())
            .finish_non_exhaustive()
    }
}

/// Most robots one world holds (one collision group each, plus the ground's).
pub const MAX_ROBOTS: usize = 8;

impl World {
    /// A world with `settings.robots` robots standing upright at rest.
    /// `seed` fixes every random choice (none may depend on anything else).
    /// The physics makes no random choice today: every robot starts in the same
    /// upright pose, so the trajectory depends on the targets alone and `seed` is
    /// kept for the contract.
    pub fn new(settings: WorldSettings, seed: u64) -> Result<Self, BipedError> {
        let _ = seed;
        if !(1..=MAX_ROBOTS).contains(&settings.robots) {
            return Err(BipedError::Invalid {
                name: "robots",
                reason: format!("{} must be in 1..={MAX_ROBOTS}", settings.robots),
            });
        }
        if let Some(p) = settings.pid_rescue {
            let ok = [p.critical_rad, p.kp, p.ki, p.kd]
                .iter()
                .all(|v| v.is_finite())
                && p.critical_rad >= 0.0;
            if !ok {
                return Err(BipedError::Invalid {
                    name: "pid_rescue",
                    reason: format!("{p:?}: gains must be finite, critical angle finite and >= 0"),
                });
            }
        }
        Ok(Self {
            inner: physics::Physics::new(settings),
        })
    }

    pub fn robots(&self) -> usize {
        self.inner.robots()
    }

    /// The servo targets (rad, servo order) robot `robot` follows from the next
    /// step on; an out-of-range robot or a non-finite target is ignored.
    /// Targets beyond the joint limits (±π/2) are clamped to them.
    pub fn set_targets(&mut self, robot: usize, targets: [f64; 4]) {
        self.inner.set_targets(robot, targets);
    }

    /// One physics step of [`PHYSICS_STEP_S`]: servos, physics, fall detection,
    /// respawn as the settings say. `on_fall` is called once per fall.
    ///
    /// A robot that fell is reported `fallen` after the step it fell in; the respawn
    /// it is due (at once for [`Respawn::Each`], once every robot has fallen for
    /// [`Respawn::Both`]) happens at the start of the next step, so every fall is
    /// visible in [`World::state`] for at least one step.
    pub fn step(&mut self, on_fall: impl FnMut(Fall)) {
        self.inner.step(on_fall);
    }

    /// Robot `robot`'s state; an out-of-range robot gives the default state.
    pub fn state(&self, robot: usize) -> BipedState {
        self.inner.state(robot)
    }

    /// Simulated time since the world was made (s).
    pub fn time_s(&self) -> f64 {
        self.inner.time_s()
    }

    /// The servo targets robot `robot` follows now (after clamping, and after the
    /// PID rescue replaced the hips' when it acts); zeros for an out-of-range robot.
    pub fn targets(&self, robot: usize) -> [f64; 4] {
        self.inner.targets(robot)
    }

    /// Tilts robot `robot` rigidly about its soles' front edge by `angle_rad`
    /// (positive = counter-clockwise = leaning backwards, towards −x), at rest. For
    /// tests and experiments that need a robot pushed off balance.
    pub fn tilt(&mut self, robot: usize, angle_rad: f64) {
        self.inner.tilt(robot, angle_rad);
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use hybrot_robot_control::oscillators::{CoupledOscillators, Gait};

    fn world(robots: usize, respawn: Respawn, pid_rescue: Option<PidRescue>) -> World {
        World::new(
            WorldSettings {
                robots,
                respawn,
                pid_rescue,
            },
            7,
        )
        .unwrap()
    }

    fn steps(s: f64) -> usize {
        (s / PHYSICS_STEP_S).round() as usize
    }

    #[test]
    fn settings_are_checked() {
        for robots in [0, MAX_ROBOTS + 1] {
            let s = WorldSettings {
                robots,
                respawn: Respawn::Each,
                pid_rescue: None,
            };
            assert!(World::new(s, 0).is_err());
        }
        let s = WorldSettings {
            robots: 1,
            respawn: Respawn::Each,
            pid_rescue: Some(PidRescue {
                kp: f64::NAN,
                ..PidRescue::thesis()
            }),
        };
        assert!(World::new(s, 0).is_err());
        assert_eq!(world(MAX_ROBOTS, Respawn::Both, None).robots(), MAX_ROBOTS);
    }

    #[test]
    fn stands_ten_seconds_with_zero_targets() {
        let mut w = world(1, Respawn::Each, None);
        let start = w.state(0);
        assert!(
            (start.y_m - 0.1376).abs() < 0.001,
            "hip height {}",
            start.y_m
        );
        let mut falls = 0;
        for _ in 0..steps(10.0) {
            w.step(|_| falls += 1);
            let s = w.state(0);
            assert!(s.gyro_rad.abs() < 0.01, "gyro {}", s.gyro_rad);
        }
        let s = w.state(0);
        assert_eq!((falls, s.falls, s.fallen), (0, 0, false));
        assert!(s.distance_m.abs() < 0.002, "crept {} m", s.distance_m);
        assert!((w.time_s() - 10.0).abs() < 1e-9);
        assert!((s.since_respawn_s - 10.0).abs() < 1e-9);
    }

    #[test]
    fn servo_reaches_its_target_no_faster_than_its_speed() {
        let target = 0.3;
        let mut w = world(1, Respawn::Each, None);
        for _ in 0..steps(0.5) {
            w.step(|_| {});
        }
        w.set_targets(0, [0.0, 0.0, target, target]);
        let mut previous = w.state(0).servo_rad[2];
        let mut max_speed: f64 = 0.0;
        let mut reached = None;
        for k in 1..=steps(1.0) {
            w.step(|_| {});
            let a = w.state(0).servo_rad[2];
            max_speed = max_speed.max((a - previous).abs() / PHYSICS_STEP_S);
            previous = a;
            if reached.is_none() && (a - target).abs() < 0.02 {
                reached = Some(k as f64 * PHYSICS_STEP_S);
            }
        }
        let reached = reached.expect("knee never reached its target");
        assert!(
            max_speed <= model::SERVO_SPEED_RAD_S * 1.05,
            "knee turned at {max_speed} rad/s"
        );
        assert!(
            reached >= (target - 0.02) / model::SERVO_SPEED_RAD_S,
            "{reached} s"
        );
        assert!(reached < 0.3, "took {reached} s");
        let a = w.state(0).servo_rad[2];
        assert!((a - target).abs() < 0.02, "knee holds {a}");
    }

    #[test]
    fn targets_are_clamped_and_bad_ones_ignored() {
        let mut w = world(1, Respawn::Each, None);
        w.set_targets(0, [3.0, -3.0, 0.1, 0.2]);
        w.step(|_| {});
        let lim = model::JOINT_LIMIT_RAD;
        assert_eq!(w.targets(0), [lim, -lim, 0.1, 0.2]);
        w.set_targets(0, [0.0, f64::NAN, 0.0, 0.0]);
        w.set_targets(5, [0.0; 4]);
        w.step(|_| {});
        assert_eq!(w.targets(0), [lim, -lim, 0.1, 0.2]);
        assert_eq!(w.state(5), BipedState::default());
    }

    /// Steps until robot `robot` falls (at most `seconds`); the fall and the step count.
    fn until_fall(w: &mut World, robot: usize, seconds: f64) -> (Fall, usize) {
        for k in 1..=steps(seconds) {
            let mut fall = None;
            w.step(|f| {
                assert!(fall.is_none(), "two falls in one step");
                fall = Some(f);
            });
            if let Some(f) = fall {
                assert_eq!(f.robot, robot);
                return (f, k);
            }
        }
        panic!("robot {robot} did not fall in {seconds} s");
    }

    #[test]
    fn tipped_robot_falls_and_each_respawns_it_upright() {
        let mut w = world(1, Respawn::Each, None);
        w.tilt(0, 0.5);
        let g = w.state(0).gyro_rad;
        assert!((g - 0.5).abs() < 1e-6, "tilted to {g}");
        let (fall, k) = until_fall(&mut w, 0, 3.0);
        let s = w.state(0);
        assert!(s.fallen && s.falls == 1);
        assert!(s.gyro_rad.abs() >= FALL_ANGLE_RAD);
        assert!((fall.duration_s - k as f64 * PHYSICS_STEP_S).abs() < 1e-9);
        assert_eq!(fall.t_s, w.time_s());
        // Leaning back, it fell towards −x.
        assert!(fall.distance_m < 0.0, "{fall:?}");
        w.step(|_| panic!("fell again at once"));
        let s = w.state(0);
        assert!(!s.fallen && s.falls == 1);
        assert!(s.gyro_rad.abs() < 0.01, "respawned at {}", s.gyro_rad);
        assert!(s.distance_m.abs() < 1e-3, "distance {}", s.distance_m);
        assert!((s.since_respawn_s - PHYSICS_STEP_S).abs() < 1e-12);
        // And it stands again.
        for _ in 0..steps(2.0) {
            w.step(|_| panic!("fell after the respawn"));
        }
    }

    #[test]
    fn forward_tilt_falls_forward() {
        let mut w = world(1, Respawn::Each, None);
        w.tilt(0, -0.6);
        let (fall, _) = until_fall(&mut w, 0, 3.0);
        assert!(fall.distance_m > 0.0, "{fall:?}");
        assert!(w.state(0).gyro_rad <= -FALL_ANGLE_RAD);
    }

    #[test]
    fn both_waits_until_every_robot_has_fallen() {
        let mut w = world(2, Respawn::Both, None);
        w.tilt(0, 0.5);
        until_fall(&mut w, 0, 3.0);
        for _ in 0..steps(2.0) {
            w.step(|f| panic!("unexpected {f:?}"));
            assert!(w.state(0).fallen && !w.state(1).fallen);
        }
        assert_eq!((w.state(0).falls, w.state(1).falls), (1, 0));
        w.tilt(1, -0.6);
        until_fall(&mut w, 1, 3.0);
        assert!(w.state(0).fallen && w.state(1).fallen);
        w.step(|f| panic!("unexpected {f:?}"));
        for r in 0..2 {
            let s = w.state(r);
            assert!(
                !s.fallen && s.falls == 1 && s.gyro_rad.abs() < 0.01,
                "{s:?}"
            );
            assert!(s.distance_m.abs() < 1e-3);
        }
    }

    #[test]
    fn robots_do_not_collide() {
        // Robot 1 falls backwards through the space robot 0 stands in; robot 0 must
        // behave as if it were alone.
        let mut two = world(2, Respawn::Both, None);
        let mut one = world(1, Respawn::Both, None);
        two.tilt(1, 0.5);
        let mut fell = false;
        for _ in 0..steps(3.0) {
            two.step(|f| {
                assert_eq!(f.robot, 1);
                fell = true;
            });
            one.step(|_| panic!("the lone robot fell"));
            let (a, b) = (two.state(0), one.state(0));
            assert!((a.x_m - b.x_m).abs() < 1e-6 && (a.gyro_rad - b.gyro_rad).abs() < 1e-6);
        }
        assert!(fell && !two.state(0).fallen);
    }

    #[test]
    fn same_seed_and_targets_give_identical_states() {
        let run = || {
            let mut w = world(2, Respawn::Each, None);
            let mut osc = CoupledOscillators::new(Gait::kinematic_seed()).unwrap();
            let mut out = Vec::new();
            for k in 0..3000 {
                if k % 2 == 0 {
                    let j = osc.step(2.0 * PHYSICS_STEP_S);
                    w.set_targets(0, walk::targets(&j));
                    w.set_targets(1, [j.hip_right, j.hip_left, -j.knee1, j.knee2]);
                }
                w.step(|_| {});
                out.push((w.state(0), w.state(1)));
            }
            out
        };
        let (a, b) = (run(), run());
        assert!(a == b, "trajectories differ");
        // Bit for bit, not only within f64 ==.
        let bits = |v: &[(BipedState, BipedState)]| {
            v.iter()
                .flat_map(|(s, t)| [s.x_m.to_bits(), s.gyro_rad.to_bits(), t.x_m.to_bits()])
                .collect::<Vec<_>>()
        };
        assert_eq!(bits(&a), bits(&b));
        // The robots did move.
        assert!(a.last().unwrap().0.servo_rad != a[0].0.servo_rad);
    }

    #[test]
    fn pid_rescue_acts_beyond_its_critical_angle_only() {
        let rescue = PidRescue {
            critical_rad: 0.2,
            ..PidRescue::thesis()
        };
        let mut with = world(1, Respawn::Each, Some(rescue));
        let mut without = world(1, Respawn::Each, None);
        // Upright: the rescue leaves the targets alone.
        with.set_targets(0, [0.1, -0.1, 0.0, 0.0]);
        with.step(|_| {});
        assert_eq!(with.targets(0), [0.1, -0.1, 0.0, 0.0]);
        with.set_targets(0, [0.0; 4]);
        for w in [&mut with, &mut without] {
            w.tilt(0, 0.5);
        }
        with.step(|_| {});
        let t = with.targets(0);
        assert!(t[0] > 0.5 && t[1] > 0.5, "rescue targets {t:?}");
        assert_eq!(&t[2..], &[0.0, 0.0]);
        // Tilted back 0.5 rad the robot falls on its own; the rescue (beyond 0.2 rad)
        // drives both hips and changes what happens.
        let (f_without, _) = until_fall(&mut without, 0, 3.0);
        let mut rescued_fall = None;
        for _ in 0..steps(3.0) {
            with.step(|f| rescued_fall = Some(f));
        }
        assert!(rescued_fall != Some(f_without));
        // With the thesis's critical angle (= the fall angle) the rescue never gets
        // a step to act: the trajectory is the one without it, bit for bit.
        let mut thesis = world(1, Respawn::Each, Some(PidRescue::thesis()));
        let mut plain = world(1, Respawn::Each, None);
        thesis.tilt(0, 0.5);
        plain.tilt(0, 0.5);
        let (mut a, mut b) = (0, 0);
        for _ in 0..steps(3.0) {
            thesis.step(|_| a += 1);
            plain.step(|_| b += 1);
            assert_eq!(thesis.state(0), plain.state(0));
            assert_eq!(thesis.targets(0), [0.0; 4]);
        }
        assert_eq!((a, b), (1, 1));
    }
}
