//! The live pipeline's message sizes: `hybrot-ipc-schema` sizes its fixed-size
//! messages by these and the configuration refuses, at load time, a file that
//! would not fit them. One definition for both, here because the configuration
//! does not depend on the IPC crate (the algorithms themselves take more:
//! [`crate::window::MAX_WINDOW_LEN`], [`crate::normalise::MAX_CHANNELS`]).

/// Most input channels one sample block carries (`pipeline.channels`).
pub const MAX_CHANNELS: usize = 4;
/// Most samples one sample block carries, 6.4 ms at 10 kHz
/// (`acquire.block_max_samples`).
pub const MAX_BLOCK_SAMPLES: usize = 64;
/// Longest window the window stage sends to classify (`window.window_samples`).
pub const MAX_WINDOW_SAMPLES: usize = 512;
