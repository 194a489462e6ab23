//! L-BFGS on a cost with an exact gradient (docs/METHOD.md 6.3, 6.5): two-loop recursion with a
//! memory of 10 pairs and a backtracking Armijo line search. The optimizer sees parameter vectors,
//! costs and gradients only; one evaluation of the cost with its gradient counts as one against
//! the budget.
//!
//! A descent is deterministic, so more than one is only useful from other starts: [`lbfgs`] runs
//! one descent from Theta = 0 and, for `starts` > 1, `starts - 1` more from seeded random points
//! `N(0, start_std² I)`, concurrently on a [`ParallelJobs`] runner. Each start's result depends on
//! its start point only, so the combined result is the same for any thread count and finishing
//! order; the best is the lowest cost, ties going to the lower start index.

use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use rand_distr::{Distribution, StandardNormal};

use crate::optim::{OptimResult, ParallelJobs, Progress, noise_stream};

/// L-BFGS settings.
#[derive(Debug, Clone, PartialEq)]
pub struct LbfgsSettings {
    /// Evaluations (cost + gradient) each start may spend, the one at its start point included.
    pub max_evaluations: usize,
    /// Length of the first step (along the steepest descent), in parameter units.
    pub initial_step: f64,
    /// Number of (s, y) pairs kept.
    pub memory: usize,
    /// Number of descents: one from Theta = 0, the others from random points (at least 1).
    pub starts: usize,
    /// Standard deviation per parameter of the random start points.
    pub start_std: f64,
    /// Seed of the random start points.
    pub seed: u64,
}

/// A cost with its gradient: Theta -> (J, dJ/dTheta); J = +inf marks a failed point.
pub(crate) type CostWithGradient<'a> = dyn Fn(&[f64]) -> (f64, Vec<f64>) + Sync + 'a;

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// The start point of descent `k`: 0 for k = 0, else `N(0, std² I)` from its own random stream.
pub(crate) fn start_point(dim: usize, k: usize, std: f64, seed: u64) -> Vec<f64> {
    if k == 0 {
        return vec![0.0; dim];
    }
    let mut rng = noise_stream(seed ^ 0x5EED_57A2_7B0F_F5E7, k, 0, 0);
    (0..dim)
        .map(|_| {
            let z: f64 = StandardNormal.sample(&mut rng);
            std * z
        })
        .collect()
}

/// Minimizes `f` (returning the cost and its gradient; `+inf` marks a failed point) from
/// `s.starts` start points run as concurrent jobs on `jobs` (see the module docs). The result has
/// one history per start (`history[k]`, `history_rollouts[k]`, `final_thetas[k]`), summed
/// counters, and the best point over all starts (`best_repetition` is its start).
pub fn lbfgs(
    dim: usize,
    s: &LbfgsSettings,
    f: &CostWithGradient<'_>,
    jobs: &dyn ParallelJobs,
    progress: &(dyn Fn(Progress) + Sync),
) -> OptimResult {
    let starts = s.starts.max(1);
    let done = AtomicUsize::new(0);
    let total = starts * s.max_evaluations;
    let slots: Vec<Mutex<Option<OptimResult>>> = (0..starts).map(|_| Mutex::new(None)).collect();
    jobs.run_jobs(starts, &|k| {
        let x0 = start_point(dim, k, s.start_std, s.seed);
        let r = descent(x0, s, f, &|spent, cost| {
            let d = done.fetch_add(spent, Ordering::Relaxed) + spent;
            progress(Progress {
                repetition: k,
                update: spent,
                cost,
                total,
                done: d.min(total),
            });
        });
        *slots[k].lock().unwrap_or_else(|p| p.into_inner()) = Some(r);
    });
    let mut runs = slots
        .into_iter()
        .map(|m| m.into_inner().unwrap_or_else(|p| p.into_inner()));
    let mut res = runs.next().flatten().expect("the first start always runs");
    for (k, r) in runs.enumerate() {
        res.merge(r.expect("every start runs"), k + 1);
    }
    res
}

/// One descent from a given point (a warm start: the executor's re-planning from the current
/// Theta, docs/METHOD.md 11.5), `s.starts` and the start-point settings unused.
pub(crate) fn lbfgs_from(x0: Vec<f64>, s: &LbfgsSettings, f: &CostWithGradient<'_>) -> OptimResult {
    descent(x0, s, f, &|_, _| {})
}

