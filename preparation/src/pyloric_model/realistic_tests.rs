//! The realistic bed's options (config/testbeds/realistic.toml): independent PY
//! cells, PD on the lvn and alone on a pdn, conduction delays, drift and mains.

use super::parameters::PY;
use super::preparation::{
    ChannelSignal, PreparationParams, VirtualPreparation, SPIKE_THRESHOLD_MV,
};
use crate::TruthRecord;
use hybrot_algo::Label;

const RATE: f64 = 10_000.0;

/// The realistic bed's model settings (config/testbeds/realistic.toml's).
pub(super) fn realistic() -> PreparationParams {
    PreparationParams {
        channel_signals: vec![
            ChannelSignal::Lvn,
            ChannelSignal::Pdn,
            ChannelSignal::PdIntracellular,
        ],
        py_copies: 1,
        py_cells: 5,
        py_conductance_spread: 0.25,
        lp_nerve_gain: 0.004,
        py_nerve_gain: 0.001,
        pd_nerve_gain: 0.0015,
        lp_lvn_delay_ms: 2.0,
        py_lvn_delay_ms: 3.0,
        pd_lvn_delay_ms: 2.5,
        pd_pdn_delay_ms: 1.5,
        pdn_gain: 0.002,
        pdn_noise_v: 0.01,
        amplitude_drift: 0.2,
        noise_drift: 0.2,
        mains_v: 0.01,
        mains_hz: 50.0,
        ..PreparationParams::default()
    }
}

struct Run {
    samples: Vec<[f32; 3]>,
    truth: Vec<TruthRecord>,
    /// Peak samples of every PY cell's membrane spikes (the model PY first).
    py_cell_spikes: Vec<Vec<u64>>,
}

fn run(params: PreparationParams, seconds: f64) -> Run {
    let mut prep = VirtualPreparation::new(params).expect("valid parameters");
    let cells = 1 + prep.network().extra_py_cells();
    let n = (seconds * RATE) as u64;
    let mut r = Run {
        samples: Vec::with_capacity(n as usize),
        truth: Vec::new(),
        py_cell_spikes: vec![Vec::new(); cells],
    };
    let v = |p: &VirtualPreparation, k: usize| {
        if k == 0 {
            p.network().v_mv(PY)
        } else {
            p.network().extra_py_v_mv(k - 1).unwrap_or(f64::NAN)
        }
    };
    // Peaks at sample resolution: enough to tell the cells' trains apart.
    let mut last = [[f64::MIN; 2]; 8];
    let mut out = [0.0f32; 3];
    for i in 0..n {
        prep.next_sample(0.0, &mut out, &mut |t| r.truth.push(t));
        r.samples.push(out);
        for (k, previous) in last.iter_mut().enumerate().take(cells) {
            let x = v(&prep, k);
            let [a, b] = *previous;
            if b > a && b > x && b > SPIKE_THRESHOLD_MV && i > 0 {
                r.py_cell_spikes[k].push(i - 1);
            }
            *previous = [b, x];
        }
    }
    r
}

fn bursts(truth: &[TruthRecord], label: Label) -> Vec<(u64, u64)> {
    truth
        .iter()
        .filter_map(|t| match *t {
            TruthRecord::Burst {
                neuron,
                onset_sample,
                offset_sample,
            } if neuron == label => Some((onset_sample, offset_sample)),
            _ => None,
        })
        .collect()
}

fn spikes(truth: &[TruthRecord], label: Label) -> Vec<u64> {
    truth
        .iter()
        .filter_map(|t| match *t {
            TruthRecord::Spike { neuron, sample } if neuron == label => Some(sample),
            _ => None,
        })
        .collect()
}

/// Mean of the PD onset-to-onset periods (s).
fn period_s(truth: &[TruthRecord]) -> f64 {
    let pd = bursts(truth, Label::Pd);
    let n = pd.len();
    assert!(n >= 3, "{n} PD bursts");
    (pd[n - 1].0 - pd[0].0) as f64 / RATE / (n - 1) as f64
}

/// Spikes of each PY cell per PY burst (cells × bursts).
fn spikes_per_burst(r: &Run, py: &[(u64, u64)], lag: u64) -> Vec<Vec<usize>> {
    r.py_cell_spikes
        .iter()
        .map(|cell| {
            py.iter()
                .map(|&(a, z)| {
                    // Truth bursts are at the lvn, `lag` samples after the membrane.
                    let (a, z) = (a.saturating_sub(lag + 20), z.saturating_sub(lag) + 20);
                    cell.iter().filter(|&&s| s >= a && s <= z).count()
                })
                .collect()
        })
        .collect()
}

