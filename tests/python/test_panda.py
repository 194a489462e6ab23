"""The Franka Panda showcase (`assets/panda/pour_and_wipe.json`): three pose tasks in object frames,
a via-point, the Panda's limits and the 1 kHz output, planned by the README's command and at cup
and glass poses no demonstration used. Checked against the job itself (where the hand must be),
libfranka's rate limiter (tests/python/libfranka.py), Pinocchio (the demonstrations' FK) and the
generator (the shipped demonstrations are what scripts/panda_demos.py writes)."""

import json
import shutil
import subprocess
import sys

import numpy as np
import pinocchio as pin
import pytest
from scipy.spatial.transform import Rotation

import taskseq

from conftest import ROOT, taskseq_bin
from libfranka import A, J, LOWER, UPPER, V, assert_within_limits, franka_stream

PANDA = ROOT / "assets" / "panda"
SCHEDULE = PANDA / "pour_and_wipe.json"
sys.path.insert(0, str(ROOT / "scripts"))
import panda_showcase as showcase  # noqa: E402


@pytest.fixture(scope="module")
def cli_plan(tmp_path_factory):
    """The README's command: `taskseq plan --schedule assets/panda/pour_and_wipe.json`."""
    out = tmp_path_factory.mktemp("panda") / "out"
    run = subprocess.run([str(taskseq_bin()), "-q", "plan", "--schedule", str(SCHEDULE), "--out", str(out)],
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    return out


@pytest.fixture(scope="module")
def held_out():
    """Plans and measurements at the showcase's held-out cup and glass poses."""
    return [showcase.measure(showcase.plan_at(cup, glass), cup, glass) for cup, glass in showcase.held_out_poses()]


def test_the_plan_meets_the_showcase_s_acceptance(cli_plan):
    s = json.loads((cli_plan / "summary.json").read_text())
    assert s["space"] == "pose" and s["dof"] == 7
    assert np.degrees(s["orientation_error_max_rad"]) < 0.5
    assert s["tracking_error_max_m"] < 1e-3
    for what in ("joint_limit", "velocity_limit", "acceleration_limit"):
        assert s[f"{what}_violations"] == 0, what
    assert s["task_scaled_steps"] == 0
    assert s["cost_final"] < s["cost_initial"]  # below plain IK's
    (via,) = s["via_points"]
    assert via["task"] == "wipe" and via["distance_m"] < 3 * via["std_m"]


def test_the_schedule_holds_the_limits_libfranka_enforces():
    robot = json.loads(SCHEDULE.read_text())["robot"]
    names = [f"panda_joint{i}" for i in range(1, 8)]
    for key, published in (("velocity_limits", V), ("acceleration_limits", A), ("jerk_limits", J)):
        # libfranka's limiter applies the published limits less kLimitEps; the schedule plans to them.
        np.testing.assert_allclose([robot[key][n] for n in names], published, rtol=0, atol=1e-12)


def test_the_1khz_output_passes_libfranka_s_rate_limiter_unchanged(cli_plan):
    path = cli_plan / "trajectory_1000hz.csv"
    header = path.read_text().splitlines()[0].split(",")
    table = np.loadtxt(path, delimiter=",", skiprows=1)
    q = table[:, [header.index(f"panda_joint{i}") for i in range(1, 8)]]
    assert np.allclose(np.diff(table[:, 0]), 1e-3, rtol=0, atol=1e-12)
    assert np.max(np.abs(franka_stream(q) - q)) <= 1e-9
    assert_within_limits(q)
    # From rest to rest: the plan's first and last posture, held.
    assert np.all(table[0, 8:] == 0.0) and np.all(np.abs(table[-1, 8:]) <= 1e-9)


def test_the_job_is_done_at_cup_and_glass_poses_no_demonstration_used(held_out):
    # The issue asks for a grasp within 1 cm; the bounds are tighter, near what is measured
    # (EXPERIMENTS.md), so that a regression shows.
    for m in held_out:
        assert m["grasp_miss_m"] <= 1e-3
        assert m["grasp_orientation_deg"] < 0.1
        assert m["pour_miss_m"] <= 8e-3 and m["tilted_miss_m"] <= 1e-2
        assert m["tilt_orientation_deg"] < 5.0  # the demonstrations' tilts vary by 4 degrees
        assert m["tracking_m"] < 1e-3 and m["orientation_deg"] < 0.5
        assert m["violations"] == 0 and m["task_scaled_steps"] == 0
        assert m["cost"] < m["cost_plain_ik"]
        assert m["limit_rate_change"] <= 1e-9


def test_the_held_out_poses_are_no_demonstration_s():
    held = list(showcase.HELD_OUT) + [((showcase.nominal_poses()[0]["position"], None),
                                       (showcase.nominal_poses()[1]["position"], None))]
    for path in sorted((PANDA / "demos" / "pour").glob("*.csv")):
        header = path.read_text().splitlines()[0].split(",")
        row = np.loadtxt(path, delimiter=",", skiprows=1, max_rows=1)
        cup = row[[header.index(f"cup.{a}") for a in "xyz"]]
        glass = row[[header.index(f"glass.{a}") for a in "xyz"]]
        for (c, _), (g, _) in held:
            # Neither object where a demonstration had it, and the pair far from every demonstration's.
            assert np.linalg.norm(cup - c) > 0.005 and np.linalg.norm(glass - g) > 0.005, path
            assert np.linalg.norm(cup - c) + np.linalg.norm(glass - g) > 0.03, path


def test_multiplying_the_joint_gaussians_is_what_the_schedule_avoids():
    """With `frames_product = "joint"` the pour's own reference turns several times faster than
    any demonstration (docs/METHOD.md 8.7) and the plan under the limits is refused; the shipped
    "conditional" stays near the demonstrations' pace."""
    cup, glass = showcase.nominal_poses()
    demos = showcase.demonstrated_turn_rate()
    assert showcase.reference_turn_rate(showcase.plan_at(cup, glass)) < 1.2 * demos
    assert showcase.reference_turn_rate(showcase.plan_unlimited(cup, glass, "joint")) > 3 * demos
    with pytest.raises(taskseq.TaskseqError, match="cannot follow the blended Cartesian path"):
        showcase.plan_at(cup, glass, "joint")


def test_the_demonstrations_are_the_fk_of_their_joints_by_pinocchio():
    model = pin.buildModelFromUrdf(str(PANDA / "panda.urdf"))
    data = model.createData()
    tcp = model.getFrameId("panda_hand_tcp")
    for task in ("grasp", "pour", "wipe"):
        for path in sorted((PANDA / "demos" / task).glob("*.csv"))[:2]:
            header = path.read_text().splitlines()[0].split(",")
            table = np.loadtxt(path, delimiter=",", skiprows=1)
            q = table[:, [header.index(f"panda_joint{i}") for i in range(1, 8)]]
            assert np.all(q >= LOWER) and np.all(q <= UPPER)
            for k in range(0, len(q), 97):
                full = np.zeros(model.nq)
                full[:7] = q[k]
                pin.framesForwardKinematics(model, data, full)
                pose = data.oMf[tcp]
                np.testing.assert_allclose(table[k, 1:4], pose.translation, rtol=0, atol=1e-9)
                quat = Rotation.from_quat(table[k, 4:8])
                assert (quat * Rotation.from_matrix(pose.rotation).inv()).magnitude() < 1e-9


def test_the_shipped_demonstrations_are_what_the_generator_writes(tmp_path):
    shutil.copy(PANDA / "panda.urdf", tmp_path / "panda.urdf")
    run = subprocess.run([sys.executable, str(ROOT / "scripts" / "panda_demos.py"), str(tmp_path), "3"],
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    shipped = sorted(p.relative_to(PANDA) for p in (PANDA / "demos").rglob("*.csv"))
    made = sorted(p.relative_to(tmp_path) for p in (tmp_path / "demos").rglob("*.csv"))
    assert shipped == made and len(shipped) == 24
    for rel in shipped:
        assert (PANDA / rel).read_bytes() == (tmp_path / rel).read_bytes(), rel


def test_the_executor_runs_it_at_1khz_with_the_cup_moved_mid_reach(tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    run = subprocess.run([sys.executable, str(ROOT / "examples" / "execute_sim.py"), "--example", "panda",
                          "--out", str(tmp_path)], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert "'overruns'" in run.stdout and "'swaps': 0" not in run.stdout
    assert (tmp_path / "hand_paths.png").stat().st_size > 10_000
    with open(tmp_path / "executed.mcap", "rb") as f:
        q = np.array([list(msg.position)[:7] for _, _, _, msg in
                      make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=["/joint_states"])])
    assert len(q) > 30_000
    # Every command within what libfranka enforces, the arm at rest before the first.
    assert_within_limits(q)
    # The hand closes on the moved cup (5 cm along y), not where the cup was at plan time.
    cup, _ = showcase.nominal_poses()
    moved = np.array(cup["position"]) + [0.0, 0.05, 0.0] + showcase.rotation(cup).apply(showcase.GRASP)
    model = pin.buildModelFromUrdf(str(PANDA / "panda.urdf"))
    data = model.createData()
    tcp = model.getFrameId("panda_hand_tcp")
    hand = []
    for row in q[::10]:
        full = np.zeros(model.nq)
        full[:7] = row
        pin.framesForwardKinematics(model, data, full)
        hand.append(data.oMf[tcp].translation.copy())
    hand = np.array(hand)
    assert np.min(np.linalg.norm(hand - moved, axis=1)) <= 0.01
    assert np.min(np.linalg.norm(hand - (moved - [0.0, 0.05, 0.0]), axis=1)) > 0.02
