//! Criterion benches of taskseq-core (`cargo bench -p taskseq-core`; BENCHMARKS.md reports them).
//!
//! Groups: `em` (5 demonstrations x 1000 samples, D = 4 and D = 11, H = 5), `gmr` (1000 query times),
//! `blend` (K = 2 over 1500 steps), `kinematics` (FK + 3 x d Jacobian, iCub 10 joints), `rollout`
//! (one cost evaluation, iCub, N = 1500, K = 2) and its scaling in N, d and K, `pi2_update` (L = 5 at
//! 1 and 2 threads, and in L), and `experiment` (the paper's 5 x 20 x 5 on 2 threads).

use std::hint::black_box;
use std::path::{Path, PathBuf};

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use nalgebra::{DMatrix, DVector};

use taskseq_core::demos::file::load_demonstration;
use taskseq_core::mixture::gmm::{Gmm, GmmConfig, InitMethod};
use taskseq_core::mixture::gmr::{DEFAULT_JITTER, Regressor};
use taskseq_core::optim::Weighting;
use taskseq_core::optim::{Pi2Settings, RolloutPool, pi2};
use taskseq_core::plan::schedule::PlanConfig;
use taskseq_core::plan::{PlanOptions, Prepared, plan, prepare};
use taskseq_core::robot::{Chain, ChainOptions};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn icub_schedule() -> PlanConfig {
    PlanConfig::from_file(&root().join("assets/icub/pick_and_clean_paper.json"))
        .expect("the shipped schedule loads")
}

fn icub_chain() -> Chain {
    Chain::from_urdf_file(
        root().join("assets/icub/model.urdf"),
        "root_link",
        "r_hand",
        &ChainOptions::default(),
    )
    .expect("iCub loads")
}

/// Rows [t, x, y, z] and [t, q] of the first 1000 samples of the 5 pick-and-place demonstrations.
fn em_data() -> (DMatrix<f64>, DMatrix<f64>) {
    let chain = icub_chain();
    let mut cart = Vec::new();
    let mut joint = Vec::new();
    for m in 0..5 {
        let d = load_demonstration(
            &root().join(format!("assets/icub/demos/pick_and_place/demo_{m}.csv")),
            chain.joint_names(),
        )
        .unwrap();
        for i in 0..1000 {
            cart.push([d.t[i], d.x[i][0], d.x[i][1], d.x[i][2]]);
            joint.push(
                std::iter::once(d.t[i])
                    .chain(d.q_row(i).iter().copied())
                    .collect::<Vec<_>>(),
            );
        }
    }
    (
        DMatrix::from_fn(cart.len(), 4, |i, j| cart[i][j]),
        DMatrix::from_fn(joint.len(), 11, |i, j| joint[i][j]),
    )
}

fn bench_em_gmr(c: &mut Criterion) {
    let (cart, joint) = em_data();
    let cfg = GmmConfig {
        n_components: 5,
        init: InitMethod::Time,
        ..Default::default()
    };
    let mut g = c.benchmark_group("em");
    g.sample_size(20);
    g.bench_function("fit_5000x4_h5", |b| {
        b.iter(|| Gmm::fit(black_box(&cart), &cfg).unwrap())
    });
    g.bench_function("fit_5000x11_h5", |b| {
        b.iter(|| Gmm::fit(black_box(&joint), &cfg).unwrap())
    });
    g.finish();
    let gmm = Gmm::fit(&joint, &cfg).unwrap();
    let ts = DMatrix::from_fn(1000, 1, |i, _| i as f64 * 0.015);
    let mut g = c.benchmark_group("gmr");
    g.bench_function("mean_cov_1000_d10_h5", |b| {
        b.iter(|| {
            Regressor::new(&gmm, &[0], DEFAULT_JITTER)
                .unwrap()
                .predict(black_box(&ts))
                .unwrap()
        })
    });
    // The flat API the Python package uses: no per-query matrices.
    let (mut mean, mut cov) = (vec![0.0; 1000 * 10], vec![0.0; 1000 * 100]);
    g.bench_function("predict_into_1000_d10_h5", |b| {
        b.iter(|| {
            Regressor::new(&gmm, &[0], DEFAULT_JITTER)
                .unwrap()
                .predict_into(black_box(ts.as_slice()), &mut mean, &mut cov)
                .unwrap()
        })
    });
    g.finish();
}

