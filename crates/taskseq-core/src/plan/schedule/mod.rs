//! The schedule file: [`PlanConfig`], the JSON schema of `taskseq plan --schedule FILE` and of
//! `taskseq.plan(dict)`, with its defaults and validation.
//!
//! Only `robot`, `time`, `tasks` and `activation` are required; every other field has the default
//! documented on it. Unknown fields are errors. Paths inside a schedule are relative to
//! [`PlanConfig::base_dir`] (the schedule file's folder, or the current directory for a dict).
//! Field names are a contract: they are extended, never renamed.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::blend::activation::Interpolation;
use crate::demos::file::BASE_FRAME;
use crate::error::{Error, Result, num};
use crate::math::so3;
use crate::mixture::gmm::InitMethod;
pub use crate::mixture::gmm::tp::FramesProduct;
use crate::optim::cmaes::BlackBoxSettings;
use crate::optim::lbfgs::LbfgsSettings;
use crate::optim::{Pi2Settings, Weighting};
use crate::rollout::cost::Regularization;
use crate::rollout::ik::IkMode;
use crate::rollout::limits::JointLimits;

mod check;

pub use check::CheckedPlan;

/// A whole plan: robot, time grid, tasks, activations, IK and optimizer settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanConfig {
    /// The robot chain (required).
    pub robot: RobotConfig,
    /// The time grid of the sequenced motion (required).
    pub time: TimeConfig,
    /// The tasks, K >= 1 (required). Their order is the order of every per-task output.
    pub tasks: Vec<TaskConfig>,
    /// When each task is active (required).
    pub activation: ActivationConfig,
    /// Inverse kinematics settings.
    #[serde(default)]
    pub ik: IkConfig,
    /// Optimizer settings.
    #[serde(default)]
    pub optimizer: OptimizerConfig,
    /// How the executor runs the plan on a robot (`taskseq.Executor`). Left out of the saved
    /// schedule when it is the default, so plans without it keep their bytes.
    #[serde(default, skip_serializing_if = "ExecutorConfig::is_default")]
    pub executor: ExecutorConfig,
    /// Folder that relative paths resolve against; not part of the file (set by the loader).
    #[serde(skip)]
    pub base_dir: PathBuf,
    /// The schedule file, when loaded from one; used in error messages.
    #[serde(skip)]
    pub source: Option<PathBuf>,
}

/// `executor`: running the plan against a live state (docs/METHOD.md 11).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExecutorConfig {
    /// Seconds over which a task's reference moves to its frame's new pose when the object
    /// moves (`set_frame`; default 0.2, in (0, 10]).
    #[serde(default = "default_frame_blend_time")]
    pub frame_blend_time: f64,
}

fn default_frame_blend_time() -> f64 {
    0.2
}

impl ExecutorConfig {
    fn is_default(&self) -> bool {
        *self == ExecutorConfig::default()
    }
}

impl Default for ExecutorConfig {
    fn default() -> Self {
        ExecutorConfig {
            frame_blend_time: default_frame_blend_time(),
        }
    }
}

/// `robot`: which URDF chain to plan for.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    /// URDF file, relative to the schedule's folder.
    pub urdf: PathBuf,
    /// Base link; positions are expressed in its frame.
    pub base: String,
    /// Tip (end-effector) link.
    pub tip: String,
    /// Active joints; `null` (default): every movable joint between base and tip.
    #[serde(default)]
    pub joints: Option<Vec<String>>,
    /// Values of chain joints that are not active (default `{}`: 0, or mid-limit when 0 is outside the limits).
    #[serde(default)]
    pub locked: BTreeMap<String, f64>,
    /// Demonstrations whose `x, y, z` differ from the FK of their joints by more than 1 mm are an
    /// error (default `false`) or, when `true`, a warning (`--allow-fk-mismatch`).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub allow_fk_mismatch: bool,
    /// Joint velocity limits (rad/s, or m/s for prismatic joints) that `ik.joint_limits = "hard"`
    /// holds: one number for every active joint, or `{joint: value}` for some (default `null`:
    /// the URDF's `<limit velocity>` where it is positive and finite). Values are > 0 and finite.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocity_limits: Option<JointValues>,
    /// Joint acceleration limits (rad/s², or m/s²) that `ik.joint_limits = "hard"` holds, given
    /// like `velocity_limits` (default `null`: none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub acceleration_limits: Option<JointValues>,
    /// Joint jerk limits (rad/s³, or m/s³), given like `velocity_limits` (default `null`: none).
    /// The plan's grid does not hold them; its controller-rate output (`taskseq plan --rate`,
    /// `taskseq export --rate`, `PlanResult::resample`) does.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub jerk_limits: Option<JointValues>,
}

