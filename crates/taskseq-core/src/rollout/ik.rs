//! Null-space inverse kinematics rollouts (docs/METHOD.md 3.3-3.4).
//!
//! An [`IkProblem`] holds everything that does not depend on Theta: the chain, the blended
//! Cartesian means on the grid, the basis functions Phi and the initial posture. A rollout runs
//! `q_n = q_{n-1} + Jp r_n + P_N v(t_n) dt` with `J = J(q_{n-1})`, `v = Theta' Phi(t_n)`, and after
//! every step hands the step's geometry ([`StepGeometry`]: J, the decomposition of J J', the
//! pseudo-inverses) to a [`StepObserver`], which is how the cost ([`crate::rollout::cost`]) and the
//! trajectory recorder see it without a second FK pass. Rollouts never allocate: all scratch lives
//! in an [`IkWorkspace`], one per thread.
//!
//! Rank handling: `A = J J'` is inverted in closed form when `det(A) > 1e-12 tr(A)^3`; otherwise
//! (near a singularity, or when joints do not move the tip) it is eigen-decomposed and directions
//! with eigenvalue below `1e-9 * max eigenvalue` are dropped (SVD-equivalent pseudo-inverse), so
//! `P_N = I - J' A^+ J` stays the exact projector onto the null space of J.

use nalgebra::{Matrix3, SymmetricEigen, Vector3};

use crate::math::inverse_sym3;
use crate::robot::{Chain, Workspace};
use serde::{Deserialize, Serialize};

/// `ik.mode`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum IkMode {
    /// `q_n = q_{n-1} + Jp (mu_n - FK(q_{n-1})) + P_N v dt` (default).
    #[default]
    ClosedLoop,
    /// The paper's `q_n = q_{n-1} + Jp (mu_n - mu_{n-1}) + P_N v dt`.
    OpenLoop,
}

/// Relative determinant threshold below which `J J'` is treated as near-singular.
pub const NEAR_SINGULAR_DET: f64 = 1e-12;
/// Eigenvalues of `J J'` below this fraction of the largest are dropped.
pub const RANK_RTOL: f64 = 1e-9;

/// Everything a rollout needs that does not depend on Theta.
#[derive(Debug, Clone)]
pub struct IkProblem {
    pub(crate) chain: Chain,
    pub(crate) dt: f64,
    pub(crate) mu_bar: Vec<Vector3<f64>>,
    pub(crate) phi: Vec<f64>,
    pub(crate) n_basis: usize,
    pub(crate) q0: Vec<f64>,
    pub(crate) mode: IkMode,
    pub(crate) damping: f64,
}

/// The geometry of one IK step, shared with the observer. `J = J(q_{n-1})`.
#[derive(Debug, Clone)]
pub struct StepGeometry {
    /// Positional Jacobian, column-major 3 x d (`j[3*i + a]` = row a, column i).
    pub j: Vec<f64>,
    /// `A = J J'`.
    pub a: Matrix3<f64>,
    /// `A^+` (the inverse when `rank == 3`).
    pub a_pinv: Matrix3<f64>,
    /// Rank kept (0..=3).
    pub rank: usize,
    /// Eigenvectors of A (columns; the first `rank` are kept) when `rank < 3` or from the slow path.
    pub eig_vectors: Matrix3<f64>,
    /// Eigenvalues of A matching `eig_vectors`.
    pub eig_values: [f64; 3],
    /// Whether the eigen-decomposition was used.
    pub eigen_path: bool,
    /// `ln det A` when `rank == 3`.
    pub ld_a: f64,
    /// Damped pseudo-inverse Jp (d x 3, row-major: `jp[3*i + a]`).
    pub jp: Vec<f64>,
    /// Undamped pseudo-inverse `J' A^+` (d x 3, row-major), defines `P_N = I - J' A^+ J`.
    pub jp0: Vec<f64>,
}

impl StepGeometry {
    /// Zeroed geometry for d joints.
    pub fn new(d: usize) -> Self {
        StepGeometry {
            j: vec![0.0; 3 * d],
            a: Matrix3::zeros(),
            a_pinv: Matrix3::zeros(),
            rank: 0,
            eig_vectors: Matrix3::identity(),
            eig_values: [0.0; 3],
            eigen_path: false,
            ld_a: 0.0,
            jp: vec![0.0; 3 * d],
            jp0: vec![0.0; 3 * d],
        }
    }

