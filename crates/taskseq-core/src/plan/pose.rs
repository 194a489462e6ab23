//! The pose half of the planner (docs/METHOD.md 7): a pose task's model on R × R³ × S³ and its
//! regression on the grid, the activation-weighted blend on R³ × S³, and the 6-D refinement of
//! the initial posture.

use nalgebra::{DMatrix, DVector, Matrix3, Matrix6, UnitQuaternion, Vector3, Vector6};

use crate::error::{Error, Result};
use crate::math::frame::FramePose;
use crate::math::so3;
use crate::mixture::gmm::{Gmm, GmmConfig};
use crate::mixture::gmr::DEFAULT_JITTER;
use crate::mixture::pose::tp::TpPoseGmm;
use crate::mixture::pose::{
    PoseData, PoseGmm, PoseRegressor, pose_product, pose_product_precisions,
};
use crate::plan::prepare::plan_frame_poses;
use crate::plan::result::{BlendedPose, TaskPose, Via};
use crate::plan::schedule::TaskConfig;
use crate::robot::Chain;
use crate::rollout::ik::StepGeometry;
use crate::rollout::space::{Dim, TaskSpace};
use crate::sequence::demos::Demonstration;

/// Positions and the position blocks of the covariances per grid point, with the pose part `P`.
type WithPositions<P> = (Vec<Vector3<f64>>, Vec<Matrix3<f64>>, P);

/// Fits a pose task's model on `[t, x, y, z, q]` of every demonstration (with `tasks[].frames`:
/// the task-parameterized model, docs/METHOD.md 8.4, reproduced for the plan's frame poses);
/// returns it with its exact marginal on `[t, x, y, z]` (the tangent coordinates of time and
/// position are Euclidean), which serves as the task's Cartesian GMM in reports and figures.
pub(crate) fn fit_pose_model(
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
            .map_err(|e| e.context(format!("task '{name}': task-parameterized pose GMM")))?;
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

/// A pose task's regression at the local times `local` (docs/METHOD.md 7.3): mean positions, the
/// position blocks of the covariances, and the pose part. As for position tasks (METHOD 2.2), the
/// planner adds [`DEFAULT_JITTER`] to the diagonal of each 6 x 6 covariance.
pub(crate) fn regress_pose(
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

/// The blended pose reference per grid point (docs/METHOD.md 7.4), with its positions and the
/// position blocks of its covariances.
pub(crate) fn blend_pose(
    x_mean: &[&[Vector3<f64>]],
    poses: &[&TaskPose],
    vias: &[Via],
    pi: &DMatrix<f64>,
    times: &[f64],
) -> Result<WithPositions<BlendedPose>> {
    let (k, n_steps) = (poses.len(), times.len());
    let mut x = Vec::with_capacity(n_steps);
    let mut xc = Vec::with_capacity(n_steps);
    let mut orientation = Vec::with_capacity(n_steps);
    let mut covariance = Vec::with_capacity(n_steps);
    for n in 0..n_steps {
        let p: Vec<Vector3<f64>> = x_mean.iter().map(|m| m[n]).collect();
        let q: Vec<UnitQuaternion<f64>> = poses.iter().map(|t| t.orientation[n]).collect();
        let c: Vec<Matrix6<f64>> = poses.iter().map(|t| t.covariance[n]).collect();
        let w: Vec<f64> = (0..k).map(|j| pi[(n, j)]).collect();
        let active: Vec<&Via> = vias
            .iter()
            .filter(|v| v.activation(times[n]) > 0.0)
            .collect();
        let g = if active.is_empty() {
            pose_product(&p, &q, &c, &w)
        } else {
            via_product(p, q, &c, w, &active, times[n])
        }
        .map_err(|e| e.context(format!("blending the poses at t = {} s", times[n])))?;
        x.push(g.position);
        xc.push(g.covariance.fixed_view::<3, 3>(0, 0).into_owned());
        orientation.push(g.orientation);
        covariance.push(g.covariance);
    }
    let mut jump_max = (0.0, 0.0);
    for n in 1..n_steps {
        let a = so3::angle_between(&orientation[n - 1], &orientation[n]);
        if a > jump_max.0 {
            jump_max = (a, times[n]);
        }
    }
    Ok((
        x,
        xc,
        BlendedPose {
            orientation,
            covariance,
            jump_max,
        },
    ))
}

/// The tasks' pose product with the active via-points added in precision form (docs/METHOD.md
/// 8): a via-point's precision is `blockdiag(I / std², I / orientation_std²)`, or
/// `blockdiag(I / std², 0)` when it gives no orientation.
fn via_product(
    mut p: Vec<Vector3<f64>>,
    mut q: Vec<UnitQuaternion<f64>>,
    c: &[Matrix6<f64>],
    mut w: Vec<f64>,
    vias: &[&Via],
    t: f64,
) -> Result<crate::mixture::pose::PoseGaussian> {
    let mut precs = Vec::with_capacity(c.len() + vias.len());
    for (k, (c, &wk)) in c.iter().zip(&w).enumerate() {
        precs.push(if wk == 0.0 {
            Matrix6::zeros()
        } else {
            c.cholesky()
                .map(|ch| ch.inverse())
                .ok_or_else(|| Error::NotPositiveDefinite {
                    context: format!("pose covariance of task {k} in the blend"),
                    hint: "increase the task's reg_covar or give demonstrations that vary".into(),
                })?
        });
    }
    for via in vias {
        let mut lam = Matrix6::zeros();
        for a in 0..3 {
            lam[(a, a)] = 1.0 / (via.std * via.std);
        }
        let orientation = match via.orientation {
            Some(o) => {
                for a in 3..6 {
                    lam[(a, a)] = 1.0 / (via.orientation_std * via.orientation_std);
                }
                o
            }
            // No orientation: the rotation block stays 0, the mean's orientation is unused.
            None => UnitQuaternion::identity(),
        };
        p.push(via.position);
        q.push(orientation);
        precs.push(lam);
        w.push(via.activation(t));
    }
    pose_product_precisions(&p, &q, &precs, &w)
}

/// Refines `q` by at most `steps` closed-loop steps on the 6-D pose error with the rank-dropping
/// pseudo-inverse of the rollout, until the position is within 1e-6 m and the orientation within
/// 1e-6 rad of the target. Returns whether it converged.
pub(crate) fn refine_pose(
    chain: &Chain,
    q: &mut [f64],
    position: &Vector3<f64>,
    orientation: &UnitQuaternion<f64>,
    steps: usize,
) -> bool {
    let d = chain.dof();
    let mut ws = chain.workspace();
    let mut flat = vec![0.0; 6 * d];
    for _ in 0..=steps {
        chain.fk_jacobian_unchecked(q, &mut ws);
        let dp = position - ws.position;
        let dr = so3::log_at(&so3::from_rotation_matrix(&ws.rotation), orientation);
        if dp.norm() < 1e-6 && dr.norm() < 1e-6 {
            return true;
        }
        let r = Vector6::new(dp[0], dp[1], dp[2], dr[0], dr[1], dr[2]);
        Dim::<6>::fill_jacobian(&ws, &mut flat);
        let g = StepGeometry::<6>::from_jacobian(&flat, 0.0);
        if g.rank == 0 {
            return false;
        }
        for i in 0..d {
            q[i] += (0..6).map(|a| g.jp0[6 * i + a] * r[a]).sum::<f64>();
        }
    }
    false
}
