//! The command filter of the executor (docs/METHOD.md 11.3): per joint, a state `(p, v, a)`
//! driven by one constant jerk per control period, chosen as close as possible to what the
//! tracker asks for among the jerks after which the joint can still brake without breaking a
//! limit.
//!
//! Over a period of length `h` with jerk `j` from `(p, v, a)`:
//! `a(τ) = a + j τ`, `v(τ) = v + a τ + j τ²/2`, `p(τ) = p + v τ + a τ²/2 + j τ³/6`. The limits
//! hold for every τ, not only at the samples, so the samples' backward differences (means of
//! the continuous quantities over one, two and three periods) hold them too.
//!
//! A jerk is *admissible* when, over the period and after it under the hardest braking at half
//! the jerk limit (`-J/2` until the deceleration that stops exactly, at most `A`, then `+J/2`
//! to rest), the
//! position stays in `[lower, upper]`, the velocity in `[-V, V]` and the acceleration in
//! `[-A, A]`. Every limit above the state grows with `j` and every one below shrinks, so the
//! admissible jerks form an interval `[j_lo, j_hi]`; the filter clamps the tracker's jerk into it
//! (bisection on each bound, only when the tracker's jerk is not admissible).

/// One joint's limits as the filter uses them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct AxisLimits {
    pub(crate) lower: f64,
    pub(crate) upper: f64,
    pub(crate) velocity: f64,
    pub(crate) acceleration: f64,
    /// Finite: without a jerk limit, `4 A / h` (the acceleration may cross its range in half a
    /// period).
    pub(crate) jerk: f64,
    /// How far before a position limit the braking that defines a safe state stops (see
    /// [`AxisLimits::new`]).
    pub(crate) room: f64,
    /// The control period h.
    pub(crate) period: f64,
}

/// Bisection steps on a jerk bound: the interval `2 J` shrinks below `2 J 2^-48` (for J = 1e4,
/// 7e-11 rad/s³).
const BISECTION_STEPS: usize = 48;

/// The share of the jerk limit the braking that defines a safe state assumes: the rest lets
/// one constant jerk per period follow a braking whose switches fall inside a period.
const BRAKE_JERK_SHARE: f64 = 0.5;

/// The relative margin the filter keeps inside every limit, so that rounding of the states and
/// of the samples' differences stays within the limit.
const MARGIN: f64 = 1e-10;

impl AxisLimits {
    /// One joint's limits at control period `h` (`jerk` infinite for none). A braking followed
    /// with one constant jerk per period falls behind the continuous one by at most
    /// `J h² / 8` in velocity at each of its two switches, over at most `V / A + 2 A / J`
    /// seconds; the braking that defines a safe state stops twice that short of the limit.
    pub(crate) fn new(
        lower: f64,
        upper: f64,
        velocity: f64,
        acceleration: f64,
        jerk: f64,
        h: f64,
    ) -> Self {
        // Above 4 A / h the acceleration could cross its range in half a period: no jerk limit
        // binds then, and the filter uses that much at most.
        let jerk = jerk.min(4.0 * acceleration / h);
        let braking = velocity / acceleration + 2.0 * acceleration / jerk;
        AxisLimits {
            lower,
            upper,
            velocity,
            acceleration,
            jerk,
            room: 2.0 * 2.0 * jerk * h * h / 8.0 * braking,
            period: h,
        }
    }

    /// The limits shrunk by [`MARGIN`] (positions by the margin of their range).
    pub(crate) fn shrunk(self) -> AxisLimits {
        // A joint without position limits (a continuous joint) keeps its infinite ones.
        let range = self.upper - self.lower;
        let room = if range.is_finite() {
            range * MARGIN
        } else {
            0.0
        };
        AxisLimits {
            lower: self.lower + room,
            upper: self.upper - room,
            velocity: self.velocity * (1.0 - MARGIN),
            acceleration: self.acceleration * (1.0 - MARGIN),
            jerk: self.jerk * (1.0 - MARGIN),
            room: self.room,
            period: self.period,
        }
    }

    /// The same limits seen with positions, velocities and accelerations negated.
    fn mirrored(self) -> AxisLimits {
        AxisLimits {
            lower: -self.upper,
            upper: -self.lower,
            ..self
        }
    }
}

