//! A multivariate Gaussian with a cached Cholesky factor, and the closed-form quantities built on it:
//! log-density, sampling, entropy and the KL divergence between two Gaussians (docs/METHOD.md 3.6).
//!
//! Mixtures live in [`crate::mixture::gmm`]; the variational KL of a mixture lives in [`crate::mixture::kl`].

use nalgebra::{DMatrix, DVector};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::error::{Error, Result, check_finite, check_symmetric};

/// ln(2 pi).
pub const LN_2PI: f64 = 1.837_877_066_409_345_3;

/// A multivariate normal distribution N(mean, covariance).
///
/// The lower Cholesky factor `L` (covariance = L L') is computed once at construction; every
/// density, KL and sampling call reuses it.
#[derive(Debug, Clone, PartialEq)]
pub struct Gaussian {
    mean: DVector<f64>,
    covariance: DMatrix<f64>,
    chol: DMatrix<f64>,
    log_det: f64,
}

impl Gaussian {
    /// Builds N(mean, covariance). Fails when the shapes disagree, a value is not finite, or the
    /// covariance is not symmetric (up to rounding) positive definite.
    pub fn new(mean: DVector<f64>, covariance: DMatrix<f64>) -> Result<Self> {
        let d = mean.len();
        if d == 0 {
            return Err(Error::invalid(
                "mean",
                "a Gaussian needs at least one dimension",
            ));
        }
        if covariance.nrows() != d || covariance.ncols() != d {
            return Err(Error::invalid(
                "covariance",
                format!(
                    "expected shape ({d}, {d}), got ({}, {})",
                    covariance.nrows(),
                    covariance.ncols()
                ),
            ));
        }
        check_finite("mean", mean.as_slice())?;
        check_finite("covariance", covariance.as_slice())?;
        check_symmetric("covariance", &covariance)?;
        let chol = cholesky_lower(&covariance, "Gaussian covariance")?;
        let log_det = log_det_from_chol(&chol);
        Ok(Gaussian {
            mean,
            covariance,
            chol,
            log_det,
        })
    }

    /// Dimension d.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// The mean vector.
    pub fn mean(&self) -> &DVector<f64> {
        &self.mean
    }

    /// The covariance matrix.
    pub fn covariance(&self) -> &DMatrix<f64> {
        &self.covariance
    }

    /// The lower Cholesky factor L of the covariance (covariance = L L').
    pub fn cholesky(&self) -> &DMatrix<f64> {
        &self.chol
    }

    /// ln |covariance|.
    pub fn log_det(&self) -> f64 {
        self.log_det
    }

    /// Log-density at `x` (length d).
    pub fn log_pdf(&self, x: &[f64]) -> Result<f64> {
        if x.len() != self.dim() {
            return Err(Error::invalid(
                "x",
                format!("expected length {}, got {}", self.dim(), x.len()),
            ));
        }
        let diff = DVector::from_column_slice(x) - &self.mean;
        let z = self
            .chol
            .solve_lower_triangular(&diff)
            .ok_or_else(|| singular_factor(&self.chol))?;
        Ok(-0.5 * (self.dim() as f64 * LN_2PI + self.log_det + z.norm_squared()))
    }

    /// Differential entropy 0.5 (d ln(2 pi e) + ln |S|).
    pub fn entropy(&self) -> f64 {
        0.5 * (self.dim() as f64 * (LN_2PI + 1.0) + self.log_det)
    }

    /// Draws `n` samples as the rows of an (n x d) matrix: mean + L z with z standard normal.
    pub fn sample<R: Rng + ?Sized>(&self, n: usize, rng: &mut R) -> DMatrix<f64> {
        let d = self.dim();
        let mut out = DMatrix::zeros(n, d);
        let mut z = DVector::zeros(d);
        for i in 0..n {
            for v in z.iter_mut() {
                *v = StandardNormal.sample(rng);
            }
            let x = &self.mean + &self.chol * &z;
            out.row_mut(i).copy_from(&x.transpose());
        }
        out
    }

    /// KL(self || other), closed form (docs/METHOD.md 3.6):
    /// `0.5 [tr(inv(S1) S0) + (m1-m0)' inv(S1) (m1-m0) + ld(S1) - ld(S0) - d]`.
    pub fn kl(&self, other: &Gaussian) -> Result<f64> {
        if self.dim() != other.dim() {
            return Err(Error::invalid(
                "other",
                format!("dimension mismatch: {} vs {}", self.dim(), other.dim()),
            ));
        }
        Ok(kl_chol(
            &self.mean,
            &self.chol,
            self.log_det,
            &other.mean,
            &other.chol,
            other.log_det,
        ))
    }
}

