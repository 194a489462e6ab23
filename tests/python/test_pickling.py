"""Robot, GaussianMixture, PlanResult and TaskseqError cross process boundaries: pickle, deepcopy, and a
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


ASSETS = ICUB_URDF.parent
ARRAYS = ["t", "q", "x", "x_ref", "x_ref_cov", "q_ik", "activations", "cost_history", "theta", "x_quat",
          "x_ref_quat", "x_ref_pose_cov"]


def _plan_in_worker(schedule):
    return taskseq.plan(schedule, threads=1)


def assert_same_plan(a, b, tmp_path):
    for name in ARRAYS:
        x, y = getattr(a, name), getattr(b, name)
        if x is None:
            assert y is None, name
            continue
        np.testing.assert_array_equal(x, y, err_msg=name)  # NaN equal to NaN, bits otherwise
        assert not y.flags.writeable, name
    assert a.summary() == b.summary()
    assert (a.space, a.joint_names, a.task_names) == (b.space, b.joint_names, b.task_names)
    ra, rb = a.task_references(), b.task_references()
    assert ra.keys() == rb.keys()
    for task in ra:
        for key in ra[task]:
            np.testing.assert_array_equal(ra[task][key], rb[task][key], err_msg=f"{task}.{key}")
    # The log needs everything else (demonstrations, models, chain): byte-identical files.
    for i, r in enumerate([a, b]):
        r.write_mcap(tmp_path / f"{i}.mcap")
        r.write_csv(tmp_path / f"{i}.csv")
    assert (tmp_path / "0.mcap").read_bytes() == (tmp_path / "1.mcap").read_bytes()
    assert (tmp_path / "0.csv").read_bytes() == (tmp_path / "1.csv").read_bytes()


@pytest.mark.parametrize("schedule", ["pick_and_clean_paper.json", "reach_and_place.json", "pour_and_wipe.json"])
def test_plan_results_pickle_and_deep_copy_bit_exact(schedule, tmp_path):
    r = taskseq.plan(ASSETS / schedule, threads=2)
    assert_same_plan(r, pickle.loads(pickle.dumps(r)), tmp_path)
    assert_same_plan(r, copy.deepcopy(r), tmp_path)


def _use_in_worker(r):
    return r, r.summary()["cost_final"], float(r.q.sum())


def test_plan_results_cross_a_spawn_pool_and_joblib(tmp_path):
    import joblib

    from taskseq._sweep import TIMING_COLUMNS

    schedule = str(ASSETS / "pick_and_clean_paper.json")
    local = taskseq.plan(schedule, threads=1)
    with mp.get_context("spawn").Pool(2) as pool:
        # There and back: the worker unpickles the parent's result, uses it and returns it.
        back, cost, qsum = pool.map(_use_in_worker, [local])[0]
        assert (cost, qsum) == (local.cost_final, float(local.q.sum()))
        assert_same_plan(local, back, tmp_path)
        # A result made in the worker: the same plan (only its wall times differ).
        made = pool.map(_plan_in_worker, [schedule])[0]
    np.testing.assert_array_equal(made.q, local.q)
    strip = lambda s: {k: v for k, v in s.items() if k not in TIMING_COLUMNS and k != "timings"}
    assert strip(made.summary()) == strip(local.summary())
    for r, cost, _ in joblib.Parallel(n_jobs=2, backend="loky")(joblib.delayed(_use_in_worker)(local) for _ in range(2)):
        assert cost == local.cost_final
        assert_same_plan(local, r, tmp_path)


def test_a_corrupt_plan_pickle_is_a_clear_error():
    r = taskseq.plan(ASSETS / "pick_and_clean_paper.json", threads=2)
    rebuild, (data,) = r._inner.__reduce__()
    with pytest.raises(ValueError, match="not a pickled taskseq PlanResult"):
        rebuild(data[: len(data) // 2])
