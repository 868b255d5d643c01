//! Configuration of the simulated board, read from environment variables at each
//! `comedi_open` ([`Settings::from_env`]); tests build a [`Settings`] directly.

use std::fmt;

/// Key of the shared state file: `HYBROT_IPC_PREFIX`, sanitised.
pub const ENV_IPC_PREFIX: &str = "HYBROT_IPC_PREFIX";
/// `square` (default) or `pyloric`.
pub const ENV_INPUTS: &str = "HYBROT_COMEDI_DOUBLE_INPUTS";
/// Frequency of the AI0 square wave (Hz, default 100).
pub const ENV_SQUARE_HZ: &str = "HYBROT_COMEDI_DOUBLE_SQUARE_HZ";
/// Sample rate of the pyloric generator behind `comedi_data_read` (Hz, default 10000).
pub const ENV_RATE_HZ: &str = "HYBROT_COMEDI_DOUBLE_RATE_HZ";
/// Seed of the pyloric generator (default 1).
pub const ENV_SEED: &str = "HYBROT_COMEDI_DOUBLE_SEED";
/// Current injected into the synthetic PD per volt on AO0 (nA/V, default 10).
pub const ENV_NA_PER_VOLT: &str = "HYBROT_COMEDI_DOUBLE_NA_PER_VOLT";
/// Size of the acquisition buffer (the stream's pipe) in bytes (default 65536).
pub const ENV_BUFFER_BYTES: &str = "HYBROT_COMEDI_DOUBLE_BUFFER_BYTES";
/// Comma-separated faults: `missing-device`, `bad-range`, `overrun-after=N`.
pub const ENV_FAULT: &str = "HYBROT_COMEDI_DOUBLE_FAULT";

/// What the analog inputs carry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InputMode {
    /// AI0: square wave (0 V / 1 V, high first); AI1: AO0 loopback.
    Square,
    /// AI0 / AI1: extracellular / intracellular of the synthetic pyloric CPG.
    Pyloric,
}

/// Faults injected on demand.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Faults {
    /// `comedi_open` fails with ENOENT.
    pub missing_device: bool,
    /// `comedi_get_range` / `comedi_get_n_ranges` fail with EINVAL on every subdevice.
    pub bad_range: bool,
    /// The AI stream overruns after this many scans.
    pub overrun_after: Option<u64>,
}

/// Everything that configures one opened device.
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    /// Sanitised key of the shared state file `/dev/shm/hybrot_comedi_double_<key>`.
    pub key: String,
    pub inputs: InputMode,
    pub square_hz: f64,
    pub rate_hz: f64,
    pub seed: u64,
    pub na_per_volt: f64,
    pub buffer_bytes: usize,
    pub faults: Faults,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            key: "default".to_owned(),
            inputs: InputMode::Square,
            square_hz: 100.0,
            rate_hz: 10_000.0,
            seed: 1,
            na_per_volt: 10.0,
            buffer_bytes: 65_536,
            faults: Faults::default(),
        }
    }
}

/// A bad environment variable.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SettingsError {
    pub variable: &'static str,
    pub value: String,
    pub reason: &'static str,
}

impl fmt::Display for SettingsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}={:?}: {}", self.variable, self.value, self.reason)
    }
}

impl Settings {
    /// Reads the `HYBROT_*` environment variables (an unset or empty one takes its
    /// default).
    pub fn from_env() -> Result<Self, SettingsError> {
        Self::from_lookup(|name| std::env::var(name).ok())
    }

    /// Like [`Self::from_env`] with `get` in place of the environment.
    pub fn from_lookup(get: impl Fn(&str) -> Option<String>) -> Result<Self, SettingsError> {
        let get = |name: &str| {
            get(name)
                .map(|v| v.trim().to_owned())
                .filter(|v| !v.is_empty())
        };
        let mut s = Settings::default();
        if let Some(v) = get(ENV_IPC_PREFIX) {
            s.key = sanitize_key(&v);
        }
        if let Some(v) = get(ENV_INPUTS) {
            s.inputs = match v.to_ascii_lowercase().as_str() {
                "square" => InputMode::Square,
                "pyloric" => InputMode::Pyloric,
                _ => return Err(bad(ENV_INPUTS, &v, "expected `square` or `pyloric`")),
            };
        }
        if let Some(v) = get(ENV_SQUARE_HZ) {
            s.square_hz = parse_f64(ENV_SQUARE_HZ, &v, 1e-3, 1e6)?;
        }
        if let Some(v) = get(ENV_RATE_HZ) {
            s.rate_hz = parse_f64(ENV_RATE_HZ, &v, 1_000.0, 1e6)?;
        }
        if let Some(v) = get(ENV_SEED) {
            s.seed = v
                .parse()
                .map_err(|_| bad(ENV_SEED, &v, "expected an unsigned integer"))?;
        }
        if let Some(v) = get(ENV_NA_PER_VOLT) {
            s.na_per_volt = parse_f64(ENV_NA_PER_VOLT, &v, -1e6, 1e6)?;
        }
        if let Some(v) = get(ENV_BUFFER_BYTES) {
            s.buffer_bytes = v
                .parse()
                .ok()
                .filter(|b| (4096..=1 << 30).contains(b))
                .ok_or_else(|| bad(ENV_BUFFER_BYTES, &v, "expected bytes in 4096..=2^30"))?;
        }
        if let Some(v) = get(ENV_FAULT) {
            s.faults = parse_faults(&v)?;
        }
        Ok(s)
    }
}

fn bad(variable: &'static str, value: &str, reason: &'static str) -> SettingsError {
    SettingsError {
        variable,
        value: value.to_owned(),
        reason,
    }
}

fn parse_f64(variable: &'static str, v: &str, lo: f64, hi: f64) -> Result<f64, SettingsError> {
    v.parse::<f64>()
        .ok()
        .filter(|x| x.is_finite() && *x >= lo && *x <= hi)
        .ok_or_else(|| bad(variable, v, "not a number in the allowed range"))
}

/// Parses `HYBROT_COMEDI_DOUBLE_FAULT`.
pub fn parse_faults(v: &str) -> Result<Faults, SettingsError> {
    let mut f = Faults::default();
    for item in v.split(',').map(str::trim).filter(|i| !i.is_empty()) {
        match item {
            "missing-device" => f.missing_device = true,
            "bad-range" => f.bad_range = true,
            _ => match item.strip_prefix("overrun-after=") {
                Some(n) => {
                    f.overrun_after = Some(
                        n.trim()
                            .parse()
                            .map_err(|_| bad(ENV_FAULT, v, "overrun-after needs a scan count"))?,
                    )
                }
                None => {
                    return Err(bad(
                        ENV_FAULT,
                        v,
                        "known faults: missing-device, bad-range, overrun-after=N",
                    ))
                }
            },
        }
    }
    Ok(f)
}

/// Keeps `[A-Za-z0-9_.-]`, replaces every other character by `_`; empty gives
/// `default`.
pub fn sanitize_key(raw: &str) -> String {
    let key: String = raw
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '_' | '.' | '-') {
                c
            } else {
                '_'
            }
        })
        .collect();
    if key.is_empty() {
        "default".to_owned()
    } else {
        key
    }
}
