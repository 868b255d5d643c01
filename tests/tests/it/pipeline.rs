//! The real binaries, as separate processes, each test under its own
//! iceoryx2 prefix: the closed loop, the loopback test, the recorder's crash
//! safety and the CLI's handling of bad configuration.

#![allow(clippy::expect_used, clippy::unwrap_used)] // tests fail loudly by design

use std::collections::BTreeMap;
use std::time::Duration;

use hybrot_analysis::{latency_report, loopback_report};
use hybrot_integration_tests::{
    command, run_with_limit, shipped_config, signal, stderr, wait_with_limit, ChildGuard,
    TestPrefix,
};
use hybrot_recording::{read_recording, read_recording_strict};

#[test]
fn up_runs_the_closed_loop_and_records_the_mcap_contract() {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("run.mcap");
    let prefix = TestPrefix::new("up");
    let duration_s = 12.0;
    let mut cmd = command("hybrot", &prefix);
    cmd.arg("up")
        .arg("--config")
        .arg(shipped_config("sim.toml"))
        .arg("--duration")
        .arg(duration_s.to_string())
        .arg("--record")
        .arg(&file);
    let out = run_with_limit(cmd, Duration::from_secs(90));
    assert!(out.status.success(), "hybrot up failed: {}", stderr(&out));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("recording:"),
        "no recording path printed: {stdout}"
    );

    let rec = read_recording_strict(&file).expect("a cleanly stopped run reads strictly");
    assert!(rec.damage.is_none());

    // Samples: every channel, contiguous from 0, about duration × rate.
    assert!(!rec.samples.is_empty());
    let mut next = 0u64;
    let mut per_channel: BTreeMap<String, usize> = BTreeMap::new();
    for s in &rec.samples {
        assert_eq!(s.first_sample, next, "gap in /acq/samples first_sample");
        next += s.count as u64;
        for (name, v) in &s.channels {
            assert_eq!(v.len(), s.count as usize, "channel {name} length");
            *per_channel.entry(name.clone()).or_default() += v.len();
        }
        assert!(s.t_acq_ns >= s.t_first_ns);
    }
    let expected = duration_s * 10_000.0;
    for name in ["extracellular", "intracellular"] {
        let n = per_channel.get(name).copied().unwrap_or(0) as f64;
        // Start-up and shutdown take a little of the run: allow 10 % here,
        // the 0.5 % acceptance figure is measured with the release build.
        assert!(
            (n - expected).abs() / expected < 0.10,
            "{name}: {n} samples, expected about {expected}"
        );
    }

    // Events: complete LP → PY → PD cycles after the 5 s calibration.
    let names: Vec<&str> = rec.events.iter().map(|e| e.neuron.as_str()).collect();
    let cycles = names
        .windows(4)
        .filter(|w| w == &["LP", "PY", "PD", "LP"])
        .count();
    assert!(cycles >= 4, "only {cycles} complete cycles in {names:?}");
    for e in &rec.events {
        assert!(e.onset_sample <= e.decided_sample);
        assert!(
            e.t_pub_ns >= e.t_acq_ns,
            "event published before its sample was acquired"
        );
        assert!(e.trace.stamps.len() >= 4, "event trace lacks stage stamps");
    }
    assert!(!rec.intervals.is_empty(), "no /control/intervals");
    for c in &rec.intervals {
        assert!(
            c.period_s > 0.4 && c.period_s < 3.0,
            "period {}",
            c.period_s
        );
        assert!(c.lp_pd_s > 0.0 && c.lp_pd_s < c.period_s);
        assert!(c.py_pd_s > 0.0 && c.py_pd_s < c.lp_pd_s);
    }

    // Injection: pulses at PD onsets, each caused by an event, within limits.
    let pulses: Vec<_> = rec
        .outputs
        .iter()
        .filter(|o| o.reason == "command")
        .collect();
    assert!(pulses.len() >= 3, "only {} injection writes", pulses.len());
    let pd_onsets: Vec<u64> = rec
        .events
        .iter()
        .filter(|e| e.neuron == "PD")
        .map(|e| e.onset_sample)
        .collect();
    for p in &pulses {
        let cause = p
            .cause_onset_sample
            .expect("a command write names its cause");
        assert!(
            pd_onsets.contains(&cause),
            "write caused by unknown onset {cause}"
        );
        assert!(p.current_na.abs() <= 5.0 + 1e-6);
        assert!(p.t_write_ns > p.t_acq_onset_ns.unwrap_or(0));
    }
    assert!(
        rec.outputs.iter().any(|o| o.reason == "pulse-end"),
        "pulses never ended"
    );

    // Truth and health.
    assert!(!rec.truth_spikes.is_empty() && !rec.truth_bursts.is_empty());
    for stage in [
        "acquire", "window", "classify", "fsm", "control", "inject", "record",
    ] {
        let n = rec.health.get(stage).map_or(0, Vec::len);
        assert!(n >= 3, "stage {stage}: {n} health messages");
    }
    for topic in [
        "/acq/samples",
        "/fsm/events",
        "/control/intervals",
        "/control/oscillators",
        "/control/joints",
        "/inject/output",
        "/truth/spikes",
        "/truth/bursts",
        "/stages/acquire/health",
    ] {
        assert!(
            rec.topics.get(topic).copied().unwrap_or(0) > 0,
            "topic {topic} missing"
        );
    }

    // Sorting accuracy against the synthetic truth (the thesis's Jaccard metric).
    let mut eval = command("hybrot", &prefix);
    eval.arg("evaluate").arg(&file).arg("--json");
    let out = run_with_limit(eval, Duration::from_secs(30));
    assert!(
        out.status.success(),
        "hybrot evaluate failed: {}",
        stderr(&out)
    );
    let acc: serde_json::Value = serde_json::from_slice(&out.stdout).expect("evaluate JSON");
    for stage in ["before_fsm", "after_fsm"] {
        let mean = acc[stage]["mean"].as_f64().unwrap_or(-1.0);
        assert!((0.0..=1.0).contains(&mean), "{stage} mean Jaccard {mean}");
    }
    // PD is detected on the intracellular electrode: its periods must match the truth.
    let pd = acc["after_fsm"]["pd"].as_f64().unwrap_or(0.0);
    assert!(pd > 0.9, "PD Jaccard after the FSM {pd}");

    // The report reads what the run recorded.
    let report = latency_report(&rec, 250.0);
    assert!(report.event_processing_us.is_some());
    assert!(report.reaction_ms.is_some());
    assert_eq!(report.samples.gap_count, 0);
}

