//! Orientations as unit quaternions on S³, with the conventions of docs/METHOD.md 7.
//!
//! - Components are `(qx, qy, qz, qw)` (scalar last, as ROS and scipy), the orientation of the
//!   tip frame in the base frame; `q` and `-q` are the same orientation.
//! - Tangent coordinates are base-frame rotation vectors (full angle, radians) of the left
//!   perturbation `q = Exp(xi) ⊗ mu`: [`log_at`]`(mu, q) = 2 log(q ⊗ mu*)` with `|Log| <= pi`,
//!   taken after flipping `q` into the hemisphere of `mu`. These are the coordinates of the angular
//!   rows of the geometric Jacobian, so an orientation error needs no extra mapping.
//!
//! Products, conjugates and rotation matrices are nalgebra's [`UnitQuaternion`]; the logarithm is
//! computed here with `atan2` rather than nalgebra's `acos`-based angle, which loses half the
//! digits for small rotations (the models compare orientations to 1e-9).
//!
//! ```
//! use nalgebra::Vector3;
//! use taskseq_core::math::so3;
//!
//! let mu = so3::from_xyzw([0.0, 0.0, 0.0, 1.0])?;
//! let q = so3::exp_at(&mu, &Vector3::new(0.0, 0.0, 0.5));
//! let back = so3::log_at(&mu, &q);
//! assert!((back - Vector3::new(0.0, 0.0, 0.5)).norm() < 1e-15);
//! // -q is the same orientation: the same tangent vector.
//! let minus_q = so3::from_xyzw(so3::to_xyzw(&q).map(|c| -c))?;
//! assert!((so3::log_at(&mu, &minus_q) - back).norm() < 1e-15);
//! # Ok::<(), taskseq_core::Error>(())
//! ```

use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

use crate::error::{Error, Result};

/// `(-1)^k / (2k + 1)`, k = 0..=10: the series of `atan(r) / r` in `r²`.
const ATAN_SERIES: [f64; 11] = [
    1.0,
    -1.0 / 3.0,
    1.0 / 5.0,
    -1.0 / 7.0,
    1.0 / 9.0,
    -1.0 / 11.0,
    1.0 / 13.0,
    -1.0 / 15.0,
    1.0 / 17.0,
    -1.0 / 19.0,
    1.0 / 21.0,
];

/// Largest deviation of a quaternion's norm from 1 that is accepted (and normalized away).
pub const NORM_TOLERANCE: f64 = 1e-3;

/// Karcher-mean iterations stop when the update is below this (radians)...
pub const KARCHER_TOL: f64 = 1e-12;
/// ...or after this many iterations.
pub const KARCHER_MAX_ITER: usize = 20;

/// A unit quaternion from `(qx, qy, qz, qw)`, normalized (left as is when its norm is 1 to
/// rounding); an error when a component is not finite
/// or the norm is off 1 by more than [`NORM_TOLERANCE`].
pub fn from_xyzw(q: [f64; 4]) -> Result<UnitQuaternion<f64>> {
    let n = q.iter().map(|c| c * c).sum::<f64>().sqrt();
    if !n.is_finite() || (n - 1.0).abs() > NORM_TOLERANCE {
        return Err(Error::invalid(
            "quaternion",
            format!(
                "(qx, qy, qz, qw) = ({}, {}, {}, {}) has norm {n}; a unit quaternion needs |norm - 1| <= {NORM_TOLERANCE}",
                q[0], q[1], q[2], q[3]
            ),
        ));
    }
    let raw = Quaternion::new(q[3], q[0], q[1], q[2]);
    // Already unit to rounding: kept bit for bit, so that unit inputs pass through unchanged.
    if (n - 1.0).abs() <= 2.0 * f64::EPSILON {
        return Ok(UnitQuaternion::new_unchecked(raw));
    }
    Ok(UnitQuaternion::new_normalize(raw))
}

/// The unit quaternion of a rotation matrix (nalgebra's exact conversion), canonical (`qw >= 0`).
pub fn from_rotation_matrix(r: &Matrix3<f64>) -> UnitQuaternion<f64> {
    canonical(&UnitQuaternion::from_rotation_matrix(
        &nalgebra::Rotation3::from_matrix_unchecked(*r),
    ))
}

/// `(qx, qy, qz, qw)` of a unit quaternion.
pub fn to_xyzw(q: &UnitQuaternion<f64>) -> [f64; 4] {
    let c = q.quaternion().coords; // (i, j, k, w)
    [c[0], c[1], c[2], c[3]]
}

