//! Starts the stage processes of one pipeline, watches their health, and
//! stops them in data-flow order so the recorder sees everything.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use hybrot_ipc_schema::{service, Stage, StageHealth};
use hybrot_runtime::ipc::{Ipc, PREFIX_ENV, ROOT_ENV};
use hybrot_runtime::{signals, Input, Rate};

/// How long a stage may take to publish its first health report.
const START_TIMEOUT: Duration = Duration::from_secs(15);
/// How long a stage may take to exit after SIGTERM before it is killed.
const STOP_TIMEOUT: Duration = Duration::from_secs(5);

/// Where the stage binaries are: beside this executable (cargo puts every
/// workspace binary in the same target directory).
pub fn stage_binary(stage: Stage) -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe().context("locating the hybrot executable")?;
    let dir = exe
        .parent()
        .context("the hybrot executable has no directory")?;
    let path = dir.join(format!("hybrot-{}", stage.name()));
    if !path.exists() {
        bail!(
            "{} not found: build every stage first (cargo build --release --workspace)",
            path.display()
        );
    }
    Ok(path)
}

/// A unique IPC prefix for this run, unless the caller set one.
pub fn run_prefix() -> String {
    std::env::var(PREFIX_ENV)
        .unwrap_or_else(|_| hybrot_runtime::ipc::unique_prefix(std::process::id()))
}

struct Running {
    stage: Stage,
    child: Child,
}

/// One running pipeline.
pub struct Pipeline {
    prefix: String,
    running: Vec<Running>,
    /// Our own node; `None` once the pipeline is torn down.
    ipc: Option<Ipc>,
    health: Vec<(Stage, Input<StageHealth>)>,
    latest: Vec<(Stage, StageHealth)>,
}

