//! The executor's background thread (docs/METHOD.md 11.4): frame changes in, blended
//! references out, through a slot the control thread only ever `try_lock`s.

use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{RecvTimeoutError, Sender, channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use nalgebra::{UnitQuaternion, Vector3};

use super::track::Track;
use crate::error::{Error, Result};
use crate::math::frame::FramePose;
use crate::plan::Reframer;

/// What the control thread and the background thread share.
#[derive(Debug, Default)]
pub(crate) struct Shared {
    /// The newest reference computed and not yet taken.
    slot: Mutex<Option<Box<Track>>>,
    /// A reference the control thread no longer uses, for the background thread to free.
    retired: Mutex<Option<Box<Track>>>,
    /// The last frame change that could not be computed.
    failure: Mutex<Option<String>>,
    /// Frame changes sent and not yet computed.
    pending: AtomicUsize,
    /// The last re-planning's costs over the rest of the plan: from the Theta it started at,
    /// and after (None after a failed one).
    replanned: Mutex<Option<(f64, f64)>>,
    /// The executor's phase and speed (f64 bits), stored by every step.
    phase: AtomicU64,
    speed: AtomicU64,
}

impl Shared {
    /// Stores the phase and speed for the background thread (two atomic stores).
    pub(crate) fn set_progress(&self, phase: f64, speed: f64) {
        self.phase.store(phase.to_bits(), Ordering::Relaxed);
        self.speed.store(speed.to_bits(), Ordering::Relaxed);
    }

    fn progress(&self) -> (f64, f64) {
        (
            f64::from_bits(self.phase.load(Ordering::Relaxed)),
            f64::from_bits(self.speed.load(Ordering::Relaxed)),
        )
    }

    fn free_retired(&self) {
        drop(self.retired.lock().map(|mut g| g.take()));
    }
}

impl Shared {
    /// The newest reference, if one is ready and the slot is free this instant.
    pub(crate) fn try_take(&self) -> Option<Box<Track>> {
        self.slot.try_lock().ok()?.take()
    }

    /// Hands `old` over to be freed; gives it back when the hand-over slot is busy or full.
    pub(crate) fn retire(&self, old: Box<Track>) -> Option<Box<Track>> {
        match self.retired.try_lock() {
            Ok(mut g) if g.is_none() => {
                *g = Some(old);
                None
            }
            _ => Some(old),
        }
    }

    pub(crate) fn pending(&self) -> bool {
        self.pending.load(Ordering::Acquire) > 0
            || self.slot.try_lock().map(|g| g.is_some()).unwrap_or(true)
    }

    fn fail(&self, message: String) {
        if let Ok(mut g) = self.failure.lock() {
            *g = Some(message);
        }
    }

    pub(crate) fn computing(&self) -> bool {
        self.pending.load(Ordering::Acquire) > 0
    }

    pub(crate) fn last_replan(&self) -> Option<(f64, f64)> {
        *self.replanned.try_lock().ok()?
    }

    pub(crate) fn take_failure(&self) -> Option<String> {
        self.failure.lock().ok()?.take()
    }
}

/// One frame change.
pub(crate) struct Request {
    pub(crate) task: usize,
    pub(crate) frame: usize,
    pub(crate) position: Vector3<f64>,
    pub(crate) orientation: Option<UnitQuaternion<f64>>,
    /// Re-plan Theta over the rest of the plan too.
    pub(crate) replan: bool,
}

/// Cost-and-gradient evaluations a re-planning may spend (docs/METHOD.md 11.5).
pub const REPLAN_EVALUATIONS: usize = 20;

/// The wall time a re-planning is given (s): with the two blends (the reframed reference's and
/// the re-planned one's), how far ahead of the phase it starts, at the current speed.
pub const REPLAN_TIME: f64 = 0.1;

/// What the thread keeps: its reframer and the null-space motion of the reference it published
/// last.
struct State {
    reframer: Reframer,
    times: Vec<f64>,
    d: usize,
    theta: Vec<f64>,
    posture: Vec<f64>,
    blend_time: f64,
    /// A re-planning asked for by a batch that newer changes superseded: done with the next.
    replan_carried: bool,
}

impl State {
    /// Computes a batch of frame changes and publishes the new reference; then, if one of them
    /// asked for it, re-plans and publishes again.
    fn serve(&mut self, batch: &[Request], shared: &Shared) {
        let moves: Vec<_> = batch
            .iter()
            .map(|r| {
                let orientation = r
                    .orientation
                    .unwrap_or(self.reframer.pose(r.task, r.frame).orientation);
                (r.task, r.frame, FramePose::new(r.position, orientation))
            })
            .collect();
        let r = match self.reframer.move_frames(&moves) {
            Ok(r) => r,
            Err(e) => return shared.fail(e.to_string()),
        };
        self.publish(&r, shared);
        let wanted = self.replan_carried || batch.iter().any(|r| r.replan);
        if !wanted {
            return;
        }
        // Newer changes are queued: this reference is already stale, re-plan for theirs.
        if shared.pending.load(Ordering::Acquire) > batch.len() {
            self.replan_carried = true;
            return;
        }
        self.replan_carried = false;
        if let Err(e) = self.replan(&r, shared) {
            if let Ok(mut g) = shared.replanned.lock() {
                *g = None;
            }
            shared.fail(format!("re-planning: {e}"));
        }
    }

    /// Theta and the posture again from ahead of the executor's phase, published with `r`.
    fn replan(&mut self, r: &crate::plan::Reframed, shared: &Shared) -> Result<()> {
        let (phase, speed) = shared.progress();
        let dt = self.times[1] - self.times[0];
        let lead = speed.max(0.0) * (REPLAN_TIME + 2.0 * self.blend_time);
        let n0 = ((phase + lead) / dt).ceil() as usize;
        if n0 + 2 > self.times.len() {
            return Err(Error::invalid(
                "replan",
                format!(
                    "too close to the plan's end (phase {phase:.3} s): nothing left to re-plan"
                ),
            ));
        }
        let d = self.d;
        let q0 = self.posture[n0 * d..(n0 + 1) * d].to_vec();
        let dq0: Vec<f64> = if n0 > 0 {
            (0..d)
                .map(|j| q0[j] - self.posture[(n0 - 1) * d + j])
                .collect()
        } else {
            vec![0.0; d]
        };
        let p = self
            .reframer
            .replan(n0, q0, dq0, &self.theta, REPLAN_EVALUATIONS)?;
        if shared.pending.load(Ordering::Acquire) > 1 {
            // Superseded while it ran: the next batch re-plans for the newer reference.
            self.replan_carried = true;
            return Ok(());
        }
        if let Ok(mut g) = shared.replanned.lock() {
            *g = Some((p.cost_initial, p.cost));
        }
        self.theta = p.theta;
        self.posture[n0 * d..].copy_from_slice(&p.q);
        self.publish(r, shared);
        Ok(())
    }

    fn publish(&self, r: &crate::plan::Reframed, shared: &Shared) {
        let track = Box::new(Track::new(
            &self.times,
            &r.x,
            r.orientation.as_deref(),
            self.theta.clone(),
            &self.posture,
            self.d,
        ));
        let old = shared.slot.lock().map(|mut g| g.replace(track));
        drop(old);
        shared.free_retired();
    }
}

/// The background thread (started with the executor, idle until a frame change).
#[derive(Debug)]
pub(crate) struct Worker {
    lookup: Reframer,
    thread: Option<(Sender<Request>, JoinHandle<()>)>,
}

/// Counts a batch of requests as done when dropped, even if computing it panicked.
struct Done<'a>(&'a Shared, usize);

