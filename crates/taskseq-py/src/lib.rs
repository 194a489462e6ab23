//! Python bindings of taskseq-core: the compiled module `taskseq._taskseq`.
//!
//! A thin shell: it converts numpy arrays to and from nalgebra, releases the GIL (`py.detach`)
//! around every core computation, and maps every core error to `taskseq.TaskseqError` (a
//! `ValueError` subclass). The scikit-learn-like classes and argument validation with friendly
//! messages live in the pure-Python package `taskseq` (python/taskseq/__init__.py) on top of this.

use std::collections::BTreeMap;

use nalgebra::{DMatrix, DVector, Matrix6, UnitQuaternion, Vector3};
use numpy::ndarray::{Array1, Array2, Array3, ArrayView2, ArrayView3};
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArray3, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArray3,
};
use pyo3::create_exception;
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};
use rand::SeedableRng;

use taskseq_core::Error;
use taskseq_core::math::frame::FramePose;
use taskseq_core::math::gaussian;
use taskseq_core::math::so3;
use taskseq_core::mixture::gmm::tp::{TpData, TpGmm};
use taskseq_core::mixture::gmm::{Gmm, GmmConfig, InitMethod};
use taskseq_core::mixture::gmr::Regressor;
use taskseq_core::mixture::kl;
use taskseq_core::mixture::pose::tp::TpPoseGmm;
use taskseq_core::mixture::pose::{self, Matrix7, PoseData, PoseGmm, PoseRegressor};
use taskseq_core::robot::{Chain, ChainOptions};
use taskseq_core::sequence::blend;

mod sweep;

create_exception!(
    taskseq,
    TaskseqError,
    PyValueError,
    "An error raised by the taskseq core (bad input data, model or schedule)."
);

/// A pair of numpy arrays returned to Python, e.g. (mean, covariance).
type Pair<'py, A, B> = PyResult<(Bound<'py, A>, Bound<'py, B>)>;

/// A mixture returned to Python: (weights (H,), means (H, D), covariances (H, D, D)).
type MixtureArrays<'py> = PyResult<(
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray3<f64>>,
)>;

/// One step of a batched Gaussian product: the tasks' means, covariances and weights.
type ProductStep = (Vec<DVector<f64>>, Vec<DMatrix<f64>>, Vec<f64>);

/// A non-finite value as numpy prints it (`nan`, `inf`, `-inf`), for messages that match
/// `taskseq._array`'s.
fn numpy_text(v: f64) -> &'static str {
    if v.is_nan() {
        "nan"
    } else if v > 0.0 {
        "inf"
    } else {
        "-inf"
    }
}

fn core_err(e: Error) -> PyErr {
    TaskseqError::new_err(e.to_string())
}

fn mat(a: ArrayView2<'_, f64>) -> DMatrix<f64> {
    DMatrix::from_fn(a.nrows(), a.ncols(), |i, j| a[[i, j]])
}

fn mats(a: ArrayView3<'_, f64>) -> Vec<DMatrix<f64>> {
    let (k, r, c) = a.dim();
    (0..k)
        .map(|h| DMatrix::from_fn(r, c, |i, j| a[[h, i, j]]))
        .collect()
}

fn arr2(m: &DMatrix<f64>) -> Array2<f64> {
    Array2::from_shape_fn(m.shape(), |(i, j)| m[(i, j)])
}

fn arr3(ms: &[DMatrix<f64>], r: usize, c: usize) -> Array3<f64> {
    Array3::from_shape_fn((ms.len(), r, c), |(h, i, j)| ms[h][(i, j)])
}

fn arr1(v: &[f64]) -> Array1<f64> {
    Array1::from_vec(v.to_vec())
}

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
struct EmSettings {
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
    fn config(&self) -> PyResult<GmmConfig> {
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

/// Frame poses from numpy: positions (J, n, 3) and quaternions (J, n, 4), `(qx, qy, qz, qw)`;
/// an error names the frame and sample of a non-unit quaternion.
fn frame_poses(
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
fn tpgmm_reproduce<'py>(
    py: Python<'py>,
    weights: PyReadonlyArray1<'py, f64>,
    means: numpy::PyReadonlyArray3<'py, f64>,
    covariances: numpy::PyReadonlyArray4<'py, f64>,
    frame_positions: PyReadonlyArray3<'py, f64>,
    frame_quaternions: PyReadonlyArray3<'py, f64>,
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
    let model = TpGmm::from_frames(frames).map_err(core_err)?;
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

fn pose_data(
    t: &PyReadonlyArray1<'_, f64>,
    p: &PyReadonlyArray2<'_, f64>,
    q: &PyReadonlyArray2<'_, f64>,
) -> PyResult<PoseData> {
    let (t, p, q) = (t.as_array(), p.as_array(), q.as_array());
    if p.ncols() != 3 || q.ncols() != 4 {
        return Err(PyValueError::new_err(format!(
            "pose data: positions must be (n, 3) and quaternions (n, 4) as (qx, qy, qz, qw); got {:?} and {:?}",
            p.dim(),
            q.dim()
        )));
    }
    PoseData::new(
        t.to_vec(),
        p.rows().into_iter().map(|r| [r[0], r[1], r[2]]).collect(),
        q.rows()
            .into_iter()
            .map(|r| [r[0], r[1], r[2], r[3]])
            .collect(),
    )
    .map_err(core_err)
}

type PoseParams<'py> = (
    PyReadonlyArray1<'py, f64>,
    PyReadonlyArray1<'py, f64>,
    PyReadonlyArray2<'py, f64>,
    PyReadonlyArray2<'py, f64>,
    PyReadonlyArray3<'py, f64>,
);

fn pose_gmm_from(params: PoseParams<'_>) -> PyResult<PoseGmm> {
    let (w, mt, mp, mq, c) = params;
    let (w, mt, mp, mq, c) = (
        w.as_array(),
        mt.as_array(),
        mp.as_array(),
        mq.as_array(),
        c.as_array(),
    );
    let h = w.len();
    if mt.len() != h || mp.dim() != (h, 3) || mq.dim() != (h, 4) || c.dim() != (h, 7, 7) {
        return Err(PyValueError::new_err(format!(
            "pose mixture: expected weights ({h},), means_t ({h},), means_p ({h}, 3), means_q ({h}, 4), covariances ({h}, 7, 7); got {:?}, {:?}, {:?}, {:?}",
            mt.dim(),
            mp.dim(),
            mq.dim(),
            c.dim()
        )));
    }
    PoseGmm::from_params(
        w.to_vec(),
        mt.to_vec(),
        mp.rows().into_iter().map(|r| [r[0], r[1], r[2]]).collect(),
        mq.rows()
            .into_iter()
            .map(|r| [r[0], r[1], r[2], r[3]])
            .collect(),
        (0..h)
            .map(|k| Matrix7::from_fn(|i, j| c[[k, i, j]]))
            .collect(),
    )
    .map_err(core_err)
}

fn pose_gmm_dict<'py>(py: Python<'py>, g: &PoseGmm) -> PyResult<Bound<'py, PyDict>> {
    let h = g.n_components();
    let out = PyDict::new(py);
    out.set_item("weights", arr1(g.weights()).into_pyarray(py))?;
    out.set_item("means_t", arr1(g.means_t()).into_pyarray(py))?;
    out.set_item(
        "means_p",
        Array2::from_shape_fn((h, 3), |(k, i)| g.means_p()[k][i]).into_pyarray(py),
    )?;
    out.set_item(
        "means_q",
        Array2::from_shape_fn((h, 4), |(k, i)| so3::to_xyzw(&g.means_q()[k])[i]).into_pyarray(py),
    )?;
    out.set_item(
        "covariances",
        Array3::from_shape_fn((h, 7, 7), |(k, i, j)| g.covariances()[k][(i, j)]).into_pyarray(py),
    )?;
    out.set_item("converged", g.converged())?;
    out.set_item("n_iter", g.n_iter())?;
    out.set_item("lower_bound", g.lower_bound())?;
    out.set_item("lower_bounds", g.lower_bound_history().to_vec())?;
    out.set_item("karcher_iter_max", g.karcher_iter_max())?;
    Ok(out)
}

