//! CMA-ES, and the settings and noise it shares with PI^BB with covariance adaptation
//! ([`crate::optim::pi2_cma`]). Like [`crate::optim::pi2()`] they see parameter vectors and costs only, evaluate
//! each generation's candidates as one batch on the rollout pool, draw the noise of (seed,
//! repetition, generation, candidate) from its own stream ([`crate::optim::noise_stream`]) and so
//! give bit-identical results for any thread count. Each history entry is the noise-free cost of
//! the distribution mean, evaluated in the same batch as the next generation (not counted in the
//! `max_evaluations` budget, which counts exploration rollouts per repetition).

use nalgebra::{DMatrix, DVector, SymmetricEigen};
use rand_distr::{Distribution, StandardNormal};

use crate::optim::run::{LoopSettings, Updater, run};
use crate::optim::{BatchEvaluator, OptimResult, Progress, noise_stream};

/// Settings shared by the black-box methods.
#[derive(Debug, Clone, PartialEq)]
pub struct BlackBoxSettings {
    /// Generations (updates) per repetition.
    pub generations: usize,
    /// Candidates (rollouts) per generation, lambda.
    pub population: usize,
    /// Independent repetitions.
    pub repetitions: usize,
    /// Initial variance per parameter (sigma_0^2).
    pub initial_variance: f64,
    /// Noise seed.
    pub seed: u64,
    /// Exploration rollouts per repetition (None: generations x population).
    pub max_evaluations: Option<usize>,
    /// Stop a repetition after this many generations without a new best (None: never).
    pub patience: Option<usize>,
}

impl BlackBoxSettings {
    pub(super) fn looped(&self) -> LoopSettings {
        LoopSettings {
            repetitions: self.repetitions,
            generations: self.generations,
            max_evaluations: self.max_evaluations,
            patience: self.patience,
        }
    }
}

/// Standard normal vector of one (seed, repetition, generation, candidate) stream.
pub(super) fn gaussian(
    seed: u64,
    rep: usize,
    generation: usize,
    k: usize,
    dim: usize,
) -> DVector<f64> {
    let mut rng = noise_stream(seed ^ 0xC3A5_C85C_97CB_3127, rep, generation, k);
    DVector::from_fn(dim, |_, _| {
        let z: f64 = StandardNormal.sample(&mut rng);
        z
    })
}

/// The recombination weights of one generation: the `best` candidates (the mu best, in rank
/// order) with their weights `w`, where a failed candidate (non-finite cost, which ranks last but
/// is among the mu best when fewer than mu succeeded) gets weight 0 and the successful ones are
/// renormalized to sum to 1, so a failed point never pulls the mean, the evolution paths or the
/// covariance. Returns `(candidate, weight)` pairs and the generation's variance-effective
/// selection mass `1 / sum w^2` (`mu_eff` unchanged when every selected candidate succeeded).
fn recombination(
    best: &[usize],
    costs: &[f64],
    w: &[f64],
    mu_eff: f64,
) -> (Vec<(usize, f64)>, f64) {
    let ok: Vec<(usize, f64)> = best
        .iter()
        .zip(w)
        .filter(|(k, _)| costs[**k].is_finite())
        .map(|(&k, &wk)| (k, wk))
        .collect();
    if ok.len() == best.len() {
        return (ok, mu_eff);
    }
    let sum: f64 = ok.iter().map(|x| x.1).sum();
    let ok: Vec<(usize, f64)> = ok.into_iter().map(|(k, wk)| (k, wk / sum)).collect();
    let mu_eff_gen = 1.0 / ok.iter().map(|x| x.1 * x.1).sum::<f64>();
    (ok, mu_eff_gen)
}

/// CMA-ES's constants for a dimension and population (Hansen's tutorial defaults).
struct CmaConstants {
    lambda: usize,
    mu: usize,
    w: Vec<f64>,
    mu_eff: f64,
    c_sigma: f64,
    d_sigma: f64,
    c_c: f64,
    c_1: f64,
    c_mu: f64,
    chi_n: f64,
}

impl CmaConstants {
    fn new(dim: usize, population: usize) -> Self {
        let n = dim as f64;
        let lambda = population.max(2);
        let mu = lambda / 2;
        let raw: Vec<f64> = (0..mu)
            .map(|i| (mu as f64 + 0.5).ln() - ((i + 1) as f64).ln())
            .collect();
        let wsum: f64 = raw.iter().sum();
        let w: Vec<f64> = raw.iter().map(|v| v / wsum).collect();
        let mu_eff = 1.0 / w.iter().map(|v| v * v).sum::<f64>();
        let c_sigma = (mu_eff + 2.0) / (n + mu_eff + 5.0);
        let d_sigma = 1.0 + 2.0 * (((mu_eff - 1.0) / (n + 1.0)).sqrt() - 1.0).max(0.0) + c_sigma;
        let c_c = (4.0 + mu_eff / n) / (n + 4.0 + 2.0 * mu_eff / n);
        let c_1 = 2.0 / ((n + 1.3).powi(2) + mu_eff);
        let c_mu =
            (1.0 - c_1).min(2.0 * (mu_eff - 2.0 + 1.0 / mu_eff) / ((n + 2.0).powi(2) + mu_eff));
        let chi_n = n.sqrt() * (1.0 - 1.0 / (4.0 * n) + 1.0 / (21.0 * n * n));
        CmaConstants {
            lambda,
            mu,
            w,
            mu_eff,
            c_sigma,
            d_sigma,
            c_c,
            c_1,
            c_mu,
            chi_n,
        }
    }
}

