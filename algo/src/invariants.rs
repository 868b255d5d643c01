//! The thesis's invariant controller and interval statistics.
//!
//! - [`InvariantController`] turns each [`Cycle`] of the pyloric rhythm into multiples
//!   for the robot's coupled oscillators: the first N cycles (10 in the thesis)
//!   calibrate the bases (mean frequency, mean LP-PD and PY-PD derived amplitudes),
//!   every later cycle gives its value divided by the base.
//! - [`LabelRotation`] is the thesis's "other intervals" control: the same events with
//!   the neuron labels rotated, so the tracked "invariants" are no longer invariants.
//! - [`interval_r2`] gives R² against the period of the LP-on→PD-on, PY-on→PD-on,
//!   LP-off→PD-on intervals and the LP / PD burst durations (Elices et al. 2019 style).

use std::f64::consts::PI;

use crate::intervals::{linear_fit, Cycle};
use crate::{AlgoError, Label};

/// The calibrated bases of the invariant controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bases {
    /// Mean of 1/period over the calibration cycles (Hz).
    pub frequency_hz: f64,
    /// Mean of (LP-PD interval)·π/period (rad); drives the hip amplitude.
    pub amplitude1: f64,
    /// Mean of (PY-PD interval)·π/(LP-PD interval) (rad); drives the knee amplitudes.
    pub amplitude2: f64,
}

/// What one post-calibration cycle asks of the oscillators.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Multiples {
    /// 1/(period·frequencyBase): scales every oscillator's frequency.
    pub frequency: f64,
    /// [a1/a1Base, a2/a2Base, a2/a2Base] for [hip, knee1, knee2].
    pub amplitude: [f64; 3],
}

/// Per-cycle quantities of the thesis controller, `None` when the cycle is unusable
/// (a non-finite or non-positive interval would poison the means or divide by zero).
fn cycle_quantities(cycle: &Cycle) -> Option<(f64, f64, f64)> {
    let (p, lp_pd, py_pd) = (cycle.period_s, cycle.lp_pd_s, cycle.py_pd_s);
    let ok = |v: f64| v.is_finite() && v > 0.0;
    if !(ok(p) && ok(lp_pd) && ok(py_pd)) {
        return None;
    }
    Some((1.0 / p, lp_pd * PI / p, py_pd * PI / lp_pd))
}

/// Running sums over the calibration cycles (no allocation: only the sums are
/// kept); what a restarted controller takes over, complete or not.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct InvariantCalibration {
    target: usize,
    count: usize,
    sum_frequency: f64,
    sum_a1: f64,
    sum_a2: f64,
}

impl InvariantCalibration {
    /// Calibration over `cycles` usable cycles; 0 is rejected (no base could be formed).
    pub fn new(cycles: usize) -> Result<Self, AlgoError> {
        if cycles == 0 {
            return Err(AlgoError::invalid("calibration_cycles", "0 must be ≥ 1"));
        }
        Ok(Self {
            target: cycles,
            count: 0,
            sum_frequency: 0.0,
            sum_a1: 0.0,
            sum_a2: 0.0,
        })
    }

    /// Adds one cycle if it is usable and calibration is not complete; returns whether
    /// it was taken.
    pub fn push(&mut self, cycle: &Cycle) -> bool {
        if self.is_complete() {
            return false;
        }
        let Some((f, a1, a2)) = cycle_quantities(cycle) else {
            return false;
        };
        self.count += 1;
        self.sum_frequency += f;
        self.sum_a1 += a1;
        self.sum_a2 += a2;
        true
    }

    /// Usable cycles taken so far.
    pub fn count(&self) -> usize {
        self.count
    }

    /// Whether the requested number of cycles has been taken.
    pub fn is_complete(&self) -> bool {
        self.count >= self.target
    }

    /// The bases once complete.
    pub fn bases(&self) -> Option<Bases> {
        if !self.is_complete() {
            return None;
        }
        let n = self.count as f64;
        Some(Bases {
            frequency_hz: self.sum_frequency / n,
            amplitude1: self.sum_a1 / n,
            amplitude2: self.sum_a2 / n,
        })
    }