/// One descent from `x0`; `report(new evaluations, cost)` after every accepted iteration.
fn descent(
    x0: Vec<f64>,
    s: &LbfgsSettings,
    f: &CostWithGradient<'_>,
    report: &dyn Fn(usize, f64),
) -> OptimResult {
    let dim = x0.len();
    let mut x = x0;
    let (mut fx, mut g) = f(&x);
    let mut spent = 1usize;
    let mut reported = 0usize;
    let mut res = OptimResult::start(dim, fx);
    res.best_theta.clone_from(&x);
    if !fx.is_finite() {
        res.best_cost = f64::INFINITY;
    }
    res.failed_rollouts = usize::from(!fx.is_finite());
    let mut hist = vec![fx];
    let mut hist_evals = vec![spent];
    let mut mem = Memory::new();
    let mut iteration = 0;
    while fx.is_finite() && spent < s.max_evaluations {
        let gnorm = dot(&g, &g).sqrt();
        if !(gnorm > 0.0) {
            break;
        }
        let mut dir = two_loop(&mem, &g, s.initial_step / gnorm);
        let mut slope = dot(&g, &dir);
        if !(slope < 0.0) {
            // Not a descent direction: restart from steepest descent.
            mem.clear();
            dir = g.iter().map(|v| -v * s.initial_step / gnorm).collect();
            slope = dot(&g, &dir);
        }
        let accepted = line_search(
            &x,
            fx,
            &dir,
            slope,
            f,
            s.max_evaluations,
            &mut spent,
            &mut res,
        );
        let Some((xn, fnew, gn)) = accepted else {
            break;
        };
        remember(&mut mem, s.memory, &x, &xn, &g, &gn);
        let improvement = fx - fnew;
        x = xn;
        fx = fnew;
        g = gn;
        iteration += 1;
        hist.push(fx);
        hist_evals.push(spent);
        if fx < res.best_cost {
            res.best_cost = fx;
            res.best_theta.clone_from(&x);
            res.best_update = iteration;
        }
        report(spent - reported, fx);
        reported = spent;
        if improvement <= 1e-12 * fx.abs().max(1.0) {
            break;
        }
    }
    report(spent - reported, fx);
    res.rollouts = spent;
    res.start_evaluations.push(spent);
    res.history.push(hist);
    res.history_rollouts.push(hist_evals);
    res.final_thetas.push(x);
    res
}

/// Backtracking (halving) from step 1 along `dir` until Armijo's condition with c1 = 1e-4 holds,
/// within the budget; failed trial points are counted. Returns the accepted point, its cost and
/// gradient, or None.
#[allow(clippy::too_many_arguments)]
fn line_search(
    x: &[f64],
    fx: f64,
    dir: &[f64],
    slope: f64,
    f: &CostWithGradient<'_>,
    max_evaluations: usize,
    spent: &mut usize,
    res: &mut OptimResult,
) -> Option<(Vec<f64>, f64, Vec<f64>)> {
    const C1: f64 = 1e-4;
    let mut step = 1.0;
    let mut accepted = None;
    while *spent < max_evaluations {
        let trial: Vec<f64> = x.iter().zip(dir).map(|(a, b)| a + step * b).collect();
        let (ft, gt) = f(&trial);
        *spent += 1;
        res.evaluations += 1;
        if !ft.is_finite() {
            res.failed_rollouts += 1;
        }
        if ft.is_finite() && ft <= fx + C1 * step * slope {
            accepted = Some((trial, ft, gt));
            break;
        }
        step *= 0.5;
    }
    accepted
}

/// The L-BFGS memory: (s, y, 1 / s'y) pairs, oldest first.
type Memory = std::collections::VecDeque<(Vec<f64>, Vec<f64>, f64)>;

/// Adds the pair `s = x_new - x`, `y = g_new - g` to the memory (at most `capacity` pairs) when
/// its curvature `s'y` is safely positive.
fn remember(mem: &mut Memory, capacity: usize, x: &[f64], xn: &[f64], g: &[f64], gn: &[f64]) {
    let sv: Vec<f64> = xn.iter().zip(x).map(|(a, b)| a - b).collect();
    let yv: Vec<f64> = gn.iter().zip(g).map(|(a, b)| a - b).collect();
    let sy = dot(&sv, &yv);
    if sy > 1e-12 * dot(&sv, &sv).sqrt() * dot(&yv, &yv).sqrt() {
        mem.push_back((sv, yv, 1.0 / sy));
        if mem.len() > capacity {
            mem.pop_front();
        }
    }
}

