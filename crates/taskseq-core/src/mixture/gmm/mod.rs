//! Full-covariance Gaussian mixture models fitted by expectation-maximization (docs/METHOD.md 2.1).
//!
//! The algorithm follows scikit-learn's `GaussianMixture(covariance_type="full")` step for step, so
//! that, given the same initial weights, means and precisions, it reproduces scikit-learn's fitted
//! parameters, iteration count and score: log-space E-step with upper-triangular precision Cholesky
//! factors, `nk + 10 eps` in the M-step, `reg_covar` added to every covariance diagonal, convergence
//! on the change of the mean log-likelihood. The `time` initialization (docs/METHOD.md 2.1) is ours.
//!
//! Conditioning (GMR) lives in [`crate::mixture::gmr`].

mod check;
mod init;
mod kernel;
pub(crate) mod kmeans;
mod sample;
pub mod tp;

pub(crate) use check::{check_settings, refuse_euclidean_inits, validate_params};
use check::{validate_data, validate_inits};
pub(crate) use init::initial_resp;
use init::initialize;

use nalgebra::{DMatrix, DVector};
use rand::rngs::StdRng;
use rand::{Rng, RngExt};
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::cancel::CancelToken;
use crate::error::{Error, Result, check_finite, check_symmetric};
use crate::math::gaussian::{LN_2PI, cholesky_lower, singular_factor};
use crate::math::log_sum_exp;
use crate::mixture::em::{self, EmReport, EmSteps};
use kernel::{Blocks, EmKernel, Moments, packed_upper};

/// How EM chooses its starting point (scikit-learn's `init_params`, plus `time`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum InitMethod {
    /// k-means++ seeded Lloyd, then one M-step from the hard labels.
    #[default]
    #[serde(rename = "kmeans")]
    KMeans,
    /// One-hot responsibilities on H points chosen by k-means++.
    #[serde(rename = "k-means++")]
    KMeansPlusPlus,
    /// Uniform random responsibilities, normalized per sample.
    Random,
    /// One-hot responsibilities on H distinct random samples.
    RandomFromData,
    /// H equal bins over the range of the first (time) column; each bin gives one component.
    Time,
}

impl InitMethod {
    /// Parses scikit-learn's spelling (`kmeans`, `k-means++`, `random`, `random_from_data`) or `time`.
    pub fn parse(s: &str) -> Result<Self> {
        Ok(match s {
            "kmeans" => InitMethod::KMeans,
            "k-means++" => InitMethod::KMeansPlusPlus,
            "random" => InitMethod::Random,
            "random_from_data" => InitMethod::RandomFromData,
            "time" => InitMethod::Time,
            other => {
                return Err(Error::invalid(
                    "init_params",
                    format!(
                        "unknown value '{other}'; expected one of kmeans, k-means++, random, random_from_data, time"
                    ),
                ));
            }
        })
    }
}

/// EM settings. Defaults are scikit-learn's (`reg_covar` 1e-6, `tol` 1e-3, `max_iter` 100,
/// `n_init` 1, `kmeans` init) with seed 0.
#[derive(Debug, Clone, PartialEq)]
pub struct GmmConfig {
    /// Number of components H (>= 1).
    pub n_components: usize,
    /// Added to the diagonal of every covariance (>= 0).
    pub reg_covar: f64,
    /// Convergence threshold on the change of the mean log-likelihood (>= 0).
    pub tol: f64,
    /// Maximum number of EM iterations per initialization (>= 1).
    pub max_iter: usize,
    /// Number of initializations; the one with the best final lower bound is kept (>= 1).
    pub n_init: usize,
    /// Initialization method, used for whatever the `*_init` fields below do not give.
    pub init: InitMethod,
    /// User-given initial weights (length H), scikit-learn's `weights_init`.
    pub weights_init: Option<DVector<f64>>,
    /// User-given initial means (H x D), scikit-learn's `means_init`.
    pub means_init: Option<DMatrix<f64>>,
    /// User-given initial precision matrices (H of D x D), scikit-learn's `precisions_init`.
    pub precisions_init: Option<Vec<DMatrix<f64>>>,
    /// Seed of the RNG used by the random initializations.
    pub seed: u64,
    /// Raised from another thread, it stops EM at its next iteration with
    /// [`Error::Cancelled`] (for every model fitted with these settings).
    pub cancel: CancelToken,
}

