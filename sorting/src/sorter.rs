//! Live inference: one [`Sorter`] per model kind, built once from a [`ModelFile`], then
//! one label per window with no allocation.

use hybrot_algo::Label;

use crate::kmeans::{FeatureSet, KmeansSorter};
use crate::mlp::MlpSorter;
use crate::model::{ModelFile, SorterParams};
use crate::SortError;

#[derive(Debug, Clone)]
enum Inner {
    Kmeans(KmeansSorter),
    Mlp(MlpSorter),
}

/// A trained window classifier and its class map.
#[derive(Debug, Clone)]
pub struct Sorter {
    inner: Inner,
    classes: Vec<Label>,
    window_len: usize,
}

fn triple(v: &[f32]) -> [f32; 3] {
    [0, 1, 2].map(|i| v.get(i).copied().unwrap_or(0.0))
}

impl Sorter {
    pub fn from_model(model: &ModelFile) -> Result<Self, SortError> {
        let window_len = model.pipeline.window_samples;
        let inner = match &model.sorter {
            SorterParams::Kmeans {
                features,
                feature_mean,
                feature_scale,
                centroids,
            } => Inner::Kmeans(KmeansSorter::new(
                window_len,
                FeatureSet::from_names(features).ok_or_else(|| {
                    SortError::data(format!("unknown k-means features {features:?}"))
                })?,
                triple(feature_mean),
                triple(feature_scale),
                centroids.iter().map(|c| triple(c)).collect(),
            )?),
            SorterParams::Mlp {
                leaky_relu_slope,
                encoder,
                hidden,
                output,
            } => Inner::Mlp(MlpSorter::new(
                *leaky_relu_slope,
                encoder.clone(),
                hidden.clone(),
                output.clone(),
            )?),
            SorterParams::Spikes { .. } => {
                return Err(SortError::data(
                    "a spike model classifies spikes, not windows (use spikes::SpikeSorter)",
                ))
            }
        };
        Ok(Self {
            inner,
            classes: model.class_labels(),
            window_len,
        })
    }

    pub fn window_len(&self) -> usize {
        self.window_len
    }

    /// The label of one centred window of [`Self::window_len`] samples.
    pub fn classify(&mut self, window: &[f32]) -> Result<Label, SortError> {
        if window.len() != self.window_len {
            return Err(SortError::data(format!(
                "window of {} samples for a model of {}",
                window.len(),
                self.window_len
            )));
        }
        let class = match &mut self.inner {
            Inner::Kmeans(k) => k.cluster(window)?,
            Inner::Mlp(m) => m.class(window),
        };
        Ok(self.classes.get(class).copied().unwrap_or(Label::Noise))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::model::tests::kmeans_model;

    #[test]
    fn kmeans_model_labels_by_its_class_map() {
        let mut m = kmeans_model();
        m.pipeline.window_samples = 4;
        m.pipeline.hop_samples = 2;
        let mut s = Sorter::from_model(&m).unwrap();
        // Centroids (energy, amplitude, _): noise (0,0), LP (9,9), PY (1,1), PD (3,3).
        assert_eq!(s.classify(&[0.0, 0.0, 0.1, 0.0]).unwrap(), Label::Noise);
        assert_eq!(s.classify(&[0.0, 0.0, 1.0, 0.0]).unwrap(), Label::Py);
        assert_eq!(s.classify(&[0.0, 0.0, 2.0, 0.0]).unwrap(), Label::Pd);
        assert_eq!(s.classify(&[0.0, 0.0, 4.0, 0.0]).unwrap(), Label::Lp);
        assert!(s.classify(&[0.0; 5]).is_err());
    }
}
