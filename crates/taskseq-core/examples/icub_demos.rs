//! Generates the shipped iCub demonstrations (`assets/icub/demos/<task>/demo_<m>.csv`).
//!
//! ```sh
//! cargo run --release -p taskseq-core --example icub_demos -- assets/icub 7
//! ```
//! (arguments: the iCub asset folder, holding `model.urdf`, and the seed; both optional.)
//!
//! Each demonstration is synthesized like a kinesthetic teaching session: a Cartesian hand path
//! (waypoints joined by minimum-jerk segments, or a wiping stroke) is followed by resolved-rate
//! IK on the iCub right arm with torso (`root_link` -> `r_hand`, 10 joints), while the arm's
//! redundancy is pulled towards the task's characteristic posture: elbow low and torso upright
//! for pick-and-place, torso leaning forward and elbow raised for cleaning. Every demonstration
//! varies like a human's: waypoint timing, positions and stroke amplitude, and the posture itself.
//! The CSV stores the joint trajectory and x = FK(q) computed from it (so x = FK(q) holds exactly);
//! the generator checks that every sample is inside the URDF joint limits.

use std::f64::consts::PI;

use nalgebra::Vector3;
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal};

const RATE_HZ: f64 = 100.0;
const N_DEMOS: usize = 5;

mod common;
use common::{follow, min_jerk, write_csv};

fn main() {
    let (dir, seed, chain) = common::icub_arm(7);
    let mut rng = StdRng::seed_from_u64(seed);
    let n01 = Normal::new(0.0, 1.0).expect("valid normal");
    let mut g = move |sd: f64| sd * n01.sample(&mut rng);

    // Characteristic postures (torso pitch, roll, yaw; shoulder pitch, roll, yaw; elbow; wrist prosup, pitch, yaw).
    let pick_posture = [0.0, 0.0, 0.0, -0.9, 0.28, 0.2, 0.95, 0.0, -0.2, 0.0];
    let clean_posture = [0.38, 0.08, 0.12, -0.65, 0.95, 0.45, 1.25, -0.3, -0.5, 0.1];

    for task in ["pick_and_place", "cleaning"] {
        std::fs::create_dir_all(dir.join("demos").join(task)).expect("create the demos folder");
    }
    for m in 0..N_DEMOS {
        // Pick-and-place, 15 s: rest -> hand-over point in front -> lift -> placement on the table.
        let times: Vec<f64> = (0..=(15.0 * RATE_HZ) as usize)
            .map(|i| i as f64 / RATE_HZ)
            .collect();
        let rest = Vector3::new(-0.19, 0.15, -0.05);
        let handover = Vector3::new(-0.31 + g(0.012), 0.10 + g(0.012), 0.17 + g(0.01));
        let lift = Vector3::new(-0.30 + g(0.01), 0.13 + g(0.01), 0.14 + g(0.01));
        let place = Vector3::new(-0.26 + g(0.012), 0.17 + g(0.012), 0.045 + g(0.005));
        let (t1, t2, t3, t4) = (3.5 + g(0.25), 5.0 + g(0.2), 8.5 + g(0.3), 12.0 + g(0.3));
        let wp = [
            (0.5 + g(0.1), rest),
            (t1, handover),
            (t2, handover),
            (t3, lift),
            (t4, place),
            (14.5, place),
        ];
        let posture: Vec<f64> = pick_posture.iter().map(|v| v + g(0.04)).collect();
        let qs = follow(&chain, &times, |t| min_jerk(&wp, t), &posture);
        write_csv(
            &chain,
            &dir.join(format!("demos/pick_and_place/demo_{m}.csv")),
            &times,
            &qs,
        );

        // Cleaning, 5 s: wipe back and forth along the table (y), with a small forward-back drift.
        let times: Vec<f64> = (0..=(5.0 * RATE_HZ) as usize)
            .map(|i| i as f64 / RATE_HZ)
            .collect();
        let centre = Vector3::new(-0.27 + g(0.01), 0.22 + g(0.01), 0.05 + g(0.004));
        let amp = 0.06 * (1.0 + g(0.1));
        let freq = 0.6 * (1.0 + g(0.05));
        let drift = 0.015 * (1.0 + g(0.2));
        let posture: Vec<f64> = clean_posture.iter().map(|v| v + g(0.04)).collect();
        let stroke = move |t: f64| {
            let ramp = (t / 0.5).min(1.0);
            centre
                + Vector3::new(
                    drift * (2.0 * PI * 0.5 * freq * t).sin(),
                    ramp * amp * (2.0 * PI * freq * t).sin(),
                    0.0,
                )
        };
        let qs = follow(&chain, &times, stroke, &posture);
        write_csv(
            &chain,
            &dir.join(format!("demos/cleaning/demo_{m}.csv")),
            &times,
            &qs,
        );
    }
    println!(
        "wrote {} demonstrations per task into {}",
        N_DEMOS,
        dir.join("demos").display()
    );
}