/// A value for every active joint, or values by joint name (`robot.velocity_limits`,
/// `robot.acceleration_limits`, `robot.jerk_limits`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum JointValues {
    /// The same value for every active joint.
    All(f64),
    /// Values for the joints named; the others keep their default.
    Each(BTreeMap<String, f64>),
}

fn default_topic() -> String {
    "/joint_states".into()
}

fn is_default_topic(t: &String) -> bool {
    t == "/joint_states"
}

/// `time`: the grid `t_n = n dt` over `[0, duration]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimeConfig {
    /// Total duration in seconds (> 0, >= dt).
    pub duration: f64,
    /// Time step in seconds (> 0).
    pub dt: f64,
    /// Hz (> 0, at most [`crate::motion::MAX_RATE`]; default `null`): `taskseq plan` also
    /// writes the plan at this controller rate, as `--rate` does (which overrides it). Needs
    /// `robot.acceleration_limits`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub controller_rate: Option<f64>,
}

impl TimeConfig {
    /// Number of grid points N = floor(duration / dt + 1e-9) + 1.
    pub fn n_steps(&self) -> usize {
        (self.duration / self.dt + 1e-9).floor() as usize + 1
    }
    /// The grid times.
    pub fn grid(&self) -> Vec<f64> {
        (0..self.n_steps()).map(|n| n as f64 * self.dt).collect()
    }
}

/// One task of `tasks`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskConfig {
    /// Unique task name, used by `activation.keyframes` and in every output.
    pub name: String,
    /// Demonstrations, relative to the schedule's folder: CSV files (`t, x, y, z, <joints>`, or
    /// `t, <joints>` with the hand positions from FK), ROS 2 bag folders or `.mcap` files (one
    /// demonstration each, the joint states of `topic`, times from the first sample), or glob
    /// patterns of these.
    pub demos: Vec<String>,
    /// The `sensor_msgs/msg/JointState` topic read from bag and `.mcap` demonstrations (default
    /// `/joint_states`).
    #[serde(default = "default_topic", skip_serializing_if = "is_default_topic")]
    pub topic: String,
    /// Start offset s_k in seconds (default 0): the task's local clock is `clamp(t - s_k, 0, T_k)`.
    #[serde(default)]
    pub start: f64,
    /// What the task imitates of the hand: `"position"` (R³) or `"pose"` (position and orientation,
    /// R³ × S³). Default: `"pose"` when every demonstration has quaternion columns
    /// `qx, qy, qz, qw`, else `"position"`. `"position"` plans demonstrations with quaternions
    /// from their positions only. A pose task tracks the blended orientation too (docs/METHOD.md
    /// 7.5); every task of a schedule must have the same space, and pose tasks need a chain of at
    /// least 6 active joints.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub space: Option<Space>,
    /// EM settings of the task's Cartesian and joint GMMs.
    #[serde(default)]
    pub gmm: GmmSettings,
    /// The frames (objects, targets) the task is learned in (docs/METHOD.md 8): with frames the
    /// task's Cartesian model is a task-parameterized GMM, and its reference follows the frames'
    /// poses at plan time (`frames_at_plan`). Every demonstration gives each frame's pose in the
    /// base frame as columns `<frame>.x, <frame>.y, <frame>.z` and optionally
    /// `<frame>.qx, .qy, .qz, .qw` (identity when absent), constant or varying per row. The name
    /// `base` is the robot's base frame: it needs no columns and no plan-time pose. Default: none
    /// (the plain GMM). Pose tasks are learned in the frames too (docs/METHOD.md 8.4), the
    /// orientation turning with the frames'.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub frames: Vec<String>,
    /// The pose of every frame of `frames` (but `base`) at plan time:
    /// `{"<frame>": {"position": [x, y, z], "orientation": [qx, qy, qz, qw]}}` in the base frame,
    /// metres; `orientation` defaults to the identity.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub frames_at_plan: BTreeMap<String, FrameAtPlan>,
    /// Via-points the plan's Cartesian reference passes through (docs/METHOD.md 8): each a
    /// Gaussian around `position` (and `orientation` in pose plans) at plan time `t`, blended in
    /// by precision with a Gaussian bump of temporal `width` (default [`DEFAULT_VIA_WIDTH`] s).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub via: Vec<ViaPoint>,
}

