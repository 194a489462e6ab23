//! Stage 1 of [`super::prepare`]: the robot and the demonstrations (docs/METHOD.md 1). The URDF
//! and the demonstration files are read side by side, then each task's files are matched to the
//! chain's joints and checked against its forward kinematics; the plan's space (position or
//! pose) follows from what the files hold.

use std::path::PathBuf;

use rayon::prelude::*;

use crate::demos::file::{
    Demonstration, Table, demonstration_from_table, expand_patterns, parse_table,
};
use crate::demos::recording::{JointRecording, demonstration_from_joints, read_joint_states};
use crate::error::{Error, Result};
use crate::math::so3;
use crate::plan::memory::{available_memory, check_memory};
use crate::plan::schedule::{JointValues, PlanConfig, RobotConfig, Space};
use crate::robot::{Chain, ChainOptions};
use crate::rollout::bounds::JointBounds;

/// What stage 1 gives: the robot, each task's files and demonstrations, the plan's space and the
/// warnings (FK mismatches allowed by `robot.allow_fk_mismatch`), in task and file order.
pub(super) struct Loaded {
    /// URDF text.
    pub(super) urdf_text: String,
    /// The chain.
    pub(super) chain: Chain,
    /// Per task, its files and their demonstrations.
    pub(super) tasks: Vec<(Vec<PathBuf>, Vec<Demonstration>)>,
    /// What the hand tracks.
    pub(super) space: Space,
    /// Warnings, in order.
    pub(super) warnings: Vec<String>,
}

/// Loads the robot and every task's demonstrations. The demonstration files are read while the
/// URDF is; then tasks, and each task's files, load in parallel on the current rayon pool (the
/// plan's). Each result depends on its file only, and the first error and the warnings are
/// taken in order (the robot, then task by task, file by file), so the outcome does not depend
/// on the thread count. A schedule too large for the machine's memory is refused before any
/// demonstration is matched ([`check_memory`]).
pub(super) fn load(cfg: &PlanConfig) -> Result<Loaded> {
    let (robot, raw) = rayon::join(
        || load_robot(cfg),
        || {
            cfg.tasks
                .par_iter()
                .enumerate()
                .map(|(k, t)| {
                    let files = Files {
                        field: format!("tasks[{k}].demos"),
                        patterns: &t.demos,
                        topic: &t.topic,
                        frames: &t.frames,
                        task: &t.name,
                    };
                    read_files(&cfg.base_dir, &files)
                })
                .collect::<Vec<_>>()
        },
    );
    let (urdf_text, chain) = robot?;
    let d = chain.dof();
    check_memory(cfg, d, available_memory())?;
    let mut warnings = Vec::new();
    let tasks = first_error(
        cfg.tasks
            .par_iter()
            .zip(raw)
            .map(|(t, raw)| {
                let mut w = Vec::new();
                load_task(cfg.robot.allow_fk_mismatch, &t.frames, raw?, &chain, &mut w)
                    .map(|loaded| (loaded, w))
            })
            .collect(),
    )?
    .into_iter()
    .map(|(loaded, w)| {
        warnings.extend(w);
        loaded
    })
    .collect::<Vec<_>>();
    let space = check_spaces(cfg, &tasks, d)?;
    Ok(Loaded {
        urdf_text,
        chain,
        tasks,
        space,
        warnings,
    })
}

/// A demonstration file read and parsed: what needs no robot, so that it runs while the URDF
/// is read.
enum RawDemo {
    /// A CSV table, its columns not yet matched to the chain's joints.
    Table(Table),
    /// A joint-state recording (a bag folder or an MCAP file).
    Recording(JointRecording),
}

/// Where a set of demonstrations comes from: a task's `demos` (or a shell's list of files).
pub(crate) struct Files<'a> {
    /// The field the patterns come from, for errors (`tasks[0].demos`, `--demos`).
    pub(crate) field: String,
    /// File names and glob patterns.
    pub(crate) patterns: &'a [String],
    /// The joint-state topic of bags and `.mcap` files.
    pub(crate) topic: &'a str,
    /// The frames whose poses the CSVs carry (none for recordings).
    pub(crate) frames: &'a [String],
    /// The task's name, for errors.
    pub(crate) task: &'a str,
}

