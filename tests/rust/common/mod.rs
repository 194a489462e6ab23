//! Fixtures shared by the end-to-end tests: a two-task problem on the 5-joint test arm
//! (`tests/fixtures/arm5.urdf`), with demonstrations made by FK of smooth joint trajectories so
//! that x = FK(q) exactly, written into a fresh temporary folder with a schedule.

#![allow(dead_code)]

use std::path::{Path, PathBuf};

use taskseq_core::robot::{Chain, ChainOptions};

/// Path of a fixture file.
pub fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures")
        .join(name)
}

/// A fresh, empty temporary folder (removed by the OS; names are unique per process and call).
pub fn temp_dir(tag: &str) -> PathBuf {
    use std::sync::atomic::{AtomicUsize, Ordering};
    static COUNT: AtomicUsize = AtomicUsize::new(0);
    let dir = std::env::temp_dir().join(format!(
        "taskseq-test-{tag}-{}-{}",
        std::process::id(),
        COUNT.fetch_add(1, Ordering::SeqCst)
    ));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Writes a demonstration CSV of joint trajectory `q(t)` with x = FK(q).
fn write_demo(chain: &Chain, path: &Path, t: &[f64], q: impl Fn(f64) -> Vec<f64>) {
    let mut ws = chain.workspace();
    let mut text = format!("t,x,y,z,{}\n", chain.joint_names().join(","));
    for &ti in t {
        let qi = q(ti);
        chain.fk(&qi, &mut ws).unwrap();
        let p = ws.position;
        text.push_str(&format!("{ti},{},{},{}", p[0], p[1], p[2]));
        for v in qi {
            text.push_str(&format!(",{v}"));
        }
        text.push('\n');
    }
    std::fs::write(path, text).unwrap();
}

/// Builds the two-task problem in `dir`: task `reach` (4 s, elbow up) and task `wipe` (2 s,
/// started at 1 s, elbow down and wrist bent), 4 demonstrations each at 50 Hz, and
/// `schedule.json` with the given optimizer JSON object. Returns the schedule path.
pub fn two_task_problem(dir: &Path, optimizer: &str) -> PathBuf {
    let urdf = fixture("arm5.urdf");
    std::fs::copy(&urdf, dir.join("arm5.urdf")).unwrap();
    let chain = Chain::from_urdf_file(&urdf, "base", "tool", &ChainOptions::default()).unwrap();
    for task in ["reach", "wipe"] {
        std::fs::create_dir_all(dir.join("demos").join(task)).unwrap();
    }
    for m in 0..4 {
        let s = m as f64;
        let amp = 1.0 + 0.05 * (s - 1.5);
        let phase = 0.05 * s;
        let t: Vec<f64> = (0..=200).map(|i| i as f64 * 0.02).collect();
        write_demo(
            &chain,
            &dir.join(format!("demos/reach/demo_{m}.csv")),
            &t,
            |t| {
                let u = (t / 4.0 * std::f64::consts::PI + phase).sin();
                vec![
                    0.2 + 0.4 * amp * u,
                    0.5 + 0.1 * u + 0.01 * s,
                    0.9 - 0.2 * amp * u,
                    0.3 + 0.02 * s,
                    0.4 + 0.1 * u,
                ]
            },
        );
        let t: Vec<f64> = (0..=100).map(|i| i as f64 * 0.02).collect();
        write_demo(
            &chain,
            &dir.join(format!("demos/wipe/demo_{m}.csv")),
            &t,
            |t| {
                let w = (t * std::f64::consts::PI * amp + phase).sin();
                vec![
                    0.5 + 0.2 * w,
                    0.9 + 0.01 * s,
                    0.4 + 0.1 * w,
                    -0.5 - 0.02 * s,
                    1.0 + 0.05 * w,
                ]
            },
        );
    }
    let schedule = format!(
        r#"{{
  "robot": {{"urdf": "arm5.urdf", "base": "base", "tip": "tool"}},
  "time": {{"duration": 4.0, "dt": 0.01}},
  "tasks": [
    {{"name": "reach", "demos": ["demos/reach/*.csv"], "gmm": {{"components": 4}}}},
    {{"name": "wipe", "demos": ["demos/wipe/*.csv"], "start": 1.0, "gmm": {{"components": 3}}}}
  ],
  "activation": {{"keyframes": {{
    "reach": [[0, 1], [0.8, 1], [1.4, 0], [2.6, 0], [3.2, 1], [4, 1]],
    "wipe": [[0, 0], [0.8, 0], [1.4, 1], [2.6, 1], [3.2, 0], [4, 0]]
  }}}},
  "ik": {{"tracking_tolerance": 0.01}},
  "optimizer": {optimizer}
}}"#
    );
    let path = dir.join("schedule.json");
    std::fs::write(&path, schedule).unwrap();
    path
}

/// A one-task problem whose J J' is singular at every step: the 5-joint arm with `yaw` and
/// `forearm_roll` locked at 0 leaves three pitch joints about parallel axes, so the tip moves in
/// the x-z plane only and J (3 x 3) has rank 2 everywhere. Plain IK tracks the planar path on the
/// IK's rank-dropping eigen path; the exact gradient is not defined there. 4 demonstrations of
/// 3 s at 50 Hz; `schedule.json` with the given optimizer JSON object. Returns the schedule path.
pub fn planar_problem(dir: &Path, optimizer: &str) -> PathBuf {
    let urdf = fixture("arm5.urdf");
    std::fs::copy(&urdf, dir.join("arm5.urdf")).unwrap();
    let options = ChainOptions {
        joints: Some(vec!["shoulder".into(), "elbow".into(), "wrist".into()]),
        ..Default::default()
    };
    let chain = Chain::from_urdf_file(&urdf, "base", "tool", &options).unwrap();
    std::fs::create_dir_all(dir.join("demos/fold")).unwrap();
    for m in 0..4 {
        let s = m as f64;
        let t: Vec<f64> = (0..=150).map(|i| i as f64 * 0.02).collect();
        write_demo(
            &chain,
            &dir.join(format!("demos/fold/demo_{m}.csv")),
            &t,
            |t| {
                let u = (t / 3.0 * std::f64::consts::PI + 0.05 * s).sin();
                vec![0.3 + 0.3 * u, 0.8 - 0.3 * u + 0.02 * s, 0.4 + 0.2 * u]
            },
        );
    }
    let schedule = format!(
        r#"{{
  "robot": {{"urdf": "arm5.urdf", "base": "base", "tip": "tool",
             "joints": ["shoulder", "elbow", "wrist"], "locked": {{"yaw": 0.0, "forearm_roll": 0.0}}}},
  "time": {{"duration": 3.0, "dt": 0.01}},
  "tasks": [{{"name": "fold", "demos": ["demos/fold/*.csv"], "gmm": {{"components": 3}}}}],
  "activation": {{"keyframes": {{"fold": [[0, 1], [3, 1]]}}}},
  "ik": {{"tracking_tolerance": 0.01}},
  "optimizer": {optimizer}
}}"#
    );
    let path = dir.join("schedule.json");
    std::fs::write(&path, schedule).unwrap();
    path
}
