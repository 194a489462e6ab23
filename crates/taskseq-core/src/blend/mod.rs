//! The blend, the paper's central step (docs/METHOD.md 3, 7.4, 8): activation schedules
//! ([`activation`]), the activation-weighted Gaussian product of Cartesian references and the
//! joint mixture's moments ([`product`]), and the product on R³ × S³ with via-points' precision
//! terms ([`pose`]).
//!
//! Nothing here knows about robots or optimizers; the planner's blend stage ([`crate::plan`])
//! applies them at every step.
//!
//! ```
//! use nalgebra::{DMatrix, DVector};
//! use taskseq_core::blend::product::gaussian_product;
//!
//! // Two 1-D tasks at equal activation: means 0 and 2, variances 1 and 3 -> mean 0.5, variance 1.5.
//! let means = [DVector::from_vec(vec![0.0]), DVector::from_vec(vec![2.0])];
//! let covs = [DMatrix::from_element(1, 1, 1.0), DMatrix::from_element(1, 1, 3.0)];
//! let (m, s) = gaussian_product(&means, &covs, &[0.5, 0.5])?;
//! assert!((m[0] - 0.5).abs() < 1e-12 && (s[(0, 0)] - 1.5).abs() < 1e-12);
//! # Ok::<(), taskseq_core::Error>(())
//! ```

pub mod activation;
pub mod pose;
pub mod product;