/// `tasks[].frames_at_plan.<frame>`: a frame's pose in the base frame at plan time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameAtPlan {
    /// Origin in the base frame, metres.
    pub position: [f64; 3],
    /// Orientation `(qx, qy, qz, qw)` (default identity); normalized, and refused when its norm
    /// is off 1 by more than 1e-3.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub orientation: Option<[f64; 4]>,
}

/// The activation width of a via-point when `tasks[].via[].width` is not given, seconds.
pub const DEFAULT_VIA_WIDTH: f64 = 0.3;

/// The orientation standard deviation of a via-point when `tasks[].via[].orientation_std` is
/// not given, radians.
pub const DEFAULT_VIA_ORIENTATION_STD: f64 = 0.05;

/// The smallest `std` and `orientation_std` of a via-point (metres, radians). The blend adds a
/// via-point's precision `1 / std²` to the tasks' precisions: at 1e-6 it is 1e12, already
/// beyond anything a robot can track; much below it the products overflow or lose every digit
/// of the tasks' own precision.
pub const MIN_VIA_STD: f64 = 1e-6;

/// How far apart (in units of their combined standard deviation) two via-points whose
/// activations overlap may be before [`PlanConfig::via_conflicts`] warns.
pub const VIA_CONFLICT_SIGMAS: f64 = 3.0;

/// `tasks[].via[]`: a point the Cartesian reference is pulled through.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ViaPoint {
    /// Plan time, seconds, on the grid `[0, time.duration]`.
    pub t: f64,
    /// Hand position in the base frame, metres.
    pub position: [f64; 3],
    /// Hand orientation `(qx, qy, qz, qw)`; pose plans only (optional there: without it the
    /// via-point constrains the position only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub orientation: Option<[f64; 4]>,
    /// Standard deviation of the position, metres (at least [`MIN_VIA_STD`]): the smaller, the
    /// closer the plan passes.
    pub std: f64,
    /// Standard deviation of the orientation, radians (at least [`MIN_VIA_STD`]; default
    /// [`DEFAULT_VIA_ORIENTATION_STD`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub orientation_std: Option<f64>,
    /// Width of the activation bump `exp(-(t - t_v)² / (2 width²))`, seconds (> 0; default
    /// [`DEFAULT_VIA_WIDTH`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub width: Option<f64>,
}

/// `tasks[].space`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Space {
    /// Hand position only.
    Position,
    /// Hand position and orientation.
    Pose,
}

