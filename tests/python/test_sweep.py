"""taskseq.sweep and `taskseq sweep` (issue #20): the same table on every executor, equal to
sequential plan() calls; failed variants as rows; resume; a Ray worker killed mid-sweep.

The grid runs over the shipped paper example (assets/icub/pick_and_clean_paper.json, ~0.5 s a
plan). Ray runs as a local cluster of 2 CPUs started by the test (ray.init), which is what
`ray start --head` gives a driver on one machine.
"""

import concurrent.futures as cf
import copy
import json
import multiprocessing
import os
import signal
import subprocess
import threading
import time

import pandas as pd
import pytest

import taskseq
from conftest import ROOT, taskseq_bin
from taskseq._sweep import TIMING_COLUMNS

SCHEDULE = ROOT / "assets" / "icub" / "pick_and_clean_paper.json"
GRID = {"optimizer.seed": [0, 1], "tasks[cleaning].start": [4.5, 5.0], "ik.null_variance": [0.005, 0.01, 0.02]}


def without_timings(df: pd.DataFrame) -> pd.DataFrame:
    return df.drop(columns=[c for c in TIMING_COLUMNS if c in df.columns]).reset_index(drop=True)


def set_path(cfg: dict, path: str, value) -> None:
    """The test's own reading of a dotted override (independent of the core's)."""
    node, parts = cfg, path.split(".")
    for i, part in enumerate(parts):
        key, _, rest = part.partition("[")
        last = i == len(parts) - 1
        if rest:
            node = node[key]
            sel = rest.rstrip("]")
            idx = int(sel) if sel.isdigit() else next(j for j, t in enumerate(node) if t.get("name") == sel)
            if last:
                node[idx] = value
            else:
                node = node[idx]
        elif last:
            node[key] = value
        else:
            node = node.setdefault(key, {})


def absolute_schedule() -> dict:
    cfg = json.loads(SCHEDULE.read_text())
    base = SCHEDULE.parent
    cfg["robot"]["urdf"] = str(base / cfg["robot"]["urdf"])
    for t in cfg["tasks"]:
        t["demos"] = [str(base / d) for d in t["demos"]]
    return cfg


