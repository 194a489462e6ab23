//! Algorithm 1 end to end: [`PlanConfig`] -> [`PlanResult`].
//!
//! 1. Load the URDF chain and each task's demonstrations; fit a Cartesian GMM on `[t, x]` and a
//!    joint GMM on `[t, q]` per task (docs/METHOD.md 2.1).
//! 2. Regress each task on its local clock `tau_k(t) = clamp(t - s_k, 0, T_k)`, `T_k` the last
//!    demonstration time of the task (docs/METHOD.md 1, 2.2).
//! 3. Blend the Cartesian references by the activation-weighted product; keep the joint references
//!    as a mixture (docs/METHOD.md 3.1-3.2); precompute the Theta-independent cost terms.
//! 4. Optimize Theta with PI^2 on a rollout pool (docs/METHOD.md 3.7) and return the plan of the best
//!    Theta seen, next to the plain IK plan (Theta = 0).
//!
//! The planner does no I/O beyond reading its inputs; logging and figures live in the shells.

pub mod schedule;

use std::time::Instant;

use nalgebra::{DMatrix, DVector, Matrix3, Vector3};
use serde::Serialize;

use crate::error::{Error, Result};
use crate::math::inverse_sym3;
use crate::mixture::gmm::{Gmm, GmmConfig};
use crate::mixture::gmr::{DEFAULT_JITTER, Regressor};
use crate::optim::cmaes::{cmaes, pi2_cma};
use crate::optim::lbfgs::lbfgs;
use crate::optim::{Progress, RolloutPool, pi2};
use crate::plan::schedule::{OptimizerMethod, PlanConfig, TaskConfig};
use crate::robot::{Chain, ChainOptions};
use crate::rollout::cost::{CostTerms, JointReferences};
use crate::rollout::ik::IkMode;
use crate::rollout::ik::{IkProblem, StepGeometry, TrajectoryRecorder};
use crate::rollout::limits::JointLimits;
use crate::rollout::limits::LimitPenalty;
use crate::rollout::objective::Objective;
use crate::sequence::basis::basis_functions;
use crate::sequence::blend::{Keyframes, activations, gaussian_product};
use crate::sequence::demos::{Demonstration, expand_patterns, load_demonstration};

/// Run-time options that are not part of the schedule.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PlanOptions {
    /// Worker threads of the rollout pool (0: all cores).
    pub threads: usize,
    /// Overrides `optimizer.seed` when set.
    pub seed: Option<u64>,
}

/// A task's fitted models and its references on the grid.
#[derive(Debug, Clone)]
pub struct TaskReference {
    /// Task name.
    pub name: String,
    /// Demonstration files used.
    pub demo_files: Vec<std::path::PathBuf>,
    /// The demonstrations as loaded (on the task's own clock, t = 0 at its start), for figures.
    pub demos: Vec<Demonstration>,
    /// Demonstration duration T_k.
    pub duration: f64,
    /// Start offset s_k.
    pub start: f64,
    /// GMM on [t, x, y, z].
    pub cartesian_gmm: Gmm,
    /// GMM on [t, q].
    pub joint_gmm: Gmm,
    /// Cartesian GMR mean per grid point.
    pub x_mean: Vec<Vector3<f64>>,
    /// Cartesian GMR covariance per grid point.
    pub x_cov: Vec<Matrix3<f64>>,
    /// Joint GMR mean per grid point.
    pub q_mean: Vec<DVector<f64>>,
    /// Joint GMR covariance per grid point.
    pub q_cov: Vec<DMatrix<f64>>,
}

/// Joint-limit violations of a trajectory.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct LimitViolations {
    /// Number of (grid point, joint) pairs outside the limits.
    pub count: usize,
    /// Largest excess beyond a limit (rad or m); 0 when there is none.
    pub worst_excess: f64,
}

impl LimitViolations {
    fn of(q: &[f64], d: usize, lower: &[f64], upper: &[f64]) -> Self {
        let mut v = LimitViolations::default();
        for row in q.chunks(d) {
            for j in 0..d {
                let ex = (lower[j] - row[j]).max(row[j] - upper[j]);
                if ex > 0.0 {
                    v.count += 1;
                    v.worst_excess = v.worst_excess.max(ex);
                }
            }
        }
        v
    }
}

/// Wall time of each phase, in seconds.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Timings {
    /// Loading the URDF and demonstrations.
    pub load_s: f64,
    /// Fitting the GMMs, regressing, blending and precomputing the cost.
    pub model_s: f64,
    /// Optimizing Theta.
    pub optimize_s: f64,
    /// Final rollouts and reports.
    pub finish_s: f64,
    /// Everything.
    pub total_s: f64,
}

