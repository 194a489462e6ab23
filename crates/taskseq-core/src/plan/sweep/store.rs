//! A sweep's folder, for both shells (`taskseq sweep` and `taskseq.sweep`): the one layout, the
//! one rule for "this folder already holds a sweep", and the one reader and writer of a
//! variant's record.
//!
//! ```text
//! OUT/results.csv, OUT/results.json     the table (written by the shells, atomically)
//! OUT/variants/<id>/variant.json        {"error", "id", "overrides", "wall_s"}
//! OUT/variants/<id>/summary.json        the plan's summary (absent for a failed variant)
//! OUT/variants/<id>/...                 any further outputs the shell asked for
//! ```
//!
//! A variant's folder is staged beside its place and renamed whole ([`crate::atomic::Staging`]),
//! so after an interrupted sweep every folder under `variants/` is complete, and the hidden
//! staging names a killed run left are removed when the next run opens the folder.

use std::path::{Path, PathBuf};

use serde_json::{Value, json};

use super::Variant;
use crate::atomic::{self, Staging};
use crate::error::{Error, Result};

/// `OUT/variants`.
pub fn variants_dir(out: &Path) -> PathBuf {
    out.join("variants")
}

/// Whether `out` already holds a sweep: `variants/` holds an entry that is not hidden (hidden
/// names are a killed run's staging, which do not count).
pub fn holds_sweep(out: &Path) -> bool {
    std::fs::read_dir(variants_dir(out))
        .map(|d| {
            d.flatten()
                .any(|e| !e.file_name().to_string_lossy().starts_with('.'))
        })
        .unwrap_or(false)
}

/// Refuses to start a sweep in a folder that [`holds_sweep`] unless `resume`. The message names
/// the shell's own flags (`--resume` and `--out`, or `resume=True` and `out`).
///
/// # Errors
///
/// [`Error::Runtime`] saying what to do; it is the only error.
pub fn refuse_occupied(out: &Path, resume: bool, resume_flag: &str, out_flag: &str) -> Result<()> {
    if holds_sweep(out) && !resume {
        return Err(Error::Runtime(format!(
            "{} already holds a sweep; pass {resume_flag} to continue it (finished variants are kept) or choose another {out_flag}",
            out.display()
        )));
    }
    Ok(())
}

/// Opens `out` for a sweep: creates `variants/` and removes stale staging from it. Returns
/// `variants/`.
///
/// # Errors
///
/// [`Error::Runtime`] when the folder cannot be created.
pub fn open(out: &Path) -> Result<PathBuf> {
    let dir = variants_dir(out);
    std::fs::create_dir_all(&dir).map_err(|e| {
        Error::Runtime(format!(
            "cannot create the output folder {}: {e}",
            dir.display()
        ))
    })?;
    atomic::remove_stale(&dir);
    Ok(dir)
}

/// What a finished variant left: its summary (None when its plan failed), its error, and its
/// wall time in seconds.
#[derive(Debug, Clone, PartialEq)]
pub struct Finished {
    /// The plan's summary, or None for a failed variant.
    pub summary: Option<Value>,
    /// The error of a failed variant.
    pub error: Option<String>,
    /// Wall time of the variant, seconds.
    pub wall_s: f64,
}

/// `variant.json`: the id, the overrides, the error (null on success) and the wall time, keys in
/// sorted order, pretty-printed.
pub(crate) fn record_json(id: &str, overrides: &Value, error: Option<&str>, wall_s: f64) -> String {
    let record = json!({"id": id, "overrides": overrides, "error": error, "wall_s": wall_s});
    serde_json::to_string_pretty(&record).unwrap_or_default()
}

/// Reads back the variant an earlier run finished in `variants_dir/<id>/`: None when it is not
/// there, unreadable, or recorded for other overrides (then it is planned again).
pub fn load_finished(variants_dir: &Path, variant: &Variant) -> Option<Finished> {
    let dir = variants_dir.join(&variant.id);
    let record: Value =
        serde_json::from_slice(&std::fs::read(dir.join("variant.json")).ok()?).ok()?;
    if record.get("overrides")? != &variant.overrides_json() {
        return None;
    }
    let wall_s = record.get("wall_s").and_then(Value::as_f64).unwrap_or(0.0);
    match record.get("error").and_then(Value::as_str) {
        Some(e) => Some(Finished {
            summary: None,
            error: Some(e.to_owned()),
            wall_s,
        }),
        None => {
            let summary: Value =
                serde_json::from_slice(&std::fs::read(dir.join("summary.json")).ok()?).ok()?;
            Some(Finished {
                summary: Some(summary),
                error: None,
                wall_s,
            })
        }
    }
}

