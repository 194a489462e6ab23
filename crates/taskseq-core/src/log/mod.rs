//! The logs of a plan, shared by the CLI and the Python package: the MCAP log in one of two
//! [`LogFormat`]s ([`write_log`]) and the trajectory CSV ([`trajectory_csv`]).
//!
//! [`LogFormat::Ros2`] (the default) is described in [`ros2`]. [`LogFormat::FoxgloveJson`]
//! ([`write_mcap`]) has JSON messages with JSON Schema schemas, zstd-compressed chunks, summary, statistics and
//! indexes. Log time is plan time in nanoseconds (`round(t_n * 1e9)`), non-decreasing per channel.
//! Channels (a contract: extend, never rename):
//!
//! | topic | schema | content |
//! | --- | --- | --- |
//! | `/robot_description` | `taskseq.RobotDescription` | URDF text in `data`, once at t = 0 |
//! | `/tf` | `foxglove.FrameTransforms` | `world` -> base, then parent -> child link for each chain joint, per step |
//! | `/joint_states` | `foxglove.JointStates` | q* per step |
//! | `/joint_states/ik` | `foxglove.JointStates` | the plain IK plan (Theta = 0) per step |
//! | `/cartesian/blended` | `taskseq.GaussianStamped` | blended mean and covariance per step |
//! | `/cartesian/achieved` | `foxglove.PoseInFrame` | FK(q*) per step, in the base frame |
//! | `/reference/cartesian/<task>` | `taskseq.GaussianStamped` | the task's Cartesian GMR per step |
//! | `/reference/joints/<task>` | `taskseq.JointGaussianStamped` | the task's joint GMR per step |
//! | `/activation` | `taskseq.Activation` | `[{task, value}]` per step |
//! | `/optimizer/cost` | `taskseq.OptimizerCost` | one per (repetition, update), stamped 1 ms apart in that order |
//!
//! A metadata record `taskseq` holds the version, seed, thread count, schedule text and the
//! plan's outcome (`outcome`: JSON with the chain, tasks, method, costs, tracking and limit
//! violations; `taskseq inspect` shows it).
//! The output is deterministic: compression is single-threaded and no wall-clock value is logged.
//!
//! ```
//! // Every schema the log embeds is a JSON Schema document.
//! for (name, text) in taskseq_core::log::SCHEMAS {
//!     let schema: serde_json::Value = serde_json::from_str(text).unwrap();
//!     assert!(schema.is_object(), "{name}");
//! }
//! ```
//!
//! Writing a plan's log (compiled, not run here: planning needs a URDF and demonstrations):
//!
//! ```no_run
//! use taskseq_core::plan::{PlanOptions, plan, schedule::PlanConfig};
//!
//! let cfg = PlanConfig::from_file("assets/icub/pick_and_clean.json".as_ref())?.check()?;
//! let result = plan(&cfg, &PlanOptions::default(), &|_| {})?;
//! let file = std::fs::File::create("plan.mcap").map_err(|e| taskseq_core::Error::Runtime(e.to_string()))?;
//! taskseq_core::log::write_mcap(&result, std::io::BufWriter::new(file))?;
//! # Ok::<(), taskseq_core::Error>(())
//! ```

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use nalgebra::{Matrix3, Matrix6, Rotation3, UnitQuaternion, Vector3};
use serde_json::{Value, json};

use crate::error::{Error, Result};
use crate::motion::MotionLimits;
use crate::plan::PlanResult;

pub mod integrity;
pub mod ros2;

/// The encoding of a plan's MCAP log (`--log-format`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LogFormat {
    /// `ros2`: profile ros2, CDR messages with ros2msg schemas ([`ros2`]); opens in
    /// Foxglove, Rerun, rosbags and `ros2 bag play` (the default).
    #[default]
    Ros2,
    /// `foxglove-json`: JSON messages with JSON Schema schemas ([`write_mcap`]); opens in Foxglove.
    FoxgloveJson,
}

impl LogFormat {
    /// The format's name on the command line and in Python (`ros2`, `foxglove-json`).
    pub fn name(self) -> &'static str {
        match self {
            LogFormat::Ros2 => "ros2",
            LogFormat::FoxgloveJson => "foxglove-json",
        }
    }
}

impl std::str::FromStr for LogFormat {
    type Err = Error;
    fn from_str(s: &str) -> Result<LogFormat> {
        match s {
            "ros2" => Ok(LogFormat::Ros2),
            "foxglove-json" => Ok(LogFormat::FoxgloveJson),
            other => Err(Error::invalid(
                "format",
                format!("unknown log format '{other}'; expected 'ros2' or 'foxglove-json'"),
            )),
        }
    }
}

