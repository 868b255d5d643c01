//! The exported C ABI. Every function catches panics (they never unwind into C) and
//! reports errors through [`crate::errors`].
//!
//! # Safety (all functions)
//! `it` must be NULL or a handle returned by [`comedi_open`] and not yet passed to
//! [`comedi_close`]; other pointers must be NULL or valid for the access comedilib
//! documents (a NUL-terminated path, one writable `lsampl_t`, a whole `comedi_cmd`
//! whose `chanlist` holds `chanlist_len` entries, ...).

use std::ffi::{c_char, c_int, c_uint, CStr};
use std::ptr;

use comedi_sys::{
    comedi_calibration_t, comedi_cmd, comedi_conversion_direction, comedi_oor_behavior,
    comedi_polynomial_t, comedi_range, comedi_t, lsampl_t, COMEDI_MAX_NUM_POLYNOMIAL_COEFFICIENTS,
};

use crate::board::{self, subdevice, BOARD_NAME, DRIVER_NAME, VERSION_CODE};
use crate::device::{open_with, Device, DEVICE_MAGIC, N_SUBDEVICES};
use crate::errors::{fail, guard, EBAD_CT};
use crate::settings::Settings;

/// The device behind `it`, or None with errno EBAD_CT.
unsafe fn dev<'a>(it: *mut comedi_t) -> Option<&'a Device> {
    if it.is_null() {
        return fail(EBAD_CT, None);
    }
    // SAFETY: the caller passes a live handle from `comedi_open`.
    let d = unsafe { &*it.cast::<Device>() };
    if d.magic != DEVICE_MAGIC {
        return fail(EBAD_CT, None);
    }
    Some(d)
}

fn or_fail<T>(r: Result<T, c_int>, on_err: T) -> T {
    r.unwrap_or_else(|e| fail(e, on_err))
}

/// Opens the simulated board (any path starting with `/dev/comedi`); NULL with errno
/// ENOENT for other paths or the `missing-device` fault, EINVAL for bad settings.
///
/// # Safety
/// `path` must be NULL or NUL-terminated.
#[no_mangle]
pub unsafe extern "C" fn comedi_open(path: *const c_char) -> *mut comedi_t {
    guard(ptr::null_mut(), || {
        if path.is_null() {
            return fail(libc::ENOENT, ptr::null_mut());
        }
        // SAFETY: NUL-terminated per the contract.
        let path = unsafe { CStr::from_ptr(path) };
        let settings = match Settings::from_env() {
            Ok(s) => s,
            Err(e) => {
                eprintln!("comedi_double: {e}");
                return fail(libc::EINVAL, ptr::null_mut());
            }
        };
        match open_with(settings, path.to_bytes()) {
            Ok(d) => Box::into_raw(d).cast::<comedi_t>(),
            Err(e) => fail(e, ptr::null_mut()),
        }
    })
}

/// Stops any stream, closes the fd and frees the handle.
///
/// # Safety
/// See the module docs; `it` is invalid afterwards.
#[no_mangle]
pub unsafe extern "C" fn comedi_close(it: *mut comedi_t) -> c_int {
    guard(-1, || {
        // SAFETY: checked handle.
        if unsafe { dev(it) }.is_none() {
            return -1;
        }
        // SAFETY: `it` came from `Box::into_raw` in `comedi_open`.
        let mut d = unsafe { Box::from_raw(it.cast::<Device>()) };
        d.shutdown();
        d.magic = 0;
        drop(d);
        0
    })
}

/// Text of error `errnum` (static, valid forever).
///
/// # Safety
/// Always safe to call.
#[no_mangle]
pub unsafe extern "C" fn comedi_strerror(errnum: c_int) -> *const c_char {
    guard(c"Unknown error".as_ptr(), || {
        crate::errors::strerror(errnum)
    })
}

/// This thread's last error.
///
/// # Safety
/// Always safe to call.
#[no_mangle]
pub unsafe extern "C" fn comedi_errno() -> c_int {
    guard(crate::errors::EUNKNOWN, crate::errors::errno)
}

/// Read end of the acquisition pipe (the same fd for the device's lifetime).
///
/// # Safety
/// See the module docs.
#[no_mangle]
pub unsafe extern "C" fn comedi_fileno(it: *mut comedi_t) -> c_int {
    // SAFETY: checked handle.
    guard(-1, || unsafe { dev(it) }.map_or(-1, Device::fileno))
}

