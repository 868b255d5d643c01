//! The thesis's genetic algorithm (section 3.2, PyGAD in the authors' code) over the
//! five-gene gait genome [f, a_hip, a_knee, φ1, φ2].
//!
//! - Gene space: f 0–2 Hz, a_hip 0–π/4, a_knee −π/4–π/4, φ1 and φ2 ±π/2 ([`BOUNDS`]).
//! - Generation 0 is the initial genomes given (the kinematic seed) completed with
//!   individuals drawn uniformly in the gene space; `generations` more follow.
//! - Each new generation: the best `elitism` individuals (default 1, PyGAD's
//!   `keep_elitism`) pass unchanged with their fitness; `parents` (10) parents are
//!   drawn by rank selection (probability ∝ rank, the worst having rank 1, drawn
//!   with replacement); child k mates parents k mod P and k+1 mod P by uniform
//!   crossover (each gene from either parent with probability ½); then each gene of
//!   the child is, with probability `mutation_probability` (0.2), replaced by a value
//!   drawn uniformly in its bounds (PyGAD's random mutation "by replacement" over a
//!   gene space). Every genome therefore stays inside the gene space.
//! - The fitness is any deterministic function of the genome (for `hybrot evolve`:
//!   [`crate::walk::distance_before_fall`]); a non-finite fitness counts as −∞.
//!
//! All random draws happen on the calling thread from one seeded generator, and the
//! fitnesses are evaluated on `threads` scoped threads that only compute, so the
//! result depends on the seed alone, never on the thread count.

use std::f64::consts::{FRAC_PI_2, FRAC_PI_4};
use std::sync::atomic::{AtomicUsize, Ordering};

use hybrot_robot_control::oscillators::Gait;
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use thiserror::Error;

pub const GENES: usize = 5;
/// [f (Hz), a_hip, a_knee, φ1, φ2 (rad)].
pub type Genome = [f64; GENES];

/// Inclusive gene bounds, genome order.
pub const BOUNDS: [(f64, f64); GENES] = [
    (0.0, 2.0),
    (0.0, FRAC_PI_4),
    (-FRAC_PI_4, FRAC_PI_4),
    (-FRAC_PI_2, FRAC_PI_2),
    (-FRAC_PI_2, FRAC_PI_2),
];

pub const GENE_NAMES: [&str; GENES] = [
    "hip_frequency_hz",
    "hip_amplitude_rad",
    "knees_amplitude_rad",
    "phase_knee1_rad",
    "phase_knee2_rad",
];

#[derive(Debug, Error, PartialEq)]
pub enum GaError {
    #[error("invalid GA setting {name}: {reason}")]
    Invalid { name: &'static str, reason: String },
}

pub fn to_gait(g: &Genome) -> Gait {
    Gait {
        hip_frequency_hz: g[0],
        hip_amplitude_rad: g[1],
        knees_amplitude_rad: g[2],
        phase_knee1_rad: g[3],
        phase_knee2_rad: g[4],
    }
}

pub fn from_gait(g: &Gait) -> Genome {
    [
        g.hip_frequency_hz,
        g.hip_amplitude_rad,
        g.knees_amplitude_rad,
        g.phase_knee1_rad,
        g.phase_knee2_rad,
    ]
}

pub fn in_bounds(g: &Genome) -> bool {
    g.iter()
        .zip(BOUNDS)
        .all(|(v, (lo, hi))| v.is_finite() && (lo..=hi).contains(v))
}

#[derive(Debug, Clone, PartialEq)]
pub struct GaSettings {
    /// Individuals per generation (≥ 2; thesis 100).
    pub population: usize,
    /// Generations after the initial one (thesis 60).
    pub generations: usize,
    /// Parents drawn per generation (≥ 1; thesis 10; at most the population is used).
    pub parents: usize,
    /// Per-gene mutation probability (0..=1; thesis 0.2).
    pub mutation_probability: f64,
    /// Best individuals kept unchanged (0..population; PyGAD's default 1).
    pub elitism: usize,
    pub seed: u64,
    /// Evaluation threads; `None` = `std::thread::available_parallelism`.
    pub threads: Option<usize>,
}

impl GaSettings {
    /// The thesis's GA: 100 individuals, 60 generations, 10 parents, mutation 0.2.
    pub fn thesis(seed: u64) -> Self {
        Self {
            population: 100,
            generations: 60,
            parents: 10,
            mutation_probability: 0.2,
            elitism: 1,
            seed,
            threads: None,
        }
    }

