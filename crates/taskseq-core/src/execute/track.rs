//! The executor's Cartesian reference between grid points (docs/METHOD.md 11.2): natural cubic
//! splines through the blended positions and through the blended orientations' quaternions
//! (consecutive ones in the same hemisphere, normalized after evaluation), and the blend from
//! one reference to another when an object moves (11.4).

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use crate::math::so3;
use crate::motion::spline::Spline;

/// A blended Cartesian reference as functions of the plan's time, with the null-space motion
/// that goes with it: Theta and the planned posture.
#[derive(Debug, Clone)]
pub(crate) struct Track {
    x: Spline,
    quat: Option<Spline>,
    /// Theta (O x d row-major).
    pub(crate) theta: Vec<f64>,
    /// The planned posture q*(s).
    pub(crate) posture: Spline,
}

/// A reference's value at one time: position and, for pose plans, orientation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Pose {
    pub(crate) x: Vector3<f64>,
    pub(crate) r: UnitQuaternion<f64>,
}

impl Track {
    /// Through the grid `times` (at least two points) at positions `x` and, for pose plans,
    /// orientations; with `theta` and the posture `q` (one row of `d` per grid point).
    pub(crate) fn new(
        times: &[f64],
        x: &[Vector3<f64>],
        orientation: Option<&[UnitQuaternion<f64>]>,
        theta: Vec<f64>,
        q: &[f64],
        d: usize,
    ) -> Track {
        let xs: Vec<f64> = x.iter().flat_map(|p| [p.x, p.y, p.z]).collect();
        let quat = orientation.map(|o| {
            let mut prev = Quaternion::identity();
            let mut q = Vec::with_capacity(4 * o.len());
            for (n, r) in o.iter().enumerate() {
                let mut c = *r.quaternion();
                if n > 0 && c.dot(&prev) < 0.0 {
                    c = -c;
                }
                prev = c;
                q.extend_from_slice(&[c.i, c.j, c.k, c.w]);
            }
            Spline::natural(times, &q, 4)
        });
        Track {
            x: Spline::natural(times, &xs, 3),
            quat,
            theta,
            posture: Spline::natural(times, q, d),
        }
    }

    /// The reference at plan time `s` (clamped to the grid), with `hint` the interval of the
    /// previous call (updated).
    pub(crate) fn at(&self, s: f64, hint: &mut usize) -> Pose {
        let s = s.clamp(self.x.knot(0), self.x.end());
        let i = self.x.locate(s, *hint);
        *hint = i;
        let x = Vector3::new(
            self.x.at(i, 0, s).q,
            self.x.at(i, 1, s).q,
            self.x.at(i, 2, s).q,
        );
        let r = match &self.quat {
            Some(q) => UnitQuaternion::new_normalize(Quaternion::new(
                q.at(i, 3, s).q,
                q.at(i, 0, s).q,
                q.at(i, 1, s).q,
                q.at(i, 2, s).q,
            )),
            None => UnitQuaternion::identity(),
        };
        Pose { x, r }
    }
}

/// `from` moved toward `to` by the share `w` in [0, 1]: positions linearly, orientations along
/// the geodesic.
pub(crate) fn toward(from: &Pose, to: &Pose, w: f64) -> Pose {
    if w <= 0.0 {
        return *from;
    }
    if w >= 1.0 {
        return *to;
    }
    Pose {
        x: from.x + (to.x - from.x) * w,
        r: so3::exp_at(&from.r, &(so3::log_at(&from.r, &to.r) * w)),
    }
}

/// The quintic smoothstep `10 u³ - 15 u⁴ + 6 u⁵` on [0, 1] (0 before, 1 after): zero velocity
/// and acceleration at both ends.
pub(crate) fn smoothstep(u: f64) -> f64 {
    let u = u.clamp(0.0, 1.0);
    u * u * u * (10.0 + u * (-15.0 + 6.0 * u))
}
