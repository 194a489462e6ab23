//! Outputs that appear whole or not at all, for both shells: a file written beside its place and
//! renamed ([`write_file`]), a folder staged beside its place and renamed over the old one
//! ([`Staging`]), and the removal of what a killed run left ([`remove_stale`]).
//!
//! Staging names are hidden siblings, `.<name>.tmp-<pid>-<n>` (and `.<name>.old-<pid>-<n>` for
//! the folder being replaced), so a reader of the folder never sees a half-written output and a
//! later run recognizes the leftovers of a killed one.
//!
//! ```
//! let dir = std::env::temp_dir().join(format!("taskseq-atomic-doc-{}", std::process::id()));
//! let staging = taskseq_core::atomic::Staging::new(&dir.join("out"))?;
//! staging.file("a.txt", b"one")?;
//! staging.commit()?;
//! assert_eq!(std::fs::read(dir.join("out/a.txt")).unwrap(), b"one");
//! # std::fs::remove_dir_all(&dir).unwrap();
//! # Ok::<(), taskseq_core::Error>(())
//! ```

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::error::{Error, Result};

/// An I/O failure as both shells report it: what was tried, on which path, and why.
fn io_error(what: &str, path: &Path, e: std::io::Error) -> Error {
    Error::Runtime(format!("{what} {}: {e}", path.display()))
}

/// The canonical form of `p`, also for a path that does not exist yet: the part that exists is
/// made canonical by the file system (symbolic links resolved), and the rest, which will be
/// created as real folders, is appended with `.` and `..` resolved lexically, which is exact for
/// folders without links.
pub fn canonical(p: &Path) -> PathBuf {
    use std::path::Component;
    let absolute = if p.is_absolute() {
        p.to_owned()
    } else {
        std::env::current_dir().unwrap_or_default().join(p)
    };
    let mut here = PathBuf::new();
    let mut exists = true;
    for part in absolute.components() {
        match part {
            Component::CurDir => {}
            Component::ParentDir => {
                here.pop();
            }
            other => {
                here.push(other);
                if exists {
                    match here.canonicalize() {
                        Ok(c) => here = c,
                        Err(_) => exists = false,
                    }
                }
            }
        }
    }
    here
}

/// Whether `path` is `folder` or lies inside it, both made [`canonical`]: a folder output that
/// would replace an input.
pub fn holds(folder: &Path, path: &Path) -> bool {
    canonical(path).starts_with(canonical(folder))
}

/// A hidden sibling of `target` unique to this process and call: `.<name>.<tag>-<pid>-<n>`.
fn sibling(target: &Path, tag: &str) -> PathBuf {
    static NEXT: AtomicU64 = AtomicU64::new(0);
    let name = target
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    let n = NEXT.fetch_add(1, Ordering::Relaxed);
    target.with_file_name(format!(".{name}.{tag}-{}-{n}", std::process::id()))
}

/// Whether `name` is a staging name of this module (a killed run's leftover when no run is on).
pub fn is_staging_name(name: &str) -> bool {
    name.starts_with('.') && (name.contains(".tmp-") || name.contains(".old-"))
}

/// Writes `bytes` to `path` atomically: into a hidden temporary file beside it, synced, then
/// renamed over `path` (the parents are created). On failure nothing is left behind and `path`
/// keeps its old content.
pub fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|e| {
            Error::Runtime(format!(
                "cannot write {}: cannot create its folder {}: {e}",
                path.display(),
                parent.display()
            ))
        })?;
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
        return Err(io_error("cannot write", path, e));
    }
    Ok(())
}

/// A folder staged beside its target: files are written into it, and [`Staging::commit`]
/// replaces the target with it whole. Dropped without a commit, it is removed.
#[derive(Debug)]
pub struct Staging {
    target: PathBuf,
    tmp: PathBuf,
    committed: bool,
}

