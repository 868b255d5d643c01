//! The falls experiment's results as a person reads them: the thesis's tables
//! 3.3 and 3.4 beside ours (markdown), the same figures as data (JSON), and the
//! tally of a live run's own robots from their recorded states.

use hybrot_algo::invariants::LabelRotation;
use serde::Serialize;

use crate::experiment::{walks_from_states, FallsReport, ObservedState, RobotTally, Walk};
use crate::Respawn;

/// The thesis's figures for its 30 minutes (robot.md): experiment 1 (respawn
/// both) distance (cm) and time (s) before falling, for the invariant robot and
/// the other-interval robot...
pub const THESIS_BOTH: [(f64, f64); 2] = [(209.36, 39.68), (81.82, 17.28)];
/// ...and experiment 2 (respawn each): falls.
pub const THESIS_EACH_FALLS: [u64; 2] = [47, 106];

/// What the robots of a live run did, from its `/robot/state`.
#[derive(Debug, Clone, PartialEq)]
pub struct LiveRun {
    pub duration_s: f64,
    pub robots: Vec<RobotTally>,
}

/// One robot's states as recorded, each with its label rotation (in time order).
pub type RecordedRobot = (LabelRotation, Vec<ObservedState>);

/// The live run's robots from their recorded states (`None` without any); each
/// robot's clock starts at its first state.
pub fn live_run(robots: impl IntoIterator<Item = RecordedRobot>) -> Option<LiveRun> {
    let mut duration_s: f64 = 0.0;
    let robots: Vec<RobotTally> = robots
        .into_iter()
        .filter_map(|(rotation, states)| {
            let t0 = states.first()?.t_s;
            let t1 = states.last()?.t_s;
            duration_s = duration_s.max(t1 - t0);
            let walks = walks_from_states(states.into_iter().map(|s| ObservedState {
                t_s: s.t_s - t0,
                ..s
            }));
            Some(RobotTally {
                rotation,
                walks,
                cycles: 0,
            })
        })
        .collect();
    (!robots.is_empty()).then_some(LiveRun { duration_s, robots })
}

/// Falls scaled to the thesis's 30 minutes.
pub fn per_30_min(t: &RobotTally, duration_s: f64) -> f64 {
    t.falls() as f64 * 1800.0 / duration_s.max(1e-9)
}

fn robot_name(t: &RobotTally) -> String {
    match t.rotation {
        LabelRotation::None => "invariants (real labels)".into(),
        other => format!("other intervals ({other} labels)"),
    }
}

fn show(v: Option<f64>, scale: f64) -> String {
    v.map_or("-".to_string(), |v| format!("{:.2}", v * scale))
}

fn respawn_name(r: Respawn) -> &'static str {
    match r {
        Respawn::Each => "each",
        Respawn::Both => "both",
    }
}

/// The experiment's table, with the thesis's figure per robot.
pub fn render(report: &FallsReport, respawn: Respawn, source: &str, wall_s: f64) -> String {
    let mut out = format!(
        "falls experiment: {:.1} min simulated in {:.1} s ({:.0}x real time), {} onsets from {source}, respawn {}\n\n",
        report.duration_s / 60.0,
        wall_s,
        report.duration_s / wall_s.max(1e-9),
        report.onsets_used,
        match respawn {
            Respawn::Each => "each (thesis table 3.4)",
            Respawn::Both => "both (thesis table 3.3)",
        }
    );
    out.push_str(
        "| robot | cycles | falls | falls / 30 min | mean distance before falling (cm) | mean time before falling (s) | thesis |\n|---|---|---|---|---|---|---|\n",
    );
    for (i, t) in report.robots.iter().enumerate() {
        let thesis = match respawn {
            Respawn::Each => format!("{} falls / 30 min", THESIS_EACH_FALLS[i]),
            Respawn::Both => format!("{} cm, {} s", THESIS_BOTH[i].0, THESIS_BOTH[i].1),
        };
        out.push_str(&format!(
            "| {} | {} | {} | {:.1} | {} | {} | {} |\n",
            robot_name(t),
            t.cycles,
            t.falls(),
            per_30_min(t, report.duration_s),
            show(t.mean_distance_before_falling_m(), 100.0),
            show(t.mean_time_before_falling_s(), 1.0),
            thesis
        ));
    }
    out
}

/// The live run's table.
pub fn render_live(l: &LiveRun) -> String {
    let mut out = format!(
        "\nthe live run's own robots (/robot/state, {:.1} min, respawn as the run's [robot] setting had it):\n\n\
         | robot | falls | falls / 30 min | mean distance before falling (cm) | mean time before falling (s) |\n|---|---|---|---|---|\n",
        l.duration_s / 60.0
    );
    for t in &l.robots {
        out.push_str(&format!(
            "| {} | {} | {:.1} | {} | {} |\n",
            robot_name(t),
            t.falls(),
            per_30_min(t, l.duration_s),
            show(t.mean_distance_before_falling_m(), 100.0),
            show(t.mean_time_before_falling_s(), 1.0),
        ));
    }
    out
}

