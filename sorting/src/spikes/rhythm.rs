//! Per-cycle burst analysis of the lvn's units, and the per-spike decision it
//! trains: a unit's neuron may change with the phase of the reference cycle.
//!
//! Real nerves break a one-neuron-per-cluster map in two ways. PY is several
//! small units, each weakly locked, whose union bursts over about a third of the
//! cycle between LP's offset and PD's onset: found per cycle by burst detection
//! on the union of the candidate units (a minimum spike count and a maximum ISI,
//! as lab burst detection does), and a unit joins PY when its spikes fall inside
//! those bursts far more often than chance. And a cluster can hold two neurons
//! (PD's lvn axons with a PY unit of the same shape): each spike's label then
//! comes from its unit *and* its phase, through a table of [`PHASE_BINS`] bins
//! per unit learned from the spikes' per-cycle labels ([`PhaseTable`]).

use hybrot_algo::Label;

use super::assign::{burst_max_isi, isi_bursts, Burst};

/// Bins of the reference cycle in a unit's phase table.
pub const PHASE_BINS: usize = 20;

/// Fewest training spikes in a bin for it to name a neuron.
const MIN_BIN_SPIKES: usize = 3;

/// Reference cycles at the start of a recording the loop check leaves out.
const WARM_UP_CYCLES: usize = 2;

/// Farthest bin a sparse bin borrows its neuron from, each side.
const MAX_GAP_BINS: usize = 2;

/// A reference cycle: its burst's onset and offset, and the next onset.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Cycle {
    pub onset: u64,
    pub reference_offset: u64,
    pub next_onset: u64,
}

impl Cycle {
    /// Samples of the cycle outside the reference burst.
    pub fn free_len(&self) -> u64 {
        self.next_onset
            .saturating_sub(self.reference_offset.max(self.onset))
    }
}

/// The bin of a phase in [0, 1).
pub fn bin_of(phase: f64) -> usize {
    ((phase.rem_euclid(1.0) * PHASE_BINS as f64) as usize).min(PHASE_BINS - 1)
}

/// Per cycle, the burst of `times` (sorted) with the most spikes inside
/// `window(cycle)` (a half-open sample range), if it has `min_spikes` or more.
pub fn burst_per_cycle(
    times: &[u64],
    cycles: &[Cycle],
    window: impl Fn(usize, &Cycle) -> (u64, u64),
    max_isi: u64,
    min_spikes: usize,
) -> Vec<Option<Burst>> {
    cycles
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let (a, b) = window(i, c);
            let lo = times.partition_point(|&t| t < a);
            let hi = times.partition_point(|&t| t < b);
            isi_bursts(&times[lo..hi], max_isi, min_spikes)
                .into_iter()
                .max_by_key(|b| (b.spikes, std::cmp::Reverse(b.onset)))
        })
        .collect()
}

/// The max ISI of a union of units inside the windows: Otsu's split of its log
/// intervals (as for one neuron), so several small units firing together make
/// one burst.
pub fn union_max_isi(times: &[u64], rate: f64) -> u64 {
    burst_max_isi(times, rate)
}

/// How much a unit's free spikes prefer a neuron's bursts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Enrichment {
    /// Share of the unit's free spikes (in cycles) inside the bursts.
    pub inside: f64,
    /// Share of the cycles' free time the bursts cover (what noise would give).
    pub chance: f64,
    /// Spikes inside the bursts per cycle.
    pub inside_per_cycle: f64,
}

impl Enrichment {
    /// A unit that joins the neuron: mostly inside its bursts, well above chance,
    /// and often enough.
    pub fn joins(&self) -> bool {
        self.inside >= 0.6 && self.inside >= 1.4 * self.chance && self.inside_per_cycle >= 0.3
    }
}

/// [`Enrichment`] of `times` (sorted; only those `free` counts) in `bursts`.
pub fn enrichment(
    times: &[u64],
    free: impl Fn(u64) -> bool,
    cycles: &[Cycle],
    bursts: &[Option<Burst>],
) -> Enrichment {
    let (mut inside, mut total) = (0usize, 0usize);
    let (mut covered, mut free_time) = (0u64, 0u64);
    for (c, b) in cycles.iter().zip(bursts) {
        free_time += c.free_len();
        if let Some(b) = b {
            covered += b.offset.saturating_sub(b.onset).max(1);
        }
        let lo = times.partition_point(|&t| t < c.onset);
        let hi = times.partition_point(|&t| t < c.next_onset);
        for &t in &times[lo..hi] {
            if !free(t) {
                continue;
            }
            total += 1;
            if b.is_some_and(|b| t >= b.onset && t <= b.offset) {
                inside += 1;
            }
        }
    }
    Enrichment {
        inside: inside as f64 / total.max(1) as f64,
        chance: (covered as f64 / free_time.max(1) as f64).min(1.0),
        inside_per_cycle: inside as f64 / cycles.len().max(1) as f64,
    }
}

