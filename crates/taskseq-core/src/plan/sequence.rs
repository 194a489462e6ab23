//! A schedule learned from demonstrations of the whole sequence (docs/METHOD.md 12.5): the
//! demonstrations are resampled onto the base schedule's time step, their hand positions (FK)
//! and joints become the features of a [`SequenceModel`], and its Viterbi segmentation cuts each
//! into its tasks. Each task's parts are re-timed, state by state, to the mean timing, and the
//! schedule gets one task per learned task (`tasks[].start` its mean start) with the
//! activations of the switch times and their spread ([`crate::mixture::sequence::SwitchStats::activations`]) as linear
//! keyframes.
//!
//! [`Base`] reads the base schedule (robot, time step, IK, optimizer, executor); [`learn`] does
//! the rest without I/O, and [`LearnedSequence::files`] gives the files a shell writes.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Serialize;
use serde_json::{Map, Value, json};

use crate::demos::file::Demonstration;
use crate::demos::recording::{demonstration_csv, demonstration_from_joints, resample};
use crate::error::{Error, Result};
use crate::mixture::sequence::{SequenceConfig, SequenceDemo, SequenceModel};
use crate::plan::load::{Files, load_files, robot_chain};
use crate::plan::schedule::{PlanConfig, RobotConfig, Space};
use crate::robot::Chain;

/// The largest error (in activation) of the learned keyframes' linear interpolation against the
/// activations on the plan's grid.
pub const KEYFRAME_TOLERANCE: f64 = 1e-3;

/// The base schedule of a learned sequence: its sections (all but `tasks` and `activation`,
/// which are learned), its robot's chain and its time step.
#[derive(Debug, Clone)]
pub struct Base {
    sections: Map<String, Value>,
    chain: Chain,
    urdf: PathBuf,
    dt: f64,
    allow_fk_mismatch: bool,
    /// The base's `tasks[].gmm` by task name: a learned task of that name keeps them.
    task_gmm: BTreeMap<String, Value>,
    source: Option<PathBuf>,
    base_dir: PathBuf,
}

