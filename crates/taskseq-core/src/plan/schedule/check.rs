//! The schedule's checks: every field's range and every cross-reference (tasks, frames,
//! via-points, activations, IK and optimizer settings), each error naming the field and the
//! value; and the via-points' conflicts, which are warnings.

use super::*;

/// A `(qx, qy, qz, qw)` of the schedule: finite, with norm 1 within [`so3::NORM_TOLERANCE`].
fn check_quaternion(q: [f64; 4]) -> std::result::Result<(), String> {
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if !norm.is_finite() || (norm - 1.0).abs() > so3::NORM_TOLERANCE {
        return Err(format!(
            "(qx, qy, qz, qw) = {q:?} has norm {norm}; a unit quaternion needs |norm - 1| <= {}",
            so3::NORM_TOLERANCE
        ));
    }
    Ok(())
}

/// A schedule whose every value passed [`PlanConfig::check`]. It reads as the [`PlanConfig`] it
/// wraps (`Deref`) and cannot be changed: to edit a field, take [`CheckedPlan::into_config`],
/// change it, and check again.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckedPlan(PlanConfig);

impl CheckedPlan {
    /// The schedule, to edit and check again.
    pub fn into_config(self) -> PlanConfig {
        self.0
    }
}

impl std::ops::Deref for CheckedPlan {
    type Target = PlanConfig;
    fn deref(&self) -> &PlanConfig {
        &self.0
    }
}

impl PlanConfig {
    fn err(&self, field: impl Into<String>, message: impl Into<String>) -> Error {
        Error::Config {
            path: self.source.clone(),
            field: field.into(),
            message: message.into(),
        }
    }

    /// Checks every value that does not depend on files (those are checked when loaded) and
    /// returns the schedule as a [`CheckedPlan`], the only form the planner takes (linfa's
    /// `ParamGuard::check` -> valid parameters): a stage never checks the schedule again.
    pub fn check(&self) -> Result<CheckedPlan> {
        self.validate()?;
        Ok(CheckedPlan(self.clone()))
    }

    /// The checks of [`PlanConfig::check`] without the copy.
    pub(super) fn validate(&self) -> Result<()> {
        self.validate_time()?;
        self.validate_tasks()?;
        self.validate_activation()?;
        self.validate_ik()?;
        self.validate_optimizer()?;
        self.validate_limits_and_patience()
    }

    /// `time`: a positive step, a duration of at least one step, a grid of at most 5e7 points.
    fn validate_time(&self) -> Result<()> {
        let t = &self.time;
        if !(t.dt > 0.0) || !t.dt.is_finite() {
            return Err(self.err(
                "time.dt",
                format!("must be a finite number > 0, got {}", t.dt),
            ));
        }
        if !(t.duration >= t.dt) || !t.duration.is_finite() {
            return Err(self.err(
                "time.duration",
                format!(
                    "must be finite and at least time.dt ({}), got {}",
                    t.dt, t.duration
                ),
            ));
        }
        if t.n_steps() > 50_000_000 {
            return Err(self.err(
                "time",
                format!("{} grid steps is too many; raise time.dt", t.n_steps()),
            ));
        }
        if let Some(r) = t.controller_rate {
            let max = crate::motion::MAX_RATE;
            if !(r > 0.0 && r <= max) {
                return Err(self.err(
                    "time.controller_rate",
                    format!("must be a number of Hz in (0, {max}], got {r}"),
                ));
            }
            if self.robot.acceleration_limits.is_none() {
                return Err(self.err(
                    "time.controller_rate",
                    "needs the joints' acceleration limits: set robot.acceleration_limits",
                ));
            }
        }
        Ok(())
    }

    /// `tasks`: at least one, with unique names, demonstrations and valid GMM settings.
    fn validate_tasks(&self) -> Result<()> {
        if self.tasks.is_empty() {
            return Err(self.err("tasks", "at least one task is needed"));
        }
        for (i, task) in self.tasks.iter().enumerate() {
            let f = |s: &str| format!("tasks[{i}].{s}");
            if task.name.trim().is_empty() {
                return Err(self.err(f("name"), "must not be empty"));
            }
            if let Some(j) = self.tasks[..i].iter().position(|o| o.name == task.name) {
                return Err(self.err(
                    f("name"),
                    format!(
                        "'{}' is also the name of tasks[{j}]; task names must be unique",
                        task.name
                    ),
                ));
            }
            if task.demos.is_empty() {
                return Err(self.err(f("demos"), "lists no demonstration file"));
            }
            if !task.start.is_finite() {
                return Err(self.err(f("start"), format!("must be finite, got {}", task.start)));
            }
            let g = &task.gmm;
            if g.components == 0 {
                return Err(self.err(f("gmm.components"), "must be at least 1"));
            }
            if !(g.reg_covar >= 0.0) || !g.reg_covar.is_finite() {
                return Err(self.err(
                    f("gmm.reg_covar"),
                    format!("must be finite and >= 0, got {}", g.reg_covar),
                ));
            }
            if !(g.tol >= 0.0) {
                return Err(self.err(f("gmm.tol"), format!("must be >= 0, got {}", g.tol)));
            }
            if g.max_iter == 0 {
                return Err(self.err(f("gmm.max_iter"), "must be at least 1"));
            }
            if g.n_init == 0 {
                return Err(self.err(f("gmm.n_init"), "must be at least 1"));
            }
            self.validate_frames(i, task)?;
            self.validate_via(i, task)?;
        }
        Ok(())
    }

