#!/usr/bin/env python3
"""Measures the Franka Panda showcase (`assets/panda/pour_and_wipe.json`) and prints the tables of
EXPERIMENTS.md's Panda section; tests/python/test_panda.py asserts the same measurements.

    python scripts/panda_showcase.py          (after scripts/test.sh installed the wheel)

The schedule is planned at its own cup and glass poses and at four held-out pairs (each drawn in
the demonstrated ranges, none a demonstration's): per plan, what the hand misses by where the job
needs it (at the grasp, above the glass while pouring and after it, the pour's tilt), the tracking
of the blended reference, the cost against plain IK (Theta = 0), the joint limits, and whether
libfranka's rate limiter would change the 1 kHz output (tests/python/libfranka.py's
port of `limitRate`). Then the same plans with the frames multiplied as joint Gaussians
(`gmm.frames_product = "joint"`, docs/METHOD.md 8.7), the reason the schedule asks for
`"conditional"`.
"""

from __future__ import annotations

import json
import pathlib
import sys

import numpy as np
from scipy.spatial.transform import Rotation

import taskseq

ROOT = pathlib.Path(__file__).resolve().parents[1]
PANDA = ROOT / "assets" / "panda"
SCHEDULE = PANDA / "pour_and_wipe.json"
sys.path.insert(0, str(ROOT / "tests" / "python"))
from libfranka import franka_stream  # noqa: E402  (the port of libfranka's limitRate)

#: The hand pointing down, x forward (scripts/panda_demos.py's DOWN).
DOWN = Rotation.from_matrix(np.diag([1.0, -1.0, -1.0]))
#: Where the job needs the hand, in the objects' frames (scripts/panda_demos.py).
GRASP = np.array([0.0, 0.0, 0.01])
POUR_AT = np.array([0.0, -0.07, 0.17])
TILT_DEG = 80.0
#: Plan times (s) of the grasp's hold, the tilted cup's hold and the upright cup above the glass:
#: the middle of each hold in the demonstrations' timing (8 s grasp, the pour from 8 s, taught at
#: half speed).
T_GRASP = 7.4
T_TILTED = 8.0 + 2.0 * 4.35
T_UPRIGHT = 8.0 + 2.0 * 6.45

#: Held-out (cup, glass) poses: position and yaw in degrees.
HELD_OUT = [
    (([0.50, -0.20, 0.05], -10.0), ([0.46, 0.10, 0.08], 10.0)),
    (([0.58, -0.12, 0.05], 18.0), ([0.55, 0.18, 0.08], -15.0)),
    (([0.47, -0.25, 0.05], 5.0), ([0.50, 0.20, 0.08], 0.0)),
    (([0.56, -0.10, 0.05], -20.0), ([0.44, 0.08, 0.08], -5.0)),
]


def schedule(frames_product: str | None = None) -> dict:
    """The shipped schedule with absolute paths (and, given, another `gmm.frames_product`)."""
    cfg = json.loads(SCHEDULE.read_text())
    cfg["robot"]["urdf"] = str(PANDA / cfg["robot"]["urdf"])
    for task in cfg["tasks"]:
        task["demos"] = [str(PANDA / d) for d in task["demos"]]
        if frames_product and len(task.get("frames", [])) > 1:
            task["gmm"]["frames_product"] = frames_product
    return cfg


def frame(position, yaw_deg) -> dict:
    q = Rotation.from_euler("z", yaw_deg, degrees=True).as_quat()
    return {"position": list(map(float, position)), "orientation": q.tolist()}


def nominal_poses() -> tuple[dict, dict]:
    """The schedule's own cup and glass poses."""
    tasks = {t["name"]: t for t in json.loads(SCHEDULE.read_text())["tasks"]}
    return tasks["pour"]["frames_at_plan"]["cup"], tasks["pour"]["frames_at_plan"]["glass"]


def frames_at_plan(cup: dict, glass: dict) -> dict:
    """Every task's frames at these poses."""
    return {"grasp": {"cup": cup}, "pour": {"cup": cup, "glass": glass}, "wipe": {"glass": glass}}


def rotation(f: dict) -> Rotation:
    return Rotation.from_quat(f["orientation"])


def at(result: taskseq.PlanResult, t: float) -> int:
    return int(np.argmin(np.abs(result.t - t)))


def angle_deg(a: Rotation, b: Rotation) -> float:
    return float(np.degrees((a * b.inv()).magnitude()))


