"""`taskseq.Executor` (docs/METHOD.md 11) on the shipped iCub reach-and-place plan, a task in an
object frame and a target frame, checked by Pinocchio's forward kinematics, by the commands' own
finite differences at 1 kHz and by a whole plan made for the moved object."""

import threading

import numpy as np
import pytest

import taskseq
from conftest import pinocchio_tip
from test_frames import icub_schedule

RATE = 1000.0
TASK = "reach_and_place"
OBJECT = np.array([-0.265, 0.095, 0.05])
MOVED = OBJECT + np.array([0.0, 0.05, 0.0])


def limited_schedule():
    cfg = icub_schedule()
    cfg["robot"].update(velocity_limits=2.0, acceleration_limits=10.0, jerk_limits=2000.0)
    cfg["optimizer"]["max_evaluations"] = 30
    return cfg


@pytest.fixture(scope="module")
def result():
    return taskseq.plan(limited_schedule(), threads=2)


def run(exe, q0, delay=0, noise=0.0, each=None, seed=3):
    """A simulated arm: the measurement is the command `delay` periods ago plus uniform noise."""
    rng = np.random.default_rng(seed)
    exe.start(q0)
    q, phase, stage = [np.asarray(q0, float)], [0.0], ["approach"]
    while not exe.done:
        if each is not None:
            each(exe)
        measured = q[max(0, len(q) - 1 - delay)] + noise * rng.uniform(-1.0, 1.0, len(q0))
        stage.append(exe.stage)
        q.append(exe.step(measured))
        phase.append(exe.phase)
        assert len(q) < 200_000
    return np.array(q), np.array(phase), np.array(stage)


def assert_limits(q, exe):
    """Positions, and backward-difference velocity, acceleration and jerk at 1 kHz."""
    lim = exe.limits
    assert (lim["velocity"] == 2.0).all() and (lim["jerk"] == 2000.0).all()
    dt = 1.0 / RATE
    v = np.diff(q, axis=0) / dt
    a = np.diff(v, axis=0) / dt
    j = np.diff(a, axis=0) / dt
    assert (q >= lim["lower"]).all() and (q <= lim["upper"]).all()
    assert np.abs(v).max() <= 2.0 * (1 + 1e-9)
    assert np.abs(a).max() <= 10.0 * (1 + 1e-9)
    assert np.abs(j).max() <= 2000.0 * (1 + 1e-6)
    return np.abs(v).max(), np.abs(a).max(), np.abs(j).max()


def plan_at(result, s):
    """The plan's joints at plan time s, linear between its samples."""
    return np.array([np.interp(s, result.t, result.q[:, j]) for j in range(result.q.shape[1])])


def test_unperturbed_it_reproduces_the_plan_by_pinocchio(result):
    exe = taskseq.Executor(result, rate=RATE)
    q, phase, stage = run(exe, result.q[0])
    peaks = assert_limits(q, exe)
    tip = pinocchio_tip(result.joint_names)
    track = np.flatnonzero(stage == "track")
    joint = max(np.abs(q[k] - plan_at(result, phase[k])).max() for k in track)
    hand = max(np.linalg.norm(tip(q[k]).translation - tip(plan_at(result, phase[k])).translation)
               for k in track[::10])
    print(f"unperturbed: joints {joint:.2e} rad, hand {hand * 1e3:.3f} mm; peaks v, a, j {peaks}; {exe.stats()}")
    assert joint <= 1e-3 and hand <= 1e-3
    assert exe.stats()["steps"] == len(q) - 1


@pytest.mark.parametrize("replan", [False, True])
def test_the_hand_reaches_an_object_moved_halfway_through_the_reach(result, replan):
    # The grasp of a whole plan made for the moved object (prepare's path, not the executor's).
    moved_plan = taskseq.plan(limited_schedule(), threads=2,
                              frames_at_plan={TASK: {"object": {"position": MOVED.tolist()}}})
    n = int(np.argmin(np.linalg.norm(result.x_ref - OBJECT, axis=1)))
    t_grasp, grasp = result.t[n], moved_plan.x_ref[n]
    assert np.linalg.norm(grasp - result.x_ref[n]) > 0.03
    tip = pinocchio_tip(result.joint_names)
    exe = taskseq.Executor(result, rate=RATE)
    sent = []

    def each(e):
        if not sent and e.stage == "track" and e.phase >= 0.5 * t_grasp:
            e.set_frame(TASK, "object", MOVED, replan=replan)
            sent.append(e.phase)
            while e.frame_change_computing:  # faster than real time: wait as 1 kHz would
                threading.Event().wait(2e-4)

    q, phase, stage = run(exe, result.q[0], each=each)
    assert_limits(q, exe)
    k = int(np.argmax(phase >= t_grasp))
    miss = np.linalg.norm(tip(q[k]).translation - grasp)
    print(f"moved object: grasp missed by {miss * 1e3:.2f} mm; {exe.stats()}")
    assert exe.stats()["swaps"] == 1 and miss <= 0.01
    if replan:
        before, after = exe.last_replan
        print(f"re-planned: the rest of the plan's cost {before:.1f} -> {after:.1f}")
        assert after < before
    else:
        assert exe.last_replan is None