/// Writes the MCAP log of `plan` in `format` to `w`, every stamp and log time shifted by
/// `start_time` seconds (>= 0, finite: several plans' logs then do not overlap).
pub fn write_log<W: Write + Seek>(
    plan: &PlanResult,
    w: W,
    format: LogFormat,
    start_time: f64,
) -> Result<W> {
    write_log_with(plan, w, format, start_time, TrajectoryRates::Differences)
}

/// The velocities and accelerations `/joint_trajectory` carries (ROS 2 logs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum TrajectoryRates {
    /// Velocities by finite differences, no accelerations (the default).
    #[default]
    Differences,
    /// The velocities and accelerations of the natural cubic spline through the plan's samples
    /// (docs/METHOD.md 10.1): what the controller-rate output (`taskseq plan --rate`) passes
    /// through at the plan's sample times, at speed 1 and outside its stretches.
    Spline,
}

/// [`write_log`] with the `/joint_trajectory` velocities and accelerations of `rates`.
pub fn write_log_with<W: Write + Seek>(
    plan: &PlanResult,
    w: W,
    format: LogFormat,
    start_time: f64,
    rates: TrajectoryRates,
) -> Result<W> {
    if !(0.0..=2e9).contains(&start_time) {
        return Err(Error::invalid(
            "start_time",
            format!("must be finite, >= 0 s and <= 2e9 s, got {start_time}"),
        ));
    }
    let start_ns = (start_time * 1e9).round() as u64;
    match format {
        LogFormat::Ros2 => ros2::write_ros2_mcap_with(plan, w, start_ns, rates),
        LogFormat::FoxgloveJson => write_json_mcap(plan, w, start_ns),
    }
}

/// Schema texts: (name, JSON Schema).
pub const SCHEMAS: [(&str, &str); 8] = [
    (
        "foxglove.FrameTransforms",
        include_str!("schemas/foxglove.FrameTransforms.json"),
    ),
    (
        "foxglove.JointStates",
        include_str!("schemas/foxglove.JointStates.json"),
    ),
    (
        "foxglove.PoseInFrame",
        include_str!("schemas/foxglove.PoseInFrame.json"),
    ),
    (
        "taskseq.GaussianStamped",
        include_str!("schemas/taskseq.GaussianStamped.json"),
    ),
    (
        "taskseq.JointGaussianStamped",
        include_str!("schemas/taskseq.JointGaussianStamped.json"),
    ),
    (
        "taskseq.Activation",
        include_str!("schemas/taskseq.Activation.json"),
    ),
    (
        "taskseq.OptimizerCost",
        include_str!("schemas/taskseq.OptimizerCost.json"),
    ),
    (
        "taskseq.RobotDescription",
        include_str!("schemas/taskseq.RobotDescription.json"),
    ),
];

pub(crate) fn mcap_err(e: mcap::McapError) -> Error {
    Error::Runtime(format!("writing MCAP: {e}"))
}

/// What both log formats share: a zstd-chunked MCAP writer with summary, indexes and statistics,
/// per-channel sequence numbers, and the closing `taskseq` metadata record.
pub(crate) struct Sink<W: Write + Seek> {
    pub(crate) w: mcap::Writer<W>,
    sequence: BTreeMap<u16, u32>,
}

impl<W: Write + Seek> Sink<W> {
    /// Opens the writer with MCAP `profile` (`""` or `"ros2"`).
    pub(crate) fn open(w: W, profile: &str) -> Result<Sink<W>> {
        let options = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_threads(0)
            .use_chunks(true)
            .emit_summary_records(true)
            .emit_message_indexes(true)
            .emit_chunk_indexes(true)
            .emit_statistics(true)
            .profile(profile)
            .library(format!("taskseq {}", env!("CARGO_PKG_VERSION")));
        Ok(Sink {
            w: options.create(w).map_err(mcap_err)?,
            sequence: BTreeMap::new(),
        })
    }

