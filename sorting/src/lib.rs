//! Window spike sorters for one extracellular electrode: the thesis's k-means on hand
//! features and its encoder + MLP, with what they need around them.
//!
//! - [`frontend`]: the offline twin of the window stage (z-score, 200/100 windows
//!   centred on their maximum), so training and replay see exactly what the live
//!   pipeline sees; plus window labels from the threshold classifier or ground truth.
//! - [`model`]: the model file (JSON, documented in `docs/models.md`) with the window,
//!   normaliser and feature settings and the class map inside, and the check that
//!   refuses a model trained for a different pipeline.
//! - [`kmeans`]: k-means (fitted by `linfa-clustering`) on standardised hand features.
//! - [`mlp`]: a 200 → 32 autoencoder and an MLP on its code → 4 classes, trained with
//!   `candle`.
//! - [`spikes`]: the spike-level sorter (detection, units by PCA and a Gaussian
//!   mixture, units → neurons by the rhythm), live and trained.
//! - [`mapping`]: cluster → neuron without labels (firing order, silent gaps and
//!   amplitude), with a confidence; or by majority vote when labels exist.
//! - [`pipeline`]: a model against the configured pipeline (the classify stage's checks).
//! - [`sorter`]: allocation-free inference for every model kind, the code the
//!   classify stage runs per window.
//! - [`train`]: the training drivers (window sorters, the spike sorter) and the
//!   offline sort.
//! - [`offline`]: a recording re-sorted with the stages' own code (what `hybrot
//!   evaluate --classifier` and `hybrot train` score).
//! - [`training`]: `hybrot train` as a library call (request in; model, evidence,
//!   picture and the decision whether it may be written out).
//! - [`class_map`]: a person's `--map` and `--roles`, parsed and applied.
//! - [`scoring`]: `hybrot evaluate` as a library call (which sorting, against
//!   which reference, from where).
//! - [`spike_report`]: what a spike training prints and draws (`hybrot train`, live).
//! - [`live_training`]: the spike sorter trained on the first seconds of a live run,
//!   then switched to (`hybrot up --train-for`).
//!
//! Training allocates freely (it is offline); inference does not allocate.
//!
//! A person's `--map` and `--roles`, parsed and checked:
//!
//! ```
//! use hybrot_algo::{ElectrodeRole, Label};
//! use hybrot_sorting::class_map::{parse_map, parse_roles};
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! // A model with classes 0..=5: class 3 is PY, class 5 noise.
//! assert_eq!(parse_map("3=PY, 5=noise", 6)?, [(3, Label::Py), (5, Label::Noise)]);
//! assert!(parse_map("6=PD", 6).is_err()); // no class 6
//! assert!(parse_map("3=PY,3=PD", 6).is_err()); // class 3 twice
//! // One role per channel, one of them the lvn.
//! assert_eq!(parse_roles("lvn,pdn", 2)?, [ElectrodeRole::Lvn, ElectrodeRole::Pdn]);
//! assert!(parse_roles("pdn,unused", 2).is_err());
//! # Ok(())
//! # }
//! ```

pub mod class_map;
pub mod frontend;
pub mod kmeans;
pub mod live_training;
pub mod mapping;
pub mod mlp;
pub mod model;
pub mod offline;
pub mod pipeline;
pub mod scoring;
pub mod sorter;
pub mod spike_report;
pub mod spikes;
pub mod train;
pub mod training;

pub use frontend::{FrontEnd, FrontEndSettings, WindowSet};
pub use model::{ModelFile, PipelineSignature};
pub use sorter::Sorter;

/// Why a model could not be trained, loaded or used.
#[derive(Debug, thiserror::Error)]
pub enum SortError {
    #[error(transparent)]
    Algo(#[from] hybrot_algo::AlgoError),
    #[error("{0}")]
    InvalidData(String),
    #[error("model file {path}: {reason}")]
    ModelFile { path: String, reason: String },
    #[error("model {path} does not fit the running pipeline:\n  {}", .mismatches.join("\n  "))]
    Mismatch {
        path: String,
        mismatches: Vec<String>,
    },
    #[error("k-means: {0}")]
    Kmeans(String),
    #[error("neural network training: {0}")]
    Candle(#[from] candle_core::Error),
    #[error("unsupervised mapping: {0}")]
    Mapping(String),
    #[error(transparent)]
    Io(#[from] std::io::Error),
    /// A request the recording or the model cannot satisfy (a user's flag).
    #[error("{0}")]
    Request(String),
    #[error("{context}: {cause}")]
    Config {
        context: String,
        cause: hybrot_config::ConfigError,
    },
    #[error(transparent)]
    Evaluation(#[from] hybrot_analysis::EvaluationError),
}

impl SortError {
    pub(crate) fn data(reason: impl Into<String>) -> Self {
        SortError::InvalidData(reason.into())
    }
}
