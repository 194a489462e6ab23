//! What a plan produces: [`PlanResult`] with every trajectory, reference and report, and its
//! stable [`Summary`] (`summary.json`).

use nalgebra::{DMatrix, DVector, Matrix3, Matrix6, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::mixture::gmm::Gmm;
use crate::mixture::gmm::tp::TpGmm;
use crate::mixture::pose::PoseGmm;
use crate::mixture::pose::tp::TpPoseGmm;
use crate::robot::Chain;
use crate::sequence::demos::Demonstration;

/// A task's fitted models and its references on the grid.
#[derive(Debug, Clone, Serialize, Deserialize)]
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
    /// GMM on [t, x, y, z] (for a pose task, the exact marginal of its pose GMM).
    pub cartesian_gmm: Gmm,
    /// A pose task's model and orientation references; None for position tasks.
    pub pose: Option<TaskPose>,
    /// GMM on [t, q].
    pub joint_gmm: Gmm,
    /// A position task with frames (`tasks[].frames`): its task-parameterized model, whose
    /// reproduction for the plan's frame poses is `cartesian_gmm`; None otherwise (a pose task's
    /// is in `pose`).
    pub task_parameterized: Option<TpGmm>,
    /// Cartesian GMR mean per grid point.
    pub x_mean: Vec<Vector3<f64>>,
    /// Cartesian GMR covariance per grid point.
    pub x_cov: Vec<Matrix3<f64>>,
    /// Joint GMR mean per grid point.
    pub q_mean: Vec<DVector<f64>>,
    /// Joint GMR covariance per grid point.
    pub q_cov: Vec<DMatrix<f64>>,
}

impl TaskReference {
    /// A pose task's mean orientation and 6 x 6 covariance at grid point n; None for position tasks.
    pub fn pose_at(&self, n: usize) -> Option<(&UnitQuaternion<f64>, &Matrix6<f64>)> {
        self.pose
            .as_ref()
            .map(|p| (&p.orientation[n], &p.covariance[n]))
    }
}

/// A via-point of the plan (`tasks[].via` with its defaults filled in, docs/METHOD.md 8).
#[derive(Debug, Clone, PartialEq)]
pub struct Via {
    /// The task that lists it.
    pub task: String,
    /// Plan time t_v, seconds.
    pub t: f64,
    /// Hand position, base frame.
    pub position: Vector3<f64>,
    /// Hand orientation (pose plans), or None to constrain the position only.
    pub orientation: Option<UnitQuaternion<f64>>,
    /// Position standard deviation, metres.
    pub std: f64,
    /// Orientation standard deviation, radians (used when `orientation` is given).
    pub orientation_std: f64,
    /// Width of the activation bump, seconds.
    pub width: f64,
}

impl Via {
    /// The bump `pi_v(t) = exp(-(t - t_v)² / (2 width²))`, exactly 0 beyond 8 widths (where it is
    /// below 1.3e-14).
    pub fn activation(&self, t: f64) -> f64 {
        let u = (t - self.t) / self.width;
        if u.abs() > 8.0 {
            0.0
        } else {
            (-0.5 * u * u).exp()
        }
    }
}

/// How close a plan passes a via-point (`summary.json`'s `via_points`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ViaReport {
    /// The task that lists it.
    pub task: String,
    /// Its time, seconds.
    pub t: f64,
    /// Its position standard deviation, metres.
    pub std_m: f64,
    /// Distance of FK(q*) from its position at the grid point nearest t, metres.
    pub distance_m: f64,
    /// Same for plain IK.
    pub distance_ik_m: f64,
    /// Pose plans with an orientation: angle of q*'s tip orientation from it, radians.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub angle_rad: Option<f64>,
}

/// A pose task's model on R × R³ × S³ and its regression on the grid (docs/METHOD.md 7.2-7.3).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TaskPose {
    /// GMM on [t, x, y, z, orientation] (for a task with frames: the task-parameterized model's
    /// reproduction for the plan's frame poses).
    pub gmm: PoseGmm,
    /// A task with frames: its task-parameterized pose model; None otherwise.
    pub task_parameterized: Option<TpPoseGmm>,
    /// Mean orientation per grid point.
    pub orientation: Vec<UnitQuaternion<f64>>,
    /// 6 x 6 covariance per grid point on `[position; rotation vector]`, in the tangent space at
    /// the mean pose.
    pub covariance: Vec<Matrix6<f64>>,
}

/// The blended pose reference of a pose plan (docs/METHOD.md 7.4).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BlendedPose {
    /// Blended orientation per grid point (`qw >= 0`).
    pub orientation: Vec<UnitQuaternion<f64>>,
    /// Blended 6 x 6 covariance per grid point on `[position; rotation vector]`, in the tangent
    /// space at the blended pose (its position block is the plan's `x_ref_cov`).
    pub covariance: Vec<Matrix6<f64>>,
    /// Largest rotation of the blended orientation in one grid step (rad) and when it happens.
    pub jump_max: (f64, f64),
}

/// The orientation part of a pose plan.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PosePlan {
    /// The blended pose reference.
    pub reference: BlendedPose,
    /// Tip orientation FK(q*) per grid point (`qw >= 0`).
    pub achieved: Vec<UnitQuaternion<f64>>,
    /// Tip orientation of plain IK per grid point (`qw >= 0`).
    pub achieved_ik: Vec<UnitQuaternion<f64>>,
    /// max_n of the angle between FK(q*_n) and the reference, radians.
    pub error_max: f64,
    /// Same for plain IK.
    pub error_max_ik: f64,
}

/// Joint-limit violations of a trajectory.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct LimitViolations {
    /// Number of (grid point, joint) pairs outside the limits.
    pub count: usize,
    /// Largest excess beyond a limit (rad or m); 0 when there is none.
    pub worst_excess: f64,
}

