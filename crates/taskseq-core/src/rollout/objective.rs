//! The objective the optimizers minimize: `Theta -> J_KL(Theta) + J_lim(Theta)` by one IK rollout
//! observed by the cost (docs/METHOD.md 3.4-3.6, 6.1). Its exact gradient is in
//! [`crate::rollout::gradient`].

use crate::rollout::cost::{CostTerms, Regularization};
use crate::rollout::ik::{
    Geometry, IkProblem, IkWorkspace, RolloutSummary, StepGeometry, StepObserver,
};
use crate::rollout::limits::LimitPenalty;
use crate::rollout::space::{Dim, TaskSpace};

/// Observer that sums D_n (and the limit term) over a rollout and aborts when the tracking
/// error (or, for pose problems, the orientation error) exceeds its tolerance.
pub(crate) struct KlAccumulator<'a, const M: usize> {
    terms: &'a CostTerms<M>,
    scratch: &'a mut [f64],
    tolerance: f64,
    orientation_tolerance: f64,
    limits: Option<&'a LimitPenalty>,
    /// Running sum of D_n.
    pub total: f64,
    /// Running sum of the limit term.
    pub penalty: f64,
    /// Steps whose null-space quadratic term was clamped to 0 (see [`CostTerms::step_cost_counted`]).
    pub clamped: usize,
}

