//! Everything before the optimization (docs/METHOD.md 1-3.6): load the robot and the
//! demonstrations, fit each task's models, regress them on the grid, blend, and precompute the
//! objective.

use std::time::Instant;

use nalgebra::{DMatrix, DVector, Matrix3, Vector3};
use rayon::prelude::*;

use crate::cancel::CancelToken;
use crate::error::{Error, Result};
use crate::math::frame::FramePose;
use crate::math::inverse_sym3;
use crate::math::so3;
use crate::mixture::gmm::tp::{TpData, TpGmm};
use crate::mixture::gmm::{Gmm, GmmConfig};
use crate::mixture::gmr::{DEFAULT_JITTER, Regressor};
use crate::plan::schedule::Space;
use crate::plan::schedule::{
    DEFAULT_VIA_ORIENTATION_STD, DEFAULT_VIA_WIDTH, PlanConfig, TaskConfig,
};
use crate::plan::{BlendedPose, Prepared, TaskPose, TaskReference, Via};
use crate::plan::{pose, reach};
use crate::robot::{Chain, ChainOptions};
use crate::rollout::cost::{CostTerms, JointReferences};
use crate::rollout::ik::{IkMode, IkProblem, StepGeometry};
use crate::rollout::limits::{JointLimits, LimitPenalty};
use crate::rollout::objective::Objective;
use crate::sequence::basis::basis_functions;
use crate::sequence::blend::{Keyframes, activations, gaussian_product};
use crate::sequence::demos::{
    BASE_FRAME, Demonstration, Table, demonstration_from_table, expand_patterns, parse_table,
};
use crate::sequence::recording::{JointRecording, demonstration_from_joints, read_joint_states};

/// A demonstration file read and parsed: what needs no robot, so that it runs while the URDF
/// is read.
enum RawDemo {
    /// A CSV table, its columns not yet matched to the chain's joints.
    Table(Table),
    /// A joint-state recording (a bag folder or an MCAP file).
    Recording(JointRecording),
}

/// Expands a task's `demos` patterns and reads every file (in parallel); each file's result is
/// kept apart so that [`load_task`] reports the first failing file in order.
fn read_task(
    cfg: &PlanConfig,
    k: usize,
    task: &TaskConfig,
) -> Result<(Vec<std::path::PathBuf>, Vec<Result<RawDemo>>)> {
    let files = expand_patterns(&task.demos, &cfg.base_dir, &format!("tasks[{k}].demos"))?;
    let raw = files
        .par_iter()
        .with_max_len(1)
        .map(|f| {
            let is_recording = f.is_dir() || f.extension().is_some_and(|e| e == "mcap");
            if is_recording && !task.frames.is_empty() {
                return Err(Error::config(
                    format!("tasks[{k}].frames"),
                    format!(
                        "task '{}' is learned in frames ({}) but {} is a recording, which carries no frame poses; convert it with `taskseq demos import` and add the columns <frame>.x, <frame>.y, <frame>.z to each CSV",
                        task.name,
                        task.frames.join(", "),
                        f.display()
                    ),
                ));
            }
            if is_recording {
                return read_joint_states(f, &task.topic).map(RawDemo::Recording);
            }
            let text = std::fs::read_to_string(f).map_err(|source| Error::Io {
                path: f.clone(),
                source,
            })?;
            parse_table(&text, f).map(RawDemo::Table)
        })
        .collect();
    Ok((files, raw))
}

