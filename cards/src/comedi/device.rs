//! The safe wrapper over comedilib: loading the library, an open device, its
//! subdevices, ranges and conversions. Every failed call becomes a
//! [`ComediError::Call`] with the call's name and `comedi_strerror`'s text.

use hybrot_algo::codes::CodeConversion;
use std::ffi::{CStr, CString};
use std::path::{Path, PathBuf};
use std::ptr::NonNull;
use std::sync::Arc;

use comedi_sys as sys;
use hybrot_config::AnalogReference;

/// Environment variable naming the comedilib to load; wins over `acquire.card.library`.
pub const LIBRARY_ENV: &str = "HYBROT_COMEDI_LIBRARY";

/// The Debian package that installs `libcomedi.so.0`.
pub const DEBIAN_PACKAGE: &str = "libcomedi0";

/// Errors of the Comedi backend.
#[derive(Debug, thiserror::Error)]
pub enum ComediError {
    #[error(
        "cannot load comedilib from {path}: {reason}. Install Debian's {DEBIAN_PACKAGE} package \
         (`apt install {DEBIAN_PACKAGE}`), or point {LIBRARY_ENV} or acquire.card.library at a \
         comedilib"
    )]
    Library { path: String, reason: String },
    #[error("{call} on {device}: {message} (comedi errno {errno})")]
    Call {
        call: &'static str,
        device: String,
        errno: i32,
        message: String,
    },
    #[error("{device} has no {kind} subdevice")]
    NoSubdevice { device: String, kind: &'static str },
    #[error("{device}: {what}")]
    Unsupported { device: String, what: String },
    #[error(
        "{device}: the board accepted a scan period of {accepted_ns} ns, not the {requested_ns} ns \
         of pipeline.sample_rate_hz; choose a rate whose period the board can make"
    )]
    Rate {
        device: String,
        requested_ns: u64,
        accepted_ns: u64,
    },
    #[error("{device}: comedi_command_test refused the command at stage {stage} ({what})")]
    Command {
        device: String,
        stage: i32,
        what: &'static str,
    },
    #[error(
        "{device}: the acquisition buffer overran after {scans} scans (the reader fell behind by \
         more than the buffer holds); acquisition stops rather than renumber samples"
    )]
    Overrun { device: String, scans: u64 },
    #[error("{device}: the stream ended after {scans} scans although it was set to run forever")]
    StreamEnded { device: String, scans: u64 },
    #[error("{device}: reading the stream: {source}")]
    Read {
        device: String,
        source: std::io::Error,
    },
}

/// comedilib, loaded at run time.
pub struct Library {
    lib: sys::Comedilib,
    path: String,
}

impl std::fmt::Debug for Library {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Library").field("path", &self.path).finish()
    }
}

/// Which library to load: `HYBROT_COMEDI_LIBRARY`, else `configured`, else
/// `libcomedi.so.0` (found by the dynamic loader).
pub fn library_path(configured: Option<&Path>) -> PathBuf {
    match std::env::var_os(LIBRARY_ENV) {
        Some(p) if !p.is_empty() => PathBuf::from(p),
        _ => configured
            .map(Path::to_path_buf)
            .unwrap_or_else(|| PathBuf::from(sys::DEFAULT_LIBRARY)),
    }
}

impl Library {
    /// Loads comedilib (see [`library_path`]) and resolves every function Hybrot uses.
    pub fn load(configured: Option<&Path>) -> Result<Arc<Self>, ComediError> {
        Self::load_from(&library_path(configured))
    }

    /// Loads exactly the library at `path` (a file name alone is looked up by the
    /// dynamic loader).
    pub fn load_from(path: &Path) -> Result<Arc<Self>, ComediError> {
        // SAFETY: loading runs the library's initialisers; comedilib's only set up
        // its global state. Every symbol is checked against the bindings' types by
        // name only, so the library must be comedilib or implement its C ABI (the
        // stand-in does, from the same bindings).
        let lib = unsafe { sys::Comedilib::new(path) }.map_err(|e| ComediError::Library {
            path: path.display().to_string(),
            reason: e.to_string(),
        })?;
        // A sample at either rail converts to the rail's value, not NaN: a clipped
        // electrode must not poison the normaliser downstream.
        // SAFETY: plain call with a valid enum value.
        unsafe { lib.comedi_set_global_oor_behavior(sys::COMEDI_OOR_NUMBER) };
        Ok(Arc::new(Self {
            lib,
            path: path.display().to_string(),
        }))
    }

