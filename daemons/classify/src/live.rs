//! `--train-for SECS`: the spike sorter trained on the first SECS of the live run.
//! The decisions (what is collected, when the worker trains, whether its model
//! is switched to) are [`LiveTrainer`]'s; this loop feeds it every normalised
//! sample, publishes its changes of phase (`hybrot/classify/training`) and keeps
//! the decided ones in the stage's state file, so a restarted classify stage
//! keeps the trained sorter (or the refusal) instead of training again.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use hybrot_config::{Method, Settings};
use hybrot_ipc_schema::{
    service, LabelBlock, Stage, TrainingStatusMsg, LABELS_PER_WINDOW, NO_SAMPLE,
};
use hybrot_runtime::persist::StateFile;
use hybrot_runtime::{monotonic_ns, Rate, StageRuntime};
use hybrot_sorting::live_training::{
    LiveTrainer, LiveTrainingSettings, Phase, TrainedHook, TrainingStatus, Verdict,
};
use hybrot_sorting::pipeline::{load_spike_sorter, pipeline_signature};
use hybrot_sorting::spike_report::{
    confidence_by_neuron, format_confidences, units_picture, units_report,
};

use crate::{put_spike, run_on_sample_blocks};

/// The picture beside the model: `M.json` → `M.png`.
pub fn picture_of(model: &Path) -> PathBuf {
    model.with_extension("png")
}

pub fn run(settings: &Settings, secs: f64, min_confidence: f64) -> anyhow::Result<()> {
    let Method::Model(m) = &settings.classify.method else {
        anyhow::bail!("--train-for trains the spike sorter: use --classifier spikes");
    };
    let rt = StageRuntime::start(Stage::Classify, settings)?;
    let state = StateFile::new(rt.ipc().prefix(), Stage::Classify, "live_training");
    let rate = settings.pipeline.sample_rate_hz;
    let live = LiveTrainingSettings {
        train_samples: (secs * rate).round() as usize,
        min_confidence,
        roles: settings.classify.electrode_roles.clone(),
        channel_names: settings.pipeline.channels.clone(),
        signature: pipeline_signature(settings),
        recording: format!("the first {secs} s of a live run (hybrot up --train-for)"),
    };
    let mut status_out =
        rt.output::<TrainingStatusMsg>(service::CLASSIFY_TRAINING, Rate::Sparse)?;
    let mut taken_over: Option<TrainingStatus> = None;
    let resumed = state.take_over::<TrainingStatus>().and_then(|status| {
        let sorter = match status.phase {
            Phase::Switched => match load_spike_sorter(settings, m) {
                Ok((s, _)) => Some(s),
                Err(e) => {
                    // The loop must not close on a model this stage cannot
                    // read: stay open, and say so.
                    let mut refused = status.clone();
                    refused.phase = Phase::Refused;
                    refused.reason =
                        format!("the trained model could not be loaded after a restart: {e}");
                    eprintln!("hybrot-classify: {}", refused.reason);
                    taken_over = Some(refused.clone());
                    return LiveTrainer::resume(live.clone(), refused, None);
                }
            },
            _ => None,
        };
        LiveTrainer::resume(live.clone(), status, sorter)
    });
    let mut trainer = match resumed {
        Some(t) => {
            tracing::info!(
                "took over the live training of the previous classify stage ({})",
                t.phase().name()
            );
            t
        }
        None => {
            tracing::info!(
                "live training: collecting the first {secs} s (no labels until the switch)"
            );
            LiveTrainer::new(
                live,
                report_hook(m.path.clone(), rate, secs, min_confidence),
                monotonic_ns,
            )?
            .with_worker_setup(|| {
                hybrot_runtime::realtime::background_current_thread(10, "live training")
            })
        }
    };
    if let Some(s) = taken_over {
        publish(&mut status_out, &s)?;
        state.save_or_warn(&s);
    }
    let channels = settings
        .pipeline
        .channels
        .len()
        .min(hybrot_ipc_schema::MAX_CHANNELS);
    let mut values = [0.0f32; hybrot_ipc_schema::MAX_CHANNELS];
    run_on_sample_blocks(
        settings,
        rt,
        LABELS_PER_WINDOW,
        |block, out: &mut LabelBlock| {
            // Before the block's samples: a switch takes effect at its first one.
            if let Some(status) = trainer.poll(block.first_sample, monotonic_ns()) {
                changed(&mut status_out, &state, status)?;
            }
            let first = block.first_sample;
            let mut len = 0usize;
            for i in 0..block.len() {
                for (c, v) in values.iter_mut().enumerate().take(channels) {
                    *v = block.value(c, i);
                }
                trainer.push(first + i as u64, &values[..channels], |s| {
                    put_spike(&s, block, i, out, &mut len);
                });
            }
            // The collection's first sample is known once its block is pushed.
            if let Some(status) = trainer.poll(block.last_sample() + 1, monotonic_ns()) {
                changed(&mut status_out, &state, status)?;
            }
            Ok(len)
        },
    )
}

