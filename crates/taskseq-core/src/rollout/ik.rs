//! Null-space inverse kinematics rollouts (docs/METHOD.md 3.3-3.4).
//!
//! An [`IkProblem`] holds everything that does not depend on Theta: the chain, the blended
//! Cartesian means on the grid, the basis functions Phi and the initial posture. A rollout runs
//! `q_n = q_{n-1} + Jp r_n + P_N v(t_n) dt` with `J = J(q_{n-1})`, `v = Theta' Phi(t_n)`, and after
//! every step hands the step's geometry (`StepGeometry`: J, the decomposition of J J', the
//! pseudo-inverses) to a `StepObserver`, which is how the cost ([`crate::rollout::cost`]) and the
//! trajectory recorder see it without a second FK pass. Rollouts never allocate: all scratch lives
//! in an `IkWorkspace`, one per thread.
//!
//! The task space is the hand position (M = 3, the positional Jacobian) or, for pose tasks, the
//! hand pose (M = 6, the geometric Jacobian `[Jp; Jw]` and the orientation error as a log map,
//! docs/METHOD.md 7.5); the step is written once for both ([`crate::rollout::space`]).
//!
//! Rank handling: `A = J J'` (M x M) is inverted in closed form when it is far from singular
//! (`TaskSpace::full_rank`); otherwise (near a singularity, or when joints do not move the tip) it
//! is eigen-decomposed and directions with eigenvalue below `1e-9 * max eigenvalue` are dropped
//! (SVD-equivalent pseudo-inverse), so `P_N = I - J' A^+ J` stays the exact projector onto the
//! null space of J.

use nalgebra::{SMatrix, SVector, UnitQuaternion, Vector3};

use crate::math::so3;
use crate::robot::{Chain, Workspace};
use crate::rollout::bounds::JointBounds;
use crate::rollout::hard::{HardStep, HardTally, hold_box};
use crate::rollout::space::{Dim, RANK_RTOL, TaskSpace, col};

pub(crate) use crate::rollout::record::TrajectoryRecorder;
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

/// Everything a rollout needs that does not depend on Theta.
#[derive(Debug, Clone)]
pub struct IkProblem {
    pub(crate) chain: Chain,
    pub(crate) dt: f64,
    pub(crate) mu_bar: Vec<Vector3<f64>>,
    /// The blended orientation per grid point for pose problems (M = 6); None for position ones.
    pub(crate) orientation: Option<Vec<UnitQuaternion<f64>>>,
    pub(crate) phi: Vec<f64>,
    pub(crate) n_basis: usize,
    pub(crate) q0: Vec<f64>,
    pub(crate) mode: IkMode,
    pub(crate) damping: f64,
    /// `ik.joint_limits = "hard"`: every step is solved under the box these limits allow.
    pub(crate) bounds: Option<JointBounds>,
    /// The step before `q0` (zeros: the rollout starts at rest), for the first step's box.
    pub(crate) dq0: Vec<f64>,
}

/// The geometry of one IK step in a task space of dimension M (3: position, 6: pose), shared with
/// the observer. `J = J(q_{n-1})`.
#[derive(Debug, Clone)]
pub(crate) struct StepGeometry<const M: usize = 3> {
    /// Task Jacobian, column-major M x d (`j[M*i + a]` = row a, column i).
    pub j: Vec<f64>,
    /// `A = J J'`.
    pub a: SMatrix<f64, M, M>,
    /// `A^+` (the inverse when `rank == M`).
    pub a_pinv: SMatrix<f64, M, M>,
    /// Rank kept (0..=M).
    pub rank: usize,
    /// Eigenvectors of A (columns; the first `rank` are kept) when `rank < M` or from the slow path.
    pub eig_vectors: SMatrix<f64, M, M>,
    /// Eigenvalues of A matching `eig_vectors`.
    pub eig_values: [f64; M],
    /// Whether the eigen-decomposition was used.
    pub eigen_path: bool,
    /// `ln det A` when `rank == M`.
    pub ld_a: f64,
    /// Damped pseudo-inverse Jp (d x M, row-major: `jp[M*i + a]`).
    pub jp: Vec<f64>,
    /// Undamped pseudo-inverse `J' A^+` (d x M, row-major), defines `P_N = I - J' A^+ J`.
    pub jp0: Vec<f64>,
}

