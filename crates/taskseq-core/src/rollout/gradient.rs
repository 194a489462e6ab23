//! The exact gradient of the objective with respect to Theta, by the adjoint of the rollout.
//!
//! The rollout is `q_n = f_n(q_{n-1}, Theta) = q + J' B r + dt (I - J' B J) v_n` with
//! `J = J(q_{n-1})`, `B = inv(J J')`, `r = mu_bar_n - FK(q)` (closed loop) or `mu_bar_n - mu_bar_{n-1}`
//! (open loop), `v_n = Theta' Phi_n`; the cost is `sum_n D_n(q_n, J(q_{n-1}))` (+ the limit term).
//! The forward pass stores, per step, `F_n = df_n/dq_{n-1}` (d x d), `dD_n/dq_n` and
//! `dD_n/dq_{n-1}` (through J), all in closed form from the analytic derivative of the Jacobian of
//! a revolute chain: for joint k and column i, `dJ_i/dq_k = z_i x J_k` when i < k and
//! `(z_k x z_i) x (p - o_i) + z_i x (z_k x (p - o_i))` when i >= k. The backward pass accumulates
//! `a_n = dJ/dq_n = dD_n/dq_n + dD_{n+1}/dq_n + F_{n+1}' a_{n+1}` and
//! `dJ/dTheta[i, :] = sum_n dt Phi_{n,i} P_N a_n`.
//!
//! Pose problems (M = 6) add the angular rows: `dz_i/dq_k = z_k x z_i` when i >= k, else 0; and
//! the closed-loop orientation error `r_w = Log_{R(q)}(R_ref)` moves with the tip as
//! `dr_w/dq = -J_r^-1(r_w) J_w` (the right Jacobian, since the tip's perturbation `Exp(J_w dq) R`
//! enters `R_ref R'` on the right; docs/METHOD.md 7.5).
//!
//! Supported: revolute (and continuous) joints, `ik.damping = 0`, the `null_iso` regularization,
//! and steps where `J J'` has full rank; elsewhere [`Objective::evaluate_with_gradient`] says so.
//! Validated against central finite differences (tests/rust/plan_end_to_end.rs).

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

use crate::error::{Error, Result};

use crate::math::so3;
use crate::robot::JointKind;
use crate::rollout::bounds::JointBounds;
use crate::rollout::cost::{CostTerms, Regularization};
use crate::rollout::hard::{HardStep, hold_box};
use crate::rollout::ik::{IkMode, IkProblem, StepGeometry, decompose, ik_step, null_velocity};
use crate::rollout::objective::{Objective, Terms};
use crate::rollout::space::{Dim, TaskSpace, col};

impl Objective {
    /// Checks that the exact gradient is available for this objective.
    pub fn gradient_supported(&self) -> Result<()> {
        if self
            .problem
            .chain
            .kinds()
            .iter()
            .any(|k| *k != JointKind::Revolute)
        {
            return Err(Error::config(
                "optimizer.method",
                "lbfgs needs a chain of revolute (or continuous) joints",
            ));
        }
        if self.problem.damping != 0.0 {
            return Err(Error::config(
                "ik.damping",
                "lbfgs's exact gradient needs ik.damping = 0",
            ));
        }
        if self.terms.regularization() != Regularization::NullIso {
            return Err(Error::config(
                "ik.regularization",
                "lbfgs's exact gradient needs the null_iso regularization",
            ));
        }
        Ok(())
    }

    /// The objective and its exact gradient with respect to Theta (O x d row-major). Returns
    /// `(+inf, NaN)` when the rollout fails (tracking or orientation error above its tolerance, a
    /// non-finite value, or a step where J J' is singular).
    ///
    /// The forward pass runs the rollout's own step ([`crate::rollout::ik`]: the same J J' gate,
    /// pseudo-inverse and update) and the cost's own D_n (the one null_iso formula `CostTerms::step_cost` uses), so the
    /// value returned is the value [`Objective::evaluate`] computes, to the last bit.
    ///
    /// # Panics
    ///
    /// When `theta` is shorter than the problem's parameter count.
    pub fn evaluate_with_gradient(&self, theta: &[f64]) -> (f64, Vec<f64>) {
        match &self.terms {
            Terms::Position(t) => self.gradient_in(t, theta),
            Terms::Pose(t) => self.gradient_in(t, theta),
        }
    }

