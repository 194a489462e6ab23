"""`ik.joint_limits = "hard"` (docs/METHOD.md 9) on a battery of schedules for the iCub (10 joints),
the Panda (7) and a UR5 (6) from example-robot-data: references that drive a joint into its limit,
references too fast for the velocity limit, a start outside a limit, targets no posture within the
limits reaches, and passes near a singularity. Every plan (the optimized one and plain IK) is
checked here, by the plan's own finite differences (`v_n = (q_{n+1} - q_n) / dt`,
`a_n = (q_{n+1} - 2 q_n + q_{n-1}) / dt^2`), against the limits read from the URDF with
ElementTree, not from taskseq."""

import json
import pathlib
import sysconfig
import xml.etree.ElementTree as ET

import numpy as np
import pytest

import taskseq
from conftest import ICUB_URDF, panda_urdf

ERD = pathlib.Path(sysconfig.get_paths()["purelib"]) / "cmeel.prefix" / "share" / "example-robot-data" / "robots"
TOL = 1e-9
DT = 0.01


def chains():
    """(name, URDF, base, tip, a posture away from singularities that the scenarios move
    about: the middle of the range for the iCub, the usual ready poses of the others)."""
    return [
        ("icub", ICUB_URDF, "root_link", "r_hand", None),
        ("panda", panda_urdf(), "panda_link0", "panda_link8", [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]),
        ("ur5", ERD / "ur_description" / "urdf" / "ur5_robot.urdf", "base_link", "tool0", [0.0, -1.57, 1.57, -1.57, -1.57, 0.0]),
    ]


def urdf_limits(urdf, names):
    """(lower, upper, velocity) of the named joints as the URDF writes them (velocity +inf where
    it gives none or 0)."""
    joints = {j.get("name"): j for j in ET.parse(urdf).getroot().findall("joint")}
    lower, upper, velocity = [], [], []
    for n in names:
        lim = joints[n].find("limit")
        continuous = joints[n].get("type") == "continuous"
        lower.append(-np.inf if continuous else float(lim.get("lower")))
        upper.append(np.inf if continuous else float(lim.get("upper")))
        v = float(lim.get("velocity", 0)) if lim is not None else 0.0
        velocity.append(v if v > 0 else np.inf)
    return np.array(lower), np.array(upper), np.array(velocity)


def write_problem(folder, name, urdf, base, tip, path, duration, robot_extra=None, ik_extra=None, optimizer=None):
    """One task whose 3 demonstrations follow the joint path `path(t)` (N x d) with small
    offsets, their hand positions by FK; returns the schedule path. `path` may return a pair
    (hand path's joints, recorded joints): the hand then follows the first and the joint
    reference the second."""
    robot = taskseq.Robot.from_urdf(urdf, base, tip)
    header = "t,x,y,z," + ",".join(robot.joint_names)
    (folder / "demos").mkdir(parents=True, exist_ok=True)
    t = np.arange(0.0, duration + 1e-9, 0.02)
    for m in range(3):
        p = path(t)
        q_hand, q = p if isinstance(p, tuple) else (p, p)
        offset = 0.01 * m * np.sin(t)[:, None]
        rows = np.column_stack([t, robot.fk_batch(q_hand + offset), q + offset])
        np.savetxt(folder / "demos" / f"demo_{m}.csv", rows, delimiter=",", header=header, comments="", fmt="%.17g")
    cfg = {
        "robot": {"urdf": str(urdf), "base": base, "tip": tip, **(robot_extra or {})},
        "time": {"duration": duration, "dt": DT},
        "tasks": [{"name": name, "demos": ["demos/*.csv"], "gmm": {"components": 4}}],
        "activation": {"keyframes": {name: [[0, 1], [duration, 1]]}},
        "ik": {"joint_limits": "hard", "tracking_tolerance": 2.0, **(ik_extra or {})},
        "optimizer": optimizer or {"method": "auto", "updates": 4, "rollouts": 4, "repetitions": 1, "max_evaluations": 16},
    }
    schedule = folder / "schedule.json"
    schedule.write_text(json.dumps(cfg))
    return schedule


