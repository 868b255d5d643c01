//! The spike-level sorter: every spike of every electrode, detected, cut, projected
//! and assigned to a unit, and every unit to a neuron by the rhythm.
//!
//! - [`detect`]: high-pass, a threshold at k × the noise's MAD σ (tracked slowly),
//!   snippets aligned on the peak; one detector per electrode.
//! - [`units`]: principal components of the snippets and a Gaussian mixture whose
//!   number of units BIC chooses; live, the most probable unit of a spike.
//! - [`assign`]: units → neurons by burst structure and LP → PY → PD order, with a
//!   confidence per neuron.
//!
//! Electrodes have roles ([`ElectrodeRole`]): an lvn's spikes are clustered into
//! units; every spike of an electrode that sees one neuron (pdn, pyn, PD
//! intracellular) is that neuron's, and its bursts are the reference the lvn's
//! units are mapped by.
//!
//! [`SpikeSorter`] is the live classifier: one sample of every channel in, the
//! spikes whose snippets just completed out (`post_samples` after the peak), with
//! no allocation. Training ([`train_spikes`]) runs the same detectors over a whole
//! recording.

pub mod assign;
pub mod detect;
pub mod rhythm;
pub mod units;

use hybrot_algo::{ElectrodeRole, Label};
use serde::{Deserialize, Serialize};

use crate::SortError;
use assign::{assign_units_with, Assignment, CycleClock, PhaseWindow, UnitTrain};
use detect::{detect_all, ChannelDetector, DetectSettings, DetectedSpikes, MAX_SNIPPET};
use rhythm::PhaseTable;
use units::{fit_units, Candidate, Projection, UnitModel, MAX_COMPONENTS};

/// One electrode of a spike model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ElectrodeParams {
    /// Index into the pipeline's channels.
    pub channel: usize,
    /// That channel's name when the model was trained.
    pub channel_name: String,
    /// [`ElectrodeRole::name`].
    pub role: String,
    /// Detection threshold of this electrode, in noise σ.
    pub threshold_sd: f32,
    /// Noise σ of the filtered signal at the end of training (live detection
    /// starts from it, then tracks its own).
    pub noise_sd: f32,
    /// Features and units (lvn electrodes only).
    pub projection: Option<Projection>,
    pub units: Option<UnitModel>,
    /// On the reference electrode (one neuron): for this many samples after each
    /// of its spikes, lvn spikes labelled as another neuron are noise.
    #[serde(default)]
    pub hold_samples: Option<u64>,
    /// On the reference electrode: the cycle clock's burst max ISI and its
    /// starting period (samples).
    #[serde(default)]
    pub burst_max_isi_samples: Option<u64>,
    #[serde(default)]
    pub period_samples: Option<f64>,
}

impl ElectrodeParams {
    /// Units this electrode contributes to the model's classes.
    pub fn unit_count(&self) -> usize {
        self.units.as_ref().map_or(1, |u| u.units.len())
    }
}

/// The spike sorter's part of a model file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpikeSorterParams {
    pub detect: DetectSettings,
    pub electrodes: Vec<ElectrodeParams>,
    /// Where each neuron fires in the reference cycle (with a reference electrode).
    #[serde(default)]
    pub phase_windows: Vec<PhaseWindow>,
    /// Units whose neuron depends on the phase of the reference cycle; a unit
    /// listed here is decided by its table, spike by spike, not by its class's
    /// neuron and phase window.
    #[serde(default)]
    pub phase_tables: Vec<UnitPhaseTable>,
}

/// One unit's neuron per phase bin of the reference cycle
/// ([`rhythm::PHASE_BINS`] bins from the reference onset).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UnitPhaseTable {
    /// Index into the model's classes.
    pub class: usize,
    /// LP, PY, PD or noise, bin after bin.
    pub neurons: Vec<String>,
}

impl SpikeSorterParams {
    /// Total units (the model's classes, electrode after electrode).
    pub fn unit_count(&self) -> usize {
        self.electrodes
            .iter()
            .map(ElectrodeParams::unit_count)
            .sum()
    }

