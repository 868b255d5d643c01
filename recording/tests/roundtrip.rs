//! Writer → reader round trips, damage handling and crash (truncation) safety.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::path::Path;

use hybrot_algo::codes::CodeConversion;
use hybrot_recording::*;

fn trace(origin: u64, stages: &[&str]) -> TraceRecord {
    let t0 = origin * 100_000;
    TraceRecord {
        origin_sample: origin,
        t_acq_ns: t0,
        stamps: stages
            .iter()
            .enumerate()
            .map(|(i, s)| StampRecord {
                stage: s.to_string(),
                recv_ns: t0 + 10_000 * i as u64,
                pub_ns: t0 + 10_000 * i as u64 + 5_000,
            })
            .collect(),
    }
}

/// One batch of records of every kind; batch `i` covers samples 100i..100i+99.
fn batch(i: u64) -> Vec<Record> {
    let first = i * 100;
    let neuron = ["LP", "PY", "PD"][(i % 3) as usize];
    let mut records = vec![
        Record::Samples(SamplesRecord {
            first_sample: first,
            count: 100,
            t_first_ns: first * 100_000,
            t_acq_ns: (first + 99) * 100_000,
            channels: BTreeMap::from([
                (
                    "extracellular".to_string(),
                    (0..100)
                        .map(|k| ((first + k) as f32 * 0.01).sin())
                        .collect(),
                ),
                ("intracellular".to_string(), vec![i as f32 * 0.5; 100]),
            ]),
        }),
        Record::Labels(LabelRunRecord {
            neuron: neuron.into(),
            first_sample: first,
            last_sample: first + 99,
        }),
        Record::Event(BurstEventRecord {
            seq: i,
            neuron: neuron.into(),
            onset_sample: first + 10,
            decided_sample: first + 30,
            t_acq_onset_ns: (first + 10) * 100_000,
            t_acq_ns: (first + 30) * 100_000,
            t_pub_ns: (first + 30) * 100_000 + 45_000,
            trace: trace(first + 30, &["acquire", "window", "classify", "fsm"]),
        }),
        Record::Command(CommandRecord {
            seq: i,
            kind: "pulse".into(),
            current_na: 2.5,
            duration_ns: 1_000_000,
            cause_onset_sample: Some(first + 10),
            t_acq_onset_ns: Some((first + 10) * 100_000),
            trace: trace(
                first + 30,
                &["acquire", "window", "classify", "fsm", "control"],
            ),
        }),
        Record::Output(OutputRecord {
            seq: i,
            current_na: 2.5,
            volts: 0.25,
            channel: 1,
            t_write_ns: (first + 31) * 100_000,
            cause_onset_sample: if i.is_multiple_of(2) {
                Some(first + 10)
            } else {
                None
            },
            t_acq_onset_ns: if i.is_multiple_of(2) {
                Some((first + 10) * 100_000)
            } else {
                None
            },
            clamped: i.is_multiple_of(5),
            reason: if i.is_multiple_of(2) {
                "command"
            } else {
                "pulse-end"
            }
            .into(),
            trace: trace(
                first + 30,
                &["acquire", "window", "classify", "fsm", "control", "inject"],
            ),
        }),
        Record::TruthSpike(TruthSpikeRecord {
            neuron: neuron.into(),
            sample: first + 12,
        }),
        Record::TruthBurst(TruthBurstRecord {
            neuron: neuron.into(),
            onset_sample: first + 9,
            offset_sample: first + 60,
        }),
    ];
    // The robot's records, one of each per batch, the second robot rotated.
    let rotation = if i.is_multiple_of(2) {
        "none"
    } else {
        "forward"
    };
    let osc = |k: u64| OscillatorRecord {
        phase_rad: (i + k) as f64 * 0.5,
        r: 0.25,
        x: 0.0,
        theta: 0.125,
        amplitude_multiple: 1.0,
    };
    records.push(Record::Oscillators(OscillatorsRecord {
        seq: i,
        rotation: rotation.into(),
        t_ns: first * 100_000,
        dt_s: 0.01,
        cycles: i / 3,
        calibrated: i >= 3,
        frequency_multiple: 1.0 + i as f64 / 8.0,
        hip: osc(0),
        knee1: osc(1),
        knee2: osc(2),
        trace: trace(first, &["control"]),
    }));
    records.push(Record::Joints(JointsRecord {
        seq: i,
        rotation: rotation.into(),
        t_ns: first * 100_000,
        calibrated: i >= 3,
        hip_left_rad: 0.125,
        hip_right_rad: -0.125,
        knee1_rad: 0.25,
        knee2_rad: -0.5,
        trace: trace(first, &["control"]),
    }));
    records.push(Record::RobotState(RobotStateRecord {
        seq: i,
        rotation: rotation.into(),
        source: "sim".into(),
        t_ns: first * 100_000 + 1,
        joint_seq: i.checked_sub(1),
        fallen: i % 2 == 1,
        falls: i / 2,
        gyro_rad: -0.375,
        servo_hip_left_rad: 0.125,
        servo_hip_right_rad: -0.125,
        servo_knee_left_rad: 0.25,
        servo_knee_right_rad: -0.5,
        x_m: 0.0625 * i as f64,
        y_m: 0.09375,
        distance_m: 0.03125 * i as f64,
        trace: trace(first, &["control", "robot"]),
    }));
    for stage in ["acquire", "fsm", "record"] {
        records.push(Record::Health(HealthRecord {
            stage: stage.into(),
            pid: 1000,
            t_ns: first * 100_000,
            uptime_ns: first * 100_000,
            messages_in: i,
            messages_out: i,
            drops: 0,
            missed_deadlines: 0,
            ring_overflows: 0,
            card_overruns: 0,
            clock_drift_ppm: 0.0,
            restarts: 0,
            last_sample: first + 99,
            unwritten: 0,
            latency_count: 0,
            latency_p50_ns: 0,
            latency_p99_ns: 0,
            latency_max_ns: 0,
            recorded_bytes: 0,
            disk_free_bytes: 0,
        }));
    }
    if i % 4 == 1 {
        records.push(Record::Stall(StallRecord {
            t_ns: first,
            period_ns: 1_000_000,
            wakeups: 990,
            late_over_1ms: i,
            late_total_ns: i * 3_000_000,
            max_late_ns: 3_000_000,
            span_ns: 1_000_000_000,
        }));
    }
    if i % 3 == 2 {
        records.push(Record::Intervals(IntervalsRecord {
            cycle_onset_sample: first - 190,
            py_onset_sample: first - 90,
            pd_onset_sample: first + 10,
            next_lp_onset_sample: first + 110,
            period_s: 0.03,
            lp_pd_s: 0.02,
            py_pd_s: 0.01,
            trace: trace(
                first + 110,
                &["acquire", "window", "classify", "fsm", "control"],
            ),
        }));
    }
    records
}