impl Drop for Done<'_> {
    fn drop(&mut self) {
        self.0.pending.fetch_sub(self.1, Ordering::AcqRel);
    }
}

impl Worker {
    /// Starts the thread with its own copy of `reframer` and of `result`'s null-space motion.
    pub(crate) fn new(
        reframer: Reframer,
        result: &crate::plan::PlanResult,
        blend_time: f64,
        shared: &Arc<Shared>,
    ) -> Result<Worker> {
        let (tx, rx) = channel::<Request>();
        let mut state = State {
            reframer: reframer.clone(),
            times: result.reference.t.clone(),
            d: result.dof(),
            theta: result.optimizer.theta.clone(),
            posture: result.optimized.q.clone(),
            blend_time,
            replan_carried: false,
        };
        let shared = Arc::clone(shared);
        let handle = std::thread::Builder::new()
            .name("taskseq-reframe".into())
            .spawn(move || {
                // One thread: the control loop keeps the other core.
                let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().ok();
                loop {
                    let first = match rx.recv_timeout(std::time::Duration::from_millis(20)) {
                        Ok(first) => first,
                        // Idle: free what the control thread handed back meanwhile.
                        Err(RecvTimeoutError::Timeout) => {
                            shared.free_retired();
                            continue;
                        }
                        Err(RecvTimeoutError::Disconnected) => break,
                    };
                    // Every change queued meanwhile is computed together: a camera streaming
                    // poses faster than a blend takes builds up no delay.
                    let mut batch = vec![first];
                    batch.extend(rx.try_iter());
                    let _done = Done(&shared, batch.len());
                    shared.free_retired();
                    let served =
                        std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| match &pool {
                            Some(p) => p.install(|| state.serve(&batch, &shared)),
                            None => state.serve(&batch, &shared),
                        }));
                    if served.is_err() {
                        shared.fail("the frame change could not be computed".into());
                    }
                }
            })
            .map_err(|e| {
                Error::Runtime(format!(
                    "cannot start the executor's background thread: {e}"
                ))
            })?;
        Ok(Worker {
            lookup: reframer,
            thread: Some((tx, handle)),
        })
    }

    pub(crate) fn frame_index(&self, task: &str, frame: &str) -> Result<(usize, usize)> {
        self.lookup.frame_index(task, frame)
    }

    pub(crate) fn send(&mut self, shared: &Arc<Shared>, request: Request) -> Result<()> {
        let (tx, _) = self.thread.as_ref().expect("running until dropped");
        shared.pending.fetch_add(1, Ordering::AcqRel);
        tx.send(request).map_err(|_| {
            shared.pending.fetch_sub(1, Ordering::AcqRel);
            Error::Runtime("the executor's background thread has stopped".into())
        })
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        if let Some((tx, handle)) = self.thread.take() {
            drop(tx);
            let _ = handle.join();
        }
    }
}
