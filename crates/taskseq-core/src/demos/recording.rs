//! Demonstrations from robot recordings: joint trajectories read from ROS 2 bags, MCAP logs and
//! joint CSV logs ([`JointRecording`]), resampled, cut at rests or time windows, and turned into
//! [`Demonstration`]s whose hand positions come from the chain's forward kinematics.
//!
//! Sources:
//! - a ROS 2 bag folder: `metadata.yaml` (rosbag2's `storage_identifier: mcap`, the default since
//!   Iron; `sqlite3` bags are refused with the conversion command) and its `.mcap` files, in the
//!   order `relative_file_paths` lists them;
//! - a single `.mcap` file: a bag's storage file, a taskseq ROS 2 plan log, or a Foxglove-JSON
//!   log (`foxglove.JointStates` messages);
//! - a CSV with a time column (seconds or nanoseconds) and one column per joint.
//!
//! A `sensor_msgs/msg/JointState` sample is stamped by its header (by its log time when the
//! header stamp is 0); times are kept as integer nanoseconds until they are made relative to the
//! first sample, so recordings stamped in Unix time lose no precision. Joints are matched by name:
//! extra joints are ignored, a missing one is an error naming it.
//!
//! Rests: a sample is at rest when every joint's speed (central differences) is below
//! `speed` (rad/s or m/s); a rest is a run of such samples lasting at least `min_duration` seconds.
//! [`segments_at_rest`] returns the motions between rests, each keeping one rest sample at both
//! ends so that a demonstration starts and ends at rest.

use std::ops::Range;
use std::path::{Path, PathBuf};

use crate::demos::file::{Demonstration, parse_table};
use crate::error::{Error, Result};
use crate::math::so3;
use crate::robot::Chain;
use crate::ros2::decode;
use crate::ros2::msgs::JointState;

/// A recorded joint trajectory: sample times and positions of named joints.
#[derive(Debug, Clone, PartialEq)]
pub struct JointRecording {
    /// The file or bag folder it came from.
    pub source: PathBuf,
    /// Absolute time of the first sample, nanoseconds (as stamped in the source).
    pub start_ns: i64,
    /// Sample times in seconds from the first sample (strictly increasing, `t[0] = 0`).
    pub t: Vec<f64>,
    /// Joint names, in the column order of `q`.
    pub names: Vec<String>,
    /// Positions, one row of `names.len()` values per sample.
    pub q: Vec<f64>,
}

pub(crate) fn bad(path: &Path, message: impl Into<String>) -> Error {
    Error::Parse {
        path: path.to_owned(),
        position: None,
        message: message.into(),
    }
}

impl JointRecording {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.t.len()
    }

    /// True when there are no samples.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }

    /// The columns of `wanted` joints (n x wanted.len(), row-major); a joint the recording lacks
    /// is an error naming it and the joints the recording has.
    pub fn select(&self, wanted: &[String]) -> Result<Vec<f64>> {
        let missing: Vec<&str> = wanted
            .iter()
            .filter(|w| !self.names.contains(w))
            .map(String::as_str)
            .collect();
        if !missing.is_empty() {
            return Err(bad(
                &self.source,
                format!(
                    "the recording lacks the chain joint(s) {}; it has: {}",
                    missing.join(", "),
                    self.names.join(", ")
                ),
            ));
        }
        let cols: Vec<usize> = wanted
            .iter()
            .map(|w| self.names.iter().position(|n| n == w).expect("checked"))
            .collect();
        let d = self.names.len();
        Ok((0..self.len())
            .flat_map(|n| cols.iter().map(move |&c| self.q[n * d + c]))
            .collect())
    }

    /// Builds a recording from absolute stamps (ns) and rows keyed by name; checks that time
    /// increases strictly.
    fn from_samples(source: &Path, samples: Vec<(i64, Vec<String>, Vec<f64>)>) -> Result<Self> {
        let Some((t0, names, _)) = samples.first().cloned() else {
            return Err(bad(source, "no joint-state samples"));
        };
        let d = names.len();
        let mut t = Vec::with_capacity(samples.len());
        let mut q = Vec::with_capacity(samples.len() * d);
        let mut prev = None;
        for (k, (ns, n, p)) in samples.into_iter().enumerate() {
            if let Some(prev) = prev
                && ns <= prev
            {
                return Err(bad(
                    source,
                    format!(
                        "sample {k}: time {ns} ns does not increase (previous sample {prev} ns); the joint states must be in time order"
                    ),
                ));
            }
            prev = Some(ns);
            if n.len() != p.len() {
                return Err(bad(
                    source,
                    format!("sample {k}: {} names but {} positions", n.len(), p.len()),
                ));
            }
            for name in &names {
                let Some(i) = n.iter().position(|x| x == name) else {
                    return Err(bad(
                        source,
                        format!(
                            "sample {k} (t = {ns} ns) lacks joint '{name}', which the first sample has"
                        ),
                    ));
                };
                q.push(p[i]);
            }
            // A division, correctly rounded: 30_000_000 ns gives the same double as "0.03".
            t.push((ns - t0) as f64 / 1e9);
        }
        Ok(JointRecording {
            source: source.to_owned(),
            start_ns: t0,
            t,
            names,
            q,
        })
    }
}