/// Everything a plan produces.
#[derive(Debug, Clone)]
pub struct PlanResult {
    /// The chain planned for.
    pub chain: Chain,
    /// URDF text of the robot (for logs).
    pub urdf_text: String,
    /// Grid times t_n.
    pub t: Vec<f64>,
    /// Activations pi_k(t_n), N x K.
    pub activations: DMatrix<f64>,
    /// Per-task models and references.
    pub tasks: Vec<TaskReference>,
    /// Blended Cartesian mean per grid point.
    pub x_ref: Vec<Vector3<f64>>,
    /// Blended Cartesian covariance per grid point.
    pub x_ref_cov: Vec<Matrix3<f64>>,
    /// The optimized joint trajectory q* (N x d, row-major).
    pub q: Vec<f64>,
    /// FK(q*) per grid point.
    pub x: Vec<Vector3<f64>>,
    /// The plain IK trajectory (Theta = 0), N x d row-major.
    pub q_ik: Vec<f64>,
    /// FK(q_ik) per grid point.
    pub x_ik: Vec<Vector3<f64>>,
    /// Noise-free cost per repetition: J(Theta_0), then after each update.
    pub cost_history: Vec<Vec<f64>>,
    /// J(Theta = 0).
    pub cost_initial: f64,
    /// J of the returned plan (the best Theta seen).
    pub cost_final: f64,
    /// Repetition of the best Theta (0-based).
    pub best_repetition: usize,
    /// Update of the best Theta (0 = Theta_0).
    pub best_update: usize,
    /// The best Theta, O x d row-major.
    pub theta: Vec<f64>,
    /// Number of basis functions O.
    pub n_basis: usize,
    /// max_n |FK(q*_n) - x_ref_n|.
    pub tracking_error_max: f64,
    /// Same for plain IK.
    pub tracking_error_max_ik: f64,
    /// Largest per-step jump of the blended mean, and the time it happens.
    pub blend_jump_max: (f64, f64),
    /// Joint-limit violations of q*.
    pub limits: LimitViolations,
    /// Joint-limit violations of plain IK.
    pub limits_ik: LimitViolations,
    /// The optimizer used (`pi2`, `pi2-cma`, `cmaes`, `lbfgs`; never `auto`).
    pub optimizer_method: &'static str,
    /// `optimizer.method` as the schedule gives it (`auto` by default).
    pub optimizer_requested: &'static str,
    /// Why `optimizer_method` ran (what `auto` found, or "requested").
    pub optimizer_reason: String,
    /// Per L-BFGS start (empty for the other methods).
    pub starts: Vec<StartReport>,
    /// Steps of q* whose J J' was near-singular, so the IK dropped its rank (eigen path).
    pub near_singular_steps: usize,
    /// Same for plain IK.
    pub near_singular_steps_ik: usize,
    /// Exploration rollouts spent (what `optimizer.max_evaluations` limits, summed over repetitions).
    pub evaluations: usize,
    /// Every cost evaluation, the noise-free ones of `cost_history` included.
    pub evaluations_total: usize,
    /// Per repetition, the exploration rollouts spent when each `cost_history` entry was recorded.
    pub cost_history_evaluations: Vec<Vec<usize>>,
    /// J_KL and the joint-limit term of Theta = 0 (their sum is `cost_initial`).
    pub kl_initial: (f64, f64),
    /// J_KL and the joint-limit term of the returned plan (their sum is `cost_final`).
    pub kl_final: (f64, f64),
    /// Failed rollouts (tracking error above tolerance or non-finite cost).
    pub failed_rollouts: usize,
    /// Worker threads used.
    pub threads: usize,
    /// Seed used.
    pub seed: u64,
    /// Wall time per phase.
    pub timings: Timings,
    /// Things the user should know (e.g. a large blend jump, an optimizer that did not improve).
    pub warnings: Vec<String>,
    /// The schedule as given (JSON), for logs.
    pub schedule_json: String,
}