impl LimitViolations {
    pub(crate) fn of(q: &[f64], d: usize, lower: &[f64], upper: &[f64]) -> Self {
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
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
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

impl Timings {
    /// The phases from the elapsed times at which loading, modelling and optimizing ended and
    /// the total.
    pub(crate) fn from_marks(load: f64, model: f64, optimize: f64, total: f64) -> Timings {
        Timings {
            load_s: load,
            model_s: model - load,
            optimize_s: optimize - model,
            finish_s: total - optimize,
            total_s: total,
        }
    }
}

/// Everything a plan produces.
#[derive(Debug, Clone, Serialize, Deserialize)]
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
    /// The orientation part of a pose plan; None for position plans.
    pub pose: Option<PosePlan>,
    /// How close q* and plain IK pass each via-point (empty without via-points).
    pub via: Vec<ViaReport>,
    /// Joint-limit violations of q*.
    pub limits: LimitViolations,
    /// Joint-limit violations of plain IK.
    pub limits_ik: LimitViolations,
    /// The optimizer used (`pi2`, `pi2-cma`, `cmaes`, `lbfgs`; never `auto`).
    pub optimizer_method: String,
    /// `optimizer.method` as the schedule gives it (`auto` by default).
    pub optimizer_requested: String,
    /// Why `optimizer_method` ran (what `auto` found, or "requested").
    pub optimizer_reason: String,
    /// Per L-BFGS start (empty for the other methods).
    pub starts: Vec<StartReport>,
    /// Steps of q* whose J J' was near-singular, so the IK dropped its rank (eigen path).
    pub near_singular_steps: usize,
    /// Same for plain IK.
    pub near_singular_steps_ik: usize,
    /// Steps of q* whose null-space quadratic cost term was negative by rounding and clamped to 0.
    pub null_quadratic_clamped_steps: usize,
    /// Same for plain IK.
    pub null_quadratic_clamped_steps_ik: usize,
    /// Covariance eigenvalues the optimizer clipped (CMA-ES's floor, PI^BB-CMA's band).
    pub eigenvalues_clipped: usize,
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
    /// `position` or `pose`: what the hand tracks.
    pub space: String,
    /// max tracking error of q*, metres.
    pub tracking_error_max_m: f64,
    /// Pose plans: max angle between the tip orientation of q* and its reference, radians.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub orientation_error_max_rad: Option<f64>,
    /// Pose plans: same for plain IK.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub orientation_error_max_ik_rad: Option<f64>,
    /// Pose plans: largest rotation of the blended orientation in one grid step, radians.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub orientation_jump_max_rad: Option<f64>,
    /// Pose plans: time of that rotation, seconds.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub orientation_jump_max_t: Option<f64>,
    /// max tracking error of plain IK, metres.
    pub tracking_error_max_ik_m: f64,
    /// Largest per-step jump of the blended mean, metres.
    pub blend_jump_max_m: f64,
    /// Per via-point (`tasks[].via`): how close q* and plain IK pass it; absent without.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub via_points: Vec<ViaReport>,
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
    /// Steps of q* whose null-space quadratic cost term was negative by rounding and clamped to 0.
    pub null_quadratic_clamped_steps: usize,
    /// Same for plain IK.
    pub null_quadratic_clamped_steps_ik: usize,
    /// Covariance eigenvalues the optimizer clipped (CMA-ES's floor, PI^BB-CMA's band).
    pub eigenvalues_clipped: usize,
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
    /// A pose plan's blended orientation and 6 x 6 covariance at grid point n; None for position
    /// plans.
    pub fn blended_pose(&self, n: usize) -> Option<(&UnitQuaternion<f64>, &Matrix6<f64>)> {
        self.pose
            .as_ref()
            .map(|p| (&p.reference.orientation[n], &p.reference.covariance[n]))
    }
    /// Row n of q*.
    ///
    /// # Panics
    ///
    /// When `n` is not below [`PlanResult::n_steps`].
    pub fn q_row(&self, n: usize) -> &[f64] {
        &self.q[n * self.dof()..(n + 1) * self.dof()]
    }

    /// The stable summary.
    pub fn summary(&self) -> Summary {
        Summary {
            cost_initial: self.cost_initial,
            cost_final: self.cost_final,
            cost_history: self.cost_history.clone(),
            space: if self.pose.is_some() {
                "pose"
            } else {
                "position"
            }
            .into(),
            tracking_error_max_m: self.tracking_error_max,
            orientation_error_max_rad: self.pose.as_ref().map(|p| p.error_max),
            orientation_error_max_ik_rad: self.pose.as_ref().map(|p| p.error_max_ik),
            orientation_jump_max_rad: self.pose.as_ref().map(|p| p.reference.jump_max.0),
            orientation_jump_max_t: self.pose.as_ref().map(|p| p.reference.jump_max.1),
            tracking_error_max_ik_m: self.tracking_error_max_ik,
            blend_jump_max_m: self.blend_jump_max.0,
            via_points: self.via.clone(),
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
            optimizer_method: self.optimizer_method.clone(),
            optimizer_requested: self.optimizer_requested.clone(),
            optimizer_reason: self.optimizer_reason.clone(),
            starts: self.starts.clone(),
            near_singular_steps: self.near_singular_steps,
            near_singular_steps_ik: self.near_singular_steps_ik,
            null_quadratic_clamped_steps: self.null_quadratic_clamped_steps,
            null_quadratic_clamped_steps_ik: self.null_quadratic_clamped_steps_ik,
            eigenvalues_clipped: self.eigenvalues_clipped,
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

/// One L-BFGS descent of a multi-start run (docs/METHOD.md 6.5), as `summary.json` reports it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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
