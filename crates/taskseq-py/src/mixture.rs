//! Gaussian mixtures: EM fits (plain and task-parameterized), scores, samples, GMR, the
//! activation-weighted product and the KL divergences.

use nalgebra::{DMatrix, DVector};
use numpy::ndarray::{Array1, Array2, Array3, ArrayView3};
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArray3, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArray3,
};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use rand::SeedableRng;

use crate::{
    MixtureArrays, Pair, ProductStep, TaskseqError, arr1, arr2, arr3, core_err, interruptible, mat,
    mats, numpy_text,
};
use taskseq_core::blend::product as blend;
use taskseq_core::math::frame::FramePose;
use taskseq_core::math::gaussian;
use taskseq_core::mixture::gmm::tp::{FramesProduct, TpData, TpGmm};
use taskseq_core::mixture::gmm::{Gmm, GmmConfig, InitMethod};
use taskseq_core::mixture::gmr::Regressor;
use taskseq_core::mixture::kl;

fn gmm_from(
    weights: PyReadonlyArray1<'_, f64>,
    means: PyReadonlyArray2<'_, f64>,
    covariances: PyReadonlyArray3<'_, f64>,
) -> PyResult<Gmm> {
    Gmm::from_params(
        DVector::from_iterator(weights.len()?, weights.as_array().iter().copied()),
        mat(means.as_array()),
        mats(covariances.as_array()),
    )
    .map_err(core_err)
}

/// Fits a full-covariance GMM by EM; returns a dict of the fitted attributes.
#[pyfunction]
#[pyo3(signature = (x, em, weights_init=None, means_init=None, precisions_init=None))]
fn gmm_fit<'py>(
    py: Python<'py>,
    x: PyReadonlyArray2<'py, f64>,
    em: EmSettings,
    weights_init: Option<PyReadonlyArray1<'py, f64>>,
    means_init: Option<PyReadonlyArray2<'py, f64>>,
    precisions_init: Option<PyReadonlyArray3<'py, f64>>,
) -> PyResult<Bound<'py, PyDict>> {
    let config = GmmConfig {
        weights_init: weights_init
            .map(|w| DVector::from_iterator(w.as_array().len(), w.as_array().iter().copied())),
        means_init: means_init.map(|m| mat(m.as_array())),
        precisions_init: precisions_init.map(|p| mats(p.as_array())),
        ..em.config()?
    };
    let x = mat(x.as_array());
    // Ctrl-C stops EM at its next iteration (KeyboardInterrupt).
    let g =
        interruptible(py, &config.cancel.clone(), || Gmm::fit(&x, &config))?.map_err(core_err)?;
    let d = g.dim();
    let out = PyDict::new(py);
    out.set_item("weights", arr1(g.weights().as_slice()).into_pyarray(py))?;
    out.set_item("means", arr2(g.means()).into_pyarray(py))?;
    out.set_item("covariances", arr3(g.covariances(), d, d).into_pyarray(py))?;
    out.set_item(
        "precisions_cholesky",
        arr3(g.precisions_cholesky(), d, d).into_pyarray(py),
    )?;
    out.set_item("precisions", arr3(&g.precisions(), d, d).into_pyarray(py))?;
    out.set_item("converged", g.converged())?;
    out.set_item("n_iter", g.n_iter())?;
    out.set_item("lower_bound", g.lower_bound())?;
    out.set_item("lower_bounds", g.lower_bound_history().to_vec())?;
    Ok(out)
}

/// The seven EM settings every mixture's fit takes, from the Python estimator's dict
/// (`n_components`, `tol`, `reg_covar`, `max_iter`, `n_init`, `init_params`, `seed`).
#[derive(FromPyObject)]
#[pyo3(from_item_all)]
pub(crate) struct EmSettings {
    n_components: usize,
    tol: f64,
    reg_covar: f64,
    max_iter: usize,
    n_init: usize,
    init_params: String,
    seed: u64,
}

impl EmSettings {
    /// The core's settings (no `*_init`, a fresh cancellation token).
    pub(crate) fn config(&self) -> PyResult<GmmConfig> {
        Ok(GmmConfig {
            n_components: self.n_components,
            reg_covar: self.reg_covar,
            tol: self.tol,
            max_iter: self.max_iter,
            n_init: self.n_init,
            init: InitMethod::parse(&self.init_params).map_err(core_err)?,
            seed: self.seed,
            ..Default::default()
        })
    }
}

