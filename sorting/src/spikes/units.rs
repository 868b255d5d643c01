//! Snippets → features → units: principal components of the snippets, then a
//! Gaussian mixture whose number of components is chosen by BIC (fitted by
//! `linfa-clustering`). Live, [`UnitModel::classify`] gives the most probable unit
//! of one feature vector with no allocation.

use linfa::prelude::*;
use linfa_clustering::GaussianMixtureModel;
use linfa_linalg::eigh::EighInto;
use ndarray::{Array1, Array2, Axis};
use serde::{Deserialize, Serialize};

use crate::SortError;

/// Most principal components a model keeps.
pub const MAX_COMPONENTS: usize = 4;
/// Most units one electrode's mixture may have.
pub const MAX_UNITS: usize = 10;

/// Principal components of snippets: `mean` (snippet length) and `components`
/// (`dims` rows of snippet length, row-major).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Projection {
    pub mean: Vec<f32>,
    pub components: Vec<Vec<f32>>,
    /// Share of the snippets' variance each component explains.
    pub explained: Vec<f32>,
}

impl Projection {
    pub fn dims(&self) -> usize {
        self.components.len()
    }

    /// PCA of `n` snippets of `len` samples (flat), keeping `dims` components.
    pub fn fit(snippets: &[f32], len: usize, dims: usize) -> Result<Self, SortError> {
        if len == 0 || !snippets.len().is_multiple_of(len) {
            return Err(SortError::data("snippets of unequal length"));
        }
        let n = snippets.len() / len;
        let dims = dims.clamp(1, MAX_COMPONENTS.min(len));
        if n < 2 * len {
            return Err(SortError::data(format!(
                "{n} spikes are too few for principal components of {len}-sample snippets"
            )));
        }
        let x = Array2::from_shape_vec((n, len), snippets.iter().map(|&v| f64::from(v)).collect())
            .map_err(|e| SortError::data(e.to_string()))?;
        let mean = x.mean_axis(Axis(0)).unwrap_or_else(|| Array1::zeros(len));
        let centred = &x - &mean;
        let cov = centred.t().dot(&centred) / (n as f64 - 1.0);
        let total: f64 = cov.diag().sum();
        let (values, vectors) = cov
            .eigh_into()
            .map_err(|e| SortError::data(format!("principal components: {e}")))?;
        let mut order: Vec<usize> = (0..len).collect();
        order.sort_by(|&a, &b| values[b].total_cmp(&values[a]));
        let components = order[..dims]
            .iter()
            .map(|&j| {
                let mut c: Vec<f32> = vectors.column(j).iter().map(|&v| v as f32).collect();
                // A fixed sign: the component's largest entry is positive, so the
                // same data give the same model.
                let big = c.iter().copied().max_by(|a, b| a.abs().total_cmp(&b.abs()));
                if big.unwrap_or(0.0) < 0.0 {
                    c.iter_mut().for_each(|v| *v = -*v);
                }
                c
            })
            .collect();
        let explained = order[..dims]
            .iter()
            .map(|&j| (values[j] / total.max(f64::MIN_POSITIVE)) as f32)
            .collect();
        Ok(Self {
            mean: mean.iter().map(|&v| v as f32).collect(),
            components,
            explained,
        })
    }

    /// Features of one snippet into `out` (length ≥ dims).
    pub fn project(&self, snippet: &[f32], out: &mut [f32]) {
        for (o, c) in out.iter_mut().zip(&self.components) {
            let mut acc = 0.0f32;
            for ((&s, &m), &w) in snippet.iter().zip(&self.mean).zip(c) {
                acc += (s - m) * w;
            }
            *o = acc;
        }
    }

    pub fn validate(&self, len: usize) -> Result<(), String> {
        if self.mean.len() != len {
            return Err(format!(
                "projection mean has {} values for {len}-sample snippets",
                self.mean.len()
            ));
        }
        if self.components.is_empty() || self.components.len() > MAX_COMPONENTS {
            return Err(format!(
                "{} principal components (1 to {MAX_COMPONENTS})",
                self.components.len()
            ));
        }
        if self.components.iter().any(|c| c.len() != len)
            || !self
                .components
                .iter()
                .flatten()
                .chain(&self.mean)
                .all(|v| v.is_finite())
        {
            return Err(format!("every component needs {len} finite values"));
        }
        Ok(())
    }
}

/// One Gaussian unit of a mixture: log weight, mean and precision (inverse
/// covariance, row-major), with the log normalising constant folded in.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Unit {
    pub weight: f64,
    pub mean: Vec<f64>,
    pub precision: Vec<f64>,
    /// ln weight + ½ ln det precision − d/2 ln 2π.
    pub log_constant: f64,
}

/// A fitted mixture over an electrode's features.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UnitModel {
    pub units: Vec<Unit>,
}

