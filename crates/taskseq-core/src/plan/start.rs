//! Stage 5 of [`super::prepare`]: the initial posture q_0 (docs/METHOD.md 3.4), from the
//! activation-weighted joint means refined onto the blended start, or the user's `ik.initial`.

use nalgebra::{DMatrix, UnitQuaternion, Vector3, Vector6};

use crate::error::{Error, Result};
use crate::math::inverse_sym3;
use crate::math::so3;
use crate::plan::schedule::IkConfig;
use crate::plan::{BlendedPose, TaskReference};
use crate::robot::Chain;
use crate::rollout::ik::{IkMode, StepGeometry};
use crate::rollout::space::{Dim, TaskSpace};

/// The activation-weighted joint mean at the first grid point, `sum_k pi_k(t_0) mu_k^J(t_0)`.
pub(super) fn blended_joint_mean(tasks: &[TaskReference], pi: &DMatrix<f64>, d: usize) -> Vec<f64> {
    let mut q = vec![0.0; d];
    for (k, t) in tasks.iter().enumerate() {
        for j in 0..d {
            q[j] += pi[(0, k)] * t.q_mean[0][j];
        }
    }
    q
}

/// docs/METHOD.md 3.4: q_0 = `blended` ([`blended_joint_mean`]), refined by at most 50
/// closed-loop steps until |FK(q) - mu_bar_0| < 1e-6 (for pose plans, and the orientation within
/// 1e-6 rad of the blended one); or the user's `ik.initial` (every active joint, used as given;
/// `source` names the schedule in its errors).
pub(super) fn initial_posture(
    ik: &IkConfig,
    source: Option<&std::path::Path>,
    chain: &Chain,
    blended: Vec<f64>,
    target: &Vector3<f64>,
    pose: Option<&BlendedPose>,
    warnings: &mut Vec<String>,
) -> Result<Vec<f64>> {
    let d = chain.dof();
    let names = chain.joint_names();
    if let Some(init) = &ik.initial {
        return user_initial(source, names, init);
    }
    let mut q = blended;
    if let Some(p) = pose {
        let converged = refine_pose(chain, &mut q, target, &p.orientation[0], 50);
        if !converged {
            let mut ws = chain.workspace();
            chain.fk_unchecked(&q, &mut ws);
            let angle =
                so3::angle_between(&so3::from_rotation_matrix(&ws.rotation), &p.orientation[0]);
            warnings.push(format!(
                "the initial posture reaches {:.2} mm and {:.3} degrees from the blended start pose after 50 refinement steps; closed-loop IK corrects it in the first steps",
                (target - ws.position).norm() * 1e3,
                angle.to_degrees()
            ));
        }
        if ik.mode == IkMode::OpenLoop && !converged {
            warnings.push("open-loop IK keeps the initial offset for the whole motion".into());
        }
        return Ok(q);
    }
    let mut ws = chain.workspace();
    let mut converged = false;
    for _ in 0..=50 {
        chain.fk_jacobian_unchecked(&q, &mut ws);
        let r = target - ws.position;
        if r.norm() < 1e-6 {
            converged = true;
            break;
        }
        let j = &ws.jacobian;
        let a = j * j.transpose();
        let det = a.determinant();
        if det > 1e-18 {
            let step = j.transpose() * (inverse_sym3(&a, det) * r);
            for i in 0..d {
                q[i] += step[i];
            }
        } else {
            // Near a singularity (or on a chain whose tip cannot leave a plane) step with the
            // rank-dropping pseudo-inverse the rollout uses.
            let flat: Vec<f64> = (0..d)
                .flat_map(|i| [j[(0, i)], j[(1, i)], j[(2, i)]])
                .collect();
            let g = StepGeometry::<3>::from_jacobian(&flat, 0.0);
            if g.rank == 0 {
                break;
            }
            for i in 0..d {
                q[i] += (0..3).map(|k| g.jp0[3 * i + k] * r[k]).sum::<f64>();
            }
        }
    }
    if !converged {
        chain.fk_unchecked(&q, &mut ws);
        warnings.push(format!(
            "the initial posture reaches {:.2} mm from the blended start after 50 refinement steps; closed-loop IK corrects it in the first steps",
            (target - ws.position).norm() * 1e3
        ));
    }
    if ik.mode == IkMode::OpenLoop && !converged {
        warnings.push("open-loop IK keeps the initial offset for the whole motion".into());
    }
    Ok(q)
}

/// The user's `ik.initial`: every active joint, used as given; unknown joints are an error.
fn user_initial(
    source: Option<&std::path::Path>,
    names: &[String],
    init: &std::collections::BTreeMap<String, f64>,
) -> Result<Vec<f64>> {
    for name in init.keys() {
        if !names.contains(name) {
            return Err(Error::Config {
                path: source.map(std::path::Path::to_path_buf),
                field: format!("ik.initial.{name}"),
                message: format!(
                    "not an active joint; the active joints are: {}",
                    names.join(", ")
                ),
            });
        }
    }
    names
        .iter()
        .map(|n| {
            init.get(n).copied().ok_or_else(|| Error::Config {
                path: source.map(std::path::Path::to_path_buf),
                field: "ik.initial".into(),
                message: format!("gives no value for joint '{n}'; give every active joint or null"),
            })
        })
        .collect()
}

/// Refines `q` by at most `steps` closed-loop steps on the 6-D pose error with the rank-dropping
/// pseudo-inverse of the rollout, until the position is within 1e-6 m and the orientation within
/// 1e-6 rad of the target. Returns whether it converged.
fn refine_pose(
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
