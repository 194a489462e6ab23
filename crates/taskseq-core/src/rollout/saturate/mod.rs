//! The IK step under a box on Δq (docs/METHOD.md 9): the primary task exact when the box allows
//! it, the motion closest to the unconstrained step among those, and the task scaled down by the
//! largest feasible factor when even that is impossible (saturation in the null space, Flacco, De
//! Luca and Khatib, IEEE T-RO 2015, solved exactly rather than by their greedy saturation order).
//!
//! With the task rows `E` (r x d, full row rank), the task motion `y` (r), the unconstrained step
//! `c` (d) and the box `lo <= Δq <= hi` (which contains 0: a joint may always stay where it is):
//!
//! 1. `s* = max { s in [0, 1] : E Δq = s y for some lo <= Δq <= hi }`;
//! 2. `Δq = argmin |Δq - c|²  subject to  E Δq = s* y,  lo <= Δq <= hi`.
//!
//! Step 2 is the Goldfarb-Idnani dual active-set method (the method of quadprog) specialized to a
//! unit Hessian: it starts from the minimizer of the equality-constrained problem and adds the
//! most violated bound until none is, so a step whose box is not active costs one pass over the
//! joints and returns `c` itself. When it proves `s = 1` infeasible, step 1 is solved by its
//! dual: `s* = min { h(u) : u'y = 1 }` with the support function
//! `h(u) = sum_i max(u'e_i hi_i, u'e_i lo_i)` of the reachable set `{E Δq}` (a zonotope), whose
//! minimum lies at a vertex where `u'e_i = 0` for r - 1 independent columns `e_i` of `E`; the
//! vertices are enumerated. Everything runs in a [`BoxSolver`]'s preallocated scratch: a solve
//! allocates nothing.

mod scale;

/// What a box-constrained step did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxStep {
    /// The task scale `s*` in [0, 1]: 1 when the task motion is kept whole.
    pub scale: f64,
    /// Joints that end the step on a bound of their box (active at the solution).
    pub saturated: usize,
}

/// One active bound of the dual active-set method: joint `joint` at its upper (`upper`) or lower
/// bound, with multiplier `u`.
#[derive(Debug, Clone, Copy, Default)]
struct Bound {
    joint: usize,
    upper: bool,
    u: f64,
}

/// Scratch for box-constrained steps of up to `d` joints and `r_max` task rows. Reuse one per
/// thread: [`BoxSolver::solve`] does not allocate.
#[derive(Debug, Clone)]
pub struct BoxSolver {
    d: usize,
    r_max: usize,
    active: Vec<Bound>,
    gram: Vec<f64>,
    rhs: Vec<f64>,
    coef: Vec<f64>,
    z: Vec<f64>,
    target: Vec<f64>,
    subset: Vec<usize>,
    system: Vec<f64>,
    /// The dual vertex `u*` of the largest scale (r).
    u_best: Vec<f64>,
    /// The face's task rows (r - 1 rows of d), its box (d each), and the Householder vector (r).
    face_rows: Vec<f64>,
    face_lo: Vec<f64>,
    face_hi: Vec<f64>,
    house: Vec<f64>,
    /// The shifted problem of a box without 0: Δq_0, c, lo, hi (d each), then y (r_max).
    shift: Vec<f64>,
    /// The task motion over its norm (r).
    y_unit: Vec<f64>,
    /// The active set of the last solve that kept the task whole, tried first by the next one
    /// (warm start); empty after [`BoxSolver::forget`] or a scaled solve.
    warm: Vec<Bound>,
    /// Solves the warm start answered (for the tests).
    warm_hits: usize,
    /// Whether the last solve scaled its task.
    was_scaled: bool,
}

/// The dual active-set method's verdict on one target.
enum Verdict {
    Solved,
    Infeasible,
}

