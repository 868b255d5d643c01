//! Samples recorded as the converter's codes (`record.sample_encoding = "codes"`,
//! the default) read back as exactly the volts the stages saw: against the f32
//! encoding of the same simulation, with Hybrot's reader and with the
//! independent Python reader (scripts/check_recording.py), and from a live
//! closed-loop run's recorder.

#![allow(clippy::expect_used, clippy::unwrap_used)] // tests fail loudly by design

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use hybrot_integration_tests::{
    command, hybrot_offline, ok, run_with_limit, shipped_config, workspace, TestPrefix,
};

/// Each channel's volts in block order, as f32 bits, read by Hybrot's reader.
fn rust_bits(file: &Path) -> Vec<(String, Vec<u32>)> {
    let rec = hybrot_recording::read_recording_strict(file).expect("read");
    let names = rec.run_info.as_ref().expect("run info").channels.clone();
    let mut columns: Vec<(String, Vec<u32>)> =
        names.iter().map(|n| (n.clone(), Vec::new())).collect();
    for block in &rec.samples {
        for (name, column) in &mut columns {
            column.extend(block.channels[name.as_str()].iter().map(|v| v.to_bits()));
        }
    }
    columns
}

/// The Python checker's JSON for `file`, its volts dumped under `dump`.
fn python(file: &Path, dump: &Path) -> serde_json::Value {
    let out = Command::new("python3")
        .arg(workspace().join("scripts/check_recording.py"))
        .arg(file)
        .arg("--dump-samples")
        .arg(dump)
        .output()
        .expect("python3");
    assert!(
        out.status.success(),
        "scripts/check_recording.py (needs pip install mcap mcap-ros2-support; .ci/run does): {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("its JSON")
}

fn python_bits(dump: &Path, channel: &str) -> Vec<u32> {
    std::fs::read(dump.join(format!("{channel}.f32")))
        .expect("dumped channel")
        .chunks_exact(4)
        .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect()
}

/// `config` with `sample_encoding` set to `encoding`, written under `dir`.
fn with_encoding(dir: &Path, config: &str, encoding: &str) -> PathBuf {
    let text = std::fs::read_to_string(shipped_config(config)).expect("config");
    assert!(text.contains("sample_encoding = \"codes\""), "{config}");
    let out = dir.join(format!("{encoding}-{config}"));
    std::fs::write(
        &out,
        text.replace(
            "sample_encoding = \"codes\"",
            &format!("sample_encoding = \"{encoding}\""),
        ),
    )
    .expect("write config");
    out
}

fn simulate(config: &Path, out: &Path) {
    let o = hybrot_offline(
        &[
            "simulate",
            "--config",
            config.to_str().unwrap(),
            "--duration",
            "6",
            "--out",
            out.to_str().unwrap(),
        ],
        Duration::from_secs(120),
    );
    ok(&o, "hybrot simulate");
}

#[test]
#[ignore = "needs python3 with the mcap packages (pip install mcap mcap-ros2-support): cargo test -- --include-ignored"]
fn a_simulation_recorded_as_codes_reads_back_bit_for_bit_as_its_f32_recording() {
    let dir = tempfile::tempdir().expect("tempdir");
    for config in ["model.toml", "sim.toml"] {
        let codes = dir.path().join(format!("codes-{config}.mcap"));
        let cdr = dir.path().join(format!("cdr-{config}.mcap"));
        simulate(&shipped_config(config), &codes);
        simulate(&with_encoding(dir.path(), config, "cdr"), &cdr);

        let from_codes = rust_bits(&codes);
        let from_cdr = rust_bits(&cdr);
        assert_eq!(from_codes.len(), 2);
        assert_eq!(from_codes[0].1.len(), 60_000, "{config}");
        assert_eq!(from_codes, from_cdr, "{config}: codes and f32 differ");

        // The independent reader converts the codes itself, to the same bits.
        let dump = dir.path().join(format!("dump-{config}"));
        let json = python(&codes, &dump);
        assert_eq!(json["sample_channels"]["as_values"], 0, "{config}: {json}");
        assert!(json["sample_channels"]["coded"].as_u64().unwrap() >= 2 * 120);
        for (name, bits) in &from_codes {
            assert_eq!(&python_bits(&dump, name), bits, "{config} {name}");
        }
        // And they are smaller.
        let (a, b) = (
            std::fs::metadata(&codes).unwrap().len(),
            std::fs::metadata(&cdr).unwrap().len(),
        );
        assert!(a < b, "{config}: codes {a} bytes, f32 {b} bytes");
    }
}

#[test]
#[ignore = "needs python3 with the mcap packages (pip install mcap mcap-ros2-support): cargo test -- --include-ignored"]
fn a_live_run_records_every_sample_as_a_code_that_gives_back_its_volts() {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("live.mcap");
    let prefix = TestPrefix::new("codes");
    let mut up = command("hybrot", &prefix);
    up.arg("up")
        .arg("--config")
        .arg(shipped_config("model.toml"))
        .arg("--duration")
        .arg("6")
        .arg("--record")
        .arg(&file);
    let out = run_with_limit(up, Duration::from_secs(120));
    ok(&out, "hybrot up");

    let rec = hybrot_recording::read_recording_strict(&file).expect("read");
    let info = rec.run_info.as_ref().expect("run info");
    let converter = hybrot_algo::codes::CodeConversion::linear_bits(16, -10.0, 10.0).unwrap();
    assert_eq!(info.conversions.len(), 2, "{:?}", info.conversions);
    assert!(info.conversions.values().all(|c| *c == converter));

    // Every block of every channel went as codes: each value the recorder
    // received was a code's value exactly (it writes volts otherwise).
    let dump = dir.path().join("dump");
    let json = python(&file, &dump);
    assert_eq!(json["sample_channels"]["as_values"], 0, "{json}");
    assert_eq!(
        json["sample_channels"]["coded"].as_u64(),
        Some(2 * rec.samples.len() as u64)
    );
    let bits = rust_bits(&file);
    assert!(bits[0].1.len() > 30_000, "{} samples", bits[0].1.len());
    for (name, column) in &bits {
        assert_eq!(&python_bits(&dump, name), column, "{name}");
        // The values are the converter's: none off its grid.
        assert!(column
            .iter()
            .all(|&b| converter.code_of(f32::from_bits(b)).is_some()));
    }
}
