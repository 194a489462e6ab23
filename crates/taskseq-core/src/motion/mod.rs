//! What a controller accepts: a plan resampled at the controller's rate under velocity,
//! acceleration and jerk limits, from wherever the arm is to rest at the plan's end
//! (docs/METHOD.md 10).
//!
//! [`resample`] turns a sampled joint path (the plan's grid, typically 100 Hz) into one trajectory
//! at `rate` Hz in three parts:
//! 1. an **approach**: the time-optimal, time-synchronized jerk-limited motion from the start
//!    (at rest) to the plan's first state (position, velocity and acceleration), by Ruckig;
//! 2. the **plan** at speed `s`: its samples joined by a natural cubic spline `Q(σ)` (C²: velocity
//!    and acceleration continuous, jerk bounded) and run by a time law `σ(τ)` whose rate is `s`,
//!    slowed down smoothly ([`Stretch`]) wherever the path at that speed would break a limit;
//! 3. a **stop**: the time-optimal motion from the plan's last state to rest at its last position.
//!
//! Every limit holds on the output's samples as a 1 kHz controller sees them: the backward
//! differences of the positions (velocity, acceleration, jerk) stay within the limits, and while
//! a jerk limit `J` is given the velocity stays `A²/J` below its limit `V`, so that every
//! acceleration up to `A` can still be braked at jerk `J` before `V` (the envelope
//! `a <= (J / A) (V - v)` that libfranka's rate limiter enforces). The result is checked before
//! it is returned; a trajectory that would break a limit is an error, never an output.
//!
//! ```
//! use taskseq_core::motion::{MotionLimits, Resample, resample};
//!
//! // One joint, 0 -> 1 rad in 1 s sampled at 100 Hz.
//! let t: Vec<f64> = (0..=100).map(|i| i as f64 * 0.01).collect();
//! let q: Vec<f64> = t.iter().map(|t| t * t * (3.0 - 2.0 * t)).collect();
//! let limits = MotionLimits::uniform(&["j1"], (-3.0, 3.0), 2.0, 10.0, 500.0);
//! let out = resample(&t, &q, &limits, &Resample { rate: 1000.0, ..Resample::default() })?;
//! assert_eq!(out.t[1], 0.001);
//! assert!(out.qd.iter().all(|v| v.abs() <= limits.cruise_velocity(0)));
//! assert!((out.q[out.len() - 1] - 1.0).abs() < 1e-12); // at rest at the plan's end
//! # Ok::<(), taskseq_core::Error>(())
//! ```

mod retime;
pub(crate) mod segment;
pub(crate) mod spline;
mod timelaw;

pub use timelaw::Bound;

use segment::{Segment, State};
use spline::Spline;
use timelaw::TimeLaw;

use crate::error::{Error, Result};

/// Tolerance of the output's limit check, relative to each limit (the rounding of finite
/// differences at 1 kHz, not a slack).
pub const LIMIT_TOLERANCE: f64 = 1e-9;

/// The most output values (samples times joints) [`resample`] writes; a rate and duration
/// beyond is an error.
pub const MAX_SAMPLES: usize = 10_000_000;

/// The highest output rate (Hz): above it the rounding of the positions' third differences
/// (`64 ε |q| rate³`) is no longer small against a robot's jerk limits.
pub const MAX_RATE: f64 = 20_000.0;

/// The smallest gap between the plan's sample times (s).
const MIN_SAMPLE_GAP: f64 = 1e-9;

/// What a controller holds each joint to, in the plan's units (rad or m, per second).
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct MotionLimits {
    /// Joint names, for errors.
    pub names: Vec<String>,
    /// Lower position limits.
    pub lower: Vec<f64>,
    /// Upper position limits.
    pub upper: Vec<f64>,
    /// Velocity limits (> 0).
    pub velocity: Vec<f64>,
    /// Acceleration limits (> 0).
    pub acceleration: Vec<f64>,
    /// Jerk limits (> 0; `f64::INFINITY` for none).
    pub jerk: Vec<f64>,
}

