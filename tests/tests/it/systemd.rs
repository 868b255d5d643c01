//! Running under systemd: a stage's `sd_notify` messages (READY, watchdog pings,
//! STOPPING) on a notification socket of the test's own, `hybrot zero-output` (the
//! inject unit's `ExecStopPost=`) on a simulated card and on the stand-in Comedi
//! board, and `systemd-analyze verify` of the units as installed.

#![allow(clippy::expect_used, clippy::unwrap_used)]

use std::os::unix::net::UnixDatagram;
use std::path::PathBuf;
use std::process::{Output, Stdio};
use std::time::{Duration, Instant};

use hybrot_cards::simulated::{register_path, OutputRegister, SIMULATED_OUTPUTS};
use hybrot_integration_tests::*;
use hybrot_ipc_schema::Stage;
use hybrot_runtime::liveness;

/// Every datagram that arrives on `sock` until `done` says the messages so far are
/// enough, or `limit` passes.
fn collect_until(
    sock: &UnixDatagram,
    messages: &mut Vec<(Instant, String)>,
    limit: Duration,
    done: impl Fn(&[(Instant, String)]) -> bool,
) -> bool {
    let deadline = Instant::now() + limit;
    let mut buf = [0u8; 4096];
    while !done(messages) {
        if Instant::now() > deadline {
            return false;
        }
        if let Ok(n) = sock.recv(&mut buf) {
            messages.push((Instant::now(), text(&buf[..n])));
        }
    }
    true
}

fn has_line(message: &str, line: &str) -> bool {
    message.lines().any(|l| l == line)
}

#[test]
fn a_stage_tells_its_notify_socket_ready_then_pings_the_watchdog_then_stopping() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("notify.sock");
    let sock = UnixDatagram::bind(&path).expect("bind the notification socket");
    sock.set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    let prefix = TestPrefix::new("sdn");

    let mut cmd = command("hybrot-fsm", &prefix);
    // No WATCHDOG_PID: the child's pid is not known before it is spawned, and
    // sd_watchdog_enabled(3) takes a missing one as "this process".
    cmd.arg("--config")
        .arg(shipped_config("sim.toml"))
        .env("NOTIFY_SOCKET", &path)
        .env("WATCHDOG_USEC", "400000")
        .env_remove("WATCHDOG_PID")
        .stderr(Stdio::piped());
    let child = ChildGuard::new(cmd.spawn().expect("start hybrot-fsm"));

    let mut messages = Vec::new();
    let pings =
        |m: &[(Instant, String)]| m.iter().filter(|(_, s)| has_line(s, "WATCHDOG=1")).count();
    let got = collect_until(&sock, &mut messages, Duration::from_secs(30), |m| {
        pings(m) >= 6
    });
    assert!(got, "no READY and six pings in 30 s; got {messages:?}");

    let first = &messages[0].1;
    assert!(
        has_line(first, "READY=1"),
        "READY=1 comes first (the stage is connected before it pings): {messages:?}"
    );
    assert!(
        first.lines().any(|l| l.starts_with("STATUS=fsm running")),
        "READY carries a status line: {first:?}"
    );
    assert_eq!(
        messages
            .iter()
            .filter(|(_, s)| has_line(s, "READY=1"))
            .count(),
        1,
        "READY=1 is sent once: {messages:?}"
    );
    // Pings every half interval (200 ms), not at every loop step: between the
    // first and the last of them, at most one per 100 ms, give or take a few
    // (a stalled test thread receives late, which shortens the span it sees).
    let ping_times: Vec<Instant> = messages
        .iter()
        .filter(|(_, s)| has_line(s, "WATCHDOG=1"))
        .map(|(t, _)| *t)
        .collect();
    let span = *ping_times.last().unwrap() - ping_times[0];
    assert!(
        ping_times.len() as u128 <= span.as_millis() / 100 + 3,
        "{} pings in {span:?}: pinging faster than the watchdog asks",
        ping_times.len()
    );

    signal(child.child(), libc::SIGTERM);
    let got = collect_until(&sock, &mut messages, Duration::from_secs(10), |m| {
        m.iter().any(|(_, s)| has_line(s, "STOPPING=1"))
    });
    let out = wait_with_limit(child.take(), Duration::from_secs(10));
    assert!(
        out.status.success(),
        "fsm after SIGTERM: {:?}\n{}",
        out.status,
        text(&out.stderr)
    );
    assert!(
        got,
        "no STOPPING=1 when the stage left its loop: {messages:?}"
    );
    assert!(
        !text(&out.stderr).contains("notifying systemd failed"),
        "{}",
        text(&out.stderr)
    );
}