impl<const M: usize> StepGeometry<M>
where
    Dim<M>: TaskSpace<M>,
{
    /// Zeroed geometry for d joints.
    pub fn new(d: usize) -> Self {
        StepGeometry {
            j: vec![0.0; M * d],
            a: SMatrix::zeros(),
            a_pinv: SMatrix::zeros(),
            rank: 0,
            eig_vectors: SMatrix::identity(),
            eig_values: [0.0; M],
            eigen_path: false,
            ld_a: 0.0,
            jp: vec![0.0; M * d],
            jp0: vec![0.0; M * d],
        }
    }

    /// Geometry of a given Jacobian (M x d, `j[M * i + a]` = row a of column i), decomposed as in
    /// a rollout step.
    pub fn from_jacobian(j: &[f64], damping: f64) -> Self {
        let d = j.len() / M;
        let mut g = StepGeometry::new(d);
        g.j.copy_from_slice(j);
        decompose(&mut g, d, damping);
        g
    }
}

/// Per-thread scratch space of a rollout.
#[derive(Debug, Clone)]
pub(crate) struct IkWorkspace {
    /// Kinematics scratch.
    pub kin: Workspace,
    /// The step geometry handed to observers of position problems.
    pub geo: StepGeometry<3>,
    /// The step geometry handed to observers of pose problems.
    pub pose_geo: StepGeometry<6>,
    /// q_{n-1}.
    pub q_prev: Vec<f64>,
    /// q_n.
    pub q: Vec<f64>,
    v: Vec<f64>,
    /// The hard-limit step's scratch (problems with bounds).
    pub hard: HardStep,
}

/// Receives each step of a rollout in a task space of dimension M. `step` returns false to abort
/// the rollout early. [`IkProblem::rollout`] needs an observer of both spaces.
pub(crate) trait StepObserver<const M: usize = 3> {
    /// Called after `q_n` (n >= 1) is computed from `q_{n-1}`; `geo` is the geometry at `q_{n-1}`.
    fn step(&mut self, n: usize, q: &[f64], geo: &StepGeometry<M>) -> bool;
    /// Called with every tracking error `|FK(q_n) - mu_bar_n|` (n = 0..N-1). Returns false to abort.
    fn tracking(&mut self, _n: usize, _error: f64) -> bool {
        true
    }
    /// Pose problems: called with every orientation error (rad, the angle between the tip
    /// orientation at q_n and the reference at n), after `tracking`. Returns false to abort.
    fn orientation_tracking(&mut self, _n: usize, _angle: f64) -> bool {
        true
    }
}

/// What a rollout reports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RolloutSummary {
    /// max_n |FK(q_n) - mu_bar_n| over the steps run.
    pub tracking_error_max: f64,
    /// Pose problems: the largest angle (rad) between the tip orientation and its reference over
    /// the steps run; 0 for position problems.
    pub orientation_error_max: f64,
    /// False when the observer aborted or q became non-finite.
    pub completed: bool,
    /// `ik.joint_limits = "hard"`: steps that ended with a joint on a bound of its box.
    pub saturated_steps: usize,
    /// `ik.joint_limits = "hard"`: steps whose task motion had to be scaled down.
    pub task_scaled_steps: usize,
    /// The smallest task scale of the rollout (1 when no step was scaled).
    pub task_scale_min: f64,
}

impl IkProblem {
    /// The task-space correction `r_n` of step n in a task space of dimension M (closed loop:
    /// reference at n minus the current tip, `tip` from [`TaskSpace::tip`]; open loop: reference
    /// at n minus reference at n - 1); for M = 6 the rotation part is the log of the orientation
    /// error at the tip.
    #[inline(always)]
    pub(crate) fn residual<const M: usize>(
        &self,
        n: usize,
        kin: &Workspace,
        tip: Option<&UnitQuaternion<f64>>,
    ) -> SVector<f64, M> {
        let mut r = SVector::<f64, M>::zeros();
        let dp = match self.mode {
            IkMode::ClosedLoop => self.mu_bar[n] - kin.position,
            IkMode::OpenLoop => self.mu_bar[n] - self.mu_bar[n - 1],
        };
        r.fixed_rows_mut::<3>(0).copy_from(&dp);
        if M == 6 {
            let refs = self.orientation.as_deref().expect("a pose problem");
            let dr = match self.mode {
                IkMode::ClosedLoop => so3::log_at(tip.expect("the tip orientation"), &refs[n]),
                IkMode::OpenLoop => so3::log_at(&refs[n - 1], &refs[n]),
            };
            for a in 0..3 {
                r[3 + a] = dr[a];
            }
        }
        r
    }

