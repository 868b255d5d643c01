//! Per-stage restarts, as a lab run meets them: `hybrot up` on the simulated card,
//! every stage killed with -9 in turn while current flows, and the recording read
//! afterwards. Asserted: each stage is back (a new process whose health shows it
//! processing), its health reports one restart, the recording (two segments: the
//! recorder was killed too) holds every acquired sample once with one gap, the
//! gap acquisition's own restart left, of its true length; the FSM's events go on
//! without a repeat; the guard set the output to 0 V after inject's death.

#![allow(clippy::expect_used, clippy::unwrap_used)] // tests fail loudly by design

use std::time::Duration;

use hybrot_integration_tests::{
    command, eventually, shipped_config, signal, wait_with_limit, ChildGuard, TestPrefix,
};
use hybrot_ipc_schema::{service, Stage, StageHealth};
use hybrot_runtime::{liveness, monotonic_ns, Input, Ipc, Rate};

fn holder(prefix: &str, stage: Stage) -> Option<i32> {
    if !liveness::is_alive(prefix, stage).unwrap_or(false) {
        return None;
    }
    std::fs::read_to_string(liveness::lock_path(prefix, stage))
        .ok()?
        .trim()
        .parse()
        .ok()
}

/// `hybrot up` on sim.toml for up to two minutes, its stderr in `log`.
fn spawn_up(prefix: &TestPrefix, file: &std::path::Path, log: &std::path::Path) -> ChildGuard {
    let log = std::fs::File::create(log).expect("log");
    let mut cmd = command("hybrot", prefix);
    cmd.arg("up")
        .arg("--config")
        .arg(shipped_config("sim.toml"))
        .args(["--duration", "120", "--record"])
        .arg(file)
        .stdout(std::process::Stdio::null())
        .stderr(log);
    ChildGuard::new(cmd.spawn().expect("hybrot up"))
}

/// Reads the health reports that arrived: notes the first from process `pid`
/// (it is up: ports open, in its loop), returns the first that shows it
/// processing input.
fn processing(
    health: &Input<StageHealth>,
    pid: i32,
    first: &mut Option<StageHealth>,
) -> Option<StageHealth> {
    while let Some(h) = health.receive().ok()? {
        if h.pid != pid as u32 {
            continue;
        }
        first.get_or_insert(h);
        if h.messages_in > 0 {
            return Some(h);
        }
    }
    None
}

