//! A learned task sequence: a strictly left-to-right hidden semi-Markov model whose K tasks are
//! each a chain of `states_per_task` Gaussian states with explicit durations, fitted by EM over
//! several demonstrations of the whole sequence (docs/METHOD.md 12).
//!
//! [`SequenceModel::fit`] runs the one EM loop of the mixture models ([`crate::mixture`]'s `em`)
//! with the forward-backward passes of [`lattice`] as its E-step; [`SequenceModel::segment`]
//! cuts a demonstration by Viterbi, and [`SequenceModel::switch_times`] gives when each task
//! hands over to the next.
//!
//! ```
//! use taskseq_core::mixture::sequence::{SequenceConfig, SequenceDemo, SequenceModel};
//!
//! // Two tasks: the feature sits near 0, then near 1; the switch at 0.6 s and 0.5 s.
//! let demo = |switch: f64| {
//!     let t: Vec<f64> = (0..100).map(|i| i as f64 * 0.01).collect();
//!     let x = t.iter().map(|&s| if s < switch { 0.0 } else { 1.0 } + 0.01 * (s * 70.0).sin()).collect();
//!     SequenceDemo::new(t, x, 1).unwrap()
//! };
//! let cfg = SequenceConfig { n_tasks: 2, states_per_task: 1, ..Default::default() };
//! let model = SequenceModel::fit(&[demo(0.6), demo(0.5)], &cfg)?;
//! let switches = model.switch_times(&demo(0.6))?;
//! assert!((switches[0] - 0.6).abs() < 0.011);
//! # Ok::<(), taskseq_core::Error>(())
//! ```

mod fit;
pub(crate) mod lattice;

use serde::{Deserialize, Serialize};

use crate::cancel::CancelToken;
use crate::error::{Error, Result};
use crate::mixture::em::{self, EmReport, LoopSettings};
use lattice::{DurationTable, Lattice, Passes};

/// How a state's duration is distributed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum DurationKind {
    /// A Gaussian over seconds, `N(d dt; μ, σ²)`.
    #[default]
    Gaussian,
    /// A log-normal over seconds, `ln(d dt) ~ N(μ, σ²)`.
    Lognormal,
}

/// How EM starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum SequenceInit {
    /// Every demonstration cut into equal segments, one per state (deterministic).
    #[default]
    EqualSplit,
    /// k-means (seeded) over every sample, its clusters put in the order of their mean time.
    Kmeans,
}

/// The model's settings, checked by [`SequenceConfig::check`] (linfa's validated
/// hyper-parameters): [`SequenceModel::fit`] takes no others.
#[derive(Debug, Clone, PartialEq)]
pub struct SequenceConfig {
    /// Tasks K, in the order every demonstration performs them (>= 1).
    pub n_tasks: usize,
    /// Gaussian states per task (>= 1; default 3).
    pub states_per_task: usize,
    /// The states' duration distribution (default Gaussian).
    pub duration: DurationKind,
    /// The initialization (default equal split).
    pub init: SequenceInit,
    /// Added to every covariance's diagonal (default 1e-6).
    pub reg_covar: f64,
    /// EM iterations at most (default 100).
    pub max_iter: usize,
    /// Stop when the mean log-likelihood per sample changes by less (default 1e-4).
    pub tol: f64,
    /// Seed of the k-means initialization (default 0).
    pub seed: u64,
    /// Raised to stop the fit.
    pub cancel: CancelToken,
}

impl Default for SequenceConfig {
    fn default() -> Self {
        SequenceConfig {
            n_tasks: 2,
            states_per_task: 3,
            duration: DurationKind::Gaussian,
            init: SequenceInit::EqualSplit,
            reg_covar: 1e-6,
            max_iter: 100,
            tol: 1e-4,
            seed: 0,
            cancel: CancelToken::default(),
        }
    }
}

impl SequenceConfig {
    /// States S = K x states per task.
    pub fn states(&self) -> usize {
        self.n_tasks * self.states_per_task
    }

