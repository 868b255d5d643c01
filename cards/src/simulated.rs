//! Simulated cards: the two simulated preparations (the synthetic pyloric generator
//! and the conductance-based pyloric network, card `"pyloric-model"`) and the
//! square-wave loopback card, all software-timed ([`TickedSource`]).
//!
//! A real board is opened by both processes (acquisition reads, the injection stage
//! writes). The simulated cards mimic that: their analog outputs live in a small
//! shared-memory register file that `hybrot-inject` writes and the card in
//! `hybrot-acquire` reads at every tick, so a value written becomes visible on a wired
//! input at the next sample.

use std::fs::OpenOptions;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};

use hybrot_algo::codes::CodeConversion;
use hybrot_config::{CardSettings, Settings};
use hybrot_preparation::pyloric_model::VirtualPreparation;
use hybrot_preparation::square::SquareWave;
use hybrot_preparation::synthetic::PyloricGenerator;
use hybrot_preparation::synthetic::TruthRecord;
use hybrot_preparation::Preparation;

use crate::{
    AnalogOutput, CardDescription, CardError, OpenedSource, Source, TickedSource, TruthSink,
};

const REGISTER_MAGIC: u64 = 0x4859_4252_4f54_414f; // "HYBROTAO"
/// Analog outputs a simulated card has.
pub const SIMULATED_OUTPUTS: usize = 4;

#[repr(C)]
struct RegisterFile {
    magic: AtomicU64,
    writes: AtomicU64,
    volts_bits: [AtomicU32; SIMULATED_OUTPUTS],
}

/// The shared-memory analog output register of a simulated card.
pub struct OutputRegister {
    map: memmap2::MmapMut,
    path: PathBuf,
}

impl std::fmt::Debug for OutputRegister {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OutputRegister")
            .field("path", &self.path)
            .finish()
    }
}

/// Where the register of the pipeline under `prefix` lives.
pub fn register_path(prefix: &str) -> PathBuf {
    PathBuf::from(format!("/dev/shm/{prefix}hybrot_card_ao"))
}

impl OutputRegister {
    /// Opens the register, creating it zeroed if it does not exist. Either
    /// side may start first.
    pub fn open(prefix: &str) -> Result<Self, CardError> {
        let path = register_path(prefix);
        let err = |source| CardError::Register {
            path: path.display().to_string(),
            source,
        };
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(err)?;
        let size = std::mem::size_of::<RegisterFile>() as u64;
        if file.metadata().map_err(err)?.len() < size {
            file.set_len(size).map_err(err)?;
        }
        // SAFETY: the file is at least `size` bytes; every access goes through atomics,
        // so concurrent writers in other processes cannot produce torn reads.
        let map = unsafe { memmap2::MmapMut::map_mut(&file) }.map_err(err)?;
        let reg = Self { map, path };
        let magic = &reg.file().magic;
        match magic.compare_exchange(0, REGISTER_MAGIC, Ordering::AcqRel, Ordering::Acquire) {
            Ok(_) => {}
            Err(REGISTER_MAGIC) => {}
            Err(_) => return Err(CardError::BadRegister(reg.path.display().to_string())),
        }
        Ok(reg)
    }

    fn file(&self) -> &RegisterFile {
        // SAFETY: the mapping is at least size_of::<RegisterFile>() bytes, page aligned,
        // and RegisterFile consists of atomics only.
        unsafe { &*(self.map.as_ptr() as *const RegisterFile) }
    }

    pub fn volts(&self, channel: usize) -> f32 {
        self.file()
            .volts_bits
            .get(channel)
            .map_or(0.0, |b| f32::from_bits(b.load(Ordering::Acquire)))
    }

    pub fn set_volts(&self, channel: usize, volts: f32) -> Result<(), CardError> {
        let f = self.file();
        let slot = f.volts_bits.get(channel).ok_or(CardError::Channel {
            channel,
            count: SIMULATED_OUTPUTS,
        })?;
        slot.store(volts.to_bits(), Ordering::Release);
        f.writes.fetch_add(1, Ordering::AcqRel);
        Ok(())
    }

