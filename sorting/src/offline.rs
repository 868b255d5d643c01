//! A recording re-sorted offline with the stages' own code: the window stage's
//! [`FrontEnd`], the classify stage's classifier (the threshold classifier per
//! sample, a trained sorter per window, or the spike sorter per spike) and the FSM
//! stage's [`SequenceFsm`] with its decision rule (a sample's label decides at that
//! sample, a window's label at the window's newest sample). `hybrot evaluate
//! --classifier`, `hybrot experiment falls --resort` and `hybrot train` use it, so
//! what they score is what the stages do; a test checks it against a replay
//! through the stage processes.
//!
//! The samples arrive one block at a time ([`FrontEndFeed`]) and each sorter
//! keeps only what a score needs ([`SortTrace`]: the label switches and the
//! onsets; [`QualityPoints`]: a bounded, evenly spaced share of the labelled
//! points for the silhouette), so an hour or twelve of samples cost the same
//! memory. The whole-array forms ([`front_end_of`], [`sort_threshold`], ...)
//! run the same sorters over a [`Replayed`] held in memory, for training.

use std::sync::Arc;

use hybrot_algo::features::FeatureExtractor;
use hybrot_algo::fsm::{FsmParams, Onset, SequenceFsm};
use hybrot_algo::switch_log::SwitchLog;
use hybrot_algo::threshold_calibration::{CalibratedThreshold, Calibration};
use hybrot_algo::{ElectrodeRole, Label};
use hybrot_analysis::cluster::{silhouette, subsample, ClusterQuality, SILHOUETTE_MAX_POINTS};
use hybrot_config::{Classify, Method, ModelKind, ModelMethod, Settings};
use hybrot_recording::{Recording, RecordingError, SamplesBlock};

use crate::frontend::{FrontEnd, Replayed, WindowSet};
use crate::kmeans::FeatureSet;
use crate::pipeline::{load_sorter, load_spike_sorter};
use crate::sorter::Sorter;
use crate::spikes::SpikeSorter;
use crate::train::OfflineSort;
use crate::{ModelFile, SortError};

/// What the silhouette of a window sorter is computed on.
pub const WINDOW_FEATURES: &str = "windows: ln energy, ln peak amplitude";
/// ...and of the spike sorter.
pub const SPIKE_FEATURES: &str = "lvn spikes: the spike sorter's principal components";

/// One normalised sample out of the front end, and the window it completed.
#[derive(Debug, Clone, Copy)]
pub struct Normalised<'a> {
    pub sample: u64,
    /// One z-score per pipeline channel.
    pub z: &'a [f32],
    /// The window completed at this sample (its newest sample is `sample`).
    pub window: Option<CompletedWindow<'a>>,
}

/// A window the front end completed.
#[derive(Debug, Clone, Copy)]
pub struct CompletedWindow<'a> {
    pub values: &'a [f32],
    /// The sample the window's maximum came from (the time its label speaks for).
    pub peak_sample: u64,
}

/// The window stage's front end fed sample blocks as a recording holds them: the
/// pipeline's channels taken by name, every sample index once (a sample at or
/// before one already fed is dropped, as a restarted pipeline's overlap is), gaps
/// left as gaps (they restart the window, as live).
#[derive(Debug, Clone)]
pub struct FrontEndFeed {
    front: FrontEnd,
    names: Vec<String>,
    /// The block channel of each pipeline channel, for the block names below.
    columns: Vec<usize>,
    columns_for: Option<Arc<[String]>>,
    x: Vec<f32>,
    z: Vec<f32>,
    window: Vec<f32>,
    next: u64,
    first_raw: Option<u64>,
    span: Option<(u64, u64)>,
    emitted: u64,
    windows: u64,
    rate: f64,
    calibration_samples: u64,
}

impl FrontEndFeed {
    /// The configured pipeline's front end.
    pub fn new(settings: &Settings) -> Result<Self, SortError> {
        let fe = settings.window.front_end;
        Ok(Self {
            front: FrontEnd::new(fe)?,
            names: settings.pipeline.channels.clone(),
            columns: Vec::new(),
            columns_for: None,
            x: vec![0.0; fe.channels],
            z: vec![0.0; fe.channels],
            window: vec![0.0; fe.window_samples],
            next: 0,
            first_raw: None,
            span: None,
            emitted: 0,
            windows: 0,
            rate: settings.pipeline.sample_rate_hz,
            calibration_samples: fe.calibration_samples,
        })
    }

