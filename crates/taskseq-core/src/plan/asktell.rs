//! Ask/tell optimization of a plan on hardware (docs/METHOD.md 11.7): the plan's optimizer hands
//! out its batches of Theta, the caller runs each Theta's trajectory (on the robot, in a
//! simulator, or in process) and tells the costs back; at the end the [`PlanResult`] is the one
//! [`crate::plan::plan`] builds.
//!
//! The optimizer is the plan's own ([`crate::optim::asktell::Driver`] runs it unchanged), so
//! telling the in-process costs `cost(trajectory(theta))` reproduces `plan()` with the same
//! method, seed and budget bit for bit. Costs measured on a robot come from
//! [`AskTell::cost`]: the plan's objective on the measured joint trajectory.
//!
//! The whole state is the schedule, the seed and the costs told so far ([`AskTellState`]): a
//! state saved after any batch and loaded again (days later, after a crash, in another process)
//! goes on exactly where it stopped.

use serde::{Deserialize, Serialize};

use crate::error::{Error, NumericalKind, Result};
use crate::optim::asktell::Driver;
use crate::optim::cmaes::cmaes;
use crate::optim::pi2_cma::pi2_cma;
use crate::optim::{BatchEvaluator, OptimResult, Progress, pi2};
use crate::plan::optimize::{MethodChoice, Searched, assemble, optimizer_warnings, plain_ik};
use crate::plan::schedule::{CheckedPlan, OptimizerMethod, PlanConfig};
use crate::plan::{PlanResult, Prepared, prepare};
use crate::rollout::ik::{RolloutSummary, TrajectoryRecorder};

/// The `format` of a saved [`AskTellState`].
pub const STATE_FORMAT: &str = "taskseq-asktell";

/// The `version` of the [`AskTellState`] layout this build writes and reads.
pub const STATE_VERSION: u32 = 1;

/// Everything an [`AskTell`] needs to go on where it stopped (saved as JSON).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AskTellState {
    /// [`STATE_FORMAT`].
    pub format: String,
    /// [`STATE_VERSION`].
    pub version: u32,
    /// The taskseq version that saved it (for messages).
    pub taskseq: String,
    /// The checked schedule as JSON (its relative paths relative to `base_dir`), with the
    /// method asked for.
    pub schedule: String,
    /// The schedule file it came from, for messages (None for a schedule given as a value).
    pub source: Option<std::path::PathBuf>,
    /// The folder the schedule's relative paths resolve against (absolute).
    pub base_dir: std::path::PathBuf,
    /// The method that runs (never `auto` or `lbfgs`).
    pub method: String,
    /// The seed of the exploration noise.
    pub seed: u64,
    /// Parameters per Theta.
    pub n_params: usize,
    /// The objective's costs of two fixed Thetas (Theta = 0 and a small fixed probe) as IEEE bit
    /// patterns: loading checks that the demonstrations, URDF and schedule still give the same
    /// objective (to [`FINGERPRINT_TOLERANCE`], so that a state moves between machines whose
    /// vector units round differently).
    pub fingerprint: [u64; 2],
    /// The costs told so far, batch by batch; `null` is `+inf` (a failed evaluation).
    pub told: Vec<Vec<Option<f64>>>,
    /// A digest of the batch asked after them (its Thetas' bits; 0 when finished): loading
    /// checks that the optimizer asks the same batch again, which a changed optimizer would not.
    pub asked: u64,
}

/// The relative difference of the fingerprint costs up to which a saved plan is the same.
pub const FINGERPRINT_TOLERANCE: f64 = 1e-9;

/// A digest of a batch's bits (FNV-1a over every value), 0 for none.
fn digest(batch: Option<&[Vec<f64>]>) -> u64 {
    let Some(batch) = batch else { return 0 };
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for v in batch.iter().flatten() {
        for b in v.to_bits().to_le_bytes() {
            h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
        }
    }
    h | 1
}

/// Whether two fingerprint costs are the same plan's.
fn same_cost(a: u64, b: u64) -> bool {
    let (a, b) = (f64::from_bits(a), f64::from_bits(b));
    a == b || (a - b).abs() <= FINGERPRINT_TOLERANCE * a.abs().max(b.abs())
}