#[test]
fn the_realistic_bed_stays_triphasic_with_long_py_bursts_of_several_cells() {
    for seed in [1u64, 2] {
        let r = run(
            PreparationParams {
                seed,
                ..realistic()
            },
            30.0,
        );
        let period = period_s(&r.truth);
        let (lp, py, pd) = (
            bursts(&r.truth, Label::Lp),
            bursts(&r.truth, Label::Py),
            bursts(&r.truth, Label::Pd),
        );
        let mut onsets: Vec<(Label, u64)> = Vec::new();
        for (label, b) in [(Label::Lp, &lp), (Label::Py, &py), (Label::Pd, &pd)] {
            onsets.extend(b.iter().map(|&(a, _)| (label, a)));
        }
        let (in_order, spans) = hybrot_algo::invariants::cycles_in_order(&onsets);
        let duty = |b: &[(u64, u64)]| {
            b.iter().map(|(a, z)| (z - a) as f64 / RATE).sum::<f64>() / b.len() as f64 / period
        };
        let per_burst = spikes_per_burst(&r, &py, 30);
        let mean_per_cell: Vec<f64> = per_burst
            .iter()
            .map(|c| c.iter().sum::<usize>() as f64 / c.len() as f64)
            .collect();
        // Locking to the rhythm: vector strength of each neuron's spikes at their
        // phase in the PD-onset-to-onset cycle.
        let vector_strength = |label: Label| {
            let (mut c, mut si, mut n) = (0.0f64, 0.0f64, 0.0f64);
            for t in spikes(&r.truth, label) {
                let k = pd.partition_point(|&(a, _)| a <= t);
                if k == 0 || k == pd.len() {
                    continue;
                }
                let (a, b) = (pd[k - 1].0, pd[k].0);
                let phase = std::f64::consts::TAU * (t - a) as f64 / (b - a) as f64;
                c += phase.cos();
                si += phase.sin();
                n += 1.0;
            }
            (c * c + si * si).sqrt() / n
        };
        let (n_pd, n_py) = (
            spikes(&r.truth, Label::Pd).len() as f64,
            spikes(&r.truth, Label::Py).len() as f64,
        );
        // Median lvn peak (V) within ±1 ms of each truth spike (the truth is at the lvn).
        let lvn_peak = |label: Label| {
            let mut peaks: Vec<f32> = spikes(&r.truth, label)
                .into_iter()
                .filter(|&t| t >= 10 && (t as usize) + 10 < r.samples.len())
                .map(|t| {
                    r.samples[t as usize - 10..t as usize + 10]
                        .iter()
                        .map(|x| x[0])
                        .fold(f32::MIN, f32::max)
                })
                .collect();
            peaks.sort_by(f32::total_cmp);
            peaks[peaks.len() / 2]
        };
        eprintln!(
            "seed {seed}: median lvn peak LP {:.2} PY {:.2} PD {:.2} V",
            lvn_peak(Label::Lp),
            lvn_peak(Label::Py),
            lvn_peak(Label::Pd)
        );
        eprintln!(
            "seed {seed}: order {in_order}/{spans}; period {period:.3} s; duty LP {:.2} PY {:.2} PD {:.2}; \
             PY spikes per cell per burst {mean_per_cell:.1?}; PD share of small-unit (PY+PD) lvn spikes {:.2}; \
             vector strength LP {:.2} PY {:.2} PD {:.2}",
            duty(&lp),
            duty(&py),
            duty(&pd),
            n_pd / (n_pd + n_py),
            vector_strength(Label::Lp),
            vector_strength(Label::Py),
            vector_strength(Label::Pd)
        );
        assert!(
            spans >= 18 && in_order == spans,
            "{in_order}/{spans} in order"
        );
        assert!((0.8..=1.6).contains(&period), "period {period} s");
        assert!(duty(&py) >= 0.3, "PY bursts {} of the cycle", duty(&py));
        assert!(duty(&py) > 1.5 * duty(&lp), "PY's burst is the long one");
        // Every cell fires in every PY burst: one population, not one cell.
        assert_eq!(per_burst.len(), 5);
        for (k, cell) in per_burst.iter().enumerate() {
            let silent = cell.iter().filter(|&&n| n == 0).count();
            assert!(silent <= 1, "cell {k} silent in {silent} PY bursts");
        }
    }
}