/// The stable summary of a plan (`summary.json`, `PlanResult.summary()` in Python).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    /// J(Theta = 0).
    pub cost_initial: f64,
    /// J of the returned plan.
    pub cost_final: f64,
    /// Noise-free cost per repetition, starting with the initial cost.
    pub cost_history: Vec<Vec<f64>>,
    /// max tracking error of q*, metres.
    pub tracking_error_max_m: f64,
    /// max tracking error of plain IK, metres.
    pub tracking_error_max_ik_m: f64,
    /// Largest per-step jump of the blended mean, metres.
    pub blend_jump_max_m: f64,
    /// Time of that jump, seconds.
    pub blend_jump_max_t: f64,
    /// (grid point, joint) pairs of q* outside the joint limits.
    pub joint_limit_violations: usize,
    /// Largest excess of q* beyond a limit.
    pub joint_limit_worst_excess: f64,
    /// Same count for plain IK.
    pub joint_limit_violations_ik: usize,
    /// Same worst excess for plain IK.
    pub joint_limit_worst_excess_ik: f64,
    /// Degrees of freedom d.
    pub dof: usize,
    /// Active joint names, chain order.
    pub joint_names: Vec<String>,
    /// Task names, schedule order.
    pub tasks: Vec<String>,
    /// Grid length N.
    pub n_steps: usize,
    /// Grid step.
    pub dt: f64,
    /// Worker threads.
    pub threads: usize,
    /// Noise seed.
    pub seed: u64,
    /// Repetition of the best Theta.
    pub best_repetition: usize,
    /// Update of the best Theta.
    pub best_update: usize,
    /// Optimizer used (never `auto`).
    pub optimizer_method: String,
    /// `optimizer.method` as requested (`auto` by default).
    pub optimizer_requested: String,
    /// Why `optimizer_method` ran.
    pub optimizer_reason: String,
    /// Per L-BFGS start: start, initial and final cost, evaluations, iterations (empty for the
    /// sampling methods, whose repetitions are in `cost_history`).
    pub starts: Vec<StartReport>,
    /// Steps of q* where J J' was near-singular and the IK dropped its rank.
    pub near_singular_steps: usize,
    /// Same for plain IK.
    pub near_singular_steps_ik: usize,
    /// Exploration rollouts spent (summed over repetitions).
    pub evaluations: usize,
    /// Every cost evaluation, the noise-free ones included.
    pub evaluations_total: usize,
    /// Per repetition, exploration rollouts spent at each `cost_history` entry.
    pub cost_history_evaluations: Vec<Vec<usize>>,
    /// J_KL of Theta = 0 (`cost_initial` minus the joint-limit term).
    pub kl_initial: f64,
    /// J_KL of the returned plan.
    pub kl_final: f64,
    /// Joint-limit avoidance term of the returned plan (0 with `ik.joint_limits = "ignore"`).
    pub limit_penalty_final: f64,
    /// Failed rollouts.
    pub failed_rollouts: usize,
    /// Wall time, seconds.
    pub elapsed_s: f64,
    /// Wall time per phase.
    pub timings: Timings,
    /// Warnings.
    pub warnings: Vec<String>,
    /// taskseq version.
    pub taskseq_version: String,
}

impl PlanResult {
    /// Degrees of freedom.
    pub fn dof(&self) -> usize {
        self.chain.dof()
    }
    /// Grid length.
    pub fn n_steps(&self) -> usize {
        self.t.len()
    }
    /// Row n of q*.
    pub fn q_row(&self, n: usize) -> &[f64] {
        &self.q[n * self.dof()..(n + 1) * self.dof()]
    }

    /// The stable summary.
    pub fn summary(&self) -> Summary {
        Summary {
            cost_initial: self.cost_initial,
            cost_final: self.cost_final,
            cost_history: self.cost_history.clone(),
            tracking_error_max_m: self.tracking_error_max,
            tracking_error_max_ik_m: self.tracking_error_max_ik,
            blend_jump_max_m: self.blend_jump_max.0,
            blend_jump_max_t: self.blend_jump_max.1,
            joint_limit_violations: self.limits.count,
            joint_limit_worst_excess: self.limits.worst_excess,
            joint_limit_violations_ik: self.limits_ik.count,
            joint_limit_worst_excess_ik: self.limits_ik.worst_excess,
            dof: self.dof(),
            joint_names: self.chain.joint_names().to_vec(),
            tasks: self.tasks.iter().map(|t| t.name.clone()).collect(),
            n_steps: self.n_steps(),
            dt: if self.t.len() > 1 {
                self.t[1] - self.t[0]
            } else {
                0.0
            },
            threads: self.threads,
            seed: self.seed,
            best_repetition: self.best_repetition,
            best_update: self.best_update,
            optimizer_method: self.optimizer_method.into(),
            optimizer_requested: self.optimizer_requested.into(),
            optimizer_reason: self.optimizer_reason.clone(),
            starts: self.starts.clone(),
            near_singular_steps: self.near_singular_steps,
            near_singular_steps_ik: self.near_singular_steps_ik,
            evaluations: self.evaluations,
            evaluations_total: self.evaluations_total,
            cost_history_evaluations: self.cost_history_evaluations.clone(),
            kl_initial: self.kl_initial.0,
            kl_final: self.kl_final.0,
            limit_penalty_final: self.kl_final.1,
            failed_rollouts: self.failed_rollouts,
            elapsed_s: self.timings.total_s,
            timings: self.timings,
            warnings: self.warnings.clone(),
            taskseq_version: env!("CARGO_PKG_VERSION").into(),
        }
    }
}

fn load_task(
    cfg: &PlanConfig,
    k: usize,
    task: &TaskConfig,
    names: &[String],
) -> Result<(Vec<std::path::PathBuf>, Vec<Demonstration>)> {
    let files = expand_patterns(&task.demos, &cfg.base_dir, &format!("tasks[{k}].demos"))?;
    let demos = files
        .iter()
        .map(|f| load_demonstration(f, names))
        .collect::<Result<Vec<_>>>()?;
    Ok((files, demos))
}