impl AskTellState {
    /// Parses a saved state; `source` names the file in errors.
    pub fn from_json(text: &str, source: &str) -> Result<AskTellState> {
        let state: AskTellState = serde_json::from_str(text).map_err(|e| {
            Error::invalid(
                source,
                format!("not a taskseq ask/tell state (line {}: {e})", e.line()),
            )
        })?;
        if state.format != STATE_FORMAT || state.version != STATE_VERSION {
            return Err(Error::invalid(
                source,
                format!(
                    "a state of format {:?} version {}, but this build reads {STATE_FORMAT:?} version {STATE_VERSION}",
                    state.format, state.version
                ),
            ));
        }
        Ok(state)
    }

    /// The state as JSON (pretty-printed, one line per batch is not promised).
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// The costs told, `+inf` for `null`.
    fn costs(&self) -> Vec<Vec<f64>> {
        self.told
            .iter()
            .map(|b| b.iter().map(|c| c.unwrap_or(f64::INFINITY)).collect())
            .collect()
    }
}

/// A plan's optimization driven by ask/tell (see the module docs).
pub struct AskTell {
    prep: Prepared,
    plain: (TrajectoryRecorder, RolloutSummary),
    choice: MethodChoice,
    seed: u64,
    driver: Driver,
    told: Vec<Vec<f64>>,
    fingerprint: [u64; 2],
}

impl std::fmt::Debug for AskTell {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AskTell")
            .field("method", &self.choice.method.name())
            .field("seed", &self.seed)
            .field("n_params", &self.n_params())
            .field("driver", &self.driver)
            .finish()
    }
}

impl AskTell {
    /// Prepares `cfg` (models, references, objective) and starts its optimizer. `method`
    /// overrides `optimizer.method` (written into the result's schedule, as if the schedule said
    /// it) and `seed` overrides `optimizer.seed` (as [`crate::plan::PlanOptions::seed`]).
    ///
    /// # Errors
    ///
    /// The errors of [`prepare`]; plain IK that cannot track (as [`crate::plan::plan`]); `lbfgs`,
    /// whose gradient no robot measures (`auto` runs CMA-ES).
    pub fn new(
        cfg: &CheckedPlan,
        method: Option<OptimizerMethod>,
        seed: Option<u64>,
    ) -> Result<AskTell> {
        let cfg = match method {
            Some(m) => {
                let mut c: PlanConfig = (**cfg).clone();
                c.optimizer.method = m;
                c.check()?
            }
            None => cfg.clone(),
        };
        let seed = seed.unwrap_or(cfg.optimizer.seed);
        let prep = prepare(&cfg)?;
        AskTell::started(prep, seed, &[])
    }

    /// Goes on from a saved state: prepares its schedule again, checks that it gives the same
    /// objective, and tells the optimizer the costs told before.
    ///
    /// # Errors
    ///
    /// The errors of [`prepare`] (a demonstration or the URDF gone); an objective that changed
    /// since the state was saved; costs that do not fit the optimizer's batches.
    pub fn load(state: &AskTellState) -> Result<AskTell> {
        let source = state.source.as_deref();
        let cfg = PlanConfig::from_json(&state.schedule, source, &state.base_dir)?.check()?;
        let prep = prepare(&cfg)?;
        let name = source.map_or("its schedule".to_owned(), |p| p.display().to_string());
        let a = AskTell::started(prep, state.seed, &state.costs()).map_err(|e| {
            Error::invalid(
                "state",
                format!(
                    "the costs saved by taskseq {} do not replay on {name} with this build ({}): {e}",
                    state.taskseq,
                    env!("CARGO_PKG_VERSION")
                ),
            )
        })?;
        let same = a.n_params() == state.n_params
            && (0..2).all(|k| same_cost(a.fingerprint[k], state.fingerprint[k]));
        if !same {
            let costs = |f: [u64; 2]| format!("{}, {}", f64::from_bits(f[0]), f64::from_bits(f[1]));
            return Err(Error::invalid(
                "state",
                format!(
                    "the plan of {name} changed since the state was saved (its costs at Theta = 0 and at the probe were {}, now {}; {} parameters, now {}): its demonstrations, URDF or schedule differ; start a new optimization",
                    costs(state.fingerprint),
                    costs(a.fingerprint),
                    state.n_params,
                    a.n_params()
                ),
            ));
        }
        if digest(a.ask()) != state.asked {
            return Err(Error::invalid(
                "state",
                format!(
                    "the optimizer of this build (taskseq {}) asks other Thetas after the saved costs than the one that saved them (taskseq {}): finish the optimization with that version, or start a new one",
                    env!("CARGO_PKG_VERSION"),
                    state.taskseq
                ),
            ));
        }
        if a.choice.method.name() != state.method {
            return Err(Error::invalid(
                "state",
                format!(
                    "saved running {:?}, but its schedule now runs {:?}",
                    state.method,
                    a.choice.method.name()
                ),
            ));
        }
        Ok(a)
    }

