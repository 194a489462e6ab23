use super::*;

fn grid(duration: f64, dt: f64) -> Vec<f64> {
    (0..=(duration / dt).round() as usize)
        .map(|i| i as f64 * dt)
        .collect()
}

/// Two joints: a sine of `amp` at `hz` and a slow ramp, sampled at 100 Hz.
fn sine(amp: f64, hz: f64, duration: f64) -> (Vec<f64>, Vec<f64>) {
    let t = grid(duration, 0.01);
    let w = 2.0 * std::f64::consts::PI * hz;
    let q = t
        .iter()
        .flat_map(|&t| [amp * (w * t).sin(), 0.2 * t - 0.3])
        .collect();
    (t, q)
}

fn limits(v: f64, a: f64, j: f64) -> MotionLimits {
    MotionLimits::uniform(&["a", "b"], (-2.0, 2.0), v, a, j)
}

/// The continuous q', q'', q''' of the plan part, densely, against the limits: what the ramps'
/// share of the limits (RAMP_SHARE) promises, beyond the samples `check_output` sees.
fn continuous_maxima(t: &[f64], q: &[f64], lim: &MotionLimits, s: f64) -> [f64; 3] {
    let spline = Spline::natural(t, q, lim.dof());
    let law = TimeLaw::new(s, spline.end(), &timelaw::dips(&spline, lim, s));
    let mut worst = [0.0f64; 3];
    let (mut piece, mut interval) = (0, 0);
    let n = 200_000;
    for k in 0..=n {
        let tau = law.duration() * k as f64 / n as f64;
        let p = law.at(tau, &mut piece);
        interval = spline.locate(p.sigma, interval);
        for j in 0..lim.dof() {
            let q = spline.at(interval, j, p.sigma);
            let v = q.d1 * p.rate;
            let a = q.d2 * p.rate * p.rate + q.d1 * p.d2;
            let jerk = q.d3 * p.rate.powi(3) + 3.0 * q.d2 * p.rate * p.d2 + q.d1 * p.d3;
            worst[0] = worst[0].max(v.abs() / lim.cruise_velocity(j));
            worst[1] = worst[1].max(a.abs() / lim.acceleration[j]);
            worst[2] = worst[2].max(jerk.abs() / lim.jerk[j]);
        }
    }
    worst
}

#[test]
fn a_plan_too_fast_for_its_limits_is_stretched_where_needed_and_keeps_them() {
    // 0.3 sin(2 pi 1.5 t): peak acceleration 26.6 against 20, peak jerk 251 against 200.
    let (t, q) = sine(0.3, 1.5, 3.0);
    let lim = limits(4.0, 20.0, 200.0);
    let out = resample(&t, &q, &lim, &Resample::default()).unwrap();
    assert!(!out.stretches.is_empty());
    for s in &out.stretches {
        assert!(s.factor < 1.0 && s.factor > 0.5, "{s:?}");
        assert!(
            s.start >= out.plan_start && s.end <= out.plan_end + 1e-9,
            "{s:?}"
        );
        assert_eq!(s.joint, 0);
    }
    assert!(out.stretch_duration() > 0.0);
    let worst = continuous_maxima(&t, &q, &lim, 1.0);
    assert!(worst.iter().all(|&w| w <= 1.0 + 1e-9), "{worst:?}");
    // Something is at its limit: the stretch is not wasteful.
    assert!(worst.iter().any(|&w| w > 0.97), "{worst:?}");
}

#[test]
fn a_plan_within_its_limits_runs_at_exactly_the_speed_asked() {
    let (t, q) = sine(0.05, 0.5, 4.0);
    let lim = limits(2.0, 10.0, 500.0);
    for s in [1.0, 0.25] {
        let spec = Resample {
            speed: Speed::Factor(s),
            ..Resample::default()
        };
        let out = resample(&t, &q, &lim, &spec).unwrap();
        assert!(out.stretches.is_empty());
        assert!((out.plan_end - out.plan_start - 4.0 / s).abs() < 1e-12);
        assert_eq!(out.plan_duration_nominal, 4.0 / s);
        // The plan's samples are on the output where their times fall on the grid.
        let k = ((out.plan_start + 1.0 / s) / out.dt).round() as usize;
        assert!((out.q[k * 2] - q[100 * 2]).abs() < 1e-12);
        assert!((out.q[k * 2 + 1] - q[100 * 2 + 1]).abs() < 1e-12);
    }
}

