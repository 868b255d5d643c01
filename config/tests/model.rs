//! The pyloric-model card (`card = "pyloric-model"`, `[acquire.model]`): the
//! shipped model.toml, defaults, one test per validation rule (each error at the
//! exact line and column of the offending value, naming the key and what was
//! expected), the circuit's three sources, and a property: a file resolves exactly
//! when the model accepts its parameters.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use hybrot_config::*;
use proptest::prelude::*;

mod common;
use common::check;

const SIM: &str = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/sim.toml"));
const MODEL: &str = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/model.toml"));
/// The card selected, its section open: keys written after it are on line 4.
const M: &str = "[acquire]\ncard = \"pyloric-model\"\n[acquire.model]\n";

fn model(s: &Settings) -> &PyloricModelSettings {
    match &s.acquire.card {
        CardSettings::PyloricModel(m) => m,
        other => panic!("not the pyloric model: {other:?}"),
    }
}

fn ok_model(text: &str) -> PyloricModelSettings {
    match parse(text, "t.toml") {
        Ok(s) => model(&s).clone(),
        Err(e) => panic!("unexpected error: {e}\n{text}"),
    }
}

#[test]
fn model_toml_is_sim_toml_on_the_pyloric_model_with_small_currents() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/model.toml");
    let s = load(std::path::Path::new(path)).unwrap();
    assert_eq!(s.text, MODEL);
    let m = model(&s);
    // Every [acquire.model] key is written at its default.
    assert_eq!(m.model, PreparationParams::default());
    assert_eq!(m.circuit_source, CircuitSource::Default);
    assert_eq!(m.injection_channel, 0);
    assert!(m.publish_truth);
    assert_eq!(
        s.control.policy,
        Policy::BurstTriggered(BurstTrigger {
            neuron: Label::Pd,
            current_na: -0.01,
            duration_ns: 100_000_000,
            delay_ns: 0
        })
    );
    assert_eq!(s.inject.limits.max_current_na, 0.1);
    // The thresholds are calibrated, over 5 s (PY passes the thesis's 5 z here).
    let t = s.classify.threshold.as_ref().unwrap();
    assert_eq!(
        (
            t.calibration.threshold_lp,
            t.calibration.threshold_pd,
            t.calibration.span_samples
        ),
        (Level::Auto, Level::Auto, 50_000)
    );
    // Everything else is sim.toml's.
    let sim = parse(SIM, "sim.toml").unwrap();
    let mut same = s.clone();
    same.acquire.card = sim.acquire.card.clone();
    same.control.policy = sim.control.policy.clone();
    same.inject.limits.max_current_na = sim.inject.limits.max_current_na;
    same.classify.threshold = sim.classify.threshold.clone();
    // The simulated robot walks on the model's invariants too, with sim.toml's
    // settings (issue 22 soaks both configurations with the robot stage).
    assert_eq!(
        (s.robot.kind.clone(), s.robot.cpu),
        (RobotKind::Sim, Some(0))
    );
    (same.file, same.text) = (sim.file.clone(), sim.text.clone());
    assert_eq!(same, sim);
}