/// Sets comedilib's global out-of-range behaviour; returns the old one.
///
/// # Safety
/// Always safe to call.
#[no_mangle]
pub unsafe extern "C" fn comedi_set_global_oor_behavior(
    behavior: comedi_oor_behavior,
) -> comedi_oor_behavior {
    guard(behavior, || board::set_oor(behavior))
}

/// 3 (AI, AO, DIO).
///
/// # Safety
/// See the module docs.
#[no_mangle]
pub unsafe extern "C" fn comedi_get_n_subdevices(it: *mut comedi_t) -> c_int {
    // SAFETY: checked handle.
    guard(-1, || unsafe { dev(it) }.map_or(-1, |_| N_SUBDEVICES))
}

/// 0x000700 (0.7.0).
///
/// # Safety
/// See the module docs.
#[no_mangle]
pub unsafe extern "C" fn comedi_get_version_code(it: *mut comedi_t) -> c_int {
    // SAFETY: checked handle.
    guard(-1, || unsafe { dev(it) }.map_or(-1, |_| VERSION_CODE))
}

/// `"comedi_double"`.
///
/// # Safety
/// See the module docs.
#[no_mangle]
pub unsafe extern "C" fn comedi_get_driver_name(it: *mut comedi_t) -> *const c_char {
    // SAFETY: checked handle.
    guard(ptr::null(), || {
        unsafe { dev(it) }.map_or(ptr::null(), |_| DRIVER_NAME.as_ptr())
    })
}

/// `"hybrot-double"`.
///
/// # Safety
/// See the module docs.
#[no_mangle]
pub unsafe extern "C" fn comedi_get_board_name(it: *mut comedi_t) -> *const c_char {
    // SAFETY: checked handle.
    guard(ptr::null(), || {
        unsafe { dev(it) }.map_or(ptr::null(), |_| BOARD_NAME.as_ptr())
    })
}

/// `COMEDI_SUBD_*` of `subdevice`; -1 / EINVAL if there is none.
///
/// # Safety
/// See the module docs.
#[no_mangle]
pub unsafe extern "C" fn comedi_get_subdevice_type(it: *mut comedi_t, subdevice: c_uint) -> c_int {
    guard(-1, || {
        // SAFETY: checked handle.
        if unsafe { dev(it) }.is_none() {
            return -1;
        }
        board::subdevice(subdevice).map_or_else(|| fail(libc::EINVAL, -1), |s| s.kind as c_int)
    })
}

/// First subdevice `>= subd` of type `type_`; -1 / ENODEV if none.
///
/// # Safety
/// See the module docs.
#[no_mangle]
pub unsafe extern "C" fn comedi_find_subdevice_by_type(
    it: *mut comedi_t,
    type_: c_int,
    subd: c_uint,
) -> c_int {
    guard(-1, || {
        // SAFETY: checked handle.
        if unsafe { dev(it) }.is_none() {
            return -1;
        }
        (subd..N_SUBDEVICES as c_uint)
            .find(|&i| subdevice(i).is_some_and(|s| s.kind as c_int == type_))
            .map_or_else(|| fail(libc::ENODEV, -1), |i| i as c_int)
    })
}

/// `SDF_*` flags; AI adds SDF_BUSY (command attached) and SDF_RUNNING (producing).
///
/// # Safety
/// See the module docs.
#[no_mangle]
pub unsafe extern "C" fn comedi_get_subdevice_flags(it: *mut comedi_t, subdevice: c_uint) -> c_int {
    guard(-1, || {
        // SAFETY: checked handle.
        let Some(d) = (unsafe { dev(it) }) else {
            return -1;
        };
        d.subdevice_flags(subdevice)
            .map_or_else(|| fail(libc::EINVAL, -1), |f| f as c_int)
    })
}

/// Channels of `subdevice`; -1 / EINVAL if there is none.
///
/// # Safety
/// See the module docs.
#[no_mangle]
pub unsafe extern "C" fn comedi_get_n_channels(it: *mut comedi_t, subdevice: c_uint) -> c_int {
    guard(-1, || {
        // SAFETY: checked handle.
        if unsafe { dev(it) }.is_none() {
            return -1;
        }
        board::subdevice(subdevice).map_or_else(|| fail(libc::EINVAL, -1), |s| s.n_chan as c_int)
    })
}