/// A task's demonstrations from its files read by [`read_task`]: columns matched to the chain's
/// joints and positions checked against (or, for recordings, computed by) its FK, file by file
/// in parallel; the first failing file in order is the error, and the warnings come in file order.
fn load_task(
    cfg: &PlanConfig,
    task: &TaskConfig,
    (files, raw): (Vec<std::path::PathBuf>, Vec<Result<RawDemo>>),
    chain: &Chain,
    warnings: &mut Vec<String>,
) -> Result<(Vec<std::path::PathBuf>, Vec<Demonstration>)> {
    let names = chain.joint_names();
    let demos = files
        .par_iter()
        .zip(raw)
        .with_max_len(1)
        .map(|(f, raw)| {
            let mut w = Vec::new();
            let demo = match raw? {
                RawDemo::Recording(rec) => {
                    let q = rec.select(names)?;
                    demonstration_from_joints(chain, f, rec.t, q)
                }
                RawDemo::Table(table) => {
                    let mut demo = demonstration_from_table(&table, f, names, &task.frames)?;
                    fk_positions(chain, &mut demo, cfg.robot.allow_fk_mismatch, &mut w)?;
                    demo
                }
            };
            Ok((demo, w))
        })
        .collect();
    let demos = first_error(demos)?
        .into_iter()
        .map(|(demo, w)| {
            warnings.extend(w);
            demo
        })
        .collect();
    Ok((files, demos))
}

/// The plan's `space`: each task's `tasks[].space` (explicit, or `pose` when every demonstration
/// has quaternions). A task whose demonstrations mix files with and without quaternions, or that
/// asks for `pose` without them, is an error naming the files; tasks of different spaces are an
/// error naming them; a pose plan needs at least 6 active joints.
fn check_spaces(
    cfg: &PlanConfig,
    loaded: &[(Vec<std::path::PathBuf>, Vec<Demonstration>)],
    dof: usize,
) -> Result<Space> {
    let mut spaces = Vec::with_capacity(cfg.tasks.len());
    for (k, (task, (_, demos))) in cfg.tasks.iter().zip(loaded).enumerate() {
        let with: Vec<&Demonstration> = demos.iter().filter(|d| !d.quat.is_empty()).collect();
        let without: Vec<&Demonstration> = demos.iter().filter(|d| d.quat.is_empty()).collect();
        let field = format!("tasks[{k}].space");
        let space = match task.space {
            Some(s) => s,
            None if !with.is_empty() && !without.is_empty() => {
                return Err(Error::config(
                    &field,
                    format!(
                        "task '{}': {} has quaternion columns qx, qy, qz, qw but {} has none; give every demonstration of a task the same columns, or set \"space\": \"position\" to use the positions only",
                        task.name,
                        with[0].path.display(),
                        without[0].path.display()
                    ),
                ));
            }
            None if without.is_empty() => Space::Pose,
            None => Space::Position,
        };
        if space == Space::Pose
            && let Some(d) = without.first()
        {
            return Err(Error::config(
                &field,
                format!(
                    "task '{}' is \"pose\" but {} has no quaternion columns qx, qy, qz, qw (`taskseq demos import --space pose` writes them from the joints)",
                    task.name,
                    d.path.display()
                ),
            ));
        }
        spaces.push(space);
    }
    let name = |s: Space| match s {
        Space::Pose => "pose",
        Space::Position => "position",
    };
    let first = spaces[0];
    if let Some(k) = spaces.iter().position(|&s| s != first) {
        return Err(Error::config(
            format!("tasks[{k}].space"),
            format!(
                "task '{}' is a {} task but task '{}' is a {} task; every task of a plan must track the same space: set \"space\": \"position\" on the pose tasks to plan positions only, or give every task quaternion columns",
                cfg.tasks[k].name,
                name(spaces[k]),
                cfg.tasks[0].name,
                name(first)
            ),
        ));
    }
    if first == Space::Pose && dof < 6 {
        return Err(Error::config(
            "robot.joints",
            format!(
                "the tasks are pose tasks (position and orientation, 6 constraints) but the chain {} -> {} has {dof} active joints; a pose task needs at least 6 (set \"space\": \"position\" on the tasks to track the position only)",
                cfg.robot.base, cfg.robot.tip
            ),
        ));
    }
    Ok(first)
}

