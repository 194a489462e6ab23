//! EM's start and its steps: the hard assignments each initialization makes (docs/METHOD.md
//! 12.3), and the E-step and M-step the crate's EM loop iterates.

use crate::error::{Error, Result};
use crate::mixture::em::{EmReport, EmSteps};
use crate::mixture::sequence::{
    Duration, DurationKind, SequenceConfig, SequenceDemo, SequenceInit, SequenceModel, State,
};

/// The start of EM under `config`: its initialization's hard assignment, as a model.
pub(super) fn start<'a>(
    demos: &'a [SequenceDemo],
    config: &SequenceConfig,
    (dim, dt, d_max): (usize, f64, usize),
    rng: &mut rand::rngs::StdRng,
) -> Result<Fit<'a>> {
    let starts = match config.init {
        _ if config.states_per_task > 1 => task_split(demos, config)?,
        SequenceInit::EqualSplit => equal_split(demos, config)?,
        SequenceInit::Kmeans => kmeans_start(demos, config, dim, rng)?,
    };
    let model = from_assignment(demos, config, (dim, dt, d_max), &starts)?;
    Ok(Fit::new(demos, model))
}

/// The model of hard assignments: per demonstration, the first sample of each state.
fn from_assignment(
    demos: &[SequenceDemo],
    config: &SequenceConfig,
    (dim, dt, d_max): (usize, f64, usize),
    starts: &[Vec<usize>],
) -> Result<SequenceModel> {
    let s_count = config.states();
    let mut states = Vec::with_capacity(s_count);
    let mut durations = Vec::with_capacity(s_count);
    for s in 0..s_count {
        let segments = demos.iter().zip(starts).map(|(d, st)| {
            let end = st.get(s + 1).copied().unwrap_or(d.len());
            (d, st[s]..end)
        });
        let rows = segments
            .clone()
            .flat_map(|(d, r)| r.map(move |u| (d.row(u), 1.0)));
        states.push(State::fitted(
            rows,
            dim,
            config.reg_covar,
            &format!("state {s}"),
        )?);
        let lengths: Vec<(f64, f64)> = segments.map(|(_, r)| (r.len() as f64 * dt, 1.0)).collect();
        // A broad start: at least a quarter of the mean duration.
        let mut dur = Duration::fitted(config.duration, &lengths, dt);
        dur.sigma = dur.sigma.max(match config.duration {
            DurationKind::Gaussian => 0.25 * dur.mu,
            DurationKind::Lognormal => 0.25,
        });
        durations.push(dur);
    }
    Ok(SequenceModel {
        n_tasks: config.n_tasks,
        states_per_task: config.states_per_task,
        dim,
        dt,
        d_max,
        states,
        durations,
        report: EmReport::unfitted(),
    })
}

/// Equal-split initialization.
fn equal_split(demos: &[SequenceDemo], config: &SequenceConfig) -> Result<Vec<Vec<usize>>> {
    let s_count = config.states();
    let starts: Vec<Vec<usize>> = demos
        .iter()
        .map(|d| (0..s_count).map(|s| s * d.len() / s_count).collect())
        .collect();
    Ok(starts)
}

/// The start of chains of several states per task: EM first fits one state per task (from the
/// configured initialization), whose Viterbi segmentation cuts each demonstration into its tasks;
/// each task's part is then split equally among its states. (Started from the equal split
/// itself, EM lets a task's last state drift into the next task, since only the states' order
/// says which task they belong to.)
fn task_split(demos: &[SequenceDemo], config: &SequenceConfig) -> Result<Vec<Vec<usize>>> {
    let coarse = SequenceConfig {
        states_per_task: 1,
        ..config.clone()
    };
    let tasks = SequenceModel::fit(demos, &coarse).map_err(|e| match e {
        Error::Data(m) => Error::Data(format!("the one-state-per-task start: {m}")),
        other => other,
    })?;
    let p = config.states_per_task;
    let mut starts = Vec::with_capacity(demos.len());
    for d in demos {
        let cut = tasks.segment_states(d)?;
        let mut st = Vec::with_capacity(config.states());
        for k in 0..config.n_tasks {
            let (a, b) = (cut[k], cut.get(k + 1).copied().unwrap_or(d.len()));
            st.extend((0..p).map(|j| a + j * (b - a) / p));
        }
        // Every state at least one sample, inside the demonstration: forward, then back.
        for s in 1..st.len() {
            st[s] = st[s].max(st[s - 1] + 1);
        }
        let last = st.len() - 1;
        st[last] = st[last].min(d.len() - 1);
        for s in (1..last).rev() {
            st[s] = st[s].min(st[s + 1] - 1);
        }
        starts.push(st);
    }
    Ok(starts)
}

