//! The executor's background thread (docs/METHOD.md 11.4): frame changes in, blended
//! references out, through a slot the control thread only ever `try_lock`s.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc::{Sender, channel};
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
    /// and after.
    replanned: Mutex<Option<(f64, f64)>>,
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
        *self.replanned.lock().ok()?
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
    /// Re-plan Theta over the rest of the plan too, from this phase (s).
    pub(crate) replan_from: Option<f64>,
}

/// Cost-and-gradient evaluations a re-planning may spend (docs/METHOD.md 11.5).
pub const REPLAN_EVALUATIONS: usize = 20;

/// How far ahead of the phase at the request a re-planning starts (s of plan time): past what
/// the re-planning and the blend take, so that the arm is still on the old plan there.
pub const REPLAN_LEAD: f64 = 0.3;

/// What the thread keeps: its reframer and the null-space motion of the reference it published
/// last.
struct State {
    reframer: Reframer,
    times: Vec<f64>,
    d: usize,
    theta: Vec<f64>,
    posture: Vec<f64>,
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
        let Some(phase) = batch.iter().filter_map(|r| r.replan_from).reduce(f64::max) else {
            return;
        };
        let dt = self.times[1] - self.times[0];
        let n0 = (((phase + REPLAN_LEAD) / dt).ceil() as usize).min(self.times.len() - 2);
        let q0 = self.posture[n0 * self.d..(n0 + 1) * self.d].to_vec();
        match self
            .reframer
            .replan(n0, q0, &self.theta, REPLAN_EVALUATIONS)
        {
            Ok(p) => {
                if let Ok(mut g) = shared.replanned.lock() {
                    *g = Some((p.cost_initial, p.cost));
                }
                self.theta = p.theta;
                self.posture[n0 * self.d..].copy_from_slice(&p.q);
                self.publish(&r, shared);
            }
            Err(e) => shared.fail(format!("re-planning: {e}")),
        }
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
        shared: &Arc<Shared>,
    ) -> Result<Worker> {
        let (tx, rx) = channel::<Request>();
        let mut state = State {
            reframer: reframer.clone(),
            times: result.reference.t.clone(),
            d: result.dof(),
            theta: result.optimizer.theta.clone(),
            posture: result.optimized.q.clone(),
        };
        let shared = Arc::clone(shared);
        let handle = std::thread::Builder::new()
            .name("taskseq-reframe".into())
            .spawn(move || {
                while let Ok(first) = rx.recv() {
                    // Every change queued meanwhile is computed together: a camera streaming
                    // poses faster than a blend takes builds up no delay.
                    let mut batch = vec![first];
                    batch.extend(rx.try_iter());
                    let _done = Done(&shared, batch.len());
                    let served = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                        state.serve(&batch, &shared)
                    }));
                    if served.is_err() {
                        shared.fail("the frame change could not be computed".into());
                    }
                    drop(shared.retired.lock().map(|mut g| g.take()));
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
