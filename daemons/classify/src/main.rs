//! `hybrot-classify`: labels the normalised signal LP / PY / PD / noise.
//!
//! - `threshold`: the thesis's two-electrode threshold classifier, one label per
//!   sample, from the normalised sample blocks.
//! - `kmeans` / `mlp`: a trained sorter from a model file (`hybrot train`), one label
//!   per analysis window, at the window's peak sample, from one electrode. The model
//!   is refused at start if it was trained for another window, hop, normaliser or
//!   sample rate.
//!
//! - `spikes`: the spike-level sorter from a model file (`hybrot train --classifier
//!   spikes`), one label per detected spike, at its peak, from every electrode the
//!   model uses (`classify.spikes.roles`).
//!
//! - `spikes` trained live (`--train-for SECS`, from `hybrot up --train-for`): no
//!   labels while the first SECS of normalised samples are collected and the
//!   sorter is trained on a worker thread, then the trained sorter's labels, or,
//!   when its confidence is too low, no labels for the rest of the run (the
//!   decisions are `hybrot_sorting::live_training`'s; the phases go out on
//!   `hybrot/classify/training`).
//!
//! All publish on the same service; `LabelBlock::granularity` says which kind of
//! labels a block holds. The threshold classifier also publishes where it and the
//! FSM decide (`hybrot/classify/wake`, `hybrot_algo::wake`), so that acquisition
//! can send those samples at once and the others in larger blocks.

use hybrot_algo::threshold_calibration::{CalibratedThreshold, LevelReport};
use hybrot_algo::wake::{ResendPacer, WakeRule};
use hybrot_config::{Method, ModelKind, ModelMethod, Settings};
use hybrot_ipc_schema::{
    service, Label, LabelBlock, SampleBlock, Stage, WakeRuleMsg, Window, LABELS_PER_SAMPLE,
    LABELS_PER_WINDOW, MAX_CHANNELS,
};
use hybrot_runtime::{
    monotonic_ns, run_loop, GapCounter, Next, Rate, StageArgs, StageInput, StageRuntime,
};
use hybrot_sorting::pipeline::{load_sorter, load_spike_sorter};
use hybrot_sorting::spike_report::DEFAULT_MIN_CONFIDENCE;
use hybrot_sorting::spikes::SortedSpike;

mod live;

fn main() -> anyhow::Result<()> {
    let args = <StageArgs as clap::Parser>::parse();
    let settings = args.settings()?;
    if let Some(secs) = args.train_for {
        let min = args.min_confidence.unwrap_or(DEFAULT_MIN_CONFIDENCE);
        return live::run(&settings, secs, min);
    }
    run(&settings)
}

fn run(settings: &Settings) -> anyhow::Result<()> {
    match &settings.classify.method {
        Method::Threshold => run_threshold(settings),
        Method::Model(m) if m.kind == ModelKind::Spikes => run_spikes(settings, m),
        Method::Model(m) => run_model(settings, m),
    }
}

/// The loop both sample-block classifiers run: every normalised block (read where
/// it lies in shared memory), a restarted window stage's repeats dropped, gaps
/// counted; `label` fills the labels of one block and returns how many, and the
/// block is answered with its trace and this stage's stamp.
fn run_on_sample_blocks(
    settings: &Settings,
    mut rt: StageRuntime,
    granularity: u32,
    mut label: impl FnMut(&SampleBlock, &mut LabelBlock) -> anyhow::Result<usize>,
) -> anyhow::Result<()> {
    let input =
        StageInput::new_only(rt.input::<SampleBlock>(service::WINDOW_SAMPLES, Rate::Stream)?);
    let mut labels_out = rt.output::<LabelBlock>(service::CLASSIFY_LABELS, Rate::Recorded)?;
    let mut out = LabelBlock {
        granularity,
        ..LabelBlock::default()
    };
    let mut gaps = GapCounter::default();

    run_loop(
        settings.classify.wait.into(),
        &[input.input().doorbell()],
        |_| {
            input.for_each_new(&mut rt.counters, |block, arrival, counters| {
                counters.drops += gaps.observe(block.first_sample, block.len() as u64);
                out.len = label(block, &mut out)? as u32;
                out.trace = block.trace;
                arrival.stamp(&mut out.trace, Stage::Classify);
                labels_out.send(&out)?;
                counters.messages_out += 1;
                counters.last_sample = block.last_sample();
                anyhow::Ok(())
            })?;
            Ok(Next::WaitUntil(Some(rt.health_tick(monotonic_ns())?)))
        },
    )?;
    rt.publish_health(monotonic_ns())?;
    Ok(())
}

/// The spike sorter: every normalised sample block through the detectors; one
/// label per spike of a neuron (noise spikes give none), at its peak, decided
/// with the block (its newest sample is the trace's origin). Every block is
/// answered, spikes or not, so the FSM's progress follows the samples.
fn run_spikes(settings: &Settings, m: &ModelMethod) -> anyhow::Result<()> {
    let (mut sorter, _) = load_spike_sorter(settings, m)?;
    let rt = StageRuntime::start(Stage::Classify, settings)?;
    tracing::info!("spike sorter from {}", m.path.display());
    let channels = sorter.channels_needed();
    let mut values = [0.0f32; MAX_CHANNELS];
    run_on_sample_blocks(settings, rt, LABELS_PER_WINDOW, |block, out| {
        let first = block.first_sample;
        let mut len = 0usize;
        for i in 0..block.len() {
            for (c, v) in values.iter_mut().enumerate().take(channels) {
                *v = block.value(c, i);
            }
            sorter.push(first + i as u64, &values[..channels], |s| {
                put_spike(&s, block, i, out, &mut len);
            });
        }
        Ok(len)
    })
}

