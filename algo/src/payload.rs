//! The live pipeline's message sizes: `hybrot-ipc-schema` sizes its fixed-size
//! messages by these and the configuration refuses, at load time, a file that
//! would not fit them. One definition for both, here because the configuration
//! does not depend on the IPC crate (the algorithms themselves take more:
//! [`crate::window::MAX_WINDOW_LEN`], [`crate::normalise::MAX_CHANNELS`]).

/// Most input channels one sample block carries (`pipeline.channels`).
pub const MAX_CHANNELS: usize = 8;
/// Most samples one sample block carries, 6.4 ms at 10 kHz
/// (`acquire.block_max_samples`), up to four channels.
pub const MAX_BLOCK_SAMPLES: usize = 64;
/// Most values (samples × channels) one sample block carries. A block's size
/// is fixed, so that every process maps the same service: wider blocks hold
/// fewer samples ([`block_samples_for`]) instead of every block growing with
/// the widest configuration a lab might run.
pub const MAX_BLOCK_VALUES: usize = 256;

/// Most samples a block of `channels` channels carries: 64 up to four
/// channels, 32 at eight.
#[inline]
pub const fn block_samples_for(channels: usize) -> usize {
    let channels = if channels == 0 { 1 } else { channels };
    let fit = MAX_BLOCK_VALUES / channels;
    if fit < MAX_BLOCK_SAMPLES {
        fit
    } else {
        MAX_BLOCK_SAMPLES
    }
}
/// Longest window the window stage sends to classify (`window.window_samples`).
pub const MAX_WINDOW_SAMPLES: usize = 512;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wider_blocks_hold_fewer_samples_within_the_same_values() {
        assert_eq!(block_samples_for(0), MAX_BLOCK_SAMPLES);
        for channels in 1..=4 {
            assert_eq!(block_samples_for(channels), MAX_BLOCK_SAMPLES);
        }
        assert_eq!(block_samples_for(5), 51);
        assert_eq!(block_samples_for(8), 32);
        for channels in 1..=MAX_CHANNELS {
            assert!(block_samples_for(channels) * channels <= MAX_BLOCK_VALUES);
            assert!(block_samples_for(channels) >= 1);
        }
    }
}