    /// Checks every setting; errors name it.
    pub fn check(&self) -> Result<()> {
        if self.n_tasks == 0 {
            return Err(Error::invalid("n_tasks", "must be at least 1"));
        }
        if self.states_per_task == 0 {
            return Err(Error::invalid("states_per_task", "must be at least 1"));
        }
        if self
            .n_tasks
            .checked_mul(self.states_per_task)
            .is_none_or(|s| s > 100_000)
        {
            return Err(Error::invalid(
                "states_per_task",
                format!(
                    "{} tasks of {} states is more than 100000 states",
                    self.n_tasks, self.states_per_task
                ),
            ));
        }
        if !(self.reg_covar >= 0.0 && self.reg_covar.is_finite()) {
            return Err(Error::invalid(
                "reg_covar",
                format!("must be finite and >= 0, got {}", self.reg_covar),
            ));
        }
        if self.max_iter == 0 {
            return Err(Error::invalid("max_iter", "must be at least 1"));
        }
        if !(self.tol >= 0.0 && self.tol.is_finite()) {
            return Err(Error::invalid(
                "tol",
                format!("must be finite and >= 0, got {}", self.tol),
            ));
        }
        Ok(())
    }
}

impl LoopSettings for SequenceConfig {
    fn max_iter(&self) -> usize {
        self.max_iter
    }
    fn tol(&self) -> f64 {
        self.tol
    }
    fn seed(&self) -> u64 {
        self.seed
    }
    fn cancel(&self) -> &CancelToken {
        &self.cancel
    }
}

/// One demonstration of the whole sequence: times on a uniform grid and a row of features per
/// time.
#[derive(Debug, Clone, PartialEq)]
pub struct SequenceDemo {
    t: Vec<f64>,
    x: Vec<f64>,
    dim: usize,
}

/// The relative tolerance on a demonstration's time step.
const STEP_TOLERANCE: f64 = 1e-6;

impl SequenceDemo {
    /// A demonstration: `t` strictly increasing on a uniform step (to 1e-6 of it), `x` one row of
    /// `dim` finite features per time (row-major).
    pub fn new(t: Vec<f64>, x: Vec<f64>, dim: usize) -> Result<SequenceDemo> {
        if dim == 0 {
            return Err(Error::invalid(
                "x",
                "a demonstration needs at least one feature",
            ));
        }
        if x.len() != t.len() * dim {
            return Err(Error::invalid(
                "x",
                format!("{} values for {} times of {dim} features", x.len(), t.len()),
            ));
        }
        if t.len() < 2 {
            return Err(Error::invalid(
                "t",
                format!("{} samples: at least two are needed", t.len()),
            ));
        }
        if let Some(i) = t.iter().position(|v| !v.is_finite()) {
            return Err(Error::invalid("t", format!("time {i} is {}", t[i])));
        }
        if let Some(i) = x.iter().position(|v| !v.is_finite()) {
            return Err(Error::invalid(
                "x",
                format!("sample {}, feature {} is {}", i / dim, i % dim, x[i]),
            ));
        }
        let dt = (t[t.len() - 1] - t[0]) / (t.len() - 1) as f64;
        // Relative to the step, plus the rounding of the times themselves (Unix stamps).
        let scale = t[0].abs().max(t[t.len() - 1].abs());
        let slack = STEP_TOLERANCE * dt + 8.0 * f64::EPSILON * scale;
        if let Some(i) = t
            .windows(2)
            .position(|w| !(((w[1] - w[0]) - dt).abs() <= slack) || !(dt > 0.0))
        {
            return Err(Error::invalid(
                "t",
                format!(
                    "the samples are not on a uniform, increasing grid: t[{}] - t[{i}] = {} where the mean step is {dt} (resample the demonstration first)",
                    i + 1,
                    t[i + 1] - t[i]
                ),
            ));
        }
        Ok(SequenceDemo { t, x, dim })
    }

    /// Samples.
    pub fn len(&self) -> usize {
        self.t.len()
    }

    /// Never true (a demonstration has at least two samples).
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }

    /// The time step.
    pub fn dt(&self) -> f64 {
        (self.t[self.t.len() - 1] - self.t[0]) / (self.t.len() - 1) as f64
    }

    /// The times.
    pub fn times(&self) -> &[f64] {
        &self.t
    }

    /// The features, one row of [`SequenceDemo::dim`] per time (row-major).
    pub fn features(&self) -> &[f64] {
        &self.x
    }

    /// Features per sample.
    pub fn dim(&self) -> usize {
        self.dim
    }

    fn row(&self, u: usize) -> &[f64] {
        &self.x[u * self.dim..(u + 1) * self.dim]
    }
}

/// One state's duration distribution, in seconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Duration {
    /// Its family.
    pub kind: DurationKind,
    /// The mean: of the duration (Gaussian) or of its logarithm (log-normal).
    pub mu: f64,
    /// The standard deviation, likewise.
    pub sigma: f64,
}