#[test]
fn the_approach_and_the_stop_meet_the_plan_state_to_1e_9() {
    let (t, q) = sine(0.3, 1.5, 3.0);
    let lim = limits(4.0, 20.0, 200.0);
    for speed in [1.0, 0.4] {
        let spline = Spline::natural(&t, &q, 2);
        let law = TimeLaw::new(speed, spline.end(), &timelaw::dips(&spline, &lim, speed));
        let first = plan_state(&spline, &law, 0.0);
        let last = plan_state(&spline, &law, law.duration());
        let start = State::rest(&[1.0, -1.2]);
        let approach = Segment::between(&start, &first, &lim, 1e-3, "approach").unwrap();
        let stop = Segment::between(&last, &State::rest(&last.p), &lim, 1e-3, "stop").unwrap();
        for (end, target) in [
            (approach.end_state(), &first),
            (stop.end_state(), &State::rest(&last.p)),
        ] {
            for j in 0..2 {
                assert!((end.p[j] - target.p[j]).abs() < 1e-9);
                assert!((end.v[j] - target.v[j]).abs() < 1e-9);
                assert!((end.a[j] - target.a[j]).abs() < 1e-9);
            }
        }
        // The plan runs on: the last sample of the approach is the plan's first position.
        let spec = Resample {
            speed: Speed::Factor(speed),
            start: Some(vec![1.0, -1.2]),
            ..Resample::default()
        };
        let out = resample(&t, &q, &lim, &spec).unwrap();
        let k = (out.plan_start / out.dt).round() as usize;
        assert_eq!(k, approach.steps + 1);
        assert!((out.q[k * 2] - q[0]).abs() < 1e-12 && (out.q[k * 2 + 1] - q[1]).abs() < 1e-12);
        assert_eq!(&out.q[..2], &[1.0, -1.2]);
        let n = out.len();
        assert!((out.q[(n - 1) * 2] - q[q.len() - 2]).abs() < 1e-12);
        for end in [0, n - 1] {
            assert_eq!(&out.qd[end * 2..end * 2 + 2], &[0.0, 0.0]);
            assert_eq!(&out.qdd[end * 2..end * 2 + 2], &[0.0, 0.0]);
        }
    }
}

#[test]
fn velocities_and_accelerations_are_the_differences_of_the_positions() {
    let (t, q) = sine(0.2, 1.0, 2.0);
    let lim = limits(3.0, 30.0, 800.0);
    let out = resample(&t, &q, &lim, &Resample::default()).unwrap();
    let (d, dt) = (2, out.dt);
    for k in 1..out.len() - 1 {
        for j in 0..d {
            let (p, c, n) = (
                out.q[(k - 1) * d + j],
                out.q[k * d + j],
                out.q[(k + 1) * d + j],
            );
            let (v, a) = ((n - p) / (2.0 * dt), (n - 2.0 * c + p) / (dt * dt));
            assert!((out.qd[k * d + j] - v).abs() <= 1e-12 * (1.0 + v.abs()));
            assert!((out.qdd[k * d + j] - a).abs() <= 1e-9 * (1.0 + a.abs()));
        }
    }
    // Within the plan the differences approximate the derivatives: 0.2 w cos(w t') at its peak.
    let peak = out.qd.iter().step_by(2).fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(
        (peak - 0.2 * 2.0 * std::f64::consts::PI).abs() < 2e-3,
        "{peak}"
    );
}

#[test]
fn without_a_jerk_limit_the_velocity_may_reach_its_limit() {
    let lim = MotionLimits::uniform(&["a"], (-1.0, 1.0), 2.0, 10.0, f64::INFINITY);
    assert_eq!(lim.cruise_velocity(0), 2.0);
    let t = grid(1.0, 0.01);
    let q: Vec<f64> = t.iter().map(|t| 0.5 * t).collect();
    let out = resample(
        &t,
        &q,
        &lim,
        &Resample {
            start: Some(vec![-0.9]),
            ..Resample::default()
        },
    )
    .unwrap();
    let vmax = out.qd.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(vmax > 1.9 && vmax <= 2.0 + 1e-9, "{vmax}");
    assert_eq!(
        MotionLimits::uniform(&["a"], (-1.0, 1.0), 2.0, 10.0, 500.0).cruise_velocity(0),
        1.8
    );
}