/// `product=` of `TaskParameterizedGMM.reproduce`: `"joint"` or `"conditional"`.
pub(crate) fn frames_product(product: &str) -> PyResult<FramesProduct> {
    match product {
        "joint" => Ok(FramesProduct::Joint),
        "conditional" => Ok(FramesProduct::Conditional),
        other => Err(PyValueError::new_err(format!(
            "product must be 'joint' or 'conditional', got {other:?}"
        ))),
    }
}

/// Frame poses from numpy: positions (J, n, 3) and quaternions (J, n, 4), `(qx, qy, qz, qw)`;
/// an error names the frame and sample of a non-unit quaternion.
pub(crate) fn frame_poses(
    positions: ArrayView3<'_, f64>,
    quaternions: ArrayView3<'_, f64>,
) -> PyResult<Vec<Vec<FramePose>>> {
    let (j, n, _) = positions.dim();
    (0..j)
        .map(|f| {
            (0..n)
                .map(|i| {
                    let p = [
                        positions[[f, i, 0]],
                        positions[[f, i, 1]],
                        positions[[f, i, 2]],
                    ];
                    let q = [
                        quaternions[[f, i, 0]],
                        quaternions[[f, i, 1]],
                        quaternions[[f, i, 2]],
                        quaternions[[f, i, 3]],
                    ];
                    FramePose::from_xyzw(p, q).map_err(|e| {
                        TaskseqError::new_err(format!("frames[{f}] orientation at sample {i}: {e}"))
                    })
                })
                .collect()
        })
        .collect()
}

/// Fits a task-parameterized GMM on `[t, x]` in J frames; returns a dict of the per-frame
/// parameters (weights (H,), means (J, H, 4), covariances (J, H, 4, 4)) and EM's report.
#[pyfunction]
fn tpgmm_fit<'py>(
    py: Python<'py>,
    t: PyReadonlyArray1<'py, f64>,
    x: PyReadonlyArray2<'py, f64>,
    frame_positions: PyReadonlyArray3<'py, f64>,
    frame_quaternions: PyReadonlyArray3<'py, f64>,
    em: EmSettings,
) -> PyResult<Bound<'py, PyDict>> {
    let config = em.config()?;
    let t: Vec<f64> = t.as_array().iter().copied().collect();
    let xa = x.as_array();
    let x: Vec<[f64; 3]> = (0..xa.nrows())
        .map(|i| [xa[[i, 0]], xa[[i, 1]], xa[[i, 2]]])
        .collect();
    let frames = frame_poses(frame_positions.as_array(), frame_quaternions.as_array())?;
    let data = TpData::new(t, x, frames).map_err(core_err)?;
    let g = interruptible(py, &config.cancel.clone(), || TpGmm::fit(&data, &config))?
        .map_err(core_err)?;
    let (j, h) = (g.n_frames(), g.n_components());
    let out = PyDict::new(py);
    out.set_item("weights", arr1(g.weights().as_slice()).into_pyarray(py))?;
    let means = Array3::from_shape_fn((j, h, 4), |(f, k, i)| g.frame(f).means()[(k, i)]);
    out.set_item("means", means.into_pyarray(py))?;
    let covs = numpy::ndarray::Array4::from_shape_fn((j, h, 4, 4), |(f, k, a, b)| {
        g.frame(f).covariances()[k][(a, b)]
    });
    out.set_item("covariances", covs.into_pyarray(py))?;
    out.set_item("converged", g.converged())?;
    out.set_item("n_iter", g.n_iter())?;
    out.set_item("lower_bound", g.lower_bound())?;
    out.set_item("lower_bounds", g.lower_bound_history().to_vec())?;
    Ok(out)
}

