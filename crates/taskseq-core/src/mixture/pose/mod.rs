//! Gaussian mixtures on R (time) × R³ × S³ and their regression on time (docs/METHOD.md 7.2-7.3).
//!
//! A [`PoseGmm`] component has a mean `(mu_t, mu_p, mu_q)` — time, hand position, hand orientation
//! as a unit quaternion — and a 7×7 covariance on the tangent vector `u = [t - mu_t; p - mu_p;
//! Log_{mu_q}(q)]` at that mean ([`crate::math::so3`] fixes the coordinates). EM follows
//! [`crate::mixture::gmm`] (scikit-learn's semantics: log-space E-step, `nk + 10 eps`, `reg_covar`
//! on every diagonal, convergence on the change of the mean log-likelihood) with the mean
//! orientation updated by the weighted Karcher mean and the scatter taken at the new mean
//! (Zeestraten et al. 2017; Calinon 2020).
//!
//! [`PoseRegressor`] conditions every component on t in its own tangent space and combines the
//! components on the manifold: a weighted Karcher mean of the per-component poses and a 6×6
//! covariance in the tangent space at that mean, ordered `[position; orientation]`.
//!
//! The sign of a data quaternion never matters: every log map flips it into the hemisphere of the
//! point the map is taken at, and every output quaternion is [`so3::canonical`] (`qw >= 0`).
//!
//! ```
//! use taskseq_core::mixture::gmm::GmmConfig;
//! use taskseq_core::mixture::pose::{PoseData, PoseGmm, PoseRegressor};
//!
//! // A hand that moves along x while turning about z by 0.5 rad per second.
//! let t: Vec<f64> = (0..50).map(|i| i as f64 * 0.02).collect();
//! let p: Vec<[f64; 3]> = t.iter().map(|&t| [0.1 * t, 0.0, 0.2]).collect();
//! let q: Vec<[f64; 4]> = t.iter().map(|&t| [0.0, 0.0, (0.25 * t).sin(), (0.25 * t).cos()]).collect();
//! let data = PoseData::new(t, p, q)?;
//! let gmm = PoseGmm::fit(&data, &GmmConfig { n_components: 3, init: taskseq_core::mixture::gmm::InitMethod::Time, ..Default::default() })?;
//! let r = PoseRegressor::new(&gmm).predict(0.5)?;
//! assert!((r.position[0] - 0.05).abs() < 1e-3);
//! let qz = taskseq_core::math::so3::to_xyzw(&r.orientation)[2];
//! assert!((qz - 0.125f64.sin()).abs() < 1e-3);
//! # Ok::<(), taskseq_core::Error>(())
//! ```

use nalgebra::{Matrix6, SMatrix, SVector, UnitQuaternion, Vector3, Vector6};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::cancel::CancelToken;
use crate::error::{Error, Result};
use crate::math::gaussian::LN_2PI;
use crate::math::log_sum_exp;
use crate::math::so3;
use crate::mixture::em::{self, EmReport, EmSteps};
use crate::mixture::gmm::{Data, GmmConfig, check_settings, initial_resp, refuse_euclidean_inits};

mod gmr;
pub mod tp;

pub use gmr::{PoseGaussian, PoseRegressor};

/// Responsibilities more than this many nats below a sample's total are flushed to 0 (as in
/// [`crate::mixture::gmm`]): products with them would be subnormal, and they change nothing.
pub const FLUSH_NATS: f64 = 460.0;

/// A 7×7 matrix on `[t, p, rotation]`.
pub type Matrix7 = SMatrix<f64, 7, 7>;
type Vector7 = SVector<f64, 7>;

/// Pose samples: times, positions (m) and unit orientations, checked and normalized.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseData {
    t: Vec<f64>,
    p: Vec<Vector3<f64>>,
    q: Vec<UnitQuaternion<f64>>,
}