/// `tasks[].gmm`: EM settings (defaults: 5 components, `time` init, scikit-learn's EM defaults).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GmmSettings {
    /// Number of components H (default 5).
    pub components: usize,
    /// Initialization (default `time`).
    pub init: InitMethod,
    /// Covariance regularization (default 1e-6).
    pub reg_covar: f64,
    /// Convergence tolerance (default 1e-3).
    pub tol: f64,
    /// Maximum EM iterations (default 100).
    pub max_iter: usize,
    /// Number of initializations (default 1).
    pub n_init: usize,
    /// Seed of the random initializations (default 0).
    pub seed: u64,
    /// Tasks with two or more `frames`: how the reproduction multiplies a component's frames,
    /// `joint` (default, the product of the joint Gaussians) or `conditional` (of the frames'
    /// time conditionals, docs/METHOD.md 8.7: no sudden switch between components where the
    /// frames disagree).
    #[serde(skip_serializing_if = "FramesProduct::is_joint")]
    pub frames_product: FramesProduct,
}

impl Default for GmmSettings {
    fn default() -> Self {
        GmmSettings {
            components: 5,
            init: InitMethod::Time,
            reg_covar: 1e-6,
            tol: 1e-3,
            max_iter: 100,
            n_init: 1,
            seed: 0,
            frames_product: FramesProduct::Joint,
        }
    }
}

/// `activation`: keyframes `[t, value]` per task name.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActivationConfig {
    /// Interpolation between keyframes (default `smoothstep`).
    #[serde(default)]
    pub interpolation: Interpolation,
    /// Keyframes per task: every task needs an entry, and only tasks may have one.
    pub keyframes: BTreeMap<String, Vec<[f64; 2]>>,
}

/// `ik`: the null-space inverse kinematics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IkConfig {
    /// `closed_loop` (default) or `open_loop`.
    pub mode: IkMode,
    /// Damping delta of the pseudo-inverse `J' inv(J J' + delta^2 I)` (default 0).
    pub damping: f64,
    /// sigma_n^2, the null-space variance of `Sigma^C` in rad^2 (default 1e-2).
    pub null_variance: f64,
    /// A rollout whose tracking error exceeds this many metres fails (default 0.01).
    pub tracking_tolerance: f64,
    /// Pose plans: a rollout whose tip orientation is more than this many radians from its
    /// reference fails (default 0.1, about 5.7 degrees).
    pub orientation_tolerance: f64,
    /// Initial posture by joint name; `null` (default): docs/METHOD.md 3.4's blended, refined start.
    pub initial: Option<BTreeMap<String, f64>>,
    /// `null_iso` (default) or `jitter`.
    pub regularization: Regularization,
    /// Warn when the blended mean jumps more than this many metres in one step (default 0.02).
    pub blend_jump_warning: f64,
    /// Pose plans: warn when the blended orientation turns more than this many radians in one
    /// step (default 0.1, about 5.7 degrees).
    pub orientation_jump_warning: f64,
    /// `hard` (default: position, velocity and acceleration limits held in every IK step, with
    /// the `avoid` term), `avoid` (the term alone) or `ignore` (the paper).
    pub joint_limits: JointLimits,
    /// Margin of the limit-avoidance term, as a fraction of each joint's range (default 0.05).
    pub limit_margin: f64,
    /// Weight of the limit-avoidance term per joint and step at the limit (default 1000).
    pub limit_weight: f64,
}

impl Default for IkConfig {
    fn default() -> Self {
        IkConfig {
            mode: IkMode::ClosedLoop,
            damping: 0.0,
            null_variance: 1e-2,
            tracking_tolerance: 0.01,
            orientation_tolerance: 0.1,
            initial: None,
            regularization: Regularization::NullIso,
            blend_jump_warning: 0.02,
            orientation_jump_warning: 0.1,
            joint_limits: JointLimits::Hard,
            limit_margin: 0.05,
            limit_weight: 1000.0,
        }
    }
}

