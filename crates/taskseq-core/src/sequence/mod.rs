//! Task sequencing inputs: demonstration files ([`demos`]) and activation schedules with the
//! weighted Gaussian product and the joint mixture ([`blend`]); robot recordings
//! ([`recording`]) and how one becomes demonstrations ([`cut`]).
//!
//! ```
//! use nalgebra::{DMatrix, DVector};
//! use taskseq_core::sequence::blend::gaussian_product;
//!
//! // Two 1-D tasks at equal activation: means 0 and 2, variances 1 and 3 -> mean 0.5, variance 1.5.
//! let means = [DVector::from_vec(vec![0.0]), DVector::from_vec(vec![2.0])];
//! let covs = [DMatrix::from_element(1, 1, 1.0), DMatrix::from_element(1, 1, 3.0)];
//! let (m, s) = gaussian_product(&means, &covs, &[0.5, 0.5])?;
//! assert!((m[0] - 0.5).abs() < 1e-12 && (s[(0, 0)] - 1.5).abs() < 1e-12);
//! # Ok::<(), taskseq_core::Error>(())
//! ```

pub mod blend;
pub mod cut;
pub mod demos;
pub mod recording;
