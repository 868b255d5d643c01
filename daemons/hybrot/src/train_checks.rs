//! What `hybrot train` does before a model is written: a person's corrections
//! (`--map`), the loud refusal of a class map whose confidence is low, and the
//! spike sorter's training with its evidence and picture.

use std::process::ExitCode;

use anyhow::Context;
use hybrot_algo::{ElectrodeRole, Label};
use hybrot_config::{ModelKind, ModelMethod};
use hybrot_sorting::offline;
use hybrot_sorting::pipeline::pipeline_signature;
use hybrot_sorting::spike_report::{
    confidence_by_neuron, format_confidences, low_confidence, units_picture, units_report,
};
use hybrot_sorting::spikes::classes_from_truth;
use hybrot_sorting::train::train_spike_model_with;
use hybrot_sorting::ModelFile;

use crate::sorting::{report_on_training_recording, settings_for, LabelSource, TrainArgs};

pub use hybrot_sorting::spike_report::DEFAULT_MIN_CONFIDENCE;

/// Exit status of a refused model.
const LOW_CONFIDENCE_EXIT: u8 = 3;

/// "3=PY,5=noise" → [(3, PY), (5, noise)], each class below `classes`.
pub fn parse_map(text: &str, classes: usize) -> anyhow::Result<Vec<(usize, Label)>> {
    let mut out = Vec::new();
    for item in text.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let (class, neuron) = item
            .split_once('=')
            .with_context(|| format!("--map {item:?}: expected CLASS=NEURON, e.g. 3=PY"))?;
        let class: usize = class
            .trim()
            .parse()
            .with_context(|| format!("--map {item:?}: {class:?} is not a class number"))?;
        if class >= classes {
            anyhow::bail!(
                "--map {item:?}: the model has classes 0 to {}",
                classes.saturating_sub(1)
            );
        }
        let neuron = Label::from_name(neuron.trim())
            .with_context(|| format!("--map {item:?}: expected LP, PY, PD or noise after '='"))?;
        if out.iter().any(|&(c, _)| c == class) {
            anyhow::bail!("--map names class {class} twice");
        }
        out.push((class, neuron));
    }
    if out.is_empty() {
        anyhow::bail!("--map is empty: expected CLASS=NEURON,...");
    }
    Ok(out)
}

/// Applies `--map` to the model's classes and records it in the model.
pub fn apply_map(model: &mut ModelFile, map: Option<&str>) -> anyhow::Result<()> {
    let Some(text) = map else { return Ok(()) };
    for (class, neuron) in parse_map(text, model.classes.len())? {
        let was = std::mem::replace(&mut model.classes[class], neuron.name().to_string());
        model
            .training
            .mapping_overrides
            .push(format!("{class}={} (was {was})", neuron.name()));
    }
    Ok(())
}

/// Prints the confidence; returns the exit code when the model must not be
/// written (low confidence, not accepted).
pub fn refuse_low_confidence(model: &ModelFile, args: &TrainArgs) -> Option<ExitCode> {
    println!(
        "confidence per neuron: {}",
        format_confidences(&confidence_by_neuron(model))
    );
    if !model.training.mapping_overrides.is_empty() {
        println!(
            "classes set by hand ({}): the confidence above is the automatic map's; checking the result is yours",
            model.training.mapping_overrides.join(", ")
        );
        return None;
    }
    let low = low_confidence(model, args.min_confidence);
    if low.is_empty() {
        return None;
    }
    eprintln!();
    eprintln!(
        "hybrot: LOW CONFIDENCE: {} below {:.2}. The class map is probably wrong; read the evidence above{}.",
        low.iter()
            .map(|(n, c)| format!("{n} at {c:.2}"))
            .collect::<Vec<_>>()
            .join(", "),
        args.min_confidence,
        if model.kind() == "spikes" {
            " and look at the picture"
        } else {
            ""
        }
    );
    if args.accept_low_confidence {
        eprintln!("hybrot: written anyway (--accept-low-confidence).");
        None
    } else {
        eprintln!(
            "hybrot: model NOT written. Correct the map with --map CLASS=NEURON,..., train on a longer or cleaner span, or pass --accept-low-confidence."
        );
        Some(ExitCode::from(LOW_CONFIDENCE_EXIT))
    }
}

/// A detected spike is a true one within 1 ms at 10 kHz.
const TRUTH_TOLERANCE_SAMPLES: u64 = 10;