    /// One encoded message, stamped `log_time` (= publish time), numbered per channel from 1.
    pub(crate) fn write(&mut self, channel: u16, log_time: u64, data: &[u8]) -> Result<()> {
        let seq = self.sequence.entry(channel).or_insert(0);
        *seq += 1;
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: *seq,
            log_time,
            publish_time: log_time,
        };
        self.w
            .write_to_known_channel(&header, data)
            .map_err(mcap_err)
    }

    /// The `taskseq` metadata record (version, seed, threads, schedule), then the summary section.
    pub(crate) fn finish(mut self, plan: &PlanResult) -> Result<W> {
        let mut meta = BTreeMap::new();
        meta.insert("version".to_owned(), env!("CARGO_PKG_VERSION").to_owned());
        meta.insert("seed".to_owned(), plan.optimizer.seed.to_string());
        meta.insert("threads".to_owned(), plan.optimizer.threads.to_string());
        meta.insert("schedule".to_owned(), plan.schedule_json.clone());
        meta.insert("outcome".to_owned(), outcome_json(plan));
        self.w
            .write_metadata(&mcap::records::Metadata {
                name: "taskseq".into(),
                metadata: meta,
            })
            .map_err(mcap_err)?;
        self.w.finish().map_err(mcap_err)?;
        Ok(self.w.into_inner())
    }
}

/// The plan's outcome for `taskseq inspect` (metadata key `outcome`, JSON): the robot chain, the
/// tasks, the method, the costs, tracking and limit violations. Wall time is left out so that the
/// log stays byte-reproducible (it is in summary.json).
fn outcome_json(plan: &PlanResult) -> String {
    let s = plan.summary();
    json!({
        "robot": urdf_robot_name(&plan.urdf_text),
        "base": plan.chain.base(),
        "tip": plan.chain.tip(),
        "joints": s.joint_names,
        "tasks": s.tasks,
        "space": s.space,
        "n_steps": s.n_steps,
        "dt": s.dt,
        "optimizer_method": s.optimizer_method,
        "optimizer_requested": s.optimizer_requested,
        "cost_initial": s.cost_initial,
        "cost_final": s.cost_final,
        "kl_final": s.kl_final,
        "limit_penalty_final": s.limit_penalty_final,
        "tracking_error_max_m": s.tracking_error_max_m,
        "tracking_error_max_ik_m": s.tracking_error_max_ik_m,
        "orientation_error_max_rad": s.orientation_error_max_rad,
        "joint_limit_violations": s.joint_limit_violations,
        "joint_limit_violations_ik": s.joint_limit_violations_ik,
        "velocity_limit_violations": s.velocity_limit_violations,
        "velocity_limit_violations_ik": s.velocity_limit_violations_ik,
        "acceleration_limit_violations": s.acceleration_limit_violations,
        "acceleration_limit_violations_ik": s.acceleration_limit_violations_ik,
        "saturated_steps": s.saturated_steps,
        "saturated_steps_ik": s.saturated_steps_ik,
        "task_scaled_steps": s.task_scaled_steps,
        "task_scaled_steps_ik": s.task_scaled_steps_ik,
        "task_scale_min": s.task_scale_min,
        "task_scale_min_ik": s.task_scale_min_ik,
        "failed_rollouts": s.failed_rollouts,
        "evaluations_total": s.evaluations_total,
        "warnings": s.warnings.len(),
        "limits": limits_json(&plan.limits),
    })
    .to_string()
}

/// The joints' limits in the outcome (`limits`: `lower`, `upper`, `velocity`, `acceleration`,
/// `jerk`, one value per joint, `null` for none), what `taskseq export --rate` holds.
fn limits_json(l: &MotionLimits) -> Value {
    let list =
        |v: &[f64]| -> Vec<Option<f64>> { v.iter().map(|x| x.is_finite().then_some(*x)).collect() };
    json!({
        "lower": list(&l.lower),
        "upper": list(&l.upper),
        "velocity": list(&l.velocity),
        "acceleration": list(&l.acceleration),
        "jerk": list(&l.jerk),
    })
}

