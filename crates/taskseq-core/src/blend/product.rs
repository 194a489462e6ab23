//! The activation-weighted Gaussian product that blends Cartesian references (docs/METHOD.md
//! 3.1). The joint references stay a mixture; its moments are [`crate::mixture::kl::mixture_moments`].

use nalgebra::{DMatrix, DVector};

use crate::error::{Error, Result, check_finite, check_symmetric};
use crate::math::gaussian::precision_product;

/// Activation-weighted Gaussian product in precision form (docs/METHOD.md 3.1):
/// `Lambda = sum pi_k inv(S_k)`, `S = inv(Lambda)`, `mu = S sum pi_k inv(S_k) mu_k`, over tasks with
/// pi_k > 0. When exactly one task is active its Gaussian is returned unchanged.
pub fn gaussian_product(
    means: &[DVector<f64>],
    covariances: &[DMatrix<f64>],
    weights: &[f64],
) -> Result<(DVector<f64>, DMatrix<f64>)> {
    let k = means.len();
    if k == 0 || covariances.len() != k || weights.len() != k {
        return Err(Error::invalid(
            "gaussian_product",
            format!(
                "got {k} means, {} covariances and {} weights; all must be K >= 1",
                covariances.len(),
                weights.len()
            ),
        ));
    }
    let d = means[0].len();
    check_finite("weights", weights)?;
    if weights.iter().any(|&w| w < 0.0) {
        return Err(Error::invalid("weights", "must be >= 0"));
    }
    let active: Vec<usize> = (0..k).filter(|&j| weights[j] > 0.0).collect();
    if active.is_empty() {
        return Err(Error::invalid(
            "weights",
            "every weight is 0; at least one task must be active",
        ));
    }
    for j in 0..k {
        if means[j].len() != d || covariances[j].shape() != (d, d) {
            return Err(Error::invalid(
                "gaussian_product",
                format!("task {j}: expected mean ({d},) and covariance ({d}, {d})"),
            ));
        }
        check_symmetric(&format!("covariances[{j}]"), &covariances[j])?;
    }
    if active.len() == 1 {
        let j = active[0];
        return Ok((means[j].clone(), covariances[j].clone()));
    }
    precision_product(
        means,
        covariances,
        weights,
        &|j| format!("covariance of task {j}"),
        "blended precision",
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn v(x: f64) -> DVector<f64> {
        DVector::from_element(1, x)
    }
    fn m(x: f64) -> DMatrix<f64> {
        DMatrix::from_element(1, 1, x)
    }

    #[test]
    fn product_of_equal_weights_matches_the_analytic_cases() {
        let (mu, s) = gaussian_product(&[v(0.0), v(2.0)], &[m(1.0), m(1.0)], &[0.5, 0.5]).unwrap();
        assert!((mu[0] - 1.0).abs() < 1e-10 && (s[(0, 0)] - 1.0).abs() < 1e-10);
        let (mu, s) = gaussian_product(&[v(0.0), v(2.0)], &[m(1.0), m(3.0)], &[0.5, 0.5]).unwrap();
        assert!((mu[0] - 0.5).abs() < 1e-10 && (s[(0, 0)] - 1.5).abs() < 1e-10);
    }

    #[test]
    fn product_with_one_active_task_returns_it_exactly() {
        let (mu, s) = gaussian_product(&[v(0.3), v(2.0)], &[m(0.7), m(1.0)], &[1.0, 0.0]).unwrap();
        assert_eq!(mu[0], 0.3);
        assert_eq!(s[(0, 0)], 0.7);
    }
}
