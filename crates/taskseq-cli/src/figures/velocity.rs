//! `velocity.svg`: each joint's velocity along the plan and along plain IK (central differences
//! on the plan's grid, one-sided at the ends), against the joint's velocity limit, what lies
//! beyond it shaded.

use super::*;

/// The velocity of joint `j` of a trajectory `q` (rows of `d`) on a uniform grid of step `dt`.
fn velocity_of(q: &[f64], d: usize, j: usize, dt: f64) -> Vec<f64> {
    let n = q.len() / d;
    (0..n)
        .map(|i| {
            if n < 2 {
                return 0.0;
            }
            let (a, b) = (i.saturating_sub(1), (i + 1).min(n - 1));
            (q[b * d + j] - q[a * d + j]) / ((b - a) as f64 * dt)
        })
        .collect()
}

pub(super) fn velocity(plan: &PlanResult) -> Res<String> {
    let d = plan.dof();
    let cols = if d > 4 { 2 } else { 1 };
    let rows = d.div_ceil(cols);
    let kinds = plan.chain.kinds();
    let t = &plan.reference.t;
    let dt = if t.len() > 1 { t[1] - t[0] } else { 1.0 };
    let mut svg = String::new();
    {
        let root =
            SVGBackend::with_string(&mut svg, (1100, (60 + 200 * rows) as u32)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let (title, body) = root.split_vertically(50);
        title
            .titled(
                "Joint velocities: plain IK (grey) and the optimized plan (black) against the velocity limits (beyond: shaded)",
                ("sans-serif", 17),
            )
            .map_err(err)?;
        let panels = body.split_evenly((rows, cols));
        // The limit in each caption: a limit far off the velocities is left off the axis.
        let captions: Vec<String> = plan
            .chain
            .joint_names()
            .iter()
            .zip(&plan.limits.velocity)
            .map(|(name, v)| {
                if v.is_finite() {
                    format!("{name} (limit ±{})", tick(*v))
                } else {
                    format!("{name} (no velocity limit)")
                }
            })
            .collect();
        for (j, area) in panels.iter().enumerate().take(d) {
            let unit = match kinds[j] {
                JointKind::Prismatic => "m/s",
                JointKind::Revolute => "rad/s",
            };
            let v = plan.limits.velocity[j];
            let panel = Panel {
                y_desc: format!("q̇ [{unit}]"),
                caption: Some(captions[j].as_str()),
                demos: Vec::new(),
                means: Vec::new(),
                sds: Vec::new(),
                lines: vec![
                    ("plain IK", IK, 2, velocity_of(&plan.plain_ik.q, d, j, dt)),
                    (
                        "optimized q*",
                        OPT,
                        2,
                        velocity_of(&plan.optimized.q, d, j, dt),
                    ),
                ],
                limits: Some((-v, v)),
                marks: None,
                legend: j == 0,
            };
            draw_panel(plan, area, &panel)?;
        }
        root.present().map_err(err)?;
    }
    Ok(svg)
}

#[cfg(test)]
mod tests {
    use super::velocity_of;

    #[test]
    fn central_differences_of_a_parabola_are_exact_inside() {
        let q: Vec<f64> = (0..6).flat_map(|i| [i as f64, (i * i) as f64]).collect();
        assert_eq!(velocity_of(&q, 2, 0, 0.5), vec![2.0; 6]);
        let v = velocity_of(&q, 2, 1, 1.0);
        assert_eq!(&v[1..5], &[2.0, 4.0, 6.0, 8.0]);
        assert_eq!((v[0], v[5]), (1.0, 9.0));
    }
}
