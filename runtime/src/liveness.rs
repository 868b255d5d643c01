//! One process per stage and pipeline, and knowing when a stage has died.
//!
//! Each stage holds an exclusive `flock` on `/dev/shm/<prefix>hybrot_<stage>.lock`
//! for its whole life. A second copy of the stage under the same prefix cannot take
//! it and refuses to start. The kernel drops the lock the instant the holder's
//! process ends, however it ends (kill -9 included), so another process blocked on
//! the same lock learns of the death at once, without polling a heartbeat: that is
//! how the acquisition stage guards the output against a dead injection stage.
//!
//! The lock files are left in place when a stage exits (removing one could let two
//! processes lock different inodes of the same path); the supervisor's clean-up
//! removes every file of the prefix at the end of a run.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, Write};
use std::os::fd::AsRawFd;
use std::path::PathBuf;

use hybrot_ipc_schema::Stage;

/// Errors of the stage lock.
#[derive(Debug, thiserror::Error)]
pub enum LivenessError {
    #[error(
        "another hybrot-{stage} is already running under IPC prefix {prefix:?}{holder}: \
         stop it first (or use another HYBROT_IPC_PREFIX)"
    )]
    AlreadyRunning {
        stage: &'static str,
        prefix: String,
        holder: String,
    },
    #[error("stage lock {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
}

/// Where the lock of `stage` under `prefix` lives.
pub fn lock_path(prefix: &str, stage: Stage) -> PathBuf {
    PathBuf::from(format!("/dev/shm/{prefix}hybrot_{}.lock", stage.name()))
}

fn open(prefix: &str, stage: Stage) -> Result<(File, PathBuf), LivenessError> {
    let path = lock_path(prefix, stage);
    let file = OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(|source| LivenessError::Io {
            path: path.display().to_string(),
            source,
        })?;
    Ok((file, path))
}

fn flock(file: &File, operation: libc::c_int) -> std::io::Result<()> {
    loop {
        // SAFETY: a plain syscall on a descriptor we own.
        if unsafe { libc::flock(file.as_raw_fd(), operation) } == 0 {
            return Ok(());
        }
        let e = std::io::Error::last_os_error();
        if e.kind() != std::io::ErrorKind::Interrupted {
            return Err(e);
        }
    }
}

/// The held lock of a running stage; released when dropped or when the process ends.
#[derive(Debug)]
pub struct StageLock {
    _file: File,
}

impl StageLock {
    /// Takes the lock of `stage` under `prefix`, or refuses: another process holds it.
    pub fn acquire(prefix: &str, stage: Stage) -> Result<Self, LivenessError> {
        let (mut file, path) = open(prefix, stage)?;
        if let Err(e) = flock(&file, libc::LOCK_EX | libc::LOCK_NB) {
            if e.raw_os_error() == Some(libc::EWOULDBLOCK) {
                let mut pid = String::new();
                let _ = file.read_to_string(&mut pid);
                let pid = pid.trim();
                return Err(LivenessError::AlreadyRunning {
                    stage: stage.name(),
                    prefix: prefix.to_string(),
                    holder: if pid.is_empty() {
                        String::new()
                    } else {
                        format!(" (pid {pid})")
                    },
                });
            }
            return Err(LivenessError::Io {
                path: path.display().to_string(),
                source: e,
            });
        }
        // For the message a second copy prints.
        let _ = file.set_len(0);
        let _ = file.rewind();
        let _ = write!(file, "{}", std::process::id());
        Ok(Self { _file: file })
    }
}

/// Whether a process holds the lock of `stage` under `prefix` right now.
pub fn is_alive(prefix: &str, stage: Stage) -> Result<bool, LivenessError> {
    let path = lock_path(prefix, stage);
    if !path.exists() {
        return Ok(false);
    }
    let (file, path) = open(prefix, stage)?;
    match flock(&file, libc::LOCK_SH | libc::LOCK_NB) {
        Ok(()) => Ok(false),
        Err(e) if e.raw_os_error() == Some(libc::EWOULDBLOCK) => Ok(true),
        Err(e) => Err(LivenessError::Io {
            path: path.display().to_string(),
            source: e,
        }),
    }
}

/// Blocks until no process holds the lock of `stage` under `prefix` (returns at
/// once if none does). Use [`is_alive`] first to know that one did.
pub fn wait_for_death(prefix: &str, stage: Stage) -> Result<(), LivenessError> {
    let (file, path) = open(prefix, stage)?;
    flock(&file, libc::LOCK_SH).map_err(|source| LivenessError::Io {
        path: path.display().to_string(),
        source,
    })
    // The shared lock is released when `file` closes here.
}

#[cfg(test)]
#[allow(clippy::expect_used, clippy::unwrap_used)]
mod tests {
    use super::*;
    use std::time::{Duration, Instant};

    fn prefix(tag: &str) -> String {
        format!("t{}_{tag}_", std::process::id())
    }

    #[test]
    fn a_second_copy_is_refused_and_named_while_the_first_runs() {
        let p = prefix("lock2");
        let first = StageLock::acquire(&p, Stage::Inject).expect("first");
        let err = StageLock::acquire(&p, Stage::Inject).expect_err("second copy");
        let text = err.to_string();
        assert!(
            text.contains("another hybrot-inject is already running"),
            "{text}"
        );
        assert!(
            text.contains(&format!("pid {}", std::process::id())),
            "{text}"
        );
        assert!(is_alive(&p, Stage::Inject).unwrap());
        // Another stage is independent.
        let _other = StageLock::acquire(&p, Stage::Fsm).expect("fsm");
        drop(first);
        assert!(!is_alive(&p, Stage::Inject).unwrap());
        let _again = StageLock::acquire(&p, Stage::Inject).expect("after the first is gone");
        let _ = std::fs::remove_file(lock_path(&p, Stage::Inject));
        let _ = std::fs::remove_file(lock_path(&p, Stage::Fsm));
    }

    #[test]
    fn a_waiter_wakes_when_the_holder_goes() {
        let p = prefix("wake");
        let held = StageLock::acquire(&p, Stage::Control).expect("lock");
        let waiter = {
            let p = p.clone();
            std::thread::spawn(move || {
                wait_for_death(&p, Stage::Control).expect("wait");
                Instant::now()
            })
        };
        // The waiter must still be blocked while the lock is held.
        std::thread::sleep(Duration::from_millis(50));
        assert!(!waiter.is_finished());
        let released = Instant::now();
        drop(held);
        let woke = waiter.join().expect("waiter");
        assert!(woke >= released);
        assert!(!is_alive(&p, Stage::Control).unwrap());
        let _ = std::fs::remove_file(lock_path(&p, Stage::Control));
    }

    #[test]
    fn nobody_holds_the_lock_of_a_stage_that_never_ran() {
        assert!(!is_alive(&prefix("never"), Stage::Window).unwrap());
    }
}