/// One robot's figures as data.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RobotSummary {
    pub rotation: &'static str,
    pub cycles: u64,
    pub falls: u64,
    pub falls_per_30_min: f64,
    pub mean_distance_before_falling_m: Option<f64>,
    pub mean_time_before_falling_s: Option<f64>,
    pub walks: Vec<WalkSummary>,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct WalkSummary {
    pub distance_m: f64,
    pub duration_s: f64,
    pub fell: bool,
}

impl From<&Walk> for WalkSummary {
    fn from(w: &Walk) -> Self {
        Self {
            distance_m: w.distance_m,
            duration_s: w.duration_s,
            fell: w.fell,
        }
    }
}

impl RobotSummary {
    pub fn of(t: &RobotTally, duration_s: f64) -> Self {
        Self {
            rotation: t.rotation.name(),
            cycles: t.cycles,
            falls: t.falls(),
            falls_per_30_min: per_30_min(t, duration_s),
            mean_distance_before_falling_m: t.mean_distance_before_falling_m(),
            mean_time_before_falling_s: t.mean_time_before_falling_s(),
            walks: t.walks.iter().map(WalkSummary::from).collect(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LiveRunSummary {
    pub duration_s: f64,
    pub robots: Vec<RobotSummary>,
}

/// The experiment's figures as data (`hybrot experiment falls --json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FallsSummary {
    pub duration_s: f64,
    pub wall_s: f64,
    pub onsets_used: usize,
    pub respawn: &'static str,
    pub robots: Vec<RobotSummary>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub live_run: Option<LiveRunSummary>,
}

impl FallsSummary {
    pub fn of(report: &FallsReport, respawn: Respawn, wall_s: f64, live: Option<&LiveRun>) -> Self {
        Self {
            duration_s: report.duration_s,
            wall_s,
            onsets_used: report.onsets_used,
            respawn: respawn_name(respawn),
            robots: report
                .robots
                .iter()
                .map(|t| RobotSummary::of(t, report.duration_s))
                .collect(),
            live_run: live.map(|l| LiveRunSummary {
                duration_s: l.duration_s,
                robots: l
                    .robots
                    .iter()
                    .map(|t| RobotSummary::of(t, l.duration_s))
                    .collect(),
            }),
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    fn state(t_s: f64, distance_m: f64, falls: u64) -> ObservedState {
        ObservedState {
            t_s,
            distance_m,
            fallen: false,
            falls,
        }
    }

    #[test]
    fn a_live_runs_robots_are_timed_from_their_first_state() {
        let real = vec![
            state(100.0, 0.0, 0),
            state(110.0, 0.5, 0),
            state(111.0, 0.0, 1),
            state(130.0, 0.2, 1),
        ];
        let live = live_run([(LabelRotation::None, real)]).unwrap();
        assert_eq!(live.duration_s, 30.0);
        let t = &live.robots[0];
        assert_eq!(t.falls(), 1);
        assert_eq!(t.mean_distance_before_falling_m(), Some(0.5));
        assert_eq!(t.mean_time_before_falling_s(), Some(10.0));
        // One fall in 30 s is 60 in the thesis's 30 minutes.
        assert_eq!(per_30_min(t, live.duration_s), 60.0);
        assert!(live_run(Vec::<RecordedRobot>::new()).is_none());
    }

    #[test]
    fn the_table_puts_the_thesis_figure_beside_each_robot() {
        let tally = |rotation| RobotTally {
            rotation,
            walks: vec![Walk {
                distance_m: 1.0,
                duration_s: 4.0,
                fell: true,
            }],
            cycles: 7,
        };
        let report = FallsReport {
            duration_s: 1800.0,
            onsets_used: 3,
            robots: [tally(LabelRotation::None), tally(LabelRotation::Forward)],
        };
        let text = render(&report, Respawn::Each, "recorded /fsm/events", 2.0);
        assert!(
            text.contains(
                "| invariants (real labels) | 7 | 1 | 1.0 | 100.00 | 4.00 | 47 falls / 30 min |"
            ),
            "{text}"
        );
        assert!(text.contains("| 106 falls / 30 min |"), "{text}");
        let both = render(&report, Respawn::Both, "x", 2.0);
        assert!(both.contains("| 209.36 cm, 39.68 s |"), "{both}");
        let summary = FallsSummary::of(&report, Respawn::Both, 2.0, None);
        assert_eq!(summary.respawn, "both");
        assert_eq!(summary.robots[1].rotation, LabelRotation::Forward.name());
    }
}
