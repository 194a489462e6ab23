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

    /// The step at the largest scale `s_star` on the face of the box its dual vertex `u*`
    /// supports (docs/METHOD.md 9.2): every joint with `u*'e_i != 0` is pinned at the bound that
    /// maximizes `u*'E dq`, and the task rows are taken in the complement of `u*` (where they stay
    /// consistent whatever the rounding of `s_star`). False when that reduced problem fails.
    #[allow(clippy::too_many_arguments)]
    fn on_face(
        &mut self,
        e: &[f64],
        y: &[f64],
        c: &[f64],
        lo: &[f64],
        hi: &[f64],
        s_star: f64,
        dq: &mut [f64],
    ) -> bool {
        let (d, r) = (self.d, y.len());
        let u = &self.u_best[..r];
        let un = u.iter().map(|v| v * v).sum::<f64>().sqrt();
        if !(un > 0.0) || !un.is_finite() {
            return false;
        }
        let mut gmax: f64 = 0.0;
        for i in 0..d {
            let g: f64 = (0..r).map(|k| u[k] * e[k * d + i]).sum();
            gmax = gmax.max(g.abs());
        }
        let tau = 1e-9 * gmax;
        for i in 0..d {
            let g: f64 = (0..r).map(|k| u[k] * e[k * d + i]).sum();
            let (l, h) = if g > tau {
                (hi[i], hi[i])
            } else if g < -tau {
                (lo[i], lo[i])
            } else {
                (lo[i], hi[i])
            };
            self.face_lo[i] = l;
            self.face_hi[i] = h;
        }
        // Householder H = I - 2 v v' / v'v maps u/|u| to -+e_0: its columns 1..r span u-perp.
        let sign = if u[0] >= 0.0 { 1.0 } else { -1.0 };
        for k in 0..r {
            self.house[k] = u[k] / un;
        }
        self.house[0] += sign;
        let vv: f64 = self.house[..r].iter().map(|v| v * v).sum();
        let rows = r - 1;
        for k in 0..rows {
            // Column k + 1 of H: e_{k+1} - 2 v v_{k+1} / v'v.
            let f = 2.0 * self.house[k + 1] / vv;
            let mut t = s_star * y[k + 1];
            for a in 0..r {
                t -= f * self.house[a] * s_star * y[a];
            }
            self.target[k] = t;
            for i in 0..d {
                let mut v = e[(k + 1) * d + i];
                for a in 0..r {
                    v -= f * self.house[a] * e[a * d + i];
                }
                self.face_rows[k * d + i] = v;
            }
        }
        let face_rows = std::mem::take(&mut self.face_rows);
        let face_lo = std::mem::take(&mut self.face_lo);
        let face_hi = std::mem::take(&mut self.face_hi);
        let verdict = self.dual_active_set(&face_rows[..rows * d], rows, c, &face_lo, &face_hi, dq);
        self.face_rows = face_rows;
        self.face_lo = face_lo;
        self.face_hi = face_hi;
        matches!(verdict, Verdict::Solved)
    }

    /// Fallback of [`BoxSolver::on_face`]: the step a little inside `s_star` (the feasible set is
    /// then not a single point), or the task dropped (scale 0) when even that fails.
    #[allow(clippy::too_many_arguments)]
    fn inside(
        &mut self,
        e: &[f64],
        y: &[f64],
        c: &[f64],
        lo: &[f64],
        hi: &[f64],
        s_star: f64,
        dq: &mut [f64],
    ) -> f64 {
        let r = y.len();
        for shrink in [1e-12, 1e-10, 1e-8, 1e-6, 1.0] {
            let s = (s_star * (1.0 - shrink)).max(0.0);
            for k in 0..r {
                self.target[k] = s * y[k];
            }
            if let Verdict::Solved = self.dual_active_set(e, r, c, lo, hi, dq) {
                return s;
            }
        }
        for i in 0..self.d {
            dq[i] = c[i].clamp(lo[i], hi[i]);
        }
        0.0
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

    /// `s* = min(1, min { h(u) : u'y = 1 })` over the vertices where `u'e_i = 0` for r - 1
    /// columns of `E` (module docs).
    fn largest_scale(&mut self, e: &[f64], y: &[f64], lo: &[f64], hi: &[f64]) -> f64 {
        let (d, r) = (self.d, y.len());
        self.u_best[..r].iter_mut().for_each(|v| *v = 0.0);
        let norm = y.iter().map(|v| v * v).sum::<f64>().sqrt();
        if r == 0 || !(norm > 0.0) {
            return 1.0;
        }
        let k = r - 1;
        if k > d {
            return 0.0;
        }
        // The vertices of u'y_unit = 1 (well scaled whatever |y|); h / |y| is then the scale.
        for a in 0..r {
            self.y_unit[a] = y[a] / norm;
        }
        let mut best = f64::INFINITY;
        for (a, s) in self.subset[..k].iter_mut().enumerate() {
            *s = a;
        }
        loop {
            if let Some(h) = self.vertex_support(e, r, lo, hi)
                && h < best
            {
                best = h;
                for a in 0..r {
                    self.u_best[a] = self.system[a * (r + 1) + r];
                }
            }
            // Next k-subset of 0..d in lexicographic order.
            let mut a = k;
            loop {
                if a == 0 {
                    return (best / norm).clamp(0.0, 1.0);
                }
                a -= 1;
                if self.subset[a] < d - k + a {
                    break;
                }
            }
            self.subset[a] += 1;
            for b in (a + 1)..k {
                self.subset[b] = self.subset[b - 1] + 1;
            }
        }
    }

    /// `h(u)` at the vertex `u'e_i = 0` (i in the current subset), `u'y_unit = 1`; None when those
    /// equations are singular.
    fn vertex_support(&mut self, e: &[f64], r: usize, lo: &[f64], hi: &[f64]) -> Option<f64> {
        if r == 3 {
            return self.vertex_support_3(e, lo, hi);
        }
        let d = self.d;
        let w = r + 1;
        let sys = &mut self.system;
        for (row, &i) in self.subset[..r - 1].iter().enumerate() {
            for k in 0..r {
                sys[row * w + k] = e[k * d + i];
            }
            sys[row * w + r] = 0.0;
        }
        sys[(r - 1) * w..(r - 1) * w + r].copy_from_slice(&self.y_unit[..r]);
        sys[(r - 1) * w + r] = 1.0;
        let norm = (0..r * w)
            .filter(|j| j % w != r)
            .fold(0.0f64, |m, j| m.max(sys[j].abs()));
        // Gaussian elimination with partial pivoting on the r x (r + 1) system.
        for col in 0..r {
            let piv = (col..r)
                .max_by(|&a, &b| sys[a * w + col].abs().total_cmp(&sys[b * w + col].abs()))
                .unwrap_or(col);
            if !(sys[piv * w + col].abs() > 1e-12 * norm) {
                return None;
            }
            if piv != col {
                for k in 0..w {
                    sys.swap(piv * w + k, col * w + k);
                }
            }
            for row in (col + 1)..r {
                let f = sys[row * w + col] / sys[col * w + col];
                for k in col..w {
                    sys[row * w + k] -= f * sys[col * w + k];
                }
            }
        }
        for row in (0..r).rev() {
            let mut s = sys[row * w + r];
            for k in (row + 1)..r {
                s -= sys[row * w + k] * sys[k * w + r];
            }
            sys[row * w + r] = s / sys[row * w + row];
        }
        let mut h = 0.0;
        for i in 0..d {
            // The vertex's own columns have u'e_i = 0 by construction; their rounding residue
            // times an infinite bound must not discard the vertex.
            if self.subset[..r - 1].contains(&i) {
                continue;
            }
            let mut ug = 0.0;
            for k in 0..r {
                ug += sys[k * w + r] * e[k * d + i];
            }
            // 0 * inf is 0 here: a joint the vertex does not move adds nothing.
            if ug > 0.0 {
                h += ug * hi[i];
            } else if ug < 0.0 {
                h += ug * lo[i];
            }
        }
        Some(h)
    }

    /// [`BoxSolver::vertex_support`] for three task rows (a position task): the vertex is
    /// `u = (e_i x e_j) / ((e_i x e_j)' y_unit)`, the solution of the same 3 x 3 system in closed
    /// form, refused like it when the system is singular (`|det| <= 1e-12 norm³`, norm the
    /// largest entry of the system); `u` goes where the general path leaves it.
    fn vertex_support_3(&mut self, e: &[f64], lo: &[f64], hi: &[f64]) -> Option<f64> {
        let d = self.d;
        let (i, j) = (self.subset[0], self.subset[1]);
        let a = [e[i], e[d + i], e[2 * d + i]];
        let b = [e[j], e[d + j], e[2 * d + j]];
        let u = [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ];
        let yu = &self.y_unit;
        let det = u[0] * yu[0] + u[1] * yu[1] + u[2] * yu[2];
        let norm = a
            .iter()
            .chain(&b)
            .chain(&yu[..3])
            .fold(0.0f64, |m, v| m.max(v.abs()));
        if !(det.abs() > 1e-12 * norm * norm * norm) {
            return None;
        }
        let u = [u[0] / det, u[1] / det, u[2] / det];
        for (k, &uk) in u.iter().enumerate() {
            self.system[k * 4 + 3] = uk;
        }
        let mut h = 0.0;
        for l in 0..d {
            if l == i || l == j {
                // u'e = 0 by construction (see vertex_support).
                continue;
            }
            let ug = u[0] * e[l] + u[1] * e[d + l] + u[2] * e[2 * d + l];
            // 0 * inf is 0 here: a joint the vertex does not move adds nothing.
            if ug > 0.0 {
                h += ug * hi[l];
            } else if ug < 0.0 {
                h += ug * lo[l];
            }
        }
        Some(h)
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