    fn gradient_in<const M: usize>(&self, terms: &CostTerms<M>, theta: &[f64]) -> (f64, Vec<f64>)
    where
        Dim<M>: TaskSpace<M>,
    {
        let p = &self.problem;
        let (d, nb, n_steps) = (p.dof(), p.n_basis, p.n_steps());
        let failed = || (f64::INFINITY, vec![f64::NAN; nb * d]);
        let mut fw = Forward::<M>::new(p, n_steps, d);
        let mut total = 0.0;
        let mut penalty = 0.0;
        for n in 1..n_steps {
            let Some(dn) = fw.step(self, terms, theta, n) else {
                return failed();
            };
            total += dn;
            if let Some(l) = &self.limits {
                penalty += l.of(&fw.q);
                l.add_gradient(&fw.q, &mut fw.g_cur[(n - 1) * d..n * d]);
            }
            std::mem::swap(&mut fw.q_prev, &mut fw.q);
        }
        p.chain.fk_unchecked(&fw.q_prev, &mut fw.kin);
        if (fw.kin.position - p.mu_bar[n_steps - 1]).norm() > self.tolerance
            || p.orientation_error::<M>(n_steps - 1, Dim::<M>::tip(&fw.kin).as_ref())
                .is_some_and(|a| a > self.orientation_tolerance)
            || !total.is_finite()
        {
            return failed();
        }
        let grad = backward::<M>(p, &fw);
        (total + penalty, grad)
    }
}

/// The forward pass's state and what it stores per step n (index n - 1) for the backward pass:
/// `F_n` (d x d, column-major), `dD_n/dq_n`, `dD_n/dq_{n-1}`, J and `B = inv(J J')`.
struct Forward<const M: usize> {
    kin: crate::robot::Workspace,
    geo: StepGeometry<M>,
    q_prev: Vec<f64>,
    q: Vec<f64>,
    v: Vec<f64>,
    e: Vec<f64>,
    /// `J S_mix` as the cost leaves it (M x d, row-major).
    js: Vec<f64>,
    /// The same, column-major, for the per-column reads of the backward terms.
    js_cols: Vec<f64>,
    dj: Vec<f64>,
    f_all: Vec<f64>,
    g_cur: Vec<f64>,
    g_prev: Vec<f64>,
    j_all: Vec<f64>,
    b_all: Vec<SMatrix<f64, M, M>>,
    /// Hard limits: the step's scratch, `Δq_{n-1}` before the step, the saturated step's terms,
    /// and per step the index of its `(K, s_a)` in `k_all`/`sa_all` when it was saturated.
    hard: HardStep,
    dq_before: Vec<f64>,
    pin: Pinned<M>,
    saturated: Vec<Option<usize>>,
    k_all: Vec<f64>,
    sa_all: Vec<f64>,
}

/// A saturated step with the task kept whole (docs/METHOD.md 9.5): the pinned joints P at the
/// sides `b_P` of their box, the free ones F, and
/// `Δq = c - K (c - b)` with `K = (I - W J' B_F J) D_P`, `W = diag(F)`, `D_P = diag(P)`,
/// `B_F = inv(J W J')`.
struct Pinned<const M: usize> {
    pinned: Vec<bool>,
    /// K (d x d, column-major; the columns of free joints are 0).
    k: Vec<f64>,
    /// `d b / d q_{n-1}` of each pinned joint's side (through q and through `Δq_{n-1}`), and
    /// `d b / d Δq_{n-1}` alone (the step before's share).
    s_total: Vec<f64>,
    s_acc: Vec<f64>,
    /// `e = D_P (c - b)`, `h = W J' z` with `z = B_F J e`.
    e: Vec<f64>,
    h: Vec<f64>,
    z: SVector<f64, M>,
    bf: SMatrix<f64, M, M>,
    /// Scratch: `dJ' z` and a column of F.
    g: Vec<f64>,
    x: Vec<f64>,
}

