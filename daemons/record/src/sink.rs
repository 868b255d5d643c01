//! Where the recorder's records go: the current segment's writer, until a
//! write fails. A full disk (ENOSPC) or a failing one (EIO) must not end the
//! experiment: the closed loop does not depend on the recorder, and a recorder
//! that exits is restarted into the same full disk. So the first failure stops
//! the writing for the rest of the run (what was flushed before it stays in the
//! file: the tolerant reader recovers every complete chunk), is kept to be
//! reported, and every record after it is counted as not written. A segment
//! that failed before anything reached the disk is removed, so that no empty
//! segment is left behind.

use std::path::{Path, PathBuf};

use hybrot_recording::{Record, RecordingError, RecordingWriter, WriterOptions};

/// The first write that failed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WriteFailure {
    /// The segment it was written to.
    pub path: PathBuf,
    /// CLOCK_MONOTONIC ns of the failure.
    pub at_ns: u64,
    /// The error, as the OS or the writer put it.
    pub reason: String,
}

impl std::fmt::Display for WriteFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "writing {} failed: {}", self.path.display(), self.reason)
    }
}

/// The recorder's output: a segment being written, or the failure that ended
/// the writing.
#[derive(Debug)]
pub struct Sink {
    writer: Option<RecordingWriter>,
    path: PathBuf,
    failure: Option<WriteFailure>,
    written_before: u64,
    unwritten: u64,
}

impl Sink {
    /// A sink writing to `writer`, the segment at `path`.
    pub fn new(writer: RecordingWriter, path: &Path) -> Self {
        Self {
            writer: Some(writer),
            path: path.to_path_buf(),
            failure: None,
            written_before: 0,
            unwritten: 0,
        }
    }

    /// A sink whose segment could not even be created: everything is counted
    /// as not written.
    pub fn failed(path: &Path, at_ns: u64, error: &RecordingError) -> Self {
        let mut sink = Self {
            writer: None,
            path: path.to_path_buf(),
            failure: None,
            written_before: 0,
            unwritten: 0,
        };
        sink.fail(at_ns, error);
        sink
    }

    /// The segment being written (or the one that failed).
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The failure that stopped the writing, if any.
    pub fn failure(&self) -> Option<&WriteFailure> {
        self.failure.as_ref()
    }

    /// Records not written since the failure (including the one that failed).
    pub fn unwritten(&self) -> u64 {
        self.unwritten
    }

    /// Records written in every segment of this sink.
    pub fn messages_written(&self) -> u64 {
        self.written_before
            + self
                .writer
                .as_ref()
                .map_or(0, RecordingWriter::messages_written)
    }

    /// Writes one record, or counts it as not written once writing has failed.
    pub fn write(&mut self, record: &Record, log_ns: u64, publish_ns: u64, now_ns: u64) {
        let Some(writer) = self.writer.as_mut() else {
            self.unwritten += 1;
            return;
        };
        if let Err(e) = writer.write(record, log_ns, publish_ns) {
            self.unwritten += 1;
            self.fail(now_ns, &e);
        }
    }

    /// Closes the current chunk and flushes it to the file.
    pub fn flush_chunk(&mut self, now_ns: u64) {
        let Some(writer) = self.writer.as_mut() else {
            return;
        };
        if let Err(e) = writer.flush_chunk() {
            self.fail(now_ns, &e);
        }
    }

    /// Finishes the current segment and goes on in `next` (created with
    /// `options`, beginning with `first`, the run's `/run/info`). A failure on
    /// either side ends the writing as a failed write does.
    pub fn start_segment(
        &mut self,
        next: &Path,
        options: WriterOptions,
        first: Option<(&Record, u64)>,
        now_ns: u64,
    ) {
        let Some(writer) = self.writer.take() else {
            return;
        };
        self.written_before += writer.messages_written();
        if let Err(e) = writer.finish() {
            self.fail(now_ns, &e);
            return;
        }
        self.path = next.to_path_buf();
        match RecordingWriter::create_new(next, options) {
            Ok(w) => self.writer = Some(w),
            Err(e) => {
                self.fail(now_ns, &e);
                return;
            }
        }
        if let Some((info, t_ns)) = first {
            self.write(info, t_ns, t_ns, now_ns);
        }
    }