impl MotionLimits {
    /// The same limits on every joint of `names`.
    pub fn uniform(
        names: &[&str],
        (lower, upper): (f64, f64),
        velocity: f64,
        acceleration: f64,
        jerk: f64,
    ) -> MotionLimits {
        let n = names.len();
        MotionLimits {
            names: names.iter().map(|s| s.to_string()).collect(),
            lower: vec![lower; n],
            upper: vec![upper; n],
            velocity: vec![velocity; n],
            acceleration: vec![acceleration; n],
            jerk: vec![jerk; n],
        }
    }

    /// Number of joints.
    pub fn dof(&self) -> usize {
        self.names.len()
    }

    /// The velocity joint `j` may reach: `V - A²/J` with a jerk limit (the speed below which
    /// every acceleration up to `A` brakes at jerk `J` before `V`), `V` without.
    pub fn cruise_velocity(&self, j: usize) -> f64 {
        let (v, a, jerk) = (self.velocity[j], self.acceleration[j], self.jerk[j]);
        if jerk.is_finite() {
            v - a * a / jerk
        } else {
            v
        }
    }

    /// Every joint has finite velocity and acceleration limits, positive jerk limits and room
    /// to move at the cruise velocity. Errors name `field.<joint>` with `field` the schedule's
    /// (`robot.velocity_limits`, ...).
    pub fn check(&self) -> Result<()> {
        let d = self.dof();
        if d == 0 {
            return Err(Error::InvalidInput {
                what: "limits".into(),
                message: "no joints".into(),
            });
        }
        for v in [
            &self.lower,
            &self.upper,
            &self.velocity,
            &self.acceleration,
            &self.jerk,
        ] {
            if v.len() != d {
                return Err(Error::InvalidInput {
                    what: "limits".into(),
                    message: format!("{} values for {d} joints", v.len()),
                });
            }
        }
        let bad = |field: &str, j: usize, message: String| Error::InvalidInput {
            what: format!("robot.{field}.{}", self.names[j]),
            message,
        };
        for j in 0..d {
            for (field, v) in [
                ("velocity_limits", self.velocity[j]),
                ("acceleration_limits", self.acceleration[j]),
            ] {
                if !(v > 0.0) || !v.is_finite() {
                    return Err(bad(
                        field,
                        j,
                        format!(
                            "a controller-rate trajectory needs a finite limit > 0 on every joint, got {v}"
                        ),
                    ));
                }
            }
            if !(self.jerk[j] > 0.0) {
                return Err(bad(
                    "jerk_limits",
                    j,
                    format!("must be > 0, got {}", self.jerk[j]),
                ));
            }
            if !(self.cruise_velocity(j) > 0.0) {
                return Err(bad(
                    "jerk_limits",
                    j,
                    format!(
                        "{} is too low for the acceleration limit {} and velocity limit {}: it must exceed A²/V = {}",
                        self.jerk[j],
                        self.acceleration[j],
                        self.velocity[j],
                        self.acceleration[j].powi(2) / self.velocity[j]
                    ),
                ));
            }
            if !(self.lower[j] <= self.upper[j]) {
                return Err(Error::InvalidInput {
                    what: format!("position limits of joint {}", self.names[j]),
                    message: format!("lower {} above upper {}", self.lower[j], self.upper[j]),
                });
            }
        }
        Ok(())
    }
}

/// How fast the plan runs.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum Speed {
    /// Time runs `1 / s` times slower (`0 < s <= 1`): velocities scale by `s`, accelerations by
    /// `s²`, jerks by `s³`.
    Factor(f64),
    /// The fastest time law along the plan's path that the limits allow, from rest to rest: a
    /// path retime (TOPP-RA, averaged for the jerk limit), not a uniform factor.
    Max,
}

