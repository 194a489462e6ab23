#!/usr/bin/env python3
"""Generates the Franka Panda showcase's demonstrations (`assets/panda/demos/<task>/demo_<m>.csv`).

    python scripts/panda_demos.py [ASSET_FOLDER] [SEED]      (default: assets/panda 3)

Three pose tasks of a kitchen job, each demonstrated 8 times with the cup and the glass somewhere
else every time, synthesized like kinesthetic teaching on the Panda (`panda_link0` ->
`panda_hand_tcp`, 7 joints): damped resolved-rate IK follows a 6-D hand pose while the redundant
joint is pulled towards a posture near the Franka's ready pose that varies between
demonstrations. Each motion is taught at half its nominal pace (`SLOW`), within the Panda's
joint acceleration limits.

- **grasp** (8 s), learned in the cup's frame: from the ready pose above the cup, down onto it
  (the grasp, held from 6.8 s), the hand turning with the cup's yaw;
- **pour** (13.6 s), in the cup's and the glass's frames: hold the grasp, lift the cup, carry it
  above the glass, tilt it by about 80 degrees about the glass's x axis, hold, turn it back and
  hold it upright (from 12.2 s);
- **wipe** (12.6 s), in the glass's and the base frames: from where the pour left the hand (above
  the glass), down to the table and two strokes along y with the palm turned flat.

Every task after the first starts holding the hand where the previous one ended, and the grasp
and the pour end holding it, so that a schedule hands over between them while both stand still.
The cup and the glass stand on the table at places and yaws drawn in a range (cup x 0.45-0.62 m,
y -0.28 to -0.08 m, yaw +-25 deg; glass x 0.42-0.58 m, y 0.05-0.22 m, yaw +-20 deg; a Latin
hypercube over the demonstrations); their poses are in every row as the frame columns
`cup.x ... cup.qw`, `glass.x ... glass.qw`. Each file holds t, the FK position and orientation
(qx, qy, qz, qw) and the joints; every sample is checked against the URDF's joint limits, and
the teacher's hand against its path (1 mm).
"""

import pathlib
import sys

import numpy as np
from scipy.spatial.transform import Rotation

import taskseq

ROOT = pathlib.Path(__file__).resolve().parents[1]
DT = 0.01
N_DEMOS = 8
#: The demonstrations' pace: each task's motion below, in its own seconds, is taught this much
#: slower (within the Panda's joint acceleration limits, 7.5-20 rad/s^2).
SLOW = 2.0
READY = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
#: The hand pointing down (the TCP's z axis along -z of the base), x forward: its ready orientation.
DOWN = Rotation.from_matrix(np.diag([1.0, -1.0, -1.0]))
GRASP = np.array([0.0, 0.0, 0.01])        # the grasp point in the cup's frame (the rim's centre)
ABOVE = np.array([0.0, 0.0, 0.12])        # the approach point above it
LIFTED = np.array([0.0, 0.0, 0.16])       # the cup lifted, in the cup's frame at the grasp
POUR_AT = np.array([0.0, -0.07, 0.17])    # the hand above the glass while pouring, glass frame


def min_jerk(waypoints, t):
    """Minimum-jerk interpolation of (t, vector) waypoints; held outside them."""
    if t <= waypoints[0][0]:
        return np.asarray(waypoints[0][1], float)
    for (t0, p0), (t1, p1) in zip(waypoints, waypoints[1:]):
        if t <= t1:
            u = (t - t0) / (t1 - t0)
            s = u ** 3 * (10 - 15 * u + 6 * u ** 2)
            return np.asarray(p0, float) + s * (np.asarray(p1, float) - np.asarray(p0, float))
    return np.asarray(waypoints[-1][1], float)


def slerp(waypoints, t):
    """Minimum-jerk slerp of (t, Rotation) waypoints; held outside them."""
    if t <= waypoints[0][0]:
        return waypoints[0][1]
    for (t0, r0), (t1, r1) in zip(waypoints, waypoints[1:]):
        if t <= t1:
            u = (t - t0) / (t1 - t0)
            s = u ** 3 * (10 - 15 * u + 6 * u ** 2)
            return r0 * Rotation.from_rotvec(s * (r0.inv() * r1).as_rotvec())
    return waypoints[-1][1]