fn cholesky_log_det(m: &[f64], d: usize) -> Option<f64> {
    // ln det of a symmetric positive-definite d × d matrix, by Cholesky.
    let mut l = vec![0.0; d * d];
    let mut log_det = 0.0;
    for i in 0..d {
        for j in 0..=i {
            let mut s = m[i * d + j];
            for k in 0..j {
                s -= l[i * d + k] * l[j * d + k];
            }
            if i == j {
                if s.is_nan() || s <= 0.0 {
                    return None;
                }
                l[i * d + i] = s.sqrt();
                log_det += 2.0 * s.sqrt().ln();
            } else {
                l[i * d + j] = s / l[j * d + j];
            }
        }
    }
    Some(log_det)
}

impl UnitModel {
    pub fn dims(&self) -> usize {
        self.units.first().map_or(0, |u| u.mean.len())
    }

    fn from_gmm(g: &GaussianMixtureModel<f64>) -> Result<Self, SortError> {
        let d = g.means().ncols();
        let mut units = Vec::new();
        for k in 0..g.weights().len() {
            let precision: Vec<f64> = g
                .precisions()
                .index_axis(Axis(0), k)
                .iter()
                .copied()
                .collect();
            let log_det = cholesky_log_det(&precision, d)
                .ok_or_else(|| SortError::data("a unit's precision is not positive definite"))?;
            let weight = g.weights()[k];
            units.push(Unit {
                weight,
                mean: g.means().row(k).to_vec(),
                log_constant: weight.max(1e-300).ln() + 0.5 * log_det
                    - 0.5 * d as f64 * (2.0 * std::f64::consts::PI).ln(),
                precision,
            });
        }
        Ok(Self { units })
    }

    /// ln (weight · density) of `x` under unit `k`.
    pub fn log_joint(&self, k: usize, x: &[f32]) -> f64 {
        let u = &self.units[k];
        let d = u.mean.len();
        let mut q = 0.0;
        for (i, (&xi, &mi)) in x.iter().zip(&u.mean).enumerate().take(d) {
            let di = f64::from(xi) - mi;
            let row = &u.precision[i * d..(i + 1) * d];
            for ((&xj, &mj), &p) in x.iter().zip(&u.mean).zip(row) {
                q += di * p * (f64::from(xj) - mj);
            }
        }
        u.log_constant - 0.5 * q
    }

    /// The most probable unit of `x` and ln p(x) under the mixture.
    pub fn classify(&self, x: &[f32]) -> (usize, f64) {
        let mut best = (0, f64::NEG_INFINITY);
        let mut max = f64::NEG_INFINITY;
        let mut lj = [0.0f64; MAX_UNITS];
        for (k, slot) in lj.iter_mut().enumerate().take(self.units.len()) {
            let v = self.log_joint(k, x);
            *slot = v;
            if v > best.1 {
                best = (k, v);
            }
            max = max.max(v);
        }
        let sum: f64 = lj[..self.units.len()].iter().map(|v| (v - max).exp()).sum();
        (best.0, max + sum.ln())
    }

    /// Bayesian information criterion on `x` (n × d).
    pub fn bic(&self, x: &[Vec<f32>]) -> f64 {
        let d = self.dims() as f64;
        let k = self.units.len() as f64;
        let ll: f64 = x.iter().map(|v| self.classify(v).1).sum();
        let params = k * (d + d * (d + 1.0) / 2.0) + k - 1.0;
        -2.0 * ll + params * (x.len() as f64).ln()
    }

    pub fn validate(&self, dims: usize) -> Result<(), String> {
        if self.units.is_empty() || self.units.len() > MAX_UNITS {
            return Err(format!("{} units (1 to {MAX_UNITS})", self.units.len()));
        }
        for (k, u) in self.units.iter().enumerate() {
            if u.mean.len() != dims || u.precision.len() != dims * dims {
                return Err(format!(
                    "unit {k} needs {dims} means and {dims}² precisions"
                ));
            }
            if !u
                .mean
                .iter()
                .chain(&u.precision)
                .chain([&u.weight, &u.log_constant])
                .all(|v| v.is_finite())
            {
                return Err(format!("unit {k} has a non-finite value"));
            }
            if cholesky_log_det(&u.precision, dims).is_none() {
                return Err(format!("unit {k}'s precision is not positive definite"));
            }
        }
        Ok(())
    }
}

/// One candidate of the model selection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    pub units: usize,
    pub bic: f64,
}

