//! The sweep's figure.

use plotters::prelude::*;
use serde_json::Value;
use taskseq_core::plan::sweep::Variant;

/// A JSON value as an axis label.
fn label(v: &Value) -> String {
    match v {
        Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// `best_cost.svg` of a sweep (`costs`: variant index and `cost_final` of each successful
/// variant): per swept field, the lowest `cost_final` among the variants with each of its
/// values (what the best setting of that field reaches over the rest of the grid).
pub fn best_cost(variants: &[Variant], costs: &[(usize, f64)]) -> Result<String, String> {
    let mut keys: Vec<&str> = Vec::new();
    for v in variants {
        for (k, _) in &v.overrides {
            if !keys.contains(&k.as_str()) {
                keys.push(k);
            }
        }
    }
    keys.truncate(12);
    let cols = keys.len().clamp(1, 3);
    let rows = keys.len().div_ceil(cols).max(1);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (420 * cols as u32, 320 * rows as u32))
            .into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        if keys.is_empty() || costs.is_empty() {
            root.draw(&Text::new(
                "no successful variant with a swept field: nothing to draw",
                (20, 30),
                ("sans-serif", 16),
            ))
            .map_err(|e| e.to_string())?;
        }
        let areas = root.split_evenly((rows, cols));
        for (key, area) in keys.iter().zip(areas.iter()) {
            let best = best_by_value(variants, costs, key);
            if best.is_empty() {
                continue;
            }
            draw_key(area, key, &best)?;
        }
        root.present().map_err(|e| e.to_string())?;
    }
    Ok(svg)
}

/// Per value of `key` (as its label): the value if numeric, and the best cost of the variants
/// that set it, in the order the values first appear.
fn best_by_value(
    variants: &[Variant],
    costs: &[(usize, f64)],
    key: &str,
) -> Vec<(String, Option<f64>, f64)> {
    let mut best: Vec<(String, Option<f64>, f64)> = Vec::new();
    for &(index, c) in costs {
        let Some((_, val)) = variants[index].overrides.iter().find(|(k, _)| k == key) else {
            continue;
        };
        let l = label(val);
        match best.iter_mut().find(|(x, _, _)| *x == l) {
            Some(e) => e.2 = e.2.min(c),
            None => best.push((l, val.as_f64(), c)),
        }
    }
    best
}

/// The points of one key's panel, sorted along x: (x, best cost, label), where x is the value
/// (its log10 when positive values span 50x or more) or, for non-numeric values, their position;
/// with whether the axis is numeric and logarithmic.
fn key_points(best: &[(String, Option<f64>, f64)]) -> (Vec<(f64, f64, String)>, bool, bool) {
    let numeric = best.iter().all(|(_, x, _)| x.is_some());
    let positive = numeric && best.iter().all(|(_, x, _)| x.unwrap_or(0.0) > 0.0);
    let (lo, hi) = best
        .iter()
        .filter_map(|(_, x, _)| *x)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(x), b.max(x))
        });
    let log = positive && hi / lo >= 50.0;
    let mut pts: Vec<(f64, f64, String)> = best
        .iter()
        .enumerate()
        .map(|(i, (l, x, c))| {
            let px = match x {
                Some(x) if numeric && log => x.log10(),
                Some(x) if numeric => *x,
                _ => i as f64,
            };
            (px, *c, l.clone())
        })
        .collect();
    pts.sort_by(|a, b| a.0.total_cmp(&b.0));
    (pts, numeric, log)
}

/// One key's panel: best cost_final against the key's values.
fn draw_key(
    area: &DrawingArea<SVGBackend<'_>, plotters::coord::Shift>,
    key: &str,
    best: &[(String, Option<f64>, f64)],
) -> Result<(), String> {
    let (pts, numeric, log) = key_points(best);
    let (x0, x1) = if numeric {
        let (a, b) = (pts[0].0, pts[pts.len() - 1].0);
        let pad = ((b - a) * 0.08).max(0.5 * (b.abs() * 0.1).max(1e-3));
        (a - pad, b + pad)
    } else {
        (-0.5, pts.len() as f64 - 0.5)
    };
    let (y0, y1) = pts
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
            (a.min(p.1), b.max(p.1))
        });
    let pad = ((y1 - y0) * 0.1).max(y1.abs() * 1e-2).max(1e-9);
    let labels: Vec<String> = pts.iter().map(|p| p.2.clone()).collect();
    let mut chart = ChartBuilder::on(area)
        .caption(format!("best cost_final by {key}"), ("sans-serif", 15))
        .margin(10)
        .x_label_area_size(34)
        .y_label_area_size(64)
        .build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad))
        .map_err(|e| e.to_string())?;
    let x_fmt = |x: &f64| -> String {
        if !numeric {
            let i = x.round();
            if (x - i).abs() < 1e-6 && i >= 0.0 {
                return labels.get(i as usize).cloned().unwrap_or_default();
            }
            return String::new();
        }
        super::tick(if log { 10f64.powf(*x) } else { *x })
    };
    let mut mesh = chart.configure_mesh();
    mesh.x_desc(if log {
        format!("{key} (log scale)")
    } else {
        key.to_string()
    })
    .y_desc("best cost_final")
    .x_label_formatter(&x_fmt)
    .y_label_formatter(&|y| super::tick(*y));
    if !numeric {
        mesh.x_labels(pts.len().max(2) * 2 + 1);
    }
    mesh.draw().map_err(|e| e.to_string())?;
    let color = RGBColor(31, 119, 180);
    if numeric {
        chart
            .draw_series(LineSeries::new(
                pts.iter().map(|p| (p.0, p.1)),
                color.stroke_width(2),
            ))
            .map_err(|e| e.to_string())?;
    }
    chart
        .draw_series(
            pts.iter()
                .map(|p| Circle::new((p.0, p.1), 4, color.filled())),
        )
        .map_err(|e| e.to_string())?;
    Ok(())
}