/// What [`resample`] makes.
#[derive(Debug, Clone, PartialEq)]
pub struct Resample {
    /// Output rate in Hz (> 0).
    pub rate: f64,
    /// The plan's speed.
    pub speed: Speed,
    /// Where the arm is, at rest (one position per joint); `None`: at the plan's first posture.
    pub start: Option<Vec<f64>>,
}

impl Default for Resample {
    /// 1 kHz, full speed, from the plan's first posture.
    fn default() -> Self {
        Resample {
            rate: 1000.0,
            speed: Speed::Factor(1.0),
            start: None,
        }
    }
}

/// A part of the plan run slower than the requested speed, so that the interpolated plan keeps
/// a limit.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Stretch {
    /// Output time (s) where the slow core begins.
    pub start: f64,
    /// Output time (s) where it ends.
    pub end: f64,
    /// Plan time (s) where it begins.
    pub plan_start: f64,
    /// Plan time (s) where it ends.
    pub plan_end: f64,
    /// The core's rate relative to the requested speed (< 1).
    pub factor: f64,
    /// The limit that needed it.
    #[serde(serialize_with = "bound_name")]
    pub bound: Bound,
    /// The joint whose limit it is.
    pub joint: usize,
}

fn bound_name<S: serde::Serializer>(b: &Bound, s: S) -> std::result::Result<S::Ok, S::Error> {
    s.serialize_str(b.name())
}

/// A trajectory at the controller's rate.
#[derive(Debug, Clone, PartialEq)]
pub struct Resampled {
    /// Joints per row.
    pub dof: usize,
    /// The output period (s).
    pub dt: f64,
    /// Sample times `k dt` (s), from the approach's start.
    pub t: Vec<f64>,
    /// Positions, one row of `dof` per sample.
    pub q: Vec<f64>,
    /// Velocities: central differences of `q`, the arm at rest before the first and after the
    /// last sample.
    pub qd: Vec<f64>,
    /// Accelerations: second differences of `q`, likewise.
    pub qdd: Vec<f64>,
    /// When the approach ends and the plan begins (s, a whole number of periods; the output
    /// holds the start for one period first).
    pub plan_start: f64,
    /// When the plan ends and the stop begins (s).
    pub plan_end: f64,
    /// The plan's duration divided by the speed: `plan_end - plan_start` without stretches
    /// (with `Speed::Max`, the retimed duration).
    pub plan_duration_nominal: f64,
    /// Where the plan was slowed down to keep a limit.
    pub stretches: Vec<Stretch>,
}

impl Resampled {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.t.len()
    }

    /// Whether there are no samples (never, for a [`resample`] result).
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }

    /// The approach's duration (s), without the period at rest before it.
    pub fn approach_duration(&self) -> f64 {
        self.plan_start - self.dt
    }

    /// The stop's duration (s), to the last sample (one period at rest after the stop
    /// included).
    pub fn stop_duration(&self) -> f64 {
        self.t.last().copied().unwrap_or(0.0) - self.plan_end
    }

    /// The time the stretches added to the plan (s).
    pub fn stretch_duration(&self) -> f64 {
        self.plan_end - self.plan_start - self.plan_duration_nominal
    }
}

