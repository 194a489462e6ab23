//! The normalized Gaussian basis functions of the null-space velocity (docs/METHOD.md 3.3),
//! next to the rollout that weights them by Theta.
//!
//! ```
//! use taskseq_core::rollout::basis::basis_functions;
//!
//! // Basis functions sum to 1 at every time.
//! let (phi, _h) = basis_functions(&[0.0, 0.5, 1.0], 4, None);
//! assert!((phi[..4].iter().sum::<f64>() - 1.0).abs() < 1e-12);
//! ```

/// Normalized Gaussian basis functions Phi (N x O, row-major), docs/METHOD.md 3.3: centres equally
/// spaced over `[t_0, t_{N-1}]`, width `h` (default `4 ln 2 / (c_2 - c_1)^2`), normalized with the
/// max exponent subtracted so rows sum to 1 even far outside the centres.
///
/// # Panics
///
/// When `times` is empty (a schedule's grid never is).
pub fn basis_functions(times: &[f64], count: usize, width: Option<f64>) -> (Vec<f64>, f64) {
    let basis = Basis::new(times, count, width);
    let mut phi = vec![0.0; times.len() * count];
    for (n, &t) in times.iter().enumerate() {
        basis.row(t, &mut phi[n * count..(n + 1) * count]);
    }
    (phi, basis.width)
}

/// The basis functions as functions of time: their centres and width (what
/// [`basis_functions`] evaluates on a grid, and the executor between grid points).
#[derive(Debug, Clone, PartialEq)]
pub struct Basis {
    /// Centres, equally spaced over the grid.
    pub centres: Vec<f64>,
    /// Width `h` of `exp(-h (t - c)²)`.
    pub width: f64,
}

impl Basis {
    /// The basis of [`basis_functions`] over `times`.
    ///
    /// # Panics
    ///
    /// When `times` is empty.
    pub fn new(times: &[f64], count: usize, width: Option<f64>) -> Basis {
        let (t0, t1) = (times[0], *times.last().expect("non-empty grid"));
        let centres: Vec<f64> = if count == 1 {
            vec![0.5 * (t0 + t1)]
        } else {
            (0..count)
                .map(|i| t0 + (t1 - t0) * i as f64 / (count - 1) as f64)
                .collect()
        };
        let width = width.unwrap_or_else(|| {
            if count >= 2 && centres[1] > centres[0] {
                4.0 * std::f64::consts::LN_2 / (centres[1] - centres[0]).powi(2)
            } else {
                1.0
            }
        });
        Basis { centres, width }
    }

    /// `Phi(t)` into `row` (one value per centre, summing to 1; allocation-free).
    pub fn row(&self, t: f64, row: &mut [f64]) {
        let mut max = f64::NEG_INFINITY;
        for (r, c) in row.iter_mut().zip(&self.centres) {
            *r = -self.width * (t - c) * (t - c);
            max = max.max(*r);
        }
        let mut sum = 0.0;
        for v in row.iter_mut() {
            *v = (*v - max).exp();
            sum += *v;
        }
        for v in row.iter_mut() {
            *v /= sum;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn basis_rows_sum_to_one_everywhere() {
        let times: Vec<f64> = (0..101).map(|i| i as f64 * 0.1 - 50.0).collect();
        let grid: Vec<f64> = (0..11).map(|i| i as f64).collect();
        let (phi, h) = basis_functions(&grid, 5, None);
        assert!((h - 4.0 * std::f64::consts::LN_2 / 2.5f64.powi(2)).abs() < 1e-12);
        for n in 0..11 {
            assert!((phi[n * 5..n * 5 + 5].iter().sum::<f64>() - 1.0).abs() < 1e-12);
        }
        let mut far = times.clone();
        far.push(1e6);
        let (phi, _) = basis_functions(&far, 4, Some(3.0));
        for n in 0..far.len() {
            let s: f64 = phi[n * 4..n * 4 + 4].iter().sum();
            assert!((s - 1.0).abs() < 1e-12, "{n} {s}");
        }
    }

    #[test]
    fn equal_theta_rows_give_a_constant_null_space_velocity() {
        let grid: Vec<f64> = (0..50).map(|i| i as f64 * 0.2).collect();
        let (phi, _) = basis_functions(&grid, 6, None);
        let row = [0.3, -1.2, 0.7];
        let theta: Vec<f64> = (0..6).flat_map(|_| row).collect();
        for n in 0..50 {
            for j in 0..3 {
                let v: f64 = (0..6).map(|i| phi[n * 6 + i] * theta[i * 3 + j]).sum();
                assert!((v - row[j]).abs() < 1e-12);
            }
        }
    }
}
