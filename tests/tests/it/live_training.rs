//! `hybrot up --classifier spikes --train-for SECS` (issue 20, "from electrode to
//! closed loop in one command"): on the virtual preparation (config/model.toml,
//! `hybrot up`'s default) the classify stage trains the spike sorter on the first
//! 30 s of the run, prints `hybrot train`'s report, writes the model and its
//! picture, switches without a restart, and the rest of the run scores ≥ 0.85
//! mean Jaccard after the FSM against the truth; no label, event or current
//! before the switch; a classify stage killed after the switch comes back with
//! the trained sorter (no second training). A preparation whose nerve carries
//! no neuron is refused: the injection stays at zero for the whole run, and the
//! run says why on stderr and in the recording.

#![allow(clippy::expect_used, clippy::unwrap_used)] // tests fail loudly by design

use std::path::{Path, PathBuf};
use std::time::Duration;

use hybrot_integration_tests::{
    command, eventually, run_with_limit, shipped_config, text, wait_with_limit, ChildGuard,
    TestPrefix,
};
use hybrot_ipc_schema::Stage;
use hybrot_recording::{read_run, TrainingRecord};
use hybrot_runtime::liveness;

fn classify_pid(prefix: &str) -> Option<i32> {
    if !liveness::is_alive(prefix, Stage::Classify).unwrap_or(false) {
        return None;
    }
    std::fs::read_to_string(liveness::lock_path(prefix, Stage::Classify))
        .ok()?
        .trim()
        .parse()
        .ok()
}

/// The classify stage's decided live training, from its state file.
fn decided_phase(prefix: &str) -> Option<String> {
    let path = PathBuf::from(format!(
        "/dev/shm/{prefix}hybrot_classify_live_training.state"
    ));
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()?;
    v["phase"].as_str().map(str::to_string)
}

fn phases(training: &[TrainingRecord]) -> Vec<&str> {
    training.iter().map(|t| t.phase.as_str()).collect()
}

