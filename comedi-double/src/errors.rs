//! comedilib-style error reporting: a per-thread last error (`comedi_errno`) and
//! `comedi_strerror` texts that stay valid forever.

use std::cell::Cell;
use std::collections::HashMap;
use std::ffi::{c_char, c_int, CStr, CString};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::{Mutex, OnceLock};

/// comedilib's own error codes (`comedi_errno.h`).
pub const COMEDI_NOERROR: c_int = 0x1000;
pub const EUNKNOWN: c_int = COMEDI_NOERROR + 1;
pub const EBAD_CT: c_int = COMEDI_NOERROR + 2;
pub const EINVAL_SUBD: c_int = COMEDI_NOERROR + 3;
pub const EINVAL_CHAN: c_int = COMEDI_NOERROR + 4;
pub const EBUF_OVR: c_int = COMEDI_NOERROR + 5;
pub const EBUF_UNDR: c_int = COMEDI_NOERROR + 6;
pub const ECMDNOTSUPP: c_int = COMEDI_NOERROR + 7;
pub const ENOTSUPPORTED: c_int = COMEDI_NOERROR + 8;

/// comedilib's texts for its own codes, in code order from `COMEDI_NOERROR`.
static COMEDI_STRINGS: [&CStr; 9] = [
    c"No error",
    c"Unknown error",
    c"Bad comedi_t structure",
    c"Invalid subdevice",
    c"Invalid channel",
    c"Buffer overflow",
    c"Buffer underflow",
    c"Command not supported",
    c"Not supported",
];

thread_local! {
    static LAST_ERROR: Cell<c_int> = const { Cell::new(0) };
}

/// Records `e` as this thread's last error.
pub fn set_errno(e: c_int) {
    LAST_ERROR.with(|c| c.set(e));
}

/// This thread's last error.
pub fn errno() -> c_int {
    LAST_ERROR.with(Cell::get)
}

/// `comedi_strerror`: comedilib's text for its own codes, the C library's for the
/// rest. The pointer stays valid for the life of the process.
pub fn strerror(n: c_int) -> *const c_char {
    if (COMEDI_NOERROR..COMEDI_NOERROR + COMEDI_STRINGS.len() as c_int).contains(&n) {
        return COMEDI_STRINGS[(n - COMEDI_NOERROR) as usize].as_ptr();
    }
    static CACHE: OnceLock<Mutex<HashMap<c_int, &'static CStr>>> = OnceLock::new();
    let cache = CACHE.get_or_init(|| Mutex::new(HashMap::new()));
    let mut cache = cache.lock().unwrap_or_else(|e| e.into_inner());
    cache
        .entry(n)
        .or_insert_with(|| Box::leak(libc_strerror(n).into_boxed_c_str()))
        .as_ptr()
}

fn libc_strerror(n: c_int) -> CString {
    let mut buf = [0u8; 256];
    // SAFETY: the buffer is writable for its whole length; libc's `strerror_r` is the
    // XSI one, which always NUL-terminates within `buflen`.
    unsafe { libc::strerror_r(n, buf.as_mut_ptr().cast(), buf.len()) };
    let text = CStr::from_bytes_until_nul(&buf)
        .ok()
        .map(CStr::to_owned)
        .filter(|t| !t.is_empty());
    text.unwrap_or_else(|| CString::new(format!("Unknown error {n}")).unwrap_or_default())
}

/// Runs `f`, turning a panic into `on_panic` (errno `EUNKNOWN`) so that no unwind
/// crosses the C boundary.
pub fn guard<R>(on_panic: R, f: impl FnOnce() -> R) -> R {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(r) => r,
        Err(_) => {
            set_errno(EUNKNOWN);
            on_panic
        }
    }
}

/// Sets errno to `e` and returns `value`.
pub fn fail<R>(e: c_int, value: R) -> R {
    set_errno(e);
    value
}