impl Default for GmmConfig {
    fn default() -> Self {
        GmmConfig {
            n_components: 1,
            reg_covar: 1e-6,
            tol: 1e-3,
            max_iter: 100,
            n_init: 1,
            init: InitMethod::KMeans,
            weights_init: None,
            means_init: None,
            precisions_init: None,
            seed: 0,
            cancel: CancelToken::default(),
        }
    }
}

impl em::LoopSettings for GmmConfig {
    fn max_iter(&self) -> usize {
        self.max_iter
    }
    fn tol(&self) -> f64 {
        self.tol
    }
    fn seed(&self) -> u64 {
        self.seed
    }
    fn cancel(&self) -> &CancelToken {
        &self.cancel
    }
}

/// A fitted (or given) full-covariance Gaussian mixture over D dimensions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Gmm {
    weights: DVector<f64>,
    means: DMatrix<f64>,
    covariances: Vec<DMatrix<f64>>,
    /// Upper-triangular P_h with precision_h = P_h P_h' (scikit-learn's `precisions_cholesky_`).
    precisions_chol: Vec<DMatrix<f64>>,
    /// sum ln diag(P_h), i.e. -0.5 ln |Sigma_h|.
    log_det_prec_chol: Vec<f64>,
    #[serde(flatten)]
    fit: EmReport,
}

/// Above this dimension the products go through nalgebra's gemm (matrixmultiply, with runtime
/// SIMD dispatch); at or below it nalgebra uses an unblocked path, so small D has its own loops.
const GEMM_MIN_DIM: usize = 5;

/// A data matrix, column-major (for the BLAS-like kernels) and row-major (for per-sample loops).
pub(crate) struct Data {
    cols: DMatrix<f64>,
    x: Vec<f64>,
    n: usize,
    d: usize,
}

/// Scratch matrices of the E-step, allocated once per fit.
struct Scratch {
    /// X P_k, n x D.
    y: DMatrix<f64>,
    /// Weighted log-probabilities, n x H.
    lp: DMatrix<f64>,
    /// sqrt(r_k) (X - mu_k), n x D.
    w: DMatrix<f64>,
}

impl Scratch {
    fn new(n: usize, d: usize, h: usize) -> Self {
        Scratch {
            y: DMatrix::zeros(n, d),
            lp: DMatrix::zeros(n, h),
            w: DMatrix::zeros(n, d),
        }
    }
}

impl Data {
    pub(crate) fn new(x: &DMatrix<f64>) -> Self {
        let (n, d) = x.shape();
        let mut v = Vec::with_capacity(n * d);
        for i in 0..n {
            for j in 0..d {
                v.push(x[(i, j)]);
            }
        }
        Data {
            cols: x.clone(),
            x: v,
            n,
            d,
        }
    }
    fn row(&self, i: usize) -> &[f64] {
        &self.x[i * self.d..(i + 1) * self.d]
    }
}

/// Upper-triangular precision Cholesky factor P = inv(L)' of a covariance, plus sum ln diag(P).
/// `k` is the component, recorded in the error.
fn precision_cholesky(
    cov: &DMatrix<f64>,
    k: usize,
    context: impl FnOnce() -> String,
) -> Result<(DMatrix<f64>, f64)> {
    let l = cholesky_lower(cov, "").map_err(|e| match e {
        Error::NotPositiveDefinite { hint, pivot, .. } => Error::NotPositiveDefinite {
            context: context(),
            hint: format!("{hint}; fitting with a larger reg_covar usually fixes this"),
            component: Some(k),
            pivot,
        },
        other => other,
    })?;
    let d = cov.nrows();
    let inv_l = l
        .solve_lower_triangular(&DMatrix::identity(d, d))
        .ok_or_else(|| singular_factor(&l))?;
    let p = inv_l.transpose();
    let ld = (0..d).map(|i| p[(i, i)].ln()).sum();
    Ok((p, ld))
}

/// Upper-triangular U with `prec = U U'` (scikit-learn's `_compute_precision_cholesky_from_precisions`):
/// the lower Cholesky factor of the index-reversed matrix, reversed back.
fn precision_cholesky_from_precision(prec: &DMatrix<f64>, h: usize) -> Result<(DMatrix<f64>, f64)> {
    let d = prec.nrows();
    let flipped = DMatrix::from_fn(d, d, |i, j| prec[(d - 1 - i, d - 1 - j)]);
    let l = cholesky_lower(&flipped, &format!("precisions_init[{h}]"))?;
    let u = DMatrix::from_fn(d, d, |i, j| l[(d - 1 - i, d - 1 - j)]);
    let ld = (0..d).map(|i| u[(i, i)].ln()).sum();
    Ok((u, ld))
}