/// Reads the joint states on `topic` from a ROS 2 bag folder or an `.mcap` file (see the module
/// docs).
pub fn read_joint_states(path: &Path, topic: &str) -> Result<JointRecording> {
    let files = if path.is_dir() {
        bag_files(path)?
    } else if path.extension().is_some_and(|e| e == "mcap") {
        vec![path.to_owned()]
    } else if !path.exists() {
        return Err(Error::Io {
            path: path.to_owned(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "recording not found"),
        });
    } else {
        return Err(bad(
            path,
            "unknown recording storage: expected a ROS 2 bag folder (metadata.yaml and .mcap files), an .mcap file, or a joint CSV",
        ));
    };
    let mut samples = Vec::new();
    let mut topics = std::collections::BTreeSet::new();
    for f in &files {
        read_mcap_states(f, topic, &mut samples, &mut topics)?;
    }
    if !topics.contains(topic) {
        let has = if topics.is_empty() {
            "it holds no messages".to_owned()
        } else {
            format!(
                "its topics: {}",
                topics.into_iter().collect::<Vec<_>>().join(", ")
            )
        };
        return Err(bad(
            path,
            format!(
                "no topic '{topic}' in the recording ({has}); pass the joint-state topic with --topic (tasks[].topic)"
            ),
        ));
    }
    if samples.is_empty() {
        return Err(bad(
            path,
            format!("topic '{topic}' has no messages: the recording is empty"),
        ));
    }
    JointRecording::from_samples(path, samples)
}

/// The storage files of a bag folder, from its metadata.yaml.
fn bag_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let meta_path = dir.join("metadata.yaml");
    let text = std::fs::read_to_string(&meta_path).map_err(|source| Error::Io {
        path: meta_path.clone(),
        source,
    })?;
    let docs = yaml_rust2::YamlLoader::load_from_str(&text)
        .map_err(|e| bad(&meta_path, format!("not YAML: {e}")))?;
    let info =
        &docs.first().ok_or_else(|| bad(&meta_path, "empty"))?["rosbag2_bagfile_information"];
    if info.is_badvalue() {
        return Err(bad(
            &meta_path,
            "no 'rosbag2_bagfile_information' mapping: not a rosbag2 metadata file",
        ));
    }
    match info["storage_identifier"].as_str() {
        Some("mcap") => {}
        Some(other) => {
            return Err(bad(
                &meta_path,
                format!(
                    "storage '{other}' is not supported, only 'mcap' (the default since ROS 2 Iron); convert the bag with `ros2 bag convert -i {} -o out.yaml` (output_bags: [{{uri: converted, storage_id: mcap}}])",
                    dir.display()
                ),
            ));
        }
        None => return Err(bad(&meta_path, "no storage_identifier")),
    }
    let files: Vec<PathBuf> = info["relative_file_paths"]
        .as_vec()
        .map(|v| {
            v.iter()
                .filter_map(|p| p.as_str())
                .map(|p| dir.join(p))
                .collect()
        })
        .unwrap_or_default();
    if files.is_empty() {
        return Err(bad(&meta_path, "relative_file_paths lists no storage file"));
    }
    Ok(files)
}

