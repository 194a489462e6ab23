//! Ask/tell: a sampling optimizer turned inside out, so that its caller evaluates the batches
//! (on a robot, in another program, days apart) and hands the costs back.
//!
//! [`Driver`] runs the optimizer on a thread of its own with a [`BatchEvaluator`] that hands
//! each batch out and waits for its costs. The optimizer's code is the one [`crate::optim::run`]
//! loop every plan runs, unchanged, so that what the caller is asked and how it updates are the
//! plan's own, bit for bit; the evaluator asks for its batches [in
//! order](BatchEvaluator::in_order), so the repetitions run one after the other. The thread
//! waits (without spinning) while the caller evaluates.
//!
//! The optimizer is deterministic given the costs it is told (its noise comes from
//! [`crate::optim::noise_stream`]), so a driver's whole state is the list of costs told so far:
//! starting again and telling them again reaches the same point ([`Driver::replay`]).
//!
//! ```
//! use taskseq_core::optim::asktell::Driver;
//! use taskseq_core::optim::cmaes::{BlackBoxSettings, cmaes};
//!
//! let s = BlackBoxSettings { generations: 10, population: 6, repetitions: 1, initial_variance: 0.1,
//!     seed: 3, max_evaluations: None, patience: None };
//! let mut d = Driver::start(move |eval, progress| cmaes(2, &s, eval, progress))?;
//! while let Some(batch) = d.ask() {
//!     let costs: Vec<f64> = batch.iter().map(|t| (t[0] - 1.0).powi(2) + t[1] * t[1]).collect();
//!     d.tell(&costs)?;
//! }
//! let (theta, cost) = d.best().unwrap();
//! assert!(cost < 1.0 && theta.len() == 2);
//! # Ok::<(), taskseq_core::Error>(())
//! ```

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::thread::JoinHandle;

use crate::error::{Error, Result};
use crate::optim::{BatchEvaluator, OptimResult, Progress};

/// What the optimizer's thread says to the driver.
enum Said {
    /// The next batch to evaluate, with the best so far and the last progress report.
    Batch(Vec<Vec<f64>>, Option<Best>, Option<Progress>),
    /// The optimizer finished.
    Done(Box<OptimResult>),
    /// The optimizer panicked (a bug): its message.
    Failed(String),
}

/// The best Theta whose noise-free cost was recorded so far, and that cost.
type Best = (Vec<f64>, f64);

/// The optimizer thread's side: its evaluator and what the progress reports add to the best.
struct Channel {
    said: Sender<Said>,
    told: Mutex<Receiver<Vec<f64>>>,
    /// The driver is gone: every evaluation fails at once and the optimizer stops.
    gone: AtomicBool,
    /// The first Theta of the batch evaluated last (the distribution's mean whose cost the next
    /// progress report records), the best so far, and the last report.
    seen: Mutex<(Vec<f64>, Option<Best>, Option<Progress>)>,
}

impl Channel {
    fn seen(&self) -> std::sync::MutexGuard<'_, (Vec<f64>, Option<Best>, Option<Progress>)> {
        self.seen.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// A progress report of [`crate::optim::run`]: the cost of the mean just evaluated, which
    /// was the first Theta of the last batch; it becomes the best when strictly lower (or the
    /// first finite one), the rule `run` records its best by.
    fn report(&self, p: Progress) {
        let mut seen = self.seen();
        let (first, best, last) = &mut *seen;
        let lower = best
            .as_ref()
            .is_none_or(|b| p.cost < b.1 || !b.1.is_finite() && p.cost.is_finite());
        if lower {
            *best = Some((first.clone(), p.cost));
        }
        *last = Some(p);
    }
}

