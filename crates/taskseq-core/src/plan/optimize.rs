//! The optimization and the plan it returns (docs/METHOD.md 3.7, 6): check that plain IK tracks,
//! resolve the method, run it on the rollout pool, and build the [`PlanResult`] of the best Theta.

use nalgebra::{UnitQuaternion, Vector3};

use crate::error::{Error, NumericalKind, Result};
use crate::math::so3;
use crate::motion::MotionLimits;
use crate::optim::cmaes::cmaes;
use crate::optim::lbfgs::lbfgs;
use crate::optim::pi2_cma::pi2_cma;
use crate::optim::{OptimResult, Progress, RolloutPool, pi2};
use crate::plan::schedule::{OptimizerMethod, PlanConfig};
use crate::plan::{
    CancelToken, LimitViolations, OptimizerReport, PlanOptions, PlanResult, Prepared, StartReport,
    Timings, Trajectory, Via, ViaReport,
};
use crate::rollout::bounds::JointBounds;
use crate::rollout::ik::{RolloutSummary, TrajectoryRecorder};
use crate::rollout::objective::{Evaluation, Objective};

/// Optimizes Theta on the prepared objective and builds the [`PlanResult`].
pub fn optimize(
    prep: Prepared,
    options: &PlanOptions,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<PlanResult> {
    let mut prep = prep;
    let mut warnings = std::mem::take(&mut prep.warnings);
    let (cfg, objective, times) = (&prep.config, &prep.objective, &prep.reference.t);

    // 3. Plain IK must track, or nothing can.
    let (rec_ik, ik_summary) = plain_ik(cfg, objective, times)?;

    // 4. The optimizer on the rollout pool.
    let seed = options.seed.unwrap_or(cfg.optimizer.seed);
    let (choice, res, threads) = search(
        cfg,
        objective,
        (&rec_ik, &ik_summary),
        times,
        (options.threads, seed, &options.cancel),
        progress,
        &mut warnings,
    )?;
    let searched = Searched {
        choice,
        res,
        threads,
        seed,
        plain: (rec_ik, ik_summary),
    };
    assemble(prep, searched, warnings)
}

/// What the optimization found, with what [`assemble`] reports of it.
pub(super) struct Searched {
    /// The method that ran and why.
    pub choice: MethodChoice,
    /// Its result.
    pub res: OptimResult,
    /// Threads that evaluated the rollouts.
    pub threads: usize,
    /// The seed of its noise.
    pub seed: u64,
    /// Plain IK's rollout (Theta = 0) and its summary.
    pub plain: (TrajectoryRecorder, RolloutSummary),
}

/// Builds the [`PlanResult`] of a finished optimization: the plan of the best Theta next to
/// plain IK's, the via-point reports, the optimizer's report, the timings.
pub(super) fn assemble(
    prep: Prepared,
    searched: Searched,
    warnings: Vec<String>,
) -> Result<PlanResult> {
    let Searched {
        choice,
        res,
        threads,
        seed,
        plain: (rec_ik, ik_summary),
    } = searched;
    let (cfg, objective, times, start) =
        (&prep.config, &prep.objective, &prep.reference.t, prep.start);
    let t_opt = start.elapsed().as_secs_f64();
    let starts = if choice.method == OptimizerMethod::Lbfgs {
        start_reports(&res)
    } else {
        Vec::new()
    };

    // 5. The plan of the best Theta, next to plain IK's.
    let pose = prep.reference.pose.is_some();
    let (optimized, plain_ik) = finish(
        objective,
        &prep.chain,
        &prep.bounds,
        &res,
        (rec_ik, &ik_summary),
        pose,
    )?;
    let timings = Timings::from_marks(
        prep.t_load,
        prep.t_model,
        t_opt,
        start.elapsed().as_secs_f64(),
    );
    let via = via_reports(&prep.vias, times, &optimized, &plain_ik);
    let optimizer = OptimizerReport {
        method: choice.method.name().into(),
        requested: cfg.optimizer.method.name().into(),
        reason: choice.reason,
        starts,
        cost_history: res.history,
        cost_history_evaluations: res.history_rollouts,
        best_repetition: res.best_repetition,
        best_update: res.best_update,
        theta: res.best_theta,
        n_basis: cfg.optimizer.basis.count,
        eigenvalues_clipped: res.clipped_eigenvalues,
        evaluations: res.rollouts,
        evaluations_total: res.evaluations,
        failed_rollouts: res.failed_rollouts,
        threads,
        seed,
    };
    Ok(PlanResult {
        urdf_text: prep.urdf_text,
        reference: prep.reference,
        optimized,
        plain_ik,
        optimizer,
        via,
        timings,
        warnings,
        schedule_json: serde_json::to_string(&**cfg).unwrap_or_default(),
        limits: MotionLimits {
            names: prep.chain.joint_names().to_vec(),
            lower: prep.bounds.lower.clone(),
            upper: prep.bounds.upper.clone(),
            velocity: prep.bounds.velocity.clone(),
            acceleration: prep.bounds.acceleration.clone(),
            jerk: prep.jerk_limits.clone(),
        },
        chain: prep.chain,
    })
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
#[derive(Debug, Clone)]
pub(super) struct MethodChoice {
    /// Never [`OptimizerMethod::Auto`].
    pub method: OptimizerMethod,
    /// Why this method (`summary.json`'s `optimizer_reason`).
    pub reason: String,
    /// Set when an explicitly requested method could not run and another ran instead.
    pub warning: Option<String>,
}

/// Chooses the method, runs it, and checks and comments on its result (warnings go to `warnings`).
#[allow(clippy::too_many_arguments)]
fn search(
    cfg: &PlanConfig,
    objective: &Objective,
    rec_ik: (&TrajectoryRecorder, &RolloutSummary),
    times: &[f64],
    (threads, seed, cancel): (usize, u64, &CancelToken),
    progress: &(dyn Fn(Progress) + Sync),
    warnings: &mut Vec<String>,
) -> Result<(MethodChoice, OptimResult, usize)> {
    let choice = choose_method(cfg, objective, rec_ik, times)?;
    warnings.extend(choice.warning.iter().cloned());
    let (res, threads) = run_method(
        cfg,
        objective,
        choice.method,
        (threads, seed, cancel),
        progress,
    )?;
    // A cancelled run's evaluations returned +inf so that every optimizer stopped at once.
    cancel.check()?;
    if !res.best_cost.is_finite() {
        return Err(Error::Runtime("every evaluation failed, including plain IK; this is a bug: please report it with the schedule".into()));
    }
    warnings.extend(optimizer_warnings(cfg, choice.method, &res));
    Ok((choice, res, threads))
}

/// Rolls the best Theta out and returns its trajectory and plain IK's (`ik`, its recorder and
/// rollout summary): hand paths, orientations of pose plans, costs and their parts, limit
/// checks. Plain IK's cost is the optimizer's J(Theta = 0), the optimized one its best cost.
fn finish(
    objective: &Objective,
    chain: &crate::robot::Chain,
    bounds: &JointBounds,
    res: &OptimResult,
    ik: (TrajectoryRecorder, &RolloutSummary),
    pose: bool,
) -> Result<(Trajectory, Trajectory)> {
    let mut ws = objective.workspace();
    let mut rec = TrajectoryRecorder::new(&objective.problem);
    let best = objective
        .problem
        .rollout(&res.best_theta, &mut ws.ik, &mut rec);
    if let Some(i) = rec.q.iter().position(|v| !v.is_finite()) {
        let step = i / chain.dof().max(1);
        return Err(Error::Numerical {
            kind: NumericalKind::NonFiniteTrajectory,
            index: step,
            message: format!(
                "the optimized trajectory is not finite at grid step {step}; this is a bug: please report it with the schedule"
            ),
        });
    }
    let e0 = objective.evaluate(&vec![0.0; objective.problem.n_params()], &mut ws);
    let e1 = objective.evaluate(&res.best_theta, &mut ws);
    let optimized = trajectory(chain, bounds, rec, &best, &e1, res.best_cost, pose);
    let plain = trajectory(chain, bounds, ik.0, ik.1, &e0, res.history_initial(), pose);
    Ok((optimized, plain))
}

/// A rolled-out trajectory with what the plan reports of it.
fn trajectory(
    chain: &crate::robot::Chain,
    bounds: &JointBounds,
    rec: TrajectoryRecorder,
    summary: &RolloutSummary,
    evaluation: &Evaluation,
    cost: f64,
    pose: bool,
) -> Trajectory {
    let d = chain.dof();
    Trajectory {
        x: hand_path(chain, &rec.q),
        orientation: pose.then(|| hand_orientations(chain, &rec.q)),
        limits: LimitViolations::of(&rec.q, d, chain.lower(), chain.upper()),
        velocity_limits: LimitViolations::of_rates(&rec.q, d, &bounds.velocity, bounds.dt, 1),
        acceleration_limits: LimitViolations::of_rates(
            &rec.q,
            d,
            &bounds.acceleration,
            bounds.dt,
            2,
        ),
        saturated_steps: summary.saturated_steps,
        task_scaled_steps: summary.task_scaled_steps,
        task_scale_min: summary.task_scale_min,
        tracking_error_max: summary.tracking_error_max,
        orientation_error_max: pose.then_some(summary.orientation_error_max),
        cost,
        kl: evaluation.kl,
        limit_penalty: evaluation.penalty,
        near_singular_steps: rec.near_singular_steps,
        null_quadratic_clamped_steps: evaluation.clamped_steps,
        q: rec.q,
    }
}

/// Resolves `auto`, and checks that `lbfgs` can run: its exact gradient needs a revolute chain,
/// `ik.damping` = 0 and `null_iso` (checked statically; a schedule asking for `lbfgs` without them
/// is an error) and a plain-IK rollout whose J J' keeps full rank (the rank-dropping eigen path
/// of a near-singular step has no gradient). Where the gradient is missing, `auto` and `lbfgs`
/// run CMA-ES at the same budget; `lbfgs` says so in a warning.
fn choose_method(
    cfg: &PlanConfig,
    objective: &Objective,
    (plain_ik, plain_summary): (&TrajectoryRecorder, &RolloutSummary),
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
    let obstacle = if let Some(&n) = plain_ik.near_singular_at.first() {
        Some(format!(
            "the plain-IK rollout passes a near-singular J J' at t = {:.2} s ({} steps with a dropped rank), where the exact gradient is not defined",
            times[n], plain_ik.near_singular_steps
        ))
    } else if plain_summary.task_scaled_steps > 0 {
        Some(format!(
            "the plain-IK rollout scales its task down in {} steps (to {:.3}) to hold the joint limits (ik.joint_limits = \"hard\"), where the exact gradient is not defined",
            plain_summary.task_scaled_steps, plain_summary.task_scale_min
        ))
    } else {
        None
    };
    if let Some(where_) = obstacle {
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

/// Rolls plain IK (Theta = 0) out; an error says when and by how much it fails to track.
pub(super) fn plain_ik(
    cfg: &PlanConfig,
    objective: &Objective,
    times: &[f64],
) -> Result<(TrajectoryRecorder, RolloutSummary)> {
    let mut ws = objective.workspace();
    let zero = vec![0.0; objective.problem.n_params()];
    let mut rec_ik = TrajectoryRecorder::new(&objective.problem);
    let ik_summary = objective.problem.rollout(&zero, &mut ws.ik, &mut rec_ik);
    if !ik_summary.completed
        || !(ik_summary.tracking_error_max <= cfg.ik.tracking_tolerance)
        || !(ik_summary.orientation_error_max <= cfg.ik.orientation_tolerance)
    {
        let (n_worst, e_worst) = rec_ik
            .tracking
            .iter()
            .enumerate()
            .fold((0, 0.0), |a, (n, &e)| if e > a.1 { (n, e) } else { a });
        // Under hard limits the usual cause is a reference faster than the limits allow.
        let scaled = if ik_summary.task_scaled_steps > 0 {
            format!(
                "; the joint limits (ik.joint_limits = \"hard\") scaled the task down in {} steps (to {:.3}): the reference moves faster than robot.velocity_limits / acceleration_limits (or the URDF's velocity limits) allow, or into a position limit; lengthen time.duration, raise those limits, or set ik.joint_limits = \"avoid\" to plan without them",
                ik_summary.task_scaled_steps, ik_summary.task_scale_min
            )
        } else {
            String::new()
        };
        if e_worst > cfg.ik.tracking_tolerance || rec_ik.orientation_tracking.is_empty() {
            return Err(Error::Runtime(format!(
                "plain IK (Theta = 0) cannot follow the blended Cartesian path: tracking error {:.4} m at t = {:.2} s exceeds ik.tracking_tolerance = {} m; check that the demonstrations are reachable by this chain, use closed-loop IK, or raise the tolerance{scaled}",
                e_worst, times[n_worst], cfg.ik.tracking_tolerance
            )));
        }
        let (n_worst, a_worst) = rec_ik
            .orientation_tracking
            .iter()
            .enumerate()
            .fold((0, 0.0), |a, (n, &e)| if e > a.1 { (n, e) } else { a });
        return Err(Error::Runtime(format!(
            "plain IK (Theta = 0) cannot follow the blended pose: the hand orientation is {:.2} degrees from its reference at t = {:.2} s, more than ik.orientation_tolerance = {} rad ({:.2} degrees); check that the demonstrated orientations are reachable by this chain, use closed-loop IK, or raise the tolerance{scaled}",
            a_worst.to_degrees(),
            times[n_worst],
            cfg.ik.orientation_tolerance,
            cfg.ik.orientation_tolerance.to_degrees()
        )));
    }
    Ok((rec_ik, ik_summary))
}

/// Runs `method` on a rollout pool of `threads` workers; returns its result and the thread count.
fn run_method(
    cfg: &PlanConfig,
    objective: &Objective,
    method: OptimizerMethod,
    (threads, seed, cancel): (usize, u64, &CancelToken),
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<(OptimResult, usize)> {
    let o = &cfg.optimizer;
    let settings = o.pi2_settings(seed);
    let black_box = o.black_box_settings(seed);
    // Once cancelled, every evaluation fails at once (+inf): the sampling methods skip their
    // remaining updates and L-BFGS stops, within one batch or one gradient evaluation.
    let pool = RolloutPool::new(
        threads,
        || objective.workspace(),
        |theta: &[f64], ws: &mut crate::rollout::objective::RolloutWorkspace| {
            if cancel.is_cancelled() {
                return f64::INFINITY;
            }
            objective.evaluate(theta, ws).cost
        },
    )?
    .with_stop(cancel.flag());
    let threads = pool.threads();
    let dim = objective.problem.n_params();
    let res = pool.install(|| match method {
        OptimizerMethod::Pi2 => pi2(dim, &settings, &pool, progress),
        OptimizerMethod::Pi2Cma => pi2_cma(dim, &black_box, &pool, progress),
        OptimizerMethod::Cmaes => cmaes(dim, &black_box, &pool, progress),
        OptimizerMethod::Auto => unreachable!("choose_method resolves auto"),
        OptimizerMethod::Lbfgs => {
            let ls = o.lbfgs_settings(seed, dim);
            lbfgs(
                dim,
                &ls,
                &|theta: &[f64]| {
                    if cancel.is_cancelled() {
                        return (f64::INFINITY, vec![0.0; theta.len()]);
                    }
                    objective.evaluate_with_gradient(theta)
                },
                &pool,
                progress,
            )
        }
    });
    Ok((res, threads))
}

/// Warnings about how the optimization went: paper-mode PI² rising, failed rollouts.
pub(super) fn optimizer_warnings(
    cfg: &PlanConfig,
    method: OptimizerMethod,
    res: &OptimResult,
) -> Vec<String> {
    let o = &cfg.optimizer;
    let mut warnings = Vec::new();
    let rose = res
        .history
        .iter()
        .filter(|h| h.last().is_some_and(|&c| !(c < h[0])))
        .count();
    if method == OptimizerMethod::Pi2 && 2 * rose > res.history.len() {
        warnings.push(format!(
            "{} ended above the initial cost in {rose} of {} repetitions (noise_variance = {}, weighting {:?}): with the paper weighting at this cost scale an update jumps to the best of {} perturbations even when all are worse (docs/METHOD.md 3.7); the plan uses the best Theta seen, but try optimizer.method \"auto\", a smaller optimizer.noise_variance (e.g. 1e-3 or 1e-4) or weighting \"pi-bb\"",
            method.name(),
            res.history.len(),
            o.noise_variance,
            o.weighting,
            o.rollouts
        ));
    }
    if res.failed_rollouts > 0 {
        warnings.push(format!("{} of {} rollouts failed (tracking error above {} m or a non-finite cost) and got weight 0", res.failed_rollouts, res.evaluations, cfg.ik.tracking_tolerance));
    }
    warnings
}

/// How close q* and plain IK pass each via-point, at the grid point nearest its time.
fn via_reports(
    vias: &[Via],
    times: &[f64],
    optimized: &Trajectory,
    plain_ik: &Trajectory,
) -> Vec<ViaReport> {
    vias.iter()
        .map(|v| {
            let n = times
                .iter()
                .enumerate()
                .min_by(|a, b| (a.1 - v.t).abs().total_cmp(&(b.1 - v.t).abs()))
                .map_or(0, |(n, _)| n);
            ViaReport {
                task: v.task.clone(),
                t: v.t,
                std_m: v.std,
                position: [v.position[0], v.position[1], v.position[2]],
                distance_m: (optimized.x[n] - v.position).norm(),
                distance_ik_m: (plain_ik.x[n] - v.position).norm(),
                angle_rad: v
                    .orientation
                    .zip(optimized.orientation.as_ref())
                    .map(|(o, achieved)| so3::angle_between(&achieved[n], &o)),
            }
        })
        .collect()
}

/// The tip orientation FK(q_n) per row of q (canonical, `qw >= 0`).
fn hand_orientations(chain: &crate::robot::Chain, q: &[f64]) -> Vec<UnitQuaternion<f64>> {
    let mut kin = chain.workspace();
    q.chunks(chain.dof())
        .map(|row| {
            chain.fk_unchecked(row, &mut kin);
            so3::from_rotation_matrix(&kin.rotation)
        })
        .collect()
}

/// FK(q_n) of every row of a trajectory (N x d, row-major).
fn hand_path(chain: &crate::robot::Chain, q: &[f64]) -> Vec<Vector3<f64>> {
    let mut kin = chain.workspace();
    q.chunks(chain.dof())
        .map(|row| {
            chain.fk_unchecked(row, &mut kin);
            kin.position
        })
        .collect()
}
