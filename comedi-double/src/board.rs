//! The simulated board: its subdevices, comedilib's raw <-> physical conversions and
//! the signals on the analog inputs.

use std::sync::atomic::{AtomicU32, Ordering};

use comedi_sys::{
    comedi_oor_behavior, comedi_range, lsampl_t, UNIT_volt, COMEDI_OOR_NAN, COMEDI_SUBD_AI,
    COMEDI_SUBD_AO, COMEDI_SUBD_DIO, SDF_CMD, SDF_CMD_READ, SDF_COMMON, SDF_DIFF, SDF_GROUND,
    SDF_READABLE, SDF_WRITABLE,
};
use hybrot_preparation::{PyloricGenerator, SyntheticParams};

use crate::settings::Settings;
use crate::shm::SharedState;

pub const DRIVER_NAME: &std::ffi::CStr = c"comedi_double";
pub const BOARD_NAME: &std::ffi::CStr = c"hybrot-double";
/// comedilib's `COMEDI_VERSION_CODE(0, 7, 0)`.
pub const VERSION_CODE: i32 = 0x00_07_00;

pub const SUBD_AI: u32 = 0;
pub const SUBD_AO: u32 = 1;
pub const SUBD_DIO: u32 = 2;

/// One subdevice of the board.
#[derive(Debug, Clone, Copy)]
pub struct Subdevice {
    pub kind: u32,
    pub n_chan: u32,
    pub maxdata: lsampl_t,
    pub flags: u32,
    /// `(min, max)` in volts.
    pub ranges: &'static [(f64, f64)],
}

pub const SUBDEVICES: [Subdevice; 3] = [
    Subdevice {
        kind: COMEDI_SUBD_AI,
        n_chan: 16,
        maxdata: 65_535,
        flags: SDF_READABLE | SDF_GROUND | SDF_COMMON | SDF_DIFF | SDF_CMD | SDF_CMD_READ,
        ranges: &[(-10.0, 10.0), (-5.0, 5.0), (-1.0, 1.0), (-0.2, 0.2)],
    },
    Subdevice {
        kind: COMEDI_SUBD_AO,
        n_chan: 2,
        maxdata: 65_535,
        flags: SDF_WRITABLE | SDF_GROUND,
        ranges: &[(-10.0, 10.0), (-5.0, 5.0)],
    },
    Subdevice {
        kind: COMEDI_SUBD_DIO,
        n_chan: 8,
        maxdata: 1,
        flags: SDF_READABLE | SDF_WRITABLE,
        ranges: &[(0.0, 5.0)],
    },
];

/// The subdevice `subd`, if it exists.
pub fn subdevice(subd: u32) -> Option<&'static Subdevice> {
    SUBDEVICES.get(subd as usize)
}

/// The `comedi_range` table of one device: one entry per (subdevice, range), never
/// written after creation, so handing out `*mut` pointers into it is sound as long as
/// C callers treat them as read-only (comedilib's contract).
pub struct RangeTable {
    entries: Box<[std::cell::UnsafeCell<comedi_range>]>,
}

// SAFETY: the entries are never written after construction.
unsafe impl Sync for RangeTable {}
// SAFETY: as above.
unsafe impl Send for RangeTable {}

impl Default for RangeTable {
    fn default() -> Self {
        Self::new()
    }
}

impl RangeTable {
    pub fn new() -> Self {
        let entries = SUBDEVICES
            .iter()
            .flat_map(|s| s.ranges.iter())
            .map(|&(min, max)| {
                std::cell::UnsafeCell::new(comedi_range {
                    min,
                    max,
                    unit: UNIT_volt,
                })
            })
            .collect();
        Self { entries }
    }

    /// Pointer to range `range` of subdevice `subd`.
    pub fn get(&self, subd: u32, range: u32) -> Option<*mut comedi_range> {
        let s = subdevice(subd)?;
        if range as usize >= s.ranges.len() {
            return None;
        }
        let offset: usize = SUBDEVICES[..subd as usize]
            .iter()
            .map(|s| s.ranges.len())
            .sum();
        self.entries.get(offset + range as usize).map(|c| c.get())
    }
}

static OOR: AtomicU32 = AtomicU32::new(COMEDI_OOR_NAN);

/// `comedi_set_global_oor_behavior`: returns the old behaviour.
pub fn set_oor(behavior: comedi_oor_behavior) -> comedi_oor_behavior {
    OOR.swap(behavior, Ordering::AcqRel)
}

