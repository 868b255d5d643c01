//! Starts the stage processes of one pipeline, watches their health, starts a
//! stage that died (or hung) again, and stops them in data-flow order so the
//! recorder sees everything.

use std::path::Path;
use std::process::Child;
use std::time::{Duration, Instant};

use anyhow::bail;
use hybrot_ipc_schema::{service, Stage, StageHealth};
use hybrot_runtime::ipc::{Ipc, PREFIX_ENV};
use hybrot_runtime::plan::{Launch, ReplayLaunch};
use hybrot_runtime::restart::{Decision, RestartPolicy, RestartTracker};
use hybrot_runtime::{liveness, monotonic_ns, persist, signals, Input, Rate};

mod run;
mod stop;

pub use run::supervise;

/// How long a stage may take to publish its first health report.
const START_TIMEOUT: Duration = Duration::from_secs(15);

/// A unique IPC prefix for this run, unless the caller set one.
pub fn run_prefix() -> String {
    std::env::var(PREFIX_ENV)
        .unwrap_or_else(|_| hybrot_runtime::ipc::unique_prefix(std::process::id()))
}

struct Running {
    stage: Stage,
    /// `None` while the stage is dead and waits for its restart.
    child: Option<Child>,
    tracker: RestartTracker,
    /// When a dead stage is to be started again (monotonic ns).
    restart_at: Option<u64>,
    /// The newest health report of the current process (its pid matches).
    last_health_ns: Option<u64>,
    /// The current process was killed as hung (once is enough).
    killed: bool,
}

/// One running pipeline.
pub struct Pipeline {
    prefix: String,
    running: Vec<Running>,
    launch: Launch,
    policy: RestartPolicy,
    /// Our own node; `None` once the pipeline is torn down.
    ipc: Option<Ipc>,
    health: Vec<(Stage, Input<StageHealth>)>,
    latest: Vec<(Stage, StageHealth)>,
    /// A replay's source has sent its last sample and exited.
    source_done: bool,
}

impl Pipeline {
    /// Starts `stages` in the order given, each once its predecessors are up,
    /// all with `config` and `extra_args` (e.g. `--classifier mlp --model M`);
    /// the recorder (if listed) gets `record`. A stage that dies later is
    /// started again as `policy` says ([`supervise`]).
    pub fn start(
        stages: &[Stage],
        config: &Path,
        record: &Path,
        extra_args: &[std::ffi::OsString],
        policy: RestartPolicy,
        replay: Option<ReplayLaunch>,
    ) -> anyhow::Result<Self> {
        let prefix = run_prefix();
        hybrot_runtime::ipc::validate_prefix(&prefix)?;
        if let Some(stage) = Stage::ALL
            .into_iter()
            .find(|s| liveness::is_alive(&prefix, *s).unwrap_or(false))
        {
            bail!(
                "hybrot-{} is already running under IPC prefix {prefix:?}: stop that \
                 pipeline first (or set another HYBROT_IPC_PREFIX)",
                stage.name()
            );
        }
        // A new run: nothing a previous run on this prefix saved may be taken over.
        let cleared = persist::clear_run_state(&prefix);
        if cleared > 0 {
            eprintln!("hybrot: removed {cleared} state files of an earlier run on {prefix:?}");
        }
        // A node that fails to start can leave its first segment in /dev/shm.
        let ipc = Ipc::open("hybrot-cli", &prefix).inspect_err(|_| {
            hybrot_runtime::ipc::remove_prefix_resources(&prefix);
        })?;
        let mut health = Vec::new();
        for s in stages {
            health.push((
                *s,
                ipc.input::<StageHealth>(&service::health(s.name()), Rate::Health)?,
            ));
        }
        let mut pipeline = Self {
            prefix,
            running: Vec::new(),
            launch: Launch {
                config: config.to_path_buf(),
                record: record.to_path_buf(),
                extra_args: extra_args.to_vec(),
                replay,
            },
            policy,
            ipc: Some(ipc),
            health,
            latest: Vec::new(),
            source_done: false,
        };
        for &stage in stages {
            if let Err(e) = pipeline.start_first(stage) {
                pipeline.stop();
                return Err(e);
            }
        }
        Ok(pipeline)
    }

    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// Whether a replay's source has sent everything and exited.
    pub fn source_done(&self) -> bool {
        self.source_done
    }

    /// Restarts of every stage so far.
    pub fn restarts(&self) -> u64 {
        self.running.iter().map(|r| r.tracker.restarts()).sum()
    }

    fn spawn_process(&self, stage: Stage, restarts: u64) -> anyhow::Result<Child> {
        crate::spawn::stage_process(stage, &self.launch, &self.prefix, restarts)
    }

