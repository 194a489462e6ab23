"""The ROS 2 plan log (`--log-format ros2`, the default) read back by the ROS 2 ecosystem's own
readers: rosbags (the pure-Python rosbag2 library), mcap-ros2-support's decoder and Rerun's
`rerun mcap convert`; values checked against trajectory.csv and the PlanResult arrays."""

import json
import pathlib
import shutil
import subprocess

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader

import taskseq
from conftest import ROOT, taskseq_bin, write_two_task_problem

TYPES = {
    "/robot_description": "std_msgs/msg/String",
    "/tf_static": "tf2_msgs/msg/TFMessage",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/joint_states": "sensor_msgs/msg/JointState",
    "/joint_states/ik": "sensor_msgs/msg/JointState",
    "/cartesian/achieved": "geometry_msgs/msg/PoseStamped",
    "/cartesian/blended": "geometry_msgs/msg/PoseWithCovarianceStamped",
    "/reference/cartesian/reach": "geometry_msgs/msg/PoseWithCovarianceStamped",
    "/reference/cartesian/wipe": "geometry_msgs/msg/PoseWithCovarianceStamped",
    "/reference/joints/reach": "taskseq_msgs/msg/JointGaussian",
    "/reference/joints/wipe": "taskseq_msgs/msg/JointGaussian",
    "/activation": "taskseq_msgs/msg/Activation",
    "/optimizer/cost": "taskseq_msgs/msg/OptimizerCost",
    "/joint_trajectory": "trajectory_msgs/msg/JointTrajectory",
}


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    folder = tmp_path_factory.mktemp("ros2")
    schedule = write_two_task_problem(folder)
    r = taskseq.plan(schedule, threads=1, seed=3)
    r.write_mcap(folder / "plan.mcap")
    r.write_csv(folder / "trajectory.csv")
    return folder, r


def read_all(path):
    """{topic: [(log_time, message)]} deserialized by rosbags from the definitions in the file."""
    out = {}
    with AnyReader([pathlib.Path(path)]) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == TYPES
        for conn, log_time, raw in reader.messages():
            out.setdefault(conn.topic, []).append((log_time, reader.deserialize(raw, conn.msgtype)))
    return out


def stamp_ns(header):
    return header.stamp.sec * 10**9 + header.stamp.nanosec