fn zero_output(prefix: &str, config: &std::path::Path, library: Option<&PathBuf>) -> Output {
    let mut cmd = command("hybrot", prefix);
    if let Some(lib) = library {
        cmd.env("HYBROT_COMEDI_LIBRARY", lib);
    }
    cmd.arg("zero-output").arg("--config").arg(config);
    run_with_limit(cmd, Duration::from_secs(30))
}

#[test]
fn zero_output_on_a_simulated_card_zeroes_its_register_and_never_fights_a_running_inject() {
    let prefix = TestPrefix::new("sdz");
    let config = shipped_config("sim.toml");

    // No register: nothing drives a current, nothing is created.
    let out = zero_output(&prefix, &config, None);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(
        text(&out.stdout).contains("nothing to zero"),
        "{}",
        text(&out.stdout)
    );
    assert!(
        !register_path(&prefix).exists(),
        "zero-output created the register"
    );

    // While inject runs, it owns the output: refused, and the output left alone.
    let mut cmd = command("hybrot-inject", &prefix);
    cmd.arg("--config").arg(&config);
    let inject = ChildGuard::new(cmd.spawn().expect("start inject"));
    let register = OutputRegister::open(&prefix).expect("register");
    // Alive, and past its own first write (0 V at start).
    assert!(
        eventually(Duration::from_secs(20), || (liveness::is_alive(
            &prefix,
            Stage::Inject
        )
        .unwrap_or(false)
            && register.writes() >= 1)
            .then_some(()))
        .is_some(),
        "inject never came up"
    );
    let writes_before = register.writes();
    let out = zero_output(&prefix, &config, None);
    assert!(
        !out.status.success(),
        "zero-output ran beside a live inject"
    );
    assert!(
        text(&out.stderr).contains("hybrot-inject is running"),
        "{}",
        text(&out.stderr)
    );
    assert_eq!(
        register.writes(),
        writes_before,
        "the refused run wrote the output"
    );

    // Inject killed outright (no destructor runs), current left on: zeroed.
    signal(inject.child(), libc::SIGKILL);
    let _ = wait_with_limit(inject.take(), Duration::from_secs(10));
    register.set_volts(0, -0.2).unwrap();
    register.set_volts(2, 0.7).unwrap();
    let out = zero_output(&prefix, &config, None);
    assert!(out.status.success(), "{}", text(&out.stderr));
    for ch in 0..SIMULATED_OUTPUTS {
        assert_eq!(register.volts(ch), 0.0, "output {ch}");
    }
    assert!(
        text(&out.stdout).contains("set to 0 V"),
        "{}",
        text(&out.stdout)
    );
}

#[test]
fn zero_output_on_the_stand_in_comedi_board_writes_0_v_to_every_ao_channel() {
    use comedi_double::settings::sanitize_key;
    use comedi_double::shm::SharedState;

    let double = bin_dir().join("libcomedi_double.so");
    assert!(
        double.exists(),
        "{} is missing: run `cargo build --release --workspace` first",
        double.display()
    );
    let prefix = TestPrefix::new("sdc");
    // The board as a killed inject left it: current on both AO channels.
    let board = SharedState::open(&sanitize_key(&prefix)).expect("board state");
    board.record_ao(0, 1, 1.5, 42_000);
    board.record_ao(1, 1, -3.0, 20_000);

    let out = zero_output(&prefix, &shipped_config("lab.toml"), Some(&double));
    assert!(
        out.status.success(),
        "{}\n{}",
        text(&out.stdout),
        text(&out.stderr)
    );
    for ch in 0..2 {
        let volts = board.ao_volts_at(ch, u64::MAX);
        // One 16-bit step of ±10 V is 0.3 mV.
        assert!(volts.abs() < 1e-3, "AO{ch} at {volts} V");
    }
    let stdout = text(&out.stdout);
    assert!(
        stdout.contains("AO0: 0 V (injection output: 0 nA"),
        "{stdout}"
    );
    assert!(stdout.contains("AO1: 0 V"), "{stdout}");
}

#[test]
#[ignore = "needs systemd-analyze (apt-get install systemd): cargo test -- --include-ignored"]
fn the_units_pass_systemd_analyze_verify_as_installed() {
    let analyze = std::process::Command::new("systemd-analyze")
        .arg("--version")
        .output();
    assert!(
        analyze.is_ok(),
        "needs systemd-analyze (apt-get install systemd; .ci/run does)"
    );
    let target_dir = bin_dir().parent().map(PathBuf::from).unwrap();
    let mut cmd = std::process::Command::new(workspace().join("scripts/verify-systemd.sh"));
    cmd.env("CARGO_TARGET_DIR", target_dir);
    let out = run_with_limit(cmd, Duration::from_secs(60));
    assert!(
        out.status.success(),
        "{}\n{}",
        text(&out.stdout),
        text(&out.stderr)
    );
}