#[test]
fn py_cells_are_independent_not_delayed_copies() {
    let r = run(realistic(), 20.0);
    let py = bursts(&r.truth, Label::Py);
    let counts = spikes_per_burst(&r, &py, 30);
    for a in 0..counts.len() {
        for b in a + 1..counts.len() {
            // A delayed copy fires as many spikes as its original in every burst.
            // (Cells driven by the same synapses often match; not in every burst.)
            let differing = counts[a]
                .iter()
                .zip(&counts[b])
                .filter(|(x, y)| x != y)
                .count();
            assert!(
                differing >= 1,
                "cells {a} and {b}: the same spike count in every one of {} bursts",
                counts[a].len()
            );
            // Nor at a fixed lag: the lag from each spike of a to the nearest of b
            // spreads out; a copy's would sit in one 0.5 ms bin.
            let (sa, sb) = (&r.py_cell_spikes[a], &r.py_cell_spikes[b]);
            let mut bins = std::collections::HashMap::new();
            for &s in sa {
                let i = sb.partition_point(|&x| x < s);
                let nearest = [i.checked_sub(1), Some(i)]
                    .into_iter()
                    .flatten()
                    .filter_map(|j| sb.get(j))
                    .map(|&x| x as i64 - s as i64)
                    .min_by_key(|d| d.abs());
                if let Some(d) = nearest {
                    *bins.entry(d.div_euclid(5)).or_insert(0usize) += 1;
                }
            }
            let top = bins.values().copied().max().unwrap_or(0);
            assert!(
                top * 4 < sa.len(),
                "cells {a} and {b}: {top} of {} spikes at one lag",
                sa.len()
            );
        }
    }
}

/// Robust σ (median absolute deviation) of `x`.
fn robust_sd(x: &mut [f32]) -> f32 {
    x.sort_by(f32::total_cmp);
    let m = x[x.len() / 2];
    let mut d: Vec<f32> = x.iter().map(|v| (v - m).abs()).collect();
    d.sort_by(f32::total_cmp);
    1.4826 * d[d.len() / 2]
}

#[test]
fn the_pdn_sees_pd_alone_and_pd_is_on_the_lvn_too() {
    // No mains or drift: the pdn is PD's spikes and white noise.
    let params = PreparationParams {
        amplitude_drift: 0.0,
        noise_drift: 0.0,
        mains_v: 0.0,
        ..realistic()
    };
    let r = run(params.clone(), 20.0);
    let pd = bursts(&r.truth, Label::Pd);
    let margin = 300; // 30 ms: delays and the first and last spike's width
    let in_pd_burst = |i: u64| pd.iter().any(|&(a, z)| i + margin >= a && i <= z + margin);
    // Up to the last burst the truth has closed (one still going is not reported).
    let end = pd.last().map_or(0, |&(_, z)| z);
    let mut outside: Vec<f32> = (0..end)
        .filter(|&i| !in_pd_burst(i))
        .map(|i| r.samples[i as usize][1])
        .collect();
    let n_outside = outside.len();
    assert!(n_outside > 50_000, "{n_outside} samples outside PD bursts");
    let largest = outside.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    let sd = robust_sd(&mut outside);
    // Outside PD's bursts the pdn is its noise alone: LP's and PY's spikes are not
    // on it (they are 0.5 to 1 V on the lvn, 50 to 100 σ here).
    assert!((sd - 0.01).abs() < 0.001, "pdn noise σ {sd}");
    assert!(
        largest < 6.0 * 0.01,
        "largest excursion {largest} V outside PD bursts"
    );
    // Each PD spike is on the pdn and on the lvn, well above the noise.
    let pd_spikes = spikes(&r.truth, Label::Pd);
    assert!(pd_spikes.len() > 50);
    let mut on_pdn = 0;
    let mut on_lvn = 0;
    for &s in &pd_spikes {
        let (a, z) = (
            s.saturating_sub(30) as usize,
            (s as usize + 30).min(r.samples.len()),
        );
        let span = |c: usize| {
            let w = r.samples[a..z].iter().map(|x| x[c]);
            w.clone().fold(f32::MIN, f32::max) - w.fold(f32::MAX, f32::min)
        };
        on_pdn += usize::from(span(1) > 10.0 * 0.01);
        on_lvn += usize::from(span(0) > 0.1);
    }
    assert!(
        on_pdn * 10 >= pd_spikes.len() * 9,
        "{on_pdn} of {} on the pdn",
        pd_spikes.len()
    );
    assert!(
        on_lvn * 10 >= pd_spikes.len() * 9,
        "{on_lvn} of {} on the lvn",
        pd_spikes.len()
    );
    // And the pdn does not depend on what the lvn shows.
    let lvn_silent = run(
        PreparationParams {
            lp_nerve_gain: 0.0,
            py_nerve_gain: 0.0,
            pd_nerve_gain: 0.0,
            ..params
        },
        2.0,
    );
    for (x, y) in r.samples.iter().zip(&lvn_silent.samples) {
        assert_eq!(x[1], y[1]);
        assert_eq!(x[2], y[2]);
    }
}

