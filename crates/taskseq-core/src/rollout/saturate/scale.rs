//! The scaled step of a [`BoxSolver`] (docs/METHOD.md 9.2): the largest task scale `s*` by the
//! dual of its LP (the support function of the reachable zonotope, minimized over its vertices),
//! and the step at `s*` on the face of the box its dual vertex supports.

use super::{BoxSolver, Verdict};

impl BoxSolver {
    /// The step at the largest scale `s_star` on the face of the box its dual vertex `u*`
    /// supports (docs/METHOD.md 9.2): every joint with `u*'e_i != 0` is pinned at the bound that
    /// maximizes `u*'E dq`, and the task rows are taken in the complement of `u*` (where they stay
    /// consistent whatever the rounding of `s_star`). False when that reduced problem fails.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn on_face(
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
    pub(super) fn inside(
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

    /// `s* = min(1, min { h(u) : u'y = 1 })` over the vertices where `u'e_i = 0` for r - 1
    /// columns of `E` (module docs).
    pub(super) fn largest_scale(&mut self, e: &[f64], y: &[f64], lo: &[f64], hi: &[f64]) -> f64 {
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
