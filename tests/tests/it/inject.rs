//! The injection stage as a separate process, driven by a test-side
//! controller over iceoryx2: safety limits, watchdog, fail-safe shutdown.

#![allow(clippy::expect_used, clippy::unwrap_used)] // tests fail loudly by design

use std::time::Duration;

use hybrot_cards::simulated::OutputRegister;
use hybrot_integration_tests::{
    command, eventually, signal, wait_with_limit, ChildGuard, TestPrefix,
};
use hybrot_ipc_schema::{
    service, CommandKind, InjectionCommand, OutputWrite, StageHealth, TraceHeader, WriteReason,
    NO_SAMPLE,
};
use hybrot_runtime::{Input, Ipc, Output, Rate};

const CONFIG: &str = r#"
[control]
policy = "burst-triggered"
heartbeat_ms = 50

[inject]
amplifier_na_per_volt = 10.0
max_current_na = 5.0
max_pulse_ms = 400
max_duty = 0.5
watchdog_ms = 300
"#;

fn pulse(seq: u64, current_na: f32, duration_ms: u64, cause: u64) -> InjectionCommand {
    InjectionCommand {
        trace: TraceHeader::new(cause, 1),
        seq,
        kind: CommandKind::Pulse as u8,
        _reserved: [0; 3],
        current_na,
        duration_ns: duration_ms * 1_000_000,
        cause_onset_sample: cause,
        t_acq_onset_ns: 1,
        t_issue_ns: 0,
    }
}

fn heartbeat(seq: u64) -> InjectionCommand {
    InjectionCommand {
        kind: CommandKind::Heartbeat as u8,
        cause_onset_sample: NO_SAMPLE,
        ..pulse(seq, 0.0, 0, NO_SAMPLE)
    }
}

fn next_write(outputs: &Input<OutputWrite>, limit: Duration) -> Option<OutputWrite> {
    eventually(limit, || outputs.receive().ok().flatten())
}

/// A test-side controller for one inject process at a time: its node, inject's
/// health and outputs, the command publisher and the card's output register.
struct Harness {
    health: Input<StageHealth>,
    outputs: Input<OutputWrite>,
    commands: Output<InjectionCommand>,
    register: OutputRegister,
    ipc: Ipc,
    /// Last, so it is dropped last: it removes the prefix's files once the ports
    /// and the node above are gone.
    prefix: TestPrefix,
}

impl Harness {
    fn new(tag: &str) -> Self {
        let prefix = TestPrefix::new(tag);
        let ipc = Ipc::open("it-controller", &prefix).expect("node");
        let health = ipc
            .input(&service::health("inject"), Rate::Health)
            .expect("health");
        let outputs = ipc
            .input(service::INJECT_OUTPUT, Rate::Sparse)
            .expect("outputs");
        let commands = ipc
            .output(service::CONTROL_COMMANDS, Rate::Sparse)
            .expect("commands");
        let register = OutputRegister::open(&prefix).expect("register");
        Self {
            prefix,
            ipc,
            health,
            outputs,
            commands,
            register,
        }
    }

    /// Starts inject with `config` (its log captured when `capture`) and waits
    /// for its first health report.
    fn start(&self, config: &std::path::Path, capture: bool) -> ChildGuard {
        let mut cmd = command("hybrot-inject", &self.prefix);
        cmd.arg("--config").arg(config);
        if capture {
            cmd.env("HYBROT_LOG", "info")
                .stderr(std::process::Stdio::piped());
        }
        let child = ChildGuard::new(cmd.spawn().expect("start inject"));
        assert!(
            eventually(Duration::from_secs(10), || self
                .health
                .receive()
                .ok()
                .flatten())
            .is_some(),
            "inject never reported health"
        );
        child
    }
}

