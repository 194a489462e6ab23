//! The time law `σ(τ)` that runs the path at speed `s`, slowed down locally where the path at
//! that speed would break a limit (docs/METHOD.md 10.2).
//!
//! The rate `σ' = dσ/dτ` is `s` except in dips: a ramp from `s` down to `s f` over `w` seconds
//! (quintic smoothstep `S(x) = 6x⁵ - 15x⁴ + 10x³`, so `σ''` and `σ'''` are continuous), a core at
//! `s f`, and a ramp back. With `q(τ) = Q(σ(τ))`:
//! `q' = Q' σ'`, `q'' = Q'' σ'² + Q' σ''`, `q''' = Q''' σ'³ + 3 Q'' σ' σ'' + Q' σ'''`.

use super::MotionLimits;
use super::spline::Spline;

/// Where a dip may put its ramps: intervals whose acceleration and jerk at speed `s` use at most
/// this share of their limits, leaving the rest to the ramp's `Q' σ''` and `Q' σ'''` terms.
const RAMP_SHARE: f64 = 0.8;
/// `max |S'|` and `max |S''|` of the quintic smoothstep.
const S1_MAX: f64 = 1.875;
const S2_MAX: f64 = 5.773_502_691_896_258;

/// Which limit a dip holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Bound {
    /// The velocity limit (less the jerk margin `A²/J`).
    Velocity,
    /// The acceleration limit.
    Acceleration,
    /// The jerk limit.
    Jerk,
}

impl Bound {
    /// `velocity`, `acceleration` or `jerk`.
    pub fn name(self) -> &'static str {
        match self {
            Bound::Velocity => "velocity",
            Bound::Acceleration => "acceleration",
            Bound::Jerk => "jerk",
        }
    }
}

/// How much of each limit an interval of the path uses at speed `s`, and the factor on `s` that
/// brings it within them.
#[derive(Debug, Clone, Copy)]
struct Usage {
    /// max over joints of `s² max|Q''| / A` and `s³ |Q'''| / J`.
    hot: f64,
    /// The largest rate factor `<= 1` that holds every limit on the interval.
    factor: f64,
    bound: Bound,
    joint: usize,
}

fn usage(maxima: &[[f64; 3]], limits: &MotionLimits, s: f64, i: usize) -> Usage {
    let mut u = Usage {
        hot: 0.0,
        factor: 1.0,
        bound: Bound::Velocity,
        joint: 0,
    };
    let d = limits.dof();
    for j in 0..d {
        let [d1, d2, d3] = maxima[i * d + j];
        let uses = [
            (s * d1 / limits.cruise_velocity(j), 1.0, Bound::Velocity),
            (
                s * s * d2 / limits.acceleration[j],
                0.5,
                Bound::Acceleration,
            ),
            (s * s * s * d3 / limits.jerk[j], 1.0 / 3.0, Bound::Jerk),
        ];
        for (k, &(used, power, bound)) in uses.iter().enumerate() {
            if k > 0 {
                u.hot = u.hot.max(used);
            }
            if used > 1.0 {
                let f = used.powf(-power);
                if f < u.factor {
                    (u.factor, u.bound, u.joint) = (f, bound, j);
                }
            }
        }
    }
    u
}

/// A stretch of the path run slower than `s`: its core `[lo, hi]` in plan time at `s * factor`,
/// entered and left over ramps of `w_in` and `w_out` seconds (0 at the path's ends).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Dip {
    pub(crate) lo: f64,
    pub(crate) hi: f64,
    pub(crate) factor: f64,
    pub(crate) bound: Bound,
    pub(crate) joint: usize,
    w_in: f64,
    w_out: f64,
}

