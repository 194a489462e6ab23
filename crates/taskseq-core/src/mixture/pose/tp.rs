//! Task-parameterized pose mixtures (docs/METHOD.md 8.4): [`super::PoseGmm`]'s model on
//! R × R³ × S³ learned in several frames at once, as [`crate::mixture::gmm::tp`] does for
//! positions.
//!
//! Frame j sees a sample `(t, p, q)` as `(t, A_j' (p - b_j), q_{A_j}* ⊗ q)`. EM shares the
//! responsibilities across frames, `g_nh ∝ eta_h prod_j N(u_nh^(j) | 0, S_h^(j))` with `u` the
//! tangent vector of 7.2 in frame j; each frame's component is updated by 7.2's M-step (Karcher
//! mean of the orientation) from its own data. Reproduction maps every component to the base
//! frame, `mu_p = A mu_p^(j) + b`, `mu_q = q_A ⊗ mu_q^(j)`, `S = B S^(j) B'` with
//! `B = blockdiag(1, A, A)` (base-frame rotation vectors rotate with the frame), and multiplies
//! the frames' Gaussians by Gauss-Newton on R × R³ × S³ (7.4's product with the time coordinate).

use nalgebra::{DMatrix, DVector, Matrix6, UnitQuaternion, Vector3, Vector6};
use serde::{Deserialize, Serialize};

use super::{
    FLUSH_NATS, Matrix7, PoseData, PoseGmm, Vector7, init_embedding_matrix, mahalanobis_rot,
    mahalanobis_tp,
};
use crate::blend::pose::pose_product_precisions;
use crate::cancel::CancelToken;
use crate::error::{Error, Result};
use crate::math::frame::{FramePose, check_frame_count, check_frame_tracks};
use crate::math::gaussian::{LN_2PI, joint_from_conditional, time_conditional};
use crate::math::log_sum_exp;
use crate::math::so3;
use crate::mixture::em::{self, EmReport, EmSteps};
use crate::mixture::gmm::tp::{FramesProduct, shared_time_marginal};
use crate::mixture::gmm::{Data, GmmConfig, check_settings, initial_resp, refuse_euclidean_inits};

/// Iteration cap of the frames' Gauss-Newton product in [`TpPoseGmm::reproduce`].
pub const PRODUCT_MAX_ITER: usize = 50;

/// A task-parameterized mixture on R × R³ × S³: H components shared by J frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TpPoseGmm {
    frames: Vec<PoseGmm>,
    /// How [`TpPoseGmm::reproduce`] multiplies the frames.
    #[serde(default, skip_serializing_if = "FramesProduct::is_joint")]
    product: FramesProduct,
    #[serde(flatten)]
    fit: EmReport,
}

/// The samples seen from a frame: `(t, A' (p - b), q_A* ⊗ q)` per sample (a single pose holds for
/// every sample; the identity pose copies the data).
fn local(data: &PoseData, frame: &[FramePose]) -> PoseData {
    let pose = |i: usize| {
        if frame.len() == 1 {
            &frame[0]
        } else {
            &frame[i]
        }
    };
    PoseData {
        t: data.t.clone(),
        p: (0..data.len())
            .map(|i| {
                let f = pose(i);
                if f.is_identity() {
                    data.p[i]
                } else {
                    f.to_local(&data.p[i])
                }
            })
            .collect(),
        q: (0..data.len())
            .map(|i| {
                let f = pose(i);
                if f.is_identity() {
                    data.q[i]
                } else {
                    f.orientation_to_local(&data.q[i])
                }
            })
            .collect(),
    }
}

impl TpPoseGmm {
    /// A model from per-frame pose mixtures with the same number of components and the same
    /// weights (to 1e-12).
    pub fn from_frames(frames: Vec<PoseGmm>) -> Result<Self> {
        let Some(first) = frames.first() else {
            return Err(Error::invalid("frames", "needs at least one frame"));
        };
        for (j, g) in frames.iter().enumerate() {
            let h = first.weights.len();
            if g.weights.len() != h
                || g.weights
                    .iter()
                    .zip(&first.weights)
                    .any(|(a, b)| (a - b).abs() > 1e-12)
            {
                return Err(Error::invalid(
                    format!("frames[{j}]"),
                    format!(
                        "must have the {h} components and weights of frames[0]; the components are shared across frames"
                    ),
                ));
            }
        }
        Ok(TpPoseGmm {
            frames,
            product: FramesProduct::Joint,
            fit: EmReport::unfitted(),
        })
    }

