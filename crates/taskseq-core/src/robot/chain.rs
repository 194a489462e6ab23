//! Serial kinematic chains from URDF: forward kinematics and Jacobians (model/data split).
//!
//! A [`Chain`] is the immutable model: the path from a `base` link down to a `tip` link with fixed
//! and locked joints folded into constant transforms, each active joint's frame pre-rotated so that
//! its (normalized) axis is the local z axis, and joint limits. A [`Workspace`] is the per-thread
//! scratch space one FK/Jacobian pass writes into; [`Chain::fk`] and [`Chain::fk_jacobian`] never
//! allocate, so many threads can share one chain, each with its own workspace.
//!
//! Conventions: everything is expressed in the `base` link frame; the Jacobian's reference point is
//! the tip frame origin; the full Jacobian's rows are `[linear; angular]`.
//!
//! URDF reading goes through `urdf-rs`, after a tolerant pass that accepts two things real robot
//! files contain and `urdf-rs` rejects: an empty `<texture/>` element and a `<limit>` without
//! `velocity` (or `effort`), which are given the value 0 since kinematics does not use them.

use std::collections::BTreeMap;
use std::path::Path;

use nalgebra::{Matrix3, Matrix3xX, Matrix6xX, Rotation3, Unit, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::robot::urdf::{path_down, read_robot, root_link};

/// A rigid transform (rotation, translation): `x_parent = r * x_child + p`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Transform {
    /// Rotation matrix.
    pub r: Matrix3<f64>,
    /// Translation.
    pub p: Vector3<f64>,
}

impl Transform {
    /// The identity transform.
    pub fn identity() -> Self {
        Transform {
            r: Matrix3::identity(),
            p: Vector3::zeros(),
        }
    }

    /// Composition `self * other`.
    pub fn then(&self, other: &Transform) -> Transform {
        Transform {
            r: self.r * other.r,
            p: self.r * other.p + self.p,
        }
    }

    fn from_pose(xyz: [f64; 3], rpy: [f64; 3]) -> Transform {
        Transform {
            r: *Rotation3::from_euler_angles(rpy[0], rpy[1], rpy[2]).matrix(),
            p: Vector3::new(xyz[0], xyz[1], xyz[2]),
        }
    }
}

/// The kind of an active joint.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum JointKind {
    /// Rotation about the axis (revolute or continuous).
    Revolute,
    /// Translation along the axis.
    Prismatic,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct ActiveJoint {
    /// Transform from the previous active joint's (aligned) frame to this joint's aligned frame at q = 0.
    before: Transform,
    kind: JointKind,
}

/// How the active joints are chosen and what the others are locked at.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ChainOptions {
    /// Active joints by name (a subset of the chain's movable joints, any order; the chain keeps
    /// chain order). `None`: every movable joint of the chain is active.
    pub joints: Option<Vec<String>>,
    /// Values of chain joints that are not active. A movable chain joint that is neither active nor
    /// listed here is locked at 0, or at the middle of its limits when 0 is outside them.
    pub locked: BTreeMap<String, f64>,
}

/// A description of one joint of the chain, active or locked, for logging (e.g. `/tf` frames).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChainJointInfo {
    /// URDF joint name.
    pub name: String,
    /// Parent link name.
    pub parent: String,
    /// Child link name.
    pub child: String,
    /// URDF `<origin>` of the joint: parent -> joint frame at zero position.
    pub origin: Transform,
    /// Unit axis in the joint frame (zero for fixed joints).
    pub axis: Vector3<f64>,
    /// None for fixed joints.
    pub kind: Option<JointKind>,
    /// Index among active joints, or None for fixed and locked joints.
    pub active_index: Option<usize>,
    /// Position of a locked joint (0 for fixed joints and unused for active ones).
    pub locked_value: f64,
}

/// An immutable serial chain from `base` to `tip` built from a URDF.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Chain {
    base: String,
    tip: String,
    joints: Vec<ActiveJoint>,
    /// Transform from the last active joint's aligned frame (or the base) to the tip.
    tip_offset: Transform,
    names: Vec<String>,
    lower: Vec<f64>,
    upper: Vec<f64>,
    /// URDF `<limit velocity>` of the active joints where positive and finite, else +inf.
    velocity: Vec<f64>,
    path: Vec<ChainJointInfo>,
    /// Every joint of the URDF tree, parents before children, and the root link.
    tree: Vec<ChainJointInfo>,
    root: String,
}

