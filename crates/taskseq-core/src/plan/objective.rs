//! Stage 6 of [`super::prepare`]: the objective `Theta -> J_KL` (docs/METHOD.md 3.3-3.6): the
//! IK problem on the blended reference with the basis functions, the Theta-independent cost
//! terms of the joint mixture, and the joint-limit term.

use nalgebra::{DMatrix, Matrix3, Vector3};

use crate::error::Result;
use crate::plan::schedule::{BasisConfig, IkConfig};
use crate::plan::start::{blended_joint_mean, initial_posture};
use crate::plan::{BlendedPose, TaskReference};
use crate::robot::Chain;
use crate::rollout::basis::basis_functions;
use crate::rollout::bounds::JointBounds;
use crate::rollout::cost::{CostTerms, JointReferences};
use crate::rollout::ik::IkProblem;
use crate::rollout::limits::{JointLimits, LimitPenalty};
use crate::rollout::objective::Objective;

/// The cost terms, the initial posture, the IK problem and the limit term.
#[allow(clippy::too_many_arguments)]
pub(super) fn build_objective(
    ik: &IkConfig,
    basis: &BasisConfig,
    dt: f64,
    source: Option<&std::path::Path>,
    chain: &Chain,
    tasks: &[TaskReference],
    pi: &DMatrix<f64>,
    times: &[f64],
    x_ref: &[Vector3<f64>],
    x_ref_cov: &[Matrix3<f64>],
    pose: Option<&BlendedPose>,
    bounds: JointBounds,
    warnings: &mut Vec<String>,
) -> Result<Objective> {
    let d = chain.dof();
    // Initial posture.
    let blended = blended_joint_mean(tasks, pi, d);
    let q0 = initial_posture(ik, source, chain, blended, &x_ref[0], pose, warnings)?;
    let (phi, _h) = basis_functions(times, basis.count, basis.width);
    if ik.joint_limits == JointLimits::Hard {
        warn_outside(chain, &q0, warnings);
    }
    let refs = Refs {
        tasks,
        pi,
        x_ref,
        x_ref_cov,
        pose,
    };
    let start = Start {
        n0: 0,
        q0,
        dq0: vec![0.0; d],
    };
    objective_on(ik, dt, chain, &refs, bounds, start, phi, basis.count)
}

/// Where an objective's rollouts start: grid point `n0`, posture `q0`, the step before it `dq0`.
pub(super) struct Start {
    pub(super) n0: usize,
    pub(super) q0: Vec<f64>,
    pub(super) dq0: Vec<f64>,
}

/// What an objective tracks: the tasks' joint references with their activations and the
/// blended Cartesian (or pose) reference, all on the plan's whole grid.
pub(super) struct Refs<'a> {
    pub(super) tasks: &'a [TaskReference],
    pub(super) pi: &'a DMatrix<f64>,
    pub(super) x_ref: &'a [Vector3<f64>],
    pub(super) x_ref_cov: &'a [Matrix3<f64>],
    pub(super) pose: Option<&'a BlendedPose>,
}

/// The objective over the grid points from `start.n0` on, starting at `start.q0` after the
/// step `start.dq0`, with `phi` the basis functions' rows of those grid points (`count` per row): the whole plan for `n0 = 0`, the
/// rest of it for the executor's re-planning (docs/METHOD.md 11.5).
#[allow(clippy::too_many_arguments)]
pub(super) fn objective_on(
    ik: &IkConfig,
    dt: f64,
    chain: &Chain,
    refs: &Refs<'_>,
    bounds: JointBounds,
    start: Start,
    phi: Vec<f64>,
    count: usize,
) -> Result<Objective> {
    let (k, d) = (refs.tasks.len(), chain.dof());
    let Start { n0, q0, dq0 } = start;
    let (tasks, pi) = (refs.tasks, refs.pi);
    let joint_refs = |n: usize| JointReferences {
        weights: (0..k).map(|j| pi[(n0 + n, j)]).collect(),
        means: tasks.iter().map(|t| t.q_mean[n0 + n].clone()).collect(),
        covariances: tasks.iter().map(|t| t.q_cov[n0 + n].clone()).collect(),
    };
    let reg = ik.regularization;
    let problem = IkProblem::new(
        chain.clone(),
        dt,
        refs.x_ref[n0..].to_vec(),
        phi,
        count,
        q0,
        ik.mode,
        ik.damping,
    )?
    .with_initial_step(dq0)?;
    let problem = if ik.joint_limits == JointLimits::Hard {
        problem.with_bounds(bounds)?
    } else {
        problem
    };

    let limits = ik.joint_limits.penalized().then(|| {
        LimitPenalty::new(
            chain.lower(),
            chain.upper(),
            ik.limit_margin,
            ik.limit_weight,
        )
    });
    match refs.pose {
        None => {
            let terms = CostTerms::new(
                &refs.x_ref_cov[n0..],
                joint_refs,
                d,
                ik.null_variance,
                ik.damping,
                reg,
            )?;
            Objective::new(problem, terms, ik.tracking_tolerance, limits)
        }
        Some(p) => {
            let terms = CostTerms::<6>::new(
                &p.covariance[n0..],
                joint_refs,
                d,
                ik.null_variance,
                ik.damping,
                reg,
            )?;
            let problem = problem.with_orientation(p.orientation[n0..].to_vec())?;
            Objective::new_pose(
                problem,
                terms,
                ik.tracking_tolerance,
                ik.orientation_tolerance,
                limits,
            )
        }
    }
}

/// `ik.joint_limits = "hard"` with a start outside a joint's position limits: not an error, the
/// joint returns at the allowed rates (docs/METHOD.md 9.3); each such joint gets a warning.
fn warn_outside(chain: &Chain, q0: &[f64], warnings: &mut Vec<String>) {
    for (i, name) in chain.joint_names().iter().enumerate() {
        let (lo, hi) = (chain.lower()[i], chain.upper()[i]);
        if !(lo..=hi).contains(&q0[i]) {
            warnings.push(format!(
                "the start posture has joint '{name}' at {:.6}, outside its limits [{lo:.6}, {hi:.6}]; with ik.joint_limits = \"hard\" it returns inside at the allowed velocity and acceleration",
                q0[i]
            ));
        }
    }
}