impl Gmm {
    /// Builds a mixture from its parameters: `weights` (H, summing to 1 within 1e-6, renormalized),
    /// `means` (H x D) and `covariances` (H of D x D, symmetric positive definite).
    pub fn from_params(
        weights: DVector<f64>,
        means: DMatrix<f64>,
        covariances: Vec<DMatrix<f64>>,
    ) -> Result<Self> {
        validate_params(weights.as_slice(), &means, &covariances)?;
        let h = weights.len();
        let weights = &weights / weights.sum();
        let mut precisions_chol = Vec::with_capacity(h);
        let mut log_det_prec_chol = Vec::with_capacity(h);
        for (k, c) in covariances.iter().enumerate() {
            let (p, ld) = precision_cholesky(c, k, || format!("covariances[{k}]"))?;
            precisions_chol.push(p);
            log_det_prec_chol.push(ld);
        }
        Ok(Gmm {
            weights,
            means,
            covariances,
            precisions_chol,
            log_det_prec_chol,
            fit: EmReport::unfitted(),
        })
    }

    /// Fits a mixture to the rows of `x` (n x D) by EM as configured.
    ///
    /// For D <= 16 each iteration is one fused, vectorized pass over the data
    /// (`em_kernel.rs`); above, a blocked-matrix-product E-step and M-step. Both compute
    /// scikit-learn's quantities (tested against each other and against scikit-learn).
    pub fn fit(x: &DMatrix<f64>, config: &GmmConfig) -> Result<Self> {
        Self::fit_impl(x, config, true)
    }

    fn fit_impl(x: &DMatrix<f64>, config: &GmmConfig, allow_fused: bool) -> Result<Self> {
        check_settings(config)?;
        let h = config.n_components;
        validate_data(x, h)?;
        let data = Data::new(x);
        validate_inits(config, data.d)?;
        // When every parameter is user-given, every initialization is the same: run it once.
        let all_given = config.weights_init.is_some()
            && config.means_init.is_some()
            && config.precisions_init.is_some();
        let n_init = if all_given { 1 } else { config.n_init };
        let (mut model, fit) = em::best_of(
            n_init,
            config,
            |rng| initialize(&data, config, rng),
            |model| em::iterate(&mut GmmSteps::new(model, &data, allow_fused), config, "EM"),
        )?;
        model.fit = fit;
        Ok(model)
    }

