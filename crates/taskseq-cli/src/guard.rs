//! No command writes over one of its inputs: every output path is compared with every input
//! path, both made canonical (symbolic links, `..` and relative paths resolved), before anything
//! is written.

use std::path::{Path, PathBuf};

use crate::failure::Failure;

/// What a command will write.
pub enum Output<'a> {
    /// One file, replaced whole.
    File(&'a Path),
    /// A folder replaced whole (`plan --out`): no input may lie inside it.
    Folder(&'a Path),
}

/// Refuses (exit code 2, naming the flag and both paths) when an output is an input or, for a
/// folder output, holds one.
pub fn refuse_overwriting(
    flag: &str,
    output: Output<'_>,
    inputs: &[PathBuf],
) -> Result<(), Failure> {
    let (path, folder) = match output {
        Output::File(p) => (p, false),
        Output::Folder(p) => (p, true),
    };
    let out = taskseq_core::atomic::canonical(path);
    for input in inputs {
        let inp = taskseq_core::atomic::canonical(input);
        let hit = if folder {
            inp.starts_with(&out)
        } else {
            inp == out
        };
        if hit {
            let how = if folder {
                "would replace the folder holding the input"
            } else {
                "is the input"
            };
            return Err(Failure {
                code: 2,
                message: format!(
                    "{flag} {} {how} {}; nothing was written (choose another {flag})",
                    path.display(),
                    input.display()
                ),
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outputs_are_compared_canonically_with_inputs() {
        let dir = std::env::temp_dir().join(format!("taskseq-guard-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("a/b")).unwrap();
        std::fs::write(dir.join("a/b/in.mcap"), b"x").unwrap();
        let input = vec![dir.join("a/b/in.mcap")];
        let same = dir.join("a/./b/../b/in.mcap");
        assert!(refuse_overwriting("--out", Output::File(&same), &input).is_err());
        assert!(
            refuse_overwriting("--out", Output::File(&dir.join("a/b/out.csv")), &input).is_ok()
        );
        assert!(refuse_overwriting("--out", Output::Folder(&dir.join("a")), &input).is_err());
        assert!(refuse_overwriting("--out", Output::Folder(&dir.join("a/c/new")), &input).is_ok());
        // `..` after a folder that does not exist yet (it would be created, then left).
        let around = dir.join("a/b/new/../in.mcap");
        assert!(refuse_overwriting("--out", Output::File(&around), &input).is_err());
        let around = dir.join("x/y/../../a");
        assert!(refuse_overwriting("--out", Output::Folder(&around), &input).is_err());
        #[cfg(unix)]
        {
            std::os::unix::fs::symlink(dir.join("a/b"), dir.join("link")).unwrap();
            let via_link = dir.join("link/in.mcap");
            let e = refuse_overwriting("--out", Output::File(&via_link), &input).unwrap_err();
            assert_eq!(e.code, 2);
            assert!(e.message.contains("is the input"), "{}", e.message);
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