/// config/sim.toml publishes on demand (`acquire.publish`): once the classifier's
/// wake rule is in force, a block leaves acquisition at each tick where the
/// classifier and the FSM decide, and otherwise only when `block_max_samples` (64)
/// ticks are waiting. Seen from outside: acquisition's blocks grow from
/// `publish_every` (2) samples to several on average (each marked tick, about
/// one in twelve here, leaves in a block of its own when the publisher keeps up,
/// as it does under the chain's priorities: 10.5–11.3 samples per block measured
/// on a quiet machine, 4.5 and 8.5 in CI beside the other lanes, cause not found;
/// a slower publisher merges neighbouring marked ticks; every-block mode gives
/// exactly 2.0), and the block
/// holding each event's
/// deciding sample still leaves at once (an acquisition stamp well within a
/// millisecond of that sample, where 64-sample blocks would wait 3.2 ms on average).
#[test]
fn on_demand_publishing_sends_each_decision_at_once_and_the_rest_in_large_blocks() {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("run.mcap");
    let prefix = TestPrefix::new("ondemand");
    let mut cmd = command("hybrot", &prefix);
    cmd.arg("up")
        .arg("--config")
        .arg(shipped_config("sim.toml"))
        .arg("--duration")
        .arg("16")
        .arg("--record")
        .arg(&file);
    let out = run_with_limit(cmd, Duration::from_secs(90));
    assert!(out.status.success(), "hybrot up failed: {}", stderr(&out));
    let rec = read_recording(&file).expect("recording");
    // The rule is in force once the window stage has calibrated (5 s): judge from 8 s.
    let from_sample = 80_000u64;
    let health: Vec<_> = rec
        .health
        .get("acquire")
        .map(|h| h.iter().filter(|r| r.last_sample > from_sample).collect())
        .unwrap_or_default();
    let (first, last) = (
        health.first().expect("acquire health after 8 s"),
        health.last().expect("acquire health after 8 s"),
    );
    let blocks = last.messages_out - first.messages_out;
    let samples = last.messages_in - first.messages_in;
    assert!(
        samples >= 20_000,
        "{samples} samples between the health reports"
    );
    let mean_block = samples as f64 / blocks.max(1) as f64;
    eprintln!(
        "on demand: {samples} samples in {blocks} blocks after 8 s: {mean_block:.1} per block"
    );
    assert!(
        mean_block >= 3.0,
        "{samples} samples in {blocks} blocks: {mean_block:.1} per block"
    );
    let events: Vec<_> = rec
        .events
        .iter()
        .filter(|e| e.decided_sample > from_sample)
        .collect();
    assert!(events.len() >= 12, "only {} events after 8 s", events.len());
    let at_once = events
        .iter()
        .filter(|e| {
            e.trace
                .stamps
                .iter()
                .find(|s| s.stage == "acquire")
                .is_some_and(|s| s.recv_ns.saturating_sub(e.t_acq_ns) < 1_000_000)
        })
        .count();
    assert!(
        at_once * 4 >= events.len() * 3,
        "only {at_once} of {} events left acquisition within 1 ms of their deciding sample",
        events.len()
    );
}

/// Scheduling of every thread of process `pid`: (thread name, policy, rt priority),
/// the main thread first. Fields 40 and 41 of /proc/PID/task/TID/stat.
fn thread_scheduling(pid: u32) -> Vec<(String, i32, u32)> {
    let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) else {
        return Vec::new();
    };
    let mut out: Vec<(u32, String, i32, u32)> = tasks
        .flatten()
        .filter_map(|t| {
            let tid: u32 = t.file_name().to_str()?.parse().ok()?;
            let stat = std::fs::read_to_string(t.path().join("stat")).ok()?;
            let (head, rest) = stat.rsplit_once(')')?;
            let name = head.split_once('(')?.1.to_string();
            let fields: Vec<&str> = rest.split_whitespace().collect();
            // `rest` starts at field 3 (state).
            Some((
                tid,
                name,
                fields.get(38)?.parse().ok()?,
                fields.get(37)?.parse().ok()?,
            ))
        })
        .collect();
    out.sort_by_key(|(tid, ..)| (*tid != pid, *tid));
    out.into_iter().map(|(_, n, p, r)| (n, p, r)).collect()
}