/// The representative of `q`'s orientation with `qw > 0` (or, when `qw = 0`, the first non-zero
/// vector component positive), so that outputs do not depend on the sign of the data.
pub fn canonical(q: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    let [x, y, z, w] = to_xyzw(q);
    let lead = [w, x, y, z].into_iter().find(|c| *c != 0.0).unwrap_or(1.0);
    if lead < 0.0 {
        UnitQuaternion::new_unchecked(-q.into_inner())
    } else {
        *q
    }
}

/// The rotation vector of `q` (`2 log q`, |result| <= pi), in the hemisphere `qw >= 0`.
pub fn log(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    let [mut x, mut y, mut z, mut w] = to_xyzw(q);
    if w < 0.0 {
        (x, y, z, w) = (-x, -y, -z, -w);
    }
    let s = (x * x + y * y + z * z).sqrt();
    // f = 2 atan2(s, w) / s = (2 / w) atan(r) / r with r = s / w. For rotations below ~14 degrees
    // (r <= 1/8) the alternating series of atan(r) / r to r^20 is exact to rounding (the first
    // omitted term is below 1e-20) and several times cheaper than libm's atan2.
    let f = if s <= 0.125 * w {
        let r = s / w;
        let r2 = r * r;
        // Estrin's scheme: short dependency chains instead of one 10-deep Horner chain.
        let c = &ATAN_SERIES;
        let r4 = r2 * r2;
        let r8 = r4 * r4;
        let lo = (c[0] + c[1] * r2) + r4 * (c[2] + c[3] * r2);
        let mid = (c[4] + c[5] * r2) + r4 * (c[6] + c[7] * r2);
        let hi = (c[8] + c[9] * r2) + r4 * c[10];
        let a = lo + r8 * (mid + r8 * hi);
        2.0 / w * a
    } else {
        2.0 * s.atan2(w) / s
    };
    Vector3::new(x * f, y * f, z * f)
}

/// The unit quaternion of rotation vector `v` (`Exp(v)`).
pub fn exp(v: &Vector3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_scaled_axis(*v)
}

/// `Log_mu(q) = 2 log(q ⊗ mu*)`: the base-frame rotation vector taking `mu` to `q`, with `q`
/// flipped into `mu`'s hemisphere first.
pub fn log_at(mu: &UnitQuaternion<f64>, q: &UnitQuaternion<f64>) -> Vector3<f64> {
    log(&(q * mu.inverse()))
}

/// `Exp(xi) ⊗ mu`.
pub fn exp_at(mu: &UnitQuaternion<f64>, xi: &Vector3<f64>) -> UnitQuaternion<f64> {
    exp(xi) * mu
}

/// The rotation angle between two orientations, in [0, pi].
pub fn angle_between(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    log_at(a, b).norm()
}

/// `[v]x`, the cross-product matrix.
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v[2], v[1], v[2], 0.0, -v[0], -v[1], v[0], 0.0)
}

/// The inverse left Jacobian of SO(3) at rotation vector `phi`:
/// `Log(Exp(xi) Exp(phi)) = phi + J_l^-1(phi) xi + O(|xi|²)`, i.e. the transport of a tangent vector
/// at `Exp(phi) ⊗ mu` to the tangent at `mu` (docs/METHOD.md 7).
/// `J_l^-1 = I - [phi]x / 2 + (1/θ² - (1 + cos θ) / (2 θ sin θ)) [phi]x²`.
pub fn left_jacobian_inv(phi: &Vector3<f64>) -> Matrix3<f64> {
    let th = phi.norm();
    let k = skew(phi);
    let c = if th < 1e-4 {
        1.0 / 12.0 + th * th / 720.0
    } else {
        1.0 / (th * th) - (1.0 + th.cos()) / (2.0 * th * th.sin())
    };
    Matrix3::identity() - 0.5 * k + c * k * k
}

/// The weighted Karcher (Fréchet) mean of `qs` on S³, iterating
/// `mu <- Exp(sum_n w_n Log_mu(q_n) / sum_n w_n) ⊗ mu` from `start` until the update is below
/// [`KARCHER_TOL`] or after [`KARCHER_MAX_ITER`] iterations. Returns the mean and the iterations
/// used. Zero weights are skipped; the weights need not sum to 1 but their sum must be > 0.
pub fn karcher_mean(
    qs: &[UnitQuaternion<f64>],
    weights: &[f64],
    start: UnitQuaternion<f64>,
) -> (UnitQuaternion<f64>, usize) {
    karcher_mean_from(qs, weights, start, None)
}

