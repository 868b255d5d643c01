//! The per-window and per-sample paths allocate nothing: a counting global
//! allocator watches `Sorter::classify` for both model kinds, and the virtual
//! preparation's `VirtualPreparation::next_sample` (hybrot-algo) that a card calls
//! at every tick.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use hybrot_sorting::model::{
    Dense, ModelFile, SorterParams, TrainingInfo, FORMAT, HAND_FEATURES, LOG_FEATURES, VERSION,
};
use hybrot_sorting::pipeline::pipeline_signature;
use hybrot_sorting::Sorter;

use hybrot_preparation::pyloric_model::{PreparationParams, VirtualPreparation};
use hybrot_preparation::TruthRecord;

struct Counting;

thread_local! {
    // Const-initialised: reading it never allocates.
    static WATCHING: Cell<bool> = const { Cell::new(false) };
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if WATCHING.with(Cell::get) {
            ALLOCATIONS.with(|a| a.set(a.get() + 1));
        }
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `alloc` above, i.e. from the system allocator.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if WATCHING.with(Cell::get) {
            ALLOCATIONS.with(|a| a.set(a.get() + 1));
        }
        // SAFETY: as for `alloc` and `dealloc`.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations_during(f: impl FnOnce()) -> usize {
    ALLOCATIONS.with(|a| a.set(0));
    WATCHING.with(|w| w.set(true));
    f();
    WATCHING.with(|w| w.set(false));
    ALLOCATIONS.with(Cell::get)
}

fn model(sorter: SorterParams) -> ModelFile {
    ModelFile {
        format: FORMAT.into(),
        version: VERSION,
        pipeline: pipeline_signature(&hybrot_config::Settings::default()),
        classes: vec!["noise".into(), "LP".into(), "PY".into(), "PD".into()],
        sorter,
        training: TrainingInfo {
            recording: "-".into(),
            labels: "none".into(),
            windows: 0,
            class_windows: vec![0; 4],
            mapping_confidence: 1.0,
            mapping_notes: vec![],
            neuron_confidence: vec![],
            mapping_overrides: vec![],
            hybrot_version: "test".into(),
        },
    }
}

fn dense(inputs: usize, outputs: usize) -> Dense {
    Dense {
        inputs,
        outputs,
        weights: (0..inputs * outputs)
            .map(|i| ((i * 7919) % 101) as f32 / 101.0 - 0.5)
            .collect(),
        bias: vec![0.01; outputs],
    }
}

fn windows() -> Vec<Vec<f32>> {
    (0..50)
        .map(|k| {
            (0..200)
                .map(|i| (((i * 31 + k * 17) % 23) as f32 - 11.0) * 0.1 * (k % 5) as f32)
                .collect()
        })
        .collect()
}

#[test]
fn classify_allocates_nothing() {
    let centroids = |d: usize| (0..4).map(|c| vec![c as f32; d]).collect();
    let models = [
        model(SorterParams::Kmeans {
            features: LOG_FEATURES.iter().map(|s| s.to_string()).collect(),
            feature_mean: vec![3.0, 0.5],
            feature_scale: vec![1.0, 0.8],
            centroids: centroids(2),
        }),
        model(SorterParams::Kmeans {
            features: HAND_FEATURES.iter().map(|s| s.to_string()).collect(),
            feature_mean: vec![20.0, 1.0, 100.0],
            feature_scale: vec![10.0, 1.0, 0.2],
            centroids: centroids(3),
        }),
        model(SorterParams::Mlp {
            leaky_relu_slope: 0.3,
            encoder: dense(200, 32),
            hidden: dense(32, 32),
            output: dense(32, 4),
        }),
    ];
    let windows = windows();
    for m in &models {
        let mut sorter = Sorter::from_model(m).unwrap();
        // Warm up outside the watch (nothing should be lazy, but be fair).
        sorter.classify(&windows[0]).unwrap();
        let mut seen = [0usize; 4];
        let n = allocations_during(|| {
            for w in &windows {
                let l = sorter.classify(w).unwrap();
                seen[l.as_u8() as usize] += 1;
            }
        });
        assert_eq!(n, 0, "{} allocated {n} times in 50 windows", m.kind());
        // The watch saw real work: every window got a label.
        assert_eq!(seen.iter().sum::<usize>(), 50);
    }
    // The watch itself works.
    assert!(allocations_during(|| drop(std::hint::black_box(vec![1u8; 64]))) >= 1);
}