impl Duration {
    /// The mean duration in seconds.
    pub fn mean(&self) -> f64 {
        match self.kind {
            DurationKind::Gaussian => self.mu,
            DurationKind::Lognormal => (self.mu + 0.5 * self.sigma * self.sigma).exp(),
        }
    }

    /// The standard deviation of the duration in seconds.
    pub fn std(&self) -> f64 {
        match self.kind {
            DurationKind::Gaussian => self.sigma,
            DurationKind::Lognormal => {
                let s2 = self.sigma * self.sigma;
                ((s2.exp() - 1.0) * (2.0 * self.mu + s2).exp()).sqrt()
            }
        }
    }

    /// The log-density at `x` seconds (unnormalized over the discrete durations).
    fn log_density(&self, x: f64) -> f64 {
        let ln2pi = (2.0 * std::f64::consts::PI).ln();
        match self.kind {
            DurationKind::Gaussian => {
                let z = (x - self.mu) / self.sigma;
                -0.5 * z * z - self.sigma.ln() - 0.5 * ln2pi
            }
            DurationKind::Lognormal => {
                let z = (x.ln() - self.mu) / self.sigma;
                -0.5 * z * z - self.sigma.ln() - 0.5 * ln2pi - x.ln()
            }
        }
    }

    /// The table over `1..=d_max` samples of `dt`.
    fn table(&self, dt: f64, d_max: usize) -> DurationTable {
        DurationTable::from_log_density(d_max, |d| self.log_density(d as f64 * dt))
    }

    /// The distribution of weighted durations `(d dt, w)` (weights summing to > 0), its spread
    /// kept at least one sample `dt`.
    fn fitted(kind: DurationKind, samples: &[(f64, f64)], dt: f64) -> Duration {
        let value = |x: f64| match kind {
            DurationKind::Gaussian => x,
            DurationKind::Lognormal => x.ln(),
        };
        let total: f64 = samples.iter().map(|s| s.1).sum();
        let mu = samples.iter().map(|&(x, w)| w * value(x)).sum::<f64>() / total;
        let var = samples
            .iter()
            .map(|&(x, w)| w * (value(x) - mu).powi(2))
            .sum::<f64>()
            / total;
        let floor = match kind {
            DurationKind::Gaussian => dt,
            DurationKind::Lognormal => dt / mu.exp(),
        };
        Duration {
            kind,
            mu,
            sigma: var.sqrt().max(floor),
        }
    }
}

/// A Gaussian state: mean, covariance and its Cholesky factor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct State {
    /// The mean feature row.
    pub mean: Vec<f64>,
    /// The covariance, row-major D x D.
    pub covariance: Vec<f64>,
    /// Its lower Cholesky factor, row-major.
    chol: Vec<f64>,
    /// `ln det` of the covariance.
    log_det: f64,
}

impl State {
    /// The state of weighted samples (`weights` per row of `rows`), `reg` added to the diagonal.
    fn fitted<'a>(
        rows: impl Iterator<Item = (&'a [f64], f64)> + Clone,
        dim: usize,
        reg: f64,
        what: &str,
    ) -> Result<State> {
        let total: f64 = rows.clone().map(|r| r.1).sum();
        if !(total > 0.0) {
            return Err(Error::Data(format!(
                "{what} explains no sample: the model has more states than the data support (fewer tasks or states per task)"
            )));
        }
        let mut mean = vec![0.0; dim];
        for (r, w) in rows.clone() {
            for (m, v) in mean.iter_mut().zip(r) {
                *m += w * v;
            }
        }
        mean.iter_mut().for_each(|m| *m /= total);
        let mut cov = vec![0.0; dim * dim];
        for (r, w) in rows {
            for i in 0..dim {
                let di = r[i] - mean[i];
                for j in 0..=i {
                    cov[i * dim + j] += w * di * (r[j] - mean[j]);
                }
            }
        }
        for i in 0..dim {
            for j in 0..=i {
                cov[i * dim + j] /= total;
                cov[j * dim + i] = cov[i * dim + j];
            }
            cov[i * dim + i] += reg;
        }
        State::new(mean, cov, what)
    }

    fn new(mean: Vec<f64>, covariance: Vec<f64>, what: &str) -> Result<State> {
        let dim = mean.len();
        let m = nalgebra::DMatrix::from_row_slice(dim, dim, &covariance);
        let l = crate::math::gaussian::cholesky_lower(&m, what)?;
        let log_det = crate::math::gaussian::log_det_from_chol(&l);
        let chol = (0..dim * dim).map(|k| l[(k / dim, k % dim)]).collect();
        Ok(State {
            mean,
            covariance,
            chol,
            log_det,
        })
    }

