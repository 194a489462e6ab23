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
//!
//! ```
//! use taskseq_core::optim::lbfgs::{LbfgsSettings, lbfgs};
//! use taskseq_core::optim::{Pi2Settings, Sequential, Weighting, pi2};
//!
//! // A quadratic bowl around (1, -0.5), as a batch evaluator and as a cost with its gradient.
//! let bowl = |t: &[f64]| (t[0] - 1.0).powi(2) + (t[1] + 0.5).powi(2);
//! let batch = |ts: &[Vec<f64>]| ts.iter().map(|t| bowl(t)).collect::<Vec<f64>>();
//! let s = Pi2Settings { updates: 50, rollouts: 5, repetitions: 1, temperature: 0.3, noise_variance: 1e-2,
//!     weighting: Weighting::PiBb, covariance_decay: 1.0, seed: 0, patience: None, max_evaluations: None };
//! let r = pi2(2, &s, &batch, &|_| {});
//! assert!(r.best_cost < bowl(&[0.0, 0.0]));
//! let with_gradient = |t: &[f64]| (bowl(t), vec![2.0 * (t[0] - 1.0), 2.0 * (t[1] + 0.5)]);
//! let ls = LbfgsSettings { max_evaluations: 20, initial_step: 0.1, memory: 10, starts: 2, start_std: 0.1, seed: 0 };
//! let r = lbfgs(2, &ls, &with_gradient, &Sequential, &|_| {});
//! assert!(r.best_cost < 1e-12 && r.history.len() == 2);
//! ```

pub mod asktell;
pub mod cmaes;
pub mod lbfgs;
pub mod pi2;
pub mod pi2_cma;
pub mod pool;
pub mod run;
pub mod weights;

pub use pi2::{Pi2Settings, pi2};
pub use pool::{BatchEvaluator, ParallelJobs, RolloutPool, Sequential, thread_count};
pub use weights::pi2_weights;

use rand::SeedableRng;
use rand::rngs::StdRng;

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
    /// Covariance eigenvalues the sampling methods clipped (CMA-ES's floor, PI^BB-CMA's band).
    pub clipped_eigenvalues: usize,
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
            clipped_eigenvalues: 0,
        }
    }

    /// Appends the result of a later repetition (or start) `rep`, as recording it after this
    /// one's would have: its histories and counters add up, and its best replaces the best so
    /// far only when strictly lower (or the first finite one), so the earliest of equal bests
    /// stays.
    pub(crate) fn merge(&mut self, r: OptimResult, rep: usize) {
        if r.best_cost < self.best_cost || !self.best_cost.is_finite() && r.best_cost.is_finite() {
            self.best_cost = r.best_cost;
            self.best_theta = r.best_theta;
            self.best_repetition = rep;
            self.best_update = r.best_update;
        }
        self.evaluations += r.evaluations;
        self.rollouts += r.rollouts;
        self.failed_rollouts += r.failed_rollouts;
        self.skipped_updates += r.skipped_updates;
        self.history.extend(r.history);
        self.history_rollouts.extend(r.history_rollouts);
        self.start_evaluations.extend(r.start_evaluations);
        self.clipped_eigenvalues += r.clipped_eigenvalues;
        self.final_thetas.extend(r.final_thetas);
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
