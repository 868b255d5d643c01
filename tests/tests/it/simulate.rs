//! `hybrot simulate`: the pyloric model (or the synthetic card) offline into a
//! recording that reads back whole, reproducible by seed, with the injected current
//! acting on the rhythm and recorded; bad arguments exit 2.

#![allow(clippy::expect_used, clippy::unwrap_used)] // tests fail loudly by design

use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::Duration;

use hybrot_integration_tests::{bin, run_with_limit, shipped_config, stderr, workspace};
use hybrot_recording::{read_recording_strict, Recording};

const LIMIT: Duration = Duration::from_secs(120);

fn simulate(args: &[&str]) -> Output {
    let mut cmd = Command::new(bin("hybrot"));
    cmd.arg("simulate")
        .args(args)
        .current_dir(workspace())
        .stdin(Stdio::null());
    run_with_limit(cmd, LIMIT)
}

/// Simulates `seconds` of config/model.toml into `out` with `extra` arguments.
fn model_run(out: &Path, seconds: &str, extra: &[&str]) -> Recording {
    let config = shipped_config("model.toml");
    let mut args = vec![
        "--duration",
        seconds,
        "--out",
        out.to_str().unwrap(),
        "--config",
        config.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let o = simulate(&args);
    assert!(o.status.success(), "hybrot simulate failed: {}", stderr(&o));
    read_recording_strict(out).expect("the recording reads back strictly")
}

fn samples(rec: &Recording) -> Vec<Vec<f32>> {
    let names = &rec.run_info.as_ref().expect("run info").channels;
    rec.channel_arrays(names).expect("channels").1
}

/// Burst onsets in time order, with their neuron.
fn onsets(rec: &Recording) -> Vec<(u64, String)> {
    let mut v: Vec<(u64, String)> = rec
        .truth_bursts
        .iter()
        .map(|b| (b.onset_sample, b.neuron.clone()))
        .collect();
    v.sort();
    v
}

/// The recorded changes of the current: (first sample, nA, reason).
fn writes(rec: &Recording) -> Vec<(u64, f32, &str)> {
    rec.outputs
        .iter()
        .map(|o| (o.trace.origin_sample, o.current_na, o.reason.as_str()))
        .collect()
}

fn next(neuron: &str) -> &'static str {
    match neuron {
        "LP" => "PY",
        "PY" => "PD",
        "PD" => "LP",
        other => panic!("unknown neuron {other}"),
    }
}

#[test]
fn twenty_seconds_of_the_model_read_back_whole_in_the_rhythms_order() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("model.mcap");
    let rec = model_run(&out, "20", &[]);
    let info = rec.run_info.as_ref().unwrap();
    assert_eq!(info.card, "pyloric-model");
    assert_eq!(info.card_timing, "software");
    assert_eq!(info.sample_rate_hz, 10_000.0);
    assert!(info.config_toml.contains("card = \"pyloric-model\""));
    let names = info.channels.clone();
    let (index, columns) = rec.channel_arrays(&names).unwrap();
    assert_eq!(index, (0..200_000).collect::<Vec<u64>>());
    for c in &columns {
        assert_eq!(c.len(), 200_000);
        assert!(c.iter().all(|v| v.is_finite()));
    }
    // The intracellular channel is PD's potential at x10: between -1 and +0.5 V.
    let intra = &columns[1];
    let (lo, hi) = intra
        .iter()
        .fold((f32::MAX, f32::MIN), |(l, h), v| (l.min(*v), h.max(*v)));
    assert!(
        lo > -1.0 && hi < 0.5 && hi - lo > 0.3,
        "PD trace {lo}..{hi} V"
    );

    let onsets = onsets(&rec);
    for neuron in ["LP", "PY", "PD"] {
        let n = onsets.iter().filter(|(_, x)| x == neuron).count();
        // A ~1.33 s rhythm: 14 or 15 bursts each in 20 s.
        assert!((12..=16).contains(&n), "{n} {neuron} bursts in 20 s");
    }
    for pair in onsets.windows(2) {
        assert_eq!(
            pair[1].1,
            next(&pair[0].1),
            "out of LP -> PY -> PD order at sample {}: {onsets:?}",
            pair[1].0
        );
    }
    // Every spike lies inside the recording and belongs to a neuron.
    assert!(rec
        .truth_spikes
        .iter()
        .all(|s| s.sample < 200_000 && ["LP", "PY", "PD"].contains(&s.neuron.as_str())));
    // Nothing injected, nothing recorded as written.
    assert!(rec.outputs.is_empty());
}

#[test]
fn the_seed_decides_the_samples() {
    let dir = tempfile::tempdir().unwrap();
    let run = |name: &str, extra: &[&str]| model_run(&dir.path().join(name), "5", extra);
    let a = run("a.mcap", &[]);
    let b = run("b.mcap", &[]);
    let seeded = run("c.mcap", &["--seed", "1"]);
    let other = run("d.mcap", &["--seed", "2"]);
    assert_eq!(samples(&a), samples(&b));
    assert_eq!(a.truth_spikes, b.truth_spikes);
    assert_eq!(a.truth_bursts, b.truth_bursts);
    // model.toml's seed is 1.
    assert_eq!(samples(&a), samples(&seeded));
    let (sa, so) = (samples(&a), samples(&other));
    assert_eq!(so[0].len(), sa[0].len());
    assert_ne!(sa[0], so[0]);
    assert_ne!(sa[1], so[1]);
}

