//! `taskseq.SequenceModel`: the learned task sequence (see `taskseq.SequenceModel`).

use numpy::{IntoPyArray, PyArray2, PyArray3, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::{core_err, interruptible};
use taskseq_core::mixture::sequence::{
    DurationKind, SequenceConfig, SequenceDemo, SequenceInit, SequenceModel as Model, SwitchStats,
};

/// A bad argument as ValueError with the core's message; other failures as TaskseqError.
fn refused(e: taskseq_core::Error) -> PyErr {
    match e {
        taskseq_core::Error::InvalidInput { .. } => PyValueError::new_err(e.to_string()),
        other => core_err(other),
    }
}

/// A demonstration from `(t, X)` arrays, naming it `where` in errors.
fn demo(
    t: &PyReadonlyArray1<'_, f64>,
    x: &PyReadonlyArray2<'_, f64>,
    at: &str,
) -> PyResult<SequenceDemo> {
    let x = x.as_array();
    let t: Vec<f64> = t.as_array().iter().copied().collect();
    if x.nrows() != t.len() {
        return Err(PyValueError::new_err(format!(
            "{at}: {} times but {} rows of X",
            t.len(),
            x.nrows()
        )));
    }
    let dim = x.ncols();
    SequenceDemo::new(t, x.iter().copied().collect(), dim)
        .map_err(|e| PyValueError::new_err(format!("{at}: {e}")))
}

/// The model's settings from their Python values (`duration` and `init` by name).
fn model_config(
    (n_tasks, states_per_task): (usize, usize),
    duration: &str,
    init: &str,
    (reg_covar, max_iter, tol): (f64, usize, f64),
    seed: u64,
) -> PyResult<SequenceConfig> {
    let duration = match duration {
        "gaussian" => DurationKind::Gaussian,
        "lognormal" => DurationKind::Lognormal,
        other => {
            return Err(PyValueError::new_err(format!(
                "duration: {other:?} is not \"gaussian\" or \"lognormal\""
            )));
        }
    };
    let init = match init {
        "equal-split" => SequenceInit::EqualSplit,
        "kmeans" => SequenceInit::Kmeans,
        other => {
            return Err(PyValueError::new_err(format!(
                "init: {other:?} is not \"equal-split\" or \"kmeans\""
            )));
        }
    };
    Ok(SequenceConfig {
        n_tasks,
        states_per_task,
        duration,
        init,
        reg_covar,
        max_iter,
        tol,
        seed,
        ..Default::default()
    })
}

/// The compiled sequence model (see `taskseq.SequenceModel`).
#[pyclass(module = "taskseq._taskseq")]
struct SequenceModel {
    inner: Model,
}

#[pymethods]
impl SequenceModel {
    /// Fits the model to `demos` ((t, X) pairs), the GIL released.
    #[staticmethod]
    #[pyo3(signature = (demos, n_tasks, states_per_task, duration, init, reg_covar, max_iter, tol, seed))]
    #[allow(clippy::too_many_arguments)]
    fn fit(
        py: Python<'_>,
        demos: Vec<(PyReadonlyArray1<'_, f64>, PyReadonlyArray2<'_, f64>)>,
        n_tasks: usize,
        states_per_task: usize,
        duration: &str,
        init: &str,
        reg_covar: f64,
        max_iter: usize,
        tol: f64,
        seed: u64,
    ) -> PyResult<Self> {
        let demos = demos
            .iter()
            .enumerate()
            .map(|(i, (t, x))| demo(t, x, &format!("demos[{i}]")))
            .collect::<PyResult<Vec<_>>>()?;
        let cfg = model_config(
            (n_tasks, states_per_task),
            duration,
            init,
            (reg_covar, max_iter, tol),
            seed,
        )?;
        let inner = py.detach(|| Model::fit(&demos, &cfg)).map_err(refused)?;
        Ok(SequenceModel { inner })
    }

    /// The task of each sample (Viterbi).
    fn segment(
        &self,
        t: PyReadonlyArray1<'_, f64>,
        x: PyReadonlyArray2<'_, f64>,
    ) -> PyResult<Vec<usize>> {
        self.inner.segment(&demo(&t, &x, "X")?).map_err(refused)
    }

    /// Each state's first sample (Viterbi).
    fn segment_states(
        &self,
        t: PyReadonlyArray1<'_, f64>,
        x: PyReadonlyArray2<'_, f64>,
    ) -> PyResult<Vec<usize>> {
        self.inner
            .segment_states(&demo(&t, &x, "X")?)
            .map_err(refused)
    }

    /// The K - 1 switch times of a demonstration, in its time.
    fn switch_times(
        &self,
        t: PyReadonlyArray1<'_, f64>,
        x: PyReadonlyArray2<'_, f64>,
    ) -> PyResult<Vec<f64>> {
        self.inner
            .switch_times(&demo(&t, &x, "X")?)
            .map_err(refused)
    }

    /// `(log-likelihood, state posteriors (T, S))`.
    fn posteriors<'py>(
        &self,
        py: Python<'py>,
        t: PyReadonlyArray1<'py, f64>,
        x: PyReadonlyArray2<'py, f64>,
    ) -> PyResult<(f64, Bound<'py, PyArray2<f64>>)> {
        let d = demo(&t, &x, "X")?;
        let (ll, occ) = self.inner.posteriors(&d).map_err(refused)?;
        let s = self.inner.n_states();
        let occ = numpy::ndarray::Array2::from_shape_vec((d.len(), s), occ).expect("T x S");
        Ok((ll, occ.into_pyarray(py)))
    }

    /// `(switch times per demonstration, mean, std, mean duration)` over `demos`.
    #[allow(clippy::type_complexity)]
    fn switch_stats(
        &self,
        demos: Vec<(PyReadonlyArray1<'_, f64>, PyReadonlyArray2<'_, f64>)>,
    ) -> PyResult<(Vec<Vec<f64>>, Vec<f64>, Vec<f64>, f64)> {
        let demos = demos
            .iter()
            .enumerate()
            .map(|(i, (t, x))| demo(t, x, &format!("demos[{i}]")))
            .collect::<PyResult<Vec<_>>>()?;
        let (all, s) = self.inner.switch_stats(&demos).map_err(refused)?;
        Ok((all, s.mean, s.std, s.duration))
    }

    #[getter]
    fn means<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let (s, d) = (self.inner.n_states(), self.inner.dim);
        let flat: Vec<f64> = self
            .inner
            .states
            .iter()
            .flat_map(|st| st.mean.iter().copied())
            .collect();
        numpy::ndarray::Array2::from_shape_vec((s, d), flat)
            .expect("S x D")
            .into_pyarray(py)
    }

    #[getter]
    fn covariances<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray3<f64>> {
        let (s, d) = (self.inner.n_states(), self.inner.dim);
        let flat: Vec<f64> = self
            .inner
            .states
            .iter()
            .flat_map(|st| st.covariance.iter().copied())
            .collect();
        numpy::ndarray::Array3::from_shape_vec((s, d, d), flat)
            .expect("S x D x D")
            .into_pyarray(py)
    }

    /// Per state `(mu, sigma, mean s, std s)`.
    #[getter]
    fn durations(&self) -> Vec<(f64, f64, f64, f64)> {
        self.inner
            .durations
            .iter()
            .map(|d| (d.mu, d.sigma, d.mean(), d.std()))
            .collect()
    }

    #[getter]
    fn dt(&self) -> f64 {
        self.inner.dt
    }

    #[getter]
    fn d_max(&self) -> usize {
        self.inner.d_max
    }

    #[getter]
    fn n_iter(&self) -> usize {
        self.inner.n_iter()
    }

    #[getter]
    fn converged(&self) -> bool {
        self.inner.converged()
    }

    #[getter]
    fn lower_bound(&self) -> f64 {
        self.inner.lower_bound()
    }

    #[getter]
    fn lower_bound_history(&self) -> Vec<f64> {
        self.inner.lower_bound_history().to_vec()
    }
}

