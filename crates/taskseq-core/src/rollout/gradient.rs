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
//! Supported: revolute (and continuous) joints, `ik.damping = 0`, the `null_iso` regularization,
//! and steps where `J J'` has full rank; elsewhere [`Objective::evaluate_with_gradient`] says so.
//! Validated against central finite differences (tests/rust/plan_end_to_end.rs).

use nalgebra::{Matrix3, Vector3};

use crate::error::{Error, Result};

use crate::robot::JointKind;
use crate::rollout::cost::Regularization;
use crate::rollout::ik::IkMode;
use crate::rollout::ik::{full_rank_inverse, jjt};
use crate::rollout::objective::Objective;

fn col(j: &[f64], i: usize) -> Vector3<f64> {
    Vector3::new(j[3 * i], j[3 * i + 1], j[3 * i + 2])
}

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
        if self.terms.regularization != Regularization::NullIso {
            return Err(Error::config(
                "ik.regularization",
                "lbfgs's exact gradient needs the null_iso regularization",
            ));
        }
        Ok(())
    }

    /// The objective and its exact gradient with respect to Theta (O x d row-major). Returns
    /// `(+inf, NaN)` when the rollout fails (tracking error above the tolerance, a non-finite value,
    /// or a step where J J' is singular).
    ///
    /// # Panics
    ///
    /// When `theta` is shorter than the problem's parameter count.
    pub fn evaluate_with_gradient(&self, theta: &[f64]) -> (f64, Vec<f64>) {
        let p = &self.problem;
        let t = &self.terms;
        let d = p.dof();
        let nb = p.n_basis;
        let n_steps = p.n_steps();
        let failed = || (f64::INFINITY, vec![f64::NAN; nb * d]);
        let s2 = t.sigma2;
        let mut kin = p.chain.workspace();
        let mut q_prev = p.q0.clone();
        let mut q = vec![0.0; d];
        let mut v = vec![0.0; d];
        // Per step n (index n - 1): F_n (d x d, column-major), g_cur, g_prev, J and B.
        let mut f_all = vec![0.0; (n_steps - 1) * d * d];
        let mut g_cur = vec![0.0; (n_steps - 1) * d];
        let mut g_prev = vec![0.0; (n_steps - 1) * d];
        let mut j_all = vec![0.0; (n_steps - 1) * 3 * d];
        let mut b_all = vec![Matrix3::zeros(); n_steps - 1];
        let mut dj = vec![0.0; 3 * d];
        let mut total = 0.0;
        let mut penalty = 0.0;
        for n in 1..n_steps {
            p.chain.fk_jacobian_unchecked(&q_prev, &mut kin);
            let pos = kin.position;
            if (pos - p.mu_bar[n - 1]).norm() > self.tolerance {
                return failed();
            }
            let jm: Vec<f64> = (0..d)
                .flat_map(|i| {
                    [
                        kin.jacobian[(0, i)],
                        kin.jacobian[(1, i)],
                        kin.jacobian[(2, i)],
                    ]
                })
                .collect();
            let Some((det, b)) = full_rank_inverse(&jjt(&jm, d)) else {
                return failed();
            };
            let r: Vector3<f64> = match p.mode {
                IkMode::ClosedLoop => p.mu_bar[n] - pos,
                IkMode::OpenLoop => p.mu_bar[n] - p.mu_bar[n - 1],
            };
            let phi = &p.phi[n * nb..(n + 1) * nb];
            v.iter_mut().for_each(|x| *x = 0.0);
            for (i, &ph) in phi.iter().enumerate() {
                for jj in 0..d {
                    v[jj] += ph * theta[i * d + jj];
                }
            }
            let jv: Vector3<f64> = (0..d).map(|i| col(&jm, i) * v[i]).sum();
            let u = b * r;
            let w = b * jv;
            for i in 0..d {
                let c = col(&jm, i);
                q[i] = q_prev[i] + c.dot(&u) + p.dt * (v[i] - c.dot(&w));
            }
            if q.iter().any(|x| !x.is_finite()) {
                return failed();
            }
            let sc = StepCost::new(t, n, &q, &jm, &b, det, &mut g_cur[(n - 1) * d..n * d]);
            total += sc.dn;
            let gc = &mut g_cur[(n - 1) * d..n * d];
            if let Some(l) = &self.limits {
                penalty += l.of(&q);
                l.add_gradient(&q, gc);
            }
            // Derivatives through J(q_{n-1}), one joint k at a time.
            let mut st = Step {
                zs: kin.axes(),
                os: kin.origins(),
                pos,
                jm: &jm,
                kmat: &sc.kmat,
                e: &sc.e,
                v: &v,
                x: sc.x,
                b,
                m: sc.m,
                je: sc.je,
                xje: sc.xje,
                bje: sc.bje,
                r,
                jv,
                u,
                w,
                s2,
                dt: p.dt,
                mode: p.mode,
                fcol: &mut f_all[(n - 1) * d * d..n * d * d],
                gp: &mut g_prev[(n - 1) * d..n * d],
            };
            for k in 0..d {
                st.through_jacobian(k, &mut dj);
            }
            j_all[(n - 1) * 3 * d..n * 3 * d].copy_from_slice(&jm);
            b_all[n - 1] = b;
            std::mem::swap(&mut q_prev, &mut q);
        }
        p.chain.fk_unchecked(&q_prev, &mut kin);
        if (kin.position - p.mu_bar[n_steps - 1]).norm() > self.tolerance || !total.is_finite() {
            return failed();
        }
        // Backward pass.
        let grad = backward(p, &f_all, &g_cur, &g_prev, &j_all, &b_all);
        (total + penalty, grad)
    }
}

