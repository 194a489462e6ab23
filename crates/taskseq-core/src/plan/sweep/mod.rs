//! Sweeps: many plans of one schedule, each with a few fields overridden.
//!
//! A sweep is a list of *variants*. Each variant is a set of overrides: dotted field paths of the
//! schedule (`"optimizer.noise_variance"`, `"tasks[1].start"`, `"tasks[cleaning].gmm.components"`)
//! mapped to JSON values. [`variants`] reads either an explicit list of override objects or a grid
//! (`{path: [values...]}`) that it expands to the product of its axes. [`apply_overrides`] writes a
//! variant into the schedule's JSON, and [`row`] and [`table_csv`] turn the outcomes into the
//! sweep's result table.
//!
//! Nothing here runs a plan: the CLI (`taskseq sweep`) and Python (`taskseq.sweep`) run the
//! variants on their executors. Both build their tables with these functions and keep their
//! folders with [`store`], so the two agree column for column and file for file.
//!
//! A variant's plan is the plan of its schedule: its seed is `optimizer.seed` of the schedule
//! after the overrides (sweep `"optimizer.seed"` to repeat a configuration over seeds), so its
//! result does not depend on where, when or next to what it runs.
//!
//! ```
//! use serde_json::json;
//! use taskseq_core::plan::sweep::{apply_overrides, variants};
//!
//! let grid = json!({"optimizer.seed": [0, 1, 2], "tasks[b].start": [4.0, 5.0]});
//! let vs = variants(&grid)?;
//! assert_eq!(vs.len(), 6);
//! let schedule = json!({"tasks": [{"name": "a"}, {"name": "b", "start": 5.0}]});
//! let s = apply_overrides(&schedule, &vs[1].overrides)?;
//! assert_eq!(s["optimizer"]["seed"], json!(0));
//! assert_eq!(s["tasks"][1]["start"], json!(5.0));
//! # Ok::<(), taskseq_core::Error>(())
//! ```

use serde_json::{Map, Value};

use std::path::Path;

use crate::error::{Error, Result};
use crate::plan::schedule::PlanConfig;

pub mod store;

/// Most variants one sweep expands to; a grid beyond it is refused before anything runs.
pub const MAX_VARIANTS: usize = 1_000_000;

/// One configuration of a sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct Variant {
    /// Position in the sweep (0-based), the order of the result table.
    pub index: usize,
    /// Stable identifier: 16 hex digits of a 64-bit FNV-1a hash of the overrides' canonical JSON
    /// (keys sorted, no spaces). The same overrides give the same id in every sweep, which is how
    /// a resumed sweep recognises finished variants.
    pub id: String,
    /// Field path -> value, in the order the sweep gives them.
    pub overrides: Vec<(String, Value)>,
}

impl Variant {
    /// The overrides as one JSON object (keys sorted).
    pub fn overrides_json(&self) -> Value {
        Value::Object(
            self.overrides
                .iter()
                .map(|(k, v)| (k.clone(), v.clone()))
                .collect::<Map<_, _>>(),
        )
    }
}

/// The variants of a sweep specification.
///
/// - a JSON array of objects: one variant per object, its keys the overrides;
/// - a JSON object of arrays (a grid): the product of the arrays, keys in sorted order with the
///   last key varying fastest; every axis is a non-empty array (one value is `[value]`).
///
/// # Errors
///
/// [`Error::Config`] naming the entry when the specification is neither, it is empty (`[]` or
/// `{}`), a grid axis is empty or not an array, a path is malformed, the grid exceeds
/// [`MAX_VARIANTS`] or two variants are identical.
pub fn variants(spec: &Value) -> Result<Vec<Variant>> {
    let list: Vec<Vec<(String, Value)>> = match spec {
        Value::Array(items) => items
            .iter()
            .enumerate()
            .map(|(i, item)| match item {
                Value::Object(m) => Ok(m.iter().map(|(k, v)| (k.clone(), v.clone())).collect()),
                other => Err(Error::config(
                    format!("variants[{i}]"),
                    format!("expected an object of overrides, got {}", kind(other)),
                )),
            })
            .collect::<Result<_>>()?,
        Value::Object(axes) if axes.is_empty() => Vec::new(),
        Value::Object(axes) => grid(axes)?,
        other => {
            return Err(Error::config(
                "variants",
                format!(
                    "expected a list of override objects or a grid object {{\"field.path\": [values]}}, got {}",
                    kind(other)
                ),
            ));
        }
    };
    if list.is_empty() {
        return Err(Error::config(
            if spec.is_array() { "variants" } else { "grid" },
            "is empty: a sweep needs at least one variant (a grid at least one axis, a list at least one override object)",
        ));
    }
    if list.len() > MAX_VARIANTS {
        return Err(Error::config(
            "variants",
            format!(
                "lists {} variants, more than the {MAX_VARIANTS} a sweep allows",
                list.len()
            ),
        ));
    }
    let mut seen = std::collections::HashMap::new();
    list.into_iter()
        .enumerate()
        .map(|(index, overrides)| {
            for (k, _) in &overrides {
                parse_path(k).map_err(|m| Error::config(format!("variants[{index}].{k}"), m))?;
            }
            let v = Variant {
                index,
                id: String::new(),
                overrides,
            };
            let id = format!("{:016x}", fnv1a(v.overrides_json().to_string().as_bytes()));
            if let Some(first) = seen.insert(id.clone(), index) {
                return Err(Error::config(
                    format!("variants[{index}]"),
                    format!("repeats variants[{first}] ({})", v.overrides_json()),
                ));
            }
            Ok(Variant { id, ..v })
        })
        .collect()
}