/// Task activations at `times` (rows of K) from switch means and spreads.
#[pyfunction]
fn sequence_activations<'py>(
    py: Python<'py>,
    mean: Vec<f64>,
    std: Vec<f64>,
    times: PyReadonlyArray1<'py, f64>,
    min_spread: f64,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    if mean.len() != std.len() {
        return Err(PyValueError::new_err(
            "switch means and spreads differ in length",
        ));
    }
    let stats = SwitchStats {
        mean,
        std,
        duration: 0.0,
    };
    let t: Vec<f64> = times.as_array().iter().copied().collect();
    let k = stats.mean.len() + 1;
    let a = stats.activations(&t, min_spread);
    Ok(numpy::ndarray::Array2::from_shape_vec((t.len(), k), a)
        .expect("N x K")
        .into_pyarray(py))
}

/// One demonstration of `learn_sequence`: a path or pattern, or `(t, q)` arrays.
#[derive(FromPyObject)]
enum SequenceInput<'py> {
    /// A file, bag folder or glob pattern (relative to the current directory).
    Path(std::path::PathBuf),
    /// Times and joint rows.
    Arrays((PyReadonlyArray1<'py, f64>, PyReadonlyArray2<'py, f64>)),
}

/// Learns a sequence's schedule on a base schedule (`base_json` from `path`, relative paths
/// against `base_dir`) and returns its JSON text; with `out`, writes the folder as
/// `taskseq sequence learn` does but for the figure. The GIL is released while learning.
#[pyfunction]
#[pyo3(signature = (base_json, path, base_dir, demos, names, topic, space, model, out))]
#[allow(clippy::too_many_arguments, clippy::type_complexity)]
fn learn_sequence(
    py: Python<'_>,
    base_json: &str,
    path: Option<std::path::PathBuf>,
    base_dir: std::path::PathBuf,
    demos: Vec<SequenceInput<'_>>,
    names: Vec<String>,
    topic: &str,
    space: Option<&str>,
    model: ((usize, usize), String, String, (f64, usize, f64), u64),
    out: Option<std::path::PathBuf>,
) -> PyResult<String> {
    use taskseq_core::plan::sequence::{Base, SequenceSettings, learn};
    let (sizes, duration, init, em, seed) = model;
    use taskseq_core::plan::schedule::Space;
    let space = match space {
        None => None,
        Some("position") => Some(Space::Position),
        Some("pose") => Some(Space::Pose),
        Some(other) => {
            return Err(PyValueError::new_err(format!(
                "space: {other:?} is not None, \"position\" or \"pose\""
            )));
        }
    };
    let settings = SequenceSettings {
        model: model_config(sizes, &duration, &init, em, seed)?,
        names,
        space,
    };
    settings.check().map_err(refused)?;
    let base = Base::from_json(base_json, path.as_deref(), &base_dir).map_err(core_err)?;
    let read = read_inputs(py, &base, &demos, topic)?;
    if let Some(out) = &out {
        refuse_holding(out, &base, path.as_deref(), &read)?;
    }
    let cancel = settings.model.cancel.clone();
    let learned = interruptible(py, &cancel, || {
        let learned = learn(&base, &read, &settings)?;
        if let Some(out) = &out {
            let staging = taskseq_core::atomic::Staging::new(out)?;
            for (name, bytes) in learned.files(base.chain())? {
                staging.file(&name, &bytes)?;
            }
            staging.commit()?;
        }
        Ok::<_, taskseq_core::Error>(learned)
    })?
    .map_err(refused)?;
    warn(py, &learned.warnings)?;
    serde_json::to_string(&learned.schedule).map_err(|e| PyValueError::new_err(e.to_string()))
}