/// Largest raw value; 0 / EINVAL for a bad subdevice or channel.
///
/// # Safety
/// See the module docs.
#[no_mangle]
pub unsafe extern "C" fn comedi_get_maxdata(
    it: *mut comedi_t,
    subdevice: c_uint,
    chan: c_uint,
) -> lsampl_t {
    guard(0, || {
        // SAFETY: checked handle.
        if unsafe { dev(it) }.is_none() {
            return 0;
        }
        match board::subdevice(subdevice) {
            Some(s) if chan < s.n_chan => s.maxdata,
            _ => fail(libc::EINVAL, 0),
        }
    })
}

/// Number of ranges; -1 / EINVAL for a bad subdevice/channel or the `bad-range` fault.
///
/// # Safety
/// See the module docs.
#[no_mangle]
pub unsafe extern "C" fn comedi_get_n_ranges(
    it: *mut comedi_t,
    subdevice: c_uint,
    chan: c_uint,
) -> c_int {
    guard(-1, || {
        // SAFETY: checked handle.
        let Some(d) = (unsafe { dev(it) }) else {
            return -1;
        };
        or_fail(d.n_ranges(subdevice, chan), -1)
    })
}

/// The range, valid until `comedi_close`; NULL / EINVAL for a bad subdevice, channel or
/// range, or the `bad-range` fault.
///
/// # Safety
/// See the module docs; the result must be treated as read-only.
#[no_mangle]
pub unsafe extern "C" fn comedi_get_range(
    it: *mut comedi_t,
    subdevice: c_uint,
    chan: c_uint,
    range: c_uint,
) -> *mut comedi_range {
    guard(ptr::null_mut(), || {
        // SAFETY: checked handle.
        let Some(d) = (unsafe { dev(it) }) else {
            return ptr::null_mut();
        };
        or_fail(d.range(subdevice, chan, range), ptr::null_mut())
    })
}

/// Size of the AI buffer (the pipe) in bytes; -1 / EINVAL for other subdevices.
///
/// # Safety
/// See the module docs.
#[no_mangle]
pub unsafe extern "C" fn comedi_get_buffer_size(it: *mut comedi_t, subdevice: c_uint) -> c_int {
    guard(-1, || {
        // SAFETY: checked handle.
        let Some(d) = (unsafe { dev(it) }) else {
            return -1;
        };
        or_fail(d.buffer_size(subdevice), -1)
    })
}

/// comedilib's `comedi_to_phys`.
///
/// # Safety
/// `rng` must be NULL or valid for reads.
#[no_mangle]
pub unsafe extern "C" fn comedi_to_phys(
    data: lsampl_t,
    rng: *mut comedi_range,
    maxdata: lsampl_t,
) -> f64 {
    guard(f64::NAN, || {
        // SAFETY: NULL or valid per the contract.
        match unsafe { rng.as_ref() } {
            Some(r) => board::to_phys(data, r.min, r.max, maxdata),
            None => f64::NAN,
        }
    })
}

/// comedilib's `comedi_from_phys`.
///
/// # Safety
/// `rng` must be NULL or valid for reads.
#[no_mangle]
pub unsafe extern "C" fn comedi_from_phys(
    data: f64,
    rng: *mut comedi_range,
    maxdata: lsampl_t,
) -> lsampl_t {
    guard(0, || {
        // SAFETY: NULL or valid per the contract.
        match unsafe { rng.as_ref() } {
            Some(r) => board::from_phys(data, r.min, r.max, maxdata),
            None => 0,
        }
    })
}

/// One sample now; returns 1 (samples read) or -1.
///
/// # Safety
/// See the module docs; `data` must be valid for one write.
#[no_mangle]
pub unsafe extern "C" fn comedi_data_read(
    it: *mut comedi_t,
    subd: c_uint,
    chan: c_uint,
    range: c_uint,
    aref: c_uint,
    data: *mut lsampl_t,
) -> c_int {
    guard(-1, || {
        // SAFETY: checked handle.
        let Some(d) = (unsafe { dev(it) }) else {
            return -1;
        };
        if data.is_null() {
            return fail(libc::EFAULT, -1);
        }
        match d.data_read(subd, chan, range, aref) {
            Ok(v) => {
                // SAFETY: non-null and writable per the contract.
                unsafe { data.write(v) };
                1
            }
            Err(e) => fail(e, -1),
        }
    })
}