#[test]
fn bad_input_is_an_error_naming_what_and_the_value() {
    let (t, q) = sine(0.05, 0.5, 1.0);
    let lim = limits(2.0, 10.0, 500.0);
    let err =
        |spec: Resample, lim: &MotionLimits| resample(&t, &q, lim, &spec).unwrap_err().to_string();
    let with = |f: &dyn Fn(&mut Resample)| {
        let mut s = Resample::default();
        f(&mut s);
        s
    };
    assert!(err(with(&|s| s.rate = 0.0), &lim).starts_with("rate: "));
    assert!(err(with(&|s| s.rate = f64::NAN), &lim).contains("got NaN"));
    assert!(err(with(&|s| s.rate = f64::INFINITY), &lim).contains("got inf"));
    assert!(
        err(with(&|s| s.speed = Speed::Factor(0.0)), &lim)
            .starts_with("speed: must be in (0, 1] or max, got 0")
    );
    assert!(err(with(&|s| s.speed = Speed::Factor(1.5)), &lim).contains("got 1.5"));
    assert!(
        err(with(&|s| s.start = Some(vec![0.0])), &lim)
            .starts_with("start: 1 positions for 2 joints")
    );
    let e = err(with(&|s| s.start = Some(vec![0.0, 2.5])), &lim);
    assert!(
        e.starts_with("start.b: 2.5 is outside the joint's limits [-2, 2]"),
        "{e}"
    );
    assert!(err(with(&|s| s.rate = 1e9), &lim).starts_with("rate: 1000000000 Hz"));
    let mut l = lim.clone();
    l.jerk[1] = 0.0;
    assert!(err(Resample::default(), &l).starts_with("robot.jerk_limits.b: must be > 0, got 0"));
    l.jerk[1] = 40.0;
    assert!(err(Resample::default(), &l).contains("it must exceed A²/V = 50"));
    let mut l = lim.clone();
    l.acceleration[0] = f64::INFINITY;
    assert!(
        err(Resample::default(), &l)
            .starts_with("robot.acceleration_limits.a: a controller-rate trajectory needs")
    );
    let mut l = lim.clone();
    l.upper[0] = 0.01;
    let e = err(Resample::default(), &l);
    assert!(e.starts_with("plan: joint a is at 0.0"), "{e}");
    let mut t2 = t.clone();
    t2[5] = t2[4];
    let e = resample(&t2, &q, &lim, &Resample::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("sample 5 at 0.04 s follows 0.04 s"), "{e}");
}

#[test]
fn speed_max_retimes_the_path_from_rest_to_rest_within_the_limits() {
    let (t, q) = sine(0.3, 1.5, 3.0);
    let lim = limits(4.0, 20.0, 200.0);
    let spec = Resample {
        speed: Speed::Max,
        ..Resample::default()
    };
    let out = resample(&t, &q, &lim, &spec).unwrap();
    assert!(out.stretches.is_empty());
    let k = (out.plan_start / out.dt).round() as usize;
    // At rest at the plan's first and last posture.
    assert_eq!(&out.q[k * 2..k * 2 + 2], &q[..2]);
    // (at rest: the motion that starts there is jerk-limited, J dt² per period at most)
    let at_rest = lim.jerk[0] * out.dt * out.dt;
    assert!(
        out.qd[k * 2..k * 2 + 2].iter().all(|v| v.abs() <= at_rest),
        "{:?}",
        &out.qd[k * 2..k * 2 + 2]
    );
    let full = resample(&t, &q, &lim, &Resample::default()).unwrap();
    eprintln!(
        "max {} s, speed 1 {} s",
        out.plan_end - out.plan_start,
        full.plan_end - full.plan_start
    );
    // A generous limit: the fastest law is faster than the plan's own.
    let loose = limits(40.0, 400.0, 40000.0);
    let fast = resample(&t, &q, &loose, &spec).unwrap();
    eprintln!("loose: {} s", fast.plan_end - fast.plan_start);
    assert!(fast.plan_end - fast.plan_start < 3.0);
}

#[test]
fn the_sample_check_refuses_what_breaks_a_limit_and_says_where() {
    let lim = limits(2.0, 10.0, 500.0);
    let dt = 1e-3;
    // At rest, then a step of 1e-6 rad: a jerk of 1e-6 / dt³ = 1000 > 500 at sample 3.
    let mut q = vec![0.0; 2 * 10];
    for k in 3..10 {
        q[k * 2 + 1] = 1e-6;
    }
    let plan_time = |tau: f64| (tau >= 0.002).then_some(tau + 7.0);
    let e = check_output(&q, 2, dt, &lim, &plan_time)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("joint b's jerk limit by 5.000e2 at t = 0.0030 s (plan time 7.0030 s)"),
        "{e}"
    );
    // A fifth of the step is within every limit (its jerk is 200, then -400, then 200).
    for k in 3..10 {
        q[k * 2 + 1] = 0.2e-6;
    }
    check_output(&q, 2, dt, &lim, &plan_time).unwrap();
    q[19] = 2.5;
    let e = check_output(&q, 2, dt, &lim, &plan_time)
        .unwrap_err()
        .to_string();
    assert!(e.contains("joint b's position limit by 5.000e-1"), "{e}");
}