    /// The angle (rad) between the tip orientation and the orientation reference at n, for pose
    /// tasks (M = 6); None for position tasks.
    #[inline(always)]
    pub(crate) fn orientation_error<const M: usize>(
        &self,
        n: usize,
        tip: Option<&UnitQuaternion<f64>>,
    ) -> Option<f64> {
        if M != 6 {
            return None;
        }
        let refs = self.orientation.as_deref().expect("a pose problem");
        Some(so3::angle_between(
            tip.expect("the tip orientation"),
            &refs[n],
        ))
    }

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
        let d0 = q0.len();
        Ok(IkProblem {
            chain,
            dt,
            mu_bar,
            orientation: None,
            phi,
            n_basis,
            q0,
            mode,
            damping,
            bounds: None,
            dq0: vec![0.0; d0],
        })
    }

    /// Starts the rollout moving: `dq0` is the step before `q0` (one value per joint, finite),
    /// which the first step's acceleration bound under hard limits is relative to (a rollout
    /// from a point of a moving plan, docs/METHOD.md 11.5).
    pub fn with_initial_step(mut self, dq0: Vec<f64>) -> crate::error::Result<IkProblem> {
        if dq0.len() != self.dof() || dq0.iter().any(|v| !v.is_finite()) {
            return Err(crate::error::Error::invalid(
                "dq0",
                format!("expected {} finite joint values, got {:?}", self.dof(), dq0),
            ));
        }
        self.dq0 = dq0;
        Ok(self)
    }

    /// Solves every step under the box of `bounds` (`ik.joint_limits = "hard"`,
    /// docs/METHOD.md 9): one value per joint in each of its vectors, velocity and acceleration
    /// limits > 0 (`+inf` for none), `lower <= upper`.
    pub fn with_bounds(mut self, bounds: JointBounds) -> crate::error::Result<IkProblem> {
        use crate::error::Error;
        let d = self.dof();
        let lengths = [
            bounds.lower.len(),
            bounds.upper.len(),
            bounds.velocity.len(),
            bounds.acceleration.len(),
        ];
        if lengths.iter().any(|&l| l != d) {
            return Err(Error::invalid(
                "bounds",
                format!(
                    "expected {d} values in each of lower, upper, velocity, acceleration, got {lengths:?}"
                ),
            ));
        }
        for (field, values) in [
            ("velocity", &bounds.velocity),
            ("acceleration", &bounds.acceleration),
        ] {
            if let Some(v) = values.iter().find(|v| !(**v > 0.0)) {
                return Err(Error::invalid(
                    field,
                    format!("limits must be > 0, got {v}"),
                ));
            }
        }
        if let Some(i) = (0..d).find(|&i| !(bounds.lower[i] <= bounds.upper[i])) {
            return Err(Error::invalid(
                "bounds",
                format!(
                    "joint {i}: lower limit {} above upper limit {}",
                    bounds.lower[i], bounds.upper[i]
                ),
            ));
        }
        if bounds.dt != self.dt {
            return Err(Error::invalid(
                "bounds.dt",
                format!("must be the problem's dt {}, got {}", self.dt, bounds.dt),
            ));
        }
        self.bounds = Some(bounds);
        Ok(self)
    }

    /// The hard limits of every step, when the problem has them.
    pub fn bounds(&self) -> Option<&JointBounds> {
        self.bounds.as_ref()
    }

    /// Makes this a pose problem (M = 6): the hand also tracks `orientation`, one unit quaternion
    /// per grid point, with the geometric Jacobian and the log-map orientation error
    /// (docs/METHOD.md 7.5). Needs at least 6 active joints.
    pub fn with_orientation(
        mut self,
        orientation: Vec<UnitQuaternion<f64>>,
    ) -> crate::error::Result<IkProblem> {
        use crate::error::Error;
        if orientation.len() != self.mu_bar.len() {
            return Err(Error::invalid(
                "orientation",
                format!(
                    "expected one orientation per grid point ({}), got {}",
                    self.mu_bar.len(),
                    orientation.len()
                ),
            ));
        }
        if self.dof() < 6 {
            return Err(Error::invalid(
                "orientation",
                format!(
                    "a pose task needs at least 6 active joints to track position and orientation; the chain {} -> {} has {}",
                    self.chain.base(),
                    self.chain.tip(),
                    self.dof()
                ),
            ));
        }
        self.orientation = Some(orientation);
        Ok(self)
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
    /// Task-space dimension M: 6 for pose problems, 3 for position ones.
    pub fn task_dim(&self) -> usize {
        if self.orientation.is_some() { 6 } else { 3 }
    }
    /// The orientation reference per grid point of a pose problem.
    pub fn orientation(&self) -> Option<&[UnitQuaternion<f64>]> {
        self.orientation.as_deref()
    }

    /// A workspace sized for this problem.
    pub(crate) fn workspace(&self) -> IkWorkspace {
        let d = self.dof();
        IkWorkspace {
            kin: self.chain.workspace(),
            geo: StepGeometry::new(d),
            pose_geo: StepGeometry::new(d),
            q_prev: vec![0.0; d],
            q: vec![0.0; d],
            v: vec![0.0; d],
            hard: HardStep::new(d),
        }
    }

    /// Runs one rollout with null-space parameters `theta` (O x d row-major), calling `obs` at each
    /// step (with [`IkWorkspace::geo`] for position problems, [`IkWorkspace::pose_geo`] for pose
    /// ones). The final posture is left in `ws.q`.
    ///
    /// # Panics
    ///
    /// When `theta` is shorter than [`IkProblem::n_params`] or `ws` was made for another problem.
    pub(crate) fn rollout<O: StepObserver<3> + StepObserver<6>>(
        &self,
        theta: &[f64],
        ws: &mut IkWorkspace,
        obs: &mut O,
    ) -> RolloutSummary {
        if self.orientation.is_some() {
            self.rollout_in::<6, O>(theta, ws, obs)
        } else {
            self.rollout_in::<3, O>(theta, ws, obs)
        }
    }

    /// [`IkProblem::rollout`] in the task space M the caller knows this problem has.
    ///
    /// # Panics
    ///
    /// As [`IkProblem::rollout`], and when M is not [`IkProblem::task_dim`].
    pub(crate) fn rollout_in<const M: usize, O: StepObserver<M>>(
        &self,
        theta: &[f64],
        ws: &mut IkWorkspace,
        obs: &mut O,
    ) -> RolloutSummary
    where
        Dim<M>: TaskSpace<M> + Geometry<M>,
    {
        assert_eq!(M, self.task_dim(), "a rollout in the problem's task space");
        let d = self.dof();
        let nb = self.n_basis;
        debug_assert_eq!(theta.len(), nb * d);
        let n_steps = self.n_steps();
        let geo = <Dim<M> as Geometry<M>>::of(&mut ws.geo, &mut ws.pose_geo);
        ws.q.copy_from_slice(&self.q0);
        ws.hard.dq_prev.copy_from_slice(&self.dq0);
        // Each rollout starts cold, so that it does not depend on the one before.
        ws.hard.solver.forget();
        let mut tally = HardTally {
            saturated: 0,
            scaled: 0,
            scale_min: 1.0,
        };
        let aborted =
            |track_max, angle_max, tally: &HardTally| tally.summary(track_max, angle_max, false);
        let mut maxima = (0.0, 0.0);
        for n in 1..n_steps {
            std::mem::swap(&mut ws.q_prev, &mut ws.q);
            let Some(tip) =
                self.step_geometry::<M, O>(n, &ws.q_prev, &mut ws.kin, geo, obs, &mut maxima)
            else {
                return aborted(maxima.0, maxima.1, &tally);
            };
            // Task-space correction.
            let r = self.residual::<M>(n, &ws.kin, tip.as_ref());
            null_velocity(&self.phi[n * nb..(n + 1) * nb], theta, &mut ws.v);
            if !ik_step(geo, &r, &ws.v, self.dt, &ws.q_prev, &mut ws.q) {
                return aborted(f64::INFINITY, maxima.1, &tally);
            }
            if let Some(b) = &self.bounds
                && let Some(step) = hold_box(b, geo, &mut ws.hard, &ws.q_prev, &mut ws.q)
            {
                tally.add(step);
            }
            if !obs.step(n, &ws.q, geo) {
                return aborted(maxima.0, maxima.1, &tally);
            }
        }
        let completed = self.last_tracking::<M, O>(&ws.q, &mut ws.kin, obs, &mut maxima);
        tally.summary(maxima.0, maxima.1, completed)
    }

    /// Feeds a given trajectory `q` (N x d, row-major, q_0 first) to `obs` exactly as a rollout
    /// producing it would have: at each step n the geometry of J(q_{n-1}) and the tracking and
    /// orientation errors of q_{n-1}, then q_n (the objective of a measured trajectory,
    /// docs/METHOD.md 11.7). The summary's hard-limit counters are 0 (nothing was held).
    ///
    /// # Panics
    ///
    /// When `q` is not N x d or M is not [`IkProblem::task_dim`].
    pub(crate) fn replay_in<const M: usize, O: StepObserver<M>>(
        &self,
        q: &[f64],
        ws: &mut IkWorkspace,
        obs: &mut O,
    ) -> RolloutSummary
    where
        Dim<M>: TaskSpace<M> + Geometry<M>,
    {
        assert_eq!(M, self.task_dim(), "a replay in the problem's task space");
        let d = self.dof();
        assert_eq!(
            q.len(),
            self.n_steps() * d,
            "a trajectory on the problem's grid"
        );
        let geo = <Dim<M> as Geometry<M>>::of(&mut ws.geo, &mut ws.pose_geo);
        let tally = HardTally {
            saturated: 0,
            scaled: 0,
            scale_min: 1.0,
        };
        let mut maxima = (0.0, 0.0);
        for (n, pair) in q.windows(2 * d).step_by(d).enumerate() {
            let (q_prev, q_n) = pair.split_at(d);
            if self
                .step_geometry::<M, O>(n + 1, q_prev, &mut ws.kin, geo, obs, &mut maxima)
                .is_none()
                || !obs.step(n + 1, q_n, geo)
            {
                return tally.summary(maxima.0, maxima.1, false);
            }
        }
        let last = &q[q.len() - d..];
        let completed = self.last_tracking::<M, O>(last, &mut ws.kin, obs, &mut maxima);
        tally.summary(maxima.0, maxima.1, completed)
    }

    /// The start of step n from `q_prev` = q_{n-1}: FK and Jacobian, the tracking (and for pose
    /// problems orientation) error of q_{n-1} reported to `obs` and folded into `maxima`, and J
    /// J' decomposed into `geo`. Returns the tip orientation (pose problems), or None when `obs`
    /// stops the rollout.
    #[inline(always)]
    fn step_geometry<const M: usize, O: StepObserver<M>>(
        &self,
        n: usize,
        q_prev: &[f64],
        kin: &mut Workspace,
        geo: &mut StepGeometry<M>,
        obs: &mut O,
        maxima: &mut (f64, f64),
    ) -> Option<Option<UnitQuaternion<f64>>>
    where
        Dim<M>: TaskSpace<M>,
    {
        self.chain.fk_jacobian_unchecked(q_prev, kin);
        let err_prev = (kin.position - self.mu_bar[n - 1]).norm();
        maxima.0 = maxima.0.max(err_prev);
        if !obs.tracking(n - 1, err_prev) {
            return None;
        }
        let tip = Dim::<M>::tip(kin);
        if let Some(angle) = self.orientation_error::<M>(n - 1, tip.as_ref()) {
            maxima.1 = maxima.1.max(angle);
            if !obs.orientation_tracking(n - 1, angle) {
                return None;
            }
        }
        Dim::<M>::fill_jacobian(kin, &mut geo.j);
        decompose(geo, self.dof(), self.damping);
        Some(tip)
    }

    /// The tracking (and orientation) check of the last posture `q` = q_{N-1}, reported to `obs`
    /// and folded into `maxima`; false when `obs` rejects it.
    fn last_tracking<const M: usize, O: StepObserver<M>>(
        &self,
        q: &[f64],
        kin: &mut Workspace,
        obs: &mut O,
        maxima: &mut (f64, f64),
    ) -> bool
    where
        Dim<M>: TaskSpace<M>,
    {
        let last = self.n_steps() - 1;
        self.chain.fk_unchecked(q, kin);
        let err = (kin.position - self.mu_bar[last]).norm();
        maxima.0 = maxima.0.max(err);
        let mut completed = obs.tracking(last, err);
        let tip = Dim::<M>::tip(kin);
        if let Some(angle) = self.orientation_error::<M>(last, tip.as_ref()) {
            maxima.1 = maxima.1.max(angle);
            completed &= obs.orientation_tracking(last, angle);
        }
        completed
    }
}

