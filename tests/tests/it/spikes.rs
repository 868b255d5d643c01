//! The spike-level sorter end to end: `hybrot train --classifier spikes` on one
//! synthetic preparation (offline, `hybrot simulate`), then `hybrot up --classifier
//! spikes` sorts another seed live through the classify stage, and the live FSM
//! onsets equal an offline re-sort's (`hybrot evaluate --classifier spikes
//! --events`). A preparation whose nerve shows no neuron is refused loudly (exit
//! 3, no model) unless `--accept-low-confidence`, and `--map` sets classes by hand.

#![allow(clippy::expect_used, clippy::unwrap_used)] // tests fail loudly by design

use std::path::{Path, PathBuf};
use std::time::Duration;

use hybrot_integration_tests::{
    command, hybrot_under, run_with_limit, shipped_config, text, TestPrefix,
};
use hybrot_recording::read_recording_strict;

/// sim.toml with a 0.6 s period, a 2 s normaliser calibration, the given seed and
/// any other replacements.
fn config(dir: &Path, name: &str, seed: u64, more: &[(&str, &str)]) -> PathBuf {
    let mut text = std::fs::read_to_string(shipped_config("sim.toml")).expect("sim.toml");
    let seed_line = format!("seed = {seed}");
    let mut all: Vec<(&str, &str)> = vec![
        ("mean_period_s = 1.0", "mean_period_s = 0.6"),
        ("calibration_s = 5.0", "calibration_s = 2.0"),
        ("seed = 1", &seed_line),
    ];
    all.extend_from_slice(more);
    for (from, to) in all {
        assert!(text.contains(from), "sim.toml lacks `{from}`");
        text = text.replacen(from, to, 1);
    }
    let path = dir.join(name);
    std::fs::write(&path, text).expect("write config");
    path
}

fn hybrot(prefix: &str, args: &[&str], limit_s: u64) -> std::process::Output {
    hybrot_under(prefix, args, Duration::from_secs(limit_s))
}

fn s(p: &Path) -> String {
    p.to_str().unwrap().to_string()
}

fn simulate(prefix: &str, cfg: &Path, out: &Path, secs: &str) {
    let o = hybrot(
        prefix,
        &[
            "simulate",
            "--config",
            &s(cfg),
            "--duration",
            secs,
            "--out",
            &s(out),
        ],
        120,
    );
    assert!(o.status.success(), "simulate: {}", text(&o.stderr));
}

