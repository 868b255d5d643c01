//! `hybrot up --classifier spikes --train-for SECS`: the CLI side of the live
//! training. The classify stage trains and switches (sorting's
//! `live_training`); here the flags are checked, the model's and picture's
//! paths claimed before anything starts, and the outcome read back from the
//! recording.

use std::ffi::OsString;
use std::path::{Path, PathBuf};

use anyhow::Context;
use hybrot_config::Settings;
use hybrot_recording::Recording;
use hybrot_runtime::ClassifierChoice;
use hybrot_sorting::live_training::TRAIN_FOR_RANGE_S;

use crate::ClassifierArgs;

/// Exit status of a run whose live training was refused (as `hybrot train`'s).
pub const REFUSED_EXIT: u8 = 3;

#[derive(Debug, Clone, Default, clap::Args)]
pub struct LiveTrainingArgs {
    /// Train the spike sorter on the first SECS of normalised samples (after the
    /// window stage's calibration), then switch the classify stage to it; no
    /// labels (so no current) until then (needs --classifier spikes; --model
    /// names where the model goes [default: the recording's name with
    /// .sorter.json], its picture beside it with .png).
    #[arg(long, value_name = "SECS", value_parser = train_for_secs)]
    pub train_for: Option<f64>,
    /// With --train-for: the lowest confidence of every neuron the classify
    /// stage switches to; below it the loop stays open for the rest of the run.
    #[arg(long, requires = "train_for", value_parser = confidence)]
    pub min_confidence: Option<f64>,
}

fn train_for_secs(text: &str) -> Result<f64, String> {
    let v: f64 = text
        .trim()
        .parse()
        .map_err(|_| format!("expected seconds, found {text:?}"))?;
    if TRAIN_FOR_RANGE_S.contains(&v) {
        Ok(v)
    } else {
        Err(format!(
            "expected {} to {} seconds, found {text}",
            TRAIN_FOR_RANGE_S.start(),
            TRAIN_FOR_RANGE_S.end()
        ))
    }
}

fn confidence(text: &str) -> Result<f64, String> {
    let v: f64 = text
        .trim()
        .parse()
        .map_err(|_| format!("expected a confidence from 0 to 1, found {text:?}"))?;
    if (0.0..=1.0).contains(&v) {
        Ok(v)
    } else {
        Err(format!("expected a confidence from 0 to 1, found {text}"))
    }
}

/// The flag combination clap cannot express: `--train-for` with a classifier
/// other than spikes. `Err`: the message for clap's usage error.
pub fn check_flags(live: &LiveTrainingArgs, classifier: &ClassifierArgs) -> Result<(), String> {
    if live.train_for.is_some() && classifier.classifier != Some(ClassifierChoice::Spikes) {
        return Err(
            "--train-for trains the spike sorter: it needs --classifier spikes".to_string(),
        );
    }
    Ok(())
}

/// The model's path for a run recorded to `record`.
pub fn model_path(classifier: &ClassifierArgs, record: &Path) -> PathBuf {
    classifier
        .model
        .clone()
        .unwrap_or_else(|| record.with_extension("sorter.json"))
}

/// `path` made absolute (the stages run in other directories), its directory
/// required to exist.
fn absolute(path: &Path) -> anyhow::Result<PathBuf> {
    let name = path
        .file_name()
        .with_context(|| format!("--model {}: expected a file name", path.display()))?;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let dir = std::fs::canonicalize(dir)
        .with_context(|| format!("--model {}: no directory {}", path.display(), dir.display()))?;
    Ok(dir.join(name))
}

