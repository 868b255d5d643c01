//! Units → neurons, from what the pyloric rhythm guarantees rather than from
//! amplitudes alone.
//!
//! 1. **A reference cycle.** An electrode that sees one neuron (pdn, pyn, PD
//!    intracellular) gives that neuron's bursts directly: its spikes, grouped by
//!    inter-spike interval, are the reference. With the lvn alone, the unit whose
//!    bursts recur most regularly is the reference.
//! 2. **Per unit:** the phase of each spike in the reference cycle, how strongly the
//!    unit is locked to it (vector strength), spikes per cycle and, with a reference
//!    electrode, the share of its spikes inside the reference neuron's bursts. A
//!    unit that is not locked (0.6), or fires less than once in three cycles, is
//!    noise; a unit far above the noise (median peak ≥ 10 σ) needs only 0.3 and one
//!    spike in twenty cycles.
//!    Inside the reference's bursts (a reference spike less than a hold before) an
//!    lvn spike is the reference neuron's or noise: the live sorter masks it for
//!    every other neuron, and the statistics of other units leave it out.
//! 3. **Groups.** With a reference electrode, units firing mostly inside its bursts
//!    are its neuron; the others split at the widest gap of their mean phases into the next
//!    two neurons of LP → PY → PD, in that order. With the lvn alone, the locked
//!    units split at the three widest circular gaps into three groups in firing
//!    order, and the rotation (which group is LP) comes from two cues: LP's units
//!    are the largest on the lvn, and the longest silence of the cycle precedes LP.
//!    With a reference, each other neuron's phase window in the reference cycle
//!    (2nd–98th percentile of the phases of its spikes in bursts of 3 or more,
//!    ± 0.08) is kept: live, an lvn
//!    spike outside its neuron's window is noise.
//! 4. **Confidence per neuron:** the share of cycles in LP → PY → PD order (bursts
//!    of the mapped units) × the share of cycles the neuron bursts in × the cue
//!    agreement (1, or ½ when the two cues name different groups; 1 when an
//!    electrode fixed the rotation). A neuron no unit was given has confidence 0.

use hybrot_algo::invariants::cycles_in_order;
use hybrot_algo::threshold_calibration::otsu_sorted;

use crate::mapping::median;
use hybrot_algo::{ElectrodeRole, Label};

use super::rhythm::{burst_per_cycle, enrichment, in_burst, union_max_isi, Cycle, PhaseTable};

/// One unit's spikes, as the mapping sees them.
#[derive(Debug, Clone, PartialEq)]
pub struct UnitTrain {
    /// Peak samples, increasing.
    pub times: Vec<u64>,
    /// Median |peak| in noise σ.
    pub amplitude: f32,
}

/// What was measured on one unit, for the user.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UnitEvidence {
    pub electrode: usize,
    pub unit: usize,
    pub spikes: usize,
    pub amplitude_sd: f32,
    pub spikes_per_cycle: f64,
    /// Vector strength of the spikes' phases in the reference cycle, 0 to 1.
    pub locking: f64,
    /// Circular mean phase after the reference onset, 0 to 1.
    pub phase: f64,
    /// Share of spikes inside the reference electrode's bursts (with one).
    pub in_reference_bursts: Option<f64>,
    pub neuron: String,
}

/// The result of [`assign_units`].
#[derive(Debug, Clone, PartialEq)]
pub struct Assignment {
    /// Neuron per electrode per unit (electrodes as given).
    pub labels: Vec<Vec<Label>>,
    /// With a reference electrode: an lvn spike less than this after a reference
    /// spike is not another neuron's (1.5 × the reference's median intra-burst
    /// interval, 10–100 ms).
    pub reference_hold_samples: Option<u64>,
    /// With a reference electrode: its burst max ISI and median period (the live
    /// [`CycleClock`]'s settings), and each other neuron's phase window.
    pub reference_max_isi_samples: Option<u64>,
    pub reference_period_samples: Option<f64>,
    pub phase_windows: Vec<PhaseWindow>,
    /// With a reference electrode: per electrode per unit, its neuron per phase
    /// bin of the reference cycle (`None`: the unit's label holds at every phase).
    pub tables: Vec<Vec<Option<PhaseTable>>>,
    /// LP, PY, PD: from the units' spikes as the live rules label them
    /// (training replaces it by the trained sorter's [`super::rhythm::LoopCheck`]).
    pub confidence: [f64; 3],
    /// Onsets of the reference cycles (the reference electrode's bursts, or
    /// the most regular lvn unit's).
    pub reference_onsets: Vec<u64>,
    /// 1, or 0.5 when the lvn alone's cues (size, silence) disagree on LP.
    pub agreement: f64,
    pub order_fraction: f64,
    pub cycles: usize,
    pub period_s: f64,
    pub units: Vec<UnitEvidence>,
    pub notes: Vec<String>,
}

impl Assignment {
    /// The lowest neuron confidence.
    pub fn min_confidence(&self) -> f64 {
        self.confidence.iter().copied().fold(1.0, f64::min)
    }
}

/// A burst of one spike train: first and last spike, spike count.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Burst {
    pub onset: u64,
    pub offset: u64,
    pub spikes: usize,
}

/// The reference neuron's cycle, followed causally: a reference spike more than
/// `max_isi` after the previous one starts a burst; the period is tracked from
/// successive burst onsets (a cycle outside 0.6–1.6 × the current period, as
/// around a dropped burst, leaves it alone). Live and training use the same clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleClock {
    max_isi: u64,
    period: f64,
    last_peak: Option<u64>,
    last_onset: Option<u64>,
}

impl CycleClock {
    pub fn new(max_isi: u64, period_samples: f64) -> Self {
        Self {
            max_isi,
            period: period_samples.max(1.0),
            last_peak: None,
            last_onset: None,
        }
    }

    /// A reference spike's peak.
    pub fn push_reference(&mut self, peak: u64) {
        let onset = self
            .last_peak
            .is_none_or(|p| peak.saturating_sub(p) > self.max_isi);
        if onset {
            if let Some(o) = self.last_onset {
                let len = peak.saturating_sub(o) as f64;
                if len >= 0.6 * self.period && len <= 1.6 * self.period {
                    self.period = 0.7 * self.period + 0.3 * len;
                }
            }
            self.last_onset = Some(peak);
        }
        self.last_peak = Some(peak);
    }

    /// Phase of `t` in [0, 1) after the last reference onset, once there is one.
    pub fn phase(&self, t: u64) -> Option<f64> {
        let o = self.last_onset?;
        (t >= o).then(|| ((t - o) as f64 / self.period).fract())
    }

    pub fn period_samples(&self) -> f64 {
        self.period
    }
}

/// Where in the reference cycle a neuron fires: phases within [lo, hi] of
/// `centre` (circular; lo < 0 < hi). An lvn spike mapped to the neuron outside
/// it is noise.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhaseWindow {
    pub neuron: String,
    pub centre: f64,
    pub lo: f64,
    pub hi: f64,
}

impl PhaseWindow {
    pub fn contains(&self, phase: f64) -> bool {
        let d = (phase - self.centre + 0.5).rem_euclid(1.0) - 0.5;
        d >= self.lo && d <= self.hi
    }

