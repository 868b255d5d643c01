//! The rapier2d world behind [`crate::World`]: ground, robots, servos, falls, respawn.
//!
//! Servo model (MG90-class position servo). Every physics step, for each joint, the
//! motor's target velocity is `clamp(SERVO_GAIN_PER_S · (target − angle), ±10.47 rad/s)`
//! and the motor's torque is limited to 0.1765 N·m (1.8 kg·cm). A rapier velocity
//! motor with a stiff velocity constraint ("acceleration based", damping factor
//! [`MOTOR_FACTOR`]) then drives the joint: far from the target the joint turns at the
//! servo's top speed unless the load needs more than its stall torque; near it the
//! speed falls in proportion to the error, so the joint settles on the target without
//! overshoot and holds it with up to the stall torque. robot.md's Box2D trick (run at
//! ±speed with the limits narrowed to [current, target]) is not used: the
//! proportional approach gives the same "top speed, then hold" behaviour without
//! moving the joint limits every step.

use rapier2d::prelude::*;

use crate::model::{
    self, Part, FEMUR, FOOT, FRICTION, GRAVITY, HIPS, HIP_ANCHOR_FEMUR_MM, HIP_ANCHOR_HIPS_MM,
    JOINT_LIMIT_RAD, KNEE_ANCHOR_FEMUR_MM, KNEE_ANCHOR_FOOT_MM, SERVO_SPEED_RAD_S,
    SERVO_TORQUE_NM,
};
use crate::{BipedState, Fall, Respawn, WorldSettings, FALL_ANGLE_RAD, PHYSICS_STEP_S};

/// Proportional gain of the servo's speed command (1/s): errors above
/// 10.47 / 60 ≈ 0.17 rad run at the top speed.
pub const SERVO_GAIN_PER_S: f64 = 60.0;
/// rapier solver iterations per step (its default is 4; a five-body chain standing on
/// torque-limited motors needs more to keep the joints tight).
pub const SOLVER_ITERATIONS: usize = 8;
/// Damping factor of the velocity motor (acceleration based): large, so the motor
/// reaches its target velocity within a step whenever the torque limit allows.
const MOTOR_FACTOR: f32 = 1.0e4;
/// rapier's length unit (m): the robot is ~0.15 m tall, so tolerances are scaled to
/// 0.1 m (allowed penetration 0.5 mm instead of 5 mm).
const LENGTH_UNIT_M: f32 = 0.1;

/// Body indices in [`Robot::bodies`].
const HIPS_BODY: usize = 0;
const FEMUR_L: usize = 1;
const FEMUR_R: usize = 2;
const FOOT_L: usize = 3;
const FOOT_R: usize = 4;
/// (parent, child) body of each joint, servo order.
const JOINT_BODIES: [(usize, usize); 4] = [
    (HIPS_BODY, FEMUR_L),
    (HIPS_BODY, FEMUR_R),
    (FEMUR_L, FOOT_L),
    (FEMUR_R, FOOT_R),
];

#[derive(Debug, Clone)]
struct Robot {
    bodies: [RigidBodyHandle; 5],
    joints: [ImpulseJointHandle; 4],
    /// Standing pose of each body (x, y, angle).
    start: [[f64; 3]; 5],
    /// What the caller asked for (clamped to the joint limits).
    targets: [f64; 4],
    /// What the servos followed in the latest step (targets, or the rescue's).
    applied: [f64; 4],
    fallen: bool,
    falls: u64,
    x_at_respawn: f64,
    respawned_at_step: u64,
    pid_integral: f64,
    pid_previous: Option<f64>,
}

pub(crate) struct Physics {
    world: PhysicsWorld,
    robots: Vec<Robot>,
    settings: WorldSettings,
    steps: u64,
    /// The hips' centre of mass in the hips' frame (m).
    hips_com: [f64; 2],
}

fn v(x: f64, y: f64) -> Vector {
    Vector::new(x as f32, y as f32)
}

fn wrap(a: f64) -> f64 {
    let a = a.rem_euclid(std::f64::consts::TAU);
    if a > std::f64::consts::PI {
        a - std::f64::consts::TAU
    } else {
        a
    }
}

