//! Streaming acquisition on AI: `comedi_command_test`'s checks and the writer thread
//! that feeds the device's pipe.
//!
//! Timing: scan `k` of a stream started at `stream_start` (CLOCK_MONOTONIC at
//! `comedi_command`) has sample time `t_k = stream_start + k·P` and is written into
//! the pipe as soon as the clock reaches `t_k` (scan 0 at once). After a stall of the
//! writer every scan that has fallen due is written in one go, each with the value at
//! its own `t_k`: nothing is lost, only late. The end of a stream (stop count reached,
//! buffer overrun, `overrun-after` fault, cancel) closes the pipe's write end, so the
//! reader drains what is there and then reads EOF.

use std::ffi::c_int;
use std::os::fd::{AsRawFd, OwnedFd};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;

use comedi_sys::{
    comedi_cmd, cr_aref, cr_chan, cr_range, AREF_DIFF, CMDF_ROUND_DOWN, CMDF_ROUND_MASK,
    CMDF_ROUND_NEAREST, TRIG_COUNT, TRIG_NONE, TRIG_NOW, TRIG_TIMER,
};

use crate::board::{ai_raw, Source, SUBDEVICES, SUBD_AI};
use crate::settings::{InputMode, Settings};
use crate::shm::SharedState;
use crate::time::{monotonic_ns, sleep_until_ns, PeriodicTimer};

/// Shortest scan period (ns): 100 kHz scans.
pub const MIN_SCAN_NS: u32 = 10_000;
/// Scan periods are multiples of this (ns).
pub const TIMER_STEP_NS: u32 = 50;
/// Shortest convert period (ns).
pub const MIN_CONVERT_NS: u32 = 1_000;
/// Longest scan period in pyloric mode (the generator needs >= 1 kHz).
pub const MAX_PYLORIC_SCAN_NS: u32 = 1_000_000;
/// Longest channel list.
pub const MAX_CHANLIST: u32 = 256;
/// Writes of at most this many bytes into a pipe are atomic.
const PIPE_BUF: usize = libc::PIPE_BUF;
/// The writer sleeps until this long before a scan is due, then spins.
const SPIN_NS: u64 = 40_000;
/// Longest single sleep, so that a cancel is noticed quickly.
const MAX_SLEEP_NS: u64 = 5_000_000;

/// `comedi_command_test` on the AI subdevice. Returns 0 (valid), 1 (unsupported
/// trigger source; the sources are masked to the supported ones), 2 (sources not
/// unique or incompatible), 3 (an argument was adjusted and written back into `cmd`),
/// 4 (bad channel list).
pub fn command_test(cmd: &mut comedi_cmd, settings: &Settings) -> c_int {
    // Step 1: trigger sources.
    let mut err = false;
    err |= check_src(&mut cmd.start_src, TRIG_NOW);
    err |= check_src(&mut cmd.scan_begin_src, TRIG_TIMER);
    err |= check_src(&mut cmd.convert_src, TRIG_TIMER | TRIG_NOW);
    err |= check_src(&mut cmd.scan_end_src, TRIG_COUNT);
    err |= check_src(&mut cmd.stop_src, TRIG_COUNT | TRIG_NONE);
    if err {
        return 1;
    }
    // Step 2: each source unique (the masks above leave only compatible pairs).
    for src in [cmd.convert_src, cmd.stop_src] {
        if !src.is_power_of_two() {
            return 2;
        }
    }
    // Step 3: arguments.
    let mut adjusted = false;
    adjusted |= set_arg(&mut cmd.start_arg, 0);
    let len = cmd.chanlist_len.max(1);
    let convert_min = if cmd.convert_src == TRIG_TIMER {
        MIN_CONVERT_NS
    } else {
        0
    };
    let scan_min = round_up(
        MIN_SCAN_NS.max(convert_min.saturating_mul(len)),
        TIMER_STEP_NS,
    );
    let scan_max = if settings.inputs == InputMode::Pyloric {
        MAX_PYLORIC_SCAN_NS
    } else {
        u32::MAX / TIMER_STEP_NS * TIMER_STEP_NS
    };
    let scan = round_timer(cmd.scan_begin_arg, cmd.flags).clamp(scan_min, scan_max);
    adjusted |= set_arg(&mut cmd.scan_begin_arg, scan);
    if cmd.convert_src == TRIG_TIMER {
        let conv = cmd
            .convert_arg
            .clamp(MIN_CONVERT_NS, (scan / len).max(MIN_CONVERT_NS));
        adjusted |= set_arg(&mut cmd.convert_arg, conv);
    } else {
        adjusted |= set_arg(&mut cmd.convert_arg, 0);
    }
    let scan_end = cmd.chanlist_len;
    adjusted |= set_arg(&mut cmd.scan_end_arg, scan_end);
    if cmd.stop_src == TRIG_COUNT {
        let stop = cmd.stop_arg.max(1);
        adjusted |= set_arg(&mut cmd.stop_arg, stop);
    } else {
        adjusted |= set_arg(&mut cmd.stop_arg, 0);
    }
    if adjusted {
        return 3;
    }
    // Step 4: channel list.
    if chanlist(cmd).is_none() {
        return 4;
    }
    0
}

