//! Pure signal-processing and control algorithms for Hybrot, the real-time closed loop
//! between a crab pyloric CPG recording (neurons LP, PY, PD) and a robot / current
//! injector.
//!
//! Everything here is data in, data out: time is passed in as sample indices or `u64`
//! nanoseconds, nothing does I/O, spawns threads or talks to other processes, and the
//! per-sample paths do not allocate (buffers are sized in constructors). Invalid
//! parameters are reported as [`AlgoError`] by constructors instead of panicking.
//!
//! Modules, in pipeline order:
//! - [`codes`]: a converter's codes and the volts they stand for (Comedi's polynomial).
//! - [`normalise`]: Welford statistics and the per-channel z-score normaliser.
//! - [`window`]: 200-sample windows with hop 100, centred on their maximum.
//! - [`frontend`]: the window stage's algorithm (normaliser + windower), live and
//!   as a whole-recording replay.
//! - [`threshold`]: the lab's two-electrode threshold classifier (the "ground truth").
//! - [`threshold_calibration`]: its thresholds set per preparation from a calibration span.
//! - [`fsm`]: the sequence rectifier that turns labels into burst onsets.
//! - [`intervals`]: per-cycle period and the LP-PD / PY-PD invariants, linear fits.
//! - [`safety`]: the current-injection planner (amplitude, pulse, duty, watchdog limits).
//! - [`stimulation`]: when the controller sends commands (burst-triggered pulses,
//!   the heartbeat) and the robot's step clock.
//! - [`features`]: the thesis's hand features of a window (energy, amplitude,
//!   FFT-weighted mean frequency) for k-means.
//! - [`latency_histogram`]: latency percentiles in bounded memory (an HDR histogram).
//! - [`jaccard`]: the thesis's accuracy metric (Jaccard index of detection periods).
//! - [`invariants`]: the invariant controller (10-cycle calibration, frequency and
//!   amplitude multiples), label rotation for the "other intervals" comparison, and
//!   the R² of each interval against the period.
//! - [`persistent`]: what a restarted stage takes over (each owner's serde form, versioned).
//! - [`timeline`]: every deadline a jumping (replay) clock passed, run in time order.
//! - [`wake`]: which acquired samples must go down the pipeline at once (the
//!   classifier's decision points), so that the others can wait in larger blocks.
//! - [`payload`]: the live pipeline's message sizes (channels, block, window), which
//!   the configuration checks at load time and `hybrot-ipc-schema` sizes its messages by.
//!
//! Percentile statistics live in `hybrot-recording` (`stats`), beside the reports
//! that use them; the simulated preparations a card samples (synthetic, the
//! conductance-based model, the square wave) in `hybrot-preparation`; what the
//! invariants drive (the robot's oscillators, one robot's drive, robot-rescue's
//! trigger) in `hybrot-robot-control`.
//!
//! The first step of the pipeline, a [`Normaliser`] calibrating and then z-scoring:
//!
//! ```
//! use hybrot_algo::Normaliser;
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let mut norm = Normaliser::new(1, 4)?; // one channel, 4 calibration samples
//! let mut z = [0.0f32];
//! for x in [1.0, 3.0, 1.0, 3.0] {
//!     assert!(!norm.push(&[x], &mut z)); // calibration samples are not emitted
//! }
//! assert!(norm.is_calibrated());
//! assert!(norm.push(&[4.0], &mut z)); // (4 - mean 2) / std 1
//! assert!((z[0] - 2.0).abs() < 1e-6);
//! # Ok(())
//! # }
//! ```

pub mod codes;
pub mod features;
pub mod frontend;
pub mod fsm;
pub mod intervals;
pub mod invariants;
pub mod jaccard;
pub mod latency_histogram;
pub mod normalise;
pub mod payload;
pub mod persistent;
pub mod safety;
pub mod stimulation;
pub mod switch_log;
pub mod threshold;
pub mod threshold_calibration;
pub mod timeline;
pub mod wake;
pub mod window;

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod real_data_tests;

