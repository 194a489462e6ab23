//! `cost.svg`: the cost J against evaluations, per repetition (or L-BFGS start), with plain IK's
//! cost and the mean ± std over repetitions.

use super::*;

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

pub(super) fn cost(plan: &PlanResult) -> Res<String> {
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
        super::legend(&mut chart, SeriesLabelPosition::UpperRight)?;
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