impl PoseData {
    /// Samples from times, positions and `(qx, qy, qz, qw)` quaternions (normalized; a norm off 1
    /// by more than [`so3::NORM_TOLERANCE`] is an error naming the row). The three must have the
    /// same length and every value must be finite.
    pub fn new(t: Vec<f64>, p: Vec<[f64; 3]>, q: Vec<[f64; 4]>) -> Result<Self> {
        if p.len() != t.len() || q.len() != t.len() {
            return Err(Error::invalid(
                "pose data",
                format!(
                    "times, positions and quaternions need one row each per sample; got {}, {} and {}",
                    t.len(),
                    p.len(),
                    q.len()
                ),
            ));
        }
        let mut out = PoseData {
            t: Vec::with_capacity(t.len()),
            p: Vec::with_capacity(t.len()),
            q: Vec::with_capacity(t.len()),
        };
        for (i, ((&ti, pi), qi)) in t.iter().zip(&p).zip(&q).enumerate() {
            if !ti.is_finite() || pi.iter().any(|v| !v.is_finite()) {
                return Err(Error::invalid(
                    "pose data",
                    format!("row {i}: time {ti} or position {pi:?} is not finite"),
                ));
            }
            let qi = so3::from_xyzw(*qi)
                .map_err(|e| Error::invalid("pose data", format!("row {i}: {e}")))?;
            out.t.push(ti);
            out.p.push(Vector3::from(*pi));
            out.q.push(qi);
        }
        Ok(out)
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.t.len()
    }

    /// True when there are no samples.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }

    /// Appends another set of samples (e.g. the next demonstration).
    pub fn extend(&mut self, other: &PoseData) {
        self.t.extend_from_slice(&other.t);
        self.p.extend_from_slice(&other.p);
        self.q.extend_from_slice(&other.q);
    }

    /// Times.
    pub fn t(&self) -> &[f64] {
        &self.t
    }

    /// Positions.
    pub fn positions(&self) -> &[Vector3<f64>] {
        &self.p
    }

    /// Orientations.
    pub fn orientations(&self) -> &[UnitQuaternion<f64>] {
        &self.q
    }
}

/// Samples per block of the parallel E-step (fixed, so results do not depend on the thread count).
const CHUNK: usize = 512;

/// One component's M-step result.
struct ComponentUpdate {
    nk: f64,
    mean_t: f64,
    mean_p: Vector3<f64>,
    mean_q: UnitQuaternion<f64>,
    karcher_iter: usize,
    cov: Matrix7,
}

/// A mixture of Gaussians on R × R³ × S³.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PoseGmm {
    weights: Vec<f64>,
    means_t: Vec<f64>,
    means_p: Vec<Vector3<f64>>,
    means_q: Vec<UnitQuaternion<f64>>,
    covariances: Vec<Matrix7>,
    /// Lower Cholesky factors of the covariances.
    chol: Vec<Matrix7>,
    /// `sum ln diag L` (= 0.5 ln det Sigma).
    half_log_det: Vec<f64>,
    #[serde(flatten)]
    fit: EmReport,
    karcher_iter_max: usize,
}

fn cholesky7(c: &Matrix7, what: impl FnOnce() -> String) -> Result<(Matrix7, f64)> {
    match nalgebra::Cholesky::new(*c) {
        Some(ch) => {
            let l = ch.l();
            let hld = (0..7).map(|i| l[(i, i)].ln()).sum();
            Ok((l, hld))
        }
        None => Err(Error::not_positive_definite(
            what(),
            "increase reg_covar, use fewer components, or give demonstrations that vary in every dimension",
        )),
    }
}

/// `[t - mean_t; p - mean_p; Log_mean_q(q)]`, given `mean_q`'s inverse.
#[inline]
fn tangent7(
    t: f64,
    p: &Vector3<f64>,
    q: &UnitQuaternion<f64>,
    mean_t: f64,
    mean_p: &Vector3<f64>,
    mean_q_inv: &UnitQuaternion<f64>,
) -> [f64; 7] {
    let dp = p - mean_p;
    let r = so3::log(&(q * mean_q_inv));
    [t - mean_t, dp[0], dp[1], dp[2], r[0], r[1], r[2]]
}

