//! A virtual preparation: the Prinz, Bucher & Marder (2004) pyloric network (AB/PD,
//! LP, PY with the Prinz (2003) conductances and graded synapses) as a recording
//! source with ground truth, whose rhythm answers injected current.
//!
//! - [`channels`]: gating functions and their lookup table;
//! - [`parameters`]: the published parameter sets;
//! - [`network`]: the model and its exponential-Euler step (checked against the
//!   reference implementation, `mackelab/pyloric`, in `tests/`);
//! - [`preparation`]: the card's view: steps per sample, noise current, injection,
//!   the extracellular and intracellular channels, truth spikes and bursts.

pub mod channels;
pub mod network;
pub mod parameters;
pub mod preparation;

pub use network::Network;
pub use parameters::CircuitParameters;
pub use preparation::{ChannelSignal, PreparationParams, VirtualPreparation};

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod validation_tests;

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod realistic_tests;
