//! Recordings: joint states read from ROS 2 bags and MCAP files, DTW alignment, and
//! demonstrations cut and resampled from joint samples.

use numpy::ndarray::{Array1, Array2};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::core_err;
use crate::robot::Robot;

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
        .detach(|| taskseq_core::demos::recording::read_joint_states(&path, topic))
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
    taskseq_core::demos::cut::check_dtw_memory(
        r.nrows(),
        qv.nrows(),
        taskseq_core::plan::available_memory(),
        "Q",
    )
    .map_err(core_err)?;
    let d = r.ncols();
    let a: Vec<f64> = r.iter().copied().collect();
    let b: Vec<f64> = qv.iter().copied().collect();
    let out = py.detach(|| taskseq_core::demos::recording::align_dtw(&a, &b, d));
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
    use taskseq_core::demos::cut as c;
    let chain = &robot.chain;
    let d = chain.dof();
    let t = t.as_slice()?.to_vec();
    let qv = q.as_array();
    check_samples(&t, qv.shape(), d)?;
    let flat: Vec<f64> = qv.iter().copied().collect();
    taskseq_core::demos::recording::check_joint_samples("demos_from_joints", &t, &flat, d)
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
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

/// `q` of shape (len(t), d) with len(t) >= 2 (the values: the core's `check_joint_samples`).
fn check_samples(t: &[f64], q_shape: &[usize], d: usize) -> PyResult<()> {
    if q_shape[1] != d || q_shape[0] != t.len() || t.len() < 2 {
        return Err(PyValueError::new_err(format!(
            "q must be (len(t), {d}) with len(t) >= 2, got {q_shape:?} for {} times",
            t.len()
        )));
    }
    Ok(())
}

/// Adds this file's functions and classes to the module.
pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(read_joint_states, m)?)?;
    m.add_function(wrap_pyfunction!(demos_from_joints, m)?)?;
    m.add_function(wrap_pyfunction!(align_dtw, m)?)?;
    Ok(())
}