impl<const M: usize> Pinned<M>
where
    Dim<M>: TaskSpace<M>,
{
    fn new(d: usize) -> Self {
        Pinned {
            pinned: vec![false; d],
            k: vec![0.0; d * d],
            s_total: vec![0.0; d],
            s_acc: vec![0.0; d],
            e: vec![0.0; d],
            h: vec![0.0; d],
            z: SVector::zeros(),
            bf: SMatrix::zeros(),
            g: vec![0.0; d],
            x: vec![0.0; d],
        }
    }

    /// The terms of a saturated step from the unconstrained step `c`, the constrained one `dq`,
    /// its box (from `q_prev` after `dq_before`) and J. False when the free joints' `J W J'` is
    /// singular (the gradient is then not available).
    #[allow(clippy::too_many_arguments)]
    fn prepare(
        &mut self,
        b: &JointBounds,
        q_prev: &[f64],
        dq_before: &[f64],
        c: &[f64],
        dq: &[f64],
        j: &[f64],
    ) -> bool {
        let d = c.len();
        let mut a = SMatrix::<f64, M, M>::zeros();
        let mut je = SVector::<f64, M>::zeros();
        for i in 0..d {
            let side = b.joint_box(i, q_prev[i], dq_before[i]);
            let at = if dq[i] == side.lo.value {
                Some(side.lo)
            } else if dq[i] == side.hi.value {
                Some(side.hi)
            } else {
                None
            };
            self.pinned[i] = at.is_some();
            let ci = col::<M>(j, i);
            match at {
                Some(s) => {
                    self.s_total[i] = s.dq + s.ddq;
                    self.s_acc[i] = s.ddq;
                    self.e[i] = c[i] - dq[i];
                    je += ci * self.e[i];
                }
                None => {
                    self.s_total[i] = 0.0;
                    self.s_acc[i] = 0.0;
                    self.e[i] = 0.0;
                    a += ci * ci.transpose();
                }
            }
        }
        let Some((_, bf)) = Dim::<M>::full_rank(&a) else {
            return false;
        };
        self.bf = bf;
        self.z = bf * je;
        for i in 0..d {
            self.h[i] = if self.pinned[i] {
                0.0
            } else {
                col::<M>(j, i).dot(&self.z)
            };
        }
        for p in 0..d {
            let kp = &mut self.k[p * d..(p + 1) * d];
            if !self.pinned[p] {
                kp.iter_mut().for_each(|x| *x = 0.0);
                continue;
            }
            let bjp = bf * col::<M>(j, p);
            for i in 0..d {
                kp[i] = if i == p {
                    1.0
                } else if self.pinned[i] {
                    0.0
                } else {
                    -col::<M>(j, i).dot(&bjp)
                };
            }
        }
        true
    }
}

