//! DAQ cards: the [`Card`] the acquisition stage samples and the
//! [`AnalogOutput`] the injection stage writes.
//!
//! A real Comedi card is opened by both processes (acquisition reads, the
//! injection stage writes). The simulated cards mimic that: their analog
//! outputs live in a small shared-memory register file that `hybrot-inject`
//! writes and the card in `hybrot-acquire` reads at every tick, so a value
//! written becomes visible on a wired input at the next sample.

use std::fs::OpenOptions;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};

use hybrot_algo::square::SquareWave;
use hybrot_algo::synthetic::{PyloricGenerator, SyntheticParams, TruthRecord};
use hybrot_config::{Card as CardSettings, Settings};

/// Errors of card backends.
#[derive(Debug, thiserror::Error)]
pub enum CardError {
    #[error("analog output register {path}: {source}")]
    Register {
        path: String,
        source: std::io::Error,
    },
    #[error("analog output register {0} is not a Hybrot register (bad magic)")]
    BadRegister(String),
    #[error("channel {channel} out of range (card has {count})")]
    Channel { channel: usize, count: usize },
    #[error("card parameters: {0}")]
    Parameters(String),
}

/// What a card offers.
#[derive(Debug, Clone, PartialEq)]
pub struct CardInfo {
    pub kind: &'static str,
    pub inputs: usize,
    pub outputs: usize,
}

/// A sampled card: one call per tick, all inputs at once.
pub trait Card: Send {
    fn info(&self) -> CardInfo;
    /// Reads one tick of every analog input into `inputs`; ground truth, when
    /// the card has any, goes to `truth`.
    fn read(
        &mut self,
        inputs: &mut [f32],
        truth: &mut dyn FnMut(TruthRecord),
    ) -> Result<(), CardError>;
}