    /// Geometry of a given Jacobian (3 x d, `j[3 * i + a]` = row a of column i), decomposed as in
    /// a rollout step.
    pub fn from_jacobian(j: &[f64], damping: f64) -> Self {
        let d = j.len() / 3;
        let mut g = StepGeometry::new(d);
        g.j.copy_from_slice(j);
        decompose(&mut g, d, damping);
        g
    }
}

/// Per-thread scratch space of a rollout.
#[derive(Debug, Clone)]
pub struct IkWorkspace {
    /// Kinematics scratch.
    pub kin: Workspace,
    /// The step geometry handed to observers.
    pub geo: StepGeometry,
    /// q_{n-1}.
    pub q_prev: Vec<f64>,
    /// q_n.
    pub q: Vec<f64>,
    v: Vec<f64>,
}

/// Receives each step of a rollout. `step` returns false to abort the rollout early.
pub trait StepObserver {
    /// Called after `q_n` (n >= 1) is computed from `q_{n-1}`; `geo` is the geometry at `q_{n-1}`.
    fn step(&mut self, n: usize, q: &[f64], geo: &StepGeometry) -> bool;
    /// Called with every tracking error `|FK(q_n) - mu_bar_n|` (n = 0..N-1). Returns false to abort.
    fn tracking(&mut self, _n: usize, _error: f64) -> bool {
        true
    }
}

/// What a rollout reports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RolloutSummary {
    /// max_n |FK(q_n) - mu_bar_n| over the steps run.
    pub tracking_error_max: f64,
    /// False when the observer aborted or q became non-finite.
    pub completed: bool,
}

impl IkProblem {
    /// A rollout problem: `chain`, grid step `dt`, the blended Cartesian mean `mu_bar` per grid
    /// point (N >= 2), the basis functions `phi` (N x `n_basis`, row-major), the initial posture
    /// `q0` (d values), the IK `mode` and the pseudo-inverse `damping`. Checks every size and value.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        chain: Chain,
        dt: f64,
        mu_bar: Vec<Vector3<f64>>,
        phi: Vec<f64>,
        n_basis: usize,
        q0: Vec<f64>,
        mode: IkMode,
        damping: f64,
    ) -> crate::error::Result<IkProblem> {
        use crate::error::Error;
        let n = mu_bar.len();
        if n < 2 {
            return Err(Error::invalid(
                "mu_bar",
                format!("needs at least 2 grid points, got {n}"),
            ));
        }
        if !(dt > 0.0) || !dt.is_finite() {
            return Err(Error::invalid(
                "dt",
                format!("must be finite and > 0, got {dt}"),
            ));
        }
        if n_basis == 0 || phi.len() != n * n_basis {
            return Err(Error::invalid(
                "phi",
                format!(
                    "expected {n} x {n_basis} values (n_basis >= 1), got {}",
                    phi.len()
                ),
            ));
        }
        if q0.len() != chain.dof() || q0.iter().any(|v| !v.is_finite()) {
            return Err(Error::invalid(
                "q0",
                format!("expected {} finite joint values, got {:?}", chain.dof(), q0),
            ));
        }
        if !(damping >= 0.0) || !damping.is_finite() {
            return Err(Error::invalid(
                "damping",
                format!("must be finite and >= 0, got {damping}"),
            ));
        }
        Ok(IkProblem {
            chain,
            dt,
            mu_bar,
            phi,
            n_basis,
            q0,
            mode,
            damping,
        })
    }

    /// Degrees of freedom d.
    pub fn dof(&self) -> usize {
        self.chain.dof()
    }
    /// Grid length N.
    pub fn n_steps(&self) -> usize {
        self.mu_bar.len()
    }
    /// Length of Theta (O * d).
    pub fn n_params(&self) -> usize {
        self.n_basis * self.dof()
    }

    /// A workspace sized for this problem.
    pub fn workspace(&self) -> IkWorkspace {
        let d = self.dof();
        IkWorkspace {
            kin: self.chain.workspace(),
            geo: StepGeometry::new(d),
            q_prev: vec![0.0; d],
            q: vec![0.0; d],
            v: vec![0.0; d],
        }
    }

    /// Runs one rollout with null-space parameters `theta` (O x d row-major), calling `obs` at each
    /// step. The final posture is left in `ws.q`.
    ///
    /// # Panics
    ///
    /// When `theta` is shorter than [`IkProblem::n_params`] or `ws` was made for another problem.
    pub fn rollout<O: StepObserver>(
        &self,
        theta: &[f64],
        ws: &mut IkWorkspace,
        obs: &mut O,
    ) -> RolloutSummary {
        let d = self.dof();
        let nb = self.n_basis;
        debug_assert_eq!(theta.len(), nb * d);
        let n_steps = self.n_steps();
        ws.q.copy_from_slice(&self.q0);
        let mut track_max: f64 = 0.0;
        for n in 1..n_steps {
            std::mem::swap(&mut ws.q_prev, &mut ws.q);
            self.chain.fk_jacobian_unchecked(&ws.q_prev, &mut ws.kin);
            let err_prev = (ws.kin.position - self.mu_bar[n - 1]).norm();
            track_max = track_max.max(err_prev);
            if !obs.tracking(n - 1, err_prev) {
                return RolloutSummary {
                    tracking_error_max: track_max,
                    completed: false,
                };
            }
            // J, column-major.
            for i in 0..d {
                let c = ws.kin.jacobian.column(i);
                ws.geo.j[3 * i] = c[0];
                ws.geo.j[3 * i + 1] = c[1];
                ws.geo.j[3 * i + 2] = c[2];
            }
            decompose(&mut ws.geo, d, self.damping);
            // Task-space correction.
            let r: Vector3<f64> = match self.mode {
                IkMode::ClosedLoop => self.mu_bar[n] - ws.kin.position,
                IkMode::OpenLoop => self.mu_bar[n] - self.mu_bar[n - 1],
            };
            null_velocity(&self.phi[n * nb..(n + 1) * nb], theta, &mut ws.v);
            if !ik_step(&ws.geo, &r, &ws.v, self.dt, &ws.q_prev, &mut ws.q) {
                return RolloutSummary {
                    tracking_error_max: f64::INFINITY,
                    completed: false,
                };
            }
            if !obs.step(n, &ws.q, &ws.geo) {
                return RolloutSummary {
                    tracking_error_max: track_max,
                    completed: false,
                };
            }
        }
        self.chain.fk_unchecked(&ws.q, &mut ws.kin);
        let err = (ws.kin.position - self.mu_bar[n_steps - 1]).norm();
        track_max = track_max.max(err);
        let completed = obs.tracking(n_steps - 1, err);
        RolloutSummary {
            tracking_error_max: track_max,
            completed,
        }
    }
}