/// Per-thread scratch space and outputs of one FK (+ Jacobian) pass.
#[derive(Debug, Clone)]
pub struct Workspace {
    /// Tip position in the base frame.
    pub position: Vector3<f64>,
    /// Tip rotation in the base frame.
    pub rotation: Matrix3<f64>,
    /// Positional Jacobian (3 x d), filled by [`Chain::fk_jacobian`].
    pub jacobian: Matrix3xX<f64>,
    /// Angular Jacobian (3 x d), filled by [`Chain::fk_jacobian`].
    pub angular: Matrix3xX<f64>,
    axes: Vec<Vector3<f64>>,
    origins: Vec<Vector3<f64>>,
}

impl Workspace {
    /// Unit axes of the active joints in the base frame, from the last FK + Jacobian pass.
    pub fn axes(&self) -> &[Vector3<f64>] {
        &self.axes
    }

    /// Origins of the active joints in the base frame, from the last FK + Jacobian pass.
    pub fn origins(&self) -> &[Vector3<f64>] {
        &self.origins
    }

    /// The full 6 x d Jacobian `[linear; angular]` (allocates; use the fields in hot loops).
    pub fn jacobian_full(&self) -> Matrix6xX<f64> {
        let d = self.jacobian.ncols();
        let mut j = Matrix6xX::zeros(d);
        j.fixed_rows_mut::<3>(0).copy_from(&self.jacobian);
        j.fixed_rows_mut::<3>(3).copy_from(&self.angular);
        j
    }
}

/// `robot.locked` may name only movable joints of the chain that are not active.
fn check_locked(
    options: &ChainOptions,
    movable: &[&str],
    active: &[&str],
    base: &str,
    tip: &str,
) -> Result<()> {
    for name in options.locked.keys() {
        if !movable.contains(&name.as_str()) {
            return Err(Error::config(
                format!("robot.locked.{name}"),
                format!(
                    "not a movable joint of the chain {base} -> {tip}; its movable joints are: {}",
                    movable.join(", ")
                ),
            ));
        }
        if active.contains(&name.as_str()) {
            return Err(Error::config(
                format!("robot.locked.{name}"),
                "this joint is active; remove it from robot.locked or from robot.joints",
            ));
        }
    }
    Ok(())
}

/// One joint of the path: its kind, unit axis, limits, and whether it is active (its index among
/// the active joints) or locked (its value); errors name the joint.
fn describe_joint(
    j: &urdf_rs::Joint,
    active: &[&str],
    n_active: usize,
    options: &ChainOptions,
    source: Option<&str>,
) -> Result<(ChainJointInfo, f64, f64)> {
    let origin = Transform::from_pose(*j.origin.xyz, *j.origin.rpy);
    let kind = match j.joint_type {
        urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous => Some(JointKind::Revolute),
        urdf_rs::JointType::Prismatic => Some(JointKind::Prismatic),
        _ => None,
    };
    let axis_raw = Vector3::new(j.axis.xyz[0], j.axis.xyz[1], j.axis.xyz[2]);
    let axis = if kind.is_some() {
        let n = axis_raw.norm();
        if !(n > 1e-12) || !n.is_finite() {
            return Err(Error::urdf(
                source,
                format!(
                    "joint '{}': <axis xyz> {:?} has zero length",
                    j.name, *j.axis.xyz
                ),
            ));
        }
        axis_raw / n
    } else {
        Vector3::zeros()
    };
    let (lo, hi) = match j.joint_type {
        urdf_rs::JointType::Continuous => (f64::NEG_INFINITY, f64::INFINITY),
        _ => (j.limit.lower, j.limit.upper),
    };
    let active_index = if kind.is_some() && active.contains(&j.name.as_str()) {
        Some(n_active)
    } else {
        None
    };
    let locked_value = match (kind, active_index) {
        (Some(_), None) => options.locked.get(&j.name).copied().unwrap_or_else(|| {
            if (lo..=hi).contains(&0.0) || lo > hi {
                0.0
            } else {
                0.5 * (lo + hi)
            }
        }),
        _ => 0.0,
    };
    if !locked_value.is_finite() {
        return Err(Error::config(
            format!("robot.locked.{}", j.name),
            format!("value {locked_value} is not finite"),
        ));
    }
    let info = ChainJointInfo {
        name: j.name.clone(),
        parent: j.parent.link.clone(),
        child: j.child.link.clone(),
        origin,
        axis,
        kind,
        active_index,
        locked_value,
    };
    Ok((info, lo, hi))
}