    /// The window of a set of phases: their circular mean, the 2nd to 98th
    /// percentile around it, widened by `margin`. `None` when it would cover
    /// the whole cycle.
    pub fn of(neuron: Label, phases: &[f64], margin: f64) -> Option<Self> {
        if phases.len() < 10 {
            return None;
        }
        let tau = std::f64::consts::TAU;
        let (s, c) = phases.iter().fold((0.0, 0.0), |(s, c), p| {
            (s + (tau * p).sin(), c + (tau * p).cos())
        });
        let centre = (s.atan2(c) / tau).rem_euclid(1.0);
        let mut d: Vec<f64> = phases
            .iter()
            .map(|p| (p - centre + 0.5).rem_euclid(1.0) - 0.5)
            .collect();
        d.sort_by(f64::total_cmp);
        let q = |x: f64| d[((d.len() - 1) as f64 * x) as usize];
        let (lo, hi) = (q(0.02) - margin, q(0.98) + margin);
        (hi - lo < 0.95).then(|| Self {
            neuron: neuron.name().to_string(),
            centre,
            lo,
            hi,
        })
    }
}

/// Margin of a phase window beyond the training spikes' 2nd–98th percentile.
pub const PHASE_MARGIN: f64 = 0.08;

/// Bursts: runs of spikes no more than `max_isi` apart with at least `min_spikes`.
pub fn isi_bursts(times: &[u64], max_isi: u64, min_spikes: usize) -> Vec<Burst> {
    let mut out = Vec::new();
    let mut start = 0;
    for i in 1..=times.len() {
        let ends = i == times.len() || times[i].saturating_sub(times[i - 1]) > max_isi;
        if ends {
            if i - start >= min_spikes.max(1) {
                out.push(Burst {
                    onset: times[start],
                    offset: times[i - 1],
                    spikes: i - start,
                });
            }
            start = i;
        }
    }
    out
}

/// The longest intra-burst interval of a spike train: Otsu's split of its log
/// inter-spike intervals of 10 ms or more (shorter ones are merged units or
/// doublets, not the neuron's rhythm), kept within 40–400 ms.
pub fn burst_max_isi(times: &[u64], rate: f64) -> u64 {
    let (lo, hi) = (0.04, 0.4);
    let isi: Vec<f64> = times
        .windows(2)
        .map(|w| (w[1] - w[0]) as f64 / rate)
        .filter(|&d| d >= 0.01)
        .map(f64::ln)
        .collect();
    let split = otsu(&isi).map_or(0.08, f64::exp).clamp(lo, hi);
    (split * rate) as u64
}

/// Otsu's threshold of a sample: the midpoint of the split
/// [`hybrot_algo::threshold_calibration::otsu_sorted`] finds (one split routine for
/// the threshold classifier's calibration and the spike sorter).
pub fn otsu(values: &[f64]) -> Option<f64> {
    let mut v: Vec<f32> = values
        .iter()
        .filter(|x| x.is_finite())
        .map(|&x| x as f32)
        .collect();
    if v.len() < 4 {
        return None;
    }
    v.sort_by(f32::total_cmp);
    let (k, _) = otsu_sorted(&v, 1)?;
    Some(0.5 * (f64::from(v[k - 1]) + f64::from(v[k])))
}

fn merged(trains: &[&UnitTrain]) -> Vec<u64> {
    let mut t: Vec<u64> = trains
        .iter()
        .flat_map(|u| u.times.iter().copied())
        .collect();
    t.sort_unstable();
    t
}

/// Reference onsets → cycles whose length is within 0.4–1.8 × the median (a
/// dropped or split burst does not make a cycle).
fn cycles_from(onsets: &[u64]) -> Vec<(u64, u64)> {
    let lens: Vec<f64> = onsets.windows(2).map(|w| (w[1] - w[0]) as f64).collect();
    let m = median(lens);
    onsets
        .windows(2)
        .filter(|w| {
            let l = (w[1] - w[0]) as f64;
            l >= 0.4 * m && l <= 1.8 * m
        })
        .map(|w| (w[0], w[1]))
        .collect()
}

struct Locking {
    per_cycle: f64,
    strength: f64,
    phase: f64,
    /// 10th and 90th percentile of the phases (the unit's burst in the cycle).
    start: f64,
    end: f64,
}

fn locking(times: &[u64], cycles: &[(u64, u64)]) -> Locking {
    let mut phases = Vec::new();
    let mut c = 0;
    for &t in times {
        while c < cycles.len() && cycles[c].1 <= t {
            c += 1;
        }
        if c == cycles.len() {
            break;
        }
        let (a, b) = cycles[c];
        if t >= a {
            phases.push((t - a) as f64 / (b - a) as f64);
        }
    }
    let n = phases.len().max(1) as f64;
    let tau = std::f64::consts::TAU;
    let (s, co) = phases.iter().fold((0.0, 0.0), |(s, c), p| {
        (s + (tau * p).sin(), c + (tau * p).cos())
    });
    let strength = (s * s + co * co).sqrt() / n;
    let phase = (s.atan2(co) / tau).rem_euclid(1.0);
    // Percentiles of the phases unwrapped around the mean.
    let mut un: Vec<f64> = phases
        .iter()
        .map(|p| phase + ((p - phase + 0.5).rem_euclid(1.0) - 0.5))
        .collect();
    un.sort_by(f64::total_cmp);
    let pct = |q: f64| {
        un.get(((un.len() as f64 - 1.0) * q) as usize)
            .copied()
            .unwrap_or(phase)
    };
    Locking {
        per_cycle: phases.len() as f64 / cycles.len().max(1) as f64,
        strength,
        phase,
        start: pct(0.1),
        end: pct(0.9),
    }
}

/// Fewest reference cycles a mapping is tried on (a short real excerpt has few).
const MIN_CYCLES: usize = 2;
/// Locked units need this vector strength and this many spikes per cycle.
const MIN_LOCKING: f64 = 0.6;
/// A unit this far above the noise (median peak, σ) is no noise crossing: it only
/// needs this weaker locking (a neuron's overlapping or drifting spikes).
const LARGE_UNIT_SD: f32 = 10.0;
const MIN_LOCKING_LARGE: f64 = 0.3;
/// ... and may be rare in training: amplitude drift moves a neuron's spikes
/// between its units, so a unit rare in one recording is common in another.
const MIN_SPIKES_PER_CYCLE_LARGE: f64 = 0.05;
const MIN_SPIKES_PER_CYCLE: f64 = 0.3;
/// Phase gaps narrower than this do not separate neurons.
const MIN_PHASE_GAP: f64 = 0.04;
/// Bounds of the reference hold (s).
const MIN_HOLD_S: f64 = 0.01;
const MAX_HOLD_S: f64 = 0.1;

/// The first and second neuron after the reference, each with its burst per
/// reference cycle.
type RhythmBursts = (Label, Vec<Option<Burst>>, Label, Vec<Option<Burst>>);

/// Maps every unit of every electrode to a neuron (see the module docs).
/// `electrodes[e]` is (role, units of that electrode); `rate` in Hz.
pub fn assign_units(electrodes: &[(ElectrodeRole, Vec<UnitTrain>)], rate: f64) -> Assignment {
    assign_units_with(electrodes, rate, &[])
}

