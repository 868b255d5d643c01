//! The virtual preparation against what a crab's pyloric rhythm does and what the
//! published model gives (docs/virtual-preparation.md has the figures): the cyclic
//! order, the period, the dynamical invariants, the response to current, and the
//! signals a card delivers.

use super::preparation::{PreparationParams, VirtualPreparation};
use crate::TruthRecord;
use hybrot_algo::invariants::{cycles_in_order, cycles_of_bursts, interval_r2, BurstSpan};
use hybrot_algo::Label;

const RATE: f64 = 10_000.0;

struct Run {
    samples: Vec<[f32; 2]>,
    truth: Vec<TruthRecord>,
}

fn run(params: PreparationParams, seconds: f64, current: impl Fn(u64) -> f32, keep: bool) -> Run {
    let mut prep = VirtualPreparation::new(params).expect("valid parameters");
    let n = (seconds * RATE) as u64;
    let mut r = Run {
        samples: Vec::with_capacity(if keep { n as usize } else { 0 }),
        truth: Vec::new(),
    };
    let mut out = [0.0f32; 2];
    for i in 0..n {
        prep.next_sample(current(i), &mut out, &mut |t| r.truth.push(t));
        if keep {
            r.samples.push(out);
        }
    }
    r
}

fn bursts(truth: &[TruthRecord]) -> Vec<BurstSpan> {
    truth
        .iter()
        .filter_map(|t| match *t {
            TruthRecord::Burst {
                neuron,
                onset_sample,
                offset_sample,
            } => Some(BurstSpan {
                label: neuron,
                onset: onset_sample,
                offset: Some(offset_sample),
            }),
            TruthRecord::Spike { .. } => None,
        })
        .collect()
}

/// Mean PD onset-to-onset period (s) after `skip_s`, and the number of PD bursts.
fn pd_period(truth: &[TruthRecord], skip_s: f64) -> (Option<f64>, usize) {
    let mut onsets: Vec<u64> = bursts(truth)
        .iter()
        .filter(|b| b.label == Label::Pd && b.onset as f64 / RATE >= skip_s)
        .map(|b| b.onset)
        .collect();
    onsets.sort_unstable();
    let n = onsets.len();
    if n < 3 {
        return (None, n);
    }
    let span = (onsets[n - 1] - onsets[0]) as f64 / RATE;
    (Some(span / (n - 1) as f64), n)
}

#[test]
fn the_default_rhythm_is_pyloric_with_the_published_invariants() {
    let r = run(PreparationParams::default(), 300.0, |_| 0.0, false);
    let b = bursts(&r.truth);
    let onsets: Vec<(Label, u64)> = b.iter().map(|b| (b.label, b.onset)).collect();
    let (in_order, spans) = cycles_in_order(&onsets);
    let (cycles, dropped) = cycles_of_bursts(b, RATE);
    let period: Vec<f64> = cycles.iter().map(|c| c.period()).collect();
    let mean = period.iter().sum::<f64>() / period.len() as f64;
    let sd =
        (period.iter().map(|p| (p - mean).powi(2)).sum::<f64>() / (period.len() - 1) as f64).sqrt();
    let r2 = interval_r2(&cycles);
    eprintln!(
        "order {in_order}/{spans}; cycles {} (+{dropped} dropped); period {mean:.4} ± {sd:.4} s; {r2:?}",
        cycles.len()
    );
    assert!(cycles.len() >= 200, "{} cycles", cycles.len());
    assert!(
        in_order as f64 >= 0.99 * spans as f64,
        "{in_order} of {spans} in order"
    );
    assert!((0.5..=2.0).contains(&mean), "period {mean} s");
    assert!(sd > 0.0, "the noise current must make the period vary");
    let lp_pd = r2.lp_on_pd_on.expect("fit");
    let py_pd = r2.py_on_pd_on.expect("fit");
    let pd_burst = r2.pd_burst.expect("fit");
    assert!(lp_pd >= 0.9, "LP-on→PD-on R² {lp_pd}");
    assert!(py_pd >= 0.85, "PY-on→PD-on R² {py_pd}");
    assert!(pd_burst <= 0.2, "PD burst R² {pd_burst}");
}

