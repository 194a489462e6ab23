//! Demonstration files (docs/METHOD.md 1): one CSV per demonstration with header `t,x,y,z,<joint>...`
//! (or `t,<joint>...`: joint-only demonstrations, whose hand positions the planner computes by FK),
//! optionally with the hand orientation as a unit quaternion `qx,qy,qz,qw` (docs/METHOD.md 7.1).
//!
//! Columns may come in any order; the joint columns must be exactly the robot's active joints.
//! Every problem is an [`Error::Parse`] naming the file, the 1-based line and column, and the
//! column name where one applies.

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::math::frame::FramePose;
use crate::math::so3;

/// One demonstration: times (strictly increasing), positions x (N x 3) and joints q (N x d, in the
/// order of the `joint_names` it was loaded with), stored row-major.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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
    /// The poses of the task's frames at every sample, in the task's `frames` order (empty for
    /// a task without frames).
    pub frames: Vec<FrameTrack>,
}

/// One frame's pose in the base frame at every sample of a demonstration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameTrack {
    /// The frame's name (`tasks[].frames`).
    pub name: String,
    /// Its pose per sample.
    pub poses: Vec<FramePose>,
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

/// The columns a model fitted without a robot covers next to `t` ([`Table::select`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Columns {
    /// `x, y, z`: the hand's position.
    Position,
    /// The joints: every column that is neither `t`, the hand's position or orientation
    /// (`x, y, z, qx, qy, qz, qw`) nor a frame's (`<frame>.<axis>`), in the file's order.
    Joints,
}

impl Table {
    /// The names of `t` and the `columns`, and every row's values of them. A missing column is
    /// an error naming `path` (the file the table came from), the header line and the column.
    pub fn select(&self, path: &Path, columns: Columns) -> Result<(Vec<String>, Vec<Vec<f64>>)> {
        let wanted: Vec<String> = match columns {
            Columns::Position => FIXED[..4].iter().map(|s| (*s).to_owned()).collect(),
            Columns::Joints => std::iter::once("t".to_owned())
                .chain(
                    self.names
                        .iter()
                        .filter(|n| !FIXED.contains(&n.as_str()) && !n.contains('.'))
                        .cloned(),
                )
                .collect(),
        };
        let idx = wanted
            .iter()
            .map(|w| {
                self.names.iter().position(|n| n == w).ok_or_else(|| {
                    parse_err(path, self.header_line, 1, format!("missing column '{w}'"))
                })
            })
            .collect::<Result<Vec<usize>>>()?;
        let rows = self
            .rows
            .iter()
            .map(|r| idx.iter().map(|&i| r[i]).collect())
            .collect();
        Ok((wanted, rows))
    }
}

/// Slots of [`column_slots`]: t, x, y, z, qx, qy, qz, qw, then the joints, then per frame
/// `<frame>.x, .y, .z, .qx, .qy, .qz, .qw`.
const FIXED: [&str; 8] = ["t", "x", "y", "z", "qx", "qy", "qz", "qw"];

/// The suffixes of a frame's columns: position, then the optional orientation.
const FRAME_SUFFIXES: [&str; 7] = ["x", "y", "z", "qx", "qy", "qz", "qw"];

/// The frame name that needs no columns: the robot's base frame (identity pose).
pub const BASE_FRAME: &str = "base";

/// The column of every slot (see [`FIXED`]) in a parsed table (`usize::MAX` for the optional
/// groups x, y, z, qx, qy, qz, qw and each frame's orientation when absent); an unknown,
/// repeated or missing column is an error naming the file, line and column.
fn column_slots(
    table: &Table,
    path: &Path,
    joint_names: &[String],
    frames: &[String],
) -> Result<Vec<usize>> {
    let frames: Vec<&String> = frames.iter().filter(|f| *f != BASE_FRAME).collect();
    let slots = assign_slots(table, path, joint_names, &frames)?;
    check_slots(&slots, table, path, joint_names, &frames)?;
    Ok(slots.into_iter().map(|s| s.unwrap_or(usize::MAX)).collect())
}