impl BoxSolver {
    /// Scratch for `d` joints and at most `r_max` task rows.
    pub fn new(d: usize, r_max: usize) -> Self {
        let m = r_max + d;
        BoxSolver {
            d,
            r_max,
            active: Vec::with_capacity(d),
            gram: vec![0.0; m * m],
            rhs: vec![0.0; m],
            coef: vec![0.0; m],
            z: vec![0.0; d],
            target: vec![0.0; r_max],
            subset: vec![0; r_max],
            system: vec![0.0; r_max * (r_max + 1)],
            u_best: vec![0.0; r_max],
            face_rows: vec![0.0; r_max * d],
            face_lo: vec![0.0; d],
            face_hi: vec![0.0; d],
            house: vec![0.0; r_max],
            shift: vec![0.0; 4 * d + r_max],
            y_unit: vec![0.0; r_max],
            warm: Vec::with_capacity(d),
            warm_hits: 0,
            was_scaled: false,
        }
    }

    /// Forgets the last solve's active set, so that the next solve starts cold: call it before a
    /// new sequence of steps (a rollout), which then does not depend on what ran before.
    pub fn forget(&mut self) {
        self.warm.clear();
        self.was_scaled = false;
    }

    /// Solves the step of the module docs into `dq`. It first tries the active set of the
    /// previous solve that kept the task whole (consecutive steps of a rollout mostly saturate
    /// the same joints): when that set satisfies every optimality condition here, it is the
    /// solution (the QP is strictly convex), found with one small factorization; otherwise the
    /// solve starts cold. After a solve that scaled its task, the largest scale is computed first,
    /// which spares the QP at s = 1 when that scale proves it infeasible. `e` holds the r task rows, row-major
    /// (`e[k * d + i]`), full row rank; `y` the task motion (r); `c` the unconstrained step; `lo`,
    /// `hi` the box (`lo <= hi`).
    ///
    /// A box that does not contain 0 (a joint that cannot stop within the step, or one that
    /// returns into its range) is solved about its point nearest to 0, `Δq_0 = clamp(0, lo, hi)`:
    /// the scale then runs from the task motion `E Δq_0` of that point (s = 0) to `y` (s = 1).
    ///
    /// # Panics
    ///
    /// When the lengths do not match the solver's `d` and `r <= r_max`.
    pub fn solve(
        &mut self,
        e: &[f64],
        y: &[f64],
        c: &[f64],
        lo: &[f64],
        hi: &[f64],
        dq: &mut [f64],
    ) -> BoxStep {
        let (d, r) = (self.d, y.len());
        assert!(lo.len() == d && hi.len() == d && e.len() == r * d && r <= self.r_max);
        if (0..d).all(|i| lo[i] <= 0.0 && 0.0 <= hi[i]) {
            return self.solve_centered(e, y, c, lo, hi, dq);
        }
        let mut shift = std::mem::take(&mut self.shift);
        for i in 0..d {
            let x0 = 0.0f64.clamp(lo[i], hi[i]);
            shift[i] = x0;
            shift[d + i] = c[i] - x0;
            shift[2 * d + i] = lo[i] - x0;
            shift[3 * d + i] = hi[i] - x0;
        }
        for k in 0..r {
            shift[4 * d + k] = y[k] - dot(&e[k * d..(k + 1) * d], &shift[..d]);
        }
        let (x0, rest) = shift.split_at(d);
        let (c0, rest) = rest.split_at(d);
        let (lo0, rest) = rest.split_at(d);
        let (hi0, y0) = rest.split_at(d);
        let step = self.solve_centered(e, &y0[..r], c0, lo0, hi0, dq);
        for i in 0..d {
            // A joint on a bound of the shifted box is on that bound of the box, exactly (adding
            // x0 back can miss it by an ulp, and callers identify the active set by equality).
            dq[i] = if dq[i] == hi0[i] {
                hi[i]
            } else if dq[i] == lo0[i] {
                lo[i]
            } else {
                (dq[i] + x0[i]).clamp(lo[i], hi[i])
            };
        }
        self.shift = shift;
        let saturated = (0..d).filter(|&i| dq[i] == lo[i] || dq[i] == hi[i]).count();
        BoxStep { saturated, ..step }
    }

