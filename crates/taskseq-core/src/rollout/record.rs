//! The observer that keeps a whole rollout: its postures, tracking errors and the steps whose
//! J J' dropped rank (what a plan reports of its trajectories).

use crate::rollout::ik::{IkProblem, StepGeometry, StepObserver};

/// Records the whole trajectory (N x d, row-major) of a rollout.
#[derive(Debug, Clone)]
pub(crate) struct TrajectoryRecorder {
    /// Joint positions per grid point, row-major.
    pub q: Vec<f64>,
    /// Tracking error per grid point.
    pub tracking: Vec<f64>,
    /// Orientation error (rad) per grid point of a pose problem; empty for position problems.
    pub orientation_tracking: Vec<f64>,
    /// Steps whose J J' was near-singular, so its rank was dropped (the eigen path).
    pub near_singular_steps: usize,
    /// The first few of those grid points n (at most 16), in order.
    pub near_singular_at: Vec<usize>,
}

impl TrajectoryRecorder {
    /// A recorder for a problem, with q_0 already in place.
    pub fn new(problem: &IkProblem) -> Self {
        let mut q = Vec::with_capacity(problem.n_steps() * problem.dof());
        q.extend_from_slice(&problem.q0);
        TrajectoryRecorder {
            q,
            tracking: vec![0.0; problem.n_steps()],
            orientation_tracking: if problem.orientation.is_some() {
                vec![0.0; problem.n_steps()]
            } else {
                Vec::new()
            },
            near_singular_steps: 0,
            near_singular_at: Vec::new(),
        }
    }
}

impl<const M: usize> StepObserver<M> for TrajectoryRecorder {
    fn step(&mut self, n: usize, q: &[f64], geo: &StepGeometry<M>) -> bool {
        self.q.extend_from_slice(q);
        if geo.eigen_path {
            self.near_singular_steps += 1;
            if self.near_singular_at.len() < 16 {
                self.near_singular_at.push(n - 1);
            }
        }
        true
    }
    fn tracking(&mut self, n: usize, error: f64) -> bool {
        self.tracking[n] = error;
        true
    }
    fn orientation_tracking(&mut self, n: usize, angle: f64) -> bool {
        self.orientation_tracking[n] = angle;
        true
    }
}