    /// The current parameters in the fused kernel's layout: means (H x D row-major), precision
    /// Cholesky factors packed column by column, and `ln w_k + ln |P_k| - D/2 ln 2 pi`.
    fn kernel_params(&self) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let (h, d) = (self.n_components(), self.dim());
        let means = (0..h)
            .flat_map(|k| (0..d).map(move |i| (k, i)))
            .map(|(k, i)| self.means[(k, i)])
            .collect();
        let mut chol = Vec::with_capacity(h * d * (d + 1) / 2);
        for p in &self.precisions_chol {
            for j in 0..d {
                for i in 0..=j {
                    chol.push(p[(i, j)]);
                }
            }
        }
        let base = -0.5 * d as f64 * LN_2PI;
        let consts = (0..h)
            .map(|k| base + self.log_det_prec_chol[k] + self.weights[k].ln())
            .collect();
        (means, chol, consts)
    }

    /// The M-step from the fused pass's sums around the current means mu: with `N = sum r`,
    /// `nk = N + 10 eps` (scikit-learn's guard), `delta = (S1 - 10 eps mu) / nk` is the change of
    /// the mean (so the new mean `mu + delta` equals `sum r x / nk`), and
    /// `sum r (x - mu - delta)(x - mu - delta)' = S2 - S1 delta' - delta S1' + N delta delta'`.
    fn m_step_from_moments(&mut self, m: &Moments, reg_covar: f64, iter: usize) -> Result<()> {
        let (h, d) = (self.n_components(), self.dim());
        let t = d * (d + 1) / 2;
        let eps10 = 10.0 * f64::EPSILON;
        let mut nk = DVector::zeros(h);
        let mut means = DMatrix::zeros(h, d);
        let mut covs = Vec::with_capacity(h);
        for k in 0..h {
            let n_raw = m.nk[k];
            nk[k] = n_raw + eps10;
            let s1 = &m.s1[k * d..(k + 1) * d];
            let s2 = &m.s2[k * t..(k + 1) * t];
            let delta: Vec<f64> = (0..d)
                .map(|i| (s1[i] - eps10 * self.means[(k, i)]) / nk[k])
                .collect();
            for i in 0..d {
                means[(k, i)] = self.means[(k, i)] + delta[i];
            }
            let mut c = DMatrix::zeros(d, d);
            for i in 0..d {
                for j in i..d {
                    let v = (s2[packed_upper(d, i, j)] - s1[i] * delta[j] - delta[i] * s1[j]
                        + n_raw * delta[i] * delta[j])
                        / nk[k];
                    c[(i, j)] = v;
                    c[(j, i)] = v;
                }
                c[(i, i)] += reg_covar;
            }
            covs.push(c);
        }
        self.set_parameters(nk, means, covs, iter)
    }

    /// The end of an M-step: weights `nk / sum nk`, the new means and covariances, and their
    /// precision Cholesky factors (an error naming the component if one is not positive definite).
    fn set_parameters(
        &mut self,
        nk: DVector<f64>,
        means: DMatrix<f64>,
        covs: Vec<DMatrix<f64>>,
        iter: usize,
    ) -> Result<()> {
        let h = self.n_components();
        self.weights = &nk / nk.sum();
        self.means = means;
        for (k, c) in covs.iter().enumerate() {
            let (p, ld) = precision_cholesky(c, k, || {
                format!("GMM component {k} of {h} (EM iteration {iter})")
            })?;
            self.precisions_chol[k] = p;
            self.log_det_prec_chol[k] = ld;
        }
        self.covariances = covs;
        Ok(())
    }

    /// Fills column h of `lp` (n x H) with ln(eta_h) + ln N(x_n | mu_h, Sigma_h) for every row of
    /// `x`: `|X P_h - mu_h' P_h|^2` row by row, with `X P_h` by a blocked matrix product.
    fn log_prob_into(&self, x: &DMatrix<f64>, lp: &mut DMatrix<f64>, y: &mut DMatrix<f64>) {
        let (n, d) = x.shape();
        let base = -0.5 * d as f64 * LN_2PI;
        for k in 0..self.n_components() {
            let p = &self.precisions_chol[k];
            if d > GEMM_MIN_DIM {
                y.gemm(1.0, x, p, 0.0);
            } else {
                // Small D: P is upper triangular, so column j of X P is sum_{i <= j} P_ij X_i
                // (contiguous axpys that vectorize; nalgebra's small-matrix path does not).
                let xs = x.as_slice();
                let ys = y.as_mut_slice();
                for j in 0..d {
                    let yj = &mut ys[j * n..(j + 1) * n];
                    yj.iter_mut().for_each(|v| *v = 0.0);
                    for i in 0..=j {
                        let pij = p[(i, j)];
                        for (o, &xv) in yj.iter_mut().zip(&xs[i * n..(i + 1) * n]) {
                            *o += pij * xv;
                        }
                    }
                }
            }
            let offset = self.means.row(k) * p;
            let col = &mut lp.as_mut_slice()[k * n..(k + 1) * n];
            col.iter_mut().for_each(|v| *v = 0.0);
            let ys = y.as_slice();
            for j in 0..d {
                let o = offset[j];
                for (c, &v) in col.iter_mut().zip(&ys[j * n..(j + 1) * n]) {
                    let e = v - o;
                    *c += e * e;
                }
            }
            let add = base + self.log_det_prec_chol[k] + self.weights[k].ln();
            col.iter_mut().for_each(|v| *v = -0.5 * *v + add);
        }
    }

    /// E-step: responsibilities into `resp` (n x H, row-major); returns the mean log-likelihood.
    fn e_step(&self, data: &Data, resp: &mut [f64], scratch: &mut Scratch) -> f64 {
        let h = self.n_components();
        let n = data.n;
        self.log_prob_into(&data.cols, &mut scratch.lp, &mut scratch.y);
        let lp = scratch.lp.as_slice();
        let mut total = 0.0;
        for i in 0..n {
            let r = &mut resp[i * h..(i + 1) * h];
            let mut m = f64::NEG_INFINITY;
            for k in 0..h {
                r[k] = lp[k * n + i];
                m = m.max(r[k]);
            }
            let mut sum = 0.0;
            for v in r.iter_mut() {
                *v = (*v - m).exp();
                sum += *v;
            }
            total += m + sum.ln();
            let inv = 1.0 / sum;
            r.iter_mut().for_each(|v| *v *= inv);
        }
        total / n as f64
    }

    /// M-step from responsibilities (n x H, row-major).
    fn m_step(
        &mut self,
        data: &Data,
        resp: &[f64],
        reg_covar: f64,
        iter: usize,
        w: &mut DMatrix<f64>,
    ) -> Result<()> {
        let (weights, means, covs) =
            estimate_parameters(data, resp, self.n_components(), reg_covar, w);
        self.set_parameters(weights, means, covs, iter)
    }

    /// Number of components H.
    pub fn n_components(&self) -> usize {
        self.weights.len()
    }
    /// Dimension D.
    pub fn dim(&self) -> usize {
        self.means.ncols()
    }
    /// Mixing weights (H).
    pub fn weights(&self) -> &DVector<f64> {
        &self.weights
    }
    /// Means (H x D).
    pub fn means(&self) -> &DMatrix<f64> {
        &self.means
    }
    /// Covariances (H of D x D).
    pub fn covariances(&self) -> &[DMatrix<f64>] {
        &self.covariances
    }
    /// Upper-triangular precision Cholesky factors P_h, precision_h = P_h P_h' (scikit-learn's `precisions_cholesky_`).
    pub fn precisions_cholesky(&self) -> &[DMatrix<f64>] {
        &self.precisions_chol
    }
    /// Precision matrices P_h P_h'.
    pub fn precisions(&self) -> Vec<DMatrix<f64>> {
        self.precisions_chol
            .iter()
            .map(|p| p * p.transpose())
            .collect()
    }
    /// Whether EM stopped on the tolerance (false for a mixture built by [`Gmm::from_params`]).
    pub fn converged(&self) -> bool {
        self.fit.converged
    }
    /// EM iterations run by the kept initialization.
    pub fn n_iter(&self) -> usize {
        self.fit.n_iter
    }
    /// Final lower bound (mean log-likelihood of the last E-step) of the kept initialization.
    pub fn lower_bound(&self) -> f64 {
        self.fit.lower_bound
    }
    /// Lower bound after each EM iteration of the kept initialization.
    pub fn lower_bound_history(&self) -> &[f64] {
        &self.fit.lower_bound_history
    }

    fn check_x(&self, x: &DMatrix<f64>) -> Result<Data> {
        if x.ncols() != self.dim() {
            return Err(Error::invalid(
                "X",
                format!("expected {} columns, got {}", self.dim(), x.ncols()),
            ));
        }
        check_finite("X", x.as_slice())?;
        Ok(Data::new(x))
    }

    /// Weighted log-probabilities, n x H row-major.
    fn weighted_log_prob(&self, data: &Data) -> Vec<f64> {
        let h = self.n_components();
        let mut lp = DMatrix::zeros(data.n, h);
        let mut y = DMatrix::zeros(data.n, data.d);
        self.log_prob_into(&data.cols, &mut lp, &mut y);
        let mut out = vec![0.0; data.n * h];
        for i in 0..data.n {
            for k in 0..h {
                out[i * h + k] = lp[(i, k)];
            }
        }
        out
    }

    /// Log-density of the mixture at each row of `x`.
    pub fn score_samples(&self, x: &DMatrix<f64>) -> Result<DVector<f64>> {
        let data = self.check_x(x)?;
        let h = self.n_components();
        let w = self.weighted_log_prob(&data);
        Ok(DVector::from_iterator(
            data.n,
            (0..data.n).map(|i| log_sum_exp(&w[i * h..(i + 1) * h])),
        ))
    }

    /// Mean log-likelihood of the rows of `x`.
    pub fn score(&self, x: &DMatrix<f64>) -> Result<f64> {
        let s = self.score_samples(x)?;
        if s.is_empty() {
            return Err(Error::invalid("X", "no samples"));
        }
        Ok(s.mean())
    }

    /// Posterior probability of each component for each row of `x` (n x H).
    pub fn predict_proba(&self, x: &DMatrix<f64>) -> Result<DMatrix<f64>> {
        let data = self.check_x(x)?;
        let h = self.n_components();
        let mut w = self.weighted_log_prob(&data);
        for i in 0..data.n {
            let r = &mut w[i * h..(i + 1) * h];
            let lse = log_sum_exp(r);
            r.iter_mut().for_each(|v| *v = (*v - lse).exp());
        }
        Ok(DMatrix::from_row_slice(data.n, h, &w))
    }

    /// Most probable component for each row of `x`.
    pub fn predict(&self, x: &DMatrix<f64>) -> Result<Vec<usize>> {
        let data = self.check_x(x)?;
        let h = self.n_components();
        let w = self.weighted_log_prob(&data);
        Ok((0..data.n)
            .map(|i| {
                let r = &w[i * h..(i + 1) * h];
                (0..h).fold(0, |best, k| if r[k] > r[best] { k } else { best })
            })
            .collect())
    }

    /// Number of free parameters p = H D(D+1)/2 + H D + H - 1.
    pub fn n_parameters(&self) -> usize {
        let (h, d) = (self.n_components(), self.dim());
        h * d * (d + 1) / 2 + h * d + h - 1
    }

    /// Bayesian information criterion `-2 score n + p ln n`.
    pub fn bic(&self, x: &DMatrix<f64>) -> Result<f64> {
        let n = x.nrows() as f64;
        Ok(-2.0 * self.score(x)? * n + self.n_parameters() as f64 * n.ln())
    }

    /// Akaike information criterion `-2 score n + 2 p`.
    pub fn aic(&self, x: &DMatrix<f64>) -> Result<f64> {
        let n = x.nrows() as f64;
        Ok(-2.0 * self.score(x)? * n + 2.0 * self.n_parameters() as f64)
    }
}