    pub fn path(&self) -> &str {
        &self.path
    }

    /// The text comedilib gives for its current error.
    fn last_error(&self) -> (i32, String) {
        // SAFETY: comedi_errno and comedi_strerror take no pointers; strerror returns
        // a static string or NULL.
        unsafe {
            let errno = self.lib.comedi_errno();
            let text = self.lib.comedi_strerror(errno);
            let message = if text.is_null() {
                format!("error {errno}")
            } else {
                CStr::from_ptr(text).to_string_lossy().into_owned()
            };
            (errno, message)
        }
    }
}

/// Kind of a subdevice, as comedi names them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SubdeviceKind {
    Unused,
    AnalogInput,
    AnalogOutput,
    DigitalInput,
    DigitalOutput,
    DigitalIo,
    Counter,
    Timer,
    Memory,
    Calibration,
    Processor,
    Serial,
    Pwm,
    Other(u32),
}

impl SubdeviceKind {
    fn from_raw(t: u32) -> Self {
        match t {
            sys::COMEDI_SUBD_UNUSED => Self::Unused,
            sys::COMEDI_SUBD_AI => Self::AnalogInput,
            sys::COMEDI_SUBD_AO => Self::AnalogOutput,
            sys::COMEDI_SUBD_DI => Self::DigitalInput,
            sys::COMEDI_SUBD_DO => Self::DigitalOutput,
            sys::COMEDI_SUBD_DIO => Self::DigitalIo,
            sys::COMEDI_SUBD_COUNTER => Self::Counter,
            sys::COMEDI_SUBD_TIMER => Self::Timer,
            sys::COMEDI_SUBD_MEMORY => Self::Memory,
            sys::COMEDI_SUBD_CALIB => Self::Calibration,
            sys::COMEDI_SUBD_PROC => Self::Processor,
            sys::COMEDI_SUBD_SERIAL => Self::Serial,
            sys::COMEDI_SUBD_PWM => Self::Pwm,
            other => Self::Other(other),
        }
    }

    pub fn name(self) -> String {
        let name = match self {
            Self::Unused => "unused",
            Self::AnalogInput => "analog-input",
            Self::AnalogOutput => "analog-output",
            Self::DigitalInput => "digital-input",
            Self::DigitalOutput => "digital-output",
            Self::DigitalIo => "digital-io",
            Self::Counter => "counter",
            Self::Timer => "timer",
            Self::Memory => "memory",
            Self::Calibration => "calibration",
            Self::Processor => "processor",
            Self::Serial => "serial",
            Self::Pwm => "pwm",
            Self::Other(t) => return format!("type {t}"),
        };
        name.to_string()
    }
}

/// One range of a channel.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct RangeInfo {
    pub min: f64,
    pub max: f64,
    /// `V`, `mA` or `none` (comedi's UNIT_volt, UNIT_mA, UNIT_none).
    pub unit: &'static str,
}

fn unit_name(unit: u32) -> &'static str {
    match unit {
        sys::UNIT_volt => "V",
        sys::UNIT_mA => "mA",
        _ => "none",
    }
}

pub(crate) fn aref_value(aref: AnalogReference) -> u32 {
    match aref {
        AnalogReference::Ground => sys::AREF_GROUND,
        AnalogReference::Common => sys::AREF_COMMON,
        AnalogReference::Diff => sys::AREF_DIFF,
    }
}

fn aref_flag(aref: AnalogReference) -> u32 {
    match aref {
        AnalogReference::Ground => sys::SDF_GROUND,
        AnalogReference::Common => sys::SDF_COMMON,
        AnalogReference::Diff => sys::SDF_DIFF,
    }
}

