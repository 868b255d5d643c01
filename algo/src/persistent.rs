//! State an algorithm keeps across its stage's restarts.
//!
//! The type that owns the state says what is saved (its serde form) and which
//! version of that form it reads; `hybrot_runtime::persist` only stores it. One
//! format for every stage: a JSON object holding `version` beside the state's
//! own fields.

use serde::de::DeserializeOwned;
use serde::Serialize;

/// A piece of state a restarted stage takes over.
pub trait Persistent: Serialize + DeserializeOwned {
    /// The form's version: raised whenever a field is added, removed or changes
    /// meaning, so a stage never takes over a file it would misread.
    const VERSION: u32;

    /// What serde cannot check (ranges, one field against another). A state that
    /// is not usable is not taken over: the stage starts as on a first start.
    fn is_usable(&self) -> bool {
        true
    }
}
