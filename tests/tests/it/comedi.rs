//! The real Comedi backend end to end, against the stand-in board
//! (`target/<profile>/libcomedi_double.so`, loaded through `HYBROT_COMEDI_LIBRARY`)
//! and against the real comedilib where it is installed (`.ci/run` installs it):
//! loopback and closed loop in both timing modes, checked from their recordings,
//! overruns, missing devices and libraries, `hybrot devices`.

#![allow(clippy::expect_used, clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::time::Duration;

use hybrot_analysis::{latency_report, loopback_report};
use hybrot_integration_tests::*;
use hybrot_recording::read_recording;

fn double() -> PathBuf {
    let path = bin_dir().join("libcomedi_double.so");
    assert!(
        path.exists(),
        "{} is missing: run `cargo build --release --workspace` first",
        path.display()
    );
    path
}

/// `config/lab-loopback.toml` with the timing mode replaced.
fn loopback_config(dir: &Path, timing: &str) -> PathBuf {
    let text = std::fs::read_to_string(shipped_config("lab-loopback.toml")).unwrap();
    assert!(
        text.contains("timing = \"hardware\""),
        "lab-loopback.toml changed"
    );
    let path = dir.join(format!("lab-loopback-{timing}.toml"));
    std::fs::write(
        &path,
        text.replace("timing = \"hardware\"", &format!("timing = \"{timing}\"")),
    )
    .unwrap();
    path
}

