//! `hybrot replay`: a recording through the real stage processes. The same
//! recording gives the same decisions at every speed and on every replay, and
//! a replay of a live run that lost nothing gives that run's decisions.

#![allow(clippy::expect_used, clippy::unwrap_used)] // tests fail loudly by design

use std::path::Path;
use std::time::Duration;

use hybrot_integration_tests::{command, run_with_limit, shipped_config, stderr, TestPrefix};
use hybrot_recording::{read_recording_strict, Recording};

/// What a run decided, without the times: events, intervals, outputs.
#[derive(Debug, PartialEq)]
struct Decisions {
    events: Vec<(u64, String, u64, u64)>,
    intervals: Vec<(u64, u64, u64, u64, String)>,
    outputs: Vec<(u64, String, String, Option<u64>, bool)>,
}

/// Decisions a live run shares with its replays, plus what depends on the
/// stage clocks (commands, the robot's steps), which only replays share.
#[derive(Debug, PartialEq)]
struct Clocked {
    commands: Vec<(u64, String, String, u64, Option<u64>)>,
    joints: Vec<(u64, String, String)>,
}

fn decisions(rec: &Recording) -> Decisions {
    Decisions {
        events: rec
            .events
            .iter()
            .map(|e| (e.seq, e.neuron.clone(), e.onset_sample, e.decided_sample))
            .collect(),
        intervals: rec
            .intervals
            .iter()
            .map(|i| {
                (
                    i.cycle_onset_sample,
                    i.py_onset_sample,
                    i.pd_onset_sample,
                    i.next_lp_onset_sample,
                    format!("{:.9} {:.9} {:.9}", i.period_s, i.lp_pd_s, i.py_pd_s),
                )
            })
            .collect(),
        outputs: rec
            .outputs
            .iter()
            .map(|o| {
                (
                    o.seq,
                    format!("{} {}", o.current_na, o.volts),
                    o.reason.clone(),
                    o.cause_onset_sample,
                    o.clamped,
                )
            })
            .collect(),
    }
}

fn clocked(rec: &Recording) -> Clocked {
    Clocked {
        commands: rec
            .commands
            .iter()
            .map(|c| {
                (
                    c.seq,
                    c.kind.clone(),
                    c.current_na.to_string(),
                    c.duration_ns,
                    c.cause_onset_sample,
                )
            })
            .collect(),
        joints: rec
            .joints
            .iter()
            .map(|j| {
                (
                    j.seq,
                    j.rotation.clone(),
                    format!(
                        "{} {} {} {} {}",
                        j.calibrated, j.hip_left_rad, j.hip_right_rad, j.knee1_rad, j.knee2_rad
                    ),
                )
            })
            .collect(),
    }
}

