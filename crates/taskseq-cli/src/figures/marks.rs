//! What the Cartesian figures mark beside the paths: the frames of task-parameterized tasks
//! where the plan puts them and where each demonstration had them, and the via-points with
//! their tolerance (±2 standard deviations).

use nalgebra::{Matrix3, Vector3};

use super::*;

/// A frame of a task learned in frames (not the base).
pub(super) struct FrameMark {
    /// The task's index.
    pub(super) task: usize,
    /// The frame's name.
    pub(super) name: String,
    /// Its pose at plan time (`tasks[].frames_at_plan`): origin and axes (columns).
    pub(super) plan: Option<(Vector3<f64>, Matrix3<f64>)>,
    /// Its origin in each demonstration, at the demonstration's first sample.
    pub(super) demos: Vec<Vector3<f64>>,
}

/// A via-point.
pub(super) struct ViaMark {
    /// The task's index.
    pub(super) task: usize,
    /// Its plan time (s).
    pub(super) t: f64,
    /// Its position.
    pub(super) position: [f64; 3],
    /// Its position standard deviation (m).
    pub(super) std: f64,
}

/// The colours of the frames, by their order in the figure (apart from the tasks').
const FRAME_COLORS: [RGBColor; 4] = [
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

fn frame_color(i: usize) -> RGBColor {
    FRAME_COLORS[i % FRAME_COLORS.len()]
}

/// What a plan's Cartesian figures mark.
pub(super) struct Marks {
    frames: Vec<FrameMark>,
    vias: Vec<ViaMark>,
}

/// The frames of every task-parameterized task and every via-point of `plan`.
pub(super) fn marks(plan: &PlanResult) -> Marks {
    let schedule: serde_json::Value = serde_json::from_str(&plan.schedule_json).unwrap_or_default();
    let mut frames = Vec::new();
    for (k, task) in plan.reference.tasks.iter().enumerate() {
        let Some(first) = task.demos.first() else {
            continue;
        };
        for (f, track) in first.frames.iter().enumerate() {
            if track.name == taskseq_core::demos::file::BASE_FRAME {
                continue;
            }
            let at_plan = &schedule["tasks"][k]["frames_at_plan"][&track.name];
            let plan_pose = at_plan["position"].as_array().map(|p| {
                let v = |i: usize| p.get(i).and_then(serde_json::Value::as_f64).unwrap_or(0.0);
                let q = at_plan["orientation"]
                    .as_array()
                    .map_or([0.0, 0.0, 0.0, 1.0], |q| {
                        let c =
                            |i: usize| q.get(i).and_then(serde_json::Value::as_f64).unwrap_or(0.0);
                        [c(0), c(1), c(2), c(3)]
                    });
                let rotation =
                    taskseq_core::math::frame::FramePose::from_xyzw([v(0), v(1), v(2)], q)
                        .map_or_else(|_| Matrix3::identity(), |p| p.rotation);
                (Vector3::new(v(0), v(1), v(2)), rotation)
            });
            frames.push(FrameMark {
                task: k,
                name: track.name.clone(),
                plan: plan_pose,
                demos: task
                    .demos
                    .iter()
                    .filter_map(|d| d.frames.get(f)?.poses.first().map(|p| p.position))
                    .collect(),
            });
        }
    }
    let names: Vec<&str> = plan
        .reference
        .tasks
        .iter()
        .map(|t| t.name.as_str())
        .collect();
    let vias = plan
        .via
        .iter()
        .map(|v| ViaMark {
            task: names.iter().position(|n| *n == v.task).unwrap_or(0),
            t: v.t,
            position: v.position,
            std: v.std_m,
        })
        .collect();
    Marks { frames, vias }
}

/// The marks on one axis panel of `cartesian.svg`: each frame's plan-time coordinate as a dashed
/// line over the task's span and the demonstrations' as hollow circles at the task's start;
/// each via-point as a diamond with its ±2σ bar. `legend` labels them once.
pub(super) fn draw_axis_marks(
    chart: &mut PanelChart<'_, '_>,
    plan: &PlanResult,
    (axis, Marks { frames, vias }): (usize, &Marks),
    legend: bool,
) -> Res<()> {
    let t_end = *plan.reference.t.last().unwrap_or(&1.0);
    for (i, f) in frames.iter().enumerate() {
        let task = &plan.reference.tasks[f.task];
        let c = frame_color(i);
        let (from, to) = (task.start, (task.start + task.duration).min(t_end));
        if let Some((origin, _)) = f.plan {
            let s = chart
                .draw_series(DashedLineSeries::new(
                    [(from, origin[axis]), (to, origin[axis])],
                    8,
                    4,
                    c.stroke_width(2),
                ))
                .map_err(err)?;
            if legend {
                s.label(format!("{}: frame {} at plan time", task.name, f.name))
                    .legend(swatch(c.stroke_width(2)));
            }
        }
        let s = chart
            .draw_series(
                f.demos
                    .iter()
                    .map(|p| Circle::new((from, p[axis]), 4, c.stroke_width(1))),
            )
            .map_err(err)?;
        if legend {
            s.label(format!("frame {} in the demonstrations", f.name))
                .legend(move |(x, y)| Circle::new((x + 9, y), 4, c.stroke_width(1)));
        }
    }
    for (i, v) in vias.iter().enumerate() {
        let c = task_color(v.task);
        let (y, e) = (v.position[axis], 2.0 * v.std);
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(v.t, y - e), (v.t, y + e)],
                c.stroke_width(2),
            )))
            .map_err(err)?;
        let s = chart
            .draw_series(std::iter::once(TriangleMarker::new(
                (v.t, y),
                7,
                c.filled(),
            )))
            .map_err(err)?;
        if legend && i == 0 {
            s.label("via-points (±2σ)")
                .legend(move |(x, y)| TriangleMarker::new((x + 9, y), 6, c.filled()));
        }
    }
    Ok(())
}