impl Physics {
    pub(crate) fn new(settings: WorldSettings) -> Self {
        let mut world = PhysicsWorld::new();
        world.gravity = v(0.0, -GRAVITY);
        world.integration_parameters.dt = PHYSICS_STEP_S as f32;
        world.integration_parameters.length_unit = LENGTH_UNIT_M;
        world.integration_parameters.num_solver_iterations = SOLVER_ITERATIONS;
        // Ground: a fixed slab whose top is y = 0, long enough for any walk
        // (±500 m); group 1, colliding with everything.
        let ground = world.bodies.insert(RigidBodyBuilder::fixed());
        world.colliders.insert_with_parent(
            ColliderBuilder::cuboid(500.0, 0.5)
                .translation(v(0.0, -0.5))
                .friction(FRICTION as f32)
                .collision_groups(InteractionGroups::new(
                    Group::GROUP_1,
                    Group::ALL,
                    InteractionTestMode::And,
                )),
            ground,
            &mut world.bodies,
        );
        let robots = (0..settings.robots)
            .map(|i| build_robot(&mut world, i))
            .collect();
        let hips_com = model::centre_of_mass_m(&HIPS);
        let mut physics = Self {
            world,
            robots,
            settings,
            steps: 0,
            hips_com,
        };
        for i in 0..physics.robots.len() {
            physics.robots[i].x_at_respawn = physics.hip_position(i)[0];
        }
        physics
    }

    pub(crate) fn robots(&self) -> usize {
        self.robots.len()
    }

    pub(crate) fn time_s(&self) -> f64 {
        self.steps as f64 * PHYSICS_STEP_S
    }

    pub(crate) fn set_targets(&mut self, robot: usize, targets: [f64; 4]) {
        if let Some(r) = self.robots.get_mut(robot) {
            if targets.iter().all(|t| t.is_finite()) {
                r.targets = targets.map(|t| t.clamp(-JOINT_LIMIT_RAD, JOINT_LIMIT_RAD));
            }
        }
    }

    pub(crate) fn targets(&self, robot: usize) -> [f64; 4] {
        self.robots.get(robot).map_or([0.0; 4], |r| r.applied)
    }

    fn pose(&self, h: RigidBodyHandle) -> (f64, f64, f64) {
        match self.world.bodies.get(h) {
            Some(b) => {
                let t = b.translation();
                (f64::from(t.x), f64::from(t.y), f64::from(b.rotation().angle()))
            }
            None => (0.0, 0.0, 0.0),
        }
    }

    /// The hips' centre of mass (m, world).
    fn hip_position(&self, robot: usize) -> [f64; 2] {
        let (x, y, a) = self.pose(self.robots[robot].bodies[HIPS_BODY]);
        let [cx, cy] = self.hips_com;
        let (s, c) = a.sin_cos();
        [x + c * cx - s * cy, y + s * cx + c * cy]
    }

    fn gyro(&self, robot: usize) -> f64 {
        wrap(self.pose(self.robots[robot].bodies[HIPS_BODY]).2)
    }

    fn servo_angles(&self, robot: usize) -> [f64; 4] {
        let r = &self.robots[robot];
        JOINT_BODIES.map(|(p, c)| wrap(self.pose(r.bodies[c]).2 - self.pose(r.bodies[p]).2))
    }

    pub(crate) fn state(&self, robot: usize) -> BipedState {
        let Some(r) = self.robots.get(robot) else {
            return BipedState::default();
        };
        let [x, y] = self.hip_position(robot);
        BipedState {
            gyro_rad: self.gyro(robot),
            servo_rad: self.servo_angles(robot),
            x_m: x,
            y_m: y,
            distance_m: x - r.x_at_respawn,
            fallen: r.fallen,
            falls: r.falls,
            since_respawn_s: (self.steps - r.respawned_at_step) as f64 * PHYSICS_STEP_S,
        }
    }