impl<const M: usize> StepObserver<M> for KlAccumulator<'_, M>
where
    Dim<M>: TaskSpace<M>,
{
    fn step(&mut self, n: usize, q: &[f64], geo: &StepGeometry<M>) -> bool {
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
    fn orientation_tracking(&mut self, _n: usize, angle: f64) -> bool {
        angle <= self.orientation_tolerance
    }
}

/// The cost terms of an objective, in its problem's task space.
#[derive(Debug, Clone)]
pub(crate) enum Terms {
    /// Position tasks (M = 3).
    Position(CostTerms<3>),
    /// Pose tasks (M = 6).
    Pose(CostTerms<6>),
}

impl Terms {
    fn shape(&self) -> (usize, usize, usize) {
        match self {
            Terms::Position(t) => (3, t.d, t.n_steps()),
            Terms::Pose(t) => (6, t.d, t.n_steps()),
        }
    }
    pub(crate) fn regularization(&self) -> Regularization {
        match self {
            Terms::Position(t) => t.regularization,
            Terms::Pose(t) => t.regularization,
        }
    }
}

/// Per-thread workspace of a cost evaluation: the IK workspace plus the cost's scratch.
#[derive(Debug, Clone)]
pub struct RolloutWorkspace {
    /// IK scratch.
    pub(crate) ik: IkWorkspace,
    scratch: Vec<f64>,
}

/// The objective: an IK problem and its cost terms. `evaluate` is `Theta -> J_KL(Theta)`.
#[derive(Debug, Clone)]
pub struct Objective {
    pub(crate) problem: IkProblem,
    pub(crate) terms: Terms,
    pub(crate) tolerance: f64,
    pub(crate) orientation_tolerance: f64,
    pub(crate) limits: Option<LimitPenalty>,
}

impl Objective {
    /// The objective of a position `problem` with the cost `terms` (same d and grid), a tracking
    /// `tolerance` in metres beyond which a rollout fails, and an optional joint-limit term.
    pub(crate) fn new(
        problem: IkProblem,
        terms: CostTerms,
        tolerance: f64,
        limits: Option<LimitPenalty>,
    ) -> crate::error::Result<Objective> {
        Objective::checked(
            problem,
            Terms::Position(terms),
            tolerance,
            f64::INFINITY,
            limits,
        )
    }

    /// The objective of a pose `problem` ([`IkProblem::with_orientation`]) with 6-D cost `terms`,
    /// a tracking `tolerance` in metres and an `orientation_tolerance` in radians beyond which a
    /// rollout fails, and an optional joint-limit term.
    pub(crate) fn new_pose(
        problem: IkProblem,
        terms: CostTerms<6>,
        tolerance: f64,
        orientation_tolerance: f64,
        limits: Option<LimitPenalty>,
    ) -> crate::error::Result<Objective> {
        Objective::checked(
            problem,
            Terms::Pose(terms),
            tolerance,
            orientation_tolerance,
            limits,
        )
    }

    fn checked(
        problem: IkProblem,
        terms: Terms,
        tolerance: f64,
        orientation_tolerance: f64,
        limits: Option<LimitPenalty>,
    ) -> crate::error::Result<Objective> {
        use crate::error::Error;
        let (m, d, n) = terms.shape();
        if d != problem.dof() || n != problem.n_steps() || m != problem.task_dim() {
            return Err(Error::invalid(
                "terms",
                format!(
                    "cost terms for M = {m}, d = {d} on {n} grid points do not fit a problem with M = {}, d = {} on {}",
                    problem.task_dim(),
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
        if !(orientation_tolerance > 0.0) {
            return Err(Error::invalid(
                "orientation_tolerance",
                format!("must be > 0, got {orientation_tolerance}"),
            ));
        }
        Ok(Objective {
            problem,
            terms,
            tolerance,
            orientation_tolerance,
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
            scratch: vec![0.0; self.problem.task_dim() * self.problem.dof()],
        }
    }

    /// The objective J_KL(Theta) (+ the limit term); +inf when the rollout fails (tracking error
    /// above the tolerance, for pose problems an orientation error above its tolerance, or a
    /// non-finite value).
    ///
    /// # Panics
    ///
    /// When `theta` is shorter than the problem's parameter count or `ws` is another objective's workspace.
    pub fn evaluate(&self, theta: &[f64], ws: &mut RolloutWorkspace) -> Evaluation {
        match &self.terms {
            Terms::Position(t) => {
                self.observed(t, ws, |p, ws, acc| p.rollout_in::<3, _>(theta, ws, acc))
            }
            Terms::Pose(t) => {
                self.observed(t, ws, |p, ws, acc| p.rollout_in::<6, _>(theta, ws, acc))
            }
        }
    }

    /// The objective of a given trajectory `q` (N x d, row-major, on the problem's grid; q_0
    /// first): J_KL with each D_n taken at q_n under the geometry of J(q_{n-1}), plus the limit
    /// term, or +inf when a posture leaves the tracking (or orientation) tolerance or a value is
    /// not finite. For the trajectory of a rollout of Theta it is [`Objective::evaluate`]'s cost
    /// of Theta, bit for bit (the same operations in the same order; docs/METHOD.md 11.7).
    ///
    /// # Panics
    ///
    /// When `q` is not N x d or `ws` is another objective's workspace.
    pub fn evaluate_path(&self, q: &[f64], ws: &mut RolloutWorkspace) -> Evaluation {
        match &self.terms {
            Terms::Position(t) => {
                self.observed(t, ws, |p, ws, acc| p.replay_in::<3, _>(q, ws, acc))
            }
            Terms::Pose(t) => self.observed(t, ws, |p, ws, acc| p.replay_in::<6, _>(q, ws, acc)),
        }
    }

    /// Runs `feed` (a rollout or a replay of the problem) with the cost observer.
    #[inline(always)]
    fn observed<const M: usize>(
        &self,
        terms: &CostTerms<M>,
        ws: &mut RolloutWorkspace,
        feed: impl FnOnce(&IkProblem, &mut IkWorkspace, &mut KlAccumulator<'_, M>) -> RolloutSummary,
    ) -> Evaluation
    where
        Dim<M>: TaskSpace<M> + Geometry<M>,
    {
        let mut acc = KlAccumulator {
            terms,
            scratch: &mut ws.scratch,
            tolerance: self.tolerance,
            orientation_tolerance: self.orientation_tolerance,
            limits: self.limits.as_ref(),
            total: 0.0,
            penalty: 0.0,
            clamped: 0,
        };
        let summary = feed(&self.problem, &mut ws.ik, &mut acc);
        Self::evaluation(summary, &acc)
    }

    /// The evaluation of a finished rollout or replay.
    fn evaluation<const M: usize>(
        summary: RolloutSummary,
        acc: &KlAccumulator<'_, M>,
    ) -> Evaluation {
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
