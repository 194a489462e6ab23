//! Optimizers over parameter vectors, and the rollout pool that evaluates many at once.
//!
//! Nothing here knows about robots (STYLE.md, dmpbbo): an optimizer sees a dimension, a batch
//! evaluator `&[Vec<f64>] -> Vec<f64>` (costs; `+inf` marks a failed evaluation) and its settings.
//! [`RolloutPool`] is the batch evaluator the planner uses: a rayon pool of `threads` workers, each
//! with its own preallocated workspace.
//!
//! Determinism: the exploration noise of (seed, repetition, update, rollout) comes from its own
//! RNG stream ([`noise_stream`]) and costs are combined in rollout order, so results are
//! bit-identical for any thread count and evaluation order.

pub mod cmaes;
pub mod lbfgs;

use std::sync::Mutex;

use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, StandardNormal};

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};

/// `optimizer.weighting`: how PI^2 turns costs into weights.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Weighting {
    /// `exp(-(J - min J) / temperature)` (the paper's eq. 19, min-shifted).
    #[default]
    Paper,
    /// `exp(-10 (J - min J) / (max J - min J))`.
    PiBb,
}

/// Evaluates a batch of parameter vectors; returns one cost per vector, in order.
pub trait BatchEvaluator: Sync {
    /// Costs of `thetas`, in the same order.
    fn evaluate(&self, thetas: &[Vec<f64>]) -> Vec<f64>;
}

impl<F: Fn(&[Vec<f64>]) -> Vec<f64> + Sync> BatchEvaluator for F {
    fn evaluate(&self, thetas: &[Vec<f64>]) -> Vec<f64> {
        self(thetas)
    }
}

/// A pool of worker threads, each owning a workspace `W`, that evaluates `f(theta, &mut W)` for a
/// batch of thetas in parallel.
pub struct RolloutPool<W, F> {
    pool: rayon::ThreadPool,
    workspaces: Vec<Mutex<W>>,
    f: F,
}

impl<W: Send, F: Fn(&[f64], &mut W) -> f64 + Sync> RolloutPool<W, F> {
    /// A pool of `threads` workers (0: all cores), each with a workspace from `make`.
    pub fn new(threads: usize, make: impl Fn() -> W, f: F) -> Result<Self> {
        let threads = if threads == 0 {
            std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1)
        } else {
            threads
        };
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name(|i| format!("taskseq-rollout-{i}"))
            .build()
            .map_err(|e| Error::Runtime(format!("cannot start {threads} rollout threads: {e}")))?;
        let workspaces = (0..threads).map(|_| Mutex::new(make())).collect();
        Ok(RolloutPool {
            pool,
            workspaces,
            f,
        })
    }

    /// Number of worker threads.
    pub fn threads(&self) -> usize {
        self.workspaces.len()
    }
}

/// Runs independent jobs `f(0), ..., f(n - 1)` concurrently (e.g. the starts of a multi-start
/// optimizer). An implementation may run them in any order on any threads; callers write each
/// job's result into its own slot, so results never depend on the order.
pub trait ParallelJobs: Sync {
    /// Runs `f(i)` for every i in `0..n` and returns when all are done.
    fn run_jobs(&self, n: usize, f: &(dyn Fn(usize) + Sync));
}

/// One job after the other on the calling thread.
pub struct Sequential;

impl ParallelJobs for Sequential {
    fn run_jobs(&self, n: usize, f: &(dyn Fn(usize) + Sync)) {
        (0..n).for_each(f);
    }
}

impl<W: Send, F: Fn(&[f64], &mut W) -> f64 + Sync> ParallelJobs for RolloutPool<W, F> {
    fn run_jobs(&self, n: usize, f: &(dyn Fn(usize) + Sync)) {
        use rayon::prelude::*;
        self.pool
            .install(|| (0..n).into_par_iter().with_max_len(1).for_each(f));
    }
}

impl<W: Send, F: Fn(&[f64], &mut W) -> f64 + Sync> BatchEvaluator for RolloutPool<W, F> {
    fn evaluate(&self, thetas: &[Vec<f64>]) -> Vec<f64> {
        use rayon::prelude::*;
        self.pool.install(|| {
            thetas
                .par_iter()
                .with_max_len(1)
                .map(|theta| {
                    let i = rayon::current_thread_index().unwrap_or(0) % self.workspaces.len();
                    let mut ws = self.workspaces[i].lock().unwrap_or_else(|p| p.into_inner());
                    (self.f)(theta, &mut ws)
                })
                .collect()
        })
    }
}