pub(crate) fn aref_name(aref: AnalogReference) -> &'static str {
    match aref {
        AnalogReference::Ground => "ground",
        AnalogReference::Common => "common",
        AnalogReference::Diff => "diff",
    }
}

/// An open Comedi device. Closed on drop.
pub struct Device {
    lib: Arc<Library>,
    handle: NonNull<sys::comedi_t>,
    path: String,
}

// SAFETY: a comedi_t is a plain file descriptor with cached board information;
// comedilib does not tie it to the thread that opened it. The wrapper is used by one
// thread at a time (`&mut self` for everything that changes state).
unsafe impl Send for Device {}

impl std::fmt::Debug for Device {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Device").field("path", &self.path).finish()
    }
}

impl Drop for Device {
    fn drop(&mut self) {
        // SAFETY: the handle came from comedi_open and is closed exactly once.
        unsafe { self.lib.lib.comedi_close(self.handle.as_ptr()) };
    }
}

/// A linear or soft-calibrated conversion between raw samples and physical units
/// of one channel in one range.
#[derive(Debug, Clone, Copy)]
pub struct Converter {
    range: sys::comedi_range,
    maxdata: u32,
    to_physical: Option<sys::comedi_polynomial_t>,
    from_physical: Option<sys::comedi_polynomial_t>,
}

impl Converter {
    pub fn range(&self) -> RangeInfo {
        RangeInfo {
            min: self.range.min,
            max: self.range.max,
            unit: unit_name(self.range.unit),
        }
    }

    pub fn maxdata(&self) -> u32 {
        self.maxdata
    }

    pub fn soft_calibrated(&self) -> bool {
        self.to_physical.is_some()
    }

    /// The conversion of this input's codes to volts, as Hybrot applies it and
    /// records it: the soft calibration's polynomial where there is one, else
    /// `comedi_to_phys`'s linear map of the range (out-of-range codes as numbers,
    /// the behaviour Hybrot sets for comedilib).
    pub fn conversion(&self, device: &str) -> Result<CodeConversion, ComediError> {
        let bad = |e: hybrot_algo::AlgoError| ComediError::Unsupported {
            device: device.to_string(),
            what: format!("the input's conversion to physical units: {e}"),
        };
        match &self.to_physical {
            Some(p) => {
                let n = (p.order as usize + 1).min(p.coefficients.len());
                CodeConversion::new(self.maxdata, p.expansion_origin, &p.coefficients[..n])
                    .map_err(bad)
            }
            None => {
                CodeConversion::range(self.range.min, self.range.max, self.maxdata).map_err(bad)
            }
        }
    }
}

impl Device {
    /// Opens `path` (e.g. `/dev/comedi0`).
    pub fn open(lib: &Arc<Library>, path: &Path) -> Result<Self, ComediError> {
        let shown = path.display().to_string();
        let c_path = CString::new(path.as_os_str().as_encoded_bytes()).map_err(|_| {
            ComediError::Unsupported {
                device: shown.clone(),
                what: "the device path contains a NUL byte".into(),
            }
        })?;
        // SAFETY: c_path is a valid NUL-terminated string for the duration of the call.
        let raw = unsafe { lib.lib.comedi_open(c_path.as_ptr()) };
        let handle = NonNull::new(raw).ok_or_else(|| {
            let (errno, message) = lib.last_error();
            ComediError::Call {
                call: "comedi_open",
                device: shown.clone(),
                errno,
                message,
            }
        })?;
        Ok(Self {
            lib: Arc::clone(lib),
            handle,
            path: shown,
        })
    }

    pub fn path(&self) -> &str {
        &self.path
    }

    fn it(&self) -> *mut sys::comedi_t {
        self.handle.as_ptr()
    }

    fn sys(&self) -> &sys::Comedilib {
        &self.lib.lib
    }

    fn failed(&self, call: &'static str) -> ComediError {
        let (errno, message) = self.lib.last_error();
        ComediError::Call {
            call,
            device: self.path.clone(),
            errno,
            message,
        }
    }

