"""Robot, GaussianMixture and TaskseqError cross process boundaries: pickle, deepcopy, and a
spawn-started multiprocessing Pool (what joblib/loky and Ray also rely on)."""

import copy
import multiprocessing as mp
import pickle

import numpy as np
import pytest

import taskseq
from conftest import ICUB_URDF


def _fk_in_worker(robot_and_q):
    robot, q = robot_and_q
    return robot, robot.fk(q)[0]


def _fails_in_worker(path):
    taskseq.Robot.from_urdf(path, "root_link", "no_such_link")


def test_robot_pickles_and_deep_copies_with_its_options():
    robot = taskseq.Robot.from_urdf(ICUB_URDF, "root_link", "r_hand",
                                    joints=["r_shoulder_pitch", "r_shoulder_roll", "r_shoulder_yaw", "r_elbow"],
                                    locked={"torso_pitch": 0.2})
    q = np.array([0.1, 0.4, -0.2, 0.9])
    for other in [pickle.loads(pickle.dumps(robot)), copy.deepcopy(robot)]:
        assert other.joint_names == robot.joint_names
        p0, r0 = robot.fk(q)
        p1, r1 = other.fk(q)
        np.testing.assert_array_equal(p0, p1)
        np.testing.assert_array_equal(r0, r1)


def test_gaussian_mixture_pickles_fitted():
    rng = np.random.default_rng(0)
    X = np.column_stack([np.linspace(0, 1, 300), rng.normal(size=(300, 2))])
    gm = taskseq.GaussianMixture(3, init_params="time").fit(X)
    other = pickle.loads(pickle.dumps(gm))
    np.testing.assert_array_equal(other.score_samples(X), gm.score_samples(X))


def test_robots_and_errors_cross_a_spawn_pool():
    robot = taskseq.Robot.from_urdf(ICUB_URDF, "root_link", "r_hand")
    q = np.linspace(-0.3, 0.3, robot.dof)
    with mp.get_context("spawn").Pool(2) as pool:
        back, p = pool.map(_fk_in_worker, [(robot, q)])[0]
        np.testing.assert_array_equal(p, robot.fk(q)[0])
        np.testing.assert_array_equal(back.fk(q)[0], p)
        with pytest.raises(taskseq.TaskseqError, match="unknown tip link 'no_such_link'"):
            pool.apply(_fails_in_worker, (str(ICUB_URDF),))
    err = pickle.loads(pickle.dumps(taskseq.TaskseqError("x: bad")))
    assert isinstance(err, taskseq.TaskseqError) and str(err) == "x: bad"
