//! `hybrot-control`: measures each cycle's intervals (period LP→LP, LP→PD,
//! PY→PD: the dynamical invariants) and turns burst onsets into injection
//! commands by the configured policy:
//! - `none`: intervals only;
//! - `burst-triggered`: a pulse of I nA for D ms at each onset of one neuron
//!   (activity-dependent stimulation), optionally D' ms after the detection;
//! - `passthrough`: the loopback test; the injection stage follows the input
//!   itself, so this stage only reports intervals.
//!
//! A heartbeat command goes out every `heartbeat_ms` so the injection stage's
//! watchdog can tell a live controller from a dead one.

use std::collections::VecDeque;

use hybrot_algo::intervals::CycleTracker;
use hybrot_algo::Label;
use hybrot_config::{NeuronName, Policy, Settings};
use hybrot_ipc_schema::{
    service, BurstEvent, CommandKind, CycleIntervals, InjectionCommand, Stage, TraceHeader,
    NO_SAMPLE,
};
use hybrot_runtime::{monotonic_ns, run_loop, Next, Rate, StageRuntime};

fn main() -> anyhow::Result<()> {
    let settings = hybrot_runtime::stage_settings()?;
    run(&settings)
}

fn label_of(n: NeuronName) -> Label {
    match n {
        NeuronName::Lp => Label::Lp,
        NeuronName::Py => Label::Py,
        NeuronName::Pd => Label::Pd,
    }
}

fn run(settings: &Settings) -> anyhow::Result<()> {
    let mut rt = StageRuntime::start(Stage::Control, settings)?;
    let mut tracker = CycleTracker::new(settings.pipeline.sample_rate_hz)?;
    let input = rt.input::<BurstEvent>(service::FSM_EVENTS, Rate::Sparse)?;
    let mut intervals_out =
        rt.output::<CycleIntervals>(service::CONTROL_INTERVALS, Rate::Sparse)?;
    let mut commands_out =
        rt.output::<InjectionCommand>(service::CONTROL_COMMANDS, Rate::Sparse)?;
    let heartbeat_ns = settings.control.heartbeat_ms * 1_000_000;
    let mut next_heartbeat = monotonic_ns();
    let mut seq: u64 = 0;
    // Pulses waiting for their configured delay: (due time, event receive time, command).
    let mut delayed: VecDeque<(u64, u64, InjectionCommand)> = VecDeque::with_capacity(64);

    run_loop(settings.control.wait.into(), &[input.listener()], |_| {
        while let Some(event) = input.receive()? {
            let recv_ns = monotonic_ns();
            rt.counters.messages_in += 1;
            rt.counters.last_sample = event.decided_sample;
            let Some(neuron) = Label::from_u8(event.neuron) else {
                continue;
            };
            if let Some(cycle) = tracker.push(neuron, event.onset_sample) {
                let mut trace = event.trace;
                trace.push_stamp(Stage::Control, recv_ns, monotonic_ns());
                intervals_out.send(&CycleIntervals {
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
            if let Policy::BurstTriggered(bt) = &settings.control.policy {
                if neuron == label_of(bt.neuron) {
                    let command = InjectionCommand {
                        trace: event.trace,
                        seq: 0,
                        kind: CommandKind::Pulse as u8,
                        _reserved: [0; 3],
                        current_na: bt.current_na,
                        duration_ns: (bt.duration_ms * 1e6) as u64,
                        cause_onset_sample: event.onset_sample,
                        t_acq_onset_ns: event.t_acq_onset_ns,
                    };
                    let due = recv_ns + (bt.delay_ms * 1e6) as u64;
                    if delayed.len() < delayed.capacity() {
                        delayed.push_back((due, recv_ns, command));
                    } else {
                        rt.counters.drops += 1;
                        tracing::warn!(
                            "more than {} pulses pending; dropping one",
                            delayed.capacity()
                        );
                    }
                }
            }
        }
        let now = monotonic_ns();
        while let Some(&(due, recv_ns, mut command)) = delayed.front() {
            if due > now {
                break;
            }
            delayed.pop_front();
            command.seq = seq;
            seq += 1;
            command
                .trace
                .push_stamp(Stage::Control, recv_ns, monotonic_ns());
            commands_out.send(&command)?;
            rt.counters.messages_out += 1;
            next_heartbeat = now + heartbeat_ns;
        }
        if now >= next_heartbeat {
            let command = InjectionCommand {
                trace: TraceHeader::new(rt.counters.last_sample, 0),
                seq,
                kind: CommandKind::Heartbeat as u8,
                _reserved: [0; 3],
                current_na: 0.0,
                duration_ns: 0,
                cause_onset_sample: NO_SAMPLE,
                t_acq_onset_ns: 0,
            };
            seq += 1;
            commands_out.send(&command)?;
            next_heartbeat = now + heartbeat_ns;
        }
        let health = rt.health_tick(now)?;
        let mut wake = health.min(next_heartbeat);
        if let Some(&(due, _, _)) = delayed.front() {
            wake = wake.min(due);
        }
        Ok(Next::WaitUntil(Some(wake)))
    })?;
    rt.publish_health(monotonic_ns())?;
    Ok(())
}