    /// A negative return value of `call` becomes its typed error.
    fn check(&self, call: &'static str, rc: i32) -> Result<u32, ComediError> {
        u32::try_from(rc).map_err(|_| self.failed(call))
    }

    fn text(&self, call: &'static str, p: *const libc::c_char) -> Result<String, ComediError> {
        if p.is_null() {
            return Err(self.failed(call));
        }
        // SAFETY: comedilib returns a NUL-terminated string owned by the device.
        Ok(unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned())
    }

    pub fn driver_name(&self) -> Result<String, ComediError> {
        // SAFETY: valid handle.
        let p = unsafe { self.sys().comedi_get_driver_name(self.it()) };
        self.text("comedi_get_driver_name", p)
    }

    pub fn board_name(&self) -> Result<String, ComediError> {
        // SAFETY: valid handle.
        let p = unsafe { self.sys().comedi_get_board_name(self.it()) };
        self.text("comedi_get_board_name", p)
    }

    pub fn subdevice_count(&self) -> Result<u32, ComediError> {
        // SAFETY: valid handle.
        let rc = unsafe { self.sys().comedi_get_n_subdevices(self.it()) };
        self.check("comedi_get_n_subdevices", rc)
    }

    pub fn subdevice_kind(&self, subdevice: u32) -> Result<SubdeviceKind, ComediError> {
        // SAFETY: valid handle; comedilib checks the index.
        let rc = unsafe { self.sys().comedi_get_subdevice_type(self.it(), subdevice) };
        self.check("comedi_get_subdevice_type", rc)
            .map(SubdeviceKind::from_raw)
    }

    pub fn subdevice_flags(&self, subdevice: u32) -> Result<u32, ComediError> {
        // SAFETY: valid handle; comedilib checks the index.
        let rc = unsafe { self.sys().comedi_get_subdevice_flags(self.it(), subdevice) };
        self.check("comedi_get_subdevice_flags", rc)
    }

    /// The first subdevice of `kind` (`COMEDI_SUBD_AI` …).
    pub fn find_subdevice(&self, kind: u32, name: &'static str) -> Result<u32, ComediError> {
        // SAFETY: valid handle.
        let rc = unsafe {
            self.sys()
                .comedi_find_subdevice_by_type(self.it(), kind as i32, 0)
        };
        u32::try_from(rc).map_err(|_| ComediError::NoSubdevice {
            device: self.path.clone(),
            kind: name,
        })
    }

    pub fn channel_count(&self, subdevice: u32) -> Result<u32, ComediError> {
        // SAFETY: valid handle.
        let rc = unsafe { self.sys().comedi_get_n_channels(self.it(), subdevice) };
        self.check("comedi_get_n_channels", rc)
    }

    pub fn maxdata(&self, subdevice: u32, channel: u32) -> Result<u32, ComediError> {
        // SAFETY: valid handle.
        let m = unsafe { self.sys().comedi_get_maxdata(self.it(), subdevice, channel) };
        if m == 0 {
            return Err(self.failed("comedi_get_maxdata"));
        }
        Ok(m)
    }

    pub fn range_count(&self, subdevice: u32, channel: u32) -> Result<u32, ComediError> {
        // SAFETY: valid handle.
        let rc = unsafe {
            self.sys()
                .comedi_get_n_ranges(self.it(), subdevice, channel)
        };
        self.check("comedi_get_n_ranges", rc)
    }

    fn raw_range(
        &self,
        subdevice: u32,
        channel: u32,
        range: u32,
    ) -> Result<sys::comedi_range, ComediError> {
        // SAFETY: valid handle; the returned pointer (if not NULL) points into the
        // device's cached board information, valid until close; we copy it.
        let p = unsafe {
            self.sys()
                .comedi_get_range(self.it(), subdevice, channel, range)
        };
        if p.is_null() {
            return Err(self.failed("comedi_get_range"));
        }
        // SAFETY: non-null, aligned, points to a comedi_range.
        Ok(unsafe { *p })
    }