/// The CMA-ES distribution: mean, step size, covariance (as B D), evolution paths.
struct CmaEs<'k> {
    k: &'k CmaConstants,
    seed: u64,
    mean: DVector<f64>,
    sigma: f64,
    c: DMatrix<f64>,
    b: DMatrix<f64>,
    dvec: DVector<f64>,
    p_sigma: DVector<f64>,
    p_c: DVector<f64>,
    /// The last generation's steps y_k (candidate = mean + sigma y_k) and its index.
    ys: Vec<DVector<f64>>,
    generation: usize,
    clipped: usize,
}

impl Updater for CmaEs<'_> {
    fn population(&self) -> usize {
        self.k.lambda
    }

    fn center(&self) -> &[f64] {
        self.mean.as_slice()
    }

    fn candidates(&mut self, rep: usize, generation: usize) -> Vec<Vec<f64>> {
        let dim = self.mean.len();
        self.generation = generation;
        self.ys = (0..self.k.lambda)
            .map(|k| {
                let z = gaussian(self.seed, rep, generation, k, dim);
                &self.b * z.component_mul(&self.dvec)
            })
            .collect();
        self.ys
            .iter()
            .map(|y| (&self.mean + y * self.sigma).as_slice().to_vec())
            .collect()
    }

    fn update(&mut self, costs: &[f64]) {
        let k = self.k;
        let n = self.mean.len() as f64;
        let dim = self.mean.len();
        let mut order: Vec<usize> = (0..k.lambda).collect();
        order.sort_by(|&a, &b| costs[a].total_cmp(&costs[b]).then(a.cmp(&b)));
        let (selected, mu_eff_gen) = recombination(&order[..k.mu], costs, &k.w, k.mu_eff);
        let mut y_w = DVector::zeros(dim);
        for &(i, wi) in &selected {
            y_w.axpy(wi, &self.ys[i], 1.0);
        }
        self.mean.axpy(self.sigma, &y_w, 1.0);
        // C^{-1/2} y_w = B D^{-1} B' y_w
        let inv_sqrt_y = &self.b * (self.b.transpose() * &y_w).component_div(&self.dvec);
        self.p_sigma = &self.p_sigma * (1.0 - k.c_sigma)
            + inv_sqrt_y * (k.c_sigma * (2.0 - k.c_sigma) * mu_eff_gen).sqrt();
        let gen1 = (self.generation + 1) as f64;
        let h_sigma =
            if self.p_sigma.norm() / (1.0 - (1.0 - k.c_sigma).powf(2.0 * gen1)).sqrt() / k.chi_n
                < 1.4 + 2.0 / (n + 1.0)
            {
                1.0
            } else {
                0.0
            };
        self.p_c = &self.p_c * (1.0 - k.c_c)
            + &y_w * (h_sigma * (k.c_c * (2.0 - k.c_c) * mu_eff_gen).sqrt());
        let mut rank_mu = DMatrix::zeros(dim, dim);
        for &(i, wi) in &selected {
            rank_mu.ger(wi, &self.ys[i], &self.ys[i], 1.0);
        }
        self.c = &self.c * (1.0 - k.c_1 - k.c_mu + (1.0 - h_sigma) * k.c_1 * k.c_c * (2.0 - k.c_c))
            + (&self.p_c * self.p_c.transpose()) * k.c_1
            + rank_mu * k.c_mu;
        self.c = (&self.c + self.c.transpose()) * 0.5;
        self.sigma *= ((k.c_sigma / k.d_sigma) * (self.p_sigma.norm() / k.chi_n - 1.0)).exp();
        let eig = SymmetricEigen::new(self.c.clone());
        self.b = eig.eigenvectors;
        self.clipped += eig.eigenvalues.iter().filter(|&&l| !(l >= 1e-20)).count();
        self.dvec = eig.eigenvalues.map(|l| l.max(1e-20).sqrt());
    }

    fn skip(&mut self) {
        self.sigma *= 0.5;
    }

    fn clipped(&self) -> usize {
        self.clipped
    }
}

