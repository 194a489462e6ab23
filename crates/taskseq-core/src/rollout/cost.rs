//! The corrected variational-KL cost of a rollout (docs/METHOD.md 3.5-3.6).
//!
//! `J_KL(Theta) = sum_{n=1..N-1} D_n`, `D_n = sum_k pi_k [LSE_k'(ln pi_k' - KL(q_k^J || q_k'^J)) +
//! KL(q_k^J || N(q_n, Sigma^C_n))]`. Because KL against a Gaussian is linear in the mixture's
//! second moments, `sum_k pi_k KL(q_k^J || N(q_n, S)) = KL(N(mu_mix, S_mix) || N(q_n, S)) +
//! 0.5 (ld S_mix - sum_k pi_k ld Sigma_k^J)` exactly, so a step costs one Gaussian KL against the
//! moment-matched joint mixture, whatever K is. Everything that does not depend on Theta — the LSE
//! terms, `mu_mix`, `S_mix`, `inv(Sigma_bar)`, log-determinants — is precomputed once in
//! [`CostTerms`].
//!
//! `Sigma^C_n = Jp Sigma_bar_n Jp' + sigma_n^2 P_N` is never formed: with the decomposition of
//! `A = J J'` from the IK step, `inv(Sigma^C) = J' X J + P_N / sigma_n^2` with `X = W inv(Sigma_bar) W`,
//! `W = I + delta^2 A^+` (`X = inv(Sigma_bar)` for delta = 0) and `ld(Sigma^C) = ld(Sigma_bar) + ld(A)
//! - 2 ld(A + delta^2 I) + (d - 3) ln sigma_n^2`; on the rank-deficient path the same formulas hold on
//! the kept eigen-directions of A. The `jitter` regularization (`+ 1e-6 I`) uses Woodbury's identity.

use nalgebra::{DMatrix, DVector, Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::math::gaussian::{Gaussian, cholesky_lower, log_det_from_chol};
use crate::math::inverse_sym3;
use crate::math::log_sum_exp;
use crate::rollout::ik::StepGeometry;

/// `ik.regularization`: how the rank-3 joint covariance `Jp S Jp'` is made invertible (docs/METHOD.md 3.5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Regularization {
    /// `+ sigma_n^2 P_N` (default).
    #[default]
    NullIso,
    /// `+ 1e-6 I`.
    Jitter,
}

/// Epsilon of the `jitter` regularization.
pub const JITTER_EPS: f64 = 1e-6;

/// Theta-independent parts of the cost, per grid point.
#[derive(Debug, Clone)]
pub struct CostTerms {
    pub(crate) d: usize,
    pub(crate) sigma2: f64,
    pub(crate) damping: f64,
    pub(crate) regularization: Regularization,
    pub(crate) sbar: Vec<Matrix3<f64>>,
    pub(crate) sbar_inv: Vec<Matrix3<f64>>,
    pub(crate) sbar_chol: Vec<Matrix3<f64>>,
    pub(crate) ld_sbar: Vec<f64>,
    pub(crate) mu_mix: Vec<f64>,
    pub(crate) s_mix: Vec<f64>,
    pub(crate) tr_s_mix: Vec<f64>,
    pub(crate) base: Vec<f64>,
}

/// The joint references of the K tasks at one grid point (built on demand, one step at a time,
/// so that precomputing the cost never holds a second copy of every reference).
#[derive(Debug, Clone)]
pub struct JointReferences {
    /// Activations pi_k (sum 1).
    pub weights: Vec<f64>,
    /// Means mu_k^J.
    pub means: Vec<DVector<f64>>,
    /// Covariances Sigma_k^J.
    pub covariances: Vec<DMatrix<f64>>,
}