/// `optimizer.method`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum OptimizerMethod {
    /// The default: the best method that applies (docs/METHOD.md 6.4). L-BFGS on the exact
    /// gradient when the gradient exists (revolute or continuous joints, `ik.damping` = 0, the
    /// `null_iso` regularization, and a plain-IK rollout whose J J' keeps full rank); otherwise
    /// CMA-ES at the same budget (`updates` generations of `rollouts` candidates), the sampling
    /// method that adapts its own step size. `summary.json` names the method chosen
    /// (`optimizer_method`) and why (`optimizer_reason`).
    #[default]
    Auto,
    /// PI^2 reward-weighted averaging (docs/METHOD.md 3.7, the paper's optimizer).
    Pi2,
    /// PI^BB with covariance adaptation (dmpbbo's UpdaterCovarAdaptation); `rollouts` per update.
    Pi2Cma,
    /// CMA-ES; `rollouts` is the population lambda, `updates` the generations,
    /// sqrt(`noise_variance`) the initial step size.
    Cmaes,
    /// L-BFGS with the exact gradient of the objective (crate::rollout::gradient); deterministic, so it runs
    /// once; its first step has length sqrt(`noise_variance` x O x d). Needs revolute joints,
    /// `ik.damping` = 0 and the `null_iso` regularization (a schedule without them is an error).
    /// Where the plain-IK rollout passes a near-singular J J' (rank dropped), the gradient is not
    /// defined: the plan falls back to CMA-ES at the same budget and says so in a warning.
    Lbfgs,
}

impl OptimizerMethod {
    /// The schedule spelling (`auto`, `pi2`, `pi2-cma`, `cmaes`, `lbfgs`).
    pub fn name(self) -> &'static str {
        match self {
            OptimizerMethod::Auto => "auto",
            OptimizerMethod::Pi2 => "pi2",
            OptimizerMethod::Pi2Cma => "pi2-cma",
            OptimizerMethod::Cmaes => "cmaes",
            OptimizerMethod::Lbfgs => "lbfgs",
        }
    }
}

/// `optimizer.basis`: the Gaussian basis functions of the null-space velocity.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BasisConfig {
    /// Number of basis functions O (default 10).
    pub count: usize,
    /// Width h of `exp(-h (t - c)^2)`; `null` (default): `4 ln 2 / (c_2 - c_1)^2`.
    pub width: Option<f64>,
}

impl Default for BasisConfig {
    fn default() -> Self {
        BasisConfig {
            count: 10,
            width: None,
        }
    }
}

/// `optimizer`: the search over Theta.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OptimizerConfig {
    /// `auto` (default), `pi2`, `pi2-cma`, `cmaes` or `lbfgs`.
    pub method: OptimizerMethod,
    /// Updates per repetition (default 20).
    pub updates: usize,
    /// Rollouts L per update (default 5).
    pub rollouts: usize,
    /// Independent repetitions of the whole learning (default 5). For `lbfgs` (and `auto` when it
    /// picks L-BFGS): the number of descents, one from Theta = 0 and `repetitions - 1` from seeded
    /// random starts `N(0, noise_variance I)`, run concurrently on the rollout pool; the best plan
    /// is returned and every start is reported (`starts` in summary.json).
    pub repetitions: usize,
    /// Temperature lambda of the paper weighting (default 0.3).
    pub temperature: f64,
    /// Exploration variance per Theta entry (default 1e-2).
    pub noise_variance: f64,
    /// `paper` (default) or `pi-bb`.
    pub weighting: Weighting,
    /// Factor applied to the exploration variance after each update (default 1, in (0, 1]).
    pub covariance_decay: f64,
    /// Basis functions.
    pub basis: BasisConfig,
    /// Seed of the exploration noise (default 0).
    pub seed: u64,
    /// Stop a repetition after this many updates without a new best cost; `null` (default): never.
    pub patience: Option<usize>,
    /// Exploration rollouts a repetition may spend (`null`, default: `updates x rollouts`); every
    /// method stops before a batch that would exceed it. For L-BFGS it is per start (one cost with
    /// its gradient counts as one); `evaluations` in summary.json is the total over starts.
    pub max_evaluations: Option<usize>,
}

