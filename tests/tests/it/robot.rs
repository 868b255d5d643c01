//! The invariant-driven robot in the real pipeline: `hybrot up` on a short-period
//! synthetic preparation long enough for the controller's 10-cycle calibration, with
//! the rotated-label comparison robot beside the real one, then `hybrot invariants`
//! on the recording.

#![allow(clippy::expect_used, clippy::unwrap_used)] // tests fail loudly by design

use std::time::Duration;

use hybrot_integration_tests::{command, run_with_limit, shipped_config, stderr, TestPrefix};
use hybrot_recording::{read_recording_strict, JointsRecord, OscillatorsRecord};

/// sim.toml with a 0.6 s period whose CV (15 %) spreads the periods enough for a
/// meaningful R² over a dozen cycles, a 1 s normaliser calibration, and the
/// forward-rotated comparison robot, walking the kinematic seed.
fn short_period_config(dir: &std::path::Path) -> std::path::PathBuf {
    let mut text = std::fs::read_to_string(shipped_config("sim.toml")).expect("sim.toml");
    for (from, to) in [
        ("mean_period_s = 1.0", "mean_period_s = 0.6"),
        ("period_cv = 0.03", "period_cv = 0.15"),
        ("calibration_s = 5.0", "calibration_s = 1.0"),
        ("label_rotation = \"none\"", "label_rotation = \"forward\""),
    ] {
        assert!(text.contains(from), "sim.toml lacks `{from}`");
        text = text.replacen(from, to, 1);
    }
    // The amplitude checks below are for the thesis's kinematic seed, whatever
    // genome sim.toml ships.
    let genome = [
        "hip_frequency_hz",
        "hip_amplitude_deg",
        "knees_amplitude_deg",
        "phase_knee1_deg",
        "phase_knee2_deg",
    ];
    let mut pinned = String::new();
    for line in text
        .lines()
        .filter(|l| !genome.iter().any(|k| l.starts_with(k)))
    {
        pinned.push_str(line);
        pinned.push('\n');
        if line.trim() == "[control.robot]" {
            pinned.push_str(
                "hip_frequency_hz = 0.5\nhip_amplitude_deg = 15.0\nknees_amplitude_deg = 20.0\n\
                 phase_knee1_deg = -90.0\nphase_knee2_deg = -90.0\n",
            );
        }
    }
    let text = pinned;
    let path = dir.join("robot.toml");
    std::fs::write(&path, text).expect("write config");
    path
}

const RATE_HZ: f64 = 100.0;
const HIP_AMPLITUDE: f64 = 15.0 * std::f64::consts::PI / 180.0;
const KNEES_AMPLITUDE: f64 = 20.0 * std::f64::consts::PI / 180.0;