impl<const M: usize> Pinned<M> {
    /// Column k of the saturated step's `F_n = dq_n / dq_{n-1}` from the unconstrained step's
    /// (`fk`, overwritten) and `dJ / dq_k` (`dj`, M x d):
    /// `F e_k = e_k + T (F_c e_k - e_k) + K e_k s_k - (dK / dq_k) e` with `T = I - K`.
    fn correct_column(&mut self, k: usize, j: &[f64], dj: &[f64], fk: &mut [f64]) {
        let d = fk.len();
        // x = F_c e_k - e_k, then T x = x - K x.
        for i in 0..d {
            self.x[i] = fk[i] - if i == k { 1.0 } else { 0.0 };
        }
        let mut t1 = SVector::<f64, M>::zeros();
        let mut t2 = SVector::<f64, M>::zeros();
        for i in 0..d {
            let dc = col::<M>(dj, i);
            self.g[i] = dc.dot(&self.z);
            t2 += dc * (self.e[i] - self.h[i]);
            if !self.pinned[i] {
                t1 += col::<M>(j, i) * self.g[i];
            }
        }
        let u = self.bf * (t2 - t1);
        for i in 0..d {
            fk[i] = if i == k { 1.0 } else { 0.0 } + self.x[i];
        }
        for p in 0..d {
            if !self.pinned[p] {
                continue;
            }
            let kp = &self.k[p * d..(p + 1) * d];
            let w = self.s_total[p] * f64::from(u8::from(p == k)) - self.x[p];
            for i in 0..d {
                fk[i] += kp[i] * w;
            }
        }
        for i in 0..d {
            if !self.pinned[i] {
                // - (dK/dq_k) e = W ((I - J' B_F J W) dJ' z + J' B_F dJ (e - h))
                fk[i] += self.g[i] + col::<M>(j, i).dot(&u);
            }
        }
    }
}