/// `|L^-1 u|²` over the first four coordinates (time and position), by forward substitution into
/// `y`: a lower bound of the whole Mahalanobis distance that needs no logarithm.
#[inline]
fn mahalanobis_tp(l: &Matrix7, u: &[f64; 4], y: &mut [f64; 7]) -> f64 {
    let mut s = 0.0;
    for i in 0..4 {
        let mut v = u[i];
        for j in 0..i {
            v -= l[(i, j)] * y[j];
        }
        y[i] = v / l[(i, i)];
        s += y[i] * y[i];
    }
    s
}

/// The rest of `|L^-1 u|²` after [`mahalanobis_tp`], given the rotation coordinates.
#[inline]
fn mahalanobis_rot(l: &Matrix7, r: &Vector3<f64>, y: &mut [f64; 7]) -> f64 {
    let mut s = 0.0;
    for i in 4..7 {
        let mut v = r[i - 4];
        for j in 0..i {
            v -= l[(i, j)] * y[j];
        }
        y[i] = v / l[(i, i)];
        s += y[i] * y[i];
    }
    s
}

impl PoseGmm {
    /// A mixture from its parameters: weights (sum 1), per component the time, position and
    /// `(qx, qy, qz, qw)` orientation of its mean, and its 7×7 tangent covariance (symmetric
    /// positive definite).
    pub fn from_params(
        weights: Vec<f64>,
        means_t: Vec<f64>,
        means_p: Vec<[f64; 3]>,
        means_q: Vec<[f64; 4]>,
        covariances: Vec<Matrix7>,
    ) -> Result<Self> {
        let h = weights.len();
        if h == 0
            || means_t.len() != h
            || means_p.len() != h
            || means_q.len() != h
            || covariances.len() != h
        {
            return Err(Error::invalid(
                "pose mixture",
                format!(
                    "every parameter needs one entry per component: {h} weights, {} times, {} positions, {} quaternions, {} covariances",
                    means_t.len(),
                    means_p.len(),
                    means_q.len(),
                    covariances.len()
                ),
            ));
        }
        let sum: f64 = weights.iter().sum();
        if weights.iter().any(|w| !(*w >= 0.0)) || (sum - 1.0).abs() > 1e-6 {
            return Err(Error::invalid(
                "weights",
                format!("must be non-negative and sum to 1 (sum is {sum})"),
            ));
        }
        let mut q = Vec::with_capacity(h);
        for (k, m) in means_q.iter().enumerate() {
            q.push(so3::canonical(&so3::from_xyzw(*m).map_err(|e| {
                Error::invalid("means_q", format!("component {k}: {e}"))
            })?));
        }
        let mut g = PoseGmm {
            weights,
            means_t,
            means_p: means_p.into_iter().map(Vector3::from).collect(),
            means_q: q,
            ..PoseGmm::empty(h)
        };
        for (k, c) in covariances.iter().enumerate() {
            if c.iter().any(|v| !v.is_finite())
                || (c - c.transpose()).abs().max() > 1e-12 * c.abs().max().max(1.0)
            {
                return Err(Error::invalid(
                    "covariances",
                    format!("component {k}: must be finite and symmetric"),
                ));
            }
        }
        if g.means_t.iter().any(|v| !v.is_finite())
            || g.means_p.iter().any(|v| v.iter().any(|x| !x.is_finite()))
        {
            return Err(Error::invalid("means", "must be finite"));
        }
        g.set_covariances(covariances, "pose mixture")?;
        Ok(g)
    }

    fn set_covariances(&mut self, covariances: Vec<Matrix7>, what: &str) -> Result<()> {
        let h = covariances.len();
        self.chol.clear();
        self.half_log_det.clear();
        for (k, c) in covariances.iter().enumerate() {
            let (l, hld) = cholesky7(c, || format!("{what}: component {k} of {h}"))?;
            self.chol.push(l);
            self.half_log_det.push(hld);
        }
        self.covariances = covariances;
        Ok(())
    }

