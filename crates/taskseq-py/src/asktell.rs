//! `taskseq.AskTell`: a plan's optimization driven by ask/tell (see `taskseq.AskTell`).

use std::path::PathBuf;
use std::sync::{Mutex, MutexGuard};

use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::exceptions::{PyOSError, PyValueError};
use pyo3::prelude::*;

use crate::core_err;
use crate::planning::PlanResult;
use crate::sweep::write_atomic_bytes;
use taskseq_core::plan::AskTellState;
use taskseq_core::plan::schedule::{OptimizerMethod, PlanConfig};

/// `(t, q)` as numpy arrays.
type Timed<'py> = (Bound<'py, PyArray1<f64>>, Bound<'py, PyArray2<f64>>);

/// The compiled ask/tell driver (see `taskseq.AskTell`).
#[pyclass(module = "taskseq._taskseq")]
struct AskTell {
    inner: Mutex<taskseq_core::plan::AskTell>,
}

/// A bad call (sizes, values, a finished run) as ValueError with the core's message.
fn refused(e: taskseq_core::Error) -> PyErr {
    match e {
        taskseq_core::Error::InvalidInput { .. } => PyValueError::new_err(e.to_string()),
        other => core_err(other),
    }
}

/// The schedule spelling of a method (`None`: the schedule's).
fn method(name: Option<&str>) -> PyResult<Option<OptimizerMethod>> {
    let Some(name) = name else { return Ok(None) };
    serde_json::from_value(serde_json::Value::String(name.to_owned()))
        .map(Some)
        .map_err(|_| {
            PyValueError::new_err(format!(
                "method: {name:?} is not one of \"auto\", \"cmaes\", \"pi2-cma\", \"pi2\""
            ))
        })
}

impl AskTell {
    fn get(&self) -> MutexGuard<'_, taskseq_core::plan::AskTell> {
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }
}

#[pymethods]
impl AskTell {
    /// Prepares the schedule (text, file, base folder as `taskseq.plan`'s) and starts its
    /// optimizer, the GIL released.
    #[new]
    #[pyo3(signature = (schedule_json, path, base_dir, method_name=None, seed=None))]
    fn new(
        py: Python<'_>,
        schedule_json: &str,
        path: Option<PathBuf>,
        base_dir: PathBuf,
        method_name: Option<&str>,
        seed: Option<u64>,
    ) -> PyResult<Self> {
        let m = method(method_name)?;
        let inner = py
            .detach(|| {
                let cfg = PlanConfig::from_json(schedule_json, path.as_deref(), &base_dir)
                    .and_then(|c| c.check())?;
                taskseq_core::plan::AskTell::new(&cfg, m, seed)
            })
            .map_err(refused)?;
        Ok(AskTell {
            inner: Mutex::new(inner),
        })
    }

    /// Goes on from a state saved by `save`.
    #[staticmethod]
    fn load(py: Python<'_>, path: PathBuf) -> PyResult<Self> {
        let text = std::fs::read_to_string(&path)
            .map_err(|e| PyOSError::new_err(format!("{}: {e}", path.display())))?;
        let inner = py
            .detach(|| {
                let state = AskTellState::from_json(&text, &path.display().to_string())?;
                taskseq_core::plan::AskTell::load(&state)
            })
            .map_err(refused)?;
        Ok(AskTell {
            inner: Mutex::new(inner),
        })
    }

    /// The batch to evaluate (population x n_params), or None at the end.
    fn ask<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray2<f64>>> {
        let a = self.get();
        let batch = a.ask()?;
        let n = a.n_params();
        let flat: Vec<f64> = batch.iter().flatten().copied().collect();
        let rows = batch.len();
        Some(
            numpy::ndarray::Array2::from_shape_vec((rows, n), flat)
                .expect("rows of n_params")
                .into_pyarray(py),
        )
    }

    /// Tells the batch's costs (the optimizer's update runs with the GIL released).
    fn tell(&self, py: Python<'_>, costs: PyReadonlyArray1<'_, f64>) -> PyResult<()> {
        let costs: Vec<f64> = costs.as_array().iter().copied().collect();
        py.detach(|| self.get().tell(&costs)).map_err(refused)
    }

    /// `(t, q)` of a Theta on the plan's grid, or at `rate` Hz.
    #[pyo3(signature = (theta, rate=None))]
    fn trajectory<'py>(
        &self,
        py: Python<'py>,
        theta: PyReadonlyArray1<'py, f64>,
        rate: Option<f64>,
    ) -> PyResult<Timed<'py>> {
        let theta: Vec<f64> = theta.as_array().iter().copied().collect();
        // The lock is taken and released without the GIL (holding it across `detach` would
        // deadlock with a thread that holds the GIL and waits for the lock).
        let (d, (t, q)) = py
            .detach(|| {
                let a = self.get();
                let d = a.joint_names().len();
                match rate {
                    None => a.trajectory(&theta),
                    Some(r) => a.trajectory_at(&theta, r),
                }
                .map(|tq| (d, tq))
            })
            .map_err(refused)?;
        let n = t.len();
        let q = numpy::ndarray::Array2::from_shape_vec((n, d), q).expect("N x d");
        Ok((t.into_pyarray(py), q.into_pyarray(py)))
    }

    /// The plan's objective of a measured trajectory.
    fn cost(
        &self,
        py: Python<'_>,
        t: PyReadonlyArray1<'_, f64>,
        q: PyReadonlyArray2<'_, f64>,
    ) -> PyResult<f64> {
        let q = q.as_array();
        let cols = q.ncols();
        let t: Vec<f64> = t.as_array().iter().copied().collect();
        let q: Vec<f64> = q.iter().copied().collect();
        py.detach(|| {
            let a = self.get();
            let d = a.joint_names().len();
            if cols != d {
                return Err(taskseq_core::Error::invalid(
                    "q",
                    format!("{cols} columns, but the chain has {d} joints"),
                ));
            }
            a.cost(&t, &q)
        })
        .map_err(refused)
    }

    /// `(theta, cost)` of the best so far, or None before the first tell.
    #[getter]
    fn best<'py>(&self, py: Python<'py>) -> Option<(Bound<'py, PyArray1<f64>>, f64)> {
        let a = self.get();
        a.best().map(|(t, c)| (t.to_vec().into_pyarray(py), c))
    }

    #[getter]
    fn done(&self) -> bool {
        self.get().done()
    }

    #[getter]
    fn n_params(&self) -> usize {
        self.get().n_params()
    }

    #[getter]
    fn method(&self) -> &'static str {
        self.get().method().name()
    }

    #[getter]
    fn seed(&self) -> u64 {
        self.get().seed()
    }

    #[getter]
    fn batches_told(&self) -> usize {
        self.get().batches_told()
    }

    #[getter]
    fn joint_names(&self) -> Vec<String> {
        self.get().joint_names().to_vec()
    }

    /// The optimizer's last `(repetition, update)`, or None before the first update.
    #[getter]
    fn update(&self) -> Option<(usize, usize)> {
        self.get().progress().map(|p| (p.repetition, p.update))
    }

    /// The plan of the finished optimization.
    fn result(&self, py: Python<'_>) -> PyResult<PlanResult> {
        let inner = py.detach(|| self.get().result()).map_err(refused)?;
        Ok(PlanResult { inner })
    }

    /// Writes the state (JSON) atomically.
    fn save(&self, path: PathBuf) -> PyResult<()> {
        let text = self.get().state().to_json();
        write_atomic_bytes(&path, text.as_bytes())
    }
}

/// Adds this file's class to the module.
pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<AskTell>()?;
    Ok(())
}