/// A loopback on the stand-in board; with `python_check`, the independent reader
/// (scripts/check_recording.py) must agree with the report, sample clock included.
fn run_loopback(timing: &str, seconds: u32, python_check: bool) {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("loop.mcap");
    let prefix = TestPrefix::new(&format!("cl{}", &timing[..2]));
    let mut cmd = command("hybrot", &prefix);
    cmd.env("HYBROT_COMEDI_LIBRARY", double())
        .arg("loopback")
        .arg("--config")
        .arg(loopback_config(dir.path(), timing))
        .arg("--duration")
        .arg(seconds.to_string())
        .arg("--record")
        .arg(&file)
        .arg("--json");
    let out = run_with_limit(cmd, Duration::from_secs(90));
    assert!(
        out.status.success(),
        "hybrot loopback ({timing}): {}",
        stderr(&out)
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON report");

    let rec = read_recording(&file).expect("recording");
    let info = rec.run_info.as_ref().expect("/run/info");
    assert_eq!(info.card, "comedi comedi_double hybrot-double");
    assert_eq!(info.card_timing, timing);

    let report = loopback_report(&rec, "square", "loopback");
    assert_eq!(report.edges as u64, json["edges"].as_u64().unwrap());
    // 100 Hz square: 200 edges a second, less start-up.
    assert!(
        report.edges as u32 >= seconds * 150,
        "{} edges",
        report.edges
    );
    let clock = report.sample_clock.as_ref().expect("samples");
    // Acquisition loses nothing and numbers nothing twice, whatever the VM does.
    assert_eq!((clock.missing, clock.duplicates), (0, 0), "{clock:?}");
    // Acquisition ran for most of the run: at least half of it. Beside the other
    // comedi tests on this 2-core VM the card starts up to 0.7 s into a 3 s run
    // (22,900 and 23,613 samples measured, before and after the doorbells alike).
    assert!(clock.samples >= u64::from(seconds) * 5_000, "{clock:?}");
    // The echo comes back on AI1, never before the scan after its edge (how fast is
    // a figure for scripts/comedi-acceptance.sh, not for a test on a stalling VM).
    let echo = report.echo_delay_samples.expect("echo delays");
    assert!(echo.min >= 1.0, "{echo:?}");
    assert!(
        report.edges_missed * 2 <= report.edges,
        "{} of {} edges missed (stall baseline {:?})",
        report.edges_missed,
        report.edges,
        report.stall_baseline
    );
    if timing == "hardware" {
        // Stamped by the scan clock: a block read late keeps its sample time, so
        // (almost) every block end is on the grid. The few that may not be are
        // the ones stamped before the clock found its best anchor at start-up.
        let offsets = clock.offset_us.as_ref().unwrap();
        assert!(offsets.p99 < 100.0, "{offsets:?}");
        assert!(clock.late * 100 <= offsets.count as u64, "{clock:?}");
    }
    if !python_check {
        return;
    }
    let report_file = dir.path().join("report.json");
    std::fs::write(&report_file, &out.stdout).unwrap();
    assert!(
        python_mcap_available(),
        "needs python3 with the mcap packages (pip install mcap mcap-ros2-support)"
    );
    let check = std::process::Command::new("python3")
        .arg(workspace().join("scripts/check_recording.py"))
        .arg(&file)
        .arg("--compare")
        .arg(&report_file)
        .output()
        .unwrap();
    assert!(check.status.success(), "checker: {}", stderr(&check));
}

fn python_mcap_available() -> bool {
    std::process::Command::new("python3")
        .args(["-c", "import mcap.reader, mcap_ros2.decoder"])
        .output()
        .is_ok_and(|o| o.status.success())
}

#[test]
fn loopback_on_the_stand_in_board_with_hardware_timing_keeps_every_sample_on_its_clock() {
    run_loopback("hardware", 4, false);
}

#[test]
fn loopback_on_the_stand_in_board_with_software_timing() {
    run_loopback("software", 3, false);
}

#[test]
#[ignore = "needs python3 with the mcap packages (pip install mcap mcap-ros2-support): cargo test -- --include-ignored"]
fn the_independent_reader_agrees_on_both_timings() {
    run_loopback("hardware", 3, true);
    run_loopback("software", 3, true);
}

fn run_closed_loop(timing: &str) {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("run.mcap");
    let text = std::fs::read_to_string(shipped_config("lab.toml")).unwrap();
    let config = dir.path().join("lab.toml");
    // The thresholds by hand (the thesis's 5 / 2 z): lab.toml calibrates them over
    // 10 s, which would leave this 12 s run no cycle to check the board path with.
    for key in ["threshold_lp = \"auto\"", "threshold_pd = \"auto\""] {
        assert!(text.contains(key), "lab.toml lacks `{key}`");
    }
    let text = text
        .replace("timing = \"hardware\"", &format!("timing = \"{timing}\""))
        .replace("threshold_lp = \"auto\"", "threshold_lp = 5.0")
        .replace("threshold_pd = \"auto\"", "threshold_pd = 2.0");
    std::fs::write(&config, text).unwrap();
    let prefix = TestPrefix::new(&format!("cu{}", &timing[..2]));
    let duration_s = 12;
    let mut cmd = command("hybrot", &prefix);
    cmd.env("HYBROT_COMEDI_LIBRARY", double())
        .env("HYBROT_COMEDI_DOUBLE_INPUTS", "pyloric")
        .arg("up")
        .arg("--config")
        .arg(&config)
        .arg("--duration")
        .arg(duration_s.to_string())
        .arg("--record")
        .arg(&file);
    let out = run_with_limit(cmd, Duration::from_secs(120));
    assert!(
        out.status.success(),
        "hybrot up ({timing}): {}",
        stderr(&out)
    );
    let rec = read_recording(&file).expect("recording");
    let info = rec.run_info.as_ref().expect("/run/info");
    assert_eq!(info.card, "comedi comedi_double hybrot-double");
    assert_eq!(info.card_timing, timing);
    let report = latency_report(&rec, 250.0);
    assert_eq!(report.samples.gap_count, 0, "{:?}", report.samples.gaps);
    let clock = report.sample_clock.as_ref().expect("samples");
    assert_eq!((clock.missing, clock.duplicates), (0, 0), "{clock:?}");
    // A ~1 s rhythm for 12 s, 5 s of which calibrate the normaliser.
    assert!(
        report.complete_cycles >= 3,
        "{} cycles",
        report.complete_cycles
    );
    let reaction = report.reaction_ms.expect("burst-triggered injections");
    assert!(reaction.count >= 3, "{reaction:?}");
    assert!(reaction.p50 < 250.0, "{reaction:?}");
    assert!(leftovers(&prefix).is_empty(), "{:?}", leftovers(&prefix));
}

#[test]
fn closed_loop_on_the_stand_in_board_with_hardware_timing() {
    run_closed_loop("hardware");
}

#[test]
fn closed_loop_on_the_stand_in_board_with_software_timing() {
    run_closed_loop("software");
}

#[test]
fn a_buffer_overrun_stops_acquisition_loudly_and_keeps_the_samples_before_it() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("overrun.mcap");
    let prefix = TestPrefix::new("cov");
    let mut cmd = command("hybrot", &prefix);
    cmd.env("HYBROT_COMEDI_LIBRARY", double())
        .env("HYBROT_COMEDI_DOUBLE_FAULT", "overrun-after=5000")
        .arg("loopback")
        .arg("--config")
        .arg(shipped_config("lab-loopback.toml"))
        .arg("--duration")
        .arg("20")
        .arg("--record")
        .arg(&file);
    let out = run_with_limit(cmd, Duration::from_secs(60));
    let err = stderr(&out);
    assert!(!out.status.success(), "an overrun must fail the run: {err}");
    assert!(err.contains("overran after 5000 scans"), "{err}");
    let rec = read_recording(&file).expect("recording");
    let clock = hybrot_analysis::sample_clock_stats(&rec).expect("samples");
    assert_eq!((clock.first_sample, clock.last_sample), (0, 4999));
    assert_eq!((clock.missing, clock.duplicates), (0, 0));
    let overruns: Vec<u64> = rec
        .health
        .get("acquire")
        .map(|h| h.iter().map(|h| h.card_overruns).collect())
        .unwrap_or_default();
    assert_eq!(overruns.last(), Some(&1), "acquire health: {overruns:?}");
}

