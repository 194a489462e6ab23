//! Regression on R × R³ × S³ (docs/METHOD.md 7.3): manifold GMR on time ([`PoseRegressor`]).
//! The weighted product of pose Gaussians lives with the other blends in
//! [`crate::blend::pose`].

use super::*;

/// A Gaussian on R³ × S³: a mean pose and its 6×6 covariance in the tangent space at the mean (a
/// regression's result at one time, or a blend's at one step).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseGaussian {
    /// Mean position.
    pub position: Vector3<f64>,
    /// Mean orientation (`qw >= 0`).
    pub orientation: UnitQuaternion<f64>,
    /// Covariance on `[position; rotation vector at the mean]`.
    pub covariance: Matrix6<f64>,
    /// Iterations used for the mean (Karcher for a regression, Gauss-Newton for a blend).
    pub iterations: usize,
}

#[derive(Debug, Clone)]
struct Conditioned {
    ln_norm: f64,
    mu_t: f64,
    var_t: f64,
    mu_p: Vector3<f64>,
    mu_q: UnitQuaternion<f64>,
    gain: Vector6<f64>,
    cov: Matrix6<f64>,
}

/// Gaussian mixture regression of a [`PoseGmm`] on time (docs/METHOD.md 7.3).
#[derive(Debug, Clone)]
pub struct PoseRegressor {
    parts: Vec<Conditioned>,
}

impl PoseRegressor {
    /// Conditions every component on t once.
    pub fn new(gmm: &PoseGmm) -> Self {
        let parts = (0..gmm.n_components())
            .map(|k| {
                let s = &gmm.covariances[k];
                let var_t = s[(0, 0)];
                let s_ot = Vector6::from_fn(|i, _| s[(i + 1, 0)]);
                let gain = s_ot / var_t;
                let s_oo = Matrix6::from_fn(|i, j| s[(i + 1, j + 1)]);
                let cov = s_oo - gain * s_ot.transpose();
                Conditioned {
                    ln_norm: gmm.weights[k].ln() - 0.5 * (LN_2PI + var_t.ln()),
                    mu_t: gmm.means_t[k],
                    var_t,
                    mu_p: gmm.means_p[k],
                    mu_q: gmm.means_q[k],
                    gain,
                    cov: 0.5 * (cov + cov.transpose()),
                }
            })
            .collect();
        PoseRegressor { parts }
    }

    /// The mean pose and 6×6 covariance at time `t` (finite).
    pub fn predict(&self, t: f64) -> Result<PoseGaussian> {
        if !t.is_finite() {
            return Err(Error::invalid(
                "t",
                format!("query time must be finite, got {t}"),
            ));
        }
        let lw: Vec<f64> = self
            .parts
            .iter()
            .map(|c| c.ln_norm - 0.5 * (t - c.mu_t).powi(2) / c.var_t)
            .collect();
        let lse = log_sum_exp(&lw);
        let w: Vec<f64> = lw.iter().map(|l| (l - lse).exp()).collect();
        let mut ps = Vec::with_capacity(self.parts.len());
        let mut qs = Vec::with_capacity(self.parts.len());
        let mut p = Vector3::zeros();
        for (c, &wk) in self.parts.iter().zip(&w) {
            let m = c.gain * (t - c.mu_t);
            let pk = c.mu_p + m.fixed_rows::<3>(0);
            p += wk * pk;
            ps.push(pk);
            qs.push(so3::exp_at(&c.mu_q, &m.fixed_rows::<3>(3).into_owned()));
        }
        let heaviest = (0..w.len())
            .max_by(|&a, &b| w[a].total_cmp(&w[b]))
            .unwrap_or(0);
        let (q, iterations) = so3::karcher_mean(&qs, &w, qs[heaviest]);
        let mut cov = Matrix6::zeros();
        for (k, c) in self.parts.iter().enumerate() {
            if w[k] == 0.0 {
                continue;
            }
            let dr = so3::log_at(&q, &qs[k]);
            let mut tr = Matrix6::identity();
            tr.fixed_view_mut::<3, 3>(3, 3)
                .copy_from(&so3::left_jacobian_inv(&dr));
            let dv = Vector6::new(
                ps[k][0] - p[0],
                ps[k][1] - p[1],
                ps[k][2] - p[2],
                dr[0],
                dr[1],
                dr[2],
            );
            cov += w[k] * (tr * c.cov * tr.transpose() + dv * dv.transpose());
        }
        Ok(PoseGaussian {
            position: p,
            orientation: so3::canonical(&q),
            covariance: 0.5 * (cov + cov.transpose()),
            iterations,
        })
    }
}
