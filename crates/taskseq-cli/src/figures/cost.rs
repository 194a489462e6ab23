//! `cost.svg`: the cost J against evaluations, per repetition (or L-BFGS start), with plain IK's
//! cost, the mean ± std over repetitions, and the chosen run drawn over the others with its best
//! point marked. When the costs span more than a factor of 20 (random starts far off, say) the J
//! axis is logarithmic, so that the descent near the end can be seen.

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

type CostChart<'a, 'b, Y> =
    ChartContext<'a, SVGBackend<'b>, Cartesian2d<plotters::coord::types::RangedCoordi64, Y>>;

pub(super) fn cost(plan: &PlanResult) -> Res<String> {
    let hist = &plan.optimizer.cost_history;
    let evals = &plan.optimizer.cost_history_evaluations;
    let x_max = evals
        .iter()
        .flat_map(|e| e.last().copied())
        .max()
        .unwrap_or(1)
        .max(1) as i64;
    let all = || {
        hist.iter()
            .flatten()
            .copied()
            .chain(std::iter::once(plan.plain_ik.cost))
            .filter(|c| c.is_finite())
    };
    let (min, max) = all().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), c| {
        (a.min(c), b.max(c))
    });
    let log = min > 0.0 && max / min >= 20.0;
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
        let mut builder = ChartBuilder::on(&root);
        builder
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
            .y_label_area_size(70);
        let figure = Figure {
            plan,
            x_max,
            shared: &shared,
            runs,
            log,
        };
        if log {
            let (lo, hi) = (min / 1.3, max * 1.3);
            let y = (lo..hi).log_scale().with_key_points(log_ticks(lo, hi));
            let mut chart = builder.build_cartesian_2d(0i64..x_max, y).map_err(err)?;
            figure.draw(&mut chart)?;
        } else {
            let (lo, hi) = range(all());
            let mut chart = builder
                .build_cartesian_2d(0i64..x_max, lo..hi)
                .map_err(err)?;
            figure.draw(&mut chart)?;
        }
        root.present().map_err(err)?;
    }
    Ok(svg)
}

/// The ticks of a log axis over `[lo, hi]`: 1, 2 and 5 times the powers of ten.
fn log_ticks(lo: f64, hi: f64) -> Vec<f64> {
    let (a, b) = (lo.log10().floor() as i32, hi.log10().ceil() as i32);
    (a..=b)
        .flat_map(|k| [1.0, 2.0, 5.0].map(|m| m * 10f64.powi(k)))
        .filter(|v| (lo..=hi).contains(v))
        .collect()
}

/// What the cost figure draws, on either J axis.
struct Figure<'p> {
    plan: &'p PlanResult,
    x_max: i64,
    shared: &'p [(i64, f64, f64)],
    runs: &'static str,
    log: bool,
}

impl Figure<'_> {
    /// The mesh, the series and the legend.
    fn draw<'a, Y: Ranged<ValueType = f64> + plotters::coord::ranged1d::ValueFormatter<f64>>(
        &self,
        chart: &mut CostChart<'a, 'a, Y>,
    ) -> Res<()> {
        chart
            .configure_mesh()
            .x_desc(
                "cost evaluations (exploration rollouts; one L-BFGS evaluation = cost + gradient)",
            )
            .y_desc(if self.log {
                "J (variational KL + limit term; log scale)"
            } else {
                "J (variational KL + limit term)"
            })
            .x_labels(self.x_max.clamp(2, 11) as usize)
            .light_line_style(WHITE.mix(0.0))
            .y_label_formatter(&|v| tick(*v))
            .draw()
            .map_err(err)?;
        self.series(chart)?;
        self.chosen(chart)?;
        super::legend(chart, SeriesLabelPosition::UpperRight)
    }

    /// Plain IK's cost, each repetition's (or start's) history, and the mean ± std over
    /// repetitions.
    fn series<Y: Ranged<ValueType = f64>>(&self, chart: &mut CostChart<'_, '_, Y>) -> Res<()> {
        let plan = self.plan;
        let hist = &plan.optimizer.cost_history;
        let evals = &plan.optimizer.cost_history_evaluations;
        let ik = plan.plain_ik.cost;
        chart
            .draw_series(DashedLineSeries::new(
                [(0, ik), (self.x_max, ik)],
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
                s.label(format!("each {}", self.runs))
                    .legend(swatch(c.mix(0.7).stroke_width(1)));
            }
        }
        if self.shared.is_empty() {
            return Ok(());
        }
        let mean = RGBColor(90, 90, 90);
        for &(x, m, s) in self.shared {
            // On the log axis a bar reaching below 0 stops at a tenth of the mean.
            let low = if self.log {
                (m - s).max(m / 10.0)
            } else {
                m - s
            };
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(x, low), (x, m + s)],
                    mean.stroke_width(1),
                )))
                .map_err(err)?;
        }
        chart
            .draw_series(LineSeries::new(
                self.shared.iter().map(|&(x, m, _)| (x, m)),
                mean.stroke_width(2),
            ))
            .map_err(err)?
            .label(format!("mean ± std over {}s", self.runs))
            .legend(swatch(mean.stroke_width(2)));
        Ok(())
    }

    /// The run the plan comes from, in black over the others, and its best point.
    fn chosen<Y: Ranged<ValueType = f64>>(&self, chart: &mut CostChart<'_, '_, Y>) -> Res<()> {
        let o = &self.plan.optimizer;
        let (Some(h), Some(e)) = (
            o.cost_history.get(o.best_repetition),
            o.cost_history_evaluations.get(o.best_repetition),
        ) else {
            return Ok(());
        };
        chart
            .draw_series(LineSeries::new(
                e.iter()
                    .zip(h)
                    .filter(|(_, c)| c.is_finite())
                    .map(|(e, c)| (*e as i64, *c)),
                OPT.stroke_width(2),
            ))
            .map_err(err)?
            .label(format!("chosen: {} {}", self.runs, o.best_repetition))
            .legend(swatch(OPT.stroke_width(2)));
        if let (Some(&x), Some(&c)) = (e.get(o.best_update), h.get(o.best_update))
            && c.is_finite()
        {
            chart
                .draw_series(std::iter::once(Circle::new((x as i64, c), 5, OPT.filled())))
                .map_err(err)?
                .label(format!("best: J = {} at update {}", tick(c), o.best_update))
                .legend(|(x, y)| Circle::new((x + 9, y), 4, OPT.filled()));
        }
        Ok(())
    }
}