fn bench_blend(c: &mut Criterion) {
    let mk = |s: f64| {
        (0..1500)
            .map(|n| {
                (
                    DVector::from_vec(vec![s, n as f64 * 1e-3, 0.1]),
                    DMatrix::from_row_slice(
                        3,
                        3,
                        &[1e-4 * s, 1e-5, 0.0, 1e-5, 2e-4, 0.0, 0.0, 0.0, 3e-4],
                    ),
                )
            })
            .collect::<Vec<_>>()
    };
    let (a, b2) = (mk(1.0), mk(2.0));
    c.bench_function("blend/product_k2_1500", |b| {
        b.iter(|| {
            for n in 0..1500 {
                let w = (n as f64 / 1500.0).clamp(0.0, 1.0);
                black_box(
                    taskseq_core::blend::product::gaussian_product(
                        &[a[n].0.clone(), b2[n].0.clone()],
                        &[a[n].1.clone(), b2[n].1.clone()],
                        &[w, 1.0 - w],
                    )
                    .unwrap(),
                );
            }
        })
    });
}

fn bench_kinematics(c: &mut Criterion) {
    let chain = icub_chain();
    let mut ws = chain.workspace();
    let q = [0.1, -0.05, 0.2, -0.8, 0.4, 0.3, 1.0, 0.1, -0.2, 0.05];
    c.bench_function("kinematics/icub10_fk_jacobian", |b| {
        b.iter(|| chain.fk_jacobian_unchecked(black_box(&q), &mut ws))
    });
}

/// The iCub problem with the schedule modified by `edit`.
fn prepared(edit: impl FnOnce(&mut PlanConfig)) -> Prepared {
    let mut cfg = icub_schedule();
    edit(&mut cfg);
    prepare(&cfg.check().unwrap()).expect("the benchmark schedule prepares")
}

/// The iCub rollout under each `ik.joint_limits` (`rollout/icub_n1500_k2_*`).
fn bench_rollout_limits(c: &mut Criterion) {
    let theta: Vec<f64> = (0..prepared(|_| {}).objective.n_params())
        .map(|i| 0.05 * ((i as f64) * 0.7).sin())
        .collect();
    let mut g = c.benchmark_group("rollout");
    // The same rollout (the paper schedule, limits ignored) with the limit penalty alone, with
    // hard limits whose box is never active here (the URDF's velocity limits), and with velocity
    // limits of 0.3 rad/s that saturate some steps (the tolerance keeps them all).
    for (name, edit) in [
        ("icub_n1500_k2_avoid", 0),
        ("icub_n1500_k2_hard", 1),
        ("icub_n1500_k2_hard_saturated", 2),
    ] {
        let p = prepared(|c| {
            use taskseq_core::rollout::limits::JointLimits;
            c.ik.joint_limits = if edit == 0 {
                JointLimits::Avoid
            } else {
                JointLimits::Hard
            };
            if edit == 2 {
                c.robot.velocity_limits = Some(taskseq_core::plan::schedule::JointValues::All(0.3));
                c.ik.tracking_tolerance = 1.0;
            }
        });
        let mut ws = p.objective.workspace();
        let ev = p.objective.evaluate(&theta, &mut ws);
        eprintln!(
            "{name}: {} saturated steps, {} scaled (of {})",
            ev.rollout.saturated_steps,
            ev.rollout.task_scaled_steps,
            p.objective.problem().n_steps() - 1
        );
        g.bench_function(name, |b| {
            b.iter(|| p.objective.evaluate(black_box(&theta), &mut ws))
        });
    }
    g.finish();
}