/// The dips the path needs at speed `s`, in order and apart.
pub(crate) fn dips(spline: &Spline, limits: &MotionLimits, s: f64) -> Vec<Dip> {
    let n = spline.intervals();
    let d = limits.dof();
    // Per interval and joint the largest |Q'|, |Q''|, |Q'''|; and per joint over the path.
    let maxima: Vec<[f64; 3]> = (0..n * d)
        .map(|k| spline.interval_max(k / d, k % d))
        .collect();
    let mut whole = vec![[0.0f64; 3]; d];
    for (k, m) in maxima.iter().enumerate() {
        for (w, v) in whole[k % d].iter_mut().zip(m) {
            *w = w.max(*v);
        }
    }
    let path = Maxima {
        per_interval: &maxima,
        whole: &whole,
    };
    let uses: Vec<Usage> = (0..n).map(|i| usage(&maxima, limits, s, i)).collect();
    // Cores as runs of intervals [a, b) that break a limit at speed s.
    let mut cores: Vec<(usize, usize)> = Vec::new();
    for i in 0..n {
        if uses[i].factor < 1.0 {
            match cores.last_mut() {
                Some(c) if c.1 == i => c.1 = i + 1,
                _ => cores.push((i, i + 1)),
            }
        }
    }
    // Grow the cores until every ramp lies on cool intervals and no two ramps overlap.
    loop {
        let placed: Vec<Dip> = cores
            .iter()
            .map(|&c| place(spline, &path, limits, s, &uses, c))
            .collect();
        let mut changed = false;
        let mut grown: Vec<(usize, usize)> = Vec::new();
        for (k, (&(a, b), dip)) in cores.iter().zip(&placed).enumerate() {
            let (ramp_in, ramp_out) = (
                dip.lo - ramp_length(s, dip.factor, dip.w_in),
                dip.hi + ramp_length(s, dip.factor, dip.w_out),
            );
            // The first hot interval a ramp would cross joins the core, and a ramp that would
            // pass the path's end is dropped: the core runs to the end.
            let mut a2 = (0..a)
                .find(|&i| spline.knot(i + 1) > ramp_in && uses[i].hot > RAMP_SHARE)
                .unwrap_or(a);
            let mut b2 = (b..n)
                .rev()
                .find(|&i| spline.knot(i) < ramp_out && uses[i].hot > RAMP_SHARE)
                .map_or(b, |i| i + 1);
            if a2 > 0 && ramp_in <= spline.knot(0) {
                a2 = 0;
            }
            if b2 < n && ramp_out >= spline.end() {
                b2 = n;
            }
            // Merge with the previous core when their ramps would overlap.
            if let (Some(prev), Some(prev_dip)) =
                (grown.last_mut(), k.checked_sub(1).map(|p| placed[p]))
            {
                let prev_end =
                    spline.knot(prev.1) + ramp_length(s, prev_dip.factor, prev_dip.w_out);
                if prev_end >= spline.knot(a2) - ramp_length(s, dip.factor, dip.w_in) {
                    prev.1 = prev.1.max(b2);
                    changed = true;
                    continue;
                }
            }
            changed |= (a2, b2) != (a, b);
            grown.push((a2, b2));
        }
        if !changed {
            return placed;
        }
        cores = grown;
    }
}

/// σ covered by a ramp between `s` and `s f` of `w` seconds.
fn ramp_length(s: f64, f: f64, w: f64) -> f64 {
    s * w * (1.0 + f) / 2.0
}

/// The path's derivative maxima: per interval and joint (interval-major), and per joint.
struct Maxima<'a> {
    per_interval: &'a [[f64; 3]],
    whole: &'a [[f64; 3]],
}

