//! `robot-rescue` in the real pipeline, without the robot stage: `hybrot up` on
//! sim.toml with the policy on, while this test plays the robot, publishing
//! `RobotState`s on hybrot/robot/state at about 100 Hz through iceoryx2 (the same
//! service settings as the stages: `hybrot_runtime::Ipc`). The robot tilts past
//! the threshold a known number of times; in between it wobbles just below the
//! threshold, lies fallen past 45°, and the rotated-label comparison robot tilts
//! while the real one stands. The recording must show exactly one clamped,
//! hyperpolarising pulse per tilt on /control/commands and /inject/output, each
//! caused by the tilt's first state past the threshold, and nothing else.

#![allow(clippy::expect_used, clippy::unwrap_used)] // tests fail loudly by design

use std::time::{Duration, Instant};

use hybrot_integration_tests::{
    command, eventually, shipped_config, signal, wait_with_limit, ChildGuard, TestPrefix,
};
use hybrot_ipc_schema::{
    service, OutputWrite, RobotState, StageHealth, TraceHeader, WriteReason, NO_SAMPLE,
};
use hybrot_recording::read_recording_strict;
use hybrot_runtime::{Input, Ipc, Output, Rate};

const THRESHOLD_DEG: f64 = 20.0;
/// Asked for; inject.max_current_na (5 nA in sim.toml) clamps it.
const ASKED_NA: f32 = -8.0;
const MAX_CURRENT_NA: f32 = 5.0;
const DURATION_MS: u64 = 200;
/// Rotated-label robot's `rotation` (forward), as on the joints topic.
const FORWARD: u8 = 1;

/// sim.toml with `robot-rescue` instead of `burst-triggered` (its section
/// removed, the commented `[control.robot_rescue]` switched on with a current
/// above the safety limit and a short refractory period), and no robot stage if
/// the file has one: this test is the robot.
fn rescue_config(dir: &std::path::Path) -> std::path::PathBuf {
    let text = std::fs::read_to_string(shipped_config("sim.toml")).expect("sim.toml");
    let start = text
        .find("\n[control.burst_triggered]\n")
        .expect("sim.toml has [control.burst_triggered]");
    let end = text
        .find("\n# [control.robot_rescue]\n")
        .expect("sim.toml documents [control.robot_rescue]");
    let mut text = format!("{}{}", &text[..start], &text[end..]);
    for (from, to) in [
        ("policy = \"burst-triggered\"", "policy = \"robot-rescue\""),
        ("\n# [control.robot_rescue]\n", "\n[control.robot_rescue]\n"),
        (
            "\n# threshold_deg = 20.0\n",
            &format!("\nthreshold_deg = {THRESHOLD_DEG}\n"),
        ),
        (
            "\n# current_na = -2.0\n",
            &format!("\ncurrent_na = {ASKED_NA}\n"),
        ),
        (
            "\n# duration_ms = 200.0\n",
            &format!("\nduration_ms = {DURATION_MS}\n"),
        ),
        ("\n# refractory_ms = 1000.0\n", "\nrefractory_ms = 300\n"),
    ] {
        assert!(text.contains(from), "sim.toml lacks `{from}`");
        text = text.replacen(from, to, 1);
    }
    assert!(
        text.contains(&format!("\nmax_current_na = {MAX_CURRENT_NA:.1}\n")),
        "sim.toml's current limit is not {MAX_CURRENT_NA} nA"
    );
    // A simulated robot would publish real-label states beside ours: no [robot]
    // section, no robot stage (its sim-only keys are errors without one).
    if let Some(i) = text.find("\n[robot]\n") {
        let section_end = text[i + 1..].find("\n[").map_or(text.len(), |j| i + 1 + j);
        text = format!("{}{}", &text[..i + 1], &text[section_end..]);
    }
    let path = dir.join("rescue.toml");
    std::fs::write(&path, text).expect("write config");
    path
}

/// What the fake robot publishes for a while.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    /// The real robot upright (0.5°), `n` states.
    Upright(usize),
    /// Past the threshold until the pulse is seen on inject's output.
    Tilt,
    /// 18..19.9°, never past the threshold, `n` states.
    Wobble(usize),
    /// 80°, flagged fallen, `n` states; then respawned (upright).
    Fallen(usize),
    /// The real robot upright while the rotated one tilts to 30°, `n` each.
    RotatedTilts(usize),
}