#[test]
fn trains_for_30_s_switches_and_the_rest_of_the_run_scores() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = TestPrefix::new("trainfor");
    let rec_path = dir.path().join("run.mcap");
    let model = dir.path().join("sorter.json");
    let stdout = dir.path().join("stdout.txt");
    let stderr = dir.path().join("stderr.txt");
    // 5 s calibration + 30 s training + the training itself (seconds) + about
    // 30 s scored.
    let mut cmd = command("hybrot", &prefix);
    cmd.args(["up", "--duration", "72", "--record"])
        .arg(&rec_path)
        // At the default floor (0.75, docs/accuracy.md's calibration): 30 s of
        // this preparation give LP 1.00, PY 0.99, PD 1.00 on `hybrot simulate
        // --seed 1 --duration 35` (before the intracellular threshold could
        // rise above 50 σ: LP 0.70, PY 0.74, and this test asked for 0.5).
        .args(["--classifier", "spikes", "--train-for", "30", "--model"])
        .arg(&model)
        .stdout(std::fs::File::create(&stdout).unwrap())
        .stderr(std::fs::File::create(&stderr).unwrap());
    let up = ChildGuard::new(cmd.spawn().expect("hybrot up"));

    // Once switched, the classify stage is killed: the restarted one must take
    // the trained sorter over, not train again.
    let switched = eventually(Duration::from_secs(70), || {
        (decided_phase(&prefix).as_deref() == Some("switched")).then_some(())
    });
    assert!(
        switched.is_some(),
        "no switch: {}",
        std::fs::read_to_string(&stderr).unwrap_or_default()
    );
    let killed = classify_pid(&prefix).expect("classify is running");
    // SAFETY: sends a signal to a process of this test's own pipeline.
    unsafe { libc::kill(killed, libc::SIGKILL) };
    let back = eventually(Duration::from_secs(10), || {
        classify_pid(&prefix).filter(|&p| p != killed)
    });
    assert!(back.is_some(), "classify did not come back");

    let o = wait_with_limit(up.take(), Duration::from_secs(120));
    let out = std::fs::read_to_string(&stdout).unwrap();
    let err = std::fs::read_to_string(&stderr).unwrap();
    println!("{out}\n{err}");
    assert!(o.status.success(), "hybrot up: {err}");
    // `hybrot train --classifier spikes`'s report, once.
    assert_eq!(out.matches("units by BIC").count(), 1, "{out}");
    assert!(out.contains("confidence per neuron"), "{out}");
    assert!(out.contains("live training: switched at sample"), "{out}");
    let png = std::fs::read(dir.path().join("sorter.png")).expect("picture");
    assert!(png.starts_with(&[0x89, b'P', b'N', b'G']));
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&model).unwrap()).unwrap();
    assert_eq!(m["sorter"]["kind"], "spikes");

    let rec = read_run(&rec_path).unwrap();
    // One training (the restart took it over), collected, trained, switched.
    assert_eq!(
        phases(&rec.training),
        ["collecting", "training", "switched"],
        "{:?}",
        rec.training
    );
    let t = rec.training.last().unwrap();
    let last = t.train_last_sample.unwrap();
    assert_eq!(last - t.train_first_sample + 1, 300_000, "{t:?}");
    let switch = t.switched_sample.unwrap();
    assert!(switch > last, "{t:?}");
    let (started, trained, switched_ns) = (
        t.training_started_ns.unwrap(),
        t.trained_ns.unwrap(),
        t.switched_ns.unwrap(),
    );
    assert!(started <= trained && trained <= switched_ns, "{t:?}");
    assert!(t.confidence.iter().all(|&c| c >= t.min_confidence), "{t:?}");
    // The default floor, `hybrot train`'s and `hybrot up --train-for`'s.
    assert_eq!(
        t.min_confidence,
        hybrot_sorting::spike_report::DEFAULT_MIN_CONFIDENCE,
        "{t:?}"
    );
    println!(
        "training took {:.2} s; switched at sample {switch} ({:.2} s after the data ended); confidence {:?}",
        (trained - started) as f64 * 1e-9,
        (switched_ns - started) as f64 * 1e-9,
        t.confidence
    );

    // Nothing before the switch: no label, no event, no current.
    assert!(rec.labels.iter().all(|l| l.first_sample >= switch));
    assert!(rec.events.iter().all(|e| e.decided_sample >= switch));
    assert!(rec.events.len() > 20, "{} events", rec.events.len());
    for w in rec.outputs.iter().filter(|w| w.t_write_ns < switched_ns) {
        assert_eq!(w.current_na, 0.0, "current before the switch: {w:?}");
    }
    assert!(
        rec.outputs
            .iter()
            .any(|w| w.t_write_ns > switched_ns && w.current_na != 0.0),
        "the loop never closed"
    );
    // The restarted classify stage went on labelling.
    let restart_labels = rec
        .labels
        .iter()
        .filter(|l| l.first_sample > switch + 100_000)
        .count();
    assert!(restart_labels > 0);

    // Scored from the first label on: after the switch.
    let o = run_with_limit(
        {
            let mut c = command("hybrot", &prefix);
            c.args(["evaluate"]).arg(&rec_path).arg("--json");
            c
        },
        Duration::from_secs(120),
    );
    assert!(o.status.success(), "evaluate: {}", text(&o.stderr));
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let first = report["first_sample"].as_u64().unwrap();
    let scored_last = report["last_sample"].as_u64().unwrap();
    assert!(first >= switch, "scored from {first}, switch at {switch}");
    let scored_s = (scored_last - first) as f64 / 10_000.0;
    assert!(scored_s > 20.0, "only {scored_s:.1} s scored");
    let a = &report["after_fsm"];
    println!(
        "after the switch ({scored_s:.1} s scored): Jaccard after the FSM LP {} PY {} PD {} mean {}",
        a["lp"], a["py"], a["pd"], a["mean"]
    );
    assert!(a["mean"].as_f64().unwrap() >= 0.85, "{report}");
}

