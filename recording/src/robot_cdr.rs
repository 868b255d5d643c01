//! The robot's topics in CDR: `/control/oscillators`, `/control/joints` and
//! `/robot/state` as ROS 2 messages (`ros2msg` schemas) in little-endian CDR,
//! laid out as [`crate::cdr`] describes.
//!
//! These three topics are written at the control rate (100 Hz each, per robot
//! and rotation), so as JSON they were most of a recording's bytes after the
//! samples (about 90 MB an hour). In CDR a record takes its fields' bytes and
//! nothing else; the decoders give back the records the JSON reader gives, so
//! files written before (JSON) and after (CDR) read the same. A NaN keeps its
//! bits here, where JSON wrote it as null.

use crate::cdr::{Reader, Writer, CDR_LE};
use crate::records::{
    JointsRecord, OscillatorRecord, OscillatorsRecord, RobotStateRecord, StampRecord, TraceRecord,
};

/// Schema name of `/control/oscillators` in CDR.
pub const OSCILLATORS_SCHEMA_NAME: &str = "hybrot/msg/Oscillators";
/// Schema name of `/control/joints` in CDR.
pub const JOINTS_SCHEMA_NAME: &str = "hybrot/msg/Joints";
/// Schema name of `/robot/state` in CDR.
pub const ROBOT_STATE_SCHEMA_NAME: &str = "hybrot/msg/RobotState";

/// The causal trace, the last message of each definition below.
const TRACE_DEFINITION: &str = "\
================================================================================
MSG: hybrot/Trace
# Sample index that started this causal chain, and its acquisition time (CLOCK_MONOTONIC ns).
uint64 origin_sample
uint64 t_acq_ns
# Stamps in pipeline order.
hybrot/Stamp[] stamps
================================================================================
MSG: hybrot/Stamp
# acquire, window, classify, fsm, control, inject, robot.
string stage
# CLOCK_MONOTONIC ns when the stage received its input and published its output.
uint64 recv_ns
uint64 pub_ns
";

/// The `ros2msg` definition of `/control/oscillators`.
pub fn oscillators_msg_definition() -> String {
    format!(
        "\
# The robot's three oscillators after one control step (Hybrot /control/oscillators).
# Step number, shared with the /control/joints message of the same step.
uint64 seq
# none (the real labels) | forward | backward (the rotated comparison).
string rotation
# CLOCK_MONOTONIC ns of the step.
uint64 t_ns
# Euler step used, s.
float64 dt_s
# Complete cycles the controller has seen.
uint64 cycles
# The controller's bases are set (before that every multiple is 1).
bool calibrated
# The invariant controller's frequency multiple.
float64 frequency_multiple
hybrot/Oscillator hip
hybrot/Oscillator knee1
hybrot/Oscillator knee2
# Origin = the newest burst event's decided sample; one control stamp.
hybrot/Trace trace
================================================================================
MSG: hybrot/Oscillator
# phi (unwrapped), amplitude state r, offset state x, theta = x + r sin(phi + initial phase), rad.
float64 phase_rad
float64 r
float64 x
float64 theta
# The invariant controller's amplitude multiple for this oscillator.
float64 amplitude_multiple
{TRACE_DEFINITION}"
    )
}

/// The `ros2msg` definition of `/control/joints`.
pub fn joints_msg_definition() -> String {
    format!(
        "\
# The four servo targets of one control step, rad (Hybrot /control/joints).
# Step number, shared with /control/oscillators.
uint64 seq
# none | forward | backward.
string rotation
# CLOCK_MONOTONIC ns of the step.
uint64 t_ns
# The controller's bases are set.
bool calibrated
# +theta hip, -theta hip, theta knee 1, theta knee 2.
float64 hip_left_rad
float64 hip_right_rad
float64 knee1_rad
float64 knee2_rad
hybrot/Trace trace
{TRACE_DEFINITION}"
    )
}

