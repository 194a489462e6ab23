//! A schedule learned from demonstrations of the whole sequence (docs/METHOD.md 12.5): the
//! demonstrations are resampled onto the base schedule's time step, their hand positions (FK)
//! and joints become the features of a [`SequenceModel`], and its Viterbi segmentation cuts each
//! into its tasks. Each task's parts are re-timed, state by state, to the mean timing, and the
//! schedule gets one task per learned task (`tasks[].start` its mean start) with the
//! activations of the switch times and their spread ([`crate::mixture::sequence::SwitchStats::activations`]) as linear
//! keyframes.
//!
//! [`Base`] reads the base schedule (robot, time step, IK, optimizer, executor; `base.rs`);
//! [`learn`] does the rest without I/O: the re-timing in `retime.rs`, the keyframes and the
//! schedule in `schedule.rs`; [`LearnedSequence::files`] gives the files a shell writes.

mod base;
mod retime;
mod schedule;

pub use base::Base;

use std::collections::BTreeMap;
use std::path::Path;

use serde::Serialize;
use serde_json::Value;

use crate::demos::file::Demonstration;
use crate::demos::recording::{demonstration_csv, demonstration_from_joints, resample};
use crate::error::{Error, Result};
use crate::mixture::sequence::{SequenceConfig, SequenceDemo, SequenceModel, SwitchStats};
use crate::plan::schedule::{Space, TimeConfig};
use crate::robot::Chain;
use retime::{Timing, task_durations};
use schedule::{pretty, round9, schedule};

/// The largest error (in activation) of the learned keyframes' linear interpolation against the
/// activations on the plan's grid.
pub const KEYFRAME_TOLERANCE: f64 = 1e-3;

/// What [`learn`] is asked: the model's settings (`n_tasks` tasks), the tasks' names and what
/// the learned tasks imitate.
#[derive(Debug, Clone, Default)]
pub struct SequenceSettings {
    /// The sequence model.
    pub model: SequenceConfig,
    /// The tasks' names, in order (empty: `task_1 .. task_K`); each a folder name of letters,
    /// digits, `_` and `-`.
    pub names: Vec<String>,
    /// The learned tasks' space: `Pose` writes each task's demonstrations with the hand's FK
    /// orientation (`qx, qy, qz, qw`) and plans pose tasks (at least 6 joints). Default
    /// (`None`): `Pose` when every demonstration has quaternion columns, else `Position`.
    pub space: Option<Space>,
}

impl SequenceSettings {
    /// Checks the model's settings and the names (K of them, unique folder names); returns the
    /// tasks' names (`task_1 .. task_K` when none are given). A shell checks its flags with it
    /// before reading anything.
    pub fn check(&self) -> Result<Vec<String>> {
        self.model.check()?;
        task_names(&self.names, self.model.n_tasks)
    }
}

/// `segmentation.json`: how each demonstration was cut and the timing learned.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Segmentation {
    /// The tasks' names, in order.
    pub tasks: Vec<String>,
    /// Per demonstration, its file and its K - 1 switch times (s from its first sample).
    pub demos: Vec<SegmentedDemo>,
    /// The switch times' means (s).
    pub switch_times_mean: Vec<f64>,
    /// Their standard deviations over the demonstrations (s).
    pub switch_times_std: Vec<f64>,
    /// Per task, the mean and standard deviation of its duration (s).
    pub durations: BTreeMap<String, TaskDuration>,
    /// Each state's mean start (s): the re-timed demonstrations' state boundaries.
    pub state_starts_mean: Vec<f64>,
    /// The time step the demonstrations were resampled to (s).
    pub dt: f64,
    /// What the learned tasks imitate.
    pub space: Space,
    /// Gaussian states per task.
    pub states_per_task: usize,
    /// EM iterations run.
    pub n_iter: usize,
    /// Whether EM converged before its `max_iter`.
    pub converged: bool,
    /// The mean log-likelihood per sample.
    pub log_likelihood: f64,
}

/// One demonstration's segmentation.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SegmentedDemo {
    /// The file it came from.
    pub file: String,
    /// Its switch times (s from its first sample).
    pub switch_times: Vec<f64>,
    /// When each of its states starts in its Viterbi segmentation (s from its first sample).
    pub state_starts: Vec<f64>,
}

