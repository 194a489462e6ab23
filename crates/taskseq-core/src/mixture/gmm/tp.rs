//! Task-parameterized GMMs (docs/METHOD.md 8; Calinon, "A tutorial on task-parameterized
//! movement learning and retrieval", 2016): one mixture learned in several frames at once, whose
//! components are shared across the frames, and its reproduction for new frame poses.
//!
//! Each sample `[t, p]` (time, hand position in the base frame) is seen from every frame j as
//! `z^(j) = [t, A_j' (p - b_j)]`, with the frame's pose `(A_j, b_j)` at that sample. EM keeps one
//! responsibility per sample and component, `g_nh ∝ eta_h prod_j N(z_n^(j) | mu_h^(j), S_h^(j))`,
//! and updates each frame's Gaussians from that frame's data with the shared responsibilities
//! (scikit-learn's M-step, `reg_covar` on every diagonal). Reproduction maps every component's
//! frame Gaussians to the base frame, `mu = B_j mu^(j) + c_j`, `S = B_j S^(j) B_j'` with
//! `B_j = blockdiag(1, A_j)`, `c_j = [0; b_j]`, and multiplies them in precision form: a plain
//! [`Gmm`] on `[t, p]`, which GMR conditions on time as before.
//!
//! ```
//! use taskseq_core::math::frame::FramePose;
//! use taskseq_core::mixture::gmm::GmmConfig;
//! use taskseq_core::mixture::gmm::tp::{TpData, TpGmm};
//!
//! // Two demonstrations of a reach to an object, each with the object's frame.
//! let (mut t, mut x, mut object) = (Vec::new(), Vec::new(), Vec::new());
//! for (m, b) in [[0.3, 0.0, 0.1], [0.3, 0.2, 0.1]].into_iter().enumerate() {
//!     for i in 0..50 {
//!         let s = i as f64 / 49.0;
//!         t.push(s);
//!         // From the origin to 1 cm above the object, with a little variation.
//!         x.push([s * b[0], s * b[1] + 0.002 * m as f64 * s * (1.0 - s), s * (b[2] + 0.01)]);
//!         object.push(FramePose::from_xyzw(b, [0.0, 0.0, 0.0, 1.0])?);
//!     }
//! }
//! let data = TpData::new(t, x, vec![object])?;
//! let config = GmmConfig { n_components: 2, reg_covar: 1e-6, ..Default::default() };
//! let model = TpGmm::fit(&data, &config)?;
//! // For an object 10 cm further along y, the reaching end moves with it.
//! let moved = model.reproduce(&[FramePose::from_xyzw([0.3, 0.3, 0.1], [0.0, 0.0, 0.0, 1.0])?])?;
//! assert_eq!(moved.dim(), 4);
//! # Ok::<(), taskseq_core::Error>(())
//! ```

