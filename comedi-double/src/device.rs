//! One opened device (what a `comedi_t *` points to).

use std::ffi::c_int;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

use comedi_sys::{comedi_cmd, lsampl_t, AREF_DIFF, SDF_BUSY, SDF_BUSY_OWNER, SDF_RUNNING};

use crate::board::{
    from_phys, linear_to_phys, subdevice, RangeTable, Source, SUBDEVICES, SUBD_AI, SUBD_AO,
    SUBD_DIO,
};
use crate::settings::{InputMode, Settings};
use crate::shm::{last_os_errno, SharedState};
use crate::stream::{chanlist, command_test, Stream};
use crate::time::monotonic_ns;

/// Tag of a live [`Device`], checked when a `comedi_t *` is cast back.
pub const DEVICE_MAGIC: u64 = u64::from_le_bytes(*b"HYBCDdev");

/// Single reads in pyloric mode: a generator stepped to the current board time.
struct ReadGen {
    source: Source,
    /// CLOCK_MONOTONIC ns of sample `idx = 0`.
    base_ns: u64,
    /// Index of the next sample to produce.
    idx: u64,
    period_ns: f64,
    last: [f32; 2],
}

impl ReadGen {
    fn time_of(&self, i: u64) -> u64 {
        self.base_ns + (i as f64 * self.period_ns) as u64
    }
}

/// Longest catch-up of the single-read generator (s): after a longer pause between
/// reads it skips ahead (the simulated preparation "pauses" while nobody reads).
const MAX_CATCHUP_S: f64 = 10.0;

/// An opened simulated board.
pub struct Device {
    pub(crate) magic: u64,
    pub(crate) settings: Settings,
    pub(crate) shm: Arc<SharedState>,
    pub(crate) ranges: RangeTable,
    /// Read end of the acquisition pipe, one pipe for the device's lifetime: each
    /// stream writes through a new write end (see [`Device::reopen`]); with no write
    /// end open the fd reads EOF.
    read_fd: OwnedFd,
    stream: Mutex<Option<Stream>>,
    read_gen: Mutex<Option<ReadGen>>,
    dio_bits: AtomicU32,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// A fresh pipe `(read, write)`, both close-on-exec, the write end non-blocking, sized
/// to `bytes` if the kernel allows.
fn new_pipe(bytes: usize) -> Result<(OwnedFd, OwnedFd), c_int> {
    let mut fds: [RawFd; 2] = [-1, -1];
    // SAFETY: `fds` is a valid out-array; the fds returned are ours.
    unsafe {
        if libc::pipe2(fds.as_mut_ptr(), libc::O_CLOEXEC) != 0 {
            return Err(last_os_errno());
        }
        let (r, w) = (OwnedFd::from_raw_fd(fds[0]), OwnedFd::from_raw_fd(fds[1]));
        let flags = libc::fcntl(w.as_raw_fd(), libc::F_GETFL);
        if flags < 0 || libc::fcntl(w.as_raw_fd(), libc::F_SETFL, flags | libc::O_NONBLOCK) != 0 {
            return Err(last_os_errno());
        }
        // Failure (e.g. above /proc/sys/fs/pipe-max-size) keeps the default size;
        // `comedi_get_buffer_size` reports the real one.
        libc::fcntl(r.as_raw_fd(), libc::F_SETPIPE_SZ, bytes as c_int);
        Ok((r, w))
    }
}

/// Opens the simulated board at `path` with `settings`. Errors are errno values.
pub fn open_with(settings: Settings, path: &[u8]) -> Result<Box<Device>, c_int> {
    if settings.faults.missing_device || !path.starts_with(b"/dev/comedi") {
        return Err(libc::ENOENT);
    }
    let shm = Arc::new(SharedState::open(&settings.key)?);
    // Until the first command the pipe has no writer: reads see EOF, like comedi's
    // read on an idle subdevice.
    let (read_fd, _write) = new_pipe(settings.buffer_bytes)?;
    Ok(Box::new(Device {
        magic: DEVICE_MAGIC,
        settings,
        shm,
        ranges: RangeTable::new(),
        read_fd,
        stream: Mutex::new(None),
        read_gen: Mutex::new(None),
        dio_bits: AtomicU32::new(0),
    }))
}

impl Device {
    pub fn fileno(&self) -> c_int {
        self.read_fd.as_raw_fd()
    }

