//! Each step's box on Δq from the joints' position, velocity and acceleration limits
//! (docs/METHOD.md 9.3), in the plan's discretization: with `Δq_n = q_n - q_{n-1}`, the velocity is
//! `Δq / dt` and the acceleration `(Δq_n - Δq_{n-1}) / dt²`.
//!
//! Per joint, with `V = v_max dt` and `A = a_max dt²`:
//! - velocity: `|Δq| <= V`;
//! - acceleration: `|Δq - Δq_prev| <= A`;
//! - position, with the braking distance the acceleration bound needs: after the step the joint
//!   must still be able to stop before its limit, `q + Δq + Δq² / (2A) <= q_max` (and the mirror
//!   for `q_min`), i.e. `Δq <= A (sqrt(1 + 2 (q_max - q) / A) - 1)`. `Δq² / (2A)` bounds the
//!   distance of the discrete braking sequence `Δq - A, Δq - 2A, ...` from above, and braking by
//!   `A` keeps the inequality true, so a joint that starts at rest inside its limits always has a
//!   non-empty box.
//!
//! When the three do not intersect (a start outside the position limits, or moving too fast
//! towards one), the joint gets the single value of its velocity and acceleration box closest to
//! the position bound: it returns towards its range as fast as those limits allow.

/// The limits of every joint, in the units of the plan (rad or m, per second).
#[derive(Debug, Clone, PartialEq)]
pub struct JointBounds {
    /// Lower position limits.
    pub lower: Vec<f64>,
    /// Upper position limits.
    pub upper: Vec<f64>,
    /// Velocity limits (> 0; `f64::INFINITY` for none).
    pub velocity: Vec<f64>,
    /// Acceleration limits (> 0; `f64::INFINITY` for none).
    pub acceleration: Vec<f64>,
    /// The plan's time step.
    pub dt: f64,
}

impl JointBounds {
    /// Fills the box `lo <= Δq <= hi` of the step from `q` after the step `dq_prev` (0 at the
    /// start: at rest). Returns how many joints had to be collapsed to a single value because
    /// their limits did not intersect.
    ///
    /// # Panics
    ///
    /// When the slices are not all as long as the limits.
    pub fn step_box(&self, q: &[f64], dq_prev: &[f64], lo: &mut [f64], hi: &mut [f64]) -> usize {
        let d = self.lower.len();
        assert!(q.len() == d && dq_prev.len() == d && lo.len() == d && hi.len() == d);
        let mut collapsed = 0;
        for i in 0..d {
            let b = self.joint_box(i, q[i], dq_prev[i]);
            lo[i] = b.lo.value;
            hi[i] = b.hi.value;
            collapsed += usize::from(b.collapsed);
        }
        collapsed
    }

    /// The box of joint `i` at `q` after the step `dq_prev`, each side with how it moves with
    /// `q` and `dq_prev` (for the gradient through a saturated step).
    pub(crate) fn joint_box(&self, i: usize, q: f64, dq_prev: f64) -> JointBox {
        let v = self.velocity[i] * self.dt;
        let a = self.acceleration[i] * self.dt * self.dt;
        let fixed = |value| Side {
            value,
            dq: 0.0,
            ddq: 0.0,
        };
        let accel = |value| Side {
            value,
            dq: 0.0,
            ddq: 1.0,
        };
        let larger = |x: Side, y: Side| if y.value > x.value { y } else { x };
        let smaller = |x: Side, y: Side| if y.value < x.value { y } else { x };
        let kin_lo = larger(fixed(-v), accel(dq_prev - a));
        let kin_hi = smaller(fixed(v), accel(dq_prev + a));
        let (pos_lo, pos_hi) = position_box(q, self.lower[i], self.upper[i], a);
        let (l, h) = (larger(kin_lo, pos_lo), smaller(kin_hi, pos_hi));
        if l.value <= h.value {
            JointBox {
                lo: l,
                hi: h,
                collapsed: false,
            }
        } else {
            // Closest to the position box within the velocity and acceleration box.
            let x = if pos_hi.value < kin_lo.value {
                kin_lo
            } else {
                kin_hi
            };
            JointBox {
                lo: x,
                hi: x,
                collapsed: true,
            }
        }
    }
}

/// One side of a joint's box: its value and its slopes `d value / d q` and `d value / d Δq_prev`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Side {
    pub value: f64,
    pub dq: f64,
    pub ddq: f64,
}

/// A joint's box for one step, see [`JointBounds::joint_box`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct JointBox {
    pub lo: Side,
    pub hi: Side,
    /// The limits did not intersect and the box is the single value `lo == hi`.
    pub collapsed: bool,
}

