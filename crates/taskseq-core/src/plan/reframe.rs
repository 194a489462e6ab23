//! A plan's Cartesian reference again for new frame poses (docs/METHOD.md 11.4): the moved
//! task's task-parameterized model reproduced for its frames' new poses (8.1, 8.4), regressed
//! on its clock (2.2, 7.3), and every task blended again (3.1, 7.4, 8.5). The activations, the
//! other tasks' references, the via-points and the joint side of the plan are unchanged.

use nalgebra::{DMatrix, UnitQuaternion, Vector3};

use crate::demos::file::BASE_FRAME;
use crate::error::{Error, Result};
use crate::math::frame::FramePose;
use crate::plan::blend::{blend_references, via_points};
use crate::plan::learn::plan_frame_poses;
use crate::plan::reference::{local_times, regress_cartesian, regress_pose};
use crate::plan::schedule::{PlanConfig, Space};
use crate::plan::{PlanResult, TaskReference, Via};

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
        Ok(Reframer {
            vias: via_points(&config.tasks, space)?,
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
            orientation: blend.pose.map(|p| p.orientation),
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
        Ok(out)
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
