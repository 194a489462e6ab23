//! Running a plan against a live state, one control period at a time (docs/METHOD.md 11).
//!
//! An [`Executor`] is built from a [`PlanResult`] and a control rate. [`Executor::start`] takes
//! the measured posture and joins the plan's first state by a time-optimal jerk-limited
//! approach (Ruckig, as [`crate::motion`]'s); every [`Executor::step`] then takes the measured
//! posture and returns the next command `(q, qd, qdd)`:
//!
//! 1. the phase `s` (plan time) advances by `σ h`, `σ` the speed ([`Executor::set_speed`],
//!    changed at a bounded rate);
//! 2. the null-space IK step of the plan at the measured posture `q̂`: the joint velocity
//!    `u = J⁺ (Δx_ref / h + k_x e) + P_N (σ Θ' Φ(s') + k_q (q*(s') - q̂))` toward the blended
//!    reference (positions, and orientations for pose plans) with the optimized null-space
//!    motion Θ, `e` the hand's error at `q̂`, `q*` the plan's posture and `s' = s + σ h`;
//! 3. a per-joint filter tracks `u` with one constant jerk per period, clamped to the jerks
//!    after which the joint can still brake inside its position, velocity, acceleration and
//!    jerk limits: the commands are continuous in velocity and acceleration and every limit
//!    holds at every instant, so on the samples too.
//!
//! After the plan's end the feedback fades and the commands come to rest; then
//! [`Executor::done`]. When an object moves, [`Executor::set_frame`] hands the new frame pose
//! to a background thread that reproduces the task's reference for it and blends the plan
//! again; the result is swapped in at a step boundary and blended in over
//! `executor.frame_blend_time`. `step` never waits for it, takes no lock the background work
//! holds for long (a `try_lock` on the hand-over slot) and allocates nothing after `start`.
//!
//! ```no_run
//! # fn robot_posture() -> Vec<f64> { vec![0.0; 7] }
//! # fn send(_: &[f64]) {}
//! use taskseq_core::execute::Executor;
//! # let result: taskseq_core::plan::PlanResult = unimplemented!();
//! let mut exec = Executor::new(&result, 1000.0)?;
//! exec.start(&robot_posture())?;
//! while !exec.done() {
//!     let command = exec.step(&robot_posture())?;
//!     send(command.q);
//! }
//! # Ok::<(), taskseq_core::Error>(())
//! ```

mod filter;
mod gains;
mod stats;
mod track;
mod worker;

use std::sync::Arc;
use std::time::Instant;

use nalgebra::{SVector, Vector3};

use crate::error::{Error, Result};
use crate::math::so3;
use crate::motion::segment::{Segment, State};
use crate::motion::{MAX_RATE, MotionLimits};
use crate::plan::{PlanResult, Reframer};
use crate::robot::{Chain, Workspace};
use crate::rollout::basis::Basis;
use crate::rollout::ik::{StepGeometry, decompose, ik_step, null_velocity};
use crate::rollout::space::{Dim, TaskSpace};
use filter::{AxisLimits, AxisState, Clamp, admissible_jerk, velocity_envelope};
use gains::{approach_gains, tracker_gains};
pub use stats::Stats;
use track::{Pose, Track, smoothstep, toward};
use worker::{Shared, Worker};

/// Gain of the hand's error feedback `k_x` (1/s).
pub const TASK_GAIN: f64 = 20.0;
/// Gain of the pull toward the plan's posture in the null space `k_q` (1/s).
pub const POSTURE_GAIN: f64 = 10.0;
/// Time constant of the velocity tracker (s): its two discrete poles sit at `exp(-h / τ)`.
pub const TRACKER_TIME: f64 = 0.003;
/// Time constant of the low-pass on the tracked velocity's derivative (s).
pub const FEEDFORWARD_TIME: f64 = 0.002;
/// Seconds a unit change of speed takes.
pub const SPEED_RAMP: f64 = 0.5;
/// Seconds over which the feedback fades after the plan's end.
pub const SETTLE_TIME: f64 = 0.3;
/// The lowest control rate (Hz).
pub const MIN_RATE: f64 = 1.0;
/// The largest speed factor [`Executor::set_speed`] takes.
pub const MAX_SPEED: f64 = 10.0;

