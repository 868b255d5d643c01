//! The spike sorter trained on the first seconds of a live run, then switched to
//! without restarting anything (`hybrot up --classifier spikes --train-for SECS`).
//!
//! [`LiveTrainer`] is the whole decision: it collects the first `train_samples`
//! normalised samples of every channel, hands them to a worker thread that trains
//! the spike sorter exactly as `hybrot train --classifier spikes` does
//! ([`train_spike_model`]), judges the class map's confidence against the
//! minimum, and then either switches to the trained [`SpikeSorter`] or refuses to
//! (for the rest of the run). Until it has switched it labels nothing: without
//! labels the FSM makes no events, control sends no commands and the injected
//! current stays at zero. So a model whose class map is doubtful never drives
//! current into a neuron.
//!
//! The stage calls [`LiveTrainer::push`] for every sample and
//! [`LiveTrainer::poll`] once per block; neither blocks (training runs on the
//! worker), and after the switch `push` is the sorter's allocation-free `push`.
//! Time is passed in (`now_ns`, and a clock for the worker's duration), so the
//! machine is tested without a pipeline.

use std::thread::JoinHandle;

use crossbeam_channel::{Receiver, TryRecvError};
use hybrot_algo::{ElectrodeRole, Label};
use serde::{Deserialize, Serialize};

use crate::model::{ModelFile, PipelineSignature};
use crate::spike_report::{confidence_by_neuron, low_confidence};
use crate::spikes::{SortedSpike, SpikeSorter, SpikeTraining};
use crate::train::train_spike_model;
use crate::SortError;

/// Shortest and longest training span `hybrot up --train-for` accepts, s: below
/// 5 s there are too few cycles (about 1 s each) to map units to neurons; above
/// an hour the collected samples alone take gigabytes.
pub const TRAIN_FOR_RANGE_S: std::ops::RangeInclusive<f64> = 5.0..=3600.0;

/// What a live training needs to know about the pipeline.
#[derive(Debug, Clone, PartialEq)]
pub struct LiveTrainingSettings {
    /// Normalised samples to train on (per channel).
    pub train_samples: usize,
    /// Lowest confidence of every neuron that is switched to.
    pub min_confidence: f64,
    /// Role of each pipeline channel (`classify.spikes.roles`).
    pub roles: Vec<ElectrodeRole>,
    pub channel_names: Vec<String>,
    pub signature: PipelineSignature,
    /// Written into the model's `training.recording` (what it was trained on).
    pub recording: String,
}

impl LiveTrainingSettings {
    pub fn validate(&self) -> Result<(), SortError> {
        if self.train_samples == 0 {
            return Err(SortError::data("live training: no samples to train on"));
        }
        if !(0.0..=1.0).contains(&self.min_confidence) {
            return Err(SortError::data(format!(
                "live training: minimum confidence {} is not in [0, 1]",
                self.min_confidence
            )));
        }
        if self.roles.len() != self.channel_names.len() {
            return Err(SortError::data(format!(
                "live training: {} electrode roles for {} channels",
                self.roles.len(),
                self.channel_names.len()
            )));
        }
        Ok(())
    }
}

/// Where a live training is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Phase {
    /// Collecting the training samples (no labels).
    Collecting,
    /// The worker is training (no labels).
    Training,
    /// The trained sorter labels the samples.
    Switched,
    /// The model was refused (low confidence, or training failed): no labels for
    /// the rest of the run.
    Refused,
}

impl Phase {
    pub fn name(self) -> &'static str {
        match self {
            Phase::Collecting => "collecting",
            Phase::Training => "training",
            Phase::Switched => "switched",
            Phase::Refused => "refused",
        }
    }
}

/// The state of a live training as the recording shows it (`/classify/training`)
/// and as a restarted classify stage takes it over.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainingStatus {
    pub phase: Phase,
    /// First and last sample of the training data (last: 0 until collected).
    pub train_first_sample: u64,
    pub train_last_sample: u64,
    /// CLOCK_MONOTONIC ns: collection complete (training began), model trained,
    /// trained sorter in use; 0 until then (switched: 0 when refused).
    pub training_started_ns: u64,
    pub trained_ns: u64,
    pub switched_ns: u64,
    /// First sample the trained sorter labelled; `None` until switched.
    pub switched_sample: Option<u64>,
    /// Confidence of LP, PY, PD (0 until trained).
    pub confidence: [f64; 3],
    pub min_confidence: f64,
    /// Why the model was refused (empty otherwise).
    pub reason: String,
}