impl<const M: usize> Forward<M>
where
    Dim<M>: TaskSpace<M>,
{
    fn new(p: &IkProblem, n_steps: usize, d: usize) -> Forward<M> {
        Forward {
            kin: p.chain.workspace(),
            geo: StepGeometry::new(d),
            q_prev: p.q0.clone(),
            q: vec![0.0; d],
            v: vec![0.0; d],
            e: vec![0.0; d],
            js: vec![0.0; M * d],
            js_cols: vec![0.0; M * d],
            dj: vec![0.0; M * d],
            f_all: vec![0.0; (n_steps - 1) * d * d],
            g_cur: vec![0.0; (n_steps - 1) * d],
            g_prev: vec![0.0; (n_steps - 1) * d],
            j_all: vec![0.0; (n_steps - 1) * M * d],
            b_all: vec![SMatrix::zeros(); n_steps - 1],
            hard: HardStep::starting(d, &p.dq0),
            dq_before: vec![0.0; d],
            pin: Pinned::new(d),
            saturated: vec![None; n_steps - 1],
            k_all: Vec::new(),
            sa_all: Vec::new(),
        }
    }

    /// Hard limits after the unconstrained step n: the rollout's box step, and for a saturated
    /// one the terms of its derivative, stored for the backward pass. Some(whether it saturated);
    /// None when the step has no gradient (a scaled task, or free joints that cannot hold it).
    fn hold_box(&mut self, p: &IkProblem, n: usize) -> Option<bool> {
        let Some(b) = &p.bounds else {
            return Some(false);
        };
        let d = p.dof();
        self.dq_before.copy_from_slice(&self.hard.dq_prev);
        let Some(step) = hold_box(b, &self.geo, &mut self.hard, &self.q_prev, &mut self.q) else {
            return Some(false);
        };
        // A scaled task has no gradient here; a saturated step is differentiated with its pinned
        // joints fixed (docs/METHOD.md 9.5).
        let (c, dq) = (&self.hard.c, &self.hard.dq);
        if step.scale < 1.0
            || !self
                .pin
                .prepare(b, &self.q_prev, &self.dq_before, c, dq, &self.geo.j)
        {
            return None;
        }
        self.saturated[n - 1] = Some(self.sa_all.len() / d);
        self.k_all.extend_from_slice(&self.pin.k);
        self.sa_all.extend_from_slice(&self.pin.s_acc);
        Some(true)
    }

    /// Step n: q_n from q_{n-1}, D_n, and the derivatives the backward pass needs. None when the
    /// tracking (or orientation) error exceeds its tolerance, J J' is near-singular or q_n is not
    /// finite.
    fn step(&mut self, obj: &Objective, t: &CostTerms<M>, theta: &[f64], n: usize) -> Option<f64> {
        let p = &obj.problem;
        let d = p.dof();
        let nb = p.n_basis;
        p.chain.fk_jacobian_unchecked(&self.q_prev, &mut self.kin);
        let pos = self.kin.position;
        if (pos - p.mu_bar[n - 1]).norm() > obj.tolerance {
            return None;
        }
        let tip = Dim::<M>::tip(&self.kin);
        if p.orientation_error::<M>(n - 1, tip.as_ref())
            .is_some_and(|a| a > obj.orientation_tolerance)
        {
            return None;
        }
        Dim::<M>::fill_jacobian(&self.kin, &mut self.geo.j);
        decompose(&mut self.geo, d, 0.0);
        if self.geo.eigen_path {
            return None;
        }
        let r = p.residual::<M>(n, &self.kin, tip.as_ref());
        // dr_w/dq = -J_r^-1(r_w) J_w for the closed-loop orientation error.
        let rot = (M == 6 && p.mode == IkMode::ClosedLoop)
            .then(|| so3::left_jacobian_inv(&Vector3::new(r[3], r[4], r[5])).transpose());
        null_velocity(&p.phi[n * nb..(n + 1) * nb], theta, &mut self.v);
        if !ik_step(&self.geo, &r, &self.v, p.dt, &self.q_prev, &mut self.q) {
            return None;
        }
        let pinned = self.hold_box(p, n)?;
        let sc = t.null_iso_step(n, &self.q, &self.geo, &mut self.js);
        for (i, c) in self.js_cols.chunks_exact_mut(M).enumerate() {
            for (a, v) in c.iter_mut().enumerate() {
                *v = self.js[a * d + i];
            }
        }
        let jm = &self.geo.j;
        let b = self.geo.a_pinv;
        let mu = &t.mu_mix[n * d..(n + 1) * d];
        let (xje, bje) = (sc.x * sc.je, b * sc.je);
        let gc = &mut self.g_cur[(n - 1) * d..n * d];
        for i in 0..d {
            self.e[i] = self.q[i] - mu[i];
            let c = col::<M>(jm, i);
            gc[i] = c.dot(&xje) + (self.e[i] - c.dot(&bje)) / t.sigma2;
        }
        let jv: SVector<f64, M> = (0..d).map(|i| col::<M>(jm, i) * self.v[i]).sum();
        let mut st = Step {
            zs: self.kin.axes(),
            os: self.kin.origins(),
            pos,
            jm,
            js: &self.js_cols,
            e: &self.e,
            v: &self.v,
            x: sc.x,
            b,
            m: sc.m,
            je: sc.je,
            xje,
            bje,
            r,
            jv,
            u: b * r,
            w: b * jv,
            s2: t.sigma2,
            dt: p.dt,
            mode: p.mode,
            rot,
            fcol: &mut self.f_all[(n - 1) * d * d..n * d * d],
            gp: &mut self.g_prev[(n - 1) * d..n * d],
            pin: pinned.then_some(&mut self.pin),
        };
        for k in 0..d {
            st.through_jacobian(k, &mut self.dj);
        }
        self.j_all[(n - 1) * M * d..n * M * d].copy_from_slice(jm);
        self.b_all[n - 1] = b;
        Some(sc.dn)
    }
}

/// What one forward step knows, for the derivatives through `J(q_{n-1})`.
struct Step<'a, const M: usize> {
    zs: &'a [Vector3<f64>],
    os: &'a [Vector3<f64>],
    pos: Vector3<f64>,
    jm: &'a [f64],
    /// `J S_mix` (M x d, column-major); column i is `(S_mix J')_i` since S_mix is symmetric.
    js: &'a [f64],
    e: &'a [f64],
    v: &'a [f64],
    x: SMatrix<f64, M, M>,
    b: SMatrix<f64, M, M>,
    m: SMatrix<f64, M, M>,
    je: SVector<f64, M>,
    xje: SVector<f64, M>,
    bje: SVector<f64, M>,
    r: SVector<f64, M>,
    jv: SVector<f64, M>,
    u: SVector<f64, M>,
    w: SVector<f64, M>,
    s2: f64,
    dt: f64,
    mode: IkMode,
    /// Pose problems in closed loop: `J_r^-1(r_w)`, with `dr_w/dq_k = -J_r^-1(r_w) J_w,k`.
    rot: Option<Matrix3<f64>>,
    /// F_n (d x d, column-major), written column by column.
    fcol: &'a mut [f64],
    /// dD_n / dq_{n-1}, written entry by entry.
    gp: &'a mut [f64],
    /// A saturated step's terms, which correct each column of F_n.
    pin: Option<&'a mut Pinned<M>>,
}

