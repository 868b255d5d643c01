//! Shipped files, defaults, and one test per validation rule: each error must
//! sit at the exact line and column of the offending value and name the key
//! and what was expected.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use hybrot_algo::ElectrodeRole;
use hybrot_config::*;

const SIM: &str = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/sim.toml"));
const LOOPBACK: &str = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/loopback.toml"));
const LAB: &str = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/lab.toml"));
const LAB_LOOPBACK: &str = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/lab-loopback.toml"));

mod common;
use common::{check, check_exact, err, ok};

// ---------------------------------------------------------------- shipped

#[test]
fn sim_toml_parses_with_thesis_parameters() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/sim.toml");
    let s = load(std::path::Path::new(path)).unwrap();
    assert_eq!(s.file, path);
    assert_eq!(s.text, SIM);
    assert_eq!(s.pipeline.sample_rate_hz, 10_000.0);
    assert_eq!(s.pipeline.sample_period_ns(), 100_000);
    assert_eq!(s.pipeline.channels, ["extracellular", "intracellular"]);
    assert!(matches!(s.acquire.card, CardSettings::Synthetic(_)));
    assert_eq!(s.acquire.publisher_wait, PublisherWait::Park);
    assert_eq!(s.acquire.spin_ns, 5_000);
    assert_eq!(s.acquire.publish_every, 2);
    assert_eq!(s.acquire.publish, PublishMode::OnDemand);
    assert_eq!(
        s.acquire.realtime,
        Realtime {
            fifo_priority: Some(80),
            cpu: Some(1),
            lock_memory: true
        }
    );
    assert_eq!(s.window.front_end.calibration_samples, 50_000);
    assert_eq!(
        (
            s.window.front_end.window_samples,
            s.window.front_end.hop_samples
        ),
        (200, 100)
    );
    assert_eq!(s.classify.method, Method::Threshold);
    let t = s.classify.threshold.as_ref().unwrap();
    // Set by hand in sim.toml (the defaults are "auto").
    assert_eq!(
        (
            t.calibration.threshold_lp,
            t.calibration.lp_resistance,
            t.calibration.threshold_pd
        ),
        (Level::Fixed(5.0), 400, Level::Fixed(2.0))
    );
    assert_eq!(s.fsm.params, FsmParams::default());
    assert_eq!(
        (s.fsm.params.num_checks_normal, s.fsm.params.num_checks_jump),
        (1, 2)
    );
    assert_eq!(
        s.control.policy,
        Policy::BurstTriggered(BurstTrigger {
            neuron: Label::Pd,
            current_na: -2.0,
            duration_ns: 100_000_000,
            delay_ns: 0
        })
    );
    assert_eq!(s.inject.limits.max_current_na, 5.0);
    assert_eq!(s.inject.limits.max_pulse_ns, 500_000_000);
    assert_eq!(s.inject.limits.max_duty, 0.5);
    assert_eq!(s.inject.limits.watchdog_ns, 500_000_000);
    for w in [
        s.window.wait,
        s.classify.wait,
        s.fsm.wait,
        s.control.wait,
        s.inject.wait,
    ] {
        assert_eq!(w, Wait::Event);
    }
}

#[test]
fn sim_toml_sets_every_key_to_its_default_except_the_documented_ones() {
    // sim.toml doubles as the reference; apart from the closed-loop choices
    // it must agree with the built-in defaults, or one of them is wrong.
    let mut s = parse(SIM, "sim.toml").unwrap();
    let d = Settings::default();
    assert_eq!(s.acquire.realtime.fifo_priority, Some(80));
    assert!(s.acquire.realtime.lock_memory);
    assert!(matches!(s.control.policy, Policy::BurstTriggered(_)));
    // The hot path is pinned to CPU 1, the recorder to CPU 0.
    assert_eq!(s.acquire.realtime.cpu, Some(1));
    assert_eq!(s.acquire.publisher_cpu, Some(1));
    for cpu in [
        s.window.cpu,
        s.classify.cpu,
        s.fsm.cpu,
        s.control.cpu,
        s.inject.cpu,
    ] {
        assert_eq!(cpu, Some(1));
    }
    assert_eq!(s.record.cpu, Some(0));
    // The simulated robot is on, beside the recorder.
    assert_eq!(s.robot.kind, RobotKind::Sim);
    assert_eq!(s.robot.cpu, Some(0));
    (s.robot.kind, s.robot.cpu) = (d.robot.kind.clone(), None);
    // Two samples per block halve the pipeline's wake-ups (docs/performance.md);
    // on demand, only the deciding ticks wake them, and a short spin saves the
    // card reader 12 % of a core ("On demand").
    assert_eq!(s.acquire.publish_every, 2);
    s.acquire.publish_every = d.acquire.publish_every;
    assert_eq!(
        (s.acquire.publish, s.acquire.spin_ns),
        (PublishMode::OnDemand, 5_000)
    );
    (s.acquire.publish, s.acquire.spin_ns) = (d.acquire.publish, d.acquire.spin_ns);
    // The hot path runs under ascending SCHED_FIFO priorities below the card
    // reader's 80 (docs/performance.md, "Priorities along the chain").
    assert_eq!(s.pipeline.chain_fifo_priority, Some(70));
    s.pipeline.chain_fifo_priority = d.pipeline.chain_fifo_priority;
    s.acquire.realtime = d.acquire.realtime;
    s.acquire.publisher_cpu = None;
    (s.window.cpu, s.classify.cpu, s.fsm.cpu) = (None, None, None);
    (s.control.cpu, s.inject.cpu, s.record.cpu) = (None, None, None);
    s.control.policy = d.control.policy.clone();
    // The synthetic card's thresholds are set by hand (the defaults are "auto").
    let (t, dt) = (
        s.classify.threshold.as_mut().unwrap(),
        d.classify.threshold.as_ref().unwrap(),
    );
    assert_eq!(
        (t.calibration.threshold_lp, t.calibration.threshold_pd),
        (Level::Fixed(5.0), Level::Fixed(2.0))
    );
    (t.calibration.threshold_lp, t.calibration.threshold_pd) =
        (dt.calibration.threshold_lp, dt.calibration.threshold_pd);
    s.file = d.file.clone();
    s.text = d.text.clone();
    assert_eq!(s, d);
}

#[test]
fn loopback_toml_parses() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/loopback.toml");
    let s = load(std::path::Path::new(path)).unwrap();
    assert_eq!(s.text, LOOPBACK);
    assert_eq!(s.pipeline.channels, ["square", "loopback"]);
    assert_eq!(
        s.acquire.card,
        CardSettings::Square(SquareSettings {
            wave: SquareParams {
                frequency_hz: 100.0,
                duty: 0.5,
                low_v: 0.0,
                high_v: 1.0,
            },
            output_channel: 0,
            wired_input: 1
        })
    );
    assert_eq!(s.acquire.publisher_wait, PublisherWait::Spin);
    assert_eq!(
        s.control.policy,
        Policy::Passthrough(Passthrough { input_channel: 0 })
    );
    assert_eq!(s.inject.wait, Wait::Spin);
    assert_eq!(s.inject.output_channel, 0);
    assert_eq!(s.inject.amplifier_na_per_volt, 1.0);
    assert_eq!(s.inject.limits.max_current_na, 10.0);
    assert_eq!(s.inject.limits.max_duty, 1.0);
    assert_eq!(s.inject.limits.watchdog_ns, 50_000_000);
    // Nothing the square produces may be clamped by the injector.
    let CardSettings::Square(sq) = s.acquire.card else {
        unreachable!()
    };
    assert!(
        sq.wave.high_v.abs() * s.inject.amplifier_na_per_volt <= s.inject.limits.max_current_na
    );
}

/// AI channel i, range 0, ground, for each of `n` pipeline channels.
fn default_inputs(n: u32) -> Vec<ComediInput> {
    (0..n)
        .map(|channel| ComediInput {
            channel,
            range: 0,
            aref: AnalogReference::Ground,
        })
        .collect()
}

#[test]
fn lab_toml_is_sim_toml_on_a_comedi_board() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/lab.toml");
    let lab = load(std::path::Path::new(path)).unwrap();
    assert_eq!(lab.text, LAB);
    assert_eq!(
        lab.acquire.card,
        CardSettings::Comedi(ComediSettings {
            device: "/dev/comedi0".into(),
            library: None,
            timing: ComediTiming::Hardware,
            inputs: default_inputs(2),
            output_range: 0,
            output_aref: AnalogReference::Ground,
        })
    );
    assert_eq!(lab.acquire.card.kind(), "comedi");
    assert_eq!(lab.inject.output_channel, 0);
    // Everything but the card and the calibrated thresholds is sim.toml's.
    let sim = parse(SIM, "sim.toml").unwrap();
    let mut same = lab.clone();
    same.acquire.card = sim.acquire.card.clone();
    let t = same.classify.threshold.as_mut().unwrap();
    assert_eq!(
        (t.calibration.threshold_lp, t.calibration.threshold_pd),
        (Level::Auto, Level::Auto)
    );
    same.classify.threshold = sim.classify.threshold.clone();
    // No robot is connected in the lab by default.
    assert_eq!(lab.robot.kind, RobotKind::None);
    same.robot = sim.robot.clone();
    // The board publishes every block with the default spin: on demand has not
    // been measured on it (hardware timing, the lab's default, ignores it anyway).
    assert_eq!(
        (lab.acquire.publish, lab.acquire.spin_ns),
        (PublishMode::EveryBlock, 20_000)
    );
    (same.acquire.publish, same.acquire.spin_ns) = (sim.acquire.publish, sim.acquire.spin_ns);
    // Nor have the chain's priorities.
    assert_eq!(lab.pipeline.chain_fifo_priority, None);
    same.pipeline.chain_fifo_priority = sim.pipeline.chain_fifo_priority;
    (same.file, same.text) = (sim.file.clone(), sim.text.clone());
    assert_eq!(same, sim);
}

#[test]
fn lab_loopback_toml_is_loopback_toml_on_a_comedi_board() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/lab-loopback.toml");
    let lab = load(std::path::Path::new(path)).unwrap();
    assert_eq!(lab.text, LAB_LOOPBACK);
    assert_eq!(lab.pipeline.channels, ["square", "loopback"]);
    assert_eq!(
        lab.acquire.card,
        CardSettings::Comedi(ComediSettings {
            device: "/dev/comedi0".into(),
            library: None,
            timing: ComediTiming::Hardware,
            inputs: default_inputs(2),
            output_range: 0,
            output_aref: AnalogReference::Ground,
        })
    );
    // The generator's 1 V high level must pass the injector unclamped.
    assert!(1.0 * lab.inject.amplifier_na_per_volt <= lab.inject.limits.max_current_na);
    // Everything but the card is loopback.toml's.
    let sim = parse(LOOPBACK, "loopback.toml").unwrap();
    let mut same = lab.clone();
    same.acquire.card = sim.acquire.card.clone();
    (same.file, same.text) = (sim.file.clone(), sim.text.clone());
    assert_eq!(same, sim);
}

#[test]
fn every_shipped_config_parses() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut names = Vec::new();
    for (dir, prefix) in [
        (root.to_path_buf(), ""),
        (root.join("testbeds"), "testbeds/"),
    ] {
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            let name = path.file_name().unwrap().to_string_lossy().into_owned();
            // Cargo.toml is the crate's manifest, not a Hybrot configuration.
            if !name.ends_with(".toml") || name == "Cargo.toml" {
                continue;
            }
            let name = format!("{prefix}{name}");
            if let Err(e) = load(&path) {
                panic!("shipped {name} does not load: {e}");
            }
            names.push(name);
        }
    }
    names.sort();
    for name in [
        "lab-loopback.toml",
        "lab.toml",
        "loopback.toml",
        "model.toml",
        "sim.toml",
        "testbeds/fast.toml",
        "testbeds/mixed.toml",
        "testbeds/slow.toml",
    ] {
        assert!(names.iter().any(|n| n == name), "{name} not in {names:?}");
    }
}

