//! Mixture models: full-covariance Gaussian mixtures fitted by EM ([`gmm`]), Gaussian mixture
//! regression ([`gmr`]) and the variational KL of a mixture against a Gaussian ([`kl`]).
//! Built on [`crate::math`] and the vector kernels of [`crate::simd`].

pub mod gmm;
pub mod gmr;
pub mod kl;
