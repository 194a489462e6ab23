"""Demonstrations from robot recordings: ROS 2 bags written by `rosbags` (MCAP storage, CDR),
imported by `taskseq demos import`, `taskseq.read_joint_states` and straight from a schedule;
positions checked against Pinocchio's FK, plans against planning from the CSVs."""

import json
import pathlib
import shutil
import subprocess
import sys

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

import taskseq
from conftest import ICUB_URDF, ROOT, pinocchio_tip, taskseq_bin

sys.path.insert(0, str(ROOT / "scripts"))
import demo_bags  # noqa: E402  (the example's bag writer)

TS = get_typestore(Stores.ROS2_HUMBLE)
JointState = TS.types["sensor_msgs/msg/JointState"]
StringMsg = TS.types["std_msgs/msg/String"]
ICUB = ROOT / "assets" / "icub"
UNIX = 1_765_000_000_123_456_789  # a Unix time in ns


def write_bag(path, t_ns, names, Q, *, topic="/joint_states", extra_topic=False, stamp=True):
    """scripts/demo_bags.py's writer, with an optional second topic (/chatter, every 10th sample)."""
    def chatter(w, k, ns, conn=[]):
        if not conn:
            conn.append(w.add_connection("/chatter", StringMsg.__msgtype__, typestore=TS))
        if k % 10 == 0:
            w.write(conn[0], ns, TS.serialize_cdr(StringMsg(data=f"k={k}"), StringMsg.__msgtype__))
    demo_bags.write_bag(path, t_ns, names, Q, topic=topic, stamp=stamp, extra=chatter if extra_topic else None)


def shipped(task):
    """The shipped iCub demonstrations of a task: (path, t, names, Q)."""
    out = []
    for f in sorted((ICUB / "demos" / task).glob("*.csv")):
        header = f.read_text().splitlines()[0].split(",")
        data = np.loadtxt(f, delimiter=",", skiprows=1)
        joints = [h for h in header if h not in ("t", "x", "y", "z")]
        out.append((f, data[:, header.index("t")], joints, data[:, [header.index(j) for j in joints]]))
    return out


