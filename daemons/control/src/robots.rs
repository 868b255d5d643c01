//! The robots a control stage drives: the real-label robot and, with a
//! `label_rotation`, the comparison one; stepped on their own clock and
//! published as oscillator states and joint targets.

use hybrot_algo::invariants::LabelRotation;
use hybrot_algo::stimulation::StepClock;
use hybrot_algo::Label;
use hybrot_config::Settings;
use hybrot_ipc_schema::{JointTargets, OscillatorStates, Stage, TraceHeader};
use hybrot_robot_control::robot::{RobotDrive, RobotsState};
use hybrot_runtime::{monotonic_ns, Counters, Output};

/// The robots of this run: none, the real one, or the real one and the
/// rotated-label comparison.
pub fn robot_drives(settings: &Settings) -> anyhow::Result<Vec<RobotDrive>> {
    let r = &settings.control.robot;
    if !r.enabled {
        return Ok(Vec::new());
    }
    let gait = r.gait;
    let mut rotations = vec![LabelRotation::None];
    if r.label_rotation != LabelRotation::None {
        rotations.push(r.label_rotation);
    }
    rotations
        .into_iter()
        .map(|rotation| {
            Ok(RobotDrive::new(
                gait,
                r.calibration_cycles as usize,
                rotation,
                settings.pipeline.sample_rate_hz,
            )?)
        })
        .collect()
}

/// The robot's publishers and step clock.
pub struct RobotLoop {
    pub drives: Vec<RobotDrive>,
    pub oscillators: Output<OscillatorStates>,
    pub joints: Output<JointTargets>,
    pub clock: StepClock,
    pub seq: u64,
}

impl RobotLoop {
    /// Feeds an onset to every drive; true when one closed a cycle (its state
    /// then changed and is worth saving).
    pub fn push_onset(&mut self, neuron: Label, onset_sample: u64) -> bool {
        let mut closed = false;
        for drive in &mut self.drives {
            closed |= drive.push_onset(neuron, onset_sample).is_some();
        }
        closed
    }

    /// What a restarted stage takes over: every drive's state.
    pub fn saved_state(&self) -> RobotsState {
        RobotsState::of(&self.drives)
    }

    /// Takes over [`RobotLoop::saved_state`]; true when every drive took its own.
    pub fn restore_state(&mut self, state: &RobotsState) -> bool {
        state.restore_into(&mut self.drives)
    }

    /// Steps and publishes if a step is due; returns the next deadline.
    /// `cause` is the newest event (decided sample, its acquisition time).
    pub fn tick(
        &mut self,
        counters: &mut Counters,
        now: u64,
        cause: (u64, u64),
    ) -> anyhow::Result<u64> {
        let Some(step) = self.clock.due(now) else {
            return Ok(self.clock.next_deadline());
        };
        if step.late {
            counters.missed_deadlines += 1;
        }
        let dt_s = step.dt_s;
        for drive in &mut self.drives {
            let rotation = drive.rotation().as_u8();
            let j = drive.step(dt_s);
            let (frequency_multiple, amplitude_multiples) = drive.multiples();
            let state = drive.state();
            let mut trace = TraceHeader::new(cause.0, cause.1);
            trace.push_stamp(Stage::Control, step.scheduled_ns, monotonic_ns());
            let calibrated = u8::from(drive.is_calibrated());
            self.oscillators.send(&OscillatorStates {
                trace,
                seq: self.seq,
                t_ns: now,
                dt_s,
                cycles: drive.cycles(),
                rotation,
                calibrated,
                _reserved: [0; 6],
                frequency_multiple,
                amplitude_multiples,
                phase_rad: state.map(|s| s.phase_rad),
                r: state.map(|s| s.r),
                x: state.map(|s| s.x),
                theta: state.map(|s| s.theta),
            })?;
            self.joints.send(&JointTargets {
                trace,
                seq: self.seq,
                t_ns: now,
                rotation,
                calibrated,
                _reserved: [0; 6],
                hip_left_rad: j.hip_left,
                hip_right_rad: j.hip_right,
                knee1_rad: j.knee1,
                knee2_rad: j.knee2,
            })?;
            counters.messages_out += 2;
        }
        self.seq += 1;
        Ok(self.clock.next_deadline())
    }
}
