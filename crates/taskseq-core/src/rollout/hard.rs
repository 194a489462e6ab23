//! `ik.joint_limits = "hard"` in a rollout (docs/METHOD.md 9.4): each step's box from the joint
//! bounds, the unconstrained step checked against it, and the step solved under it by the
//! [`BoxSolver`] when it leaves it; with the scratch this needs and the rollout's tally.

use crate::rollout::bounds::JointBounds;
use crate::rollout::ik::{RolloutSummary, StepGeometry};
use crate::rollout::saturate::{BoxSolver, BoxStep};

/// Scratch of the box-constrained step (docs/METHOD.md 9) of one rollout.
#[derive(Debug, Clone)]
pub(crate) struct HardStep {
    pub solver: BoxSolver,
    /// The box of the step.
    pub lo: Vec<f64>,
    pub hi: Vec<f64>,
    /// `Δq_{n-1}` (0 at the start: at rest).
    pub dq_prev: Vec<f64>,
    /// The unconstrained step `c`, then the constrained one.
    pub c: Vec<f64>,
    pub dq: Vec<f64>,
    /// The task rows E (r x d, row-major) and the task motion `y = E c`.
    pub e: Vec<f64>,
    pub y: [f64; 6],
}

impl HardStep {
    /// Scratch for d joints whose last step was `dq_prev`.
    pub(crate) fn starting(d: usize, dq_prev: &[f64]) -> HardStep {
        let mut h = HardStep::new(d);
        h.dq_prev.copy_from_slice(dq_prev);
        h
    }

    /// Scratch for d joints.
    pub(crate) fn new(d: usize) -> Self {
        HardStep {
            solver: BoxSolver::new(d, 6),
            lo: vec![0.0; d],
            hi: vec![0.0; d],
            dq_prev: vec![0.0; d],
            c: vec![0.0; d],
            dq: vec![0.0; d],
            e: vec![0.0; 6 * d],
            y: [0.0; 6],
        }
    }
}

/// What the hard limits did over a rollout.
#[derive(Debug, Clone, Copy)]
pub(crate) struct HardTally {
    pub saturated: usize,
    pub scaled: usize,
    pub scale_min: f64,
}

impl HardTally {
    pub fn add(&mut self, step: BoxStep) {
        self.saturated += usize::from(step.saturated > 0);
        self.scaled += usize::from(step.scale < 1.0);
        self.scale_min = self.scale_min.min(step.scale);
    }
    pub fn summary(&self, tracking: f64, orientation: f64, completed: bool) -> RolloutSummary {
        RolloutSummary {
            tracking_error_max: tracking,
            orientation_error_max: orientation,
            completed,
            saturated_steps: self.saturated,
            task_scaled_steps: self.scaled,
            task_scale_min: self.scale_min,
        }
    }
}

/// `ik.joint_limits = "hard"` after the unconstrained step `q` from `q_prev`: the box of the step
/// from `b`; when the step leaves it, the step solved under the box with the task rows of `geo`
/// (docs/METHOD.md 9), written into `q`. Keeps `Δq` for the next step's box. None when the
/// unconstrained step was inside the box (and `q` is unchanged).
#[inline]
pub(crate) fn hold_box<const M: usize>(
    b: &JointBounds,
    geo: &StepGeometry<M>,
    h: &mut HardStep,
    q_prev: &[f64],
    q: &mut [f64],
) -> Option<BoxStep> {
    let d = q.len();
    b.step_box(q_prev, &h.dq_prev, &mut h.lo, &mut h.hi);
    let mut inside = true;
    for i in 0..d {
        let c = q[i] - q_prev[i];
        h.c[i] = c;
        let range = b.lower[i]..=b.upper[i];
        inside &=
            h.lo[i] <= c && c <= h.hi[i] && (range.contains(&q[i]) || !range.contains(&q_prev[i]));
    }
    if inside {
        h.dq_prev.copy_from_slice(&h.c);
        return None;
    }
    let r = task_rows(geo, d, &mut h.e);
    for k in 0..r {
        h.y[k] = (0..d).map(|i| h.e[k * d + i] * h.c[i]).sum();
    }
    let step = h
        .solver
        .solve(&h.e[..r * d], &h.y[..r], &h.c, &h.lo, &h.hi, &mut h.dq);
    for i in 0..d {
        let mut qi = q_prev[i] + h.dq[i];
        if (b.lower[i]..=b.upper[i]).contains(&q_prev[i]) {
            // The box keeps q inside; this only removes the last bit of rounding.
            qi = qi.clamp(b.lower[i], b.upper[i]);
        }
        q[i] = qi;
        h.dq_prev[i] = qi - q_prev[i];
    }
    Some(step)
}

/// The task rows of a step, row-major into `e`: J when J J' has full rank, else the rank kept
/// (`U_r' J`, the eigenvectors of J J' it keeps), so they are independent. Returns their count.
fn task_rows<const M: usize>(geo: &StepGeometry<M>, d: usize, e: &mut [f64]) -> usize {
    if geo.rank == M && !geo.eigen_path {
        for i in 0..d {
            for a in 0..M {
                e[a * d + i] = geo.j[M * i + a];
            }
        }
        M
    } else {
        for k in 0..geo.rank {
            let u = geo.eig_vectors.column(k);
            for i in 0..d {
                e[k * d + i] = (0..M).map(|a| u[a] * geo.j[M * i + a]).sum();
            }
        }
        geo.rank
    }
}