/// A task's duration over the demonstrations.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TaskDuration {
    /// Mean (s).
    pub mean: f64,
    /// Standard deviation (s, `1/n`).
    pub std: f64,
}

/// A learned sequence: the schedule, the re-timed demonstrations of each task, the segmentation.
#[derive(Debug, Clone)]
pub struct LearnedSequence {
    /// The schedule (`schedule.json`): the base's sections, `time.duration` the demonstrations'
    /// mean length, one task per learned task with its demonstrations `<name>/demo_*.csv` and
    /// `start`, and the learned activations.
    pub schedule: Value,
    /// The segmentation (`segmentation.json`).
    pub segmentation: Segmentation,
    /// The demonstrations as the model saw them: resampled onto the time step, from t = 0.
    pub demos: Vec<Demonstration>,
    /// Per demonstration, the task of each of its samples.
    pub labels: Vec<Vec<usize>>,
    /// Per task, its part of each demonstration re-timed to the mean timing (from t = 0).
    pub task_demos: Vec<Vec<Demonstration>>,
    /// The plan's grid.
    pub grid: Vec<f64>,
    /// The activations on the grid (rows of K), which the keyframes interpolate to
    /// [`KEYFRAME_TOLERANCE`].
    pub activations: Vec<f64>,
    /// The fitted model.
    pub model: SequenceModel,
    /// What of the base schedule was not used (its tasks' fields but `gmm`, tasks of other
    /// names), for the shells to show.
    pub warnings: Vec<String>,
}

impl LearnedSequence {
    /// The tasks' names.
    pub fn names(&self) -> &[String] {
        &self.segmentation.tasks
    }

    /// The files of the learned sequence, by their path in its folder: `schedule.json`,
    /// `segmentation.json` and `<name>/demo_<i>.csv` (`t, x, y, z, <joints>`).
    pub fn files(&self, chain: &Chain) -> Result<Vec<(String, Vec<u8>)>> {
        let pose = self.segmentation.space == Space::Pose;
        let mut out = vec![
            ("schedule.json".to_owned(), pretty(&self.schedule)?),
            ("segmentation.json".to_owned(), pretty(&self.segmentation)?),
        ];
        for (name, demos) in self.names().iter().zip(&self.task_demos) {
            for (i, demo) in demos.iter().enumerate() {
                out.push((
                    format!("{name}/demo_{i}.csv"),
                    demonstration_csv(demo, chain, pose).into_bytes(),
                ));
            }
        }
        Ok(out)
    }
}

/// Learns the sequence of `demos` (each a demonstration of the whole job, the tasks in the same
/// order) and builds its schedule on `base` (docs/METHOD.md 12.5).
///
/// # Errors
///
/// Bad settings or names; a demonstration too short for the model (fewer than two samples per
/// state after resampling) or with no segmentation under it, named by its file; EM failures.
pub fn learn(
    base: &Base,
    demos: &[Demonstration],
    settings: &SequenceSettings,
) -> Result<LearnedSequence> {
    let names = settings.check()?;
    if demos.is_empty() {
        return Err(Error::invalid("demos", "no demonstration of the sequence"));
    }
    let space = space_of(settings.space, demos, base.chain.dof())?;
    let (resampled, features) = resample_all(base, demos)?;
    let model = SequenceModel::fit(&features, &settings.model).map_err(|e| by_file(e, demos))?;
    // One Viterbi segmentation per demonstration gives the switches, the labels and the timing.
    let starts = features
        .iter()
        .zip(demos)
        .map(|(f, d)| model.segment_states(f).map_err(|e| on_file(e, &d.path)))
        .collect::<Result<Vec<_>>>()?;
    let (k, p, dt) = (names.len(), settings.model.states_per_task, base.dt);
    let switches: Vec<Vec<f64>> = starts
        .iter()
        .zip(&resampled)
        .map(|(st, r)| (1..k).map(|j| r.t[st[j * p]]).collect())
        .collect();
    let lengths: Vec<f64> = resampled.iter().map(|r| r.len() as f64 * dt).collect();
    let stats = SwitchStats::of(&switches, &lengths);
    let timing = Timing::of(&starts, &resampled, dt);
    let mut task_demos = vec![Vec::with_capacity(demos.len()); k];
    for (i, demo) in resampled.iter().enumerate() {
        for (kk, parts) in task_demos.iter_mut().enumerate() {
            let states = kk * p..(kk + 1) * p;
            parts.push(timing.retime(base, demo, &starts[i], states, &names[kk])?);
        }
    }
    let grid = TimeConfig {
        duration: round9(timing.duration),
        dt,
        controller_rate: None,
    }
    .grid();
    let activations = stats.activations(&grid, dt);
    let segmentation = Segmentation {
        tasks: names.clone(),
        demos: (0..demos.len())
            .map(|i| SegmentedDemo {
                file: demos[i].path.display().to_string(),
                switch_times: switches[i].clone(),
                state_starts: starts[i].iter().map(|&n| resampled[i].t[n]).collect(),
            })
            .collect(),
        switch_times_mean: stats.mean.clone(),
        switch_times_std: stats.std.clone(),
        durations: task_durations(&names, &switches, &lengths),
        state_starts_mean: timing.starts.clone(),
        dt,
        space,
        states_per_task: p,
        n_iter: model.n_iter(),
        converged: model.converged(),
        log_likelihood: model.lower_bound(),
    };
    let schedule = schedule(base, (&names, space), &timing, p, (&grid, &activations))?;
    let labels = starts
        .iter()
        .zip(&resampled)
        .map(|(st, r)| labels(st, r.len(), p))
        .collect();
    Ok(LearnedSequence {
        schedule,
        segmentation,
        warnings: base.ignored(&names),
        demos: resampled,
        labels,
        task_demos,
        grid,
        activations,
        model,
    })
}