/// The dip of core `[a, b)`: its factor, its binding limit and ramps long enough that their
/// `Q' σ''` and `Q' σ'''` terms stay within the share of the limits the ramp's intervals leave.
fn place(
    spline: &Spline,
    path: &Maxima<'_>,
    limits: &MotionLimits,
    s: f64,
    uses: &[Usage],
    (a, b): (usize, usize),
) -> Dip {
    let worst = uses[a..b]
        .iter()
        .min_by(|x, y| x.factor.total_cmp(&y.factor))
        .copied()
        .unwrap_or(uses[a]);
    // Keep a hair below the factor that meets the limit exactly, for rounding.
    let factor = worst.factor * (1.0 - 1e-9);
    let (n, d) = (spline.intervals(), limits.dof());
    let (lo, hi) = (spline.knot(a), spline.knot(b));
    let width = |joint_max: &dyn Fn(usize) -> (f64, f64)| {
        (0..d)
            .map(|j| {
                let (d1, d2) = joint_max(j);
                ramp_width(
                    s,
                    1.0 - factor,
                    d1,
                    d2,
                    limits.acceleration[j],
                    limits.jerk[j],
                )
            })
            .fold(0.0, f64::max)
    };
    // A first width from the whole path's maxima, then from those of the intervals it covers
    // (fewer, so no larger maxima: the second width is no longer and covers no more).
    let w0 = width(&|j| (path.whole[j][0], path.whole[j][1]));
    let reach = ramp_length(s, factor, w0);
    let side = |covered: std::ops::Range<usize>| -> f64 {
        if covered.is_empty() {
            return w0;
        }
        let local = |j: usize| {
            covered.clone().fold((0.0f64, 0.0f64), |(d1, d2), i| {
                let m = path.per_interval[i * d + j];
                (d1.max(m[0]), d2.max(m[1]))
            })
        };
        width(&local).min(w0)
    };
    let before = (0..a)
        .rev()
        .find(|&i| spline.knot(i) <= lo - reach)
        .unwrap_or(0)..a;
    let after_end = (b..n).find(|&i| spline.knot(i) >= hi + reach).unwrap_or(n);
    Dip {
        lo,
        hi,
        factor,
        bound: worst.bound,
        joint: worst.joint,
        w_in: if a > 0 { side(before) } else { 0.0 },
        w_out: if b < n {
            side(b..after_end.max(b + 1))
        } else {
            0.0
        },
    }
}

/// The shortest ramp from `s` to `s (1 - delta)` whose cross terms stay within `1 - RAMP_SHARE`
/// of joint `j`'s acceleration `acc` and jerk `jerk`, where `|Q'| <= d1` and `|Q''| <= d2`.
fn ramp_width(s: f64, delta: f64, d1: f64, d2: f64, acc: f64, jerk: f64) -> f64 {
    let budget = 1.0 - RAMP_SHARE;
    // q'' cross term: |Q'| s delta S1 / w <= budget A.
    let w_acc = S1_MAX * d1 * s * delta / (budget * acc);
    // q''' cross terms: 3 |Q''| s² delta S1 / w + |Q'| s delta S2 / w² <= budget J.
    let (qa, qb) = (d1 * s * delta * S2_MAX, 3.0 * d2 * s * s * delta * S1_MAX);
    let c = budget * jerk;
    let w_jerk = if !c.is_finite() || (qa == 0.0 && qb == 0.0) {
        0.0
    } else {
        // qa x² + qb x - c = 0 for x = 1 / w.
        let x = 2.0 * c / (qb + (qb * qb + 4.0 * qa * c).sqrt());
        1.0 / x
    };
    w_acc.max(w_jerk)
}

/// One piece of the time law: the rate goes from `r0` to `r1` over `w` seconds (constant when
/// equal), starting at output time `tau0` and path time `sigma0`.
#[derive(Debug, Clone, Copy)]
struct Piece {
    tau0: f64,
    sigma0: f64,
    w: f64,
    r0: f64,
    r1: f64,
}

/// `σ(τ)` and its derivatives: the path time at output time `τ` (from the path's start).
#[derive(Debug, Clone)]
pub(crate) struct TimeLaw {
    pieces: Vec<Piece>,
    end: f64,
    duration: f64,
}

/// `σ`, `σ'`, `σ''`, `σ'''` at one output time.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Phase {
    pub(crate) sigma: f64,
    pub(crate) rate: f64,
    pub(crate) d2: f64,
    /// Read by the tests' dense check of the continuous jerk.
    #[cfg_attr(not(test), allow(dead_code))]
    pub(crate) d3: f64,
}