def test_a_bag_with_extra_joints_other_topics_and_unix_stamps_imports_exactly(tmp_path):
    f, t, names, Q = shipped("cleaning")[0]
    # Extra joints, in another order, and another topic in the bag.
    all_names = ["neck_pitch"] + names[::-1] + ["l_elbow"]
    all_Q = np.column_stack([np.full(len(t), 0.1), Q[:, ::-1], np.full(len(t), -0.2)])
    t_ns = UNIX + np.round(t * 1e9).astype(np.int64)
    write_bag(tmp_path / "bag", t_ns, all_names, all_Q, extra_topic=True)
    tt, got_names, got_Q, start = taskseq.read_joint_states(tmp_path / "bag")
    assert start == UNIX and got_names == all_names
    np.testing.assert_allclose(tt, t - t[0], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(got_Q, all_Q)
    # The CLI import at the recording's own rate: joints equal the source at the sample times.
    rate = round(1.0 / (t[1] - t[0]))
    run = subprocess.run([str(taskseq_bin()), "demos", "import", str(tmp_path / "bag"), "--urdf", str(ICUB_URDF),
                          "--base", "root_link", "--tip", "r_hand", "--rate", str(rate), "--out", str(tmp_path / "out")],
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    header = (tmp_path / "out" / "demo_0.csv").read_text().splitlines()[0].split(",")
    robot = taskseq.Robot.from_urdf(ICUB_URDF, "root_link", "r_hand")
    assert header == ["t", "x", "y", "z"] + robot.joint_names
    demo = np.loadtxt(tmp_path / "out" / "demo_0.csv", delimiter=",", skiprows=1)
    assert len(demo) == len(t)
    cols = [names.index(j) for j in robot.joint_names]
    np.testing.assert_allclose(demo[:, 4:], Q[:, cols], rtol=0, atol=1e-12)
    np.testing.assert_allclose(demo[:, 0], t - t[0], rtol=0, atol=1e-9)
    # Positions against Pinocchio's FK of the same chain (other joints at 0).
    pin_tip = pinocchio_tip(robot.joint_names)
    for row in demo[:: max(1, len(demo) // 25)]:
        np.testing.assert_allclose(row[1:4], pin_tip(row[4:]).translation, rtol=0, atol=1e-10)


def test_planning_from_bags_gives_the_plan_of_the_csvs(tmp_path):
    """Round trip: shipped demonstrations -> bags -> the schedule names the bags -> same plan."""
    cfg = json.loads((ICUB / "pick_and_clean_paper.json").read_text())
    cfg["robot"]["urdf"] = str(ICUB_URDF)
    for task in cfg["tasks"]:
        bags = []
        for i, (f, t, names, Q) in enumerate(shipped(task["name"])):
            bag = tmp_path / task["name"] / f"bag_{i}"
            bag.parent.mkdir(exist_ok=True)
            write_bag(bag, UNIX + np.round(t * 1e9).astype(np.int64), names, Q)
            bags.append(str(bag))
        task["demos"] = [str(tmp_path / task["name"] / "bag_*")]
    csv_cfg = json.loads((ICUB / "pick_and_clean_paper.json").read_text())
    csv_cfg["robot"]["urdf"] = str(ICUB_URDF)
    for task in csv_cfg["tasks"]:
        task["demos"] = [str(ICUB / d) for d in task["demos"]]
    a = taskseq.plan(csv_cfg, threads=1, seed=0)
    b = taskseq.plan(cfg, threads=1, seed=0)
    assert abs(a.cost_final - b.cost_final) <= 1e-9 * abs(a.cost_final)
    np.testing.assert_allclose(b.q, a.q, rtol=0, atol=1e-9)


def test_joint_only_csvs_get_their_positions_from_fk_and_wrong_positions_are_refused(tmp_path):
    cfg = json.loads((ICUB / "pick_and_clean_paper.json").read_text())
    cfg["robot"]["urdf"] = str(ICUB_URDF)
    cfg["optimizer"].update({"updates": 2, "repetitions": 1})
    ref = json.loads(json.dumps(cfg))
    for task in ref["tasks"]:
        task["demos"] = [str(ICUB / d) for d in task["demos"]]
    for task in cfg["tasks"]:
        folder = tmp_path / task["name"]
        folder.mkdir()
        for f, t, names, Q in shipped(task["name"]):
            np.savetxt(folder / f.name, np.column_stack([t, Q]), delimiter=",", header=",".join(["t"] + names), comments="", fmt="%.17g")
        task["demos"] = [str(folder / "*.csv")]
    a = taskseq.plan(ref, threads=1, seed=0)
    b = taskseq.plan(cfg, threads=1, seed=0)
    assert a.cost_final == b.cost_final
    # A demonstration whose x is 2 mm off FK: an error naming file and row, or a warning.
    f, t, names, Q = shipped("cleaning")[0]
    text = f.read_text().splitlines()
    header = text[0].split(",")
    row = text[5].split(",")
    row[header.index("x")] = repr(float(row[header.index("x")]) + 0.002)
    text[5] = ",".join(row)
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "demo.csv").write_text("\n".join(text) + "\n")
    cfg["tasks"][1]["demos"] = [str(bad / "demo.csv")]
    with pytest.raises(taskseq.TaskseqError, match=r"demo.csv.*data row 5 .*2\.00 mm from the forward kinematics"):
        taskseq.plan(cfg, threads=1, seed=0)
    cfg["robot"]["allow_fk_mismatch"] = True
    r = taskseq.plan(cfg, threads=1, seed=0)
    assert any("2.00 mm" in w for w in r.summary()["warnings"])


def test_segmentation_at_rests_and_by_windows_recovers_the_motions(tmp_path):
    robot = taskseq.Robot.from_urdf(ROOT / "tests" / "fixtures" / "arm5.urdf", "base", "tool")
    t = np.arange(0, 9.0 + 1e-9, 0.01)
    # rest 0-1, move 1-3, rest 3-4.5, move 4.5-7, rest 7-9
    def ramp(a, b):  # constant speed between a and b: the rests end and start at known samples
        return np.clip((t - a) / (b - a), 0, 1)
    s = ramp(1, 3) - ramp(4.5, 7)
    Q = np.outer(s, [0.6, -0.4, 0.5, 0.3, 0.2]) + np.array([0.1, 0.5, 0.9, 0.3, 0.4])
    write_bag(tmp_path / "bag", UNIX + np.round(t * 1e9).astype(np.int64), robot.joint_names, Q, stamp=False)
    demos = taskseq.demos_from_joints(robot, t, Q, at_rest=True)
    assert len(demos) == 2
    for (dt, dx, dq), (a, b) in zip(demos, [(1.0, 3.0), (4.5, 7.0)]):
        assert dt[0] == 0.0
        assert abs(dt[-1] - (b - a)) <= 0.02 + 1e-9, (dt[-1], b - a)
        np.testing.assert_allclose(dx, robot.fk_batch(dq), atol=1e-12)
    # The CLI cuts the bag the same way (log times, since the stamps are 0).
    run = subprocess.run([str(taskseq_bin()), "demos", "import", str(tmp_path / "bag"), "--urdf", str(ROOT / "tests" / "fixtures" / "arm5.urdf"),
                          "--base", "base", "--tip", "tool", "--segment-at-rest", "--out", str(tmp_path / "out")], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    files = sorted((tmp_path / "out").glob("demo_*.csv"))
    assert [f.name for f in files] == ["demo_0.csv", "demo_1.csv"]
    for f, (dt, dx, dq) in zip(files, demos):
        data = np.loadtxt(f, delimiter=",", skiprows=1)
        np.testing.assert_allclose(data[:, 4:], dq, atol=1e-12)
    # --trim-rests keeps the whole motion, 1 s to 7 s, with one rest sample at each end.
    run = subprocess.run([str(taskseq_bin()), "demos", "import", str(tmp_path / "bag"), "--urdf", str(ROOT / "tests" / "fixtures" / "arm5.urdf"),
                          "--base", "base", "--tip", "tool", "--trim-rests", "--out", str(tmp_path / "trimmed")], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    trimmed = np.loadtxt(tmp_path / "trimmed" / "demo_0.csv", delimiter=",", skiprows=1)
    assert abs(trimmed[-1, 0] - 6.0) <= 0.02 + 1e-9 and trimmed[0, 0] == 0.0
    np.testing.assert_allclose(trimmed[0, 4:], Q[0], atol=1e-12)
    windows = taskseq.demos_from_joints(robot, t, Q, segments=[(1.0, 3.0), (4.5, 7.0)])
    assert [len(w[0]) for w in windows] == [201, 251]


def test_bad_recordings_are_clear_errors_and_write_nothing(tmp_path):
    robot_args = ["--urdf", str(ROOT / "tests" / "fixtures" / "arm5.urdf"), "--base", "base", "--tip", "tool"]
    names = ["yaw", "shoulder", "elbow", "forearm_roll", "wrist"]
    t_ns = np.arange(50) * 10_000_000
    Q = np.zeros((50, 5))
    write_bag(tmp_path / "other_topic", t_ns, names, Q, topic="/arm/joint_states")
    write_bag(tmp_path / "missing_joint", t_ns, names[:4], Q[:, :4])
    write_bag(tmp_path / "backwards", t_ns[::-1].copy(), names, Q)
    with Writer(tmp_path / "wrong_type", version=8, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection("/joint_states", StringMsg.__msgtype__, typestore=TS)
        w.write(c, 1, TS.serialize_cdr(StringMsg(data="x"), StringMsg.__msgtype__))
    with Writer(tmp_path / "empty", version=8, storage_plugin=StoragePlugin.MCAP) as w:
        w.add_connection("/joint_states", JointState.__msgtype__, typestore=TS)
    good = next((tmp_path / "other_topic").glob("*.mcap"))
    (tmp_path / "truncated.mcap").write_bytes(good.read_bytes()[: len(good.read_bytes()) // 2])
    sqlite = tmp_path / "sqlite_bag"
    sqlite.mkdir()
    (sqlite / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: sqlite3\n  relative_file_paths: [a.db3]\n")
    cases = {
        "other_topic": (65, "no topic '/joint_states' in the recording (its topics: /arm/joint_states)"),
        "missing_joint": (65, "lacks the chain joint(s) wrist"),
        "backwards": (65, "does not increase"),
        "wrong_type": (65, "std_msgs/msg/String"),
        "empty": (65, "topic '/joint_states' has no messages"),
        "truncated.mcap": (65, "truncated or corrupt"),
        "sqlite_bag": (65, "storage 'sqlite3' is not supported"),
        "nothing_here": (66, "not found"),
    }
    for name, (code, needle) in cases.items():
        out = tmp_path / f"out_{name}"
        run = subprocess.run([str(taskseq_bin()), "demos", "import", str(tmp_path / name), *robot_args, "--out", str(out)], capture_output=True, text=True)
        assert run.returncode == code, (name, run.returncode, run.stderr)
        assert needle in run.stderr and name in run.stderr, (name, run.stderr)
        assert "panicked" not in run.stderr
        assert not out.exists(), name


def test_dtw_aligns_time_warped_demonstrations_to_the_first(tmp_path):
    """Three recordings of one joint path on warped clocks: after --align dtw, every
    demonstration is the reference path to < 1 % of its length."""
    robot = taskseq.Robot.from_urdf(ROOT / "tests" / "fixtures" / "arm5.urdf", "base", "tool")
    names = robot.joint_names
    base = np.array([0.1, 0.5, 0.9, 0.3, 0.4])

    def path(s):
        return base + np.outer(np.sin(np.pi * s), [0.5, -0.3, 0.4, 0.2, 0.1]) + np.outer(s**2, [0.2, 0.1, -0.2, 0.3, 0.0])

    warps = [lambda u: u, lambda u: u + 0.12 * np.sin(np.pi * u), lambda u: u ** 1.3]
    bags = []
    for k, (w, duration) in enumerate(zip(warps, [3.0, 2.5, 3.4])):
        t = np.arange(0, duration + 1e-9, 0.01)
        u = t / t[-1]
        write_bag(tmp_path / f"bag{k}", UNIX + np.round(t * 1e9).astype(np.int64), names, path(w(u)))
        bags.append(str(tmp_path / f"bag{k}"))
    run = subprocess.run([str(taskseq_bin()), "demos", "import", *bags, "--urdf", str(ROOT / "tests" / "fixtures" / "arm5.urdf"),
                          "--base", "base", "--tip", "tool", "--align", "dtw", "--out", str(tmp_path / "out")], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    demos = [np.loadtxt(tmp_path / "out" / f"demo_{k}.csv", delimiter=",", skiprows=1) for k in range(3)]
    ref = demos[0][:, 4:]
    length = np.linalg.norm(np.diff(ref, axis=0), axis=1).sum()
    for d in demos[1:]:
        assert d.shape == demos[0].shape
        np.testing.assert_array_equal(d[:, 0], demos[0][:, 0])
        assert np.linalg.norm(d[:, 4:] - ref, axis=1).max() < 0.01 * length
        np.testing.assert_allclose(d[:, 1:4], robot.fk_batch(d[:, 4:]), atol=1e-12)
    # Without alignment the second recording is far from the first at equal sample index.
    raw = taskseq.read_joint_states(tmp_path / "bag1")[2]
    n = min(len(raw), len(ref))
    assert np.linalg.norm(raw[:n] - ref[:n], axis=1).max() > 0.05 * length
    # The Python function is the CLI's.
    aligned = taskseq.align_dtw(ref, raw)
    np.testing.assert_allclose(aligned, demos[1][:, 4:], atol=1e-12)


def test_pose_import_writes_the_fk_orientation_and_plans_check_it(tmp_path):
    """`demos import --space pose` writes qx, qy, qz, qw of the tip frame: Pinocchio's rotation,
    converted by scipy; a schedule refuses quaternions more than 1 degree from FK."""
    from scipy.spatial.transform import Rotation as R

    f, t, names, Q = shipped("cleaning")[0]
    t_ns = UNIX + np.round(t * 1e9).astype(np.int64)
    write_bag(tmp_path / "bag", t_ns, names, Q)
    rate = round(1.0 / (t[1] - t[0]))
    run = subprocess.run([str(taskseq_bin()), "demos", "import", str(tmp_path / "bag"), "--urdf", str(ICUB_URDF),
                          "--base", "root_link", "--tip", "r_hand", "--rate", str(rate), "--space", "pose",
                          "--out", str(tmp_path / "out")], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    out = tmp_path / "out" / "demo_0.csv"
    header = out.read_text().splitlines()[0].split(",")
    robot = taskseq.Robot.from_urdf(ICUB_URDF, "root_link", "r_hand")
    assert header == ["t", "x", "y", "z", "qx", "qy", "qz", "qw"] + robot.joint_names
    demo = np.loadtxt(out, delimiter=",", skiprows=1)
    assert (demo[:, 7] >= 0).all()
    pin_tip = pinocchio_tip(robot.joint_names)
    for row in demo[:: max(1, len(demo) // 25)]:
        ref = R.from_matrix(pin_tip(row[8:]).rotation).as_quat()
        ref = ref if ref[3] >= 0 else -ref
        np.testing.assert_allclose(row[4:8], ref, rtol=0, atol=1e-12)
    # A schedule checks the quaternions against FK: 2 degrees off on one row is refused.
    lines = out.read_text().splitlines()
    cells = lines[10].split(",")
    turned = (R.from_rotvec([0, 0, np.radians(2.0)]) * R.from_quat([float(c) for c in cells[4:8]])).as_quat()
    cells[4:8] = [repr(float(v)) for v in turned]
    lines[10] = ",".join(cells)
    out.write_text("\n".join(lines) + "\n")
    cfg = json.loads((ICUB / "pick_and_clean.json").read_text())
    cfg["robot"]["urdf"] = str(ICUB / cfg["robot"]["urdf"])
    cfg["tasks"] = [cfg["tasks"][0] | {"demos": [str(out)], "space": "position"}]
    cfg["activation"] = {"keyframes": {cfg["tasks"][0]["name"]: [[0, 1]]}}
    (tmp_path / "s.json").write_text(json.dumps(cfg))
    with pytest.raises(taskseq.TaskseqError, match=r"demo_0.csv: data row 10 .*qx, qy, qz, qw are 2.000 degrees from the forward kinematics"):
        taskseq.plan(tmp_path / "s.json")