/// Fits a pose GMM on R × R³ × S³ by EM on the manifold; returns a dict of its parameters.
#[pyfunction]
fn pose_gmm_fit<'py>(
    py: Python<'py>,
    t: PyReadonlyArray1<'py, f64>,
    p: PyReadonlyArray2<'py, f64>,
    q: PyReadonlyArray2<'py, f64>,
    em: EmSettings,
) -> PyResult<Bound<'py, PyDict>> {
    let data = pose_data(&t, &p, &q)?;
    let config = em.config()?;
    let g = interruptible(py, &config.cancel.clone(), || PoseGmm::fit(&data, &config))?
        .map_err(core_err)?;
    pose_gmm_dict(py, &g)
}

/// Fits a task-parameterized pose GMM; returns a dict with `frames` (per frame the dict of
/// `pose_gmm_fit`, in that frame's coordinates) and EM's report.
#[pyfunction]
fn tp_pose_fit<'py>(
    py: Python<'py>,
    t: PyReadonlyArray1<'py, f64>,
    p: PyReadonlyArray2<'py, f64>,
    q: PyReadonlyArray2<'py, f64>,
    frame_positions: PyReadonlyArray3<'py, f64>,
    frame_quaternions: PyReadonlyArray3<'py, f64>,
    em: EmSettings,
) -> PyResult<Bound<'py, PyDict>> {
    let data = pose_data(&t, &p, &q)?;
    let frames = frame_poses(frame_positions.as_array(), frame_quaternions.as_array())?;
    let config = em.config()?;
    let g = interruptible(py, &config.cancel.clone(), || {
        TpPoseGmm::fit(&data, &frames, &config)
    })?
    .map_err(core_err)?;
    let out = PyDict::new(py);
    let per_frame = (0..g.n_frames())
        .map(|j| pose_gmm_dict(py, g.frame(j)))
        .collect::<PyResult<Vec<_>>>()?;
    out.set_item("frames", per_frame)?;
    out.set_item("converged", g.converged())?;
    out.set_item("n_iter", g.n_iter())?;
    out.set_item("lower_bound", g.lower_bound())?;
    out.set_item("lower_bounds", g.lower_bound_history().to_vec())?;
    Ok(out)
}

/// A task-parameterized pose GMM (per frame its parameters) in the base frame for one pose per
/// frame (positions (J, 1, 3), quaternions (J, 1, 4)); returns the pose GMM's dict.
#[pyfunction]
fn tp_pose_reproduce<'py>(
    py: Python<'py>,
    frames: Vec<PoseParams<'py>>,
    frame_positions: PyReadonlyArray3<'py, f64>,
    frame_quaternions: PyReadonlyArray3<'py, f64>,
) -> PyResult<Bound<'py, PyDict>> {
    let models = frames
        .into_iter()
        .map(pose_gmm_from)
        .collect::<PyResult<Vec<_>>>()?;
    let model = TpPoseGmm::from_frames(models).map_err(core_err)?;
    let poses: Vec<FramePose> =
        frame_poses(frame_positions.as_array(), frame_quaternions.as_array())?
            .into_iter()
            .map(|f| f[0])
            .collect();
    let g = py.detach(|| model.reproduce(&poses)).map_err(core_err)?;
    pose_gmm_dict(py, &g)
}

/// Per-sample log-likelihood and posterior component probabilities of a pose GMM.
#[pyfunction]
#[allow(clippy::too_many_arguments)]
fn pose_gmm_score<'py>(
    py: Python<'py>,
    weights: PyReadonlyArray1<'py, f64>,
    means_t: PyReadonlyArray1<'py, f64>,
    means_p: PyReadonlyArray2<'py, f64>,
    means_q: PyReadonlyArray2<'py, f64>,
    covariances: PyReadonlyArray3<'py, f64>,
    t: PyReadonlyArray1<'py, f64>,
    p: PyReadonlyArray2<'py, f64>,
    q: PyReadonlyArray2<'py, f64>,
) -> Pair<'py, PyArray1<f64>, PyArray2<f64>> {
    let g = pose_gmm_from((weights, means_t, means_p, means_q, covariances))?;
    let data = pose_data(&t, &p, &q)?;
    let (s, r) = py.detach(|| (g.score_samples(&data), g.predict_proba(&data)));
    let h = g.n_components();
    Ok((
        Array1::from_vec(s).into_pyarray(py),
        Array2::from_shape_vec((data.len(), h), r)
            .expect("n x H")
            .into_pyarray(py),
    ))
}