use nalgebra::{DMatrix, DVector, Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use super::{
    Data, Gmm, GmmConfig, Scratch, check_settings, estimate_parameters, initial_resp,
    precision_cholesky, refuse_euclidean_inits, validate_data,
};
use crate::error::{Error, Result};
use crate::math::frame::{FramePose, check_frame_count, check_frame_tracks};
use crate::math::gaussian::{joint_from_conditional, precision_product, time_conditional};
use crate::mixture::em::{self, EmReport, EmSteps};

/// The data of a task-parameterized fit: times, hand positions in the base frame, and per frame
/// its pose at every sample (a frame given by one pose is constant).
#[derive(Debug, Clone, PartialEq)]
pub struct TpData {
    t: Vec<f64>,
    x: Vec<[f64; 3]>,
    frames: Vec<Vec<FramePose>>,
}

impl TpData {
    /// `t` (n), `x` (n positions in the base frame) and `frames` (J >= 1 frames, each n poses or a
    /// single constant pose). Lengths that do not match are an error.
    pub fn new(t: Vec<f64>, x: Vec<[f64; 3]>, frames: Vec<Vec<FramePose>>) -> Result<Self> {
        let n = t.len();
        if x.len() != n {
            return Err(Error::invalid(
                "x",
                format!("{} positions for {n} times", x.len()),
            ));
        }
        check_frame_tracks(&frames, n)?;
        Ok(TpData { t, x, frames })
    }

    /// Number of samples n.
    pub fn len(&self) -> usize {
        self.t.len()
    }

    /// True when there are no samples.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }

    /// Number of frames J.
    pub fn n_frames(&self) -> usize {
        self.frames.len()
    }

    /// The samples seen from frame j, n x 4: `[t, A_j' (x - b_j)]` (the base frame's identity
    /// pose copies `x` unchanged).
    pub fn local(&self, j: usize) -> DMatrix<f64> {
        let f = &self.frames[j];
        let mut z = DMatrix::zeros(self.len(), 4);
        for i in 0..self.len() {
            let pose = if f.len() == 1 { &f[0] } else { &f[i] };
            z[(i, 0)] = self.t[i];
            let p = Vector3::from(self.x[i]);
            let l = if pose.is_identity() {
                p
            } else {
                pose.to_local(&p)
            };
            for a in 0..3 {
                z[(i, 1 + a)] = l[a];
            }
        }
        z
    }
}

/// How a task-parameterized model's reproduction combines a component's J frame Gaussians
/// (docs/METHOD.md 8.7); `tasks[].gmm.frames_product` in a schedule.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FramesProduct {
    /// The product of the joint Gaussians on time and space (Calinon's; the default). Its time
    /// marginal is narrower than the frames' and leans to where the frames agree, so where they
    /// disagree GMR can switch between components within a fraction of their time span.
    #[default]
    Joint,
    /// The product of the frames' time conditionals, under the time marginal the frames share:
    /// the same reproduction at each component's mean time, with GMR's time weights untouched.
    Conditional,
}

impl FramesProduct {
    /// Whether this is the default, [`FramesProduct::Joint`] (which is not serialized).
    pub fn is_joint(&self) -> bool {
        *self == FramesProduct::Joint
    }
}

/// A task-parameterized mixture: H components shared by J frames, each frame holding one
/// Gaussian per component over `[t, p^(j)]` (time, position in the frame's coordinates).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TpGmm {
    /// Per frame, its mixture (all with the same weights).
    frames: Vec<Gmm>,
    /// How [`TpGmm::reproduce`] multiplies the frames.
    #[serde(default, skip_serializing_if = "FramesProduct::is_joint")]
    product: FramesProduct,
    #[serde(flatten)]
    fit: EmReport,
}

impl TpGmm {
    /// A model from per-frame mixtures over `[t, x, y, z]` with the same number of components
    /// and the same weights (to 1e-12).
    pub fn from_frames(frames: Vec<Gmm>) -> Result<Self> {
        let Some(first) = frames.first() else {
            return Err(Error::invalid("frames", "needs at least one frame"));
        };
        for (j, g) in frames.iter().enumerate() {
            if g.dim() != 4 || g.n_components() != first.n_components() {
                return Err(Error::invalid(
                    format!("frames[{j}]"),
                    format!(
                        "has {} components over {} dimensions; every frame needs {} over 4 (t, x, y, z)",
                        g.n_components(),
                        g.dim(),
                        first.n_components()
                    ),
                ));
            }
            if (g.weights() - first.weights()).amax() > 1e-12 {
                return Err(Error::invalid(
                    format!("frames[{j}].weights"),
                    "differ from frames[0].weights; the components are shared across frames",
                ));
            }
        }
        Ok(TpGmm {
            frames,
            product: FramesProduct::Joint,
            fit: EmReport::unfitted(),
        })
    }

