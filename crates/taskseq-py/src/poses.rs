//! Pose mixtures on R × R³ × S³: EM fits (plain and in frames), scores, manifold GMR and the
//! weighted pose product.

use nalgebra::{Matrix6, UnitQuaternion, Vector3};
use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArray3, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArray3,
};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::mixture::{EmSettings, frame_poses};
use crate::{Pair, arr1, core_err, interruptible};
use taskseq_core::math::frame::FramePose;
use taskseq_core::math::so3;
use taskseq_core::mixture::pose::tp::TpPoseGmm;
use taskseq_core::mixture::pose::{Matrix7, PoseData, PoseGmm, PoseRegressor};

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
#[pyo3(signature = (frames, frame_positions, frame_quaternions, product = "joint"))]
fn tp_pose_reproduce<'py>(
    py: Python<'py>,
    frames: Vec<PoseParams<'py>>,
    frame_positions: PyReadonlyArray3<'py, f64>,
    frame_quaternions: PyReadonlyArray3<'py, f64>,
    product: &str,
) -> PyResult<Bound<'py, PyDict>> {
    let models = frames
        .into_iter()
        .map(pose_gmm_from)
        .collect::<PyResult<Vec<_>>>()?;
    let model = TpPoseGmm::from_frames(models)
        .map_err(core_err)?
        .with_product(crate::mixture::frames_product(product)?);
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
                .map(|(ps, qs, cs, ws)| taskseq_core::blend::pose::pose_product(ps, qs, cs, ws))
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

/// Adds this file's functions and classes to the module.
pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(tp_pose_fit, m)?)?;
    m.add_function(wrap_pyfunction!(tp_pose_reproduce, m)?)?;
    m.add_function(wrap_pyfunction!(pose_gmm_fit, m)?)?;
    m.add_function(wrap_pyfunction!(pose_gmm_score, m)?)?;
    m.add_function(wrap_pyfunction!(pose_gmr_predict, m)?)?;
    m.add_function(wrap_pyfunction!(pose_product, m)?)?;
    Ok(())
}