    fn validate(&self) -> Result<(), GaError> {
        let bad = |name, reason: String| Err(GaError::Invalid { name, reason });
        if self.population < 2 {
            return bad("population", format!("{} must be >= 2", self.population));
        }
        if self.parents == 0 {
            return bad("parents", "must be >= 1".into());
        }
        if !(self.mutation_probability.is_finite()
            && (0.0..=1.0).contains(&self.mutation_probability))
        {
            return bad(
                "mutation_probability",
                format!("{} must be in 0..=1", self.mutation_probability),
            );
        }
        if self.elitism >= self.population {
            return bad(
                "elitism",
                format!("{} must be < the population", self.elitism),
            );
        }
        if self.threads == Some(0) {
            return bad("threads", "must be >= 1".into());
        }
        Ok(())
    }

    /// Fitness evaluations the whole run makes (the elite keep their fitness).
    pub fn evaluations(&self) -> usize {
        self.population + self.generations * (self.population - self.elitism)
    }
}

/// One evaluated generation.
#[derive(Debug, Clone, PartialEq)]
pub struct Generation {
    /// 0 = the initial population.
    pub index: usize,
    pub best: Genome,
    pub best_fitness: f64,
    pub mean_fitness: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Evolution {
    pub best: Genome,
    pub best_fitness: f64,
    /// One per generation, index 0 first.
    pub generations: Vec<Generation>,
}

fn random_genome(rng: &mut SmallRng) -> Genome {
    BOUNDS.map(|(lo, hi)| rng.random_range(lo..=hi))
}

/// Rank selection: `n` indices into `fitness`, drawn with replacement with
/// probability ∝ rank (worst = 1, best = len).
pub fn rank_select(fitness: &[f64], n: usize, rng: &mut SmallRng) -> Vec<usize> {
    let mut order: Vec<usize> = (0..fitness.len()).collect();
    // Ascending fitness; ties keep the earlier index lower.
    order.sort_by(|&a, &b| fitness[a].total_cmp(&fitness[b]).then(a.cmp(&b)));
    let total = (fitness.len() * (fitness.len() + 1) / 2) as f64;
    (0..n)
        .map(|_| {
            let mut u = rng.random_range(0.0..total);
            for (rank0, &i) in order.iter().enumerate() {
                u -= (rank0 + 1) as f64;
                if u < 0.0 {
                    return i;
                }
            }
            order[order.len() - 1]
        })
        .collect()
}

/// Uniform crossover: each gene from `a` or `b` with probability ½.
pub fn crossover(a: &Genome, b: &Genome, rng: &mut SmallRng) -> Genome {
    std::array::from_fn(|k| if rng.random_bool(0.5) { a[k] } else { b[k] })
}

/// Random mutation by replacement: each gene with probability `p` is redrawn
/// uniformly in its bounds. Returns how many genes were redrawn.
pub fn mutate(g: &mut Genome, p: f64, rng: &mut SmallRng) -> usize {
    let mut n = 0;
    for (v, (lo, hi)) in g.iter_mut().zip(BOUNDS) {
        if rng.random_bool(p) {
            *v = rng.random_range(lo..=hi);
            n += 1;
        }
    }
    n
}

fn score(f: f64) -> f64 {
    if f.is_finite() {
        f
    } else {
        f64::NEG_INFINITY
    }
}

/// Evaluates `genomes` on `threads` threads; results in genome order.
fn evaluate<F, P>(genomes: &[Genome], threads: usize, fitness: &F, on_evaluated: &P) -> Vec<f64>
where
    F: Fn(&Genome) -> f64 + Sync,
    P: Fn() + Sync,
{
    let next = AtomicUsize::new(0);
    let mut out = vec![f64::NEG_INFINITY; genomes.len()];
    let threads = threads.clamp(1, genomes.len().max(1));
    let parts: Vec<Vec<(usize, f64)>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|_| {
                s.spawn(|| {
                    let mut done = Vec::new();
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        let Some(g) = genomes.get(i) else { break };
                        done.push((i, score(fitness(g))));
                        on_evaluated();
                    }
                    done
                })
            })
            .collect();
        // A panicking fitness is a bug in the caller's code: pass the panic on.
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
            .collect()
    });
    for (i, f) in parts.into_iter().flatten() {
        out[i] = f;
    }
    out
}

fn summarise(index: usize, pop: &[Genome], fit: &[f64]) -> Generation {
    let mut best = 0;
    for i in 1..fit.len() {
        if fit[i] > fit[best] {
            best = i;
        }
    }
    Generation {
        index,
        best: pop[best],
        best_fitness: fit[best],
        mean_fitness: fit.iter().sum::<f64>() / fit.len() as f64,
    }
}

