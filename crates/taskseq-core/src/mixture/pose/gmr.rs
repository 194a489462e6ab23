//! Regression and products on R × R³ × S³ (docs/METHOD.md 7.3-7.4): manifold GMR on time
//! ([`PoseRegressor`]) and the weighted product of pose Gaussians by Gauss-Newton
//! ([`pose_product`], in precision form [`pose_product_precisions`]).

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

/// The activation-weighted product of Gaussians on R³ × S³ (docs/METHOD.md 7.4): minimizes
/// `sum_k pi_k |[p - mu_p,k; Log_{mu_q,k}(q)]|²_{inv(Sigma_k)}` by Gauss-Newton from the task with
/// the largest weight, stopping when the step is below 1e-12 (m and rad) or after
/// [`BLEND_MAX_ITER`] iterations. Returns the pose with `Sigma_bar = inv(sum_k pi_k inv(Sigma_k))`
/// and the iterations used. Tasks with weight 0 are skipped; when exactly one task is active its
/// Gaussian is returned unchanged (orientation made canonical, 0 iterations), as
/// [`crate::sequence::blend::gaussian_product`] does for positions.
pub fn pose_product(
    positions: &[Vector3<f64>],
    orientations: &[UnitQuaternion<f64>],
    covariances: &[Matrix6<f64>],
    weights: &[f64],
) -> Result<PoseGaussian> {
    let mut active = (0..weights.len()).filter(|&k| weights[k] > 0.0);
    if let (Some(k), None) = (active.next(), active.next()) {
        return Ok(PoseGaussian {
            position: positions[k],
            orientation: so3::canonical(&orientations[k]),
            covariance: covariances[k],
            iterations: 0,
        });
    }
    let mut precs = Vec::with_capacity(weights.len());
    for (k, (c, &w)) in covariances.iter().zip(weights).enumerate() {
        if w == 0.0 {
            precs.push(Matrix6::zeros());
            continue;
        }
        let p = c
            .cholesky()
            .map(|ch| ch.inverse())
            .ok_or_else(|| Error::NotPositiveDefinite {
                context: format!("pose covariance of task {k} in the blend"),
                hint: "increase the task's reg_covar or give demonstrations that vary".into(),
            })?;
        precs.push(p);
    }
    pose_product_precisions(positions, orientations, &precs, weights)
}

/// [`pose_product`] given the Gaussians' precisions instead of their covariances, so that a
/// Gaussian may leave a direction free (a zero block: a via-point without orientation). The
/// weighted precision sum must be positive definite; no single-Gaussian shortcut is taken.
pub fn pose_product_precisions(
    positions: &[Vector3<f64>],
    orientations: &[UnitQuaternion<f64>],
    precs: &[Matrix6<f64>],
    weights: &[f64],
) -> Result<PoseGaussian> {
    let mut lam = Matrix6::zeros();
    for (p, &w) in precs.iter().zip(weights) {
        if w != 0.0 {
            lam += w * p;
        }
    }
    let heaviest = (0..weights.len())
        .max_by(|&a, &b| weights[a].total_cmp(&weights[b]))
        .unwrap_or(0);
    let mut p = positions[heaviest];
    let mut q = orientations[heaviest];
    let sbar = lam
        .cholesky()
        .map(|ch| ch.inverse())
        .ok_or_else(|| Error::NotPositiveDefinite {
            context: "blended pose precision".into(),
            hint: "check the tasks' covariances".into(),
        })?;
    let sbar = 0.5 * (sbar + sbar.transpose());
    let mut iterations = 0;
    while iterations < BLEND_MAX_ITER {
        iterations += 1;
        let mut g = Vector6::zeros();
        for k in 0..weights.len() {
            if weights[k] == 0.0 {
                continue;
            }
            let dp = positions[k] - p;
            let dr = so3::log_at(&q, &orientations[k]);
            g += weights[k] * precs[k] * Vector6::new(dp[0], dp[1], dp[2], dr[0], dr[1], dr[2]);
        }
        let delta = sbar * g;
        p += delta.fixed_rows::<3>(0);
        q = so3::exp_at(&q, &delta.fixed_rows::<3>(3).into_owned());
        if delta.norm() < 1e-12 {
            break;
        }
    }
    Ok(PoseGaussian {
        position: p,
        orientation: so3::canonical(&q),
        covariance: sbar,
        iterations,
    })
}

/// Iteration cap of [`pose_product`].
pub const BLEND_MAX_ITER: usize = 30;
