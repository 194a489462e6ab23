//! Demonstration files (docs/METHOD.md 1): one CSV per demonstration with header `t,x,y,z,<joint>...`
//! (or `t,<joint>...`: joint-only demonstrations, whose hand positions the planner computes by FK),
//! optionally with the hand orientation as a unit quaternion `qx,qy,qz,qw` (docs/METHOD.md 7.1).
//!
//! Columns may come in any order; the joint columns must be exactly the robot's active joints.
//! Every problem is an [`Error::Parse`] naming the file, the 1-based line and column, and the
//! column name where one applies.

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::math::so3;

/// One demonstration: times (strictly increasing), positions x (N x 3) and joints q (N x d, in the
/// order of the `joint_names` it was loaded with), stored row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Demonstration {
    /// The file it came from.
    pub path: PathBuf,
    /// Sample times in seconds.
    pub t: Vec<f64>,
    /// End-effector positions, N rows of 3; empty when the file has no `x, y, z` columns (the
    /// planner then fills them from FK).
    pub x: Vec<[f64; 3]>,
    /// Hand orientations `(qx, qy, qz, qw)`, N rows, normalized; empty when the file has no
    /// quaternion columns. Signs are as in the file (q and -q are the same orientation).
    pub quat: Vec<[f64; 4]>,
    /// Joint positions, N rows of d (flattened row-major).
    pub q: Vec<f64>,
    /// Number of joints d.
    pub dof: usize,
}

impl Demonstration {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.t.len()
    }
    /// True when there are no samples.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }
    /// Joint row n.
    pub fn q_row(&self, n: usize) -> &[f64] {
        &self.q[n * self.dof..(n + 1) * self.dof]
    }
}

fn parse_err(path: &Path, line: usize, col: usize, message: String) -> Error {
    Error::Parse {
        path: path.to_owned(),
        position: Some((line, col)),
        message,
    }
}

/// A numeric CSV table: header names and rows of finite numbers.
#[derive(Debug, Clone, PartialEq)]
pub struct Table {
    /// Column names from the header row, trimmed.
    pub names: Vec<String>,
    /// Rows, each as long as `names`.
    pub rows: Vec<Vec<f64>>,
    /// 1-based line number of the header (for messages).
    pub header_line: usize,
    /// 1-based line number of each row.
    pub row_lines: Vec<usize>,
}

/// Parses a numeric CSV table: a header row, then rows of finite numbers with as many cells.
/// Blank lines are skipped; a UTF-8 byte-order mark is accepted.
pub fn parse_table(text: &str, path: &Path) -> Result<Table> {
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    let Some((header_idx, header)) = lines.next() else {
        return Err(Error::Parse {
            path: path.to_owned(),
            position: None,
            message: "the file is empty; expected a header row t,x,y,z,<joint names>".into(),
        });
    };
    let names: Vec<String> = header
        .trim_start_matches('\u{feff}')
        .split(',')
        .map(|s| s.trim().to_owned())
        .collect();
    let mut table = Table {
        names,
        rows: Vec::new(),
        header_line: header_idx + 1,
        row_lines: Vec::new(),
    };
    for (idx, line) in lines {
        let cells: Vec<&str> = line.split(',').collect();
        if cells.len() != table.names.len() {
            return Err(parse_err(
                path,
                idx + 1,
                1,
                format!(
                    "expected {} cells like the header, found {}",
                    table.names.len(),
                    cells.len()
                ),
            ));
        }
        let mut row = Vec::with_capacity(cells.len());
        let mut col = 1;
        for (c, cell) in cells.iter().enumerate() {
            let v: f64 = cell.trim().parse().map_err(|_| {
                parse_err(
                    path,
                    idx + 1,
                    col,
                    format!(
                        "column '{}': '{}' is not a number",
                        table.names[c],
                        cell.trim()
                    ),
                )
            })?;
            if !v.is_finite() {
                return Err(parse_err(
                    path,
                    idx + 1,
                    col,
                    format!("column '{}': value {v} is not finite", table.names[c]),
                ));
            }
            row.push(v);
            col += cell.len() + 1;
        }
        table.rows.push(row);
        table.row_lines.push(idx + 1);
    }
    if table.rows.is_empty() {
        return Err(Error::Parse {
            path: path.to_owned(),
            position: None,
            message: "no data rows after the header".into(),
        });
    }
    Ok(table)
}

/// Slots of [`column_slots`]: t, x, y, z, qx, qy, qz, qw, then the joints.
const FIXED: [&str; 8] = ["t", "x", "y", "z", "qx", "qy", "qz", "qw"];

