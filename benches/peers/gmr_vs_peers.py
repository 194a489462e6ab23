"""GMR mean and covariance at 1000 query times: taskseq against gmr and a vectorized numpy version.

gmr has no batched covariance, so it is called once per query (`condition(...).to_mvn()`); the numpy
version is the one the parity tests use (tests/python/test_gmr_parity.py, centred form).

    python benches/peers/gmr_vs_peers.py
"""

import sys

import numpy as np
from gmr import GMM as GmrGMM
from threadpoolctl import threadpool_limits

import taskseq
from common import ROOT, demos, median_time, report

sys.path.insert(0, str(ROOT / "tests" / "python"))
from test_gmr_parity import numpy_gmr  # noqa: E402


def main():
    for name, X in zip(["GMR 1000 queries, D_out = 3", "GMR 1000 queries, D_out = 10"], demos("pick_and_place")):
        g = taskseq.GaussianMixture(5, init_params="time").fit(X)
        ts = np.linspace(0, 15, 1000)
        peer = GmrGMM(n_components=5, priors=g.weights_, means=g.means_, covariances=g.covariances_)
        mean, cov = g.regress(ts, cov_jitter=0.0)
        mu_np, cov_np = numpy_gmr(g.weights_, g.means_, g.covariances_, ts[:, None], [0])
        assert np.allclose(mean, mu_np, atol=1e-9) and np.allclose(cov, cov_np, atol=1e-9)
        with threadpool_limits(limits=1):
            t_ours = median_time(lambda: g.regress(ts))
            t_np = median_time(lambda: numpy_gmr(g.weights_, g.means_, g.covariances_, ts[:, None], [0]))
            t_gmr = median_time(lambda: [peer.condition([0], np.array([t])).to_mvn() for t in ts], repeat=3)
        report(name, t_ours, t_np, "numpy")
        report(name, t_ours, t_gmr, "gmr")


if __name__ == "__main__":
    main()
