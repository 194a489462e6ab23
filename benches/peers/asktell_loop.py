"""What driving the plan's optimizer by ask/tell costs, against `taskseq.plan` doing it itself.

The shipped iCub reach-and-place schedule with CMA-ES at its default budget (5 repetitions of
20 generations of 5), on one thread: `taskseq.plan(threads=1)` against the in-process
`taskseq.AskTell` loop `tell([cost(*trajectory(theta)) for theta in ask()])`, which gives the
same plan. Also the parts of the loop (a trajectory, its cost, a tell) and a save + load, which
prepares the schedule again and replays every cost told.
"""

import json
import os
import tempfile
import time

import taskseq
from common import ICUB


def schedule():
    cfg = json.loads((ICUB / "reach_and_place.json").read_text())
    cfg["robot"]["urdf"] = str(ICUB / "model.urdf")
    for t in cfg["tasks"]:
        t["demos"] = [str(ICUB / d) for d in t["demos"]]
    cfg["optimizer"]["method"] = "cmaes"
    return cfg


def main():
    cfg = schedule()
    t0 = time.perf_counter()
    planned = taskseq.plan(cfg, threads=1)
    t_plan = time.perf_counter() - t0
    t0 = time.perf_counter()
    opt = taskseq.AskTell(cfg)
    t_new = time.perf_counter() - t0
    parts = {"trajectory": 0.0, "cost": 0.0, "tell": 0.0}
    thetas = 0
    t0 = time.perf_counter()
    while not opt.done:
        costs = []
        for theta in opt.ask():
            a = time.perf_counter()
            t, q = opt.trajectory(theta)
            b = time.perf_counter()
            costs.append(opt.cost(t, q))
            parts["trajectory"] += b - a
            parts["cost"] += time.perf_counter() - b
            thetas += 1
        a = time.perf_counter()
        opt.tell(costs)
        parts["tell"] += time.perf_counter() - a
    t_loop = time.perf_counter() - t0
    assert opt.best[1] == planned.cost_final, "the loop must give the plan"
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "state.json")
        t0 = time.perf_counter()
        opt.save(path)
        taskseq.AskTell.load(path)
        t_load = time.perf_counter() - t0
    print(f"plan(threads=1)                     {t_plan:8.3f} s")
    print(f"AskTell: prepare {t_new:.3f} s + loop  {t_new + t_loop:8.3f} s   ratio {(t_new + t_loop) / t_plan:.2f}x of plan")
    print(f"  per Theta: trajectory {parts['trajectory'] / thetas * 1e3:.3f} ms, cost {parts['cost'] / thetas * 1e3:.3f} ms"
          f" ({thetas} Thetas); per batch: tell {parts['tell'] / opt.batches_told * 1e3:.3f} ms ({opt.batches_told} batches)")
    print(f"save + load (prepare, replay {opt.batches_told} batches)  {t_load:8.3f} s")


if __name__ == "__main__":
    main()
