//! The ROS 2 messages of a plan log as Rust types, CDR-encoded by serde, and their `ros2msg`
//! definitions.
//!
//! Each type mirrors its ROS 2 message field for field, in order, so that serde's data model
//! maps it onto CDR (XCDR1) exactly: `string` is a length (with the terminating NUL) and the
//! bytes, `T[]` is a `u32` count and the elements, `float64[36]` is 36 values with no count.
//! [`Definition`]s carry each message's own fields; [`schema_text`] inlines the dependencies as
//! rosbag2 does (`====` separator, `MSG: pkg/Type` header), so readers need nothing but the file.

use serde::{Deserialize, Serialize};

/// A message definition: its full name (`pkg/msg/Type`), its own fields (ros2msg text), and the
/// messages its fields use.
#[derive(Debug, Clone, Copy)]
pub struct Definition {
    /// `pkg/msg/Type`.
    pub name: &'static str,
    /// The fields, one per line, types fully qualified (`pkg/Type`).
    pub fields: &'static str,
    /// The definitions of the field types that are messages.
    pub deps: &'static [&'static Definition],
}

/// The schema text of `def` as rosbag2 stores it in MCAP: the message's own fields, then each
/// dependency (depth first, each once) after a line of 80 `=` and a `MSG: pkg/Type` line.
pub fn schema_text(def: &Definition) -> String {
    fn collect<'a>(def: &'a Definition, seen: &mut Vec<&'a str>, out: &mut Vec<&'a Definition>) {
        for dep in def.deps {
            if !seen.contains(&dep.name) {
                seen.push(dep.name);
                out.push(dep);
                collect(dep, seen, out);
            }
        }
    }
    let (mut seen, mut deps) = (vec![def.name], Vec::new());
    collect(def, &mut seen, &mut deps);
    let mut text = def.fields.trim_end().to_owned();
    text.push('\n');
    for dep in deps {
        text.push_str(&"=".repeat(80));
        text.push_str("\nMSG: ");
        text.push_str(&dep.name.replace("/msg/", "/"));
        text.push('\n');
        text.push_str(dep.fields.trim_end());
        text.push('\n');
    }
    text
}

