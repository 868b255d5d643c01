//! The simulated preparations a simulated card samples tick by tick, with their
//! ground truth: what stands in for a crab's stomatogastric nervous system when
//! none is on the rig, and the test beds the sorters are judged on.
//!
//! Modules:
//! - [`synthetic`]: a deterministic synthetic two-channel pyloric recording (spike
//!   trains and a PD slow wave) with truth.
//! - [`pyloric_model`]: a conductance-based pyloric network (Prinz et al. 2004)
//!   sampled as a virtual preparation with truth (nerves, intracellular channels,
//!   conduction delays).
//! - [`square`]: a drift-free square wave for pass-through latency tests.
//!
//! Both pyloric sources are a [`Preparation`]: the card in `hybrot-acquire` and
//! `hybrot simulate` sample either through it. A separate crate from `hybrot-algo`
//! (the signal path) because these are sources, not steps of the path, and 4,200
//! lines of models that neither the stages' hot path nor the robot need.
//!
//! ```
//! use hybrot_preparation::{Preparation, PyloricGenerator, SyntheticParams, TruthRecord};
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let mut card: Box<dyn Preparation> = Box::new(PyloricGenerator::new(SyntheticParams::default())?);
//! let mut out = [0.0f32; 2];
//! let mut spikes = 0;
//! for _ in 0..20_000 {
//!     // 2 s at 10 kHz, no current injected.
//!     card.next_sample(0.0, &mut out, &mut |t| {
//!         if matches!(t, TruthRecord::Spike { .. }) {
//!             spikes += 1;
//!         }
//!     });
//! }
//! assert_eq!(card.sample_index(), 20_000);
//! assert!(spikes > 10, "{spikes} spikes in 2 s");
//! # Ok(())
//! # }
//! ```

pub mod pyloric_model;
pub mod square;
pub mod synthetic;

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod pipeline_tests;

pub use square::SquareWave;
pub use synthetic::{PyloricGenerator, SyntheticParams, SyntheticRecording, TruthRecord};

/// A simulated preparation a card samples tick by tick: the synthetic
/// generator ([`PyloricGenerator`]) or the conductance-based network
/// ([`pyloric_model::VirtualPreparation`]). One card type and the offline simulator
/// serve both through it.
pub trait Preparation: Send {
    /// Produces the next sample given the current (nA) injected at this tick, one
    /// value per card channel in `out` (V): the synthetic generator's `out[0]` is the
    /// extracellular nerve, `out[1]` the PD intracellular, further channels 0; the
    /// virtual preparation's are its `channel_signals`. Calls `truth` for each
    /// ground-truth record completed at this sample. Allocates nothing.
    fn next_sample(
        &mut self,
        injected_na: f32,
        out: &mut [f32],
        truth: &mut dyn FnMut(TruthRecord),
    );
    /// Index of the next sample (= samples produced so far).
    fn sample_index(&self) -> u64;
}

impl Preparation for PyloricGenerator {
    fn next_sample(
        &mut self,
        injected_na: f32,
        out: &mut [f32],
        truth: &mut dyn FnMut(TruthRecord),
    ) {
        let mut pair = [0.0f32; 2];
        PyloricGenerator::next_sample(self, injected_na, &mut pair, truth);
        for (c, o) in out.iter_mut().enumerate() {
            *o = pair.get(c).copied().unwrap_or(0.0);
        }
    }

    fn sample_index(&self) -> u64 {
        PyloricGenerator::sample_index(self)
    }
}

impl Preparation for pyloric_model::VirtualPreparation {
    fn next_sample(
        &mut self,
        injected_na: f32,
        out: &mut [f32],
        truth: &mut dyn FnMut(TruthRecord),
    ) {
        pyloric_model::VirtualPreparation::next_sample(self, injected_na, out, truth);
    }

    fn sample_index(&self) -> u64 {
        pyloric_model::VirtualPreparation::sample_index(self)
    }
}

/// Shared helpers for tests that read `../shared/data`.
#[cfg(test)]
pub(crate) mod test_data {
    use std::path::PathBuf;

    /// `<shared>/data/<rel>` beside the checkout; the tests that call this are
    /// `#[ignore = "needs ../shared/data ..."]` and fail when it is missing.
    pub fn shared_data(rel: &str) -> PathBuf {
        let manifest = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
        let candidates = [
            manifest.join("../../shared/data").join(rel),
            manifest.join("../shared/data").join(rel),
        ];
        match candidates.into_iter().find(|p| p.exists()) {
            Some(path) => path,
            None => panic!("needs ../shared/data/{rel} beside the checkout (see its README)"),
        }
    }
}