fn run_info() -> Record {
    Record::RunInfo(RunInfoRecord {
        hybrot_version: "0.1.0".into(),
        config_file: "hybrot.toml".into(),
        config_toml: "[acquire]\nrate = 10000\n".into(),
        sample_rate_hz: 10_000.0,
        channels: vec!["extracellular".into(), "intracellular".into()],
        card: "simulated".into(),
        card_timing: "software".to_string(),
        started_ns: 1,
        classifier: "threshold".into(),
        model_file: String::new(),
        // The intracellular values (i / 2) are the codes i of this conversion;
        // the extracellular sine is no converter's, and goes as volts. The
        // writer takes them from this record.
        conversions: BTreeMap::from([
            (
                "intracellular".to_string(),
                CodeConversion::new(65535, 0.0, &[0.0, 0.5]).expect("conversion"),
            ),
            (
                "extracellular".to_string(),
                CodeConversion::linear_bits(16, -10.0, 10.0).expect("conversion"),
            ),
        ]),
        ..RunInfoRecord::default()
    })
}

/// What a reader should return for these records (per topic, in order).
fn expected(records: &[Record], damage: Option<String>) -> Recording {
    let mut rec = Recording {
        damage,
        ..Default::default()
    };
    for r in records {
        *rec.topics.entry(r.topic()).or_insert(0) += 1;
        match r.clone() {
            Record::RunInfo(x) => rec.run_info = Some(x),
            Record::Samples(x) => rec.samples.push(x),
            Record::Labels(x) => rec.labels.push(x),
            Record::Event(x) => rec.events.push(x),
            Record::Intervals(x) => rec.intervals.push(x),
            Record::Oscillators(x) => rec.oscillators.push(x),
            Record::Joints(x) => rec.joints.push(x),
            Record::RobotState(x) => rec.robot_states.push(x),
            Record::Command(x) => rec.commands.push(x),
            Record::Output(x) => rec.outputs.push(x),
            Record::Training(x) => rec.training.push(x),
            Record::TruthSpike(x) => rec.truth_spikes.push(x),
            Record::TruthBurst(x) => rec.truth_bursts.push(x),
            Record::Health(x) => rec.health.entry(x.stage.clone()).or_default().push(x),
            Record::Stall(x) => rec.stalls.push(x),
        }
    }
    rec
}

