"""taskseq.plan and PlanResult: parity with the CLI, dict schedules, errors, threads."""

import json
import subprocess
import threading

import numpy as np
import pytest

import taskseq
from conftest import ROOT, taskseq_bin, write_two_task_problem

ICUB = ROOT / "assets" / "icub" / "pick_and_clean.json"
ICUB_PAPER = ROOT / "assets" / "icub" / "pick_and_clean_paper.json"
WALL_CLOCK = {"elapsed_s", "timings"}


@pytest.fixture(scope="module")
def cli_icub(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "out"
    run = subprocess.run([str(taskseq_bin()), "plan", "--schedule", str(ICUB), "--out", str(out), "--threads", "2", "--seed", "4", "--json", "-q"],
                         capture_output=True, text=True, check=False)
    assert run.returncode == 0, run.stderr
    return out, json.loads(run.stdout)


def test_plan_on_the_shipped_example_gives_the_cli_summary_and_files(cli_icub, tmp_path):
    out, cli = cli_icub
    r = taskseq.plan(ICUB, threads=2, seed=4)
    ours = r.summary()
    assert {k: v for k, v in ours.items() if k not in WALL_CLOCK} == {k: v for k, v in cli.items() if k not in WALL_CLOCK}
    r.write_csv(tmp_path / "t.csv")
    assert (tmp_path / "t.csv").read_text() == (out / "trajectory.csv").read_text()
    r.write_mcap(tmp_path / "p.mcap")
    assert (tmp_path / "p.mcap").read_bytes() == (out / "plan.mcap").read_bytes()


def test_plan_result_arrays_have_documented_shapes():
    r = taskseq.plan(ICUB_PAPER, threads=1, seed=0)
    n, d = len(r.t), len(r.joint_names)
    assert (n, d) == (1501, 10)
    assert r.q.shape == r.q_ik.shape == (n, d)
    assert r.x.shape == r.x_ref.shape == (n, 3)
    assert r.x_ref_cov.shape == (n, 3, 3)
    assert r.activations.shape == (n, 2)
    np.testing.assert_allclose(r.activations.sum(axis=1), 1.0, atol=1e-15)
    assert r.cost_history.shape == (5, 21)
    assert r.cost_history[0, 0] == r.cost_initial
    # Paper-mode PI² with seed 0 finds one better Theta (after the first update of repetition 3).
    assert r.cost_final < r.cost_initial
    assert r.cost_final == r.cost_history.min()
    assert r.tracking_error_max < 0.005
    assert r.theta.shape == (10, d)
    robot = taskseq.Robot.from_urdf(ROOT / "assets" / "icub" / "model.urdf", "root_link", "r_hand")
    np.testing.assert_allclose(robot.fk_batch(r.q), r.x, atol=1e-12)
    refs = r.task_references()
    assert set(refs) == {"pick_and_place", "cleaning"}
    assert refs["cleaning"]["q_cov"].shape == (n, d, d)


def test_dict_schedules_resolve_paths_against_the_current_directory(tmp_path, monkeypatch):
    schedule = write_two_task_problem(tmp_path)
    cfg = json.loads(schedule.read_text())
    monkeypatch.chdir(tmp_path)
    a = taskseq.plan(cfg, threads=1)
    b = taskseq.plan(schedule, threads=2)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.cost_history, b.cost_history)