impl Default for OptimizerConfig {
    fn default() -> Self {
        OptimizerConfig {
            method: OptimizerMethod::Auto,
            updates: 20,
            rollouts: 5,
            repetitions: 5,
            temperature: 0.3,
            noise_variance: 1e-2,
            weighting: Weighting::Paper,
            covariance_decay: 1.0,
            basis: BasisConfig::default(),
            seed: 0,
            patience: None,
            max_evaluations: None,
        }
    }
}

impl OptimizerConfig {
    /// PI²'s settings, with the noise seed of the run.
    pub fn pi2_settings(&self, seed: u64) -> Pi2Settings {
        Pi2Settings {
            updates: self.updates,
            rollouts: self.rollouts,
            repetitions: self.repetitions,
            temperature: self.temperature,
            noise_variance: self.noise_variance,
            weighting: self.weighting,
            covariance_decay: self.covariance_decay,
            seed,
            patience: self.patience,
            max_evaluations: self.max_evaluations,
        }
    }

    /// The settings of CMA-ES and PI^BB-CMA: `updates` generations of `rollouts` candidates,
    /// initial variance `noise_variance`.
    pub fn black_box_settings(&self, seed: u64) -> BlackBoxSettings {
        BlackBoxSettings {
            generations: self.updates,
            population: self.rollouts,
            repetitions: self.repetitions,
            initial_variance: self.noise_variance,
            seed,
            max_evaluations: self.max_evaluations,
            patience: self.patience,
        }
    }

    /// L-BFGS's settings for `dim` parameters (docs/METHOD.md 6.3, 6.5): budget per start
    /// `max_evaluations` (default `updates x rollouts`), first step `sqrt(noise_variance dim)`,
    /// `repetitions` starts spread by `sqrt(noise_variance)`.
    pub fn lbfgs_settings(&self, seed: u64, dim: usize) -> LbfgsSettings {
        LbfgsSettings {
            max_evaluations: self.max_evaluations.unwrap_or(self.updates * self.rollouts),
            initial_step: (self.noise_variance * dim as f64).sqrt(),
            memory: 10,
            starts: self.repetitions,
            start_std: self.noise_variance.sqrt(),
            seed,
        }
    }
}

