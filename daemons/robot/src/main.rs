//! `hybrot-robot`: the robot end of the loop, publishing every robot's state on
//! `/robot/state` (`hybrot/robot/state`).
//!
//! - `robot.kind = "sim"`: the simulated NeuroBip ([`hybrot_biped::World`]).
//!   Each `/control/joints` message sets the servo targets of the robot it names
//!   by its `rotation` (none → robot 0; `control.robot.label_rotation` → robot 1,
//!   in the same world when that is set). The physics runs fixed
//!   [`PHYSICS_STEP_S`] steps that keep up with the wall clock; after a stall of
//!   more than [`MAX_CATCH_UP_S`] the excess is dropped (the world loses that
//!   time, one missed deadline counted) rather than run in a burst. Every
//!   `1 / robot.publish_hz` one [`RobotState`] per robot goes out (source 0):
//!   its trace is that of the joint message the robot follows, with this stage's
//!   stamp (received, published) appended.
//! - `robot.kind = "udp"`: the real robot. Every `/fsm/events` event goes out
//!   as the 9-byte message ([`hybrot_robot_link::codec`]); the robot's 40-byte
//!   state datagrams, read without blocking in the same loop (polled every
//!   [`UDP_POLL_MS`] ms at most), are published as [`RobotState`] (source 1,
//!   rotation none; `x_m`, `y_m`, `distance_m` are NaN, which the real robot does
//!   not report; `fallen` / `falls` by the simulation's criterion on the gyro).
//!   A malformed or truncated datagram is counted in the health report's
//!   `drops` (the first one logged) and dropped.
//!
//! A restarted robot stage starts a fresh world (robots standing at the origin):
//! a simulated robot is not worth keeping across a crash, and the recording
//! shows the restart as a jump of `x_m` to 0.

use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};

use anyhow::Context;
use hybrot_biped::{PidRescue, Respawn, World, WorldSettings, FALL_ANGLE_RAD, PHYSICS_STEP_S};
use hybrot_config::{RobotKind, RobotUdp, Settings};
use hybrot_ipc_schema::{
    service, BurstEvent, JointTargets, LabelRotation, RobotState, Stage, TraceHeader, NO_SAMPLE,
};
use hybrot_robot_link::{codec, robot_index, robots_for, FallCounter, PhysicsClock, PublishClock};
use hybrot_runtime::{monotonic_ns, run_loop, Next, Rate, StageInput, StageRuntime, Waiting};

/// Longest stall the physics catches up on; beyond it the excess time is dropped.
const MAX_CATCH_UP_S: f64 = 0.25;
/// Longest the UDP link leaves the socket unread.
const UDP_POLL_MS: u64 = 2;
/// A datagram larger than this is truncated by the read, hence malformed.
const MAX_DATAGRAM: usize = 1500;

fn main() -> anyhow::Result<()> {
    let settings = hybrot_runtime::stage_settings()?;
    let mut rt = StageRuntime::start(Stage::Robot, &settings)?;
    match &settings.robot.kind {
        RobotKind::None => {
            anyhow::bail!(
                "robot.kind is \"none\" in {}: no robot to run",
                settings.file
            )
        }
        RobotKind::Sim => run_sim(&mut rt, &settings)?,
        RobotKind::Udp(udp) => run_udp(&mut rt, &settings, udp)?,
    }
    rt.publish_health(monotonic_ns())?;
    Ok(())
}

/// The joint message a simulated robot follows.
#[derive(Clone, Copy)]
struct Applied {
    trace: TraceHeader,
    seq: u64,
    recv_ns: u64,
}

