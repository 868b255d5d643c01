//! How a publisher wakes the stages that wait for its messages: a doorbell,
//! one 32-bit sequence word per service in a shared-memory file, rung with a
//! futex wake and waited on with `futex_waitv(2)` (several services at once,
//! absolute `CLOCK_MONOTONIC` deadline).
//!
//! The messages themselves still travel through iceoryx2; only the wake-up
//! changed. iceoryx2 0.10's inter-process event (a bit set in shared memory
//! plus a unix datagram per notification) costs the waiting side an
//! `epoll_wait`, an `fcntl` and two `recvfrom` per message and the sending
//! side a `sendto` that allocates a socket buffer; a doorbell costs one
//! `futex` call on each side, and none on the sending side while nobody
//! waits (docs/performance.md, "Doorbells").
//!
//! A waiter reads the sequence before it drains its inputs and waits only
//! while the sequence still holds that value: a message published after the
//! read changes it, so the wait returns at once and nothing published is
//! slept through. The waiter count lets a publisher skip the system call
//! when no one sleeps; both sides use sequentially consistent operations, so
//! either the publisher sees the waiter or the waiter sees the new sequence.

use std::fs::OpenOptions;
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU32, Ordering};

use memmap2::MmapMut;

use crate::RuntimeError;

/// Where the doorbell files live: beside iceoryx2's shared memory, named
/// with the pipeline's prefix so that the prefix's clean-up removes them.
const SHM_DIR: &str = "/dev/shm";
const FILE_LEN: u64 = 64;
const SEQUENCE_OFFSET: usize = 0;
const WAITERS_OFFSET: usize = 4;

/// One service's doorbell, mapped into this process.
pub struct Doorbell {
    map: MmapMut,
    path: PathBuf,
}

impl std::fmt::Debug for Doorbell {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Doorbell")
            .field("path", &self.path)
            .field("sequence", &self.sequence())
            .finish()
    }
}

/// The file name of `service`'s doorbell under `prefix`: characters a file
/// name should not hold become `_`, the `/` of a topic becomes `.`.
pub fn file_name(prefix: &str, service: &str) -> String {
    let tail: String = service
        .chars()
        .map(|c| match c {
            '/' => '.',
            c if c.is_ascii_alphanumeric() || c == '_' || c == '-' || c == '.' => c,
            _ => '_',
        })
        .collect();
    format!("{prefix}bell.{tail}")
}

impl Doorbell {
    /// Opens `service`'s doorbell under `prefix`, creating it if no process
    /// has yet.
    pub fn open(prefix: &str, service: &str) -> Result<Self, RuntimeError> {
        Self::open_at(&Path::new(SHM_DIR).join(file_name(prefix, service)))
    }

    /// Opens (or creates) the doorbell file at `path`.
    pub fn open_at(path: &Path) -> Result<Self, RuntimeError> {
        let fail = |what: &str, e: std::io::Error| {
            RuntimeError::Ipc(format!("doorbell {}: {what}: {e}", path.display()))
        };
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .mode(0o660)
            .open(path)
            .map_err(|e| fail("opening", e))?;
        // Every opener sets the same length; a new file reads as zeros.
        let len = file
            .metadata()
            .map_err(|e| fail("reading its size", e))?
            .len();
        if len < FILE_LEN {
            file.set_len(FILE_LEN).map_err(|e| fail("sizing", e))?;
        }
        // SAFETY: the file is a shared-memory object of FILE_LEN bytes that
        // only doorbells map and only through the atomics below; truncating
        // it under a mapping (SIGBUS) is not something any of our processes do.
        let map = unsafe { MmapMut::map_mut(&file) }.map_err(|e| fail("mapping", e))?;
        Ok(Self {
            map,
            path: path.to_path_buf(),
        })
    }

    fn word(&self, offset: usize) -> &AtomicU32 {
        // SAFETY: the mapping is FILE_LEN (>= 8) bytes, page aligned, and lives
        // as long as self; other processes touch these words only atomically.
        unsafe { &*(self.map.as_ptr().add(offset) as *const AtomicU32) }
    }

    fn sequence_word(&self) -> &AtomicU32 {
        self.word(SEQUENCE_OFFSET)
    }

    /// The sequence now: read it before draining, hand it to [`wait_any`].
    pub fn sequence(&self) -> u32 {
        self.sequence_word().load(Ordering::SeqCst)
    }