#[test]
fn testbeds_differ_from_sim_toml_only_in_the_synthetic_card() {
    let sim = parse(SIM, "sim.toml").unwrap();
    let CardSettings::Synthetic(default_card) = sim.acquire.card.clone() else {
        panic!("sim.toml's card is not synthetic");
    };
    for (name, period) in [("fast", 0.5), ("slow", 2.0), ("mixed", 1.0)] {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("testbeds")
            .join(format!("{name}.toml"));
        let mut s = load(&path).unwrap();
        let CardSettings::Synthetic(card) = s.acquire.card.clone() else {
            panic!("{name}.toml's card is not synthetic");
        };
        let g = card.generator;
        assert_eq!(
            card,
            SyntheticSettings {
                generator: SyntheticParams {
                    mean_period_s: period,
                    pd_spike_v: g.py_spike_v,
                    py_units: 3,
                    lp_py_overlap_s: 0.02,
                    amplitude_drift: 0.2,
                    noise_drift: 0.2,
                    mains_v: 0.02,
                    mains_hz: 50.0,
                    burst_drop_probability: 0.05,
                    ..default_card.generator
                },
                ..default_card.clone()
            },
            "{name}.toml"
        );
        // Mains comparable to the noise.
        assert!(g.mains_v >= 0.5 * g.noise_v && g.mains_v <= 2.0 * g.noise_v);
        s.acquire.card = sim.acquire.card.clone();
        // The test beds measure sorting: no robot stage.
        assert_eq!(s.robot.kind, RobotKind::None, "{name}.toml");
        s.robot = sim.robot.clone();
        (s.file, s.text) = (sim.file.clone(), sim.text.clone());
        assert_eq!(s, sim, "{name}.toml differs from sim.toml outside the card");
    }
}

// ---------------------------------------------------------------- defaults

#[test]
fn empty_file_gives_the_documented_defaults() {
    let s = Settings::default();
    assert_eq!(s.file, "<defaults>");
    assert_eq!(s.text, "");
    assert_eq!(
        s.pipeline,
        Pipeline {
            sample_rate_hz: 10_000.0,
            channels: vec!["extracellular".into(), "intracellular".into()],
            health_period_ms: 1000,
            chain_fifo_priority: None,
        }
    );
    assert_eq!(
        s.acquire,
        Acquire {
            card: CardSettings::Synthetic(SyntheticSettings {
                generator: SyntheticParams {
                    sample_rate_hz: 10_000.0,
                    seed: 1,
                    mean_period_s: 1.0,
                    period_cv: 0.03,
                    period_correlation_cycles: 5.0,
                    lp_pd_slope: 0.55,
                    lp_pd_offset_s: 0.05,
                    py_pd_slope: 0.25,
                    py_pd_offset_s: 0.02,
                    noise_v: 0.02,
                    lp_spike_v: 1.0,
                    py_spike_v: 0.08,
                    pd_spike_v: 0.15,
                    current_gain_s_per_na: 0.05,
                    py_units: 1,
                    lp_py_overlap_s: 0.0,
                    amplitude_drift: 0.0,
                    noise_drift: 0.0,
                    mains_v: 0.0,
                    mains_hz: 50.0,
                    burst_drop_probability: 0.0,
                },
                injection_channel: 0,
                publish_truth: true,
            }),
            block_max_samples: 64,
            ring_capacity: 65_536,
            publisher_wait: PublisherWait::Park,
            spin_ns: 20_000,
            publish_every: 1,
            publish: PublishMode::EveryBlock,
            realtime: Realtime {
                fifo_priority: None,
                cpu: None,
                lock_memory: false
            },
            publisher_cpu: None,
            virtual_converter: hybrot_algo::codes::CodeConversion::linear_bits(16, -10.0, 10.0)
                .expect("the default converter"),
        }
    );
    assert_eq!(
        s.window,
        WindowStage {
            front_end: FrontEndSettings {
                sample_rate_hz: 10_000.0,
                channels: 2,
                calibration_samples: 50_000,
                window_samples: 200,
                hop_samples: 100,
                window_channel: 0,
            },
            wait: Wait::Event,
            cpu: None
        }
    );
    assert_eq!(
        s.classify,
        Classify {
            method: Method::Threshold,
            threshold: Some(ThresholdMethod {
                calibration: CalibrationSettings {
                    threshold_lp: Level::Auto,
                    lp_resistance: 400,
                    threshold_pd: Level::Auto,
                    span_samples: 100_000,
                    sample_rate_hz: 10_000.0,
                },
                extracellular_channel: 0,
                intracellular_channel: 1
            }),
            electrode_roles: vec![ElectrodeRole::Lvn, ElectrodeRole::PdIntracellular],
            wait: Wait::Event,
            cpu: None
        }
    );
    assert_eq!(
        s.fsm,
        Fsm {
            params: FsmParams {
                num_checks_normal: 1,
                num_checks_jump: 2,
            },
            wait: Wait::Event,
            cpu: None
        }
    );
    assert_eq!(
        s.control,
        Control {
            policy: Policy::None,
            robot: Robot {
                enabled: true,
                rate_hz: 100.0,
                calibration_cycles: 10,
                label_rotation: LabelRotation::None,
                gait: Gait {
                    hip_frequency_hz: 0.5,
                    hip_amplitude_rad: 15.0_f64.to_radians(),
                    knees_amplitude_rad: 20.0_f64.to_radians(),
                    phase_knee1_rad: -std::f64::consts::FRAC_PI_2,
                    phase_knee2_rad: -std::f64::consts::FRAC_PI_2,
                },
            },
            heartbeat_ms: 100,
            wait: Wait::Event,
            cpu: None
        }
    );
    assert_eq!(
        s.inject,
        Inject {
            output_channel: 0,
            amplifier_na_per_volt: 10.0,
            limits: SafetyLimits {
                max_current_na: 5.0,
                max_pulse_ns: 500_000_000,
                max_duty: 0.5,
                duty_window_ns: 1_000_000_000,
                watchdog_ns: 500_000_000,
            },
            wait: Wait::Event,
            cpu: None
        }
    );
    assert_eq!(
        s.record,
        Record {
            chunk_duration_ms: 500,
            compression: Compression::Zstd,
            sample_encoding: SampleEncoding::Codes,
            segments: SegmentLimits {
                max_bytes: None,
                max_ns: Some(hybrot_config::DEFAULT_SEGMENT_NS),
            },
            cpu: None
        }
    );
    assert_eq!(
        s.robot,
        RobotSettings {
            kind: RobotKind::None,
            respawn: Respawn::Each,
            pid_rescue: false,
            publish_hz: 60.0,
            seed: 1,
            cpu: None
        }
    );
    assert_eq!(parse("", "x").unwrap().pipeline, s.pipeline);
}

#[test]
fn section_defaults_apply_when_only_the_selector_is_given() {
    let s = ok("[control]\npolicy = \"burst-triggered\"\n");
    assert_eq!(
        s.control.policy,
        Policy::BurstTriggered(BurstTrigger {
            neuron: Label::Pd,
            current_na: -2.0,
            duration_ns: 100_000_000,
            delay_ns: 0
        })
    );
    let s = ok("[acquire]\ncard = \"square\"\n");
    assert_eq!(
        s.acquire.card,
        CardSettings::Square(SquareSettings {
            wave: SquareParams {
                frequency_hz: 100.0,
                duty: 0.5,
                low_v: 0.0,
                high_v: 1.0,
            },
            output_channel: 0,
            wired_input: 1
        })
    );
    let s = ok("[control]\npolicy = \"passthrough\"\n");
    assert_eq!(
        s.control.policy,
        Policy::Passthrough(Passthrough { input_channel: 0 })
    );
}

#[test]
fn conversions() {
    let s = ok("[pipeline]\nsample_rate_hz = 20000\n[window]\ncalibration_s = 0.25\n");
    assert_eq!(s.pipeline.sample_period_ns(), 50_000);
    assert_eq!(s.window.front_end.calibration_samples, 5000);
    let s = ok("[acquire]\nspin_us = 2.5\n[acquire.realtime]\nfifo_priority = 0\ncpu = 3\n");
    assert_eq!(s.acquire.spin_ns, 2500);
    assert_eq!(s.acquire.realtime.fifo_priority, None);
    assert_eq!(s.acquire.realtime.cpu, Some(3));
    let s = ok("[acquire]\npublisher_cpu = 5\n[acquire.realtime]\nfifo_priority = 99\n");
    assert_eq!(s.acquire.publisher_cpu, Some(5));
    assert_eq!(s.acquire.realtime.fifo_priority, Some(99));
    // Integers are accepted where a number is expected.
    let s = ok("[inject]\nmax_duty = 1\n");
    assert_eq!(s.inject.limits.max_duty, 1.0);
    // Inline tables and dotted keys are the same as sections.
    let s =
        ok("control = { policy = \"burst-triggered\", burst_triggered = { neuron = \"LP\" } }\n");
    assert!(matches!(
        s.control.policy,
        Policy::BurstTriggered(BurstTrigger {
            neuron: Label::Lp,
            ..
        })
    ));
    let s = ok("fsm.num_checks_normal = 0\nfsm.num_checks_jump = 0\nfsm.wait = \"spin\"\n");
    assert_eq!(
        s.fsm,
        Fsm {
            params: FsmParams {
                num_checks_normal: 0,
                num_checks_jump: 0,
            },
            wait: Wait::Spin,
            cpu: None
        }
    );
    let s = ok("[record]\ncompression = \"none\"\nchunk_duration_ms = 10\n");
    assert_eq!(s.record.compression, Compression::None);
    let s = ok("[record]\nsample_encoding = \"json\"\n");
    assert_eq!(s.record.sample_encoding, SampleEncoding::Json);
    let s = ok("[record]\nsample_encoding = \"cdr\"\n");
    assert_eq!(s.record.sample_encoding, SampleEncoding::Cdr);
    let s = ok("[acquire]\nconverter_bits = 12\nconverter_range_v = 5\n");
    assert_eq!(s.acquire.virtual_converter.max_code, 4095);
    assert_eq!(s.acquire.virtual_converter.volts(0), -5.0);
    assert_eq!(s.acquire.virtual_converter.volts(2048), 0.0);
    let s = ok("window.cpu = 1\nclassify.cpu = 1\nfsm.cpu = 0\ncontrol.cpu = 1\ninject.cpu = 1\nrecord.cpu = 0\n");
    assert_eq!(
        [
            s.window.cpu,
            s.classify.cpu,
            s.fsm.cpu,
            s.control.cpu,
            s.inject.cpu,
            s.record.cpu
        ],
        [Some(1), Some(1), Some(0), Some(1), Some(1), Some(0)]
    );
}

#[test]
fn io_error_has_no_position() {
    let e = load(std::path::Path::new("/nonexistent/hybrot.toml")).unwrap_err();
    assert_eq!((e.line, e.column), (0, 0));
    assert_eq!(e.file, "/nonexistent/hybrot.toml");
    assert!(e.to_string().starts_with("/nonexistent/hybrot.toml:0:0: "));
}

// ---------------------------------------------------------------- syntax, keys, types

#[test]
fn unknown_key_at_top_level() {
    check(
        "[pipeline]\n\nwindw = 3\n",
        3,
        1,
        &[
            "unknown key `windw` in [pipeline]",
            "expected",
            "sample_rate_hz",
        ],
    );
    check(
        "# c\nwindw = 1\n",
        2,
        1,
        &[
            "unknown key `windw` at top level",
            "expected one of",
            "`acquire`",
        ],
    );
    check(
        "[windw]\n",
        1,
        2,
        &["unknown key `windw` at top level", "`window`"],
    );
}