    /// The log-density of a row; `z` is scratch of the dimension.
    fn log_pdf(&self, x: &[f64], z: &mut [f64]) -> f64 {
        let dim = self.mean.len();
        let mut q = 0.0;
        for i in 0..dim {
            let mut s = x[i] - self.mean[i];
            for j in 0..i {
                s -= self.chol[i * dim + j] * z[j];
            }
            z[i] = s / self.chol[i * dim + i];
            q += z[i] * z[i];
        }
        -0.5 * (q + dim as f64 * (2.0 * std::f64::consts::PI).ln() + self.log_det)
    }
}

/// A fitted sequence model (see the module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SequenceModel {
    /// Tasks K.
    pub n_tasks: usize,
    /// States per task.
    pub states_per_task: usize,
    /// Feature dimension D.
    pub dim: usize,
    /// The demonstrations' time step (s).
    pub dt: f64,
    /// The longest duration a state may have, in samples (the longest demonstration's length).
    pub d_max: usize,
    /// The states, in order (task k's are `k P .. (k + 1) P`).
    pub states: Vec<State>,
    /// Their durations.
    pub durations: Vec<Duration>,
    /// What EM did.
    pub(crate) report: EmReport,
}

impl SequenceModel {
    /// Fits the model to `demos` (same feature dimension and time step) by EM.
    ///
    /// # Errors
    ///
    /// Bad settings; no demonstration; demonstrations of other dimensions or time steps; one with
    /// fewer than two samples per state (it cannot hold every task); a state that explains no
    /// sample; a non-finite likelihood (degenerate data: raise `reg_covar`). Errors name the
    /// demonstration by its index.
    pub fn fit(demos: &[SequenceDemo], config: &SequenceConfig) -> Result<SequenceModel> {
        config.check()?;
        let (dim, dt) = check_demos(demos, config)?;
        let d_max = demos.iter().map(SequenceDemo::len).max().unwrap_or(0);
        let start = |rng: &mut rand::rngs::StdRng| fit::start(demos, config, (dim, dt, d_max), rng);
        let (fit, report) = em::best_of(1, config, start, |f: &mut fit::Fit<'_>| {
            em::iterate(f, config, "sequence EM").map_err(|e| match f.impossible {
                Some(i) => Error::Data(format!(
                    "demonstration {i} ({} samples) has no segmentation with a finite probability under the model fitted to the others: one of its tasks lasts far longer or shorter than theirs (more than 9.6 spreads of a state's duration); fit it apart or with more demonstrations of its pace",
                    demos[i].len()
                )),
                None => e,
            })
        })?;
        let mut model = fit.model;
        model.report = report;
        Ok(model)
    }

    /// States S.
    pub fn n_states(&self) -> usize {
        self.states.len()
    }

    /// Whether EM converged before `max_iter`.
    pub fn converged(&self) -> bool {
        self.report.converged
    }

    /// EM iterations run.
    pub fn n_iter(&self) -> usize {
        self.report.n_iter
    }

    /// The mean log-likelihood per sample at the last E-step.
    pub fn lower_bound(&self) -> f64 {
        self.report.lower_bound
    }

    /// The lower bound at every iteration.
    pub fn lower_bound_history(&self) -> &[f64] {
        &self.report.lower_bound_history
    }

    /// The emission prefix sums of a demonstration, S rows of T + 1.
    fn prefix(&self, demo: &SequenceDemo) -> Vec<f64> {
        let (n, s_count) = (demo.len(), self.n_states());
        let mut prefix = vec![0.0; s_count * (n + 1)];
        let mut z = vec![0.0; self.dim];
        for (s, state) in self.states.iter().enumerate() {
            let row = &mut prefix[s * (n + 1)..(s + 1) * (n + 1)];
            for u in 0..n {
                row[u + 1] = row[u] + state.log_pdf(demo.row(u), &mut z);
            }
        }
        prefix
    }

    pub(crate) fn tables(&self) -> Vec<DurationTable> {
        self.durations
            .iter()
            .map(|d| d.table(self.dt, self.d_max))
            .collect()
    }

    fn check_demo(&self, demo: &SequenceDemo) -> Result<()> {
        if demo.dim != self.dim {
            return Err(Error::invalid(
                "x",
                format!("{} features, but the model has {}", demo.dim, self.dim),
            ));
        }
        if (demo.dt() - self.dt).abs() > STEP_TOLERANCE * self.dt {
            return Err(Error::invalid(
                "t",
                format!(
                    "a time step of {} s, but the model's is {} s (resample the demonstration)",
                    demo.dt(),
                    self.dt
                ),
            ));
        }
        if demo.len() < self.n_states() {
            return Err(Error::invalid(
                "t",
                format!(
                    "{} samples, fewer than the model's {} states",
                    demo.len(),
                    self.n_states()
                ),
            ));
        }
        Ok(())
    }

    /// The log-likelihood of a demonstration and its state occupancy posteriors (T rows of S).
    pub fn posteriors(&self, demo: &SequenceDemo) -> Result<(f64, Vec<f64>)> {
        self.check_demo(demo)?;
        let (ll, occ, _) = self.expectations(demo, &self.tables());
        if !ll.is_finite() {
            return Err(self.impossible(demo));
        }
        Ok((ll, occ))
    }

    /// One demonstration's E-step under the duration `tables`: its log-likelihood, state
    /// occupancies (T rows of S) and duration posteriors (per state, over its table); the
    /// posteriors are zeros when the log-likelihood is not finite.
    pub(crate) fn expectations(
        &self,
        demo: &SequenceDemo,
        tables: &[DurationTable],
    ) -> (f64, Vec<f64>, Vec<Vec<f64>>) {
        let prefix = self.prefix(demo);
        let lat = Lattice {
            t_len: demo.len(),
            prefix: &prefix,
            durations: tables,
        };
        let (mut p, mut g) = (Passes::default(), Vec::new());
        lat.passes(&mut p, &mut g);
        let mut occ = vec![0.0; demo.len() * self.n_states()];
        let mut eta: Vec<Vec<f64>> = tables.iter().map(|t| vec![0.0; t.logp.len()]).collect();
        if p.log_likelihood.is_finite() {
            lat.posteriors(&p, &mut g, &mut occ, &mut eta);
        }
        (p.log_likelihood, occ, eta)
    }

    /// The most probable segmentation of a demonstration: the first sample of each state.
    ///
    /// # Errors
    ///
    /// A demonstration that does not fit the model (dimension, step, length), or whose
    /// durations the model gives no probability (e.g. a task far slower than any it learned).
    pub fn segment_states(&self, demo: &SequenceDemo) -> Result<Vec<usize>> {
        self.check_demo(demo)?;
        let prefix = self.prefix(demo);
        let tables = self.tables();
        let lat = Lattice {
            t_len: demo.len(),
            prefix: &prefix,
            durations: &tables,
        };
        lat.viterbi(&mut Vec::new())
            .map(|(starts, _)| starts)
            .ok_or_else(|| self.impossible(demo))
    }

    /// The error of a demonstration no segmentation of which has a finite probability.
    fn impossible(&self, demo: &SequenceDemo) -> Error {
        Error::Data(format!(
            "no segmentation of this demonstration ({} samples, {:.3} s) has a finite probability under the model: its tasks' durations are outside the learned ones",
            demo.len(),
            demo.len() as f64 * self.dt
        ))
    }

    /// The task of each sample of a demonstration, by [`SequenceModel::segment_states`].
    pub fn segment(&self, demo: &SequenceDemo) -> Result<Vec<usize>> {
        let starts = self.segment_states(demo)?;
        let mut task = vec![0; demo.len()];
        for (s, &first) in starts.iter().enumerate() {
            let end = starts.get(s + 1).copied().unwrap_or(demo.len());
            task[first..end].fill(s / self.states_per_task);
        }
        Ok(task)
    }

    /// When each task hands over to the next in a demonstration (K - 1 times, in its time: the
    /// time of the next task's first sample).
    pub fn switch_times(&self, demo: &SequenceDemo) -> Result<Vec<f64>> {
        let starts = self.segment_states(demo)?;
        Ok((1..self.n_tasks)
            .map(|k| demo.t[starts[k * self.states_per_task]])
            .collect())
    }
}