    pub fn validate(&self, n_classes: usize) -> Result<(), String> {
        self.detect.validate().map_err(|e| e.to_string())?;
        if self.electrodes.is_empty() {
            return Err("the spike sorter has no electrode".into());
        }
        let len = self.detect.snippet_len();
        for (i, e) in self.electrodes.iter().enumerate() {
            let Some(role) = ElectrodeRole::from_name(&e.role) else {
                return Err(format!("electrode {i}: unknown role \"{}\"", e.role));
            };
            if !(e.threshold_sd.is_finite()
                && (1.0..=detect::MAX_THRESHOLD_SD).contains(&e.threshold_sd))
            {
                return Err(format!(
                    "electrode {i}: threshold {} σ is not in [1, {}]",
                    e.threshold_sd,
                    detect::MAX_THRESHOLD_SD
                ));
            }
            if !(e.noise_sd.is_finite() && e.noise_sd > 0.0) {
                return Err(format!("electrode {i}: noise_sd {} is not > 0", e.noise_sd));
            }
            match (role, &e.projection, &e.units) {
                (ElectrodeRole::Lvn, Some(p), Some(u)) => {
                    p.validate(len).map_err(|m| format!("electrode {i}: {m}"))?;
                    u.validate(p.dims())
                        .map_err(|m| format!("electrode {i}: {m}"))?;
                }
                (ElectrodeRole::Lvn, _, _) => {
                    return Err(format!("electrode {i} (lvn) needs a projection and units"))
                }
                (ElectrodeRole::Unused, _, _) => {
                    return Err(format!("electrode {i} is \"unused\""))
                }
                (_, None, None) => {}
                _ => {
                    return Err(format!(
                        "electrode {i} ({role}) sees one neuron and has no units"
                    ))
                }
            }
        }
        if self.unit_count() != n_classes {
            return Err(format!(
                "{} units for {n_classes} classes",
                self.unit_count()
            ));
        }
        for t in &self.phase_tables {
            if t.class >= n_classes {
                return Err(format!("phase table of class {}: no such class", t.class));
            }
            if PhaseTable::from_names(&t.neurons).is_none() {
                return Err(format!(
                    "phase table of class {}: expected {} of LP, PY, PD, noise",
                    t.class,
                    rhythm::PHASE_BINS
                ));
            }
        }
        Ok(())
    }
}

/// A spike the live sorter classified.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SortedSpike {
    pub peak_sample: u64,
    /// The sample at which the spike's snippet completed (its label's decision).
    pub decided_sample: u64,
    /// Index into the model's electrodes.
    pub electrode: usize,
    /// Index into the model's classes.
    pub class: usize,
    pub label: Label,
    /// The spike's principal-component features (the first `dims`; none on an
    /// electrode without units).
    pub features: [f32; MAX_COMPONENTS],
    pub dims: usize,
}

#[derive(Debug, Clone)]
struct LiveElectrode {
    channel: usize,
    detector: ChannelDetector,
    projection: Option<Projection>,
    units: Option<UnitModel>,
    first_class: usize,
    /// The neuron an electrode that sees one neuron stands for, and its hold.
    reference: Option<(Label, u64)>,
    last_peak: Option<u64>,
    clock: Option<CycleClock>,
}

/// The live spike classifier (see the module docs).
#[derive(Debug, Clone)]
pub struct SpikeSorter {
    electrodes: Vec<LiveElectrode>,
    /// Phase window per label (indexed by `Label::as_u8`).
    windows: [Option<PhaseWindow>; 4],
    /// Per class: its phase table, if it has one.
    tables: Vec<Option<PhaseTable>>,
    classes: Vec<Label>,
    snippet: [f32; MAX_SNIPPET],
    features: [f32; MAX_COMPONENTS],
    channels: usize,
}

impl SpikeSorter {
    /// `classes`: the neuron of each unit, electrode after electrode.
    pub fn new(params: &SpikeSorterParams, classes: Vec<Label>) -> Result<Self, SortError> {
        params
            .validate(classes.len())
            .map_err(|m| SortError::data(format!("spike model: {m}")))?;
        let mut first_class = 0;
        let mut electrodes = Vec::new();
        for e in &params.electrodes {
            electrodes.push(LiveElectrode {
                channel: e.channel,
                detector: ChannelDetector::new(
                    DetectSettings {
                        threshold_sd: e.threshold_sd,
                        ..params.detect
                    },
                    Some(e.noise_sd),
                )?,
                projection: e.projection.clone(),
                units: e.units.clone(),
                first_class,
                reference: ElectrodeRole::from_name(&e.role)
                    .and_then(ElectrodeRole::sole_neuron)
                    .zip(e.hold_samples),
                last_peak: None,
                clock: e
                    .burst_max_isi_samples
                    .zip(e.period_samples)
                    .map(|(i, p)| CycleClock::new(i, p)),
            });
            first_class += e.unit_count();
        }
        let channels = params
            .electrodes
            .iter()
            .map(|e| e.channel + 1)
            .max()
            .unwrap_or(0);
        let mut windows: [Option<PhaseWindow>; 4] = Default::default();
        for w in &params.phase_windows {
            if let Some(l) = Label::from_name(&w.neuron) {
                windows[l.as_u8() as usize] = Some(w.clone());
            }
        }
        let mut tables = vec![None; classes.len()];
        for t in &params.phase_tables {
            if let Some(slot) = tables.get_mut(t.class) {
                *slot = PhaseTable::from_names(&t.neurons);
            }
        }
        Ok(Self {
            electrodes,
            windows,
            tables,
            classes,
            snippet: [0.0; MAX_SNIPPET],
            features: [0.0; MAX_COMPONENTS],
            channels,
        })
    }

    /// Channels a sample must have (the highest electrode channel + 1).
    pub fn channels_needed(&self) -> usize {
        self.channels
    }

