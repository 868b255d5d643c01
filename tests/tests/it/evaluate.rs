//! `hybrot evaluate` on a recording of `hybrot simulate --config config/sim.toml`:
//! the report states its matching window, counts every event and every true burst
//! (matched + missed = bursts, matched + spurious = events), `--events` writes exactly
//! the events the offline sort decided, the window options change the matching, and
//! without a reference (`--internal`, or an imported file without truth) it gives the
//! internal report, with the units' silhouette for a window sorter. On
//! config/model.toml (thresholds "auto"), both an offline re-sort and a live run's
//! recorded sorting are scored from the end of the normaliser's and the threshold
//! classifier's calibrations, which the report names: the bursts inside them are
//! not counted as missed.

#![allow(clippy::expect_used, clippy::unwrap_used)] // tests fail loudly by design

use std::path::Path;
use std::process::Output;
use std::time::Duration;

use hybrot_integration_tests::{
    command, hybrot_offline, ok, run_with_limit, shipped_config, text, workspace, TestPrefix,
};
use hybrot_recording::{read_recording_strict, Recording};

const LIMIT: Duration = Duration::from_secs(120);

fn hybrot(args: &[&str]) -> Output {
    hybrot_offline(args, LIMIT)
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// 20 s of the synthetic card (config/sim.toml) into `out`.
fn simulate(out: &Path) -> Recording {
    let config = shipped_config("sim.toml");
    let o = hybrot(&[
        "simulate",
        "--config",
        s(&config),
        "--duration",
        "20",
        "--out",
        s(out),
    ]);
    ok(&o, "hybrot simulate");
    read_recording_strict(out).expect("the recording reads back")
}

/// What the threshold classifier and the FSM decide offline on `rec`.
fn offline_events(rec: &Recording) -> Vec<(String, u64, u64)> {
    let info = rec.run_info.as_ref().expect("/run/info");
    let mut settings = hybrot_config::parse_for_analysis(&info.config_toml, &info.config_file)
        .expect("the recorded configuration");
    settings
        .override_classifier(Some("threshold"), None)
        .expect("threshold");
    hybrot_sorting::offline::sort_recording(rec, &settings)
        .expect("offline sort")
        .onsets
        .iter()
        .map(|o| {
            (
                o.neuron.name().to_string(),
                o.onset_sample,
                o.decided_sample,
            )
        })
        .collect()
}

fn read_csv(path: &Path) -> Vec<(String, u64, u64)> {
    let body = std::fs::read_to_string(path).expect("events CSV");
    let mut lines = body.lines();
    assert_eq!(lines.next(), Some("neuron,onset_sample,decided_sample"));
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            assert_eq!(f.len(), 3, "{l}");
            (
                f[0].to_string(),
                f[1].parse().unwrap(),
                f[2].parse().unwrap(),
            )
        })
        .collect()
}

