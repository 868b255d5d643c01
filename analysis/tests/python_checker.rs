//! Runs scripts/check_recording.py (the independent Python reader) on the
//! demo recording and on a truncated copy, and requires it to agree with the
//! Rust reports, with samples in CDR (the default) and in JSON. Skipped when
//! python3 or its `mcap` / `mcap-ros2-support` packages are missing.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::Command;

use hybrot_analysis::{latency_report, loopback_report};
use hybrot_recording::{read_recording, SampleEncoding, WriterOptions};

#[allow(dead_code)]
#[path = "../examples/write_demo.rs"]
mod demo;

fn python_with_mcap() -> bool {
    Command::new("python3")
        .args(["-c", "import mcap.reader, mcap_ros2.decoder"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false)
}

fn check(script: &Path, mcap: &Path, report: &Path) {
    let out = Command::new("python3")
        .arg(script)
        .arg(mcap)
        .arg("--compare")
        .arg(report)
        .output()
        .expect("run python3");
    assert!(
        out.status.success(),
        "checker disagrees on {}:\n{}",
        mcap.display(),
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
#[ignore = "needs python3 with the mcap packages (pip install mcap mcap-ros2-support): cargo test -- --include-ignored"]
fn python_checker_agrees_with_rust_reports() {
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scripts/check_recording.py");
    assert!(script.is_file(), "{} is missing", script.display());
    assert!(
        python_with_mcap(),
        "needs python3 with the mcap packages (pip install mcap mcap-ros2-support)"
    );
    let dir = tempfile::tempdir().expect("tempdir");
    for sample_encoding in [SampleEncoding::Cdr, SampleEncoding::Json] {
        let full = dir.path().join(format!("demo-{sample_encoding:?}.mcap"));
        let options = WriterOptions {
            sample_encoding,
            ..Default::default()
        };
        demo::write_with(&full, options).expect("write demo");
        let bytes = std::fs::read(&full).expect("read");
        let cut = dir.path().join(format!("cut-{sample_encoding:?}.mcap"));
        std::fs::write(&cut, &bytes[..bytes.len() * 3 / 5]).expect("write cut");
        check_both(&script, dir.path(), &full, &cut);
    }
}

fn check_both(script: &Path, dir: &Path, full: &PathBuf, cut: &PathBuf) {
    for path in [full, cut] {
        let rec = read_recording(path).expect("read");
        assert!(!rec.events.is_empty() || path == cut);
        assert!(!rec.samples.is_empty());
        let latency = dir.join("latency.json");
        let loopback = dir.join("loopback.json");
        std::fs::write(
            &latency,
            serde_json::to_vec(&latency_report(&rec, 10.0)).expect("json"),
        )
        .expect("write");
        std::fs::write(
            &loopback,
            serde_json::to_vec(&loopback_report(&rec, "loop_in", "loop_echo")).expect("json"),
        )
        .expect("write");
        check(script, path, &latency);
        check(script, path, &loopback);
    }
}
