//! The corrected variational-KL cost of a rollout (docs/METHOD.md 3.5-3.6).
//!
//! `J_KL(Theta) = sum_{n=1..N-1} D_n`, `D_n = sum_k pi_k [LSE_k'(ln pi_k' - KL(q_k^J || q_k'^J)) +
//! KL(q_k^J || N(q_n, Sigma^C_n))]`. Because KL against a Gaussian is linear in the mixture's
//! second moments, `sum_k pi_k KL(q_k^J || N(q_n, S)) = KL(N(mu_mix, S_mix) || N(q_n, S)) +
//! 0.5 (ld S_mix - sum_k pi_k ld Sigma_k^J)` exactly, so a step costs one Gaussian KL against the
//! moment-matched joint mixture, whatever K is. Everything that does not depend on Theta — the LSE
//! terms, `mu_mix`, `S_mix`, `inv(Sigma_bar)`, log-determinants — is precomputed once in
//! `CostTerms`.
//!
//! `Sigma^C_n = Jp Sigma_bar_n Jp' + sigma_n^2 P_N` is never formed: with the decomposition of
//! `A = J J'` from the IK step, `inv(Sigma^C) = J' X J + P_N / sigma_n^2` with `X = W inv(Sigma_bar) W`,
//! `W = I + delta^2 A^+` (`X = inv(Sigma_bar)` for delta = 0) and `ld(Sigma^C) = ld(Sigma_bar) + ld(A)
//! - 2 ld(A + delta^2 I) + (d - M) ln sigma_n^2`; on the rank-deficient path the same formulas hold on
//! the kept eigen-directions of A. The `jitter` regularization (`+ 1e-6 I`) uses Woodbury's identity.
//!
//! M is the task-space dimension: 3 for position tasks (`Sigma_bar` is the 3 x 3 blended
//! covariance), 6 for pose tasks (`Sigma_bar` is the 6 x 6 blended pose covariance in the tangent
//! space at the blended pose, docs/METHOD.md 7.5).

use nalgebra::{DMatrix, DVector, SMatrix, SVector};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::math::gaussian::{Gaussian, cholesky_lower, log_det_from_chol};
use crate::math::log_sum_exp;
use crate::rollout::ik::StepGeometry;
use crate::rollout::space::{Dim, TaskSpace};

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
pub(crate) const JITTER_EPS: f64 = 1e-6;