/// The task of each of `len` samples of a demonstration whose states start at `starts`.
fn labels(starts: &[usize], len: usize, p: usize) -> Vec<usize> {
    let mut task = vec![0; len];
    for (s, &first) in starts.iter().enumerate() {
        let end = starts.get(s + 1).copied().unwrap_or(len);
        task[first..end].fill(s / p);
    }
    task
}

/// The learned tasks' space: the given one, or pose when every demonstration has quaternions;
/// pose needs 6 joints.
fn space_of(given: Option<Space>, demos: &[Demonstration], d: usize) -> Result<Space> {
    let space = given.unwrap_or(if demos.iter().all(|d| !d.quat.is_empty()) {
        Space::Pose
    } else {
        Space::Position
    });
    if space == Space::Pose && d < 6 {
        return Err(Error::invalid(
            "space",
            format!("pose tasks need a chain of at least 6 active joints; this one has {d}"),
        ));
    }
    Ok(space)
}

/// The tasks' names: the given ones checked (K of them, unique folder names), or `task_<k>`.
fn task_names(given: &[String], k: usize) -> Result<Vec<String>> {
    if given.is_empty() {
        return Ok((1..=k).map(|i| format!("task_{i}")).collect());
    }
    if given.len() != k {
        return Err(Error::invalid(
            "names",
            format!("{} names for {k} tasks", given.len()),
        ));
    }
    for (i, n) in given.iter().enumerate() {
        let ok = !n.is_empty()
            && n.chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
        if !ok {
            return Err(Error::invalid(
                "names",
                format!("'{n}': a task's name is its folder's, letters, digits, '_' and '-' only"),
            ));
        }
        if given[..i].contains(n) {
            return Err(Error::invalid("names", format!("'{n}' is given twice")));
        }
    }
    Ok(given.to_vec())
}

/// Every demonstration resampled onto the time step from t = 0 (hand positions by FK), and its
/// features: per sample the hand position, then the joints.
fn resample_all(
    base: &Base,
    demos: &[Demonstration],
) -> Result<(Vec<Demonstration>, Vec<SequenceDemo>)> {
    let d = base.chain.dof();
    let mut resampled = Vec::with_capacity(demos.len());
    let mut features = Vec::with_capacity(demos.len());
    for demo in demos {
        if demo.len() < 2 {
            return Err(on_file(
                Error::Data(format!("{} sample(s); at least 2 are needed", demo.len())),
                &demo.path,
            ));
        }
        let t0 = demo.t[0];
        let span = demo.t[demo.len() - 1] - t0;
        check_span(&demo.path, span, base.dt, d)?;
        let t: Vec<f64> = demo.t.iter().map(|v| v - t0).collect();
        let (t, q) = resample(&t, &demo.q, d, 1.0 / base.dt);
        let r = demonstration_from_joints(&base.chain, &demo.path, t, q);
        let x: Vec<f64> = (0..r.len())
            .flat_map(|n| r.x[n].iter().chain(r.q_row(n)).copied().collect::<Vec<_>>())
            .collect();
        let f = SequenceDemo::new(r.t.clone(), x, 3 + d).map_err(|e| on_file(e, &demo.path))?;
        resampled.push(r);
        features.push(f);
    }
    Ok((resampled, features))
}