    /// Fits H components by EM on the manifold. `config` is the Euclidean model's (components,
    /// `reg_covar`, `tol`, `max_iter`, `n_init`, `init`, `seed`); `weights_init`, `means_init`
    /// and `precisions_init` are Euclidean and are refused here.
    pub fn fit(data: &PoseData, config: &GmmConfig) -> Result<Self> {
        check_settings(config)?;
        refuse_euclidean_inits(config, "pose models")?;
        let h = config.n_components;
        if data.len() < h.max(2) {
            return Err(Error::Data(format!(
                "{} pose samples cannot fit {h} components (need at least max(2, {h}))",
                data.len()
            )));
        }
        let embedding = init_embedding(data);
        let (mut g, fit) = em::best_of(
            config.n_init,
            config,
            |rng| {
                let resp = initial_resp(&embedding, config, rng)?;
                let mut g = PoseGmm::empty(h);
                g.m_step(data, &resp, None, config.reg_covar, 0, &config.cancel)?;
                Ok(g)
            },
            |g| {
                let mut steps = PoseSteps {
                    resp: vec![0.0; data.len() * h],
                    rot: vec![[0.0; 3]; data.len() * h],
                    model: g,
                    data,
                };
                em::iterate(&mut steps, config, "pose EM")
            },
        )?;
        g.fit = fit;
        g.canonicalize();
        Ok(g)
    }

    /// Every mean orientation with `qw >= 0` (the same rotations).
    fn canonicalize(&mut self) {
        for q in &mut self.means_q {
            *q = so3::canonical(q);
        }
    }

    fn empty(h: usize) -> Self {
        PoseGmm {
            weights: vec![0.0; h],
            means_t: vec![0.0; h],
            means_p: vec![Vector3::zeros(); h],
            means_q: vec![UnitQuaternion::identity(); h],
            covariances: Vec::new(),
            chol: Vec::new(),
            half_log_det: Vec::new(),
            fit: EmReport::unfitted(),
            karcher_iter_max: 0,
        }
    }

    /// The tangent vector `[t - mu_t; p - mu_p; Log_{mu_q}(q)]` of a sample at component `k`.
    pub fn tangent(&self, k: usize, t: f64, p: &Vector3<f64>, q: &UnitQuaternion<f64>) -> [f64; 7] {
        tangent7(
            t,
            p,
            q,
            self.means_t[k],
            &self.means_p[k],
            &self.means_q[k].inverse(),
        )
    }

    /// `ln eta_k + ln N(u_k | 0, Sigma_k)` per sample (rows) and component into `out` (n × H), and
    /// the rotation part of each `u_k` into `rot` (n × H). A component whose bound from the time
    /// coordinate alone, `ln eta_k - 0.5 ln det S_k - (t - mu_t)² / (2 S_k[t,t])`, or from time and
    /// position (the first four rows of the forward substitution), is more than [`FLUSH_NATS`]
    /// below the sample's best is not evaluated further (`-inf`): its responsibility would be
    /// flushed to 0 anyway, and the orientation's logarithm is not taken.
    /// Once `cancel` is raised the remaining chunks are skipped (their rows are left as they
    /// were): the caller checks the token and discards the result.
    fn weighted_log_prob(
        &self,
        data: &PoseData,
        out: &mut [f64],
        rot: &mut [[f64; 3]],
        cancel: &CancelToken,
    ) {
        let h = self.weights.len();
        out.par_chunks_mut(CHUNK * h)
            .zip(rot.par_chunks_mut(CHUNK * h))
            .enumerate()
            .for_each(|(b, (o, r))| {
                if !cancel.is_cancelled() {
                    self.log_prob_rows(data, b * CHUNK, o, r)
                }
            });
    }