/// A task-parameterized GMM's mixture in the base frame for one pose per frame (positions
/// (J, 3), quaternions (J, 4)); returns (weights (H,), means (H, 4), covariances (H, 4, 4)).
#[pyfunction]
#[pyo3(signature = (weights, means, covariances, frame_positions, frame_quaternions, product = "joint"))]
fn tpgmm_reproduce<'py>(
    py: Python<'py>,
    weights: PyReadonlyArray1<'py, f64>,
    means: numpy::PyReadonlyArray3<'py, f64>,
    covariances: numpy::PyReadonlyArray4<'py, f64>,
    frame_positions: PyReadonlyArray3<'py, f64>,
    frame_quaternions: PyReadonlyArray3<'py, f64>,
    product: &str,
) -> MixtureArrays<'py> {
    let (m, c) = (means.as_array(), covariances.as_array());
    let (j, h, _) = m.dim();
    let w = DVector::from_iterator(weights.len()?, weights.as_array().iter().copied());
    let frames = (0..j)
        .map(|f| {
            Gmm::from_params(
                w.clone(),
                DMatrix::from_fn(h, 4, |k, i| m[[f, k, i]]),
                (0..h)
                    .map(|k| DMatrix::from_fn(4, 4, |a, b| c[[f, k, a, b]]))
                    .collect(),
            )
            .map_err(|e| e.context(format!("frame {f}")))
        })
        .collect::<Result<Vec<_>, _>>()
        .map_err(core_err)?;
    let model = TpGmm::from_frames(frames)
        .map_err(core_err)?
        .with_product(frames_product(product)?);
    let poses: Vec<FramePose> =
        frame_poses(frame_positions.as_array(), frame_quaternions.as_array())?
            .into_iter()
            .map(|f| f[0])
            .collect();
    let g = py.detach(|| model.reproduce(&poses)).map_err(core_err)?;
    Ok((
        arr1(g.weights().as_slice()).into_pyarray(py),
        arr2(g.means()).into_pyarray(py),
        arr3(g.covariances(), 4, 4).into_pyarray(py),
    ))
}

/// Log-density of a GMM at each row of `x`.
#[pyfunction]
fn gmm_score_samples<'py>(
    py: Python<'py>,
    weights: PyReadonlyArray1<'py, f64>,
    means: PyReadonlyArray2<'py, f64>,
    covariances: PyReadonlyArray3<'py, f64>,
    x: PyReadonlyArray2<'py, f64>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let g = gmm_from(weights, means, covariances)?;
    let x = mat(x.as_array());
    let s = py.detach(|| g.score_samples(&x)).map_err(core_err)?;
    Ok(arr1(s.as_slice()).into_pyarray(py))
}

/// Component posteriors (n x H) of a GMM at each row of `x`.
#[pyfunction]
fn gmm_predict_proba<'py>(
    py: Python<'py>,
    weights: PyReadonlyArray1<'py, f64>,
    means: PyReadonlyArray2<'py, f64>,
    covariances: PyReadonlyArray3<'py, f64>,
    x: PyReadonlyArray2<'py, f64>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let g = gmm_from(weights, means, covariances)?;
    let x = mat(x.as_array());
    let p = py.detach(|| g.predict_proba(&x)).map_err(core_err)?;
    Ok(arr2(&p).into_pyarray(py))
}

/// Draws `n` samples from a GMM; returns (samples (n, D), labels (n,)). Ctrl-C stops it
/// (`KeyboardInterrupt`).
#[pyfunction]
fn gmm_sample<'py>(
    py: Python<'py>,
    weights: PyReadonlyArray1<'py, f64>,
    means: PyReadonlyArray2<'py, f64>,
    covariances: PyReadonlyArray3<'py, f64>,
    n: usize,
    seed: u64,
) -> Pair<'py, PyArray2<f64>, PyArray1<i64>> {
    let g = gmm_from(weights, means, covariances)?;
    // The samples, their copy into numpy and the labels: refused up front when they cannot fit.
    let need = n as f64 * (2.0 * 8.0 * g.dim() as f64 + 16.0);
    if let Some(available) = taskseq_core::plan::available_memory()
        && need > available
    {
        return Err(PyValueError::new_err(format!(
            "n_samples = {n} needs about {:.1} GB, more than the {:.1} GB this machine has available",
            need / 1e9,
            available / 1e9
        )));
    }
    let cancel = taskseq_core::cancel::CancelToken::new();
    let (rows, labels) = interruptible(py, &cancel, || {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        g.sample_rows_cancellable(n, &mut rng, &cancel)
    })?
    .map_err(core_err)?;
    let labels: Vec<i64> = labels.into_iter().map(|l| l as i64).collect();
    let x = Array2::from_shape_vec((n, g.dim()), rows)
        .map_err(|e| PyRuntimeError::new_err(format!("sample buffer: {e}")))?;
    Ok((
        x.into_pyarray(py),
        Array1::from_vec(labels).into_pyarray(py),
    ))
}

