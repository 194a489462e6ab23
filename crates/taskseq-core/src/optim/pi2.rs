//! PI², the paper's reward-weighted averaging (docs/METHOD.md 3.7, Algorithm 1 corrected), as an
//! [`Updater`] of the common loop [`crate::optim::run::run`].

use rand_distr::{Distribution, StandardNormal};

use crate::optim::run::{LoopSettings, Updater, run};
use crate::optim::weights::pi2_weights;
use crate::optim::{BatchEvaluator, OptimResult, Progress, Weighting, noise_stream};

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

/// The PI² distribution: mean Theta_i and isotropic exploration variance.
struct Pi2 {
    theta: Vec<f64>,
    var: f64,
    eps: Vec<Vec<f64>>,
    rollouts: usize,
    weighting: Weighting,
    temperature: f64,
    decay: f64,
    seed: u64,
}

impl Updater for Pi2 {
    fn population(&self) -> usize {
        self.rollouts
    }

    fn center(&self) -> &[f64] {
        &self.theta
    }

    fn candidates(&mut self, rep: usize, update: usize) -> Vec<Vec<f64>> {
        let sd = self.var.sqrt();
        let mut out = Vec::with_capacity(self.rollouts);
        for (l, e) in self.eps.iter_mut().enumerate() {
            let mut rng = noise_stream(self.seed, rep, update, l);
            for v in e.iter_mut() {
                let z: f64 = StandardNormal.sample(&mut rng);
                *v = sd * z;
            }
            out.push(
                self.theta
                    .iter()
                    .zip(e.iter())
                    .map(|(t, e)| t + e)
                    .collect(),
            );
        }
        out
    }

    fn update(&mut self, costs: &[f64]) {
        if let Some(w) = pi2_weights(costs, self.weighting, self.temperature) {
            for (l, e) in self.eps.iter().enumerate() {
                if w[l] == 0.0 {
                    continue;
                }
                for (t, ev) in self.theta.iter_mut().zip(e) {
                    *t += w[l] * ev;
                }
            }
        }
        self.var *= self.decay;
    }

    fn skip(&mut self) {
        self.var *= self.decay;
    }
}

/// PI^2 reward-weighted averaging (docs/METHOD.md 3.7, Algorithm 1 corrected): in each update, L
/// perturbations `Theta_i + eps_l` are evaluated (in one batch) and
/// `Theta_{i+1} = Theta_i + sum_l w_l eps_l`. Repetitions restart from Theta_0 = 0.
pub fn pi2(
    dim: usize,
    s: &Pi2Settings,
    eval: &dyn BatchEvaluator,
    progress: &(dyn Fn(Progress) + Sync),
) -> OptimResult {
    let looped = LoopSettings {
        repetitions: s.repetitions,
        generations: s.updates,
        max_evaluations: s.max_evaluations,
        patience: s.patience,
    };
    let make = |_rep| Pi2 {
        theta: vec![0.0; dim],
        var: s.noise_variance,
        eps: vec![vec![0.0; dim]; s.rollouts],
        rollouts: s.rollouts,
        weighting: s.weighting,
        temperature: s.temperature,
        decay: s.covariance_decay,
        seed: s.seed,
    };
    run(dim, &looped, make, eval, progress)
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