    /// [`PoseGmm::weighted_log_prob`] for the samples from `start` on (as many as `out` holds).
    fn log_prob_rows(&self, data: &PoseData, start: usize, out: &mut [f64], rot: &mut [[f64; 3]]) {
        let h = self.weights.len();
        let c: Vec<f64> = (0..h)
            .map(|k| self.weights[k].ln() - 3.5 * LN_2PI - self.half_log_det[k])
            .collect();
        let mu_inv: Vec<UnitQuaternion<f64>> = self.means_q.iter().map(|q| q.inverse()).collect();
        let mut bound = vec![0.0; h];
        for (j, (row, rrow)) in out.chunks_mut(h).zip(rot.chunks_mut(h)).enumerate() {
            let i = start + j;
            for k in 0..h {
                let y0 = (data.t[i] - self.means_t[k]) / self.chol[k][(0, 0)];
                bound[k] = c[k] - 0.5 * y0 * y0;
            }
            let first = (0..h)
                .max_by(|&a, &b| bound[a].total_cmp(&bound[b]))
                .unwrap_or(0);
            let mut best = f64::NEG_INFINITY;
            let mut y = [0.0; 7];
            for k in std::iter::once(first).chain((0..h).filter(|&k| k != first)) {
                if bound[k] < best - FLUSH_NATS {
                    row[k] = f64::NEG_INFINITY;
                    continue;
                }
                let dp = data.p[i] - self.means_p[k];
                let u = [data.t[i] - self.means_t[k], dp[0], dp[1], dp[2]];
                let m_tp = mahalanobis_tp(&self.chol[k], &u, &mut y);
                if c[k] - 0.5 * m_tp < best - FLUSH_NATS {
                    row[k] = f64::NEG_INFINITY;
                    continue;
                }
                let r = so3::log(&(data.q[i] * mu_inv[k]));
                rrow[k] = [r[0], r[1], r[2]];
                row[k] = c[k] - 0.5 * (m_tp + mahalanobis_rot(&self.chol[k], &r, &mut y));
                best = best.max(row[k]);
            }
        }
    }

    /// Responsibilities into `resp` (n × H, those below `e^-FLUSH_NATS` flushed to 0, as the
    /// Euclidean EM does) and the rotation tangents at the current means into `rot`; returns the
    /// mean log-likelihood. Runs on the current rayon pool in fixed chunks of samples, so the
    /// result does not depend on the number of threads.
    fn e_step(
        &self,
        data: &PoseData,
        resp: &mut [f64],
        rot: &mut [[f64; 3]],
        cancel: &CancelToken,
    ) -> f64 {
        let h = self.weights.len();
        self.weighted_log_prob(data, resp, rot, cancel);
        let partial: Vec<f64> = resp
            .par_chunks_mut(CHUNK * h)
            .map(|block| {
                let mut total = 0.0;
                for row in block.chunks_mut(h) {
                    let lse = log_sum_exp(row);
                    total += lse;
                    row.iter_mut().for_each(|v| {
                        let d = *v - lse;
                        *v = if d < -FLUSH_NATS { 0.0 } else { d.exp() };
                    });
                }
                total
            })
            .collect();
        partial.iter().sum::<f64>() / data.len() as f64
    }

    /// Weights, means (Karcher for the orientation, from the chordal mean when `rot` is None, else
    /// from the current mean, whose tangents `rot` the E-step left) and covariances (scatter at
    /// the new mean + `reg_covar` I). Samples with responsibility 0 are skipped.
    fn m_step(
        &mut self,
        data: &PoseData,
        resp: &[f64],
        rot: Option<&[[f64; 3]]>,
        reg: f64,
        iter: usize,
        cancel: &CancelToken,
    ) -> Result<()> {
        let h = self.weights.len();
        let parts: Vec<ComponentUpdate> = (0..h)
            .into_par_iter()
            .map(|k| self.update_component(data, resp, rot, reg, k, cancel))
            .collect();
        cancel.check()?;
        let mut covs = Vec::with_capacity(h);
        for (k, u) in parts.into_iter().enumerate() {
            self.weights[k] = u.nk;
            self.means_t[k] = u.mean_t;
            self.means_p[k] = u.mean_p;
            self.means_q[k] = u.mean_q;
            self.karcher_iter_max = self.karcher_iter_max.max(u.karcher_iter);
            covs.push(u.cov);
        }
        let total: f64 = self.weights.iter().sum();
        self.weights.iter_mut().for_each(|w| *w /= total);
        let what = if iter == 0 {
            "pose GMM (initialization)".to_string()
        } else {
            format!("pose GMM after EM iteration {iter}")
        };
        self.set_covariances(covs, &what)
    }