    fn find_columns(&mut self, names: &Arc<[String]>) -> Result<(), SortError> {
        if self
            .columns_for
            .as_ref()
            .is_some_and(|n| Arc::ptr_eq(n, names) || **n == **names)
        {
            return Ok(());
        }
        self.columns = self
            .names
            .iter()
            .map(|n| {
                names.iter().position(|b| b == n).ok_or_else(|| {
                    SortError::data(format!(
                        "the recording has no channel \"{n}\" (it has {:?})",
                        names.iter().collect::<Vec<_>>()
                    ))
                })
            })
            .collect::<Result<_, _>>()?;
        self.columns_for = Some(names.clone());
        Ok(())
    }

    /// Feeds one block; `each` sees every normalised sample (none while the
    /// normaliser calibrates). An error of `each` ends the block with it.
    pub fn push_block(
        &mut self,
        b: &SamplesBlock,
        each: &mut dyn FnMut(Normalised<'_>) -> Result<(), SortError>,
    ) -> Result<(), SortError> {
        self.find_columns(&b.names)?;
        let mut columns: [&[f32]; 8] = [&[]; 8];
        if self.columns.len() > columns.len() {
            return Err(SortError::data("more than 8 pipeline channels"));
        }
        for (slot, &c) in columns.iter_mut().zip(&self.columns) {
            *slot = b.channel(c).unwrap_or(&[]);
        }
        let columns = &columns[..self.columns.len()];
        let n = columns
            .iter()
            .map(|c| c.len())
            .min()
            .unwrap_or(0)
            .min(b.count as usize);
        for i in 0..n {
            let sample = b.first_sample + i as u64;
            if sample < self.next {
                continue;
            }
            self.next = sample + 1;
            for (x, column) in self.x.iter_mut().zip(columns) {
                *x = column[i];
            }
            self.first_raw.get_or_insert(sample);
            let Some(completed) =
                self.front
                    .push_sample(sample, &self.x, &mut self.z, &mut self.window)
            else {
                continue;
            };
            self.emitted += 1;
            self.span = Some(self.span.map_or((sample, sample), |(a, _)| (a, sample)));
            let window = completed.map(|info| {
                self.windows += 1;
                CompletedWindow {
                    values: &self.window,
                    peak_sample: info.peak_sample,
                }
            });
            each(Normalised {
                sample,
                z: &self.z,
                window,
            })?;
        }
        Ok(())
    }

    /// The first sample fed (the normaliser's calibration starts there).
    pub fn first_raw_sample(&self) -> Option<u64> {
        self.first_raw
    }

    /// The first and the last normalised sample.
    pub fn normalised_span(&self) -> Option<(u64, u64)> {
        self.span
    }

    /// Normalised samples so far.
    pub fn normalised(&self) -> u64 {
        self.emitted
    }

    /// `Err` as [`front_end_of`] refuses: no samples, or no window after the
    /// normaliser's calibration.
    pub fn check_enough(&self) -> Result<(), SortError> {
        if self.first_raw.is_none() {
            return Err(SortError::data(
                "the recording has no /acq/samples to train or evaluate on",
            ));
        }
        if self.windows == 0 {
            return Err(SortError::data(format!(
                "the recording is too short: no window after the {} s normaliser calibration",
                self.calibration_samples as f64 / self.rate
            )));
        }
        Ok(())
    }
}

/// The sample blocks of a recording held in memory, in sample order (what
/// [`hybrot_recording::RunSampleStream`] yields from a file).
pub fn recorded_blocks(
    rec: &Recording,
) -> impl Iterator<Item = Result<SamplesBlock, RecordingError>> + '_ {
    let mut order: Vec<usize> = (0..rec.samples.len()).collect();
    order.sort_by_key(|&i| rec.samples[i].first_sample);
    let mut names: Option<Arc<[String]>> = None;
    order.into_iter().map(move |i| {
        let b = SamplesBlock::from_record(rec.samples[i].clone(), names.as_ref());
        names = Some(b.names.clone());
        Ok(b)
    })
}

/// What a sorter's labels leave for a score: the switches (a label and the sample
/// it starts at, one entry per change, as
/// [`hybrot_analysis::evaluate::switches`] makes them) and the FSM's onsets;
/// every label only when asked for (training, tests).
#[derive(Debug, Clone, Default)]
pub struct SortTrace {
    pub switches: SwitchLog,
    pub onsets: Vec<Onset>,
    /// Labels given.
    pub labels: u64,
    every_label: Option<Vec<(u64, Label)>>,
}

impl SortTrace {
    fn new(keep_labels: bool) -> Self {
        Self {
            every_label: keep_labels.then(Vec::new),
            ..Self::default()
        }
    }

    fn label(&mut self, sample: u64, label: Label) {
        self.labels += 1;
        self.switches.push_change(label, sample);
        if let Some(all) = &mut self.every_label {
            all.push((sample, label));
        }
    }

