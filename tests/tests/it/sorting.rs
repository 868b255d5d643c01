//! Trained spike sorters in the real pipeline: `hybrot up` records a synthetic
//! preparation, `hybrot train` fits k-means (no labels, one electrode) and the
//! encoder + MLP (ground-truth labels) on it, then the MLP sorts a second
//! preparation with another seed live (`hybrot up --classifier mlp --model`), and
//! `hybrot evaluate` scores it and re-sorts it offline with k-means. A model made
//! for another window length is refused by `hybrot up` and by the stage itself.

#![allow(clippy::expect_used, clippy::unwrap_used)] // tests fail loudly by design

use std::path::{Path, PathBuf};
use std::time::Duration;

use hybrot_integration_tests::{
    command, hybrot_under, run_with_limit, shipped_config, stderr, TestPrefix,
};
use hybrot_recording::read_recording_strict;

/// sim.toml with a 0.6 s period (more cycles per second of test), a 2 s normaliser
/// calibration and the given seed and window length.
fn config(dir: &Path, seed: u64, window: usize) -> PathBuf {
    let mut text = std::fs::read_to_string(shipped_config("sim.toml")).expect("sim.toml");
    for (from, to) in [
        (
            "mean_period_s = 1.0".to_string(),
            "mean_period_s = 0.6".to_string(),
        ),
        ("calibration_s = 5.0".into(), "calibration_s = 2.0".into()),
        ("seed = 1".into(), format!("seed = {seed}")),
        (
            "window_samples = 200".into(),
            format!("window_samples = {window}"),
        ),
    ] {
        assert!(text.contains(&from), "sim.toml lacks `{from}`");
        text = text.replacen(&from, &to, 1);
    }
    let path = dir.join(format!("seed{seed}_w{window}.toml"));
    std::fs::write(&path, text).expect("write config");
    path
}

fn up(
    prefix: &str,
    config: &Path,
    seconds: u32,
    file: &Path,
    extra: &[&str],
) -> std::process::Output {
    let mut cmd = command("hybrot", prefix);
    cmd.arg("up")
        .arg("--config")
        .arg(config)
        .arg("--duration")
        .arg(seconds.to_string())
        .arg("--record")
        .arg(file)
        .args(extra);
    run_with_limit(cmd, Duration::from_secs(u64::from(seconds) + 90))
}

fn hybrot(prefix: &str, args: &[&str]) -> std::process::Output {
    hybrot_under(prefix, args, Duration::from_secs(240))
}

fn mean(report: &serde_json::Value, which: &str) -> f64 {
    report[which]["mean"].as_f64().unwrap_or(-1.0)
}