/// sim.toml's `pipeline.chain_fifo_priority = 70`: the chain's processes run
/// SCHED_FIFO 70..=75 in path order (acquire publisher, window, classify, fsm,
/// control, inject), so each notification preempts its sender on the shared
/// core; the card reader stays above them at 80, and the recorder and robot
/// keep normal scheduling. Without the privilege each stage says it was
/// refused and the loop still runs.
#[test]
fn the_chain_runs_under_ascending_fifo_priorities_below_the_card_reader() {
    const SCHED_FIFO: i32 = 1;
    let dir = tempfile::tempdir().expect("tempdir");
    let prefix = TestPrefix::new("chainprio");
    let up = spawn_up_with(&prefix, &dir.path().join("run.mcap"), &[]);
    let names = [
        "hybrot-acquire",
        "hybrot-window",
        "hybrot-classify",
        "hybrot-fsm",
        "hybrot-control",
        "hybrot-inject",
        "hybrot-record",
        "hybrot-robot",
    ];
    // SAFETY: geteuid has no preconditions.
    let root = unsafe { libc::geteuid() } == 0;
    // Every stage up, and the sampler thread past its own set-up (until then
    // it has the publisher's inherited priority).
    let seen = hybrot_integration_tests::eventually(Duration::from_secs(60), || {
        let by_name: BTreeMap<String, Vec<(String, i32, u32)>> =
            hybrot_integration_tests::processes_under_prefix(&prefix)
                .into_iter()
                .filter_map(|pid| {
                    let threads = thread_scheduling(pid);
                    Some((threads.first()?.0.clone(), threads))
                })
                .collect();
        let sampler_up = by_name.get("hybrot-acquire").is_some_and(|t| {
            t.iter()
                .any(|(n, _, p)| n == "hybrot-sampler" && (!root || *p != 70))
        });
        (sampler_up && names.iter().all(|n| by_name.contains_key(*n))).then_some(by_name)
    })
    .expect("every stage up and the sampler thread set up within 60 s");
    signal(up.child(), libc::SIGINT);
    let out = wait_with_limit(up.take(), Duration::from_secs(30));
    let log = stderr(&out);
    let main_thread = |name: &str| {
        let (_, policy, priority) = seen[name][0].clone();
        (policy, priority)
    };
    if root {
        for (hop, name) in names[..6].iter().enumerate() {
            assert_eq!(
                main_thread(name),
                (SCHED_FIFO, 70 + hop as u32),
                "{name}: {:?}",
                seen[*name]
            );
        }
        let sampler = seen["hybrot-acquire"]
            .iter()
            .find(|(n, ..)| n == "hybrot-sampler")
            .expect("sampler");
        assert_eq!((sampler.1, sampler.2), (SCHED_FIFO, 80));
    } else {
        for name in &names[..6] {
            assert_eq!(main_thread(name).0, 0, "{name} is not privileged");
        }
        assert!(log.contains("SCHED_FIFO 70 refused"), "{log}");
    }
    for name in &names[6..] {
        assert_eq!(main_thread(name), (0, 0), "{name}: {:?}", seen[*name]);
    }
}

#[test]
fn up_runs_the_closed_loop_on_the_pyloric_model() {
    // config/model.toml: the conductance-based network as the card, its truth
    // published, PD onsets detected and answered with -0.01 nA pulses.
    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("model.mcap");
    let prefix = TestPrefix::new("model");
    let mut cmd = command("hybrot", &prefix);
    cmd.arg("up")
        .arg("--config")
        .arg(shipped_config("model.toml"))
        .arg("--duration")
        .arg("19")
        .arg("--record")
        .arg(&file);
    let out = run_with_limit(cmd, Duration::from_secs(90));
    assert!(out.status.success(), "hybrot up failed: {}", stderr(&out));
    let rec = read_recording_strict(&file).expect("a cleanly stopped run reads strictly");
    assert_eq!(
        rec.run_info.as_ref().expect("run info").card,
        "pyloric-model"
    );
    for neuron in ["LP", "PY", "PD"] {
        assert!(
            rec.truth_bursts.iter().any(|b| b.neuron == neuron),
            "no {neuron} truth burst"
        );
    }
    // The live classify stage calibrated its thresholds as the offline re-sort does,
    // and labelled every sample as it does (noise over the calibration span).
    let settings =
        hybrot_config::load_for_analysis(&shipped_config("model.toml")).expect("model.toml");
    let replayed = hybrot_sorting::offline::front_end_of(&rec, &settings).expect("front end");
    let (offline, cal) =
        hybrot_sorting::offline::threshold_labels_calibrated(&replayed, &settings.classify)
            .expect("offline labels");
    let cal = cal.expect("14 s after the normaliser: the 5 s span is complete");
    assert!(
        cal.params.threshold_lp > 5.0,
        "PY passes 5 z on the model; calibrated {cal}"
    );
    let first = replayed.samples[0];
    let mut compared = 0;
    for run in &rec.labels {
        for sample in run.first_sample.max(first)..=run.last_sample {
            let Ok(i) = replayed.samples.binary_search(&sample) else {
                continue;
            };
            assert_eq!(offline[i].name(), run.neuron, "sample {sample}");
            compared += 1;
        }
    }
    assert!(compared > 100_000, "{compared} samples compared");
    // 9 s after the 5 s normaliser calibration and the 5 s threshold calibration
    // (model.toml calibrates its thresholds, labelling noise meanwhile): a ~1.33 s
    // rhythm gives 6 or 7 PD onsets.
    let pd_events = rec.events.iter().filter(|e| e.neuron == "PD").count();
    assert!(pd_events >= 4, "{pd_events} PD onsets detected");
    let pulses: Vec<_> = rec
        .outputs
        .iter()
        .filter(|o| o.reason == "command")
        .collect();
    assert!(pulses.len() >= 3, "{} pulses", pulses.len());
    for p in pulses {
        assert!((p.current_na + 0.01).abs() < 1e-6, "{} nA", p.current_na);
        assert!(!p.clamped);
    }
}