/// A rotation whose third column is `axis` (unit) exactly, so that the joint's local z is the URDF
/// axis bit for bit: the branch-free orthonormal basis of Duff et al., "Building an Orthonormal
/// Basis, Revisited" (JCGT 2017). No `acos` or cross product of nearly parallel vectors, so an
/// axis 1e-12 off ±z is as exact as one on it (columns orthonormal to ~1 ulp).
fn rotation_aligning_z_to(axis: &Vector3<f64>) -> Matrix3<f64> {
    let n = axis;
    let sign = 1f64.copysign(n.z);
    let a = -1.0 / (sign + n.z);
    let b = n.x * n.y * a;
    Matrix3::from_columns(&[
        Vector3::new(1.0 + sign * n.x * n.x * a, sign * b, -sign * n.x),
        Vector3::new(b, sign + n.y * n.y * a, -n.y),
        *n,
    ])
}

impl Chain {
    /// Reads a URDF file and builds the chain from `base` to `tip`.
    pub fn from_urdf_file(
        path: impl AsRef<Path>,
        base: &str,
        tip: &str,
        options: &ChainOptions,
    ) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
            path: path.to_owned(),
            source,
        })?;
        Self::build(&text, Some(&path.display().to_string()), base, tip, options)
    }

    /// Builds the chain from URDF text.
    pub fn from_urdf_str(
        text: &str,
        base: &str,
        tip: &str,
        options: &ChainOptions,
    ) -> Result<Self> {
        Self::build(text, None, base, tip, options)
    }

    fn build(
        text: &str,
        source: Option<&str>,
        base: &str,
        tip: &str,
        options: &ChainOptions,
    ) -> Result<Self> {
        let (robot, parent_joint) = read_robot(text, source)?;
        let path = path_down(&robot, &parent_joint, base, tip, source)?;
        let active = Self::active_joints(&robot, &path, base, tip, options, source)?;
        let mut chain = Self::fold(&robot, &path, &active, base, tip, options, source)?;
        (chain.tree, chain.root) = whole_tree(&robot, &parent_joint, &active, options, source)?;
        Ok(chain)
    }

    /// The active joints of the path by name: every movable joint, or `options.joints`; checks
    /// the joint types on the path and `options.locked`.
    fn active_joints<'r>(
        robot: &'r urdf_rs::Robot,
        path: &[usize],
        base: &str,
        tip: &str,
        options: &ChainOptions,
        source: Option<&str>,
    ) -> Result<Vec<&'r str>> {
        // Movable joints of the path and the active subset.
        let movable: Vec<&str> = path
            .iter()
            .map(|&i| &robot.joints[i])
            .filter(|j| {
                matches!(
                    j.joint_type,
                    urdf_rs::JointType::Revolute
                        | urdf_rs::JointType::Continuous
                        | urdf_rs::JointType::Prismatic
                )
            })
            .map(|j| j.name.as_str())
            .collect();
        for &i in path {
            let j = &robot.joints[i];
            if let Some(m) = &j.mimic {
                // Refused rather than silently independent: a mimic joint is driven by another.
                return Err(Error::urdf(
                    source,
                    format!(
                        "joint '{}' on the chain {base} -> {tip} mimics joint '{}'; mimic joints on the chain are not supported (remove its <mimic> element to plan it as an independent joint)",
                        j.name, m.joint
                    ),
                ));
            }
            if matches!(
                j.joint_type,
                urdf_rs::JointType::Floating
                    | urdf_rs::JointType::Planar
                    | urdf_rs::JointType::Spherical
            ) {
                return Err(Error::urdf(
                    source,
                    format!(
                        "joint '{}' between '{}' and '{}' is {}; only revolute, continuous, prismatic and fixed joints can be on the chain",
                        j.name,
                        j.parent.link,
                        j.child.link,
                        format!("{:?}", j.joint_type).to_lowercase()
                    ),
                ));
            }
        }
        let active: Vec<&str> = match &options.joints {
            None => movable.clone(),
            Some(list) => {
                for name in list {
                    if !movable.contains(&name.as_str()) {
                        return Err(Error::config(
                            "robot.joints",
                            format!(
                                "'{name}' is not a movable joint of the chain {base} -> {tip}; its movable joints are: {}",
                                movable.join(", ")
                            ),
                        ));
                    }
                }
                movable
                    .iter()
                    .copied()
                    .filter(|m| list.iter().any(|n| n == m))
                    .collect()
            }
        };
        check_locked(options, &movable, &active, base, tip)?;
        Ok(active)
    }

    /// Folds fixed and locked joints into constant transforms and pre-rotates each active joint's
    /// frame so that its axis is z.
    #[allow(clippy::too_many_arguments)]
    fn fold(
        robot: &urdf_rs::Robot,
        path: &[usize],
        active: &[&str],
        base: &str,
        tip: &str,
        options: &ChainOptions,
        source: Option<&str>,
    ) -> Result<Self> {
        let mut joints = Vec::new();
        let mut names = Vec::new();
        let mut lower = Vec::new();
        let mut upper = Vec::new();
        let mut velocity = Vec::new();
        let mut infos = Vec::new();
        // Accumulated constant transform since the last active joint's aligned frame.
        let mut acc = Transform::identity();
        for &i in path {
            let j = &robot.joints[i];
            let (info, lo, hi) = describe_joint(j, active, names.len(), options, source)?;
            let (origin, axis, kind, active_index, locked_value) = (
                info.origin,
                info.axis,
                info.kind,
                info.active_index,
                info.locked_value,
            );
            infos.push(info);
            acc = acc.then(&origin);
            match (kind, active_index) {
                (Some(k), Some(_)) => {
                    let align = rotation_aligning_z_to(&axis);
                    joints.push(ActiveJoint {
                        before: acc.then(&Transform {
                            r: align,
                            p: Vector3::zeros(),
                        }),
                        kind: k,
                    });
                    names.push(j.name.clone());
                    lower.push(lo);
                    upper.push(hi);
                    let v = j.limit.velocity;
                    velocity.push(if v > 0.0 && v.is_finite() {
                        v
                    } else {
                        f64::INFINITY
                    });
                    // The next constant transform starts in the aligned frame: undo the alignment.
                    acc = Transform {
                        r: align.transpose(),
                        p: Vector3::zeros(),
                    };
                }
                (Some(k), None) => {
                    let motion = match k {
                        JointKind::Revolute => Transform {
                            r: *Rotation3::from_axis_angle(
                                &Unit::new_unchecked(axis),
                                locked_value,
                            )
                            .matrix(),
                            p: Vector3::zeros(),
                        },
                        JointKind::Prismatic => Transform {
                            r: Matrix3::identity(),
                            p: axis * locked_value,
                        },
                    };
                    acc = acc.then(&motion);
                }
                (None, _) => {}
            }
        }
        Ok(Chain {
            base: base.to_owned(),
            tip: tip.to_owned(),
            joints,
            tip_offset: acc,
            names,
            lower,
            upper,
            velocity,
            path: infos,
            tree: Vec::new(),
            root: String::new(),
        })
    }

    /// Kinds of the active joints, chain order.
    pub fn kinds(&self) -> Vec<JointKind> {
        self.joints.iter().map(|j| j.kind).collect()
    }

    /// Number of active joints d.
    pub fn dof(&self) -> usize {
        self.joints.len()
    }
    /// Active joint names in chain order (base to tip).
    pub fn joint_names(&self) -> &[String] {
        &self.names
    }
    /// Lower limits of the active joints (-inf for continuous joints).
    pub fn lower(&self) -> &[f64] {
        &self.lower
    }
    /// Upper limits of the active joints (+inf for continuous joints).
    pub fn upper(&self) -> &[f64] {
        &self.upper
    }
    /// Velocity limits of the active joints from the URDF's `<limit velocity>` (rad/s or m/s):
    /// +inf where the file gives none, 0 (the value a missing attribute is read as) or a value
    /// that is not finite.
    pub fn velocity_limits(&self) -> &[f64] {
        &self.velocity
    }
    /// Base link name.
    pub fn base(&self) -> &str {
        &self.base
    }
    /// Tip link name.
    pub fn tip(&self) -> &str {
        &self.tip
    }
    /// Every joint on the path from base to tip (fixed, locked and active), in order.
    pub fn path(&self) -> &[ChainJointInfo] {
        &self.path
    }

    /// A workspace sized for this chain.
    pub fn workspace(&self) -> Workspace {
        let d = self.dof();
        Workspace {
            position: Vector3::zeros(),
            rotation: Matrix3::identity(),
            jacobian: Matrix3xX::zeros(d),
            angular: Matrix3xX::zeros(d),
            axes: vec![Vector3::zeros(); d],
            origins: vec![Vector3::zeros(); d],
        }
    }

    /// A ball that holds every tip position the chain can reach, whatever its joint values:
    /// `(center, radius)` with the center at the first active joint's origin (fixed in the base
    /// frame) and the radius the sum of the link offsets after it, the tip offset and each
    /// prismatic joint's largest travel. `None` without active joints or with an unbounded
    /// prismatic joint. An upper bound: a point outside the ball is out of reach for certain.
    pub fn reach(&self) -> Option<(Vector3<f64>, f64)> {
        let first = self.joints.first()?;
        let mut radius = self.tip_offset.p.norm();
        for (i, j) in self.joints.iter().enumerate() {
            if i > 0 {
                radius += j.before.p.norm();
            }
            if j.kind == JointKind::Prismatic {
                let travel = self.lower[i].abs().max(self.upper[i].abs());
                if !travel.is_finite() {
                    return None;
                }
                radius += travel;
            }
        }
        Some((first.before.p, radius))
    }

    /// Checks `q` (length d, finite) and that `ws` fits this chain.
    pub(crate) fn check_q(&self, q: &[f64], ws: &Workspace) -> Result<()> {
        if q.len() != self.dof() {
            return Err(Error::invalid(
                "q",
                format!(
                    "expected {} joint values ({}), got {}",
                    self.dof(),
                    self.names.join(", "),
                    q.len()
                ),
            ));
        }
        if let Some(i) = q.iter().position(|v| !v.is_finite()) {
            return Err(Error::invalid(
                "q",
                format!("value {} for joint '{}' is not finite", q[i], self.names[i]),
            ));
        }
        if ws.axes.len() != self.dof() {
            return Err(Error::invalid("workspace", "was made for another chain"));
        }
        Ok(())
    }

    #[inline]
    fn pass(&self, q: &[f64], ws: &mut Workspace, jac: bool) {
        let mut r = Matrix3::identity();
        let mut p = Vector3::zeros();
        for (i, j) in self.joints.iter().enumerate() {
            p += r * j.before.p;
            r *= j.before.r;
            match j.kind {
                JointKind::Revolute => {
                    let (s, c) = q[i].sin_cos();
                    let c0 = r.column(0).into_owned();
                    let c1 = r.column(1).into_owned();
                    r.set_column(0, &(c0 * c + c1 * s));
                    r.set_column(1, &(c1 * c - c0 * s));
                }
                JointKind::Prismatic => {
                    p += r.column(2) * q[i];
                }
            }
            if jac {
                ws.axes[i] = r.column(2).into_owned();
                ws.origins[i] = p;
            }
        }
        ws.position = r * self.tip_offset.p + p;
        ws.rotation = r * self.tip_offset.r;
        if jac {
            for (i, j) in self.joints.iter().enumerate() {
                let z = ws.axes[i];
                match j.kind {
                    JointKind::Revolute => {
                        ws.jacobian
                            .set_column(i, &z.cross(&(ws.position - ws.origins[i])));
                        ws.angular.set_column(i, &z);
                    }
                    JointKind::Prismatic => {
                        ws.jacobian.set_column(i, &z);
                        ws.angular.set_column(i, &Vector3::zeros());
                    }
                }
            }
        }
    }

    /// Forward kinematics only: fills `ws.position` and `ws.rotation`.
    pub fn fk(&self, q: &[f64], ws: &mut Workspace) -> Result<()> {
        self.check_q(q, ws)?;
        self.pass(q, ws, false);
        Ok(())
    }

    /// FK and both Jacobians in one pass: fills `ws.position`, `ws.rotation`, `ws.jacobian`
    /// (3 x d) and `ws.angular` (3 x d).
    pub fn fk_jacobian(&self, q: &[f64], ws: &mut Workspace) -> Result<()> {
        self.check_q(q, ws)?;
        self.pass(q, ws, true);
        Ok(())
    }

    /// [`Chain::fk_jacobian`] without the checks, for hot loops whose `q` is known to be valid
    /// (length d, finite) and whose workspace came from this chain.
    ///
    /// # Panics
    ///
    /// When `q` has fewer than [`Chain::dof`] entries or `ws` is another chain's workspace; [`Chain::fk_jacobian`] checks both and returns an error instead.
    #[inline]
    pub fn fk_jacobian_unchecked(&self, q: &[f64], ws: &mut Workspace) {
        debug_assert!(q.len() == self.dof() && ws.axes.len() == self.dof());
        self.pass(q, ws, true);
    }

    /// [`Chain::fk`] without the checks.
    ///
    /// # Panics
    ///
    /// As [`Chain::fk_jacobian_unchecked`]; [`Chain::fk`] checks instead.
    #[inline]
    pub fn fk_unchecked(&self, q: &[f64], ws: &mut Workspace) {
        debug_assert!(q.len() == self.dof());
        self.pass(q, ws, false);
    }

    /// The transform base -> each link of the path at `q` (for `/tf` logging): one entry per path
    /// joint, the child link's pose relative to its parent link.
    pub fn link_transforms(&self, q: &[f64]) -> Vec<Transform> {
        joint_transforms(&self.path, q)
    }

    /// Every joint of the URDF tree (not only the chain's), parents before children: fixed joints
    /// (and floating or planar ones, drawn at their origin) with `kind == None`, the chain's
    /// active joints with their `active_index`, and every other movable joint at its
    /// `locked_value` (from `robot.locked`, else 0, or the middle of its limits when 0 is outside
    /// them). With [`Chain::tree_transforms`] this is what robot_state_publisher would publish.
    pub fn tree(&self) -> &[ChainJointInfo] {
        &self.tree
    }

    /// The root link of the URDF tree (the link that is no joint's child).
    pub fn root(&self) -> &str {
        &self.root
    }

    /// The parent -> child transform of every joint of [`Chain::tree`] at `q` (active joints from
    /// `q`, the others at their locked value).
    ///
    /// # Panics
    ///
    /// When `q` is shorter than [`Chain::dof`].
    pub fn tree_transforms(&self, q: &[f64]) -> Vec<Transform> {
        joint_transforms(&self.tree, q)
    }
}

