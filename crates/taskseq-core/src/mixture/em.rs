//! The one EM loop of the four mixture models ([`Gmm`](super::gmm::Gmm),
//! [`TpGmm`](super::gmm::tp::TpGmm), [`PoseGmm`](super::pose::PoseGmm),
//! [`TpPoseGmm`](super::pose::tp::TpPoseGmm)), after scikit-learn's `BaseMixture.fit_predict`:
//! `n_init` initializations, each iterated at most `max_iter` times and stopped when the mean
//! log-likelihood changes by less than `tol`; the one with the highest final lower bound is kept
//! (the first on a tie). Each model supplies its initialization, E-step and M-step ([`EmSteps`]);
//! the loop owns the bookkeeping every model reports ([`EmReport`]), the non-finite check and
//! cancellation (checked before every E-step and after it, since a cancelled E-step may stop
//! early and leave partial responsibilities).

use rand::SeedableRng;
use rand::rngs::StdRng;
use serde::{Deserialize, Serialize};

use crate::cancel::CancelToken;
use crate::error::{Error, NumericalKind, Result};

/// What EM did for the kept initialization.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct EmReport {
    /// Whether the lower bound changed by less than `tol` before `max_iter`.
    pub(crate) converged: bool,
    /// Iterations run.
    pub(crate) n_iter: usize,
    /// Mean log-likelihood at the last E-step (`-inf` for a model that was not fitted).
    pub(crate) lower_bound: f64,
    /// The lower bound at every iteration.
    #[serde(default)]
    pub(crate) lower_bound_history: Vec<f64>,
}

impl EmReport {
    /// The report of a model built from given parameters: not converged, no iteration.
    pub(crate) fn unfitted() -> Self {
        EmReport {
            converged: false,
            n_iter: 0,
            lower_bound: f64::NEG_INFINITY,
            lower_bound_history: Vec::new(),
        }
    }
}

/// What the loop reads of a model's settings (the models' `GmmConfig` implements it).
pub(crate) trait LoopSettings {
    /// Iterations per initialization.
    fn max_iter(&self) -> usize;
    /// Convergence threshold on the change of the lower bound.
    fn tol(&self) -> f64;
    /// Seed of the one generator the initializations draw from.
    fn seed(&self) -> u64;
    /// Raised by the caller to stop the fit.
    fn cancel(&self) -> &CancelToken;
}

/// One model's EM iteration: the E-step and M-step on its own data and workspaces, with the
/// model's settings `C`.
pub(crate) trait EmSteps<C> {
    /// Responsibilities from the current parameters; returns the mean log-likelihood. May
    /// return early once the settings' cancel token is raised (the loop checks it right after).
    fn e_step(&mut self, config: &C) -> f64;
    /// New parameters from the last E-step's responsibilities; `iter` (from 1) is for errors.
    fn m_step(&mut self, config: &C, iter: usize) -> Result<()>;
}

/// Iterates `steps` from its current parameters as `config` says. `what` names the model in the
/// non-finite error ("EM", "pose EM", ...).
pub(crate) fn iterate<C: LoopSettings>(
    steps: &mut impl EmSteps<C>,
    config: &C,
    what: &str,
) -> Result<EmReport> {
    let mut report = EmReport::unfitted();
    let mut prev = f64::NEG_INFINITY;
    for iter in 1..=config.max_iter() {
        config.cancel().check()?;
        let lower_bound = steps.e_step(config);
        config.cancel().check()?;
        if !lower_bound.is_finite() {
            return Err(Error::Numerical {
                kind: NumericalKind::NonFiniteLowerBound,
                index: iter,
                message: format!(
                    "{what} produced a non-finite log-likelihood at iteration {iter}; the data may be degenerate (raise reg_covar)"
                ),
            });
        }
        steps.m_step(config, iter)?;
        report.lower_bound_history.push(lower_bound);
        report.n_iter = iter;
        report.lower_bound = lower_bound;
        if (lower_bound - prev).abs() < config.tol() {
            report.converged = true;
            break;
        }
        prev = lower_bound;
    }
    Ok(report)
}

