//! Algorithm 1 end to end: a [`PlanConfig`], checked into a [`CheckedPlan`], -> [`PlanResult`].
//!
//! 1. Load the URDF chain and each task's demonstrations; fit a Cartesian GMM on `[t, x]` and a
//!    joint GMM on `[t, q]` per task (docs/METHOD.md 2.1).
//! 2. Regress each task on its local clock `tau_k(t) = clamp(t - s_k, 0, T_k)`, `T_k` the last
//!    demonstration time of the task (docs/METHOD.md 1, 2.2).
//! 3. Blend the Cartesian references by the activation-weighted product; keep the joint references
//!    as a mixture (docs/METHOD.md 3.1-3.2); precompute the Theta-independent cost terms.
//! 4. Optimize Theta with `optimizer.method` (by default L-BFGS on the exact gradient from several
//!    starts; PI^2, PI^BB-CMA or CMA-ES otherwise, docs/METHOD.md 3.7 and 6) on a rollout pool, and
//!    return the plan of the best Theta seen, next to the plain IK plan (Theta = 0).
//!
//! One file per stage, each handling position and pose tasks alike: `load.rs` (robot and
//! demonstrations, with `memory.rs`'s check), `learn.rs` (EM), `reference.rs` (GMR on the
//! grid), `blend.rs` (activations, via-points, the weighted product), `start.rs` (q_0),
//! `objective.rs`; `prepare.rs` runs them in order, `optimize.rs` runs the optimizer and builds
//! the [`PlanResult`] (`result.rs`). `asktell.rs` runs the same optimizer by ask/tell, its costs
//! told from outside (a robot), and `reframe.rs` reproduces a plan for moved frames.
//!
//! The planner does no I/O beyond reading its inputs; logging and figures live in the shells.
//!
//! ```
//! use taskseq_core::plan::schedule::{OptimizerMethod, PlanConfig};
//!
//! // A schedule gets every documented default; errors name the field.
//! let minimal = r#"{"robot": {"urdf": "r.urdf", "base": "b", "tip": "t"},
//!   "time": {"duration": 1.0, "dt": 0.01}, "tasks": [{"name": "a", "demos": ["a/*.csv"]}],
//!   "activation": {"keyframes": {"a": [[0, 1]]}}}"#;
//! let mut cfg = PlanConfig::from_json(minimal, None, std::path::Path::new("."))?;
//! assert_eq!(cfg.optimizer.method, OptimizerMethod::Auto);
//! // The planner takes only a checked schedule; an edit is checked again.
//! cfg.time.dt = 0.0;
//! assert!(cfg.check().unwrap_err().to_string().contains("time.dt"));
//! let bad = minimal.replace(r#""dt": 0.01"#, r#""dt": -1"#);
//! let err = PlanConfig::from_json(&bad, None, std::path::Path::new(".")).unwrap_err();
//! assert!(err.to_string().contains("time.dt"));
//! # Ok::<(), taskseq_core::Error>(())
//! ```

mod asktell;
mod blend;
mod learn;
mod load;
mod memory;
mod objective;
mod optimize;
mod prepare;
mod reach;
mod reference;
mod reframe;
mod result;
pub mod schedule;
pub mod sequence;
mod start;
mod summary;
pub mod sweep;

use std::time::Instant;

use crate::cancel::CancelToken;
use crate::error::Result;
use crate::optim::Progress;
use crate::plan::schedule::CheckedPlan;
#[cfg(doc)]
use crate::plan::schedule::PlanConfig;
use crate::robot::Chain;
use crate::rollout::bounds::JointBounds;
use crate::rollout::objective::Objective;

pub use asktell::{AskTell, AskTellState, STATE_FORMAT, STATE_VERSION};
pub use load::{FK_MISMATCH_M, FK_MISMATCH_RAD, input_files, load_robot};
pub use memory::{available_memory, memory_estimate};
pub use optimize::optimize;
pub use prepare::{prepare, prepare_cancellable};
pub use reframe::{Reframed, Reframer, Replanned};
pub use result::{
    BlendedPose, Jump, LimitViolations, OptimizerReport, PlanResult, Reference, StartReport,
    TaskPose, TaskReference, Timings, Trajectory, Via, ViaReport,
};
pub use summary::Summary;

/// Run-time options that are not part of the schedule.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PlanOptions {
    /// Worker threads of the rollout pool (0: all cores).
    pub threads: usize,
    /// Overrides `optimizer.seed` when set.
    pub seed: Option<u64>,
    /// Set it (from another thread) to stop the plan: [`plan`] then returns
    /// [`crate::Error::Cancelled`] within one batch of rollouts or one gradient evaluation.
    pub cancel: CancelToken,
}

/// Runs the whole pipeline: [`prepare`] then [`optimize`]. `progress` is called after every
/// optimizer update (a generation of the sampling methods, an iteration of L-BFGS) from the
/// planning thread; pass `&|_| {}` for silence.
pub fn plan(
    cfg: &CheckedPlan,
    options: &PlanOptions,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<PlanResult> {
    options.cancel.check()?;
    // The setup (loading, EM, GMR) runs on a pool of the plan's size, the tasks and their models
    // side by side; its results do not depend on the pool.
    let threads = crate::optim::thread_count(options.threads);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .thread_name(|i| format!("taskseq-setup-{i}"))
        .build()
        .map_err(|e| crate::Error::Runtime(format!("cannot start {threads} setup threads: {e}")))?;
    let prepared = pool.install(|| prepare_cancellable(cfg, &options.cancel))?;
    drop(pool);
    options.cancel.check()?;
    optimize(prepared, options, progress)
}

/// Everything before the optimization: models, references, the objective `Theta -> J_KL`.
#[derive(Debug, Clone)]
pub struct Prepared {
    /// The schedule.
    pub config: CheckedPlan,
    /// The chain.
    pub chain: Chain,
    /// URDF text.
    pub urdf_text: String,
    /// The grid, the activations, the tasks' references and their blend.
    pub reference: Reference,
    /// The via-points blended into the reference (`tasks[].via`).
    pub vias: Vec<Via>,
    /// The objective the optimizers minimize.
    pub objective: Objective,
    /// Every joint's position, velocity and acceleration limits: what `ik.joint_limits = "hard"`
    /// holds and what the plan's limit violations are counted against.
    pub bounds: JointBounds,
    /// `robot.jerk_limits` per joint (`f64::INFINITY` for none): what the controller-rate output
    /// holds beside `bounds`.
    pub jerk_limits: Vec<f64>,
    /// Warnings so far.
    pub warnings: Vec<String>,
    pub(crate) start: Instant,
    pub(crate) t_load: f64,
    pub(crate) t_model: f64,
}