type PoseArrays<'py> = PyResult<(
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray3<f64>>,
)>;

fn pose_arrays<'py>(
    py: Python<'py>,
    out: &[(Vector3<f64>, UnitQuaternion<f64>, Matrix6<f64>)],
) -> PoseArrays<'py> {
    let n = out.len();
    Ok((
        Array2::from_shape_fn((n, 3), |(i, a)| out[i].0[a]).into_pyarray(py),
        Array2::from_shape_fn((n, 4), |(i, a)| so3::to_xyzw(&out[i].1)[a]).into_pyarray(py),
        Array3::from_shape_fn((n, 6, 6), |(i, a, b)| out[i].2[(a, b)]).into_pyarray(py),
    ))
}

type PoseBlend<'py> = PyResult<(
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray3<f64>>,
    Vec<usize>,
)>;

/// Manifold GMR on time: mean positions (T, 3), mean quaternions (T, 4) and 6×6 covariances.
#[pyfunction]
fn pose_gmr_predict<'py>(
    py: Python<'py>,
    weights: PyReadonlyArray1<'py, f64>,
    means_t: PyReadonlyArray1<'py, f64>,
    means_p: PyReadonlyArray2<'py, f64>,
    means_q: PyReadonlyArray2<'py, f64>,
    covariances: PyReadonlyArray3<'py, f64>,
    t: PyReadonlyArray1<'py, f64>,
) -> PoseArrays<'py> {
    let g = pose_gmm_from((weights, means_t, means_p, means_q, covariances))?;
    let t = t.as_array().to_vec();
    let out = py
        .detach(|| {
            let r = PoseRegressor::new(&g);
            t.iter()
                .map(|&t| {
                    r.predict(t)
                        .map(|p| (p.position, p.orientation, p.covariance))
                })
                .collect::<Result<Vec<_>, _>>()
        })
        .map_err(core_err)?;
    pose_arrays(py, &out)
}

/// The weighted product of K pose Gaussians at T steps on R³ × S³; also returns the Gauss-Newton
/// iterations per step.
#[pyfunction]
fn pose_product<'py>(
    py: Python<'py>,
    positions: numpy::PyReadonlyArray3<'py, f64>,
    quaternions: numpy::PyReadonlyArray3<'py, f64>,
    covariances: numpy::PyReadonlyArray4<'py, f64>,
    weights: PyReadonlyArray2<'py, f64>,
) -> PoseBlend<'py> {
    let (p, q, c, w) = (
        positions.as_array(),
        quaternions.as_array(),
        covariances.as_array(),
        weights.as_array(),
    );
    let (k, t, _) = p.dim();
    if p.dim() != (k, t, 3) || q.dim() != (k, t, 4) || c.dim() != (k, t, 6, 6) || w.dim() != (k, t)
    {
        return Err(PyValueError::new_err(format!(
            "pose_product: expected positions ({k}, {t}, 3), quaternions ({k}, {t}, 4), covariances ({k}, {t}, 6, 6), weights ({k}, {t}); got {:?}, {:?}, {:?}, {:?}",
            p.dim(),
            q.dim(),
            c.dim(),
            w.dim()
        )));
    }
    let mut steps = Vec::with_capacity(t);
    for n in 0..t {
        let ps: Vec<Vector3<f64>> = (0..k)
            .map(|j| Vector3::new(p[[j, n, 0]], p[[j, n, 1]], p[[j, n, 2]]))
            .collect();
        let qs = (0..k)
            .map(|j| so3::from_xyzw([q[[j, n, 0]], q[[j, n, 1]], q[[j, n, 2]], q[[j, n, 3]]]))
            .collect::<Result<Vec<_>, _>>()
            .map_err(core_err)?;
        let cs: Vec<Matrix6<f64>> = (0..k)
            .map(|j| Matrix6::from_fn(|a, b| c[[j, n, a, b]]))
            .collect();
        let ws: Vec<f64> = (0..k).map(|j| w[[j, n]]).collect();
        steps.push((ps, qs, cs, ws));
    }
    let res = py
        .detach(|| {
            steps
                .iter()
                .map(|(ps, qs, cs, ws)| pose::pose_product(ps, qs, cs, ws))
                .collect::<Result<Vec<_>, _>>()
        })
        .map_err(core_err)?;
    let iters = res.iter().map(|r| r.iterations).collect();
    let tuples: Vec<_> = res
        .into_iter()
        .map(|r| (r.position, r.orientation, r.covariance))
        .collect();
    let (a, b, c) = pose_arrays(py, &tuples)?;
    Ok((a, b, c, iters))
}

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

/// URDF text, base, tip, active joints and locked values: what rebuilds a [`Robot`].
type RobotState = (
    String,
    String,
    String,
    Option<Vec<String>>,
    Option<BTreeMap<String, f64>>,
);

/// A serial kinematic chain from a URDF (see `taskseq.Robot`).
#[pyclass(frozen, module = "taskseq._taskseq")]
struct Robot {
    chain: Chain,
    /// What rebuilds it (pickling): URDF text, base, tip, active joints, locked values.
    state: RobotState,
}

/// `(t, names, Q, start_ns)`: the joint states on `topic` of a ROS 2 bag folder or an `.mcap` file.
#[pyfunction]
#[pyo3(signature = (path, topic = "/joint_states"))]
#[allow(clippy::type_complexity)]
fn read_joint_states<'py>(
    py: Python<'py>,
    path: std::path::PathBuf,
    topic: &str,
) -> PyResult<(
    Bound<'py, PyArray1<f64>>,
    Vec<String>,
    Bound<'py, PyArray2<f64>>,
    i64,
)> {
    let rec = py
        .detach(|| taskseq_core::sequence::recording::read_joint_states(&path, topic))
        .map_err(core_err)?;
    let d = rec.names.len();
    let q = Array2::from_shape_vec((rec.len(), d), rec.q).expect("n x d");
    Ok((
        Array1::from(rec.t).into_pyarray(py),
        rec.names,
        q.into_pyarray(py),
        rec.start_ns,
    ))
}