/// Fills a joint-only demonstration's positions from FK, or checks the given ones against FK:
/// more than [`FK_MISMATCH_M`] apart is an error naming the file and line (a warning when
/// `allow` is set). Given quaternions are checked the same way against the FK orientation, to
/// [`FK_MISMATCH_RAD`].
fn fk_positions(
    chain: &Chain,
    demo: &mut Demonstration,
    allow: bool,
    warnings: &mut Vec<String>,
) -> Result<()> {
    let mut ws = chain.workspace();
    let mut fk = Vec::with_capacity(demo.len());
    let mut worst_angle = (0, 0.0);
    for n in 0..demo.len() {
        chain.fk_unchecked(demo.q_row(n), &mut ws);
        fk.push([ws.position[0], ws.position[1], ws.position[2]]);
        if let Some(q) = demo.quat.get(n) {
            let r = so3::from_rotation_matrix(&ws.rotation);
            let given = nalgebra::UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(
                q[3], q[0], q[1], q[2],
            ));
            let a = so3::angle_between(&r, &given);
            if a > worst_angle.1 {
                worst_angle = (n, a);
            }
        }
    }
    if worst_angle.1 > FK_MISMATCH_RAD {
        let (n, a) = worst_angle;
        let message = format!(
            "data row {} (t = {}): qx, qy, qz, qw are {:.3} degrees from the forward kinematics of its joints (tolerance {} degrees); check that the quaternions are (qx, qy, qz, qw) of the tip frame {} in the base frame {}, or pass --allow-fk-mismatch (robot.allow_fk_mismatch)",
            n + 1,
            demo.t[n],
            a.to_degrees(),
            FK_MISMATCH_RAD.to_degrees(),
            chain.tip(),
            chain.base()
        );
        fk_mismatch(demo, allow, warnings, message)?;
    }
    if demo.x.is_empty() {
        demo.x = fk;
        return Ok(());
    }
    let (worst, err) = (0..demo.len())
        .map(|n| {
            let e: f64 = (0..3)
                .map(|a| (demo.x[n][a] - fk[n][a]).powi(2))
                .sum::<f64>()
                .sqrt();
            (n, e)
        })
        .fold((0, 0.0), |a, b| if b.1 > a.1 { b } else { a });
    if err > FK_MISMATCH_M {
        let message = format!(
            "data row {} (t = {}): x, y, z are {:.2} mm from the forward kinematics of its joints (tolerance {} mm); check that the file's joints and hand positions belong to the schedule's chain {} -> {}, drop the x, y, z columns to have them computed, or pass --allow-fk-mismatch (robot.allow_fk_mismatch)",
            worst + 1,
            demo.t[worst],
            err * 1e3,
            FK_MISMATCH_M * 1e3,
            chain.base(),
            chain.tip()
        );
        fk_mismatch(demo, allow, warnings, message)?;
    }
    Ok(())
}

/// A demonstration that disagrees with FK: an error naming the file, or with `allow` a warning.
fn fk_mismatch(
    demo: &Demonstration,
    allow: bool,
    warnings: &mut Vec<String>,
    message: String,
) -> Result<()> {
    if !allow {
        return Err(Error::Parse {
            path: demo.path.clone(),
            position: None,
            message,
        });
    }
    warnings.push(format!("{}: {message}", demo.path.display()));
    Ok(())
}

/// The largest allocations a plan makes, with the schedule field that drives each: the basis
/// functions Phi (N x O), the exact gradient's per-step storage (N x d^2 per start), the
/// covariance of CMA-ES and PI^BB-CMA (dim^2, dim = O d, three copies) and PI^2's rollouts
/// (L x dim noise per update). In bytes.
pub fn memory_estimate(cfg: &PlanConfig, d: usize) -> Vec<(&'static str, f64)> {
    let o = &cfg.optimizer;
    let n = cfg.time.n_steps() as f64;
    let basis = o.basis.count as f64;
    let dim = basis * d as f64;
    let d2 = (d * d) as f64;
    let mut out = vec![("optimizer.basis.count", 8.0 * n * basis)];
    out.push((
        "time.dt",
        8.0 * n * (d2 + 8.0 * d as f64) * o.repetitions.max(1) as f64,
    ));
    out.push(("optimizer.basis.count", 3.0 * 8.0 * dim * dim));
    out.push(("optimizer.rollouts", 8.0 * o.rollouts as f64 * dim * 2.0));
    out
}

