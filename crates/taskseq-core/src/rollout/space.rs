//! The two task spaces a rollout tracks (docs/METHOD.md 3.3, 7.5): the hand position (M = 3,
//! `[x, y, z]`) and the hand pose (M = 6, `[x, y, z, rx, ry, rz]`, the rotation as a base-frame
//! rotation vector, matching the angular rows of the geometric Jacobian).
//!
//! The IK step, the cost and the exact gradient are written once, generic over M; what differs
//! between the two spaces — the Jacobian rows, the task error, the small symmetric matrix algebra
//! (closed-form 3 x 3 inverses versus 6 x 6 Cholesky factors) — is the `TaskSpace` of `Dim<M>`.

use nalgebra::{Matrix3, Matrix6, SMatrix, SVector, SymmetricEigen, UnitQuaternion};

use crate::math::{inverse_sym3, so3};
use crate::robot::Workspace;

/// Relative determinant threshold below which `J J'` is treated as near-singular.
pub(crate) const NEAR_SINGULAR_DET: f64 = 1e-12;
/// Eigenvalues of `J J'` below this fraction of the largest are dropped.
pub(crate) const RANK_RTOL: f64 = 1e-9;

/// Marker of the task-space dimension M (3: position, 6: pose).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Dim<const M: usize>;

/// What the rollout needs to know about a task space of dimension M. Implemented for
/// [`Dim<3>`] and [`Dim<6>`] only.
pub(crate) trait TaskSpace<const M: usize> {
    /// `(ln det A, inv A)` of `A = J J'` when it is far enough from singular for the closed-form
    /// step, else None (the rank-dropping path runs). M = 3: `det A > 1e-12 tr(A)^3`; M = 6: the
    /// Cholesky factor exists and every pivot `L_ii^2` exceeds [`RANK_RTOL`] times the largest
    /// diagonal entry of A (a pivot is never below the smallest eigenvalue, so this accepts every
    /// A with condition number below `1 / RANK_RTOL`). The IK step, the cost and the gradient all
    /// decide with this function.
    fn full_rank(a: &SMatrix<f64, M, M>) -> Option<(f64, SMatrix<f64, M, M>)>;
    /// `(ln det S, inv S)` of a symmetric positive-definite S (NaN log-determinant when S is not).
    fn ld_inv(s: &SMatrix<f64, M, M>) -> (f64, SMatrix<f64, M, M>);
    /// Eigen-decomposition of a symmetric matrix: eigenvectors (columns) and eigenvalues.
    fn eigen(a: &SMatrix<f64, M, M>) -> (SMatrix<f64, M, M>, [f64; M]);
    /// Copies the task Jacobian (M x d, column-major) out of the kinematics workspace.
    fn fill_jacobian(kin: &Workspace, j: &mut [f64]);
    /// The tip orientation of the last FK pass, for pose tasks; None for position tasks (computed
    /// once per step and shared by the IK problem's `residual` and `orientation_error`).
    fn tip(kin: &Workspace) -> Option<UnitQuaternion<f64>>;
}

impl TaskSpace<3> for Dim<3> {
    fn full_rank(a: &Matrix3<f64>) -> Option<(f64, Matrix3<f64>)> {
        let tr = a.trace();
        let det = a.determinant();
        (tr > 0.0 && det > NEAR_SINGULAR_DET * tr * tr * tr)
            .then(|| (det.ln(), inverse_sym3(a, det)))
    }
    fn ld_inv(s: &Matrix3<f64>) -> (f64, Matrix3<f64>) {
        let det = s.determinant();
        (det.ln(), inverse_sym3(s, det))
    }
    fn eigen(a: &Matrix3<f64>) -> (Matrix3<f64>, [f64; 3]) {
        let e = SymmetricEigen::new(*a);
        (
            e.eigenvectors,
            [e.eigenvalues[0], e.eigenvalues[1], e.eigenvalues[2]],
        )
    }
    #[inline(always)]
    fn fill_jacobian(kin: &Workspace, j: &mut [f64]) {
        for (i, c) in kin.jacobian.column_iter().enumerate() {
            j[3 * i] = c[0];
            j[3 * i + 1] = c[1];
            j[3 * i + 2] = c[2];
        }
    }
    #[inline(always)]
    fn tip(_: &Workspace) -> Option<UnitQuaternion<f64>> {
        None
    }
}

