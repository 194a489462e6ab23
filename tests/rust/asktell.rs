//! Ask/tell on the shipped iCub reach-and-place schedule (docs/METHOD.md 11.7): told the
//! in-process costs it is `plan()` bit for bit, a state saved mid-run and loaded goes on to the
//! same result, the cost of a measured trajectory equal to the plan's is the plan's cost, and
//! bad calls are refused without harm.

use std::path::Path;

use taskseq_core::plan::schedule::{CheckedPlan, OptimizerMethod, PlanConfig};
use taskseq_core::plan::{AskTell, AskTellState, PlanOptions, PlanResult, plan};

/// The shipped reach-and-place schedule with a short budget of `method`.
fn schedule(method: &str) -> CheckedPlan {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/icub");
    let text = std::fs::read_to_string(dir.join("reach_and_place.json")).unwrap();
    let mut json: serde_json::Value = serde_json::from_str(&text).unwrap();
    json["optimizer"]["method"] = method.into();
    json["optimizer"]["updates"] = 5.into();
    json["optimizer"]["rollouts"] = 6.into();
    json["optimizer"]["repetitions"] = 2.into();
    json["optimizer"]["seed"] = 4.into();
    let source = dir.join("reach_and_place.json");
    PlanConfig::from_json(&json.to_string(), Some(&source), &dir)
        .unwrap()
        .check()
        .unwrap()
}

/// Tells `a` the in-process cost of each Theta asked, `cost(trajectory(theta))`, until it
/// finishes or `batches` were told.
fn drive(a: &mut AskTell, batches: usize) {
    while a.batches_told() < batches {
        let Some(batch) = a.ask() else { return };
        let costs: Vec<f64> = batch
            .iter()
            .map(|theta| {
                let (t, q) = a.trajectory(theta).unwrap();
                a.cost(&t, &q).unwrap()
            })
            .collect();
        a.tell(&costs).unwrap();
    }
}

/// The result as bytes, without what depends on the run (wall times, thread count).
fn bytes(r: &PlanResult) -> String {
    let mut r = r.clone();
    r.timings = Default::default();
    r.optimizer.threads = 0;
    serde_json::to_string(&r).unwrap()
}

#[test]
fn asktell_is_plan_bit_for_bit() {
    for method in ["cmaes", "pi2", "pi2-cma"] {
        let cfg = schedule(method);
        let options = PlanOptions {
            threads: 2,
            ..PlanOptions::default()
        };
        let planned = plan(&cfg, &options, &|_| {}).unwrap();
        let mut a = AskTell::new(&cfg, None, None).unwrap();
        assert_eq!(a.method().name(), method);
        drive(&mut a, usize::MAX);
        assert!(a.done() && a.ask().is_none());
        let told = a.result().unwrap();
        assert_eq!(bytes(&told), bytes(&planned), "{method}");
        assert_eq!(told.optimizer.threads, 1);
        let (theta, cost) = a.best().unwrap();
        assert_eq!(theta, &planned.optimizer.theta[..]);
        assert_eq!(cost, planned.optimized.cost);
        println!(
            "{method}: {} batches, cost {} -> {}",
            a.batches_told(),
            planned.plain_ik.cost,
            planned.optimized.cost
        );
    }
}

#[test]
fn a_state_saved_after_update_3_goes_on_to_the_same_result() {
    let cfg = schedule("cmaes");
    let mut whole = AskTell::new(&cfg, None, Some(9)).unwrap();
    drive(&mut whole, usize::MAX);
    let mut first = AskTell::new(&cfg, None, Some(9)).unwrap();
    // Theta_0's batch, then generations 0, 1, 2: the distribution after its third update.
    drive(&mut first, 4);
    assert_eq!(first.progress().map(|p| p.update), Some(2));
    let text = first.state().to_json();
    drop(first);
    let state = AskTellState::from_json(&text, "state.json").unwrap();
    assert_eq!(state.told.len(), 4);
    let mut again = AskTell::load(&state).unwrap();
    assert_eq!(again.batches_told(), 4);
    assert_eq!(again.seed(), 9);
    drive(&mut again, usize::MAX);
    assert_eq!(
        bytes(&again.result().unwrap()),
        bytes(&whole.result().unwrap())
    );
    // A saved state whose plan changed since is refused, naming it.
    let mut changed = state.clone();
    changed.fingerprint[0] = (f64::from_bits(changed.fingerprint[0]) * 1.001).to_bits();
    let e = AskTell::load(&changed).unwrap_err().to_string();
    assert!(e.contains("changed since the state was saved"), "{e}");
    // A build whose optimizer asks other Thetas after the saved costs is refused.
    let mut other = state.clone();
    other.asked ^= 2;
    let e = AskTell::load(&other).unwrap_err().to_string();
    assert!(e.contains("asks other Thetas"), "{e}");
    // A fingerprint off by rounding (another CPU's vector unit) is the same plan.
    let mut rounded = state.clone();
    rounded.fingerprint[1] += 1;
    assert_eq!(AskTell::load(&rounded).unwrap().batches_told(), 4);
    let e = AskTellState::from_json("{\"format\": 1}", "dir/state.json")
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("dir/state.json: not a taskseq ask/tell state"),
        "{e}"
    );
}

