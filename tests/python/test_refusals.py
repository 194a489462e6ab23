"""The Python API refuses what cannot be right (issue #38): non-numeric arrays, overrides of the
wrong shape, NaN and infinity in dict schedules and sweeps (named by where they are), malformed
sweep grids and keys (before the first plan), resampling that makes no demonstration or more
than memory holds, damaged recordings; numpy arrays and scalars are accepted where lists are."""

import json
import warnings

import numpy as np
import pytest

import taskseq
from conftest import ROOT, write_two_task_problem

ARM = ROOT / "tests" / "fixtures" / "arm5.urdf"


@pytest.fixture
def problem(tmp_path):
    return write_two_task_problem(tmp_path, '{"method": "pi2", "updates": 1, "rollouts": 2, "repetitions": 1}')


@pytest.fixture(scope="module")
def robot():
    return taskseq.Robot.from_urdf(ARM, "base", "tool")


@pytest.mark.parametrize("q", [["0.1"] * 5, np.array(["0.1"] * 5), [0.1, 0.2, "0.3", 0.4, 0.5], [b"1"] * 5,
                               np.array([1j] * 5), [None] * 5, [object()] * 5])
def test_robot_refuses_what_is_not_numbers(robot, q):
    for call in (robot.fk, robot.jacobian):
        with pytest.raises(ValueError, match=r"^q: cannot convert to a float64 array \(expected numbers"):
            call(q)
    with pytest.raises(ValueError, match=r"^Q: cannot convert to a float64 array \(expected numbers"):
        robot.fk_batch([q, q])


def test_numbers_of_every_numeric_kind_are_still_accepted(robot):
    ref = robot.fk(np.full(5, 0.1))[0]
    for q in ([0.1] * 5, np.full(5, 0.1, dtype=np.float32).astype(np.float64), [np.float64(0.1)] * 5, (0.1,) * 5):
        np.testing.assert_allclose(robot.fk(q)[0], ref, atol=1e-7)
    np.testing.assert_array_equal(robot.fk([0, 0, 0, 0, 0])[0], robot.fk(np.zeros(5))[0])
    np.testing.assert_array_equal(robot.fk([True, False, 0, 0, 0])[0], robot.fk([1.0, 0, 0, 0, 0])[0])
    with pytest.raises(ValueError, match=r"^Q: cannot convert to a float64 array \(expected numbers"):
        taskseq.demos_from_joints(robot, [0.0, 1.0], [["0.1"] * 5] * 2)
    with pytest.raises(ValueError, match=r"^reference: cannot convert to a float64 array \(expected numbers"):
        taskseq.align_dtw([["a"]], [[1.0]])


@pytest.mark.parametrize("via,needle", [
    ({"reach": {"t": 2.0, "position": [0.3, 0.1, 0.5], "std": 0.01}}, r"via\['reach'\]: expected a list of via-point dicts.*got dict"),
    ({"reach": "x"}, r"via\['reach'\]: expected a list"),
    ({"reach": [[2.0, 0.3, 0.1, 0.5]]}, r"via\['reach'\]\[0\]: expected a dict"),
    ({"reach": [{"t": 2.0, "position": [0.3, 0.1], "std": 0.01}]}, r"via\['reach'\]\[0\]\['position'\]: expected an array of shape \(3\)"),
    ({"reach": [{"t": 2.0, "position": [0.3, 0.1, 0.5], "orientation": [0, 0, 1], "std": 0.01}]}, r"\['orientation'\]: expected an array of shape \(4,\)"),
    ({"reach": [{"t": float("nan"), "position": [0.3, 0.1, 0.5], "std": 0.01}]}, r"via\['reach'\]\[0\]\['t'\] is nan"),
    ({"reach": [{"t": 2.0, "position": [0.3, np.inf, 0.5], "std": 0.01}]}, r"\['position'\]: value inf at index \(1,\)"),
    ({"reach": [{"t": 2.0, "position": ["0.3", 0.1, 0.5], "std": 0.01}]}, r"\['position'\]: cannot convert to a float64 array \(expected numbers"),
])
def test_via_of_the_wrong_shape_names_the_argument_and_the_shape(problem, via, needle):
    with pytest.raises(ValueError, match=needle):
        taskseq.plan(problem, via=via)


