"""Sweep throughput on this machine: 1 against 2 workers, local threads and Ray, and what a plan
costs on Ray beyond the plan itself (issue #20).

    python benches/peers/sweep_scaling.py [--variants 24]

Every variant is the shipped paper example (assets/icub/pick_and_clean_paper.json) with its own
optimizer.seed, planned on one rollout thread. Prints plans per second, the 2-worker speed-up,
Ray's overhead per plan against plans run one after another in this process, the driver's cost
per variant and per Ray task, and the bundle's size, which feed the scale model in BENCHMARKS.md.
Ray runs as a local cluster (ray.init(num_cpus=N)), restarted per worker count and warmed up
(worker processes started, taskseq imported) before it is timed.
"""

import argparse
import concurrent.futures as cf
import json
import time

import taskseq
from common import ICUB

SCHEDULE = ICUB / "pick_and_clean_paper.json"


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--variants", type=int, default=24)
    args = ap.parse_args()
    n = args.variants
    grid = {"optimizer.seed": list(range(n))}

    seq, _ = timed(lambda: [taskseq.plan(SCHEDULE, threads=1, seed=s) for s in range(n)])
    per_plan = seq / n
    print(f"sequential plan() calls: {n} plans in {seq:.2f} s = {per_plan * 1e3:.0f} ms per plan")

    local = {}
    for w in (1, 2):
        with cf.ThreadPoolExecutor(w) as ex:
            taskseq.sweep(SCHEDULE, {"optimizer.seed": [0]}, executor=ex)  # warm-up
            t, df = timed(lambda: taskseq.sweep(SCHEDULE, grid, executor=ex))
        assert df["error"].isna().all()
        local[w] = t
        print(f"local, {w} worker(s): {n / t:.2f} plans/s ({t:.2f} s)")
    print(f"local speed-up, 2 workers / 1: {local[1] / local[2]:.2f}x")

    # The driver's own work per variant (overrides, schedule check, input files), no planning.
    text = SCHEDULE.read_text()
    from taskseq import _sweep, _taskseq

    vs = _taskseq.sweep_variants(json.dumps({"optimizer.seed": list(range(1000))}))
    files, seen = {}, set()
    t, _ = timed(lambda: [_sweep._prepare(text, str(SCHEDULE), str(SCHEDULE.parent), list(json.loads(o).items()), files,
                                           seen) for _, _, o in vs])
    bundle = _sweep._Bundle(files)
    summary = taskseq.plan(SCHEDULE, threads=1).summary()
    records = [{"index": i, "id": vid, "overrides": list(json.loads(o).items()), "summary": summary, "error": None,
                "wall_s": 0.5} for i, vid, o in vs]
    t_tab, (tj, _) = timed(lambda: _taskseq.sweep_tables(json.dumps(records)))
    print(f"driver result table: {t_tab / len(vs) * 1e6:.0f} us per row ({len(json.dumps(summary)) / 1e3:.1f} kB summary)")
    size = sum(len(b) for b in files.values())
    print(f"driver preparation: {t / len(vs) * 1e6:.0f} us per variant; bundle {len(files)} files, {size / 1e6:.2f} MB")

    import ray

    rays = {}
    for w in (1, 2):
        ray.init(num_cpus=w, include_dashboard=False, log_to_driver=False, object_store_memory=200 * 1024 * 1024)
        try:
            taskseq.sweep(SCHEDULE, {"optimizer.seed": list(range(2 * w))}, executor="ray", chunk_size=1)  # warm-up
            t, df = timed(lambda: taskseq.sweep(SCHEDULE, grid, executor="ray"))
            assert df["error"].isna().all()
            rays[w] = t
            print(f"ray, {w} worker(s): {n / t:.2f} plans/s ({t:.2f} s)")
            if w == 1:
                t1, df1 = timed(lambda: taskseq.sweep(SCHEDULE, grid, executor="ray", chunk_size=1))
                print(f"ray, 1 worker, one task per plan: {t1:.2f} s; overhead per plan against sequential calls: "
                      f"{(t1 - seq) / n * 1e3:+.1f} ms = {(t1 / seq - 1) * 100:+.1f} % of a plan")
                print(f"ray, 1 worker, chunked: overhead {(t / seq - 1) * 100:+.1f} % of a plan")

                noop = ray.remote(lambda x: 0)
                ray.get([noop.remote(0) for _ in range(50)])
                tn, _ = timed(lambda: ray.get([noop.remote(i) for i in range(1000)]))
                print(f"ray task round trip (no-op, 1 worker): {tn:.2f} ms per task (1000 tasks)")
                tp, ref = timed(lambda: ray.put(bundle))
                tg, _ = timed(lambda: ray.get(ref))
                print(f"ray.put of the bundle: {tp * 1e3:.1f} ms, ray.get: {tg * 1e3:.1f} ms")
        finally:
            ray.shutdown()
    print(f"ray speed-up, 2 workers / 1: {rays[1] / rays[2]:.2f}x")


if __name__ == "__main__":
    main()
