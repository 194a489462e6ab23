//! Black-box optimizers beyond the paper's PI²: CMA-ES and PI^BB with covariance adaptation
//! ("pi2-cma"). Like [`crate::optim::pi2`] they see parameter vectors and costs only, evaluate
//! each generation's candidates as one batch on the rollout pool, draw the noise of (seed,
//! repetition, generation, candidate) from its own stream ([`crate::optim::noise_stream`]) and so
//! give bit-identical results for any thread count. Each history entry is the noise-free cost of
//! the distribution mean, evaluated in the same batch as the next generation (not counted in the
//! `max_evaluations` budget, which counts exploration rollouts per repetition).

use nalgebra::{DMatrix, DVector, SymmetricEigen};
use rand_distr::{Distribution, StandardNormal};

use crate::optim::Weighting;
use crate::optim::{BatchEvaluator, OptimResult, Progress, noise_stream, pi2_weights};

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
}

/// Bookkeeping shared by the loops: best Theta, history, counters.
struct Run<'a> {
    res: OptimResult,
    progress: &'a (dyn Fn(Progress) + Sync),
    total: usize,
    generations: usize,
}

impl<'a> Run<'a> {
    fn new(
        dim: usize,
        j0: f64,
        s: &BlackBoxSettings,
        progress: &'a (dyn Fn(Progress) + Sync),
    ) -> Run<'a> {
        Run {
            res: OptimResult::start(dim, j0),
            progress,
            total: s.repetitions * s.generations,
            generations: s.generations,
        }
    }

    /// Logs the noise-free cost `j` of `theta` after `generation`, with `spent` rollouts so far.
    fn record(
        &mut self,
        (rep, generation): (usize, usize),
        j: f64,
        theta: &DVector<f64>,
        hist: &mut Vec<f64>,
        hist_rollouts: &mut Vec<usize>,
        spent: usize,
    ) {
        hist.push(j);
        hist_rollouts.push(spent);
        if j < self.res.best_cost || !self.res.best_cost.is_finite() && j.is_finite() {
            self.res.best_cost = j;
            self.res.best_theta = theta.as_slice().to_vec();
            self.res.best_repetition = rep;
            self.res.best_update = generation;
        }
        (self.progress)(Progress {
            repetition: rep,
            update: generation,
            cost: j,
            total: self.total,
            done: (rep * self.generations + generation).min(self.total),
        });
    }
}

impl Run<'_> {
    /// Evaluates one generation as one batch: the noise-free cost of `center` (logged as the
    /// result of the previous generation, from generation 1 on) and the candidates
    /// `center + scale * step`; counts the rollouts and returns the candidates' costs.
    #[allow(clippy::too_many_arguments)]
    fn generation(
        &mut self,
        eval: &dyn BatchEvaluator,
        at: (usize, usize),
        center: &DVector<f64>,
        steps: &[DVector<f64>],
        scale: f64,
        hist: &mut Vec<f64>,
        hist_rollouts: &mut Vec<usize>,
        spent: &mut usize,
    ) -> Vec<f64> {
        let mut batch: Vec<Vec<f64>> = Vec::with_capacity(steps.len() + 1);
        if at.1 > 0 {
            batch.push(center.as_slice().to_vec());
        }
        batch.extend(
            steps
                .iter()
                .map(|y| (center + y * scale).as_slice().to_vec()),
        );
        let mut all = eval.evaluate(&batch);
        self.res.evaluations += all.len();
        if at.1 > 0 {
            let j = all.remove(0);
            self.record(at, j, center, hist, hist_rollouts, *spent);
        }
        *spent += steps.len();
        self.res.rollouts += steps.len();
        self.res.failed_rollouts += all.iter().filter(|c| !c.is_finite()).count();
        all
    }
}