    /// Fits H components by EM in every frame at once. `frames` holds J >= 1 frames, each with one
    /// pose per sample of `data` or a single constant pose. `config` is [`PoseGmm::fit`]'s; the
    /// initialization runs on the frames' embeddings side by side.
    pub fn fit(data: &PoseData, frames: &[Vec<FramePose>], config: &GmmConfig) -> Result<Self> {
        check_settings(config)?;
        refuse_euclidean_inits(config, "task-parameterized pose models")?;
        let (h, n) = (config.n_components, data.len());
        check_frame_tracks(frames, n)?;
        if n < h.max(2) {
            return Err(Error::Data(format!(
                "{n} pose samples cannot fit {h} components (need at least max(2, {h}))"
            )));
        }
        let locals: Vec<PoseData> = frames.iter().map(|f| local(data, f)).collect();
        let embeddings: Vec<nalgebra::DMatrix<f64>> =
            locals.iter().map(init_embedding_matrix).collect();
        let width = embeddings[0].ncols();
        let stacked = Data::new(&nalgebra::DMatrix::from_fn(
            n,
            width * locals.len(),
            |i, c| embeddings[c / width][(i, c % width)],
        ));
        let (frames, fit) = em::best_of(
            config.n_init,
            config,
            |rng| {
                let resp = initial_resp(&stacked, config, rng)?;
                locals
                    .iter()
                    .map(|d| {
                        let mut g = PoseGmm::empty(h);
                        g.m_step(d, &resp, None, config.reg_covar, 0, &config.cancel)?;
                        Ok(g)
                    })
                    .collect::<Result<Vec<_>>>()
            },
            |frames| {
                let mut steps = TpPoseSteps {
                    frames,
                    locals: &locals,
                    resp: vec![0.0; n * h],
                    rot: vec![vec![[0.0; 3]; n * h]; locals.len()],
                };
                em::iterate(&mut steps, config, "task-parameterized pose EM")
            },
        )?;
        let mut model = TpPoseGmm {
            frames,
            product: FramesProduct::Joint,
            fit,
        };
        for g in &mut model.frames {
            g.canonicalize();
        }
        Ok(model)
    }

    /// Shared responsibilities (flushed below `e^-FLUSH_NATS` as [`PoseGmm`]'s E-step does, but
    /// only after the frames' log-densities are summed) and every frame's rotation tangents;
    /// returns the mean log-likelihood.
    /// Returns early (the caller checks `cancel` and discards the result) once `cancel` is raised.
    fn e_step(
        frames: &[PoseGmm],
        locals: &[PoseData],
        resp: &mut [f64],
        rot: &mut [Vec<[f64; 3]>],
        cancel: &CancelToken,
    ) -> f64 {
        let (n, h) = (locals[0].len(), frames[0].weights.len());
        resp.iter_mut().for_each(|v| *v = 0.0);
        for (j, (g, d)) in frames.iter().zip(locals).enumerate() {
            if cancel.is_cancelled() {
                return f64::NAN;
            }
            let c: Vec<f64> = (0..h)
                .map(|k| {
                    let w = if j == 0 { g.weights[k].ln() } else { 0.0 };
                    w - 3.5 * LN_2PI - g.half_log_det[k]
                })
                .collect();
            let mu_inv: Vec<UnitQuaternion<f64>> = g.means_q.iter().map(|q| q.inverse()).collect();
            let mut y = [0.0; 7];
            for i in 0..n {
                if i % 4096 == 0 && cancel.is_cancelled() {
                    return f64::NAN;
                }
                for k in 0..h {
                    let dp = d.p[i] - g.means_p[k];
                    let u = [d.t[i] - g.means_t[k], dp[0], dp[1], dp[2]];
                    let r = so3::log(&(d.q[i] * mu_inv[k]));
                    rot[j][i * h + k] = [r[0], r[1], r[2]];
                    let m = mahalanobis_tp(&g.chol[k], &u, &mut y)
                        + mahalanobis_rot(&g.chol[k], &r, &mut y);
                    resp[i * h + k] += c[k] - 0.5 * m;
                }
            }
        }
        let mut total = 0.0;
        for row in resp.chunks_mut(h) {
            let lse = log_sum_exp(row);
            total += lse;
            row.iter_mut().for_each(|v| {
                let d = *v - lse;
                *v = if d < -FLUSH_NATS { 0.0 } else { d.exp() };
            });
        }
        total / n as f64
    }

    /// The model with its frames multiplied by `product` in [`TpPoseGmm::reproduce`].
    pub fn with_product(mut self, product: FramesProduct) -> Self {
        self.product = product;
        self
    }

