//! `robot-rescue`'s input: the real-label robot's states feed the trigger,
//! whose pulses are queued at once.

use hybrot_algo::invariants::LabelRotation;
use hybrot_algo::stimulation::CommandScheduler;
use hybrot_ipc_schema::RobotState;
use hybrot_robot_control::rescue::RescueTrigger;
use hybrot_runtime::{Counters, Input};

use crate::decide::Cause;

/// `robot-rescue`: the robot's states in, pulses into the scheduler.
pub struct Rescue {
    pub trigger: RescueTrigger,
    pub states: Input<RobotState>,
}

impl Rescue {
    /// Every state received so far, acted on at `now`: the real-label robot's
    /// feed the trigger, whose pulses are queued for now.
    pub fn poll(
        trigger: &mut RescueTrigger,
        states: &Input<RobotState>,
        counters: &mut Counters,
        scheduler: &mut CommandScheduler<Cause>,
        now: u64,
    ) -> anyhow::Result<()> {
        while let Some(state) = states.receive()? {
            counters.messages_in += 1;
            if state.rotation != LabelRotation::None.as_u8() {
                continue;
            }
            let Some(pulse) = trigger.update(state.gyro_rad, state.fallen != 0, now) else {
                continue;
            };
            tracing::info!(
                "robot tilted to {:.1}° (robot step {}): rescue pulse of {} nA for {} ms",
                state.gyro_rad.to_degrees(),
                state.seq,
                pulse.current_na,
                pulse.duration_ns / 1_000_000
            );
            if !scheduler.pulse_now(
                pulse.current_na,
                pulse.duration_ns,
                now,
                Cause::Robot(state.trace, now),
            ) {
                counters.drops += 1;
                tracing::warn!("too many pulses pending; a rescue pulse dropped");
            }
        }
        Ok(())
    }
}