impl BatchEvaluator for Channel {
    fn evaluate(&self, thetas: &[Vec<f64>]) -> Vec<f64> {
        let failed = || vec![f64::INFINITY; thetas.len()];
        if self.gone.load(Ordering::Relaxed) {
            return failed();
        }
        let (best, last) = {
            let mut seen = self.seen();
            seen.0.clone_from(&thetas[0]);
            (seen.1.clone(), seen.2)
        };
        let told = self.told.lock().unwrap_or_else(|p| p.into_inner());
        if self
            .said
            .send(Said::Batch(thetas.to_vec(), best, last))
            .is_err()
        {
            self.gone.store(true, Ordering::Relaxed);
            return failed();
        }
        let Ok(costs) = told.recv() else {
            self.gone.store(true, Ordering::Relaxed);
            return failed();
        };
        let mut seen = self.seen();
        // Theta_0's cost, the first one told, is the best before any update (as in `run`).
        if seen.1.is_none() {
            seen.1 = Some((thetas[0].clone(), costs[0]));
        }
        costs
    }

    fn stopped(&self) -> bool {
        self.gone.load(Ordering::Relaxed)
    }

    fn in_order(&self) -> bool {
        true
    }
}

/// A sampling optimizer driven by ask/tell (see the module docs).
pub struct Driver {
    batch: Option<Vec<Vec<f64>>>,
    best: Option<Best>,
    progress: Option<Progress>,
    result: Option<OptimResult>,
    /// Why the optimizer stopped without a result (it panicked).
    failure: Option<String>,
    told: Option<Sender<Vec<f64>>>,
    /// In a mutex only so that a driver can be shared (it is read through `&mut self`).
    said: Mutex<Receiver<Said>>,
    thread: Option<JoinHandle<()>>,
    batches: usize,
}

impl std::fmt::Debug for Driver {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Driver")
            .field("batches_told", &self.batches)
            .field("pending", &self.batch.as_ref().map(Vec::len))
            .field("best_cost", &self.best.as_ref().map(|b| b.1))
            .field("done", &self.result.is_some())
            .finish()
    }
}