impl Base {
    /// Reads a base schedule file (relative paths resolve against its folder).
    pub fn from_file(path: &Path) -> Result<Base> {
        let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
            path: path.to_owned(),
            source,
        })?;
        let dir = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d.to_owned(),
            _ => PathBuf::from("."),
        };
        Base::from_json(&text, Some(path), &dir)
    }

    /// Parses base schedule JSON: an object with `robot` and `time.dt` (`time.duration`, `tasks`
    /// and `activation` are allowed and replaced); the other sections are checked as a schedule
    /// checks them when the learned schedule is built. `source` names the file in errors.
    pub fn from_json(text: &str, source: Option<&Path>, base_dir: &Path) -> Result<Base> {
        let named = |field: &str, message: String| Error::Config {
            path: source.map(Path::to_owned),
            field: field.to_owned(),
            message,
        };
        let value: Value = serde_json::from_str(text).map_err(|e| Error::Parse {
            path: source.map_or_else(|| PathBuf::from("<schedule>"), Path::to_owned),
            position: Some((e.line(), e.column())),
            message: e.to_string(),
        })?;
        let Value::Object(mut sections) = value else {
            return Err(named(".", "a schedule is a JSON object".into()));
        };
        let robot: RobotConfig = match sections.get("robot") {
            Some(r) => {
                serde_json::from_value(r.clone()).map_err(|e| named("robot", e.to_string()))?
            }
            None => return Err(named("robot", "the base schedule needs its robot".into())),
        };
        let dt = sections
            .get("time")
            .and_then(|t| t.get("dt"))
            .and_then(Value::as_f64)
            .ok_or_else(|| named("time.dt", "the base schedule needs its time step".into()))?;
        if !(dt.is_finite() && dt > 0.0) {
            return Err(named("time.dt", format!("must be > 0 seconds, got {dt}")));
        }
        let urdf = if robot.urdf.is_absolute() {
            robot.urdf.clone()
        } else {
            base_dir.join(&robot.urdf)
        };
        let (_, chain) = robot_chain(&robot, &urdf, source)?;
        // The learned schedule lives in another folder: its URDF by an absolute path.
        let urdf = urdf.canonicalize().unwrap_or(urdf);
        let task_gmm = match sections.remove("tasks") {
            Some(Value::Array(tasks)) => tasks
                .iter()
                .filter_map(|t| Some((t.get("name")?.as_str()?.to_owned(), t.get("gmm")?.clone())))
                .collect(),
            _ => BTreeMap::new(),
        };
        sections.remove("activation");
        Ok(Base {
            sections,
            chain,
            urdf,
            dt,
            allow_fk_mismatch: robot.allow_fk_mismatch,
            task_gmm,
            source: source.map(Path::to_owned),
            base_dir: base_dir.to_owned(),
        })
    }

    /// The robot's chain.
    pub fn chain(&self) -> &Chain {
        &self.chain
    }

    /// The time step (s).
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// Reads demonstrations of the whole sequence as a schedule's `tasks[].demos` are read:
    /// demonstration CSVs (joints, with or without `x, y, z`, checked against FK), bag folders
    /// and `.mcap` files (the joint states of `topic`), or glob patterns of these, relative to
    /// `dir`; `field` names them in errors. FK mismatches allowed by `robot.allow_fk_mismatch`
    /// come back as warnings.
    pub fn read_demos(
        &self,
        patterns: &[String],
        dir: &Path,
        topic: &str,
        field: &str,
    ) -> Result<(Vec<Demonstration>, Vec<String>)> {
        let files = Files {
            field: field.to_owned(),
            patterns,
            topic,
            frames: &[],
            task: "sequence",
        };
        let (_, demos, warnings) = load_files(dir, &files, &self.chain, self.allow_fk_mismatch)?;
        Ok((demos, warnings))
    }

    /// A demonstration from joint samples (`t` strictly increasing, `q` rows of the chain's
    /// joints), named `name` in errors; hand positions from FK.
    pub fn demo_from_joints(&self, name: &str, t: Vec<f64>, q: Vec<f64>) -> Result<Demonstration> {
        let d = self.chain.dof();
        let bad = |message: String| Error::invalid(name, message);
        if q.len() != t.len() * d {
            return Err(bad(format!(
                "{} joint values for {} times of {d} joints",
                q.len(),
                t.len()
            )));
        }
        if let Some(i) = t.windows(2).position(|w| !(w[1] > w[0])) {
            return Err(bad(format!(
                "t[{}] = {} does not increase after {}",
                i + 1,
                t[i + 1],
                t[i]
            )));
        }
        if let Some(i) = t.iter().chain(&q).position(|v| !v.is_finite()) {
            return Err(bad(if i < t.len() {
                format!("t[{i}] is not finite")
            } else {
                let j = i - t.len();
                format!("q[{}, {}] is not finite", j / d, j % d)
            }));
        }
        Ok(demonstration_from_joints(
            &self.chain,
            Path::new(name),
            t,
            q,
        ))
    }
}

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
    /// The time step the demonstrations were resampled to (s).
    pub dt: f64,
    /// What the learned tasks imitate.
    pub space: Space,
    /// Gaussian states per task.
    pub states_per_task: usize,
    /// EM iterations run, and whether EM converged.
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

/// Indented JSON with a final newline, arrays of numbers (keyframes, times) on one line.
fn pretty<T: Serialize>(v: &T) -> Result<Vec<u8>> {
    let v = serde_json::to_value(v).map_err(|e| Error::Runtime(e.to_string()))?;
    let mut s = String::new();
    write_json(&v, 0, &mut s);
    s.push('\n');
    Ok(s.into_bytes())
}