fn run_sim(rt: &mut StageRuntime, settings: &Settings) -> anyhow::Result<()> {
    let comparison = settings.control.robot.label_rotation;
    let robots = robots_for(comparison);
    let rotations = [LabelRotation::None, comparison];
    let mut world = World::new(
        WorldSettings {
            robots,
            respawn: match settings.robot.respawn {
                hybrot_config::Respawn::Each => Respawn::Each,
                hybrot_config::Respawn::Both => Respawn::Both,
            },
            pid_rescue: settings.robot.pid_rescue.then(PidRescue::thesis),
        },
        settings.robot.seed,
    )?;
    let joints = StageInput::every(
        rt.input_from_now::<JointTargets>(service::CONTROL_JOINTS, Rate::Recorded)?,
    );
    let mut out = rt.output::<RobotState>(service::ROBOT_STATE, Rate::Recorded)?;
    let start = monotonic_ns();
    let mut physics = PhysicsClock::new(
        PHYSICS_STEP_S,
        (MAX_CATCH_UP_S / PHYSICS_STEP_S).round() as u64,
        start,
    )?;
    let mut publish = PublishClock::new(settings.robot.publish_period_ns(), start)?;
    let mut applied: Vec<Option<Applied>> = vec![None; robots];
    let mut seq = 0u64;
    let mut stalls = 0u64;
    tracing::info!(
        "simulated NeuroBip: {robots} robot(s), physics step {:.2} ms, /robot/state at {} Hz",
        PHYSICS_STEP_S * 1e3,
        settings.robot.publish_hz
    );
    run_loop(Waiting::Event, &[joints.input().doorbell()], |_| {
        joints.for_each_new(&mut rt.counters, |j, arrival, counters| {
            let Some(i) = robot_index(j.rotation, comparison) else {
                counters.drops += 1;
                return Ok(());
            };
            world.set_targets(
                i,
                [j.hip_left_rad, j.hip_right_rad, j.knee1_rad, j.knee2_rad],
            );
            applied[i] = Some(Applied {
                trace: j.trace,
                seq: j.seq,
                recv_ns: arrival.recv_ns,
            });
            counters.last_sample = j.trace.origin_sample;
            anyhow::Ok(())
        })?;
        let now = monotonic_ns();
        let due = physics.due(now);
        if due.dropped > 0 {
            rt.counters.missed_deadlines += 1;
            stalls += 1;
            if stalls == 1 || stalls.is_power_of_two() {
                tracing::warn!(
                    "the robot stage was stalled: {} physics steps ({:.0} ms) dropped ({stalls} stalls so far)",
                    due.dropped,
                    due.dropped as f64 * PHYSICS_STEP_S * 1e3
                );
            }
        }
        for _ in 0..due.run {
            world.step(|fall| {
                tracing::debug!(
                    "robot {} fell after {:.2} m in {:.1} s",
                    fall.robot,
                    fall.distance_m,
                    fall.duration_s
                );
            });
        }
        if publish.due(now) {
            for (i, rotation) in rotations.iter().take(robots).enumerate() {
                let s = world.state(i);
                let (mut trace, joint_seq, recv_ns) = match applied[i] {
                    Some(a) => (a.trace, a.seq, a.recv_ns),
                    None => (TraceHeader::new(0, 0), NO_SAMPLE, now),
                };
                trace.push_stamp(Stage::Robot, recv_ns, monotonic_ns());
                out.send(&RobotState {
                    trace,
                    seq,
                    t_ns: now,
                    joint_seq,
                    rotation: rotation.as_u8(),
                    fallen: u8::from(s.fallen),
                    source: 0,
                    _reserved: [0; 5],
                    falls: s.falls,
                    gyro_rad: s.gyro_rad,
                    servo_rad: s.servo_rad,
                    x_m: s.x_m,
                    y_m: s.y_m,
                    distance_m: s.distance_m,
                })?;
                rt.counters.messages_out += 1;
            }
            seq += 1;
        }
        let health = rt.health_tick(now)?;
        let next = physics
            .next_deadline_ns()
            .min(publish.next_deadline_ns())
            .min(health);
        Ok(Next::WaitUntil(Some(next)))
    })
}

/// The real robot's address, resolved once at start.
fn robot_address(udp: &RobotUdp) -> anyhow::Result<SocketAddr> {
    (udp.host.as_str(), udp.port)
        .to_socket_addrs()
        .with_context(|| format!("resolving robot.udp.address {}:{}", udp.host, udp.port))?
        .next()
        .with_context(|| format!("robot.udp.address {} has no address", udp.host))
}