/// The product of a grid's axes, keys in sorted order with the last varying fastest; every axis
/// a non-empty array, the product at most [`MAX_VARIANTS`].
fn grid(axes: &Map<String, Value>) -> Result<Vec<Vec<(String, Value)>>> {
    let mut total: usize = 1;
    let axes: Vec<(&String, Vec<&Value>)> = axes
        .iter()
        .map(|(k, v)| {
            let values: Vec<&Value> = match v {
                Value::Array(a) => a.iter().collect(),
                one => {
                    return Err(Error::config(
                        format!("grid.{k}"),
                        format!(
                            "is {}, not a list of values (one value is written [{one}])",
                            kind(one)
                        ),
                    ));
                }
            };
            if values.is_empty() {
                return Err(Error::config(
                    format!("grid.{k}"),
                    "lists no value (an empty axis makes an empty sweep)",
                ));
            }
            total = total.saturating_mul(values.len());
            Ok((k, values))
        })
        .collect::<Result<_>>()?;
    if total > MAX_VARIANTS {
        return Err(Error::config(
            "grid",
            format!("expands to {total} variants, more than the {MAX_VARIANTS} a sweep allows"),
        ));
    }
    Ok((0..total)
        .map(|mut n| {
            let mut picked = vec![(String::new(), Value::Null); axes.len()];
            for (a, (k, values)) in axes.iter().enumerate().rev() {
                picked[a] = ((*k).clone(), values[n % values.len()].clone());
                n /= values.len();
            }
            picked
        })
        .collect())
}

/// 64-bit FNV-1a: a stable, dependency-free hash for variant ids (not for security).
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

fn kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

/// One step of a field path.
#[derive(Debug, Clone, PartialEq)]
enum Step {
    Key(String),
    Index(usize),
    Named(String),
}

/// `a.b[2].c[name]` -> [Key a, Key b, Index 2, Key c, Named name].
fn parse_path(path: &str) -> std::result::Result<Vec<Step>, String> {
    let mut steps = Vec::new();
    for part in path.split('.') {
        let (key, mut rest) = match part.find('[') {
            Some(i) => (&part[..i], &part[i..]),
            None => (part, ""),
        };
        if key.is_empty() && (steps.is_empty() || rest.is_empty()) {
            return Err(format!("malformed field path '{path}' (an empty name)"));
        }
        if !key.is_empty() {
            steps.push(Step::Key(key.to_string()));
        }
        while !rest.is_empty() {
            let close = rest
                .find(']')
                .filter(|_| rest.starts_with('['))
                .ok_or_else(|| {
                    format!("malformed field path '{path}' (expected [index] or [name])")
                })?;
            let inner = &rest[1..close];
            if inner.is_empty() {
                return Err(format!("malformed field path '{path}' (empty brackets)"));
            }
            steps.push(match inner.parse::<usize>() {
                Ok(i) => Step::Index(i),
                Err(_) => Step::Named(inner.to_string()),
            });
            rest = &rest[close + 1..];
        }
    }
    Ok(steps)
}