/// The weighted product of Gaussians in precision form over the entries with weight > 0:
/// `Lambda = sum w_j inv(S_j)`, `S = inv(Lambda)`, `mu = S sum w_j inv(S_j) mu_j` (both
/// symmetrized); `what(j)` names entry j in a not-positive-definite error. The caller handles the
/// single-entry case (returned unchanged) and validates shapes.
pub(crate) fn precision_product(
    means: &[DVector<f64>],
    covariances: &[DMatrix<f64>],
    weights: &[f64],
    what: &dyn Fn(usize) -> String,
    what_product: &str,
) -> Result<(DVector<f64>, DMatrix<f64>)> {
    let d = means[0].len();
    let mut lambda = DMatrix::zeros(d, d);
    let mut eta = DVector::zeros(d);
    let eye = DMatrix::identity(d, d);
    for j in (0..means.len()).filter(|&j| weights[j] > 0.0) {
        let l = cholesky_lower(&covariances[j], &what(j))?;
        let linv = l.solve_lower_triangular(&eye).expect("positive diagonal");
        let prec = linv.transpose() * &linv;
        eta += &prec * &means[j] * weights[j];
        lambda += prec * weights[j];
    }
    let lambda = (&lambda + lambda.transpose()) * 0.5;
    let l = cholesky_lower(&lambda, what_product)?;
    let linv = l.solve_lower_triangular(&eye).expect("positive diagonal");
    let sigma = linv.transpose() * &linv;
    let mu = &sigma * eta;
    Ok((mu, (&sigma + sigma.transpose()) * 0.5))
}

/// A joint Gaussian's covariance on `[t; y]` seen as `y | t` (docs/METHOD.md 8.7): the slope
/// `b = S_yt / S_tt` and the conditional covariance `C = S_yy - b b' S_tt`, so that
/// `y | t ~ N(mu_y + b (t - mu_t), C)`.
pub(crate) fn time_conditional(s: &DMatrix<f64>) -> (DVector<f64>, DMatrix<f64>) {
    let n = s.nrows() - 1;
    let s_tt = s[(0, 0)];
    let b = s.view((1, 0), (n, 1)).column(0) / s_tt;
    let c = s.view((1, 1), (n, n)) - &b * b.transpose() * s_tt;
    (b, (&c + c.transpose()) * 0.5)
}

/// The joint covariance on `[t; y]` of a time marginal with variance `s_tt` and the linear
/// conditional `y | t` of slope `b` and covariance `c`, the inverse of [`time_conditional`]:
/// `[[s_tt, s_tt b'], [s_tt b, c + s_tt b b']]`.
pub(crate) fn joint_from_conditional(
    s_tt: f64,
    b: &DVector<f64>,
    c: &DMatrix<f64>,
) -> DMatrix<f64> {
    let n = b.len();
    let mut s = DMatrix::zeros(n + 1, n + 1);
    s[(0, 0)] = s_tt;
    for i in 0..n {
        s[(0, i + 1)] = s_tt * b[i];
        s[(i + 1, 0)] = s_tt * b[i];
        for j in 0..n {
            s[(i + 1, j + 1)] = c[(i, j)] + s_tt * b[i] * b[j];
        }
    }
    s
}

/// The error of a triangular solve that met a zero diagonal of the Cholesky factor `l`: an
/// [`Error::Numerical`] naming the first such row.
pub(crate) fn singular_factor(l: &DMatrix<f64>) -> Error {
    let row = (0..l.nrows().min(l.ncols()))
        .find(|&i| l[(i, i)] == 0.0)
        .unwrap_or(0);
    Error::Numerical {
        kind: crate::error::NumericalKind::SingularFactor,
        index: row,
        message: format!("singular Cholesky factor (row {row} of the diagonal is 0)"),
    }
}

/// Lower Cholesky factor of a symmetric positive definite matrix; `context` names the matrix in the
/// error. Only the lower triangle is read.
pub(crate) fn cholesky_lower(a: &DMatrix<f64>, context: &str) -> Result<DMatrix<f64>> {
    let n = a.nrows();
    let mut l = DMatrix::zeros(n, n);
    for j in 0..n {
        let mut diag = a[(j, j)];
        for k in 0..j {
            diag -= l[(j, k)] * l[(j, k)];
        }
        if !(diag > 0.0) || !diag.is_finite() {
            return Err(Error::NotPositiveDefinite {
                context: context.to_owned(),
                hint: format!(
                    "pivot {j} is {diag:e}; the data may be degenerate: add regularization (raise reg_covar) or check for duplicated or constant data"
                ),
                component: None,
                pivot: Some(j),
            });
        }
        let ljj = diag.sqrt();
        l[(j, j)] = ljj;
        for i in (j + 1)..n {
            let mut s = a[(i, j)];
            for k in 0..j {
                s -= l[(i, k)] * l[(j, k)];
            }
            l[(i, j)] = s / ljj;
        }
    }
    Ok(l)
}

/// ln |A| from A's Cholesky factor: 2 sum ln diag(L).
pub(crate) fn log_det_from_chol(l: &DMatrix<f64>) -> f64 {
    2.0 * (0..l.nrows()).map(|i| l[(i, i)].ln()).sum::<f64>()
}