/// Refuses a schedule whose largest allocation exceeds `available` bytes (when known), naming the
/// field that drives it and the estimate, instead of letting the allocator abort the process.
fn check_memory(cfg: &PlanConfig, d: usize, available: Option<f64>) -> Result<()> {
    let Some(available) = available else {
        return Ok(());
    };
    let (field, need) = memory_estimate(cfg, d)
        .into_iter()
        .fold(("", 0.0), |a, b| if b.1 > a.1 { b } else { a });
    if need > available {
        return Err(Error::Config {
            path: cfg.source.clone(),
            field: field.to_owned(),
            message: format!(
                "this schedule needs about {:.1} GB for one allocation driven by {field} (N = {} grid steps, {} basis functions, d = {d}), more than the {:.1} GB this machine has available",
                need / 1e9,
                cfg.time.n_steps(),
                cfg.optimizer.basis.count,
                available / 1e9
            ),
        });
    }
    Ok(())
}

/// `MemAvailable` from /proc/meminfo in bytes (Linux); None elsewhere.
pub fn available_memory() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024.0)
}

/// How far (m) a demonstration's given hand position may be from the FK of its joints.
pub const FK_MISMATCH_M: f64 = 1e-3;

/// Largest angle (radians, 1 degree) between a demonstration's quaternion and the FK orientation
/// of its joints before the file is refused (or warned about with `robot.allow_fk_mismatch`).
pub const FK_MISMATCH_RAD: f64 = std::f64::consts::PI / 180.0;