    /// [`BoxSolver::solve`] for a box with `lo_i <= 0 <= hi_i`.
    fn solve_centered(
        &mut self,
        e: &[f64],
        y: &[f64],
        c: &[f64],
        lo: &[f64],
        hi: &[f64],
        dq: &mut [f64],
    ) -> BoxStep {
        let (d, r) = (self.d, y.len());
        assert!(r <= self.r_max && e.len() == r * d && c.len() == d && dq.len() == d);
        assert!(lo.len() == d && hi.len() == d);
        let own = (0..r).all(|k| {
            let ec = dot(&e[k * d..(k + 1) * d], c);
            (ec - y[k]).abs() <= 1e-12 * (ec.abs() + y[k].abs()) + f64::MIN_POSITIVE
        });
        if own && (0..d).all(|i| lo[i] <= c[i] && c[i] <= hi[i]) {
            dq.copy_from_slice(c);
            return BoxStep {
                scale: 1.0,
                saturated: 0,
            };
        }
        let mut scale = 1.0;
        self.target[..r].copy_from_slice(y);
        if self.warm_start(e, r, c, lo, hi, dq) {
            self.warm_hits += 1;
            return self.clamped(dq, lo, hi, 1.0);
        }
        // After a scaled step the next one is likely scaled too: the largest scale first, and the
        // QP at s = 1 only when that scale does not already prove it infeasible.
        let known = if self.was_scaled {
            let s = self.largest_scale(e, y, lo, hi);
            // Well below 1: the QP's own tolerance could accept a scale within ~1e-9 of 1.
            (s < 1.0 - 1e-6).then_some(s)
        } else {
            None
        };
        if known.is_some()
            || matches!(
                self.dual_active_set(e, r, c, lo, hi, dq),
                Verdict::Infeasible
            )
        {
            let s_star = known.unwrap_or_else(|| self.largest_scale(e, y, lo, hi));
            if s_star < 1.0 && self.on_face(e, y, c, lo, hi, s_star, dq) {
                scale = s_star;
            } else {
                scale = self.inside(e, y, c, lo, hi, s_star, dq);
            }
        }
        self.was_scaled = scale < 1.0;
        self.warm.clear();
        if scale == 1.0 {
            self.warm.extend_from_slice(&self.active);
        }
        self.clamped(dq, lo, hi, scale)
    }

    /// Clamps `dq` into the box (the last bit of rounding) and counts the joints on a bound.
    fn clamped(&self, dq: &mut [f64], lo: &[f64], hi: &[f64], scale: f64) -> BoxStep {
        let mut saturated = 0;
        for i in 0..self.d {
            dq[i] = dq[i].clamp(lo[i], hi[i]);
            saturated += usize::from(dq[i] == lo[i] || dq[i] == hi[i]);
        }
        BoxStep { scale, saturated }
    }

    /// The warm start: the previous active set, if any, as the active set of this problem
    /// (`target` already set). True, with `x` the solution, when it is optimal: every free joint
    /// within its box and every held bound's multiplier of the right sign,
    /// `mu_p = c_p - x_p + e_p' coef` (>= 0 at an upper bound, <= 0 at a lower one), where
    /// `x_F = c_F + E_F' coef` (docs/METHOD.md 9.2).
    fn warm_start(
        &mut self,
        e: &[f64],
        r: usize,
        c: &[f64],
        lo: &[f64],
        hi: &[f64],
        x: &mut [f64],
    ) -> bool {
        if self.warm.is_empty() {
            return false;
        }
        let d = self.d;
        self.active.clear();
        for k in 0..self.warm.len() {
            let b = self.warm[k];
            let bound = if b.upper { hi[b.joint] } else { lo[b.joint] };
            if bound.is_finite() {
                self.active.push(b);
            }
        }
        if self.active.is_empty() || !self.exact_point(e, r, c, lo, hi, x) {
            return false;
        }
        let finite = |v: f64| if v.is_finite() { v.abs() } else { 0.0 };
        let scale = (0..d)
            .map(|i| finite(lo[i]).max(finite(hi[i])).max(finite(c[i])))
            .fold(1e-300, f64::max);
        let tol = 1e-12 * scale;
        for i in 0..d {
            if self.z[i] == 1.0 && (x[i] < lo[i] - tol || x[i] > hi[i] + tol) {
                return false;
            }
        }
        for b in &self.active {
            let p = b.joint;
            let ep: f64 = (0..r).map(|k| e[k * d + p] * self.coef[k]).sum();
            let mu = c[p] - x[p] + ep;
            if (b.upper && mu < -tol) || (!b.upper && mu > tol) {
                return false;
            }
        }
        true
    }

