//! The base schedule of a learned sequence: its sections, robot and time step, checked before
//! any demonstration is read.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde_json::{Map, Value, json};

use super::Demonstration;
use crate::demos::recording::{check_joint_samples, demonstration_from_joints};
use crate::error::{Error, Result};
use crate::plan::load::{Files, load_files, robot_chain};
use crate::plan::schedule::{PlanConfig, RobotConfig};
use crate::robot::Chain;

/// The base schedule of a learned sequence: its sections (all but `tasks` and `activation`,
/// which are learned), its robot's chain and its time step.
#[derive(Debug, Clone)]
pub struct Base {
    pub(super) sections: Map<String, Value>,
    pub(super) chain: Chain,
    pub(super) urdf: PathBuf,
    pub(super) dt: f64,
    pub(super) allow_fk_mismatch: bool,
    /// The base's `tasks[].gmm` by task name: a learned task of that name keeps them.
    pub(super) task_gmm: BTreeMap<String, Value>,
    /// The base's tasks: their names and their fields but `name` and `gmm` (not used).
    pub(super) base_tasks: Vec<(String, Vec<String>)>,
    pub(super) source: Option<PathBuf>,
    pub(super) base_dir: PathBuf,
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
    pub(super) fn ignored(&self, names: &[String]) -> Vec<String> {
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
        check_joint_samples(name, &t, &q, self.chain.dof())?;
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