impl Pipeline {
    /// Starts `stages` in the order given, each once its predecessors are up,
    /// all with `config` and `extra_args` (e.g. `--classifier mlp --model M`);
    /// the recorder (if listed) gets `record`.
    pub fn start(
        stages: &[Stage],
        config: &Path,
        record: &Path,
        extra_args: &[std::ffi::OsString],
    ) -> anyhow::Result<Self> {
        let prefix = run_prefix();
        hybrot_runtime::ipc::validate_prefix(&prefix)?;
        // A node that fails to start can leave its first segment in /dev/shm.
        let ipc = Ipc::open("hybrot-cli", &prefix).inspect_err(|_| {
            hybrot_runtime::ipc::remove_prefix_resources(&prefix);
        })?;
        let mut health = Vec::new();
        for s in stages {
            health.push((
                *s,
                ipc.input::<StageHealth>(&service::health(s.name()), Rate::Sparse)?,
            ));
        }
        let mut pipeline = Self {
            prefix,
            running: Vec::new(),
            ipc: Some(ipc),
            health,
            latest: Vec::new(),
        };
        for &stage in stages {
            if let Err(e) = pipeline.spawn(stage, config, record, extra_args) {
                pipeline.stop();
                return Err(e);
            }
        }
        Ok(pipeline)
    }

    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    fn spawn(
        &mut self,
        stage: Stage,
        config: &Path,
        record: &Path,
        extra_args: &[std::ffi::OsString],
    ) -> anyhow::Result<()> {
        let binary = stage_binary(stage)?;
        let mut cmd = Command::new(&binary);
        cmd.arg("--config").arg(config).args(extra_args);
        if stage == Stage::Record {
            cmd.arg("--output").arg(record);
        }
        cmd.env(PREFIX_ENV, &self.prefix)
            .env(ROOT_ENV, hybrot_runtime::ipc::root_from_env())
            .stdin(Stdio::null())
            .stdout(Stdio::inherit())
            .stderr(Stdio::inherit());
        if std::env::var_os("HYBROT_LOG").is_none() {
            cmd.env("HYBROT_LOG", "warn");
        }
        // Own process group: Ctrl-C reaches the supervisor only, which then
        // stops the stages in order.
        std::os::unix::process::CommandExt::process_group(&mut cmd, 0);
        // If the supervisor dies (SIGKILL, a crash), each stage gets SIGTERM and
        // stops in order (inject writes 0 V): orphans must not go on stimulating.
        let supervisor = std::process::id() as libc::pid_t;
        // SAFETY: the closure runs in the child between fork and exec and only makes
        // async-signal-safe calls (prctl, getppid, kill on itself).
        unsafe {
            std::os::unix::process::CommandExt::pre_exec(&mut cmd, move || {
                if libc::prctl(
                    libc::PR_SET_PDEATHSIG,
                    libc::SIGTERM as libc::c_ulong,
                    0,
                    0,
                    0,
                ) != 0
                {
                    return Err(std::io::Error::last_os_error());
                }
                // The supervisor may have died before prctl took effect.
                if libc::getppid() != supervisor {
                    libc::kill(libc::getpid(), libc::SIGTERM);
                }
                Ok(())
            });
        }
        let child = cmd
            .spawn()
            .with_context(|| format!("starting {}", binary.display()))?;
        self.running.push(Running { stage, child });
        let deadline = Instant::now() + START_TIMEOUT;
        loop {
            self.poll_health()?;
            if self.latest.iter().any(|(s, _)| *s == stage) {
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
        r.child.try_wait().ok().flatten()
    }

    /// Reads the health reports that arrived; keeps the newest per stage.
    pub fn poll_health(&mut self) -> anyhow::Result<()> {
        for (stage, input) in &self.health {
            while let Some(h) = input.receive()? {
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

    /// The first stage that has exited, if any.
    pub fn any_exited(&mut self) -> Option<(Stage, std::process::ExitStatus)> {
        for r in &mut self.running {
            if let Ok(Some(status)) = r.child.try_wait() {
                return Some((r.stage, status));
            }
        }
        None
    }

    /// Stops the stages in the order they were started after acquisition:
    /// the source first (so nothing new enters), the recorder last (so it
    /// sees what the others sent). Returns the stages that failed.
    pub fn stop(&mut self) -> Vec<String> {
        let mut order: Vec<usize> = (0..self.running.len()).collect();
        // Started as sinks-first; stop as source-first, recorder last.
        order.reverse();
        if let Some(pos) = order
            .iter()
            .position(|&i| self.running[i].stage == Stage::Record)
        {
            let rec = order.remove(pos);
            order.push(rec);
        }
        let mut failures = Vec::new();
        for (n, i) in order.into_iter().enumerate() {
            let r = &mut self.running[i];
            if let Ok(Some(status)) = r.child.try_wait() {
                if !status.success() {
                    failures.push(format!("hybrot-{} {status}", r.stage.name()));
                }
                continue;
            }
            // SAFETY: kill() only sends a signal to our own child's pid.
            unsafe {
                libc::kill(r.child.id() as libc::pid_t, libc::SIGTERM);
            }
            let deadline = Instant::now() + STOP_TIMEOUT;
            let status = loop {
                match r.child.try_wait() {
                    Ok(Some(status)) => break Some(status),
                    Ok(None) if Instant::now() < deadline => {
                        std::thread::sleep(Duration::from_millis(2))
                    }
                    _ => {
                        let _ = r.child.kill();
                        break r.child.wait().ok();
                    }
                }
            };
            match status {
                Some(s) if s.success() => {}
                Some(s) => failures.push(format!("hybrot-{} {s}", r.stage.name())),
                None => failures.push(format!("hybrot-{} could not be reaped", r.stage.name())),
            }
            if n == 0 {
                // Let the samples already in flight reach the end of the chain.
                std::thread::sleep(Duration::from_millis(200));
            }
        }
        self.running.clear();
        hybrot_cards::cleanup(&self.prefix);
        failures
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

/// Runs a started pipeline until `duration` passes, Ctrl-C, or a stage dies,
/// printing a one-line status on stderr every second.
pub fn supervise(
    pipeline: &mut Pipeline,
    duration: Option<Duration>,
    status: impl Fn(&Pipeline, f64) -> String,
) -> anyhow::Result<Option<String>> {
    let started = Instant::now();
    let mut next_status = started;
    // On a terminal the status line is redrawn in place (indicatif); otherwise
    // (a log file, a test) one plain line per second.
    let tty = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let line = tty.then(|| {
        let bar = indicatif::ProgressBar::with_draw_target(
            None,
            indicatif::ProgressDrawTarget::stderr_with_hz(4),
        );
        bar.set_style(
            indicatif::ProgressStyle::with_template("{msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_spinner()),
        );
        bar
    });
    let mut problem = None;
    loop {
        if signals::termination_requested() {
            break;
        }
        if duration.is_some_and(|d| started.elapsed() >= d) {
            break;
        }
        if let Some((stage, st)) = pipeline.any_exited() {
            problem = Some(format!(
                "hybrot-{} exited unexpectedly ({st})",
                stage.name()
            ));
            break;
        }
        pipeline.poll_health()?;
        if Instant::now() >= next_status {
            let text = status(pipeline, started.elapsed().as_secs_f64());
            match &line {
                Some(bar) => bar.set_message(text),
                None => eprintln!("{text}"),
            }
            next_status += Duration::from_secs(1);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    if let Some(bar) = line {
        // Leave the last status on screen.
        bar.abandon();
    }
    Ok(problem)
}