#[test]
fn hybrot_devices_lists_the_stand_in_board() {
    let prefix = TestPrefix::new("cdev");
    let mut cmd = command("hybrot", &prefix);
    cmd.env("HYBROT_COMEDI_LIBRARY", double()).args([
        "devices",
        "--device",
        "/dev/comedi0",
        "--json",
    ]);
    let out = run_with_limit(cmd, Duration::from_secs(20));
    assert!(out.status.success(), "{}", stderr(&out));
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let dev = &json[0];
    assert_eq!(dev["driver"], "comedi_double");
    assert_eq!(dev["board"], "hybrot-double");
    let ai = &dev["subdevices"][0];
    assert_eq!(ai["kind"], "analog-input");
    assert_eq!(ai["channels"], 16);
    assert_eq!(ai["maxdata"], 65535);
    assert_eq!(ai["commands"], true);
    assert_eq!(ai["ranges"].as_array().unwrap().len(), 4);
    assert_eq!(ai["ranges"][0]["min"], -10.0);
    assert_eq!(dev["subdevices"][1]["kind"], "analog-output");

    let mut text = command("hybrot", &prefix);
    text.env("HYBROT_COMEDI_LIBRARY", double())
        .args(["devices", "--device", "/dev/comedi0"]);
    let out = run_with_limit(text, Duration::from_secs(20));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("range 0: [-10, 10] V"), "{stdout}");
}

#[test]
fn a_missing_device_is_a_typed_error_naming_the_call_and_the_device() {
    let prefix = TestPrefix::new("cmis");
    let mut cmd = command("hybrot", &prefix);
    cmd.env("HYBROT_COMEDI_LIBRARY", double())
        .env("HYBROT_COMEDI_DOUBLE_FAULT", "missing-device")
        .args(["devices", "--device", "/dev/comedi0"]);
    let out = run_with_limit(cmd, Duration::from_secs(20));
    assert_eq!(out.status.code(), Some(1));
    let err = stderr(&out);
    assert!(
        err.contains("comedi_open on /dev/comedi0: No such file or directory"),
        "{err}"
    );

    // A board whose range table cannot be read: the failing call, by name.
    let mut cmd = command("hybrot", &prefix);
    cmd.env("HYBROT_COMEDI_LIBRARY", double())
        .env("HYBROT_COMEDI_DOUBLE_FAULT", "bad-range")
        .arg("loopback")
        .arg("--config")
        .arg(shipped_config("lab-loopback.toml"));
    let out = run_with_limit(cmd, Duration::from_secs(20));
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains("acquire.card: comedi_get_n_ranges on /dev/comedi0: Invalid argument"),
        "{err}"
    );
}

#[test]
fn a_missing_library_names_the_debian_package() {
    let prefix = TestPrefix::new("clib");
    let mut cmd = command("hybrot", &prefix);
    cmd.env("HYBROT_COMEDI_LIBRARY", "/nonexistent/libcomedi.so.0")
        .arg("devices");
    let out = run_with_limit(cmd, Duration::from_secs(20));
    assert_eq!(out.status.code(), Some(1));
    let err = stderr(&out);
    assert!(err.contains("apt install libcomedi0"), "{err}");

    // The acquisition stage refuses the same way, before sampling anything.
    let mut acquire = command("hybrot-acquire", &prefix);
    acquire
        .env("HYBROT_COMEDI_LIBRARY", "/nonexistent/libcomedi.so.0")
        .arg("--config")
        .arg(shipped_config("lab.toml"));
    let out = run_with_limit(acquire, Duration::from_secs(20));
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(err.contains("apt install libcomedi0"), "{err}");
}