#[test]
fn every_stage_killed_in_turn_comes_back_and_the_recording_keeps_every_sample() {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("run.mcap");
    let prefix = TestPrefix::new("rst");
    let supervisor = spawn_up(&prefix, &file, &dir.path().join("up.log"));
    let register = hybrot_cards::simulated::OutputRegister::open(&prefix).expect("register");
    let on = eventually(Duration::from_secs(60), || {
        (register.volts(0) != 0.0).then_some(())
    });
    assert!(on.is_some(), "no pulse was ever written");

    let ipc = Ipc::open("restart-test", &prefix).expect("node");
    // Acquisition last: the loop must close again after it.
    let mut order: Vec<Stage> = Stage::ALL
        .into_iter()
        .filter(|s| *s != Stage::Acquire)
        .collect();
    order.push(Stage::Acquire);
    let mut kills = Vec::new();
    for &stage in &order {
        let health = ipc
            .input_from_now::<StageHealth>(&service::health(stage.name()), Rate::Health)
            .expect("health");
        let old = holder(&prefix, stage).expect("the stage runs");
        let t_kill = monotonic_ns();
        // SAFETY: kills a stage of this test's own pipeline.
        unsafe { libc::kill(old, libc::SIGKILL) };
        // The stage runs until the signal lands: a stall of this thread between
        // the two clock reads (this VM stalls for tens of ms) lets it acquire on.
        let t_signalled = monotonic_ns();
        let new = eventually(Duration::from_secs(30), || {
            holder(&prefix, stage).filter(|&p| p != old)
        })
        .unwrap_or_else(|| panic!("hybrot-{} did not come back", stage.name()));
        let mut first = None;
        let report = eventually(Duration::from_secs(30), || {
            processing(&health, new, &mut first)
        })
        .unwrap_or_else(|| panic!("hybrot-{} came back but does not process", stage.name()));
        let ms = |h: &StageHealth| h.t_ns.saturating_sub(t_kill) as f64 / 1e6;
        let back_ms = ms(first.as_ref().unwrap_or(&report));
        // Health goes out once a second: "processing" is known to that precision.
        eprintln!(
            "hybrot-{}: killed; up again {back_ms:.0} ms later, seen processing {:.0} ms later",
            stage.name(),
            ms(&report)
        );
        assert_eq!(report.restarts, 1, "{}", stage.name());
        kills.push((stage, t_kill, t_signalled, back_ms));
    }
    // Let the loop close again after acquisition's restart: current flows.
    let t_last = monotonic_ns();
    let again = eventually(Duration::from_secs(30), || {
        (register.volts(0) != 0.0).then_some(())
    });
    assert!(again.is_some(), "no pulse after the restarts");
    signal(supervisor.child(), libc::SIGINT);
    let out = wait_with_limit(supervisor.take(), Duration::from_secs(60));
    let log = std::fs::read_to_string(dir.path().join("up.log")).unwrap_or_default();
    assert!(out.status.success(), "{log}");
    for &stage in &order {
        assert!(
            log.contains(&format!(
                "hybrot-{} exited (signal: 9 (SIGKILL)); restarting it",
                stage.name()
            )),
            "{log}"
        );
    }

    let segments = hybrot_recording::segments_of(&file);
    assert_eq!(segments.len(), 2, "{segments:?}");
    let rec = hybrot_recording::read_run(&file).expect("the run");
    // Every sample once, in order, and one gap: acquisition's restart.
    let names = rec.run_info.as_ref().expect("run info").channels.clone();
    let (index, _) = rec.channel_arrays(&names).expect("samples");
    let gaps: Vec<(u64, u64)> = index
        .windows(2)
        .filter(|w| w[1] != w[0] + 1)
        .map(|w| (w[0], w[1]))
        .collect();
    assert_eq!(gaps.len(), 1, "gaps {gaps:?}");
    let (before, after) = gaps[0];
    let acquire_kill = kills.iter().find(|k| k.0 == Stage::Acquire).unwrap();
    let (t_acquire_kill, t_acquire_signalled) = (acquire_kill.1, acquire_kill.2);
    let time_of = |sample: u64| {
        rec.samples
            .iter()
            .find(|b| b.first_sample <= sample && sample < b.first_sample + u64::from(b.count))
            .map(|b| {
                let n = u64::from(b.count).max(2) - 1;
                b.t_first_ns + (b.t_acq_ns - b.t_first_ns) * (sample - b.first_sample) / n
            })
            .expect("sample time")
    };
    let (t_before, t_after) = (time_of(before), time_of(after));
    // The last sample before the gap was taken before the kill had landed, the
    // first after it once acquisition was back.
    assert!(
        t_before <= t_acquire_signalled && t_acquire_kill <= t_after,
        "gap from {t_before} to {t_after} ns, kill sent {t_acquire_kill}..{t_acquire_signalled} ns"
    );
    // The index follows the time elapsed: the gap's length in samples is its
    // length in time, within a few periods (the clock grid is shared).
    let period_ns = 1e9 / rec.run_info.as_ref().unwrap().sample_rate_hz;
    let gap_in_time = (t_after - t_before) as f64 / period_ns;
    let gap_in_samples = (after - before) as f64;
    assert!(
        (gap_in_time - gap_in_samples).abs() <= 20.0,
        "gap of {gap_in_samples} samples over {gap_in_time:.0} periods"
    );
    eprintln!(
        "acquisition's restart: a gap of {} samples ({:.0} ms)",
        after - before - 1,
        (t_after - t_before) as f64 / 1e6
    );
    // Events: strictly increasing seq and onsets (the restarted FSM took over).
    for w in rec.events.windows(2) {
        assert!(w[1].seq > w[0].seq, "{:?} then {:?}", w[0].seq, w[1].seq);
        assert!(w[1].onset_sample > w[0].onset_sample);
    }
    assert!(
        rec.events.iter().any(|e| e.t_pub_ns > t_last),
        "no event after the restarts"
    );
    // Every stage's health says it was restarted once.
    for &stage in &order {
        let max = rec.health[stage.name()]
            .iter()
            .map(|h| h.restarts)
            .max()
            .unwrap_or(0);
        assert_eq!(max, 1, "{}", stage.name());
    }
    // Inject's death: the guard's 0 V, after the kill.
    let t_inject_kill = kills.iter().find(|k| k.0 == Stage::Inject).unwrap().1;
    let guard: Vec<_> = rec.outputs.iter().filter(|o| o.reason == "guard").collect();
    assert_eq!(guard.len(), 1, "{guard:?}");
    assert_eq!(guard[0].volts, 0.0);
    assert!(guard[0].t_write_ns >= t_inject_kill);
    eprintln!(
        "inject's death: output at 0 V {:.2} ms after the kill",
        (guard[0].t_write_ns - t_inject_kill) as f64 / 1e6
    );
    for (stage, _, _, back_ms) in &kills {
        // A liveness bound, not a speed test (the VM stalls): backoff or a lost
        // restart would take far longer.
        assert!(
            *back_ms < 10_000.0,
            "hybrot-{} took {back_ms} ms",
            stage.name()
        );
    }
}

/// A stage that stops responding (SIGSTOP: alive, its lock held, no health
/// report) is killed as hung once its health is five periods old, and started
/// again.
#[test]
fn a_hung_stage_is_killed_and_restarted() {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("hung.mcap");
    let prefix = TestPrefix::new("hung");
    let supervisor = spawn_up(&prefix, &file, &dir.path().join("up.log"));
    let up = eventually(Duration::from_secs(60), || {
        Stage::ALL
            .iter()
            .all(|s| liveness::is_alive(&prefix, *s).unwrap_or(false))
            .then_some(())
    });
    assert!(up.is_some(), "the pipeline did not come up");
    let old = holder(&prefix, Stage::Fsm).expect("fsm runs");
    // SAFETY: stops a stage of this test's own pipeline.
    unsafe { libc::kill(old, libc::SIGSTOP) };
    let new = eventually(Duration::from_secs(60), || {
        holder(&prefix, Stage::Fsm).filter(|&p| p != old)
    });
    assert!(new.is_some(), "the stopped fsm was not replaced");
    signal(supervisor.child(), libc::SIGINT);
    let out = wait_with_limit(supervisor.take(), Duration::from_secs(60));
    let log = std::fs::read_to_string(dir.path().join("up.log")).unwrap_or_default();
    assert!(out.status.success(), "{log}");
    assert!(
        log.contains("hybrot-fsm sent no health report for") && log.contains("killing it as hung"),
        "{log}"
    );
}