#[test]
fn a_measured_trajectory_equal_to_the_plans_has_the_plans_cost() {
    let cfg = schedule("cmaes");
    let planned = plan(&cfg, &PlanOptions::default(), &|_| {}).unwrap();
    let a = AskTell::new(&cfg, None, None).unwrap();
    let t = planned.reference.t.clone();
    let q = &planned.optimized.q;
    let cost = a.cost(&t, q).unwrap();
    assert_eq!(cost, planned.optimized.cost);
    assert_eq!(
        a.cost(&t, &planned.plain_ik.q).unwrap(),
        planned.plain_ik.cost
    );
    // Logged at 1 kHz (the plan's samples joined linearly, as a robot's log between them).
    let d = planned.dof();
    let (mut t1, mut q1) = (Vec::new(), Vec::new());
    for k in 0..=((t[t.len() - 1] - t[0]) * 1000.0).round() as usize {
        let tau = t[0] + k as f64 * 1e-3;
        let n = ((tau - t[0]) / 0.01).floor().min((t.len() - 2) as f64) as usize;
        let w = (tau - t[n]) / (t[n + 1] - t[n]);
        t1.push(tau);
        q1.extend((0..d).map(|j| q[n * d + j] + w * (q[(n + 1) * d + j] - q[n * d + j])));
    }
    let cost_1khz = a.cost(&t1, &q1).unwrap();
    println!(
        "plan cost {}, at 1 kHz {cost_1khz} (relative {:.1e})",
        planned.optimized.cost,
        (cost_1khz / planned.optimized.cost - 1.0).abs()
    );
    assert!((cost_1khz / planned.optimized.cost - 1.0).abs() < 1e-9);
    // What the robot is sent at 1 kHz (the spline through the plan's postures) scores the same.
    let theta = &planned.optimizer.theta;
    let (t2, q2) = a.trajectory_at(theta, 1000.0).unwrap();
    assert_eq!(t2.len(), 8001);
    assert_eq!((t2[0], t2[8000]), (t[0], t[t.len() - 1]));
    let cost_sent = a.cost(&t2, &q2).unwrap();
    println!("sent at 1 kHz: {cost_sent}");
    assert!((cost_sent / planned.optimized.cost - 1.0).abs() < 1e-9);
    let e = a.trajectory_at(theta, 0.5).unwrap_err().to_string();
    assert!(e.contains("rate: must be in [1, 20000] Hz, got 0.5"), "{e}");
    // A posture far from the reference leaves the tracking tolerance: +inf, as a failed rollout.
    let mut off = q.clone();
    off[100 * d] += 0.5;
    assert_eq!(a.cost(&t, &off).unwrap(), f64::INFINITY);
}

#[test]
fn bad_calls_are_refused_and_leave_it_usable() {
    let cfg = schedule("cmaes");
    let e = AskTell::new(&cfg, Some(OptimizerMethod::Lbfgs), None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("\"lbfgs\" needs the cost's gradient"), "{e}");
    let mut a = AskTell::new(&cfg, Some(OptimizerMethod::Auto), None).unwrap();
    assert_eq!(a.method(), OptimizerMethod::Cmaes);
    let e = a.result().unwrap_err().to_string();
    assert!(e.contains("not finished (0 batches told"), "{e}");
    let e = a.tell(&[1.0, 2.0]).unwrap_err().to_string();
    assert!(e.contains("2 costs for a batch of 1 Thetas"), "{e}");
    let e = a.trajectory(&[0.0; 3]).unwrap_err().to_string();
    assert!(
        e.contains(&format!("3 values, but a Theta has {}", a.n_params())),
        "{e}"
    );
    let mut theta = vec![0.0; a.n_params()];
    theta[5] = f64::NAN;
    let e = a.trajectory(&theta).unwrap_err().to_string();
    assert!(e.contains("theta: value 5 is NaN"), "{e}");
    let (t, q) = a.trajectory(&vec![0.0; a.n_params()]).unwrap();
    let e = a
        .cost(&t[1..], &q[a.joint_names().len()..])
        .unwrap_err()
        .to_string();
    assert!(e.contains("do not cover the plan's grid"), "{e}");
    let mut nan = q.clone();
    nan[7] = f64::NAN;
    let e = a.cost(&t, &nan).unwrap_err().to_string();
    assert!(e.contains("q: row 0, joint 7 is NaN"), "{e}");
    // Still usable: the batch is told and the next asked.
    let j0 = a.cost(&t, &q).unwrap();
    a.tell(&[j0]).unwrap();
    assert_eq!(a.ask().unwrap().len(), 6);
    assert_eq!(a.best(), Some((&vec![0.0; a.n_params()][..], j0)));
}
