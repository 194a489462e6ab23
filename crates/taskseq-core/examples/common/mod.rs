//! Shared by the demonstration generators: minimum-jerk paths, resolved-rate IK that follows a
//! hand path with null-space attraction to a posture, and the CSV writer.

// Each generator uses part of this module.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

use nalgebra::{DVector, SVector, Vector3};

use taskseq_core::robot::{Chain, ChainOptions};

/// The generators' command line, `[asset folder, default assets/icub] [seed, default
/// default_seed]`, and the iCub right arm with torso (`root_link` -> `r_hand`, 10 joints) of the
/// folder's `model.urdf`.
pub fn icub_arm(default_seed: u64) -> (PathBuf, u64, Chain) {
    let mut args = std::env::args().skip(1);
    let dir = PathBuf::from(args.next().unwrap_or_else(|| "assets/icub".into()));
    let seed: u64 = args
        .next()
        .map(|s| s.parse().expect("seed must be an integer"))
        .unwrap_or(default_seed);
    let chain = Chain::from_urdf_file(
        dir.join("model.urdf"),
        "root_link",
        "r_hand",
        &ChainOptions::default(),
    )
    .expect("the iCub URDF loads");
    (dir, seed, chain)
}

/// Minimum-jerk interpolation between waypoints `(t, v)`; held before the first and after the last.
pub fn min_jerk<const N: usize>(waypoints: &[(f64, SVector<f64, N>)], t: f64) -> SVector<f64, N> {
    if t <= waypoints[0].0 {
        return waypoints[0].1;
    }
    for w in waypoints.windows(2) {
        let ((t0, p0), (t1, p1)) = (w[0], w[1]);
        if t <= t1 {
            let u = (t - t0) / (t1 - t0);
            let s = u * u * u * (10.0 - 15.0 * u + 6.0 * u * u);
            return p0 + (p1 - p0) * s;
        }
    }
    waypoints[waypoints.len() - 1].1
}

/// Resolved-rate IK along `path` with null-space attraction to `posture`; returns q per sample.
pub fn follow(
    chain: &Chain,
    times: &[f64],
    path: impl Fn(f64) -> Vector3<f64>,
    posture: &[f64],
) -> Vec<Vec<f64>> {
    let d = chain.dof();
    let mut ws = chain.workspace();
    let mut q = posture.to_vec();
    let mut step = |q: &mut Vec<f64>, target: Vector3<f64>, gain: f64| {
        chain.fk_jacobian(q, &mut ws).expect("finite posture");
        let j = ws.jacobian.clone();
        let jjt = &j * j.transpose();
        let inv = (jjt + nalgebra::Matrix3::identity() * 1e-6)
            .try_inverse()
            .expect("damped J J' is invertible");
        let jp = j.transpose() * inv;
        let err = target - ws.position;
        let pref = DVector::from_iterator(d, (0..d).map(|i| gain * (posture[i] - q[i])));
        let null = &pref - &jp * (&j * &pref);
        let dq = &jp * err + null;
        for i in 0..d {
            q[i] += dq[i];
        }
    };
    // Settle onto the start of the path, keeping the posture.
    for _ in 0..300 {
        step(&mut q, path(times[0]), 0.1);
    }
    let mut out = Vec::with_capacity(times.len());
    for &t in times {
        for _ in 0..3 {
            step(&mut q, path(t), 0.05);
        }
        out.push(q.clone());
    }
    out
}

/// Writes `t, x, y, z, <joints>` with x = FK(q); panics on a sample outside the joint limits.
pub fn write_csv(chain: &Chain, path: &Path, times: &[f64], qs: &[Vec<f64>]) {
    write_csv_with(chain, path, times, qs, &[], &[]);
}

/// [`write_csv`] with extra columns (`extra_names`, one row of values per sample) after the
/// joints.
pub fn write_csv_with(
    chain: &Chain,
    path: &Path,
    times: &[f64],
    qs: &[Vec<f64>],
    extra_names: &[String],
    extra: &[Vec<f64>],
) {
    let mut ws = chain.workspace();
    let mut text = format!("t,x,y,z,{}", chain.joint_names().join(","));
    for name in extra_names {
        text.push(',');
        text.push_str(name);
    }
    text.push('\n');
    for (i, (t, q)) in times.iter().zip(qs).enumerate() {
        for (j, v) in q.iter().enumerate() {
            let (lo, hi) = (chain.lower()[j], chain.upper()[j]);
            assert!(
                *v >= lo && *v <= hi,
                "{}: joint {} = {v} outside [{lo}, {hi}] at t = {t}",
                path.display(),
                chain.joint_names()[j]
            );
        }
        chain.fk(q, &mut ws).expect("finite posture");
        let p = ws.position;
        text.push_str(&format!("{t},{},{},{}", p[0], p[1], p[2]));
        for v in q.iter().chain(extra.get(i).into_iter().flatten()) {
            text.push_str(&format!(",{v}"));
        }
        text.push('\n');
    }
    std::fs::write(path, text).unwrap_or_else(|e| panic!("cannot write {}: {e}", path.display()));
}
