//! Stage 2 of [`super::prepare`]: each task's models (docs/METHOD.md 2.1, 7.2, 8): the Cartesian
//! GMM on `[t, x]` (task-parameterized in `tasks[].frames` when given), or for a pose task the
//! mixture on R × R³ × S³, and the joint GMM on `[t, q]`, fitted by EM with the task's `gmm`
//! settings.

use nalgebra::{DMatrix, DVector};

use crate::cancel::CancelToken;
use crate::demos::file::{BASE_FRAME, Demonstration};
use crate::error::Result;
use crate::math::frame::FramePose;
use crate::mixture::gmm::tp::{TpData, TpGmm};
use crate::mixture::gmm::{Gmm, GmmConfig};
use crate::mixture::pose::tp::TpPoseGmm;
use crate::mixture::pose::{PoseData, PoseGmm};
use crate::plan::schedule::TaskConfig;

/// The EM settings of a task.
pub(super) fn gmm_config(task: &TaskConfig, cancel: &CancelToken) -> GmmConfig {
    let g = &task.gmm;
    GmmConfig {
        n_components: g.components,
        reg_covar: g.reg_covar,
        tol: g.tol,
        max_iter: g.max_iter,
        n_init: g.n_init,
        init: g.init,
        seed: g.seed,
        cancel: cancel.clone(),
        ..Default::default()
    }
}

/// A position task's Cartesian GMM on `[t, x, y, z]`.
pub(super) fn fit_cartesian(
    task: &TaskConfig,
    demos: &[Demonstration],
    config: &GmmConfig,
) -> Result<Gmm> {
    let n: usize = demos.iter().map(Demonstration::len).sum();
    let mut xc = DMatrix::zeros(n, 4);
    let mut row = 0;
    for demo in demos {
        for i in 0..demo.len() {
            xc[(row, 0)] = demo.t[i];
            for a in 0..3 {
                xc[(row, 1 + a)] = demo.x[i][a];
            }
            row += 1;
        }
    }
    Gmm::fit(&xc, config).map_err(|e| e.context(format!("task '{}': Cartesian GMM", task.name)))
}

/// The plan-time pose of every frame of a task, in `tasks[].frames` order (`base`: the identity;
/// the others from `tasks[].frames_at_plan`, which validation made complete).
pub(super) fn plan_frame_poses(task: &TaskConfig) -> Result<Vec<FramePose>> {
    task.frames
        .iter()
        .map(|f| {
            if f == BASE_FRAME {
                return Ok(FramePose::identity());
            }
            let p = &task.frames_at_plan[f];
            FramePose::from_xyzw(p.position, p.orientation.unwrap_or([0.0, 0.0, 0.0, 1.0]))
        })
        .collect()
}

/// A task's task-parameterized GMM on `[t, x, y, z]` in its frames (docs/METHOD.md 8), and its
/// reproduction for the plan-time frame poses (`tasks[].frames_at_plan`).
pub(super) fn fit_task_parameterized(
    task: &TaskConfig,
    demos: &[Demonstration],
    config: &GmmConfig,
) -> Result<(TpGmm, Gmm)> {
    let (mut t, mut x) = (Vec::new(), Vec::new());
    let mut frames: Vec<Vec<FramePose>> = vec![Vec::new(); task.frames.len()];
    for demo in demos {
        t.extend_from_slice(&demo.t);
        x.extend_from_slice(&demo.x);
        for (j, track) in demo.frames.iter().enumerate() {
            frames[j].extend_from_slice(&track.poses);
        }
    }
    let data = TpData::new(t, x, frames)?;
    let tp = TpGmm::fit(&data, config)
        .map_err(|e| e.context(format!("task '{}': task-parameterized GMM", task.name)))?
        .with_product(task.gmm.frames_product);
    let cart = tp.reproduce(&plan_frame_poses(task)?).map_err(|e| {
        e.context(format!(
            "task '{}': the task-parameterized GMM for the plan's frame poses",
            task.name
        ))
    })?;
    Ok((tp, cart))
}

/// A task's joint GMM on `[t, q]`.
pub(super) fn fit_joint(
    task: &TaskConfig,
    demos: &[Demonstration],
    d: usize,
    config: &GmmConfig,
) -> Result<Gmm> {
    let n: usize = demos.iter().map(Demonstration::len).sum();
    let mut xq = DMatrix::zeros(n, 1 + d);
    let mut row = 0;
    for demo in demos {
        for i in 0..demo.len() {
            xq[(row, 0)] = demo.t[i];
            for j in 0..d {
                xq[(row, 1 + j)] = demo.q_row(i)[j];
            }
            row += 1;
        }
    }
    Gmm::fit(&xq, config).map_err(|e| e.context(format!("task '{}': joint GMM", task.name)))
}

/// Fits a pose task's model on `[t, x, y, z, q]` of every demonstration (with `tasks[].frames`:
/// the task-parameterized model, docs/METHOD.md 8.4, reproduced for the plan's frame poses);
/// returns it with its exact marginal on `[t, x, y, z]` (the tangent coordinates of time and
/// position are Euclidean), which serves as the task's Cartesian GMM in reports and figures.
pub(super) fn fit_pose_model(
    task: &TaskConfig,
    demos: &[Demonstration],
    config: &GmmConfig,
) -> Result<(PoseGmm, Gmm, Option<TpPoseGmm>)> {
    let name = &task.name;
    let mut data: Option<PoseData> = None;
    let mut frames: Vec<Vec<FramePose>> = vec![Vec::new(); task.frames.len()];
    for demo in demos {
        let part = PoseData::new(demo.t.clone(), demo.x.clone(), demo.quat.clone())
            .map_err(|e| e.context(format!("task '{name}': {}", demo.path.display())))?;
        match &mut data {
            Some(d) => d.extend(&part),
            None => data = Some(part),
        }
        for (j, track) in demo.frames.iter().enumerate() {
            frames[j].extend_from_slice(&track.poses);
        }
    }
    let data = data.expect("a task has at least one demonstration");
    let (pose, tp) = if task.frames.is_empty() {
        let g = PoseGmm::fit(&data, config)
            .map_err(|e| e.context(format!("task '{name}': pose GMM")))?;
        (g, None)
    } else {
        let tp = TpPoseGmm::fit(&data, &frames, config)
            .map_err(|e| e.context(format!("task '{name}': task-parameterized pose GMM")))?
            .with_product(task.gmm.frames_product);
        let g = tp.reproduce(&plan_frame_poses(task)?).map_err(|e| {
            e.context(format!(
                "task '{name}': the task-parameterized pose GMM for the plan's frame poses"
            ))
        })?;
        (g, Some(tp))
    };
    let h = pose.n_components();
    let means = DMatrix::from_fn(h, 4, |k, a| {
        if a == 0 {
            pose.means_t()[k]
        } else {
            pose.means_p()[k][a - 1]
        }
    });
    let covs = pose
        .covariances()
        .iter()
        .map(|c| DMatrix::from_fn(4, 4, |i, j| c[(i, j)]))
        .collect();
    let cart = Gmm::from_params(DVector::from_column_slice(pose.weights()), means, covs)
        .map_err(|e| e.context(format!("task '{name}': position marginal of the pose GMM")))?;
    Ok((pose, cart, tp))
}