#[test]
fn inject_clamps_truncates_and_fails_safe() {
    let dir = tempfile::tempdir().expect("tempdir");
    let config = dir.path().join("inject.toml");
    std::fs::write(&config, CONFIG).expect("write config");
    let mut h = Harness::new("inj");

    // Part 1 runs with a 3 s watchdog, so a stalled test thread (this VM stalls
    // for up to 200 ms) cannot turn the pulse's end into a watchdog cut-off; the
    // watchdog has its own process below.
    let long_watchdog = dir.path().join("inject-long-watchdog.toml");
    std::fs::write(
        &long_watchdog,
        CONFIG.replace("watchdog_ms = 300", "watchdog_ms = 3000"),
    )
    .expect("write config");
    let child = h.start(&long_watchdog, false);

    // 50 nA for 2 s asked: 5 nA (clamped) for at most 400 ms delivered.
    let mut seq = 0;
    h.commands
        .send(&pulse(seq, -50.0, 2000, 1234))
        .expect("send");
    seq += 1;
    let on = next_write(&h.outputs, Duration::from_secs(2)).expect("a write for the pulse");
    assert_eq!(on.current_na, -5.0);
    assert_eq!(on.clamped, 1);
    assert_eq!(on.cause_onset_sample, 1234);
    assert_eq!(on.reason, WriteReason::Command as u8);
    assert!(
        (h.register.volts(0) - -0.5).abs() < 1e-6,
        "card holds {} V",
        h.register.volts(0)
    );
    let off = next_write(&h.outputs, Duration::from_secs(5)).expect("the pulse ended");
    assert_eq!(off.reason, WriteReason::PulseEnd as u8);
    assert_eq!(off.current_na, 0.0);
    let held_ms = (off.t_write_ns - on.t_write_ns) as f64 / 1e6;
    assert!(
        held_ms >= 390.0,
        "pulse held {held_ms} ms (limit 400 ms, asked 2000 ms)"
    );
    assert_eq!(h.register.volts(0), 0.0);
    signal(child.child(), libc::SIGTERM);
    let out = wait_with_limit(child.take(), Duration::from_secs(10));
    assert!(out.status.success(), "inject exit: {:?}", out.status);
    while let Ok(Some(_)) = h.outputs.receive() {} // its shutdown write
    let child = h.start(&config, false);

    // Wait out the duty window, then a pulse with no heartbeats after it: the watchdog ends it.
    std::thread::sleep(Duration::from_millis(1100));
    h.commands.send(&pulse(seq, 2.0, 390, 99)).expect("send");
    seq += 1;
    let on = next_write(&h.outputs, Duration::from_secs(2)).expect("second pulse");
    assert_eq!(on.current_na, 2.0);
    assert_eq!(on.clamped, 0);
    let off = next_write(&h.outputs, Duration::from_secs(2)).expect("second pulse ends");
    // Watchdog 300 ms < pulse 390 ms: the silence, not the pulse's end, zeroes it.
    assert_eq!(off.reason, WriteReason::Watchdog as u8);
    // Not before the watchdog's 300 ms (a stall only lengthens this, so the
    // bound holds on a stalled VM; the reason above is what says the silence
    // ended it).
    let held_ms = (off.t_write_ns - on.t_write_ns) as f64 / 1e6;
    assert!(
        held_ms >= 299.0,
        "watchdog cut the pulse after {held_ms} ms"
    );

    // Shutdown in the middle of a pulse leaves the card at 0 V.
    std::thread::sleep(Duration::from_millis(1100));
    h.commands.send(&pulse(seq, 1.0, 300, 7)).expect("send");
    let on = next_write(&h.outputs, Duration::from_secs(2)).expect("third pulse");
    assert_eq!(on.current_na, 1.0);
    signal(child.child(), libc::SIGTERM);
    let out = wait_with_limit(child.take(), Duration::from_secs(10));
    assert!(out.status.success(), "inject exit: {:?}", out.status);
    let last = next_write(&h.outputs, Duration::from_secs(2)).expect("shutdown write");
    assert_eq!(last.reason, WriteReason::Shutdown as u8);
    assert_eq!(h.register.volts(0), 0.0);
}

