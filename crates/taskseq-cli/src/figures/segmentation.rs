//! `segmentation.svg` of `taskseq sequence learn`: each demonstration's hand position (x, y, z
//! against its time), drawn in the color of the task the model gave each sample, with its
//! switch times as dashed lines.

use plotters::prelude::*;
use taskseq_core::plan::sequence::LearnedSequence;

use super::{Res, demo_stride, err, range, swatch, task_color, tick};

/// Panels drawn at most (the rest are in segmentation.json).
const MAX_PANELS: usize = 12;

/// The figure, one panel per demonstration (the first [`MAX_PANELS`]).
pub fn segmentation(learned: &LearnedSequence) -> Res<String> {
    let n = learned.demos.len().min(MAX_PANELS);
    let mut svg = String::new();
    {
        let root =
            SVGBackend::with_string(&mut svg, (900, 60 + 180 * n as u32)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let (title, body) = root.split_vertically(40);
        let more = learned.demos.len() - n;
        let caption = if more > 0 {
            format!(
                "the learned segmentation (first {n} demonstrations; {more} more in segmentation.json)"
            )
        } else {
            "the learned segmentation: hand x, y, z colored by task, switch times dashed".to_owned()
        };
        title
            .draw(&Text::new(caption, (20, 12), ("sans-serif", 17)))
            .map_err(err)?;
        for (i, area) in body.split_evenly((n, 1)).iter().enumerate() {
            panel(learned, i, area, i == 0)?;
        }
        root.present().map_err(err)?;
    }
    Ok(svg)
}

/// One demonstration's panel.
fn panel(
    learned: &LearnedSequence,
    i: usize,
    area: &DrawingArea<SVGBackend<'_>, plotters::coord::Shift>,
    legend: bool,
) -> Res<()> {
    let demo = &learned.demos[i];
    let labels = &learned.labels[i];
    let (t0, t1) = (0.0, demo.t[demo.len() - 1].max(1e-9));
    let (y0, y1) = range(demo.x.iter().flatten().copied());
    let file = &learned.segmentation.demos[i].file;
    let mut chart = ChartBuilder::on(area)
        .caption(file.as_str(), ("sans-serif", 13))
        .margin(8)
        .x_label_area_size(36)
        .y_label_area_size(56)
        .build_cartesian_2d(t0..t1, y0..y1)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("t (s)")
        .y_desc("hand (m)")
        .x_label_formatter(&|v| tick(*v))
        .y_label_formatter(&|v| tick(*v))
        .light_line_style(WHITE)
        .draw()
        .map_err(err)?;
    let stride = demo_stride(demo.len());
    let mut from = 0;
    while from < demo.len() {
        let task = labels[from];
        let mut to = from;
        while to + 1 < demo.len() && labels[to + 1] == task {
            to += 1;
        }
        // Each run of one task, joined to the next run's first sample.
        let end = (to + 1).min(demo.len() - 1);
        for axis in 0..3 {
            let points = (from..=end)
                .filter(|&n| (n - from) % stride == 0 || n == end)
                .map(|n| (demo.t[n], demo.x[n][axis]));
            let style = task_color(task).stroke_width(if axis == 0 { 2 } else { 1 });
            let series = chart
                .draw_series(LineSeries::new(points, style))
                .map_err(err)?;
            if legend && axis == 0 && !drawn_before(labels, from, task) {
                series
                    .label(learned.names()[task].as_str())
                    .legend(swatch(task_color(task).stroke_width(2)));
            }
        }
        from = to + 1;
    }
    for &s in &learned.segmentation.demos[i].switch_times {
        let dashes = (0..20).map(|m| {
            let a = y0 + (y1 - y0) * m as f64 / 20.0;
            let b = a + (y1 - y0) / 40.0;
            PathElement::new(vec![(s, a), (s, b)], BLACK.stroke_width(1))
        });
        chart.draw_series(dashes).map_err(err)?;
    }
    if legend {
        super::legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    }
    Ok(())
}

/// Whether `task` has a run before sample `from` (its legend entry is drawn once).
fn drawn_before(labels: &[usize], from: usize, task: usize) -> bool {
    labels[..from].contains(&task)
}