/// Writes run info plus `batches` batches, one flushed chunk per batch.
/// Returns every record written, batch by batch (run info in batch 0).
fn write_batches(path: &Path, compression: Compression, batches: u64) -> Vec<Vec<Record>> {
    write_batches_with(
        path,
        WriterOptions {
            compression,
            ..Default::default()
        },
        batches,
    )
}

fn write_batches_with(path: &Path, options: WriterOptions, batches: u64) -> Vec<Vec<Record>> {
    let codes = options.sample_encoding == SampleEncoding::Codes;
    let mut w = RecordingWriter::create(path, options).expect("create");
    let mut all = Vec::new();
    for i in 0..batches {
        let mut records = batch(i);
        if i == 0 {
            records.insert(0, run_info());
        }
        for (n, r) in records.iter().enumerate() {
            let t = i * 10_000_000 + n as u64;
            w.write(r, t, t).expect("write");
        }
        w.flush_chunk().expect("flush");
        all.push(records);
    }
    let total: usize = all.iter().map(Vec::len).sum();
    assert_eq!(w.messages_written(), total as u64);
    if codes {
        let blocks = all
            .iter()
            .flatten()
            .filter(|r| matches!(r, Record::Samples(_)))
            .count();
        assert_eq!(w.sample_channels_as_values(), blocks as u64);
    }
    w.finish().expect("finish");
    all
}