def test_two_python_threads_plan_at_once_and_agree_with_sequential_runs(tmp_path):
    schedule = write_two_task_problem(tmp_path)
    expected = [taskseq.plan(schedule, threads=1, seed=s).q for s in (1, 2)]
    results = {}

    def run(s):
        results[s] = taskseq.plan(schedule, threads=1, seed=s).q

    threads = [threading.Thread(target=run, args=(s,)) for s in (1, 2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    np.testing.assert_array_equal(results[1], expected[0])
    np.testing.assert_array_equal(results[2], expected[1])
    assert not np.array_equal(expected[0], expected[1])


def test_bad_schedules_raise_taskseq_error_naming_the_field(tmp_path):
    schedule = write_two_task_problem(tmp_path)
    cfg = json.loads(schedule.read_text())
    cfg["optimizer"]["rollouts"] = 0
    with pytest.raises(taskseq.TaskseqError, match="optimizer.rollouts"):
        taskseq.plan({**cfg, "robot": {**cfg["robot"], "urdf": str(tmp_path / "arm5.urdf")}})
    cfg["optimizer"]["rollouts"] = 3
    cfg["colour"] = "red"
    with pytest.raises(taskseq.TaskseqError, match="unknown field `colour`"):
        taskseq.plan(cfg)
    assert issubclass(taskseq.TaskseqError, ValueError)
    with pytest.raises(ValueError, match="threads"):
        taskseq.plan(schedule, threads=0)
    with pytest.raises(ValueError, match="expected a path or a dict"):
        taskseq.plan(42)
    with pytest.raises(FileNotFoundError):
        taskseq.plan(tmp_path / "absent.json")


def test_array_arguments_are_validated_with_clear_messages():
    # GaussianMixture validates X with scikit-learn's own messages (test_sklearn_estimator.py).
    with pytest.raises(ValueError, match=r"Expected a 2-dimensional container but got <class 'list'> instead|Expected 2D array, got 1D array"):
        taskseq.GaussianMixture(2).fit([1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="Input X contains NaN"):
        taskseq.GaussianMixture(1).fit([[0.0, 1.0], [np.nan, 2.0], [1.0, 1.0]])
    with pytest.raises(ValueError, match="only 'full' is supported"):
        taskseq.GaussianMixture(2, covariance_type="diag").fit(np.zeros((10, 2)))
    with pytest.raises(ValueError, match="Expected n_samples >= n_components but got n_components = 5, n_samples = 3"):
        taskseq.GaussianMixture(5).fit(np.random.default_rng(0).normal(size=(3, 2)))
    robot = taskseq.Robot.from_urdf(ROOT / "tests" / "fixtures" / "arm5.urdf", "base", "tool")
    with pytest.raises(ValueError, match=r"q: expected an array of shape \(5\)"):
        robot.fk([0.0, 1.0])
    with pytest.raises(ValueError, match=r"Q: expected an array of shape \(n, 5\)"):
        robot.jacobian_batch(np.zeros((4, 3)))
    with pytest.raises(taskseq.TaskseqError, match="unknown tip link 'tol'"):
        taskseq.Robot.from_urdf(ROOT / "tests" / "fixtures" / "arm5.urdf", "base", "tol")
    with pytest.raises(ValueError, match="weights"):
        taskseq.gaussian_product(np.zeros((2, 3, 1)), np.ones((2, 3, 1, 1)), np.zeros((2, 4)))
    with pytest.raises(taskseq.TaskseqError, match="every weight is 0"):
        taskseq.gaussian_product(np.zeros((2, 1, 1)), np.ones((2, 1, 1, 1)), np.zeros((2, 1)))


def test_blending_and_kl_primitives_match_the_analytic_cases():
    mean, cov = taskseq.gaussian_product([[[0.0]], [[2.0]]], [[[[1.0]]], [[[3.0]]]], [[0.5], [0.5]])
    assert abs(mean[0, 0] - 0.5) < 1e-12 and abs(cov[0, 0, 0] - 1.5) < 1e-12
    assert abs(taskseq.kl_gaussian([0.0], [[1.0]], [1.0], [[2.0]]) - 0.5 * np.log(2)) < 1e-12
    d = taskseq.kl_variational([0.5, 0.5], [[-1.0], [1.0]], [[[1.0]], [[1.0]]], [0.0], [[2.0]])
    assert abs(d - (0.5 * np.log(2) + np.log(0.5 + 0.5 * np.exp(-2)))) < 1e-12


@pytest.mark.parametrize("method", ["pi2-cma", "cmaes", "lbfgs"])
def test_every_optimizer_runs_from_python_within_its_budget(tmp_path, method):
    schedule = write_two_task_problem(tmp_path, '{"method": "%s", "updates": 20, "rollouts": 4, "repetitions": 1, "noise_variance": 0.001, "max_evaluations": 12}' % method)
    r = taskseq.plan(schedule, threads=2)
    s = r.summary()
    assert s["optimizer_method"] == method
    assert s["evaluations"] <= 12
    assert r.cost_final < r.cost_initial, (r.cost_final, r.cost_initial)
    assert abs(s["kl_final"] + s["limit_penalty_final"] - r.cost_final) <= 1e-9 * abs(r.cost_final)


def test_plan_result_arrays_are_built_once_and_read_only():
    r = taskseq.plan(ICUB_PAPER, threads=1, seed=0)
    assert r.q is r.q and r.activations is r.activations
    with pytest.raises(ValueError, match="read-only"):
        r.q[0, 0] = 1.0
    copy = r.q.copy()
    copy[0, 0] = 1.0
    assert r.q[0, 0] != 1.0


def test_every_public_function_has_a_numpydoc_docstring():
    import inspect

    missing = []
    for name in taskseq.__all__:
        obj = getattr(taskseq, name)
        if isinstance(obj, type) and issubclass(obj, BaseException) or not callable(obj):
            continue
        members = [(name, obj)] if not inspect.isclass(obj) else [
            (f"{name}.{m}", getattr(obj, m)) for m in dir(obj)
            if not m.startswith("_") and callable(getattr(obj, m, None))]
        for qual, f in members:
            doc = inspect.getdoc(f) or ""
            if "Parameters\n----------" not in doc and "Returns\n-------" not in doc:
                missing.append(qual)
    assert not missing, f"no numpydoc Parameters/Returns section: {missing}"
