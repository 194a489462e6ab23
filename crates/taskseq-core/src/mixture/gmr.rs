//! Gaussian mixture regression (docs/METHOD.md 2.2): condition a [`Gmm`] on some of its dimensions.
//!
//! A [`Regressor`] precomputes, once per component, the inverse of the input block's Cholesky
//! factor, the regression matrix `S_oi inv(S_ii)` and the conditional covariance
//! `S_oo - S_oi inv(S_ii) S_io`. Batched prediction ([`Regressor::predict_into`]) then runs eight
//! queries per vector lane (see `predict_body`). Weights are computed in the log domain, max-shifted,
//! so they stay finite for queries far from every component centre; a weight below e^-460 of the
//! largest is 0 (it could not change the moments by one ulp).

use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;

use crate::error::{Error, Result, check_finite};
use crate::math::gaussian::{LN_2PI, cholesky_lower, log_det_from_chol};
use crate::math::log_sum_exp;
use crate::mixture::gmm::{Gmm, validate_params};
use crate::simd::{Isa, Kernel, LANES, Simd, V};

/// The conditional mixture at one query point: weights w_h, means m_h and covariances C_h.
#[derive(Debug, Clone, PartialEq)]
pub struct ConditionalMixture {
    /// w_h(t), summing to 1.
    pub weights: DVector<f64>,
    /// m_h(t), one per component.
    pub means: Vec<DVector<f64>>,
    /// C_h (independent of t), one per component.
    pub covariances: Vec<DMatrix<f64>>,
}

/// Moment-matched outputs of a batched regression: row i of `mean` and `covariances[i]` belong to
/// query i.
#[derive(Debug, Clone, PartialEq)]
pub struct Regression {
    /// Conditional means (T x D_out).
    pub mean: DMatrix<f64>,
    /// Conditional covariances (T of D_out x D_out), centred form plus the jitter.
    pub covariances: Vec<DMatrix<f64>>,
}

/// The output dimensions of a `d`-dimensional mixture conditioned on `in_dims` (in order);
/// empty, out-of-range or repeated input dimensions, or no output left, are errors.
fn output_dims(in_dims: &[usize], d: usize) -> Result<Vec<usize>> {
    if in_dims.is_empty() {
        return Err(Error::invalid(
            "in_dims",
            "at least one input dimension is needed",
        ));
    }
    let mut seen = vec![false; d];
    for &i in in_dims {
        if i >= d {
            return Err(Error::invalid(
                "in_dims",
                format!("dimension {i} is out of range for a {d}-dimensional GMM"),
            ));
        }
        if seen[i] {
            return Err(Error::invalid(
                "in_dims",
                format!("dimension {i} is listed twice"),
            ));
        }
        seen[i] = true;
    }
    let out_dims: Vec<usize> = (0..d).filter(|i| !seen[*i]).collect();
    if out_dims.is_empty() {
        return Err(Error::invalid(
            "in_dims",
            "every dimension is an input; nothing is left to predict",
        ));
    }
    Ok(out_dims)
}

#[derive(Debug, Clone)]
struct Component {
    log_weight: f64,
    mu_in: DVector<f64>,
    mu_out: DVector<f64>,
    /// Lower Cholesky factor of S_ii.
    chol_in: DMatrix<f64>,
    /// ln N normalizer of the input marginal: -0.5 (d_in ln 2pi + ln |S_ii|).
    log_norm_in: f64,
    /// S_oi inv(S_ii), D_out x d_in.
    gain: DMatrix<f64>,
    /// S_oo - S_oi inv(S_ii) S_io.
    cond_cov: DMatrix<f64>,
}

/// A GMM prepared for conditioning on `in_dims`; the outputs are the remaining dimensions in order.
#[derive(Debug, Clone)]
pub struct Regressor {
    in_dims: Vec<usize>,
    out_dims: Vec<usize>,
    components: Vec<Component>,
    jitter: f64,
    flat: Flat,
}

