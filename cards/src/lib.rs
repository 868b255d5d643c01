//! DAQ card backends: what `hybrot-acquire` samples and what `hybrot-inject` writes.
//!
//! A card is opened twice, by two processes, as a Comedi board is: the acquisition
//! stage opens its inputs ([`open_source`]) and the injection stage its analog output
//! ([`open_output`]). Acquisition never writes an output.
//!
//! Inputs come in two shapes:
//! - [`Source::Ticked`]: the caller decides when a sample is taken and asks for one
//!   value per input at each of its deadlines (software timing: the simulated cards and
//!   a Comedi board read with `comedi_data_read`, the thesis's method);
//! - [`Source::Streamed`]: the card's own scan clock takes the samples and the caller
//!   reads them in blocks, each scan with its hardware index ([`ScanBlock`]; [`scan`]
//!   cuts the device's raw bytes into scans); the time of a scan comes from the scan
//!   clock ([`ScanClock`], in [`clock`]), never from when it was read (hardware
//!   timing: a streaming `comedi_command`).
//!
//! The backends: [`simulated`] (the two simulated preparations, the synthetic
//! generator and the conductance-based pyloric network, and the square-wave loopback
//! card, whose analog outputs are a shared-memory register) and [`comedi`]
//! (comedilib, loaded at run time through `comedi-sys`). Ground truth of a simulated
//! preparation goes to a [`TruthSink`] given when it is opened; the card traits know
//! nothing of it. [`simulate`] runs a simulated preparation offline into a recording
//! (`hybrot simulate`); [`replay`] is a recording as a card (`hybrot replay`).
//!
//! A streamed scan is stamped with when it was sampled, not when a stalled reader
//! got it:
//!
//! ```
//! use hybrot_cards::ScanClock;
//! const PERIOD_NS: u64 = 100_000; // 10 kHz
//! let mut clock = ScanClock::new(PERIOD_NS, 10_000);
//! let start = 1_000_000_000;
//! clock.observe(0, 1, start + 3_000); // scan 0 read 3 µs after it was taken
//! // The reader stalls: scans 1..=2000 arrive 200 ms late, in one read.
//! clock.observe(2000, 2000, start + 2000 * PERIOD_NS + 200_000_000);
//! assert_eq!(clock.stamp(1000), start + 3_000 + 1000 * PERIOD_NS);
//! assert!(clock.late_scans() >= 1999);
//! ```

pub mod clock;
pub mod comedi;
pub mod replay;
pub mod scan;
pub mod simulate;
pub mod simulated;

use std::fmt;

use hybrot_algo::codes::CodeConversion;
use hybrot_config::{CardSettings, Settings};
use hybrot_preparation::synthetic::TruthRecord;

pub use clock::ScanClock;
pub use comedi::ComediError;
pub use scan::ScanBlock;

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
    #[error("card \"{0}\" is not a simulated preparation (expected acquire.card = \"synthetic\" or \"pyloric-model\")")]
    NotAPreparation(&'static str),
    #[error(transparent)]
    Comedi(#[from] ComediError),
}

/// Which backend a card is and which board it drives, as recorded in `/run/info.card`
/// (e.g. `comedi ni_pcimio pci-6251`).
#[derive(Debug, Clone, PartialEq)]
pub struct CardDescription {
    /// `synthetic`, `pyloric-model`, `square` or `comedi`.
    pub backend: &'static str,
    /// Driver and board name for a Comedi board; empty for a simulated card.
    pub board: String,
    /// Each input's conversion from its converter's codes to the volts the card
    /// delivers, in input order (`None` where a card has none): what the
    /// recorder stores codes by.
    pub conversions: Vec<Option<CodeConversion>>,
}

impl fmt::Display for CardDescription {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.board.is_empty() {
            f.write_str(self.backend)
        } else {
            write!(f, "{} {}", self.backend, self.board)
        }
    }
}

/// Inputs sampled at the caller's deadlines: one value per input per call.
pub trait TickedSource: Send {
    /// Reads every input once, now, into `inputs` (volts).
    fn read_tick(&mut self, inputs: &mut [f32]) -> Result<(), CardError>;

    /// Whether a tick may be read after its deadline and still be that deadline's
    /// sample. A simulated preparation computes each tick from the ticks before it
    /// and the current on its output, whenever it is asked, so the sampler may read
    /// several ticks per wake-up and stamp each with its own deadline (a timer
    /// wake-up per tick is most of acquisition's CPU: docs/performance.md, "Cost
    /// model"). A board read in software timing samples when it is read, and the
    /// square card's echo is the loopback test's measure of when the output was
    /// read: false.
    fn computes_ticks(&self) -> bool {
        false
    }
}

