//! What a stage keeps across its own restarts within one run.
//!
//! A stage that dies and is started again (by `hybrot up` or systemd) takes over
//! the state its previous process saved, so that a restart costs no new
//! calibration: the normaliser's statistics, the FSM's last event, the invariant
//! controller's bases, acquisition's clock origin, inject's duty history. Each
//! piece is a small file in `/dev/shm` named by the pipeline's IPC prefix
//! (`/dev/shm/<prefix>hybrot_<stage>_<what>.state`), written whole to a temporary
//! file and renamed over the old one, so a process killed mid-write leaves the
//! previous version, never half of one.
//!
//! One format for every piece: a JSON object with the owner's `version` beside
//! the state's own fields. What is saved belongs to the type that owns the state
//! ([`Persistent`]: its serde form, its version, its own consistency check);
//! this module only stores it, and refuses a file of another version.
//!
//! Whoever starts a new run clears the files ([`clear_run_state`]): `hybrot up`
//! at start, `hybrot reset-state` under systemd. A stage never decides on its own
//! that a file is stale.

use std::path::{Path, PathBuf};

use hybrot_algo::persistent::Persistent;
use hybrot_ipc_schema::Stage;
use serde::{Deserialize, Serialize};

/// Where state lives (tmpfs: survives a process, not a reboot).
const STATE_DIR: &str = "/dev/shm";
const SUFFIX: &str = ".state";

/// One stage's state file.
#[derive(Debug, Clone)]
pub struct StateFile {
    path: PathBuf,
}

impl StateFile {
    /// The file `what` of `stage` under `prefix`.
    pub fn new(prefix: &str, stage: Stage, what: &str) -> Self {
        Self::in_dir(Path::new(STATE_DIR), prefix, stage, what)
    }

    fn in_dir(dir: &Path, prefix: &str, stage: Stage, what: &str) -> Self {
        Self {
            path: dir.join(format!("{prefix}hybrot_{}_{what}{SUFFIX}", stage.name())),
        }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The saved text; `Ok(None)` when nothing was saved in this run.
    pub fn load(&self) -> std::io::Result<Option<String>> {
        match std::fs::read_to_string(&self.path) {
            Ok(text) => Ok(Some(text)),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(e),
        }
    }

    /// Replaces the saved text atomically (write a temporary file, rename it).
    pub fn save(&self, text: &str) -> std::io::Result<()> {
        let tmp = self.path.with_extension("tmp");
        std::fs::write(&tmp, text)?;
        std::fs::rename(&tmp, &self.path)
    }

    /// The saved state: `Ok(None)` when nothing was saved in this run, `Err`
    /// (why) when a file is there but cannot be taken over (unreadable, of
    /// another version, does not parse, not usable).
    pub fn load_state<T: Persistent>(&self) -> Result<Option<T>, String> {
        match self.load() {
            Ok(None) => Ok(None),
            Ok(Some(text)) => decode(&text).map(Some),
            Err(e) => Err(e.to_string()),
        }
    }

    /// Takes over the saved state, logging (not failing) when it cannot be
    /// taken over: the stage then starts from scratch, as on a first start.
    pub fn take_over<T: Persistent>(&self) -> Option<T> {
        self.load_state().unwrap_or_else(|why| {
            tracing::warn!("{}: {why}; starting from scratch", self.path.display());
            None
        })
    }

    /// Saves, logging a failure: losing state costs a recalibration after a
    /// restart, never the running stage.
    pub fn save_or_warn<T: Persistent>(&self, state: &T) {
        if let Err(e) = self.save_state(state) {
            tracing::warn!("saving {}: {e}", self.path.display());
        }
    }

    /// Replaces the saved state atomically.
    pub fn save_state<T: Persistent>(&self, state: &T) -> std::io::Result<()> {
        self.save(&encode(state).map_err(std::io::Error::other)?)
    }
}

/// The file's form: the version beside the state's own fields.
#[derive(Serialize)]
struct Saving<'a, T> {
    version: u32,
    #[serde(flatten)]
    state: &'a T,
}

#[derive(Deserialize)]
struct VersionOnly {
    version: u32,
}

#[derive(Deserialize)]
struct Saved<T> {
    #[allow(dead_code)]
    version: u32,
    #[serde(flatten)]
    state: T,
}