    /// Samples from a peak to its decision.
    pub fn decision_delay_samples(&self) -> usize {
        self.electrodes
            .first()
            .map_or(0, |e| e.detector.settings().post_samples)
    }

    /// The current noise σ of each electrode.
    pub fn noise_sd(&self) -> impl Iterator<Item = Option<f32>> + '_ {
        self.electrodes.iter().map(|e| e.detector.sigma())
    }

    /// Whether an lvn spike at `peak` labelled `label` falls in a burst of another
    /// neuron's reference electrode (a reference spike less than its hold before).
    fn in_reference_burst(&self, label: Label, peak: u64) -> bool {
        self.electrodes
            .iter()
            .any(|r| match (r.reference, r.last_peak) {
                (Some((neuron, hold)), Some(last)) => {
                    neuron != label && label != Label::Noise && last < peak && last + hold >= peak
                }
                _ => false,
            })
    }

    /// The phase of `peak` in the reference cycle, once a reference onset is known.
    fn reference_phase(&self, peak: u64) -> Option<f64> {
        self.electrodes
            .iter()
            .find_map(|e| e.clock.as_ref())
            .and_then(|c| c.phase(peak))
    }

    /// An lvn spike's neuron: its unit's phase table where it has one (the
    /// neuron may change with the phase), else its class's neuron inside that
    /// neuron's phase window; inside another neuron's reference burst, noise.
    fn decide(&self, class: usize, peak: u64) -> Label {
        let own = self.classes.get(class).copied().unwrap_or(Label::Noise);
        let phase = self.reference_phase(peak);
        let label = match (self.tables.get(class).copied().flatten(), phase) {
            (Some(t), Some(p)) => t.label(p),
            _ => match (&self.windows[own.as_u8() as usize], phase) {
                (Some(w), Some(p)) if !w.contains(p) => Label::Noise,
                _ => own,
            },
        };
        if self.in_reference_burst(label, peak) {
            Label::Noise
        } else {
            label
        }
    }

    /// One normalised sample of every channel (`values[channel]`); `emit` gets
    /// each spike whose snippet completed at this sample. Allocates nothing.
    pub fn push(&mut self, sample: u64, values: &[f32], mut emit: impl FnMut(SortedSpike)) {
        for ei in 0..self.electrodes.len() {
            let e = &mut self.electrodes[ei];
            let Some(&x) = values.get(e.channel) else {
                continue;
            };
            let Some(d) = e.detector.push(sample, x) else {
                continue;
            };
            if e.reference.is_some() {
                e.last_peak = Some(d.peak_sample);
                if let Some(c) = e.clock.as_mut() {
                    c.push_reference(d.peak_sample);
                }
            }
            let (class, dims) = match (&e.projection, &e.units) {
                (Some(p), Some(u)) => {
                    let len = e.detector.settings().snippet_len();
                    e.detector.snippet(&d, &mut self.snippet[..len]);
                    let dims = p.dims();
                    p.project(&self.snippet[..len], &mut self.features[..dims]);
                    (e.first_class + u.classify(&self.features[..dims]).0, dims)
                }
                _ => (e.first_class, 0),
            };
            let label = if dims > 0 {
                self.decide(class, d.peak_sample)
            } else {
                self.classes.get(class).copied().unwrap_or(Label::Noise)
            };
            emit(SortedSpike {
                peak_sample: d.peak_sample,
                decided_sample: sample,
                electrode: ei,
                class,
                label,
                features: self.features,
                dims,
            });
        }
    }
}

/// Spike-sorter training settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpikeTrainOptions {
    pub detect: DetectSettings,
    /// Threshold (σ) on electrodes that see one neuron: their spikes are large
    /// (an intracellular PD spike, a pdn unit), and a noise crossing there would
    /// split a burst.
    pub single_neuron_threshold_sd: f32,
    /// Principal components per lvn snippet.
    pub components: usize,
    /// Most units per lvn.
    pub max_units: usize,
    /// Most spikes the mixture is fitted on (evenly spaced).
    pub max_points: usize,
    /// The FSM the confidence check runs the trained sorter through (the
    /// shipped configurations' 1 and 2 repeats).
    pub fsm: hybrot_algo::fsm::FsmParams,
}

/// Fewest reference onsets for a confidence (fewer: 0, "no rhythm").
const MIN_LOOP_CYCLES: usize = 5;

impl SpikeTrainOptions {
    pub fn for_rate(rate: f64) -> Self {
        Self {
            detect: DetectSettings::for_rate(rate),
            single_neuron_threshold_sd: 5.0,
            components: 3,
            max_units: 8,
            max_points: 6000,
            fsm: hybrot_algo::fsm::FsmParams::default(),
        }
    }
}

/// One electrode's training spikes and their units.
#[derive(Debug, Clone)]
pub struct ElectrodeSpikes {
    pub channel: usize,
    pub role: ElectrodeRole,
    pub spikes: DetectedSpikes,
    /// Unit of each spike (0 on an electrode without units).
    pub unit_of: Vec<usize>,
    /// BIC of each mixture tried (lvn only).
    pub candidates: Vec<Candidate>,
}