#[test]
fn train_on_one_preparation_sort_another() {
    let dir = tempfile::tempdir().expect("tempdir");
    let prefix = TestPrefix::new("sort");
    let path = |name: &str| dir.path().join(name);
    let s = |p: &PathBuf| p.to_str().unwrap().to_string();

    let train_rec = path("train.mcap");
    let out = up(&prefix, &config(dir.path(), 1, 200), 24, &train_rec, &[]);
    assert!(out.status.success(), "hybrot up failed: {}", stderr(&out));

    let (km, mlp) = (path("km.json"), path("mlp.json"));
    let out = hybrot(
        &prefix,
        &[
            "train",
            "--from",
            &s(&train_rec),
            "--classifier",
            "kmeans",
            "--out",
            &s(&km),
        ],
    );
    assert!(out.status.success(), "train kmeans: {}", stderr(&out));
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    println!("{text}");
    assert!(text.contains("class map confidence"), "{text}");
    let model: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&km).unwrap()).unwrap();
    let mut classes: Vec<&str> = model["classes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_str().unwrap())
        .collect();
    classes.sort_unstable();
    assert_eq!(
        classes,
        ["LP", "PD", "PY", "noise"],
        "every neuron found without labels"
    );
    assert_eq!(model["training"]["labels"], "none");
    assert!(model["training"]["mapping_confidence"].as_f64().unwrap() > 0.5);

    // A one-electrode pipeline (no intracellular channel at all) trains the same way
    // from the same recording's extracellular channel.
    let one = path("one.toml");
    std::fs::write(
        &one,
        "[pipeline]\nchannels = [\"extracellular\"]\n[window]\ncalibration_s = 2.0\n",
    )
    .unwrap();
    let km1 = path("km1.json");
    let train_one = |labels: &str, out: &PathBuf| {
        hybrot(
            &prefix,
            &[
                "train",
                "--from",
                &s(&train_rec),
                "--config",
                &s(&one),
                "--classifier",
                "kmeans",
                "--labels",
                labels,
                "--out",
                &s(out),
            ],
        )
    };
    let out = train_one("none", &km1);
    assert!(out.status.success(), "one-channel train: {}", stderr(&out));
    let one_model: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&km1).unwrap()).unwrap();
    assert_eq!(one_model["classes"].as_array().unwrap().len(), 4);
    assert_eq!(one_model["pipeline"]["window_channel"], "extracellular");
    let out = train_one("threshold", &path("never.json"));
    assert!(!out.status.success());
    assert!(stderr(&out).contains("two electrodes"), "{}", stderr(&out));

    let out = hybrot(
        &prefix,
        &[
            "train",
            "--from",
            &s(&train_rec),
            "--classifier",
            "mlp",
            "--labels",
            "truth",
            "--epochs",
            "120",
            "--out",
            &s(&mlp),
        ],
    );
    assert!(out.status.success(), "train mlp: {}", stderr(&out));
    println!("{}", String::from_utf8_lossy(&out.stdout));

    // Another preparation (seed 2), sorted live by the MLP.
    let test_rec = path("test.mcap");
    let out = up(
        &prefix,
        &config(dir.path(), 2, 200),
        16,
        &test_rec,
        &["--classifier", "mlp", "--model", &s(&mlp)],
    );
    assert!(
        out.status.success(),
        "hybrot up --classifier mlp: {}",
        stderr(&out)
    );
    let rec = read_recording_strict(&test_rec).unwrap();
    let info = rec.run_info.as_ref().unwrap();
    assert_eq!(info.classifier, "mlp");
    assert!(info.model_file.ends_with("mlp.json"), "{}", info.model_file);
    assert!(rec.labels.len() > 50 && rec.events.len() > 20);

    let out = hybrot(&prefix, &["evaluate", &s(&test_rec), "--json"]);
    assert!(out.status.success(), "evaluate: {}", stderr(&out));
    let live: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    println!(
        "live mlp: before {:.3} after {:.3}",
        mean(&live, "before_fsm"),
        mean(&live, "after_fsm")
    );
    assert!(mean(&live, "after_fsm") >= 0.9, "{live:#}");
    assert!(
        mean(&live, "before_fsm") < mean(&live, "after_fsm"),
        "{live:#}"
    );

    // The same recording re-sorted offline by the unsupervised k-means model.
    let out = hybrot(
        &prefix,
        &[
            "evaluate",
            &s(&test_rec),
            "--classifier",
            "kmeans",
            "--model",
            &s(&km),
            "--json",
        ],
    );
    assert!(out.status.success(), "evaluate kmeans: {}", stderr(&out));
    let offline: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    println!("offline kmeans: after {:.3}", mean(&offline, "after_fsm"));
    assert!(offline["sorter"].as_str().unwrap().starts_with("kmeans"));
    assert!(mean(&offline, "after_fsm") >= 0.8, "{offline:#}");

    // Against the threshold classifier run over the same samples.
    let out = hybrot(
        &prefix,
        &[
            "evaluate",
            &s(&test_rec),
            "--against",
            "threshold",
            "--json",
        ],
    );
    assert!(
        out.status.success(),
        "evaluate --against threshold: {}",
        stderr(&out)
    );
    let vs: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(vs["against"], "threshold");
    assert!(
        mean(&vs, "after_fsm") > 0.0 && mean(&vs, "after_fsm") < 1.0,
        "{vs:#}"
    );

    // A pipeline with 256-sample windows refuses the 200-sample model, in the CLI
    // and in the stage itself.
    let wide = config(dir.path(), 1, 256);
    let out = up(
        &prefix,
        &wide,
        5,
        &path("never.mcap"),
        &["--classifier", "mlp", "--model", &s(&mlp)],
    );
    assert!(!out.status.success());
    let e = stderr(&out);
    assert!(
        e.contains("window length") && e.contains("200 samples") && e.contains("256 samples"),
        "{e}"
    );
    assert!(
        !path("never.mcap").exists(),
        "nothing may start with a refused model"
    );
    let mut stage = command("hybrot-classify", &prefix);
    stage
        .arg("--config")
        .arg(&wide)
        .args(["--classifier", "mlp", "--model", &s(&mlp)]);
    let out = run_with_limit(stage, Duration::from_secs(30));
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("window.window_samples"),
        "{}",
        stderr(&out)
    );

    // A damaged model file is named with its line and column.
    let broken = path("broken.json");
    std::fs::write(
        &broken,
        "{\"format\": \"hybrot-sorter\",\n \"version\": 1,\n",
    )
    .unwrap();
    let out = up(
        &prefix,
        &config(dir.path(), 1, 200),
        5,
        &path("never.mcap"),
        &["--classifier", "kmeans", "--model", &s(&broken)],
    );
    assert!(!out.status.success());
    let e = stderr(&out);
    assert!(e.contains("broken.json") && e.contains("line 3"), "{e}");
}
