//! A plan's Cartesian reference again for new frame poses (docs/METHOD.md 11.4): the moved
//! task's task-parameterized model reproduced for its frames' new poses (8.1, 8.4), regressed
//! on its clock (2.2, 7.3), and every task blended again (3.1, 7.4, 8.5). The activations, the
//! other tasks' references, the via-points and the joint side of the plan are unchanged.

use nalgebra::{DMatrix, Matrix3, UnitQuaternion, Vector3};

use crate::demos::file::BASE_FRAME;
use crate::error::{Error, Result};
use crate::math::frame::FramePose;
use crate::optim::lbfgs::lbfgs_from;
use crate::plan::blend::{blend_references, via_points};
use crate::plan::learn::plan_frame_poses;
use crate::plan::objective::{Refs, Start, objective_on};
use crate::plan::reference::{local_times, regress_cartesian, regress_pose};
use crate::plan::schedule::{PlanConfig, Space};
use crate::plan::{BlendedPose, PlanResult, TaskReference, Via};
use crate::robot::Chain;
use crate::rollout::basis::basis_functions;
use crate::rollout::bounds::JointBounds;
use crate::rollout::ik::TrajectoryRecorder;

/// The blended Cartesian reference on the plan's grid.
#[derive(Debug, Clone, PartialEq)]
pub struct Reframed {
    /// Blended position per grid point.
    pub x: Vec<Vector3<f64>>,
    /// Pose plans: blended orientation per grid point; None for position plans.
    pub orientation: Option<Vec<UnitQuaternion<f64>>>,
}

/// What reblending needs of a plan, with the current pose of every task's frames.
#[derive(Debug, Clone)]
pub struct Reframer {
    config: PlanConfig,
    tasks: Vec<TaskReference>,
    vias: Vec<Via>,
    activations: DMatrix<f64>,
    times: Vec<f64>,
    space: Space,
    poses: Vec<Vec<FramePose>>,
    /// The reference blended last (the plan's until a frame moves).
    x: Vec<Vector3<f64>>,
    x_cov: Vec<Matrix3<f64>>,
    pose: Option<BlendedPose>,
    chain: Chain,
    bounds: JointBounds,
    /// The basis functions on the whole grid and their count.
    phi: Vec<f64>,
    n_basis: usize,
}

/// The rest of a plan optimized again (docs/METHOD.md 11.5).
#[derive(Debug, Clone, PartialEq)]
pub struct Replanned {
    /// The first grid point optimized again.
    pub n0: usize,
    /// The new Theta (O x d row-major).
    pub theta: Vec<f64>,
    /// Its joint trajectory on the grid points from `n0` on (row-major).
    pub q: Vec<f64>,
    /// Its cost over those grid points.
    pub cost: f64,
    /// The cost of the Theta it started from.
    pub cost_initial: f64,
}

impl Reframer {
    /// From a plan's result (its schedule, models and activations; the demonstrations are not
    /// kept).
    pub fn new(result: &PlanResult) -> Result<Reframer> {
        let config = PlanConfig::from_json(&result.schedule_json, None, std::path::Path::new("."))
            .map_err(|e| e.context("the plan's schedule"))?;
        let space = if result.reference.pose.is_some() {
            Space::Pose
        } else {
            Space::Position
        };
        let tasks: Vec<TaskReference> = result
            .reference
            .tasks
            .iter()
            .map(|t| TaskReference {
                demos: Vec::new(),
                ..t.clone()
            })
            .collect();
        let poses = config
            .tasks
            .iter()
            .map(plan_frame_poses)
            .collect::<Result<Vec<_>>>()?;
        let l = &result.limits;
        let bounds = JointBounds {
            lower: l.lower.clone(),
            upper: l.upper.clone(),
            velocity: l.velocity.clone(),
            acceleration: l.acceleration.clone(),
            dt: config.time.dt,
        };
        let n_basis = result.optimizer.n_basis;
        let (phi, _) = basis_functions(&result.reference.t, n_basis, config.optimizer.basis.width);
        Ok(Reframer {
            vias: via_points(&config.tasks, space)?,
            x: result.reference.x.clone(),
            x_cov: result.reference.x_cov.clone(),
            pose: result.reference.pose.clone(),
            chain: result.chain.clone(),
            bounds,
            phi,
            n_basis,
            config,
            tasks,
            activations: result.reference.activations.clone(),
            times: result.reference.t.clone(),
            space,
            poses,
        })
    }

