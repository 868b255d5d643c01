//! Sample blocks cut from the sampler's ring: consecutive ticks only, each
//! block stamped with its newest sample as the trace origin.

use hybrot_ipc_schema::{SampleBlock, Stage, TraceHeader};
use hybrot_runtime::monotonic_ns;

use crate::sampler::Tick;

/// Cuts blocks from the ring, counting the samples missing between them.
#[derive(Debug, Default)]
pub struct BlockCutter {
    next_index: Option<u64>,
}

impl BlockCutter {
    /// The index after the newest sample published (`None` before the first).
    pub fn next_index(&self) -> Option<u64> {
        self.next_index
    }

    /// Moves up to `take` consecutive ticks from `ring` into `block` (written
    /// where it lies, for the subscribers to read), adds the samples missing
    /// before them to `drops`, and stamps the block as acquisition's, taken at
    /// `recv_ns`. A gap in the indices (a ring overflow) ends the block: the
    /// next one starts after it. False when the ring held nothing.
    pub fn cut(
        &mut self,
        ring: &mut rtrb::Consumer<Tick>,
        block: &mut SampleBlock,
        take: usize,
        channels: usize,
        recv_ns: u64,
        drops: &mut u64,
    ) -> bool {
        block.len = 0;
        block.channel_count = channels as u32;
        let capacity = block.capacity();
        let channels = block.channels();
        for _ in 0..take.min(capacity) {
            let Ok(tick) = ring.peek().copied() else {
                break;
            };
            if block.len > 0 && tick.index != block.first_sample + block.len as u64 {
                break;
            }
            let _ = ring.pop();
            if let Some(expected) = self.next_index {
                *drops += tick.index.saturating_sub(expected);
            }
            self.next_index = Some(tick.index + 1);
            let i = block.len as usize;
            if i == 0 {
                block.first_sample = tick.index;
            }
            block.t_acq_ns[i] = tick.t_acq_ns;
            for (c, value) in tick.values.iter().enumerate().take(channels) {
                block.values[c * capacity + i] = *value;
            }
            block.len += 1;
        }
        let Some(last) = block.len().checked_sub(1) else {
            return false;
        };
        block.trace = TraceHeader::new(block.first_sample + last as u64, block.t_acq_ns[last]);
        block
            .trace
            .push_stamp(Stage::Acquire, recv_ns, monotonic_ns());
        true
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use hybrot_ipc_schema::MAX_CHANNELS;

    fn tick(index: u64) -> Tick {
        let mut values = [0.0; MAX_CHANNELS];
        values[0] = index as f32;
        values[1] = -(index as f32);
        Tick {
            index,
            t_acq_ns: index * 100,
            values,
        }
    }

    #[test]
    fn a_block_holds_consecutive_samples_and_counts_what_is_missing() {
        let (mut tx, mut rx) = rtrb::RingBuffer::<Tick>::new(16);
        for i in [10, 11, 12, 15, 16, 17, 18] {
            tx.push(tick(i)).unwrap();
        }
        let mut cutter = BlockCutter::default();
        let mut block = Box::<SampleBlock>::default();
        let mut drops = 0;
        // Up to 8 asked for: the gap after 12 ends the first block.
        assert!(cutter.cut(&mut rx, &mut block, 8, 2, 5, &mut drops));
        assert_eq!((block.first_sample, block.len), (10, 3));
        assert_eq!(block.channel(1), [-10.0, -11.0, -12.0]);
        assert_eq!(block.t_acq_ns[..3], [1000, 1100, 1200]);
        assert_eq!(block.trace.origin_sample, 12);
        assert_eq!(block.trace.t_acq_ns, 1200);
        assert_eq!(drops, 0);
        // The next block starts after the gap, whose two samples are counted;
        // `take` bounds it.
        assert!(cutter.cut(&mut rx, &mut block, 3, 2, 5, &mut drops));
        assert_eq!((block.first_sample, block.len), (15, 3));
        assert_eq!(drops, 2);
        assert!(cutter.cut(&mut rx, &mut block, 8, 2, 5, &mut drops));
        assert_eq!((block.first_sample, block.len), (18, 1));
        assert_eq!(cutter.next_index(), Some(19));
        // An empty ring publishes nothing.
        assert!(!cutter.cut(&mut rx, &mut block, 8, 2, 5, &mut drops));
        assert_eq!(drops, 2);
    }

    #[test]
    fn eight_channels_are_cut_in_blocks_of_at_most_32() {
        let (mut tx, mut rx) = rtrb::RingBuffer::<Tick>::new(64);
        for i in 0..40 {
            let mut t = tick(i);
            for (c, v) in t.values.iter_mut().enumerate() {
                *v = (c as u64 * 100 + i) as f32;
            }
            tx.push(t).unwrap();
        }
        let mut cutter = BlockCutter::default();
        let mut block = Box::<SampleBlock>::default();
        let mut drops = 0;
        assert!(cutter.cut(&mut rx, &mut block, 64, 8, 5, &mut drops));
        assert_eq!((block.first_sample, block.len), (0, 32));
        for c in 0..8 {
            assert_eq!(block.channel(c)[0], (c * 100) as f32);
            assert_eq!(block.channel(c)[31], (c * 100 + 31) as f32);
        }
        assert!(cutter.cut(&mut rx, &mut block, 64, 8, 5, &mut drops));
        assert_eq!((block.first_sample, block.len), (32, 8));
        assert_eq!(block.channel(7)[7], 739.0);
        assert_eq!(drops, 0);
    }
}