impl TaskSpace<6> for Dim<6> {
    fn full_rank(a: &Matrix6<f64>) -> Option<(f64, Matrix6<f64>)> {
        let dmax = (0..6).map(|i| a[(i, i)]).fold(0.0, f64::max);
        spd_inverse6(a, RANK_RTOL * dmax)
    }
    fn ld_inv(s: &Matrix6<f64>) -> (f64, Matrix6<f64>) {
        spd_inverse6(s, 0.0).unwrap_or((f64::NAN, Matrix6::zeros()))
    }
    fn eigen(a: &Matrix6<f64>) -> (Matrix6<f64>, [f64; 6]) {
        let e = SymmetricEigen::new(*a);
        (e.eigenvectors, std::array::from_fn(|i| e.eigenvalues[i]))
    }
    #[inline(always)]
    fn fill_jacobian(kin: &Workspace, j: &mut [f64]) {
        for (i, (c, w)) in kin
            .jacobian
            .column_iter()
            .zip(kin.angular.column_iter())
            .enumerate()
        {
            j[6 * i..6 * i + 3].copy_from_slice(&[c[0], c[1], c[2]]);
            j[6 * i + 3..6 * i + 6].copy_from_slice(&[w[0], w[1], w[2]]);
        }
    }
    #[inline(always)]
    fn tip(kin: &Workspace) -> Option<UnitQuaternion<f64>> {
        Some(so3::from_rotation_matrix(&kin.rotation))
    }
}

/// `(ln det A, inv A)` of a symmetric 6 x 6 A by its Cholesky factor `A = L L'`, when every pivot
/// `L_ii^2` exceeds `min_pivot` (and is positive); the inverse `inv(L)' inv(L)` is exactly
/// symmetric. Written out for the fixed size: the IK step runs it once per step, and nalgebra's
/// generic factor-then-solve took a third of a pose step.
fn spd_inverse6(a: &Matrix6<f64>, min_pivot: f64) -> Option<(f64, Matrix6<f64>)> {
    let mut l = [[0.0f64; 6]; 6];
    // ln det as the logarithm of the pivots' product (one logarithm, not six), unless the product
    // underflows.
    let mut det = 1.0;
    let mut pivots = [0.0f64; 6];
    for j in 0..6 {
        let mut p = a[(j, j)];
        for k in 0..j {
            p -= l[j][k] * l[j][k];
        }
        if !(p > min_pivot && p > 0.0) {
            return None;
        }
        det *= p;
        pivots[j] = p;
        let ljj = p.sqrt();
        l[j][j] = ljj;
        for i in j + 1..6 {
            let mut v = a[(i, j)];
            for k in 0..j {
                v -= l[i][k] * l[j][k];
            }
            l[i][j] = v / ljj;
        }
    }
    // inv(L), lower triangular, by forward substitution column by column.
    let mut li = [[0.0f64; 6]; 6];
    for j in 0..6 {
        li[j][j] = 1.0 / l[j][j];
        for i in j + 1..6 {
            let mut v = 0.0;
            for k in j..i {
                v -= l[i][k] * li[k][j];
            }
            li[i][j] = v / l[i][i];
        }
    }
    let mut inv = Matrix6::zeros();
    for i in 0..6 {
        for j in i..6 {
            let mut v = 0.0;
            for k in j..6 {
                v += li[k][i] * li[k][j];
            }
            inv[(i, j)] = v;
            inv[(j, i)] = v;
        }
    }
    let ld = if det > 1e-280 {
        det.ln()
    } else {
        pivots.iter().map(|p| p.ln()).sum()
    };
    Some((ld, inv))
}

/// Column i of an M x d column-major matrix.
#[inline(always)]
pub(crate) fn col<const M: usize>(j: &[f64], i: usize) -> SVector<f64, M> {
    SVector::<f64, M>::from_column_slice(&j[M * i..M * i + M])
}