    /// As an [`OfflineSort`]; its labels are empty unless kept.
    pub fn into_offline_sort(self) -> OfflineSort {
        OfflineSort {
            labels: self.every_label.unwrap_or_default(),
            onsets: self.onsets,
        }
    }
}

/// The points a sorter labelled with a neuron (noise left out: it is not a unit),
/// in its own feature space, for the silhouette: every one up to
/// 2 × [`SILHOUETTE_MAX_POINTS`], then every 2nd, 4th, ... (the stride doubles
/// each time the store fills), so the store stays bounded, evenly spaced in
/// time and the same on every run; the silhouette then takes its usual
/// [`subsample`] of them.
#[derive(Debug, Clone, Default)]
pub struct QualityPoints {
    dims: usize,
    values: Vec<f32>,
    units: Vec<usize>,
    stride: u64,
    seen: u64,
    labelled: usize,
}

impl QualityPoints {
    pub fn new() -> Self {
        Self {
            stride: 1,
            ..Self::default()
        }
    }

    /// A labelled point; one of another dimension than the first is ignored.
    pub fn push(&mut self, features: &[f32], label: Label) {
        if label == Label::Noise || features.is_empty() {
            return;
        }
        if self.dims == 0 {
            self.dims = features.len();
        }
        if features.len() != self.dims {
            return;
        }
        self.labelled += 1;
        if !features.iter().all(|v| v.is_finite()) {
            return;
        }
        if self.seen.is_multiple_of(self.stride) {
            self.values.extend_from_slice(features);
            self.units.push(usize::from(label.as_u8()));
        }
        self.seen += 1;
        if self.units.len() >= 2 * SILHOUETTE_MAX_POINTS {
            let d = self.dims;
            let mut kept = 0;
            for j in (0..self.units.len()).step_by(2) {
                self.units[kept] = self.units[j];
                self.values.copy_within(j * d..(j + 1) * d, kept * d);
                kept += 1;
            }
            self.units.truncate(kept);
            self.values.truncate(kept * d);
            self.stride *= 2;
        }
    }

    /// The units' silhouette; `None` with fewer than two units.
    pub fn quality(&self, feature_space: &str) -> Option<ClusterQuality> {
        if self.dims == 0 {
            return None;
        }
        let points: Vec<&[f32]> = self.values.chunks_exact(self.dims).collect();
        let s = silhouette(&points, &self.units)?;
        let mut present = self.units.clone();
        present.sort_unstable();
        present.dedup();
        Some(ClusterQuality {
            feature_space: feature_space.into(),
            points: self.labelled,
            points_used: subsample(points.len()).len(),
            units: present.len(),
            silhouette: s,
        })
    }
}

/// The threshold classifier, as the classify stage runs it, and the FSM.
#[derive(Debug, Clone)]
pub struct ThresholdSort {
    classifier: CalibratedThreshold,
    fsm: SequenceFsm,
    extracellular: usize,
    intracellular: usize,
    pub trace: SortTrace,
}

impl ThresholdSort {
    pub fn new(settings: &Settings, keep_labels: bool) -> Result<Self, SortError> {
        let Some(t) = &settings.classify.threshold else {
            return Err(SortError::data(
                "the threshold classifier needs two electrodes, and this pipeline has one channel",
            ));
        };
        let channels = settings.pipeline.channels.len();
        if t.extracellular_channel >= channels || t.intracellular_channel >= channels {
            return Err(SortError::data(
                "the threshold classifier needs the extracellular and intracellular channels",
            ));
        }
        Ok(Self {
            classifier: CalibratedThreshold::new(t.calibration)?,
            fsm: SequenceFsm::new(settings.fsm.params),
            extracellular: t.extracellular_channel,
            intracellular: t.intracellular_channel,
            trace: SortTrace::new(keep_labels),
        })
    }

    /// One normalised sample: its label decides at that sample.
    pub fn push(&mut self, sample: u64, z: &[f32]) {
        let (Some(&e), Some(&i)) = (z.get(self.extracellular), z.get(self.intracellular)) else {
            return;
        };
        let label = self.classifier.classify(e, i);
        self.trace.label(sample, label);
        if let Some(onset) = self.fsm.push(label, sample, 0) {
            self.trace.onsets.push(onset);
        }
    }

    /// The calibration (`None` while the recording is inside its span).
    pub fn calibration(&self) -> Option<Calibration> {
        self.classifier.calibration().copied()
    }
}

/// A trained window sorter (k-means or MLP) and the FSM.
#[derive(Debug)]
pub struct WindowSort {
    sorter: Sorter,
    fsm: SequenceFsm,
    features: Option<(FeatureExtractor, QualityPoints)>,
    pub trace: SortTrace,
}

