//! The SVG figures of a plan, drawn with plotters' SVG backend, laid out like the paper's:
//!
//! - `cartesian.svg` (Fig. 5, top): per task its demonstrations (thin), its GMR mean and a ±2σ
//!   band, and the blended path the IK tracks, for x, y and z over time;
//! - `activation.svg` (Fig. 5, bottom): the activations pi_k(t);
//! - `joints.svg` (Fig. 6): per joint the demonstrations' trajectories behind each task's GMR mean
//!   and ±2σ band, plain IK and the optimized plan;
//! - `cost.svg` (Fig. 7): the noise-free cost against cost evaluations for the method that ran,
//!   one line per repetition (or start), the mean ± std where repetitions share an evaluation
//!   count, and the plain-IK cost for reference;
//! - `path3d.svg`: the hand path in 3-D with the demonstrations;
//! - a sweep's `best_cost.svg` ([`sweep`]).
//!
//! Demonstrations are drawn on the plan's clock (shifted by the task's `start`). Long series are
//! thinned to about 1000 points, demonstrations to 400 (every sample is in trajectory.csv and
//! plan.mcap).

use nalgebra::{Quaternion, UnitQuaternion};
use plotters::coord::Shift;
use plotters::prelude::*;
use taskseq_core::math::so3;
use taskseq_core::plan::PlanResult;
use taskseq_core::robot::JointKind;

pub mod sweep;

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

fn task_color(k: usize) -> RGBColor {
    TASK_COLORS[k % TASK_COLORS.len()]
}

/// Every `stride`-th point keeps a series of `len` points near 1000 (a pixel each).
fn stride_of(len: usize) -> usize {
    len.div_ceil(1000).max(1)
}

/// Demonstrations are many thin background lines: about 400 points each keep the files small.
fn demo_stride(len: usize) -> usize {
    len.div_ceil(400).max(1)
}

/// A legend entry: a short line in the series' style.
fn swatch(style: impl Into<ShapeStyle>) -> impl Fn((i32, i32)) -> PathElement<(i32, i32)> {
    let style = style.into();
    move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], style)
}

fn err<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

/// A tick label with at most four significant digits and no trailing zeros: `90000` -> `9e4`,
/// `0.25` -> `0.25`, `3.0` -> `3`.
pub(crate) fn tick(v: f64) -> String {
    if !v.is_finite() {
        return v.to_string();
    }
    // Axis ticks at zero come out as rounding residues (e.g. -2.8e-17).
    if v.abs() < 1e-9 {
        return "0".into();
    }
    let a = v.abs();
    if !(1e-3..1e4).contains(&a) {
        let s = format!("{v:.3e}");
        let (mant, exp) = s.split_once('e').unwrap_or((&s, "0"));
        let mant = mant.trim_end_matches('0').trim_end_matches('.');
        return format!("{mant}e{exp}");
    }
    let digits = (3 - a.log10().floor() as i32).clamp(0, 6) as usize;
    let s = format!("{v:.digits$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_owned()
    } else {
        s
    }
}

/// Padded (lo, hi) of the finite values; (0, 1) when there are none.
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
    let mut out = vec![
        ("cartesian.svg", cartesian(plan)?),
        ("activation.svg", activation(plan)?),
        ("joints.svg", joints(plan)?),
        ("cost.svg", cost(plan)?),
        ("path3d.svg", path3d(plan)?),
    ];
    if plan.reference.pose.is_some() {
        out.push(("orientation.svg", orientation(plan)?));
    }
    Ok(out)
}

/// One time-series panel: demonstrations (per task, list of (t, value) polylines), per-task mean
/// and standard deviation on the grid, and extra named lines drawn on top.
struct Panel<'a> {
    y_desc: String,
    caption: Option<&'a str>,
    demos: Vec<Vec<Vec<(f64, f64)>>>,
    means: Vec<Vec<f64>>,
    sds: Vec<Vec<f64>>,
    /// (label, colour, width, values on the grid)
    lines: Vec<(&'static str, RGBColor, u32, Vec<f64>)>,
    legend: bool,
}

/// Task k's GMR mean shifted by `sign` two standard deviations, per grid point.
fn band<'p>(p: &'p Panel<'_>, k: usize, sign: f64) -> impl Iterator<Item = f64> + 'p {
    p.means[k]
        .iter()
        .zip(&p.sds[k])
        .map(move |(m, s)| m + sign * 2.0 * s)
}

