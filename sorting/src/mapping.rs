//! Which cluster is which neuron.
//!
//! Without labels ([`map_unsupervised`]) the only electrode is extracellular, so the
//! mapping uses what the pyloric rhythm itself guarantees:
//! 1. the k − 3 clusters with the smallest mean window maximum are noise;
//! 2. the other three clusters' windows are grouped into bursts, and the burst-to-burst
//!    transitions fix the cyclic order: LP → PY → PD → LP is the only order the
//!    circuit produces, so of the two cyclic orders the one most transitions follow
//!    wins (its share of transitions is the *order consistency*);
//! 3. the order leaves three rotations; two cues pick one: LP's units are the largest
//!    on the lateral ventricular nerve (amplitude), and the longest silence of the
//!    cycle precedes LP (PD's end to LP's post-inhibitory rebound).
//!
//! The confidence is the order consistency times the share of the two rotation cues
//! that agree with the chosen rotation (so 0.5 × consistency when they disagree; the
//! amplitude cue then decides).
//!
//! With labels ([`map_by_vote`]) each cluster takes its windows' majority label.

use hybrot_algo::Label;

use crate::SortError;

/// A cluster → neuron map and how sure it is.
#[derive(Debug, Clone, PartialEq)]
pub struct Mapping {
    /// Neuron of each cluster.
    pub labels: Vec<Label>,
    /// In [0, 1].
    pub confidence: f64,
    /// What was seen, for the user.
    pub notes: Vec<String>,
}

/// Burst grouping: a burst ends when its cluster has been absent this long.
const BURST_GAP_S: f64 = 0.06;
/// Runs with fewer windows than this are strays, not bursts.
const MIN_BURST_WINDOWS: usize = 3;

#[derive(Debug, Clone, Copy)]
struct Burst {
    cluster: usize,
    first: u64,
    last: u64,
}

/// Groups the neuron clusters' windows into bursts (see the module docs).
fn bursts(peaks: &[u64], clusters: &[usize], is_noise: &[bool], gap: u64) -> Vec<Burst> {
    let mut out: Vec<Burst> = Vec::new();
    let mut current: Option<(Burst, usize)> = None;
    let close = |b: Burst, n: usize, out: &mut Vec<Burst>| {
        if n >= MIN_BURST_WINDOWS {
            match out.last_mut() {
                // A stray between two runs of one cluster does not split its burst.
                Some(prev) if prev.cluster == b.cluster => prev.last = b.last,
                _ => out.push(b),
            }
        }
    };
    for (&peak, &c) in peaks.iter().zip(clusters) {
        if is_noise[c] {
            continue;
        }
        current = match current {
            Some((mut b, n)) if b.cluster == c && peak.saturating_sub(b.last) <= gap => {
                b.last = peak;
                Some((b, n + 1))
            }
            Some((b, n)) => {
                close(b, n, &mut out);
                Some((
                    Burst {
                        cluster: c,
                        first: peak,
                        last: peak,
                    },
                    1,
                ))
            }
            None => Some((
                Burst {
                    cluster: c,
                    first: peak,
                    last: peak,
                },
                1,
            )),
        };
    }
    if let Some((b, n)) = current {
        close(b, n, &mut out);
    }
    out
}

