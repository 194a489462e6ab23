//! The ROS 2 MCAP log of a plan ([`write_ros2_mcap`]): what `ros2 bag play`, rosbags, Foxglove and
//! Rerun all open.
//!
//! MCAP profile `ros2`, messages CDR-encoded (XCDR1 little-endian with the 4-byte encapsulation
//! header `00 01 00 00`), schemas as `ros2msg` text with their dependencies inlined as rosbag2
//! writes them ([`crate::ros2::msgs::schema_text`]), zstd-compressed chunks, summary and indexes. Every channel
//! carries rosbag2's `offered_qos_profiles`; `/robot_description` and `/tf_static` are
//! transient-local (latched), as robot_state_publisher offers them. Header stamps equal log times:
//! plan time plus the `start_ns` offset.
//!
//! | topic | type | content |
//! | --- | --- | --- |
//! | `/robot_description` | `std_msgs/msg/String` | the URDF text, once at t = 0 |
//! | `/tf_static` | `tf2_msgs/msg/TFMessage` | every fixed joint of the URDF tree, once at t = 0 |
//! | `/tf` | `tf2_msgs/msg/TFMessage` | every movable joint of the URDF tree per step: the chain's active joints at q*, the others at their locked value |
//! | `/joint_states` | `sensor_msgs/msg/JointState` | q* per step (active joints, chain order) |
//! | `/joint_states/ik` | `sensor_msgs/msg/JointState` | the plain IK plan (Theta = 0) per step |
//! | `/cartesian/achieved` | `geometry_msgs/msg/PoseStamped` | FK(q*) per step, in the base frame |
//! | `/cartesian/blended` | `geometry_msgs/msg/PoseWithCovarianceStamped` | blended mean and covariance per step |
//! | `/reference/cartesian/<task>` | `geometry_msgs/msg/PoseWithCovarianceStamped` | the task's Cartesian GMR per step |
//! | `/reference/joints/<task>` | `taskseq_msgs/msg/JointGaussian` | the task's joint GMR per step |
//! | `/activation` | `taskseq_msgs/msg/Activation` | the activations per step |
//! | `/optimizer/cost` | `taskseq_msgs/msg/OptimizerCost` | one per (repetition, update), 1 ms apart |
//! | `/joint_trajectory` | `trajectory_msgs/msg/JointTrajectory` | the whole optimized plan, once at t = 0 |
//!
//! Position tasks fill the position block of the 6 x 6 covariance (row-major, x y z then
//! rotations about x y z) with the 3 x 3 Cartesian covariance, log the identity orientation and
//! put [`UNCONSTRAINED_ROTATION_VARIANCE`] on the rotational diagonal: their orientation is free.
//! Pose plans log the mean orientation and the full 6 x 6 tangent covariance: its rotational
//! coordinates are the base-frame rotation vector at the mean (`R = Exp(w) R_mean`), which is
//! what `PoseWithCovariance` means by "rotation about the fixed X, Y, Z axes".
//! `/joint_trajectory` holds one point per grid step: positions q*, velocities by finite
//! differences (second-order central inside, first-order one-sided at both ends, as
//! `numpy.gradient`, over the grid times rounded to nanoseconds), `time_from_start = t_n - t_0`; its header stamp is 0, which a
//! joint_trajectory_controller reads as "start now".
//! With [`crate::log::TrajectoryRates::Spline`] (`taskseq plan --rate`) the velocities and
//! accelerations are instead those of the natural cubic spline through the plan's samples, the
//! path the controller-rate output follows (docs/METHOD.md 10.1).

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use nalgebra::{Matrix3, Matrix6, Rotation3, UnitQuaternion, Vector3};
use serde::Serialize;

use crate::error::Result;
use crate::log::{Sink, TrajectoryRates, mcap_err};
use crate::plan::PlanResult;
use crate::robot::Transform;
use crate::ros2::encode;
use crate::ros2::msgs::*;

/// Rotational variance (rad^2) logged for position tasks, whose orientation is unconstrained.
pub const UNCONSTRAINED_ROTATION_VARIANCE: f64 = 1e6;