/// `--roles lvn,pdn,unused`: one electrode role per recorded channel.
pub fn parse_roles(text: &str, channels: usize) -> anyhow::Result<Vec<ElectrodeRole>> {
    let roles = text
        .split(',')
        .map(|name| {
            let name = name.trim();
            ElectrodeRole::from_name(name).with_context(|| {
                format!(
                    "--roles: {name:?} is not a role (expected one of {})",
                    ElectrodeRole::ALL.map(ElectrodeRole::name).join(", ")
                )
            })
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    if roles.len() != channels {
        anyhow::bail!(
            "--roles: {} roles given, the recording has {channels} channels (one role each)",
            roles.len()
        );
    }
    if !roles.contains(&ElectrodeRole::Lvn) {
        anyhow::bail!("--roles: no channel is the lvn (the spike sorter sorts an lvn)");
    }
    Ok(roles)
}

/// `hybrot train --classifier spikes`.
pub fn train_spikes(args: &TrainArgs) -> anyhow::Result<ExitCode> {
    if args.labels == LabelSource::Threshold {
        anyhow::bail!(
            "the spike sorter finds the neurons without labels: use --labels none (or truth, on a recording with a ground truth)"
        );
    }
    let rec = crate::read_with_warning(&args.from)?;
    let settings = settings_for(&rec, &args.from, args.config.as_deref())?;
    let replayed = offline::front_end_of(&rec, &settings)?;
    let rate = settings.pipeline.sample_rate_hz;
    let roles = match args.roles.as_deref() {
        Some(text) => &parse_roles(text, settings.pipeline.channels.len())?,
        None => &settings.classify.electrode_roles,
    };
    eprintln!(
        "hybrot: spike sorter on {:.1} s of {} after calibration; channels: {}",
        replayed.samples.len() as f64 / rate,
        args.from.display(),
        settings
            .pipeline
            .channels
            .iter()
            .zip(roles)
            .map(|(c, r)| format!("{c} = {r}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    // A person's map goes into the training, so the rhythm maps the other units
    // and learns every unit's phase table with the corrected neurons.
    let recording = args.from.display().to_string();
    let train = |fixed: &[(usize, Label)]| {
        train_spike_model_with(
            &replayed.z,
            &replayed.samples,
            roles,
            &settings.pipeline.channels,
            pipeline_signature(&settings),
            &recording,
            fixed,
        )
    };
    let mut fixed = match args.map.as_deref() {
        Some(text) => parse_map(text, usize::MAX)?,
        None => Vec::new(),
    };
    // `--labels truth`: every lvn unit set to the neuron most of its spikes are
    // in the ground truth, as a person's complete map would (what a per-unit map
    // can reach at best); a `--map` entry still wins.
    let mut from_truth = Vec::new();
    if args.labels == LabelSource::Truth {
        let mut truth: Vec<(u64, Label)> = rec
            .truth_spikes
            .iter()
            .filter_map(|t| Label::from_name(&t.neuron).map(|l| (t.sample, l)))
            .collect();
        if truth.is_empty() {
            anyhow::bail!(
                "--labels truth: {} has no ground-truth spikes (/truth/spikes)",
                args.from.display()
            );
        }
        truth.sort_unstable();
        let (_, first) = train(&[])?;
        for (class, neuron) in classes_from_truth(&first, &truth, TRUTH_TOLERANCE_SAMPLES) {
            if !fixed.iter().any(|&(c, _)| c == class) {
                fixed.push((class, neuron));
                from_truth.push(class);
            }
        }
    }
    let (mut model, t) = train(&fixed).map_err(|e| {
        if fixed.is_empty() {
            anyhow::anyhow!(e)
        } else {
            anyhow::anyhow!("--map: {e}")
        }
    })?;
    for (class, neuron) in &fixed {
        let how = if from_truth.contains(class) {
            "from the ground truth"
        } else {
            "set before the rhythm mapped the other units"
        };
        model
            .training
            .mapping_overrides
            .push(format!("{class}={} ({how})", neuron.name()));
    }
    if args.labels == LabelSource::Truth {
        model.training.labels = "truth".into();
        println!(
            "map from the ground truth: {}",
            fixed
                .iter()
                .map(|(c, n)| format!("{c}={}", n.name()))
                .collect::<Vec<_>>()
                .join(",")
        );
    }
    for line in units_report(&t, &model) {
        println!("{line}");
    }
    let picture = args
        .picture
        .clone()
        .unwrap_or_else(|| args.out.with_extension("png"));
    let png = units_picture(&t, &model, rate, &args.from.display().to_string())?;
    std::fs::write(&picture, png).with_context(|| format!("writing {}", picture.display()))?;
    println!("picture: {}", picture.display());
    if let Some(code) = refuse_low_confidence(&model, args) {
        return Ok(code);
    }
    model.save(&args.out)?;
    println!("model: {} (spikes sorter)", args.out.display());
    let method = ModelMethod {
        kind: ModelKind::Spikes,
        path: args.out.clone(),
    };
    report_on_training_recording(&rec, &replayed, &settings, &method)?;
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    fn roles_parse_one_per_channel_and_need_an_lvn() {
        assert_eq!(
            parse_roles("lvn, unused,pd-intracellular", 3).unwrap(),
            vec![
                ElectrodeRole::Lvn,
                ElectrodeRole::Unused,
                ElectrodeRole::PdIntracellular
            ]
        );
        for bad in [
            "",
            "lvn,pdn",
            "lvn,pdn,xyz",
            "pdn,unused,unused",
            "lvn,,pdn",
        ] {
            assert!(parse_roles(bad, 3).is_err(), "{bad}");
        }
    }

    #[test]
    fn map_parses_and_refuses_what_it_cannot_apply() {
        assert_eq!(
            parse_map("3=PY, 0=noise", 5).unwrap(),
            vec![(3, Label::Py), (0, Label::Noise)]
        );
        for bad in ["", "3", "x=PY", "9=PY", "1=XY", "1=PY,1=PD"] {
            assert!(parse_map(bad, 5).is_err(), "{bad}");
        }
    }
}
