//! A full disk under the recorder (issue 23): the recording goes to a 640 kB
//! tmpfs (mounted here, so as root), which config/sim.toml fills in about 5 s
//! of a 14 s run. The recorder must stop writing, not the loop; what it wrote
//! before stays readable (ours and the independent Python reader); no segment
//! is left empty by restarts.

#![allow(clippy::expect_used, clippy::unwrap_used)] // tests fail loudly by design

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use hybrot_integration_tests::*;

/// A tmpfs of `size` mounted on `dir` until dropped.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(dir: &Path, size: &str) -> Self {
        std::fs::create_dir_all(dir).expect("mount point");
        let ok = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(dir)
            .status()
            .expect("mount");
        assert!(ok.success(), "mount -t tmpfs failed");
        Self(dir.to_path_buf())
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

fn require_root(test: &str) {
    // SAFETY: geteuid has no preconditions.
    let root = unsafe { libc::geteuid() } == 0;
    assert!(root, "{test} needs root (it mounts a tmpfs)");
}

/// The last `[ 12.0 s] samples N | ...` status line of `hybrot up`.
fn last_status_line(stderr: &str) -> &str {
    stderr
        .lines()
        .rev()
        .find(|l| l.starts_with('[') && l.contains(" samples "))
        .expect("no status line")
}

fn field(line: &str, name: &str) -> u64 {
    let after = line
        .split(&format!("{name} "))
        .nth(1)
        .unwrap_or_else(|| panic!("no {name} in {line}"));
    after
        .split(|c: char| !c.is_ascii_digit())
        .next()
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("{name} in {line}"))
}

#[test]
fn a_full_disk_stops_the_recording_and_not_the_loop() {
    require_root("the full-disk test");
    let dir = tempfile::tempdir().expect("tempdir");
    // 320 kB: at sim.toml's 68 kB/s (codes) the disk is full after about 5 s
    // of the 14.
    let disk = Tmpfs::mount(&dir.path().join("disk"), "320k");
    let base = disk.0.join("run.mcap");
    let prefix = TestPrefix::new("fulldisk");
    let mut cmd = command("hybrot", &prefix);
    cmd.arg("up")
        .arg("--config")
        .arg(shipped_config("sim.toml"))
        .arg("--duration")
        .arg("14")
        // The up-front check would refuse this run: the test is what happens
        // when the disk fills anyway.
        .arg("--ignore-disk-space")
        .arg("--record")
        .arg(&base);
    let out = run_with_limit(cmd, Duration::from_secs(120));
    let err = stderr(&out);
    // hybrot up runs to its end and says the recording stopped.
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("starting anyway (--ignore-disk-space)"),
        "{err}"
    );
    assert!(err.contains("No space left on device"), "{err}");
    assert!(err.contains("messages were not written"), "{err}");
    let last = last_status_line(&err);
    assert!(last.contains("RECORDING STOPPED"), "{last}");
    // The loop went on: no stage restarted, the samples and the injection
    // stage's writes kept coming after the recording stopped.
    assert_eq!(field(last, "restarts"), 0, "{last}");
    let samples_live = field(last, "samples");
    let writes_live = field(last, "writes");
    // One segment: the recorder was not restarted into the full disk.
    let segments = hybrot_recording::segments_of(&base);
    assert_eq!(segments, vec![base.clone()], "{err}");
    // What it wrote before the failure reads back, from sample 0 without a gap.
    let rec = hybrot_recording::read_recording(&base).expect("the tolerant reader");
    assert!(rec.run_info.is_some());
    let mut next = 0;
    for b in &rec.samples {
        assert_eq!(b.first_sample, next, "a gap in what was written");
        next += u64::from(b.count);
    }
    assert!(next > 10_000, "{next} samples recorded");
    assert!(
        samples_live > next + 30_000,
        "the loop went on: {samples_live} samples live, {next} recorded"
    );
    let writes_recorded = rec.outputs.len() as u64;
    assert!(
        writes_live > writes_recorded,
        "inject wrote {writes_live}, {writes_recorded} recorded"
    );
    // The independent reader finds the same samples.
    let py = Command::new("python3")
        .arg(workspace().join("scripts/check_recording.py"))
        .arg(&base)
        .output()
        .expect("python3");
    assert!(
        py.status.success(),
        "scripts/check_recording.py (needs pip install mcap mcap-ros2-support; .ci/run does): {}",
        String::from_utf8_lossy(&py.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&py.stdout).expect("its JSON");
    let channel = &json["samples"]["channels"]["extracellular"];
    assert_eq!(channel["first_sample"], 0);
    assert_eq!(channel["samples"].as_u64(), Some(next), "{json}");
    assert_eq!(json["samples"]["gap_count"], 0);
}

#[test]
fn a_run_that_would_not_fit_the_free_space_is_refused_before_it_starts() {
    require_root("the disk-space test");
    let dir = tempfile::tempdir().expect("tempdir");
    let disk = Tmpfs::mount(&dir.path().join("disk"), "640k");
    let base = disk.0.join("run.mcap");
    let prefix = TestPrefix::new("nospace");
    let mut cmd = command("hybrot", &prefix);
    cmd.arg("up")
        .arg("--config")
        .arg(shipped_config("sim.toml"))
        .arg("--duration")
        .arg("60")
        .arg("--record")
        .arg(&base);
    let out = run_with_limit(cmd, Duration::from_secs(60));
    let err = stderr(&out);
    assert!(!out.status.success(), "{err}");
    // 60 s of sim.toml at the estimated 80 kB/s (codes): 4.8 MB, against 0.6 MB free.
    assert!(
        err.contains("MB free; a 60 s run needs about 4.8 MB"),
        "{err}"
    );
    assert!(err.contains("--ignore-disk-space"), "{err}");
    assert!(!err.contains("stages up"), "a stage started: {err}");
    assert!(!base.exists());
    // A run that fits starts.
    let mut cmd = command("hybrot", &prefix);
    cmd.arg("up")
        .arg("--config")
        .arg(shipped_config("sim.toml"))
        .arg("--duration")
        .arg("2")
        .arg("--record")
        .arg(&base);
    let out = run_with_limit(cmd, Duration::from_secs(60));
    assert!(out.status.success(), "{}", stderr(&out));
}
