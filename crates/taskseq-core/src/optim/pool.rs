//! Evaluating many parameter vectors at once: the [`BatchEvaluator`] the optimizers call, the
//! [`RolloutPool`] of worker threads with one workspace each that the planner provides, and the
//! [`ParallelJobs`] runner for independent jobs such as multi-start descents.

use std::sync::Mutex;

use crate::error::{Error, Result};

/// Evaluates a batch of parameter vectors; returns one cost per vector, in order.
pub trait BatchEvaluator: Sync {
    /// Costs of `thetas`, in the same order.
    fn evaluate(&self, thetas: &[Vec<f64>]) -> Vec<f64>;

    /// True when the caller wants the optimization to stop (the sampling loop then returns what
    /// it has at the next generation). Default: never.
    fn stopped(&self) -> bool {
        false
    }

    /// True when the batches must come one at a time in a fixed order (an ask/tell driver hands
    /// them to the caller one by one): the optimizers then run their repetitions one after
    /// another instead of side by side, with the same result. Default: false.
    fn in_order(&self) -> bool {
        false
    }
}

impl<F: Fn(&[Vec<f64>]) -> Vec<f64> + Sync> BatchEvaluator for F {
    fn evaluate(&self, thetas: &[Vec<f64>]) -> Vec<f64> {
        self(thetas)
    }
}

/// The number of threads a `threads` setting means: itself, or for 0 every core this process
/// may use (1 when that is unknown).
pub fn thread_count(threads: usize) -> usize {
    if threads == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        threads
    }
}

/// A pool of worker threads, each owning a workspace `W`, that evaluates `f(theta, &mut W)` for a
/// batch of thetas in parallel.
pub struct RolloutPool<W, F> {
    pool: rayon::ThreadPool,
    workspaces: Vec<Mutex<W>>,
    f: F,
    stop: Option<std::sync::Arc<std::sync::atomic::AtomicBool>>,
}

impl<W: Send, F: Fn(&[f64], &mut W) -> f64 + Sync> RolloutPool<W, F> {
    /// A pool of `threads` workers (0: all cores), each with a workspace from `make`.
    ///
    /// Each worker makes its own workspace on its own thread, so the workspaces' buffers come
    /// from that thread's allocator arena and never share a cache line with another worker's
    /// (allocated one after the other on one thread, the buffers of two workspaces sat side by
    /// side, and two workers writing them slowed each other down).
    pub fn new(threads: usize, make: impl Fn() -> W + Sync, f: F) -> Result<Self> {
        let threads = thread_count(threads);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name(|i| format!("taskseq-rollout-{i}"))
            .build()
            .map_err(|e| Error::Runtime(format!("cannot start {threads} rollout threads: {e}")))?;
        let workspaces = pool.broadcast(|_| Mutex::new(make())).into_iter().collect();
        Ok(RolloutPool {
            pool,
            workspaces,
            f,
            stop: None,
        })
    }

    /// Runs `f` on one of the pool's threads (the caller waits). An optimizer run this way
    /// evaluates each batch from inside the pool: the thread that submits the batch works on it
    /// at once and only the others are woken, instead of waking every worker from outside for
    /// each batch (on a VM a sleeping vCPU takes a while to come back, batch after batch).
    pub fn install<R: Send>(&self, f: impl FnOnce() -> R + Send) -> R {
        self.pool.install(f)
    }

    /// The pool's [`BatchEvaluator::stopped`] reads `flag` (set from another thread to stop the
    /// optimizer running on the pool).
    pub fn with_stop(mut self, flag: std::sync::Arc<std::sync::atomic::AtomicBool>) -> Self {
        self.stop = Some(flag);
        self
    }

    /// Number of worker threads.
    pub fn threads(&self) -> usize {
        self.workspaces.len()
    }
}

/// Runs independent jobs `f(0), ..., f(n - 1)` concurrently (e.g. the starts of a multi-start
/// optimizer). An implementation may run them in any order on any threads; callers write each
/// job's result into its own slot, so results never depend on the order.
pub trait ParallelJobs: Sync {
    /// Runs `f(i)` for every i in `0..n` and returns when all are done.
    fn run_jobs(&self, n: usize, f: &(dyn Fn(usize) + Sync));
}

/// One job after the other on the calling thread.
pub struct Sequential;

impl ParallelJobs for Sequential {
    fn run_jobs(&self, n: usize, f: &(dyn Fn(usize) + Sync)) {
        (0..n).for_each(f);
    }
}

impl<W: Send, F: Fn(&[f64], &mut W) -> f64 + Sync> ParallelJobs for RolloutPool<W, F> {
    fn run_jobs(&self, n: usize, f: &(dyn Fn(usize) + Sync)) {
        use rayon::prelude::*;
        self.pool
            .install(|| (0..n).into_par_iter().with_max_len(1).for_each(f));
    }
}

impl<W: Send, F: Fn(&[f64], &mut W) -> f64 + Sync> BatchEvaluator for RolloutPool<W, F> {
    fn evaluate(&self, thetas: &[Vec<f64>]) -> Vec<f64> {
        use rayon::prelude::*;
        self.pool.install(|| {
            thetas
                .par_iter()
                .with_max_len(1)
                .map(|theta| {
                    let i = rayon::current_thread_index().unwrap_or(0) % self.workspaces.len();
                    let mut ws = self.workspaces[i].lock().unwrap_or_else(|p| p.into_inner());
                    (self.f)(theta, &mut ws)
                })
                .collect()
        })
    }

    fn stopped(&self) -> bool {
        self.stop
            .as_ref()
            .is_some_and(|f| f.load(std::sync::atomic::Ordering::Relaxed))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::optim::Weighting;
    use crate::optim::pi2::{Pi2Settings, pi2};

    #[test]
    fn pool_results_do_not_depend_on_the_thread_count() {
        let f = |t: &[f64], ws: &mut Vec<f64>| {
            ws.clear();
            ws.extend_from_slice(t);
            ws.iter().map(|v| v.sin()).sum::<f64>()
        };
        let thetas: Vec<Vec<f64>> = (0..17).map(|i| vec![i as f64 * 0.1, 1.0]).collect();
        let p1 = RolloutPool::new(1, Vec::new, f).unwrap();
        let p3 = RolloutPool::new(3, Vec::new, f).unwrap();
        assert_eq!(p1.evaluate(&thetas), p3.evaluate(&thetas));
        let s = Pi2Settings {
            updates: 5,
            rollouts: 4,
            repetitions: 2,
            temperature: 0.3,
            noise_variance: 0.1,
            weighting: Weighting::Paper,
            covariance_decay: 0.9,
            seed: 9,
            patience: None,
            max_evaluations: None,
        };
        let a = pi2(2, &s, &p1, &|_| {});
        let b = pi2(2, &s, &p3, &|_| {});
        assert_eq!(a, b);
    }
}
