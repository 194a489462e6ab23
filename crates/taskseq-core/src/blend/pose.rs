//! The activation-weighted product of Gaussians on R³ × S³ (docs/METHOD.md 7.4, 8): the pose
//! blend, solved by Gauss-Newton ([`pose_product`]), in precision form so a via-point may leave
//! its orientation free ([`pose_product_precisions`], [`via_precision`]).

use nalgebra::{Matrix6, UnitQuaternion, Vector3, Vector6};

use crate::error::{Error, Result};
use crate::math::so3;
use crate::mixture::pose::PoseGaussian;

/// The activation-weighted product of Gaussians on R³ × S³ (docs/METHOD.md 7.4): minimizes
/// `sum_k pi_k |[p - mu_p,k; Log_{mu_q,k}(q)]|²_{inv(Sigma_k)}` by Gauss-Newton from the task with
/// the largest weight, stopping when the step is below 1e-12 (m and rad) or after
/// [`BLEND_MAX_ITER`] iterations. Returns the pose with `Sigma_bar = inv(sum_k pi_k inv(Sigma_k))`
/// and the iterations used. Tasks with weight 0 are skipped; when exactly one task is active its
/// Gaussian is returned unchanged (orientation made canonical, 0 iterations), as
/// [`crate::blend::product::gaussian_product`] does for positions.
pub fn pose_product(
    positions: &[Vector3<f64>],
    orientations: &[UnitQuaternion<f64>],
    covariances: &[Matrix6<f64>],
    weights: &[f64],
) -> Result<PoseGaussian> {
    let mut active = (0..weights.len()).filter(|&k| weights[k] > 0.0);
    if let (Some(k), None) = (active.next(), active.next()) {
        return Ok(PoseGaussian {
            position: positions[k],
            orientation: so3::canonical(&orientations[k]),
            covariance: covariances[k],
            iterations: 0,
        });
    }
    let precs = task_precisions(covariances, weights)?;
    pose_product_precisions(positions, orientations, &precs, weights)
}

/// [`pose_product`] given the Gaussians' precisions instead of their covariances, so that a
/// Gaussian may leave a direction free (a zero block: a via-point without orientation). The
/// weighted precision sum must be positive definite; no single-Gaussian shortcut is taken.
pub fn pose_product_precisions(
    positions: &[Vector3<f64>],
    orientations: &[UnitQuaternion<f64>],
    precs: &[Matrix6<f64>],
    weights: &[f64],
) -> Result<PoseGaussian> {
    let mut lam = Matrix6::zeros();
    for (p, &w) in precs.iter().zip(weights) {
        if w != 0.0 {
            lam += w * p;
        }
    }
    let heaviest = (0..weights.len())
        .max_by(|&a, &b| weights[a].total_cmp(&weights[b]))
        .unwrap_or(0);
    let mut p = positions[heaviest];
    let mut q = orientations[heaviest];
    let sbar = lam.cholesky().map(|ch| ch.inverse()).ok_or_else(|| {
        Error::not_positive_definite("blended pose precision", "check the tasks' covariances")
    })?;
    let sbar = 0.5 * (sbar + sbar.transpose());
    let mut iterations = 0;
    while iterations < BLEND_MAX_ITER {
        iterations += 1;
        let mut g = Vector6::zeros();
        for k in 0..weights.len() {
            if weights[k] == 0.0 {
                continue;
            }
            let dp = positions[k] - p;
            let dr = so3::log_at(&q, &orientations[k]);
            g += weights[k] * precs[k] * Vector6::new(dp[0], dp[1], dp[2], dr[0], dr[1], dr[2]);
        }
        let delta = sbar * g;
        p += delta.fixed_rows::<3>(0);
        q = so3::exp_at(&q, &delta.fixed_rows::<3>(3).into_owned());
        if delta.norm() < 1e-12 {
            break;
        }
    }
    Ok(PoseGaussian {
        position: p,
        orientation: so3::canonical(&q),
        covariance: sbar,
        iterations,
    })
}

/// The tasks' pose precisions `inv(Sigma_k)` (zero for a task with weight 0), the form
/// [`pose_product_precisions`] takes.
pub fn task_precisions(covariances: &[Matrix6<f64>], weights: &[f64]) -> Result<Vec<Matrix6<f64>>> {
    let mut precs = Vec::with_capacity(weights.len());
    for (k, (c, &w)) in covariances.iter().zip(weights).enumerate() {
        if w == 0.0 {
            precs.push(Matrix6::zeros());
            continue;
        }
        let p = c.cholesky().map(|ch| ch.inverse()).ok_or_else(|| {
            Error::not_positive_definite(
                format!("pose covariance of task {k} in the blend"),
                "increase the task's reg_covar or give demonstrations that vary",
            )
        })?;
        precs.push(p);
    }
    Ok(precs)
}

/// A via-point's precision in the pose product (docs/METHOD.md 8):
/// `blockdiag(I / std², I / orientation_std²)`, or `blockdiag(I / std², 0)` when it gives no
/// orientation (`orientation_std` is `None`), so the rotation stays free.
pub fn via_precision(std: f64, orientation_std: Option<f64>) -> Matrix6<f64> {
    let mut lam = Matrix6::zeros();
    for a in 0..3 {
        lam[(a, a)] = 1.0 / (std * std);
    }
    if let Some(s) = orientation_std {
        for a in 3..6 {
            lam[(a, a)] = 1.0 / (s * s);
        }
    }
    lam
}

/// Iteration cap of [`pose_product`].
pub const BLEND_MAX_ITER: usize = 30;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_blend_of_one_task_is_that_task_and_of_two_equal_ones_the_midpoint() {
        let c = Matrix6::identity() * 0.01;
        let (p0, q0) = (
            Vector3::new(0.1, 0.2, 0.3),
            so3::exp(&Vector3::new(0.0, 0.0, 0.4)),
        );
        let (p1, q1) = (
            Vector3::new(0.3, 0.2, 0.1),
            so3::exp(&Vector3::new(0.0, 0.0, -0.4)),
        );
        let b = pose_product(&[p0, p1], &[q0, q1], &[c, c * 4.0], &[1.0, 0.0]).unwrap();
        let (p, q, s, it) = (b.position, b.orientation, b.covariance, b.iterations);
        assert_eq!(
            (p, so3::to_xyzw(&q), it),
            (p0, so3::to_xyzw(&so3::canonical(&q0)), 0)
        );
        assert_eq!(s, c);
        let b = pose_product(&[p0, p1], &[q0, q1], &[c, c], &[0.5, 0.5]).unwrap();
        let (p, q) = (b.position, b.orientation);
        assert!((p - Vector3::new(0.2, 0.2, 0.2)).norm() < 1e-15);
        assert!(so3::angle_between(&q, &UnitQuaternion::identity()) < 1e-12);
    }
}
