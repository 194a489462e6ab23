//! The learned schedule: the base's sections, the tasks, and the activations as linear
//! keyframes (docs/METHOD.md 12.5, steps 5 and 6), and the JSON it is written as.

use serde::Serialize;
use serde_json::{Map, Value, json};

use super::{Base, KEYFRAME_TOLERANCE, Timing};
use crate::blend::activation::{Interpolation, Keyframes, activations as interpolate};
use crate::error::{Error, Result};
use crate::plan::schedule::{PlanConfig, Space};

/// Indented JSON with a final newline, arrays of numbers (keyframes, times) on one line.
pub(super) fn pretty<T: Serialize>(v: &T) -> Result<Vec<u8>> {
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
pub(super) fn round9(x: f64) -> f64 {
    (x * 1e9).round() / 1e9
}

/// The keyframe times: a subset of the grid whose linear interpolation stays within
/// [`KEYFRAME_TOLERANCE`] (less the 1e-9 the written values are rounded by) of every task's
/// activation (rows of `k` per grid time) at every grid time, one set for all tasks so that the
/// interpolated activations still sum to 1. Greedy: from each knot, the farthest grid time all
/// of whose chords so far fit, found in one pass by narrowing, per task, the interval of slopes
/// that keep every grid time passed within the tolerance.
fn keyframe_indices(grid: &[f64], activations: &[f64], k: usize) -> Vec<usize> {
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
pub(super) fn schedule(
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
}
