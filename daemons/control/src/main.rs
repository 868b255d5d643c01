//! `hybrot-control`: measures each cycle's intervals (period LP→LP, LP→PD,
//! PY→PD: the dynamical invariants) and turns burst onsets into injection
//! commands by the configured policy:
//! - `none`: intervals only;
//! - `burst-triggered`: a pulse of I nA for D ms at each onset of one neuron
//!   (activity-dependent stimulation), optionally D' ms after the detection;
//! - `passthrough`: the loopback test; the injection stage follows the input
//!   itself, so this stage only reports intervals;
//! - `robot-rescue`: a hyperpolarising pulse when the robot tilts towards a
//!   fall. The stage subscribes `hybrot/robot/state` and feeds the real-label
//!   robot's states (rotation "none"; the rotated comparison robot never
//!   triggers) to [`RescueTrigger`]; its pulses go out at once as `Pulse`
//!   commands with no causing onset (`cause_onset_sample` = `NO_SAMPLE`) and the
//!   robot state's trace, so inject's safety limits apply to them as to any.
//!
//! A heartbeat command goes out every `heartbeat_ms` so the injection stage's
//! watchdog can tell a live controller from a dead one.
//!
//! A restarted control stage takes over the robots' invariant calibration
//! (saved after every cycle) and subscribes to events from now on: an event
//! published while it was down is not acted on late.
//!
//! With `[control.robot] enabled`, every onset also feeds the thesis's
//! invariant-driven robot ([`RobotDrive`]), and a second one fed rotated labels
//! when `label_rotation` is not "none", so both can be compared on one
//! recording. The loop steps their oscillators at `rate_hz` by waking at the next
//! step's deadline (no spinning), each step with the real time elapsed since the
//! previous one so the gait keeps wall-clock time despite wake-up jitter. The
//! step is capped at `MAX_DT_S` (0.1 s): after a longer stall (a VM pause) the
//! gait loses the excess time instead of taking an Euler step large enough to
//! destabilise it, and the step grid restarts from now rather than replaying
//! the missed steps.
//!
//! In a replay (`hybrot replay`) the stage runs on the sample clock instead
//! (there `robot-rescue` sends heartbeats only: a replay is open loop and has no
//! live robot whose fall a pulse could prevent):
//! an event acts at the time of its deciding sample, heartbeats, pulse delays
//! and robot steps at their own sample times, and the clock advances only as
//! far as the FSM's progress says every event has arrived
//! ([`hybrot_algo::timeline::catch_up`]). Its own progress goes to inject.

use hybrot_algo::intervals::CycleTracker;
use hybrot_algo::stimulation::{CommandScheduler, StepClock};
use hybrot_config::{Policy, Settings};
use hybrot_control::decide::Control;
use hybrot_control::rescue::Rescue;
use hybrot_control::robots::{robot_drives, RobotLoop};
use hybrot_ipc_schema::{
    service, BurstEvent, CycleIntervals, InjectionCommand, Progress, RobotState, Stage,
};
use hybrot_robot_control::oscillators::MAX_DT_S;
use hybrot_robot_control::rescue::RescueTrigger;
use hybrot_runtime::persist::StateFile;
use hybrot_runtime::{
    monotonic_ns, run_loop, Input, Next, Rate, SampleClock, StageInput, StageRuntime,
};

fn main() -> anyhow::Result<()> {
    let settings = hybrot_runtime::stage_settings()?;
    run(&settings)
}

