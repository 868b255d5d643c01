//! k-means on the thesis's hand features (energy, amplitude, prevailing frequency),
//! as the thesis has them or log-compressed ([`FeatureSet`]).
//!
//! Fitting is `linfa-clustering`'s k-means (k-means++ initialisation, 10 runs, keeps
//! the lowest inertia). The features are standardised first (zero mean, unit variance
//! over the training windows): the thesis does not say it scaled them, but raw energy
//! is in z-units² and would otherwise decide the clustering alone. Assignment, in
//! training and live, is [`KmeansSorter::cluster`]: the nearest centroid.

use hybrot_algo::features::{FeatureExtractor, HandFeatures};
use linfa::traits::Fit;
use linfa::DatasetBase;
use linfa_clustering::KMeans;
use ndarray::Array2;

use crate::frontend::WindowSet;
use crate::model::{HAND_FEATURES, LOG_FEATURES};
use crate::SortError;

/// Which transform of the hand features k-means clusters on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
pub enum FeatureSet {
    /// The thesis's three features as they are (then standardised).
    Thesis,
    /// ln(energy) and ln(amplitude), standardised. The logarithm keeps LP's huge
    /// windows from taking every cluster; prevailing frequency is left out because for
    /// a real window it only measures the share of the DC bin (see
    /// `hybrot_algo::features`), and standardising it would give pure noise the same
    /// weight as the informative features.
    #[default]
    Log,
}

/// Feature vectors are padded to this many values; [`FeatureSet::dims`] are used.
pub const MAX_FEATURES: usize = 3;

impl FeatureSet {
    /// Feature names, as the model file stores them.
    pub fn names(self) -> &'static [&'static str] {
        match self {
            FeatureSet::Thesis => &HAND_FEATURES,
            FeatureSet::Log => &LOG_FEATURES,
        }
    }

    pub fn dims(self) -> usize {
        self.names().len()
    }

    /// The set whose names are `names`.
    pub fn from_names(names: &[String]) -> Option<FeatureSet> {
        [FeatureSet::Thesis, FeatureSet::Log].into_iter().find(|f| {
            f.names()
                .iter()
                .copied()
                .eq(names.iter().map(String::as_str))
        })
    }

    /// The features of one window, zero-padded to [`MAX_FEATURES`].
    pub fn vector(self, f: &HandFeatures) -> [f32; MAX_FEATURES] {
        match self {
            FeatureSet::Thesis => [f.energy, f.amplitude, f.prevailing_frequency],
            // Floors keep an all-zero or all-negative window finite.
            FeatureSet::Log => [f.energy.max(1e-6).ln(), f.amplitude.max(1e-3).ln(), 0.0],
        }
    }
}

/// Features of every window.
pub fn window_features(windows: &WindowSet, set: FeatureSet) -> Result<Vec<[f32; 3]>, SortError> {
    let mut fx = FeatureExtractor::new(windows.window_len)?;
    (0..windows.len())
        .map(|i| Ok(set.vector(&fx.extract(windows.window(i))?)))
        .collect()
}

/// Nearest-centroid assignment in standardised feature space; no allocation after
/// [`KmeansSorter::new`].
#[derive(Debug, Clone)]
pub struct KmeansSorter {
    extractor: FeatureExtractor,
    set: FeatureSet,
    mean: [f32; 3],
    scale: [f32; 3],
    centroids: Vec<[f32; 3]>,
}

impl KmeansSorter {
    pub fn new(
        window_len: usize,
        set: FeatureSet,
        mean: [f32; 3],
        scale: [f32; 3],
        centroids: Vec<[f32; 3]>,
    ) -> Result<Self, SortError> {
        if centroids.is_empty() {
            return Err(SortError::Kmeans("no centroids".into()));
        }
        Ok(Self {
            extractor: FeatureExtractor::new(window_len)?,
            set,
            mean,
            scale,
            centroids,
        })
    }

    pub fn clusters(&self) -> usize {
        self.centroids.len()
    }

    /// Standardised features of raw features.
    pub fn standardise(&self, f: [f32; 3]) -> [f32; 3] {
        let d = self.set.dims();
        [0, 1, 2].map(|i| {
            if i < d {
                (f[i] - self.mean[i]) / self.scale[i]
            } else {
                0.0
            }
        })
    }

    /// Index of the nearest centroid to standardised features `z`.
    pub fn nearest(&self, z: [f32; 3]) -> usize {
        let mut best = (0usize, f32::INFINITY);
        for (i, c) in self.centroids.iter().enumerate() {
            let d: f32 = (0..self.set.dims())
                .map(|k| (z[k] - c[k]) * (z[k] - c[k]))
                .sum();
            if d < best.1 {
                best = (i, d);
            }
        }
        best.0
    }

    /// Cluster of one window.
    pub fn cluster(&mut self, window: &[f32]) -> Result<usize, SortError> {
        let f = self.set.vector(&self.extractor.extract(window)?);
        Ok(self.nearest(self.standardise(f)))
    }
}