fn bench_rollout(c: &mut Criterion) {
    let p = prepared(|_| {});
    let theta: Vec<f64> = (0..p.objective.n_params())
        .map(|i| 0.05 * ((i as f64) * 0.7).sin())
        .collect();
    let mut ws = p.objective.workspace();
    let mut g = c.benchmark_group("rollout");
    g.bench_function("icub_n1500_k2", |b| {
        b.iter(|| p.objective.evaluate(black_box(&theta), &mut ws))
    });
    for n in [500usize, 1000, 2000, 4000] {
        let p = prepared(|c| c.time.dt = 15.0 / (n - 1) as f64);
        let mut ws = p.objective.workspace();
        g.bench_with_input(BenchmarkId::new("icub_k2_n", n), &n, |b, _| {
            b.iter(|| p.objective.evaluate(black_box(&theta), &mut ws))
        });
    }
    for k in [1usize, 2, 3] {
        let p = prepared(|c| {
            if k == 1 {
                c.tasks.truncate(1);
                c.activation.keyframes.clear();
                c.activation
                    .keyframes
                    .insert("pick_and_place".into(), vec![[0.0, 1.0]]);
            }
            if k == 3 {
                let mut extra = c.tasks[1].clone();
                extra.name = "cleaning_again".into();
                extra.start = 9.0;
                c.tasks.push(extra);
                c.activation.keyframes.insert(
                    "cleaning_again".into(),
                    vec![
                        [0.0, 0.0],
                        [9.0, 0.0],
                        [10.0, 0.5],
                        [13.0, 0.5],
                        [14.0, 0.0],
                    ],
                );
            }
        });
        let mut ws = p.objective.workspace();
        g.bench_with_input(BenchmarkId::new("icub_n1500_k", k), &k, |b, _| {
            b.iter(|| p.objective.evaluate(black_box(&theta), &mut ws))
        });
    }
    // d = 7: the arm alone from the chest (torso locked at 0), demonstrations re-expressed by FK.
    let dir = arm_demos();
    let p7 = prepared(|c| {
        c.robot.urdf = root().join("assets/icub/model.urdf");
        c.robot.base = "chest".into();
        c.tasks[0].demos = vec![dir.join("pick_and_place/*.csv").display().to_string()];
        c.tasks[1].demos = vec![dir.join("cleaning/*.csv").display().to_string()];
    });
    let theta7: Vec<f64> = (0..p7.objective.n_params())
        .map(|i| 0.05 * ((i as f64) * 0.7).sin())
        .collect();
    let mut ws7 = p7.objective.workspace();
    g.bench_function("icub_n1500_k2_d7", |b| {
        b.iter(|| p7.objective.evaluate(black_box(&theta7), &mut ws7))
    });
    g.finish();
    let _ = std::fs::remove_dir_all(&dir);
}

/// The shipped iCub demonstrations re-expressed for the arm alone (chest -> r_hand, d = 7) by FK,
/// in a temporary folder; returns it.
fn arm_demos() -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("taskseq-bench-d7-{}", std::process::id()));
    let arm = Chain::from_urdf_file(
        root().join("assets/icub/model.urdf"),
        "chest",
        "r_hand",
        &ChainOptions::default(),
    )
    .unwrap();
    let full = icub_chain();
    let mut kin = arm.workspace();
    for task in ["pick_and_place", "cleaning"] {
        std::fs::create_dir_all(dir.join(task)).unwrap();
        for m in 0..5 {
            let d = load_demonstration(
                &root().join(format!("assets/icub/demos/{task}/demo_{m}.csv")),
                full.joint_names(),
            )
            .unwrap();
            let mut text = format!("t,x,y,z,{}\n", arm.joint_names().join(","));
            for i in 0..d.len() {
                let q = &d.q_row(i)[3..];
                arm.fk(q, &mut kin).unwrap();
                let row: Vec<String> = [d.t[i], kin.position[0], kin.position[1], kin.position[2]]
                    .iter()
                    .chain(q)
                    .map(|v| v.to_string())
                    .collect();
                text.push_str(&row.join(","));
                text.push('\n');
            }
            std::fs::write(dir.join(format!("{task}/demo_{m}.csv")), text).unwrap();
        }
    }
    dir
}

/// Pose tasks (M = 6) against the same demonstrations planned as position tasks (M = 3): the
/// shipped pour-and-wipe example, N = 1401, d = 10; one rollout and one rollout with the exact gradient.
fn bench_pose(c: &mut Criterion) {
    let schedule = root().join("assets/icub/pour_and_wipe.json");
    let pose = PlanConfig::from_file(&schedule).expect("the pose schedule loads");
    let mut position = pose.clone();
    for t in &mut position.tasks {
        t.space = Some(taskseq_core::plan::schedule::Space::Position);
    }
    let mut g = c.benchmark_group("pose_vs_position");
    g.sample_size(20);
    for (name, cfg) in [("position", &position), ("pose", &pose)] {
        let p = prepare(&cfg.check().unwrap()).expect("the benchmark schedule prepares");
        let theta: Vec<f64> = (0..p.objective.n_params())
            .map(|i| 0.02 * ((i as f64) * 0.7).sin())
            .collect();
        let mut ws = p.objective.workspace();
        g.bench_function(format!("rollout_{name}"), |b| {
            b.iter(|| p.objective.evaluate(black_box(&theta), &mut ws))
        });
        g.bench_function(format!("gradient_{name}"), |b| {
            b.iter(|| p.objective.evaluate_with_gradient(black_box(&theta)))
        });
    }
    g.finish();
}