impl TrainingStatus {
    fn collecting(first_sample: u64, min_confidence: f64) -> Self {
        Self {
            phase: Phase::Collecting,
            train_first_sample: first_sample,
            train_last_sample: 0,
            training_started_ns: 0,
            trained_ns: 0,
            switched_ns: 0,
            switched_sample: None,
            confidence: [0.0; 3],
            min_confidence,
            reason: String::new(),
        }
    }

    /// Training time, s (0 before the model is trained).
    pub fn training_s(&self) -> f64 {
        self.trained_ns.saturating_sub(self.training_started_ns) as f64 * 1e-9
    }
}

impl hybrot_algo::persistent::Persistent for TrainingStatus {
    const VERSION: u32 = 1;

    /// A training's span runs forwards once collected.
    fn is_usable(&self) -> bool {
        self.train_last_sample == 0 || self.train_last_sample >= self.train_first_sample
    }
}

/// Whether `roles` give a live training something to sort: an lvn, or an
/// electrode that sees one neuron alone (pdn, pyn, PD intracellular).
pub fn has_sorting_role(roles: &[ElectrodeRole]) -> bool {
    roles
        .iter()
        .any(|r| *r == ElectrodeRole::Lvn || r.sole_neuron().is_some())
}

/// Whether a trained model is switched to.
#[derive(Debug, Clone, PartialEq)]
pub enum Verdict {
    Accept,
    /// The neurons below the minimum, with their confidence.
    Refuse(Vec<(Label, f64)>),
}

/// Accepts a model only when every neuron's confidence reaches `min` (a neuron
/// no class stands for has 0); the same rule `hybrot train` applies.
pub fn verdict(model: &ModelFile, min: f64) -> Verdict {
    let low = low_confidence(model, min);
    if low.is_empty() {
        Verdict::Accept
    } else {
        Verdict::Refuse(low)
    }
}

/// What the worker hands to the stage's hook (report, picture, model file)
/// before the switch; the hook runs on the worker thread.
#[derive(Debug)]
pub struct Trained<'a> {
    pub model: &'a ModelFile,
    pub training: &'a SpikeTraining,
    pub verdict: &'a Verdict,
}

/// The hook: `Err` refuses the model (e.g. it could not be written, so a
/// restarted stage could not take it over).
pub type TrainedHook = Box<dyn FnOnce(&Trained<'_>) -> Result<(), String> + Send>;

/// The worker's answer.
struct WorkerResult {
    trained_ns: u64,
    confidence: [f64; 3],
    outcome: Result<SpikeSorter, String>,
}

enum State {
    Waiting,
    Collecting {
        z: Vec<Vec<f32>>,
        samples: Vec<u64>,
    },
    Training {
        result: Receiver<WorkerResult>,
        worker: Option<JoinHandle<()>>,
    },
    Switched(Box<SpikeSorter>),
    Refused,
}

/// The live training's state machine (see the module docs).
pub struct LiveTrainer {
    settings: LiveTrainingSettings,
    state: State,
    status: TrainingStatus,
    /// A change of status the stage has not yet been told of.
    changed: bool,
    hook: Option<TrainedHook>,
    clock: fn() -> u64,
    worker_setup: Option<fn()>,
}

impl std::fmt::Debug for LiveTrainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveTrainer")
            .field("status", &self.status)
            .finish_non_exhaustive()
    }
}

impl LiveTrainer {
    /// A training that starts collecting at the first sample pushed. `clock`
    /// stamps the worker's end of training (CLOCK_MONOTONIC ns in the stage).
    pub fn new(
        settings: LiveTrainingSettings,
        hook: TrainedHook,
        clock: fn() -> u64,
    ) -> Result<Self, SortError> {
        settings.validate()?;
        let status = TrainingStatus::collecting(0, settings.min_confidence);
        Ok(Self {
            settings,
            state: State::Waiting,
            status,
            changed: false,
            hook: Some(hook),
            clock,
            worker_setup: None,
        })
    }

