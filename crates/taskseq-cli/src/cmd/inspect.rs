//! `taskseq inspect`: the summary of an MCAP log (a taskseq plan's outcome first) or of a URDF.

use std::path::Path;

use serde_json::{Value, json};
use taskseq_core::Error;

use crate::failure::{Failure, bad_data, runtime};
use crate::terminal::{out, print_json};

/// The URDF summary: links, joints with types and limits, and the chains from the root.
fn inspect_urdf(file: &Path, as_json: bool) -> Result<(), Failure> {
    let text = std::fs::read_to_string(file).map_err(|source| Error::Io {
        path: file.to_owned(),
        source,
    })?;
    let s = taskseq_core::robot::UrdfSummary::parse(&text, Some(&file.display().to_string()))?;
    if as_json {
        let v = serde_json::to_value(&s).map_err(|e| runtime(format!("encoding JSON: {e}")))?;
        return print_json(&json!({"file": file.display().to_string(), "urdf": v}));
    }
    let movable = s.joints.iter().filter(|j| j.lower.is_some()).count();
    out!("{}", file.display());
    out!(
        "  robot '{}': {} links, {} joints ({} movable), root link '{}'",
        s.name,
        s.links.len(),
        s.joints.len(),
        movable,
        s.root
    );
    out!("  joints:");
    let width = s.joints.iter().map(|j| j.name.len()).max().unwrap_or(0);
    for j in &s.joints {
        let limits = match (j.lower, j.upper) {
            (Some(lo), Some(hi)) if lo.is_finite() => format!("[{lo}, {hi}]"),
            (Some(_), Some(_)) => "unlimited".to_owned(),
            _ => String::new(),
        };
        out!(
            "    {:width$}  {:10}  {} -> {}  {limits}",
            j.name,
            j.kind,
            j.parent,
            j.child
        );
    }
    out!("  chains from the root to each leaf (movable joints):");
    for (c, dof) in s.chains.iter().zip(&s.chain_dofs) {
        out!("    {} ({dof})", c.join(" -> "));
    }
    Ok(())
}

/// The `plan:` block of `taskseq inspect` on a plan log.
fn print_outcome(o: &Value, wall: Option<f64>) {
    let f = |k: &str| o.get(k).and_then(Value::as_f64).unwrap_or(f64::NAN);
    let u = |k: &str| o.get(k).and_then(Value::as_u64).unwrap_or(0);
    let strs = |k: &str| -> Vec<String> {
        o.get(k)
            .and_then(Value::as_array)
            .map(|a| {
                a.iter()
                    .filter_map(|v| v.as_str().map(str::to_owned))
                    .collect()
            })
            .unwrap_or_default()
    };
    let s = |k: &str| o.get(k).and_then(Value::as_str).unwrap_or("?").to_owned();
    let joints = strs("joints");
    out!("  plan:");
    out!(
        "    robot: {}, {} -> {}, {} joints ({})",
        s("robot"),
        s("base"),
        s("tip"),
        joints.len(),
        joints.join(", ")
    );
    out!(
        "    tasks: {} ({} space), {} steps of {} s",
        strs("tasks").join(", "),
        s("space"),
        u("n_steps"),
        f("dt")
    );
    out!(
        "    method: {} (requested {}), {} cost evaluations",
        s("optimizer_method"),
        s("optimizer_requested"),
        u("evaluations_total")
    );
    out!(
        "    cost: {:.6} -> {:.6} (ratio {:.3}; KL {:.6}, limit penalty {:.6})",
        f("cost_initial"),
        f("cost_final"),
        f("cost_final") / f("cost_initial"),
        f("kl_final"),
        f("limit_penalty_final")
    );
    let orientation = o
        .get("orientation_error_max_rad")
        .and_then(Value::as_f64)
        .map(|a| format!(", orientation {:.4} deg", a.to_degrees()))
        .unwrap_or_default();
    out!(
        "    tracking: {:.4} mm (plain IK {:.4} mm){orientation}",
        f("tracking_error_max_m") * 1e3,
        f("tracking_error_max_ik_m") * 1e3
    );
    out!(
        "    joint-limit violations: {} (plain IK {}); failed rollouts: {}; warnings: {}",
        u("joint_limit_violations"),
        u("joint_limit_violations_ik"),
        u("failed_rollouts"),
        u("warnings")
    );
    if o.get("velocity_limit_violations").is_some() {
        out!(
            "    velocity / acceleration violations: {} / {} (plain IK {} / {}); saturated steps: {}, task scaled in {} (smallest scale {:.3})",
            u("velocity_limit_violations"),
            u("acceleration_limit_violations"),
            u("velocity_limit_violations_ik"),
            u("acceleration_limit_violations_ik"),
            u("saturated_steps"),
            u("task_scaled_steps"),
            f("task_scale_min")
        );
    }
    match wall {
        Some(w) => out!("    wall time: {w:.2} s (summary.json)"),
        None => out!("    wall time: not in the log (see the plan's summary.json)"),
    }
}

/// Summarizes an MCAP log or (by extension `.urdf` / `.xml`) a URDF.
pub fn run(file: &Path, as_json: bool) -> Result<(), Failure> {
    let is_urdf = file
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("urdf") || e.eq_ignore_ascii_case("xml"));
    if is_urdf {
        return inspect_urdf(file, as_json);
    }
    let bytes = std::fs::read(file).map_err(|source| Error::Io {
        path: file.to_owned(),
        source,
    })?;
    let report = mcap_report(file, &bytes)?;
    if as_json {
        return print_json(&report);
    }
    print_mcap(&report);
    Ok(())
}