    pub fn ranges(&self, subdevice: u32, channel: u32) -> Result<Vec<RangeInfo>, ComediError> {
        let n = self.range_count(subdevice, channel)?;
        (0..n)
            .map(|r| {
                self.raw_range(subdevice, channel, r).map(|rg| RangeInfo {
                    min: rg.min,
                    max: rg.max,
                    unit: unit_name(rg.unit),
                })
            })
            .collect()
    }

    /// Checks that `channel`, `range` and `aref` exist on `subdevice`.
    pub fn check_channel(
        &self,
        subdevice: u32,
        channel: u32,
        range: u32,
        aref: AnalogReference,
        key: &str,
    ) -> Result<(), ComediError> {
        let channels = self.channel_count(subdevice)?;
        if channel >= channels {
            return Err(ComediError::Unsupported {
                device: self.path.clone(),
                what: format!(
                    "{key}: channel {channel} does not exist (subdevice {subdevice} has {channels})"
                ),
            });
        }
        let ranges = self.range_count(subdevice, channel)?;
        if range >= ranges {
            return Err(ComediError::Unsupported {
                device: self.path.clone(),
                what: format!(
                    "{key}: range {range} does not exist on channel {channel} (it has {ranges}; \
                     `hybrot devices` lists them)"
                ),
            });
        }
        let flags = self.subdevice_flags(subdevice)?;
        if flags & aref_flag(aref) == 0 {
            return Err(ComediError::Unsupported {
                device: self.path.clone(),
                what: format!(
                    "{key}: subdevice {subdevice} does not support the {} reference",
                    aref_name(aref)
                ),
            });
        }
        Ok(())
    }

    /// The converter of one channel in one range: the board's soft calibration when
    /// it has one (`SDF_SOFT_CALIBRATED` and a calibration file), else linear over
    /// the range (comedi_to_phys / comedi_from_phys).
    pub fn converter(
        &self,
        subdevice: u32,
        channel: u32,
        range: u32,
    ) -> Result<Converter, ComediError> {
        let rg = self.raw_range(subdevice, channel, range)?;
        let maxdata = self.maxdata(subdevice, channel)?;
        let mut converter = Converter {
            range: rg,
            maxdata,
            to_physical: None,
            from_physical: None,
        };
        if self.subdevice_flags(subdevice)? & sys::SDF_SOFT_CALIBRATED != 0 {
            if let Some((to, from)) = self.softcal(subdevice, channel, range) {
                converter.to_physical = Some(to);
                converter.from_physical = Some(from);
            } else {
                tracing::warn!(
                    "{}: subdevice {subdevice} is soft-calibrated but has no calibration file \
                     (run comedi_soft_calibrate); converting linearly over the range",
                    self.path
                );
            }
        }
        Ok(converter)
    }

    fn softcal(
        &self,
        subdevice: u32,
        channel: u32,
        range: u32,
    ) -> Option<(sys::comedi_polynomial_t, sys::comedi_polynomial_t)> {
        // SAFETY: valid handle; the returned path is malloc'ed and freed here.
        let path = unsafe { self.sys().comedi_get_default_calibration_path(self.it()) };
        if path.is_null() {
            return None;
        }
        // SAFETY: path is a NUL-terminated string from comedilib.
        let calibration = unsafe { self.sys().comedi_parse_calibration_file(path) };
        // SAFETY: comedilib allocates the path with malloc.
        unsafe { libc::free(path.cast()) };
        if calibration.is_null() {
            return None;
        }
        let zero = sys::comedi_polynomial_t {
            coefficients: [0.0; 4],
            expansion_origin: 0.0,
            order: 0,
        };
        let (mut to, mut from) = (zero, zero);
        // SAFETY: calibration is a valid parsed calibration; the polynomials are
        // writable; the calibration is freed once, after both calls.
        let ok = unsafe {
            let a = self.sys().comedi_get_softcal_converter(
                subdevice,
                channel,
                range,
                sys::COMEDI_TO_PHYSICAL,
                calibration,
                &mut to,
            );
            let b = self.sys().comedi_get_softcal_converter(
                subdevice,
                channel,
                range,
                sys::COMEDI_FROM_PHYSICAL,
                calibration,
                &mut from,
            );
            self.sys().comedi_cleanup_calibration(calibration);
            a == 0 && b == 0
        };
        ok.then_some((to, from))
    }

