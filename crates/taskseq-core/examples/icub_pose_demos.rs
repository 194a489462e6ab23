//! Generates the shipped iCub pose demonstrations (`assets/icub/demos/{pouring,wiping}/demo_<m>.csv`,
//! with the hand orientation in columns `qx, qy, qz, qw`).
//!
//! ```sh
//! cargo run --release -p taskseq-core --example icub_pose_demos -- assets/icub 11
//! ```
//! (arguments: the iCub asset folder, holding `model.urdf`, and the seed; both optional.)
//!
//! Like `icub_demos`, each demonstration is a synthesized teaching session on the iCub right arm
//! with torso (`root_link` -> `r_hand`, 10 joints), but the resolved-rate IK follows a 6-D hand
//! pose, so the orientation is part of what was demonstrated:
//! - **pouring** (9 s): carry the hand above a glass, turn it about the base's x axis by about 70
//!   degrees (tilting a bottle), hold, turn back, withdraw and rest;
//! - **wiping** (6 s): wipe back and forth along the table with the palm held at one orientation.
//!
//! The remaining 4 degrees of freedom are pulled towards each task's characteristic posture.
//! Timing, places, the tilt angle and the posture vary between demonstrations. The CSV stores q,
//! x = FK(q) and the FK orientation; as in real recordings the quaternion's sign is arbitrary: one
//! demonstration is written entirely as -q and another flips hemisphere on about a tenth of its
//! rows. The generator checks that every sample is inside the URDF joint limits.

use std::f64::consts::PI;
use std::path::Path;

use nalgebra::{DMatrix, DVector, UnitQuaternion, Vector3, Vector6};
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use rand_distr::{Distribution, Normal};

use taskseq_core::math::so3;
use taskseq_core::robot::{Chain, Workspace};

const RATE_HZ: f64 = 100.0;
const N_DEMOS: usize = 5;

mod common;
use common::min_jerk;

fn orientation(ws: &Workspace) -> UnitQuaternion<f64> {
    so3::from_rotation_matrix(&ws.rotation)
}

/// One damped resolved-rate step towards `target` (position only when `orientation` is None)
/// with null-space attraction to `posture`.
fn step(
    chain: &Chain,
    ws: &mut Workspace,
    q: &mut [f64],
    target: (&Vector3<f64>, Option<&UnitQuaternion<f64>>),
    posture: &[f64],
    gain: f64,
) {
    let d = chain.dof();
    chain.fk_jacobian(q, ws).expect("finite posture");
    let (j, err) = match target.1 {
        None => (
            DMatrix::from_column_slice(3, d, ws.jacobian.as_slice()),
            DVector::from_column_slice((target.0 - ws.position).as_slice()),
        ),
        Some(r) => {
            let e = so3::log_at(&orientation(ws), r);
            let dp = target.0 - ws.position;
            (
                DMatrix::from_column_slice(6, d, ws.jacobian_full().as_slice()),
                DVector::from_column_slice(
                    Vector6::new(dp[0], dp[1], dp[2], e[0], e[1], e[2]).as_slice(),
                ),
            )
        }
    };
    let m = j.nrows();
    let inv = (&j * j.transpose() + DMatrix::identity(m, m) * 1e-6)
        .try_inverse()
        .expect("damped J J' is invertible");
    let jp = j.transpose() * inv;
    let pref = DVector::from_iterator(d, (0..d).map(|i| gain * (posture[i] - q[i])));
    let null = &pref - &jp * (&j * &pref);
    let dq = &jp * err + null;
    for i in 0..d {
        q[i] += dq[i];
    }
}

/// Settles on the path's start position with the posture, then follows the pose path whose
/// orientation is `turn(t) ⊗ R0`, R0 the settled orientation (so it is reachable by construction).
fn follow(
    chain: &Chain,
    times: &[f64],
    path: impl Fn(f64) -> Vector3<f64>,
    turn: impl Fn(f64) -> UnitQuaternion<f64>,
    posture: &[f64],
) -> Vec<Vec<f64>> {
    let mut ws = chain.workspace();
    let mut q = posture.to_vec();
    for _ in 0..300 {
        step(
            chain,
            &mut ws,
            &mut q,
            (&path(times[0]), None),
            posture,
            0.1,
        );
    }
    chain.fk(&q, &mut ws).expect("finite posture");
    let r0 = orientation(&ws);
    let mut out = Vec::with_capacity(times.len());
    for &t in times {
        let r = turn(t) * r0;
        for _ in 0..3 {
            step(chain, &mut ws, &mut q, (&path(t), Some(&r)), posture, 0.05);
        }
        out.push(q.clone());
    }
    out
}

/// How the quaternion signs of one demonstration are written.
#[derive(Clone, Copy)]
enum Signs {
    Canonical,
    Negated,
    Flipping,
}

fn write_csv(
    chain: &Chain,
    path: &Path,
    times: &[f64],
    qs: &[Vec<f64>],
    signs: Signs,
    rng: &mut StdRng,
) {
    let mut ws = chain.workspace();
    let mut text = format!("t,x,y,z,qx,qy,qz,qw,{}\n", chain.joint_names().join(","));
    for (t, q) in times.iter().zip(qs) {
        for (i, v) in q.iter().enumerate() {
            let (lo, hi) = (chain.lower()[i], chain.upper()[i]);
            assert!(
                *v >= lo && *v <= hi,
                "{}: joint {} = {v} outside [{lo}, {hi}] at t = {t}",
                path.display(),
                chain.joint_names()[i]
            );
        }
        chain.fk(q, &mut ws).expect("finite posture");
        let p = ws.position;
        let mut o = so3::to_xyzw(&so3::canonical(&orientation(&ws)));
        let flip = match signs {
            Signs::Canonical => false,
            Signs::Negated => true,
            Signs::Flipping => rng.random::<f64>() < 0.1,
        };
        if flip {
            o.iter_mut().for_each(|v| *v = -*v);
        }
        text.push_str(&format!(
            "{t},{},{},{},{},{},{},{}",
            p[0], p[1], p[2], o[0], o[1], o[2], o[3]
        ));
        for v in q {
            text.push_str(&format!(",{v}"));
        }
        text.push('\n');
    }
    std::fs::write(path, text).unwrap_or_else(|e| panic!("cannot write {}: {e}", path.display()));
}

