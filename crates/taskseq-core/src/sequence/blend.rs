//! Task sequencing (docs/METHOD.md 3.1-3.2): activation schedules pi_k(t) from keyframes, the
//! activation-weighted Gaussian product that blends Cartesian references, and the joint-space
//! reference mixture with its moments.
//!
//! Nothing here knows about robots or optimizers; the planner ([`crate::plan`]) combines them.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result, check_finite, check_symmetric};
use crate::math::gaussian::precision_product;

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

/// Activation-weighted Gaussian product in precision form (docs/METHOD.md 3.1):
/// `Lambda = sum pi_k inv(S_k)`, `S = inv(Lambda)`, `mu = S sum pi_k inv(S_k) mu_k`, over tasks with
/// pi_k > 0. When exactly one task is active its Gaussian is returned unchanged.
pub fn gaussian_product(
    means: &[DVector<f64>],
    covariances: &[DMatrix<f64>],
    weights: &[f64],
) -> Result<(DVector<f64>, DMatrix<f64>)> {
    let k = means.len();
    if k == 0 || covariances.len() != k || weights.len() != k {
        return Err(Error::invalid(
            "gaussian_product",
            format!(
                "got {k} means, {} covariances and {} weights; all must be K >= 1",
                covariances.len(),
                weights.len()
            ),
        ));
    }
    let d = means[0].len();
    check_finite("weights", weights)?;
    if weights.iter().any(|&w| w < 0.0) {
        return Err(Error::invalid("weights", "must be >= 0"));
    }
    let active: Vec<usize> = (0..k).filter(|&j| weights[j] > 0.0).collect();
    if active.is_empty() {
        return Err(Error::invalid(
            "weights",
            "every weight is 0; at least one task must be active",
        ));
    }
    for j in 0..k {
        if means[j].len() != d || covariances[j].shape() != (d, d) {
            return Err(Error::invalid(
                "gaussian_product",
                format!("task {j}: expected mean ({d},) and covariance ({d}, {d})"),
            ));
        }
        check_symmetric(&format!("covariances[{j}]"), &covariances[j])?;
    }
    if active.len() == 1 {
        let j = active[0];
        return Ok((means[j].clone(), covariances[j].clone()));
    }
    precision_product(
        means,
        covariances,
        weights,
        &|j| format!("covariance of task {j}"),
        "blended precision",
    )
}

/// Moments of the mixture `sum_k pi_k N(mu_k, S_k)` (docs/METHOD.md 3.2):
/// `mu = sum pi_k mu_k`, `S = sum pi_k (S_k + (mu_k - mu)(mu_k - mu)')`.
pub fn mixture_moments(
    means: &[DVector<f64>],
    covariances: &[DMatrix<f64>],
    weights: &[f64],
) -> (DVector<f64>, DMatrix<f64>) {
    let d = means[0].len();
    let mut mu = DVector::zeros(d);
    for (m, &w) in means.iter().zip(weights) {
        mu.axpy(w, m, 1.0);
    }
    let mut s = DMatrix::zeros(d, d);
    for ((m, c), &w) in means.iter().zip(covariances).zip(weights) {
        if w > 0.0 {
            let dm = m - &mu;
            s += c * w;
            s.ger(w, &dm, &dm, 1.0);
        }
    }
    (mu, s)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn v(x: f64) -> DVector<f64> {
        DVector::from_element(1, x)
    }
    fn m(x: f64) -> DMatrix<f64> {
        DMatrix::from_element(1, 1, x)
    }

    #[test]
    fn product_of_equal_weights_matches_the_analytic_cases() {
        let (mu, s) = gaussian_product(&[v(0.0), v(2.0)], &[m(1.0), m(1.0)], &[0.5, 0.5]).unwrap();
        assert!((mu[0] - 1.0).abs() < 1e-10 && (s[(0, 0)] - 1.0).abs() < 1e-10);
        let (mu, s) = gaussian_product(&[v(0.0), v(2.0)], &[m(1.0), m(3.0)], &[0.5, 0.5]).unwrap();
        assert!((mu[0] - 0.5).abs() < 1e-10 && (s[(0, 0)] - 1.5).abs() < 1e-10);
    }

    #[test]
    fn product_with_one_active_task_returns_it_exactly() {
        let (mu, s) = gaussian_product(&[v(0.3), v(2.0)], &[m(0.7), m(1.0)], &[1.0, 0.0]).unwrap();
        assert_eq!(mu[0], 0.3);
        assert_eq!(s[(0, 0)], 0.7);
    }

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

    #[test]
    fn mixture_moments_of_two_components() {
        let (mu, s) = mixture_moments(&[v(-1.0), v(1.0)], &[m(1.0), m(1.0)], &[0.5, 0.5]);
        assert!(mu[0].abs() < 1e-15 && (s[(0, 0)] - 2.0).abs() < 1e-15);
    }
}