/// The column of t, x, y, z, qx, qy, qz, qw and of each joint (in `joint_names` order) in a parsed
/// table (`usize::MAX` for the optional groups x, y, z and qx, qy, qz, qw when absent); an unknown,
/// repeated or missing column is an error naming the file, line and column.
fn column_slots(table: &Table, path: &Path, joint_names: &[String]) -> Result<Vec<usize>> {
    let d = joint_names.len();
    let nf = FIXED.len();
    let mut slots: Vec<Option<usize>> = vec![None; nf + d];
    let mut col_pos = 1;
    for (c, name) in table.names.iter().enumerate() {
        let slot = FIXED
            .iter()
            .position(|f| f == name)
            .or_else(|| joint_names.iter().position(|j| j == name).map(|i| nf + i));
        let Some(slot) = slot else {
            return Err(parse_err(
                path,
                table.header_line,
                col_pos,
                format!(
                    "unknown column '{name}'; expected t, x, y, z, optionally qx, qy, qz, qw, and the robot's active joints: {}",
                    joint_names.join(", ")
                ),
            ));
        };
        if slots[slot].is_some() {
            return Err(parse_err(
                path,
                table.header_line,
                col_pos,
                format!("column '{name}' appears twice"),
            ));
        }
        slots[slot] = Some(c);
        col_pos += name.len() + 1;
    }
    // x, y, z are all present or all absent (joint-only demonstrations get them from FK); so are
    // qx, qy, qz, qw (position-only demonstrations have none).
    let xyz_absent = slots[1..4].iter().all(Option::is_none);
    let quat_absent = slots[4..8].iter().all(Option::is_none);
    let missing: Vec<String> = slots
        .iter()
        .enumerate()
        .filter(|(i, s)| {
            s.is_none()
                && !(xyz_absent && (1..4).contains(i))
                && !(quat_absent && (4..8).contains(i))
        })
        .map(|(i, _)| {
            FIXED
                .get(i)
                .map_or_else(|| joint_names[i - nf].clone(), |f| f.to_string())
        })
        .collect();
    if !missing.is_empty() {
        return Err(parse_err(
            path,
            table.header_line,
            1,
            format!("missing column(s): {}", missing.join(", ")),
        ));
    }
    if !quat_absent && xyz_absent {
        return Err(parse_err(
            path,
            table.header_line,
            1,
            "quaternion columns qx, qy, qz, qw need the position columns x, y, z too".into(),
        ));
    }
    Ok(slots.into_iter().map(|s| s.unwrap_or(usize::MAX)).collect())
}

/// Parses demonstration CSV text; `path` is used in error messages.
pub fn parse_demonstration(
    text: &str,
    path: &Path,
    joint_names: &[String],
) -> Result<Demonstration> {
    let table = parse_table(text, path)?;
    let d = joint_names.len();
    let slots = column_slots(&table, path, joint_names)?;
    let mut demo = Demonstration {
        path: path.to_owned(),
        t: Vec::new(),
        x: Vec::new(),
        quat: Vec::new(),
        q: Vec::new(),
        dof: d,
    };
    for (row, &line) in table.rows.iter().zip(&table.row_lines) {
        let t = row[slots[0]];
        if let Some(&prev) = demo.t.last()
            && t <= prev
        {
            return Err(parse_err(
                path,
                line,
                1,
                format!(
                    "column 't': {t} does not increase (previous sample is {prev}); t must be strictly increasing"
                ),
            ));
        }
        demo.t.push(t);
        if slots[1] != usize::MAX {
            demo.x.push([row[slots[1]], row[slots[2]], row[slots[3]]]);
        }
        if slots[4] != usize::MAX {
            let raw = [row[slots[4]], row[slots[5]], row[slots[6]], row[slots[7]]];
            let unit = so3::from_xyzw(raw).map_err(|_| {
                let norm = raw.iter().map(|v| v * v).sum::<f64>().sqrt();
                parse_err(
                    path,
                    line,
                    1,
                    format!(
                        "quaternion (qx, qy, qz, qw) = ({}, {}, {}, {}) has norm {norm}; a unit quaternion needs |norm - 1| <= {}",
                        raw[0], raw[1], raw[2], raw[3], so3::NORM_TOLERANCE
                    ),
                )
            })?;
            demo.quat.push(so3::to_xyzw(&unit));
        }
        demo.q.extend(slots[FIXED.len()..].iter().map(|&c| row[c]));
    }
    Ok(demo)
}

/// Reads and parses one demonstration file.
pub fn load_demonstration(path: &Path, joint_names: &[String]) -> Result<Demonstration> {
    let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
        path: path.to_owned(),
        source,
    })?;
    parse_demonstration(&text, path, joint_names)
}