#[test]
fn round_trip_both_compressions_and_sample_encodings() {
    let dir = tempfile::tempdir().expect("tempdir");
    for (compression, sample_encoding) in [
        (Compression::Zstd, SampleEncoding::Codes),
        (Compression::None, SampleEncoding::Codes),
        (Compression::Zstd, SampleEncoding::Cdr),
        (Compression::None, SampleEncoding::Cdr),
        (Compression::Zstd, SampleEncoding::Json),
        (Compression::None, SampleEncoding::Json),
    ] {
        let path = dir
            .path()
            .join(format!("{compression:?}-{sample_encoding:?}.mcap"));
        let options = WriterOptions {
            compression,
            sample_encoding,
            ..Default::default()
        };
        let batches = write_batches_with(&path, options, 6);
        let all: Vec<Record> = batches.concat();
        let strict = read_recording_strict(&path).expect("strict read");
        assert_eq!(strict, expected(&all, None));
        assert_eq!(read_recording(&path).expect("tolerant"), strict);
        let (n, topics, damage) = count_messages(&path, true).expect("count");
        assert_eq!((n, damage), (all.len() as u64, None));
        assert_eq!(topics, strict.topics);
        assert!(topics.contains_key("/stages/fsm/health"));
        assert_eq!(strict.health.len(), 3);

        // Without the samples: everything else, the samples only counted.
        let light = hybrot_recording::read_recording_without_samples(&path).expect("light");
        assert!(!strict.samples.is_empty());
        assert!(light.samples.is_empty());
        assert_eq!(
            Recording {
                samples: strict.samples.clone(),
                ..light.clone()
            },
            strict
        );
        assert_eq!(light.topics, strict.topics);

        // The streams yield the same, one at a time.
        let mut stream = RecordingStream::open_strict(&path).expect("stream");
        let streamed: Vec<Record> = stream.by_ref().map(|r| r.expect("record")).collect();
        assert_eq!(streamed.len(), all.len());
        assert_eq!(stream.topics(), &strict.topics);
        assert_eq!(stream.damage(), None);
        let mut samples = SampleStream::open_strict(&path).expect("samples");
        let blocks: Vec<SamplesBlock> = samples.by_ref().map(|b| b.expect("block")).collect();
        assert_eq!(blocks.len(), strict.samples.len());
        for (b, r) in blocks.iter().zip(&strict.samples) {
            assert_eq!(&b.to_record(), r);
            assert_eq!(
                b.channel_by_name("intracellular"),
                Some(&r.channels["intracellular"][..])
            );
        }
        // Consecutive blocks share one allocation of the names.
        assert!(std::sync::Arc::ptr_eq(&blocks[0].names, &blocks[5].names));
        assert_eq!(samples.topics(), &strict.topics);
        let (encoding, schema) = match sample_encoding {
            SampleEncoding::Codes => ("cdr", hybrot_recording::codes::SAMPLE_CODES_SCHEMA_NAME),
            SampleEncoding::Cdr => ("cdr", hybrot_recording::cdr::SAMPLES_SCHEMA_NAME),
            SampleEncoding::Json => ("json", ""),
        };
        assert_eq!(channel_encoding(&path, TOPIC_SAMPLES, schema), encoding);
        assert_eq!(channel_encoding(&path, TOPIC_EVENTS, ""), "json");
        // The robot's topics are CDR whatever the sample encoding.
        for (topic, schema) in [
            (
                TOPIC_OSCILLATORS,
                hybrot_recording::robot_cdr::OSCILLATORS_SCHEMA_NAME,
            ),
            (
                TOPIC_JOINTS,
                hybrot_recording::robot_cdr::JOINTS_SCHEMA_NAME,
            ),
            (
                TOPIC_ROBOT_STATE,
                hybrot_recording::robot_cdr::ROBOT_STATE_SCHEMA_NAME,
            ),
        ] {
            assert_eq!(channel_encoding(&path, topic, schema), "cdr", "{topic}");
        }
    }
}

/// The message encoding of `topic`'s channel, read with the mcap crate.
fn channel_encoding(path: &Path, topic: &str, cdr_schema: &str) -> String {
    let bytes = std::fs::read(path).expect("read");
    let summary = mcap::Summary::read(&bytes)
        .expect("summary")
        .expect("has one");
    let channel = summary
        .channels
        .values()
        .find(|c| c.topic == topic)
        .expect("channel");
    if channel.message_encoding == "cdr" {
        let schema = channel.schema.as_ref().expect("schema");
        assert_eq!(schema.encoding, "ros2msg");
        assert_eq!(schema.name, cdr_schema);
    }
    channel.message_encoding.clone()
}

#[test]
fn a_damaged_stream_ends_with_the_damage() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("cut.mcap");
    write_batches(&path, Compression::Zstd, 4);
    let bytes = std::fs::read(&path).expect("read");
    std::fs::write(&path, &bytes[..bytes.len() * 2 / 3]).expect("write");
    let tolerant = read_recording(&path).expect("tolerant");
    assert!(tolerant.damage.is_some());
    let mut stream = SampleStream::open(&path).expect("open");
    let blocks: Vec<SamplesBlock> = stream.by_ref().map(|b| b.expect("block")).collect();
    let n = blocks.len();
    assert_eq!(n, tolerant.samples.len());
    assert_eq!(
        blocks.last().map(SamplesBlock::to_record).as_ref(),
        tolerant.samples.last()
    );
    assert_eq!(stream.damage(), tolerant.damage.as_deref());
    let strict: Vec<_> = SampleStream::open_strict(&path).expect("open").collect();
    assert!(matches!(
        strict.last(),
        Some(Err(RecordingError::Damaged { .. }))
    ));
    assert_eq!(strict.len(), n + 1);
}

