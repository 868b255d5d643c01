//! Issue 21, "a config key is defined once": a file's `[acquire.synthetic]`,
//! `[fsm]`, `[control.robot_rescue]`, `[control.burst_triggered]` and `[inject]`
//! limits resolve to the libraries' own parameter types,
//! whose `Default` and `validate` are the only defaults and ranges. So a value
//! that resolves also opens (the card, the FSM, the safety planner), and a value
//! the library refuses is refused when the file loads, at a file:line:column
//! naming the key. Values are drawn well inside and well outside every range.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests fail loudly by design

use hybrot_algo::fsm::SequenceFsm;
use hybrot_algo::safety::{OutputPlanner, SafetyLimits};
use hybrot_algo::stimulation::{BurstTrigger, CommandScheduler};
use hybrot_cards::simulated::open_preparation;
use hybrot_config::{parse, Policy};
use hybrot_preparation::synthetic::SyntheticParams;
use hybrot_robot_control::rescue::{RescueParams, RescueTrigger};
use proptest::prelude::*;

/// A float key's value: mostly around its plausible range, sometimes absurd.
fn float_value(lo: f64, hi: f64) -> impl Strategy<Value = f64> {
    let span = hi - lo;
    prop_oneof![
        6 => (lo - 0.5 * span)..(hi + 0.5 * span),
        1 => Just(lo),
        1 => Just(hi),
        1 => -1e3..1e3f64,
    ]
}

/// Written as TOML: always with a decimal point or exponent (a float).
fn toml_float(x: f64) -> String {
    format!("{x:?}")
}