/// Expands file names and glob patterns (relative to `base_dir`) into a sorted, de-duplicated list.
/// A pattern that matches nothing, or a plain path that does not exist, is an error.
pub fn expand_patterns(patterns: &[String], base_dir: &Path, field: &str) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for (i, p) in patterns.iter().enumerate() {
        let full = if Path::new(p).is_absolute() {
            PathBuf::from(p)
        } else {
            base_dir.join(p)
        };
        let is_pattern = p.contains(['*', '?', '[']);
        if !is_pattern {
            if !full.exists() {
                return Err(Error::Io {
                    path: full,
                    source: std::io::Error::new(
                        std::io::ErrorKind::NotFound,
                        format!("{field}[{i}]: demonstration file not found"),
                    ),
                });
            }
            out.push(full);
            continue;
        }
        let text = full.to_string_lossy().into_owned();
        let matches = glob::glob(&text).map_err(|e| {
            Error::config(
                format!("{field}[{i}]"),
                format!("invalid glob pattern '{p}': {e}"),
            )
        })?;
        // Files, and bag folders (a folder with a rosbag2 metadata.yaml).
        let mut found: Vec<PathBuf> = matches
            .filter_map(|m| m.ok())
            .filter(|m| m.is_file() || m.join("metadata.yaml").is_file())
            .collect();
        if found.is_empty() {
            return Err(Error::Io {
                path: full,
                source: std::io::Error::new(
                    std::io::ErrorKind::NotFound,
                    format!("{field}[{i}]: the pattern '{p}' matches no file"),
                ),
            });
        }
        found.sort();
        out.extend(found);
    }
    out.sort();
    out.dedup();
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names() -> Vec<String> {
        vec!["j1".into(), "j2".into()]
    }

    #[test]
    fn columns_in_any_order_are_mapped_by_name() {
        let d = parse_demonstration(
            "j2,t,z,y,x,j1\n0.2,0,3,2,1,0.1\n0.4,0.1,6,5,4,0.3\n",
            Path::new("a.csv"),
            &names(),
        )
        .unwrap();
        assert_eq!(d.t, vec![0.0, 0.1]);
        assert_eq!(d.x[1], [4.0, 5.0, 6.0]);
        assert_eq!(d.q_row(0), &[0.1, 0.2]);
    }

    #[test]
    fn quaternion_columns_are_read_normalized_and_checked() {
        let p = Path::new("d.csv");
        let d = parse_demonstration(
            "qw,t,x,y,z,j1,j2,qx,qy,qz\n1.0004,0,1,2,3,4,5,0,0,0\n-0.6,0.1,1,2,3,4,5,0,0,0.8\n",
            p,
            &names(),
        )
        .unwrap();
        assert_eq!(d.quat[1], [0.0, 0.0, 0.8, -0.6]);
        assert!((d.quat[0][3] - 1.0).abs() < 1e-15);
        let e = parse_demonstration(
            "t,x,y,z,qx,qy,qz,qw,j1,j2\n0,1,2,3,0,0,0,1,4,5\n0.1,1,2,3,0,0,0.1,1.2,4,5\n",
            p,
            &names(),
        )
        .unwrap_err()
        .to_string();
        assert!(e.starts_with("d.csv:3:") && e.contains("norm 1.204"), "{e}");
        let e = parse_demonstration("t,x,y,z,qx,qy,qw,j1,j2\n0,1,2,3,0,0,1,4,5\n", p, &names())
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing column(s): qz"), "{e}");
        let e = parse_demonstration("t,qx,qy,qz,qw,j1,j2\n0,0,0,0,1,4,5\n", p, &names())
            .unwrap_err()
            .to_string();
        assert!(e.contains("need the position columns"), "{e}");
    }

    #[test]
    fn errors_name_file_line_column_and_value() {
        let p = Path::new("demo.csv");
        let e = parse_demonstration("t,x,y,z,j1,j2\n0,1,2,3,4,abc\n", p, &names())
            .unwrap_err()
            .to_string();
        assert_eq!(e, "demo.csv:2:11: column 'j2': 'abc' is not a number");
        let e = parse_demonstration("t,x,y,z,j1\n0,1,2,3,4\n", p, &names())
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing column(s): j2"), "{e}");
        let e = parse_demonstration("t,x,y,z,j1,j2,j3\n0,1,2,3,4,5,6\n", p, &names())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("demo.csv:1:") && e.contains("unknown column 'j3'"),
            "{e}"
        );
        let e = parse_demonstration("t,x,y,z,j1,j2\n0,1,2,3,4,5\n0,1,2,3,4,5\n", p, &names())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("demo.csv:3:1") && e.contains("does not increase"),
            "{e}"
        );
        let e = parse_demonstration("t,x,y,z,j1,j2\n0,1,2,NaN,4,5\n", p, &names())
            .unwrap_err()
            .to_string();
        assert!(e.contains("column 'z'") && e.contains("not finite"), "{e}");
        let e = parse_demonstration("", p, &names())
            .unwrap_err()
            .to_string();
        assert!(e.contains("empty"), "{e}");
        let e = parse_demonstration("t,x,y,z,j1,j2\n", p, &names())
            .unwrap_err()
            .to_string();
        assert!(e.contains("no data rows"), "{e}");
        let e = parse_demonstration("t,x,y,z,j1,j2\n0,1,2\n", p, &names())
            .unwrap_err()
            .to_string();
        assert!(e.contains("expected 6 cells"), "{e}");
    }
}
