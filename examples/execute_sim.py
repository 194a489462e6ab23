"""Run a plan on a simulated arm with taskseq.Executor, and move the object mid-reach.

Two shipped examples learn where to grasp relative to an object: the iCub's reach-and-place
(`--example icub`, the default: grasp an object, put it at a target) and the Franka Panda's
pour-and-wipe (`--example panda`: grasp a cup, pour into a glass, wipe the table). This script
plans one once, then runs it at 1 kHz on a simulated arm that measures with one period of delay
and 1e-4 rad of encoder noise, and moves the object (the object, the cup) 5 cm halfway through
the reach: the executor reproduces every task that uses it for the new pose in the background
and blends it in, while every command stays inside the joints' position, velocity, acceleration
and jerk limits.

It writes into --out (default ./execute_sim):
- ``plan.mcap``: the plan's ROS 2 log; ``executed.mcap``: what the arm executed (both open in
  Rerun: ``rerun executed.mcap``, with ROS_PACKAGE_PATH pointing at the robot's description);
- ``hand_paths.png``: planned vs executed hand paths, with the old and new object.

    python examples/execute_sim.py --out /tmp/execute_sim
    python examples/execute_sim.py --example panda --out /tmp/execute_sim_panda
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import numpy as np

import taskseq

ROOT = pathlib.Path(__file__).resolve().parents[1]
#: Per example: its folder, schedule, the frame that moves (the first task's) and when, as a
#: fraction of the time the hand takes to the grasp (the Panda's hand is above the cup at 4.4 s of
#: its 6.8 s reach, then goes down onto it: the cup moves at 2 s).
EXAMPLES = {
    "icub": (ROOT / "assets" / "icub", "reach_and_place.json", "object", 0.5),
    "panda": (ROOT / "assets" / "panda", "pour_and_wipe.json", "cup", 0.3),
}


def schedule(example: str) -> dict:
    """The shipped schedule with absolute paths (and, for the iCub, whose schedule sets none, a
    robot's rate limits)."""
    folder, name, _, _ = EXAMPLES[example]
    cfg = json.loads((folder / name).read_text())
    cfg["robot"]["urdf"] = str(folder / cfg["robot"]["urdf"])
    for task in cfg["tasks"]:
        task["demos"] = [str(folder / d) for d in task["demos"]]
    if "acceleration_limits" not in cfg["robot"]:
        cfg["robot"].update(velocity_limits=2.0, acceleration_limits=10.0, jerk_limits=2000.0)
    return cfg


def moving_object(example: str) -> tuple[np.ndarray, list[str]]:
    """The moving frame's position at plan time and the tasks that use it."""
    frame = EXAMPLES[example][2]
    tasks = [t for t in schedule(example)["tasks"] if frame in t.get("frames", [])]
    return np.array(tasks[0]["frames_at_plan"][frame]["position"]), [t["name"] for t in tasks]


def simulate(result: taskseq.PlanResult, rate: float, example: str, moved: np.ndarray, seed: int = 0):
    """Runs the executor against an arm that follows its commands one period late, measured
    with uniform noise of 1e-4 rad; moves the object on the way to the grasp (at the example's
    fraction of the time the reference takes to come within 5 mm of its closest approach)."""
    rng = np.random.default_rng(seed)
    obj, tasks = moving_object(example)
    frame = EXAMPLES[example][2]
    distance = np.linalg.norm(result.x_ref - obj, axis=1)
    t_grasp = result.t[int(np.argmax(distance <= distance.min() + 0.005))]
    exe = taskseq.Executor(result, rate=rate)
    arm = [result.q[0].copy()]
    exe.start(arm[0])
    moved_at = None
    while not exe.done:
        if moved_at is None and exe.stage == "track" and exe.phase >= EXAMPLES[example][3] * t_grasp:
            moved_at = exe.phase
            for task in tasks:
                exe.set_frame(task, frame, moved)
                # The simulation runs faster than real time; a 1 kHz loop would go on stepping
                # while the new reference is computed (a few ms), so wait that long here.
                while exe.frame_change_computing:
                    time.sleep(1e-4)
        measured = arm[max(0, len(arm) - 2)] + rng.uniform(-1e-4, 1e-4, len(arm[0]))
        arm.append(exe.step(measured))
    print(f"ran {len(arm) - 1} steps at {rate:g} Hz; the object moved at plan time {moved_at:.2f} s; {exe.stats()}")
    return np.arange(len(arm)) / rate, np.array(arm), t_grasp


def figure(result: taskseq.PlanResult, executed_hand: np.ndarray, obj: np.ndarray, moved: np.ndarray,
           path: pathlib.Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 4.5))
    for a, (i, j) in zip(ax, ((0, 1), (0, 2))):
        a.plot(result.x[:, i], result.x[:, j], label="planned hand (FK of q*)", lw=2)
        a.plot(executed_hand[:, i], executed_hand[:, j], label="executed hand", lw=1)
        a.plot(*obj[[i, j]], "ko", label="object at plan time")
        a.plot(*moved[[i, j]], "r*", ms=12, label="object moved mid-reach")
        a.set_xlabel("xyz"[i] + " (m)")
        a.set_ylabel("xyz"[j] + " (m)")
        a.set_aspect("equal", adjustable="datalim")
    ax[0].legend(fontsize=8)
    fig.suptitle("taskseq.Executor at 1 kHz: the hand follows the moved object")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("execute_sim"))
    parser.add_argument("--rate", type=float, default=1000.0)
    parser.add_argument("--example", choices=sorted(EXAMPLES), default="icub")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    cfg = schedule(args.example)
    result = taskseq.plan(cfg)
    obj, _ = moving_object(args.example)
    moved = obj + np.array([0.0, 0.05, 0.0])
    t, q, t_grasp = simulate(result, args.rate, args.example, moved)
    robot = taskseq.Robot.from_urdf(cfg["robot"]["urdf"], cfg["robot"]["base"], cfg["robot"]["tip"],
                                    joints=result.joint_names)
    hand = robot.fk_batch(q)
    result.write_mcap(args.out / "plan.mcap")
    result.write_executed_mcap(args.out / "executed.mcap", t, q)
    figure(result, hand, obj, moved, args.out / "hand_paths.png")
    print(f"wrote {args.out / 'plan.mcap'}, {args.out / 'executed.mcap'} and {args.out / 'hand_paths.png'}")


if __name__ == "__main__":
    main()