/// The plan of `times` (strictly increasing, at least two) and positions `q` (one row of
/// `limits.dof()` values per time) at the controller's rate: approach, plan at speed, stop (see
/// the module docs).
///
/// # Errors
///
/// [`Error::InvalidInput`] naming `rate`, `speed`, `start` (`start.<joint>`), the limits
/// (`robot.<field>.<joint>`) or `plan` when one is out of range: a rate or speed that is not a
/// positive finite number (speed at most 1), a start outside its joint's limits, a plan that
/// leaves them, more than [`MAX_SAMPLES`] samples.
pub fn resample(
    times: &[f64],
    q: &[f64],
    limits: &MotionLimits,
    spec: &Resample,
) -> Result<Resampled> {
    let d = limits.dof();
    limits.check()?;
    check_spec(spec, limits)?;
    check_plan(times, q, limits)?;
    let dt = 1.0 / spec.rate;
    let t0 = times[0];
    let knots: Vec<f64> = times.iter().map(|t| t - t0).collect();
    let spline = Spline::natural(&knots, q, d);
    match spec.speed {
        Speed::Factor(speed) => {
            let dips = timelaw::dips(&spline, limits, speed);
            let law = TimeLaw::new(speed, spline.end(), &dips);
            let timing = Timing::Law(law);
            let mut out = assemble(&spline, &timing, limits, spec, dt, t0)??;
            let Timing::Law(law) = &timing else {
                unreachable!("built as a law above")
            };
            out.plan_duration_nominal = spline.end() / speed;
            out.stretches = dips
                .iter()
                .map(|dip| Stretch {
                    start: out.plan_start + law.time_at(dip.lo),
                    end: out.plan_start + law.time_at(dip.hi),
                    plan_start: t0 + dip.lo,
                    plan_end: t0 + dip.hi,
                    factor: dip.factor,
                    bound: dip.bound,
                    joint: dip.joint,
                })
                .collect();
            Ok(out)
        }
        Speed::Max => {
            // The averaging moves the law off the limits it was computed for: tighter margins
            // until the samples hold them.
            if times.len() < 3 {
                return Err(Error::InvalidInput {
                    what: "speed".into(),
                    message: "max needs a plan of at least 3 samples (from rest to rest over one interval the path cannot move)".into(),
                });
            }
            let mut excess = None;
            for margins in RETIME_MARGINS {
                let timing = Timing::Samples(retime::fastest(&spline, limits, dt, margins)?);
                match assemble(&spline, &timing, limits, spec, dt, t0)? {
                    Ok(out) => return Ok(out),
                    Err(e) => excess = Some(e),
                }
            }
            Err(excess.expect("RETIME_MARGINS is not empty"))
        }
    }
}

/// The shares `Speed::Max` tries, in order, until the samples hold every limit: of the velocity
/// and acceleration limits, and of each jerk limit for the path's own jerk (and again for the
/// averaging window's term; the rest is left to the cross term).
const RETIME_MARGINS: [(f64, f64); 8] = [
    (0.98, 0.4),
    (0.96, 0.35),
    (0.93, 0.3),
    (0.9, 0.25),
    (0.85, 0.2),
    (0.8, 0.15),
    (0.7, 0.1),
    (0.5, 0.05),
];

/// How the plan part runs: a time law (a speed, with its dips), or path times per output sample
/// (`Speed::Max`, at rest at both ends).
enum Timing {
    Law(TimeLaw),
    Samples(Vec<f64>),
}

impl Timing {
    /// Output seconds from the plan's first sample to its last.
    fn duration(&self, dt: f64) -> f64 {
        match self {
            Timing::Law(law) => law.duration(),
            Timing::Samples(s) => (s.len() - 1) as f64 * dt,
        }
    }

    /// The path time `tau` output seconds into the plan; `hint` speeds up calls in order.
    fn sigma(&self, tau: f64, dt: f64, hint: &mut usize) -> f64 {
        match self {
            Timing::Law(law) => law.at(tau, hint).sigma,
            Timing::Samples(s) => s[((tau / dt).round() as usize).min(s.len() - 1)],
        }
    }

    /// The plan's state `tau` output seconds in (its start or its end).
    fn state(&self, spline: &Spline, tau: f64) -> State {
        match self {
            Timing::Law(law) => plan_state(spline, law, tau),
            Timing::Samples(s) => {
                let sigma = if tau > 0.0 { s[s.len() - 1] } else { s[0] };
                let i = spline.locate(sigma, 0);
                let p: Vec<f64> = (0..spline.dof())
                    .map(|j| spline.at(i, j, sigma).q)
                    .collect();
                State::rest(&p)
            }
        }
    }
}

