//! What a plan produces: [`PlanResult`] with every trajectory, reference and report, and its
//! stable [`Summary`] (`summary.json`).

use nalgebra::{DMatrix, DVector, Matrix3, Matrix6, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::demos::file::Demonstration;
use crate::error::Result;
use crate::mixture::gmm::Gmm;
use crate::mixture::gmm::tp::TpGmm;
use crate::mixture::pose::PoseGmm;
use crate::mixture::pose::tp::TpPoseGmm;
use crate::motion::{MotionLimits, Resample, Resampled};
use crate::robot::Chain;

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
    /// Its position in the base frame, metres.
    #[serde(default)]
    pub position: [f64; 3],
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
    pub jump_max: Jump,
}

/// The largest change of a blended reference in one grid step, and when it happens.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Jump {
    /// Size of the change (m for positions, rad for orientations).
    pub size: f64,
    /// Time of the grid point it arrives at, seconds.
    pub t: f64,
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

    /// Velocity (`order` 1: `(q_{n+1} - q_n) / dt`) or acceleration (`order` 2:
    /// `(q_{n+1} - 2 q_n + q_{n-1}) / dt²`) violations of a trajectory against `limits` (one per
    /// joint, +inf for none), by the plan's finite differences: a (grid point, joint) pair counts
    /// when it exceeds its limit by more than [`RATE_TOLERANCE`]; `worst_excess` is the largest
    /// excess, however small.
    pub(crate) fn of_rates(q: &[f64], d: usize, limits: &[f64], dt: f64, order: usize) -> Self {
        let mut v = LimitViolations::default();
        let rows: Vec<&[f64]> = q.chunks(d).collect();
        for n in order..rows.len() {
            for j in 0..d {
                let rate = if order == 1 {
                    (rows[n][j] - rows[n - 1][j]) / dt
                } else {
                    (rows[n][j] - 2.0 * rows[n - 1][j] + rows[n - 2][j]) / (dt * dt)
                };
                let ex = rate.abs() - limits[j];
                if ex > 0.0 {
                    v.worst_excess = v.worst_excess.max(ex);
                    v.count += usize::from(ex > RATE_TOLERANCE);
                } else if !rate.is_finite() {
                    // A non-finite rate is a violation of any limit.
                    v.worst_excess = f64::INFINITY;
                    v.count += 1;
                }
            }
        }
        v
    }
}

/// How far a velocity or acceleration may exceed its limit by rounding and still count as
/// within it (rad/s or rad/s², and m/s or m/s² for prismatic joints): the contract of
/// `ik.joint_limits = "hard"`.
pub const RATE_TOLERANCE: f64 = 1e-9;

fn one() -> f64 {
    1.0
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

/// The references a plan tracks, on its time grid.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Reference {
    /// Grid times t_n.
    pub t: Vec<f64>,
    /// Activations pi_k(t_n), N x K.
    pub activations: DMatrix<f64>,
    /// Per-task models and references.
    pub tasks: Vec<TaskReference>,
    /// Blended Cartesian mean per grid point.
    pub x: Vec<Vector3<f64>>,
    /// Blended Cartesian covariance per grid point.
    pub x_cov: Vec<Matrix3<f64>>,
    /// Largest per-step jump of the blended mean.
    pub jump_max: Jump,
    /// The blended pose reference of a pose plan; None for position plans.
    pub pose: Option<BlendedPose>,
}

/// A joint trajectory on the grid and how it tracks the reference: the optimized plan's (the
/// best Theta) or plain IK's (Theta = 0).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Trajectory {
    /// Joint positions, N x d row-major.
    pub q: Vec<f64>,
    /// FK(q_n) per grid point.
    pub x: Vec<Vector3<f64>>,
    /// Pose plans: the tip orientation FK(q_n) per grid point (`qw >= 0`); None for position plans.
    pub orientation: Option<Vec<UnitQuaternion<f64>>>,
    /// max_n |FK(q_n) - x_ref_n|, metres.
    pub tracking_error_max: f64,
    /// Pose plans: max_n of the angle between FK(q_n) and the reference, radians.
    pub orientation_error_max: Option<f64>,
    /// The cost J (J_KL plus the joint-limit term).
    pub cost: f64,
    /// J_KL.
    pub kl: f64,
    /// The joint-limit avoidance term (0 with `ik.joint_limits = "ignore"`).
    pub limit_penalty: f64,
    /// Joint-limit violations.
    pub limits: LimitViolations,
    /// Velocity-limit violations by the plan's finite differences (`robot.velocity_limits`, or
    /// the URDF's).
    #[serde(default)]
    pub velocity_limits: LimitViolations,
    /// Acceleration-limit violations by the plan's finite differences
    /// (`robot.acceleration_limits`; none without).
    #[serde(default)]
    pub acceleration_limits: LimitViolations,
    /// `ik.joint_limits = "hard"`: steps that ended with a joint on a bound of its box.
    #[serde(default)]
    pub saturated_steps: usize,
    /// `ik.joint_limits = "hard"`: steps whose task motion the box scaled down.
    #[serde(default)]
    pub task_scaled_steps: usize,
    /// The smallest task scale (1 when no step was scaled).
    #[serde(default = "one")]
    pub task_scale_min: f64,
    /// Steps whose J J' was near-singular, so the IK dropped its rank (eigen path).
    pub near_singular_steps: usize,
    /// Steps whose null-space quadratic cost term was negative by rounding and clamped to 0.
    pub null_quadratic_clamped_steps: usize,
}

