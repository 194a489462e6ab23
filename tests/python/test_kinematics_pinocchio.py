"""Forward kinematics and Jacobians against Pinocchio on the real iCub and the Franka Panda, to 1e-10."""

import numpy as np
import pinocchio as pin
import pytest

import taskseq
from conftest import ICUB_URDF, panda_urdf

CHAINS = [
    ("icub_right_arm_torso", lambda: ICUB_URDF, "root_link", "r_hand", 10),
    ("icub_right_arm_from_chest", lambda: ICUB_URDF, "chest", "r_hand", 7),
    ("icub_left_arm_torso", lambda: ICUB_URDF, "root_link", "l_hand", 10),
    ("panda", panda_urdf, "panda_link0", "panda_link8", 7),
]


def pin_reference(model, data, q_full, base, tip):
    """Tip pose and Jacobian expressed in the base frame, from Pinocchio's world-frame results."""
    pin.forwardKinematics(model, data, q_full)
    pin.updateFramePlacements(model, data)
    fb, ft = model.getFrameId(base), model.getFrameId(tip)
    ob, ot = data.oMf[fb], data.oMf[ft]
    r_b = ob.rotation
    pos = r_b.T @ (ot.translation - ob.translation)
    rot = r_b.T @ ot.rotation
    j = pin.computeFrameJacobian(model, data, q_full, ft, pin.LOCAL_WORLD_ALIGNED)
    j_base = np.vstack([r_b.T @ j[:3], r_b.T @ j[3:]])
    return pos, rot, j_base


@pytest.mark.parametrize("name,urdf,base,tip,dof", CHAINS, ids=[c[0] for c in CHAINS])
def test_fk_and_jacobians_match_pinocchio(name, urdf, base, tip, dof):
    path = urdf()
    robot = taskseq.Robot.from_urdf(path, base, tip)
    assert robot.dof == dof
    model = pin.buildModelFromUrdf(str(path))
    data = model.createData()
    cols = [model.joints[model.getJointId(n)].idx_v for n in robot.joint_names]
    qidx = [model.joints[model.getJointId(n)].idx_q for n in robot.joint_names]
    lo = np.where(np.isfinite(robot.lower), robot.lower, -np.pi)
    hi = np.where(np.isfinite(robot.upper), robot.upper, np.pi)
    rng = np.random.default_rng(hash(name) % 2**32)
    for _ in range(25):
        q_full = pin.randomConfiguration(model)
        q = rng.uniform(lo, hi)
        q_full[qidx] = q
        pos, rot, jac = pin_reference(model, data, q_full, base, tip)
        p, r = robot.fk(q)
        np.testing.assert_allclose(p, pos, rtol=0, atol=1e-10)
        np.testing.assert_allclose(r, rot, rtol=0, atol=1e-10)
        np.testing.assert_allclose(robot.jacobian(q), jac[:3, cols], rtol=0, atol=1e-10)
        np.testing.assert_allclose(robot.jacobian(q, full=True), jac[:, cols], rtol=0, atol=1e-10)


@pytest.mark.parametrize("name,urdf,base,tip,dof", CHAINS, ids=[c[0] for c in CHAINS])
def test_jacobian_matches_central_differences_of_fk(name, urdf, base, tip, dof):
    robot = taskseq.Robot.from_urdf(urdf(), base, tip)
    rng = np.random.default_rng(1)
    lo = np.where(np.isfinite(robot.lower), robot.lower, -np.pi)
    hi = np.where(np.isfinite(robot.upper), robot.upper, np.pi)
    q = rng.uniform(lo, hi)
    h = 1e-6
    num = np.column_stack([(robot.fk(q + h * e)[0] - robot.fk(q - h * e)[0]) / (2 * h) for e in np.eye(robot.dof)])
    np.testing.assert_allclose(robot.jacobian(q), num, rtol=0, atol=1e-8)


def test_batched_calls_equal_single_calls():
    robot = taskseq.Robot.from_urdf(ICUB_URDF, "root_link", "r_hand")
    rng = np.random.default_rng(2)
    Q = rng.uniform(robot.lower, robot.upper, (50, robot.dof))
    P = robot.fk_batch(Q)
    J = robot.jacobian_batch(Q)
    JF = robot.jacobian_batch(Q, full=True)
    for i in range(50):
        np.testing.assert_array_equal(P[i], robot.fk(Q[i])[0])
        np.testing.assert_array_equal(J[i], robot.jacobian(Q[i]))
        np.testing.assert_array_equal(JF[i], robot.jacobian(Q[i], full=True))


def test_icub_chain_has_the_expected_joints_and_limits():
    robot = taskseq.Robot.from_urdf(ICUB_URDF, "root_link", "r_hand")
    assert robot.joint_names == ["torso_pitch", "torso_roll", "torso_yaw", "r_shoulder_pitch", "r_shoulder_roll",
                                 "r_shoulder_yaw", "r_elbow", "r_wrist_prosup", "r_wrist_pitch", "r_wrist_yaw"]
    assert np.all(robot.lower < robot.upper)


def test_locked_torso_equals_the_full_chain_at_those_values():
    full = taskseq.Robot.from_urdf(ICUB_URDF, "root_link", "r_hand")
    arm = full.joint_names[3:]
    locked = {"torso_pitch": 0.1, "torso_roll": -0.05, "torso_yaw": 0.2}
    sub = taskseq.Robot.from_urdf(ICUB_URDF, "root_link", "r_hand", joints=arm, locked=locked)
    q = np.full(7, 0.1)
    np.testing.assert_allclose(sub.fk(q)[0], full.fk(np.r_[0.1, -0.05, 0.2, q])[0], atol=1e-14)
    np.testing.assert_allclose(sub.jacobian(q), full.jacobian(np.r_[0.1, -0.05, 0.2, q])[:, 3:], atol=1e-14)


def test_fk_jacobian_batch_is_fk_and_the_full_jacobian_in_one_pass():
    import taskseq

    robot = taskseq.Robot.from_urdf(ICUB_URDF, "root_link", "r_hand")
    Q = np.random.default_rng(5).uniform(-0.5, 0.5, size=(40, robot.dof))
    p, R, J = robot.fk_jacobian_batch(Q)
    assert p.shape == (40, 3) and R.shape == (40, 3, 3) and J.shape == (40, 6, robot.dof)
    np.testing.assert_array_equal(p, robot.fk_batch(Q))
    np.testing.assert_array_equal(J, robot.jacobian_batch(Q, full=True))
    for i in range(0, 40, 7):
        np.testing.assert_array_equal(R[i], robot.fk(Q[i])[1])


def test_dataframes_are_matched_to_joint_names_by_column():
    import pandas as pd

    import taskseq

    robot = taskseq.Robot.from_urdf(ICUB_URDF, "root_link", "r_hand")
    Q = np.random.default_rng(6).uniform(-0.5, 0.5, size=(10, robot.dof))
    names = robot.joint_names
    shuffled = pd.DataFrame(Q, columns=names)[names[::-1]].assign(extra=1.0)
    np.testing.assert_array_equal(robot.fk_batch(shuffled), robot.fk_batch(Q))
    np.testing.assert_array_equal(robot.fk_jacobian_batch(shuffled)[2], robot.fk_jacobian_batch(Q)[2])
    with pytest.raises(ValueError, match=f"lacks the joint column\\(s\\) \\['{names[0]}'\\]"):
        robot.fk_batch(shuffled.drop(columns=[names[0]]))