type PanelChart<'a, 'b> = ChartContext<
    'a,
    SVGBackend<'b>,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

fn draw_panel(plan: &PlanResult, area: &DrawingArea<SVGBackend<'_>, Shift>, p: &Panel) -> Res<()> {
    let stride = stride_of(plan.reference.t.len());
    let t_end = *plan.reference.t.last().unwrap_or(&1.0);
    let values = (0..p.means.len())
        .flat_map(|k| band(p, k, 1.0).chain(band(p, k, -1.0)))
        .chain(p.demos.iter().flatten().flatten().map(|pt| pt.1))
        .chain(p.lines.iter().flat_map(|l| l.3.iter().copied()));
    let (lo, hi) = range(values);
    let mut builder = ChartBuilder::on(area);
    if let Some(c) = p.caption {
        builder.caption(c, ("sans-serif", 15));
    }
    let mut chart = builder
        .margin(6)
        .x_label_area_size(30)
        .y_label_area_size(62)
        .build_cartesian_2d(0.0..t_end, lo..hi)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("t [s]")
        .y_desc(p.y_desc.as_str())
        .x_label_formatter(&|v| tick(*v))
        .y_label_formatter(&|v| tick(*v))
        .light_line_style(WHITE.mix(0.0))
        .draw()
        .map_err(err)?;
    draw_panel_demos(&mut chart, p)?;
    draw_panel_bands(&mut chart, plan, p, stride)?;
    for (label, c, w, v) in &p.lines {
        let (c, w) = (*c, *w);
        chart
            .draw_series(LineSeries::new(
                plan.reference
                    .t
                    .iter()
                    .copied()
                    .zip(v.iter().copied())
                    .step_by(stride),
                c.stroke_width(w),
            ))
            .map_err(err)?
            .label(*label)
            .legend(swatch(c.stroke_width(w)));
    }
    if p.legend {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(err)?;
    }
    Ok(())
}

/// A panel's demonstrations, thin, in their task's color.
fn draw_panel_demos(chart: &mut PanelChart<'_, '_>, p: &Panel) -> Res<()> {
    for (k, demos) in p.demos.iter().enumerate() {
        let c = task_color(k);
        for (i, demo) in demos.iter().enumerate() {
            let s = chart
                .draw_series(LineSeries::new(
                    demo.iter().step_by(demo_stride(demo.len())).copied(),
                    c.mix(0.35).stroke_width(1),
                ))
                .map_err(err)?;
            if i == 0 && k == 0 {
                s.label("demonstrations (thin)")
                    .legend(swatch(c.mix(0.35).stroke_width(1)));
            }
        }
    }
    Ok(())
}

/// A panel's per-task GMR means with their ± 2σ bands.
fn draw_panel_bands(
    chart: &mut PanelChart<'_, '_>,
    plan: &PlanResult,
    p: &Panel,
    stride: usize,
) -> Res<()> {
    let t = &plan.reference.t;
    for k in 0..p.means.len() {
        let c = task_color(k);
        let upper: Vec<(f64, f64)> = t
            .iter()
            .copied()
            .zip(band(p, k, 1.0))
            .step_by(stride)
            .collect();
        let lower: Vec<(f64, f64)> = t
            .iter()
            .copied()
            .zip(band(p, k, -1.0))
            .step_by(stride)
            .collect();
        let poly: Vec<(f64, f64)> = upper.into_iter().chain(lower.into_iter().rev()).collect();
        chart
            .draw_series(std::iter::once(Polygon::new(poly, c.mix(0.15).filled())))
            .map_err(err)?;
        chart
            .draw_series(LineSeries::new(
                t.iter()
                    .copied()
                    .zip(p.means[k].iter().copied())
                    .step_by(stride),
                c.stroke_width(2),
            ))
            .map_err(err)?
            .label(format!("{}: GMR mean ± 2σ", plan.reference.tasks[k].name))
            .legend(swatch(c.stroke_width(2)));
    }
    Ok(())
}