    /// Sums a calibration could have reached: at least one cycle wanted, no more
    /// taken than wanted, every sum finite and ≥ 0, and > 0 once a cycle is in
    /// (each usable cycle adds a positive term).
    pub fn is_consistent(&self) -> bool {
        let sums = [self.sum_frequency, self.sum_a1, self.sum_a2];
        self.target > 0
            && self.count <= self.target
            && sums.iter().all(|v| v.is_finite() && *v >= 0.0)
            && (self.count == 0 || sums.iter().all(|v| *v > 0.0))
    }
}

/// The thesis controller: calibrate on the first N usable cycles, then one
/// [`Multiples`] per usable cycle.
#[derive(Debug, Clone, PartialEq)]
pub struct InvariantController {
    calibration: InvariantCalibration,
    bases: Option<Bases>,
}

impl InvariantController {
    /// `calibration_cycles` is 10 in the thesis; 0 is rejected.
    pub fn new(calibration_cycles: usize) -> Result<Self, AlgoError> {
        Ok(Self {
            calibration: InvariantCalibration::new(calibration_cycles)?,
            bases: None,
        })
    }

    /// Feeds one cycle. `None` while calibrating (the N-th calibration cycle included)
    /// and for unusable cycles (non-finite or non-positive intervals), which are
    /// ignored rather than counted.
    pub fn push(&mut self, cycle: &Cycle) -> Option<Multiples> {
        let Some(b) = self.bases else {
            self.calibration.push(cycle);
            self.bases = self.calibration.bases();
            return None;
        };
        let (f, a1, a2) = cycle_quantities(cycle)?;
        // 1/(period·frequencyBase) = f/frequencyBase; bases are > 0 because every
        // calibration term was > 0.
        let m2 = a2 / b.amplitude2;
        Some(Multiples {
            frequency: f / b.frequency_hz,
            amplitude: [a1 / b.amplitude1, m2, m2],
        })
    }

    pub fn is_calibrated(&self) -> bool {
        self.bases.is_some()
    }

    pub fn bases(&self) -> Option<Bases> {
        self.bases
    }

    /// The calibration progress (usable cycles taken so far).
    pub fn calibration(&self) -> &InvariantCalibration {
        &self.calibration
    }

    /// Takes over a calibration in progress (or complete) that
    /// [`InvariantController::calibration`] gave. False (nothing changed) when it
    /// is for another number of calibration cycles or holds impossible sums.
    pub fn restore_calibration(&mut self, calibration: &InvariantCalibration) -> bool {
        if calibration.target != self.calibration.target || !calibration.is_consistent() {
            return false;
        }
        self.calibration = calibration.clone();
        self.bases = self.calibration.bases();
        true
    }
}

/// The thesis's "other intervals" comparison: events are fed with their neuron labels
/// rotated, so a [`crate::CycleTracker`] measures intervals that are not invariants.
///
/// The one rotation type: the configuration's `label_rotation`, the wire value of
/// `rotation` fields (the discriminants) and the recordings' text ("none", "forward",
/// "backward") all convert here.
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum LabelRotation {
    /// Labels unchanged (the real invariants).
    #[default]
    None = 0,
    /// LP→PY, PY→PD, PD→LP.
    Forward = 1,
    /// LP→PD, PD→PY, PY→LP.
    Backward = 2,
}

impl std::fmt::Display for LabelRotation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl LabelRotation {
    /// Every rotation, in wire order.
    pub const ALL: [LabelRotation; 3] = [
        LabelRotation::None,
        LabelRotation::Forward,
        LabelRotation::Backward,
    ];

    /// The wire value.
    pub fn as_u8(self) -> u8 {
        self as u8
    }

    /// The rotation for a wire value, `None` for values other than 0..=2.
    pub fn from_u8(value: u8) -> Option<LabelRotation> {
        Self::ALL.into_iter().find(|r| r.as_u8() == value)
    }

    /// "none", "forward" or "backward": the name in configuration files and
    /// recordings.
    pub fn name(self) -> &'static str {
        match self {
            LabelRotation::None => "none",
            LabelRotation::Forward => "forward",
            LabelRotation::Backward => "backward",
        }
    }

    /// The rotation [`LabelRotation::name`] gives, or `None` (case-sensitive).
    pub fn from_name(name: &str) -> Option<LabelRotation> {
        Self::ALL.into_iter().find(|r| r.name() == name)
    }

    /// The label the event is fed as. Noise stays Noise.
    pub fn apply(self, label: Label) -> Label {
        match (self, label) {
            (_, Label::Noise) | (LabelRotation::None, _) => label,
            (LabelRotation::Forward, l) => l.next_in_sequence(),
            (LabelRotation::Backward, Label::Lp) => Label::Pd,
            (LabelRotation::Backward, Label::Pd) => Label::Py,
            (LabelRotation::Backward, Label::Py) => Label::Lp,
        }
    }
}