/// The log's summary as JSON: counts, time range, channels, schemas, metadata and, for a
/// taskseq plan log, `plan` (its outcome and the wall time from the summary.json beside it).
/// A damaged log is an error that says what is damaged.
fn mcap_report(file: &Path, bytes: &[u8]) -> Result<Value, Failure> {
    let bad = |m: String| bad_data(file, m);
    let integrity = taskseq_core::log::integrity::check(bytes).map_err(bad)?;
    if integrity.damage.is_some() {
        return Err(bad(integrity.describe()));
    }
    let summary = mcap::Summary::read(bytes)
        .map_err(|e| bad(format!("not a readable MCAP file ({e})")))?
        .ok_or_else(|| bad("the MCAP file has no summary section".into()))?;
    let stats = summary
        .stats
        .clone()
        .ok_or_else(|| bad("the MCAP file has no statistics record".into()))?;
    let mut channels: Vec<_> = summary.channels.values().collect();
    channels.sort_by_key(|c| c.id);
    let mut schemas: Vec<_> = summary.schemas.values().collect();
    schemas.sort_by_key(|s| s.id);
    let mut metadata = Vec::new();
    for idx in &summary.metadata_indexes {
        let m = mcap::read::metadata(bytes, idx)
            .map_err(|e| bad(format!("reading metadata '{}': {e}", idx.name)))?;
        metadata.push(m);
    }
    let mut report = json!({
        "file": file.display().to_string(),
        "message_count": stats.message_count,
        "start_time_ns": stats.message_start_time,
        "end_time_ns": stats.message_end_time,
        "duration_s": (stats.message_end_time.saturating_sub(stats.message_start_time)) as f64 * 1e-9,
        "chunks": stats.chunk_count,
        "channels": channels.iter().map(|c| json!({
            "id": c.id,
            "topic": c.topic,
            "schema": c.schema.as_ref().map(|s| s.name.clone()),
            "message_encoding": c.message_encoding,
            "messages": stats.channel_message_counts.get(&c.id).copied().unwrap_or(0),
        })).collect::<Vec<_>>(),
        "schemas": schemas.iter().map(|s| json!({"id": s.id, "name": s.name, "encoding": s.encoding, "bytes": s.data.len()})).collect::<Vec<_>>(),
        "metadata": metadata.iter().map(|m| json!({"name": m.name, "entries": m.metadata})).collect::<Vec<_>>(),
    });
    let outcome: Option<Value> = metadata
        .iter()
        .find(|m| m.name == "taskseq")
        .and_then(|m| m.metadata.get("outcome"))
        .and_then(|v| serde_json::from_str(v).ok());
    if let Some(o) = outcome {
        let wall = file
            .parent()
            .map(|d| d.join("summary.json"))
            .and_then(|p| std::fs::read_to_string(p).ok())
            .and_then(|t| serde_json::from_str::<Value>(&t).ok())
            .and_then(|v| v.get("elapsed_s").and_then(Value::as_f64));
        report["plan"] = o;
        report["plan"]["wall_s"] = json!(wall);
    }
    Ok(report)
}

/// [`mcap_report`] as text.
fn print_mcap(r: &Value) {
    let u = |v: &Value, k: &str| v.get(k).and_then(Value::as_u64).unwrap_or(0);
    let s = |v: &Value, k: &str| v.get(k).and_then(Value::as_str).unwrap_or("-").to_owned();
    let list = |k: &str| {
        r.get(k)
            .and_then(Value::as_array)
            .cloned()
            .unwrap_or_default()
    };
    out!("{}", s(r, "file"));
    if let Some(o) = r.get("plan") {
        print_outcome(o, o.get("wall_s").and_then(Value::as_f64));
    }
    out!(
        "  messages: {} in {} chunk(s)",
        u(r, "message_count"),
        u(r, "chunks")
    );
    out!(
        "  time: {:.3} s .. {:.3} s",
        u(r, "start_time_ns") as f64 * 1e-9,
        u(r, "end_time_ns") as f64 * 1e-9
    );
    out!("  channels:");
    for c in &list("channels") {
        out!(
            "    {:<32} {:<30} {:>7} msgs",
            s(c, "topic"),
            s(c, "schema"),
            u(c, "messages")
        );
    }
    let names: Vec<String> = list("schemas").iter().map(|x| s(x, "name")).collect();
    out!("  schemas: {}", names.join(", "));
    for m in &list("metadata") {
        let name = s(m, "name");
        out!("  metadata '{name}':");
        let entries = m.get("entries").and_then(Value::as_object);
        for (k, v) in entries.into_iter().flatten() {
            if name == "taskseq" && k == "outcome" {
                continue; // shown as the plan: block
            }
            let v = v.as_str().unwrap_or_default();
            let shown: String = if v.chars().count() > 60 {
                format!(
                    "{}... ({} bytes)",
                    v.chars().take(60).collect::<String>(),
                    v.len()
                )
            } else {
                v.to_owned()
            };
            out!("    {k}: {shown}");
        }
    }
}
