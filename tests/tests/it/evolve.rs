//! `hybrot evolve`: a tiny GA run writes a `[control.robot]` table that a shipped
//! configuration takes, whose best genome walks at least as far as the kinematic
//! seed; the same seed gives the same file on any number of threads; an existing
//! file is not overwritten without --force.

#![allow(clippy::expect_used, clippy::unwrap_used)] // tests fail loudly by design

use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::Duration;

use hybrot_integration_tests::{bin, run_with_limit, shipped_config, text, workspace};

const LIMIT: Duration = Duration::from_secs(300);
const GENOME_KEYS: [&str; 5] = [
    "hip_frequency_hz",
    "hip_amplitude_deg",
    "knees_amplitude_deg",
    "phase_knee1_deg",
    "phase_knee2_deg",
];

fn evolve(out: &Path, extra: &[&str]) -> Output {
    let mut cmd = Command::new(bin("hybrot"));
    cmd.arg("evolve")
        .args([
            "--population",
            "6",
            "--generations",
            "2",
            "--seconds",
            "4",
            "--seed",
            "3",
            "--out",
        ])
        .arg(out)
        .args(extra)
        .current_dir(workspace())
        .stdin(Stdio::null());
    run_with_limit(cmd, LIMIT)
}

/// `label: X m` in the summary line.
fn metres(stdout: &str, label: &str) -> f64 {
    let line = stdout
        .lines()
        .find(|l| l.starts_with("best:"))
        .expect("a summary line");
    let at = line.find(label).expect(label) + label.len();
    line[at..]
        .trim_start()
        .split(' ')
        .next()
        .unwrap()
        .parse()
        .unwrap()
}

/// config/sim.toml with its genome replaced by the file's `[control.robot]` keys.
fn config_with(genome_toml: &str) -> String {
    let shipped = std::fs::read_to_string(shipped_config("sim.toml")).unwrap();
    let is_genome = |l: &str| GENOME_KEYS.iter().any(|k| l.trim_start().starts_with(k));
    let genes: Vec<&str> = genome_toml.lines().filter(|l| is_genome(l)).collect();
    assert_eq!(genes.len(), 5, "{genome_toml}");
    let mut out = String::new();
    for line in shipped.lines().filter(|l| !is_genome(l)) {
        out.push_str(line);
        out.push('\n');
        if line.trim() == "[control.robot]" {
            for g in &genes {
                out.push_str(g);
                out.push('\n');
            }
        }
    }
    out
}

#[test]
fn a_tiny_run_writes_a_genome_the_config_takes() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("genome.toml");
    let o = evolve(&out, &["--threads", "2"]);
    assert!(o.status.success(), "evolve failed: {}", text(&o.stderr));
    let stdout = text(&o.stdout);
    let generations: Vec<&str> = stdout
        .lines()
        .filter(|l| l.starts_with("generation "))
        .collect();
    assert_eq!(generations.len(), 3, "{stdout}");
    assert!(generations[2].starts_with("generation 2/2: best "));

    let genome = std::fs::read_to_string(&out).unwrap();
    assert!(genome.contains("[control.robot]"), "{genome}");
    let config = config_with(&genome);
    let settings = hybrot_config::parse(&config, "sim.toml + genome.toml").unwrap();
    let robot = settings.control.robot;
    // The file's values, in the config's units.
    let value = |key: &str| -> f64 {
        let line = genome
            .lines()
            .find(|l| l.starts_with(key))
            .unwrap_or_else(|| panic!("{key} missing"));
        line.split('=').nth(1).unwrap().trim().parse().unwrap()
    };
    assert_eq!(robot.gait.hip_frequency_hz, value("hip_frequency_hz"));
    assert!((robot.gait.hip_amplitude_rad - value("hip_amplitude_deg").to_radians()).abs() < 1e-12);
    assert!(
        (robot.gait.knees_amplitude_rad - value("knees_amplitude_deg").to_radians()).abs() < 1e-12
    );
    assert!((robot.gait.phase_knee2_rad - value("phase_knee2_deg").to_radians()).abs() < 1e-12);

    // The seed is in generation 0 and the best is kept, so the best walks at least
    // as far as the seed.
    let best = metres(&stdout, "best:");
    let seed = metres(&stdout, "kinematic seed:");
    assert!(best >= seed, "best {best} m < seed {seed} m");
    let first: f64 = generations[0]
        .split("best ")
        .nth(1)
        .unwrap()
        .split(' ')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!(first >= seed && best >= first, "{stdout}");

    // Same seed, one thread: the same genome, to the bit.
    let again = dir.path().join("again.toml");
    let o = evolve(&again, &["--threads", "1"]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert_eq!(std::fs::read_to_string(&again).unwrap(), genome);

    // An existing file is refused (exit 2) and left alone; --force overwrites it.
    std::fs::write(&again, "keep").unwrap();
    let o = evolve(&again, &[]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o.stderr));
    assert_eq!(std::fs::read_to_string(&again).unwrap(), "keep");
    let o = evolve(&again, &["--force"]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert_eq!(std::fs::read_to_string(&again).unwrap(), genome);
}