/// Inputs sampled by the card's scan clock and read in blocks.
pub trait StreamedSource: Send {
    /// Starts the scan clock. Call it from the thread that will read (a driver's
    /// helper threads inherit that thread's scheduling and CPU).
    fn start(&mut self) -> Result<(), CardError>;
    /// Waits up to `timeout_ms` for scans and appends those available (at most what
    /// `block` has room for). Returns how many were added: 0 when none came in time.
    /// A buffer overrun or an ended stream is an error: samples are never renumbered.
    fn read_scans(&mut self, block: &mut ScanBlock, timeout_ms: i32) -> Result<usize, CardError>;
    /// The scan period the card accepted (ns).
    fn scan_period_ns(&self) -> u64;
    /// Stops the scan clock (also done on drop).
    fn stop(&mut self);
}

/// The inputs of an opened card.
pub enum Source {
    Ticked(Box<dyn TickedSource>),
    Streamed(Box<dyn StreamedSource>),
}

impl fmt::Debug for Source {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Source::Ticked(_) => "Source::Ticked",
            Source::Streamed(_) => "Source::Streamed",
        })
    }
}

/// A card opened for acquisition.
#[derive(Debug)]
pub struct OpenedSource {
    pub description: CardDescription,
    pub source: Source,
}

/// A card's analog outputs as the injection stage sees them.
pub trait AnalogOutput: Send {
    /// Sets `channel` to `volts` (clipped by the card to its range).
    fn write(&mut self, channel: usize, volts: f32) -> Result<(), CardError>;
    fn channels(&self) -> usize;
}

/// An analog output channel that returns to 0 V when dropped: on every way out of
/// the injection stage that runs destructors, a panic's unwinding included, the
/// current stops before the process ends. (A process killed outright runs no
/// destructor; that case needs a guard outside it.)
pub struct ZeroOnDrop {
    output: Box<dyn AnalogOutput>,
    channel: usize,
}

impl ZeroOnDrop {
    pub fn new(output: Box<dyn AnalogOutput>, channel: usize) -> Self {
        Self { output, channel }
    }
}

impl AnalogOutput for ZeroOnDrop {
    fn write(&mut self, channel: usize, volts: f32) -> Result<(), CardError> {
        self.output.write(channel, volts)
    }

    fn channels(&self) -> usize {
        self.output.channels()
    }
}

impl Drop for ZeroOnDrop {
    fn drop(&mut self) {
        if let Err(e) = self.output.write(self.channel, 0.0) {
            tracing::error!("could not set output {} to 0 V: {e}", self.channel);
        }
    }
}

/// Guards an output against the death of the process that drives it: waits until
/// the driver is seen alive, then until it dies, then sets `channel` to 0 V and
/// reports the time it did (`on_zeroed`), and starts over (the driver may be
/// restarted). Returns when `keep_going` says so (checked while waiting for a
/// driver to appear). The waiting is the caller's: `alive` answers now, `wait_for_death`
/// blocks until the driver is gone (for the stages: `flock` on the driver's stage
/// lock, which the kernel releases the moment the process ends).
pub fn guard_output(
    output: &mut dyn AnalogOutput,
    channel: usize,
    mut alive: impl FnMut() -> bool,
    mut wait_for_death: impl FnMut(),
    mut keep_going: impl FnMut() -> bool,
    mut now_ns: impl FnMut() -> u64,
    mut on_zeroed: impl FnMut(Result<u64, CardError>),
) {
    const LOOK_EVERY: std::time::Duration = std::time::Duration::from_millis(10);
    loop {
        while !alive() {
            if !keep_going() {
                return;
            }
            std::thread::sleep(LOOK_EVERY);
        }
        wait_for_death();
        on_zeroed(output.write(channel, 0.0).map(|()| now_ns()));
        if !keep_going() {
            return;
        }
    }
}

/// Where a simulated preparation's ground truth goes (called from the sampling thread,
/// so it must not block).
pub type TruthSink = Box<dyn FnMut(TruthRecord) + Send>;

/// Opens the inputs the settings describe, for the acquisition stage. `prefix` is
/// the pipeline's IPC prefix (simulated cards keep their outputs under it); `truth`
/// receives a simulated preparation's ground truth.
pub fn open_source(
    settings: &Settings,
    prefix: &str,
    truth: TruthSink,
) -> Result<OpenedSource, CardError> {
    match &settings.acquire.card {
        CardSettings::Synthetic(_) | CardSettings::PyloricModel(_) | CardSettings::Square(_) => {
            simulated::open_source(settings, prefix, truth)
        }
        CardSettings::Comedi(c) => comedi::open_source(c, settings),
    }
}

/// Opens the analog output the settings describe, for the injection stage.
pub fn open_output(settings: &Settings, prefix: &str) -> Result<Box<dyn AnalogOutput>, CardError> {
    match &settings.acquire.card {
        CardSettings::Synthetic(_) | CardSettings::PyloricModel(_) | CardSettings::Square(_) => {
            Ok(Box::new(simulated::OutputRegister::open(prefix)?))
        }
        CardSettings::Comedi(c) => Ok(Box::new(comedi::ComediOutput::open(
            c,
            settings.inject.output_channel,
        )?)),
    }
}