/// [`pretty`]'s writer: `v` at indentation `depth`.
fn write_json(v: &Value, depth: usize, out: &mut String) {
    let pad = |d: usize| "  ".repeat(d);
    let flat = |v: &Value| match v {
        Value::Array(a) => a.iter().all(|e| !e.is_array() && !e.is_object()),
        Value::Object(_) => false,
        _ => true,
    };
    match v {
        Value::Array(a) if !a.is_empty() && !a.iter().all(flat) => {
            out.push_str("[\n");
            for (i, e) in a.iter().enumerate() {
                out.push_str(&pad(depth + 1));
                write_json(e, depth + 1, out);
                out.push_str(if i + 1 < a.len() { ",\n" } else { "\n" });
            }
            out.push_str(&pad(depth));
            out.push(']');
        }
        Value::Array(a) if a.iter().any(|e| e.is_array()) => {
            // Rows of numbers (keyframes): one per line.
            out.push_str("[\n");
            for (i, e) in a.iter().enumerate() {
                out.push_str(&pad(depth + 1));
                out.push_str(&e.to_string());
                out.push_str(if i + 1 < a.len() { ",\n" } else { "\n" });
            }
            out.push_str(&pad(depth));
            out.push(']');
        }
        Value::Object(m) if !m.is_empty() => {
            out.push_str("{\n");
            for (i, (k, e)) in m.iter().enumerate() {
                out.push_str(&pad(depth + 1));
                out.push_str(&Value::String(k.clone()).to_string());
                out.push_str(": ");
                write_json(e, depth + 1, out);
                out.push_str(if i + 1 < m.len() { ",\n" } else { "\n" });
            }
            out.push_str(&pad(depth));
            out.push('}');
        }
        other => out.push_str(&other.to_string()),
    }
}