/// Writes `variants_dir/<id>/` whole: `summary.json` (pretty-printed) for a plan that succeeded
/// or nothing for one that failed, whatever `more` writes into the staging folder (the shells'
/// further outputs), then `variant.json`; the folder replaces an earlier one of that id.
pub fn write_variant(
    variants_dir: &Path,
    variant: &Variant,
    outcome: std::result::Result<&Value, &str>,
    wall_s: f64,
    more: impl FnOnce(&Staging) -> Result<()>,
) -> Result<()> {
    let staging = Staging::new(&variants_dir.join(&variant.id))?;
    if let Ok(summary) = outcome {
        let text = serde_json::to_string_pretty(summary)
            .map_err(|e| Error::Runtime(format!("encoding the summary: {e}")))?;
        staging.file("summary.json", text.as_bytes())?;
        more(&staging)?;
    }
    let record = record_json(
        &variant.id,
        &variant.overrides_json(),
        outcome.err(),
        wall_s,
    );
    staging.file("variant.json", record.as_bytes())?;
    staging.commit()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::sweep::variants;

    fn temp(tag: &str) -> crate::atomic::TestDir {
        crate::atomic::TestDir::new(&format!("store-{tag}"), false)
    }

    #[test]
    fn a_variant_written_is_read_back_and_only_for_its_overrides() {
        let out = temp("roundtrip");
        let vs = variants(&json!({"optimizer.seed": [0, 1, 2]})).unwrap();
        let dir = open(&out).unwrap();
        let summary = json!({"cost_final": 1.5, "timings": {"total_s": 0.25}});
        write_variant(&dir, &vs[0], Ok(&summary), 0.5, |s| {
            s.file("extra.txt", b"x")
        })
        .unwrap();
        write_variant(&dir, &vs[1], Err("it failed"), 0.125, |_| unreachable!()).unwrap();
        assert_eq!(
            load_finished(&dir, &vs[0]),
            Some(Finished {
                summary: Some(summary),
                error: None,
                wall_s: 0.5
            })
        );
        assert!(dir.join(&vs[0].id).join("extra.txt").exists());
        let failed = load_finished(&dir, &vs[1]).unwrap();
        assert_eq!(
            (failed.summary, failed.error.as_deref()),
            (None, Some("it failed"))
        );
        assert!(!dir.join(&vs[1].id).join("summary.json").exists());
        assert_eq!(load_finished(&dir, &vs[2]), None);
        // A folder recorded for other overrides is not this variant's.
        std::fs::rename(dir.join(&vs[0].id), dir.join(&vs[2].id)).unwrap();
        assert_eq!(load_finished(&dir, &vs[2]), None);
        let text = std::fs::read_to_string(dir.join(&vs[1].id).join("variant.json")).unwrap();
        assert_eq!(
            text,
            format!(
                "{{\n  \"error\": \"it failed\",\n  \"id\": \"{}\",\n  \"overrides\": {{\n    \"optimizer.seed\": 1\n  }},\n  \"wall_s\": 0.125\n}}",
                vs[1].id
            )
        );
    }

    #[test]
    fn only_stale_staging_is_not_a_sweep_and_is_removed_on_open() {
        let out = temp("occupied");
        let stale = variants_dir(&out).join(".abc.tmp-1-0");
        std::fs::create_dir_all(&stale).unwrap();
        assert!(!holds_sweep(&out));
        refuse_occupied(&out, false, "--resume", "--out").unwrap();
        open(&out).unwrap();
        assert!(!stale.exists());
        std::fs::create_dir_all(variants_dir(&out).join("abc")).unwrap();
        assert!(holds_sweep(&out));
        let e = refuse_occupied(&out, false, "--resume", "--out")
            .unwrap_err()
            .to_string();
        assert!(
            e.ends_with("already holds a sweep; pass --resume to continue it (finished variants are kept) or choose another --out"),
            "{e}"
        );
        assert!(refuse_occupied(&out, true, "--resume", "--out").is_ok());
    }
}
