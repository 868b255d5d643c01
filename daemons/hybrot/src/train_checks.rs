//! What `hybrot train` does before a model is written: a person's corrections
//! (`--map`), the loud refusal of a class map whose confidence is low, and the
//! spike sorter's training with its evidence and picture.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use hybrot_algo::Label;
use hybrot_analysis::report::draw::render;
use hybrot_analysis::report::units::{UnitWaveforms, UnitsFigure};
use hybrot_config::{ModelKind, ModelMethod};
use hybrot_sorting::offline;
use hybrot_sorting::pipeline::pipeline_signature;
use hybrot_sorting::train::train_spike_model_with;
use hybrot_sorting::ModelFile;

use crate::sorting::{report_on_training_recording, settings_for, LabelSource, TrainArgs};

/// Below this class-map confidence `hybrot train` refuses to write the model
/// unless told `--accept-low-confidence`. Correct maps on the test beds score
/// 0.9 and above; the wrong maps seen on real recordings scored 0.30–0.51.
pub const DEFAULT_MIN_CONFIDENCE: f64 = 0.7;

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

/// The lowest confidence per neuron, and each neuron's (0 for a neuron no class
/// stands for: a map without it is wrong whatever its score).
fn confidence_by_neuron(model: &ModelFile) -> Vec<(Label, f64)> {
    Label::NEURONS
        .iter()
        .enumerate()
        .map(|(i, &n)| {
            let present = model.class_labels().contains(&n);
            let c = if !present {
                0.0
            } else {
                model
                    .training
                    .neuron_confidence
                    .get(i)
                    .copied()
                    .unwrap_or(model.training.mapping_confidence)
            };
            (n, c)
        })
        .collect()
}

