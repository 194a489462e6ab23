//! Determinism and numerical robustness of the planner (no output files here; see bad_input.rs).

mod common;

use std::io::Cursor;

use taskseq_core::log::write_mcap;
use taskseq_core::plan::schedule::PlanConfig;
use taskseq_core::plan::{PlanOptions, PlanResult, plan};

const OPTIMIZER: &str = r#"{"method": "pi2", "updates": 4, "rollouts": 5, "repetitions": 2, "noise_variance": 0.001, "seed": 5}"#;

fn run(cfg: &PlanConfig, threads: usize, seed: Option<u64>) -> PlanResult {
    plan(
        &cfg.check().unwrap(),
        &PlanOptions {
            threads,
            seed,
            ..Default::default()
        },
        &|_| {},
    )
    .unwrap()
}

fn mcap_bytes(r: &PlanResult) -> Vec<u8> {
    write_mcap(r, Cursor::new(Vec::new())).unwrap().into_inner()
}

#[test]
fn plans_are_bit_identical_across_thread_counts_and_runs_and_differ_across_seeds() {
    let dir = common::temp_dir("determinism");
    let cfg = PlanConfig::from_file(&common::two_task_problem(&dir, OPTIMIZER)).unwrap();
    let r1 = run(&cfg, 1, None);
    let mut reference = mcap_bytes(&r1);
    for threads in [2, 4] {
        let mut r = run(&cfg, threads, None);
        assert_eq!(
            r.optimized.q, r1.optimized.q,
            "q* differs with {threads} threads"
        );
        assert_eq!(r.optimizer.cost_history, r1.optimizer.cost_history);
        assert_eq!(r.optimizer.theta, r1.optimizer.theta);
        // The MCAP metadata records the thread count; everything else must be byte-identical.
        assert_eq!(r.optimizer.threads, threads);
        r.optimizer.threads = r1.optimizer.threads;
        assert_eq!(
            mcap_bytes(&r),
            reference,
            "MCAP bytes differ with {threads} threads"
        );
    }
    let again = run(&cfg, 2, None);
    assert_eq!(again.optimized.q, r1.optimized.q);
    let other = run(&cfg, 2, Some(6));
    assert_ne!(other.optimizer.cost_history, r1.optimizer.cost_history);
    assert_ne!(other.optimized.q, r1.optimized.q);
    reference.clear();
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn long_schedules_finish_without_non_finite_values() {
    // N = 100001 grid points (1000 s at 10 ms); task references hold their last value past their end.
    let dir = common::temp_dir("long");
    let path = common::two_task_problem(&dir, r#"{"updates": 1, "rollouts": 2, "repetitions": 1}"#);
    let text = std::fs::read_to_string(&path)
        .unwrap()
        .replace(r#""duration": 4.0"#, r#""duration": 1000.0"#);
    std::fs::write(&path, text).unwrap();
    let cfg = PlanConfig::from_file(&path).unwrap();
    let r = run(&cfg, 2, None);
    assert_eq!(r.n_steps(), 100_001);
    assert!(r.optimized.q.iter().all(|v| v.is_finite()));
    assert!(
        r.optimized
            .x
            .iter()
            .all(|v| v.iter().all(|c| c.is_finite()))
    );
    assert!(r.optimized.tracking_error_max < cfg.ik.tracking_tolerance);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_demonstration_dimension_with_zero_variance_is_regularized() {
    // The wrist is held at exactly 0.4 rad in every reach demonstration.
    let dir = common::temp_dir("zerovar");
    let path = common::two_task_problem(&dir, r#"{"updates": 2, "rollouts": 3, "repetitions": 1}"#);
    for m in 0..4 {
        let p = dir.join(format!("demos/reach/demo_{m}.csv"));
        let text = std::fs::read_to_string(&p).unwrap();
        let out: String = text
            .lines()
            .enumerate()
            .map(|(i, l)| {
                let mut cells: Vec<String> = l.split(',').map(str::to_owned).collect();
                if i > 0 {
                    // A constant last joint for the GMM to see.
                    cells[8] = "0.4".into();
                }
                // Drop x, y, z: they were FK of the original wrist; the planner recomputes them.
                cells.drain(1..4);
                cells.join(",") + "\n"
            })
            .collect();
        std::fs::write(&p, out).unwrap();
    }
    let cfg = PlanConfig::from_file(&path).unwrap();
    let r = run(&cfg, 2, None);
    assert!(r.optimized.q.iter().all(|v| v.is_finite()));
    assert!(r.plain_ik.cost.is_finite() && r.optimized.cost.is_finite());
    // The reported cost is the cost of the returned Theta, recomputed from a fresh model.
    let prep = taskseq_core::plan::prepare(&cfg.check().unwrap()).unwrap();
    let mut ws = prep.objective.workspace();
    let again = prep.objective.evaluate(&r.optimizer.theta, &mut ws).cost;
    assert!(
        (again - r.optimized.cost).abs() <= 1e-9 * r.optimized.cost.abs(),
        "reported {} but Theta costs {again}",
        r.optimized.cost
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_near_singular_jjt_plans_without_non_finite_values() {
    // The planar problem with `forearm_roll` locked 1e-7 rad off 0: the tip can leave the x-z
    // plane, but only by ~1e-7 of its in-plane reach, so J J' is full rank with
    // det(J J') / tr(J J')^3 far below NEAR_SINGULAR_DET at every step.
    let dir = common::temp_dir("near_singular");
    let path = common::planar_problem(&dir, r#"{"updates": 2, "rollouts": 3, "repetitions": 1}"#);
    let text = std::fs::read_to_string(&path)
        .unwrap()
        .replace(r#""forearm_roll": 0.0"#, r#""forearm_roll": 1e-7"#);
    assert!(text.contains("1e-7"));
    std::fs::write(&path, text).unwrap();
    let cfg = PlanConfig::from_file(&path).unwrap();
    let r = run(&cfg, 2, None);
    let s = r.summary();
    assert!(
        s.near_singular_steps_ik > 0 && s.near_singular_steps > 0,
        "the scenario must be near-singular: {} / {}",
        s.near_singular_steps_ik,
        s.near_singular_steps
    );
    assert!(r.optimized.q.iter().all(|v| v.is_finite()), "NaN in q*");
    assert!(r.plain_ik.cost.is_finite() && r.optimized.cost.is_finite());
    assert!(r.optimized.tracking_error_max < cfg.ik.tracking_tolerance);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A writer that fails with "no space left on device" after `limit` bytes, like a full disk.
struct FullDisk {
    inner: Cursor<Vec<u8>>,
    limit: usize,
}

impl std::io::Write for FullDisk {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if self.inner.get_ref().len() + buf.len() > self.limit {
            return Err(std::io::Error::from_raw_os_error(28)); // ENOSPC
        }
        self.inner.write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl std::io::Seek for FullDisk {
    fn seek(&mut self, pos: std::io::SeekFrom) -> std::io::Result<u64> {
        self.inner.seek(pos)
    }
}

#[test]
fn a_full_disk_while_logging_is_an_error_not_a_panic() {
    let dir = common::temp_dir("fulldisk");
    let cfg = PlanConfig::from_file(&common::two_task_problem(
        &dir,
        r#"{"updates": 1, "rollouts": 2, "repetitions": 1}"#,
    ))
    .unwrap();
    let r = run(&cfg, 2, None);
    let full_size = mcap_bytes(&r).len();
    for limit in [0, 100, 5_000, full_size / 2, full_size - 1] {
        let e = write_mcap(
            &r,
            FullDisk {
                inner: Cursor::new(Vec::new()),
                limit,
            },
        )
        .err()
        .unwrap_or_else(|| panic!("limit {limit}: writing succeeded"));
        assert!(e.to_string().contains("writing MCAP"), "{e}");
    }
    assert!(
        write_mcap(
            &r,
            FullDisk {
                inner: Cursor::new(Vec::new()),
                limit: full_size
            }
        )
        .is_ok()
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_cancelled_plan_stops_with_the_cancelled_error() {
    let dir = common::temp_dir("cancel");
    let cfg = PlanConfig::from_file(&common::two_task_problem(
        &dir,
        r#"{"method": "pi2", "updates": 100000, "rollouts": 8, "repetitions": 3}"#,
    ))
    .unwrap();
    // Cancelled before it starts.
    let token = taskseq_core::cancel::CancelToken::new();
    token.cancel();
    let options = PlanOptions {
        threads: 2,
        cancel: token,
        ..Default::default()
    };
    assert!(matches!(
        plan(&cfg.check().unwrap(), &options, &|_| {}),
        Err(taskseq_core::Error::Cancelled)
    ));
    // Cancelled from another thread while 300000 updates are running.
    let token = taskseq_core::cancel::CancelToken::new();
    let options = PlanOptions {
        threads: 2,
        cancel: token.clone(),
        ..Default::default()
    };
    let updates = std::sync::atomic::AtomicUsize::new(0);
    let r = std::thread::scope(|s| {
        let h = s.spawn(|| {
            plan(&cfg.check().unwrap(), &options, &|_| {
                updates.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            })
        });
        while updates.load(std::sync::atomic::Ordering::Relaxed) < 5 {
            std::thread::yield_now();
        }
        token.cancel();
        h.join().unwrap()
    });
    assert!(matches!(r, Err(taskseq_core::Error::Cancelled)));
    assert!(updates.into_inner() < 300_000);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Files load in parallel (and while the URDF is read), but the error reported is the one a
/// sequential load meets first: the robot, then task by task and file by file, whatever the
/// stage each file fails in and whatever the thread count.
#[test]
fn the_first_failing_file_in_order_is_the_error_for_any_thread_count() {
    let dir = common::temp_dir("error-order");
    let schedule = common::two_task_problem(&dir, OPTIMIZER);
    let demo = |task: &str, m: usize| dir.join(format!("demos/{task}/demo_{m}.csv"));
    let text = std::fs::read_to_string(demo("reach", 1)).unwrap();
    // reach/demo_1: a joint column renamed (fails when matched to the chain's joints);
    // reach/demo_3 and wipe/demo_0: a cell that is no number (fails while parsing).
    std::fs::write(demo("reach", 1), text.replacen("yaw", "yaw_renamed", 1)).unwrap();
    let corrupt = |p: &std::path::Path| {
        let t = std::fs::read_to_string(p).unwrap();
        let mut lines: Vec<String> = t.lines().map(str::to_owned).collect();
        lines[3] = lines[3].replacen(',', ",oops", 1);
        std::fs::write(p, lines.join("\n") + "\n").unwrap();
    };
    corrupt(&demo("reach", 3));
    corrupt(&demo("wipe", 0));
    let cfg = PlanConfig::from_file(&schedule).unwrap();
    let message = |threads: usize| {
        let options = PlanOptions {
            threads,
            ..Default::default()
        };
        plan(&cfg.check().unwrap(), &options, &|_| {})
            .unwrap_err()
            .to_string()
    };
    for threads in [1, 2, 4] {
        let e = message(threads);
        assert!(
            e.contains("demo_1.csv") && e.contains("yaw_renamed"),
            "{threads} threads: {e}"
        );
    }
    // With reach/demo_1 mended, reach/demo_3's parse error comes before wipe/demo_0's.
    std::fs::write(demo("reach", 1), &text).unwrap();
    for threads in [1, 2, 4] {
        let e = message(threads);
        assert!(
            e.contains("reach/demo_3.csv") && e.contains("oops"),
            "{threads} threads: {e}"
        );
    }
    // A broken URDF comes before every file.
    std::fs::write(dir.join("arm5.urdf"), "<robot name='x'><link name='base'/>").unwrap();
    for threads in [1, 2, 4] {
        let e = message(threads);
        assert!(e.contains("arm5.urdf"), "{threads} threads: {e}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
