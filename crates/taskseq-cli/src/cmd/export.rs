//! `taskseq export`: a saved plan.mcap to a `trajectory_msgs/msg/JointTrajectory` (YAML or JSON,
//! what `ros2 topic pub` takes) or a CSV, without re-planning.

use std::path::Path;

use taskseq_core::Error;
use taskseq_core::log::integrity;
use taskseq_core::log::ros2::joint_trajectory_from;
use taskseq_core::ros2::decode;
use taskseq_core::ros2::msgs::JointTrajectory;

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
) -> Result<(), Failure> {
    let bad = |m: String| bad_data(file, m);
    let format = match format {
        Some(f) => f,
        None => match out
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase)
            .as_deref()
        {
            Some("yaml" | "yml") => ExportFormat::Yaml,
            Some("json") => ExportFormat::Json,
            Some("csv") => ExportFormat::Csv,
            _ => {
                return Err(usage(format!(
                    "--out {}: cannot tell the format from the extension; use .yaml, .json or .csv, or pass --format",
                    out.display()
                )));
            }
        },
    };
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

/// `t,<joints>`, t in seconds from the first point.
fn csv(t: &JointTrajectory) -> String {
    let mut out = String::from("t");
    for n in &t.joint_names {
        out.push(',');
        out.push_str(n);
    }
    out.push('\n');
    for p in &t.points {
        out.push_str(&(p.time_from_start.nanos() as f64 * 1e-9).to_string());
        for v in &p.positions {
            out.push(',');
            out.push_str(&v.to_string());
        }
        out.push('\n');
    }
    out
}
