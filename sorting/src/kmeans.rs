//! k-means on the thesis's hand features (energy, amplitude, prevailing frequency).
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
use crate::SortError;

/// The three hand features as an array, in [`crate::model::HAND_FEATURES`] order.
pub fn feature_vector(f: &HandFeatures) -> [f32; 3] {
    [f.energy, f.amplitude, f.prevailing_frequency]
}

/// Hand features of every window.
pub fn window_features(windows: &WindowSet) -> Result<Vec<[f32; 3]>, SortError> {
    let mut fx = FeatureExtractor::new(windows.window_len)?;
    (0..windows.len())
        .map(|i| Ok(feature_vector(&fx.extract(windows.window(i))?)))
        .collect()
}

/// Nearest-centroid assignment in standardised feature space; no allocation after
/// [`KmeansSorter::new`].
#[derive(Debug, Clone)]
pub struct KmeansSorter {
    extractor: FeatureExtractor,
    mean: [f32; 3],
    scale: [f32; 3],
    centroids: Vec<[f32; 3]>,
}

impl KmeansSorter {
    pub fn new(
        window_len: usize,
        mean: [f32; 3],
        scale: [f32; 3],
        centroids: Vec<[f32; 3]>,
    ) -> Result<Self, SortError> {
        if centroids.is_empty() {
            return Err(SortError::Kmeans("no centroids".into()));
        }
        Ok(Self {
            extractor: FeatureExtractor::new(window_len)?,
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
        [0, 1, 2].map(|i| (f[i] - self.mean[i]) / self.scale[i])
    }

    /// Index of the nearest centroid to standardised features `z`.
    pub fn nearest(&self, z: [f32; 3]) -> usize {
        let mut best = (0usize, f32::INFINITY);
        for (i, c) in self.centroids.iter().enumerate() {
            let d: f32 = (0..3).map(|k| (z[k] - c[k]) * (z[k] - c[k])).sum();
            if d < best.1 {
                best = (i, d);
            }
        }
        best.0
    }

    /// Cluster of one window.
    pub fn cluster(&mut self, window: &[f32]) -> Result<usize, SortError> {
        let f = feature_vector(&self.extractor.extract(window)?);
        Ok(self.nearest(self.standardise(f)))
    }
}

/// A fitted k-means model and the training windows' clusters.
#[derive(Debug, Clone)]
pub struct KmeansFit {
    pub sorter: KmeansSorter,
    pub mean: [f32; 3],
    pub scale: [f32; 3],
    pub centroids: Vec<[f32; 3]>,
    /// Cluster of each training window.
    pub assignments: Vec<usize>,
    pub inertia: f64,
}

/// Fits k-means with `k` clusters to the windows' hand features.
pub fn fit(windows: &WindowSet, k: usize) -> Result<KmeansFit, SortError> {
    let features = window_features(windows)?;
    fit_features(windows.window_len, &features, k)
}

/// Fits k-means to precomputed hand features (one row per window).
pub fn fit_features(
    window_len: usize,
    features: &[[f32; 3]],
    k: usize,
) -> Result<KmeansFit, SortError> {
    if k < 2 {
        return Err(SortError::Kmeans(format!("k = {k}: need at least 2 clusters")));
    }
    if features.len() < k * 10 {
        return Err(SortError::Kmeans(format!(
            "{} windows are too few for {k} clusters (need at least {})",
            features.len(),
            k * 10
        )));
    }
    let n = features.len() as f64;
    let mut mean = [0.0f32; 3];
    let mut scale = [1.0f32; 3];
    for d in 0..3 {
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
    let standardised = Array2::from_shape_fn((features.len(), 3), |(i, d)| {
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
        .map(|r| [r[0] as f32, r[1] as f32, r[2] as f32])
        .collect();
    let sorter = KmeansSorter::new(window_len, mean, scale, centroids.clone())?;
    let assignments = features
        .iter()
        .map(|f| sorter.nearest(sorter.standardise(*f)))
        .collect();
    Ok(KmeansFit {
        sorter,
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
        let fit = fit_features(16, &features, 3).unwrap();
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
        assert!(fit_features(16, &features, 4).is_err());
        assert!(fit_features(16, &features, 1).is_err());
    }

    #[test]
    fn live_assignment_matches_the_fit() {
        let mut s = KmeansSorter::new(4, [0.0; 3], [1.0; 3], vec![[0.0; 3], [100.0, 10.0, 3.0]])
            .unwrap();
        assert_eq!(s.cluster(&[0.0, 0.1, 0.0, 0.0]).unwrap(), 0);
        assert_eq!(s.cluster(&[0.0, 2.0, 10.0, 0.0]).unwrap(), 1);
        assert!(s.cluster(&[0.0; 3]).is_err());
    }
}
