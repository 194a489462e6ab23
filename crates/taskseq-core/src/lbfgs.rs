//! L-BFGS on a cost with an exact gradient (docs/METHOD.md section 6): two-loop recursion with a
//! memory of 10 pairs and a backtracking Armijo line search. The optimizer sees parameter vectors,
//! costs and gradients only; one evaluation of the cost with its gradient counts as one against
//! the budget. It is deterministic (no sampling), so it runs once whatever `repetitions` says.

use crate::optim::{OptimResult, Progress};

/// L-BFGS settings.
#[derive(Debug, Clone, PartialEq)]
pub struct LbfgsSettings {
    /// Evaluations (cost + gradient) it may spend, the one at Theta = 0 included.
    pub max_evaluations: usize,
    /// Length of the first step (along the steepest descent), in parameter units.
    pub initial_step: f64,
    /// Number of (s, y) pairs kept.
    pub memory: usize,
}

/// A cost with its gradient: Theta -> (J, dJ/dTheta); J = +inf marks a failed point.
pub type CostWithGradient<'a> = dyn Fn(&[f64]) -> (f64, Vec<f64>) + Sync + 'a;

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Minimizes `f` (returning the cost and its gradient; `+inf` marks a failed point) from 0.
pub fn lbfgs(
    dim: usize,
    s: &LbfgsSettings,
    f: &CostWithGradient<'_>,
    progress: &(dyn Fn(Progress) + Sync),
) -> OptimResult {
    const C1: f64 = 1e-4;
    let mut x = vec![0.0; dim];
    let (mut fx, mut g) = f(&x);
    let mut spent = 1usize;
    let mut res = OptimResult::start(dim, fx);
    res.failed_rollouts = usize::from(!fx.is_finite());
    let mut hist = vec![fx];
    let mut hist_evals = vec![spent];
    let mut mem: std::collections::VecDeque<(Vec<f64>, Vec<f64>, f64)> =
        std::collections::VecDeque::new();
    let mut iteration = 0;
    while fx.is_finite() && spent < s.max_evaluations {
        // Two-loop recursion: d = -H g.
        let mut q = g.clone();
        let mut alphas = Vec::with_capacity(mem.len());
        for (sv, yv, rho) in mem.iter().rev() {
            let a = rho * dot(sv, &q);
            for (qi, yi) in q.iter_mut().zip(yv) {
                *qi -= a * yi;
            }
            alphas.push(a);
        }
        let gamma = mem.back().map(|(sv, yv, _)| dot(sv, yv) / dot(yv, yv));
        let gnorm = dot(&g, &g).sqrt();
        if !(gnorm > 0.0) {
            break;
        }
        match gamma {
            Some(gm) => q.iter_mut().for_each(|v| *v *= gm),
            None => q.iter_mut().for_each(|v| *v *= s.initial_step / gnorm),
        }
        for ((sv, yv, rho), a) in mem.iter().zip(alphas.iter().rev()) {
            let b = rho * dot(yv, &q);
            for (qi, si) in q.iter_mut().zip(sv) {
                *qi += (a - b) * si;
            }
        }
        let mut dir: Vec<f64> = q.iter().map(|v| -v).collect();
        let mut slope = dot(&g, &dir);
        if !(slope < 0.0) {
            // Not a descent direction: restart from steepest descent.
            mem.clear();
            dir = g.iter().map(|v| -v * s.initial_step / gnorm).collect();
            slope = dot(&g, &dir);
        }
        let mut step = 1.0;
        let mut accepted = None;
        while spent < s.max_evaluations {
            let trial: Vec<f64> = x.iter().zip(&dir).map(|(a, b)| a + step * b).collect();
            let (ft, gt) = f(&trial);
            spent += 1;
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
        let Some((xn, fnew, gn)) = accepted else {
            break;
        };
        let sv: Vec<f64> = xn.iter().zip(&x).map(|(a, b)| a - b).collect();
        let yv: Vec<f64> = gn.iter().zip(&g).map(|(a, b)| a - b).collect();
        let sy = dot(&sv, &yv);
        if sy > 1e-12 * dot(&sv, &sv).sqrt() * dot(&yv, &yv).sqrt() {
            mem.push_back((sv, yv, 1.0 / sy));
            if mem.len() > s.memory {
                mem.pop_front();
            }
        }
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
        progress(Progress {
            repetition: 0,
            update: spent.min(s.max_evaluations),
            cost: fx,
            total: s.max_evaluations,
        });
        if improvement <= 1e-12 * fx.abs().max(1.0) {
            break;
        }
    }
    res.rollouts = spent;
    res.history.push(hist);
    res.history_rollouts.push(hist_evals);
    res.final_thetas.push(x);
    res
}

#[cfg(test)]
mod tests {
    use super::*;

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
        };
        let r = lbfgs(2, &s, &f, &|_| {});
        assert!(r.best_cost < 1e-8, "{}", r.best_cost);
        assert!(r.rollouts <= 200);
        assert!(
            r.history[0].windows(2).all(|w| w[1] <= w[0]),
            "accepted iterates never go up"
        );
    }
}