/// Samples over `total` seconds at `dt` (two more: at rest before and after), or an error when
/// they would be more than [`MAX_SAMPLES`] values of `d` joints.
pub(crate) fn sample_count(total: f64, dt: f64, d: usize, rate: f64) -> Result<usize> {
    let n = (total / dt - 1e-9).ceil() + 2.0;
    if !(n * d as f64 <= MAX_SAMPLES as f64) {
        return Err(Error::InvalidInput {
            what: "rate".into(),
            message: format!(
                "{rate} Hz over {total:.3} s would be {n:.0} samples of {d} joints, more than {MAX_SAMPLES} values: lower the rate, or raise the speed"
            ),
        });
    }
    Ok(n as usize)
}

/// Approach, plan and stop sampled every `dt`, checked against the limits: the inner error is
/// a limit the samples break (which tighter margins may cure), the outer one anything else.
fn assemble(
    spline: &Spline,
    timing: &Timing,
    limits: &MotionLimits,
    spec: &Resample,
    dt: f64,
    t0: f64,
) -> Result<Result<Resampled>> {
    let d = limits.dof();
    let duration = timing.duration(dt);
    let first = timing.state(spline, 0.0);
    let last = timing.state(spline, duration);
    let start = State::rest(spec.start.as_deref().unwrap_or(&first.p));
    let mut approach = Segment::between(&start, &first, limits, dt, "approach")?;
    let mut stop = Segment::between(&last, &State::rest(&last.p), limits, dt, "stop")?;
    // One period at rest before the approach and after the stop, so that the differences at
    // both ends are exactly 0.
    let plan_start = (approach.steps + 1) as f64 * dt;
    let plan_end = plan_start + duration;
    let total = plan_end + stop.steps as f64 * dt;
    let n = sample_count(total, dt, d, spec.rate)?;
    let mut out = vec![0.0; n * d];
    let (mut hint, mut interval) = (0, 0);
    for k in 0..n {
        let row = &mut out[k * d..(k + 1) * d];
        let tau = k as f64 * dt;
        if k <= approach.steps + 1 {
            approach.positions_at(tau - dt, row);
        } else if tau <= plan_end + 1e-9 * dt {
            let sigma = timing.sigma(tau - plan_start, dt, &mut hint);
            interval = spline.locate(sigma, interval);
            for (j, r) in row.iter_mut().enumerate() {
                *r = spline.at(interval, j, sigma).q;
            }
        } else {
            stop.positions_at(tau - plan_end, row);
        }
    }
    let (qd, qdd) = central_differences(&out, d, dt);
    let plan_time = |tau: f64| {
        (tau >= plan_start && tau - plan_start <= duration)
            .then(|| t0 + timing.sigma(tau - plan_start, dt, &mut 0))
    };
    if let Err(e) = check_output(&out, d, dt, limits, &plan_time) {
        return Ok(Err(e));
    }
    Ok(Ok(Resampled {
        dof: d,
        dt,
        t: (0..n).map(|k| k as f64 * dt).collect(),
        q: out,
        qd,
        qdd,
        plan_start,
        plan_end,
        plan_duration_nominal: duration,
        stretches: Vec::new(),
    }))
}

/// The velocities and accelerations, per sample, of the natural cubic spline through `q` (one
/// row of `d` values per time) at `times` (strictly increasing, at least two): the path
/// [`resample`] follows, at its samples (docs/METHOD.md 10.1).
pub fn path_rates(times: &[f64], q: &[f64], d: usize) -> Result<(Vec<f64>, Vec<f64>)> {
    let unbounded = MotionLimits {
        names: (0..d).map(|j| format!("joint {j}")).collect(),
        lower: vec![f64::NEG_INFINITY; d],
        upper: vec![f64::INFINITY; d],
        velocity: vec![f64::INFINITY; d],
        acceleration: vec![f64::INFINITY; d],
        jerk: vec![f64::INFINITY; d],
    };
    check_plan(times, q, &unbounded)?;
    let t0 = times[0];
    let knots: Vec<f64> = times.iter().map(|t| t - t0).collect();
    let spline = Spline::natural(&knots, q, d);
    let (mut v, mut a) = (Vec::with_capacity(q.len()), Vec::with_capacity(q.len()));
    for (n, &t) in knots.iter().enumerate() {
        let i = n.min(spline.intervals() - 1);
        for j in 0..d {
            let at = spline.at(i, j, t);
            v.push(at.d1);
            a.push(at.d2);
        }
    }
    Ok((v, a))
}

