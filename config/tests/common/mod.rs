//! Helpers shared by the config test files: parse under the name `t.toml` and
//! check where an error points and what it says.
#![allow(dead_code)] // each test file uses its own subset

use hybrot_config::{parse, ConfigError, Settings};

/// The error `text` gives (the test fails if it parses).
#[track_caller]
pub fn err(text: &str) -> ConfigError {
    match parse(text, "t.toml") {
        Ok(s) => panic!("expected an error for\n{text}\ngot {s:#?}"),
        Err(e) => e,
    }
}

/// The error is at `line:column` and its message contains every needle.
#[track_caller]
pub fn check(text: &str, line: usize, column: usize, needles: &[&str]) {
    let e = err(text);
    assert_eq!(
        (e.line, e.column),
        (line, column),
        "wrong position for\n{text}\n{e}"
    );
    assert_eq!(e.file, "t.toml");
    for needle in needles {
        assert!(e.message.contains(needle), "`{needle}` not in: {e}");
    }
    // Display is file:line:column: message.
    assert_eq!(
        e.to_string(),
        format!("t.toml:{line}:{column}: {}", e.message)
    );
}

/// The error reads exactly `t.toml:line:column: message`.
#[track_caller]
pub fn check_exact(text: &str, line: usize, column: usize, message: &str) {
    let e = err(text);
    assert_eq!(
        e.to_string(),
        format!("t.toml:{line}:{column}: {message}"),
        "for\n{text}"
    );
}

/// The settings `text` resolves to (the test fails on an error).
#[track_caller]
pub fn ok(text: &str) -> Settings {
    match parse(text, "t.toml") {
        Ok(s) => s,
        Err(e) => panic!("unexpected error: {e}\n{text}"),
    }
}
