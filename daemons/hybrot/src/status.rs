//! `hybrot status`: every stage of a running pipeline — alive or dead (its stage
//! lock), its counters and restarts (its health topic), its CPU use and resident
//! memory (/proc) — and the loop's latency medians (the newest FSM events and
//! outputs), beside `hybrot up` or a pipeline started any other way (systemd).

use std::collections::BTreeMap;
use std::path::Path;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use hybrot_ipc_schema::{service, BurstEvent, OutputWrite, Stage, StageHealth, WriteReason};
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

/// One stage as `hybrot status` reports it.
#[derive(Debug, Clone, serde::Serialize)]
pub struct StageStatus {
    pub stage: &'static str,
    /// Holds its stage lock now.
    pub alive: bool,
    pub pid: Option<u32>,
    /// Its newest health report, if one came while we listened.
    pub health: Option<HealthView>,
    /// User + system CPU over the sampling interval, % of one core.
    pub cpu_percent: Option<f64>,
    pub resident_mib: Option<f64>,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct HealthView {
    pub uptime_s: f64,
    pub messages_in: u64,
    pub messages_out: u64,
    /// Messages per second over the sampling interval (needs two reports).
    pub messages_in_per_s: Option<f64>,
    pub drops: u64,
    pub missed_deadlines: u64,
    pub ring_overflows: u64,
    pub card_overruns: u64,
    pub restarts: u64,
    pub last_sample: u64,
}

/// The loop's latency as `hybrot latency` defines it, over the recent messages.
#[derive(Debug, Clone, serde::Serialize)]
pub struct LatencyView {
    /// Median of t_pub − t_acq of FSM events (sample to event), µs.
    pub event_processing_us_p50: Option<f64>,
    pub events: usize,
    /// Median of t_write − t_acq_onset of outputs caused by an onset, ms.
    pub reaction_ms_p50: Option<f64>,
    pub reactions: usize,
}

/// How many of the newest values the medians are taken over.
const LATENCY_WINDOW: usize = 256;

/// The nearest-rank median, as `hybrot latency` computes its p50.
fn median(values: &std::collections::VecDeque<f64>) -> Option<f64> {
    hybrot_analysis::stats::Distribution::from_values(values.iter().copied().collect())
        .map(|d| d.p50)
}

/// Listens to one pipeline: health (from now on, so rates are per process) and
/// events and outputs (with the services' history, so the medians start from the
/// newest few hundred at once).
struct Watcher {
    _ipc: Ipc,
    health: Vec<(Stage, Input<StageHealth>)>,
    /// `None` when the services were declared otherwise (a replay's blocking
    /// delivery): the latencies are then not shown.
    events: Option<Input<BurstEvent>>,
    outputs: Option<Input<OutputWrite>>,
    event_us: std::collections::VecDeque<f64>,
    reaction_ms: std::collections::VecDeque<f64>,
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
        let events = ipc
            .input::<BurstEvent>(service::FSM_EVENTS, Rate::Sparse)
            .ok();
        let outputs = ipc
            .input::<OutputWrite>(service::INJECT_OUTPUT, Rate::Sparse)
            .ok();
        Ok(Self {
            _ipc: ipc,
            health,
            events,
            outputs,
            event_us: Default::default(),
            reaction_ms: Default::default(),
        })
    }

    fn take_latencies(&mut self) -> anyhow::Result<()> {
        fn push(q: &mut std::collections::VecDeque<f64>, v: f64) {
            if q.len() == LATENCY_WINDOW {
                q.pop_front();
            }
            q.push_back(v);
        }
        while let Some(e) = match &self.events {
            Some(input) => input.receive()?,
            None => None,
        } {
            push(
                &mut self.event_us,
                e.t_pub_ns.saturating_sub(e.t_acq_ns) as f64 / 1e3,
            );
        }
        while let Some(o) = match &self.outputs {
            Some(input) => input.receive()?,
            None => None,
        } {
            if o.reason == WriteReason::Command as u8
                && o.cause_onset_sample != hybrot_ipc_schema::NO_SAMPLE
            {
                push(
                    &mut self.reaction_ms,
                    o.t_write_ns.saturating_sub(o.t_acq_onset_ns) as f64 / 1e6,
                );
            }
        }
        Ok(())
    }

    fn latency(&self) -> LatencyView {
        LatencyView {
            event_processing_us_p50: median(&self.event_us),
            events: self.event_us.len(),
            reaction_ms_p50: median(&self.reaction_ms),
            reactions: self.reaction_ms.len(),
        }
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
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the command name (which may contain spaces) start after ')'.
    let rest = stat.rsplit_once(')')?.1;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    // utime and stime are fields 14 and 15 of the whole line: 12 and 13 here.
    let utime: u64 = fields.get(11)?.parse().ok()?;
    let stime: u64 = fields.get(12)?.parse().ok()?;
    Some(utime + stime)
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
        watcher.take_latencies()?;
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
                    Some(after.saturating_sub(before) as f64 / tck / elapsed * 100.0)
                }
                _ => None,
            };
            let health = last.get(s).map(|h| {
                let rate = first.get(s).and_then(|f| {
                    let dt = h.t_ns.saturating_sub(f.t_ns) as f64 / 1e9;
                    (dt > 0.0).then(|| h.messages_in.saturating_sub(f.messages_in) as f64 / dt)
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

fn render(prefix: &str, stages: &[StageStatus], latency: &LatencyView) -> String {
    use std::fmt::Write as _;
    let mut out = format!(
        "pipeline {prefix}\n{:<9} {:>5} {:>8} {:>9} {:>10} {:>7} {:>7} {:>9} {:>6} {:>8}\n",
        "stage",
        "state",
        "pid",
        "uptime s",
        "in/s",
        "drops",
        "missed",
        "restarts",
        "cpu %",
        "rss MiB"
    );
    for s in stages {
        let dash = || "-".to_string();
        let h = s.health.as_ref();
        let _ = writeln!(
            out,
            "{:<9} {:>5} {:>8} {:>9} {:>10} {:>7} {:>7} {:>9} {:>6} {:>8}",
            s.stage,
            if s.alive { "alive" } else { "dead" },
            s.pid.map_or_else(dash, |p| p.to_string()),
            h.map_or_else(dash, |h| format!("{:.1}", h.uptime_s)),
            h.and_then(|h| h.messages_in_per_s)
                .map_or_else(dash, |r| format!("{r:.0}")),
            h.map_or_else(dash, |h| h.drops.to_string()),
            h.map_or_else(dash, |h| h.missed_deadlines.to_string()),
            h.map_or_else(dash, |h| h.restarts.to_string()),
            s.cpu_percent.map_or_else(dash, |c| format!("{c:.1}")),
            s.resident_mib.map_or_else(dash, |m| format!("{m:.1}")),
        );
    }
    let p50 = |v: Option<f64>, unit: &str, n: usize| {
        v.map_or_else(|| "-".to_string(), |v| format!("{v:.3} {unit} (last {n})"))
    };
    let _ = writeln!(
        out,
        "latency p50: event processing {}, reaction {}",
        p50(latency.event_processing_us_p50, "us", latency.events),
        p50(latency.reaction_ms_p50, "ms", latency.reactions)
    );
    out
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
        let latency = watcher.latency();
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