fn check_robot(rotation: &str, osc: &[&OscillatorsRecord], joints: &[&JointsRecord]) {
    assert!(
        osc.len() > 100,
        "{rotation}: only {} oscillator records",
        osc.len()
    );
    // One oscillator and one joint record per step, at about the control rate.
    assert!(
        (osc.len() as i64 - joints.len() as i64).abs() <= 2,
        "{rotation}: {} oscillator vs {} joint records",
        osc.len(),
        joints.len()
    );
    let span_s = (joints[joints.len() - 1].t_ns - joints[0].t_ns) as f64 / 1e9;
    let rate = (joints.len() - 1) as f64 / span_s;
    let gaps_ms: Vec<f64> = joints
        .windows(2)
        .map(|w| (w[1].t_ns - w[0].t_ns) as f64 / 1e6)
        .collect();
    let gaps = hybrot_analysis::Distribution::from_values(gaps_ms).unwrap();
    // The control stamp's recv_ns is the step's scheduled time: an absolute grid at
    // the control rate, whatever the wake-up jitter and VM stalls do to t_ns.
    let sched: Vec<f64> = joints
        .windows(2)
        .map(|w| (w[1].trace.stamps[0].recv_ns - w[0].trace.stamps[0].recv_ns) as f64 / 1e6)
        .collect();
    let sched = hybrot_analysis::Distribution::from_values(sched).unwrap();
    let late: Vec<f64> = joints
        .iter()
        .map(|j| (j.t_ns - j.trace.stamps[0].recv_ns) as f64 / 1e6)
        .collect();
    let late = hybrot_analysis::Distribution::from_values(late).unwrap();
    assert!(
        (sched.p50 - 1e3 / RATE_HZ).abs() < 1e-3,
        "{rotation}: scheduled step interval p50 {} ms",
        sched.p50
    );
    println!(
        "{rotation}: step lateness ms p50 {:.2} p90 {:.2} p99 {:.2} max {:.2}",
        late.p50, late.p90, late.p99, late.max
    );
    println!(
        "{rotation}: {} steps over {span_s:.2} s = {rate:.1} Hz; step interval ms p50 {:.2} \
         p90 {:.2} p99 {:.2} max {:.2}",
        joints.len(),
        gaps.p50,
        gaps.p90,
        gaps.p99,
        gaps.max
    );
    assert!(
        // VM stalls (tens of ms, several a second on the CI VM) cost steps: after
        // one the grid restarts instead of replaying them.
        (0.75 * RATE_HZ..=1.05 * RATE_HZ).contains(&rate),
        "{rotation}: {rate:.1} Hz"
    );
    for w in joints.windows(2) {
        assert!(w[1].seq > w[0].seq && w[1].t_ns > w[0].t_ns);
    }

    // Calibrated from the 10th cycle on, never before, with multiples 1 meanwhile.
    let first = osc.iter().position(|o| o.calibrated);
    let first = first.unwrap_or_else(|| panic!("{rotation}: never calibrated"));
    assert!(
        osc[first].cycles >= 10,
        "{rotation}: calibrated at {}",
        osc[first].cycles
    );
    assert!(osc[first..].iter().all(|o| o.calibrated));
    for o in &osc[..first] {
        assert!(o.cycles < 10 || o.cycles == osc[first].cycles);
        assert_eq!(o.frequency_multiple, 1.0);
        assert_eq!(o.hip.amplitude_multiple, 1.0);
    }
    println!(
        "{rotation}: calibrated at step {first} (cycle {}), final multiples f {:.3} a [{:.3}, {:.3}, {:.3}]",
        osc[first].cycles,
        osc[osc.len() - 1].frequency_multiple,
        osc[osc.len() - 1].hip.amplitude_multiple,
        osc[osc.len() - 1].knee1.amplitude_multiple,
        osc[osc.len() - 1].knee2.amplitude_multiple
    );

    // Joint targets within the amplitudes asked so far (r follows its target
    // critically damped, so allow a few % for the transient after a change).
    let (mut hip_max, mut knee_max) = (1.0_f64, 1.0_f64);
    for o in osc {
        assert!(o.dt_s > 0.0 && o.dt_s <= 0.1, "dt {}", o.dt_s);
        hip_max = hip_max.max(o.hip.amplitude_multiple);
        knee_max = knee_max.max(o.knee1.amplitude_multiple);
        assert_eq!(o.knee1.amplitude_multiple, o.knee2.amplitude_multiple);
        assert!(
            o.hip.r.abs() <= 1.05 * HIP_AMPLITUDE * hip_max,
            "hip r {}",
            o.hip.r
        );
        assert!(o.knee1.r.abs() <= 1.05 * KNEES_AMPLITUDE * knee_max);
        for s in [&o.hip, &o.knee1, &o.knee2] {
            assert!(s.theta.abs() <= s.r.abs() + s.x.abs() + 1e-12);
        }
    }
    for j in joints {
        assert_eq!(j.hip_left_rad, -j.hip_right_rad, "hip ±θ must mirror");
        assert!(j.hip_left_rad.abs() <= 1.05 * HIP_AMPLITUDE * hip_max);
        for k in [j.knee1_rad, j.knee2_rad] {
            assert!(k.abs() <= 1.05 * KNEES_AMPLITUDE * knee_max, "knee {k}");
        }
    }
}