    /// Fits H components by EM in every frame at once (see the module docs). `config` is the
    /// plain model's: `n_components`, `reg_covar`, `tol`, `max_iter`, `n_init`, `init` (on the
    /// samples stacked across frames, `[z^(1), ..., z^(J)]`; `time` bins the time column) and
    /// `seed`. The Euclidean `weights_init`, `means_init` and `precisions_init` are refused.
    pub fn fit(data: &TpData, config: &GmmConfig) -> Result<Self> {
        check_settings(config)?;
        refuse_euclidean_inits(config, "task-parameterized models")?;
        let h = config.n_components;
        let locals: Vec<DMatrix<f64>> = (0..data.n_frames()).map(|j| data.local(j)).collect();
        for z in &locals {
            validate_data(z, h)?;
        }
        let n = data.len();
        let stacked = DMatrix::from_fn(n, 4 * locals.len(), |i, c| locals[c / 4][(i, c % 4)]);
        let stacked = Data::new(&stacked);
        let datas: Vec<Data> = locals.iter().map(Data::new).collect();
        let (frames, fit) = em::best_of(
            config.n_init,
            config,
            |rng| {
                let resp = initial_resp(&stacked, config, rng)?;
                let mut w = DMatrix::zeros(n, 4);
                datas
                    .iter()
                    .map(|d| {
                        let (nk, m, c) = estimate_parameters(d, &resp, h, config.reg_covar, &mut w);
                        initial_frame(nk / n as f64, m, c)
                    })
                    .collect::<Result<Vec<_>>>()
            },
            |frames| {
                let mut steps = TpSteps {
                    frames,
                    datas: &datas,
                    resp: vec![0.0; n * h],
                    scratch: Scratch::new(n, 4, h),
                    total: DMatrix::zeros(n, h),
                };
                em::iterate(&mut steps, config, "task-parameterized EM")
            },
        )?;
        Ok(TpGmm {
            frames,
            product: FramesProduct::Joint,
            fit,
        })
    }

    /// Shared responsibilities into `resp` (n x H, row-major) from
    /// `ln eta_h + sum_j ln N(z^(j) | mu_h^(j), S_h^(j))`; returns the mean log-likelihood.
    fn e_step(
        frames: &[Gmm],
        datas: &[Data],
        resp: &mut [f64],
        scratch: &mut Scratch,
        total: &mut DMatrix<f64>,
    ) -> f64 {
        let (n, h) = (datas[0].n, frames[0].n_components());
        total.fill(0.0);
        for (j, (g, d)) in frames.iter().zip(datas).enumerate() {
            // log_prob_into adds ln eta_h in every frame; keep it once.
            g.log_prob_into(&d.cols, &mut scratch.lp, &mut scratch.y);
            for k in 0..h {
                let lw = if j == 0 { 0.0 } else { g.weights[k].ln() };
                for i in 0..n {
                    total[(i, k)] += scratch.lp[(i, k)] - lw;
                }
            }
        }
        let mut sum_ll = 0.0;
        for i in 0..n {
            let r = &mut resp[i * h..(i + 1) * h];
            let mut m = f64::NEG_INFINITY;
            for k in 0..h {
                r[k] = total[(i, k)];
                m = m.max(r[k]);
            }
            let mut s = 0.0;
            for v in r.iter_mut() {
                *v = (*v - m).exp();
                s += *v;
            }
            sum_ll += m + s.ln();
            r.iter_mut().for_each(|v| *v /= s);
        }
        sum_ll / n as f64
    }

    /// The model with its frames multiplied by `product` in [`TpGmm::reproduce`].
    pub fn with_product(mut self, product: FramesProduct) -> Self {
        self.product = product;
        self
    }

    /// How [`TpGmm::reproduce`] multiplies the frames.
    pub fn product(&self) -> FramesProduct {
        self.product
    }

