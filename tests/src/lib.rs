//! Helpers for the integration tests: locate the built stage binaries, give
//! every test its own iceoryx2 prefix, and run processes with a time limit.
//!
//! The tests run the real binaries, so build them first:
//! `cargo build --release --workspace && cargo test --release --workspace`.

#![allow(clippy::expect_used, clippy::unwrap_used)] // tests fail loudly by design

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// The directory holding the workspace binaries of the profile these tests were built with.
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().unwrap_or_default();
    // target/<profile>/deps/<test-binary>
    exe.parent()
        .and_then(Path::parent)
        .map(Path::to_path_buf)
        .unwrap_or_default()
}

/// Path of one binary; fails the test with the build command when missing.
pub fn bin(name: &str) -> PathBuf {
    let path = bin_dir().join(name);
    assert!(
        path.exists(),
        "{} is missing: run `cargo build --workspace` (same profile as the tests) first",
        path.display()
    );
    path
}

/// The workspace root.
pub fn workspace() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default()
}

/// A config file shipped in `config/`.
pub fn shipped_config(name: &str) -> PathBuf {
    workspace().join("config").join(name)
}

/// A prefix no other test (or run) uses, so tests can run in parallel.
pub fn unique_prefix(tag: &str) -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    let mut p = format!(
        "it{}{}_{}_",
        std::process::id() % 100_000,
        nanos % 10_000,
        tag
    );
    p.truncate(32);
    p
}

/// A test's own iceoryx2 prefix; on drop it removes whatever a process
/// under it left in /dev/shm and the iceoryx2 root (a stage killed with -9
/// leaves its ports behind).
#[derive(Debug)]
pub struct TestPrefix(String);

impl TestPrefix {
    pub fn new(tag: &str) -> Self {
        Self(unique_prefix(tag))
    }
}

impl std::ops::Deref for TestPrefix {
    type Target = str;
    fn deref(&self) -> &str {
        &self.0
    }
}

impl Drop for TestPrefix {
    fn drop(&mut self) {
        hybrot_cards::cleanup(&self.0);
        hybrot_runtime::ipc::remove_prefix_resources(&self.0);
    }
}

/// Files under /dev/shm and the iceoryx2 root whose names start with `prefix`.
pub fn leftovers(prefix: &str) -> Vec<PathBuf> {
    fn walk(dir: &Path, prefix: &str, out: &mut Vec<PathBuf>) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for e in entries.flatten() {
            let path = e.path();
            if e.file_type().is_ok_and(|t| t.is_dir()) {
                walk(&path, prefix, out);
            } else if e.file_name().to_string_lossy().starts_with(prefix) {
                out.push(path);
            }
        }
    }
    let mut out = Vec::new();
    walk(Path::new("/dev/shm"), prefix, &mut out);
    walk(&hybrot_runtime::ipc::root_from_env(), prefix, &mut out);
    out
}

/// A command for a workspace binary under the given iceoryx2 prefix.
pub fn command(name: &str, prefix: &str) -> Command {
    let mut cmd = Command::new(bin(name));
    cmd.env(hybrot_runtime::ipc::PREFIX_ENV, prefix)
        .env("HYBROT_LOG", "warn")
        .stdin(Stdio::null());
    cmd
}

/// What a process wrote, as text (invalid UTF-8 replaced).
pub fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

/// A finished process's stderr, as text.
pub fn stderr(o: &Output) -> String {
    text(&o.stderr)
}

/// A finished process's stdout, after failing the test (with both streams)
/// unless it succeeded; `what` names the step.
#[track_caller]
pub fn ok(o: &Output, what: &str) -> String {
    assert!(
        o.status.success(),
        "{what}: {}\n{}",
        text(&o.stderr),
        text(&o.stdout)
    );
    text(&o.stdout)
}

/// `hybrot ARGS` run in the workspace root (no iceoryx2 prefix: for verbs that
/// start no stage), its log at warn, killed past `limit`.
pub fn hybrot_offline(args: &[&str], limit: Duration) -> Output {
    let mut cmd = Command::new(bin("hybrot"));
    cmd.args(args)
        .current_dir(workspace())
        .env("HYBROT_LOG", "warn")
        .stdin(Stdio::null());
    run_with_limit(cmd, limit)
}

/// `hybrot ARGS` under the iceoryx2 `prefix`, killed past `limit`.
pub fn hybrot_under(prefix: &str, args: &[&str], limit: Duration) -> Output {
    let mut cmd = command("hybrot", prefix);
    cmd.args(args);
    run_with_limit(cmd, limit)
}

/// Runs a command to completion, killing it past `limit`.
pub fn run_with_limit(mut cmd: Command, limit: Duration) -> Output {
    cmd.stdout(Stdio::piped()).stderr(Stdio::piped());
    let child = cmd
        .spawn()
        .unwrap_or_else(|e| panic!("spawning {cmd:?}: {e}"));
    wait_with_limit(child, limit)
}

/// Waits for a child, killing it past `limit`.
pub fn wait_with_limit(mut child: Child, limit: Duration) -> Output {
    let deadline = Instant::now() + limit;
    loop {
        match child.try_wait() {
            Ok(Some(_)) => break,
            Ok(None) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(20)),
            _ => {
                let _ = child.kill();
                break;
            }
        }
    }
    child
        .wait_with_output()
        .unwrap_or_else(|e| panic!("collecting output: {e}"))
}

/// Sends a signal to a child.
pub fn signal(child: &Child, sig: i32) {
    // SAFETY: sends a signal to our own child process.
    unsafe {
        libc::kill(child.id() as libc::pid_t, sig);
    }
}

/// Polls `f` until it returns Some or `limit` passes.
pub fn eventually<T>(limit: Duration, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let deadline = Instant::now() + limit;
    loop {
        if let Some(v) = f() {
            return Some(v);
        }
        if Instant::now() > deadline {
            return None;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Kills and reaps a child when dropped, so a failing test leaves no process behind.
pub struct ChildGuard(pub Option<Child>);

impl ChildGuard {
    pub fn new(child: Child) -> Self {
        Self(Some(child))
    }

    pub fn child(&self) -> &Child {
        self.0.as_ref().expect("child taken")
    }

    /// Hands the child back (to wait for it) without killing it.
    pub fn take(mut self) -> Child {
        self.0.take().expect("child taken")
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Processes (other than this one) whose environment sets the IPC prefix `prefix`:
/// the stages of a pipeline started under it.
pub fn processes_under_prefix(prefix: &str) -> Vec<u32> {
    let needle = format!("{}={prefix}", hybrot_runtime::ipc::PREFIX_ENV);
    let me = std::process::id();
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    entries
        .flatten()
        .filter_map(|e| e.file_name().to_str()?.parse::<u32>().ok())
        .filter(|&pid| pid != me)
        .filter(|pid| {
            std::fs::read(format!("/proc/{pid}/environ"))
                .is_ok_and(|env| env.split(|b| *b == 0).any(|var| var == needle.as_bytes()))
        })
        .filter(|pid| {
            // A zombie has exited already (its parent has not reaped it yet).
            std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|stat| {
                !stat
                    .rsplit(')')
                    .next()
                    .unwrap_or("")
                    .trim_start()
                    .starts_with('Z')
            })
        })
        .collect()
}