    /// CLOCK_MONOTONIC ns of scan 0 and the scan period of the current stream.
    pub fn stream_timing(&self) -> Option<(u64, u64)> {
        lock(&self.stream)
            .as_ref()
            .map(|s| (s.start_ns, s.period_ns))
    }

    pub fn subdevice_flags(&self, subd: u32) -> Option<u32> {
        let s = subdevice(subd)?;
        let mut flags = s.flags;
        if subd == SUBD_AI {
            if let Some(stream) = lock(&self.stream).as_ref() {
                flags |= SDF_BUSY | SDF_BUSY_OWNER;
                if stream.running() {
                    flags |= SDF_RUNNING;
                }
            }
        }
        Some(flags)
    }

    /// Whether the current stream ended by an overrun.
    pub fn overrun(&self) -> bool {
        lock(&self.stream).as_ref().is_some_and(Stream::overrun)
    }

    /// `comedi_data_read`: the raw value, or an errno.
    pub fn data_read(
        &self,
        subd: u32,
        chan: u32,
        range: u32,
        aref: u32,
    ) -> Result<lsampl_t, c_int> {
        let s = subdevice(subd).ok_or(libc::EINVAL)?;
        if chan >= s.n_chan || range as usize >= s.ranges.len() {
            return Err(libc::EINVAL);
        }
        match subd {
            SUBD_AI => {
                if aref > AREF_DIFF {
                    return Err(libc::EINVAL);
                }
                let volts = self.ai_now(chan)?;
                let (min, max) = s.ranges[range as usize];
                Ok(from_phys(f64::from(volts), min, max, s.maxdata))
            }
            SUBD_AO => Ok(self.shm.ao_last_raw(chan as usize)),
            SUBD_DIO => Ok((self.dio_bits.load(Ordering::Acquire) >> chan) & 1),
            _ => Err(libc::EINVAL),
        }
    }

    /// Volts on AI `chan` now.
    fn ai_now(&self, chan: u32) -> Result<f32, c_int> {
        let now = monotonic_ns();
        if chan >= 2 {
            return Ok(0.0);
        }
        match self.settings.inputs {
            InputMode::Square => {
                let mut src = Source::square(&self.settings, self.shm.epoch_ns());
                Ok(src.next(now, &self.shm)[chan as usize])
            }
            InputMode::Pyloric => {
                let rate = self.settings.rate_hz;
                let mut guard = lock(&self.read_gen);
                if guard.is_none() {
                    let source = Source::pyloric(&self.settings, rate).map_err(|_| libc::EINVAL)?;
                    *guard = Some(ReadGen {
                        source,
                        base_ns: now,
                        idx: 0,
                        period_ns: 1e9 / rate,
                        last: [0.0; 2],
                    });
                }
                let Some(g) = guard.as_mut() else {
                    return Err(libc::EINVAL);
                };
                if (now.saturating_sub(g.time_of(g.idx)) as f64) > MAX_CATCHUP_S * 1e9 {
                    g.base_ns = now;
                    g.idx = 0;
                }
                // Step every sample whose time has come.
                while g.time_of(g.idx) <= now {
                    let t = g.time_of(g.idx);
                    g.last = g.source.next(t, &self.shm);
                    g.idx += 1;
                }
                Ok(g.last[chan as usize])
            }
        }
    }