/// The per-component terms as flat row-major arrays, for the batched kernel.
#[derive(Debug, Clone)]
struct Flat {
    /// mu_in (H x d_in).
    mu_in: Vec<f64>,
    /// inv(L_ii), lower triangular (H x d_in x d_in): `|inv(L) (x - mu)|^2` is the input quadratic.
    linv: Vec<f64>,
    /// ln w_h + the input marginal's normalizer (H).
    consts: Vec<f64>,
    /// mu_out (H x D_out).
    mu_out: Vec<f64>,
    /// The gains (H x D_out x d_in).
    gains: Vec<f64>,
    /// The conditional covariances (H x D_out x D_out).
    conds: Vec<f64>,
}

impl Flat {
    fn new(components: &[Component]) -> Self {
        let mut f = Flat {
            mu_in: Vec::new(),
            linv: Vec::new(),
            consts: Vec::new(),
            mu_out: Vec::new(),
            gains: Vec::new(),
            conds: Vec::new(),
        };
        for c in components {
            let di = c.mu_in.len();
            let linv = c
                .chol_in
                .solve_lower_triangular(&DMatrix::identity(di, di))
                .expect("positive diagonal");
            f.mu_in.extend(c.mu_in.iter());
            f.linv.extend(linv.transpose().iter());
            f.consts.push(c.log_weight + c.log_norm_in);
            f.mu_out.extend(c.mu_out.iter());
            f.gains.extend(c.gain.transpose().iter());
            f.conds.extend(c.cond_cov.transpose().iter());
        }
        f
    }
}

/// Queries per parallel chunk of [`Regressor::predict`]: a multiple of the kernel's lanes, and
/// 25-100 µs of work at D_out = 3-10, well above rayon's cost per task.
const PREDICT_CHUNK: usize = 128 * LANES;
const _: () = assert!(PREDICT_CHUNK.is_multiple_of(LANES));

/// Default jitter added to the moment-matched covariance diagonal (docs/METHOD.md 2.2).
pub const DEFAULT_JITTER: f64 = 1e-8;

impl Regressor {
    /// Prepares `gmm` for conditioning on `in_dims` (distinct, in range, not all dimensions).
    /// `jitter` (>= 0) is added to the diagonal of the moment-matched covariance.
    pub fn new(gmm: &Gmm, in_dims: &[usize], jitter: f64) -> Result<Self> {
        Self::from_parts(
            gmm.weights().as_slice(),
            gmm.means(),
            gmm.covariances(),
            in_dims,
            jitter,
        )
    }

    /// [`Regressor::new`] straight from a mixture's parameters, without the precision factors a
    /// [`Gmm`] computes: `weights` (H, non-negative, summing to 1 within 1e-6; renormalized),
    /// `means` (H x D), `covariances` (H of D x D). Each covariance must be positive definite,
    /// which is checked as its input block and the conditional covariance (the Schur complement)
    /// both having a Cholesky factor.
    pub fn from_parts(
        weights: &[f64],
        means: &DMatrix<f64>,
        covariances: &[DMatrix<f64>],
        in_dims: &[usize],
        jitter: f64,
    ) -> Result<Self> {
        validate_params(weights, means, covariances)?;
        let (h_n, d) = (weights.len(), means.ncols());
        let w_sum: f64 = weights.iter().sum();
        let out_dims = output_dims(in_dims, d)?;
        if !(jitter >= 0.0) || !jitter.is_finite() {
            return Err(Error::invalid(
                "jitter",
                format!("must be finite and >= 0, got {jitter}"),
            ));
        }
        let (di, dout) = (in_dims.len(), out_dims.len());
        let mut components = Vec::with_capacity(h_n);
        for h in 0..h_n {
            let mean = means.row(h);
            let s = &covariances[h];
            let mu_in = DVector::from_iterator(di, in_dims.iter().map(|&i| mean[i]));
            let mu_out = DVector::from_iterator(dout, out_dims.iter().map(|&i| mean[i]));
            let s_ii = DMatrix::from_fn(di, di, |a, b| s[(in_dims[a], in_dims[b])]);
            let s_oi = DMatrix::from_fn(dout, di, |a, b| s[(out_dims[a], in_dims[b])]);
            let s_oo = DMatrix::from_fn(dout, dout, |a, b| s[(out_dims[a], out_dims[b])]);
            let chol_in = cholesky_lower(&s_ii, &format!("GMR input block of component {h}"))
                .map_err(|e| e.at_component(h))?;
            // gain = S_oi inv(S_ii): solve S_ii X' = S_io
            let x = chol_in
                .solve_lower_triangular(&s_oi.transpose())
                .expect("positive diagonal");
            let xt = chol_in
                .transpose()
                .solve_upper_triangular(&x)
                .expect("positive diagonal");
            let gain = xt.transpose();
            let mut cond_cov = &s_oo - &gain * s_oi.transpose();
            cond_cov = (&cond_cov + cond_cov.transpose()) * 0.5;
            // S positive definite <=> S_ii and its Schur complement are.
            cholesky_lower(&cond_cov, &format!("covariances[{h}]"))
                .map_err(|e| e.at_component(h))?;
            let log_norm_in = -0.5 * (di as f64 * LN_2PI + log_det_from_chol(&chol_in));
            components.push(Component {
                log_weight: (weights[h] / w_sum).ln(),
                mu_in,
                mu_out,
                chol_in,
                log_norm_in,
                gain,
                cond_cov,
            });
        }
        Ok(Regressor {
            in_dims: in_dims.to_vec(),
            out_dims,
            flat: Flat::new(&components),
            components,
            jitter,
        })
    }

