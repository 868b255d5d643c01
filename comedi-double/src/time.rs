//! CLOCK_MONOTONIC helpers.

/// CLOCK_MONOTONIC now, in ns.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid out-pointer; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    (ts.tv_sec as u64).saturating_mul(1_000_000_000) + ts.tv_nsec as u64
}

/// Sleeps on CLOCK_MONOTONIC until `t_ns` (absolute); returns early on a signal.
pub fn sleep_until_ns(t_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (t_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (t_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: `ts` is valid; a null remainder is allowed with TIMER_ABSTIME.
    unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            std::ptr::null_mut(),
        )
    };
}

/// A periodic CLOCK_MONOTONIC timerfd: the kernel re-arms it from the timer
/// interrupt, so a thread blocked on it does not program a timer per period (on a
/// VM that is an exit each time, and a late wake-up for whoever runs next).
pub struct PeriodicTimer {
    fd: libc::c_int,
}

impl PeriodicTimer {
    /// First expiry at `first_ns` (absolute), then every `period_ns`; `None` when
    /// the kernel refuses (the caller then sleeps with clock_nanosleep).
    pub fn new(first_ns: u64, period_ns: u64) -> Option<Self> {
        // SAFETY: plain syscall; the fd is owned by the returned value.
        let fd = unsafe { libc::timerfd_create(libc::CLOCK_MONOTONIC, libc::TFD_CLOEXEC) };
        if fd < 0 {
            return None;
        }
        let timer = Self { fd };
        let ts = |ns: u64| libc::timespec {
            tv_sec: (ns / 1_000_000_000) as libc::time_t,
            tv_nsec: (ns % 1_000_000_000) as libc::c_long,
        };
        let spec = libc::itimerspec {
            it_interval: ts(period_ns.max(1)),
            it_value: ts(first_ns.max(1)),
        };
        // SAFETY: `spec` is valid; the old value may be null.
        let rc = unsafe {
            libc::timerfd_settime(fd, libc::TFD_TIMER_ABSTIME, &spec, std::ptr::null_mut())
        };
        (rc == 0).then_some(timer)
    }

    /// Blocks until the next expiry; false on an error.
    pub fn wait(&self) -> bool {
        let mut count: u64 = 0;
        // SAFETY: reads 8 bytes into `count`, as timerfd requires.
        let n = unsafe { libc::read(self.fd, (&mut count as *mut u64).cast(), 8) };
        n == 8
    }
}

impl Drop for PeriodicTimer {
    fn drop(&mut self) {
        // SAFETY: our own fd, closed once.
        unsafe { libc::close(self.fd) };
    }
}