fn run_udp(rt: &mut StageRuntime, settings: &Settings, udp: &RobotUdp) -> anyhow::Result<()> {
    let robot = robot_address(udp)?;
    let socket = UdpSocket::bind(("0.0.0.0", udp.listen_port)).with_context(|| {
        format!(
            "binding UDP port {} (robot.udp.listen_port)",
            udp.listen_port
        )
    })?;
    socket
        .set_nonblocking(true)
        .context("making the robot's socket non-blocking")?;
    let events =
        StageInput::every(rt.input_from_now::<BurstEvent>(service::FSM_EVENTS, Rate::Sparse)?);
    let mut out = rt.output::<RobotState>(service::ROBOT_STATE, Rate::Recorded)?;
    let rate = settings.pipeline.sample_rate_hz;
    let mut falls = FallCounter::new(FALL_ANGLE_RAD);
    // The newest event (its trace, when it arrived): what the robot acts on.
    let mut cause: Option<(TraceHeader, u64)> = None;
    let mut seq = 0u64;
    let (mut malformed, mut send_errors) = (0u64, 0u64);
    let mut buf = [0u8; MAX_DATAGRAM];
    tracing::info!(
        "real robot at {robot}: events out, state datagrams in on UDP port {}",
        udp.listen_port
    );
    run_loop(Waiting::Event, &[events.input().doorbell()], |_| {
        events.for_each_new(&mut rt.counters, |e, arrival, counters| {
            counters.last_sample = e.decided_sample;
            cause = Some((e.trace, arrival.recv_ns));
            let Some(bytes) = hybrot_algo::Label::from_u8(e.neuron).and_then(|n| {
                codec::encode_event(n, codec::detection_time_s(e.decided_sample, rate))
            }) else {
                return Ok(());
            };
            match socket.send_to(&bytes, robot) {
                Ok(_) => counters.messages_out += 1,
                Err(err) => {
                    counters.drops += 1;
                    send_errors += 1;
                    if send_errors == 1 {
                        tracing::warn!("sending an event to the robot at {robot}: {err}");
                    }
                }
            }
            anyhow::Ok(())
        })?;
        loop {
            let len = match socket.recv_from(&mut buf) {
                Ok((len, _)) => len,
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                // An ICMP error of an earlier send (port unreachable) and the like.
                Err(e) => {
                    tracing::debug!("robot socket: {e}");
                    break;
                }
            };
            rt.counters.messages_in += 1;
            let state = match codec::decode_state(&buf[..len]) {
                Ok(s) => s,
                Err(e) => {
                    rt.counters.drops += 1;
                    malformed += 1;
                    if malformed == 1 {
                        tracing::warn!("dropped a datagram from the robot: {e}");
                    }
                    continue;
                }
            };
            let (fallen, falls_so_far) = falls.observe(state.gyro_rad);
            let (mut trace, recv_ns) = cause.unwrap_or((TraceHeader::new(0, 0), monotonic_ns()));
            trace.push_stamp(Stage::Robot, recv_ns, monotonic_ns());
            out.send(&RobotState {
                trace,
                seq,
                t_ns: monotonic_ns(),
                joint_seq: NO_SAMPLE,
                rotation: LabelRotation::None.as_u8(),
                fallen: u8::from(fallen),
                source: 1,
                _reserved: [0; 5],
                falls: falls_so_far,
                gyro_rad: state.gyro_rad,
                servo_rad: state.servo_rad,
                x_m: f64::NAN,
                y_m: f64::NAN,
                distance_m: f64::NAN,
            })?;
            seq += 1;
            rt.counters.messages_out += 1;
        }
        let now = monotonic_ns();
        let health = rt.health_tick(now)?;
        Ok(Next::WaitUntil(Some(
            health.min(now + UDP_POLL_MS * 1_000_000),
        )))
    })
}