/// Each column's slot (the fixed columns, then the joints, then 7 per frame other than `base`);
/// an unknown or repeated column is an error naming it and its position.
fn assign_slots(
    table: &Table,
    path: &Path,
    joint_names: &[String],
    frames: &[&String],
) -> Result<Vec<Option<usize>>> {
    let d = joint_names.len();
    let nf = FIXED.len();
    let mut slots: Vec<Option<usize>> = vec![None; nf + d + 7 * frames.len()];
    let frame_slot = |name: &str| {
        frames.iter().enumerate().find_map(|(j, f)| {
            let suffix = name.strip_prefix(f.as_str())?.strip_prefix('.')?;
            let a = FRAME_SUFFIXES.iter().position(|s| *s == suffix)?;
            Some(nf + d + 7 * j + a)
        })
    };
    let mut col_pos = 1;
    for (c, name) in table.names.iter().enumerate() {
        let slot = FIXED
            .iter()
            .position(|f| f == name)
            .or_else(|| joint_names.iter().position(|j| j == name).map(|i| nf + i))
            .or_else(|| frame_slot(name));
        let Some(slot) = slot else {
            let frame_text = if frames.is_empty() {
                String::new()
            } else {
                format!(
                    ", and for each of the task's frames ({}) <frame>.x, .y, .z and optionally .qx, .qy, .qz, .qw",
                    frames
                        .iter()
                        .map(|f| f.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            };
            return Err(parse_err(
                path,
                table.header_line,
                col_pos,
                format!(
                    "unknown column '{name}'; expected t, x, y, z, optionally qx, qy, qz, qw, the robot's active joints: {}{frame_text}",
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
    Ok(slots)
}

/// The slots no column filled must be optional: x, y, z all present or all absent (joint-only
/// demonstrations get them from FK), the same for qx, qy, qz, qw and each frame's quaternion.
fn check_slots(
    slots: &[Option<usize>],
    table: &Table,
    path: &Path,
    joint_names: &[String],
    frames: &[&String],
) -> Result<()> {
    let (d, nf) = (joint_names.len(), FIXED.len());
    let xyz_absent = slots[1..4].iter().all(Option::is_none);
    let quat_absent = slots[4..8].iter().all(Option::is_none);
    let frame_quat_absent: Vec<bool> = (0..frames.len())
        .map(|j| {
            let o = nf + d + 7 * j;
            slots[o + 3..o + 7].iter().all(Option::is_none)
        })
        .collect();
    let optional = |i: usize| {
        (xyz_absent && (1..4).contains(&i))
            || (quat_absent && (4..8).contains(&i))
            || (i >= nf + d && (i - nf - d) % 7 >= 3 && frame_quat_absent[(i - nf - d) / 7])
    };
    let missing: Vec<String> = slots
        .iter()
        .enumerate()
        .filter(|&(i, s)| s.is_none() && !optional(i))
        .map(|(i, _)| {
            if i < nf {
                FIXED[i].to_string()
            } else if i < nf + d {
                joint_names[i - nf].clone()
            } else {
                let (j, a) = ((i - nf - d) / 7, (i - nf - d) % 7);
                format!("{}.{}", frames[j], FRAME_SUFFIXES[a])
            }
        })
        .collect();
    if !missing.is_empty() {
        let hint = if missing.iter().any(|m| m.contains('.')) {
            " (the task declares the frames ".to_string()
                + &frames
                    .iter()
                    .map(|f| f.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
                + ": every demonstration gives each frame's pose in the base frame)"
        } else {
            String::new()
        };
        return Err(parse_err(
            path,
            table.header_line,
            1,
            format!("missing column(s): {}{hint}", missing.join(", ")),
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
    Ok(())
}

/// A unit quaternion from a row's `(qx, qy, qz, qw)` cells; an error names the file, line and
/// the columns (`what`).
fn row_quaternion(path: &Path, line: usize, what: &str, raw: [f64; 4]) -> Result<[f64; 4]> {
    let unit = so3::from_xyzw(raw).map_err(|_| {
        let norm = raw.iter().map(|v| v * v).sum::<f64>().sqrt();
        parse_err(
            path,
            line,
            1,
            format!(
                "{what} ({}, {}, {}, {}) has norm {norm}; a unit quaternion needs |norm - 1| <= {}",
                raw[0],
                raw[1],
                raw[2],
                raw[3],
                so3::NORM_TOLERANCE
            ),
        )
    })?;
    Ok(so3::to_xyzw(&unit))
}

/// Parses demonstration CSV text; `path` is used in error messages.
pub fn parse_demonstration(
    text: &str,
    path: &Path,
    joint_names: &[String],
) -> Result<Demonstration> {
    parse_demonstration_with_frames(text, path, joint_names, &[])
}

/// Parses demonstration CSV text with the poses of `frames` (docs/METHOD.md 8): columns
/// `<frame>.x, <frame>.y, <frame>.z` and optionally `<frame>.qx, .qy, .qz, .qw` (identity when
/// absent) for every frame but [`BASE_FRAME`], which needs none.
pub fn parse_demonstration_with_frames(
    text: &str,
    path: &Path,
    joint_names: &[String],
    frames: &[String],
) -> Result<Demonstration> {
    demonstration_from_table(&parse_table(text, path)?, path, joint_names, frames)
}

/// The demonstration in a table that [`parse_table`] read from `path`, its joint columns matched
/// to `joint_names` and its frame columns to `frames` (see [`parse_demonstration_with_frames`]).
/// Parsing needs no robot, so a planner can parse the files while it reads the URDF.
pub(crate) fn demonstration_from_table(
    table: &Table,
    path: &Path,
    joint_names: &[String],
    frames: &[String],
) -> Result<Demonstration> {
    let d = joint_names.len();
    let slots = column_slots(table, path, joint_names, frames)?;
    let named: Vec<&String> = frames.iter().filter(|f| *f != BASE_FRAME).collect();
    let mut demo = Demonstration {
        path: path.to_owned(),
        t: Vec::new(),
        x: Vec::new(),
        quat: Vec::new(),
        q: Vec::new(),
        dof: d,
        frames: frames
            .iter()
            .map(|f| FrameTrack {
                name: f.clone(),
                poses: Vec::new(),
            })
            .collect(),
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
            demo.quat.push(row_quaternion(
                path,
                line,
                "quaternion (qx, qy, qz, qw) =",
                raw,
            )?);
        }
        demo.q
            .extend(slots[FIXED.len()..FIXED.len() + d].iter().map(|&c| row[c]));
        push_frame_poses(
            &mut demo.frames,
            row,
            &slots[FIXED.len() + d..],
            &named,
            path,
            line,
        )?;
    }
    Ok(demo)
}

/// Appends a row's pose of every frame to its track (`base` is the identity): position from the
/// frame's `.x .y .z` slots, orientation from `.qx .qy .qz .qw` when given (errors name the file,
/// line and frame). `slots` starts at the first frame's.
fn push_frame_poses(
    frames: &mut [FrameTrack],
    row: &[f64],
    slots: &[usize],
    named: &[&String],
    path: &Path,
    line: usize,
) -> Result<()> {
    let mut j = 0;
    for track in frames {
        if track.name == BASE_FRAME {
            track.poses.push(FramePose::identity());
            continue;
        }
        let o = 7 * j;
        let position = [row[slots[o]], row[slots[o + 1]], row[slots[o + 2]]];
        let q = if slots[o + 3] == usize::MAX {
            [0.0, 0.0, 0.0, 1.0]
        } else {
            let raw = [
                row[slots[o + 3]],
                row[slots[o + 4]],
                row[slots[o + 5]],
                row[slots[o + 6]],
            ];
            let what = format!(
                "frame '{}' quaternion ({0}.qx, {0}.qy, {0}.qz, {0}.qw) =",
                named[j]
            );
            row_quaternion(path, line, &what, raw)?
        };
        track
            .poses
            .push(FramePose::from_xyzw(position, q).expect("normalized above"));
        j += 1;
    }
    Ok(())
}

/// Reads and parses one demonstration file.
pub fn load_demonstration(path: &Path, joint_names: &[String]) -> Result<Demonstration> {
    load_demonstration_with_frames(path, joint_names, &[])
}

/// Reads and parses one demonstration file with the poses of `frames`
/// (see [`parse_demonstration_with_frames`]).
pub(crate) fn load_demonstration_with_frames(
    path: &Path,
    joint_names: &[String],
    frames: &[String],
) -> Result<Demonstration> {
    let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
        path: path.to_owned(),
        source,
    })?;
    parse_demonstration_with_frames(&text, path, joint_names, frames)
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
    fn frame_columns_give_each_frame_its_pose_per_row() {
        let frames = vec!["base".to_string(), "cup".to_string(), "goal".to_string()];
        let text = "t,x,y,z,j1,j2,cup.x,cup.y,cup.z,goal.z,goal.y,goal.x,goal.qx,goal.qy,goal.qz,goal.qw\n\
                    0,0,0,0,0,0,0.1,0.2,0.3,1,2,3,0,0,0,1\n\
                    1,0,0,0,0,0,0.1,0.2,0.4,1,2,3,0,0,1,0\n";
        let d =
            parse_demonstration_with_frames(text, Path::new("d.csv"), &names(), &frames).unwrap();
        assert_eq!(d.frames.len(), 3);
        assert!(d.frames[0].poses.iter().all(FramePose::is_identity));
        assert_eq!(
            d.frames[1].poses[1].position,
            nalgebra::Vector3::new(0.1, 0.2, 0.4)
        );
        assert!(d.frames[1].poses[0].orientation.angle() == 0.0);
        // Columns by name, whatever their order.
        assert_eq!(
            d.frames[2].poses[0].position,
            nalgebra::Vector3::new(3.0, 2.0, 1.0)
        );
        let e = parse_demonstration_with_frames(text, Path::new("d.csv"), &names(), &frames[..2])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("unknown column 'goal.z'") && e.contains("(cup)"),
            "{e}"
        );
        assert!((d.frames[2].poses[1].orientation.angle() - std::f64::consts::PI).abs() < 1e-12);
        let bad = "t,x,y,z,j1,j2,cup.x,cup.y,cup.z,goal.x,goal.y,goal.z,goal.qx,goal.qy,goal.qz,goal.qw\n\
                   0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,3\n";
        let e = parse_demonstration_with_frames(bad, Path::new("d.csv"), &names(), &frames)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("d.csv:2") && e.contains("frame 'goal' quaternion") && e.contains("norm 3"),
            "{e}"
        );
        let e = parse_demonstration_with_frames(
            "t,x,y,z,j1,j2,cup.x,cup.y\n0,0,0,0,0,0,0,0\n",
            Path::new("d.csv"),
            &names(),
            &frames[..2],
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("missing column(s): cup.z") && e.contains("declares the frames cup"),
            "{e}"
        );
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

    #[test]
    fn select_takes_the_joints_without_the_hand_orientation_or_frame_columns() {
        let text = "t,x,y,z,qx,qy,qz,qw,shoulder,cup.x,cup.y,cup.z,elbow\n\
                    0,1,2,3,0,0,0,1,0.5,9,9,9,0.25\n";
        let p = Path::new("d.csv");
        let table = parse_table(text, p).unwrap();
        let (names, rows) = table.select(p, Columns::Joints).unwrap();
        assert_eq!(names, ["t", "shoulder", "elbow"]);
        assert_eq!(rows, [vec![0.0, 0.5, 0.25]]);
        let (names, rows) = table.select(p, Columns::Position).unwrap();
        assert_eq!(names, ["t", "x", "y", "z"]);
        assert_eq!(rows, [vec![0.0, 1.0, 2.0, 3.0]]);
        let joints_only = parse_table("t,shoulder\n0,1\n", p).unwrap();
        let e = joints_only
            .select(p, Columns::Position)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("d.csv:1:1") && e.contains("missing column 'x'"),
            "{e}"
        );
    }
}