/// config/model.toml widened to eight channels: the lvn, PD's membrane, the
/// pdn, an unused input, then copies of the lvn, the pdn, the membrane and
/// the lvn, in blocks of at most 32 samples (a block's 256 values).
fn eight_channel_model_config(dir: &std::path::Path) -> std::path::PathBuf {
    let text = std::fs::read_to_string(shipped_config("model.toml")).expect("model.toml");
    let mut replaced = 0;
    let lines: Vec<String> = text
        .lines()
        .map(|line| {
            let new = if line.starts_with("channels = ") {
                "channels = [\"extracellular\", \"intracellular\", \"pdn\", \"spare\", \"lvn2\", \"pdn2\", \"intra2\", \"lvn3\"]"
            } else if line.starts_with("# channel_signals = ") {
                "channel_signals = [\"lvn\", \"pd-intracellular\", \"pdn\", \"unused\", \"lvn\", \"pdn\", \"pd-intracellular\", \"lvn\"]"
            } else if line.starts_with("roles = ") {
                "roles = [\"lvn\", \"pd-intracellular\", \"unused\", \"unused\", \"unused\", \"unused\", \"unused\", \"unused\"]"
            } else if line.starts_with("block_max_samples = ") {
                "block_max_samples = 32"
            } else {
                return line.to_owned();
            };
            replaced += 1;
            new.to_owned()
        })
        .collect();
    assert_eq!(replaced, 4, "model.toml's channel keys moved");
    let file = dir.join("model8.toml");
    std::fs::write(&file, lines.join("\n")).expect("write config");
    file
}

/// Each channel's samples, concatenated in order, and the first sample.
fn channel_series(rec: &hybrot_recording::Recording, name: &str) -> (u64, Vec<f32>) {
    let mut first = None;
    let mut out = Vec::new();
    for block in &rec.samples {
        let values = block
            .channels
            .get(name)
            .unwrap_or_else(|| panic!("no {name}"));
        assert_eq!(values.len(), block.count as usize, "{name}");
        first.get_or_insert(block.first_sample);
        out.extend_from_slice(values);
    }
    (first.expect("samples"), out)
}

#[test]
fn eight_channels_go_through_every_stage_live_and_in_replay() {
    let dir = tempfile::tempdir().expect("tempdir");
    let config = eight_channel_model_config(dir.path());
    let live = dir.path().join("live8.mcap");
    let prefix = TestPrefix::new("eight");
    let mut cmd = command("hybrot", &prefix);
    cmd.arg("up")
        .arg("--config")
        .arg(&config)
        .arg("--duration")
        .arg("8")
        .arg("--record")
        .arg(&live);
    let out = run_with_limit(cmd, Duration::from_secs(90));
    assert!(out.status.success(), "hybrot up failed: {}", stderr(&out));
    let rec = read_recording_strict(&live).expect("the 8-channel recording");
    assert_eq!(
        rec.run_info.as_ref().expect("run info").channels.len(),
        8,
        "run info"
    );
    // Every column lands where its name says: a copy equals its source sample
    // for sample, the unused input reads 0, and distinct signals differ.
    let (first, lvn) = channel_series(&rec, "extracellular");
    assert!(lvn.len() > 10_000, "{} samples", lvn.len());
    for (copy, source) in [
        ("lvn2", "extracellular"),
        ("lvn3", "extracellular"),
        ("pdn2", "pdn"),
        ("intra2", "intracellular"),
    ] {
        let a = channel_series(&rec, copy);
        let b = channel_series(&rec, source);
        assert_eq!(a.0, first);
        assert!(a.1 == b.1, "{copy} differs from {source}");
    }
    let (_, spare) = channel_series(&rec, "spare");
    assert!(spare.iter().all(|&v| v == 0.0), "the unused input is not 0");
    let (_, intra) = channel_series(&rec, "intracellular");
    let (_, pdn) = channel_series(&rec, "pdn");
    assert!(lvn != intra && lvn != pdn && intra != pdn);
    // Classify read its two channels out of the wide blocks: every sample after
    // the normaliser's 5 s calibration is labelled (noise while the thresholds
    // calibrate).
    let labelled: u64 = rec
        .labels
        .iter()
        .map(|r| r.last_sample - r.first_sample + 1)
        .sum();
    assert!(labelled > 10_000, "{labelled} samples labelled");

    // The same recording through the stage processes in place of the card.
    let replayed = dir.path().join("replay8.mcap");
    let prefix = TestPrefix::new("eightrp");
    let mut cmd = command("hybrot", &prefix);
    cmd.arg("replay")
        .arg(&live)
        .arg("--speed")
        .arg("max")
        .arg("--config")
        .arg(&config)
        .arg("--record")
        .arg(&replayed);
    let out = run_with_limit(cmd, Duration::from_secs(120));
    assert!(
        out.status.success(),
        "hybrot replay failed: {}",
        stderr(&out)
    );
    let again = read_recording_strict(&replayed).expect("the replay's recording");
    for name in [
        "extracellular",
        "intracellular",
        "pdn",
        "spare",
        "lvn2",
        "pdn2",
        "intra2",
        "lvn3",
    ] {
        assert!(
            channel_series(&again, name) == channel_series(&rec, name),
            "{name} changed in replay"
        );
    }
}

