//! Stage 4 of [`super::prepare`], the paper's central step (docs/METHOD.md 3.1-3.2, 7.4, 8): the
//! activations pi_k(t) from the keyframes, the via-points, and the activation-weighted product
//! of the tasks' Cartesian references, in R³ or on R³ × S³, with the via-points' precision terms.
//! The joint references stay a mixture (the objective keeps them per task).

use nalgebra::{DMatrix, DVector, Matrix3, Matrix6, UnitQuaternion, Vector3};
use rayon::prelude::*;

use crate::blend::activation::{Keyframes, activations};
use crate::blend::pose::{pose_product, pose_product_precisions, task_precisions, via_precision};
use crate::blend::product::gaussian_product;
use crate::error::{Error, Result};
use crate::math::so3;
use crate::plan::load::first_error;
use crate::plan::reference::WithPositions;
use crate::plan::schedule::{
    ActivationConfig, DEFAULT_VIA_ORIENTATION_STD, DEFAULT_VIA_WIDTH, IkConfig, Space, TaskConfig,
};
use crate::plan::{BlendedPose, Jump, TaskPose, TaskReference, Via};

/// What stage 4 gives: the blended reference per grid point and its largest one-step jump.
pub(super) struct Blend {
    /// Blended Cartesian mean per grid point.
    pub(super) x_ref: Vec<Vector3<f64>>,
    /// Blended Cartesian covariance per grid point.
    pub(super) x_ref_cov: Vec<Matrix3<f64>>,
    /// The blended pose reference of a pose plan.
    pub(super) pose: Option<BlendedPose>,
    /// Largest per-step jump of the blended mean and its time.
    pub(super) jump_max: Jump,
}

/// Blends the tasks' references (and the via-points) in the plan's space; warns (per
/// `ik.blend_jump_warning`, `ik.orientation_jump_warning`) where the blended mean jumps.
pub(super) fn blend_references(
    ik: &IkConfig,
    tasks: &[TaskReference],
    vias: &[Via],
    pi: &DMatrix<f64>,
    times: &[f64],
    space: Space,
    warnings: &mut Vec<String>,
) -> Result<Blend> {
    let (x_ref, x_ref_cov, pose) = match space {
        Space::Position => {
            let (x, c) = blend(tasks, vias, pi, times)?;
            (x, c, None)
        }
        Space::Pose => {
            let x_mean: Vec<&[Vector3<f64>]> = tasks.iter().map(|t| &t.x_mean[..]).collect();
            let poses: Vec<&TaskPose> = tasks
                .iter()
                .map(|t| t.pose.as_ref().expect("pose tasks in a pose plan"))
                .collect();
            let (x, c, p) = blend_pose(&x_mean, &poses, vias, pi, times)?;
            (x, c, Some(p))
        }
    };
    let jump_max = largest_jump(&x_ref, times);
    if jump_max.size > ik.blend_jump_warning {
        warnings.push(format!(
            "the blended Cartesian mean jumps {:.1} mm in one step at t = {:.2} s (threshold {:.1} mm): the tightest task dominates the product until its activation is nearly 0; use longer activation ramps",
            jump_max.size * 1e3,
            jump_max.t,
            ik.blend_jump_warning * 1e3
        ));
    }
    if let Some(p) = &pose {
        let Jump { size: a, t } = p.jump_max;
        if a > ik.orientation_jump_warning {
            warnings.push(format!(
                "the blended orientation turns {:.1} degrees in one step at t = {t:.2} s (threshold {:.1} degrees): the task with the tightest orientation covariance dominates the product as soon as its activation is above 0; use longer activation ramps",
                a.to_degrees(),
                ik.orientation_jump_warning.to_degrees()
            ));
        }
    }
    Ok(Blend {
        x_ref,
        x_ref_cov,
        pose,
        jump_max,
    })
}

/// The activations pi_k(t_n) from the schedule's keyframes, N x K.
pub(super) fn task_activations(
    tasks: &[TaskConfig],
    activation: &ActivationConfig,
    source: Option<&std::path::Path>,
    times: &[f64],
) -> Result<DMatrix<f64>> {
    let kf: Vec<Keyframes> = tasks
        .iter()
        .map(|t| Keyframes {
            task: t.name.clone(),
            points: activation.keyframes[&t.name]
                .iter()
                .map(|p| (p[0], p[1]))
                .collect(),
        })
        .collect();
    activations(&kf, activation.interpolation, times).map_err(|e| match e {
        Error::Config { field, message, .. } => Error::Config {
            path: source.map(std::path::Path::to_path_buf),
            field,
            message,
        },
        other => other,
    })
}

/// Every task's via-points (`tasks[].via`), with their defaults filled in; an orientation in a
/// position plan is an error naming the field.
pub(super) fn via_points(tasks: &[TaskConfig], space: Space) -> Result<Vec<Via>> {
    let mut out = Vec::new();
    for (k, task) in tasks.iter().enumerate() {
        for (v, via) in task.via.iter().enumerate() {
            let orientation = match (via.orientation, space) {
                (Some(_), Space::Position) => {
                    return Err(Error::config(
                        format!("tasks[{k}].via[{v}].orientation"),
                        "the plan tracks positions only; an orientation needs pose tasks (demonstrations with qx, qy, qz, qw)",
                    ));
                }
                (Some(q), Space::Pose) => Some(so3::from_xyzw(q).map_err(|e| {
                    Error::config(format!("tasks[{k}].via[{v}].orientation"), e.to_string())
                })?),
                (None, _) => None,
            };
            out.push(Via {
                task: task.name.clone(),
                t: via.t,
                position: Vector3::from(via.position),
                orientation,
                std: via.std,
                orientation_std: via.orientation_std.unwrap_or(DEFAULT_VIA_ORIENTATION_STD),
                width: via.width.unwrap_or(DEFAULT_VIA_WIDTH),
            });
        }
    }
    Ok(out)
}