/// The joints' limits a plan log's outcome records (its `limits` key), for resampling a saved
/// plan. An error says what is missing: a log of an older taskseq, or one whose closing metadata
/// was lost.
pub fn read_limits(bytes: &[u8]) -> std::result::Result<MotionLimits, String> {
    let summary = mcap::Summary::read(bytes)
        .map_err(|e| format!("not a readable MCAP file ({e})"))?
        .ok_or("the log has no summary section, so no outcome with the joint limits")?;
    let mut outcome: Option<Value> = None;
    for idx in summary
        .metadata_indexes
        .iter()
        .filter(|i| i.name == "taskseq")
    {
        let m = mcap::read::metadata(bytes, idx)
            .map_err(|e| format!("reading metadata 'taskseq': {e}"))?;
        outcome = m
            .metadata
            .get("outcome")
            .and_then(|v| serde_json::from_str(v).ok());
    }
    let o = outcome.ok_or("the log has no taskseq outcome (is it a taskseq plan log?)")?;
    let limits = o.get("limits").ok_or(
        "the log's outcome records no joint limits (it was written by an older taskseq): plan again to resample it",
    )?;
    let names: Vec<String> = o["joints"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|n| n.as_str().map(str::to_owned))
                .collect()
        })
        .unwrap_or_default();
    let field = |key: &str, none: f64| -> std::result::Result<Vec<f64>, String> {
        let values = limits[key]
            .as_array()
            .ok_or(format!("outcome limits.{key} is not a list"))?;
        if values.len() != names.len() {
            return Err(format!(
                "outcome limits.{key} has {} values for {} joints",
                values.len(),
                names.len()
            ));
        }
        Ok(values.iter().map(|v| v.as_f64().unwrap_or(none)).collect())
    };
    Ok(MotionLimits {
        lower: field("lower", f64::NEG_INFINITY)?,
        upper: field("upper", f64::INFINITY)?,
        velocity: field("velocity", f64::INFINITY)?,
        acceleration: field("acceleration", f64::INFINITY)?,
        jerk: field("jerk", f64::INFINITY)?,
        names,
    })
}

/// The `name` attribute of the URDF's `<robot>` element ("" when there is none).
fn urdf_robot_name(urdf: &str) -> String {
    let Some(start) = urdf.find("<robot") else {
        return String::new();
    };
    let tag = &urdf[start..urdf[start..].find('>').map_or(urdf.len(), |e| start + e)];
    tag.split("name=")
        .nth(1)
        .and_then(|rest| {
            let quote = rest.chars().next()?;
            rest[1..].split(quote).next().map(str::to_owned)
        })
        .unwrap_or_default()
}

fn stamp(ns: u64) -> Value {
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

fn quat(r: &Matrix3<f64>) -> Value {
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r));
    json!({"x": q.i, "y": q.j, "z": q.k, "w": q.w})
}

fn row_major3(m: &Matrix3<f64>) -> Vec<f64> {
    (0..3)
        .flat_map(|i| (0..3).map(move |j| m[(i, j)]))
        .collect()
}

/// A `taskseq.GaussianStamped` message: the position Gaussian, and for pose plans the mean
/// orientation and the 6 x 6 pose covariance (row-major).
fn gaussian_json(
    ts: &Value,
    mean: &Vector3<f64>,
    cov: &Matrix3<f64>,
    pose: Option<(&UnitQuaternion<f64>, &Matrix6<f64>)>,
) -> Value {
    let mut v = json!({"timestamp": ts, "mean": [mean[0], mean[1], mean[2]], "covariance": row_major3(cov)});
    if let Some((q, c)) = pose {
        v["orientation"] = json!({"x": q.i, "y": q.j, "z": q.k, "w": q.w});
        let flat: Vec<f64> = (0..6)
            .flat_map(|i| (0..6).map(move |j| c[(i, j)]))
            .collect();
        v["pose_covariance"] = json!(flat);
    }
    v
}

struct Log<W: Write + Seek> {
    sink: Sink<W>,
    schema_ids: BTreeMap<&'static str, u16>,
    /// Added to every log time and stamp (ns).
    offset: u64,
}

impl<W: Write + Seek> Log<W> {
    fn channel(&mut self, topic: &str, schema: &str) -> Result<u16> {
        let sid = self.schema_ids[schema];
        self.sink
            .w
            .add_channel(sid, topic, "json", &BTreeMap::new())
            .map_err(mcap_err)
    }
    fn write(&mut self, channel: u16, log_time: u64, msg: &Value) -> Result<()> {
        let data = serde_json::to_vec(msg)
            .map_err(|e| Error::Runtime(format!("encoding a message: {e}")))?;
        self.sink.write(channel, log_time, &data)
    }
}

/// Writes the Foxglove-JSON MCAP log of `plan` to `w` (any `Write + Seek`: a file, a
/// `Cursor<Vec<u8>>`); [`write_log`] chooses the format.
pub fn write_mcap<W: Write + Seek>(plan: &PlanResult, w: W) -> Result<W> {
    write_json_mcap(plan, w, 0)
}