impl Staging {
    /// Creates an empty staging folder beside `target` (and `target`'s parents).
    pub fn new(target: &Path) -> Result<Self> {
        let target = if target.file_name().is_none() {
            target.join(".")
        } else {
            target.to_owned()
        };
        if let Some(parent) = target.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent)
                .map_err(|e| io_error("cannot create the output folder", parent, e))?;
        }
        let tmp = sibling(&target, "tmp");
        std::fs::create_dir_all(&tmp)
            .map_err(|e| io_error("cannot write into the output folder", &tmp, e))?;
        Ok(Staging {
            target,
            tmp,
            committed: false,
        })
    }

    /// The staging folder itself (for writers that open their own files in it).
    pub fn path(&self) -> &Path {
        &self.tmp
    }

    /// Writes the file `rel` (a path relative to the folder, its parents created) and syncs it.
    pub fn file(&self, rel: &str, bytes: &[u8]) -> Result<()> {
        let path = self.tmp.join(rel);
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).map_err(|e| io_error("cannot create", parent, e))?;
        }
        let mut f =
            std::fs::File::create(&path).map_err(|e| io_error("cannot create", &path, e))?;
        f.write_all(bytes)
            .map_err(|e| io_error("cannot write", &path, e))?;
        f.sync_all().map_err(|e| io_error("cannot write", &path, e))
    }

    /// Moves the staging folder into place, replacing an earlier folder of that name (restored if
    /// the move fails).
    pub fn commit(mut self) -> Result<()> {
        let old = sibling(&self.target, "old");
        let had_old = self.target.exists();
        if had_old {
            std::fs::rename(&self.target, &old)
                .map_err(|e| io_error("cannot replace", &self.target, e))?;
        }
        if let Err(e) = std::fs::rename(&self.tmp, &self.target) {
            if had_old {
                let _ = std::fs::rename(&old, &self.target);
            }
            return Err(io_error("cannot move the outputs into", &self.target, e));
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

/// Removes the staging folders and files ([`is_staging_name`]) that a killed run left in `dir`.
pub fn remove_stale(dir: &Path) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        if is_staging_name(&e.file_name().to_string_lossy()) {
            let p = e.path();
            let _ = std::fs::remove_dir_all(&p).or_else(|_| std::fs::remove_file(&p));
        }
    }
}

/// A temporary folder for the crate's tests, unique per process and tag, removed when dropped
/// (so a test run leaves nothing in the system's temporary folder).
#[cfg(test)]
pub(crate) struct TestDir(PathBuf);

#[cfg(test)]
impl TestDir {
    /// `taskseq-<tag>-<pid>` in the temporary folder, emptied; created when `create` is set.
    pub(crate) fn new(tag: &str, create: bool) -> Self {
        let d = std::env::temp_dir().join(format!("taskseq-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        if create {
            std::fs::create_dir_all(&d).unwrap();
        }
        TestDir(d)
    }
}

#[cfg(test)]
impl std::ops::Deref for TestDir {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

#[cfg(test)]
impl Drop for TestDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp(tag: &str) -> TestDir {
        TestDir::new(&format!("atomic-{tag}"), true)
    }

    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn a_staging_folder_that_is_not_committed_leaves_nothing() {
        let d = temp("drop");
        {
            let s = Staging::new(&d.join("out")).unwrap();
            s.file("figures/a.svg", b"x").unwrap();
            assert!(is_staging_name(
                &s.path().file_name().unwrap().to_string_lossy()
            ));
        }
        assert!(names(&d).is_empty());
    }

    #[test]
    fn commit_replaces_an_earlier_folder_whole() {
        let d = temp("commit");
        let s = Staging::new(&d.join("out")).unwrap();
        s.file("old.txt", b"old").unwrap();
        s.commit().unwrap();
        let s = Staging::new(&d.join("out")).unwrap();
        s.file("new.txt", b"new").unwrap();
        s.commit().unwrap();
        assert_eq!(names(&d), ["out"]);
        assert_eq!(names(&d.join("out")), ["new.txt"]);
    }

    #[test]
    fn write_file_replaces_and_reports_an_unwritable_place() {
        let d = temp("write");
        write_file(&d.join("a/b.txt"), b"1").unwrap();
        write_file(&d.join("a/b.txt"), b"2").unwrap();
        assert_eq!(std::fs::read(d.join("a/b.txt")).unwrap(), b"2");
        assert_eq!(names(&d.join("a")), ["b.txt"]);
        std::fs::write(d.join("file"), b"x").unwrap();
        let e = write_file(&d.join("file/c.txt"), b"3")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("cannot write") && e.contains("file/c.txt"),
            "{e}"
        );
        assert_eq!(names(&d), ["a", "file"]);
    }

    #[test]
    fn stale_staging_is_removed_and_nothing_else() {
        let d = temp("stale");
        std::fs::create_dir_all(d.join(".v1.tmp-12-0")).unwrap();
        std::fs::write(d.join(".t.csv.tmp-9-3"), b"x").unwrap();
        std::fs::create_dir_all(d.join(".v2.old-12-1")).unwrap();
        std::fs::create_dir_all(d.join("v3")).unwrap();
        std::fs::write(d.join(".hidden"), b"x").unwrap();
        remove_stale(&d);
        assert_eq!(names(&d), [".hidden", "v3"]);
    }
}