    /// The mixture in the base frame for new frame poses (one per frame, in the model's frame
    /// order): per component, each frame's Gaussian mapped to the base frame and the J Gaussians
    /// multiplied. [`FramesProduct::Joint`]: `S = inv(sum_j inv(S_j))`,
    /// `mu = S sum_j inv(S_j) mu_j`; [`FramesProduct::Conditional`]: docs/METHOD.md 8.7. With one
    /// frame the mapped Gaussian is returned as is (for the identity pose: the frame's mixture
    /// unchanged).
    pub fn reproduce(&self, poses: &[FramePose]) -> Result<Gmm> {
        check_frame_count(poses.len(), self.frames.len())?;
        let h = self.n_components();
        let mut means = DMatrix::zeros(h, 4);
        let mut covs = Vec::with_capacity(h);
        for k in 0..h {
            let mapped: Vec<(DVector<f64>, DMatrix<f64>)> = self
                .frames
                .iter()
                .zip(poses)
                .map(|(g, pose)| map_to_base(g, k, pose))
                .collect();
            let (mu, sigma) = if mapped.len() == 1 {
                mapped.into_iter().next().expect("one frame")
            } else {
                let (m, c): (Vec<_>, Vec<_>) = mapped.into_iter().unzip();
                let what = |j: usize| format!("component {k} in frame {j}");
                let what_product = format!("product of component {k}");
                match self.product {
                    FramesProduct::Joint => {
                        precision_product(&m, &c, &vec![1.0; m.len()], &what, &what_product)?
                    }
                    FramesProduct::Conditional => conditional_product(
                        &m,
                        &c,
                        &|j| format!("the conditional y | t of component {k} in frame {j}"),
                        &what_product,
                    )?,
                }
            };
            means.set_row(k, &mu.transpose());
            covs.push(sigma);
        }
        Gmm::from_params(self.weights().clone(), means, covs)
    }

    /// Number of components H.
    pub fn n_components(&self) -> usize {
        self.frames[0].n_components()
    }

    /// Number of frames J.
    pub fn n_frames(&self) -> usize {
        self.frames.len()
    }

    /// The shared component weights.
    pub fn weights(&self) -> &DVector<f64> {
        self.frames[0].weights()
    }

    /// Frame j's mixture over `[t, p^(j)]`, in that frame's coordinates.
    pub fn frame(&self, j: usize) -> &Gmm {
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

/// One EM run of a [`TpGmm`]: its frames' mixtures, each frame's data, and the workspaces.
struct TpSteps<'a> {
    frames: &'a mut [Gmm],
    datas: &'a [Data],
    resp: Vec<f64>,
    scratch: Scratch,
    total: DMatrix<f64>,
}

impl EmSteps<GmmConfig> for TpSteps<'_> {
    fn e_step(&mut self, _config: &GmmConfig) -> f64 {
        TpGmm::e_step(
            self.frames,
            self.datas,
            &mut self.resp,
            &mut self.scratch,
            &mut self.total,
        )
    }

    fn m_step(&mut self, config: &GmmConfig, iter: usize) -> Result<()> {
        let h = self.frames[0].n_components();
        for (g, d) in self.frames.iter_mut().zip(self.datas) {
            let (nk, m, c) =
                estimate_parameters(d, &self.resp, h, config.reg_covar, &mut self.scratch.w);
            g.set_parameters(nk, m, c, iter)?;
        }
        Ok(())
    }
}

/// Component k of frame mixture `g`, mapped to the base frame by `pose`.
fn map_to_base(g: &Gmm, k: usize, pose: &FramePose) -> (DVector<f64>, DMatrix<f64>) {
    let mu = g.means().row(k).transpose();
    let s = &g.covariances()[k];
    if pose.is_identity() {
        return (mu, s.clone());
    }
    let a: &Matrix3<f64> = &pose.rotation;
    let mut b = DMatrix::<f64>::identity(4, 4);
    b.view_mut((1, 1), (3, 3)).copy_from(a);
    let mut m = &b * mu;
    for i in 0..3 {
        m[1 + i] += pose.position[i];
    }
    let c = &b * s * b.transpose();
    (m, (&c + c.transpose()) * 0.5)
}