/// `q` aligned to `reference` by dynamic time warping: one row per reference row.
#[pyfunction]
fn align_dtw<'py>(
    py: Python<'py>,
    reference: PyReadonlyArray2<'py, f64>,
    q: PyReadonlyArray2<'py, f64>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let (r, qv) = (reference.as_array(), q.as_array());
    if r.ncols() != qv.ncols() || r.nrows() == 0 || qv.nrows() == 0 || r.ncols() == 0 {
        return Err(PyValueError::new_err(format!(
            "reference and q must be non-empty (n, d) and (m, d) arrays, got {:?} and {:?}",
            r.shape(),
            qv.shape()
        )));
    }
    taskseq_core::sequence::cut::check_dtw_memory(
        r.nrows(),
        qv.nrows(),
        taskseq_core::plan::available_memory(),
        "Q",
    )
    .map_err(core_err)?;
    let d = r.ncols();
    let a: Vec<f64> = r.iter().copied().collect();
    let b: Vec<f64> = qv.iter().copied().collect();
    let out = py.detach(|| taskseq_core::sequence::recording::align_dtw(&a, &b, d));
    Ok(Array2::from_shape_vec((r.nrows(), d), out)
        .expect("n x d")
        .into_pyarray(py))
}

/// Demonstrations from joint samples: resampled at `rate`, optionally cut into `segments`
/// (`[(t0, t1)]`) or at rests, each `(t, x, q)` with `x` from the robot's FK.
#[pyfunction]
#[pyo3(signature = (robot, t, q, rate = 100.0, segments = None, at_rest = false, rest_speed = 0.05, rest_duration = 0.5))]
#[allow(clippy::too_many_arguments, clippy::type_complexity)]
fn demos_from_joints<'py>(
    py: Python<'py>,
    robot: PyRef<'py, Robot>,
    t: PyReadonlyArray1<'py, f64>,
    q: PyReadonlyArray2<'py, f64>,
    rate: f64,
    segments: Option<Vec<(f64, f64)>>,
    at_rest: bool,
    rest_speed: f64,
    rest_duration: f64,
) -> PyResult<
    Vec<(
        Bound<'py, PyArray1<f64>>,
        Bound<'py, PyArray2<f64>>,
        Bound<'py, PyArray2<f64>>,
    )>,
> {
    use taskseq_core::sequence::cut as c;
    let chain = &robot.chain;
    let d = chain.dof();
    let t = t.as_slice()?.to_vec();
    let qv = q.as_array();
    if qv.ncols() != d || qv.nrows() != t.len() || t.len() < 2 {
        return Err(PyValueError::new_err(format!(
            "q must be (len(t), {d}) with len(t) >= 2, got {:?} for {} times",
            qv.shape(),
            t.len()
        )));
    }
    if t.windows(2).any(|w| w[1] <= w[0] || w[1].is_nan()) || t.iter().any(|v| !v.is_finite()) {
        return Err(PyValueError::new_err(
            "t must be finite and strictly increasing",
        ));
    }
    if segments.as_ref().is_some_and(Vec::is_empty) {
        return Err(PyValueError::new_err(
            "segments: an empty list keeps nothing; pass None for the whole recording",
        ));
    }
    let options = c::CutOptions {
        rate,
        windows: segments.unwrap_or_default(),
        at_rest,
        rest_speed,
        rest_duration,
        trim_rests: false,
    };
    let names = c::CutNames {
        rate: "rate",
        segments: "segments",
        rest_speed: "rest_speed",
        rest_duration: "rest_duration",
    };
    options
        .check(&names)
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
    let flat: Vec<f64> = qv.iter().copied().collect();
    let t0 = t[0];
    let t: Vec<f64> = t.iter().map(|v| v - t0).collect();
    let source = std::path::Path::new("<array>");
    let available = taskseq_core::plan::available_memory();
    let got = py
        .detach(|| c::cut(chain, source, &t, &flat, &options, &names, available))
        .map_err(core_err)?;
    let warnings = py.import("warnings")?;
    for w in &got.warnings {
        warnings.call_method1("warn", (w.as_str(),))?;
    }
    got.demos
        .into_iter()
        .map(|demo| {
            let n = demo.len();
            let x = Array2::from_shape_fn((n, 3), |(i, a)| demo.x[i][a]);
            let q = Array2::from_shape_vec((n, d), demo.q).expect("n x d");
            Ok((
                Array1::from(demo.t).into_pyarray(py),
                x.into_pyarray(py),
                q.into_pyarray(py),
            ))
        })
        .collect()
}

fn options(joints: Option<Vec<String>>, locked: Option<BTreeMap<String, f64>>) -> ChainOptions {
    ChainOptions {
        joints,
        locked: locked.unwrap_or_default(),
    }
}

#[pymethods]
impl Robot {
    /// Loads the chain `base` -> `tip` from a URDF file.
    #[staticmethod]
    #[pyo3(signature = (path, base, tip, joints=None, locked=None))]
    fn from_urdf(
        py: Python<'_>,
        path: std::path::PathBuf,
        base: &str,
        tip: &str,
        joints: Option<Vec<String>>,
        locked: Option<BTreeMap<String, f64>>,
    ) -> PyResult<Self> {
        let opts = options(joints.clone(), locked.clone());
        let chain = py
            .detach(|| Chain::from_urdf_file(&path, base, tip, &opts))
            .map_err(core_err)?;
        let text = std::fs::read_to_string(&path).map_err(|e| {
            pyo3::exceptions::PyOSError::new_err(format!("{}: {e}", path.display()))
        })?;
        Ok(Robot {
            chain,
            state: (text, base.into(), tip.into(), joints, locked),
        })
    }

    /// Builds the chain `base` -> `tip` from URDF text.
    #[staticmethod]
    #[pyo3(signature = (text, base, tip, joints=None, locked=None))]
    fn from_urdf_string(
        py: Python<'_>,
        text: &str,
        base: &str,
        tip: &str,
        joints: Option<Vec<String>>,
        locked: Option<BTreeMap<String, f64>>,
    ) -> PyResult<Self> {
        let opts = options(joints.clone(), locked.clone());
        let chain = py
            .detach(|| Chain::from_urdf_str(text, base, tip, &opts))
            .map_err(core_err)?;
        Ok(Robot {
            chain,
            state: (text.into(), base.into(), tip.into(), joints, locked),
        })
    }