/// One null_iso step's D_n and the intermediate terms of its formula (docs/METHOD.md 3.5).
#[derive(Debug, Clone, Copy)]
pub(crate) struct NullIsoStep {
    /// D_n.
    pub(crate) dn: f64,
    /// `J e`, `e = q_n - mu_mix`.
    pub(crate) je: Vector3<f64>,
    /// `M = J S_mix J'`.
    pub(crate) m: Matrix3<f64>,
    /// X, with `inv(Sigma^C) = J' X J + P_N / sigma^2`.
    pub(crate) x: Matrix3<f64>,
    /// The null-space quadratic term came out negative by rounding and was clamped to 0.
    pub(crate) clamped: bool,
}

impl CostTerms {
    /// Precomputes the cost terms from the blended Cartesian covariances `sbar[n]` and a closure
    /// giving the joint references at grid point n.
    pub fn new(
        sbar: &[Matrix3<f64>],
        joint_refs: impl Fn(usize) -> JointReferences,
        d: usize,
        sigma2: f64,
        damping: f64,
        regularization: Regularization,
    ) -> Result<Self> {
        let n_steps = sbar.len();
        let mut t = CostTerms {
            d,
            sigma2,
            damping,
            regularization,
            sbar: sbar.to_vec(),
            sbar_inv: Vec::with_capacity(n_steps),
            sbar_chol: Vec::with_capacity(n_steps),
            ld_sbar: Vec::with_capacity(n_steps),
            mu_mix: Vec::with_capacity(n_steps * d),
            s_mix: Vec::with_capacity(n_steps * d * d),
            tr_s_mix: Vec::with_capacity(n_steps),
            base: Vec::with_capacity(n_steps),
        };
        for (n, s) in sbar.iter().enumerate() {
            let sd = DMatrix::from_fn(3, 3, |i, j| s[(i, j)]);
            let l = cholesky_lower(
                &sd,
                &format!("blended Cartesian covariance at grid step {n}"),
            )?;
            t.ld_sbar.push(log_det_from_chol(&l));
            t.sbar_chol.push(Matrix3::from_fn(|i, j| l[(i, j)]));
            t.sbar_inv.push(inverse_sym3(s, s.determinant()));
            let refs = joint_refs(n);
            let gs: Vec<Option<Gaussian>> = refs
                .weights
                .iter()
                .enumerate()
                .map(|(k, &w)| {
                    if w > 0.0 {
                        Gaussian::new(refs.means[k].clone(), refs.covariances[k].clone()).map(Some).map_err(|e| match e {
                            Error::NotPositiveDefinite { hint, .. } => Error::NotPositiveDefinite {
                                context: format!("joint reference covariance of task {k} at grid step {n}"),
                                hint,
                            },
                            other => other,
                        })
                    } else {
                        Ok(None)
                    }
                })
                .collect::<Result<_>>()?;
            let mut base = -0.5 * d as f64;
            let mut terms = Vec::with_capacity(gs.len());
            for (k, gk) in gs.iter().enumerate() {
                let Some(gk) = gk else { continue };
                terms.clear();
                for (kk, gkk) in gs.iter().enumerate() {
                    if let Some(gkk) = gkk {
                        terms.push(refs.weights[kk].ln() - gk.kl(gkk)?);
                    }
                }
                base += refs.weights[k] * (log_sum_exp(&terms) - 0.5 * gk.log_det());
            }
            let (mu, sm) = crate::sequence::blend::mixture_moments(
                &refs.means,
                &refs.covariances,
                &refs.weights,
            );
            t.mu_mix.extend_from_slice(mu.as_slice());
            for i in 0..d {
                for j in 0..d {
                    t.s_mix.push(sm[(i, j)]);
                }
            }
            t.tr_s_mix.push(sm.trace());
            t.base.push(base);
        }
        Ok(t)
    }

    /// Grid length N.
    pub fn n_steps(&self) -> usize {
        self.base.len()
    }

    /// D_n for posture `q` (= q_n) with the geometry of J(q_{n-1}); `scratch` has length >= 3 d.
    ///
    /// # Panics
    ///
    /// When `n` is outside the grid or `q`, `g` or `scratch` are shorter than the terms' dimension.
    pub fn step_cost(&self, n: usize, q: &[f64], g: &StepGeometry, scratch: &mut [f64]) -> f64 {
        self.step_cost_counted(n, q, g, scratch, &mut 0)
    }