/// Runs the GA. `initial` genomes (in the gene space, at most `population`) open
/// generation 0; `on_evaluated` is called (from the worker threads) after every
/// fitness evaluation, `on_generation` after every generation.
pub fn evolve<F, P, G>(
    settings: &GaSettings,
    initial: &[Genome],
    fitness: F,
    on_evaluated: P,
    mut on_generation: G,
) -> Result<Evolution, GaError>
where
    F: Fn(&Genome) -> f64 + Sync,
    P: Fn() + Sync,
    G: FnMut(&Generation),
{
    settings.validate()?;
    if initial.len() > settings.population {
        return Err(GaError::Invalid {
            name: "initial",
            reason: format!(
                "{} genomes for a population of {}",
                initial.len(),
                settings.population
            ),
        });
    }
    if let Some(g) = initial.iter().find(|g| !in_bounds(g)) {
        return Err(GaError::Invalid {
            name: "initial",
            reason: format!("{g:?} lies outside the gene space"),
        });
    }
    let threads = settings.threads.unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    });
    let mut rng = SmallRng::seed_from_u64(settings.seed);
    let mut pop: Vec<Genome> = initial.to_vec();
    while pop.len() < settings.population {
        pop.push(random_genome(&mut rng));
    }
    let mut fit = evaluate(&pop, threads, &fitness, &on_evaluated);
    let mut generations = vec![summarise(0, &pop, &fit)];
    on_generation(&generations[0]);
    for index in 1..=settings.generations {
        // Best first; ties keep the earlier individual first.
        let mut order: Vec<usize> = (0..pop.len()).collect();
        order.sort_by(|&a, &b| fit[b].total_cmp(&fit[a]).then(a.cmp(&b)));
        let parents: Vec<Genome> =
            rank_select(&fit, settings.parents.min(settings.population), &mut rng)
                .into_iter()
                .map(|i| pop[i])
                .collect();
        let mut next: Vec<Genome> = order[..settings.elitism].iter().map(|&i| pop[i]).collect();
        let mut next_fit: Vec<f64> = order[..settings.elitism].iter().map(|&i| fit[i]).collect();
        let mut children = Vec::with_capacity(settings.population - settings.elitism);
        for k in 0..settings.population - settings.elitism {
            let a = &parents[k % parents.len()];
            let b = &parents[(k + 1) % parents.len()];
            let mut child = crossover(a, b, &mut rng);
            mutate(&mut child, settings.mutation_probability, &mut rng);
            children.push(child);
        }
        next_fit.extend(evaluate(&children, threads, &fitness, &on_evaluated));
        next.extend(children);
        pop = next;
        fit = next_fit;
        generations.push(summarise(index, &pop, &fit));
        on_generation(&generations[index]);
    }
    let last = summarise(settings.generations, &pop, &fit);
    Ok(Evolution {
        best: last.best,
        best_fitness: last.best_fitness,
        generations,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn gait_round_trip_and_seed_in_bounds() {
        let seed = Gait::kinematic_seed();
        assert_eq!(to_gait(&from_gait(&seed)), seed);
        assert!(in_bounds(&from_gait(&seed)));
        assert!(!in_bounds(&[2.1, 0.0, 0.0, 0.0, 0.0]));
        assert!(!in_bounds(&[1.0, 0.0, 0.0, f64::NAN, 0.0]));
        // Everything in the gene space is a valid gait for the oscillators.
        let mut rng = SmallRng::seed_from_u64(1);
        for _ in 0..1000 {
            assert!(to_gait(&random_genome(&mut rng)).validate().is_ok());
        }
    }

    #[test]
    fn crossover_and_mutation_stay_in_bounds_and_mutate_at_the_rate() {
        let mut rng = SmallRng::seed_from_u64(2);
        let lo: Genome = BOUNDS.map(|b| b.0);
        let hi: Genome = BOUNDS.map(|b| b.1);
        let (mut mutated, mut from_lo, n) = (0, 0, 20_000);
        for _ in 0..n {
            let c = crossover(&lo, &hi, &mut rng);
            assert!(in_bounds(&c));
            from_lo += c.iter().zip(&lo).filter(|(a, b)| a == b).count();
            let mut m = c;
            mutated += mutate(&mut m, 0.2, &mut rng);
            assert!(in_bounds(&m), "{m:?}");
        }
        let genes = (n * GENES) as f64;
        let rate = mutated as f64 / genes;
        assert!((rate - 0.2).abs() < 0.01, "mutation rate {rate}");
        let half = from_lo as f64 / genes;
        assert!((half - 0.5).abs() < 0.01, "crossover share {half}");
        let mut m = lo;
        assert_eq!(mutate(&mut m, 0.0, &mut rng), 0);
        assert_eq!(m, lo);
    }

    #[test]
    fn rank_selection_favours_the_fitter() {
        let mut rng = SmallRng::seed_from_u64(3);
        // Fitness order is not index order; magnitudes do not matter, only ranks.
        let fitness = [5.0, -1.0, 1e9, 0.0];
        let mut counts = [0usize; 4];
        for i in rank_select(&fitness, 100_000, &mut rng) {
            counts[i] += 1;
        }
        // Ranks: index 1 → 1, 3 → 2, 0 → 3, 2 → 4; probabilities rank / 10.
        for (i, rank) in [(1, 1.0), (3, 2.0), (0, 3.0), (2, 4.0)] {
            let p = counts[i] as f64 / 100_000.0;
            assert!((p - rank / 10.0).abs() < 0.01, "index {i}: {p}");
        }
    }

    fn toy(target: Genome) -> impl Fn(&Genome) -> f64 + Sync {
        move |g| {
            -g.iter()
                .zip(&target)
                .map(|(a, b)| (a - b).powi(2))
                .sum::<f64>()
        }
    }

    #[test]
    fn a_toy_fitness_converges_and_the_best_never_gets_worse() {
        let target = [1.3, 0.2, -0.5, 0.7, -1.1];
        let settings = GaSettings {
            population: 40,
            generations: 60,
            ..GaSettings::thesis(11)
        };
        let mut seen = Vec::new();
        let evals = AtomicUsize::new(0);
        let out = evolve(
            &settings,
            &[[0.0; GENES]],
            toy(target),
            || {
                evals.fetch_add(1, Ordering::Relaxed);
            },
            |g| seen.push(g.clone()),
        )
        .unwrap();
        assert_eq!(evals.into_inner(), settings.evaluations());
        assert_eq!(seen.len(), 61);
        assert_eq!(seen, out.generations);
        for w in out.generations.windows(2) {
            assert!(w[1].best_fitness >= w[0].best_fitness);
        }
        let start = out.generations[0].best_fitness;
        assert!(
            out.best_fitness > start / 20.0,
            "{start} → {}",
            out.best_fitness
        );
        assert!(
            out.best_fitness > -0.05,
            "best {:?} {}",
            out.best,
            out.best_fitness
        );
        assert!(in_bounds(&out.best));
        assert_eq!(toy(target)(&out.best), out.best_fitness);
    }

    #[test]
    fn the_result_depends_on_the_seed_not_on_the_threads() {
        let target = [0.4, 0.5, 0.1, -0.2, 0.3];
        let run = |threads, seed| {
            let settings = GaSettings {
                population: 16,
                generations: 8,
                threads: Some(threads),
                ..GaSettings::thesis(seed)
            };
            evolve(&settings, &[], toy(target), || {}, |_| {}).unwrap()
        };
        let a = run(1, 5);
        assert_eq!(a, run(3, 5));
        assert_eq!(a, run(16, 5));
        assert_ne!(a, run(1, 6));
    }

    #[test]
    fn the_initial_genome_is_in_generation_zero() {
        let target = [0.4, 0.5, 0.1, -0.2, 0.3];
        let settings = GaSettings {
            population: 8,
            generations: 0,
            ..GaSettings::thesis(1)
        };
        let out = evolve(&settings, &[target], toy(target), || {}, |_| {}).unwrap();
        assert_eq!(out.best, target);
        assert_eq!(out.best_fitness, 0.0);
    }

    #[test]
    fn bad_settings_and_genomes_are_rejected() {
        let ok = GaSettings::thesis(0);
        for bad in [
            GaSettings {
                population: 1,
                ..ok.clone()
            },
            GaSettings {
                parents: 0,
                ..ok.clone()
            },
            GaSettings {
                mutation_probability: 1.5,
                ..ok.clone()
            },
            GaSettings {
                elitism: 100,
                ..ok.clone()
            },
            GaSettings {
                threads: Some(0),
                ..ok.clone()
            },
        ] {
            assert!(
                evolve(&bad, &[], |_| 0.0, || {}, |_| {}).is_err(),
                "{bad:?}"
            );
        }
        let outside = [[3.0, 0.0, 0.0, 0.0, 0.0]];
        assert!(evolve(&ok, &outside, |_| 0.0, || {}, |_| {}).is_err());
        // A non-finite fitness ranks last instead of poisoning the run.
        let small = GaSettings {
            population: 4,
            generations: 2,
            ..ok
        };
        let out = evolve(
            &small,
            &[[1.0, 0.0, 0.0, 0.0, 0.0]],
            |g| if g[0] == 1.0 { 1.0 } else { f64::NAN },
            || {},
            |_| {},
        )
        .unwrap();
        assert_eq!(out.best_fitness, 1.0);
    }
}