def measure(result: taskseq.PlanResult, cup: dict, glass: dict) -> dict:
    """The job's misses and the plan's figures of merit for one plan."""
    s = result.summary()
    cup_p, glass_p = np.array(cup["position"]), np.array(glass["position"])
    hand = lambda t: (result.x[at(result, t)], Rotation.from_quat(result.x_quat[at(result, t)]))
    p, r = hand(T_GRASP)
    grasp_miss = float(np.linalg.norm(p - (cup_p + rotation(cup).apply(GRASP))))
    grasp_angle = angle_deg(r, rotation(cup) * DOWN)
    above = glass_p + rotation(glass).apply(POUR_AT)
    p, r = hand(T_UPRIGHT)
    pour_miss = float(np.linalg.norm(p - above))
    p_tilted, r_tilted = hand(T_TILTED)
    tilted = rotation(glass) * Rotation.from_euler("x", TILT_DEG, degrees=True) * DOWN
    _, q1k, _, _ = result.resample(rate=1000.0)
    executed = franka_stream(q1k)
    return {
        "grasp_miss_m": grasp_miss,
        "grasp_orientation_deg": grasp_angle,
        "pour_miss_m": pour_miss,
        "tilted_miss_m": float(np.linalg.norm(p_tilted - above)),
        "tilt_orientation_deg": angle_deg(r_tilted, tilted),
        "tracking_m": s["tracking_error_max_m"],
        "orientation_deg": float(np.degrees(s["orientation_error_max_rad"])),
        "cost_plain_ik": s["cost_initial"],
        "cost": s["cost_final"],
        "violations": s["joint_limit_violations"] + s["velocity_limit_violations"] + s["acceleration_limit_violations"],
        "task_scaled_steps": s["task_scaled_steps"],
        "limit_rate_change": float(np.max(np.abs(executed - q1k))),
        "samples_1khz": len(q1k),
        "optimizer": s["optimizer_method"],
    }


def plan_at(cup: dict, glass: dict, frames_product: str | None = None) -> taskseq.PlanResult:
    return taskseq.plan(schedule(frames_product), frames_at_plan=frames_at_plan(cup, glass))


def plan_unlimited(cup: dict, glass: dict, frames_product: str) -> taskseq.PlanResult:
    """The plan with `ik.joint_limits = "ignore"`: its references, whatever the arm can follow."""
    cfg = schedule(frames_product)
    cfg["ik"] = {"joint_limits": "ignore"}
    return taskseq.plan(cfg, frames_at_plan=frames_at_plan(cup, glass))


def held_out_poses() -> list[tuple[dict, dict]]:
    return [(frame(*c), frame(*g)) for c, g in HELD_OUT]


def reference_turn_rate(result: taskseq.PlanResult) -> float:
    """The pour's own orientation reference (its model reproduced for the plan's frames and
    regressed on its clock, before blending): its fastest turn (rad/s)."""
    r = Rotation.from_quat(result.task_references()["pour"]["quat_mean"])
    return float(np.max((r[1:] * r[:-1].inv()).magnitude()) / (result.t[1] - result.t[0]))


def demonstrated_turn_rate() -> float:
    """The pour demonstrations' fastest hand turn (rad/s)."""
    fastest = 0.0
    for path in sorted((PANDA / "demos" / "pour").glob("*.csv")):
        header = path.read_text().splitlines()[0].split(",")
        table = np.loadtxt(path, delimiter=",", skiprows=1)
        r = Rotation.from_quat(table[:, [header.index(a) for a in ("qx", "qy", "qz", "qw")]])
        fastest = max(fastest, float(np.max((r[1:] * r[:-1].inv()).magnitude() / np.diff(table[:, 0]))))
    return fastest


def main() -> None:
    rows = [("schedule's poses", *nominal_poses())]
    rows += [(f"held-out {i + 1}", c, g) for i, (c, g) in enumerate(held_out_poses())]
    print("| cup, glass | grasp miss [mm] | grasp orientation [°] | above the glass, tilted / upright [mm] | tilt [°] "
          "| tracking [mm] | orientation [°] | plain IK cost → plan (optimizer) | violations, scaled steps "
          "| limitRate change [rad] |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for label, cup, glass in rows:
        m = measure(plan_at(cup, glass), cup, glass)
        print(f"| {label} | {m['grasp_miss_m'] * 1e3:.2f} | {m['grasp_orientation_deg']:.3f} "
              f"| {m['tilted_miss_m'] * 1e3:.2f} / {m['pour_miss_m'] * 1e3:.2f} "
              f"| {m['tilt_orientation_deg']:.1f} | {m['tracking_m'] * 1e3:.3f} | {m['orientation_deg']:.4f} "
              f"| {m['cost_plain_ik']:.4g} → {m['cost']:.4g} ({m['cost'] / m['cost_plain_ik']:.3f}, {m['optimizer']}) "
              f"| {m['violations']}, {m['task_scaled_steps']} | {m['limit_rate_change']:.1e} |")
    print("\nThe pour's own orientation reference with `gmm.frames_product = \"joint\"` (pour and wipe); its"
          f" demonstrations' hand turns at most {demonstrated_turn_rate():.2f} rad/s:\n")
    print("| cup, glass | fastest turn, conditional [rad/s] | joint [rad/s] | joint, planned under the limits |")
    print("| --- | --- | --- | --- |")
    for label, cup, glass in rows:
        good = reference_turn_rate(plan_at(cup, glass))
        bad = reference_turn_rate(plan_unlimited(cup, glass, "joint"))
        try:
            plan_at(cup, glass, "joint")
            limited = "planned"
        except taskseq.TaskseqError as e:
            limited = "refused: " + str(e).split(";")[0].split(": ", 1)[-1]
        print(f"| {label} | {good:.2f} | {bad:.2f} | {limited} |")

if __name__ == "__main__":
    main()