/// [`assign_units`] with a person's corrections: `fixed` (electrode, unit,
/// neuron) sets those units' neurons before the rhythm is read, so the per-cycle
/// bursts, the other units' neurons and every phase table follow the correction.
pub fn assign_units_with(
    electrodes: &[(ElectrodeRole, Vec<UnitTrain>)],
    rate: f64,
    fixed: &[(usize, usize, Label)],
) -> Assignment {
    let mut labels: Vec<Vec<Label>> = electrodes
        .iter()
        .map(|(_, u)| vec![Label::Noise; u.len()])
        .collect();
    let mut notes = Vec::new();
    // 1. The reference.
    let reference = find_reference(electrodes, rate, &mut labels, &mut notes);
    let r = Rhythm::new(electrodes, rate, reference);
    if r.cycles.len() < MIN_CYCLES {
        return r.without_rhythm(labels, notes);
    }
    notes.push(format!(
        "{} reference cycles, median period {:.3} s",
        r.cycles.len(),
        r.period_s
    ));
    let ref_neuron = r.reference.neuron;
    // 2. Per unit.
    let (mut evidence, mut candidates) = measure_units(&r, &mut labels);
    // 3. Groups.
    let agreement = match ref_neuron {
        Some(rn) => {
            group_after_reference(&r, rn, &mut candidates, &mut labels, &mut notes);
            1.0
        }
        None => group_lvn_alone(&mut candidates, &mut labels, &mut notes),
    };
    apply_corrections(fixed, &mut labels, &mut notes);
    // 3a. The second neuron after the reference, from the rhythm.
    let rhythm_bursts =
        ref_neuron.map(|rn| second_neuron_from_rhythm(&r, rn, fixed, &mut labels, &mut notes));
    // 3b. Phase windows (with a reference).
    let phase_windows = match ref_neuron {
        Some(rn) => neuron_phase_windows(&r, rn, &labels, &mut notes),
        None => Vec::new(),
    };
    // 3c. Each lvn unit's neuron per phase bin.
    let tables = phase_tables(&r, &labels, &phase_windows, rhythm_bursts.as_ref());
    // 4. Confidence, from the spikes' labels as the live sorter gives them.
    let neuron_times = live_neuron_times(&r, &labels, &tables, &phase_windows);
    let fit = confidence(&r, neuron_times, agreement, &mut notes);
    for ev in evidence.iter_mut() {
        ev.neuron = labels[ev.electrode][ev.unit].name().to_string();
    }
    Assignment {
        labels,
        reference_hold_samples: r.reference.hold,
        reference_max_isi_samples: r.reference.max_isi,
        reference_period_samples: (r.period_s > 0.0).then_some(r.period_s * r.rate),
        phase_windows,
        tables,
        confidence: fit.per_neuron,
        reference_onsets: r.onsets,
        agreement: if ref_neuron.is_some() { 1.0 } else { agreement },
        order_fraction: fit.order_fraction,
        cycles: r.cycles.len(),
        period_s: r.period_s,
        units: evidence,
        notes,
    }
}

/// The reference neuron's bursts and, with a reference electrode, what the live
/// sorter masks and clocks by; every later step reads it.
struct Reference {
    /// The reference electrode's neuron; `None` with the lvn alone.
    neuron: Option<Label>,
    bursts: Vec<Burst>,
    /// The reference electrode's spikes, merged (empty with the lvn alone).
    spikes: Vec<u64>,
    /// [`Assignment::reference_hold_samples`].
    hold: Option<u64>,
    /// [`Assignment::reference_max_isi_samples`].
    max_isi: Option<u64>,
}

impl Reference {
    /// Inside the reference neuron's bursts (a reference spike less than `hold`
    /// before) lvn spikes are the reference neuron's or noise: the live sorter
    /// masks them for every other neuron, and so do the statistics here.
    fn masked(&self, t: u64) -> bool {
        let Some(h) = self.hold else { return false };
        let i = self.spikes.partition_point(|&r| r < t);
        i > 0 && self.spikes[i - 1] + h >= t
    }

    fn unmasked(&self, times: &[u64]) -> Vec<u64> {
        times.iter().copied().filter(|&t| !self.masked(t)).collect()
    }

    /// Share of `times` the reference's bursts mask.
    fn in_bursts(&self, times: &[u64]) -> f64 {
        times.iter().filter(|&&t| self.masked(t)).count() as f64 / times.len().max(1) as f64
    }
}

/// Step 1: an electrode that sees one neuron gives the reference directly (and
/// its units that neuron); with the lvn alone, its most regular unit does.
fn find_reference(
    electrodes: &[(ElectrodeRole, Vec<UnitTrain>)],
    rate: f64,
    labels: &mut [Vec<Label>],
    notes: &mut Vec<String>,
) -> Reference {
    let reference_electrode = electrodes
        .iter()
        .position(|(r, u)| r.sole_neuron().is_some() && !u.is_empty());
    match reference_electrode {
        Some(e) => reference_electrode_bursts(electrodes, e, rate, &mut labels[e], notes),
        None => Reference {
            neuron: None,
            bursts: most_regular_lvn_bursts(electrodes, rate, notes),
            spikes: Vec::new(),
            hold: None,
            max_isi: None,
        },
    }
}

/// The reference electrode's merged spikes, their bursts, and the hold after a
/// reference spike during which the live sorter takes an lvn spike for no other
/// neuron (1.5 × the median intra-burst interval, within 10–100 ms).
fn reference_electrode_bursts(
    electrodes: &[(ElectrodeRole, Vec<UnitTrain>)],
    e: usize,
    rate: f64,
    labels: &mut [Label],
    notes: &mut Vec<String>,
) -> Reference {
    let (role, units) = &electrodes[e];
    let all: Vec<&UnitTrain> = units.iter().collect();
    let t = merged(&all);
    let max_isi = burst_max_isi(&t, rate);
    let bursts = isi_bursts(&t, max_isi, 2);
    let intra: Vec<f64> = t
        .windows(2)
        .map(|w| (w[1] - w[0]) as f64)
        .filter(|&d| d <= max_isi as f64)
        .collect();
    let hold = Some((1.5 * median(intra)).clamp(MIN_HOLD_S * rate, MAX_HOLD_S * rate) as u64);
    let neuron = role.sole_neuron().unwrap_or(Label::Pd);
    labels.fill(neuron);
    notes.push(format!(
        "reference: electrode {e} ({role}) sees {neuron} only: {} spikes in {} bursts",
        t.len(),
        bursts.len()
    ));
    Reference {
        neuron: Some(neuron),
        bursts,
        spikes: t,
        hold,
        max_isi: Some(max_isi),
    }
}

/// With the lvn alone, the bursts of the unit whose bursts recur most regularly:
/// noise crossings are Poisson-like, a pyloric neuron is not.
fn most_regular_lvn_bursts(
    electrodes: &[(ElectrodeRole, Vec<UnitTrain>)],
    rate: f64,
    notes: &mut Vec<String>,
) -> Vec<Burst> {
    let mut best: Option<(f64, usize, usize, Vec<Burst>)> = None;
    for (e, (role, units)) in electrodes.iter().enumerate() {
        if *role != ElectrodeRole::Lvn {
            continue;
        }
        for (k, u) in units.iter().enumerate() {
            let b = isi_bursts(&u.times, burst_max_isi(&u.times, rate), 3);
            if b.len() < 6 {
                continue;
            }
            let iv: Vec<f64> = b
                .windows(2)
                .map(|w| (w[1].onset - w[0].onset) as f64)
                .collect();
            let m = iv.iter().sum::<f64>() / iv.len() as f64;
            let sd = (iv.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / iv.len() as f64).sqrt();
            // Poisson-like crossings have a CV near 1, a pyloric neuron 0.05–0.2.
            let score = b.len() as f64 * (1.0 - 2.0 * sd / m.max(1.0)).max(0.0);
            if best.as_ref().is_none_or(|x| score > x.0) {
                best = Some((score, e, k, b));
            }
        }
    }
    match best {
        Some((_, e, k, b)) => {
            notes.push(format!(
                "reference: electrode {e} unit {k}, the most regular bursts on the lvn ({} bursts)",
                b.len()
            ));
            b
        }
        None => Vec::new(),
    }
}

/// The recording and its reference cycles, which every step after the reference
/// reads: one value instead of the same half-dozen arguments to each.
struct Rhythm<'a> {
    electrodes: &'a [(ElectrodeRole, Vec<UnitTrain>)],
    rate: f64,
    reference: Reference,
    onsets: Vec<u64>,
    cycles: Vec<(u64, u64)>,
    /// Median cycle length (s).
    period_s: f64,
    /// The cycles with their reference burst's end, as rhythm.rs takes them.
    spans: Vec<Cycle>,
    /// (electrode, unit) of every lvn unit.
    lvn_units: Vec<(usize, usize)>,
}