    /// Checks plain IK, resolves the method and starts (or replays) the optimizer.
    fn started(prep: Prepared, seed: u64, told: &[Vec<f64>]) -> Result<AskTell> {
        let cfg = &prep.config;
        let choice = ask_tell_method(cfg.optimizer.method)?;
        let plain = plain_ik(cfg, &prep.objective, &prep.reference.t)?;
        let dim = prep.objective.n_params();
        let run = runner(cfg, choice.method, seed, dim);
        let driver = Driver::replay(run, told)?;
        let mut ws = prep.objective.workspace();
        let probe: Vec<f64> = (0..dim).map(|k| 1e-3 * ((k + 1) as f64).sin()).collect();
        let fingerprint = [
            prep.objective
                .evaluate(&vec![0.0; dim], &mut ws)
                .cost
                .to_bits(),
            prep.objective.evaluate(&probe, &mut ws).cost.to_bits(),
        ];
        Ok(AskTell {
            prep,
            plain,
            choice,
            seed,
            driver,
            told: told.to_vec(),
            fingerprint,
        })
    }

    /// The Thetas to evaluate next, in order (each [`AskTell::n_params`] long: O x d, row-major),
    /// or None once the optimization finished. The first batch is Theta = 0 alone (plain IK,
    /// J(Theta_0)); each later one but the last starts with the distribution's mean, whose cost
    /// the history records, followed by the exploration samples; the last is the final mean.
    pub fn ask(&self) -> Option<&[Vec<f64>]> {
        self.driver.ask()
    }

    /// Tells the costs of the batch asked, in order (`+inf` for a failed run), and moves on to
    /// the next batch. A refused call changes nothing.
    pub fn tell(&mut self, costs: &[f64]) -> Result<()> {
        self.driver.tell(costs)?;
        self.told.push(costs.to_vec());
        Ok(())
    }

    /// The best Theta whose (noise-free) cost was told so far and its cost: Theta = 0 once its
    /// cost is told, then the mean after each update when lower.
    pub fn best(&self) -> Option<(&[f64], f64)> {
        self.driver.best()
    }

    /// True once the optimizer finished ([`AskTell::result`] is ready).
    pub fn done(&self) -> bool {
        self.driver.result().is_some()
    }

    /// Batches told so far.
    pub fn batches_told(&self) -> usize {
        self.told.len()
    }

    /// The optimizer's last progress report (its repetition, update and the mean's cost).
    pub fn progress(&self) -> Option<Progress> {
        self.driver.progress()
    }

    /// Parameters per Theta (O x d).
    pub fn n_params(&self) -> usize {
        self.prep.objective.n_params()
    }

    /// The method that runs (never `auto` or `lbfgs`).
    pub fn method(&self) -> OptimizerMethod {
        self.choice.method
    }

    /// The seed of the exploration noise.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// The plan's grid (s).
    pub fn times(&self) -> &[f64] {
        &self.prep.reference.t
    }

    /// The chain's joint names, in the order of a trajectory's columns.
    pub fn joint_names(&self) -> &[String] {
        self.prep.chain.joint_names()
    }

    /// The state to save: the schedule, seed and every cost told (see [`AskTellState`]).
    pub fn state(&self) -> AskTellState {
        AskTellState {
            format: STATE_FORMAT.into(),
            version: STATE_VERSION,
            taskseq: env!("CARGO_PKG_VERSION").into(),
            schedule: serde_json::to_string(&*self.prep.config).unwrap_or_default(),
            source: self.prep.config.source.clone(),
            base_dir: std::path::absolute(&self.prep.config.base_dir)
                .unwrap_or_else(|_| self.prep.config.base_dir.clone()),
            method: self.choice.method.name().into(),
            seed: self.seed,
            n_params: self.n_params(),
            fingerprint: self.fingerprint,
            told: self
                .told
                .iter()
                .map(|b| b.iter().map(|&c| c.is_finite().then_some(c)).collect())
                .collect(),
            asked: digest(self.ask()),
        }
    }