    /// Goldfarb-Idnani for `min |x - c|²` subject to `E x = target`, `lo <= x <= hi`, from the
    /// equality-constrained minimizer; `x` holds the solution when it returns `Solved`.
    fn dual_active_set(
        &mut self,
        e: &[f64],
        r: usize,
        c: &[f64],
        lo: &[f64],
        hi: &[f64],
        x: &mut [f64],
    ) -> Verdict {
        let d = self.d;
        // From the finite bounds only: a continuous joint's infinite bounds would make every
        // violation look like rounding.
        let finite = |v: f64| if v.is_finite() { v.abs() } else { 0.0 };
        let scale = (0..d)
            .map(|i| finite(lo[i]).max(finite(hi[i])).max(finite(c[i])))
            .fold(1e-300, f64::max);
        let tol = 1e-12 * scale;
        self.active.clear();
        // x = c + E' inv(E E') (target - E c).
        x.copy_from_slice(c);
        for k in 0..r {
            self.rhs[k] = self.target[k] - dot(&e[k * d..(k + 1) * d], c);
        }
        if !self.solve_gram(e, r, false) {
            return Verdict::Infeasible;
        }
        for k in 0..r {
            let ck = self.coef[k];
            for i in 0..d {
                x[i] += ck * e[k * d + i];
            }
        }
        // At most 2d additions and as many drops (each bound enters once per drop); a cap guards
        // against cycling on degenerate ties.
        for _ in 0..(4 * d + 8) {
            let Some((joint, upper)) = self.most_violated(x, lo, hi, tol) else {
                return Verdict::Solved;
            };
            // The dual steps choose the active set; the primal point is then recomputed from it
            // (no drift from the accumulated steps), and an active set whose free joints cannot
            // meet the task is infeasible.
            if self.add_bound(e, r, x, lo, hi, joint, upper).is_none()
                || !self.exact_point(e, r, c, lo, hi, x)
            {
                return Verdict::Infeasible;
            }
        }
        Verdict::Infeasible
    }

    /// `x` = the minimizer of `|x - c|²` with the active bounds held and `E x = target`:
    /// `x_F = c_F + E_F' inv(E_F E_F') (target - E_W x_W - E_F c_F)` over the free joints F;
    /// false when `E_F E_F'` is singular.
    fn exact_point(
        &mut self,
        e: &[f64],
        r: usize,
        c: &[f64],
        lo: &[f64],
        hi: &[f64],
        x: &mut [f64],
    ) -> bool {
        let d = self.d;
        x.copy_from_slice(c);
        for b in &self.active {
            x[b.joint] = if b.upper { hi[b.joint] } else { lo[b.joint] };
        }
        // z marks the free joints (1) and the held ones (0).
        self.z.iter_mut().for_each(|v| *v = 1.0);
        for b in &self.active {
            self.z[b.joint] = 0.0;
        }
        for k in 0..r {
            self.rhs[k] = self.target[k] - dot(&e[k * d..(k + 1) * d], x);
        }
        let g = &mut self.gram;
        for k in 0..r {
            for l in 0..=k {
                let mut v = 0.0;
                for i in 0..d {
                    v += self.z[i] * e[k * d + i] * e[l * d + i];
                }
                g[k * r + l] = v;
            }
        }
        if !cholesky_solve(g, r, &self.rhs, &mut self.coef) {
            return false;
        }
        for k in 0..r {
            let ck = self.coef[k];
            for i in 0..d {
                x[i] += self.z[i] * ck * e[k * d + i];
            }
        }
        true
    }