    pub fn writes(&self) -> u64 {
        self.file().writes.load(Ordering::Acquire)
    }

    /// Removes the register file (end of a run).
    pub fn remove(prefix: &str) {
        let _ = std::fs::remove_file(register_path(prefix));
    }
}

impl AnalogOutput for OutputRegister {
    fn write(&mut self, channel: usize, volts: f32) -> Result<(), CardError> {
        self.set_volts(channel, volts)
    }

    fn channels(&self) -> usize {
        SIMULATED_OUTPUTS
    }
}

/// A simulated preparation (synthetic or the pyloric model) as a card: two
/// channels with ground truth; the current on its injection output (volts through
/// the amplifier's nA per volt) reaches the preparation at the next tick.
pub struct PreparationCard {
    preparation: Box<dyn Preparation>,
    outputs: OutputRegister,
    injection_channel: usize,
    amplifier_na_per_volt: f32,
    truth: TruthSink,
}

impl TickedSource for PreparationCard {
    fn read_tick(&mut self, inputs: &mut [f32]) -> Result<(), CardError> {
        let injected_na = self.outputs.volts(self.injection_channel) * self.amplifier_na_per_volt;
        self.preparation
            .next_sample(injected_na, inputs, &mut *self.truth);
        Ok(())
    }

    /// A tick read late takes the current on the output when it is read, not at
    /// its deadline: at most `publish_every - 1` ticks early, a change the
    /// preparation's millisecond dynamics do not see.
    fn computes_ticks(&self) -> bool {
        true
    }
}

/// A simulated preparation built from the settings, and the analog output whose
/// current it receives.
pub struct OpenedPreparation {
    /// The preparation as the card reads it: every value through the virtual
    /// converter ([`ThroughConverter`]).
    pub preparation: Box<dyn Preparation>,
    /// The card's analog output that reaches the preparation (`injection_channel`).
    pub injection_channel: usize,
    /// The virtual converter's codes to volts (every input's).
    pub conversion: CodeConversion,
}

/// A preparation read through a converter, as a board reads an amplifier: each
/// value becomes the volts of the code nearest to it (clipped at the ends of the
/// range). The live card and `hybrot simulate` both read through it.
pub struct ThroughConverter {
    inner: Box<dyn Preparation>,
    conversion: CodeConversion,
}

impl ThroughConverter {
    pub fn new(inner: Box<dyn Preparation>, conversion: CodeConversion) -> Self {
        Self { inner, conversion }
    }
}

impl Preparation for ThroughConverter {
    fn next_sample(
        &mut self,
        injected_na: f32,
        out: &mut [f32],
        truth: &mut dyn FnMut(TruthRecord),
    ) {
        self.inner.next_sample(injected_na, out, truth);
        for v in out.iter_mut() {
            *v = self.conversion.quantise(*v);
        }
    }

    fn sample_index(&self) -> u64 {
        self.inner.sample_index()
    }
}

impl std::fmt::Debug for OpenedPreparation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OpenedPreparation")
            .field("sample_index", &self.preparation.sample_index())
            .field("injection_channel", &self.injection_channel)
            .finish_non_exhaustive()
    }
}

/// The simulated preparation the settings' card is (`synthetic` or
/// `pyloric-model`), at sample 0: what the card samples, and what `hybrot
/// simulate` runs offline. [`CardError::NotAPreparation`] for any other card.
/// The pyloric model runs its warm-up here (`warm_up_s` of model time).
pub fn open_preparation(
    card: &CardSettings,
    conversion: CodeConversion,
) -> Result<OpenedPreparation, CardError> {
    let parameters = |e: hybrot_algo::AlgoError| CardError::Parameters(e.to_string());
    let (preparation, injection_channel): (Box<dyn Preparation>, usize) = match card {
        CardSettings::Synthetic(s) => (
            Box::new(PyloricGenerator::new(s.generator).map_err(parameters)?),
            s.injection_channel,
        ),
        CardSettings::PyloricModel(m) => (
            Box::new(VirtualPreparation::new(m.model.clone()).map_err(parameters)?),
            m.injection_channel,
        ),
        card @ (CardSettings::Square(_) | CardSettings::Comedi(_)) => {
            return Err(CardError::NotAPreparation(card.kind()))
        }
    };
    Ok(OpenedPreparation {
        preparation: Box::new(ThroughConverter::new(preparation, conversion)),
        injection_channel,
        conversion,
    })
}