/// The first and second moments of tangent vectors that one Karcher step needs:
/// `g = sum w v`, `S = sum w (v v' - |v|² I) / 12`, and the largest `|v|²`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct KarcherSums {
    g: Vector3<f64>,
    s: Matrix3<f64>,
    max_sq: f64,
}

impl KarcherSums {
    /// Empty sums.
    pub fn new() -> Self {
        KarcherSums {
            g: Vector3::zeros(),
            s: Matrix3::zeros(),
            max_sq: 0.0,
        }
    }

    /// Adds tangent vector `v` with weight `w`.
    #[inline]
    pub fn add(&mut self, w: f64, v: &Vector3<f64>) {
        let sq = v.norm_squared();
        self.g += w * v;
        self.s += (w / 12.0) * (v * v.transpose() - Matrix3::from_diagonal_element(sq));
        self.max_sq = self.max_sq.max(sq);
    }
}

impl Default for KarcherSums {
    fn default() -> Self {
        Self::new()
    }
}

/// [`karcher_mean`] given, when known, the sums of the logs at `start` (the first iteration's,
/// e.g. from an E-step that already took these logs).
///
/// Each step solves the linearized Karcher condition `sum_n w_n Log_{Exp(d) mu}(q_n) = 0`:
/// `Log(Exp(v) Exp(-d)) = v - J_r^-1(v) d + O(d²)` with `J_r^-1(v) ≈ I + [v]x / 2 + [v]x² / 12`
/// gives `d = inv(W I + [g]x / 2 + S) g` (W = sum w). This is Newton's method on the fixed point of
/// the classic iteration `d = g / W` (same mean, same 1e-12 stopping rule), and takes about half
/// its steps. When some `|v| > 1 rad` the step falls back to `g / W`.
pub(crate) fn karcher_mean_from(
    qs: &[UnitQuaternion<f64>],
    weights: &[f64],
    start: UnitQuaternion<f64>,
    first: Option<KarcherSums>,
) -> (UnitQuaternion<f64>, usize) {
    karcher_mean_until(qs, weights, start, first, &|| false)
}

/// [`karcher_mean_from`] that returns early (with the iterate reached so far) once `stop()` is
/// true; `stop` is asked before each pass over the samples. For cancellable EM fits.
pub(crate) fn karcher_mean_until(
    qs: &[UnitQuaternion<f64>],
    weights: &[f64],
    start: UnitQuaternion<f64>,
    first: Option<KarcherSums>,
    stop: &dyn Fn() -> bool,
) -> (UnitQuaternion<f64>, usize) {
    let total: f64 = weights.iter().sum();
    let mut mu = start;
    let mut known = first;
    for it in 1..=KARCHER_MAX_ITER {
        if known.is_none() && stop() {
            return (mu, it - 1);
        }
        let sums = known.take().unwrap_or_else(|| {
            let mu_inv = mu.inverse();
            let mut acc = KarcherSums::new();
            for (q, &w) in qs.iter().zip(weights) {
                if w != 0.0 {
                    acc.add(w, &log(&(q * mu_inv)));
                }
            }
            acc
        });
        let plain = sums.g / total;
        let step = if sums.max_sq <= 1.0 {
            let h = Matrix3::from_diagonal_element(total) + 0.5 * skew(&sums.g) + sums.s;
            h.lu().solve(&sums.g).unwrap_or(plain)
        } else {
            plain
        };
        mu = exp_at(&mu, &step);
        if step.norm() < KARCHER_TOL {
            return (mu, it);
        }
    }
    (mu, KARCHER_MAX_ITER)
}