#[test]
fn empty_recording_is_valid() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("empty.mcap");
    RecordingWriter::create(&path, WriterOptions::default())
        .expect("create")
        .finish()
        .expect("finish");
    let rec = read_recording_strict(&path).expect("read");
    assert_eq!(rec, Recording::default());
}

/// Offsets just past each top-level record, from the MCAP framing (opcode u8,
/// length u64 LE): independent of the reader under test.
fn record_ends(bytes: &[u8]) -> Vec<(u8, usize)> {
    let mut ends = Vec::new();
    let mut pos = 8;
    while pos + 9 <= bytes.len() {
        let opcode = bytes[pos];
        let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().expect("8 bytes"));
        pos += 9 + len as usize;
        ends.push((opcode, pos));
        if opcode == 0x02 {
            break; // footer; the closing magic follows
        }
    }
    ends
}

fn check_truncations(compression: Compression) {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("full.mcap");
    let batches = write_batches(&path, compression, 12);
    let bytes = std::fs::read(&path).expect("read back");
    let ends = record_ends(&bytes);
    let header_end = ends[0].1;
    let chunk_ends: Vec<usize> = ends
        .iter()
        .filter(|(op, _)| *op == 0x06)
        .map(|(_, e)| *e)
        .collect();
    assert_eq!(
        chunk_ends.len(),
        batches.len(),
        "one chunk per flushed batch"
    );

    let mut cuts: Vec<usize> = (0..bytes.len()).step_by(97).collect();
    for e in &chunk_ends {
        cuts.extend([e - 1, *e, e + 1]);
    }
    cuts.push(bytes.len() - 1);
    println!("{} bytes, {} cuts", bytes.len(), cuts.len());
    let cut_path = dir.path().join("cut.mcap");
    for cut in cuts {
        std::fs::write(&cut_path, &bytes[..cut]).expect("write cut");
        let result = read_recording(&cut_path);
        if cut < header_end {
            assert!(result.is_err(), "cut {cut} inside magic/header must fail");
            continue;
        }
        let rec = result.unwrap_or_else(|e| panic!("cut {cut}: {e}"));
        let complete = chunk_ends.iter().filter(|e| **e <= cut).count();
        let want: Vec<Record> = batches[..complete].concat();
        let damage = rec.damage.clone();
        assert!(damage.is_some(), "cut {cut} must report damage");
        if cut == chunk_ends[1] + 1 {
            println!("damage at cut {cut}: {}", damage.as_deref().unwrap_or(""));
        }
        assert_eq!(rec, expected(&want, damage), "cut {cut}");
        assert!(read_recording_strict(&cut_path).is_err(), "strict at {cut}");
    }
}

#[test]
fn truncation_keeps_exactly_the_complete_chunks_zstd() {
    check_truncations(Compression::Zstd);
}

#[test]
fn truncation_keeps_exactly_the_complete_chunks_uncompressed() {
    check_truncations(Compression::None);
}

/// A copy of the file taken while the writer is still open is what a
/// recorder killed with -9 leaves behind.
#[test]
fn snapshot_of_a_live_writer_reads_up_to_the_last_flush() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("live.mcap");
    let snap = dir.path().join("snap.mcap");
    let mut w = RecordingWriter::create(&path, WriterOptions::default()).expect("create");
    let mut flushed = Vec::new();
    for i in 0..4 {
        for r in batch(i) {
            w.write(&r, i, i).expect("write");
            if i < 3 {
                flushed.push(r);
            }
        }
        if i < 3 {
            w.flush_chunk().expect("flush");
        }
        std::fs::copy(&path, &snap).expect("snapshot");
        let rec = read_recording(&snap).expect("tolerant read of a live file");
        assert!(rec.damage.is_some());
        let flushed_events = flushed
            .iter()
            .filter(|r| matches!(r, Record::Event(_)))
            .count();
        assert_eq!(rec.events.len(), flushed_events);
    }
    // The fourth batch was never flushed: the snapshot has the first three.
    let rec = read_recording(&snap).expect("read");
    assert_eq!(rec, expected(&flushed, rec.damage.clone()));
    w.finish().expect("finish");
    assert_eq!(
        read_recording_strict(&path).expect("strict").events.len(),
        4
    );
}

