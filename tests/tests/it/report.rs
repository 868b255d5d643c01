//! `hybrot report` end to end: a small recording written with `RecordingWriter`,
//! the real binary, the files it writes (PNG, SVG, index.html); bad input exits 2.

#![allow(clippy::expect_used, clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use hybrot_integration_tests::bin;
use hybrot_recording::*;

const RATE: u64 = 10_000;
const NS: u64 = 1_000_000_000 / RATE;

fn trace(sample: u64, stages: &[&str]) -> TraceRecord {
    let t = sample * NS;
    let stamps = stages
        .iter()
        .enumerate()
        .map(|(i, s)| StampRecord {
            stage: s.to_string(),
            recv_ns: t + 20_000 * i as u64,
            pub_ns: t + 20_000 * i as u64 + 5_000,
        })
        .collect();
    TraceRecord {
        origin_sample: sample,
        t_acq_ns: t,
        stamps,
    }
}

/// 8 s at 10 kHz: samples, labels, events, truth, commands' outputs and joints.
fn write_recording(path: &Path) {
    let mut records: Vec<(u64, Record)> = vec![(
        0,
        Record::RunInfo(RunInfoRecord {
            hybrot_version: "test".into(),
            config_file: "test.toml".into(),
            config_toml: String::new(),
            sample_rate_hz: RATE as f64,
            channels: vec!["extracellular".into(), "intracellular".into()],
            card: "synthetic".into(),
            card_timing: "software".into(),
            started_ns: 0,
            classifier: "threshold".into(),
            model_file: String::new(),
            ..RunInfoRecord::default()
        }),
    )];
    let n = 8 * RATE;
    for first in (0..n).step_by(500) {
        let mut channels = BTreeMap::new();
        for (name, f) in [("extracellular", 0.37f32), ("intracellular", 0.011)] {
            channels.insert(
                name.to_string(),
                (first..first + 500).map(|k| (k as f32 * f).sin()).collect(),
            );
        }
        records.push((
            (first + 499) * NS,
            Record::Samples(SamplesRecord {
                first_sample: first,
                count: 500,
                t_first_ns: first * NS,
                t_acq_ns: (first + 499) * NS,
                channels,
            }),
        ));
    }
    let (mut t, mut seq) = (0u64, 0u64);
    while t + 12_000 < n {
        let period = 9_000 + (seq * 211) % 2_000;
        for (neuron, on, off) in [
            ("LP", 0, period / 5),
            ("PY", period * 3 / 10, period / 2),
            ("PD", period * 6 / 10, period * 8 / 10),
        ] {
            seq += 1;
            let (on, off) = (t + on, t + off);
            records.push((
                off * NS,
                Record::TruthBurst(TruthBurstRecord {
                    neuron: neuron.into(),
                    onset_sample: on,
                    offset_sample: off,
                }),
            ));
            records.push((
                off * NS,
                Record::Labels(LabelRunRecord {
                    neuron: neuron.into(),
                    first_sample: on,
                    last_sample: off,
                }),
            ));
            records.push((
                (on + 20) * NS,
                Record::Event(BurstEventRecord {
                    seq,
                    neuron: neuron.into(),
                    onset_sample: on,
                    decided_sample: on + 20,
                    t_acq_onset_ns: on * NS,
                    t_acq_ns: (on + 20) * NS,
                    t_pub_ns: (on + 20) * NS + 60_000,
                    trace: trace(on + 20, &["acquire", "window", "classify", "fsm"]),
                }),
            ));
            if neuron == "PD" {
                let tr = trace(
                    on + 20,
                    &["acquire", "window", "classify", "fsm", "control", "inject"],
                );
                let write = tr.stamps.last().unwrap().pub_ns + 1_000;
                records.push((
                    write,
                    Record::Output(OutputRecord {
                        seq,
                        current_na: 1.0,
                        volts: 0.1,
                        channel: 0,
                        t_write_ns: write,
                        cause_onset_sample: Some(on),
                        t_acq_onset_ns: Some(on * NS),
                        clamped: false,
                        reason: "command".into(),
                        trace: tr,
                    }),
                ));
            }
        }
        t += period;
    }
    for k in 0..800u64 {
        let a = (k as f64 * 0.06).sin() * 0.3;
        records.push((
            k * 10_000_000,
            Record::Joints(JointsRecord {
                seq: k,
                rotation: "none".into(),
                t_ns: k * 10_000_000,
                calibrated: k > 300,
                hip_left_rad: a,
                hip_right_rad: -a,
                knee1_rad: a * 0.7,
                knee2_rad: -a * 0.7,
                trace: trace(k * 100, &["control"]),
            }),
        ));
    }
    records.sort_by_key(|r| r.0);
    let mut writer = RecordingWriter::create(path, WriterOptions::default()).unwrap();
    for (t, r) in &records {
        writer.write(r, *t, *t).unwrap();
    }
    writer.finish().unwrap();
}