def test_rosbags_deserializes_every_message_and_the_values_are_the_plan(planned):
    folder, r = planned
    msgs = read_all(folder / "plan.mcap")
    n = len(r.t)
    csv = np.loadtxt(folder / "trajectory.csv", delimiter=",", skiprows=1)
    d = len(r.joint_names)
    for topic in TYPES:
        expected = {"/robot_description": 1, "/tf_static": 1, "/joint_trajectory": 1,
                    "/optimizer/cost": sum(len(h) for h in r.summary()["cost_history"])}.get(topic, n)
        assert len(msgs[topic]) == expected, topic
    urdf = (folder / "arm5.urdf").read_text()
    assert msgs["/robot_description"][0][1].data == urdf
    ns = np.round(np.asarray(r.t) * 1e9).astype(np.int64)
    for topic in ["/joint_states", "/cartesian/achieved", "/cartesian/blended", "/activation"]:
        times = np.array([t for t, _ in msgs[topic]])
        np.testing.assert_array_equal(times, ns)
        np.testing.assert_array_equal([stamp_ns(m.header) for _, m in msgs[topic]], ns)
    js = msgs["/joint_states"]
    assert list(js[0][1].name) == r.joint_names
    np.testing.assert_allclose(np.array([m.position for _, m in js]), csv[:, 1:1 + d], rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.array([m.position for _, m in msgs["/joint_states/ik"]]), r.q_ik, rtol=0, atol=1e-12)
    pos = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z] for _, m in msgs["/cartesian/achieved"]])
    np.testing.assert_allclose(pos, csv[:, 1 + d:4 + d], rtol=0, atol=1e-12)
    assert msgs["/cartesian/achieved"][0][1].header.frame_id == "base"
    blend = [m.pose for _, m in msgs["/cartesian/blended"]]
    np.testing.assert_allclose([[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in blend], csv[:, 4 + d:7 + d], rtol=0, atol=1e-12)
    cov = np.array([np.asarray(p.covariance).reshape(6, 6) for p in blend])
    np.testing.assert_allclose(cov[:, :3, :3], r.x_ref_cov, rtol=0, atol=1e-15)
    assert np.all(cov[:, :3, 3:] == 0) and np.all(cov[:, 3:, 3:] == 1e6 * np.eye(3))
    refs = r.task_references()
    for task in ["reach", "wipe"]:
        x = [m.pose for _, m in msgs[f"/reference/cartesian/{task}"]]
        np.testing.assert_allclose([[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in x], refs[task]["x_mean"], rtol=0, atol=1e-15)
        qg = [m for _, m in msgs[f"/reference/joints/{task}"]]
        np.testing.assert_allclose([m.mean for m in qg], refs[task]["q_mean"], rtol=0, atol=1e-15)
        np.testing.assert_allclose([np.asarray(m.covariance).reshape(d, d) for m in qg], refs[task]["q_cov"], rtol=0, atol=1e-15)
    act = [m for _, m in msgs["/activation"]]
    assert list(act[0].tasks) == ["reach", "wipe"]
    np.testing.assert_allclose([m.values for m in act], r.activations, rtol=0, atol=1e-15)
    costs = [m.cost for _, m in msgs["/optimizer/cost"]]
    assert costs == [c for h in r.summary()["cost_history"] for c in h]


def test_the_joint_trajectory_is_the_plan_with_finite_difference_velocities(planned):
    folder, r = planned
    traj = read_all(folder / "plan.mcap")["/joint_trajectory"][0][1]
    assert list(traj.joint_names) == r.joint_names
    assert stamp_ns(traj.header) == 0, "stamp 0: a controller starts it on receipt"
    q = np.array([p.positions for p in traj.points])
    np.testing.assert_array_equal(q, r.q)
    t = np.array([p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec for p in traj.points])
    np.testing.assert_allclose(t, np.asarray(r.t) - r.t[0], rtol=0, atol=1e-9)
    v = np.array([p.velocities for p in traj.points])
    np.testing.assert_allclose(v, np.gradient(r.q, np.round(np.asarray(r.t) * 1e9) * 1e-9, axis=0, edge_order=1), rtol=1e-9, atol=1e-12)


def test_mcap_ros2_support_decodes_every_message(planned):
    folder, r = planned
    counts = {}
    with open(folder / "plan.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            assert channel.message_encoding == "cdr" and schema.encoding == "ros2msg"
            assert message.data[:4] == b"\x00\x01\x00\x00", "XCDR1 little-endian encapsulation header"
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == "/joint_states":
                assert list(decoded.position) == list(r.q[counts[channel.topic] - 1])
    assert set(counts) == set(TYPES)


def test_latched_topics_offer_transient_local_qos(planned):
    folder, _ = planned
    with AnyReader([folder / "plan.mcap"]) as reader:
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
    for topic in ["/robot_description", "/tf_static"]:
        assert qos[topic][0].durability.name == "TRANSIENT_LOCAL", topic
    assert qos["/tf"][0].durability.name == "VOLATILE"


BRANCHED = """<?xml version="1.0"?>
<robot name="arm5_branched">
  <link name="world"/><link name="base"/><link name="camera"/><link name="finger"/>
  <link name="l1"/><link name="l2"/><link name="l3"/><link name="l4"/><link name="l5"/><link name="tool"/>
  <joint name="mount" type="fixed"><parent link="world"/><child link="base"/><origin xyz="0.3 -0.2 0.7" rpy="0.1 0.2 0.3"/></joint>
  <joint name="camera_fixed" type="fixed"><parent link="base"/><child link="camera"/><origin xyz="0.1 0 0.4" rpy="0 0.5 0"/></joint>
  <joint name="yaw" type="revolute"><parent link="base"/><child link="l1"/><origin xyz="0 0 0.1"/><axis xyz="0 0 1"/><limit lower="-2.5" upper="2.5" effort="1" velocity="1"/></joint>
  <joint name="shoulder" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0 0 0.05"/><axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="finger_joint" type="revolute"><parent link="l2"/><child link="finger"/><origin xyz="0.05 0 0.1"/><axis xyz="1 0 0"/><limit lower="0.2" upper="0.6" effort="1" velocity="1"/></joint>
  <joint name="elbow" type="revolute"><parent link="l2"/><child link="l3"/><origin xyz="0 0 0.3" rpy="0.2 0 0"/><axis xyz="0 1 0"/><limit lower="-2.6" upper="2.6" effort="1" velocity="1"/></joint>
  <joint name="forearm_roll" type="revolute"><parent link="l3"/><child link="l4"/><origin xyz="0 0 0.15"/><axis xyz="0 0 1"/><limit lower="-2.5" upper="2.5" effort="1" velocity="1"/></joint>
  <joint name="wrist" type="revolute"><parent link="l4"/><child link="l5"/><origin xyz="0 0 0.15"/><axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="tool_fixed" type="fixed"><parent link="l5"/><child link="tool"/><origin xyz="0.02 0 0.12" rpy="0 0.3 0"/></joint>
</robot>
"""


def quat_to_matrix(q):
    x, y, z, w = q.x, q.y, q.z, q.w
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def test_tf_and_tf_static_form_one_tree_whose_composition_is_fk(tmp_path):
    """A locked chain joint (elbow), a movable joint off the chain (finger, locked at mid-limits
    since 0 is outside them) and fixed joints on and off the chain (mount, camera, tool)."""
    (tmp_path / "robot.urdf").write_text(BRANCHED)
    active = ["yaw", "shoulder", "forearm_roll", "wrist"]
    robot = taskseq.Robot.from_urdf(tmp_path / "robot.urdf", "base", "tool", joints=active, locked={"elbow": 0.4})
    assert robot.joint_names == active
    header = "t,x,y,z," + ",".join(active)
    for task, posture in [("a", [0.2, 0.5, 0.3, 0.4]), ("b", [0.5, 0.9, -0.5, 1.0])]:
        (tmp_path / task).mkdir()
        for m in range(3):
            t = np.arange(0.0, 2.0 + 1e-9, 0.02)
            q = np.array(posture)[None, :] + 0.2 * (1 + 0.1 * m) * np.sin(np.pi * t / 2.0)[:, None] * np.array([1.0, 0.3, 0.1, 0.2])[None, :]
            np.savetxt(tmp_path / task / f"d{m}.csv", np.column_stack([t, robot.fk_batch(q), q]), delimiter=",", header=header, comments="", fmt="%.17g")
    schedule = {
        "robot": {"urdf": str(tmp_path / "robot.urdf"), "base": "base", "tip": "tool", "joints": active, "locked": {"elbow": 0.4}},
        "time": {"duration": 2.0, "dt": 0.02},
        "tasks": [{"name": "a", "demos": [str(tmp_path / "a" / "*.csv")], "gmm": {"components": 3}},
                  {"name": "b", "demos": [str(tmp_path / "b" / "*.csv")], "gmm": {"components": 3}}],
        "activation": {"keyframes": {"a": [[0, 1], [0.8, 1], [1.2, 0], [2, 0]], "b": [[0, 0], [0.8, 0], [1.2, 1], [2, 1]]}},
        "optimizer": {"method": "pi2", "updates": 2, "rollouts": 4, "repetitions": 1, "noise_variance": 0.001},
        # The switch from a to b is faster than BRANCHED's 1 rad/s; this test is about /tf.
        "ik": {"joint_limits": "avoid"},
    }
    r = taskseq.plan(schedule, threads=1, seed=0)
    r.write_mcap(tmp_path / "plan.mcap")
    msgs = read_all_types(tmp_path / "plan.mcap")
    static = {t.child_frame_id: t for t in msgs["/tf_static"][0].transforms}
    assert set(static) == {"base", "camera", "tool"}
    links = {"world", "base", "camera", "finger", "l1", "l2", "l3", "l4", "l5", "tool"}
    for n in [0, len(r.t) // 2, len(r.t) - 1]:
        tf = {t.child_frame_id: t for t in msgs["/tf"][n].transforms}
        assert set(tf) == {"l1", "l2", "finger", "l3", "l4", "l5"}
        edges = {**static, **tf}
        parents = {c: e.header.frame_id for c, e in edges.items()}
        roots = links - set(parents)
        assert roots == {"world"}, "one tree rooted at the URDF root"

        def pose(link):
            if link == "world":
                return np.eye(4)
            e = edges[link].transform
            T = np.eye(4)
            T[:3, :3] = quat_to_matrix(e.rotation)
            T[:3, 3] = [e.translation.x, e.translation.y, e.translation.z]
            return pose(parents[link]) @ T

        base_tool = np.linalg.inv(pose("base")) @ pose("tool")
        p, R = robot.fk(r.q[n])
        np.testing.assert_allclose(base_tool[:3, 3], p, rtol=0, atol=1e-12)
        np.testing.assert_allclose(base_tool[:3, :3], R, rtol=0, atol=1e-12)
        # The locked elbow sits at 0.4 rad about y (after its origin's roll); the finger mid-limits.
        elbow = edges["l3"].transform.rotation
        np.testing.assert_allclose(quat_to_matrix(elbow), rot_x(0.2) @ rot_y(0.4), atol=1e-12)
        np.testing.assert_allclose(quat_to_matrix(edges["finger"].transform.rotation), rot_x(0.4), atol=1e-12)


def rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def read_all_types(path):
    out = {}
    with AnyReader([pathlib.Path(path)]) as reader:
        for conn, _, raw in reader.messages():
            out.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype))
    return out


def test_start_time_shifts_every_log_time_and_stamp(planned, tmp_path):
    _, r = planned
    r.write_mcap(tmp_path / "late.mcap", start_time=60.0)
    with AnyReader([tmp_path / "late.mcap"]) as reader:
        for conn, log_time, raw in reader.messages():
            assert log_time >= 60 * 10**9, conn.topic
            msg = reader.deserialize(raw, conn.msgtype)
            if hasattr(msg, "header") and conn.topic != "/joint_trajectory":
                assert stamp_ns(msg.header) == log_time, conn.topic
    for bad in [-1.0, float("nan"), float("inf")]:
        with pytest.raises(ValueError, match="start_time"):
            r.write_mcap(tmp_path / "bad.mcap", start_time=bad)
    with pytest.raises(ValueError, match="unknown log format 'json'"):
        r.write_mcap(tmp_path / "bad.mcap", format="json")
    assert not (tmp_path / "bad.mcap").exists()


def test_the_json_format_is_still_there(planned, tmp_path):
    _, r = planned
    r.write_mcap(tmp_path / "j.mcap", format="foxglove-json")
    with open(tmp_path / "j.mcap", "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == ""
        encodings = {c.message_encoding for c in reader.get_summary().channels.values()}
    assert encodings == {"json"}


def test_export_writes_what_ros2_topic_pub_takes_from_either_log(planned, tmp_path):
    folder, r = planned
    bin_ = str(taskseq_bin())
    r.write_mcap(tmp_path / "j.mcap", format="foxglove-json")
    msg = read_all(folder / "plan.mcap")["/joint_trajectory"][0][1]
    for log in [folder / "plan.mcap", tmp_path / "j.mcap"]:
        for ext in ["yaml", "json", "csv"]:
            out = tmp_path / f"{log.stem}.{ext}"
            run = subprocess.run([bin_, "export", str(log), "--out", str(out)], capture_output=True, text=True)
            assert run.returncode == 0, run.stderr
            if ext == "csv":
                rows = np.loadtxt(out, delimiter=",", skiprows=1)
                assert out.read_text().splitlines()[0] == "t," + ",".join(r.joint_names)
                np.testing.assert_array_equal(rows[:, 1:], r.q)
                np.testing.assert_allclose(rows[:, 0], np.asarray(r.t) - r.t[0], atol=1e-9)
                continue
            doc = yaml.safe_load(out.read_text()) if ext == "yaml" else json.loads(out.read_text())
            assert doc["joint_names"] == r.joint_names
            assert len(doc["points"]) == len(msg.points)
            for p, m in zip(doc["points"], msg.points):
                assert p["positions"] == list(m.positions)
                np.testing.assert_allclose(p["velocities"], m.velocities, rtol=1e-12, atol=1e-12)
                assert all(isinstance(v, float) for v in p["positions"] + p["velocities"])
                assert (p["time_from_start"]["sec"], p["time_from_start"]["nanosec"]) == (m.time_from_start.sec, m.time_from_start.nanosec)
    run = subprocess.run([bin_, "export", str(folder / "trajectory.csv"), "--out", str(tmp_path / "x.yaml")], capture_output=True, text=True)
    assert run.returncode == 65 and "not a readable MCAP file" in run.stderr and not (tmp_path / "x.yaml").exists()
    run = subprocess.run([bin_, "export", str(folder / "plan.mcap"), "--out", str(tmp_path / "x.txt")], capture_output=True, text=True)
    assert run.returncode == 2 and "--format" in run.stderr


def rerun_bin():
    """The `rerun` CLI that rerun-sdk installs beside this interpreter."""
    import sys

    candidate = pathlib.Path(sys.executable).parent / "rerun"
    return str(candidate) if candidate.exists() else (shutil.which("rerun") or "rerun")


def test_rerun_converts_tf_to_transforms_the_urdf_to_a_robot_and_joint_states_to_scalars(tmp_path):
    """rerun-sdk's MCAP importer on the shipped iCub plan, with its meshes from icub-models."""
    import sysconfig

    out = tmp_path / "icub"
    run = subprocess.run([str(taskseq_bin()), "plan", "--schedule", str(ROOT / "assets" / "icub" / "pick_and_clean.json"), "--out", str(out), "-q"],
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    share = pathlib.Path(sysconfig.get_paths()["data"]) / "share"
    assert (share / "iCub" / "meshes").is_dir(), "icub-models ships the meshes under <venv>/share/iCub"
    env = {"ROS_PACKAGE_PATH": str(share), "PATH": "/usr/bin:/bin"}
    run = subprocess.run([rerun_bin(), "mcap", "convert", str(out / "plan.mcap"), "-o", str(tmp_path / "plan.rrd")], capture_output=True, text=True, env=env)
    assert run.returncode == 0, run.stderr
    assert "Could not resolve package URI" not in run.stderr, run.stderr[-2000:]
    run = subprocess.run([rerun_bin(), "rrd", "print", str(tmp_path / "plan.rrd")], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    lines = run.stdout.splitlines()

    def columns(entity):
        return " ".join(line.split("data columns:")[1] for line in lines if f" - {entity} - data columns:" in line)

    assert "Transform3D:translation" in columns("/tf") and "Transform3D:quaternion" in columns("/tf")
    assert "Transform3D:translation" in columns("/tf_static")
    assert "Scalars:scalars" in columns("/joint_states/position")
    meshes = [line for line in lines if " - /iCub/visual_geometries/" in line and "Asset3D" in line]
    assert len(meshes) > 20, "the URDF's visual meshes were loaded"