    /// How [`TpPoseGmm::reproduce`] multiplies the frames.
    pub fn product(&self) -> FramesProduct {
        self.product
    }

    /// The pose mixture in the base frame for one pose per frame (in the model's frame order):
    /// each component's frame Gaussians mapped to the base frame and multiplied by Gauss-Newton.
    /// [`FramesProduct::Joint`]: from the first frame's mean (steps below 1e-12, or
    /// [`PRODUCT_MAX_ITER`]), the product's covariance `inv(sum_j inv(S_j))`;
    /// [`FramesProduct::Conditional`]: the frames' time conditionals multiplied (docs/METHOD.md
    /// 8.7). With one frame the mapped Gaussian is returned as is.
    pub fn reproduce(&self, poses: &[FramePose]) -> Result<PoseGmm> {
        check_frame_count(poses.len(), self.frames.len())?;
        let h = self.n_components();
        let (mut mt, mut mp, mut mq, mut cs) = (vec![], vec![], vec![], vec![]);
        for k in 0..h {
            let mapped: Vec<(f64, Vector3<f64>, UnitQuaternion<f64>, Matrix7)> = self
                .frames
                .iter()
                .zip(poses)
                .map(|(g, f)| map_to_base(g, k, f))
                .collect();
            let (t, p, q, c) = if mapped.len() == 1 {
                mapped[0]
            } else {
                match self.product {
                    FramesProduct::Joint => product7(&mapped),
                    FramesProduct::Conditional => conditional_product7(&mapped),
                }
                .map_err(|e| e.context(format!("component {k}")))?
            };
            mt.push(t);
            mp.push([p[0], p[1], p[2]]);
            mq.push(so3::to_xyzw(&so3::canonical(&q)));
            cs.push(c);
        }
        PoseGmm::from_params(self.frames[0].weights.clone(), mt, mp, mq, cs)
    }

    /// Number of components H.
    pub fn n_components(&self) -> usize {
        self.frames[0].weights.len()
    }

    /// Number of frames J.
    pub fn n_frames(&self) -> usize {
        self.frames.len()
    }

    /// Frame j's mixture, in that frame's coordinates.
    pub fn frame(&self, j: usize) -> &PoseGmm {
        &self.frames[j]
    }

    /// Whether EM met `tol` before `max_iter`.
    pub fn converged(&self) -> bool {
        self.fit.converged
    }

    /// EM iterations of the kept initialization.
    pub fn n_iter(&self) -> usize {
        self.fit.n_iter
    }

    /// Mean log-likelihood (of the product over frames) at the last E-step.
    pub fn lower_bound(&self) -> f64 {
        self.fit.lower_bound
    }

    /// The lower bound after each EM iteration of the kept initialization.
    pub fn lower_bound_history(&self) -> &[f64] {
        &self.fit.lower_bound_history
    }
}

/// Component k of `g` in the base frame: `(mu_t, A mu_p + b, q_A ⊗ mu_q, B S B')`.
fn map_to_base(
    g: &PoseGmm,
    k: usize,
    f: &FramePose,
) -> (f64, Vector3<f64>, UnitQuaternion<f64>, Matrix7) {
    let c = g.covariances[k];
    if f.is_identity() {
        return (g.means_t[k], g.means_p[k], g.means_q[k], c);
    }
    let mut b = Matrix7::identity();
    b.fixed_view_mut::<3, 3>(1, 1).copy_from(&f.rotation);
    b.fixed_view_mut::<3, 3>(4, 4).copy_from(&f.rotation);
    let c = b * c * b.transpose();
    (
        g.means_t[k],
        f.to_base(&g.means_p[k]),
        f.orientation_to_base(&g.means_q[k]),
        0.5 * (c + c.transpose()),
    )
}

