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
            || self.slot.lock().map(|g| g.is_some()).unwrap_or(false)
    }

    pub(crate) fn computing(&self) -> bool {
        self.pending.load(Ordering::Acquire) > 0
    }

    pub(crate) fn take_failure(&self) -> Option<String> {
        self.failure.lock().ok()?.take()
    }
}

/// One frame change.
struct Request {
    task: usize,
    frame: usize,
    position: Vector3<f64>,
    orientation: Option<UnitQuaternion<f64>>,
}

/// The background thread, started at the first frame change.
#[derive(Debug)]
pub(crate) struct Worker {
    lookup: Reframer,
    times: Vec<f64>,
    thread: Option<(Sender<Request>, JoinHandle<()>)>,
}

impl Worker {
    pub(crate) fn new(lookup: Reframer, times: Vec<f64>) -> Worker {
        Worker {
            lookup,
            times,
            thread: None,
        }
    }

    pub(crate) fn frame_index(&self, task: &str, frame: &str) -> Result<(usize, usize)> {
        self.lookup.frame_index(task, frame)
    }

    pub(crate) fn send(
        &mut self,
        shared: &Arc<Shared>,
        task: usize,
        frame: usize,
        position: Vector3<f64>,
        orientation: Option<UnitQuaternion<f64>>,
    ) -> Result<()> {
        if self.thread.is_none() {
            let (tx, rx) = channel::<Request>();
            let mut reframer = self.lookup.clone();
            let times = self.times.clone();
            let shared = Arc::clone(shared);
            let handle = std::thread::Builder::new()
                .name("taskseq-reframe".into())
                .spawn(move || {
                    while let Ok(req) = rx.recv() {
                        let orientation = req
                            .orientation
                            .unwrap_or(reframer.pose(req.task, req.frame).orientation);
                        let pose = FramePose::new(req.position, orientation);
                        match reframer.move_frame(req.task, req.frame, pose) {
                            Ok(r) => {
                                let track =
                                    Box::new(Track::new(&times, &r.x, r.orientation.as_deref()));
                                let old = shared.slot.lock().map(|mut g| g.replace(track));
                                drop(old);
                            }
                            Err(e) => {
                                if let Ok(mut g) = shared.failure.lock() {
                                    *g = Some(e.to_string());
                                }
                            }
                        }
                        drop(shared.retired.lock().map(|mut g| g.take()));
                        shared.pending.fetch_sub(1, Ordering::AcqRel);
                    }
                })
                .map_err(|e| {
                    Error::Runtime(format!(
                        "cannot start the executor's background thread: {e}"
                    ))
                })?;
            self.thread = Some((tx, handle));
        }
        let (tx, _) = self.thread.as_ref().expect("started above");
        shared.pending.fetch_add(1, Ordering::AcqRel);
        tx.send(Request {
            task,
            frame,
            position,
            orientation,
        })
        .map_err(|_| {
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