def scenarios(urdf, base, tip, ready):
    """(label, joint path, duration, robot fields, ik fields, whether the reference is feasible
    within the limits, whether the start is outside)."""
    robot = taskseq.Robot.from_urdf(urdf, base, tip)
    lower, upper, _ = urdf_limits(urdf, robot.joint_names)
    lo, hi = np.maximum(lower, -2.5), np.minimum(upper, 2.5)
    mid = 0.5 * (lo + hi) if ready is None else np.array(ready)
    d = len(mid)
    span = hi - lo
    direction = np.cos(np.arange(d) * 1.3)
    # The joint driven into its limit: the one whose upper limit is nearest the posture.
    k = int(np.argmin(np.where(np.isfinite(upper), upper - mid, np.inf)))
    accel = {"acceleration_limits": 20.0}

    def rest_to_rest(t, duration):
        # 0 -> 1 -> 0 starting and ending at rest: a robot that starts still can follow it.
        return np.sin(np.pi * t / duration) ** 2

    def gentle(t, duration):
        return mid[None, :] + 0.1 * span[None, :] * rest_to_rest(t, duration)[:, None] * direction[None, :]

    def through_limit(t):
        q = gentle(t, 4.0)
        # Joint k from mid to 0.3 rad beyond its upper limit and back.
        q[:, k] = mid[k] + (upper[k] - mid[k] + 0.3) * np.sin(np.pi * t / 4.0)
        return q

    def into_limit(t):
        # The hand follows a path within the limits (joint k up to 0.05 rad below its upper
        # one); the recorded joint k goes 0.3 rad past it, so the joint reference, which the
        # optimizer follows in the null space, drives it into the limit.
        hand = gentle(t, 4.0)
        hand[:, k] = mid[k] + (upper[k] - mid[k] - 0.05) * rest_to_rest(t, 4.0)
        return hand, through_limit(t)

    def fast(t):
        return mid[None, :] + 0.25 * span[None, :] * np.sin(2 * np.pi * t / 1.0)[:, None] * direction[None, :]

    def beyond(t):
        # Every joint with finite limits 0.4 rad past its upper one: no posture within reaches it.
        q = gentle(t, 3.0)
        out = np.isfinite(upper)
        q[:, out] = upper[out] + 0.4 + 0.05 * np.sin(t)[:, None]
        return q

    def stretched(t):
        # The elbow (the joint with the most leverage on reach is not known per robot: every
        # joint but the first goes to the end of its range nearest 0, the straightest pose).
        q = gentle(t, 3.0)
        straight = np.clip(0.0, lo, hi)
        s = np.sin(np.pi * t / 3.0)[:, None]
        q[:, 1:] = (1 - s) * q[:, 1:] + s * straight[None, 1:]
        return q

    start = {robot.joint_names[i]: float(gentle(np.zeros(1), 4.0)[0, i]) for i in range(d)}
    start[robot.joint_names[k]] = float(upper[k] + 0.2)
    return [
        # Position limits alone: the velocity and acceleration limits are generous, since the
        # blended reference starts moving and a robot at rest needs a few steps to catch up
        # with a tight acceleration limit (too_fast tests those).
        ("into_limit", into_limit, 4.0, {"velocity_limits": 20.0, "acceleration_limits": 500.0, "allow_fk_mismatch": True}, {}, True, False),
        ("through_limit", through_limit, 4.0, accel, {}, False, False),
        ("too_fast", fast, 2.0, {"velocity_limits": 0.5, "acceleration_limits": 5.0}, {}, False, False),
        ("start_outside", lambda t: gentle(t, 4.0), 4.0, {"velocity_limits": 1.0, "acceleration_limits": 5.0}, {"initial": start}, False, True),
        ("unreachable", beyond, 3.0, accel, {}, False, True),
        ("near_singular", stretched, 3.0, accel, {}, False, False),
    ]