/// When the tasks hand over, over several demonstrations: per switch (K - 1), the mean and the
/// standard deviation (over demonstrations, `1/n`) of its time from each demonstration's start.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SwitchStats {
    /// Mean switch times (s from the start), increasing.
    pub mean: Vec<f64>,
    /// Their standard deviations (s).
    pub std: Vec<f64>,
    /// The mean duration of the demonstrations (s, from the first sample to one step past the
    /// last).
    pub duration: f64,
}

impl SwitchStats {
    /// The statistics of `switches` (one list of K - 1 times from its start per
    /// demonstration) of demonstrations lasting `durations`.
    pub fn of(switches: &[Vec<f64>], durations: &[f64]) -> SwitchStats {
        let n = switches.len().max(1) as f64;
        let k = switches.first().map_or(0, Vec::len);
        let mean: Vec<f64> = (0..k)
            .map(|j| switches.iter().map(|s| s[j]).sum::<f64>() / n)
            .collect();
        let std = (0..k)
            .map(|j| {
                (switches
                    .iter()
                    .map(|s| (s[j] - mean[j]).powi(2))
                    .sum::<f64>()
                    / n)
                    .sqrt()
            })
            .collect();
        SwitchStats {
            mean,
            std,
            duration: durations.iter().sum::<f64>() / n,
        }
    }

