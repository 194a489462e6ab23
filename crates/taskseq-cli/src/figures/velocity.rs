//! `velocity.svg`: each joint's velocity along the plan and along plain IK, against the joint's
//! velocity limit, what lies beyond it shaded. The velocities are the differences the plan's
//! limits hold on and `summary.json` counts (`(q_n - q_{n-1}) / dt`, the first sample's the
//! second's), so a violation the summary reports is one the figure shows.

use super::*;

/// The velocity of joint `j` of a trajectory `q` (rows of `d`) on a uniform grid of step `dt`:
/// backward differences, the first sample taking the second's.
fn velocity_of(q: &[f64], d: usize, j: usize, dt: f64) -> Vec<f64> {
    let n = q.len() / d;
    (0..n)
        .map(|i| {
            if n < 2 {
                return 0.0;
            }
            let b = i.max(1);
            (q[b * d + j] - q[(b - 1) * d + j]) / dt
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
    fn velocities_are_the_backward_differences_the_limits_hold_on() {
        let q: Vec<f64> = (0..6).flat_map(|i| [i as f64, (i * i) as f64]).collect();
        assert_eq!(velocity_of(&q, 2, 0, 0.5), vec![2.0; 6]);
        // i² - (i - 1)² = 2i - 1; the first sample takes the second's.
        assert_eq!(
            velocity_of(&q, 2, 1, 1.0),
            vec![1.0, 1.0, 3.0, 5.0, 7.0, 9.0]
        );
    }
}
