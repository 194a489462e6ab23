//! Generates the shipped iCub reach-and-place demonstrations with object frames
//! (`assets/icub/demos/reach_and_place/demo_<m>.csv`, docs/METHOD.md 8).
//!
//! ```sh
//! cargo run --release -p taskseq-core --example icub_reach_demos -- assets/icub 5
//! ```
//! (arguments: the iCub asset folder, holding `model.urdf`, and the seed; both optional.)
//!
//! Each demonstration (8 s) picks an object up from the table and puts it down on a target: from
//! the rest pose the hand goes above the object, down onto it (the grasp, held from 3.5 s to
//! 4 s), lifts it, carries it above the target and sets it down. The object and the target are
//! somewhere else in every demonstration (object within ±4 cm, target within ±3 cm of their
//! nominal places); their positions are recorded in every row as the frame columns
//! `object.x, object.y, object.z` and `target.x, target.y, target.z` (orientations are the
//! identity, so no `.qx..qw` columns). As in `icub_demos`, resolved-rate IK on the right arm with
//! torso (`root_link` -> `r_hand`, 10 joints) follows the hand path with the redundancy pulled
//! towards a posture that varies between demonstrations; x = FK(q) exactly, and every sample is
//! checked against the URDF joint limits.
//!
//! The first 8 demonstrations are the task's; the generator also writes 4 held-out ones
//! (`assets/icub/demos/reach_and_place_heldout/`) at object and target places inside the
//! demonstrated range that no demonstration used, for the leave-out comparisons of EXPERIMENTS.md.

use nalgebra::Vector3;
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal, Uniform};

mod common;
use common::{follow, min_jerk, write_csv_with};

const RATE_HZ: f64 = 100.0;
const N_DEMOS: usize = 8;
const N_HELD_OUT: usize = 4;

/// Nominal object and target places (base frame `root_link`, metres): on the table in front of
/// the right hand.
const OBJECT: [f64; 3] = [-0.28, 0.12, 0.05];
const TARGET: [f64; 3] = [-0.22, 0.25, 0.05];

fn main() {
    let (dir, seed, chain) = common::icub_arm(5);
    let mut rng = StdRng::seed_from_u64(seed);
    let n01 = Normal::new(0.0, 1.0).expect("valid normal");
    let u11 = Uniform::new(-1.0, 1.0).expect("valid range");
    let posture0 = [0.05, 0.0, 0.1, -0.8, 0.35, 0.25, 1.0, 0.0, -0.25, 0.0];
    let names: Vec<String> = ["object", "target"]
        .iter()
        .flat_map(|f| ["x", "y", "z"].map(|a| format!("{f}.{a}")))
        .collect();
    let times: Vec<f64> = (0..=(8.0 * RATE_HZ) as usize)
        .map(|i| i as f64 / RATE_HZ)
        .collect();
    for folder in ["reach_and_place", "reach_and_place_heldout"] {
        std::fs::create_dir_all(dir.join("demos").join(folder)).expect("create the demos folder");
    }
    // Demonstrated places spread over the range; held-out ones drawn inside it.
    let spread = |m: usize, n: usize, phase: f64| -> f64 {
        // A stratified coordinate in [-1, 1]: demonstrations cover the range evenly.
        ((m as f64 + 0.5) / n as f64 * 2.0 - 1.0) * (if phase > 0.0 { 1.0 } else { -1.0 })
    };
    for m in 0..N_DEMOS + N_HELD_OUT {
        let held_out = m >= N_DEMOS;
        let (ox, oy, tx, ty) = if held_out {
            let mut u = || 0.7 * u11.sample(&mut rng);
            (u(), u(), u(), u())
        } else {
            // Object x and y, target x and y: stratified and shuffled by a fixed permutation so
            // that the four coordinates are not correlated.
            let perm = [3, 6, 0, 5, 2, 7, 1, 4];
            let perm2 = [5, 2, 7, 0, 4, 1, 6, 3];
            (
                spread(m, N_DEMOS, 1.0),
                spread(perm[m], N_DEMOS, 1.0),
                spread(perm2[m], N_DEMOS, -1.0),
                spread(perm[perm2[m]], N_DEMOS, 1.0),
            )
        };
        let object = Vector3::new(OBJECT[0] + 0.04 * ox, OBJECT[1] + 0.04 * oy, OBJECT[2]);
        let target = Vector3::new(TARGET[0] + 0.03 * tx, TARGET[1] + 0.03 * ty, TARGET[2]);
        let mut g = |sd: f64| sd * n01.sample(&mut rng);
        let rest = Vector3::new(-0.19, 0.15, -0.05);
        let up = Vector3::new(0.0, 0.0, 0.06);
        let wp = [
            (0.5 + g(0.05), rest),
            (2.5 + g(0.08), object + up),
            (3.5, object),
            (4.0, object),
            (5.0 + g(0.08), object + up * 1.3),
            (6.5 + g(0.08), target + up),
            (7.4, target),
        ];
        let posture: Vec<f64> = posture0.iter().map(|v| v + g(0.03)).collect();
        let qs = follow(&chain, &times, |t| min_jerk(&wp, t), &posture);
        let frames: Vec<Vec<f64>> = times
            .iter()
            .map(|_| {
                vec![
                    object[0], object[1], object[2], target[0], target[1], target[2],
                ]
            })
            .collect();
        let path = if held_out {
            dir.join(format!(
                "demos/reach_and_place_heldout/demo_{}.csv",
                m - N_DEMOS
            ))
        } else {
            dir.join(format!("demos/reach_and_place/demo_{m}.csv"))
        };
        write_csv_with(&chain, &path, &times, &qs, &names, &frames);
    }
    println!(
        "wrote {N_DEMOS} demonstrations and {N_HELD_OUT} held-out ones into {}",
        dir.join("demos").display()
    );
}