#[test]
fn evaluate_states_its_window_counts_every_event_and_writes_them() {
    let dir = tempfile::tempdir().unwrap();
    let rec_path = dir.path().join("sim.mcap");
    let rec = simulate(&rec_path);
    let csv = dir.path().join("events.csv");

    let out = ok(
        &hybrot(&[
            "evaluate",
            s(&rec_path),
            "--classifier",
            "threshold",
            "--events",
            s(&csv),
        ]),
        "hybrot evaluate",
    );
    assert!(
        out.contains(
            "an event matches a burst when its onset lies in [burst onset - 50 ms, burst onset + 100 ms] (500 / 1000 samples)"
        ),
        "{out}"
    );
    let events = read_csv(&csv);
    let expected = offline_events(&rec);
    assert!(expected.len() > 30, "{} events", expected.len());
    assert_eq!(events, expected);

    // The text's per-neuron rows: the events column counts the CSV's rows.
    for neuron in ["LP", "PY", "PD"] {
        let row: Vec<u64> = out
            .lines()
            .find(|l| l.starts_with(&format!("{neuron} ")))
            .unwrap_or_else(|| panic!("no row {neuron}: {out}"))
            .split_whitespace()
            .skip(1)
            .take(5)
            .map(|v| v.parse().unwrap())
            .collect();
        let [bursts, n_events, matched, missed, spurious] = row[..] else {
            panic!("{row:?}")
        };
        let in_csv = events.iter().filter(|e| e.0 == neuron).count() as u64;
        assert_eq!(n_events, in_csv, "{neuron}: {out}");
        assert_eq!(matched + missed, bursts, "{neuron}: {out}");
        assert_eq!(matched + spurious, n_events, "{neuron}: {out}");
    }

    // JSON: the window as given; PD (read off the intracellular electrode) is found
    // burst for burst. The threshold classifier puts PY's onset 40 ms after LP's last
    // spike, over 100 ms before PY's first (docs/accuracy.md): none in 50 ms, all
    // once the window opens 200 ms before.
    let json = |before: &str| -> serde_json::Value {
        let o = hybrot(&[
            "evaluate",
            s(&rec_path),
            "--classifier",
            "threshold",
            "--match-before-ms",
            before,
            "--json",
        ]);
        serde_json::from_str(&ok(&o, "hybrot evaluate --json")).expect("JSON")
    };
    let narrow = json("50");
    assert_eq!(narrow["matching"]["before_ms"], 50.0);
    assert_eq!(narrow["matching"]["after_ms"], 100.0);
    let pd = &narrow["neurons"]["PD"];
    assert!(pd["true_bursts"].as_u64().unwrap() > 10, "{narrow:#}");
    assert_eq!(pd["matched"], pd["true_bursts"], "{narrow:#}");
    assert_eq!(narrow["missed_bursts"]["PD"], 0);
    assert_eq!(narrow["neurons"]["PY"]["matched"], 0, "{narrow:#}");
    let wide = json("200");
    assert_eq!(wide["matching"]["before_samples"], 2000);
    let py = &wide["neurons"]["PY"];
    assert_eq!(py["matched"], py["true_bursts"], "{wide:#}");
    let py_error = py["onset_error_ms"]["median"].as_f64().unwrap();
    assert!((-200.0..-50.0).contains(&py_error), "{py_error}");

    // A bad window is refused by the command line.
    let o = hybrot(&["evaluate", s(&rec_path), "--match-after-ms", "-5"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o.stderr));
}

