//! The recorder as a table of topics: every subscriber whose payload is
//! [`Recordable`] is drained the same way (counted, converted once, written),
//! in the order the table lists them.

use hybrot_runtime::{Input, RuntimeError};
use iceoryx2::prelude::ZeroCopySend;

use crate::recordable::Recordable;
use crate::sink::Sink;

/// Why the recorder stopped (a failed write does not stop it: [`Sink`]).
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error(transparent)]
    Receive(#[from] RuntimeError),
}

/// A subscriber the recorder drains into the file.
pub trait Topic {
    /// Writes every message waiting, received at `now_ns`; returns how many.
    fn drain(&self, sink: &mut Sink, now_ns: u64) -> Result<u64, RecordError>;
}

impl<T> Topic for Input<T>
where
    T: Recordable + ZeroCopySend + std::fmt::Debug + Copy + 'static,
{
    fn drain(&self, sink: &mut Sink, now_ns: u64) -> Result<u64, RecordError> {
        let mut n = 0;
        while let Some(m) = self.receive()? {
            n += 1;
            let (record, publish_ns) = m.record(now_ns);
            sink.write(&record, now_ns, publish_ns, now_ns);
        }
        Ok(n)
    }
}

/// Drains every topic of the table in order; returns the messages written.
pub fn drain_all(
    table: &[Box<dyn Topic>],
    sink: &mut Sink,
    now_ns: u64,
) -> Result<u64, RecordError> {
    table
        .iter()
        .try_fold(0, |n, topic| Ok(n + topic.drain(sink, now_ns)?))
}