// Characteristic postures (torso pitch, roll, yaw; shoulder pitch, roll, yaw; elbow; wrist prosup, pitch, yaw).
const POUR_POSTURE: [f64; 10] = [0.05, 0.0, 0.05, -0.85, 0.35, 0.25, 1.0, 0.0, -0.1, -0.05];
const WIPE_POSTURE: [f64; 10] = [0.38, 0.08, 0.12, -0.65, 0.95, 0.45, 1.25, -0.3, -0.5, 0.1];

fn main() {
    let (dir, seed, chain) = common::icub_arm(11);
    let mut rng = StdRng::seed_from_u64(seed);
    let mut signs_rng = StdRng::seed_from_u64(seed ^ 0x5157);
    let n01 = Normal::new(0.0, 1.0).expect("valid normal");
    let mut g = move |sd: f64| sd * n01.sample(&mut rng);

    for task in ["pouring", "wiping"] {
        std::fs::create_dir_all(dir.join("demos").join(task)).expect("create the demos folder");
    }
    for m in 0..N_DEMOS {
        let signs = match m {
            1 => Signs::Negated,
            3 => Signs::Flipping,
            _ => Signs::Canonical,
        };
        pour_demo(&chain, &dir, m, &mut g, (signs, &mut signs_rng));
        wipe_demo(&chain, &dir, m, &mut g, (signs, &mut signs_rng));
    }
    println!(
        "wrote {} pose demonstrations per task into {}",
        N_DEMOS,
        dir.join("demos").display()
    );
}

/// Demonstration m of pouring, 9 s: rest -> above the glass -> tilt about the base x axis ->
/// hold -> back -> rest; `g(sd)` draws the variations (in this order).
fn pour_demo(
    chain: &Chain,
    dir: &std::path::Path,
    m: usize,
    g: &mut impl FnMut(f64) -> f64,
    (signs, signs_rng): (Signs, &mut StdRng),
) {
    let pour_posture = POUR_POSTURE;
    // Pouring, 9 s: rest -> above the glass -> tilt about the base x axis -> hold -> back -> rest.
    let times: Vec<f64> = (0..=(9.0 * RATE_HZ) as usize)
        .map(|i| i as f64 / RATE_HZ)
        .collect();
    let rest = Vector3::new(-0.24, 0.14, 0.05);
    let glass = Vector3::new(-0.29 + g(0.01), 0.12 + g(0.01), 0.13 + g(0.008));
    let (t1, t2, t3, t4) = (2.5 + g(0.15), 3.8 + g(0.15), 5.0 + g(0.15), 6.3 + g(0.15));
    let tilt = 1.2 * (1.0 + g(0.06));
    let path_wp = [
        (0.3, rest),
        (t1, glass),
        (t4, glass),
        (7.8, rest + Vector3::new(0.0, 0.0, 0.03)),
    ];
    let angle_wp = [
        (t1 - 0.3, nalgebra::Vector1::new(0.0)),
        (t2, nalgebra::Vector1::new(tilt)),
        (t3, nalgebra::Vector1::new(tilt)),
        (t4, nalgebra::Vector1::new(0.0)),
    ];
    let posture: Vec<f64> = pour_posture.iter().map(|v| v + g(0.04)).collect();
    let qs = follow(
        chain,
        &times,
        |t| min_jerk(&path_wp, t),
        |t| so3::exp(&(Vector3::x() * min_jerk(&angle_wp, t)[0])),
        &posture,
    );
    write_csv(
        chain,
        &dir.join(format!("demos/pouring/demo_{m}.csv")),
        &times,
        &qs,
        signs,
        signs_rng,
    );
}

/// Demonstration m of wiping, 6 s: back and forth along the table (y), the palm's orientation
/// held; `g(sd)` draws the variations (in this order).
fn wipe_demo(
    chain: &Chain,
    dir: &std::path::Path,
    m: usize,
    g: &mut impl FnMut(f64) -> f64,
    (signs, signs_rng): (Signs, &mut StdRng),
) {
    let wipe_posture = WIPE_POSTURE;
    // Wiping, 6 s: back and forth along the table (y), the palm's orientation held.
    let times: Vec<f64> = (0..=(6.0 * RATE_HZ) as usize)
        .map(|i| i as f64 / RATE_HZ)
        .collect();
    let centre = Vector3::new(-0.27 + g(0.01), 0.22 + g(0.01), 0.05 + g(0.004));
    let amp = 0.06 * (1.0 + g(0.1));
    let freq = 0.6 * (1.0 + g(0.05));
    let posture: Vec<f64> = wipe_posture.iter().map(|v| v + g(0.04)).collect();
    let stroke = move |t: f64| {
        let ramp = (t / 0.5).min(1.0);
        centre + Vector3::new(0.0, ramp * amp * (2.0 * PI * freq * t).sin(), 0.0)
    };
    let qs = follow(
        chain,
        &times,
        stroke,
        |_| UnitQuaternion::identity(),
        &posture,
    );
    write_csv(
        chain,
        &dir.join(format!("demos/wiping/demo_{m}.csv")),
        &times,
        &qs,
        signs,
        signs_rng,
    );
}