/// Demonstration polylines of every task for one value of a sample, on the plan's clock.
/// `value(task, demonstration, sample)`.
fn demo_lines(
    plan: &PlanResult,
    value: impl Fn(usize, usize, usize) -> f64 + Copy,
) -> Vec<Vec<Vec<(f64, f64)>>> {
    plan.reference
        .tasks
        .iter()
        .enumerate()
        .map(|(k, task)| {
            task.demos
                .iter()
                .enumerate()
                .map(|(m, demo)| {
                    (0..demo.len())
                        .map(|i| (task.start + demo.t[i], value(k, m, i)))
                        .collect()
                })
                .collect()
        })
        .collect()
}

fn cartesian(plan: &PlanResult) -> Res<String> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (1000, 900)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let (title, body) = root.split_vertically(40);
        title
            .titled(
                "Hand position: demonstrations, each task's GMR (mean ± 2σ) and the blended path",
                ("sans-serif", 19),
            )
            .map_err(err)?;
        let panels = body.split_evenly((3, 1));
        for (axis, area) in panels.iter().enumerate() {
            let demos = demo_lines(plan, |k, m, i| plan.reference.tasks[k].demos[m].x[i][axis]);
            let panel = Panel {
                y_desc: format!("{} [m]", ["x", "y", "z"][axis]),
                caption: None,
                demos,
                means: plan
                    .reference
                    .tasks
                    .iter()
                    .map(|t| t.x_mean.iter().map(|m| m[axis]).collect())
                    .collect(),
                sds: plan
                    .reference
                    .tasks
                    .iter()
                    .map(|t| t.x_cov.iter().map(|c| c[(axis, axis)].sqrt()).collect())
                    .collect(),
                lines: vec![
                    (
                        "blended reference",
                        BLEND,
                        4,
                        plan.reference.x.iter().map(|m| m[axis]).collect(),
                    ),
                    (
                        "achieved FK(q*)",
                        OPT,
                        1,
                        plan.optimized.x.iter().map(|m| m[axis]).collect(),
                    ),
                ],
                legend: axis == 0,
            };
            draw_panel(plan, area, &panel)?;
        }
        root.present().map_err(err)?;
    }
    Ok(svg)
}

fn task_pose(t: &taskseq_core::plan::TaskReference) -> &taskseq_core::plan::TaskPose {
    t.pose.as_ref().expect("pose tasks in a pose plan")
}

/// Pose plans: the hand orientation as the base-frame rotation vector `Log_{R0}(R)` relative to
/// the blended orientation at t = 0 (R = Exp(w) R0), per component: demonstrations, each task's GMR
/// mean ± 2σ (σ from the rotational block of its 6 x 6 covariance), the blend and FK(q*).
fn orientation(plan: &PlanResult) -> Res<String> {
    let (Some(pose), Some(achieved)) = (&plan.reference.pose, &plan.optimized.orientation) else {
        return Err("not a pose plan".into());
    };
    let r0 = pose.orientation[0];
    let rv = |q: &UnitQuaternion<f64>| so3::log_at(&r0, q);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (1000, 900)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let (title, body) = root.split_vertically(40);
        title
            .titled(
                "Hand orientation (rotation vector from the blended start): demonstrations, each task's GMR (mean ± 2σ), the blend and FK(q*)",
                ("sans-serif", 16),
            )
            .map_err(err)?;
        let panels = body.split_evenly((3, 1));
        for (axis, area) in panels.iter().enumerate() {
            let demos = demo_lines(plan, |k, m, i| {
                let q = plan.reference.tasks[k].demos[m].quat[i];
                rv(&UnitQuaternion::new_normalize(Quaternion::new(
                    q[3], q[0], q[1], q[2],
                )))[axis]
            });
            let panel = Panel {
                y_desc: format!("r{} [rad]", ["x", "y", "z"][axis]),
                caption: None,
                demos,
                means: plan
                    .reference
                    .tasks
                    .iter()
                    .map(|t| {
                        task_pose(t)
                            .orientation
                            .iter()
                            .map(|q| rv(q)[axis])
                            .collect()
                    })
                    .collect(),
                sds: plan
                    .reference
                    .tasks
                    .iter()
                    .map(|t| {
                        task_pose(t)
                            .covariance
                            .iter()
                            .map(|c| c[(3 + axis, 3 + axis)].sqrt())
                            .collect()
                    })
                    .collect(),
                lines: vec![
                    (
                        "blended reference",
                        BLEND,
                        4,
                        pose.orientation.iter().map(|q| rv(q)[axis]).collect(),
                    ),
                    (
                        "achieved FK(q*)",
                        OPT,
                        1,
                        achieved.iter().map(|q| rv(q)[axis]).collect(),
                    ),
                ],
                legend: axis == 0,
            };
            draw_panel(plan, area, &panel)?;
        }
        root.present().map_err(err)?;
    }
    Ok(svg)
}

