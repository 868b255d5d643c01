//! `hybrot-record`: subscribes to every service and writes one MCAP file per
//! run (one segment per recorder process: a restarted recorder is started with
//! `--continue` and writes `run.1.mcap`, ..., beginning with the services'
//! history, so the segments together hold what was published), off the hot path (it polls every few ms instead of being woken per
//! message). Chunks are closed and flushed every `chunk_duration_ms`, so a
//! recorder killed with -9 loses at most that much.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use clap::Parser;
use hybrot_config::{Method, Settings};
use hybrot_ipc_schema::{
    service, BurstEvent, CardInfo, CardTiming, CommandKind, CycleIntervals, InjectionCommand,
    JointTargets, LabelBlock, LabelRotation, OscillatorStates, OutputWrite, RobotState,
    SampleBlock, Stage, StageHealth, TraceHeader, TrainingStatusMsg, TruthEvent, TruthKind,
    WriteReason, NO_SAMPLE,
};
use hybrot_recording::{
    BurstEventRecord, CommandRecord, HealthRecord, IntervalsRecord, JointsRecord, OscillatorRecord,
    OscillatorsRecord, OutputRecord, Record, RecordingWriter, RobotStateRecord, RunInfoRecord,
    StallRecord, StampRecord, TraceRecord, TrainingRecord, TruthBurstRecord, TruthSpikeRecord,
    WriterOptions,
};
use hybrot_runtime::{monotonic_ns, run_loop, Input, Next, Rate, StageArgs, StageRuntime, Waiting};

mod blocks;
use blocks::{neuron_name, LabelRuns, SampleMerger};

/// Period of the stall probe: it sleeps this long and measures how late it wakes.
const PROBE_PERIOD_NS: u64 = 1_000_000;

/// Starts the stall probe: a thread that sleeps `PROBE_PERIOD_NS` at a time
/// and, once a second, reports how late it woke. On this project's CI VM
/// threads stall for tens of ms now and then; the recording carries that
/// baseline so every tail figure can be read beside it.
fn start_stall_probe() -> std::sync::mpsc::Receiver<StallRecord> {
    let (tx, rx) = std::sync::mpsc::channel();
    let spawned = std::thread::Builder::new()
        .name("hybrot-stall-probe".into())
        .spawn(move || {
            hybrot_runtime::clock::tighten_timer_slack();
            loop {
                let start = monotonic_ns();
                let mut next = start;
                let mut r = StallRecord {
                    t_ns: 0,
                    period_ns: PROBE_PERIOD_NS,
                    wakeups: 0,
                    late_over_1ms: 0,
                    late_total_ns: 0,
                    max_late_ns: 0,
                    span_ns: 0,
                };
                while next < start + 1_000_000_000 {
                    next += PROBE_PERIOD_NS;
                    hybrot_runtime::clock::sleep_until(next);
                    let now = monotonic_ns();
                    let late = now.saturating_sub(next);
                    r.wakeups += 1;
                    r.max_late_ns = r.max_late_ns.max(late);
                    if late > 1_000_000 {
                        r.late_over_1ms += 1;
                        r.late_total_ns += late;
                    }
                    // After a stall, start counting again from now rather than
                    // replaying the missed periods.
                    next = next.max(now);
                }
                r.t_ns = monotonic_ns();
                r.span_ns = r.t_ns - start;
                if tx.send(r).is_err() {
                    return;
                }
            }
        });
    if let Err(e) = spawned {
        tracing::warn!("no stall probe ({e}); the recording will lack /run/stalls");
    }
    rx
}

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

fn trace_record(t: &TraceHeader) -> TraceRecord {
    TraceRecord {
        origin_sample: t.origin_sample,
        t_acq_ns: t.t_acq_ns,
        stamps: t
            .stamps()
            .iter()
            .map(|s| StampRecord {
                stage: Stage::from_u8(s.stage)
                    .map_or("unknown", |st| st.name())
                    .to_string(),
                recv_ns: s.recv_ns,
                pub_ns: s.pub_ns,
            })
            .collect(),
    }
}

