//! `hybrot status`: every stage of a running pipeline — alive or dead (its stage
//! lock), its counters and restarts (its health topic), its CPU use and resident
//! memory (/proc) — and the loop's latency over the whole run (the FSM's and
//! the injection stage's HDR histograms, sent in their health), beside `hybrot
//! up` or a pipeline started any other way (systemd).

use std::collections::BTreeMap;
use std::path::Path;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use hybrot_analysis::status::{
    cpu_percent, cpu_ticks_of_stat, render, DiskView, HealthView, LatencyView, StageLatency,
    StageStatus,
};
use hybrot_ipc_schema::{service, Stage, StageHealth};
use hybrot_runtime::{liveness, Input, Ipc, Rate};

#[derive(Debug, clap::Args)]
pub struct StatusArgs {
    /// IPC prefix of the pipeline (`hybrot up` prints it) [default: the only one running].
    #[arg(long)]
    pub prefix: Option<String>,
    /// Print one snapshot as JSON.
    #[arg(long)]
    pub json: bool,
    /// Redraw the table every second until Ctrl-C.
    #[arg(long, conflicts_with = "json")]
    pub watch: bool,
}

/// Listens to one pipeline's health (from now on, so rates are per process).
struct Watcher {
    _ipc: Ipc,
    health: Vec<(Stage, Input<StageHealth>)>,
}

impl Watcher {
    fn open(prefix: &str) -> anyhow::Result<Self> {
        let ipc = Ipc::open("hybrot-status", prefix)?;
        let health = Stage::ALL
            .iter()
            .map(|s| {
                Ok((
                    *s,
                    ipc.input_from_now::<StageHealth>(&service::health(s.name()), Rate::Health)?,
                ))
            })
            .collect::<anyhow::Result<_>>()?;
        Ok(Self { _ipc: ipc, health })
    }
}

/// Prefixes with at least one live stage lock in /dev/shm that this user's
/// stages created (another user's pipeline lives in another iceoryx2 root,
/// where we could not read its health anyway).
fn running_prefixes() -> Vec<String> {
    use std::os::unix::fs::MetadataExt;
    // SAFETY: geteuid has no preconditions.
    let me = unsafe { libc::geteuid() };
    let mut found: Vec<String> = std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.flatten()
                .filter(|e| e.metadata().is_ok_and(|m| m.uid() == me))
                .filter_map(|e| {
                    let name = e.file_name().to_string_lossy().into_owned();
                    let stem = name.strip_suffix(".lock")?;
                    Stage::ALL.iter().find_map(|s| {
                        stem.strip_suffix(&format!("hybrot_{}", s.name()))
                            .map(str::to_string)
                    })
                })
                .filter(|p| {
                    Stage::ALL
                        .iter()
                        .any(|s| liveness::is_alive(p, *s).unwrap_or(false))
                })
                .collect()
        })
        .unwrap_or_default();
    found.sort();
    found.dedup();
    found
}

fn pid_of(prefix: &str, stage: Stage) -> Option<u32> {
    std::fs::read_to_string(liveness::lock_path(prefix, stage))
        .ok()?
        .trim()
        .parse()
        .ok()
}

/// utime + stime of a process, in clock ticks.
fn cpu_ticks(pid: u32) -> Option<u64> {
    cpu_ticks_of_stat(&std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?)
}

fn resident_mib(pid: u32) -> Option<f64> {
    let statm = std::fs::read_to_string(format!("/proc/{pid}/statm")).ok()?;
    let pages: f64 = statm.split_whitespace().nth(1)?.parse().ok()?;
    // SAFETY: sysconf has no preconditions.
    let page = unsafe { libc::sysconf(libc::_SC_PAGESIZE) } as f64;
    Some(pages * page / (1024.0 * 1024.0))
}

fn ticks_per_second() -> f64 {
    // SAFETY: sysconf has no preconditions.
    (unsafe { libc::sysconf(libc::_SC_CLK_TCK) }).max(1) as f64
}

