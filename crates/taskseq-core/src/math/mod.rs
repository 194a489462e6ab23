//! Numerical building blocks: Gaussians with cached Cholesky factors and their KL divergence
//! ([`gaussian`]), unit quaternions with the tangent conventions of docs/METHOD.md 7 ([`so3`]),
//! log-sum-exp, and closed-form small symmetric solves.
//!
//! ```
//! use nalgebra::{DMatrix, DVector};
//! use taskseq_core::math::gaussian::Gaussian;
//!
//! let a = Gaussian::new(DVector::from_vec(vec![0.0]), DMatrix::from_element(1, 1, 1.0))?;
//! let b = Gaussian::new(DVector::from_vec(vec![1.0]), DMatrix::from_element(1, 1, 2.0))?;
//! assert!((a.kl(&b)? - 0.5 * 2f64.ln()).abs() < 1e-12); // KL(N(0,1) || N(1,2)) = ln(2) / 2
//! assert_eq!(taskseq_core::math::log_sum_exp(&[0.0, 0.0]), 2f64.ln());
//! # Ok::<(), taskseq_core::Error>(())
//! ```

pub mod frame;
pub mod gaussian;
pub mod so3;

use nalgebra::Matrix3;

/// ln sum exp(v), stable; -inf for an empty or all -inf slice.
pub fn log_sum_exp(v: &[f64]) -> f64 {
    let m = v.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    if m == f64::NEG_INFINITY {
        return m;
    }
    m + v.iter().map(|x| (x - m).exp()).sum::<f64>().ln()
}

/// Inverse of a symmetric 3 x 3 matrix by its adjugate, given its determinant.
#[inline]
pub(crate) fn inverse_sym3(a: &Matrix3<f64>, det: f64) -> Matrix3<f64> {
    let c00 = a[(1, 1)] * a[(2, 2)] - a[(1, 2)] * a[(1, 2)];
    let c01 = a[(0, 2)] * a[(1, 2)] - a[(0, 1)] * a[(2, 2)];
    let c02 = a[(0, 1)] * a[(1, 2)] - a[(0, 2)] * a[(1, 1)];
    let c11 = a[(0, 0)] * a[(2, 2)] - a[(0, 2)] * a[(0, 2)];
    let c12 = a[(0, 2)] * a[(0, 1)] - a[(0, 0)] * a[(1, 2)];
    let c22 = a[(0, 0)] * a[(1, 1)] - a[(0, 1)] * a[(0, 1)];
    Matrix3::new(c00, c01, c02, c01, c11, c12, c02, c12, c22) / det
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn symmetric_inverse_by_adjugate() {
        let a = Matrix3::new(2.0, 0.3, 0.1, 0.3, 1.5, -0.2, 0.1, -0.2, 1.0);
        let inv = inverse_sym3(&a, a.determinant());
        assert!((inv * a - Matrix3::identity()).abs().max() < 1e-14);
    }
}