/// rosbag2's QoS profile text: reliable, keep-last, volatile or transient-local (latched).
fn qos(latched: bool) -> String {
    let forever = "\n    sec: 2147483647\n    nsec: 4294967295";
    format!(
        "- history: 1\n  depth: {}\n  reliability: 1\n  durability: {}\n  deadline:{forever}\n  lifespan:{forever}\n  liveliness: 1\n  liveliness_lease_duration:{forever}\n  avoid_ros_namespace_conventions: false\n",
        if latched { 1 } else { 10 },
        if latched { 1 } else { 2 }
    )
}

fn quaternion(r: &Matrix3<f64>) -> Quaternion {
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r));
    Quaternion {
        x: q.i,
        y: q.j,
        z: q.k,
        w: q.w,
    }
}

fn xyz(v: &Vector3<f64>) -> Xyz {
    Xyz {
        x: v[0],
        y: v[1],
        z: v[2],
    }
}

fn header(ns: u64, frame: &str) -> Header {
    Header {
        stamp: Time::from_nanos(ns),
        frame_id: frame.to_owned(),
    }
}

/// A position Gaussian as a `PoseWithCovariance`: identity orientation, unconstrained rotations.
fn pose_with_covariance(mean: &Vector3<f64>, cov: &Matrix3<f64>) -> PoseWithCovariance {
    let mut c = [0.0; 36];
    for i in 0..3 {
        for j in 0..3 {
            c[6 * i + j] = cov[(i, j)];
        }
        c[6 * (i + 3) + i + 3] = UNCONSTRAINED_ROTATION_VARIANCE;
    }
    PoseWithCovariance {
        pose: Pose {
            position: xyz(mean),
            orientation: Quaternion {
                x: 0.0,
                y: 0.0,
                z: 0.0,
                w: 1.0,
            },
        },
        covariance: Covariance6(c),
    }
}

/// A pose Gaussian as a `PoseWithCovariance`: mean orientation and the full 6 x 6 covariance.
fn pose_gaussian(
    mean: &Vector3<f64>,
    orientation: &UnitQuaternion<f64>,
    cov: &Matrix6<f64>,
) -> PoseWithCovariance {
    let mut c = [0.0; 36];
    for i in 0..6 {
        for j in 0..6 {
            c[6 * i + j] = cov[(i, j)];
        }
    }
    PoseWithCovariance {
        pose: Pose {
            position: xyz(mean),
            orientation: Quaternion {
                x: orientation.i,
                y: orientation.j,
                z: orientation.k,
                w: orientation.w,
            },
        },
        covariance: Covariance6(c),
    }
}

struct Log<W: Write + Seek> {
    sink: Sink<W>,
    schema_ids: BTreeMap<&'static str, u16>,
}

impl<W: Write + Seek> Log<W> {
    fn open(w: W) -> Result<Log<W>> {
        Ok(Log {
            sink: Sink::open(w, "ros2")?,
            schema_ids: BTreeMap::new(),
        })
    }

    fn channel(&mut self, topic: &str, def: &'static Definition, latched: bool) -> Result<u16> {
        let sid = match self.schema_ids.get(def.name) {
            Some(&id) => id,
            None => {
                let text = schema_text(def);
                let id = self
                    .sink
                    .w
                    .add_schema(def.name, "ros2msg", text.as_bytes())
                    .map_err(mcap_err)?;
                self.schema_ids.insert(def.name, id);
                id
            }
        };
        let meta = BTreeMap::from([("offered_qos_profiles".to_owned(), qos(latched))]);
        self.sink
            .w
            .add_channel(sid, topic, "cdr", &meta)
            .map_err(mcap_err)
    }

    fn write<T: Serialize>(&mut self, channel: u16, log_time: u64, msg: &T) -> Result<()> {
        self.sink.write(channel, log_time, &encode(msg)?)
    }
}

/// The channel ids of a ROS 2 plan log.
struct Channels {
    tf: u16,
    js: u16,
    js_ik: u16,
    achieved: u16,
    blend: u16,
    ref_x: Vec<u16>,
    ref_q: Vec<u16>,
    activation: u16,
}

