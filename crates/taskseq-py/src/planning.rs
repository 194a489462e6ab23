//! Planning: `taskseq.plan` and the `PlanResult` it returns (numpy views of every trajectory,
//! reference and report, the summary, the MCAP and CSV writers, pickling).

use numpy::ndarray::{Array2, Array3};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArray3};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};

use crate::{TaskseqError, arr1, arr2, core_err, interruptible};

/// The result of `taskseq.plan` (see `taskseq.PlanResult`).
#[pyclass(frozen, module = "taskseq._taskseq")]
pub(crate) struct PlanResult {
    pub(crate) inner: taskseq_core::plan::PlanResult,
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
    /// The plan at a controller's rate (see `taskseq.PlanResult.resample`): `(t, q, qd, qdd,
    /// report JSON)`; `speed = None` is the fastest retime (`"max"`). Bad `rate`, `speed` or
    /// `start` raise ValueError, the rest TaskseqError.
    #[pyo3(signature = (rate, speed, start))]
    #[allow(clippy::type_complexity)]
    fn resample<'py>(
        &self,
        py: Python<'py>,
        rate: f64,
        speed: Option<f64>,
        start: Option<Vec<f64>>,
    ) -> PyResult<(
        Bound<'py, PyArray1<f64>>,
        Bound<'py, PyArray2<f64>>,
        Bound<'py, PyArray2<f64>>,
        Bound<'py, PyArray2<f64>>,
        String,
    )> {
        use taskseq_core::motion::{Resample, Speed};
        let spec = Resample {
            rate,
            speed: speed.map_or(Speed::Max, Speed::Factor),
            start,
        };
        let out = py
            .detach(|| self.inner.resample(&spec))
            .map_err(|e| match &e {
                taskseq_core::Error::InvalidInput { what, .. }
                    if what == "rate" || what == "speed" || what.starts_with("start") =>
                {
                    PyValueError::new_err(e.to_string())
                }
                _ => core_err(e),
            })?;
        let names = self.inner.chain.joint_names();
        let stretches: Vec<serde_json::Value> = out
            .stretches
            .iter()
            .map(|s| {
                serde_json::json!({
                    "start": s.start, "end": s.end, "plan_start": s.plan_start,
                    "plan_end": s.plan_end, "factor": s.factor, "limit": s.bound.name(),
                    "joint": names[s.joint],
                })
            })
            .collect();
        let report = serde_json::json!({
            "rate": rate, "speed": speed.map_or(serde_json::json!("max"), serde_json::Value::from), "dt": out.dt,
            "plan_start": out.plan_start, "plan_end": out.plan_end,
            "plan_duration_nominal": out.plan_duration_nominal,
            "approach_duration": out.approach_duration(), "stop_duration": out.stop_duration(),
            "stretch_duration": out.stretch_duration(), "stretches": stretches,
        });
        let (n, d) = (out.len(), out.dof);
        Ok((
            arr1(&out.t).into_pyarray(py),
            rows_of(&out.q, n, d).into_pyarray(py),
            rows_of(&out.qd, n, d).into_pyarray(py),
            rows_of(&out.qdd, n, d).into_pyarray(py),
            report.to_string(),
        ))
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
        crate::sweep::write_atomic_bytes(&path, &bytes)
    }
    /// Writes an executed trajectory as a ROS 2 MCAP (see `taskseq.PlanResult.write_executed_mcap`),
    /// atomically.
    fn write_executed_mcap(
        &self,
        py: Python<'_>,
        path: std::path::PathBuf,
        t: numpy::PyReadonlyArray1<'_, f64>,
        q: numpy::PyReadonlyArray2<'_, f64>,
        start_time: f64,
    ) -> PyResult<()> {
        if !(start_time >= 0.0 && start_time.is_finite()) {
            return Err(PyValueError::new_err(format!(
                "start_time: must be finite and >= 0, got {start_time}"
            )));
        }
        let t: Vec<f64> = t.as_array().iter().copied().collect();
        let q: Vec<f64> = q.as_array().iter().copied().collect();
        let ns = (start_time * 1e9).round() as u64;
        let bytes = py
            .detach(|| {
                taskseq_core::log::ros2::write_executed_mcap(
                    &self.inner,
                    &t,
                    &q,
                    ns,
                    std::io::Cursor::new(Vec::new()),
                )
            })
            .map_err(|e| match e {
                taskseq_core::Error::InvalidInput { .. } => PyValueError::new_err(e.to_string()),
                other => core_err(other),
            })?
            .into_inner();
        crate::sweep::write_atomic_bytes(&path, &bytes)
    }
    /// Writes the trajectory CSV (the CLI's trajectory.csv) to `path`, atomically.
    fn write_csv(&self, path: std::path::PathBuf) -> PyResult<()> {
        let text = taskseq_core::log::trajectory_csv(&self.inner);
        crate::sweep::write_atomic_bytes(&path, text.as_bytes())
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
    .and_then(|c| c.check())
    .map_err(core_err)?;
    let cancel = taskseq_core::cancel::CancelToken::new();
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

/// Adds this file's functions and classes to the module.
pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(plan, m)?)?;
    m.add_function(wrap_pyfunction!(_plan_result_from_bytes, m)?)?;
    m.add_class::<PlanResult>()?;
    Ok(())
}