/// D_n at the new posture and its derivative in q_n (into `gc`), with the intermediate terms the
/// derivatives through J reuse.
struct StepCost {
    dn: f64,
    e: Vec<f64>,
    je: Vector3<f64>,
    kmat: Vec<Vector3<f64>>,
    m: Matrix3<f64>,
    x: Matrix3<f64>,
    xje: Vector3<f64>,
    bje: Vector3<f64>,
}

impl StepCost {
    fn new(
        t: &crate::rollout::cost::CostTerms,
        n: usize,
        q: &[f64],
        jm: &[f64],
        b: &Matrix3<f64>,
        det: f64,
        gc: &mut [f64],
    ) -> StepCost {
        let (d, s2, b) = (q.len(), t.sigma2, *b);
        let mu = &t.mu_mix[n * d..(n + 1) * d];
        let s = &t.s_mix[n * d * d..(n + 1) * d * d];
        let x = t.sbar_inv[n];
        let e: Vec<f64> = (0..d).map(|i| q[i] - mu[i]).collect();
        let e2: f64 = e.iter().map(|v| v * v).sum();
        let je: Vector3<f64> = (0..d).map(|i| col(jm, i) * e[i]).sum();
        // K = S J' (d x 3), row i = sum_c S_ic J_c
        let kmat: Vec<Vector3<f64>> = (0..d)
            .map(|i| (0..d).map(|c| col(jm, c) * s[i * d + c]).sum())
            .collect();
        let mut m = Matrix3::zeros();
        for i in 0..d {
            m += col(jm, i) * kmat[i].transpose();
        }
        let tr_xm = x.component_mul(&m.transpose()).sum();
        let tr_bm = b.component_mul(&m.transpose()).sum();
        let ld = t.ld_sbar[n] - det.ln() + (d as f64 - 3.0) * s2.ln();
        let dn = t.base[n]
            + 0.5
                * (tr_xm
                    + (t.tr_s_mix[n] - tr_bm) / s2
                    + je.dot(&(x * je))
                    + (e2 - je.dot(&(b * je))) / s2
                    + ld);
        let xje = x * je;
        let bje = b * je;
        for i in 0..d {
            let c = col(jm, i);
            gc[i] = c.dot(&xje) + (e[i] - c.dot(&bje)) / s2;
        }
        StepCost {
            dn,
            e,
            je,
            kmat,
            m,
            x,
            xje,
            bje,
        }
    }
}

