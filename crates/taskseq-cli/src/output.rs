//! Writing a plan's outputs atomically: everything goes into a hidden staging folder beside the
//! target, which replaces the target only once every file is complete. On any failure (including
//! a full disk) the staging folder is removed, so the target is either the old one or the new one.

use std::io::Write;
use std::path::{Path, PathBuf};

use serde_json::Value;
use taskseq_core::plan::PlanResult;

use crate::failure::{Failure, runtime};
use crate::figures;

fn io_fail(what: &str, path: &Path, e: std::io::Error) -> Failure {
    runtime(format!("{what} {}: {e}", path.display()))
}

/// A staging folder for the outputs of one run.
pub struct Staging {
    target: PathBuf,
    tmp: PathBuf,
    committed: bool,
}

fn sibling(target: &Path, tag: &str) -> PathBuf {
    let name = target
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    target.with_file_name(format!(".{name}.{tag}-{}", std::process::id()))
}

impl Staging {
    /// Creates the staging folder beside `target` (and `target`'s parents), with its `figures/`.
    pub fn new(target: &Path) -> Result<Self, Failure> {
        let s = Self::bare(target)?;
        std::fs::create_dir_all(s.tmp.join("figures"))
            .map_err(|e| io_fail("cannot write into the output folder", &s.tmp, e))?;
        Ok(s)
    }

    /// Creates an empty staging folder beside `target` (and `target`'s parents).
    pub fn bare(target: &Path) -> Result<Self, Failure> {
        let target = if target.file_name().is_none() {
            target.join(".")
        } else {
            target.to_owned()
        };
        if let Some(parent) = target.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent)
                .map_err(|e| io_fail("cannot create the output folder", parent, e))?;
        }
        let tmp = sibling(&target, "tmp");
        let _ = std::fs::remove_dir_all(&tmp);
        std::fs::create_dir_all(&tmp)
            .map_err(|e| io_fail("cannot write into the output folder", &tmp, e))?;
        Ok(Staging {
            target,
            tmp,
            committed: false,
        })
    }

    /// Writes one file of the staging folder.
    pub fn file(&self, rel: &str, bytes: &[u8]) -> Result<(), Failure> {
        let path = self.tmp.join(rel);
        let mut f = std::fs::File::create(&path).map_err(|e| io_fail("cannot create", &path, e))?;
        f.write_all(bytes)
            .map_err(|e| io_fail("cannot write", &path, e))?;
        f.sync_all().map_err(|e| io_fail("cannot write", &path, e))
    }

    /// Writes plan.mcap (in `log`'s format), trajectory.csv, summary.json and the figures into the staging folder.
    pub fn write_all(
        &self,
        result: &PlanResult,
        summary: &Value,
        log: LogChoice,
    ) -> Result<(), Failure> {
        let mcap_path = self.tmp.join("plan.mcap");
        let file = std::fs::File::create(&mcap_path)
            .map_err(|e| io_fail("cannot create", &mcap_path, e))?;
        let w = taskseq_core::log::write_log(
            result,
            std::io::BufWriter::new(file),
            log.format,
            log.start_time,
        )
        .map_err(|e| runtime(format!("{}: {e}", mcap_path.display())))?;
        let file = w
            .into_inner()
            .map_err(|e| io_fail("cannot write", &mcap_path, e.into_error()))?;
        file.sync_all()
            .map_err(|e| io_fail("cannot write", &mcap_path, e))?;
        self.file(
            "trajectory.csv",
            taskseq_core::log::trajectory_csv(result).as_bytes(),
        )?;
        let text = serde_json::to_string_pretty(summary)
            .map_err(|e| runtime(format!("encoding the summary: {e}")))?;
        self.file("summary.json", text.as_bytes())?;
        let figures_dir = self.tmp.join("figures");
        std::fs::create_dir_all(&figures_dir)
            .map_err(|e| io_fail("cannot create", &figures_dir, e))?;
        for (name, svg) in
            figures::all(result).map_err(|e| runtime(format!("drawing the figures: {e}")))?
        {
            self.file(&format!("figures/{name}"), svg.as_bytes())?;
        }
        Ok(())
    }

    /// Moves the staging folder into place, replacing an earlier output folder.
    pub fn commit(mut self) -> Result<(), Failure> {
        let old = sibling(&self.target, "old");
        let had_old = self.target.exists();
        if had_old {
            let _ = std::fs::remove_dir_all(&old);
            std::fs::rename(&self.target, &old)
                .map_err(|e| io_fail("cannot replace", &self.target, e))?;
        }
        if let Err(e) = std::fs::rename(&self.tmp, &self.target) {
            if had_old {
                let _ = std::fs::rename(&old, &self.target);
            }
            return Err(io_fail("cannot move the outputs into", &self.target, e));
        }
        self.committed = true;
        if had_old {
            let _ = std::fs::remove_dir_all(&old);
        }
        Ok(())
    }
}

impl Drop for Staging {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_dir_all(&self.tmp);
        }
    }
}

/// Removes the staging folders and files (`.<name>.tmp-<pid>`, `.<name>.old-<pid>`) that a killed
/// run left in `dir`.
pub fn remove_stale_staging(dir: &Path) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if name.starts_with('.') && (name.contains(".tmp-") || name.contains(".old-")) {
            let p = e.path();
            let _ = std::fs::remove_dir_all(&p).or_else(|_| std::fs::remove_file(&p));
        }
    }
}

/// Writes one file atomically (a temporary file beside it, then a rename).
pub fn write_file_atomic(path: &Path, bytes: &[u8]) -> Result<(), Failure> {
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .map_err(|e| io_fail("cannot create the folder", parent, e))?;
    }
    let tmp = sibling(path, "tmp");
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(io_fail("cannot write", path, e));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("taskseq-output-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn a_staging_folder_that_is_not_committed_leaves_nothing() {
        let dir = temp("drop");
        let target = dir.join("out");
        {
            let s = Staging::new(&target).unwrap();
            s.file("summary.json", b"{}").unwrap();
            // A failure here (e.g. a full disk while writing plan.mcap) drops the staging folder.
        }
        assert!(!target.exists());
        assert_eq!(
            std::fs::read_dir(&dir).unwrap().count(),
            0,
            "staging folder left behind"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn commit_replaces_an_earlier_output_folder_whole() {
        let dir = temp("commit");
        let target = dir.join("out");
        std::fs::create_dir_all(target.join("figures")).unwrap();
        std::fs::write(target.join("stale.txt"), b"old").unwrap();
        let s = Staging::new(&target).unwrap();
        s.file("summary.json", b"{\"new\": true}").unwrap();
        s.commit().unwrap();
        assert!(!target.join("stale.txt").exists());
        assert_eq!(
            std::fs::read(target.join("summary.json")).unwrap(),
            b"{\"new\": true}"
        );
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn write_file_atomic_reports_an_unwritable_place() {
        let dir = temp("atomic");
        std::fs::write(dir.join("file"), b"x").unwrap();
        let e = write_file_atomic(&dir.join("file").join("model.json"), b"{}")
            .err()
            .unwrap();
        assert!(e.message.contains("cannot"), "{}", e.message);
        let _ = std::fs::remove_dir_all(&dir);
    }
}

/// The log format and time offset of plan.mcap.
#[derive(Debug, Clone, Copy)]
pub struct LogChoice {
    /// Encoding.
    pub format: taskseq_core::log::LogFormat,
    /// Offset of every log time, seconds.
    pub start_time: f64,
}