/// The realistic test bed is model.toml with three channels (lvn, pdn, PD
/// intracellular) and the realistic options on; nothing else differs. (It is a
/// model bed, so testbeds_differ_from_sim_toml_only_in_the_synthetic_card in
/// config.rs, which compares the synthetic beds with sim.toml, leaves it out.)
#[test]
fn the_realistic_testbed_is_model_toml_with_the_realistic_options() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/testbeds/realistic.toml");
    let s = load(std::path::Path::new(path)).unwrap();
    assert_eq!(s.pipeline.channels, ["lvn", "pdn", "intracellular"]);
    let m = model(&s).clone();
    assert_eq!(
        m.model.channel_signals,
        [
            ChannelSignal::Lvn,
            ChannelSignal::Pdn,
            ChannelSignal::PdIntracellular
        ]
    );
    assert_eq!(
        s.classify.electrode_roles,
        [
            hybrot_algo::ElectrodeRole::Lvn,
            hybrot_algo::ElectrodeRole::Pdn,
            hybrot_algo::ElectrodeRole::Unused
        ]
    );
    let t = s.classify.threshold.clone().unwrap();
    assert_eq!((t.extracellular_channel, t.intracellular_channel), (0, 2));
    let d = PreparationParams::default();
    assert_eq!(
        m.model,
        PreparationParams {
            channel_signals: m.model.channel_signals.clone(),
            py_copies: 1,
            py_cells: 5,
            py_conductance_spread: 0.25,
            pd_nerve_gain: 0.0015,
            lp_lvn_delay_ms: 2.0,
            py_lvn_delay_ms: 3.0,
            pd_lvn_delay_ms: 2.5,
            pd_pdn_delay_ms: 1.5,
            pdn_gain: 0.002,
            pdn_noise_v: 0.01,
            amplitude_drift: 0.2,
            noise_drift: 0.2,
            mains_v: 0.01,
            mains_hz: 50.0,
            ..d
        }
    );
    // Everything else is model.toml's.
    let base = parse(MODEL, "model.toml").unwrap();
    let mut same = s.clone();
    same.pipeline.channels = base.pipeline.channels.clone();
    same.window.front_end.channels = base.window.front_end.channels;
    same.acquire.card = base.acquire.card.clone();
    same.classify.electrode_roles = base.classify.electrode_roles.clone();
    same.classify.threshold = base.classify.threshold.clone();
    // The test beds measure sorting: no robot stage.
    assert_eq!(s.robot.kind, RobotKind::None);
    same.robot = base.robot.clone();
    (same.file, same.text) = (base.file.clone(), base.text.clone());
    assert_eq!(same, base);
}

#[test]
fn the_selector_alone_gives_the_model_defaults_in_either_form() {
    for text in [
        "[acquire]\ncard = \"pyloric-model\"\n",
        "[acquire.card]\nkind = \"pyloric-model\"\n",
        "[acquire]\ncard = { kind = \"pyloric-model\" }\n",
    ] {
        let m = ok_model(text);
        assert_eq!(m.model, PreparationParams::default());
        assert_eq!(m.model.circuit, CircuitParameters::default());
        assert_eq!(m.circuit_source, CircuitSource::Default);
        let s = parse(text, "t.toml").unwrap();
        assert_eq!(s.acquire.card.kind(), "pyloric-model");
        assert!(s.acquire.card.publishes_truth());
        assert_eq!(s.acquire.card.seed(), Some(1));
    }
    // The sample rate is the pipeline's.
    let s = parse(
        "[pipeline]\nsample_rate_hz = 20000\n[acquire]\ncard = \"pyloric-model\"\n",
        "t",
    )
    .unwrap();
    assert_eq!(model(&s).model.sample_rate_hz, 20_000.0);
}

#[test]
fn every_key_reaches_the_settings() {
    let m = ok_model(&format!(
        "{M}seed = 18446744073709551615\nnoise_na = 10\nnoise_tau_ms = 0.1\n\
         injection_channel = 3\ninjection_target = \"LP\"\nwarm_up_s = 0\n\
         lp_nerve_gain = 1\npy_nerve_gain = 0\npd_nerve_gain = 0.5\npy_copies = 8\n\
         py_copy_jitter_ms = 5\nnerve_noise_v = 0\nintracellular_gain = 1000\n\
         max_dt_ms = 0.01\npublish_truth = false\n\
         channel_signals = [\"pdn\", \"lvn\"]\npy_cells = 8\npy_conductance_spread = 0.5\n\
         lp_lvn_delay_ms = 1\npy_lvn_delay_ms = 2\npd_lvn_delay_ms = 20\npd_pdn_delay_ms = 0.5\n\
         pdn_gain = 0.25\npdn_noise_v = 10\namplitude_drift = 0.4\nnoise_drift = 0.1\n\
         mains_v = 0.02\nmains_hz = 60\n"
    ));
    assert_eq!(
        m,
        PyloricModelSettings {
            model: PreparationParams {
                sample_rate_hz: 10_000.0,
                seed: u64::MAX,
                circuit: CircuitParameters::default(),
                noise_na: 10.0,
                noise_tau_ms: 0.1,
                injection_target: Label::Lp,
                warm_up_s: 0.0,
                lp_nerve_gain: 1.0,
                py_nerve_gain: 0.0,
                pd_nerve_gain: 0.5,
                py_copies: 8,
                py_copy_jitter_ms: 5.0,
                nerve_noise_v: 0.0,
                intracellular_gain: 1000.0,
                max_dt_ms: 0.01,
                channel_signals: vec![ChannelSignal::Pdn, ChannelSignal::Lvn],
                py_cells: 8,
                py_conductance_spread: 0.5,
                lp_lvn_delay_ms: 1.0,
                py_lvn_delay_ms: 2.0,
                pd_lvn_delay_ms: 20.0,
                pd_pdn_delay_ms: 0.5,
                pdn_gain: 0.25,
                pdn_noise_v: 10.0,
                amplitude_drift: 0.4,
                noise_drift: 0.1,
                mains_v: 0.02,
                mains_hz: 60.0,
            },
            circuit_source: CircuitSource::Default,
            injection_channel: 3,
            publish_truth: false,
        }
    );
    // Absent, the published preparation's two channels and every realistic-bed
    // option off.
    let d = ok_model(M);
    assert_eq!(
        d.model.channel_signals,
        vec![ChannelSignal::Lvn, ChannelSignal::PdIntracellular]
    );
    assert_eq!(d.model, PreparationParams::default());
    assert!(m.model.validate().is_ok());
    assert_eq!(
        ok_model(&format!("{M}injection_target = \"PY\"\n"))
            .model
            .injection_target,
        Label::Py
    );
}

