//! `hybrot simulate`: the configured simulated preparation offline, as fast as it
//! goes, into a recording (`hybrot_cards::simulate` does the work).

use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use hybrot_cards::simulate::{
    parse_current_na, simulate as run, Injection, PulseTrain, SimulateError, SimulateOptions,
};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use crate::BadInput;

#[derive(Debug, clap::Args)]
#[command(after_help = "\
Pulse trains (--inject-pulses AMP_NA,DURATION_MS,EVERY_MS[,START_S]): AMP_NA nA for \
DURATION_MS ms, every EVERY_MS ms (more than DURATION_MS), the first at START_S s \
(default 0). Example: --inject-pulses -0.01,100,1000,2 injects -0.01 nA for 100 ms once \
a second from 2 s on.

The model card's neurons answer hundredths of a nA: -0.01 nA into PD lengthens the \
period from about 1.33 s to 1.42 s, -0.02 nA silences AB/PD, +0.1 nA shortens it to \
about 1.15 s. Every change of the current is recorded on /inject/output. Exit status 2 \
for a card that is not a simulated preparation (square, comedi) or a bad argument.")]
pub struct SimulateArgs {
    /// Seconds of preparation time to simulate (after the model's warm-up).
    #[arg(long, value_parser = super::positive_finite)]
    pub duration: f64,
    /// The recording to write (refused if it exists, unless --force).
    #[arg(long)]
    pub out: PathBuf,
    /// Configuration whose acquire.card is "pyloric-model" or "synthetic"
    /// [default: config/model.toml].
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Seed of the preparation's noise [default: the card's seed].
    #[arg(long)]
    pub seed: Option<u64>,
    /// A constant current into the preparation from the first sample on (nA).
    #[arg(
        long,
        value_name = "NA",
        value_parser = parse_current_na,
        allow_hyphen_values = true,
        conflicts_with = "inject_pulses"
    )]
    pub inject_dc: Option<f32>,
    /// Current pulses into the preparation: AMP_NA,DURATION_MS,EVERY_MS[,START_S]
    /// (see below).
    #[arg(long, value_name = "SPEC", allow_hyphen_values = true)]
    pub inject_pulses: Option<PulseTrain>,
    /// Overwrite the recording if it exists.
    #[arg(long)]
    pub force: bool,
}

pub fn simulate(args: &SimulateArgs) -> anyhow::Result<ExitCode> {
    let config = super::resolve_config(args.config.clone(), "model.toml")?;
    let mut settings = hybrot_config::load(&config)?;
    if let (Some(seed), Some(card_seed)) = (args.seed, settings.acquire.card.seed_mut()) {
        *card_seed = seed;
    }
    let injection = match (args.inject_dc, args.inject_pulses) {
        (Some(na), _) => Injection::Dc(na),
        (None, Some(p)) => Injection::Pulses(p),
        (None, None) => Injection::None,
    };
    let options = SimulateOptions {
        duration_s: args.duration,
        injection,
        overwrite: args.force,
    };
    let rate = settings.pipeline.sample_rate_hz;
    let target = if std::io::stderr().is_terminal() {
        ProgressDrawTarget::stderr_with_hz(4)
    } else {
        ProgressDrawTarget::hidden()
    };
    let bar = ProgressBar::with_draw_target(None, target).with_style(
        ProgressStyle::with_template("{bar:40} {percent:>3}% {msg} [{elapsed}, ETA {eta}]")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let started = Instant::now();
    let mut progress = |done: u64, total: u64| {
        bar.set_length(total);
        bar.set_position(done);
        let wall = started.elapsed().as_secs_f64();
        let simulated = done as f64 / rate;
        bar.set_message(format!(
            "{simulated:.0} / {:.0} s (×{:.0} real time)",
            total as f64 / rate,
            if wall > 0.0 { simulated / wall } else { 0.0 }
        ));
    };
    let result = run(&settings, &args.out, &options, &mut progress);
    bar.finish_and_clear();
    let summary = match result {
        Ok(s) => s,
        Err(e) if e.is_bad_input() => {
            return Err(BadInput(format!("{}: {e}", config.display())).into());
        }
        Err(e @ SimulateError::Exists(_)) => return Err(e.into()),
        Err(e) => return Err(e).with_context(|| format!("simulating into {}", args.out.display())),
    };
    let wall = started.elapsed().as_secs_f64();
    let seconds = summary.samples as f64 / rate;
    eprintln!(
        "hybrot: {seconds} s of {} ({} samples per channel; {} truth spikes, {} truth bursts; \
         {} current changes, injection {injection}) in {wall:.1} s (×{:.1} real time)",
        summary.card,
        summary.samples,
        summary.truth_spikes,
        summary.truth_bursts,
        summary.output_writes,
        seconds / wall.max(1e-9),
    );
    println!("recording: {}", args.out.display());
    Ok(ExitCode::SUCCESS)
}