    /// The inactive bound with the largest violation above `tol`.
    fn most_violated(&self, x: &[f64], lo: &[f64], hi: &[f64], tol: f64) -> Option<(usize, bool)> {
        let mut worst = tol;
        let mut pick = None;
        for i in 0..self.d {
            if self.active.iter().any(|b| b.joint == i) {
                continue;
            }
            if lo[i] - x[i] > worst {
                worst = lo[i] - x[i];
                pick = Some((i, false));
            }
            if x[i] - hi[i] > worst {
                worst = x[i] - hi[i];
                pick = Some((i, true));
            }
        }
        pick
    }

    /// Adds the bound `(joint, upper)` to the active set, dropping active bounds whose multiplier
    /// reaches 0 on the way. None when no step can satisfy it: the problem is infeasible.
    #[allow(clippy::too_many_arguments)]
    fn add_bound(
        &mut self,
        e: &[f64],
        r: usize,
        x: &mut [f64],
        lo: &[f64],
        hi: &[f64],
        joint: usize,
        upper: bool,
    ) -> Option<()> {
        let d = self.d;
        // The constraint as n'x >= b: lower x_j >= lo_j (n = e_j), upper -x_j >= -hi_j.
        let sign = if upper { -1.0 } else { 1.0 };
        let bound = if upper { -hi[joint] } else { lo[joint] };
        let mut u_new = 0.0;
        for _ in 0..=(d + 1) {
            if !self.directions(e, r, joint, sign) {
                return None;
            }
            // |z|² = z'n: below 1e-12, n is in the span of the active normals (|n| = 1).
            let zn = sign * self.z[joint];
            let zn = if zn > 1e-12 { zn } else { 0.0 };
            let slack = sign * x[joint] - bound;
            let full = if zn > 0.0 { -slack / zn } else { f64::INFINITY };
            let mut partial = f64::INFINITY;
            let mut drop = usize::MAX;
            for (a, b) in self.active.iter().enumerate() {
                let ra = self.coef[r + a];
                if ra > 1e-14 && b.u / ra < partial {
                    partial = b.u / ra;
                    drop = a;
                }
            }
            let t = full.min(partial);
            if !t.is_finite() {
                return None;
            }
            if full.is_finite() {
                for i in 0..d {
                    x[i] += t * self.z[i];
                }
            }
            for (a, b) in self.active.iter_mut().enumerate() {
                b.u = (b.u - t * self.coef[r + a]).max(0.0);
            }
            u_new += t;
            if full <= partial {
                // Exactly on the bound, whatever the rounding of the step.
                x[joint] = if upper { hi[joint] } else { lo[joint] };
                self.active.push(Bound {
                    joint,
                    upper,
                    u: u_new,
                });
                return Some(());
            }
            self.active.swap_remove(drop);
        }
        None
    }

    /// The primal and dual directions of adding the bound with normal `n = sign e_joint`:
    /// `coef = inv(N'N) N' n` and `z = n - N coef` over the active normals `N = [E', +-e_W]`
    /// (`z` is 0 on the active joints). False when `N'N` is singular.
    fn directions(&mut self, e: &[f64], r: usize, joint: usize, sign: f64) -> bool {
        let d = self.d;
        for k in 0..r {
            self.rhs[k] = sign * e[k * d + joint];
        }
        for a in 0..self.active.len() {
            self.rhs[r + a] = 0.0;
        }
        if !self.solve_gram(e, r, true) {
            return false;
        }
        self.z.iter_mut().for_each(|v| *v = 0.0);
        self.z[joint] = sign;
        for k in 0..r {
            let ck = self.coef[k];
            for i in 0..d {
                self.z[i] -= ck * e[k * d + i];
            }
        }
        for (a, b) in self.active.iter().enumerate() {
            let s = if b.upper { -1.0 } else { 1.0 };
            self.z[b.joint] -= self.coef[r + a] * s;
        }
        for b in &self.active {
            self.z[b.joint] = 0.0;
        }
        true
    }