/// The output of a replay (`hybrot replay`): the simulated card's register under
/// `prefix`, whatever card the configuration names. A replay is open loop, so
/// what inject decides is recorded but must never reach a real card.
pub fn open_replay_output(prefix: &str) -> Result<Box<dyn AnalogOutput>, CardError> {
    Ok(Box::new(simulated::OutputRegister::open(prefix)?))
}

/// What [`zero_outputs`] found and did.
#[derive(Debug)]
pub enum ZeroOutcome {
    /// A simulated card whose output register exists: every channel set to 0 V.
    Register { path: String, channels: usize },
    /// A simulated card with no register under the prefix: nothing drives a current.
    NoRegister { path: String },
    /// A Comedi board's AO subdevice.
    Comedi(comedi::ZeroedOutputs),
}

/// Sets the analog outputs of the configured card to 0 V, after the injection
/// stage has stopped (it writes the output while it runs; this does not
/// coordinate with it). A simulated card's output is its register under
/// `prefix` (a simulated preparation reads its injected current from there);
/// it is zeroed if it exists and never created.
pub fn zero_outputs(settings: &Settings, prefix: &str) -> Result<ZeroOutcome, CardError> {
    match &settings.acquire.card {
        CardSettings::Synthetic(_) | CardSettings::PyloricModel(_) | CardSettings::Square(_) => {
            let path = simulated::register_path(prefix);
            let shown = path.display().to_string();
            if !path.exists() {
                return Ok(ZeroOutcome::NoRegister { path: shown });
            }
            let register = simulated::OutputRegister::open(prefix)?;
            for channel in 0..simulated::SIMULATED_OUTPUTS {
                register.set_volts(channel, 0.0)?;
            }
            Ok(ZeroOutcome::Register {
                path: shown,
                channels: simulated::SIMULATED_OUTPUTS,
            })
        }
        CardSettings::Comedi(c) => Ok(ZeroOutcome::Comedi(comedi::zero_every_output(
            c,
            settings.inject.output_channel,
        )?)),
    }
}

/// Removes what a run left behind under `prefix`: the simulated cards' output
/// register, and the state file of the stand-in Comedi board (`comedi-double`, which
/// keys its shared state by the IPC prefix) when the run used it.
pub fn cleanup(prefix: &str) {
    simulated::OutputRegister::remove(prefix);
    let _ = std::fs::remove_file(format!("/dev/shm/hybrot_comedi_double_{prefix}"));
}

#[cfg(test)]
#[allow(clippy::expect_used, clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn the_guard_zeroes_the_output_each_time_its_driver_dies() {
        use std::sync::atomic::{AtomicU32, Ordering};
        let prefix = format!("t{}_guard_", std::process::id());
        let watcher = simulated::OutputRegister::open(&prefix).expect("register");
        let mut output = simulated::OutputRegister::open(&prefix).expect("register");
        let mut driver = simulated::OutputRegister::open(&prefix).expect("register");
        // The driver comes up, sets current, dies; is restarted, sets it again, dies.
        let lives = AtomicU32::new(0);
        let mut zeroed = Vec::new();
        guard_output(
            &mut output,
            0,
            || true,
            || {
                let life = lives.fetch_add(1, Ordering::SeqCst);
                driver.write(0, 0.5 + life as f32).expect("driver writes");
                assert_ne!(watcher.volts(0), 0.0);
            },
            || lives.load(Ordering::SeqCst) < 2,
            || 1234,
            |r| {
                zeroed.push(r.expect("zeroed"));
                assert_eq!(watcher.volts(0), 0.0, "zeroed after each death");
            },
        );
        assert_eq!(zeroed, vec![1234, 1234]);
        assert_eq!(watcher.volts(0), 0.0);
        simulated::OutputRegister::remove(&prefix);
    }

    #[test]
    fn the_guard_does_nothing_until_it_has_seen_its_driver_alive() {
        let prefix = format!("t{}_guard0_", std::process::id());
        let mut output = simulated::OutputRegister::open(&prefix).expect("register");
        let mut looks = 0;
        guard_output(
            &mut output,
            0,
            || false,
            || panic!("no driver ever ran: nothing to wait for"),
            || {
                looks += 1;
                looks < 3
            },
            || 0,
            |_| panic!("must not write"),
        );
        assert_eq!(output.writes(), 0);
        simulated::OutputRegister::remove(&prefix);
    }

    #[test]
    fn a_panic_while_current_is_on_leaves_the_output_at_zero() {
        let prefix = format!("t{}_zod_", std::process::id());
        let watcher = simulated::OutputRegister::open(&prefix).expect("register");
        let output = Box::new(simulated::OutputRegister::open(&prefix).expect("register"));
        let mut guarded = ZeroOnDrop::new(output, 1);
        guarded.write(1, -0.3).expect("write");
        assert_eq!(watcher.volts(1), -0.3);
        let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(move || {
            let _owned = guarded;
            panic!("a bug in the injection stage");
        }));
        assert!(result.is_err());
        assert_eq!(watcher.volts(1), 0.0, "unwinding must zero the output");
        simulated::OutputRegister::remove(&prefix);
    }
}