    /// The joint trajectory of `theta` on the plan's grid: `(t, q)` with `q` N x d, row-major,
    /// what the robot should run (from q_0, moving as the plan moves). Its rollout is not cut
    /// short where it leaves the tracking tolerance: [`AskTell::cost`] of it is then `+inf`, as
    /// the plan's objective is.
    ///
    /// # Errors
    ///
    /// A `theta` of the wrong length or not finite; a rollout whose postures stop being finite.
    pub fn trajectory(&self, theta: &[f64]) -> Result<(Vec<f64>, Vec<f64>)> {
        let n = self.n_params();
        if theta.len() != n {
            return Err(Error::invalid(
                "theta",
                format!("{} values, but a Theta has {n} (O x d)", theta.len()),
            ));
        }
        if let Some(i) = theta.iter().position(|v| !v.is_finite()) {
            return Err(Error::invalid(
                "theta",
                format!("value {i} is {}", theta[i]),
            ));
        }
        let problem = self.prep.objective.problem();
        let mut ws = self.prep.objective.workspace();
        let mut rec = TrajectoryRecorder::new(problem);
        problem.rollout(theta, &mut ws.ik, &mut rec);
        let d = problem.dof();
        if rec.q.len() != problem.n_steps() * d {
            let step = rec.q.len() / d;
            return Err(Error::Numerical {
                kind: NumericalKind::NonFiniteTrajectory,
                index: step,
                message: format!(
                    "the rollout of this Theta is not finite at grid step {step}: do not run it; tell +inf as its cost"
                ),
            });
        }
        Ok((self.times().to_vec(), rec.q))
    }

    /// The limit violations of a trajectory on the plan's grid (N x d, row-major), as a plan
    /// counts its own: position, velocity and acceleration, by finite differences.
    ///
    /// # Panics
    ///
    /// When `q` is not N x d.
    pub fn limit_violations(&self, q: &[f64]) -> [crate::plan::LimitViolations; 3] {
        let (d, b) = (self.prep.chain.dof(), &self.prep.bounds);
        assert_eq!(q.len(), self.times().len() * d, "a trajectory on the grid");
        [
            crate::plan::LimitViolations::of(q, d, &b.lower, &b.upper),
            crate::plan::LimitViolations::of_rates(q, d, &b.velocity, b.dt, 1),
            crate::plan::LimitViolations::of_rates(q, d, &b.acceleration, b.dt, 2),
        ]
    }

    /// [`AskTell::trajectory`] at a controller's `rate` (Hz, in [1, 20000]): the natural cubic
    /// spline through the grid's postures (continuous velocity and acceleration, as
    /// [`crate::motion::resample`] joins them) sampled every `1 / rate` s from the grid's first
    /// time, its last time included. It starts and ends moving as the plan does; to start at
    /// rest, run the plan with [`crate::execute::Executor`] instead.
    ///
    /// # Errors
    ///
    /// As [`AskTell::trajectory`]; a rate outside [1, 20000].
    pub fn trajectory_at(&self, theta: &[f64], rate: f64) -> Result<(Vec<f64>, Vec<f64>)> {
        if !(1.0..=crate::motion::MAX_RATE).contains(&rate) {
            return Err(Error::invalid(
                "rate",
                format!("must be in [1, {}] Hz, got {rate}", crate::motion::MAX_RATE),
            ));
        }
        let (grid, q) = self.trajectory(theta)?;
        let d = self.prep.chain.dof();
        let t0 = grid[0];
        let knots: Vec<f64> = grid.iter().map(|t| t - t0).collect();
        let spline = crate::motion::spline::Spline::natural(&knots, &q, d);
        let span = spline.end();
        let count = (span * rate + 1e-9).floor() as usize;
        let mut sigma: Vec<f64> = (0..=count).map(|k| k as f64 / rate).collect();
        if span - sigma[count] > 1e-9 / rate {
            sigma.push(span);
        }
        let (mut t, mut rows) = (
            Vec::with_capacity(sigma.len()),
            Vec::with_capacity(sigma.len() * d),
        );
        let mut hint = 0;
        for &s in &sigma {
            hint = spline.locate(s.min(span), hint);
            t.push(t0 + s);
            rows.extend((0..d).map(|j| spline.at(hint, j, s.min(span)).q));
        }
        Ok((t, rows))
    }

