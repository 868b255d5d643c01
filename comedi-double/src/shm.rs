//! The board state shared between processes: `/dev/shm/hybrot_comedi_double_<key>`,
//! mapped with `mmap` and accessed only through atomics.
//!
//! Layout (native endianness, `#[repr(C)]`): a magic, the board epoch (CLOCK_MONOTONIC
//! ns, set once by the first opener), then per AO channel the last raw value written
//! and a history ring of the last [`HISTORY`] writes `(t_ns, f32 volts)`. Each ring
//! entry is a seqlock: a writer claims index `n` by bumping the channel's counter, marks
//! the entry `2n + 1` (in progress), stores time and value, then marks it `2n + 2`
//! (complete) with Release. A reader scans back from the counter and keeps only
//! entries whose mark reads `2n + 2` before and after the data, so a torn or
//! overwritten entry is ignored rather than misread.
//!
//! The file outlives the processes (tmpfs, until it is deleted or the machine
//! reboots): like a real board, AO keeps its last value and the epoch stays fixed.

use std::ffi::{c_int, CString};
use std::path::PathBuf;
use std::ptr::NonNull;
use std::sync::atomic::{fence, AtomicU32, AtomicU64, Ordering};

use crate::time::monotonic_ns;

/// AO channels with a history ring.
pub const AO_CHANNELS: usize = 2;
/// Writes remembered per AO channel.
pub const HISTORY: usize = 1024;
/// Layout version 1.
const MAGIC: u64 = u64::from_le_bytes(*b"HYBCDv01");

#[repr(C)]
struct Entry {
    seq: AtomicU64,
    t_ns: AtomicU64,
    volts: AtomicU32,
    _pad: AtomicU32,
}

#[repr(C)]
struct Channel {
    claimed: AtomicU64,
    last_raw: AtomicU32,
    _pad: AtomicU32,
    entries: [Entry; HISTORY],
}

#[repr(C)]
struct Layout {
    magic: AtomicU64,
    epoch_ns: AtomicU64,
    channels: [Channel; AO_CHANNELS],
}

/// One process's mapping of the shared state.
pub struct SharedState {
    ptr: NonNull<Layout>,
    path: PathBuf,
}

// SAFETY: the mapping is only ever accessed through atomics.
unsafe impl Send for SharedState {}
// SAFETY: as above.
unsafe impl Sync for SharedState {}

impl std::fmt::Debug for SharedState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SharedState")
            .field("path", &self.path)
            .finish()
    }
}

impl SharedState {
    /// The state file of `key` (already sanitised).
    pub fn path_for(key: &str) -> PathBuf {
        PathBuf::from(format!("/dev/shm/hybrot_comedi_double_{key}"))
    }

    /// Opens (creating if needed) and maps the state file of `key`; sets the epoch if
    /// this is the first opener. Errors are errno values.
    pub fn open(key: &str) -> Result<Self, c_int> {
        let path = Self::path_for(key);
        let cpath = CString::new(path.as_os_str().as_encoded_bytes()).map_err(|_| libc::EINVAL)?;
        let len = std::mem::size_of::<Layout>();
        // SAFETY: plain syscalls on a NUL-terminated path and our own fd.
        unsafe {
            let fd = libc::open(
                cpath.as_ptr(),
                libc::O_RDWR | libc::O_CREAT | libc::O_CLOEXEC,
                0o600,
            );
            if fd < 0 {
                return Err(last_os_errno());
            }
            let mut st: libc::stat = std::mem::zeroed();
            if libc::fstat(fd, &mut st) != 0 {
                let e = last_os_errno();
                libc::close(fd);
                return Err(e);
            }
            // Only ever grow: a zero-filled file is a valid, empty state.
            if (st.st_size as u64) < len as u64 && libc::ftruncate(fd, len as libc::off_t) != 0 {
                let e = last_os_errno();
                libc::close(fd);
                return Err(e);
            }
            let p = libc::mmap(
                std::ptr::null_mut(),
                len,
                libc::PROT_READ | libc::PROT_WRITE,
                libc::MAP_SHARED,
                fd,
                0,
            );
            let e = last_os_errno();
            libc::close(fd);
            if p == libc::MAP_FAILED {
                return Err(e);
            }
            let Some(ptr) = NonNull::new(p.cast::<Layout>()) else {
                return Err(libc::ENOMEM);
            };
            let state = SharedState { ptr, path };
            let layout = state.layout();
            match layout
                .magic
                .compare_exchange(0, MAGIC, Ordering::AcqRel, Ordering::Acquire)
            {
                Ok(_) => {}
                Err(m) if m == MAGIC => {}
                // Another layout: refuse rather than misread it.
                Err(_) => return Err(libc::EPROTO),
            }
            let _ = layout.epoch_ns.compare_exchange(
                0,
                monotonic_ns().max(1),
                Ordering::AcqRel,
                Ordering::Acquire,
            );
            Ok(state)
        }
    }

