#!/usr/bin/env python3
"""Regenerates the tables of EXPERIMENTS.md on the shipped iCub examples.

For each optimizer setting: the Theta = 0 cost, the final cost of each repetition (mean and std),
the returned plan's cost and its ratio to Theta = 0, tracking error, the RMS distance of q* (and of
plain IK) to the active task's demonstrated joint mean, joint-limit violations and wall time.

    .venv/bin/python scripts/experiments.py            (after scripts/test.sh installed the wheel)
    .venv/bin/python scripts/experiments.py --pose     (the pose example, pour_and_wipe.json)
    .venv/bin/python scripts/experiments.py --frames   (reach_and_place.json: the task-parameterized
                                                        model against the plain GMM; writes
                                                        docs/experiments/frames/adaptation.svg)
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


def _reach_demos(folder):
    import csv

    out = []
    for path in sorted((ROOT / "assets" / "icub" / "demos" / folder).glob("*.csv")):
        with open(path) as f:
            rows = list(csv.DictReader(f))
        col = lambda k: np.array([float(r[k]) for r in rows])  # noqa: E731
        frames = {f: np.stack([col(f"{f}.x"), col(f"{f}.y"), col(f"{f}.z")], axis=1) for f in ("object", "target")}
        out.append((col("t"), np.stack([col("x"), col("y"), col("z")], axis=1), frames))
    return out


def _fit_both(demos, h=8):
    t = np.concatenate([d[0] for d in demos])
    X = np.concatenate([d[1] for d in demos])
    frames = {"base": ([0.0, 0.0, 0.0], None)}
    frames.update({f: (np.concatenate([d[2][f] for d in demos]), None) for f in ("object", "target")})
    tp = taskseq.TaskParameterizedGMM(h, init_params="time").fit(t, X, frames)
    plain = taskseq.GaussianMixture(h, init_params="time").fit(np.column_stack([t, X]))
    return tp, plain


def _poses(demo):
    return {"base": [0.0, 0.0, 0.0], "object": demo[2]["object"][0], "target": demo[2]["target"][0]}


def _svg(demos, curves, plain_curve, path):
    """Top view (base y to the right, base x up) of the demonstrations and the reproductions."""
    pts = np.concatenate([d[1] for d in demos] + [c[1] for c in curves])
    lo, hi = pts[:, :2].min(axis=0) - 0.02, pts[:, :2].max(axis=0) + 0.02
    W, H, M, TOP = 700, 640, 60, 120
    sx = (W - 2 * M) / (hi[1] - lo[1])
    sy = (H - M - TOP) / (hi[0] - lo[0])
    s = min(sx, sy)
    P = lambda p: (M + (p[1] - lo[1]) * s, H - M - (p[0] - lo[0]) * s)  # noqa: E731
    line = lambda xy, style: '<polyline fill="none" %s points="%s"/>' % (style, " ".join("%.1f,%.1f" % P(p) for p in xy[::5]))  # noqa: E731
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" font-family="sans-serif" font-size="13">',
           '<rect width="100%" height="100%" fill="white"/>',
           f'<text x="{W / 2}" y="24" text-anchor="middle" font-size="15">reach_and_place: plans for held-out object and target places (top view)</text>']
    for d in demos:
        out.append(line(d[1], 'stroke="#bbbbbb" stroke-width="1"'))
        ox, oy = P(d[2]["object"][0])
        tx, ty = P(d[2]["target"][0])
        out.append(f'<circle cx="{ox:.1f}" cy="{oy:.1f}" r="4" fill="none" stroke="#999999"/>')
        out.append(f'<rect x="{tx - 4:.1f}" y="{ty - 4:.1f}" width="8" height="8" fill="none" stroke="#999999"/>')
    out.append(line(plain_curve, 'stroke="black" stroke-width="2" stroke-dasharray="6,4"'))
    colors = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e"]
    for k, (demo, mean) in enumerate(curves):
        c = colors[k % len(colors)]
        out.append(line(mean, f'stroke="{c}" stroke-width="2.2"'))
        ox, oy = P(demo[2]["object"][0])
        tx, ty = P(demo[2]["target"][0])
        out.append(f'<circle cx="{ox:.1f}" cy="{oy:.1f}" r="6" fill="{c}" fill-opacity="0.35" stroke="{c}"/>')
        out.append(f'<rect x="{tx - 6:.1f}" y="{ty - 6:.1f}" width="12" height="12" fill="{c}" fill-opacity="0.35" stroke="{c}"/>')
    # Axes: a 5 cm scale bar and the axis directions.
    x0, y0 = M, H - M + 30
    out.append(f'<line x1="{x0}" y1="{y0}" x2="{x0 + 0.05 * s:.1f}" y2="{y0}" stroke="black" stroke-width="2"/>')
    out.append(f'<text x="{x0 + 0.05 * s + 8:.1f}" y="{y0 + 4}">5 cm   (right: base y, up: base x; root_link)</text>')
    legend = [("#bbbbbb", "the 8 demonstrations (grey circle: object, square: target)", ""),
              ("black", "plain GMM (the same wherever the objects are)", ' stroke-dasharray="6,4"'),
              ("#1f77b4", "the plan's hand path q* for 4 held-out places (task-parameterized; filled markers)", "")]
    for i, (c, text, dash) in enumerate(legend):
        y = 44 + 18 * i
        out.append(f'<line x1="{M}" y1="{y}" x2="{M + 25}" y2="{y}" stroke="{c}" stroke-width="2"{dash}/>')
        out.append(f'<text x="{M + 32}" y="{y + 4}" font-size="12">{text}</text>')
    out.append("</svg>")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(out) + "\n")


def frames_table():
    """Leave-one-out and held-out comparisons of the task-parameterized model and the plain GMM."""
    demos, held = _reach_demos("reach_and_place"), _reach_demos("reach_and_place_heldout")
    grasp = np.linspace(3.5, 4.0, 11)
    print("Leave-one-out over the 8 demonstrations (fit on 7, reproduce for the 8th's object and target):\n")
    print("| held-out demonstration | mean distance, task-parameterized [mm] | mean distance, plain GMM [mm] | grasp error TP [mm] | grasp error plain [mm] |")
    print("| --- | ---: | ---: | ---: | ---: |")
    rows = []
    for m in range(len(demos)):
        tp, plain = _fit_both([d for i, d in enumerate(demos) if i != m])
        d = demos[m]
        gm = tp.reproduce(_poses(d))
        a = np.mean(np.linalg.norm(gm.regress(d[0])[0] - d[1], axis=1))
        b = np.mean(np.linalg.norm(plain.regress(d[0])[0] - d[1], axis=1))
        obj = d[2]["object"][0]
        ga = np.linalg.norm(gm.regress(grasp)[0] - obj, axis=1).max()
        gb = np.linalg.norm(plain.regress(grasp)[0] - obj, axis=1).max()
        rows.append((a, b, ga, gb))
        print(f"| demo_{m} | {a * 1e3:.2f} | {b * 1e3:.2f} | {ga * 1e3:.2f} | {gb * 1e3:.2f} |")
    r = np.array(rows) * 1e3
    print(f"| mean | {r[:, 0].mean():.2f} | {r[:, 1].mean():.2f} | {r[:, 2].mean():.2f} | {r[:, 3].mean():.2f} |")

    tp, plain = _fit_both(demos)
    print("\nWhole plans (`reach_and_place.json`, defaults) for the 4 held-out places, model fitted on all 8:\n")
    print("| held-out place | object moved from nominal [mm] | hand to object at the grasp, q* [mm] | hand to target at the place, q* [mm] | plain GMM reference to object [mm] | tracking [mm] | J(Theta=0) -> J | wall [s] |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    curves = []
    plain_mean = plain.regress(np.linspace(0, 8, 801))[0]
    for k, d in enumerate(held):
        obj, tgt = d[2]["object"][0], d[2]["target"][0]
        t0 = time.perf_counter()
        res = taskseq.plan(icub("reach_and_place.json"), threads=2,
                           frames_at_plan={"reach_and_place": {"object": obj, "target": tgt}})
        wall = time.perf_counter() - t0
        g = (res.t >= 3.5) & (res.t <= 4.0)
        p = (res.t >= 7.4)
        grasp_err = np.linalg.norm(res.x[g] - obj, axis=1).max()
        place_err = np.linalg.norm(res.x[p] - tgt, axis=1).max()
        plain_err = np.linalg.norm(plain.regress(grasp)[0] - obj, axis=1).max()
        moved = np.linalg.norm(obj - np.array([-0.28, 0.12, 0.05]))
        print(f"| {k} | {moved * 1e3:.1f} | {grasp_err * 1e3:.2f} | {place_err * 1e3:.2f} | {plain_err * 1e3:.1f} | "
              f"{res.tracking_error_max * 1e3:.3f} | {res.cost_initial:.0f} -> {res.cost_final:.0f} | {wall:.2f} |")
        curves.append((d, res.x))
    out = ROOT / "docs" / "experiments" / "frames" / "adaptation.svg"
    _svg(demos, curves, plain_mean, out)
    print(f"\nwrote {out.relative_to(ROOT)}")
    return 0


def main():
    if "--pose" in sys.argv[1:]:
        return pose_table()
    if "--frames" in sys.argv[1:]:
        return frames_table()
    rows = [
        run("paper: Sigma_eps = 1e-2 I, paper weighting", lambda o: None),
        run("Sigma_eps = 1e-3 I, paper weighting", lambda o: o.update(noise_variance=1e-3)),
        run("Sigma_eps = 1e-4 I, paper weighting", lambda o: o.update(noise_variance=1e-4)),
        run("Sigma_eps = 1e-3 I, pi-bb weighting", lambda o: o.update(noise_variance=1e-3, weighting="pi-bb")),
        run("lbfgs, exact gradient, 1 start, 100 evaluations, joint limits avoided", lambda o: o.update(method="lbfgs", noise_variance=1e-4, max_evaluations=100, repetitions=1), limits="avoid"),
        run("default (`pick_and_clean.json`): auto chose lbfgs, 5 starts x 100 evaluations, hard joint limits", lambda o: None, base=DEFAULT),
    ]
    print("| setting | J(Theta=0) | final J per repetition (mean ± std) | returned J | ratio | tracking [mm] | RMS q* to active task [rad] | RMS plain IK [rad] | limit violations q* / IK | wall [s] |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for x in rows:
        print(f"| {x['label']} | {x['initial']:.0f} | {x['final_mean']:.0f} ± {x['final_std']:.0f} | {x['best']:.0f} | {x['ratio']:.3f} | {x['tracking_mm']:.3f} | {x['rms_opt']:.4f} | {x['rms_ik']:.4f} | {x['viol']} / {x['viol_ik']} | {x['wall_s']:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