/// Theta-independent parts of the cost, per grid point, for a task space of dimension M.
#[derive(Debug, Clone)]
pub(crate) struct CostTerms<const M: usize = 3> {
    pub(crate) d: usize,
    pub(crate) sigma2: f64,
    pub(crate) damping: f64,
    pub(crate) regularization: Regularization,
    pub(crate) sbar: Vec<SMatrix<f64, M, M>>,
    pub(crate) sbar_inv: Vec<SMatrix<f64, M, M>>,
    pub(crate) sbar_chol: Vec<SMatrix<f64, M, M>>,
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
pub(crate) struct NullIsoStep<const M: usize> {
    /// D_n.
    pub(crate) dn: f64,
    /// `J e`, `e = q_n - mu_mix`.
    pub(crate) je: SVector<f64, M>,
    /// `M = J S_mix J'`.
    pub(crate) m: SMatrix<f64, M, M>,
    /// X, with `inv(Sigma^C) = J' X J + P_N / sigma^2`.
    pub(crate) x: SMatrix<f64, M, M>,
    /// The null-space quadratic term came out negative by rounding and was clamped to 0.
    pub(crate) clamped: bool,
}

/// Grid points [`CostTerms::new`] computes in parallel before appending them.
const STEP_CHUNK: usize = 4096;

/// The Theta-independent terms of one grid point (see [`CostTerms::new`]).
struct StepTerms<const M: usize> {
    ld_sbar: f64,
    sbar_chol: SMatrix<f64, M, M>,
    sbar_inv: SMatrix<f64, M, M>,
    mu_mix: DVector<f64>,
    s_mix: DMatrix<f64>,
    base: f64,
}

impl<const M: usize> StepTerms<M>
where
    Dim<M>: TaskSpace<M>,
{
    /// The terms of grid point `n` from its blended covariance `s` and joint references.
    fn new(n: usize, s: &SMatrix<f64, M, M>, refs: &JointReferences, d: usize) -> Result<Self> {
        let sd = DMatrix::from_fn(M, M, |i, j| s[(i, j)]);
        let l = cholesky_lower(
            &sd,
            &format!("blended Cartesian covariance at grid step {n}"),
        )?;
        let gs: Vec<Option<Gaussian>> = refs
            .weights
            .iter()
            .enumerate()
            .map(|(k, &w)| {
                if w > 0.0 {
                    Gaussian::new(refs.means[k].clone(), refs.covariances[k].clone())
                        .map(Some)
                        .map_err(|e| match e {
                            Error::NotPositiveDefinite { hint, pivot, .. } => {
                                Error::NotPositiveDefinite {
                                    context: format!(
                                        "joint reference covariance of task {k} at grid step {n}"
                                    ),
                                    hint,
                                    component: None,
                                    pivot,
                                }
                            }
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
        let (mu_mix, s_mix) =
            crate::mixture::kl::mixture_moments(&refs.means, &refs.covariances, &refs.weights);
        Ok(StepTerms {
            ld_sbar: log_det_from_chol(&l),
            sbar_chol: SMatrix::from_fn(|i, j| l[(i, j)]),
            sbar_inv: Dim::<M>::ld_inv(s).1,
            mu_mix,
            s_mix,
            base,
        })
    }
}

impl<const M: usize> CostTerms<M>
where
    Dim<M>: TaskSpace<M>,
{
    /// Precomputes the cost terms from the blended task-space covariances `sbar[n]` (M x M) and a
    /// closure giving the joint references at grid point n. The grid points are independent, so
    /// they are computed in parallel on the current rayon pool (the same values for any thread
    /// count); an error is the one of the earliest failing grid point.
    pub fn new(
        sbar: &[SMatrix<f64, M, M>],
        joint_refs: impl Fn(usize) -> JointReferences + Sync,
        d: usize,
        sigma2: f64,
        damping: f64,
        regularization: Regularization,
    ) -> Result<Self> {
        use rayon::prelude::*;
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
        // In chunks of grid points, so that the per-step terms waiting to be appended never
        // hold a second copy of the whole grid's (d x d per step) mixture covariances.
        for c0 in (0..n_steps).step_by(STEP_CHUNK) {
            let steps: Vec<Result<StepTerms<M>>> = sbar[c0..n_steps.min(c0 + STEP_CHUNK)]
                .par_iter()
                .enumerate()
                .with_min_len(64)
                .map(|(i, s)| StepTerms::new(c0 + i, s, &joint_refs(c0 + i), d))
                .collect();
            for step in steps {
                let step = step?;
                t.ld_sbar.push(step.ld_sbar);
                t.sbar_chol.push(step.sbar_chol);
                t.sbar_inv.push(step.sbar_inv);
                t.mu_mix.extend_from_slice(step.mu_mix.as_slice());
                for i in 0..d {
                    for j in 0..d {
                        t.s_mix.push(step.s_mix[(i, j)]);
                    }
                }
                t.tr_s_mix.push(step.s_mix.trace());
                t.base.push(step.base);
            }
        }
        Ok(t)
    }

    /// Grid length N.
    pub fn n_steps(&self) -> usize {
        self.base.len()
    }

    /// D_n for posture `q` (= q_n) with the geometry of J(q_{n-1}); `scratch` has length >= M d.
    ///
    /// # Panics
    ///
    /// When `n` is outside the grid or `q`, `g` or `scratch` are shorter than the terms' dimension.
    #[cfg(test)]
    pub(crate) fn step_cost(
        &self,
        n: usize,
        q: &[f64],
        g: &StepGeometry<M>,
        scratch: &mut [f64],
    ) -> f64 {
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
        g: &StepGeometry<M>,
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
        g: &StepGeometry<M>,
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
    /// terms the exact gradient reuses ([`crate::rollout::gradient`]). `J S` (M x d, row-major)
    /// is left in `scratch[..M d]`. The one formulation of D_n: the rollout's cost and the
    /// gradient's forward pass both call it.
    ///
    /// # Panics
    ///
    /// When `n` is outside the grid or `q`, `g` or `scratch` are shorter than the terms' dimension.
    pub(crate) fn null_iso_step(
        &self,
        n: usize,
        q: &[f64],
        g: &StepGeometry<M>,
        scratch: &mut [f64],
    ) -> NullIsoStep<M> {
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
        g: &StepGeometry<M>,
        scratch: &mut [f64],
        mu: &[f64],
        s: &[f64],
        tr_s: f64,
    ) -> NullIsoStep<M> {
        let d = self.d;
        // Fixed-size rows (no bounds checks in the inner loops); the sums run in the same order
        // as an indexed loop would.
        let jc: &[[f64; M]] = g.j[..M * d].as_chunks::<M>().0;
        let mut e2 = 0.0;
        let mut je = SVector::<f64, M>::zeros();
        for (i, ji) in jc.iter().enumerate() {
            let ei = q[i] - mu[i];
            e2 += ei * ei;
            for a in 0..M {
                je[a] += ji[a] * ei;
            }
        }
        // JS = J S (M x d, row-major: row a is contiguous) into scratch, then M = JS J'. Rows of
        // JS are updated together from one row of S at a time, two columns per vector, with no
        // shuffles (the column-major layout needed them); every entry is still the sum over i in
        // order, so the bits are the same.
        let js = &mut scratch[..M * d];
        js.fill(0.0);
        {
            let mut rows = js.chunks_exact_mut(d);
            let rows: [&mut [f64]; M] = std::array::from_fn(|_| rows.next().expect("M rows"));
            for (ji, srow) in jc.iter().zip(s.chunks_exact(d)) {
                let srow = &srow[..d];
                for c in 0..d {
                    let sv = srow[c];
                    for a in 0..M {
                        rows[a][c] += ji[a] * sv;
                    }
                }
            }
        }
        // M = JS J' is symmetric. For M = 3 every entry is summed on its own (position plans keep
        // the bits they always had); for pose tasks the upper triangle is mirrored (21 of 36 sums).
        let first = |a: usize| if M == 3 { 0 } else { a };
        let mut mm = [[0.0; M]; M];
        for (c, jcc) in jc.iter().enumerate() {
            for a in 0..M {
                let v = js[a * d + c];
                for b in first(a)..M {
                    mm[a][b] += v * jcc[b];
                }
            }
        }
        let m =
            SMatrix::<f64, M, M>::from_fn(|a, b| if b >= first(a) { mm[a][b] } else { mm[b][a] });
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
        g: &StepGeometry<M>,
        scratch: &mut [f64],
        mu: &[f64],
        s: &[f64],
        tr_s: f64,
    ) -> f64 {
        let d = self.d;
        let mut e2 = 0.0;
        // G = Jp L (d x M); K = eps I + G'G; Woodbury for inv(C), C = eps I + G G'.
        let l = &self.sbar_chol[n];
        let mut jptjp = SMatrix::<f64, M, M>::zeros();
        let mut jpe = SVector::<f64, M>::zeros();
        let t = &mut scratch[..M * d]; // T = S Jp (d x M)
        let jp_row = |i: usize| SVector::<f64, M>::from_column_slice(&g.jp[M * i..M * i + M]);
        for i in 0..d {
            let jp = jp_row(i);
            jptjp += jp * jp.transpose();
            let ei = q[i] - mu[i];
            e2 += ei * ei;
            jpe += jp * ei;
            let row = &s[i * d..(i + 1) * d];
            let mut acc = SVector::<f64, M>::zeros();
            for c in 0..d {
                acc += jp_row(c) * row[c];
            }
            t[M * i..M * i + M].copy_from_slice(acc.as_slice());
        }
        let mut jpsjp = SMatrix::<f64, M, M>::zeros();
        for i in 0..d {
            let ti = SVector::<f64, M>::from_column_slice(&t[M * i..M * i + M]);
            jpsjp += jp_row(i) * ti.transpose();
        }
        let eps = JITTER_EPS;
        let gtg = l.transpose() * jptjp * l;
        let k = SMatrix::<f64, M, M>::identity() * eps + gtg;
        let (ld_k, kinv) = Dim::<M>::ld_inv(&k);
        let gsg = l.transpose() * jpsjp * l;
        let ge = l.transpose() * jpe;
        let tr_c = (tr_s - (kinv.component_mul(&gsg.transpose())).sum()) / eps;
        let quad = (e2 - ge.dot(&(kinv * ge))) / eps;
        let ld_c = (d as f64 - M as f64) * eps.ln() + ld_k;
        self.base[n] + 0.5 * (tr_c + quad + ld_c)
    }

    /// X (so that `inv(Sigma^C) = J' X J + P_N / sigma^2`) and `ld(Sigma^C)` for the null_iso regularization.
    fn null_iso_x(&self, n: usize, g: &StepGeometry<M>) -> (SMatrix<f64, M, M>, f64) {
        let d = self.d as f64;
        let ln_s2 = self.sigma2.ln();
        let delta2 = self.damping * self.damping;
        let eye = SMatrix::<f64, M, M>::identity();
        if !g.eigen_path {
            let sinv = &self.sbar_inv[n];
            if delta2 == 0.0 {
                return (*sinv, self.ld_sbar[n] - g.ld_a + (d - M as f64) * ln_s2);
            }
            let w = eye + g.a_pinv * delta2;
            let ad = g.a + eye * delta2;
            return (
                w * sinv * w,
                self.ld_sbar[n] + g.ld_a - 2.0 * Dim::<M>::ld_inv(&ad).0 + (d - M as f64) * ln_s2,
            );
        }
        // Kept eigen-directions U_r of A: X = U_r D inv(U_r' Sbar U_r) D U_r', D = diag((l + delta^2) / l).
        let r = g.rank;
        let u = &g.eig_vectors;
        let sbar = &self.sbar[n];
        let mut sr = eye;
        for a in 0..r {
            for b in 0..r {
                sr[(a, b)] = u.column(a).dot(&(sbar * u.column(b)));
            }
        }
        let (sr_ld, sr_inv) = Dim::<M>::ld_inv(&sr);
        let mut x = SMatrix::<f64, M, M>::zeros();
        let mut ld = sr_ld + (d - r as f64) * ln_s2;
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

    fn geometry<const M: usize>(j: &DMatrix<f64>, damping: f64) -> StepGeometry<M>
    where
        Dim<M>: TaskSpace<M>,
    {
        let d = j.ncols();
        let flat: Vec<f64> = (0..d)
            .flat_map(|i| (0..M).map(move |a| j[(a, i)]))
            .collect();
        StepGeometry::<M>::from_jacobian(&flat, damping)
    }

    /// The terms of every grid point, computed in parallel chunks, are the terms of that grid
    /// point alone: across chunk boundaries, at any thread count, and the earliest failing grid
    /// point names the error.
    #[test]
    fn cost_terms_of_a_long_grid_are_its_grid_points_terms_in_order() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        let (d, n) = (2, 2 * STEP_CHUNK + 5);
        let sbar: Vec<SMatrix<f64, 3, 3>> = (0..n)
            .map(|_| {
                let m = spd(&mut rng, 3, 0.01);
                SMatrix::from_fn(|i, j| m[(i, j)])
            })
            .collect();
        let means: Vec<DVector<f64>> = (0..n).map(|k| DVector::from_element(d, k as f64)).collect();
        let covs: Vec<DMatrix<f64>> = (0..n).map(|_| spd(&mut rng, d, 0.1)).collect();
        let refs = |n: usize| JointReferences {
            weights: vec![0.3, 0.7],
            means: vec![means[n].clone(), means[n].clone() * 2.0],
            covariances: vec![covs[n].clone(), covs[(n + 1) % covs.len()].clone()],
        };
        let reg = Regularization::NullIso;
        let pool = |threads| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
        };
        let all = pool(3)
            .install(|| CostTerms::new(&sbar, refs, d, 0.01, 0.0, reg))
            .unwrap();
        let one = pool(1)
            .install(|| CostTerms::new(&sbar, refs, d, 0.01, 0.0, reg))
            .unwrap();
        assert_eq!(all.base, one.base);
        assert_eq!(all.s_mix, one.s_mix);
        for k in [
            0,
            STEP_CHUNK - 1,
            STEP_CHUNK,
            STEP_CHUNK + 1,
            2 * STEP_CHUNK,
            n - 1,
        ] {
            let alone = CostTerms::new(&sbar[k..k + 1], |_| refs(k), d, 0.01, 0.0, reg).unwrap();
            assert_eq!(all.base[k], alone.base[0], "grid point {k}");
            assert_eq!(all.mu_mix[k * d..(k + 1) * d], alone.mu_mix[..]);
            assert_eq!(all.s_mix[k * d * d..(k + 1) * d * d], alone.s_mix[..]);
            assert_eq!(all.sbar_inv[k], alone.sbar_inv[0]);
            assert_eq!(all.ld_sbar[k], alone.ld_sbar[0]);
        }
        let mut bad = sbar.clone();
        bad[STEP_CHUNK + 7] = -bad[STEP_CHUNK + 7];
        bad[2 * STEP_CHUNK + 1] = -bad[2 * STEP_CHUNK + 1];
        let e = pool(3)
            .install(|| CostTerms::new(&bad, refs, d, 0.01, 0.0, reg))
            .unwrap_err()
            .to_string();
        assert!(e.contains(&format!("grid step {}", STEP_CHUNK + 7)), "{e}");
    }

    /// Sigma^C formed densely: Jp Sbar Jp' + sigma^2 P_N (or + eps I), with P_N from the SVD of J.
    fn dense_sigma_c<const M: usize>(
        j: &DMatrix<f64>,
        g: &StepGeometry<M>,
        sbar: &DMatrix<f64>,
        sigma2: f64,
        reg: Regularization,
    ) -> DMatrix<f64> {
        let d = j.ncols();
        let jp = DMatrix::from_fn(d, M, |i, a| g.jp[M * i + a]);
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

    fn check<const M: usize>(j: DMatrix<f64>, damping: f64, reg: Regularization, seed: u64)
    where
        Dim<M>: TaskSpace<M>,
    {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let d = j.ncols();
        let sbar = spd(&mut rng, M, 1e-4);
        let sbar_m = SMatrix::<f64, M, M>::from_fn(|a, b| sbar[(a, b)]);
        let (w, m, s) = (
            [0.4, 0.6],
            [
                DVector::from_fn(d, |_, _| 0.1 * gauss(&mut rng)),
                DVector::zeros(d),
            ],
            [spd(&mut rng, d, 0.01), spd(&mut rng, d, 0.02)],
        );
        let terms = CostTerms::<M>::new(
            &[sbar_m],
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
        let g = geometry::<M>(&j, damping);
        let q: Vec<f64> = (0..d).map(|_| 0.2 * gauss(&mut rng)).collect();
        let mut scratch = vec![0.0; M * d];
        let fast = terms.step_cost(0, &q, &g, &mut scratch);
        let sc = dense_sigma_c(&j, &g, &sbar, 0.01, reg);
        let slow =
            crate::mixture::kl::kl_variational(&w, &m, &s, &DVector::from_column_slice(&q), &sc)
                .unwrap();
        assert!(
            (fast - slow).abs() < 1e-8 * (1.0 + slow.abs()),
            "M = {M} {reg:?} damping {damping}: fast {fast} dense {slow}"
        );
    }

    #[test]
    fn closed_form_step_cost_equals_the_dense_variational_kl() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        for seed in 0..5 {
            let j = random_matrix(&mut rng, 3, 5) * 0.3;
            check::<3>(j.clone(), 0.0, Regularization::NullIso, seed);
            check::<3>(j.clone(), 0.05, Regularization::NullIso, seed);
            check::<3>(j, 0.0, Regularization::Jitter, seed);
        }
    }

    #[test]
    fn pose_step_cost_equals_the_dense_variational_kl() {
        // 6 x 8 Jacobians: positional rows in metres, angular rows of unit scale, as on a robot.
        let mut rng = rand::rngs::StdRng::seed_from_u64(12);
        for seed in 0..5 {
            let mut j = random_matrix(&mut rng, 6, 8);
            for c in 0..8 {
                for a in 0..3 {
                    j[(a, c)] *= 0.2;
                }
            }
            let g = geometry::<6>(&j, 0.0);
            assert!(!g.eigen_path && g.rank == 6);
            check::<6>(j.clone(), 0.0, Regularization::NullIso, seed);
            check::<6>(j.clone(), 0.05, Regularization::NullIso, seed);
            check::<6>(j, 0.0, Regularization::Jitter, seed);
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
        let g = geometry::<3>(&j, 0.0);
        assert!(g.eigen_path && g.rank == 2);
        check::<3>(j.clone(), 0.0, Regularization::NullIso, 1);
        check::<3>(j, 0.1, Regularization::NullIso, 2);
        // Rank 5 of 6: a pose Jacobian whose last angular row repeats the first.
        let mut j6 = random_matrix(&mut rng, 6, 8) * 0.3;
        for c in 0..8 {
            j6[(5, c)] = j6[(3, c)];
        }
        let g6 = geometry::<6>(&j6, 0.0);
        assert!(g6.eigen_path && g6.rank == 5);
        check::<6>(j6.clone(), 0.0, Regularization::NullIso, 3);
        check::<6>(j6, 0.1, Regularization::NullIso, 4);
    }

    #[test]
    fn projector_and_rank_properties_of_sigma_c() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let j = random_matrix(&mut rng, 3, 5);
        let g = geometry::<3>(&j, 0.0);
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