/// The schedule with one variant's overrides written in.
///
/// Missing objects on the way are created (`"optimizer.noise_variance"` works on a schedule
/// without `optimizer`); `[i]` indexes an array and `[name]` picks the element whose `"name"` is
/// `name` (`tasks[cleaning].start`). The result is validated only when it is planned.
///
/// # Errors
///
/// [`Error::Config`] naming the override when a path is malformed, an index is out of range, no
/// element has the name, or a step goes through a value that is not an object or array.
pub fn apply_overrides(schedule: &Value, overrides: &[(String, Value)]) -> Result<Value> {
    let mut out = schedule.clone();
    for (path, value) in overrides {
        let steps = parse_path(path).map_err(|m| Error::config(path.clone(), m))?;
        set(&mut out, &steps, value.clone()).map_err(|m| Error::config(path.clone(), m))?;
    }
    Ok(out)
}

fn set(root: &mut Value, steps: &[Step], value: Value) -> std::result::Result<(), String> {
    let mut here = root;
    let mut walked = String::new();
    for (i, step) in steps.iter().enumerate() {
        let last = i + 1 == steps.len();
        let at = if walked.is_empty() {
            "the schedule".to_string()
        } else {
            format!("'{walked}'")
        };
        here = match step {
            Step::Key(k) => {
                let obj = match here {
                    Value::Object(m) => m,
                    Value::Null => {
                        *here = Value::Object(Map::new());
                        here.as_object_mut().expect("just made an object")
                    }
                    other => {
                        return Err(format!("{at} is {}, not an object with '{k}'", kind(other)));
                    }
                };
                if !walked.is_empty() {
                    walked.push('.');
                }
                walked.push_str(k);
                if last {
                    obj.insert(k.clone(), value);
                    return Ok(());
                }
                obj.entry(k.clone()).or_insert(Value::Null)
            }
            Step::Index(n) => {
                let arr = here
                    .as_array_mut()
                    .ok_or_else(|| format!("{at} is not an array, so [{n}] indexes nothing"))?;
                let len = arr.len();
                walked.push_str(&format!("[{n}]"));
                let slot = arr
                    .get_mut(*n)
                    .ok_or_else(|| format!("index {n} is out of range: {at} has {len} elements"))?;
                if last {
                    *slot = value;
                    return Ok(());
                }
                slot
            }
            Step::Named(name) => {
                let arr = here
                    .as_array_mut()
                    .ok_or_else(|| format!("{at} is not an array, so [{name}] names nothing"))?;
                let names: Vec<String> = arr
                    .iter()
                    .filter_map(|e| e.get("name").and_then(Value::as_str).map(str::to_string))
                    .collect();
                walked.push_str(&format!("[{name}]"));
                let slot = arr
                    .iter_mut()
                    .find(|e| e.get("name").and_then(Value::as_str) == Some(name.as_str()))
                    .ok_or_else(|| {
                        format!(
                            "{at} has no element named '{name}' (names: {})",
                            names.join(", ")
                        )
                    })?;
                if last {
                    *slot = value;
                    return Ok(());
                }
                slot
            }
        };
    }
    Ok(())
}

/// Checks every variant against `schedule` before anything is planned: each variant's whole set
/// of overrides is applied and the result read against the schedule's schema (no file is read).
/// A key that names no field or no task, or a value of the wrong type, is the same mistake in
/// every variant that has it, so it is found here rather than after every variant has failed. A
/// value of the right type that a plan refuses (a component count of 0), and a schedule that
/// fails by itself whatever the overrides, stay each variant's error row.
///
/// # Errors
///
/// [`Error::Config`] whose field names the override that fails alone on the schedule
/// (`optimizer.seed = "x"`) or, when only the combination fails, the variant (`variants[3]
/// {...}`), and whose message is the schedule's error.
pub fn check_variants(schedule: &Value, variants: &[Variant]) -> Result<()> {
    let read = |s: &Value| PlanConfig::deserialize_json(&s.to_string(), None, Path::new("."));
    let message = |r: Result<PlanConfig>| r.err().map(|e| schedule_message(&e));
    let own = message(read(schedule));
    for v in variants {
        let Some(found) = message(apply_overrides(schedule, &v.overrides).and_then(|s| read(&s)))
        else {
            continue;
        };
        if own.as_ref() == Some(&found) {
            continue; // the schedule's own error, not the grid's
        }
        // Name the override that fails alone, when one does.
        for (key, value) in &v.overrides {
            let one = [(key.clone(), value.clone())];
            if let Some(alone) = message(apply_overrides(schedule, &one).and_then(|s| read(&s)))
                && own.as_ref() != Some(&alone)
            {
                return Err(Error::config(format!("{key} = {value}"), alone));
            }
        }
        return Err(Error::config(
            format!("variants[{}] {}", v.index, v.overrides_json()),
            found,
        ));
    }
    Ok(())
}

