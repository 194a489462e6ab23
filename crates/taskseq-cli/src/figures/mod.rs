//! The SVG figures of a plan, drawn with plotters' SVG backend, laid out like the paper's:
//!
//! - `cartesian.svg` (Fig. 5, top): per task its demonstrations (thin), its GMR mean and a ±2σ
//!   band, and the blended path the IK tracks, for x, y and z over time;
//! - `activation.svg` (Fig. 5, bottom): the activations pi_k(t);
//! - `joints.svg` (Fig. 6): per joint the demonstrations' trajectories behind each task's GMR mean
//!   and ±2σ band, plain IK and the optimized plan, what lies beyond its position limits shaded;
//! - `cost.svg` (Fig. 7): the noise-free cost against cost evaluations for the method that ran,
//!   one line per repetition (or start), the mean ± std where repetitions share an evaluation
//!   count, and the plain-IK cost for reference;
//! - `path3d.svg`: the hand path in 3-D with the demonstrations;
//! - `velocity.svg`: each joint's velocity, plain IK and the plan, against its velocity limits;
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

mod cost;
mod marks;
mod path3d;
pub mod segmentation;
pub mod sweep;
mod velocity;

use cost::cost;
use path3d::path3d;
use velocity::velocity;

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

/// A chart's legend of its labelled series: framed, on a mostly opaque white box, at `position`.
fn legend<'a, DB: DrawingBackend + 'a, CT: plotters::coord::CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    position: SeriesLabelPosition,
) -> Res<()> {
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(position)
        .draw()
        .map_err(err)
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
        ("velocity.svg", velocity(plan)?),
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
    /// The values' limits `(lower, upper)`: what lies beyond them is shaded.
    limits: Option<(f64, f64)>,
    /// The Cartesian axis whose frames and via-points are marked, and the marks (cartesian.svg).
    marks: Option<(usize, &'a marks::Marks)>,
    legend: bool,
}

/// Shading of what lies beyond a panel's limits.
const BEYOND: RGBColor = RGBColor(110, 80, 50);

/// A panel's value range, widened to show a limit within half the range's span of it (a limit
/// far away is left off the axis rather than squash the data).
fn limits_in_range((lo, hi): (f64, f64), limits: Option<(f64, f64)>) -> (f64, f64) {
    let Some((lower, upper)) = limits else {
        return (lo, hi);
    };
    let span = hi - lo;
    let pad = 0.08 * span;
    let lo = if lower.is_finite() && lower < lo && lower > lo - 0.5 * span {
        lower - pad
    } else {
        lo
    };
    let hi = if upper.is_finite() && upper > hi && upper < hi + 0.5 * span {
        upper + pad
    } else {
        hi
    };
    (lo, hi)
}

/// The part of a panel beyond its limits, shaded, with the limit as a line; `legend` labels it.
fn draw_beyond(
    chart: &mut PanelChart<'_, '_>,
    (t_end, lo, hi): (f64, f64, f64),
    (lower, upper): (f64, f64),
    legend: bool,
) -> Res<()> {
    let mut labelled = !legend;
    for (from, to, at) in [(upper, hi, upper), (lo, lower, lower)] {
        if !(at.is_finite() && from < to && at >= lo && at <= hi) {
            continue;
        }
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(0.0, from), (t_end, to)],
                BEYOND.mix(0.12).filled(),
            )))
            .map_err(err)?;
        let line = chart
            .draw_series(LineSeries::new(
                [(0.0, at), (t_end, at)],
                BEYOND.mix(0.7).stroke_width(1),
            ))
            .map_err(err)?;
        if !labelled {
            line.label("limit (beyond: shaded)")
                .legend(swatch(BEYOND.mix(0.7).stroke_width(2)));
            labelled = true;
        }
    }
    Ok(())
}

/// Task k's GMR mean shifted by `sign` two standard deviations, per grid point.
fn band<'p>(p: &'p Panel<'_>, k: usize, sign: f64) -> impl Iterator<Item = f64> + 'p {
    p.means[k]
        .iter()
        .zip(&p.sds[k])
        .map(move |(m, s)| m + sign * 2.0 * s)
}

pub(super) type PanelChart<'a, 'b> = ChartContext<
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
    let (lo, hi) = limits_in_range(range(values), p.limits);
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
    if let Some(limits) = p.limits {
        draw_beyond(&mut chart, (t_end, lo, hi), limits, p.legend)?;
    }
    draw_panel_demos(&mut chart, p)?;
    draw_panel_bands(&mut chart, plan, p, stride)?;
    if let Some(m) = p.marks {
        marks::draw_axis_marks(&mut chart, plan, m, p.legend)?;
    }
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
        legend(&mut chart, SeriesLabelPosition::UpperRight)?;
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
    let marks = marks::marks(plan);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (1000, 900)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let (title, body) = root.split_vertically(40);
        title
            .titled(
                "Hand position: demonstrations, each task's GMR (mean ± 2σ) and the blended path; frames and via-points marked",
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
                limits: None,
                marks: Some((axis, &marks)),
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
                limits: None,
                marks: None,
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

/// A figure of one panel per joint (two columns past four joints) under `title`, each panel
/// `row_height` pixels high and built by `panel(j, unit)` (`unit` "m" or "rad").
fn per_joint<'a>(
    plan: &'a PlanResult,
    title: &str,
    row_height: usize,
    panel: impl Fn(usize, &'static str) -> Panel<'a>,
) -> Res<String> {
    let d = plan.dof();
    let cols = if d > 4 { 2 } else { 1 };
    let rows = d.div_ceil(cols);
    let kinds = plan.chain.kinds();
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (1100, (60 + row_height * rows) as u32))
            .into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let (top, body) = root.split_vertically(50);
        top.titled(title, ("sans-serif", 17)).map_err(err)?;
        let panels = body.split_evenly((rows, cols));
        for (j, area) in panels.iter().enumerate().take(d) {
            let unit = match kinds[j] {
                JointKind::Prismatic => "m",
                JointKind::Revolute => "rad",
            };
            draw_panel(plan, area, &panel(j, unit))?;
        }
        root.present().map_err(err)?;
    }
    Ok(svg)
}

fn joints(plan: &PlanResult) -> Res<String> {
    let d = plan.dof();
    let names = plan.chain.joint_names();
    let grid =
        |q: &[f64], j: usize| -> Vec<f64> { (0..plan.n_steps()).map(|n| q[n * d + j]).collect() };
    per_joint(
        plan,
        "Joints: demonstrations and each task's GMR (mean ± 2σ), plain IK (grey), optimized plan (black); beyond the position limits shaded",
        240,
        |j, unit| Panel {
            y_desc: format!("q [{unit}]"),
            caption: Some(names[j].as_str()),
            demos: demo_lines(plan, |k, m, i| plan.reference.tasks[k].demos[m].q_row(i)[j]),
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
                ("plain IK", IK, 2, grid(&plan.plain_ik.q, j)),
                ("optimized q*", OPT, 2, grid(&plan.optimized.q, j)),
            ],
            limits: Some((plan.limits.lower[j], plan.limits.upper[j])),
            marks: None,
            legend: j == 0,
        },
    )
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
