//! `taskseq.Executor`: a plan run against a live state (see `taskseq.Executor`).

use numpy::{IntoPyArray, PyArray1, PyReadonlyArray1};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::core_err;
use crate::planning::PlanResult;

/// The compiled executor (see `taskseq.Executor`).
#[pyclass(module = "taskseq._taskseq")]
struct Executor {
    inner: taskseq_core::execute::Executor,
    q: Vec<f64>,
}

/// A bad call (posture, frame, speed, rate) as ValueError with the core's message.
fn refused(e: taskseq_core::Error) -> PyErr {
    match e {
        taskseq_core::Error::InvalidInput { .. } => PyValueError::new_err(e.to_string()),
        other => core_err(other),
    }
}

impl Executor {
    /// `q` into the posture buffer (any strides); the core checks length and values.
    fn load(&mut self, q: &PyReadonlyArray1<'_, f64>) {
        self.q.clear();
        self.q.extend(q.as_array().iter().copied());
    }
}

#[pymethods]
impl Executor {
    #[new]
    fn new(result: &Bound<'_, PlanResult>, rate: f64) -> PyResult<Self> {
        let inner =
            taskseq_core::execute::Executor::new(&result.get().inner, rate).map_err(refused)?;
        let d = inner.limits().dof();
        Ok(Executor {
            inner,
            q: Vec::with_capacity(d.max(64)),
        })
    }

    fn start(&mut self, q: PyReadonlyArray1<'_, f64>) -> PyResult<()> {
        self.load(&q);
        let Executor { inner, q } = self;
        inner.start(q).map_err(refused)
    }

    /// One period with the GIL released; the commanded positions.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        q: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        self.load(&q);
        let Executor { inner, q } = self;
        let out = py
            .detach(|| inner.step(q).map(|c| c.q.to_vec()))
            .map_err(refused)?;
        Ok(out.into_pyarray(py))
    }

    #[getter]
    fn velocity<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.inner.command().qd.to_vec().into_pyarray(py)
    }

    #[getter]
    fn acceleration<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.inner.command().qdd.to_vec().into_pyarray(py)
    }

    #[getter]
    fn position<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.inner.command().q.to_vec().into_pyarray(py)
    }

    #[pyo3(signature = (task, frame, position, orientation, replan))]
    fn set_frame(
        &mut self,
        task: &str,
        frame: &str,
        position: [f64; 3],
        orientation: Option<[f64; 4]>,
        replan: bool,
    ) -> PyResult<()> {
        self.inner
            .set_frame(task, frame, position, orientation, replan)
            .map_err(refused)
    }

    fn last_replan(&self) -> Option<(f64, f64)> {
        self.inner.last_replan()
    }

    fn set_speed(&mut self, speed: f64) -> PyResult<()> {
        self.inner.set_speed(speed).map_err(refused)
    }

    #[getter]
    fn phase(&self) -> f64 {
        self.inner.phase()
    }

    #[getter]
    fn duration(&self) -> f64 {
        self.inner.duration()
    }

    #[getter]
    fn period(&self) -> f64 {
        self.inner.period()
    }

    #[getter]
    fn done(&self) -> bool {
        self.inner.done()
    }

    #[getter]
    fn stage(&self) -> &'static str {
        use taskseq_core::execute::Stage;
        match self.inner.stage() {
            Stage::Idle => "idle",
            Stage::Approach => "approach",
            Stage::Track => "track",
            Stage::Settle => "settle",
            _ => "done",
        }
    }

    #[getter]
    fn frame_change_computing(&self) -> bool {
        self.inner.frame_change_computing()
    }

    #[getter]
    fn frame_change_pending(&self) -> bool {
        self.inner.frame_change_pending()
    }

    fn take_frame_error(&self) -> Option<String> {
        self.inner.take_frame_error()
    }

    fn limits<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let l = self.inner.limits();
        let d = PyDict::new(py);
        d.set_item("lower", l.lower.clone().into_pyarray(py))?;
        d.set_item("upper", l.upper.clone().into_pyarray(py))?;
        d.set_item("velocity", l.velocity.clone().into_pyarray(py))?;
        d.set_item("acceleration", l.acceleration.clone().into_pyarray(py))?;
        d.set_item("jerk", l.jerk.clone().into_pyarray(py))?;
        Ok(d)
    }

    fn stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = self.inner.stats();
        let d = PyDict::new(py);
        d.set_item("steps", s.steps)?;
        d.set_item("overruns", s.overruns)?;
        d.set_item("max_step_s", s.max_step_s)?;
        d.set_item("limited", s.limited)?;
        d.set_item("swaps", s.swaps)?;
        d.set_item("step_p50_s", s.step_time_quantile(0.5))?;
        d.set_item("step_p99_s", s.step_time_quantile(0.99))?;
        Ok(d)
    }
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Executor>()
}