/// The parent -> child transform of each joint at `q`: `origin * motion(value)`.
fn joint_transforms(joints: &[ChainJointInfo], q: &[f64]) -> Vec<Transform> {
    joints
        .iter()
        .map(|j| {
            let value = match j.active_index {
                Some(i) => q[i],
                None => j.locked_value,
            };
            let motion = match j.kind {
                Some(JointKind::Revolute) => Transform {
                    r: *Rotation3::from_axis_angle(&Unit::new_unchecked(j.axis), value).matrix(),
                    p: Vector3::zeros(),
                },
                Some(JointKind::Prismatic) => Transform {
                    r: Matrix3::identity(),
                    p: j.axis * value,
                },
                None => Transform::identity(),
            };
            j.origin.then(&motion)
        })
        .collect()
}

/// Every joint of the URDF in breadth-first order from the root (so parents come first), described
/// as on the chain: the chain's active joints keep their index, the others get their locked value.
fn whole_tree(
    robot: &urdf_rs::Robot,
    parent_joint: &std::collections::HashMap<String, usize>,
    active: &[&str],
    options: &ChainOptions,
    source: Option<&str>,
) -> Result<(Vec<ChainJointInfo>, String)> {
    let root = root_link(robot, parent_joint, source)?;
    let mut children: std::collections::HashMap<&str, Vec<usize>> = Default::default();
    for (i, j) in robot.joints.iter().enumerate() {
        children.entry(j.parent.link.as_str()).or_default().push(i);
    }
    let mut order = Vec::with_capacity(robot.joints.len());
    let mut queue = std::collections::VecDeque::from([root]);
    while let Some(link) = queue.pop_front() {
        for &i in children.get(link).map(Vec::as_slice).unwrap_or(&[]) {
            order.push(i);
            queue.push_back(robot.joints[i].child.link.as_str());
        }
    }
    let mut tree = Vec::with_capacity(order.len());
    for i in order {
        let j = &robot.joints[i];
        let index = active.iter().position(|a| *a == j.name);
        let (mut info, _, _) = describe_joint(j, &[], 0, options, source)?;
        if info.kind.is_some() && index.is_some() {
            info.active_index = index;
            info.locked_value = 0.0;
        }
        tree.push(info);
    }
    Ok((tree, root.to_owned()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::prepare_text;

    /// A planar 3R arm in the x-y plane, link lengths 1, 0.8, 0.5 to the tip.
    const PLANAR: &str = r#"<robot name="planar">
      <link name="base"/><link name="l1"/><link name="l2"/><link name="l3"/><link name="tip"/>
      <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="0 0 2"/>
        <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
      <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="1 0 0"/><axis xyz="0 0 1"/>
        <limit lower="-3" upper="3"/></joint>
      <joint name="j3" type="continuous"><parent link="l2"/><child link="l3"/><origin xyz="0.8 0 0"/><axis xyz="0 0 1"/></joint>
      <joint name="fixed_tip" type="fixed"><parent link="l3"/><child link="tip"/><origin xyz="0.5 0 0"/></joint>
    </robot>"#;

    #[test]
    fn planar_arm_matches_closed_form_fk_and_jacobian() {
        let chain = Chain::from_urdf_str(PLANAR, "base", "tip", &ChainOptions::default()).unwrap();
        assert_eq!(chain.joint_names(), ["j1", "j2", "j3"]);
        assert_eq!(chain.upper()[2], f64::INFINITY);
        let q = [0.3, -0.7, 1.1];
        let mut ws = chain.workspace();
        chain.fk_jacobian(&q, &mut ws).unwrap();
        let (a1, a2, a3) = (q[0], q[0] + q[1], q[0] + q[1] + q[2]);
        let x = a1.cos() + 0.8 * a2.cos() + 0.5 * a3.cos();
        let y = a1.sin() + 0.8 * a2.sin() + 0.5 * a3.sin();
        assert!((ws.position - Vector3::new(x, y, 0.0)).norm() < 1e-14);
        let jx = [-y, -(0.8 * a2.sin() + 0.5 * a3.sin()), -0.5 * a3.sin()];
        let jy = [x, 0.8 * a2.cos() + 0.5 * a3.cos(), 0.5 * a3.cos()];
        for i in 0..3 {
            assert!((ws.jacobian[(0, i)] - jx[i]).abs() < 1e-14);
            assert!((ws.jacobian[(1, i)] - jy[i]).abs() < 1e-14);
            assert!((ws.angular[(2, i)] - 1.0).abs() < 1e-14);
        }
    }

    #[test]
    fn axis_alignment_is_exact_near_and_on_plus_minus_z() {
        let mut axes = vec![Vector3::z(), -Vector3::z(), Vector3::x(), -Vector3::y()];
        for eps in [
            1e-300,
            1e-16,
            2.220446049250313e-16,
            1e-12,
            1e-10,
            1e-8,
            1e-6,
            1e-3,
            0.3,
        ] {
            for sz in [1.0, -1.0] {
                axes.push(Vector3::new(eps, 0.0, sz).normalize());
                axes.push(Vector3::new(-0.6 * eps, 0.8 * eps, sz).normalize());
            }
        }
        axes.push(Vector3::new(-0.258819, -2.0285226262510233e-17, -0.965926).normalize());
        axes.push(Vector3::new(0.3, -0.5, 0.1).normalize());
        for n in &axes {
            let r = rotation_aligning_z_to(n);
            assert_eq!(
                r.column(2).into_owned(),
                *n,
                "z maps onto the axis bit for bit"
            );
            let err = (r.transpose() * r - Matrix3::identity()).abs().max();
            assert!(
                err <= 4.0 * f64::EPSILON,
                "not orthonormal by {err:e} for {n:?}"
            );
            assert!((r.determinant() - 1.0).abs() <= 4.0 * f64::EPSILON, "{n:?}");
        }
    }

    #[test]
    fn fk_about_an_axis_barely_off_z_matches_rodrigues_to_1e_15() {
        // One revolute joint about `axis`, the tip 1 m along x: the tip is Rodrigues' rotation of
        // (1, 0, 0) about the axis. The acos-based alignment lost up to 2e-8 m here.
        for eps in [1e-10, 1e-8, 1e-6] {
            for (ax, az) in [(eps, 1.0), (eps, -1.0), (-eps, 1.0)] {
                let urdf = format!(
                    r#"<robot name="r"><link name="b"/><link name="l"/><link name="t"/>
                    <joint name="j" type="continuous"><parent link="b"/><child link="l"/><axis xyz="{ax:e} 0 {az}"/></joint>
                    <joint name="f" type="fixed"><parent link="l"/><child link="t"/><origin xyz="1 0 0"/></joint></robot>"#
                );
                let chain =
                    Chain::from_urdf_str(&urdf, "b", "t", &ChainOptions::default()).unwrap();
                let k = Vector3::new(ax, 0.0, az).normalize();
                let v = Vector3::x();
                let mut ws = chain.workspace();
                for q in [0.0, 0.7, -2.9] {
                    chain.fk(&[q], &mut ws).unwrap();
                    let want =
                        v * q.cos() + k.cross(&v) * q.sin() + k * k.dot(&v) * (1.0 - q.cos());
                    let err = (ws.position - want).norm();
                    assert!(
                        err < 1e-15,
                        "axis ({ax:e}, 0, {az}), q = {q}: off by {err:e}"
                    );
                }
            }
        }
    }

    #[test]
    fn locked_joints_are_folded_into_constant_transforms() {
        let mut opts = ChainOptions {
            joints: Some(vec!["j1".into(), "j3".into()]),
            ..Default::default()
        };
        opts.locked.insert("j2".into(), 0.4);
        let sub = Chain::from_urdf_str(PLANAR, "base", "tip", &opts).unwrap();
        let full = Chain::from_urdf_str(PLANAR, "base", "tip", &ChainOptions::default()).unwrap();
        let (mut ws_s, mut ws_f) = (sub.workspace(), full.workspace());
        sub.fk_jacobian(&[0.2, -0.5], &mut ws_s).unwrap();
        full.fk_jacobian(&[0.2, 0.4, -0.5], &mut ws_f).unwrap();
        assert!((ws_s.position - ws_f.position).norm() < 1e-14);
        assert!((ws_s.jacobian.column(1) - ws_f.jacobian.column(2)).norm() < 1e-14);
    }

    #[test]
    fn errors_name_the_link_joint_and_value() {
        let e = Chain::from_urdf_str(PLANAR, "base", "tpi", &ChainOptions::default())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("unknown tip link 'tpi'") && e.contains("did you mean tip"),
            "{e}"
        );
        let e = Chain::from_urdf_str(PLANAR, "l2", "l1", &ChainOptions::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("no path"), "{e}");
        let e = Chain::from_urdf_str("<robot name='x'><link", "a", "b", &ChainOptions::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("malformed URDF"), "{e}");
        let chain = Chain::from_urdf_str(PLANAR, "base", "tip", &ChainOptions::default()).unwrap();
        let mut ws = chain.workspace();
        assert!(
            chain
                .fk(&[0.0, 0.0], &mut ws)
                .unwrap_err()
                .to_string()
                .contains("expected 3")
        );
        assert!(
            chain
                .fk(&[0.0, f64::NAN, 0.0], &mut ws)
                .unwrap_err()
                .to_string()
                .contains("'j2'")
        );
        let floating = PLANAR.replace(
            r#"name="j2" type="revolute""#,
            r#"name="j2" type="floating""#,
        );
        let e = Chain::from_urdf_str(&floating, "base", "tip", &ChainOptions::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("'j2'") && e.contains("floating"), "{e}");
        let opts = ChainOptions {
            joints: Some(vec!["nope".into()]),
            ..Default::default()
        };
        let e = Chain::from_urdf_str(PLANAR, "base", "tip", &opts)
            .unwrap_err()
            .to_string();
        assert!(e.contains("robot.joints") && e.contains("'nope'"), "{e}");
    }

    #[test]
    fn empty_texture_and_limit_without_velocity_are_accepted() {
        let with_texture = PLANAR.replace(
            r#"<link name="l1"/>"#,
            r#"<link name="l1"><visual><geometry><box size="1 1 1"/></geometry><material name="m"><texture/></material></visual></link>"#,
        );
        // Both constructs are rejected by urdf-rs itself (the reason for `prepare_text`).
        assert!(urdf_rs::read_from_string(&with_texture).is_err());
        assert!(urdf_rs::read_from_string(PLANAR).is_err());
        let chain =
            Chain::from_urdf_str(&with_texture, "base", "tip", &ChainOptions::default()).unwrap();
        assert_eq!(chain.dof(), 3);
        let s = prepare_text(
            r#"<limit lower="-1" upper="1"/><!-- <limit lower="0"/> -->"#,
            None,
        )
        .unwrap();
        assert_eq!(
            s,
            r#"<limit effort="0" velocity="0" lower="-1" upper="1"/><!-- <limit lower="0"/> -->"#
        );
    }

    #[test]
    fn jacobian_matches_central_differences_with_tilted_axes_and_prismatic_joint() {
        let urdf = r#"<robot name="spatial">
          <link name="b"/><link name="a"/><link name="c"/><link name="d"/><link name="e"/>
          <joint name="r1" type="revolute"><parent link="b"/><child link="a"/><origin xyz="0 0 0.2" rpy="0.1 0.2 0.3"/><axis xyz="0.1 0.3 0.9"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
          <joint name="p1" type="prismatic"><parent link="a"/><child link="c"/><origin xyz="0.3 0 0" rpy="0 -0.5 0"/><axis xyz="1 0 0.2"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
          <joint name="r2" type="revolute"><parent link="c"/><child link="d"/><origin xyz="0.2 0.1 0" rpy="1 0 0"/><axis xyz="0 0 -1"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
          <joint name="f" type="fixed"><parent link="d"/><child link="e"/><origin xyz="0.1 0.2 0.3" rpy="0.3 0.2 0.1"/></joint>
        </robot>"#;
        let chain = Chain::from_urdf_str(urdf, "b", "e", &ChainOptions::default()).unwrap();
        let q = [0.4, 0.1, -0.8];
        let mut ws = chain.workspace();
        chain.fk_jacobian(&q, &mut ws).unwrap();
        let j = ws.jacobian_full();
        let h = 1e-6;
        for i in 0..3 {
            let (mut qp, mut qm) = (q, q);
            qp[i] += h;
            qm[i] -= h;
            let mut w2 = chain.workspace();
            chain.fk(&qp, &mut w2).unwrap();
            let (pp, rp) = (w2.position, w2.rotation);
            chain.fk(&qm, &mut w2).unwrap();
            let (pm, rm) = (w2.position, w2.rotation);
            let dp = (pp - pm) / (2.0 * h);
            assert!((dp - j.fixed_view::<3, 1>(0, i)).norm() < 1e-8);
            // angular velocity from dR R'
            let w = (rp - rm) / (2.0 * h) * ws.rotation.transpose();
            let omega = Vector3::new(w[(2, 1)], w[(0, 2)], w[(1, 0)]);
            assert!((omega - j.fixed_view::<3, 1>(3, i)).norm() < 1e-8);
        }
    }
}