class Teacher:
    """Resolved-rate IK on the Panda that follows a hand pose with null-space attraction."""

    def __init__(self, robot):
        self.robot = robot

    def step(self, q, p, r, posture, gain):
        pos, rot = self.robot.fk(q)
        J = self.robot.jacobian(q, full=True)
        err = np.concatenate([p - pos, (r * Rotation.from_matrix(rot).inv()).as_rotvec()])
        Jp = J.T @ np.linalg.inv(J @ J.T + 1e-6 * np.eye(6))
        pref = gain * (posture - q)
        dq = Jp @ err + pref - Jp @ (J @ pref)
        # A hand that moves at most 0.05 rad per joint per iteration: the settling is stable.
        return q + dq * min(1.0, 0.05 / max(np.abs(dq).max(), 1e-12))

    def follow(self, times, pose, posture, q0=None):
        """q per sample along `pose(t) -> (position, Rotation)`, from `q0` (default `posture`)
        settled onto the first pose; the tracking error is checked."""
        q = (posture if q0 is None else q0).copy()
        p0, r0 = pose(times[0])
        for _ in range(300):
            q = self.step(q, p0, r0, posture, 0.1)
        out = []
        for t in times:
            p, r = pose(t)
            for _ in range(3):
                q = self.step(q, p, r, posture, 0.05)
            out.append(q.copy())
            pos, rot = self.robot.fk(q)
            miss = np.linalg.norm(pos - p)
            if miss > 1e-3:
                raise SystemExit(f"the teacher misses the hand path by {miss * 1e3:.2f} mm at t = {t}")
        return np.array(out)


def frame_pose(position, yaw_deg):
    return np.asarray(position, float), Rotation.from_euler("z", yaw_deg, degrees=True)


def grasp_pose(cup):
    """The hand's pose at the grasp: DOWN turned with the cup, at the cup's grasp point."""
    c, rc = cup
    return c + rc.apply(GRASP), rc * DOWN


def grasp_task(cup, start, jitter):
    c, rc = cup
    p_grasp, r_grasp = grasp_pose(cup)
    wp = [(0.2, start[0]), (2.2 + jitter[0], c + rc.apply(ABOVE)), (3.4, p_grasp), (4.0, p_grasp)]
    wr = [(0.2, start[1]), (2.2 + jitter[0], r_grasp), (4.0, r_grasp)]
    return lambda t: (min_jerk(wp, t), slerp(wr, t))


def pour_task(cup, glass, tilt_deg, jitter):
    p_grasp, r_grasp = grasp_pose(cup)
    g, rg = glass
    lifted = p_grasp + np.array([0.0, 0.0, LIFTED[2]])
    above = g + rg.apply(POUR_AT)
    upright = rg * DOWN
    tilted = rg * Rotation.from_euler("x", tilt_deg, degrees=True) * DOWN
    wp = [(HOLD, p_grasp), (1.3 + jitter[0], lifted), (2.7 + jitter[1], above), (POUR_END, above)]
    wr = [(HOLD, r_grasp), (1.3 + jitter[0], r_grasp), (2.7 + jitter[1], upright), (4.1, tilted),
          (4.6 + jitter[2], tilted), (6.1, upright), (POUR_END, upright)]
    return lambda t: (min_jerk(wp, t), slerp(wr, t))


#: Every task but the first starts by holding the hand where the previous one left it for this
#: long (its own seconds), and the grasp and the pour end holding it: the hand-over between two
#: tasks' activations happens while both references stand still.
HOLD = 0.3
#: The pour's length (its own seconds): it holds the upright cup above the glass from 6.1 s.
POUR_END = 6.8
#: The wipe's strokes: from 2.1 s to 6.1 s, two back and forth along y; it ends at 6.3 s.
STROKES = (2.1, 6.1)
WIPE_END = 6.3


def stroke(amplitude, t):
    """The stroke's y offset at t: a sine of period 2 s, eased in and out over about 0.4 s so that
    the hand starts and stops at rest."""
    a, b = STROKES
    tau = np.clip(t, a, b) - a
    ease = (1 - np.exp(-(tau / 0.4) ** 2)) * (1 - np.exp(-((b - a - tau) / 0.4) ** 2))
    return amplitude * np.sin(np.pi * tau) * ease