fn rotation_name(v: u8) -> String {
    LabelRotation::from_u8(v)
        .map_or("unknown", LabelRotation::name)
        .to_string()
}

fn oscillators_record(o: &OscillatorStates) -> OscillatorsRecord {
    let osc = |i: usize| OscillatorRecord {
        phase_rad: o.phase_rad[i],
        r: o.r[i],
        x: o.x[i],
        theta: o.theta[i],
        amplitude_multiple: o.amplitude_multiples[i],
    };
    OscillatorsRecord {
        seq: o.seq,
        rotation: rotation_name(o.rotation),
        t_ns: o.t_ns,
        dt_s: o.dt_s,
        cycles: o.cycles,
        calibrated: o.calibrated != 0,
        frequency_multiple: o.frequency_multiple,
        hip: osc(0),
        knee1: osc(1),
        knee2: osc(2),
        trace: trace_record(&o.trace),
    }
}

fn joints_record(j: &JointTargets) -> JointsRecord {
    JointsRecord {
        seq: j.seq,
        rotation: rotation_name(j.rotation),
        t_ns: j.t_ns,
        calibrated: j.calibrated != 0,
        hip_left_rad: j.hip_left_rad,
        hip_right_rad: j.hip_right_rad,
        knee1_rad: j.knee1_rad,
        knee2_rad: j.knee2_rad,
        trace: trace_record(&j.trace),
    }
}

fn robot_state_record(r: &RobotState) -> RobotStateRecord {
    RobotStateRecord {
        seq: r.seq,
        rotation: rotation_name(r.rotation),
        source: match r.source {
            0 => "sim",
            1 => "udp",
            _ => "unknown",
        }
        .to_string(),
        t_ns: r.t_ns,
        joint_seq: optional(r.joint_seq),
        fallen: r.fallen != 0,
        falls: r.falls,
        gyro_rad: r.gyro_rad,
        servo_hip_left_rad: r.servo_rad[0],
        servo_hip_right_rad: r.servo_rad[1],
        servo_knee_left_rad: r.servo_rad[2],
        servo_knee_right_rad: r.servo_rad[3],
        x_m: r.x_m,
        y_m: r.y_m,
        distance_m: r.distance_m,
        trace: trace_record(&r.trace),
    }
}