    /// The first start of a stage: waits until it reports health (its ports are open).
    fn start_first(&mut self, stage: Stage) -> anyhow::Result<()> {
        let child = self.spawn_process(stage, 0)?;
        self.running.push(Running {
            stage,
            child: Some(child),
            tracker: RestartTracker::new(self.policy, monotonic_ns()),
            restart_at: None,
            last_health_ns: None,
            killed: false,
        });
        let deadline = Instant::now() + START_TIMEOUT;
        loop {
            self.poll_health()?;
            if self
                .running
                .last()
                .is_some_and(|r| r.last_health_ns.is_some())
            {
                return Ok(());
            }
            if let Some(status) = self.exited(stage) {
                bail!("hybrot-{} exited during start-up ({status})", stage.name());
            }
            if Instant::now() > deadline || signals::termination_requested() {
                bail!(
                    "hybrot-{} did not come up within {:?}",
                    stage.name(),
                    START_TIMEOUT
                );
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    fn exited(&mut self, stage: Stage) -> Option<std::process::ExitStatus> {
        let r = self.running.iter_mut().find(|r| r.stage == stage)?;
        r.child.as_mut()?.try_wait().ok().flatten()
    }

    /// Reads the health reports that arrived; keeps the newest per stage.
    pub fn poll_health(&mut self) -> anyhow::Result<()> {
        for (stage, input) in &self.health {
            while let Some(h) = input.receive()? {
                if let Some(r) = self.running.iter_mut().find(|r| r.stage == *stage) {
                    if r.child.as_ref().is_some_and(|c| c.id() == h.pid) {
                        r.last_health_ns = Some(r.last_health_ns.unwrap_or(0).max(h.t_ns));
                    }
                }
                match self.latest.iter_mut().find(|(s, _)| s == stage) {
                    Some(slot) => slot.1 = h,
                    None => self.latest.push((*stage, h)),
                }
            }
        }
        Ok(())
    }

    pub fn health_of(&self, stage: Stage) -> Option<&StageHealth> {
        self.latest
            .iter()
            .find(|(s, _)| *s == stage)
            .map(|(_, h)| h)
    }

    /// One round of supervision: reaps dead stages, kills hung ones, starts
    /// those whose restart is due. `Err(reason)` when the run must stop.
    pub fn watch(&mut self) -> Result<(), String> {
        let now = monotonic_ns();
        for i in 0..self.running.len() {
            let (stage, hung) = {
                let r = &self.running[i];
                let hung =
                    r.child.is_some() && !r.killed && r.tracker.is_hung(r.last_health_ns, now);
                (r.stage, hung)
            };
            if hung {
                let r = &mut self.running[i];
                if let Some(c) = r.child.as_mut() {
                    let since = match r.last_health_ns {
                        Some(t) => format!("for {} ms", now.saturating_sub(t) / 1_000_000),
                        None => "since its start".to_string(),
                    };
                    eprintln!(
                        "hybrot: hybrot-{} sent no health report {since}: killing it as hung",
                        stage.name()
                    );
                    let _ = c.kill();
                    r.killed = true;
                }
            }
            let r = &mut self.running[i];
            let status = match r.child.as_mut().map(|c| c.try_wait()) {
                Some(Ok(Some(status))) => status,
                _ => continue,
            };
            r.child = None;
            r.last_health_ns = None;
            r.killed = false;
            if stage == Stage::Acquire && status.success() && self.launch.replay.is_some() {
                // The replay's source ran out of samples: the run is over.
                self.source_done = true;
                continue;
            }
            match r.tracker.on_death(now) {
                Decision::RestartAt(at) => {
                    say_whole_line(&format!(
                        "hybrot: hybrot-{} exited ({status}); restarting it{}",
                        stage.name(),
                        if at > now {
                            format!(" in {} ms", (at - now) / 1_000_000)
                        } else {
                            String::new()
                        }
                    ));
                    r.restart_at = Some(at);
                }
                Decision::GiveUp(why) => {
                    return Err(format!(
                        "hybrot-{} exited unexpectedly ({status}); not restarted: {why}",
                        stage.name()
                    ));
                }
            }
        }
        for i in 0..self.running.len() {
            let (stage, due) = {
                let r = &self.running[i];
                (r.stage, r.restart_at.is_some_and(|at| at <= now))
            };
            if !due {
                continue;
            }
            let restarts = self.running[i].tracker.restarts() + 1;
            match self.spawn_process(stage, restarts) {
                Ok(child) => {
                    let r = &mut self.running[i];
                    r.child = Some(child);
                    r.restart_at = None;
                    r.tracker.on_restart(monotonic_ns());
                }
                Err(e) => return Err(format!("restarting hybrot-{}: {e:#}", stage.name())),
            }
        }
        Ok(())
    }
}

impl Drop for Pipeline {
    fn drop(&mut self) {
        if !self.running.is_empty() {
            self.stop();
        }
        // Every stage has exited: drop our own ports and node, then the files
        // iceoryx2 keeps per prefix, so a run leaves nothing behind.
        self.health.clear();
        self.ipc = None;
        hybrot_runtime::ipc::remove_prefix_resources(&self.prefix);
    }
}

/// Writes `line` and its newline to stderr in one write: `eprintln!` writes its
/// pieces one by one on the unbuffered stderr, and a stage sharing the log can
/// land in the middle of the line (seen: the injection guard's warning inside a
/// restart line, which a test and a person grepping the log look for whole).
fn say_whole_line(line: &str) {
    use std::io::Write as _;
    let mut bytes = Vec::with_capacity(line.len() + 1);
    bytes.extend_from_slice(line.as_bytes());
    bytes.push(b'\n');
    let _ = std::io::stderr().write_all(&bytes);
}
