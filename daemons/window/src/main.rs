//! `hybrot-window`: z-scores every channel (Welford over the calibration
//! period, nothing emitted meanwhile), publishes the normalised sample blocks
//! and the analysis windows (200 samples, hop 100, centred on their maximum).
//! The algorithm is [`FrontEnd`], the same one `hybrot train` and
//! `hybrot evaluate` run over recordings; this stage feeds it sample by sample
//! and writes its output straight into the loaned blocks and windows.
//!
//! It also relays the classifier's wake rule (`hybrot/classify/wake`, z units) to
//! acquisition in the card's units (`hybrot/window/wake`), converted with its
//! calibration.
//!
//! The calibration is saved once complete; a restarted window stage takes it
//! over (no second calibration) and resumes on the samples' history, so a
//! restart shorter than the history loses no sample downstream.

use hybrot_algo::frontend::FrontEnd;
use hybrot_algo::wake::ResendPacer;
use hybrot_config::Settings;
use hybrot_ipc_schema::{
    service, SampleBlock, Stage, WakeRuleMsg, Window, MAX_CHANNELS, MAX_WINDOW_SAMPLES,
};
use hybrot_runtime::persist::StateFile;
use hybrot_runtime::{monotonic_ns, run_loop, GapCounter, Next, Rate, StageInput, StageRuntime};

/// The classifier's newest wake rule and when its conversion is sent next
/// (at once when it changes, else once a second, for a restarted acquisition).
struct WakeRelay {
    z_rule: Option<WakeRuleMsg>,
    pacer: ResendPacer<WakeRuleMsg>,
}

impl WakeRelay {
    fn new() -> Self {
        Self {
            z_rule: None,
            pacer: ResendPacer::new(1_000_000_000),
        }
    }

    /// The rule in the card's units, when one is due (the calibration done):
    /// at once when the classifier's rule changes, else once a second.
    fn due(&mut self, now_ns: u64, front: &FrontEnd) -> Option<WakeRuleMsg> {
        let z = self.z_rule?;
        let calibration = front.calibration()?;
        if !self.pacer.due(z, now_ns) {
            return None;
        }
        let rule = z
            .rule()
            .to_signal_units(&calibration.mean, &calibration.std);
        Some(WakeRuleMsg::new(&rule))
    }
}

fn main() -> anyhow::Result<()> {
    let settings = hybrot_runtime::stage_settings()?;
    run(&settings)
}