/// The product of the frames' time conditionals (docs/METHOD.md 8.7) of one component mapped to
/// the base frame: each frame's `y | t` at the first frame's mean time `mu_t`, multiplied in
/// precision form (mean and covariance), their slopes by the same precisions, and the joint
/// Gaussian rebuilt with the first frame's time variance.
fn conditional_product(
    means: &[DVector<f64>],
    covs: &[DMatrix<f64>],
    what: &dyn Fn(usize) -> String,
    what_product: &str,
) -> Result<(DVector<f64>, DMatrix<f64>)> {
    let (mu_t, s_tt) = (means[0][0], covs[0][(0, 0)]);
    shared_time_marginal(
        &means.iter().map(|m| m[0]).collect::<Vec<_>>(),
        &covs.iter().map(|c| c[(0, 0)]).collect::<Vec<_>>(),
    )?;
    let n = means[0].len() - 1;
    let (mut at, mut slopes, mut conds) = (vec![], vec![], vec![]);
    for (m, c) in means.iter().zip(covs) {
        let (b, cond) = time_conditional(c);
        at.push(m.rows(1, n) + &b * (mu_t - m[0]));
        slopes.push(b);
        conds.push(cond);
    }
    let ones = vec![1.0; means.len()];
    let (y, cond) = precision_product(&at, &conds, &ones, what, what_product)?;
    let (b, _) = precision_product(&slopes, &conds, &ones, what, what_product)?;
    let mut mu = DVector::zeros(n + 1);
    mu[0] = mu_t;
    mu.rows_mut(1, n).copy_from(&y);
    Ok((mu, joint_from_conditional(s_tt, &b, &cond)))
}

/// The conditional product's premise (docs/METHOD.md 8.7): every frame's component has the
/// first frame's time mean and variance (to 1e-9 relative), as EM gives them (time is not
/// transformed). Frames put together otherwise (`from_frames`) are refused.
pub(crate) fn shared_time_marginal(means_t: &[f64], vars_t: &[f64]) -> Result<()> {
    let (m0, v0) = (means_t[0], vars_t[0]);
    for (j, (&m, &v)) in means_t.iter().zip(vars_t).enumerate().skip(1) {
        if (m - m0).abs() > 1e-9 * m0.abs().max(1.0) || (v - v0).abs() > 1e-9 * v0.abs() {
            return Err(Error::invalid(
                format!("frames[{j}]"),
                format!(
                    "its time mean {m} and variance {v} differ from frames[0]'s ({m0}, {v0}); the \
                     conditional product multiplies frames that share their time marginal, as a \
                     task-parameterized fit gives them"
                ),
            ));
        }
    }
    Ok(())
}