/// The position part of the box of a joint at `q` with limits `[lower, upper]` and braking `a`
/// per step. Inside, each side is the largest step that can still stop before that limit. Outside
/// (above, say), the upper side is the step back to the limit, and the lower side still brakes for
/// the other limit; when the two cross, the braking side wins, so a joint returning from outside
/// never comes in too fast to stop before the far limit.
fn position_box(q: f64, lower: f64, upper: f64, a: f64) -> (Side, Side) {
    let (reach_lo, slope_lo) = reach(q - lower, a);
    let (reach_hi, slope_hi) = reach(upper - q, a);
    let stop_lo = Side {
        value: -reach_lo,
        dq: -slope_lo,
        ddq: 0.0,
    };
    let stop_hi = Side {
        value: reach_hi,
        dq: -slope_hi,
        ddq: 0.0,
    };
    let back = |value| Side {
        value,
        dq: -1.0,
        ddq: 0.0,
    };
    if q > upper {
        let back = back(upper - q);
        (
            stop_lo,
            if back.value > stop_lo.value {
                back
            } else {
                stop_lo
            },
        )
    } else if q < lower {
        let back = back(lower - q);
        (
            if back.value < stop_hi.value {
                back
            } else {
                stop_hi
            },
            stop_hi,
        )
    } else {
        (stop_lo, stop_hi)
    }
}

