//! Stage 3 of [`super::prepare`]: each task regressed on its local clock over the grid
//! (docs/METHOD.md 2.2, 7.3): `tau_k(t) = clamp(t - s_k, 0, T_k)`, GMR of the Cartesian (or pose)
//! model and of the joint model at every grid point.

use nalgebra::{DMatrix, Matrix3, Matrix6, Vector3};

use crate::cancel::CancelToken;
use crate::demos::file::Demonstration;
use crate::error::Result;
use crate::mixture::gmr::{DEFAULT_JITTER, Regressor};
use crate::mixture::pose::{PoseGmm, PoseRegressor};
use crate::plan::learn::{
    fit_cartesian, fit_joint, fit_pose_model, fit_task_parameterized, gmm_config,
};
use crate::plan::schedule::{Space, TaskConfig};
use crate::plan::{TaskPose, TaskReference};

/// Positions and the position blocks of the covariances per grid point, with the pose part `P`.
pub(super) type WithPositions<P> = (Vec<Vector3<f64>>, Vec<Matrix3<f64>>, P);

/// Fits a task's models and regresses them on its local clock over the grid. The Cartesian (or
/// pose) model and the joint model are fitted side by side.
pub(super) fn task_reference(
    task: &TaskConfig,
    (files, demos): (Vec<std::path::PathBuf>, Vec<Demonstration>),
    d: usize,
    times: &[f64],
    space: Space,
    cancel: &CancelToken,
) -> Result<TaskReference> {
    let n_steps = times.len();
    let duration = demos
        .iter()
        .map(|demo| *demo.t.last().expect("non-empty demonstration"))
        .fold(0.0, f64::max);
    let local_t = local_times(times, task.start, duration);
    let local = DMatrix::from_column_slice(n_steps, 1, &local_t);
    let mut task_parameterized = None;
    let (cart, joint, x_mean, x_cov, pose) = match space {
        Space::Position => {
            let config = gmm_config(task, cancel);
            let (cart, joint) = rayon::join(
                || {
                    if task.frames.is_empty() {
                        fit_cartesian(task, &demos, &config).map(|c| (None, c))
                    } else {
                        fit_task_parameterized(task, &demos, &config).map(|(tp, c)| (Some(tp), c))
                    }
                },
                || fit_joint(task, &demos, d, &config),
            );
            let (tp, cart) = cart?;
            task_parameterized = tp;
            let joint = joint?;
            let (x_mean, x_cov, ()) = regress_cartesian(&cart, &local)?;
            (cart, joint, x_mean, x_cov, None)
        }
        Space::Pose => {
            let config = gmm_config(task, cancel);
            let (pose_model, joint) = rayon::join(
                || fit_pose_model(task, &demos, &config),
                || fit_joint(task, &demos, d, &config),
            );
            let (pose_gmm, cart, tp) = pose_model?;
            let joint = joint?;
            let (x_mean, x_cov, mut p) = regress_pose(&task.name, pose_gmm, &local_t)?;
            p.task_parameterized = tp;
            (cart, joint, x_mean, x_cov, Some(p))
        }
    };
    let rq = Regressor::new(&joint, &[0], DEFAULT_JITTER)?.predict(&local)?;
    Ok(TaskReference {
        name: task.name.clone(),
        demo_files: files,
        demos,
        duration,
        start: task.start,
        x_mean,
        x_cov,
        q_mean: (0..n_steps).map(|n| rq.mean.row(n).transpose()).collect(),
        q_cov: rq.covariances,
        cartesian_gmm: cart,
        joint_gmm: joint,
        pose,
        task_parameterized,
    })
}

/// A position task's Cartesian GMR at the local times `local` (one column): means and covariances.
pub(super) fn regress_cartesian(
    cart: &crate::mixture::gmm::Gmm,
    local: &DMatrix<f64>,
) -> Result<WithPositions<()>> {
    let rc = Regressor::new(cart, &[0], DEFAULT_JITTER)?.predict(local)?;
    let x_mean = (0..local.nrows())
        .map(|n| Vector3::new(rc.mean[(n, 0)], rc.mean[(n, 1)], rc.mean[(n, 2)]))
        .collect();
    let x_cov = rc
        .covariances
        .iter()
        .map(|c| Matrix3::from_fn(|i, j| c[(i, j)]))
        .collect();
    Ok((x_mean, x_cov, ()))
}

/// A task's local clock over the grid: `tau_k(t) = clamp(t - s_k, 0, T_k)`.
pub(super) fn local_times(times: &[f64], start: f64, duration: f64) -> Vec<f64> {
    times
        .iter()
        .map(|&t| (t - start).clamp(0.0, duration))
        .collect()
}

/// A pose task's regression at the local times `local` (docs/METHOD.md 7.3): mean positions, the
/// position blocks of the covariances, and the pose part. As for position tasks (METHOD 2.2), the
/// planner adds [`DEFAULT_JITTER`] to the diagonal of each 6 x 6 covariance.
pub(super) fn regress_pose(
    name: &str,
    gmm: PoseGmm,
    local: &[f64],
) -> Result<WithPositions<TaskPose>> {
    let reg = PoseRegressor::new(&gmm);
    let mut x = Vec::with_capacity(local.len());
    let mut xc = Vec::with_capacity(local.len());
    let mut orientation = Vec::with_capacity(local.len());
    let mut covariance = Vec::with_capacity(local.len());
    for &t in local {
        let g = reg
            .predict(t)
            .map_err(|e| e.context(format!("task '{name}': pose regression at t = {t} s")))?;
        let c = g.covariance + Matrix6::identity() * DEFAULT_JITTER;
        x.push(g.position);
        xc.push(c.fixed_view::<3, 3>(0, 0).into_owned());
        orientation.push(g.orientation);
        covariance.push(c);
    }
    Ok((
        x,
        xc,
        TaskPose {
            gmm,
            task_parameterized: None,
            orientation,
            covariance,
        },
    ))
}