    /// Task activations at `times` (rows of K, each summing to 1; docs/METHOD.md 12.4): task k
    /// is active from the (k-1)-th switch to the k-th, each switch a Gaussian CDF
    /// `Φ((t - m_j) / s_j)` of its mean and spread (at least `min_spread`). With
    /// `B_j(t) = max(1 - Φ_j(t), B_{j-1}(t))` (still before switch j; `B_{-1} = 0`,
    /// `B_{K-1} = 1`), `π_k(t) = B_k(t) - B_{k-1}(t)`.
    pub fn activations(&self, times: &[f64], min_spread: f64) -> Vec<f64> {
        let k = self.mean.len() + 1;
        let phi = |j: usize, t: f64| {
            let s = self.std[j].max(min_spread).max(1e-12);
            0.5 * libm::erfc(-(t - self.mean[j]) / (s * std::f64::consts::SQRT_2))
        };
        let mut out = Vec::with_capacity(times.len() * k);
        for &t in times {
            // "Still before switch j" is 1 - Φ_j, kept non-decreasing in j (a later switch
            // cannot come first); its differences are the activations and sum to 1.
            let mut below = 0.0;
            for j in 0..k {
                let b = if j + 1 == k {
                    1.0
                } else {
                    (1.0 - phi(j, t)).max(below)
                };
                out.push(b - below);
                below = b;
            }
        }
        out
    }
}

impl SequenceModel {
    /// The switch times of each demonstration (from its start) and their statistics.
    pub fn switch_stats(&self, demos: &[SequenceDemo]) -> Result<(Vec<Vec<f64>>, SwitchStats)> {
        let mut all = Vec::with_capacity(demos.len());
        for (i, d) in demos.iter().enumerate() {
            let s = self.switch_times(d).map_err(|e| match e {
                Error::Data(m) => Error::Data(format!("demonstration {i}: {m}")),
                Error::InvalidInput { what, message } => {
                    Error::invalid(format!("demos[{i}].{what}"), message)
                }
                other => other,
            })?;
            all.push(s.iter().map(|t| t - d.t[0]).collect::<Vec<f64>>());
        }
        let durations: Vec<f64> = demos.iter().map(|d| d.len() as f64 * self.dt).collect();
        let stats = SwitchStats::of(&all, &durations);
        Ok((all, stats))
    }
}

/// Checks the demonstrations against each other and the settings; their dimension and step.
fn check_demos(demos: &[SequenceDemo], config: &SequenceConfig) -> Result<(usize, f64)> {
    let Some(first) = demos.first() else {
        return Err(Error::invalid("demos", "no demonstration to fit"));
    };
    let (dim, dt) = (first.dim, first.dt());
    let need = 2 * config.states();
    for (i, d) in demos.iter().enumerate() {
        if d.dim != dim {
            return Err(Error::invalid(
                format!("demos[{i}]"),
                format!("{} features, but demonstration 0 has {dim}", d.dim),
            ));
        }
        if (d.dt() - dt).abs() > STEP_TOLERANCE * dt {
            return Err(Error::invalid(
                format!("demos[{i}]"),
                format!(
                    "a time step of {} s, but demonstration 0's is {dt} s (resample them onto one step)",
                    d.dt()
                ),
            ));
        }
        if d.len() < need {
            return Err(Error::invalid(
                format!("demos[{i}]"),
                format!(
                    "{} samples cannot hold {} tasks of {} states (at least two samples each: {need})",
                    d.len(),
                    config.n_tasks,
                    config.states_per_task
                ),
            ));
        }
    }
    Ok((dim, dt))
}