/// `state` in the file's form.
pub fn encode<T: Persistent>(state: &T) -> Result<String, serde_json::Error> {
    let mut text = serde_json::to_string(&Saving {
        version: T::VERSION,
        state,
    })?;
    text.push('\n');
    Ok(text)
}

/// The state a file holds, or why it cannot be taken over.
pub fn decode<T: Persistent>(text: &str) -> Result<T, String> {
    // Parsed once: the version decides whether the rest is read at all.
    let value: serde_json::Value =
        serde_json::from_str(text).map_err(|e| format!("not a state file ({e})"))?;
    let found = VersionOnly::deserialize(&value)
        .map_err(|e| format!("not a state file ({e})"))?
        .version;
    if found != T::VERSION {
        return Err(format!(
            "saved in version {found} of its form, this build reads version {}",
            T::VERSION
        ));
    }
    let state = Saved::<T>::deserialize(value)
        .map_err(|e| format!("does not parse ({e})"))?
        .state;
    if !state.is_usable() {
        return Err("holds values that cannot be taken over".into());
    }
    Ok(state)
}

/// Removes every stage's state under `prefix` (the start of a new run). Returns
/// how many files were removed.
pub fn clear_run_state(prefix: &str) -> usize {
    clear_in(Path::new(STATE_DIR), prefix)
}

fn clear_in(dir: &Path, prefix: &str) -> usize {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    let start = format!("{prefix}hybrot_");
    entries
        .flatten()
        .filter(|e| {
            let name = e.file_name();
            let name = name.to_string_lossy();
            name.starts_with(&start) && name.ends_with(SUFFIX)
        })
        .filter(|e| std::fs::remove_file(e.path()).is_ok())
        .count()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn temp_dir(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("hybrot-persist-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn saves_replaces_and_takes_over() {
        let d = temp_dir("a");
        let f = StateFile::in_dir(&d, "p1_", Stage::Window, "calibration");
        assert_eq!(f.load().unwrap(), None);
        f.save("one").unwrap();
        f.save("two").unwrap();
        assert_eq!(f.load().unwrap().as_deref(), Some("two"));
        assert_eq!(f.take_over::<Count>(), None);
        f.save_or_warn(&Count { n: 7 });
        assert_eq!(f.take_over::<Count>(), Some(Count { n: 7 }));
        // No temporary file is left behind.
        assert_eq!(std::fs::read_dir(&d).unwrap().count(), 1);
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[derive(Debug, PartialEq, Serialize, Deserialize)]
    struct Count {
        n: u32,
    }

    impl Persistent for Count {
        const VERSION: u32 = 3;
        fn is_usable(&self) -> bool {
            self.n < 100
        }
    }

    #[test]
    fn the_form_is_versioned_and_checked_by_its_owner() {
        let text = encode(&Count { n: 7 }).unwrap();
        assert_eq!(text, "{\"version\":3,\"n\":7}\n");
        assert_eq!(decode::<Count>(&text), Ok(Count { n: 7 }));
        let refused = [
            ("{\"version\":2,\"n\":7}", "version 2"),
            ("{\"n\":7}", "not a state file"),
            ("{\"version\":3,\"n\":\"x\"}", "does not parse"),
            ("{\"version\":3,\"n\":100}", "cannot be taken over"),
            ("n 7", "not a state file"),
        ];
        for (bad, why) in refused {
            let e = decode::<Count>(bad).unwrap_err();
            assert!(e.contains(why), "{bad}: {e}");
        }
    }

    #[test]
    fn clearing_removes_only_this_prefixes_state() {
        let d = temp_dir("b");
        StateFile::in_dir(&d, "p1_", Stage::Window, "calibration")
            .save("x")
            .unwrap();
        StateFile::in_dir(&d, "p1_", Stage::Fsm, "last_event")
            .save("x")
            .unwrap();
        let other = StateFile::in_dir(&d, "p2_", Stage::Fsm, "last_event");
        other.save("x").unwrap();
        std::fs::write(d.join("p1_hybrot_fsm.lock"), "").unwrap();
        assert_eq!(clear_in(&d, "p1_"), 2);
        assert_eq!(other.load().unwrap().as_deref(), Some("x"));
        assert!(d.join("p1_hybrot_fsm.lock").exists());
        std::fs::remove_dir_all(&d).unwrap();
    }
}
