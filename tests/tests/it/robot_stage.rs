//! The robot stage (`hybrot-robot`) in the real pipeline:
//! - `robot.kind = "udp"` against a fake robot on 127.0.0.1 speaking the
//!   NeuroBip's bytes: it receives one 9-byte message per FSM event, sends state
//!   datagrams, malformed and truncated ones among them; the recording's
//!   `/robot/state` carries exactly the valid ones, the bad ones are counted in
//!   the stage's health and the stage stays up;
//! - `robot.kind = "sim"` (the shipped sim.toml) with the rotated-label robot:
//!   `/robot/state` at >= 50 Hz for each of the two robots, and the real one walks.
//!   (The 60 s acceptance run is by hand: docs/robot.md, "Robot stage".)

#![allow(clippy::expect_used, clippy::unwrap_used)] // tests fail loudly by design

use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use hybrot_integration_tests::{command, run_with_limit, shipped_config, stderr, TestPrefix};
use hybrot_recording::{read_recording_strict, Recording};
use hybrot_robot_link::{codec, RobotDatagram};

/// sim.toml with a 0.6 s period and a 1 s normaliser calibration (events
/// sooner and more often), its `[robot]` section replaced by `robot`, and the
/// other `(from, to)` edits.
fn config(dir: &std::path::Path, robot: &str, edits: &[(&str, &str)]) -> std::path::PathBuf {
    let text = std::fs::read_to_string(shipped_config("sim.toml")).expect("sim.toml");
    let at = text
        .find("\n[robot]\n")
        .expect("sim.toml has a [robot] section");
    let mut text = format!("{}\n{robot}", &text[..at + 1]);
    for (from, to) in [
        ("mean_period_s = 1.0", "mean_period_s = 0.6"),
        ("calibration_s = 5.0", "calibration_s = 1.0"),
    ]
    .iter()
    .chain(edits)
    {
        assert!(text.contains(from), "sim.toml lacks `{from}`");
        text = text.replacen(from, to, 1);
    }
    let path = dir.join("robot.toml");
    std::fs::write(&path, text).expect("write config");
    path
}

fn up(
    prefix: &TestPrefix,
    config: &std::path::Path,
    record: &std::path::Path,
    secs: u32,
) -> std::process::Output {
    let mut cmd = command("hybrot", prefix);
    cmd.arg("up")
        .arg("--config")
        .arg(config)
        .args(["--duration", &secs.to_string(), "--record"])
        .arg(record);
    run_with_limit(cmd, Duration::from_secs(u64::from(secs) + 60))
}

/// The k-th valid state the fake robot sends (distinct, exactly representable values).
fn valid_state(k: u32) -> RobotDatagram {
    let k = f64::from(k);
    RobotDatagram {
        gyro_rad: k / 1024.0,
        servo_rad: [0.25 + k, -0.25 - k, 0.5 * k, -0.5 * k],
    }
}