/// Prints the confidence; returns the exit code when the model must not be
/// written (low confidence, not accepted).
pub fn refuse_low_confidence(model: &ModelFile, args: &TrainArgs) -> Option<ExitCode> {
    let per = confidence_by_neuron(model);
    println!(
        "confidence per neuron: {}",
        per.iter()
            .map(|(n, c)| format!("{n} {c:.2}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    if !model.training.mapping_overrides.is_empty() {
        println!(
            "classes set by hand ({}): the confidence above is the automatic map's; checking the result is yours",
            model.training.mapping_overrides.join(", ")
        );
        return None;
    }
    let low: Vec<&(Label, f64)> = per
        .iter()
        .filter(|(_, c)| *c < args.min_confidence)
        .collect();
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

/// `hybrot train --classifier spikes`.
pub fn train_spikes(args: &TrainArgs) -> anyhow::Result<ExitCode> {
    if args.labels != LabelSource::None {
        anyhow::bail!("the spike sorter finds the neurons without labels: use --labels none");
    }
    let rec = crate::read_with_warning(&args.from)?;
    let settings = settings_for(&rec, &args.from, args.config.as_deref())?;
    let replayed = offline::front_end_of(&rec, &settings)?;
    let rate = settings.pipeline.sample_rate_hz;
    let roles = &settings.classify.electrode_roles;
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
    let fixed = match args.map.as_deref() {
        Some(text) => parse_map(text, usize::MAX)?,
        None => Vec::new(),
    };
    let (mut model, t) = train_spike_model_with(
        &replayed.z,
        &replayed.samples,
        roles,
        &settings.pipeline.channels,
        pipeline_signature(&settings),
        &args.from.display().to_string(),
        &fixed,
    )
    .map_err(|e| {
        if fixed.is_empty() {
            anyhow::anyhow!(e)
        } else {
            anyhow::anyhow!("--map: {e}")
        }
    })?;
    for (class, neuron) in &fixed {
        model.training.mapping_overrides.push(format!(
            "{class}={} (set before the rhythm mapped the other units)",
            neuron.name()
        ));
    }
    // The evidence, unit by unit.
    let classes = t.class_units();
    println!("units (class: channel, role, spikes, median peak, spikes per cycle, locking, mean phase, in reference bursts → neuron):");
    for (class, &(e, u)) in classes.iter().enumerate() {
        let p = &t.params.electrodes[e];
        let ev = t
            .assignment
            .units
            .iter()
            .find(|x| x.electrode == e && x.unit == u);
        let (spikes, amp, per, lock, phase, inside) =
            ev.map_or((0, 0.0, 0.0, 0.0, 0.0, None), |v| {
                (
                    v.spikes,
                    v.amplitude_sd,
                    v.spikes_per_cycle,
                    v.locking,
                    v.phase,
                    v.in_reference_bursts,
                )
            });
        println!(
            "  {class:>2}: ch {} {:<16} {spikes:>6} spikes {amp:>6.1} σ {per:>6.2}/cycle  locking {lock:.2}  phase {phase:.2}  {}→ {}",
            p.channel,
            p.role,
            inside.map_or(String::new(), |f| format!("in reference bursts {:>3.0} %  ", 100.0 * f)),
            model.classes[class]
        );
    }
    for e in &t.electrodes {
        if let Some(best) = e.candidates.iter().min_by(|a, b| a.bic.total_cmp(&b.bic)) {
            println!(
                "  ch {} units by BIC: {} (chosen: {})",
                e.channel,
                e.candidates
                    .iter()
                    .map(|c| format!("{}: {:.0}", c.units, c.bic))
                    .collect::<Vec<_>>()
                    .join(", "),
                best.units
            );
        }
    }
    for note in &model.training.mapping_notes {
        println!("  {note}");
    }
    let picture = args
        .picture
        .clone()
        .unwrap_or_else(|| args.out.with_extension("png"));
    write_picture(&t, &model, &picture, rate, &args.from.display().to_string())?;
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

/// Waveforms per unit and 10 s of spikes coloured by neuron.
fn write_picture(
    t: &hybrot_sorting::spikes::SpikeTraining,
    model: &ModelFile,
    path: &PathBuf,
    rate: f64,
    recording: &str,
) -> anyhow::Result<()> {
    const EXAMPLES: usize = 40;
    let classes = t.class_units();
    let mut units = Vec::new();
    let mut raster = Vec::new();
    let first = t
        .electrodes
        .iter()
        .filter_map(|e| e.spikes.peaks.first())
        .min()
        .copied()
        .unwrap_or(0) as f64
        / rate;
    let last = t
        .electrodes
        .iter()
        .filter_map(|e| e.spikes.peaks.last())
        .max()
        .copied()
        .unwrap_or(0) as f64
        / rate;
    let (from_s, to_s) = (first, (first + 10.0).min(last.max(first + 0.1)));
    for (class, &(e, u)) in classes.iter().enumerate() {
        let es = &t.electrodes[e];
        let sd = t.params.electrodes[e].noise_sd.max(f32::MIN_POSITIVE);
        let idx: Vec<usize> = (0..es.spikes.len())
            .filter(|&i| es.unit_of[i] == u)
            .collect();
        let step = idx.len().div_ceil(EXAMPLES).max(1);
        let examples: Vec<Vec<f32>> = idx
            .iter()
            .step_by(step)
            .map(|&i| es.spikes.snippet(i).iter().map(|v| v / sd).collect())
            .collect();
        let len = es.spikes.snippet_len;
        let mut mean = vec![0.0f32; len];
        for &i in &idx {
            for (m, v) in mean.iter_mut().zip(es.spikes.snippet(i)) {
                *m += v / sd;
            }
        }
        mean.iter_mut().for_each(|m| *m /= idx.len().max(1) as f32);
        units.push(UnitWaveforms {
            name: format!("{class} (ch {} {})", es.channel, es.role),
            neuron: model.classes[class].clone(),
            spikes: idx.len(),
            examples,
            mean,
        });
        for &i in &idx {
            let s = es.spikes.peaks[i] as f64 / rate;
            if s >= from_s && s <= to_s {
                raster.push((class, s));
            }
        }
    }
    let conf = confidence_by_neuron(model);
    let figure = UnitsFigure {
        title: format!("hybrot train --classifier spikes: {recording}"),
        subtitle: format!(
            "confidence {}; period {:.3} s; {:.0} % of cycles in LP → PY → PD order",
            conf.iter()
                .map(|(n, c)| format!("{n} {c:.2}"))
                .collect::<Vec<_>>()
                .join(", "),
            t.assignment.period_s,
            100.0 * t.assignment.order_fraction
        ),
        units,
        sample_ms: 1e3 / rate,
        raster,
        from_s,
        to_s,
    };
    let r = render(&figure).map_err(|e| anyhow::anyhow!("drawing the units: {e}"))?;
    std::fs::write(path, r.png).with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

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