@pytest.mark.parametrize("frames,needle", [
    ({"reach": [0.1, 0.2, 0.3]}, r"frames_at_plan\['reach'\]: expected a dict \{frame"),
    ({"reach": {"cup": [0.1, 0.2]}}, r"frames_at_plan\['reach'\]\['cup'\]: expected an array of shape \(3\)"),
    ({"reach": {"cup": {"position": [0.1, 0.2, 0.3], "orientation": [0, 0, 0, 1, 0]}}}, r"\['cup'\]\['orientation'\]"),
    ({"reach": {"cup": {"position": [0.1, 0.2, 0.3], "rotation": [0, 0, 0, 1]}}}, r"\['cup'\]: unknown key 'rotation'"),
    ({"reach": {"cup": {"position": [0.1, float("nan"), 0.3]}}}, r"\['cup'\]\['position'\]: value nan"),
])
def test_frames_at_plan_of_the_wrong_shape_names_the_argument(problem, frames, needle):
    with pytest.raises(ValueError, match=needle):
        taskseq.plan(problem, frames_at_plan=frames)


def test_nan_and_inf_in_a_dict_schedule_name_the_field(problem):
    cfg = json.loads(problem.read_text())
    for path, value, needle in [
        (("time", "dt"), float("nan"), r"^schedule: time\.dt is nan, not a finite number"),
        (("optimizer", "noise_variance"), float("inf"), r"^schedule: optimizer\.noise_variance is inf"),
        (("activation", "keyframes", "wipe"), [[0, 0], [1.4, np.nan]], r"^schedule: activation\.keyframes\.wipe\[1\]\[1\] is nan"),
    ]:
        c = json.loads(json.dumps(cfg))
        target = c
        for k in path[:-1]:
            target = target[k]
        target[path[-1]] = value
        with pytest.raises(ValueError, match=needle):
            taskseq.plan(c)
    # numpy values in a dict schedule are plain numbers.
    c = json.loads(json.dumps(cfg))
    c["optimizer"]["seed"] = np.int64(3)
    c["time"]["dt"] = np.float64(0.01)
    c["robot"]["urdf"] = str(problem.parent / "arm5.urdf")
    for task in c["tasks"]:
        task["demos"] = [str(problem.parent / d) for d in task["demos"]]
    assert taskseq.plan(c).summary()["seed"] == 3


def test_sweeps_refuse_malformed_grids_and_keys_before_planning(problem, tmp_path):
    cases = [
        ([], taskseq.TaskseqError, "variants: is empty"),
        ({}, taskseq.TaskseqError, "grid: is empty"),
        ({"optimizer.seed": 3}, taskseq.TaskseqError, r"grid\.optimizer\.seed: is a number, not a list of values"),
        ({"optimizer.seedd": [1]}, taskseq.TaskseqError, r"optimizer\.seedd = 1: .*unknown field `seedd`"),
        ({"optimizer.seed": [0, "x"]}, taskseq.TaskseqError, r"optimizer\.seed = \"x\": .*invalid type"),
        ({"optimizer.noise_variance": [0.01, float("nan")]}, ValueError, r"^variants: optimizer\.noise_variance\[1\] is nan"),
        ([{"optimizer.seed": 1}, {"optimizer.seed": np.inf}], ValueError, r"^variants: \[1\]\.optimizer\.seed is inf"),
        ({"optimizer.seed": np.array(["a", "b"])}, taskseq.TaskseqError, r"optimizer\.seed = \"a\": .*invalid type: string"),
        ({"optimizer.seed": np.array([1j])}, ValueError, r"variants: optimizer\.seed\[0\]: a complex is not a JSON value"),
        ("optimizer.seed", ValueError, "variants: expected a grid dict"),
    ]
    for variants, error, needle in cases:
        out = tmp_path / "out"
        with pytest.raises(error, match=needle):
            taskseq.sweep(problem, variants, out=out)
        assert not out.exists(), variants
    with pytest.raises(ValueError, match=r"retries: must be an integer >= 0, got -1"):
        taskseq.sweep(problem, {"optimizer.seed": [0]}, retries=-1)
    # An out whose results table would replace the schedule.
    schedule = problem.parent / "results.json"
    schedule.write_text(problem.read_text())
    with pytest.raises(ValueError, match=r"out: .*results\.json is the input"):
        taskseq.sweep(schedule, {"optimizer.seed": [0]}, out=problem.parent)
    assert schedule.read_text() == problem.read_text()
    assert not (problem.parent / "variants").exists()