    /// `comedi_data_write`: stores AO values in the shared state; DIO bits per handle.
    pub fn data_write(
        &self,
        subd: u32,
        chan: u32,
        range: u32,
        _aref: u32,
        data: lsampl_t,
    ) -> Result<(), c_int> {
        let s = subdevice(subd).ok_or(libc::EINVAL)?;
        if chan >= s.n_chan || range as usize >= s.ranges.len() || data > s.maxdata {
            return Err(libc::EINVAL);
        }
        match subd {
            SUBD_AO => {
                let (min, max) = s.ranges[range as usize];
                let volts = linear_to_phys(data, min, max, s.maxdata) as f32;
                self.shm
                    .record_ao(chan as usize, monotonic_ns(), volts, data);
                Ok(())
            }
            SUBD_DIO => {
                if data == 0 {
                    self.dio_bits.fetch_and(!(1 << chan), Ordering::AcqRel);
                } else {
                    self.dio_bits.fetch_or(1 << chan, Ordering::AcqRel);
                }
                Ok(())
            }
            _ => Err(libc::EINVAL),
        }
    }

    pub fn command_test(&self, cmd: &mut comedi_cmd) -> Result<c_int, c_int> {
        if cmd.subdev != SUBD_AI {
            return Err(libc::EINVAL);
        }
        Ok(command_test(cmd, &self.settings))
    }

    /// `comedi_command`: checks `cmd` (writing adjusted arguments back) and starts a
    /// stream on a fresh pipe.
    pub fn command(&self, cmd: &mut comedi_cmd) -> Result<(), c_int> {
        if self.command_test(cmd)? != 0 {
            return Err(libc::EINVAL);
        }
        let chans = chanlist(cmd).ok_or(libc::EINVAL)?;
        let period_ns = u64::from(cmd.scan_begin_arg);
        let stop_after =
            (cmd.stop_src == comedi_sys::TRIG_COUNT).then_some(u64::from(cmd.stop_arg));
        let source =
            Source::for_settings(&self.settings, self.shm.epoch_ns(), 1e9 / period_ns as f64)
                .map_err(|_| libc::EINVAL)?;
        let mut guard = lock(&self.stream);
        if let Some(old) = guard.as_mut() {
            if old.running() {
                return Err(libc::EBUSY);
            }
            old.stop_and_join();
        }
        *guard = None;
        // Like comedi's buffer reset at a new command: drop what the last stream left.
        self.drain();
        let w = self.new_write_end()?;
        let stream = Stream::start(
            chans,
            period_ns,
            stop_after,
            self.settings.faults.overrun_after,
            source,
            Arc::clone(&self.shm),
            w,
        )
        .map_err(|e| e.raw_os_error().unwrap_or(libc::EAGAIN))?;
        *guard = Some(stream);
        Ok(())
    }

    /// Opens our pipe again through `/proc/self/fd` (pipes reopen like FIFOs), giving a
    /// new end on the same pipe, so the read fd keeps its open file description (and
    /// any epoll registration or O_NONBLOCK the caller put on it).
    fn reopen(&self, flags: c_int) -> Result<OwnedFd, c_int> {
        let path = format!("/proc/self/fd/{}\0", self.read_fd.as_raw_fd());
        // SAFETY: a NUL-terminated path; the fd returned is ours.
        let fd = unsafe { libc::open(path.as_ptr().cast(), flags | libc::O_CLOEXEC) };
        if fd < 0 {
            return Err(last_os_errno());
        }
        // SAFETY: a fresh fd we own.
        Ok(unsafe { OwnedFd::from_raw_fd(fd) })
    }

    /// A non-blocking write end for a new stream.
    fn new_write_end(&self) -> Result<OwnedFd, c_int> {
        if let Ok(w) = self.reopen(libc::O_WRONLY | libc::O_NONBLOCK) {
            return Ok(w);
        }
        // No /proc: a fresh pipe dup3'ed onto the read fd's number.
        let (r, w) = new_pipe(self.settings.buffer_bytes)?;
        self.replace_read_end(&r)?;
        Ok(w)
    }