fn fit_task(task: &TaskConfig, demos: &[Demonstration], d: usize) -> Result<(Gmm, Gmm, f64)> {
    let n: usize = demos.iter().map(Demonstration::len).sum();
    let mut xc = DMatrix::zeros(n, 4);
    let mut xq = DMatrix::zeros(n, 1 + d);
    let mut row = 0;
    let mut duration: f64 = 0.0;
    for demo in demos {
        for i in 0..demo.len() {
            xc[(row, 0)] = demo.t[i];
            xq[(row, 0)] = demo.t[i];
            for a in 0..3 {
                xc[(row, 1 + a)] = demo.x[i][a];
            }
            for j in 0..d {
                xq[(row, 1 + j)] = demo.q_row(i)[j];
            }
            row += 1;
        }
        duration = duration.max(*demo.t.last().expect("non-empty demonstration"));
    }
    let g = &task.gmm;
    let config = GmmConfig {
        n_components: g.components,
        reg_covar: g.reg_covar,
        tol: g.tol,
        max_iter: g.max_iter,
        n_init: g.n_init,
        init: g.init,
        seed: g.seed,
        ..Default::default()
    };
    let cart = Gmm::fit(&xc, &config)
        .map_err(|e| e.context(format!("task '{}': Cartesian GMM", task.name)))?;
    let joint = Gmm::fit(&xq, &config)
        .map_err(|e| e.context(format!("task '{}': joint GMM", task.name)))?;
    Ok((cart, joint, duration))
}

