//! # taskseq-core
//!
//! The algorithms of taskseq: learning several tasks from demonstrations and sequencing them on a
//! redundant robot arm while imitating both the Cartesian path and the joint posture (Duan et al.,
//! "Learning to Sequence Multiple Tasks with Competing Constraints", IROS 2019; the numerical
//! specification is `docs/METHOD.md`).
//!
//! The pipeline, bottom-up:
//! - [`gaussian`]: a Gaussian with a cached Cholesky factor, its KL divergence;
//! - [`gmm`]: full-covariance mixtures fitted by EM (scikit-learn-compatible);
//! - [`gmr`]: Gaussian mixture regression, batched over query points;
//! - [`blend`]: activation schedules, the weighted Gaussian product, the joint mixture;
//! - [`kl`]: the variational KL of a mixture against a Gaussian;
//! - [`kinematics`]: URDF chains, forward kinematics and Jacobians;
//! - [`schedule`] and [`demos`]: the schedule schema and demonstration files;
//! - [`ik`]: null-space IK rollouts; [`cost`]: the variational-KL cost of a rollout;
//! - [`optim`]: PI^2 and the rollout pool (parameter vectors and costs only);
//! - [`plan`]: Algorithm 1 end to end; [`log`]: its MCAP log.
//!
//! EM and GMR run vectorized kernels compiled for AVX-512, AVX2+FMA and a portable build, the best
//! the CPU has chosen at run time; the environment variable [`SIMD_ENV`] (`TASKSEQ_SIMD`) caps it.
//!
//! This crate is a library: it does no terminal I/O and has no exit-code policy. Errors are values
//! ([`Error`]) that name the file, field or value at fault; the shells (`taskseq` CLI, Python
//! package) turn them into one line. It never panics on bad input.

#![warn(missing_docs)]
// `!(x > 0.0)` is used on purpose: unlike `x <= 0.0` it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]
// Index loops over several parallel arrays read closer to the formulas of docs/METHOD.md.
#![allow(clippy::needless_range_loop)]

pub mod error;
pub mod log;
pub mod math;
pub mod mixture;
pub mod optim;
pub mod plan;
pub mod robot;
pub mod rollout;
pub mod sequence;
mod simd;

pub use error::{Error, Result};
pub use simd::SIMD_ENV;
