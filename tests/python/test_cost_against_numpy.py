"""The planner's objective against an independent numpy + Pinocchio implementation of Algorithm 1.

The peer (benches/peers/plan_vs_numpy.py) forms Sigma^C densely, inverts it with numpy and sums
the per-task variational KL terms; taskseq uses the closed forms and the moment-matched identity.
Both must give the same J_KL for Theta = 0 and for the optimized Theta.
"""

import sys

import numpy as np

import taskseq
from conftest import ROOT

sys.path.insert(0, str(ROOT / "benches" / "peers"))
from plan_vs_numpy import NumpyPlanner, reduced_schedule  # noqa: E402


def test_cost_equals_the_dense_numpy_pinocchio_cost():
    cfg = reduced_schedule()
    cfg["optimizer"].update({"repetitions": 1, "updates": 3})
    r = taskseq.plan(cfg, threads=2)
    peer = NumpyPlanner(r, cfg)
    np.testing.assert_allclose(peer.mu_bar, r.x_ref, rtol=0, atol=1e-12)
    c0 = peer.cost(np.zeros(r.theta.size))
    c1 = peer.cost(r.theta.ravel())
    assert abs(c0 - r.cost_initial) <= 1e-9 * abs(r.cost_initial)
    assert abs(c1 - r.cost_final) <= 1e-9 * abs(r.cost_final)
