//! The robot's CDR topics read by an independent decoder: the Python
//! `mcap-ros2-support` package, from the `ros2msg` schemas the writer stores,
//! must give back every field of every record written.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::Command;

use hybrot_recording::*;

const DECODE: &str = r#"
import json, math, sys
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

def plain(v):
    if isinstance(v, float):
        return repr(v) if math.isnan(v) or math.isinf(v) else v
    if isinstance(v, (list, tuple)):
        return [plain(x) for x in v]
    if hasattr(v, "__slots__"):
        return {k: plain(getattr(v, k)) for k in v.__slots__}
    return v

out = []
with open(sys.argv[1], "rb") as f:
    for schema, channel, message, decoded in make_reader(
        f, decoder_factories=[DecoderFactory()]
    ).iter_decoded_messages():
        out.append({"topic": channel.topic, "encoding": channel.message_encoding,
                    "schema": schema.name, "fields": plain(decoded)})
print(json.dumps(out))
"#;

fn trace(stages: &[&str]) -> TraceRecord {
    TraceRecord {
        origin_sample: 4_242,
        t_acq_ns: 123_456_789,
        stamps: stages
            .iter()
            .enumerate()
            .map(|(i, s)| StampRecord {
                stage: (*s).into(),
                recv_ns: 1_000 + i as u64,
                pub_ns: 2_000 + i as u64,
            })
            .collect(),
    }
}

fn records() -> Vec<Record> {
    let osc = |k: f64| OscillatorRecord {
        phase_rad: 0.5 * k,
        r: 0.25,
        x: -0.125 * k,
        theta: 0.375,
        amplitude_multiple: 1.0 + k,
    };
    let mut out = Vec::new();
    for i in 0..3u64 {
        out.push(Record::Oscillators(OscillatorsRecord {
            seq: i,
            rotation: ["none", "forward", "backward"][i as usize].into(),
            t_ns: 10 + i,
            dt_s: 0.01,
            cycles: i,
            calibrated: i > 0,
            frequency_multiple: 0.75 + i as f64,
            hip: osc(1.0),
            knee1: osc(2.0),
            knee2: osc(3.0),
            trace: trace(&["control"]),
        }));
        out.push(Record::Joints(JointsRecord {
            seq: i,
            rotation: "none".into(),
            t_ns: 10 + i,
            calibrated: i > 1,
            hip_left_rad: 0.125,
            hip_right_rad: -0.125,
            knee1_rad: if i == 2 { f64::NAN } else { 0.5 },
            knee2_rad: -0.5,
            trace: trace(&[]),
        }));
        out.push(Record::RobotState(RobotStateRecord {
            seq: i,
            rotation: "forward".into(),
            source: if i == 2 { "udp" } else { "sim" }.into(),
            t_ns: 20 + i,
            joint_seq: (i > 0).then_some(i * 7),
            fallen: i == 1,
            falls: i,
            gyro_rad: -0.25,
            servo_hip_left_rad: 0.1,
            servo_hip_right_rad: 0.2,
            servo_knee_left_rad: 0.3,
            servo_knee_right_rad: 0.4,
            x_m: if i == 2 { f64::NAN } else { 1.5 },
            y_m: 0.3,
            distance_m: 2.0 * i as f64,
            trace: trace(&["acquire", "classify", "fsm", "control", "robot"]),
        }));
    }
    out
}

fn f(v: &serde_json::Value) -> f64 {
    match v {
        serde_json::Value::String(s) if s == "nan" => f64::NAN,
        v => v.as_f64().expect("a number"),
    }
}

fn same_f64(a: f64, b: f64) -> bool {
    a == b || (a.is_nan() && b.is_nan())
}

fn check_trace(t: &TraceRecord, p: &serde_json::Value) {
    assert_eq!(p["origin_sample"], t.origin_sample);
    assert_eq!(p["t_acq_ns"], t.t_acq_ns);
    let stamps = p["stamps"].as_array().expect("stamps");
    assert_eq!(stamps.len(), t.stamps.len());
    for (s, q) in t.stamps.iter().zip(stamps) {
        assert_eq!(q["stage"], s.stage.as_str());
        assert_eq!(q["recv_ns"], s.recv_ns);
        assert_eq!(q["pub_ns"], s.pub_ns);
    }
}