/// A square wave on input 0, analog output `output_channel` wired back to
/// input `wired_input`: the loopback delay test.
pub struct SquareCard {
    wave: SquareWave,
    outputs: OutputRegister,
    output_channel: usize,
    wired_input: usize,
    tick: u64,
    /// The virtual converter every input is read through.
    conversion: CodeConversion,
}

impl TickedSource for SquareCard {
    fn read_tick(&mut self, inputs: &mut [f32]) -> Result<(), CardError> {
        let square = self.wave.value(self.tick);
        let echo = self.outputs.volts(self.output_channel);
        for (i, v) in inputs.iter_mut().enumerate() {
            let input = if i == 0 {
                square
            } else if i == self.wired_input {
                echo
            } else {
                0.0
            };
            *v = self.conversion.quantise(input);
        }
        self.tick += 1;
        Ok(())
    }
}

/// Opens a simulated card for the acquisition stage. The output register is
/// opened (created zeroed if absent) but not written: only the injection stage
/// writes outputs, and it sets 0 V when it starts.
pub(crate) fn open_source(
    settings: &Settings,
    prefix: &str,
    truth: TruthSink,
) -> Result<OpenedSource, CardError> {
    let outputs = OutputRegister::open(prefix)?;
    let conversion = settings.acquire.virtual_converter;
    let description = CardDescription {
        backend: settings.acquire.card.kind(),
        board: String::new(),
        conversions: vec![Some(conversion); settings.pipeline.channels.len()],
    };
    let source: Box<dyn TickedSource> = match &settings.acquire.card {
        CardSettings::Synthetic(_) | CardSettings::PyloricModel(_) => {
            let opened = open_preparation(&settings.acquire.card, conversion)?;
            Box::new(PreparationCard {
                preparation: opened.preparation,
                outputs,
                injection_channel: opened.injection_channel,
                amplifier_na_per_volt: settings.inject.amplifier_na_per_volt,
                truth,
            })
        }
        CardSettings::Square(s) => {
            let wave = s
                .wave
                .wave(settings.pipeline.sample_rate_hz)
                .map_err(|e| CardError::Parameters(e.to_string()))?;
            Box::new(SquareCard {
                wave,
                outputs,
                output_channel: s.output_channel,
                wired_input: s.wired_input,
                tick: 0,
                conversion,
            })
        }
        CardSettings::Comedi(_) => {
            return Err(CardError::Parameters(
                "a Comedi board is not a simulated card".into(),
            ))
        }
    };
    Ok(OpenedSource {
        description,
        source: Source::Ticked(source),
    })
}

#[cfg(test)]
#[allow(clippy::expect_used, clippy::unwrap_used)]
mod tests {
    use super::*;
    use hybrot_preparation::synthetic::TruthRecord;

    fn unique_prefix(tag: &str) -> String {
        format!("t{}_{tag}_", std::process::id())
    }

    #[test]
    fn a_value_written_by_one_handle_is_read_by_another() {
        let prefix = unique_prefix("reg");
        let reader = OutputRegister::open(&prefix).expect("open");
        let mut writer = OutputRegister::open(&prefix).expect("open again");
        writer.write(1, -0.25).expect("write");
        assert_eq!(reader.volts(1), -0.25);
        assert_eq!(reader.volts(0), 0.0);
        assert_eq!(reader.writes(), 1);
        assert!(writer.write(SIMULATED_OUTPUTS, 1.0).is_err());
        OutputRegister::remove(&prefix);
    }