impl<const M: usize> Step<'_, M> {
    /// Column k of `F_n = dq_n / dq_{n-1}` and `dD_n / dq_{n-1, k}`, through `dJ / dq_k` (written
    /// into the scratch `dj`, M x d).
    fn through_jacobian(&mut self, k: usize, dj: &mut [f64]) {
        let st = self;
        let (zs, os, pos, jm, js, e, v) = (st.zs, st.os, st.pos, st.jm, st.js, st.e, st.v);
        let (x, b, m, je, xje, bje) = (st.x, st.b, st.m, st.je, st.xje, st.bje);
        let (r, jv, u, w, s2) = (st.r, st.jv, st.u, st.w, st.s2);
        let d = e.len();
        let zk = zs[k];
        let jk = col::<M>(jm, k);
        let jk_p = Vector3::new(jk[0], jk[1], jk[2]);
        for i in 0..d {
            let dji = if i < k {
                zs[i].cross(&jk_p)
            } else {
                let po = pos - os[i];
                zk.cross(&zs[i]).cross(&po) + zs[i].cross(&zk.cross(&po))
            };
            dj[M * i..M * i + 3].copy_from_slice(dji.as_slice());
            if M == 6 {
                let dz = if i < k {
                    Vector3::zeros()
                } else {
                    zk.cross(&zs[i])
                };
                dj[M * i + 3..M * i + 6].copy_from_slice(dz.as_slice());
            }
        }
        let mut dj_jt = SMatrix::<f64, M, M>::zeros();
        let mut dj_k = SMatrix::<f64, M, M>::zeros();
        let mut dje = SVector::<f64, M>::zeros();
        let mut djv = SVector::<f64, M>::zeros();
        for i in 0..d {
            let dc = col::<M>(dj, i);
            dj_jt += dc * col::<M>(jm, i).transpose();
            dj_k += dc * col::<M>(js, i).transpose();
            dje += dc * e[i];
            djv += dc * v[i];
        }
        let da = dj_jt + dj_jt.transpose();
        let db = -(b * da * b);
        // dD_n / dq_{n-1, k}
        let d_tr_xm = 2.0 * x.component_mul(&dj_k.transpose()).sum();
        let d_tr_bm =
            db.component_mul(&m.transpose()).sum() + 2.0 * b.component_mul(&dj_k.transpose()).sum();
        let d_quad_x = 2.0 * dje.dot(&xje);
        let d_quad_b = 2.0 * dje.dot(&bje) + je.dot(&(db * je));
        let d_ld_a = 2.0 * b.component_mul(&dj_jt.transpose()).sum();
        st.gp[k] = 0.5 * (d_tr_xm - d_tr_bm / s2 + d_quad_x - d_quad_b / s2 - d_ld_a);
        // Column k of F_n = dq_n / dq_{n-1}.
        let dr = match st.mode {
            IkMode::ClosedLoop => {
                let mut dr = -jk;
                if let Some(g) = st.rot {
                    let dw = g * Vector3::new(jk[3], jk[4], jk[5]);
                    for a in 0..3 {
                        dr[3 + a] = -dw[a];
                    }
                }
                dr
            }
            IkMode::OpenLoop => SVector::zeros(),
        };
        let du = db * r + b * dr;
        let dw = db * jv + b * djv;
        let fk = &mut st.fcol[k * d..(k + 1) * d];
        for i in 0..d {
            let c = col::<M>(jm, i);
            let dc = col::<M>(dj, i);
            fk[i] = if i == k { 1.0 } else { 0.0 } + dc.dot(&u) + c.dot(&du)
                - st.dt * (dc.dot(&w) + c.dot(&dw));
        }
        if let Some(pin) = st.pin.as_deref_mut() {
            pin.correct_column(k, jm, dj, fk);
        }
    }
}