/// The EM settings of a task.
fn gmm_config(task: &TaskConfig, cancel: &CancelToken) -> GmmConfig {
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
fn fit_cartesian(task: &TaskConfig, demos: &[Demonstration], config: &GmmConfig) -> Result<Gmm> {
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

/// Loads the inputs, fits the models, regresses, blends and precomputes the objective.
pub fn prepare(cfg: &PlanConfig) -> Result<Prepared> {
    prepare_cancellable(cfg, &CancelToken::default())
}

/// [`prepare`] whose EM fits stop with [`Error::Cancelled`] once `cancel` is raised.
pub fn prepare_cancellable(cfg: &PlanConfig, cancel: &CancelToken) -> Result<Prepared> {
    let start = Instant::now();
    cfg.validate()?;
    let mut warnings = Vec::new();
    // 1. Robot and demonstrations. The demonstration files are read while the URDF is; then
    // tasks, and each task's files, load in parallel on the current rayon pool (the plan's, see
    // `plan`). Each result depends on its file only, and the first error and the warnings are
    // taken in order (the robot, then task by task, file by file), so the outcome does not
    // depend on the thread count.
    let (robot, raw) = rayon::join(
        || load_robot(cfg),
        || {
            cfg.tasks
                .par_iter()
                .enumerate()
                .map(|(k, t)| read_task(cfg, k, t))
                .collect::<Vec<_>>()
        },
    );
    let (urdf_text, chain) = robot?;
    let d = chain.dof();
    check_memory(cfg, d, available_memory())?;
    let loaded = first_error(
        cfg.tasks
            .par_iter()
            .zip(raw)
            .map(|(t, raw)| {
                let mut w = Vec::new();
                load_task(cfg, t, raw?, &chain, &mut w).map(|loaded| (loaded, w))
            })
            .collect(),
    )?
    .into_iter()
    .map(|(loaded, w)| {
        warnings.extend(w);
        loaded
    })
    .collect::<Vec<_>>();
    let space = check_spaces(cfg, &loaded, d)?;
    let t_load = start.elapsed().as_secs_f64();

    // 2. Models and references.
    let times = cfg.time.grid();
    let pi = task_activations(cfg, &times)?;
    let tasks = first_error(
        cfg.tasks
            .par_iter()
            .zip(loaded)
            .map(|(task, (files, demos))| {
                task_reference(task, (files, demos), d, &times, space, cancel)
            })
            .collect(),
    )?;
    let vias = via_points(cfg, space)?;
    warnings.extend(cfg.via_conflicts());
    let (x_ref, x_ref_cov, pose) = match space {
        Space::Position => {
            let (x, c) = blend(&tasks, &vias, &pi, &times)?;
            (x, c, None)
        }
        Space::Pose => {
            let x_mean: Vec<&[Vector3<f64>]> = tasks.iter().map(|t| &t.x_mean[..]).collect();
            let poses: Vec<&TaskPose> = tasks
                .iter()
                .map(|t| t.pose.as_ref().expect("pose tasks in a pose plan"))
                .collect();
            let (x, c, p) = pose::blend_pose(&x_mean, &poses, &vias, &pi, &times)?;
            (x, c, Some(p))
        }
    };
    reach::check_frames_reach(cfg, &chain, &tasks, &pi, &times)?;
    let blend_jump_max = largest_jump(&x_ref, &times);
    if blend_jump_max.0 > cfg.ik.blend_jump_warning {
        warnings.push(format!(
            "the blended Cartesian mean jumps {:.1} mm in one step at t = {:.2} s (threshold {:.1} mm): the tightest task dominates the product until its activation is nearly 0; use longer activation ramps",
            blend_jump_max.0 * 1e3,
            blend_jump_max.1,
            cfg.ik.blend_jump_warning * 1e3
        ));
    }

    if let Some(p) = &pose {
        let (a, t) = p.jump_max;
        if a > cfg.ik.orientation_jump_warning {
            warnings.push(format!(
                "the blended orientation turns {:.1} degrees in one step at t = {t:.2} s (threshold {:.1} degrees): the task with the tightest orientation covariance dominates the product as soon as its activation is above 0; use longer activation ramps",
                a.to_degrees(),
                cfg.ik.orientation_jump_warning.to_degrees()
            ));
        }
    }

    // 3. The objective.
    let objective = build_objective(
        cfg,
        &chain,
        &tasks,
        &pi,
        &times,
        &x_ref,
        &x_ref_cov,
        pose.as_ref(),
        &mut warnings,
    )?;
    let t_model = start.elapsed().as_secs_f64();

    Ok(Prepared {
        config: cfg.clone(),
        chain,
        urdf_text,
        times,
        activations: pi,
        tasks,
        x_ref,
        x_ref_cov,
        blend_jump_max,
        pose,
        vias,
        objective,
        warnings,
        start,
        t_load,
        t_model,
    })
}

/// Every file a plan of `cfg` reads: the URDF, then per task the demonstration files its
/// `demos` patterns expand to (bag folders as folders), all resolved against the schedule's folder.
/// A sweep ships these to workers that have no access to the driver's file system.
///
/// # Errors
///
/// [`Error::Config`] naming `tasks[k].demos` when a pattern matches nothing.
pub fn input_files(cfg: &PlanConfig) -> Result<(std::path::PathBuf, Vec<Vec<std::path::PathBuf>>)> {
    let urdf = cfg.resolve(&cfg.robot.urdf);
    let demos = cfg
        .tasks
        .iter()
        .enumerate()
        .map(|(k, t)| expand_patterns(&t.demos, &cfg.base_dir, &format!("tasks[{k}].demos")))
        .collect::<Result<_>>()?;
    Ok((urdf, demos))
}

/// Reads the URDF and builds the chain; errors name the URDF file or the schedule field.
/// The schedule's URDF text and chain (`robot.urdf`, `base`, `tip`, `joints`, `locked`); errors name the
/// URDF file or the schedule field.
pub fn load_robot(cfg: &PlanConfig) -> Result<(String, Chain)> {
    let urdf_path = cfg.resolve(&cfg.robot.urdf);
    let urdf_text = std::fs::read_to_string(&urdf_path).map_err(|source| Error::Io {
        path: urdf_path.clone(),
        source,
    })?;
    let chain_opts = ChainOptions {
        joints: cfg.robot.joints.clone(),
        locked: cfg.robot.locked.clone(),
    };
    let chain = Chain::from_urdf_str(&urdf_text, &cfg.robot.base, &cfg.robot.tip, &chain_opts)
        .map_err(|e| match e {
            Error::Urdf { message, .. } => Error::Urdf {
                source_name: Some(urdf_path.display().to_string()),
                message,
            },
            Error::Config { field, message, .. } => Error::Config {
                path: cfg.source.clone(),
                field,
                message,
            },
            other => other,
        })?;
    let d = chain.dof();
    if d == 0 {
        return Err(Error::config(
            "robot.joints",
            format!(
                "the chain {} -> {} has no active joint",
                cfg.robot.base, cfg.robot.tip
            ),
        ));
    }
    Ok((urdf_text, chain))
}

/// The activations pi_k(t_n) from the schedule's keyframes, N x K.
fn task_activations(cfg: &PlanConfig, times: &[f64]) -> Result<DMatrix<f64>> {
    let kf: Vec<Keyframes> = cfg
        .tasks
        .iter()
        .map(|t| Keyframes {
            task: t.name.clone(),
            points: cfg.activation.keyframes[&t.name]
                .iter()
                .map(|p| (p[0], p[1]))
                .collect(),
        })
        .collect();
    activations(&kf, cfg.activation.interpolation, times).map_err(|e| match e {
        Error::Config { field, message, .. } => Error::Config {
            path: cfg.source.clone(),
            field,
            message,
        },
        other => other,
    })
}

/// The values in order, or the first error in order (not whichever thread failed first).
fn first_error<T>(results: Vec<Result<T>>) -> Result<Vec<T>> {
    results.into_iter().collect()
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

/// Fits a task's models and regresses them on its local clock over the grid. The Cartesian (or
/// pose) model and the joint model are fitted side by side.
fn task_reference(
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
    let local_t: Vec<f64> = times
        .iter()
        .map(|&t| (t - task.start).clamp(0.0, duration))
        .collect();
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
            let rc = Regressor::new(&cart, &[0], DEFAULT_JITTER)?.predict(&local)?;
            let x_mean = (0..n_steps)
                .map(|n| Vector3::new(rc.mean[(n, 0)], rc.mean[(n, 1)], rc.mean[(n, 2)]))
                .collect();
            let x_cov = rc
                .covariances
                .iter()
                .map(|c| Matrix3::from_fn(|i, j| c[(i, j)]))
                .collect();
            (cart, joint, x_mean, x_cov, None)
        }
        Space::Pose => {
            let config = gmm_config(task, cancel);
            let (pose_model, joint) = rayon::join(
                || pose::fit_pose_model(task, &demos, &config),
                || fit_joint(task, &demos, d, &config),
            );
            let (pose_gmm, cart, tp) = pose_model?;
            let joint = joint?;
            let (x_mean, x_cov, mut p) = pose::regress_pose(&task.name, pose_gmm, &local_t)?;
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

/// The plan-time pose of every frame of a task, in `tasks[].frames` order (`base`: the identity;
/// the others from `tasks[].frames_at_plan`, which validation made complete).
pub(crate) fn plan_frame_poses(task: &TaskConfig) -> Result<Vec<FramePose>> {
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
fn fit_task_parameterized(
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
        .map_err(|e| e.context(format!("task '{}': task-parameterized GMM", task.name)))?;
    let cart = tp.reproduce(&plan_frame_poses(task)?).map_err(|e| {
        e.context(format!(
            "task '{}': the task-parameterized GMM for the plan's frame poses",
            task.name
        ))
    })?;
    Ok((tp, cart))
}

/// A task's joint GMM on `[t, q]`.
fn fit_joint(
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

/// The blended Cartesian means and covariances per grid point.
type Blended = (Vec<Vector3<f64>>, Vec<Matrix3<f64>>);

/// Every task's via-points (`tasks[].via`), with their defaults filled in; an orientation in a
/// position plan is an error naming the field.
fn via_points(cfg: &PlanConfig, space: Space) -> Result<Vec<Via>> {
    let mut out = Vec::new();
    for (k, task) in cfg.tasks.iter().enumerate() {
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

/// The largest per-step jump of the blended mean and when it happens.
fn largest_jump(x_ref: &[Vector3<f64>], times: &[f64]) -> (f64, f64) {
    let mut blend_jump_max = (0.0, 0.0);
    for n in 1..times.len() {
        let j = (x_ref[n] - x_ref[n - 1]).norm();
        if j > blend_jump_max.0 {
            blend_jump_max = (j, times[n]);
        }
    }
    blend_jump_max
}

/// The cost terms, the initial posture, the IK problem and the limit term.
#[allow(clippy::too_many_arguments)]
fn build_objective(
    cfg: &PlanConfig,
    chain: &Chain,
    tasks: &[TaskReference],
    pi: &DMatrix<f64>,
    times: &[f64],
    x_ref: &[Vector3<f64>],
    x_ref_cov: &[Matrix3<f64>],
    pose: Option<&BlendedPose>,
    warnings: &mut Vec<String>,
) -> Result<Objective> {
    let (k, d) = (tasks.len(), chain.dof());
    let joint_refs = |n| JointReferences {
        weights: (0..k).map(|j| pi[(n, j)]).collect(),
        means: tasks.iter().map(|t| t.q_mean[n].clone()).collect(),
        covariances: tasks.iter().map(|t| t.q_cov[n].clone()).collect(),
    };
    let (ik, reg) = (&cfg.ik, cfg.ik.regularization);

    // Initial posture.
    let q0 = initial_posture(cfg, chain, tasks, pi, &x_ref[0], pose, warnings)?;
    let (phi, _h) = basis_functions(times, cfg.optimizer.basis.count, cfg.optimizer.basis.width);
    let problem = IkProblem::new(
        chain.clone(),
        cfg.time.dt,
        x_ref.to_vec(),
        phi,
        cfg.optimizer.basis.count,
        q0,
        cfg.ik.mode,
        cfg.ik.damping,
    )?;

    let limits = match cfg.ik.joint_limits {
        JointLimits::Avoid => Some(LimitPenalty::new(
            chain.lower(),
            chain.upper(),
            cfg.ik.limit_margin,
            cfg.ik.limit_weight,
        )),
        JointLimits::Ignore => None,
    };
    match pose {
        None => {
            let terms =
                CostTerms::new(x_ref_cov, joint_refs, d, ik.null_variance, ik.damping, reg)?;
            Objective::new(problem, terms, ik.tracking_tolerance, limits)
        }
        Some(p) => {
            let terms = CostTerms::<6>::new(
                &p.covariance,
                joint_refs,
                d,
                ik.null_variance,
                ik.damping,
                reg,
            )?;
            let problem = problem.with_orientation(p.orientation.clone())?;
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

/// docs/METHOD.md 3.4: q_0 = sum_k pi_k(t_0) mu_k^J(t_0), refined by at most 50 closed-loop steps until
/// |FK(q) - mu_bar_0| < 1e-6 (for pose plans, and the orientation within 1e-6 rad of the blended
/// one); or the user's `ik.initial` (every active joint, used as given).
fn initial_posture(
    cfg: &PlanConfig,
    chain: &Chain,
    tasks: &[TaskReference],
    pi: &DMatrix<f64>,
    target: &Vector3<f64>,
    pose: Option<&BlendedPose>,
    warnings: &mut Vec<String>,
) -> Result<Vec<f64>> {
    let d = chain.dof();
    let names = chain.joint_names();
    if let Some(init) = &cfg.ik.initial {
        return user_initial(cfg, names, init);
    }
    let mut q = vec![0.0; d];
    for (k, t) in tasks.iter().enumerate() {
        for j in 0..d {
            q[j] += pi[(0, k)] * t.q_mean[0][j];
        }
    }
    if let Some(p) = pose {
        let converged = pose::refine_pose(chain, &mut q, target, &p.orientation[0], 50);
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
        if cfg.ik.mode == IkMode::OpenLoop && !converged {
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
    if cfg.ik.mode == IkMode::OpenLoop && !converged {
        warnings.push("open-loop IK keeps the initial offset for the whole motion".into());
    }
    Ok(q)
}

/// The user's `ik.initial`: every active joint, used as given; unknown joints are an error.
fn user_initial(
    cfg: &PlanConfig,
    names: &[String],
    init: &std::collections::BTreeMap<String, f64>,
) -> Result<Vec<f64>> {
    for name in init.keys() {
        if !names.contains(name) {
            return Err(Error::Config {
                path: cfg.source.clone(),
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
                path: cfg.source.clone(),
                field: "ik.initial".into(),
                message: format!("gives no value for joint '{n}'; give every active joint or null"),
            })
        })
        .collect()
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