/// Writes one AO (shared between processes) or DIO value; returns 1 or -1.
///
/// # Safety
/// See the module docs.
#[no_mangle]
pub unsafe extern "C" fn comedi_data_write(
    it: *mut comedi_t,
    subd: c_uint,
    chan: c_uint,
    range: c_uint,
    aref: c_uint,
    data: lsampl_t,
) -> c_int {
    guard(-1, || {
        // SAFETY: checked handle.
        let Some(d) = (unsafe { dev(it) }) else {
            return -1;
        };
        or_fail(d.data_write(subd, chan, range, aref, data).map(|()| 1), -1)
    })
}

/// Stops the AI stream (joins its thread) and discards unread data; 0 or -1.
///
/// # Safety
/// See the module docs.
#[no_mangle]
pub unsafe extern "C" fn comedi_cancel(it: *mut comedi_t, subdevice: c_uint) -> c_int {
    guard(-1, || {
        // SAFETY: checked handle.
        let Some(d) = (unsafe { dev(it) }) else {
            return -1;
        };
        or_fail(d.cancel(subdevice).map(|()| 0), -1)
    })
}

/// Starts an AI stream; -1 / EINVAL if `comedi_command_test` would not return 0 (the
/// adjusted arguments are written back), EBUSY while a stream runs.
///
/// # Safety
/// See the module docs.
#[no_mangle]
pub unsafe extern "C" fn comedi_command(it: *mut comedi_t, cmd: *mut comedi_cmd) -> c_int {
    guard(-1, || {
        // SAFETY: checked handle.
        let Some(d) = (unsafe { dev(it) }) else {
            return -1;
        };
        // SAFETY: NULL or valid per the contract.
        let Some(cmd) = (unsafe { cmd.as_mut() }) else {
            return fail(libc::EFAULT, -1);
        };
        or_fail(d.command(cmd).map(|()| 0), -1)
    })
}

/// Checks (and adjusts) a command: 0 ok, 1 unsupported source, 2 incompatible sources,
/// 3 argument adjusted, 4 bad channel list; -1 / EINVAL for a subdevice other than AI.
///
/// # Safety
/// See the module docs.
#[no_mangle]
pub unsafe extern "C" fn comedi_command_test(it: *mut comedi_t, cmd: *mut comedi_cmd) -> c_int {
    guard(-1, || {
        // SAFETY: checked handle.
        let Some(d) = (unsafe { dev(it) }) else {
            return -1;
        };
        // SAFETY: NULL or valid per the contract.
        let Some(cmd) = (unsafe { cmd.as_mut() }) else {
            return fail(libc::EFAULT, -1);
        };
        or_fail(d.command_test(cmd), -1)
    })
}

/// Bytes waiting in the AI buffer.
///
/// # Safety
/// See the module docs.
#[no_mangle]
pub unsafe extern "C" fn comedi_get_buffer_contents(it: *mut comedi_t, subdev: c_uint) -> c_int {
    guard(-1, || {
        // SAFETY: checked handle.
        let Some(d) = (unsafe { dev(it) }) else {
            return -1;
        };
        or_fail(d.buffer_contents(subdev), -1)
    })
}

/// The double has no calibration files: NULL, errno ENOENT.
///
/// # Safety
/// Always safe to call.
#[no_mangle]
pub unsafe extern "C" fn comedi_parse_calibration_file(
    _cal_file_path: *const c_char,
) -> *mut comedi_calibration_t {
    guard(ptr::null_mut(), || fail(libc::ENOENT, ptr::null_mut()))
}

/// NULL: the double has no calibration file.
///
/// # Safety
/// Always safe to call.
#[no_mangle]
pub unsafe extern "C" fn comedi_get_default_calibration_path(_dev: *mut comedi_t) -> *mut c_char {
    guard(ptr::null_mut(), || fail(libc::ENOENT, ptr::null_mut()))
}

/// Nothing to free (no calibration is ever returned).
///
/// # Safety
/// Always safe to call.
#[no_mangle]
pub unsafe extern "C" fn comedi_cleanup_calibration(_calibration: *mut comedi_calibration_t) {}

/// -1: no software calibration (errno ENOTSUPPORTED).
///
/// # Safety
/// Always safe to call.
#[no_mangle]
pub unsafe extern "C" fn comedi_get_softcal_converter(
    _subdevice: c_uint,
    _channel: c_uint,
    _range: c_uint,
    _direction: comedi_conversion_direction,
    _calibration: *const comedi_calibration_t,
    _polynomial: *mut comedi_polynomial_t,
) -> c_int {
    guard(-1, || fail(crate::errors::ENOTSUPPORTED, -1))
}