#[test]
fn unknown_key_in_a_section() {
    check(
        "[acquire]\ncard = \"synthetic\"\nwindw = 3\n",
        3,
        1,
        &[
            "unknown key `windw` in [acquire]",
            "expected one of",
            "`block_max_samples`",
        ],
    );
    check(
        "[acquire.synthetic]\nseed = 1\n  mean_period = 1.0\n",
        3,
        3,
        &[
            "unknown key `mean_period` in [acquire.synthetic]",
            "`mean_period_s`",
        ],
    );
    check(
        "[control]\nburst_triggered = { neuron = \"PD\", curent_na = 1 }\n",
        2,
        36,
        &[
            "unknown key `curent_na` in [control.burst_triggered]",
            "`current_na`",
        ],
    );
    // A reserved method's section is not a known key yet either.
    check(
        "[classify.kmeans]\nk = 4\n",
        1,
        11,
        &["unknown key `kmeans` in [classify]", "`threshold`"],
    );
}

#[test]
fn wrong_types() {
    check(
        "[inject]\nmax_duty = \"half\"\n",
        2,
        12,
        &[
            "inject.max_duty",
            "invalid type: string \"half\"",
            "expected a number",
        ],
    );
    check(
        "[acquire]\nblock_max_samples = 3.5\n",
        2,
        21,
        &["acquire.block_max_samples", "expected an integer"],
    );
    check(
        "[window]\nwait = 1\n",
        2,
        8,
        &["window.wait", "expected a string"],
    );
    check(
        "[acquire.realtime]\nlock_memory = \"yes\"\n",
        2,
        15,
        &["acquire.realtime.lock_memory", "expected a boolean"],
    );
    check(
        "[pipeline]\nchannels = [\"a\", 2]\n",
        2,
        18,
        &["pipeline.channels[1]", "expected a string"],
    );
    check(
        "pipeline = 3\n",
        1,
        12,
        &["pipeline: invalid type: integer `3`, expected a table"],
    );
    check(
        "[[acquire]]\ncard = \"square\"\n",
        1,
        1,
        &["acquire: invalid type: sequence, expected a table"],
    );
    check(
        "[acquire]\nsquare = \"yes\"\n",
        2,
        10,
        &["acquire.square: invalid type: string \"yes\", expected a table"],
    );
    check(
        "[[control.passthrough]]\n",
        1,
        1,
        &["control.passthrough", "expected a table"],
    );
}

#[test]
fn syntax_errors() {
    let e = err("[pipeline]\nsample_rate_hz = \n");
    assert_eq!((e.line, e.column), (2, 18), "{e}");
    assert!(e.message.contains("expected"), "{e}");
    let e = err("[inject]\nmax_duty = 0.5\nmax_duty = 0.6\n");
    assert_eq!((e.line, e.column), (3, 1), "{e}");
    assert!(e.message.contains("duplicate key"), "{e}");
}

// ---------------------------------------------------------------- pipeline

#[test]
fn pipeline_rules() {
    check(
        "[pipeline]\nsample_rate_hz = 0\n",
        2,
        18,
        &[
            "pipeline.sample_rate_hz",
            "expected a number in (0, 100000]",
            "found 0",
        ],
    );
    check(
        "[pipeline]\nsample_rate_hz = 200_000\n",
        2,
        18,
        &["pipeline.sample_rate_hz", "(0, 100000]", "found 200_000"],
    );
    check(
        "[pipeline]\nsample_rate_hz = nan\n",
        2,
        18,
        &["pipeline.sample_rate_hz", "(0, 100000]"],
    );
    check(
        "[pipeline]\nchannels = []\n",
        2,
        12,
        &["pipeline.channels", "1 to 8 channel names", "found 0"],
    );
    check(
        "[pipeline]\nchannels = [\"a\", \"b\", \"c\", \"d\", \"e\", \"f\", \"g\", \"h\", \"i\"]\n",
        2,
        12,
        &["pipeline.channels", "1 to 8", "found 9"],
    );
    check(
        "[pipeline]\nchannels = [\"a\", \"\"]\n",
        2,
        18,
        &[
            "pipeline.channels",
            "a non-empty channel name",
            "found \"\"",
        ],
    );
    check(
        "[pipeline]\nchannels = [\"a\", \"b\", \"a\"]\n",
        2,
        23,
        &["pipeline.channels", "unique channel names", "found \"a\""],
    );
    check(
        "[pipeline]\nhealth_period_ms = 99\n",
        2,
        20,
        &["pipeline.health_period_ms", "100..=10000", "found 99"],
    );
    check(
        "[pipeline]\nhealth_period_ms = 10001\n",
        2,
        20,
        &["pipeline.health_period_ms", "100..=10000"],
    );
}

// ---------------------------------------------------------------- acquire

#[test]
fn acquire_rules() {
    check(
        "[acquire]\ncard = \"ni-daq\"\n",
        2,
        8,
        &[
            "acquire.card",
            "one of \"synthetic\", \"pyloric-model\", \"square\", \"comedi\"",
            "found \"ni-daq\"",
        ],
    );
    check(
        "[acquire]\nblock_max_samples = 0\n",
        2,
        21,
        &["acquire.block_max_samples", "1..=64", "found 0"],
    );
    check(
        "[acquire]\nblock_max_samples = 65\n",
        2,
        21,
        &["acquire.block_max_samples", "1..=64"],
    );
    // Eight channels: a block's 256 values hold 32 samples of each.
    let eight = "[pipeline]\nchannels = [\"a\", \"b\", \"c\", \"d\", \"e\", \"f\", \"g\", \"h\"]\n";
    check(
        &format!("{eight}[acquire]\nblock_max_samples = 64\n"),
        4,
        21,
        &[
            "acquire.block_max_samples",
            "1..=32",
            "32 samples of 8 channels",
            "found 64",
        ],
    );
    let s = hybrot_config::parse(eight, "eight.toml").expect("eight channels");
    assert_eq!(s.acquire.block_max_samples, 32);
    let s = hybrot_config::parse(
        &format!("{eight}[acquire]\nblock_max_samples = 32\n"),
        "e.toml",
    )
    .expect("eight channels, 32 samples");
    assert_eq!(s.acquire.block_max_samples, 32);
    check(
        "[acquire]\nring_capacity = 1023\n",
        2,
        17,
        &["acquire.ring_capacity", "1024..", "found 1023"],
    );
    check(
        "[acquire]\npublisher_wait = \"sleep\"\n",
        2,
        18,
        &["acquire.publisher_wait", "one of \"park\", \"spin\""],
    );
    check(
        "[acquire]\nspin_us = -1\n",
        2,
        11,
        &["acquire.spin_us", "a number >= 0", "found -1"],
    );
    check(
        "[acquire]\nspin_us = 100\n",
        2,
        11,
        &[
            "acquire.spin_us",
            "shorter than the sample period (100 µs",
            "found 100",
        ],
    );
    check(
        "[acquire.realtime]\nfifo_priority = 100\n",
        2,
        17,
        &["acquire.realtime.fifo_priority", "0..=99", "found 100"],
    );
    check(
        "[acquire.realtime]\ncpu = -1\n",
        2,
        7,
        &["acquire.realtime.cpu", "a CPU index in 0..=1023"],
    );
    check(
        "[acquire]\npublisher_cpu = 4096\n",
        2,
        17,
        &["acquire.publisher_cpu", "a CPU index"],
    );
}

#[test]
fn on_demand_publishing_is_a_choice_and_refuses_a_passthrough_loop() {
    assert_eq!(ok("").acquire.publish, PublishMode::EveryBlock);
    let s = ok("[acquire]\npublish = \"on-demand\"\n");
    assert_eq!(s.acquire.publish, PublishMode::OnDemand);
    check(
        "[acquire]\npublish = \"sometimes\"\n",
        2,
        11,
        &["acquire.publish", "every-block", "on-demand", "sometimes"],
    );
    check(
        "[acquire]\npublish = \"on-demand\"\n[control]\npolicy = \"passthrough\"\n",
        4,
        10,
        &["acquire.publish", "passthrough", "every sample"],
    );
}

#[test]
fn chain_priorities_stay_below_the_card_reader_and_refuse_a_spinning_stage() {
    assert_eq!(ok("").pipeline.chain_fifo_priority, None);
    let rt = "[acquire.realtime]\nfifo_priority = 80\n";
    let s = ok(&format!("[pipeline]\nchain_fifo_priority = 74\n{rt}"));
    assert_eq!(s.pipeline.chain_fifo_priority, Some(74));
    assert_eq!(
        ok(&format!("[pipeline]\nchain_fifo_priority = 0\n{rt}"))
            .pipeline
            .chain_fifo_priority,
        None
    );
    // 74 + 5 = 79 < 80; 75 + 5 = 80 would tie the card reader.
    check(
        &format!("[pipeline]\nchain_fifo_priority = 75\n{rt}"),
        4,
        17,
        &[
            "pipeline.chain_fifo_priority",
            "at most 74",
            "fifo_priority = 80",
            "found 75",
        ],
    );
    check(
        "[pipeline]\nchain_fifo_priority = 70\n",
        2,
        23,
        &[
            "pipeline.chain_fifo_priority",
            "expected 0",
            "outrank the card reader",
            "found 70",
        ],
    );
    check(
        "[pipeline]\nchain_fifo_priority = 94\n",
        2,
        23,
        &[
            "pipeline.chain_fifo_priority",
            "0..=93",
            "at most 98",
            "found 94",
        ],
    );
    check(
        "[pipeline]\nchain_fifo_priority = -1\n",
        2,
        23,
        &["pipeline.chain_fifo_priority", "0..=93", "found -1"],
    );
    check(
        &format!("[pipeline]\nchain_fifo_priority = 70\n{rt}[classify]\nwait = \"spin\"\n"),
        6,
        8,
        &[
            "pipeline.chain_fifo_priority",
            "classify.wait = \"spin\"",
            "starves",
            "found 70",
        ],
    );
    check(
        &format!(
            "[pipeline]\nchain_fifo_priority = 70\n{rt}[acquire]\npublisher_wait = \"spin\"\n"
        ),
        6,
        18,
        &[
            "pipeline.chain_fifo_priority",
            "acquire.publisher_wait",
            "found 70",
        ],
    );
}

#[test]
fn publish_every_is_bounded_by_the_block_size() {
    let s = ok("[acquire]\npublish_every = 4\n");
    assert_eq!(s.acquire.publish_every, 4);
    check(
        "[acquire]\npublish_every = 0\n",
        2,
        17,
        &["acquire.publish_every", "1..=64", "found 0"],
    );
    check(
        "[acquire]\nblock_max_samples = 2\npublish_every = 3\n",
        3,
        17,
        &[
            "acquire.publish_every",
            "at most acquire.block_max_samples (2)",
            "found 3",
        ],
    );
}

#[test]
fn spin_time_versus_sample_rate_points_at_the_later_key() {
    // The default spin time (20 µs) is too long at 100 kHz (10 µs period).
    check(
        "[pipeline]\nsample_rate_hz = 100000\n",
        2,
        18,
        &[
            "acquire.spin_us",
            "shorter than the sample period (10 µs",
            "found 20",
        ],
    );
    // Both given: the later one (here spin_us) is pointed at.
    check(
        "[pipeline]\nsample_rate_hz = 100000\n[acquire]\nspin_us = 15\n",
        4,
        11,
        &["acquire.spin_us", "10 µs"],
    );
    // Order in the file decides, not order of sections in the pipeline.
    check(
        "[acquire]\nspin_us = 15\n[pipeline]\nsample_rate_hz = 100000\n",
        4,
        18,
        &["acquire.spin_us", "10 µs"],
    );
}

