//! Cluster quality of a sorting without ground truth: the silhouette of the sorted
//! units in a feature space.
//!
//! [`silhouette`] is generic over the feature space (any fixed-length vectors), so
//! each sorter can supply its own features: `hybrot evaluate --internal` gives the
//! window sorters' windows as (ln energy, ln peak amplitude), labelled by the sorter;
//! [`unit_silhouette`] is the hook that takes a sorter's features and labels.

use hybrot_algo::Label;
use serde::{Deserialize, Serialize};

/// At most this many points enter [`silhouette`] (it costs n² distances).
pub const SILHOUETTE_MAX_POINTS: usize = 2000;

/// Indices of the points [`silhouette`] uses out of `n`: all of them up to
/// [`SILHOUETTE_MAX_POINTS`], else that many evenly spaced (k·n/max for k = 0..max),
/// so the subsample is the same on every run and follows time order.
pub fn subsample(n: usize) -> Vec<usize> {
    if n <= SILHOUETTE_MAX_POINTS {
        return (0..n).collect();
    }
    (0..SILHOUETTE_MAX_POINTS)
        .map(|k| k * n / SILHOUETTE_MAX_POINTS)
        .collect()
}

/// Mean silhouette (Rousseeuw 1987) of labelled points, Euclidean distance: for each
/// point, a = mean distance to the other points of its cluster, b = the smallest mean
/// distance to the points of another cluster, s = (b − a) / max(a, b) (0 for a point
/// alone in its cluster); the result is the mean s, in [−1, 1], high when clusters are
/// tight and far apart.
///
/// Points with a non-finite coordinate are left out first; then, of more than
/// [`SILHOUETTE_MAX_POINTS`], the deterministic [`subsample`]. `None` when the lengths
/// of `features` and `labels` differ, the vectors differ in length or are empty, or
/// the points used hold fewer than two clusters.
pub fn silhouette<P: AsRef<[f32]>>(features: &[P], labels: &[usize]) -> Option<f64> {
    if features.len() != labels.len() {
        return None;
    }
    let dims = features.first()?.as_ref().len();
    if dims == 0 || features.iter().any(|p| p.as_ref().len() != dims) {
        return None;
    }
    let finite: Vec<usize> = (0..features.len())
        .filter(|&i| features[i].as_ref().iter().all(|v| v.is_finite()))
        .collect();
    let used: Vec<usize> = subsample(finite.len())
        .into_iter()
        .map(|k| finite[k])
        .collect();
    // Clusters renumbered 0..k in order of first appearance.
    let mut ids: Vec<usize> = Vec::new();
    let cluster: Vec<usize> = used
        .iter()
        .map(|&i| {
            ids.iter().position(|&l| l == labels[i]).unwrap_or_else(|| {
                ids.push(labels[i]);
                ids.len() - 1
            })
        })
        .collect();
    let k = ids.len();
    if k < 2 {
        return None;
    }
    let mut size = vec![0usize; k];
    for &c in &cluster {
        size[c] += 1;
    }
    let distance = |a: usize, b: usize| -> f64 {
        features[a]
            .as_ref()
            .iter()
            .zip(features[b].as_ref())
            .map(|(x, y)| (f64::from(*x) - f64::from(*y)).powi(2))
            .sum::<f64>()
            .sqrt()
    };
    let mut sums = vec![0.0f64; k];
    let mut total = 0.0;
    for (p, &i) in used.iter().enumerate() {
        sums.iter_mut().for_each(|s| *s = 0.0);
        for (q, &j) in used.iter().enumerate() {
            if p != q {
                sums[cluster[q]] += distance(i, j);
            }
        }
        let own = cluster[p];
        if size[own] < 2 {
            continue; // s = 0
        }
        let a = sums[own] / (size[own] - 1) as f64;
        let b = (0..k)
            .filter(|&c| c != own)
            .map(|c| sums[c] / size[c] as f64)
            .fold(f64::INFINITY, f64::min);
        let m = a.max(b);
        if m > 0.0 {
            total += (b - a) / m;
        }
    }
    Some(total / used.len() as f64)
}

/// The silhouette of a sorting's units in the feature space it was given.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClusterQuality {
    /// What the features are, e.g. "windows: ln energy, ln peak amplitude".
    pub feature_space: String,
    /// Points labelled with a neuron (noise left out), and how many entered the
    /// silhouette (at most [`SILHOUETTE_MAX_POINTS`]).
    pub points: usize,
    pub points_used: usize,
    /// Neurons with at least one point.
    pub units: usize,
    pub silhouette: f64,
}