@pytest.fixture(scope="module")
def ray_cluster():
    import ray

    ray.init(num_cpus=2, include_dashboard=False, object_store_memory=200 * 1024 * 1024, log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def local_table():
    return taskseq.sweep(SCHEDULE, GRID)


def test_grid_order_and_columns(local_table):
    df = local_table
    assert len(df) == 12
    assert list(df.columns[:6]) == ["variant", "ik.null_variance", "optimizer.seed", "tasks[cleaning].start",
                                    "error", "wall_s"]
    # keys in sorted order, the last varying fastest
    assert list(df["tasks[cleaning].start"][:2]) == [4.5, 5.0]
    assert list(df["optimizer.seed"][:4]) == [0, 0, 1, 1]
    assert list(df["ik.null_variance"][::4]) == [0.005, 0.01, 0.02]
    assert df["error"].isna().all()
    assert df["variant"].is_unique
    assert "timings.total_s" in df.columns and "cost_history" in df.columns
    # the sweep really varies the plan
    assert df["cost_final"].nunique() == 12


def test_equal_to_sequential_plans(local_table):
    base = absolute_schedule()
    for _, row in local_table.iterrows():
        cfg = copy.deepcopy(base)
        for key in GRID:
            set_path(cfg, key, row[key].item() if hasattr(row[key], "item") else row[key])
        summary = taskseq.plan(cfg, threads=1).summary()
        for k, v in summary.items():
            if isinstance(v, dict) or k in TIMING_COLUMNS:
                continue
            assert row[k] == v, (k, row[k], v)


def test_thread_and_process_pools_give_the_same_table(local_table):
    with cf.ThreadPoolExecutor(2) as ex:
        threads = taskseq.sweep(SCHEDULE, GRID, executor=ex, chunk_size=5)
    pd.testing.assert_frame_equal(without_timings(threads), without_timings(local_table))
    # A spawn pool: the workers get the schedule's files as data (the bundle), not paths.
    with cf.ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as ex:
        procs = taskseq.sweep(SCHEDULE, GRID, executor=ex, chunk_size=3)
    pd.testing.assert_frame_equal(without_timings(procs), without_timings(local_table))


def test_ray_gives_the_same_table(ray_cluster, local_table):
    for chunk in (None, 1):
        df = taskseq.sweep(SCHEDULE, GRID, executor="ray", chunk_size=chunk)
        pd.testing.assert_frame_equal(without_timings(df), without_timings(local_table))


def test_ray_worker_killed_mid_sweep(ray_cluster, local_table):
    got = {}
    run = threading.Thread(target=lambda: got.setdefault("df", taskseq.sweep(SCHEDULE, GRID, executor="ray", chunk_size=1)))
    run.start()
    killed = None
    deadline = time.time() + 60
    while killed is None and time.time() < deadline and run.is_alive():
        ps = subprocess.run(["ps", "-eo", "pid,args"], capture_output=True, text=True).stdout
        busy = [int(line.split()[0]) for line in ps.splitlines() if "ray::_run_chunk" in line]
        if busy:
            killed = busy[0]
            os.kill(killed, signal.SIGKILL)
        else:
            time.sleep(0.02)
    run.join(timeout=300)
    assert killed is not None, "no Ray worker was seen running a chunk"
    df = got["df"]
    assert df["error"].isna().all(), df["error"].dropna().tolist()
    pd.testing.assert_frame_equal(without_timings(df), without_timings(local_table))


def bad_variants():
    variants = [{"optimizer.seed": s, "optimizer.noise_variance": v} for s in (0, 1) for v in (0.01, 0.02, 0.03, 0.05, 0.08, 0.1)]
    variants[7] = {"optimizer.seed": 1, "tasks[0].gmm.components": 0}
    return variants


def test_one_invalid_variant_is_one_error_row(tmp_path):
    df = taskseq.sweep(SCHEDULE, bad_variants(), out=tmp_path / "py")
    assert len(df) == 12
    errors = df["error"].dropna()
    assert list(errors.index) == [7]
    assert "tasks[0].gmm.components" in errors[7]
    assert df.drop(index=7)["cost_final"].notna().all()
    assert pd.isna(df.loc[7, "cost_final"])
    # The CLI on the same list: exit 0, a warning with the count, the same table.
    grid = tmp_path / "variants.json"
    grid.write_text(json.dumps(bad_variants()))
    p = subprocess.run([str(taskseq_bin()), "sweep", "--schedule", str(SCHEDULE), "--grid", str(grid),
                        "--out", str(tmp_path / "cli"), "--jobs", "2"], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert "1 of 12 variant(s) failed" in p.stderr
    cli = pd.read_csv(tmp_path / "cli" / "results.csv")
    py = pd.read_csv(tmp_path / "py" / "results.csv")
    pd.testing.assert_frame_equal(without_timings(cli), without_timings(py))
    svg = (tmp_path / "cli" / "best_cost.svg").read_text()
    assert svg.startswith("<svg") and "best cost_final by optimizer.noise_variance" in svg
    for d in (tmp_path / "cli" / "variants").iterdir():
        assert (d / "variant.json").exists()


def test_bad_specifications_raise_naming_the_entry(tmp_path):
    with pytest.raises(taskseq.TaskseqError, match=r"grid\.optimizer\.seed.*no value"):
        taskseq.sweep(SCHEDULE, {"optimizer.seed": []})
    with pytest.raises(taskseq.TaskseqError, match=r"variants\[1\].*repeats variants\[0\]"):
        taskseq.sweep(SCHEDULE, [{"optimizer.seed": 1}, {"optimizer.seed": 1}])
    # A key that names no task is the same mistake in every variant: refused before planning.
    with pytest.raises(taskseq.TaskseqError, match=r"tasks\[nope\]\.start = 1\.0: .*no element named 'nope'"):
        taskseq.sweep(SCHEDULE, [{"tasks[nope].start": 1.0}])
    with pytest.raises(ValueError, match="resume=True needs out"):
        taskseq.sweep(SCHEDULE, GRID, resume=True)
    taskseq.sweep(SCHEDULE, [{"optimizer.seed": 0}], out=tmp_path)
    with pytest.raises(taskseq.TaskseqError, match="already holds a sweep"):
        taskseq.sweep(SCHEDULE, [{"optimizer.seed": 0}], out=tmp_path)


def test_resume_after_a_killed_sweep(tmp_path, local_table):
    grid = tmp_path / "grid.json"
    grid.write_text(json.dumps(GRID))
    out = tmp_path / "out"
    cmd = [str(taskseq_bin()), "sweep", "--schedule", str(SCHEDULE), "--grid", str(grid), "--out", str(out), "--jobs", "1"]
    p = subprocess.Popen(cmd, stderr=subprocess.DEVNULL)
    variants = out / "variants"
    deadline = time.time() + 120
    while time.time() < deadline:
        if variants.is_dir() and len([d for d in variants.iterdir() if not d.name.startswith(".")]) >= 3:
            break
        time.sleep(0.02)
    p.send_signal(signal.SIGKILL)
    p.wait()
    finished = {d.name: (d / "variant.json").stat().st_mtime_ns for d in variants.iterdir() if not d.name.startswith(".")}
    assert 3 <= len(finished) < 12
    assert not (out / "results.csv").exists()
    # The CLI resumes: only the missing variants are planned.
    r = subprocess.run(cmd + ["--resume"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert f"{len(finished)} resumed" in r.stderr
    for name, mtime in finished.items():
        assert (variants / name / "variant.json").stat().st_mtime_ns == mtime, f"{name} was planned again"
    cli = pd.read_csv(out / "results.csv")
    assert list(cli["variant"]) == list(local_table["variant"])
    # Python resumes the CLI's folder: nothing is left to plan, and the table is the full sweep's.
    calls = []
    df = taskseq.sweep(SCHEDULE, GRID, out=out, resume=True, progress=calls.append)
    assert calls == []
    pd.testing.assert_frame_equal(without_timings(df), without_timings(local_table))


def test_full_outputs_and_list_without_pandas(tmp_path, monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_pandas(name, *args, **kwargs):
        if name == "pandas":
            raise ImportError("no pandas")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_pandas)
    rows = taskseq.sweep(SCHEDULE, [{"optimizer.seed": 0}], out=tmp_path, full_outputs=True)
    assert isinstance(rows, list) and rows[0]["optimizer.seed"] == 0 and rows[0]["error"] is None
    d = tmp_path / "variants" / rows[0]["variant"]
    assert {p.name for p in d.iterdir()} == {"variant.json", "summary.json", "plan.mcap", "trajectory.csv"}
    assert json.loads((d / "summary.json").read_text())["cost_final"] == rows[0]["cost_final"]


def test_a_folder_holding_only_a_killed_runs_staging_is_not_a_sweep_for_either_shell(tmp_path):
    """Both shells apply one rule: variants/ with only hidden staging folders (what a killed run
    leaves) holds no sweep, so a new sweep starts there and the staging is cleaned."""
    grid = tmp_path / "grid.json"
    grid.write_text(json.dumps({"optimizer.seed": [0]}))
    for shell in ("cli", "python"):
        out = tmp_path / shell
        stale = out / "variants" / f".0123456789abcdef.tmp-{4242}"
        stale.mkdir(parents=True)
        (stale / "summary.json").write_text("{")
        if shell == "cli":
            p = subprocess.run([str(taskseq_bin()), "sweep", "--schedule", str(SCHEDULE), "--grid", str(grid),
                                "--out", str(out), "--jobs", "1"], capture_output=True, text=True)
            assert p.returncode == 0, p.stderr
        else:
            taskseq.sweep(SCHEDULE, {"optimizer.seed": [0]}, out=out)
        assert not stale.exists(), shell
        assert len([d for d in (out / "variants").iterdir()]) == 1, shell
    # A real variant folder is a sweep: refused without resume, in both shells.
    p = subprocess.run([str(taskseq_bin()), "sweep", "--schedule", str(SCHEDULE), "--grid", str(grid),
                        "--out", str(tmp_path / "python")], capture_output=True, text=True)
    assert p.returncode == 2 and "already holds a sweep" in p.stderr
    with pytest.raises(taskseq.TaskseqError, match="already holds a sweep"):
        taskseq.sweep(SCHEDULE, {"optimizer.seed": [0]}, out=tmp_path / "cli")


def test_both_shells_write_a_variant_folder_alike(tmp_path):
    """One sweep store in the core: the CLI's and Python's folder of the same variant hold the same
    files with the same text, the wall-clock times aside."""
    import re

    grid = tmp_path / "grid.json"
    grid.write_text(json.dumps({"optimizer.seed": [3]}))
    p = subprocess.run([str(taskseq_bin()), "sweep", "--schedule", str(SCHEDULE), "--grid", str(grid),
                        "--out", str(tmp_path / "cli"), "--jobs", "1"], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    rows = taskseq.sweep(SCHEDULE, {"optimizer.seed": [3]}, out=tmp_path / "py")
    vid = rows["variant"][0]
    timing = re.compile(r'("(?:wall_s|elapsed_s|load_s|model_s|optimize_s|finish_s|total_s)": )[-+0-9.eE]+')
    for name in ("variant.json", "summary.json"):
        cli, py = ((tmp_path / shell / "variants" / vid / name).read_text() for shell in ("cli", "py"))
        assert timing.sub(r"\1T", cli) == timing.sub(r"\1T", py), name
    assert sorted(os.listdir(tmp_path / "cli" / "variants" / vid)) == ["summary.json", "variant.json"]
    assert sorted(os.listdir(tmp_path / "py" / "variants" / vid)) == ["summary.json", "variant.json"]