    /// Raw sample → physical units.
    pub fn to_physical(&self, converter: &Converter, raw: u32) -> f64 {
        match &converter.to_physical {
            // SAFETY: the polynomial is a valid value owned by the converter.
            Some(p) => unsafe { self.sys().comedi_to_physical(raw, p) },
            None => {
                let mut rg = converter.range;
                // SAFETY: rg is a valid, writable comedi_range for the call.
                unsafe { self.sys().comedi_to_phys(raw, &mut rg, converter.maxdata) }
            }
        }
    }

    /// Physical units → raw sample (clipped to the range by comedilib).
    pub fn from_physical(&self, converter: &Converter, value: f64) -> u32 {
        match &converter.from_physical {
            // SAFETY: the polynomial is a valid value owned by the converter.
            Some(p) => unsafe { self.sys().comedi_from_physical(value, p) },
            None => {
                let mut rg = converter.range;
                // SAFETY: rg is a valid, writable comedi_range for the call.
                unsafe {
                    self.sys()
                        .comedi_from_phys(value, &mut rg, converter.maxdata)
                }
            }
        }
    }

    /// One software-timed sample.
    pub fn data_read(
        &self,
        subdevice: u32,
        channel: u32,
        range: u32,
        aref: u32,
    ) -> Result<u32, ComediError> {
        let mut raw: sys::lsampl_t = 0;
        // SAFETY: valid handle; raw is writable.
        let rc = unsafe {
            self.sys()
                .comedi_data_read(self.it(), subdevice, channel, range, aref, &mut raw)
        };
        self.check("comedi_data_read", rc)?;
        Ok(raw)
    }

    pub fn data_write(
        &self,
        subdevice: u32,
        channel: u32,
        range: u32,
        aref: u32,
        raw: u32,
    ) -> Result<(), ComediError> {
        // SAFETY: valid handle.
        let rc = unsafe {
            self.sys()
                .comedi_data_write(self.it(), subdevice, channel, range, aref, raw)
        };
        self.check("comedi_data_write", rc).map(|_| ())
    }

    /// `comedi_command_test`: 0 = accepted as is; 1–5 = the stage that changed or
    /// refused something (the command is updated in place).
    pub fn command_test(&self, cmd: &mut sys::comedi_cmd) -> Result<i32, ComediError> {
        // SAFETY: valid handle; cmd and its chanlist are valid for the call.
        let rc = unsafe { self.sys().comedi_command_test(self.it(), cmd) };
        if rc < 0 {
            return Err(self.failed("comedi_command_test"));
        }
        Ok(rc)
    }

    pub fn command(&self, cmd: &mut sys::comedi_cmd) -> Result<(), ComediError> {
        // SAFETY: valid handle; cmd and its chanlist are valid for the call (the
        // driver copies the channel list).
        let rc = unsafe { self.sys().comedi_command(self.it(), cmd) };
        self.check("comedi_command", rc).map(|_| ())
    }

    pub fn cancel(&self, subdevice: u32) -> Result<(), ComediError> {
        // SAFETY: valid handle.
        let rc = unsafe { self.sys().comedi_cancel(self.it(), subdevice) };
        self.check("comedi_cancel", rc).map(|_| ())
    }

    /// The file descriptor a command's data is read from.
    pub fn fileno(&self) -> Result<i32, ComediError> {
        // SAFETY: valid handle.
        let rc = unsafe { self.sys().comedi_fileno(self.it()) };
        self.check("comedi_fileno", rc).map(|fd| fd as i32)
    }

    pub fn buffer_size(&self, subdevice: u32) -> Result<u32, ComediError> {
        // SAFETY: valid handle.
        let rc = unsafe { self.sys().comedi_get_buffer_size(self.it(), subdevice) };
        self.check("comedi_get_buffer_size", rc)
    }
}
