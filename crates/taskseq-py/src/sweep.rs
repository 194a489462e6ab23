//! Sweeps and their folder: the variants of a grid, a variant's schedule, the result table, and
//! the core's sweep store and atomic write (`taskseq_core::plan::sweep::store`,
//! `taskseq_core::atomic`), so `taskseq.sweep` keeps the CLI's folder layout by the same code.

use std::path::{Path, PathBuf};

use pyo3::exceptions::{PyOSError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyBytes;
use serde_json::Value;
use taskseq_core::plan::sweep::{self, Variant, store};

use crate::core_err;

fn json_err(what: &str, e: serde_json::Error) -> PyErr {
    PyValueError::new_err(format!("{what}: {e}"))
}

/// The variants of a sweep specification (JSON text of a grid object or a list of override
/// objects) as `[(index, id, overrides_json)]`, `overrides_json` the canonical JSON object of the
/// overrides. With `schedule_json`, every variant is checked against that schedule first
/// (`sweep::check_variants`). Errors name the entry.
#[pyfunction]
#[pyo3(signature = (spec_json, schedule_json = None))]
fn sweep_variants(
    spec_json: &str,
    schedule_json: Option<&str>,
) -> PyResult<Vec<(usize, String, String)>> {
    let spec: serde_json::Value =
        serde_json::from_str(spec_json).map_err(|e| json_err("variants", e))?;
    let vs = sweep::variants(&spec).map_err(core_err)?;
    if let Some(text) = schedule_json {
        let schedule: serde_json::Value =
            serde_json::from_str(text).map_err(|e| json_err("schedule", e))?;
        sweep::check_variants(&schedule, &vs).map_err(core_err)?;
    }
    Ok(vs
        .into_iter()
        .map(|v| (v.index, v.id.clone(), v.overrides_json().to_string()))
        .collect())
}

/// Overrides as (path, value) pairs from `[[path, value], ...]` JSON, in the sweep's order.
fn override_pairs(overrides_json: &str) -> PyResult<Vec<(String, serde_json::Value)>> {
    serde_json::from_str(overrides_json).map_err(|e| json_err("overrides", e))
}

/// The schedule JSON text with one variant's overrides (`[[path, value], ...]` as JSON) written in.
#[pyfunction]
fn sweep_apply(schedule_json: &str, overrides_json: &str) -> PyResult<String> {
    let schedule: serde_json::Value =
        serde_json::from_str(schedule_json).map_err(|e| json_err("schedule", e))?;
    let out =
        sweep::apply_overrides(&schedule, &override_pairs(overrides_json)?).map_err(core_err)?;
    Ok(out.to_string())
}

/// The files a plan of the schedule reads: `(urdf, [[demo files of task k]])`, validating the
/// schedule on the way (errors name the file and field).
#[pyfunction]
#[pyo3(signature = (schedule_json, path, base_dir))]
fn schedule_inputs(
    schedule_json: &str,
    path: Option<PathBuf>,
    base_dir: PathBuf,
) -> PyResult<(PathBuf, Vec<Vec<PathBuf>>)> {
    let cfg = taskseq_core::plan::schedule::PlanConfig::from_json(
        schedule_json,
        path.as_deref(),
        &base_dir,
    )
    .map_err(core_err)?;
    taskseq_core::plan::input_files(&cfg).map_err(core_err)
}

/// The result table of a sweep from its records (JSON list of `{"index", "id", "overrides":
/// [[path, value], ...], "summary": object or null, "error": string or null, "wall_s"}`), as
/// `(results.json text, results.csv text)`; rows in record order.
#[pyfunction]
fn sweep_tables(records_json: &str) -> PyResult<(String, String)> {
    #[derive(serde::Deserialize)]
    struct Record {
        index: usize,
        id: String,
        overrides: Vec<(String, serde_json::Value)>,
        summary: Option<serde_json::Value>,
        error: Option<String>,
        wall_s: f64,
    }
    let records: Vec<Record> =
        serde_json::from_str(records_json).map_err(|e| json_err("sweep records", e))?;
    let rows: Vec<_> = records
        .into_iter()
        .map(|r| {
            let v = sweep::Variant {
                index: r.index,
                id: r.id,
                overrides: r.overrides,
            };
            let outcome = match (&r.summary, &r.error) {
                (_, Some(e)) => Err(e.as_str()),
                (Some(s), None) => Ok(s),
                (None, None) => Err("no outcome"),
            };
            sweep::row(&v, outcome, r.wall_s)
        })
        .collect();
    Ok((sweep::table_json(&rows), sweep::table_csv(&rows)))
}

/// Writes `bytes` to `path` atomically (the core's `atomic::write_file`); a failure is an
/// `OSError` naming the path.
pub(crate) fn write_atomic_bytes(path: &Path, bytes: &[u8]) -> PyResult<()> {
    taskseq_core::atomic::write_file(path, bytes).map_err(|e| PyOSError::new_err(e.to_string()))
}

/// Writes `data` to `path` atomically (a hidden temporary file beside it, then a rename).
#[pyfunction]
fn write_atomic(path: PathBuf, data: &[u8]) -> PyResult<()> {
    write_atomic_bytes(&path, data)
}

/// A variant from its id and overrides JSON object (as `sweep_variants` returns them).
fn variant(id: &str, overrides_json: &str) -> PyResult<Variant> {
    let overrides: serde_json::Map<String, Value> =
        serde_json::from_str(overrides_json).map_err(|e| json_err("overrides", e))?;
    Ok(Variant {
        index: 0,
        id: id.to_owned(),
        overrides: overrides.into_iter().collect(),
    })
}

/// Opens `out` for a sweep (refused, naming `resume=True`, when it already holds one and
/// `resume` is false); returns `out/variants`, created, with a killed run's staging removed.
#[pyfunction]
fn sweep_open(out: PathBuf, resume: bool) -> PyResult<PathBuf> {
    store::refuse_occupied(&out, resume, "resume=True", "out").map_err(core_err)?;
    store::open(&out).map_err(|e| PyOSError::new_err(e.to_string()))
}

/// A finished variant as Python sees it: `(summary_json or None, error or None, wall_s)`.
type FinishedRecord = (Option<String>, Option<String>, f64);

/// The variant an earlier run finished, or None when it is not there, unreadable or recorded
/// for other overrides.
#[pyfunction]
fn sweep_load_finished(
    variants_dir: PathBuf,
    id: &str,
    overrides_json: &str,
) -> PyResult<Option<FinishedRecord>> {
    let v = variant(id, overrides_json)?;
    Ok(store::load_finished(&variants_dir, &v)
        .map(|f| (f.summary.map(|s| s.to_string()), f.error, f.wall_s)))
}

/// Writes `variants_dir/<id>/` whole from `finished` (as `sweep_load_finished` returns it):
/// `summary.json` and `files` (name -> bytes) for a plan that succeeded, `variant.json` always;
/// an error marks a failed plan.
#[pyfunction]
#[pyo3(signature = (variants_dir, id, overrides_json, finished, files = None))]
fn sweep_write_variant(
    py: Python<'_>,
    variants_dir: PathBuf,
    id: &str,
    overrides_json: &str,
    finished: FinishedRecord,
    files: Option<Vec<(String, Bound<'_, PyBytes>)>>,
) -> PyResult<()> {
    let (summary_json, error, wall_s) = finished;
    let v = variant(id, overrides_json)?;
    let summary: Option<Value> = summary_json
        .map(|s| serde_json::from_str(&s).map_err(|e| json_err("summary", e)))
        .transpose()?;
    let outcome = match (&summary, error.as_deref()) {
        (_, Some(e)) => Err(e),
        (Some(s), None) => Ok(s),
        (None, None) => Err("no outcome"),
    };
    let files: Vec<(String, Vec<u8>)> = files
        .unwrap_or_default()
        .into_iter()
        .map(|(name, data)| (name, data.as_bytes().to_vec()))
        .collect();
    py.detach(|| {
        store::write_variant(&variants_dir, &v, outcome, wall_s, |staging| {
            files
                .iter()
                .try_for_each(|(name, data)| staging.file(name, data))
        })
    })
    .map_err(|e| PyOSError::new_err(e.to_string()))
}

/// Adds this file's functions to the module.
pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(sweep_variants, m)?)?;
    m.add_function(wrap_pyfunction!(sweep_apply, m)?)?;
    m.add_function(wrap_pyfunction!(schedule_inputs, m)?)?;
    m.add_function(wrap_pyfunction!(sweep_tables, m)?)?;
    m.add_function(wrap_pyfunction!(write_atomic, m)?)?;
    m.add_function(wrap_pyfunction!(sweep_open, m)?)?;
    m.add_function(wrap_pyfunction!(sweep_load_finished, m)?)?;
    m.add_function(wrap_pyfunction!(sweep_write_variant, m)?)?;
    Ok(())
}