/// Before any stage starts: the model's and picture's paths (refused when they
/// exist, unless `force`), the settings the stages will run with, and the
/// arguments that tell them. Returns the absolute model path.
pub fn prepare(
    live: &LiveTrainingArgs,
    secs: f64,
    model: &Path,
    force: bool,
    settings: &mut Settings,
) -> anyhow::Result<(PathBuf, Vec<OsString>)> {
    let model = absolute(model)?;
    let picture = model.with_extension("png");
    for p in [&model, &picture] {
        if p.exists() && !force {
            anyhow::bail!(
                "{} exists: refusing to overwrite it (pass --force, or choose another --model)",
                p.display()
            );
        }
    }
    // An earlier run's model must not be mistaken for this one's.
    for p in [&model, &picture] {
        if p.exists() {
            std::fs::remove_file(p).with_context(|| format!("removing {}", p.display()))?;
        }
    }
    if !hybrot_sorting::live_training::has_sorting_role(&settings.classify.electrode_roles) {
        anyhow::bail!(
            "--train-for: no channel has a sorting role (lvn, pdn, pyn, pd-intracellular) in classify.spikes.roles"
        );
    }
    settings.override_live_training(&model);
    let min = live
        .min_confidence
        .unwrap_or(hybrot_sorting::spike_report::DEFAULT_MIN_CONFIDENCE);
    let args = vec![
        "--classifier".into(),
        "spikes".into(),
        "--model".into(),
        model.clone().into_os_string(),
        "--train-for".into(),
        secs.to_string().into(),
        "--min-confidence".into(),
        min.to_string().into(),
    ];
    eprintln!(
        "hybrot: training the spike sorter on the first {secs} s of the run (minimum confidence {min:.2}); model: {}, picture: {}",
        model.display(),
        picture.display()
    );
    Ok((model, args))
}

/// The outcome as the recording has it; `true` when the model was refused.
pub fn summarise(rec: &Recording) -> bool {
    let Some(last) = rec.training.last() else {
        println!("live training: no /classify/training record (the run ended before a decision?)");
        return false;
    };
    let rate = hybrot_analysis::evaluate::sample_rate_of(rec);
    let conf = last
        .confidence
        .iter()
        .zip(["LP", "PY", "PD"])
        .map(|(c, n)| format!("{n} {c:.2}"))
        .collect::<Vec<_>>()
        .join(", ");
    let took = match (last.training_started_ns, last.trained_ns) {
        (Some(a), Some(b)) => format!("{:.1} s", b.saturating_sub(a) as f64 * 1e-9),
        _ => "-".into(),
    };
    match last.phase.as_str() {
        "switched" => println!(
            "live training: switched at sample {} ({:.1} s); trained on samples {}..={} in {took}; confidence {conf}",
            last.switched_sample.unwrap_or(0),
            last.switched_sample.unwrap_or(0) as f64 / rate,
            last.train_first_sample,
            last.train_last_sample.unwrap_or(0),
        ),
        "refused" => println!(
            "live training: REFUSED ({}); confidence {conf}; no current was injected after training",
            last.reason
        ),
        other => println!("live training: still {other} when the run ended"),
    }
    last.phase == "refused"
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    fn flags_are_bounded_and_need_the_spike_sorter() {
        assert_eq!(train_for_secs("30"), Ok(30.0));
        for bad in ["4", "3601", "x", "nan", "-5"] {
            assert!(train_for_secs(bad).is_err(), "{bad}");
        }
        assert!(confidence("0.7").is_ok());
        assert!(confidence("1.2").is_err());
        let live = LiveTrainingArgs {
            train_for: Some(30.0),
            min_confidence: None,
        };
        let mut c = ClassifierArgs::default();
        assert!(check_flags(&live, &c)
            .unwrap_err()
            .contains("--classifier spikes"));
        c.classifier = Some(ClassifierChoice::Mlp);
        assert!(check_flags(&live, &c).is_err());
        c.classifier = Some(ClassifierChoice::Spikes);
        assert!(check_flags(&live, &c).is_ok());
        assert_eq!(
            model_path(&c, Path::new("/tmp/run.mcap")),
            PathBuf::from("/tmp/run.sorter.json")
        );
    }
}
