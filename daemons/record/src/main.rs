//! `hybrot-record`: subscribes to every service and writes one MCAP file per
//! run, in segments: a restarted recorder is started with `--continue` and
//! writes `run.1.mcap`, ..., beginning with the services' history, so the
//! segments together hold what was published; `[record] segment_mb` /
//! `segment_minutes` also end a segment at a chunk boundary. Off the hot path (it polls every few ms instead of being woken per
//! message). Chunks are closed and flushed every `chunk_duration_ms`, so a
//! recorder killed with -9 loses at most that much.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use clap::Parser;
use hybrot_config::{Method, Settings};
use hybrot_ipc_schema::{
    service, BurstEvent, CardInfo, CardTiming, CycleIntervals, InjectionCommand, JointTargets,
    LabelBlock, OscillatorStates, OutputWrite, RobotState, SampleBlock, Stage, StageHealth,
    TrainingStatusMsg, TruthEvent,
};
use hybrot_record::blocks::{LabelRuns, SampleMerger};
use hybrot_record::sink::Sink;
use hybrot_record::stall_probe::start_stall_probe;
use hybrot_record::topics::{drain_all, Topic};
use hybrot_recording::{Record, RecordingWriter, RunInfoRecord, WriterOptions};
use hybrot_runtime::{monotonic_ns, run_loop, Next, Rate, StageArgs, StageRuntime, Waiting};

/// How often the recorder drains its subscribers.
const POLL: Duration = Duration::from_millis(5);

#[derive(Debug, Parser)]
struct Args {
    #[command(flatten)]
    stage: StageArgs,
    /// The MCAP file to write.
    #[arg(long)]
    output: PathBuf,
    /// Overwrite `--output` if it exists (without it, an existing file is refused).
    #[arg(long, conflicts_with = "continue_run")]
    force: bool,
    /// `--output` names a run that may have begun: write its next segment
    /// (`run.1.mcap`, `run.2.mcap`, ...) if `run.mcap` exists. A restarted
    /// recorder is started with it.
    #[arg(long = "continue")]
    continue_run: bool,
    /// This run replays that recording (`hybrot replay`): noted in `/run/info`,
    /// with `open_loop` set.
    #[arg(long)]
    replay_of: Option<PathBuf>,
    /// The replay's pace, for `/run/info`.
    #[arg(long, requires = "replay_of")]
    replay_speed: Option<String>,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let settings = args.stage.settings()?;
    let output = if args.continue_run {
        hybrot_recording::segments::next_segment(&args.output)
    } else {
        args.output.clone()
    };
    run(&settings, &output, &args)
}