    /// [`CostTerms::step_cost`], counting in `clamps` the steps whose null-space quadratic term
    /// `|e|^2 - e' J' A^+ J e` came out negative by rounding and was clamped to 0.
    ///
    /// # Panics
    ///
    /// As [`CostTerms::step_cost`].
    pub(crate) fn step_cost_counted(
        &self,
        n: usize,
        q: &[f64],
        g: &StepGeometry,
        scratch: &mut [f64],
        clamps: &mut usize,
    ) -> f64 {
        let d = self.d;
        let mu = &self.mu_mix[n * d..(n + 1) * d];
        let s = &self.s_mix[n * d * d..(n + 1) * d * d];
        let tr_s = self.tr_s_mix[n];
        match self.regularization {
            Regularization::NullIso => self.null_iso_cost(n, q, g, scratch, clamps, mu, s, tr_s),
            Regularization::Jitter => self.jitter_cost(n, q, g, scratch, mu, s, tr_s),
        }
    }

    /// D_n with `Sigma^C = Jp Sbar Jp' + sigma^2 P_N` (docs/METHOD.md 3.5).
    #[allow(clippy::too_many_arguments)]
    #[inline]
    fn null_iso_cost(
        &self,
        n: usize,
        q: &[f64],
        g: &StepGeometry,
        scratch: &mut [f64],
        clamps: &mut usize,
        mu: &[f64],
        s: &[f64],
        tr_s: f64,
    ) -> f64 {
        let step = self.null_iso_parts(n, q, g, scratch, mu, s, tr_s);
        *clamps += usize::from(step.clamped);
        step.dn
    }

    /// The null_iso D_n at grid step `n` for posture `q` with geometry `g`, and the intermediate
    /// terms the exact gradient reuses ([`crate::rollout::gradient`]). `J S` (3 x d, column-major)
    /// is left in `scratch[..3 d]`. The one formulation of D_n: the rollout's cost and the
    /// gradient's forward pass both call it.
    ///
    /// # Panics
    ///
    /// When `n` is outside the grid or `q`, `g` or `scratch` are shorter than the terms' dimension.
    pub(crate) fn null_iso_step(
        &self,
        n: usize,
        q: &[f64],
        g: &StepGeometry,
        scratch: &mut [f64],
    ) -> NullIsoStep {
        let d = self.d;
        let mu = &self.mu_mix[n * d..(n + 1) * d];
        let s = &self.s_mix[n * d * d..(n + 1) * d * d];
        self.null_iso_parts(n, q, g, scratch, mu, s, self.tr_s_mix[n])
    }

    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn null_iso_parts(
        &self,
        n: usize,
        q: &[f64],
        g: &StepGeometry,
        scratch: &mut [f64],
        mu: &[f64],
        s: &[f64],
        tr_s: f64,
    ) -> NullIsoStep {
        let d = self.d;
        let mut e2 = 0.0;
        let mut je = Vector3::zeros();
        for i in 0..d {
            let ei = q[i] - mu[i];
            e2 += ei * ei;
            je[0] += g.j[3 * i] * ei;
            je[1] += g.j[3 * i + 1] * ei;
            je[2] += g.j[3 * i + 2] * ei;
        }
        // JS = J S (3 x d) into scratch, then M = JS J'.
        let js = &mut scratch[..3 * d];
        js.iter_mut().for_each(|v| *v = 0.0);
        for i in 0..d {
            let (j0, j1, j2) = (g.j[3 * i], g.j[3 * i + 1], g.j[3 * i + 2]);
            let row = &s[i * d..(i + 1) * d];
            for c in 0..d {
                let sv = row[c];
                js[3 * c] += j0 * sv;
                js[3 * c + 1] += j1 * sv;
                js[3 * c + 2] += j2 * sv;
            }
        }
        let mut m = Matrix3::zeros();
        for c in 0..d {
            let (j0, j1, j2) = (g.j[3 * c], g.j[3 * c + 1], g.j[3 * c + 2]);
            for a in 0..3 {
                let v = js[3 * c + a];
                m[(a, 0)] += v * j0;
                m[(a, 1)] += v * j1;
                m[(a, 2)] += v * j2;
            }
        }
        let (x, ld_sc) = self.null_iso_x(n, g);
        let tr_xm = (x.component_mul(&m.transpose())).sum();
        let tr_am = (g.a_pinv.component_mul(&m.transpose())).sum();
        let quad_x = je.dot(&(x * je));
        let quad_a = je.dot(&(g.a_pinv * je));
        let inv_s2 = 1.0 / self.sigma2;
        let tr_c = tr_xm + (tr_s - tr_am) * inv_s2;
        let null_quad = e2 - quad_a;
        let quad = quad_x + null_quad.max(0.0) * inv_s2;
        NullIsoStep {
            dn: self.base[n] + 0.5 * (tr_c + quad + ld_sc),
            je,
            m,
            x,
            clamped: null_quad < 0.0,
        }
    }

