//! The executor on the shipped iCub reach-and-place plan (a task in object and target frames):
//! unperturbed it reproduces the plan, it follows an object that moves mid-reach, it joins
//! from a posture 0.3 rad off under encoder noise and a period of delay, every command holds
//! every limit at 1 kHz, and bad calls are refused without harm (docs/METHOD.md 11).

#![allow(clippy::needless_range_loop)]

use std::path::Path;
use std::sync::OnceLock;

use nalgebra::Vector3;
use taskseq_core::execute::{Executor, Stage};
use taskseq_core::plan::schedule::PlanConfig;
use taskseq_core::plan::{PlanOptions, PlanResult, Reframer, plan};

const RATE: f64 = 1000.0;

/// Counts the allocations and frees of the threads that ask it to (the control loop of the allocation
/// test), passing everything to the system allocator.
struct Counting;

static ALLOCATIONS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

thread_local! {
    static COUNT_HERE: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

unsafe impl std::alloc::GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: std::alloc::Layout) -> *mut u8 {
        if COUNT_HERE.with(|c| c.get()) {
            ALLOCATIONS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        }
        unsafe { std::alloc::System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: std::alloc::Layout) {
        if COUNT_HERE.with(|c| c.get()) {
            ALLOCATIONS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        }
        unsafe { std::alloc::System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: std::alloc::Layout, size: usize) -> *mut u8 {
        if COUNT_HERE.with(|c| c.get()) {
            ALLOCATIONS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        }
        unsafe { std::alloc::System.realloc(ptr, layout, size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;
const TASK: &str = "reach_and_place";

/// The shipped reach-and-place schedule as JSON, and its folder.
fn schedule() -> (std::path::PathBuf, serde_json::Value) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/icub");
    let text = std::fs::read_to_string(dir.join("reach_and_place.json")).unwrap();
    (dir, serde_json::from_str(&text).unwrap())
}

/// The plan, once per test binary: the shipped schedule with a Franka-like set of rate limits
/// and a short L-BFGS budget.
fn result() -> &'static PlanResult {
    static PLAN: OnceLock<PlanResult> = OnceLock::new();
    PLAN.get_or_init(|| {
        let (dir, mut json) = schedule();
        json["robot"]["velocity_limits"] = 2.0.into();
        json["robot"]["acceleration_limits"] = 10.0.into();
        json["robot"]["jerk_limits"] = 2000.0.into();
        json["optimizer"]["max_evaluations"] = 30.into();
        let cfg = PlanConfig::from_json(&json.to_string(), None, &dir).unwrap();
        plan(&cfg.check().unwrap(), &PlanOptions::default(), &|_| {}).unwrap()
    })
}

/// What a run executed: the commands at 1 kHz and the phase at each.
struct Run {
    q: Vec<Vec<f64>>,
    phase: Vec<f64>,
    stage: Vec<Stage>,
}

/// Runs `exec` to the end with a simulated arm: the measurement is the command `delay`
/// periods ago plus uniform noise of `noise` rad; `each(k, exec)` is called before step k.
fn run(
    exec: &mut Executor,
    q0: &[f64],
    delay: usize,
    noise: f64,
    mut each: impl FnMut(usize, &mut Executor),
) -> Run {
    use rand::{RngExt, SeedableRng};
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    exec.start(q0).unwrap();
    let mut out = Run {
        q: vec![q0.to_vec()],
        phase: vec![0.0],
        stage: vec![Stage::Approach],
    };
    for k in 0..200_000 {
        if exec.done() {
            return out;
        }
        each(k, exec);
        let past = &out.q[out.q.len().saturating_sub(1 + delay)];
        let measured: Vec<f64> = past
            .iter()
            .map(|v| v + noise * rng.random_range(-1.0..1.0))
            .collect();
        let stage = exec.stage();
        let c = exec.step(&measured).unwrap();
        out.q.push(c.q.to_vec());
        out.phase.push(exec.phase());
        out.stage.push(stage);
    }
    panic!("the executor did not finish");
}

/// Every limit at 1 kHz by the samples' backward differences (1e-9 relative, plus rounding).
fn assert_limits(q: &[Vec<f64>], exec: &Executor) {
    let l = exec.limits();
    let h = exec.period();
    let d = l.dof();
    let mut worst = [0.0f64; 4];
    for k in 0..q.len() {
        for j in 0..d {
            let p = |i: usize| q[k.saturating_sub(i)][j];
            worst[0] = worst[0].max((l.lower[j] - p(0)).max(p(0) - l.upper[j]));
            let v = |i: usize| (p(i) - p(i + 1)) / h;
            let a = |i: usize| (v(i) - v(i + 1)) / h;
            worst[1] = worst[1].max(v(0).abs() / l.velocity[j] - 1.0);
            worst[2] = worst[2].max(a(0).abs() / l.acceleration[j] - 1.0);
            worst[3] = worst[3].max(((a(0) - a(1)) / h).abs() / l.jerk[j] - 1.0);
        }
    }
    assert!(worst[0] <= 0.0, "position beyond a limit by {}", worst[0]);
    assert!(worst[1] <= 1e-9, "velocity beyond a limit by {}", worst[1]);
    assert!(
        worst[2] <= 1e-9,
        "acceleration beyond a limit by {}",
        worst[2]
    );
    assert!(worst[3] <= 1e-6, "jerk beyond a limit by {}", worst[3]);
}

/// The grid interval holding plan time `s` and the share of the way through it.
fn between(r: &PlanResult, s: f64) -> (usize, f64) {
    let dt = r.reference.t[1];
    let n = ((s / dt) as usize).min(r.n_steps() - 2);
    (n, s / dt - n as f64)
}

fn hand(exec: &Executor, q: &[f64]) -> Vector3<f64> {
    let mut ws = exec.chain().workspace();
    exec.chain().fk(q, &mut ws).unwrap();
    ws.position
}

#[test]
fn unperturbed_it_reproduces_the_plan() {
    let r = result();
    let mut exec = Executor::new(r, RATE).unwrap();
    let run = run(&mut exec, r.q_row(0), 0, 0.0, |_, _| {});
    assert_limits(&run.q, &exec);
    let d = r.dof();
    let (mut joint, mut cart) = (0.0f64, 0.0f64);
    for (k, q) in run.q.iter().enumerate() {
        if run.stage[k] != Stage::Track {
            continue;
        }
        // The plan at this phase: linear between its samples (the plan's own 10 ms path).
        let (n, w) = between(r, run.phase[k]);
        let plan: Vec<f64> = (0..d)
            .map(|j| (1.0 - w) * r.q_row(n)[j] + w * r.q_row(n + 1)[j])
            .collect();
        let e = q
            .iter()
            .zip(&plan)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        joint = joint.max(e);
        cart = cart.max((hand(&exec, q) - hand(&exec, &plan)).norm());
    }
    println!(
        "unperturbed: joints {joint:.2e} rad, hand {:.3} mm, steps {}, stats {:?}",
        cart * 1e3,
        run.q.len(),
        exec.stats()
    );
    assert!(joint <= 1e-3, "joints {joint} rad from the plan");
    assert!(cart <= 1e-3, "hand {cart} m from the plan's");
}

/// The grid index where the plan's reference passes closest to the object at plan time.
fn grasp_index(r: &PlanResult) -> usize {
    let object = Vector3::new(-0.265, 0.095, 0.05);
    (0..r.n_steps())
        .min_by(|&a, &b| {
            (r.reference.x[a] - object)
                .norm()
                .total_cmp(&(r.reference.x[b] - object).norm())
        })
        .unwrap()
}

#[test]
fn the_hand_follows_an_object_that_moves_halfway_through_the_reach() {
    moved_object(false);
}

#[test]
fn the_same_with_theta_re_planned_in_the_background() {
    moved_object(true);
}

/// The object moves 5 cm halfway through the reach (with `replan`, Theta is optimized again
/// over the rest of the plan as well): the hand reaches the new grasp within 1 cm, every limit
/// held.
fn moved_object(replan: bool) {
    let r = result();
    let n = grasp_index(r);
    let t_grasp = r.reference.t[n];
    let moved = [-0.265, 0.145, 0.05];
    // The reference for the moved object, computed apart.
    let mut reframer = Reframer::new(r).unwrap();
    let (k, f) = reframer.frame_index(TASK, "object").unwrap();
    let pose =
        taskseq_core::math::frame::FramePose::from_xyzw(moved, [0.0, 0.0, 0.0, 1.0]).unwrap();
    let expected = reframer.move_frame(k, f, pose).unwrap().x[n];
    assert!(
        (expected - r.reference.x[n]).norm() > 0.03,
        "the move changes the grasp"
    );

    let mut exec = Executor::new(r, RATE).unwrap();
    let mut sent = false;
    let mut latency = 0.0;
    let run = run(&mut exec, r.q_row(0), 0, 0.0, |_, e| {
        if !sent && e.stage() == Stage::Track && e.phase() >= 0.5 * t_grasp {
            let clock = std::time::Instant::now();
            e.set_frame(TASK, "object", moved, None, replan).unwrap();
            sent = true;
            // The simulation runs faster than real time: give the background thread the wall
            // time a 1 kHz loop would.
            while e.frame_change_computing() {
                std::thread::sleep(std::time::Duration::from_micros(200));
            }
            latency = clock.elapsed().as_secs_f64();
        }
    });
    println!(
        "the new reference was ready {:.1} ms after set_frame",
        latency * 1e3
    );
    assert!(exec.take_frame_error().is_none());
    // Waiting for the background thread as the test does, the re-planned reference replaces
    // the reblended one before the executor takes it: one swap either way.
    assert!(sent && exec.stats().swaps == 1, "{:?}", exec.stats());
    if replan {
        let (before, after) = exec.last_replan().expect("a re-planning finished");
        println!("re-planned: cost of the rest of the plan {before:.4} -> {after:.4}");
        assert!(after <= before && after.is_finite());
    } else {
        assert!(exec.last_replan().is_none());
    }
    assert_limits(&run.q, &exec);
    let k = run.phase.iter().position(|&s| s >= t_grasp).unwrap();
    let miss = (hand(&exec, &run.q[k]) - expected).norm();
    println!(
        "moved object (replan {replan}): grasp missed by {:.2} mm, stats {:?}",
        miss * 1e3,
        exec.stats()
    );
    assert!(miss <= 0.01, "the hand misses the moved grasp by {miss} m");
}

#[test]
fn it_joins_from_a_posture_far_off_under_noise_and_delay() {
    let r = result();
    let d = r.dof();
    let q0: Vec<f64> = (0..d)
        .map(|j| {
            let (lo, hi) = (r.limits.lower[j], r.limits.upper[j]);
            let off = if j % 2 == 0 { 0.3 } else { -0.3 };
            let q = r.q_row(0)[j] + off;
            if q > lo + 0.05 && q < hi - 0.05 {
                q
            } else {
                r.q_row(0)[j] - off
            }
        })
        .collect();
    assert!(q0.iter().zip(r.q_row(0)).all(|(a, b)| (a - b).abs() > 0.29));
    let mut exec = Executor::new(r, RATE).unwrap();
    let run = run(&mut exec, &q0, 1, 1e-4, |_, _| {});
    assert_limits(&run.q, &exec);
    let mut worst = 0.0f64;
    for (k, q) in run.q.iter().enumerate() {
        if run.stage[k] != Stage::Track {
            continue;
        }
        let (n, w) = between(r, run.phase[k]);
        let x_ref = r.reference.x[n] * (1.0 - w) + r.reference.x[n + 1] * w;
        worst = worst.max((hand(&exec, q) - x_ref).norm());
    }
    println!(
        "offset start: hand within {:.3} mm of the reference, stats {:?}",
        worst * 1e3,
        exec.stats()
    );
    assert!(
        worst <= 2e-3,
        "hand {worst} m from the reference after the approach"
    );
}

#[test]
fn bad_calls_are_refused_and_the_executor_stays_usable() {
    let r = result();
    let d = r.dof();
    for rate in [0.0, -5.0, f64::NAN, 1e9] {
        let e = Executor::new(r, rate).unwrap_err().to_string();
        assert!(e.contains("rate"), "{e}");
    }
    let mut exec = Executor::new(r, RATE).unwrap();
    let q0 = r.q_row(0).to_vec();
    assert!(exec.step(&q0).unwrap_err().to_string().contains("start"));
    assert!(
        exec.start(&q0[..d - 1])
            .unwrap_err()
            .to_string()
            .contains(&format!("expected {d}"))
    );
    exec.start(&q0).unwrap();
    for _ in 0..100 {
        exec.step(&q0).unwrap();
    }
    let before = (
        exec.command().q.to_vec(),
        exec.command().qd.to_vec(),
        exec.phase(),
    );
    let mut nan = q0.clone();
    nan[2] = f64::NAN;
    let e = exec.step(&nan).unwrap_err().to_string();
    assert!(
        e.contains(&r.chain.joint_names()[2]) && e.contains("NaN"),
        "{e}"
    );
    assert!(exec.step(&q0[..1]).is_err());
    let e = exec
        .set_frame(TASK, "cup", [0.0; 3], None, false)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("'cup'") && e.contains("object, target") || e.contains("base, object, target"),
        "{e}"
    );
    let e = exec
        .set_frame("pour", "object", [0.0; 3], None, false)
        .unwrap_err()
        .to_string();
    assert!(e.contains("'pour'"), "{e}");
    let e = exec
        .set_frame(TASK, "object", [0.0; 3], Some([0.0, 0.0, 0.0, 2.0]), false)
        .unwrap_err()
        .to_string();
    assert!(e.contains("object") && e.contains("norm"), "{e}");
    assert!(
        exec.set_frame(TASK, "object", [f64::INFINITY, 0.0, 0.0], None, false)
            .is_err()
    );
    assert!(exec.set_frame(TASK, "base", [0.0; 3], None, false).is_err());
    assert!(exec.set_speed(-1.0).is_err() && exec.set_speed(f64::NAN).is_err());
    assert!(exec.start(&q0).unwrap_err().to_string().contains("running"));
    assert!(!exec.frame_change_pending());
    // Nothing refused changed the executor.
    let after = (
        exec.command().q.to_vec(),
        exec.command().qd.to_vec(),
        exec.phase(),
    );
    assert_eq!(before, after);
    // Still usable: the run completes, and a step after the end is refused.
    let mut last = q0.clone();
    while !exec.done() {
        last = exec.step(&last).unwrap().q.to_vec();
    }
    let e = exec.step(&last).unwrap_err().to_string();
    assert!(e.contains("done"), "{e}");
    exec.start(&last).unwrap();
    exec.step(&last).unwrap();
}

#[test]
fn a_step_allocates_nothing_after_start_even_across_a_frame_change() {
    let r = result();
    let mut exec = Executor::new(r, RATE).unwrap();
    exec.start(r.q_row(0)).unwrap();
    let mut q = r.q_row(0).to_vec();
    let mut steps = 0;
    // Count this thread's allocations inside `step` only (set_frame may allocate).
    let counted = |f: &mut dyn FnMut()| {
        COUNT_HERE.with(|c| c.set(true));
        f();
        COUNT_HERE.with(|c| c.set(false));
    };
    let before = ALLOCATIONS.load(std::sync::atomic::Ordering::Relaxed);
    while !exec.done() {
        if steps == 3000 {
            exec.set_frame(TASK, "object", [-0.265, 0.145, 0.05], None, false)
                .unwrap();
            while exec.frame_change_computing() {
                std::thread::sleep(std::time::Duration::from_micros(200));
            }
        }
        counted(&mut || {
            let c = exec.step(&q).unwrap();
            q.copy_from_slice(c.q);
        });
        steps += 1;
    }
    let after = ALLOCATIONS.load(std::sync::atomic::Ordering::Relaxed);
    assert_eq!(exec.stats().swaps, 1);
    assert!(steps > 8000);
    assert_eq!(
        after - before,
        0,
        "{} allocations in {steps} steps",
        after - before
    );
}

#[test]
fn the_frame_blend_time_is_checked_in_the_schedule() {
    let (dir, mut json) = schedule();
    for bad in [0.0, -1.0, 11.0] {
        json["executor"] = serde_json::json!({ "frame_blend_time": bad });
        let e = PlanConfig::from_json(&json.to_string(), None, &dir)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("executor.frame_blend_time") && e.contains(&bad.to_string()),
            "{e}"
        );
    }
    json["executor"] = serde_json::json!({ "frame_blend_time": 0.5 });
    let cfg = PlanConfig::from_json(&json.to_string(), None, &dir).unwrap();
    assert_eq!(cfg.executor.frame_blend_time, 0.5);
}

/// Runs `exec` from the plan's first posture with measured = commanded, calling `each` before
/// every step; returns the commands.
fn run_plain(
    exec: &mut Executor,
    q0: &[f64],
    mut each: impl FnMut(&mut Executor),
) -> Vec<Vec<f64>> {
    exec.start(q0).unwrap();
    let mut q = vec![q0.to_vec()];
    while !exec.done() {
        each(exec);
        let c = exec.step(q.last().unwrap()).unwrap();
        q.push(c.q.to_vec());
        assert!(q.len() < 400_000, "the executor did not finish");
    }
    q
}

#[test]
fn at_100_hz_and_without_a_jerk_limit_every_limit_holds() {
    let r = result();
    let mut exec = Executor::new(r, 100.0).unwrap();
    let q = run_plain(&mut exec, r.q_row(0), |_| {});
    assert_limits(&q, &exec);
    let (dir, mut json) = schedule();
    json["robot"]["velocity_limits"] = 2.0.into();
    json["robot"]["acceleration_limits"] = 10.0.into();
    json["optimizer"]["max_evaluations"] = 10.into();
    let cfg = PlanConfig::from_json(&json.to_string(), None, &dir).unwrap();
    let free = plan(&cfg.check().unwrap(), &PlanOptions::default(), &|_| {}).unwrap();
    assert!(free.limits.jerk.iter().all(|j| j.is_infinite()));
    for rate in [1000.0, 250.0] {
        let mut exec = Executor::new(&free, rate).unwrap();
        let q = run_plain(&mut exec, free.q_row(0), |_| {});
        assert_limits(&q, &exec);
    }
}

#[test]
fn the_speed_changes_smoothly_and_zero_holds_the_phase() {
    let r = result();
    let mut exec = Executor::new(r, RATE).unwrap();
    exec.set_speed(0.5).unwrap();
    let (mut k, mut held, mut tracked) = (0usize, Vec::new(), None);
    let q = run_plain(&mut exec, r.q_row(0), |e| {
        k += 1;
        if tracked.is_none() && e.stage() == Stage::Track {
            tracked = Some((k, e.phase()));
        }
        if k == 2500 {
            // Half speed since the approach: the phase went half as fast as the clock.
            let (k0, s0) = tracked.unwrap();
            let rate = (e.phase() - s0) / ((k - k0) as f64 * 1e-3);
            assert!((rate - 0.5).abs() < 1e-9, "phase rate {rate}");
        }
        match k {
            3000 => e.set_speed(0.0).unwrap(),
            // 0.5 s of ramp down, then holding: the phase stands still.
            4000..=4500 => held.push(e.phase()),
            4501 => e.set_speed(1.0).unwrap(),
            _ => {}
        }
    });
    assert_limits(&q, &exec);
    assert!(
        held.len() == 501 && held.windows(2).all(|w| w[0] == w[1]),
        "the phase moved at speed 0"
    );
    assert!(exec.done());
}

#[test]
fn a_pose_plan_is_executed_with_its_orientation() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/icub");
    let mut json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("pour_and_wipe.json")).unwrap())
            .unwrap();
    // Limits the plan never meets, so that it is the plain null-space IK the executor
    // reproduces (the shipped blend turns the hand fast around t = 9 s).
    json["robot"]["velocity_limits"] = 10.0.into();
    json["robot"]["acceleration_limits"] = 400.0.into();
    json["robot"]["jerk_limits"] = 40000.0.into();
    json["optimizer"] = serde_json::json!({"method": "lbfgs", "max_evaluations": 10, "seed": 0});
    let cfg = PlanConfig::from_json(&json.to_string(), None, &dir).unwrap();
    let r = plan(&cfg.check().unwrap(), &PlanOptions::default(), &|_| {}).unwrap();
    assert!(r.reference.pose.is_some());
    assert_eq!(r.optimized.task_scaled_steps, 0);
    let mut exec = Executor::new(&r, RATE).unwrap();
    let mut phases = Vec::new();
    let mut stages = Vec::new();
    let q = run_plain(&mut exec, r.q_row(0), |e| {
        stages.push(e.stage());
        phases.push(e.phase());
    });
    assert_limits(&q, &exec);
    let chain = exec.chain();
    let mut ws = chain.workspace();
    let (mut angle, mut dist, mut to_ref) = (0.0f64, 0.0f64, 0.0f64);
    for k in 1..q.len() {
        if stages[k - 1] != Stage::Track || k >= phases.len() {
            continue;
        }
        let (n, w) = between(&r, phases[k]);
        let plan_q: Vec<f64> = (0..r.dof())
            .map(|j| (1.0 - w) * r.q_row(n)[j] + w * r.q_row(n + 1)[j])
            .collect();
        chain.fk(&plan_q, &mut ws).unwrap();
        let (p_plan, r_plan) = (
            ws.position,
            nalgebra::Rotation3::from_matrix_unchecked(ws.rotation),
        );
        chain.fk(&q[k], &mut ws).unwrap();
        let r_exec = nalgebra::Rotation3::from_matrix_unchecked(ws.rotation);
        angle = angle.max(r_plan.angle_to(&r_exec));
        let o = &r.reference.pose.as_ref().unwrap().orientation;
        let reference = o[n].slerp(&o[n + 1], w).to_rotation_matrix();
        to_ref = to_ref.max(reference.angle_to(&r_exec));
        dist = dist.max((ws.position - p_plan).norm());
    }
    let own = r.optimized.orientation_error_max.unwrap();
    println!("executed orientation within {to_ref:.4} rad of the reference");
    println!(
        "pose plan: hand within {:.3} mm and {:.4} rad of the plan (the plan within {:.3} mm and {own:.4} rad of its reference)",
        dist * 1e3,
        angle,
        r.optimized.tracking_error_max * 1e3,
    );
    // The executor lags its reference by about a millisecond of motion (the velocity tracker's
    // 3 ms poles and the 2 ms low-pass of its feed-forward): at the blend's fastest turn
    // (t = 9 s) that is 0.9 mm and 4.8 mrad, everywhere else far less.
    assert!(
        dist <= 1e-3 && angle <= 6e-3 && to_ref <= 6e-3,
        "{dist} m, {angle} rad"
    );
}