#[test]
fn without_a_reference_evaluate_reports_order_periods_and_the_units_silhouette() {
    let dir = tempfile::tempdir().unwrap();
    let rec_path = dir.path().join("sim.mcap");
    let rec = simulate(&rec_path);

    // The threshold classifier: order and periods, no feature space.
    let o = hybrot(&[
        "evaluate",
        s(&rec_path),
        "--internal",
        "--classifier",
        "threshold",
        "--json",
    ]);
    let r: serde_json::Value = serde_json::from_str(&ok(&o, "--internal")).expect("JSON");
    assert_eq!(r["kind"], "internal");
    let (cycles, in_order) = (
        r["cycles"].as_u64().unwrap(),
        r["cycles_in_order"].as_u64().unwrap(),
    );
    assert!(cycles >= 10 && in_order == cycles, "{r:#}");
    // The synthetic card's period is about 1 s.
    let period = r["neurons"]["PD"]["period"]["median_s"].as_f64().unwrap();
    assert!((0.8..1.2).contains(&period), "{r:#}");
    assert!(r["cluster_quality"].is_null());
    assert!(r["cluster_quality_note"]
        .as_str()
        .unwrap()
        .contains("threshold"));

    // A k-means model trained without labels: its windows' silhouette.
    let model = dir.path().join("km.json");
    ok(
        &hybrot(&[
            "train",
            "--from",
            s(&rec_path),
            "--classifier",
            "kmeans",
            "--labels",
            "none",
            "--out",
            s(&model),
        ]),
        "hybrot train",
    );
    let o = hybrot(&[
        "evaluate",
        s(&rec_path),
        "--internal",
        "--classifier",
        "kmeans",
        "--model",
        s(&model),
    ]);
    let out = ok(&o, "--internal kmeans");
    let line = out
        .lines()
        .find(|l| l.starts_with("cluster quality: silhouette "))
        .unwrap_or_else(|| panic!("{out}"));
    let value: f64 = line["cluster quality: silhouette ".len()..]
        .split_whitespace()
        .next()
        .unwrap()
        .parse()
        .unwrap();
    // LP, PY and PD differ in amplitude by design of the card: well apart.
    assert!(value > 0.5, "{line}");
    assert!(line.contains("ln energy, ln peak amplitude"), "{line}");

    // An imported file without truth: evaluate with no --against gives the internal
    // report and says so.
    let names = &rec.run_info.as_ref().unwrap().channels;
    let (_, channels) = rec.channel_arrays(names).unwrap();
    let mut csv = String::from("extracellular,intracellular\n");
    for (e, i) in channels[0].iter().zip(&channels[1]) {
        csv.push_str(&format!("{e},{i}\n"));
    }
    let csv_path = dir.path().join("plain.csv");
    std::fs::write(&csv_path, csv).unwrap();
    let imported = dir.path().join("plain.mcap");
    ok(
        &hybrot(&[
            "import",
            s(&csv_path),
            "--out",
            s(&imported),
            "--rate",
            "10000",
        ]),
        "hybrot import",
    );
    let config = shipped_config("sim.toml");
    let o = hybrot(&[
        "evaluate",
        s(&imported),
        "--config",
        s(&config),
        "--classifier",
        "threshold",
    ]);
    let out = ok(&o, "evaluate of an imported file");
    assert!(
        text(&o.stderr).contains("no /truth/bursts and no --against"),
        "{}",
        text(&o.stderr)
    );
    assert!(
        out.contains(&format!(
            "cycles in LP -> PY -> PD order: {in_order} of {cycles}"
        )),
        "{out}"
    );
    // Asking for the truth of a file without it is an error, not a quiet fallback.
    let o = hybrot(&[
        "evaluate",
        s(&imported),
        "--config",
        s(&config),
        "--classifier",
        "threshold",
        "--against",
        "truth",
    ]);
    assert!(!o.status.success());
    assert!(
        text(&o.stderr).contains("no /truth/bursts"),
        "{}",
        text(&o.stderr)
    );
}

/// The per-neuron counts of a JSON report: (true bursts, matched, missed).
fn counts(r: &serde_json::Value, neuron: &str) -> (u64, u64, u64) {
    let n = &r["neurons"][neuron];
    let get = |k: &str| n[k].as_u64().unwrap_or_else(|| panic!("{k}: {r:#}"));
    (get("true_bursts"), get("matched"), get("missed_bursts"))
}

/// What model.toml's spans are: the normaliser's 5 s from the first sample, then
/// the threshold classifier's 5 s from the normaliser's end.
const MODEL_SPANS: &str =
    "after the normaliser's calibration (0.0–5.0 s) and the threshold calibration (5.0–10.0 s)";