def test_it_joins_from_far_off_under_encoder_noise_and_a_period_of_delay(result):
    exe = taskseq.Executor(result, rate=RATE)
    lower, upper = exe.limits["lower"], exe.limits["upper"]
    off = np.where(np.arange(len(lower)) % 2 == 0, 0.3, -0.3)
    q0 = result.q[0] + off
    q0 = np.where((q0 > lower + 0.05) & (q0 < upper - 0.05), q0, result.q[0] - off)
    q, phase, stage = run(exe, q0, delay=1, noise=1e-4)
    assert_limits(q, exe)
    tip = pinocchio_tip(result.joint_names)
    track = np.flatnonzero(stage == "track")[::5]
    ref = np.array([[np.interp(phase[k], result.t, result.x_ref[:, a]) for a in range(3)] for k in track])
    hand = np.array([tip(q[k]).translation for k in track])
    worst = np.linalg.norm(hand - ref, axis=1).max()
    print(f"offset start: hand within {worst * 1e3:.3f} mm of the reference after the approach")
    assert worst <= 2e-3


def test_bad_calls_raise_and_leave_the_executor_usable(result):
    for rate in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="rate"):
            taskseq.Executor(result, rate=rate)
    with pytest.raises(TypeError):
        taskseq.Executor("plan.mcap")
    exe = taskseq.Executor(result)
    q0 = result.q[0]
    with pytest.raises(ValueError, match="start"):
        exe.step(q0)
    with pytest.raises(ValueError, match="expected"):
        exe.start(q0[:-1])
    exe.start(q0)
    bad = q0.copy()
    bad[1] = np.nan
    with pytest.raises(ValueError, match=result.joint_names[1]):
        exe.step(bad)
    with pytest.raises(ValueError, match="expected"):
        exe.step(np.zeros(len(q0) + 2))
    with pytest.raises(ValueError, match="'cup'"):
        exe.set_frame(TASK, "cup", MOVED)
    with pytest.raises(ValueError, match="norm"):
        exe.set_frame(TASK, "object", MOVED, orientation=[0.0, 0.0, 0.0, 2.0])
    with pytest.raises(ValueError, match="position"):
        exe.set_frame(TASK, "object", [0.0, 0.0])
    with pytest.raises(ValueError, match="speed"):
        exe.set_speed(-0.5)
    assert not exe.frame_change_pending
    last = q0
    while not exe.done:
        last = exe.step(last)
    assert np.abs(exe.velocity).max() == 0.0 and np.abs(exe.acceleration).max() == 0.0
    with pytest.raises(ValueError, match="done"):
        exe.step(last)
    exe.start(last)
    assert exe.stage in ("approach", "track")


def test_the_simulation_example_writes_a_log_rerun_and_mcap_ros2_read(tmp_path):
    import pathlib
    import subprocess
    import sys
    import sysconfig

    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from test_ros2_log import rerun_bin

    root = pathlib.Path(__file__).resolve().parents[2]
    run = subprocess.run([sys.executable, str(root / "examples" / "execute_sim.py"), "--out", str(tmp_path)],
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert "'swaps': 1" in run.stdout and "'overruns'" in run.stdout
    assert (tmp_path / "hand_paths.png").stat().st_size > 10_000
    with open(tmp_path / "executed.mcap", "rb") as f:
        states = [(m.log_time, list(msg.position)) for _, _, m, msg in
                  make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=["/joint_states"])]
    times = np.array([t for t, _ in states]) * 1e-9
    q = np.array([p for _, p in states])
    assert len(states) > 8000 and np.allclose(np.diff(times), 1e-3, atol=1e-9)
    # The commands of a 1 kHz run: every limit held, as the executor promises.
    dt = 1e-3
    v = np.diff(q, axis=0) / dt
    a = np.diff(v, axis=0) / dt
    assert np.abs(v).max() <= 2.0 * (1 + 1e-9) and np.abs(a).max() <= 10.0 * (1 + 1e-9)
    share = pathlib.Path(sysconfig.get_paths()["data"]) / "share"
    env = {"ROS_PACKAGE_PATH": str(share), "PATH": "/usr/bin:/bin"}
    conv = subprocess.run([rerun_bin(), "mcap", "convert", str(tmp_path / "executed.mcap"), "-o", str(tmp_path / "executed.rrd")],
                          capture_output=True, text=True, env=env)
    assert conv.returncode == 0, conv.stderr
    out = subprocess.run([rerun_bin(), "rrd", "print", str(tmp_path / "executed.rrd")], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "/tf" in out.stdout and "/joint_states/position" in out.stdout


def test_an_executed_log_refuses_bad_arrays_and_writes_nothing(result, tmp_path):
    path = tmp_path / "executed.mcap"
    d = len(result.joint_names)
    with pytest.raises(ValueError, match="shapes"):
        result.write_executed_mcap(path, [0.0, 0.001], np.zeros((3, d)))
    with pytest.raises(ValueError, match="increasing"):
        result.write_executed_mcap(path, [0.0, 0.0], np.zeros((2, d)))
    q = np.zeros((2, d))
    q[1, 0] = np.inf
    with pytest.raises(ValueError, match=result.joint_names[0]):
        result.write_executed_mcap(path, [0.0, 0.001], q)
    assert not path.exists() and not list(tmp_path.iterdir())