    /// D_n with `Sigma^C = Jp Sbar Jp' + 1e-6 I`, by Woodbury's identity.
    #[allow(clippy::too_many_arguments)]
    #[inline]
    fn jitter_cost(
        &self,
        n: usize,
        q: &[f64],
        g: &StepGeometry,
        scratch: &mut [f64],
        mu: &[f64],
        s: &[f64],
        tr_s: f64,
    ) -> f64 {
        let d = self.d;
        let mut e2 = 0.0;
        // G = Jp L (d x 3); K = eps I + G'G; Woodbury for inv(C), C = eps I + G G'.
        let l = &self.sbar_chol[n];
        let mut jptjp = Matrix3::zeros();
        let mut jpe = Vector3::zeros();
        let t = &mut scratch[..3 * d]; // T = S Jp (d x 3)
        for i in 0..d {
            let jp = Vector3::new(g.jp[3 * i], g.jp[3 * i + 1], g.jp[3 * i + 2]);
            jptjp += jp * jp.transpose();
            let ei = q[i] - mu[i];
            e2 += ei * ei;
            jpe += jp * ei;
            let row = &s[i * d..(i + 1) * d];
            let mut acc = Vector3::zeros();
            for c in 0..d {
                acc += Vector3::new(g.jp[3 * c], g.jp[3 * c + 1], g.jp[3 * c + 2]) * row[c];
            }
            t[3 * i] = acc[0];
            t[3 * i + 1] = acc[1];
            t[3 * i + 2] = acc[2];
        }
        let mut jpsjp = Matrix3::zeros();
        for i in 0..d {
            let jp = Vector3::new(g.jp[3 * i], g.jp[3 * i + 1], g.jp[3 * i + 2]);
            let ti = Vector3::new(t[3 * i], t[3 * i + 1], t[3 * i + 2]);
            jpsjp += jp * ti.transpose();
        }
        let eps = JITTER_EPS;
        let gtg = l.transpose() * jptjp * l;
        let k = Matrix3::identity() * eps + gtg;
        let kdet = k.determinant();
        let kinv = inverse_sym3(&k, kdet);
        let gsg = l.transpose() * jpsjp * l;
        let ge = l.transpose() * jpe;
        let tr_c = (tr_s - (kinv.component_mul(&gsg.transpose())).sum()) / eps;
        let quad = (e2 - ge.dot(&(kinv * ge))) / eps;
        let ld_c = (d as f64 - 3.0) * eps.ln() + kdet.ln();
        self.base[n] + 0.5 * (tr_c + quad + ld_c)
    }

