#!/usr/bin/env python3
"""Multi-start L-BFGS (docs/METHOD.md 6.5): best cost and wall time for 1, 2, 4 and 8 starts on
1 and 2 threads, on the shipped iCub example and the 5-joint test arm; then, on the iCub example,
8 starts against 1 over 5 seeds (EXPERIMENTS.md).

Wall time is the whole `taskseq.plan` call (loading, EM, GMR, blending and the optimization), the
median of `--repeat` runs (default 3).

    .venv/bin/python scripts/multistart.py            (after scripts/test.sh installed the wheel)
"""

import argparse
import json
import pathlib
import statistics
import sys
import tempfile
import time

import taskseq

from scenarios import arm5, icub  # noqa: E402

def plan(base, starts, threads, seed=0):
    cfg = json.loads(json.dumps(base))
    cfg["optimizer"] = {"method": "lbfgs", "repetitions": starts, "seed": seed}
    t0 = time.perf_counter()
    r = taskseq.plan(cfg, threads=threads)
    return r, time.perf_counter() - t0


def table(name, base, repeat):
    print(f"\n### {name}\n")
    print("| starts | best J | ratio to plain IK | best start | evaluations (total) | wall, 1 thread [s] | wall, 2 threads [s] |")
    print("| ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for starts in (1, 2, 4, 8):
        walls = {}
        for threads in (1, 2):
            runs = [plan(base, starts, threads) for _ in range(repeat)]
            walls[threads] = statistics.median(w for _, w in runs)
            r = runs[0][0]
        s = r.summary()
        print(f"| {starts} | {r.cost_final:.0f} | {r.cost_final / r.cost_initial:.4f} | {s['best_repetition']} | {s['evaluations']} | {walls[1]:.2f} | {walls[2]:.2f} |")


def seeds(base):
    one, _ = plan(base, 1, 2)
    lower = []
    print("\n| seed | 1 start | 8 starts | lower by |")
    print("| ---: | ---: | ---: | ---: |")
    for seed in range(5):
        eight, _ = plan(base, 8, 2, seed)
        lower.append(one.cost_final - eight.cost_final)
        print(f"| {seed} | {one.cost_final:.1f} | {eight.cost_final:.1f} | {lower[-1]:.1f} |")
    strictly = sum(1 for v in lower if v > 0)
    print(f"\n8 starts are strictly lower on {strictly} of 5 seeds; mean gain {statistics.mean(lower):.1f} "
          f"({statistics.mean(lower) / one.cost_final * 100:.2f} % of the 1-start cost)")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    table("iCub pick-and-clean (`assets/icub/pick_and_clean.json`)", icub(), args.repeat)
    with tempfile.TemporaryDirectory() as d:
        table("5-joint arm, reach + wipe (`tests/fixtures/arm5.urdf`)", arm5(pathlib.Path(d)), args.repeat)
    seeds(icub())
    return 0


if __name__ == "__main__":
    sys.exit(main())
