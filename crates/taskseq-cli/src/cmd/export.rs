//! `taskseq export`: a saved plan.mcap to a `trajectory_msgs/msg/JointTrajectory` (YAML or JSON,
//! what `ros2 topic pub` takes) or a CSV, without re-planning.

use std::path::Path;

use std::collections::BTreeMap;
use taskseq_core::Error;
use taskseq_core::log::integrity;
use taskseq_core::log::ros2::joint_trajectory_from;
use taskseq_core::ros2::decode;

use taskseq_core::motion::{MotionLimits, Resample, Resampled, Speed, resample};
use taskseq_core::ros2::msgs::{JointTrajectory, JointTrajectoryPoint, Time};

use crate::failure::{Failure, bad_data, runtime, usage};
use crate::flags::ExportFormat;
use crate::guard::{Output, refuse_overwriting};

/// Reads the plan from `file` and writes it to `out` in `format` (default: from `out`'s
/// extension). A damaged log is refused unless `salvage`, which exports its intact messages.
pub fn run(
    file: &Path,
    out: &Path,
    format: Option<ExportFormat>,
    salvage: bool,
    controller: Option<Controller>,
) -> Result<(), Failure> {
    let bad = |m: String| bad_data(file, m);
    let format = format_of(out, format)?;
    refuse_overwriting("--out", Output::File(out), &[file.to_owned()])?;
    let bytes = std::fs::read(file).map_err(|source| Error::Io {
        path: file.to_owned(),
        source,
    })?;
    let report = integrity::check(&bytes).map_err(bad)?;
    let intact = match &report.damage {
        None => None,
        Some(_) if salvage => Some(report.intact_messages),
        Some(_) => {
            return Err(bad(format!(
                "{}; nothing was written (--salvage exports the intact part)",
                report.describe()
            )));
        }
    };
    let traj = read_trajectory(&bytes, intact).map_err(|m| match intact {
        Some(_) => bad(format!(
            "{m} in the intact part; nothing could be salvaged ({})",
            report.describe()
        )),
        None => bad(m),
    })?;
    if intact.is_some() {
        tracing::warn!(
            "{}: salvaged {} point(s) of the plan; the log is {}",
            file.display(),
            traj.points.len(),
            report.describe()
        );
    }
    let traj = match controller {
        None => traj,
        Some(c) => {
            let limits = taskseq_core::log::read_limits(&bytes).map_err(|m| {
                bad(format!(
                    "{m}; --rate needs the joint limits the plan was made with"
                ))
            })?;
            resampled(&traj, &limits, c).map_err(|m| match m {
                Refusal::Flag(m) => usage(m),
                Refusal::Plan(m) => bad(m),
            })?
        }
    };
    let text = match format {
        ExportFormat::Yaml => yaml(&traj),
        ExportFormat::Json => {
            serde_json::to_string_pretty(&traj)
                .map_err(|e| runtime(format!("encoding JSON: {e}")))?
                + "\n"
        }
        ExportFormat::Csv => csv(&traj),
    };
    Ok(taskseq_core::atomic::write_file(out, text.as_bytes())?)
}

/// `--format`, or the format `out`'s extension names.
fn format_of(out: &Path, format: Option<ExportFormat>) -> Result<ExportFormat, Failure> {
    if let Some(f) = format {
        return Ok(f);
    }
    match out
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .as_deref()
    {
        Some("yaml" | "yml") => Ok(ExportFormat::Yaml),
        Some("json") => Ok(ExportFormat::Json),
        Some("csv") => Ok(ExportFormat::Csv),
        _ => Err(usage(format!(
            "--out {}: cannot tell the format from the extension; use .yaml, .json or .csv, or pass --format",
            out.display()
        ))),
    }
}