/// The fake robot: one publisher, its states' sequence numbers (each state's
/// trace carries its `seq` as the origin sample, so a command names the state
/// that caused it), and how many it sent.
struct FakeRobot {
    states: Output<RobotState>,
    seq: u64,
    falls: u64,
    sent: usize,
}

impl FakeRobot {
    fn send(&mut self, rotation: u8, angle_deg: f64, fallen: bool) {
        let state = RobotState {
            trace: TraceHeader::new(self.seq, hybrot_runtime::monotonic_ns()),
            seq: self.seq,
            t_ns: hybrot_runtime::monotonic_ns(),
            joint_seq: NO_SAMPLE,
            rotation,
            fallen: u8::from(fallen),
            gyro_rad: angle_deg.to_radians(),
            falls: self.falls,
            ..RobotState::default()
        };
        self.states.send(&state).expect("publish robot state");
        self.sent += 1;
        self.seq += 1;
        // About a robot's 100 Hz state rate: pacing, not a wait for a condition.
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The next of inject's writes, if it is a pulse (a command write of nonzero
/// current); other writes (pulse ends) are passed over.
fn next_pulse_write(outputs: &Input<OutputWrite>) -> Option<OutputWrite> {
    outputs
        .receive()
        .ok()
        .flatten()
        .filter(|w| w.reason == WriteReason::Command.as_u8() && w.current_na != 0.0)
}

#[test]
fn a_tilting_robot_gets_one_clamped_hyperpolarising_pulse_per_tilt() {
    let dir = tempfile::tempdir().expect("tempdir");
    let config = rescue_config(dir.path());
    let file = dir.path().join("rescue.mcap");
    let prefix = TestPrefix::new("rescue");
    let ipc = Ipc::open("it-fake-robot", &prefix).expect("node");
    let healths: Vec<Input<StageHealth>> = ["control", "inject", "record"]
        .iter()
        .map(|s| {
            ipc.input(&service::health(s), Rate::Health)
                .expect("health")
        })
        .collect();
    let outputs: Input<OutputWrite> = ipc
        .input_from_now(service::INJECT_OUTPUT, Rate::Sparse)
        .expect("outputs");
    let mut robot = FakeRobot {
        states: ipc
            .output(service::ROBOT_STATE, Rate::Recorded)
            .expect("robot state publisher"),
        seq: 0,
        falls: 0,
        sent: 0,
    };

    let log = std::fs::File::create(dir.path().join("up.log")).expect("log");
    let mut cmd = command("hybrot", &prefix);
    cmd.arg("up")
        .arg("--config")
        .arg(&config)
        .args(["--duration", "120", "--record"])
        .arg(&file)
        .env("HYBROT_LOG", "info")
        .stdout(std::process::Stdio::null())
        .stderr(log);
    let supervisor = ChildGuard::new(cmd.spawn().expect("hybrot up"));
    // Control, inject and the recorder in their loops: their subscriptions exist.
    for (h, name) in healths.iter().zip(["control", "inject", "record"]) {
        assert!(
            eventually(Duration::from_secs(60), || h.receive().ok().flatten()).is_some(),
            "hybrot-{name} never reported health: {}",
            std::fs::read_to_string(dir.path().join("up.log")).unwrap_or_default()
        );
    }

    let script = [
        Phase::Upright(30),
        Phase::Tilt,
        Phase::Upright(30),
        Phase::Wobble(100),
        Phase::Upright(30),
        Phase::Fallen(100),
        Phase::Upright(30),
        Phase::RotatedTilts(60),
        Phase::Tilt,
        Phase::Upright(30),
        Phase::Tilt,
        Phase::Upright(30),
    ];
    let tilts = script.iter().filter(|p| **p == Phase::Tilt).count();
    // The first state past the threshold of each tilt.
    let mut crossings = Vec::new();
    let mut seen = Vec::new();
    for phase in script {
        match phase {
            Phase::Upright(n) => (0..n).for_each(|_| robot.send(0, 0.5, false)),
            Phase::Wobble(n) => {
                (0..n).for_each(|i| robot.send(0, 18.0 + (i % 20) as f64 * 0.1, false));
            }
            Phase::Fallen(n) => {
                robot.falls += 1;
                (0..n).for_each(|_| robot.send(0, 80.0, true));
            }
            Phase::RotatedTilts(n) => (0..n).for_each(|_| {
                robot.send(0, 0.5, false);
                robot.send(FORWARD, 30.0, false);
            }),
            Phase::Tilt => {
                crossings.push(robot.seq);
                // Leaning over 1° per state, then held at 30°, until the pulse shows.
                let started = Instant::now();
                let mut angle = THRESHOLD_DEG;
                let pulse = loop {
                    if let Some(w) = next_pulse_write(&outputs) {
                        break w;
                    }
                    assert!(
                        started.elapsed() < Duration::from_secs(20),
                        "no pulse for the tilt from state {}",
                        crossings[crossings.len() - 1]
                    );
                    robot.send(0, angle, false);
                    angle = (angle + 1.0).min(30.0);
                };
                seen.push(pulse);
            }
        }
    }
    // Our ports go before the pipeline, which removes the prefix's files as it
    // stops. Anything late (there should be nothing) would show in the recording.
    let states_sent = robot.sent;
    drop((robot, outputs, healths, ipc));
    signal(supervisor.child(), libc::SIGINT);
    let out = wait_with_limit(supervisor.take(), Duration::from_secs(60));
    let log = std::fs::read_to_string(dir.path().join("up.log")).unwrap_or_default();
    assert!(out.status.success(), "hybrot up failed: {log}");
    assert_eq!(seen.len(), tilts);
    for w in &seen {
        assert_eq!(w.current_na, -MAX_CURRENT_NA, "{w:?}");
        assert_eq!(w.clamped, 1, "{w:?}");
    }

    let rec = read_recording_strict(&file).expect("a cleanly stopped run reads strictly");
    let pulses: Vec<_> = rec.commands.iter().filter(|c| c.kind == "pulse").collect();
    assert_eq!(
        pulses.len(),
        tilts,
        "one command per tilt, none for the wobble, the fall or the rotated robot: {pulses:#?}"
    );
    for (c, &crossing) in pulses.iter().zip(&crossings) {
        assert_eq!(c.current_na, ASKED_NA, "control asks what is configured");
        assert_eq!(c.duration_ns, DURATION_MS * 1_000_000);
        assert_eq!(c.cause_onset_sample, None, "no onset caused it");
        // The robot state's trace, plus control's stamp.
        assert_eq!(
            c.trace.origin_sample, crossing,
            "caused by the tilt's first state past the threshold"
        );
        assert_eq!(
            c.trace.stamps.last().map(|s| s.stage.as_str()),
            Some("control"),
            "{c:?}"
        );
    }
    assert!(
        rec.commands
            .iter()
            .filter(|c| c.kind == "heartbeat")
            .count()
            > 10,
        "heartbeats go on"
    );
    let writes: Vec<_> = rec
        .outputs
        .iter()
        .filter(|o| o.reason == "command" && o.current_na != 0.0)
        .collect();
    assert_eq!(writes.len(), tilts, "{writes:#?}");
    for (w, &crossing) in writes.iter().zip(&crossings) {
        assert_eq!(
            w.current_na, -MAX_CURRENT_NA,
            "clamped to inject.max_current_na"
        );
        assert!(w.clamped);
        assert_eq!(w.cause_onset_sample, None);
        assert_eq!(w.trace.origin_sample, crossing);
    }
    // Each pulse ended on its own after its 200 ms (the first write after it is
    // its end, back to 0 nA).
    for w in &writes {
        let end = rec
            .outputs
            .iter()
            .find(|o| o.seq > w.seq)
            .expect("a write after the pulse");
        assert_eq!((end.reason.as_str(), end.current_na), ("pulse-end", 0.0));
        let ms = (end.t_write_ns - w.t_write_ns) as f64 / 1e6;
        // Its own length, give or take this VM's stalls (up to about 200 ms).
        assert!(
            (DURATION_MS as f64 - 1.0..DURATION_MS as f64 + 400.0).contains(&ms),
            "{ms} ms"
        );
    }
    println!(
        "{states_sent} robot states sent, {tilts} tilts, {} pulse commands, {} pulse writes",
        pulses.len(),
        writes.len()
    );
}
