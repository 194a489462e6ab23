//! Mixture models: full-covariance Gaussian mixtures fitted by EM ([`gmm`], and in several frames at
//! once, [`gmm::tp`]), Gaussian mixture regression ([`gmr`]), the variational KL of a mixture
//! against a Gaussian ([`kl`]), mixtures on R × R³ × S³ ([`pose`]) and the hidden semi-Markov
//! model of a whole task sequence ([`sequence`]).
//! Built on [`crate::math`] and the crate's vector kernels (`simd/`).
//!
//! ```
//! use nalgebra::{DMatrix, DVector};
//! use taskseq_core::mixture::gmm::Gmm;
//! use taskseq_core::mixture::gmr::Regressor;
//!
//! // One component with mean (0, 1) and covariance [[1, .5], [.5, 2]], conditioned on t = 2.
//! let cov = DMatrix::from_row_slice(2, 2, &[1.0, 0.5, 0.5, 2.0]);
//! let gmm = Gmm::from_params(DVector::from_element(1, 1.0), DMatrix::from_row_slice(1, 2, &[0.0, 1.0]), vec![cov])?;
//! let r = Regressor::new(&gmm, &[0], 0.0)?.predict(&DMatrix::from_element(1, 1, 2.0))?;
//! assert!((r.mean[(0, 0)] - 2.0).abs() < 1e-12 && (r.covariances[0][(0, 0)] - 1.75).abs() < 1e-12);
//! # Ok::<(), taskseq_core::Error>(())
//! ```

pub(crate) mod em;
pub mod gmm;
pub mod gmr;
pub mod kl;
pub mod pose;
pub mod sequence;