fn activation(plan: &PlanResult) -> Res<String> {
    let stride = stride_of(plan.reference.t.len());
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (1000, 320)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let t_end = *plan.reference.t.last().unwrap_or(&1.0);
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
            .y_desc("π_k(t)")
            .x_label_formatter(&|v| tick(*v))
            .y_label_formatter(&|v| tick(*v))
            .draw()
            .map_err(err)?;
        for (k, task) in plan.reference.tasks.iter().enumerate() {
            let c = task_color(k);
            chart
                .draw_series(LineSeries::new(
                    plan.reference
                        .t
                        .iter()
                        .enumerate()
                        .step_by(stride)
                        .map(|(n, t)| (*t, plan.reference.activations[(n, k)])),
                    c.stroke_width(2),
                ))
                .map_err(err)?
                .label(task.name.clone())
                .legend(swatch(c.stroke_width(2)));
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
    let kinds = plan.chain.kinds();
    let mut svg = String::new();
    {
        let root =
            SVGBackend::with_string(&mut svg, (1100, (60 + 240 * rows) as u32)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let (title, body) = root.split_vertically(50);
        title
            .titled(
                "Joints: demonstrations and each task's GMR (mean ± 2σ), plain IK (grey), optimized plan (black)",
                ("sans-serif", 17),
            )
            .map_err(err)?;
        let panels = body.split_evenly((rows, cols));
        let names = plan.chain.joint_names();
        for (j, area) in panels.iter().enumerate().take(d) {
            let unit = match kinds[j] {
                JointKind::Prismatic => "m",
                JointKind::Revolute => "rad",
            };
            let demos = demo_lines(plan, |k, m, i| plan.reference.tasks[k].demos[m].q_row(i)[j]);
            let panel = Panel {
                y_desc: format!("q [{unit}]"),
                caption: Some(names[j].as_str()),
                demos,
                means: plan
                    .reference
                    .tasks
                    .iter()
                    .map(|t| t.q_mean.iter().map(|m| m[j]).collect())
                    .collect(),
                sds: plan
                    .reference
                    .tasks
                    .iter()
                    .map(|t| t.q_cov.iter().map(|c| c[(j, j)].sqrt()).collect())
                    .collect(),
                lines: vec![
                    (
                        "plain IK",
                        IK,
                        2,
                        (0..plan.n_steps())
                            .map(|n| plan.plain_ik.q[n * d + j])
                            .collect(),
                    ),
                    (
                        "optimized q*",
                        OPT,
                        2,
                        (0..plan.n_steps())
                            .map(|n| plan.optimized.q[n * d + j])
                            .collect(),
                    ),
                ],
                legend: j == 0,
            };
            draw_panel(plan, area, &panel)?;
        }
        root.present().map_err(err)?;
    }
    Ok(svg)
}

/// Per history index where every repetition has the same evaluation count: (evaluations, mean,
/// std) of the repetitions' finite costs; empty for a single repetition.
fn cost_mean_std(hist: &[Vec<f64>], evals: &[Vec<usize>]) -> Vec<(i64, f64, f64)> {
    if hist.len() <= 1 {
        return Vec::new();
    }
    let len = hist.iter().map(Vec::len).min().unwrap_or(0);
    (0..len)
        .filter(|&i| evals.iter().all(|e| e[i] == evals[0][i]))
        .map(|i| {
            let v: Vec<f64> = hist
                .iter()
                .map(|h| h[i])
                .filter(|c| c.is_finite())
                .collect();
            let m = v.iter().sum::<f64>() / v.len().max(1) as f64;
            let s =
                (v.iter().map(|c| (c - m) * (c - m)).sum::<f64>() / v.len().max(1) as f64).sqrt();
            (evals[0][i] as i64, m, s)
        })
        .collect()
}

type CostChart<'a, 'b> = ChartContext<
    'a,
    SVGBackend<'b>,
    Cartesian2d<plotters::coord::types::RangedCoordi64, plotters::coord::types::RangedCoordf64>,
>;

fn cost(plan: &PlanResult) -> Res<String> {
    let hist = &plan.optimizer.cost_history;
    let evals = &plan.optimizer.cost_history_evaluations;
    let x_max = evals
        .iter()
        .flat_map(|e| e.last().copied())
        .max()
        .unwrap_or(1)
        .max(1) as i64;
    let (lo, hi) = range(
        hist.iter()
            .flatten()
            .copied()
            .chain(std::iter::once(plan.plain_ik.cost)),
    );
    // Mean and std over repetitions at each history index where all share the evaluation count.
    let shared = cost_mean_std(hist, evals);
    let runs = if plan.optimizer.method == "lbfgs" {
        "start"
    } else {
        "repetition"
    };
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (900, 460)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(
                format!(
                    "Cost J against evaluations: {} ({} {runs}{}), best {} = {:.3} of plain IK",
                    plan.optimizer.method,
                    hist.len(),
                    if hist.len() == 1 { "" } else { "s" },
                    tick(plan.optimized.cost),
                    plan.optimized.cost / plan.plain_ik.cost
                ),
                ("sans-serif", 17),
            )
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(70)
            .build_cartesian_2d(0i64..x_max, lo..hi)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc(
                "cost evaluations (exploration rollouts; one L-BFGS evaluation = cost + gradient)",
            )
            .y_desc("J (variational KL + limit term)")
            .x_labels(x_max.clamp(2, 11) as usize)
            .y_label_formatter(&|v| tick(*v))
            .draw()
            .map_err(err)?;
        draw_cost_series(&mut chart, plan, x_max, &shared, runs)?;
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(err)?;
        root.present().map_err(err)?;
    }
    Ok(svg)
}

/// The cost figure's series: plain IK's cost, each repetition's (or start's) history, and the
/// mean ± std over repetitions.
fn draw_cost_series(
    chart: &mut CostChart<'_, '_>,
    plan: &PlanResult,
    x_max: i64,
    shared: &[(i64, f64, f64)],
    runs: &str,
) -> Res<()> {
    let hist = &plan.optimizer.cost_history;
    let evals = &plan.optimizer.cost_history_evaluations;
    chart
        .draw_series(DashedLineSeries::new(
            [(0, plan.plain_ik.cost), (x_max, plan.plain_ik.cost)],
            6,
            4,
            IK.stroke_width(2),
        ))
        .map_err(err)?
        .label("plain IK (Θ = 0)")
        .legend(swatch(IK.stroke_width(2)));
    for (r, (h, e)) in hist.iter().zip(evals).enumerate() {
        let c = task_color(r);
        let s = chart
            .draw_series(LineSeries::new(
                e.iter()
                    .zip(h)
                    .filter(|(_, c)| c.is_finite())
                    .map(|(e, c)| (*e as i64, *c)),
                c.mix(0.7).stroke_width(1),
            ))
            .map_err(err)?;
        if r == 0 {
            s.label(format!("each {runs}"))
                .legend(swatch(c.mix(0.7).stroke_width(1)));
        }
    }
    if !shared.is_empty() {
        for &(x, m, s) in shared {
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(x, m - s), (x, m + s)],
                    OPT.stroke_width(1),
                )))
                .map_err(err)?;
        }
        chart
            .draw_series(LineSeries::new(
                shared.iter().map(|&(x, m, _)| (x, m)),
                OPT.stroke_width(2),
            ))
            .map_err(err)?
            .label("mean ± std over repetitions")
            .legend(swatch(OPT.stroke_width(2)));
    }
    Ok(())
}