#[test]
fn model_card_rules() {
    // Each value sits after `KEY = `: the error is there, names acquire.model.KEY
    // and says what was expected.
    let rules: [(&str, &[&str]); 38] = [
        ("seed = -1", &["expected a non-negative integer", "`-1`"]),
        ("noise_na = 11", &["[0, 10] (nA)", "found 11"]),
        ("noise_na = -0.1", &["[0, 10]"]),
        ("noise_na = nan", &["found nan"]),
        ("noise_tau_ms = 0.05", &["[0.1, 10000]"]),
        ("noise_tau_ms = 10001", &["found 10001"]),
        ("injection_channel = -1", &["an output index"]),
        (
            "injection_target = \"AB\"",
            &["a neuron: \"LP\", \"PY\" or \"PD\"", "string \"AB\""],
        ),
        ("injection_target = \"noise\"", &["a neuron"]),
        ("injection_target = \"pd\"", &["string \"pd\""]),
        ("warm_up_s = 601", &["[0, 600] (seconds)"]),
        ("warm_up_s = -1", &["[0, 600]"]),
        ("lp_nerve_gain = 1.5", &["[0, 1]", "found 1.5"]),
        ("py_nerve_gain = -0.1", &["[0, 1]"]),
        ("pd_nerve_gain = inf", &["found inf"]),
        ("py_copies = 0", &["1..=8"]),
        ("py_copies = 9", &["1..=8", "found 9"]),
        ("py_copies = 2.5", &["integer"]),
        ("py_copy_jitter_ms = 6", &["[0, 5] (ms)"]),
        ("nerve_noise_v = 11", &["[0, 10] (volts)"]),
        ("intracellular_gain = 1001", &["[0, 1000]"]),
        ("max_dt_ms = 0", &["(0, 0.025]", "found 0"]),
        ("max_dt_ms = 0.03", &["(0, 0.025]"]),
        ("publish_truth = 1", &[]),
        ("py_cells = 0", &["1..=8", "found 0"]),
        ("py_cells = 9", &["1..=8", "found 9"]),
        ("py_conductance_spread = 0.6", &["[0, 0.5]", "found 0.6"]),
        ("lp_lvn_delay_ms = -1", &["[0, 20] (ms)"]),
        ("py_lvn_delay_ms = 21", &["[0, 20]", "found 21"]),
        ("pd_lvn_delay_ms = nan", &["found nan"]),
        ("pd_pdn_delay_ms = 25", &["[0, 20]"]),
        ("pdn_gain = 2", &["[0, 1]", "found 2"]),
        ("pdn_noise_v = -0.01", &["[0, 10] (volts)"]),
        (
            "amplitude_drift = 0.5",
            &["[0, 0.4] (relative standard deviation)"],
        ),
        ("noise_drift = -0.1", &["[0, 0.4]"]),
        ("mains_v = 1001", &["[0, 1000] (volts)"]),
        ("mains_hz = 5", &["[10, 100] Hz", "found 5"]),
        (
            "channel_signals = [\"lvn\"]",
            &["one signal per pipeline.channels entry (2), found 1"],
        ),
    ];
    for (line, needles) in rules {
        let (key, _) = line.split_once(" = ").unwrap();
        let key = format!("acquire.model.{key}");
        let mut all = vec![key.as_str()];
        all.extend_from_slice(needles);
        check(
            &format!("{M}{line}\n"),
            4,
            key.len() - "acquire.model.".len() + 4,
            &all,
        );
    }
    // A signal the model has not: pointed at the name.
    check(
        &format!("{M}channel_signals = [\"lvn\", \"pyn\"]\n"),
        4,
        27,
        &[
            "acquire.model.channel_signals",
            "\"lvn\", \"pdn\", \"pd-intracellular\" or \"unused\"",
            "found \"pyn\"",
        ],
    );
    // One per pipeline channel: three channels take three signals.
    let three = ok_model(&format!(
        "[pipeline]\nchannels = [\"lvn\", \"pdn\", \"intracellular\"]\n{M}\
         channel_signals = [\"lvn\", \"pdn\", \"pd-intracellular\"]\n"
    ));
    assert_eq!(
        three.model.channel_signals,
        vec![
            ChannelSignal::Lvn,
            ChannelSignal::Pdn,
            ChannelSignal::PdIntracellular
        ]
    );
    check(
        &format!("{M}noise = 0.1\n"),
        4,
        1,
        &["unknown key `noise` in [acquire.model]", "noise_na"],
    );
}

