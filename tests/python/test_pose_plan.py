"""Pose plans (the hand's position and orientation) on the shipped iCub pour-and-wipe example,
checked against peers: Pinocchio's forward kinematics with scipy's Rotation for the achieved
orientations and errors, the independent numpy blend of pose_reference.py for the blended pose,
and rosbags for the ROS 2 log's /cartesian/blended."""

import json
import pathlib

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from scipy.spatial.transform import Rotation as R

import pose_reference as ref
import taskseq
from conftest import ROOT, pinocchio_tip

ICUB = ROOT / "assets" / "icub"


def absolute(cfg):
    """The shipped schedule with absolute paths, so it can be planned from a dict."""
    cfg["robot"]["urdf"] = str(ICUB / cfg["robot"]["urdf"])
    for t in cfg["tasks"]:
        t["demos"] = [str(ICUB / d) for d in t["demos"]]
    return cfg


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    folder = tmp_path_factory.mktemp("pose_plan")
    # The shipped schedule at its own grid (dt = 0.01 s), with a short L-BFGS budget.
    cfg = absolute(json.loads((ICUB / "pour_and_wipe.json").read_text()))
    cfg["optimizer"] = {"method": "lbfgs", "max_evaluations": 40, "seed": 0}
    r = taskseq.plan(cfg, threads=2)
    r.write_mcap(folder / "plan.mcap")
    r.write_csv(folder / "trajectory.csv")
    return folder, cfg, r


def angle(q1, q2):
    """Angle (rad) between unit quaternions (x, y, z, w), sign-blind."""
    return 2 * np.arctan2(np.linalg.norm((R.from_quat(q1).inv() * R.from_quat(q2)).as_quat()[..., :3], axis=-1),
                          np.abs((R.from_quat(q1).inv() * R.from_quat(q2)).as_quat()[..., 3]))


def test_a_pose_plan_tracks_the_orientation_pinocchio_computes(planned):
    _, _, r = planned
    assert r.space == "pose"
    n = len(r.t)
    assert r.x_quat.shape == (n, 4) and r.x_ref_quat.shape == (n, 4) and r.x_ref_pose_cov.shape == (n, 6, 6)
    assert np.all(r.x_quat[:, 3] >= 0) and np.all(r.x_ref_quat[:, 3] >= 0)
    # x_quat is Pinocchio's tip orientation of q*, converted by scipy (sign-canonical).
    tip = pinocchio_tip(r.joint_names)
    pin_q = np.array([R.from_matrix(tip(q).rotation).as_quat() for q in r.q])
    pin_q *= np.sign(pin_q[:, 3:4])
    np.testing.assert_allclose(r.x_quat, pin_q, atol=1e-12)
    np.testing.assert_allclose(r.x, np.array([tip(q).translation for q in r.q]), atol=1e-12)
    # The reported orientation error is the largest angle between FK and the reference.
    errors = angle(pin_q, r.x_ref_quat)
    assert r.orientation_error_max == pytest.approx(errors.max(), rel=1e-9, abs=1e-12)
    s = r.summary()
    assert s["space"] == "pose"
    assert s["orientation_error_max_rad"] == r.orientation_error_max
    # The end-to-end bar: orientation within 0.5 degrees, position within 1 mm, no joint
    # outside its limits, and a cost below plain IK's.
    assert 0 < r.orientation_error_max < np.radians(0.5)
    assert s["orientation_error_max_ik_rad"] < np.radians(0.5)
    assert r.tracking_error_max < 1e-3
    assert s["joint_limit_violations"] == 0
    assert r.cost_final < r.cost_initial
    # The turn of the pour is in the plan: the reference turns by over 60 degrees.
    assert angle(r.x_ref_quat[0], r.x_ref_quat).max() > np.radians(60)
    assert s["orientation_jump_max_rad"] == pytest.approx(angle(r.x_ref_quat[:-1], r.x_ref_quat[1:]).max(), rel=1e-9)


