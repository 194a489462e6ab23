//! Everything before the optimization (docs/METHOD.md 1-3.6), as its stages: [`load`](super::load)
//! the robot and the demonstrations, [`learn`](super::learn) each task's models,
//! [`reference`](super::reference) regress them on the grid, [`blend`](super::blend) the tasks,
//! find the [`start`](super::start) posture, and build the [`objective`](super::objective).

use std::time::Instant;

use rayon::prelude::*;

use crate::cancel::CancelToken;
use crate::error::Result;
use crate::plan::blend::{blend_references, task_activations, via_points};
use crate::plan::load::{first_error, jerk_limits, joint_bounds, load};
use crate::plan::objective::build_objective;
use crate::plan::reach;
use crate::plan::reference::task_reference;
use crate::plan::schedule::CheckedPlan;
use crate::plan::{Prepared, Reference};

/// Loads the inputs, fits the models, regresses, blends and precomputes the objective.
pub fn prepare(cfg: &CheckedPlan) -> Result<Prepared> {
    prepare_cancellable(cfg, &CancelToken::default())
}

/// [`prepare`] whose EM fits stop with [`crate::Error::Cancelled`] once `cancel` is raised.
pub fn prepare_cancellable(cfg: &CheckedPlan, cancel: &CancelToken) -> Result<Prepared> {
    let start = Instant::now();
    // 1. Robot and demonstrations.
    let loaded = load(cfg)?;
    let (chain, space, mut warnings) = (loaded.chain, loaded.space, loaded.warnings);
    let bounds = joint_bounds(cfg, &chain)?;
    let jerk_limits = jerk_limits(cfg, &chain)?;
    let d = chain.dof();
    let t_load = start.elapsed().as_secs_f64();

    // 2-3. Models and their references on the grid, task by task in parallel.
    let times = cfg.time.grid();
    let pi = task_activations(&cfg.tasks, &cfg.activation, cfg.source.as_deref(), &times)?;
    let tasks = first_error(
        cfg.tasks
            .par_iter()
            .zip(loaded.tasks)
            .map(|(task, (files, demos))| {
                task_reference(task, (files, demos), d, &times, space, cancel)
            })
            .collect(),
    )?;

    // 4. The blend.
    let vias = via_points(&cfg.tasks, space)?;
    warnings.extend(cfg.via_conflicts());
    warnings.extend(cfg.frames_product_unused());
    let blend = blend_references(&cfg.ik, &tasks, &vias, &pi, &times, space, &mut warnings)?;
    reach::check_frames_reach(cfg, &chain, &tasks, &pi, &times)?;

    // 5-6. The start posture and the objective.
    let objective = build_objective(
        &cfg.ik,
        &cfg.optimizer.basis,
        cfg.time.dt,
        cfg.source.as_deref(),
        &chain,
        &tasks,
        &pi,
        &times,
        &blend.x_ref,
        &blend.x_ref_cov,
        blend.pose.as_ref(),
        bounds.clone(),
        &mut warnings,
    )?;
    let t_model = start.elapsed().as_secs_f64();

    Ok(Prepared {
        config: cfg.clone(),
        chain,
        urdf_text: loaded.urdf_text,
        reference: Reference {
            t: times,
            activations: pi,
            tasks,
            x: blend.x_ref,
            x_cov: blend.x_ref_cov,
            jump_max: blend.jump_max,
            pose: blend.pose,
        },
        vias,
        objective,
        bounds,
        jerk_limits,
        warnings,
        start,
        t_load,
        t_model,
    })
}