/// A card's analog outputs as the injection stage sees them.
pub trait AnalogOutput: Send {
    fn write(&mut self, channel: usize, volts: f32) -> Result<(), CardError>;
    fn channels(&self) -> usize;
}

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

    /// Sets every output to 0 V (acquisition start: a fresh run begins silent).
    pub fn zero_all(&self) {
        for slot in &self.file().volts_bits {
            slot.store(0f32.to_bits(), Ordering::Release);
        }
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

/// The synthetic pyloric preparation: two channels with ground truth; the
/// current on its injection output (through the amplifier) shifts the rhythm.
pub struct SyntheticCard {
    generator: PyloricGenerator,
    outputs: OutputRegister,
    injection_channel: usize,
    amplifier_na_per_volt: f32,
    inputs: usize,
}

impl SyntheticCard {
    pub fn read_pair(&mut self, out: &mut [f32; 2], truth: &mut dyn FnMut(TruthRecord)) {
        let injected_na = self.outputs.volts(self.injection_channel) * self.amplifier_na_per_volt;
        self.generator.next_sample(injected_na, out, truth);
    }
}

impl Card for SyntheticCard {
    fn info(&self) -> CardInfo {
        CardInfo {
            kind: "synthetic",
            inputs: self.inputs,
            outputs: SIMULATED_OUTPUTS,
        }
    }

    fn read(
        &mut self,
        inputs: &mut [f32],
        truth: &mut dyn FnMut(TruthRecord),
    ) -> Result<(), CardError> {
        let mut pair = [0.0f32; 2];
        self.read_pair(&mut pair, truth);
        for (i, v) in inputs.iter_mut().enumerate() {
            *v = pair.get(i).copied().unwrap_or(0.0);
        }
        Ok(())
    }
}

/// A square wave on input 0, analog output `output_channel` wired back to
/// input `wired_input`: the loopback delay test.
pub struct SquareCard {
    wave: SquareWave,
    outputs: OutputRegister,
    output_channel: usize,
    wired_input: usize,
    tick: u64,
    inputs: usize,
}

impl Card for SquareCard {
    fn info(&self) -> CardInfo {
        CardInfo {
            kind: "square",
            inputs: self.inputs,
            outputs: SIMULATED_OUTPUTS,
        }
    }

    fn read(
        &mut self,
        inputs: &mut [f32],
        _truth: &mut dyn FnMut(TruthRecord),
    ) -> Result<(), CardError> {
        let square = self.wave.value(self.tick);
        let echo = self.outputs.volts(self.output_channel);
        for (i, v) in inputs.iter_mut().enumerate() {
            *v = if i == 0 {
                square
            } else if i == self.wired_input {
                echo
            } else {
                0.0
            };
        }
        self.tick += 1;
        Ok(())
    }
}

/// Opens the card the settings describe, for the acquisition stage. The
/// output register is zeroed: a run starts with no current.
pub fn open_card(settings: &Settings, prefix: &str) -> Result<Box<dyn Card>, CardError> {
    let outputs = OutputRegister::open(prefix)?;
    outputs.zero_all();
    let inputs = settings.pipeline.channels.len();
    match &settings.acquire.card {
        CardSettings::Synthetic(s) => {
            let params = SyntheticParams {
                sample_rate_hz: settings.pipeline.sample_rate_hz,
                seed: s.seed,
                mean_period_s: s.mean_period_s,
                period_cv: s.period_cv,
                period_correlation_cycles: s.period_correlation_cycles,
                lp_pd_slope: s.lp_pd_slope,
                lp_pd_offset_s: s.lp_pd_offset_s,
                py_pd_slope: s.py_pd_slope,
                py_pd_offset_s: s.py_pd_offset_s,
                noise_v: s.noise_v,
                lp_spike_v: s.lp_spike_v,
                py_spike_v: s.py_spike_v,
                pd_spike_v: s.pd_spike_v,
                current_gain_s_per_na: s.current_gain_s_per_na,
            };
            let generator =
                PyloricGenerator::new(params).map_err(|e| CardError::Parameters(e.to_string()))?;
            Ok(Box::new(SyntheticCard {
                generator,
                outputs,
                injection_channel: s.injection_channel,
                amplifier_na_per_volt: settings.inject.amplifier_na_per_volt,
                inputs,
            }))
        }
        CardSettings::Square(s) => {
            let wave = SquareWave::new(
                settings.pipeline.sample_rate_hz,
                s.frequency_hz,
                s.duty,
                s.low_v,
                s.high_v,
            )
            .map_err(|e| CardError::Parameters(e.to_string()))?;
            Ok(Box::new(SquareCard {
                wave,
                outputs,
                output_channel: s.output_channel,
                wired_input: s.wired_input,
                tick: 0,
                inputs,
            }))
        }
    }
}

/// Opens the analog output the settings describe, for the injection stage.
pub fn open_output(_settings: &Settings, prefix: &str) -> Result<Box<dyn AnalogOutput>, CardError> {
    // Both simulated cards expose the shared register; a Comedi backend will branch here.
    Ok(Box::new(OutputRegister::open(prefix)?))
}

#[cfg(test)]
#[allow(clippy::expect_used, clippy::unwrap_used)]
mod tests {
    use super::*;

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
        reader.zero_all();
        assert_eq!(writer.volts(1), 0.0);
        OutputRegister::remove(&prefix);
    }

    #[test]
    fn square_card_echoes_the_output_on_the_wired_input_at_the_next_tick() {
        let prefix = unique_prefix("sq");
        let mut settings = Settings::default();
        settings.pipeline.channels = vec!["square".into(), "loopback".into()];
        settings.acquire.card = CardSettings::Square(hybrot_config::SquareCard {
            frequency_hz: 100.0,
            duty: 0.5,
            low_v: 0.0,
            high_v: 1.0,
            output_channel: 0,
            wired_input: 1,
        });
        let mut card = open_card(&settings, &prefix).expect("card");
        let mut out = OutputRegister::open(&prefix).expect("register");
        let mut v = [0.0f32; 2];
        let mut no_truth = |_: TruthRecord| {};
        card.read(&mut v, &mut no_truth).expect("read");
        assert_eq!(v, [1.0, 0.0]);
        out.write(0, 0.7).expect("write");
        card.read(&mut v, &mut no_truth).expect("read");
        assert_eq!(v[1], 0.7);
        OutputRegister::remove(&prefix);
    }
}