/// The marks of `path3d.svg`: each frame at plan time as its three axes (x red, y green, z blue,
/// 4 cm) and named, the demonstrations' frame origins as crosses, the via-points as triangles.
pub(super) fn draw_3d_marks(
    chart: &mut super::path3d::Path3dChart<'_, '_>,
    plan: &PlanResult,
) -> Res<()> {
    let lift = |p: Vector3<f64>| (p[0], p[2], p[1]);
    let Marks { frames, vias } = marks(plan);
    let axes = [
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
        RGBColor(31, 119, 180),
    ];
    let font = ("sans-serif", 13).into_font();
    for (i, f) in frames.iter().enumerate() {
        let c = frame_color(i);
        if let Some((origin, rotation)) = f.plan {
            for (a, color) in axes.iter().enumerate() {
                let tip = origin + rotation.column(a) * 0.04;
                chart
                    .draw_series(std::iter::once(PathElement::new(
                        vec![lift(origin), lift(tip)],
                        color.stroke_width(3),
                    )))
                    .map_err(err)?;
            }
            chart
                .draw_series(std::iter::once(Text::new(
                    format!("{} (plan)", f.name),
                    lift(origin),
                    font.clone(),
                )))
                .map_err(err)?;
        }
        let s = chart
            .draw_series(
                f.demos
                    .iter()
                    .map(|p| Cross::new(lift(*p), 4, c.stroke_width(1))),
            )
            .map_err(err)?;
        s.label(format!(
            "frame {} in the demonstrations (×); at plan time its axes x, y, z",
            f.name
        ))
        .legend(move |(x, y)| Cross::new((x + 9, y), 4, c.stroke_width(2)));
    }
    for (i, v) in vias.iter().enumerate() {
        let c = task_color(v.task);
        let p = Vector3::from(v.position);
        let s = chart
            .draw_series(std::iter::once(TriangleMarker::new(lift(p), 7, c.filled())))
            .map_err(err)?;
        if i == 0 {
            s.label("via-points")
                .legend(move |(x, y)| TriangleMarker::new((x + 9, y), 6, c.filled()));
        }
    }
    Ok(())
}