impl WindowSort {
    /// `quality`: also keep the windows' (ln energy, ln peak amplitude) for the
    /// silhouette.
    pub fn new(
        sorter: Sorter,
        fsm: FsmParams,
        window_len: usize,
        quality: bool,
        keep_labels: bool,
    ) -> Result<Self, SortError> {
        Ok(Self {
            sorter,
            fsm: SequenceFsm::new(fsm),
            features: if quality {
                Some((FeatureExtractor::new(window_len)?, QualityPoints::new()))
            } else {
                None
            },
            trace: SortTrace::new(keep_labels),
        })
    }

    /// One window, complete at `end_sample`: its label speaks for its peak and is
    /// decided at its newest sample, as live.
    pub fn push(
        &mut self,
        window: &[f32],
        peak_sample: u64,
        end_sample: u64,
    ) -> Result<Label, SortError> {
        let label = self.sorter.classify(window)?;
        self.trace.label(peak_sample, label);
        if let Some(onset) = self.fsm.push_decided(label, peak_sample, 0, end_sample, 0) {
            self.trace.onsets.push(onset);
        }
        if let Some((fx, points)) = &mut self.features {
            let f = FeatureSet::Log.vector(&fx.extract(window)?);
            points.push(&f[..2], label);
        }
        Ok(label)
    }

    pub fn quality(&self) -> Option<ClusterQuality> {
        self.features
            .as_ref()
            .and_then(|(_, p)| p.quality(WINDOW_FEATURES))
    }
}

/// The spike sorter and the FSM: each spike's label speaks for its peak and is
/// decided when its snippet completes, as live; noise spikes give no label.
#[derive(Debug)]
pub struct SpikeSort {
    sorter: SpikeSorter,
    fsm: SequenceFsm,
    quality: Option<QualityPoints>,
    values: [f32; 8],
    pub trace: SortTrace,
}

impl SpikeSort {
    pub fn new(sorter: SpikeSorter, fsm: FsmParams, quality: bool, keep_labels: bool) -> Self {
        Self {
            sorter,
            fsm: SequenceFsm::new(fsm),
            quality: quality.then(QualityPoints::new),
            values: [0.0; 8],
            trace: SortTrace::new(keep_labels),
        }
    }

    pub fn push(&mut self, sample: u64, z: &[f32]) {
        let n = z.len().min(self.values.len());
        self.values[..n].copy_from_slice(&z[..n]);
        let (trace, fsm, quality) = (&mut self.trace, &mut self.fsm, &mut self.quality);
        self.sorter.push(sample, &self.values[..n], |s| {
            if let Some(q) = quality.as_mut() {
                q.push(&s.features[..s.dims], s.label);
            }
            // As live: a noise spike is no label (it would break the FSM's wait
            // for a neuron's second spike).
            if s.label == Label::Noise {
                return;
            }
            trace.label(s.peak_sample, s.label);
            if let Some(onset) = fsm.push_decided(s.label, s.peak_sample, 0, s.decided_sample, 0) {
                trace.onsets.push(onset);
            }
        });
    }

    pub fn quality(&self) -> Option<ClusterQuality> {
        self.quality
            .as_ref()
            .and_then(|p| p.quality(SPIKE_FEATURES))
    }
}

/// The configured pipeline's sorter, whichever it is (boxed: one per pass, and
/// the sorters differ in size by hundreds of bytes).
#[derive(Debug)]
pub enum OfflineSorter {
    Threshold(Box<ThresholdSort>),
    Windows(Box<WindowSort>),
    Spikes(Box<SpikeSort>),
}

impl OfflineSorter {
    /// The sorter `settings` configure, its model loaded with every check its
    /// stage makes (a spike model with the roles it was trained with, see
    /// [`with_model_roles`]). `quality`: keep the points for the silhouette.
    pub fn configured(
        settings: &Settings,
        quality: bool,
        keep_labels: bool,
    ) -> Result<Self, SortError> {
        Ok(match &settings.classify.method {
            Method::Threshold => {
                Self::Threshold(Box::new(ThresholdSort::new(settings, keep_labels)?))
            }
            Method::Model(m) if m.kind == ModelKind::Spikes => {
                let settings = &with_model_roles(settings, m)?;
                let (sorter, _) = load_spike_sorter(settings, m)?;
                Self::Spikes(Box::new(SpikeSort::new(
                    sorter,
                    settings.fsm.params,
                    quality,
                    keep_labels,
                )))
            }
            Method::Model(m) => {
                let (sorter, _) = load_sorter(settings, m)?;
                Self::Windows(Box::new(WindowSort::new(
                    sorter,
                    settings.fsm.params,
                    settings.window.front_end.window_samples,
                    quality,
                    keep_labels,
                )?))
            }
        })
    }