def check_trajectory(q, lower, upper, velocity, acceleration, start_outside, label):
    v = np.diff(q, axis=0) / DT
    a = (q[2:] - 2 * q[1:-1] + q[:-2]) / DT**2
    assert np.all(np.abs(v) <= velocity[None, :] + TOL), f"{label}: velocity excess {np.max(np.abs(v) - velocity):.3e}"
    assert np.all(np.abs(a) <= acceleration[None, :] + TOL), f"{label}: acceleration excess {np.max(np.abs(a) - acceleration):.3e}"
    excess = np.maximum(q - upper[None, :], lower[None, :] - q)
    for j in range(q.shape[1]):
        e = excess[:, j]
        if e[0] <= TOL:
            assert np.all(e <= TOL), f"{label}: joint {j} leaves its range by {e.max():.3e}"
            continue
        # A joint that starts outside returns at the allowed rates, never moving further out,
        # and once inside it stays.
        assert start_outside, f"{label}: joint {j} starts {e[0]:.3e} outside"
        assert np.all(np.diff(np.maximum(e, 0.0)) <= TOL), f"{label}: joint {j} moved further out"
        back = int(np.argmax(e <= TOL))
        assert e[back] <= TOL and np.all(e[back:] <= TOL), f"{label}: joint {j} never back inside, or left again"


@pytest.mark.parametrize("chain", chains(), ids=lambda c: c[0])
def test_hard_limits_hold_on_every_scenario(chain, tmp_path):
    name, urdf, base, tip, ready = chain
    cases = scenarios(urdf, base, tip, ready)
    for label, path, duration, robot_extra, ik_extra, feasible, outside in cases:
        folder = tmp_path / label
        # The optimizer must get far enough to pull joint k to its limit in `into_limit`.
        optimizer = {"method": "lbfgs", "repetitions": 1, "max_evaluations": 60} if label == "into_limit" else None
        schedule = write_problem(folder, label, urdf, base, tip, path, duration, robot_extra, ik_extra, optimizer)
        r = taskseq.plan(schedule, threads=1, seed=0)
        s = r.summary()
        lower, upper, velocity = urdf_limits(urdf, r.joint_names)
        if "velocity_limits" in robot_extra:
            velocity = np.full(len(lower), robot_extra["velocity_limits"])
        acceleration = np.full(len(lower), robot_extra["acceleration_limits"])
        tag = f"{name}/{label}"
        for q, which in [(r.q, "q*"), (r.q_ik, "plain IK")]:
            check_trajectory(q, lower, upper, velocity, acceleration, outside, f"{tag} {which}")
        for field in ("velocity_limit_violations", "acceleration_limit_violations"):
            assert s[field] == 0 and s[field + "_ik"] == 0, (tag, field, s[field], s[field + "_ik"])
        if outside:
            assert any("outside its limits" in w for w in s["warnings"]), s["warnings"]
        else:
            assert s["joint_limit_violations"] == 0 and s["joint_limit_violations_ik"] == 0, tag
        if feasible:
            assert s["task_scaled_steps"] == 0, (tag, s["task_scaled_steps"], s["task_scale_min"])
            assert s["tracking_error_max_m"] < 1e-3, (tag, s["tracking_error_max_m"])
        if label in ("too_fast", "unreachable"):
            assert s["saturated_steps_ik"] > 0, (tag, "the box never acted")
        if label == "into_limit":
            assert s["saturated_steps"] > 0 or s["limit_penalty_final"] > 0, (tag, "the joint reference never reached the limit")
        if label == "too_fast":
            assert s["task_scaled_steps_ik"] > 0 and s["task_scale_min_ik"] < 1.0, tag