    /// The M-step of component k (see [`PoseGmm::m_step`]).
    fn update_component(
        &self,
        data: &PoseData,
        resp: &[f64],
        rot: Option<&[[f64; 3]]>,
        reg: f64,
        k: usize,
        cancel: &CancelToken,
    ) -> ComponentUpdate {
        let stop = || cancel.is_cancelled();
        let h = self.weights.len();
        let n = data.len();
        let (mut idx, mut w, mut qs) = (Vec::new(), Vec::new(), Vec::new());
        for i in 0..n {
            let r = resp[i * h + k];
            if r != 0.0 {
                idx.push(i);
                w.push(r);
                qs.push(data.q[i]);
            }
        }
        let nk = w.iter().sum::<f64>() + 10.0 * f64::EPSILON;
        let mean_t = idx.iter().zip(&w).map(|(&i, w)| w * data.t[i]).sum::<f64>() / nk;
        let mean_p = idx
            .iter()
            .zip(&w)
            .map(|(&i, w)| *w * data.p[i])
            .sum::<Vector3<f64>>()
            / nk;
        let (mean_q, karcher_iter) = if qs.is_empty() {
            (self.means_q[k], 0)
        } else if let Some(rot) = rot {
            let mut first = so3::KarcherSums::new();
            for (&i, &wi) in idx.iter().zip(&w) {
                first.add(wi, &Vector3::from(rot[i * h + k]));
            }
            so3::karcher_mean_until(&qs, &w, self.means_q[k], Some(first), &stop)
        } else {
            so3::karcher_mean_until(&qs, &w, so3::chordal_mean(&qs, &w), None, &stop)
        };
        let mut cov = Matrix7::zeros();
        let mu_inv = mean_q.inverse();
        for (&i, &wi) in idx.iter().zip(&w) {
            let u = Vector7::from(tangent7(
                data.t[i], &data.p[i], &data.q[i], mean_t, &mean_p, &mu_inv,
            ));
            cov += wi * u * u.transpose();
        }
        cov /= nk;
        for d in 0..7 {
            cov[(d, d)] += reg;
        }
        ComponentUpdate {
            nk,
            mean_t,
            mean_p,
            mean_q,
            karcher_iter,
            cov,
        }
    }

    /// Per-sample log-likelihood.
    pub fn score_samples(&self, data: &PoseData) -> Vec<f64> {
        let h = self.weights.len();
        let mut lp = vec![0.0; data.len() * h];
        self.weighted_log_prob(
            data,
            &mut lp,
            &mut vec![[0.0; 3]; data.len() * h],
            &CancelToken::default(),
        );
        lp.chunks(h).map(log_sum_exp).collect()
    }

    /// Posterior component probabilities (n × H, row-major).
    pub fn predict_proba(&self, data: &PoseData) -> Vec<f64> {
        let h = self.weights.len();
        let mut resp = vec![0.0; data.len() * h];
        self.e_step(
            data,
            &mut resp,
            &mut vec![[0.0; 3]; data.len() * h],
            &CancelToken::default(),
        );
        resp
    }

    /// Number of components H.
    pub fn n_components(&self) -> usize {
        self.weights.len()
    }
    /// Mixing weights.
    pub fn weights(&self) -> &[f64] {
        &self.weights
    }
    /// Mean times.
    pub fn means_t(&self) -> &[f64] {
        &self.means_t
    }
    /// Mean positions.
    pub fn means_p(&self) -> &[Vector3<f64>] {
        &self.means_p
    }
    /// Mean orientations (`qw >= 0`).
    pub fn means_q(&self) -> &[UnitQuaternion<f64>] {
        &self.means_q
    }
    /// 7×7 tangent covariances on `[t, p, rotation]`.
    pub fn covariances(&self) -> &[Matrix7] {
        &self.covariances
    }
    /// Whether EM converged (false for [`PoseGmm::from_params`]).
    pub fn converged(&self) -> bool {
        self.fit.converged
    }
    /// EM iterations run.
    pub fn n_iter(&self) -> usize {
        self.fit.n_iter
    }
    /// Mean log-likelihood at the last E-step.
    pub fn lower_bound(&self) -> f64 {
        self.fit.lower_bound
    }
    /// The lower bound after each EM iteration of the kept initialization.
    pub fn lower_bound_history(&self) -> &[f64] {
        &self.fit.lower_bound_history
    }
    /// The most Karcher-mean iterations any M-step used (cap [`so3::KARCHER_MAX_ITER`]).
    pub fn karcher_iter_max(&self) -> usize {
        self.karcher_iter_max
    }
}

