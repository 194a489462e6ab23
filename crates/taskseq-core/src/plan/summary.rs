//! The one place a [`PlanResult`] becomes the flat, stable `summary.json` contract
//! ([`Summary`]; `PlanResult.summary()` in Python): every field keeps its name and meaning.

use serde::Serialize;

use crate::plan::{PlanResult, StartReport, Timings, ViaReport};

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
    /// (grid point, joint) pairs of q* whose velocity `(q_{n+1} - q_n) / dt` exceeds its limit
    /// (`robot.velocity_limits`, or the URDF's) by more than 1e-9.
    pub velocity_limit_violations: usize,
    /// Largest excess of a velocity of q* beyond its limit, however small (rad/s or m/s).
    pub velocity_limit_worst_excess: f64,
    /// Same count for plain IK.
    pub velocity_limit_violations_ik: usize,
    /// Same worst excess for plain IK.
    pub velocity_limit_worst_excess_ik: f64,
    /// (grid point, joint) pairs of q* whose acceleration `(q_{n+1} - 2 q_n + q_{n-1}) / dt²`
    /// exceeds its limit (`robot.acceleration_limits`; none by default) by more than 1e-9.
    pub acceleration_limit_violations: usize,
    /// Largest excess of an acceleration of q* beyond its limit (rad/s² or m/s²).
    pub acceleration_limit_worst_excess: f64,
    /// Same count for plain IK.
    pub acceleration_limit_violations_ik: usize,
    /// Same worst excess for plain IK.
    pub acceleration_limit_worst_excess_ik: f64,
    /// `ik.joint_limits = "hard"`: steps of q* that ended with a joint on a bound of its box
    /// (0 otherwise).
    pub saturated_steps: usize,
    /// Same for plain IK.
    pub saturated_steps_ik: usize,
    /// `ik.joint_limits = "hard"`: steps of q* whose task motion the box scaled down.
    pub task_scaled_steps: usize,
    /// Same for plain IK.
    pub task_scaled_steps_ik: usize,
    /// The smallest task scale of q* (1 when no step was scaled).
    pub task_scale_min: f64,
    /// Same for plain IK.
    pub task_scale_min_ik: f64,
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
    /// The stable summary.
    pub fn summary(&self) -> Summary {
        let (opt, ik, o) = (&self.optimized, &self.plain_ik, &self.optimizer);
        let pose = self.reference.pose.as_ref();
        let t = &self.reference.t;
        Summary {
            cost_initial: ik.cost,
            cost_final: opt.cost,
            cost_history: o.cost_history.clone(),
            space: if pose.is_some() { "pose" } else { "position" }.into(),
            tracking_error_max_m: opt.tracking_error_max,
            orientation_error_max_rad: opt.orientation_error_max,
            orientation_error_max_ik_rad: ik.orientation_error_max,
            orientation_jump_max_rad: pose.map(|p| p.jump_max.size),
            orientation_jump_max_t: pose.map(|p| p.jump_max.t),
            tracking_error_max_ik_m: ik.tracking_error_max,
            blend_jump_max_m: self.reference.jump_max.size,
            via_points: self.via.clone(),
            blend_jump_max_t: self.reference.jump_max.t,
            joint_limit_violations: opt.limits.count,
            joint_limit_worst_excess: opt.limits.worst_excess,
            joint_limit_violations_ik: ik.limits.count,
            joint_limit_worst_excess_ik: ik.limits.worst_excess,
            velocity_limit_violations: opt.velocity_limits.count,
            velocity_limit_worst_excess: opt.velocity_limits.worst_excess,
            velocity_limit_violations_ik: ik.velocity_limits.count,
            velocity_limit_worst_excess_ik: ik.velocity_limits.worst_excess,
            acceleration_limit_violations: opt.acceleration_limits.count,
            acceleration_limit_worst_excess: opt.acceleration_limits.worst_excess,
            acceleration_limit_violations_ik: ik.acceleration_limits.count,
            acceleration_limit_worst_excess_ik: ik.acceleration_limits.worst_excess,
            saturated_steps: opt.saturated_steps,
            saturated_steps_ik: ik.saturated_steps,
            task_scaled_steps: opt.task_scaled_steps,
            task_scaled_steps_ik: ik.task_scaled_steps,
            task_scale_min: opt.task_scale_min,
            task_scale_min_ik: ik.task_scale_min,
            dof: self.dof(),
            joint_names: self.chain.joint_names().to_vec(),
            tasks: self
                .reference
                .tasks
                .iter()
                .map(|t| t.name.clone())
                .collect(),
            n_steps: self.n_steps(),
            dt: if t.len() > 1 { t[1] - t[0] } else { 0.0 },
            threads: o.threads,
            seed: o.seed,
            best_repetition: o.best_repetition,
            best_update: o.best_update,
            optimizer_method: o.method.clone(),
            optimizer_requested: o.requested.clone(),
            optimizer_reason: o.reason.clone(),
            starts: o.starts.clone(),
            near_singular_steps: opt.near_singular_steps,
            near_singular_steps_ik: ik.near_singular_steps,
            null_quadratic_clamped_steps: opt.null_quadratic_clamped_steps,
            null_quadratic_clamped_steps_ik: ik.null_quadratic_clamped_steps,
            eigenvalues_clipped: o.eigenvalues_clipped,
            evaluations: o.evaluations,
            evaluations_total: o.evaluations_total,
            cost_history_evaluations: o.cost_history_evaluations.clone(),
            kl_initial: ik.kl,
            kl_final: opt.kl,
            limit_penalty_final: opt.limit_penalty,
            failed_rollouts: o.failed_rollouts,
            elapsed_s: self.timings.total_s,
            timings: self.timings,
            warnings: self.warnings.clone(),
            taskseq_version: env!("CARGO_PKG_VERSION").into(),
        }
    }
}