/// `x` to 1e-9 (the grid's times without their rounding residues, activations without
/// their 1e-12 tails).
fn round9(x: f64) -> f64 {
    (x * 1e9).round() / 1e9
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
    let k = settings.model.n_tasks;
    settings.model.check()?;
    let names = task_names(&settings.names, k)?;
    if demos.is_empty() {
        return Err(Error::invalid("demos", "no demonstration of the sequence"));
    }
    let space = space_of(settings.space, demos, base.chain.dof())?;
    let (resampled, features) = resample_all(base, demos)?;
    let model = SequenceModel::fit(&features, &settings.model).map_err(|e| by_file(e, demos))?;
    let mut starts = Vec::with_capacity(demos.len());
    for (i, f) in features.iter().enumerate() {
        starts.push(
            model
                .segment_states(f)
                .map_err(|e| on_file(e, &demos[i].path))?,
        );
    }
    let (switches, stats) = model
        .switch_stats(&features)
        .map_err(|e| by_file(e, demos))?;
    let dt = base.dt;
    let timing = Timing::of(&starts, &resampled, dt);
    let p = settings.model.states_per_task;
    let mut task_demos = vec![Vec::with_capacity(demos.len()); k];
    for (i, demo) in resampled.iter().enumerate() {
        for (kk, parts) in task_demos.iter_mut().enumerate() {
            parts.push(timing.retime(base, demo, &starts[i], kk * p..(kk + 1) * p)?);
        }
    }
    let grid: Vec<f64> = (0..=(timing.duration / dt + 1e-9).floor() as usize)
        .map(|n| n as f64 * dt)
        .collect();
    let activations = stats.activations(&grid, dt);
    let labels = features
        .iter()
        .map(|f| model.segment(f))
        .collect::<Result<Vec<_>>>()?;
    let segmentation = Segmentation {
        tasks: names.clone(),
        demos: demos
            .iter()
            .zip(&switches)
            .map(|(d, s)| SegmentedDemo {
                file: d.path.display().to_string(),
                switch_times: s.clone(),
            })
            .collect(),
        switch_times_mean: stats.mean.clone(),
        switch_times_std: stats.std.clone(),
        durations: task_durations(&names, &switches, &resampled, dt),
        dt,
        space,
        states_per_task: p,
        n_iter: model.n_iter(),
        converged: model.converged(),
        log_likelihood: model.lower_bound(),
    };
    let schedule = schedule(base, (&names, space), &timing, p, (&grid, &activations))?;
    Ok(LearnedSequence {
        schedule,
        segmentation,
        demos: resampled,
        labels,
        task_demos,
        grid,
        activations,
        model,
    })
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

/// The mean timing of the states: per state the mean of its start over the demonstrations (s),
/// and the mean time of the demonstrations' last samples.
struct Timing {
    /// Mean start of each state (the first is 0).
    starts: Vec<f64>,
    /// Mean time of the last sample: the plan's duration.
    duration: f64,
}

impl Timing {
    fn of(starts: &[Vec<usize>], demos: &[Demonstration], dt: f64) -> Timing {
        let n = starts.len() as f64;
        let s = starts[0].len();
        let mean = (0..s)
            .map(|j| starts.iter().map(|st| st[j] as f64 * dt).sum::<f64>() / n)
            .collect();
        let last = demos.iter().map(|d| (d.len() - 1) as f64 * dt).sum::<f64>() / n;
        // The plan's grid ends on a sample.
        let duration = ((last / dt).round() * dt).max(dt);
        Timing {
            starts: mean,
            duration,
        }
    }

    /// The mean time state `s` starts at (`S` is the end).
    fn at(&self, s: usize) -> f64 {
        self.starts.get(s).copied().unwrap_or(self.duration)
    }

    /// The part of `demo` (segmented at `starts`) that `states` cover, from the first sample of
    /// its first state to the first of the next task (or the last sample), re-timed piecewise
    /// linearly so that each state's start falls on its mean start, onto the time step from 0.
    fn retime(
        &self,
        base: &Base,
        demo: &Demonstration,
        starts: &[usize],
        states: std::ops::Range<usize>,
    ) -> Result<Demonstration> {
        let dt = base.dt;
        let last = demo.len() - 1;
        let src: Vec<f64> = states
            .clone()
            .chain([states.end])
            .map(|s| starts.get(s).copied().unwrap_or(last).min(last) as f64 * dt)
            .collect();
        let dst: Vec<f64> = states
            .clone()
            .chain([states.end])
            .map(|s| self.at(s) - self.at(states.start))
            .collect();
        if src[src.len() - 1] <= src[0] || dst[dst.len() - 1] <= 0.0 {
            return Err(on_file(
                Error::Data(format!(
                    "states {}..{} of its segmentation hold a single sample, too few to learn a task from",
                    states.start, states.end
                )),
                &demo.path,
            ));
        }
        let d = base.chain.dof();
        let end = dst[dst.len() - 1];
        let n = (end / dt + 1e-9).floor() as usize + 1;
        let mut t = Vec::with_capacity(n);
        let mut q = Vec::with_capacity(n * d);
        let mut j = 0;
        for m in 0..n {
            let tau = m as f64 * dt;
            while j + 2 < dst.len() && tau > dst[j + 1] {
                j += 1;
            }
            let w = if dst[j + 1] > dst[j] {
                ((tau - dst[j]) / (dst[j + 1] - dst[j])).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let u = (src[j] + w * (src[j + 1] - src[j])) / dt;
            let a = (u.floor() as usize).min(last);
            let b = (a + 1).min(last);
            let f = u - a as f64;
            t.push(tau);
            q.extend((0..d).map(|i| {
                let (qa, qb) = (demo.q[a * d + i], demo.q[b * d + i]);
                if f <= 0.0 || a == b {
                    qa
                } else {
                    qa + f * (qb - qa)
                }
            }));
        }
        Ok(demonstration_from_joints(&base.chain, &demo.path, t, q))
    }
}

/// Per task, the mean and spread of its duration: from its switch in (0 for the first) to its
/// switch out (one step past the last sample for the last).
fn task_durations(
    names: &[String],
    switches: &[Vec<f64>],
    demos: &[Demonstration],
    dt: f64,
) -> BTreeMap<String, TaskDuration> {
    let n = demos.len() as f64;
    names
        .iter()
        .enumerate()
        .map(|(k, name)| {
            let of = |i: usize| {
                let from = if k == 0 { 0.0 } else { switches[i][k - 1] };
                let to = switches[i]
                    .get(k)
                    .copied()
                    .unwrap_or(demos[i].len() as f64 * dt);
                to - from
            };
            let mean = (0..demos.len()).map(of).sum::<f64>() / n;
            let var = (0..demos.len())
                .map(|i| (of(i) - mean).powi(2))
                .sum::<f64>()
                / n;
            (
                name.clone(),
                TaskDuration {
                    mean,
                    std: var.sqrt(),
                },
            )
        })
        .collect()
}

/// The keyframe times: a subset of the grid whose linear interpolation stays within
/// [`KEYFRAME_TOLERANCE`] of every task's activation (rows of `k` per grid time) at every grid
/// time, one set for all tasks so that the interpolated activations still sum to 1.
pub(crate) fn keyframe_indices(grid: &[f64], activations: &[f64], k: usize) -> Vec<usize> {
    let value = |n: usize, j: usize| activations[n * k + j];
    let fits = |a: usize, b: usize| {
        (a + 1..b).all(|m| {
            let w = (grid[m] - grid[a]) / (grid[b] - grid[a]);
            (0..k).all(|j| {
                let lin = value(a, j) + w * (value(b, j) - value(a, j));
                (lin - value(m, j)).abs() <= KEYFRAME_TOLERANCE
            })
        })
    };
    let last = grid.len() - 1;
    let mut out = vec![0];
    let mut a = 0;
    while a < last {
        // The farthest b from a whose chord fits (extended one sample at a time).
        let mut b = a + 1;
        while b < last && fits(a, b + 1) {
            b += 1;
        }
        out.push(b);
        a = b;
    }
    out
}

/// The learned schedule on the base's sections.
fn schedule(
    base: &Base,
    (names, space): (&[String], Space),
    timing: &Timing,
    p: usize,
    (grid, activations): (&[f64], &[f64]),
) -> Result<Value> {
    let k = names.len();
    let mut s = base.sections.clone();
    if let Some(Value::Object(robot)) = s.get_mut("robot") {
        robot.insert("urdf".into(), json!(base.urdf.display().to_string()));
    }
    let mut time = match s.get("time") {
        Some(Value::Object(t)) => t.clone(),
        _ => Map::new(),
    };
    time.insert("duration".into(), json!(round9(timing.duration)));
    s.insert("time".into(), Value::Object(time));
    let tasks: Vec<Value> = names
        .iter()
        .enumerate()
        .map(|(kk, name)| {
            let mut task = Map::new();
            task.insert("name".into(), json!(name));
            task.insert("demos".into(), json!([format!("{name}/demo_*.csv")]));
            task.insert("start".into(), json!(round9(timing.at(kk * p))));
            if space == Space::Pose {
                task.insert("space".into(), json!("pose"));
            }
            if let Some(gmm) = base.task_gmm.get(name) {
                task.insert("gmm".into(), gmm.clone());
            }
            Value::Object(task)
        })
        .collect();
    s.insert("tasks".into(), Value::Array(tasks));
    let knots = keyframe_indices(grid, activations, k);
    let keyframes: Map<String, Value> = names
        .iter()
        .enumerate()
        .map(|(j, name)| {
            let frames: Vec<Value> = knots
                .iter()
                .map(|&n| json!([round9(grid[n]), round9(activations[n * k + j])]))
                .collect();
            (name.clone(), Value::Array(frames))
        })
        .collect();
    s.insert(
        "activation".into(),
        json!({"interpolation": "linear", "keyframes": keyframes}),
    );
    let value = Value::Object(s);
    // The schedule is checked as `taskseq plan` will check it (the base's other sections).
    let text = serde_json::to_string(&value).map_err(|e| Error::Runtime(e.to_string()))?;
    PlanConfig::from_json(&text, base.source.as_deref(), &base.base_dir)?.check()?;
    Ok(value)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keyframes_interpolate_the_activations_within_the_tolerance() {
        let stats = crate::mixture::sequence::SwitchStats {
            mean: vec![2.0, 5.5],
            std: vec![0.3, 0.6],
            duration: 8.0,
        };
        let grid: Vec<f64> = (0..=800).map(|n| n as f64 * 0.01).collect();
        let a = stats.activations(&grid, 0.01);
        let knots = keyframe_indices(&grid, &a, 3);
        assert_eq!((knots[0], *knots.last().unwrap()), (0, 800));
        assert!(knots.len() < 200, "{} knots", knots.len());
        for w in knots.windows(2) {
            for m in w[0]..=w[1] {
                let f = (grid[m] - grid[w[0]]) / (grid[w[1]] - grid[w[0]]);
                for j in 0..3 {
                    let lin = a[w[0] * 3 + j] + f * (a[w[1] * 3 + j] - a[w[0] * 3 + j]);
                    assert!((lin - a[m * 3 + j]).abs() <= KEYFRAME_TOLERANCE);
                }
            }
        }
    }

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
            path: PathBuf::from(p),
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