/// A frame's mixture from the initial M-step (scikit-learn's `_initialize`: weights `nk / n`).
fn initial_frame(
    weights: DVector<f64>,
    means: DMatrix<f64>,
    covs: Vec<DMatrix<f64>>,
) -> Result<Gmm> {
    let h = weights.len();
    let mut precisions_chol = Vec::with_capacity(h);
    let mut log_det_prec_chol = Vec::with_capacity(h);
    for (k, c) in covs.iter().enumerate() {
        let (p, ld) = precision_cholesky(c, k, || {
            format!("task-parameterized GMM component {k} of {h} (initialization)")
        })?;
        precisions_chol.push(p);
        log_det_prec_chol.push(ld);
    }
    Ok(Gmm {
        weights,
        means,
        covariances: covs,
        precisions_chol,
        log_det_prec_chol,
        fit: EmReport::unfitted(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::so3;
    use crate::mixture::gmm::InitMethod;

    /// Demonstrations of a reach from a fixed start to an object frame that moves (and turns
    /// about z) from demonstration to demonstration.
    fn reaches() -> (TpData, Vec<FramePose>) {
        let (mut t, mut x, mut obj, mut poses) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for m in 0..4 {
            let b = Vector3::new(0.3 + 0.03 * m as f64, -0.1 + 0.07 * m as f64, 0.1);
            let pose = FramePose::new(b, so3::exp(&Vector3::new(0.0, 0.0, 0.3 * m as f64)));
            poses.push(pose);
            for i in 0..80 {
                let s = i as f64 / 79.0;
                // Approach along the object's own x axis, ending on it.
                let local = Vector3::new(
                    -0.1 * (1.0 - s),
                    0.01 * (m as f64 - 1.5) * s * (1.0 - s),
                    0.05 * (1.0 - s),
                );
                let start = Vector3::new(0.0, 0.0, 0.2);
                // Blended from the start into the object's frame, all in it from s = 0.7 on.
                let u = (s / 0.7).min(1.0);
                let w = u * u * (3.0 - 2.0 * u);
                let p = start * (1.0 - w) + pose.to_base(&local) * w;
                t.push(s);
                x.push([p[0], p[1], p[2]]);
                obj.push(pose);
            }
        }
        let n = t.len();
        let base = vec![FramePose::identity(); n];
        (TpData::new(t, x, vec![base, obj]).unwrap(), poses)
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
    fn one_base_frame_is_the_plain_gmm() {
        let (data, _) = reaches();
        let base_only = TpData::new(
            data.t.clone(),
            data.x.clone(),
            vec![vec![FramePose::identity()]],
        )
        .unwrap();
        let tp = TpGmm::fit(&base_only, &config()).unwrap();
        let plain = Gmm::fit(&data.local(0), &config()).unwrap();
        let g = tp.reproduce(&[FramePose::identity()]).unwrap();
        assert_eq!(tp.n_iter(), plain.n_iter());
        assert!((g.weights() - plain.weights()).amax() < 1e-9);
        assert!((g.means() - plain.means()).amax() < 1e-9);
        for k in 0..4 {
            assert!((&g.covariances()[k] - &plain.covariances()[k]).amax() < 1e-9);
        }
        assert!((tp.lower_bound() - plain.lower_bound()).abs() < 1e-9);
    }

    #[test]
    fn the_conditional_product_keeps_the_time_marginal_and_multiplies_the_conditionals() {
        let (data, _) = reaches();
        let tp = TpGmm::fit(&data, &config())
            .unwrap()
            .with_product(FramesProduct::Conditional);
        let new_obj = FramePose::new(
            Vector3::new(0.36, 0.05, 0.1),
            so3::exp(&Vector3::new(0.0, 0.0, 0.3)),
        );
        let poses = [FramePose::identity(), new_obj];
        let g = tp.reproduce(&poses).unwrap();
        let joint = tp
            .clone()
            .with_product(FramesProduct::Joint)
            .reproduce(&poses)
            .unwrap();
        for k in 0..4 {
            let mapped: Vec<_> = (0..2)
                .map(|j| map_to_base(tp.frame(j), k, &poses[j]))
                .collect();
            let s = &g.covariances()[k];
            assert_eq!(g.means()[(k, 0)], mapped[0].0[0]);
            assert_eq!(s[(0, 0)], mapped[0].1[(0, 0)]);
            // y | t of the product at a time away from the mean: the frames' conditionals multiplied.
            let t = mapped[0].0[0] + 0.1;
            let cond = |m: &DVector<f64>, c: &DMatrix<f64>| {
                let (b, cc) = time_conditional(c);
                (m.rows(1, 3) + b * (t - m[0]), cc)
            };
            let (mine, mine_c) = cond(&g.means().row(k).transpose(), s);
            let (ms, cs): (Vec<_>, Vec<_>) = mapped.iter().map(|(m, c)| cond(m, c)).unzip();
            let (want, want_c) =
                precision_product(&ms, &cs, &[1.0, 1.0], &|_| "".into(), "").unwrap();
            assert!((mine - want).amax() < 1e-12);
            assert!((mine_c - want_c).amax() < 1e-15);
        }
        // The joint product's time variance is smaller: it is the one the flag replaces.
        assert!((0..4).all(|k| joint.covariances()[k][(0, 0)] < g.covariances()[k][(0, 0)]));
        // Serialized only when it is not the default, so saved models keep their bytes.
        assert!(
            !serde_json::to_string(&tp.clone().with_product(FramesProduct::Joint))
                .unwrap()
                .contains("product")
        );
        assert!(
            serde_json::to_string(&tp)
                .unwrap()
                .contains(r#""product":"conditional""#)
        );
    }

    #[test]
    fn the_conditional_product_refuses_frames_with_other_time_marginals() {
        let (data, _) = reaches();
        let tp = TpGmm::fit(&data, &config()).unwrap();
        let shifted = |dt: f64| {
            let g = tp.frame(1);
            let mut means = g.means().clone();
            means.column_mut(0).add_scalar_mut(dt);
            Gmm::from_params(g.weights().clone(), means, g.covariances().to_vec()).unwrap()
        };
        let poses = [FramePose::identity(), FramePose::identity()];
        let ok = TpGmm::from_frames(vec![tp.frame(0).clone(), shifted(0.0)]).unwrap();
        assert!(
            ok.with_product(FramesProduct::Conditional)
                .reproduce(&poses)
                .is_ok()
        );
        let bad = TpGmm::from_frames(vec![tp.frame(0).clone(), shifted(0.2)]).unwrap();
        let err = bad
            .clone()
            .with_product(FramesProduct::Conditional)
            .reproduce(&poses)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("frames[1]") && err.contains("time mean"),
            "{err}"
        );
        // The joint product has no such premise.
        assert!(bad.reproduce(&poses).is_ok());
    }

    #[test]
    fn moving_every_frame_by_a_rigid_transform_moves_the_reproduction() {
        let (data, poses) = reaches();
        let tp = TpGmm::fit(&data, &config()).unwrap();
        // A new object pose inside the demonstrated range.
        let new_obj = FramePose::new(
            Vector3::new(0.33, 0.0, 0.1),
            so3::exp(&Vector3::new(0.0, 0.0, 0.45)),
        );
        let g = tp.reproduce(&[FramePose::identity(), new_obj]).unwrap();
        // Apply T = (R, c) to both frames: the product is T's image of the original.
        let r = so3::exp(&Vector3::new(0.2, -0.5, 0.9));
        let (rm, c) = (
            r.to_rotation_matrix().into_inner(),
            Vector3::new(0.4, -0.3, 0.2),
        );
        let move_frame = |f: &FramePose| FramePose::new(rm * f.position + c, r * f.orientation);
        let moved = tp
            .reproduce(&[move_frame(&FramePose::identity()), move_frame(&new_obj)])
            .unwrap();
        for k in 0..4 {
            let m0 = g.means().row(k).transpose();
            let m1 = moved.means().row(k).transpose();
            assert!((m1[0] - m0[0]).abs() < 1e-9);
            let p = rm * Vector3::new(m0[1], m0[2], m0[3]) + c;
            assert!((Vector3::new(m1[1], m1[2], m1[3]) - p).norm() < 1e-9);
            let mut b = DMatrix::<f64>::identity(4, 4);
            b.view_mut((1, 1), (3, 3)).copy_from(&rm);
            let s = &b * &g.covariances()[k] * b.transpose();
            assert!((&moved.covariances()[k] - s).amax() < 1e-9);
        }
        // And the reach ends on the new object: GMR at t = 1 is at its origin.
        let r = crate::mixture::gmr::Regressor::new(&g, &[0], 1e-8).unwrap();
        let end = r.predict(&DMatrix::from_element(1, 1, 1.0)).unwrap().mean;
        let end = Vector3::new(end[(0, 0)], end[(0, 1)], end[(0, 2)]);
        assert!((end - new_obj.position).norm() < 5e-3, "{end}");
        let _ = poses;
    }

    #[test]
    fn shapes_and_inits_are_checked() {
        let (data, _) = reaches();
        assert!(
            TpData::new(
                vec![0.0, 1.0],
                vec![[0.0; 3]],
                vec![vec![FramePose::identity()]]
            )
            .is_err()
        );
        assert!(TpData::new(vec![0.0], vec![[0.0; 3]], vec![]).is_err());
        let tp = TpGmm::fit(&data, &config()).unwrap();
        assert!(tp.reproduce(&[FramePose::identity()]).is_err());
        let bad = GmmConfig {
            means_init: Some(DMatrix::zeros(4, 4)),
            ..config()
        };
        assert!(TpGmm::fit(&data, &bad).is_err());
    }
}