#[test]
fn a_held_hyperpolarising_current_silences_pd_and_is_recorded() {
    // -0.02 nA from the first sample: the pacemaker's slow currents take a few
    // cycles to give way (about 5 s), then PD stays silent; without the current
    // it bursts every ~1.33 s.
    let dir = tempfile::tempdir().unwrap();
    let pd_spikes_after_10_s = |rec: &Recording| {
        rec.truth_spikes
            .iter()
            .filter(|s| s.neuron == "PD" && s.sample >= 100_000)
            .count()
    };
    let rec = model_run(&dir.path().join("dc.mcap"), "20", &["--inject-dc", "-0.02"]);
    assert_eq!(
        pd_spikes_after_10_s(&rec),
        0,
        "PD spikes after 10 s of -0.02 nA"
    );
    assert!(
        rec.truth_spikes.iter().any(|s| s.neuron == "LP"),
        "LP fell silent too"
    );
    let writes = writes(&rec);
    assert_eq!(writes, [(0, -0.02, "command"), (200_000, 0.0, "shutdown")]);
    // 10 nA/V (inject.amplifier_na_per_volt).
    assert!(
        (rec.outputs[0].volts + 0.002).abs() < 1e-7,
        "{}",
        rec.outputs[0].volts
    );
    let free = model_run(&dir.path().join("free.mcap"), "20", &[]);
    let free_pd = pd_spikes_after_10_s(&free);
    assert!(free_pd > 50, "{free_pd} PD spikes without current");
}

#[test]
fn pulses_are_recorded_where_they_start_and_end() {
    let dir = tempfile::tempdir().unwrap();
    let rec = model_run(
        &dir.path().join("pulses.mcap"),
        "3",
        &["--inject-pulses", "-0.01,100,1000,0.5"],
    );
    let writes = writes(&rec);
    assert_eq!(
        writes,
        [
            (5_000, -0.01, "command"),
            (6_000, 0.0, "pulse-end"),
            (15_000, -0.01, "command"),
            (16_000, 0.0, "pulse-end"),
            (25_000, -0.01, "command"),
            (26_000, 0.0, "pulse-end"),
        ]
    );
}

#[test]
fn the_default_is_the_model_and_the_synthetic_card_runs_too() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("default.mcap");
    // No --config: config/model.toml in the working directory (the workspace).
    let o = simulate(&["--duration", "1", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("pyloric-model"), "{}", stderr(&o));
    let rec = read_recording_strict(&out).unwrap();
    assert_eq!(rec.run_info.unwrap().card, "pyloric-model");

    let out = dir.path().join("synthetic.mcap");
    let sim = shipped_config("sim.toml");
    let o = simulate(&[
        "--duration",
        "3",
        "--out",
        out.to_str().unwrap(),
        "--config",
        sim.to_str().unwrap(),
        "--inject-dc=-1",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rec = read_recording_strict(&out).unwrap();
    assert_eq!(rec.run_info.as_ref().unwrap().card, "synthetic");
    assert_eq!(samples(&rec)[0].len(), 30_000);
    assert!(rec.truth_bursts.iter().any(|b| b.neuron == "PD"));
    assert_eq!(rec.outputs.len(), 2);
}

#[test]
fn an_existing_recording_is_kept_without_force() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("kept.mcap");
    std::fs::write(&out, b"not yours").unwrap();
    let o = simulate(&["--duration", "1", "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("exists"), "{}", stderr(&o));
    assert_eq!(std::fs::read(&out).unwrap(), b"not yours");
    let o = simulate(&["--duration", "1", "--out", out.to_str().unwrap(), "--force"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(read_recording_strict(&out).is_ok());
}

#[test]
fn bad_arguments_exit_2_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("never.mcap");
    let out_s = out.to_str().unwrap();
    let loopback = shipped_config("loopback.toml");
    let lab = shipped_config("lab.toml");
    // A valid command line plus `extra`.
    let with = |extra: &[&'static str]| [&["--duration", "1", "--out", out_s][..], extra].concat();
    let loopback = ["--config", loopback.to_str().unwrap()];
    let lab = ["--config", lab.to_str().unwrap()];
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["--duration", "1"], "--out"),
        (vec!["--out", out_s], "--duration"),
        (
            vec!["--duration", "0", "--out", out_s],
            "expected a finite number > 0",
        ),
        (
            vec!["--duration", "nan", "--out", out_s],
            "expected a finite number > 0",
        ),
        (with(&["--inject-dc", "x"]), "finite current"),
        (with(&["--inject-dc", "inf"]), "finite current"),
        (
            with(&["--inject-pulses", "-0.01,100"]),
            "AMP_NA,DURATION_MS,EVERY_MS[,START_S]",
        ),
        (
            with(&["--inject-pulses", "1,100,50"]),
            "more than DURATION_MS",
        ),
        (
            with(&["--inject-pulses", "1,0.01,1"]),
            "at least one sample on",
        ),
        (
            with(&["--inject-dc", "-0.01", "--inject-pulses", "-0.01,100,1000"]),
            "cannot be used with",
        ),
        (with(&["--seed", "x"]), "--seed"),
        (
            [with(&[]), loopback.to_vec()].concat(),
            "\"square\" is not a simulated preparation",
        ),
        (
            [with(&[]), lab.to_vec()].concat(),
            "\"comedi\" is not a simulated preparation",
        ),
    ];
    for (args, needle) in cases {
        let o = simulate(&args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(
            stderr(&o).contains(needle),
            "{args:?}: `{needle}` not in {}",
            stderr(&o)
        );
        assert!(!out.exists(), "{args:?} wrote {}", out.display());
    }
}