    /// The index of task `task` and of its frame `frame`; an error names what the plan has. The
    /// base frame cannot move.
    pub fn frame_index(&self, task: &str, frame: &str) -> Result<(usize, usize)> {
        let names: Vec<&str> = self.config.tasks.iter().map(|t| t.name.as_str()).collect();
        let k = names.iter().position(|n| *n == task).ok_or_else(|| {
            Error::invalid(
                "task",
                format!(
                    "no task '{task}' in the plan; its tasks are: {}",
                    names.join(", ")
                ),
            )
        })?;
        let frames = &self.config.tasks[k].frames;
        if frames.is_empty() {
            return Err(Error::invalid(
                "frame",
                format!(
                    "task '{task}' has no frames (tasks[].frames): its reference cannot follow an object"
                ),
            ));
        }
        let f = frames.iter().position(|n| n == frame).ok_or_else(|| {
            Error::invalid(
                "frame",
                format!(
                    "task '{task}' has no frame '{frame}'; its frames are: {}",
                    frames.join(", ")
                ),
            )
        })?;
        if frame == BASE_FRAME {
            return Err(Error::invalid(
                "frame",
                format!("'{BASE_FRAME}' is the robot's base frame and does not move"),
            ));
        }
        Ok((k, f))
    }

    /// The plan's schedule.
    pub fn config(&self) -> &PlanConfig {
        &self.config
    }

    /// The current pose of frame `frame` of task `task` (indices from
    /// [`Reframer::frame_index`]).
    pub fn pose(&self, task: usize, frame: usize) -> &FramePose {
        &self.poses[task][frame]
    }

    /// Moves frame `frame` of task `task` (indices from [`Reframer::frame_index`]) to `pose`
    /// and returns the reference blended again.
    pub fn move_frame(&mut self, task: usize, frame: usize, pose: FramePose) -> Result<Reframed> {
        self.move_frames(&[(task, frame, pose)])
    }

    /// Several frame moves at once (in order; a later move of the same frame wins), each moved
    /// task reproduced once and the plan blended once. On an error nothing is kept.
    pub fn move_frames(&mut self, moves: &[(usize, usize, FramePose)]) -> Result<Reframed> {
        let mut poses = self.poses.clone();
        let mut moved = Vec::new();
        for (task, frame, pose) in moves {
            poses[*task][*frame] = *pose;
            if !moved.contains(task) {
                moved.push(*task);
            }
        }
        let mut tasks = self.tasks.clone();
        for &k in &moved {
            self.reproduce(&mut tasks[k], &poses[k])?;
        }
        let mut warnings = Vec::new();
        let blend = blend_references(
            &self.config.ik,
            &tasks,
            &self.vias,
            &self.activations,
            &self.times,
            self.space,
            &mut warnings,
        )?;
        let out = Reframed {
            x: blend.x_ref,
            orientation: blend.pose.as_ref().map(|p| p.orientation.clone()),
        };
        let finite = out.x.iter().all(|x| x.iter().all(|v| v.is_finite()))
            && out
                .orientation
                .iter()
                .flatten()
                .all(|q| q.coords.iter().all(|v| v.is_finite()));
        if !finite {
            return Err(Error::InvalidInput {
                what: "frame".into(),
                message: "the reference for the frames' new poses is not finite".into(),
            });
        }
        (self.poses, self.tasks) = (poses, tasks);
        (self.x, self.x_cov, self.pose) = (out.x.clone(), blend.x_ref_cov, blend.pose);
        Ok(out)
    }