/// The largest step towards a limit `budget` away that can still stop before it with braking
/// `a` per step: `a (sqrt(1 + 2 budget / a) - 1)`, `budget` without an acceleration limit, and
/// `-inf` when the joint is already past the limit; with its derivative in `budget`.
fn reach(budget: f64, a: f64) -> (f64, f64) {
    if budget < 0.0 {
        (f64::NEG_INFINITY, 0.0)
    } else if budget == f64::INFINITY {
        (budget, 0.0)
    } else if a.is_finite() && a > 0.0 {
        // Written so that it does not cancel when budget << a.
        let t = 2.0 * budget / a;
        let root = (1.0 + t).sqrt();
        (a * t / (root + 1.0), 1.0 / root)
    } else {
        (budget, 1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rollout::saturate::BoxSolver;

    fn bounds(d: usize) -> JointBounds {
        JointBounds {
            lower: vec![-1.0; d],
            upper: vec![1.0; d],
            velocity: vec![2.0; d],
            acceleration: vec![10.0; d],
            dt: 0.01,
        }
    }

    #[test]
    fn braking_distance_is_the_closed_form() {
        // Budget 0.1 with A = 1e-3: Δq + Δq² / 2e-3 = 0.1.
        let (x, slope) = reach(0.1, 1e-3);
        assert!((x + x * x / 2e-3 - 0.1).abs() < 1e-15);
        let h = 1e-7;
        let fd = (reach(0.1 + h, 1e-3).0 - reach(0.1 - h, 1e-3).0) / (2.0 * h);
        assert!((slope - fd).abs() < 1e-7, "{slope} {fd}");
        assert_eq!(reach(0.1, f64::INFINITY), (0.1, 1.0));
        assert_eq!(reach(-0.1, 1e-3).0, f64::NEG_INFINITY);
        assert!((reach(1e-20, 1e-3).0 - 1e-20).abs() < 1e-30);
    }

    /// A task that pulls every joint past its limit faster than allowed, for 4000 steps from
    /// rest: the joints' positions, velocities and accelerations by the plan's formulas stay
    /// within their limits.
    #[test]
    fn a_greedy_task_through_the_boxes_keeps_every_limit() {
        let (d, b) = (4, bounds(4));
        let mut solver = BoxSolver::new(d, 1);
        let e = [1.0, 0.5, -0.3, 0.2];
        let (mut q, mut dq_prev) = (vec![0.9, -0.9, 0.0, 0.5], vec![0.0; d]);
        let (mut lo, mut hi, mut dq) = (vec![0.0; d], vec![0.0; d], vec![0.0; d]);
        let mut trajectory = vec![q.clone()];
        for n in 0..4000 {
            let c: Vec<f64> = (0..d)
                .map(|i| 0.05 * ((n as f64) * 0.01 + i as f64).sin())
                .collect();
            let y = [e.iter().zip(&c).map(|(a, b)| a * b).sum::<f64>()];
            assert_eq!(b.step_box(&q, &dq_prev, &mut lo, &mut hi), 0, "step {n}");
            solver.solve(&e, &y, &c, &lo, &hi, &mut dq);
            for i in 0..d {
                q[i] += dq[i];
            }
            dq_prev.copy_from_slice(&dq);
            trajectory.push(q.clone());
        }
        let dt = b.dt;
        for n in 0..trajectory.len() {
            for i in 0..d {
                let p = trajectory[n][i];
                assert!((-1.0 - 1e-12..=1.0 + 1e-12).contains(&p), "q at {n}: {p}");
                if n + 1 < trajectory.len() {
                    let v = (trajectory[n + 1][i] - p) / dt;
                    assert!(v.abs() <= 2.0 + 1e-9, "v at {n}: {v}");
                }
                if n >= 1 && n + 1 < trajectory.len() {
                    let a = (trajectory[n + 1][i] - 2.0 * p + trajectory[n - 1][i]) / (dt * dt);
                    assert!(a.abs() <= 10.0 + 1e-6, "a at {n}: {a}");
                }
            }
        }
    }

    /// A range narrower than the braking distance at full speed, the start 0.3 rad above it: the
    /// joint returns at the allowed rates and stops inside without passing the far limit.
    #[test]
    fn a_joint_returning_into_a_narrow_range_does_not_overshoot_it() {
        let b = JointBounds {
            lower: vec![0.9],
            upper: vec![1.0],
            ..bounds(1)
        };
        let (mut q, mut dq_prev) = (1.3, 0.0);
        let (mut lo, mut hi) = ([0.0], [0.0]);
        let (v, a) = (2.0 * b.dt, 10.0 * b.dt * b.dt);
        for n in 0..2000 {
            b.step_box(&[q], &[dq_prev], &mut lo, &mut hi);
            // As fast as the box allows towards the far limit: the worst case for overshoot.
            let dq = lo[0];
            assert!(
                dq.abs() <= v + 1e-15 && (dq - dq_prev).abs() <= a + 1e-15,
                "step {n}"
            );
            q += dq;
            dq_prev = dq;
            assert!(q >= 0.9 - 1e-12, "step {n}: q = {q}");
        }
        assert!(q <= 1.0 && dq_prev.abs() < 1e-9, "{q} {dq_prev}");
    }

    #[test]
    fn a_joint_outside_its_range_returns_at_the_allowed_rates() {
        let b = bounds(1);
        let (mut q, mut dq_prev) = (1.3, 0.0);
        let (mut lo, mut hi) = ([0.0], [0.0]);
        let mut steps = 0;
        while q > 1.0 {
            b.step_box(&[q], &[dq_prev], &mut lo, &mut hi);
            // Never further out; the fastest way back is the box's lower end.
            assert!(hi[0] <= 0.0 || steps == 0, "step {steps}: {hi:?}");
            let dq = lo[0];
            assert!(dq <= 0.0 && dq.abs() <= 2.0 * b.dt + 1e-15);
            assert!((dq - dq_prev).abs() <= 10.0 * b.dt * b.dt + 1e-15);
            q += dq;
            dq_prev = dq;
            steps += 1;
            assert!(steps < 1000);
        }
        // Back inside, it brakes without overshooting the lower limit.
        for _ in 0..500 {
            b.step_box(&[q], &[dq_prev], &mut lo, &mut hi);
            let dq = hi[0].min(0.0).max(lo[0]);
            q += dq;
            dq_prev = dq;
            assert!((-1.0..=1.0).contains(&q), "{q}");
        }
    }

    /// Each side's slopes are the central differences of its value in `q` and `Δq_prev`, at
    /// points inside, near and outside the range, where the binding limit does not switch.
    #[test]
    fn the_sides_move_with_their_slopes() {
        let b = bounds(1);
        let h = 1e-9;
        for &(q, dq_prev) in &[
            (0.0, 0.0),
            (0.95, 0.01),
            (0.999, 0.019),
            (-0.98, -0.005),
            (1.3, -0.01),
            (-1.2, 0.0),
        ] {
            let at = b.joint_box(0, q, dq_prev);
            let (plus_q, minus_q) = (
                b.joint_box(0, q + h, dq_prev),
                b.joint_box(0, q - h, dq_prev),
            );
            let (plus_v, minus_v) = (
                b.joint_box(0, q, dq_prev + h),
                b.joint_box(0, q, dq_prev - h),
            );
            for (side, pq, mq, pv, mv) in [
                (at.lo, plus_q.lo, minus_q.lo, plus_v.lo, minus_v.lo),
                (at.hi, plus_q.hi, minus_q.hi, plus_v.hi, minus_v.hi),
            ] {
                let fd_q = (pq.value - mq.value) / (2.0 * h);
                let fd_v = (pv.value - mv.value) / (2.0 * h);
                assert!(
                    (side.dq - fd_q).abs() < 1e-5,
                    "q {q} dq_prev {dq_prev}: {side:?} vs {fd_q}"
                );
                assert!(
                    (side.ddq - fd_v).abs() < 1e-5,
                    "q {q} dq_prev {dq_prev}: {side:?} vs {fd_v}"
                );
            }
        }
    }
}
