"""Whole-sequence demonstrations of the iCub's right arm made from known switch times: the
`taskseq sequence learn` example of docs/recordings.md and the learned schedule's end-to-end test
(tests/python/test_learn_sequence.py).

    python scripts/sequence_demos.py OUT    # OUT/runs/run_<i>.csv, OUT/base.json, OUT/truth.json

Three tasks in joint space, each of its own character, from a posture of the shipped cleaning
demonstrations: a reach (minimum-jerk to a posture forward), a wipe (the shoulder circling three times
about that posture), a place (minimum-jerk to a third posture
with the shoulder lifting on the way). Each task's duration is its nominal one scaled by a factor
drawn in [1 - warp, 1 + warp]; the joints get uniform noise. The truth is when each task starts.
"""

import json
import pathlib
import sys

import numpy as np

DT = 0.01
JOINTS = ["torso_pitch", "torso_roll", "torso_yaw", "r_shoulder_pitch", "r_shoulder_roll",
          "r_shoulder_yaw", "r_elbow", "r_wrist_prosup", "r_wrist_pitch", "r_wrist_yaw"]
#: The first posture of assets/icub/demos/cleaning/demo_0.csv.
Q0 = np.array([0.42422596006327845, 0.08092710558971261, 0.12841227946294193, -0.6682378656673548,
               0.9093526521508146, 0.3741425868979919, 1.2858599496695606, -0.27857026319826605,
               -0.506461969784365, 0.0624921880526094])
Q1 = Q0 + np.array([0.05, 0.0, 0.1, -0.35, 0.2, 0.1, -0.4, 0.1, 0.1, 0.0])
Q2 = Q0 + np.array([-0.05, 0.05, -0.15, -0.1, 0.35, -0.1, 0.1, 0.0, -0.1, 0.05])
#: Nominal durations (s).
NOMINAL = (3.0, 4.0, 3.0)
NAMES = ("reach", "wipe", "place")


def _min_jerk(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return s ** 3 * (10 - 15 * s + 6 * s ** 2)


def demonstration(rng: np.random.Generator, warp: float = 0.2, noise: float = 2e-4):
    """One demonstration: (t, q rows, switch times)."""
    durations = np.array([d * rng.uniform(1 - warp, 1 + warp) for d in NOMINAL])
    starts = np.concatenate([[0.0], np.cumsum(durations)[:-1]])
    n = int(round(durations.sum() / DT))
    t = np.arange(n) * DT
    q = np.empty((n, len(Q0)))
    for i, ti in enumerate(t):
        k = min(int(np.searchsorted(starts, ti, side="right")) - 1, 2)
        s = (ti - starts[k]) / durations[k]
        if k == 0:
            q[i] = Q0 + _min_jerk(s) * (Q1 - Q0)
        elif k == 1:
            phase = 2 * np.pi * 3.0 * s
            q[i] = Q1.copy()
            q[i, 4] += 0.12 * np.sin(phase)
            q[i, 5] += 0.12 * (1 - np.cos(phase))
        else:
            q[i] = Q1 + _min_jerk(s) * (Q2 - Q1)
            q[i, 3] += -0.15 * np.sin(np.pi * np.clip(s, 0, 1))
    q += noise * rng.uniform(-1, 1, q.shape)
    return t, q, starts[1:]


def write(folder, count: int = 6, seed: int = 0, warp: float = 0.2):
    """`count` demonstrations as joint-only CSVs `folder/run_<i>.csv` (t and the joints); returns
    the true switch times and the demonstrations' durations."""
    rng = np.random.default_rng(seed)
    switches, durations = [], []
    for i in range(count):
        t, q, s = demonstration(rng, warp)
        rows = np.column_stack([t, q])
        np.savetxt(f"{folder}/run_{i}.csv", rows, delimiter=",", header="t," + ",".join(JOINTS),
                   comments="", fmt="%.17g")
        switches.append(s)
        durations.append(len(t) * DT)
    return np.array(switches), np.array(durations)


def true_activations(switches: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """The activations docs/METHOD.md 12.4 builds from the true switch times (rows of K)."""
    from scipy.stats import norm
    mean, std = switches.mean(axis=0), switches.std(axis=0)
    k = switches.shape[1] + 1
    out = np.empty((len(grid), k))
    for n, t in enumerate(grid):
        below = 0.0  # "still before switch j-1"; still before switch j is at least as likely
        for j in range(k):
            b = 1.0 if j == k - 1 else max(1 - norm.cdf((t - mean[j]) / max(std[j], DT)), below)
            out[n, j] = b - below
            below = b
    return out


def main(out: str) -> None:
    """Six demonstrations, a base schedule for them and the truth (switch times, durations)."""
    root = pathlib.Path(out)
    (root / "runs").mkdir(parents=True, exist_ok=True)
    switches, durations = write(root / "runs")
    urdf = pathlib.Path(__file__).resolve().parent.parent / "assets" / "icub" / "model.urdf"
    base = {"robot": {"urdf": str(urdf), "base": "root_link", "tip": "r_hand"}, "time": {"dt": DT},
            "optimizer": {"method": "auto", "seed": 0}}
    (root / "base.json").write_text(json.dumps(base, indent=2) + "\n")
    truth = {"tasks": list(NAMES), "switch_times": switches.tolist(), "durations": durations.tolist()}
    (root / "truth.json").write_text(json.dumps(truth, indent=2) + "\n")
    print(f"wrote {len(switches)} demonstrations to {root / 'runs'}, {root / 'base.json'} and {root / 'truth.json'}")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: sequence_demos.py OUT")
    main(sys.argv[1])