/// What the optimizer did.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct OptimizerReport {
    /// The optimizer used (`pi2`, `pi2-cma`, `cmaes`, `lbfgs`; never `auto`).
    pub method: String,
    /// `optimizer.method` as the schedule gives it (`auto` by default).
    pub requested: String,
    /// Why `method` ran (what `auto` found, or "requested").
    pub reason: String,
    /// Per L-BFGS start (empty for the other methods).
    pub starts: Vec<StartReport>,
    /// Noise-free cost per repetition: J(Theta_0), then after each update.
    pub cost_history: Vec<Vec<f64>>,
    /// Per repetition, the exploration rollouts spent when each `cost_history` entry was recorded.
    pub cost_history_evaluations: Vec<Vec<usize>>,
    /// Repetition of the best Theta (0-based).
    pub best_repetition: usize,
    /// Update of the best Theta (0 = Theta_0).
    pub best_update: usize,
    /// The best Theta, O x d row-major.
    pub theta: Vec<f64>,
    /// Number of basis functions O.
    pub n_basis: usize,
    /// Covariance eigenvalues the optimizer clipped (CMA-ES's floor, PI^BB-CMA's band).
    pub eigenvalues_clipped: usize,
    /// Exploration rollouts spent (what `optimizer.max_evaluations` limits, summed over repetitions).
    pub evaluations: usize,
    /// Every cost evaluation, the noise-free ones of `cost_history` included.
    pub evaluations_total: usize,
    /// Failed rollouts (tracking error above tolerance or non-finite cost).
    pub failed_rollouts: usize,
    /// Worker threads used.
    pub threads: usize,
    /// Seed used.
    pub seed: u64,
}

/// Everything a plan produces.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PlanResult {
    /// The chain planned for.
    pub chain: Chain,
    /// URDF text of the robot (for logs).
    pub urdf_text: String,
    /// The references tracked.
    pub reference: Reference,
    /// The optimized plan q* (the best Theta seen).
    pub optimized: Trajectory,
    /// The plain IK plan (Theta = 0).
    pub plain_ik: Trajectory,
    /// What the optimizer did.
    pub optimizer: OptimizerReport,
    /// How close q* and plain IK pass each via-point (empty without via-points).
    pub via: Vec<ViaReport>,
    /// Wall time per phase.
    pub timings: Timings,
    /// Things the user should know (e.g. a large blend jump, an optimizer that did not improve).
    pub warnings: Vec<String>,
    /// The schedule as given (JSON), for logs.
    pub schedule_json: String,
    /// The joints' position, velocity, acceleration and jerk limits (from the URDF and
    /// `robot.*_limits`): what [`PlanResult::resample`] holds. Empty in results saved before
    /// they were kept.
    #[serde(default)]
    pub limits: MotionLimits,
}

impl PlanResult {
    /// The optimized plan at a controller's rate, from `spec.start` (at rest) to rest at the
    /// plan's end, within [`PlanResult::limits`] (see [`crate::motion`]).
    ///
    /// # Errors
    ///
    /// As [`crate::motion::resample`]: among them a joint without a velocity or acceleration
    /// limit (`robot.acceleration_limits.<joint>`).
    pub fn resample(&self, spec: &Resample) -> Result<Resampled> {
        let limits = self.kept_limits("resample")?;
        crate::motion::resample(&self.reference.t, &self.optimized.q, limits, spec)
    }

    /// [`PlanResult::limits`], or an error when the result was saved without them (`what`
    /// names what needed them: "resample", "execute").
    pub(crate) fn kept_limits(&self, what: &str) -> Result<&MotionLimits> {
        if self.limits.dof() != self.dof() {
            return Err(crate::Error::InvalidInput {
                what: "plan".into(),
                message: format!(
                    "this result carries no joint limits (it was saved by an older taskseq); plan again to {what} it"
                ),
            });
        }
        Ok(&self.limits)
    }

    /// Degrees of freedom.
    pub fn dof(&self) -> usize {
        self.chain.dof()
    }
    /// Grid length.
    pub fn n_steps(&self) -> usize {
        self.reference.t.len()
    }
    /// A pose plan's blended orientation and 6 x 6 covariance at grid point n; None for position
    /// plans.
    pub fn blended_pose(&self, n: usize) -> Option<(&UnitQuaternion<f64>, &Matrix6<f64>)> {
        self.reference
            .pose
            .as_ref()
            .map(|p| (&p.orientation[n], &p.covariance[n]))
    }
    /// Row n of q*.
    ///
    /// # Panics
    ///
    /// When `n` is not below [`PlanResult::n_steps`].
    pub fn q_row(&self, n: usize) -> &[f64] {
        &self.optimized.q[n * self.dof()..(n + 1) * self.dof()]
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