/// One EM run of a [`Gmm`] on its data: for D <= MAX_DIM one fused, vectorized pass per
/// iteration (`kernel.rs`); above, the blocked-matrix-product E-step and M-step.
struct GmmSteps<'a> {
    model: &'a mut Gmm,
    data: &'a Data,
    fused: Option<(EmKernel, Blocks)>,
    moments: Moments,
    resp: Vec<f64>,
    scratch: Scratch,
}

impl<'a> GmmSteps<'a> {
    fn new(model: &'a mut Gmm, data: &'a Data, allow_fused: bool) -> Self {
        let h = model.n_components();
        let fused = EmKernel::new(h, data.d)
            .filter(|_| allow_fused)
            .map(|k| (k, Blocks::new(&data.cols)));
        let (resp, scratch) = if fused.is_some() {
            (Vec::new(), Scratch::new(0, 0, 0))
        } else {
            (vec![0.0; data.n * h], Scratch::new(data.n, data.d, h))
        };
        let moments = Moments {
            nk: Vec::new(),
            s1: Vec::new(),
            s2: Vec::new(),
        };
        GmmSteps {
            model,
            data,
            fused,
            moments,
            resp,
            scratch,
        }
    }
}

impl EmSteps<GmmConfig> for GmmSteps<'_> {
    fn e_step(&mut self, _config: &GmmConfig) -> f64 {
        match &mut self.fused {
            Some((kernel, blocks)) => {
                let (means, chol, consts) = self.model.kernel_params();
                kernel.pass(blocks, &means, &chol, &consts, &mut self.moments) / self.data.n as f64
            }
            None => self
                .model
                .e_step(self.data, &mut self.resp, &mut self.scratch),
        }
    }

    fn m_step(&mut self, config: &GmmConfig, iter: usize) -> Result<()> {
        if self.fused.is_some() {
            self.model
                .m_step_from_moments(&self.moments, config.reg_covar, iter)
        } else {
            self.model.m_step(
                self.data,
                &self.resp,
                config.reg_covar,
                iter,
                &mut self.scratch.w,
            )
        }
    }
}