pub use fsm::{FsmParams, Onset, SequenceFsm};
pub use intervals::{linear_fit, Cycle, CycleTracker, LinearFit};
pub use invariants::LabelRotation;
pub use normalise::{Normaliser, Welford};
pub use safety::{OutputChange, OutputPlanner, Request, SafetyLimits, WriteReason};
pub use threshold::{ThresholdClassifier, ThresholdParams};
pub use window::{centre_on_max, WindowInfo, Windower};

/// Errors for invalid parameters handed to constructors and validators.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AlgoError {
    /// A parameter is out of its allowed range.
    #[error("invalid parameter `{name}`: {reason}")]
    InvalidParameter {
        /// The parameter's name as it appears in the API.
        name: &'static str,
        /// What is wrong with it, including the offending value.
        reason: String,
    },
}

impl AlgoError {
    /// `name` is out of range: `reason` says how, with the offending value.
    pub fn invalid(name: &'static str, reason: impl Into<String>) -> Self {
        AlgoError::InvalidParameter {
            name,
            reason: reason.into(),
        }
    }
}

/// A neuron label as produced by classifiers. The discriminants are the wire values.
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Label {
    /// No neuron (background activity).
    Noise = 0,
    /// Lateral pyloric neuron.
    Lp = 1,
    /// Pyloric neuron.
    Py = 2,
    /// Pyloric dilator neuron.
    Pd = 3,
}

impl Label {
    /// Every label, in wire order.
    pub const ALL: [Label; 4] = [Label::Noise, Label::Lp, Label::Py, Label::Pd];

    /// The three neurons (every label but Noise), in the rhythm's order.
    pub const NEURONS: [Label; 3] = [Label::Lp, Label::Py, Label::Pd];

    /// The neuron that fires after this one in the triphasic rhythm (LP → PY → PD → LP).
    /// Noise has no place in the sequence and maps to itself.
    pub fn next_in_sequence(self) -> Label {
        match self {
            Label::Lp => Label::Py,
            Label::Py => Label::Pd,
            Label::Pd => Label::Lp,
            Label::Noise => Label::Noise,
        }
    }

    /// The label for a wire value, `None` for values other than 0..=3.
    #[inline]
    pub fn from_u8(value: u8) -> Option<Label> {
        match value {
            0 => Some(Label::Noise),
            1 => Some(Label::Lp),
            2 => Some(Label::Py),
            3 => Some(Label::Pd),
            _ => None,
        }
    }

    /// The wire value.
    pub fn as_u8(self) -> u8 {
        self as u8
    }

    /// The name recordings, models and configuration files use: "LP", "PY",
    /// "PD" or "noise". The one place a label becomes text.
    pub fn name(self) -> &'static str {
        match self {
            Label::Noise => "noise",
            Label::Lp => "LP",
            Label::Py => "PY",
            Label::Pd => "PD",
        }
    }

    /// The label [`Label::name`] gives, or `None` (case-sensitive: files are
    /// written by [`Label::name`]). The one place text becomes a label.
    pub fn from_name(name: &str) -> Option<Label> {
        Label::ALL.into_iter().find(|l| l.name() == name)
    }

    /// The neuron [`Label::name`] gives, or `None` for "noise" and anything else
    /// (configuration fields that name a neuron).
    pub fn neuron_from_name(name: &str) -> Option<Label> {
        Label::from_name(name).filter(|l| *l != Label::Noise)
    }
}

/// Deserializes a neuron from its [`Label::name`] ("LP", "PY" or "PD"): for a
/// library parameter struct's `#[serde(deserialize_with = ...)]`, so that a
/// configuration key naming a neuron is read the one way labels are.
pub fn neuron_by_name<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Label, D::Error> {
    let name = <std::borrow::Cow<'de, str> as serde::Deserialize>::deserialize(d)?;
    Label::neuron_from_name(&name).ok_or_else(|| {
        serde::de::Error::invalid_value(
            serde::de::Unexpected::Str(&name),
            &"a neuron: \"LP\", \"PY\" or \"PD\"",
        )
    })
}