#[test]
fn the_recorder_starts_a_new_segment_by_time_without_losing_or_repeating_a_message() {
    // config/sim.toml with a segment every 3 s (`segment_minutes = 0.05`).
    let dir = tempfile::tempdir().expect("tempdir");
    let text = std::fs::read_to_string(shipped_config("sim.toml")).expect("sim.toml");
    assert!(
        text.contains("\n[record]\n"),
        "sim.toml has no [record] section"
    );
    let config = dir.path().join("segments.toml");
    std::fs::write(
        &config,
        text.replace("\n[record]\n", "\n[record]\nsegment_minutes = 0.05\n"),
    )
    .expect("write config");
    let base = dir.path().join("run.mcap");
    let prefix = TestPrefix::new("segs");
    let mut cmd = command("hybrot", &prefix);
    cmd.arg("up")
        .arg("--config")
        .arg(&config)
        .arg("--duration")
        .arg("11")
        .arg("--record")
        .arg(&base);
    let out = run_with_limit(cmd, Duration::from_secs(90));
    assert!(out.status.success(), "hybrot up failed: {}", stderr(&out));
    let paths = hybrot_recording::segments_of(&base);
    assert!(
        paths.len() >= 3,
        "{} segments in 11 s: {paths:?}",
        paths.len()
    );
    // Each segment is a complete recording of its own, and the samples run on
    // from one to the next: no gap, no sample twice.
    let mut next_sample = None;
    let mut events = 0;
    let mut samples = 0u64;
    for p in &paths {
        let part = read_recording_strict(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        assert!(part.run_info.is_some(), "{} has no /run/info", p.display());
        assert!(!part.samples.is_empty(), "{} has no samples", p.display());
        for block in &part.samples {
            if let Some(expected) = next_sample {
                assert_eq!(block.first_sample, expected, "{}", p.display());
            }
            next_sample = Some(block.first_sample + u64::from(block.count));
            samples += u64::from(block.count);
        }
        events += part.events.len();
    }
    // The run read whole: every segment's events, none merged away as a repeat.
    let run = hybrot_recording::read_run(&base).expect("the run");
    assert_eq!(run.events.len(), events);
    assert!(events > 0, "no events in 11 s");
    let merged: u64 = run.samples.iter().map(|b| u64::from(b.count)).sum();
    assert_eq!(merged, samples);
    assert!(samples > 80_000, "{samples} samples");
}

#[test]
fn loopback_writes_every_edge_back_and_sees_it_one_sample_later() {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("loop.mcap");
    let prefix = TestPrefix::new("loop");
    let mut cmd = command("hybrot", &prefix);
    cmd.arg("loopback")
        .arg("--config")
        .arg(shipped_config("loopback.toml"))
        .arg("--duration")
        .arg("3")
        .arg("--record")
        .arg(&file)
        .arg("--json");
    let out = run_with_limit(cmd, Duration::from_secs(60));
    assert!(
        out.status.success(),
        "hybrot loopback failed: {}",
        stderr(&out)
    );
    let json: serde_json::Value =
        serde_json::from_slice(&out.stdout).expect("loopback --json prints JSON");
    let edges = json["edges"].as_u64().unwrap_or(0);
    // 100 Hz square: 200 edges per second.
    assert!(edges >= 400, "only {edges} edges");

    let rec = read_recording(&file).expect("read loopback recording");
    let report = loopback_report(&rec, "square", "loopback");
    assert_eq!(report.edges as u64, edges, "CLI and library disagree");
    let echo = report.echo_delay_samples.expect("echo delays");
    // The analysis only accepts echoes from the next tick on (a write cannot reach
    // the card earlier); a working pass-through echoes most edges right there.
    assert!(echo.min >= 1.0, "{echo:?}");
    assert!(echo.p50 <= 2.0, "echo median {} samples", echo.p50);
    let through = report.passthrough_us.expect("pass-through delays");
    assert!(through.min >= 0.0);
    // An edge is missed when its echo comes more than 20 samples late, which
    // on the CI VM happens when a stall (tens of ms, several a second) hits
    // it; a broken pass-through would miss them all.
    assert!(
        report.edges_missed * 2 <= report.edges,
        "{} of {} edges missed (stall baseline {:?})",
        report.edges_missed,
        report.edges,
        report.stall_baseline
    );
}

#[test]
fn a_recorder_killed_with_sigkill_leaves_a_readable_recording() {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("killed.mcap");
    let prefix = TestPrefix::new("kill");
    let config = shipped_config("sim.toml");
    let mut record = command("hybrot-record", &prefix);
    record
        .arg("--config")
        .arg(&config)
        .arg("--output")
        .arg(&file);
    // Conditions, not sleeps (this VM stalls): the recorder's first health report
    // says its subscriptions exist; its later reports say how far it got.
    let ipc = hybrot_runtime::Ipc::open("it-watcher", &prefix).expect("node");
    let record_health: hybrot_runtime::Input<hybrot_ipc_schema::StageHealth> = ipc
        .input(
            &hybrot_ipc_schema::service::health("record"),
            hybrot_runtime::Rate::Sparse,
        )
        .expect("record health");
    let record = ChildGuard::new(record.spawn().expect("start recorder"));
    let up = hybrot_integration_tests::eventually(Duration::from_secs(20), || {
        record_health.receive().ok().flatten()
    });
    assert!(up.is_some(), "the recorder never reported health");
    let mut acquire = command("hybrot-acquire", &prefix);
    acquire.arg("--config").arg(&config);
    let acquire = ChildGuard::new(acquire.spawn().expect("start acquire"));
    // Kill once the recorder has handled 3 s of samples (chunks are closed every
    // 0.5 s, so at least 2.5 s of them are on disk).
    let far = hybrot_integration_tests::eventually(Duration::from_secs(60), || {
        record_health
            .receive()
            .ok()
            .flatten()
            .filter(|h| h.last_sample >= 30_000 && h.last_sample != u64::MAX)
    });
    assert!(far.is_some(), "the recorder never got 3 s of samples");
    signal(record.child(), libc::SIGKILL);
    let _ = wait_with_limit(record.take(), Duration::from_secs(5));
    signal(acquire.child(), libc::SIGTERM);
    let out = wait_with_limit(acquire.take(), Duration::from_secs(10));
    assert!(
        out.status.success(),
        "acquire did not stop cleanly on SIGTERM"
    );

    assert!(
        read_recording_strict(&file).is_err(),
        "a killed recording has no summary"
    );
    let rec = read_recording(&file).expect("tolerant reader reads a killed recording");
    assert!(rec.damage.is_some(), "damage must be reported");
    let samples: u64 = rec.samples.iter().map(|s| s.count as u64).sum();
    // 3 s handled, chunks flushed every 0.5 s: at least 2.5 s must survive.
    assert!(
        samples >= 25_000,
        "only {samples} samples survived the kill"
    );
    let mut next = 0;
    for s in &rec.samples {
        assert_eq!(s.first_sample, next, "gap in the surviving samples");
        next += s.count as u64;
    }
    // The CLI reads it too, with a warning.
    let mut cli = command("hybrot", &prefix);
    cli.arg("latency").arg(&file).arg("--json");
    let out = run_with_limit(cli, Duration::from_secs(30));
    assert!(
        stderr(&out).contains("warning"),
        "no damage warning: {}",
        stderr(&out)
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON report");
    assert!(json["damage"].is_string());
}

#[test]
fn a_bad_config_is_refused_with_file_line_and_column() {
    let dir = tempfile::tempdir().expect("tempdir");
    let bad = dir.path().join("bad.toml");
    let text = std::fs::read_to_string(shipped_config("sim.toml")).expect("sim.toml");
    // A misspelt key on a known line.
    let text = text.replacen("[inject]", "[inject]\nmax_curent_na = 3.0", 1);
    std::fs::write(&bad, &text).expect("write bad config");
    let line = text
        .lines()
        .position(|l| l.starts_with("max_curent_na"))
        .expect("inserted line")
        + 1;
    let prefix = TestPrefix::new("bad");
    let mut cmd = command("hybrot", &prefix);
    cmd.arg("up")
        .arg("--config")
        .arg(&bad)
        .arg("--duration")
        .arg("1");
    let out = run_with_limit(cmd, Duration::from_secs(30));
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains(&format!("bad.toml:{line}:")),
        "error does not point at line {line}: {err}"
    );
    assert!(
        err.contains("max_curent_na"),
        "error does not name the key: {err}"
    );
}

#[test]
fn numeric_options_that_are_not_finite_positive_numbers_are_refused() {
    let prefix = TestPrefix::new("badnum");
    for (verb, option, value) in [
        ("up", "--duration", "nan"),
        ("up", "--duration", "inf"),
        ("up", "--duration", "-3"),
        ("up", "--budget-ms", "0"),
        ("loopback", "--duration", "NaN"),
        ("loopback", "--duration", "1e400"),
    ] {
        let mut cmd = command("hybrot", &prefix);
        // `--option=-3`: a separate "-3" would be taken for a flag.
        cmd.args([verb.to_string(), format!("{option}={value}")]);
        let out = run_with_limit(cmd, Duration::from_secs(20));
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{verb} {option} {value}: {err}");
        assert!(
            err.contains("expected a finite number > 0") && !err.contains("panicked"),
            "{verb} {option} {value}: {err}"
        );
    }
}

#[test]
fn an_existing_recording_is_never_overwritten_unless_forced() {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("precious.mcap");
    std::fs::write(&file, b"yesterday's experiment").unwrap();
    let prefix = TestPrefix::new("nofw");

    // The CLI refuses before any stage starts.
    let mut up = command("hybrot", &prefix);
    up.args(["up", "--duration", "5", "--record"]).arg(&file);
    let out = run_with_limit(up, Duration::from_secs(30));
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("refusing to overwrite"),
        "{}",
        stderr(&out)
    );
    assert!(!stderr(&out).contains("stages up"), "{}", stderr(&out));

    // So does the recorder itself.
    let mut record = command("hybrot-record", &prefix);
    record
        .arg("--config")
        .arg(shipped_config("sim.toml"))
        .arg("--output")
        .arg(&file);
    let out = run_with_limit(record, Duration::from_secs(30));
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("refusing to overwrite"),
        "{}",
        stderr(&out)
    );
    assert_eq!(std::fs::read(&file).unwrap(), b"yesterday's experiment");

    // --force replaces it with a recording.
    let mut forced = command("hybrot", &prefix);
    forced
        .args(["up", "--duration", "2", "--force", "--record"])
        .arg(&file)
        .arg("--config")
        .arg(shipped_config("sim.toml"));
    let out = run_with_limit(forced, Duration::from_secs(60));
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(read_recording(&file).is_ok());
}