#[test]
fn card_section_for_the_other_card_is_an_error() {
    check(
        "[acquire]\ncard = \"square\"\n\n[acquire.synthetic]\nseed = 2\n",
        4,
        1,
        &[
            "acquire.synthetic",
            "only applies when acquire.card = \"synthetic\"",
            "is \"square\"",
        ],
    );
    check(
        "[acquire.square]\nduty = 0.5\n",
        1,
        1,
        &[
            "acquire.square",
            "acquire.card = \"square\"",
            "is \"synthetic\"",
        ],
    );
}

#[test]
fn synthetic_card_rules() {
    // Every key but the card's wiring is `SyntheticParams`': its ranges are
    // `SyntheticParams::validate`'s, reported at the value with the library's words.
    let s = "[acquire.synthetic]\n";
    let refused = "refused by the synthetic preparation";
    check(
        &format!("{s}seed = -1\n"),
        2,
        8,
        &["acquire.synthetic.seed", "expected a non-negative integer"],
    );
    assert_eq!(
        ok(&format!("{s}seed = 9223372036854775807\n")).acquire.card,
        CardSettings::Synthetic(SyntheticSettings {
            generator: SyntheticParams {
                seed: i64::MAX as u64,
                ..default_synthetic().generator
            },
            ..default_synthetic()
        })
    );
    for (key, value, needle) in [
        ("mean_period_s", "0.3", "0.3 is outside [0.4, 3]"),
        ("mean_period_s", "3.5", "3.5 is outside [0.4, 3]"),
        ("period_cv", "0.51", "0.51 is outside [0, 0.5]"),
        ("period_cv", "-0.1", "-0.1 is outside [0, 0.5]"),
        (
            "period_correlation_cycles",
            "-1",
            "-1 is outside [0, 1000000]",
        ),
        ("lp_pd_slope", "inf", "inf is outside [0, 1]"),
        ("noise_v", "-0.01", "-0.01 is outside [0, 1000]"),
        // Does not fit an f32.
        ("lp_spike_v", "1e300", "inf is outside [0, 1000]"),
        ("py_spike_v", "-1", "-1 is outside [0, 1000]"),
        ("pd_spike_v", "-1", "-1 is outside [0, 1000]"),
        (
            "current_gain_s_per_na",
            "nan",
            "NaN is outside [-1000, 1000]",
        ),
        ("py_units", "0", "0 is outside 1..=6"),
        ("py_units", "7", "7 is outside 1..=6"),
        ("lp_py_overlap_s", "0.06", "0.06 is outside [0, 0.05]"),
        ("amplitude_drift", "-0.1", "-0.1 is outside [0, 0.4]"),
        ("noise_drift", "0.5", "0.5 is outside [0, 0.4]"),
        ("mains_v", "-0.01", "-0.01 is outside [0, 1000]"),
        ("mains_hz", "150", "150 is outside [10, 100]"),
        ("burst_drop_probability", "0.6", "0.6 is outside [0, 0.5]"),
    ] {
        check(
            &format!("{s}{key} = {value}\n"),
            2,
            key.len() + 4,
            &[&format!("acquire.synthetic.{key}"), refused, needle],
        );
    }
    check(
        &format!("{s}period_cv = \"x\"\n"),
        2,
        13,
        &["acquire.synthetic.period_cv", "expected a number"],
    );
    check(
        &format!("{s}injection_channel = -1\n"),
        2,
        21,
        &["acquire.synthetic.injection_channel", "an output index"],
    );
    // What the config refused before the library's ranges were the only ones,
    // and the library allows: independent cycles, a period CV up to 0.5.
    let CardSettings::Synthetic(c) = ok(&format!(
        "{s}period_correlation_cycles = 0\nperiod_cv = 0.5\n"
    ))
    .acquire
    .card
    else {
        panic!("not synthetic");
    };
    assert_eq!(
        (c.generator.period_correlation_cycles, c.generator.period_cv),
        (0.0, 0.5)
    );
    let on = ok(&format!(
        "{s}py_units = 6\nlp_py_overlap_s = 0.05\namplitude_drift = 0.4\nnoise_drift = 0.4\n\
         mains_v = 0.1\nmains_hz = 60\nburst_drop_probability = 0.5\ninjection_channel = 1\n\
         publish_truth = false\n"
    ));
    let CardSettings::Synthetic(c) = on.acquire.card else {
        panic!("not synthetic");
    };
    let g = c.generator;
    assert_eq!(
        (
            g.py_units,
            g.lp_py_overlap_s,
            g.amplitude_drift,
            g.noise_drift
        ),
        (6, 0.05, 0.4, 0.4)
    );
    assert_eq!(
        (g.mains_v, g.mains_hz, g.burst_drop_probability),
        (0.1, 60.0, 0.5)
    );
    assert_eq!((c.injection_channel, c.publish_truth), (1, false));
    assert_eq!(g.sample_rate_hz, on.pipeline.sample_rate_hz);
}

fn default_synthetic() -> SyntheticSettings {
    match Settings::default().acquire.card {
        CardSettings::Synthetic(c) => c,
        CardSettings::PyloricModel(_) | CardSettings::Square(_) | CardSettings::Comedi(_) => {
            unreachable!("the default card is synthetic")
        }
    }
}

#[test]
fn synthetic_intervals_must_keep_the_burst_order() {
    // LP-PD = 0.9 T + 0.2 leaves no room for PD: points at the later key.
    check(
        "[acquire.synthetic]\nlp_pd_slope = 0.9\nlp_pd_offset_s = 0.2\n",
        3,
        18,
        &["acquire.synthetic.lp_pd_offset_s", "leaves no room for PD"],
    );
    // The case: it resolved, then failed when the card opened.
    check(
        "[acquire.synthetic]\nlp_pd_slope = 0.9\nlp_pd_offset_s = 0\n",
        3,
        18,
        &[
            "acquire.synthetic.lp_pd_offset_s",
            "PD-LP 0.040 s at T = 0.4 s",
        ],
    );
    // PY-PD above LP-PD: at the one key written.
    check(
        "[acquire.synthetic]\npy_pd_slope = 0.7\n",
        2,
        15,
        &["acquire.synthetic.py_pd_slope", "leaves no room for LP"],
    );
    // PY-PD below 30 ms at the shortest period.
    check(
        "[acquire.synthetic]\nmean_period_s = 0.4\npy_pd_offset_s = -0.1\n",
        3,
        18,
        &["acquire.synthetic.py_pd_offset_s", "leaves no room for PY"],
    );
}

#[test]
fn square_card_rules() {
    let s = "[acquire]\ncard = \"square\"\n[acquire.square]\n";
    check(
        &format!("{s}frequency_hz = 0\n"),
        4,
        16,
        &["acquire.square.frequency_hz", "0 is outside (0, 5000] Hz"],
    );
    check(
        &format!("{s}frequency_hz = 5001\n"),
        4,
        16,
        &["acquire.square.frequency_hz", "(0, 5000] Hz", "found 5001"],
    );
    // The Nyquist check also follows a later sample rate.
    check(
        &format!("{s}frequency_hz = 600\n[pipeline]\nsample_rate_hz = 1000\n"),
        6,
        18,
        &["acquire.square.frequency_hz", "(0, 500] Hz"],
    );
    ok(&format!("{s}frequency_hz = 5000\n"));
    check(
        &format!("{s}duty = 1\n"),
        4,
        8,
        &["acquire.square.duty", "(0, 1)", "found 1"],
    );
    check(
        &format!("{s}duty = 0\n"),
        4,
        8,
        &["acquire.square.duty", "(0, 1)"],
    );
    check(
        &format!("{s}high_v = 0.0\n"),
        4,
        10,
        &["acquire.square.high_v", "both levels are 0 V"],
    );
    // The key written is pointed at.
    check(
        &format!("{s}low_v = 1.0\n"),
        4,
        9,
        &["acquire.square.low_v", "both levels are 1 V"],
    );
    check(
        &format!("{s}low_v = nan\n"),
        4,
        9,
        &["acquire.square.low_v", "NaN is not finite"],
    );
    check(
        &format!("{s}output_channel = -2\n"),
        4,
        18,
        &["acquire.square.output_channel", "an output index"],
    );
    check(
        &format!("{s}wired_input = 0\n"),
        4,
        15,
        &["acquire.square.wired_input", "other than 0", "square wave"],
    );
    check(
        &format!("{s}wired_input = 2\n"),
        4,
        15,
        &["acquire.square.wired_input", "below 2", "found 2"],
    );
    // Too few channels for the default wired input: points at channels.
    check(
        &format!("[pipeline]\nchannels = [\"square\"]\n{s}"),
        2,
        12,
        &["acquire.square.wired_input", "below 1"],
    );
}

// ---------------------------------------------------------------- comedi card

#[test]
fn comedi_card_table_with_every_key() {
    let text = "[pipeline]\nchannels = [\"a\", \"b\", \"c\"]\n\
        [acquire.card]\nkind = \"comedi\"\ndevice = \"/dev/comedi1\"\n\
        library = \"/opt/comedi/lib/libcomedi.so.0\"\ntiming = \"software\"\n\
        output_range = 2\noutput_aref = \"diff\"\n\
        [[acquire.card.inputs]]\nchannel = 7\nrange = 3\naref = \"common\"\n\
        [[acquire.card.inputs]]\nchannel = 65535\nrange = 255\naref = \"diff\"\n\
        [[acquire.card.inputs]]\nchannel = 0\nrange = 0\naref = \"ground\"\n";
    let expected = CardSettings::Comedi(ComediSettings {
        device: "/dev/comedi1".into(),
        library: Some("/opt/comedi/lib/libcomedi.so.0".into()),
        timing: ComediTiming::Software,
        inputs: vec![
            ComediInput {
                channel: 7,
                range: 3,
                aref: AnalogReference::Common,
            },
            ComediInput {
                channel: 65535,
                range: 255,
                aref: AnalogReference::Diff,
            },
            ComediInput {
                channel: 0,
                range: 0,
                aref: AnalogReference::Ground,
            },
        ],
        output_range: 2,
        output_aref: AnalogReference::Diff,
    });
    assert_eq!(ok(text).acquire.card, expected);
    // The same as an inline table.
    let inline = "[pipeline]\nchannels = [\"a\", \"b\", \"c\"]\n[acquire]\n\
        card = { kind = \"comedi\", device = \"/dev/comedi1\", \
        library = \"/opt/comedi/lib/libcomedi.so.0\", timing = \"software\", \
        output_range = 2, output_aref = \"diff\", inputs = [\
        { channel = 7, range = 3, aref = \"common\" }, \
        { channel = 65535, range = 255, aref = \"diff\" }, \
        { channel = 0, range = 0, aref = \"ground\" }] }\n";
    assert_eq!(ok(inline).acquire.card, expected);
    assert_eq!(expected.kind(), "comedi");
    assert_eq!(ComediTiming::Software.name(), "software");
    assert_eq!(AnalogReference::Diff.name(), "diff");
}

#[test]
fn comedi_card_defaults() {
    let expected = CardSettings::Comedi(ComediSettings {
        device: "/dev/comedi0".into(),
        library: None,
        timing: ComediTiming::Hardware,
        inputs: default_inputs(2),
        output_range: 0,
        output_aref: AnalogReference::Ground,
    });
    for text in [
        "[acquire]\ncard = \"comedi\"\n",
        "[acquire.card]\nkind = \"comedi\"\n",
        "acquire.card = { kind = \"comedi\" }\n",
        "[acquire]\ncard.kind = \"comedi\"\n",
    ] {
        assert_eq!(ok(text).acquire.card, expected, "{text}");
    }
    // The default inputs follow pipeline.channels.
    let s =
        ok("[pipeline]\nchannels = [\"a\", \"b\", \"c\", \"d\"]\n[acquire]\ncard = \"comedi\"\n");
    let CardSettings::Comedi(c) = s.acquire.card else {
        unreachable!()
    };
    assert_eq!(c.inputs, default_inputs(4));
    // An entry's absent keys: channel = its position, range 0, ground.
    let s = ok("[acquire.card]\nkind = \"comedi\"\n\
        [[acquire.card.inputs]]\nrange = 1\n[[acquire.card.inputs]]\n");
    let CardSettings::Comedi(c) = s.acquire.card else {
        unreachable!()
    };
    assert_eq!(
        c.inputs,
        [
            ComediInput {
                channel: 0,
                range: 1,
                aref: AnalogReference::Ground
            },
            ComediInput {
                channel: 1,
                range: 0,
                aref: AnalogReference::Ground
            }
        ]
    );
    // The card changes nothing else.
    let mut s = ok("[acquire]\ncard = \"comedi\"\n");
    let d = Settings::default();
    s.acquire.card = d.acquire.card.clone();
    (s.file, s.text) = (d.file.clone(), d.text.clone());
    assert_eq!(s, d);
}

