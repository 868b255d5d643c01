//! `hybrot-fsm`: the thesis's sequence rectifier. Turns the classifier's
//! labels into one event per accepted burst onset, in LP → PY → PD order
//! unless enough evidence says otherwise.

use hybrot_algo::fsm::{FsmParams, SequenceFsm};
use hybrot_algo::Label;
use hybrot_config::Settings;
use hybrot_ipc_schema::{service, BurstEvent, LabelBlock, Stage, LABELS_PER_SAMPLE};
use hybrot_runtime::{monotonic_ns, run_loop, GapCounter, Next, Rate, StageRuntime};

fn main() -> anyhow::Result<()> {
    let settings = hybrot_runtime::stage_settings()?;
    run(&settings)
}

fn run(settings: &Settings) -> anyhow::Result<()> {
    let mut rt = StageRuntime::start(Stage::Fsm, settings)?;
    let mut fsm = SequenceFsm::new(FsmParams {
        num_checks_normal: settings.fsm.num_checks_normal,
        num_checks_jump: settings.fsm.num_checks_jump,
    });
    let input = rt.input::<LabelBlock>(service::CLASSIFY_LABELS, Rate::Stream)?;
    let mut events_out = rt.output::<BurstEvent>(service::FSM_EVENTS, Rate::Sparse)?;
    let mut seq: u64 = 0;
    let mut gaps = GapCounter::default();

    run_loop(settings.fsm.wait.into(), &[input.listener()], |_| {
        while let Some(block) = input.receive()? {
            let recv_ns = monotonic_ns();
            rt.counters.messages_in += 1;
            for i in 0..block.len() {
                let sample = block.samples[i];
                // Window labels are a hop apart by design; the classify stage
                // counts dropped windows itself.
                if block.granularity == LABELS_PER_SAMPLE {
                    rt.counters.drops += gaps.observe(sample, 1);
                } else {
                    rt.counters.last_sample = sample;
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
                let mut trace = block.trace;
                trace.origin_sample = onset.decided_sample;
                trace.t_acq_ns = onset.decided_t_ns;
                let t_pub_ns = monotonic_ns();
                trace.push_stamp(Stage::Fsm, recv_ns, t_pub_ns);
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
                seq += 1;
                rt.counters.messages_out += 1;
            }
            if let Some(e) = gaps.expected() {
                rt.counters.last_sample = e.saturating_sub(1);
            }
        }
        Ok(Next::WaitUntil(Some(rt.health_tick(monotonic_ns())?)))
    })?;
    rt.publish_health(monotonic_ns())?;
    Ok(())
}