    /// One normalised sample (and the window it completed).
    pub fn push(&mut self, n: &Normalised<'_>) -> Result<(), SortError> {
        match self {
            Self::Threshold(s) => s.push(n.sample, n.z),
            Self::Spikes(s) => s.push(n.sample, n.z),
            Self::Windows(s) => {
                if let Some(w) = &n.window {
                    s.push(w.values, w.peak_sample, n.sample)?;
                }
            }
        }
        Ok(())
    }

    pub fn trace(&self) -> &SortTrace {
        match self {
            Self::Threshold(s) => &s.trace,
            Self::Windows(s) => &s.trace,
            Self::Spikes(s) => &s.trace,
        }
    }

    fn trace_mut(&mut self) -> &mut SortTrace {
        match self {
            Self::Threshold(s) => &mut s.trace,
            Self::Windows(s) => &mut s.trace,
            Self::Spikes(s) => &mut s.trace,
        }
    }

    /// Hands over the label switches, leaving none: the evaluation scores
    /// them without a second copy (a long run's largest array).
    pub fn take_switches(&mut self) -> SwitchLog {
        std::mem::take(&mut self.trace_mut().switches)
    }

    /// Hands over the FSM's onsets, leaving none (as [`Self::take_switches`]).
    pub fn take_onsets(&mut self) -> Vec<Onset> {
        std::mem::take(&mut self.trace_mut().onsets)
    }

    pub fn into_trace(self) -> SortTrace {
        match self {
            Self::Threshold(s) => s.trace,
            Self::Windows(s) => s.trace,
            Self::Spikes(s) => s.trace,
        }
    }

    /// The units' silhouette (`None` for the threshold classifier: it labels
    /// samples, not points in a feature space).
    pub fn quality(&self) -> Option<ClusterQuality> {
        match self {
            Self::Threshold(_) => None,
            Self::Windows(s) => s.quality(),
            Self::Spikes(s) => s.quality(),
        }
    }
}

/// What one pass over a recording's samples gives an evaluation.
#[derive(Debug)]
pub struct OfflinePass {
    /// The first sample fed (the normaliser's calibration starts there).
    pub first_raw_sample: u64,
    /// The first and the last normalised sample.
    pub span: (u64, u64),
    /// The configured sorter, when asked for.
    pub sorter: Option<OfflineSorter>,
    /// The threshold classifier as a reference, when asked for.
    pub reference: Option<ThresholdSort>,
}

/// Runs the front end over `blocks` once, feeding the configured sorter (with
/// `sort`, its silhouette's points with `quality`) and the threshold classifier
/// as a reference (with `reference`). Memory holds one block, the switches and
/// onsets, and the bounded [`QualityPoints`]. A block that fails to read ends
/// the pass with its error.
pub fn run_pass(
    blocks: &mut dyn Iterator<Item = Result<SamplesBlock, RecordingError>>,
    settings: &Settings,
    sort: bool,
    quality: bool,
    reference: bool,
) -> Result<OfflinePass, SortError> {
    let mut feed = FrontEndFeed::new(settings)?;
    let mut sorter = if sort {
        Some(OfflineSorter::configured(settings, quality, false)?)
    } else {
        None
    };
    let mut threshold = if reference {
        Some(ThresholdSort::new(settings, false)?)
    } else {
        None
    };
    for block in blocks {
        let block = block.map_err(|e| SortError::data(format!("reading the samples: {e}")))?;
        feed.push_block(&block, &mut |n| {
            if let Some(s) = &mut sorter {
                s.push(&n)?;
            }
            if let Some(t) = &mut threshold {
                t.push(n.sample, n.z);
            }
            Ok(())
        })?;
    }
    feed.check_enough()?;
    Ok(OfflinePass {
        first_raw_sample: feed.first_raw_sample().unwrap_or(0),
        span: feed.normalised_span().unwrap_or((0, 0)),
        sorter,
        reference: threshold,
    })
}

/// What [`front_end_of_blocks`] keeps of the front end's output besides the
/// sample indices: what a training needs and no more (the windows are twice the
/// samples at the thesis's half-window hop).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Keep {
    /// The z-scores (the spike sorter, threshold labels).
    pub z: bool,
    /// The windows (k-means, the MLP).
    pub windows: bool,
}

impl Keep {
    pub const ALL: Keep = Keep {
        z: true,
        windows: true,
    };
}