    /// X (so that `inv(Sigma^C) = J' X J + P_N / sigma^2`) and `ld(Sigma^C)` for the null_iso regularization.
    fn null_iso_x(&self, n: usize, g: &StepGeometry) -> (Matrix3<f64>, f64) {
        let d = self.d as f64;
        let ln_s2 = self.sigma2.ln();
        let delta2 = self.damping * self.damping;
        if !g.eigen_path {
            let sinv = &self.sbar_inv[n];
            if delta2 == 0.0 {
                return (*sinv, self.ld_sbar[n] - g.ld_a + (d - 3.0) * ln_s2);
            }
            let w = Matrix3::identity() + g.a_pinv * delta2;
            let ad = g.a + Matrix3::identity() * delta2;
            return (
                w * sinv * w,
                self.ld_sbar[n] + g.ld_a - 2.0 * ad.determinant().ln() + (d - 3.0) * ln_s2,
            );
        }
        // Kept eigen-directions U_r of A: X = U_r D inv(U_r' Sbar U_r) D U_r', D = diag((l + delta^2) / l).
        let r = g.rank;
        let u = &g.eig_vectors;
        let sbar = &self.sbar[n];
        let mut sr = Matrix3::identity();
        for a in 0..r {
            for b in 0..r {
                sr[(a, b)] = u.column(a).dot(&(sbar * u.column(b)));
            }
        }
        let sr_det = sr.determinant();
        let sr_inv = inverse_sym3(&sr, sr_det);
        let mut x = Matrix3::zeros();
        let mut ld = sr_det.ln() + (d - r as f64) * ln_s2;
        for a in 0..r {
            let la = g.eig_values[a];
            ld += la.ln() - 2.0 * (la + delta2).ln();
            let da = (la + delta2) / la;
            for b in 0..r {
                let db = (g.eig_values[b] + delta2) / g.eig_values[b];
                x += u.column(a) * u.column(b).transpose() * (da * sr_inv[(a, b)] * db);
            }
        }
        (x, ld)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};

    fn gauss(rng: &mut rand::rngs::StdRng) -> f64 {
        StandardNormal.sample(rng)
    }

    fn random_matrix(rng: &mut rand::rngs::StdRng, r: usize, c: usize) -> DMatrix<f64> {
        DMatrix::from_fn(r, c, |_, _| gauss(rng))
    }

    fn spd(rng: &mut rand::rngs::StdRng, n: usize, scale: f64) -> DMatrix<f64> {
        let a = random_matrix(rng, n, n);
        (&a * a.transpose() + DMatrix::identity(n, n) * 0.5) * scale
    }

    fn geometry(j: &DMatrix<f64>, damping: f64) -> StepGeometry {
        let d = j.ncols();
        let flat: Vec<f64> = (0..d)
            .flat_map(|i| [j[(0, i)], j[(1, i)], j[(2, i)]])
            .collect();
        StepGeometry::from_jacobian(&flat, damping)
    }

    /// Sigma^C formed densely: Jp Sbar Jp' + sigma^2 P_N (or + eps I), with P_N from the SVD of J.
    fn dense_sigma_c(
        j: &DMatrix<f64>,
        g: &StepGeometry,
        sbar: &DMatrix<f64>,
        sigma2: f64,
        reg: Regularization,
    ) -> DMatrix<f64> {
        let d = j.ncols();
        let jp = DMatrix::from_fn(d, 3, |i, a| g.jp[3 * i + a]);
        let svd = j.clone().svd(true, true);
        let vt = svd.v_t.unwrap();
        let smax = svd.singular_values.max();
        let mut p = DMatrix::identity(d, d);
        for k in 0..svd.singular_values.len() {
            if svd.singular_values[k] > 1e-6 * smax {
                let v = vt.row(k).transpose();
                p -= &v * v.transpose();
            }
        }
        let base = &jp * sbar * jp.transpose();
        match reg {
            Regularization::NullIso => base + p * sigma2,
            Regularization::Jitter => base + DMatrix::identity(d, d) * JITTER_EPS,
        }
    }