    /// Processes sleeping on this doorbell now (a killed waiter may leave one
    /// counted: that costs its publisher a needless system call, nothing else).
    pub fn waiters(&self) -> u32 {
        self.word(WAITERS_OFFSET).load(Ordering::SeqCst)
    }

    /// Rings: every waiter wakes. Call it after the message is published.
    pub fn ring(&self) {
        self.sequence_word().fetch_add(1, Ordering::SeqCst);
        if self.waiters() > 0 {
            futex_wake_all(self.sequence_word());
        }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// Why [`wait_any`] returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Woken {
    /// A doorbell rang (or had rung since its sequence was read).
    Rung,
    /// The deadline passed.
    Deadline,
    /// A signal interrupted the wait.
    Interrupted,
}

/// Sleeps until one of `bells` rings after the sequence `seen` holds for it
/// (`seen[i]` read with [`Doorbell::sequence`] before the inputs were drained),
/// or until `deadline_ns` (CLOCK_MONOTONIC). Returns at once when one has
/// already rung. More than [`MAX_BELLS`] bells: the rest are not waited on.
pub fn wait_any(bells: &[&Doorbell], seen: &[u32], deadline_ns: u64) -> Woken {
    let n = bells.len().min(seen.len()).min(MAX_BELLS);
    if n == 0 {
        crate::clock::sleep_until(deadline_ns);
        return Woken::Deadline;
    }
    for b in &bells[..n] {
        b.word(WAITERS_OFFSET).fetch_add(1, Ordering::SeqCst);
    }
    let woken = if bells[..n].iter().zip(seen).any(|(b, &s)| b.sequence() != s) {
        Woken::Rung
    } else {
        futex_waitv(&bells[..n], &seen[..n], deadline_ns)
    };
    for b in &bells[..n] {
        b.word(WAITERS_OFFSET).fetch_sub(1, Ordering::SeqCst);
    }
    woken
}

/// The most doorbells one wait watches (the kernel's limit is 128; a stage
/// has at most a few inputs).
pub const MAX_BELLS: usize = 8;

fn futex_wake_all(word: &AtomicU32) {
    // SAFETY: FUTEX_WAKE on a valid, aligned u32 in a shared mapping; no
    // timeout or second address is read. Not FUTEX_PRIVATE: the waiters are
    // other processes.
    unsafe {
        libc::syscall(
            libc::SYS_futex,
            word.as_ptr(),
            libc::FUTEX_WAKE,
            i32::MAX,
            std::ptr::null::<libc::timespec>(),
        );
    }
}

/// `struct futex_waitv` of linux/futex.h.
#[repr(C)]
struct FutexWaitv {
    val: u64,
    uaddr: u64,
    flags: u32,
    reserved: u32,
}

const FUTEX2_SIZE_U32: u32 = 0x02;

fn futex_waitv(bells: &[&Doorbell], seen: &[u32], deadline_ns: u64) -> Woken {
    let mut waiters: [FutexWaitv; MAX_BELLS] = std::array::from_fn(|_| FutexWaitv {
        val: 0,
        uaddr: 0,
        flags: 0,
        reserved: 0,
    });
    for (i, (b, &s)) in bells.iter().zip(seen).enumerate() {
        waiters[i] = FutexWaitv {
            val: u64::from(s),
            uaddr: b.sequence_word().as_ptr() as u64,
            flags: FUTEX2_SIZE_U32,
            reserved: 0,
        };
    }
    let timeout = crate::clock::timespec(deadline_ns);
    // SAFETY: `waiters` holds `bells.len()` initialised entries pointing at
    // aligned u32 words that outlive the call; `timeout` is a valid timespec.
    let rc = unsafe {
        libc::syscall(
            libc::SYS_futex_waitv,
            waiters.as_ptr(),
            bells.len() as libc::c_uint,
            0 as libc::c_uint,
            &timeout as *const libc::timespec,
            libc::CLOCK_MONOTONIC,
        )
    };
    if rc >= 0 {
        return Woken::Rung;
    }
    match std::io::Error::last_os_error().raw_os_error() {
        // A sequence moved before the kernel looked: it rang.
        Some(libc::EAGAIN) => Woken::Rung,
        Some(libc::ETIMEDOUT) => Woken::Deadline,
        Some(libc::EINTR) => Woken::Interrupted,
        // Kernels before 5.16 have no futex_waitv: wait on the first bell
        // alone, at most 1 ms at a time, so the others are polled.
        Some(libc::ENOSYS) => futex_wait_one(bells[0], seen[0], deadline_ns),
        _ => {
            crate::clock::sleep_until(deadline_ns.min(crate::monotonic_ns() + 1_000_000));
            Woken::Deadline
        }
    }
}

fn futex_wait_one(bell: &Doorbell, seen: u32, deadline_ns: u64) -> Woken {
    let deadline_ns = deadline_ns.min(crate::monotonic_ns() + 1_000_000);
    let timeout = crate::clock::timespec(deadline_ns);
    // SAFETY: FUTEX_WAIT_BITSET on a valid aligned u32 with an absolute
    // CLOCK_MONOTONIC timeout (no FUTEX_CLOCK_REALTIME) and a full bit set.
    let rc = unsafe {
        libc::syscall(
            libc::SYS_futex,
            bell.sequence_word().as_ptr(),
            libc::FUTEX_WAIT_BITSET,
            seen,
            &timeout as *const libc::timespec,
            std::ptr::null::<u32>(),
            u32::MAX,
        )
    };
    if rc == 0 {
        return Woken::Rung;
    }
    match std::io::Error::last_os_error().raw_os_error() {
        Some(libc::EAGAIN) => Woken::Rung,
        Some(libc::EINTR) => Woken::Interrupted,
        _ => Woken::Deadline,
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::monotonic_ns;
    use std::time::Duration;

    fn bell(dir: &tempfile::TempDir, name: &str) -> Doorbell {
        Doorbell::open_at(&dir.path().join(name)).unwrap()
    }

    #[test]
    fn a_file_name_keeps_the_prefix_and_turns_the_topic_into_a_name() {
        assert_eq!(
            file_name("hybrot_", "acquire/samples"),
            "hybrot_bell.acquire.samples"
        );
        assert_eq!(file_name("p_", "a b/c*"), "p_bell.a_b.c_");
    }

    #[test]
    fn a_ring_before_the_wait_is_not_slept_through() {
        let dir = tempfile::tempdir().unwrap();
        let b = bell(&dir, "b");
        let seen = b.sequence();
        b.ring();
        let start = monotonic_ns();
        let far = start + 10_000_000_000;
        assert_eq!(wait_any(&[&b], &[seen], far), Woken::Rung);
        assert!(monotonic_ns() - start < 5_000_000_000);
        assert_eq!(b.waiters(), 0, "the waiter count is given back");
    }

    #[test]
    fn without_a_ring_the_wait_ends_at_its_deadline_not_before() {
        let dir = tempfile::tempdir().unwrap();
        let b = bell(&dir, "b");
        let deadline = monotonic_ns() + 20_000_000;
        let seen = b.sequence();
        // A spurious return would loop in a stage; here it must be the deadline.
        let woken = wait_any(&[&b], &[seen], deadline);
        assert_eq!(woken, Woken::Deadline);
        assert!(monotonic_ns() >= deadline);
    }

    #[test]
    fn a_second_mapping_of_the_same_file_wakes_a_waiter_on_either_bell() {
        let dir = tempfile::tempdir().unwrap();
        let a = bell(&dir, "a");
        let b = bell(&dir, "b");
        let b_path = b.path().to_path_buf();
        let seen = [a.sequence(), b.sequence()];
        let ringer = std::thread::spawn(move || {
            // Another mapping of b's file stands for the publishing process.
            let other = Doorbell::open_at(&b_path).unwrap();
            while other.waiters() == 0 {
                std::thread::sleep(Duration::from_millis(1));
            }
            other.ring();
        });
        let far = monotonic_ns() + 30_000_000_000;
        assert_eq!(wait_any(&[&a, &b], &seen, far), Woken::Rung);
        assert_ne!(b.sequence(), seen[1]);
        assert_eq!(a.sequence(), seen[0]);
        ringer.join().unwrap();
    }

    #[test]
    fn reopening_keeps_the_sequence_so_a_restarted_stage_sees_the_same_bell() {
        let dir = tempfile::tempdir().unwrap();
        let b = bell(&dir, "b");
        b.ring();
        b.ring();
        let again = bell(&dir, "b");
        assert_eq!(again.sequence(), 2);
        assert_eq!(std::fs::metadata(b.path()).unwrap().len(), FILE_LEN);
    }
}
