#!/usr/bin/env python3
"""Compares the optimizers at equal budgets of cost evaluations (EXPERIMENTS.md, issue #10).

Two scenarios: the shipped iCub example and the 5-joint test arm's two-task problem
(tests/fixtures/arm5.urdf, demonstrations made by FK). For each method, 5 seeds x 1 repetition
with `optimizer.max_evaluations` = 100 exploration rollouts; reported: the improvement
`J(Theta = 0) - best J seen` after 20, 50 and 100 rollouts (mean ± std over seeds), wall time,
tracking error and joint-limit violations of the returned plan.

    .venv/bin/python scripts/compare_optimizers.py
"""

import json
import pathlib
import statistics
import sys
import tempfile
import time

import taskseq

from scenarios import arm5, icub  # noqa: E402

METHODS = [
    ("pi2 (paper: 1e-2, paper weighting)", {"method": "pi2", "rollouts": 5, "noise_variance": 1e-2, "weighting": "paper"}),
    ("pi2 (1e-4, paper weighting)", {"method": "pi2", "rollouts": 5, "noise_variance": 1e-4, "weighting": "paper"}),
    ("pi2-cma (1e-4, L = 5)", {"method": "pi2-cma", "rollouts": 5, "noise_variance": 1e-4}),
    ("cmaes (sigma0 = 1e-2, lambda = 10)", {"method": "cmaes", "rollouts": 10, "noise_variance": 1e-4}),
    ("lbfgs (exact gradient, first step 0.1)", {"method": "lbfgs", "rollouts": 5, "noise_variance": 1e-4}),
]

def best_after(hist, evals, budget):
    return min(c for c, e in zip(hist, evals) if e <= budget)


def compare(name, base, joint_limits):
    print(f"\n### {name} (ik.joint_limits = {joint_limits})\n")
    print("| method | improvement @20 | @50 | @100 | wall [s] | tracking [mm] | limit violations |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for label, opt in METHODS:
        rows = {20: [], 50: [], 100: []}
        walls, tracks, viols = [], [], []
        for seed in range(5):
            cfg = json.loads(json.dumps(base))
            cfg.setdefault("ik", {})["joint_limits"] = joint_limits
            cfg["optimizer"] = {**cfg.get("optimizer", {}), **opt, "repetitions": 1, "updates": 100, "max_evaluations": 100, "seed": seed}
            t0 = time.perf_counter()
            r = taskseq.plan(cfg, threads=2)
            walls.append(time.perf_counter() - t0)
            s = r.summary()
            hist, evals = s["cost_history"][0], s["cost_history_evaluations"][0]
            for b in rows:
                rows[b].append(s["cost_initial"] - best_after(hist, evals, b))
            tracks.append(s["tracking_error_max_m"] * 1e3)
            viols.append(s["joint_limit_violations"])
        cells = [f"{statistics.mean(v):.0f} ± {statistics.pstdev(v):.0f}" for v in rows.values()]
        print(f"| {label} | {' | '.join(cells)} | {statistics.mean(walls):.2f} | {max(tracks):.3f} | {sum(viols)} over 5 seeds |")


def main():
    compare("iCub pick-and-clean", icub("pick_and_clean_paper.json"), "ignore")
    compare("iCub pick-and-clean", icub("pick_and_clean_paper.json"), "avoid")
    with tempfile.TemporaryDirectory() as d:
        compare("5-joint arm, reach + wipe", arm5(pathlib.Path(d)), "avoid")
    return 0


if __name__ == "__main__":
    sys.exit(main())