#[test]
fn trained_on_one_seed_sorts_another_live_as_offline() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = TestPrefix::new("spikes");
    let p = |n: &str| dir.path().join(n);
    let train_rec = p("train.mcap");
    simulate(
        &prefix,
        &config(dir.path(), "seed1.toml", 1, &[]),
        &train_rec,
        "40",
    );
    let model = p("spikes.json");
    let o = hybrot(
        &prefix,
        &[
            "train",
            "--from",
            &s(&train_rec),
            "--classifier",
            "spikes",
            "--out",
            &s(&model),
        ],
        120,
    );
    let out = text(&o.stdout);
    println!("{out}");
    assert!(o.status.success(), "train: {}\n{out}", text(&o.stderr));
    assert!(
        out.contains("confidence per neuron") && out.contains("units by BIC"),
        "{out}"
    );
    // The picture is written beside the model.
    let png = std::fs::read(p("spikes.png")).expect("picture");
    assert!(png.starts_with(&[0x89, b'P', b'N', b'G']));
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&model).unwrap()).unwrap();
    assert_eq!(m["sorter"]["kind"], "spikes");
    let classes: Vec<&str> = m["classes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_str().unwrap())
        .collect();
    for n in ["LP", "PY", "PD"] {
        assert!(classes.contains(&n), "{classes:?}");
    }
    for c in m["training"]["neuron_confidence"].as_array().unwrap() {
        assert!(c.as_f64().unwrap() >= 0.7, "{m}");
    }

    // Another preparation, sorted live.
    let live = p("live.mcap");
    let mut cmd = command("hybrot", &prefix);
    cmd.args(["up", "--config"])
        .arg(config(dir.path(), "seed2.toml", 2, &[]))
        .args(["--duration", "16", "--record"])
        .arg(&live)
        .args(["--classifier", "spikes", "--model"])
        .arg(&model);
    let o = run_with_limit(cmd, Duration::from_secs(120));
    assert!(
        o.status.success(),
        "up --classifier spikes: {}",
        text(&o.stderr)
    );
    let rec = read_recording_strict(&live).unwrap();
    assert_eq!(rec.run_info.as_ref().unwrap().classifier, "spikes");
    assert!(rec.events.len() > 40, "{} events", rec.events.len());
    let o = hybrot(&prefix, &["evaluate", &s(&live), "--json"], 120);
    assert!(o.status.success(), "evaluate: {}", text(&o.stderr));
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let after = report["after_fsm"]["mean"].as_f64().unwrap();
    println!("live spikes sorter, mean Jaccard after the FSM: {after:.3}");
    assert!(after > 0.9, "{report}");

    // The same recording re-sorted offline gives the live onsets.
    let csv = p("offline.csv");
    let o = hybrot(
        &prefix,
        &[
            "evaluate",
            &s(&live),
            "--classifier",
            "spikes",
            "--model",
            &s(&model),
            "--events",
            &s(&csv),
        ],
        120,
    );
    assert!(o.status.success(), "offline evaluate: {}", text(&o.stderr));
    let offline: Vec<(String, u64)> = std::fs::read_to_string(&csv)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[0].to_string(), f[1].parse().unwrap())
        })
        .collect();
    let recorded: Vec<(String, u64)> = rec
        .events
        .iter()
        .map(|e| (e.neuron.clone(), e.onset_sample))
        .collect();
    assert_eq!(recorded, offline, "live and offline onsets differ");
}

#[test]
fn a_nerve_without_neurons_is_refused_loudly_and_map_overrides() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = TestPrefix::new("spikes_low");
    let p = |n: &str| dir.path().join(n);
    // The nerve carries noise only; PD's membrane still bursts.
    let cfg = config(
        dir.path(),
        "silent.toml",
        3,
        &[
            ("lp_spike_v = 1.0", "lp_spike_v = 0.0"),
            ("py_spike_v = 0.08", "py_spike_v = 0.0"),
            ("pd_spike_v = 0.15", "pd_spike_v = 0.0"),
        ],
    );
    let rec = p("silent.mcap");
    simulate(&prefix, &cfg, &rec, "20");
    let model = p("m.json");
    let train = |extra: &[&str]| {
        let mut args = vec![
            "train",
            "--from",
            rec.to_str().unwrap(),
            "--classifier",
            "spikes",
            "--out",
            model.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        hybrot(&prefix, &args, 120)
    };
    let o = train(&[]);
    assert_eq!(o.status.code(), Some(3), "{}", text(&o.stderr));
    assert!(
        text(&o.stderr).contains("LOW CONFIDENCE"),
        "{}",
        text(&o.stderr)
    );
    assert!(!model.exists(), "a refused model must not be written");
    let o = train(&["--accept-low-confidence"]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(model.exists());
    // A person's correction is applied and recorded, and the check is theirs.
    let o = train(&["--map", "0=LP"]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&model).unwrap()).unwrap();
    assert_eq!(m["classes"][0], "LP");
    assert!(
        m["training"]["mapping_overrides"][0]
            .as_str()
            .unwrap()
            .starts_with("0=LP"),
        "{m}"
    );
    let o = train(&["--map", "99=LP"]);
    assert!(!o.status.success());
    assert!(
        text(&o.stderr).contains("classes 0 to"),
        "{}",
        text(&o.stderr)
    );
}