/// A joint's continuous state at a period boundary.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(crate) struct AxisState {
    pub(crate) p: f64,
    pub(crate) v: f64,
    pub(crate) a: f64,
}

impl AxisState {
    /// The state `h` later under jerk `j`.
    #[inline]
    pub(crate) fn advance(self, j: f64, h: f64) -> AxisState {
        AxisState {
            p: self.p + h * (self.v + h * (0.5 * self.a + h * j / 6.0)),
            v: self.v + h * (self.a + 0.5 * h * j),
            a: self.a + h * j,
        }
    }

    fn mirrored(self) -> AxisState {
        AxisState {
            p: -self.p,
            v: -self.v,
            a: -self.a,
        }
    }

    /// Whether the state is inside the limits and can brake with the room to spare (the
    /// invariant the filter keeps, and what a start needs).
    pub(crate) fn is_safe(self, lim: &AxisLimits) -> bool {
        upper_safe(self, lim) && upper_safe(self.mirrored(), &lim.mirrored())
    }
}

/// How far above the current position the hardest braking from `(v, a)` still goes (>= 0).
fn rise(v: f64, a: f64, lim: &AxisLimits) -> f64 {
    let (jm, am) = (lim.jerk * BRAKE_JERK_SHARE, lim.acceleration);
    // The velocity the state would peak at if braking started now.
    let peak = if a > 0.0 { v + a * a / (2.0 * jm) } else { v };
    if peak <= 0.0 {
        return 0.0;
    }
    if a < 0.0 && v < a * a / (2.0 * jm) {
        // Already braking harder than needed: releasing at +J stops it at τ.
        let tau = (-a - (a * a - 2.0 * jm * v).max(0.0).sqrt()) / jm;
        return (v * tau + a * tau * tau / 2.0 + jm * tau * tau * tau / 6.0).max(0.0);
    }
    // -J from a to a1 (<= min(a, 0)), hold a1, +J from a1 to 0, ending at rest.
    let mut a1 = -(jm * v + a * a / 2.0).max(0.0).sqrt();
    let mut t2 = 0.0;
    if a1 < -am {
        a1 = -am;
        t2 = ((v + a * a / (2.0 * jm) - am * am / jm) / am).max(0.0);
    }
    let t1 = ((a - a1) / jm).max(0.0);
    let t3 = -a1 / jm;
    let d1 = v * t1 + a * t1 * t1 / 2.0 - jm * t1 * t1 * t1 / 6.0;
    let v1 = v + a * t1 - jm * t1 * t1 / 2.0;
    let d2 = v1 * t2 + a1 * t2 * t2 / 2.0;
    let v2 = v1 + a1 * t2;
    let d3 = v2 * t3 + a1 * t3 * t3 / 2.0 + jm * t3 * t3 * t3 / 6.0;
    (d1 + d2 + d3).max(0.0)
}

/// Whether a state at a period boundary respects the upper limits now and under the hardest
/// braking after it.
#[inline]
fn upper_safe(s: AxisState, lim: &AxisLimits) -> bool {
    if s.a > lim.acceleration || s.v > lim.velocity || s.p > lim.upper {
        return false;
    }
    // The velocity peak of braking at J_b, plus the half period `a h / 2` that one constant
    // jerk per period needs to release the last of the acceleration (`j = -a / h` stays
    // admissible on the envelope, so the joint rides it without chattering).
    if s.a > 0.0
        && s.v + s.a * s.a / (2.0 * lim.jerk * BRAKE_JERK_SHARE) + s.a * lim.period / 2.0
            > lim.velocity
    {
        return false;
    }
    s.p + rise(s.v, s.a, lim) + lim.room <= lim.upper
}

/// Whether jerk `j` over one period from `s` keeps the upper limits within the period and
/// leaves a state that can brake.
fn upper_admissible(s: AxisState, j: f64, h: f64, lim: &AxisLimits) -> bool {
    let end = s.advance(j, h);
    if !upper_safe(end, lim) {
        return false;
    }
    // Inside the period: the velocity peaks where a crosses 0, the position where v does.
    if s.a > 0.0 && end.a < 0.0 {
        let tau = -s.a / j;
        if s.v + s.a * tau + j * tau * tau / 2.0 > lim.velocity {
            return false;
        }
    }
    // The position's extrema inside the period: every root of v(τ) = v + a τ + j τ²/2 in
    // (0, h).
    let p_at = |tau: f64| s.p + tau * (s.v + tau * (s.a / 2.0 + tau * j / 6.0));
    for tau in velocity_roots(s.v, s.a, j) {
        if tau > 0.0 && tau < h && p_at(tau) > lim.upper {
            return false;
        }
    }
    true
}