/// Expands the `patterns` (relative to `base_dir`) and reads every file (in parallel); each
/// file's result is kept apart so that [`load_task`] reports the first failing file in order.
fn read_files(
    base_dir: &std::path::Path,
    src: &Files<'_>,
) -> Result<(Vec<PathBuf>, Vec<Result<RawDemo>>)> {
    let files = expand_patterns(src.patterns, base_dir, &src.field)?;
    let raw = files
        .par_iter()
        .with_max_len(1)
        .map(|f| {
            let is_recording = f.is_dir() || f.extension().is_some_and(|e| e == "mcap");
            if is_recording && !src.frames.is_empty() {
                return Err(Error::config(
                    src.field.replace(".demos", ".frames"),
                    format!(
                        "task '{}' is learned in frames ({}) but {} is a recording, which carries no frame poses; convert it with `taskseq demos import` and add the columns <frame>.x, <frame>.y, <frame>.z to each CSV",
                        src.task,
                        src.frames.join(", "),
                        f.display()
                    ),
                ));
            }
            if is_recording {
                return read_joint_states(f, src.topic).map(RawDemo::Recording);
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

/// Reads and loads the demonstrations of `src` for `chain` (see [`load_task`]), with the
/// warnings of FK mismatches `allow_fk_mismatch` lets through.
pub(crate) fn load_files(
    base_dir: &std::path::Path,
    src: &Files<'_>,
    chain: &Chain,
    allow_fk_mismatch: bool,
) -> Result<(Vec<PathBuf>, Vec<Demonstration>, Vec<String>)> {
    let raw = read_files(base_dir, src)?;
    let mut warnings = Vec::new();
    let (files, demos) = load_task(allow_fk_mismatch, src.frames, raw, chain, &mut warnings)?;
    Ok((files, demos, warnings))
}

/// A task's demonstrations from its files read by [`read_files`]: columns matched to the chain's
/// joints and positions checked against (or, for recordings, computed by) its FK, file by file
/// in parallel; the first failing file in order is the error, and the warnings come in file order.
fn load_task(
    allow_fk_mismatch: bool,
    frames: &[String],
    (files, raw): (Vec<PathBuf>, Vec<Result<RawDemo>>),
    chain: &Chain,
    warnings: &mut Vec<String>,
) -> Result<(Vec<PathBuf>, Vec<Demonstration>)> {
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
                    let mut demo = demonstration_from_table(&table, f, names, frames)?;
                    fk_positions(chain, &mut demo, allow_fk_mismatch, &mut w)?;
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
    loaded: &[(Vec<PathBuf>, Vec<Demonstration>)],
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

/// How far (m) a demonstration's given hand position may be from the FK of its joints.
pub const FK_MISMATCH_M: f64 = 1e-3;

/// Largest angle (radians, 1 degree) between a demonstration's quaternion and the FK orientation
/// of its joints before the file is refused (or warned about with `robot.allow_fk_mismatch`).
pub const FK_MISMATCH_RAD: f64 = std::f64::consts::PI / 180.0;

/// Every file a plan of `cfg` reads: the URDF, then per task the demonstration files its
/// `demos` patterns expand to (bag folders as folders), all resolved against the schedule's folder.
/// A sweep ships these to workers that have no access to the driver's file system.
///
/// # Errors
///
/// [`Error::Config`] naming `tasks[k].demos` when a pattern matches nothing.
pub fn input_files(cfg: &PlanConfig) -> Result<(PathBuf, Vec<Vec<PathBuf>>)> {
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
    robot_chain(
        &cfg.robot,
        &cfg.resolve(&cfg.robot.urdf),
        cfg.source.as_deref(),
    )
}

/// [`load_robot`] of a `robot` section alone, its URDF at `urdf_path`; `source` is the schedule
/// file errors name.
pub(crate) fn robot_chain(
    robot: &RobotConfig,
    urdf_path: &std::path::Path,
    source: Option<&std::path::Path>,
) -> Result<(String, Chain)> {
    let urdf_path = urdf_path.to_owned();
    let urdf_text = std::fs::read_to_string(&urdf_path).map_err(|source| Error::Io {
        path: urdf_path.clone(),
        source,
    })?;
    let chain_opts = ChainOptions {
        joints: robot.joints.clone(),
        locked: robot.locked.clone(),
    };
    let chain = Chain::from_urdf_str(&urdf_text, &robot.base, &robot.tip, &chain_opts).map_err(
        |e| match e {
            Error::Urdf { message, .. } => Error::Urdf {
                source_name: Some(urdf_path.display().to_string()),
                message,
            },
            Error::Config { field, message, .. } => Error::Config {
                path: source.map(ToOwned::to_owned),
                field,
                message,
            },
            other => other,
        },
    )?;
    let d = chain.dof();
    if d == 0 {
        return Err(Error::config(
            "robot.joints",
            format!(
                "the chain {} -> {} has no active joint",
                robot.base, robot.tip
            ),
        ));
    }
    Ok((urdf_text, chain))
}

/// The joints' limits for `ik.joint_limits = "hard"`: the chain's position limits,
/// `robot.velocity_limits` over the URDF's velocity limits, and `robot.acceleration_limits`
/// (none by default). Errors name `robot.velocity_limits.<joint>` (or the acceleration field)
/// when the joint is not an active joint of the chain.
pub(super) fn joint_bounds(cfg: &PlanConfig, chain: &Chain) -> Result<JointBounds> {
    let d = chain.dof();
    Ok(JointBounds {
        lower: chain.lower().to_vec(),
        upper: chain.upper().to_vec(),
        velocity: per_joint(
            cfg,
            chain,
            "robot.velocity_limits",
            &cfg.robot.velocity_limits,
            chain.velocity_limits(),
        )?,
        acceleration: per_joint(
            cfg,
            chain,
            "robot.acceleration_limits",
            &cfg.robot.acceleration_limits,
            &vec![f64::INFINITY; d],
        )?,
        dt: cfg.time.dt,
    })
}

/// `robot.jerk_limits` per active joint (`f64::INFINITY` for none).
pub(super) fn jerk_limits(cfg: &PlanConfig, chain: &Chain) -> Result<Vec<f64>> {
    let none = vec![f64::INFINITY; chain.dof()];
    per_joint(
        cfg,
        chain,
        "robot.jerk_limits",
        &cfg.robot.jerk_limits,
        &none,
    )
}

/// `values` over `default`, one per active joint; an unknown joint name is an error naming
/// `field.<joint>`.
fn per_joint(
    cfg: &PlanConfig,
    chain: &Chain,
    field: &str,
    values: &Option<JointValues>,
    default: &[f64],
) -> Result<Vec<f64>> {
    let names = chain.joint_names();
    let mut out = default.to_vec();
    match values {
        None => {}
        Some(JointValues::All(v)) => out.iter_mut().for_each(|x| *x = *v),
        Some(JointValues::Each(map)) => {
            for (name, &v) in map {
                let Some(i) = names.iter().position(|n| n == name) else {
                    return Err(Error::Config {
                        path: cfg.source.clone(),
                        field: format!("{field}.{name}"),
                        message: format!(
                            "not an active joint of the chain {} -> {}; the active joints are: {}",
                            chain.base(),
                            chain.tip(),
                            names.join(", ")
                        ),
                    });
                };
                out[i] = v;
            }
        }
    }
    Ok(out)
}

/// The values in order, or the first error in order (not whichever thread failed first).
pub(super) fn first_error<T>(results: Vec<Result<T>>) -> Result<Vec<T>> {
    results.into_iter().collect()
}