/// `builtin_interfaces/msg/Time`.
pub static TIME: Definition = Definition {
    name: "builtin_interfaces/msg/Time",
    fields: "int32 sec\nuint32 nanosec",
    deps: &[],
};
/// `builtin_interfaces/msg/Duration`.
pub static DURATION: Definition = Definition {
    name: "builtin_interfaces/msg/Duration",
    fields: "int32 sec\nuint32 nanosec",
    deps: &[],
};
/// `std_msgs/msg/Header`.
pub static HEADER: Definition = Definition {
    name: "std_msgs/msg/Header",
    fields: "builtin_interfaces/Time stamp\nstring frame_id",
    deps: &[&TIME],
};
/// `std_msgs/msg/String`.
pub static STRING: Definition = Definition {
    name: "std_msgs/msg/String",
    fields: "string data",
    deps: &[],
};
/// `geometry_msgs/msg/Vector3`.
pub static VECTOR3: Definition = Definition {
    name: "geometry_msgs/msg/Vector3",
    fields: "float64 x\nfloat64 y\nfloat64 z",
    deps: &[],
};
/// `geometry_msgs/msg/Point`.
pub static POINT: Definition = Definition {
    name: "geometry_msgs/msg/Point",
    fields: "float64 x\nfloat64 y\nfloat64 z",
    deps: &[],
};
/// `geometry_msgs/msg/Quaternion`.
pub static QUATERNION: Definition = Definition {
    name: "geometry_msgs/msg/Quaternion",
    fields: "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1",
    deps: &[],
};
/// `geometry_msgs/msg/Pose`.
pub static POSE: Definition = Definition {
    name: "geometry_msgs/msg/Pose",
    fields: "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation",
    deps: &[&POINT, &QUATERNION],
};
/// `geometry_msgs/msg/PoseStamped`.
pub static POSE_STAMPED: Definition = Definition {
    name: "geometry_msgs/msg/PoseStamped",
    fields: "std_msgs/Header header\ngeometry_msgs/Pose pose",
    deps: &[&HEADER, &POSE],
};
/// `geometry_msgs/msg/PoseWithCovariance`.
pub static POSE_WITH_COVARIANCE: Definition = Definition {
    name: "geometry_msgs/msg/PoseWithCovariance",
    fields: "geometry_msgs/Pose pose\nfloat64[36] covariance",
    deps: &[&POSE],
};
/// `geometry_msgs/msg/PoseWithCovarianceStamped`.
pub static POSE_WITH_COVARIANCE_STAMPED: Definition = Definition {
    name: "geometry_msgs/msg/PoseWithCovarianceStamped",
    fields: "std_msgs/Header header\ngeometry_msgs/PoseWithCovariance pose",
    deps: &[&HEADER, &POSE_WITH_COVARIANCE],
};
/// `geometry_msgs/msg/Transform`.
pub static TRANSFORM: Definition = Definition {
    name: "geometry_msgs/msg/Transform",
    fields: "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation",
    deps: &[&VECTOR3, &QUATERNION],
};
/// `geometry_msgs/msg/TransformStamped`.
pub static TRANSFORM_STAMPED: Definition = Definition {
    name: "geometry_msgs/msg/TransformStamped",
    fields: "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform",
    deps: &[&HEADER, &TRANSFORM],
};
/// `tf2_msgs/msg/TFMessage`.
pub static TF_MESSAGE: Definition = Definition {
    name: "tf2_msgs/msg/TFMessage",
    fields: "geometry_msgs/TransformStamped[] transforms",
    deps: &[&TRANSFORM_STAMPED],
};
/// `sensor_msgs/msg/JointState`.
pub static JOINT_STATE: Definition = Definition {
    name: "sensor_msgs/msg/JointState",
    fields: "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort",
    deps: &[&HEADER],
};
/// `trajectory_msgs/msg/JointTrajectoryPoint`.
pub static JOINT_TRAJECTORY_POINT: Definition = Definition {
    name: "trajectory_msgs/msg/JointTrajectoryPoint",
    fields: "float64[] positions\nfloat64[] velocities\nfloat64[] accelerations\nfloat64[] effort\nbuiltin_interfaces/Duration time_from_start",
    deps: &[&DURATION],
};
/// `trajectory_msgs/msg/JointTrajectory`.
pub static JOINT_TRAJECTORY: Definition = Definition {
    name: "trajectory_msgs/msg/JointTrajectory",
    fields: "std_msgs/Header header\nstring[] joint_names\ntrajectory_msgs/JointTrajectoryPoint[] points",
    deps: &[&HEADER, &JOINT_TRAJECTORY_POINT],
};
/// `taskseq_msgs/msg/Activation` (ros/taskseq_msgs/msg/Activation.msg).
pub static ACTIVATION: Definition = Definition {
    name: "taskseq_msgs/msg/Activation",
    fields: strip(include_str!(
        "../../../../ros/taskseq_msgs/msg/Activation.msg"
    )),
    deps: &[&HEADER],
};
/// `taskseq_msgs/msg/OptimizerCost` (ros/taskseq_msgs/msg/OptimizerCost.msg).
pub static OPTIMIZER_COST: Definition = Definition {
    name: "taskseq_msgs/msg/OptimizerCost",
    fields: strip(include_str!(
        "../../../../ros/taskseq_msgs/msg/OptimizerCost.msg"
    )),
    deps: &[&HEADER],
};
/// `taskseq_msgs/msg/JointGaussian` (ros/taskseq_msgs/msg/JointGaussian.msg).
pub static JOINT_GAUSSIAN: Definition = Definition {
    name: "taskseq_msgs/msg/JointGaussian",
    fields: strip(include_str!(
        "../../../../ros/taskseq_msgs/msg/JointGaussian.msg"
    )),
    deps: &[&HEADER],
};

/// The `.msg` files start with comment lines (`#`), which the schema keeps out: the definition is
/// everything after the first blank line.
const fn strip(text: &'static str) -> &'static str {
    let b = text.as_bytes();
    let mut i = 0;
    while i + 1 < b.len() {
        if b[i] == b'\n' && b[i + 1] == b'\n' {
            let (_, rest) = text.split_at(i + 2);
            return rest;
        }
        i += 1;
    }
    text
}

/// `builtin_interfaces/msg/Time` (also Duration).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds, `< 1e9`.
    pub nanosec: u32,
}

impl Time {
    /// The time of `ns` nanoseconds (seconds saturate at `i32::MAX`).
    pub fn from_nanos(ns: u64) -> Time {
        Time {
            sec: i32::try_from(ns / 1_000_000_000).unwrap_or(i32::MAX),
            nanosec: (ns % 1_000_000_000) as u32,
        }
    }
    /// Nanoseconds (negative seconds count as 0).
    pub fn nanos(&self) -> u64 {
        self.sec.max(0) as u64 * 1_000_000_000 + u64::from(self.nanosec)
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// Stamp.
    pub stamp: Time,
    /// Frame.
    pub frame_id: String,
}

/// `std_msgs/msg/String`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StringMsg {
    /// The text.
    pub data: String,
}

