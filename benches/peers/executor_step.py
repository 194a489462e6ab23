"""One control period of taskseq.Executor (docs/METHOD.md 11) on a Franka Panda at 1 kHz, against
what a user glues together for the same period: pink's QP IK step (pin-pink + DAQP) and Ruckig's
jerk-limited online trajectory generation (the official ruckig wheel).

The Panda plan: one task whose three demonstrations follow a smooth 5 s joint path (hands by
FK), libfranka's velocity, acceleration and jerk limits, L-BFGS. The executor runs it for 60 s of
simulated time (restarting at each end, measured = commanded) while a second thread plans the
same schedule again and again (the background re-planning of a live system, on the other core).
Reported: the Python call's p50 / p99 / max (perf_counter_ns around `Executor.step`), the core's
own p50 / p99 (its step-time histogram), overruns of the 1 ms period, and the ratio of pink's
`solve_ik` + Ruckig's `update` per period (on a prepared Configuration and input, as a control
loop would run them) to `Executor.step`. The executor also holds the limits and follows the plan's
optimized null-space motion, which the glued pair does not.

    python benches/peers/executor_step.py
"""

import json
import pathlib
import sysconfig
import tempfile
import threading
import time

import numpy as np
import pink
import pinocchio as pin
import ruckig
from pink.tasks import FrameTask, PostureTask

import taskseq
from common import median_time

NAMES = [f"panda_joint{i}" for i in range(1, 8)]
V = [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61]
A = [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0]
J = [7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0]
READY = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
RATE = 1000.0
SIMULATED = 60.0


def panda_urdf() -> pathlib.Path:
    base = pathlib.Path(sysconfig.get_paths()["purelib"]) / "cmeel.prefix" / "share" / "example-robot-data"
    return base / "robots" / "panda_description" / "urdf" / "panda.urdf"


def schedule(folder: pathlib.Path) -> dict:
    urdf = panda_urdf()
    robot = taskseq.Robot.from_urdf(urdf, "panda_link0", "panda_link8")
    t = np.arange(0.0, 5.0 + 1e-9, 0.02)
    direction = np.cos(np.arange(7) * 1.3)
    (folder / "demos").mkdir(parents=True, exist_ok=True)
    for m in range(3):
        q = READY + 0.35 * np.sin(np.pi * t / 5.0)[:, None] ** 2 * direction + 0.01 * m * np.sin(t)[:, None]
        rows = np.column_stack([t, robot.fk_batch(q), q])
        np.savetxt(folder / "demos" / f"demo_{m}.csv", rows, delimiter=",",
                   header="t,x,y,z," + ",".join(robot.joint_names), comments="", fmt="%.17g")
    return {
        "robot": {"urdf": str(urdf), "base": "panda_link0", "tip": "panda_link8",
                  "velocity_limits": dict(zip(NAMES, V)), "acceleration_limits": dict(zip(NAMES, A)),
                  "jerk_limits": dict(zip(NAMES, J))},
        "time": {"duration": 5.0, "dt": 0.01},
        "tasks": [{"name": "reach", "demos": [str(folder / "demos" / "*.csv")], "gmm": {"components": 4}}],
        "activation": {"keyframes": {"reach": [[0, 1], [5, 1]]}},
        "optimizer": {"method": "lbfgs", "max_evaluations": 30, "seed": 0},
    }


def run_executor(result: taskseq.PlanResult, stop: threading.Event):
    exe = taskseq.Executor(result, rate=RATE)
    q = result.q[0].copy()
    exe.start(q)
    times, core_p99, core_p50, core_max, overruns = [], [], [], [], 0
    for _ in range(int(SIMULATED * RATE)):
        if exe.done:
            s = exe.stats()
            core_p50.append(s["step_p50_s"])
            core_p99.append(s["step_p99_s"])
            core_max.append(s["max_step_s"])
            overruns += s["overruns"]
            exe.start(q)
        t0 = time.perf_counter_ns()
        q = exe.step(q)
        times.append(time.perf_counter_ns() - t0)
    stop.set()
    s = exe.stats()
    overruns += s["overruns"]
    core_max.append(s["max_step_s"])
    return np.array(times) * 1e-9, max(core_p50), max(core_p99), max(core_max), overruns


def glued_step(result: taskseq.PlanResult):
    """pink's solve_ik (FrameTask on the hand, a light PostureTask, DAQP) and one Ruckig update."""
    full = pin.buildModelFromUrdf(str(panda_urdf()))
    locked = [full.getJointId(n) for n in ("panda_finger_joint1", "panda_finger_joint2")]
    model = pin.buildReducedModel(full, locked, pin.neutral(full))
    data = model.createData()
    configuration = pink.Configuration(model, data, result.q[0].copy())
    hand = FrameTask("panda_link8", position_cost=1.0, orientation_cost=0.0)
    hand.set_target(configuration.get_transform_frame_to_world("panda_link8"))
    posture = PostureTask(cost=1e-3)
    posture.set_target(result.q[0].copy())
    otg = ruckig.Ruckig(7, 1.0 / RATE)
    inp, out = ruckig.InputParameter(7), ruckig.OutputParameter(7)
    inp.current_position = result.q[0].tolist()
    inp.target_position = result.q[-1].tolist()
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = V, A, J

    def step():
        pink.solve_ik(configuration, [hand, posture], 1.0 / RATE, solver="daqp")
        otg.update(inp, out)
        out.pass_to_input(inp)

    return step


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        cfg = schedule(pathlib.Path(tmp))
        result = taskseq.plan(cfg, threads=1)
        stop = threading.Event()
        plans = []

        def replan():
            while not stop.is_set():
                plans.append(taskseq.plan(json.loads(json.dumps(cfg)), threads=1))

        background = threading.Thread(target=replan)
        background.start()
        times, p50_core, p99_core, max_core, overruns = run_executor(result, stop)
        background.join()
    p50, p99, worst = np.percentile(times, 50), np.percentile(times, 99), times.max()
    print(f"Executor.step, Panda d = 7 at 1 kHz, {SIMULATED:.0f} s simulated with {len(plans)} background plans:")
    print(f"  Python call p50 {p50 * 1e6:6.1f} us   p99 {p99 * 1e6:6.1f} us   max {worst * 1e6:7.1f} us")
    print(f"  core step   p50 {p50_core * 1e6:6.1f} us   p99 {p99_core * 1e6:6.1f} us   (worst run)   max {max_core * 1e6:7.1f} us   overruns of 1 ms: {overruns}")
    ours = float(np.median(times))
    peer = median_time(glued_step(result))
    print(f"{'one control period (median)':<44} taskseq {ours * 1e3:10.4f} ms   pink solve_ik + ruckig update {peer * 1e3:10.4f} ms   ratio {peer / ours:8.2f}x")


if __name__ == "__main__":
    main()