/// What training produced.
#[derive(Debug, Clone)]
pub struct SpikeTraining {
    pub params: SpikeSorterParams,
    /// Neuron of each unit (the model's classes).
    pub classes: Vec<Label>,
    pub assignment: Assignment,
    pub electrodes: Vec<ElectrodeSpikes>,
}

impl SpikeTraining {
    /// (electrode, unit within it) of each class.
    pub fn class_units(&self) -> Vec<(usize, usize)> {
        self.params
            .electrodes
            .iter()
            .enumerate()
            .flat_map(|(e, p)| (0..p.unit_count()).map(move |u| (e, u)))
            .collect()
    }
}

/// Each lvn class's neuron by the ground truth (`hybrot train --labels
/// truth`): the neuron most of its spikes are, a true spike within `tolerance`
/// samples of the detected peak; noise when fewer than half of its spikes are
/// any neuron's. `truth` is sorted by sample. Only for scoring what a perfect
/// per-unit map reaches: the result goes in as a person's map would.
pub fn classes_from_truth(
    t: &SpikeTraining,
    truth: &[(u64, Label)],
    tolerance: u64,
) -> Vec<(usize, Label)> {
    let mut out = Vec::new();
    for (class, (e, u)) in t.class_units().into_iter().enumerate() {
        let Some(el) = t.electrodes.get(e) else {
            continue;
        };
        if el.role != ElectrodeRole::Lvn {
            continue;
        }
        let mut counts = [0usize; 4];
        for (i, &peak) in el.spikes.peaks.iter().enumerate() {
            if el.unit_of.get(i) != Some(&u) {
                continue;
            }
            let lo = truth.partition_point(|&(s, _)| s + tolerance < peak);
            let nearest = truth[lo..]
                .iter()
                .take_while(|&&(s, _)| s <= peak + tolerance)
                .min_by_key(|&&(s, _)| s.abs_diff(peak));
            counts[nearest.map_or(0, |&(_, l)| l.as_u8() as usize)] += 1;
        }
        let total: usize = counts.iter().sum();
        let (best, n) = (1..4)
            .map(|l| (l, counts[l]))
            .max_by_key(|&(_, n)| n)
            .unwrap_or((0, 0));
        let neuron = if 2 * (total - counts[0]) >= total && n > 0 {
            Label::from_u8(best as u8).unwrap_or(Label::Noise)
        } else {
            Label::Noise
        };
        out.push((class, neuron));
    }
    out
}

/// The threshold (σ) between a clearly larger class of peaks and the rest:
/// Otsu's split of the log peak amplitudes, kept when the upper class's median
/// is at least 3 × the lower's.
fn spike_class_threshold(spikes: &DetectedSpikes) -> Option<f32> {
    let sigma = spikes.final_sigma?;
    let logs: Vec<f64> = spikes
        .peak_values
        .iter()
        .map(|v| f64::from(v.abs() / sigma).max(1e-6).ln())
        .collect();
    let split = assign::otsu(&logs)?;
    let med = |mut v: Vec<f64>| -> Option<f64> {
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied()
    };
    let lower = med(logs.iter().copied().filter(|&x| x < split).collect())?;
    let upper = med(logs.iter().copied().filter(|&x| x >= split).collect())?;
    (upper - lower >= 3f64.ln()).then(|| split.exp() as f32)
}

/// Trains the spike sorter on normalised channels `z[channel][i]` at `samples[i]`.
/// `roles[channel]` says what each channel records.
pub fn train_spikes(
    z: &[Vec<f32>],
    samples: &[u64],
    roles: &[ElectrodeRole],
    channel_names: &[String],
    opts: &SpikeTrainOptions,
) -> Result<SpikeTraining, SortError> {
    train_spikes_with(z, samples, roles, channel_names, opts, &[])
}

/// [`train_spikes`] with a person's corrections: `fixed` (class, neuron) sets
/// those units' neurons before the rhythm maps the rest, so the per-cycle
/// bursts and every unit's phase table follow the correction (a `--map`
/// applied spike by spike, not only to the class).
pub fn train_spikes_with(
    z: &[Vec<f32>],
    samples: &[u64],
    roles: &[ElectrodeRole],
    channel_names: &[String],
    opts: &SpikeTrainOptions,
    fixed: &[(usize, Label)],
) -> Result<SpikeTraining, SortError> {
    check_roles(roles, z.len())?;
    let rate = opts.detect.sample_rate_hz;
    let TrainedElectrodes {
        mut params,
        electrodes,
        trains,
    } = train_electrodes(z, samples, roles, channel_names, opts)?;
    let fixed_units = fixed_units(&trains, fixed)?;
    let mut assignment = assign_units_with(&trains, rate, &fixed_units);
    set_reference_clock(&mut params, &assignment);
    let classes: Vec<Label> = assignment.labels.iter().flatten().copied().collect();
    let phase_tables = phase_tables(&assignment);
    let params = SpikeSorterParams {
        detect: opts.detect,
        electrodes: params,
        phase_windows: assignment.phase_windows.clone(),
        phase_tables,
    };
    score_on_training(z, samples, &params, &classes, opts, &mut assignment)?;
    Ok(SpikeTraining {
        params,
        classes,
        assignment,
        electrodes,
    })
}

