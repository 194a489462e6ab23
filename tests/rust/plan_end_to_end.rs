//! Algorithm 1 end to end on a small synthetic two-task problem (5-joint spatial arm).

mod common;

use taskseq_core::plan::{PlanOptions, plan};
use taskseq_core::schedule::PlanConfig;

const OPTIMIZER: &str = r#"{"updates": 12, "rollouts": 5, "repetitions": 2, "noise_variance": 0.01, "weighting": "pi-bb", "seed": 3}"#;

#[test]
fn optimized_plan_beats_plain_ik_tracks_the_path_and_is_thread_count_independent() {
    let dir = common::temp_dir("plan");
    let schedule = common::two_task_problem(&dir, OPTIMIZER);
    let cfg = PlanConfig::from_file(&schedule).unwrap();
    let r1 = plan(
        &cfg,
        &PlanOptions {
            threads: 1,
            seed: None,
        },
        &|_| {},
    )
    .unwrap();
    let r2 = plan(
        &cfg,
        &PlanOptions {
            threads: 2,
            seed: None,
        },
        &|_| {},
    )
    .unwrap();

    assert!(
        r1.cost_final < r1.cost_initial,
        "final {} >= initial {}",
        r1.cost_final,
        r1.cost_initial
    );
    assert!(
        r1.tracking_error_max < cfg.ik.tracking_tolerance,
        "tracking {}",
        r1.tracking_error_max
    );
    assert_eq!(r1.cost_history.len(), 2);
    assert!(
        r1.cost_history
            .iter()
            .all(|h| h.len() == 13 && h[0] == r1.cost_initial)
    );
    assert_eq!(r1.q.len(), r1.n_steps() * 5);
    assert!(r1.q.iter().all(|v| v.is_finite()));

    // Bit-identical for 1 and 2 threads.
    assert_eq!(r1.q, r2.q);
    assert_eq!(r1.cost_history, r2.cost_history);
    assert_eq!(r1.theta, r2.theta);
    assert_eq!((r1.threads, r2.threads), (1, 2));

    // The plan of the best Theta reproduces the reported final cost, and plain IK the initial one.
    let best_from_history = r1.cost_history[r1.best_repetition][r1.best_update];
    assert_eq!(best_from_history, r1.cost_final);

    // Another seed explores differently.
    let r3 = plan(
        &cfg,
        &PlanOptions {
            threads: 2,
            seed: Some(99),
        },
        &|_| {},
    )
    .unwrap();
    assert_ne!(r3.cost_history, r1.cost_history);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn one_task_without_null_space_ignores_theta() {
    // d = 3: lock the roll and wrist joints; one task active everywhere.
    let dir = common::temp_dir("nonull");
    let schedule =
        common::two_task_problem(&dir, r#"{"updates": 3, "rollouts": 4, "repetitions": 1}"#);
    let text = std::fs::read_to_string(&schedule).unwrap();
    let text = text
        .replace(
            r#""tip": "tool"}"#,
            r#""tip": "tool", "joints": ["yaw", "shoulder", "elbow"]}"#,
        )
        .replace(
            r#""wipe": [[0, 0], [0.8, 0], [1.4, 1], [2.6, 1], [3.2, 0], [4, 0]]"#,
            r#""wipe": [[0, 0]]"#,
        )
        .replace(
            r#""reach": [[0, 1], [0.8, 1], [1.4, 0], [2.6, 0], [3.2, 1], [4, 1]]"#,
            r#""reach": [[0, 1]]"#,
        );
    // Demonstrations must name exactly the active joints: rewrite them without the locked ones.
    for entry in glob::glob(dir.join("demos/*/*.csv").to_str().unwrap()).unwrap() {
        let p = entry.unwrap();
        let t = std::fs::read_to_string(&p).unwrap();
        let out: String = t
            .lines()
            .map(|l| l.split(',').take(7).collect::<Vec<_>>().join(",") + "\n")
            .collect();
        std::fs::write(&p, out).unwrap();
    }
    std::fs::write(&schedule, text).unwrap();
    let cfg = PlanConfig::from_file(&schedule).unwrap();
    let r = plan(
        &cfg,
        &PlanOptions {
            threads: 2,
            seed: None,
        },
        &|_| {},
    )
    .unwrap();
    assert_eq!(r.dof(), 3);
    for h in &r.cost_history {
        for c in h {
            assert!(
                (c - r.cost_initial).abs() <= 1e-9 * r.cost_initial.abs().max(1.0),
                "{c} vs {}",
                r.cost_initial
            );
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}