/// The upper median (0 for none).
pub(crate) fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Maps clusters to neurons from the windows alone. `peaks` are the windows' peak
/// samples in time order, `clusters` their clusters (< `amplitudes.len()`), and
/// `amplitudes` each cluster's mean window maximum.
pub fn map_unsupervised(
    peaks: &[u64],
    clusters: &[usize],
    amplitudes: &[f32],
    sample_rate_hz: f64,
) -> Result<Mapping, SortError> {
    let k = amplitudes.len();
    if k < 4 {
        return Err(SortError::Mapping(format!(
            "{k} clusters cannot hold LP, PY, PD and noise (need k ≥ 4)"
        )));
    }
    if peaks.len() != clusters.len() || clusters.iter().any(|&c| c >= k) {
        return Err(SortError::Mapping("clusters and windows disagree".into()));
    }
    let mut by_amplitude: Vec<usize> = (0..k).collect();
    by_amplitude.sort_by(|&a, &b| amplitudes[a].total_cmp(&amplitudes[b]));
    let mut is_noise = vec![false; k];
    for &c in &by_amplitude[..k - 3] {
        is_noise[c] = true;
    }
    let neurons: Vec<usize> = by_amplitude[k - 3..].to_vec();
    let gap = (BURST_GAP_S * sample_rate_hz) as u64;
    let bursts = bursts(peaks, clusters, &is_noise, gap);
    if bursts.len() < 6 {
        return Err(SortError::Mapping(format!(
            "only {} bursts found; at least two whole cycles are needed",
            bursts.len()
        )));
    }
    let slot = |c: usize| neurons.iter().position(|&n| n == c).unwrap_or(0);
    let mut transitions = [[0usize; 3]; 3];
    let mut gaps_before: [Vec<f64>; 3] = Default::default();
    for pair in bursts.windows(2) {
        let (a, b) = (slot(pair[0].cluster), slot(pair[1].cluster));
        transitions[a][b] += 1;
        gaps_before[b].push(pair[1].first.saturating_sub(pair[0].last) as f64 / sample_rate_hz);
    }
    let total: usize = transitions.iter().flatten().sum();
    // Cyclic order (s0 → s1 → s2 → s0) in neuron-slot terms, and its reverse.
    let follows =
        |o: [usize; 3]| transitions[o[0]][o[1]] + transitions[o[1]][o[2]] + transitions[o[2]][o[0]];
    let (order, forward) = [[0, 1, 2], [0, 2, 1]]
        .into_iter()
        .map(|o| (o, follows(o)))
        .max_by_key(|&(_, f)| f)
        .unwrap_or(([0, 1, 2], 0));
    let consistency = forward as f64 / total.max(1) as f64;
    // The LP candidates: the largest cluster, and the one after the longest silence.
    let loudest = 2; // `neurons` is in increasing amplitude.
    let median_gap: Vec<f64> = gaps_before.iter().map(|g| median(g.clone())).collect();
    let quietest_before = (0..3)
        .max_by(|&a, &b| median_gap[a].total_cmp(&median_gap[b]))
        .unwrap_or(loudest);
    let lp = loudest;
    let agree = if quietest_before == lp { 1.0 } else { 0.5 };
    // Rotate the cyclic order so that LP comes first.
    let at = order.iter().position(|&s| s == lp).unwrap_or(0);
    let (py, pd) = (order[(at + 1) % 3], order[(at + 2) % 3]);
    let mut labels = vec![Label::Noise; k];
    labels[neurons[lp]] = Label::Lp;
    labels[neurons[py]] = Label::Py;
    labels[neurons[pd]] = Label::Pd;
    let mut notes = vec![
        format!(
            "{} bursts; {forward} of {total} burst-to-burst transitions follow LP → PY → PD ({:.1} %)",
            bursts.len(),
            100.0 * consistency
        ),
        format!(
            "mean window maximum (z): LP {:.2}, PY {:.2}, PD {:.2}",
            amplitudes[neurons[lp]], amplitudes[neurons[py]], amplitudes[neurons[pd]]
        ),
        format!(
            "median silence before the burst: LP {:.0} ms, PY {:.0} ms, PD {:.0} ms",
            1e3 * median_gap[lp],
            1e3 * median_gap[py],
            1e3 * median_gap[pd]
        ),
    ];
    if quietest_before != lp {
        notes.push(format!(
            "the cues disagree: the longest silence precedes {}, the largest units are taken as LP",
            labels[neurons[quietest_before]]
        ));
    }
    Ok(Mapping {
        labels,
        confidence: consistency * agree,
        notes,
    })
}

