//! Object frames out of the arm's reach (docs/METHOD.md 8.6): refused before the IK, naming the
//! frames.

use nalgebra::{DMatrix, Vector3};

use crate::error::{Error, Result};
use crate::plan::TaskReference;
use crate::plan::schedule::PlanConfig;
use crate::robot::Chain;

/// Refuses a plan in which a task reproduced for its `frames_at_plan` asks, while it is active,
/// for a hand position outside the ball the chain can reach ([`Chain::reach`]): the frames put
/// that task's motion out of the arm's reach, and the error names them (rather than the plain IK
/// failing later, blaming the demonstrations). Tasks without object frames are left to the IK's
/// own check.
pub(crate) fn check_frames_reach(
    cfg: &PlanConfig,
    chain: &Chain,
    tasks: &[TaskReference],
    pi: &DMatrix<f64>,
    times: &[f64],
) -> Result<()> {
    let Some((center, radius)) = chain.reach() else {
        return Ok(());
    };
    let framed: Vec<usize> = (0..cfg.tasks.len())
        .filter(|&k| !cfg.tasks[k].frames_at_plan.is_empty())
        .collect();
    if framed.is_empty() {
        return Ok(());
    }
    // The farthest point out of reach of a framed task's own reference, where it is active.
    let Some((k, n, far)) = framed
        .iter()
        .flat_map(|&k| {
            tasks[k]
                .x_mean
                .iter()
                .enumerate()
                .map(move |(n, x)| (k, n, (x - center).norm()))
        })
        .filter(|&(k, n, far)| far > radius && pi[(n, k)] > 1e-3)
        .max_by(|a, b| a.2.total_cmp(&b.2))
    else {
        return Ok(());
    };
    let frames: Vec<String> = cfg.tasks[k]
        .frames_at_plan
        .iter()
        .map(|(name, f)| {
            let p = Vector3::from(f.position);
            format!(
                "{name} at [{}, {}, {}], {:.3} m from the first joint",
                f.position[0],
                f.position[1],
                f.position[2],
                (p - center).norm()
            )
        })
        .collect();
    Err(Error::Config {
        path: cfg.source.clone(),
        field: format!("tasks[{k}].frames_at_plan"),
        message: format!(
            "puts the motion out of the arm's reach: at t = {:.2} s the reference of task '{}' reproduced for these frames ({}) is {far:.3} m from the chain's first joint, farther than the {radius:.3} m the chain can reach at all; move the frames closer to the robot",
            times[n],
            cfg.tasks[k].name,
            frames.join("; ")
        ),
    })
}