fn splitmix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = x;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The RNG stream of one (seed, repetition, update, rollout).
pub fn noise_stream(seed: u64, repetition: usize, update: usize, rollout: usize) -> StdRng {
    let mut k = splitmix64(seed);
    for v in [repetition as u64, update as u64, rollout as u64] {
        k = splitmix64(k ^ splitmix64(v.wrapping_add(0x632B_E59B_D9B4_E019)));
    }
    StdRng::seed_from_u64(k)
}

/// Reward weights of PI^2 from costs (docs/METHOD.md 3.7): min-shifted, so finite for any cost scale.
/// Non-finite costs (failed rollouts) get weight 0. Returns None when every cost is non-finite.
pub fn pi2_weights(costs: &[f64], weighting: Weighting, temperature: f64) -> Option<Vec<f64>> {
    let finite: Vec<f64> = costs.iter().copied().filter(|c| c.is_finite()).collect();
    if finite.is_empty() {
        return None;
    }
    let min = finite.iter().copied().fold(f64::INFINITY, f64::min);
    let max = finite.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let raw: Vec<f64> = costs
        .iter()
        .map(|&c| {
            if !c.is_finite() {
                return 0.0;
            }
            match weighting {
                Weighting::Paper => (-(c - min) / temperature).exp(),
                Weighting::PiBb => {
                    if max > min {
                        (-10.0 * (c - min) / (max - min)).exp()
                    } else {
                        1.0
                    }
                }
            }
        })
        .collect();
    let sum: f64 = raw.iter().sum();
    Some(raw.into_iter().map(|w| w / sum).collect())
}

/// PI^2 settings (a subset of the schedule's `optimizer`).
#[derive(Debug, Clone, PartialEq)]
pub struct Pi2Settings {
    /// Updates per repetition.
    pub updates: usize,
    /// Rollouts L per update.
    pub rollouts: usize,
    /// Independent repetitions.
    pub repetitions: usize,
    /// Temperature lambda (paper weighting).
    pub temperature: f64,
    /// Initial exploration variance per entry.
    pub noise_variance: f64,
    /// Weighting rule.
    pub weighting: Weighting,
    /// Variance factor per update.
    pub covariance_decay: f64,
    /// Noise seed.
    pub seed: u64,
    /// Early stop after this many updates without a new best (per repetition).
    pub patience: Option<usize>,
    /// Budget of exploration rollouts per repetition (None: `updates x rollouts`).
    pub max_evaluations: Option<usize>,
}

/// Progress reported after each update.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    /// Repetition index (0-based).
    pub repetition: usize,
    /// Update index (1-based: the number of updates done in this repetition).
    pub update: usize,
    /// Noise-free cost after the update.
    pub cost: f64,
    /// Total work units to run (repetitions x updates; for L-BFGS starts x max_evaluations), for
    /// progress bars.
    pub total: usize,
    /// Work units done so far over every repetition or start (at most `total`), for progress bars.
    pub done: usize,
}

/// What an optimizer found (every method returns this).
#[derive(Debug, Clone, PartialEq)]
pub struct OptimResult {
    /// Noise-free cost per repetition, starting with J(Theta_0) and then after each update run.
    pub history: Vec<Vec<f64>>,
    /// The best Theta seen (Theta_0 included).
    pub best_theta: Vec<f64>,
    /// Its cost.
    pub best_cost: f64,
    /// Repetition it came from (0-based).
    pub best_repetition: usize,
    /// Update it came from (0 = Theta_0).
    pub best_update: usize,
    /// Cost evaluations spent (rollouts, noise-free evaluations included).
    pub evaluations: usize,
    /// Rollouts that failed (non-finite cost).
    pub failed_rollouts: usize,
    /// Updates in which every rollout failed (Theta unchanged).
    pub skipped_updates: usize,
    /// The last Theta of each repetition.
    pub final_thetas: Vec<Vec<f64>>,
    /// Exploration rollouts spent (the budget `max_evaluations` counts these, per repetition;
    /// the noise-free evaluations of the history are not counted).
    pub rollouts: usize,
    /// Per repetition: the exploration rollouts spent in that repetition when each `history`
    /// entry was recorded (0 for Theta_0).
    pub history_rollouts: Vec<Vec<usize>>,
    /// L-BFGS only: the evaluations each start spent in all (its last line search included, which
    /// `history_rollouts` does not see when no step was accepted).
    pub start_evaluations: Vec<usize>,
}

