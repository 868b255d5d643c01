//! The robot's payloads: oscillator states and joint targets (one per drive,
//! told apart by their label rotation) and the robot's state.

use hybrot_ipc_schema::{JointTargets, LabelRotation, OscillatorStates, RobotState};
use hybrot_recording::{
    JointsRecord, OscillatorRecord, OscillatorsRecord, Record, RobotStateRecord,
};

use super::{optional, trace_record, Recordable};

fn rotation_name(v: u8) -> String {
    LabelRotation::from_u8(v)
        .map_or("unknown", LabelRotation::name)
        .to_string()
}

fn oscillators_record(o: &OscillatorStates) -> OscillatorsRecord {
    let osc = |i: usize| OscillatorRecord {
        phase_rad: o.phase_rad[i],
        r: o.r[i],
        x: o.x[i],
        theta: o.theta[i],
        amplitude_multiple: o.amplitude_multiples[i],
    };
    OscillatorsRecord {
        seq: o.seq,
        rotation: rotation_name(o.rotation),
        t_ns: o.t_ns,
        dt_s: o.dt_s,
        cycles: o.cycles,
        calibrated: o.calibrated != 0,
        frequency_multiple: o.frequency_multiple,
        hip: osc(0),
        knee1: osc(1),
        knee2: osc(2),
        trace: trace_record(&o.trace),
    }
}

fn joints_record(j: &JointTargets) -> JointsRecord {
    JointsRecord {
        seq: j.seq,
        rotation: rotation_name(j.rotation),
        t_ns: j.t_ns,
        calibrated: j.calibrated != 0,
        hip_left_rad: j.hip_left_rad,
        hip_right_rad: j.hip_right_rad,
        knee1_rad: j.knee1_rad,
        knee2_rad: j.knee2_rad,
        trace: trace_record(&j.trace),
    }
}

fn robot_state_record(r: &RobotState) -> RobotStateRecord {
    RobotStateRecord {
        seq: r.seq,
        rotation: rotation_name(r.rotation),
        source: match r.source {
            0 => "sim",
            1 => "udp",
            _ => "unknown",
        }
        .to_string(),
        t_ns: r.t_ns,
        joint_seq: optional(r.joint_seq),
        fallen: r.fallen != 0,
        falls: r.falls,
        gyro_rad: r.gyro_rad,
        servo_hip_left_rad: r.servo_rad[0],
        servo_hip_right_rad: r.servo_rad[1],
        servo_knee_left_rad: r.servo_rad[2],
        servo_knee_right_rad: r.servo_rad[3],
        x_m: r.x_m,
        y_m: r.y_m,
        distance_m: r.distance_m,
        trace: trace_record(&r.trace),
    }
}

impl Recordable for OscillatorStates {
    fn record(&self, _now_ns: u64) -> (Record, u64) {
        (Record::Oscillators(oscillators_record(self)), self.t_ns)
    }
}

impl Recordable for JointTargets {
    fn record(&self, _now_ns: u64) -> (Record, u64) {
        (Record::Joints(joints_record(self)), self.t_ns)
    }
}

impl Recordable for RobotState {
    fn record(&self, _now_ns: u64) -> (Record, u64) {
        (Record::RobotState(robot_state_record(self)), self.t_ns)
    }
}
