"""Bad input through the Python API: each raises TaskseqError (or ValueError/OSError) naming the
file, field or value, and nothing is written."""

import json
import pathlib

import numpy as np
import pytest

import taskseq
from conftest import write_two_task_problem


@pytest.fixture
def problem(tmp_path):
    schedule = write_two_task_problem(tmp_path, '{"updates": 1, "rollouts": 2, "repetitions": 1}')
    return tmp_path, schedule


def edit_schedule(schedule, fn):
    cfg = json.loads(schedule.read_text())
    fn(cfg)
    schedule.write_text(json.dumps(cfg))


def edit_demo(folder, rel, fn):
    p = folder / "demos" / rel
    p.write_text(fn(p.read_text()))


def set_cell(text, line, col, value):
    """Replaces cell `col` (0-based) on line `line` (1-based)."""
    lines = text.splitlines()
    cells = lines[line - 1].split(",")
    cells[col] = value
    lines[line - 1] = ",".join(cells)
    return "\n".join(lines) + "\n"


CASES = [
    ("dt <= 0", lambda f, s: edit_schedule(s, lambda c: c["time"].update(dt=-0.01)), "time.dt"),
    ("negative activation", lambda f, s: edit_schedule(s, lambda c: c["activation"]["keyframes"]["wipe"].__setitem__(0, [0, -2])), "negative"),
    ("activation zero everywhere", lambda f, s: edit_schedule(s, lambda c: c["activation"]["keyframes"].update(reach=[[0, 0]], wipe=[[0, 0]])), "every task's activation is 0"),
    ("unknown joint in ik.initial", lambda f, s: edit_schedule(s, lambda c: c.setdefault("ik", {}).update(initial={"yawn": 0.0})), "ik.initial.yawn"),
    ("zero updates", lambda f, s: edit_schedule(s, lambda c: c["optimizer"].update(updates=0)), "optimizer.updates"),
    ("unknown weighting", lambda f, s: edit_schedule(s, lambda c: c["optimizer"].update(weighting="greedy")), "unknown variant `greedy`"),
    ("csv inf", lambda f, s: edit_demo(f, "reach/demo_1.csv", lambda t: set_cell(t, 7, 0, "inf")), "demo_1.csv:7:1"),
    ("csv non-numeric", lambda f, s: edit_demo(f, "wipe/demo_2.csv", lambda t: set_cell(t, 4, 2, "four")), "column 'y': 'four' is not a number"),
    ("csv missing joint column", lambda f, s: edit_demo(f, "wipe/demo_0.csv", lambda t: t.replace(",wrist", ",wrist_typo", 1)), "unknown column 'wrist_typo'"),
    ("csv empty", lambda f, s: edit_demo(f, "wipe/demo_0.csv", lambda t: ""), "empty"),
    ("urdf not xml", lambda f, s: (f / "arm5.urdf").write_text("<robot"), "malformed URDF"),
    ("urdf unknown tip", lambda f, s: edit_schedule(s, lambda c: c["robot"].update(tip="tol")), "did you mean tool"),
    ("type error deep in a schedule", lambda f, s: edit_schedule(s, lambda c: c["tasks"][1].update(gmm={"components": "5"})), 'tasks[1].gmm.components: invalid type: string "5", expected a non-negative integer'),
    ("unknown field deep in a schedule", lambda f, s: edit_schedule(s, lambda c: c["tasks"][0]["gmm"].update(component=3)), "tasks[0].gmm.component: unknown field `component`"),
    ("negative velocity limit", lambda f, s: edit_schedule(s, lambda c: c["robot"].update(velocity_limits=-2.0)), "robot.velocity_limits: must be finite and > 0, got -2"),
    ("zero acceleration limit", lambda f, s: edit_schedule(s, lambda c: c["robot"].update(acceleration_limits={"elbow": 0.0})), "robot.acceleration_limits.elbow: must be finite and > 0, got 0"),
    ("limit of a joint not in the chain", lambda f, s: edit_schedule(s, lambda c: c["robot"].update(velocity_limits={"elbw": 1.0})), "robot.velocity_limits.elbw: not an active joint"),
    ("missing demonstration files", lambda f, s: edit_schedule(s, lambda c: c["tasks"][0].update(demos=["nowhere/*.csv"])), "matches no file"),
]


@pytest.mark.parametrize("name,breaker,needle", CASES, ids=[c[0] for c in CASES])
def test_bad_plans_raise_taskseq_error_with_a_precise_message(problem, name, breaker, needle):
    folder, schedule = problem
    breaker(folder, schedule)
    before = sorted(p.name for p in folder.iterdir())
    with pytest.raises(taskseq.TaskseqError) as err:
        taskseq.plan(schedule, threads=1)
    assert needle in str(err.value)
    assert "panicked" not in str(err.value)
    assert sorted(p.name for p in folder.iterdir()) == before


def test_writing_into_an_unwritable_place_raises_oserror_and_leaves_nothing(problem):
    folder, schedule = problem
    r = taskseq.plan(schedule, threads=1)
    (folder / "file").write_text("x")
    with pytest.raises(OSError, match="file/plan.mcap"):
        r.write_mcap(folder / "file" / "plan.mcap")
    with pytest.raises(OSError):
        r.write_csv(folder / "file" / "t.csv")
    assert not any(".tmp-" in p.name for p in folder.iterdir())