/// `geometry_msgs/msg/Vector3` and `geometry_msgs/msg/Point`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Xyz {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// `geometry_msgs/msg/Quaternion`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

/// `geometry_msgs/msg/Pose`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Position.
    pub position: Xyz,
    /// Orientation.
    pub orientation: Quaternion,
}

/// `geometry_msgs/msg/PoseStamped`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PoseStamped {
    /// Header.
    pub header: Header,
    /// Pose.
    pub pose: Pose,
}

/// A fixed-size `float64[36]` (serde's arrays stop at 32).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Covariance6(pub [f64; 36]);

impl Serialize for Covariance6 {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeTuple;
        let mut t = s.serialize_tuple(36)?;
        for v in &self.0 {
            t.serialize_element(v)?;
        }
        t.end()
    }
}

impl<'de> Deserialize<'de> for Covariance6 {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = Covariance6;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("36 float64 values")
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(
                self,
                mut a: A,
            ) -> Result<Covariance6, A::Error> {
                let mut out = [0.0; 36];
                for (i, slot) in out.iter_mut().enumerate() {
                    *slot = a
                        .next_element()?
                        .ok_or_else(|| serde::de::Error::invalid_length(i, &self))?;
                }
                Ok(Covariance6(out))
            }
        }
        d.deserialize_tuple(36, V)
    }
}

/// `geometry_msgs/msg/PoseWithCovariance`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseWithCovariance {
    /// Pose.
    pub pose: Pose,
    /// Row-major 6 x 6 covariance of (x, y, z, rotation about x, y, z).
    pub covariance: Covariance6,
}

/// `geometry_msgs/msg/PoseWithCovarianceStamped`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PoseWithCovarianceStamped {
    /// Header.
    pub header: Header,
    /// Pose and covariance.
    pub pose: PoseWithCovariance,
}

/// `geometry_msgs/msg/Transform`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TransformMsg {
    /// Translation.
    pub translation: Xyz,
    /// Rotation.
    pub rotation: Quaternion,
}

/// `geometry_msgs/msg/TransformStamped`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TransformStamped {
    /// Header; `frame_id` is the parent frame.
    pub header: Header,
    /// Child frame.
    pub child_frame_id: String,
    /// Parent -> child.
    pub transform: TransformMsg,
}

/// `tf2_msgs/msg/TFMessage`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TfMessage {
    /// Transforms.
    pub transforms: Vec<TransformStamped>,
}

/// `sensor_msgs/msg/JointState`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JointState {
    /// Header.
    pub header: Header,
    /// Joint names.
    pub name: Vec<String>,
    /// Positions (rad or m).
    pub position: Vec<f64>,
    /// Velocities (empty).
    pub velocity: Vec<f64>,
    /// Efforts (empty).
    pub effort: Vec<f64>,
}

/// `trajectory_msgs/msg/JointTrajectoryPoint`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JointTrajectoryPoint {
    /// Positions.
    pub positions: Vec<f64>,
    /// Velocities.
    pub velocities: Vec<f64>,
    /// Accelerations (empty).
    pub accelerations: Vec<f64>,
    /// Efforts (empty).
    pub effort: Vec<f64>,
    /// Time from the trajectory's start.
    pub time_from_start: Time,
}

/// `trajectory_msgs/msg/JointTrajectory`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JointTrajectory {
    /// Header (stamp 0 = start on receipt).
    pub header: Header,
    /// Joint names.
    pub joint_names: Vec<String>,
    /// Points.
    pub points: Vec<JointTrajectoryPoint>,
}

/// `taskseq_msgs/msg/Activation`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Activation {
    /// Header.
    pub header: Header,
    /// Task names.
    pub tasks: Vec<String>,
    /// Activations, same order (sum 1).
    pub values: Vec<f64>,
}

/// `taskseq_msgs/msg/OptimizerCost`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OptimizerCost {
    /// Header.
    pub header: Header,
    /// Repetition (start).
    pub repetition: u32,
    /// Update (iteration) within the repetition.
    pub update: u32,
    /// Cost.
    pub cost: f64,
}

/// `taskseq_msgs/msg/JointGaussian`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JointGaussian {
    /// Header.
    pub header: Header,
    /// Joint names.
    pub name: Vec<String>,
    /// Mean.
    pub mean: Vec<f64>,
    /// Row-major covariance (d x d).
    pub covariance: Vec<f64>,
}