/// At most `limit` normalised samples of `blocks` (all with `None`) through the
/// window stage's front end, held in memory as `keep` says (training). The
/// blocks after the limit are not read.
pub fn front_end_of_blocks(
    blocks: &mut dyn Iterator<Item = Result<SamplesBlock, RecordingError>>,
    settings: &Settings,
    limit: Option<u64>,
    keep: Keep,
) -> Result<Replayed, SortError> {
    let mut feed = FrontEndFeed::new(settings)?;
    let channels = settings.pipeline.channels.len();
    let mut out = Replayed {
        z: vec![Vec::new(); if keep.z { channels } else { 0 }],
        windows: WindowSet {
            window_len: settings.window.front_end.window_samples,
            ..WindowSet::default()
        },
        ..Replayed::default()
    };
    let limit = limit.unwrap_or(u64::MAX);
    for block in blocks {
        if feed.normalised() >= limit {
            break;
        }
        let block = block.map_err(|e| SortError::data(format!("reading the samples: {e}")))?;
        let mut taken = feed.normalised();
        feed.push_block(&block, &mut |n| {
            if taken >= limit {
                return Ok(());
            }
            taken += 1;
            out.samples.push(n.sample);
            for (column, &z) in out.z.iter_mut().zip(n.z) {
                column.push(z);
            }
            if let Some(w) = n.window.filter(|_| keep.windows) {
                out.windows.values.extend_from_slice(w.values);
                out.windows.peak_samples.push(w.peak_sample);
                out.windows.end_samples.push(n.sample);
            }
            Ok(())
        })?;
    }
    feed.check_enough()?;
    if keep.windows && out.windows.is_empty() {
        return Err(SortError::data(
            "no window in the span read: give a longer training span",
        ));
    }
    Ok(out)
}

/// The recording's raw samples through the window stage's front end.
pub fn front_end_of(rec: &Recording, settings: &Settings) -> Result<Replayed, SortError> {
    front_end_of_blocks(&mut recorded_blocks(rec), settings, None, Keep::ALL)
}

/// The threshold classifier's label of every replayed sample.
pub fn threshold_labels(replayed: &Replayed, classify: &Classify) -> Result<Vec<Label>, SortError> {
    threshold_labels_calibrated(replayed, classify).map(|(labels, _)| labels)
}

/// The threshold classifier's label of every replayed sample, as the classify stage
/// labels them (the same [`CalibratedThreshold`]: noise over the calibration span when
/// a threshold is `"auto"`), and the calibration (`None` when the recording ends
/// inside the span).
pub fn threshold_labels_calibrated(
    replayed: &Replayed,
    classify: &Classify,
) -> Result<(Vec<Label>, Option<Calibration>), SortError> {
    let Some(t) = &classify.threshold else {
        return Err(SortError::data(
            "the threshold classifier needs two electrodes, and this pipeline has one channel",
        ));
    };
    let (Some(e), Some(i)) = (
        replayed.z.get(t.extracellular_channel),
        replayed.z.get(t.intracellular_channel),
    ) else {
        return Err(SortError::data(
            "the threshold classifier needs the extracellular and intracellular channels",
        ));
    };
    let mut c = CalibratedThreshold::new(t.calibration)?;
    let labels = e.iter().zip(i).map(|(&e, &i)| c.classify(e, i)).collect();
    Ok((labels, c.calibration().copied()))
}

/// The replayed samples' z-scores at `i`, one per channel, into `out`.
fn z_at<'a>(replayed: &Replayed, i: usize, out: &'a mut [f32; 8]) -> &'a [f32] {
    let n = replayed.z.len().min(out.len());
    for (v, z) in out.iter_mut().zip(&replayed.z) {
        *v = z[i];
    }
    &out[..n]
}

/// The threshold classifier and the FSM over the replayed samples: one label
/// per sample, each deciding at its own sample.
pub fn sort_threshold(replayed: &Replayed, settings: &Settings) -> Result<OfflineSort, SortError> {
    let mut sort = ThresholdSort::new(settings, true)?;
    let mut z = [0.0f32; 8];
    for (i, &sample) in replayed.samples.iter().enumerate() {
        sort.push(sample, z_at(replayed, i, &mut z));
    }
    Ok(sort.trace.into_offline_sort())
}

/// A trained sorter and the FSM over the replayed windows.
pub fn sort_model(
    replayed: &Replayed,
    settings: &Settings,
    m: &ModelMethod,
) -> Result<OfflineSort, SortError> {
    if m.kind == ModelKind::Spikes {
        let settings = &with_model_roles(settings, m)?;
        let (sorter, _) = load_spike_sorter(settings, m)?;
        return Ok(crate::train::sort_spike_samples(
            &replayed.z,
            &replayed.samples,
            sorter,
            settings.fsm.params,
        ));
    }
    let (sorter, _) = load_sorter(settings, m)?;
    crate::train::sort_windows(&replayed.windows, sorter, settings.fsm.params)
}