#[test]
fn the_udp_link_talks_to_a_fake_robot_and_drops_bad_datagrams() {
    let dir = tempfile::tempdir().expect("tempdir");
    let fake = UdpSocket::bind("127.0.0.1:0").expect("fake robot socket");
    fake.set_read_timeout(Some(Duration::from_millis(50)))
        .expect("timeout");
    let fake_port = fake.local_addr().expect("address").port();
    // A free port for the stage to listen on (released just before it binds).
    let listen_port = UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .expect("free port")
        .port();
    let robot = format!(
        "[robot]\nkind = \"udp\"\ncpu = 0\n[robot.udp]\naddress = \"127.0.0.1:{fake_port}\"\n\
         listen_port = {listen_port}\n"
    );
    let cfg = config(dir.path(), &robot, &[]);
    let file = dir.path().join("udp.mcap");
    let prefix = TestPrefix::new("rbudp");

    // The fake robot: answers the first event with its states, bad ones among
    // them, then only listens.
    let stop = Arc::new(AtomicBool::new(false));
    let robot_thread = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let stage = format!("127.0.0.1:{listen_port}");
            let mut events: Vec<Vec<u8>> = Vec::new();
            let mut sent_valid = 0u32;
            let mut sent_bad = 0u32;
            let mut next_send = None::<Instant>;
            let mut buf = [0u8; 64];
            while !stop.load(Ordering::Relaxed) {
                if let Ok((n, _)) = fake.recv_from(&mut buf) {
                    events.push(buf[..n].to_vec());
                    next_send.get_or_insert_with(Instant::now);
                }
                let Some(at) = next_send else { continue };
                if sent_valid >= 40 || Instant::now() < at {
                    continue;
                }
                let good = codec::encode_state(&valid_state(sent_valid));
                fake.send_to(&good, &stage).expect("send a state");
                sent_valid += 1;
                let bad: Option<Vec<u8>> = match sent_valid % 4 {
                    // Truncated, one byte too many, a NaN servo, empty.
                    0 => Some(good[..39].to_vec()),
                    1 => Some([good.as_slice(), &[0]].concat()),
                    2 => {
                        let mut b = good;
                        b[24..32].copy_from_slice(&f64::NAN.to_be_bytes());
                        Some(b.to_vec())
                    }
                    _ => Some(Vec::new()),
                };
                if let Some(b) = bad {
                    fake.send_to(&b, &stage).expect("send a bad datagram");
                    sent_bad += 1;
                }
                next_send = Some(Instant::now() + Duration::from_millis(20));
            }
            (events, sent_valid, sent_bad)
        })
    };
    let out = up(&prefix, &cfg, &file, 10);
    stop.store(true, Ordering::Relaxed);
    let (events, sent_valid, sent_bad) = robot_thread.join().expect("fake robot");
    assert!(out.status.success(), "{}", stderr(&out));
    let rec: Recording = read_recording_strict(&file).expect("recording");

    // One 9-byte message per FSM event, the neuron and the deciding sample's time.
    assert!(
        rec.events.len() >= 10,
        "only {} FSM events",
        rec.events.len()
    );
    assert_eq!(events.len(), rec.events.len(), "messages vs FSM events");
    let rate = rec.run_info.as_ref().expect("run info").sample_rate_hz;
    let mut last = f64::NEG_INFINITY;
    for (bytes, e) in events.iter().zip(&rec.events) {
        assert_eq!(bytes.len(), codec::EVENT_LEN);
        let (neuron, t) = codec::decode_event(bytes).expect("a valid event");
        assert_eq!(neuron.name(), e.neuron, "event {}", e.seq);
        assert_eq!(t, e.decided_sample as f64 / rate, "event {}", e.seq);
        assert!(t >= last, "times go back: {t} after {last}");
        last = t;
    }

    // The valid states, in order, and nothing else.
    assert_eq!(sent_valid, 40, "the fake robot sent too few states");
    let states: Vec<_> = rec.robot_states.iter().collect();
    assert_eq!(states.len(), sent_valid as usize, "states recorded");
    for (k, s) in states.iter().enumerate() {
        let v = valid_state(k as u32);
        assert_eq!(s.gyro_rad, v.gyro_rad, "state {k}");
        assert_eq!(
            [
                s.servo_hip_left_rad,
                s.servo_hip_right_rad,
                s.servo_knee_left_rad,
                s.servo_knee_right_rad
            ],
            v.servo_rad,
            "state {k}"
        );
        assert_eq!((s.source.as_str(), s.rotation.as_str()), ("udp", "none"));
        assert!(s.x_m.is_nan() && s.y_m.is_nan() && s.distance_m.is_nan());
        assert!(!s.fallen);
        assert_eq!(s.joint_seq, None);
        assert!(s.trace.stamps.iter().any(|st| st.stage == "robot"));
    }
    // Every bad datagram counted; the stage never restarted.
    let health = rec.health.get("robot").expect("robot health");
    let h = health.last().expect("a robot health report");
    assert_eq!(h.drops, u64::from(sent_bad), "bad datagrams counted");
    assert_eq!(h.restarts, 0);
    assert!(!stderr(&out).contains("restarting it"), "{}", stderr(&out));
}

#[test]
fn the_simulated_robots_publish_at_50_hz_and_walk() {
    let dir = tempfile::tempdir().expect("tempdir");
    let sim = std::fs::read_to_string(shipped_config("sim.toml")).expect("sim.toml");
    let at = sim.find("\n[robot]\n").expect("[robot]");
    // The shipped [robot] section, and the rotated-label robot beside the real one.
    let cfg = config(
        dir.path(),
        &sim[at + 1..],
        &[("label_rotation = \"none\"", "label_rotation = \"forward\"")],
    );
    let file = dir.path().join("sim.mcap");
    let prefix = TestPrefix::new("rbsim");
    let out = up(&prefix, &cfg, &file, 20);
    assert!(out.status.success(), "{}", stderr(&out));
    let rec = read_recording_strict(&file).expect("recording");
    let robots = rec.robot_states();
    let names: Vec<&str> = robots.iter().map(|(r, _)| r.as_str()).collect();
    assert_eq!(names, ["none", "forward"]);
    for (rotation, states) in &robots {
        let span_s = (states[states.len() - 1].t_ns - states[0].t_ns) as f64 / 1e9;
        let rate = (states.len() - 1) as f64 / span_s;
        let max_x = states
            .iter()
            .map(|s| s.x_m)
            .fold(f64::NEG_INFINITY, f64::max);
        let max_d = states
            .iter()
            .map(|s| s.distance_m)
            .fold(f64::NEG_INFINITY, f64::max);
        let falls = states.last().map_or(0, |s| s.falls);
        eprintln!(
            "robot {rotation}: {} states over {span_s:.1} s = {rate:.1} Hz; max x {max_x:.3} m, \
             max distance {max_d:.3} m, {falls} falls",
            states.len()
        );
        assert!(span_s > 15.0, "{rotation}: states over {span_s} s only");
        assert!(rate >= 50.0, "{rotation}: {rate} Hz");
        assert!(states.iter().all(|s| s.source == "sim"));
        // The robot follows the control stage's joints.
        assert!(states.iter().filter(|s| s.joint_seq.is_some()).count() > states.len() / 2);
    }
    // The real labels' robot walks forward (+x) with the shipped genome, the
    // kinematic seed (about 0.37 m a minute open loop, docs/robot.md).
    let (_, real) = &robots[0];
    let max_d = real
        .iter()
        .map(|s| s.distance_m)
        .fold(f64::NEG_INFINITY, f64::max);
    assert!(max_d > 0.03, "the robot walked {max_d} m forward at most");
}