    /// Writes the summary and footer of the current segment. `Err` only for a
    /// failure at this last step; an earlier one is [`Self::failure`]'s.
    pub fn finish(mut self, now_ns: u64) -> Result<Option<WriteFailure>, RecordingError> {
        if let Some(writer) = self.writer.take() {
            if let Err(e) = writer.finish() {
                self.fail(now_ns, &e);
                return Err(e);
            }
        }
        Ok(self.failure)
    }

    fn fail(&mut self, at_ns: u64, error: &RecordingError) {
        // Dropping the writer tries its summary once more and ignores the error.
        self.written_before += self
            .writer
            .as_ref()
            .map_or(0, RecordingWriter::messages_written);
        drop(self.writer.take());
        if self.failure.is_none() {
            self.failure = Some(WriteFailure {
                path: self.path.clone(),
                at_ns,
                reason: reason_of(error),
            });
        }
        // Nothing of this segment reached the disk: leave no empty file.
        if std::fs::metadata(&self.path).is_ok_and(|m| m.len() == 0) {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

/// The error with its causes: the writer's own message hides the OS's
/// ("No space left on device") in its source.
fn reason_of(error: &RecordingError) -> String {
    let mut reason = error.to_string();
    let mut source = std::error::Error::source(error);
    while let Some(e) = source {
        let text = e.to_string();
        if !reason.contains(&text) {
            reason.push_str(": ");
            reason.push_str(&text);
        }
        source = e.source();
    }
    reason
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use hybrot_recording::{RunInfoRecord, StallRecord};

    fn stall(t_ns: u64) -> Record {
        Record::Stall(StallRecord {
            t_ns,
            period_ns: 1_000_000,
            wakeups: 1000,
            late_over_1ms: 0,
            late_total_ns: 0,
            max_late_ns: 0,
            span_ns: 1_000_000_000,
        })
    }

    #[test]
    fn segments_follow_one_another_and_each_begins_with_the_run_info() {
        let dir = tempfile::tempdir().unwrap();
        let first = dir.path().join("run.mcap");
        let second = dir.path().join("run.1.mcap");
        let w = RecordingWriter::create_new(&first, WriterOptions::default()).unwrap();
        let mut sink = Sink::new(w, &first);
        sink.write(&stall(1), 1, 1, 1);
        let info = Record::RunInfo(RunInfoRecord {
            sample_rate_hz: 10_000.0,
            ..RunInfoRecord::default()
        });
        sink.start_segment(&second, WriterOptions::default(), Some((&info, 0)), 2);
        sink.write(&stall(3), 3, 3, 3);
        assert_eq!(sink.path(), second);
        assert_eq!(sink.messages_written(), 3);
        assert_eq!(sink.finish(4).unwrap(), None);
        let a = hybrot_recording::read_recording_strict(&first).unwrap();
        let b = hybrot_recording::read_recording_strict(&second).unwrap();
        assert_eq!((a.stalls.len(), b.stalls.len()), (1, 1));
        assert!(a.run_info.is_none());
        assert_eq!(b.run_info.map(|i| i.sample_rate_hz), Some(10_000.0));
    }

    #[test]
    fn a_segment_that_cannot_be_created_is_a_failure_and_leaves_no_file() {
        let dir = tempfile::tempdir().unwrap();
        let first = dir.path().join("run.mcap");
        let w = RecordingWriter::create_new(&first, WriterOptions::default()).unwrap();
        let mut sink = Sink::new(w, &first);
        // The next segment's directory does not exist.
        let next = dir.path().join("gone").join("run.1.mcap");
        sink.start_segment(&next, WriterOptions::default(), None, 5);
        assert_eq!(sink.failure().map(|f| f.path.clone()), Some(next.clone()));
        sink.write(&stall(6), 6, 6, 6);
        assert_eq!(sink.unwritten(), 1);
        // The segment before was finished whole.
        assert!(hybrot_recording::read_recording_strict(&first).is_ok());
        assert!(!next.exists());
    }
}