/// (mu/mu_w, lambda)-CMA-ES (Hansen's tutorial defaults; lambda = `population`), started at
/// Theta = 0 with step size sigma_0 = sqrt(initial_variance). Failed candidates rank last and get
/// weight 0; a generation where all fail halves sigma.
pub fn cmaes(
    dim: usize,
    s: &BlackBoxSettings,
    eval: &dyn BatchEvaluator,
    progress: &(dyn Fn(Progress) + Sync),
) -> OptimResult {
    let k = CmaConstants::new(dim, s.population);
    let make = |_rep| CmaEs {
        k: &k,
        seed: s.seed,
        mean: DVector::zeros(dim),
        sigma: s.initial_variance.sqrt(),
        c: DMatrix::identity(dim, dim),
        b: DMatrix::identity(dim, dim),
        dvec: DVector::from_element(dim, 1.0),
        p_sigma: DVector::zeros(dim),
        p_c: DVector::zeros(dim),
        ys: Vec::new(),
        generation: 0,
        clipped: 0,
    };
    run(dim, &s.looped(), make, eval, progress)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::optim::pi2_cma::pi2_cma;

    fn settings(seed: u64) -> BlackBoxSettings {
        BlackBoxSettings {
            generations: 150,
            population: 10,
            repetitions: 1,
            initial_variance: 0.25,
            seed,
            max_evaluations: None,
            patience: None,
        }
    }

    fn rosenbrock_like(ts: &[Vec<f64>]) -> Vec<f64> {
        ts.iter()
            .map(|t| {
                t.iter()
                    .enumerate()
                    .map(|(i, v)| (i as f64 + 1.0) * (v - 0.5).powi(2))
                    .sum()
            })
            .collect()
    }

    #[test]
    fn cmaes_minimizes_an_ill_conditioned_quadratic() {
        let r = cmaes(8, &settings(1), &rosenbrock_like, &|_| {});
        assert!(r.best_cost < 1e-6, "best {}", r.best_cost);
        assert!(r.best_theta.iter().all(|v| (v - 0.5).abs() < 1e-3));
        assert_eq!(r.rollouts, 150 * 10);
    }

    #[test]
    fn pi2_cma_lowers_a_quadratic_and_honours_the_budget() {
        let mut s = settings(2);
        s.max_evaluations = Some(300);
        let r = pi2_cma(8, &s, &rosenbrock_like, &|_| {});
        assert_eq!(r.rollouts, 300);
        let j0 = rosenbrock_like(&[vec![0.0; 8]])[0];
        assert!(r.best_cost < 0.1 * j0, "{} vs {j0}", r.best_cost);
        assert_eq!(*r.history_rollouts[0].last().unwrap(), 300);
        // 5 samples in 8 dimensions leave the covariance estimate rank-deficient, so its small
        // eigenvalues decay into the floor of the band: the clips are counted, not silent.
        assert!(r.clipped_eigenvalues > 0);
        let c = cmaes(8, &settings(1), &rosenbrock_like, &|_| {});
        assert_eq!(
            c.clipped_eigenvalues, 0,
            "CMA-ES never reaches its 1e-20 floor here"
        );
    }

    #[test]
    fn cmaes_gives_failed_candidates_weight_zero() {
        // The cost fails (+inf) on the half-space theta_0 > 0, which holds every candidate half of
        // the time at the start. The feasible set is convex, so a mean recombined from successful
        // candidates only stays feasible: every noise-free cost of the mean must be finite. With
        // failed candidates among the mu best in the recombination, the mean walks into the
        // failing half-space.
        let f = |ts: &[Vec<f64>]| -> Vec<f64> {
            ts.iter()
                .map(|t| {
                    if t[0] > 0.0 {
                        f64::INFINITY
                    } else {
                        (t[0] - 1.0).powi(2) + (t[1] + 0.5).powi(2) + t[2] * t[2]
                    }
                })
                .collect()
        };
        for seed in 0..10 {
            let s = BlackBoxSettings {
                generations: 40,
                population: 8,
                repetitions: 2,
                initial_variance: 0.25,
                seed,
                max_evaluations: None,
                patience: None,
            };
            let r = cmaes(3, &s, &f, &|_| {});
            assert!(r.failed_rollouts > 0, "the test must exercise failures");
            for h in &r.history {
                assert!(
                    h.iter().all(|c| c.is_finite()),
                    "seed {seed}: the mean left the feasible set: {h:?}"
                );
            }
            for t in &r.final_thetas {
                assert!(t[0] <= 0.0, "seed {seed}: {t:?}");
            }
        }
    }

    #[test]
    fn black_box_methods_do_not_depend_on_the_thread_count() {
        use crate::optim::RolloutPool;
        let f = |t: &[f64], _: &mut ()| t.iter().map(|v| (v - 0.3).powi(2)).sum::<f64>();
        let p1 = RolloutPool::new(1, || (), f).unwrap();
        let p2 = RolloutPool::new(2, || (), f).unwrap();
        let s = BlackBoxSettings {
            generations: 10,
            population: 6,
            repetitions: 2,
            initial_variance: 0.1,
            seed: 3,
            max_evaluations: None,
            patience: None,
        };
        assert_eq!(cmaes(5, &s, &p1, &|_| {}), cmaes(5, &s, &p2, &|_| {}));
        assert_eq!(pi2_cma(5, &s, &p1, &|_| {}), pi2_cma(5, &s, &p2, &|_| {}));
    }
}