    /// The conditioned (input) dimensions.
    pub fn in_dims(&self) -> &[usize] {
        &self.in_dims
    }

    /// The predicted (output) dimensions, in order.
    pub fn out_dims(&self) -> &[usize] {
        &self.out_dims
    }

    fn check_query(&self, x: &[f64]) -> Result<()> {
        if x.len() != self.in_dims.len() {
            return Err(Error::invalid(
                "X_in",
                format!(
                    "expected {} input values, got {}",
                    self.in_dims.len(),
                    x.len()
                ),
            ));
        }
        check_finite("X_in", x)
    }

    /// The full conditional mixture at one query point `x` (length = number of input dims).
    pub fn mixture(&self, x: &[f64]) -> Result<ConditionalMixture> {
        self.check_query(x)?;
        let xin = DVector::from_column_slice(x);
        let mut logw = Vec::with_capacity(self.components.len());
        let mut means = Vec::with_capacity(self.components.len());
        for c in &self.components {
            let diff = &xin - &c.mu_in;
            let z = c
                .chol_in
                .solve_lower_triangular(&diff)
                .expect("positive diagonal");
            logw.push(c.log_weight + c.log_norm_in - 0.5 * z.norm_squared());
            means.push(&c.mu_out + &c.gain * diff);
        }
        let lse = log_sum_exp(&logw);
        let weights = DVector::from_iterator(logw.len(), logw.iter().map(|l| (l - lse).exp()));
        Ok(ConditionalMixture {
            weights,
            means,
            covariances: self.components.iter().map(|c| c.cond_cov.clone()).collect(),
        })
    }

    /// Moment-matched mean and covariance for each row of `x_in` (T x d_in), in chunks of queries
    /// on the current rayon pool (the same values for any thread count).
    pub fn predict(&self, x_in: &DMatrix<f64>) -> Result<Regression> {
        if x_in.ncols() != self.in_dims.len() {
            return Err(Error::invalid(
                "X_in",
                format!(
                    "expected {} columns (one per input dimension), got {}",
                    self.in_dims.len(),
                    x_in.ncols()
                ),
            ));
        }
        let (t, din, dout) = (x_in.nrows(), self.in_dims.len(), self.out_dims.len());
        let rows: Vec<f64> = (0..t)
            .flat_map(|i| (0..din).map(move |a| x_in[(i, a)]))
            .collect();
        let mut mean = vec![0.0; t * dout];
        let mut cov = vec![0.0; t * dout * dout];
        // Chunks of queries in parallel; each chunk starts on a multiple of the kernel's eight
        // lanes, so the blocks, and the bits, are those of one serial call for any thread count.
        // The input is checked whole, once, so that an error names its index in `x_in`.
        check_finite("X_in", &rows)?;
        let isa = Isa::detect();
        rows.par_chunks(PREDICT_CHUNK * din)
            .zip(mean.par_chunks_mut(PREDICT_CHUNK * dout))
            .zip(cov.par_chunks_mut(PREDICT_CHUNK * dout * dout))
            .for_each(|((x, m), c)| self.run_kernel(isa, x, m, c));
        Ok(Regression {
            mean: DMatrix::from_row_slice(t, dout, &mean),
            covariances: cov
                .chunks(dout * dout)
                .map(|c| DMatrix::from_row_slice(dout, dout, c))
                .collect(),
        })
    }

