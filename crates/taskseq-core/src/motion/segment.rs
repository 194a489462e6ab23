//! Time-optimal state-to-state segments under velocity, acceleration and jerk limits (Ruckig,
//! by the `rsruckig` crate): the approach from the arm's state to the plan's first state and the
//! stop from the plan's last state to rest (docs/METHOD.md 10.3).

use rsruckig::prelude::*;

use super::MotionLimits;
use crate::error::{Error, Result};

/// A joint state: positions, velocities and accelerations.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct State {
    pub(crate) p: Vec<f64>,
    pub(crate) v: Vec<f64>,
    pub(crate) a: Vec<f64>,
}

impl State {
    /// At rest at `p`.
    pub(crate) fn rest(p: &[f64]) -> State {
        State {
            p: p.to_vec(),
            v: vec![0.0; p.len()],
            a: vec![0.0; p.len()],
        }
    }
}

/// A time-synchronized segment: every joint starts and ends together, and the duration is a
/// whole number of output periods.
pub(crate) struct Segment {
    trajectory: Trajectory<0>,
    positions: DataArrayOrVec<f64, 0>,
    velocities: DataArrayOrVec<f64, 0>,
    accelerations: DataArrayOrVec<f64, 0>,
    /// Whole output periods.
    pub(crate) steps: usize,
}

impl std::fmt::Debug for Segment {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Segment {{ steps: {} }}", self.steps)
    }
}

impl Segment {
    /// The fastest segment from `from` to `to` within `limits` (velocity less the jerk margin,
    /// positions inside their limits) whose duration is a multiple of `dt`. `what` names it in
    /// errors.
    pub(crate) fn between(
        from: &State,
        to: &State,
        limits: &MotionLimits,
        dt: f64,
        what: &str,
    ) -> Result<Segment> {
        let d = limits.dof();
        let mut otg = Ruckig::<0, ThrowErrorHandler>::new(Some(d), dt);
        let mut input = InputParameter::new(Some(d));
        input.duration_discretization = DurationDiscretization::Discrete;
        let vec = |v: &dyn Fn(usize) -> f64| {
            let mut out = DataArrayOrVec::new(Some(d), 0.0);
            for j in 0..d {
                out[j] = v(j);
            }
            out
        };
        input.current_position = vec(&|j| from.p[j]);
        input.current_velocity = vec(&|j| from.v[j]);
        input.current_acceleration = vec(&|j| from.a[j]);
        input.target_position = vec(&|j| to.p[j]);
        input.target_velocity = vec(&|j| to.v[j]);
        input.target_acceleration = vec(&|j| to.a[j]);
        input.max_velocity = vec(&|j| limits.cruise_velocity(j));
        input.max_acceleration = vec(&|j| limits.acceleration[j]);
        input.max_jerk = vec(&|j| limits.jerk[j]);
        input.min_position = Some(vec(&|j| limits.lower[j]));
        input.max_position = Some(vec(&|j| limits.upper[j]));
        let mut trajectory = Trajectory::new(Some(d));
        otg.calculate(&input, &mut trajectory)
            .map_err(|e| Error::InvalidInput {
                what: what.into(),
                message: format!("no trajectory within the joint limits ({e})"),
            })?;
        let steps = (trajectory.get_duration() / dt).round() as usize;
        Ok(Segment {
            trajectory,
            positions: DataArrayOrVec::new(Some(d), 0.0),
            velocities: DataArrayOrVec::new(Some(d), 0.0),
            accelerations: DataArrayOrVec::new(Some(d), 0.0),
            steps,
        })
    }

    /// The positions `time` seconds into the segment (clamped to its end) into `out`.
    pub(crate) fn positions_at(&mut self, time: f64, out: &mut [f64]) {
        let time = time.clamp(0.0, self.trajectory.get_duration());
        self.trajectory.at_time(
            time,
            &mut Some(&mut self.positions),
            &mut None,
            &mut None,
            &mut None,
            &mut None,
        );
        for (o, p) in out.iter_mut().zip(self.positions.iter()) {
            *o = *p;
        }
    }

    /// Position, velocity and acceleration `time` seconds into the segment (clamped to its end),
    /// without allocating.
    pub(crate) fn state_at(&mut self, time: f64, p: &mut [f64], v: &mut [f64], a: &mut [f64]) {
        let time = time.clamp(0.0, self.trajectory.get_duration());
        self.trajectory.at_time(
            time,
            &mut Some(&mut self.positions),
            &mut Some(&mut self.velocities),
            &mut Some(&mut self.accelerations),
            &mut None,
            &mut None,
        );
        for j in 0..p.len() {
            p[j] = self.positions[j];
            v[j] = self.velocities[j];
            a[j] = self.accelerations[j];
        }
    }

    /// The state at the segment's end (exactly its target, up to rounding).
    #[cfg(test)]
    pub(crate) fn end_state(&self) -> State {
        let d = self.positions.len();
        let (mut p, mut v, mut a) = (
            DataArrayOrVec::new(Some(d), 0.0),
            DataArrayOrVec::new(Some(d), 0.0),
            DataArrayOrVec::new(Some(d), 0.0),
        );
        self.trajectory.at_time(
            self.trajectory.get_duration(),
            &mut Some(&mut p),
            &mut Some(&mut v),
            &mut Some(&mut a),
            &mut None,
            &mut None,
        );
        State {
            p: p.iter().copied().collect(),
            v: v.iter().copied().collect(),
            a: a.iter().copied().collect(),
        }
    }
}
