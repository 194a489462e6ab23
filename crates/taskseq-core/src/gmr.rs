//! Gaussian mixture regression (METHOD.md 2.2): condition a [`Gmm`] on some of its dimensions.
//!
//! A [`Regressor`] precomputes, once per component, the inverse input covariance (by Cholesky), the
//! regression matrix `S_oi inv(S_ii)` and the conditional covariance `S_oo - S_oi inv(S_ii) S_io`;
//! then each query costs one small solve per component. Weights are computed in the log domain, so
//! they stay finite for queries far from every component centre.

use nalgebra::{DMatrix, DVector};

use crate::error::{Error, Result, check_finite};
use crate::gaussian::{LN_2PI, cholesky_lower, log_det_from_chol};
use crate::gmm::{Gmm, log_sum_exp};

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
}

/// Default jitter added to the moment-matched covariance diagonal (METHOD.md 2.2).
pub const DEFAULT_JITTER: f64 = 1e-8;

impl Regressor {
    /// Prepares `gmm` for conditioning on `in_dims` (distinct, in range, not all dimensions).
    /// `jitter` (>= 0) is added to the diagonal of the moment-matched covariance.
    pub fn new(gmm: &Gmm, in_dims: &[usize], jitter: f64) -> Result<Self> {
        let d = gmm.dim();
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
        if !(jitter >= 0.0) || !jitter.is_finite() {
            return Err(Error::invalid(
                "jitter",
                format!("must be finite and >= 0, got {jitter}"),
            ));
        }
        let (di, dout) = (in_dims.len(), out_dims.len());
        let mut components = Vec::with_capacity(gmm.n_components());
        for h in 0..gmm.n_components() {
            let mean = gmm.means().row(h);
            let s = &gmm.covariances()[h];
            let mu_in = DVector::from_iterator(di, in_dims.iter().map(|&i| mean[i]));
            let mu_out = DVector::from_iterator(dout, out_dims.iter().map(|&i| mean[i]));
            let s_ii = DMatrix::from_fn(di, di, |a, b| s[(in_dims[a], in_dims[b])]);
            let s_oi = DMatrix::from_fn(dout, di, |a, b| s[(out_dims[a], in_dims[b])]);
            let s_oo = DMatrix::from_fn(dout, dout, |a, b| s[(out_dims[a], out_dims[b])]);
            let chol_in = cholesky_lower(&s_ii, &format!("GMR input block of component {h}"))?;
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
            let log_norm_in = -0.5 * (di as f64 * LN_2PI + log_det_from_chol(&chol_in));
            components.push(Component {
                log_weight: gmm.weights()[h].ln(),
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

    /// Moment-matched mean and covariance for each row of `x_in` (T x d_in).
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
        self.predict_into(&rows, &mut mean, &mut cov)?;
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
        let (din, dout, hn) = (
            self.in_dims.len(),
            self.out_dims.len(),
            self.components.len(),
        );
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
        // Flat copies of the per-component terms, row-major.
        let gains: Vec<f64> = self
            .components
            .iter()
            .flat_map(|c| (0..dout).flat_map(move |a| (0..din).map(move |b| c.gain[(a, b)])))
            .collect();
        let conds: Vec<f64> = self
            .components
            .iter()
            .flat_map(|c| (0..dout).flat_map(move |a| (0..dout).map(move |b| c.cond_cov[(a, b)])))
            .collect();
        let mu_ins: Vec<f64> = self
            .components
            .iter()
            .flat_map(|c| c.mu_in.iter().copied())
            .collect();
        let mu_outs: Vec<f64> = self
            .components
            .iter()
            .flat_map(|c| c.mu_out.iter().copied())
            .collect();
        let chols: Vec<f64> = self
            .components
            .iter()
            .flat_map(|c| (0..din).flat_map(move |a| (0..din).map(move |b| c.chol_in[(a, b)])))
            .collect();
        let consts: Vec<f64> = self
            .components
            .iter()
            .map(|c| c.log_weight + c.log_norm_in)
            .collect();
        let mut logw = vec![0.0; hn];
        let mut m_h = vec![0.0; hn * dout];
        let mut diff = vec![0.0; din];
        let mut z = vec![0.0; din];
        let mut mu = vec![0.0; dout];
        let mut dm = vec![0.0; dout];
        for i in 0..t {
            let x = &x_in[i * din..(i + 1) * din];
            for h in 0..hn {
                let mi = &mu_ins[h * din..(h + 1) * din];
                let l = &chols[h * din * din..(h + 1) * din * din];
                for a in 0..din {
                    diff[a] = x[a] - mi[a];
                }
                // Forward substitution with the input block's Cholesky factor.
                let mut quad = 0.0;
                for a in 0..din {
                    let mut v = diff[a];
                    for b in 0..a {
                        v -= l[a * din + b] * z[b];
                    }
                    z[a] = v / l[a * din + a];
                    quad += z[a] * z[a];
                }
                logw[h] = consts[h] - 0.5 * quad;
                let g = &gains[h * dout * din..(h + 1) * dout * din];
                let mo = &mu_outs[h * dout..(h + 1) * dout];
                let m = &mut m_h[h * dout..(h + 1) * dout];
                for a in 0..dout {
                    let mut v = mo[a];
                    for b in 0..din {
                        v += g[a * din + b] * diff[b];
                    }
                    m[a] = v;
                }
            }
            // Normalized weights with one exp per component (max-shifted; e^-700 and below is 0).
            let m = logw.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let mut sum = 0.0;
            for lw in logw.iter_mut() {
                let e = *lw - m;
                *lw = if e < -700.0 { 0.0 } else { e.exp() };
                sum += *lw;
            }
            mu.iter_mut().for_each(|v| *v = 0.0);
            for h in 0..hn {
                logw[h] /= sum;
                for a in 0..dout {
                    mu[a] += logw[h] * m_h[h * dout + a];
                }
            }
            let out = &mut cov[i * dout * dout..(i + 1) * dout * dout];
            out.iter_mut().for_each(|v| *v = 0.0);
            for h in 0..hn {
                let w = logw[h];
                if w == 0.0 {
                    continue;
                }
                for a in 0..dout {
                    dm[a] = m_h[h * dout + a] - mu[a];
                }
                let cc = &conds[h * dout * dout..(h + 1) * dout * dout];
                for a in 0..dout {
                    let wa = w * dm[a];
                    for b in a..dout {
                        out[a * dout + b] += w * cc[a * dout + b] + wa * dm[b];
                    }
                }
            }
            for a in 0..dout {
                out[a * dout + a] += self.jitter;
                for b in a + 1..dout {
                    out[b * dout + a] = out[a * dout + b];
                }
            }
            mean[i * dout..(i + 1) * dout].copy_from_slice(&mu);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
    fn batched_prediction_equals_the_moments_of_the_mixture() {
        let g = Gmm::from_params(
            DVector::from_vec(vec![0.3, 0.7]),
            DMatrix::from_row_slice(2, 3, &[0.0, 1.0, 0.0, 1.0, -1.0, 2.0]),
            vec![
                DMatrix::from_row_slice(3, 3, &[0.5, 0.1, 0.0, 0.1, 1.0, 0.2, 0.0, 0.2, 1.0]),
                DMatrix::from_row_slice(3, 3, &[0.4, -0.1, 0.05, -0.1, 0.8, 0.0, 0.05, 0.0, 0.6]),
            ],
        )
        .unwrap();
        let r = Regressor::new(&g, &[0], 0.0).unwrap();
        let t = 0.4;
        let mix = r.mixture(&[t]).unwrap();
        let p = r.predict(&DMatrix::from_element(1, 1, t)).unwrap();
        let mu: DVector<f64> = mix
            .means
            .iter()
            .zip(mix.weights.iter())
            .map(|(m, w)| m * *w)
            .sum();
        let mut s = DMatrix::zeros(2, 2);
        for h in 0..2 {
            let dm = &mix.means[h] - &mu;
            s += (&mix.covariances[h] + &dm * dm.transpose()) * mix.weights[h];
        }
        assert!((p.mean.row(0).transpose() - mu).abs().max() < 1e-12);
        assert!((&p.covariances[0] - s).abs().max() < 1e-12);
    }
}