/// Small D: `W' W / nk` by lower-triangle dot products of W's columns (column-major, n rows),
/// four partial sums each, mirrored into `c`.
fn scatter_small(ws: &[f64], n: usize, d: usize, nk: f64, c: &mut DMatrix<f64>) {
    for a in 0..d {
        for b in 0..=a {
            let (ca, cb) = (&ws[a * n..(a + 1) * n], &ws[b * n..(b + 1) * n]);
            let mut acc = [0.0f64; 4];
            let chunks = n / 4;
            for t in 0..chunks {
                for l in 0..4 {
                    acc[l] += ca[4 * t + l] * cb[4 * t + l];
                }
            }
            let mut sum = acc[0] + acc[1] + acc[2] + acc[3];
            for t in 4 * chunks..n {
                sum += ca[t] * cb[t];
            }
            c[(a, b)] = sum / nk;
            c[(b, a)] = sum / nk;
        }
    }
}

/// scikit-learn's `_estimate_gaussian_parameters` for full covariances: (nk, means, covariances).
/// The covariance `sum_n r_nk (x_n - mu_k)(x_n - mu_k)' / nk` is `W' W / nk` with the rows of
/// `W = sqrt(r_k) (X - mu_k)`, computed by a blocked matrix product; `w` is n x D scratch.
fn estimate_parameters(
    data: &Data,
    resp: &[f64],
    h: usize,
    reg_covar: f64,
    w: &mut DMatrix<f64>,
) -> (DVector<f64>, DMatrix<f64>, Vec<DMatrix<f64>>) {
    let (n, d) = (data.n, data.d);
    let eps10 = 10.0 * f64::EPSILON;
    let mut nk = DVector::from_element(h, 0.0);
    let mut sums = vec![0.0; h * d];
    for i in 0..n {
        let row = data.row(i);
        let r = &resp[i * h..(i + 1) * h];
        for k in 0..h {
            let rk = r[k];
            nk[k] += rk;
            if rk != 0.0 {
                for j in 0..d {
                    sums[k * d + j] += rk * row[j];
                }
            }
        }
    }
    let mut means = DMatrix::zeros(h, d);
    for k in 0..h {
        nk[k] += eps10;
        for j in 0..d {
            means[(k, j)] = sums[k * d + j] / nk[k];
        }
    }
    let mut covs = Vec::with_capacity(h);
    let xs = data.cols.as_slice();
    let mut sqrt_r = vec![0.0; n];
    let mut wt = DMatrix::zeros(d, n);
    for k in 0..h {
        for i in 0..n {
            sqrt_r[i] = resp[i * h + k].sqrt();
        }
        {
            let ws = w.as_mut_slice();
            for j in 0..d {
                let mu = means[(k, j)];
                for ((o, &x), &s) in ws[j * n..(j + 1) * n]
                    .iter_mut()
                    .zip(&xs[j * n..(j + 1) * n])
                    .zip(&sqrt_r)
                {
                    *o = s * (x - mu);
                }
            }
        }
        // W' as an owned D x n matrix, so the product runs on contiguous storage.
        if d > GEMM_MIN_DIM {
            let ws = w.as_slice();
            let wts = wt.as_mut_slice();
            for j in 0..d {
                for i in 0..n {
                    wts[i * d + j] = ws[j * n + i];
                }
            }
        }
        let mut c = DMatrix::zeros(d, d);
        if d > GEMM_MIN_DIM {
            c.gemm(1.0 / nk[k], &wt, &*w, 0.0);
        } else {
            scatter_small(w.as_slice(), n, d, nk[k], &mut c);
        }
        let c = DMatrix::from_fn(d, d, |a, b| {
            let v = 0.5 * (c[(a, b)] + c[(b, a)]);
            if a == b { v + reg_covar } else { v }
        });
        covs.push(c);
    }
    (nk, means, covs)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn two_blobs(n: usize) -> DMatrix<f64> {
        let mut rng = StdRng::seed_from_u64(3);
        DMatrix::from_fn(2 * n, 2, |i, j| {
            let c = if i < n { -3.0 } else { 3.0 };
            let z: f64 = StandardNormal.sample(&mut rng);
            c + z * if j == 0 { 1.0 } else { 0.5 }
        })
    }

    #[test]
    fn a_cancelled_token_stops_em_with_the_cancelled_error() {
        let config = GmmConfig {
            n_components: 2,
            ..Default::default()
        };
        config.cancel.cancel();
        assert!(matches!(
            Gmm::fit(&two_blobs(50), &config),
            Err(Error::Cancelled)
        ));
    }

    #[test]
    fn em_recovers_two_separated_components_for_every_init() {
        let x = two_blobs(400);
        for init in [
            InitMethod::KMeans,
            InitMethod::KMeansPlusPlus,
            InitMethod::Random,
            InitMethod::RandomFromData,
        ] {
            let cfg = GmmConfig {
                n_components: 2,
                init,
                max_iter: 5000,
                n_init: 3,
                tol: 1e-10,
                ..Default::default()
            };
            let g = Gmm::fit(&x, &cfg).unwrap();
            assert!(g.converged(), "{init:?}");
            let mut m: Vec<f64> = (0..2).map(|k| g.means()[(k, 0)]).collect();
            m.sort_by(f64::total_cmp);
            assert!(
                (m[0] + 3.0).abs() < 0.2 && (m[1] - 3.0).abs() < 0.2,
                "{init:?} {m:?}"
            );
            assert!((g.weights()[0] - 0.5).abs() < 0.05);
            let hist = g.lower_bound_history();
            assert!(
                hist.windows(2).all(|w| w[1] >= w[0] - 1e-9),
                "EM must not decrease the bound"
            );
        }
    }

    #[test]
    fn fused_kernel_and_matrix_product_paths_fit_the_same_mixture() {
        let mut rng = StdRng::seed_from_u64(9);
        for (d, h, n) in [(1, 2, 301), (4, 5, 997), (11, 5, 1203), (16, 3, 640)] {
            let x = DMatrix::from_fn(n, d, |i, j| {
                let c = (i % h) as f64 * 2.5;
                c * (1.0 + 0.1 * j as f64) + rng.sample::<f64, _>(StandardNormal)
            });
            for init in [InitMethod::KMeans, InitMethod::Random] {
                let cfg = GmmConfig {
                    n_components: h,
                    init,
                    tol: 1e-8,
                    seed: 3,
                    ..Default::default()
                };
                let a = Gmm::fit_impl(&x, &cfg, true).unwrap();
                let b = Gmm::fit_impl(&x, &cfg, false).unwrap();
                assert_eq!(a.n_iter(), b.n_iter(), "d {d} {init:?}");
                assert!((a.lower_bound() - b.lower_bound()).abs() < 1e-10);
                for (p, q) in a.means().iter().zip(b.means().iter()) {
                    assert!((p - q).abs() < 1e-8, "d {d} {init:?}: mean {p} vs {q}");
                }
                for (c, e) in a.covariances().iter().zip(b.covariances()) {
                    assert!((c - e).amax() < 1e-8, "d {d} {init:?}");
                }
                for (p, q) in a.weights().iter().zip(b.weights().iter()) {
                    assert!((p - q).abs() < 1e-10);
                }
            }
        }
    }

    #[test]
    fn time_init_splits_the_time_range_in_equal_bins() {
        let x = DMatrix::from_fn(100, 2, |i, j| {
            if j == 0 {
                i as f64
            } else {
                (i as f64 * 0.1).sin()
            }
        });
        let cfg = GmmConfig {
            n_components: 4,
            init: InitMethod::Time,
            max_iter: 1,
            ..Default::default()
        };
        let g = Gmm::fit(&x, &cfg).unwrap();
        assert_eq!(g.n_iter(), 1);
        assert!(g.means()[(0, 0)] < g.means()[(1, 0)] && g.means()[(2, 0)] < g.means()[(3, 0)]);
    }

    #[test]
    fn fewer_samples_than_components_is_a_clear_error() {
        let x = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
        let e = Gmm::fit(
            &x,
            &GmmConfig {
                n_components: 3,
                ..Default::default()
            },
        )
        .unwrap_err();
        assert!(e.to_string().contains("fewer than the 3 components"), "{e}");
    }

    #[test]
    fn identical_samples_without_regularization_name_the_component_and_the_fix() {
        let x = DMatrix::from_element(10, 2, 1.0);
        let cfg = GmmConfig {
            n_components: 1,
            reg_covar: 0.0,
            ..Default::default()
        };
        let e = Gmm::fit(&x, &cfg).unwrap_err();
        let s = e.to_string();
        assert!(s.contains("component 0") && s.contains("reg_covar"), "{s}");
    }

    #[test]
    fn bic_and_aic_follow_their_definitions() {
        let x = two_blobs(100);
        let g = Gmm::fit(
            &x,
            &GmmConfig {
                n_components: 2,
                ..Default::default()
            },
        )
        .unwrap();
        let n = x.nrows() as f64;
        let s = g.score(&x).unwrap();
        assert_eq!(g.n_parameters(), 2 * 3 + 2 * 2 + 1);
        assert!((g.bic(&x).unwrap() - (-2.0 * s * n + 11.0 * n.ln())).abs() < 1e-9);
        assert!((g.aic(&x).unwrap() - (-2.0 * s * n + 22.0)).abs() < 1e-9);
        let p = g.predict_proba(&x).unwrap();
        assert!(p.row_iter().all(|r| (r.sum() - 1.0).abs() < 1e-12));
    }

    #[test]
    fn log_sum_exp_is_stable() {
        assert!((log_sum_exp(&[1000.0, 1000.0]) - (1000.0 + 2f64.ln())).abs() < 1e-12);
        assert_eq!(log_sum_exp(&[f64::NEG_INFINITY]), f64::NEG_INFINITY);
    }
}