    /// `(urdf_text, base, tip, joints, locked)`: what `from_urdf_string` rebuilds this robot from
    /// (used by pickling).
    #[allow(clippy::type_complexity)]
    fn _state(
        &self,
    ) -> (
        String,
        String,
        String,
        Option<Vec<String>>,
        Option<BTreeMap<String, f64>>,
    ) {
        self.state.clone()
    }

    /// One configuration from Python: a C-contiguous float64 1-D array is read in place; anything
    /// else goes through the package's `_array` (its conversions and messages). The shape and
    /// finiteness errors name `q` as the Python layer does.
    fn joint_vector(&self, py: Python<'_>, q: &Bound<'_, PyAny>) -> PyResult<Vec<f64>> {
        let d = self.chain.dof();
        let values: Vec<f64> = match q.cast::<PyArray1<f64>>() {
            Ok(a) if numpy::PyUntypedArrayMethods::is_contiguous(a) => {
                numpy::PyArrayMethods::try_readonly(a)
                    .map_err(|e| PyValueError::new_err(format!("q: {e}")))?
                    .as_slice()?
                    .to_vec()
            }
            _ => {
                let taskseq = py.import("taskseq")?;
                let shape = (d,);
                let arr = taskseq.getattr("_array")?.call1((q, "q", 1, shape))?;
                let arr = arr.cast::<PyArray1<f64>>()?;
                return Ok(numpy::PyArrayMethods::try_readonly(arr)
                    .map_err(|e| PyValueError::new_err(format!("q: {e}")))?
                    .as_slice()?
                    .to_vec());
            }
        };
        if values.len() != d {
            return Err(PyValueError::new_err(format!(
                "q: expected an array of shape ({d}), got shape ({},)",
                values.len()
            )));
        }
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            let text = numpy_text(values[i]);
            return Err(PyValueError::new_err(format!(
                "q: value {text} at index ({i},) is not finite"
            )));
        }
        Ok(values)
    }

    /// Active joint names, base to tip.
    #[getter]
    fn joint_names(&self) -> Vec<String> {
        self.chain.joint_names().to_vec()
    }
    /// Number of active joints.
    #[getter]
    fn dof(&self) -> usize {
        self.chain.dof()
    }
    /// Lower joint limits (-inf for continuous joints).
    #[getter]
    fn lower<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        arr1(self.chain.lower()).into_pyarray(py)
    }
    /// Upper joint limits (+inf for continuous joints).
    #[getter]
    fn upper<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        arr1(self.chain.upper()).into_pyarray(py)
    }
    /// Base link name.
    #[getter]
    fn base(&self) -> String {
        self.chain.base().to_owned()
    }
    /// Tip link name.
    #[getter]
    fn tip(&self) -> String {
        self.chain.tip().to_owned()
    }

    /// Tip position (3,) and rotation (3, 3) in the base frame at `q` (d,): any float sequence;
    /// a float64 1-D array is checked (shape, finiteness) here without a Python-level copy.
    fn fk<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
    ) -> Pair<'py, PyArray1<f64>, PyArray2<f64>> {
        let mut ws = self.chain.workspace();
        let q = self.joint_vector(py, q)?;
        self.chain.fk_unchecked(&q, &mut ws);
        let r = Array2::from_shape_fn((3, 3), |(i, j)| ws.rotation[(i, j)]);
        Ok((
            arr1(ws.position.as_slice()).into_pyarray(py),
            r.into_pyarray(py),
        ))
    }

    /// Positional (3, d) or, with `full=True`, full (6, d) Jacobian at the tip.
    #[pyo3(signature = (q, full=false))]
    fn jacobian<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        full: bool,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let q = self.joint_vector(py, q)?;
        let mut ws = self.chain.workspace();
        self.chain.fk_jacobian_unchecked(&q, &mut ws);
        let d = self.chain.dof();
        let a = if full {
            let j = ws.jacobian_full();
            Array2::from_shape_fn((6, d), |(i, c)| j[(i, c)])
        } else {
            Array2::from_shape_fn((3, d), |(i, c)| ws.jacobian[(i, c)])
        };
        Ok(a.into_pyarray(py))
    }

    /// Tip positions (n, 3) for each row of `q` (n, d).
    fn fk_batch<'py>(
        &self,
        py: Python<'py>,
        q: PyReadonlyArray2<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let qa = q.as_array();
        let (n, d) = qa.dim();
        let flat: Vec<f64> = qa.iter().copied().collect();
        let out = py
            .detach(|| {
                let mut ws = self.chain.workspace();
                let mut out = Array2::zeros((n, 3));
                for i in 0..n {
                    self.chain.fk(&flat[i * d..(i + 1) * d], &mut ws)?;
                    for a in 0..3 {
                        out[[i, a]] = ws.position[a];
                    }
                }
                Ok::<_, Error>(out)
            })
            .map_err(core_err)?;
        Ok(out.into_pyarray(py))
    }

    /// Positions (n, 3), rotations (n, 3, 3) and full Jacobians (n, 6, d) for each row of `q`,
    /// one FK + Jacobian pass per row.
    #[allow(clippy::type_complexity)]
    fn fk_jacobian_batch<'py>(
        &self,
        py: Python<'py>,
        q: PyReadonlyArray2<'py, f64>,
    ) -> PyResult<(
        Bound<'py, PyArray2<f64>>,
        Bound<'py, PyArray3<f64>>,
        Bound<'py, PyArray3<f64>>,
    )> {
        let qa = q.as_array();
        let (n, d) = qa.dim();
        let flat: Vec<f64> = qa.iter().copied().collect();
        let (p, r, j) = py
            .detach(|| {
                let mut ws = self.chain.workspace();
                let mut p = Array2::zeros((n, 3));
                let mut r = Array3::zeros((n, 3, 3));
                let mut j = Array3::zeros((n, 6, d));
                for i in 0..n {
                    self.chain.fk_jacobian(&flat[i * d..(i + 1) * d], &mut ws)?;
                    for a in 0..3 {
                        p[[i, a]] = ws.position[a];
                        for b in 0..3 {
                            r[[i, a, b]] = ws.rotation[(a, b)];
                        }
                        for c in 0..d {
                            j[[i, a, c]] = ws.jacobian[(a, c)];
                            j[[i, 3 + a, c]] = ws.angular[(a, c)];
                        }
                    }
                }
                Ok::<_, Error>((p, r, j))
            })
            .map_err(core_err)?;
        Ok((p.into_pyarray(py), r.into_pyarray(py), j.into_pyarray(py)))
    }

    /// Positional Jacobians (n, 3, d) or, with `full=True`, (n, 6, d) for each row of `q` (n, d).
    #[pyo3(signature = (q, full=false))]
    fn jacobian_batch<'py>(
        &self,
        py: Python<'py>,
        q: PyReadonlyArray2<'py, f64>,
        full: bool,
    ) -> PyResult<Bound<'py, PyArray3<f64>>> {
        let qa = q.as_array();
        let (n, d) = qa.dim();
        let flat: Vec<f64> = qa.iter().copied().collect();
        let rows = if full { 6 } else { 3 };
        let out = py
            .detach(|| {
                let mut ws = self.chain.workspace();
                let mut out = Array3::zeros((n, rows, d));
                for i in 0..n {
                    self.chain.fk_jacobian(&flat[i * d..(i + 1) * d], &mut ws)?;
                    for c in 0..d {
                        for a in 0..3 {
                            out[[i, a, c]] = ws.jacobian[(a, c)];
                            if full {
                                out[[i, 3 + a, c]] = ws.angular[(a, c)];
                            }
                        }
                    }
                }
                Ok::<_, Error>(out)
            })
            .map_err(core_err)?;
        Ok(out.into_pyarray(py))
    }

    fn __repr__(&self) -> String {
        format!(
            "Robot(base={:?}, tip={:?}, dof={}, joints={:?})",
            self.chain.base(),
            self.chain.tip(),
            self.chain.dof(),
            self.chain.joint_names()
        )
    }
}