/// `n_init` runs from `start` (an initialization drawn with the one seeded generator), each
/// through `run`; keeps the run with the highest lower bound (the first on a tie).
pub(crate) fn best_of<M>(
    n_init: usize,
    config: &impl LoopSettings,
    mut start: impl FnMut(&mut StdRng) -> Result<M>,
    mut run: impl FnMut(&mut M) -> Result<EmReport>,
) -> Result<(M, EmReport)> {
    let mut rng = StdRng::seed_from_u64(config.seed());
    let mut best: Option<(M, EmReport)> = None;
    for _ in 0..n_init.max(1) {
        let mut model = start(&mut rng)?;
        let report = run(&mut model)?;
        if best
            .as_ref()
            .is_none_or(|(_, b)| report.lower_bound > b.lower_bound)
        {
            best = Some((model, report));
        }
    }
    Ok(best.expect("at least one initialization"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mixture::gmm::GmmConfig;
    use rand::RngExt;

    /// A model whose lower bound follows a given sequence (then repeats its last value).
    struct Scripted {
        bounds: Vec<f64>,
        at: usize,
        m_steps: usize,
    }

    impl EmSteps<GmmConfig> for Scripted {
        fn e_step(&mut self, _config: &GmmConfig) -> f64 {
            let v = self.bounds[self.at.min(self.bounds.len() - 1)];
            self.at += 1;
            v
        }
        fn m_step(&mut self, _config: &GmmConfig, _iter: usize) -> Result<()> {
            self.m_steps += 1;
            Ok(())
        }
    }

    fn scripted(bounds: &[f64]) -> Scripted {
        Scripted {
            bounds: bounds.to_vec(),
            at: 0,
            m_steps: 0,
        }
    }

    #[test]
    fn stops_on_the_tolerance_and_keeps_every_bound() {
        let config = GmmConfig {
            tol: 0.1,
            ..Default::default()
        };
        let mut s = scripted(&[-5.0, -2.0, -1.0, -0.95, -0.9]);
        let r = iterate(&mut s, &config, "EM").unwrap();
        assert!(r.converged);
        assert_eq!(r.n_iter, 4);
        assert_eq!(r.lower_bound, -0.95);
        assert_eq!(r.lower_bound_history, vec![-5.0, -2.0, -1.0, -0.95]);
        assert_eq!(
            s.m_steps, 4,
            "the last E-step's responsibilities are used by an M-step"
        );
    }

    #[test]
    fn runs_max_iter_without_converging() {
        let config = GmmConfig {
            tol: 0.0,
            max_iter: 3,
            ..Default::default()
        };
        let r = iterate(&mut scripted(&[-3.0, -2.0, -2.0]), &config, "EM").unwrap();
        assert!(!r.converged, "a change of 0 is not below tol = 0");
        assert_eq!((r.n_iter, r.lower_bound_history.len()), (3, 3));
    }

    #[test]
    fn a_non_finite_bound_is_an_error_naming_the_model_and_iteration() {
        let err = iterate(
            &mut scripted(&[-1.0, f64::NAN]),
            &GmmConfig::default(),
            "pose EM",
        )
        .unwrap_err();
        assert!(err.is_bad_input());
        assert!(
            matches!(
                err,
                Error::Numerical {
                    kind: NumericalKind::NonFiniteLowerBound,
                    index: 2,
                    ..
                }
            ),
            "{err:?}"
        );
        let e = err.to_string();
        assert!(
            e.contains("pose EM produced a non-finite log-likelihood at iteration 2"),
            "{e}"
        );
    }

    #[test]
    fn a_raised_token_stops_before_the_next_e_step() {
        let config = GmmConfig::default();
        config.cancel.cancel();
        let mut s = scripted(&[-1.0]);
        assert!(matches!(
            iterate(&mut s, &config, "EM"),
            Err(Error::Cancelled)
        ));
        assert_eq!(s.at, 0);
    }

    #[test]
    fn best_of_keeps_the_highest_bound_and_the_first_on_a_tie() {
        let config = GmmConfig {
            seed: 7,
            ..Default::default()
        };
        // Run i ends at finals[i]; the model is its index and the first draw of the one generator.
        let finals = [-3.0, -1.0, -2.0, -1.0];
        let mut i = 0;
        let (model, report) = best_of(
            finals.len(),
            &config,
            |rng| {
                i += 1;
                Ok((i - 1, rng.random::<u64>()))
            },
            |m| iterate(&mut scripted(&[finals[m.0]]), &config, "EM"),
        )
        .unwrap();
        assert_eq!(model.0, 1);
        assert_eq!(report.lower_bound, -1.0);
        // The draws come from one generator seeded once: run 1 sees the second draw.
        let mut rng = StdRng::seed_from_u64(7);
        let _ = rng.random::<u64>();
        assert_eq!(model.1, rng.random::<u64>());
    }
}
