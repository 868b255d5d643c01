//! What a run starts, decided from its settings: the stage processes of
//! `hybrot up` and of the loopback test in their start order (sinks first, so
//! nothing published is lost), the loopback's two channels, and how long a
//! silent stage may stay before it counts as hung; what each stage process is
//! started with, and the order the stages stop in.

use std::ffi::OsString;
use std::path::PathBuf;

use hybrot_config::{CardSettings, Policy, RobotKind, Settings};
use hybrot_ipc_schema::Stage;

use crate::replay::SampleClock;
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

/// What makes a pipeline a replay (`hybrot replay`).
#[derive(Debug, Clone)]
pub struct ReplayLaunch {
    /// The recording acquisition feeds instead of the card.
    pub file: PathBuf,
    /// `--speed` as given (a factor or `max`).
    pub speed: String,
    /// Every stage's sample clock.
    pub clock: SampleClock,
}

/// What a pipeline's stage processes are started with (kept for restarts).
#[derive(Debug, Clone)]
pub struct Launch {
    /// Absolute path of the configuration file.
    pub config: PathBuf,
    pub record: PathBuf,
    /// Passed to every stage (e.g. `--classifier mlp --model M`).
    pub extra_args: Vec<OsString>,
    pub replay: Option<ReplayLaunch>,
}

impl Launch {
    /// The command-line arguments of `stage`'s process after `restarts`
    /// restarts: every stage gets the configuration and the extra arguments;
    /// the recorder its output (a restarted one continues into the next
    /// segment, so the previous recorder's file stays); in a replay,
    /// acquisition reads the file and the recorder notes what it replays.
    pub fn arguments(&self, stage: Stage, restarts: u64) -> Vec<OsString> {
        let mut args: Vec<OsString> = vec!["--config".into(), self.config.clone().into()];
        args.extend(self.extra_args.iter().cloned());
        if stage == Stage::Record {
            args.extend(["--output".into(), self.record.clone().into()]);
            if restarts > 0 {
                args.push("--continue".into());
            }
        }
        if let Some(r) = &self.replay {
            let (file_flag, speed_flag) = match stage {
                Stage::Acquire => ("--replay", "--speed"),
                Stage::Record => ("--replay-of", "--replay-speed"),
                _ => return args,
            };
            args.extend([
                file_flag.into(),
                r.file.clone().into(),
                speed_flag.into(),
                r.speed.clone().into(),
            ]);
        }
        args
    }

    /// The value of [`crate::replay::REPLAY_ENV`] every stage gets (blocking
    /// delivery and the sample clock), or `None` for a live run (then unset).
    pub fn replay_env(&self) -> Option<String> {
        self.replay.as_ref().map(|r| r.clock.to_env())
    }

    /// The value of [`crate::replay::REPLAY_POLL_ENV`]: the stages' poll
    /// period in µs in a replay at `max`, else `None` (then unset).
    pub fn replay_poll_env(&self) -> Option<String> {
        let speed: crate::replay::ReplaySpeed = self.replay.as_ref()?.speed.parse().ok()?;
        speed.poll().map(|p| p.as_micros().to_string())
    }
}

/// The order to stop `started` stages in (indices into it): they were
/// started sinks first, so they stop source first (nothing new enters), with
/// the recorder last (it sees what the others sent).
pub fn stop_order(started: &[Stage]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..started.len()).rev().collect();
    if let Some(pos) = order.iter().position(|&i| started[i] == Stage::Record) {
        let rec = order.remove(pos);
        order.push(rec);
    }
    order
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

    #[test]
    fn stages_stop_source_first_and_the_recorder_last() {
        let started = up_stages(&settings("model.toml"));
        let order: Vec<Stage> = stop_order(&started).iter().map(|&i| started[i]).collect();
        assert_eq!(order.first(), Some(&Stage::Acquire));
        assert_eq!(order.last(), Some(&Stage::Record));
        assert_eq!(order.len(), started.len());
    }

    #[test]
    fn a_restarted_recorder_continues_and_a_replay_feeds_acquisition() {
        let mut launch = Launch {
            config: "/c.toml".into(),
            record: "/r.mcap".into(),
            extra_args: vec!["--classifier".into(), "mlp".into()],
            replay: None,
        };
        let text = |args: Vec<OsString>| {
            args.iter()
                .map(|a| a.to_string_lossy().into_owned())
                .collect::<Vec<_>>()
                .join(" ")
        };
        assert_eq!(
            text(launch.arguments(Stage::Fsm, 0)),
            "--config /c.toml --classifier mlp"
        );
        assert_eq!(
            text(launch.arguments(Stage::Record, 2)),
            "--config /c.toml --classifier mlp --output /r.mcap --continue"
        );
        assert_eq!(launch.replay_env(), None);
        assert_eq!(launch.replay_poll_env(), None);
        launch.replay = Some(ReplayLaunch {
            file: "/in.mcap".into(),
            speed: "max".into(),
            clock: SampleClock {
                origin_sample: 0,
                period_ns: 100_000,
            },
        });
        assert!(
            text(launch.arguments(Stage::Acquire, 0)).ends_with("--replay /in.mcap --speed max")
        );
        assert!(text(launch.arguments(Stage::Record, 0))
            .ends_with("--output /r.mcap --replay-of /in.mcap --replay-speed max"));
        assert!(launch.replay_env().is_some());
        assert_eq!(launch.replay_poll_env().as_deref(), Some("1000"));
        if let Some(r) = &mut launch.replay {
            r.speed = "1".into();
        }
        assert_eq!(
            launch.replay_poll_env(),
            None,
            "a paced replay is woken per message"
        );
    }
}
