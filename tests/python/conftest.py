"""Shared fixtures for the Python tests: repository paths and the robot models of the peers."""

import pathlib
import sysconfig

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
ICUB_URDF = ROOT / "assets" / "icub" / "model.urdf"


def panda_urdf() -> pathlib.Path:
    """The Franka Panda URDF shipped by example-robot-data (a data-only wheel under cmeel.prefix)."""
    base = pathlib.Path(sysconfig.get_paths()["purelib"]) / "cmeel.prefix" / "share" / "example-robot-data"
    path = base / "robots" / "panda_description" / "urdf" / "panda.urdf"
    if not path.exists():
        pytest.fail(f"example-robot-data is not installed where expected: {path}")
    return path


@pytest.fixture(scope="session")
def root() -> pathlib.Path:
    return ROOT


def taskseq_bin() -> pathlib.Path:
    """The CLI binary built by scripts/test.sh (cargo test --release builds it)."""
    import os

    path = pathlib.Path(os.environ.get("TASKSEQ_BIN", ROOT / "target" / "release" / "taskseq"))
    if not path.exists():
        pytest.fail(f"taskseq binary not found at {path}; build it with cargo build --release -p taskseq-cli")
    return path


def pinocchio_tip(joint_names):
    """Pinocchio's r_hand pose in root_link for given values of `joint_names` (others at 0)."""
    import pinocchio as pin

    model = pin.buildModelFromUrdf(str(ICUB_URDF))
    data = model.createData()
    frame, base = model.getFrameId("r_hand"), model.getFrameId("root_link")

    def tip(values):
        q = pin.neutral(model)
        for j, v in zip(joint_names, values):
            q[model.joints[model.getJointId(j)].idx_q] = v
        pin.framesForwardKinematics(model, data, q)
        return data.oMf[base].inverse() * data.oMf[frame]
    return tip


def write_two_task_problem(folder: pathlib.Path, optimizer: str = '{"method": "pi2", "updates": 3, "rollouts": 4, "repetitions": 2, "noise_variance": 0.001}') -> pathlib.Path:
    """A small two-task problem on the 5-joint test arm, demonstrations made by FK; returns the schedule path."""
    import numpy as np

    import taskseq

    urdf = ROOT / "tests" / "fixtures" / "arm5.urdf"
    (folder / "arm5.urdf").write_text(urdf.read_text())
    robot = taskseq.Robot.from_urdf(urdf, "base", "tool")
    header = "t,x,y,z," + ",".join(robot.joint_names)
    for task, duration, posture, amp in [("reach", 4.0, [0.2, 0.5, 0.9, 0.3, 0.4], 0.3), ("wipe", 2.0, [0.5, 0.9, 0.4, -0.5, 1.0], 0.15)]:
        (folder / "demos" / task).mkdir(parents=True, exist_ok=True)
        for m in range(4):
            t = np.arange(0.0, duration + 1e-9, 0.02)
            u = np.sin(np.pi * t / duration * (1 if task == "reach" else 4) + 0.05 * m)
            q = np.array(posture)[None, :] + amp * (1 + 0.05 * m) * u[:, None] * np.array([1.0, 0.3, -0.5, 0.1, 0.2])[None, :]
            x = robot.fk_batch(q)
            rows = np.column_stack([t, x, q])
            np.savetxt(folder / "demos" / task / f"demo_{m}.csv", rows, delimiter=",", header=header, comments="", fmt="%.17g")
    schedule = folder / "schedule.json"
    schedule.write_text(
        '{"robot": {"urdf": "arm5.urdf", "base": "base", "tip": "tool"}, "time": {"duration": 4.0, "dt": 0.01},'
        ' "tasks": [{"name": "reach", "demos": ["demos/reach/*.csv"], "gmm": {"components": 4}},'
        ' {"name": "wipe", "demos": ["demos/wipe/*.csv"], "start": 1.0, "gmm": {"components": 3}}],'
        ' "activation": {"keyframes": {"reach": [[0, 1], [0.8, 1], [1.4, 0], [2.6, 0], [3.2, 1], [4, 1]],'
        ' "wipe": [[0, 0], [0.8, 0], [1.4, 1], [2.6, 1], [3.2, 0], [4, 0]]}},'
        f' "optimizer": {optimizer}}}'
    )
    return schedule