/// The result of `taskseq.plan` (see `taskseq.PlanResult`).
#[pyclass(frozen, module = "taskseq._taskseq")]
struct PlanResult {
    inner: taskseq_core::plan::PlanResult,
}

/// Quaternions as (N, 4) rows (qx, qy, qz, qw).
fn quat_rows(q: &[nalgebra::UnitQuaternion<f64>]) -> Array2<f64> {
    Array2::from_shape_fn((q.len(), 4), |(n, a)| {
        taskseq_core::math::so3::to_xyzw(&q[n])[a]
    })
}

/// 6 x 6 matrices as an (N, 6, 6) array.
fn mat6_stack(m: &[nalgebra::Matrix6<f64>]) -> Array3<f64> {
    Array3::from_shape_fn((m.len(), 6, 6), |(n, a, b)| m[n][(a, b)])
}

fn rows_of(flat: &[f64], n: usize, d: usize) -> Array2<f64> {
    Array2::from_shape_fn((n, d), |(i, j)| flat[i * d + j])
}

#[pymethods]
impl PlanResult {
    /// Pickling: the whole core result (trajectories, models, demonstrations, chain) as CBOR,
    /// which keeps every f64 bit-exact, NaN included.
    fn __reduce__<'py>(
        &self,
        py: Python<'py>,
    ) -> PyResult<(Bound<'py, PyAny>, (Bound<'py, PyBytes>,))> {
        let mut buf = Vec::new();
        ciborium::into_writer(&self.inner, &mut buf)
            .map_err(|e| PyRuntimeError::new_err(format!("pickling a PlanResult: {e}")))?;
        let rebuild = py
            .import("taskseq._taskseq")?
            .getattr("_plan_result_from_bytes")?;
        Ok((rebuild, (PyBytes::new(py, &buf),)))
    }
    /// Grid times (N,).
    #[getter]
    fn t<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        arr1(&self.inner.reference.t).into_pyarray(py)
    }
    /// Optimized joint trajectory q* (N, d).
    #[getter]
    fn q<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        rows_of(
            &self.inner.optimized.q,
            self.inner.n_steps(),
            self.inner.dof(),
        )
        .into_pyarray(py)
    }
    /// Plain IK trajectory, Theta = 0 (N, d).
    #[getter]
    fn q_ik<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        rows_of(
            &self.inner.plain_ik.q,
            self.inner.n_steps(),
            self.inner.dof(),
        )
        .into_pyarray(py)
    }
    /// FK(q*) (N, 3).
    #[getter]
    fn x<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        Array2::from_shape_fn((self.inner.n_steps(), 3), |(n, a)| {
            self.inner.optimized.x[n][a]
        })
        .into_pyarray(py)
    }
    /// Blended Cartesian mean (N, 3).
    #[getter]
    fn x_ref<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        Array2::from_shape_fn((self.inner.n_steps(), 3), |(n, a)| {
            self.inner.reference.x[n][a]
        })
        .into_pyarray(py)
    }
    /// Blended Cartesian covariance (N, 3, 3).
    #[getter]
    fn x_ref_cov<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray3<f64>> {
        Array3::from_shape_fn((self.inner.n_steps(), 3, 3), |(n, a, b)| {
            self.inner.reference.x_cov[n][(a, b)]
        })
        .into_pyarray(py)
    }
    /// `"position"` or `"pose"`: what the hand tracks.
    #[getter]
    fn space(&self) -> &'static str {
        if self.inner.reference.pose.is_some() {
            "pose"
        } else {
            "position"
        }
    }
    /// Pose plans: tip orientation FK(q*) as (qx, qy, qz, qw), qw >= 0 (N, 4); None otherwise.
    #[getter]
    fn x_quat<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray2<f64>>> {
        let achieved = self.inner.optimized.orientation.as_ref()?;
        Some(quat_rows(achieved).into_pyarray(py))
    }
    /// Pose plans: blended orientation reference as (qx, qy, qz, qw), qw >= 0 (N, 4); None otherwise.
    #[getter]
    fn x_ref_quat<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray2<f64>>> {
        let p = self.inner.reference.pose.as_ref()?;
        Some(quat_rows(&p.orientation).into_pyarray(py))
    }
    /// Pose plans: blended 6 x 6 covariance on [position; rotation vector] (N, 6, 6); None otherwise.
    #[getter]
    fn x_ref_pose_cov<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray3<f64>>> {
        let p = self.inner.reference.pose.as_ref()?;
        Some(mat6_stack(&p.covariance).into_pyarray(py))
    }
    /// Pose plans: max angle (rad) between FK(q*) and the orientation reference; None otherwise.
    #[getter]
    fn orientation_error_max(&self) -> Option<f64> {
        self.inner.optimized.orientation_error_max
    }
    /// Activations (N, K), rows sum to 1.
    #[getter]
    fn activations<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        arr2(&self.inner.reference.activations).into_pyarray(py)
    }
    /// Noise-free cost (repetitions, updates + 1); NaN after an early stop.
    #[getter]
    fn cost_history<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let h = &self.inner.optimizer.cost_history;
        let cols = h.iter().map(Vec::len).max().unwrap_or(0);
        Array2::from_shape_fn((h.len(), cols), |(r, u)| {
            h[r].get(u).copied().unwrap_or(f64::NAN)
        })
        .into_pyarray(py)
    }
    /// J_KL of Theta = 0.
    #[getter]
    fn cost_initial(&self) -> f64 {
        self.inner.plain_ik.cost
    }
    /// J_KL of the returned plan (the best Theta seen).
    #[getter]
    fn cost_final(&self) -> f64 {
        self.inner.optimized.cost
    }
    /// max_n |FK(q*_n) - x_ref_n| in metres.
    #[getter]
    fn tracking_error_max(&self) -> f64 {
        self.inner.optimized.tracking_error_max
    }
    /// Best Theta (O, d).
    #[getter]
    fn theta<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        rows_of(
            &self.inner.optimizer.theta,
            self.inner.optimizer.n_basis,
            self.inner.dof(),
        )
        .into_pyarray(py)
    }
    /// Active joint names, chain order.
    #[getter]
    fn joint_names(&self) -> Vec<String> {
        self.inner.chain.joint_names().to_vec()
    }
    /// Task names, schedule order.
    #[getter]
    fn task_names(&self) -> Vec<String> {
        self.inner
            .reference
            .tasks
            .iter()
            .map(|t| t.name.clone())
            .collect()
    }
    /// Per-task references: {name: {"x_mean" (N,3), "x_cov" (N,3,3), "q_mean" (N,d), "q_cov" (N,d,d)}},
    /// and for pose tasks "quat_mean" (N,4) and "pose_cov" (N,6,6).
    fn task_references<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let out = PyDict::new(py);
        let (n, d) = (self.inner.n_steps(), self.inner.dof());
        for t in &self.inner.reference.tasks {
            let r = PyDict::new(py);
            r.set_item(
                "x_mean",
                Array2::from_shape_fn((n, 3), |(i, a)| t.x_mean[i][a]).into_pyarray(py),
            )?;
            r.set_item(
                "x_cov",
                Array3::from_shape_fn((n, 3, 3), |(i, a, b)| t.x_cov[i][(a, b)]).into_pyarray(py),
            )?;
            r.set_item(
                "q_mean",
                Array2::from_shape_fn((n, d), |(i, a)| t.q_mean[i][a]).into_pyarray(py),
            )?;
            r.set_item(
                "q_cov",
                Array3::from_shape_fn((n, d, d), |(i, a, b)| t.q_cov[i][(a, b)]).into_pyarray(py),
            )?;
            if let Some(p) = &t.pose {
                r.set_item("quat_mean", quat_rows(&p.orientation).into_pyarray(py))?;
                r.set_item("pose_cov", mat6_stack(&p.covariance).into_pyarray(py))?;
            }
            out.set_item(&t.name, r)?;
        }
        Ok(out)
    }
    /// The summary as JSON text (the CLI's summary.json).
    fn summary_json(&self) -> PyResult<String> {
        serde_json::to_string(&self.inner.summary())
            .map_err(|e| TaskseqError::new_err(format!("encoding the summary: {e}")))
    }
    /// Writes the MCAP log (the CLI's plan.mcap) to `path`, atomically, in `format` ("ros2" or
    /// "foxglove-json"), every time shifted by `start_time` seconds.
    #[pyo3(signature = (path, format = "ros2", start_time = 0.0))]
    fn write_mcap(
        &self,
        py: Python<'_>,
        path: std::path::PathBuf,
        format: &str,
        start_time: f64,
    ) -> PyResult<()> {
        let format: taskseq_core::log::LogFormat =
            format.parse().map_err(|e: taskseq_core::Error| {
                pyo3::exceptions::PyValueError::new_err(e.to_string())
            })?;
        let bytes = py
            .detach(|| {
                taskseq_core::log::write_log(
                    &self.inner,
                    std::io::Cursor::new(Vec::new()),
                    format,
                    start_time,
                )
            })
            .map_err(|e| match e {
                taskseq_core::Error::InvalidInput { .. } => {
                    pyo3::exceptions::PyValueError::new_err(e.to_string())
                }
                other => core_err(other),
            })?
            .into_inner();
        sweep::write_atomic_bytes(&path, &bytes)
    }
    /// Writes the trajectory CSV (the CLI's trajectory.csv) to `path`, atomically.
    fn write_csv(&self, path: std::path::PathBuf) -> PyResult<()> {
        let text = taskseq_core::log::trajectory_csv(&self.inner);
        sweep::write_atomic_bytes(&path, text.as_bytes())
    }
    fn __repr__(&self) -> String {
        format!(
            "PlanResult(tasks={:?}, dof={}, n_steps={}, cost_initial={:.1}, cost_final={:.1}, tracking_error_max={:.2e})",
            self.task_names(),
            self.inner.dof(),
            self.inner.n_steps(),
            self.inner.plain_ik.cost,
            self.inner.optimized.cost,
            self.inner.optimized.tracking_error_max
        )
    }
}