fn check_spec(spec: &Resample, limits: &MotionLimits) -> Result<()> {
    let invalid = |what: String, message: String| Err(Error::InvalidInput { what, message });
    if !(spec.rate > 0.0) || !spec.rate.is_finite() {
        return invalid(
            "rate".into(),
            format!("must be a finite number of Hz > 0, got {}", spec.rate),
        );
    }
    if spec.rate > MAX_RATE {
        return invalid(
            "rate".into(),
            format!(
                "{} Hz is above {MAX_RATE} Hz, where rounding the positions' third differences starts to weigh against jerk limits",
                spec.rate
            ),
        );
    }
    if let Speed::Factor(speed) = spec.speed
        && !(speed > 0.0 && speed <= 1.0)
    {
        return invalid(
            "speed".into(),
            format!("must be in (0, 1] or max, got {speed}"),
        );
    }
    if let Some(start) = &spec.start {
        if start.len() != limits.dof() {
            return invalid(
                "start".into(),
                format!("{} positions for {} joints", start.len(), limits.dof()),
            );
        }
        for (j, &p) in start.iter().enumerate() {
            if !p.is_finite() || p < limits.lower[j] || p > limits.upper[j] {
                return invalid(
                    format!("start.{}", limits.names[j]),
                    format!(
                        "{p} is outside the joint's limits [{}, {}]: the arm must be inside its limits to move",
                        limits.lower[j], limits.upper[j]
                    ),
                );
            }
        }
    }
    Ok(())
}

/// The path's samples: strictly increasing times, finite positions inside the limits.
fn check_plan(times: &[f64], q: &[f64], limits: &MotionLimits) -> Result<()> {
    let d = limits.dof();
    let invalid = |message: String| {
        Err(Error::InvalidInput {
            what: "plan".into(),
            message,
        })
    };
    if times.len() < 2 || q.len() != times.len() * d {
        return invalid(format!(
            "{} times and {} positions: at least two samples of {d} joints are needed",
            times.len(),
            q.len()
        ));
    }
    if let Some(n) = times.iter().position(|t| !t.is_finite()) {
        return invalid(format!(
            "time of sample {n} is {}, not a finite number",
            times[n]
        ));
    }
    // Strictly increasing, and at least a nanosecond apart from the first (the spline's knots
    // are the times less the first one).
    if let Some(w) = times
        .windows(2)
        .position(|w| !((w[1] - times[0]) - (w[0] - times[0]) >= MIN_SAMPLE_GAP))
    {
        return invalid(format!(
            "times must increase by at least 1 ns: sample {} at {} s follows {} s",
            w + 1,
            times[w + 1],
            times[w]
        ));
    }
    for (n, row) in q.chunks(d).enumerate() {
        for (j, &p) in row.iter().enumerate() {
            if !p.is_finite() || p < limits.lower[j] || p > limits.upper[j] {
                return invalid(format!(
                    "joint {} is at {p} at t = {} s, outside its limits [{}, {}]; resampling keeps the path, so the plan must keep them (ik.joint_limits = \"hard\")",
                    limits.names[j], times[n], limits.lower[j], limits.upper[j]
                ));
            }
        }
    }
    Ok(())
}

/// The path's state at output time `tau` of the time law.
fn plan_state(spline: &Spline, law: &TimeLaw, tau: f64) -> State {
    let phase = law.at(tau, &mut 0);
    let i = spline.locate(phase.sigma, 0);
    let mut s = State::rest(&[]);
    for j in 0..spline.dof() {
        let q = spline.at(i, j, phase.sigma);
        s.p.push(q.q);
        s.v.push(q.d1 * phase.rate);
        s.a.push(q.d2 * phase.rate * phase.rate + q.d1 * phase.d2);
    }
    s
}

