//! The crate's error type.

use std::path::PathBuf;

/// Everything that can go wrong while writing or reading a Hybrot recording.
///
/// Damage to a file (truncation, a bad CRC) is only an error for the strict
/// readers; the tolerant ones report it in `damage` instead.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// The operating system refused a read, write, create or flush.
    #[error("I/O error on {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The file does not start with the MCAP magic bytes.
    #[error("{path} is not an MCAP file: {reason}")]
    NotMcap { path: PathBuf, reason: String },
    /// The magic is there but not even the header record could be read.
    #[error("{path}: nothing readable: {description}")]
    Unreadable { path: PathBuf, description: String },
    /// The strict reader found damage (truncation, bad CRC, missing footer...).
    #[error("{path}: recording is damaged: {description}")]
    Damaged { path: PathBuf, description: String },
    /// The mcap writer failed (I/O below it, too many channels, ...).
    #[error("MCAP writer error: {0}")]
    Mcap(#[from] mcap::McapError),
    /// A record could not be turned into JSON (only possible with exotic data).
    #[error("serialising a message for topic {topic}: {source}")]
    Serialize {
        topic: String,
        #[source]
        source: serde_json::Error,
    },
    /// A record could not be CDR-encoded (a channel name with a NUL byte).
    #[error("encoding a message for topic {topic}: {reason}")]
    Encode { topic: String, reason: String },
    /// A JSON message on a topic this crate knows did not decode as its record type.
    #[error("decoding message {index} of topic {topic}: {source}")]
    Decode {
        topic: String,
        /// 0-based index of the message within its topic, in file order.
        index: u64,
        #[source]
        source: serde_json::Error,
    },
    /// A CDR message (`/acq/samples`) did not decode.
    #[error("decoding message {index} of topic {topic}: {reason}")]
    DecodeCdr {
        topic: String,
        /// 0-based index of the message within its topic, in file order.
        index: u64,
        reason: String,
    },
    /// A health record's stage name would not give a readable
    /// `/stages/<stage>/health` topic (empty or containing '/').
    #[error("invalid stage name {stage:?} for a health topic")]
    InvalidStage { stage: String },
    /// A known topic was recorded with an encoding this crate does not read
    /// (`json` everywhere; `json` or `cdr` for `/acq/samples`).
    #[error("topic {topic} uses message encoding {encoding:?}, which Hybrot does not read there")]
    Encoding { topic: String, encoding: String },
}