    /// `setup` runs first on the worker thread (the stage moves it off its
    /// pinned CPU and lowers its priority there).
    pub fn with_worker_setup(mut self, setup: fn()) -> Self {
        self.worker_setup = Some(setup);
        self
    }

    /// A restarted stage's takeover of a decided training: `sorter` is the
    /// trained model loaded again (for a switched status; `None` for a refused
    /// one). A status still collecting or training cannot be taken over (the
    /// samples died with the process): `None`, and the stage trains anew.
    pub fn resume(
        settings: LiveTrainingSettings,
        status: TrainingStatus,
        sorter: Option<SpikeSorter>,
    ) -> Option<Self> {
        let state = match (status.phase, sorter) {
            (Phase::Switched, Some(s)) => State::Switched(Box::new(s)),
            (Phase::Refused, _) => State::Refused,
            _ => return None,
        };
        Some(Self {
            settings,
            state,
            status,
            changed: false,
            hook: None,
            clock: || 0,
            worker_setup: None,
        })
    }

    pub fn status(&self) -> &TrainingStatus {
        &self.status
    }

    pub fn phase(&self) -> Phase {
        self.status.phase
    }

    /// Channels a sample must carry.
    pub fn channels_needed(&self) -> usize {
        match &self.state {
            State::Switched(s) => s.channels_needed(),
            _ => self.settings.roles.len(),
        }
    }

    /// One normalised sample of every channel. Collecting: kept; training or
    /// refused: dropped; switched: sorted, and `emit` gets each spike decided at
    /// this sample (the sorter's `push`, allocation-free).
    pub fn push(&mut self, sample: u64, values: &[f32], emit: impl FnMut(SortedSpike)) {
        match &mut self.state {
            State::Switched(sorter) => sorter.push(sample, values, emit),
            State::Training { .. } | State::Refused => {}
            State::Waiting => {
                let n = self.settings.roles.len();
                let cap = self.settings.train_samples;
                // Reserved once, so collecting does not reallocate per sample.
                let mut z: Vec<Vec<f32>> = (0..n).map(|_| Vec::with_capacity(cap)).collect();
                let mut samples = Vec::with_capacity(cap);
                Self::keep(&mut z, &mut samples, sample, values);
                self.status = TrainingStatus::collecting(sample, self.settings.min_confidence);
                self.changed = true;
                self.state = State::Collecting { z, samples };
                self.start_if_collected();
            }
            State::Collecting { z, samples } => {
                Self::keep(z, samples, sample, values);
                self.start_if_collected();
            }
        }
    }

    fn keep(z: &mut [Vec<f32>], samples: &mut Vec<u64>, sample: u64, values: &[f32]) {
        for (c, zc) in z.iter_mut().enumerate() {
            zc.push(values.get(c).copied().unwrap_or(0.0));
        }
        samples.push(sample);
    }

    /// Once the samples are in: hands them to the worker.
    fn start_if_collected(&mut self) {
        let State::Collecting { samples, .. } = &self.state else {
            return;
        };
        if samples.len() < self.settings.train_samples {
            return;
        }
        let State::Collecting { z, samples } = std::mem::replace(&mut self.state, State::Refused)
        else {
            return;
        };
        self.status.phase = Phase::Training;
        self.status.train_last_sample = samples.last().copied().unwrap_or(0);
        self.status.training_started_ns = (self.clock)();
        self.changed = true;
        let (tx, rx) = crossbeam_channel::bounded(1);
        let settings = self.settings.clone();
        let hook = self.hook.take();
        let clock = self.clock;
        let setup = self.worker_setup;
        let worker = std::thread::Builder::new()
            .name("live-training".into())
            .spawn(move || {
                if let Some(f) = setup {
                    f();
                }
                let result = train_worker(&settings, &z, &samples, hook, clock);
                // The stage may be gone (shutdown mid-training): nothing to tell.
                let _ = tx.send(result);
            });
        match worker {
            Ok(handle) => {
                self.state = State::Training {
                    result: rx,
                    worker: Some(handle),
                }
            }
            Err(e) => self.refuse(format!("could not start the training thread: {e}")),
        }
    }

