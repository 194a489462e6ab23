#!/usr/bin/env python3
"""Regenerates the tables of EXPERIMENTS.md on the shipped iCub examples.

For each optimizer setting: the Theta = 0 cost, the final cost of each repetition (mean and std),
the returned plan's cost and its ratio to Theta = 0, tracking error, the RMS distance of q* (and of
plain IK) to the active task's demonstrated joint mean, joint-limit violations and wall time.

    .venv/bin/python scripts/experiments.py            (after scripts/test.sh installed the wheel)
    .venv/bin/python scripts/experiments.py --pose     (the pose example, pour_and_wipe.json)
"""

import copy
import json
import pathlib
import statistics
import sys
import time

import numpy as np

import taskseq

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from scenarios import icub  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
BASE = ROOT / "assets" / "icub" / "pick_and_clean_paper.json"
DEFAULT = ROOT / "assets" / "icub" / "pick_and_clean.json"


def rms_to_active_task(r, q):
    """RMS over steps and joints of q minus the joint GMR mean of the most active task."""
    refs = r.task_references()
    names = r.task_names
    active = np.argmax(r.activations, axis=1)
    target = np.stack([refs[names[k]]["q_mean"][n] for n, k in enumerate(active)])
    return float(np.sqrt(np.mean((q - target) ** 2)))


def run(label, edit, threads=2, limits=None, base=BASE):
    cfg = icub(base.name)
    if limits:
        cfg["ik"]["joint_limits"] = limits
    edit(cfg["optimizer"])
    t0 = time.perf_counter()
    r = taskseq.plan(cfg, threads=threads)
    wall = time.perf_counter() - t0
    s = r.summary()
    finals = [h[-1] for h in s["cost_history"]]
    return {
        "label": label,
        "initial": r.cost_initial,
        "final_mean": statistics.mean(finals),
        "final_std": statistics.pstdev(finals),
        "best": r.cost_final,
        "ratio": r.cost_final / r.cost_initial,
        "tracking_mm": r.tracking_error_max * 1e3,
        "rms_opt": rms_to_active_task(r, r.q),
        "rms_ik": rms_to_active_task(r, r.q_ik),
        "viol": s["joint_limit_violations"],
        "viol_ik": s["joint_limit_violations_ik"],
        "wall_s": wall,
        "optimize_s": s["timings"]["optimize_s"],
    }


def pose_table():
    """Plain IK against the optimized plan on the pose example (`pour_and_wipe.json`, defaults)."""
    cfg = icub("pour_and_wipe.json")
    t0 = time.perf_counter()
    r = taskseq.plan(cfg, threads=2)
    wall = time.perf_counter() - t0
    s = r.summary()
    print("| plan | J | max position error [mm] | max orientation error [deg] | RMS to active task [rad] | limit violations |")
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    print(f"| plain IK (Theta = 0) | {r.cost_initial:.0f} | {s['tracking_error_max_ik_m'] * 1e3:.3f} | "
          f"{np.degrees(s['orientation_error_max_ik_rad']):.4f} | {rms_to_active_task(r, r.q_ik):.4f} | {s['joint_limit_violations_ik']} |")
    print(f"| optimized ({s['optimizer_method']}) | {r.cost_final:.0f} | {s['tracking_error_max_m'] * 1e3:.3f} | "
          f"{np.degrees(s['orientation_error_max_rad']):.4f} | {rms_to_active_task(r, r.q):.4f} | {s['joint_limit_violations']} |")
    print(f"\nratio {r.cost_final / r.cost_initial:.3f}; largest blended rotation in one step "
          f"{np.degrees(s['orientation_jump_max_rad']):.2f} deg at t = {s['orientation_jump_max_t']:.2f} s; wall {wall:.1f} s")
    return 0


def main():
    if "--pose" in sys.argv[1:]:
        return pose_table()
    rows = [
        run("paper: Sigma_eps = 1e-2 I, paper weighting", lambda o: None),
        run("Sigma_eps = 1e-3 I, paper weighting", lambda o: o.update(noise_variance=1e-3)),
        run("Sigma_eps = 1e-4 I, paper weighting", lambda o: o.update(noise_variance=1e-4)),
        run("Sigma_eps = 1e-3 I, pi-bb weighting", lambda o: o.update(noise_variance=1e-3, weighting="pi-bb")),
        run("lbfgs, exact gradient, 1 start, 100 evaluations, joint limits avoided", lambda o: o.update(method="lbfgs", noise_variance=1e-4, max_evaluations=100, repetitions=1), limits="avoid"),
        run("default (`pick_and_clean.json`): auto chose lbfgs, 5 starts x 100 evaluations, joint limits avoided", lambda o: None, base=DEFAULT),
    ]
    print("| setting | J(Theta=0) | final J per repetition (mean ± std) | returned J | ratio | tracking [mm] | RMS q* to active task [rad] | RMS plain IK [rad] | limit violations q* / IK | wall [s] |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for x in rows:
        print(f"| {x['label']} | {x['initial']:.0f} | {x['final_mean']:.0f} ± {x['final_std']:.0f} | {x['best']:.0f} | {x['ratio']:.3f} | {x['tracking_mm']:.3f} | {x['rms_opt']:.4f} | {x['rms_ik']:.4f} | {x['viol']} / {x['viol_ik']} | {x['wall_s']:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