/// One command: the joints' position, velocity and acceleration for the next period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command<'a> {
    /// Positions (rad or m).
    pub q: &'a [f64],
    /// Velocities.
    pub qd: &'a [f64],
    /// Accelerations.
    pub qdd: &'a [f64],
}

/// Where the executor is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Stage {
    /// Built, not started.
    Idle,
    /// Joining the plan's first state from the posture given to `start`.
    Approach,
    /// Following the plan.
    Track,
    /// Past the plan's end, coming to rest.
    Settle,
    /// At rest after the plan; `step` is refused.
    Done,
}

#[derive(Debug)]
enum Mode {
    Idle,
    Approach { k: usize },
    Track,
    Settle { k: usize },
    Done,
}

/// Runs a plan against a live state; see the [module docs](self).
#[derive(Debug)]
pub struct Executor {
    chain: Chain,
    d: usize,
    pose: bool,
    h: f64,
    damping: f64,
    limits: MotionLimits,
    axes: Vec<AxisLimits>,
    basis: Basis,
    s_end: f64,
    frame_blend_time: f64,
    gain_v: f64,
    gain_a: f64,
    gain_approach: (f64, f64, f64),
    lowpass: f64,
    mode: Mode,
    approach: Option<Box<Segment>>,
    s: f64,
    sigma: f64,
    sigma_target: f64,
    time: f64,
    state: Vec<AxisState>,
    q: Vec<f64>,
    qd: Vec<f64>,
    qdd: Vec<f64>,
    u: Vec<f64>,
    u_prev: Vec<f64>,
    udot: Vec<f64>,
    target: [Vec<f64>; 3],
    kin: Workspace,
    geo3: StepGeometry<3>,
    geo6: StepGeometry<6>,
    phi: Vec<f64>,
    vnull: Vec<f64>,
    vnull_new: Vec<f64>,
    qstar: Vec<f64>,
    hints: [usize; 4],
    track: Box<Track>,
    incoming: Option<(Box<Track>, f64)>,
    retiring: Option<Box<Track>>,
    shared: Arc<Shared>,
    worker: Worker,
    replan_unsupported: Option<String>,
    stats: Stats,
}

impl Executor {
    /// An executor of `result`'s optimized plan at `rate` Hz.
    ///
    /// # Errors
    ///
    /// A rate not in [1 Hz, 20 kHz]; a plan without velocity or acceleration limits (they are
    /// required, `robot.acceleration_limits.<joint>`); a result saved without its limits.
    pub fn new(result: &PlanResult, rate: f64) -> Result<Executor> {
        if !(MIN_RATE..=MAX_RATE).contains(&rate) {
            return Err(Error::invalid(
                "rate",
                format!("must be in [{MIN_RATE}, {MAX_RATE}] Hz, got {rate}"),
            ));
        }
        let d = result.dof();
        let limits = result.kept_limits("execute")?.clone();
        limits.check()?;
        let h = 1.0 / rate;
        let axes = axis_limits(&limits, h);
        let reframer = Reframer::new(result)?;
        let replan_unsupported = reframer.replan_supported().err().map(|e| e.to_string());
        let config = reframer.config();
        let frame_blend_time = config.executor.frame_blend_time;
        let times = &result.reference.t;
        let basis = Basis::new(
            times,
            result.optimizer.n_basis,
            config.optimizer.basis.width,
        );
        let orientation = result.reference.pose.as_ref().map(|p| &p.orientation[..]);
        let track = Box::new(Track::new(
            times,
            &result.reference.x,
            orientation,
            result.optimizer.theta.clone(),
            &result.optimized.q,
            d,
        ));
        let (gain_v, gain_a) = tracker_gains(h);
        let shared = Arc::new(Shared::default());
        let zeros = vec![0.0; d];
        Ok(Executor {
            d,
            pose: orientation.is_some(),
            h,
            damping: config.ik.damping,
            frame_blend_time,
            axes,
            phi: vec![0.0; basis.centres.len()],
            basis,
            s_end: *times.last().expect("a grid"),
            gain_v,
            gain_a,
            gain_approach: approach_gains(h),
            lowpass: 1.0 - (-h / FEEDFORWARD_TIME).exp(),
            mode: Mode::Idle,
            approach: None,
            s: 0.0,
            sigma: 1.0,
            sigma_target: 1.0,
            time: 0.0,
            state: vec![AxisState::default(); d],
            q: zeros.clone(),
            qd: zeros.clone(),
            qdd: zeros.clone(),
            u: zeros.clone(),
            u_prev: zeros.clone(),
            udot: zeros.clone(),
            target: [zeros.clone(), zeros.clone(), zeros.clone()],
            kin: result.chain.workspace(),
            geo3: StepGeometry::new(d),
            geo6: StepGeometry::new(d),
            vnull: zeros.clone(),
            vnull_new: zeros.clone(),
            qstar: zeros,
            hints: [0; 4],
            track,
            incoming: None,
            retiring: None,
            worker: Worker::new(reframer.clone(), result, frame_blend_time, &shared)?,
            shared,
            replan_unsupported,
            chain: result.chain.clone(),
            limits,
            stats: Stats::default(),
        })
    }

