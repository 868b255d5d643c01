//! One conversion per payload: what each iceoryx2 message becomes in the
//! recording ([`Record`]) and the publish time it is filed under. The recorder
//! is then a table of topics ([`crate::topics`]); sample blocks and labels,
//! which are merged before they are written, are [`crate::blocks`]'.

use hybrot_ipc_schema::{
    BurstEvent, CommandKind, CycleIntervals, InjectionCommand, OutputWrite, Stage, StageHealth,
    TraceHeader, TrainingStatusMsg, TruthEvent, TruthKind, WriteReason, NO_SAMPLE,
};
use hybrot_recording::{
    BurstEventRecord, CommandRecord, HealthRecord, IntervalsRecord, OutputRecord, Record,
    StampRecord, TraceRecord, TrainingRecord, TruthBurstRecord, TruthSpikeRecord,
};

use crate::blocks::neuron_name;

mod robot;

/// A payload the recorder writes as it comes.
pub trait Recordable {
    /// The record, and its publish time (ns) given the time `now_ns` it was
    /// received (a payload without a stamp of its own is filed under `now_ns`).
    fn record(&self, now_ns: u64) -> (Record, u64);
}

pub fn trace_record(t: &TraceHeader) -> TraceRecord {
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

pub(crate) fn optional(sample: u64) -> Option<u64> {
    (sample != NO_SAMPLE).then_some(sample)
}

impl Recordable for TruthEvent {
    fn record(&self, now_ns: u64) -> (Record, u64) {
        let record = if self.kind == TruthKind::Spike as u8 {
            Record::TruthSpike(TruthSpikeRecord {
                neuron: neuron_name(self.neuron),
                sample: self.sample,
            })
        } else {
            Record::TruthBurst(TruthBurstRecord {
                neuron: neuron_name(self.neuron),
                onset_sample: self.sample,
                offset_sample: self.offset_sample,
            })
        };
        (record, now_ns)
    }
}

impl Recordable for BurstEvent {
    fn record(&self, _now_ns: u64) -> (Record, u64) {
        let record = Record::Event(BurstEventRecord {
            seq: self.seq,
            neuron: neuron_name(self.neuron),
            onset_sample: self.onset_sample,
            decided_sample: self.decided_sample,
            t_acq_onset_ns: self.t_acq_onset_ns,
            t_acq_ns: self.t_acq_ns,
            t_pub_ns: self.t_pub_ns,
            trace: trace_record(&self.trace),
        });
        (record, self.t_pub_ns)
    }
}

impl Recordable for CycleIntervals {
    fn record(&self, now_ns: u64) -> (Record, u64) {
        let pub_ns = self.trace.stamps().last().map_or(now_ns, |s| s.pub_ns);
        let record = Record::Intervals(IntervalsRecord {
            cycle_onset_sample: self.cycle_onset_sample,
            py_onset_sample: self.py_onset_sample,
            pd_onset_sample: self.pd_onset_sample,
            next_lp_onset_sample: self.next_lp_onset_sample,
            period_s: self.period_s,
            lp_pd_s: self.lp_pd_s,
            py_pd_s: self.py_pd_s,
            trace: trace_record(&self.trace),
        });
        (record, pub_ns)
    }
}

impl Recordable for InjectionCommand {
    fn record(&self, now_ns: u64) -> (Record, u64) {
        let kind = match CommandKind::from_u8(self.kind) {
            Some(CommandKind::Heartbeat) => "heartbeat",
            Some(CommandKind::Pulse) => "pulse",
            Some(CommandKind::Level) => "level",
            None => "unknown",
        };
        let cause = optional(self.cause_onset_sample);
        let record = Record::Command(CommandRecord {
            seq: self.seq,
            kind: kind.to_string(),
            current_na: self.current_na,
            duration_ns: self.duration_ns,
            cause_onset_sample: cause,
            t_acq_onset_ns: cause.map(|_| self.t_acq_onset_ns),
            trace: trace_record(&self.trace),
        });
        (record, now_ns)
    }
}

impl Recordable for OutputWrite {
    fn record(&self, _now_ns: u64) -> (Record, u64) {
        let cause = optional(self.cause_onset_sample);
        let record = Record::Output(OutputRecord {
            seq: self.seq,
            current_na: self.current_na,
            volts: self.volts,
            channel: self.channel,
            t_write_ns: self.t_write_ns,
            cause_onset_sample: cause,
            t_acq_onset_ns: cause.map(|_| self.t_acq_onset_ns),
            clamped: self.clamped != 0,
            reason: WriteReason::from_u8(self.reason)
                .map_or("unknown", WriteReason::name)
                .to_string(),
            trace: trace_record(&self.trace),
        });
        (record, self.t_write_ns)
    }
}

impl Recordable for TrainingStatusMsg {
    fn record(&self, now_ns: u64) -> (Record, u64) {
        let stamp = |ns: u64| (ns != 0).then_some(ns);
        let record = Record::Training(TrainingRecord {
            phase: self.phase_name().to_string(),
            train_first_sample: self.train_first_sample,
            train_last_sample: optional(self.train_last_sample),
            training_started_ns: stamp(self.training_started_ns),
            trained_ns: stamp(self.trained_ns),
            switched_ns: stamp(self.switched_ns),
            switched_sample: optional(self.switched_sample),
            confidence: self.confidence.to_vec(),
            min_confidence: self.min_confidence,
            reason: self.reason(),
        });
        (record, now_ns)
    }
}

impl Recordable for StageHealth {
    fn record(&self, _now_ns: u64) -> (Record, u64) {
        let record = Record::Health(HealthRecord {
            stage: Stage::from_u8(self.stage)
                .map_or("unknown", |s| s.name())
                .to_string(),
            pid: self.pid,
            t_ns: self.t_ns,
            uptime_ns: self.uptime_ns,
            messages_in: self.messages_in,
            messages_out: self.messages_out,
            drops: self.drops,
            missed_deadlines: self.missed_deadlines,
            ring_overflows: self.ring_overflows,
            card_overruns: self.card_overruns,
            clock_drift_ppm: self.clock_drift_ppb as f64 / 1000.0,
            restarts: self.restarts,
            last_sample: self.last_sample,
            unwritten: self.unwritten,
            latency_count: self.latency_count,
            latency_p50_ns: self.latency_p50_ns,
            latency_p99_ns: self.latency_p99_ns,
            latency_max_ns: self.latency_max_ns,
            recorded_bytes: self.recorded_bytes,
            disk_free_bytes: self.disk_free_bytes,
        });
        (record, self.t_ns)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    #[test]
    fn an_event_keeps_its_trace_and_is_filed_under_its_publish_time() {
        let mut trace = TraceHeader::new(41, 4_100);
        trace.push_stamp(Stage::Window, 5_000, 5_500);
        let e = BurstEvent {
            trace,
            seq: 3,
            neuron: hybrot_ipc_schema::Label::Pd.as_u8(),
            onset_sample: 40,
            decided_sample: 41,
            t_acq_onset_ns: 4_000,
            t_acq_ns: 4_100,
            t_pub_ns: 9_000,
            ..BurstEvent::default()
        };
        let (record, t) = e.record(123);
        assert_eq!(t, 9_000);
        let Record::Event(r) = record else {
            panic!("{record:?}")
        };
        assert_eq!((r.neuron.as_str(), r.onset_sample, r.seq), ("PD", 40, 3));
        assert_eq!(r.trace.origin_sample, 41);
        assert_eq!(r.trace.stamps[0].stage, "window");
        assert_eq!(
            (r.trace.stamps[0].recv_ns, r.trace.stamps[0].pub_ns),
            (5_000, 5_500)
        );
    }

    #[test]
    fn an_output_without_a_cause_records_none_and_its_reason_by_name() {
        let o = OutputWrite {
            cause_onset_sample: NO_SAMPLE,
            reason: WriteReason::Watchdog as u8,
            t_write_ns: 77,
            clamped: 1,
            ..OutputWrite::default()
        };
        let (record, t) = o.record(5);
        assert_eq!(t, 77);
        let Record::Output(r) = record else {
            panic!("{record:?}")
        };
        assert_eq!((r.cause_onset_sample, r.t_acq_onset_ns), (None, None));
        assert_eq!(r.reason, WriteReason::Watchdog.name());
        assert!(r.clamped);
    }

    #[test]
    fn a_command_without_its_own_stamp_is_filed_when_it_arrived() {
        let c = InjectionCommand {
            kind: CommandKind::Pulse as u8,
            cause_onset_sample: 10,
            t_acq_onset_ns: 1_000,
            ..InjectionCommand::default()
        };
        let (record, t) = c.record(42);
        assert_eq!(t, 42);
        let Record::Command(r) = record else {
            panic!("{record:?}")
        };
        assert_eq!((r.kind.as_str(), r.cause_onset_sample), ("pulse", Some(10)));
        assert_eq!(r.t_acq_onset_ns, Some(1_000));
    }
}