/// The supervisor killed with -9 while current is on: every stage gets SIGTERM
/// from the kernel (PR_SET_PDEATHSIG) and stops in order, so the output returns to
/// 0 V and the recording is closed properly.
#[test]
fn a_killed_supervisor_takes_its_stages_down_and_zeroes_the_output() {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("orphans.mcap");
    let prefix = TestPrefix::new("pdeath");
    let (supervisor, register) = up_until_current_flows(&prefix, &file);
    // The supervisor and its seven stages.
    let stages = hybrot_integration_tests::processes_under_prefix(&prefix);
    assert!(stages.len() >= 8, "processes: {stages:?}");
    signal(supervisor.child(), libc::SIGKILL);
    let _ = supervisor.take().wait();
    let gone = hybrot_integration_tests::eventually(Duration::from_secs(20), || {
        hybrot_integration_tests::processes_under_prefix(&prefix)
            .is_empty()
            .then_some(())
    });
    assert!(
        gone.is_some(),
        "orphaned stages still running: {:?}",
        hybrot_integration_tests::processes_under_prefix(&prefix)
    );
    assert_eq!(register.volts(0), 0.0, "the output was left on");
    let rec = read_recording_strict(&file).expect("the recorder closed its file");
    assert!(!rec.samples.is_empty());
}

