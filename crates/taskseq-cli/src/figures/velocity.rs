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
    let t = &plan.reference.t;
    let dt = if t.len() > 1 { t[1] - t[0] } else { 1.0 };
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
    let captions = &captions;
    per_joint(
        plan,
        "Joint velocities: plain IK (grey) and the optimized plan (black) against the velocity limits (beyond: shaded)",
        200,
        |j, unit| {
            let v = plan.limits.velocity[j];
            Panel {
                y_desc: format!("q̇ [{unit}/s]"),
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
            }
        },
    )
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