/// A schedule error without the schedule's source and position (a variant's schedule is built in
/// memory, so those would point nowhere).
fn schedule_message(e: &Error) -> String {
    match e {
        Error::Parse { message, .. } => format!("the schedule would be invalid: {message}"),
        Error::Config { field, message, .. } => {
            format!("the schedule would be invalid: {field}: {message}")
        }
        other => format!("the schedule would be invalid: {other}"),
    }
}

/// Summary fields whose values change from run to run (wall-clock times); tables compared across
/// executors leave these out.
pub const TIMING_COLUMNS: &[&str] = &[
    "wall_s",
    "elapsed_s",
    "timings.load_s",
    "timings.model_s",
    "timings.optimize_s",
    "timings.finish_s",
    "timings.total_s",
];

/// One row of the result table: `variant` (the id), the overrides under their paths, `error`
/// (null on success), `wall_s` (the variant's wall time, seconds), then the summary's fields in
/// alphabetical order, objects flattened to dotted names (`timings.total_s`). A failed variant
/// has no summary fields.
pub fn row(
    variant: &Variant,
    outcome: std::result::Result<&Value, &str>,
    wall_s: f64,
) -> Vec<(String, Value)> {
    let mut r = vec![("variant".to_string(), Value::String(variant.id.clone()))];
    r.extend(variant.overrides.iter().cloned());
    r.push((
        "error".into(),
        match outcome {
            Ok(_) => Value::Null,
            Err(m) => Value::String(m.to_string()),
        },
    ));
    r.push((
        "wall_s".into(),
        serde_json::Number::from_f64(wall_s).map_or(Value::Null, Value::Number),
    ));
    if let Ok(Value::Object(summary)) = outcome {
        flatten("", summary, &mut r);
    }
    r
}

fn flatten(prefix: &str, m: &Map<String, Value>, out: &mut Vec<(String, Value)>) {
    for (k, v) in m {
        let name = format!("{prefix}{k}");
        match v {
            Value::Object(inner) => flatten(&format!("{name}."), inner, out),
            other => out.push((name, other.clone())),
        }
    }
}

/// The columns of a table: every row's names, in the order they first appear.
pub fn columns(rows: &[Vec<(String, Value)>]) -> Vec<String> {
    let mut cols: Vec<String> = Vec::new();
    let mut seen = std::collections::HashSet::new();
    for r in rows {
        for (k, _) in r {
            if seen.insert(k.clone()) {
                cols.push(k.clone());
            }
        }
    }
    cols
}

/// The table as CSV (RFC 4180 quoting): a header of [`columns`], one line per row; strings
/// bare, numbers and booleans as JSON writes them, arrays as their JSON text, null and absent
/// fields empty.
pub fn table_csv(rows: &[Vec<(String, Value)>]) -> String {
    let cols = columns(rows);
    let mut out = String::new();
    let line = |cells: Vec<String>| -> String {
        let mut s = cells
            .into_iter()
            .map(|c| quote(&c))
            .collect::<Vec<_>>()
            .join(",");
        s.push('\n');
        s
    };
    out.push_str(&line(cols.clone()));
    for r in rows {
        let cells = cols
            .iter()
            .map(|c| match r.iter().find(|(k, _)| k == c).map(|(_, v)| v) {
                None | Some(Value::Null) => String::new(),
                Some(Value::String(s)) => s.clone(),
                Some(v) => v.to_string(),
            })
            .collect();
        out.push_str(&line(cells));
    }
    out
}

/// The table as JSON: an array with one object per row, its keys in the row's order (one row
/// per line).
pub fn table_json(rows: &[Vec<(String, Value)>]) -> String {
    let mut out = String::from("[");
    for (i, r) in rows.iter().enumerate() {
        out.push_str(if i == 0 { "\n  {" } else { ",\n  {" });
        for (j, (k, v)) in r.iter().enumerate() {
            if j > 0 {
                out.push_str(", ");
            }
            out.push_str(&Value::String(k.clone()).to_string());
            out.push_str(": ");
            out.push_str(&v.to_string());
        }
        out.push('}');
    }
    out.push_str(if rows.is_empty() { "]\n" } else { "\n]\n" });
    out
}