/// The `(channel, range)` pairs of `cmd`'s channel list, if it is valid.
pub fn chanlist(cmd: &comedi_cmd) -> Option<Vec<(u32, u32)>> {
    let ai = &SUBDEVICES[SUBD_AI as usize];
    if cmd.chanlist_len == 0 || cmd.chanlist_len > MAX_CHANLIST || cmd.chanlist.is_null() {
        return None;
    }
    // SAFETY: comedilib's contract: `chanlist` points to `chanlist_len` entries.
    let list = unsafe { std::slice::from_raw_parts(cmd.chanlist, cmd.chanlist_len as usize) };
    list.iter()
        .map(|&p| {
            let (c, r, a) = (cr_chan(p), cr_range(p), cr_aref(p));
            (c < ai.n_chan && (r as usize) < ai.ranges.len() && a <= AREF_DIFF).then_some((c, r))
        })
        .collect()
}

fn check_src(src: &mut u32, allowed: u32) -> bool {
    let orig = *src;
    *src &= allowed;
    *src == 0 || *src != orig
}

fn set_arg(arg: &mut u32, value: u32) -> bool {
    let changed = *arg != value;
    *arg = value;
    changed
}

fn round_up(v: u32, step: u32) -> u32 {
    v.div_ceil(step).saturating_mul(step)
}

fn round_timer(v: u32, flags: u32) -> u32 {
    let step = u64::from(TIMER_STEP_NS);
    let v64 = u64::from(v);
    let r = match flags & CMDF_ROUND_MASK {
        CMDF_ROUND_NEAREST => (v64 + step / 2) / step * step,
        CMDF_ROUND_DOWN => v64 / step * step,
        _ => v64.div_ceil(step) * step,
    };
    u32::try_from(r).unwrap_or(u32::MAX / TIMER_STEP_NS * TIMER_STEP_NS)
}

/// A running (or finished, not yet cancelled) stream.
pub struct Stream {
    stop: Arc<AtomicBool>,
    running: Arc<AtomicBool>,
    overrun: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    /// CLOCK_MONOTONIC ns of scan 0.
    pub start_ns: u64,
    /// Scan period (ns).
    pub period_ns: u64,
}

impl Stream {
    /// Starts the writer thread on `write_fd`.
    pub fn start(
        chans: Vec<(u32, u32)>,
        period_ns: u64,
        stop_after: Option<u64>,
        overrun_after: Option<u64>,
        source: Source,
        shm: Arc<SharedState>,
        write_fd: OwnedFd,
    ) -> std::io::Result<Stream> {
        let stop = Arc::new(AtomicBool::new(false));
        let running = Arc::new(AtomicBool::new(true));
        let overrun = Arc::new(AtomicBool::new(false));
        let start_ns = monotonic_ns();
        let writer = Writer {
            chans,
            period_ns,
            start_ns,
            stop_after,
            overrun_after,
            source,
            shm,
            stop: Arc::clone(&stop),
            overrun: Arc::clone(&overrun),
            exit: ExitGuard {
                running: Arc::clone(&running),
                fd: Some(write_fd),
            },
        };
        let thread = std::thread::Builder::new()
            .name("comedi-double".to_owned())
            .spawn(move || writer.run())?;
        Ok(Stream {
            stop,
            running,
            overrun,
            thread: Some(thread),
            start_ns,
            period_ns,
        })
    }

    /// Whether the writer is still producing scans.
    pub fn running(&self) -> bool {
        self.running.load(Ordering::Acquire)
    }

    /// Whether the stream ended by a buffer overrun (real or the `overrun-after` fault).
    pub fn overrun(&self) -> bool {
        self.overrun.load(Ordering::Acquire)
    }