/// The real excerpt (`shared/data/gnb-interplay/example_var_exp1.csv`: extracellular
/// nerve + PD intracellular, 5.1 s, the thesis lab's setup), trained on and scored on
/// itself (the only file of its kind long enough): 5 s hold 2–3 PD cycles, so the
/// class map cannot be confident and training says so (exit 3); accepted anyway, the
/// live sorter's events hit every true LP burst and 3 of the 4 PD bursts within 1 ms
/// (the reference: PD from the intracellular channel, LP from the nerve's largest
/// units, `scripts/gnb_reference_bursts.py`).
#[test]
#[ignore = "needs ../shared/data (beside the checkout) and python3 with numpy: cargo test -- --include-ignored"]
fn the_real_excerpt_is_flagged_low_confidence_and_finds_lp_and_pd() {
    let root = hybrot_integration_tests::workspace();
    let csv = root.join("../shared/data/gnb-interplay/example_var_exp1.csv");
    assert!(
        csv.exists(),
        "needs {} (../shared/data beside the checkout)",
        csv.display()
    );
    let dir = tempfile::tempdir().unwrap();
    let prefix = TestPrefix::new("spikes_gnb");
    let p = |n: &str| dir.path().join(n);
    let truth = std::process::Command::new("python3")
        .arg(root.join("scripts/gnb_reference_bursts.py"))
        .arg(&csv)
        .output()
        .expect("python3 runs scripts/gnb_reference_bursts.py");
    assert!(truth.status.success(), "{}", text(&truth.stderr));
    std::fs::write(p("truth.csv"), &truth.stdout).unwrap();
    let rec = p("gnb.mcap");
    let o = hybrot(
        &prefix,
        &[
            "import",
            &s(&csv),
            "--out",
            &s(&rec),
            "--rate",
            "10000",
            "--channels",
            "extracellular=0,intracellular=1",
            "--truth",
            &s(&p("truth.csv")),
        ],
        60,
    );
    assert!(o.status.success(), "import: {}", text(&o.stderr));
    // lab.toml with a 1 s normaliser (the excerpt is 5 s long).
    let lab = std::fs::read_to_string(shipped_config("lab.toml")).unwrap();
    assert!(lab.contains("calibration_s = 5.0"));
    let cfg = p("lab-1s.toml");
    std::fs::write(
        &cfg,
        lab.replacen("calibration_s = 5.0", "calibration_s = 1.0", 1),
    )
    .unwrap();
    let model = p("m.json");
    let train = |extra: &[&str]| {
        let mut args = vec![
            "train",
            "--from",
            rec.to_str().unwrap(),
            "--config",
            cfg.to_str().unwrap(),
            "--classifier",
            "spikes",
            "--out",
            model.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        hybrot(&prefix, &args, 60)
    };
    let o = train(&[]);
    assert_eq!(
        o.status.code(),
        Some(3),
        "{}\n{}",
        text(&o.stdout),
        text(&o.stderr)
    );
    assert!(text(&o.stderr).contains("LOW CONFIDENCE"));
    let o = train(&["--accept-low-confidence"]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let o = hybrot(
        &prefix,
        &[
            "evaluate",
            &s(&rec),
            "--config",
            &s(&cfg),
            "--classifier",
            "spikes",
            "--model",
            &s(&model),
            "--json",
        ],
        60,
    );
    assert!(o.status.success(), "evaluate: {}", text(&o.stderr));
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    println!("{}", serde_json::to_string_pretty(&r["neurons"]).unwrap());
    let (lp, pd) = (&r["neurons"]["LP"], &r["neurons"]["PD"]);
    assert_eq!(lp["true_bursts"], 4, "{r}");
    assert_eq!(lp["matched"], 4, "{r}");
    assert_eq!(pd["true_bursts"], 4, "{r}");
    assert!(pd["matched"].as_u64().unwrap() >= 3, "{r}");
    for n in [lp, pd] {
        assert!(
            n["onset_error_ms"]["median"].as_f64().unwrap().abs() < 1.0,
            "{r}"
        );
    }
}