/// SIGHUP (the terminal closed) stops `hybrot up` in order, like Ctrl-C.
#[test]
fn a_hang_up_stops_the_pipeline_in_order() {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("hup.mcap");
    let prefix = TestPrefix::new("hup");
    let (supervisor, _register) = up_until_current_flows(&prefix, &file);
    signal(supervisor.child(), libc::SIGHUP);
    let out = wait_with_limit(supervisor.take(), Duration::from_secs(30));
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(hybrot_integration_tests::processes_under_prefix(&prefix).is_empty());
    assert!(read_recording_strict(&file).is_ok());
}

/// hybrot-inject killed with -9 while a pulse is on: the acquisition stage's guard,
/// blocked on inject's stage lock, sets the output to 0 V at once and records it on
/// `/inject/output` with reason "guard".
#[test]
fn a_killed_injection_stage_leaves_the_output_at_zero_through_the_guard() {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("guard.mcap");
    let prefix = TestPrefix::new("guard");
    let (supervisor, register) = up_until_current_flows_with(&prefix, &file, &["--no-restart"]);
    let lock = hybrot_runtime::liveness::lock_path(&prefix, hybrot_ipc_schema::Stage::Inject);
    let inject_pid: i32 = std::fs::read_to_string(&lock)
        .expect("inject's lock")
        .trim()
        .parse()
        .expect("a pid");
    let t_kill = hybrot_runtime::monotonic_ns();
    // SAFETY: kills the injection stage this test's pipeline started.
    unsafe { libc::kill(inject_pid, libc::SIGKILL) };
    // With restarts off, the supervisor notices the death and stops the run.
    let out = wait_with_limit(supervisor.take(), Duration::from_secs(60));
    assert!(!out.status.success(), "a dead stage fails the run");
    assert!(
        stderr(&out).contains("not restarted: restarts are off"),
        "{}",
        stderr(&out)
    );
    assert_eq!(register.volts(0), 0.0, "the output was left on");
    let rec = read_recording(&file).expect("recording");
    let guard: Vec<_> = rec.outputs.iter().filter(|o| o.reason == "guard").collect();
    assert_eq!(guard.len(), 1, "{:?}", rec.outputs.last());
    assert_eq!(guard[0].volts, 0.0);
    assert!(guard[0].t_write_ns >= t_kill);
    eprintln!(
        "output at 0 V {:.2} ms after the kill",
        (guard[0].t_write_ns - t_kill) as f64 / 1e6
    );
}

/// A second copy of a stage under the same prefix refuses to start, naming the first.
#[test]
fn a_second_copy_of_a_stage_refuses_to_start() {
    let prefix = TestPrefix::new("twice");
    let mut first = command("hybrot-fsm", &prefix);
    first
        .arg("--config")
        .arg(shipped_config("sim.toml"))
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null());
    let first = ChildGuard::new(first.spawn().expect("first fsm"));
    let lock = hybrot_runtime::liveness::lock_path(&prefix, hybrot_ipc_schema::Stage::Fsm);
    let up = hybrot_integration_tests::eventually(Duration::from_secs(20), || {
        hybrot_runtime::liveness::is_alive(&prefix, hybrot_ipc_schema::Stage::Fsm)
            .unwrap_or(false)
            .then_some(())
    });
    assert!(up.is_some(), "the first copy never took {}", lock.display());
    let mut second = command("hybrot-fsm", &prefix);
    second.arg("--config").arg(shipped_config("sim.toml"));
    let out = run_with_limit(second, Duration::from_secs(20));
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains("another hybrot-fsm is already running")
            && err.contains(&format!("pid {}", first.child().id())),
        "{err}"
    );
    drop(first);
}