/// The backward pass: `a_n = dD_n/dq_n + dD_{n+1}/dq_n + F_{n+1}' a_{n+1} + G_{n+2}' a_{n+2}`
/// from the last step down, and `dJ/dTheta[o, :] += dt Phi_{n,o} P_N T_n' a_n`. For a saturated
/// step `T_n = I - K_n` and `G_n = dq_n / dq_{n-2} = -K_n diag(s_a)` (a pinned joint whose side is
/// its acceleration bound moves with `Δq_{n-1}`); elsewhere `T_n = I` and `G_n = 0`.
fn backward<const M: usize>(p: &IkProblem, fw: &Forward<M>) -> Vec<f64> {
    let (d, nb, n_steps) = (p.dof(), p.n_basis, p.n_steps());
    let (f_all, g_cur, g_prev, j_all, b_all) =
        (&fw.f_all, &fw.g_cur, &fw.g_prev, &fw.j_all, &fw.b_all);
    let mut grad = vec![0.0; nb * d];
    let mut a_next2 = vec![0.0; d]; // a_{n+2}
    let mut a_next = vec![0.0; d]; // a_{n+1}
    let mut a = vec![0.0; d];
    let mut ta = vec![0.0; d];
    for n in (1..n_steps).rev() {
        let idx = n - 1;
        a.copy_from_slice(&g_cur[idx * d..(idx + 1) * d]);
        if n + 1 < n_steps {
            let f_next = &f_all[n * d * d..(n + 1) * d * d]; // F_{n+1}
            let gp_next = &g_prev[n * d..(n + 1) * d];
            for i in 0..d {
                // (F' a)_i = column i of F dotted with a
                let fcol = &f_next[i * d..(i + 1) * d];
                a[i] += gp_next[i] + fcol.iter().zip(&a_next).map(|(f, x)| f * x).sum::<f64>();
            }
        }
        if n + 2 < n_steps
            && let Some(s) = fw.saturated[n + 1]
        {
            // G_{n+2}' a_{n+2} = -diag(s_a) K' a_{n+2}
            let (k, sa) = (
                &fw.k_all[s * d * d..(s + 1) * d * d],
                &fw.sa_all[s * d..(s + 1) * d],
            );
            for i in 0..d {
                if sa[i] != 0.0 {
                    let kcol = &k[i * d..(i + 1) * d];
                    a[i] -= sa[i] * kcol.iter().zip(&a_next2).map(|(x, y)| x * y).sum::<f64>();
                }
            }
        }
        // T_n' a
        ta.copy_from_slice(&a);
        if let Some(s) = fw.saturated[idx] {
            let k = &fw.k_all[s * d * d..(s + 1) * d * d];
            for i in 0..d {
                let kcol = &k[i * d..(i + 1) * d];
                ta[i] -= kcol.iter().zip(&a).map(|(x, y)| x * y).sum::<f64>();
            }
        }
        // P_N T' a = T' a - J' B J T' a, with J, B of step n.
        let jm = &j_all[idx * M * d..(idx + 1) * M * d];
        let ja: SVector<f64, M> = (0..d).map(|i| col::<M>(jm, i) * ta[i]).sum();
        let bja = b_all[idx] * ja;
        let phi = &p.phi[n * nb..(n + 1) * nb];
        for i in 0..d {
            let pa = ta[i] - col::<M>(jm, i).dot(&bja);
            for (o, &ph) in phi.iter().enumerate() {
                grad[o * d + i] += p.dt * ph * pa;
            }
        }
        std::mem::swap(&mut a_next2, &mut a_next);
        std::mem::swap(&mut a_next, &mut a);
    }
    grad
}