/// The blended Cartesian means and covariances per grid point.
type Blended = (Vec<Vector3<f64>>, Vec<Matrix3<f64>>);

/// The blended Cartesian reference (docs/METHOD.md 3.1) per grid point, via-points included
/// (docs/METHOD.md 8): each adds `N(x_v, std² I)` with weight `pi_v(t)` to the product. The grid
/// points are blended in parallel ([`per_step`]).
fn blend(
    tasks: &[TaskReference],
    vias: &[Via],
    pi: &DMatrix<f64>,
    times: &[f64],
) -> Result<Blended> {
    let k = tasks.len();
    let steps = per_step(times.len(), |n| {
        let mut means: Vec<DVector<f64>> = tasks
            .iter()
            .map(|t| DVector::from_column_slice(t.x_mean[n].as_slice()))
            .collect();
        let mut covs: Vec<DMatrix<f64>> = tasks
            .iter()
            .map(|t| DMatrix::from_column_slice(3, 3, t.x_cov[n].as_slice()))
            .collect();
        let mut w: Vec<f64> = (0..k).map(|j| pi[(n, j)]).collect();
        for via in vias {
            let a = via.activation(times[n]);
            if a > 0.0 {
                means.push(DVector::from_column_slice(via.position.as_slice()));
                covs.push(DMatrix::identity(3, 3) * (via.std * via.std));
                w.push(a);
            }
        }
        let (m, s) = gaussian_product(&means, &covs, &w)
            .map_err(|e| e.context(format!("blending at t = {} s", times[n])))?;
        Ok((
            Vector3::new(m[0], m[1], m[2]),
            Matrix3::from_fn(|i, j| s[(i, j)]),
        ))
    })?;
    Ok(steps.into_iter().unzip())
}

/// The blended pose reference per grid point (docs/METHOD.md 7.4), with its positions and the
/// position blocks of its covariances.
fn blend_pose(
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
    let mut jump_max = Jump::default();
    for n in 1..n_steps {
        let a = so3::angle_between(&orientation[n - 1], &orientation[n]);
        if a > jump_max.size {
            jump_max = Jump {
                size: a,
                t: times[n],
            };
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
/// 8, [`via_precision`]).
fn via_product(
    mut p: Vec<Vector3<f64>>,
    mut q: Vec<UnitQuaternion<f64>>,
    c: &[Matrix6<f64>],
    mut w: Vec<f64>,
    vias: &[&Via],
    t: f64,
) -> Result<crate::mixture::pose::PoseGaussian> {
    let mut precs = task_precisions(c, &w)?;
    for via in vias {
        p.push(via.position);
        // No orientation: the rotation block stays 0, the mean's orientation is unused.
        q.push(via.orientation.unwrap_or_else(UnitQuaternion::identity));
        precs.push(via_precision(
            via.std,
            via.orientation.map(|_| via.orientation_std),
        ));
        w.push(via.activation(t));
    }
    pose_product_precisions(&p, &q, &precs, &w)
}

/// The largest per-step jump of the blended mean and when it happens.
fn largest_jump(x_ref: &[Vector3<f64>], times: &[f64]) -> Jump {
    let mut blend_jump_max = Jump::default();
    for n in 1..times.len() {
        let j = (x_ref[n] - x_ref[n - 1]).norm();
        if j > blend_jump_max.size {
            blend_jump_max = Jump {
                size: j,
                t: times[n],
            };
        }
    }
    blend_jump_max
}

/// `f(n)` for every grid point `n < n_steps`, in parallel on the current rayon pool, in order;
/// the error is the one of the earliest failing grid point, the one a loop would meet. For the
/// per-step setup work (the position blending), which is independent from step to step.
fn per_step<T: Send>(n_steps: usize, f: impl Fn(usize) -> Result<T> + Sync) -> Result<Vec<T>> {
    first_error(
        (0..n_steps)
            .into_par_iter()
            .with_min_len(64)
            .map(&f)
            .collect(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn per_step_keeps_the_order_and_the_earliest_error_for_any_thread_count() {
        for threads in [1, 2, 4] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let squares = pool.install(|| per_step(1000, |n| Ok(n * n))).unwrap();
            assert_eq!(squares, (0..1000).map(|n| n * n).collect::<Vec<_>>());
            // Grid points 300 and 900 fail; 900 sits in another task and may well finish first.
            let err = pool
                .install(|| {
                    per_step(1000, |n| {
                        if n == 300 || n == 900 {
                            Err(Error::invalid("step", format!("grid point {n}")))
                        } else {
                            Ok(n)
                        }
                    })
                })
                .unwrap_err();
            assert!(err.to_string().contains("grid point 300"), "{err}");
        }
    }
}