    /// Stops the writer thread and waits for it.
    pub fn stop_and_join(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for Stream {
    fn drop(&mut self) {
        self.stop_and_join();
    }
}

/// Clears `running` and then closes the write end (so a reader that sees EOF also sees
/// the subdevice stopped), however the writer exits.
struct ExitGuard {
    running: Arc<AtomicBool>,
    fd: Option<OwnedFd>,
}

impl Drop for ExitGuard {
    fn drop(&mut self) {
        self.running.store(false, Ordering::Release);
        drop(self.fd.take());
    }
}

struct Writer {
    chans: Vec<(u32, u32)>,
    period_ns: u64,
    start_ns: u64,
    stop_after: Option<u64>,
    overrun_after: Option<u64>,
    source: Source,
    shm: Arc<SharedState>,
    stop: Arc<AtomicBool>,
    overrun: Arc<AtomicBool>,
    exit: ExitGuard,
}

enum WriteOutcome {
    Written,
    Full,
    Closed,
}

impl Writer {
    fn run(mut self) {
        block_sigpipe();
        let Some(fd) = self.exit.fd.as_ref().map(AsRawFd::as_raw_fd) else {
            return;
        };
        let scan_bytes = 2 * self.chans.len();
        let scans_per_chunk = (PIPE_BUF / scan_bytes.max(1)).max(1) as u64;
        let limit = match (self.stop_after, self.overrun_after) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        };
        let mut buf = Vec::with_capacity(PIPE_BUF);
        let mut k: u64 = 0;
        // Expires SPIN_NS before every scan is due; the rest is spun, so scans
        // leave on time (as a board's DMA would deliver them) rather than a VM
        // timer's wake-up later.
        let timer = PeriodicTimer::new(self.start_ns.saturating_sub(SPIN_NS), self.period_ns);
        loop {
            if let Some(l) = limit {
                if k >= l {
                    // Stop count reached first → plain end; otherwise the fault.
                    if self.stop_after != Some(k) {
                        self.overrun.store(true, Ordering::Release);
                    }
                    return;
                }
            }
            let due = self.start_ns + k * self.period_ns;
            if !self.wait_until(due, timer.as_ref()) {
                return;
            }
            let now = monotonic_ns();
            let mut n_due = (now - self.start_ns) / self.period_ns + 1;
            if let Some(l) = limit {
                n_due = n_due.min(l);
            }
            while k < n_due {
                let end = n_due.min(k + scans_per_chunk);
                buf.clear();
                for j in k..end {
                    let t = self.start_ns + j * self.period_ns;
                    let v = self.source.next(t, &self.shm);
                    for &(c, r) in &self.chans {
                        let volts = v.get(c as usize).copied().unwrap_or(0.0);
                        buf.extend_from_slice(&ai_raw(volts, r).to_le_bytes());
                    }
                }
                match write_chunk(fd, &buf) {
                    WriteOutcome::Written => k = end,
                    WriteOutcome::Full => {
                        self.overrun.store(true, Ordering::Release);
                        return;
                    }
                    WriteOutcome::Closed => return,
                }
                if self.stop.load(Ordering::Acquire) {
                    return;
                }
            }
        }
    }

    /// Sleeps until `due` (the last [`SPIN_NS`] spinning); false if stopped meanwhile.
    fn wait_until(&self, due: u64, timer: Option<&PeriodicTimer>) -> bool {
        loop {
            if self.stop.load(Ordering::Acquire) {
                return false;
            }
            let now = monotonic_ns();
            if now >= due {
                return true;
            }
            if due - now > SPIN_NS {
                // After a stall the timer's backlog is consumed until the scan is near.
                match timer {
                    Some(t) if t.wait() => {}
                    _ => sleep_until_ns((due - SPIN_NS).min(now + MAX_SLEEP_NS)),
                }
            } else {
                std::hint::spin_loop();
            }
        }
    }
}

/// Writes one chunk (<= PIPE_BUF bytes, so all or nothing) into the non-blocking pipe.
fn write_chunk(fd: c_int, buf: &[u8]) -> WriteOutcome {
    let mut off = 0;
    while off < buf.len() {
        // SAFETY: writes from a live buffer into our own fd.
        let n = unsafe { libc::write(fd, buf[off..].as_ptr().cast(), buf.len() - off) };
        if n >= 0 {
            off += n as usize;
            continue;
        }
        match crate::shm::last_os_errno() {
            libc::EINTR => {}
            libc::EAGAIN => return WriteOutcome::Full,
            _ => return WriteOutcome::Closed,
        }
    }
    WriteOutcome::Written
}

/// A write to a pipe without readers then fails with EPIPE instead of killing the
/// process.
fn block_sigpipe() {
    // SAFETY: manipulates this thread's signal mask only.
    unsafe {
        let mut set: libc::sigset_t = std::mem::zeroed();
        libc::sigemptyset(&mut set);
        libc::sigaddset(&mut set, libc::SIGPIPE);
        libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut());
    }
}