    fn refuse(&mut self, reason: String) {
        self.status.phase = Phase::Refused;
        self.status.reason = reason;
        self.state = State::Refused;
        self.changed = true;
    }

    /// Takes the worker's answer if it is there, once per block, before the
    /// block's samples are pushed: a switch takes effect at `next_sample`.
    /// Returns the status when it changed since the last poll (for the
    /// recording and the state file).
    pub fn poll(&mut self, next_sample: u64, now_ns: u64) -> Option<&TrainingStatus> {
        if let State::Training { result, worker } = &mut self.state {
            let answer = match result.try_recv() {
                Ok(r) => Some(Ok(r)),
                Err(TryRecvError::Empty) => None,
                Err(TryRecvError::Disconnected) => Some(Err(())),
            };
            if let Some(answer) = answer {
                if let Some(h) = worker.take() {
                    // The worker has sent (or died): joining does not wait.
                    let _ = h.join();
                }
                match answer {
                    Ok(r) => {
                        self.status.trained_ns = r.trained_ns;
                        self.status.confidence = r.confidence;
                        match r.outcome {
                            Ok(sorter) => {
                                self.status.phase = Phase::Switched;
                                self.status.switched_sample = Some(next_sample);
                                self.status.switched_ns = now_ns;
                                self.state = State::Switched(Box::new(sorter));
                                self.changed = true;
                            }
                            Err(reason) => self.refuse(reason),
                        }
                    }
                    Err(()) => self.refuse("the training thread died".into()),
                }
            }
        }
        if self.changed {
            self.changed = false;
            Some(&self.status)
        } else {
            None
        }
    }
}

