//! Starting one stage process: its binary beside this executable, the
//! arguments and environment [`Launch`] gives it, its own process group, and
//! death with the supervisor (so an orphan never goes on stimulating).

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};

use anyhow::{bail, Context};
use hybrot_ipc_schema::Stage;
use hybrot_runtime::ipc::{PREFIX_ENV, ROOT_ENV};
use hybrot_runtime::plan::Launch;
use hybrot_runtime::replay::{REPLAY_ENV, REPLAY_POLL_ENV};
use hybrot_runtime::stage::RESTARTS_ENV;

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

pub fn stage_process(
    stage: Stage,
    launch: &Launch,
    prefix: &str,
    restarts: u64,
) -> anyhow::Result<Child> {
    let binary = stage_binary(stage)?;
    let mut cmd = Command::new(&binary);
    cmd.args(launch.arguments(stage, restarts));
    match launch.replay_env() {
        // Every stage of a replay: blocking delivery and the sample clock.
        Some(clock) => cmd.env(REPLAY_ENV, clock),
        None => cmd.env_remove(REPLAY_ENV),
    };
    match launch.replay_poll_env() {
        // At `max` the stages poll instead of being woken per message.
        Some(us) => cmd.env(REPLAY_POLL_ENV, us),
        None => cmd.env_remove(REPLAY_POLL_ENV),
    };
    // `hybrot up` run as a service is the one process its manager watches: a
    // stage must not answer for it (READY from a stage is not the pipeline's).
    cmd.env(PREFIX_ENV, prefix)
        .env(RESTARTS_ENV, restarts.to_string())
        .env_remove("NOTIFY_SOCKET")
        .env_remove("WATCHDOG_USEC")
        .env_remove("WATCHDOG_PID")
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
    cmd.spawn()
        .with_context(|| format!("starting {}", binary.display()))
}