/// Standard normal vector of one (seed, repetition, generation, candidate) stream.
fn gaussian(seed: u64, rep: usize, generation: usize, k: usize, dim: usize) -> DVector<f64> {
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

/// (mu/mu_w, lambda)-CMA-ES (Hansen's tutorial defaults; lambda = `population`), started at
/// Theta = 0 with step size sigma_0 = sqrt(initial_variance). Failed candidates rank last.
pub fn cmaes(
    dim: usize,
    s: &BlackBoxSettings,
    eval: &dyn BatchEvaluator,
    progress: &(dyn Fn(Progress) + Sync),
) -> OptimResult {
    let n = dim as f64;
    let lambda = s.population.max(2);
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
    let c_mu = (1.0 - c_1).min(2.0 * (mu_eff - 2.0 + 1.0 / mu_eff) / ((n + 2.0).powi(2) + mu_eff));
    let chi_n = n.sqrt() * (1.0 - 1.0 / (4.0 * n) + 1.0 / (21.0 * n * n));

    let zero = DVector::zeros(dim);
    let j0 = eval.evaluate(&[zero.as_slice().to_vec()])[0];
    let mut run = Run::new(dim, j0, s, progress);
    for rep in 0..s.repetitions {
        let mut mean = zero.clone();
        let mut sigma = s.initial_variance.sqrt();
        let mut c = DMatrix::<f64>::identity(dim, dim);
        let mut b = DMatrix::<f64>::identity(dim, dim);
        let mut dvec = DVector::from_element(dim, 1.0);
        let mut p_sigma = DVector::zeros(dim);
        let mut p_c = DVector::zeros(dim);
        let mut hist = vec![j0];
        let mut hist_rollouts = vec![0];
        let mut spent = 0;
        for generation in 0..s.generations {
            if s.max_evaluations.is_some_and(|m| spent + lambda > m) {
                break;
            }
            let ys: Vec<DVector<f64>> = (0..lambda)
                .map(|k| {
                    let z = gaussian(s.seed, rep, generation, k, dim);
                    &b * z.component_mul(&dvec)
                })
                .collect();
            let costs = run.generation(
                eval,
                (rep, generation),
                &mean,
                &ys,
                sigma,
                &mut hist,
                &mut hist_rollouts,
                &mut spent,
            );
            if costs.iter().all(|c| !c.is_finite()) {
                run.res.skipped_updates += 1;
                sigma *= 0.5;
                continue;
            }
            let mut order: Vec<usize> = (0..lambda).collect();
            order.sort_by(|&a, &b| costs[a].total_cmp(&costs[b]).then(a.cmp(&b)));
            let (selected, mu_eff_gen) = recombination(&order[..mu], &costs, &w, mu_eff);
            let mut y_w = DVector::zeros(dim);
            for &(k, wk) in &selected {
                y_w.axpy(wk, &ys[k], 1.0);
            }
            mean.axpy(sigma, &y_w, 1.0);
            // C^{-1/2} y_w = B D^{-1} B' y_w
            let inv_sqrt_y = &b * (b.transpose() * &y_w).component_div(&dvec);
            p_sigma = &p_sigma * (1.0 - c_sigma)
                + inv_sqrt_y * (c_sigma * (2.0 - c_sigma) * mu_eff_gen).sqrt();
            let gen1 = (generation + 1) as f64;
            let h_sigma =
                if p_sigma.norm() / (1.0 - (1.0 - c_sigma).powf(2.0 * gen1)).sqrt() / chi_n
                    < 1.4 + 2.0 / (n + 1.0)
                {
                    1.0
                } else {
                    0.0
                };
            p_c = &p_c * (1.0 - c_c) + &y_w * (h_sigma * (c_c * (2.0 - c_c) * mu_eff_gen).sqrt());
            let mut rank_mu = DMatrix::zeros(dim, dim);
            for &(k, wk) in &selected {
                rank_mu.ger(wk, &ys[k], &ys[k], 1.0);
            }
            c = &c * (1.0 - c_1 - c_mu + (1.0 - h_sigma) * c_1 * c_c * (2.0 - c_c))
                + (&p_c * p_c.transpose()) * c_1
                + rank_mu * c_mu;
            c = (&c + c.transpose()) * 0.5;
            sigma *= ((c_sigma / d_sigma) * (p_sigma.norm() / chi_n - 1.0)).exp();
            let eig = SymmetricEigen::new(c.clone());
            b = eig.eigenvectors;
            dvec = eig.eigenvalues.map(|l| l.max(1e-20).sqrt());
        }
        let j = eval.evaluate(&[mean.as_slice().to_vec()])[0];
        run.res.evaluations += 1;
        let done = hist.len();
        run.record((rep, done), j, &mean, &mut hist, &mut hist_rollouts, spent);
        run.res.history.push(hist);
        run.res.history_rollouts.push(hist_rollouts);
        run.res.final_thetas.push(mean.as_slice().to_vec());
    }
    run.res
}

/// PI^BB with covariance adaptation, in the manner of dmpbbo's `UpdaterCovarAdaptation`:
/// candidates `Theta_i + eps_l`, `eps_l ~ N(0, Sigma)`; weights `exp(-10 (J - min) / (max - min))`;
/// `Theta_{i+1} = Theta_i + sum w_l eps_l`; `Sigma <- (1 - eta) Sigma + eta sum w_l eps_l eps_l'`
/// with learning rate eta = 0.5, and every eigenvalue kept within [1e-3, 10] x the initial variance
/// so that a few samples in many dimensions can neither collapse nor blow up the search.
pub fn pi2_cma(
    dim: usize,
    s: &BlackBoxSettings,
    eval: &dyn BatchEvaluator,
    progress: &(dyn Fn(Progress) + Sync),
) -> OptimResult {
    const ETA: f64 = 0.5;
    let v0 = s.initial_variance;
    let zero = DVector::zeros(dim);
    let j0 = eval.evaluate(&[zero.as_slice().to_vec()])[0];
    let mut run = Run::new(dim, j0, s, progress);
    let l = s.population.max(1);
    for rep in 0..s.repetitions {
        let mut theta = zero.clone();
        let mut sigma = DMatrix::<f64>::identity(dim, dim) * v0;
        let mut chol = DMatrix::<f64>::identity(dim, dim) * v0.sqrt();
        let mut hist = vec![j0];
        let mut hist_rollouts = vec![0];
        let mut spent = 0;
        for generation in 0..s.generations {
            if s.max_evaluations.is_some_and(|m| spent + l > m) {
                break;
            }
            let eps: Vec<DVector<f64>> = (0..l)
                .map(|k| &chol * gaussian(s.seed, rep, generation, k, dim))
                .collect();
            let costs = run.generation(
                eval,
                (rep, generation),
                &theta,
                &eps,
                1.0,
                &mut hist,
                &mut hist_rollouts,
                &mut spent,
            );
            let Some(w) = pi2_weights(&costs, Weighting::PiBb, 1.0) else {
                run.res.skipped_updates += 1;
                continue;
            };
            let mut cov = DMatrix::zeros(dim, dim);
            for (k, e) in eps.iter().enumerate() {
                if w[k] > 0.0 {
                    theta.axpy(w[k], e, 1.0);
                    cov.ger(w[k], e, e, 1.0);
                }
            }
            sigma = &sigma * (1.0 - ETA) + cov * ETA;
            let eig = SymmetricEigen::new((&sigma + sigma.transpose()) * 0.5);
            let clipped = eig.eigenvalues.map(|v| v.clamp(1e-3 * v0, 10.0 * v0));
            sigma =
                &eig.eigenvectors * DMatrix::from_diagonal(&clipped) * eig.eigenvectors.transpose();
            // A symmetric square root serves as the sampling factor (Sigma = R R').
            chol = &eig.eigenvectors
                * DMatrix::from_diagonal(&clipped.map(f64::sqrt))
                * eig.eigenvectors.transpose();
        }
        let j = eval.evaluate(&[theta.as_slice().to_vec()])[0];
        run.res.evaluations += 1;
        let done = hist.len();
        run.record((rep, done), j, &theta, &mut hist, &mut hist_rollouts, spent);
        run.res.history.push(hist);
        run.res.history_rollouts.push(hist_rollouts);
        run.res.final_thetas.push(theta.as_slice().to_vec());
    }
    run.res
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings(seed: u64) -> BlackBoxSettings {
        BlackBoxSettings {
            generations: 150,
            population: 10,
            repetitions: 1,
            initial_variance: 0.25,
            seed,
            max_evaluations: None,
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
        };
        assert_eq!(cmaes(5, &s, &p1, &|_| {}), cmaes(5, &s, &p2, &|_| {}));
        assert_eq!(pi2_cma(5, &s, &p1, &|_| {}), pi2_cma(5, &s, &p2, &|_| {}));
    }
}