    fn check(j: DMatrix<f64>, damping: f64, reg: Regularization, seed: u64) {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let d = j.ncols();
        let sbar = spd(&mut rng, 3, 1e-4);
        let sbar3 = Matrix3::from_fn(|a, b| sbar[(a, b)]);
        let (w, m, s) = (
            [0.4, 0.6],
            [
                DVector::from_fn(d, |_, _| 0.1 * gauss(&mut rng)),
                DVector::zeros(d),
            ],
            [spd(&mut rng, d, 0.01), spd(&mut rng, d, 0.02)],
        );
        let terms = CostTerms::new(
            &[sbar3],
            |_| JointReferences {
                weights: w.to_vec(),
                means: m.to_vec(),
                covariances: s.to_vec(),
            },
            d,
            0.01,
            damping,
            reg,
        )
        .unwrap();
        let g = geometry(&j, damping);
        let q: Vec<f64> = (0..d).map(|_| 0.2 * gauss(&mut rng)).collect();
        let mut scratch = vec![0.0; 3 * d];
        let fast = terms.step_cost(0, &q, &g, &mut scratch);
        let sc = dense_sigma_c(&j, &g, &sbar, 0.01, reg);
        let slow =
            crate::mixture::kl::kl_variational(&w, &m, &s, &DVector::from_column_slice(&q), &sc)
                .unwrap();
        assert!(
            (fast - slow).abs() < 1e-8 * (1.0 + slow.abs()),
            "{reg:?} damping {damping}: fast {fast} dense {slow}"
        );
    }

    #[test]
    fn closed_form_step_cost_equals_the_dense_variational_kl() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        for seed in 0..5 {
            let j = random_matrix(&mut rng, 3, 5) * 0.3;
            check(j.clone(), 0.0, Regularization::NullIso, seed);
            check(j.clone(), 0.05, Regularization::NullIso, seed);
            check(j, 0.0, Regularization::Jitter, seed);
        }
    }

    #[test]
    fn rank_deficient_jacobians_use_the_kept_directions() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        // Rank 2: the third row is a combination of the first two; and a zero column.
        let mut j = random_matrix(&mut rng, 3, 6) * 0.3;
        for c in 0..6 {
            j[(2, c)] = 0.5 * j[(0, c)] - 0.25 * j[(1, c)];
        }
        j.column_mut(4).fill(0.0);
        let g = geometry(&j, 0.0);
        assert!(g.eigen_path && g.rank == 2);
        check(j.clone(), 0.0, Regularization::NullIso, 1);
        check(j, 0.1, Regularization::NullIso, 2);
    }

    #[test]
    fn projector_and_rank_properties_of_sigma_c() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let j = random_matrix(&mut rng, 3, 5);
        let g = geometry(&j, 0.0);
        let jp0 = DMatrix::from_fn(5, 3, |i, a| g.jp0[3 * i + a]);
        let p = DMatrix::identity(5, 5) - &jp0 * &j;
        assert!((&j * &p).abs().max() < 1e-12, "J P_N = 0");
        assert!((&p * &p - &p).abs().max() < 1e-12, "P_N^2 = P_N");
        let sbar = spd(&mut rng, 3, 1e-3);
        let jp = DMatrix::from_fn(5, 3, |i, a| g.jp[3 * i + a]);
        let rank3 = (&jp * &sbar * jp.transpose()).svd(false, false).rank(1e-12);
        assert_eq!(rank3, 3);
        // Closed forms of docs/METHOD.md 3.5 against numeric inverse and log-determinant.
        let sc = &jp * &sbar * jp.transpose() + &p * 0.01;
        let inv_closed = j.transpose() * sbar.clone().try_inverse().unwrap() * &j + &p / 0.01;
        assert!(
            (sc.clone().try_inverse().unwrap() - inv_closed).abs().max()
                < 1e-6 * sc.clone().try_inverse().unwrap().abs().max()
        );
        let ld_closed =
            sbar.determinant().ln() - (&j * j.transpose()).determinant().ln() + 2.0 * 0.01f64.ln();
        assert!((sc.determinant().ln() - ld_closed).abs() < 1e-9);
    }
}