    /// The plan from grid point `n0` on, optimized again for the reference blended last: L-BFGS
    /// on the exact gradient from `theta` (warm, a tenth of the cold first step),
    /// `max_evaluations` cost-and-gradient evaluations, the rollout starting at `q0` (moved onto
    /// the new reference first) after the step `dq0` (the plan moving there).
    ///
    /// # Errors
    ///
    /// `n0` not below the grid's second-to-last point; `q0`, `dq0` or `theta` of the wrong
    /// length or not finite; a posture that cannot be moved onto the reference; a chain
    /// without the exact gradient; no finite cost.
    pub fn replan(
        &self,
        n0: usize,
        q0: Vec<f64>,
        dq0: Vec<f64>,
        theta: &[f64],
        max_evaluations: usize,
    ) -> Result<Replanned> {
        let (n, d, count) = (self.times.len(), self.chain.dof(), self.n_basis);
        if n0 + 2 > n {
            return Err(Error::invalid(
                "replan",
                format!(
                    "the plan ends at grid point {}: nothing left to optimize from {n0}",
                    n - 1
                ),
            ));
        }
        let finite = |v: &[f64], len: usize| v.len() == len && v.iter().all(|x| x.is_finite());
        if !finite(&q0, d) || !finite(&dq0, d) || !finite(theta, count * d) {
            return Err(Error::invalid(
                "replan",
                format!(
                    "expected {d} finite values in q0 and dq0 and {} in theta",
                    count * d
                ),
            ));
        }
        let q0 = self.onto_reference(n0, q0)?;
        let objective = self.tail(Start { n0, q0, dq0 })?;
        objective.gradient_supported()?;
        let mut settings = self
            .config
            .optimizer
            .lbfgs_settings(0, objective.n_params());
        settings.max_evaluations = max_evaluations.max(1);
        settings.initial_step *= 0.1;
        let res = lbfgs_from(theta.to_vec(), &settings, &|th: &[f64]| {
            objective.evaluate_with_gradient(th)
        });
        if !res.best_cost.is_finite() {
            return Err(Error::InvalidInput {
                what: "replan".into(),
                message: "no Theta tracks the new reference from this posture within ik.tracking_tolerance".into(),
            });
        }
        let mut ws = objective.workspace();
        let mut rec = TrajectoryRecorder::new(&objective.problem);
        objective
            .problem
            .rollout(&res.best_theta, &mut ws.ik, &mut rec);
        if rec.q.len() != (n - n0) * d || rec.q.iter().any(|v| !v.is_finite()) {
            return Err(Error::InvalidInput {
                what: "replan".into(),
                message: "the re-planned trajectory is not finite".into(),
            });
        }
        let cost_initial = res.history_initial();
        Ok(Replanned {
            n0,
            theta: res.best_theta,
            q: rec.q,
            cost: res.best_cost,
            cost_initial,
        })
    }