impl Driver {
    /// Starts `run` (one of [`crate::optim::run`]'s optimizers: PI², PI^BB-CMA, CMA-ES) on its
    /// own thread and waits for its first batch (Theta_0 alone, whose cost is J(Theta_0)).
    pub fn start(
        run: impl FnOnce(&dyn BatchEvaluator, &(dyn Fn(Progress) + Sync)) -> OptimResult
        + Send
        + 'static,
    ) -> Result<Driver> {
        let (said_tx, said) = channel();
        let (told, told_rx) = channel();
        let channel = Channel {
            said: said_tx,
            told: Mutex::new(told_rx),
            gone: AtomicBool::new(false),
            seen: Mutex::new((Vec::new(), None, None)),
        };
        let thread = std::thread::Builder::new()
            .name("taskseq-asktell".into())
            .spawn(move || {
                let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                    run(&channel, &|p| channel.report(p))
                }));
                let message = match outcome {
                    Ok(r) => Said::Done(Box::new(r)),
                    Err(e) => Said::Failed(
                        e.downcast_ref::<String>()
                            .cloned()
                            .or_else(|| e.downcast_ref::<&str>().map(|s| (*s).to_owned()))
                            .unwrap_or_else(|| "a panic without a message".into()),
                    ),
                };
                // The driver may be gone; then nobody is told.
                let _ = channel.said.send(message);
            })
            .map_err(|e| Error::Runtime(format!("cannot start the ask/tell thread: {e}")))?;
        let mut d = Driver {
            batch: None,
            best: None,
            progress: None,
            result: None,
            failure: None,
            told: Some(told),
            said: Mutex::new(said),
            thread: Some(thread),
            batches: 0,
        };
        d.listen();
        d.failed()?;
        Ok(d)
    }

    /// Starts `run` and tells it `told` (the costs of its first batches, as [`Driver::told`]
    /// would list them), reaching the state in which they were told. A list that does not fit
    /// the batches asked (a batch of another size, or more batches than the optimizer asks) is
    /// an error naming the batch.
    pub fn replay(
        run: impl FnOnce(&dyn BatchEvaluator, &(dyn Fn(Progress) + Sync)) -> OptimResult
        + Send
        + 'static,
        told: &[Vec<f64>],
    ) -> Result<Driver> {
        let mut d = Driver::start(run)?;
        for (k, costs) in told.iter().enumerate() {
            let asked = d.ask().map_or(0, <[Vec<f64>]>::len);
            if asked != costs.len() {
                return Err(Error::invalid(
                    "told",
                    format!(
                        "batch {k} has {} costs but the optimizer asks {}: the state does not belong to this optimizer",
                        costs.len(),
                        if asked == 0 {
                            "nothing more (it finished)".to_owned()
                        } else {
                            format!("{asked} Thetas")
                        }
                    ),
                ));
            }
            d.tell(costs)?;
        }
        Ok(d)
    }

    /// Reads the optimizer's next message.
    fn listen(&mut self) {
        let said = self.said.get_mut().unwrap_or_else(|p| p.into_inner());
        match said.recv() {
            Ok(Said::Batch(batch, best, progress)) => {
                self.batch = Some(batch);
                self.best = best;
                self.progress = progress;
            }
            Ok(Said::Done(r)) => {
                self.batch = None;
                self.best = Some((r.best_theta.clone(), r.best_cost));
                self.result = Some(*r);
                self.told = None;
                self.join();
            }
            Ok(Said::Failed(why)) => {
                self.batch = None;
                self.failure = Some(why);
                self.told = None;
                self.join();
            }
            Err(_) => {
                self.batch = None;
                self.failure = Some("the optimizer's thread ended without a result".into());
                self.told = None;
            }
        }
    }

    fn join(&mut self) {
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }

    fn failed(&self) -> Result<()> {
        match &self.failure {
            Some(why) => Err(Error::Runtime(format!(
                "the optimizer stopped ({why}); this is a bug: please report it with the schedule"
            ))),
            None => Ok(()),
        }
    }

    /// The batch to evaluate next (its Thetas in order), or None once the optimizer finished.
    pub fn ask(&self) -> Option<&[Vec<f64>]> {
        self.batch.as_deref()
    }

    /// Tells the costs of the batch asked, in its order (`+inf` for a failed evaluation), and
    /// waits for the next batch or the result. A refused call (no batch pending, a count that
    /// does not match, a NaN or `-inf`) changes nothing.
    pub fn tell(&mut self, costs: &[f64]) -> Result<()> {
        self.failed()?;
        let Some(batch) = &self.batch else {
            return Err(Error::invalid(
                "costs",
                "the optimizer finished: there is no batch to tell (see the result)",
            ));
        };
        if costs.len() != batch.len() {
            return Err(Error::invalid(
                "costs",
                format!(
                    "{} costs for a batch of {} Thetas: tell one cost per Theta asked, in order",
                    costs.len(),
                    batch.len()
                ),
            ));
        }
        if let Some((i, c)) = costs
            .iter()
            .enumerate()
            .find(|(_, c)| c.is_nan() || **c == f64::NEG_INFINITY)
        {
            return Err(Error::invalid(
                "costs",
                format!("cost {i} is {c}: a cost is a number, or +inf for a failed evaluation"),
            ));
        }
        let Some(told) = &self.told else {
            return Err(Error::Runtime("the optimizer's thread is gone".into()));
        };
        if told.send(costs.to_vec()).is_err() {
            self.batch = None;
            self.failure = Some("the optimizer's thread ended without a result".into());
            return self.failed();
        }
        self.batches += 1;
        self.listen();
        self.failed()
    }

    /// The best Theta whose noise-free cost was recorded so far (Theta_0's once told, then the
    /// mean after each update when lower), and that cost; after the end, the result's best.
    pub fn best(&self) -> Option<(&[f64], f64)> {
        self.best.as_ref().map(|(t, c)| (t.as_slice(), *c))
    }

    /// The optimizer's last progress report (None before the first update).
    pub fn progress(&self) -> Option<Progress> {
        self.progress
    }

    /// The optimizer's result, once it finished.
    pub fn result(&self) -> Option<&OptimResult> {
        self.result.as_ref()
    }

    /// How many batches were told so far.
    pub fn batches_told(&self) -> usize {
        self.batches
    }
}