    /// Puts every body of `robot` at `poses` (x, y, angle), at rest.
    fn place(&mut self, robot: usize, poses: [[f64; 3]; 5]) {
        let handles = self.robots[robot].bodies;
        for (h, [x, y, a]) in handles.into_iter().zip(poses) {
            if let Some(b) = self.world.bodies.get_mut(h) {
                b.set_position(Pose::new(v(x, y), a as f32), true);
                b.set_linvel(Vector::ZERO, true);
                b.set_angvel(0.0, true);
                b.reset_forces(true);
                b.reset_torques(true);
            }
        }
    }

    fn respawn(&mut self, robot: usize) {
        let start = self.robots[robot].start;
        self.place(robot, start);
        let x = self.hip_position(robot)[0];
        let steps = self.steps;
        let r = &mut self.robots[robot];
        r.fallen = false;
        r.x_at_respawn = x;
        r.respawned_at_step = steps;
        r.pid_integral = 0.0;
        r.pid_previous = None;
    }

    pub(crate) fn tilt(&mut self, robot: usize, angle_rad: f64) {
        if robot >= self.robots.len() || !angle_rad.is_finite() {
            return;
        }
        // Pivot on the soles' heel (leaning back) or toe (leaning forward), so the
        // rest of the robot turns away from the ground.
        let foot = self.pose(self.robots[robot].bodies[FOOT_L]);
        let sole = FOOT[2];
        let px = foot.0
            + if angle_rad >= 0.0 {
                sole.min_mm[0] * 1e-3
            } else {
                sole.max_mm[0] * 1e-3
            };
        let py = foot.1;
        let (s, c) = angle_rad.sin_cos();
        let handles = self.robots[robot].bodies;
        let poses = handles.map(|h| {
            let (x, y, a) = self.pose(h);
            let (dx, dy) = (x - px, y - py);
            [px + c * dx - s * dy, py + s * dx + c * dy, a + angle_rad]
        });
        self.place(robot, poses);
    }

    pub(crate) fn step(&mut self, mut on_fall: impl FnMut(Fall)) {
        // Respawns due from the previous step.
        match self.settings.respawn {
            Respawn::Each => {
                for i in 0..self.robots.len() {
                    if self.robots[i].fallen {
                        self.respawn(i);
                    }
                }
            }
            Respawn::Both => {
                if self.robots.iter().all(|r| r.fallen) {
                    for i in 0..self.robots.len() {
                        self.respawn(i);
                    }
                }
            }
        }
        // Servos.
        for i in 0..self.robots.len() {
            let angles = self.servo_angles(i);
            let mut applied = self.robots[i].targets;
            if let Some(pid) = self.settings.pid_rescue {
                let gyro = self.gyro(i);
                let r = &mut self.robots[i];
                if !r.fallen && gyro.abs() > pid.critical_rad {
                    // Error = gyro (we want 0). Turning both femurs by +gyro relative
                    // to the hips is what brings a tilted hips body back over feet
                    // that stay put, so the rescue adds the PID output to both hips.
                    r.pid_integral += gyro * PHYSICS_STEP_S;
                    let derivative = r
                        .pid_previous
                        .map_or(0.0, |p| (gyro - p) / PHYSICS_STEP_S);
                    let u = pid.kp * gyro + pid.ki * r.pid_integral + pid.kd * derivative;
                    r.pid_previous = Some(gyro);
                    if u.is_finite() {
                        applied[0] = (angles[0] + u).clamp(-JOINT_LIMIT_RAD, JOINT_LIMIT_RAD);
                        applied[1] = (angles[1] + u).clamp(-JOINT_LIMIT_RAD, JOINT_LIMIT_RAD);
                    }
                } else {
                    r.pid_integral = 0.0;
                    r.pid_previous = None;
                }
            }
            self.robots[i].applied = applied;
            let joints = self.robots[i].joints;
            for ((h, target), angle) in joints.into_iter().zip(applied).zip(angles) {
                let speed = (SERVO_GAIN_PER_S * (target - angle))
                    .clamp(-SERVO_SPEED_RAD_S, SERVO_SPEED_RAD_S);
                if let Some(j) = self.world.impulse_joints.get_mut(h, false) {
                    j.data
                        .set_motor_velocity(JointAxis::AngX, speed as f32, MOTOR_FACTOR);
                }
            }
        }
        self.world.step();
        self.steps += 1;
        // Falls.
        for i in 0..self.robots.len() {
            if self.robots[i].fallen || self.gyro(i).abs() < FALL_ANGLE_RAD {
                continue;
            }
            let s = self.state(i);
            let r = &mut self.robots[i];
            r.fallen = true;
            r.falls += 1;
            on_fall(Fall {
                robot: i,
                distance_m: s.distance_m,
                duration_s: s.since_respawn_s,
                t_s: self.steps as f64 * PHYSICS_STEP_S,
            });
        }
    }
}