fn write_json_mcap<W: Write + Seek>(plan: &PlanResult, w: W, offset: u64) -> Result<W> {
    let mut log = Log::open(w, offset)?;
    let ch = Channels::open(&mut log, plan)?;
    let chain = &plan.chain;
    let mut kin = chain.workspace();
    for (n, t) in plan.reference.t.iter().enumerate() {
        let ns = (t * 1e9).round() as u64 + offset;
        log.write_step(&ch, plan, n, ns, &mut kin)?;
    }
    log.write_costs(ch.cost, plan)?;
    log.finish(plan)
}

/// The channel ids of a plan log, opened in the documented order.
struct Channels {
    tf: u16,
    js: u16,
    js_ik: u16,
    blend: u16,
    achieved: u16,
    ref_x: Vec<u16>,
    ref_q: Vec<u16>,
    activation: u16,
    cost: u16,
}

impl Channels {
    /// Opens every channel and writes `/robot_description` (once, at t = 0).
    fn open<W: Write + Seek>(log: &mut Log<W>, plan: &PlanResult) -> Result<Channels> {
        let c_robot = log.channel("/robot_description", "taskseq.RobotDescription")?;
        let t0 = log.offset;
        log.write(
            c_robot,
            t0,
            &json!({"timestamp": stamp(t0), "data": plan.urdf_text}),
        )?;

        let tf = log.channel("/tf", "foxglove.FrameTransforms")?;
        let js = log.channel("/joint_states", "foxglove.JointStates")?;
        let js_ik = log.channel("/joint_states/ik", "foxglove.JointStates")?;
        let blend = log.channel("/cartesian/blended", "taskseq.GaussianStamped")?;
        let achieved = log.channel("/cartesian/achieved", "foxglove.PoseInFrame")?;
        let ref_x: Vec<u16> = plan
            .reference
            .tasks
            .iter()
            .map(|t| {
                log.channel(
                    &format!("/reference/cartesian/{}", t.name),
                    "taskseq.GaussianStamped",
                )
            })
            .collect::<Result<_>>()?;
        let ref_q: Vec<u16> = plan
            .reference
            .tasks
            .iter()
            .map(|t| {
                log.channel(
                    &format!("/reference/joints/{}", t.name),
                    "taskseq.JointGaussianStamped",
                )
            })
            .collect::<Result<_>>()?;
        let activation = log.channel("/activation", "taskseq.Activation")?;
        let cost = log.channel("/optimizer/cost", "taskseq.OptimizerCost")?;

        Ok(Channels {
            tf,
            js,
            js_ik,
            blend,
            achieved,
            ref_x,
            ref_q,
            activation,
            cost,
        })
    }
}

impl<W: Write + Seek> Log<W> {
    /// A zstd-chunked MCAP writer with indexes and statistics, every schema registered.
    fn open(w: W, offset: u64) -> Result<Log<W>> {
        let mut log = Log {
            sink: Sink::open(w, "")?,
            schema_ids: BTreeMap::new(),
            offset,
        };
        for (name, text) in SCHEMAS {
            let id = log
                .sink
                .w
                .add_schema(name, "jsonschema", text.as_bytes())
                .map_err(mcap_err)?;
            log.schema_ids.insert(name, id);
        }
        Ok(log)
    }