/// The real roots of `v + a τ + j τ²/2` (NaN for none).
fn velocity_roots(v: f64, a: f64, j: f64) -> [f64; 2] {
    if j == 0.0 {
        return [if a != 0.0 { -v / a } else { f64::NAN }, f64::NAN];
    }
    let disc = a * a - 2.0 * j * v;
    if disc < 0.0 {
        return [f64::NAN; 2];
    }
    let r = disc.sqrt();
    [(-a - r) / j, (-a + r) / j]
}

/// The largest admissible jerk for the upper limits in `[-J, J]`, None when none is.
fn upper_bound(s: AxisState, h: f64, lim: &AxisLimits) -> Option<f64> {
    let jm = lim.jerk;
    if upper_admissible(s, jm, h, lim) {
        return Some(jm);
    }
    let (mut lo, mut hi) = (-jm, jm);
    if !upper_admissible(s, lo, h, lim) {
        return None;
    }
    for _ in 0..BISECTION_STEPS {
        let mid = 0.5 * (lo + hi);
        if upper_admissible(s, mid, h, lim) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Some(lo)
}

/// The velocities a tracker should ask for at position `p`: toward either limit at most the
/// speed from which braking at a quarter of `A` stops [`ENVELOPE_ROOM`] short of where the
/// safe set ends, and near that point at most the distance over [`ENVELOPE_TIME`] (a first-order
/// approach instead of the square root's infinite slope); and `V`. Asked for inside it, the
/// filter's bound on the jerk rarely binds near a position limit, so a joint pushed against one
/// comes to rest instead of riding the bound.
pub(crate) fn velocity_envelope(p: f64, lim: &AxisLimits) -> (f64, f64) {
    let a = lim.acceleration / 4.0;
    let speed = |d: f64| {
        let d = (d - lim.room * ENVELOPE_ROOM).max(0.0);
        (2.0 * a * d)
            .sqrt()
            .min(d / ENVELOPE_TIME)
            .min(lim.velocity)
    };
    (
        -speed(p - lim.lower - lim.room),
        speed(lim.upper - lim.room - p),
    )
}

/// How far before the safe set's end, in units of [`AxisLimits::room`], the velocity envelope
/// stops a joint.
const ENVELOPE_ROOM: f64 = 1.0;

/// The time constant of the velocity envelope's last approach to its stop (s).
const ENVELOPE_TIME: f64 = 0.02;

/// What one period of the filter did to a joint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Clamp {
    /// The tracker's jerk was admissible.
    Free,
    /// It was moved to the edge of the admissible interval.
    Limited,
}

