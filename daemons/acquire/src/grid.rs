//! The pipeline's sample clock, kept across acquisition restarts.

use hybrot_algo::persistent::Persistent;
use hybrot_runtime::clock::monotonic_ns;
use hybrot_runtime::persist::StateFile;

/// The pipeline's sample clock: sample `i` is due at `origin_ns + i * period_ns`.
/// Saved by the first acquisition process of a run and taken over by a restarted
/// one, so indices go on growing with the time elapsed: none is reused, and the
/// samples missed while acquisition was down show as a gap of their true length.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct SampleGrid {
    pub origin_ns: u64,
    pub period_ns: u64,
}

impl Persistent for SampleGrid {
    const VERSION: u32 = 1;

    fn is_usable(&self) -> bool {
        self.period_ns > 0
    }
}

impl SampleGrid {
    /// The first index whose time is at or after `now_ns`.
    pub fn first_index_from(self, now_ns: u64) -> u64 {
        now_ns
            .saturating_sub(self.origin_ns)
            .div_ceil(self.period_ns)
    }

    pub fn time_of(self, index: u64) -> u64 {
        self.origin_ns + index * self.period_ns
    }
}

/// The saved grid when this is a restart (and the period has not changed);
/// `None` on a run's first start, whose sampler then anchors a new grid at its
/// first sample ([`crate::sampler::anchor_grid`]).
pub fn saved_grid(state: &StateFile, period_ns: u64) -> Option<SampleGrid> {
    match state.take_over::<SampleGrid>() {
        Some(g) if g.period_ns == period_ns => {
            tracing::info!(
                "took over the sample clock of the previous acquisition: indices continue from {}",
                g.first_index_from(monotonic_ns())
            );
            Some(g)
        }
        Some(_) => {
            tracing::warn!("the saved sample clock has another period; starting a new one");
            None
        }
        None => None,
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn the_grid_continues_the_numbering_with_the_time_elapsed() {
        let g = SampleGrid {
            origin_ns: 1_000_000,
            period_ns: 100_000,
        };
        let saved = hybrot_runtime::persist::encode(&g).unwrap();
        assert_eq!(hybrot_runtime::persist::decode::<SampleGrid>(&saved), Ok(g));
        assert_eq!(g.first_index_from(0), 0);
        assert_eq!(g.first_index_from(1_000_000), 0);
        assert_eq!(g.first_index_from(1_000_001), 1);
        // 2.5 s later: index 25 000, on the grid.
        assert_eq!(g.first_index_from(2_501_000_000), 25_000);
        assert_eq!(g.time_of(25_000), 2_501_000_000);
        let stopped = SampleGrid { period_ns: 0, ..g };
        let saved = hybrot_runtime::persist::encode(&stopped).unwrap();
        assert!(hybrot_runtime::persist::decode::<SampleGrid>(&saved).is_err());
    }
}