/// KL(N(m0, L0 L0') || N(m1, L1 L1')) from Cholesky factors and log-determinants.
/// `tr(inv(S1) S0) = |inv(L1) L0|_F^2`.
///
/// # Panics
///
/// When a given factor has a zero on its diagonal (factors from [`cholesky_lower`] never do).
pub(crate) fn kl_chol(
    m0: &DVector<f64>,
    l0: &DMatrix<f64>,
    ld0: f64,
    m1: &DVector<f64>,
    l1: &DMatrix<f64>,
    ld1: f64,
) -> f64 {
    let d = m0.len();
    let a = l1
        .solve_lower_triangular(l0)
        .expect("Cholesky factor has a positive diagonal");
    let diff = m1 - m0;
    let z = l1
        .solve_lower_triangular(&diff)
        .expect("Cholesky factor has a positive diagonal");
    0.5 * (a.norm_squared() + z.norm_squared() + ld1 - ld0 - d as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn g1(m: f64, v: f64) -> Gaussian {
        Gaussian::new(DVector::from_element(1, m), DMatrix::from_element(1, 1, v)).unwrap()
    }

    #[test]
    fn asymmetric_covariances_are_rejected_by_every_public_constructor() {
        // Cholesky reads the lower triangle only: before the check, the upper 0.9 was ignored and
        // these matrices were used as if they were [[2, 0.3], [0.3, 1]].
        let bad = DMatrix::from_row_slice(2, 2, &[2.0, 0.9, 0.3, 1.0]);
        let good = DMatrix::from_row_slice(2, 2, &[2.0, 0.3, 0.3, 1.0]);
        let m = DVector::from_vec(vec![0.0, 1.0]);
        let msg = |e: Error| e.to_string();
        let e = msg(Gaussian::new(m.clone(), bad.clone()).unwrap_err());
        assert!(e.contains("not symmetric") && e.contains("(1, 0)"), "{e}");
        let means = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 1.0, 0.0]);
        let e = msg(crate::mixture::gmm::Gmm::from_params(
            DVector::from_vec(vec![0.5, 0.5]),
            means.clone(),
            vec![good.clone(), bad.clone()],
        )
        .unwrap_err());
        assert!(
            e.contains("covariances[1]") && e.contains("not symmetric"),
            "{e}"
        );
        let e = msg(crate::mixture::gmr::Regressor::from_parts(
            &[0.5, 0.5],
            &means,
            &[bad.clone(), good.clone()],
            &[0],
            0.0,
        )
        .unwrap_err());
        assert!(
            e.contains("covariances[0]") && e.contains("not symmetric"),
            "{e}"
        );
        let e = msg(crate::blend::product::gaussian_product(
            &[m.clone(), m.clone()],
            &[good.clone(), bad.clone()],
            &[0.5, 0.5],
        )
        .unwrap_err());
        assert!(
            e.contains("covariances[1]") && e.contains("not symmetric"),
            "{e}"
        );
        // Rounding-level asymmetry is accepted.
        let mut near = good.clone();
        near[(0, 1)] += 1e-15;
        assert!(Gaussian::new(m, near).is_ok());
    }

    #[test]
    fn kl_of_a_gaussian_with_itself_is_zero() {
        let s = DMatrix::from_row_slice(2, 2, &[2.0, 0.3, 0.3, 1.0]);
        let g = Gaussian::new(DVector::from_vec(vec![1.0, -2.0]), s).unwrap();
        assert!(g.kl(&g).unwrap().abs() < 1e-12);
    }

    #[test]
    fn kl_matches_the_analytic_one_dimensional_case() {
        let kl = g1(0.0, 1.0).kl(&g1(1.0, 2.0)).unwrap();
        assert!((kl - 0.5 * 2f64.ln()).abs() < 1e-10, "{kl}");
        assert!((kl - 0.346_573_590_28).abs() < 1e-10);
    }

    #[test]
    fn log_pdf_and_entropy_of_standard_normal() {
        let g = g1(0.0, 1.0);
        assert!((g.log_pdf(&[0.0]).unwrap() + 0.5 * LN_2PI).abs() < 1e-14);
        assert!((g.entropy() - 0.5 * (LN_2PI + 1.0)).abs() < 1e-14);
    }

    #[test]
    fn not_positive_definite_is_an_error_not_a_panic() {
        let s = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        let e = Gaussian::new(DVector::zeros(2), s).unwrap_err();
        assert!(e.to_string().contains("not positive definite"), "{e}");
        let e =
            Gaussian::new(DVector::from_element(1, f64::NAN), DMatrix::identity(1, 1)).unwrap_err();
        assert!(e.to_string().contains("not finite"), "{e}");
    }

    #[test]
    fn samples_have_the_right_moments() {
        let s = DMatrix::from_row_slice(2, 2, &[2.0, 0.6, 0.6, 1.0]);
        let g = Gaussian::new(DVector::from_vec(vec![1.0, -1.0]), s.clone()).unwrap();
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let x = g.sample(200_000, &mut rng);
        let mean = x.row_mean();
        assert!((mean[0] - 1.0).abs() < 0.02 && (mean[1] + 1.0).abs() < 0.02);
        let c = (x
            .row_iter()
            .map(|r| (r - &mean).transpose() * (r - &mean))
            .fold(DMatrix::zeros(2, 2), |a, b| a + b))
            / 200_000.0;
        assert!((c - s).abs().max() < 0.03);
    }
}