/// Appends the joint states of `topic` in `file` to `out`, and every topic the file has to `topics`.
fn read_mcap_states(
    file: &Path,
    topic: &str,
    out: &mut Vec<(i64, Vec<String>, Vec<f64>)>,
    topics: &mut std::collections::BTreeSet<String>,
) -> Result<()> {
    let bytes = std::fs::read(file).map_err(|source| Error::Io {
        path: file.to_owned(),
        source,
    })?;
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(bad(file, "not an MCAP file (no MCAP magic bytes)"));
    }
    // Framing and every CRC first: a damaged recording would otherwise import what happens to
    // decode, or fail with the first unreadable record's error.
    let report = crate::log::integrity::check(&bytes).map_err(|m| bad(file, m))?;
    if report.damage.is_some() {
        return Err(bad(file, report.describe()));
    }
    let stream =
        mcap::MessageStream::new(&bytes).map_err(|e| bad(file, format!("unreadable MCAP: {e}")))?;
    // Channels without messages count as topics that are there.
    if let Ok(Some(s)) = mcap::Summary::read(&bytes) {
        topics.extend(s.channels.values().map(|c| c.topic.clone()));
    }
    for m in stream {
        let m = m.map_err(|e| {
            bad(
                file,
                format!("unreadable MCAP (truncated or corrupt?): {e}"),
            )
        })?;
        topics.insert(m.channel.topic.clone());
        if m.channel.topic != topic {
            continue;
        }
        let schema = m
            .channel
            .schema
            .as_ref()
            .map(|s| s.name.as_str())
            .unwrap_or("");
        let sample = match (m.channel.message_encoding.as_str(), schema) {
            ("cdr", "sensor_msgs/msg/JointState") => {
                let js: JointState = decode(&m.data)
                    .map_err(|e| bad(file, format!("{topic} at {} ns: {e}", m.log_time)))?;
                let stamp =
                    js.header.stamp.sec as i64 * 1_000_000_000 + js.header.stamp.nanosec as i64;
                let ns = if stamp != 0 { stamp } else { m.log_time as i64 };
                (ns, js.name, js.position)
            }
            ("json", "foxglove.JointStates") => {
                json_joint_states(file, topic, &m.data, m.log_time)?
            }
            (enc, name) => {
                return Err(bad(
                    file,
                    format!(
                        "topic '{topic}' carries {name} ({enc}); expected sensor_msgs/msg/JointState (cdr) or foxglove.JointStates (json)"
                    ),
                ));
            }
        };
        out.push(sample);
    }
    Ok(())
}

fn json_joint_states(
    file: &Path,
    topic: &str,
    data: &[u8],
    log_time: u64,
) -> Result<(i64, Vec<String>, Vec<f64>)> {
    let what = |m: &str| bad(file, format!("{topic} at {log_time} ns: {m}"));
    let v: serde_json::Value = serde_json::from_slice(data).map_err(|e| what(&e.to_string()))?;
    let ts = &v["timestamp"];
    let stamp = ts["sec"].as_i64().unwrap_or(0) * 1_000_000_000 + ts["nsec"].as_i64().unwrap_or(0);
    let mut names = Vec::new();
    let mut q = Vec::new();
    for j in v["joints"]
        .as_array()
        .ok_or_else(|| what("no 'joints' array"))?
    {
        match (j["name"].as_str(), j["position"].as_f64()) {
            (Some(n), Some(p)) => {
                names.push(n.to_owned());
                q.push(p);
            }
            _ => return Err(what("a joint without name or position")),
        }
    }
    Ok((if stamp != 0 { stamp } else { log_time as i64 }, names, q))
}

