"""`taskseq sequence learn` and `taskseq.learn_sequence`: a schedule learned from demonstrations
of the whole sequence (docs/METHOD.md 12.5), planned, against the truth the generator knows."""

import json
import subprocess
import sys

import numpy as np
import pytest

import taskseq
from conftest import ICUB_URDF, ROOT, taskseq_bin

sys.path.insert(0, str(ROOT / "scripts"))
import demo_bags  # noqa: E402  (the example's bag writer)
import sequence_demos as gen  # noqa: E402  (the whole-sequence demonstrations' generator)

NAMES = ",".join(gen.NAMES)


def base(tmp_path, **extra):
    """A base schedule: the iCub's arm, 10 ms, a short optimization."""
    cfg = {"robot": {"urdf": str(ICUB_URDF), "base": "root_link", "tip": "r_hand"}, "time": {"dt": gen.DT},
           "optimizer": {"method": "auto", "seed": 0}, **extra}
    path = tmp_path / "base.json"
    path.write_text(json.dumps(cfg))
    return path


def learn(tmp_path, *demos, tasks=3, out="learned", extra=()):
    return subprocess.run([str(taskseq_bin()), "sequence", "learn", "--schedule", str(tmp_path / "base.json"),
                           "--demos", *map(str, demos), "--tasks", str(tasks), "--out", str(tmp_path / out),
                           *extra], capture_output=True, text=True)


def keyframe_activations(schedule, grid):
    """The schedule's linear keyframes on `grid`, renormalized as the planner does."""
    keys = schedule["activation"]["keyframes"]
    a = np.column_stack([np.interp(grid, *np.array(keys[n]).T) for n in gen.NAMES])
    return a / a.sum(axis=1, keepdims=True)