fn run(settings: &Settings, path: &std::path::Path, args: &Args) -> anyhow::Result<()> {
    let force = args.force;
    let mut rt = StageRuntime::start(Stage::Record, settings)?;
    let options = WriterOptions {
        compression: settings.record.compression,
        sample_encoding: settings.record.sample_encoding,
        ..WriterOptions::default()
    };
    let created = if force {
        RecordingWriter::create(path, options.clone())
    } else {
        RecordingWriter::create_new(path, options.clone())
    };
    let mut sink = match created {
        Ok(writer) => Sink::new(writer, path),
        Err(_) if path.exists() && !force => anyhow::bail!(
            "{} exists: refusing to overwrite a recording (pass --force)",
            path.display()
        ),
        // A full or failing disk: the closed loop goes on without a recording,
        // and says so (a recorder that exited would be restarted into it).
        Err(e) => Sink::failed(path, monotonic_ns(), &e),
    };
    if let Some(f) = sink.failure() {
        tracing::error!("{f}; the run goes on unrecorded, every message counted as not written");
    }
    let started_ns = monotonic_ns();
    // `/run/info` names the board, which only the acquisition stage knows once it
    // has opened it: the record waits for its `/acq/card` message (sent before the
    // first sample), or for the first samples, or the end of the run, whichever
    // comes first, and is then written with the time the recorder started.
    let mut run_info = Some(RunInfoRecord {
        hybrot_version: env!("CARGO_PKG_VERSION").to_string(),
        config_file: settings.file.clone(),
        config_toml: settings.text.clone(),
        sample_rate_hz: settings.pipeline.sample_rate_hz,
        channels: settings.pipeline.channels.clone(),
        card: settings.acquire.card.kind().to_string(),
        card_timing: String::new(),
        started_ns,
        classifier: settings.classify.method.name().to_string(),
        model_file: match &settings.classify.method {
            Method::Model(m) => m.path.display().to_string(),
            Method::Threshold => String::new(),
        },
        replay_of: args
            .replay_of
            .as_ref()
            .map_or_else(String::new, |p| p.display().to_string()),
        replay_speed: args.replay_speed.clone().unwrap_or_default(),
        open_loop: args.replay_of.is_some(),
        conversions: Default::default(),
    });
    let card = rt.input::<CardInfo>(service::ACQ_CARD, Rate::Sparse)?;

    let samples = rt.input::<SampleBlock>(service::ACQ_SAMPLES, Rate::Samples)?;
    let labels = rt.input::<LabelBlock>(service::CLASSIFY_LABELS, Rate::Recorded)?;
    // Every other topic is written as it comes, in this order.
    let mut table: Vec<Box<dyn Topic>> = vec![
        Box::new(rt.input::<TruthEvent>(service::TRUTH, Rate::Recorded)?),
        Box::new(rt.input::<BurstEvent>(service::FSM_EVENTS, Rate::Sparse)?),
        Box::new(rt.input::<CycleIntervals>(service::CONTROL_INTERVALS, Rate::Sparse)?),
        Box::new(rt.input::<OscillatorStates>(service::CONTROL_OSCILLATORS, Rate::Recorded)?),
        Box::new(rt.input::<JointTargets>(service::CONTROL_JOINTS, Rate::Recorded)?),
        Box::new(rt.input::<RobotState>(service::ROBOT_STATE, Rate::Recorded)?),
        Box::new(rt.input::<InjectionCommand>(service::CONTROL_COMMANDS, Rate::Sparse)?),
        Box::new(rt.input::<OutputWrite>(service::INJECT_OUTPUT, Rate::Sparse)?),
        Box::new(rt.input::<TrainingStatusMsg>(service::CLASSIFY_TRAINING, Rate::Sparse)?),
    ];
    for s in Stage::ALL {
        table.push(Box::new(
            rt.input::<StageHealth>(&service::health(s.name()), Rate::Health)?,
        ));
    }

    let mut merger = SampleMerger::new(
        settings.pipeline.channels.clone(),
        hybrot_recording::samples_per_record(settings.pipeline.sample_rate_hz),
    );
    let mut runs = LabelRuns::default();
    let mut sample_records = Vec::new();
    let mut label_records = Vec::new();
    let stalls = start_stall_probe();
    let chunk_ns = settings.record.chunk_duration_ms * 1_000_000;
    let mut next_flush = monotonic_ns() + chunk_ns;
    // Each segment begins with the run's `/run/info`, so that it reads alone.
    let info_written = std::cell::RefCell::new(None::<RunInfoRecord>);
    let limits = settings.record.segments;
    let mut opened_ns = started_ns;
    let mut reported = sink.failure().is_some();

    let mut drain =
        |rt: &mut StageRuntime, sink: &mut Sink, final_drain: bool| -> anyhow::Result<()> {
            let now = monotonic_ns();
            while let Some(c) = card.receive()? {
                rt.counters.messages_in += 1;
                if let Some(info) = run_info.as_mut() {
                    info.card = c.description();
                    // Keyed by name, as the writer stores each channel's codes.
                    info.conversions = info
                        .channels
                        .iter()
                        .zip(c.conversions(info.channels.len()))
                        .filter_map(|(name, conv)| conv.map(|conv| (name.clone(), conv)))
                        .collect();
                    info.card_timing = CardTiming::from_u8(c.timing)
                        .map_or("unknown", CardTiming::name)
                        .to_string();
                }
            }
            if run_info.is_some() && (final_drain || samples.has_samples()?) {
                if let Some(info) = run_info.take() {
                    sink.write(&Record::RunInfo(info.clone()), started_ns, started_ns, now);
                    *info_written.borrow_mut() = Some(info);
                }
            }
            while let Some(()) = samples.receive_with(|b| merger.push(b, &mut sample_records))? {
                rt.counters.messages_in += 1;
            }
            while let Some(()) = labels.receive_with(|b| runs.push(b, &mut label_records))? {
                rt.counters.messages_in += 1;
            }
            if final_drain {
                merger.flush(&mut sample_records);
                runs.flush(&mut label_records);
            }
            for r in sample_records.drain(..) {
                rt.counters.last_sample = r.first_sample + r.count as u64 - 1;
                let t = r.t_acq_ns;
                sink.write(&Record::Samples(r), now, t, now);
            }
            for r in label_records.drain(..) {
                sink.write(&Record::Labels(r), now, now, now);
            }
            rt.counters.messages_in += drain_all(&table, sink, now)?;
            while let Ok(r) = stalls.try_recv() {
                let t = r.t_ns;
                sink.write(&Record::Stall(r), now, t, now);
            }
            rt.counters.messages_out = sink.messages_written();
            rt.counters.unwritten = sink.unwritten();
            Ok(())
        };

    let result = run_loop(Waiting::Poll(POLL), &[], |now| {
        drain(&mut rt, &mut sink, false)?;
        if now >= next_flush {
            sink.flush_chunk(now);
            next_flush = now + chunk_ns;
            // At a chunk boundary: what the merger and the label runs still hold
            // goes to the next segment, so nothing is lost or written twice.
            let bytes = std::fs::metadata(sink.path()).map_or(0, |m| m.len());
            // For `hybrot status`: what the run holds and how long the disk lasts.
            rt.counters.recorded_bytes = hybrot_recording::segments_of(&args.output)
                .iter()
                .filter_map(|p| std::fs::metadata(p).ok())
                .map(|m| m.len())
                .sum();
            if let Some(dir) = sink.path().parent() {
                let dir = if dir.as_os_str().is_empty() {
                    std::path::Path::new(".")
                } else {
                    dir
                };
                rt.counters.disk_free_bytes = hybrot_recording::space::free_bytes(dir).unwrap_or(0);
            }
            if sink.failure().is_none() && limits.full(bytes, opened_ns, now) {
                let closed = sink.path().to_path_buf();
                let next = hybrot_recording::segments::next_segment(&args.output);
                let info = info_written.borrow().clone().map(Record::RunInfo);
                sink.start_segment(
                    &next,
                    options.clone(),
                    info.as_ref().map(|r| (r, started_ns)),
                    now,
                );
                tracing::info!(
                    "segment {} closed ({bytes} bytes); next: {}",
                    closed.display(),
                    next.display()
                );
                opened_ns = now;
            }
        }
        if !reported {
            if let Some(f) = sink.failure() {
                tracing::error!(
                    "{f}; recording stopped after {} messages, the run goes on and every \
                     message from now on is counted as not written (health: unwritten)",
                    sink.messages_written()
                );
                reported = true;
            }
        }
        Ok(Next::WaitUntil(Some(rt.health_tick(now)?.min(next_flush))))
    });
    // Whatever ended the loop, keep what arrived and close the file properly.
    let drained = drain(&mut rt, &mut sink, true);
    rt.publish_health(monotonic_ns())?;
    let written = sink.messages_written();
    let unwritten = sink.unwritten();
    let segment = sink.path().to_path_buf();
    let failure = sink
        .finish(monotonic_ns())
        .context("finishing the recording")?;
    result?;
    drained?;
    match failure {
        None => {
            tracing::info!("recorded {written} messages to {}", segment.display());
            Ok(())
        }
        Some(f) => anyhow::bail!(
            "{f}: the recording holds {written} messages written before it; \
             {unwritten} messages were not written"
        ),
    }
}