impl std::fmt::Display for Label {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// What one input channel records, for the spike sorter: which neurons its spikes
/// can belong to. The one place a role becomes text and back.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ElectrodeRole {
    /// A nerve with all three neurons' units (the lateral ventricular nerve).
    Lvn,
    /// A nerve with PD's units only (the pyloric dilator nerve).
    Pdn,
    /// A nerve with PY's units only.
    Pyn,
    /// PD's membrane potential (an intracellular electrode): its spikes are PD's.
    PdIntracellular,
    /// Not used for sorting.
    Unused,
}

impl ElectrodeRole {
    pub const ALL: [ElectrodeRole; 5] = [
        ElectrodeRole::Lvn,
        ElectrodeRole::Pdn,
        ElectrodeRole::Pyn,
        ElectrodeRole::PdIntracellular,
        ElectrodeRole::Unused,
    ];

    /// "lvn", "pdn", "pyn", "pd-intracellular" or "unused".
    pub fn name(self) -> &'static str {
        match self {
            ElectrodeRole::Lvn => "lvn",
            ElectrodeRole::Pdn => "pdn",
            ElectrodeRole::Pyn => "pyn",
            ElectrodeRole::PdIntracellular => "pd-intracellular",
            ElectrodeRole::Unused => "unused",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|r| r.name() == name)
    }

    /// The one neuron every spike of this electrode belongs to, if it sees one.
    pub fn sole_neuron(self) -> Option<Label> {
        match self {
            ElectrodeRole::Pdn | ElectrodeRole::PdIntracellular => Some(Label::Pd),
            ElectrodeRole::Pyn => Some(Label::Py),
            ElectrodeRole::Lvn | ElectrodeRole::Unused => None,
        }
    }
}

impl std::fmt::Display for ElectrodeRole {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Shared helpers for tests that read `../shared/data`.
#[cfg(test)]
pub(crate) mod test_data {
    use std::path::PathBuf;

    /// `<shared>/data/<rel>` next to the workspace (`/work/main/../shared`) or
    /// next to the crate (`algo/../../shared`), whichever exists. The tests that
    /// call this are `#[ignore = "needs ../shared/data ..."]` (counted, not run by
    /// a plain `cargo test`); run with `--include-ignored` (as CI does), a missing
    /// file fails them.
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

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    fn label_sequence_cycles_through_the_three_neurons() {
        assert_eq!(Label::Lp.next_in_sequence(), Label::Py);
        assert_eq!(Label::Py.next_in_sequence(), Label::Pd);
        assert_eq!(Label::Pd.next_in_sequence(), Label::Lp);
        assert_eq!(Label::Noise.next_in_sequence(), Label::Noise);
    }

    #[test]
    fn label_wire_values_round_trip() {
        for v in 0u8..=3 {
            let l = Label::from_u8(v);
            assert_eq!(l.map(Label::as_u8), Some(v));
        }
        for v in 4u8..=255 {
            assert_eq!(Label::from_u8(v), None);
        }
        assert_eq!(Label::Pd.as_u8(), 3);
    }

    #[test]
    fn label_names_round_trip_and_nothing_else_parses() {
        let names: Vec<_> = Label::ALL.iter().map(|l| l.name()).collect();
        assert_eq!(names, ["noise", "LP", "PY", "PD"]);
        for l in Label::ALL {
            assert_eq!(Label::from_name(l.name()), Some(l));
            assert_eq!(l.to_string(), l.name());
        }
        for bad in ["", "lp", "Noise", "PD ", "AB", "1"] {
            assert_eq!(Label::from_name(bad), None, "{bad:?}");
            assert_eq!(Label::neuron_from_name(bad), None, "{bad:?}");
        }
        for n in Label::NEURONS {
            assert_eq!(Label::neuron_from_name(n.name()), Some(n));
        }
        assert_eq!(Label::neuron_from_name("noise"), None);
    }
}