fn run(settings: &Settings) -> anyhow::Result<()> {
    let mut rt = StageRuntime::start(Stage::Control, settings)?;
    let replay = hybrot_runtime::replay_clock();
    // Live the clock is monotonic; a replay's starts at its first sample.
    let start_ns = if replay.is_some() { 0 } else { monotonic_ns() };
    // Events published while this stage was down are not acted on late.
    let input =
        StageInput::every(rt.input_from_now::<BurstEvent>(service::FSM_EVENTS, Rate::Sparse)?);
    let trigger = match &settings.control.policy {
        Policy::BurstTriggered(bt) => Some(*bt),
        _ => None,
    };
    let drives = robot_drives(settings)?;
    let robot = if drives.is_empty() {
        None
    } else {
        Some(RobotLoop {
            drives,
            oscillators: rt.output(service::CONTROL_OSCILLATORS, Rate::Recorded)?,
            joints: rt.output(service::CONTROL_JOINTS, Rate::Recorded)?,
            clock: StepClock::new(settings.control.robot.step_period_ns(), MAX_DT_S, start_ns)?,
            seq: 0,
        })
    };
    let mut control = Control {
        tracker: CycleTracker::new(settings.pipeline.sample_rate_hz)?,
        trigger,
        scheduler: CommandScheduler::new(
            trigger,
            settings.control.heartbeat_ms * 1_000_000,
            64,
            start_ns,
        )?,
        robot,
        state: StateFile::new(rt.ipc().prefix(), Stage::Control, "robot"),
        intervals_out: rt.output::<CycleIntervals>(service::CONTROL_INTERVALS, Rate::Sparse)?,
        commands_out: rt.output::<InjectionCommand>(service::CONTROL_COMMANDS, Rate::Sparse)?,
        cause: (0, 0),
    };
    // The robots' calibration survives a restart of this stage.
    if let Some(r) = &mut control.robot {
        if control
            .state
            .take_over()
            .is_some_and(|saved| r.restore_state(&saved))
        {
            tracing::info!(
                "took over the robot calibration of the previous control stage ({} cycles)",
                r.drives.first().map_or(0, |d| d.cycles())
            );
        }
    }
    let mut rescue = match (&settings.control.policy, &replay) {
        (Policy::RobotRescue(r), None) => Some(Rescue {
            trigger: RescueTrigger::new(*r)?,
            // A state published while this stage was down is not acted on late.
            states: rt.input_from_now::<RobotState>(service::ROBOT_STATE, Rate::Recorded)?,
        }),
        (Policy::RobotRescue(_), Some(_)) => {
            tracing::warn!("robot-rescue in a replay: open loop, no live robot; heartbeats only");
            None
        }
        _ => None,
    };
    match replay {
        None => run_live(&mut rt, settings, &input, &mut control, rescue.as_mut())?,
        Some(clock) => run_replay(&mut rt, settings, &input, &mut control, clock)?,
    }
    rt.publish_health(monotonic_ns())?;
    Ok(())
}

fn run_live(
    rt: &mut StageRuntime,
    settings: &Settings,
    input: &StageInput<BurstEvent>,
    control: &mut Control,
    rescue: Option<&mut Rescue>,
) -> anyhow::Result<()> {
    let (mut trigger, states) = match rescue {
        Some(r) => (Some(&mut r.trigger), Some(&r.states)),
        None => (None, None),
    };
    let mut bells = vec![input.input().doorbell()];
    bells.extend(states.map(Input::doorbell));
    run_loop(settings.control.wait.into(), &bells, |_| {
        input.for_each_new(&mut rt.counters, |event, arrival, counters| {
            control.on_event(counters, event, arrival.recv_ns, arrival.recv_ns)
        })?;
        if let (Some(trigger), Some(states)) = (trigger.as_deref_mut(), states) {
            let now = monotonic_ns();
            Rescue::poll(
                trigger,
                states,
                &mut rt.counters,
                &mut control.scheduler,
                now,
            )?;
        }
        let now = monotonic_ns();
        let next = control.run_due(&mut rt.counters, now)?;
        let health = rt.health_tick(now)?;
        Ok(Next::WaitUntil(Some(health.min(next))))
    })
}

/// Replay: events act at their deciding sample's time, and the clock moves
/// only as far as the FSM's progress (every event up to it has arrived: the
/// FSM publishes its events before its progress).
fn run_replay(
    rt: &mut StageRuntime,
    settings: &Settings,
    input: &StageInput<BurstEvent>,
    control: &mut Control,
    clock: SampleClock,
) -> anyhow::Result<()> {
    let fsm_progress = rt.input::<Progress>(service::FSM_PROGRESS, Rate::Sparse)?;
    let mut progress_out = rt.output::<Progress>(service::CONTROL_PROGRESS, Rate::Sparse)?;
    let mut reached: u64 = 0;
    let mut sent: Option<u64> = None;
    run_loop(
        settings.control.wait.into(),
        &[input.input().doorbell(), fsm_progress.doorbell()],
        |_| {
            // Progress first: the events it vouches for are already queued.
            let mut upstream = None;
            while let Some(p) = fsm_progress.receive()? {
                upstream = Some(p.sample);
            }
            input.for_each_new(&mut rt.counters, |event, arrival, counters| {
                reached = reached.max(clock.time_of(event.decided_sample));
                control.catch_up(counters, reached)?;
                control.on_event(counters, event, reached, arrival.recv_ns)
            })?;
            if let Some(sample) = upstream {
                reached = reached.max(clock.time_of(sample));
                control.catch_up(&mut rt.counters, reached)?;
            }
            if sent != Some(reached) {
                progress_out.send(&Progress {
                    sample: clock.sample_at(reached),
                    t_ns: reached,
                })?;
                sent = Some(reached);
            }
            Ok(Next::WaitUntil(Some(rt.health_tick(monotonic_ns())?)))
        },
    )
}