#[test]
fn the_model_needs_a_sample_rate_of_at_least_1_khz() {
    // The model's refusal, at the rate wherever it is written.
    check(
        "[pipeline]\nsample_rate_hz = 500\n[acquire]\ncard = \"pyloric-model\"\n",
        2,
        18,
        &[
            "pipeline.sample_rate_hz",
            "refused by the pyloric model",
            "[1000, 100000] Hz",
            "found 500",
        ],
    );
    check(
        "[acquire]\ncard = \"pyloric-model\"\n[pipeline]\nsample_rate_hz = 999.5\n",
        4,
        18,
        &["pipeline.sample_rate_hz", "found 999.5"],
    );
    // The synthetic card has its own (its generator's), checked at load time
    // too: it used to resolve and then fail when the card opened.
    let e = parse("[pipeline]\nsample_rate_hz = 500\n", "t.toml").unwrap_err();
    assert_eq!((e.line, e.column), (2, 18), "{e}");
    assert!(
        e.message.starts_with(
            "pipeline.sample_rate_hz: refused by the synthetic preparation: 500 is outside"
        ),
        "{e}"
    );
    // The square card has none.
    assert!(parse(
        "[pipeline]\nsample_rate_hz = 500\n[acquire]\ncard = \"square\"\n",
        "t.toml"
    )
    .is_ok());
    assert!(parse(
        "[pipeline]\nsample_rate_hz = 1000\n[acquire]\ncard = \"pyloric-model\"\n",
        "t.toml"
    )
    .is_ok());
}

#[test]
fn a_section_for_the_card_not_selected_is_an_error() {
    check(
        "[acquire.model]\nseed = 2\n",
        1,
        1,
        &[
            "acquire.model",
            "only applies when acquire.card = \"pyloric-model\"",
            "is \"synthetic\"",
        ],
    );
    check(
        "[acquire.card]\nkind = \"square\"\n\n[acquire.model]\nseed = 2\n",
        4,
        1,
        &[
            "acquire.model",
            "acquire.card.kind = \"pyloric-model\"",
            "is \"square\"",
        ],
    );
    check(
        &format!("{M}[acquire.synthetic]\nseed = 2\n"),
        4,
        1,
        &["acquire.synthetic", "is \"pyloric-model\""],
    );
    // A comedi key in the card table of the model.
    check(
        "[acquire.card]\nkind = \"pyloric-model\"\ndevice = \"/dev/comedi0\"\n",
        3,
        10,
        &["acquire.card.device", "allowed only with kind = \"comedi\""],
    );
}

