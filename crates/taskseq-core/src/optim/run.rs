//! The one loop every sampling optimizer runs (dmpbbo's `run_optimization` with its updaters).
//!
//! An [`Updater`] owns a search distribution: it proposes a generation of candidates and updates
//! itself from their costs. [`run`] owns everything else, the same way for PI², PI^BB-CMA and
//! CMA-ES: repetitions restarting from Theta = 0, the per-repetition budget of exploration
//! rollouts, patience, the noise-free cost history of the distribution's mean (evaluated in the
//! same batch as the next generation), the best-so-far, counters, and the failure rule: a failed
//! candidate (non-finite cost) is counted, and a generation in which every candidate failed is
//! skipped ([`Updater::skip`]) instead of updating from nothing.

use std::sync::atomic::{AtomicUsize, Ordering};

use crate::optim::{BatchEvaluator, OptimResult, Progress};

/// A search distribution over parameter vectors, updated from the costs of its samples.
pub trait Updater {
    /// Candidates per generation (what the budget counts).
    fn population(&self) -> usize;
    /// The distribution's mean, whose noise-free cost the history records.
    fn center(&self) -> &[f64];
    /// The candidates of `generation` in repetition `rep`, in candidate order. Their noise must
    /// come from streams keyed by (seed, rep, generation, candidate) so that results do not depend
    /// on the evaluation order.
    fn candidates(&mut self, rep: usize, generation: usize) -> Vec<Vec<f64>>;
    /// Updates the distribution from the costs of the last candidates (at least one is finite;
    /// failed ones are `+inf` and must get weight 0).
    fn update(&mut self, costs: &[f64]);
    /// Called instead of [`Updater::update`] when every candidate of a generation failed.
    fn skip(&mut self) {}
    /// How many covariance eigenvalues the updater clipped so far (reported, never silent).
    fn clipped(&self) -> usize {
        0
    }
}

/// What the loop needs to know, whatever the updater.
#[derive(Debug, Clone, PartialEq)]
pub struct LoopSettings {
    /// Independent repetitions, each from a fresh updater.
    pub repetitions: usize,
    /// Generations (updates) per repetition.
    pub generations: usize,
    /// Exploration rollouts per repetition: a generation that would exceed it is not started.
    pub max_evaluations: Option<usize>,
    /// Stop a repetition after this many recorded costs without a new best of the repetition.
    pub patience: Option<usize>,
}

/// Runs `s.repetitions` repetitions of `make(rep)`'s updater on `eval` (see the module docs).
///
/// The repetitions are independent (each from Theta = 0, its noise from its own streams), so they
/// run side by side on the current rayon pool, each submitting its batches to `eval`; their
/// results are merged in repetition order exactly as one repetition after the other would have
/// recorded them, so the outcome does not depend on the pool or the scheduling. An evaluator
/// that wants its batches [in order](BatchEvaluator::in_order) gets the repetitions one after
/// the other.
pub fn run<U: Updater + Send>(
    dim: usize,
    s: &LoopSettings,
    make: impl Fn(usize) -> U + Sync,
    eval: &dyn BatchEvaluator,
    progress: &(dyn Fn(Progress) + Sync),
) -> OptimResult {
    use rayon::prelude::*;
    let theta0 = vec![0.0; dim];
    let j0 = eval.evaluate(std::slice::from_ref(&theta0))[0];
    let total = s.repetitions * s.generations;
    let done = AtomicUsize::new(0);
    let one = |rep| repetition(rep, make(rep), dim, j0, s, eval, (&done, total), progress);
    let reps: Vec<OptimResult> = if eval.in_order() {
        (0..s.repetitions).map(one).collect()
    } else {
        (0..s.repetitions)
            .into_par_iter()
            .with_max_len(1)
            .map(one)
            .collect()
    };
    let mut res = OptimResult::start(dim, j0);
    for (rep, r) in reps.into_iter().enumerate() {
        res.merge(r, rep);
    }
    res
}

/// One repetition of [`run`], its counters from 0 and its best starting at `j0` (the merge in
/// [`run`] keeps the first strict improvement in repetition order, as a sequential run would).
#[allow(clippy::too_many_arguments)]
fn repetition<U: Updater>(
    rep: usize,
    mut u: U,
    dim: usize,
    j0: f64,
    s: &LoopSettings,
    eval: &dyn BatchEvaluator,
    (done, total): (&AtomicUsize, usize),
    progress: &(dyn Fn(Progress) + Sync),
) -> OptimResult {
    let mut res = OptimResult::start(dim, j0);
    res.evaluations = 0;
    let mut log = RepetitionLog {
        rep,
        hist: vec![j0],
        hist_rollouts: vec![0],
        rep_best: j0,
        since_best: 0,
        done,
    };
    let mut spent = 0usize;
    let mut stopped = false;
    for generation in 0..s.generations {
        if eval.stopped() {
            stopped = true;
            break;
        }
        if s.max_evaluations
            .is_some_and(|b| spent + u.population() > b)
        {
            break;
        }
        let candidates = u.candidates(rep, generation);
        let mut batch: Vec<Vec<f64>> = Vec::with_capacity(candidates.len() + 1);
        if generation > 0 {
            batch.push(u.center().to_vec());
        }
        batch.extend(candidates);
        let all = eval.evaluate(&batch);
        res.evaluations += all.len();
        let costs = if generation > 0 {
            let at = (generation, spent, total);
            if log.record(&mut res, all[0], u.center(), at, s.patience, progress) {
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
        if costs.iter().any(|c| c.is_finite()) {
            u.update(costs);
        } else {
            res.skipped_updates += 1;
            u.skip();
        }
    }
    if !stopped {
        let j = eval.evaluate(&[u.center().to_vec()])[0];
        res.evaluations += 1;
        let at = (log.hist.len(), spent, total);
        log.record(&mut res, j, u.center(), at, s.patience, progress);
    }
    res.history.push(log.hist);
    res.history_rollouts.push(log.hist_rollouts);
    res.final_thetas.push(u.center().to_vec());
    res.clipped_eigenvalues += u.clipped();
    res
}

/// The history of one repetition and its patience counter.
struct RepetitionLog<'a> {
    rep: usize,
    hist: Vec<f64>,
    hist_rollouts: Vec<usize>,
    rep_best: f64,
    since_best: usize,
    /// Updates recorded over every repetition (for progress: repetitions run side by side).
    done: &'a AtomicUsize,
}

impl RepetitionLog<'_> {
    /// Records the noise-free cost `j` of `theta` as the result of update `at.0` (with `at.1`
    /// rollouts spent; `at.2` the total for progress), updates the best-so-far and reports
    /// progress. Returns true when patience says stop.
    fn record(
        &mut self,
        res: &mut OptimResult,
        j: f64,
        theta: &[f64],
        (update, spent, total): (usize, usize, usize),
        patience: Option<usize>,
        progress: &(dyn Fn(Progress) + Sync),
    ) -> bool {
        self.hist.push(j);
        self.hist_rollouts.push(spent);
        if j < res.best_cost || !res.best_cost.is_finite() && j.is_finite() {
            res.best_cost = j;
            res.best_theta = theta.to_vec();
            res.best_repetition = self.rep;
            res.best_update = update;
        }
        progress(Progress {
            repetition: self.rep,
            update,
            cost: j,
            total,
            done: (self.done.fetch_add(1, Ordering::Relaxed) + 1).min(total),
        });
        if j < self.rep_best {
            self.rep_best = j;
            self.since_best = 0;
        } else {
            self.since_best += 1;
        }
        patience.is_some_and(|p| self.since_best >= p)
    }
}