/// `sum_i c_i (x - origin)^i` for `i = 0..=order` (NaN for an order beyond the
/// coefficient array).
fn apply_polynomial(p: &comedi_polynomial_t, x: f64) -> f64 {
    if p.order >= COMEDI_MAX_NUM_POLYNOMIAL_COEFFICIENTS {
        return f64::NAN;
    }
    let mut value = 0.0;
    let mut term = 1.0;
    for c in &p.coefficients[..=p.order as usize] {
        value += c * term;
        term *= x - p.expansion_origin;
    }
    value
}

/// comedilib's `comedi_to_physical`: the polynomial at `data`.
///
/// # Safety
/// `conversion_polynomial` must be NULL or valid for reads.
#[no_mangle]
pub unsafe extern "C" fn comedi_to_physical(
    data: lsampl_t,
    conversion_polynomial: *const comedi_polynomial_t,
) -> f64 {
    guard(f64::NAN, || {
        // SAFETY: NULL or valid per the contract.
        match unsafe { conversion_polynomial.as_ref() } {
            Some(p) => apply_polynomial(p, f64::from(data)),
            None => f64::NAN,
        }
    })
}

/// comedilib's `comedi_from_physical`: the polynomial at `data`, rounded to nearest,
/// 0 below 0.
///
/// # Safety
/// `conversion_polynomial` must be NULL or valid for reads.
#[no_mangle]
pub unsafe extern "C" fn comedi_from_physical(
    data: f64,
    conversion_polynomial: *const comedi_polynomial_t,
) -> lsampl_t {
    guard(0, || {
        // SAFETY: NULL or valid per the contract.
        let Some(p) = (unsafe { conversion_polynomial.as_ref() }) else {
            return 0;
        };
        let v = apply_polynomial(p, data);
        if v.is_nan() || v < 0.0 {
            return 0;
        }
        // Saturates above u32::MAX.
        v.round_ties_even() as lsampl_t
    })
}

/// Compile-time check that every export has exactly the signature of the matching
/// `Comedilib` field (which `--dynamic-link-require-all` resolves at load time).
#[allow(dead_code)]
fn signatures_match_bindings(lib: &mut comedi_sys::Comedilib) {
    lib.comedi_open = comedi_open;
    lib.comedi_close = comedi_close;
    lib.comedi_strerror = comedi_strerror;
    lib.comedi_errno = comedi_errno;
    lib.comedi_fileno = comedi_fileno;
    lib.comedi_set_global_oor_behavior = comedi_set_global_oor_behavior;
    lib.comedi_get_n_subdevices = comedi_get_n_subdevices;
    lib.comedi_get_version_code = comedi_get_version_code;
    lib.comedi_get_driver_name = comedi_get_driver_name;
    lib.comedi_get_board_name = comedi_get_board_name;
    lib.comedi_get_subdevice_type = comedi_get_subdevice_type;
    lib.comedi_find_subdevice_by_type = comedi_find_subdevice_by_type;
    lib.comedi_get_subdevice_flags = comedi_get_subdevice_flags;
    lib.comedi_get_n_channels = comedi_get_n_channels;
    lib.comedi_get_maxdata = comedi_get_maxdata;
    lib.comedi_get_n_ranges = comedi_get_n_ranges;
    lib.comedi_get_range = comedi_get_range;
    lib.comedi_get_buffer_size = comedi_get_buffer_size;
    lib.comedi_to_phys = comedi_to_phys;
    lib.comedi_from_phys = comedi_from_phys;
    lib.comedi_data_read = comedi_data_read;
    lib.comedi_data_write = comedi_data_write;
    lib.comedi_cancel = comedi_cancel;
    lib.comedi_command = comedi_command;
    lib.comedi_command_test = comedi_command_test;
    lib.comedi_get_buffer_contents = comedi_get_buffer_contents;
    lib.comedi_parse_calibration_file = comedi_parse_calibration_file;
    lib.comedi_get_default_calibration_path = comedi_get_default_calibration_path;
    lib.comedi_cleanup_calibration = comedi_cleanup_calibration;
    lib.comedi_get_softcal_converter = comedi_get_softcal_converter;
    lib.comedi_to_physical = comedi_to_physical;
    lib.comedi_from_physical = comedi_from_physical;
}