/// The null-space velocity `v = Theta' Phi(t_n)` (docs/METHOD.md 3.3) for one row of Phi.
#[inline(always)]
pub(crate) fn null_velocity(phi: &[f64], theta: &[f64], v: &mut [f64]) {
    let d = v.len();
    v.iter_mut().for_each(|x| *x = 0.0);
    for (i, &p) in phi.iter().enumerate() {
        if p == 0.0 {
            continue;
        }
        let row = &theta[i * d..(i + 1) * d];
        for j in 0..d {
            v[j] += p * row[j];
        }
    }
}

/// One IK step `q = q_prev + Jp r + (v - J' A^+ J v) dt`; false when q is not finite.
#[inline(always)]
pub(crate) fn ik_step(
    geo: &StepGeometry,
    r: &Vector3<f64>,
    v: &[f64],
    dt: f64,
    q_prev: &[f64],
    q: &mut [f64],
) -> bool {
    let d = v.len();
    let mut jv: Vector3<f64> = Vector3::zeros();
    for i in 0..d {
        let vi = v[i];
        jv[0] += geo.j[3 * i] * vi;
        jv[1] += geo.j[3 * i + 1] * vi;
        jv[2] += geo.j[3 * i + 2] * vi;
    }
    let mut finite = true;
    for i in 0..d {
        let jp = &geo.jp[3 * i..3 * i + 3];
        let jp0 = &geo.jp0[3 * i..3 * i + 3];
        let task: f64 = jp[0] * r[0] + jp[1] * r[1] + jp[2] * r[2];
        let pv: f64 = v[i] - (jp0[0] * jv[0] + jp0[1] * jv[1] + jp0[2] * jv[2]);
        let qi: f64 = q_prev[i] + task + pv * dt;
        finite &= qi.is_finite();
        q[i] = qi;
    }
    finite
}