/// The acquisition stops while current is on: inject sees the newest sample age
/// past its watchdog and zeroes the output, although control's heartbeats go on.
#[test]
fn inject_zeroes_the_output_when_the_acquisition_stops() {
    use hybrot_ipc_schema::SampleBlock;
    let dir = tempfile::tempdir().expect("tempdir");
    let config = dir.path().join("inject.toml");
    std::fs::write(&config, CONFIG).expect("write config");
    let mut h = Harness::new("injdata");
    let mut samples: Output<SampleBlock> = h
        .ipc
        .output(service::ACQ_SAMPLES, Rate::Samples)
        .expect("samples");
    let child = h.start(&config, false);
    let mut block = SampleBlock {
        channel_count: 1,
        len: 1,
        ..SampleBlock::default()
    };
    let mut send_sample = |i: u64| {
        block.first_sample = i;
        block.t_acq_ns[0] = hybrot_runtime::monotonic_ns();
        block.trace = TraceHeader::new(i, block.t_acq_ns[0]);
        samples.send(&block).expect("sample");
    };
    for i in 0..5 {
        send_sample(i);
    }
    // A level (held until changed, fed by heartbeats): only the data can stop it.
    let level = InjectionCommand {
        kind: CommandKind::Level as u8,
        ..pulse(0, 1.0, 0, 4)
    };
    h.commands.send(&level).expect("level");
    let on = next_write(&h.outputs, Duration::from_secs(2)).expect("the level was written");
    assert_eq!(on.current_na, 1.0);
    assert_ne!(h.register.volts(0), 0.0);
    // Samples stop now; heartbeats keep coming.
    let mut off = None;
    for seq in 1..200 {
        h.commands.send(&heartbeat(seq)).expect("heartbeat");
        if let Ok(Some(w)) = h.outputs.receive() {
            off = Some(w);
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let off = off.expect("the output went to 0");
    assert_eq!(off.reason, WriteReason::DataStopped as u8, "{off:?}");
    assert_eq!(off.current_na, 0.0);
    assert_eq!(h.register.volts(0), 0.0);
    drop(child);
}

/// A restart must not reset the duty limit: inject killed with -9 while a level is
/// on, a new inject started at once, the same level asked again: the new process
/// charges the old one's on-time (and the dead time) and cuts the level sooner than
/// a fresh budget would.
#[test]
fn a_restarted_inject_inherits_the_duty_history() {
    let dir = tempfile::tempdir().expect("tempdir");
    let config = dir.path().join("inject.toml");
    std::fs::write(&config, CONFIG).expect("write config");
    let mut h = Harness::new("injduty");
    let level = |seq| InjectionCommand {
        kind: CommandKind::Level as u8,
        ..pulse(seq, 1.0, 0, 4)
    };
    let first = h.start(&config, true);
    h.commands.send(&level(0)).expect("level");
    let on1 = next_write(&h.outputs, Duration::from_secs(2)).expect("level on");
    assert_eq!(on1.current_na, 1.0);
    // Keep it fed for a while, then kill the process with the level on.
    for seq in 1..=10 {
        h.commands.send(&heartbeat(seq)).expect("heartbeat");
        std::thread::sleep(Duration::from_millis(20));
    }
    signal(first.child(), libc::SIGKILL);
    let _ = first.take().wait();

    let second = h.start(&config, true);
    h.commands.send(&level(11)).expect("level again");
    let mut writes = Vec::new();
    for seq in 12..200 {
        h.commands.send(&heartbeat(seq)).expect("heartbeat");
        while let Ok(Some(w)) = h.outputs.receive() {
            writes.push(w);
        }
        if writes
            .iter()
            .any(|w| w.current_na == 0.0 && w.reason != WriteReason::Shutdown as u8)
        {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    // The new process starts with its own 0 V, then the level, then the cut.
    let on2 = writes
        .iter()
        .find(|w| w.current_na == 1.0)
        .unwrap_or_else(|| panic!("the second level was never written: {writes:?}"));
    let off2 = writes
        .iter()
        .find(|w| w.current_na == 0.0 && w.t_write_ns > on2.t_write_ns)
        .unwrap_or_else(|| panic!("the second level was never cut: {writes:?}"));
    assert_eq!(off2.reason, WriteReason::DutyLimit as u8, "{off2:?}");
    let held_ms = (off2.t_write_ns - on2.t_write_ns) as f64 / 1e6;
    // A fresh 1 s window allows 500 ms; the inherited ≥ 200 ms leave less.
    assert!(
        held_ms < 500.0,
        "the restart reset the duty limit: held {held_ms} ms"
    );
    signal(second.child(), libc::SIGTERM);
    let out = wait_with_limit(second.take(), Duration::from_secs(10));
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(
        log.contains("took over the duty record") && log.contains("died with the output on"),
        "{log}"
    );
}