/// One sorted spike into the label block (the `len`-th label) when it is a
/// neuron's: a noise spike is no evidence about a neuron, and as a label it
/// would break the FSM's wait for a neuron's second spike. `i`: the sample of
/// the block at which it was decided.
fn put_spike(
    s: &SortedSpike,
    block: &SampleBlock,
    i: usize,
    out: &mut LabelBlock,
    len: &mut usize,
) {
    if s.label == Label::Noise || *len >= out.labels.len() {
        return;
    }
    out.labels[*len] = s.label.as_u8();
    out.samples[*len] = s.peak_sample;
    // The peak's acquisition time, when it is in this block.
    out.t_acq_ns[*len] = s
        .peak_sample
        .checked_sub(block.first_sample)
        .and_then(|k| block.t_acq_ns.get(k as usize).copied())
        .unwrap_or(block.t_acq_ns[i]);
    *len += 1;
}

fn run_threshold(settings: &Settings) -> anyhow::Result<()> {
    let rt = StageRuntime::start(Stage::Classify, settings)?;
    let Some(th) = &settings.classify.threshold else {
        anyhow::bail!("the threshold classifier needs two electrodes (pipeline.channels has one)");
    };
    // The offline re-sort builds the same classifier from the same settings.
    let mut classifier = CalibratedThreshold::new(th.calibration)?;
    if classifier.calibration().is_none() {
        tracing::info!(
            "threshold classifier: calibrating over the first {} samples (labelled noise meanwhile)",
            th.calibration.span_samples
        );
    }
    let (extra, intra) = (th.extracellular_channel, th.intracellular_channel);
    // Where this classifier and the FSM after it decide, for acquisition's card
    // reader (`acquire.publish = "on-demand"`), once the thresholds are known;
    // sent again every second so that a restarted window stage has it soon.
    let mut wake_out = rt.output::<WakeRuleMsg>(service::CLASSIFY_WAKE, Rate::Latest)?;
    // Counted in samples: a replay at any speed sends as often per sample.
    let mut wake_pacer = ResendPacer::new(settings.pipeline.sample_rate_hz.max(1.0) as u64);
    run_on_sample_blocks(settings, rt, LABELS_PER_SAMPLE, |block, out| {
        if let Some(params) = classifier.params() {
            let rule = WakeRule::for_threshold(&params, extra, intra, &settings.fsm.params);
            let msg = WakeRuleMsg::new(&rule);
            // A new calibration's rule goes out at once.
            if wake_pacer.due(msg, block.first_sample) {
                wake_out.send(&msg)?;
            }
        }
        let n = block.len();
        for i in 0..n {
            let label = classifier.classify(block.value(extra, i), block.value(intra, i));
            out.labels[i] = label.as_u8();
            out.samples[i] = block.first_sample + i as u64;
            out.t_acq_ns[i] = block.t_acq_ns[i];
        }
        if let Some(c) = classifier.take_new_calibration() {
            tracing::info!("threshold classifier: {c}");
            for (name, report) in [("threshold_lp", &c.lp), ("threshold_pd", &c.pd)] {
                if let LevelReport::Fallback(why) = report {
                    tracing::warn!("{name} = \"auto\": {why}; the thesis default is used");
                }
            }
        }
        Ok(n)
    })
}

fn run_model(settings: &Settings, m: &ModelMethod) -> anyhow::Result<()> {
    // Refuse a bad model before joining the pipeline.
    let (mut sorter, _) = load_sorter(settings, m)?;
    let mut rt = StageRuntime::start(Stage::Classify, settings)?;
    tracing::info!("{} sorter from {}", m.kind.name(), m.path.display());
    let input = StageInput::new_only(rt.input::<Window>(service::WINDOW_WINDOWS, Rate::Stream)?);
    let mut labels_out = rt.output::<LabelBlock>(service::CLASSIFY_LABELS, Rate::Recorded)?;
    let mut out = LabelBlock {
        granularity: LABELS_PER_WINDOW,
        len: 1,
        ..LabelBlock::default()
    };
    let hop = settings.window.front_end.hop_samples as u64;
    let ns_per_sample = 1e9 / settings.pipeline.sample_rate_hz;
    let mut gaps = GapCounter::default();

    run_loop(
        settings.classify.wait.into(),
        &[input.input().doorbell()],
        |_| {
            input.for_each_new(&mut rt.counters, |window, arrival, counters| {
                // Windows start every `hop` samples, so a window's span in the
                // gap counter is one hop.
                counters.drops += gaps.observe(window.first_sample, hop) / hop.max(1);
                let len = (window.len as usize).min(window.values.len());
                let label = sorter.classify(&window.values[..len])?;
                out.labels[0] = label.as_u8();
                out.samples[0] = window.peak_sample;
                // The peak's acquisition time, from the window's newest sample.
                let behind = window
                    .trace
                    .origin_sample
                    .saturating_sub(window.peak_sample);
                out.t_acq_ns[0] = window
                    .trace
                    .t_acq_ns
                    .saturating_sub((behind as f64 * ns_per_sample) as u64);
                out.trace = window.trace;
                arrival.stamp(&mut out.trace, Stage::Classify);
                labels_out.send(&out)?;
                counters.messages_out += 1;
                counters.last_sample = window.trace.origin_sample;
                anyhow::Ok(())
            })?;
            Ok(Next::WaitUntil(Some(rt.health_tick(monotonic_ns())?)))
        },
    )?;
    rt.publish_health(monotonic_ns())?;
    Ok(())
}