/// The two-loop recursion: the quasi-Newton direction `-H g`, with the initial Hessian scaled by
/// `s'y / y'y` of the newest pair, or by `first_scale` while the memory is empty.
fn two_loop(mem: &Memory, g: &[f64], first_scale: f64) -> Vec<f64> {
    let mut q = g.to_vec();
    let mut alphas = Vec::with_capacity(mem.len());
    for (sv, yv, rho) in mem.iter().rev() {
        let a = rho * dot(sv, &q);
        for (qi, yi) in q.iter_mut().zip(yv) {
            *qi -= a * yi;
        }
        alphas.push(a);
    }
    let gamma = mem.back().map(|(sv, yv, _)| dot(sv, yv) / dot(yv, yv));
    match gamma {
        Some(gm) => q.iter_mut().for_each(|v| *v *= gm),
        None => q.iter_mut().for_each(|v| *v *= first_scale),
    }
    for ((sv, yv, rho), a) in mem.iter().zip(alphas.iter().rev()) {
        let b = rho * dot(yv, &q);
        for (qi, si) in q.iter_mut().zip(sv) {
            *qi += (a - b) * si;
        }
    }
    q.iter().map(|v| -v).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two wells: from 0 the gradient points into the shallow one at x = -1 (f = 0.2); the deep
    /// one at x = 2 (f = -0.4) is found only from another start. The second coordinate is a bowl.
    fn two_wells(x: &[f64]) -> (f64, Vec<f64>) {
        let (a, b) = (x[0], x[1]);
        let w = (a + 1.0) * (a - 2.0);
        let c = w * w / 4.0 - 0.2 * a + b * b;
        let dw = 2.0 * a - 1.0;
        (c, vec![w * dw / 2.0 - 0.2, 2.0 * b])
    }

    fn settings(starts: usize) -> LbfgsSettings {
        LbfgsSettings {
            max_evaluations: 60,
            initial_step: 0.1,
            memory: 10,
            starts,
            start_std: 2.0,
            seed: 7,
        }
    }

    #[test]
    fn more_starts_escape_the_local_minimum_and_every_start_is_reported() {
        let one = lbfgs(
            2,
            &settings(1),
            &two_wells,
            &crate::optim::Sequential,
            &|_| {},
        );
        assert!(
            (one.best_theta[0] + 1.0).abs() < 0.1,
            "{:?}",
            one.best_theta
        );
        let eight = lbfgs(
            2,
            &settings(8),
            &two_wells,
            &crate::optim::Sequential,
            &|_| {},
        );
        assert!(
            (eight.best_theta[0] - 2.0).abs() < 0.1,
            "{:?}",
            eight.best_theta
        );
        assert!(eight.best_cost < one.best_cost - 0.5);
        assert_ne!(eight.best_repetition, 0);
        assert_eq!(eight.history.len(), 8);
        assert_eq!(
            eight.history[0], one.history[0],
            "start 0 is the single start"
        );
        // Budget per start, counters summed.
        for e in &eight.history_rollouts {
            assert!(*e.last().unwrap() <= 60);
        }
        let per_start: usize = eight
            .history_rollouts
            .iter()
            .map(|e| e.last().unwrap())
            .sum();
        assert_eq!(eight.rollouts, per_start);
        assert_eq!(eight.evaluations, per_start);
        // Start k > 0 begins at its seeded random point.
        for k in 1..8 {
            assert_eq!(eight.history[k][0], two_wells(&start_point(2, k, 2.0, 7)).0);
        }
    }

    #[test]
    fn multi_start_results_do_not_depend_on_the_thread_count() {
        let pool2 = crate::optim::RolloutPool::new(2, || (), |_: &[f64], _: &mut ()| 0.0).unwrap();
        let a = lbfgs(
            2,
            &settings(6),
            &two_wells,
            &crate::optim::Sequential,
            &|_| {},
        );
        let b = lbfgs(2, &settings(6), &two_wells, &pool2, &|_| {});
        assert_eq!(a, b);
    }

    #[test]
    fn lbfgs_minimizes_a_rosenbrock_valley_within_its_budget() {
        let f = |x: &[f64]| {
            let (a, b) = (x[0], x[1]);
            let c = (1.0 - a).powi(2) + 100.0 * (b - a * a).powi(2);
            (
                c,
                vec![
                    -2.0 * (1.0 - a) - 400.0 * a * (b - a * a),
                    200.0 * (b - a * a),
                ],
            )
        };
        let s = LbfgsSettings {
            max_evaluations: 200,
            initial_step: 0.1,
            memory: 10,
            starts: 1,
            start_std: 0.0,
            seed: 0,
        };
        let r = lbfgs(2, &s, &f, &crate::optim::Sequential, &|_| {});
        assert!(r.best_cost < 1e-8, "{}", r.best_cost);
        assert!(r.rollouts <= 200);
        assert!(
            r.history[0].windows(2).all(|w| w[1] <= w[0]),
            "accepted iterates never go up"
        );
    }
}
