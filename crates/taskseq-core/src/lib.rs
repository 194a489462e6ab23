//! # taskseq-core
//!
//! The algorithms of taskseq: learning several tasks from demonstrations and sequencing them on a
//! redundant robot arm while imitating both the Cartesian path and the joint posture (Duan et al.,
//! "Learning to Sequence Multiple Tasks with Competing Constraints", IROS 2019). Every equation
//! and every decision where the paper is ambiguous is in the repository's `docs/METHOD.md`.
//!
//! ## Layers
//!
//! One folder per concern; each uses only the ones above it in this list:
//!
//! | module | what |
//! | --- | --- |
//! | [`error`] | the [`Error`] every fallible function returns, naming the file, field or value |
//! | [`cancel`] | the [`cancel::CancelToken`] a caller raises to stop a plan or a fit from another thread |
//! | [`atomic`] | outputs that appear whole or not at all: a file or a folder staged beside its place and renamed |
//! | [`ros2`] | ROS 2 message types and their CDR encoding (data only) |
//! | [`math`] | Gaussians with cached Cholesky factors and their KL, log-sum-exp, 3x3 solves, unit quaternions (`so3`), rigid frames (`frame`) |
//! | `simd` (private) | eight-lane kernels for AVX-512, AVX2+FMA and a portable build, behind a capability token |
//! | [`mixture`] | GMMs fitted by EM (scikit-learn semantics), task-parameterized GMMs (`gmm::tp`), GMR, the variational KL of a mixture, pose models on R × R³ × S³ (`pose`, in frames `pose::tp`) |
//! | [`blend`] | the paper's blend: activation schedules, the activation-weighted Gaussian product in R³ and on R³ × S³, via-points' precision terms |
//! | [`robot`] | URDF reading and checking, serial chains, FK and Jacobians |
//! | [`demos`] | demonstration files, and recordings (ROS 2 bags, MCAP and joint logs) cut into demonstrations |
//! | [`rollout`] | the null-space basis functions, null-space IK rollouts in the position (M = 3) or pose (M = 6) task space, the per-step cost, the joint-limit term, the objective and its exact gradient; the IK step under a box of position, velocity and acceleration bounds (`saturate`, `bounds`) |
//! | [`optim`] | optimizers over parameter vectors that know no robot: one loop with PI² / PI^BB-CMA / CMA-ES updaters, multi-start L-BFGS, the rollout pool |
//! | [`motion`] | what a controller accepts: a sampled plan at the controller's rate under velocity, acceleration and jerk limits (C² spline, a time law slowed locally, Ruckig approach and stop) |
//! | [`plan`] | the schedule file format and Algorithm 1 end to end: prepare, optimize, the result and its summary; sweeps and their folder (`sweep::store`) |
//! | [`log`] | the MCAP log of a plan (ROS 2 or Foxglove-JSON) and its CSV |
//! | [`execute`] | running a plan against a live state: the [`execute::Executor`] (start, step at the control rate, set_speed, set_frame for moving objects) |
//!
//! EM and GMR run vectorized kernels compiled for AVX-512, AVX2+FMA and a portable build, the best
//! the CPU has chosen at run time; the environment variable [`SIMD_ENV`] (`TASKSEQ_SIMD`) caps it.
//!
//! This crate is a library: it does no terminal I/O and has no exit-code policy. Errors are values
//! ([`Error`]) that name the file, field or value at fault; the shells (`taskseq` CLI, Python
//! package) turn them into one line. It never panics on bad input.
//!
//! ## Example
//!
//! The example of docs/rust.md (run as a doc-test):
#![doc = include_str!("../../../docs/README-example.md")]
#![warn(missing_docs)]
// `!(x > 0.0)` is used on purpose: unlike `x <= 0.0` it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]
// Index loops over several parallel arrays read closer to the formulas of docs/METHOD.md.
#![allow(clippy::needless_range_loop)]

pub mod atomic;
pub mod blend;
pub mod cancel;
pub mod demos;
pub mod error;
pub mod execute;
pub mod log;
pub mod math;
pub mod mixture;
pub mod motion;
pub mod optim;
pub mod plan;
pub mod robot;
pub mod rollout;
pub mod ros2;

mod simd;

pub use error::{Error, Result};
pub use simd::SIMD_ENV;

#[cfg(test)]
mod readme {
    #[test]
    fn the_rust_page_shows_the_example_the_doc_test_runs() {
        let page = include_str!("../../../docs/rust.md");
        let example = include_str!("../../../docs/README-example.md");
        assert!(
            page.contains(example),
            "docs/rust.md's example drifted from docs/README-example.md"
        );
    }
}