/// The unit of a CSV time column.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TimeUnit {
    /// Seconds.
    Seconds,
    /// Nanoseconds (integers, e.g. Unix time).
    Nanoseconds,
}

/// Reads a joint CSV log: column `time_column` in `unit`, every other column a joint.
pub fn read_joint_csv(path: &Path, time_column: &str, unit: TimeUnit) -> Result<JointRecording> {
    let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
        path: path.to_owned(),
        source,
    })?;
    let table = parse_table(&text, path)?;
    let Some(tc) = table.names.iter().position(|n| n == time_column) else {
        return Err(bad(
            path,
            format!(
                "no time column '{time_column}' (columns: {}); pass --time-column",
                table.names.join(", ")
            ),
        ));
    };
    let names: Vec<String> = table
        .names
        .iter()
        .enumerate()
        .filter(|(c, _)| *c != tc)
        .map(|(_, n)| n.clone())
        .collect();
    let samples = table
        .rows
        .iter()
        .map(|row| {
            let ns = match unit {
                TimeUnit::Seconds => (row[tc] * 1e9).round() as i64,
                TimeUnit::Nanoseconds => row[tc].round() as i64,
            };
            let q = row
                .iter()
                .enumerate()
                .filter(|(c, _)| *c != tc)
                .map(|(_, v)| *v)
                .collect();
            (ns, names.clone(), q)
        })
        .collect();
    JointRecording::from_samples(path, samples)
}

/// Linear interpolation of `q` (rows of `d`) at `rate` Hz from `t[0]` through `t[last]`.
///
/// # Panics
///
/// When `t` is empty, `rate <= 0` or `q.len() != t.len() * d`.
pub(crate) fn resample(t: &[f64], q: &[f64], d: usize, rate: f64) -> (Vec<f64>, Vec<f64>) {
    assert!(!t.is_empty() && rate > 0.0 && q.len() == t.len() * d);
    let (t0, t1) = (t[0], t[t.len() - 1]);
    let n = ((t1 - t0) * rate + 1e-9).floor() as usize + 1;
    let mut out_t = Vec::with_capacity(n);
    let mut out_q = Vec::with_capacity(n * d);
    let mut j = 0;
    for k in 0..n {
        let tk = t0 + k as f64 / rate;
        while j + 1 < t.len() - 1 && t[j + 1] <= tk {
            j += 1;
        }
        let (a, b) = if t.len() == 1 { (0, 0) } else { (j, j + 1) };
        let w = if b == a || t[b] == t[a] {
            0.0
        } else {
            ((tk - t[a]) / (t[b] - t[a])).clamp(0.0, 1.0)
        };
        out_t.push(tk - t0);
        for i in 0..d {
            let (qa, qb) = (q[a * d + i], q[b * d + i]);
            out_q.push(if w == 0.0 {
                qa
            } else if w == 1.0 {
                qb
            } else {
                qa + w * (qb - qa)
            });
        }
    }
    (out_t, out_q)
}

/// The sample ranges of time windows `[t0, t1]` (seconds from the first sample), with a warning
/// for each window that reaches past the recording and was clipped to it. A window holding fewer
/// than 2 samples of the recording is an error naming it; the windows themselves are checked by
/// [`crate::demos::cut::CutOptions::check`].
pub(crate) fn segments_by_windows(
    t: &[f64],
    windows: &[(f64, f64)],
    source: &Path,
) -> Result<(Vec<Range<usize>>, Vec<String>)> {
    let end = t.last().copied().unwrap_or(0.0);
    let mut warnings = Vec::new();
    let ranges = windows
        .iter()
        .enumerate()
        .map(|(i, &(a, b))| {
            let r = t.partition_point(|&x| x < a - 1e-9)..t.partition_point(|&x| x <= b + 1e-9);
            if !(a < b) || r.len() < 2 {
                return Err(bad(
                    source,
                    format!(
                        "segment {i} ({a}:{b}) holds {} samples of a recording from 0 to {end} s; a segment needs t0 < t1 and at least 2 samples",
                        r.len(),
                    ),
                ));
            }
            if a < -1e-9 || b > end + 1e-9 {
                warnings.push(format!(
                    "{}: segment {i} ({a}:{b}) reaches past the recording (0 to {end} s): kept {}:{}",
                    source.display(),
                    t[r.start],
                    t[r.end - 1]
                ));
            }
            Ok(r)
        })
        .collect::<Result<_>>()?;
    Ok((ranges, warnings))
}