#[derive(Debug, Clone)]
struct Drawn {
    sample_rate_hz: Option<f64>,
    synthetic: Vec<(&'static str, f64)>,
    py_units: Option<i64>,
    fsm: (Option<i64>, Option<i64>),
    inject: Vec<(&'static str, f64)>,
    /// `None`: the default policy; else robot-rescue with these keys.
    rescue: Option<Vec<(&'static str, f64)>>,
    /// Without `rescue`: `None`, the default policy; else burst-triggered.
    burst: Option<Vec<(&'static str, f64)>>,
}

fn keyed(
    keys: Vec<(&'static str, BoxedStrategy<f64>)>,
) -> impl Strategy<Value = Vec<(&'static str, f64)>> {
    let each: Vec<_> = keys
        .into_iter()
        .map(|(k, s)| proptest::option::weighted(0.35, s).prop_map(move |v| v.map(|v| (k, v))))
        .collect();
    each.prop_map(|v| v.into_iter().flatten().collect())
}

fn drawn() -> impl Strategy<Value = Drawn> {
    let synthetic = keyed(vec![
        ("mean_period_s", float_value(0.4, 3.0).boxed()),
        ("period_cv", float_value(0.0, 0.5).boxed()),
        ("period_correlation_cycles", float_value(0.0, 20.0).boxed()),
        ("lp_pd_slope", float_value(0.0, 1.0).boxed()),
        ("lp_pd_offset_s", float_value(-0.2, 0.3).boxed()),
        ("py_pd_slope", float_value(0.0, 1.0).boxed()),
        ("py_pd_offset_s", float_value(-0.2, 0.3).boxed()),
        ("noise_v", float_value(0.0, 0.1).boxed()),
        ("py_spike_v", float_value(0.0, 1.0).boxed()),
        ("current_gain_s_per_na", float_value(-0.1, 0.1).boxed()),
        ("lp_py_overlap_s", float_value(0.0, 0.05).boxed()),
        ("amplitude_drift", float_value(0.0, 0.4).boxed()),
        ("mains_hz", float_value(10.0, 100.0).boxed()),
        ("burst_drop_probability", float_value(0.0, 0.5).boxed()),
    ]);
    let inject = keyed(vec![
        ("max_current_na", float_value(0.0, 20.0).boxed()),
        ("max_pulse_ms", float_value(0.0, 10_000.0).boxed()),
        ("max_duty", float_value(0.0, 1.0).boxed()),
        // Above control.heartbeat_ms (100 by default), which is a config rule
        // of its own.
        ("watchdog_ms", float_value(150.0, 5_000.0).boxed()),
    ]);
    let rescue = proptest::option::weighted(
        0.4,
        keyed(vec![
            ("threshold_deg", float_value(0.0, 45.0).boxed()),
            ("current_na", float_value(-10.0, 0.0).boxed()),
            ("duration_ms", float_value(0.0, 1000.0).boxed()),
            ("refractory_ms", float_value(0.0, 2000.0).boxed()),
        ]),
    );
    let burst = proptest::option::weighted(
        0.5,
        keyed(vec![
            ("current_na", float_value(-10.0, 10.0).boxed()),
            ("duration_ms", float_value(0.0, 2e-6).boxed()),
            ("delay_ms", float_value(0.0, 100.0).boxed()),
        ]),
    );
    (
        // Around the generator's 1 kHz floor (a faster rate meets the config's own
        // rules on spin times and windows, which are not the generator's).
        proptest::option::weighted(
            0.2,
            prop_oneof![Just(500.0), Just(999.0), Just(1000.0), Just(20_000.0)],
        ),
        synthetic,
        proptest::option::weighted(0.3, -1i64..9),
        (
            proptest::option::weighted(0.3, -2i64..6),
            proptest::option::weighted(0.3, -2i64..6),
        ),
        inject,
        rescue,
        burst,
    )
        .prop_map(
            |(sample_rate_hz, synthetic, py_units, fsm, inject, rescue, burst)| Drawn {
                sample_rate_hz,
                synthetic,
                py_units,
                fsm,
                inject,
                rescue,
                burst,
            },
        )
}

impl Drawn {
    fn file(&self) -> String {
        let mut t = String::new();
        if let Some(r) = self.sample_rate_hz {
            t += &format!("[pipeline]\nsample_rate_hz = {}\n", toml_float(r));
        }
        t += "[acquire.synthetic]\n";
        for (k, v) in &self.synthetic {
            t += &format!("{k} = {}\n", toml_float(*v));
        }
        if let Some(n) = self.py_units {
            t += &format!("py_units = {n}\n");
        }
        t += "[fsm]\n";
        if let Some(n) = self.fsm.0 {
            t += &format!("num_checks_normal = {n}\n");
        }
        if let Some(n) = self.fsm.1 {
            t += &format!("num_checks_jump = {n}\n");
        }
        t += "[inject]\n";
        for (k, v) in &self.inject {
            t += &format!("{k} = {}\n", toml_float(*v));
        }
        if let Some(keys) = &self.rescue {
            t += "[control]\npolicy = \"robot-rescue\"\n[control.robot_rescue]\n";
            for (k, v) in keys {
                t += &format!("{k} = {}\n", toml_float(*v));
            }
        } else if let Some(keys) = &self.burst {
            t += "[control]\npolicy = \"burst-triggered\"\n[control.burst_triggered]\n";
            for (k, v) in keys {
                t += &format!("{k} = {}\n", toml_float(*v));
            }
        }
        t
    }

    /// The burst trigger built by hand; `None` for another policy, `Some(None)`
    /// for a value the trigger cannot hold (a negative duration).
    fn burst_trigger(&self) -> Option<Option<BurstTrigger>> {
        if self.rescue.is_some() {
            return None;
        }
        let keys = self.burst.as_ref()?;
        let mut b = BurstTrigger::default();
        for &(k, v) in keys {
            if v < 0.0 && k != "current_na" {
                return Some(None);
            }
            match k {
                "current_na" => b.current_na = v as f32,
                "duration_ms" => b.duration_ns = (v * 1e6).round() as u64,
                "delay_ms" => b.delay_ns = (v * 1e6).round() as u64,
                other => unreachable!("{other}"),
            }
        }
        Some(Some(b))
    }

    fn rescue_params(&self) -> Option<RescueParams> {
        let keys = self.rescue.as_ref()?;
        let mut r = RescueParams::default();
        let ns = |ms: f64| (ms * 1e6).round().max(0.0) as u64;
        for &(k, v) in keys {
            match k {
                "threshold_deg" => r.threshold_rad = v.to_radians(),
                "current_na" => r.current_na = v as f32,
                "duration_ms" => r.duration_ns = ns(v),
                "refractory_ms" => r.refractory_ns = ns(v),
                other => unreachable!("{other}"),
            }
        }
        Some(r)
    }

    /// The generator's parameters built by hand from the drawn values; `None`
    /// when a value cannot even be held (a negative count).
    fn generator(&self) -> Option<SyntheticParams> {
        let mut p = SyntheticParams {
            sample_rate_hz: self.sample_rate_hz.unwrap_or(10_000.0),
            ..SyntheticParams::default()
        };
        for &(k, v) in &self.synthetic {
            match k {
                "mean_period_s" => p.mean_period_s = v,
                "period_cv" => p.period_cv = v,
                "period_correlation_cycles" => p.period_correlation_cycles = v,
                "lp_pd_slope" => p.lp_pd_slope = v,
                "lp_pd_offset_s" => p.lp_pd_offset_s = v,
                "py_pd_slope" => p.py_pd_slope = v,
                "py_pd_offset_s" => p.py_pd_offset_s = v,
                "noise_v" => p.noise_v = v as f32,
                "py_spike_v" => p.py_spike_v = v as f32,
                "current_gain_s_per_na" => p.current_gain_s_per_na = v,
                "lp_py_overlap_s" => p.lp_py_overlap_s = v,
                "amplitude_drift" => p.amplitude_drift = v,
                "mains_hz" => p.mains_hz = v,
                "burst_drop_probability" => p.burst_drop_probability = v,
                other => unreachable!("{other}"),
            }
        }
        if let Some(n) = self.py_units {
            p.py_units = u32::try_from(n).ok()?;
        }
        Some(p)
    }

    fn limits(&self) -> SafetyLimits {
        let mut l = SafetyLimits::default();
        let ns = |ms: f64| (ms * 1e6).round().max(0.0) as u64;
        for &(k, v) in &self.inject {
            match k {
                "max_current_na" => l.max_current_na = v as f32,
                "max_pulse_ms" => l.max_pulse_ns = ns(v),
                "max_duty" => l.max_duty = v,
                "watchdog_ms" => l.watchdog_ns = ns(v),
                other => unreachable!("{other}"),
            }
        }
        l
    }

    fn fsm_holds(&self) -> bool {
        [self.fsm.0, self.fsm.1]
            .iter()
            .all(|n| n.is_none_or(|n| u32::try_from(n).is_ok()))
    }

    /// Every key this file writes, dotted.
    fn written(&self) -> Vec<String> {
        let mut keys: Vec<String> = self
            .synthetic
            .iter()
            .map(|(k, _)| format!("acquire.synthetic.{k}"))
            .chain(self.inject.iter().map(|(k, _)| format!("inject.{k}")))
            .collect();
        if self.py_units.is_some() {
            keys.push("acquire.synthetic.py_units".into());
        }
        if self.fsm.0.is_some() {
            keys.push("fsm.num_checks_normal".into());
        }
        if self.fsm.1.is_some() {
            keys.push("fsm.num_checks_jump".into());
        }
        if self.sample_rate_hz.is_some() {
            keys.push("pipeline.sample_rate_hz".into());
        }
        for (k, _) in self.rescue.iter().flatten() {
            keys.push(format!("control.robot_rescue.{k}"));
        }
        if self.rescue.is_none() {
            for (k, _) in self.burst.iter().flatten() {
                keys.push(format!("control.burst_triggered.{k}"));
            }
        }
        keys
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn what_resolves_opens_and_what_the_libraries_refuse_is_refused_at_load(d in drawn()) {
        let text = d.file();
        let library_accepts = d
            .generator()
            .is_some_and(|g| g.validate().is_ok())
            && d.limits().validate().is_ok()
            && d.fsm_holds()
            && d.rescue_params().is_none_or(|r| r.validate().is_ok())
            && d.burst_trigger().is_none_or(|b| b.is_some_and(|b| b.validate().is_ok()));
        match parse(&text, "t.toml") {
            Ok(s) => {
                prop_assert!(library_accepts, "resolved, yet a library refuses:\n{text}");
                let opened = open_preparation(&s.acquire.card, s.acquire.virtual_converter);
                prop_assert!(opened.is_ok(), "resolved, then the card refused: {:?}\n{text}", opened.err());
                prop_assert!(OutputPlanner::new(s.inject.limits).is_ok(), "{text}");
                prop_assert_eq!(s.inject.limits, d.limits());
                let _ = SequenceFsm::new(s.fsm.params);
                match (d.rescue_params(), s.control.policy.clone()) {
                    (Some(want), Policy::RobotRescue(got)) => {
                        prop_assert_eq!(got, want);
                        prop_assert!(RescueTrigger::new(got).is_ok(), "{text}");
                    }
                    (None, Policy::RobotRescue(_)) => prop_assert!(false, "{text}"),
                    (Some(_), other) => prop_assert!(false, "{other:?}\n{text}"),
                    (None, _) => {}
                }
                match (d.burst_trigger(), s.control.policy) {
                    (Some(Some(want)), Policy::BurstTriggered(got)) => {
                        prop_assert_eq!(got, want);
                        let started = CommandScheduler::<()>::new(Some(got), 100_000_000, 16, 0);
                        prop_assert!(started.is_ok(), "{:?}\n{text}", started.err());
                    }
                    (Some(_), other) => prop_assert!(false, "{other:?}\n{text}"),
                    (None, Policy::BurstTriggered(_)) => prop_assert!(false, "{text}"),
                    (None, _) => {}
                }
            }
            Err(e) => {
                prop_assert!(e.line >= 1 && e.column >= 1, "no position: {e}\n{text}");
                let names_a_written_key = d.written().iter().any(|k| e.message.starts_with(&format!("{k}:")));
                prop_assert!(names_a_written_key, "names no key the file wrote: {e}\n{text}");
                // Not refused for a rule the libraries do not have, bar the
                // config's own cross-section rules: the pipeline's sample-rate
                // range, a watchdog longer than the controller's heartbeat.
                let config_rule = !e.message.contains("refused by")
                    && (e.message.starts_with("pipeline.sample_rate_hz:")
                        || e.message.contains("control.heartbeat_ms"));
                prop_assert!(!library_accepts || config_rule, "refused what the libraries accept: {e}\n{text}");
            }
        }
    }
}
