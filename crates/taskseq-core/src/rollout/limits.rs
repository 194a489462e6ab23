//! The joint-limit avoidance term of the objective (docs/METHOD.md 6.1).

use serde::{Deserialize, Serialize};

/// `ik.joint_limits`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum JointLimits {
    /// The paper: limits are only reported.
    Ignore,
    /// The optimized objective adds, for every joint inside the margin
    /// `m_j = limit_margin * (hi_j - lo_j)` of a limit, `limit_weight * (u^2 + (100 max(0, u - 1))^2)`
    /// with `u = (q_nj - (hi_j - m_j)) / m_j` (the same below `lo_j + m_j`): quadratic in the
    /// margin, a steep wall past the limit; joints without finite limits add nothing. The term is
    /// reported apart from J_KL (`kl_final`, `limit_penalty_final`). Limits can still be
    /// crossed, and velocities and accelerations are not bounded.
    Avoid,
    /// Default: the `avoid` term, which keeps the optimizer away from the limits where the
    /// objective is smooth, and every IK step solved under the box its joints' position, velocity
    /// and acceleration limits allow (docs/METHOD.md 9): the returned trajectory is within every
    /// limit by the plan's finite differences, the task scaled down where the box cannot hold it.
    #[default]
    Hard,
}

impl JointLimits {
    /// Whether the objective adds the limit-avoidance term.
    pub fn penalized(self) -> bool {
        matches!(self, JointLimits::Avoid | JointLimits::Hard)
    }
}

/// The joint-limit avoidance term of `ik.joint_limits = "avoid"` (see [`JointLimits`]):
/// with `u = (q - hi_inner) / margin` above `hi_inner = hi - margin` (the same below
/// `lo_inner = lo + margin`), `weight * (u^2 + (100 max(0, u - 1))^2)`, summed over joints and
/// steps n >= 1: quadratic inside the margin, a steep wall past the limit.
#[derive(Debug, Clone, PartialEq)]
pub struct LimitPenalty {
    lo_inner: Vec<f64>,
    hi_inner: Vec<f64>,
    margin: Vec<f64>,
    weight: f64,
}

impl LimitPenalty {
    /// The term for limits `lower`/`upper` (infinite ones add nothing), a margin as a fraction
    /// of each range, and a weight.
    pub fn new(lower: &[f64], upper: &[f64], margin_fraction: f64, weight: f64) -> Self {
        let mut p = LimitPenalty {
            lo_inner: Vec::new(),
            hi_inner: Vec::new(),
            margin: Vec::new(),
            weight,
        };
        for (&lo, &hi) in lower.iter().zip(upper) {
            if lo.is_finite() && hi.is_finite() && hi > lo {
                let m = margin_fraction * (hi - lo);
                p.lo_inner.push(lo + m);
                p.hi_inner.push(hi - m);
                p.margin.push(m);
            } else {
                p.lo_inner.push(f64::NEG_INFINITY);
                p.hi_inner.push(f64::INFINITY);
                p.margin.push(1.0);
            }
        }
        p
    }

    /// Adds the gradient of the term at `q` to `g`.
    pub(crate) fn add_gradient(&self, q: &[f64], g: &mut [f64]) {
        for j in 0..q.len() {
            let (over, sign) = if q[j] > self.hi_inner[j] {
                (q[j] - self.hi_inner[j], 1.0)
            } else if q[j] < self.lo_inner[j] {
                (self.lo_inner[j] - q[j], -1.0)
            } else {
                continue;
            };
            let m = self.margin[j];
            let u = over / m;
            let beyond = (u - 1.0).max(0.0);
            g[j] += sign * self.weight * (2.0 * u + 2.0 * 1e4 * beyond) / m;
        }
    }

    /// The term for one posture.
    #[inline]
    pub fn of(&self, q: &[f64]) -> f64 {
        let mut s = 0.0;
        for j in 0..q.len() {
            let over = (q[j] - self.hi_inner[j]).max(self.lo_inner[j] - q[j]);
            if over > 0.0 {
                let u = over / self.margin[j];
                // Quadratic inside the margin; beyond the limit itself (u > 1) a hundredfold
                // steeper wall, so that crossing is never cheaper than a small KL increase.
                let beyond = (u - 1.0).max(0.0) * 100.0;
                s += u * u + beyond * beyond;
            }
        }
        self.weight * s
    }
}
