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
use hybrot_algo::invariants::LabelRotation;
use hybrot_algo::oscillators::MAX_DT_S;
use hybrot_algo::rescue::RescueTrigger;
use hybrot_algo::robot::RobotDrive;
use hybrot_algo::stimulation::{BurstTrigger, CommandScheduler, Due, StepClock};
use hybrot_algo::timeline::catch_up;
use hybrot_algo::Label;
use hybrot_config::{Policy, Settings};
use hybrot_ipc_schema::{
    service, BurstEvent, CommandKind, CycleIntervals, InjectionCommand, JointTargets,
    OscillatorStates, Progress, RobotState, Stage, TraceHeader, NO_SAMPLE,
};
use hybrot_runtime::persist::StateFile;
use hybrot_runtime::{
    monotonic_ns, run_loop, Input, Next, Output, Rate, SampleClock, StageRuntime,
};

fn main() -> anyhow::Result<()> {
    let settings = hybrot_runtime::stage_settings()?;
    run(&settings)
}

/// The robots of this run: none, the real one, or the real one and the
/// rotated-label comparison.
fn robot_drives(settings: &Settings) -> anyhow::Result<Vec<RobotDrive>> {
    let r = &settings.control.robot;
    if !r.enabled {
        return Ok(Vec::new());
    }
    let gait = r.gait;
    let mut rotations = vec![LabelRotation::None];
    if r.label_rotation != LabelRotation::None {
        rotations.push(r.label_rotation);
    }
    rotations
        .into_iter()
        .map(|rotation| {
            Ok(RobotDrive::new(
                gait,
                r.calibration_cycles as usize,
                rotation,
                settings.pipeline.sample_rate_hz,
            )?)
        })
        .collect()
}

/// The robot's publishers and step clock.
struct RobotLoop {
    drives: Vec<RobotDrive>,
    oscillators: Output<OscillatorStates>,
    joints: Output<JointTargets>,
    clock: StepClock,
    seq: u64,
}

impl RobotLoop {
    /// Feeds an onset to every drive; true when one closed a cycle (its state
    /// then changed and is worth saving).
    fn push_onset(&mut self, neuron: Label, onset_sample: u64) -> bool {
        let mut closed = false;
        for drive in &mut self.drives {
            closed |= drive.push_onset(neuron, onset_sample).is_some();
        }
        closed
    }

    /// Every drive's state, one `[rotation]` section each.
    fn state_text(&self) -> String {
        self.drives
            .iter()
            .map(|d| format!("[{}]\n{}", d.rotation(), d.state_text()))
            .collect()
    }

    /// Takes over what [`RobotLoop::state_text`] saved; true when every drive
    /// found its section and took it.
    fn restore_state(&mut self, text: &str) -> bool {
        let mut all = true;
        for drive in &mut self.drives {
            let header = format!("[{}]", drive.rotation());
            let section = text
                .split_inclusive('\n')
                .skip_while(|l| l.trim_end() != header)
                .skip(1)
                .take_while(|l| !l.starts_with('['))
                .collect::<String>();
            all &= drive.restore_state(&section);
        }
        all
    }

    /// Steps and publishes if a step is due; returns the next deadline.
    /// `cause` is the newest event (decided sample, its acquisition time).
    fn tick(&mut self, rt: &mut StageRuntime, now: u64, cause: (u64, u64)) -> anyhow::Result<u64> {
        let Some(step) = self.clock.due(now) else {
            return Ok(self.clock.next_deadline());
        };
        if step.late {
            rt.counters.missed_deadlines += 1;
        }
        let dt_s = step.dt_s;
        for drive in &mut self.drives {
            let rotation = drive.rotation().as_u8();
            let j = drive.step(dt_s);
            let (frequency_multiple, amplitude_multiples) = drive.multiples();
            let state = drive.state();
            let mut trace = TraceHeader::new(cause.0, cause.1);
            trace.push_stamp(Stage::Control, step.scheduled_ns, monotonic_ns());
            let calibrated = u8::from(drive.is_calibrated());
            self.oscillators.send(&OscillatorStates {
                trace,
                seq: self.seq,
                t_ns: now,
                dt_s,
                cycles: drive.cycles(),
                rotation,
                calibrated,
                _reserved: [0; 6],
                frequency_multiple,
                amplitude_multiples,
                phase_rad: state.map(|s| s.phase_rad),
                r: state.map(|s| s.r),
                x: state.map(|s| s.x),
                theta: state.map(|s| s.theta),
            })?;
            self.joints.send(&JointTargets {
                trace,
                seq: self.seq,
                t_ns: now,
                rotation,
                calibrated,
                _reserved: [0; 6],
                hip_left_rad: j.hip_left,
                hip_right_rad: j.hip_right,
                knee1_rad: j.knee1,
                knee2_rad: j.knee2,
            })?;
            rt.counters.messages_out += 2;
        }
        self.seq += 1;
        Ok(self.clock.next_deadline())
    }
}