fn run(settings: &Settings) -> anyhow::Result<()> {
    let mut rt = StageRuntime::start(Stage::Window, settings)?;
    let ws = &settings.window.front_end;
    let channels = settings.pipeline.channels.len().min(MAX_CHANNELS);
    let window_len = ws.window_samples.min(MAX_WINDOW_SAMPLES);
    // The settings `hybrot train` and `hybrot evaluate` derive too (the
    // configuration caps windows at MAX_WINDOW_SAMPLES).
    let mut front = FrontEnd::new(*ws)?;
    let calibration = StateFile::new(rt.ipc().prefix(), Stage::Window, "calibration");
    let took_over = calibration
        .take_over()
        .is_some_and(|saved| front.restore_calibration(&saved));
    if took_over {
        tracing::info!("took over the calibration of the previous window stage");
    }
    let mut calibration_saved = took_over;
    // Acquisition never republishes a block: every one is new.
    let input = StageInput::every(rt.input::<SampleBlock>(service::ACQ_SAMPLES, Rate::Samples)?);
    let mut samples_out = rt.output::<SampleBlock>(service::WINDOW_SAMPLES, Rate::Stream)?;
    let mut windows_out = rt.output::<Window>(service::WINDOW_WINDOWS, Rate::Stream)?;
    // The classifier's wake rule (z units) goes on to acquisition in the card's
    // units: this stage's calibration is the one conversion between the two.
    let wake_in = rt.input::<WakeRuleMsg>(service::CLASSIFY_WAKE, Rate::Latest)?;
    let mut wake_out = rt.output::<WakeRuleMsg>(service::WINDOW_WAKE, Rate::Latest)?;
    let mut wake_relay = WakeRelay::new();

    let mut window = Window {
        channel: ws.window_channel as u32,
        len: window_len as u32,
        ..Window::default()
    };
    let mut x = [0.0f32; MAX_CHANNELS];
    let mut z = [0.0f32; MAX_CHANNELS];
    let mut gaps = GapCounter::default();
    let mut calibrated_logged = false;

    run_loop(
        settings.window.wait.into(),
        &[input.input().doorbell()],
        |_| {
            // The block is read where it lies and the normalised one written
            // straight into its loaned slot; only the windows, a hop apart, are
            // cut into a buffer of their own (the windower's) and sent from it.
            input.for_each_new(&mut rt.counters, |block, arrival, counters| {
                counters.drops += gaps.observe(block.first_sample, block.len() as u64);
                let mut sent = Ok(());
                let mut emitted = 0usize;
                // Columns missing from the block (a narrower writer) read 0.
                let in_capacity = block.capacity();
                let present = block.channels().min(channels);
                samples_out.publish_in_place(|out| {
                    out.len = 0;
                    out.channel_count = channels as u32;
                    let out_capacity = out.capacity();
                    for i in 0..block.len() {
                        for (c, xc) in x.iter_mut().enumerate().take(present) {
                            *xc = block.values[c * in_capacity + i];
                        }
                        let index = block.first_sample + i as u64;
                        let Some(completed) = front.push_sample(
                            index,
                            &x[..channels],
                            &mut z[..channels],
                            &mut window.values[..window_len],
                        ) else {
                            continue;
                        };
                        let k = out.len as usize;
                        if k == 0 {
                            out.first_sample = index;
                        }
                        for (c, zc) in z.iter().enumerate().take(channels) {
                            out.values[c * out_capacity + k] = *zc;
                        }
                        out.t_acq_ns[k] = block.t_acq_ns[i];
                        out.len += 1;
                        if let Some(info) = completed {
                            window.first_sample = info.first_sample;
                            window.peak_sample = info.peak_sample;
                            window.shift = info.shift;
                            window.trace = block.trace;
                            window.trace.origin_sample = index;
                            window.trace.t_acq_ns = block.t_acq_ns[i];
                            arrival.stamp(&mut window.trace, Stage::Window);
                            if sent.is_ok() {
                                sent = windows_out.send(&window);
                            }
                            emitted += 1;
                        }
                    }
                    if out.len == 0 {
                        return false;
                    }
                    out.trace = block.trace;
                    arrival.stamp(&mut out.trace, Stage::Window);
                    emitted += 1;
                    true
                })?;
                sent?;
                counters.messages_out += emitted as u64;
                // Once, when the calibration completes: save it (unless taken
                // over) and log it.
                if let Some(saved) = (!calibrated_logged).then(|| front.calibration()).flatten() {
                    calibrated_logged = true;
                    if !calibration_saved {
                        calibration_saved = true;
                        calibration.save_or_warn(&saved);
                    }
                    let stats: Vec<String> = (0..channels)
                        .map(|c| {
                            let (mean, sd) = front.channel_stats(c);
                            format!("{mean:.4}±{sd:.4}")
                        })
                        .collect();
                    tracing::info!(
                        "calibrated by sample {}: {}",
                        block.last_sample(),
                        stats.join(", ")
                    );
                }
                counters.last_sample = block.last_sample();
                anyhow::Ok(())
            })?;
            while let Some(msg) = wake_in.receive()? {
                wake_relay.z_rule = Some(msg);
            }
            if let Some(rule) = wake_relay.due(monotonic_ns(), &front) {
                wake_out.send(&rule)?;
            }
            Ok(Next::WaitUntil(Some(rt.health_tick(monotonic_ns())?)))
        },
    )?;
    rt.publish_health(monotonic_ns())?;
    Ok(())
}
