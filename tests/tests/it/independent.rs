//! `hybrot latency` against an independent reading of the same file: the
//! Python `mcap` reader in scripts/check_recording.py recomputes the figures
//! with its own code and compares.

#![allow(clippy::expect_used, clippy::unwrap_used)] // tests fail loudly by design

use std::process::Command;
use std::time::Duration;

use hybrot_integration_tests::{command, run_with_limit, shipped_config, workspace, TestPrefix};

/// Fails the test unless python3 with the `mcap` and `mcap-ros2-support` packages
/// is available (the tests are `#[ignore]`d for it; .ci/run installs it).
fn require_python_mcap() {
    let ok = Command::new("python3")
        .args(["-c", "import mcap.reader, mcap_ros2.decoder"])
        .output()
        .is_ok_and(|o| o.status.success());
    assert!(
        ok,
        "needs python3 with the mcap packages (pip install mcap mcap-ros2-support)"
    );
}

fn compare(file: &std::path::Path, report_json: &[u8]) {
    let dir = file.parent().expect("file has a directory");
    let report = dir.join("report.json");
    std::fs::write(&report, report_json).expect("write report");
    let out = Command::new("python3")
        .arg(workspace().join("scripts/check_recording.py"))
        .arg(file)
        .arg("--compare")
        .arg(&report)
        .output()
        .expect("run check_recording.py");
    assert!(
        out.status.success(),
        "independent reading disagrees:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
#[ignore = "needs python3 with the mcap packages (pip install mcap mcap-ros2-support): cargo test -- --include-ignored"]
fn latency_report_agrees_with_the_python_mcap_reader() {
    require_python_mcap();
    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("run.mcap");
    let prefix = TestPrefix::new("ind");
    let mut up = command("hybrot", &prefix);
    up.arg("up")
        .arg("--config")
        .arg(shipped_config("sim.toml"))
        .arg("--duration")
        .arg("9")
        .arg("--record")
        .arg(&file);
    let out = run_with_limit(up, Duration::from_secs(90));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    let mut latency = command("hybrot", &prefix);
    latency.arg("latency").arg(&file).arg("--json");
    let out = run_with_limit(latency, Duration::from_secs(30));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert!(report["event_processing_us"]["count"].as_u64().unwrap_or(0) > 0);
    compare(&file, &out.stdout);
}

#[test]
#[ignore = "needs python3 with the mcap packages (pip install mcap mcap-ros2-support): cargo test -- --include-ignored"]
fn loopback_report_agrees_with_the_python_mcap_reader() {
    require_python_mcap();
    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("loop.mcap");
    let prefix = TestPrefix::new("indl");
    let mut lb = command("hybrot", &prefix);
    lb.arg("loopback")
        .arg("--config")
        .arg(shipped_config("loopback.toml"))
        .arg("--duration")
        .arg("2")
        .arg("--record")
        .arg(&file)
        .arg("--json");
    let out = run_with_limit(lb, Duration::from_secs(60));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    compare(&file, &out.stdout);
}