/// Per-sample "at rest": every joint's speed below `speed` (central differences).
fn at_rest(t: &[f64], q: &[f64], d: usize, speed: f64) -> Vec<bool> {
    let n = t.len();
    (0..n)
        .map(|k| {
            if n < 2 {
                return true;
            }
            let (a, b) = (k.saturating_sub(1), (k + 1).min(n - 1));
            (0..d).all(|i| ((q[b * d + i] - q[a * d + i]) / (t[b] - t[a])).abs() < speed)
        })
        .collect()
}

/// The motions between rests (see the module docs): each range keeps one rest sample at both ends.
pub fn segments_at_rest(
    t: &[f64],
    q: &[f64],
    d: usize,
    speed: f64,
    min_duration: f64,
) -> Vec<Range<usize>> {
    let rest = at_rest(t, q, d, speed);
    let n = t.len();
    // Rest runs [a, b) lasting >= min_duration, plus the recording's ends.
    let mut runs = Vec::new();
    let mut k = 0;
    while k < n {
        if rest[k] {
            let a = k;
            while k < n && rest[k] {
                k += 1;
            }
            if t[k - 1] - t[a] >= min_duration || a == 0 || k == n {
                runs.push(a..k);
            }
        } else {
            k += 1;
        }
    }
    let mut out = Vec::new();
    let mut start = match runs.first() {
        Some(r) if r.start == 0 => r.end - 1,
        _ => 0,
    };
    for r in &runs {
        if r.start == 0 {
            continue;
        }
        if r.start > start + 1 {
            out.push(start..r.start + 1);
        }
        start = r.end - 1;
    }
    if start + 1 < n && runs.last().is_none_or(|r| r.end != n) {
        out.push(start..n);
    }
    out
}

/// Aligns `demo` (rows of `d` joints) to `reference` by dynamic time warping (Euclidean distance
/// between joint vectors, unconstrained warping path from the first to the last samples): row i
/// of the result is the mean of the demo's rows that the optimal path matches to reference row i,
/// so the result has the reference's length and, given the reference's times, its timing.
///
/// # Panics
///
/// When either input is empty or not a whole number of rows of `d`.
pub fn align_dtw(reference: &[f64], demo: &[f64], d: usize) -> Vec<f64> {
    use dtw_rs::Solution;
    assert!(d > 0 && !reference.is_empty() && !demo.is_empty());
    assert!(reference.len().is_multiple_of(d) && demo.len().is_multiple_of(d));
    let (n, m) = (reference.len() / d, demo.len() / d);
    let rows: Vec<usize> = (0..n.max(m)).collect();
    let dist = |i: &usize, j: &usize| -> f64 {
        let (a, b) = (&reference[i * d..(i + 1) * d], &demo[j * d..(j + 1) * d]);
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y) * (x - y))
            .sum::<f64>()
            .sqrt()
    };
    let path = dtw_rs::dtw_with_distance(&rows[..n], &rows[..m], dist).path();
    let mut sum = vec![0.0; n * d];
    let mut count = vec![0usize; n];
    for (i, j) in path {
        count[i] += 1;
        for k in 0..d {
            sum[i * d + k] += demo[j * d + k];
        }
    }
    for i in 0..n {
        for k in 0..d {
            sum[i * d + k] /= count[i].max(1) as f64;
        }
    }
    sum
}