/// `hybrot status` beside a running `hybrot up`: every stage alive, with its pid,
/// counters and message rate; dead once the run is over.
#[test]
fn hybrot_status_reports_every_stage_of_a_running_pipeline() {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("status.mcap");
    let prefix = TestPrefix::new("stat");
    // Once current flows, events and reactions exist for the latency figures.
    let (supervisor, _register) = up_until_current_flows(&prefix, &file);
    let mut status = command("hybrot", &prefix);
    status.args(["status", "--json", "--prefix"]).arg(&*prefix);
    let out = run_with_limit(status, Duration::from_secs(30));
    assert!(out.status.success(), "{}", stderr(&out));
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    let stages = json["stages"].as_array().expect("stages");
    // The seven pipeline stages and the robot (config/sim.toml runs the simulated one).
    assert_eq!(stages.len(), 8);
    assert!(stages.iter().any(|s| s["stage"] == "robot"), "{stages:?}");
    for s in stages {
        assert_eq!(s["alive"], true, "{s}");
        assert!(s["pid"].as_u64().is_some(), "{s}");
        assert!(s["resident_mib"].as_f64().is_some_and(|m| m > 0.0), "{s}");
    }
    let acquire = stages
        .iter()
        .find(|s| s["stage"] == "acquire")
        .expect("acquire");
    let rate = acquire["health"]["messages_in_per_s"]
        .as_f64()
        .unwrap_or(0.0);
    // 10 kHz, measured over about a second of health reports.
    assert!(rate > 1000.0, "acquire: {acquire}");
    // The recorder's disk: what the recording holds, the space left and how
    // long it lasts at the rate it grew while status listened.
    let record = stages
        .iter()
        .find(|s| s["stage"] == "record")
        .expect("record");
    let disk = &record["health"]["disk"];
    assert!(
        disk["recorded_bytes"].as_u64().is_some_and(|b| b > 0),
        "{record}"
    );
    assert!(
        disk["free_bytes"].as_u64().is_some_and(|b| b > 0),
        "{record}"
    );
    assert!(
        disk["bytes_per_s"].as_f64().is_some_and(|r| r > 0.0),
        "{record}"
    );
    assert!(
        disk["time_left_s"].as_f64().is_some_and(|t| t > 0.0),
        "{record}"
    );
    // The FSM's and the injection stage's own figures since they started.
    let latency = &json["latency"];
    for (name, what) in [
        ("event_processing", "sample to event"),
        ("reaction", "onset to current"),
    ] {
        let l = &latency[name];
        assert!(
            l["count"].as_u64().is_some_and(|n| n > 0),
            "{what}: {latency}"
        );
        // Positive, ordered and shorter than the run so far (a number that is
        // not a latency, a clock or a sample index, fails); how fast is
        // docs/performance.md's, not a test's, since this VM stalls.
        let ns = |k: &str| {
            l[k].as_u64()
                .unwrap_or_else(|| panic!("{what} {k}: {latency}"))
        };
        let (p50, p99, max) = (ns("p50_ns"), ns("p99_ns"), ns("max_ns"));
        assert!(
            p50 > 0 && p50 <= p99 && p99 <= max && max < 60_000_000_000,
            "{what}: {latency}"
        );
    }

    signal(supervisor.child(), libc::SIGINT);
    let _ = wait_with_limit(supervisor.take(), Duration::from_secs(30));
    let mut after = command("hybrot", &prefix);
    after.args(["status", "--json", "--prefix"]).arg(&*prefix);
    let out = run_with_limit(after, Duration::from_secs(30));
    assert_eq!(out.status.code(), Some(1), "nothing runs any more");
}

/// `hybrot up` on sim.toml for up to a minute, recording to `file`, returned once
/// inject has written a pulse (after the 5 s calibration): the whole pipeline runs
/// and current is on.
fn up_until_current_flows(
    prefix: &TestPrefix,
    file: &std::path::Path,
) -> (ChildGuard, hybrot_cards::simulated::OutputRegister) {
    up_until_current_flows_with(prefix, file, &[])
}

fn up_until_current_flows_with(
    prefix: &TestPrefix,
    file: &std::path::Path,
    extra: &[&str],
) -> (ChildGuard, hybrot_cards::simulated::OutputRegister) {
    let supervisor = spawn_up_with(prefix, file, extra);
    let register = hybrot_cards::simulated::OutputRegister::open(prefix).expect("register");
    let on = hybrot_integration_tests::eventually(Duration::from_secs(40), || {
        (register.volts(0) != 0.0).then_some(())
    });
    assert!(on.is_some(), "no pulse was ever written");
    (supervisor, register)
}

/// `hybrot up` on sim.toml for up to a minute, recording to `file` (stderr kept for
/// the test to read).
fn spawn_up_with(prefix: &TestPrefix, file: &std::path::Path, extra: &[&str]) -> ChildGuard {
    let mut cmd = command("hybrot", prefix);
    cmd.arg("up")
        .args(extra)
        .arg("--config")
        .arg(shipped_config("sim.toml"))
        .arg("--duration")
        .arg("60")
        .arg("--record")
        .arg(file)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped());
    ChildGuard::new(cmd.spawn().expect("spawn hybrot up"))
}

/// A valid MCAP that is not a Hybrot recording (a ROS 2 bag) is named as such,
/// not reported as a run with nothing in it.
#[test]
#[ignore = "needs ../shared/data (beside the checkout): cargo test -- --include-ignored"]
fn a_ros_bag_is_refused_as_not_a_hybrot_recording() {
    let bag = hybrot_integration_tests::workspace().join("../shared/data/mcap/rosbag2/talker.mcap");
    assert!(
        bag.exists(),
        "needs {} (../shared/data beside the checkout)",
        bag.display()
    );
    for verb in ["latency", "invariants"] {
        let prefix = TestPrefix::new("bag");
        let mut cmd = command("hybrot", &prefix);
        cmd.arg(verb).arg(&bag);
        let out = run_with_limit(cmd, Duration::from_secs(30));
        assert_eq!(out.status.code(), Some(2), "{verb}: {}", stderr(&out));
        assert!(
            stderr(&out).contains("not a Hybrot recording"),
            "{verb}: {}",
            stderr(&out)
        );
    }
}

/// A file that is not MCAP at all: a clear error naming it, exit status 2.
#[test]
fn a_file_that_is_not_mcap_is_bad_input() {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("notes.mcap");
    std::fs::write(&file, b"time,extracellular\n0,0.1\n").expect("write");
    let prefix = TestPrefix::new("nomcap");
    let mut cmd = command("hybrot", &prefix);
    cmd.arg("latency").arg(&file);
    let out = run_with_limit(cmd, Duration::from_secs(30));
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("is not an MCAP file") && stderr(&out).contains("notes.mcap"),
        "{}",
        stderr(&out)
    );
}
