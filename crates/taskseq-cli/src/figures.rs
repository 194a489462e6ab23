//! The four SVG figures of a plan (the paper's Fig. 5-7), drawn with plotters' SVG backend.
//!
//! - `cartesian.svg`: per-task Cartesian references and the blended path, x, y and z over time;
//! - `activation.svg`: the activations pi_k(t);
//! - `joints.svg`: each joint's optimized trajectory, plain IK and the tasks' references;
//! - `cost.svg`: the noise-free cost per update, mean and standard deviation over repetitions.

use plotters::prelude::*;
use taskseq_core::plan::PlanResult;

type Res<T> = Result<T, String>;

const TASK_COLORS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(23, 190, 207),
];
const BLEND: RGBColor = RGBColor(20, 160, 60);
const OPT: RGBColor = RGBColor(0, 0, 0);
const IK: RGBColor = RGBColor(140, 140, 140);

/// Plot at most about 3000 points per series: long plans are thinned evenly (the files stay small;
/// every sample is in trajectory.csv and plan.mcap).
fn stride(plan: &PlanResult) -> usize {
    plan.t.len().div_ceil(3000).max(1)
}

fn err<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        if v.is_finite() {
            (lo.min(v), hi.max(v))
        } else {
            (lo, hi)
        }
    });
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.08).max(1e-6);
    (lo - pad, hi + pad)
}

/// Every figure as (file name, SVG text).
pub fn all(plan: &PlanResult) -> Res<Vec<(&'static str, String)>> {
    Ok(vec![
        ("cartesian.svg", cartesian(plan)?),
        ("activation.svg", activation(plan)?),
        ("joints.svg", joints(plan)?),
        ("cost.svg", cost(plan)?),
    ])
}

fn cartesian(plan: &PlanResult) -> Res<String> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (900, 820)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let (title, body) = root.split_vertically(40);
        title
            .titled(
                "Cartesian references per task and the blended path",
                ("sans-serif", 20),
            )
            .map_err(err)?;
        let panels = body.split_evenly((3, 1));
        let t_end = *plan.t.last().unwrap_or(&1.0);
        for (axis, area) in panels.iter().enumerate() {
            let vals = plan
                .tasks
                .iter()
                .flat_map(|t| t.x_mean.iter().map(move |m| m[axis]))
                .chain(plan.x_ref.iter().map(|m| m[axis]));
            let (lo, hi) = range(vals);
            let mut chart = ChartBuilder::on(area)
                .margin(8)
                .x_label_area_size(30)
                .y_label_area_size(60)
                .build_cartesian_2d(0.0..t_end, lo..hi)
                .map_err(err)?;
            chart
                .configure_mesh()
                .x_desc("t [s]")
                .y_desc(["x [m]", "y [m]", "z [m]"][axis])
                .light_line_style(WHITE.mix(0.0))
                .draw()
                .map_err(err)?;
            // The blended path first, wide and light, so the task references stay visible on top of it.
            chart
                .draw_series(LineSeries::new(
                    plan.t
                        .iter()
                        .zip(&plan.x_ref)
                        .step_by(stride(plan))
                        .map(|(t, m)| (*t, m[axis])),
                    BLEND.mix(0.55).stroke_width(6),
                ))
                .map_err(err)?
                .label("blended")
                .legend(|(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], BLEND.mix(0.55).stroke_width(6))
                });
            for (k, task) in plan.tasks.iter().enumerate() {
                let c = TASK_COLORS[k % TASK_COLORS.len()];
                chart
                    .draw_series(LineSeries::new(
                        plan.t
                            .iter()
                            .zip(&task.x_mean)
                            .step_by(stride(plan))
                            .map(|(t, m)| (*t, m[axis])),
                        c.stroke_width(2),
                    ))
                    .map_err(err)?
                    .label(task.name.clone())
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2))
                    });
            }
            if axis == 0 {
                chart
                    .configure_series_labels()
                    .background_style(WHITE.mix(0.8))
                    .border_style(BLACK)
                    .position(SeriesLabelPosition::UpperRight)
                    .draw()
                    .map_err(err)?;
            }
        }
        root.present().map_err(err)?;
    }
    Ok(svg)
}

fn activation(plan: &PlanResult) -> Res<String> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (900, 320)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let t_end = *plan.t.last().unwrap_or(&1.0);
        let mut chart = ChartBuilder::on(&root)
            .caption("Activations", ("sans-serif", 20))
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(50)
            .build_cartesian_2d(0.0..t_end, -0.05..1.05)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("t [s]")
            .y_desc("pi_k(t)")
            .draw()
            .map_err(err)?;
        for (k, task) in plan.tasks.iter().enumerate() {
            let c = TASK_COLORS[k % TASK_COLORS.len()];
            chart
                .draw_series(LineSeries::new(
                    plan.t
                        .iter()
                        .enumerate()
                        .step_by(stride(plan))
                        .map(|(n, t)| (*t, plan.activations[(n, k)])),
                    c.stroke_width(2),
                ))
                .map_err(err)?
                .label(task.name.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(err)?;
        root.present().map_err(err)?;
    }
    Ok(svg)
}