/// Python's `warnings.warn` of each message.
fn warn(py: Python<'_>, messages: &[String]) -> PyResult<()> {
    let module = py.import("warnings")?;
    for w in messages {
        module.call_method1("warn", (w.as_str(),))?;
    }
    Ok(())
}

/// The demonstrations of `demos`: paths and patterns (all of them at once, as the CLI's
/// `--demos`, when every item is one: sorted and without repeats; otherwise item by item, in
/// order) and `(t, q)` arrays.
fn read_inputs(
    py: Python<'_>,
    base: &taskseq_core::plan::sequence::Base,
    demos: &[SequenceInput<'_>],
    topic: &str,
) -> PyResult<Vec<taskseq_core::demos::file::Demonstration>> {
    let here = std::path::Path::new(".");
    let pattern = |p: &std::path::PathBuf| p.display().to_string();
    let all_paths: Option<Vec<String>> = demos
        .iter()
        .map(|d| match d {
            SequenceInput::Path(p) => Some(pattern(p)),
            SequenceInput::Arrays(_) => None,
        })
        .collect();
    if let Some(patterns) = all_paths {
        let (got, warnings) = py
            .detach(|| base.read_demos(&patterns, here, topic, "demos"))
            .map_err(core_err)?;
        warn(py, &warnings)?;
        return Ok(got);
    }
    let d = base.chain().dof();
    let mut read = Vec::with_capacity(demos.len());
    for (i, input) in demos.iter().enumerate() {
        let at = format!("demos[{i}]");
        match input {
            SequenceInput::Path(p) => {
                let (got, warnings) = py
                    .detach(|| base.read_demos(&[pattern(p)], here, topic, &at))
                    .map_err(core_err)?;
                warn(py, &warnings)?;
                read.extend(got);
            }
            SequenceInput::Arrays((t, q)) => {
                let q = q.as_array();
                if q.ncols() != d {
                    return Err(PyValueError::new_err(format!(
                        "{at}: q has {} columns, but the chain has {d} joints",
                        q.ncols()
                    )));
                }
                let t = t.as_array().iter().copied().collect();
                let q = q.iter().copied().collect();
                read.push(base.demo_from_joints(&at, t, q).map_err(refused)?);
            }
        }
    }
    Ok(read)
}

/// Refuses an `out` folder that holds an input: the base schedule, its URDF or a demonstration
/// file (the folder is replaced whole).
fn refuse_holding(
    out: &std::path::Path,
    base: &taskseq_core::plan::sequence::Base,
    path: Option<&std::path::Path>,
    read: &[taskseq_core::demos::file::Demonstration],
) -> PyResult<()> {
    let files = path
        .into_iter()
        .chain([base.urdf()])
        .chain(read.iter().map(|d| d.path.as_path()).filter(|p| p.exists()));
    for f in files {
        if taskseq_core::atomic::holds(out, f) {
            return Err(PyValueError::new_err(format!(
                "out: {} would replace the folder holding the input {}; nothing was written (choose another out)",
                out.display(),
                f.display()
            )));
        }
    }
    Ok(())
}

/// Adds this file's class and function to the module.
pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<SequenceModel>()?;
    m.add_function(wrap_pyfunction!(sequence_activations, m)?)?;
    m.add_function(wrap_pyfunction!(learn_sequence, m)?)?;
    Ok(())
}