/// A starting point for [`karcher_mean`] that does not depend on the data's signs: the normalized
/// weighted sum of the quaternions flipped into the hemisphere of the heaviest one.
pub fn chordal_mean(qs: &[UnitQuaternion<f64>], weights: &[f64]) -> UnitQuaternion<f64> {
    let Some(r) = (0..qs.len()).max_by(|&a, &b| weights[a].total_cmp(&weights[b])) else {
        return UnitQuaternion::identity();
    };
    let reference = qs[r].coords;
    let mut s = nalgebra::Vector4::zeros();
    for (q, &w) in qs.iter().zip(weights) {
        let c = q.coords;
        s += if c.dot(&reference) < 0.0 { -w } else { w } * c;
    }
    if s.norm() > 0.0 {
        UnitQuaternion::new_normalize(Quaternion::from(s))
    } else {
        qs[r]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_inverts_exp_at_every_scale_up_to_pi() {
        for &th in &[
            0.0,
            1e-12,
            1e-9,
            1e-6,
            1e-3,
            0.5,
            2.0,
            3.1,
            std::f64::consts::PI - 1e-9,
        ] {
            let v = Vector3::new(0.3, -0.5, 0.8).normalize() * th;
            let back = log(&exp(&v));
            assert!(
                (back - v).norm() <= 1e-15 * th.max(1.0) * 4.0,
                "{th}: {back} vs {v}"
            );
        }
    }

    #[test]
    fn the_small_angle_series_agrees_with_atan2_across_its_range() {
        for i in 0..=1000 {
            let th = 0.2533 * i as f64 / 1000.0; // up to the branch point and beyond
            let v = Vector3::new(0.6, -0.48, 0.64) * th;
            let q = exp(&v);
            let [x, y, z, w] = to_xyzw(&q);
            let s = (x * x + y * y + z * z).sqrt();
            let exact = if s > 0.0 { 2.0 * s.atan2(w) / s } else { 2.0 };
            let got = log(&q);
            assert!(
                (got - Vector3::new(x, y, z) * exact).norm() <= 4.0 * f64::EPSILON * th.max(1e-300),
                "{th}"
            );
        }
    }

    #[test]
    fn log_at_is_the_left_perturbation_and_ignores_signs() {
        let mu = exp(&Vector3::new(0.2, 0.4, -1.0));
        let xi = Vector3::new(-0.3, 0.1, 0.25);
        let q = exp_at(&mu, &xi);
        assert!((log_at(&mu, &q) - xi).norm() < 1e-14);
        let mq = UnitQuaternion::new_unchecked(-q.into_inner());
        assert!((log_at(&mu, &mq) - xi).norm() < 1e-14);
        assert_eq!(to_xyzw(&canonical(&mq)), to_xyzw(&canonical(&q)));
    }

    #[test]
    fn left_jacobian_inverse_matches_finite_differences() {
        for phi in [
            Vector3::new(0.3, -0.2, 0.5),
            Vector3::new(1e-6, 0.0, 2e-6),
            Vector3::new(0.0, 2.5, 0.4),
        ] {
            let j = left_jacobian_inv(&phi);
            for c in 0..3 {
                let mut e = Vector3::zeros();
                e[c] = 1e-6;
                let fd = (log(&(exp(&e) * exp(&phi))) - log(&(exp(&-e) * exp(&phi)))) / 2e-6;
                assert!(
                    (fd - j.column(c)).norm() < 1e-8,
                    "{phi} column {c}: {fd} vs {}",
                    j.column(c)
                );
            }
        }
    }

    #[test]
    fn karcher_mean_of_a_symmetric_pair_is_the_midpoint() {
        let mu = exp(&Vector3::new(0.1, 0.2, 0.3));
        let xi = Vector3::new(0.0, 0.0, 0.4);
        let qs = [exp_at(&mu, &xi), exp_at(&mu, &-xi)];
        let (m, it) = karcher_mean(&qs, &[1.0, 1.0], chordal_mean(&qs, &[1.0, 1.0]));
        assert!(angle_between(&m, &mu) < 1e-14 && it <= KARCHER_MAX_ITER);
    }

    #[test]
    fn the_newton_karcher_step_reaches_the_stationary_point_in_few_steps() {
        let mu0 = exp(&Vector3::new(0.3, -1.1, 0.4));
        let qs: Vec<_> = (0..40)
            .map(|i| {
                let a = i as f64;
                exp_at(
                    &mu0,
                    &(Vector3::new((1.3 * a).sin(), (0.7 * a).cos(), (2.1 * a).sin()) * 0.5),
                )
            })
            .collect();
        let w: Vec<f64> = (0..40).map(|i| 1.0 + (i % 3) as f64).collect();
        let (m, it) = karcher_mean(&qs, &w, qs[0]);
        let g = qs
            .iter()
            .zip(&w)
            .fold(Vector3::zeros(), |a, (q, w)| a + *w * log_at(&m, q));
        assert!(g.norm() < 1e-12 * w.iter().sum::<f64>(), "{g}");
        assert!(it <= 5, "{it} iterations");
    }

    #[test]
    fn quaternions_far_from_unit_norm_are_refused() {
        assert!(from_xyzw([0.0, 0.0, 0.0, 1.0005]).is_ok());
        let e = from_xyzw([0.0, 0.0, 0.0, 1.01]).unwrap_err().to_string();
        assert!(e.contains("norm 1.01"), "{e}");
        assert!(from_xyzw([f64::NAN, 0.0, 0.0, 1.0]).is_err());
    }
}