/// A GMM conditioned once on fixed input dimensions (`GaussianMixture.regress` keeps one per
/// model and input choice): `predict` only checks its input and writes the outputs, straight into
/// fresh numpy arrays (no zero-filled buffer first, no copy after).
#[pyclass(frozen, module = "taskseq._taskseq")]
struct GmrModel {
    inner: Regressor,
    din: usize,
    dout: usize,
}

#[pymethods]
impl GmrModel {
    #[new]
    fn new(
        weights: PyReadonlyArray1<'_, f64>,
        means: PyReadonlyArray2<'_, f64>,
        covariances: PyReadonlyArray3<'_, f64>,
        in_dims: Vec<usize>,
        jitter: f64,
    ) -> PyResult<Self> {
        let w: Vec<f64> = weights.as_array().iter().copied().collect();
        let (m, c) = (mat(means.as_array()), mats(covariances.as_array()));
        let inner = Regressor::from_parts(&w, &m, &c, &in_dims, jitter).map_err(core_err)?;
        let dout = inner.out_dims().len();
        Ok(GmrModel {
            inner,
            din: in_dims.len(),
            dout,
        })
    }

    /// `(mean (T, D_out), cov (T, D_out, D_out))` at the rows of `x_in`: a float64 array (T, d_in),
    /// or (T,) when d_in = 1; a number gives `(mean (D_out,), cov (D_out, D_out))`. Anything else
    /// returns None (the Python side converts and checks it, then calls again).
    fn predict<'py>(
        &self,
        py: Python<'py>,
        x_in: &Bound<'py, PyAny>,
    ) -> PyResult<Option<(Bound<'py, PyAny>, Bound<'py, PyAny>)>> {
        use numpy::{PyArrayMethods, PyUntypedArrayMethods};
        let (din, dout) = (self.din, self.dout);
        let scalar;
        let (rows, t, one): (&[f64], usize, bool) =
            if let Ok(v) = x_in.cast::<pyo3::types::PyFloat>() {
                scalar = [v.value()];
                if din != 1 {
                    return Ok(None);
                }
                (&scalar[..], 1, true)
            } else if let Ok(a) = x_in.cast::<PyArray2<f64>>() {
                if !a.is_c_contiguous() || a.shape()[1] != din {
                    return Ok(None);
                }
                let t = a.shape()[0];
                // Safety: the array is C-contiguous float64 and stays alive (and unmodified: we hold
                // the GIL) while `rows` is read, before anything else runs.
                (unsafe { a.as_slice() }?, t, false)
            } else if let Ok(a) = x_in.cast::<PyArray1<f64>>() {
                if !a.is_c_contiguous() || din != 1 {
                    return Ok(None);
                }
                let t = a.len();
                (unsafe { a.as_slice() }?, t, false)
            } else {
                return Ok(None);
            };
        if let Some(i) = rows.iter().position(|v| !v.is_finite()) {
            // The message `_array` gives for the same input.
            let text = numpy_text(rows[i]);
            let at = if one {
                String::new()
            } else if x_in.cast::<PyArray1<f64>>().is_ok() {
                format!(" at index ({i},)")
            } else {
                format!(" at index ({}, {})", i / din, i % din)
            };
            return Err(PyValueError::new_err(format!(
                "X_in: value {text}{at} is not finite"
            )));
        }
        // Safety: both arrays are written in full by predict_into before Python sees them.
        let mean = unsafe { PyArray2::<f64>::new(py, [t, dout], false) };
        let cov = unsafe { PyArray3::<f64>::new(py, [t, dout, dout], false) };
        {
            let m = unsafe { mean.as_slice_mut() }?;
            let c = unsafe { cov.as_slice_mut() }?;
            if t >= 512 {
                // Long calls let other Python threads run; the input is copied first, since
                // another thread could write to the caller's array meanwhile.
                let rows = rows.to_vec();
                py.detach(|| self.inner.predict_into(&rows, m, c))
                    .map_err(core_err)?;
            } else {
                self.inner.predict_into(rows, m, c).map_err(core_err)?;
            }
        }
        if one {
            let m = mean.reshape([dout])?.into_any();
            let c = cov.reshape([dout, dout])?.into_any();
            return Ok(Some((m, c)));
        }
        Ok(Some((mean.into_any(), cov.into_any())))
    }
}