/// Against Debian's comedilib: no board and no kernel module on this machine, so
/// opening `/dev/comedi0` must fail cleanly with comedilib's own message.
#[test]
#[ignore = "needs comedilib (apt install libcomedi0) and no real board: cargo test -- --include-ignored"]
fn the_real_comedilib_reports_a_missing_board_as_a_typed_error() {
    let installed = [
        "/usr/lib/libcomedi.so.0",
        "/usr/lib/x86_64-linux-gnu/libcomedi.so.0",
    ]
    .iter()
    .any(|p| Path::new(p).exists());
    assert!(
        installed,
        "needs libcomedi.so.0 (apt install libcomedi0; .ci/run does)"
    );
    assert!(
        !Path::new("/dev/comedi0").exists(),
        "needs a machine without a real /dev/comedi0 (this test opens it and expects failure)"
    );
    let prefix = TestPrefix::new("creal");
    let mut cmd = command("hybrot", &prefix);
    cmd.env_remove("HYBROT_COMEDI_LIBRARY")
        .args(["devices", "--device", "/dev/comedi0"]);
    let out = run_with_limit(cmd, Duration::from_secs(20));
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    let err = stderr(&out);
    assert!(err.contains("comedi_open on /dev/comedi0"), "{err}");
    assert!(err.contains("No such file or directory"), "{err}");

    // With no argument, no device files: a clear message, exit 1.
    let mut all = command("hybrot", &prefix);
    all.env_remove("HYBROT_COMEDI_LIBRARY").arg("devices");
    let out = run_with_limit(all, Duration::from_secs(20));
    assert_eq!(out.status.code(), Some(1));
    assert!(
        stderr(&out).contains("no Comedi device files"),
        "{}",
        stderr(&out)
    );

    // The acquisition stage on lab.toml fails with the same typed error.
    let mut acquire = command("hybrot-acquire", &prefix);
    acquire
        .env_remove("HYBROT_COMEDI_LIBRARY")
        .arg("--config")
        .arg(shipped_config("lab.toml"));
    let out = run_with_limit(acquire, Duration::from_secs(20));
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("comedi_open on /dev/comedi0"),
        "{}",
        stderr(&out)
    );
}

/// `hybrot up` / `loopback` check the board before any stage starts: a range the
/// board lacks, or a rate its scan clock cannot make exactly, is one message.
#[test]
fn a_board_that_cannot_run_the_settings_is_refused_before_anything_starts() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(shipped_config("lab-loopback.toml")).unwrap();
    let cases = [
        (
            text.replacen("\nrange = 0", "\nrange = 7", 1),
            "acquire.card.inputs[0]: range 7 does not exist on channel 0 (it has 4",
        ),
        (
            // 3 kHz: a 333,333 ns period, which the stand-in's 50 ns timebase cannot make.
            text.replace("sample_rate_hz = 10000", "sample_rate_hz = 3000"),
            "ns, not the 333333 ns of pipeline.sample_rate_hz",
        ),
    ];
    for (i, (config_text, expected)) in cases.iter().enumerate() {
        assert_ne!(config_text, &text, "case {i}: lab-loopback.toml changed");
        let config = dir.path().join(format!("bad{i}.toml"));
        std::fs::write(&config, config_text).unwrap();
        let prefix = TestPrefix::new("cpre");
        let mut cmd = command("hybrot", &prefix);
        cmd.env("HYBROT_COMEDI_LIBRARY", double())
            .arg("loopback")
            .arg("--config")
            .arg(&config)
            .arg("--duration")
            .arg("5");
        let out = run_with_limit(cmd, Duration::from_secs(30));
        assert!(!out.status.success(), "case {i}");
        let err = stderr(&out);
        assert!(err.contains(expected), "case {i}: {err}");
        assert!(
            !err.contains("stages up"),
            "case {i}: a stage started: {err}"
        );
    }
}