#[test]
fn edge_cases_are_answers_or_errors_never_hangs_or_panics() {
    let lim = limits(2.0, 10.0, 500.0);
    let max = Resample {
        speed: Speed::Max,
        ..Resample::default()
    };
    // Two samples: a line. Speed max cannot go rest to rest over one interval; a speed can.
    let (t2, q2) = (vec![0.0, 1.0], vec![0.0, 0.0, 0.5, 0.1]);
    let e = resample(&t2, &q2, &lim, &max).unwrap_err().to_string();
    assert!(
        e.starts_with("speed: max needs a plan of at least 3 samples"),
        "{e}"
    );
    let line = resample(&t2, &q2, &lim, &Resample::default()).unwrap();
    assert!((line.q[line.len() * 2 - 2] - 0.5).abs() < 1e-12);
    // Times that do not start at 0, and are not uniform: the same path shifted.
    let (t, q) = sine(0.05, 0.5, 2.0);
    let shifted: Vec<f64> = t.iter().map(|t| t + 100.0).collect();
    let a = resample(&t, &q, &lim, &Resample::default()).unwrap();
    let b = resample(&shifted, &q, &lim, &Resample::default()).unwrap();
    assert_eq!(a.len(), b.len());
    assert!(a.q.iter().zip(&b.q).all(|(x, y)| (x - y).abs() < 1e-9));
    let uneven: Vec<f64> = t.iter().map(|t| t + 0.003 * (7.0 * t).sin()).collect();
    resample(&uneven, &q, &lim, &Resample::default()).unwrap();
    resample(&uneven, &q, &lim, &max).unwrap();
    // No jerk limit, with max; a rate below the plan's.
    let free = MotionLimits::uniform(&["a", "b"], (-2.0, 2.0), 2.0, 10.0, f64::INFINITY);
    resample(&t, &q, &free, &max).unwrap();
    let slow = resample(
        &t,
        &q,
        &lim,
        &Resample {
            rate: 10.0,
            ..Resample::default()
        },
    )
    .unwrap();
    assert!((slow.t[1] - 0.1).abs() < 1e-15);
}

#[test]
fn extreme_and_malformed_input_is_an_error_naming_what_to_change() {
    let lim = limits(2.0, 10.0, 500.0);
    let max = Resample {
        speed: Speed::Max,
        ..Resample::default()
    };
    let (t, q) = sine(0.05, 0.5, 2.0);
    let e = resample(
        &t,
        &q,
        &lim,
        &Resample {
            speed: Speed::Factor(1e-17),
            ..Resample::default()
        },
    );
    assert!(
        e.unwrap_err()
            .to_string()
            .contains("lower the rate, or raise the speed")
    );
    let e = resample(
        &t,
        &q,
        &lim,
        &Resample {
            rate: 1e20,
            ..Resample::default()
        },
    );
    assert!(e.unwrap_err().to_string().contains("is above 20000 Hz"));
    let e = resample(
        &t,
        &q,
        &lim,
        &Resample {
            rate: 20000.0,
            ..max.clone()
        },
    );
    assert!(e.is_ok() || e.unwrap_err().to_string().contains("more than"));
    let none = MotionLimits::uniform(&[], (-1.0, 1.0), 1.0, 1.0, 1.0);
    assert!(
        resample(&t, &[], &none, &Resample::default())
            .unwrap_err()
            .to_string()
            .contains("no joints")
    );
    let mut bad_t = t.clone();
    bad_t[0] = f64::NEG_INFINITY;
    let e = resample(&bad_t, &q, &lim, &Resample::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("time of sample 0 is -inf"), "{e}");
    let mut close = t.clone();
    close[1] = 1e-12;
    let e = resample(&close, &q, &lim, &Resample::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("increase by at least 1 ns: sample 1"), "{e}");
}

#[test]
fn a_dip_inside_a_moving_path_keeps_the_limits_through_its_ramps() {
    // Joint a moves at 1.5 rad/s with a sharp bump at t = 1.5 s: one dip in the middle, ramps
    // on both sides where Q' is large, so the ramps' Q' σ'' and Q' σ''' terms matter.
    let t = grid(3.0, 0.01);
    let q: Vec<f64> = t
        .iter()
        .flat_map(|&t| {
            [
                1.5 * t - 2.0 + 0.03 * (-((t - 1.5) / 0.08f64).powi(2)).exp(),
                0.1 * t,
            ]
        })
        .collect();
    let lim = MotionLimits::uniform(&["a", "b"], (-3.0, 3.0), 2.5, 4.0, 200.0);
    let out = resample(&t, &q, &lim, &Resample::default()).unwrap();
    assert_eq!(out.stretches.len(), 1, "{:?}", out.stretches);
    let s = out.stretches[0];
    assert!(
        s.plan_start > 1.0 && s.plan_end < 2.0 && s.factor < 0.9,
        "{s:?}"
    );
    let worst = continuous_maxima(&t, &q, &lim, 1.0);
    assert!(worst.iter().all(|&w| w <= 1.0 + 1e-9), "{worst:?}");
}