@pytest.fixture(scope="module")
def learned(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("seq")
    (tmp / "runs").mkdir()
    switches, durations = gen.write(tmp / "runs", count=6, seed=0)
    base(tmp)
    run = learn(tmp, tmp / "runs" / "*.csv", extra=("--names", NAMES))
    assert run.returncode == 0, run.stderr
    return tmp, switches, durations


def test_the_learned_switch_times_and_activations_are_the_true_ones(learned):
    tmp, switches, durations = learned
    seg = json.loads((tmp / "learned" / "segmentation.json").read_text())
    assert seg["tasks"] == list(gen.NAMES)
    assert [d["file"].rsplit("/", 1)[-1] for d in seg["demos"]] == [f"run_{i}.csv" for i in range(6)]
    got = np.array([d["switch_times"] for d in seg["demos"]])
    error = np.abs(got - switches).mean() / durations.mean()
    print(f"\nmean |switch error| {np.abs(got - switches).mean() * 1e3:.1f} ms = {100 * error:.3f} % of the sequence")
    assert error <= 0.005  # the issue asks 2 %; 0.07 % is reached
    assert np.allclose(seg["switch_times_mean"], got.mean(axis=0), atol=1e-12)
    assert np.allclose(seg["switch_times_std"], got.std(axis=0), atol=1e-12)
    # Task durations: switch to switch, the last to one step past the last sample.
    bounds = np.column_stack([np.zeros(6), got, durations])
    for k, name in enumerate(gen.NAMES):
        d = bounds[:, k + 1] - bounds[:, k]
        assert seg["durations"][name]["mean"] == pytest.approx(d.mean(), abs=1e-9)
        assert seg["durations"][name]["std"] == pytest.approx(d.std(), abs=1e-9)
    schedule = json.loads((tmp / "learned" / "schedule.json").read_text())
    assert [t["start"] for t in schedule["tasks"]] == pytest.approx([0.0, *got.mean(axis=0)], abs=1e-9)
    grid = np.arange(0, schedule["time"]["duration"] + 1e-9, gen.DT)
    rms = np.sqrt(np.mean((keyframe_activations(schedule, grid) - gen.true_activations(switches, grid)) ** 2))
    print(f"activations: {rms:.4f} RMS from the true ones")
    assert rms <= 0.01  # the issue asks 0.05
    # The keyframes stand for the switch-time activations of the learned switches (METHOD 12.4)
    # to their tolerance, as the planner interpolates them.
    learned_activations = taskseq._taskseq.sequence_activations(seg["switch_times_mean"], seg["switch_times_std"],
                                                                grid, gen.DT)
    assert np.abs(keyframe_activations(schedule, grid) - learned_activations).max() <= 1e-3 + 1e-8
    assert schedule["activation"]["interpolation"] == "linear"
    assert (tmp / "learned" / "segmentation.svg").read_text().startswith("<svg")


def retimed(run, state_starts, mean_starts, states, end, dt):
    """docs/METHOD.md 12.5's re-timing of one task, from the equations: the states `states` of a
    demonstration (`run`: t and joint rows on the step `dt`) warped piecewise linearly so that
    each starts at its mean start, sampled every `dt` from 0, the joints interpolated linearly."""
    last = len(run) - 1
    src = [state_starts[s] if s < len(state_starts) else run[last, 0] for s in states] + \
          [state_starts[states[-1] + 1] if states[-1] + 1 < len(state_starts) else run[last, 0]]
    dst = [mean_starts[s] for s in states] + [end]
    dst = np.array(dst) - dst[0]
    u = np.arange(int(np.floor(dst[-1] / dt + 1e-9)) + 1) * dt
    source = np.interp(u, dst, src)
    return u, np.column_stack([np.interp(source, run[:, 0], run[:, 1 + j]) for j in range(run.shape[1] - 1)])


def test_each_tasks_demonstrations_are_retimed_to_the_mean_timing(learned):
    tmp, _, _ = learned
    seg = json.loads((tmp / "learned" / "segmentation.json").read_text())
    schedule = json.loads((tmp / "learned" / "schedule.json").read_text())
    robot = taskseq.Robot.from_urdf(str(ICUB_URDF), "root_link", "r_hand")
    p, means = seg["states_per_task"], seg["state_starts_mean"]
    assert [t["start"] for t in schedule["tasks"]] == pytest.approx([means[k * p] for k in range(3)], abs=1e-9)
    for k, name in enumerate(gen.NAMES):
        end = means[(k + 1) * p] if k < 2 else schedule["time"]["duration"]
        for i in range(6):
            part = np.loadtxt(tmp / "learned" / name / f"demo_{i}.csv", delimiter=",", skiprows=1)
            run = np.loadtxt(tmp / "runs" / f"run_{i}.csv", delimiter=",", skiprows=1)
            u, q = retimed(run, seg["demos"][i]["state_starts"], means, list(range(k * p, (k + 1) * p)), end, gen.DT)
            assert np.allclose(part[:, 0], u, rtol=0, atol=1e-9)
            assert np.abs(part[:, 4:] - q).max() < 1e-9
            assert np.allclose(part[:, 1:4], robot.fk_batch(part[:, 4:]), rtol=0, atol=1e-12)


def test_a_plan_of_the_learned_schedule_tracks_its_reference_within_limits(learned):
    tmp, _, _ = learned
    result = taskseq.plan(tmp / "learned" / "schedule.json", threads=2)
    s = result.summary()
    print(f"\ntracking {s['tracking_error_max_m'] * 1e3:.4f} mm, cost {s['cost_initial']:.1f} -> {s['cost_final']:.1f}")
    assert s["tracking_error_max_m"] < 1e-3
    assert s["joint_limit_violations"] == 0 and s["velocity_limit_violations"] == 0
    assert s["acceleration_limit_violations"] == 0
    assert s["cost_final"] < s["cost_initial"]
    assert s["tasks"] == list(gen.NAMES)


def test_python_gives_the_cli_s_schedule_and_files_from_paths_arrays_and_bags(learned, tmp_path):
    tmp, _, _ = learned
    runs = sorted((tmp / "runs").glob("run_*.csv"))
    rows = np.loadtxt(runs[0], delimiter=",", skiprows=1)
    # One as arrays, one as a ROS 2 bag (Unix stamps), the rest as files.
    second = np.loadtxt(runs[1], delimiter=",", skiprows=1)
    demo_bags.write_bag(tmp_path / "bag", 1_765_000_000_000_000_000 + np.round(second[:, 0] * 1e9).astype(np.int64),
                        gen.JOINTS, second[:, 1:])
    demos = [(rows[:, 0], rows[:, 1:]), tmp_path / "bag", *map(str, runs[2:])]
    got = taskseq.learn_sequence(tmp / "base.json", demos, 3, tmp_path / "py", names=list(gen.NAMES))
    cli = json.loads((tmp / "learned" / "schedule.json").read_text())
    assert got == cli
    assert json.loads((tmp_path / "py" / "schedule.json").read_text()) == cli
    for name in gen.NAMES:
        for i in range(6):
            a = (tmp / "learned" / name / f"demo_{i}.csv").read_text()
            b = (tmp_path / "py" / name / f"demo_{i}.csv").read_text()
            if i != 1:
                assert b == a
            else:
                # The bag's clock counts whole nanoseconds from a Unix time: its times are the
                # CSV's to an ulp, and so are the resampling weights.
                assert np.allclose(np.loadtxt(a.splitlines()[1:], delimiter=","),
                                   np.loadtxt(b.splitlines()[1:], delimiter=","), rtol=0, atol=1e-12)
    py_seg = json.loads((tmp_path / "py" / "segmentation.json").read_text())
    cli_seg = json.loads((tmp / "learned" / "segmentation.json").read_text())
    assert py_seg["demos"][0]["file"] == "demos[0]"
    assert [d["switch_times"] for d in py_seg["demos"]] == [d["switch_times"] for d in cli_seg["demos"]]


def write_rows(path, t, q):
    np.savetxt(path, np.column_stack([t, q]), delimiter=",", header="t," + ",".join(gen.JOINTS), comments="",
               fmt="%.17g")


@pytest.mark.parametrize("case", ["fewer samples than states", "more tasks than the data hold", "nan",
                                  "too short for the tasks", "header only", "t in nanoseconds"])
def test_bad_demonstrations_are_errors_naming_the_file_and_write_nothing(tmp_path, case):
    base(tmp_path)
    rng = np.random.default_rng(1)
    files = []
    for i in range(3):
        t, q, _ = gen.demonstration(rng)
        files.append(tmp_path / f"run_{i}.csv")
        write_rows(files[-1], t, q)
    bad, tasks = files[1], 3
    t, q, _ = gen.demonstration(rng)
    if case == "fewer samples than states":
        write_rows(bad, t[:5], q[:5])
    elif case == "too short for the tasks":
        write_rows(bad, t[:17], q[:17])  # 17 samples, 9 states of at least 2
    elif case == "header only":
        bad.write_text("t," + ",".join(gen.JOINTS) + "\n")
    elif case == "t in nanoseconds":
        write_rows(bad, t * 1e9, q)
    elif case == "nan":
        text = bad.read_text().splitlines()
        text[40] = text[40].replace(text[40].split(",")[3], "nan", 1)
        bad.write_text("\n".join(text) + "\n")
    else:
        tasks, bad = 400, files[0]
    run = learn(tmp_path, *files, tasks=tasks)
    print(run.stderr)
    assert run.returncode == 65, run.stderr
    assert str(bad) in run.stderr
    assert not (tmp_path / "learned").exists()
    assert not list(tmp_path.glob(".learned*"))


def test_bad_settings_and_bases_are_clear_errors(tmp_path):
    (tmp_path / "runs").mkdir()
    gen.write(tmp_path / "runs", count=2, seed=3)
    demos = tmp_path / "runs" / "*.csv"
    base(tmp_path)
    # Flags are usage errors, refused before anything is read.
    run = learn(tmp_path, tmp_path / "nothing_*.csv", extra=("--names", "a,b"))
    assert run.returncode == 2 and "--names: 2 names for 3 tasks" in run.stderr, run.stderr
    run = learn(tmp_path, demos, extra=("--names", "a,b/c,d"))
    assert run.returncode == 2 and "'b/c'" in run.stderr, run.stderr
    run = learn(tmp_path, demos, extra=("--names", "a,b,a"))
    assert run.returncode == 2 and "'a' is given twice" in run.stderr, run.stderr
    run = learn(tmp_path, demos, tasks=1000, extra=("--states-per-task", "1000"))
    assert run.returncode == 2 and "--states-per-task" in run.stderr, run.stderr
    run = learn(tmp_path, tmp_path / "missing_*.csv")
    assert run.returncode == 66 and "--demos[0]" in run.stderr, run.stderr
    (tmp_path / "base.json").write_text(json.dumps({"time": {"dt": 0.01}}))
    run = learn(tmp_path, demos)
    assert run.returncode == 65 and "base.json" in run.stderr and "robot" in run.stderr, run.stderr
    base(tmp_path, ik={"damping": -1})
    run = learn(tmp_path, demos)
    assert run.returncode == 65 and "ik.damping" in run.stderr, run.stderr
    base(tmp_path, iks={})
    run = learn(tmp_path, demos)
    assert run.returncode == 65 and "iks" in run.stderr, run.stderr
    base(tmp_path)
    # OUT holding an input is refused before anything is read.
    run = learn(tmp_path, demos, out="runs")
    assert run.returncode == 2 and "would replace the folder holding the input" in run.stderr, run.stderr
    with pytest.raises(ValueError, match="n_tasks"):
        taskseq.learn_sequence(tmp_path / "base.json", [str(demos)], 0)
    with pytest.raises(ValueError, match=r"demos\[0\]"):
        taskseq.learn_sequence(tmp_path / "base.json", [(np.arange(5.0), np.zeros((4, 10)))], 2)
    with pytest.raises(ValueError, match=r"demos\[0\].*columns"):
        taskseq.learn_sequence(tmp_path / "base.json", [(np.arange(5.0), np.zeros((5, 3)))], 2)
    # Python's out never replaces a folder holding an input either.
    for out in (tmp_path, tmp_path / "runs"):
        with pytest.raises(ValueError, match="would replace the folder holding the input"):
            taskseq.learn_sequence(tmp_path / "base.json", [str(demos)], 2, out)
    assert (tmp_path / "base.json").exists() and len(list((tmp_path / "runs").glob("*.csv"))) == 2
    assert not (tmp_path / "learned").exists()


def test_one_task_and_the_base_s_tasks(learned, tmp_path):
    tmp, _, _ = learned
    # K = 1: one task, active throughout.
    run = learn(tmp, tmp / "runs" / "*.csv", tasks=1, out=tmp_path / "one")
    assert run.returncode == 0, run.stderr
    schedule = json.loads((tmp_path / "one" / "schedule.json").read_text())
    assert [t["name"] for t in schedule["tasks"]] == ["task_1"] and schedule["tasks"][0]["start"] == 0.0
    keys = np.array(schedule["activation"]["keyframes"]["task_1"])
    assert keys[0, 0] == 0.0 and keys[-1, 0] == schedule["time"]["duration"] and np.all(keys[:, 1] == 1.0)
    assert json.loads((tmp_path / "one" / "segmentation.json").read_text())["switch_times_mean"] == []
    # A base task named like a learned one lends it its gmm; its other fields and other tasks
    # are reported unused.
    gmm = {"components": 4, "init": "kmeans", "seed": 3}
    base(tmp_path, tasks=[{"name": "wipe", "demos": ["x/*.csv"], "gmm": gmm}, {"name": "lift", "demos": []}],
         activation={"keyframes": {"wipe": [[0, 1]]}})
    run = subprocess.run([str(taskseq_bin()), "sequence", "learn", "--schedule", str(tmp_path / "base.json"),
                          "--demos", str(tmp / "runs" / "*.csv"), "--tasks", "3", "--names", NAMES,
                          "--out", str(tmp_path / "lent")], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    tasks = json.loads((tmp_path / "lent" / "schedule.json").read_text())["tasks"]
    assert tasks[1]["gmm"] == gmm and "gmm" not in tasks[0] and "gmm" not in tasks[2]
    assert "task 'wipe': demos not used" in run.stderr and "task 'lift' is not a learned task" in run.stderr


def test_demonstrations_with_orientations_learn_pose_tasks_that_plan(learned, tmp_path):
    tmp, _, _ = learned
    runs = sorted((tmp / "runs").glob("run_*.csv"))
    imported = subprocess.run([str(taskseq_bin()), "demos", "import", *map(str, runs), "--urdf", str(ICUB_URDF),
                               "--base", "root_link", "--tip", "r_hand", "--space", "pose", "--out",
                               str(tmp_path / "posed")], capture_output=True, text=True)
    assert imported.returncode == 0, imported.stderr
    run = learn(tmp, tmp_path / "posed" / "demo_*.csv", out=tmp_path / "learned", extra=("--names", NAMES))
    assert run.returncode == 0, run.stderr
    schedule = json.loads((tmp_path / "learned" / "schedule.json").read_text())
    assert [t.get("space") for t in schedule["tasks"]] == ["pose"] * 3
    # The same segmentation as from the joints alone (orientations are not features: FK of them).
    seg = json.loads((tmp_path / "learned" / "segmentation.json").read_text())
    ref = json.loads((tmp / "learned" / "segmentation.json").read_text())
    assert seg["space"] == "pose" and ref["space"] == "position"
    assert [d["switch_times"] for d in seg["demos"]] == [d["switch_times"] for d in ref["demos"]]
    header = (tmp_path / "learned" / "wipe" / "demo_0.csv").read_text().splitlines()[0]
    assert header.startswith("t,x,y,z,qx,qy,qz,qw,")
    s = taskseq.plan(tmp_path / "learned" / "schedule.json", threads=2).summary()
    print(f"\npose plan: tracking {s['tracking_error_max_m'] * 1e3:.4f} mm, orientation "
          f"{np.degrees(s['orientation_error_max_rad']):.4f} deg")
    assert s["tracking_error_max_m"] < 1e-3 and np.degrees(s["orientation_error_max_rad"]) < 0.5
    assert s["joint_limit_violations"] == s["velocity_limit_violations"] == s["acceleration_limit_violations"] == 0
    # Asked for explicitly, and refused on a chain too short for poses.
    run = learn(tmp, tmp / "runs" / "*.csv", out=tmp_path / "forced", extra=("--space", "pose"))
    assert run.returncode == 0 and '"space": "pose"' in (tmp_path / "forced" / "schedule.json").read_text()