// ---------------------------------------------------------------- the circuit

const HEADER: &str = "ABPD_Na,ABPD_CaT,ABPD_CaS,ABPD_A,ABPD_KCa,ABPD_Kd,ABPD_H,ABPD_Leak,\
LP_Na,LP_CaT,LP_CaS,LP_A,LP_KCa,LP_Kd,LP_H,LP_Leak,PY_Na,PY_CaT,PY_CaS,PY_A,PY_KCa,PY_Kd,\
PY_H,PY_Leak,Synapses_AB_LP,Synapses_PD_LP,Synapses_AB_PY,Synapses_PD_PY,Synapses_LP_PD,\
Synapses_LP_PY,Synapses_PY_LP";

fn columns(c: &CircuitParameters) -> Vec<f64> {
    let mut v: Vec<f64> = c.conductances.iter().flatten().copied().collect();
    v.extend(c.synapses_ln_ms);
    v
}

fn csv_line(values: &[f64]) -> String {
    values
        .iter()
        .map(|x| format!("{x:?}"))
        .collect::<Vec<_>>()
        .join(",")
}

/// A second circuit: the default with every conductance scaled by 1.1.
fn other_circuit() -> CircuitParameters {
    let mut v = columns(&CircuitParameters::default());
    for x in &mut v[..24] {
        *x *= 1.1;
    }
    CircuitParameters::from_columns(&v).unwrap()
}

/// A folder with `sets.csv` (rows: default, other, a negative conductance, too
/// short) and the config `cfg.toml` holding `body` after the model selector.
fn with_file(body: &str) -> (tempfile::TempDir, std::path::PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let mut bad = columns(&CircuitParameters::default());
    bad[3] = -1.0;
    let text = format!(
        "{HEADER}\n{}\n{}\n{}\n1,2,3\n\n",
        csv_line(&columns(&CircuitParameters::default())),
        csv_line(&columns(&other_circuit())),
        csv_line(&bad)
    );
    std::fs::create_dir(dir.path().join("sets")).unwrap();
    std::fs::write(dir.path().join("sets/sets.csv"), text).unwrap();
    let cfg = dir.path().join("cfg.toml");
    std::fs::write(&cfg, format!("{M}{body}")).unwrap();
    (dir, cfg)
}

#[track_caller]
fn load_err(cfg: &std::path::Path, line: usize, column: usize, needles: &[&str]) {
    let e = load(cfg).expect_err("an error");
    assert_eq!((e.line, e.column), (line, column), "{e}");
    assert_eq!(e.file, cfg.display().to_string());
    for n in needles {
        assert!(e.message.contains(n), "`{n}` not in: {e}");
    }
}

#[test]
fn a_row_of_a_parameter_file_relative_to_the_config_file() {
    let (dir, cfg) = with_file("parameter_file = \"sets/sets.csv\"\nrow = 1\n");
    let m = model(&load(&cfg).unwrap()).clone();
    assert_eq!(m.model.circuit, other_circuit());
    assert_eq!(
        m.circuit_source,
        CircuitSource::File {
            path: dir.path().join("sets/sets.csv"),
            row: 1
        }
    );
    // Row 0 by default.
    let (_dir, cfg) = with_file("parameter_file = \"sets/sets.csv\"\n");
    assert_eq!(
        model(&load(&cfg).unwrap()).model.circuit,
        CircuitParameters::default()
    );
    // An absolute path as written.
    let abs = dir.path().join("sets/sets.csv");
    let (_d, cfg) = with_file(&format!(
        "parameter_file = {:?}\nrow = 1\n",
        abs.display().to_string()
    ));
    assert_eq!(model(&load(&cfg).unwrap()).model.circuit, other_circuit());
}