/// What one forward step knows, for the derivatives through `J(q_{n-1})`.
struct Step<'a> {
    zs: &'a [Vector3<f64>],
    os: &'a [Vector3<f64>],
    pos: Vector3<f64>,
    jm: &'a [f64],
    kmat: &'a [Vector3<f64>],
    e: &'a [f64],
    v: &'a [f64],
    x: Matrix3<f64>,
    b: Matrix3<f64>,
    m: Matrix3<f64>,
    je: Vector3<f64>,
    xje: Vector3<f64>,
    bje: Vector3<f64>,
    r: Vector3<f64>,
    jv: Vector3<f64>,
    u: Vector3<f64>,
    w: Vector3<f64>,
    s2: f64,
    dt: f64,
    mode: IkMode,
    /// F_n (d x d, column-major), written column by column.
    fcol: &'a mut [f64],
    /// dD_n / dq_{n-1}, written entry by entry.
    gp: &'a mut [f64],
}

impl Step<'_> {
    /// Column k of `F_n = dq_n / dq_{n-1}` and `dD_n / dq_{n-1, k}`, through `dJ / dq_k` (written
    /// into the scratch `dj`, 3 x d).
    fn through_jacobian(&mut self, k: usize, dj: &mut [f64]) {
        let st = self;
        let (zs, os, pos, jm, kmat, e, v) = (st.zs, st.os, st.pos, st.jm, st.kmat, st.e, st.v);
        let (x, b, m, je, xje, bje) = (st.x, st.b, st.m, st.je, st.xje, st.bje);
        let (r, jv, u, w, s2) = (st.r, st.jv, st.u, st.w, st.s2);
        let d = e.len();
        let zk = zs[k];
        let jk = col(jm, k);
        for i in 0..d {
            let dji = if i < k {
                zs[i].cross(&jk)
            } else {
                let po = pos - os[i];
                zk.cross(&zs[i]).cross(&po) + zs[i].cross(&zk.cross(&po))
            };
            dj[3 * i] = dji[0];
            dj[3 * i + 1] = dji[1];
            dj[3 * i + 2] = dji[2];
        }
        let mut dj_jt = Matrix3::zeros();
        let mut dj_k = Matrix3::zeros();
        let mut dje = Vector3::zeros();
        let mut djv = Vector3::zeros();
        for i in 0..d {
            let dc = col(dj, i);
            dj_jt += dc * col(jm, i).transpose();
            dj_k += dc * kmat[i].transpose();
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
            IkMode::ClosedLoop => -jk,
            IkMode::OpenLoop => Vector3::zeros(),
        };
        let du = db * r + b * dr;
        let dw = db * jv + b * djv;
        let fk = &mut st.fcol[k * d..(k + 1) * d];
        for i in 0..d {
            let c = col(jm, i);
            let dc = col(dj, i);
            fk[i] = if i == k { 1.0 } else { 0.0 } + dc.dot(&u) + c.dot(&du)
                - st.dt * (dc.dot(&w) + c.dot(&dw));
        }
    }
}

/// The backward pass: `a_n = dD_n/dq_n + dD_{n+1}/dq_n + F_{n+1}' a_{n+1}` from the last step
/// down, and `dJ/dTheta[o, :] += dt Phi_{n,o} P_N a_n`.
fn backward(
    p: &crate::rollout::ik::IkProblem,
    f_all: &[f64],
    g_cur: &[f64],
    g_prev: &[f64],
    j_all: &[f64],
    b_all: &[Matrix3<f64>],
) -> Vec<f64> {
    let (d, nb, n_steps) = (p.dof(), p.n_basis, p.n_steps());
    let mut grad = vec![0.0; nb * d];
    let mut a_next = vec![0.0; d]; // a_{n+1}
    let mut a = vec![0.0; d];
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
        // P_N a = a - J' B J a, with J, B of step n.
        let jm = &j_all[idx * 3 * d..(idx + 1) * 3 * d];
        let ja: Vector3<f64> = (0..d).map(|i| col(jm, i) * a[i]).sum();
        let bja = b_all[idx] * ja;
        let phi = &p.phi[n * nb..(n + 1) * nb];
        for i in 0..d {
            let pa = a[i] - col(jm, i).dot(&bja);
            for (o, &ph) in phi.iter().enumerate() {
                grad[o * d + i] += p.dt * ph * pa;
            }
        }
        std::mem::swap(&mut a_next, &mut a);
    }
    grad
}