/// Listens for `interval` and reports every stage of the pipeline under `prefix`.
fn snapshot(
    watcher: &mut Watcher,
    prefix: &str,
    interval: Duration,
) -> anyhow::Result<Vec<StageStatus>> {
    let pids: BTreeMap<Stage, Option<u32>> = Stage::ALL
        .iter()
        .map(|s| (*s, pid_of(prefix, *s)))
        .collect();
    let cpu_before: BTreeMap<Stage, Option<u64>> = pids
        .iter()
        .map(|(s, p)| (*s, p.and_then(cpu_ticks)))
        .collect();
    let started = Instant::now();
    let mut first: BTreeMap<Stage, StageHealth> = BTreeMap::new();
    let mut last: BTreeMap<Stage, StageHealth> = BTreeMap::new();
    while started.elapsed() < interval {
        for (stage, input) in &watcher.health {
            while let Some(h) = input.receive()? {
                first.entry(*stage).or_insert(h);
                last.insert(*stage, h);
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let elapsed = started.elapsed().as_secs_f64();
    let tck = ticks_per_second();
    Ok(Stage::ALL
        .iter()
        .map(|s| {
            let alive = liveness::is_alive(prefix, *s).unwrap_or(false);
            let pid = pids.get(s).copied().flatten().filter(|_| alive);
            let cpu_percent = match (
                pid.and_then(cpu_ticks),
                cpu_before.get(s).copied().flatten(),
            ) {
                (Some(after), Some(before)) if alive => {
                    Some(cpu_percent(before, after, tck, elapsed))
                }
                _ => None,
            };
            let health = last.get(s).map(|h| {
                let rate = first.get(s).and_then(|f| {
                    HealthView::rate_per_s(f.t_ns, f.messages_in, h.t_ns, h.messages_in)
                });
                HealthView {
                    uptime_s: h.uptime_ns as f64 / 1e9,
                    messages_in: h.messages_in,
                    messages_out: h.messages_out,
                    messages_in_per_s: rate,
                    drops: h.drops,
                    missed_deadlines: h.missed_deadlines,
                    ring_overflows: h.ring_overflows,
                    card_overruns: h.card_overruns,
                    restarts: h.restarts,
                    last_sample: h.last_sample,
                    unwritten: h.unwritten,
                    latency: StageLatency::from_health(
                        h.latency_count,
                        h.latency_p50_ns,
                        h.latency_p99_ns,
                        h.latency_max_ns,
                    ),
                    disk: DiskView::from_reports(
                        first
                            .get(s)
                            .map_or((h.t_ns, h.recorded_bytes), |f| (f.t_ns, f.recorded_bytes)),
                        (h.t_ns, h.recorded_bytes),
                        h.disk_free_bytes,
                    ),
                }
            });
            StageStatus {
                stage: s.name(),
                alive,
                pid,
                health,
                cpu_percent,
                resident_mib: pid.and_then(resident_mib),
            }
        })
        .collect())
}

pub fn status(args: &StatusArgs) -> anyhow::Result<ExitCode> {
    let prefix = match &args.prefix {
        Some(p) => p.clone(),
        None => {
            let running = running_prefixes();
            match running.as_slice() {
                [one] => one.clone(),
                [] => {
                    eprintln!(
                        "hybrot status: no pipeline is running (no live stage lock in /dev/shm)"
                    );
                    return Ok(ExitCode::FAILURE);
                }
                many => {
                    eprintln!(
                        "hybrot status: several pipelines are running ({}); choose one with --prefix",
                        many.join(", ")
                    );
                    return Ok(ExitCode::FAILURE);
                }
            }
        }
    };
    hybrot_runtime::ipc::validate_prefix(&prefix)?;
    if !Path::new("/dev/shm").exists() {
        anyhow::bail!("/dev/shm is missing");
    }
    hybrot_runtime::signals::install()?;
    // Two health reports (one a second) give the message rates.
    let interval = Duration::from_millis(2_200);
    let live = args.watch.then(|| {
        let bar =
            indicatif::ProgressBar::with_draw_target(None, indicatif::ProgressDrawTarget::stdout());
        bar.set_style(
            indicatif::ProgressStyle::with_template("{msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_spinner()),
        );
        bar
    });
    let mut watcher = Watcher::open(&prefix)?;
    loop {
        let stages = snapshot(&mut watcher, &prefix, interval)?;
        let latency = LatencyView::of(&stages);
        if args.json {
            println!(
                "{}",
                serde_json::to_string_pretty(&serde_json::json!({
                    "prefix": prefix,
                    "stages": stages,
                    "latency": latency,
                }))?
            );
        } else if let Some(bar) = &live {
            bar.set_message(render(&prefix, &stages, &latency).trim_end().to_string());
        } else {
            print!("{}", render(&prefix, &stages, &latency));
        }
        if !args.watch || hybrot_runtime::signals::termination_requested() {
            if let Some(bar) = &live {
                bar.abandon();
            }
            let any_alive = stages.iter().any(|s| s.alive);
            return Ok(if any_alive {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            });
        }
    }
}