#[test]
fn the_virtual_preparation_allocates_nothing_per_sample() {
    use hybrot_preparation::pyloric_model::ChannelSignal;
    let copies = PreparationParams {
        py_copies: 4,
        ..PreparationParams::default()
    };
    // config/testbeds/realistic.toml's bed: independent PY cells, three channels,
    // delay lines, drift and mains.
    let realistic = PreparationParams {
        channel_signals: vec![
            ChannelSignal::Lvn,
            ChannelSignal::Pdn,
            ChannelSignal::PdIntracellular,
        ],
        py_cells: 5,
        lp_lvn_delay_ms: 2.0,
        py_lvn_delay_ms: 3.0,
        pd_lvn_delay_ms: 2.5,
        pd_pdn_delay_ms: 1.5,
        amplitude_drift: 0.2,
        noise_drift: 0.2,
        mains_v: 0.01,
        ..PreparationParams::default()
    };
    for params in [copies, realistic] {
        let mut prep = VirtualPreparation::new(params).expect("defaults validate");
        let mut out = [0.0f32; 3];
        let (mut spikes, mut bursts) = (0usize, 0usize);
        let mut count = |t: TruthRecord| match t {
            TruthRecord::Spike { .. } => spikes += 1,
            TruthRecord::Burst { .. } => bursts += 1,
        };
        // 5 s: about four cycles (network steps, noise, the nerve with PY copies or
        // cells, truth spikes and bursts), with a current step in and out.
        let allocations = allocations_during(|| {
            for i in 0..50_000u64 {
                let current = if (20_000..25_000).contains(&i) {
                    -0.01
                } else {
                    0.0
                };
                prep.next_sample(current, &mut out, &mut count);
            }
        });
        assert_eq!(allocations, 0);
        assert!(
            spikes > 100 && bursts >= 9,
            "{spikes} spikes, {bursts} bursts"
        );
    }
}

#[test]
fn the_calibrated_threshold_classifier_allocates_nothing_per_sample() {
    use hybrot_algo::threshold_calibration::{CalibratedThreshold, CalibrationSettings, Level};
    use hybrot_algo::Label;
    let mut c = CalibratedThreshold::new(CalibrationSettings {
        threshold_lp: Level::Auto,
        threshold_pd: Level::Auto,
        lp_resistance: 400,
        span_samples: 20_000,
        sample_rate_hz: 10_000.0,
    })
    .expect("valid settings");
    // 3 s: the 2 s calibration span (filled, then split, at its last sample) and
    // 1 s of classification. Spikes of two sizes on the nerve, a square slow wave
    // on the intracellular.
    let mut labels = [0usize; 4];
    let allocations = allocations_during(|| {
        for i in 0..30_000u32 {
            let noise = ((i.wrapping_mul(2_654_435_761) >> 16) % 1000) as f32 / 1000.0 - 0.5;
            let e = match i % 200 {
                0 if i % 400 == 0 => 4.0,
                0 => 1.5,
                _ => 0.2 * noise,
            };
            let intra = if i % 5_000 < 1_000 { 3.0 } else { -0.7 } + 0.1 * noise;
            labels[usize::from(c.classify(e, intra).as_u8())] += 1;
        }
    });
    assert_eq!(allocations, 0);
    let cal = c.calibration().expect("calibrated after 2 s");
    assert!(
        cal.params.threshold_lp > 1.5 && cal.params.threshold_lp < 4.0,
        "{cal}"
    );
    assert!(
        labels[usize::from(Label::Noise.as_u8())] >= 20_000,
        "{labels:?}"
    );
    assert!(labels[usize::from(Label::Lp.as_u8())] > 0, "{labels:?}");
}

/// The spike sorter's per-sample path: detection, the noise estimate's
/// median (every second), projection, the mixture, the masks and the clock.
#[test]
fn spike_sorter_push_allocates_nothing() {
    use hybrot_algo::ElectrodeRole;
    use hybrot_preparation::synthetic::{PyloricGenerator, SyntheticParams};
    use hybrot_sorting::spikes::{train_spikes, SpikeSorter, SpikeTrainOptions};
    let record = |seed| {
        PyloricGenerator::new(SyntheticParams {
            seed,
            ..SyntheticParams::default()
        })
        .unwrap()
        .record(300_000)
    };
    let r = record(1);
    let idx: Vec<u64> = (0..r.extracellular.len() as u64).collect();
    let z = vec![r.extracellular.clone(), r.intracellular.clone()];
    let names = vec!["extracellular".to_string(), "intracellular".to_string()];
    let t = train_spikes(
        &z,
        &idx,
        &[ElectrodeRole::Lvn, ElectrodeRole::PdIntracellular],
        &names,
        &SpikeTrainOptions::for_rate(10_000.0),
    )
    .unwrap();
    let mut live = SpikeSorter::new(&t.params, t.classes.clone()).unwrap();
    let r2 = record(2);
    let mut spikes = 0usize;
    let mut neurons = 0usize;
    let n = allocations_during(|| {
        let mut v = [0.0f32; 2];
        for i in 0..r2.extracellular.len() {
            v[0] = r2.extracellular[i];
            v[1] = r2.intracellular[i];
            live.push(i as u64, &v, |s| {
                spikes += 1;
                neurons += usize::from(s.label != hybrot_algo::Label::Noise);
            });
        }
    });
    assert_eq!(n, 0, "{n} allocations in 30 s of samples");
    // The watched path did classify spikes into neurons.
    assert!(
        spikes > 500 && neurons > 300,
        "{spikes} spikes, {neurons} of neurons"
    );
}