    /// Everything logged at grid point `n` (log time `ns`).
    fn write_step(
        &mut self,
        ch: &Channels,
        plan: &PlanResult,
        n: usize,
        ns: u64,
        kin: &mut crate::robot::Workspace,
    ) -> Result<()> {
        let log = self;
        let chain = &plan.chain;
        let names = chain.joint_names();
        let d = chain.dof();
        let base = chain.base();
        let ts = stamp(ns);
        let q = plan.q_row(n);
        // /tf: world -> base, then each joint of the path.
        let mut transforms = vec![json!({
            "timestamp": ts, "parent_frame_id": "world", "child_frame_id": base,
            "translation": {"x": 0.0, "y": 0.0, "z": 0.0}, "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
        })];
        for (info, tr) in chain.path().iter().zip(chain.link_transforms(q)) {
            transforms.push(json!({
                "timestamp": ts, "parent_frame_id": info.parent, "child_frame_id": info.child,
                "translation": {"x": tr.p[0], "y": tr.p[1], "z": tr.p[2]}, "rotation": quat(&tr.r)
            }));
        }
        log.write(ch.tf, ns, &json!({"transforms": transforms}))?;
        let joints = |row: &[f64]| -> Value {
            Value::Array(
                names
                    .iter()
                    .zip(row)
                    .map(|(name, v)| json!({"name": name, "position": v}))
                    .collect(),
            )
        };
        log.write(ch.js, ns, &json!({"timestamp": ts, "joints": joints(q)}))?;
        log.write(
            ch.js_ik,
            ns,
            &json!({"timestamp": ts, "joints": joints(&plan.plain_ik.q[n * d..(n + 1) * d])}),
        )?;
        let blended = plan.blended_pose(n);
        log.write(
            ch.blend,
            ns,
            &gaussian_json(&ts, &plan.reference.x[n], &plan.reference.x_cov[n], blended),
        )?;
        chain.fk_unchecked(q, kin);
        let p = kin.position;
        log.write(ch.achieved, ns, &json!({"timestamp": ts, "frame_id": base, "pose": {"position": {"x": p[0], "y": p[1], "z": p[2]}, "orientation": quat(&kin.rotation)}}))?;
        for (k, task) in plan.reference.tasks.iter().enumerate() {
            let pose = task.pose_at(n);
            log.write(
                ch.ref_x[k],
                ns,
                &gaussian_json(&ts, &task.x_mean[n], &task.x_cov[n], pose),
            )?;
            let qc = &task.q_cov[n];
            let cov: Vec<f64> = (0..d)
                .flat_map(|i| (0..d).map(move |j| qc[(i, j)]))
                .collect();
            log.write(ch.ref_q[k], ns, &json!({"timestamp": ts, "names": names, "mean": task.q_mean[n].as_slice(), "covariance": cov}))?;
        }
        let weights: Vec<Value> = plan
            .reference
            .tasks
            .iter()
            .enumerate()
            .map(|(k, t)| json!({"task": t.name, "value": plan.reference.activations[(n, k)]}))
            .collect();
        log.write(
            ch.activation,
            ns,
            &json!({"timestamp": ts, "weights": weights}),
        )?;
        Ok(())
    }

    /// `/optimizer/cost`: stamped 1 ms apart in (repetition, update) order.
    fn write_costs(&mut self, c_cost: u16, plan: &PlanResult) -> Result<()> {
        let log = self;
        let mut k: u64 = 0;
        for (rep, hist) in plan.optimizer.cost_history.iter().enumerate() {
            for (update, cost) in hist.iter().enumerate() {
                let ns = k * 1_000_000 + log.offset;
                log.write(
                c_cost,
                ns,
                &json!({"timestamp": stamp(ns), "repetition": rep, "update": update, "cost": cost}),
            )?;
                k += 1;
            }
        }
        Ok(())
    }

    /// The `taskseq` metadata record, then the summary section.
    fn finish(self, plan: &PlanResult) -> Result<W> {
        self.sink.finish(plan)
    }
}

/// The trajectory CSV of a plan: header `t,<joint names in chain order>,x,y,z,ref_x,ref_y,ref_z`
/// (x, y, z = FK(q*); ref = the blended mean), one row per grid point, shortest round-trip floats.
/// Pose plans add `qx,qy,qz,qw,ref_qx,ref_qy,ref_qz,ref_qw`: the FK orientation of q* and the
/// blended orientation, unit quaternions with `qw >= 0`.
pub fn trajectory_csv(plan: &PlanResult) -> String {
    let names = plan.chain.joint_names();
    let mut out = String::with_capacity(plan.n_steps() * (names.len() + 15) * 20);
    out.push_str("t,");
    out.push_str(&names.join(","));
    out.push_str(",x,y,z,ref_x,ref_y,ref_z");
    if plan.reference.pose.is_some() {
        out.push_str(",qx,qy,qz,qw,ref_qx,ref_qy,ref_qz,ref_qw");
    }
    out.push('\n');
    for n in 0..plan.n_steps() {
        out.push_str(&plan.reference.t[n].to_string());
        for v in plan.q_row(n) {
            out.push(',');
            out.push_str(&v.to_string());
        }
        for v in plan.optimized.x[n].iter().chain(plan.reference.x[n].iter()) {
            out.push(',');
            out.push_str(&v.to_string());
        }
        if let (Some(achieved), Some(p)) = (&plan.optimized.orientation, &plan.reference.pose) {
            let (a, r) = (&achieved[n], &p.orientation[n]);
            for v in [a.i, a.j, a.k, a.w, r.i, r.j, r.k, r.w] {
                out.push(',');
                out.push_str(&v.to_string());
            }
        }
        out.push('\n');
    }
    out
}