/// Fits mixtures of 1..=`max_units` components on `features` (at most
/// `max_points` of them, evenly spaced, are used) and keeps the lowest BIC.
pub fn fit_units(
    features: &[Vec<f32>],
    max_units: usize,
    max_points: usize,
) -> Result<(UnitModel, Vec<Candidate>), SortError> {
    let d = features.first().map_or(0, Vec::len);
    if d == 0 || features.len() < 20 {
        return Err(SortError::data(format!(
            "{} spikes are too few to find units",
            features.len()
        )));
    }
    let step = features.len().div_ceil(max_points.max(1)).max(1);
    let used: Vec<&Vec<f32>> = features.iter().step_by(step).collect();
    let data = Array2::from_shape_fn((used.len(), d), |(i, j)| f64::from(used[i][j]));
    let dataset = DatasetBase::from(data);
    let max_units = max_units.clamp(1, MAX_UNITS).min(used.len() / 10).max(1);
    let scored: Vec<Vec<f32>> = used.iter().map(|v| (*v).clone()).collect();
    let mut best: Option<(UnitModel, f64)> = None;
    let mut candidates = Vec::new();
    for k in 1..=max_units {
        // linfa's default generator has a fixed seed: the same spikes give the same units.
        let fit = GaussianMixtureModel::params(k)
            .n_runs(3)
            .tolerance(1e-4)
            .max_n_iterations(300)
            .reg_covariance(1e-3)
            .fit(&dataset);
        let Ok(g) = fit else { continue };
        let Ok(model) = UnitModel::from_gmm(&g) else {
            continue;
        };
        let bic = model.bic(&scored);
        if !bic.is_finite() {
            continue;
        }
        candidates.push(Candidate { units: k, bic });
        if best.as_ref().is_none_or(|(_, b)| bic < *b) {
            best = Some((model, bic));
        }
    }
    best.map(|(m, _)| (m, candidates))
        .ok_or_else(|| SortError::data("no Gaussian mixture could be fitted to the spikes"))
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn blobs(centres: &[[f32; 2]], n: usize, sd: f32, seed: u64) -> (Vec<Vec<f32>>, Vec<usize>) {
        let mut rng = rand::rngs::SmallRng::seed_from_u64(seed);
        let mut x = Vec::new();
        let mut y = Vec::new();
        for i in 0..n {
            let c = i % centres.len();
            let g = |rng: &mut rand::rngs::SmallRng| {
                (0..12).map(|_| rng.random::<f32>()).sum::<f32>() - 6.0
            };
            x.push(vec![
                centres[c][0] + sd * g(&mut rng),
                centres[c][1] + sd * g(&mut rng),
            ]);
            y.push(c);
        }
        (x, y)
    }

    #[test]
    fn bic_picks_the_number_of_units_and_classify_recovers_them() {
        let centres = [[0.0, 0.0], [6.0, 0.0], [0.0, 6.0], [6.0, 6.0]];
        let (x, y) = blobs(&centres, 2000, 0.7, 1);
        let (model, cands) = fit_units(&x, 8, 4000).unwrap();
        assert_eq!(model.units.len(), 4, "{cands:?}");
        // Units are a relabelling of the blobs: each blob maps to one unit.
        let mut map = [usize::MAX; 4];
        let mut wrong = 0;
        for (v, &c) in x.iter().zip(&y) {
            let (u, _) = model.classify(v);
            if map[c] == usize::MAX {
                map[c] = u;
            }
            wrong += usize::from(map[c] != u);
        }
        assert!(wrong < 10, "{wrong} misassigned");
        let (one, _) = fit_units(&blobs(&[[0.0, 0.0]], 1000, 1.0, 2).0, 6, 4000).unwrap();
        assert!(
            one.units.len() <= 2,
            "{} units for one blob",
            one.units.len()
        );
    }

    #[test]
    fn pca_finds_the_direction_of_variance() {
        // Snippets a·s1 + b·s2 + small noise: two components explain nearly all.
        let len = 8;
        let s1: Vec<f32> = (0..len).map(|i| (i as f32 * 0.7).sin()).collect();
        let s2: Vec<f32> = (0..len).map(|i| if i == 3 { 1.0 } else { 0.0 }).collect();
        let mut rng = rand::rngs::SmallRng::seed_from_u64(3);
        let mut flat = Vec::new();
        for _ in 0..500 {
            let a: f32 = rng.random::<f32>() * 4.0 - 2.0;
            let b: f32 = rng.random::<f32>() * 2.0 - 1.0;
            for i in 0..len {
                flat.push(a * s1[i] + b * s2[i] + 0.01 * (rng.random::<f32>() - 0.5));
            }
        }
        let p = Projection::fit(&flat, len, 3).unwrap();
        assert!(p.explained[0] + p.explained[1] > 0.99, "{:?}", p.explained);
        assert!(p.explained[2] < 0.01);
        p.validate(len).unwrap();
        let mut f = [0.0f32; 3];
        p.project(&flat[..len], &mut f);
        assert!(f.iter().all(|v| v.is_finite()));
    }
}