fn path3d(plan: &PlanResult) -> Res<String> {
    // plotters draws its Y axis upwards: plot (x, z, y) of the base frame so that z is up.
    let all = plan.reference.x.iter().map(|m| [m[0], m[1], m[2]]).chain(
        plan.reference
            .tasks
            .iter()
            .flat_map(|t| t.demos.iter().flat_map(|d| d.x.iter().copied())),
    );
    let pts: Vec<[f64; 3]> = all.collect();
    let r = |a: usize| range(pts.iter().map(|p| p[a]));
    let ((x0, x1), (y0, y1), (z0, z1)) = (r(0), r(1), r(2));
    let stride = stride_of(plan.reference.t.len());
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (900, 800)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(
                "Hand path in the base frame [m]: demonstrations (thin), blended reference, optimized plan",
                ("sans-serif", 17),
            )
            .margin(20)
            .build_cartesian_3d(x0..x1, z0..z1, y0..y1)
            .map_err(err)?;
        chart.with_projection(|mut p| {
            p.pitch = 0.35;
            p.yaw = 0.7;
            p.scale = 0.85;
            p.into_matrix()
        });
        chart
            .configure_axes()
            .x_formatter(&|v| tick(*v))
            .y_formatter(&|v| tick(*v))
            .z_formatter(&|v| tick(*v))
            .light_grid_style(BLACK.mix(0.08))
            .draw()
            .map_err(err)?;
        let font = ("sans-serif", 16).into_font();
        // With this projection x runs from the left corner to the front one, y from the front
        // corner to the right one, and the z ticks stand on the left edge.
        for (text, at) in [
            ("x [m]", (x0, z0, y1)),
            ("y [m]", (x1, z0, y0)),
            ("z [m] (up)", (x0, z1, y1)),
        ] {
            chart
                .draw_series(std::iter::once(Text::new(text, at, font.clone())))
                .map_err(err)?;
        }
        draw_paths3d(&mut chart, plan, stride)?;
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperLeft)
            .draw()
            .map_err(err)?;
        root.present().map_err(err)?;
    }
    Ok(svg)
}

