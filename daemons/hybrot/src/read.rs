//! Reading a recording named on the command line: every segment of a run, with
//! its damage and undecodable messages reported, and a file that is not a
//! Hybrot recording refused as bad input (exit 2).

use std::path::Path;

use anyhow::Context;
use hybrot_recording::{Recording, RecordingError};

/// A file given on the command line that cannot be used as what it was given for.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub(crate) struct BadInput(pub(crate) String);

/// Reads a recording tolerantly without its samples or its ground-truth spikes
/// (counted, not kept), warning about damage; a run whose recorder was
/// restarted is read with all its segments (`run.mcap`, `run.1.mcap`, ...).
/// Every analysis starts here and streams the samples
/// ([`hybrot_recording::RunSampleStream`]): a 12-hour four-channel run's other
/// topics fit in tens of MB, where its samples decode to 7 GB and its two million
/// truth spikes to over 100 MB. `hybrot train --labels truth` reads the spikes
/// of its span alone ([`hybrot_recording::read_run_truth_spikes`]).
pub fn read_without_samples_or_spikes(file: &Path) -> anyhow::Result<Recording> {
    read_checked(file, hybrot_recording::read_run_without_samples_or_spikes)
}

fn read_checked(
    file: &Path,
    read: fn(&Path) -> Result<Recording, RecordingError>,
) -> anyhow::Result<Recording> {
    let segments = hybrot_recording::segments_of(file);
    if segments.len() > 1 {
        eprintln!(
            "hybrot: {} is a run of {} segments (its recorder was restarted); reading them together",
            file.display(),
            segments.len()
        );
    }
    let rec = read(file).with_context(|| format!("reading {}", file.display()))?;
    if !rec.is_hybrot() {
        return Err(BadInput(format!(
            "{} is an MCAP file but not a Hybrot recording (no /run/info and none of its \
             topics: {:?})",
            file.display(),
            rec.topics.keys().collect::<Vec<_>>()
        ))
        .into());
    }
    for (topic, n) in &rec.undecodable {
        eprintln!(
            "hybrot: warning: {}: {n} messages on {topic} did not decode and were skipped",
            file.display()
        );
    }
    if let Some(d) = &rec.damage {
        eprintln!(
            "hybrot: warning: {}: {d} (read up to the damage)",
            file.display()
        );
    }
    Ok(rec)
}