#[test]
fn conduction_delays_shift_the_nerve_signal_and_the_truth_by_their_length() {
    let base = PreparationParams {
        nerve_noise_v: 0.0,
        pdn_noise_v: 0.0,
        ..realistic()
    };
    let base = PreparationParams {
        lp_lvn_delay_ms: 0.0,
        py_lvn_delay_ms: 0.0,
        pd_lvn_delay_ms: 0.0,
        pd_pdn_delay_ms: 0.0,
        amplitude_drift: 0.0,
        mains_v: 0.0,
        ..base
    };
    let delayed = PreparationParams {
        lp_lvn_delay_ms: 3.0,
        py_lvn_delay_ms: 3.0,
        pd_lvn_delay_ms: 3.0,
        pd_pdn_delay_ms: 1.5,
        ..base.clone()
    };
    let (a, b) = (run(base, 3.0), run(delayed, 3.0));
    // The membranes are the same: the intracellular channel is unchanged.
    assert!(a.samples.iter().zip(&b.samples).all(|(x, y)| x[2] == y[2]));
    // 3 ms = 30 samples on the lvn, 1.5 ms = 15 on the pdn, exactly.
    for i in 30..a.samples.len() {
        assert_eq!(b.samples[i][0], a.samples[i - 30][0], "lvn at {i}");
        assert_eq!(b.samples[i][1], a.samples[i - 15][1], "pdn at {i}");
    }
    // Truth spikes are where they reach the lvn: 30 samples later.
    for label in [Label::Lp, Label::Py, Label::Pd] {
        let (sa, sb) = (spikes(&a.truth, label), spikes(&b.truth, label));
        assert!(sa.len() > 10, "{label:?}");
        let shifted: Vec<u64> = sa.iter().map(|s| s + 30).filter(|&s| s < 30_000).collect();
        assert_eq!(sb, shifted, "{label:?}");
    }
}

#[test]
fn mains_and_drift_as_the_synthetic_card_has_them() {
    let quiet = PreparationParams {
        lp_nerve_gain: 0.0,
        py_nerve_gain: 0.0,
        pd_nerve_gain: 0.0,
        nerve_noise_v: 0.0,
        pdn_gain: 0.0,
        pdn_noise_v: 0.0,
        amplitude_drift: 0.0,
        noise_drift: 0.0,
        mains_v: 0.02,
        warm_up_s: 0.5,
        ..realistic()
    };
    let r = run(quiet, 0.5);
    // mains_v · (sin φ + sin 3φ / 3): peak 0.943 · mains_v, period 200 samples.
    let peak = r.samples.iter().map(|s| s[0]).fold(0.0f32, f32::max);
    assert!((peak - 0.943 * 0.02).abs() < 0.0005, "{peak}");
    for i in 0..r.samples.len() - 200 {
        assert!((r.samples[i][0] - r.samples[i + 200][0]).abs() < 1e-4);
        assert_eq!(
            r.samples[i][0], r.samples[i][1],
            "the same mains on both nerves"
        );
    }
    // Drift: LP's lvn spike size wanders by about amplitude_drift over a minute.
    let lp_sizes = |amplitude_drift: f64| {
        let r = run(
            PreparationParams {
                lp_nerve_gain: 0.004,
                py_nerve_gain: 0.0,
                pd_nerve_gain: 0.0,
                nerve_noise_v: 0.0,
                mains_v: 0.0,
                amplitude_drift,
                ..realistic()
            },
            60.0,
        );
        let sizes: Vec<f64> = bursts(&r.truth, Label::Lp)
            .iter()
            .map(|&(a, z)| {
                let w = &r.samples[a as usize..(z as usize + 40).min(r.samples.len())];
                f64::from(w.iter().map(|s| s[0]).fold(f32::MIN, f32::max))
            })
            .collect();
        let mean = sizes.iter().sum::<f64>() / sizes.len() as f64;
        let sd =
            (sizes.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / sizes.len() as f64).sqrt();
        sd / mean
    };
    let (steady, drifting) = (lp_sizes(0.0), lp_sizes(0.2));
    eprintln!("LP burst peak relative sd: {steady:.3} without drift, {drifting:.3} with 0.2");
    assert!(steady < 0.05, "{steady}");
    assert!(drifting > 0.06 && drifting > 2.0 * steady, "{drifting}");
}
