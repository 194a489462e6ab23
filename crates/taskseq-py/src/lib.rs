//! Python bindings of taskseq-core: the compiled module `taskseq._taskseq`.
//!
//! A thin shell: it converts numpy arrays to and from nalgebra, releases the GIL (`py.detach`)
//! around every core computation, and maps every core error to `taskseq.TaskseqError` (a
//! `ValueError` subclass). The scikit-learn-like classes and argument validation with friendly
//! messages live in the pure-Python package `taskseq` (python/taskseq/) on top of this.
//!
//! One file per concern: `mixture.rs` (GMMs, TP-GMMs, GMR, products, KL), `poses.rs` (pose
//! mixtures), `robot.rs` (`Robot`), `recordings.rs` (joint logs, DTW, demonstrations),
//! `planning.rs` (`plan`, `PlanResult`), `sweep.rs` (sweeps and their folder); this file holds
//! the conversions and the module.

use nalgebra::{DMatrix, DVector};
use numpy::ndarray::{Array1, Array2, Array3, ArrayView2, ArrayView3};
use numpy::{PyArray1, PyArray2, PyArray3};
use pyo3::create_exception;
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;

use taskseq_core::Error;

mod asktell;
mod execute;
mod mixture;
mod planning;
mod poses;
mod recordings;
mod robot;
mod sequence;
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

/// The compiled core of the `taskseq` Python package.
#[pymodule]
fn _taskseq(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("TaskseqError", m.py().get_type::<TaskseqError>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    mixture::register(m)?;
    poses::register(m)?;
    recordings::register(m)?;
    robot::register(m)?;
    planning::register(m)?;
    execute::register(m)?;
    asktell::register(m)?;
    sequence::register(m)?;
    sweep::register(m)?;
    Ok(())
}
