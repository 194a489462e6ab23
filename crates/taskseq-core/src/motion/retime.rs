//! `Speed::Max`: the fastest time law along the path that the limits allow (docs/METHOD.md 10.5).
//!
//! TOPP-RA (Pham & Pham 2018) on the spline's knots gives the time-optimal `x = σ'²` under the
//! velocity and acceleration limits, from rest to rest; its path acceleration `u = σ''` is
//! constant per knot interval and jumps between them, so the joints' accelerations would jump
//! too. A moving average of `σ(τ)` over a window `T_w` makes `σ''` continuous and `σ'''`
//! bounded by the largest jump over `T_w`, which the window is sized for; the limits are scaled
//! by `eta < 1` to leave room for what the averaging moves, and the caller checks the samples.

use super::spline::Spline;
use super::{MotionLimits, sample_count};
use crate::error::{Error, Result};

/// Path times `σ_k` at the output samples `k dt`, at rest at both ends (`σ = 0` for the first
/// samples, the path's end for the last), under `eta` times the velocity and acceleration limits,
/// with `jerk_share` of each jerk limit for the path's own jerk `Q''' σ'³` and as much for the
/// averaging window's `Q' σ'''`.
pub(crate) fn fastest(
    spline: &Spline,
    limits: &MotionLimits,
    dt: f64,
    (eta, jerk_share): (f64, f64),
) -> Result<Vec<f64>> {
    let n = spline.intervals() + 1;
    let d = limits.dof();
    let h = |i: usize| spline.knot(i + 1) - spline.knot(i);
    let (x, u) = topp(
        spline,
        limits,
        &knot_bounds(spline, limits, eta, jerk_share),
        eta,
    );
    // The law's duration, before anything is allocated for its samples.
    let spans: Vec<f64> = (0..n - 1)
        .map(|i| {
            let (s0, s1) = (x[i].sqrt(), x[i + 1].sqrt());
            if s0 + s1 > 0.0 {
                2.0 * h(i) / (s0 + s1)
            } else {
                f64::INFINITY
            }
        })
        .collect();
    let duration: f64 = spans.iter().sum();
    if !duration.is_finite() {
        return Err(Error::InvalidInput {
            what: "plan".into(),
            message: "the fastest law along this path does not move (a part of it cannot be left from rest and rejoined to rest under the limits)".into(),
        });
    }
    sample_count(duration, dt, d, 1.0 / dt)?;
    let (raw, accel) = sample(spline, &x, &u, &spans, dt);
    let w = window(spline, limits, &raw, &accel, dt, jerk_share);
    sample_count(duration + w as f64 * dt, dt, d, 1.0 / dt)?;
    Ok(smooth(&raw, w, spline.end()))
}

/// Per knot: `Q'` and `Q''` per joint (knot-major), and the bound on `x = σ'²` from the
/// velocity limits and the path's own jerk over the adjacent intervals.
struct KnotBounds {
    d1: Vec<f64>,
    d2: Vec<f64>,
    x_max: Vec<f64>,
}

fn knot_bounds(spline: &Spline, limits: &MotionLimits, eta: f64, jerk_share: f64) -> KnotBounds {
    let n = spline.intervals() + 1;
    let d = limits.dof();
    // Per knot: Q' and Q'' per joint, the velocity bound on x from the adjacent intervals'
    // largest |Q'|.
    let mut d1 = vec![0.0; n * d];
    let mut d2 = vec![0.0; n * d];
    let mut x_max = vec![f64::INFINITY; n];
    for i in 0..n {
        let (interval, at) = if i + 1 < n {
            (i, spline.knot(i))
        } else {
            (i - 1, spline.end())
        };
        for j in 0..d {
            let q = spline.at(interval, j, at);
            d1[i * d + j] = q.d1;
            d2[i * d + j] = q.d2;
            let v = eta * limits.cruise_velocity(j);
            let jerk = jerk_share * limits.jerk[j];
            for k in [i.saturating_sub(1), interval] {
                let [m1, _, m3] = spline.interval_max(k, j);
                if m1 > 0.0 {
                    x_max[i] = x_max[i].min((v / m1).powi(2));
                }
                // The path's own jerk at this rate, Q''' σ'³, within its share of the limit.
                if m3 > 0.0 && jerk.is_finite() {
                    x_max[i] = x_max[i].min((jerk / m3).powf(2.0 / 3.0));
                }
            }
            x_max[i] = x_max[i].min(1e12);
        }
    }
    KnotBounds { d1, d2, x_max }
}

