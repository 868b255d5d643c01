//! `parse` must never panic, and every error it returns must point inside
//! the text, whatever the input.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use proptest::prelude::*;

const SIM: &str = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/sim.toml"));
/// The comedi card's `[acquire.card]` table and `[[acquire.card.inputs]]`.
const LAB: &str = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/lab.toml"));
/// The pyloric-model card's `[acquire.model]`.
const MODEL: &str = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/model.toml"));

#[track_caller]
fn check_result(text: &str) {
    if let Err(e) = hybrot_config::parse(text, "p.toml") {
        let lines = text.lines().count().max(1);
        assert!(
            e.line >= 1 && e.line <= lines,
            "line {} outside 1..={lines}: {e}\n{text:?}",
            e.line
        );
        assert!(e.column >= 1, "column 0: {e}");
        // The column lies within that line (one past its end at most).
        let line_len = text
            .lines()
            .nth(e.line - 1)
            .map_or(0, |l| l.chars().count());
        assert!(
            e.column <= line_len + 1,
            "column past the line: {e}\n{text:?}"
        );
        assert!(!e.message.is_empty());
    }
}

/// Mutations that keep most of the file intact, so that resolution (not just
/// the TOML parser) gets exercised.
#[derive(Debug, Clone)]
enum Mutation {
    Delete { at: usize, len: usize },
    Insert { at: usize, text: String },
    Replace { at: usize, len: usize, text: String },
    SwapLines { a: usize, b: usize },
    DropLine { line: usize },
}

fn mutation() -> impl Strategy<Value = Mutation> {
    let fragment = prop_oneof![
        "[ -~]{0,8}",
        Just("0".to_owned()),
        Just("-1".to_owned()),
        Just("1e300".to_owned()),
        Just("nan".to_owned()),
        Just("\"".to_owned()),
        Just("[".to_owned()),
        Just("]".to_owned()),
        Just("=".to_owned()),
        Just("\n".to_owned()),
        Just("µ".to_owned()),
        Just("\"spin\"".to_owned()),
        Just("\"square\"".to_owned()),
        Just("\"passthrough\"".to_owned()),
        Just("\n[acquire.square]\n".to_owned()),
        Just("\n[control.passthrough]\n".to_owned()),
        Just("\"comedi\"".to_owned()),
        Just("\"synthetic\"".to_owned()),
        Just("\"pyloric-model\"".to_owned()),
        Just("\n[acquire.model]\n".to_owned()),
        Just("\n[acquire.model.conductances]\nlp = [1, 2]\n".to_owned()),
        Just("\nparameter_file = \"nope.csv\"\n".to_owned()),
        Just("\nrow = 3\n".to_owned()),
        Just("\"diff\"".to_owned()),
        Just("65536".to_owned()),
        Just("\n[acquire.card]\nkind = \"comedi\"\n".to_owned()),
        Just("\n[[acquire.card.inputs]]\n".to_owned()),
        Just("\n[[acquire.card]]\n".to_owned()),
        Just("\ndevice = \"\"\n".to_owned()),
    ];
    prop_oneof![
        (any::<usize>(), 0usize..8).prop_map(|(at, len)| Mutation::Delete { at, len }),
        (any::<usize>(), fragment.clone()).prop_map(|(at, text)| Mutation::Insert { at, text }),
        (any::<usize>(), 0usize..8, fragment).prop_map(|(at, len, text)| Mutation::Replace {
            at,
            len,
            text
        }),
        (any::<usize>(), any::<usize>()).prop_map(|(a, b)| Mutation::SwapLines { a, b }),
        any::<usize>().prop_map(|line| Mutation::DropLine { line }),
    ]
}

fn boundary(text: &str, at: usize) -> usize {
    let mut at = at % (text.len() + 1);
    while !text.is_char_boundary(at) {
        at -= 1;
    }
    at
}