/// Refuses roles that cannot be sorted before any detection runs: without an
/// lvn or a one-neuron electrode nothing could be mapped to a neuron, and a
/// wrong `--roles` should fail at once, not after the detection.
fn check_roles(roles: &[ElectrodeRole], channels: usize) -> Result<(), SortError> {
    if roles.len() != channels {
        return Err(SortError::data(format!(
            "{} electrode roles for {} channels",
            roles.len(),
            channels
        )));
    }
    if !roles.contains(&ElectrodeRole::Lvn) && roles.iter().all(|r| r.sole_neuron().is_none()) {
        return Err(SortError::data(
            "no channel has a sorting role (lvn, pdn, pyn, pd-intracellular)",
        ));
    }
    Ok(())
}

/// Every used electrode's model, spikes and unit trains, in channel order: the
/// three lists stay index-aligned, which the class numbering relies on.
struct TrainedElectrodes {
    params: Vec<ElectrodeParams>,
    electrodes: Vec<ElectrodeSpikes>,
    trains: Vec<(ElectrodeRole, Vec<UnitTrain>)>,
}

/// Detects and clusters each used electrode on its own; the electrodes only
/// meet later, when the rhythm maps units to neurons.
fn train_electrodes(
    z: &[Vec<f32>],
    samples: &[u64],
    roles: &[ElectrodeRole],
    channel_names: &[String],
    opts: &SpikeTrainOptions,
) -> Result<TrainedElectrodes, SortError> {
    let mut params = Vec::new();
    let mut electrodes = Vec::new();
    let mut trains = Vec::new();
    for (channel, &role) in roles.iter().enumerate() {
        if role == ElectrodeRole::Unused {
            continue;
        }
        let Detection {
            spikes,
            threshold_sd,
            sigma,
        } = detect_electrode(&z[channel], samples, channel, role, opts)?;
        let Clustering {
            projection,
            units,
            unit_of,
            candidates,
        } = cluster_spikes(&spikes, role, opts)?;
        let n_units = units.as_ref().map_or(1, |u: &UnitModel| u.units.len());
        trains.push((role, unit_trains(&spikes, &unit_of, n_units, sigma)));
        params.push(ElectrodeParams {
            hold_samples: None,
            burst_max_isi_samples: None,
            period_samples: None,
            channel,
            channel_name: channel_names.get(channel).cloned().unwrap_or_default(),
            role: role.name().to_string(),
            threshold_sd,
            noise_sd: sigma,
            projection,
            units,
        });
        electrodes.push(ElectrodeSpikes {
            channel,
            role,
            spikes,
            unit_of,
            candidates,
        });
    }
    Ok(TrainedElectrodes {
        params,
        electrodes,
        trains,
    })
}

/// One electrode's detection: the threshold it ended with goes into the model,
/// because live detection must cut the same spikes.
struct Detection {
    spikes: DetectedSpikes,
    threshold_sd: f32,
    sigma: f32,
}

/// Detects one electrode's spikes, a single-neuron electrode at its own (higher)
/// threshold, since its spikes are large and a noise crossing would split a burst.
fn detect_electrode(
    z: &[f32],
    samples: &[u64],
    channel: usize,
    role: ElectrodeRole,
    opts: &SpikeTrainOptions,
) -> Result<Detection, SortError> {
    let threshold_sd = if role.sole_neuron().is_some() {
        opts.single_neuron_threshold_sd
    } else {
        opts.detect.threshold_sd
    };
    let detect = DetectSettings {
        threshold_sd,
        ..opts.detect
    };
    let mut spikes = detect_all(samples, z, detect)?;
    let mut threshold_sd = threshold_sd;
    if role.sole_neuron().is_some() {
        // An electrode with one neuron and little noise (an intracellular
        // membrane) crosses k σ on every wiggle of the slow wave: its spikes
        // are the upper class of the peak amplitudes, when there is one.
        if let Some(t) = spike_class_threshold(&spikes) {
            if t > threshold_sd {
                threshold_sd = t.min(detect::MAX_THRESHOLD_SD);
                spikes = detect_all(
                    samples,
                    z,
                    DetectSettings {
                        threshold_sd,
                        ..detect
                    },
                )?;
            }
        }
    }
    let sigma = spikes.final_sigma.ok_or_else(|| {
        SortError::data(format!(
            "channel {channel}: too short for a noise estimate ({} samples)",
            samples.len()
        ))
    })?;
    Ok(Detection {
        spikes,
        threshold_sd,
        sigma,
    })
}