fn settings(rollouts: usize) -> Pi2Settings {
    Pi2Settings {
        updates: 1,
        rollouts,
        repetitions: 1,
        temperature: 0.3,
        noise_variance: 1e-2,
        weighting: Weighting::Paper,
        covariance_decay: 1.0,
        seed: 0,
        patience: None,
        max_evaluations: None,
    }
}

fn bench_pi2(c: &mut Criterion) {
    let p = prepared(|_| {});
    let obj = &p.objective;
    let pool_of = |threads: usize| {
        RolloutPool::new(
            threads,
            || obj.workspace(),
            |t: &[f64], ws: &mut taskseq_core::rollout::objective::RolloutWorkspace| {
                obj.evaluate(t, ws).cost
            },
        )
        .unwrap()
    };
    let mut g = c.benchmark_group("pi2_update");
    g.sample_size(20);
    for threads in [1usize, 2] {
        let pool = pool_of(threads);
        g.bench_with_input(BenchmarkId::new("l5_threads", threads), &threads, |b, _| {
            b.iter(|| pi2(obj.n_params(), &settings(5), &pool, &|_| {}))
        });
    }
    // Throughput of the pool alone: 8 rollouts per batch.
    let thetas: Vec<Vec<f64>> = (0..8)
        .map(|l| {
            (0..obj.n_params())
                .map(|i| 0.01 * ((i * (l + 1)) as f64).sin())
                .collect()
        })
        .collect();
    for threads in [1usize, 2] {
        let pool = pool_of(threads);
        g.bench_with_input(
            BenchmarkId::new("pool_batch8_threads", threads),
            &threads,
            |b, _| {
                b.iter(|| taskseq_core::optim::BatchEvaluator::evaluate(&pool, black_box(&thetas)))
            },
        );
    }
    let pool = pool_of(2);
    for l in [2usize, 5, 10, 20] {
        g.bench_with_input(BenchmarkId::new("threads2_l", l), &l, |b, &l| {
            b.iter(|| pi2(obj.n_params(), &settings(l), &pool, &|_| {}))
        });
    }
    g.finish();
}

fn bench_experiment(c: &mut Criterion) {
    let cfg = icub_schedule();
    let mut g = c.benchmark_group("experiment");
    g.sample_size(10);
    g.bench_function("icub_paper_5x20x5_threads2", |b| {
        b.iter(|| {
            plan(
                &cfg.check().unwrap(),
                &PlanOptions {
                    threads: 2,
                    seed: None,
                    ..Default::default()
                },
                &|_| {},
            )
            .unwrap()
        })
    });
    g.finish();
}

/// Writing plan.mcap in both formats for the shipped example (the plan is computed once).
fn bench_log(c: &mut Criterion) {
    let cfg = icub_schedule();
    let result = plan(
        &cfg.check().unwrap(),
        &PlanOptions {
            threads: 2,
            seed: None,
            ..Default::default()
        },
        &|_| {},
    )
    .unwrap();
    let mut g = c.benchmark_group("log");
    g.sample_size(10);
    for format in [
        taskseq_core::log::LogFormat::FoxgloveJson,
        taskseq_core::log::LogFormat::Ros2,
    ] {
        let bytes =
            taskseq_core::log::write_log(&result, std::io::Cursor::new(Vec::new()), format, 0.0)
                .unwrap()
                .into_inner();
        eprintln!("log/{}: {} bytes", format.name(), bytes.len());
        g.bench_function(format.name(), |b| {
            b.iter(|| {
                taskseq_core::log::write_log(&result, std::io::Cursor::new(Vec::new()), format, 0.0)
                    .unwrap()
            })
        });
    }
    g.finish();
}