def test_the_blended_pose_is_the_numpy_product_of_the_task_references(planned):
    _, _, r = planned
    refs = r.task_references()
    names = r.task_names
    w = r.activations
    for n in range(len(r.t)):
        active = np.flatnonzero(w[n] > 0)
        if len(active) == 1:
            # pi = e_k returns task k exactly.
            k = names[active[0]]
            np.testing.assert_array_equal(r.x_ref_quat[n], refs[k]["quat_mean"][n])
            np.testing.assert_array_equal(r.x_ref_pose_cov[n], refs[k]["pose_cov"][n])
            np.testing.assert_array_equal(r.x_ref[n], refs[k]["x_mean"][n])
            continue
        p, q, c, _ = ref.product([refs[k]["x_mean"][n] for k in names], [refs[k]["quat_mean"][n] for k in names],
                                 [refs[k]["pose_cov"][n] for k in names], w[n])
        np.testing.assert_allclose(r.x_ref[n], p, atol=1e-9)
        np.testing.assert_allclose(r.x_ref_quat[n], q, atol=1e-9)
        np.testing.assert_allclose(r.x_ref_pose_cov[n], c, rtol=1e-9, atol=1e-15)
    assert np.any((w > 0).sum(axis=1) == 2), "the schedule has a blend"
    # The position covariance is the position block of the pose covariance.
    np.testing.assert_array_equal(r.x_ref_cov, r.x_ref_pose_cov[:, :3, :3])


def test_the_csv_and_the_ros2_log_carry_the_orientation(planned):
    folder, _, r = planned
    header = (folder / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert header == ["t", *r.joint_names, "x", "y", "z", "ref_x", "ref_y", "ref_z",
                      "qx", "qy", "qz", "qw", "ref_qx", "ref_qy", "ref_qz", "ref_qw"]
    data = np.loadtxt(folder / "trajectory.csv", delimiter=",", skiprows=1)
    np.testing.assert_array_equal(data[:, -8:-4], r.x_quat)
    np.testing.assert_array_equal(data[:, -4:], r.x_ref_quat)
    blended = []
    with AnyReader([pathlib.Path(folder / "plan.mcap")]) as reader:
        conns = [c for c in reader.connections if c.topic == "/cartesian/blended"]
        for conn, _, raw in reader.messages(connections=conns):
            blended.append(reader.deserialize(raw, conn.msgtype))
    assert len(blended) == len(r.t)
    o = np.array([[m.pose.pose.orientation.x, m.pose.pose.orientation.y, m.pose.pose.orientation.z,
                   m.pose.pose.orientation.w] for m in blended])
    np.testing.assert_array_equal(o, r.x_ref_quat)
    cov = np.array([m.pose.covariance.reshape(6, 6) for m in blended])
    np.testing.assert_array_equal(cov, r.x_ref_pose_cov)


def test_flipping_quaternion_signs_in_the_demonstrations_leaves_the_plan_unchanged(planned, tmp_path):
    _, cfg, r = planned
    rng = np.random.default_rng(5)
    flipped = json.loads(json.dumps(cfg))
    for task in flipped["tasks"]:
        folder = tmp_path / task["name"]
        folder.mkdir()
        for f in sorted(pathlib.Path(task["demos"][0]).parent.glob("*.csv")):
            lines = f.read_text().splitlines()
            header = lines[0].split(",")
            cols = [header.index(c) for c in ("qx", "qy", "qz", "qw")]
            out = [lines[0]]
            for line in lines[1:]:
                v = line.split(",")
                if rng.random() < 0.3:
                    for c in cols:
                        v[c] = repr(-float(v[c]))
                out.append(",".join(v))
            (folder / f.name).write_text("\n".join(out) + "\n")
        task["demos"] = [str(folder / "*.csv")]
    again = taskseq.plan(flipped, threads=2)
    np.testing.assert_allclose(again.x_ref_quat, r.x_ref_quat, atol=1e-9)
    np.testing.assert_allclose(again.x_ref, r.x_ref, atol=1e-9)
    np.testing.assert_allclose(again.q, r.q, atol=1e-9)


def test_pose_plans_are_deterministic_across_thread_counts(planned):
    _, cfg, r = planned
    again = taskseq.plan(cfg, threads=1)
    np.testing.assert_array_equal(again.q, r.q)
    np.testing.assert_array_equal(again.x_ref_quat, r.x_ref_quat)


def test_an_unreachable_orientation_tolerance_is_refused_with_the_worst_step():
    # (A chain with fewer than 6 joints is refused in test_pose_model.py.)
    cfg = absolute(json.loads((ICUB / "pour_and_wipe.json").read_text()))
    cfg["time"]["dt"] = 0.05
    tight = json.loads(json.dumps(cfg))
    tight["ik"] = {"orientation_tolerance": 1e-6}
    with pytest.raises(taskseq.TaskseqError, match=r"plain IK .*blended pose: the hand orientation is .* degrees from its reference .* ik.orientation_tolerance = 0.000001 rad \(0.00 degrees\)"):
        taskseq.plan(tight)
    bad = json.loads(json.dumps(cfg))
    bad["ik"] = {"orientation_tolerance": -1}
    with pytest.raises(taskseq.TaskseqError, match=r"ik\.orientation_tolerance: must be > 0 \(radians\), got -1"):
        taskseq.plan(bad)