/// The worker: train, judge, run the hook, build the live sorter.
fn train_worker(
    settings: &LiveTrainingSettings,
    z: &[Vec<f32>],
    samples: &[u64],
    hook: Option<TrainedHook>,
    clock: fn() -> u64,
) -> WorkerResult {
    let trained = train_spike_model(
        z,
        samples,
        &settings.roles,
        &settings.channel_names,
        settings.signature.clone(),
        &settings.recording,
    );
    let trained_ns = clock();
    let (model, training) = match trained {
        Ok(t) => t,
        Err(e) => {
            return WorkerResult {
                trained_ns,
                confidence: [0.0; 3],
                outcome: Err(format!("training failed: {e}")),
            }
        }
    };
    let mut confidence = [0.0; 3];
    for (slot, (_, c)) in confidence.iter_mut().zip(confidence_by_neuron(&model)) {
        *slot = c;
    }
    let v = verdict(&model, settings.min_confidence);
    let hooked = hook.map_or(Ok(()), |h| {
        h(&Trained {
            model: &model,
            training: &training,
            verdict: &v,
        })
    });
    let outcome = match (&v, hooked) {
        (Verdict::Refuse(low), _) => Err(format!(
            "low confidence: {} below {:.2}",
            low.iter()
                .map(|(n, c)| format!("{n} at {c:.2}"))
                .collect::<Vec<_>>()
                .join(", "),
            settings.min_confidence
        )),
        (Verdict::Accept, Err(e)) => Err(e),
        (Verdict::Accept, Ok(())) => {
            SpikeSorter::new(&training.params, model.class_labels()).map_err(|e| e.to_string())
        }
    };
    WorkerResult {
        trained_ns,
        confidence,
        outcome,
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    fn a_live_training_needs_an_electrode_it_can_sort() {
        use ElectrodeRole::*;
        assert!(has_sorting_role(&[Unused, Lvn]));
        assert!(has_sorting_role(&[Pdn, Unused]));
        assert!(!has_sorting_role(&[Unused, Unused]));
        assert!(!has_sorting_role(&[]));
    }
    use crate::model::tests::signature;
    use hybrot_preparation::synthetic::{PyloricGenerator, SyntheticParams, TruthRecord};
    use std::sync::atomic::{AtomicU64, Ordering};
    use std::sync::{Arc, Mutex};
    use std::time::{Duration, Instant};

    static NOW: AtomicU64 = AtomicU64::new(0);
    fn clock() -> u64 {
        NOW.load(Ordering::Relaxed)
    }

    /// Normalised synthetic channels (extracellular, intracellular) and truth spikes.
    fn synthetic(seed: u64, seconds: usize) -> (Vec<[f32; 2]>, Vec<(Label, u64)>) {
        let r = PyloricGenerator::new(SyntheticParams {
            seed,
            ..SyntheticParams::default()
        })
        .unwrap()
        .record(seconds * 10_000);
        let z = |v: &[f32]| {
            let m = v.iter().sum::<f32>() / v.len() as f32;
            let sd = (v.iter().map(|x| (x - m) * (x - m)).sum::<f32>() / v.len() as f32).sqrt();
            v.iter().map(|x| (x - m) / sd).collect::<Vec<f32>>()
        };
        let (a, b) = (z(&r.extracellular), z(&r.intracellular));
        let truth = r
            .truth
            .iter()
            .filter_map(|t| match *t {
                TruthRecord::Spike { neuron, sample } => Some((neuron, sample)),
                _ => None,
            })
            .collect();
        (a.into_iter().zip(b).map(|(x, y)| [x, y]).collect(), truth)
    }

    fn settings(train_samples: usize, min_confidence: f64) -> LiveTrainingSettings {
        LiveTrainingSettings {
            train_samples,
            min_confidence,
            roles: vec![ElectrodeRole::Lvn, ElectrodeRole::PdIntracellular],
            channel_names: vec!["extracellular".into(), "intracellular".into()],
            signature: signature(),
            recording: "live".into(),
        }
    }

    /// Runs `data` (from sample `first`) through the trainer in 64-sample blocks,
    /// polling before each block and, once the samples run out, waiting (on the
    /// worker's answer, bounded) for a decision. Returns the statuses seen and the
    /// labelled spikes (peak, label).
    fn run(
        trainer: &mut LiveTrainer,
        data: &[[f32; 2]],
        first: u64,
    ) -> (Vec<TrainingStatus>, Vec<(u64, Label)>) {
        let mut statuses = Vec::new();
        let mut labels = Vec::new();
        for (b, block) in data.chunks(64).enumerate() {
            let start = first + (b * 64) as u64;
            NOW.fetch_add(1, Ordering::Relaxed);
            if let Some(s) = trainer.poll(start, clock()) {
                statuses.push(s.clone());
            }
            // While training, wait for the worker here (a stand-in for the
            // seconds of live samples that pass meanwhile), so the switch comes
            // before the data runs out.
            if trainer.phase() == Phase::Training {
                let deadline = Instant::now() + Duration::from_secs(300);
                while trainer.phase() == Phase::Training && Instant::now() < deadline {
                    std::thread::sleep(Duration::from_millis(20));
                    if let Some(s) = trainer.poll(start, clock()) {
                        statuses.push(s.clone());
                    }
                }
            }
            for (i, v) in block.iter().enumerate() {
                trainer.push(start + i as u64, v, |s| {
                    if s.label != Label::Noise {
                        labels.push((s.peak_sample, s.label));
                    }
                });
            }
        }
        (statuses, labels)
    }

    #[test]
    fn collects_trains_and_switches_labelling_nothing_before() {
        let (data, truth) = synthetic(1, 50);
        let reported = Arc::new(Mutex::new(Vec::new()));
        let r = reported.clone();
        let hook: TrainedHook = Box::new(move |t| {
            r.lock()
                .unwrap()
                .push((t.verdict.clone(), t.model.classes.len()));
            Ok(())
        });
        let first = 50_000;
        let mut trainer = LiveTrainer::new(settings(200_000, 0.7), hook, clock).unwrap();
        let (statuses, labels) = run(&mut trainer, &data, first);
        let phases: Vec<Phase> = statuses.iter().map(|s| s.phase).collect();
        assert_eq!(
            phases,
            [Phase::Collecting, Phase::Training, Phase::Switched],
            "{statuses:?}"
        );
        let done = trainer.status();
        assert_eq!(done.train_first_sample, first);
        assert_eq!(done.train_last_sample, first + 199_999);
        let switched = done.switched_sample.unwrap();
        assert!(switched > done.train_last_sample);
        assert!(done.trained_ns >= done.training_started_ns);
        assert!(done.switched_ns >= done.trained_ns);
        assert!(done.confidence.iter().all(|&c| c >= 0.7), "{done:?}");
        assert_eq!(reported.lock().unwrap()[0].0, Verdict::Accept);
        // Nothing labelled before the switch; after it, the neurons' spikes.
        assert!(
            labels.iter().all(|&(p, _)| p >= switched),
            "{:?}",
            labels[0]
        );
        let after: Vec<(Label, u64)> = truth
            .iter()
            .map(|&(l, s)| (l, s + first))
            .filter(|&(_, s)| s > switched + 20 && s + 100 < first + data.len() as u64)
            .collect();
        assert!(after.len() > 100, "{}", after.len());
        let hit = after
            .iter()
            .filter(|&&(l, s)| labels.iter().any(|&(p, x)| x == l && p.abs_diff(s) <= 10))
            .count();
        let recall = hit as f64 / after.len() as f64;
        assert!(recall > 0.8, "recall after the switch {recall:.3}");
        // A restarted stage takes the switched status over with the loaded sorter.
        let text = serde_json::to_string(&done).unwrap();
        let back: TrainingStatus = serde_json::from_str(&text).unwrap();
        assert_eq!(&back, done);
        assert!(LiveTrainer::resume(settings(1, 0.7), back.clone(), None).is_none());
    }

    #[test]
    fn a_model_below_the_minimum_is_refused_and_nothing_is_ever_labelled() {
        let (data, _) = synthetic(3, 40);
        let hook: TrainedHook = Box::new(|t| {
            assert!(matches!(t.verdict, Verdict::Refuse(_)));
            Ok(())
        });
        // No confidence reaches above 1.
        let mut trainer = LiveTrainer::new(settings(150_000, 1.0), hook, clock).unwrap();
        let (statuses, labels) = run(&mut trainer, &data, 0);
        let last = statuses.last().unwrap();
        if last.confidence.iter().all(|&c| c >= 1.0) {
            // A perfect map is accepted even at 1.0; then this test proves nothing.
            return;
        }
        assert_eq!(last.phase, Phase::Refused, "{statuses:?}");
        assert!(last.reason.contains("low confidence"), "{}", last.reason);
        assert!(last.switched_sample.is_none());
        assert!(labels.is_empty(), "{} labels", labels.len());
        // A restarted stage stays refused.
        let again = LiveTrainer::resume(settings(1, 0.7), last.clone(), None).unwrap();
        assert_eq!(again.phase(), Phase::Refused);
    }

    #[test]
    fn noise_without_neurons_is_refused_and_a_failing_hook_refuses_too() {
        // Gaussian-ish noise on both channels: nothing bursts.
        let mut x = 0x2545_f491_4f6c_dd1du64;
        let mut noise = || {
            let mut s = 0.0f32;
            for _ in 0..4 {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                s += (x >> 40) as f32 / (1u64 << 24) as f32 - 0.5;
            }
            s * 1.7
        };
        let data: Vec<[f32; 2]> = (0..120_000).map(|_| [noise(), noise()]).collect();
        let mut trainer =
            LiveTrainer::new(settings(100_000, 0.7), Box::new(|_| Ok(())), clock).unwrap();
        let (statuses, labels) = run(&mut trainer, &data, 0);
        let last = statuses.last().unwrap();
        assert_eq!(last.phase, Phase::Refused, "{statuses:?}");
        assert!(!last.reason.is_empty());
        assert!(labels.is_empty());

        let (data, _) = synthetic(1, 30);
        let mut trainer = LiveTrainer::new(
            settings(200_000, 0.0),
            Box::new(|_| Err("could not write m.json".into())),
            clock,
        )
        .unwrap();
        let (statuses, labels) = run(&mut trainer, &data, 0);
        let last = statuses.last().unwrap();
        assert_eq!(last.phase, Phase::Refused);
        assert_eq!(last.reason, "could not write m.json");
        assert!(labels.is_empty());
    }

    #[test]
    fn settings_are_checked() {
        let hook = || -> TrainedHook { Box::new(|_| Ok(())) };
        assert!(LiveTrainer::new(settings(0, 0.7), hook(), clock).is_err());
        assert!(LiveTrainer::new(settings(10, 1.5), hook(), clock).is_err());
        let mut s = settings(10, 0.7);
        s.roles.pop();
        assert!(LiveTrainer::new(s, hook(), clock).is_err());
    }
}