    #[test]
    fn square_card_echoes_the_output_on_the_wired_input_at_the_next_tick() {
        let prefix = unique_prefix("sq");
        let mut settings = Settings::default();
        settings.pipeline.channels = vec!["square".into(), "loopback".into()];
        settings.acquire.card = CardSettings::Square(hybrot_config::SquareSettings {
            wave: hybrot_config::SquareParams::default(),
            output_channel: 0,
            wired_input: 1,
        });
        let opened = open_source(&settings, &prefix, Box::new(|_| {})).expect("card");
        assert_eq!(opened.description.to_string(), "square");
        let conversions = opened.description.conversions.clone();
        let Source::Ticked(mut card) = opened.source else {
            panic!("a simulated card is software-timed");
        };
        // Every input is read through the ±10 V 16-bit converter.
        let c = settings.acquire.virtual_converter;
        assert_eq!(conversions, vec![Some(c); 2]);
        let mut out = OutputRegister::open(&prefix).expect("register");
        let mut v = [0.0f32; 2];
        card.read_tick(&mut v).expect("read");
        assert_eq!(v, [c.quantise(1.0), 0.0]);
        assert!((v[0] - 1.0).abs() < 20.0 / 65536.0);
        out.write(0, 0.7).expect("write");
        card.read_tick(&mut v).expect("read");
        assert_eq!(v[1], c.quantise(0.7));
        assert!(c.code_of(v[1]).is_some());
        OutputRegister::remove(&prefix);
    }

    #[test]
    fn opening_the_inputs_leaves_the_outputs_alone() {
        let prefix = unique_prefix("keep");
        let mut out = OutputRegister::open(&prefix).expect("register");
        out.write(0, 0.5).expect("write");
        let settings = Settings::default();
        let _card = open_source(&settings, &prefix, Box::new(|_| {})).expect("card");
        assert_eq!(out.volts(0), 0.5, "acquisition must not write the outputs");
        OutputRegister::remove(&prefix);
    }

    /// The settings' card opened under `prefix`, its truth sent to the receiver.
    fn open_with_truth(
        settings: &Settings,
        prefix: &str,
    ) -> (
        CardDescription,
        Box<dyn TickedSource>,
        std::sync::mpsc::Receiver<TruthRecord>,
    ) {
        let (tx, rx) = std::sync::mpsc::channel();
        let opened = open_source(
            settings,
            prefix,
            Box::new(move |t| {
                let _ = tx.send(t);
            }),
        )
        .expect("card");
        let Source::Ticked(card) = opened.source else {
            panic!("a simulated card is software-timed");
        };
        (opened.description, card, rx)
    }

    #[test]
    fn the_synthetic_card_hands_its_truth_to_the_sink() {
        let prefix = unique_prefix("truth");
        let (_, mut card, rx) = open_with_truth(&Settings::default(), &prefix);
        // Two seconds of a ~1 s rhythm: bursts and spikes must have been reported.
        ticks(&mut *card, 2.0);
        let records: Vec<TruthRecord> = rx.try_iter().collect();
        assert!(records
            .iter()
            .any(|r| matches!(r, TruthRecord::Burst { .. })));
        assert!(records
            .iter()
            .any(|r| matches!(r, TruthRecord::Spike { .. })));
        OutputRegister::remove(&prefix);
    }

    /// A model card under its own prefix, its output register, and the truth it
    /// reports.
    fn model_card(
        tag: &str,
    ) -> (
        String,
        Box<dyn TickedSource>,
        OutputRegister,
        std::sync::mpsc::Receiver<TruthRecord>,
    ) {
        let prefix = unique_prefix(tag);
        let settings = hybrot_config::parse(
            "[acquire]\ncard = \"pyloric-model\"\n[acquire.model]\nwarm_up_s = 2.0\n",
            "model.toml",
        )
        .expect("settings");
        let (description, card, rx) = open_with_truth(&settings, &prefix);
        assert_eq!(description.to_string(), "pyloric-model");
        let register = OutputRegister::open(&prefix).expect("register");
        (prefix, card, register, rx)
    }