/// The IK step under a box (`rollout::saturate`, docs/METHOD.md 9) on the iCub's position task:
/// a box that does not cut the step, one that saturates three joints, and one that scales the task.
fn bench_saturate(c: &mut Criterion) {
    let chain = icub_chain();
    let mut ws = chain.workspace();
    let q = [0.1, -0.05, 0.2, -0.8, 0.4, 0.3, 1.0, 0.1, -0.2, 0.05];
    chain.fk_jacobian_unchecked(&q, &mut ws);
    let d = chain.dof();
    let e: Vec<f64> = (0..3)
        .flat_map(|k| (0..d).map(move |i| (k, i)))
        .map(|(k, i)| ws.jacobian[(k, i)])
        .collect();
    let step: Vec<f64> = (0..d).map(|i| 0.01 * ((i as f64) * 0.7).sin()).collect();
    let y: Vec<f64> = (0..3)
        .map(|k| (0..d).map(|i| e[k * d + i] * step[i]).sum())
        .collect();
    let wide = vec![1.0; d];
    let mut cut = vec![1.0; d];
    for i in [1, 3, 6] {
        cut[i] = 0.5 * step[i].abs();
    }
    let tight: Vec<f64> = step.iter().map(|v| 0.3 * v.abs() + 1e-5).collect();
    let mut solver = taskseq_core::rollout::saturate::BoxSolver::new(d, 3);
    let mut dq = vec![0.0; d];
    let mut g = c.benchmark_group("saturate");
    for (name, hi) in [
        ("inactive", &wide),
        ("three_saturated", &cut),
        ("scaled", &tight),
    ] {
        let lo: Vec<f64> = hi.iter().map(|v| -v).collect();
        // Cold: every solve from scratch; warm: the previous solve's active set tried first (a
        // rollout's consecutive steps), here the same problem again.
        g.bench_function(format!("icub10_position_{name}"), |b| {
            b.iter(|| {
                solver.forget();
                solver.solve(&e, &y, black_box(&step), &lo, hi, &mut dq)
            })
        });
        if name == "three_saturated" {
            g.bench_function(format!("icub10_position_{name}_warm"), |b| {
                b.iter(|| solver.solve(&e, &y, black_box(&step), &lo, hi, &mut dq))
            });
        }
    }
    g.finish();
}

/// `resample`: a 15 s, 7-joint plan at 100 Hz to 1 kHz at the Panda's limits, approach (0.3 rad
/// away) and stop included, at full speed (stretches where the path needs them), at 0.25 and
/// the fastest retime (`Speed::Max`).
fn bench_resample(c: &mut Criterion) {
    use taskseq_core::motion::{MotionLimits, Resample, Speed, resample};
    let names = ["j1", "j2", "j3", "j4", "j5", "j6", "j7"];
    let mut limits = MotionLimits::uniform(&names, (-2.8, 2.8), 2.175, 15.0, 7500.0);
    limits.acceleration = vec![15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0];
    limits.jerk = vec![7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0];
    let t: Vec<f64> = (0..=1500).map(|n| n as f64 * 0.01).collect();
    let q: Vec<f64> = t
        .iter()
        .flat_map(|&t| {
            (0..7).map(move |j| 0.6 * (t * (0.4 + 0.15 * j as f64)).sin() * (1.0 - (-t).exp()))
        })
        .collect();
    let mut g = c.benchmark_group("resample");
    for (name, speed) in [
        ("speed1", Speed::Factor(1.0)),
        ("speed0.25", Speed::Factor(0.25)),
        ("max", Speed::Max),
    ] {
        let spec = Resample {
            rate: 1000.0,
            speed,
            start: Some(vec![0.3; 7]),
        };
        g.bench_function(format!("panda7_15s_1khz_{name}"), |b| {
            b.iter(|| resample(&t, &q, &limits, black_box(&spec)).expect("within the limits"))
        });
    }
    g.finish();
}

/// `execute`: one control period of the executor at 1 kHz on the shipped iCub reach-and-place
/// plan (10 joints, a task in object and target frames), measured = commanded; the executor
/// restarts at the plan's end (an approach and a settle every 8.4 s of steps).
fn bench_execute(c: &mut Criterion) {
    use taskseq_core::execute::Executor;
    let path = root().join("assets/icub/reach_and_place.json");
    let mut json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    json["robot"]["velocity_limits"] = 2.0.into();
    json["robot"]["acceleration_limits"] = 10.0.into();
    json["robot"]["jerk_limits"] = 2000.0.into();
    json["optimizer"]["max_evaluations"] = 30.into();
    let cfg = PlanConfig::from_json(&json.to_string(), None, &root().join("assets/icub")).unwrap();
    let result = plan(&cfg.check().unwrap(), &PlanOptions::default(), &|_| {}).unwrap();
    let mut exec = Executor::new(&result, 1000.0).unwrap();
    let mut q = result.q_row(0).to_vec();
    exec.start(&q).unwrap();
    let mut g = c.benchmark_group("execute");
    g.bench_function("step_icub10_1khz", |b| {
        b.iter(|| {
            if exec.done() {
                exec.start(&q).unwrap();
            }
            let c = exec.step(black_box(&q)).unwrap();
            q.copy_from_slice(c.q);
        })
    });
    g.finish();
}

criterion_group!(
    benches,
    bench_execute,
    bench_resample,
    bench_log,
    bench_em_gmr,
    bench_blend,
    bench_kinematics,
    bench_saturate,
    bench_rollout,
    bench_rollout_limits,
    bench_pose,
    bench_pi2,
    bench_experiment
);
criterion_main!(benches);
