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
pub struct Deferred {
    old: libc::sigset_t,
}

impl Deferred {
    pub fn new() -> Self {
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
            Self { old }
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
        // SAFETY: restores the mask saved in `new` for this same thread.
        unsafe {
            libc::pthread_sigmask(libc::SIG_SETMASK, &self.old, std::ptr::null_mut());
        }
    }
}