/// Writes the ROS 2 MCAP log of `plan` to `w`, every time shifted by `start_ns` nanoseconds.
pub fn write_ros2_mcap<W: Write + Seek>(plan: &PlanResult, w: W, start_ns: u64) -> Result<W> {
    write_ros2_mcap_with(plan, w, start_ns, TrajectoryRates::Differences)
}

/// [`write_ros2_mcap`] with the `/joint_trajectory` velocities and accelerations of `rates`.
pub fn write_ros2_mcap_with<W: Write + Seek>(
    plan: &PlanResult,
    w: W,
    start_ns: u64,
    rates: TrajectoryRates,
) -> Result<W> {
    let mut log = Log::open(w)?;
    let ch = open_channels(&mut log, plan, start_ns, rates)?;
    let movable: Vec<usize> = (0..plan.chain.tree().len())
        .filter(|&i| plan.chain.tree()[i].kind.is_some())
        .collect();
    let mut kin = plan.chain.workspace();
    for (n, t) in plan.reference.t.iter().enumerate() {
        let ns = (t * 1e9).round() as u64 + start_ns;
        write_step(&mut log, &ch, plan, n, ns, &movable, &mut kin)?;
    }
    let c_cost = log.channel("/optimizer/cost", &OPTIMIZER_COST, false)?;
    let mut k: u64 = 0;
    for (rep, hist) in plan.optimizer.cost_history.iter().enumerate() {
        for (update, cost) in hist.iter().enumerate() {
            let ns = k * 1_000_000 + start_ns;
            let msg = OptimizerCost {
                header: header(ns, ""),
                repetition: rep as u32,
                update: update as u32,
                cost: *cost,
            };
            log.write(c_cost, ns, &msg)?;
            k += 1;
        }
    }
    log.sink.finish(plan)
}

/// Opens the per-step channels and writes the t = 0 messages: `/robot_description`, `/tf_static`
/// and `/joint_trajectory`.
fn open_channels<W: Write + Seek>(
    log: &mut Log<W>,
    plan: &PlanResult,
    ns: u64,
    rates: TrajectoryRates,
) -> Result<Channels> {
    write_robot(log, plan, ns)?;
    let c = log.channel("/joint_trajectory", &JOINT_TRAJECTORY, false)?;
    let mut trajectory = joint_trajectory(plan);
    if rates == TrajectoryRates::Spline {
        let (v, a) = crate::motion::path_rates(&plan.reference.t, &plan.optimized.q, plan.dof())?;
        let d = plan.dof();
        for (n, p) in trajectory.points.iter_mut().enumerate() {
            p.velocities = v[n * d..(n + 1) * d].to_vec();
            p.accelerations = a[n * d..(n + 1) * d].to_vec();
        }
    }
    log.write(c, ns, &trajectory)?;
    let mut topic = |name: &str, def: &'static Definition| log.channel(name, def, false);
    let tf = topic("/tf", &TF_MESSAGE)?;
    let js = topic("/joint_states", &JOINT_STATE)?;
    let js_ik = topic("/joint_states/ik", &JOINT_STATE)?;
    let achieved = topic("/cartesian/achieved", &POSE_STAMPED)?;
    let blend = topic("/cartesian/blended", &POSE_WITH_COVARIANCE_STAMPED)?;
    let mut ref_x = Vec::new();
    let mut ref_q = Vec::new();
    for t in &plan.reference.tasks {
        ref_x.push(topic(
            &format!("/reference/cartesian/{}", t.name),
            &POSE_WITH_COVARIANCE_STAMPED,
        )?);
        ref_q.push(topic(
            &format!("/reference/joints/{}", t.name),
            &JOINT_GAUSSIAN,
        )?);
    }
    let activation = topic("/activation", &ACTIVATION)?;
    Ok(Channels {
        tf,
        js,
        js_ik,
        achieved,
        blend,
        ref_x,
        ref_q,
        activation,
    })
}