/// k-means initialization: clusters over every sample, ordered by their members' mean relative
/// time; each demonstration is then cut where its samples' cluster order changes the most
/// plausibly: at the quantiles of the clusters' shares.
fn kmeans_start(
    demos: &[SequenceDemo],
    config: &SequenceConfig,
    dim: usize,
    rng: &mut rand::rngs::StdRng,
) -> Result<Vec<Vec<usize>>> {
    let s_count = config.states();
    let all: Vec<f64> = demos.iter().flat_map(|d| d.x.iter().copied()).collect();
    let n: usize = demos.iter().map(SequenceDemo::len).sum();
    let stop = || config.cancel.is_cancelled();
    let labels = crate::mixture::gmm::kmeans::kmeans_labels(&all, (n, dim, s_count), rng, &stop);
    // Each cluster's mean relative time and share of the samples.
    let mut time = vec![0.0f64; s_count];
    let mut count = vec![0.0f64; s_count];
    let mut k = 0;
    for d in demos {
        for u in 0..d.len() {
            time[labels[k]] += u as f64 / d.len() as f64;
            count[labels[k]] += 1.0;
            k += 1;
        }
    }
    let mut order: Vec<usize> = (0..s_count).collect();
    order.sort_by(|&a, &b| (time[a] / count[a].max(1.0)).total_cmp(&(time[b] / count[b].max(1.0))));
    let total: f64 = count.iter().sum();
    let mut cum = 0.0;
    let shares: Vec<f64> = order
        .iter()
        .map(|&c| {
            let at = cum;
            cum += count[c] / total;
            at
        })
        .collect();
    let starts: Vec<Vec<usize>> = demos
        .iter()
        .map(|d| {
            let mut st: Vec<usize> = shares
                .iter()
                .map(|s| (s * d.len() as f64) as usize)
                .collect();
            for s in 1..s_count {
                st[s] = st[s].max(st[s - 1] + 1).min(d.len() - (s_count - s));
            }
            st
        })
        .collect();
    Ok(starts)
}

/// EM's state: the model and its demonstrations, with the last E-step's posteriors.
pub(super) struct Fit<'a> {
    demos: &'a [SequenceDemo],
    /// The first demonstration the last E-step found impossible under the model, if any.
    pub(super) impossible: Option<usize>,
    /// The model being fitted.
    pub(super) model: SequenceModel,
    /// Per demonstration, T rows of S occupancies.
    occupancy: Vec<Vec<f64>>,
    /// Per state, the duration posterior summed over demonstrations, and its table's `lo`.
    eta: Vec<(usize, Vec<f64>)>,
}

impl<'a> Fit<'a> {
    fn new(demos: &'a [SequenceDemo], model: SequenceModel) -> Fit<'a> {
        Fit {
            demos,
            impossible: None,
            model,
            occupancy: Vec::new(),
            eta: Vec::new(),
        }
    }
}

impl EmSteps<SequenceConfig> for Fit<'_> {
    fn e_step(&mut self, config: &SequenceConfig) -> f64 {
        use rayon::prelude::*;
        let tables = self.model.tables();
        let model = &self.model;
        // The demonstrations side by side; their posteriors are summed in demonstration order,
        // so the result does not depend on the threads.
        let each: Vec<(f64, Vec<f64>, Vec<Vec<f64>>)> = self
            .demos
            .par_iter()
            .with_max_len(1)
            .map(|demo| {
                if config.cancel.is_cancelled() {
                    return (f64::NAN, Vec::new(), Vec::new());
                }
                model.expectations(demo, &tables)
            })
            .collect();
        self.eta = tables
            .iter()
            .map(|t| (t.lo, vec![0.0; t.logp.len()]))
            .collect();
        self.occupancy.clear();
        let (mut total, mut samples) = (0.0, 0usize);
        self.impossible = each.iter().position(|e| e.0 == f64::NEG_INFINITY);
        for (demo, (ll, occ, eta)) in self.demos.iter().zip(each) {
            total += ll;
            samples += demo.len();
            for (acc, e) in self.eta.iter_mut().zip(&eta) {
                acc.1.iter_mut().zip(e).for_each(|(a, b)| *a += b);
            }
            self.occupancy.push(occ);
        }
        total / samples as f64
    }

    fn m_step(&mut self, config: &SequenceConfig, iter: usize) -> Result<()> {
        let (s_count, dim, dt) = (self.model.n_states(), self.model.dim, self.model.dt);
        for s in 0..s_count {
            let rows =
                self.demos.iter().zip(&self.occupancy).flat_map(|(d, occ)| {
                    (0..d.len()).map(move |u| (d.row(u), occ[u * s_count + s]))
                });
            self.model.states[s] = State::fitted(
                rows,
                dim,
                config.reg_covar,
                &format!("state {s} (EM iteration {iter})"),
            )?;
            let (lo, eta) = &self.eta[s];
            let samples: Vec<(f64, f64)> = eta
                .iter()
                .enumerate()
                .map(|(i, &w)| ((lo + i) as f64 * dt, w))
                .collect();
            if samples.iter().map(|s| s.1).sum::<f64>() > 0.0 {
                self.model.durations[s] = Duration::fitted(config.duration, &samples, dt);
            }
        }
        Ok(())
    }
}
