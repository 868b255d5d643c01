//! The realistic bed's options (config/testbeds/realistic.toml): independent PY
//! cells, PD on the lvn and alone on a pdn, conduction delays, drift and mains.

use super::parameters::PY;
use super::preparation::{ChannelSignal, PreparationParams, VirtualPreparation, SPIKE_THRESHOLD_MV};
use crate::{Label, TruthRecord};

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
        nerve_gain: [0.004, 0.001, 0.0015],
        lvn_delay_ms: [2.0, 3.0, 2.5],
        pdn_delay_ms: 1.5,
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
        for k in 0..cells {
            let x = v(&prep, k);
            let [a, b] = last[k];
            if b > a && b > x && b > SPIKE_THRESHOLD_MV && i > 0 {
                r.py_cell_spikes[k].push(i - 1);
            }
            last[k] = [b, x];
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

#[test]
fn realistic_bed_statistics() {
    for seed in [1u64, 2] {
        let spread: f64 = std::env::var("SPREAD").ok().and_then(|x| x.parse().ok()).unwrap_or(0.15);
        let r = run(PreparationParams { seed, py_conductance_spread: spread, ..realistic() }, 30.0);
        let period = period_s(&r.truth);
        let py = bursts(&r.truth, Label::Py);
        let lp = bursts(&r.truth, Label::Lp);
        let pd = bursts(&r.truth, Label::Pd);
        let dur = |b: &[(u64, u64)]| {
            b.iter().map(|(a, z)| (z - a) as f64 / RATE).sum::<f64>() / b.len() as f64
        };
        let cycles = pd.len() as f64;
        let per_cell: Vec<f64> = r.py_cell_spikes.iter().map(|s| s.len() as f64 / cycles).collect();
        eprintln!(
            "seed {seed}: period {period:.3} s; bursts LP {} PY {} PD {}; duration/period LP {:.2} PY {:.2} PD {:.2}; PY spikes per cell per cycle {per_cell:.1?}",
            lp.len(), py.len(), pd.len(), dur(&lp) / period, dur(&py) / period, dur(&pd) / period
        );
    }
}
