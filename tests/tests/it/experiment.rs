//! `hybrot experiment falls` on a recording of `hybrot simulate --config
//! config/sim.toml`: the robots are driven by exactly the onsets the offline
//! sort decides (the same count `hybrot evaluate --events` writes), the same
//! recording and seed give the same report, the walks of each robot fill the
//! run, `--respawn both` keeps the two robots' falls in step, and a run longer
//! than the recording is cut to it, saying so.

#![allow(clippy::expect_used, clippy::unwrap_used)] // tests fail loudly by design

use std::path::Path;
use std::process::Output;
use std::time::Duration;

use hybrot_integration_tests::{hybrot_offline, ok, shipped_config, text};

const LIMIT: Duration = Duration::from_secs(300);

fn hybrot(args: &[&str]) -> Output {
    hybrot_offline(args, LIMIT)
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn falls_json(rec: &Path, extra: &[&str]) -> (serde_json::Value, String) {
    let mut args = vec!["experiment", "falls", s(rec), "--json"];
    args.extend_from_slice(extra);
    let o = hybrot(&args);
    let out = ok(&o, "hybrot experiment falls");
    (
        serde_json::from_str(&out).expect("the report is JSON"),
        text(&o.stderr),
    )
}

#[test]
fn falls_experiment_on_a_simulated_recording() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("sim.mcap");
    let config = shipped_config("sim.toml");
    ok(
        &hybrot(&[
            "simulate",
            "--config",
            s(&config),
            "--duration",
            "90",
            "--seed",
            "4",
            "--out",
            s(&rec),
        ]),
        "hybrot simulate",
    );
    // The onsets the offline sort decides, by the evaluate command's own writer.
    let csv = dir.path().join("events.csv");
    ok(
        &hybrot(&[
            "evaluate",
            s(&rec),
            "--classifier",
            "threshold",
            "--events",
            s(&csv),
        ]),
        "hybrot evaluate",
    );
    let decided: Vec<u64> = std::fs::read_to_string(&csv)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.rsplit(',').next().unwrap().parse().unwrap())
        .collect();
    assert!(decided.len() > 150, "{} onsets in 90 s", decided.len());

    let (each, stderr) = falls_json(&rec, &["--minutes", "5"]);
    assert!(
        stderr.contains("the experiment runs 1.5 min, not 5"),
        "a run longer than the recording is cut, saying so: {stderr}"
    );
    let duration = each["duration_s"].as_f64().unwrap();
    assert!((duration - 90.0).abs() < 0.01, "{duration}");
    // Every onset decided within the run acts (the last physics step is just
    // short of 90 s, so an onset decided in its final instant may not).
    let within = decided
        .iter()
        .filter(|&&d| (d as f64) < 90.0 * 10_000.0 - 50.0)
        .count();
    let used = each["onsets_used"].as_u64().unwrap() as usize;
    assert!(
        used == within || used == within + 1,
        "{used} onsets used, {within} decided within the run"
    );
    let robots = each["robots"].as_array().unwrap();
    assert_eq!(robots[0]["rotation"], "none");
    assert_eq!(robots[1]["rotation"], "forward");
    for r in robots {
        let walks = r["walks"].as_array().unwrap();
        let total: f64 = walks
            .iter()
            .map(|w| w["duration_s"].as_f64().unwrap())
            .sum();
        assert!(
            (total - duration).abs() < 0.1,
            "respawn each: the walks fill the run ({total} s of {duration} s)"
        );
        let falls = walks.iter().filter(|w| w["fell"] == true).count() as u64;
        assert_eq!(r["falls"].as_u64().unwrap(), falls);
        // The real-label controller sees one cycle per LP onset after the first.
        assert!(r["cycles"].as_u64().unwrap() > 50, "{r}");
    }

    // The same recording and seed give the same report.
    let (again, _) = falls_json(&rec, &["--minutes", "5"]);
    assert_eq!(each["robots"], again["robots"]);

    let (both, _) = falls_json(&rec, &["--respawn", "both", "--rotation", "backward"]);
    let robots = both["robots"].as_array().unwrap();
    assert_eq!(robots[1]["rotation"], "backward");
    let f: Vec<i64> = robots
        .iter()
        .map(|r| r["falls"].as_i64().unwrap())
        .collect();
    assert!(
        (f[0] - f[1]).abs() <= 1,
        "respawn both: the robots restart together, so their falls stay in step: {f:?}"
    );

    // Not a recording: refused with the file named.
    let bogus = dir.path().join("not.mcap");
    std::fs::write(&bogus, b"nothing here").unwrap();
    let o = hybrot(&["experiment", "falls", s(&bogus)]);
    assert!(!o.status.success());
    assert!(text(&o.stderr).contains("not.mcap"), "{}", text(&o.stderr));
}
