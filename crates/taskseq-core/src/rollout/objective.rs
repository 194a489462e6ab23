//! The objective the optimizers minimize: `Theta -> J_KL(Theta) + J_lim(Theta)` by one IK rollout
//! observed by the cost (docs/METHOD.md 3.4-3.6, 6.1). Its exact gradient is in
//! [`crate::rollout::gradient`].

use crate::rollout::cost::CostTerms;
use crate::rollout::ik::{IkProblem, IkWorkspace, RolloutSummary, StepGeometry, StepObserver};
use crate::rollout::limits::LimitPenalty;

/// Observer that sums D_n (and the limit term) over a rollout and aborts when the tracking
/// error exceeds the tolerance.
pub(crate) struct KlAccumulator<'a> {
    terms: &'a CostTerms,
    scratch: &'a mut [f64],
    tolerance: f64,
    limits: Option<&'a LimitPenalty>,
    /// Running sum of D_n.
    pub total: f64,
    /// Running sum of the limit term.
    pub penalty: f64,
    /// Steps whose null-space quadratic term was clamped to 0 (see [`CostTerms::step_cost_counted`]).
    pub clamped: usize,
}

impl StepObserver for KlAccumulator<'_> {
    fn step(&mut self, n: usize, q: &[f64], geo: &StepGeometry) -> bool {
        let c = self
            .terms
            .step_cost_counted(n, q, geo, self.scratch, &mut self.clamped);
        self.total += c;
        if let Some(l) = self.limits {
            self.penalty += l.of(q);
        }
        c.is_finite()
    }
    fn tracking(&mut self, _n: usize, error: f64) -> bool {
        error <= self.tolerance
    }
}

/// Per-thread workspace of a cost evaluation: the IK workspace plus the cost's scratch.
#[derive(Debug, Clone)]
pub struct RolloutWorkspace {
    /// IK scratch.
    pub ik: IkWorkspace,
    scratch: Vec<f64>,
}

/// The objective: an IK problem and its cost terms. `evaluate` is `Theta -> J_KL(Theta)`.
#[derive(Debug, Clone)]
pub struct Objective {
    pub(crate) problem: IkProblem,
    pub(crate) terms: CostTerms,
    pub(crate) tolerance: f64,
    pub(crate) limits: Option<LimitPenalty>,
}

impl Objective {
    /// The objective of `problem` with the cost `terms` (same d and grid), a tracking `tolerance`
    /// in metres beyond which a rollout fails, and an optional joint-limit term.
    pub fn new(
        problem: IkProblem,
        terms: CostTerms,
        tolerance: f64,
        limits: Option<LimitPenalty>,
    ) -> crate::error::Result<Objective> {
        use crate::error::Error;
        if terms.d != problem.dof() || terms.n_steps() != problem.n_steps() {
            return Err(Error::invalid(
                "terms",
                format!(
                    "cost terms for d = {} on {} grid points do not fit a problem with d = {} on {}",
                    terms.d,
                    terms.n_steps(),
                    problem.dof(),
                    problem.n_steps()
                ),
            ));
        }
        if !(tolerance > 0.0) {
            return Err(Error::invalid(
                "tolerance",
                format!("must be > 0, got {tolerance}"),
            ));
        }
        Ok(Objective {
            problem,
            terms,
            tolerance,
            limits,
        })
    }

    /// The rollout problem.
    pub fn problem(&self) -> &IkProblem {
        &self.problem
    }

    /// Number of parameters (O x d).
    pub fn n_params(&self) -> usize {
        self.problem.n_params()
    }
}

/// The result of one cost evaluation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Evaluation {
    /// The optimized objective J_KL + limit term, or +inf for a failed rollout.
    pub cost: f64,
    /// J_KL alone.
    pub kl: f64,
    /// The limit term alone (0 when limits are ignored).
    pub penalty: f64,
    /// The rollout's summary.
    pub rollout: RolloutSummary,
    /// Steps whose null-space quadratic term was clamped to 0.
    pub clamped_steps: usize,
}

impl Objective {
    /// A workspace for [`Objective::evaluate`].
    pub fn workspace(&self) -> RolloutWorkspace {
        RolloutWorkspace {
            ik: self.problem.workspace(),
            scratch: vec![0.0; 3 * self.problem.dof()],
        }
    }

    /// The objective J_KL(Theta) (+ the limit term); +inf when the rollout fails (tracking error
    /// above the tolerance or a non-finite value).
    ///
    /// # Panics
    ///
    /// When `theta` is shorter than the problem's parameter count or `ws` is another objective's workspace.
    pub fn evaluate(&self, theta: &[f64], ws: &mut RolloutWorkspace) -> Evaluation {
        let mut acc = KlAccumulator {
            terms: &self.terms,
            scratch: &mut ws.scratch,
            tolerance: self.tolerance,
            limits: self.limits.as_ref(),
            total: 0.0,
            penalty: 0.0,
            clamped: 0,
        };
        let summary = self.problem.rollout(theta, &mut ws.ik, &mut acc);
        let cost = if summary.completed && acc.total.is_finite() {
            acc.total + acc.penalty
        } else {
            f64::INFINITY
        };
        Evaluation {
            cost,
            kl: acc.total,
            penalty: acc.penalty,
            rollout: summary,
            clamped_steps: acc.clamped,
        }
    }
}