impl TimeLaw {
    /// The law at speed `s` through `dips` (from [`dips`]) over the path `[0, end]`.
    pub(crate) fn new(s: f64, end: f64, dips: &[Dip]) -> TimeLaw {
        let mut law = TimeLaw {
            pieces: Vec::new(),
            end,
            duration: 0.0,
        };
        let mut sigma = 0.0;
        for d in dips {
            let slow = s * d.factor;
            let ramp_start = d.lo - ramp_length(s, d.factor, d.w_in);
            law.hold(&mut sigma, ramp_start, s);
            law.ramp(&mut sigma, s, slow, d.w_in);
            law.hold(&mut sigma, d.hi, slow);
            law.ramp(&mut sigma, slow, s, d.w_out);
        }
        law.hold(&mut sigma, end, s);
        law
    }

    fn hold(&mut self, sigma: &mut f64, to: f64, rate: f64) {
        if to > *sigma {
            self.push(*sigma, (to - *sigma) / rate, rate, rate);
            *sigma = to;
        }
    }

    fn ramp(&mut self, sigma: &mut f64, r0: f64, r1: f64, w: f64) {
        if w > 0.0 {
            self.push(*sigma, w, r0, r1);
            *sigma += w * (r0 + r1) / 2.0;
        }
    }

    fn push(&mut self, sigma0: f64, w: f64, r0: f64, r1: f64) {
        self.pieces.push(Piece {
            tau0: self.duration,
            sigma0,
            w,
            r0,
            r1,
        });
        self.duration += w;
    }

    /// The law's duration (output seconds from the path's start to its end).
    pub(crate) fn duration(&self) -> f64 {
        self.duration
    }

    /// The output time at which the law reaches path time `sigma` (for reports).
    pub(crate) fn time_at(&self, sigma: f64) -> f64 {
        let Some(p) = self.pieces.iter().rev().find(|p| p.sigma0 <= sigma) else {
            return 0.0;
        };
        if p.r0 == p.r1 {
            return p.tau0 + (sigma - p.sigma0) / p.r0;
        }
        // Bisection on the ramp (reports only).
        let (mut lo, mut hi) = (0.0, p.w);
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if self.eval(p, mid).sigma < sigma {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        p.tau0 + 0.5 * (lo + hi)
    }

    /// The phase at output time `tau`, with `hint` the piece of the previous call.
    pub(crate) fn at(&self, tau: f64, hint: &mut usize) -> Phase {
        let last = self.pieces.len().saturating_sub(1);
        while *hint < last && tau >= self.pieces[*hint + 1].tau0 {
            *hint += 1;
        }
        match self.pieces.get(*hint) {
            Some(p) if tau < p.tau0 + p.w => self.eval(p, (tau - p.tau0).max(0.0)),
            Some(p) => Phase {
                sigma: self.end,
                rate: p.r1,
                d2: 0.0,
                d3: 0.0,
            },
            None => Phase {
                sigma: self.end,
                rate: 0.0,
                d2: 0.0,
                d3: 0.0,
            },
        }
    }

    fn eval(&self, p: &Piece, u: f64) -> Phase {
        if p.r0 == p.r1 {
            return Phase {
                sigma: (p.sigma0 + p.r0 * u).min(self.end),
                rate: p.r0,
                d2: 0.0,
                d3: 0.0,
            };
        }
        let (x, dr) = (u / p.w, p.r1 - p.r0);
        let s = x * x * x * (10.0 + x * (-15.0 + 6.0 * x));
        let s1 = 30.0 * x * x * (1.0 + x * (-2.0 + x));
        let s2 = 60.0 * x * (1.0 + x * (-3.0 + 2.0 * x));
        let integral = x * x * x * x * (2.5 + x * (-3.0 + x));
        Phase {
            sigma: (p.sigma0 + p.r0 * u + dr * p.w * integral).min(self.end),
            rate: p.r0 + dr * s,
            d2: dr * s1 / p.w,
            d3: dr * s2 / (p.w * p.w),
        }
    }
}