#[test]
fn hyperpolarising_current_into_pd_lengthens_the_period() {
    let quiet = PreparationParams {
        noise_na: 0.0,
        ..PreparationParams::default()
    };
    let mut previous = 0.0;
    for na in [0.0f32, -0.004, -0.008] {
        let r = run(quiet.clone(), 40.0, |_| na, false);
        let (period, n) = pd_period(&r.truth, 5.0);
        let period = period.unwrap_or_else(|| panic!("{na} nA: only {n} PD bursts"));
        eprintln!("{na} nA: period {period:.4} s");
        assert!(
            period > previous + 0.005,
            "{na} nA: {period} s after {previous} s"
        );
        previous = period;
    }
    // Enough of it stops the pacemaker, as in the reference (−0.02 nA).
    let r = run(quiet, 20.0, |_| -0.05, false);
    let (_, n) = pd_period(&r.truth, 5.0);
    assert_eq!(n, 0, "PD must fall silent under -0.05 nA");
}

#[test]
fn a_seed_gives_the_same_recording_and_another_seed_a_different_one() {
    let a = run(PreparationParams::default(), 3.0, |_| 0.0, true);
    let b = run(PreparationParams::default(), 3.0, |_| 0.0, true);
    assert_eq!(a.samples, b.samples);
    assert_eq!(a.truth, b.truth);
    let other = PreparationParams {
        seed: 2,
        ..PreparationParams::default()
    };
    let c = run(other, 3.0, |_| 0.0, true);
    assert_ne!(a.samples, c.samples);
}

/// Nerve samples around each truth spike of `neuron`: the largest positive and
/// negative excursions within ±1 ms of the peak, medians over the spikes.
fn spike_size(r: &Run, neuron: Label) -> (f32, f32) {
    let mut up = Vec::new();
    let mut down = Vec::new();
    for t in &r.truth {
        if let TruthRecord::Spike { neuron: n, sample } = *t {
            if n != neuron || sample < 20 || sample as usize + 20 >= r.samples.len() {
                continue;
            }
            let w = &r.samples[sample as usize - 10..sample as usize + 10];
            up.push(w.iter().map(|s| s[0]).fold(f32::MIN, f32::max));
            down.push(w.iter().map(|s| s[0]).fold(f32::MAX, f32::min));
        }
    }
    let median = |mut v: Vec<f32>| {
        v.sort_by(f32::total_cmp);
        v[v.len() / 2]
    };
    (median(up), median(down))
}

#[test]
fn nerve_spikes_are_biphasic_and_lp_is_the_largest() {
    let params = PreparationParams {
        nerve_noise_v: 0.0,
        py_copies: 1,
        ..PreparationParams::default()
    };
    let r = run(params, 10.0, |_| 0.0, true);
    let sizes: Vec<(Label, (f32, f32))> = Label::NEURONS
        .iter()
        .map(|&l| (l, spike_size(&r, l)))
        .collect();
    eprintln!("nerve spike (max, min) V: {sizes:?}");
    for (l, (up, down)) in &sizes {
        assert!(
            *up > 0.05 && *down < -0.02,
            "{l}: ({up}, {down}) is not biphasic"
        );
    }
    let lp = sizes[0].1 .0;
    assert!(
        lp > sizes[1].1 .0 && lp > sizes[2].1 .0,
        "LP must be the largest: {sizes:?}"
    );
    // The intracellular channel is PD's membrane potential through the amplifier:
    // ×10, so the slow wave's trough near -65 mV reads about -0.65 V.
    let lowest = r.samples.iter().map(|s| s[1]).fold(f32::MAX, f32::min);
    let highest = r.samples.iter().map(|s| s[1]).fold(f32::MIN, f32::max);
    assert!((-0.9..-0.5).contains(&lowest), "{lowest}");
    assert!(highest > 0.0, "PD spikes overshoot 0 mV: {highest}");
}