/// The `ros2msg` definition of `/robot/state`.
pub fn robot_state_msg_definition() -> String {
    format!(
        "\
# One robot's state after a step of the robot stage (Hybrot /robot/state).
# Publication number, shared by the robots of one publication in the simulation.
uint64 seq
# none | forward | backward, as on /control/joints.
string rotation
# sim (hybrot-biped) | udp (the real robot).
string source
# CLOCK_MONOTONIC ns of the step.
uint64 t_ns
# seq of the /control/joints message the robot was following, when has_joint_seq.
bool has_joint_seq
uint64 joint_seq
# From the step the robot fell until it is respawned (|hip angle| >= 45 deg).
bool fallen
# Falls so far.
uint64 falls
# Hip body angle to the vertical (the gyro), rad, signed.
float64 gyro_rad
# Servo angles, rad.
float64 servo_hip_left_rad
float64 servo_hip_right_rad
float64 servo_knee_left_rad
float64 servo_knee_right_rad
# Hip position (x forward, y up) and walked distance since the last respawn, m; NaN for the real robot.
float64 x_m
float64 y_m
float64 distance_m
# The applied joint message's trace with a robot stamp appended.
hybrot/Trace trace
{TRACE_DEFINITION}"
    )
}

fn start(out: &mut Vec<u8>) -> Writer<'_> {
    out.extend_from_slice(&CDR_LE);
    Writer {
        base: out.len(),
        out,
    }
}

fn write_trace(w: &mut Writer<'_>, t: &TraceRecord) -> Result<(), String> {
    w.u64(t.origin_sample);
    w.u64(t.t_acq_ns);
    w.len(t.stamps.len())?;
    for s in &t.stamps {
        w.string(&s.stage)?;
        w.u64(s.recv_ns);
        w.u64(s.pub_ns);
    }
    Ok(())
}

fn write_oscillator(w: &mut Writer<'_>, o: &OscillatorRecord) {
    for v in [o.phase_rad, o.r, o.x, o.theta, o.amplitude_multiple] {
        w.f64(v);
    }
}

/// Appends the CDR encoding of `r` to `out`. Fails only for a string with a
/// NUL byte.
pub fn encode_oscillators(r: &OscillatorsRecord, out: &mut Vec<u8>) -> Result<(), String> {
    let mut w = start(out);
    w.u64(r.seq);
    w.string(&r.rotation)?;
    w.u64(r.t_ns);
    w.f64(r.dt_s);
    w.u64(r.cycles);
    w.bool(r.calibrated);
    w.f64(r.frequency_multiple);
    for o in [&r.hip, &r.knee1, &r.knee2] {
        write_oscillator(&mut w, o);
    }
    write_trace(&mut w, &r.trace)
}

/// Appends the CDR encoding of `r` to `out`.
pub fn encode_joints(r: &JointsRecord, out: &mut Vec<u8>) -> Result<(), String> {
    let mut w = start(out);
    w.u64(r.seq);
    w.string(&r.rotation)?;
    w.u64(r.t_ns);
    w.bool(r.calibrated);
    for v in [r.hip_left_rad, r.hip_right_rad, r.knee1_rad, r.knee2_rad] {
        w.f64(v);
    }
    write_trace(&mut w, &r.trace)
}

/// Appends the CDR encoding of `r` to `out`.
pub fn encode_robot_state(r: &RobotStateRecord, out: &mut Vec<u8>) -> Result<(), String> {
    let mut w = start(out);
    w.u64(r.seq);
    w.string(&r.rotation)?;
    w.string(&r.source)?;
    w.u64(r.t_ns);
    w.bool(r.joint_seq.is_some());
    w.u64(r.joint_seq.unwrap_or(0));
    w.bool(r.fallen);
    w.u64(r.falls);
    for v in [
        r.gyro_rad,
        r.servo_hip_left_rad,
        r.servo_hip_right_rad,
        r.servo_knee_left_rad,
        r.servo_knee_right_rad,
        r.x_m,
        r.y_m,
        r.distance_m,
    ] {
        w.f64(v);
    }
    write_trace(&mut w, &r.trace)
}

/// The reader over a message's body, after its encapsulation header.
fn body(data: &[u8]) -> Result<Reader<'_>, String> {
    match (data.get(..2), data.get(4..)) {
        (Some(h), Some(buf)) if h == &CDR_LE[..2] => Ok(Reader { buf, pos: 0 }),
        (Some(h), Some(_)) => Err(format!(
            "encapsulation {:02x}{:02x} is not little-endian CDR (0001)",
            h[0], h[1]
        )),
        _ => Err(format!("{} bytes, shorter than the CDR header", data.len())),
    }
}

fn string(r: &mut Reader<'_>) -> Result<String, String> {
    let bytes = r.str_bytes()?;
    std::str::from_utf8(bytes)
        .map(str::to_string)
        .map_err(|e| format!("a string is not UTF-8: {e}"))
}