    fn layout(&self) -> &Layout {
        // SAFETY: the mapping lives as long as `self` and holds a `Layout`, every field
        // of which is an atomic (all-zero is a valid value).
        unsafe { self.ptr.as_ref() }
    }

    /// Path of the state file.
    pub fn path(&self) -> &std::path::Path {
        &self.path
    }

    /// CLOCK_MONOTONIC ns of board time 0.
    pub fn epoch_ns(&self) -> u64 {
        self.layout().epoch_ns.load(Ordering::Acquire)
    }

    /// Records a write of `raw` (= `volts`) to AO channel `ch` at `t_ns`.
    pub fn record_ao(&self, ch: usize, t_ns: u64, volts: f32, raw: u32) {
        let Some(c) = self.layout().channels.get(ch) else {
            return;
        };
        let n = c.claimed.fetch_add(1, Ordering::AcqRel);
        let e = &c.entries[(n % HISTORY as u64) as usize];
        e.seq.store(2 * n + 1, Ordering::Relaxed);
        fence(Ordering::Release);
        e.t_ns.store(t_ns, Ordering::Relaxed);
        e.volts.store(volts.to_bits(), Ordering::Relaxed);
        e.seq.store(2 * n + 2, Ordering::Release);
        c.last_raw.store(raw, Ordering::Release);
    }

    /// Last raw value written to AO channel `ch` (0 if none).
    pub fn ao_last_raw(&self, ch: usize) -> u32 {
        self.layout()
            .channels
            .get(ch)
            .map_or(0, |c| c.last_raw.load(Ordering::Acquire))
    }

    /// Volts on AO channel `ch` as of `t_ns`: the latest write with time <= `t_ns`,
    /// 0 V if there was none. If every remembered write is later than `t_ns` (more
    /// than [`HISTORY`] writes since), the oldest remembered one.
    pub fn ao_volts_at(&self, ch: usize, t_ns: u64) -> f32 {
        let Some(c) = self.layout().channels.get(ch) else {
            return 0.0;
        };
        let n = c.claimed.load(Ordering::Acquire);
        let lo = n.saturating_sub(HISTORY as u64);
        let mut oldest = None;
        for idx in (lo..n).rev() {
            let Some((t, v)) = read_entry(&c.entries[(idx % HISTORY as u64) as usize], idx) else {
                continue;
            };
            if t <= t_ns {
                return v;
            }
            oldest = Some(v);
        }
        if lo > 0 {
            oldest.unwrap_or(0.0)
        } else {
            0.0
        }
    }
}

/// Reads entry `idx` if it is complete and not being overwritten; waits a little for
/// a write in progress.
fn read_entry(e: &Entry, idx: u64) -> Option<(u64, f32)> {
    let want = 2 * idx + 2;
    for _ in 0..256 {
        let s1 = e.seq.load(Ordering::Acquire);
        if s1 == 2 * idx + 1 {
            std::hint::spin_loop();
            continue;
        }
        if s1 != want {
            return None;
        }
        let t = e.t_ns.load(Ordering::Relaxed);
        let v = f32::from_bits(e.volts.load(Ordering::Relaxed));
        fence(Ordering::Acquire);
        if e.seq.load(Ordering::Relaxed) == want {
            return Some((t, v));
        }
    }
    None
}

impl Drop for SharedState {
    fn drop(&mut self) {
        // SAFETY: unmaps exactly the mapping made in `open`.
        unsafe {
            libc::munmap(self.ptr.as_ptr().cast(), std::mem::size_of::<Layout>());
        }
    }
}

pub(crate) fn last_os_errno() -> c_int {
    std::io::Error::last_os_error()
        .raw_os_error()
        .unwrap_or(libc::EIO)
}