    /// The references an objective tracks: the ones blended last.
    fn refs(&self) -> Refs<'_> {
        Refs {
            tasks: &self.tasks,
            pi: &self.activations,
            x_ref: &self.x,
            x_ref_cov: &self.x_cov,
            pose: self.pose.as_ref(),
        }
    }

    /// Whether [`Reframer::replan`] can run on this plan (the exact gradient exists for it); the
    /// error says why not.
    pub fn replan_supported(&self) -> Result<()> {
        // The objective of the last interval: cheap, and of the same kind as any tail's.
        let d = self.chain.dof();
        self.tail(Start {
            n0: self.times.len() - 2,
            q0: vec![0.0; d],
            dq0: vec![0.0; d],
        })?
        .gradient_supported()
    }

    /// The objective from `start.n0` to the plan's end on the references blended last.
    fn tail(&self, start: Start) -> Result<crate::rollout::objective::Objective> {
        let count = self.n_basis;
        let phi = self.phi[start.n0 * count..].to_vec();
        let o = &self.config;
        objective_on(
            &o.ik,
            o.time.dt,
            &self.chain,
            &self.refs(),
            self.bounds.clone(),
            start,
            phi,
            count,
        )
    }

    /// `q` moved onto the reference at grid point `n` by damped least-squares IK steps of at
    /// most 0.1 rad, kept inside the position limits (the old plan's posture there tracks the old
    /// reference; a rollout must start on the new one).
    fn onto_reference(&self, n: usize, mut q: Vec<f64>) -> Result<Vec<f64>> {
        let mut ws = self.chain.workspace();
        let orientation = self.pose.as_ref().map(|p| p.orientation[n]);
        let (lower, upper) = (self.chain.lower(), self.chain.upper());
        let mut err = f64::INFINITY;
        for _ in 0..100 {
            self.chain.fk_jacobian_unchecked(&q, &mut ws);
            let mut r = (self.x[n] - ws.position).as_slice().to_vec();
            let mut rows = ws.jacobian.clone_owned().resize_vertically(3, 0.0);
            if let Some(target) = &orientation {
                let tip = crate::math::so3::from_rotation_matrix(&ws.rotation);
                r.extend_from_slice(crate::math::so3::log_at(&tip, target).as_slice());
                rows = rows.resize_vertically(6, 0.0);
                rows.view_mut((3, 0), (3, q.len())).copy_from(&ws.angular);
            }
            let e = nalgebra::DVector::from_vec(r);
            err = e.norm();
            if !err.is_finite() || err < 1e-9 {
                break;
            }
            let a = &rows * rows.transpose() + DMatrix::identity(e.len(), e.len()) * 1e-4;
            let Some(mut step) = a.cholesky().map(|c| rows.transpose() * c.solve(&e)) else {
                break;
            };
            let size = step.norm();
            if size > 0.1 {
                step *= 0.1 / size;
            }
            for (i, qi) in q.iter_mut().enumerate() {
                *qi = (*qi + step[i]).clamp(lower[i], upper[i]);
            }
        }
        if !(err <= self.config.ik.tracking_tolerance) {
            return Err(Error::InvalidInput {
                what: "replan".into(),
                message: format!(
                    "the posture could not be moved onto the new reference at t = {} s (missing it by {err:.4})",
                    self.times[n]
                ),
            });
        }
        Ok(q)
    }

    /// The plan's grid times.
    pub fn times(&self) -> &[f64] {
        &self.times
    }

    /// Task `t`'s references for its frames at `poses`: its task-parameterized model
    /// reproduced and regressed on its clock.
    fn reproduce(&self, t: &mut TaskReference, poses: &[FramePose]) -> Result<()> {
        let local = local_times(&self.times, t.start, t.duration);
        let name = t.name.clone();
        let moved = |e: Error| e.context(format!("task '{name}' for its frames' new poses"));
        match self.space {
            Space::Position => {
                let tp = t.task_parameterized.as_ref().expect("a task with frames");
                let cart = tp.reproduce(poses).map_err(moved)?;
                let (x, c, ()) =
                    regress_cartesian(&cart, &DMatrix::from_column_slice(local.len(), 1, &local))
                        .map_err(moved)?;
                (t.x_mean, t.x_cov, t.cartesian_gmm) = (x, c, cart);
            }
            Space::Pose => {
                let p = t.pose.as_ref().expect("a pose task");
                let tp = p.task_parameterized.as_ref().expect("a task with frames");
                let gmm = tp.reproduce(poses).map_err(moved)?;
                let (x, c, mut pose) = regress_pose(&name, gmm, &local).map_err(moved)?;
                pose.task_parameterized = p.task_parameterized.clone();
                (t.x_mean, t.x_cov, t.pose) = (x, c, Some(pose));
            }
        }
        Ok(())
    }
}