/// One EM run of a [`PoseGmm`]: the model, its data, the responsibilities and the rotation
/// tangents the E-step leaves for the M-step's Karcher means.
struct PoseSteps<'a> {
    model: &'a mut PoseGmm,
    data: &'a PoseData,
    resp: Vec<f64>,
    rot: Vec<[f64; 3]>,
}

impl EmSteps<GmmConfig> for PoseSteps<'_> {
    fn e_step(&mut self, config: &GmmConfig) -> f64 {
        self.model
            .e_step(self.data, &mut self.resp, &mut self.rot, &config.cancel)
    }

    fn m_step(&mut self, config: &GmmConfig, iter: usize) -> Result<()> {
        self.model.m_step(
            self.data,
            &self.resp,
            Some(&self.rot),
            config.reg_covar,
            iter,
            &config.cancel,
        )
    }
}

/// The Euclidean embedding the k-means and random initializations run on: `[t, p, Log_m(q)]` at the
/// Karcher mean m of all orientations (the time init only reads t).
fn init_embedding(data: &PoseData) -> Data {
    Data::new(&init_embedding_matrix(data))
}

/// [`init_embedding`]'s matrix, n x 7.
fn init_embedding_matrix(data: &PoseData) -> nalgebra::DMatrix<f64> {
    let n = data.len();
    let ones = vec![1.0; n];
    let (m, _) = so3::karcher_mean(&data.q, &ones, so3::chordal_mean(&data.q, &ones));
    nalgebra::DMatrix::from_fn(n, 7, |i, j| match j {
        0 => data.t[i],
        1..=3 => data.p[i][j - 1],
        _ => so3::log_at(&m, &data.q[i])[j - 4],
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mixture::gmm::InitMethod;

    fn turning(n: usize, flip: bool) -> PoseData {
        let t: Vec<f64> = (0..n).map(|i| i as f64 / (n - 1) as f64).collect();
        let p = t
            .iter()
            .map(|&t| [0.2 * t, 0.05 * (3.0 * t).sin(), 0.3])
            .collect();
        let q = t
            .iter()
            .enumerate()
            .map(|(i, &t)| {
                let r = so3::exp(&Vector3::new(
                    0.3 * t,
                    -0.2 * t * t,
                    0.8 * t + 0.01 * (7.0 * t).sin(),
                ));
                let c = so3::to_xyzw(&r);
                if flip && i % 3 == 1 { c.map(|v| -v) } else { c }
            })
            .collect();
        PoseData::new(t, p, q).unwrap()
    }

    #[test]
    fn sign_flips_of_data_rows_change_nothing() {
        let config = GmmConfig {
            n_components: 4,
            init: InitMethod::Time,
            ..Default::default()
        };
        let a = PoseGmm::fit(&turning(200, false), &config).unwrap();
        let b = PoseGmm::fit(&turning(200, true), &config).unwrap();
        assert_eq!(a.n_iter(), b.n_iter());
        for k in 0..4 {
            assert!((a.means_q[k].coords - b.means_q[k].coords).norm() < 1e-12);
            assert!((a.covariances[k] - b.covariances[k]).abs().max() < 1e-12);
        }
        let (ra, rb) = (
            PoseRegressor::new(&a).predict(0.37).unwrap(),
            PoseRegressor::new(&b).predict(0.37).unwrap(),
        );
        assert!((ra.orientation.coords - rb.orientation.coords).norm() < 1e-12);
    }

    #[test]
    fn regression_follows_the_demonstrated_turn() {
        let data = turning(300, true);
        let config = GmmConfig {
            n_components: 6,
            init: InitMethod::Time,
            ..Default::default()
        };
        let g = PoseGmm::fit(&data, &config).unwrap();
        let r = PoseRegressor::new(&g);
        for i in (10..290).step_by(20) {
            let pr = r.predict(data.t[i]).unwrap();
            assert!(
                so3::angle_between(&pr.orientation, &data.q[i]) < 0.01,
                "sample {i}"
            );
            assert!((pr.position - data.p[i]).norm() < 0.005);
            assert!(pr.covariance.cholesky().is_some());
        }
    }
}
