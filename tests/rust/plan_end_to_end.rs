//! Algorithm 1 end to end on a small synthetic two-task problem (5-joint spatial arm).

mod common;

use taskseq_core::plan::schedule::PlanConfig;
use taskseq_core::plan::{PlanOptions, plan};

const OPTIMIZER: &str = r#"{"method": "pi2", "updates": 12, "rollouts": 5, "repetitions": 2, "noise_variance": 0.01, "weighting": "pi-bb", "seed": 3}"#;

#[test]
fn optimized_plan_beats_plain_ik_tracks_the_path_and_is_thread_count_independent() {
    let dir = common::temp_dir("plan");
    let schedule = common::two_task_problem(&dir, OPTIMIZER);
    let cfg = PlanConfig::from_file(&schedule).unwrap();
    let r1 = plan(
        &cfg.check().unwrap(),
        &PlanOptions {
            threads: 1,
            seed: None,
            ..Default::default()
        },
        &|_| {},
    )
    .unwrap();
    let r2 = plan(
        &cfg.check().unwrap(),
        &PlanOptions {
            threads: 2,
            seed: None,
            ..Default::default()
        },
        &|_| {},
    )
    .unwrap();

    assert!(
        r1.optimized.cost < r1.plain_ik.cost,
        "final {} >= initial {}",
        r1.optimized.cost,
        r1.plain_ik.cost
    );
    assert!(
        r1.optimized.tracking_error_max < cfg.ik.tracking_tolerance,
        "tracking {}",
        r1.optimized.tracking_error_max
    );
    assert_eq!(r1.optimizer.cost_history.len(), 2);
    assert!(
        r1.optimizer
            .cost_history
            .iter()
            .all(|h| h.len() == 13 && h[0] == r1.plain_ik.cost)
    );
    assert_eq!(r1.optimized.q.len(), r1.n_steps() * 5);
    assert!(r1.optimized.q.iter().all(|v| v.is_finite()));

    // Bit-identical for 1 and 2 threads.
    assert_eq!(r1.optimized.q, r2.optimized.q);
    assert_eq!(r1.optimizer.cost_history, r2.optimizer.cost_history);
    assert_eq!(r1.optimizer.theta, r2.optimizer.theta);
    assert_eq!((r1.optimizer.threads, r2.optimizer.threads), (1, 2));

    // The reported final cost is the best of the history, and re-planning the best Theta (and
    // plain IK, Theta = 0) on a fresh model reproduces the final (and initial) cost.
    let best_from_history =
        r1.optimizer.cost_history[r1.optimizer.best_repetition][r1.optimizer.best_update];
    assert_eq!(best_from_history, r1.optimized.cost);
    assert_theta_costs(
        &cfg,
        &r1.optimizer.theta,
        r1.optimized.cost,
        "the best Theta",
    );
    let plain = vec![0.0; r1.optimizer.theta.len()];
    assert_theta_costs(&cfg, &plain, r1.plain_ik.cost, "plain IK");

    // Another seed explores differently.
    let r3 = plan(
        &cfg.check().unwrap(),
        &PlanOptions {
            threads: 2,
            seed: Some(99),
            ..Default::default()
        },
        &|_| {},
    )
    .unwrap();
    assert_ne!(r3.optimizer.cost_history, r1.optimizer.cost_history);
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
    // Demonstrations must name exactly the active joints: rewrite them without the locked ones,
    // and without x, y, z, which belonged to the 5-joint arm (FK of the locked chain fills them).
    for entry in glob::glob(dir.join("demos/*/*.csv").to_str().unwrap()).unwrap() {
        let p = entry.unwrap();
        let t = std::fs::read_to_string(&p).unwrap();
        let out: String = t
            .lines()
            .map(|l| {
                let c: Vec<&str> = l.split(',').collect();
                [c[0], c[4], c[5], c[6]].join(",") + "\n"
            })
            .collect();
        std::fs::write(&p, out).unwrap();
    }
    std::fs::write(&schedule, text).unwrap();
    let cfg = PlanConfig::from_file(&schedule).unwrap();
    let r = plan(
        &cfg.check().unwrap(),
        &PlanOptions {
            threads: 2,
            seed: None,
            ..Default::default()
        },
        &|_| {},
    )
    .unwrap();
    assert_eq!(r.dof(), 3);
    for h in &r.optimizer.cost_history {
        for c in h {
            assert!(
                (c - r.plain_ik.cost).abs() <= 1e-9 * r.plain_ik.cost.abs().max(1.0),
                "{c} vs {}",
                r.plain_ik.cost
            );
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn every_method_honours_the_budget_and_is_thread_count_independent() {
    let dir = common::temp_dir("methods");
    let schedule = common::two_task_problem(&dir, OPTIMIZER);
    let base = std::fs::read_to_string(&schedule).unwrap();
    for (method, rollouts) in [("pi2", 5), ("pi2-cma", 5), ("cmaes", 6), ("lbfgs", 5)] {
        let text = base.replace(OPTIMIZER, &format!(r#"{{"method": "{method}", "updates": 50, "rollouts": {rollouts}, "repetitions": 2, "noise_variance": 0.001, "max_evaluations": 30, "seed": 2}}"#));
        std::fs::write(&schedule, text).unwrap();
        let cfg = PlanConfig::from_file(&schedule).unwrap();
        let a = plan(
            &cfg.check().unwrap(),
            &PlanOptions {
                threads: 1,
                seed: None,
                ..Default::default()
            },
            &|_| {},
        )
        .unwrap();
        let b = plan(
            &cfg.check().unwrap(),
            &PlanOptions {
                threads: 2,
                seed: None,
                ..Default::default()
            },
            &|_| {},
        )
        .unwrap();
        assert_eq!(a.optimized.q, b.optimized.q, "{method}");
        assert_eq!(
            a.optimizer.cost_history, b.optimizer.cost_history,
            "{method}"
        );
        let s = a.summary();
        assert_eq!(s.optimizer_method, method);
        for h in &s.cost_history_evaluations {
            assert!(*h.last().unwrap() <= 30, "{method}: {h:?}");
            assert!(
                *h.last().unwrap() + rollouts > 30,
                "{method} stopped early: {h:?}"
            );
        }
        assert_eq!(
            s.evaluations,
            s.cost_history_evaluations
                .iter()
                .map(|h| h.last().unwrap())
                .sum::<usize>()
        );
        assert!(
            a.optimized.cost < a.plain_ik.cost,
            "{method} did not improve on plain IK: {} vs {}",
            a.optimized.cost,
            a.plain_ik.cost
        );
        // The reported cost is the cost of the returned Theta, recomputed from a fresh model.
        assert_theta_costs(&cfg, &a.optimizer.theta, a.optimized.cost, method);
        assert!(
            (s.kl_final + s.limit_penalty_final - a.optimized.cost).abs()
                <= 1e-9 * a.optimized.cost.abs()
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// In `dir`'s arm5.urdf, puts a limit across the last quarter of the excursion of the joint the
/// plain IK of `free` moves most (the base yaw aside: the task fixes it), away from q_0; returns
/// its name.
fn tighten_the_joint_plain_ik_moves_most(
    dir: &std::path::Path,
    free: &taskseq_core::plan::PlanResult,
) -> String {
    // Find the joint plain IK moves most (the base yaw aside: the task fixes it) and put a limit
    // across the last quarter of its excursion, away from q_0.
    let d = free.dof();
    let (mut best, mut lo_hi) = (1, (0.0, 0.0));
    for j in 1..d {
        let col: Vec<f64> = free.plain_ik.q.chunks(d).map(|r| r[j]).collect();
        let (mn, mx) = col
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            });
        if mx - mn > lo_hi.1 - lo_hi.0 {
            best = j;
            lo_hi = (mn, mx);
        }
    }
    let name = free.chain.joint_names()[best].clone();
    let q0 = free.plain_ik.q[best];
    let (mn, mx) = lo_hi;
    let (lower, upper) = if q0 - mn < mx - q0 {
        (mn - 0.5, mn + 0.75 * (mx - mn))
    } else {
        (mx - 0.75 * (mx - mn), mx + 0.5)
    };
    let urdf = dir.join("arm5.urdf");
    let text = std::fs::read_to_string(&urdf).unwrap();
    let start = text.find(&format!(r#"<joint name="{name}""#)).unwrap();
    let l0 = start + text[start..].find("<limit").unwrap();
    let l1 = l0 + text[l0..].find("/>").unwrap() + 2;
    let text = format!(
        r#"{}<limit lower="{lower}" upper="{upper}" effort="10" velocity="10"/>{}"#,
        &text[..l0],
        &text[l1..]
    );
    std::fs::write(&urdf, text).unwrap();
    name
}

#[test]
fn limit_avoidance_keeps_the_plan_inside_a_tight_limit_that_plain_ik_crosses_and_hard_limits_hold_it()
 {
    let dir = common::temp_dir("limits");
    let schedule = common::two_task_problem(&dir, OPTIMIZER);
    let opt = r#"{"method": "cmaes", "updates": 40, "rollouts": 8, "repetitions": 1, "noise_variance": 0.01, "seed": 1}"#;
    let base = std::fs::read_to_string(&schedule)
        .unwrap()
        .replace(OPTIMIZER, opt);
    let run = |mode: &str| {
        std::fs::write(
            &schedule,
            base.replace(
                r#""ik": {"tracking_tolerance": 0.01}"#,
                &format!(r#""ik": {{"tracking_tolerance": 0.01, "joint_limits": "{mode}"}}"#),
            ),
        )
        .unwrap();
        plan(
            &PlanConfig::from_file(&schedule).unwrap().check().unwrap(),
            &PlanOptions {
                threads: 2,
                seed: None,
                ..Default::default()
            },
            &|_| {},
        )
        .unwrap()
    };
    let free = run("ignore");
    let name = tighten_the_joint_plain_ik_moves_most(&dir, &free);
    let ignore = run("ignore");
    let avoid = run("avoid");
    assert!(
        ignore.plain_ik.limits.count > 0,
        "plain IK should cross the tightened limit of {name}"
    );
    // A penalty cannot promise zero (the null space may lack the authority early in the motion),
    // but it must remove nearly every violation and shrink the worst one.
    assert!(
        avoid.optimized.limits.count * 10 <= ignore.optimized.limits.count
            && avoid.optimized.limits.worst_excess * 10.0 <= ignore.optimized.limits.worst_excess,
        "avoid: {} violations (worst {}) vs ignore: {} (worst {}) on {name}",
        avoid.optimized.limits.count,
        avoid.optimized.limits.worst_excess,
        ignore.optimized.limits.count,
        ignore.optimized.limits.worst_excess
    );
    assert!(
        avoid.optimized.limit_penalty < avoid.plain_ik.limit_penalty,
        "the limit term should fall"
    );
    // The box holds what the penalty cannot: no violation in either plan, the task kept.
    let hard = run("hard");
    for (t, which) in [(&hard.optimized, "q*"), (&hard.plain_ik, "plain IK")] {
        assert_eq!(t.limits.count, 0, "hard {which}: {:?}", t.limits);
        assert!(
            t.saturated_steps > 0 || which == "q*",
            "hard {which}: the box never acted"
        );
        assert!(
            t.tracking_error_max < 0.01,
            "hard {which}: {}",
            t.tracking_error_max
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// Re-plans `theta` on a model prepared afresh from `cfg` and asserts it costs `reported` to 1e-9
/// (relative); `what` names it in the message.
fn assert_theta_costs(cfg: &PlanConfig, theta: &[f64], reported: f64, what: &str) {
    let prep = taskseq_core::plan::prepare(&cfg.check().unwrap()).unwrap();
    let mut ws = prep.objective.workspace();
    let cost = prep.objective.evaluate(theta, &mut ws).cost;
    assert!(
        (cost - reported).abs() <= 1e-9 * reported.abs(),
        "{what}: reported {reported} but re-planned it costs {cost}"
    );
}

/// Every entry of the exact gradient `g` at `theta` against central differences (h = 1e-5), to
/// 1e-6 of max(max |g|, |fd|); the gradient must not vanish.
fn assert_central_differences(
    obj: &taskseq_core::rollout::objective::Objective,
    theta: &[f64],
    g: &[f64],
    label: &str,
) {
    let mut ws = obj.workspace();
    let gmax = g.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(gmax > 0.0);
    for i in 0..theta.len() {
        let h = 1e-5;
        let (mut tp, mut tm) = (theta.to_vec(), theta.to_vec());
        tp[i] += h;
        tm[i] -= h;
        let fd = (obj.evaluate(&tp, &mut ws).cost - obj.evaluate(&tm, &mut ws).cost) / (2.0 * h);
        assert!(
            (fd - g[i]).abs() <= 1e-6 * gmax.max(fd.abs()),
            "{label}: d/dtheta[{i}]: exact {} vs finite differences {fd} (max |g| {gmax})",
            g[i]
        );
    }
}

#[test]
fn the_exact_gradient_matches_central_finite_differences() {
    let dir = common::temp_dir("gradient");
    let schedule = common::two_task_problem(&dir, OPTIMIZER);
    let base = std::fs::read_to_string(&schedule).unwrap();
    for (mode, limits) in [
        ("closed_loop", "ignore"),
        ("closed_loop", "avoid"),
        ("open_loop", "ignore"),
    ] {
        std::fs::write(&schedule, base.replace(r#""ik": {"tracking_tolerance": 0.01}"#, &format!(r#""ik": {{"tracking_tolerance": 0.05, "mode": "{mode}", "joint_limits": "{limits}", "limit_margin": 0.45}}"#))).unwrap();
        let cfg = PlanConfig::from_file(&schedule).unwrap();
        let prep = taskseq_core::plan::prepare(&cfg.check().unwrap()).unwrap();
        let obj = &prep.objective;
        obj.gradient_supported().unwrap();
        let n = obj.n_params();
        let theta: Vec<f64> = (0..n).map(|i| 0.05 * ((i as f64) * 1.7).sin()).collect();
        let (c, g) = obj.evaluate_with_gradient(&theta);
        let mut ws = obj.workspace();
        let ev = obj.evaluate(&theta, &mut ws);
        let c_ref = ev.cost;
        assert_eq!(
            ev.penalty > 0.0,
            limits == "avoid",
            "{mode}/{limits}: the limit term should be active exactly when avoiding"
        );
        // The gradient's forward pass is the rollout's step and the cost's D_n: the same bits.
        assert_eq!(
            c.to_bits(),
            c_ref.to_bits(),
            "{mode}/{limits}: cost {c} vs {c_ref}"
        );
        assert_central_differences(obj, &theta, &g, &format!("{mode}/{limits}"));
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_exact_gradient_matches_finite_differences_on_the_icub_example() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../assets/icub/pick_and_clean.json");
    let mut cfg = PlanConfig::from_file(&path).unwrap();
    cfg.time.dt = 0.05;
    let prep = taskseq_core::plan::prepare(&cfg.check().unwrap()).unwrap();
    let obj = &prep.objective;
    let n = obj.n_params();
    let theta: Vec<f64> = (0..n).map(|i| 0.02 * ((i as f64) * 0.9).cos()).collect();
    let (_, g) = obj.evaluate_with_gradient(&theta);
    let gmax = g.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let mut ws = obj.workspace();
    for i in (0..n).step_by(7) {
        let h = 1e-5;
        let (mut tp, mut tm) = (theta.clone(), theta.clone());
        tp[i] += h;
        tm[i] -= h;
        let fd = (obj.evaluate(&tp, &mut ws).cost - obj.evaluate(&tm, &mut ws).cost) / (2.0 * h);
        assert!(
            (fd - g[i]).abs() <= 1e-6 * gmax,
            "d/dtheta[{i}]: exact {} vs finite differences {fd} (max |g| {gmax})",
            g[i]
        );
    }
}

#[test]
fn lbfgs_on_a_rollout_with_a_singular_jjt_falls_back_to_cmaes_and_auto_chooses_it_quietly() {
    // Review bug: the plain-IK rollout takes the IK's rank-dropping eigen path, the exact gradient
    // is undefined there, and L-BFGS used to fail with "every evaluation failed, including plain
    // IK; this is a bug".
    let dir = common::temp_dir("singular");
    let run = |method: &str| {
        let schedule = common::planar_problem(
            &dir,
            &format!(r#"{{"method": "{method}", "updates": 10, "rollouts": 6, "seed": 2}}"#),
        );
        let cfg = PlanConfig::from_file(&schedule).unwrap();
        plan(&cfg.check().unwrap(), &PlanOptions::default(), &|_| {}).unwrap()
    };
    let explicit = run("lbfgs");
    let s = explicit.summary();
    assert!(
        s.near_singular_steps_ik > 0,
        "the scenario must be singular"
    );
    assert_eq!(s.optimizer_requested, "lbfgs");
    assert_eq!(s.optimizer_method, "cmaes");
    assert!(
        s.warnings
            .iter()
            .any(|w| w.contains("near-singular J J'") && w.contains("CMA-ES ran instead")),
        "{:?}",
        s.warnings
    );
    assert!(
        explicit.optimized.cost < explicit.plain_ik.cost,
        "the fallback must improve on plain IK: {} vs {}",
        explicit.optimized.cost,
        explicit.plain_ik.cost
    );
    let auto = run("auto");
    let s = auto.summary();
    assert_eq!(s.optimizer_method, "cmaes");
    assert!(
        s.optimizer_reason.contains("near-singular"),
        "{}",
        s.optimizer_reason
    );
    assert!(s.warnings.is_empty(), "{:?}", s.warnings);
    assert_eq!(
        auto.optimized.q, explicit.optimized.q,
        "the same method on the same budget"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn multi_start_lbfgs_reports_every_start_and_is_thread_count_independent() {
    let dir = common::temp_dir("multistart");
    let schedule = common::two_task_problem(
        &dir,
        r#"{"method": "lbfgs", "repetitions": 4, "max_evaluations": 25, "seed": 3}"#,
    );
    let cfg = PlanConfig::from_file(&schedule).unwrap();
    let run = |threads| {
        plan(
            &cfg.check().unwrap(),
            &PlanOptions {
                threads,
                seed: None,
                ..Default::default()
            },
            &|_| {},
        )
        .unwrap()
    };
    let (a, b) = (run(1), run(2));
    assert_eq!(a.optimized.q, b.optimized.q);
    assert_eq!(a.optimizer.cost_history, b.optimizer.cost_history);
    let s = a.summary();
    assert_eq!(s.starts.len(), 4);
    assert_eq!(
        s.starts[0].initial_cost, a.plain_ik.cost,
        "start 0 is Theta = 0"
    );
    for st in &s.starts[1..] {
        assert_ne!(
            st.initial_cost, a.plain_ik.cost,
            "start {} is random",
            st.start
        );
    }
    assert_eq!(
        s.evaluations,
        s.starts.iter().map(|st| st.evaluations).sum::<usize>()
    );
    assert!(
        s.starts
            .iter()
            .all(|st| st.evaluations <= 25 && st.iterations > 0)
    );
    let best = &s.starts[s.best_repetition];
    assert_eq!(best.final_cost, a.optimized.cost);
    assert!(
        s.starts.iter().all(|st| st.final_cost >= a.optimized.cost),
        "the best start is returned"
    );
    assert!(a.optimized.cost < a.plain_ik.cost);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_exact_pose_gradient_matches_finite_differences_on_the_pour_and_wipe_example() {
    // Pose tasks (M = 6): the angular rows of J, dz_i/dq_k, and the closed-loop orientation
    // error's right Jacobian all enter the adjoint; the open-loop error does not depend on q.
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../assets/icub/pour_and_wipe.json");
    for mode in [
        taskseq_core::rollout::ik::IkMode::ClosedLoop,
        taskseq_core::rollout::ik::IkMode::OpenLoop,
    ] {
        let mut cfg = PlanConfig::from_file(&path).unwrap();
        cfg.time.dt = 0.05;
        cfg.ik.mode = mode;
        cfg.ik.tracking_tolerance = 0.05;
        cfg.ik.orientation_tolerance = 0.5;
        let prep = taskseq_core::plan::prepare(&cfg.check().unwrap()).unwrap();
        let obj = &prep.objective;
        assert_eq!(obj.problem().task_dim(), 6);
        obj.gradient_supported().unwrap();
        let n = obj.n_params();
        let theta: Vec<f64> = (0..n).map(|i| 0.02 * ((i as f64) * 0.9).cos()).collect();
        let (c, g) = obj.evaluate_with_gradient(&theta);
        let mut ws = obj.workspace();
        let ev = obj.evaluate(&theta, &mut ws);
        assert!(ev.cost.is_finite() && ev.rollout.orientation_error_max > 0.0);
        assert_eq!(
            c.to_bits(),
            ev.cost.to_bits(),
            "{mode:?}: cost {c} vs {}",
            ev.cost
        );
        assert_central_differences(obj, &theta, &g, &format!("{mode:?}"));
    }
}

#[test]
fn a_constant_orientation_leaves_the_position_part_of_a_pose_plan_as_a_position_plan() {
    // Every demonstration row of the iCub example gets the same quaternion: the pose model's
    // rotational block is then reg_covar * I with no cross terms, so the blended positions and
    // their covariances must be the position pipeline's.
    let icub = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/icub");
    let dir = common::temp_dir("constant_orientation");
    let mut cfg = PlanConfig::from_file(&icub.join("pick_and_clean.json")).unwrap();
    cfg.time.dt = 0.05;
    cfg.robot.allow_fk_mismatch = true;
    cfg.robot.urdf = icub.join("model.urdf");
    let position = taskseq_core::plan::prepare(&cfg.check().unwrap()).unwrap();
    for task in &mut cfg.tasks {
        let folder = dir.join(&task.name);
        std::fs::create_dir_all(&folder).unwrap();
        for m in 0..5 {
            let text =
                std::fs::read_to_string(icub.join(format!("demos/{}/demo_{m}.csv", task.name)))
                    .unwrap();
            let mut out = String::new();
            for (i, line) in text.lines().enumerate() {
                out.push_str(line);
                out.push_str(if i == 0 {
                    ",qx,qy,qz,qw\n"
                } else {
                    ",0.1,-0.2,0.3,0.9273618495495704\n"
                });
            }
            std::fs::write(folder.join(format!("demo_{m}.csv")), out).unwrap();
        }
        task.demos = vec![folder.join("*.csv").display().to_string()];
    }
    let pose = taskseq_core::plan::prepare(&cfg.check().unwrap()).unwrap();
    let (pose, position) = (&pose.reference, &position.reference);
    assert!(pose.pose.is_some() && position.pose.is_none());
    for n in 0..position.t.len() {
        let dx = (pose.x[n] - position.x[n]).abs().max();
        let dc = (pose.x_cov[n] - position.x_cov[n]).abs().max();
        assert!(dx < 1e-9, "x_ref at step {n} differs by {dx}");
        assert!(
            dc < 1e-9 * position.x_cov[n].abs().max(),
            "x_ref_cov at step {n} differs by {dc}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// `ik.joint_limits = "hard"`: steps whose joints end on their velocity, acceleration or
/// position bound (with and without the braking distance) keep the exact gradient, differentiated
/// with the pinned joints fixed (docs/METHOD.md 9.5), and its forward pass is the rollout's.
#[test]
fn the_exact_gradient_holds_through_saturated_steps() {
    use taskseq_core::plan::schedule::JointValues;
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../assets/icub/pick_and_clean.json");
    // (label, velocity, acceleration, amplitude of Theta)
    for (label, v, a, amp) in [
        ("velocity", 1.2, None, 0.02),
        ("acceleration", 3.0, Some(15.0), 0.02),
        ("position", 1e3, None, 1.0),
        ("position with braking", 1e3, Some(50.0), 1.0),
    ] {
        let mut cfg = PlanConfig::from_file(&path).unwrap();
        cfg.time.dt = 0.05;
        cfg.ik.joint_limits = taskseq_core::rollout::limits::JointLimits::Hard;
        cfg.ik.tracking_tolerance = 0.05;
        cfg.robot.velocity_limits = Some(JointValues::All(v));
        cfg.robot.acceleration_limits = a.map(JointValues::All);
        let prep = taskseq_core::plan::prepare(&cfg.check().unwrap()).unwrap();
        let obj = &prep.objective;
        let n = obj.n_params();
        let theta: Vec<f64> = (0..n).map(|i| amp * ((i as f64) * 0.9).cos()).collect();
        let mut ws = obj.workspace();
        let ev = obj.evaluate(&theta, &mut ws);
        assert!(
            ev.rollout.saturated_steps > 0 && ev.rollout.task_scaled_steps == 0,
            "{label}: {:?}",
            ev.rollout
        );
        let (c, g) = obj.evaluate_with_gradient(&theta);
        assert_eq!(
            c.to_bits(),
            ev.cost.to_bits(),
            "{label}: cost {c} vs {}",
            ev.cost
        );
        assert_central_differences(obj, &theta, &g, label);
    }
}

/// The shipped examples had no violation with `avoid`: there the default `hard` plan keeps every
/// limit (velocity and acceleration too) at a cost within 1.05x of the `avoid` one.
#[test]
fn hard_limits_cost_at_most_five_percent_more_than_avoid_on_the_shipped_examples() {
    use taskseq_core::rollout::limits::JointLimits;
    let icub = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/icub");
    for name in [
        "pick_and_clean.json",
        "pour_and_wipe.json",
        "reach_and_place.json",
    ] {
        let run = |limits| {
            let mut cfg = PlanConfig::from_file(&icub.join(name)).unwrap();
            cfg.time.dt = 0.05;
            cfg.optimizer.repetitions = 1;
            cfg.ik.joint_limits = limits;
            plan(&cfg.check().unwrap(), &PlanOptions::default(), &|_| {}).unwrap()
        };
        let (avoid, hard) = (run(JointLimits::Avoid), run(JointLimits::Hard));
        assert_eq!(
            avoid.optimized.limits.count, 0,
            "{name}: avoid crosses a limit"
        );
        for t in [&hard.optimized, &hard.plain_ik] {
            assert_eq!(t.limits.count, 0, "{name}");
            assert_eq!(
                t.velocity_limits.count, 0,
                "{name}: {:?}",
                t.velocity_limits
            );
            assert_eq!(t.acceleration_limits.count, 0, "{name}");
        }
        assert!(
            hard.optimized.cost <= 1.05 * avoid.optimized.cost,
            "{name}: hard {} vs avoid {}",
            hard.optimized.cost,
            avoid.optimized.cost
        );
    }
}
