//! `hybrot-fsm`: the thesis's sequence rectifier. Turns the classifier's
//! labels into one event per accepted burst onset, in LP → PY → PD order
//! unless enough evidence says otherwise.
//!
//! After a restart the FSM resynchronises on the labels' history (what the
//! classifier published while it was down) and takes over its last event
//! from its state file: it goes on with the next `seq` and does not publish
//! again an onset it had already published.
//!
//! In a replay it also publishes its progress (`/fsm/progress`): the newest
//! sample for which every event is out, which control's sample clock follows.

use hybrot_algo::fsm::{LastEvent, SequenceFsm};
use hybrot_algo::Label;
use hybrot_config::Settings;
use hybrot_ipc_schema::{service, BurstEvent, LabelBlock, Progress, Stage, LABELS_PER_SAMPLE};
use hybrot_runtime::persist::StateFile;
use hybrot_runtime::{monotonic_ns, run_loop, GapCounter, Next, Rate, StageInput, StageRuntime};

fn main() -> anyhow::Result<()> {
    let settings = hybrot_runtime::stage_settings()?;
    run(&settings)
}

fn run(settings: &Settings) -> anyhow::Result<()> {
    let mut rt = StageRuntime::start(Stage::Fsm, settings)?;
    // Sample to event over the stage's life, in its health (`hybrot status`).
    let latency = rt.track_latency();
    let mut fsm = SequenceFsm::new(settings.fsm.params);
    let input =
        StageInput::new_only(rt.input::<LabelBlock>(service::CLASSIFY_LABELS, Rate::Recorded)?);
    let mut events_out = rt.output::<BurstEvent>(service::FSM_EVENTS, Rate::Sparse)?;
    let state = StateFile::new(rt.ipc().prefix(), Stage::Fsm, "last_event");
    let last = state.take_over::<LastEvent>();
    if let Some(l) = last {
        tracing::info!(
            "took over: last event {} (onset at sample {}); resynchronising on the labels' history",
            l.seq,
            l.onset_sample
        );
    }
    let mut seq: u64 = last.map_or(0, |l| l.seq + 1);
    let published_up_to = last.map(|l| l.onset_sample);
    let mut gaps = GapCounter::default();
    let replay = hybrot_runtime::replay_clock();
    let mut progress_out = match replay {
        Some(_) => Some(rt.output::<Progress>(service::FSM_PROGRESS, Rate::Sparse)?),
        None => None,
    };
    let mut progress: Option<u64> = None;
    let mut progress_sent: Option<u64> = None;

    run_loop(
        settings.fsm.wait.into(),
        &[input.input().doorbell()],
        |_| {
            input.for_each_new(&mut rt.counters, |block, arrival, counters| {
                // Labels and their decisions never speak for a sample newer than the
                // block's origin, and origins grow.
                progress = Some(block.trace.origin_sample);
                for i in 0..block.len() {
                    let sample = block.samples[i];
                    // Window labels are a hop apart by design; the classify stage
                    // counts dropped windows itself.
                    if block.granularity == LABELS_PER_SAMPLE {
                        counters.drops += gaps.observe(sample, 1);
                    } else {
                        counters.last_sample = sample;
                    }
                    let Some(label) = Label::from_u8(block.labels[i]) else {
                        continue;
                    };
                    // A window label speaks for its peak, but the window was only
                    // complete at its newest sample, the trace's origin.
                    let (decided, decided_t) = if block.granularity == LABELS_PER_SAMPLE {
                        (sample, block.t_acq_ns[i])
                    } else {
                        (block.trace.origin_sample, block.trace.t_acq_ns)
                    };
                    let Some(onset) =
                        fsm.push_decided(label, sample, block.t_acq_ns[i], decided, decided_t)
                    else {
                        continue;
                    };
                    if published_up_to.is_some_and(|p| onset.onset_sample <= p) {
                        continue;
                    }
                    let mut trace = block.trace;
                    trace.origin_sample = onset.decided_sample;
                    trace.t_acq_ns = onset.decided_t_ns;
                    let t_pub_ns = arrival.stamp(&mut trace, Stage::Fsm);
                    let event = BurstEvent {
                        trace,
                        seq,
                        neuron: onset.neuron.as_u8(),
                        _reserved: [0; 7],
                        onset_sample: onset.onset_sample,
                        decided_sample: onset.decided_sample,
                        t_acq_onset_ns: onset.onset_t_ns,
                        t_acq_ns: onset.decided_t_ns,
                        t_pub_ns,
                    };
                    events_out.send(&event)?;
                    latency.record(t_pub_ns as i64 - onset.decided_t_ns as i64);
                    state.save_or_warn(&LastEvent {
                        seq,
                        onset_sample: onset.onset_sample,
                    });
                    seq += 1;
                    counters.messages_out += 1;
                }
                if let Some(e) = gaps.expected() {
                    counters.last_sample = e.saturating_sub(1);
                }
                anyhow::Ok(())
            })?;
            if let (Some(out), Some(clock), Some(p)) = (&mut progress_out, replay, progress) {
                if progress_sent != Some(p) {
                    out.send(&Progress {
                        sample: p,
                        t_ns: clock.time_of(p),
                    })?;
                    progress_sent = Some(p);
                }
            }
            Ok(Next::WaitUntil(Some(rt.health_tick(monotonic_ns())?)))
        },
    )?;
    rt.publish_health(monotonic_ns())?;
    Ok(())
}