/// On/off times of the three neurons' bursts in one cycle (seconds). The period is
/// `next_lp_on − lp_on`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleBursts {
    pub lp_on: f64,
    pub lp_off: f64,
    pub py_on: f64,
    pub py_off: f64,
    pub pd_on: f64,
    pub pd_off: f64,
    pub next_lp_on: f64,
}

impl CycleBursts {
    pub fn period(&self) -> f64 {
        self.next_lp_on - self.lp_on
    }

    fn is_usable(&self) -> bool {
        let all = [
            self.lp_on,
            self.lp_off,
            self.py_on,
            self.py_off,
            self.pd_on,
            self.pd_off,
            self.next_lp_on,
        ];
        all.iter().all(|v| v.is_finite()) && self.period() > 0.0
    }
}

/// One burst (samples); the offset may be unknown.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BurstSpan {
    pub label: Label,
    pub onset: u64,
    pub offset: Option<u64>,
}

/// Cycles (seconds) from bursts, by the control stage's rule ([`CycleTracker`]: LP,
/// then the latest PY, then the latest PD, closed by the next LP); also the number of
/// complete cycles left out for lack of an offset. Allocates (analysis, not a
/// per-step path).
///
/// [`CycleTracker`]: crate::intervals::CycleTracker
pub fn cycles_of_bursts(mut bursts: Vec<BurstSpan>, rate: f64) -> (Vec<CycleBursts>, usize) {
    bursts.sort_by_key(|b| b.onset);
    let offsets: std::collections::HashMap<(Label, u64), Option<u64>> = bursts
        .iter()
        .map(|b| ((b.label, b.onset), b.offset))
        .collect();
    let Ok(mut tracker) = crate::intervals::CycleTracker::new(rate) else {
        return (Vec::new(), 0);
    };
    let s = |n: u64| n as f64 / rate;
    let (mut out, mut dropped) = (Vec::new(), 0);
    for b in &bursts {
        let Some(c) = tracker.push(b.label, b.onset) else {
            continue;
        };
        let off = |l, on| offsets.get(&(l, on)).copied().flatten();
        match (
            off(Label::Lp, c.lp_onset),
            off(Label::Py, c.py_onset),
            off(Label::Pd, c.pd_onset),
        ) {
            (Some(lp_off), Some(py_off), Some(pd_off)) => out.push(CycleBursts {
                lp_on: s(c.lp_onset),
                lp_off: s(lp_off),
                py_on: s(c.py_onset),
                py_off: s(py_off),
                pd_on: s(c.pd_onset),
                pd_off: s(pd_off),
                next_lp_on: s(c.next_lp_onset),
            }),
            _ => dropped += 1,
        }
    }
    (out, dropped)
}

/// How many cycles run in the pyloric order: of the spans from one LP onset to the
/// next, those whose bursts in between are exactly one PY then one PD. Returns
/// (in order, spans). Onsets need not be sorted.
pub fn cycles_in_order(onsets: &[(Label, u64)]) -> (usize, usize) {
    let mut sorted: Vec<(Label, u64)> = onsets
        .iter()
        .copied()
        .filter(|(l, _)| *l != Label::Noise)
        .collect();
    sorted.sort_by_key(|&(_, s)| s);
    let lp: Vec<usize> = sorted
        .iter()
        .enumerate()
        .filter(|(_, (l, _))| *l == Label::Lp)
        .map(|(i, _)| i)
        .collect();
    let in_order = lp
        .windows(2)
        .filter(|w| {
            let between: Vec<Label> = sorted[w[0] + 1..w[1]].iter().map(|&(l, _)| l).collect();
            between == [Label::Py, Label::Pd]
        })
        .count();
    (in_order, lp.len().saturating_sub(1))
}

