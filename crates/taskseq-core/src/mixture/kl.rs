//! The Hershey-Olsen variational approximation of KL(mixture || Gaussian) (docs/METHOD.md 3.6,
//! corrected eq. 17): `D = sum_k pi_k [ LSE_k'(ln pi_k' - KL(f_k || f_k')) + KL(f_k || g) ]` over
//! components with pi_k > 0.
//!
//! The rollout cost in [`crate::rollout::cost`] uses the same formula with the Theta-independent LSE part
//! precomputed; this module is the general, allocation-friendly reference form. The moments of a
//! mixture ([`mixture_moments`]) are here too: the rollout cost caches them at every step.

use nalgebra::{DMatrix, DVector};

use crate::error::{Error, Result};
use crate::math::gaussian::Gaussian;
use crate::math::log_sum_exp;

/// Variational KL of `sum_k weights[k] N(means[k], covariances[k])` against `N(m, s)`.
pub fn kl_variational(
    weights: &[f64],
    means: &[DVector<f64>],
    covariances: &[DMatrix<f64>],
    m: &DVector<f64>,
    s: &DMatrix<f64>,
) -> Result<f64> {
    let k = weights.len();
    if k == 0 || means.len() != k || covariances.len() != k {
        return Err(Error::invalid(
            "kl_variational",
            format!(
                "got {k} weights, {} means, {} covariances",
                means.len(),
                covariances.len()
            ),
        ));
    }
    if weights.iter().any(|w| !w.is_finite() || *w < 0.0) {
        return Err(Error::invalid("weights", "must be finite and >= 0"));
    }
    let g = Gaussian::new(m.clone(), s.clone())?;
    let comps: Vec<Option<Gaussian>> = (0..k)
        .map(|j| {
            if weights[j] > 0.0 {
                Gaussian::new(means[j].clone(), covariances[j].clone()).map(Some)
            } else {
                Ok(None)
            }
        })
        .collect::<Result<_>>()?;
    if comps.iter().all(Option::is_none) {
        return Err(Error::invalid("weights", "every weight is 0"));
    }
    let mut total = 0.0;
    let mut terms = Vec::with_capacity(k);
    for (j, fj) in comps.iter().enumerate() {
        let Some(fj) = fj else { continue };
        terms.clear();
        for (jj, fjj) in comps.iter().enumerate() {
            if let Some(fjj) = fjj {
                terms.push(weights[jj].ln() - fj.kl(fjj)?);
            }
        }
        total += weights[j] * (log_sum_exp(&terms) + fj.kl(&g)?);
    }
    Ok(total)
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
    fn one_component_gives_the_exact_kl() {
        let d = kl_variational(&[1.0], &[v(0.0)], &[m(1.0)], &v(1.0), &m(2.0)).unwrap();
        assert!((d - 0.5 * 2f64.ln()).abs() < 1e-10);
    }

    #[test]
    fn two_component_case_matches_the_closed_form() {
        let d = kl_variational(
            &[0.5, 0.5],
            &[v(-1.0), v(1.0)],
            &[m(1.0), m(1.0)],
            &v(0.0),
            &m(2.0),
        )
        .unwrap();
        let expect = 0.5 * 2f64.ln() + (0.5 + 0.5 * (-2f64).exp()).ln();
        assert!((d - expect).abs() < 1e-10);
        assert!((d + 0.219_645_579_2).abs() < 1e-10);
    }

    #[test]
    fn difference_to_the_moment_matched_kl_does_not_depend_on_g() {
        let (w, mu, s) = ([0.3, 0.7], [v(-1.0), v(2.0)], [m(0.5), m(1.5)]);
        let (mm, sm) = mixture_moments(&mu, &s, &w);
        let gm = Gaussian::new(mm, sm).unwrap();
        let mut diffs = Vec::new();
        for (gmean, gvar) in [(0.0, 1.0), (3.0, 0.2), (-2.0, 7.0)] {
            let d = kl_variational(&w, &mu, &s, &v(gmean), &m(gvar)).unwrap();
            let g = Gaussian::new(v(gmean), m(gvar)).unwrap();
            diffs.push(d - gm.kl(&g).unwrap());
        }
        assert!((diffs[0] - diffs[1]).abs() < 1e-10 && (diffs[0] - diffs[2]).abs() < 1e-10);
    }

    #[test]
    fn zero_weight_components_are_left_out() {
        let a = kl_variational(
            &[1.0, 0.0],
            &[v(0.0), v(100.0)],
            &[m(1.0), m(1.0)],
            &v(1.0),
            &m(2.0),
        )
        .unwrap();
        assert!((a - 0.5 * 2f64.ln()).abs() < 1e-12);
    }

    #[test]
    fn mixture_moments_of_two_components() {
        let (mu, s) = mixture_moments(&[v(-1.0), v(1.0)], &[m(1.0), m(1.0)], &[0.5, 0.5]);
        assert!(mu[0].abs() < 1e-15 && (s[(0, 0)] - 2.0).abs() < 1e-15);
    }
}