/// Offline, a spike model sorts with the electrode roles it was trained with
/// (`hybrot train --roles`), whatever the recording's configuration says: the
/// roles only steer the spike sorter, and its channel names and pipeline are
/// still checked. A live stage keeps refusing a model whose roles differ.
pub fn with_model_roles(settings: &Settings, m: &ModelMethod) -> Result<Settings, SortError> {
    let model = ModelFile::load(&m.path)?;
    let mut out = settings.clone();
    if let Some(params) = model.sorter.spike_params() {
        let mut roles = vec![ElectrodeRole::Unused; settings.pipeline.channels.len()];
        for e in &params.electrodes {
            if let (Some(slot), Some(role)) =
                (roles.get_mut(e.channel), ElectrodeRole::from_name(&e.role))
            {
                *slot = role;
            }
        }
        out.classify.electrode_roles = roles;
    }
    Ok(out)
}

/// The recording sorted as the configured pipeline sorts it.
pub fn sort_recording(rec: &Recording, settings: &Settings) -> Result<OfflineSort, SortError> {
    let replayed = front_end_of(rec, settings)?;
    match &settings.classify.method {
        Method::Threshold => sort_threshold(&replayed, settings),
        Method::Model(m) => sort_model(&replayed, settings, m),
    }
}

/// The recording's burst onsets: the recorded `/fsm/events`, or (with
/// `resort`, or when it holds none) its samples (`blocks`, read only then)
/// sorted offline as the configured pipeline sorts them; with where they came
/// from.
pub fn burst_onsets(
    rec: &Recording,
    blocks: &mut dyn Iterator<Item = Result<SamplesBlock, RecordingError>>,
    settings: &Settings,
    resort: bool,
) -> Result<(Vec<Onset>, &'static str), SortError> {
    if !resort && !rec.events.is_empty() {
        let onsets = rec
            .events
            .iter()
            .filter_map(|e| {
                Some(Onset {
                    neuron: Label::NEURONS.into_iter().find(|l| l.name() == e.neuron)?,
                    onset_sample: e.onset_sample,
                    decided_sample: e.decided_sample,
                    onset_t_ns: e.t_acq_onset_ns,
                    decided_t_ns: e.t_acq_ns,
                })
            })
            .collect();
        return Ok((onsets, "recorded /fsm/events"));
    }
    let pass = run_pass(blocks, settings, true, false, false)?;
    let onsets = pass
        .sorter
        .map(|s| s.into_trace().onsets)
        .unwrap_or_default();
    Ok((onsets, "offline sort of /acq/samples"))
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use hybrot_preparation::synthetic::{PyloricGenerator, SyntheticParams};
    use hybrot_recording::SamplesRecord;

    /// `seconds` of the synthetic preparation as recorded blocks of `per` samples.
    fn synthetic_recording(seconds: f64, per: usize) -> Recording {
        let n = (seconds * 10_000.0) as usize;
        let r = PyloricGenerator::new(SyntheticParams::default())
            .unwrap()
            .record(n);
        let mut rec = Recording::default();
        for start in (0..n).step_by(per) {
            let end = (start + per).min(n);
            let mut channels = std::collections::BTreeMap::new();
            channels.insert(
                "extracellular".to_string(),
                r.extracellular[start..end].to_vec(),
            );
            channels.insert(
                "intracellular".to_string(),
                r.intracellular[start..end].to_vec(),
            );
            rec.samples.push(SamplesRecord {
                first_sample: start as u64,
                count: (end - start) as u32,
                t_first_ns: start as u64 * 100_000,
                t_acq_ns: (end - 1) as u64 * 100_000,
                channels,
            });
        }
        rec
    }

    #[test]
    fn the_streamed_pass_gives_the_whole_array_sort_switch_for_switch() {
        let settings = Settings::default();
        let rec = synthetic_recording(40.0, 500);
        let whole = sort_recording(&rec, &settings).unwrap();
        let pass = run_pass(&mut recorded_blocks(&rec), &settings, true, false, true).unwrap();
        let trace = pass.sorter.unwrap().into_trace();
        assert_eq!(
            trace.switches,
            hybrot_analysis::evaluate::switches(whole.labels.iter().copied())
        );
        assert_eq!(trace.onsets, whole.onsets);
        assert!(trace.onsets.len() > 20, "{} onsets", trace.onsets.len());
        assert_eq!(trace.labels, whole.labels.len() as u64);
        // The reference is the same threshold classifier.
        assert_eq!(pass.reference.unwrap().trace.switches, trace.switches);
        let replayed = front_end_of(&rec, &settings).unwrap();
        assert_eq!(
            pass.span,
            (replayed.samples[0], *replayed.samples.last().unwrap())
        );
        assert_eq!(pass.first_raw_sample, 0);
    }

    #[test]
    fn overlapping_and_reordered_blocks_are_fed_once_in_order() {
        let settings = Settings::default();
        let rec = synthetic_recording(30.0, 700);
        let mut messy = rec.clone();
        // A restarted recorder's history: a block again, cut differently, and out of order.
        let mut again = rec.samples[10].clone();
        again.first_sample += 100;
        for c in again.channels.values_mut() {
            c.drain(..100);
        }
        again.count -= 100;
        messy.samples.push(again);
        messy.samples.reverse();
        let a = sort_recording(&rec, &settings).unwrap();
        let b = run_pass(&mut recorded_blocks(&messy), &settings, true, false, false).unwrap();
        assert_eq!(b.sorter.unwrap().into_trace().onsets, a.onsets);
    }

    #[test]
    fn a_limited_front_end_stops_reading_at_its_limit() {
        let settings = Settings::default();
        let rec = synthetic_recording(30.0, 1000);
        let whole = front_end_of(&rec, &settings).unwrap();
        let mut read = 0;
        let mut blocks = recorded_blocks(&rec).inspect(|_| read += 1);
        let part = front_end_of_blocks(&mut blocks, &settings, Some(50_000), Keep::ALL).unwrap();
        assert_eq!(part.samples.len(), 50_000);
        assert_eq!(part.samples[..], whole.samples[..50_000]);
        assert_eq!(part.z[1][..], whole.z[1][..50_000]);
        assert!(
            read < rec.samples.len(),
            "read {read} of {} blocks",
            rec.samples.len()
        );
    }

    #[test]
    fn a_missing_channel_or_too_few_samples_are_named() {
        let settings = Settings::default();
        let mut rec = synthetic_recording(1.0, 500);
        let e = run_pass(&mut recorded_blocks(&rec), &settings, true, false, false).unwrap_err();
        assert!(e.to_string().contains("too short"), "{e}");
        for b in &mut rec.samples {
            b.channels.remove("intracellular");
        }
        let e = run_pass(&mut recorded_blocks(&rec), &settings, true, false, false).unwrap_err();
        assert!(
            e.to_string().contains("no channel \"intracellular\""),
            "{e}"
        );
        let e = run_pass(
            &mut recorded_blocks(&Recording::default()),
            &settings,
            true,
            false,
            false,
        )
        .unwrap_err();
        assert!(e.to_string().contains("no /acq/samples"), "{e}");
    }

    #[test]
    fn quality_points_stay_bounded_evenly_spaced_and_leave_noise_out() {
        let mut q = QualityPoints::new();
        let n = 100_000usize;
        // Units fire in bursts (here of 7 spikes), as a preparation's do; a
        // strict LP, PY, LP, PY alternation would alias with any fixed stride.
        for i in 0..n {
            let unit = (i / 7) % 3;
            let label = [Label::Lp, Label::Py, Label::Noise][unit];
            q.push(
                &[unit as f32 * 100.0 + (i % 5) as f32, i as f32 * 1e-4],
                label,
            );
        }
        assert!(q.units.len() <= 2 * SILHOUETTE_MAX_POINTS);
        assert!(q.units.len() >= SILHOUETTE_MAX_POINTS);
        // Evenly spaced in time: the kept points' second coordinate steps alike.
        let t: Vec<f32> = q.values.chunks_exact(2).map(|p| p[1]).collect();
        let steps: Vec<f32> = t.windows(2).map(|w| w[1] - w[0]).collect();
        assert!(steps.iter().all(|&d| d > 0.0), "time order kept");
        assert!(
            t[0] < 0.01 && *t.last().unwrap() > 9.0,
            "{} .. {}",
            t[0],
            t.last().unwrap()
        );
        let quality = q.quality("test").unwrap();
        assert_eq!(quality.points, (0..n).filter(|i| (i / 7) % 3 != 2).count());
        assert_eq!(quality.units, 2);
        assert_eq!(quality.points_used, SILHOUETTE_MAX_POINTS);
        // Two units 100 apart, each 6 wide: well separated.
        assert!(quality.silhouette > 0.9, "{}", quality.silhouette);
        let mut only_noise = QualityPoints::new();
        only_noise.push(&[1.0, 2.0], Label::Noise);
        assert!(only_noise.quality("test").is_none());
    }
}
