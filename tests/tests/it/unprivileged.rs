//! `hybrot up` as a user other than root, after root has run (issue 8): the
//! iceoryx2 root is per user by default, a root directory we cannot write is
//! named in the error with its owner and mode, and nothing is left in /dev/shm.
//!
//! Switching to another uid needs root: the tests are `#[ignore = "needs root"]`
//! (run with `--include-ignored`, as CI does; as anyone else they then fail).

#![allow(clippy::expect_used, clippy::unwrap_used)]

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use hybrot_integration_tests::*;

/// `nobody`: present on every Debian system, owns nothing we need.
const OTHER_UID: u32 = 65534;

fn require_root(test: &str) {
    // SAFETY: geteuid has no preconditions.
    let root = unsafe { libc::geteuid() } == 0;
    assert!(
        root,
        "{test} needs root (it runs a pipeline as uid {OTHER_UID})"
    );
}

/// `binary args` as uid/gid [`OTHER_UID`], environment kept (the prefix).
fn as_other_user(binary: &Path, prefix: &str) -> Command {
    let mut cmd = Command::new("setpriv");
    cmd.arg(format!("--reuid={OTHER_UID}"))
        .arg(format!("--regid={OTHER_UID}"))
        .arg("--clear-groups")
        .arg("--")
        .arg(binary)
        .env(hybrot_runtime::ipc::PREFIX_ENV, prefix)
        .env("HYBROT_LOG", "warn")
        .env_remove(hybrot_runtime::ipc::ROOT_ENV)
        .stdin(Stdio::null());
    cmd
}

/// A directory the other user may write into (the recording goes there).
fn shared_dir() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    std::fs::set_permissions(dir.path(), std::fs::Permissions::from_mode(0o777)).unwrap();
    dir
}

fn shm_files(prefix: &str) -> Vec<PathBuf> {
    std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(prefix))
        .map(|e| e.path())
        .collect()
}

#[test]
#[ignore = "needs root: cargo test -- --include-ignored"]
fn another_user_is_told_which_root_directory_is_not_theirs_and_nothing_is_left_behind() {
    require_root("another_user_is_told_which_root_directory_is_not_theirs");
    let prefix = TestPrefix::new("unpriv_refused");
    // What root's first run leaves: iceoryx2's root, root's own, mode 0750.
    let parent = tempfile::tempdir().unwrap();
    std::fs::set_permissions(parent.path(), std::fs::Permissions::from_mode(0o755)).unwrap();
    let roots = parent.path().join("iceoryx2");
    std::fs::create_dir(&roots).unwrap();
    std::fs::set_permissions(&roots, std::fs::Permissions::from_mode(0o750)).unwrap();
    let out_dir = shared_dir();

    let mut cmd = as_other_user(&bin("hybrot"), &prefix);
    cmd.env(hybrot_runtime::ipc::ROOT_ENV, &roots)
        .arg("up")
        .arg("--config")
        .arg(shipped_config("sim.toml"))
        .arg("--duration")
        .arg("3")
        .arg("--record")
        .arg(out_dir.path().join("x.mcap"));
    let out = run_with_limit(cmd, Duration::from_secs(30));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "must fail: {stderr}");
    for needle in [
        format!("{} is not writable by", roots.display()),
        format!("uid {OTHER_UID}"),
        "owned by root (uid 0)".to_string(),
        "mode 0750".to_string(),
        "set HYBROT_IPC_ROOT".to_string(),
    ] {
        assert!(stderr.contains(&needle), "{needle:?} missing in: {stderr}");
    }
    assert!(
        shm_files(&prefix).is_empty(),
        "a failed start left {:?}",
        shm_files(&prefix)
    );
}

#[test]
#[ignore = "needs root: cargo test -- --include-ignored"]
fn another_user_runs_the_closed_loop_in_a_root_of_their_own_and_status_finds_it() {
    require_root("another_user_runs_the_closed_loop_in_a_root_of_their_own");
    let prefix = TestPrefix::new("unpriv_run");
    // The situation: root has used iceoryx2 first. Any node of root's
    // creates root's default root (mode 0750) if no run before did.
    {
        let root_prefix = TestPrefix::new("unpriv_root");
        let mut cmd = command("hybrot", &root_prefix);
        cmd.env_remove(hybrot_runtime::ipc::ROOT_ENV)
            .arg("status")
            .arg("--prefix")
            .arg(&*root_prefix);
        // Nothing runs under that prefix: only the node matters, not the answer.
        let _ = run_with_limit(cmd, Duration::from_secs(10));
    }
    assert!(Path::new(hybrot_runtime::ipc::ROOT_USER_ROOT).is_dir());

    let out_dir = shared_dir();
    let record = out_dir.path().join("lab.mcap");
    let mut cmd = as_other_user(&bin("hybrot"), &prefix);
    cmd.arg("up")
        .arg("--config")
        .arg(shipped_config("sim.toml"))
        .arg("--duration")
        .arg("8")
        .arg("--record")
        .arg(&record)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let up = ChildGuard::new(cmd.spawn().expect("hybrot up as another user"));

    // `hybrot status` as the same user, without --prefix: it must pick this
    // pipeline out of everything in /dev/shm (root's runs included).
    let status = eventually(Duration::from_secs(20), || {
        let mut cmd = as_other_user(&bin("hybrot"), &prefix);
        cmd.env_remove(hybrot_runtime::ipc::PREFIX_ENV)
            .arg("status")
            .arg("--json");
        let out = run_with_limit(cmd, Duration::from_secs(10));
        let json: serde_json::Value = serde_json::from_slice(&out.stdout).ok()?;
        let all_alive = json["stages"]
            .as_array()?
            .iter()
            .all(|s| s["alive"].as_bool() == Some(true));
        (out.status.success() && all_alive).then_some(json)
    })
    .expect("hybrot status as the same user finds the running pipeline");
    assert_eq!(status["prefix"].as_str(), Some(&*prefix.to_string()));

    let out = wait_with_limit(up.take(), Duration::from_secs(40));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "hybrot up as uid {OTHER_UID}: {stderr}"
    );
    // Unprivileged: the real-time requests are refused with a warning, not an error.
    assert!(stderr.contains("SCHED_FIFO 80 refused"), "{stderr}");
    let meta = std::fs::metadata(&record).expect("the recording was written");
    assert!(meta.len() > 0);
    let own_root = hybrot_runtime::ipc::default_root(OTHER_UID);
    assert!(
        own_root.join("nodes").is_dir(),
        "{} used",
        own_root.display()
    );
    assert!(
        shm_files(&prefix).is_empty(),
        "left behind: {:?}",
        shm_files(&prefix)
    );
}