/// R² of each interval against the period; `None` where [`linear_fit`] has no fit
/// (fewer than 2 usable cycles or a constant period).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IntervalR2 {
    /// PD on − LP on (invariant).
    pub lp_on_pd_on: Option<f64>,
    /// PD on − PY on (invariant).
    pub py_on_pd_on: Option<f64>,
    /// PD on − LP off.
    pub lp_off_pd_on: Option<f64>,
    /// LP off − LP on.
    pub lp_burst: Option<f64>,
    /// PD off − PD on.
    pub pd_burst: Option<f64>,
}

/// R² of the classic pyloric intervals against the period. Cycles with a non-finite
/// time or a non-positive period are left out. Allocates (analysis, not a per-step
/// path).
pub fn interval_r2(cycles: &[CycleBursts]) -> IntervalR2 {
    let usable: Vec<&CycleBursts> = cycles.iter().filter(|c| c.is_usable()).collect();
    let period: Vec<f64> = usable.iter().map(|c| c.period()).collect();
    let r2 = |f: &dyn Fn(&CycleBursts) -> f64| {
        let y: Vec<f64> = usable.iter().map(|c| f(c)).collect();
        linear_fit(&period, &y).map(|fit| fit.r_squared)
    };
    IntervalR2 {
        lp_on_pd_on: r2(&|c| c.pd_on - c.lp_on),
        py_on_pd_on: r2(&|c| c.pd_on - c.py_on),
        lp_off_pd_on: r2(&|c| c.pd_on - c.lp_off),
        lp_burst: r2(&|c| c.lp_off - c.lp_on),
        pd_burst: r2(&|c| c.pd_off - c.pd_on),
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::intervals::CycleTracker;

    #[test]
    fn rotation_wire_values_and_names_round_trip_and_nothing_else_parses() {
        for r in LabelRotation::ALL {
            assert_eq!(LabelRotation::from_u8(r.as_u8()), Some(r));
            assert_eq!(LabelRotation::from_name(r.name()), Some(r));
            assert_eq!(r.to_string(), r.name());
        }
        let names: Vec<_> = LabelRotation::ALL.iter().map(|r| r.name()).collect();
        assert_eq!(names, ["none", "forward", "backward"]);
        let wire: Vec<_> = LabelRotation::ALL.iter().map(|r| r.as_u8()).collect();
        assert_eq!(wire, [0, 1, 2]);
        for v in 3u8..=255 {
            assert_eq!(LabelRotation::from_u8(v), None);
        }
        for bad in ["", "None", "FORWARD", "back", "forward "] {
            assert_eq!(LabelRotation::from_name(bad), None, "{bad:?}");
        }
    }

    fn cycle(period: f64, lp_pd: f64, py_pd: f64) -> Cycle {
        Cycle {
            lp_onset: 0,
            py_onset: 0,
            pd_onset: 0,
            next_lp_onset: 0,
            period_s: period,
            lp_pd_s: lp_pd,
            py_pd_s: py_pd,
        }
    }

    #[test]
    fn cycles_out_of_order_are_counted_as_such() {
        let (l, y, d) = (Label::Lp, Label::Py, Label::Pd);
        // LP PY PD | LP PD PY | LP PY PY PD | LP PY PD | LP
        let onsets = [
            (l, 0),
            (y, 10),
            (d, 20),
            (l, 100),
            (d, 110),
            (y, 120),
            (l, 200),
            (y, 210),
            (y, 215),
            (d, 220),
            (l, 300),
            (y, 310),
            (d, 320),
            (l, 400),
        ];
        assert_eq!(cycles_in_order(&onsets), (2, 4));
        let mut shuffled = onsets;
        shuffled.reverse();
        assert_eq!(cycles_in_order(&shuffled), (2, 4));
        assert_eq!(cycles_in_order(&[(l, 0)]), (0, 0));
        assert_eq!(cycles_in_order(&[]), (0, 0));
    }

    #[test]
    fn rejects_zero_calibration_cycles() {
        assert!(InvariantController::new(0).is_err());
        assert!(InvariantCalibration::new(0).is_err());
    }

    #[test]
    fn calibrates_then_gives_multiples() {
        let mut c = InvariantController::new(2).unwrap();
        assert_eq!(c.push(&cycle(1.0, 0.5, 0.25)), None);
        assert!(!c.is_calibrated());
        assert_eq!(c.bases(), None);
        assert_eq!(c.push(&cycle(2.0, 0.5, 0.25)), None);
        assert!(c.is_calibrated());
        let b = c.bases().unwrap();
        // 1/1 and 1/2 → 0.75 Hz; a1 = 0.5π and 0.25π → 0.375π; a2 = 0.5π both.
        assert!((b.frequency_hz - 0.75).abs() < 1e-12);
        assert!((b.amplitude1 - 0.375 * PI).abs() < 1e-12);
        assert!((b.amplitude2 - 0.5 * PI).abs() < 1e-12);
        let m = c.push(&cycle(1.0, 0.75, 0.25)).unwrap();
        assert!((m.frequency - 1.0 / 0.75).abs() < 1e-12);
        assert!((m.amplitude[0] - 0.75 / 0.375).abs() < 1e-12);
        let a2 = (0.25 / 0.75) / 0.5;
        assert!((m.amplitude[1] - a2).abs() < 1e-12);
        assert_eq!(m.amplitude[1], m.amplitude[2]);
        // The calibration cycles themselves map to their own ratios.
        let m = c.push(&cycle(1.0 / 0.75, 0.375 / 0.75, 0.5 * 0.375 / 0.75));
        let m = m.unwrap();
        assert!((m.frequency - 1.0).abs() < 1e-12);
        assert!((m.amplitude[0] - 1.0).abs() < 1e-12);
        assert!((m.amplitude[1] - 1.0).abs() < 1e-12);
    }

    #[test]
    fn unusable_cycles_are_ignored() {
        let mut c = InvariantController::new(1).unwrap();
        for bad in [
            cycle(0.0, 0.5, 0.2),
            cycle(-1.0, 0.5, 0.2),
            cycle(f64::NAN, 0.5, 0.2),
            cycle(1.0, 0.0, 0.2),
            cycle(1.0, 0.5, f64::INFINITY),
        ] {
            assert_eq!(c.push(&bad), None);
            assert!(!c.is_calibrated(), "{bad:?} was counted");
        }
        assert_eq!(c.calibration().count(), 0);
        c.push(&cycle(1.0, 0.5, 0.2));
        assert!(c.is_calibrated());
        assert_eq!(c.push(&cycle(1.0, 0.5, -0.2)), None);
        let m = c.push(&cycle(0.5, 0.25, 0.1)).unwrap();
        assert!((m.frequency - 2.0).abs() < 1e-12);
        assert!(m.amplitude.iter().all(|a| (a - 1.0).abs() < 1e-12));
    }

    #[test]
    fn label_rotations() {
        use Label::*;
        for l in [Noise, Lp, Py, Pd] {
            assert_eq!(LabelRotation::None.apply(l), l);
            // Forward then Backward is the identity.
            assert_eq!(
                LabelRotation::Backward.apply(LabelRotation::Forward.apply(l)),
                l
            );
        }
        assert_eq!(LabelRotation::Forward.apply(Lp), Py);
        assert_eq!(LabelRotation::Forward.apply(Py), Pd);
        assert_eq!(LabelRotation::Forward.apply(Pd), Lp);
        assert_eq!(LabelRotation::Backward.apply(Lp), Pd);
        assert_eq!(LabelRotation::Backward.apply(Pd), Py);
        assert_eq!(LabelRotation::Backward.apply(Py), Lp);
        assert_eq!(LabelRotation::Forward.apply(Noise), Noise);
    }

    /// Valid rows of a `derived_sim_*_cycles.csv` file.
    fn model_cycles(name: &str) -> Vec<CycleBursts> {
        let path = crate::test_data::shared_data(&format!("gnb-burst-reset/{name}"));
        let text = std::fs::read_to_string(path).unwrap();
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap().split(',').collect();
        let col = |n: &str| header.iter().position(|h| h.trim() == n).unwrap();
        let idx = [
            "valid",
            "lp_on_s",
            "lp_off_s",
            "py_on_s",
            "py_off_s",
            "abpd_on_s",
            "abpd_off_s",
            "lp_next_on_s",
        ]
        .map(col);
        let mut out = Vec::new();
        for l in lines.filter(|l| !l.trim().is_empty()) {
            let v: Vec<f64> = l.split(',').map(|s| s.trim().parse().unwrap()).collect();
            let g = |k: usize| v[idx[k]];
            if g(0) != 1.0 {
                continue;
            }
            out.push(CycleBursts {
                lp_on: g(1),
                lp_off: g(2),
                py_on: g(3),
                py_off: g(4),
                pd_on: g(5),
                pd_off: g(6),
                next_lp_on: g(7),
            });
        }
        out
    }

    fn assert_r2(name: &str, got: Option<f64>, want: f64) {
        let got = got.unwrap();
        assert!(
            (got - want).abs() <= 0.005,
            "{name}: R² {got:.4}, published {want}"
        );
    }

    #[test]
    #[ignore = "needs ../shared/data (beside the checkout): cargo test -- --include-ignored"]
    fn interval_r2_matches_published_model_figures() {
        for (file, want) in [
            (
                "derived_sim_noIext_cycles.csv",
                [0.971, 0.933, 0.766, 0.006, 0.009],
            ),
            (
                "derived_sim_rampABPD_cycles.csv",
                [0.960, 0.940, 0.838, 0.016, 0.173],
            ),
        ] {
            let cycles = model_cycles(file);
            let r = interval_r2(&cycles);
            println!("{file}: {r:?}");
            assert_r2("LP-on→PD-on", r.lp_on_pd_on, want[0]);
            assert_r2("PY-on→PD-on", r.py_on_pd_on, want[1]);
            assert_r2("LP-off→PD-on", r.lp_off_pd_on, want[2]);
            assert_r2("LP burst", r.lp_burst, want[3]);
            assert_r2("PD burst", r.pd_burst, want[4]);
        }
    }

    /// The 10-cycle calibration and the per-cycle multiples on the model's exact burst
    /// times, against the algorithms.md formulas evaluated here on the CSV columns.
    #[test]
    #[ignore = "needs ../shared/data (beside the checkout): cargo test -- --include-ignored"]
    fn calibration_and_multiples_on_model_cycles() {
        let rows = model_cycles("derived_sim_noIext_cycles.csv");
        let cycle = |b: &CycleBursts| Cycle {
            lp_onset: 0,
            py_onset: 0,
            pd_onset: 0,
            next_lp_onset: 0,
            period_s: b.next_lp_on - b.lp_on,
            lp_pd_s: b.pd_on - b.lp_on,
            py_pd_s: b.pd_on - b.py_on,
        };
        let mut c = InvariantController::new(10).unwrap();
        for b in &rows[..10] {
            assert_eq!(c.push(&cycle(b)), None, "no multiples during calibration");
        }
        assert!(c.is_calibrated());
        let mean = |f: &dyn Fn(&CycleBursts) -> f64| rows[..10].iter().map(f).sum::<f64>() / 10.0;
        let freq = mean(&|b| 1.0 / (b.next_lp_on - b.lp_on));
        let a1 = mean(&|b| (b.pd_on - b.lp_on) * PI / (b.next_lp_on - b.lp_on));
        let a2 = mean(&|b| (b.pd_on - b.py_on) * PI / (b.pd_on - b.lp_on));
        let bases = c.bases().unwrap();
        println!("bases {bases:?} (period ≈ {:.3} s)", 1.0 / freq);
        assert!((bases.frequency_hz - freq).abs() < 1e-12);
        assert!((bases.amplitude1 - a1).abs() < 1e-12);
        assert!((bases.amplitude2 - a2).abs() < 1e-12);
        // The model's mean period is 1.33 s, LP-PD about 0.55 of it.
        assert!((1.0 / freq - 1.33).abs() < 0.1, "{freq}");
        for b in &rows[10..] {
            let m = c.push(&cycle(b)).unwrap();
            let p = b.next_lp_on - b.lp_on;
            let want_f = 1.0 / (p * freq);
            let want_a1 = (b.pd_on - b.lp_on) * PI / p / a1;
            let want_a2 = (b.pd_on - b.py_on) * PI / (b.pd_on - b.lp_on) / a2;
            assert!((m.frequency - want_f).abs() < 1e-12);
            assert!((m.amplitude[0] - want_a1).abs() < 1e-12);
            assert!((m.amplitude[1] - want_a2).abs() < 1e-12);
            assert_eq!(m.amplitude[1], m.amplitude[2]);
            // The invariants keep the multiples near 1 on this steady rhythm.
            assert!((0.8..1.25).contains(&m.frequency), "{m:?}");
        }
        assert_eq!(c.bases(), Some(bases), "bases stay fixed after calibration");
    }

    #[test]
    fn interval_r2_without_enough_cycles_is_none() {
        let c = CycleBursts {
            lp_on: 0.0,
            lp_off: 0.2,
            py_on: 0.4,
            py_off: 0.6,
            pd_on: 0.7,
            pd_off: 0.9,
            next_lp_on: 1.0,
        };
        assert_eq!(interval_r2(&[c]).lp_on_pd_on, None);
        let bad = CycleBursts {
            next_lp_on: f64::NAN,
            ..c
        };
        let mut c2 = c;
        c2.next_lp_on = 1.5;
        // The NaN cycle is left out, leaving two usable ones.
        let r = interval_r2(&[c, bad, c2]);
        assert!(r.lp_on_pd_on.is_some());
    }

    /// R² (LP-PD against period, PY-PD against period) of the cycles a CycleTracker
    /// builds from the model's onsets fed with `rotation`.
    fn tracked_r2(cycles: &[CycleBursts], rotation: LabelRotation) -> (f64, f64, usize) {
        let rate = 10_000.0;
        let s = |t: f64| (t * rate).round() as u64;
        let mut tracker = CycleTracker::new(rate).unwrap();
        let mut out = Vec::new();
        for (i, c) in cycles.iter().enumerate() {
            let mut feed = |l: Label, t: f64| out.extend(tracker.push(rotation.apply(l), s(t)));
            feed(Label::Lp, c.lp_on);
            feed(Label::Py, c.py_on);
            feed(Label::Pd, c.pd_on);
            // Close the cycle explicitly only where the next valid row does not start
            // where this one ends (a gap of invalid rows).
            let contiguous = cycles
                .get(i + 1)
                .is_some_and(|n| s(n.lp_on) == s(c.next_lp_on));
            if !contiguous {
                feed(Label::Lp, c.next_lp_on);
            }
        }
        let period: Vec<f64> = out.iter().map(|c| c.period_s).collect();
        let lp_pd: Vec<f64> = out.iter().map(|c| c.lp_pd_s).collect();
        let py_pd: Vec<f64> = out.iter().map(|c| c.py_pd_s).collect();
        let r1 = linear_fit(&period, &lp_pd).unwrap().r_squared;
        let r2 = linear_fit(&period, &py_pd).unwrap().r_squared;
        (r1, r2, out.len())
    }

    #[test]
    #[ignore = "needs ../shared/data (beside the checkout): cargo test -- --include-ignored"]
    fn rotated_labels_lose_the_invariants() {
        let cycles = model_cycles("derived_sim_noIext_cycles.csv");
        let (r1, r2, n) = tracked_r2(&cycles, LabelRotation::None);
        println!("unrotated: {n} cycles, R² {r1:.3} {r2:.3}");
        assert!((r1 - 0.971).abs() < 0.01 && (r2 - 0.933).abs() < 0.01);
        // Forward: the tracked "LP" is PD, so the intervals are PD→LP and LP→PY
        // delays against the PD-PD period; both are uncorrelated.
        let (r1, r2, n) = tracked_r2(&cycles, LabelRotation::Forward);
        println!("Forward: {n} cycles, R² {r1:.3} {r2:.3}");
        assert!(n > 50, "Forward: only {n} cycles");
        assert!(
            r1 < ROTATED_MAX_R2 && r2 < ROTATED_MAX_R2,
            "Forward: {r1} {r2}"
        );
        // Backward: the tracked "LP" is PY, "PY" is PD and "PD" is LP. Its PY-PD slot
        // is the PD→LP delay (uncorrelated), but its LP-PD slot is PY-on → next LP-on,
        // which spans most of the PY-PY period and so stays strongly correlated
        // (R² ≈ 0.97 on this model): this rotation only breaks the second invariant.
        let (r1, r2, n) = tracked_r2(&cycles, LabelRotation::Backward);
        println!("Backward: {n} cycles, R² {r1:.3} {r2:.3}");
        assert!(n > 50, "Backward: only {n} cycles");
        assert!(r2 < ROTATED_MAX_R2, "Backward PY-PD slot: {r2}");
        assert!(r1 > 0.9, "Backward LP-PD slot: {r1}");
    }

    /// Upper bound for "uncorrelated" in the rotated control.
    const ROTATED_MAX_R2: f64 = 0.3;
}