/// sim.toml (the fast card) with a silent nerve: PD's membrane still bursts,
/// but the lvn shows no neuron, so no class map can be confident.
fn silent_config(dir: &Path) -> PathBuf {
    let mut text = std::fs::read_to_string(shipped_config("sim.toml")).unwrap();
    for (from, to) in [
        ("lp_spike_v = 1.0", "lp_spike_v = 0.0"),
        ("py_spike_v = 0.08", "py_spike_v = 0.0"),
        ("pd_spike_v = 0.15", "pd_spike_v = 0.0"),
    ] {
        assert!(text.contains(from), "sim.toml lacks `{from}`");
        text = text.replacen(from, to, 1);
    }
    let path = dir.join("silent.toml");
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn a_doubtful_model_is_refused_and_no_current_is_ever_injected() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = TestPrefix::new("trainfor_low");
    let rec_path = dir.path().join("low.mcap");
    let mut cmd = command("hybrot", &prefix);
    cmd.args(["up", "--config"])
        .arg(silent_config(dir.path()))
        .args(["--duration", "30", "--record"])
        .arg(&rec_path)
        .args(["--classifier", "spikes", "--train-for", "10"]);
    let o = run_with_limit(cmd, Duration::from_secs(120));
    let (out, err) = (text(&o.stdout), text(&o.stderr));
    println!("{out}\n{err}");
    assert_eq!(o.status.code(), Some(3), "{err}");
    // A nerve without neurons: the training finds too few spikes to sort, or
    // sorts them with a low confidence; either way the loop stays open.
    let low = err.contains("LOW CONFIDENCE");
    assert!(low || err.contains("training failed"), "{err}");
    assert!(err.contains("NOT switching"), "{err}");
    assert!(out.contains("live training: REFUSED"), "{out}");
    // The default model path is beside the recording; a refused model is not
    // written, the picture of a low-confidence one is (the evidence).
    assert!(!dir.path().join("low.sorter.json").exists());
    if low {
        assert!(dir.path().join("low.sorter.png").exists());
    }

    let rec = read_run(&rec_path).unwrap();
    assert_eq!(
        phases(&rec.training),
        ["collecting", "training", "refused"],
        "{:?}",
        rec.training
    );
    let t = rec.training.last().unwrap();
    assert!(
        t.reason.contains("low confidence") || t.reason.contains("training failed"),
        "{t:?}"
    );
    assert!(t.switched_sample.is_none());
    assert!(rec.labels.is_empty(), "{} label runs", rec.labels.len());
    assert!(rec.events.is_empty(), "{} events", rec.events.len());
    assert!(
        rec.commands.iter().all(|c| c.current_na == 0.0),
        "a command with current"
    );
    // Inject records a write when the output changes: with no command there
    // may be none, and any there is must be zero.
    for w in &rec.outputs {
        assert_eq!(w.current_na, 0.0, "current injected: {w:?}");
    }
    // The same model path again is refused without --force (a picture is
    // there: the refused training's, or one put there).
    if !low {
        std::fs::write(dir.path().join("low.sorter.png"), b"not a picture").unwrap();
    }
    let mut cmd = command("hybrot", &prefix);
    cmd.args(["up", "--config"])
        .arg(dir.path().join("silent.toml"))
        .args(["--duration", "5", "--record"])
        .arg(dir.path().join("again.mcap"))
        .args(["--classifier", "spikes", "--train-for", "10", "--model"])
        .arg(dir.path().join("low.sorter.json"));
    let o = run_with_limit(cmd, Duration::from_secs(60));
    assert!(!o.status.success());
    assert!(
        text(&o.stderr).contains("refusing to overwrite"),
        "{}",
        text(&o.stderr)
    );
}

#[test]
fn train_for_needs_the_spike_sorter_and_a_sane_span() {
    let prefix = TestPrefix::new("trainfor_flags");
    for (args, expect) in [
        (vec!["--train-for", "30"], "--classifier spikes"),
        (
            vec!["--classifier", "mlp", "--train-for", "30"],
            "--classifier spikes",
        ),
        (
            vec!["--classifier", "spikes", "--train-for", "2"],
            "5 to 3600",
        ),
        (
            vec!["--classifier", "spikes", "--min-confidence", "0.5"],
            "--train-for",
        ),
    ] {
        let mut cmd = command("hybrot", &prefix);
        cmd.arg("up").args(&args).args(["--duration", "5"]);
        let o = run_with_limit(cmd, Duration::from_secs(30));
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", text(&o.stderr));
        assert!(
            text(&o.stderr).contains(expect),
            "{args:?}: {}",
            text(&o.stderr)
        );
    }
}