/// What caused a pulse, for its command: an onset (the event, when it was
/// received) or a robot state (its trace, when it was received).
#[derive(Debug, Clone, Copy)]
enum Cause {
    Onset(BurstEvent, u64),
    Robot(TraceHeader, u64),
}

/// `robot-rescue`: the robot's states in, pulses into the scheduler.
struct Rescue {
    trigger: RescueTrigger,
    states: Input<RobotState>,
}

impl Rescue {
    /// Every state received so far, acted on at `now`: the real-label robot's
    /// feed the trigger, whose pulses are queued for now.
    fn poll(
        trigger: &mut RescueTrigger,
        states: &Input<RobotState>,
        rt: &mut StageRuntime,
        scheduler: &mut CommandScheduler<Cause>,
        now: u64,
    ) -> anyhow::Result<()> {
        while let Some(state) = states.receive()? {
            rt.counters.messages_in += 1;
            if state.rotation != LabelRotation::None.as_u8() {
                continue;
            }
            let Some(pulse) = trigger.update(state.gyro_rad, state.fallen != 0, now) else {
                continue;
            };
            tracing::info!(
                "robot tilted to {:.1}° (robot step {}): rescue pulse of {} nA for {} ms",
                state.gyro_rad.to_degrees(),
                state.seq,
                pulse.current_na,
                pulse.duration_ns / 1_000_000
            );
            if !scheduler.pulse_now(
                pulse.current_na,
                pulse.duration_ns,
                now,
                Cause::Robot(state.trace, now),
            ) {
                rt.counters.drops += 1;
                tracing::warn!("too many pulses pending; a rescue pulse dropped");
            }
        }
        Ok(())
    }
}

/// Everything the stage decides with, apart from the runtime: the interval
/// tracker, the command scheduler and the robots. Its methods take the time
/// from the caller (monotonic live, sample time in a replay).
struct Control {
    tracker: CycleTracker,
    trigger: Option<BurstTrigger>,
    scheduler: CommandScheduler<Cause>,
    robot: Option<RobotLoop>,
    state: StateFile,
    intervals_out: Output<CycleIntervals>,
    commands_out: Output<InjectionCommand>,
    /// The newest event (decided sample, its acquisition time).
    cause: (u64, u64),
}

impl Control {
    /// One accepted onset, acted on at `now` (the stage's clock), received at
    /// `recv_ns` (monotonic, for the trace).
    fn on_event(
        &mut self,
        rt: &mut StageRuntime,
        event: &BurstEvent,
        now: u64,
        recv_ns: u64,
    ) -> anyhow::Result<()> {
        rt.counters.messages_in += 1;
        rt.counters.last_sample = event.decided_sample;
        let Some(neuron) = Label::from_u8(event.neuron) else {
            return Ok(());
        };
        self.cause = (event.decided_sample, event.t_acq_ns);
        if let Some(r) = &mut self.robot {
            if r.push_onset(neuron, event.onset_sample) {
                self.state.save_or_warn(&r.state_text());
            }
        }
        if let Some(cycle) = self.tracker.push(neuron, event.onset_sample) {
            let mut trace = event.trace;
            trace.push_stamp(Stage::Control, recv_ns, monotonic_ns());
            self.intervals_out.send(&CycleIntervals {
                trace,
                cycle_onset_sample: cycle.lp_onset,
                py_onset_sample: cycle.py_onset,
                pd_onset_sample: cycle.pd_onset,
                next_lp_onset_sample: cycle.next_lp_onset,
                period_s: cycle.period_s,
                lp_pd_s: cycle.lp_pd_s,
                py_pd_s: cycle.py_pd_s,
            })?;
            rt.counters.messages_out += 1;
        }
        if !self
            .scheduler
            .on_onset(neuron, now, Cause::Onset(*event, recv_ns))
            && self.trigger.is_some_and(|t| t.neuron == neuron)
        {
            rt.counters.drops += 1;
            tracing::warn!("too many pulses pending their delay; one dropped");
        }
        Ok(())
    }

    /// The commands due at `now`, then a robot step if one is due; returns the
    /// next deadline.
    fn run_due(&mut self, rt: &mut StageRuntime, now: u64) -> anyhow::Result<u64> {
        let mut sent = Ok(());
        let last_sample = rt.counters.last_sample;
        let (commands_out, pulses) = (&mut self.commands_out, &mut rt.counters.messages_out);
        self.scheduler.due(now, |due| {
            let command = command_of(due, last_sample, now);
            if command.kind == CommandKind::Pulse as u8 {
                *pulses += 1;
            }
            if sent.is_ok() {
                sent = commands_out.send(&command);
            }
        });
        sent?;
        let mut next = self.scheduler.next_deadline();
        if let Some(r) = &mut self.robot {
            next = next.min(r.tick(rt, now, self.cause)?);
        }
        Ok(next)
    }