#[test]
fn chunk_size_bound_closes_chunks_without_flush() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("small.mcap");
    let mut w = RecordingWriter::create(
        &path,
        WriterOptions {
            compression: Compression::Zstd,
            chunk_size_bytes: 4096,
            ..Default::default()
        },
    )
    .expect("create");
    let all: Vec<Record> = (0..20).flat_map(batch).collect();
    for r in &all {
        w.write(r, 0, 0).expect("write");
    }
    w.finish().expect("finish");
    let bytes = std::fs::read(&path).expect("read");
    let chunks = record_ends(&bytes)
        .iter()
        .filter(|(op, _)| *op == 0x06)
        .count();
    assert!(chunks > 5, "only {chunks} chunks");
    assert_eq!(
        read_recording_strict(&path).expect("read"),
        expected(&all, None)
    );
}

/// Writes a raw MCAP with arbitrary topics/payloads through the mcap crate.
fn write_raw(path: &Path, messages: &[(&str, &str, &[u8])]) {
    let file = std::io::BufWriter::new(std::fs::File::create(path).expect("create"));
    let mut w = mcap::Writer::new(file).expect("writer");
    for (i, (topic, encoding, data)) in messages.iter().enumerate() {
        let ch = w
            .add_channel(0, topic, encoding, &BTreeMap::new())
            .expect("channel");
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: ch,
                sequence: i as u32,
                log_time: i as u64,
                publish_time: i as u64,
            },
            data,
        )
        .expect("write");
    }
    w.finish().expect("finish");
}

#[test]
fn unknown_topics_are_counted_and_ignored() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("mixed.mcap");
    let event = br#"{"seq":1,"neuron":"LP","onset_sample":1,"decided_sample":2,"t_acq_onset_ns":3,"t_acq_ns":4,"t_pub_ns":5,"trace":{"origin_sample":2,"t_acq_ns":4,"stamps":[]}}"#;
    write_raw(
        &path,
        &[
            ("/camera", "cdr", b"\x00\x01"),
            ("/fsm/events", "json", event),
            ("/camera", "cdr", b"\x00\x02"),
        ],
    );
    let rec = read_recording_strict(&path).expect("read");
    assert_eq!(rec.topics["/camera"], 2);
    assert_eq!(rec.topics["/fsm/events"], 1);
    assert_eq!(rec.events.len(), 1);
    assert_eq!(rec.events[0].neuron, "LP");
}

#[test]
fn decode_errors_name_topic_and_index() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("bad.mcap");
    let good = br#"{"neuron":"LP","sample":5}"#;
    write_raw(
        &path,
        &[
            ("/truth/spikes", "json", good),
            ("/truth/spikes", "json", good),
            ("/truth/spikes", "json", br#"{"neuron":"LP"}"#),
        ],
    );
    // Strict: the first undecodable message is an error naming topic and index.
    match read_recording_strict(&path) {
        Err(RecordingError::Decode { topic, index, .. }) => {
            assert_eq!((topic.as_str(), index), ("/truth/spikes", 2));
        }
        other => panic!("expected a decode error, got {other:?}"),
    }
    // Tolerant: it is skipped and counted; the good ones are kept.
    let rec = read_recording(&path).expect("tolerant");
    assert_eq!(rec.truth_spikes.len(), 2);
    assert_eq!(rec.undecodable.get("/truth/spikes"), Some(&1));
    write_raw(&path, &[("/truth/spikes", "cdr", good)]);
    assert!(matches!(
        read_recording(&path),
        Err(RecordingError::Encoding { .. })
    ));
}

