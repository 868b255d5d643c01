//! The output guard (the analog output set to 0 V when the injection stage
//! dies) and what acquisition publishes besides samples: the guard's writes,
//! the ground truth of a simulated preparation, the sampler's counters.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use anyhow::Context;
use hybrot_config::Settings;
use hybrot_ipc_schema::{
    OutputWrite, Stage, TraceHeader, TruthEvent, TruthKind, WriteReason, NO_SAMPLE,
};
use hybrot_preparation::synthetic::TruthRecord;
use hybrot_runtime::{liveness, monotonic_ns, signals, StageRuntime};

use crate::sampler::SamplerStats;

/// The output guard: a thread that waits, on the injection stage's lock, for that
/// stage to die, and then sets the output to 0 V from here (a dead process cannot,
/// and a DAC holds its last value). Its writes come back as times, which the main
/// thread publishes on `/inject/output` with reason "guard". In normal operation it
/// never writes: the supervisor stops acquisition before injection.
pub fn spawn_output_guard(
    settings: &Settings,
    prefix: &str,
    replaying: bool,
) -> anyhow::Result<crossbeam_channel::Receiver<u64>> {
    let mut output = if replaying {
        hybrot_cards::open_replay_output(prefix)
    } else {
        hybrot_cards::open_output(settings, prefix)
    }
    .context("opening the analog output for the guard")?;
    let channel = settings.inject.output_channel;
    let (tx, rx) = crossbeam_channel::bounded::<u64>(64);
    let prefix = prefix.to_string();
    std::thread::Builder::new()
        .name("hybrot-guard".into())
        .spawn(move || {
            hybrot_cards::guard_output(
                output.as_mut(),
                channel,
                || liveness::is_alive(&prefix, Stage::Inject).unwrap_or(false),
                || {
                    if let Err(e) = liveness::wait_for_death(&prefix, Stage::Inject) {
                        tracing::error!("output guard: {e}");
                    }
                },
                || !signals::termination_requested(),
                monotonic_ns,
                |zeroed| match zeroed {
                    Ok(t) => {
                        tracing::warn!("hybrot-inject died: the guard set the output to 0 V");
                        let _ = tx.try_send(t);
                    }
                    Err(e) => tracing::error!("hybrot-inject died and the guard failed: {e}"),
                },
            )
        })
        .context("spawning the output guard")?;
    Ok(rx)
}

pub fn publish_guard_writes(
    events: &crossbeam_channel::Receiver<u64>,
    out: &mut hybrot_runtime::Output<OutputWrite>,
    settings: &Settings,
) -> anyhow::Result<()> {
    while let Ok(t_write_ns) = events.try_recv() {
        out.send(&OutputWrite {
            trace: TraceHeader::new(NO_SAMPLE, 0),
            seq: 0,
            current_na: 0.0,
            volts: 0.0,
            t_write_ns,
            cause_onset_sample: NO_SAMPLE,
            t_acq_onset_ns: 0,
            channel: settings.inject.output_channel as u32,
            clamped: 0,
            reason: WriteReason::Guard.as_u8(),
            _reserved: [0; 2],
        })?;
    }
    Ok(())
}

pub fn sync_counters(rt: &mut StageRuntime, stats: &SamplerStats) {
    rt.counters.missed_deadlines = stats.missed_deadlines.load(Ordering::Relaxed);
    rt.counters.ring_overflows = stats.ring_overflows.load(Ordering::Relaxed)
        + stats.truth_overflows.load(Ordering::Relaxed);
    rt.counters.card_overruns = stats.card_overruns.load(Ordering::Relaxed);
    rt.counters.clock_drift_ppb = stats.clock_drift_ppb.load(Ordering::Relaxed);
}

pub fn publish_truth(
    rx: &mut rtrb::Consumer<TruthRecord>,
    out: &mut hybrot_runtime::Output<TruthEvent>,
    rt: &mut StageRuntime,
    enabled: bool,
) -> anyhow::Result<()> {
    while let Ok(t) = rx.pop() {
        if !enabled {
            continue;
        }
        out.send(&truth_event(t))?;
        rt.counters.messages_out += 1;
    }
    Ok(())
}

/// The wire form of a ground-truth record.
pub fn truth_event(t: TruthRecord) -> TruthEvent {
    {
        match t {
            TruthRecord::Spike { neuron, sample } => TruthEvent {
                kind: TruthKind::Spike as u8,
                neuron: neuron.as_u8(),
                _reserved: [0; 6],
                sample,
                offset_sample: sample,
            },
            TruthRecord::Burst {
                neuron,
                onset_sample,
                offset_sample,
            } => TruthEvent {
                kind: TruthKind::Burst as u8,
                neuron: neuron.as_u8(),
                _reserved: [0; 6],
                sample: onset_sample,
                offset_sample,
            },
        }
    }
}

/// The card's ground truth on its way to the publisher: a sink for the card
/// (records shifted by this process's first index, so a restart numbers on;
/// a full ring counts an overflow) and the ring's other end.
pub fn truth_ring(
    stats: Arc<SamplerStats>,
    first_index: Arc<AtomicU64>,
) -> (hybrot_cards::TruthSink, rtrb::Consumer<TruthRecord>) {
    let (mut tx, rx) = rtrb::RingBuffer::<TruthRecord>::new(16_384);
    let sink = Box::new(move |t: TruthRecord| {
        let base = first_index.load(Ordering::Relaxed);
        if tx.push(t.shifted(base)).is_err() {
            stats.truth_overflows.fetch_add(1, Ordering::Relaxed);
        }
    });
    (sink, rx)
}