fn check(record: &Record, p: &serde_json::Value) {
    let fields = |names: &[(&str, f64)]| {
        for (name, v) in names {
            assert!(same_f64(f(&p[*name]), *v), "{name}: {} vs {v}", p[*name]);
        }
    };
    match record {
        Record::Oscillators(o) => {
            assert_eq!(p["seq"], o.seq);
            assert_eq!(p["rotation"], o.rotation.as_str());
            assert_eq!(p["t_ns"], o.t_ns);
            assert_eq!(p["cycles"], o.cycles);
            assert_eq!(p["calibrated"], o.calibrated);
            fields(&[
                ("dt_s", o.dt_s),
                ("frequency_multiple", o.frequency_multiple),
            ]);
            for (name, osc) in [("hip", &o.hip), ("knee1", &o.knee1), ("knee2", &o.knee2)] {
                let q = &p[name];
                for (field, v) in [
                    ("phase_rad", osc.phase_rad),
                    ("r", osc.r),
                    ("x", osc.x),
                    ("theta", osc.theta),
                    ("amplitude_multiple", osc.amplitude_multiple),
                ] {
                    assert!(same_f64(f(&q[field]), v), "{name}.{field}");
                }
            }
            check_trace(&o.trace, &p["trace"]);
        }
        Record::Joints(j) => {
            assert_eq!(p["seq"], j.seq);
            assert_eq!(p["rotation"], j.rotation.as_str());
            assert_eq!(p["t_ns"], j.t_ns);
            assert_eq!(p["calibrated"], j.calibrated);
            fields(&[
                ("hip_left_rad", j.hip_left_rad),
                ("hip_right_rad", j.hip_right_rad),
                ("knee1_rad", j.knee1_rad),
                ("knee2_rad", j.knee2_rad),
            ]);
            check_trace(&j.trace, &p["trace"]);
        }
        Record::RobotState(r) => {
            assert_eq!(p["seq"], r.seq);
            assert_eq!(p["rotation"], r.rotation.as_str());
            assert_eq!(p["source"], r.source.as_str());
            assert_eq!(p["t_ns"], r.t_ns);
            assert_eq!(p["has_joint_seq"], r.joint_seq.is_some());
            assert_eq!(p["joint_seq"], r.joint_seq.unwrap_or(0));
            assert_eq!(p["fallen"], r.fallen);
            assert_eq!(p["falls"], r.falls);
            fields(&[
                ("gyro_rad", r.gyro_rad),
                ("servo_hip_left_rad", r.servo_hip_left_rad),
                ("servo_hip_right_rad", r.servo_hip_right_rad),
                ("servo_knee_left_rad", r.servo_knee_left_rad),
                ("servo_knee_right_rad", r.servo_knee_right_rad),
                ("x_m", r.x_m),
                ("y_m", r.y_m),
                ("distance_m", r.distance_m),
            ]);
            check_trace(&r.trace, &p["trace"]);
        }
        other => panic!("not a robot record: {other:?}"),
    }
}

#[test]
#[ignore = "needs python3 with the mcap packages (pip install mcap mcap-ros2-support): cargo test -- --include-ignored"]
fn python_decodes_the_robot_topics_field_for_field() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("robot.mcap");
    let records = records();
    let mut writer = RecordingWriter::create(&path, WriterOptions::default()).expect("create");
    for (i, r) in records.iter().enumerate() {
        writer.write(r, i as u64, i as u64).expect("write");
    }
    writer.finish().expect("finish");

    let out = Command::new("python3")
        .arg("-c")
        .arg(DECODE)
        .arg(&path)
        .output()
        .expect("python3 runs (pip install mcap mcap-ros2-support)");
    assert!(
        out.status.success(),
        "the Python decoder failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let decoded: Vec<serde_json::Value> = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(decoded.len(), records.len());
    for (record, d) in records.iter().zip(&decoded) {
        assert_eq!(d["topic"], record.topic().as_str());
        assert_eq!(d["encoding"], "cdr");
        check(record, &d["fields"]);
    }
    // And the Rust reader gives back the same records (NaN equal to NaN).
    let rec = read_recording_strict(&path).expect("read");
    let back: Vec<String> = rec
        .oscillators
        .iter()
        .map(|r| format!("{r:?}"))
        .chain(rec.joints.iter().map(|r| format!("{r:?}")))
        .chain(rec.robot_states.iter().map(|r| format!("{r:?}")))
        .collect();
    let mut written: Vec<String> = Vec::new();
    for kind in 0..3 {
        for r in records.iter().skip(kind).step_by(3) {
            written.push(match r {
                Record::Oscillators(r) => format!("{r:?}"),
                Record::Joints(r) => format!("{r:?}"),
                Record::RobotState(r) => format!("{r:?}"),
                other => panic!("{other:?}"),
            });
        }
    }
    assert_eq!(back, written);
}