impl<'a> Rhythm<'a> {
    fn new(
        electrodes: &'a [(ElectrodeRole, Vec<UnitTrain>)],
        rate: f64,
        reference: Reference,
    ) -> Self {
        let onsets: Vec<u64> = reference.bursts.iter().map(|b| b.onset).collect();
        let cycles = cycles_from(&onsets);
        let period_s = median(cycles.iter().map(|c| (c.1 - c.0) as f64 / rate).collect());
        let spans: Vec<Cycle> = cycles
            .iter()
            .map(|&(a, b)| Cycle {
                onset: a,
                reference_offset: reference
                    .bursts
                    .iter()
                    .find(|x| x.onset == a)
                    .map_or(a, |x| x.offset),
                next_onset: b,
            })
            .collect();
        let lvn_units: Vec<(usize, usize)> = electrodes
            .iter()
            .enumerate()
            .filter(|(_, (r, _))| *r == ElectrodeRole::Lvn)
            .flat_map(|(e, (_, u))| (0..u.len()).map(move |k| (e, k)))
            .collect();
        Self {
            electrodes,
            rate,
            reference,
            onsets,
            cycles,
            period_s,
            spans,
            lvn_units,
        }
    }

    /// Too few cycles to map units by: only what the reference electrode gave.
    fn without_rhythm(self, labels: Vec<Vec<Label>>, mut notes: Vec<String>) -> Assignment {
        notes.push(format!(
            "only {} reference cycles: no rhythm to map units by",
            self.cycles.len()
        ));
        Assignment {
            labels,
            reference_hold_samples: self.reference.hold,
            reference_max_isi_samples: self.reference.max_isi,
            reference_period_samples: None,
            phase_windows: Vec::new(),
            tables: self
                .electrodes
                .iter()
                .map(|(_, u)| vec![None; u.len()])
                .collect(),
            confidence: [0.0; 3],
            reference_onsets: self.onsets,
            agreement: 1.0,
            order_fraction: 0.0,
            cycles: self.cycles.len(),
            period_s: self.period_s,
            units: Vec::new(),
            notes,
        }
    }

    /// The lvn units `labels` gives to neuron `n`.
    fn lvn_units_of(&self, labels: &[Vec<Label>], n: Label) -> Vec<(usize, usize)> {
        self.lvn_units
            .iter()
            .copied()
            .filter(|&(e, k)| labels[e][k] == n)
            .collect()
    }

    /// The merged spikes of a set of units the reference's bursts leave free.
    fn free_union(&self, set: &[(usize, usize)]) -> Vec<u64> {
        let trains: Vec<&UnitTrain> = set.iter().map(|&(e, k)| &self.electrodes[e].1[k]).collect();
        self.reference.unmasked(&merged(&trains))
    }

    /// The phase of each of `times` (sorted) by the clock the live sorter runs:
    /// only the reference spikes before a spike are known when it is classified.
    fn clock_phases(&self, times: &[u64]) -> Vec<Option<f64>> {
        let (Some(mi), true) = (self.reference.max_isi, self.period_s > 0.0) else {
            return vec![None; times.len()];
        };
        let ref_spikes = &self.reference.spikes;
        let mut clock = CycleClock::new(mi, self.period_s * self.rate);
        let mut r = 0;
        times
            .iter()
            .map(|&t| {
                // Reference spikes before t are known when t is classified.
                while r < ref_spikes.len() && ref_spikes[r] < t {
                    clock.push_reference(ref_spikes[r]);
                    r += 1;
                }
                clock.phase(t)
            })
            .collect()
    }

    /// A neuron's merged spikes on every electrode, the masked ones left out for
    /// any neuron but the reference's.
    fn train_of(&self, labels: &[Vec<Label>], neuron: Label) -> Vec<u64> {
        let mut trains: Vec<&UnitTrain> = Vec::new();
        for (e, (_, units)) in self.electrodes.iter().enumerate() {
            for (k, u) in units.iter().enumerate() {
                if labels[e][k] == neuron {
                    trains.push(u);
                }
            }
        }
        let t = merged(&trains);
        if Some(neuron) == self.reference.neuron {
            t
        } else {
            self.reference.unmasked(&t)
        }
    }
}

/// A locked lvn unit outside the reference's bursts, to be grouped by phase.
struct Candidate {
    e: usize,
    k: usize,
    lock: Locking,
    amplitude: f32,
}

/// Step 2: every unit's locking to the reference cycle (the evidence shown to
/// the user) and the locked lvn units the groups are made of. A unit firing
/// mostly inside the reference electrode's bursts is its neuron's outright.
fn measure_units(r: &Rhythm, labels: &mut [Vec<Label>]) -> (Vec<UnitEvidence>, Vec<Candidate>) {
    let ref_neuron = r.reference.neuron;
    let mut evidence = Vec::new();
    let mut candidates: Vec<Candidate> = Vec::new();
    for (e, (role, units)) in r.electrodes.iter().enumerate() {
        for (k, u) in units.iter().enumerate() {
            let inside = ref_neuron.map(|_| r.reference.in_bursts(&u.times));
            let lock = if *role == ElectrodeRole::Lvn && inside.is_some_and(|f| f < 0.5) {
                locking(&r.reference.unmasked(&u.times), &r.cycles)
            } else {
                locking(&u.times, &r.cycles)
            };
            evidence.push(UnitEvidence {
                electrode: e,
                unit: k,
                spikes: u.times.len(),
                amplitude_sd: u.amplitude,
                spikes_per_cycle: lock.per_cycle,
                locking: lock.strength,
                phase: lock.phase,
                in_reference_bursts: inside,
                neuron: String::new(),
            });
            if *role != ElectrodeRole::Lvn {
                continue;
            }
            let (min_locking, min_rate) = if u.amplitude >= LARGE_UNIT_SD {
                (MIN_LOCKING_LARGE, MIN_SPIKES_PER_CYCLE_LARGE)
            } else {
                (MIN_LOCKING, MIN_SPIKES_PER_CYCLE)
            };
            if lock.strength < min_locking || lock.per_cycle < min_rate {
                continue;
            }
            if let (Some(n), Some(f)) = (ref_neuron, inside) {
                if f >= 0.5 {
                    labels[e][k] = n;
                    continue;
                }
            }
            candidates.push(Candidate {
                e,
                k,
                lock,
                amplitude: u.amplitude,
            });
        }
    }
    (evidence, candidates)
}

/// Step 3 with a reference electrode: the candidates split at the widest gap of
/// their mean phases into the next two neurons after the reference, in order.
fn group_after_reference(
    r: &Rhythm,
    rn: Label,
    candidates: &mut [Candidate],
    labels: &mut [Vec<Label>],
    notes: &mut Vec<String>,
) {
    let first = rn.next_in_sequence();
    let second = first.next_in_sequence();
    candidates.sort_by(|a, b| a.lock.phase.total_cmp(&b.lock.phase));
    let gaps: Vec<f64> = candidates
        .windows(2)
        .map(|w| w[1].lock.phase - w[0].lock.phase)
        .collect();
    let widest = gaps
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .filter(|(_, g)| **g >= MIN_PHASE_GAP);
    match widest {
        Some((i, _)) => {
            for (j, c) in candidates.iter().enumerate() {
                labels[c.e][c.k] = if j <= i { first } else { second };
            }
        }
        None if !candidates.is_empty() => {
            // One group: which of the two it is, from where it fires between
            // the reference burst's end and the next onset.
            let ref_end = median(
                r.cycles
                    .iter()
                    .filter_map(|c| {
                        r.reference
                            .bursts
                            .iter()
                            .find(|b| b.onset == c.0)
                            .map(|b| (b.offset - c.0) as f64 / (c.1 - c.0) as f64)
                    })
                    .collect(),
            );
            let mid = 0.5 * (ref_end + 1.0);
            let p = median(candidates.iter().map(|c| c.lock.phase).collect());
            let n = if p < mid { first } else { second };
            for c in candidates.iter() {
                labels[c.e][c.k] = n;
            }
            notes.push(format!(
                "the locked lvn units form one group (phase {p:.2}): taken as {n}; the other neuron has no unit"
            ));
        }
        None => notes.push("no locked unit on the lvn besides the reference".into()),
    }
}