#[test]
fn an_offline_threshold_re_sort_is_scored_after_its_calibrations() {
    let dir = tempfile::tempdir().unwrap();
    let rec_path = dir.path().join("model.mcap");
    let config = shipped_config("model.toml");
    ok(
        &hybrot(&[
            "simulate",
            "--config",
            s(&config),
            "--duration",
            "20",
            "--out",
            s(&rec_path),
        ]),
        "hybrot simulate",
    );
    let resort = ["evaluate", s(&rec_path), "--classifier", "threshold"];
    let out = ok(&hybrot(&resort), "hybrot evaluate");
    assert!(
        out.contains(&format!(
            "scored samples 100000..=199999 (10.0–20.0 s): {MODEL_SPANS}"
        )),
        "{out}"
    );
    let o = hybrot(&[&resort[..], &["--json"]].concat());
    let r: serde_json::Value = serde_json::from_str(&ok(&o, "--json")).expect("JSON");
    assert_eq!(r["first_sample"], 100_000, "{r:#}");
    let span = &r["scored_span"];
    assert_eq!(span["first_sample"], 100_000);
    assert_eq!(span["last_sample"], 199_999);
    let names: Vec<&str> = span["excluded"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["name"].as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        ["the normaliser's calibration", "the threshold calibration"]
    );
    assert_eq!(span["excluded"][1]["start_sample"], 50_000);
    assert_eq!(span["excluded"][1]["end_sample"], 100_000);
    // The ~1.33 s rhythm has 3 or 4 PD bursts in the threshold calibration, which
    // labels noise: scored from its start they were all missed. PD is read off the
    // intracellular electrode, so none is missed after it.
    let (bursts, matched, missed) = counts(&r, "PD");
    assert!(bursts >= 6, "{r:#}");
    assert_eq!((matched, missed), (bursts, 0), "{r:#}");

    // Against the threshold classifier: the reference's own calibration is left out
    // too (it labels noise over it).
    let o = hybrot(&[
        "evaluate",
        s(&rec_path),
        "--classifier",
        "threshold",
        "--against",
        "threshold",
        "--json",
    ]);
    let r: serde_json::Value = serde_json::from_str(&ok(&o, "--against threshold")).unwrap();
    assert_eq!(r["scored_span"]["first_sample"], 100_000, "{r:#}");
    assert!(r["scored_span"]["excluded"]
        .as_array()
        .unwrap()
        .iter()
        .any(|e| e["name"] == "the reference's threshold calibration"));
}

#[test]
fn a_live_runs_recorded_sorting_is_scored_after_the_calibrations_it_recorded() {
    // The README's main job, shorter: config/model.toml in the closed loop, recorded;
    // the spans come from the configuration the recording holds.
    let dir = tempfile::tempdir().unwrap();
    let rec_path = dir.path().join("run.mcap");
    let prefix = TestPrefix::new("evalspan");
    let mut cmd = command("hybrot", &prefix);
    cmd.current_dir(workspace())
        .args(["up", "--config"])
        .arg(shipped_config("model.toml"))
        .args(["--duration", "17", "--record"])
        .arg(&rec_path);
    let up = run_with_limit(cmd, Duration::from_secs(90));
    ok(&up, "hybrot up");
    let rec = hybrot_recording::read_run(&rec_path).expect("the run reads back");
    let first_label = rec.labels.first().expect("labels").first_sample;
    assert!(
        (50_000..51_000).contains(&first_label),
        "the classifier starts after the normaliser: {first_label}"
    );

    let out = ok(&hybrot(&["evaluate", s(&rec_path)]), "hybrot evaluate");
    let scored = first_label + 50_000;
    let line = out
        .lines()
        .find(|l| l.starts_with("scored samples "))
        .unwrap_or_else(|| panic!("no scored span: {out}"));
    assert!(
        line.starts_with(&format!("scored samples {scored}..=")),
        "{line}"
    );
    assert!(line.ends_with(MODEL_SPANS), "{line}");

    let o = hybrot(&["evaluate", s(&rec_path), "--json"]);
    let r: serde_json::Value = serde_json::from_str(&ok(&o, "--json")).expect("JSON");
    assert_eq!(r["scored_span"]["first_sample"], scored, "{r:#}");
    assert_eq!(r["first_sample"], scored, "{r:#}");
    // Only bursts after the span count: the 3 or 4 PD bursts of the threshold
    // calibration (labelled noise) were missed when scoring began at the
    // classifier's first label.
    let in_span = rec
        .truth_bursts
        .iter()
        .filter(|b| {
            b.neuron == "PD"
                && (scored..=r["last_sample"].as_u64().unwrap()).contains(&b.onset_sample)
        })
        .count() as u64;
    let (bursts, matched, missed) = counts(&r, "PD");
    assert_eq!(bursts, in_span, "{r:#}");
    assert!(bursts >= 4, "{r:#}");
    assert!(missed <= 1 && matched + missed == bursts, "{r:#}");
}
