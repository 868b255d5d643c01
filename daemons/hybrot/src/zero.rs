//! `hybrot zero-output`: the configured card's analog outputs to 0 V, for a service
//! manager to run once the injection stage has stopped (systemd `ExecStopPost=`).
//!
//! The injection stage zeroes its output on every exit path that runs code; this
//! covers the ones that do not (SIGKILL at the stop timeout, a crash, the OOM killer)
//! when no acquisition stage is left to run its output guard either. It refuses while
//! an injection stage holds its lock under the same prefix: writing 0 V under a
//! running stage would fight it (and the next command would undo it anyway).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use hybrot_cards::ZeroOutcome;
use hybrot_ipc_schema::Stage;
use hybrot_runtime::ipc::prefix_from_env;
use hybrot_runtime::liveness;

#[derive(Debug, clap::Args)]
pub struct ZeroOutputArgs {
    /// Pipeline configuration: the card and inject.output_channel.
    #[arg(long)]
    config: PathBuf,
    /// IPC prefix of the pipeline (names its stage locks and a simulated card's
    /// output register) [default: HYBROT_IPC_PREFIX, else the default prefix].
    #[arg(long)]
    prefix: Option<String>,
}

pub fn zero_output(args: &ZeroOutputArgs) -> anyhow::Result<ExitCode> {
    let settings = hybrot_config::load(&args.config)?;
    let prefix = args.prefix.clone().unwrap_or_else(prefix_from_env);
    hybrot_runtime::ipc::validate_prefix(&prefix)?;
    if liveness::is_alive(&prefix, Stage::Inject).context("looking for a running hybrot-inject")? {
        anyhow::bail!(
            "hybrot-inject is running under prefix {prefix:?}: it owns the output; \
             zero-output is for after it has stopped"
        );
    }
    let outcome = hybrot_cards::zero_outputs(&settings, &prefix).with_context(|| {
        format!(
            "zeroing the analog output of the {} card",
            settings.acquire.card.kind()
        )
    })?;
    match outcome {
        ZeroOutcome::NoRegister { path } => {
            println!(
                "{} card: no physical output, and no output register at {path}: nothing to zero",
                settings.acquire.card.kind()
            );
            Ok(ExitCode::SUCCESS)
        }
        ZeroOutcome::Register { path, channels } => {
            println!(
                "{} card: no physical output; its {channels} simulated outputs ({path}) set to 0 V",
                settings.acquire.card.kind()
            );
            Ok(ExitCode::SUCCESS)
        }
        ZeroOutcome::Comedi(report) => {
            let na_per_volt = settings.inject.amplifier_na_per_volt;
            for ch in &report.zeroed {
                let role = if *ch == settings.inject.output_channel {
                    format!(" (injection output: 0 nA at {na_per_volt} nA/V)")
                } else {
                    String::new()
                };
                println!("AO{ch}: 0 V{role}");
            }
            for (ch, e) in &report.failed {
                eprintln!("hybrot: AO{ch}: not zeroed: {e}");
            }
            Ok(if report.failed.is_empty() {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            })
        }
    }
}

#[derive(Debug, clap::Args)]
pub struct ResetStateArgs {
    /// IPC prefix of the pipeline whose state to clear [default:
    /// HYBROT_IPC_PREFIX, else the default prefix].
    #[arg(long)]
    prefix: Option<String>,
}

/// `hybrot reset-state`: the start of a new run under a service manager. Removes
/// what the stages of the previous run on this prefix saved for their restarts
/// (calibration, last event, sample clock, duty history), so that no stage of
/// the new run takes it over. Refused while any stage of the prefix runs.
pub fn reset_state(args: &ResetStateArgs) -> anyhow::Result<ExitCode> {
    let prefix = args.prefix.clone().unwrap_or_else(prefix_from_env);
    hybrot_runtime::ipc::validate_prefix(&prefix)?;
    for stage in Stage::ALL {
        if liveness::is_alive(&prefix, stage)
            .with_context(|| format!("looking for a running hybrot-{}", stage.name()))?
        {
            anyhow::bail!(
                "hybrot-{} is running under prefix {prefix:?}: its run is not over; \
                 stop the pipeline first",
                stage.name()
            );
        }
    }
    let removed = hybrot_runtime::persist::clear_run_state(&prefix);
    println!("prefix {prefix:?}: removed {removed} state files of the previous run");
    Ok(ExitCode::SUCCESS)
}