impl PlanConfig {
    /// Parses schedule JSON. `source` names the file in errors; `base_dir` is where relative paths
    /// resolve. Syntax and type errors carry the line and column.
    pub fn from_json(text: &str, source: Option<&Path>, base_dir: &Path) -> Result<Self> {
        let cfg = Self::deserialize_json(text, source, base_dir)?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// [`PlanConfig::from_json`] without the checks of [`PlanConfig::check`]: the schema alone (field names
    /// and types), which is what a sweep checks of every override before planning.
    pub(crate) fn deserialize_json(
        text: &str,
        source: Option<&Path>,
        base_dir: &Path,
    ) -> Result<Self> {
        // serde_path_to_error names the field (`tasks[1].gmm.components`) where serde_json alone
        // gives only a line and column, which for a dict built in Python is all on line 1.
        let de = &mut serde_json::Deserializer::from_str(text);
        let mut cfg: PlanConfig = serde_path_to_error::deserialize(de).map_err(|e| {
            let path = e.path().to_string();
            let inner = e.into_inner();
            let message = inner
                .to_string()
                .split(" at line ")
                .next()
                .unwrap_or_default()
                .replace("expected usize", "expected a non-negative integer")
                .replace("expected u64", "expected a non-negative integer")
                .replace("expected f64", "expected a number");
            Error::Parse {
                path: source
                    .map(Path::to_owned)
                    .unwrap_or_else(|| PathBuf::from("<schedule>")),
                position: (inner.line() > 0).then(|| (inner.line(), inner.column())),
                message: if path.is_empty() || path == "." {
                    message
                } else {
                    format!("{path}: {message}")
                },
            }
        })?;
        cfg.base_dir = base_dir.to_owned();
        cfg.source = source.map(Path::to_owned);
        Ok(cfg)
    }

    /// Reads and parses a schedule file; relative paths resolve against its folder.
    pub fn from_file(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
            path: path.to_owned(),
            source,
        })?;
        let dir = path.parent().map(Path::to_owned).unwrap_or_default();
        let dir = if dir.as_os_str().is_empty() {
            PathBuf::from(".")
        } else {
            dir
        };
        Self::from_json(&text, Some(path), &dir)
    }

    /// Resolves a path of the schedule against [`PlanConfig::base_dir`].
    pub fn resolve(&self, p: &Path) -> PathBuf {
        if p.is_absolute() {
            p.to_owned()
        } else {
            self.base_dir.join(p)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = r#"{
      "robot": {"urdf": "r.urdf", "base": "b", "tip": "t"},
      "time": {"duration": 1.0, "dt": 0.01},
      "tasks": [{"name": "a", "demos": ["a/*.csv"]}],
      "activation": {"keyframes": {"a": [[0, 1]]}}
    }"#;

    #[test]
    fn minimal_schedule_gets_the_documented_defaults() {
        let c = PlanConfig::from_json(MINIMAL, None, Path::new("/x")).unwrap();
        assert_eq!(c.time.n_steps(), 101);
        assert_eq!(c.tasks[0].gmm.components, 5);
        assert_eq!(c.tasks[0].gmm.init, InitMethod::Time);
        assert_eq!(c.optimizer.rollouts, 5);
        assert_eq!(c.optimizer.temperature, 0.3);
        assert_eq!(c.ik.null_variance, 1e-2);
        assert_eq!(c.resolve(Path::new("r.urdf")), PathBuf::from("/x/r.urdf"));
    }

    #[test]
    fn errors_name_the_field() {
        let bad = |from: &str, to: &str| {
            PlanConfig::from_json(
                &MINIMAL.replace(from, to),
                Some(Path::new("s.json")),
                Path::new("."),
            )
            .unwrap_err()
            .to_string()
        };
        assert!(bad(r#""dt": 0.01"#, r#""dt": 0"#).contains("time.dt"));
        assert!(bad(r#""duration": 1.0"#, r#""duration": 0.001"#).contains("time.duration"));
        let e = bad(r#""tip": "t""#, r#""tip": "t", "colour": 1"#);
        assert!(
            e.starts_with("s.json:2:") && e.contains("unknown field `colour`"),
            "{e}"
        );
        let e = bad(r#""dt": 0.01"#, r#""dt": "fast""#);
        assert!(e.contains("s.json:3:") && e.contains("invalid type"), "{e}");
        assert!(bad(r#""a": [[0, 1]]"#, r#""b": [[0, 1]]"#).contains("activation.keyframes.b"));
        assert!(
            bad(
                r#""activation""#,
                r#""optimizer": {"rollouts": 0}, "activation""#
            )
            .contains("optimizer.rollouts")
        );
        assert!(
            bad(
                r#""activation""#,
                r#""optimizer": {"temperature": -1}, "activation""#
            )
            .contains("optimizer.temperature")
        );
        let dup = MINIMAL.replace(
            r#"[{"name": "a", "demos": ["a/*.csv"]}]"#,
            r#"[{"name": "a", "demos": ["x"]}, {"name": "a", "demos": ["y"]}]"#,
        );
        let e = PlanConfig::from_json(&dup, None, Path::new("."))
            .unwrap_err()
            .to_string();
        assert!(e.contains("tasks[1].name") && e.contains("unique"), "{e}");
        assert!(
            bad(
                r#""tasks": [{"name": "a", "demos": ["a/*.csv"]}]"#,
                r#""tasks": []"#
            )
            .contains("tasks: at least one")
        );
        let e = PlanConfig::from_json(&MINIMAL[..40], Some(Path::new("s.json")), Path::new("."))
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("s.json:2:") && e.contains("EOF"), "{e}");
    }
}