/// The latched robot: `/robot_description` (the URDF) and `/tf_static` (its fixed joints).
fn write_robot<W: Write + Seek>(log: &mut Log<W>, plan: &PlanResult, ns: u64) -> Result<()> {
    let c = log.channel("/robot_description", &STRING, true)?;
    let urdf = StringMsg {
        data: plan.urdf_text.clone(),
    };
    log.write(c, ns, &urdf)?;
    let c = log.channel("/tf_static", &TF_MESSAGE, true)?;
    let tree = plan.chain.tree();
    let at_zero = plan.chain.tree_transforms(&vec![0.0; plan.chain.dof()]);
    let fixed = TfMessage {
        transforms: (0..tree.len())
            .filter(|&i| tree[i].kind.is_none())
            .map(|i| transform_stamped(ns, &tree[i].parent, &tree[i].child, &at_zero[i]))
            .collect(),
    };
    log.write(c, ns, &fixed)
}

/// Writes what ran on the robot as a ROS 2 MCAP that Rerun, Foxglove and rosbags open:
/// `/robot_description` and `/tf_static` as in the plan's log, then per sample of `t` (seconds,
/// increasing) `/tf` (the tree at the executed joints), `/joint_states` (the executed positions
/// `q`, `t.len()` rows of the plan's joints in chain order) and `/cartesian/achieved` (their
/// FK), every time shifted by `start_ns`. The plan's metadata record closes it.
///
/// # Errors
///
/// Sizes that do not match, times not finite and increasing, positions not finite.
pub fn write_executed_mcap<W: Write + Seek>(
    plan: &PlanResult,
    t: &[f64],
    q: &[f64],
    start_ns: u64,
    w: W,
) -> Result<W> {
    check_executed(plan, t, q)?;
    let d = plan.dof();
    let mut log = Log::open(w)?;
    write_robot(&mut log, plan, start_ns)?;
    let tf = log.channel("/tf", &TF_MESSAGE, false)?;
    let js = log.channel("/joint_states", &JOINT_STATE, false)?;
    let achieved = log.channel("/cartesian/achieved", &POSE_STAMPED, false)?;
    let chain = &plan.chain;
    let tree = chain.tree();
    let movable: Vec<usize> = (0..tree.len())
        .filter(|&i| tree[i].kind.is_some())
        .collect();
    let mut kin = chain.workspace();
    for (k, time) in t.iter().enumerate() {
        let ns = (time * 1e9).round() as u64 + start_ns;
        let row = &q[k * d..(k + 1) * d];
        let trs = chain.tree_transforms(row);
        let msg = TfMessage {
            transforms: movable
                .iter()
                .map(|&i| transform_stamped(ns, &tree[i].parent, &tree[i].child, &trs[i]))
                .collect(),
        };
        log.write(tf, ns, &msg)?;
        let state = JointState {
            header: header(ns, ""),
            name: chain.joint_names().to_vec(),
            position: row.to_vec(),
            velocity: Vec::new(),
            effort: Vec::new(),
        };
        log.write(js, ns, &state)?;
        chain.fk_unchecked(row, &mut kin);
        let pose = PoseStamped {
            header: header(ns, chain.base()),
            pose: Pose {
                position: xyz(&kin.position),
                orientation: quaternion(&kin.rotation),
            },
        };
        log.write(achieved, ns, &pose)?;
    }
    log.sink.finish(plan)
}

/// The executed arrays' sizes and values (see [`write_executed_mcap`]).
fn check_executed(plan: &PlanResult, t: &[f64], q: &[f64]) -> Result<()> {
    let d = plan.dof();
    if t.is_empty() || q.len() != t.len() * d {
        return Err(crate::Error::invalid(
            "q",
            format!(
                "expected {} x {d} positions for {} times, got {} values",
                t.len(),
                t.len(),
                q.len()
            ),
        ));
    }
    if let Some(k) =
        (0..t.len()).find(|&k| !t[k].is_finite() || t[k] < 0.0 || (k > 0 && t[k] <= t[k - 1]))
    {
        return Err(crate::Error::invalid(
            "t",
            format!(
                "times must be finite, >= 0 and increasing; t[{k}] = {}",
                t[k]
            ),
        ));
    }
    if let Some(i) = q.iter().position(|v| !v.is_finite()) {
        return Err(crate::Error::invalid(
            "q",
            format!(
                "row {}, joint '{}' is {}",
                i / d,
                plan.chain.joint_names()[i % d],
                q[i]
            ),
        ));
    }
    Ok(())
}