#[test]
fn comedi_library_is_relative_to_the_config_file() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("lab.toml");
    let library = |s: Settings| match s.acquire.card {
        CardSettings::Comedi(c) => c.library,
        other => panic!("not comedi: {other:?}"),
    };
    // Not checked to exist: the card backend opens it at run time.
    std::fs::write(
        &cfg,
        "[acquire.card]\nkind = \"comedi\"\nlibrary = \"lib/libcomedi.so.0\"\n",
    )
    .unwrap();
    assert_eq!(
        library(load(&cfg).unwrap()),
        Some(dir.path().join("lib/libcomedi.so.0"))
    );
    std::fs::write(
        &cfg,
        "[acquire.card]\nkind = \"comedi\"\nlibrary = \"/usr/lib/libcomedi.so.0\"\n",
    )
    .unwrap();
    assert_eq!(
        library(load(&cfg).unwrap()),
        Some("/usr/lib/libcomedi.so.0".into())
    );
    let text = "[acquire.card]\nkind = \"comedi\"\nlibrary = \"lib/libcomedi.so.0\"\n";
    assert_eq!(
        library(parse(text, "conf/lab.toml").unwrap()),
        Some("conf/lib/libcomedi.so.0".into())
    );
}

#[test]
fn string_card_forms_parse_as_before() {
    let synthetic = Settings::default().acquire.card;
    assert!(matches!(synthetic, CardSettings::Synthetic(_)));
    assert_eq!(synthetic.kind(), "synthetic");
    for text in [
        "[acquire]\ncard = \"synthetic\"\n",
        "[acquire.card]\nkind = \"synthetic\"\n",
        "acquire.card = { kind = \"synthetic\" }\n",
    ] {
        assert_eq!(ok(text).acquire.card, synthetic, "{text}");
    }
    // The simulated cards' parameters come from their sections in both forms.
    let a = ok("[acquire]\ncard = \"synthetic\"\n[acquire.synthetic]\nseed = 7\n");
    let b = ok("[acquire.card]\nkind = \"synthetic\"\n[acquire.synthetic]\nseed = 7\n");
    assert_eq!(a.acquire, b.acquire);
    assert!(matches!(
        a.acquire.card,
        CardSettings::Synthetic(SyntheticSettings {
            generator: SyntheticParams { seed: 7, .. },
            ..
        })
    ));
    let a = ok("[acquire]\ncard = \"square\"\n[acquire.square]\nfrequency_hz = 50\n");
    let b = ok("[acquire.card]\nkind = \"square\"\n[acquire.square]\nfrequency_hz = 50\n");
    assert_eq!(a.acquire, b.acquire);
    assert_eq!(a.acquire.card.kind(), "square");
    let table = LOOPBACK.replace("card = \"square\"\n", "card = { kind = \"square\" }\n");
    assert_ne!(table, LOOPBACK);
    assert_eq!(
        parse(&table, "t.toml").unwrap().acquire,
        parse(LOOPBACK, "t.toml").unwrap().acquire
    );
    // The square card's cross-checks hold in the table form too.
    check(
        "[pipeline]\nchannels = [\"square\"]\n[acquire.card]\nkind = \"square\"\n",
        2,
        12,
        &["acquire.square.wired_input", "below 1"],
    );
}

#[test]
fn comedi_card_errors() {
    let c = "[acquire.card]\nkind = \"comedi\"\n";
    // Unknown keys.
    check_exact(
        &format!("{c}devise = \"/dev/comedi0\"\n"),
        3,
        1,
        "unknown key `devise` in [acquire.card]; expected one of `kind`, `device`, `library`, \
         `timing`, `inputs`, `output_range`, `output_aref`",
    );
    check_exact(
        &format!("{c}[[acquire.card.inputs]]\nchannel = 0\n[[acquire.card.inputs]]\nchanel = 1\n"),
        6,
        1,
        "unknown key `chanel` in [acquire.card.inputs[1]]; expected one of `channel`, `range`, \
         `aref`",
    );
    // The kind.
    check_exact(
        "[acquire.card]\nkind = \"ni\"\n",
        2,
        8,
        "acquire.card.kind: expected one of \"synthetic\", \"pyloric-model\", \"square\", \"comedi\", found \"ni\"",
    );
    check_exact(
        "[acquire]\ncard = \"Comedi\"\n",
        2,
        8,
        "acquire.card: expected one of \"synthetic\", \"pyloric-model\", \"square\", \"comedi\", found \"Comedi\"",
    );
    check_exact(
        "[acquire.card]\ndevice = \"/dev/comedi1\"\n",
        1,
        1,
        "acquire.card.kind: expected kind = \"synthetic\", \"pyloric-model\", \"square\" or \
         \"comedi\" in [acquire.card], found no kind key",
    );
    check_exact(
        "[acquire.card]\nkind = 1\n",
        2,
        8,
        "acquire.card.kind: invalid type: integer `1`, expected a string",
    );
    check_exact(
        "[acquire]\ncard = 3\n",
        2,
        8,
        "acquire.card: invalid type: integer `3`, expected a card name or an [acquire.card] table",
    );
    check_exact(
        "[[acquire.card]]\nkind = \"comedi\"\n",
        1,
        1,
        "acquire.card: invalid type: sequence, expected a card name or an [acquire.card] table",
    );
    // Choices.
    check_exact(
        &format!("{c}timing = \"soft\"\n"),
        3,
        10,
        "acquire.card.timing: expected one of \"hardware\", \"software\", found \"soft\"",
    );
    check_exact(
        &format!("{c}[[acquire.card.inputs]]\n[[acquire.card.inputs]]\naref = \"differential\"\n"),
        5,
        8,
        "acquire.card.inputs[1].aref: expected one of \"ground\", \"common\", \"diff\", found \
         \"differential\"",
    );
    check_exact(
        &format!("{c}output_aref = \"gnd\"\n"),
        3,
        15,
        "acquire.card.output_aref: expected one of \"ground\", \"common\", \"diff\", found \"gnd\"",
    );
    // Strings.
    check_exact(
        &format!("{c}device = \"\"\n"),
        3,
        10,
        "acquire.card.device: expected a non-empty device path, found \"\"",
    );
    check_exact(
        &format!("{c}library = \" \"\n"),
        3,
        11,
        "acquire.card.library: expected a non-empty library path (or no library key: the \
         default comedilib), found \" \"",
    );
    // Numbers.
    check_exact(
        &format!("{c}[[acquire.card.inputs]]\nchannel = 65536\n[[acquire.card.inputs]]\n"),
        4,
        11,
        "acquire.card.inputs[0].channel: expected a channel number in 0..=65535, found 65536",
    );
    check_exact(
        &format!("{c}[[acquire.card.inputs]]\n[[acquire.card.inputs]]\nchannel = -1\n"),
        5,
        11,
        "acquire.card.inputs[1].channel: expected a channel number in 0..=65535, found -1",
    );
    check_exact(
        &format!("{c}[[acquire.card.inputs]]\nrange = 256\n[[acquire.card.inputs]]\n"),
        4,
        9,
        "acquire.card.inputs[0].range: expected a range index in 0..=255, found 256",
    );
    check_exact(
        &format!("{c}output_range = -1\n"),
        3,
        16,
        "acquire.card.output_range: expected a range index in 0..=255, found -1",
    );
    // Shapes.
    check_exact(
        &format!("{c}inputs = 1\n"),
        3,
        10,
        "acquire.card.inputs: invalid type: integer `1`, expected an array of tables",
    );
    check_exact(
        &format!("{c}inputs = [0, 1]\n"),
        3,
        11,
        "acquire.card.inputs[0]: invalid type: integer `0`, expected a table",
    );
}

#[test]
fn comedi_inputs_must_match_the_pipeline_channels() {
    let c = "[acquire.card]\nkind = \"comedi\"\n";
    check_exact(
        &format!("{c}[[acquire.card.inputs]]\nchannel = 0\n"),
        3,
        1,
        "acquire.card.inputs: expected one [[acquire.card.inputs]] entry per pipeline.channels \
         entry (2), found 1 entry",
    );
    check_exact(
        &format!("[pipeline]\nchannels = [\"a\"]\n{c}inputs = [{{}}, {{}}]\n"),
        5,
        10,
        "acquire.card.inputs: expected one [[acquire.card.inputs]] entry per pipeline.channels \
         entry (1), found 2 entries",
    );
    // pipeline.channels written later: it is pointed at.
    check_exact(
        &format!("{c}inputs = []\n[pipeline]\nchannels = [\"a\", \"b\"]\n"),
        5,
        12,
        "acquire.card.inputs: expected one [[acquire.card.inputs]] entry per pipeline.channels \
         entry (2), found 0 entries",
    );
}

#[test]
fn comedi_keys_and_sections_for_another_card_are_errors() {
    check_exact(
        "[acquire.card]\nkind = \"synthetic\"\ndevice = \"/dev/comedi0\"\n",
        3,
        10,
        "acquire.card.device: allowed only with kind = \"comedi\", but acquire.card.kind is \
         \"synthetic\"; expected no device key (remove it or set kind = \"comedi\")",
    );
    // The first such key in the file is pointed at.
    check_exact(
        "[acquire.card]\nkind = \"square\"\noutput_aref = \"ground\"\ntiming = \"hardware\"\n",
        3,
        15,
        "acquire.card.output_aref: allowed only with kind = \"comedi\", but acquire.card.kind \
         is \"square\"; expected no output_aref key (remove it or set kind = \"comedi\")",
    );
    check_exact(
        "[acquire.card]\nkind = \"synthetic\"\n[[acquire.card.inputs]]\nchannel = 0\n",
        3,
        1,
        "acquire.card.inputs: allowed only with kind = \"comedi\", but acquire.card.kind is \
         \"synthetic\"; expected no inputs key (remove it or set kind = \"comedi\")",
    );
    check_exact(
        "[acquire.card]\nkind = \"comedi\"\n\n[acquire.square]\nduty = 0.5\n",
        4,
        1,
        "acquire.square: this section only applies when acquire.card.kind = \"square\", but \
         acquire.card.kind is \"comedi\"; expected no [acquire.square] section (remove it or \
         set acquire.card.kind = \"square\")",
    );
    check_exact(
        "[acquire]\ncard = \"comedi\"\n[acquire.synthetic]\nseed = 1\n",
        3,
        1,
        "acquire.synthetic: this section only applies when acquire.card = \"synthetic\", but \
         acquire.card is \"comedi\"; expected no [acquire.synthetic] section (remove it or set \
         acquire.card = \"synthetic\")",
    );
    // The simulated cards exclude each other in the table form as before.
    check_exact(
        "[acquire.card]\nkind = \"square\"\n[acquire.synthetic]\n",
        3,
        1,
        "acquire.synthetic: this section only applies when acquire.card.kind = \"synthetic\", \
         but acquire.card.kind is \"square\"; expected no [acquire.synthetic] section (remove \
         it or set acquire.card.kind = \"synthetic\")",
    );
}

// ---------------------------------------------------------------- window