fn body_with_parts(
    world: &mut PhysicsWorld,
    parts: &[Part],
    pose: [f64; 3],
    groups: InteractionGroups,
) -> RigidBodyHandle {
    let h = world.bodies.insert(
        RigidBodyBuilder::dynamic()
            .pose(Pose::new(v(pose[0], pose[1]), pose[2] as f32))
            .can_sleep(false),
    );
    for p in parts {
        let [hx, hy] = p.half_extents_m();
        let [cx, cy] = p.centre_m();
        world.colliders.insert_with_parent(
            ColliderBuilder::cuboid(hx as f32, hy as f32)
                .translation(v(cx, cy))
                .density((p.mass_kg() / p.area_m2()) as f32)
                .friction(FRICTION as f32)
                .collision_groups(groups),
            h,
            &mut world.bodies,
        );
    }
    h
}

fn build_robot(world: &mut PhysicsWorld, index: usize) -> Robot {
    // Robot i is in group i + 2 and collides only with the ground (group 1): not
    // with itself (both legs share the plane) and not with the other robots.
    let groups = InteractionGroups::new(
        Group::from_bits_truncate(1 << (index + 1)),
        Group::GROUP_1,
        InteractionTestMode::And,
    );
    let [foot, femur, hips] = model::standing_origins_m();
    let start = [
        [hips[0], hips[1], 0.0],
        [femur[0], femur[1], 0.0],
        [femur[0], femur[1], 0.0],
        [foot[0], foot[1], 0.0],
        [foot[0], foot[1], 0.0],
    ];
    let bodies = [
        body_with_parts(world, &HIPS, start[HIPS_BODY], groups),
        body_with_parts(world, &FEMUR, start[FEMUR_L], groups),
        body_with_parts(world, &FEMUR, start[FEMUR_R], groups),
        body_with_parts(world, &FOOT, start[FOOT_L], groups),
        body_with_parts(world, &FOOT, start[FOOT_R], groups),
    ];
    let anchors = [
        (HIP_ANCHOR_HIPS_MM, HIP_ANCHOR_FEMUR_MM),
        (HIP_ANCHOR_HIPS_MM, HIP_ANCHOR_FEMUR_MM),
        (KNEE_ANCHOR_FEMUR_MM, KNEE_ANCHOR_FOOT_MM),
        (KNEE_ANCHOR_FEMUR_MM, KNEE_ANCHOR_FOOT_MM),
    ];
    let joints = std::array::from_fn(|k| {
        let (p, c) = JOINT_BODIES[k];
        let (a1, a2) = anchors[k];
        let [a1x, a1y] = model::mm(a1);
        let [a2x, a2y] = model::mm(a2);
        let joint = RevoluteJointBuilder::new()
            .local_anchor1(v(a1x, a1y))
            .local_anchor2(v(a2x, a2y))
            .limits([-JOINT_LIMIT_RAD as f32, JOINT_LIMIT_RAD as f32])
            .motor_velocity(0.0, MOTOR_FACTOR)
            .motor_max_force(SERVO_TORQUE_NM as f32)
            .contacts_enabled(false);
        world
            .impulse_joints
            .insert(bodies[p], bodies[c], joint, true)
    });
    Robot {
        bodies,
        joints,
        start,
        targets: [0.0; 4],
        applied: [0.0; 4],
        fallen: false,
        falls: 0,
        x_at_respawn: 0.0,
        respawned_at_step: 0,
        pid_integral: 0.0,
        pid_previous: None,
    }
}