fn replay(input: &Path, speed: &str, out: &Path, tag: &str) -> Recording {
    let prefix = TestPrefix::new(tag);
    let mut cmd = command("hybrot", &prefix);
    cmd.arg("replay")
        .arg(input)
        .arg("--speed")
        .arg(speed)
        .arg("--config")
        .arg(shipped_config("sim.toml"))
        .arg("--record")
        .arg(out);
    let o = run_with_limit(cmd, Duration::from_secs(120));
    assert!(o.status.success(), "hybrot replay failed: {}", stderr(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("open loop, replay of"), "{stdout}");
    let rec = read_recording_strict(out).expect("the replay's recording");
    assert!(
        !rec.events.is_empty(),
        "the replay decided nothing:\n{stdout}\n{}",
        stderr(&o)
    );
    rec
}

fn sample_count(rec: &Recording) -> u64 {
    rec.samples.iter().map(|b| u64::from(b.count)).sum()
}

#[test]
fn replays_are_deterministic_at_every_speed_and_repeat_a_lossless_live_run() {
    let dir = tempfile::tempdir().expect("tempdir");
    let live_file = dir.path().join("live.mcap");
    {
        let prefix = TestPrefix::new("rplive");
        let mut cmd = command("hybrot", &prefix);
        cmd.arg("up")
            .arg("--config")
            .arg(shipped_config("sim.toml"))
            .arg("--duration")
            .arg("14")
            .arg("--record")
            .arg(&live_file);
        let o = run_with_limit(cmd, Duration::from_secs(90));
        assert!(o.status.success(), "hybrot up failed: {}", stderr(&o));
    }
    let live = read_recording_strict(&live_file).expect("live recording");
    let live_decisions = decisions(&live);
    assert!(
        live_decisions.events.len() >= 9 && !live_decisions.outputs.is_empty(),
        "the live run should have cycles and pulses (sim.toml is burst-triggered): {live_decisions:?}"
    );

    let fast = replay(&live_file, "max", &dir.path().join("max1.mcap"), "rpmax1");
    let again = replay(&live_file, "max", &dir.path().join("max2.mcap"), "rpmax2");
    let paced = replay(&live_file, "4", &dir.path().join("x4.mcap"), "rpx4");

    // Every sample went through, once, with its recorded index.
    let n = sample_count(&live);
    for r in [&fast, &again, &paced] {
        assert_eq!(sample_count(r), n);
        let mut next = live.samples[0].first_sample;
        for b in &r.samples {
            assert_eq!(
                b.first_sample, next,
                "a sample lost or repeated in the replay"
            );
            next += u64::from(b.count);
        }
        let info = r.run_info.as_ref().expect("/run/info");
        assert!(info.open_loop, "a replay says it is open loop");
        assert!(info.replay_of.ends_with("live.mcap"), "{}", info.replay_of);
        assert!(info.card.starts_with("replay "), "{}", info.card);
    }
    assert_eq!(fast.run_info.as_ref().unwrap().replay_speed, "max");
    assert_eq!(paced.run_info.as_ref().unwrap().replay_speed, "4");
    assert!(!live.run_info.as_ref().unwrap().open_loop);

    // The same input, the same decisions: on every replay and at every speed,
    // including the commands and the robot's steps that run on the sample clock.
    assert_eq!(decisions(&fast), decisions(&again));
    assert_eq!(decisions(&fast), decisions(&paced));
    assert_eq!(clocked(&fast), clocked(&again));
    assert_eq!(clocked(&fast), clocked(&paced));
    assert!(!clocked(&fast).joints.is_empty(), "the robot stepped");

    // Offline evaluation runs the stages' code: `hybrot evaluate --classifier`'s
    // re-sort of the recording decides what the replay's stages decided.
    let info = live.run_info.as_ref().expect("/run/info");
    let settings = hybrot_config::parse_for_analysis(&info.config_toml, &info.config_file)
        .expect("the recorded configuration");
    let offline = hybrot_sorting::offline::sort_recording(&live, &settings).expect("offline sort");
    let offline_events: Vec<(String, u64, u64)> = offline
        .onsets
        .iter()
        .map(|o| {
            (
                o.neuron.name().to_string(),
                o.onset_sample,
                o.decided_sample,
            )
        })
        .collect();
    let replay_events: Vec<(String, u64, u64)> = fast
        .events
        .iter()
        .map(|e| (e.neuron.clone(), e.onset_sample, e.decided_sample))
        .collect();
    assert_eq!(offline_events, replay_events);

    // A live run that lost nothing is repeated exactly (its heartbeats and robot
    // steps ran on the wall clock, so only the decisions compare).
    let lost: u64 = live
        .health
        .values()
        .flatten()
        .map(|h| h.drops)
        .max()
        .unwrap_or(0);
    let stats = hybrot_analysis::sample_clock_stats(&live).expect("samples");
    if lost == 0 && stats.missing == 0 {
        assert_eq!(decisions(&fast), live_decisions);
    } else {
        eprintln!(
            "the live run lost samples ({lost} drops, {} missing): its decisions are not \
             compared with the replay's",
            stats.missing
        );
    }
}

#[test]
fn replay_refuses_what_it_cannot_feed_with_exit_code_2() {
    let dir = tempfile::tempdir().expect("tempdir");
    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"not an mcap file at all").unwrap();
    let prefix = TestPrefix::new("rpbad");
    let mut cmd = command("hybrot", &prefix);
    cmd.arg("replay")
        .arg(&junk)
        .arg("--config")
        .arg(shipped_config("sim.toml"))
        .arg("--record")
        .arg(dir.path().join("out.mcap"));
    let o = run_with_limit(cmd, Duration::from_secs(30));
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));

    // A recording without the configuration's channels.
    let other = dir.path().join("other.mcap");
    {
        use hybrot_recording::{
            Record, RecordingWriter, RunInfoRecord, SamplesRecord, WriterOptions,
        };
        let mut w = RecordingWriter::create(&other, WriterOptions::default()).unwrap();
        w.write(
            &Record::RunInfo(RunInfoRecord {
                sample_rate_hz: 10_000.0,
                channels: vec!["pdn".into()],
                ..RunInfoRecord::default()
            }),
            0,
            0,
        )
        .unwrap();
        w.write(
            &Record::Samples(SamplesRecord {
                first_sample: 0,
                count: 2,
                t_first_ns: 0,
                t_acq_ns: 100_000,
                channels: [("pdn".to_string(), vec![0.0, 1.0])].into_iter().collect(),
            }),
            0,
            0,
        )
        .unwrap();
        w.finish().unwrap();
    }
    let mut cmd = command("hybrot", &prefix);
    cmd.arg("replay")
        .arg(&other)
        .arg("--config")
        .arg(shipped_config("sim.toml"))
        .arg("--record")
        .arg(dir.path().join("out2.mcap"));
    let o = run_with_limit(cmd, Duration::from_secs(30));
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("extracellular"), "{}", stderr(&o));
}
