//! `hybrot evolve`: the thesis's genetic algorithm over the gait genome, with the
//! simulated biped's open-loop walk as the fitness (`hybrot_biped::ga`,
//! `hybrot_biped::walk`), on every core, into a `[control.robot]` table.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use hybrot_biped::ga::{self, GaSettings, Genome};
use hybrot_biped::walk::{distance_before_fall, CONTROL_HZ};
use hybrot_robot_control::oscillators::Gait;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use crate::BadInput;

#[derive(Debug, clap::Args)]
#[command(after_help = "\
Fitness: the distance (m) the simulated NeuroBip walks forward (+x) open loop, \
oscillators at 100 Hz, before it falls or SECONDS pass. Generation 0 is the kinematic \
seed [0.5 Hz, 15°, 20°, -90°, -90°] and random genomes; each later generation keeps \
the best, draws 10 parents by rank, mates them by uniform crossover and redraws each \
gene with probability 0.2 in its bounds. The same --seed gives the same result on any \
number of cores. The genome is written as a [control.robot] table (angles in degrees) \
to paste into a configuration.")]
pub struct EvolveArgs {
    /// Individuals per generation (>= 2).
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u32).range(2..=100_000))]
    pub population: u32,
    /// Generations after the initial one.
    #[arg(long, default_value_t = 60, value_parser = clap::value_parser!(u32).range(0..=100_000))]
    pub generations: u32,
    /// Simulated seconds of walking per evaluation.
    #[arg(long, default_value_t = 60.0, value_parser = super::positive_finite)]
    pub seconds: f64,
    /// Seed of the GA's random draws.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Evaluation threads [default: every core].
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=1024))]
    pub threads: Option<u32>,
    /// The genome file to write (refused if it exists, unless --force).
    #[arg(long)]
    pub out: PathBuf,
    /// Overwrite the genome file if it exists.
    #[arg(long)]
    pub force: bool,
}

fn fitness(genome: &Genome, seconds: f64) -> f64 {
    // Genomes come from the gene space, which the walk accepts; should one not,
    // it walks nowhere.
    distance_before_fall(&ga::to_gait(genome), seconds, CONTROL_HZ, 0)
        .map_or(f64::NEG_INFINITY, |o| o.distance_m)
}

fn describe(g: &Genome) -> String {
    format!(
        "[f {:.4} Hz, hip {:.2}°, knees {:.2}°, φ1 {:.2}°, φ2 {:.2}°]",
        g[0],
        g[1].to_degrees(),
        g[2].to_degrees(),
        g[3].to_degrees(),
        g[4].to_degrees()
    )
}

/// The genome in the configuration's units, as the file gives them.
fn config_values(g: &Genome) -> [f64; 5] {
    [
        g[0],
        g[1].to_degrees(),
        g[2].to_degrees(),
        g[3].to_degrees(),
        g[4].to_degrees(),
    ]
}

/// What the configuration makes of the written values (degrees → radians, as
/// hybrot-config does), so the figure printed for it is the walk the config gets.
fn as_configured(v: &[f64; 5]) -> Genome {
    let q = std::f64::consts::FRAC_PI_4;
    let h = std::f64::consts::FRAC_PI_2;
    [
        v[0],
        v[1].to_radians().clamp(-q, q),
        v[2].to_radians().clamp(-q, q),
        v[3].to_radians().clamp(-h, h),
        v[4].to_radians().clamp(-h, h),
    ]
}

pub fn evolve(args: &EvolveArgs) -> anyhow::Result<ExitCode> {
    if args.out.exists() && !args.force {
        return Err(BadInput(format!(
            "{} exists (--force overwrites it)",
            args.out.display()
        ))
        .into());
    }
    let settings = GaSettings {
        population: args.population as usize,
        generations: args.generations as usize,
        threads: args.threads.map(|t| t as usize),
        ..GaSettings::thesis(args.seed)
    };
    let seconds = args.seconds;
    let seed_genome = ga::from_gait(&Gait::kinematic_seed());
    let started = Instant::now();
    let seed_fitness = fitness(&seed_genome, seconds);
    let one_eval = started.elapsed().as_secs_f64();
    let threads = settings.threads.unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    });
    eprintln!(
        "hybrot: {} evaluations of up to {seconds} s of walking on {threads} threads \
         (the kinematic seed's took {one_eval:.2} s)",
        settings.evaluations()
    );
    let target = if std::io::stderr().is_terminal() {
        ProgressDrawTarget::stderr_with_hz(4)
    } else {
        ProgressDrawTarget::hidden()
    };
    let bar = ProgressBar::with_draw_target(Some(settings.evaluations() as u64), target)
        .with_style(
            ProgressStyle::with_template("{bar:40} {pos}/{len} walks [{elapsed}, ETA {eta}]")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
    let generations = settings.generations;
    let outcome = ga::evolve(
        &settings,
        &[seed_genome],
        |g| fitness(g, seconds),
        || bar.inc(1),
        |g| {
            bar.suspend(|| {
                println!(
                    "generation {}/{generations}: best {:.4} m, mean {:.4} m, genome {}",
                    g.index,
                    g.best_fitness,
                    g.mean_fitness,
                    describe(&g.best)
                );
            });
        },
    )
    .map_err(|e| BadInput(e.to_string()))?;
    bar.finish_and_clear();
    let wall = started.elapsed().as_secs_f64();

    let values = config_values(&outcome.best);
    let written = fitness(&as_configured(&values), seconds);
    let text = format!(
        "# Evolved by `hybrot evolve --population {} --generations {} --seconds {} --seed {}`:\n\
         # distance walked forward before falling (at most {} s, simulated NeuroBip, open\n\
         # loop) {:.4} m; the kinematic seed's {:.4} m. Paste into a configuration.\n\
         [control.robot]\n\
         hip_frequency_hz = {:?}\n\
         hip_amplitude_deg = {:?}\n\
         knees_amplitude_deg = {:?}\n\
         phase_knee1_deg = {:?}\n\
         phase_knee2_deg = {:?}\n",
        args.population,
        args.generations,
        seconds,
        args.seed,
        seconds,
        written,
        seed_fitness,
        values[0],
        values[1],
        values[2],
        values[3],
        values[4],
    );
    std::fs::write(&args.out, text).with_context(|| format!("writing {}", args.out.display()))?;
    eprintln!(
        "hybrot: {} evaluations in {wall:.1} s (about {:.3} s of one thread each)",
        settings.evaluations() + 2,
        wall * threads as f64 / (settings.evaluations() + 2) as f64
    );
    println!(
        "best: {:.6} m (as written: {written:.6} m; kinematic seed: {seed_fitness:.6} m)",
        outcome.best_fitness
    );
    println!("genome: {}", args.out.display());
    Ok(ExitCode::SUCCESS)
}