#[test]
fn cdr_samples_errors_name_topic_and_index() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("bad-cdr.mcap");
    let Record::Samples(r) = batch(0).remove(0) else {
        panic!("the batch starts with samples");
    };
    let mut good = Vec::new();
    hybrot_recording::cdr::encode_samples(&r, &mut good).expect("encode");
    let cut = &good[..good.len() - 1];
    write_raw(
        &path,
        &[
            (TOPIC_SAMPLES, "cdr", &good),
            (TOPIC_SAMPLES, "cdr", cut),
            (TOPIC_SAMPLES, "cdr", &good),
        ],
    );
    match read_recording_strict(&path) {
        Err(RecordingError::DecodeCdr { topic, index, .. }) => {
            assert_eq!((topic.as_str(), index), (TOPIC_SAMPLES, 1));
        }
        other => panic!("expected a CDR decode error, got {other:?}"),
    }
    let rec = read_recording(&path).expect("tolerant");
    assert_eq!(rec.samples, vec![r.clone(), r]);
    assert_eq!(rec.undecodable.get(TOPIC_SAMPLES), Some(&1));
    let mut stream = SampleStream::open(&path).expect("open");
    assert_eq!(stream.by_ref().count(), 2);
    assert_eq!(stream.undecodable().get(TOPIC_SAMPLES), Some(&1));
    // CDR is read on the samples topic only; other encodings nowhere.
    write_raw(&path, &[(TOPIC_SAMPLES, "protobuf", &good)]);
    assert!(matches!(
        read_recording(&path),
        Err(RecordingError::Encoding { .. })
    ));
}

#[test]
fn corrupted_chunk_is_damage_not_garbage() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("flip.mcap");
    let batches = write_batches(&path, Compression::None, 4);
    let mut bytes = std::fs::read(&path).expect("read");
    let ends = record_ends(&bytes);
    let chunk_ends: Vec<usize> = ends
        .iter()
        .filter(|(op, _)| *op == 0x06)
        .map(|(_, e)| *e)
        .collect();
    // Flip a byte inside the payload of the third chunk.
    bytes[chunk_ends[2] - 20] ^= 0x55;
    std::fs::write(&path, &bytes).expect("write");
    let rec = read_recording(&path).expect("tolerant");
    let damage = rec.damage.clone().expect("damage");
    assert!(damage.contains("chunk 3"), "{damage}");
    assert_eq!(rec, expected(&batches[..2].concat(), Some(damage)));
    assert!(matches!(
        read_recording_strict(&path),
        Err(RecordingError::Damaged { .. })
    ));
}

#[test]
fn health_stage_names_must_make_a_readable_topic() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut w = RecordingWriter::create(&dir.path().join("h.mcap"), WriterOptions::default())
        .expect("create");
    let Some(Record::Health(mut h)) = batch(0).pop() else {
        panic!("batch ends with a health record");
    };
    h.stage = "a/b".into();
    assert!(matches!(
        w.write(&Record::Health(h), 0, 0),
        Err(RecordingError::InvalidStage { .. })
    ));
    assert_eq!(w.messages_written(), 0);
}

/// Byte mutations of a real recording (flips, cuts, insertions, overwritten
/// length fields): every reader returns a recording or an error, never panics
/// and never aborts on an allocation a corrupted size field asked for.
mod mutations {
    use super::*;
    use proptest::prelude::*;

    fn original(compression: Compression) -> Vec<u8> {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("m.mcap");
        write_batches(&path, compression, 4);
        std::fs::read(&path).expect("read")
    }

    #[derive(Debug, Clone)]
    enum Mutation {
        Flip {
            at: usize,
            bits: u8,
        },
        /// Eight bytes at `at` become a huge little-endian number (a length field).
        Huge {
            at: usize,
            value: u64,
        },
        Cut {
            at: usize,
        },
        Insert {
            at: usize,
            bytes: Vec<u8>,
        },
    }

    fn mutation() -> impl Strategy<Value = Mutation> {
        prop_oneof![
            (any::<usize>(), 1u8..=255).prop_map(|(at, bits)| Mutation::Flip { at, bits }),
            (any::<usize>(), any::<u64>()).prop_map(|(at, value)| Mutation::Huge { at, value }),
            any::<usize>().prop_map(|at| Mutation::Cut { at }),
            (
                any::<usize>(),
                proptest::collection::vec(any::<u8>(), 1..16)
            )
                .prop_map(|(at, bytes)| Mutation::Insert { at, bytes }),
        ]
    }