fn optional(sample: u64) -> Option<u64> {
    (sample != NO_SAMPLE).then_some(sample)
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
        RecordingWriter::create(path, options)
    } else {
        RecordingWriter::create_new(path, options)
    };
    let mut writer = created.with_context(|| {
        if path.exists() && !force {
            format!(
                "{} exists: refusing to overwrite a recording (pass --force)",
                path.display()
            )
        } else {
            format!("creating {}", path.display())
        }
    })?;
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
    });
    let card = rt.input::<CardInfo>(service::ACQ_CARD, Rate::Sparse)?;

    let samples = rt.input::<SampleBlock>(service::ACQ_SAMPLES, Rate::Samples)?;
    let truth = rt.input::<TruthEvent>(service::TRUTH, Rate::Recorded)?;
    let labels = rt.input::<LabelBlock>(service::CLASSIFY_LABELS, Rate::Recorded)?;
    let events = rt.input::<BurstEvent>(service::FSM_EVENTS, Rate::Sparse)?;
    let intervals = rt.input::<CycleIntervals>(service::CONTROL_INTERVALS, Rate::Sparse)?;
    let commands = rt.input::<InjectionCommand>(service::CONTROL_COMMANDS, Rate::Sparse)?;
    let oscillators = rt.input::<OscillatorStates>(service::CONTROL_OSCILLATORS, Rate::Recorded)?;
    let joints = rt.input::<JointTargets>(service::CONTROL_JOINTS, Rate::Recorded)?;
    let robot_states = rt.input::<RobotState>(service::ROBOT_STATE, Rate::Recorded)?;
    let outputs = rt.input::<OutputWrite>(service::INJECT_OUTPUT, Rate::Sparse)?;
    let training = rt.input::<TrainingStatusMsg>(service::CLASSIFY_TRAINING, Rate::Sparse)?;
    let health: Vec<Input<StageHealth>> = Stage::ALL
        .iter()
        .map(|s| rt.input::<StageHealth>(&service::health(s.name()), Rate::Health))
        .collect::<Result<_, _>>()?;

    let mut merger = SampleMerger::new(settings.pipeline.channels.clone());
    let mut runs = LabelRuns::default();
    let mut sample_records = Vec::new();
    let mut label_records = Vec::new();
    let stalls = start_stall_probe();
    let chunk_ns = settings.record.chunk_duration_ms * 1_000_000;
    let mut next_flush = monotonic_ns() + chunk_ns;

    let mut drain = |rt: &mut StageRuntime,
                     writer: &mut RecordingWriter,
                     final_drain: bool|
     -> anyhow::Result<()> {
        let now = monotonic_ns();
        while let Some(c) = card.receive()? {
            rt.counters.messages_in += 1;
            if let Some(info) = run_info.as_mut() {
                info.card = c.description();
                info.card_timing = CardTiming::from_u8(c.timing)
                    .map_or("unknown", CardTiming::name)
                    .to_string();
            }
        }
        if run_info.is_some() && (final_drain || samples.has_samples()?) {
            if let Some(info) = run_info.take() {
                writer.write(&Record::RunInfo(info), started_ns, started_ns)?;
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
            writer.write(&Record::Samples(r), now, t)?;
        }
        for r in label_records.drain(..) {
            writer.write(&Record::Labels(r), now, now)?;
        }
        while let Some(t) = truth.receive()? {
            rt.counters.messages_in += 1;
            let record = if t.kind == TruthKind::Spike as u8 {
                Record::TruthSpike(TruthSpikeRecord {
                    neuron: neuron_name(t.neuron),
                    sample: t.sample,
                })
            } else {
                Record::TruthBurst(TruthBurstRecord {
                    neuron: neuron_name(t.neuron),
                    onset_sample: t.sample,
                    offset_sample: t.offset_sample,
                })
            };
            writer.write(&record, now, now)?;
        }
        while let Some(e) = events.receive()? {
            rt.counters.messages_in += 1;
            let record = Record::Event(BurstEventRecord {
                seq: e.seq,
                neuron: neuron_name(e.neuron),
                onset_sample: e.onset_sample,
                decided_sample: e.decided_sample,
                t_acq_onset_ns: e.t_acq_onset_ns,
                t_acq_ns: e.t_acq_ns,
                t_pub_ns: e.t_pub_ns,
                trace: trace_record(&e.trace),
            });
            writer.write(&record, now, e.t_pub_ns)?;
        }
        while let Some(c) = intervals.receive()? {
            rt.counters.messages_in += 1;
            let pub_ns = c.trace.stamps().last().map_or(now, |s| s.pub_ns);
            let record = Record::Intervals(IntervalsRecord {
                cycle_onset_sample: c.cycle_onset_sample,
                py_onset_sample: c.py_onset_sample,
                pd_onset_sample: c.pd_onset_sample,
                next_lp_onset_sample: c.next_lp_onset_sample,
                period_s: c.period_s,
                lp_pd_s: c.lp_pd_s,
                py_pd_s: c.py_pd_s,
                trace: trace_record(&c.trace),
            });
            writer.write(&record, now, pub_ns)?;
        }
        while let Some(o) = oscillators.receive()? {
            rt.counters.messages_in += 1;
            writer.write(&Record::Oscillators(oscillators_record(&o)), now, o.t_ns)?;
        }
        while let Some(j) = joints.receive()? {
            rt.counters.messages_in += 1;
            writer.write(&Record::Joints(joints_record(&j)), now, j.t_ns)?;
        }
        while let Some(r) = robot_states.receive()? {
            rt.counters.messages_in += 1;
            writer.write(&Record::RobotState(robot_state_record(&r)), now, r.t_ns)?;
        }
        while let Some(c) = commands.receive()? {
            rt.counters.messages_in += 1;
            let kind = match CommandKind::from_u8(c.kind) {
                Some(CommandKind::Heartbeat) => "heartbeat",
                Some(CommandKind::Pulse) => "pulse",
                Some(CommandKind::Level) => "level",
                None => "unknown",
            };
            let cause = optional(c.cause_onset_sample);
            let record = Record::Command(CommandRecord {
                seq: c.seq,
                kind: kind.to_string(),
                current_na: c.current_na,
                duration_ns: c.duration_ns,
                cause_onset_sample: cause,
                t_acq_onset_ns: cause.map(|_| c.t_acq_onset_ns),
                trace: trace_record(&c.trace),
            });
            writer.write(&record, now, now)?;
        }
        while let Some(o) = outputs.receive()? {
            rt.counters.messages_in += 1;
            let cause = optional(o.cause_onset_sample);
            let record = Record::Output(OutputRecord {
                seq: o.seq,
                current_na: o.current_na,
                volts: o.volts,
                channel: o.channel,
                t_write_ns: o.t_write_ns,
                cause_onset_sample: cause,
                t_acq_onset_ns: cause.map(|_| o.t_acq_onset_ns),
                clamped: o.clamped != 0,
                reason: WriteReason::from_u8(o.reason)
                    .map_or("unknown", WriteReason::name)
                    .to_string(),
                trace: trace_record(&o.trace),
            });
            writer.write(&record, now, o.t_write_ns)?;
        }
        while let Some(t) = training.receive()? {
            rt.counters.messages_in += 1;
            let known = |v: u64| (v != NO_SAMPLE).then_some(v);
            let stamp = |ns: u64| (ns != 0).then_some(ns);
            let record = Record::Training(TrainingRecord {
                phase: t.phase_name().to_string(),
                train_first_sample: t.train_first_sample,
                train_last_sample: known(t.train_last_sample),
                training_started_ns: stamp(t.training_started_ns),
                trained_ns: stamp(t.trained_ns),
                switched_ns: stamp(t.switched_ns),
                switched_sample: known(t.switched_sample),
                confidence: t.confidence.to_vec(),
                min_confidence: t.min_confidence,
                reason: t.reason(),
            });
            writer.write(&record, now, now)?;
        }
        for input in &health {
            while let Some(h) = input.receive()? {
                rt.counters.messages_in += 1;
                let record = Record::Health(HealthRecord {
                    stage: Stage::from_u8(h.stage)
                        .map_or("unknown", |s| s.name())
                        .to_string(),
                    pid: h.pid,
                    t_ns: h.t_ns,
                    uptime_ns: h.uptime_ns,
                    messages_in: h.messages_in,
                    messages_out: h.messages_out,
                    drops: h.drops,
                    missed_deadlines: h.missed_deadlines,
                    ring_overflows: h.ring_overflows,
                    card_overruns: h.card_overruns,
                    clock_drift_ppm: h.clock_drift_ppb as f64 / 1000.0,
                    restarts: h.restarts,
                    last_sample: h.last_sample,
                });
                writer.write(&record, now, h.t_ns)?;
            }
        }
        while let Ok(r) = stalls.try_recv() {
            let t = r.t_ns;
            writer.write(&Record::Stall(r), now, t)?;
        }
        rt.counters.messages_out = writer.messages_written();
        Ok(())
    };

    let result = run_loop(Waiting::Poll(POLL), &[], |now| {
        drain(&mut rt, &mut writer, false)?;
        if now >= next_flush {
            writer.flush_chunk()?;
            next_flush = now + chunk_ns;
        }
        Ok(Next::WaitUntil(Some(rt.health_tick(now)?.min(next_flush))))
    });
    // Whatever ended the loop, keep what arrived and close the file properly.
    let drained = drain(&mut rt, &mut writer, true);
    rt.publish_health(monotonic_ns())?;
    let written = writer.messages_written();
    writer.finish().context("finishing the recording")?;
    tracing::info!("recorded {written} messages to {}", path.display());
    result?;
    drained
}
