//! The runtime every Hybrot stage process is built on.
//!
//! It owns the iceoryx2 plumbing ([`ipc`]: one node per process, services
//! declared identically everywhere, notifying publishers and waitable
//! subscribers), the stage skeleton ([`stage`]: start-up, health reports,
//! the wait-then-step loop, SIGINT/SIGTERM), real-time thread setup
//! ([`realtime`]), monotonic time ([`clock`]), restarts ([`restart`]) and what
//! a run starts ([`plan`]), how a stage takes its messages in ([`receive`]) and
//! what it keeps across a restart ([`persist`]); also one process per stage and
//! knowing when one has died ([`liveness`]), the shared signal handling
//! ([`signals`]), systemd notifications ([`notify`]) and replay mode on the
//! sample clock ([`replay`]). Algorithms live in
//! `hybrot-algo`, the card backends in `hybrot-cards`; a stage's `main` wires
//! settings → library objects → loop (at most 300 lines; what a stage decides
//! lives in the library crates or its own `lib.rs` modules).
//!
//! What `hybrot up` starts for the default settings, and the order it stops them in:
//!
//! ```
//! use hybrot_ipc_schema::Stage::{self, *};
//! use hybrot_runtime::plan::{stop_order, up_stages};
//! let settings = hybrot_config::Settings::default(); // every key at its default
//! let stages = up_stages(&settings);
//! // Sinks first, acquisition last; no robot by default.
//! assert_eq!(stages, [Record, Inject, Control, Fsm, Classify, Window, Acquire]);
//! let order: Vec<Stage> = stop_order(&stages).into_iter().map(|i| stages[i]).collect();
//! // The source stops first, the recorder last (it sees what the others sent).
//! assert_eq!(order, [Acquire, Window, Classify, Fsm, Control, Inject, Record]);
//! ```

pub mod clock;
pub mod doorbell;
pub mod ipc;
pub mod liveness;
pub mod notify;
pub mod persist;
pub mod plan;
pub mod realtime;
pub mod receive;
pub mod replay;
pub mod restart;
pub mod signals;
pub mod stage;

use std::path::PathBuf;

pub use clock::monotonic_ns;
pub use ipc::{Input, Ipc, Output, Rate};
pub use receive::{Arrival, StageInput};
pub use replay::{replay_clock, SampleClock};
pub use stage::{
    run_loop, Counters, GapCounter, LatencyTracker, Next, RepeatFilter, StageRuntime, Waiting,
};

/// Errors of the runtime.
#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    #[error("iceoryx2: {0}")]
    Ipc(String),
    #[error(transparent)]
    IpcRoot(Box<ipc::RootNotWritable>),
    #[error("iceoryx2 root {0:?}: not an absolute path to a directory (HYBROT_IPC_ROOT)")]
    IpcRootPath(String),
    #[error("invalid IPC prefix {0:?}: use 1-32 characters from [A-Za-z0-9_.-]")]
    Prefix(String),
    #[error("installing signal handlers: {0}")]
    Signals(std::io::Error),
    #[error(transparent)]
    Liveness(#[from] liveness::LivenessError),
}

/// A spike sorter chosen on a command line (`--classifier`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ClassifierChoice {
    /// The thesis's two-electrode threshold classifier.
    Threshold,
    /// k-means on window features (needs `--model`).
    Kmeans,
    /// Encoder + MLP (needs `--model`).
    Mlp,
    /// The spike-level sorter (needs `--model`).
    Spikes,
}

impl ClassifierChoice {
    /// The name `classify.method` uses.
    pub fn name(self) -> &'static str {
        match self {
            Self::Threshold => "threshold",
            Self::Kmeans => "kmeans",
            Self::Mlp => "mlp",
            Self::Spikes => "spikes",
        }
    }
}

/// The command line every stage binary accepts.
#[derive(Debug, Clone, clap::Parser)]
pub struct StageArgs {
    /// Pipeline configuration (TOML), the same file for every stage.
    #[arg(long, default_value = "config/sim.toml")]
    pub config: PathBuf,
    /// Overrides `classify.method`.
    #[arg(long, value_enum)]
    pub classifier: Option<ClassifierChoice>,
    /// Overrides `classify.model` (the file `hybrot train` wrote); with
    /// `--train-for`, where the live training writes its model.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Classify only: train the spike sorter on the first SECS of normalised
    /// samples, then switch to it (`hybrot up --train-for`).
    #[arg(long, value_name = "SECS")]
    pub train_for: Option<f64>,
    /// Classify only: with `--train-for`, the lowest neuron confidence switched to.
    #[arg(long)]
    pub min_confidence: Option<f64>,
}

impl StageArgs {
    /// Loads the configuration and applies the command-line overrides.
    pub fn settings(&self) -> anyhow::Result<hybrot_config::Settings> {
        let mut settings = hybrot_config::load(&self.config)?;
        if self.train_for.is_some() {
            // The model does not exist until the live training writes it.
            let (Some(ClassifierChoice::Spikes), Some(out)) = (self.classifier, &self.model) else {
                anyhow::bail!("--train-for needs --classifier spikes and --model OUT.json");
            };
            settings.override_live_training(out);
            return Ok(settings);
        }
        settings.override_classifier(
            self.classifier.map(ClassifierChoice::name),
            self.model.as_deref(),
        )?;
        Ok(settings)
    }
}

/// Parses the stage command line and loads the configuration it names.
pub fn stage_settings() -> anyhow::Result<hybrot_config::Settings> {
    use clap::Parser;
    StageArgs::parse().settings()
}
