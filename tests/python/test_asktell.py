"""Ask/tell on hardware (docs/METHOD.md 11.7): `taskseq.AskTell` told the in-process costs is
`taskseq.plan()` bit for bit, a state saved after update 3 goes on to the same result, the cost of
a measured trajectory is the plan's objective (against a numpy + Pinocchio peer), and the
`taskseq ask` / `taskseq tell` file protocol gives what the Python loop gives."""

import json
import subprocess
import sys

import numpy as np
import pytest

import taskseq
from conftest import ROOT, taskseq_bin
from test_frames import icub_schedule

sys.path.insert(0, str(ROOT / "benches" / "peers"))
from plan_vs_numpy import NumpyPlanner, reduced_schedule  # noqa: E402


def schedule(method="cmaes"):
    cfg = icub_schedule()
    cfg["optimizer"].update(method=method, updates=4, rollouts=5, repetitions=2, seed=3)
    return cfg


def drive(opt, until=None):
    """Tells `opt` the in-process cost of every Theta it asks, until it is done (or `until` batches)."""
    while not opt.done and (until is None or opt.batches_told < until):
        opt.tell([opt.cost(*opt.trajectory(theta)) for theta in opt.ask()])


def same_plan(a, b):
    """Two plans are the same bytes, but for wall times and thread counts."""
    for name in ("t", "q", "q_ik", "x", "x_ref", "theta", "cost_history"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name
    sa, sb = a.summary(), b.summary()
    for s in (sa, sb):
        s.pop("timings"), s.pop("threads"), s.pop("elapsed_s")
    assert sa == sb


@pytest.mark.parametrize("method", ["cmaes", "pi2"])
def test_told_in_process_it_is_plan_bit_for_bit(method):
    cfg = schedule(method)
    planned = taskseq.plan(cfg, threads=2)
    opt = taskseq.AskTell(cfg)
    assert opt.method == method and opt.n_params == planned.theta.size
    first = opt.ask()
    assert first.shape == (1, opt.n_params) and not first.any()
    drive(opt)
    assert opt.ask() is None
    told = opt.result()
    same_plan(told, planned)
    assert told.summary()["threads"] == 1
    theta, cost = opt.best
    assert theta.tobytes() == planned.theta.ravel().tobytes() and cost == planned.cost_final


def test_a_state_saved_after_update_3_goes_on_to_the_same_result(tmp_path):
    cfg = schedule()
    whole = taskseq.AskTell(cfg, seed=5)
    drive(whole)
    opt = taskseq.AskTell(cfg, seed=5)
    drive(opt, until=4)  # Theta_0, then generations 0, 1, 2: three updates done
    assert opt.update == (0, 2)
    opt.save(tmp_path / "state.json")
    del opt
    again = taskseq.AskTell.load(tmp_path / "state.json")
    assert again.batches_told == 4 and again.seed == 5
    drive(again)
    same_plan(again.result(), whole.result())
    state = json.loads((tmp_path / "state.json").read_text())
    assert state["format"] == "taskseq-asktell" and len(state["told"]) == 4


def test_the_cost_of_a_measured_trajectory_is_the_plans_objective():
    cfg = reduced_schedule()
    cfg["optimizer"].update(method="cmaes", repetitions=1, updates=2)
    r = taskseq.plan(cfg, threads=2)
    opt = taskseq.AskTell(cfg)
    # The plan's own trajectory has the plan's cost.
    assert opt.cost(r.t, r.q) == r.cost_final
    assert abs(opt.cost(r.t, r.q) - r.cost_final) <= 1e-9 * abs(r.cost_final)
    # Measured at 1 kHz (the plan's samples joined linearly): the same cost.
    t1 = np.linspace(r.t[0], r.t[-1], int(round((r.t[-1] - r.t[0]) * 1000)) + 1)
    q1 = np.stack([np.interp(t1, r.t, r.q[:, j]) for j in range(r.q.shape[1])], axis=1)
    assert abs(opt.cost(t1, q1) / r.cost_final - 1) < 1e-9
    # A trajectory no rollout produced, against the dense numpy + Pinocchio objective.
    peer = NumpyPlanner(r, cfg)
    bumped = r.q + 2e-3 * np.sin(np.linspace(0, 3, len(r.t)))[:, None] * np.linspace(1, -1, r.q.shape[1])
    bumped[0] = r.q[0]
    got, want = opt.cost(r.t, bumped), peer.path_cost(bumped)
    assert got != r.cost_final and abs(got - want) <= 1e-9 * abs(want)


def test_the_file_protocol_gives_what_the_python_loop_gives(tmp_path):
    cfg = schedule()
    cfg["optimizer"].update(updates=3, repetitions=1)
    path = tmp_path / "schedule.json"
    path.write_text(json.dumps(cfg))
    loop = taskseq.AskTell(path)
    drive(loop)
    state = tmp_path / "state"

    def cli(*args):
        run = subprocess.run([str(taskseq_bin()), *args], capture_output=True, text=True)
        assert run.returncode == 0, run.stderr
        return run

    cli("ask", "--state", str(state), "--schedule", str(path))
    peer = taskseq.AskTell.load(state / "state.json")  # the robot's side scores the CSVs in Python
    k = 0
    while (state / "batch").exists():
        batch = json.loads((state / "batch" / "batch.json").read_text())
        assert batch["batch"] == k and batch["joint_names"] == peer.joint_names
        if k % 2:
            cli("tell", "--state", str(state), "--measured", str(state / "batch"))
        else:
            costs = []
            for rollout in batch["rollouts"]:
                lines = (state / "batch" / rollout["file"]).read_text().splitlines()[1:]
                data = np.array([[float(v) for v in line.split(",")] for line in lines])
                costs.append(peer.cost(data[:, 0], data[:, 1:]))
            (tmp_path / "costs.json").write_text(json.dumps({"batch": k, "costs": costs}))
            cli("tell", "--state", str(state), str(tmp_path / "costs.json"))
        cli("ask", "--state", str(state))
        k += 1
    assert k == loop.batches_told
    summary = json.loads((state / "plan" / "summary.json").read_text())
    want = loop.result().summary()
    for s in (summary, want):
        s.pop("timings"), s.pop("threads"), s.pop("elapsed_s")
    assert summary == want
    loop.save(tmp_path / "loop.json")
    told = json.loads((state / "state.json").read_text())["told"]
    assert told == json.loads((tmp_path / "loop.json").read_text())["told"]


def test_bad_calls_raise_and_leave_it_usable(tmp_path):
    cfg = schedule()
    with pytest.raises(ValueError, match="lbfgs"):
        taskseq.AskTell(cfg, method="lbfgs")
    with pytest.raises(ValueError, match="method"):
        taskseq.AskTell(cfg, method="newton")
    opt = taskseq.AskTell(cfg, method="auto")
    assert opt.method == "cmaes"
    with pytest.raises(ValueError, match="not finished"):
        opt.result()
    with pytest.raises(ValueError, match="2 costs for a batch of 1"):
        opt.tell([1.0, 2.0])
    with pytest.raises(ValueError, match="cost 0 is NaN"):
        opt.tell([np.nan])
    with pytest.raises(ValueError, match="theta"):
        opt.trajectory(np.zeros(3))
    t, q = opt.trajectory(opt.ask()[0])
    with pytest.raises(ValueError, match="q: expected an array of shape"):
        opt.cost(t, q[:, :3])
    with pytest.raises(ValueError, match="do not cover the plan's grid"):
        opt.cost(t[5:], q[5:])
    with pytest.raises(ValueError, match="rate"):
        opt.trajectory(opt.ask()[0], rate=0.0)
    (tmp_path / "junk.json").write_text("{}")
    with pytest.raises(ValueError, match="not a taskseq ask/tell state"):
        taskseq.AskTell.load(tmp_path / "junk.json")
    opt.tell([float("inf")])  # a failed run is +inf; still usable
    assert opt.ask().shape == (5, opt.n_params) and opt.best[1] == float("inf")
    run = subprocess.run([str(taskseq_bin()), "tell", "--state", str(tmp_path / "none"), str(tmp_path / "junk.json")],
                         capture_output=True, text=True)
    assert run.returncode == 2 and "holds no optimization" in run.stderr


def test_threads_score_one_batch_side_by_side():
    """Several threads calling trajectory and cost on one AskTell (the lock is never held while
    waiting for the GIL): they finish, with the costs of a loop."""
    import concurrent.futures

    opt = taskseq.AskTell(schedule())
    opt.tell([opt.cost(*opt.trajectory(opt.ask()[0]))])
    batch = opt.ask()
    pool = concurrent.futures.ThreadPoolExecutor(4)
    futures = [pool.submit(lambda th: opt.cost(*opt.trajectory(th)), th) for th in batch]
    costs = [f.result(timeout=60) for f in futures]
    pool.shutdown()
    assert costs == [opt.cost(*opt.trajectory(th)) for th in batch]