/// Step 3 with the lvn alone: three phase groups in firing order, LP the one
/// the cues point to. Returns the cues' agreement (1, or ½ when they differ).
fn group_lvn_alone(
    candidates: &mut [Candidate],
    labels: &mut [Vec<Label>],
    notes: &mut Vec<String>,
) -> f64 {
    // Circular groups of mean phases.
    candidates.sort_by(|a, b| a.lock.phase.total_cmp(&b.lock.phase));
    let n = candidates.len();
    if n < 3 {
        notes.push(format!(
            "{n} locked lvn units: three neurons cannot be told apart"
        ));
        return 1.0;
    }
    let Some(group) = circular_phase_groups(candidates) else {
        notes.push(format!(
            "the {n} locked lvn units do not form three phase groups: no mapping"
        ));
        return 1.0;
    };
    let (loudest, agreement) = lp_group(candidates, &group, notes);
    let neuron_of = |g: usize| match (g + 3 - loudest) % 3 {
        0 => Label::Lp,
        1 => Label::Py,
        _ => Label::Pd,
    };
    for (i, c) in candidates.iter().enumerate() {
        labels[c.e][c.k] = neuron_of(group[i]);
    }
    agreement
}

/// The group (0 to 2, in firing order) of each candidate, sorted by phase: the
/// three widest circular gaps of their mean phases separate the neurons.
/// `None` unless three gaps are wide enough to.
fn circular_phase_groups(candidates: &[Candidate]) -> Option<Vec<usize>> {
    let n = candidates.len();
    let mut gaps: Vec<(f64, usize)> = (0..n)
        .map(|i| {
            let next = (i + 1) % n;
            let g = (candidates[next].lock.phase - candidates[i].lock.phase).rem_euclid(1.0);
            (if n == 1 { 1.0 } else { g }, i)
        })
        .collect();
    gaps.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut cuts: Vec<usize> = gaps
        .iter()
        .take(3)
        .filter(|g| g.0 >= MIN_PHASE_GAP)
        .map(|g| g.1)
        .collect();
    cuts.sort_unstable();
    if cuts.len() != 3 {
        return None;
    }
    // Groups: units (cuts[i], cuts[i+1]] cyclically; in firing order.
    let mut group = vec![0usize; n];
    for g in 0..3 {
        let mut j = (cuts[g] + 1) % n;
        loop {
            group[j] = g;
            if j == cuts[(g + 1) % 3] {
                break;
            }
            j = (j + 1) % n;
        }
    }
    Some(group)
}

/// Which group is LP, and how well the two cues agree on it: LP's units are the
/// largest on the lvn (the cue taken), and the longest silence of the cycle
/// precedes LP (½ agreement when it precedes another group).
fn lp_group(candidates: &[Candidate], group: &[usize], notes: &mut Vec<String>) -> (usize, f64) {
    let n = candidates.len();
    let loudest = (0..n)
        .max_by(|&a, &b| candidates[a].amplitude.total_cmp(&candidates[b].amplitude))
        .map_or(0, |i| group[i]);
    let span = |g: usize, f: &dyn Fn(&Locking) -> f64| -> Vec<f64> {
        (0..n)
            .filter(|&i| group[i] == g)
            .map(|i| f(&candidates[i].lock))
            .collect()
    };
    let starts: Vec<f64> = (0..3).map(|g| median(span(g, &|l| l.start))).collect();
    let ends: Vec<f64> = (0..3).map(|g| median(span(g, &|l| l.end))).collect();
    // A group that starts before the previous one ends (PY's
    // long burst running into PD's) has no silence before it,
    // not nearly a whole cycle.
    let silence: Vec<f64> = (0..3)
        .map(|g| {
            let gap = (starts[g] - ends[(g + 2) % 3]).rem_euclid(1.0);
            if gap > 0.5 {
                0.0
            } else {
                gap
            }
        })
        .collect();
    let quietest = (0..3)
        .max_by(|&a, &b| silence[a].total_cmp(&silence[b]))
        .unwrap_or(loudest);
    let mut agreement = 1.0;
    if quietest != loudest {
        agreement = 0.5;
        notes.push(format!(
            "the cues disagree: the largest units are in group {loudest}, the longest silence ({:.0} % of the cycle) precedes group {quietest}; the largest units are taken as LP",
            100.0 * silence[quietest]
        ));
    }
    (loudest, agreement)
}

/// A person's corrections, before the rhythm decides the rest.
fn apply_corrections(
    fixed: &[(usize, usize, Label)],
    labels: &mut [Vec<Label>],
    notes: &mut Vec<String>,
) {
    for &(e, k, n) in fixed {
        if let Some(l) = labels.get_mut(e).and_then(|u| u.get_mut(k)) {
            *l = n;
            notes.push(format!("electrode {e} unit {k} set to {n} by hand"));
        }
    }
}

/// Step 3a: the second neuron after the reference (PY after PD) from the
/// rhythm, as its small units are too weakly locked to group by phase: per
/// cycle, the burst of the union of its candidate units between the first
/// neuron's burst and the next reference onset; a unit joins when its free
/// spikes fall inside those bursts far above chance (rhythm.rs). Returns both
/// neurons' bursts per cycle, which the phase tables learn from.
fn second_neuron_from_rhythm(
    r: &Rhythm,
    rn: Label,
    fixed: &[(usize, usize, Label)],
    labels: &mut [Vec<Label>],
    notes: &mut Vec<String>,
) -> RhythmBursts {
    let first = rn.next_in_sequence();
    let second = first.next_in_sequence();
    let first_t = r.free_union(&r.lvn_units_of(labels, first));
    let first_b = burst_per_cycle(
        &first_t,
        &r.spans,
        |_, c| (c.reference_offset, c.next_onset),
        burst_max_isi(&first_t, r.rate),
        2,
    );
    // The first neuron's burst and the second's overlap on real nerves: the
    // second may start from the middle of the first's burst.
    let window = |i: usize, c: &Cycle| {
        let from = first_b[i].map_or(c.reference_offset, |b| b.onset + (b.offset - b.onset) / 2);
        (from, c.next_onset)
    };
    let seeds = r.lvn_units_of(labels, second);
    let pool = second_neuron_pool(r, fixed, labels);
    let members = join_second_neuron(r, &seeds, &pool, window);
    for &(e, k) in &members {
        if labels[e][k] == Label::Noise {
            labels[e][k] = second;
            notes.push(format!(
                "electrode {e} unit {k}: its spikes fall inside {second}'s bursts (found on the union of its candidate units): {second}"
            ));
        }
    }
    let second_t = r.free_union(&members);
    let second_b = burst_per_cycle(
        &second_t,
        &r.spans,
        window,
        union_max_isi(&second_t, r.rate),
        3,
    );
    notes.push(format!(
        "{first}: a burst in {} of {} cycles; {second}: {} units, a burst in {} of {} cycles",
        first_b.iter().flatten().count(),
        r.spans.len(),
        members.len(),
        second_b.iter().flatten().count(),
        r.spans.len()
    ));
    (first, first_b, second, second_b)
}