/// Runs `work` on its own thread while this one waits without the GIL and checks for signals
/// every 50 ms. A signal (Ctrl-C) raises `cancel`, waits for `work` to stop (the computations
/// check the token) and returns the signal's Python exception (`KeyboardInterrupt`).
fn interruptible<T: Send>(
    py: Python<'_>,
    cancel: &taskseq_core::cancel::CancelToken,
    work: impl FnOnce() -> T + Send,
) -> PyResult<T> {
    let (tx, rx) = std::sync::mpsc::channel::<()>();
    // Shared with the GIL-free waits below (a Receiver alone is not Sync).
    let rx = std::sync::Mutex::new(rx);
    std::thread::scope(|scope| {
        let worker = scope.spawn(move || {
            let r = work();
            let _ = tx.send(());
            r
        });
        loop {
            let finished = py.detach(|| {
                rx.lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .recv_timeout(std::time::Duration::from_millis(50))
                    .is_ok()
            });
            if finished {
                break;
            }
            if let Err(e) = py.check_signals() {
                cancel.cancel();
                let _ = py.detach(|| worker.join());
                return Err(e);
            }
        }
        py.detach(|| worker.join())
            .map_err(|_| PyRuntimeError::new_err("the computing thread panicked; this is a bug"))
    })
}

