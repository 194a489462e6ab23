//! Rigid frames (docs/METHOD.md 8): the pose `(A, b)` of an object or target frame in the robot's
//! base frame, and the maps between base coordinates and the frame's own.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::math::so3;

/// A frame's pose in the base frame: rotation `A` (as a unit quaternion and its matrix) and
/// origin `b`. A point `p` in base coordinates is `A' (p - b)` in the frame's coordinates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FramePose {
    /// Origin `b` in the base frame, metres.
    pub position: Vector3<f64>,
    /// Orientation of the frame in the base frame.
    pub orientation: UnitQuaternion<f64>,
    /// `A`, the rotation matrix of `orientation` (cached).
    pub rotation: Matrix3<f64>,
}

impl FramePose {
    /// The base frame itself: `A = I`, `b = 0`.
    pub fn identity() -> Self {
        FramePose {
            position: Vector3::zeros(),
            orientation: UnitQuaternion::identity(),
            rotation: Matrix3::identity(),
        }
    }

    /// A frame at `position` with orientation `(qx, qy, qz, qw)`; a quaternion whose norm is off
    /// 1 by more than [`so3::NORM_TOLERANCE`] (or not finite) is an error, others are normalized.
    pub fn from_xyzw(position: [f64; 3], orientation: [f64; 4]) -> Result<Self> {
        let q = so3::from_xyzw(orientation)?;
        Ok(Self::new(Vector3::from(position), q))
    }

    /// A frame at `position` with orientation `q`.
    pub fn new(position: Vector3<f64>, q: UnitQuaternion<f64>) -> Self {
        FramePose {
            position,
            orientation: q,
            rotation: q.to_rotation_matrix().into_inner(),
        }
    }

    /// `A' (p - b)`: a base-frame point in this frame's coordinates.
    pub fn to_local(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rotation.transpose() * (p - self.position)
    }

    /// `A p + b`: a point of this frame in base coordinates.
    pub fn to_base(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * p + self.position
    }

    /// `q_A* ⊗ q`: a base-frame orientation seen from this frame.
    pub fn orientation_to_local(&self, q: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
        self.orientation.inverse() * q
    }

    /// `q_A ⊗ q`: an orientation of this frame in the base frame.
    pub fn orientation_to_base(&self, q: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
        self.orientation * q
    }

    /// True for `A = I`, `b = 0` exactly (the maps are then skipped, so the base frame changes
    /// no bit).
    pub fn is_identity(&self) -> bool {
        self.position == Vector3::zeros() && self.rotation == Matrix3::identity()
    }
}

/// Checks the frames of a task-parameterized fit: at least one, each with one pose per sample
/// (`n`) or a single pose for all.
pub(crate) fn check_frame_tracks(frames: &[Vec<FramePose>], n: usize) -> Result<()> {
    if frames.is_empty() {
        return Err(Error::invalid(
            "frames",
            "a task-parameterized model needs at least one frame",
        ));
    }
    for (j, f) in frames.iter().enumerate() {
        if f.len() != n && f.len() != 1 {
            return Err(Error::invalid(
                format!("frames[{j}]"),
                format!(
                    "{} poses for {n} samples; give one per sample or one for all",
                    f.len()
                ),
            ));
        }
    }
    Ok(())
}

/// Checks that a reproduction gets one pose per frame of the model.
pub(crate) fn check_frame_count(poses: usize, frames: usize) -> Result<()> {
    if poses != frames {
        return Err(Error::invalid(
            "frames",
            format!("{poses} frame poses for a model of {frames} frames"),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn local_and_base_coordinates_are_inverse_maps() {
        let f = FramePose::from_xyzw([0.1, -0.2, 0.3], [0.1, 0.2, 0.3, 0.86f64.sqrt()]).unwrap();
        let p = Vector3::new(0.4, 0.5, -0.6);
        assert!((f.to_base(&f.to_local(&p)) - p).norm() < 1e-15);
        let q = so3::exp(&Vector3::new(0.3, -0.1, 0.7));
        assert!(
            so3::angle_between(&f.orientation_to_base(&f.orientation_to_local(&q)), &q) < 1e-12
        );
        // The frame's own origin is its local zero, its x axis A e_x.
        assert!(f.to_local(&f.position).norm() < 1e-15);
        assert!((f.to_base(&Vector3::x()) - f.position - f.rotation.column(0)).norm() < 1e-15);
        assert!(FramePose::from_xyzw([0.0; 3], [0.0, 0.0, 0.0, 2.0]).is_err());
    }
}