/// The jerk to apply from `s`: `wanted` clamped into the admissible interval (and `[-J, J]`;
/// a wanted jerk that is not finite counts as 0).
pub(crate) fn admissible_jerk(s: AxisState, wanted: f64, h: f64, lim: &AxisLimits) -> (f64, Clamp) {
    let jm = lim.jerk;
    let wanted = if wanted.is_finite() { wanted } else { 0.0 };
    let j = wanted.clamp(-jm, jm);
    let mirror = lim.mirrored();
    let up = upper_admissible(s, j, h, lim);
    let down = upper_admissible(s.mirrored(), -j, h, &mirror);
    if up && down && j == wanted {
        return (j, Clamp::Free);
    }
    if up && down {
        return (j, Clamp::Limited);
    }
    let hi = upper_bound(s, h, lim);
    let lo = upper_bound(s.mirrored(), h, &mirror).map(|b| -b);
    // The jerks that keep the acceleration inside its limits over the period.
    let (box_lo, box_hi) = (
        ((-lim.acceleration - s.a) / h).max(-jm),
        ((lim.acceleration - s.a) / h).min(jm),
    );
    let j = match (lo, hi) {
        (Some(lo), Some(hi)) if lo <= hi => j.clamp(lo, hi),
        // Both sides admit jerks, but the intervals miss each other by rounding: the middle.
        (Some(lo), Some(hi)) => (0.5 * (lo + hi)).clamp(box_lo, box_hi),
        // Only the upper side is in danger: brake it as hard as the lower side allows.
        (Some(lo), None) => lo.clamp(box_lo, box_hi),
        (None, Some(hi)) => hi.clamp(box_lo, box_hi),
        (None, None) => 0.5 * (box_lo + box_hi),
    };
    (j, Clamp::Limited)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn panda() -> AxisLimits {
        AxisLimits::new(-2.8973, 2.8973, 2.175, 15.0, 7500.0, 1e-3)
    }

    /// Runs the filter from `s` with the tracker asking for `wanted(k, state)`, checking every
    /// sample's backward differences against the (unshrunk) limits.
    fn run(
        lim: AxisLimits,
        s0: AxisState,
        steps: usize,
        wanted: impl Fn(usize, AxisState) -> f64,
    ) -> Vec<AxisState> {
        let h = lim.period;
        let mut states = Vec::with_capacity(steps);
        let inner = lim.shrunk();
        let mut s = s0;
        let mut p = vec![s.p - 2.0 * h * s.v, s.p - h * s.v, s.p];
        for k in 0..steps {
            let (j, _) = admissible_jerk(s, wanted(k, s), h, &inner);
            s = s.advance(j, h);
            let hard = AxisLimits { room: 0.0, ..lim };
            assert!(s.is_safe(&hard), "step {k}: {s:?}");
            p.push(s.p);
            states.push(s);
        }
        let tol = 1e-9;
        for k in 3..p.len() {
            let v = (p[k] - p[k - 1]) / h;
            let v1 = (p[k - 1] - p[k - 2]) / h;
            let v2 = (p[k - 2] - p[k - 3]) / h;
            let a = (v - v1) / h;
            let a1 = (v1 - v2) / h;
            assert!(
                p[k] <= lim.upper + tol && p[k] >= lim.lower - tol,
                "p {k} {}",
                p[k]
            );
            assert!(v.abs() <= lim.velocity * (1.0 + tol), "v {k} {v}");
            if k > 3 {
                assert!(a.abs() <= lim.acceleration * (1.0 + tol), "a {k} {a}");
                let jerk = (a - a1) / h;
                if k > 4 {
                    assert!(jerk.abs() <= lim.jerk * (1.0 + 1e-6), "j {k} {jerk}");
                }
            }
        }
        states
    }

    #[test]
    fn a_tracker_pushing_into_every_limit_is_held_at_each() {
        // Full jerk up forever: the joint accelerates, cruises at V, and brakes onto the upper
        // limit without passing it.
        run(panda(), AxisState::default(), 6000, |_, _| 1e9);
        run(panda(), AxisState::default(), 6000, |_, _| -1e9);
        // A bang-bang tracker flipping every 37 periods.
        run(
            panda(),
            AxisState {
                p: 2.8,
                ..Default::default()
            },
            6000,
            |k, _| {
                if (k / 37) % 2 == 0 { 1e9 } else { -1e9 }
            },
        );
    }

    #[test]
    fn the_hardest_braking_stops_where_rise_says() {
        // An independent bang-bang brake simulated finely: release (+J) as soon as releasing
        // stops the joint, else brake harder (-J) down to -A, else hold.
        let lim = panda();
        let cases = [
            (2.0, 10.0),
            (1.0, -14.0),
            (0.3, -15.0),
            (2.1, 0.0),
            (0.01, -15.0),
            (-0.5, 15.0),
            (-0.005, 15.0),
        ];
        for &(v, a) in &cases {
            let h = 1e-6;
            let mut s = AxisState { p: 0.0, v, a };
            let mut top = 0.0f64;
            for _ in 0..2_000_000 {
                if s.v <= 0.0 && s.a <= 0.0 {
                    break;
                }
                let jb = lim.jerk * BRAKE_JERK_SHARE;
                let j = if s.a < 0.0 && s.v - s.a * s.a / (2.0 * jb) <= 0.0 {
                    jb
                } else {
                    // Down to -A exactly, then hold.
                    ((-lim.acceleration - s.a) / h).max(-jb)
                };
                s = s.advance(j, h);
                top = top.max(s.p);
            }
            let r = rise(v, a, &AxisLimits { room: 0.0, ..lim });
            assert!(
                (r - top).abs() < 1e-5 * (1.0 + r),
                "v {v} a {a}: rise {r} simulated {top}"
            );
        }
    }

    #[test]
    fn without_a_jerk_limit_the_filter_still_stops_at_the_limits() {
        let lim = AxisLimits::new(-2.8973, 2.8973, 2.175, 15.0, f64::INFINITY, 1e-3);
        run(lim, AxisState::default(), 4000, |_, _| 1e12);
    }

    #[test]
    fn random_trackers_never_break_a_limit() {
        use rand::{RngExt, SeedableRng};
        let mut limits = Vec::new();
        for h in [1e-3, 1e-2, 2e-2] {
            limits.push(AxisLimits::new(-2.8973, 2.8973, 2.175, 15.0, 7500.0, h));
            limits.push(AxisLimits::new(-0.5, 0.4, 1.0, 5.0, 200.0, h));
            limits.push(AxisLimits::new(-1.0, 1.0, 3.0, 40.0, f64::INFINITY, h));
        }
        for (n, lim) in limits.into_iter().enumerate() {
            for seed in 0..40u64 {
                let mut rng = rand::rngs::StdRng::seed_from_u64(seed + 100 * n as u64);
                let wants: Vec<f64> = (0..200)
                    .map(|_| rng.random_range(-3.0..3.0) * lim.jerk)
                    .collect();
                let hold = rng.random_range(1..60);
                run(lim, AxisState::default(), 1500, move |k, _| {
                    wants[(k / hold) % wants.len()]
                });
            }
        }
    }

    #[test]
    fn a_tracker_held_at_a_limit_comes_to_rest_there_without_chattering() {
        // A velocity tracker asking for 1 % over the velocity limit, then one pushing past the
        // upper position limit inside the velocity envelope (as the executor's does): both
        // settle, the acceleration dying out instead of cycling.
        for h in [1e-3, 1e-2] {
            let lim = AxisLimits::new(-2.8973, 2.8973, 2.175, 15.0, 7500.0, h);
            let (kv, ka) = (0.2 / (h * h), 0.9 / h);
            let states = run(
                lim,
                AxisState {
                    p: -2.8,
                    ..Default::default()
                },
                (2.0 / h) as usize,
                |_, s| kv * (1.01 * 2.175 - s.v) - ka * s.a,
            );
            let tail = &states[states.len() * 3 / 4..];
            let (cruise_a, cruise_v) = tail
                .iter()
                .fold((0.0f64, 0.0f64), |m, s| (m.0.max(s.a.abs()), m.1.max(s.v)));
            // Cruising or already braking for the far limit: no cycling either way.
            assert!(
                cruise_a < 1e-6 * 15.0 || cruise_v < 2.175 * 0.999,
                "h {h}: |a| up to {cruise_a}"
            );
            let inner = lim.shrunk();
            let states = run(
                lim,
                AxisState {
                    p: 2.5,
                    ..Default::default()
                },
                (3.0 / h) as usize,
                |_, s| {
                    let (lo, hi) = velocity_envelope(s.p, &inner);
                    kv * (0.3f64.clamp(lo, hi) - s.v) - ka * s.a
                },
            );
            let last = states.last().unwrap();
            let tail_a = states[states.len() * 3 / 4..]
                .iter()
                .map(|s| s.a.abs())
                .fold(0.0, f64::max);
            assert!(
                last.v.abs() < 1e-6 && tail_a < 1e-3,
                "h {h}: at the limit {last:?}, |a| up to {tail_a}"
            );
            // It stops where the envelope ends: two rooms before the limit (0.6 mrad at 1 kHz).
            let short = 2.8973 - last.p;
            assert!(
                short < 2.2 * lim.room,
                "h {h}: stopped {short} short (room {})",
                lim.room
            );
        }
    }

    #[test]
    fn a_joint_without_position_limits_moves() {
        let lim = AxisLimits::new(f64::NEG_INFINITY, f64::INFINITY, 2.0, 10.0, 500.0, 1e-3);
        assert!(AxisState::default().is_safe(&lim.shrunk()));
        let states = run(lim, AxisState::default(), 3000, |_, _| 1e9);
        assert!(states.last().unwrap().p > 3.0);
    }
}
