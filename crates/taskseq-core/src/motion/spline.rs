//! The plan's path between its samples: a natural cubic spline per joint (docs/METHOD.md 10.1).
//!
//! On knot interval `i`, with `u = σ - t_i` and `M` the knots' second derivatives (`M_0 = M_last =
//! 0`, the tridiagonal system of continuous second derivatives in between):
//! `Q(σ) = y_i + b u + c u² + e u³` with `c = M_i / 2`, `e = (M_{i+1} - M_i) / (6 h_i)` and
//! `b = (y_{i+1} - y_i) / h_i - h_i (2 M_i + M_{i+1}) / 6`. Position, velocity and acceleration are
//! continuous; the jerk `6 e` is constant per interval.

/// A natural cubic spline through `d` joints' samples at shared knots.
#[derive(Debug, Clone)]
pub(crate) struct Spline {
    /// Knot times, strictly increasing.
    knots: Vec<f64>,
    /// Per interval and joint: `[y, b, c, e]`, interval-major.
    coef: Vec<[f64; 4]>,
    d: usize,
}

/// The derivatives of the path at one point, per joint.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Derivatives {
    pub(crate) q: f64,
    pub(crate) d1: f64,
    pub(crate) d2: f64,
    /// Read by the tests' dense check of the continuous jerk.
    #[cfg_attr(not(test), allow(dead_code))]
    pub(crate) d3: f64,
}

impl Spline {
    /// The spline through `q` (one row of `d` values per knot) at `knots` (at least two, strictly
    /// increasing; the caller checks).
    pub(crate) fn natural(knots: &[f64], q: &[f64], d: usize) -> Spline {
        let n = knots.len();
        let h: Vec<f64> = knots.windows(2).map(|w| w[1] - w[0]).collect();
        // The tridiagonal matrix depends on the knots only: eliminate it once (Thomas
        // algorithm), then solve every joint's right-hand side with the same factors.
        let (mut diag, mut factor) = (vec![1.0; n], vec![0.0; n]);
        for i in 1..n - 1 {
            diag[i] = 2.0 * (h[i - 1] + h[i]);
            if i > 1 {
                factor[i] = h[i - 1] / diag[i - 1];
                diag[i] -= factor[i] * h[i - 1];
            }
        }
        let mut m = vec![0.0; n * d];
        let y = |i: usize, j: usize| q[i * d + j];
        for i in 1..n - 1 {
            for j in 0..d {
                let rhs =
                    6.0 * ((y(i + 1, j) - y(i, j)) / h[i] - (y(i, j) - y(i - 1, j)) / h[i - 1]);
                m[i * d + j] = rhs
                    - if i > 1 {
                        factor[i] * m[(i - 1) * d + j]
                    } else {
                        0.0
                    };
            }
        }
        // Back substitution; M_0 = M_{n-1} = 0.
        for j in 0..d {
            m[(n - 1) * d + j] = 0.0;
        }
        for i in (1..n - 1).rev() {
            for j in 0..d {
                m[i * d + j] = (m[i * d + j] - h[i] * m[(i + 1) * d + j]) / diag[i];
            }
        }
        let mut coef = vec![[0.0; 4]; (n - 1) * d];
        for i in 0..n - 1 {
            for j in 0..d {
                let (m0, m1) = (m[i * d + j], m[(i + 1) * d + j]);
                let b = (y(i + 1, j) - y(i, j)) / h[i] - h[i] * (2.0 * m0 + m1) / 6.0;
                coef[i * d + j] = [y(i, j), b, m0 / 2.0, (m1 - m0) / (6.0 * h[i])];
            }
        }
        Spline {
            knots: knots.to_vec(),
            coef,
            d,
        }
    }

    /// Number of joints.
    pub(crate) fn dof(&self) -> usize {
        self.d
    }

    /// Number of knot intervals.
    pub(crate) fn intervals(&self) -> usize {
        self.knots.len() - 1
    }

    /// Knot `i`'s time.
    pub(crate) fn knot(&self, i: usize) -> f64 {
        self.knots[i]
    }

    /// The last knot's time (the path's end).
    pub(crate) fn end(&self) -> f64 {
        self.knots[self.knots.len() - 1]
    }