#[test]
fn a_replan_the_plan_cannot_have_is_refused_at_once() {
    // ik.damping > 0: no exact gradient, so no L-BFGS re-planning; the frame change alone works.
    let (dir, mut json) = schedule();
    json["robot"]["velocity_limits"] = 2.0.into();
    json["robot"]["acceleration_limits"] = 10.0.into();
    json["ik"] = serde_json::json!({"damping": 0.01});
    json["optimizer"] = serde_json::json!({"method": "cmaes", "max_evaluations": 8, "seed": 0});
    let cfg = PlanConfig::from_json(&json.to_string(), None, &dir).unwrap();
    let r = plan(&cfg.check().unwrap(), &PlanOptions::default(), &|_| {}).unwrap();
    let mut exec = Executor::new(&r, RATE).unwrap();
    exec.start(r.q_row(0)).unwrap();
    let e = exec
        .set_frame(TASK, "object", [-0.265, 0.145, 0.05], None, true)
        .unwrap_err()
        .to_string();
    assert!(e.contains("re-planned") && e.contains("ik.damping"), "{e}");
    assert!(!exec.frame_change_pending());
    exec.set_frame(TASK, "object", [-0.265, 0.145, 0.05], None, false)
        .unwrap();
}

#[test]
fn a_replan_of_the_unchanged_plan_continues_it_moving() {
    // Re-planning from a grid point of the plan itself, with its own Theta and one evaluation
    // (no descent step), must roll the plan on from there: moving, not from rest (the hard
    // limits' acceleration bound is relative to the step before).
    let r = result();
    let reframer = Reframer::new(r).unwrap();
    let (d, n0) = (r.dof(), 300);
    let q0 = r.q_row(n0).to_vec();
    let dq0: Vec<f64> = (0..d).map(|j| q0[j] - r.q_row(n0 - 1)[j]).collect();
    let speed = dq0.iter().fold(0.0f64, |m, v| m.max(v.abs())) / 0.01;
    assert!(
        speed > 0.1,
        "the plan moves at grid point {n0} ({speed} rad/s)"
    );
    let gap = |dq0: Vec<f64>| {
        let p = reframer
            .replan(n0, q0.clone(), dq0, &r.optimizer.theta, 1)
            .unwrap();
        assert_eq!(p.theta, r.optimizer.theta);
        (0..30)
            .flat_map(|k| (0..d).map(move |j| (k, j)))
            .map(|(k, j)| (p.q[k * d + j] - r.q_row(n0 + k)[j]).abs())
            .fold(0.0f64, f64::max)
    };
    let moving = gap(dq0);
    let at_rest = gap(vec![0.0; d]);
    println!(
        "re-planned from grid point {n0}: {moving:.2e} rad from the plan moving, {at_rest:.2e} from rest"
    );
    assert!(
        moving < 1e-5 && at_rest > 30.0 * moving,
        "{moving} vs {at_rest}"
    );
}