    /// Joins the plan from the measured posture `q` (at rest): the time-optimal jerk-limited
    /// approach to the plan's first state at the current speed. Restarts an executor that is
    /// done (or has not started); a frame change blending in is completed first.
    ///
    /// # Errors
    ///
    /// While the plan is running (the command is moving); a posture of the wrong length, not
    /// finite, or outside the position limits less the filter's braking margin; no approach
    /// within the limits. The executor is unchanged then.
    pub fn start(&mut self, q: &[f64]) -> Result<()> {
        if !matches!(self.mode, Mode::Idle | Mode::Done) {
            return Err(Error::invalid(
                "start",
                "the plan is running: step it to the end (done) before starting again",
            ));
        }
        self.check_posture(q, "start")?;
        for (j, lim) in self.axes.iter().enumerate() {
            let rest = AxisState {
                p: q[j],
                v: 0.0,
                a: 0.0,
            };
            if !rest.is_safe(lim) {
                return Err(Error::invalid(
                    "start",
                    format!(
                        "joint '{}' at {} is outside its position limits [{}, {}] less the {:.3e} the executor keeps for braking at this rate",
                        self.limits.names[j],
                        q[j],
                        self.limits.lower[j],
                        self.limits.upper[j],
                        lim.room
                    ),
                ));
            }
        }
        let first = self.plan_state(0.0, self.sigma_target);
        let segment = Segment::between(&State::rest(q), &first, &self.limits, self.h, "start")?;
        if let Some((new, _)) = self.incoming.take() {
            self.retiring = Some(std::mem::replace(&mut self.track, new));
        }
        for j in 0..self.d {
            self.state[j] = AxisState {
                p: q[j],
                v: 0.0,
                a: 0.0,
            };
        }
        self.s = 0.0;
        self.time = 0.0;
        self.sigma = self.sigma_target;
        self.hints = [0; 4];
        self.stats = Stats::default();
        // The segment stays until the next start, so that no step frees it.
        let steps = segment.steps;
        self.approach = Some(Box::new(segment));
        self.mode = Mode::Approach { k: 0 };
        if steps == 0 {
            self.enter_track();
        }
        self.publish();
        Ok(())
    }

