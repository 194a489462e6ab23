"""`speed="max"` (docs/METHOD.md 10.5) against TOPP-RA on the same path and limits.

Two Panda plans (the suite's: a gentle 5 s reach and a 3 s one that saturates its acceleration
limit) under libfranka's limits (the published ones less 1e-3). The path is the natural cubic
spline through the plan's samples for both; TOPP-RA (`toppra`, ParametrizeConstAccel, the plan's
knots as grid, rest to rest) holds the velocity and acceleration limits, taskseq also the jerk
limit and the cruise velocity V - A^2/J (METHOD 10), so its time law is slower by what the jerk
limit costs. Printed: both durations and their ratio (the target is within 5 %), and the time to
compute them: taskseq's whole 1 kHz resampling (retime, averaging, approach, stop, sampling and
the sample check) against TOPP-RA's parametrization alone.

    .venv/bin/python benches/peers/retime_vs_toppra.py
"""

import pathlib
import sys
import tempfile

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "python"))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import taskseq  # noqa: E402
from common import median_time  # noqa: E402
from test_controller_rate import READY, panda_schedule, toppra_duration  # noqa: E402


def main() -> None:
    print(f"{'plan':<8} {'taskseq s':>10} {'TOPP-RA s':>10} {'ratio':>7} {'taskseq ms':>11} {'TOPP-RA ms':>11}")
    for fast in (False, True):
        plan = taskseq.plan(panda_schedule(pathlib.Path(tempfile.mkdtemp()), fast))
        out = plan.resample(rate=1000.0, speed="max", start=READY)
        ours = out.plan_end - out.plan_start
        peer = toppra_duration(plan)
        t_ours = median_time(lambda: plan.resample(rate=1000.0, speed="max", start=READY))
        t_peer = median_time(lambda: toppra_duration(plan))
        print(f"{'fast' if fast else 'gentle':<8} {ours:>10.4f} {peer:>10.4f} {ours / peer:>7.3f} "
              f"{t_ours * 1e3:>11.2f} {t_peer * 1e3:>11.2f}")


if __name__ == "__main__":
    main()