fn joints(plan: &PlanResult) -> Res<String> {
    let d = plan.dof();
    let cols = if d > 4 { 2 } else { 1 };
    let rows = d.div_ceil(cols);
    let mut svg = String::new();
    {
        let root =
            SVGBackend::with_string(&mut svg, (1000, (60 + 220 * rows) as u32)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let (title, body) = root.split_vertically(50);
        title
            .titled("Joints: optimized (black), plain IK (grey), task references (colour, active where thick)", ("sans-serif", 18))
            .map_err(err)?;
        let panels = body.split_evenly((rows, cols));
        let t_end = *plan.t.last().unwrap_or(&1.0);
        let names = plan.chain.joint_names();
        for (j, area) in panels.iter().enumerate().take(d) {
            let q_opt = (0..plan.n_steps()).map(|n| plan.q[n * d + j]);
            let q_ik = (0..plan.n_steps()).map(|n| plan.q_ik[n * d + j]);
            let refs = plan
                .tasks
                .iter()
                .flat_map(|t| t.q_mean.iter().map(move |m| m[j]));
            let (lo, hi) = range(q_opt.clone().chain(q_ik.clone()).chain(refs));
            let mut chart = ChartBuilder::on(area)
                .caption(names[j].as_str(), ("sans-serif", 15))
                .margin(6)
                .x_label_area_size(25)
                .y_label_area_size(55)
                .build_cartesian_2d(0.0..t_end, lo..hi)
                .map_err(err)?;
            chart
                .configure_mesh()
                .light_line_style(WHITE.mix(0.0))
                .draw()
                .map_err(err)?;
            for (k, task) in plan.tasks.iter().enumerate() {
                let c = TASK_COLORS[k % TASK_COLORS.len()];
                chart
                    .draw_series(LineSeries::new(
                        plan.t
                            .iter()
                            .zip(&task.q_mean)
                            .step_by(stride(plan))
                            .map(|(t, m)| (*t, m[j])),
                        c.mix(0.35).stroke_width(1),
                    ))
                    .map_err(err)?;
                // Thick where the task is active (pi_k > 0.5).
                let mut seg: Vec<(f64, f64)> = Vec::new();
                for n in (0..plan.n_steps()).step_by(stride(plan)) {
                    if plan.activations[(n, k)] > 0.5 {
                        seg.push((plan.t[n], task.q_mean[n][j]));
                    } else if !seg.is_empty() {
                        chart
                            .draw_series(LineSeries::new(
                                std::mem::take(&mut seg),
                                c.stroke_width(3),
                            ))
                            .map_err(err)?;
                    }
                }
                if !seg.is_empty() {
                    chart
                        .draw_series(LineSeries::new(seg, c.stroke_width(3)))
                        .map_err(err)?;
                }
            }
            chart
                .draw_series(LineSeries::new(
                    plan.t.iter().copied().zip(q_ik).step_by(stride(plan)),
                    IK.stroke_width(2),
                ))
                .map_err(err)?;
            chart
                .draw_series(LineSeries::new(
                    plan.t.iter().copied().zip(q_opt).step_by(stride(plan)),
                    OPT.stroke_width(2),
                ))
                .map_err(err)?;
        }
        root.present().map_err(err)?;
    }
    Ok(svg)
}

fn cost(plan: &PlanResult) -> Res<String> {
    let updates = plan.cost_history.iter().map(Vec::len).max().unwrap_or(1);
    let mut mean = Vec::with_capacity(updates);
    let mut sd = Vec::with_capacity(updates);
    for u in 0..updates {
        let v: Vec<f64> = plan
            .cost_history
            .iter()
            .filter_map(|h| h.get(u).copied())
            .filter(|c| c.is_finite())
            .collect();
        let m = v.iter().sum::<f64>() / v.len().max(1) as f64;
        let s = (v.iter().map(|c| (c - m) * (c - m)).sum::<f64>() / v.len().max(1) as f64).sqrt();
        mean.push(m);
        sd.push(s);
    }
    let (lo, hi) = range(mean.iter().zip(&sd).flat_map(|(m, s)| [m - s, m + s]));
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (800, 420)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(
                format!(
                    "KL cost per update: mean and std over {} repetitions",
                    plan.cost_history.len()
                ),
                ("sans-serif", 18),
            )
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(80)
            .build_cartesian_2d(-0.5..(updates as f64 - 0.5), lo..hi)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("update")
            .y_desc("J_KL")
            .draw()
            .map_err(err)?;
        for (u, (m, s)) in mean.iter().zip(&sd).enumerate() {
            let x = u as f64;
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(x, m - s), (x, m + s)],
                    TASK_COLORS[0].stroke_width(2),
                )))
                .map_err(err)?;
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(x - 0.15, m - s), (x + 0.15, m - s)],
                    TASK_COLORS[0].stroke_width(2),
                )))
                .map_err(err)?;
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(x - 0.15, m + s), (x + 0.15, m + s)],
                    TASK_COLORS[0].stroke_width(2),
                )))
                .map_err(err)?;
        }
        chart
            .draw_series(LineSeries::new(
                mean.iter().enumerate().map(|(u, m)| (u as f64, *m)),
                OPT.stroke_width(2),
            ))
            .map_err(err)?;
        chart
            .draw_series(
                mean.iter()
                    .enumerate()
                    .map(|(u, m)| Circle::new((u as f64, *m), 3, OPT.filled())),
            )
            .map_err(err)?;
        root.present().map_err(err)?;
    }
    Ok(svg)
}