#[test]
fn up_drives_the_invariant_robot_and_its_rotated_comparison() {
    let dir = tempfile::tempdir().expect("tempdir");
    let config = short_period_config(dir.path());
    let file = dir.path().join("robot.mcap");
    let prefix = TestPrefix::new("robot");
    let mut cmd = command("hybrot", &prefix);
    cmd.arg("up")
        .arg("--config")
        .arg(&config)
        .arg("--duration")
        .arg("16")
        .arg("--record")
        .arg(&file);
    let out = run_with_limit(cmd, Duration::from_secs(120));
    assert!(out.status.success(), "hybrot up failed: {}", stderr(&out));
    let rec = read_recording_strict(&file).expect("a cleanly stopped run reads strictly");
    println!("{} cycles on /control/intervals", rec.intervals.len());

    for rotation in ["none", "forward"] {
        let osc: Vec<_> = rec
            .oscillators
            .iter()
            .filter(|o| o.rotation == rotation)
            .collect();
        let joints: Vec<_> = rec
            .joints
            .iter()
            .filter(|j| j.rotation == rotation)
            .collect();
        check_robot(rotation, &osc, &joints);
    }
    let known = |r: &str| r == "none" || r == "forward";
    assert!(rec.oscillators.iter().all(|o| known(&o.rotation)));
    assert!(rec.joints.iter().all(|j| known(&j.rotation)));
    for topic in ["/control/oscillators", "/control/joints"] {
        assert!(
            rec.topics.get(topic).copied().unwrap_or(0) > 0,
            "{topic} missing"
        );
    }

    // The synthetic card makes LP-PD and PY-PD linear in the period (±3 ms jitter).
    for source in ["truth", "events"] {
        let mut inv = command("hybrot", &prefix);
        inv.arg("invariants")
            .arg(&file)
            .arg("--json")
            .arg("--source")
            .arg(source);
        let out = run_with_limit(inv, Duration::from_secs(30));
        assert!(
            out.status.success(),
            "hybrot invariants failed: {}",
            stderr(&out)
        );
        let r: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON report");
        let r2 = |key: &str| {
            r["intervals"]
                .as_array()
                .and_then(|a| a.iter().find(|f| f["key"] == key))
                .and_then(|f| f["r2"].as_f64())
                .unwrap_or(-1.0)
        };
        let cycles = r["cycles"].as_u64().unwrap_or(0);
        println!(
            "{source}: {cycles} cycles, period {:.3} ± {:.3} s, R² LP→PD {:.3}, PY→PD {:.3}, \
             LP-off→PD {:.3}, LP burst {:.3}, PD burst {:.3}",
            r["period"]["mean_s"].as_f64().unwrap_or(f64::NAN),
            r["period"]["sd_s"].as_f64().unwrap_or(f64::NAN),
            r2("lp_on_pd_on"),
            r2("py_on_pd_on"),
            r2("lp_off_pd_on"),
            r2("lp_burst"),
            r2("pd_burst"),
        );
        assert!(cycles >= 15, "{source}: only {cycles} cycles");
        assert_eq!(r["source"], source);
        // Truth: the onset jitter (±3 ms) against a 90 ms period spread.
        let bound = if source == "truth" { 0.95 } else { 0.8 };
        assert!(
            r2("lp_on_pd_on") > bound,
            "{source}: LP→PD R² {}",
            r2("lp_on_pd_on")
        );
        if source == "truth" {
            assert!(
                r2("py_on_pd_on") > bound,
                "{source}: PY→PD R² {}",
                r2("py_on_pd_on")
            );
        } else {
            // The threshold classifier's PY onset is LP's last spike + 40 ms (its LP
            // resistance), so PY→PD is LP-off→PD shifted by a constant: the same R².
            // LP-off→PD is not made linear by this card (0.75 in one run, above 0.8 in
            // earlier CI runs), so no absolute bound holds for it.
            assert!(
                (r2("py_on_pd_on") - r2("lp_off_pd_on")).abs() < 0.05,
                "events: PY→PD R² {} is not LP-off→PD's {}",
                r2("py_on_pd_on"),
                r2("lp_off_pd_on")
            );
        }
    }
}