/// Refuses a demonstration whose span resampled onto `dt` would not fit in memory (a time
/// column in milliseconds or nanoseconds, say), before anything is allocated.
fn check_span(path: &Path, span: f64, dt: f64, d: usize) -> Result<()> {
    let count = (span / dt + 1e-9).floor() + 1.0;
    // Joints, positions, times and features, a few copies of each.
    let need = count * 8.0 * 3.0 * (2.0 * d as f64 + 7.0);
    let available =
        crate::plan::available_memory().unwrap_or(crate::demos::cut::MEMORY_WITHOUT_MEMINFO);
    if !(need <= available) {
        return Err(on_file(
            Error::Data(format!(
                "{span} s from its first sample to its last makes {count:.3e} samples at time.dt = {dt} s, about {:.1} GB, more than the {:.1} GB available; is its t column in seconds?",
                need / 1e9,
                available / 1e9
            )),
            path,
        ));
    }
    Ok(())
}

/// An error about one demonstration, named by its file.
fn on_file(e: Error, path: &Path) -> Error {
    let message = match e {
        Error::InvalidInput { what, message } => format!("{what}: {message}"),
        Error::Data(m) => m,
        other => return other,
    };
    Error::Parse {
        path: path.to_owned(),
        position: None,
        message,
    }
}

/// An error of the model that names a demonstration by its index (`demos[i]`, `demonstration
/// i`), named by its file instead.
fn by_file(e: Error, demos: &[Demonstration]) -> Error {
    let index = |text: &str, prefix: &str| -> Option<(usize, usize)> {
        let rest = text.strip_prefix(prefix)?;
        let digits = rest.chars().take_while(char::is_ascii_digit).count();
        Some((rest[..digits].parse().ok()?, prefix.len() + digits))
    };
    match &e {
        Error::InvalidInput { what, message } => match index(what, "demos[") {
            Some((i, _)) if i < demos.len() => {
                on_file(Error::Data(message.clone()), &demos[i].path)
            }
            _ => e,
        },
        Error::Data(m) => match index(m, "demonstration ") {
            Some((i, end)) if i < demos.len() => on_file(
                Error::Data(format!("this demonstration{}", &m[end..])),
                &demos[i].path,
            ),
            _ => e,
        },
        _ => e,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_checked_folder_names() {
        assert_eq!(task_names(&[], 2).unwrap(), ["task_1", "task_2"]);
        let n = |v: &[&str]| v.iter().map(|s| (*s).to_owned()).collect::<Vec<_>>();
        assert!(task_names(&n(&["a", "b-c_1"]), 2).is_ok());
        for bad in [
            &["a"][..],
            &["a", "a"],
            &["a", "../b"],
            &["a", ""],
            &["a", ".b"],
        ] {
            assert!(task_names(&n(bad), 2).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn errors_by_demonstration_index_name_the_file() {
        let demo = |p: &str| Demonstration {
            path: std::path::PathBuf::from(p),
            t: vec![],
            x: vec![],
            quat: vec![],
            q: vec![],
            dof: 0,
            frames: vec![],
        };
        let demos = [demo("a.csv"), demo("b.csv")];
        let e = by_file(Error::invalid("demos[1]", "too short"), &demos);
        assert_eq!(e.to_string(), "b.csv: too short");
        let e = by_file(
            Error::Data("demonstration 0 (9 samples) has none".into()),
            &demos,
        );
        assert_eq!(
            e.to_string(),
            "a.csv: this demonstration (9 samples) has none"
        );
        let e = by_file(Error::Data("a state explains no sample".into()), &demos);
        assert_eq!(e.to_string(), "a state explains no sample");
    }
}