/// Runs the planner. `schedule_json` is the schedule text; `path` is the schedule file (None for a
/// dict) and `base_dir` where relative paths resolve. `progress`, when given, is called with a
/// dict `{repetition, update, cost, done, total}` after every update (from the planning
/// threads, holding the GIL only for the call).
///
/// The plan runs on its own thread while this one waits without the GIL and checks for signals
/// every 50 ms: Ctrl-C cancels the plan (its evaluations stop at once) and raises
/// `KeyboardInterrupt` here. An exception raised by `progress` cancels the plan the same way and
/// is raised here.
#[pyfunction]
#[pyo3(signature = (schedule_json, path, base_dir, threads=None, seed=None, progress=None))]
fn plan(
    py: Python<'_>,
    schedule_json: &str,
    path: Option<std::path::PathBuf>,
    base_dir: std::path::PathBuf,
    threads: Option<usize>,
    seed: Option<u64>,
    progress: Option<Py<PyAny>>,
) -> PyResult<PlanResult> {
    let cfg = taskseq_core::plan::schedule::PlanConfig::from_json(
        schedule_json,
        path.as_deref(),
        &base_dir,
    )
    .map_err(core_err)?;
    let cancel = taskseq_core::plan::CancelToken::new();
    let options = taskseq_core::plan::PlanOptions {
        threads: threads.unwrap_or(0),
        seed,
        cancel: cancel.clone(),
    };
    let callback_error: std::sync::Mutex<Option<PyErr>> = std::sync::Mutex::new(None);
    let report = |p: taskseq_core::optim::Progress| {
        let Some(f) = &progress else { return };
        if cancel.is_cancelled() {
            return; // the remaining updates of a cancelled plan fail at once; no more reports
        }
        Python::attach(|py| {
            let d = PyDict::new(py);
            let r = (|| -> PyResult<()> {
                d.set_item("repetition", p.repetition)?;
                d.set_item("update", p.update)?;
                d.set_item("cost", p.cost)?;
                d.set_item("done", p.done)?;
                d.set_item("total", p.total)?;
                f.call1(py, (d,))?;
                Ok(())
            })();
            if let Err(e) = r {
                let mut slot = callback_error.lock().unwrap_or_else(|p| p.into_inner());
                slot.get_or_insert(e);
                cancel.cancel();
            }
        });
    };
    let outcome = interruptible(py, &cancel, || {
        taskseq_core::plan::plan(&cfg, &options, &report)
    })?;
    if let Some(e) = callback_error
        .into_inner()
        .unwrap_or_else(|p| p.into_inner())
    {
        return Err(e);
    }
    let inner = outcome.map_err(core_err)?;
    Ok(PlanResult { inner })
}

/// Unpickling of a `PlanResult` (see `PlanResult.__reduce__`).
#[pyfunction]
fn _plan_result_from_bytes(data: &[u8]) -> PyResult<PlanResult> {
    let inner = ciborium::from_reader(data).map_err(|e| {
        PyValueError::new_err(format!(
            "not a pickled taskseq PlanResult of this version: {e}"
        ))
    })?;
    Ok(PlanResult { inner })
}

/// The compiled core of the `taskseq` Python package.
#[pymodule]
fn _taskseq(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("TaskseqError", m.py().get_type::<TaskseqError>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(gmm_fit, m)?)?;
    m.add_function(wrap_pyfunction!(tpgmm_fit, m)?)?;
    m.add_function(wrap_pyfunction!(tpgmm_reproduce, m)?)?;
    m.add_function(wrap_pyfunction!(tp_pose_fit, m)?)?;
    m.add_function(wrap_pyfunction!(tp_pose_reproduce, m)?)?;
    m.add_function(wrap_pyfunction!(pose_gmm_fit, m)?)?;
    m.add_function(wrap_pyfunction!(pose_gmm_score, m)?)?;
    m.add_function(wrap_pyfunction!(pose_gmr_predict, m)?)?;
    m.add_function(wrap_pyfunction!(pose_product, m)?)?;
    m.add_function(wrap_pyfunction!(gmm_score_samples, m)?)?;
    m.add_function(wrap_pyfunction!(gmm_predict_proba, m)?)?;
    m.add_function(wrap_pyfunction!(gmm_sample, m)?)?;
    m.add_function(wrap_pyfunction!(gaussian_product, m)?)?;
    m.add_function(wrap_pyfunction!(kl_gaussian, m)?)?;
    m.add_function(wrap_pyfunction!(kl_variational, m)?)?;
    m.add_function(wrap_pyfunction!(read_joint_states, m)?)?;
    m.add_function(wrap_pyfunction!(demos_from_joints, m)?)?;
    m.add_function(wrap_pyfunction!(align_dtw, m)?)?;
    m.add_class::<Robot>()?;
    m.add_class::<PlanResult>()?;
    m.add_class::<GmrModel>()?;
    m.add_function(wrap_pyfunction!(plan, m)?)?;
    m.add_function(wrap_pyfunction!(_plan_result_from_bytes, m)?)?;
    sweep::register(m)?;
    Ok(())
}