/// comedilib's `comedi_to_phys` on a range `(min, max)`.
pub fn to_phys(data: lsampl_t, min: f64, max: f64, maxdata: lsampl_t) -> f64 {
    if maxdata == 0 {
        return f64::NAN;
    }
    if OOR.load(Ordering::Acquire) == COMEDI_OOR_NAN && (data == 0 || data == maxdata) {
        return f64::NAN;
    }
    linear_to_phys(data, min, max, maxdata)
}

/// `min + (max - min) * data / maxdata`, without comedilib's NaN at the rails.
pub fn linear_to_phys(data: lsampl_t, min: f64, max: f64, maxdata: lsampl_t) -> f64 {
    if maxdata == 0 {
        return f64::NAN;
    }
    min + (max - min) * (f64::from(data) / f64::from(maxdata))
}

/// comedilib's `comedi_from_phys`: rounded to nearest, clamped to `[0, maxdata]`.
pub fn from_phys(v: f64, min: f64, max: f64, maxdata: lsampl_t) -> lsampl_t {
    if maxdata == 0 {
        return 0;
    }
    let s = (v - min) / (max - min) * f64::from(maxdata);
    if s < 0.0 {
        return 0;
    }
    if s > f64::from(maxdata) {
        return maxdata;
    }
    // NaN lands here and casts to 0, as comedilib's `(lsampl_t)floor(NaN)` does on x86.
    (s + 0.5).floor() as lsampl_t
}

/// AI raw value for `volts` on AI range `range` (clamped and quantised).
pub fn ai_raw(volts: f32, range: u32) -> u16 {
    let ai = &SUBDEVICES[SUBD_AI as usize];
    let (min, max) = ai
        .ranges
        .get(range as usize)
        .copied()
        .unwrap_or((-10.0, 10.0));
    from_phys(f64::from(volts), min, max, ai.maxdata) as u16
}

/// What drives the analog inputs of one stream or one handle's single reads.
pub enum Source {
    Square {
        epoch_ns: u64,
        period_ns: u64,
    },
    Pyloric {
        gen: Box<PyloricGenerator>,
        na_per_volt: f64,
    },
}

pub const SQUARE_LOW_V: f32 = 0.0;
pub const SQUARE_HIGH_V: f32 = 1.0;

impl Source {
    /// A square-wave source (the pyloric mode gets its own with [`Source::pyloric`]).
    pub fn square(settings: &Settings, epoch_ns: u64) -> Self {
        Source::Square {
            epoch_ns,
            period_ns: ((1e9 / settings.square_hz).round() as u64).max(2),
        }
    }

    /// The pyloric generator at `rate_hz` samples per second.
    pub fn pyloric(settings: &Settings, rate_hz: f64) -> Result<Self, hybrot_algo::AlgoError> {
        let params = SyntheticParams {
            sample_rate_hz: rate_hz,
            seed: settings.seed,
            ..SyntheticParams::default()
        };
        Ok(Source::Pyloric {
            gen: Box::new(PyloricGenerator::new(params)?),
            na_per_volt: settings.na_per_volt,
        })
    }

    /// The source for `settings`' input mode; `rate_hz` is the pyloric sample rate.
    pub fn for_settings(
        settings: &Settings,
        epoch_ns: u64,
        rate_hz: f64,
    ) -> Result<Self, hybrot_algo::AlgoError> {
        match settings.inputs {
            crate::settings::InputMode::Square => Ok(Self::square(settings, epoch_ns)),
            crate::settings::InputMode::Pyloric => Self::pyloric(settings, rate_hz),
        }
    }

    /// Volts on AI0 and AI1 at `t_ns` (the other channels carry 0 V). The pyloric
    /// generator advances by one sample per call.
    pub fn next(&mut self, t_ns: u64, shm: &SharedState) -> [f32; 2] {
        match self {
            Source::Square {
                epoch_ns,
                period_ns,
            } => [
                square_at(t_ns, *epoch_ns, *period_ns),
                shm.ao_volts_at(0, t_ns),
            ],
            Source::Pyloric { gen, na_per_volt } => {
                let injected = f64::from(shm.ao_volts_at(0, t_ns)) * *na_per_volt;
                let mut out = [0.0f32; 2];
                gen.next_sample(injected as f32, &mut out, &mut |_| {});
                out
            }
        }
    }
}

/// The square wave: high for the first half of each period after the epoch.
pub fn square_at(t_ns: u64, epoch_ns: u64, period_ns: u64) -> f32 {
    let phase = t_ns.saturating_sub(epoch_ns) % period_ns.max(1);
    if 2 * phase < period_ns {
        SQUARE_HIGH_V
    } else {
        SQUARE_LOW_V
    }
}