    /// `tasks[i].frames` and `frames_at_plan`: unique names usable as column prefixes, a finite
    /// plan-time pose with a unit quaternion for every frame but `base`, and no pose for a frame
    /// the task does not have.
    fn validate_frames(&self, i: usize, task: &TaskConfig) -> Result<()> {
        let f = |s: &str| format!("tasks[{i}].{s}");
        for (j, name) in task.frames.iter().enumerate() {
            if name.trim().is_empty() || name.contains([',', '.']) || name.trim() != name {
                return Err(self.err(
                    format!("tasks[{i}].frames[{j}]"),
                    format!("'{name}' is not a usable frame name (it prefixes the CSV columns <frame>.x, ...: no '.', ',' or surrounding spaces)"),
                ));
            }
            if task.frames[..j].contains(name) {
                return Err(self.err(
                    format!("tasks[{i}].frames[{j}]"),
                    format!("'{name}' is listed twice"),
                ));
            }
        }
        for (name, pose) in &task.frames_at_plan {
            let field = f(&format!("frames_at_plan.{name}"));
            if name == BASE_FRAME {
                return Err(self.err(
                    field,
                    "the base frame is the robot's own (identity); it takes no plan-time pose",
                ));
            }
            if !task.frames.contains(name) {
                let known = if task.frames.is_empty() {
                    "the task declares no frames (tasks[].frames)".to_string()
                } else {
                    format!("its frames are: {}", task.frames.join(", "))
                };
                return Err(self.err(
                    field,
                    format!("names no frame of task '{}'; {known}", task.name),
                ));
            }
            if pose.position.iter().any(|v| !v.is_finite()) {
                return Err(self.err(
                    format!("{field}.position"),
                    format!("must be finite, got {:?}", pose.position),
                ));
            }
            if let Some(q) = pose.orientation {
                check_quaternion(q).map_err(|m| self.err(format!("{field}.orientation"), m))?;
            }
        }
        for name in &task.frames {
            if name != BASE_FRAME && !task.frames_at_plan.contains_key(name) {
                return Err(self.err(
                    f("frames_at_plan"),
                    format!(
                        "gives no pose for frame '{name}' of task '{}'; give {{\"{name}\": {{\"position\": [x, y, z], \"orientation\": [qx, qy, qz, qw]}}}} (the frame's pose in the base frame at plan time)",
                        task.name
                    ),
                ));
            }
        }
        Ok(())
    }

    /// `tasks[i].via`: times on the grid, finite positions, positive deviations and widths, unit
    /// quaternions.
    fn validate_via(&self, i: usize, task: &TaskConfig) -> Result<()> {
        for (v, via) in task.via.iter().enumerate() {
            let f = |s: &str| format!("tasks[{i}].via[{v}].{s}");
            if !(via.t >= 0.0 && via.t <= self.time.duration) {
                return Err(self.err(
                    f("t"),
                    format!(
                        "{} is outside the time grid [0, {}] (time.duration)",
                        via.t, self.time.duration
                    ),
                ));
            }
            if via.position.iter().any(|x| !x.is_finite()) {
                return Err(self.err(
                    f("position"),
                    format!("must be finite, got {:?}", via.position),
                ));
            }
            if !(via.std >= MIN_VIA_STD) || !via.std.is_finite() {
                return Err(self.err(
                    f("std"),
                    format!(
                        "must be finite and > 0 (metres), at least {}: a tighter via-point's precision 1/std² cannot be blended; got {}",
                        num(MIN_VIA_STD),
                        num(via.std)
                    ),
                ));
            }
            if let Some(s) = via.orientation_std
                && (!(s >= MIN_VIA_STD) || !s.is_finite())
            {
                return Err(self.err(
                    f("orientation_std"),
                    format!(
                        "must be finite and > 0 (radians), at least {}: a tighter via-point's precision 1/std² cannot be blended; got {}",
                        num(MIN_VIA_STD),
                        num(s)
                    ),
                ));
            }
            if let Some(w) = via.width
                && (!(w > 0.0) || !w.is_finite())
            {
                return Err(self.err(
                    f("width"),
                    format!("must be finite and > 0 (seconds), got {w}"),
                ));
            }
            if let Some(q) = via.orientation {
                check_quaternion(q).map_err(|m| self.err(f("orientation"), m))?;
            }
        }
        Ok(())
    }