fn transform_stamped(ns: u64, parent: &str, child: &str, tr: &Transform) -> TransformStamped {
    TransformStamped {
        header: header(ns, parent),
        child_frame_id: child.to_owned(),
        transform: TransformMsg {
            translation: xyz(&tr.p),
            rotation: quaternion(&tr.r),
        },
    }
}

/// Everything logged at grid point `n` (log time `ns`).
fn write_step<W: Write + Seek>(
    log: &mut Log<W>,
    ch: &Channels,
    plan: &PlanResult,
    n: usize,
    ns: u64,
    movable: &[usize],
    kin: &mut crate::robot::Workspace,
) -> Result<()> {
    let chain = &plan.chain;
    let (d, base) = (chain.dof(), chain.base());
    let q = plan.q_row(n);
    let tree = chain.tree();
    let trs = chain.tree_transforms(q);
    let tf = TfMessage {
        transforms: movable
            .iter()
            .map(|&i| transform_stamped(ns, &tree[i].parent, &tree[i].child, &trs[i]))
            .collect(),
    };
    log.write(ch.tf, ns, &tf)?;
    let names = chain.joint_names().to_vec();
    let state = |row: &[f64]| JointState {
        header: header(ns, ""),
        name: names.clone(),
        position: row.to_vec(),
        velocity: Vec::new(),
        effort: Vec::new(),
    };
    log.write(ch.js, ns, &state(q))?;
    log.write(ch.js_ik, ns, &state(&plan.plain_ik.q[n * d..(n + 1) * d]))?;
    chain.fk_unchecked(q, kin);
    let achieved = PoseStamped {
        header: header(ns, base),
        pose: Pose {
            position: xyz(&kin.position),
            orientation: quaternion(&kin.rotation),
        },
    };
    log.write(ch.achieved, ns, &achieved)?;
    write_references(log, ch, plan, n, ns)
}

/// Step n's references: the blend, each task's Cartesian (or pose) and joint Gaussians, and
/// the activations.
fn write_references<W: Write + Seek>(
    log: &mut Log<W>,
    ch: &Channels,
    plan: &PlanResult,
    n: usize,
    ns: u64,
) -> Result<()> {
    let (d, base) = (plan.chain.dof(), plan.chain.base());
    let names = plan.chain.joint_names().to_vec();
    let gaussian = |m: &Vector3<f64>,
                    c: &Matrix3<f64>,
                    pose: Option<(&UnitQuaternion<f64>, &Matrix6<f64>)>| {
        PoseWithCovarianceStamped {
            header: header(ns, base),
            pose: match pose {
                None => pose_with_covariance(m, c),
                Some((q, c6)) => pose_gaussian(m, q, c6),
            },
        }
    };
    let blended = plan.blended_pose(n);
    log.write(
        ch.blend,
        ns,
        &gaussian(&plan.reference.x[n], &plan.reference.x_cov[n], blended),
    )?;
    for (k, task) in plan.reference.tasks.iter().enumerate() {
        let pose = task.pose_at(n);
        log.write(
            ch.ref_x[k],
            ns,
            &gaussian(&task.x_mean[n], &task.x_cov[n], pose),
        )?;
        let qc = &task.q_cov[n];
        let joints = JointGaussian {
            header: header(ns, ""),
            name: names.clone(),
            mean: task.q_mean[n].as_slice().to_vec(),
            covariance: (0..d)
                .flat_map(|i| (0..d).map(move |j| qc[(i, j)]))
                .collect(),
        };
        log.write(ch.ref_q[k], ns, &joints)?;
    }
    let activation = Activation {
        header: header(ns, ""),
        tasks: plan
            .reference
            .tasks
            .iter()
            .map(|t| t.name.clone())
            .collect(),
        values: (0..plan.reference.tasks.len())
            .map(|k| plan.reference.activations[(n, k)])
            .collect(),
    };
    log.write(ch.activation, ns, &activation)
}