#[test]
fn py_copies_add_py_spikes_to_the_nerve_without_adding_truth() {
    let one = PreparationParams {
        nerve_noise_v: 0.0,
        py_copies: 1,
        ..PreparationParams::default()
    };
    let three = PreparationParams {
        py_copies: 3,
        ..one.clone()
    };
    let a = run(one, 5.0, |_| 0.0, true);
    let b = run(three, 5.0, |_| 0.0, true);
    let bursts_only = |r: &Run| bursts(&r.truth);
    assert_eq!(
        bursts_only(&a),
        bursts_only(&b),
        "copies change the nerve, not the network"
    );
    let spikes = |r: &Run, l: Label| {
        r.truth
            .iter()
            .filter(|t| matches!(t, TruthRecord::Spike { neuron, .. } if *neuron == l))
            .count()
    };
    assert_eq!(spikes(&a, Label::Lp), spikes(&b, Label::Lp));
    assert_eq!(spikes(&a, Label::Pd), spikes(&b, Label::Pd));
    // Each copy reports every model PY spike (but those in its last few ms), a few ms late.
    let (py1, py3) = (spikes(&a, Label::Py), spikes(&b, Label::Py));
    assert!(py1 > 50, "{py1}");
    assert!(
        py3 >= 3 * py1 - 4 && py3 <= 3 * py1,
        "{py3} copy spikes for {py1}"
    );
    let energy = |r: &Run| {
        r.samples
            .iter()
            .map(|s| f64::from(s[0]).powi(2))
            .sum::<f64>()
    };
    assert!(
        energy(&b) > 1.1 * energy(&a),
        "{} vs {}",
        energy(&b),
        energy(&a)
    );
}

#[test]
fn current_reaches_the_neuron_the_settings_name() {
    let into_lp = PreparationParams {
        noise_na: 0.0,
        injection_target: Label::Lp,
        ..PreparationParams::default()
    };
    let r = run(into_lp, 20.0, |_| -1.0, false);
    let spikes = |l: Label| {
        r.truth
            .iter()
            .filter(|t| matches!(t, TruthRecord::Spike { neuron, sample } if *neuron == l && *sample > 50_000))
            .count()
    };
    assert_eq!(spikes(Label::Lp), 0, "LP held down");
    assert!(
        spikes(Label::Pd) > 50,
        "PD goes on bursting: {}",
        spikes(Label::Pd)
    );
}

#[test]
fn non_finite_current_counts_as_none() {
    let a = run(PreparationParams::default(), 2.0, |_| 0.0, true);
    let b = run(
        PreparationParams::default(),
        2.0,
        |i| if i % 2 == 0 { f32::NAN } else { 0.0 },
        true,
    );
    assert_eq!(a.samples, b.samples);
}

/// FNV-1a over the samples' bits and the truth records.
fn checksum(r: &Run) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |x: u64| {
        for b in x.to_le_bytes() {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    };
    for s in &r.samples {
        eat(u64::from(s[0].to_bits()));
        eat(u64::from(s[1].to_bits()));
    }
    for t in &r.truth {
        match *t {
            TruthRecord::Spike { neuron, sample } => {
                eat(neuron as u64);
                eat(sample);
            }
            TruthRecord::Burst {
                neuron,
                onset_sample,
                offset_sample,
            } => {
                eat(100 + neuron as u64);
                eat(onset_sample);
                eat(offset_sample);
            }
        }
    }
    h
}

/// The published two-channel preparation, sample for sample and record for record,
/// as it was before the realistic bed's options existed (every one off by default):
/// the checksum was taken on the code before them (commit cb0f66d).
#[test]
fn the_default_preparation_is_unchanged_sample_for_sample() {
    let params = PreparationParams {
        warm_up_s: 1.0,
        py_copies: 3,
        ..PreparationParams::default()
    };
    let r = run(
        params,
        3.0,
        |i| if i % 7000 < 700 { -0.005 } else { 0.0 },
        true,
    );
    let spikes = r
        .truth
        .iter()
        .filter(|t| matches!(t, TruthRecord::Spike { .. }))
        .count();
    let sum = checksum(&r);
    eprintln!("checksum {sum:#018x}, {spikes} truth spikes");
    assert!(spikes > 50, "{spikes}");
    assert_eq!(sum, PINNED_CHECKSUM, "{sum:#018x}");
}

const PINNED_CHECKSUM: u64 = 0x93bc_0a79_52d9_62c4;