type Path3dChart<'a, 'b> = ChartContext<
    'a,
    SVGBackend<'b>,
    plotters::coord::cartesian::Cartesian3d<
        plotters::coord::types::RangedCoordf64,
        plotters::coord::types::RangedCoordf64,
        plotters::coord::types::RangedCoordf64,
    >,
>;

/// The 3-D path figure's series: each task's demonstrations, the blended reference and FK(q*),
/// as (x, z, y) so that z is up.
fn draw_paths3d(chart: &mut Path3dChart<'_, '_>, plan: &PlanResult, stride: usize) -> Res<()> {
    let lift = |p: [f64; 3]| (p[0], p[2], p[1]);
    for (k, task) in plan.reference.tasks.iter().enumerate() {
        let c = task_color(k);
        for (m, demo) in task.demos.iter().enumerate() {
            let s = chart
                .draw_series(LineSeries::new(
                    demo.x
                        .iter()
                        .step_by(demo_stride(demo.len()))
                        .map(|p| lift(*p)),
                    c.mix(0.45).stroke_width(1),
                ))
                .map_err(err)?;
            if m == 0 {
                s.label(format!("{}: demonstrations", task.name))
                    .legend(swatch(c.stroke_width(2)));
            }
        }
    }
    chart
        .draw_series(LineSeries::new(
            plan.reference
                .x
                .iter()
                .step_by(stride)
                .map(|m| lift([m[0], m[1], m[2]])),
            BLEND.mix(0.8).stroke_width(4),
        ))
        .map_err(err)?
        .label("blended reference")
        .legend(swatch(BLEND.stroke_width(4)));
    chart
        .draw_series(LineSeries::new(
            plan.optimized
                .x
                .iter()
                .step_by(stride)
                .map(|m| lift([m[0], m[1], m[2]])),
            OPT.stroke_width(1),
        ))
        .map_err(err)?
        .label("optimized plan FK(q*)")
        .legend(swatch(OPT.stroke_width(1)));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::tick;

    #[test]
    fn ticks_have_no_trailing_zeros_and_large_values_are_short() {
        assert_eq!(tick(100000.0), "1e5");
        assert_eq!(tick(90452.8), "9.045e4");
        assert_eq!(tick(3.0), "3");
        assert_eq!(tick(0.25), "0.25");
        assert_eq!(tick(-1.5), "-1.5");
        assert_eq!(tick(0.0), "0");
        assert_eq!(tick(-2.776e-17), "0");
        assert_eq!(tick(1234.0), "1234");
        assert_eq!(tick(0.0001), "1e-4");
    }
}
