//! The injection stage's duty record across its restarts.

use hybrot_algo::safety::{DutyRecord, OutputPlanner};
use hybrot_ipc_schema::Stage;

/// The duty record of this pipeline's injection stage, in `/dev/shm`: saved after
/// every change of the output, reloaded by the next process (a restart).
pub struct DutyFile {
    file: hybrot_runtime::persist::StateFile,
    /// With `max_duty` 1 there is no duty limit to protect: nothing is saved.
    enabled: bool,
    saved_seq: Option<u64>,
}

impl DutyFile {
    pub fn new(prefix: &str, enabled: bool) -> Self {
        Self {
            file: hybrot_runtime::persist::StateFile::new(prefix, Stage::Inject, "duty"),
            enabled,
            saved_seq: None,
        }
    }

    pub fn restore_into(&self, planner: &mut OutputPlanner, now_ns: u64, window_ns: u64) {
        if !self.enabled {
            return;
        }
        let record = match self.file.load_state::<DutyRecord>() {
            Ok(None) => return,
            Ok(Some(record)) => record,
            Err(why) => {
                tracing::warn!(
                    "{}: {why}; assuming the output was on for the last window",
                    self.file.path().display()
                );
                DutyRecord::worst_case(now_ns, window_ns)
            }
        };
        if !record.closed.is_empty() || record.open_since.is_some() {
            tracing::info!(
                "took over the duty record of a previous injection stage ({} intervals{})",
                record.closed.len(),
                if record.open_since.is_some() {
                    ", it died with the output on"
                } else {
                    ""
                }
            );
        }
        planner.restore(&record, now_ns);
    }

    /// Saves the record when the output changed since the last save (the write
    /// itself is already done: this never delays current reaching the cell).
    pub fn save_if_changed(&mut self, planner: &OutputPlanner, writes: u64) {
        if !self.enabled || self.saved_seq == Some(writes) {
            return;
        }
        match self.file.save_state(&planner.duty_record()) {
            Ok(()) => self.saved_seq = Some(writes),
            Err(e) => tracing::warn!("saving the duty record {}: {e}", self.file.path().display()),
        }
    }
}