    /// [`Regressor::predict`] on flat row-major buffers: `x_in` is T x d_in, `mean` receives
    /// T x D_out and `cov` T x D_out x D_out. No allocation per query.
    pub fn predict_into(&self, x_in: &[f64], mean: &mut [f64], cov: &mut [f64]) -> Result<()> {
        self.predict_into_with(Isa::detect(), x_in, mean, cov)
    }

    fn predict_into_with(
        &self,
        isa: Isa,
        x_in: &[f64],
        mean: &mut [f64],
        cov: &mut [f64],
    ) -> Result<()> {
        let (din, dout) = (self.in_dims.len(), self.out_dims.len());
        if din == 0 || !x_in.len().is_multiple_of(din) {
            return Err(Error::invalid(
                "X_in",
                format!("expected rows of {din} input values"),
            ));
        }
        let t = x_in.len() / din;
        if mean.len() != t * dout || cov.len() != t * dout * dout {
            return Err(Error::invalid(
                "predict_into",
                "output buffers do not match the number of queries",
            ));
        }
        check_finite("X_in", x_in)?;
        self.run_kernel(isa, x_in, mean, cov);
        Ok(())
    }

    /// The batched kernel on inputs already checked: whole rows of finite values, and outputs
    /// of their sizes.
    fn run_kernel(&self, isa: Isa, x_in: &[f64], mean: &mut [f64], cov: &mut [f64]) {
        let (din, dout) = (self.in_dims.len(), self.out_dims.len());
        debug_assert!(x_in.len().is_multiple_of(din));
        debug_assert_eq!(mean.len(), x_in.len() / din * dout);
        debug_assert_eq!(cov.len(), x_in.len() / din * dout * dout);
        let mut job = Job {
            f: &self.flat,
            din,
            dout,
            hn: self.components.len(),
            jitter: self.jitter,
            x_in,
            mean,
            cov,
        };
        isa.run(Predict { job: &mut job });
    }
}

/// [`predict_body`] as a [`Kernel`] for [`Isa::run`].
struct Predict<'j, 'a> {
    job: &'j mut Job<'a>,
}

impl Kernel for Predict<'_, '_> {
    type Output = ();
    #[inline(always)]
    fn run<S: Simd>(self) {
        // One input (time, the usual case) gets a build whose input loops the compiler unrolls.
        if self.job.din == 1 {
            predict_body::<S, 1>(self.job)
        } else {
            predict_body::<S, 0>(self.job)
        }
    }
}

/// Inputs and outputs of one batched prediction (see [`predict_body`]).
struct Job<'a> {
    f: &'a Flat,
    din: usize,
    dout: usize,
    hn: usize,
    jitter: f64,
    x_in: &'a [f64],
    mean: &'a mut [f64],
    cov: &'a mut [f64],
}

