//! Activation schedules pi_k(t) (docs/METHOD.md 1, 3.1): per-task keyframes, interpolated and
//! renormalized so the tasks' activations sum to 1 at every time.

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// How activation values are interpolated between keyframes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Interpolation {
    /// `v0 + (v1 - v0) (3u^2 - 2u^3)`: continuous with zero slope at every keyframe.
    #[default]
    Smoothstep,
    /// Piecewise linear.
    Linear,
}

/// Keyframes `(t, value)` of one task's activation.
#[derive(Debug, Clone, PartialEq)]
pub struct Keyframes {
    /// Task name, used in error messages.
    pub task: String,
    /// `(time, value)` pairs, strictly increasing in time, values finite and >= 0.
    pub points: Vec<(f64, f64)>,
}

impl Keyframes {
    /// Validates the keyframes; `field` is the dotted schedule path used in errors.
    pub fn validate(&self, field: &str) -> Result<()> {
        if self.points.is_empty() {
            return Err(Error::config(
                field,
                "needs at least one keyframe [t, value]",
            ));
        }
        for (i, &(t, v)) in self.points.iter().enumerate() {
            if !t.is_finite() || !v.is_finite() {
                return Err(Error::config(
                    format!("{field}[{i}]"),
                    format!("[{t}, {v}] is not finite"),
                ));
            }
            if v < 0.0 {
                return Err(Error::config(
                    format!("{field}[{i}]"),
                    format!("activation value {v} is negative; activations must be >= 0"),
                ));
            }
            if i > 0 && t <= self.points[i - 1].0 {
                return Err(Error::config(
                    format!("{field}[{i}]"),
                    format!(
                        "keyframe time {t} does not increase (previous is {})",
                        self.points[i - 1].0
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The un-normalized activation at time `t` (held constant outside the keyframes).
    pub fn value(&self, t: f64, interpolation: Interpolation) -> f64 {
        let p = &self.points;
        if t <= p[0].0 {
            return p[0].1;
        }
        let last = p[p.len() - 1];
        if t >= last.0 {
            return last.1;
        }
        let i = p.partition_point(|k| k.0 <= t);
        let (t0, v0) = p[i - 1];
        let (t1, v1) = p[i];
        let u = (t - t0) / (t1 - t0);
        let s = match interpolation {
            Interpolation::Linear => u,
            Interpolation::Smoothstep => u * u * (3.0 - 2.0 * u),
        };
        v0 + (v1 - v0) * s
    }
}

/// Activations of K tasks evaluated on a grid and renormalized to sum to 1 at every point
/// (docs/METHOD.md 1). Returns an N x K matrix. A grid point where every task is 0 is an error.
pub fn activations(
    keyframes: &[Keyframes],
    interpolation: Interpolation,
    times: &[f64],
) -> Result<DMatrix<f64>> {
    if keyframes.is_empty() {
        return Err(Error::config(
            "activation.keyframes",
            "no task has keyframes",
        ));
    }
    for kf in keyframes {
        kf.validate(&format!("activation.keyframes.{}", kf.task))?;
    }
    let k = keyframes.len();
    let mut out = DMatrix::zeros(times.len(), k);
    for (n, &t) in times.iter().enumerate() {
        let mut sum = 0.0;
        for (j, kf) in keyframes.iter().enumerate() {
            let v = kf.value(t, interpolation);
            out[(n, j)] = v;
            sum += v;
        }
        if !(sum > 0.0) {
            return Err(Error::config(
                "activation.keyframes",
                format!(
                    "every task's activation is 0 at t = {t} s (grid step {n}); at least one task must be active at every time"
                ),
            ));
        }
        for j in 0..k {
            out[(n, j)] /= sum;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn activations_renormalize_and_reject_all_zero_points() {
        let kf = vec![
            Keyframes {
                task: "a".into(),
                points: vec![(0.0, 1.0), (1.0, 0.0)],
            },
            Keyframes {
                task: "b".into(),
                points: vec![(0.0, 0.0), (1.0, 3.0)],
            },
        ];
        let a = activations(&kf, Interpolation::Smoothstep, &[0.0, 0.5, 1.0]).unwrap();
        for n in 0..3 {
            assert!((a.row(n).sum() - 1.0).abs() < 1e-15);
        }
        assert_eq!(a[(0, 0)], 1.0);
        assert!((a[(1, 0)] - 0.5 / 2.0).abs() < 1e-12);
        let bad = vec![Keyframes {
            task: "a".into(),
            points: vec![(0.0, 1.0), (1.0, 0.0)],
        }];
        let e = activations(&bad, Interpolation::Linear, &[0.5, 1.0]).unwrap_err();
        assert!(e.to_string().contains("t = 1"), "{e}");
        let neg = vec![Keyframes {
            task: "a".into(),
            points: vec![(0.0, -1.0)],
        }];
        assert!(
            activations(&neg, Interpolation::Linear, &[0.0])
                .unwrap_err()
                .to_string()
                .contains("negative")
        );
    }

    #[test]
    fn smoothstep_has_zero_slope_at_keyframes() {
        let kf = Keyframes {
            task: "a".into(),
            points: vec![(0.0, 0.0), (1.0, 1.0)],
        };
        let e = 1e-6;
        assert!(kf.value(e, Interpolation::Smoothstep).abs() < 1e-10);
        assert!((kf.value(0.5, Interpolation::Smoothstep) - 0.5).abs() < 1e-15);
        assert!((kf.value(0.25, Interpolation::Linear) - 0.25).abs() < 1e-15);
    }
}