impl Drop for Driver {
    /// Stops the optimizer: its evaluations fail at once, it returns within a generation, and
    /// its thread is joined.
    fn drop(&mut self) {
        self.told = None;
        self.join();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::optim::cmaes::{BlackBoxSettings, cmaes};
    use crate::optim::{Pi2Settings, Weighting, pi2};

    fn bowl(t: &[f64]) -> f64 {
        t.iter()
            .enumerate()
            .map(|(i, x)| (x - 0.1 * i as f64).powi(2))
            .sum()
    }

    fn settings() -> BlackBoxSettings {
        BlackBoxSettings {
            generations: 6,
            population: 5,
            repetitions: 3,
            initial_variance: 0.05,
            seed: 11,
            max_evaluations: None,
            patience: None,
        }
    }

    /// Driven by ask/tell, CMA-ES and PI² give what they give on a batch evaluator, bit for bit,
    /// and the best the driver tracks during the run is the result's at the end.
    #[test]
    fn asktell_is_the_optimizer() {
        let batch = |ts: &[Vec<f64>]| ts.iter().map(|t| bowl(t)).collect::<Vec<f64>>();
        let s = settings();
        let direct = cmaes(4, &s, &batch, &|_| {});
        let mut d = Driver::start(move |e, p| cmaes(4, &s, e, p)).unwrap();
        let mut lowest = f64::INFINITY;
        while let Some(b) = d.ask() {
            let costs = batch(b);
            d.tell(&costs).unwrap();
            if let Some((_, c)) = d.best() {
                assert!(c <= lowest || lowest.is_infinite());
                lowest = c;
            }
        }
        assert_eq!(d.result(), Some(&direct));
        assert_eq!(d.best(), Some((&direct.best_theta[..], direct.best_cost)));
        let p = Pi2Settings {
            updates: 5,
            rollouts: 4,
            repetitions: 2,
            temperature: 0.3,
            noise_variance: 1e-2,
            weighting: Weighting::PiBb,
            covariance_decay: 0.9,
            seed: 2,
            patience: None,
            max_evaluations: None,
        };
        let direct = pi2(3, &p, &batch, &|_| {});
        let told: Vec<Vec<f64>> = {
            let mut d = Driver::start({
                let p = p.clone();
                move |e, r| pi2(3, &p, e, r)
            })
            .unwrap();
            let mut told = Vec::new();
            while let Some(b) = d.ask() {
                let c = batch(b);
                d.tell(&c).unwrap();
                told.push(c);
            }
            assert_eq!(d.result(), Some(&direct));
            told
        };
        // Replaying the first half reaches the same state; finishing gives the same result.
        let mut d = Driver::replay(move |e, r| pi2(3, &p, e, r), &told[..told.len() / 2]).unwrap();
        while let Some(b) = d.ask() {
            let c = batch(b);
            d.tell(&c).unwrap();
        }
        assert_eq!(d.result(), Some(&direct));
    }

    /// Refused tells change nothing; a dropped driver stops its thread.
    #[test]
    fn refusals_leave_the_driver_usable() {
        let s = settings();
        let mut d = Driver::start(move |e, p| cmaes(4, &s, e, p)).unwrap();
        let s = settings();
        assert_eq!(d.ask().unwrap().len(), 1);
        let e = d.tell(&[1.0, 2.0]).unwrap_err().to_string();
        assert!(e.contains("2 costs for a batch of 1"), "{e}");
        let e = d.tell(&[f64::NAN]).unwrap_err().to_string();
        assert!(e.contains("cost 0 is NaN"), "{e}");
        assert_eq!(d.batches_told(), 0);
        d.tell(&[f64::INFINITY]).unwrap();
        assert_eq!(d.ask().unwrap().len(), 5);
        let told = vec![vec![1.0]];
        let bad = vec![vec![1.0], vec![1.0; 3]];
        let e = Driver::replay(move |e, p| cmaes(4, &s, e, p), &bad)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("batch 1 has 3 costs but the optimizer asks 5"),
            "{e}"
        );
        drop(d);
        let d = Driver::replay(move |e, p| cmaes(4, &settings(), e, p), &told).unwrap();
        assert_eq!(d.batches_told(), 1);
    }
}
