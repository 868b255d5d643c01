//! How a stage takes its messages in: every message counted as it arrives
//! (`messages_in`), given its arrival time for the stage's trace stamp, and a
//! restarted upstream's repeats dropped before the stage sees them. One
//! helper for every stage, instead of the same four lines in each loop.

use std::cell::Cell;
use std::fmt::Debug;

use hybrot_ipc_schema::{Stage, TraceHeader, Traced};
use iceoryx2::prelude::ZeroCopySend;

use crate::ipc::Input;
use crate::stage::{Counters, RepeatFilter};
use crate::{monotonic_ns, RuntimeError};

/// When a message arrived; stamps what the stage publishes for it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Arrival {
    pub recv_ns: u64,
}

impl Arrival {
    /// Appends this stage's stamp (arrival, now) to `trace`; returns now, the
    /// publish time.
    pub fn stamp(self, trace: &mut TraceHeader, stage: Stage) -> u64 {
        let pub_ns = monotonic_ns();
        trace.push_stamp(stage, self.recv_ns, pub_ns);
        pub_ns
    }
}

/// A stage's subscription with its counting and repeat filter.
pub struct StageInput<T: ZeroCopySend + Debug + 'static> {
    input: Input<T>,
    /// `None`: every message is new (a source that never repeats). A cell, so
    /// the stage loop can hold the input's doorbell while it takes messages.
    repeats: Option<Cell<RepeatFilter>>,
}

impl<T: ZeroCopySend + Debug + Copy + Traced + 'static> StageInput<T> {
    /// Drops the messages a restarted upstream republishes (those not newer
    /// than the last one taken, by trace origin).
    pub fn new_only(input: Input<T>) -> Self {
        Self {
            input,
            repeats: Some(Cell::new(RepeatFilter::default())),
        }
    }

    /// Takes every message (the upstream never repeats one).
    pub fn every(input: Input<T>) -> Self {
        Self {
            input,
            repeats: None,
        }
    }

    pub fn input(&self) -> &Input<T> {
        &self.input
    }

    /// Calls `f` with each new message waiting, read where it lies in shared
    /// memory, until none is left or `f` fails. Every message received counts
    /// in `counters.messages_in`, repeats included.
    pub fn for_each_new<E: From<RuntimeError>>(
        &self,
        counters: &mut Counters,
        mut f: impl FnMut(&T, Arrival, &mut Counters) -> Result<(), E>,
    ) -> Result<(), E> {
        loop {
            let repeats = &self.repeats;
            let step = self.input.receive_with(|m| {
                let arrival = Arrival {
                    recv_ns: monotonic_ns(),
                };
                counters.messages_in += 1;
                let new = repeats.as_ref().is_none_or(|cell| {
                    let mut r = cell.get();
                    let new = r.take(m.trace().origin_sample);
                    cell.set(r);
                    new
                });
                if new {
                    f(m, arrival, counters)
                } else {
                    Ok(())
                }
            })?;
            match step {
                None => return Ok(()),
                Some(result) => result?,
            }
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::ipc::{remove_prefix_resources_in, Ipc, Rate};
    use hybrot_ipc_schema::BurstEvent;

    fn event(origin: u64) -> BurstEvent {
        BurstEvent {
            trace: TraceHeader::new(origin, origin * 100),
            seq: origin,
            ..BurstEvent::default()
        }
    }

    /// Publishes events with these trace origins and returns the seqs a
    /// stage input took and the messages it counted.
    fn take(origins: &[u64], new_only: bool, tag: &str) -> (Vec<u64>, u64) {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("iox");
        let prefix = format!("rc{tag}{}_", std::process::id());
        let taken = {
            let ipc = Ipc::open_in("hybrot-test", &prefix, &root).expect("node");
            let mut out = ipc
                .output::<BurstEvent>("test/events", Rate::Sparse)
                .unwrap();
            let input = ipc
                .input::<BurstEvent>("test/events", Rate::Sparse)
                .unwrap();
            let input = if new_only {
                StageInput::new_only(input)
            } else {
                StageInput::every(input)
            };
            for &o in origins {
                out.send(&event(o)).unwrap();
            }
            let mut counters = Counters::default();
            let mut seen = Vec::new();
            input
                .for_each_new(&mut counters, |e, arrival, counters| {
                    let mut trace = e.trace;
                    let pub_ns = arrival.stamp(&mut trace, Stage::Fsm);
                    assert!(pub_ns >= arrival.recv_ns);
                    assert_eq!(
                        trace.stamps().last().map(|s| s.stage),
                        Some(Stage::Fsm as u8)
                    );
                    counters.messages_out += 1;
                    seen.push(e.seq);
                    Ok::<(), RuntimeError>(())
                })
                .unwrap();
            assert_eq!(counters.messages_out, seen.len() as u64);
            (seen, counters.messages_in)
        };
        remove_prefix_resources_in(&prefix, &root);
        taken
    }

    #[test]
    fn a_restarted_upstreams_repeats_are_counted_but_not_seen() {
        // An upstream restarted after origin 3 republishes 2 and 3.
        assert_eq!(take(&[1, 2, 3, 2, 3, 4], true, "n"), (vec![1, 2, 3, 4], 6));
        assert_eq!(
            take(&[1, 2, 3, 2, 3, 4], false, "e"),
            (vec![1, 2, 3, 2, 3, 4], 6)
        );
    }
}