fn apply(text: &str, m: &Mutation) -> String {
    match m {
        Mutation::Delete { at, len } => {
            let a = boundary(text, *at);
            let b = boundary(text, (a + len).min(text.len()));
            format!("{}{}", &text[..a], &text[b.max(a)..])
        }
        Mutation::Insert { at, text: t } => {
            let a = boundary(text, *at);
            format!("{}{t}{}", &text[..a], &text[a..])
        }
        Mutation::Replace { at, len, text: t } => {
            let a = boundary(text, *at);
            let b = boundary(text, (a + len).min(text.len()));
            format!("{}{t}{}", &text[..a], &text[b.max(a)..])
        }
        Mutation::SwapLines { a, b } => {
            let mut lines: Vec<&str> = text.lines().collect();
            if !lines.is_empty() {
                let n = lines.len();
                lines.swap(a % n, b % n);
            }
            lines.join("\n")
        }
        Mutation::DropLine { line } => {
            let mut lines: Vec<&str> = text.lines().collect();
            if !lines.is_empty() {
                let n = lines.len();
                lines.remove(line % n);
            }
            lines.join("\n")
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_strings_never_panic(text in any::<String>()) {
        check_result(&text);
    }

    #[test]
    fn toml_looking_strings_never_panic(text in "([a-z_.\\[\\]=\" 0-9\\-+e]{0,20}\n){0,8}") {
        check_result(&text);
    }

    #[test]
    fn mutated_sim_toml_never_panics(ms in prop::collection::vec(mutation(), 1..6)) {
        let mut text = SIM.to_owned();
        for m in &ms {
            text = apply(&text, m);
        }
        check_result(&text);
    }

    #[test]
    fn mutated_model_toml_never_panics(ms in prop::collection::vec(mutation(), 1..6)) {
        let mut text = MODEL.to_owned();
        for m in &ms {
            text = apply(&text, m);
        }
        check_result(&text);
    }

    #[test]
    fn mutated_lab_toml_never_panics(ms in prop::collection::vec(mutation(), 1..6)) {
        let mut text = LAB.to_owned();
        for m in &ms {
            text = apply(&text, m);
        }
        check_result(&text);
    }
}

#[test]
fn end_of_file_errors_stay_on_the_last_line() {
    for text in [
        "[inject",
        "[inject\n",
        "x = \"abc\n",
        "a = [1,\n\n",
        "\n\n[",
        "a =",
        "\r\n[",
    ] {
        check_result(text);
    }
}

proptest! {
    /// Whatever numbers a file gives the injection limits, a configuration that
    /// parses never exceeds Hybrot's hard ceilings.
    #[test]
    fn parsed_injection_limits_never_exceed_the_hard_ceilings(
        current in -1e3f64..1e3,
        pulse_ms in -1e5f64..1e6,
        watchdog_ms in -1e4f64..1e5,
        duty in -1.0f64..3.0,
    ) {
        let text = format!(
            "[inject]\nmax_current_na = {current:?}\nmax_pulse_ms = {pulse_ms:?}\n\
             watchdog_ms = {watchdog_ms:?}\nmax_duty = {duty:?}\n[control]\nheartbeat_ms = 10\n"
        );
        if let Ok(s) = hybrot_config::parse(&text, "limits.toml") {
            use hybrot_algo::safety::{CEILING_CURRENT_NA, CEILING_PULSE_NS, CEILING_WATCHDOG_NS};
            prop_assert!(s.inject.limits.max_current_na > 0.0 && s.inject.limits.max_current_na <= CEILING_CURRENT_NA);
            prop_assert!(s.inject.limits.max_pulse_ns > 0 && s.inject.limits.max_pulse_ns <= CEILING_PULSE_NS);
            prop_assert!(s.inject.limits.watchdog_ns > 0 && s.inject.limits.watchdog_ns <= CEILING_WATCHDOG_NS);
            prop_assert!(s.inject.limits.max_duty > 0.0 && s.inject.limits.max_duty <= 1.0);
        }
    }
}