    /// Warnings for `gmm.frames_product = "conditional"` on a task with fewer than two frames,
    /// where it changes nothing (one frame's Gaussian is reproduced as is).
    pub fn frames_product_unused(&self) -> Vec<String> {
        self.tasks
            .iter()
            .enumerate()
            .filter(|(_, t)| !t.gmm.frames_product.is_joint() && t.frames.len() < 2)
            .map(|(k, t)| {
                format!(
                    "tasks[{k}].gmm.frames_product ('{}'): \"conditional\" changes nothing for a task with {} frame(s); it multiplies two or more",
                    t.name,
                    t.frames.len()
                )
            })
            .collect()
    }

    /// Warnings for via-points that ask for two places at once: pairs (of any tasks) whose
    /// activation bumps overlap (`|t_a - t_b|` below the sum of their widths) and whose positions
    /// are more than [`VIA_CONFLICT_SIGMAS`] combined deviations `sqrt(std_a² + std_b²)` apart.
    /// The precision-weighted product then passes between them, near neither.
    pub fn via_conflicts(&self) -> Vec<String> {
        let points: Vec<(String, &ViaPoint)> = self
            .tasks
            .iter()
            .enumerate()
            .flat_map(|(k, task)| {
                task.via
                    .iter()
                    .enumerate()
                    .map(move |(v, via)| (format!("tasks[{k}].via[{v}]"), via))
            })
            .collect();
        let mut out = Vec::new();
        for (i, (name_a, a)) in points.iter().enumerate() {
            for (name_b, b) in &points[i + 1..] {
                let widths =
                    a.width.unwrap_or(DEFAULT_VIA_WIDTH) + b.width.unwrap_or(DEFAULT_VIA_WIDTH);
                if (a.t - b.t).abs() >= widths {
                    continue;
                }
                let distance = (0..3)
                    .map(|j| (a.position[j] - b.position[j]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                let sigma = (a.std * a.std + b.std * b.std).sqrt();
                if distance > VIA_CONFLICT_SIGMAS * sigma {
                    out.push(format!(
                        "{name_a} (t = {} s) and {name_b} (t = {} s) are {:.1} mm apart, {:.0} times their combined std of {:.2} mm, and their activations overlap (|dt| below the sum of their widths, {widths} s): the plan passes between them, near neither; move one by more than the widths in time, or loosen a std",
                        a.t,
                        b.t,
                        distance * 1e3,
                        distance / sigma,
                        sigma * 1e3
                    ));
                }
            }
        }
        out
    }

    /// `activation.keyframes`: one entry per task and only for tasks.
    fn validate_activation(&self) -> Result<()> {
        for name in self.activation.keyframes.keys() {
            if !self.tasks.iter().any(|t| &t.name == name) {
                let names: Vec<&str> = self.tasks.iter().map(|t| t.name.as_str()).collect();
                return Err(self.err(
                    format!("activation.keyframes.{name}"),
                    format!("names no task; the tasks are: {}", names.join(", ")),
                ));
            }
        }
        for task in &self.tasks {
            if !self.activation.keyframes.contains_key(&task.name) {
                return Err(self.err(
                    format!("activation.keyframes.{}", task.name),
                    "is missing: every task needs keyframes [[t, value], ...]",
                ));
            }
        }
        Ok(())
    }

    /// `ik`: damping, null-space variance, tolerances and the initial posture.
    fn validate_ik(&self) -> Result<()> {
        let ik = &self.ik;
        if !(ik.damping >= 0.0) || !ik.damping.is_finite() {
            return Err(self.err(
                "ik.damping",
                format!("must be finite and >= 0, got {}", ik.damping),
            ));
        }
        if !(ik.null_variance > 0.0) || !ik.null_variance.is_finite() {
            return Err(self.err(
                "ik.null_variance",
                format!("must be finite and > 0, got {}", ik.null_variance),
            ));
        }
        if !(ik.tracking_tolerance > 0.0) {
            return Err(self.err(
                "ik.tracking_tolerance",
                format!("must be > 0, got {}", ik.tracking_tolerance),
            ));
        }
        if !(ik.orientation_tolerance > 0.0) {
            return Err(self.err(
                "ik.orientation_tolerance",
                format!("must be > 0 (radians), got {}", ik.orientation_tolerance),
            ));
        }
        if !(ik.blend_jump_warning > 0.0) {
            return Err(self.err(
                "ik.blend_jump_warning",
                format!("must be > 0, got {}", ik.blend_jump_warning),
            ));
        }
        if !(ik.orientation_jump_warning > 0.0) {
            return Err(self.err(
                "ik.orientation_jump_warning",
                format!("must be > 0 (radians), got {}", ik.orientation_jump_warning),
            ));
        }
        if let Some(init) = &ik.initial {
            for (name, v) in init {
                if !v.is_finite() {
                    return Err(self.err(
                        format!("ik.initial.{name}"),
                        format!("must be finite, got {v}"),
                    ));
                }
            }
        }
        Ok(())
    }

    /// `optimizer`: counts, temperature, noise, decay, basis, budget and the method's needs.
    fn validate_optimizer(&self) -> Result<()> {
        let o = &self.optimizer;
        if o.updates == 0 {
            return Err(self.err("optimizer.updates", "must be at least 1"));
        }
        if o.rollouts == 0 {
            return Err(self.err("optimizer.rollouts", "must be at least 1"));
        }
        if o.repetitions == 0 {
            return Err(self.err("optimizer.repetitions", "must be at least 1"));
        }
        if !(o.temperature > 0.0) || !o.temperature.is_finite() {
            return Err(self.err(
                "optimizer.temperature",
                format!("must be finite and > 0, got {}", o.temperature),
            ));
        }
        if !(o.noise_variance > 0.0) || !o.noise_variance.is_finite() {
            return Err(self.err(
                "optimizer.noise_variance",
                format!("must be finite and > 0, got {}", o.noise_variance),
            ));
        }
        if !(o.covariance_decay > 0.0 && o.covariance_decay <= 1.0) {
            return Err(self.err(
                "optimizer.covariance_decay",
                format!("must be in (0, 1], got {}", o.covariance_decay),
            ));
        }
        if o.basis.count == 0 {
            return Err(self.err("optimizer.basis.count", "must be at least 1"));
        }
        if let Some(w) = o.basis.width
            && (!(w > 0.0) || !w.is_finite())
        {
            return Err(self.err(
                "optimizer.basis.width",
                format!("must be finite and > 0, got {w}"),
            ));
        }
        if let Some(m) = o.max_evaluations
            && m < o.rollouts
        {
            return Err(self.err(
                "optimizer.max_evaluations",
                format!("{m} is fewer than one update's {} rollouts", o.rollouts),
            ));
        }
        if o.method == OptimizerMethod::Cmaes && o.rollouts < 2 {
            return Err(self.err(
                "optimizer.rollouts",
                "cmaes needs a population of at least 2",
            ));
        }
        Ok(())
    }

    /// The joint-limit term (`ik.limit_margin`, `ik.limit_weight`), the velocity and acceleration
    /// limits' values (their joint names are checked against the chain when it is loaded) and
    /// `optimizer.patience`.
    fn validate_limits_and_patience(&self) -> Result<()> {
        let (ik, o) = (&self.ik, &self.optimizer);
        let blend = self.executor.frame_blend_time;
        if !(blend > 0.0 && blend <= 10.0) {
            return Err(self.err(
                "executor.frame_blend_time",
                format!("must be in (0, 10] seconds, got {blend}"),
            ));
        }
        if !(ik.limit_margin > 0.0 && ik.limit_margin < 0.5) {
            return Err(self.err(
                "ik.limit_margin",
                format!("must be in (0, 0.5), got {}", ik.limit_margin),
            ));
        }
        if !(ik.limit_weight >= 0.0) || !ik.limit_weight.is_finite() {
            return Err(self.err(
                "ik.limit_weight",
                format!("must be finite and >= 0, got {}", ik.limit_weight),
            ));
        }
        for (field, values) in [
            ("robot.velocity_limits", &self.robot.velocity_limits),
            ("robot.acceleration_limits", &self.robot.acceleration_limits),
            ("robot.jerk_limits", &self.robot.jerk_limits),
        ] {
            let bad = |v: f64| !(v > 0.0) || !v.is_finite();
            match values {
                Some(JointValues::All(v)) if bad(*v) => {
                    return Err(self.err(field, format!("must be finite and > 0, got {v}")));
                }
                Some(JointValues::Each(map)) => {
                    if let Some((name, v)) = map.iter().find(|(_, v)| bad(**v)) {
                        return Err(self.err(
                            format!("{field}.{name}"),
                            format!("must be finite and > 0, got {v}"),
                        ));
                    }
                }
                _ => {}
            }
        }
        if o.patience == Some(0) {
            return Err(self.err(
                "optimizer.patience",
                "must be at least 1 (or null for no early stop)",
            ));
        }
        Ok(())
    }
}