/// The hook for any sorter: the silhouette of the points it labelled LP, PY or PD
/// (noise left out: it is not a unit), each neuron a cluster, in the sorter's own
/// feature space. `None` where [`silhouette`] has none (fewer than two units, a
/// length mismatch).
pub fn unit_silhouette<P: AsRef<[f32]>>(
    feature_space: &str,
    features: &[P],
    labels: &[Label],
) -> Option<ClusterQuality> {
    if features.len() != labels.len() {
        return None;
    }
    let (points, units): (Vec<&[f32]>, Vec<usize>) = features
        .iter()
        .zip(labels)
        .filter(|(_, l)| **l != Label::Noise)
        .map(|(f, l)| (f.as_ref(), usize::from(l.as_u8())))
        .unzip();
    let s = silhouette(&points, &units)?;
    let mut present: Vec<usize> = units.clone();
    present.sort_unstable();
    present.dedup();
    Some(ClusterQuality {
        feature_space: feature_space.into(),
        points: points.len(),
        points_used: subsample(points.len()).len(),
        units: present.len(),
        silhouette: s,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    /// A deterministic pseudo-random number in [-0.5, 0.5).
    fn noise(state: &mut u64) -> f32 {
        *state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        ((*state >> 40) as f32 / (1u64 << 24) as f32) - 0.5
    }

    /// `per` points around each centre, uniform in a square of side `spread`.
    fn blobs(centres: &[[f32; 2]], per: usize, spread: f32) -> (Vec<[f32; 2]>, Vec<usize>) {
        let mut state = 7;
        let mut points = Vec::new();
        let mut labels = Vec::new();
        for (c, centre) in centres.iter().enumerate() {
            for _ in 0..per {
                points.push([
                    centre[0] + spread * noise(&mut state),
                    centre[1] + spread * noise(&mut state),
                ]);
                labels.push(c);
            }
        }
        (points, labels)
    }

    #[test]
    fn a_hand_computed_case() {
        // Two clusters on a line: {0, 1} and {4}. Point 0: a = 1, b = 4, s = 3/4.
        // Point 1: a = 1, b = 3, s = 2/3. Point 4 is alone: s = 0.
        let points = [[0.0f32], [1.0], [4.0]];
        let s = silhouette(&points, &[0, 0, 1]).unwrap();
        assert!((s - (0.75 + 2.0 / 3.0) / 3.0).abs() < 1e-12, "{s}");
    }

    #[test]
    fn separated_clusters_score_high_overlapping_ones_near_zero_and_a_bad_labelling_negative() {
        let centres = [[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]];
        let (points, labels) = blobs(&centres, 100, 1.0);
        let separated = silhouette(&points, &labels).unwrap();
        assert!(separated > 0.85, "{separated}");

        // Same labels, centres 0.2 apart in blobs of side 1: the clusters overlap.
        let close = [[0.0, 0.0], [0.2, 0.0], [0.0, 0.2]];
        let (points, labels) = blobs(&close, 100, 1.0);
        let overlapping = silhouette(&points, &labels).unwrap();
        assert!(overlapping.abs() < 0.15, "{overlapping}");

        // Well-separated blobs with labels that cut across them: worse than random.
        let (points, _) = blobs(&centres, 100, 1.0);
        let crossed: Vec<usize> = (0..points.len()).map(|i| i % 3).collect();
        let wrong = silhouette(&points, &crossed).unwrap();
        assert!(wrong < 0.0, "{wrong}");
    }

    #[test]
    fn vectors_work_as_well_as_arrays_and_degenerate_inputs_have_none() {
        let (points, labels) = blobs(&[[0.0, 0.0], [5.0, 5.0]], 20, 1.0);
        let as_vecs: Vec<Vec<f32>> = points.iter().map(|p| p.to_vec()).collect();
        assert_eq!(silhouette(&points, &labels), silhouette(&as_vecs, &labels));
        assert_eq!(silhouette(&points, &labels[1..]), None);
        assert_eq!(silhouette(&points, &vec![3; points.len()]), None);
        assert_eq!(silhouette::<[f32; 2]>(&[], &[]), None);
        let ragged = vec![vec![0.0f32, 1.0], vec![1.0]];
        assert_eq!(silhouette(&ragged, &[0, 1]), None);
        // A non-finite point is left out, not poison.
        let mut with_nan = points.clone();
        with_nan.push([f32::NAN, 0.0]);
        let mut l = labels.clone();
        l.push(1);
        assert_eq!(silhouette(&with_nan, &l), silhouette(&points, &labels));
    }

    #[test]
    fn large_inputs_use_a_fixed_evenly_spaced_subsample() {
        let (points, labels) = blobs(&[[0.0, 0.0], [3.0, 0.0]], 2500, 2.0);
        let idx = subsample(points.len());
        assert_eq!(idx.len(), SILHOUETTE_MAX_POINTS);
        assert_eq!((idx[0], idx[1], idx[1999]), (0, 2, 4997));
        let s = silhouette(&points, &labels).unwrap();
        // Equal to the silhouette of exactly those points.
        let p: Vec<[f32; 2]> = idx.iter().map(|&i| points[i]).collect();
        let l: Vec<usize> = idx.iter().map(|&i| labels[i]).collect();
        assert_eq!(silhouette(&p, &l), Some(s));
    }

    #[test]
    fn unit_silhouette_leaves_noise_out() {
        use hybrot_algo::Label::{Lp, Noise, Pd};
        // LP and PD well apart; noise windows sit on top of LP and would pull it down.
        let (mut points, raw) = blobs(&[[0.0, 0.0], [10.0, 10.0]], 50, 1.0);
        let mut labels: Vec<Label> = raw.iter().map(|&c| if c == 0 { Lp } else { Pd }).collect();
        let (noise_points, _) = blobs(&[[0.0, 0.0]], 50, 1.0);
        points.extend(noise_points);
        labels.extend(std::iter::repeat_n(Noise, 50));
        let q = unit_silhouette("test", &points, &labels).unwrap();
        assert_eq!((q.points, q.points_used, q.units), (100, 100, 2));
        assert!(q.silhouette > 0.85, "{q:?}");
        // Counted as a cluster of its own, the noise would have ruined it.
        let all: Vec<usize> = labels.iter().map(|l| usize::from(l.as_u8())).collect();
        let with_noise = silhouette(&points, &all).unwrap();
        assert!(with_noise < 0.6, "{with_noise}");
        let only_lp = vec![Lp; points.len()];
        assert_eq!(unit_silhouette("test", &points, &only_lp), None);
    }
}