/// Central differences of the rows of `q`, the arm at rest before the first and after the last.
fn central_differences(q: &[f64], d: usize, dt: f64) -> (Vec<f64>, Vec<f64>) {
    let n = q.len() / d;
    let (half_rate, rate2) = (0.5 / dt, 1.0 / (dt * dt));
    let (mut v, mut a) = (Vec::with_capacity(q.len()), Vec::with_capacity(q.len()));
    for k in 0..n {
        let (prev, next) = (k.saturating_sub(1), (k + 1).min(n - 1));
        for j in 0..d {
            let (qp, qk, qn) = (q[prev * d + j], q[k * d + j], q[next * d + j]);
            v.push((qn - qp) * half_rate);
            a.push((qn - 2.0 * qk + qp) * rate2);
        }
    }
    (v, a)
}

/// Every sample inside the position limits and every backward difference within its limit.
fn check_output(
    q: &[f64],
    d: usize,
    dt: f64,
    limits: &MotionLimits,
    plan_time: &dyn Fn(f64) -> Option<f64>,
) -> Result<()> {
    let n = q.len() / d;
    let rate = 1.0 / dt;
    // Per joint: the limit of each order and what may exceed it, the allowance for rounding the
    // positions to a few ulps; the joints run side by side (independent chains of products).
    let mut bounds = vec![[(0.0, 0.0); 3]; d];
    for (j, b) in bounds.iter_mut().enumerate() {
        let scale = (0..n).map(|k| q[k * d + j].abs()).fold(1.0f64, f64::max);
        let allowed = |limit: f64, order: i32| {
            limit * (1.0 + LIMIT_TOLERANCE) + 64.0 * f64::EPSILON * scale * rate.powi(order)
        };
        let (v, a, jerk) = (
            limits.cruise_velocity(j),
            limits.acceleration[j],
            limits.jerk[j],
        );
        *b = [
            (v, allowed(v, 1)),
            (a, allowed(a, 2)),
            (jerk, allowed(jerk, 3)),
        ];
    }
    let mut state = vec![(0.0, 0.0, 0.0); d];
    for (j, s) in state.iter_mut().enumerate() {
        s.0 = q[j];
    }
    // The two samples after the last one hold it (the arm at rest): the jerk of the stop's
    // end shows there.
    for k in 0..n + 2 {
        for j in 0..d {
            let p = q[k.min(n - 1) * d + j];
            let (p_prev, v_prev, a_prev) = state[j];
            let v = (p - p_prev) * rate;
            let a = (v - v_prev) * rate;
            let jerk = (a - a_prev) * rate;
            state[j] = (p, v, a);
            let b = &bounds[j];
            let inside = p >= limits.lower[j] && p <= limits.upper[j];
            if inside && v.abs() <= b[0].1 && a.abs() <= b[1].1 && jerk.abs() <= b[2].1 {
                continue;
            }
            let rates = [v.abs(), a.abs(), jerk.abs()];
            let (what, excess) = if !inside {
                ("position", (p - limits.upper[j]).max(limits.lower[j] - p))
            } else {
                let o = (0..3).find(|&o| !(rates[o] <= b[o].1)).unwrap_or(0);
                (["velocity", "acceleration", "jerk"][o], rates[o] - b[o].0)
            };
            let tau = k as f64 * dt;
            let plan_time = plan_time(tau)
                .map(|t| format!(" (plan time {t:.4} s)"))
                .unwrap_or_default();
            return Err(Error::InvalidInput {
                what: "plan".into(),
                message: format!(
                    "the resampled trajectory would exceed joint {}'s {what} limit by {excess:.3e} at t = {tau:.4} s{plan_time}; nothing is returned",
                    limits.names[j]
                ),
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests;