    /// The plan's objective of a measured joint trajectory `(t, q)` (`q` one row of d values per
    /// time, row-major; `t` in the plan's time, strictly increasing and covering the plan's
    /// grid): the rows are interpolated linearly onto the grid and scored as the objective scores
    /// a rollout (docs/METHOD.md 11.7), `+inf` when a posture leaves the tracking tolerance. On
    /// the grid's own times the rows are taken as they are, so the trajectory of
    /// [`AskTell::trajectory`] gets exactly the objective's cost of its Theta (that of
    /// [`AskTell::trajectory_at`] to rounding, its samples at the grid times computed by the
    /// spline).
    ///
    /// # Errors
    ///
    /// Sizes that do not match, a value that is not finite, times that do not increase or do
    /// not cover the grid.
    pub fn cost(&self, t: &[f64], q: &[f64]) -> Result<f64> {
        let d = self.prep.chain.dof();
        let rows = on_grid(self.times(), t, q, d)?;
        let mut ws = self.prep.objective.workspace();
        Ok(self.prep.objective.evaluate_path(&rows, &mut ws).cost)
    }

    /// The optimization's result, once [`AskTell::done`]: the [`PlanResult`] that
    /// [`crate::plan::plan`] builds for the same schedule, method, seed and costs (its
    /// `optimizer.threads` is 1: the rollouts were evaluated one batch at a time).
    ///
    /// # Errors
    ///
    /// Before the end; when every cost told was `+inf`.
    pub fn result(&self) -> Result<PlanResult> {
        let Some(res) = self.driver.result() else {
            return Err(Error::invalid(
                "result",
                format!(
                    "the optimization is not finished ({} batches told, one is asked)",
                    self.told.len()
                ),
            ));
        };
        if !res.best_cost.is_finite() {
            return Err(Error::Runtime(
                "every cost told was +inf, Theta = 0's included: there is no plan to return".into(),
            ));
        }
        let mut prep = self.prep.clone();
        let mut warnings = std::mem::take(&mut prep.warnings);
        warnings.extend(self.choice.warning.iter().cloned());
        warnings.extend(optimizer_warnings(&prep.config, self.choice.method, res));
        let searched = Searched {
            choice: self.choice.clone(),
            res: res.clone(),
            threads: 1,
            seed: self.seed,
            plain: self.plain.clone(),
        };
        assemble(prep, searched, warnings)
    }
}

/// The sampling method ask/tell runs for `requested`: L-BFGS is refused (no robot measures the
/// gradient), `auto` runs CMA-ES.
fn ask_tell_method(requested: OptimizerMethod) -> Result<MethodChoice> {
    let method = match requested {
        OptimizerMethod::Lbfgs => {
            return Err(Error::invalid(
                "optimizer.method",
                "\"lbfgs\" needs the cost's gradient, which a robot does not measure: ask/tell runs a sampling method (\"cmaes\", \"pi2-cma\" or \"pi2\"; \"auto\" runs \"cmaes\")",
            ));
        }
        OptimizerMethod::Auto => {
            return Ok(MethodChoice {
                method: OptimizerMethod::Cmaes,
                reason: "auto under ask/tell: the costs are told from outside, without gradients, so CMA-ES, the sampling method that adapts its own step size".into(),
                warning: None,
            });
        }
        m => m,
    };
    Ok(MethodChoice {
        method,
        reason: format!("requested (optimizer.method = \"{}\")", method.name()),
        warning: None,
    })
}