fn quote(cell: &str) -> String {
    if cell.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", cell.replace('"', "\"\""))
    } else {
        cell.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn grid_is_the_product_last_key_fastest() {
        let vs = variants(&json!({"b": [1, 2, 3], "a": ["x", "y"]})).unwrap();
        let got: Vec<Value> = vs.iter().map(Variant::overrides_json).collect();
        assert_eq!(
            got,
            vec![
                json!({"a": "x", "b": 1}),
                json!({"a": "x", "b": 2}),
                json!({"a": "x", "b": 3}),
                json!({"a": "y", "b": 1}),
                json!({"a": "y", "b": 2}),
                json!({"a": "y", "b": 3}),
            ]
        );
        assert_eq!(vs[4].index, 4);
        // Ids depend on the overrides only, never on the position.
        let again = variants(&json!([{"b": 2, "a": "y"}])).unwrap();
        assert_eq!(again[0].id, vs[4].id);
        assert_ne!(vs[0].id, vs[1].id);
        assert_eq!(vs[0].id.len(), 16);
    }

    #[test]
    fn bad_specs_name_the_entry() {
        let e = variants(&json!({"a": []})).unwrap_err().to_string();
        assert!(e.contains("grid.a") && e.contains("no value"), "{e}");
        let e = variants(&json!([{"a": 1}, 3])).unwrap_err().to_string();
        assert!(e.contains("variants[1]"), "{e}");
        let e = variants(&json!([{"a": 1}, {"a": 1}]))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("variants[1]") && e.contains("repeats variants[0]"),
            "{e}"
        );
        let e = variants(&json!({"a": 3})).unwrap_err().to_string();
        assert!(
            e.contains("grid.a") && e.contains("not a list") && e.contains("[3]"),
            "{e}"
        );
        for empty in [json!([]), json!({})] {
            let e = variants(&empty).unwrap_err().to_string();
            assert!(e.contains("is empty"), "{empty}: {e}");
        }
        let e = variants(&json!("x")).unwrap_err().to_string();
        assert!(e.contains("a string"), "{e}");
        let e = variants(&json!([{"a..b": 1}])).unwrap_err().to_string();
        assert!(
            e.contains("variants[0].a..b") && e.contains("malformed"),
            "{e}"
        );
        let big: Map<String, Value> = (0..7)
            .map(|i| {
                (
                    format!("k{i}"),
                    Value::Array((0..10).map(Value::from).collect()),
                )
            })
            .collect();
        let e = variants(&Value::Object(big)).unwrap_err().to_string();
        assert!(e.contains("10000000 variants"), "{e}");
    }

    #[test]
    fn overrides_create_objects_and_find_names() {
        let s = json!({"tasks": [{"name": "a", "gmm": {"components": 5}}, {"name": "b"}]});
        let o = vec![
            ("optimizer.basis.count".to_string(), json!(12)),
            ("tasks[1].start".to_string(), json!(4.5)),
            ("tasks[a].gmm.components".to_string(), json!(3)),
            ("robot.joints".to_string(), Value::Null),
        ];
        let got = apply_overrides(&s, &o).unwrap();
        assert_eq!(got["optimizer"]["basis"]["count"], json!(12));
        assert_eq!(got["tasks"][1]["start"], json!(4.5));
        assert_eq!(got["tasks"][0]["gmm"]["components"], json!(3));
        assert_eq!(got["robot"]["joints"], Value::Null);
        assert_eq!(
            s["tasks"][0]["gmm"]["components"],
            json!(5),
            "the input is not modified"
        );
    }

    #[test]
    fn override_errors_name_the_path_and_what_is_there() {
        let s = json!({"tasks": [{"name": "a"}], "time": {"dt": 0.01}});
        let err = |p: &str| {
            apply_overrides(&s, &[(p.to_string(), json!(1))])
                .unwrap_err()
                .to_string()
        };
        let e = err("tasks[3].start");
        assert!(
            e.starts_with("tasks[3].start: ")
                && e.contains("out of range")
                && e.contains("1 elements"),
            "{e}"
        );
        let e = err("tasks[zz].start");
        assert!(
            e.contains("no element named 'zz'") && e.contains("names: a"),
            "{e}"
        );
        let e = err("time.dt.x");
        assert!(e.contains("'time.dt' is a number"), "{e}");
        let e = err("time[0]");
        assert!(e.contains("not an array"), "{e}");
        let e = err("tasks[0");
        assert!(e.contains("malformed"), "{e}");
    }

    #[test]
    fn variants_are_checked_against_the_schedule_before_planning() {
        let s = json!({"robot": {"urdf": "arm.urdf", "base": "base", "tip": "tool"},
            "time": {"duration": 4.0, "dt": 0.01},
            "tasks": [{"name": "reach", "demos": ["demos/*.csv"]}],
            "activation": {"keyframes": {"reach": [[0, 1], [4, 1]]}}});
        let check = |spec: Value| check_variants(&s, &variants(&spec).unwrap());
        check(json!({"optimizer.seed": [0, 1], "tasks[reach].gmm.components": [2, 3]})).unwrap();
        let e = check(json!({"optimizer.seed": [0, "x"]}))
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("optimizer.seed = \"x\": ") && e.contains("invalid type"),
            "{e}"
        );
        let e = check(json!({"optimizer.seedd": [1]}))
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("optimizer.seedd = 1: ") && e.contains("unknown field `seedd`"),
            "{e}"
        );
        let e = check(json!({"tasks[nope].start": [1.0]}))
            .unwrap_err()
            .to_string();
        assert!(e.contains("no element named 'nope'"), "{e}");
        // A value a plan refuses, of the right type, is left to the plan (an error row).
        check(json!({"time.dt": [-1.0], "tasks[0].gmm.components": [0]})).unwrap();
        // Valid only together (a new task list, then a field of its new task): accepted.
        let vs = variants(
            &json!([{"tasks": [{"name": "new", "demos": ["d/*.csv"]}], "tasks[new].start": 1.0}]),
        )
        .unwrap();
        check_variants(&s, &vs).unwrap();
        // Each fine alone, not together (the new task list has no task 'reach'): the variant.
        let vs = variants(
            &json!([{"tasks": [{"name": "new", "demos": ["d/*.csv"]}], "tasks[reach].start": 1.0}]),
        )
        .unwrap();
        let e = check_variants(&s, &vs).unwrap_err().to_string();
        assert!(e.starts_with("variants[0] "), "{e}");
        assert!(!e.contains("<schedule>"), "{e}");
        // A schedule that fails by itself is the schedule's error, left to the plans' rows.
        let broken = json!({"robot": {"urdf": "arm.urdf", "base": "base", "tip": "tool"},
            "time": {"duration": 4.0, "dt": 0.01}, "tasks": 3,
            "activation": {"keyframes": {}}});
        let vs = variants(&json!([{"optimizer.seed": 1}, {"tasks": []}])).unwrap();
        check_variants(&broken, &vs).unwrap();
    }

    #[test]
    fn rows_flatten_and_csv_quotes() {
        let v = &variants(&json!([{"optimizer.seed": 3}])).unwrap()[0];
        let summary = json!({"cost_final": 1.5, "timings": {"total_s": 0.25}, "warnings": ["a, \"b\""], "tasks": ["x"]});
        let ok = row(v, Ok(&summary), 0.5);
        let names: Vec<&str> = ok.iter().map(|(k, _)| k.as_str()).collect();
        assert_eq!(
            names,
            [
                "variant",
                "optimizer.seed",
                "error",
                "wall_s",
                "cost_final",
                "tasks",
                "timings.total_s",
                "warnings"
            ]
        );
        let bad = row(v, Err("tasks[0].gmm.components: must be >= 1"), 0.0);
        assert_eq!(bad.len(), 4);
        let csv = table_csv(&[ok, bad]);
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(
            lines[0],
            "variant,optimizer.seed,error,wall_s,cost_final,tasks,timings.total_s,warnings"
        );
        assert_eq!(
            lines[1],
            format!(
                "{},3,,0.5,1.5,\"[\"\"x\"\"]\",0.25,\"[\"\"a, \\\"\"b\\\"\"\"\"]\"",
                v.id
            )
        );
        assert_eq!(
            lines[2],
            format!("{},3,tasks[0].gmm.components: must be >= 1,0.0,,,,", v.id)
        );
    }
}
