//! SIGINT / SIGTERM / SIGHUP handling shared by every stage and the supervisor.
//!
//! SIGHUP (the terminal that started `hybrot up` closed) asks for the same orderly
//! stop as SIGINT: a hang-up must not leave stages stimulating the preparation.
//!
//! Stages own their signal handling (iceoryx2's is disabled on our nodes and
//! wait sets) so that a spinning loop can check a plain atomic flag.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};

static FLAG: OnceLock<Arc<AtomicBool>> = OnceLock::new();

/// Installs the handlers once; later calls are no-ops.
pub fn install() -> Result<(), std::io::Error> {
    if FLAG.get().is_some() {
        return Ok(());
    }
    let flag = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGINT, Arc::clone(&flag))?;
    signal_hook::flag::register(signal_hook::consts::SIGTERM, Arc::clone(&flag))?;
    signal_hook::flag::register(signal_hook::consts::SIGHUP, Arc::clone(&flag))?;
    let _ = FLAG.set(flag);
    Ok(())
}

/// True once SIGINT, SIGTERM or SIGHUP has arrived.
#[inline]
pub fn termination_requested() -> bool {
    FLAG.get().is_some_and(|f| f.load(Ordering::Relaxed))
}

/// Requests termination from inside the process (tests, fatal errors).
pub fn request_termination() {
    if let Some(f) = FLAG.get() {
        f.store(true, Ordering::Relaxed);
    }
}

/// Holds SIGINT, SIGTERM and SIGHUP back from this thread while it lives; one
/// that arrives meanwhile is delivered (and sets the flag) when it is dropped.
/// A publisher that waits for room (a replay's back-pressure) waits in a sleep
/// that a signal interrupts, and iceoryx2 then fails the send half done.
///
/// Nested guards cost nothing: only the outermost changes the mask (two
/// system calls), so a replay at `max` holds one around each batch of steps
/// ([`crate::stage::run_loop`]) instead of paying two per message sent.
pub struct Deferred {
    old: Option<libc::sigset_t>,
}

thread_local! {
    /// Live [`Deferred`] guards on this thread.
    static HELD: std::cell::Cell<u32> = const { std::cell::Cell::new(0) };
}

impl Deferred {
    pub fn new() -> Self {
        if HELD.with(|h| h.replace(h.get() + 1)) > 0 {
            return Self { old: None };
        }
        // SAFETY: the sets are plain data initialised by sigemptyset before use;
        // pthread_sigmask only changes this thread's mask.
        unsafe {
            let mut set: libc::sigset_t = std::mem::zeroed();
            let mut old: libc::sigset_t = std::mem::zeroed();
            libc::sigemptyset(&mut set);
            libc::sigaddset(&mut set, libc::SIGINT);
            libc::sigaddset(&mut set, libc::SIGTERM);
            libc::sigaddset(&mut set, libc::SIGHUP);
            libc::pthread_sigmask(libc::SIG_BLOCK, &set, &mut old);
            Self { old: Some(old) }
        }
    }
}

impl Default for Deferred {
    fn default() -> Self {
        Self::new()
    }
}

impl Drop for Deferred {
    fn drop(&mut self) {
        HELD.with(|h| h.set(h.get().saturating_sub(1)));
        if let Some(old) = &self.old {
            // SAFETY: restores the mask saved in `new` for this same thread.
            unsafe {
                libc::pthread_sigmask(libc::SIG_SETMASK, old, std::ptr::null_mut());
            }
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// Whether SIGTERM is blocked on this thread now.
    fn sigterm_blocked() -> bool {
        // SAFETY: reads this thread's mask into a zeroed set.
        unsafe {
            let mut cur: libc::sigset_t = std::mem::zeroed();
            libc::pthread_sigmask(libc::SIG_BLOCK, std::ptr::null(), &mut cur);
            libc::sigismember(&cur, libc::SIGTERM) == 1
        }
    }

    #[test]
    fn nested_guards_hold_signals_until_the_outermost_is_dropped() {
        // A thread of its own: the mask and the guard count are per thread.
        std::thread::spawn(|| {
            assert!(!sigterm_blocked());
            let outer = Deferred::new();
            assert!(sigterm_blocked());
            let inner = Deferred::new();
            drop(inner);
            assert!(sigterm_blocked(), "an inner guard must not unblock");
            drop(outer);
            assert!(!sigterm_blocked());
            // And again from scratch: the count went back to zero.
            let again = Deferred::new();
            assert!(sigterm_blocked());
            drop(again);
            assert!(!sigterm_blocked());
        })
        .join()
        .unwrap();
    }
}