/// The optimizer run of `method` (a sampling method) with the schedule's settings.
fn runner(
    cfg: &PlanConfig,
    method: OptimizerMethod,
    seed: u64,
    dim: usize,
) -> impl FnOnce(&dyn BatchEvaluator, &(dyn Fn(Progress) + Sync)) -> OptimResult + Send + 'static {
    let (pi2s, black_box) = (
        cfg.optimizer.pi2_settings(seed),
        cfg.optimizer.black_box_settings(seed),
    );
    move |eval, progress| match method {
        OptimizerMethod::Pi2 => pi2(dim, &pi2s, eval, progress),
        OptimizerMethod::Pi2Cma => pi2_cma(dim, &black_box, eval, progress),
        _ => cmaes(dim, &black_box, eval, progress),
    }
}

/// The rows of a measured trajectory `(t, q)` on the grid `grid`, by linear interpolation (rows
/// at the grid's own times are taken as they are).
fn on_grid(grid: &[f64], t: &[f64], q: &[f64], d: usize) -> Result<Vec<f64>> {
    if t.len() < 2 {
        return Err(Error::invalid(
            "t",
            format!("{} times: a measured trajectory has at least two", t.len()),
        ));
    }
    if q.len() != t.len() * d {
        return Err(Error::invalid(
            "q",
            format!(
                "{} values for {} times of {d} joints (expected {})",
                q.len(),
                t.len(),
                t.len() * d
            ),
        ));
    }
    if let Some(i) = t.iter().position(|v| !v.is_finite()) {
        return Err(Error::invalid("t", format!("time {i} is {}", t[i])));
    }
    if let Some(i) = q.iter().position(|v| !v.is_finite()) {
        return Err(Error::invalid(
            "q",
            format!("row {}, joint {} is {}", i / d, i % d, q[i]),
        ));
    }
    if let Some(i) = t.windows(2).position(|w| !(w[1] > w[0])) {
        return Err(Error::invalid(
            "t",
            format!(
                "times must increase: t[{}] = {} follows t[{i}] = {}",
                i + 1,
                t[i + 1],
                t[i]
            ),
        ));
    }
    let (first, last) = (grid[0], grid[grid.len() - 1]);
    let slack = 1e-9 * (1.0 + last.abs());
    if t[0] > first + slack || t[t.len() - 1] < last - slack {
        return Err(Error::invalid(
            "t",
            format!(
                "the measured times [{}, {}] do not cover the plan's grid [{first}, {last}] (times are the plan's: its grid starts at {first})",
                t[0],
                t[t.len() - 1]
            ),
        ));
    }
    let mut rows = Vec::with_capacity(grid.len() * d);
    let mut k = 0;
    for &tau in grid {
        while k + 2 < t.len() && t[k + 1] <= tau {
            k += 1;
        }
        let (a, b) = (&q[k * d..(k + 1) * d], &q[(k + 1) * d..(k + 2) * d]);
        if tau <= t[k] {
            rows.extend_from_slice(a);
        } else if tau >= t[k + 1] {
            rows.extend_from_slice(b);
        } else {
            let w = (tau - t[k]) / (t[k + 1] - t[k]);
            rows.extend(a.iter().zip(b).map(|(x, y)| x + w * (y - x)));
        }
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::on_grid;

    /// Rows at grid times are taken as they are; between, linearly; outside the measured span
    /// (within the slack) the end rows.
    #[test]
    fn measured_rows_onto_the_grid() {
        let grid = [0.0, 0.1, 0.2];
        let t = [0.0, 0.05, 0.1, 0.2];
        let q = [0.0, 10.0, 1.0, 11.0, 0.3, 0.7, 2.0, 3.0];
        let rows = on_grid(&grid, &t, &q, 2).unwrap();
        assert_eq!(rows, vec![0.0, 10.0, 0.3, 0.7, 2.0, 3.0]);
        let rows = on_grid(&[0.025], &t, &q, 2).unwrap();
        assert_eq!(rows, vec![0.5, 10.5]);
        let e = on_grid(&[0.0, 0.3], &t, &q, 2).unwrap_err().to_string();
        assert!(e.contains("do not cover the plan's grid"), "{e}");
        let e = on_grid(&grid, &[0.0, 0.1, 0.1, 0.2], &q, 2)
            .unwrap_err()
            .to_string();
        assert!(e.contains("t[2] = 0.1 follows t[1] = 0.1"), "{e}");
        let e = on_grid(&grid, &t, &q[..7], 2).unwrap_err().to_string();
        assert!(e.contains("7 values for 4 times of 2 joints"), "{e}");
    }
}