/// A fitted k-means model and the training windows' clusters.
#[derive(Debug, Clone)]
pub struct KmeansFit {
    pub sorter: KmeansSorter,
    pub set: FeatureSet,
    pub mean: [f32; 3],
    pub scale: [f32; 3],
    pub centroids: Vec<[f32; 3]>,
    /// Cluster of each training window.
    pub assignments: Vec<usize>,
    pub inertia: f64,
}

/// Fits k-means with `k` clusters to the windows' hand features.
pub fn fit(windows: &WindowSet, set: FeatureSet, k: usize) -> Result<KmeansFit, SortError> {
    let features = window_features(windows, set)?;
    fit_features(windows.window_len, set, &features, k)
}

/// Fits k-means to precomputed hand features (one row per window).
pub fn fit_features(
    window_len: usize,
    set: FeatureSet,
    features: &[[f32; 3]],
    k: usize,
) -> Result<KmeansFit, SortError> {
    if k < 2 {
        return Err(SortError::Kmeans(format!(
            "k = {k}: need at least 2 clusters"
        )));
    }
    if features.len() < k * 10 {
        return Err(SortError::Kmeans(format!(
            "{} windows are too few for {k} clusters (need at least {})",
            features.len(),
            k * 10
        )));
    }
    let n = features.len() as f64;
    let dims = set.dims();
    let mut mean = [0.0f32; 3];
    let mut scale = [1.0f32; 3];
    for d in 0..dims {
        let m = features.iter().map(|f| f64::from(f[d])).sum::<f64>() / n;
        let var = features
            .iter()
            .map(|f| (f64::from(f[d]) - m).powi(2))
            .sum::<f64>()
            / n;
        mean[d] = m as f32;
        // A constant feature carries no information; scale 1 keeps it harmless.
        scale[d] = if var > 1e-12 { var.sqrt() as f32 } else { 1.0 };
    }
    let standardised = Array2::from_shape_fn((features.len(), dims), |(i, d)| {
        f64::from((features[i][d] - mean[d]) / scale[d])
    });
    let model = KMeans::params(k)
        .n_runs(10)
        .max_n_iterations(300)
        .tolerance(1e-6)
        .fit(&DatasetBase::from(standardised))
        .map_err(|e| SortError::Kmeans(e.to_string()))?;
    let centroids: Vec<[f32; 3]> = model
        .centroids()
        .rows()
        .into_iter()
        .map(|r| [0, 1, 2].map(|d| r.get(d).map_or(0.0, |&v| v as f32)))
        .collect();
    let sorter = KmeansSorter::new(window_len, set, mean, scale, centroids.clone())?;
    let assignments = features
        .iter()
        .map(|f| sorter.nearest(sorter.standardise(*f)))
        .collect();
    Ok(KmeansFit {
        sorter,
        set,
        mean,
        scale,
        centroids,
        assignments,
        inertia: model.inertia(),
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use rand::rngs::SmallRng;
    use rand::{Rng, SeedableRng};

    #[test]
    fn separates_well_separated_blobs_and_assigns_by_nearest_centroid() {
        let mut rng = SmallRng::seed_from_u64(3);
        let centres = [[0.0f32, 0.0, 10.0], [50.0, 5.0, 10.0], [200.0, 12.0, 30.0]];
        let mut features = Vec::new();
        let mut truth = Vec::new();
        for i in 0..300 {
            let c = i % 3;
            let jitter = |s: f32, rng: &mut SmallRng| rng.random_range(-s..s);
            features.push([
                centres[c][0] + jitter(2.0, &mut rng),
                centres[c][1] + jitter(0.3, &mut rng),
                centres[c][2] + jitter(1.0, &mut rng),
            ]);
            truth.push(c);
        }
        let fit = fit_features(16, FeatureSet::Thesis, &features, 3).unwrap();
        assert_eq!(fit.centroids.len(), 3);
        // Same blob ⇔ same cluster.
        for i in 0..300 {
            for j in 0..3 {
                assert_eq!(
                    truth[i] == truth[j],
                    fit.assignments[i] == fit.assignments[j],
                    "{i} {j}"
                );
            }
        }
        // The standardisation is the training set's.
        assert!((fit.mean[0] - 250.0 / 3.0).abs() < 2.0, "{:?}", fit.mean);
    }

    #[test]
    fn refuses_too_few_windows_or_clusters() {
        let features = vec![[1.0f32, 2.0, 3.0]; 30];
        assert!(fit_features(16, FeatureSet::Log, &features, 4).is_err());
        assert!(fit_features(16, FeatureSet::Log, &features, 1).is_err());
    }

    #[test]
    fn live_assignment_matches_the_fit() {
        let mut s = KmeansSorter::new(
            4,
            FeatureSet::Thesis,
            [0.0; 3],
            [1.0; 3],
            vec![[0.0; 3], [100.0, 10.0, 3.0]],
        )
        .unwrap();
        assert_eq!(s.cluster(&[0.0, 0.1, 0.0, 0.0]).unwrap(), 0);
        assert_eq!(s.cluster(&[0.0, 2.0, 10.0, 0.0]).unwrap(), 1);
        assert!(s.cluster(&[0.0; 3]).is_err());
    }
}
