//! `taskseq.Robot`: a serial chain from a URDF, its FK, Jacobians and limits.

use std::collections::BTreeMap;

use numpy::ndarray::{Array2, Array3};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArray3, PyReadonlyArray2, PyReadonlyArray3};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::{Pair, arr1, core_err, numpy_text};
use taskseq_core::Error;
use taskseq_core::robot::{Chain, ChainOptions};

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
pub(crate) struct Robot {
    pub(crate) chain: Chain,
    /// What rebuilds it (pickling): URDF text, base, tip, active joints, locked values.
    state: RobotState,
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

/// One IK step under a box on dq (docs/METHOD.md 9): the task rows `e` (r, d), the task motion
/// `y` (r), the unconstrained step `c` (d) and the box `lo <= dq <= hi` (d each).
/// Returns `(dq, scale, saturated)`. For the tests against a QP solver.
#[pyfunction]
fn box_step<'py>(
    py: Python<'py>,
    e: PyReadonlyArray2<'py, f64>,
    y: Vec<f64>,
    c: Vec<f64>,
    lo: Vec<f64>,
    hi: Vec<f64>,
) -> PyResult<(Bound<'py, PyArray1<f64>>, f64, usize)> {
    let e = e.as_array();
    let (r, d) = e.dim();
    if y.len() != r || c.len() != d || lo.len() != d || hi.len() != d {
        return Err(PyValueError::new_err(format!(
            "box_step: e is ({r}, {d}); expected y ({r}), c, lo and hi ({d}); got {}, {}, {}, {}",
            y.len(),
            c.len(),
            lo.len(),
            hi.len()
        )));
    }
    let bad = (0..d).find(|&i| lo[i].partial_cmp(&hi[i]).is_none_or(|o| o.is_gt()));
    if let Some(i) = bad {
        return Err(PyValueError::new_err(format!(
            "box_step: joint {i} has an empty box [{}, {}] (lo must be <= hi, both numbers)",
            lo[i], hi[i]
        )));
    }
    let rows: Vec<f64> = e.iter().copied().collect();
    let mut dq = vec![0.0; d];
    let step = taskseq_core::rollout::saturate::BoxSolver::new(d, r)
        .solve(&rows, &y, &c, &lo, &hi, &mut dq);
    Ok((arr1(&dq).into_pyarray(py), step.scale, step.saturated))
}

/// [`box_step`] on n problems in one call, `repeat` times each, every solve cold (as a step
/// whose previous one saturated other joints): `e` (n, r, d), `y` (n, r), `c`, `lo`, `hi`
/// (n, d). Returns `(dq (n, d), scale (n), saturated (n))` of the last pass. For the peer
/// benchmark, which times the call to see the solver's cost without one Python call per step.
#[pyfunction]
#[allow(clippy::type_complexity)]
fn box_steps<'py>(
    py: Python<'py>,
    e: PyReadonlyArray3<'py, f64>,
    y: PyReadonlyArray2<'py, f64>,
    c: PyReadonlyArray2<'py, f64>,
    lo: PyReadonlyArray2<'py, f64>,
    hi: PyReadonlyArray2<'py, f64>,
    repeat: usize,
) -> PyResult<(
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<usize>>,
)> {
    let (e, y, c, lo, hi) = (
        e.as_array(),
        y.as_array(),
        c.as_array(),
        lo.as_array(),
        hi.as_array(),
    );
    let (n, r, d) = e.dim();
    if y.dim() != (n, r) || c.dim() != (n, d) || lo.dim() != (n, d) || hi.dim() != (n, d) {
        return Err(PyValueError::new_err(format!(
            "box_steps: e is ({n}, {r}, {d}); expected y ({n}, {r}) and c, lo, hi ({n}, {d})"
        )));
    }
    if let Some((k, i)) = (0..n)
        .flat_map(|k| (0..d).map(move |i| (k, i)))
        .find(|&(k, i)| {
            lo[(k, i)]
                .partial_cmp(&hi[(k, i)])
                .is_none_or(|o| o.is_gt())
        })
    {
        return Err(PyValueError::new_err(format!(
            "box_steps: problem {k}, joint {i} has an empty box [{}, {}]",
            lo[(k, i)],
            hi[(k, i)]
        )));
    }
    let flat = |a: numpy::ndarray::ArrayView2<f64>| -> Vec<f64> { a.iter().copied().collect() };
    let (rows, ys, cs, los, his) = (
        e.iter().copied().collect::<Vec<f64>>(),
        flat(y),
        flat(c),
        flat(lo),
        flat(hi),
    );
    let mut dq = vec![0.0; n * d];
    let (mut scale, mut saturated) = (vec![1.0; n], vec![0usize; n]);
    let mut solver = taskseq_core::rollout::saturate::BoxSolver::new(d, r);
    for _ in 0..repeat.max(1) {
        for k in 0..n {
            solver.forget();
            let step = solver.solve(
                &rows[k * r * d..(k + 1) * r * d],
                &ys[k * r..(k + 1) * r],
                &cs[k * d..(k + 1) * d],
                &los[k * d..(k + 1) * d],
                &his[k * d..(k + 1) * d],
                &mut dq[k * d..(k + 1) * d],
            );
            scale[k] = step.scale;
            saturated[k] = step.saturated;
        }
    }
    let dq =
        Array2::from_shape_vec((n, d), dq).map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok((
        dq.into_pyarray(py),
        arr1(&scale).into_pyarray(py),
        saturated.into_pyarray(py),
    ))
}

/// Adds this file's functions and classes to the module.
pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Robot>()?;
    m.add_function(wrap_pyfunction!(box_step, m)?)?;
    m.add_function(wrap_pyfunction!(box_steps, m)?)?;
    Ok(())
}