/// The product of Gaussians on R × R³ × S³ (7.4 with the time coordinate): minimizes
/// `sum_j |[t_j - t; p_j - p; Log_q(q_j)]|²_{inv(S_j)}` by Gauss-Newton.
fn product7(
    parts: &[(f64, Vector3<f64>, UnitQuaternion<f64>, Matrix7)],
) -> Result<(f64, Vector3<f64>, UnitQuaternion<f64>, Matrix7)> {
    let precs = parts
        .iter()
        .enumerate()
        .map(|(j, part)| {
            part.3.cholesky().map(|ch| ch.inverse()).ok_or_else(|| {
                Error::not_positive_definite(
                    format!("covariance in frame {j}"),
                    "increase reg_covar",
                )
            })
        })
        .collect::<Result<Vec<Matrix7>>>()?;
    let lam: Matrix7 = precs.iter().sum();
    let sigma = lam.cholesky().map(|ch| ch.inverse()).ok_or_else(|| {
        Error::not_positive_definite("product of the frames' precisions", "increase reg_covar")
    })?;
    let sigma = 0.5 * (sigma + sigma.transpose());
    let (mut t, mut p, mut q) = (parts[0].0, parts[0].1, parts[0].2);
    for _ in 0..PRODUCT_MAX_ITER {
        let mut g = Vector7::zeros();
        for (part, prec) in parts.iter().zip(&precs) {
            let dp = part.1 - p;
            let dr = so3::log_at(&q, &part.2);
            g += prec * Vector7::from([part.0 - t, dp[0], dp[1], dp[2], dr[0], dr[1], dr[2]]);
        }
        let delta = sigma * g;
        t += delta[0];
        p += delta.fixed_rows::<3>(1);
        q = so3::exp_at(&q, &delta.fixed_rows::<3>(4).into_owned());
        if delta.norm() < 1e-12 {
            break;
        }
    }
    Ok((t, p, q, sigma))
}

/// The product of the frames' time conditionals on R × R³ × S³ (docs/METHOD.md 8.7): each
/// frame's `(p, q) | t` at the first frame's mean time `mu_t` (its mean moved along its slope,
/// the rotation by `Exp_q`), multiplied by 7.4's Gauss-Newton product, the slopes by the
/// product's precisions, and the joint Gaussian rebuilt with the first frame's time variance.
fn conditional_product7(
    parts: &[(f64, Vector3<f64>, UnitQuaternion<f64>, Matrix7)],
) -> Result<(f64, Vector3<f64>, UnitQuaternion<f64>, Matrix7)> {
    let (mu_t, s_tt) = (parts[0].0, parts[0].3[(0, 0)]);
    shared_time_marginal(
        &parts.iter().map(|p| p.0).collect::<Vec<_>>(),
        &parts.iter().map(|p| p.3[(0, 0)]).collect::<Vec<_>>(),
    )?;
    let (mut ps, mut qs, mut precs, mut slopes) = (vec![], vec![], vec![], vec![]);
    for (j, (t, p, q, c)) in parts.iter().enumerate() {
        let (b, cond) = time_conditional(&DMatrix::from_column_slice(7, 7, c.as_slice()));
        let b = Vector6::from_column_slice(b.as_slice());
        let dt = mu_t - t;
        ps.push(p + b.fixed_rows::<3>(0) * dt);
        qs.push(so3::exp_at(q, &(b.fixed_rows::<3>(3) * dt).into_owned()));
        let cond = Matrix6::from_column_slice(cond.as_slice());
        precs.push(cond.cholesky().map(|ch| ch.inverse()).ok_or_else(|| {
            Error::not_positive_definite(
                format!("the conditional (p, q) | t in frame {j}"),
                "increase reg_covar",
            )
        })?);
        slopes.push(b);
    }
    let ones = vec![1.0; parts.len()];
    let g = pose_product_precisions(&ps, &qs, &precs, &ones)?;
    let eta: Vector6<f64> = precs.iter().zip(&slopes).map(|(l, b)| l * b).sum();
    let b = g.covariance * eta;
    let joint = joint_from_conditional(
        s_tt,
        &DVector::from_column_slice(b.as_slice()),
        &DMatrix::from_column_slice(6, 6, g.covariance.as_slice()),
    );
    Ok((
        mu_t,
        g.position,
        g.orientation,
        Matrix7::from_column_slice(joint.as_slice()),
    ))
}

/// One EM run of a [`TpPoseGmm`]: its frames' mixtures, each frame's data, the shared
/// responsibilities and every frame's rotation tangents.
struct TpPoseSteps<'a> {
    frames: &'a mut [PoseGmm],
    locals: &'a [PoseData],
    resp: Vec<f64>,
    rot: Vec<Vec<[f64; 3]>>,
}

