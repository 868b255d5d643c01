//! A recording re-sorted offline with the stages' own code: the window stage's
//! [`FrontEnd`], the classify stage's classifier (the threshold classifier per
//! sample, a trained sorter per window, or the spike sorter per spike) and the FSM stage's [`SequenceFsm`]
//! with its decision rule (a sample's label decides at that sample, a window's
//! label at the window's newest sample). `hybrot evaluate --classifier` and
//! `hybrot train` use it, so what they score is what the stages do; a test
//! checks it against a replay through the stage processes.

use hybrot_algo::fsm::{Onset, SequenceFsm};
use hybrot_algo::threshold_calibration::{CalibratedThreshold, Calibration};
use hybrot_algo::{ElectrodeRole, Label};
use hybrot_config::{Classify, Method, ModelKind, ModelMethod, Settings};
use hybrot_recording::Recording;

use crate::frontend::{FrontEnd, Replayed};
use crate::pipeline::{load_sorter, load_spike_sorter};
use crate::train::{sort_spike_samples, sort_windows, OfflineSort};
use crate::{ModelFile, SortError};

/// The recording's raw samples through the window stage's front end.
pub fn front_end_of(rec: &Recording, settings: &Settings) -> Result<Replayed, SortError> {
    let (index, channels) = rec
        .channel_arrays(&settings.pipeline.channels)
        .map_err(SortError::data)?;
    if index.is_empty() {
        return Err(SortError::data(
            "the recording has no /acq/samples to train or evaluate on",
        ));
    }
    let replayed = FrontEnd::new(settings.window.front_end)?.replay(&index, &channels)?;
    if replayed.windows.is_empty() {
        return Err(SortError::data(format!(
            "the recording is too short: no window after the {} s normaliser calibration",
            settings.window.front_end.calibration_samples as f64 / settings.pipeline.sample_rate_hz
        )));
    }
    Ok(replayed)
}

/// The threshold classifier's label of every replayed sample.
pub fn threshold_labels(replayed: &Replayed, classify: &Classify) -> Result<Vec<Label>, SortError> {
    threshold_labels_calibrated(replayed, classify).map(|(labels, _)| labels)
}

/// The threshold classifier's label of every replayed sample, as the classify stage
/// labels them (the same [`CalibratedThreshold`]: noise over the calibration span when
/// a threshold is `"auto"`), and the calibration (`None` when the recording ends
/// inside the span).
pub fn threshold_labels_calibrated(
    replayed: &Replayed,
    classify: &Classify,
) -> Result<(Vec<Label>, Option<Calibration>), SortError> {
    let Some(t) = &classify.threshold else {
        return Err(SortError::data(
            "the threshold classifier needs two electrodes, and this pipeline has one channel",
        ));
    };
    let (Some(e), Some(i)) = (
        replayed.z.get(t.extracellular_channel),
        replayed.z.get(t.intracellular_channel),
    ) else {
        return Err(SortError::data(
            "the threshold classifier needs the extracellular and intracellular channels",
        ));
    };
    let mut c = CalibratedThreshold::new(t.calibration)?;
    let labels = e.iter().zip(i).map(|(&e, &i)| c.classify(e, i)).collect();
    Ok((labels, c.calibration().copied()))
}

/// The threshold classifier and the FSM over the replayed samples: one label
/// per sample, each deciding at its own sample.
pub fn sort_threshold(replayed: &Replayed, settings: &Settings) -> Result<OfflineSort, SortError> {
    let labels = threshold_labels(replayed, &settings.classify)?;
    let mut fsm = SequenceFsm::new(settings.fsm.params);
    let mut out = OfflineSort::default();
    for (&sample, &label) in replayed.samples.iter().zip(&labels) {
        out.labels.push((sample, label));
        if let Some(onset) = fsm.push(label, sample, 0) {
            out.onsets.push(onset);
        }
    }
    Ok(out)
}