#[test]
fn the_published_file_parses_when_present() {
    let shared = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data/gnb-burst-reset/derived_close_to_xo_circuit_parameters_078.csv");
    if !shared.exists() {
        assert!(
            std::env::var_os("CI").is_none(),
            "{} absent under CI",
            shared.display()
        );
        eprintln!("SKIP: {} is absent", shared.display());
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("cfg.toml");
    let write = |row: usize| {
        std::fs::write(
            &cfg,
            format!(
                "{M}parameter_file = {:?}\nrow = {row}\n",
                shared.display().to_string()
            ),
        )
        .unwrap()
    };
    write(0);
    assert_eq!(
        model(&load(&cfg).unwrap()).model.circuit,
        CircuitParameters::default()
    );
    write(6829);
    assert_ne!(
        model(&load(&cfg).unwrap()).model.circuit,
        CircuitParameters::default()
    );
    write(6830);
    load_err(
        &cfg,
        5,
        7,
        &[
            "expected a row below 6830",
            "6830 parameter sets",
            "found row 6830",
        ],
    );
}

#[test]
fn parameter_file_errors_name_the_file_and_the_row() {
    let (dir, cfg) = with_file("parameter_file = \"sets/sets.csv\"\nrow = 2\n");
    let file = dir.path().join("sets/sets.csv").display().to_string();
    let line4 = format!("{file} line 4 (row 2)");
    load_err(
        &cfg,
        5,
        7,
        &[
            "acquire.model.row",
            "expected a valid parameter set",
            &line4,
            "AB/PD A = -1",
        ],
    );
    let (dir, cfg) = with_file("parameter_file = \"sets/sets.csv\"\nrow = 3\n");
    let file = dir.path().join("sets/sets.csv").display().to_string();
    load_err(
        &cfg,
        5,
        7,
        &[&format!("{file} line 5 (row 3)"), "expected 31 values"],
    );
    // The trailing empty line is not a row.
    let (_d, cfg) = with_file("parameter_file = \"sets/sets.csv\"\nrow = 4\n");
    load_err(
        &cfg,
        5,
        7,
        &[
            "acquire.model.row",
            "expected a row below 4",
            "has 4 parameter sets",
            "found row 4",
        ],
    );
    let (_d, cfg) = with_file("parameter_file = \"sets/sets.csv\"\nrow = -1\n");
    load_err(&cfg, 5, 7, &["acquire.model.row", "a row index"]);
    // Missing file: at the path, which is shown as written and as looked for.
    let (dir, cfg) = with_file("parameter_file = \"sets/nope.csv\"\n");
    let looked = dir.path().join("sets/nope.csv").display().to_string();
    load_err(
        &cfg,
        4,
        18,
        &[
            "acquire.model.parameter_file",
            "expected a readable parameter file",
            "\"sets/nope.csv\"",
            &looked,
        ],
    );
    // No header: the first line is numbers.
    let (dir, cfg) = with_file("parameter_file = \"sets/plain.csv\"\n");
    std::fs::write(
        dir.path().join("sets/plain.csv"),
        csv_line(&columns(&CircuitParameters::default())),
    )
    .unwrap();
    load_err(&cfg, 4, 18, &["published CSV format", "line 1"]);
    std::fs::write(dir.path().join("sets/plain.csv"), "").unwrap();
    load_err(&cfg, 4, 18, &["published CSV format"]);
    let (_d, cfg) = with_file("parameter_file = \" \"\n");
    load_err(&cfg, 4, 18, &["a non-empty path"]);
    // A bad row with no row key: at the file.
    let (dir, cfg) = with_file("parameter_file = \"sets/one.csv\"\n");
    std::fs::write(dir.path().join("sets/one.csv"), format!("{HEADER}\n1,2\n")).unwrap();
    load_err(
        &cfg,
        4,
        18,
        &[
            "acquire.model.parameter_file",
            "line 2 (row 0)",
            "expected 31 values",
        ],
    );
}

#[test]
fn one_circuit_source_at_most_and_a_row_needs_a_file() {
    let (_d, cfg) = with_file(
        "parameter_file = \"sets/sets.csv\"\n[acquire.model.conductances]\nab_pd = [1, 1, 1, 1, 1, 1, 1, 1]\n",
    );
    load_err(
        &cfg,
        5,
        1,
        &[
            "acquire.model.conductances",
            "either parameter_file (with row) or an [acquire.model.conductances] table, found both",
        ],
    );
    check(
        &format!("{M}row = 2\n"),
        4,
        7,
        &[
            "acquire.model.row",
            "expected a parameter_file",
            "no parameter_file",
        ],
    );
    check(
        &format!("{M}row = 2\n[acquire.model.conductances]\n"),
        4,
        7,
        &["acquire.model.row", "no parameter_file"],
    );
}

#[test]
fn a_conductance_table_replaces_what_it_lists() {
    let default = CircuitParameters::default();
    let m = ok_model(&format!(
        "{M}[acquire.model.conductances]\nlp = [1, 2, 3, 4, 5, 6, 7, 8]\n\
         synapses_ln_ms = [-1, -2, -3, -4, -5, -6, 0]\n"
    ));
    assert_eq!(m.circuit_source, CircuitSource::Table);
    assert_eq!(m.model.circuit.conductances[0], default.conductances[0]);
    assert_eq!(
        m.model.circuit.conductances[1],
        [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]
    );
    assert_eq!(m.model.circuit.conductances[2], default.conductances[2]);
    assert_eq!(
        m.model.circuit.synapses_ln_ms,
        [-1.0, -2.0, -3.0, -4.0, -5.0, -6.0, 0.0]
    );
    // An empty table is the default circuit.
    let m = ok_model(&format!("{M}[acquire.model.conductances]\n"));
    assert_eq!(m.model.circuit, default);
    // Row 0 written out is the embedded default.
    let row = |n: usize| {
        default.conductances[n]
            .iter()
            .map(|x| format!("{x:?}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let syn: Vec<String> = default
        .synapses_ln_ms
        .iter()
        .map(|x| format!("{x:?}"))
        .collect();
    let m = ok_model(&format!(
        "{M}[acquire.model.conductances]\nab_pd = [{}]\nlp = [{}]\npy = [{}]\nsynapses_ln_ms = [{}]\n",
        row(0),
        row(1),
        row(2),
        syn.join(", ")
    ));
    assert_eq!(m.model.circuit, default);
}

#[test]
fn conductance_table_rules() {
    let t = format!("{M}[acquire.model.conductances]\n");
    check(
        &format!("{t}ab_pd = [1, 2, 3]\n"),
        5,
        9,
        &[
            "acquire.model.conductances.ab_pd",
            "expected 8 maximal conductances of AB/PD",
            "Na, CaT, CaS, A, KCa, Kd, H, Leak",
            "found 3 numbers",
        ],
    );
    check(
        &format!("{t}py = [1, 2, 3, 4, 5, 6, 7, -8]\n"),
        5,
        28,
        &[
            "acquire.model.conductances.py[7]",
            "a conductance in [0, 2000] (mS/cm², Leak)",
            "found -8",
        ],
    );
    check(
        &format!("{t}lp = [1, 2, 3, 2001, 5, 6, 7, 8]\n"),
        5,
        16,
        &[
            "acquire.model.conductances.lp[3]",
            "(mS/cm², A)",
            "found 2001",
        ],
    );
    check(
        &format!("{t}lp = [1, 2, nan, 4, 5, 6, 7, 8]\n"),
        5,
        13,
        &["acquire.model.conductances.lp[2]", "found nan"],
    );
    check(
        &format!("{t}synapses_ln_ms = [-1, -2, -3, -4, -5, -6, 0.5]\n"),
        5,
        43,
        &[
            "acquire.model.conductances.synapses_ln_ms[6]",
            "the natural log of a conductance in mS, at most 0 (PY-LP)",
            "found 0.5",
        ],
    );
    check(
        &format!("{t}synapses_ln_ms = []\n"),
        5,
        18,
        &[
            "synapses_ln_ms",
            "expected 7 synaptic conductances",
            "AB-LP, PD-LP",
            "found 0 numbers",
        ],
    );
    check(
        &format!("{t}ab_pd = [1, 2, 3, 4, 5, 6, 7, \"8\"]\n"),
        5,
        31,
        &["ab_pd", "a number"],
    );
    check(&format!("{t}abpd = [1]\n"), 5, 1, &["unknown key `abpd`"]);
}

#[test]
fn the_kind_lists_name_the_model() {
    check(
        "[acquire]\ncard = \"model\"\n",
        2,
        8,
        &[
            "acquire.card",
            "one of \"synthetic\", \"pyloric-model\", \"square\", \"comedi\"",
        ],
    );
    check(
        "[acquire.card]\ndevice = \"/dev/comedi0\"\n",
        1,
        1,
        &["kind = \"synthetic\", \"pyloric-model\", \"square\" or \"comedi\""],
    );
}

/// One numeric key of `[acquire.model]` and how it lands in `PreparationParams`.
type Setter = fn(&mut PreparationParams, f64);

const NUMERIC: [(&str, Setter); 23] = [
    ("noise_na", |p, x| p.noise_na = x),
    ("noise_tau_ms", |p, x| p.noise_tau_ms = x),
    ("warm_up_s", |p, x| p.warm_up_s = x),
    ("lp_nerve_gain", |p, x| p.lp_nerve_gain = x),
    ("py_nerve_gain", |p, x| p.py_nerve_gain = x),
    ("pd_nerve_gain", |p, x| p.pd_nerve_gain = x),
    ("py_copy_jitter_ms", |p, x| p.py_copy_jitter_ms = x),
    ("nerve_noise_v", |p, x| p.nerve_noise_v = x),
    ("intracellular_gain", |p, x| p.intracellular_gain = x),
    ("max_dt_ms", |p, x| p.max_dt_ms = x),
    ("py_copies", |p, x| p.py_copies = x as usize),
    ("py_cells", |p, x| p.py_cells = x as usize),
    ("py_conductance_spread", |p, x| p.py_conductance_spread = x),
    ("lp_lvn_delay_ms", |p, x| p.lp_lvn_delay_ms = x),
    ("py_lvn_delay_ms", |p, x| p.py_lvn_delay_ms = x),
    ("pd_lvn_delay_ms", |p, x| p.pd_lvn_delay_ms = x),
    ("pd_pdn_delay_ms", |p, x| p.pd_pdn_delay_ms = x),
    ("pdn_gain", |p, x| p.pdn_gain = x),
    ("pdn_noise_v", |p, x| p.pdn_noise_v = x),
    ("amplitude_drift", |p, x| p.amplitude_drift = x),
    ("noise_drift", |p, x| p.noise_drift = x),
    ("mains_v", |p, x| p.mains_v = x),
    ("mains_hz", |p, x| p.mains_hz = x),
];

fn value() -> impl Strategy<Value = f64> {
    prop_oneof![
        -2.0f64..2.0,
        -0.1f64..0.1,
        -10.0f64..1200.0,
        -1e4f64..2e4,
        Just(0.0),
        Just(0.025),
        Just(0.1),
        Just(10.0),
        Just(600.0),
        Just(1000.0),
    ]
}

proptest! {
    /// Resolution refuses exactly what `PreparationParams::validate` refuses: for
    /// any value of any key (and any sample rate) the file resolves if and only if
    /// the model accepts the parameters, and then to those parameters.
    #[test]
    fn a_file_resolves_exactly_when_the_model_accepts_it(
        key in 0usize..NUMERIC.len(),
        x in value(),
        rate in prop_oneof![Just(10_000.0f64), 1.0f64..120_000.0],
    ) {
        let (name, set) = NUMERIC[key];
        // py_copies and py_cells are integer keys: give them integers.
        let integer = name == "py_copies" || name == "py_cells";
        let x = if integer { x.round().clamp(-20.0, 20.0) } else { x };
        let written = if integer { format!("{}", x as i64) } else { format!("{x:?}") };
        let text = format!(
            "[pipeline]\nsample_rate_hz = {rate:?}\n[acquire]\ncard = \"pyloric-model\"\nspin_us = 0\n\
             [acquire.model]\n{name} = {written}\n"
        );
        let mut expected = PreparationParams { sample_rate_hz: rate, ..PreparationParams::default() };
        let in_usize = !integer || x >= 0.0;
        set(&mut expected, x);
        let accepted = in_usize && expected.validate().is_ok();
        match parse(&text, "p.toml") {
            Ok(s) => {
                prop_assert!(accepted, "resolved what the model refuses: {text}");
                prop_assert_eq!(&model(&s).model, &expected);
            }
            Err(e) => {
                prop_assert!(!accepted, "refused what the model accepts: {text}\n{e}");
                // Pointed at the value, at the sample rate, or (a rate the
                // pipeline takes but the model does not) at the later card key.
                prop_assert!([2, 4, 7].contains(&e.line), "{e}");
            }
        }
    }
}