/// Runs the whole pipeline: [`prepare`] then [`optimize`]. `progress` is called after every PI^2
/// update (from the planning thread); pass `&|_| {}` for silence.
pub fn plan(
    cfg: &PlanConfig,
    options: &PlanOptions,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<PlanResult> {
    optimize(prepare(cfg)?, options, progress)
}

/// Everything before the optimization: models, references, the objective `Theta -> J_KL`.
#[derive(Debug, Clone)]
pub struct Prepared {
    /// The schedule.
    pub config: PlanConfig,
    /// The chain.
    pub chain: Chain,
    /// URDF text.
    pub urdf_text: String,
    /// Grid times.
    pub times: Vec<f64>,
    /// Activations, N x K.
    pub activations: DMatrix<f64>,
    /// Per-task models and references.
    pub tasks: Vec<TaskReference>,
    /// Blended Cartesian mean per grid point.
    pub x_ref: Vec<Vector3<f64>>,
    /// Blended Cartesian covariance per grid point.
    pub x_ref_cov: Vec<Matrix3<f64>>,
    /// Largest per-step jump of the blended mean and its time.
    pub blend_jump_max: (f64, f64),
    /// The objective the optimizers minimize.
    pub objective: Objective,
    /// Warnings so far.
    pub warnings: Vec<String>,
    start: Instant,
    t_load: f64,
    t_model: f64,
}

/// Loads the inputs, fits the models, regresses, blends and precomputes the objective.
pub fn prepare(cfg: &PlanConfig) -> Result<Prepared> {
    let start = Instant::now();
    cfg.validate()?;
    let mut warnings = Vec::new();
    // 1. Robot and demonstrations.
    let urdf_path = cfg.resolve(&cfg.robot.urdf);
    let urdf_text = std::fs::read_to_string(&urdf_path).map_err(|source| Error::Io {
        path: urdf_path.clone(),
        source,
    })?;
    let chain_opts = ChainOptions {
        joints: cfg.robot.joints.clone(),
        locked: cfg.robot.locked.clone(),
    };
    let chain = Chain::from_urdf_str(&urdf_text, &cfg.robot.base, &cfg.robot.tip, &chain_opts)
        .map_err(|e| match e {
            Error::Urdf { message, .. } => Error::Urdf {
                source_name: Some(urdf_path.display().to_string()),
                message,
            },
            Error::Config { field, message, .. } => Error::Config {
                path: cfg.source.clone(),
                field,
                message,
            },
            other => other,
        })?;
    let d = chain.dof();
    if d == 0 {
        return Err(Error::config(
            "robot.joints",
            format!(
                "the chain {} -> {} has no active joint",
                cfg.robot.base, cfg.robot.tip
            ),
        ));
    }
    let names = chain.joint_names().to_vec();
    let loaded = cfg
        .tasks
        .iter()
        .enumerate()
        .map(|(k, t)| load_task(cfg, k, t, &names))
        .collect::<Result<Vec<_>>>()?;
    let t_load = start.elapsed().as_secs_f64();

    // 2. Models and references.
    let times = cfg.time.grid();
    let n_steps = times.len();
    let kf: Vec<Keyframes> = cfg
        .tasks
        .iter()
        .map(|t| Keyframes {
            task: t.name.clone(),
            points: cfg.activation.keyframes[&t.name]
                .iter()
                .map(|p| (p[0], p[1]))
                .collect(),
        })
        .collect();
    let pi = activations(&kf, cfg.activation.interpolation, &times).map_err(|e| match e {
        Error::Config { field, message, .. } => Error::Config {
            path: cfg.source.clone(),
            field,
            message,
        },
        other => other,
    })?;
    let mut tasks = Vec::with_capacity(cfg.tasks.len());
    for (task, (files, demos)) in cfg.tasks.iter().zip(loaded) {
        let (cart, joint, duration) = fit_task(task, &demos, d)?;
        let local = DMatrix::from_iterator(
            n_steps,
            1,
            times.iter().map(|&t| (t - task.start).clamp(0.0, duration)),
        );
        let rc = Regressor::new(&cart, &[0], DEFAULT_JITTER)?.predict(&local)?;
        let rq = Regressor::new(&joint, &[0], DEFAULT_JITTER)?.predict(&local)?;
        tasks.push(TaskReference {
            name: task.name.clone(),
            demo_files: files,
            demos,
            duration,
            start: task.start,
            x_mean: (0..n_steps)
                .map(|n| Vector3::new(rc.mean[(n, 0)], rc.mean[(n, 1)], rc.mean[(n, 2)]))
                .collect(),
            x_cov: rc
                .covariances
                .iter()
                .map(|c| Matrix3::from_fn(|i, j| c[(i, j)]))
                .collect(),
            q_mean: (0..n_steps).map(|n| rq.mean.row(n).transpose()).collect(),
            q_cov: rq.covariances,
            cartesian_gmm: cart,
            joint_gmm: joint,
        });
    }
    let k = tasks.len();
    let mut x_ref = Vec::with_capacity(n_steps);
    let mut x_ref_cov = Vec::with_capacity(n_steps);
    for n in 0..n_steps {
        let means: Vec<DVector<f64>> = tasks
            .iter()
            .map(|t| DVector::from_column_slice(t.x_mean[n].as_slice()))
            .collect();
        let covs: Vec<DMatrix<f64>> = tasks
            .iter()
            .map(|t| DMatrix::from_column_slice(3, 3, t.x_cov[n].as_slice()))
            .collect();
        let w: Vec<f64> = (0..k).map(|j| pi[(n, j)]).collect();
        let (m, s) = gaussian_product(&means, &covs, &w)
            .map_err(|e| e.context(format!("blending at t = {} s", times[n])))?;
        x_ref.push(Vector3::new(m[0], m[1], m[2]));
        x_ref_cov.push(Matrix3::from_fn(|i, j| s[(i, j)]));
    }
    let mut blend_jump_max = (0.0, 0.0);
    for n in 1..n_steps {
        let j = (x_ref[n] - x_ref[n - 1]).norm();
        if j > blend_jump_max.0 {
            blend_jump_max = (j, times[n]);
        }
    }
    if blend_jump_max.0 > cfg.ik.blend_jump_warning {
        warnings.push(format!(
            "the blended Cartesian mean jumps {:.1} mm in one step at t = {:.2} s (threshold {:.1} mm): the tightest task dominates the product until its activation is nearly 0; use longer activation ramps",
            blend_jump_max.0 * 1e3,
            blend_jump_max.1,
            cfg.ik.blend_jump_warning * 1e3
        ));
    }
    let terms = CostTerms::new(
        &x_ref_cov,
        |n| JointReferences {
            weights: (0..k).map(|j| pi[(n, j)]).collect(),
            means: tasks.iter().map(|t| t.q_mean[n].clone()).collect(),
            covariances: tasks.iter().map(|t| t.q_cov[n].clone()).collect(),
        },
        d,
        cfg.ik.null_variance,
        cfg.ik.damping,
        cfg.ik.regularization,
    )?;

    // Initial posture.
    let q0 = initial_posture(cfg, &chain, &tasks, &pi, &x_ref[0], &mut warnings)?;
    let (phi, _h) = basis_functions(&times, cfg.optimizer.basis.count, cfg.optimizer.basis.width);
    let problem = IkProblem {
        chain: chain.clone(),
        dt: cfg.time.dt,
        mu_bar: x_ref.clone(),
        phi,
        n_basis: cfg.optimizer.basis.count,
        q0,
        mode: cfg.ik.mode,
        damping: cfg.ik.damping,
    };
    let limits = match cfg.ik.joint_limits {
        JointLimits::Avoid => Some(LimitPenalty::new(
            chain.lower(),
            chain.upper(),
            cfg.ik.limit_margin,
            cfg.ik.limit_weight,
        )),
        JointLimits::Ignore => None,
    };
    let objective = Objective {
        problem,
        terms,
        tolerance: cfg.ik.tracking_tolerance,
        limits,
    };
    let t_model = start.elapsed().as_secs_f64();

    Ok(Prepared {
        config: cfg.clone(),
        chain,
        urdf_text,
        times,
        activations: pi,
        tasks,
        x_ref,
        x_ref_cov,
        blend_jump_max,
        objective,
        warnings,
        start,
        t_load,
        t_model,
    })
}

/// Optimizes Theta on the prepared objective and builds the [`PlanResult`].
pub fn optimize(
    prep: Prepared,
    options: &PlanOptions,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<PlanResult> {
    let Prepared {
        config,
        chain,
        urdf_text,
        times,
        activations: pi,
        tasks,
        x_ref,
        x_ref_cov,
        blend_jump_max,
        objective,
        mut warnings,
        start,
        t_load,
        t_model,
    } = prep;
    let cfg = &config;
    let d = chain.dof();

    // 3. Plain IK must track, or nothing can.
    let mut ws = objective.workspace();
    let zero = vec![0.0; objective.problem.n_params()];
    let mut rec_ik = TrajectoryRecorder::new(&objective.problem);
    let ik_summary = objective.problem.rollout(&zero, &mut ws.ik, &mut rec_ik);
    if !ik_summary.completed || !(ik_summary.tracking_error_max <= cfg.ik.tracking_tolerance) {
        let (n_worst, e_worst) = rec_ik
            .tracking
            .iter()
            .enumerate()
            .fold((0, 0.0), |a, (n, &e)| if e > a.1 { (n, e) } else { a });
        return Err(Error::Runtime(format!(
            "plain IK (Theta = 0) cannot follow the blended Cartesian path: tracking error {:.4} m at t = {:.2} s exceeds ik.tracking_tolerance = {} m; check that the demonstrations are reachable by this chain, use closed-loop IK, or raise the tolerance",
            e_worst, times[n_worst], cfg.ik.tracking_tolerance
        )));
    }

    // 4. PI^2 on the rollout pool.
    let seed = options.seed.unwrap_or(cfg.optimizer.seed);
    let o = &cfg.optimizer;
    let settings = o.pi2_settings(seed);
    let black_box = o.black_box_settings(seed);
    let pool = RolloutPool::new(
        options.threads,
        || objective.workspace(),
        |theta: &[f64], ws: &mut crate::rollout::objective::RolloutWorkspace| {
            objective.evaluate(theta, ws).cost
        },
    )?;
    let threads = pool.threads();
    let dim = objective.problem.n_params();
    let choice = choose_method(cfg, &objective, &rec_ik, &times)?;
    warnings.extend(choice.warning.iter().cloned());
    let res = match choice.method {
        OptimizerMethod::Pi2 => pi2(dim, &settings, &pool, progress),
        OptimizerMethod::Pi2Cma => pi2_cma(dim, &black_box, &pool, progress),
        OptimizerMethod::Cmaes => cmaes(dim, &black_box, &pool, progress),
        OptimizerMethod::Auto => unreachable!("choose_method resolves auto"),
        OptimizerMethod::Lbfgs => {
            let ls = o.lbfgs_settings(seed, dim);
            lbfgs(
                dim,
                &ls,
                &|theta: &[f64]| objective.evaluate_with_gradient(theta),
                &pool,
                progress,
            )
        }
    };
    drop(pool);
    let t_opt = start.elapsed().as_secs_f64();
    let starts = if choice.method == OptimizerMethod::Lbfgs {
        start_reports(&res)
    } else {
        Vec::new()
    };
    if !res.best_cost.is_finite() {
        return Err(Error::Runtime("every evaluation failed, including plain IK; this is a bug: please report it with the schedule".into()));
    }
    let rose = res
        .history
        .iter()
        .filter(|h| h.last().is_some_and(|&c| !(c < h[0])))
        .count();
    if choice.method == OptimizerMethod::Pi2 && 2 * rose > res.history.len() {
        warnings.push(format!(
            "{} ended above the initial cost in {rose} of {} repetitions (noise_variance = {}, weighting {:?}): with the paper weighting at this cost scale an update jumps to the best of {} perturbations even when all are worse (docs/METHOD.md 3.7); the plan uses the best Theta seen, but try optimizer.method \"auto\", a smaller optimizer.noise_variance (e.g. 1e-3 or 1e-4) or weighting \"pi-bb\"",
            choice.method.name(),
            res.history.len(),
            o.noise_variance,
            o.weighting,
            o.rollouts
        ));
    }
    if res.failed_rollouts > 0 {
        warnings.push(format!("{} of {} rollouts failed (tracking error above {} m or a non-finite cost) and got weight 0", res.failed_rollouts, res.evaluations, cfg.ik.tracking_tolerance));
    }

    // 5. The plan of the best Theta.
    let mut rec = TrajectoryRecorder::new(&objective.problem);
    let best = objective
        .problem
        .rollout(&res.best_theta, &mut ws.ik, &mut rec);
    let mut kin = chain.workspace();
    let fk_all = |q: &[f64], kin: &mut crate::robot::Workspace| -> Vec<Vector3<f64>> {
        q.chunks(d)
            .map(|row| {
                chain.fk_unchecked(row, kin);
                kin.position
            })
            .collect()
    };
    let x = fk_all(&rec.q, &mut kin);
    let x_ik = fk_all(&rec_ik.q, &mut kin);
    if rec.q.iter().any(|v| !v.is_finite()) {
        return Err(Error::Runtime("the optimized trajectory contains a non-finite value; this is a bug: please report it with the schedule".into()));
    }
    let limits = LimitViolations::of(&rec.q, d, chain.lower(), chain.upper());
    let limits_ik = LimitViolations::of(&rec_ik.q, d, chain.lower(), chain.upper());
    let total = start.elapsed().as_secs_f64();
    let cost_initial = res.history_initial();
    let e0 = objective.evaluate(&vec![0.0; objective.problem.n_params()], &mut ws);
    let e1 = objective.evaluate(&res.best_theta, &mut ws);
    Ok(PlanResult {
        urdf_text,
        t: times,
        activations: pi,
        tasks,
        x_ref,
        x_ref_cov,
        q: rec.q,
        x,
        q_ik: rec_ik.q,
        x_ik,
        cost_history: res.history,
        cost_initial,
        cost_final: res.best_cost,
        best_repetition: res.best_repetition,
        best_update: res.best_update,
        theta: res.best_theta,
        n_basis: cfg.optimizer.basis.count,
        tracking_error_max: best.tracking_error_max,
        tracking_error_max_ik: ik_summary.tracking_error_max,
        blend_jump_max,
        limits,
        limits_ik,
        optimizer_method: choice.method.name(),
        optimizer_requested: o.method.name(),
        optimizer_reason: choice.reason,
        starts,
        near_singular_steps: rec.near_singular_steps,
        near_singular_steps_ik: rec_ik.near_singular_steps,
        evaluations: res.rollouts,
        evaluations_total: res.evaluations,
        cost_history_evaluations: res.history_rollouts,
        kl_initial: (e0.kl, e0.penalty),
        kl_final: (e1.kl, e1.penalty),
        failed_rollouts: res.failed_rollouts,
        threads,
        seed,
        timings: Timings {
            load_s: t_load,
            model_s: t_model - t_load,
            optimize_s: t_opt - t_model,
            finish_s: total - t_opt,
            total_s: total,
        },
        warnings,
        schedule_json: serde_json::to_string(cfg).unwrap_or_default(),
        chain,
    })
}

/// One L-BFGS descent of a multi-start run (docs/METHOD.md 6.5), as `summary.json` reports it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StartReport {
    /// Start index: 0 is Theta = 0, the others seeded random points.
    pub start: usize,
    /// Cost at the start point.
    pub initial_cost: f64,
    /// Lowest cost the descent reached.
    pub final_cost: f64,
    /// Cost-with-gradient evaluations it spent (at most `optimizer.max_evaluations`).
    pub evaluations: usize,
    /// Accepted iterations.
    pub iterations: usize,
}

fn start_reports(res: &crate::optim::OptimResult) -> Vec<StartReport> {
    res.history
        .iter()
        .zip(&res.start_evaluations)
        .enumerate()
        .map(|(k, (h, &evaluations))| StartReport {
            start: k,
            initial_cost: h[0],
            final_cost: h.iter().copied().fold(f64::INFINITY, f64::min),
            evaluations,
            iterations: h.len() - 1,
        })
        .collect()
}

/// The optimizer a plan runs, resolved from `optimizer.method` (docs/METHOD.md 6.4).
struct MethodChoice {
    /// Never [`OptimizerMethod::Auto`].
    method: OptimizerMethod,
    /// Why this method (`summary.json`'s `optimizer_reason`).
    reason: String,
    /// Set when an explicitly requested method could not run and another ran instead.
    warning: Option<String>,
}

/// Resolves `auto`, and checks that `lbfgs` can run: its exact gradient needs a revolute chain,
/// `ik.damping` = 0 and `null_iso` (checked statically; a schedule asking for `lbfgs` without them
/// is an error) and a plain-IK rollout whose J J' keeps full rank (the rank-dropping eigen path
/// of a near-singular step has no gradient). Where the gradient is missing, `auto` and `lbfgs`
/// run CMA-ES at the same budget; `lbfgs` says so in a warning.
fn choose_method(
    cfg: &PlanConfig,
    objective: &Objective,
    plain_ik: &TrajectoryRecorder,
    times: &[f64],
) -> Result<MethodChoice> {
    let requested = cfg.optimizer.method;
    let fixed = |method: OptimizerMethod| MethodChoice {
        method,
        reason: format!("requested (optimizer.method = \"{}\")", method.name()),
        warning: None,
    };
    if !matches!(requested, OptimizerMethod::Auto | OptimizerMethod::Lbfgs) {
        return Ok(fixed(requested));
    }
    let fallback = OptimizerMethod::Cmaes;
    if let Err(e) = objective.gradient_supported() {
        if requested == OptimizerMethod::Lbfgs {
            return Err(match e {
                Error::Config { field, message, .. } => Error::Config {
                    path: cfg.source.clone(),
                    field,
                    message,
                },
                other => other,
            });
        }
        let why = match e {
            Error::Config { field, message, .. } => format!("{field}: {message}"),
            other => other.to_string(),
        };
        return Ok(MethodChoice {
            method: fallback,
            reason: format!(
                "auto: no exact gradient ({why}), so CMA-ES, the sampling method that adapts its own step size, at the same budget"
            ),
            warning: None,
        });
    }
    if let Some(&n) = plain_ik.near_singular_at.first() {
        let where_ = format!(
            "the plain-IK rollout passes a near-singular J J' at t = {:.2} s ({} steps with a dropped rank), where the exact gradient is not defined",
            times[n], plain_ik.near_singular_steps
        );
        return Ok(if requested == OptimizerMethod::Lbfgs {
            MethodChoice {
                method: fallback,
                reason: format!("lbfgs requested, but {where_}: CMA-ES at the same budget"),
                warning: Some(format!(
                    "optimizer.method \"lbfgs\" cannot run: {where_}; CMA-ES ran instead at the same budget (set optimizer.method to \"auto\" to choose this without a warning, or add ik.damping > 0 and pick a sampling method)"
                )),
            }
        } else {
            MethodChoice {
                method: fallback,
                reason: format!(
                    "auto: {where_}, so CMA-ES, the sampling method that adapts its own step size, at the same budget"
                ),
                warning: None,
            }
        });
    }
    Ok(MethodChoice {
        method: OptimizerMethod::Lbfgs,
        reason: if requested == OptimizerMethod::Auto {
            "auto: L-BFGS on the exact gradient (revolute chain, ik.damping = 0, null_iso regularization, and plain IK keeps J J' at full rank)".into()
        } else {
            fixed(OptimizerMethod::Lbfgs).reason
        },
        warning: None,
    })
}

/// docs/METHOD.md 3.4: q_0 = sum_k pi_k(t_0) mu_k^J(t_0), refined by at most 50 closed-loop steps until
/// |FK(q) - mu_bar_0| < 1e-6; or the user's `ik.initial` (every active joint, used as given).
fn initial_posture(
    cfg: &PlanConfig,
    chain: &Chain,
    tasks: &[TaskReference],
    pi: &DMatrix<f64>,
    target: &Vector3<f64>,
    warnings: &mut Vec<String>,
) -> Result<Vec<f64>> {
    let d = chain.dof();
    let names = chain.joint_names();
    if let Some(init) = &cfg.ik.initial {
        for name in init.keys() {
            if !names.contains(name) {
                return Err(Error::Config {
                    path: cfg.source.clone(),
                    field: format!("ik.initial.{name}"),
                    message: format!(
                        "not an active joint; the active joints are: {}",
                        names.join(", ")
                    ),
                });
            }
        }
        return names
            .iter()
            .map(|n| {
                init.get(n).copied().ok_or_else(|| Error::Config {
                    path: cfg.source.clone(),
                    field: "ik.initial".into(),
                    message: format!(
                        "gives no value for joint '{n}'; give every active joint or null"
                    ),
                })
            })
            .collect();
    }
    let mut q = vec![0.0; d];
    for (k, t) in tasks.iter().enumerate() {
        for j in 0..d {
            q[j] += pi[(0, k)] * t.q_mean[0][j];
        }
    }
    let mut ws = chain.workspace();
    let mut converged = false;
    for _ in 0..=50 {
        chain.fk_jacobian_unchecked(&q, &mut ws);
        let r = target - ws.position;
        if r.norm() < 1e-6 {
            converged = true;
            break;
        }
        let j = &ws.jacobian;
        let a = j * j.transpose();
        let det = a.determinant();
        if det > 1e-18 {
            let step = j.transpose() * (inverse_sym3(&a, det) * r);
            for i in 0..d {
                q[i] += step[i];
            }
        } else {
            // Near a singularity (or on a chain whose tip cannot leave a plane) step with the
            // rank-dropping pseudo-inverse the rollout uses.
            let flat: Vec<f64> = (0..d)
                .flat_map(|i| [j[(0, i)], j[(1, i)], j[(2, i)]])
                .collect();
            let g = StepGeometry::from_jacobian(&flat, 0.0);
            if g.rank == 0 {
                break;
            }
            for i in 0..d {
                q[i] += (0..3).map(|k| g.jp0[3 * i + k] * r[k]).sum::<f64>();
            }
        }
    }
    if !converged {
        chain.fk_unchecked(&q, &mut ws);
        warnings.push(format!(
            "the initial posture reaches {:.2} mm from the blended start after 50 refinement steps; closed-loop IK corrects it in the first steps",
            (target - ws.position).norm() * 1e3
        ));
    }
    if cfg.ik.mode == IkMode::OpenLoop && !converged {
        warnings.push("open-loop IK keeps the initial offset for the whole motion".into());
    }
    Ok(q)
}
