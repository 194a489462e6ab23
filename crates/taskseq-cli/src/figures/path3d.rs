//! `path3d.svg`: the hand path in the base frame, z up: demonstrations, the blended reference
//! and FK(q*), with the frames of task-parameterized tasks and the via-points (`marks`).

use super::*;

pub(super) fn path3d(plan: &PlanResult) -> Res<String> {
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
                "Hand path in the base frame [m]: demonstrations (thin), blended reference, optimized plan; frames and via-points",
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
        super::marks::draw_3d_marks(&mut chart, plan)?;
        super::legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
        root.present().map_err(err)?;
    }
    Ok(svg)
}

pub(super) type Path3dChart<'a, 'b> = ChartContext<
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
