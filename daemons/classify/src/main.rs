//! `hybrot-classify`: labels the normalised samples LP / PY / PD.
//!
//! This method is the thesis's two-electrode threshold classifier,
//! one label per sample; later methods (k-means, encoder + MLP) label windows
//! and publish on the same service.

use hybrot_algo::threshold::{ThresholdClassifier, ThresholdParams};
use hybrot_config::{Method, Settings};
use hybrot_ipc_schema::{service, LabelBlock, SampleBlock, Stage};
use hybrot_runtime::{monotonic_ns, run_loop, GapCounter, Next, Rate, StageRuntime};

fn main() -> anyhow::Result<()> {
    let settings = hybrot_runtime::stage_settings()?;
    run(&settings)
}

fn run(settings: &Settings) -> anyhow::Result<()> {
    let mut rt = StageRuntime::start(Stage::Classify, settings)?;
    let Method::Threshold(th) = &settings.classify.method;
    let mut classifier = ThresholdClassifier::new(ThresholdParams {
        threshold_lp: th.threshold_lp,
        lp_resistance: th.lp_resistance_samples,
        threshold_pd: th.threshold_pd,
    })?;
    let (extra, intra) = (th.extracellular_channel, th.intracellular_channel);
    let input = rt.input::<SampleBlock>(service::WINDOW_SAMPLES, Rate::Stream)?;
    let mut labels_out = rt.output::<LabelBlock>(service::CLASSIFY_LABELS, Rate::Stream)?;
    let mut out = LabelBlock::default();
    let mut gaps = GapCounter::default();

    run_loop(settings.classify.wait.into(), &[input.listener()], |_| {
        while let Some(block) = input.receive()? {
            let recv_ns = monotonic_ns();
            rt.counters.messages_in += 1;
            rt.counters.drops += gaps.observe(block.first_sample, block.len() as u64);
            let n = block.len();
            for i in 0..n {
                let label = classifier.classify(block.values[extra][i], block.values[intra][i]);
                out.labels[i] = label.as_u8();
                out.samples[i] = block.first_sample + i as u64;
                out.t_acq_ns[i] = block.t_acq_ns[i];
            }
            out.len = n as u32;
            out.trace = block.trace;
            out.trace
                .push_stamp(Stage::Classify, recv_ns, monotonic_ns());
            labels_out.send(&out)?;
            rt.counters.messages_out += 1;
            rt.counters.last_sample = block.last_sample();
        }
        Ok(Next::WaitUntil(Some(rt.health_tick(monotonic_ns())?)))
    })?;
    rt.publish_health(monotonic_ns())?;
    Ok(())
}