def test_sweep_axes_may_be_numpy_arrays_and_values_numpy_scalars(problem):
    as_lists = taskseq.sweep(problem, {"optimizer.seed": [0, 1], "optimizer.noise_variance": [0.001]})
    as_numpy = taskseq.sweep(problem, {"optimizer.seed": np.arange(2), "optimizer.noise_variance": np.array([0.001])})
    scalars = taskseq.sweep(problem, [{"optimizer.seed": np.int64(s), "optimizer.noise_variance": np.float64(0.001)} for s in (0, 1)])
    for df in (as_numpy, scalars):
        assert df["error"].isna().all(), df["error"].tolist()
        assert list(df["variant"]) == list(as_lists["variant"])
        np.testing.assert_array_equal(df["cost_final"], as_lists["cost_final"])


def test_demos_from_joints_refuses_rates_and_windows_that_cannot_be_right(robot):
    t = np.arange(0, 10.0 + 1e-9, 0.02)
    Q = 0.3 + 0.2 * np.sin(t)[:, None] * np.ones((1, 5))
    with pytest.raises(taskseq.TaskseqError, match=r"rate 1e12 Hz makes .* GB, more than"):
        taskseq.demos_from_joints(robot, t, Q, rate=1e12)
    with pytest.raises(taskseq.TaskseqError, match=r"rate 1e-9 Hz gives 1 sample .* at least 2"):
        taskseq.demos_from_joints(robot, t, Q, rate=1e-9)
    for kwargs, needle in [
        ({"rate": 0.0}, r"^rate: must be a finite number of Hz > 0, got 0"),
        ({"rate": float("nan")}, r"^rate: .*got NaN"),
        ({"segments": [(0, 3), (2, 5)]}, r"^segments: segments 0 \(0:3\) and 1 \(2:5\) overlap"),
        ({"segments": [(float("nan"), 2)]}, r"^segments: segment 0 \(NaN:2\).*finite"),
        ({"at_rest": True, "rest_speed": -1.0}, r"^rest_speed: .*got -1"),
        ({"at_rest": True, "rest_duration": 0.0}, r"^rest_duration: .*got 0"),
    ]:
        with pytest.raises(ValueError, match=needle):
            taskseq.demos_from_joints(robot, t, Q, **kwargs)
    with pytest.warns(UserWarning, match=r"segment 0 \(-5:2\) reaches past the recording \(0 to 10 s\): kept 0:2"):
        (demo,) = taskseq.demos_from_joints(robot, t, Q, segments=[(-5.0, 2.0)])
    assert len(demo[0]) == 201
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert len(taskseq.demos_from_joints(robot, t, Q, segments=[(0.0, 3.0), (3.0, 5.0)])) == 2


def test_damaged_recordings_are_reported_with_what_is_intact(tmp_path, problem):
    plan = taskseq.plan(problem)
    log = tmp_path / "plan.mcap"
    plan.write_mcap(log)
    data = log.read_bytes()
    assert taskseq.read_joint_states(log)[0].size > 0
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(taskseq.TaskseqError, match=r"cut\.mcap: truncated or corrupt: truncated: the file ends at byte"):
        taskseq.read_joint_states(cut)
    flipped = bytearray(data)
    for i in range(len(data) // 3, len(data) // 3 + 200):
        flipped[i] ^= 0x5A
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(bytes(flipped))
    with pytest.raises(taskseq.TaskseqError, match=r"flipped\.mcap: truncated or corrupt: .*(CRC|cannot be read)"):
        taskseq.read_joint_states(bad)