/// Maps each cluster to the majority label of its windows; confidence is the share of
/// windows whose label equals their cluster's.
pub fn map_by_vote(clusters: &[usize], labels: &[Label], k: usize) -> Mapping {
    let mut counts = vec![[0usize; 4]; k];
    for (&c, &l) in clusters.iter().zip(labels) {
        if c < k {
            counts[c][l.as_u8() as usize] += 1;
        }
    }
    let mapped: Vec<Label> = counts
        .iter()
        .map(|row| {
            let best = (0..4).max_by_key(|&i| row[i]).unwrap_or(0);
            Label::from_u8(best as u8).unwrap_or(Label::Noise)
        })
        .collect();
    let agree: usize = counts
        .iter()
        .zip(&mapped)
        .map(|(row, l)| row[l.as_u8() as usize])
        .sum();
    let total = clusters.len().min(labels.len()).max(1);
    Mapping {
        notes: vec![format!(
            "{agree} of {total} training windows have their cluster's majority label"
        )],
        labels: mapped,
        confidence: agree as f64 / total as f64,
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    /// Windows of a triphasic rhythm: per 1 s cycle (10 kHz), bursts of `windows_each`
    /// windows 10 ms apart for the clusters in `order` starting at `starts` (ms), noise
    /// windows elsewhere.
    fn rhythm(
        order: [usize; 3],
        starts: [u64; 3],
        cycles: u64,
        noise: usize,
    ) -> (Vec<u64>, Vec<usize>) {
        let mut w: Vec<(u64, usize)> = Vec::new();
        for cycle in 0..cycles {
            let base = cycle * 10_000;
            for t in (0..10_000).step_by(100) {
                let ms = t / 10;
                let c = (0..3)
                    .find(|&i| ms >= starts[i] && ms < starts[i] + 150)
                    .map_or(noise, |i| order[i]);
                w.push((base + t, c));
            }
        }
        w.into_iter().unzip()
    }

    #[test]
    fn finds_the_neurons_from_order_silence_and_amplitude() {
        // Clusters: 0 noise, 1 PD, 2 LP, 3 PY; LP at 0 ms, PY at 330, PD at 600.
        let (peaks, clusters) = rhythm([2, 3, 1], [0, 330, 600], 12, 0);
        let amplitudes = [0.4, 2.0, 9.0, 1.1];
        let m = map_unsupervised(&peaks, &clusters, &amplitudes, 10_000.0).unwrap();
        assert_eq!(
            m.labels,
            vec![Label::Noise, Label::Pd, Label::Lp, Label::Py]
        );
        assert!(m.confidence > 0.99, "{m:?}");
    }

    #[test]
    fn the_order_not_the_amplitude_ranks_py_and_pd() {
        // PY louder than PD here: the order must still put PY after LP.
        let (peaks, clusters) = rhythm([2, 3, 1], [0, 330, 600], 12, 0);
        let amplitudes = [0.4, 1.1, 9.0, 2.0];
        let m = map_unsupervised(&peaks, &clusters, &amplitudes, 10_000.0).unwrap();
        assert_eq!(
            m.labels,
            vec![Label::Noise, Label::Pd, Label::Lp, Label::Py]
        );
    }

    #[test]
    fn disagreeing_cues_halve_the_confidence() {
        // Bursts 0–150, 500–650, 700–850 ms: the longest silence (350 ms) now precedes
        // PY, not LP (150 ms).
        let (peaks, clusters) = rhythm([2, 3, 1], [0, 500, 700], 12, 0);
        let amplitudes = [0.4, 2.0, 9.0, 1.1];
        let m = map_unsupervised(&peaks, &clusters, &amplitudes, 10_000.0).unwrap();
        assert_eq!(m.labels[2], Label::Lp);
        assert!(m.confidence < 0.51 && m.confidence > 0.45, "{m:?}");
        assert!(m.notes.iter().any(|n| n.contains("disagree")), "{m:?}");
    }

    #[test]
    fn strays_do_not_make_bursts() {
        let (peaks, mut clusters) = rhythm([2, 3, 1], [0, 330, 600], 12, 0);
        // A lone PD window inside every LP burst.
        for i in (5..clusters.len()).step_by(100) {
            clusters[i] = 1;
        }
        let amplitudes = [0.4, 2.0, 9.0, 1.1];
        let m = map_unsupervised(&peaks, &clusters, &amplitudes, 10_000.0).unwrap();
        assert_eq!(
            m.labels,
            vec![Label::Noise, Label::Pd, Label::Lp, Label::Py]
        );
        assert!(m.confidence > 0.99, "{m:?}");
    }

    #[test]
    fn refuses_too_few_clusters_or_cycles() {
        let (peaks, clusters) = rhythm([2, 3, 1], [0, 330, 600], 1, 0);
        assert!(map_unsupervised(&peaks, &clusters, &[0.4, 2.0, 9.0, 1.1], 10_000.0).is_err());
        assert!(map_unsupervised(&peaks, &clusters, &[0.4, 2.0, 9.0], 10_000.0).is_err());
    }

    #[test]
    fn vote_takes_the_majority() {
        let clusters = [0, 0, 0, 1, 1, 2];
        let labels = [
            Label::Lp,
            Label::Lp,
            Label::Py,
            Label::Pd,
            Label::Pd,
            Label::Noise,
        ];
        let m = map_by_vote(&clusters, &labels, 3);
        assert_eq!(m.labels, vec![Label::Lp, Label::Pd, Label::Noise]);
        assert!((m.confidence - 5.0 / 6.0).abs() < 1e-12);
    }
}