/// The samples left after dropping the rests at the start and the end (every joint slower than
/// `speed`), keeping one rest sample at each end; the whole range when nothing moves.
pub fn trim_rests(t: &[f64], q: &[f64], d: usize, speed: f64) -> Range<usize> {
    let rest = at_rest(t, q, d, speed);
    let Some(first) = rest.iter().position(|r| !r) else {
        return 0..t.len();
    };
    let last = rest
        .iter()
        .rposition(|r| !r)
        .expect("a moving sample exists");
    first.saturating_sub(1)..(last + 2).min(t.len())
}

/// Checks joint samples given as arrays (by a shell, not read from a file): `t` at least 2
/// finite, strictly increasing times and `q` `t.len()` rows of `d` finite values. Errors are
/// [`Error::InvalidInput`] naming `what` and the sample.
pub fn check_joint_samples(what: &str, t: &[f64], q: &[f64], d: usize) -> Result<()> {
    let bad = |message: String| Err(Error::invalid(what, message));
    if q.len() != t.len() * d {
        return bad(format!(
            "{} joint values for {} times of {d} joints",
            q.len(),
            t.len()
        ));
    }
    if t.len() < 2 {
        return bad(format!("{} sample(s); at least 2 are needed", t.len()));
    }
    if let Some(i) = t.iter().chain(q).position(|v| !v.is_finite()) {
        return bad(if i < t.len() {
            format!("t[{i}] is not finite")
        } else {
            let j = i - t.len();
            format!("q[{}, {}] is not finite", j / d, j % d)
        });
    }
    if let Some(i) = t.windows(2).position(|w| w[1] <= w[0]) {
        return bad(format!(
            "t[{}] = {} does not increase after {}",
            i + 1,
            t[i + 1],
            t[i]
        ));
    }
    Ok(())
}

/// A demonstration from joint samples (times from 0, rows of the chain's active joints), with
/// hand positions from the chain's forward kinematics.
///
/// # Panics
///
/// When `q.len() != t.len() * chain.dof()`.
pub fn demonstration_from_joints(
    chain: &Chain,
    source: &Path,
    t: Vec<f64>,
    q: Vec<f64>,
) -> Demonstration {
    let d = chain.dof();
    assert_eq!(q.len(), t.len() * d);
    let mut ws = chain.workspace();
    let x = (0..t.len())
        .map(|n| {
            chain.fk_unchecked(&q[n * d..(n + 1) * d], &mut ws);
            [ws.position[0], ws.position[1], ws.position[2]]
        })
        .collect();
    Demonstration {
        path: source.to_owned(),
        t,
        x,
        quat: Vec::new(),
        q,
        dof: d,
        frames: Vec::new(),
    }
}