#[test]
fn window_rules() {
    check(
        "[window]\ncalibration_s = -1\n",
        2,
        17,
        &["window.calibration_s", ">= 0"],
    );
    check(
        "[window]\ncalibration_s = 0\n",
        2,
        17,
        &["window.calibration_s", "at least one sample", "found 0"],
    );
    check(
        "[window]\ncalibration_s = 0.00004\n",
        2,
        17,
        &[
            "window.calibration_s",
            "at least one sample (1 / pipeline.sample_rate_hz = 0.0001 s)",
        ],
    );
    assert_eq!(
        ok("[window]\ncalibration_s = 0.00005\n")
            .window
            .front_end
            .calibration_samples,
        1
    );
    check(
        "[window]\nwindow_samples = 1\n",
        2,
        18,
        &["window.window_samples", "at least 2 samples", "found 1"],
    );
    check(
        "[window]\nwindow_samples = 513\n",
        2,
        18,
        &[
            "window.window_samples",
            "at most 512 (the window payload's size)",
        ],
    );
    check(
        "[window]\nhop_samples = 0\n",
        2,
        15,
        &["window.hop_samples", "at least 1 sample", "found 0"],
    );
    check(
        "[window]\nwait = \"poll\"\n",
        2,
        8,
        &[
            "window.wait",
            "one of \"event\", \"spin\"",
            "found \"poll\"",
        ],
    );
    check(
        "[window]\nwindow_channel = 2\n",
        2,
        18,
        &[
            "window.window_channel",
            "below 2",
            "pipeline.channels has 2 entries",
        ],
    );
}

#[test]
fn hop_longer_than_window_points_at_the_later_key() {
    check(
        "[window]\nwindow_samples = 100\nhop_samples = 101\n",
        3,
        15,
        &[
            "window.hop_samples",
            "at most window_samples = 100",
            "found 101",
        ],
    );
    check(
        "[window]\nhop_samples = 101\nwindow_samples = 100\n",
        3,
        18,
        &[
            "window.window_samples",
            "a hop of 101 samples",
            "at most window_samples = 100",
        ],
    );
    // Against the default hop (100).
    check(
        "[window]\nwindow_samples = 50\n",
        2,
        18,
        &[
            "window.window_samples",
            "a hop of 100 samples",
            "at most window_samples = 50",
        ],
    );
    ok("[window]\nwindow_samples = 100\nhop_samples = 100\n");
}

#[test]
fn channel_index_versus_channel_list_points_at_the_later_key() {
    check(
        "[window]\nwindow_channel = 1\n[pipeline]\nchannels = [\"only\"]\n",
        4,
        12,
        &["window.window_channel", "below 1"],
    );
}

// ---------------------------------------------------------------- classify

#[test]
fn classify_rules() {
    check(
        "[classify]\nmethod = \"kmeans\"\n",
        2,
        10,
        &[
            "classify.model",
            "method \"kmeans\" needs a model file",
            "hybrot train --classifier kmeans",
        ],
    );
    check(
        "[classify]\nmethod = \"mlp\"\nmodel = \"no/such/model.json\"\n",
        3,
        9,
        &[
            "classify.model",
            "expected an existing model file",
            "\"no/such/model.json\"",
        ],
    );
    check(
        "[classify]\nmethod = \"svm\"\n",
        2,
        10,
        &[
            "classify.method",
            "expected \"threshold\", \"kmeans\", \"mlp\" or \"spikes\"",
            "found \"svm\"",
        ],
    );
    check(
        "[classify]\nwait = \"x\"\n",
        2,
        8,
        &["classify.wait", "\"event\", \"spin\""],
    );
    let t = "[classify.threshold]\n";
    check(
        &format!("{t}threshold_lp = 0\n"),
        2,
        16,
        &["classify.threshold.threshold_lp", "> 0", "found 0"],
    );
    check(
        &format!("{t}lp_resistance_samples = 0\n"),
        2,
        25,
        &[
            "classify.threshold.lp_resistance_samples",
            "at least 1 sample",
            "found 0",
        ],
    );
    check(
        &format!("{t}threshold_pd = -inf\n"),
        2,
        16,
        &["classify.threshold.threshold_pd", "a number"],
    );
    check(
        &format!("{t}threshold_lp = \"automatic\"\n"),
        2,
        16,
        &[
            "classify.threshold.threshold_lp",
            "\"auto\" or a number (z-units)",
            "found \"automatic\"",
        ],
    );
    check(
        &format!("{t}threshold_pd = true\n"),
        2,
        16,
        &["classify.threshold.threshold_pd", "a number or \"auto\""],
    );
    check(
        &format!("{t}calibration_s = 0.5\n"),
        2,
        17,
        &["classify.threshold.calibration_s", "1..=600", "found 0.5"],
    );
    check(
        &format!("{t}extracellular_channel = 2\n"),
        2,
        25,
        &["classify.threshold.extracellular_channel", "below 2"],
    );
    check(
        &format!("{t}intracellular_channel = 5\n"),
        2,
        25,
        &["classify.threshold.intracellular_channel", "below 2"],
    );
    check(
        &format!("{t}intracellular_channel = 0\n"),
        2,
        25,
        &[
            "classify.threshold.intracellular_channel",
            "different from",
            "extracellular_channel",
        ],
    );
    check(
        &format!("{t}intracellular_channel = 0\nextracellular_channel = 0\n"),
        3,
        25,
        &["classify.threshold.intracellular_channel", "different from"],
    );
}

// ---------------------------------------------------------------- fsm

#[test]
fn fsm_rules() {
    check(
        "[fsm]\nnum_checks_normal = -1\n",
        2,
        21,
        &["fsm.num_checks_normal", "a non-negative integer"],
    );
    check(
        "[fsm]\nnum_checks_jump = 4294967296\n",
        2,
        19,
        &["fsm.num_checks_jump", "a non-negative integer"],
    );
    check("[fsm]\nwait = \"no\"\n", 2, 8, &["fsm.wait", "\"event\""]);
}

// ---------------------------------------------------------------- control

#[test]
fn control_rules() {
    check(
        "[control]\npolicy = \"pid\"\n",
        2,
        10,
        &[
            "control.policy",
            "\"none\", \"burst-triggered\", \"passthrough\"",
            "found \"pid\"",
        ],
    );
    check(
        "[control]\nheartbeat_ms = 9\n",
        2,
        16,
        &["control.heartbeat_ms", "10..=10000", "found 9"],
    );
    check(
        "[control]\nwait = \"x\"\n",
        2,
        8,
        &["control.wait", "\"spin\""],
    );
    let b = "[control]\npolicy = \"burst-triggered\"\n[control.burst_triggered]\n";
    check(
        &format!("{b}neuron = \"pd\"\n"),
        4,
        10,
        &[
            "control.burst_triggered.neuron",
            "\"LP\", \"PY\", \"PD\"",
            "found \"pd\"",
        ],
    );
    // A label that is no neuron is not a choice either.
    check(
        &format!("{b}neuron = \"noise\"\n"),
        4,
        10,
        &[
            "control.burst_triggered.neuron",
            "one of \"LP\", \"PY\", \"PD\"",
            "found \"noise\"",
        ],
    );
    check(
        &format!("{b}current_na = nan\n"),
        4,
        14,
        &["control.burst_triggered.current_na", "a finite number"],
    );
    check(
        &format!("{b}duration_ms = 0\n"),
        4,
        15,
        &["control.burst_triggered.duration_ms", "> 0"],
    );
    check(
        &format!("{b}delay_ms = -1\n"),
        4,
        12,
        &["control.burst_triggered.delay_ms", ">= 0"],
    );
    check(
        "[control]\npolicy = \"passthrough\"\npassthrough = { input_channel = 2 }\n",
        3,
        33,
        &["control.passthrough.input_channel", "below 2"],
    );
}

#[test]
fn control_robot_keys() {
    let s = ok(
        "[control.robot]\nenabled = false\nrate_hz = 250\ncalibration_cycles = 3\n\
                label_rotation = \"backward\"\nhip_frequency_hz = 1.5\nhip_amplitude_deg = 45\n\
                knees_amplitude_deg = -45\nphase_knee1_deg = 90\nphase_knee2_deg = 0\n",
    );
    let r = s.control.robot;
    assert!(!r.enabled);
    assert_eq!((r.rate_hz, r.step_period_ns()), (250.0, 4_000_000));
    assert_eq!(r.calibration_cycles, 3);
    assert_eq!(r.label_rotation, LabelRotation::Backward);
    assert_eq!(r.label_rotation.name(), "backward");
    assert_eq!(r.gait.hip_frequency_hz, 1.5);
    // ±45° and ±90° land exactly on the genome's bounds, never an ulp beyond.
    assert_eq!(r.gait.hip_amplitude_rad, std::f64::consts::FRAC_PI_4);
    assert_eq!(r.gait.knees_amplitude_rad, -std::f64::consts::FRAC_PI_4);
    assert_eq!(r.gait.phase_knee1_rad, std::f64::consts::FRAC_PI_2);
    assert_eq!(r.gait.phase_knee2_rad, 0.0);
    let forward = ok("[control]\nrobot = { label_rotation = \"forward\" }\n");
    assert_eq!(forward.control.robot.label_rotation, LabelRotation::Forward);
    // The robot does not depend on the injection policy.
    let pass = ok("[control]\npolicy = \"passthrough\"\n[control.robot]\nrate_hz = 50\n");
    assert_eq!(pass.control.robot.rate_hz, 50.0);
}

#[test]
fn control_robot_rules() {
    let r = "[control.robot]\n";
    check(
        &format!("{r}rate_hz = 0\n"),
        2,
        11,
        &["control.robot.rate_hz", "[1, 1000] (Hz)", "found 0"],
    );
    check(
        &format!("{r}rate_hz = 1000.5\n"),
        2,
        11,
        &["control.robot.rate_hz", "found 1000.5"],
    );
    check(
        &format!("{r}calibration_cycles = 0\n"),
        2,
        22,
        &["control.robot.calibration_cycles", "1..=10000", "found 0"],
    );
    check(
        &format!("{r}calibration_cycles = 2.5\n"),
        2,
        22,
        &["control.robot.calibration_cycles", "expected an integer"],
    );
    check(
        &format!("{r}label_rotation = \"left\"\n"),
        2,
        18,
        &[
            "control.robot.label_rotation",
            "\"none\", \"forward\", \"backward\"",
            "found \"left\"",
        ],
    );
    check(
        &format!("{r}hip_frequency_hz = 2.1\n"),
        2,
        20,
        &[
            "control.robot.hip_frequency_hz",
            "2.1 Hz is outside [0, 2] Hz",
            "found 2.1",
        ],
    );
    check(
        &format!("{r}hip_amplitude_deg = -1\n"),
        2,
        21,
        &[
            "control.robot.hip_amplitude_deg",
            "-1° is outside [0°, 45°]",
            "found -1",
        ],
    );
    check(
        &format!("{r}knees_amplitude_deg = 46\n"),
        2,
        23,
        &[
            "control.robot.knees_amplitude_deg",
            "46° is outside [-45°, 45°]",
        ],
    );
    check(
        &format!("{r}phase_knee1_deg = -90.5\n"),
        2,
        19,
        &[
            "control.robot.phase_knee1_deg",
            "-90.5° is outside [-90°, 90°]",
        ],
    );
    check(
        &format!("{r}phase_knee2_deg = nan\n"),
        2,
        19,
        &["control.robot.phase_knee2_deg", "found nan"],
    );
    check(
        &format!("{r}enabled = 1\n"),
        2,
        11,
        &["control.robot.enabled", "expected a boolean"],
    );
    check(
        &format!("\n{r}hip_amplitude_rad = 0.2\n"),
        3,
        1,
        &[
            "unknown key `hip_amplitude_rad` in [control.robot]",
            "`hip_amplitude_deg`",
        ],
    );
}