/// Picks the workspace's geometry of task space M.
pub(crate) trait Geometry<const M: usize> {
    /// The geometry of dimension M among the workspace's two.
    fn of<'a>(
        geo: &'a mut StepGeometry<3>,
        pose_geo: &'a mut StepGeometry<6>,
    ) -> &'a mut StepGeometry<M>;
}

impl Geometry<3> for Dim<3> {
    fn of<'a>(geo: &'a mut StepGeometry<3>, _: &'a mut StepGeometry<6>) -> &'a mut StepGeometry<3> {
        geo
    }
}

impl Geometry<6> for Dim<6> {
    fn of<'a>(_: &'a mut StepGeometry<3>, geo: &'a mut StepGeometry<6>) -> &'a mut StepGeometry<6> {
        geo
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
pub(crate) fn ik_step<const M: usize>(
    geo: &StepGeometry<M>,
    r: &SVector<f64, M>,
    v: &[f64],
    dt: f64,
    q_prev: &[f64],
    q: &mut [f64],
) -> bool {
    let d = v.len();
    let mut jv: SVector<f64, M> = SVector::zeros();
    for i in 0..d {
        let vi = v[i];
        for a in 0..M {
            jv[a] += geo.j[M * i + a] * vi;
        }
    }
    let mut finite = true;
    for i in 0..d {
        let jp = &geo.jp[M * i..M * i + M];
        let jp0 = &geo.jp0[M * i..M * i + M];
        let mut task: f64 = jp[0] * r[0];
        let mut back: f64 = jp0[0] * jv[0];
        for a in 1..M {
            task += jp[a] * r[a];
            back += jp0[a] * jv[a];
        }
        let pv: f64 = v[i] - back;
        let qi: f64 = q_prev[i] + task + pv * dt;
        finite &= qi.is_finite();
        q[i] = qi;
    }
    finite
}

/// `A = J J'` of an M x d Jacobian (`j[M * i + a]` = row a of column i), exactly symmetric.
pub(crate) fn jjt<const M: usize>(j: &[f64], d: usize) -> SMatrix<f64, M, M> {
    let mut a = SMatrix::<f64, M, M>::zeros();
    for i in 0..d {
        let c = &j[M * i..M * i + M];
        for r in 0..M {
            for s in r..M {
                a[(r, s)] += c[r] * c[s];
            }
        }
    }
    for r in 1..M {
        for s in 0..r {
            a[(r, s)] = a[(s, r)];
        }
    }
    a
}

/// Fills A = J J', its (pseudo-)inverse and the pseudo-inverses Jp (damped) and J' A^+.
pub(crate) fn decompose<const M: usize>(g: &mut StepGeometry<M>, d: usize, damping: f64)
where
    Dim<M>: TaskSpace<M>,
{
    let a = jjt::<M>(&g.j, d);
    g.a = a;
    let delta2 = damping * damping;
    let eye = SMatrix::<f64, M, M>::identity();
    let (a_pinv, a_damped_inv);
    if let Some((ld, inv)) = Dim::<M>::full_rank(&a) {
        g.rank = M;
        g.eigen_path = false;
        g.ld_a = ld;
        a_pinv = inv;
        a_damped_inv = if delta2 > 0.0 {
            Dim::<M>::ld_inv(&(a + eye * delta2)).1
        } else {
            a_pinv
        };
    } else {
        let (vectors, values) = Dim::<M>::eigen(&a);
        // Sort eigenpairs by decreasing eigenvalue.
        let mut idx: [usize; M] = std::array::from_fn(|i| i);
        idx.sort_by(|&x, &y| values[y].total_cmp(&values[x]));
        let lmax = values[idx[0]].max(0.0);
        let mut u = SMatrix::<f64, M, M>::zeros();
        let mut lam = [0.0; M];
        let mut rank = 0;
        for (k, &i) in idx.iter().enumerate() {
            u.set_column(k, &vectors.column(i));
            lam[k] = values[i];
            if lmax > 0.0 && lam[k] > RANK_RTOL * lmax {
                rank += 1;
            }
        }
        let mut p = SMatrix::<f64, M, M>::zeros();
        let mut pd = SMatrix::<f64, M, M>::zeros();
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
        let c = col::<M>(&g.j, i);
        let row0 = a_pinv * c; // (J' A^+)_i = (A^+ J_i)' since A^+ is symmetric
        g.jp0[M * i..M * i + M].copy_from_slice(row0.as_slice());
    }
    if delta2 > 0.0 {
        for i in 0..d {
            let rowd = a_damped_inv * col::<M>(&g.j, i);
            g.jp[M * i..M * i + M].copy_from_slice(rowd.as_slice());
        }
    } else {
        // Undamped: Jp is J' A^+, bit for bit (the same product).
        g.jp.copy_from_slice(&g.jp0);
    }
}