/// The burst of `bursts` (one per cycle) holding `t`, by cycle.
pub fn in_burst(t: u64, cycles: &[Cycle], bursts: &[Option<Burst>]) -> bool {
    let i = cycles.partition_point(|c| c.next_onset <= t);
    cycles.get(i).is_some_and(|c| t >= c.onset)
        && bursts
            .get(i)
            .copied()
            .flatten()
            .is_some_and(|b| t >= b.onset && t <= b.offset)
}

/// A unit's neuron per phase bin of the reference cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PhaseTable(pub [Label; PHASE_BINS]);

impl PhaseTable {
    /// The majority label of the training spikes of each bin (noise where no
    /// label has half of them). A bin where fewer than `MIN_BIN_SPIKES` fell
    /// says nothing by itself: it takes its neighbours' neuron when the nearest
    /// bins with evidence on both sides, at most `MAX_GAP_BINS` away, agree (a gap inside a neuron's stretch
    /// of the cycle must not silence it in another recording), else noise (a
    /// stretch no training spike reached is not widened). `None` when every
    /// bin is noise.
    pub fn learn(spikes: impl IntoIterator<Item = (f64, Label)>) -> Option<Self> {
        let mut counts = [[0usize; 4]; PHASE_BINS];
        for (phase, label) in spikes {
            counts[bin_of(phase)][label.as_u8() as usize] += 1;
        }
        let mut bins = [None; PHASE_BINS];
        for (bin, c) in bins.iter_mut().zip(counts) {
            let total: usize = c.iter().sum();
            if total < MIN_BIN_SPIKES {
                continue;
            }
            let mut label = Label::Noise;
            if let Some((l, &n)) = c.iter().enumerate().max_by_key(|(_, &n)| n) {
                if 2 * n >= total {
                    label = Label::from_u8(l as u8).unwrap_or(Label::Noise);
                }
            }
            *bin = Some(label);
        }
        let nearest = |from: usize, step: usize| -> Option<Label> {
            (1..=MAX_GAP_BINS).find_map(|d| bins[(from + d * step) % PHASE_BINS])
        };
        let mut out = [Label::Noise; PHASE_BINS];
        for (b, o) in out.iter_mut().enumerate() {
            *o = match bins[b] {
                Some(l) => l,
                None => match (nearest(b, PHASE_BINS - 1), nearest(b, 1)) {
                    (Some(l), Some(r)) if l == r => l,
                    _ => Label::Noise,
                },
            };
        }
        out.iter().any(|&l| l != Label::Noise).then_some(Self(out))
    }

    pub fn label(&self, phase: f64) -> Label {
        self.0[bin_of(phase)]
    }

    /// The bins as neuron names (the model file's form).
    pub fn names(&self) -> Vec<String> {
        self.0.iter().map(|l| l.name().to_string()).collect()
    }

    /// From the model file's names; `None` on a wrong length or name.
    pub fn from_names(names: &[String]) -> Option<Self> {
        if names.len() != PHASE_BINS {
            return None;
        }
        let mut bins = [Label::Noise; PHASE_BINS];
        for (b, n) in bins.iter_mut().zip(names) {
            *b = Label::from_name(n)?;
        }
        Some(Self(bins))
    }
}

/// What the closed loop would see of each neuron, from the trained sorter's
/// FSM events over the training recording (the same code as live): per
/// reference cycle, whether the neuron had exactly one event, and how locked
/// those events are to the cycle. A mapping that is wrong shows up here as
/// missed or doubled events or events at any phase, whatever the units' own
/// statistics said.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopCheck {
    /// Reference cycles scored.
    pub cycles: usize,
    /// LP, PY, PD: share of cycles with exactly one event of the neuron.
    pub one_event: [f64; 3],
    /// LP, PY, PD: vector strength of the events' phases in their cycles.
    pub locking: [f64; 3],
}

impl LoopCheck {
    /// Per neuron, `one_event × locking`.
    pub fn confidence(&self) -> [f64; 3] {
        std::array::from_fn(|i| self.one_event[i] * self.locking[i])
    }
}