#[test]
fn policy_section_for_another_policy_is_an_error() {
    check(
        "[control]\npolicy = \"passthrough\"\n[control.burst_triggered]\n",
        3,
        1,
        &[
            "control.burst_triggered",
            "only applies when control.policy = \"burst-triggered\"",
            "is \"passthrough\"",
        ],
    );
    check(
        "[control.passthrough]\ninput_channel = 0\n",
        1,
        1,
        &["control.passthrough", "is \"none\""],
    );
}

#[test]
fn robot_rescue_defaults_and_keys() {
    let deg = std::f64::consts::PI / 180.0;
    let s = ok("[control]\npolicy = \"robot-rescue\"\n");
    assert_eq!(
        s.control.policy,
        Policy::RobotRescue(RescueParams::default())
    );
    let Policy::RobotRescue(d) = s.control.policy else {
        unreachable!()
    };
    assert!((d.threshold_rad - 20.0 * deg).abs() < 1e-15);
    assert_eq!(
        (d.current_na, d.duration_ns, d.refractory_ns),
        (-2.0, 200_000_000, 1_000_000_000)
    );
    let s = ok(
        "[control]\npolicy = \"robot-rescue\"\n[control.robot_rescue]\n\
                threshold_deg = 30\ncurrent_na = -8\nduration_ms = 50\nrefractory_ms = 50\n",
    );
    let Policy::RobotRescue(r) = s.control.policy else {
        panic!("{:?}", s.control.policy)
    };
    assert!((r.threshold_rad - 30.0 * deg).abs() < 1e-15);
    // Above inject.max_current_na is allowed here: inject clamps it.
    assert_eq!(
        (r.current_na, r.duration_ns, r.refractory_ns),
        (-8.0, 50_000_000, 50_000_000)
    );
}

#[test]
fn robot_rescue_rules() {
    let p = "[control]\npolicy = \"robot-rescue\"\n[control.robot_rescue]\n";
    for (line, column, needles) in [
        (
            "threshold_deg = 0",
            17,
            &["control.robot_rescue.threshold_deg", "(0°, 45°)", "found 0"],
        ),
        (
            "threshold_deg = 45",
            17,
            &[
                "control.robot_rescue.threshold_deg",
                "45° is the fall",
                "found 45",
            ],
        ),
        (
            "current_na = 0",
            14,
            &["control.robot_rescue.current_na", "< 0", "found 0"],
        ),
        (
            "current_na = 2",
            14,
            &[
                "control.robot_rescue.current_na",
                "hyperpolarising",
                "found 2",
            ],
        ),
        (
            "current_na = nan",
            14,
            &["control.robot_rescue.current_na", "a number", "found nan"],
        ),
        (
            "duration_ms = 0",
            15,
            &["control.robot_rescue.duration_ms", "> 0", "found 0"],
        ),
        (
            "duration_ms = inf",
            15,
            &["control.robot_rescue.duration_ms", "a number", "found inf"],
        ),
        (
            "refractory_ms = -1",
            17,
            &[
                "control.robot_rescue.refractory_ms",
                "shorter than the pulse's duration (200 ms)",
                "found -1",
            ],
        ),
    ] {
        check(&format!("{p}{line}\n"), 4, column, needles);
    }
    // Refractory shorter than the pulse: at the later of the two keys, or the one
    // given when the other is the default (duration 200 ms).
    check(
        &format!("{p}refractory_ms = 100\n"),
        4,
        17,
        &[
            "control.robot_rescue.refractory_ms",
            "100 ms is shorter than the pulse's duration (200 ms)",
            "found 100",
        ],
    );
    check(
        &format!("{p}refractory_ms = 500\nduration_ms = 600\n"),
        5,
        15,
        &[
            "control.robot_rescue.duration_ms",
            "500 ms is shorter than the pulse's duration (600 ms)",
            "found 600",
        ],
    );
    check(
        &format!("{p}trheshold_deg = 10\n"),
        4,
        1,
        &["unknown key `trheshold_deg` in [control.robot_rescue]"],
    );
    // The section only applies with the policy.
    check(
        "[control]\npolicy = \"burst-triggered\"\n[control.robot_rescue]\nthreshold_deg = 10\n",
        3,
        1,
        &[
            "control.robot_rescue",
            "only applies when control.policy = \"robot-rescue\"",
            "is \"burst-triggered\"",
        ],
    );
    check(
        "[control.robot_rescue]\n",
        1,
        1,
        &["control.robot_rescue", "is \"none\""],
    );
    // It acts on the robot's angle: no robot, no policy.
    check(
        "[control]\npolicy = \"robot-rescue\"\n[control.robot]\nenabled = false\n",
        2,
        10,
        &[
            "control.robot.enabled",
            "needs the robot",
            "expected control.robot.enabled = true, found false",
        ],
    );
    // Its pulses feed inject's watchdog like any command; heartbeats as always.
    check(
        "[control]\npolicy = \"robot-rescue\"\nheartbeat_ms = 600\n",
        3,
        16,
        &["inject.watchdog_ms", "heartbeat_ms = 600"],
    );
}

// ---------------------------------------------------------------- inject

#[test]
fn inject_rules() {
    check(
        "[inject]\noutput_channel = -1\n",
        2,
        18,
        &["inject.output_channel", "an output index"],
    );
    check(
        "[inject]\namplifier_na_per_volt = 0\n",
        2,
        25,
        &["inject.amplifier_na_per_volt", "> 0"],
    );
    check(
        "[inject]\nmax_current_na = -5\n",
        2,
        18,
        &["inject.max_current_na", "(0, 20]", "found -5"],
    );
    // Hard ceilings: above them no file is accepted.
    check(
        "[inject]\nmax_current_na = 20.5\n",
        2,
        18,
        &[
            "inject.max_current_na",
            "20.5 nA is outside (0, 20] nA (Hybrot's hard ceiling); found 20.5",
        ],
    );
    ok("[inject]\nmax_current_na = 20\n");
    check(
        "[inject]\nmax_pulse_ms = 0\n",
        2,
        16,
        &["inject.max_pulse_ms", "(0, 10000]"],
    );
    check(
        "[inject]\nmax_pulse_ms = 10001\n",
        2,
        16,
        &[
            "inject.max_pulse_ms",
            "10001 ms is outside (0, 10000] ms (Hybrot's hard ceiling); found 10001",
        ],
    );
    check(
        "[inject]\nwatchdog_ms = 5000.5\n",
        2,
        15,
        &[
            "inject.watchdog_ms",
            "5000.5 ms is outside (0, 5000] ms (Hybrot's hard ceiling); found 5000.5",
        ],
    );
    check(
        "[inject]\nmax_duty = 1.5\n",
        2,
        12,
        &["inject.max_duty", "1.5 is outside (0, 1]", "found 1.5"],
    );
    check(
        "[inject]\nmax_duty = 0\n",
        2,
        12,
        &["inject.max_duty", "(0, 1]"],
    );
    check(
        "[inject]\nwatchdog_ms = 0\n",
        2,
        15,
        &["inject.watchdog_ms", "(0, 5000]"],
    );
    check(
        "[inject]\nwait = \"busy\"\n",
        2,
        8,
        &["inject.wait", "\"event\", \"spin\""],
    );
}

#[test]
fn watchdog_must_exceed_heartbeat_unless_passthrough() {
    check(
        "[inject]\nwatchdog_ms = 100\n",
        2,
        15,
        &[
            "inject.watchdog_ms",
            "more than control.heartbeat_ms = 100",
            "found 100",
        ],
    );
    // The later key is pointed at: here the heartbeat.
    check(
        "[inject]\nwatchdog_ms = 400\n[control]\nheartbeat_ms = 400\n",
        4,
        16,
        &["inject.watchdog_ms", "more than control.heartbeat_ms = 400"],
    );
    check(
        "[control]\npolicy = \"burst-triggered\"\nheartbeat_ms = 1000\n",
        3,
        16,
        &["inject.watchdog_ms", "heartbeat_ms = 1000"],
    );
    // Passthrough streams samples and needs no heartbeat margin.
    ok("[control]\npolicy = \"passthrough\"\n[inject]\nwatchdog_ms = 50\n");
}

// ---------------------------------------------------------------- record

#[test]
fn record_rules() {
    check(
        "[record]\nchunk_duration_ms = 9\n",
        2,
        21,
        &["record.chunk_duration_ms", "10..=1000", "found 9"],
    );
    check(
        "[record]\nchunk_duration_ms = 1001\n",
        2,
        21,
        &["record.chunk_duration_ms", "10..=1000"],
    );
    check(
        "[record]\ncompression = \"lz4\"\n",
        2,
        15,
        &[
            "record.compression",
            "one of \"zstd\", \"none\"",
            "found \"lz4\"",
        ],
    );
    check(
        "[acquire]\nconverter_bits = 30\n",
        2,
        18,
        &["acquire.converter_bits", "8..=24"],
    );
    check(
        "[acquire]\nconverter_range_v = -1\n",
        2,
        21,
        &["acquire.converter_range_v", "(0, 1000]"],
    );
    check(
        "[record]\nsample_encoding = \"protobuf\"\n",
        2,
        19,
        &[
            "record.sample_encoding",
            "one of \"codes\", \"cdr\", \"json\"",
            "found \"protobuf\"",
        ],
    );
    check(
        "[record]\nsegment_mb = 0.05\n",
        2,
        14,
        &["record.segment_mb", "[0.1, 1000000] (MB", "found 0.05"],
    );
    check(
        "[record]\nsegment_minutes = 1441\n",
        2,
        19,
        &["record.segment_minutes", "[0.05, 1440]", "found 1441"],
    );
    check(
        "[record]\nsegment_minutes = \"1h\"\n",
        2,
        19,
        &["record.segment_minutes", "string \"1h\", expected a number"],
    );
    let s = ok("[record]\nsegment_mb = 512\nsegment_minutes = 60\n");
    assert_eq!(
        s.record.segments,
        SegmentLimits {
            max_bytes: Some(512_000_000),
            max_ns: Some(3_600_000_000_000),
        }
    );
    // Either limit ends a segment; neither set, none does.
    let both = s.record.segments;
    assert!(!both.full(511_999_999, 0, 3_599_999_999_999));
    assert!(both.full(512_000_000, 0, 1));
    assert!(both.full(0, 10, 3_600_000_000_010));
    assert!(!SegmentLimits::default().full(u64::MAX, 0, u64::MAX));
}

#[test]
fn robot_keys() {
    let s = ok(
        "[robot]\nkind = \"sim\"\nrespawn = \"both\"\npid_rescue = true\nseed = 7\n\
                publish_hz = 50\ncpu = 0\n",
    );
    assert_eq!(
        s.robot,
        RobotSettings {
            kind: RobotKind::Sim,
            respawn: Respawn::Both,
            pid_rescue: true,
            publish_hz: 50.0,
            seed: 7,
            cpu: Some(0)
        }
    );
    assert_eq!(s.robot.publish_period_ns(), 20_000_000);
    let u = ok(
        "[robot]\nkind = \"udp\"\n[robot.udp]\naddress = \"192.168.4.1:4210\"\n\
                listen_port = 4211\n",
    );
    assert_eq!(
        u.robot.kind,
        RobotKind::Udp(RobotUdp {
            host: "192.168.4.1".into(),
            port: 4210,
            listen_port: 4211
        })
    );
    assert_eq!(u.robot.kind.name(), "udp");
    let host = ok(
        "[robot]\nkind = \"udp\"\nudp = { address = \"neurobip.local\", port = 9, \
                   listen_port = 10 }\n",
    );
    assert_eq!(
        host.robot.kind,
        RobotKind::Udp(RobotUdp {
            host: "neurobip.local".into(),
            port: 9,
            listen_port: 10
        })
    );
    let named =
        ok("[robot]\nkind = \"udp\"\n[robot.udp]\naddress = \"bip.local:77\"\nlisten_port = 6\n");
    assert!(
        matches!(named.robot.kind, RobotKind::Udp(RobotUdp { ref host, port: 77, .. }) if host == "bip.local")
    );
    let v6 = ok("[robot]\nkind = \"udp\"\n[robot.udp]\naddress = \"[::1]:5\"\nlisten_port = 6\n");
    assert!(
        matches!(v6.robot.kind, RobotKind::Udp(RobotUdp { ref host, port: 5, .. }) if host == "::1")
    );
}