fn read_trace(r: &mut Reader<'_>) -> Result<TraceRecord, String> {
    let origin_sample = r.u64()?;
    let t_acq_ns = r.u64()?;
    // A stamp takes at least 24 bytes: the stage name's count and two u64.
    let n = r.count(20)?;
    let mut stamps = Vec::with_capacity(n);
    for _ in 0..n {
        stamps.push(StampRecord {
            stage: string(r)?,
            recv_ns: r.u64()?,
            pub_ns: r.u64()?,
        });
    }
    Ok(TraceRecord {
        origin_sample,
        t_acq_ns,
        stamps,
    })
}

fn read_oscillator(r: &mut Reader<'_>) -> Result<OscillatorRecord, String> {
    Ok(OscillatorRecord {
        phase_rad: r.f64()?,
        r: r.f64()?,
        x: r.f64()?,
        theta: r.f64()?,
        amplitude_multiple: r.f64()?,
    })
}

/// A writer may pad a message to a multiple of 4 (or 8) bytes; more is damage.
fn end(r: &Reader<'_>) -> Result<(), String> {
    if r.remaining() >= 8 {
        return Err(format!("{} bytes after the message", r.remaining()));
    }
    Ok(())
}

/// Decodes a CDR `/control/oscillators` message.
pub fn decode_oscillators(data: &[u8]) -> Result<OscillatorsRecord, String> {
    let mut r = body(data)?;
    let record = OscillatorsRecord {
        seq: r.u64()?,
        rotation: string(&mut r)?,
        t_ns: r.u64()?,
        dt_s: r.f64()?,
        cycles: r.u64()?,
        calibrated: r.bool()?,
        frequency_multiple: r.f64()?,
        hip: read_oscillator(&mut r)?,
        knee1: read_oscillator(&mut r)?,
        knee2: read_oscillator(&mut r)?,
        trace: read_trace(&mut r)?,
    };
    end(&r)?;
    Ok(record)
}

/// Decodes a CDR `/control/joints` message.
pub fn decode_joints(data: &[u8]) -> Result<JointsRecord, String> {
    let mut r = body(data)?;
    let record = JointsRecord {
        seq: r.u64()?,
        rotation: string(&mut r)?,
        t_ns: r.u64()?,
        calibrated: r.bool()?,
        hip_left_rad: r.f64()?,
        hip_right_rad: r.f64()?,
        knee1_rad: r.f64()?,
        knee2_rad: r.f64()?,
        trace: read_trace(&mut r)?,
    };
    end(&r)?;
    Ok(record)
}

