//! What a run starts, decided from its settings: the stage processes of
//! `hybrot up` and of the loopback test in their start order (sinks first, so
//! nothing published is lost), the loopback's two channels, and how long a
//! silent stage may stay before it counts as hung.

use hybrot_config::{CardSettings, Policy, RobotKind, Settings};
use hybrot_ipc_schema::Stage;

use crate::restart::RestartPolicy;

/// Health reports a stage may miss in a row before it is hung.
pub const HUNG_AFTER_MISSED_REPORTS: u64 = 5;

/// Why a configuration cannot run the loopback test.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PlanError {
    #[error("the loopback test needs control.policy = \"passthrough\"")]
    NotPassthrough,
    #[error("the loopback test needs a square card or a board (acquire.card)")]
    NoLoopbackCard,
    #[error(
        "the loopback test on a board needs two pipeline.channels: the square wave \
         and the input the output is wired back to"
    )]
    BoardChannels,
    #[error("the loopback channels are not named (pipeline.channels)")]
    Unnamed,
}

/// `hybrot up`'s stages in start order: the recorder, the robot (a sink of
/// control's joints) when there is one, inject, the sorting chain unless
/// control passes the input through, acquisition last.
pub fn up_stages(settings: &Settings) -> Vec<Stage> {
    let mut stages = vec![Stage::Record];
    // `[robot]` refuses a robot with passthrough, which runs neither.
    if settings.robot.kind != RobotKind::None {
        stages.push(Stage::Robot);
    }
    stages.push(Stage::Inject);
    if !matches!(settings.control.policy, Policy::Passthrough(_)) {
        stages.extend([Stage::Control, Stage::Fsm, Stage::Classify, Stage::Window]);
    }
    stages.push(Stage::Acquire);
    stages
}

/// The loopback test's stages: the square wave out and its echo recorded.
pub const LOOPBACK_STAGES: [Stage; 3] = [Stage::Record, Stage::Inject, Stage::Acquire];

/// The loopback test's (square-wave channel, echo channel) names. The echo
/// comes back on the square card's `wired_input`; on a real board (a cable
/// from the output back to an input), on the one channel that is not the
/// square wave.
pub fn loopback_channels(settings: &Settings) -> Result<(&str, &str), PlanError> {
    let Policy::Passthrough(passthrough) = &settings.control.policy else {
        return Err(PlanError::NotPassthrough);
    };
    let input = passthrough.input_channel;
    let channels = &settings.pipeline.channels;
    let echo = match &settings.acquire.card {
        CardSettings::Square(square) => square.wired_input,
        CardSettings::Synthetic(_) | CardSettings::PyloricModel(_) => {
            return Err(PlanError::NoLoopbackCard)
        }
        CardSettings::Comedi(_) if channels.len() != 2 => return Err(PlanError::BoardChannels),
        CardSettings::Comedi(_) => 1 - input.min(1),
    };
    match (channels.get(input), channels.get(echo)) {
        (Some(i), Some(e)) => Ok((i, e)),
        _ => Err(PlanError::Unnamed),
    }
}

/// `policy` for a pipeline whose stages report health every
/// `health_period_ms`: a stage is hung when it misses several reports in a row
/// (never sooner than the policy says).
pub fn with_health_period(policy: RestartPolicy, health_period_ms: u64) -> RestartPolicy {
    RestartPolicy {
        hung_after_ns: (HUNG_AFTER_MISSED_REPORTS * health_period_ms * 1_000_000)
            .max(policy.hung_after_ns),
        ..policy
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    fn settings(file: &str) -> Settings {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../config")
            .join(file);
        hybrot_config::load(&path).unwrap()
    }

    #[test]
    fn up_starts_sinks_first_and_acquisition_last() {
        let model = up_stages(&settings("model.toml"));
        assert_eq!(model.first(), Some(&Stage::Record));
        assert_eq!(model.last(), Some(&Stage::Acquire));
        let at = |s| model.iter().position(|&x| x == s).unwrap();
        assert!(at(Stage::Inject) < at(Stage::Control));
        assert!(at(Stage::Control) < at(Stage::Fsm));
        assert!(at(Stage::Classify) < at(Stage::Window));
        // The loopback configuration passes the input through: no sorting chain.
        let loopback = up_stages(&settings("loopback.toml"));
        assert!(!loopback.contains(&Stage::Classify), "{loopback:?}");
    }

    #[test]
    fn the_loopback_echo_is_the_square_cards_wired_input() {
        let s = settings("loopback.toml");
        let CardSettings::Square(square) = &s.acquire.card else {
            panic!("loopback.toml has a square card");
        };
        let (_, echo) = loopback_channels(&s).unwrap();
        assert_eq!(echo, s.pipeline.channels[square.wired_input]);
        assert_eq!(
            loopback_channels(&settings("model.toml")),
            Err(PlanError::NotPassthrough)
        );
    }

    #[test]
    fn a_stage_is_hung_after_five_missed_reports_or_the_policys_floor() {
        let floor = RestartPolicy::default().hung_after_ns;
        let slow = with_health_period(RestartPolicy::default(), 10_000);
        assert_eq!(slow.hung_after_ns, (5 * 10_000 * 1_000_000).max(floor));
        let fast = with_health_period(RestartPolicy::default(), 1);
        assert_eq!(fast.hung_after_ns, floor);
    }
}