#[test]
fn robot_rules() {
    check(
        "[robot]\nkind = \"wheels\"\n",
        2,
        8,
        &[
            "robot.kind",
            "one of \"none\", \"sim\", \"udp\"",
            "found \"wheels\"",
        ],
    );
    check(
        "[robot]\nkind = \"sim\"\nrespawn = \"never\"\n",
        3,
        11,
        &["robot.respawn", "one of \"each\", \"both\""],
    );
    check(
        "[robot]\nkind = \"sim\"\npublish_hz = 49\n",
        3,
        14,
        &["robot.publish_hz", "[50, 1000] (Hz)", "found 49"],
    );
    check(
        "[robot]\nkind = \"sim\"\npublish_hz = 1001\n",
        3,
        14,
        &["robot.publish_hz", "found 1001"],
    );
    check(
        "[robot]\nkind = \"sim\"\npid_rescue = 1\n",
        3,
        14,
        &["robot.pid_rescue", "boolean"],
    );
    check(
        "[robot]\nkind = \"sim\"\nseed = -1\n",
        3,
        8,
        &["robot.seed", "non-negative integer"],
    );
    check("[robot]\ncpu = 1024\n", 2, 7, &["robot.cpu", "0..=1023"]);
    check(
        "[robot]\nkinds = \"sim\"\n",
        2,
        1,
        &["unknown key `kinds` in [robot]"],
    );
    // Simulation keys for another kind, a [robot.udp] for another kind.
    check(
        "[robot]\nkind = \"udp\"\nrespawn = \"both\"\n",
        3,
        11,
        &[
            "robot.respawn",
            "only when robot.kind = \"sim\"",
            "is \"udp\"",
        ],
    );
    check(
        "[robot]\npid_rescue = true\n",
        2,
        14,
        &["robot.pid_rescue", "is \"none\""],
    );
    check(
        "[robot]\nkind = \"sim\"\n[robot.udp]\nlisten_port = 4\n",
        3,
        1,
        &["robot.udp", "only applies when robot.kind = \"udp\""],
    );
    // The simulation walks on the control stage's joints.
    check(
        "[control.robot]\nenabled = false\n[robot]\nkind = \"sim\"\n",
        4,
        8,
        &["robot.kind", "control.robot.enabled"],
    );
    check(
        "[control]\npolicy = \"passthrough\"\n[robot]\nkind = \"udp\"\n",
        4,
        8,
        &["robot.kind", "passthrough"],
    );
    check(
        "[robot]\nkind = \"udp\"\n[control]\npolicy = \"passthrough\"\n",
        4,
        10,
        &["robot.kind", "passthrough"],
    );
    // The UDP link's addresses.
    check(
        "[robot]\nkind = \"udp\"\n",
        2,
        8,
        &["robot.udp", "needs a [robot.udp] section"],
    );
    check(
        "[robot]\nkind = \"udp\"\n[robot.udp]\nlisten_port = 4\n",
        3,
        1,
        &["robot.udp.address", "missing"],
    );
    check(
        "[robot]\nkind = \"udp\"\n[robot.udp]\naddress = \"10.0.0.2\"\nlisten_port = 4\n",
        4,
        11,
        &["robot.udp.address", "names no port"],
    );
    check(
        "[robot]\nkind = \"udp\"\n[robot.udp]\naddress = \"10.0.0.2:9\"\nport = 9\nlisten_port = 4\n",
        5,
        8,
        &["robot.udp.port", "already names port 9"],
    );
    check(
        "[robot]\nkind = \"udp\"\n[robot.udp]\naddress = \"10.0.0.2:0\"\nlisten_port = 4\n",
        4,
        11,
        &["robot.udp.address", "a port in 1..=65535"],
    );
    check(
        "[robot]\nkind = \"udp\"\n[robot.udp]\naddress = \"a b\"\nport = 1\nlisten_port = 4\n",
        4,
        11,
        &["robot.udp.address", "found \"a b\""],
    );
    check(
        "[robot]\nkind = \"udp\"\n[robot.udp]\naddress = \"h\"\nport = 70000\nlisten_port = 4\n",
        5,
        8,
        &["robot.udp.port", "1..=65535", "found 70000"],
    );
    check(
        "[robot]\nkind = \"udp\"\n[robot.udp]\naddress = \"h:1\"\n",
        3,
        1,
        &["robot.udp.listen_port", "missing"],
    );
    check(
        "[robot]\nkind = \"udp\"\n[robot.udp]\naddress = \"h:1\"\nlisten_port = 0\n",
        5,
        15,
        &["robot.udp.listen_port", "1..=65535"],
    );
}

// ---------------------------------------------------------------- positions

#[test]
fn columns_count_characters_and_crlf_works() {
    // "µ" is two bytes but one column.
    check(
        "# µµ\r\n[inject]\r\n  max_duty = 2 # µ\r\n",
        3,
        14,
        &["inject.max_duty"],
    );
    check(
        "[inject] # µµµ\nmax_duty = 2\n",
        2,
        12,
        &["inject.max_duty"],
    );
}

#[test]
fn error_in_sim_toml_names_the_line_of_the_shipped_file() {
    let text = SIM.replace("max_duty = 0.5", "max_duty = 1.5");
    let e = parse(&text, "config/sim.toml").unwrap_err();
    let line = SIM.lines().position(|l| l.starts_with("max_duty")).unwrap() + 1;
    assert_eq!(
        e.to_string(),
        format!(
            "config/sim.toml:{line}:12: inject.max_duty: refused by the safety limits: 1.5 is outside (0, 1]; found 1.5"
        )
    );
}

#[test]
fn model_paths_are_relative_to_the_config_file() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("models")).unwrap();
    std::fs::write(dir.path().join("models/sorter.json"), "{}").unwrap();
    let cfg = dir.path().join("lab.toml");
    std::fs::write(
        &cfg,
        "[classify]\nmethod = \"mlp\"\nmodel = \"models/sorter.json\"\n",
    )
    .unwrap();
    let s = load(&cfg).unwrap();
    assert_eq!(
        s.classify.method,
        Method::Model(ModelMethod {
            kind: ModelKind::Mlp,
            path: dir.path().join("models/sorter.json"),
        })
    );
    assert_eq!(s.classify.method.name(), "mlp");
    // The threshold settings stay resolved for training and evaluation.
    assert_eq!(
        s.classify
            .threshold
            .as_ref()
            .unwrap()
            .calibration
            .threshold_lp,
        Level::Auto
    );

    // One electrode and a trained sorter: no threshold classifier, and no error
    // about the missing intracellular channel.
    std::fs::write(
        &cfg,
        "[pipeline]\nchannels = [\"extracellular\"]\n[classify]\nmethod = \"kmeans\"\nmodel = \"models/sorter.json\"\n",
    )
    .unwrap();
    let mut s = load(&cfg).unwrap();
    assert_eq!(s.classify.threshold, None);
    let e = s.override_classifier(Some("threshold"), None).unwrap_err();
    assert!(e.0.contains("two electrodes"), "{e}");
    // The threshold method itself still needs both channels.
    std::fs::write(&cfg, "[pipeline]\nchannels = [\"extracellular\"]\n").unwrap();
    let e = load(&cfg).unwrap_err();
    assert!(
        e.message
            .contains("classify.threshold.intracellular_channel"),
        "{e}"
    );
}

#[test]
fn classifier_overrides() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("m.json");
    std::fs::write(&model, "{}").unwrap();
    let mut s = Settings::default();
    // Nothing given: nothing changes.
    s.override_classifier(None, None).unwrap();
    assert_eq!(s.classify.method, Method::Threshold);
    let e = s.override_classifier(Some("kmeans"), None).unwrap_err();
    assert!(e.0.contains("needs --model"), "{e}");
    let e = s.override_classifier(None, Some(&model)).unwrap_err();
    assert!(e.0.contains("--classifier kmeans, mlp or spikes"), "{e}");
    let e = s.override_classifier(Some("svm"), None).unwrap_err();
    assert!(
        e.0.contains("expected threshold, kmeans, mlp or spikes"),
        "{e}"
    );
    let e = s
        .override_classifier(Some("mlp"), Some(&dir.path().join("none.json")))
        .unwrap_err();
    assert!(e.0.contains("no such file"), "{e}");
    s.override_classifier(Some("kmeans"), Some(&model)).unwrap();
    assert_eq!(
        s.classify.method,
        Method::Model(ModelMethod {
            kind: ModelKind::Kmeans,
            path: model.clone()
        })
    );
    // A model alone keeps the method; the method alone keeps a same-kind model.
    s.override_classifier(None, Some(&model)).unwrap();
    s.override_classifier(Some("kmeans"), None).unwrap();
    assert_eq!(s.classify.method.name(), "kmeans");
    assert!(s.override_classifier(Some("mlp"), None).is_err());
    let e = s
        .override_classifier(Some("threshold"), Some(&model))
        .unwrap_err();
    assert!(e.0.contains("not threshold"), "{e}");
    s.override_classifier(Some("threshold"), None).unwrap();
    assert_eq!(s.classify.method, Method::Threshold);
}

#[test]
fn threshold_levels_are_auto_by_default_and_numbers_by_hand() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("t.toml");
    std::fs::write(
        &cfg,
        "[classify.threshold]\nthreshold_lp = 4\nthreshold_pd = \"auto\"\ncalibration_s = 2.5\n",
    )
    .unwrap();
    let s = load(&cfg).unwrap();
    let t = s.classify.threshold.unwrap();
    assert_eq!(t.calibration.threshold_lp, Level::Fixed(4.0));
    assert_eq!(t.calibration.threshold_pd, Level::Auto);
    assert_eq!(t.calibration.span_samples, 25_000);
    // lab.toml and model.toml calibrate; model.toml over 5 s.
    for (name, samples) in [("lab.toml", 100_000), ("model.toml", 50_000)] {
        let path = format!("{}/../config/{name}", env!("CARGO_MANIFEST_DIR"));
        let s = load_for_analysis(std::path::Path::new(&path)).unwrap();
        let t = s.classify.threshold.unwrap();
        assert_eq!(
            (
                t.calibration.threshold_lp,
                t.calibration.threshold_pd,
                t.calibration.span_samples
            ),
            (Level::Auto, Level::Auto, samples),
            "{name}"
        );
    }
}

#[test]
fn electrode_roles_are_one_per_channel_and_named() {
    let ok = hybrot_config::parse(
        "[pipeline]\nchannels = [\"lvn\", \"pdn\"]\n[classify.spikes]\nroles = [\"lvn\", \"pdn\"]\n",
        "r.toml",
    )
    .unwrap();
    assert_eq!(
        ok.classify.electrode_roles,
        vec![ElectrodeRole::Lvn, ElectrodeRole::Pdn]
    );
    for (text, needle) in [
        (
            "roles = [\"lvn\"]",
            "one role per pipeline.channels entry (2), found 1",
        ),
        ("roles = [\"lvn\", \"pdx\"]", "\"pd-intracellular\""),
        ("roles = [\"pdn\", \"unused\"]", "at least one \"lvn\""),
        ("rols = [\"lvn\", \"pdn\"]", "unknown key `rols`"),
    ] {
        let e = hybrot_config::parse(
            &format!("[pipeline]\nchannels = [\"a\", \"b\"]\n[classify.spikes]\n{text}\n"),
            "r.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains(needle) && e.contains("r.toml:4:"), "{text}: {e}");
    }
}