/// The demonstration CSV: `t,x,y,z,<joints>` (with `pose`, `t,x,y,z,qx,qy,qz,qw,<joints>`, the
/// orientation from FK, `qw >= 0`), shortest round-trip floats.
pub fn demonstration_csv(demo: &Demonstration, chain: &Chain, pose: bool) -> String {
    let mut s = String::from(if pose {
        "t,x,y,z,qx,qy,qz,qw,"
    } else {
        "t,x,y,z,"
    });
    s.push_str(&chain.joint_names().join(","));
    s.push('\n');
    let mut ws = chain.workspace();
    for n in 0..demo.len() {
        s.push_str(&demo.t[n].to_string());
        let quat = if pose {
            chain.fk_unchecked(demo.q_row(n), &mut ws);
            so3::to_xyzw(&so3::from_rotation_matrix(&ws.rotation)).to_vec()
        } else {
            Vec::new()
        };
        for v in demo.x[n].iter().chain(&quat).chain(demo.q_row(n)) {
            s.push(',');
            s.push_str(&v.to_string());
        }
        s.push('\n');
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resampling_a_line_is_exact_and_keeps_the_ends() {
        let t = vec![0.0, 0.013, 0.02, 0.051];
        let q: Vec<f64> = t.iter().flat_map(|&x| [2.0 * x, -x]).collect();
        let (rt, rq) = resample(&t, &q, 2, 100.0);
        assert_eq!(rt.len(), 6);
        for (k, &tk) in rt.iter().enumerate() {
            assert!((rq[2 * k] - 2.0 * tk).abs() < 1e-15 && (rq[2 * k + 1] + tk).abs() < 1e-15);
        }
    }

    #[test]
    fn dtw_undoes_a_known_time_warp() {
        // q(s) = (sin 2 pi s, s^2) on s in [0, 1]; the demo runs the same path on the warped
        // clock s = u + 0.15 sin(pi u).
        let n = 301;
        let path = |s: f64| [(2.0 * std::f64::consts::PI * s).sin(), s * s];
        let reference: Vec<f64> = (0..n)
            .flat_map(|k| path(k as f64 / (n - 1) as f64))
            .collect();
        let demo: Vec<f64> = (0..251)
            .flat_map(|k| {
                let u = k as f64 / 250.0;
                path(u + 0.15 * (std::f64::consts::PI * u).sin())
            })
            .collect();
        let aligned = align_dtw(&reference, &demo, 2);
        let length: f64 = (1..n)
            .map(|k| {
                ((reference[2 * k] - reference[2 * k - 2]).powi(2)
                    + (reference[2 * k + 1] - reference[2 * k - 1]).powi(2))
                .sqrt()
            })
            .sum();
        let worst = (0..n)
            .map(|k| {
                ((aligned[2 * k] - reference[2 * k]).powi(2)
                    + (aligned[2 * k + 1] - reference[2 * k + 1]).powi(2))
                .sqrt()
            })
            .fold(0.0, f64::max);
        assert!(worst < 0.01 * length, "worst {worst} vs length {length}");
        // Unaligned, the same demo is far off.
        let naive = (0..n)
            .map(|k| {
                let j = k * 250 / (n - 1);
                ((demo[2 * j] - reference[2 * k]).powi(2)
                    + (demo[2 * j + 1] - reference[2 * k + 1]).powi(2))
                .sqrt()
            })
            .fold(0.0, f64::max);
        assert!(naive > 0.05 * length, "{naive}");
    }

    #[test]
    fn trimming_keeps_one_rest_sample_at_each_end() {
        let t: Vec<f64> = (0..300).map(|k| k as f64 * 0.01).collect();
        let q: Vec<f64> = t.iter().map(|&x| (x - 1.0).clamp(0.0, 1.0)).collect();
        let r = trim_rests(&t, &q, 1, 0.05);
        assert!(
            r.start.abs_diff(100) <= 1 && r.end.abs_diff(201) <= 1,
            "{r:?}"
        );
        assert_eq!(trim_rests(&t, &vec![0.5; 300], 1, 0.05), 0..300);
    }

    #[test]
    fn rests_split_a_recording_into_its_motions() {
        // rest 0-1 s, move 1-2 s, rest 2-3 s, move 3-4 s, rest 4-5 s, at 100 Hz.
        let t: Vec<f64> = (0..=500).map(|k| k as f64 * 0.01).collect();
        let q: Vec<f64> = t
            .iter()
            .map(|&x| {
                let s = |a: f64| ((x - a).clamp(0.0, 1.0) * std::f64::consts::PI).cos();
                2.0 - s(1.0) - s(3.0)
            })
            .collect();
        let segs = segments_at_rest(&t, &q, 1, 0.05, 0.5);
        assert_eq!(segs.len(), 2, "{segs:?}");
        for (s, (a, b)) in segs.iter().zip([(100usize, 200usize), (300, 400)]) {
            assert!(
                s.start.abs_diff(a) <= 2 && (s.end - 1).abs_diff(b) <= 2,
                "{s:?} vs {a}..{b}"
            );
        }
    }
}