/// An electrode's units: only an lvn sees several neurons and is clustered;
/// any other electrode is one unit holding every spike.
struct Clustering {
    projection: Option<Projection>,
    units: Option<UnitModel>,
    unit_of: Vec<usize>,
    candidates: Vec<Candidate>,
}

/// Clusters an lvn's snippets in principal-component space, the space the live
/// sorter classifies in, so training and the loop agree on each spike's unit.
fn cluster_spikes(
    spikes: &DetectedSpikes,
    role: ElectrodeRole,
    opts: &SpikeTrainOptions,
) -> Result<Clustering, SortError> {
    if role != ElectrodeRole::Lvn {
        return Ok(Clustering {
            projection: None,
            units: None,
            unit_of: vec![0; spikes.len()],
            candidates: Vec::new(),
        });
    }
    let p = Projection::fit(&spikes.snippets, spikes.snippet_len, opts.components)?;
    let mut f = vec![0.0f32; p.dims()];
    let features: Vec<Vec<f32>> = (0..spikes.len())
        .map(|i| {
            p.project(spikes.snippet(i), &mut f);
            f.clone()
        })
        .collect();
    let (u, cands) = fit_units(&features, opts.max_units, opts.max_points)?;
    let unit_of: Vec<usize> = features.iter().map(|x| u.classify(x).0).collect();
    Ok(Clustering {
        projection: Some(p),
        units: Some(u),
        unit_of,
        candidates: cands,
    })
}

/// Each unit's spike times and median amplitude: all the rhythm mapping needs
/// to tell LP, PY and PD apart.
fn unit_trains(
    spikes: &DetectedSpikes,
    unit_of: &[usize],
    n_units: usize,
    sigma: f32,
) -> Vec<UnitTrain> {
    (0..n_units)
        .map(|k| {
            let idx: Vec<usize> = (0..spikes.len()).filter(|&i| unit_of[i] == k).collect();
            let mut amps: Vec<f32> = idx
                .iter()
                .map(|&i| spikes.peak_values[i].abs() / sigma)
                .collect();
            amps.sort_by(f32::total_cmp);
            UnitTrain {
                times: idx.iter().map(|&i| spikes.peaks[i]).collect(),
                amplitude: amps.get(amps.len() / 2).copied().unwrap_or(0.0),
            }
        })
        .collect()
}

/// A person names classes by one flat index; the mapping works per (electrode,
/// unit). Classes are the units electrode after electrode (an electrode
/// without units counts as one).
fn fixed_units(
    trains: &[(ElectrodeRole, Vec<UnitTrain>)],
    fixed: &[(usize, Label)],
) -> Result<Vec<(usize, usize, Label)>, SortError> {
    let mut fixed_units = Vec::new();
    for &(class, neuron) in fixed {
        let mut first = 0;
        let mut found = None;
        for (e, (_, units)) in trains.iter().enumerate() {
            let n = units.len().max(1);
            if class < first + n {
                found = Some((e, class - first));
                break;
            }
            first += n;
        }
        let (e, k) = found.ok_or_else(|| {
            SortError::data(format!(
                "class {class} set by hand: the model has classes 0 to {}",
                first.saturating_sub(1)
            ))
        })?;
        fixed_units.push((e, k, neuron));
    }
    Ok(fixed_units)
}

/// The live cycle clock runs on the reference electrode, so its hold, burst ISI
/// and starting period are stored there. The reference electrode is the first
/// that sees one neuron (as in assign_units).
fn set_reference_clock(params: &mut [ElectrodeParams], assignment: &Assignment) {
    if let Some(p) = params.iter_mut().find(|p| {
        ElectrodeRole::from_name(&p.role)
            .and_then(ElectrodeRole::sole_neuron)
            .is_some()
    }) {
        p.hold_samples = assignment.reference_hold_samples;
        p.burst_max_isi_samples = assignment.reference_max_isi_samples;
        p.period_samples = assignment.reference_period_samples;
    }
}

/// The model keeps only the units whose neuron depends on the cycle's phase,
/// keyed by their flat class index, which counts every unit.
fn phase_tables(assignment: &Assignment) -> Vec<UnitPhaseTable> {
    let mut phase_tables = Vec::new();
    let mut class = 0;
    for e in &assignment.tables {
        for t in e {
            if let Some(t) = t {
                phase_tables.push(UnitPhaseTable {
                    class,
                    neurons: t.names(),
                });
            }
            class += 1;
        }
    }
    phase_tables
}

