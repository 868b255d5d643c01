//! A model against a pipeline configuration: the signature of the configured window
//! stage, and loading a configured model with every check the classify stage makes.

use hybrot_config::{ModelMethod, Settings};

use crate::model::{ModelFile, PipelineSignature, CENTRING, NORMALISER};
use crate::sorter::Sorter;
use crate::spikes::SpikeSorter;
use crate::SortError;

/// What the configured window stage does, as a model records it.
pub fn pipeline_signature(settings: &Settings) -> PipelineSignature {
    let w = &settings.window.front_end;
    PipelineSignature {
        sample_rate_hz: settings.pipeline.sample_rate_hz,
        window_samples: w.window_samples,
        hop_samples: w.hop_samples,
        centring: CENTRING.into(),
        normaliser: NORMALISER.into(),
        calibration_samples: w.calibration_samples,
        window_channel: settings
            .pipeline
            .channels
            .get(w.window_channel)
            .cloned()
            .unwrap_or_default(),
    }
}

/// Loads the configured model and refuses it if its kind or its pipeline differs.
pub fn load_sorter(settings: &Settings, m: &ModelMethod) -> Result<(Sorter, ModelFile), SortError> {
    let shown = m.path.display().to_string();
    let model = ModelFile::load(&m.path)?;
    if model.kind() != m.kind.name() {
        return Err(SortError::Mismatch {
            path: shown,
            mismatches: vec![format!(
                "sorter kind: the file holds a {} model, the classifier is {} (classify.method or --classifier)",
                model.kind(),
                m.kind.name()
            )],
        });
    }
    model.check_pipeline(&pipeline_signature(settings), &shown)?;
    Ok((Sorter::from_model(&model)?, model))
}

/// Loads the configured model of any kind with every check its stage makes, and
/// drops it: what `hybrot up` and `hybrot replay` run before starting stages.
pub fn check_model(settings: &Settings, m: &ModelMethod) -> Result<(), SortError> {
    if m.kind == hybrot_config::ModelKind::Spikes {
        load_spike_sorter(settings, m).map(|_| ())
    } else {
        load_sorter(settings, m).map(|_| ())
    }
}

/// Loads the configured spike model, refusing it if its pipeline, its channels or
/// their roles differ from the configured ones.
pub fn load_spike_sorter(
    settings: &Settings,
    m: &ModelMethod,
) -> Result<(SpikeSorter, ModelFile), SortError> {
    let shown = m.path.display().to_string();
    let model = ModelFile::load(&m.path)?;
    let Some(params) = model.sorter.spike_params() else {
        return Err(SortError::Mismatch {
            path: shown,
            mismatches: vec![format!(
                "sorter kind: the file holds a {} model, the classifier is spikes (classify.method or --classifier)",
                model.kind()
            )],
        });
    };
    model.check_pipeline(&pipeline_signature(settings), &shown)?;
    let mut mismatches = Vec::new();
    let roles = &settings.classify.electrode_roles;
    for e in &params.electrodes {
        let name = settings.pipeline.channels.get(e.channel);
        if name != Some(&e.channel_name) {
            mismatches.push(format!(
                "channel {}: the model was trained on \"{}\", the pipeline has {} (pipeline.channels)",
                e.channel,
                e.channel_name,
                name.map_or("no such channel".to_string(), |n| format!("\"{n}\""))
            ));
        }
        let role = roles.get(e.channel).map_or("none", |r| r.name());
        if role != e.role {
            mismatches.push(format!(
                "channel {}: the model treats it as {}, the pipeline as {role} (classify.spikes.roles)",
                e.channel, e.role
            ));
        }
    }
    for (c, r) in roles.iter().enumerate() {
        if *r != hybrot_algo::ElectrodeRole::Unused
            && !params.electrodes.iter().any(|e| e.channel == c)
        {
            mismatches.push(format!(
                "channel {c} is {r} in the pipeline but the model does not use it (classify.spikes.roles)"
            ));
        }
    }
    if !mismatches.is_empty() {
        return Err(SortError::Mismatch {
            path: shown,
            mismatches,
        });
    }
    Ok((SpikeSorter::new(&params, model.class_labels())?, model))
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::model::tests::kmeans_model;
    use hybrot_config::ModelKind;

    #[test]
    fn the_default_pipeline_matches_the_thesis_signature_and_bad_models_are_refused() {
        let settings = Settings::default();
        let mut model = kmeans_model();
        model.pipeline = pipeline_signature(&settings);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.json");
        model.save(&path).unwrap();
        let kmeans = ModelMethod {
            kind: ModelKind::Kmeans,
            path: path.clone(),
        };
        assert!(load_sorter(&settings, &kmeans).is_ok());
        let mlp = ModelMethod {
            kind: ModelKind::Mlp,
            path: path.clone(),
        };
        let e = load_sorter(&settings, &mlp).unwrap_err().to_string();
        assert!(e.contains("holds a kmeans model"), "{e}");
        let mut other = settings.clone();
        other.window.front_end.hop_samples = 50;
        let e = load_sorter(&other, &kmeans).unwrap_err().to_string();
        assert!(
            e.contains("window hop") && e.contains("window.hop_samples"),
            "{e}"
        );
    }
}
