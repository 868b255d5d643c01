//! The simulated NeuroBip biped (`../shared/reference/robot.md`): a 2-D rigid-body
//! world (rapier2d) holding one or more robots that do not collide with each other,
//! MG90-class position servos, the fall criterion (|hip angle| ≥ π/4) and respawn.
//!
//! Pure library code: targets in, fixed physics steps, state out; no clock, no I/O.
//! The same seed and the same targets give the same trajectory.
//!
//! API CONTRACT (agreed before the implementation; helpers code against it):
//! - [`World::new`], [`World::set_targets`], [`World::step`], [`World::state`].
//! - Servo order everywhere: [hip left, hip right, knee left, knee right]
//!   (= `JointTargets` hip_left, hip_right, knee1, knee2).

use thiserror::Error;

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
