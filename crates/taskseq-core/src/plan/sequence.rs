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

use crate::blend::activation::{Interpolation, Keyframes, activations as interpolate};
use crate::demos::file::Demonstration;
use crate::demos::recording::{demonstration_csv, demonstration_from_joints, resample};
use crate::error::{Error, Result};
use crate::mixture::sequence::SwitchStats;
use crate::mixture::sequence::{SequenceConfig, SequenceDemo, SequenceModel};
use crate::plan::load::{Files, load_files, robot_chain};
use crate::plan::schedule::{PlanConfig, RobotConfig, Space, TimeConfig};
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
    /// The base's tasks: their names and their fields but `name` and `gmm` (not used).
    base_tasks: Vec<(String, Vec<String>)>,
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
        let tasks = match sections.remove("tasks") {
            Some(Value::Array(tasks)) => tasks,
            _ => Vec::new(),
        };
        let task_gmm = tasks
            .iter()
            .filter_map(|t| Some((t.get("name")?.as_str()?.to_owned(), t.get("gmm")?.clone())))
            .collect();
        let base_tasks = tasks
            .iter()
            .filter_map(|t| {
                let fields = t.as_object()?;
                let name = fields.get("name")?.as_str()?.to_owned();
                let rest = fields
                    .keys()
                    .filter(|f| *f != "name" && *f != "gmm")
                    .cloned()
                    .collect();
                Some((name, rest))
            })
            .collect();
        sections.remove("activation");
        check_sections(&sections, dt, source, base_dir)?;
        Ok(Base {
            sections,
            chain,
            urdf,
            dt,
            allow_fk_mismatch: robot.allow_fk_mismatch,
            task_gmm,
            base_tasks,
            source: source.map(Path::to_owned),
            base_dir: base_dir.to_owned(),
        })
    }

    /// The robot's chain.
    pub fn chain(&self) -> &Chain {
        &self.chain
    }

    /// The robot's URDF file (absolute).
    pub fn urdf(&self) -> &Path {
        &self.urdf
    }

    /// What of the base's tasks a sequence with tasks `names` does not use.
    fn ignored(&self, names: &[String]) -> Vec<String> {
        let mut out = Vec::new();
        for (name, fields) in &self.base_tasks {
            if !names.contains(name) {
                out.push(format!(
                    "the base schedule's task '{name}' is not a learned task ({}): its settings are not used",
                    names.join(", ")
                ));
            } else if !fields.is_empty() {
                out.push(format!(
                    "the base schedule's task '{name}': {} not used (a learned task keeps only the base's gmm settings)",
                    fields.join(", ")
                ));
            }
        }
        out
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

/// Checks the base's sections as a schedule's (`ik`, `optimizer`, `executor`, the robot's
/// limits, unknown fields) with a placeholder task, so that a bad base fails before any
/// demonstration is read.
fn check_sections(
    sections: &Map<String, Value>,
    dt: f64,
    source: Option<&Path>,
    base_dir: &Path,
) -> Result<()> {
    let mut probe = sections.clone();
    probe.insert("time".into(), json!({"duration": dt, "dt": dt}));
    probe.insert(
        "tasks".into(),
        json!([{"name": "sequence", "demos": ["*"]}]),
    );
    probe.insert(
        "activation".into(),
        json!({"keyframes": {"sequence": [[0.0, 1.0]]}}),
    );
    let text = serde_json::to_string(&probe).map_err(|e| Error::Runtime(e.to_string()))?;
    PlanConfig::from_json(&text, source, base_dir)?.check()?;
    Ok(())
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
        let mean: Vec<f64> = (0..s)
            .map(|j| {
                let sum: f64 = starts.iter().zip(demos).map(|(st, d)| d.t[st[j]]).sum();
                sum / n
            })
            .collect();
        let last = demos.iter().map(|d| d.t[d.len() - 1]).sum::<f64>() / n;
        // The plan's grid ends on a sample, at least one step after the last state's mean start
        // (which a last state of one or two samples could otherwise outlast).
        let after_last = (mean[s - 1] / dt - 1e-9).ceil() + 1.0;
        let duration = (last / dt).round().max(after_last) * dt;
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
        name: &str,
    ) -> Result<Demonstration> {
        let dt = base.dt;
        let last = demo.len() - 1;
        let src: Vec<f64> = states
            .clone()
            .chain([states.end])
            .map(|s| demo.t[starts.get(s).copied().unwrap_or(last).min(last)])
            .collect();
        let dst: Vec<f64> = states
            .clone()
            .chain([states.end])
            .map(|s| self.at(s) - self.at(states.start))
            .collect();
        if src[src.len() - 1] <= src[0] || dst[dst.len() - 1] <= 0.0 {
            return Err(on_file(
                Error::Data(format!(
                    "task '{name}' is a single sample at t = {} s in its segmentation, too little to learn a task from (fewer states per task, or more samples: a smaller time.dt)",
                    src[0]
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
/// switch out (`lengths`, one step past the last sample, for the last).
fn task_durations(
    names: &[String],
    switches: &[Vec<f64>],
    lengths: &[f64],
) -> BTreeMap<String, TaskDuration> {
    let n = lengths.len() as f64;
    names
        .iter()
        .enumerate()
        .map(|(k, name)| {
            let of = |i: usize| {
                let from = if k == 0 { 0.0 } else { switches[i][k - 1] };
                switches[i].get(k).copied().unwrap_or(lengths[i]) - from
            };
            let mean = (0..lengths.len()).map(of).sum::<f64>() / n;
            let var = (0..lengths.len())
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
/// [`KEYFRAME_TOLERANCE`] (less the 1e-9 the written values are rounded by) of every task's
/// activation (rows of `k` per grid time) at every grid time, one set for all tasks so that the
/// interpolated activations still sum to 1. Greedy: from each knot, the farthest grid time all
/// of whose chords so far fit, found in one pass by narrowing, per task, the interval of slopes
/// that keep every grid time passed within the tolerance.
pub(crate) fn keyframe_indices(grid: &[f64], activations: &[f64], k: usize) -> Vec<usize> {
    let tol = KEYFRAME_TOLERANCE - 1e-9;
    let value = |n: usize, j: usize| activations[n * k + j];
    let last = grid.len() - 1;
    let mut out = vec![0];
    let mut a = 0;
    let mut slopes = vec![(f64::NEG_INFINITY, f64::INFINITY); k];
    let mut b = 1;
    while b <= last {
        let fits = (0..k).all(|j| {
            let s = (value(b, j) - value(a, j)) / (grid[b] - grid[a]);
            s >= slopes[j].0 && s <= slopes[j].1
        });
        if !fits {
            // b - 1 is the farthest knot from a: start again from there.
            a = b - 1;
            out.push(a);
            slopes.fill((f64::NEG_INFINITY, f64::INFINITY));
            continue;
        }
        // b is passed: every later chord from a must stay within tol of it.
        let h = grid[b] - grid[a];
        for (j, sl) in slopes.iter_mut().enumerate() {
            let d = value(b, j) - value(a, j);
            sl.0 = sl.0.max((d - tol) / h);
            sl.1 = sl.1.min((d + tol) / h);
        }
        b += 1;
    }
    if out.last() != Some(&last) {
        out.push(last);
    }
    out
}

/// The written keyframes, as the planner reads them (checked, interpolated linearly on the grid
/// and renormalized), against the activations they stand for.
fn check_keyframes(written: &[Keyframes], grid: &[f64], activations: &[f64]) -> Result<()> {
    let k = written.len();
    let planned = interpolate(written, Interpolation::Linear, grid)?;
    for n in 0..grid.len() {
        for j in 0..k {
            let e = (planned[(n, j)] - activations[n * k + j]).abs();
            // The rounding of the written values to 1e-9, renormalized, adds a few 1e-9.
            if !(e <= KEYFRAME_TOLERANCE + 1e-8) {
                return Err(Error::Runtime(format!(
                    "the learned keyframes of task '{}' are {e:.3e} from its activation at t = {} s (tolerance {KEYFRAME_TOLERANCE})",
                    written[j].task, grid[n]
                )));
            }
        }
    }
    Ok(())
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
    let written: Vec<Keyframes> = names
        .iter()
        .enumerate()
        .map(|(j, name)| Keyframes {
            task: name.clone(),
            points: knots
                .iter()
                .map(|&n| (round9(grid[n]), round9(activations[n * k + j])))
                .collect(),
        })
        .collect();
    check_keyframes(&written, grid, activations)?;
    let keyframes: Map<String, Value> = written
        .iter()
        .map(|kf| {
            let frames = kf.points.iter().map(|&(t, v)| json!([t, v])).collect();
            (kf.task.clone(), Value::Array(frames))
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
    fn the_one_pass_keyframes_are_the_greedy_chords_of_every_sample() {
        // The greedy search written plainly: from each knot, extend while every grid time
        // between lies within the tolerance of the chord.
        let plain = |grid: &[f64], a: &[f64], k: usize| {
            let tol = KEYFRAME_TOLERANCE - 1e-9;
            let fits = |x: usize, y: usize| {
                (x + 1..y).all(|m| {
                    let w = (grid[m] - grid[x]) / (grid[y] - grid[x]);
                    (0..k).all(|j| {
                        let lin = a[x * k + j] + w * (a[y * k + j] - a[x * k + j]);
                        (lin - a[m * k + j]).abs() <= tol
                    })
                })
            };
            let (mut out, mut x) = (vec![0], 0);
            while x < grid.len() - 1 {
                let mut y = x + 1;
                while y < grid.len() - 1 && fits(x, y + 1) {
                    y += 1;
                }
                out.push(y);
                x = y;
            }
            out
        };
        for (mean, std) in [
            (vec![1.0, 1.2, 4.0], vec![0.05, 0.4, 0.01]),
            (vec![], vec![]),
        ] {
            let stats = crate::mixture::sequence::SwitchStats {
                mean,
                std,
                duration: 6.0,
            };
            let grid: Vec<f64> = (0..=600).map(|n| n as f64 * 0.01).collect();
            let k = stats.mean.len() + 1;
            let a = stats.activations(&grid, 0.01);
            assert_eq!(keyframe_indices(&grid, &a, k), plain(&grid, &a, k));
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
