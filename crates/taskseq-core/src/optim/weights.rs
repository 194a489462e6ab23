//! Reward weights from costs (docs/METHOD.md 3.7).

use crate::optim::Weighting;

/// Reward weights of PI^2 from costs (docs/METHOD.md 3.7): min-shifted, so finite for any cost scale.
/// Non-finite costs (failed rollouts) get weight 0. Returns None when every cost is non-finite.
pub fn pi2_weights(costs: &[f64], weighting: Weighting, temperature: f64) -> Option<Vec<f64>> {
    let finite: Vec<f64> = costs.iter().copied().filter(|c| c.is_finite()).collect();
    if finite.is_empty() {
        return None;
    }
    let min = finite.iter().copied().fold(f64::INFINITY, f64::min);
    let max = finite.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let raw: Vec<f64> = costs
        .iter()
        .map(|&c| {
            if !c.is_finite() {
                return 0.0;
            }
            match weighting {
                Weighting::Paper => (-(c - min) / temperature).exp(),
                Weighting::PiBb => {
                    if max > min {
                        (-10.0 * (c - min) / (max - min)).exp()
                    } else {
                        1.0
                    }
                }
            }
        })
        .collect();
    let sum: f64 = raw.iter().sum();
    Some(raw.into_iter().map(|w| w / sum).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_are_finite_at_large_cost_scales_and_uniform_for_equal_costs() {
        let w = pi2_weights(&[1e5, 1e5 + 1.0, 2e5], Weighting::Paper, 0.3).unwrap();
        assert!(w.iter().all(|v| v.is_finite()) && (w.iter().sum::<f64>() - 1.0).abs() < 1e-15);
        assert_eq!(w[0], 1.0 / (1.0 + (-1.0f64 / 0.3).exp() + 0.0));
        let u = pi2_weights(&[3.0, 3.0, 3.0], Weighting::PiBb, 0.3).unwrap();
        assert!(u.iter().all(|v| (v - 1.0 / 3.0).abs() < 1e-15));
        let u = pi2_weights(&[3.0, 3.0], Weighting::Paper, 0.3).unwrap();
        assert!(u.iter().all(|v| (v - 0.5).abs() < 1e-15));
        assert!(pi2_weights(&[f64::INFINITY, f64::NAN], Weighting::Paper, 0.3).is_none());
        let f = pi2_weights(&[1.0, f64::INFINITY], Weighting::Paper, 0.3).unwrap();
        assert_eq!(f, vec![1.0, 0.0]);
    }

    #[test]
    fn pi_bb_weights_are_invariant_to_affine_cost_changes() {
        let c = [1.0, 2.5, 7.0, 3.0];
        let a = pi2_weights(&c, Weighting::PiBb, 0.3).unwrap();
        let c2: Vec<f64> = c.iter().map(|v| 4.0 * v - 100.0).collect();
        let b = pi2_weights(&c2, Weighting::PiBb, 0.3).unwrap();
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-12);
        }
    }
}