/// The optimized plan as a `trajectory_msgs/msg/JointTrajectory` (see the module docs).
pub fn joint_trajectory(plan: &PlanResult) -> JointTrajectory {
    let ns: Vec<u64> = plan
        .reference
        .t
        .iter()
        .map(|t| (t * 1e9).round() as u64)
        .collect();
    joint_trajectory_from(
        plan.chain.joint_names(),
        plan.chain.base(),
        &ns,
        &plan.optimized.q,
    )
}

/// A `JointTrajectory` from a sampled path: joint `names`, the header's `frame`, the sample times
/// in nanoseconds `ns` (non-decreasing) and the positions `q` (one row of `names.len()` values per
/// sample). Velocities by finite differences as `numpy.gradient` (central inside, one-sided at
/// the ends; 0 for a single sample), `time_from_start = ns[n] - ns[0]`.
///
/// # Panics
///
/// When `q.len() != ns.len() * names.len()`.
pub fn joint_trajectory_from(
    names: &[String],
    frame: &str,
    ns: &[u64],
    q: &[f64],
) -> JointTrajectory {
    let d = names.len();
    assert_eq!(
        q.len(),
        ns.len() * d,
        "q must hold one row of names.len() values per time"
    );
    let n_steps = ns.len();
    let row = |n: usize| &q[n * d..(n + 1) * d];
    let points = (0..n_steps)
        .map(|n| {
            let (a, b) = (n.saturating_sub(1), (n + 1).min(n_steps - 1));
            let dt = (ns[b] - ns[a]) as f64 * 1e-9;
            let velocities = (0..d)
                .map(|i| {
                    if dt > 0.0 {
                        (row(b)[i] - row(a)[i]) / dt
                    } else {
                        0.0
                    }
                })
                .collect();
            JointTrajectoryPoint {
                positions: row(n).to_vec(),
                velocities,
                accelerations: Vec::new(),
                effort: Vec::new(),
                time_from_start: Time::from_nanos(ns[n] - ns[0]),
            }
        })
        .collect();
    JointTrajectory {
        header: header(0, frame),
        joint_names: names.to_vec(),
        points,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ros2::decode;

    #[test]
    fn cdr_has_the_xcdr1_little_endian_header_and_aligns_after_it() {
        let msg = JointState {
            header: header(1_500_000_000, "a"),
            name: vec!["j".into()],
            position: vec![0.25],
            velocity: vec![],
            effort: vec![],
        };
        let bytes = encode(&msg).unwrap();
        // header: sec 1, nanosec 5e8, frame "a" (len 2 incl. NUL, then pad to 4)
        let mut expected = vec![0u8, 1, 0, 0];
        expected.extend(1i32.to_le_bytes());
        expected.extend(500_000_000u32.to_le_bytes());
        expected.extend(2u32.to_le_bytes());
        expected.extend(b"a\0\0\0");
        expected.extend(1u32.to_le_bytes());
        expected.extend(2u32.to_le_bytes());
        expected.extend(b"j\0\0\0");
        expected.extend(1u32.to_le_bytes());
        // The float64 lands at body offset 32, 8-aligned relative to the body, not the file.
        expected.extend(0.25f64.to_le_bytes());
        expected.extend(0u32.to_le_bytes());
        expected.extend(0u32.to_le_bytes());
        assert_eq!(bytes, expected);
        assert_eq!(decode::<JointState>(&bytes).unwrap(), msg);
    }

    #[test]
    fn schemas_inline_each_dependency_once_depth_first() {
        let text = schema_text(&TF_MESSAGE);
        let heads: Vec<&str> = text.lines().filter(|l| l.starts_with("MSG: ")).collect();
        assert_eq!(
            heads,
            [
                "MSG: geometry_msgs/TransformStamped",
                "MSG: std_msgs/Header",
                "MSG: builtin_interfaces/Time",
                "MSG: geometry_msgs/Transform",
                "MSG: geometry_msgs/Vector3",
                "MSG: geometry_msgs/Quaternion",
            ]
        );
        assert!(text.starts_with("geometry_msgs/TransformStamped[] transforms\n"));
        assert_eq!(text.matches(&"=".repeat(80)).count(), 6);
        // The custom messages' comments stay in the .msg files, out of the schema.
        assert!(!ACTIVATION.fields.contains('#') && ACTIVATION.fields.contains("float64[] values"));
    }
}