/// Activation-weighted Gaussian product over K tasks at T steps.
#[pyfunction]
fn gaussian_product<'py>(
    py: Python<'py>,
    means: numpy::PyReadonlyArray3<'py, f64>,
    covariances: numpy::PyReadonlyArray4<'py, f64>,
    weights: PyReadonlyArray2<'py, f64>,
) -> Pair<'py, PyArray2<f64>, PyArray3<f64>> {
    let (m, c, w) = (means.as_array(), covariances.as_array(), weights.as_array());
    let (k, t, d) = m.dim();
    if c.dim() != (k, t, d, d) || w.dim() != (k, t) {
        return Err(PyValueError::new_err(format!(
            "gaussian_product: expected covariances of shape ({k}, {t}, {d}, {d}) and weights ({k}, {t}), got {:?} and {:?}",
            c.dim(),
            w.dim()
        )));
    }
    let per_step: Vec<ProductStep> = (0..t)
        .map(|n| {
            (
                (0..k)
                    .map(|j| DVector::from_fn(d, |a, _| m[[j, n, a]]))
                    .collect(),
                (0..k)
                    .map(|j| DMatrix::from_fn(d, d, |a, b| c[[j, n, a, b]]))
                    .collect(),
                (0..k).map(|j| w[[j, n]]).collect(),
            )
        })
        .collect();
    let out = py
        .detach(|| {
            per_step
                .iter()
                .map(|(mu, s, pi)| blend::gaussian_product(mu, s, pi))
                .collect::<Result<Vec<_>, _>>()
        })
        .map_err(core_err)?;
    let mean = Array2::from_shape_fn((t, d), |(n, a)| out[n].0[a]);
    let cov = Array3::from_shape_fn((t, d, d), |(n, a, b)| out[n].1[(a, b)]);
    Ok((mean.into_pyarray(py), cov.into_pyarray(py)))
}

// ---- Pose models (R × R³ × S³, docs/METHOD.md 7) ----

/// KL(N(m0, s0) || N(m1, s1)).
#[pyfunction]
fn kl_gaussian(
    m0: PyReadonlyArray1<'_, f64>,
    s0: PyReadonlyArray2<'_, f64>,
    m1: PyReadonlyArray1<'_, f64>,
    s1: PyReadonlyArray2<'_, f64>,
) -> PyResult<f64> {
    let g0 = gaussian::Gaussian::new(
        DVector::from_iterator(m0.len()?, m0.as_array().iter().copied()),
        mat(s0.as_array()),
    )
    .map_err(core_err)?;
    let g1 = gaussian::Gaussian::new(
        DVector::from_iterator(m1.len()?, m1.as_array().iter().copied()),
        mat(s1.as_array()),
    )
    .map_err(core_err)?;
    g0.kl(&g1).map_err(core_err)
}

/// Variational KL of a mixture against N(m, s).
#[pyfunction]
fn kl_variational(
    weights: PyReadonlyArray1<'_, f64>,
    means: PyReadonlyArray2<'_, f64>,
    covariances: PyReadonlyArray3<'_, f64>,
    m: PyReadonlyArray1<'_, f64>,
    s: PyReadonlyArray2<'_, f64>,
) -> PyResult<f64> {
    let w: Vec<f64> = weights.as_array().iter().copied().collect();
    let mm = mat(means.as_array());
    let mu: Vec<DVector<f64>> = (0..mm.nrows()).map(|i| mm.row(i).transpose()).collect();
    kl::kl_variational(
        &w,
        &mu,
        &mats(covariances.as_array()),
        &DVector::from_iterator(m.len()?, m.as_array().iter().copied()),
        &mat(s.as_array()),
    )
    .map_err(core_err)
}

/// Adds this file's functions and classes to the module.
pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(gmm_fit, m)?)?;
    m.add_function(wrap_pyfunction!(tpgmm_fit, m)?)?;
    m.add_function(wrap_pyfunction!(tpgmm_reproduce, m)?)?;
    m.add_function(wrap_pyfunction!(gmm_score_samples, m)?)?;
    m.add_function(wrap_pyfunction!(gmm_predict_proba, m)?)?;
    m.add_function(wrap_pyfunction!(gmm_sample, m)?)?;
    m.add_function(wrap_pyfunction!(gaussian_product, m)?)?;
    m.add_function(wrap_pyfunction!(kl_gaussian, m)?)?;
    m.add_function(wrap_pyfunction!(kl_variational, m)?)?;
    m.add_class::<GmrModel>()?;
    Ok(())
}