/// The lvn units that may still be the second neuron's: unnamed by the groups,
/// not set by hand, and firing often enough outside the reference's bursts.
fn second_neuron_pool(
    r: &Rhythm,
    fixed: &[(usize, usize, Label)],
    labels: &[Vec<Label>],
) -> Vec<(usize, usize)> {
    let is_fixed = |e: usize, k: usize| fixed.iter().any(|&(fe, fk, _)| fe == e && fk == k);
    let free_per_cycle = |e: usize, k: usize| {
        r.reference.unmasked(&r.electrodes[e].1[k].times).len() as f64 / r.spans.len().max(1) as f64
    };
    r.lvn_units
        .iter()
        .copied()
        .filter(|&(e, k)| {
            labels[e][k] == Label::Noise
                && !is_fixed(e, k)
                && free_per_cycle(e, k) >= MIN_SPIKES_PER_CYCLE
        })
        .collect()
}

/// The second neuron's units: the seeds, and the pool's units whose free spikes
/// fall inside the union's bursts in `window`. Two passes: the first finds the
/// bursts on the seeds and the whole pool, the second only on the units that
/// joined, so that units which do not belong stop shaping the bursts.
fn join_second_neuron(
    r: &Rhythm,
    seeds: &[(usize, usize)],
    pool: &[(usize, usize)],
    window: impl Fn(usize, &Cycle) -> (u64, u64) + Copy,
) -> Vec<(usize, usize)> {
    let mut members = seeds.to_vec();
    for pass in 0..2 {
        let base: Vec<(usize, usize)> = if pass == 0 {
            seeds.iter().chain(pool).copied().collect()
        } else {
            members.clone()
        };
        let t = r.free_union(&base);
        if t.is_empty() {
            break;
        }
        let b = burst_per_cycle(&t, &r.spans, window, union_max_isi(&t, r.rate), 3);
        members = seeds.to_vec();
        for &(e, k) in pool {
            let en = enrichment(
                &r.electrodes[e].1[k].times,
                |t| !r.reference.masked(t),
                &r.spans,
                &b,
            );
            if en.joins() {
                members.push((e, k));
            }
        }
    }
    members
}

/// Step 3b (with a reference): where each other neuron's spikes fall in the
/// cycle, by the clock the live sorter runs, which live rejects an lvn spike
/// outside its neuron's window as noise by.
fn neuron_phase_windows(
    r: &Rhythm,
    rn: Label,
    labels: &[Vec<Label>],
    notes: &mut Vec<String>,
) -> Vec<PhaseWindow> {
    let mut phase_windows = Vec::new();
    for neuron in Label::NEURONS.into_iter().filter(|&n| n != rn) {
        // The window of its bursts (3 spikes or more), not of stray crossings.
        let all = r.train_of(labels, neuron);
        let t: Vec<u64> = isi_bursts(&all, burst_max_isi(&all, r.rate), 3)
            .iter()
            .flat_map(|b| {
                let (a, z) = (
                    all.partition_point(|&x| x < b.onset),
                    all.partition_point(|&x| x <= b.offset),
                );
                all[a..z].to_vec()
            })
            .collect();
        let phases: Vec<f64> = r.clock_phases(&t).into_iter().flatten().collect();
        if let Some(w) = PhaseWindow::of(neuron, &phases, PHASE_MARGIN) {
            notes.push(format!(
                "{neuron} fires at phase {:.2} to {:.2} of the {rn} cycle: its lvn spikes outside that are noise",
                (w.centre + w.lo).rem_euclid(1.0),
                (w.centre + w.hi).rem_euclid(1.0)
            ));
            phase_windows.push(w);
        }
    }
    phase_windows
}

/// Step 3c: each lvn unit's neuron per phase bin, from its training spikes'
/// per-cycle labels: inside the reference's bursts the reference neuron's (or
/// noise), inside the first neuron's burst of the cycle the first's, inside
/// the second's the second's, else noise. A unit of the reference neuron may
/// so carry the second neuron's spikes between the reference's bursts.
fn phase_tables(
    r: &Rhythm,
    labels: &[Vec<Label>],
    phase_windows: &[PhaseWindow],
    rhythm_bursts: Option<&RhythmBursts>,
) -> Vec<Vec<Option<PhaseTable>>> {
    let mut tables: Vec<Vec<Option<PhaseTable>>> = r
        .electrodes
        .iter()
        .map(|(_, u)| vec![None; u.len()])
        .collect();
    let (Some(rn), Some((first, first_b, second, second_b))) = (r.reference.neuron, rhythm_bursts)
    else {
        return tables;
    };
    let spans = &r.spans;
    for &(e, k) in &r.lvn_units {
        let own = labels[e][k];
        if own == Label::Noise {
            continue;
        }
        let times = &r.electrodes[e].1[k].times;
        let window = phase_windows.iter().find(|w| w.neuron == own.name());
        let spikes: Vec<(f64, Label)> = times
            .iter()
            .zip(r.clock_phases(times))
            .filter_map(|(&t, p)| {
                let p = p?;
                let l = if r.reference.masked(t) {
                    if own == rn {
                        rn
                    } else {
                        Label::Noise
                    }
                } else if own == *first
                    && !in_burst(t, spans, second_b)
                    && (in_burst(t, spans, first_b) || window.is_some_and(|w| w.contains(p)))
                {
                    // The first neuron's burst detection may split a burst:
                    // inside its phase window a spike of its unit stays its.
                    // Once the second's burst has begun it is noise: LP's
                    // last spikes among PY's first would make the FSM go
                    // LP, PY, LP, PY in one cycle.
                    *first
                } else if (own == *second || own == rn) && in_burst(t, spans, second_b) {
                    *second
                } else {
                    Label::Noise
                };
                Some((p, l))
            })
            .collect();
        tables[e][k] = PhaseTable::learn(spikes);
    }
    tables
}

/// Step 4, first half: each neuron's spikes as the live sorter will label them
/// (an lvn unit's phase table, else its label inside its neuron's phase window;
/// masked inside the reference's bursts), so the confidence judges what runs.
fn live_neuron_times(
    r: &Rhythm,
    labels: &[Vec<Label>],
    tables: &[Vec<Option<PhaseTable>>],
    phase_windows: &[PhaseWindow],
) -> [Vec<u64>; 3] {
    let ref_neuron = r.reference.neuron;
    let mut neuron_times: [Vec<u64>; 3] = Default::default();
    for (e, (role, units)) in r.electrodes.iter().enumerate() {
        for (k, u) in units.iter().enumerate() {
            if *role != ElectrodeRole::Lvn {
                if let Some(slot) = labels[e][k].as_u8().checked_sub(1) {
                    neuron_times[slot as usize].extend(&u.times);
                }
                continue;
            }
            let phases = r.clock_phases(&u.times);
            for (&t, p) in u.times.iter().zip(phases) {
                let own = labels[e][k];
                let l = match (&tables[e][k], p) {
                    (Some(tb), Some(p)) => tb.label(p),
                    _ => {
                        let outside = phase_windows
                            .iter()
                            .find(|w| w.neuron == own.name())
                            .zip(p)
                            .is_some_and(|(w, p)| !w.contains(p));
                        if outside {
                            Label::Noise
                        } else {
                            own
                        }
                    }
                };
                let l = if r.reference.masked(t) && Some(l) != ref_neuron {
                    Label::Noise
                } else {
                    l
                };
                if let Some(slot) = l.as_u8().checked_sub(1) {
                    neuron_times[slot as usize].push(t);
                }
            }
        }
    }
    neuron_times
}