/// A trained sorter and the FSM over the replayed windows.
pub fn sort_model(
    replayed: &Replayed,
    settings: &Settings,
    m: &ModelMethod,
) -> Result<OfflineSort, SortError> {
    if m.kind == ModelKind::Spikes {
        let settings = &with_model_roles(settings, m)?;
        let (mut sorter, _) = load_spike_sorter(settings, m)?;
        return Ok(sort_spike_samples(
            &replayed.z,
            &replayed.samples,
            &mut sorter,
            settings.fsm.params,
        ));
    }
    let (mut sorter, _) = load_sorter(settings, m)?;
    sort_windows(&replayed.windows, &mut sorter, settings.fsm.params)
}

/// Offline, a spike model sorts with the electrode roles it was trained with
/// (`hybrot train --roles`), whatever the recording's configuration says: the
/// roles only steer the spike sorter, and its channel names and pipeline are
/// still checked. A live stage keeps refusing a model whose roles differ.
pub fn with_model_roles(settings: &Settings, m: &ModelMethod) -> Result<Settings, SortError> {
    let model = ModelFile::load(&m.path)?;
    let mut out = settings.clone();
    if let Some(params) = model.sorter.spike_params() {
        let mut roles = vec![ElectrodeRole::Unused; settings.pipeline.channels.len()];
        for e in &params.electrodes {
            if let (Some(slot), Some(role)) =
                (roles.get_mut(e.channel), ElectrodeRole::from_name(&e.role))
            {
                *slot = role;
            }
        }
        out.classify.electrode_roles = roles;
    }
    Ok(out)
}

/// The recording sorted as the configured pipeline sorts it.
pub fn sort_recording(rec: &Recording, settings: &Settings) -> Result<OfflineSort, SortError> {
    let replayed = front_end_of(rec, settings)?;
    match &settings.classify.method {
        Method::Threshold => sort_threshold(&replayed, settings),
        Method::Model(m) => sort_model(&replayed, settings, m),
    }
}

/// The configured spike model's lvn spikes over the replayed samples: each
/// spike's features and label (for cluster quality).
pub fn spike_features(
    replayed: &Replayed,
    settings: &Settings,
    m: &ModelMethod,
) -> Result<(Vec<Vec<f32>>, Vec<Label>), SortError> {
    let settings = &with_model_roles(settings, m)?;
    let (mut sorter, _) = load_spike_sorter(settings, m)?;
    let (mut features, mut labels) = (Vec::new(), Vec::new());
    let mut values = [0.0f32; 8];
    let n = replayed.z.len().min(values.len());
    for (i, &sample) in replayed.samples.iter().enumerate() {
        for (v, z) in values.iter_mut().zip(&replayed.z) {
            *v = z[i];
        }
        sorter.push(sample, &values[..n], |s| {
            if s.dims > 0 {
                features.push(s.features[..s.dims].to_vec());
                labels.push(s.label);
            }
        });
    }
    Ok((features, labels))
}

/// The recording's burst onsets: the recorded `/fsm/events`, or (with
/// `resort`, or when it holds none) its samples sorted offline as the
/// configured pipeline sorts them; with where they came from.
pub fn burst_onsets(
    rec: &Recording,
    settings: &Settings,
    resort: bool,
) -> Result<(Vec<Onset>, &'static str), SortError> {
    if !resort && !rec.events.is_empty() {
        let onsets = rec
            .events
            .iter()
            .filter_map(|e| {
                Some(Onset {
                    neuron: Label::NEURONS.into_iter().find(|l| l.name() == e.neuron)?,
                    onset_sample: e.onset_sample,
                    decided_sample: e.decided_sample,
                    onset_t_ns: e.t_acq_onset_ns,
                    decided_t_ns: e.t_acq_ns,
                })
            })
            .collect();
        return Ok((onsets, "recorded /fsm/events"));
    }
    Ok((
        sort_recording(rec, settings)?.onsets,
        "offline sort of /acq/samples",
    ))
}