/// The confidence is what the loop would see: the trained sorter and the FSM
/// over the training recording, scored against the reference cycles. Too few
/// reference cycles give no evidence, hence zero confidence.
fn score_on_training(
    z: &[Vec<f32>],
    samples: &[u64],
    params: &SpikeSorterParams,
    classes: &[Label],
    opts: &SpikeTrainOptions,
    assignment: &mut Assignment,
) -> Result<(), SortError> {
    if assignment.reference_onsets.len() <= MIN_LOOP_CYCLES {
        assignment.confidence = [0.0; 3];
        return Ok(());
    }
    let sorter = SpikeSorter::new(params, classes.to_vec())?;
    let sorted = crate::train::sort_spike_samples(z, samples, sorter, opts.fsm);
    let onsets: Vec<(Label, u64)> = sorted
        .onsets
        .iter()
        .map(|o| (o.neuron, o.onset_sample))
        .collect();
    let check = rhythm::loop_check(&onsets, &assignment.reference_onsets);
    let c = check.confidence();
    let (in_order, spans) = hybrot_algo::invariants::cycles_in_order(&onsets);
    assignment.order_fraction = in_order as f64 / spans.max(1) as f64;
    assignment.notes.push(format!(
        "the trained sorter and the FSM over the training recording, per neuron LP / PY / PD: one event in {:.0} / {:.0} / {:.0} % of {} reference cycles, locking {:.2} / {:.2} / {:.2}; {in_order} of {spans} LP-to-LP cycles in LP → PY → PD order",
        100.0 * check.one_event[0],
        100.0 * check.one_event[1],
        100.0 * check.one_event[2],
        check.cycles,
        check.locking[0],
        check.locking[1],
        check.locking[2],
    ));
    if assignment.agreement < 1.0 {
        assignment.notes.push(format!(
            "confidence × {:.1}: the lvn's cues disagree on which group is LP",
            assignment.agreement
        ));
    }
    // A neuron's events can be one per cycle and locked while the map is
    // wrong (a group taken for PD that is PY, the real PD lost): the
    // pyloric order of all three, cycle by cycle, is the joint check.
    assignment.confidence = c.map(|x| x * assignment.order_fraction * assignment.agreement);
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use hybrot_preparation::synthetic::{PyloricGenerator, SyntheticParams};

    type Channels = (Vec<Vec<f32>>, Vec<u64>, Vec<(Label, u64)>);

    fn synthetic(seed: u64, seconds: usize) -> Channels {
        let r = PyloricGenerator::new(SyntheticParams {
            seed,
            ..SyntheticParams::default()
        })
        .unwrap()
        .record(seconds * 10_000);
        let idx: Vec<u64> = (0..r.extracellular.len() as u64).collect();
        let z = |v: &[f32]| {
            let m = v.iter().sum::<f32>() / v.len() as f32;
            let sd = (v.iter().map(|x| (x - m) * (x - m)).sum::<f32>() / v.len() as f32).sqrt();
            v.iter().map(|x| (x - m) / sd).collect::<Vec<f32>>()
        };
        let truth = r
            .truth
            .iter()
            .filter_map(|t| match *t {
                hybrot_preparation::synthetic::TruthRecord::Spike { neuron, sample } => {
                    Some((neuron, sample))
                }
                _ => None,
            })
            .collect();
        (vec![z(&r.extracellular), z(&r.intracellular)], idx, truth)
    }

    fn accuracy(sorted: &[SortedSpike], truth: &[(Label, u64)]) -> f64 {
        // Share of true spikes with a spike of their neuron within 1 ms.
        let mut hit = 0;
        for &(l, s) in truth {
            if sorted
                .iter()
                .any(|x| x.label == l && x.peak_sample.abs_diff(s) <= 10)
            {
                hit += 1;
            }
        }
        hit as f64 / truth.len().max(1) as f64
    }

    #[test]
    fn the_truth_maps_each_unit_to_the_neuron_most_of_its_spikes_are() {
        let (z, idx, truth) = synthetic(1, 30);
        let names = vec!["extracellular".to_string(), "intracellular".to_string()];
        let roles = [ElectrodeRole::Lvn, ElectrodeRole::PdIntracellular];
        let opts = SpikeTrainOptions::for_rate(10_000.0);
        let t = train_spikes(&z, &idx, &roles, &names, &opts).unwrap();
        let mut sorted: Vec<(u64, Label)> = truth.iter().map(|&(l, s)| (s, l)).collect();
        sorted.sort_unstable();
        let map = classes_from_truth(&t, &sorted, 10);
        // Every lvn class and only those (the intracellular is PD's by its role).
        let lvn_classes = t.params.electrodes[0].unit_count();
        assert_eq!(map.len(), lvn_classes, "{map:?}");
        assert!(map.iter().all(|&(c, _)| c < lvn_classes));
        // LP's units (the largest, unambiguous on this card) are LP by the truth
        // too; small units may differ (a PD axon the rhythm left as noise).
        for &(c, n) in &map {
            if t.classes[c] == Label::Lp {
                assert_eq!(n, Label::Lp, "class {c}: {map:?} against {:?}", t.classes);
            }
        }
        assert!(map.iter().any(|&(_, n)| n == Label::Lp));
        assert!(map.iter().any(|&(_, n)| n == Label::Py));
        // A truth with every spike shifted by 5 ms matches nothing: all noise.
        let far: Vec<(u64, Label)> = sorted.iter().map(|&(s, l)| (s + 50, l)).collect();
        assert!(classes_from_truth(&t, &far, 10)
            .iter()
            .all(|&(_, n)| n == Label::Noise));
        // Fed back as a complete map (`--labels truth`), every lvn class keeps
        // the truth's neuron; the intracellular stays PD's.
        let again = train_spikes_with(&z, &idx, &roles, &names, &opts, &map).unwrap();
        for &(c, n) in &map {
            assert_eq!(again.classes[c], n, "{:?}", again.classes);
        }
        assert_eq!(again.classes.last(), Some(&Label::Pd));
    }

    #[test]
    fn trains_on_one_seed_and_sorts_another_live() {
        let (z, idx, _) = synthetic(1, 40);
        let names = vec!["extracellular".to_string(), "intracellular".to_string()];
        let roles = [ElectrodeRole::Lvn, ElectrodeRole::PdIntracellular];
        let t = train_spikes(
            &z,
            &idx,
            &roles,
            &names,
            &SpikeTrainOptions::for_rate(10_000.0),
        )
        .unwrap();
        assert!(t.assignment.min_confidence() > 0.8, "{:?}", t.assignment);
        for n in Label::NEURONS {
            assert!(t.classes.contains(&n), "{:?}", t.classes);
        }
        let (z2, idx2, truth) = synthetic(2, 30);
        let mut live = SpikeSorter::new(&t.params, t.classes.clone()).unwrap();
        let mut out = Vec::new();
        let mut values = [0.0f32; 2];
        for i in 0..idx2.len() {
            values[0] = z2[0][i];
            values[1] = z2[1][i];
            live.push(idx2[i], &values, |s| out.push(s));
        }
        for s in &out {
            assert_eq!(
                s.decided_sample,
                s.peak_sample + live.decision_delay_samples() as u64
            );
        }
        for n in Label::NEURONS {
            let t: Vec<(Label, u64)> = truth.iter().copied().filter(|x| x.0 == n).collect();
            eprintln!(
                "{n}: {} true, recall {:.3}, sorted {}",
                t.len(),
                accuracy(&out, &t),
                out.iter().filter(|s| s.label == n).count()
            );
        }
        let acc = accuracy(&out, &truth);
        assert!(acc > 0.8, "{acc}");
    }

    /// An intracellular membrane: noise of 1e-4, bursts of spikes of 1 (about
    /// 10,000 σ after the high-pass) and, between them, fast synaptic potentials
    /// of -0.02 (a few hundred σ), as LP's inhibition gives the virtual
    /// preparation's PD. The synaptic potentials are not spikes: counted as
    /// such, they start bursts of their own and split every reference cycle.
    #[test]
    fn a_membranes_synaptic_potentials_are_not_its_spikes() {
        use rand::{Rng, SeedableRng};
        let rate = 10_000usize;
        let n = 30 * rate;
        let mut rng = rand::rngs::SmallRng::seed_from_u64(3);
        let mut x: Vec<f32> = (0..n)
            .map(|_| ((0..12).map(|_| rng.random::<f32>()).sum::<f32>() - 6.0) * 1e-4)
            .collect();
        let mut spikes = Vec::new();
        let mut psps = 0;
        for cycle in 0..(n / 13_000) {
            let onset = 2_000 + cycle * 13_000;
            // 40 spikes 7.5 ms apart, each a 1 ms triangle.
            for k in 0..40 {
                let at = onset + k * 75;
                for (j, v) in x[at..at + 10].iter_mut().enumerate() {
                    *v += 1.0 - (j as f32 - 5.0).abs() / 5.0;
                }
                spikes.push((at + 5) as u64);
            }
            // Six synaptic potentials 60 ms apart, half-way through the cycle:
            // a 0.5 ms fall, a 10 ms recovery.
            for k in 0..6 {
                let at = onset + 6_500 + k * 600;
                for j in 0..300 {
                    let g = if j < 5 {
                        j as f32 / 5.0
                    } else {
                        (-((j - 5) as f32) / 100.0).exp()
                    };
                    x[at + j] -= 0.02 * g;
                }
                psps += 1;
            }
        }
        let idx: Vec<u64> = (0..n as u64).collect();
        let opts = SpikeTrainOptions::for_rate(rate as f64);
        let d = detect_electrode(&x, &idx, 1, ElectrodeRole::PdIntracellular, &opts).unwrap();
        // Every spike and nothing else, at a threshold between the two.
        assert_eq!(
            d.spikes.peaks.len(),
            spikes.len(),
            "{psps} synaptic potentials"
        );
        for (found, &truth) in d.spikes.peaks.iter().zip(&spikes) {
            assert!(found.abs_diff(truth) <= 5, "{found} against {truth}");
        }
        assert!(d.threshold_sd > 50.0, "threshold {} σ", d.threshold_sd);
        // The model stores that threshold, and a model with it is valid.
        DetectSettings {
            threshold_sd: d.threshold_sd,
            ..opts.detect
        }
        .validate()
        .unwrap();
    }
}