/// The plan of a log: `/joint_trajectory` of a ROS 2 log, or `/joint_states` of a Foxglove-JSON
/// log. With `intact = Some(n)` (a damaged log being salvaged) only its first `n` messages, the
/// ones [`integrity::check`] found intact, are read.
fn read_trajectory(bytes: &[u8], intact: Option<u64>) -> Result<JointTrajectory, String> {
    use mcap::read::Options;
    let options = match intact {
        Some(_) => Options::IgnoreEndMagic | Options::ValidateChunkCrcs,
        None => Options::ValidateChunkCrcs.into(),
    };
    let stream = mcap::MessageStream::new_with_options(bytes, options)
        .map_err(|e| format!("not a readable MCAP file ({e})"))?;
    let mut states: Vec<(u64, Vec<String>, Vec<f64>)> = Vec::new();
    for m in stream.take(intact.map_or(usize::MAX, |n| n as usize)) {
        let m = m.map_err(|e| format!("reading a message: {e}"))?;
        match (
            m.channel.topic.as_str(),
            m.channel.message_encoding.as_str(),
        ) {
            ("/joint_trajectory", "cdr") => {
                return decode::<JointTrajectory>(&m.data)
                    .map_err(|e| format!("/joint_trajectory: {e}"));
            }
            ("/joint_states", "json") => {
                let v: serde_json::Value = serde_json::from_slice(&m.data)
                    .map_err(|e| format!("/joint_states at {} ns: {e}", m.log_time))?;
                let joints = v["joints"].as_array().ok_or_else(|| {
                    format!("/joint_states at {} ns: no 'joints' array", m.log_time)
                })?;
                let mut names = Vec::new();
                let mut q = Vec::new();
                for j in joints {
                    match (j["name"].as_str(), j["position"].as_f64()) {
                        (Some(n), Some(p)) => {
                            names.push(n.to_owned());
                            q.push(p);
                        }
                        _ => {
                            return Err(format!(
                                "/joint_states at {} ns: a joint without name or position",
                                m.log_time
                            ));
                        }
                    }
                }
                states.push((m.log_time, names, q));
            }
            _ => {}
        }
    }
    let Some((_, names, _)) = states.first() else {
        return Err("no /joint_trajectory (ROS 2 log) or /joint_states (Foxglove-JSON log) messages: is this a taskseq plan log?".into());
    };
    let names = names.clone();
    if let Some((t, _, _)) = states.iter().find(|s| s.1 != names) {
        return Err(format!(
            "/joint_states at {t} ns names other joints than the first message"
        ));
    }
    let ns: Vec<u64> = states.iter().map(|s| s.0).collect();
    let q: Vec<f64> = states.iter().flat_map(|s| s.2.iter().copied()).collect();
    Ok(joint_trajectory_from(&names, "", &ns, &q))
}

/// A float that YAML reads back as a float (always with a '.' or an exponent).
fn float(v: f64) -> String {
    let s = format!("{v:?}");
    if s.contains(['.', 'e', 'N', 'i']) {
        s
    } else {
        format!("{s}.0")
    }
}

fn list(v: &[f64]) -> String {
    let items: Vec<String> = v.iter().map(|x| float(*x)).collect();
    format!("[{}]", items.join(", "))
}

fn quoted(s: &str) -> String {
    format!("'{}'", s.replace('\'', "''"))
}

/// The message as block YAML, in the field order of trajectory_msgs/msg/JointTrajectory.
fn yaml(t: &JointTrajectory) -> String {
    let mut out = String::new();
    out.push_str("header:\n  stamp:\n");
    out.push_str(&format!(
        "    sec: {}\n    nanosec: {}\n",
        t.header.stamp.sec, t.header.stamp.nanosec
    ));
    out.push_str(&format!("  frame_id: {}\n", quoted(&t.header.frame_id)));
    out.push_str("joint_names:\n");
    for n in &t.joint_names {
        out.push_str(&format!("- {}\n", quoted(n)));
    }
    out.push_str("points:\n");
    for p in &t.points {
        out.push_str(&format!("- positions: {}\n", list(&p.positions)));
        out.push_str(&format!("  velocities: {}\n", list(&p.velocities)));
        out.push_str(&format!("  accelerations: {}\n", list(&p.accelerations)));
        out.push_str(&format!("  effort: {}\n", list(&p.effort)));
        out.push_str(&format!(
            "  time_from_start:\n    sec: {}\n    nanosec: {}\n",
            p.time_from_start.sec, p.time_from_start.nanosec
        ));
    }
    out
}

