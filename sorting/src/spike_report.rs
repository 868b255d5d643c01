//! What a spike-sorter training shows a person: the class map unit by unit, the
//! BIC of every mixture tried, the confidence per neuron, and the picture of the
//! units. One implementation for `hybrot train --classifier spikes` and for the
//! classify stage's live training (`hybrot up --train-for`), so both print and
//! draw the same thing.

use hybrot_algo::Label;
use hybrot_analysis::report::draw::render;
use hybrot_analysis::report::units::{UnitWaveforms, UnitsFigure};

use crate::spikes::SpikeTraining;
use crate::{ModelFile, SortError};

/// Below this class-map confidence a trained model is refused (not written by
/// `hybrot train`, not switched to by a live training) unless the user lowers
/// it. It is the floor calibrated in docs/accuracy.md ("Does the confidence mean
/// what it says?"): of 33 models over 11 test beds, each trained on one seed and
/// scored on the next, every one whose lowest neuron confidence was 0.74 or more
/// scored a mean Jaccard of 0.80 or more, and one at 0.73 scored 0.77.
pub const DEFAULT_MIN_CONFIDENCE: f64 = 0.75;

/// The confidence of each neuron (0 for a neuron no class stands for: a map
/// without it is wrong whatever its score).
pub fn confidence_by_neuron(model: &ModelFile) -> Vec<(Label, f64)> {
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

/// The neurons whose confidence is below `min`, in LP, PY, PD order.
pub fn low_confidence(model: &ModelFile, min: f64) -> Vec<(Label, f64)> {
    confidence_by_neuron(model)
        .into_iter()
        .filter(|(_, c)| *c < min)
        .collect()
}

/// "LP 0.93, PY 0.91, PD 0.95".
pub fn format_confidences(per: &[(Label, f64)]) -> String {
    per.iter()
        .map(|(n, c)| format!("{n} {c:.2}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// The evidence of a spike training, unit by unit, then the mixtures' BIC and
/// the mapping's notes: the lines `hybrot train --classifier spikes` prints.
pub fn units_report(t: &SpikeTraining, model: &ModelFile) -> Vec<String> {
    let mut out = vec!["units (class: channel, role, spikes, median peak, spikes per cycle, locking, mean phase, in reference bursts → neuron):".to_string()];
    for (class, &(e, u)) in t.class_units().iter().enumerate() {
        let Some(p) = t.params.electrodes.get(e) else {
            continue;
        };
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
        out.push(format!(
            "  {class:>2}: ch {} {:<16} {spikes:>6} spikes {amp:>6.1} σ {per:>6.2}/cycle  locking {lock:.2}  phase {phase:.2}  {}→ {}",
            p.channel,
            p.role,
            inside.map_or(String::new(), |f| format!("in reference bursts {:>3.0} %  ", 100.0 * f)),
            model.classes.get(class).map_or("?", String::as_str)
        ));
    }
    for e in &t.electrodes {
        if let Some(best) = e.candidates.iter().min_by(|a, b| a.bic.total_cmp(&b.bic)) {
            out.push(format!(
                "  ch {} units by BIC: {} (chosen: {})",
                e.channel,
                e.candidates
                    .iter()
                    .map(|c| format!("{}: {:.0}", c.units, c.bic))
                    .collect::<Vec<_>>()
                    .join(", "),
                best.units
            ));
        }
    }
    for note in &model.training.mapping_notes {
        out.push(format!("  {note}"));
    }
    out
}

/// The picture of a spike training (PNG): each unit's waveforms, and 10 s of
/// every unit's spikes coloured by the neuron it was mapped to.
pub fn units_picture(
    t: &SpikeTraining,
    model: &ModelFile,
    rate: f64,
    recording: &str,
) -> Result<Vec<u8>, SortError> {
    const EXAMPLES: usize = 40;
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
    for (class, &(e, u)) in t.class_units().iter().enumerate() {
        let (Some(es), Some(p)) = (t.electrodes.get(e), t.params.electrodes.get(e)) else {
            continue;
        };
        let sd = p.noise_sd.max(f32::MIN_POSITIVE);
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
            neuron: model.classes.get(class).cloned().unwrap_or_default(),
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
    let figure = UnitsFigure {
        title: format!("hybrot train --classifier spikes: {recording}"),
        subtitle: format!(
            "confidence {}; period {:.3} s; {:.0} % of cycles in LP → PY → PD order",
            format_confidences(&confidence_by_neuron(model)),
            t.assignment.period_s,
            100.0 * t.assignment.order_fraction
        ),
        units,
        sample_ms: 1e3 / rate,
        raster,
        from_s,
        to_s,
    };
    render(&figure)
        .map(|r| r.png)
        .map_err(|e| SortError::data(format!("drawing the units: {e}")))
}