    fn apply(mut bytes: Vec<u8>, m: &Mutation) -> Vec<u8> {
        let n = bytes.len().max(1);
        match m {
            // A cut before may have left nothing to flip.
            Mutation::Flip { at, bits } => {
                if let Some(b) = bytes.get_mut(at % n) {
                    *b ^= bits;
                }
            }
            Mutation::Huge { at, value } => {
                let at = at % n.saturating_sub(8).max(1);
                let end = (at + 8).min(bytes.len());
                bytes[at..end].copy_from_slice(&value.to_le_bytes()[..end - at]);
            }
            Mutation::Cut { at } => bytes.truncate(at % n),
            Mutation::Insert { at, bytes: b } => {
                let at = at % n;
                bytes.splice(at..at, b.iter().copied());
            }
        }
        bytes
    }

    fn read_all_ways(bytes: &[u8]) {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("mutated.mcap");
        std::fs::write(&path, bytes).expect("write");
        let _ = read_recording(&path);
        let _ = read_recording_strict(&path);
        let _ = count_messages(&path, false);
        if let Ok(s) = SampleStream::open(&path) {
            for _ in s {}
        }
    }

    /// One CDR samples message, as the writer makes it.
    fn cdr_message() -> Vec<u8> {
        let Record::Samples(r) = batch(3).remove(0) else {
            panic!("the batch starts with samples");
        };
        let mut out = Vec::new();
        hybrot_recording::cdr::encode_samples(&r, &mut out).expect("encode");
        out
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 300, .. ProptestConfig::default() })]

        /// The CDR decoder on its own: mutated messages decode or fail, and
        /// never panic or allocate what a length field claims.
        #[test]
        fn no_mutation_of_a_cdr_message_panics(ms in proptest::collection::vec(mutation(), 1..4)) {
            let bytes = ms.iter().fold(cdr_message(), apply);
            let a = hybrot_recording::cdr::decode_samples(&bytes);
            let b = hybrot_recording::cdr::decode_samples_block(&bytes, None);
            prop_assert_eq!(a.is_ok(), b.is_ok());
            if let (Ok(a), Ok(b)) = (a, b) {
                prop_assert!(a.channels.values().map(Vec::len).sum::<usize>() * 4 <= bytes.len());
                prop_assert_eq!(b.to_record().channels.len(), a.channels.len());
            }
        }

        #[test]
        fn no_mutation_of_a_zstd_recording_panics(ms in proptest::collection::vec(mutation(), 1..4)) {
            let bytes = ms.iter().fold(original(Compression::Zstd), apply);
            read_all_ways(&bytes);
        }

        #[test]
        fn no_mutation_of_an_uncompressed_recording_panics(ms in proptest::collection::vec(mutation(), 1..4)) {
            let bytes = ms.iter().fold(original(Compression::None), apply);
            read_all_ways(&bytes);
        }
    }

    /// The chunk-size fields of every chunk set to a huge value, one at a time:
    /// the reader reports damage rather than allocating.
    #[test]
    fn a_huge_chunk_size_field_is_damage_not_an_allocation() {
        let bytes = original(Compression::Zstd);
        let mut tried = 0;
        // Chunk records start with opcode 0x06; their header's first fields
        // (message times, uncompressed size) follow the 9-byte record header.
        for at in (0..bytes.len().saturating_sub(40)).filter(|&i| bytes[i] == 0x06) {
            for field in [9 + 16, 9 + 16 + 8 + 4 + 4 + 4] {
                let mut b = bytes.clone();
                if at + field + 8 <= b.len() {
                    b[at + field..at + field + 8].copy_from_slice(&u64::MAX.to_le_bytes());
                    read_all_ways(&b);
                    tried += 1;
                }
            }
        }
        assert!(tried > 4, "found {tried} chunk candidates");
    }
}