/// Fills A = J J', its (pseudo-)inverse and the pseudo-inverses Jp (damped) and J' A^+.
/// `A = J J'` of a 3 x d Jacobian (`j[3 * i + a]` = row a of column i), exactly symmetric.
pub(crate) fn jjt(j: &[f64], d: usize) -> Matrix3<f64> {
    let mut a = Matrix3::zeros();
    for i in 0..d {
        let c = [j[3 * i], j[3 * i + 1], j[3 * i + 2]];
        for r in 0..3 {
            for s in r..3 {
                a[(r, s)] += c[r] * c[s];
            }
        }
    }
    a[(1, 0)] = a[(0, 1)];
    a[(2, 0)] = a[(0, 2)];
    a[(2, 1)] = a[(1, 2)];
    a
}

/// The one gate between the closed-form and the rank-dropping path: `(det A, inv A)` when
/// `det A > NEAR_SINGULAR_DET tr(A)^3`, else None. The IK step, the cost and the exact gradient
/// all decide with this function, so the gradient exists exactly where the rollout is smooth.
pub(crate) fn full_rank_inverse(a: &Matrix3<f64>) -> Option<(f64, Matrix3<f64>)> {
    let tr = a.trace();
    let det = a.determinant();
    (tr > 0.0 && det > NEAR_SINGULAR_DET * tr * tr * tr).then(|| (det, inverse_sym3(a, det)))
}

pub(crate) fn decompose(g: &mut StepGeometry, d: usize, damping: f64) {
    let a = jjt(&g.j, d);
    g.a = a;
    let delta2 = damping * damping;
    let (a_pinv, a_damped_inv);
    if let Some((det, inv)) = full_rank_inverse(&a) {
        g.rank = 3;
        g.eigen_path = false;
        g.ld_a = det.ln();
        a_pinv = inv;
        a_damped_inv = if delta2 > 0.0 {
            let ad = a + Matrix3::identity() * delta2;
            inverse_sym3(&ad, ad.determinant())
        } else {
            a_pinv
        };
    } else {
        let eig = SymmetricEigen::new(a);
        // Sort eigenpairs by decreasing eigenvalue.
        let mut idx = [0usize, 1, 2];
        idx.sort_by(|&x, &y| eig.eigenvalues[y].total_cmp(&eig.eigenvalues[x]));
        let lmax = eig.eigenvalues[idx[0]].max(0.0);
        let mut u = Matrix3::zeros();
        let mut lam = [0.0; 3];
        let mut rank = 0;
        for (k, &i) in idx.iter().enumerate() {
            u.set_column(k, &eig.eigenvectors.column(i));
            lam[k] = eig.eigenvalues[i];
            if lmax > 0.0 && lam[k] > RANK_RTOL * lmax {
                rank += 1;
            }
        }
        let mut p = Matrix3::zeros();
        let mut pd = Matrix3::zeros();
        for k in 0..rank {
            let uk = u.column(k);
            p += uk * uk.transpose() / lam[k];
            pd += uk * uk.transpose() / (lam[k] + delta2);
        }
        g.rank = rank;
        g.eigen_path = true;
        g.eig_vectors = u;
        g.eig_values = lam;
        g.ld_a = lam[..rank].iter().map(|l| l.ln()).sum();
        a_pinv = p;
        a_damped_inv = pd;
    }
    g.a_pinv = a_pinv;
    for i in 0..d {
        let c = Vector3::new(g.j[3 * i], g.j[3 * i + 1], g.j[3 * i + 2]);
        let row0 = a_pinv * c; // (J' A^+)_i = (A^+ J_i)' since A^+ is symmetric
        let rowd = a_damped_inv * c;
        for k in 0..3 {
            g.jp0[3 * i + k] = row0[k];
            g.jp[3 * i + k] = rowd[k];
        }
    }
}

/// Records the whole trajectory (N x d, row-major) of a rollout.
#[derive(Debug, Clone)]
pub struct TrajectoryRecorder {
    /// Joint positions per grid point, row-major.
    pub q: Vec<f64>,
    /// Tracking error per grid point.
    pub tracking: Vec<f64>,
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
            near_singular_steps: 0,
            near_singular_at: Vec::new(),
        }
    }
}

impl StepObserver for TrajectoryRecorder {
    fn step(&mut self, n: usize, q: &[f64], geo: &StepGeometry) -> bool {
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
}