    /// The interval holding `sigma`, searched forward from `hint` (the previous answer: samples are
    /// evaluated in order).
    pub(crate) fn locate(&self, sigma: f64, hint: usize) -> usize {
        let last = self.intervals() - 1;
        let mut i = hint.min(last);
        while i > 0 && sigma < self.knots[i] {
            i -= 1;
        }
        while i < last && sigma >= self.knots[i + 1] {
            i += 1;
        }
        i
    }

    /// Joint `j`'s path and its first three derivatives at `sigma` in interval `i`.
    pub(crate) fn at(&self, i: usize, j: usize, sigma: f64) -> Derivatives {
        let [y, b, c, e] = self.coef[i * self.d + j];
        let u = sigma - self.knots[i];
        Derivatives {
            q: y + u * (b + u * (c + u * e)),
            d1: b + u * (2.0 * c + 3.0 * u * e),
            d2: 2.0 * c + 6.0 * u * e,
            d3: 6.0 * e,
        }
    }

    /// The largest `|Q'|`, `|Q''|` and `|Q'''|` of joint `j` on interval `i`.
    pub(crate) fn interval_max(&self, i: usize, j: usize) -> [f64; 3] {
        let [_, b, c, e] = self.coef[i * self.d + j];
        let h = self.knots[i + 1] - self.knots[i];
        let d1 = |u: f64| (b + u * (2.0 * c + 3.0 * u * e)).abs();
        let mut v = d1(0.0).max(d1(h));
        if e != 0.0 {
            // Q'' = 0 inside the interval is Q''s extremum.
            let u = -c / (3.0 * e);
            if u > 0.0 && u < h {
                v = v.max(d1(u));
            }
        }
        let a = (2.0 * c).abs().max((2.0 * c + 6.0 * h * e).abs());
        [v, a, (6.0 * e).abs()]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_natural_spline_reproduces_a_line_and_interpolates_its_knots() {
        let knots = [0.0, 0.1, 0.25, 0.4, 0.7];
        let q: Vec<f64> = knots.iter().flat_map(|t| [2.0 * t - 1.0, t * t]).collect();
        let s = Spline::natural(&knots, &q, 2);
        for i in 0..s.intervals() {
            let d = s.at(i, 0, knots[i] + 0.03);
            assert!((d.q - (2.0 * (knots[i] + 0.03) - 1.0)).abs() < 1e-14);
            assert!((d.d1 - 2.0).abs() < 1e-12 && d.d2.abs() < 1e-10);
            for j in 0..2 {
                assert!((s.at(i, j, knots[i]).q - q[i * 2 + j]).abs() < 1e-15);
                let end = s.at(i, j, knots[i + 1]);
                assert!((end.q - q[(i + 1) * 2 + j]).abs() < 1e-14);
                if i + 1 < s.intervals() {
                    // C² at the knot.
                    let next = s.at(i + 1, j, knots[i + 1]);
                    assert!((end.d1 - next.d1).abs() < 1e-12);
                    assert!((end.d2 - next.d2).abs() < 1e-10);
                }
            }
        }
        assert_eq!(s.at(0, 1, 0.0).d2, 0.0);
        assert!(s.at(3, 1, 0.7).d2.abs() < 1e-12);
    }

    #[test]
    fn the_interval_maxima_bound_dense_samples() {
        let knots: Vec<f64> = (0..12).map(|i| i as f64 * 0.01).collect();
        let q: Vec<f64> = knots.iter().map(|t| (37.0 * t).sin()).collect();
        let s = Spline::natural(&knots, &q, 1);
        for i in 0..s.intervals() {
            let m = s.interval_max(i, 0);
            let mut seen = [0.0f64; 3];
            for k in 0..=200 {
                let d = s.at(i, 0, knots[i] + 0.01 * k as f64 / 200.0);
                seen[0] = seen[0].max(d.d1.abs());
                seen[1] = seen[1].max(d.d2.abs());
                seen[2] = seen[2].max(d.d3.abs());
            }
            for k in 0..3 {
                assert!(seen[k] <= m[k] * (1.0 + 1e-12) + 1e-12, "{i} {k}");
                assert!(seen[k] >= m[k] * (1.0 - 1e-3) - 1e-9, "{i} {k}");
            }
        }
        assert_eq!(s.locate(0.055, 0), 5);
        assert_eq!(s.locate(0.0, 9), 0);
        assert_eq!(s.locate(0.2, 3), 10);
    }
}
