//! CLOCK_MONOTONIC time in nanoseconds, and absolute-deadline sleeping.
//!
//! Every timestamp in Hybrot is CLOCK_MONOTONIC, so stamps taken in different
//! processes on the same machine are directly comparable.

/// Nanoseconds of CLOCK_MONOTONIC.
#[inline]
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe {
        libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts);
    }
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleeps until CLOCK_MONOTONIC reaches `deadline_ns` (TIMER_ABSTIME, so a
/// late wake-up never accumulates drift across ticks).
pub fn sleep_until(deadline_ns: u64) {
    let ts = timespec(deadline_ns);
    loop {
        // SAFETY: `ts` is a valid timespec; the remaining-time pointer may be null with TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if rc != libc::EINTR {
            return;
        }
    }
}

/// A periodic CLOCK_MONOTONIC timer (timerfd). Unlike a fresh
/// `clock_nanosleep` per tick, the kernel re-arms it from the timer
/// interrupt, so blocking on it does not program a timer first. On the CI VM
/// that is the difference between ~8.5 µs and ~1 µs before another thread on
/// the same core gets to run after a tick (docs/performance.md).
#[derive(Debug)]
pub struct PeriodicTimer {
    fd: libc::c_int,
}

impl PeriodicTimer {
    /// First expiry at `first_ns` (absolute), then every `period_ns`.
    pub fn new(first_ns: u64, period_ns: u64) -> std::io::Result<Self> {
        // SAFETY: plain syscall; the fd is owned by the returned value.
        let fd = unsafe { libc::timerfd_create(libc::CLOCK_MONOTONIC, libc::TFD_CLOEXEC) };
        if fd < 0 {
            return Err(std::io::Error::last_os_error());
        }
        let timer = Self { fd };
        let spec = libc::itimerspec {
            it_interval: timespec(period_ns),
            it_value: timespec(first_ns.max(1)),
        };
        // SAFETY: `spec` is a valid itimerspec; the old value may be null.
        let rc = unsafe {
            libc::timerfd_settime(fd, libc::TFD_TIMER_ABSTIME, &spec, std::ptr::null_mut())
        };
        if rc < 0 {
            return Err(std::io::Error::last_os_error());
        }
        Ok(timer)
    }

    /// Blocks until the next expiry; returns how many expiries passed since
    /// the last call (more than 1: the caller was late).
    pub fn wait(&self) -> std::io::Result<u64> {
        let mut count: u64 = 0;
        loop {
            // SAFETY: reads 8 bytes into `count`, as timerfd requires.
            let n = unsafe {
                libc::read(
                    self.fd,
                    (&mut count as *mut u64).cast(),
                    std::mem::size_of::<u64>(),
                )
            };
            if n == 8 {
                return Ok(count);
            }
            let err = std::io::Error::last_os_error();
            if err.kind() != std::io::ErrorKind::Interrupted {
                return Err(err);
            }
        }
    }
}

impl Drop for PeriodicTimer {
    fn drop(&mut self) {
        // SAFETY: closes the fd this value owns.
        unsafe {
            libc::close(self.fd);
        }
    }
}

/// CLOCK_MONOTONIC nanoseconds as the kernel's `timespec`.
pub(crate) fn timespec(ns: u64) -> libc::timespec {
    libc::timespec {
        tv_sec: (ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (ns % 1_000_000_000) as libc::c_long,
    }
}

/// Spins until CLOCK_MONOTONIC reaches `deadline_ns`.
#[inline]
pub fn spin_until(deadline_ns: u64) {
    while monotonic_ns() < deadline_ns {
        std::hint::spin_loop();
    }
}

/// Asks the kernel for 1 ns timer slack on this thread: the default 50 µs
/// slack would add tens of µs to every short sleep of a non-real-time thread.
pub fn tighten_timer_slack() {
    // SAFETY: PR_SET_TIMERSLACK takes an integer and touches only this thread.
    unsafe {
        libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0);
    }
}

#[cfg(test)]
#[allow(clippy::expect_used, clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_clock_advances_and_sleep_until_reaches_the_deadline() {
        let t0 = monotonic_ns();
        let deadline = t0 + 2_000_000;
        sleep_until(deadline);
        let t1 = monotonic_ns();
        assert!(t1 >= deadline, "woke {} ns early", deadline - t1);
        spin_until(t1 + 10_000);
        assert!(monotonic_ns() >= t1 + 10_000);
    }

    #[test]
    fn periodic_timer_expires_on_its_grid_and_counts_missed_expiries() {
        // Counts are checked against the clock, not against exact numbers: this VM
        // can stall the test thread across several expiries at any point.
        let period = 1_000_000;
        let first = monotonic_ns() + period;
        let timer = PeriodicTimer::new(first, period).expect("timerfd");
        let expired_by = |t: u64| {
            if t < first {
                0
            } else {
                (t - first) / period + 1
            }
        };
        let mut counted = timer.wait().expect("wait");
        let after = monotonic_ns();
        assert!(after >= first);
        assert!((1..=expired_by(after)).contains(&counted), "{counted}");
        // Sleep past three more expiries: one wait reports all of them.
        sleep_until(first + 3 * period + period / 2);
        let before = monotonic_ns();
        counted += timer.wait().expect("wait");
        let after = monotonic_ns();
        assert!(
            counted >= expired_by(before),
            "{counted} < {}",
            expired_by(before)
        );
        assert!(
            counted <= expired_by(after),
            "{counted} > {}",
            expired_by(after)
        );
        // A wait returns at least one expiry; across waits each is counted once.
        let previous = counted;
        let before = monotonic_ns();
        counted += timer.wait().expect("wait");
        let after = monotonic_ns();
        assert!(counted > previous);
        assert!(counted >= expired_by(before) && counted <= expired_by(after));
    }
}