impl EmSteps<GmmConfig> for TpPoseSteps<'_> {
    fn e_step(&mut self, config: &GmmConfig) -> f64 {
        TpPoseGmm::e_step(
            self.frames,
            self.locals,
            &mut self.resp,
            &mut self.rot,
            &config.cancel,
        )
    }

    fn m_step(&mut self, config: &GmmConfig, iter: usize) -> Result<()> {
        for ((g, d), r) in self.frames.iter_mut().zip(self.locals).zip(&self.rot) {
            g.m_step(
                d,
                &self.resp,
                Some(r),
                config.reg_covar,
                iter,
                &config.cancel,
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mixture::gmm::InitMethod;
    use crate::mixture::pose::PoseRegressor;

    /// Reaches that end at an object frame turned about z, the hand turning with it.
    fn reaches() -> (PoseData, Vec<FramePose>) {
        let (mut t, mut p, mut q, mut obj) = (vec![], vec![], vec![], vec![]);
        for m in 0..4 {
            let f = FramePose::new(
                Vector3::new(0.3 + 0.03 * m as f64, -0.1 + 0.07 * m as f64, 0.1),
                so3::exp(&Vector3::new(0.0, 0.0, 0.3 * m as f64)),
            );
            for i in 0..80 {
                let s = i as f64 / 79.0;
                let u = (s / 0.7).min(1.0);
                let w = u * u * (3.0 - 2.0 * u);
                let local_p = Vector3::new(-0.1 * (1.0 - s), 0.0, 0.05 * (1.0 - s));
                let start = Vector3::new(0.0, 0.0, 0.2);
                let local_q = so3::exp(&Vector3::new(0.2 * (1.0 - s), 0.0, 0.0));
                let start_q = so3::exp(&Vector3::new(0.0, 0.4, 0.0));
                let qb = so3::exp(&(so3::log_at(&start_q, &f.orientation_to_base(&local_q)) * w))
                    * start_q;
                t.push(s);
                let pb = start * (1.0 - w) + f.to_base(&local_p) * w;
                p.push([pb[0], pb[1], pb[2]]);
                q.push(so3::to_xyzw(&qb));
                obj.push(f);
            }
        }
        (PoseData::new(t, p, q).unwrap(), obj)
    }

    fn config() -> GmmConfig {
        GmmConfig {
            n_components: 4,
            init: InitMethod::Time,
            reg_covar: 1e-8,
            ..Default::default()
        }
    }

    #[test]
    fn one_base_frame_is_the_plain_pose_gmm() {
        let (data, _) = reaches();
        let tp = TpPoseGmm::fit(&data, &[vec![FramePose::identity()]], &config()).unwrap();
        let plain = PoseGmm::fit(&data, &config()).unwrap();
        let g = tp.reproduce(&[FramePose::identity()]).unwrap();
        assert_eq!(tp.n_iter(), plain.n_iter());
        for k in 0..4 {
            assert!((g.weights[k] - plain.weights[k]).abs() < 1e-9);
            assert!((g.means_p[k] - plain.means_p[k]).norm() < 1e-9);
            assert!(so3::angle_between(&g.means_q[k], &plain.means_q[k]) < 1e-9);
            assert!((g.covariances[k] - plain.covariances[k]).abs().max() < 1e-9);
        }
    }

    #[test]
    fn a_rigid_motion_of_every_frame_moves_the_reproduction_and_the_hand_turns_with_the_object() {
        let (data, obj) = reaches();
        let frames = vec![vec![FramePose::identity()], obj];
        let tp = TpPoseGmm::fit(&data, &frames, &config()).unwrap();
        let new_obj = FramePose::new(
            Vector3::new(0.33, 0.0, 0.1),
            so3::exp(&Vector3::new(0.0, 0.0, 0.45)),
        );
        let g = tp.reproduce(&[FramePose::identity(), new_obj]).unwrap();
        let r = so3::exp(&Vector3::new(0.2, -0.5, 0.9));
        let c = Vector3::new(0.4, -0.3, 0.2);
        let mv = |f: &FramePose| FramePose::new(r * f.position + c, r * f.orientation);
        let moved = tp
            .reproduce(&[mv(&FramePose::identity()), mv(&new_obj)])
            .unwrap();
        let rm = r.to_rotation_matrix().into_inner();
        let mut b = Matrix7::identity();
        b.fixed_view_mut::<3, 3>(1, 1).copy_from(&rm);
        b.fixed_view_mut::<3, 3>(4, 4).copy_from(&rm);
        for k in 0..4 {
            assert!((moved.means_t[k] - g.means_t[k]).abs() < 1e-9);
            assert!((moved.means_p[k] - (rm * g.means_p[k] + c)).norm() < 1e-9);
            assert!(so3::angle_between(&moved.means_q[k], &(r * g.means_q[k])) < 1e-9);
            assert!(
                (moved.covariances[k] - b * g.covariances[k] * b.transpose())
                    .abs()
                    .max()
                    < 1e-9
            );
        }
        // At t = 1 the hand is on the new object, turned as the object is.
        let end = PoseRegressor::new(&g).predict(1.0).unwrap();
        assert!(
            (end.position - new_obj.position).norm() < 5e-3,
            "{}",
            end.position
        );
        assert!(so3::angle_between(&end.orientation, &new_obj.orientation) < 0.02);
    }
}