/// Scores FSM onsets (neuron, sample; any order) against reference burst
/// onsets (sorted). Each cycle runs from a tenth of a period before one onset
/// to a tenth before the next, so the reference neuron's own event, decided a
/// few ms either side of its burst's onset, counts in its cycle.
pub fn loop_check(onsets: &[(Label, u64)], reference_onsets: &[u64]) -> LoopCheck {
    let mut counts = [0usize; 3];
    let mut sums = [(0.0f64, 0.0f64, 0usize); 3];
    // A reference burst split by a long interval would start a cycle in the
    // middle of one: an onset less than half the median period after the last
    // kept one is dropped.
    let mut gaps: Vec<u64> = reference_onsets
        .windows(2)
        .map(|w| w[1].saturating_sub(w[0]))
        .collect();
    gaps.sort_unstable();
    let half = gaps.get(gaps.len() / 2).map_or(0, |g| g / 2);
    let mut kept: Vec<u64> = Vec::with_capacity(reference_onsets.len());
    for &o in reference_onsets {
        if kept.last().is_none_or(|&k| o >= k + half) {
            kept.push(o);
        }
    }
    // The first cycles are the live sorter's warm-up (no phase before the
    // second reference burst, the FSM's first run): not what the loop sees.
    let cycles: Vec<(u64, u64)> = kept
        .get(WARM_UP_CYCLES.min(kept.len())..)
        .unwrap_or_default()
        .windows(2)
        .filter(|w| w[1] > w[0])
        .map(|w| {
            let lead = (w[1] - w[0]) / 10;
            (w[0].saturating_sub(lead), w[1].saturating_sub(lead))
        })
        .collect();
    let mut per_cycle = vec![[0usize; 3]; cycles.len()];
    for &(neuron, t) in onsets {
        let Some(slot) = neuron.as_u8().checked_sub(1).map(usize::from) else {
            continue;
        };
        let i = cycles.partition_point(|c| c.1 <= t);
        let Some(&(a, b)) = cycles.get(i) else {
            continue;
        };
        if t < a {
            continue;
        }
        per_cycle[i][slot] += 1;
        let phase = (t - a) as f64 / (b - a) as f64;
        let angle = std::f64::consts::TAU * phase;
        sums[slot].0 += angle.cos();
        sums[slot].1 += angle.sin();
        sums[slot].2 += 1;
    }
    for c in &per_cycle {
        for (n, &k) in counts.iter_mut().zip(c) {
            *n += usize::from(k == 1);
        }
    }
    let n = cycles.len().max(1) as f64;
    LoopCheck {
        cycles: cycles.len(),
        one_event: counts.map(|k| k as f64 / n),
        locking: sums.map(|(c, s, k)| {
            if k == 0 {
                0.0
            } else {
                (c * c + s * s).sqrt() / k as f64
            }
        }),
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    fn cycles(n: u64, period: u64, ref_len: u64) -> Vec<Cycle> {
        (0..n)
            .map(|i| Cycle {
                onset: i * period,
                reference_offset: i * period + ref_len,
                next_onset: (i + 1) * period,
            })
            .collect()
    }

    #[test]
    fn the_largest_burst_of_each_cycle_inside_its_window() {
        let c = cycles(2, 10_000, 3000);
        // Cycle 0: a 2-spike group then a 4-spike burst; cycle 1: spikes outside the window.
        let t = [4000, 4100, 6000, 6100, 6200, 6300, 12_000, 12_100, 12_200];
        let b = burst_per_cycle(
            &t,
            &c,
            |_, c| (c.reference_offset + 2000, c.next_onset),
            500,
            3,
        );
        assert_eq!(
            b[0].map(|b| (b.onset, b.offset, b.spikes)),
            Some((6000, 6300, 4))
        );
        assert_eq!(b[1], None);
    }

    #[test]
    fn enrichment_tells_a_bursting_unit_from_noise() {
        let c = cycles(20, 10_000, 3000);
        let bursts: Vec<Option<Burst>> = c
            .iter()
            .map(|c| {
                Some(Burst {
                    onset: c.onset + 6000,
                    offset: c.onset + 9000,
                    spikes: 10,
                })
            })
            .collect();
        // A unit firing 8 spikes in each burst and 1 outside.
        let mut unit: Vec<u64> = c
            .iter()
            .flat_map(|c| {
                (0..8)
                    .map(move |k| c.onset + 6100 + 350 * k)
                    .chain([c.onset + 4000])
            })
            .collect();
        unit.sort_unstable();
        let e = enrichment(&unit, |_| true, &c, &bursts);
        assert!(e.joins(), "{e:?}");
        // Evenly spread crossings: inside at the chance level (3000 of 7000 free samples).
        let noise: Vec<u64> = (0..2000).map(|k| k * 100 + 37).collect();
        let free = |t: u64| t % 10_000 >= 3000;
        let e = enrichment(&noise, free, &c, &bursts);
        assert!((e.chance - 3000.0 / 7000.0).abs() < 0.01, "{e:?}");
        assert!((e.inside - e.chance).abs() < 0.05, "{e:?}");
        assert!(!e.joins());
    }

    #[test]
    fn a_table_takes_each_bins_majority_and_round_trips() {
        let mut spikes = Vec::new();
        for k in 0..50 {
            spikes.push((0.05 + 0.001 * f64::from(k), Label::Pd));
            spikes.push((0.72, Label::Py));
        }
        spikes.push((0.72, Label::Noise));
        spikes.push((0.5, Label::Lp)); // one spike: too few for its bin
        let t = PhaseTable::learn(spikes.clone()).unwrap();
        assert_eq!(t.label(0.06), Label::Pd);
        assert_eq!(t.label(0.73), Label::Py);
        // Between PD's and PY's bins the neighbours disagree: noise.
        assert_eq!(t.label(0.5), Label::Noise);
        // A gap inside one neuron's stretch takes that neuron.
        let mut gappy: Vec<(f64, Label)> = Vec::new();
        for k in 0..10 {
            gappy.push((0.61 + 0.001 * f64::from(k), Label::Py));
            gappy.push((0.81 + 0.001 * f64::from(k), Label::Py));
        }
        let g = PhaseTable::learn(gappy).unwrap();
        assert_eq!(g.label(0.72), Label::Py);
        // A long stretch without evidence stays noise.
        assert_eq!(g.label(0.3), Label::Noise);
        assert_eq!(g.label(0.92), Label::Noise);
        assert_eq!(PhaseTable::from_names(&t.names()), Some(t));
        assert_eq!(PhaseTable::from_names(&t.names()[1..]), None);
        assert_eq!(PhaseTable::learn([(0.3, Label::Noise); 10]), None);
    }

    #[test]
    fn in_burst_finds_the_cycle() {
        let c = cycles(3, 10_000, 3000);
        let b = vec![
            None,
            Some(Burst {
                onset: 16_000,
                offset: 18_000,
                spikes: 5,
            }),
            None,
        ];
        assert!(in_burst(17_000, &c, &b));
        assert!(!in_burst(7_000, &c, &b));
        assert!(!in_burst(19_000, &c, &b));
        assert!(!in_burst(40_000, &c, &b));
    }

    #[test]
    fn the_loop_check_rewards_one_locked_event_per_cycle() {
        let reference: Vec<u64> = (0..21).map(|i| i * 10_000).collect();
        let mut onsets = Vec::new();
        for i in 0..20u64 {
            let o = i * 10_000;
            // PD a little before its reference onset, LP at 0.4, PY at 0.7.
            onsets.push((Label::Pd, (o + 10_000 - 20).min(200_000)));
            onsets.push((Label::Lp, o + 4000));
            onsets.push((Label::Py, o + 7000));
            // PY doubled in every other cycle; LP missing in a quarter.
            if i % 2 == 0 {
                onsets.push((Label::Py, o + 8500));
            }
        }
        onsets.retain(|&(l, t)| !(l == Label::Lp && (t / 10_000) % 4 == 0));
        let c = loop_check(&onsets, &reference);
        // The first two cycles are the warm-up.
        assert_eq!(c.cycles, 18);
        assert!((c.one_event[0] - 14.0 / 18.0).abs() < 1e-9, "{c:?}");
        assert!((c.one_event[1] - 0.5).abs() < 1e-9, "{c:?}");
        // PD's events just before each onset count in the cycle they start.
        assert!((c.one_event[2] - 1.0).abs() < 1e-9, "{c:?}");
        assert!(c.locking[0] > 0.99 && c.locking[2] > 0.99, "{c:?}");
        // Events at any phase are not locked.
        let scattered: Vec<(Label, u64)> = (0..20u64)
            .map(|i| (Label::Lp, i * 10_000 + (i * 3733) % 10_000))
            .collect();
        let s = loop_check(&scattered, &reference);
        assert!(s.locking[0] < 0.5, "{s:?}");
        assert!(s.confidence()[0] < 0.5, "{s:?}");
        assert_eq!(loop_check(&[], &reference).confidence(), [0.0; 3]);
        // A reference burst split in two does not split its cycle.
        let mut split = reference.clone();
        split.push(50_000 + 600);
        split.sort_unstable();
        assert_eq!(loop_check(&onsets, &split), c);
        assert_eq!(loop_check(&onsets, &[5]).cycles, 0);
    }
}