def wipe_task(start, place, amplitude, jitter):
    """From `start` (the pour's end: position, Rotation) down to the table at `place`, the palm
    turning flat on the way, then the strokes."""
    down = np.array(place, float)
    hover = down + np.array([0.0, 0.0, 0.06])
    wp = [(HOLD, start[0]), (1.3 + jitter[0], hover), (STROKES[0], down)]
    wr = [(HOLD, start[1]), (1.3 + jitter[0], DOWN)]
    return lambda t: (min_jerk(wp, t) + np.array([0.0, stroke(amplitude, t), 0.0]), slerp(wr, t))


def slowed(pose):
    """`pose` taught SLOW times slower."""
    return lambda t: pose(t / SLOW)


def write(robot, path, times, qs, frames):
    lo, hi = robot.lower, robot.upper
    bad = np.argwhere((qs < lo) | (qs > hi))
    if len(bad):
        i, j = bad[0]
        raise SystemExit(f"{path}: {robot.joint_names[j]} = {qs[i, j]} outside [{lo[j]}, {hi[j]}] at t = {times[i]}")
    rows = []
    header = ["t", "x", "y", "z", "qx", "qy", "qz", "qw", *robot.joint_names]
    for name, _ in frames:
        header += [f"{name}.{a}" for a in ("x", "y", "z", "qx", "qy", "qz", "qw")]
    for t, q in zip(times, qs):
        p, rot = robot.fk(q)
        quat = Rotation.from_matrix(rot).as_quat()
        quat = quat if quat[3] >= 0 else -quat
        row = [t, *p, *quat, *q]
        for _, (fp, fr) in frames:
            fq = fr.as_quat()
            row += [*fp, *(fq if fq[3] >= 0 else -fq)]
        rows.append(row)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, np.array(rows), delimiter=",", header=",".join(header), comments="", fmt="%.12g")


def main(folder, seed):
    robot = taskseq.Robot.from_urdf(folder / "panda.urdf", "panda_link0", "panda_hand_tcp")
    teacher = Teacher(robot)
    rng = np.random.default_rng(seed)
    ready_p, ready_r = robot.fk(READY)
    start = (ready_p, Rotation.from_matrix(ready_r))
    strata = lambda m: (m + 0.5) / N_DEMOS  # the places cover the range evenly
    perms = [rng.permutation(N_DEMOS) for _ in range(4)]
    for m in range(N_DEMOS):
        u = [strata(p[m]) for p in perms]
        cup = frame_pose([0.45 + 0.17 * strata(m), -0.28 + 0.20 * u[0], 0.05], -25 + 50 * u[1])
        glass = frame_pose([0.42 + 0.16 * u[2], 0.05 + 0.17 * u[3], 0.08], 20 - 40 * strata(m))
        posture = READY + rng.normal(0.0, 0.05, 7)
        jitter = rng.normal(0.0, 0.08, 3)
        t = np.arange(0.0, 4.0 * SLOW + 1e-9, DT)
        qs = teacher.follow(t, slowed(grasp_task(cup, start, jitter)), posture)
        write(robot, folder / "demos" / "grasp" / f"demo_{m}.csv", t, qs, [("cup", cup)])
        t = np.arange(0.0, POUR_END * SLOW + 1e-9, DT)
        tilt = 80 + rng.normal(0.0, 4.0)
        qs = teacher.follow(t, slowed(pour_task(cup, glass, tilt, jitter)), posture, q0=qs[-1])
        write(robot, folder / "demos" / "pour" / f"demo_{m}.csv", t, qs, [("cup", cup), ("glass", glass)])
        place = [0.50 + rng.normal(0, 0.01), 0.0 + rng.normal(0, 0.01), 0.06]
        end, rot = robot.fk(qs[-1])
        wipe = wipe_task((end, Rotation.from_matrix(rot)), place, 0.10 + rng.normal(0, 0.008), jitter)
        t = np.arange(0.0, WIPE_END * SLOW + 1e-9, DT)
        qs = teacher.follow(t, slowed(wipe), posture, q0=qs[-1])
        write(robot, folder / "demos" / "wipe" / f"demo_{m}.csv", t, qs, [("glass", glass)])
    print(f"wrote {N_DEMOS} demonstrations of grasp, pour and wipe into {folder / 'demos'}")


if __name__ == "__main__":
    args = sys.argv[1:]
    main(pathlib.Path(args[0]) if args else ROOT / "assets" / "panda", int(args[1]) if len(args) > 1 else 3)