impl OptimResult {
    /// The state before any update: Theta_0 = 0 (dimension `dim`), evaluated once at cost `j0`,
    /// is the best so far; no history yet.
    pub(crate) fn start(dim: usize, j0: f64) -> Self {
        OptimResult {
            history: Vec::new(),
            best_theta: vec![0.0; dim],
            best_cost: j0,
            best_repetition: 0,
            best_update: 0,
            evaluations: 1,
            failed_rollouts: 0,
            skipped_updates: 0,
            final_thetas: Vec::new(),
            rollouts: 0,
            history_rollouts: Vec::new(),
            start_evaluations: Vec::new(),
        }
    }

    /// J(Theta_0), the first entry of every repetition's history.
    pub fn history_initial(&self) -> f64 {
        self.history
            .first()
            .and_then(|h| h.first())
            .copied()
            .unwrap_or(self.best_cost)
    }
}

/// The result of [`pi2`] (the common [`OptimResult`]).
pub type Pi2Result = OptimResult;

/// PI^2 reward-weighted averaging (docs/METHOD.md 3.7, Algorithm 1 corrected): in each update, L
/// perturbations `Theta_i + eps_l` are evaluated (in one batch) and
/// `Theta_{i+1} = Theta_i + sum_l w_l eps_l`. Repetitions restart from Theta_0 = 0.
pub fn pi2(
    dim: usize,
    s: &Pi2Settings,
    eval: &dyn BatchEvaluator,
    progress: &(dyn Fn(Progress) + Sync),
) -> Pi2Result {
    let theta0 = vec![0.0; dim];
    let j0 = eval.evaluate(std::slice::from_ref(&theta0))[0];
    let mut res = Pi2Result::start(dim, j0);
    let total = s.repetitions * s.updates;
    for rep in 0..s.repetitions {
        let mut theta = theta0.clone();
        let mut hist = vec![j0];
        let mut hist_rollouts = vec![0usize];
        let mut spent = 0usize;
        let mut var = s.noise_variance;
        let mut rep_best = j0;
        let mut since_best = 0;
        let mut batch: Vec<Vec<f64>> = Vec::with_capacity(s.rollouts + 1);
        let mut eps: Vec<Vec<f64>> = vec![vec![0.0; dim]; s.rollouts];
        // The noise-free cost of Theta_i is evaluated in the same batch as update i's rollouts
        // (one parallel batch of L + 1 per update); `record` logs it as the result of update i - 1.
        let mut record = |j: f64,
                          theta: &[f64],
                          update: usize,
                          res: &mut Pi2Result,
                          hist: &mut Vec<f64>,
                          hist_rollouts: &mut Vec<usize>,
                          spent: usize|
         -> bool {
            hist.push(j);
            hist_rollouts.push(spent);
            if j < res.best_cost || !res.best_cost.is_finite() && j.is_finite() {
                res.best_cost = j;
                res.best_theta = theta.to_vec();
                res.best_repetition = rep;
                res.best_update = update;
            }
            progress(Progress {
                repetition: rep,
                update,
                cost: j,
                total,
                done: rep * s.updates + update,
            });
            if j < rep_best {
                rep_best = j;
                since_best = 0;
            } else {
                since_best += 1;
            }
            s.patience.is_some_and(|p| since_best >= p)
        };
        let mut stopped = false;
        for update in 0..s.updates {
            if s.max_evaluations.is_some_and(|b| spent + s.rollouts > b) {
                break;
            }
            batch.clear();
            if update > 0 {
                batch.push(theta.clone());
            }
            let sd = var.sqrt();
            for (l, e) in eps.iter_mut().enumerate() {
                let mut rng = noise_stream(s.seed, rep, update, l);
                for v in e.iter_mut() {
                    let z: f64 = StandardNormal.sample(&mut rng);
                    *v = sd * z;
                }
                batch.push(theta.iter().zip(e.iter()).map(|(t, e)| t + e).collect());
            }
            let all = eval.evaluate(&batch);
            res.evaluations += all.len();
            let costs = if update > 0 {
                if record(
                    all[0],
                    &theta,
                    update,
                    &mut res,
                    &mut hist,
                    &mut hist_rollouts,
                    spent,
                ) {
                    stopped = true;
                    break;
                }
                &all[1..]
            } else {
                &all[..]
            };
            res.failed_rollouts += costs.iter().filter(|c| !c.is_finite()).count();
            spent += costs.len();
            res.rollouts += costs.len();
            match pi2_weights(costs, s.weighting, s.temperature) {
                Some(w) => {
                    for (l, e) in eps.iter().enumerate() {
                        if w[l] == 0.0 {
                            continue;
                        }
                        for (t, ev) in theta.iter_mut().zip(e) {
                            *t += w[l] * ev;
                        }
                    }
                }
                None => res.skipped_updates += 1,
            }
            var *= s.covariance_decay;
        }
        if !stopped {
            let j = eval.evaluate(std::slice::from_ref(&theta))[0];
            res.evaluations += 1;
            let done = hist.len();
            record(
                j,
                &theta,
                done,
                &mut res,
                &mut hist,
                &mut hist_rollouts,
                spent,
            );
        }
        res.history.push(hist);
        res.history_rollouts.push(hist_rollouts);
        res.final_thetas.push(theta);
    }
    res
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_are_finite_at_large_cost_scales_and_uniform_for_equal_costs() {
        let w = pi2_weights(&[1e5, 1e5 + 1.0, 2e5], Weighting::Paper, 0.3).unwrap();
        assert!(w.iter().all(|v| v.is_finite()) && (w.iter().sum::<f64>() - 1.0).abs() < 1e-15);
        assert_eq!(w[0], 1.0 / (1.0 + (-1.0f64 / 0.3).exp() + 0.0));
        let u = pi2_weights(&[3.0, 3.0, 3.0], Weighting::PiBb, 0.3).unwrap();
        assert!(u.iter().all(|v| (v - 1.0 / 3.0).abs() < 1e-15));
        let u = pi2_weights(&[3.0, 3.0], Weighting::Paper, 0.3).unwrap();
        assert!(u.iter().all(|v| (v - 0.5).abs() < 1e-15));
        assert!(pi2_weights(&[f64::INFINITY, f64::NAN], Weighting::Paper, 0.3).is_none());
        let f = pi2_weights(&[1.0, f64::INFINITY], Weighting::Paper, 0.3).unwrap();
        assert_eq!(f, vec![1.0, 0.0]);
    }

    #[test]
    fn pi_bb_weights_are_invariant_to_affine_cost_changes() {
        let c = [1.0, 2.5, 7.0, 3.0];
        let a = pi2_weights(&c, Weighting::PiBb, 0.3).unwrap();
        let c2: Vec<f64> = c.iter().map(|v| 4.0 * v - 100.0).collect();
        let b = pi2_weights(&c2, Weighting::PiBb, 0.3).unwrap();
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-12);
        }
    }

    #[test]
    fn pi2_minimizes_a_quadratic() {
        let target = [1.0, -0.5];
        let f = |ts: &[Vec<f64>]| {
            ts.iter()
                .map(|t| (t[0] - target[0]).powi(2) + (t[1] - target[1]).powi(2))
                .collect::<Vec<_>>()
        };
        let mut dist = 0.0;
        for seed in 0..20 {
            let s = Pi2Settings {
                updates: 100,
                rollouts: 5,
                repetitions: 1,
                temperature: 0.3,
                noise_variance: 1e-2,
                weighting: Weighting::PiBb,
                covariance_decay: 1.0,
                seed,
                patience: None,
                max_evaluations: None,
            };
            let r = pi2(2, &s, &f, &|_| {});
            let th = &r.final_thetas[0];
            dist += ((th[0] - target[0]).powi(2) + (th[1] - target[1]).powi(2)).sqrt();
        }
        assert!(dist / 20.0 < 0.08, "mean distance {}", dist / 20.0);
    }

    #[test]
    fn pool_results_do_not_depend_on_the_thread_count() {
        let f = |t: &[f64], ws: &mut Vec<f64>| {
            ws.clear();
            ws.extend_from_slice(t);
            ws.iter().map(|v| v.sin()).sum::<f64>()
        };
        let thetas: Vec<Vec<f64>> = (0..17).map(|i| vec![i as f64 * 0.1, 1.0]).collect();
        let p1 = RolloutPool::new(1, Vec::new, f).unwrap();
        let p3 = RolloutPool::new(3, Vec::new, f).unwrap();
        assert_eq!(p1.evaluate(&thetas), p3.evaluate(&thetas));
        let s = Pi2Settings {
            updates: 5,
            rollouts: 4,
            repetitions: 2,
            temperature: 0.3,
            noise_variance: 0.1,
            weighting: Weighting::Paper,
            covariance_decay: 0.9,
            seed: 9,
            patience: None,
            max_evaluations: None,
        };
        let a = pi2(2, &s, &p1, &|_| {});
        let b = pi2(2, &s, &p3, &|_| {});
        assert_eq!(a, b);
    }
}
