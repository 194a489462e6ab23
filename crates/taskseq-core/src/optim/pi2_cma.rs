//! PI^BB with covariance adaptation ("pi2-cma", docs/METHOD.md 6): PI²'s probability-weighted
//! averaging of the candidates, whose weighted scatter also updates the sampling covariance
//! (eigenvalues clipped to a band). Like [`crate::optim::pi2()`] and
//! [`crate::optim::cmaes::cmaes`] it sees parameter vectors and costs only and gives bit-identical
//! results for any thread count.

use nalgebra::{DMatrix, DVector, SymmetricEigen};

use crate::optim::Weighting;
use crate::optim::cmaes::{BlackBoxSettings, gaussian};
use crate::optim::run::{Updater, run};
use crate::optim::{BatchEvaluator, OptimResult, Progress, pi2_weights};

/// The PI^BB-CMA distribution: mean and full covariance with its symmetric square root.
struct Pi2Cma {
    theta: DVector<f64>,
    sigma: DMatrix<f64>,
    chol: DMatrix<f64>,
    v0: f64,
    l: usize,
    seed: u64,
    eps: Vec<DVector<f64>>,
    clipped: usize,
}

impl Updater for Pi2Cma {
    fn population(&self) -> usize {
        self.l
    }

    fn center(&self) -> &[f64] {
        self.theta.as_slice()
    }

    fn candidates(&mut self, rep: usize, generation: usize) -> Vec<Vec<f64>> {
        let dim = self.theta.len();
        self.eps = (0..self.l)
            .map(|k| &self.chol * gaussian(self.seed, rep, generation, k, dim))
            .collect();
        self.eps
            .iter()
            .map(|y| (&self.theta + y * 1.0).as_slice().to_vec())
            .collect()
    }

    fn update(&mut self, costs: &[f64]) {
        const ETA: f64 = 0.5;
        let Some(w) = pi2_weights(costs, Weighting::PiBb, 1.0) else {
            return;
        };
        let dim = self.theta.len();
        let v0 = self.v0;
        let mut cov = DMatrix::zeros(dim, dim);
        for (k, e) in self.eps.iter().enumerate() {
            if w[k] > 0.0 {
                self.theta.axpy(w[k], e, 1.0);
                cov.ger(w[k], e, e, 1.0);
            }
        }
        self.sigma = &self.sigma * (1.0 - ETA) + cov * ETA;
        let eig = SymmetricEigen::new((&self.sigma + self.sigma.transpose()) * 0.5);
        self.clipped += eig
            .eigenvalues
            .iter()
            .filter(|&&v| !(v >= 1e-3 * v0 && v <= 10.0 * v0))
            .count();
        let clipped = eig.eigenvalues.map(|v| v.clamp(1e-3 * v0, 10.0 * v0));
        self.sigma =
            &eig.eigenvectors * DMatrix::from_diagonal(&clipped) * eig.eigenvectors.transpose();
        // A symmetric square root serves as the sampling factor (Sigma = R R').
        self.chol = &eig.eigenvectors
            * DMatrix::from_diagonal(&clipped.map(f64::sqrt))
            * eig.eigenvectors.transpose();
    }

    fn clipped(&self) -> usize {
        self.clipped
    }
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
    let v0 = s.initial_variance;
    let make = |_rep| Pi2Cma {
        theta: DVector::zeros(dim),
        sigma: DMatrix::<f64>::identity(dim, dim) * v0,
        chol: DMatrix::<f64>::identity(dim, dim) * v0.sqrt(),
        v0,
        l: s.population.max(1),
        seed: s.seed,
        eps: Vec::new(),
        clipped: 0,
    };
    run(dim, &s.looped(), make, eval, progress)
}