    /// Solves `(N'N) coef = rhs` for the active normals `N = [E', +-e_W]` (with `with_bounds`, else
    /// `E E' coef = rhs` on the first r entries) by Cholesky; false when it is singular.
    fn solve_gram(&mut self, e: &[f64], r: usize, with_bounds: bool) -> bool {
        let d = self.d;
        let m = if with_bounds {
            r + self.active.len()
        } else {
            r
        };
        let g = &mut self.gram;
        for k in 0..r {
            for l in 0..=k {
                g[k * m + l] = dot(&e[k * d..(k + 1) * d], &e[l * d..(l + 1) * d]);
            }
        }
        if with_bounds {
            for (a, b) in self.active.iter().enumerate() {
                let s = if b.upper { -1.0 } else { 1.0 };
                for k in 0..r {
                    g[(r + a) * m + k] = s * e[k * d + b.joint];
                }
                for a2 in 0..=a {
                    g[(r + a) * m + r + a2] = f64::from(a2 == a);
                }
            }
        }
        cholesky_solve(g, m, &self.rhs, &mut self.coef)
    }
}

/// Solves `G x = rhs` for the m x m symmetric `G` (its lower triangle, row-major with stride m,
/// overwritten by the Cholesky factor); false when a pivot falls below 1e-12 of its diagonal
/// (a normal within ~1e-6 rad of the span of the others).
fn cholesky_solve(g: &mut [f64], m: usize, rhs: &[f64], x: &mut [f64]) -> bool {
    for j in 0..m {
        let mut diag = g[j * m + j];
        let norm = diag;
        for k in 0..j {
            diag -= g[j * m + k] * g[j * m + k];
        }
        if !(diag > 1e-12 * norm) {
            return false;
        }
        let ljj = diag.sqrt();
        g[j * m + j] = ljj;
        for i in (j + 1)..m {
            let mut s = g[i * m + j];
            for k in 0..j {
                s -= g[i * m + k] * g[j * m + k];
            }
            g[i * m + j] = s / ljj;
        }
    }
    for i in 0..m {
        let mut s = rhs[i];
        for k in 0..i {
            s -= g[i * m + k] * x[k];
        }
        x[i] = s / g[i * m + i];
    }
    for i in (0..m).rev() {
        let mut s = x[i];
        for k in (i + 1)..m {
            s -= g[k * m + i] * x[k];
        }
        x[i] = s / g[i * m + i];
    }
    true
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Review bug: in a box without 0 a joint on its bound came back an ulp inside it (the
    /// shift there and back), so it was not counted, and the gradient took it for free.
    #[test]
    fn a_joint_on_a_bound_of_a_box_without_0_is_exactly_on_it() {
        let (lo, hi) = (1.4152282543720388e-4, 0.002114868563222434);
        assert_ne!((hi - lo) + lo, hi, "the case the shift gets wrong");
        let mut s = BoxSolver::new(2, 1);
        let mut dq = [0.0; 2];
        let r = s.solve(
            &[1.0, 1.0],
            &[0.01],
            &[0.01, 0.0],
            &[lo, -1.0],
            &[hi, 1.0],
            &mut dq,
        );
        assert_eq!(dq[0], hi);
        assert_eq!((r.scale, r.saturated), (1.0, 1));
        assert!((dq[0] + dq[1] - 0.01).abs() < 1e-15);
    }

    /// Review bug: a vertex's own columns have u'e_i = 0 only up to rounding, and that residue
    /// times an infinite bound discarded every vertex, so the task was dropped (scale 0) instead
    /// of scaled to 1/3.
    #[test]
    fn infinite_bounds_do_not_hide_the_largest_scale() {
        let e: Vec<f64> = (0..9).map(|k| ((k as f64) * 0.77).sin() + 0.2).collect();
        let inf = f64::INFINITY;
        let (lo, hi) = ([-inf, -0.01, -0.01], [inf, 0.01, 0.01]);
        let c = [0.001, 0.03, 0.02];
        let y: Vec<f64> = (0..3).map(|k| dot(&e[k * 3..(k + 1) * 3], &c)).collect();
        let mut dq = [0.0; 3];
        let r = BoxSolver::new(3, 3).solve(&e, &y, &c, &lo, &hi, &mut dq);
        assert!((r.scale - 1.0 / 3.0).abs() < 1e-12, "{r:?}");
        for i in 0..3 {
            assert!((dq[i] - c[i] / 3.0).abs() < 1e-12, "{dq:?}");
        }
    }

    /// A rollout-like sequence (a slowly turning step c against a box that tightens and widens
    /// again): the solver that remembers answers most saturated steps from the previous active
    /// set and starts scaled steps from the largest scale, and every answer equals a fresh
    /// solver's to 1e-12; after `forget` the next solve is cold.
    #[test]
    fn the_warm_start_gives_the_cold_solution() {
        let d = 6;
        let e: Vec<f64> = (0..3 * d)
            .map(|k| ((k as f64) * 0.77).sin() + 0.2)
            .collect();
        let mut warm = BoxSolver::new(d, 3);
        let (mut dq, mut cold_dq) = (vec![0.0; d], vec![0.0; d]);
        let (mut saturated_steps, mut scaled_steps) = (0, 0);
        for n in 0..600 {
            let t = n as f64 * 0.01;
            let width = 2.0 + 1.9 * (t * 1.1).cos();
            let hi: Vec<f64> = (0..d).map(|i| width * (0.02 + 0.01 * i as f64)).collect();
            let lo: Vec<f64> = hi.iter().map(|v| -v).collect();
            let c: Vec<f64> = (0..d).map(|i| 0.05 * (t + 0.9 * i as f64).sin()).collect();
            let y: Vec<f64> = (0..3).map(|k| dot(&e[k * d..(k + 1) * d], &c)).collect();
            let a = warm.solve(&e, &y, &c, &lo, &hi, &mut dq);
            let b = BoxSolver::new(d, 3).solve(&e, &y, &c, &lo, &hi, &mut cold_dq);
            assert!(
                (a.scale - b.scale).abs() <= 1e-12,
                "step {n}: {a:?} vs {b:?}"
            );
            saturated_steps += usize::from(b.saturated > 0 && b.scale == 1.0);
            scaled_steps += usize::from(b.scale < 1.0);
            for i in 0..d {
                assert!(
                    (dq[i] - cold_dq[i]).abs() <= 1e-12,
                    "step {n}: {dq:?} vs {cold_dq:?}"
                );
            }
        }
        assert!(
            saturated_steps > 100 && scaled_steps > 100,
            "{saturated_steps} {scaled_steps}"
        );
        assert!(
            warm.warm_hits * 2 > saturated_steps,
            "{} of {saturated_steps}",
            warm.warm_hits
        );
        warm.forget();
        let hits = warm.warm_hits;
        let (lo, hi) = (vec![-1.0; d], vec![0.01; d]);
        let c = vec![0.05; d];
        let y: Vec<f64> = (0..3).map(|k| dot(&e[k * d..(k + 1) * d], &c)).collect();
        warm.solve(&e, &y, &c, &lo, &hi, &mut dq);
        assert_eq!(warm.warm_hits, hits);
    }

    #[test]
    fn an_inactive_box_returns_the_unconstrained_step_itself() {
        let mut s = BoxSolver::new(3, 1);
        let c = [0.1, -0.2, 0.05];
        let mut dq = [0.0; 3];
        let r = s.solve(
            &[1.0, 1.0, 1.0],
            &[-0.05],
            &c,
            &[-1.0; 3],
            &[1.0; 3],
            &mut dq,
        );
        assert_eq!(dq, c);
        assert_eq!((r.scale, r.saturated), (1.0, 0));
    }

    #[test]
    fn a_saturated_joint_is_made_up_for_by_the_others() {
        // One row x0 + x1 = 1 from c = (1, 0): x0 <= 0.25 leaves x1 = 0.75.
        let mut s = BoxSolver::new(2, 1);
        let mut dq = [0.0; 2];
        let r = s.solve(
            &[1.0, 1.0],
            &[1.0],
            &[1.0, 0.0],
            &[-1.0, -1.0],
            &[0.25, 1.0],
            &mut dq,
        );
        assert!(
            (dq[0] - 0.25).abs() < 1e-15 && (dq[1] - 0.75).abs() < 1e-15,
            "{dq:?}"
        );
        assert_eq!((r.scale, r.saturated), (1.0, 1));
    }

    #[test]
    fn an_infeasible_task_is_scaled_by_the_largest_factor() {
        // x0 + x1 = 1 with both joints at most 0.2: s* = 0.4, both saturated.
        let mut s = BoxSolver::new(2, 1);
        let mut dq = [0.0; 2];
        let r = s.solve(
            &[1.0, 1.0],
            &[1.0],
            &[0.5, 0.5],
            &[-0.2; 2],
            &[0.2; 2],
            &mut dq,
        );
        assert!((r.scale - 0.4).abs() < 1e-11, "{r:?}");
        assert!(
            (dq[0] - 0.2).abs() < 1e-11 && (dq[1] - 0.2).abs() < 1e-11,
            "{dq:?}"
        );
    }

    #[test]
    fn infinite_bounds_and_a_task_that_is_not_the_steps_own() {
        // A continuous joint (infinite bounds) beside a saturated one.
        let mut s = BoxSolver::new(2, 1);
        let mut dq = [0.0; 2];
        let (inf, e) = (f64::INFINITY, [1.0, 1.0]);
        let r = s.solve(
            &e,
            &[1.0],
            &[1.0, 0.0],
            &[-inf, -1.0],
            &[0.25, inf],
            &mut dq,
        );
        assert!(
            (dq[0] - 0.25).abs() < 1e-15 && (dq[1] - 0.75).abs() < 1e-15,
            "{dq:?}"
        );
        assert_eq!((r.scale, r.saturated), (1.0, 1));
        // y is not E c: the step inside the box is not a solution.
        let r = s.solve(&e, &[1.0], &[0.0, 0.0], &[-1.0; 2], &[1.0; 2], &mut dq);
        assert!(
            (dq[0] - 0.5).abs() < 1e-15 && (dq[1] - 0.5).abs() < 1e-15,
            "{dq:?}"
        );
        assert_eq!(r.scale, 1.0);
    }

    #[test]
    fn the_scale_does_not_depend_on_the_size_of_the_motion() {
        // x0 + x1 = s y with x0 in [0, 1e-13], x1 = 0: s* = 0.5 for y = 2e-13.
        let mut s = BoxSolver::new(2, 1);
        let mut dq = [0.0; 2];
        let r = s.solve(
            &[1.0, 1.0],
            &[2e-13],
            &[1e-13, 1e-13],
            &[0.0, 0.0],
            &[1e-13, 0.0],
            &mut dq,
        );
        assert!((r.scale - 0.5).abs() < 1e-12, "{r:?}");
        assert!((dq[0] - 1e-13).abs() < 1e-25 && dq[1] == 0.0, "{dq:?}");
    }

    #[test]
    fn a_pose_task_on_a_face_keeps_the_scaled_motion_exactly() {
        // Three rows, four joints, every joint cut to 30 % of the step: the scaled branch with a
        // two-row face (the Householder complement of u*).
        let e = [
            1.0, 0.2, -0.3, 0.5, //
            0.1, 1.0, 0.4, -0.2, //
            -0.2, 0.3, 1.0, 0.6,
        ];
        let c = [0.01, -0.02, 0.015, 0.03];
        let y: Vec<f64> = (0..3)
            .map(|k| (0..4).map(|i| e[k * 4 + i] * c[i]).sum())
            .collect();
        let hi: Vec<f64> = c.iter().map(|v: &f64| 0.3 * v.abs()).collect();
        let lo: Vec<f64> = hi.iter().map(|v| -v).collect();
        let mut s = BoxSolver::new(4, 3);
        let mut dq = [0.0; 4];
        let r = s.solve(&e, &y, &c, &lo, &hi, &mut dq);
        assert!(r.scale > 0.0 && r.scale < 1.0 && r.saturated >= 2, "{r:?}");
        for k in 0..3 {
            let ek: f64 = (0..4).map(|i| e[k * 4 + i] * dq[i]).sum();
            assert!(
                (ek - r.scale * y[k]).abs() < 1e-15,
                "row {k}: {ek} vs {}",
                r.scale * y[k]
            );
        }
        assert!((0..4).all(|i| lo[i] <= dq[i] && dq[i] <= hi[i]));
    }
}
