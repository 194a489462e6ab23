//! The gains of the executor's trackers: state feedback placing every pole of a discrete chain
//! of integrators at `exp(-h / TRACKER_TIME)` (docs/METHOD.md 11.1, 11.3).

use nalgebra::{Matrix2, Matrix3, SMatrix, SVector, Vector2, Vector3};

use super::TRACKER_TIME;

/// Gains `(k_v, k_a)` of `j = k_v (u - v) + k_a (u̇ - a)` placing both poles of the discrete
/// (v, a) loop at `r = exp(-h / TRACKER_TIME)` (docs/METHOD.md 11.3).
pub(crate) fn tracker_gains(h: f64) -> (f64, f64) {
    let a = Matrix2::new(1.0, h, 0.0, 1.0);
    let b = Vector2::new(h * h / 2.0, h);
    let k = place(a, b, TRACKER_TIME, h);
    (k[0], k[1])
}

/// Gains `(k_p, k_v, k_a)` of the approach's tracker of the Ruckig state, the three poles of
/// the discrete (p, v, a) loop at `r = exp(-h / TRACKER_TIME)` (docs/METHOD.md 11.3).
pub(crate) fn approach_gains(h: f64) -> (f64, f64, f64) {
    let a = Matrix3::new(1.0, h, h * h / 2.0, 0.0, 1.0, h, 0.0, 0.0, 1.0);
    let b = Vector3::new(h * h * h / 6.0, h * h / 2.0, h);
    let k = place(a, b, TRACKER_TIME, h);
    (k[0], k[1], k[2])
}

/// The state feedback `K` putting every eigenvalue of `A - B K` at `exp(-h / tau)`: the
/// characteristic polynomial's coefficients are affine in `K` for one input, so `N + 1`
/// evaluations give the linear system for `K`.
fn place<const N: usize>(
    a: SMatrix<f64, N, N>,
    b: SVector<f64, N>,
    tau: f64,
    h: f64,
) -> SVector<f64, N> {
    let r = (-h / tau).exp();
    // Coefficients of z^{N-1} .. z^0 of det(z I - M) from the eigen-free Faddeev-LeVerrier
    // recursion.
    let coefficients = |m: SMatrix<f64, N, N>| -> SVector<f64, N> {
        let mut c = SVector::<f64, N>::zeros();
        let mut mk = SMatrix::<f64, N, N>::identity();
        let mut ck = 1.0;
        for k in 1..=N {
            let am = m * mk;
            ck = -am.trace() / k as f64;
            c[k - 1] = ck;
            mk = am + SMatrix::<f64, N, N>::identity() * ck;
        }
        let _ = ck;
        c
    };
    // (z - r)^N.
    let mut target = SVector::<f64, N>::zeros();
    let mut binom = 1.0;
    for k in 1..=N {
        binom = binom * (N + 1 - k) as f64 / k as f64;
        target[k - 1] = binom * (-r).powi(k as i32);
    }
    let c0 = coefficients(a);
    let mut l = SMatrix::<f64, N, N>::zeros();
    for i in 0..N {
        let mut e = SVector::<f64, N>::zeros();
        e[i] = 1.0;
        let ci = coefficients(a - b * e.transpose());
        l.set_column(i, &(ci - c0));
    }
    let rhs = target - c0;
    let k = nalgebra::DMatrix::from_column_slice(N, N, l.as_slice())
        .lu()
        .solve(&nalgebra::DVector::from_column_slice(rhs.as_slice()))
        .expect("a controllable chain of integrators");
    SVector::<f64, N>::from_fn(|i, _| k[i])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tracker_gains_put_every_pole_at_exp_minus_h_over_tau() {
        for h in [1e-3, 2e-3, 8e-3] {
            let r = (-h / TRACKER_TIME).exp();
            let (kv, ka) = tracker_gains(h);
            let a2 = Matrix2::new(1.0, h, 0.0, 1.0)
                - Vector2::new(h * h / 2.0, h) * nalgebra::RowVector2::new(kv, ka);
            // A repeated pole: trace 2r, determinant r².
            assert!((a2.trace() - 2.0 * r).abs() < 1e-9 && (a2.determinant() - r * r).abs() < 1e-9);
            let (kp, kv, ka) = approach_gains(h);
            let b = Vector3::new(h * h * h / 6.0, h * h / 2.0, h);
            let a3 = Matrix3::new(1.0, h, h * h / 2.0, 0.0, 1.0, h, 0.0, 0.0, 1.0)
                - b * nalgebra::RowVector3::new(kp, kv, ka);
            // det(zI - M) = z³ - tr z² + m2 z - det with m2 the principal 2 x 2 minors' sum,
            // against (z - r)³.
            let m2 = (a3.trace().powi(2) - (a3 * a3).trace()) / 2.0;
            let got = [a3.trace(), m2, a3.determinant()];
            let want = [3.0 * r, 3.0 * r * r, r * r * r];
            for (g, w) in got.iter().zip(want) {
                assert!((g - w).abs() < 1e-8, "h {h}: {got:?} vs {want:?}");
            }
        }
    }
}