def test_non_finite_limits_are_refused_naming_the_field(problem):
    folder, schedule = problem
    cfg = json.loads(schedule.read_text())
    before = sorted(p.name for p in folder.iterdir())
    for field, value, needle in [("velocity_limits", {"elbow": float("nan")}, "robot.velocity_limits.elbow is nan"),
                                 ("acceleration_limits", float("inf"), "robot.acceleration_limits is inf")]:
        bad = json.loads(json.dumps(cfg))
        bad["robot"][field] = value
        bad["robot"]["urdf"] = str(folder / "arm5.urdf")
        with pytest.raises(ValueError, match=needle):
            taskseq.plan(bad, threads=1)
    assert sorted(p.name for p in folder.iterdir()) == before


def test_nan_never_reaches_the_core():
    with pytest.raises(ValueError, match="X_in: value inf"):
        taskseq.GaussianMixture.from_params([1.0], [[0.0, 0.0]], [np.eye(2)]).regress([0.0, np.inf])
    with pytest.raises(ValueError, match="q: value nan"):
        taskseq.Robot.from_urdf_string(open(__file__.replace("test_bad_input.py", "../fixtures/arm5.urdf")).read(), "base", "tool").fk([0, 0, np.nan, 0, 0])
    with pytest.raises(taskseq.TaskseqError, match="not positive definite"):
        taskseq.GaussianMixture.from_params([1.0], [[0.0, 0.0]], [[[1.0, 2.0], [2.0, 1.0]]])


def test_asymmetric_covariances_are_refused_not_read_by_one_triangle():
    bad = [[2.0, 0.9], [0.3, 1.0]]
    good = [[2.0, 0.3], [0.3, 1.0]]
    with pytest.raises(taskseq.TaskseqError, match=r"covariances\[0\]: is not symmetric"):
        taskseq.GaussianMixture.from_params([1.0], [[0.0, 0.0]], [bad])
    with pytest.raises(taskseq.TaskseqError, match="not symmetric"):
        taskseq.kl_gaussian([0.0, 0.0], bad, [0.0, 0.0], good)
    with pytest.raises(taskseq.TaskseqError, match=r"covariances\[1\]: is not symmetric"):
        taskseq.gaussian_product(np.zeros((2, 1, 2)), np.array([[good], [bad]]), np.full((2, 1), 0.5))
    # Rounding-level asymmetry is fine.
    near = np.array(good)
    near[0, 1] += 1e-15
    taskseq.GaussianMixture.from_params([1.0], [[0.0, 0.0]], [near]).regress([0.0])


@pytest.mark.parametrize("field,value", [("basis", {"count": 10**7}), ("rollouts", 10**9)])
def test_schedules_that_cannot_fit_in_memory_are_refused_not_aborted(problem, field, value):
    """These used to abort the interpreter (SIGABRT on a 120 GB allocation)."""
    folder, schedule = problem
    edit_schedule(schedule, lambda c: c["optimizer"].update({field: value}))
    with pytest.raises(taskseq.TaskseqError, match=rf"optimizer\.{'basis.count' if field == 'basis' else 'rollouts'}.*needs about [0-9.]+ GB.*more than the [0-9.]+ GB this machine has available"):
        taskseq.plan(schedule, threads=1)


def test_sampling_more_than_memory_holds_is_refused():
    rng = np.random.default_rng(0)
    gm = taskseq.GaussianMixture(2).fit(rng.normal(size=(200, 3)))
    with pytest.raises(ValueError, match="n_samples = 1000000000000 needs about"):
        gm.sample(10**12)


def test_fk_and_jacobian_check_their_argument_in_the_compiled_module_with_the_same_messages():
    root = pathlib.Path(__file__).resolve().parents[2]
    robot = taskseq.Robot.from_urdf(root / "assets" / "icub" / "model.urdf", "root_link", "r_hand")
    q = np.linspace(-0.2, 0.3, robot.dof)
    p, R = robot.fk(q)
    J = robot.jacobian(q, full=True)
    # Every other input form (list, float32, strided view, ints) gives the same result.
    for other in (q.tolist(), tuple(q), np.repeat(q, 2)[::2]):
        np.testing.assert_array_equal(robot.fk(other)[0], p)
        np.testing.assert_array_equal(robot.jacobian(other, full=True), J)
    q32 = q.astype(np.float32)
    np.testing.assert_array_equal(robot.fk(q32)[0], robot.fk(q32.astype(np.float64))[0])
    np.testing.assert_array_equal(robot.fk(np.zeros(robot.dof, dtype=int))[0], robot.fk(np.zeros(robot.dof))[0])
    for bad, pattern in [
        (np.zeros(3), r"q: expected an array of shape \(10\), got shape \(3,\)"),
        (np.zeros((1, 10)), r"q: expected an array of shape \(10\), got shape \(1, 10\)"),
        (np.r_[np.inf, np.zeros(9)], r"q: value inf at index \(0,\) is not finite"),
        (np.r_[np.zeros(9), -np.inf], r"q: value -inf at index \(9,\) is not finite"),
        (np.r_[np.zeros(4), np.nan, np.zeros(5)], r"q: value nan at index \(4,\) is not finite"),
        (["a"] * 10, r"q: cannot convert to a float64 array"),
    ]:
        with pytest.raises(ValueError, match=pattern):
            robot.fk(bad)
        with pytest.raises(ValueError, match=pattern):
            robot.jacobian(bad)
