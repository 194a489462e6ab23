"""plan(progress=...) and Ctrl-C during plan() (#21)."""

import json
import os
import pathlib
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

import taskseq

ROOT = pathlib.Path(__file__).resolve().parents[2]
ICUB = ROOT / "assets" / "icub" / "pick_and_clean_paper.json"


def test_progress_callback_sees_every_update_and_changes_nothing():
    seen = []
    r = taskseq.plan(ICUB, threads=2, progress=seen.append)
    plain = taskseq.plan(ICUB, threads=2)
    np.testing.assert_array_equal(r.q, plain.q)
    assert seen and set(seen[0]) == {"repetition", "update", "cost", "done", "total"}
    assert seen[-1]["done"] == seen[-1]["total"] > 0
    assert all(np.isfinite(p["cost"]) for p in seen)
    # progress=True prints nothing off-terminal (pytest captures stderr) and also changes nothing.
    np.testing.assert_array_equal(taskseq.plan(ICUB, threads=2, progress=True).q, plain.q)
    with pytest.raises(ValueError, match="progress: expected None, True or a callable"):
        taskseq.plan(ICUB, progress="yes")


def test_an_exception_in_the_progress_callback_stops_the_plan_and_is_raised():
    calls = []

    def stop(p):
        calls.append(p)
        raise RuntimeError("enough")

    with pytest.raises(RuntimeError, match="enough"):
        taskseq.plan(ICUB, threads=2, progress=stop)
    # The plan stopped: the callback ran about once, not once per update of 5 x 20.
    assert len(calls) <= 3


CHILD = textwrap.dedent("""
    import json, sys, time
    import taskseq
    cfg = json.loads(open(sys.argv[1]).read())
    started = []
    def progress(p):
        if not started:
            started.append(time.time())
            print("started", flush=True)
    try:
        taskseq.plan(sys.argv[2], threads=2, progress=progress)
    except KeyboardInterrupt:
        print("interrupted", time.time(), flush=True)
        sys.exit(0)
    print("finished", flush=True)
""")


def interrupt(args, wait=0.3):
    """Runs a child that prints "started", sends it SIGINT `wait` s later, and returns the
    milliseconds until it printed "interrupted <time>" (it must, and exit 0)."""
    child = subprocess.Popen([sys.executable, "-c", *args], stdout=subprocess.PIPE, text=True)
    assert child.stdout.readline().strip() == "started"
    time.sleep(wait)
    sent = time.time()
    child.send_signal(signal.SIGINT)
    line = child.stdout.readline().split()
    child.wait(timeout=60)
    assert line and line[0] == "interrupted", line
    assert child.returncode == 0
    return (float(line[1]) - sent) * 1e3


def test_ctrl_c_interrupts_a_running_plan(tmp_path):
    # A plan of about a minute: the paper's PI² with 2000 updates per repetition.
    cfg = json.loads(ICUB.read_text())
    cfg["optimizer"]["updates"] = 2000
    schedule = tmp_path / "long.json"
    cfg["robot"]["urdf"] = str(ICUB.parent / cfg["robot"]["urdf"])
    for t in cfg["tasks"]:
        t["demos"] = [str(ICUB.parent / d) for d in t["demos"]]
    schedule.write_text(json.dumps(cfg))
    print(f"KeyboardInterrupt {interrupt([CHILD, str(schedule), str(schedule)]):.0f} ms after SIGINT")


FIT_CHILD = textwrap.dedent("""
    import sys, time
    import numpy as np
    import taskseq
    rng = np.random.default_rng(0)
    X = rng.normal(size=(400000, 6))
    q = rng.normal(size=(200000, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    if sys.argv[1] != "sample":
        print("started", flush=True)
    try:
        if sys.argv[1] == "gmm":
            taskseq.GaussianMixture(20, tol=0.0, max_iter=100000, random_state=0).fit(X)
        elif sys.argv[1] == "sample":
            # D = 1000: ~0.6 ms a sample, so 200 000 samples take minutes uninterrupted (the
            # parent's 60 s wait fails then); 1.6 GB reserved, little of it touched.
            D = 1000
            gm = taskseq.GaussianMixture(1)
            gm.weights_, gm.means_, gm.covariances_ = np.ones(1), np.zeros((1, D)), np.eye(D)[None]
            print("started", flush=True)
            gm.sample(200000)
        else:
            taskseq.PoseMixture(10, tol=0.0, max_iter=100000, init_params="time").fit(
                np.linspace(0, 1, len(q)), X[: len(q), :3], q)
    except KeyboardInterrupt:
        print("interrupted", time.time(), flush=True)
        sys.exit(0)
    print("finished", flush=True)
""")


@pytest.mark.parametrize("model", ["gmm", "pose", "sample"])
def test_ctrl_c_interrupts_a_long_em_fit_or_sample(model):
    print(f"KeyboardInterrupt {interrupt([FIT_CHILD, model], wait=1.0):.0f} ms after "
          f"SIGINT ({model})")


SWEEP_CHILD = textwrap.dedent("""
    import sys, time
    import taskseq
    started = []
    def progress(p):
        if not started:
            started.append(1)
            print("started", flush=True)
    try:
        taskseq.sweep(sys.argv[1], {"optimizer.seed": list(range(40))}, out=sys.argv[2], progress=progress,
                      chunk_size=1)
    except KeyboardInterrupt:
        print("interrupted", time.time(), flush=True)
        sys.exit(0)
    print("finished", flush=True)
""")


def test_ctrl_c_interrupts_a_sweep_and_it_resumes(tmp_path):
    # 40 plans of ~0.5 s on 2 threads: ~10 s uninterrupted.
    out = tmp_path / "sweep"
    print(f"KeyboardInterrupt {interrupt([SWEEP_CHILD, str(ICUB), str(out)], wait=0.5):.0f} ms after SIGINT (sweep)")
    finished = [d for d in (out / "variants").iterdir() if not d.name.startswith(".")]
    assert 0 < len(finished) < 40
    df = taskseq.sweep(ICUB, {"optimizer.seed": list(range(40))[:8]}, out=out, resume=True)
    assert df["error"].isna().all() and len(df) == 8