    fn ticks(card: &mut dyn TickedSource, seconds: f64) {
        let mut v = [0.0f32; 2];
        for _ in 0..(seconds * 10_000.0) as usize {
            card.read_tick(&mut v).expect("read");
        }
    }

    fn pd_spikes_from(records: &[TruthRecord], from: u64) -> usize {
        records
            .iter()
            .filter(|r| {
                matches!(r, TruthRecord::Spike { neuron: hybrot_algo::Label::Pd, sample } if *sample >= from)
            })
            .count()
    }

    /// Mean interval (s) between PD burst onsets at or after sample `from`.
    fn pd_period_from(records: &[TruthRecord], from: u64) -> f64 {
        let onsets: Vec<u64> = records
            .iter()
            .filter_map(|r| match r {
                TruthRecord::Burst {
                    neuron: hybrot_algo::Label::Pd,
                    onset_sample,
                    ..
                } if *onset_sample >= from => Some(*onset_sample),
                _ => None,
            })
            .collect();
        assert!(onsets.len() >= 3, "too few PD bursts: {onsets:?}");
        (onsets[onsets.len() - 1] - onsets[0]) as f64 / (onsets.len() - 1) as f64 / 10_000.0
    }

    #[test]
    fn the_model_card_reports_truth_of_all_three_neurons_in_their_order() {
        let (prefix, mut card, _register, rx) = model_card("mtruth");
        ticks(&mut *card, 6.0);
        let records: Vec<TruthRecord> = rx.try_iter().collect();
        let mut onsets: Vec<(u64, hybrot_algo::Label)> = records
            .iter()
            .filter_map(|r| match r {
                TruthRecord::Burst {
                    neuron,
                    onset_sample,
                    ..
                } => Some((*onset_sample, *neuron)),
                TruthRecord::Spike { .. } => None,
            })
            .collect();
        onsets.sort_unstable();
        assert!(onsets.len() >= 9, "{onsets:?}");
        // Every burst is followed by the next neuron of LP -> PY -> PD -> LP.
        for pair in onsets.windows(2) {
            assert_eq!(pair[1].1, pair[0].1.next_in_sequence(), "{onsets:?}");
        }
        assert!(pd_spikes_from(&records, 0) > 10);
        OutputRegister::remove(&prefix);
    }

    #[test]
    fn a_current_written_to_the_register_reaches_the_model() {
        // Baseline: ~1.33 s. -0.02 nA (-2 mV at 10 nA/V) into PD silences it
        // (about -0.016 nA is the edge, docs/virtual-preparation.md); +0.1 nA
        // shortens the period to about 1.16 s.
        let (prefix, mut card, mut register, rx) = model_card("mcur");
        ticks(&mut *card, 8.0);
        let baseline: Vec<TruthRecord> = rx.try_iter().collect();
        let period = pd_period_from(&baseline, 0);
        assert!((1.25..1.42).contains(&period), "baseline period {period} s");
        register.write(0, -0.002).expect("write");
        ticks(&mut *card, 14.0);
        let held: Vec<TruthRecord> = rx.try_iter().collect();
        // The slow currents give way within a few cycles; none after 8 s.
        assert_eq!(pd_spikes_from(&held, 160_000), 0, "PD kept spiking");
        register.write(0, 0.01).expect("write");
        ticks(&mut *card, 12.0);
        let depolarised: Vec<TruthRecord> = rx.try_iter().collect();
        let faster = pd_period_from(&depolarised, 260_000);
        assert!(
            faster < period - 0.1,
            "+0.1 nA: period {faster} s, baseline {period} s"
        );
        OutputRegister::remove(&prefix);
    }
}