    /// Discards the unread data (only called while no stream is writing).
    fn drain(&self) {
        match self.reopen(libc::O_RDONLY | libc::O_NONBLOCK) {
            Ok(r) => {
                let mut buf = [0u8; 4096];
                // SAFETY: reads into a live buffer from our own fd.
                while unsafe { libc::read(r.as_raw_fd(), buf.as_mut_ptr().cast(), buf.len()) } > 0 {
                }
            }
            Err(_) => {
                if let Ok((r, _w)) = new_pipe(self.settings.buffer_bytes) {
                    let _ = self.replace_read_end(&r);
                }
            }
        }
    }

    /// Fallback without /proc: makes the fixed read fd number refer to the pipe of
    /// `r`, keeping its file status flags (O_NONBLOCK).
    fn replace_read_end(&self, r: &OwnedFd) -> Result<(), c_int> {
        // SAFETY: fcntl/dup3 on our own fds; dup3 atomically replaces the number.
        unsafe {
            let flags = libc::fcntl(self.read_fd.as_raw_fd(), libc::F_GETFL);
            if flags >= 0 {
                libc::fcntl(r.as_raw_fd(), libc::F_SETFL, flags);
            }
            if libc::dup3(r.as_raw_fd(), self.read_fd.as_raw_fd(), libc::O_CLOEXEC) < 0 {
                return Err(last_os_errno());
            }
        }
        Ok(())
    }

    /// `comedi_cancel`: stops the stream and discards what it left in the buffer (the
    /// read fd stays the same and reads EOF until the next command).
    pub fn cancel(&self, subd: u32) -> Result<(), c_int> {
        let s = subdevice(subd).ok_or(libc::EINVAL)?;
        if s.flags & comedi_sys::SDF_CMD == 0 {
            return Err(libc::EINVAL);
        }
        let mut guard = lock(&self.stream);
        if let Some(mut stream) = guard.take() {
            stream.stop_and_join();
            self.drain();
        }
        Ok(())
    }

    /// Stops the stream before the device is freed.
    pub fn shutdown(&self) {
        if let Some(mut s) = lock(&self.stream).take() {
            s.stop_and_join();
        }
    }

    pub fn buffer_size(&self, subd: u32) -> Result<c_int, c_int> {
        if subd != SUBD_AI {
            return Err(libc::EINVAL);
        }
        // SAFETY: a query on our own fd.
        let n = unsafe { libc::fcntl(self.read_fd.as_raw_fd(), libc::F_GETPIPE_SZ) };
        if n < 0 {
            Ok(self.settings.buffer_bytes as c_int)
        } else {
            Ok(n)
        }
    }

    pub fn buffer_contents(&self, subd: u32) -> Result<c_int, c_int> {
        if subd != SUBD_AI {
            return Err(libc::EINVAL);
        }
        let mut n: c_int = 0;
        // SAFETY: FIONREAD writes one int.
        if unsafe { libc::ioctl(self.read_fd.as_raw_fd(), libc::FIONREAD, &mut n) } < 0 {
            return Err(last_os_errno());
        }
        Ok(n)
    }

    pub fn n_ranges(&self, subd: u32, chan: u32) -> Result<c_int, c_int> {
        let s = subdevice(subd).ok_or(libc::EINVAL)?;
        if self.settings.faults.bad_range || chan >= s.n_chan {
            return Err(libc::EINVAL);
        }
        Ok(s.ranges.len() as c_int)
    }

    pub fn range(
        &self,
        subd: u32,
        chan: u32,
        range: u32,
    ) -> Result<*mut comedi_sys::comedi_range, c_int> {
        let s = subdevice(subd).ok_or(libc::EINVAL)?;
        if self.settings.faults.bad_range || chan >= s.n_chan {
            return Err(libc::EINVAL);
        }
        self.ranges.get(subd, range).ok_or(libc::EINVAL)
    }
}

impl Drop for Device {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// Number of subdevices.
pub const N_SUBDEVICES: c_int = SUBDEVICES.len() as c_int;