/// What step 4 concludes.
struct Confidence {
    /// LP, PY, PD.
    per_neuron: [f64; 3],
    /// Share of LP-to-LP cycles in LP → PY → PD order.
    order_fraction: f64,
}

/// Step 4: per neuron, the share of cycles in LP → PY → PD order × how close it
/// comes to one burst per cycle × the cue agreement × how well its burst onsets
/// keep their phase in the reference cycle.
fn confidence(
    r: &Rhythm,
    mut neuron_times: [Vec<u64>; 3],
    agreement: f64,
    notes: &mut Vec<String>,
) -> Confidence {
    let ref_neuron = r.reference.neuron;
    let rate = r.rate;
    let mut neuron_onsets: Vec<(Label, u64)> = Vec::new();
    let mut bursts_of = [0usize; 3];
    let mut onset_locking = [1.0f64; 3];
    for (slot, neuron) in Label::NEURONS.into_iter().enumerate() {
        let t = &mut neuron_times[slot];
        t.sort_unstable();
        t.dedup();
        let b = isi_bursts(t, burst_max_isi(t, rate), 2);
        bursts_of[slot] = b.len();
        // A neuron's onsets keep their phase in the reference cycle from cycle
        // to cycle; a wrong unit's bursts start anywhere.
        if Some(neuron) != ref_neuron && !b.is_empty() {
            let o: Vec<u64> = b.iter().map(|b| b.onset).collect();
            onset_locking[slot] = locking(&o, &r.cycles).strength;
        }
        neuron_onsets.extend(b.iter().map(|b| (neuron, b.onset)));
    }
    let (in_order, spans) = cycles_in_order(&neuron_onsets);
    let order_fraction = in_order as f64 / spans.max(1) as f64;
    // Cycles the recording spans (the reference's, including dropped ones).
    let period_s = r.period_s;
    let span_cycles = match (r.onsets.first(), r.onsets.last()) {
        (Some(a), Some(b)) if period_s > 0.0 => ((b - a) as f64 / rate / period_s).max(1.0),
        _ => 1.0,
    };
    let mut confidence = [0.0; 3];
    for slot in 0..3 {
        // Fewer bursts than cycles is a neuron missed; more is one split or
        // made of noise.
        let per_cycle = bursts_of[slot] as f64 / span_cycles;
        let presence = per_cycle
            .min(1.0 / per_cycle.max(f64::MIN_POSITIVE))
            .min(1.0);
        let cue = if ref_neuron.is_some() { 1.0 } else { agreement };
        confidence[slot] = order_fraction * presence * cue * onset_locking[slot];
    }
    notes.push(format!(
        "{in_order} of {spans} LP-to-LP cycles of the mapped units in LP → PY → PD order ({:.1} %)",
        100.0 * order_fraction
    ));
    Confidence {
        per_neuron: confidence,
        order_fraction,
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    const RATE: f64 = 10_000.0;

    /// Spikes every `isi` ms from `start` for `dur` ms, every cycle of `period` ms.
    fn train(cycles: u64, period: u64, start: u64, dur: u64, isi: u64, amp: f32) -> UnitTrain {
        let mut times = Vec::new();
        for c in 0..cycles {
            let mut t = start;
            while t < start + dur {
                times.push((c * period + t) * 10);
                t += isi;
            }
        }
        UnitTrain {
            times,
            amplitude: amp,
        }
    }

    fn noise_train(n: usize, seed: u64) -> UnitTrain {
        let mut x = seed;
        let mut times: Vec<u64> = (0..n)
            .map(|_| {
                x = x
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (x >> 33) % 300_000
            })
            .collect();
        times.sort_unstable();
        UnitTrain {
            times,
            amplitude: 4.2,
        }
    }

    /// 30 cycles of 1 s: PD 0–300 ms, LP 400–600, PY 650–950 (two PY units).
    fn lvn_units(pd_amp: f32) -> Vec<UnitTrain> {
        vec![
            train(30, 1000, 400, 200, 25, 9.0),  // LP
            train(30, 1000, 652, 300, 22, 3.0),  // PY a
            noise_train(400, 7),                 // noise crossings
            train(30, 1000, 2, 300, 30, pd_amp), // PD on the lvn
            train(30, 1000, 660, 280, 27, 2.5),  // PY b
        ]
    }

    #[test]
    fn a_pd_electrode_fixes_the_neurons() {
        let pdn = vec![train(30, 1000, 0, 300, 30, 6.0)];
        let a = assign_units(
            &[
                (ElectrodeRole::Lvn, lvn_units(2.0)),
                (ElectrodeRole::Pdn, pdn),
            ],
            RATE,
        );
        assert_eq!(
            a.labels[0],
            vec![Label::Lp, Label::Py, Label::Noise, Label::Pd, Label::Py]
        );
        assert_eq!(a.labels[1], vec![Label::Pd]);
        assert!(a.min_confidence() > 0.9, "{a:?}");
        assert!((a.period_s - 1.0).abs() < 0.01);
    }

    #[test]
    fn the_lvn_alone_uses_order_amplitude_and_silence() {
        let a = assign_units(&[(ElectrodeRole::Lvn, lvn_units(2.0))], RATE);
        assert_eq!(
            a.labels[0],
            vec![Label::Lp, Label::Py, Label::Noise, Label::Pd, Label::Py],
            "{:?}",
            a.notes
        );
        assert!(a.min_confidence() > 0.9, "{a:?}");
    }

    #[test]
    fn disagreeing_cues_are_low_confidence() {
        // The PD units are now the largest: the amplitude cue names PD's group LP,
        // while the longest silence still precedes the true LP.
        let a = assign_units(&[(ElectrodeRole::Lvn, lvn_units(12.0))], RATE);
        assert!(a.min_confidence() <= 0.5, "{a:?}");
        assert!(
            a.notes.iter().any(|n| n.contains("disagree")),
            "{:?}",
            a.notes
        );
        // With the PD electrode the same units are mapped right, confidently.
        let pdn = vec![train(30, 1000, 0, 300, 30, 6.0)];
        let b = assign_units(
            &[
                (ElectrodeRole::Lvn, lvn_units(12.0)),
                (ElectrodeRole::Pdn, pdn),
            ],
            RATE,
        );
        assert_eq!(b.labels[0][3], Label::Pd);
        assert_eq!(b.labels[0][0], Label::Lp);
        assert!(b.min_confidence() > 0.9);
    }

    #[test]
    fn a_missing_neuron_has_zero_confidence() {
        // No PY at all.
        let lvn = vec![train(30, 1000, 400, 200, 25, 9.0), noise_train(300, 3)];
        let pdn = vec![train(30, 1000, 0, 300, 30, 6.0)];
        let a = assign_units(
            &[(ElectrodeRole::Lvn, lvn), (ElectrodeRole::Pdn, pdn)],
            RATE,
        );
        assert_eq!(a.labels[0], vec![Label::Lp, Label::Noise]);
        assert_eq!(a.confidence[1], 0.0);
        assert!(a.min_confidence() == 0.0);
    }

    struct Lcg(u64);
    impl Lcg {
        fn unit(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    /// What the real lvn + pdn recording of issue 20 shows: a variable period,
    /// PD's axons on the lvn, LP's large unit, PY as three small units each
    /// firing 5–12 spikes over about a third of the cycle plus stray spikes
    /// (weakly locked), one cluster mixing PD's lvn spikes with a PY unit, a
    /// sparse locked unit (about one spike a cycle) and noise crossings.
    /// Returns (lvn units, pdn spikes, true PY spike times).
    fn real_like_nerve(seed: u64) -> (Vec<UnitTrain>, Vec<UnitTrain>, Vec<u64>) {
        let mut r = Lcg(seed);
        let mut t0 = 0.0f64;
        let ms = |x: f64| (x * 10.0) as u64;
        let (mut lp, mut py, mut pd_lvn, mut pdn) = (vec![], vec![vec![]; 3], vec![], vec![]);
        let (mut sparse, mut noise) = (vec![], vec![]);
        let mut py_truth = vec![];
        for _ in 0..40 {
            let period = 1000.0 * (0.85 + 0.3 * r.unit());
            // PD 0–0.3, LP 0.35–0.6, PY 0.58–0.95 of the cycle.
            let mut t = 0.0;
            while t < 0.3 * period {
                pdn.push(ms(t0 + t));
                if r.unit() < 0.6 {
                    pd_lvn.push(ms(t0 + t + 2.0));
                }
                t += 18.0 + 6.0 * r.unit();
            }
            let mut t = 0.35 * period + 20.0 * r.unit();
            while t < 0.6 * period {
                lp.push(ms(t0 + t));
                t += 20.0 + 8.0 * r.unit();
            }
            for u in py.iter_mut() {
                let start = (0.58 + 0.06 * r.unit()) * period;
                let end = (0.9 + 0.05 * r.unit()) * period;
                let n = 5 + (r.unit() * 8.0) as usize;
                for _ in 0..n {
                    let t = ms(t0 + start + (end - start) * r.unit());
                    u.push(t);
                    py_truth.push(t);
                }
                // Stray spikes anywhere after PD's burst.
                for _ in 0..3 {
                    u.push(ms(t0 + (0.3 + 0.7 * r.unit()) * period));
                }
            }
            if r.unit() < 0.9 {
                sparse.push(ms(t0 + (0.75 + 0.05 * r.unit()) * period));
            }
            for _ in 0..6 {
                noise.push(ms(t0 + period * r.unit()));
            }
            t0 += period;
        }
        // The mixed cluster: PY unit 0 with PD's lvn axon spikes.
        let mut mixed = py[0].clone();
        mixed.extend(&pd_lvn);
        let sorted = |mut v: Vec<u64>| {
            v.sort_unstable();
            v.dedup();
            v
        };
        let unit = |v: Vec<u64>, amplitude: f32| UnitTrain {
            times: sorted(v),
            amplitude,
        };
        (
            vec![
                unit(lp, 14.0),
                unit(mixed, 4.5),
                unit(py[1].clone(), 4.0),
                unit(py[2].clone(), 3.6),
                unit(sparse, 5.0),
                unit(noise, 3.6),
            ],
            vec![unit(pdn, 8.0)],
            sorted(py_truth),
        )
    }

    #[test]
    fn py_is_found_from_weakly_locked_small_units_and_a_mixed_cluster_is_split_by_phase() {
        let (lvn, pdn, py_truth) = real_like_nerve(3);
        let pd_onsets: Vec<u64> = isi_bursts(&pdn[0].times, 1000, 2)
            .iter()
            .map(|b| b.onset)
            .collect();
        let a = assign_units(
            &[(ElectrodeRole::Lvn, lvn.clone()), (ElectrodeRole::Pdn, pdn)],
            RATE,
        );
        for n in &a.notes {
            eprintln!("{n}");
        }
        for u in &a.units {
            eprintln!("{u:?}");
        }
        assert_eq!(a.labels[0][0], Label::Lp, "{:?}", a.labels);
        // The small units are PY's; the mixed cluster is PD's or PY's, and noise is noise.
        assert_eq!(a.labels[0][2], Label::Py, "{:?}", a.labels);
        assert_eq!(a.labels[0][3], Label::Py, "{:?}", a.labels);
        assert!(
            matches!(a.labels[0][1], Label::Py | Label::Pd),
            "{:?}",
            a.labels
        );
        assert_eq!(a.labels[0][5], Label::Noise, "{:?}", a.labels);
        // The mixed cluster's table: PY where PY fires, never PY inside PD's burst.
        let t = a.tables[0][1].expect("the mixed cluster has a phase table");
        assert_eq!(t.label(0.8), Label::Py, "{t:?}");
        assert_ne!(t.label(0.1), Label::Py, "{t:?}");
        // Most true PY spikes get PY by their unit's table.
        let py_units = [1usize, 2, 3];
        let table_py = py_units.iter().filter_map(|&k| a.tables[0][k]).count();
        assert_eq!(table_py, 3);
        // Spike by spike, by the unit's table at the spike's phase (the reference
        // cycle from the pdn's bursts): most true PY spikes are PY, and no spike
        // the tables call PY is in PD's burst.
        let phase = |t: u64| -> Option<f64> {
            let i = pd_onsets.partition_point(|&o| o <= t);
            (i > 0 && i < pd_onsets.len())
                .then(|| (t - pd_onsets[i - 1]) as f64 / (pd_onsets[i] - pd_onsets[i - 1]) as f64)
        };
        let mut found = 0;
        let mut scored = 0;
        for &t in &py_truth {
            let Some(p) = phase(t) else { continue };
            scored += 1;
            let hit = py_units.iter().any(|&k| {
                lvn[k].times.binary_search(&t).is_ok()
                    && a.tables[0][k].is_some_and(|tb| tb.label(p) == Label::Py)
            });
            found += usize::from(hit);
        }
        assert!(
            found as f64 > 0.9 * scored as f64,
            "{found} of {scored} PY spikes"
        );
        for &k in &py_units {
            let tb = a.tables[0][k].unwrap();
            for &t in &lvn[k].times {
                if let Some(p) = phase(t) {
                    assert!(!(p < 0.25 && tb.label(p) == Label::Py), "unit {k} at {p}");
                }
            }
        }
        // Confident about every neuron, unlike the units that fire anywhere
        // (noise_units_alone_do_not_make_a_py: < 0.3).
        assert!(a.min_confidence() > 0.6, "{:?}", a.confidence);
    }

    #[test]
    fn noise_units_alone_do_not_make_a_py() {
        // LP and PD, and small units that fire anywhere: no PY, and PY's confidence says so.
        let (lvn, pdn, _) = real_like_nerve(5);
        let lvn = vec![lvn[0].clone(), noise_train(300, 11), noise_train(250, 12)];
        let a = assign_units(
            &[(ElectrodeRole::Lvn, lvn), (ElectrodeRole::Pdn, pdn)],
            RATE,
        );
        assert_eq!(a.labels[0][1], Label::Noise, "{:?}", a.notes);
        assert_eq!(a.labels[0][2], Label::Noise, "{:?}", a.notes);
        assert!(a.confidence[1] < 0.3, "{:?}", a.confidence);
    }

    #[test]
    fn a_fixed_unit_keeps_its_neuron_and_shapes_the_rest() {
        let (lvn, pdn, _) = real_like_nerve(3);
        let a = assign_units_with(
            &[(ElectrodeRole::Lvn, lvn), (ElectrodeRole::Pdn, pdn)],
            RATE,
            &[(0, 4, Label::Noise), (0, 2, Label::Py)],
        );
        assert_eq!(a.labels[0][4], Label::Noise);
        assert_eq!(a.labels[0][2], Label::Py);
        assert!(a.notes.iter().any(|n| n.contains("by hand")));
    }

    #[test]
    fn bursts_split_at_long_intervals() {
        let t = [0, 100, 200, 5000, 5100, 9000];
        let b = isi_bursts(&t, 500, 2);
        assert_eq!(b.len(), 2);
        assert_eq!((b[0].onset, b[0].offset, b[0].spikes), (0, 200, 3));
        let times = train(20, 1000, 0, 200, 25, 1.0).times;
        let m = burst_max_isi(&times, RATE);
        assert!(m > 250 && m < 4000, "{m}");
        assert!(otsu(&[1.0, 1.1, 0.9, 5.0, 5.1, 4.9]).unwrap() > 1.1);
    }
}