/// TOPP-RA's passes on the knots: `x` per knot and `u` per interval, from rest to rest, the
/// accelerations within `eta` of their limits.
fn topp(spline: &Spline, limits: &MotionLimits, k: &KnotBounds, eta: f64) -> (Vec<f64>, Vec<f64>) {
    let n = spline.intervals() + 1;
    let d = limits.dof();
    let (d1, d2, x_max) = (&k.d1, &k.d2, &k.x_max);
    let acc: Vec<f64> = limits.acceleration.iter().map(|a| eta * a).collect();
    let h = |i: usize| spline.knot(i + 1) - spline.knot(i);
    // The interval [lo, hi] of u on knot interval i from x = x at its start: the acceleration
    // limits at both of its knots (TOPP-RA's interpolation scheme), the end's x being x + 2 h u.
    let u_range = |i: usize, x: f64| -> (f64, f64) {
        let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
        for (k, reach) in [(i, 0.0), (i + 1, 2.0 * h(i))] {
            for j in 0..d {
                // Q'' (x + reach u) + Q' u = a + b u.
                let (a, b) = (d2[k * d + j] * x, d1[k * d + j] + d2[k * d + j] * reach);
                if b.abs() > 0.0 {
                    let (u1, u2) = ((-acc[j] - a) / b, (acc[j] - a) / b);
                    lo = lo.max(u1.min(u2));
                    hi = hi.min(u1.max(u2));
                } else if a.abs() > acc[j] {
                    return (1.0, -1.0);
                }
            }
        }
        (lo, hi)
    };
    // Backward pass: the largest x at each knot from which rest at the end is reachable (0 is
    // always: u = 0 keeps it).
    let mut hi = vec![0.0; n];
    for i in (0..n - 1).rev() {
        let feasible = |x: f64| {
            let (lo, up) = u_range(i, x);
            let (reach_lo, reach_hi) = (-x / (2.0 * h(i)), (hi[i + 1] - x) / (2.0 * h(i)));
            lo.max(reach_lo) <= up.min(reach_hi)
        };
        hi[i] = if feasible(x_max[i]) {
            x_max[i]
        } else {
            let (mut a, mut b) = (0.0, x_max[i].min(1e12));
            for _ in 0..80 {
                let m = 0.5 * (a + b);
                if feasible(m) { a = m } else { b = m }
            }
            a
        };
    }
    // Forward pass: from rest, the largest u that stays controllable.
    let mut x = vec![0.0; n];
    let mut u = vec![0.0; n - 1];
    for i in 0..n - 1 {
        let (lo, up) = u_range(i, x[i]);
        let reach = (hi[i + 1] - x[i]) / (2.0 * h(i));
        u[i] = up.min(reach).max(lo.max(-x[i] / (2.0 * h(i))));
        x[i + 1] = (x[i] + 2.0 * h(i) * u[i]).clamp(0.0, hi[i + 1]);
        u[i] = (x[i + 1] - x[i]) / (2.0 * h(i));
    }
    (x, u)
}

/// `σ` at `k dt` of the piecewise-quadratic law `x`, `u` (interval `i` lasting `spans[i]`), and
/// the path acceleration `u` in force at each sample.
fn sample(spline: &Spline, x: &[f64], u: &[f64], spans: &[f64], dt: f64) -> (Vec<f64>, Vec<f64>) {
    let mut out = vec![0.0];
    let mut accel = vec![u.first().copied().unwrap_or(0.0)];
    let (mut tau0, mut next) = (0.0, dt);
    for (i, &span) in spans.iter().enumerate() {
        let s0 = x[i].sqrt();
        while next <= tau0 + span {
            let t = next - tau0;
            out.push((spline.knot(i) + s0 * t + 0.5 * u[i] * t * t).min(spline.knot(i + 1)));
            accel.push(u[i]);
            next = out.len() as f64 * dt;
        }
        tau0 += span;
    }
    out.push(spline.end());
    accel.push(0.0);
    (out, accel)
}

/// Samples in the averaging window (odd): after averaging over `T_w`, `σ''' = (u(τ) - u(τ - T_w)) / T_w`,
/// so `T_w` is grown until `|Q'(σ)| |u(τ) - u(τ - T_w)| <= jerk_share J` at every sample, the
/// path at rest (`u = 0`) before and after.
fn window(
    spline: &Spline,
    limits: &MotionLimits,
    raw: &[f64],
    accel: &[f64],
    dt: f64,
    jerk_share: f64,
) -> usize {
    let d = limits.dof();
    if limits.jerk.iter().all(|j| !j.is_finite()) {
        return 1;
    }
    // Per sample, max over joints of |Q'| / (share J).
    let mut interval = 0;
    let weight: Vec<f64> = raw
        .iter()
        .map(|&sigma| {
            interval = spline.locate(sigma, interval);
            (0..d)
                .map(|j| spline.at(interval, j, sigma).d1.abs() / (jerk_share * limits.jerk[j]))
                .fold(0.0, f64::max)
        })
        .collect();
    let u_at = |k: isize| -> f64 {
        if k < 0 {
            0.0
        } else {
            accel.get(k as usize).copied().unwrap_or(0.0)
        }
    };
    let mut w: usize = 5;
    for _ in 0..64 {
        let need = (0..raw.len() + w)
            .map(|k| {
                let k = k as isize;
                let change = (u_at(k) - u_at(k - w as isize)).abs();
                let at = (k.max(0) as usize).min(raw.len() - 1);
                let before = (k - w as isize).max(0) as usize;
                change * weight[at].max(weight[before.min(raw.len() - 1)])
            })
            .fold(0.0, f64::max);
        if need <= w as f64 * dt {
            break;
        }
        w = ((need / dt).ceil() as usize).max(w + 2) | 1;
    }
    w
}

/// The moving average of `raw` over `w` samples (odd), the path at rest before its start and
/// after its end: `w - 1` samples longer. Running sums: O(samples).
fn smooth(raw: &[f64], w: usize, end: f64) -> Vec<f64> {
    let n = raw.len() + w - 1;
    let at = |k: usize| -> f64 { raw.get(k).copied().unwrap_or(end) };
    let mut out = Vec::with_capacity(n);
    let mut sum = 0.0;
    for k in 0..n {
        sum += at(k);
        if k >= w {
            sum -= at(k - w);
        }
        out.push((sum / w as f64).min(end));
    }
    // The running sum drifts by rounding: the last sample, whose window holds only the end, is
    // the path's end exactly.
    out[n - 1] = end;
    out
}
