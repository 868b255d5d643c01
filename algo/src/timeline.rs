//! Deadline-driven work on a clock that jumps.
//!
//! Live, a stage wakes at its next deadline and runs what is due. In a replay
//! its clock is the sample clock, which advances in jumps as upstream progress
//! arrives; [`catch_up`] then runs every deadline the jump passed, each at its
//! own time and in time order, so the outcome does not depend on how large
//! the jumps were (the speed of the replay, the scheduling of the processes).

/// Runs `run(state, d)` for every deadline `d <= until` that `next` reports,
/// earliest first, and returns how many ran. `run` must move the deadline
/// forward (or clear it); one that does not ends the catch-up rather than
/// looping forever.
pub fn catch_up<S, E>(
    state: &mut S,
    until: u64,
    next: impl Fn(&S) -> Option<u64>,
    mut run: impl FnMut(&mut S, u64) -> Result<(), E>,
) -> Result<usize, E> {
    let mut ran = 0;
    while let Some(due) = next(state).filter(|&d| d <= until) {
        run(state, due)?;
        ran += 1;
        if next(state).is_some_and(|d| d <= due) {
            break;
        }
    }
    Ok(ran)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stimulation::CommandScheduler;
    use crate::Label;

    /// Heartbeats every 100 and pulses 30 after each onset, as control runs them.
    fn scheduler() -> CommandScheduler<u64> {
        let trigger = crate::stimulation::BurstTrigger {
            neuron: Label::Pd,
            current_na: 1.0,
            duration_ns: 10,
            delay_ns: 30,
        };
        CommandScheduler::new(Some(trigger), 100, 8, 0).unwrap_or_else(|e| panic!("{e}"))
    }

    /// Replays onsets at the given times, advancing the clock in jumps of
    /// `step`; returns (time, command) in emission order.
    fn replay(onsets: &[u64], end: u64, step: u64) -> Vec<(u64, String)> {
        let mut s = scheduler();
        let mut out = Vec::new();
        let mut pending = onsets.iter().copied().peekable();
        let mut clock = 0;
        while clock < end {
            clock = (clock + step).min(end);
            while let Some(t) = pending.next_if(|&t| t <= clock) {
                catch_up(
                    &mut s,
                    t,
                    |s| Some(s.next_deadline()),
                    |s, d| {
                        s.due(d, |c| out.push((d, format!("{c:?}"))));
                        Ok::<(), ()>(())
                    },
                )
                .unwrap_or_default();
                s.on_onset(Label::Pd, t, t);
            }
            catch_up(
                &mut s,
                clock,
                |s| Some(s.next_deadline()),
                |s, d| {
                    s.due(d, |c| out.push((d, format!("{c:?}"))));
                    Ok::<(), ()>(())
                },
            )
            .unwrap_or_default();
        }
        out
    }

    #[test]
    fn the_commands_do_not_depend_on_how_the_clock_jumps() {
        let onsets = [5, 140, 150, 420, 999];
        let fine = replay(&onsets, 1500, 1);
        assert!(fine.len() > 15, "{fine:?}");
        // The pulses come 30 after their onsets, each at its own time.
        let pulses: Vec<u64> = fine
            .iter()
            .filter(|(_, c)| c.starts_with("Pulse"))
            .map(|&(t, _)| t)
            .collect();
        assert_eq!(pulses, vec![35, 170, 180, 450, 1029]);
        for step in [7, 100, 333, 1500] {
            assert_eq!(replay(&onsets, 1500, step), fine, "jumps of {step}");
        }
    }

    #[test]
    fn a_deadline_that_does_not_move_stops_the_catch_up() {
        let mut calls = 0;
        let ran = catch_up(
            &mut calls,
            10,
            |_| Some(3),
            |c, _| {
                *c += 1;
                Ok::<(), ()>(())
            },
        );
        assert_eq!(ran, Ok(1));
        assert_eq!(calls, 1);
        let mut nothing = ();
        assert_eq!(
            catch_up(&mut nothing, 10, |_| None, |_, _| Err("never")),
            Ok(0)
        );
    }
}