fn hybrot() -> Command {
    Command::new(bin("hybrot"))
}

#[test]
fn report_writes_valid_figures_and_an_index() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("small.mcap");
    write_recording(&rec);
    let out = dir.path().join("report");
    let o = hybrot()
        .arg("report")
        .arg(&rec)
        .arg("--out")
        .arg(&out)
        .args(["--from", "1", "--span", "4"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    let index = std::fs::read_to_string(out.join("index.html")).unwrap();
    for stem in [
        "trace",
        "latency",
        "reaction",
        "invariants",
        "intervals",
        "joints",
    ] {
        let png = std::fs::read(out.join(format!("{stem}.png"))).unwrap();
        assert!(png.starts_with(b"\x89PNG\r\n\x1a\n"), "{stem}.png is a PNG");
        assert!(png.len() > 10_000, "{stem}.png: only {} bytes", png.len());
        let svg = std::fs::read_to_string(out.join(format!("{stem}.svg"))).unwrap();
        let start = svg.trim_start();
        let start = start.strip_prefix("<?xml").map_or(start, |_| {
            start
                .split_once("?>")
                .map_or("", |(_, rest)| rest.trim_start())
        });
        assert!(
            start.starts_with("<svg"),
            "{stem}.svg starts with an <svg> tag"
        );
        assert!(
            svg.contains("xmlns=\"http://www.w3.org/2000/svg\""),
            "{stem}.svg"
        );
        assert!(svg.trim_end().ends_with("</svg>"), "{stem}.svg is complete");
        assert!(
            index.contains(&format!("src=\"{stem}.png\"")),
            "index shows {stem}"
        );
        assert!(
            index.contains(&format!("href=\"{stem}.svg\"")),
            "index links {stem}.svg"
        );
    }
    // The recording has no oscillators: skipped, and the index says so.
    assert!(!out.join("oscillators.png").exists());
    assert!(
        index.contains("Not drawn") && index.contains("/control/oscillators"),
        "{index}"
    );
    assert!(stderr.contains("oscillators"), "{stderr}");
    // The summary texts of hybrot latency and hybrot invariants.
    assert!(index.contains("reaction p99"), "latency summary");
    assert!(
        index.contains("interval R² against the period"),
        "invariants summary"
    );
    // A second run is refused without --force, accepted with it.
    let again = |force: bool| {
        let mut c = hybrot();
        c.arg("report").arg(&rec).arg("--out").arg(&out);
        if force {
            c.arg("--force");
        }
        c.output().unwrap()
    };
    let o = again(false);
    assert_eq!(
        o.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(String::from_utf8_lossy(&o.stderr).contains("--force"));
    assert!(again(true).status.success());
}

#[test]
fn report_of_a_non_recording_exits_2() {
    let dir = tempfile::tempdir().unwrap();
    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"this is not an MCAP file at all, just text\n").unwrap();
    let out = dir.path().join("r");
    let o = hybrot()
        .arg("report")
        .arg(&junk)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(
        o.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(!out.join("index.html").exists());
}
