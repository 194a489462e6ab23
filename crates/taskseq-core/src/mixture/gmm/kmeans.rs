//! k-means++ seeding and Lloyd iterations, used only to initialize EM ([`crate::mixture::gmm`]).
//!
//! Data are row-major `n x d` slices. This follows scikit-learn's `kmeans_plusplus` (greedy variant
//! with `2 + ln k` local trials) and Lloyd's algorithm with a tolerance relative to the mean feature
//! variance; it draws from our own RNG, so labels are not bit-identical to scikit-learn's.

use rand::{Rng, RngExt};

fn sq_dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// Picks `k` centre indices by greedy k-means++ (scikit-learn's `kmeans_plusplus`).
pub(crate) fn plusplus_indices<R: Rng + ?Sized>(
    x: &[f64],
    n: usize,
    d: usize,
    k: usize,
    rng: &mut R,
) -> Vec<usize> {
    let row = |i: usize| &x[i * d..(i + 1) * d];
    let n_trials = 2 + (k as f64).ln().floor() as usize;
    let mut centres = Vec::with_capacity(k);
    let first = rng.random_range(0..n);
    centres.push(first);
    let mut closest: Vec<f64> = (0..n).map(|i| sq_dist(row(i), row(first))).collect();
    let mut pot: f64 = closest.iter().sum();
    while centres.len() < k {
        let mut best: Option<(usize, f64, Vec<f64>)> = None;
        for _ in 0..n_trials {
            let idx = if pot > 0.0 {
                let r = rng.random::<f64>() * pot;
                let mut acc = 0.0;
                let mut pick = n - 1;
                for (i, c) in closest.iter().enumerate() {
                    acc += c;
                    if acc > r {
                        pick = i;
                        break;
                    }
                }
                pick
            } else {
                rng.random_range(0..n)
            };
            let cand: Vec<f64> = (0..n)
                .map(|i| closest[i].min(sq_dist(row(i), row(idx))))
                .collect();
            let cand_pot: f64 = cand.iter().sum();
            if best.as_ref().is_none_or(|b| cand_pot < b.1) {
                best = Some((idx, cand_pot, cand));
            }
        }
        let (idx, p, c) = best.expect("at least two trials");
        centres.push(idx);
        closest = c;
        pot = p;
    }
    centres
}

/// Hard labels from k-means++ seeding followed by Lloyd's algorithm (at most 300 iterations;
/// fewer once `stop()` says so, and the caller then discards the labels).
pub(crate) fn kmeans_labels<R: Rng + ?Sized>(
    x: &[f64],
    (n, d, k): (usize, usize, usize),
    rng: &mut R,
    stop: &dyn Fn() -> bool,
) -> Vec<usize> {
    let row = |i: usize| &x[i * d..(i + 1) * d];
    let mut centres: Vec<f64> = plusplus_indices(x, n, d, k, rng)
        .iter()
        .flat_map(|&i| row(i).to_vec())
        .collect();
    // Tolerance relative to the mean variance of the features, as scikit-learn does.
    let mut var_sum = 0.0;
    for j in 0..d {
        let m = (0..n).map(|i| x[i * d + j]).sum::<f64>() / n as f64;
        var_sum += (0..n).map(|i| (x[i * d + j] - m).powi(2)).sum::<f64>() / n as f64;
    }
    let tol = 1e-4 * var_sum / d as f64;
    let mut labels = vec![0usize; n];
    for _ in 0..300 {
        if stop() {
            break;
        }
        for (i, label) in labels.iter_mut().enumerate() {
            let mut best = (0, f64::INFINITY);
            for c in 0..k {
                let dist = sq_dist(row(i), &centres[c * d..(c + 1) * d]);
                if dist < best.1 {
                    best = (c, dist);
                }
            }
            *label = best.0;
        }
        let mut sums = vec![0.0; k * d];
        let mut counts = vec![0usize; k];
        for i in 0..n {
            counts[labels[i]] += 1;
            for j in 0..d {
                sums[labels[i] * d + j] += x[i * d + j];
            }
        }
        let mut shift = 0.0;
        for c in 0..k {
            if counts[c] == 0 {
                continue; // an empty cluster keeps its centre
            }
            for j in 0..d {
                let new = sums[c * d + j] / counts[c] as f64;
                shift += (new - centres[c * d + j]).powi(2);
                centres[c * d + j] = new;
            }
        }
        if shift <= tol {
            break;
        }
    }
    labels
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn kmeans_separates_two_well_separated_blobs() {
        let mut x = Vec::new();
        for i in 0..50 {
            let e = (i as f64 * 0.37).sin() * 0.1;
            x.extend_from_slice(&[e, -e]);
            x.extend_from_slice(&[10.0 + e, 10.0 - e]);
        }
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        let labels = kmeans_labels(&x, (100, 2, 2), &mut rng, &|| false);
        for i in 0..50 {
            assert_eq!(labels[2 * i], labels[0]);
            assert_ne!(labels[2 * i + 1], labels[0]);
        }
    }
}