    fn next_deadline(&self) -> u64 {
        let next = self.scheduler.next_deadline();
        self.robot
            .as_ref()
            .map_or(next, |r| next.min(r.clock.next_deadline()))
    }

    /// Replay: runs every deadline up to `t` at its own time.
    fn catch_up(&mut self, rt: &mut StageRuntime, t: u64) -> anyhow::Result<()> {
        catch_up(
            self,
            t,
            |c| Some(c.next_deadline()),
            |c, due| c.run_due(rt, due).map(|_| ()),
        )?;
        Ok(())
    }
}

/// The injection command for a due pulse or heartbeat issued at `now`.
fn command_of(due: Due<Cause>, last_sample: u64, now: u64) -> InjectionCommand {
    match due {
        Due::Pulse {
            seq,
            current_na,
            duration_ns,
            context,
        } => {
            let (mut trace, recv_ns, cause_onset_sample, t_acq_onset_ns) = match context {
                Cause::Onset(event, recv_ns) => (
                    event.trace,
                    recv_ns,
                    event.onset_sample,
                    event.t_acq_onset_ns,
                ),
                Cause::Robot(trace, recv_ns) => (trace, recv_ns, NO_SAMPLE, 0),
            };
            trace.push_stamp(Stage::Control, recv_ns, monotonic_ns());
            InjectionCommand {
                trace,
                seq,
                kind: CommandKind::Pulse as u8,
                _reserved: [0; 3],
                current_na,
                duration_ns,
                cause_onset_sample,
                t_acq_onset_ns,
                t_issue_ns: now,
            }
        }
        Due::Heartbeat { seq } => InjectionCommand {
            trace: TraceHeader::new(last_sample, 0),
            seq,
            kind: CommandKind::Heartbeat as u8,
            _reserved: [0; 3],
            current_na: 0.0,
            duration_ns: 0,
            cause_onset_sample: NO_SAMPLE,
            t_acq_onset_ns: 0,
            t_issue_ns: now,
        },
    }
}

fn run(settings: &Settings) -> anyhow::Result<()> {
    let mut rt = StageRuntime::start(Stage::Control, settings)?;
    let replay = hybrot_runtime::replay_clock();
    // Live the clock is monotonic; a replay's starts at its first sample.
    let start_ns = if replay.is_some() { 0 } else { monotonic_ns() };
    let input = rt.input_from_now::<BurstEvent>(service::FSM_EVENTS, Rate::Sparse)?;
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
            .take_over(|text| r.restore_state(text).then_some(()))
            .is_some()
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
    input: &Input<BurstEvent>,
    control: &mut Control,
    rescue: Option<&mut Rescue>,
) -> anyhow::Result<()> {
    let (mut trigger, states) = match rescue {
        Some(r) => (Some(&mut r.trigger), Some(&r.states)),
        None => (None, None),
    };
    let mut listeners = vec![input.listener()];
    listeners.extend(states.map(Input::listener));
    run_loop(settings.control.wait.into(), &listeners, |_| {
        while let Some(event) = input.receive()? {
            let now = monotonic_ns();
            control.on_event(rt, &event, now, now)?;
        }
        if let (Some(trigger), Some(states)) = (trigger.as_deref_mut(), states) {
            Rescue::poll(trigger, states, rt, &mut control.scheduler, monotonic_ns())?;
        }
        let now = monotonic_ns();
        let next = control.run_due(rt, now)?;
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
    input: &Input<BurstEvent>,
    control: &mut Control,
    clock: SampleClock,
) -> anyhow::Result<()> {
    let fsm_progress = rt.input::<Progress>(service::FSM_PROGRESS, Rate::Sparse)?;
    let mut progress_out = rt.output::<Progress>(service::CONTROL_PROGRESS, Rate::Sparse)?;
    let mut reached: u64 = 0;
    let mut sent: Option<u64> = None;
    run_loop(
        settings.control.wait.into(),
        &[input.listener(), fsm_progress.listener()],
        |_| {
            // Progress first: the events it vouches for are already queued.
            let mut upstream = None;
            while let Some(p) = fsm_progress.receive()? {
                upstream = Some(p.sample);
            }
            while let Some(event) = input.receive()? {
                let t = clock.time_of(event.decided_sample);
                reached = reached.max(t);
                control.catch_up(rt, reached)?;
                control.on_event(rt, &event, reached, monotonic_ns())?;
            }
            if let Some(sample) = upstream {
                reached = reached.max(clock.time_of(sample));
                control.catch_up(rt, reached)?;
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