/// The batched prediction, eight queries per vector lane, for one instruction set
/// ([`crate::simd`]). Per block of queries: the input quadratic form and conditional mean of each
/// component, the weights (max-shifted, one vectorized exp per component; weights below e^-460 of
/// the largest are 0), the mixture mean, and the centred covariance
/// `sum_h w_h (C_h + (m_h - mu)(m_h - mu)')`, upper triangle then mirrored, written straight into
/// the row-major outputs. Components with zero weight in every lane of a block are skipped.
///
/// Long on purpose, like the EM pass: one loop nest per block of eight queries whose lane
/// accumulators stay in registers.
///
/// `DIN` is the number of inputs when it is known at compile time, 0 when it is read from `job`.
#[inline(always)]
fn predict_body<S: Simd, const DIN: usize>(job: &mut Job) {
    let din = if DIN == 0 { job.din } else { DIN };
    let (dout, hn) = (job.dout, job.hn);
    let f = job.f;
    let t = job.x_in.len() / din;
    let dd = dout * dout;
    let mut x = vec![V::default(); din];
    let mut diff = vec![V::default(); din];
    let mut w = vec![V::default(); hn];
    let mut m = vec![V::default(); hn * dout];
    let mut cov_blk = vec![V::default(); dd];
    let mut active = Vec::with_capacity(hn);
    let mut tmp = V::default();
    for q0 in (0..t).step_by(LANES) {
        let valid = LANES.min(t - q0);
        for a in 0..din {
            for l in 0..LANES {
                x[a].0[l] = job.x_in[(q0 + l.min(valid - 1)) * din + a];
            }
        }
        let mut lmax = S::splat(f64::NEG_INFINITY);
        for h in 0..hn {
            for a in 0..din {
                S::store(
                    S::sub(S::load(&x[a]), S::splat(f.mu_in[h * din + a])),
                    &mut diff[a],
                );
            }
            let l = &f.linv[h * din * din..(h + 1) * din * din];
            let mut quad = S::splat(0.0);
            for a in 0..din {
                let mut z = S::splat(0.0);
                for b in 0..=a {
                    z = S::fma(S::splat(l[a * din + b]), S::load(&diff[b]), z);
                }
                quad = S::fma(z, z, quad);
            }
            let lw = S::fma(S::splat(-0.5), quad, S::splat(f.consts[h]));
            lmax = S::max(lmax, lw);
            S::store(lw, &mut w[h]);
            let g = &f.gains[h * dout * din..(h + 1) * dout * din];
            for o in 0..dout {
                let mut v = S::splat(f.mu_out[h * dout + o]);
                for a in 0..din {
                    v = S::fma(S::splat(g[o * din + a]), S::load(&diff[a]), v);
                }
                S::store(v, &mut m[h * dout + o]);
            }
        }
        let mut sum = S::splat(0.0);
        for wh in w.iter_mut() {
            let e = S::exp_nonpos(S::sub(S::load(wh), lmax));
            sum = S::add(sum, e);
            S::store(e, wh);
        }
        active.clear();
        for h in 0..hn {
            let wh = S::div(S::load(&w[h]), sum);
            S::store(wh, &mut w[h]);
            if !S::all_zero(wh) {
                active.push(h);
            }
        }
        for o in 0..dout {
            let mut mu = S::splat(0.0);
            for &h in &active {
                mu = S::fma(S::load(&w[h]), S::load(&m[h * dout + o]), mu);
            }
            S::store(mu, &mut tmp);
            for l in 0..valid {
                job.mean[(q0 + l) * dout + o] = tmp.0[l];
            }
            // From here on, m holds the deviations m_h - mu.
            for &h in &active {
                let i = h * dout + o;
                S::store(S::sub(S::load(&m[i]), mu), &mut m[i]);
            }
        }
        // The covariances of the block, entry-major (entry a * D_out + b, eight queries each):
        // the upper triangle, component by component (so that consecutive updates of one entry
        // are a whole triangle apart), then the jitter and the mirror.
        for a in 0..dout {
            cov_blk[a * dout + a..(a + 1) * dout]
                .iter_mut()
                .for_each(|v| *v = V::default());
        }
        for &h in &active {
            let wh = S::load(&w[h]);
            let dev = &m[h * dout..(h + 1) * dout];
            let cond = &f.conds[h * dd..(h + 1) * dd];
            for a in 0..dout {
                let wdm = S::mul(wh, S::load(&dev[a]));
                let row = &mut cov_blk[a * dout + a..(a + 1) * dout];
                let c = &cond[a * dout + a..(a + 1) * dout];
                for ((acc, &c), d) in row.iter_mut().zip(c).zip(&dev[a..]) {
                    let v = S::fma(wh, S::splat(c), S::load(acc));
                    S::store(S::fma(wdm, S::load(d), v), acc);
                }
            }
        }
        for a in 0..dout {
            let diag = &mut cov_blk[a * dout + a];
            S::store(S::add(S::load(diag), S::splat(job.jitter)), diag);
            for b in a + 1..dout {
                cov_blk[b * dout + a] = cov_blk[a * dout + b];
            }
        }
        // Transposed out: each query's D_out x D_out block is contiguous in the output.
        for l in 0..valid {
            let out = &mut job.cov[(q0 + l) * dd..(q0 + l + 1) * dd];
            for (o, v) in out.iter_mut().zip(&cov_blk) {
                *o = v.0[l];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Mean and covariance (plus `jitter` on the diagonal) of a conditional mixture, directly.
    fn moments(mix: &ConditionalMixture, jitter: f64) -> (DVector<f64>, DMatrix<f64>) {
        let mu: DVector<f64> = mix
            .means
            .iter()
            .zip(mix.weights.iter())
            .map(|(m, w)| m * *w)
            .sum();
        let d = mu.len();
        let mut s = DMatrix::identity(d, d) * jitter;
        for (h, m) in mix.means.iter().enumerate() {
            let dm = m - &mu;
            s += (&mix.covariances[h] + &dm * dm.transpose()) * mix.weights[h];
        }
        (mu, s)
    }

    #[test]
    fn one_component_matches_the_analytic_conditional() {
        let g = Gmm::from_params(
            DVector::from_element(1, 1.0),
            DMatrix::from_row_slice(1, 2, &[0.0, 1.0]),
            vec![DMatrix::from_row_slice(2, 2, &[1.0, 0.5, 0.5, 2.0])],
        )
        .unwrap();
        let r = Regressor::new(&g, &[0], 0.0).unwrap();
        let out = r.predict(&DMatrix::from_element(1, 1, 2.0)).unwrap();
        assert!((out.mean[(0, 0)] - 2.0).abs() < 1e-12);
        assert!((out.covariances[0][(0, 0)] - 1.75).abs() < 1e-12);
    }

    #[test]
    fn weights_stay_finite_far_from_every_centre() {
        let g = Gmm::from_params(
            DVector::from_vec(vec![0.5, 0.5]),
            DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 1.0, -1.0]),
            vec![DMatrix::from_row_slice(2, 2, &[0.1, 0.0, 0.0, 1.0]); 2],
        )
        .unwrap();
        let r = Regressor::new(&g, &[0], DEFAULT_JITTER).unwrap();
        let m = r.mixture(&[1e6]).unwrap();
        assert!(m.weights.iter().all(|w| w.is_finite()));
        assert!((m.weights.sum() - 1.0).abs() < 1e-12);
        assert!(m.weights[1] > 0.999);
        let p = r.predict(&DMatrix::from_element(1, 1, 1e6)).unwrap();
        assert!(p.mean.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn every_simd_build_gives_the_moments_of_the_mixture_at_every_query() {
        // 3 components over 5 dimensions, 21 queries (a partial last block), some far from every
        // centre.
        let mut cov = Vec::new();
        for (a, b) in [(0.5, 0.1), (0.8, -0.2), (1.1, 0.05)] {
            let l = DMatrix::from_fn(5, 5, |i, j| {
                if i == j {
                    a + 0.1 * i as f64
                } else if i > j {
                    b * (1 + i + j) as f64 / 5.0
                } else {
                    0.0
                }
            });
            cov.push(&l * l.transpose());
        }
        let means = DMatrix::from_fn(3, 5, |h, j| (h as f64 - 1.0) * 2.0 + 0.3 * j as f64);
        let g = Gmm::from_params(DVector::from_vec(vec![0.2, 0.5, 0.3]), means, cov).unwrap();
        // Two inputs (the general build) and one (the build for a single input).
        for in_dims in [&[3, 0][..], &[2][..]] {
            let r = Regressor::new(&g, in_dims, 1e-6).unwrap();
            let (din, dout) = (in_dims.len(), 5 - in_dims.len());
            let queries: Vec<Vec<f64>> = (0..21)
                .map(|q| {
                    let far = if q == 20 { 1e4 } else { 0.7 - 0.2 * q as f64 };
                    [q as f64 * 0.4 - 4.0, far][2 - din..].to_vec()
                })
                .collect();
            let x: Vec<f64> = queries.iter().flatten().copied().collect();
            for isa in Isa::all_available() {
                let mut mean = vec![0.0; 21 * dout];
                let mut covs = vec![0.0; 21 * dout * dout];
                r.predict_into_with(isa, &x, &mut mean, &mut covs).unwrap();
                for (q, xq) in queries.iter().enumerate() {
                    let (mu, s) = moments(&r.mixture(xq).unwrap(), 1e-6);
                    for a in 0..dout {
                        assert!(
                            (mean[q * dout + a] - mu[a]).abs() < 1e-12 * (1.0 + mu[a].abs()),
                            "{isa:?} {in_dims:?} q {q}"
                        );
                        for b in 0..dout {
                            let got = covs[(q * dout + a) * dout + b];
                            assert!(
                                (got - s[(a, b)]).abs() < 1e-12,
                                "{isa:?} {in_dims:?} q {q} ({a}, {b}): {got} vs {}",
                                s[(a, b)]
                            );
                            assert_eq!(got, covs[(q * dout + b) * dout + a], "exactly symmetric");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn a_covariance_that_is_not_positive_definite_is_named_even_with_a_good_input_block() {
        // Input block [1] is fine; the whole matrix has determinant 1 * 1 - 2 * 2 < 0.
        let c = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        let err =
            Regressor::from_parts(&[1.0], &DMatrix::zeros(1, 2), &[c], &[0], 0.0).unwrap_err();
        assert!(err.to_string().contains("covariances[0]"), "{err}");
        let err = Regressor::from_parts(
            &[0.5],
            &DMatrix::zeros(1, 2),
            &[DMatrix::identity(2, 2)],
            &[0],
            0.0,
        )
        .unwrap_err();
        assert!(err.to_string().contains("weights"), "{err}");
    }

    /// Two correlated components over (t, x, y).
    fn two_components() -> Gmm {
        Gmm::from_params(
            DVector::from_vec(vec![0.3, 0.7]),
            DMatrix::from_row_slice(2, 3, &[0.0, 1.0, 0.0, 1.0, -1.0, 2.0]),
            vec![
                DMatrix::from_row_slice(3, 3, &[0.5, 0.1, 0.0, 0.1, 1.0, 0.2, 0.0, 0.2, 1.0]),
                DMatrix::from_row_slice(3, 3, &[0.4, -0.1, 0.05, -0.1, 0.8, 0.0, 0.05, 0.0, 0.6]),
            ],
        )
        .unwrap()
    }

    #[test]
    fn batched_prediction_equals_the_moments_of_the_mixture() {
        let g = two_components();
        let r = Regressor::new(&g, &[0], 0.0).unwrap();
        let t = 0.4;
        let (mu, s) = moments(&r.mixture(&[t]).unwrap(), 0.0);
        let p = r.predict(&DMatrix::from_element(1, 1, t)).unwrap();
        assert!((p.mean.row(0).transpose() - mu).abs().max() < 1e-12);
        assert!((&p.covariances[0] - s).abs().max() < 1e-12);
    }

    #[test]
    fn chunked_prediction_is_one_serial_call_for_any_thread_count() {
        let g = two_components();
        let r = Regressor::new(&g, &[0], 1e-8).unwrap();
        // Two full chunks and a partial one whose last block is partial too.
        let t = 2 * PREDICT_CHUNK + 13;
        let ts: Vec<f64> = (0..t).map(|i| -2.0 + 4.0 * i as f64 / t as f64).collect();
        let (mut mean, mut cov) = (vec![0.0; t * 2], vec![0.0; t * 4]);
        r.predict_into(&ts, &mut mean, &mut cov).unwrap();
        let x = DMatrix::from_column_slice(t, 1, &ts);
        for threads in [1, 2, 3] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let p = pool.install(|| r.predict(&x)).unwrap();
            for q in 0..t {
                for a in 0..2 {
                    assert_eq!(p.mean[(q, a)].to_bits(), mean[q * 2 + a].to_bits());
                    for b in 0..2 {
                        let want = cov[(q * 2 + a) * 2 + b];
                        assert_eq!(p.covariances[q][(a, b)].to_bits(), want.to_bits());
                    }
                }
            }
            // A bad query is named by its index in the whole input, not in its chunk.
            let mut bad = x.clone();
            bad[(PREDICT_CHUNK + 5, 0)] = f64::NAN;
            let err = pool.install(|| r.predict(&bad)).unwrap_err().to_string();
            let at = format!("flat index {}", PREDICT_CHUNK + 5);
            assert!(err.contains(&at), "{threads} threads: {err}");
        }
    }
}