/// Decodes a CDR `/robot/state` message.
pub fn decode_robot_state(data: &[u8]) -> Result<RobotStateRecord, String> {
    let mut r = body(data)?;
    let seq = r.u64()?;
    let rotation = string(&mut r)?;
    let source = string(&mut r)?;
    let t_ns = r.u64()?;
    let has_joint_seq = r.bool()?;
    let joint_seq = r.u64()?;
    let record = RobotStateRecord {
        seq,
        rotation,
        source,
        t_ns,
        joint_seq: has_joint_seq.then_some(joint_seq),
        fallen: r.bool()?,
        falls: r.u64()?,
        gyro_rad: r.f64()?,
        servo_hip_left_rad: r.f64()?,
        servo_hip_right_rad: r.f64()?,
        servo_knee_left_rad: r.f64()?,
        servo_knee_right_rad: r.f64()?,
        x_m: r.f64()?,
        y_m: r.f64()?,
        distance_m: r.f64()?,
        trace: read_trace(&mut r)?,
    };
    end(&r)?;
    Ok(record)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn trace(n: usize) -> TraceRecord {
        TraceRecord {
            origin_sample: 12_345,
            t_acq_ns: 9_876_543_210,
            stamps: ["acquire", "classify", "fsm", "control", "robot"]
                .iter()
                .take(n)
                .enumerate()
                .map(|(i, s)| StampRecord {
                    stage: (*s).to_string(),
                    recv_ns: 100 + i as u64,
                    pub_ns: 200 + i as u64,
                })
                .collect(),
        }
    }

    fn oscillators() -> OscillatorsRecord {
        let osc = |k: f64| OscillatorRecord {
            phase_rad: 1.5 * k,
            r: 0.25 * k,
            x: -0.125 * k,
            theta: 0.3 * k,
            amplitude_multiple: 1.0 + k,
        };
        OscillatorsRecord {
            seq: 77,
            rotation: "forward".into(),
            t_ns: 5_000_000_001,
            dt_s: 0.01,
            cycles: 12,
            calibrated: true,
            frequency_multiple: 0.75,
            hip: osc(1.0),
            knee1: osc(2.0),
            knee2: osc(3.0),
            trace: trace(4),
        }
    }

    fn joints() -> JointsRecord {
        JointsRecord {
            seq: 77,
            rotation: "none".into(),
            t_ns: 5_000_000_001,
            calibrated: false,
            hip_left_rad: 0.1,
            hip_right_rad: -0.1,
            knee1_rad: 0.2,
            knee2_rad: f64::NAN,
            trace: trace(1),
        }
    }

    fn robot_state(joint_seq: Option<u64>) -> RobotStateRecord {
        RobotStateRecord {
            seq: 3,
            rotation: "backward".into(),
            source: "sim".into(),
            t_ns: 42,
            joint_seq,
            fallen: true,
            falls: 9,
            gyro_rad: -0.7,
            servo_hip_left_rad: 0.1,
            servo_hip_right_rad: 0.2,
            servo_knee_left_rad: 0.3,
            servo_knee_right_rad: 0.4,
            x_m: 1.25,
            y_m: 0.3,
            distance_m: f64::INFINITY,
            trace: trace(5),
        }
    }

    /// Field by field, NaN equal to NaN (the records' `PartialEq` is not).
    fn same<T: std::fmt::Debug>(a: &T, b: &T) -> bool {
        format!("{a:?}") == format!("{b:?}")
    }

    #[test]
    fn every_robot_record_round_trips_and_its_bytes_are_its_fields() {
        let mut buf = Vec::new();
        let o = oscillators();
        encode_oscillators(&o, &mut buf).unwrap();
        assert!(same(&decode_oscillators(&buf).unwrap(), &o));
        // The bytes are the fields and their CDR padding, nothing else: header
        // 4; seq 0..8; "forward" 8..20; t_ns, dt_s, cycles 24..48; the bool at
        // 48; frequency 56..64; 15 oscillator floats 64..184; the trace's
        // origin and time 184..200, its count 200..204, then each stamp's name
        // (count + bytes + NUL), aligned to 8, and its two times: "acquire"
        // ends at 232, "classify" 264, "fsm" 288, "control" 320.
        assert_eq!(buf.len(), 4 + 320);
        let json_len = serde_json::to_vec(&o).unwrap().len();
        assert!(buf.len() < json_len, "{} vs JSON {json_len}", buf.len());

        let j = joints();
        buf.clear();
        encode_joints(&j, &mut buf).unwrap();
        assert!(same(&decode_joints(&buf).unwrap(), &j));
        assert!(decode_joints(&buf).unwrap().knee2_rad.is_nan());

        for joint_seq in [None, Some(0), Some(u64::MAX)] {
            let s = robot_state(joint_seq);
            buf.clear();
            encode_robot_state(&s, &mut buf).unwrap();
            let back = decode_robot_state(&buf).unwrap();
            assert!(same(&back, &s));
            assert_eq!(back.joint_seq, joint_seq);
        }
    }

    #[test]
    fn a_nul_in_a_string_is_refused_and_wrong_bytes_are_errors() {
        let mut o = oscillators();
        o.rotation = "a\0b".into();
        assert!(encode_oscillators(&o, &mut Vec::new()).is_err());
        assert!(decode_oscillators(&[]).is_err());
        assert!(decode_oscillators(&[0, 0, 0, 0, 1, 2]).is_err());
        let mut buf = Vec::new();
        encode_joints(&joints(), &mut buf).unwrap();
        // Another topic's message is not this one's.
        assert!(decode_oscillators(&buf).is_err());
        buf.extend_from_slice(&[0; 8]);
        assert!(decode_joints(&buf).is_err(), "trailing bytes");
    }

    proptest! {
        /// No byte string makes a decoder panic or allocate beyond its input.
        #[test]
        fn decoders_never_panic(data in proptest::collection::vec(any::<u8>(), 0..400)) {
            let _ = decode_oscillators(&data);
            let _ = decode_joints(&data);
            let _ = decode_robot_state(&data);
        }

        /// Every prefix and every one-byte change of a valid message decodes
        /// to an error or to some record, never a panic.
        #[test]
        fn damaged_messages_never_panic(cut in 0usize..400, at in 0usize..400, byte in any::<u8>()) {
            let mut buf = Vec::new();
            encode_robot_state(&robot_state(Some(5)), &mut buf).unwrap();
            let cut = cut.min(buf.len());
            let _ = decode_robot_state(&buf[..cut]);
            let at = at % buf.len();
            buf[at] = byte;
            let _ = decode_robot_state(&buf);
        }
    }
}