/// A change of phase: into the recording, onto stderr, and, once decided, into
/// the state file a restarted stage takes over.
fn changed(
    out: &mut hybrot_runtime::Output<TrainingStatusMsg>,
    state: &StateFile,
    status: &TrainingStatus,
) -> anyhow::Result<()> {
    publish(out, status)?;
    announce(status);
    if matches!(status.phase, Phase::Switched | Phase::Refused) {
        state.save_or_warn(status);
    }
    Ok(())
}

fn publish(
    out: &mut hybrot_runtime::Output<TrainingStatusMsg>,
    s: &TrainingStatus,
) -> anyhow::Result<()> {
    let mut msg = TrainingStatusMsg {
        phase: match s.phase {
            Phase::Collecting => 0,
            Phase::Training => 1,
            Phase::Switched => 2,
            Phase::Refused => 3,
        },
        train_first_sample: s.train_first_sample,
        train_last_sample: if s.phase == Phase::Collecting {
            NO_SAMPLE
        } else {
            s.train_last_sample
        },
        training_started_ns: s.training_started_ns,
        trained_ns: s.trained_ns,
        switched_ns: s.switched_ns,
        switched_sample: s.switched_sample.unwrap_or(NO_SAMPLE),
        confidence: s.confidence,
        min_confidence: s.min_confidence,
        ..TrainingStatusMsg::default()
    };
    msg.set_reason(&s.reason);
    out.send(&msg)?;
    Ok(())
}

/// What the run says on stderr at each change of phase.
fn announce(s: &TrainingStatus) {
    let conf = || {
        s.confidence
            .iter()
            .zip(["LP", "PY", "PD"])
            .map(|(c, n)| format!("{n} {c:.2}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    match s.phase {
        Phase::Collecting => {
            tracing::info!("live training: collecting from sample {}", s.train_first_sample)
        }
        Phase::Training => eprintln!(
            "hybrot-classify: training the spike sorter on samples {}..={} (no labels meanwhile)",
            s.train_first_sample, s.train_last_sample
        ),
        Phase::Switched => eprintln!(
            "hybrot-classify: switched to the trained spike sorter at sample {} (trained in {:.1} s; confidence {})",
            s.switched_sample.unwrap_or(0),
            s.training_s(),
            conf()
        ),
        Phase::Refused => eprintln!(
            "hybrot-classify: NOT switching to the trained spike sorter: {}. The loop stays open: no labels, no events, no current for the rest of the run.",
            s.reason
        ),
    }
}

/// Runs on the worker thread once the model is trained: the report `hybrot
/// train --classifier spikes` prints, its picture, and the model file when the
/// model is accepted (a refused one is not written, as `hybrot train` does not).
fn report_hook(model_path: PathBuf, rate: f64, secs: f64, min: f64) -> TrainedHook {
    Box::new(move |t| {
        let mut text =
            format!("hybrot-classify: spike sorter trained on the first {secs} s of the run\n");
        for line in units_report(t.training, t.model) {
            text.push_str(&line);
            text.push('\n');
        }
        let picture = picture_of(&model_path);
        match units_picture(t.training, t.model, rate, &t.model.training.recording)
            .map_err(|e| e.to_string())
            .and_then(|png| std::fs::write(&picture, png).map_err(|e| e.to_string()))
        {
            Ok(()) => text.push_str(&format!("picture: {}\n", picture.display())),
            Err(e) => eprintln!("hybrot-classify: writing {}: {e}", picture.display()),
        }
        text.push_str(&format!(
            "confidence per neuron: {}\n",
            format_confidences(&confidence_by_neuron(t.model))
        ));
        let saved = match t.verdict {
            Verdict::Accept => t
                .model
                .save(&model_path)
                .map(|()| {
                    text.push_str(&format!(
                        "model: {} (spikes sorter)\n",
                        model_path.display()
                    ))
                })
                .map_err(|e| format!("writing the model {}: {e}", model_path.display())),
            Verdict::Refuse(low) => {
                eprintln!(
                    "hybrot-classify: LOW CONFIDENCE: {} below {min:.2}. The class map is probably wrong; read the evidence above and look at the picture. Model NOT written.",
                    low.iter()
                        .map(|(n, c)| format!("{n} at {c:.2}"))
                        .collect::<Vec<_>>()
                        .join(", ")
                );
                Ok(())
            }
        };
        // One write, so the report is not interleaved with other output.
        let mut stdout = std::io::stdout().lock();
        let _ = stdout.write_all(text.as_bytes());
        let _ = stdout.flush();
        saved
    })
}