    /// One control period: from the measured posture `q`, the command for the next period.
    ///
    /// # Errors
    ///
    /// Before `start`, after [`Executor::done`], or a posture of the wrong length or not
    /// finite; the executor is unchanged and usable then.
    pub fn step(&mut self, q: &[f64]) -> Result<Command<'_>> {
        let clock = Instant::now();
        match self.mode {
            Mode::Idle => {
                return Err(Error::invalid(
                    "step",
                    "the executor has not started: call start(q) first",
                ));
            }
            Mode::Done => {
                return Err(Error::invalid(
                    "step",
                    "the plan is done: the arm is at rest at its end (start again to rerun it)",
                ));
            }
            _ => {}
        }
        self.check_posture(q, "q")?;
        self.swap_references();
        match &mut self.mode {
            Mode::Approach { k } => {
                let segment = self.approach.as_mut().expect("set by start");
                let (t0, t1) = (*k as f64 * self.h, (*k + 1) as f64 * self.h);
                // The next state's acceleration into `udot` (scratch here), the current one's
                // state into `target`.
                segment.state_at(t1, &mut self.u, &mut self.u_prev, &mut self.udot);
                let [p, v, a] = &mut self.target;
                segment.state_at(t0, p, v, a);
                *k += 1;
                let finished = *k >= segment.steps;
                self.follow_approach();
                if finished {
                    self.enter_track();
                }
            }
            Mode::Track => {
                self.sigma += (self.sigma_target - self.sigma)
                    .clamp(-self.h / SPEED_RAMP, self.h / SPEED_RAMP);
                let s_next = (self.s + self.sigma * self.h).min(self.s_end);
                self.ik_velocity(q, s_next, 1.0, 1.0);
                self.track_velocity();
                self.s = s_next;
                if s_next >= self.s_end {
                    self.mode = Mode::Settle { k: 0 };
                }
            }
            Mode::Settle { k } => {
                let fade = 1.0 - smoothstep(*k as f64 * self.h / SETTLE_TIME);
                *k += 1;
                let at_rest_soon = fade == 0.0;
                self.ik_velocity(q, self.s_end, 0.0, fade);
                self.track_velocity();
                let rest = self.state.iter().zip(&self.axes).all(|(s, l)| {
                    s.v.abs() <= 1e-9 * l.velocity && s.a.abs() <= 1e-9 * l.acceleration
                });
                if at_rest_soon && rest {
                    for s in &mut self.state {
                        (s.v, s.a) = (0.0, 0.0);
                    }
                    self.mode = Mode::Done;
                }
            }
            Mode::Idle | Mode::Done => unreachable!("refused above"),
        }
        self.time += self.h;
        self.shared.set_progress(self.s, self.sigma);
        self.publish();
        self.stats.record(clock.elapsed().as_secs_f64(), self.h);
        Ok(Command {
            q: &self.q,
            qd: &self.qd,
            qdd: &self.qdd,
        })
    }

    /// Moves frame `frame` of task `task` to `position` (base frame, m) and `orientation`
    /// (`[x, y, z, w]`; None keeps the frame's orientation). The task's reference is
    /// reproduced and the plan blended again on a background thread; the result reaches the
    /// commands at a later step, blended in over `executor.frame_blend_time`. With `replan`,
    /// the thread then also optimizes Theta again over the rest of the plan (a warm-started
    /// L-BFGS, docs/METHOD.md 11.5) and blends that in when it is done; `step` never waits.
    ///
    /// # Errors
    ///
    /// An unknown task or frame, a task without frames, the base frame, a position not finite,
    /// a quaternion whose norm is off 1; the executor is unchanged then.
    pub fn set_frame(
        &mut self,
        task: &str,
        frame: &str,
        position: [f64; 3],
        orientation: Option<[f64; 4]>,
        replan: bool,
    ) -> Result<()> {
        let (k, f) = self.worker.frame_index(task, frame)?;
        if let Some(i) = position.iter().position(|v| !v.is_finite()) {
            return Err(Error::invalid(
                "position",
                format!(
                    "frame '{frame}': coordinate {i} is {}, not a finite number",
                    position[i]
                ),
            ));
        }
        let orientation = match orientation {
            Some(o) => Some(so3::from_xyzw(o).map_err(|e| e.context(format!("frame '{frame}'")))?),
            None => None,
        };
        if replan && let Some(why) = &self.replan_unsupported {
            return Err(Error::invalid(
                "replan",
                format!("this plan cannot be re-planned: {why}"),
            ));
        }
        self.worker.send(
            &self.shared,
            worker::Request {
                task: k,
                frame: f,
                position: Vector3::from(position),
                orientation,
                replan,
            },
        )
    }

    /// Sets the speed factor (1 = the plan's timing, 0 = hold the phase; at most
    /// [`MAX_SPEED`]); the speed moves to it at [`SPEED_RAMP`] seconds per unit.
    ///
    /// # Errors
    ///
    /// A factor not in [0, `MAX_SPEED`]; the speed is unchanged then.
    pub fn set_speed(&mut self, speed: f64) -> Result<()> {
        if !(0.0..=MAX_SPEED).contains(&speed) {
            return Err(Error::invalid(
                "speed",
                format!("must be in [0, {MAX_SPEED}], got {speed}"),
            ));
        }
        self.sigma_target = speed;
        Ok(())
    }

    /// The plan time the executor is at (s, from 0 to the plan's duration).
    pub fn phase(&self) -> f64 {
        self.s
    }

    /// The plan's duration (s).
    pub fn duration(&self) -> f64 {
        self.s_end
    }

    /// Whether the plan has been run and the arm brought to rest.
    pub fn done(&self) -> bool {
        matches!(self.mode, Mode::Done)
    }

    /// Where the executor is.
    pub fn stage(&self) -> Stage {
        match self.mode {
            Mode::Idle => Stage::Idle,
            Mode::Approach { .. } => Stage::Approach,
            Mode::Track => Stage::Track,
            Mode::Settle { .. } => Stage::Settle,
            Mode::Done => Stage::Done,
        }
    }

    /// The last command (the state `start` set before any step).
    pub fn command(&self) -> Command<'_> {
        Command {
            q: &self.q,
            qd: &self.qd,
            qdd: &self.qdd,
        }
    }

    /// Whether a frame change is still on its way to the commands (being computed, waiting or
    /// being blended in).
    pub fn frame_change_pending(&self) -> bool {
        self.shared.pending() || self.incoming.is_some()
    }

    /// Whether the background thread is still computing a frame change (a simulation running
    /// faster than real time waits for it to see what a 1 kHz loop would).
    pub fn frame_change_computing(&self) -> bool {
        self.shared.computing()
    }

    /// The last re-planning's cost over the rest of the plan, from the Theta it started at and
    /// after (`set_frame` with `replan`); None before one finished.
    pub fn last_replan(&self) -> Option<(f64, f64)> {
        self.shared.last_replan()
    }

    /// The error of the last frame change the background thread could not compute, once.
    pub fn take_frame_error(&self) -> Option<String> {
        self.shared.take_failure()
    }

    /// What the executor counted since `start`.
    pub fn stats(&self) -> &Stats {
        &self.stats
    }

    /// The control period (s).
    pub fn period(&self) -> f64 {
        self.h
    }

    /// The limits every command holds.
    pub fn limits(&self) -> &MotionLimits {
        &self.limits
    }

    /// The chain.
    pub fn chain(&self) -> &Chain {
        &self.chain
    }

    fn check_posture(&self, q: &[f64], what: &str) -> Result<()> {
        if q.len() != self.d {
            return Err(Error::invalid(
                what,
                format!(
                    "expected {} joint values ({}), got {}",
                    self.d,
                    self.limits.names.join(", "),
                    q.len()
                ),
            ));
        }
        if let Some(j) = q.iter().position(|v| !v.is_finite()) {
            return Err(Error::invalid(
                what,
                format!(
                    "joint '{}' is {}, not a finite number",
                    self.limits.names[j], q[j]
                ),
            ));
        }
        Ok(())
    }

    /// The plan's state at phase `s` at speed `sigma` (allocates; `start` only).
    fn plan_state(&self, s: f64, sigma: f64) -> State {
        let posture = &self.track.posture;
        let i = posture.locate(s, 0);
        let at = |j| posture.at(i, j, s);
        State {
            p: (0..self.d).map(|j| at(j).q).collect(),
            v: (0..self.d).map(|j| sigma * at(j).d1).collect(),
            a: (0..self.d).map(|j| sigma * sigma * at(j).d2).collect(),
        }
    }

    /// The approach's tracker: the Ruckig state in `target`, its next acceleration in `udot`.
    fn follow_approach(&mut self) {
        let (kp, kv, ka) = self.gain_approach;
        for j in 0..self.d {
            let s = self.state[j];
            let [p, v, a] = &self.target;
            let want = (self.udot[j] - a[j]) / self.h
                + kp * (p[j] - s.p)
                + kv * (v[j] - s.v)
                + ka * (a[j] - s.a);
            self.apply(j, want);
        }
    }

    fn enter_track(&mut self) {
        self.mode = Mode::Track;
        for j in 0..self.d {
            self.u_prev[j] = self.state[j].v;
            self.udot[j] = self.state[j].a;
        }
    }

    /// Joint j's filter: the admissible jerk closest to `want`, one period on.
    fn apply(&mut self, j: usize, want: f64) {
        let (jerk, clamp) = admissible_jerk(self.state[j], want, self.h, &self.axes[j]);
        self.stats.limited += u64::from(clamp == Clamp::Limited);
        self.state[j] = self.state[j].advance(jerk, self.h);
    }

    /// The tracker of `u`: discrete poles at `exp(-h / TRACKER_TIME)` on velocity and
    /// acceleration, with the low-passed derivative of `u` as the acceleration to follow.
    fn track_velocity(&mut self) {
        for j in 0..self.d {
            let rate = (self.u[j] - self.u_prev[j]) / self.h;
            self.udot[j] += self.lowpass * (rate - self.udot[j]);
            self.u_prev[j] = self.u[j];
            let s = self.state[j];
            let (lo, hi) = velocity_envelope(s.p, &self.axes[j]);
            let u = self.u[j].clamp(lo, hi);
            let want = self.gain_v * (u - s.v) + self.gain_a * (self.udot[j] - s.a);
            self.apply(j, want);
        }
    }

    /// The IK velocity `u` at the measured `q` toward the reference at `s_next`, with the
    /// feed-forward terms scaled by `feed` and the feedback gains by `gain`.
    fn ik_velocity(&mut self, q: &[f64], s_next: f64, feed: f64, gain: f64) {
        if self.pose {
            self.ik_velocity_in::<6>(q, s_next, feed, gain);
        } else {
            self.ik_velocity_in::<3>(q, s_next, feed, gain);
        }
    }

    fn ik_velocity_in<const M: usize>(&mut self, q: &[f64], s_next: f64, feed: f64, gain: f64)
    where
        Dim<M>: TaskSpace<M> + crate::rollout::ik::Geometry<M>,
    {
        let (h, tb) = (self.h, self.frame_blend_time);
        let refs = References {
            track: &self.track,
            incoming: self.incoming.as_ref().map(|(t, t0)| (&**t, *t0)),
            blend_time: tb,
        };
        let now = refs.at(self.s, self.time, &mut self.hints);
        let next = refs.at(s_next, self.time + h, &mut self.hints);
        self.chain.fk_jacobian_unchecked(q, &mut self.kin);
        let geo = <Dim<M> as crate::rollout::ik::Geometry<M>>::of(&mut self.geo3, &mut self.geo6);
        Dim::<M>::fill_jacobian(&self.kin, &mut geo.j);
        decompose(geo, self.d, self.damping);
        let mut r = SVector::<f64, M>::zeros();
        let dx = (next.x - now.x) * (feed / h) + (now.x - self.kin.position) * (gain * TASK_GAIN);
        r.fixed_rows_mut::<3>(0).copy_from(&dx);
        if M == 6 {
            let tip = Dim::<M>::tip(&self.kin).expect("a pose plan's tip orientation");
            let dr = so3::log_at(&now.r, &next.r) * (feed / h)
                + so3::log_at(&tip, &now.r) * (gain * TASK_GAIN);
            for a in 0..3 {
                r[3 + a] = dr[a];
            }
        }
        self.basis.row(s_next, &mut self.phi);
        // Theta and the posture of the reference in use, and of the one blended in.
        let w = refs.weight(self.time + h);
        null_velocity(&self.phi, &self.track.theta, &mut self.vnull);
        let posture = &self.track.posture;
        let i = posture.locate(s_next, self.hints[2]);
        self.hints[2] = i;
        for j in 0..self.d {
            self.qstar[j] = posture.at(i, j, s_next).q;
        }
        if let Some((new, _)) = &self.incoming {
            null_velocity(&self.phi, &new.theta, &mut self.vnull_new);
            let i = new.posture.locate(s_next, self.hints[3]);
            self.hints[3] = i;
            for j in 0..self.d {
                self.vnull[j] += w * (self.vnull_new[j] - self.vnull[j]);
                self.qstar[j] += w * (new.posture.at(i, j, s_next).q - self.qstar[j]);
            }
        }
        for j in 0..self.d {
            self.vnull[j] =
                feed * self.sigma * self.vnull[j] + gain * POSTURE_GAIN * (self.qstar[j] - q[j]);
        }
        self.target[0].iter_mut().for_each(|x| *x = 0.0);
        ik_step(geo, &r, &self.vnull, 1.0, &self.target[0], &mut self.u);
    }

    /// Finishes a blend that is complete, hands an old reference to the background thread to
    /// free, and starts blending in a new one that is ready. Never waits.
    fn swap_references(&mut self) {
        if let Some((_, t0)) = &self.incoming
            && self.time >= t0 + self.frame_blend_time
        {
            let (new, _) = self.incoming.take().expect("checked");
            self.retiring = Some(std::mem::replace(&mut self.track, new));
            self.hints[0] = self.hints[1];
            self.hints[2] = self.hints[3];
        }
        if let Some(old) = self.retiring.take() {
            self.retiring = self.shared.retire(old);
        }
        if self.incoming.is_none()
            && self.retiring.is_none()
            && let Some(new) = self.shared.try_take()
        {
            self.hints[1] = self.hints[0];
            self.hints[3] = self.hints[2];
            self.incoming = Some((new, self.time));
            self.stats.swaps += 1;
        }
    }

    fn publish(&mut self) {
        for (j, s) in self.state.iter().enumerate() {
            self.q[j] = s.p;
            self.qd[j] = s.v;
            self.qdd[j] = s.a;
        }
    }
}

/// The reference in use and the one being blended in (with its start time).
struct References<'a> {
    track: &'a Track,
    incoming: Option<(&'a Track, f64)>,
    blend_time: f64,
}

impl References<'_> {
    fn at(&self, s: f64, t: f64, hints: &mut [usize; 4]) -> Pose {
        let old = self.track.at(s, &mut hints[0]);
        match self.incoming {
            Some((new, _)) => {
                let new = new.at(s, &mut hints[1]);
                toward(&old, &new, self.weight(t))
            }
            None => old,
        }
    }

    /// The share of the reference blended in at time `t` (0 without one).
    fn weight(&self, t: f64) -> f64 {
        self.incoming
            .map_or(0.0, |(_, t0)| smoothstep((t - t0) / self.blend_time))
    }
}

/// Each joint's limits as the filter holds them at period `h`.
fn axis_limits(limits: &MotionLimits, h: f64) -> Vec<AxisLimits> {
    (0..limits.dof())
        .map(|j| {
            AxisLimits::new(
                limits.lower[j],
                limits.upper[j],
                limits.velocity[j],
                limits.acceleration[j],
                limits.jerk[j],
                h,
            )
            .shrunk()
        })
        .collect()
}