/// `t,<joints>`, t in seconds from the first point; when the points carry accelerations (a
/// resampled plan) also `<joint>_vel` and `<joint>_acc`.
pub(crate) fn csv(t: &JointTrajectory) -> String {
    let rates = t
        .points
        .first()
        .is_some_and(|p| !p.accelerations.is_empty());
    let mut out = String::from("t");
    for suffix in ["", "_vel", "_acc"].iter().take(if rates { 3 } else { 1 }) {
        for n in &t.joint_names {
            out.push(',');
            out.push_str(n);
            out.push_str(suffix);
        }
    }
    out.push('\n');
    for p in &t.points {
        out.push_str(&(p.time_from_start.nanos() as f64 * 1e-9).to_string());
        let columns = [&p.positions, &p.velocities, &p.accelerations];
        for values in columns.iter().take(if rates { 3 } else { 1 }) {
            for v in values.iter() {
                out.push(',');
                out.push_str(&v.to_string());
            }
        }
        out.push('\n');
    }
    out
}

/// `--rate`, `--speed`, `--start-joints`: the plan at a controller's rate.
#[derive(Debug, Clone, PartialEq)]
pub struct Controller {
    rate: Option<f64>,
    speed: Speed,
    start: Option<BTreeMap<String, f64>>,
}

impl Controller {
    /// The flags checked (a finite rate > 0, a speed in (0, 1], a JSON object of numbers);
    /// `None` when none is given: today's export.
    pub fn from_flags(
        rate: Option<f64>,
        speed: Option<String>,
        start_joints: Option<String>,
    ) -> Result<Option<Controller>, Failure> {
        if rate.is_none() && speed.is_none() && start_joints.is_none() {
            return Ok(None);
        }
        if let Some(r) = rate {
            check_rate(r)?;
        }
        let speed = match speed.as_deref().map(str::trim) {
            None => Speed::Factor(1.0),
            Some("max") => Speed::Max,
            Some(text) => match text.parse::<f64>() {
                Ok(s) if s > 0.0 && s <= 1.0 => Speed::Factor(s),
                _ => {
                    return Err(usage(format!(
                        "--speed {text}: must be a number in (0, 1] (0.25 runs the plan 4 times slower) or max"
                    )));
                }
            },
        };
        let start = start_joints.map(|j| start_positions(&j)).transpose()?;
        Ok(Some(Controller { rate, speed, start }))
    }
}

/// `--rate` (of `export` and `plan`): a finite number of Hz > 0, at most
/// [`taskseq_core::motion::MAX_RATE`], checked before any work.
pub(crate) fn check_rate(r: f64) -> Result<(), Failure> {
    if r.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) || !r.is_finite() {
        return Err(usage(format!(
            "--rate {r}: must be a finite number of Hz > 0"
        )));
    }
    let max = taskseq_core::motion::MAX_RATE;
    if r > max {
        return Err(usage(format!(
            "--rate {r}: above {max} Hz, rounding the positions' third differences starts to weigh against jerk limits"
        )));
    }
    Ok(())
}

/// `--start-joints`: inline JSON when it starts with `{`, else a file holding it.
fn start_positions(arg: &str) -> Result<BTreeMap<String, f64>, Failure> {
    let text = if arg.trim_start().starts_with('{') {
        arg.to_owned()
    } else {
        std::fs::read_to_string(arg).map_err(|e| {
            usage(format!(
                "--start-joints {arg}: neither a JSON object nor a readable file ({e})"
            ))
        })?
    };
    let value: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| usage(format!("--start-joints {arg}: not JSON ({e})")))?;
    let object = value.as_object().ok_or_else(|| {
        usage(format!(
            "--start-joints {arg}: expected an object {{\"joint\": position, ...}}"
        ))
    })?;
    object
        .iter()
        .map(|(name, v)| match v.as_f64() {
            Some(p) if p.is_finite() => Ok((name.clone(), p)),
            _ => Err(usage(format!(
                "--start-joints: joint {name}: expected a finite number, got {v}"
            ))),
        })
        .collect()
}

/// Why a resampling was refused: a flag (usage) or the plan itself (bad data).
enum Refusal {
    Flag(String),
    Plan(String),
}

/// The plan `traj` at the controller's rate, as a JointTrajectory with velocities and
/// accelerations.
fn resampled(
    traj: &JointTrajectory,
    limits: &MotionLimits,
    c: Controller,
) -> Result<JointTrajectory, Refusal> {
    let names = &traj.joint_names;
    if *names != limits.names {
        return Err(Refusal::Plan(format!(
            "/joint_trajectory names the joints {} but the outcome's limits are for {}",
            names.join(", "),
            limits.names.join(", ")
        )));
    }
    let times: Vec<f64> = traj
        .points
        .iter()
        .map(|p| p.time_from_start.nanos() as f64 * 1e-9)
        .collect();
    let q: Vec<f64> = traj
        .points
        .iter()
        .flat_map(|p| p.positions.iter().copied())
        .collect();
    let start = match c.start {
        None => None,
        Some(map) => {
            if let Some(unknown) = map.keys().find(|k| !names.contains(k)) {
                return Err(Refusal::Flag(format!(
                    "--start-joints: unknown joint {unknown}; the plan's joints are: {}",
                    names.join(", ")
                )));
            }
            let mut out = Vec::with_capacity(names.len());
            for n in names {
                let p = map.get(n).ok_or_else(|| {
                    Refusal::Flag(format!(
                        "--start-joints: no position for joint {n} (every joint needs one: {})",
                        names.join(", ")
                    ))
                })?;
                out.push(*p);
            }
            Some(out)
        }
    };
    let plan_rate = match times.as_slice() {
        [a, b, ..] if b > a => 1.0 / (b - a),
        _ => 100.0,
    };
    let spec = Resample {
        rate: c.rate.unwrap_or(plan_rate),
        speed: c.speed,
        start,
    };
    let out = resample(&times, &q, limits, &spec).map_err(|e| match &e {
        Error::InvalidInput { what, message } if what.starts_with("start.") => {
            Refusal::Flag(format!(
                "--start-joints: joint {}: {message}",
                &what["start.".len()..]
            ))
        }
        Error::InvalidInput { what, message } if what == "rate" => {
            Refusal::Flag(format!("--rate {}: {message}", spec.rate))
        }
        _ => Refusal::Plan(e.to_string()),
    })?;
    warn_stretches(names, &out);
    Ok(controller_trajectory(names, traj.header.clone(), &out))
}

/// A warning per stretch of `out`: where the plan runs slower than asked, and why.
pub(crate) fn warn_stretches(names: &[String], out: &Resampled) {
    for s in &out.stretches {
        tracing::warn!(
            "the plan runs at {:.0} % of --speed from {:.3} s to {:.3} s of the output (plan time {:.3}-{:.3} s) to keep joint {}'s {} limit",
            100.0 * s.factor,
            s.start,
            s.end,
            s.plan_start,
            s.plan_end,
            names[s.joint],
            s.bound.name()
        );
    }
}

/// `out` as a JointTrajectory: positions, velocities, accelerations, `time_from_start`.
pub(crate) fn controller_trajectory(
    names: &[String],
    header: taskseq_core::ros2::msgs::Header,
    out: &Resampled,
) -> JointTrajectory {
    let d = out.dof;
    let row = |v: &[f64], k: usize| v[k * d..(k + 1) * d].to_vec();
    let points = (0..out.len())
        .map(|k| JointTrajectoryPoint {
            positions: row(&out.q, k),
            velocities: row(&out.qd, k),
            accelerations: row(&out.qdd, k),
            effort: Vec::new(),
            time_from_start: Time::from_nanos((out.t[k] * 1e9).round() as u64),
        })
        .collect();
    JointTrajectory {
        header,
        joint_names: names.to_vec(),
        points,
    }
}
